"""The project's executables (their ``console_scripts`` entry points).

Each imports its module only when it runs, inside a guard: a Ctrl-C while rclpy, numba
and the kernels load (before the executable's own signal handling is in place) ends
it with status 130 at once, as a shell reports an interrupted command, instead of a
traceback (or, while a kernel compiles, of nothing: LLVM's callbacks swallow it).
"""
from __future__ import annotations

import importlib
import os
import signal
from typing import Callable

__all__ = ["sim_node", "controller_node", "ik_node", "coop_bag", "case_study", "coop_sweep",
           "coop_study", "coop_host", "foxglove_bridge"]

#: the exit status of a process ended by SIGINT, as shells report it (128 + 2)
INTERRUPTED = 130


def _entry(target: str) -> Callable[[], int]:
    """The entry point running ``module:function`` (its return value is the status)."""
    module, _, name = target.partition(":")

    def main() -> int:
        # Ctrl-C while importing: nothing is open yet, so the process just ends (at once:
        # raised as KeyboardInterrupt while numba compiles a kernel, it would be swallowed
        # by one of LLVM's ctypes callbacks and the compile go on for a minute)
        previous = signal.getsignal(signal.SIGINT)
        if previous is signal.default_int_handler:
            signal.signal(signal.SIGINT, lambda *_: os._exit(INTERRUPTED))
        try:
            run = getattr(importlib.import_module(module), name)
        finally:
            signal.signal(signal.SIGINT, previous)
        try:
            return run()
        except KeyboardInterrupt:
            return INTERRUPTED

    main.__doc__ = f"Run {target}; status {INTERRUPTED} on a Ctrl-C during start-up."
    return main


sim_node = _entry("coop_sim.sim_node:main")
controller_node = _entry("coop_control.controller_node:main")
ik_node = _entry("coop_ik.ik_node:main")
coop_bag = _entry("coop_bag.cli:main")
case_study = _entry("coop_bringup.case_study:main")
coop_sweep = _entry("coop_bringup.sweep_cli:main")
coop_study = _entry("coop_bringup.study_cli:main")
coop_host = _entry("coop_bringup.host:main")
foxglove_bridge = _entry("coop_foxglove.bridge:main")
