"""Run the benchmarks and merge their figures into bench/results.json.

Usage: python bench/run.py [NAME ...]   (default: every benchmark below)

Each benchmark is a module ``bench/<name>.py`` with ``run() -> dict``; its figures
are stored under ``<name>`` in results.json, replacing that section only.  Figures
are medians unless their name says otherwise; each benchmark measures its peer
(MuJoCo, bare rclpy, rosbags) in the same run.
"""
from __future__ import annotations

import importlib
import json
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results.json"
BENCHMARKS = ["physics", "closed_loop", "study", "graph", "realtime", "analysis"]


def main(argv: list[str]) -> int:
    names = argv or [n for n in BENCHMARKS if (HERE / f"{n}.py").exists()]
    unknown = [n for n in names if not (HERE / f"{n}.py").exists()]
    if unknown:
        print(f"unknown benchmark(s): {', '.join(unknown)}; known: {', '.join(BENCHMARKS)}",
              file=sys.stderr)
        return 2
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    sys.path.insert(0, str(HERE))
    for name in names:
        print(f"== {name}", flush=True)
        started = time.perf_counter()
        figures = importlib.import_module(name).run()
        figures["wall_s"] = round(time.perf_counter() - started, 2)
        results[name] = figures
        for key, value in figures.items():
            print(f"  {name}.{key} = {value}")
    results["machine"] = {"python": platform.python_version(), "processor": platform.machine(),
                          "date": time.strftime("%Y-%m-%d")}
    RESULTS.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
