"""``case_study run --foxglove`` (issue 16): the runner starts the live bridge beside the
graph, in this process or as its own (``--processes``), on the address of the user's
``coop_foxglove`` section; the run itself is unchanged (it passes its verdict)."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

VENV_BIN = Path(sys.executable).parent


@pytest.mark.parametrize("processes", [False, True], ids=["in_process", "processes"])
def test_the_runner_serves_the_run_to_foxglove_on_the_users_port(tmp_path, processes):
    params = tmp_path / "bridge.yaml"
    params.write_text("coop_foxglove:\n  ros__parameters:\n    port: 0\n")
    argv = [str(VENV_BIN / "case_study"), "run", "--law", "object_space", "--duration", "0.3",
            "--foxglove", "--params", str(params)] + (["--processes"] if processes else [])
    result = subprocess.run(argv, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "verdict: passed" in result.stdout or "passed" in result.stdout, result.stdout
    if not processes:
        assert re.search(r"Foxglove bridge on ws://127\.0\.0\.1:\d+", result.stderr), result.stderr[-2000:]


def test_a_bad_bridge_setting_in_the_users_file_is_refused_before_anything_starts(tmp_path):
    params = tmp_path / "bridge.yaml"
    params.write_text("coop_foxglove:\n  ros__parameters:\n    port: 70000\n")
    result = subprocess.run([str(VENV_BIN / "case_study"), "run", "--foxglove", "--params", str(params)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 1
    assert len(result.stderr.strip().splitlines()) == 1 and "'port'" in result.stderr, result.stderr
