"""``coop_host``: several of the graph's nodes in one process, on one events executor
spun by one thread: ROS 2 composition, or ros2_control's controller manager running
the hardware and its controllers in one loop.

    coop_host sim controller [ik] [foxglove] [--ros-args --params-file FILE -p name:=value ...]

Each node reads its own section of the parameter files (``coop_sim``, ``coop_ik``,
``coop_controller``, ``coop_foxglove``); a ``-p`` goes to every hosted node that
declares it (``-p mode:=real_time`` sets the simulator's and the controller's), and
one that no hosted node declares is refused.  The loop settings of the hosted nodes
(``thread_priority``, ``lock_memory``, ``cpu_affinity``) are the spinning thread's:
the highest priority, memory locked if any asks, their one set of cores
(:meth:`coop_model.loop_settings.LoopSettings.merged`).  The process ends when a node
ends it (the simulator at the end of a run with a ``duration``, with its status) or on
Ctrl-C; a bad node name, parameter or file is one line and status 1, before anything
starts.
"""
from __future__ import annotations

import sys
from typing import Callable

from rclpy.node import Node

__all__ = ["HOSTABLE", "main"]


def _sim() -> Callable[[], Node]:
    from coop_sim.sim_node import SimNode
    return SimNode


def _ik() -> Callable[[], Node]:
    from coop_ik.ik_node import IkNode
    return IkNode


def _controller() -> Callable[[], Node]:
    from coop_control.controller_node import ControllerNode
    return ControllerNode


def _foxglove() -> Callable[[], Node]:
    from coop_foxglove.bridge import FoxgloveBridge
    return FoxgloveBridge


#: the nodes coop_host can run: name on its command line -> (schema section, class)
HOSTABLE: dict[str, tuple[str, Callable[[], Callable[[], Node]]]] = {
    "sim": ("coop_sim", _sim), "ik": ("coop_ik", _ik),
    "controller": ("coop_controller", _controller), "foxglove": ("coop_foxglove", _foxglove)}

USAGE = (f"usage: coop_host NODE [NODE ...] [--ros-args ...]   NODE: {', '.join(HOSTABLE)} "
         f"(created in the order given)")


def _node_names(argv: list[str]) -> list[str]:
    """The NODE arguments before ``--ros-args``: known, each once, at least one
    (ValueError naming the problem otherwise)."""
    names = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    if not names:
        raise ValueError(f"no node to host; {USAGE}")
    for name in names:
        if name not in HOSTABLE:
            raise ValueError(f"unknown node {name!r}; {USAGE}")
    if len(set(names)) != len(names):
        raise ValueError(f"a node is named twice: {' '.join(names)} (one process hosts each "
                         f"node once)")
    return names


def main(args: list[str] | None = None) -> int:
    """Entry point of ``coop_host`` (``ros2 run coop_bringup coop_host``)."""
    from coop_ros.runtime import run_nodes
    argv = list(sys.argv if args is None else args)
    if argv[1:2] in (["-h"], ["--help"]):
        print(__doc__.strip())
        return 0
    try:
        names = _node_names(argv[1:])
    except ValueError as exc:
        print(f"coop_host: error: {exc}", file=sys.stderr)
        return 1
    factories = [HOSTABLE[name][1]() for name in names]
    return run_nodes(factories, [argv[0]] + argv[1 + len(names):],
                     hosted=[HOSTABLE[name][0] for name in names])


if __name__ == "__main__":
    raise SystemExit(main())
