"""The project's executables: each is a console script of ``coop_ros.console``, and a
Ctrl-C while it starts (rclpy, numba and the kernels still loading, before its own signal
handling is in place) ends it quietly with status 130, as a shell reports an interrupted
command: no traceback.  Ctrl-C reaches every process of the terminal's group, as here."""
from __future__ import annotations

import importlib.metadata
import signal
from pathlib import Path

import pytest

from coop_ros import console
from test_bag_helpers import VENV_BIN, ctrl_c, ros_env

#: executable -> its package's distribution
EXECUTABLES = {"sim_node": "coop_sim", "controller_node": "coop_control", "ik_node": "coop_ik",
               "coop_bag": "coop_bag", "case_study": "coop_bringup",
               "coop_sweep": "coop_bringup", "coop_study": "coop_bringup",
               "coop_host": "coop_bringup", "foxglove_bridge": "coop_foxglove"}


def test_every_executable_is_a_console_script_of_coop_ros_console():
    declared = {ep.name: (ep.value, ep.dist.name)
                for ep in importlib.metadata.entry_points(group="console_scripts")
                if ep.dist is not None and ep.dist.name.startswith("coop_")}
    assert declared == {name: (f"coop_ros.console:{name}", dist)
                        for name, dist in EXECUTABLES.items()}
    assert sorted(console.__all__) == sorted(EXECUTABLES)
    assert all(callable(getattr(console, name)) for name in EXECUTABLES)


def _loading_the_module(process) -> bool:
    try:
        return "_yaml." in Path(f"/proc/{process.pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.parametrize("command", [["sim_node"], ["controller_node"], ["case_study", "run"],
                                     ["coop_bag", "info", "no_such_bag"], ["coop_sweep", "-h"]])
def test_a_ctrl_c_during_start_up_ends_quietly_with_status_130(command, tmp_path):
    """Before: a KeyboardInterrupt traceback from inside rclpy's import, 20 to 60 lines.
    The Ctrl-C comes once the executable's module is loading (PyYAML's library mapped:
    the project's modules import it, ``coop_ros.console`` does not), not at a fixed time:
    on a loaded machine Python's own start-up, before any of the project's code, can
    outlast any delay (the limitation the README states)."""
    done = ctrl_c([str(VENV_BIN / command[0]), *command[1:]], _loading_the_module, env=ros_env())
    # 130: interrupted in Python; -SIGINT: before the interpreter could catch it
    assert done.returncode in (console.INTERRUPTED, -signal.SIGINT), done
    assert "Traceback" not in done.stderr and "KeyboardInterrupt" not in done.stderr, done.stderr
