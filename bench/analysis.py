"""Benchmark: analysing one 2 s, 1 kHz bag of the whole graph, against merely reading
and decoding the same bag with rosbags.

Uses the newest case-study bag under bags/ when there is one (a directory with
metadata.yaml holding /joint_reference and /object/pose), else writes a synthetic
full-graph bag (coop_bag.synthetic, every topic of the graph at its rate).

Figures: ``s`` (median seconds of series_from_bag + metrics_from_series),
``rosbags_read_s`` (median seconds for rosbags to read and deserialize every message),
``ratio_vs_rosbags`` = s / rosbags_read_s (goal <= 1), ``figures_s`` (writing the PNGs,
not part of ``s``), ``messages`` in the bag.
"""
from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
REPEAT = 5


def _case_study_bag() -> Path | None:
    candidates = sorted((ROOT / "bags").glob("**/metadata.yaml"), key=lambda p: p.stat().st_mtime)
    for meta in reversed(candidates):
        text = meta.read_text(errors="replace")
        if "/joint_reference" in text and "/object/pose" in text:
            return meta.parent
    return None


def _rosbags_read(path: Path) -> int:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    count = 0
    with Reader(path) as reader:
        for conn, _t, raw in reader.messages():
            store.deserialize_cdr(raw, conn.msgtype)
            count += 1
    return count


def _median_time(action, repeat: int = REPEAT) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        action()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def run() -> dict:
    """The benchmark figures (see the module docstring)."""
    from coop_bag.analysis import metrics_from_series, nominal_model, object_error
    from coop_bag.figures import write_figures
    from coop_bag.series import series_from_bag
    from coop_bag.synthetic import write_synthetic_bag

    model = nominal_model()
    with tempfile.TemporaryDirectory() as tmp:
        bag = _case_study_bag()
        source = "case_study"
        if bag is None:
            bag = Path(tmp) / "joint_space"
            write_synthetic_bag(bag, full_graph=True, model=model)
            source = "synthetic"

        def analyse() -> None:
            metrics_from_series(series_from_bag(bag), model)

        analyse()  # warm caches (numba, imports) once
        messages = _rosbags_read(bag)
        seconds = _median_time(analyse)
        rosbags_s = _median_time(lambda: _rosbags_read(bag))
        series = series_from_bag(bag)
        errors = {series.law: object_error(series, model)}
        start = time.perf_counter()
        write_figures([series], errors, Path(tmp))
        figures_s = time.perf_counter() - start
    return {"s": round(seconds, 4), "rosbags_read_s": round(rosbags_s, 4),
            "ratio_vs_rosbags": round(seconds / rosbags_s, 3), "figures_s": round(figures_s, 3),
            "messages": messages, "bag": source}


if __name__ == "__main__":
    print(run())
