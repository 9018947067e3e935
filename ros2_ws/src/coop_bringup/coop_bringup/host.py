"""``coop_host``: several of the graph's nodes in one process, on one events executor
spun by one thread: ROS 2 composition, or ros2_control's controller manager running
the hardware and its controllers in one loop.

    coop_host NODE [NODE ...] [--ros-args --params-file FILE -p name:=value ...]
    NODE: sim, ik, controller, foxglove, each once (e.g. coop_host sim ik controller)

Each node reads its own section of the parameter files (``coop_sim``, ``coop_ik``,
``coop_controller``, ``coop_foxglove``); a ``-p`` goes to every hosted node that
declares it (``-p mode:=real_time`` sets the simulator's and the controller's), and
one that no hosted node declares is refused, as are different modes on the simulator
and the controller, an IK on ``/clock`` beside a real-time simulator, and a node-name
remap that would rename every node.  The loop settings of the hosted nodes
(``thread_priority``, ``lock_memory``, ``cpu_affinity``) are the spinning thread's:
the highest priority, memory locked if any asks, their one set of cores
(:meth:`coop_model.loop_settings.LoopSettings.merged`).  The process ends when a node
ends it (the simulator at the end of a run with a ``duration``, with its status) or on
Ctrl-C (status 0); a bad node name, parameter or file is one line and status 1,
before any node exists.
"""
from __future__ import annotations

import sys
from typing import Any, Callable

from rclpy.node import Node

from coop_model import schema
from coop_model.command_line import CommandLineParameters, running_names
from coop_model.loop_settings import LoopSettings
from coop_model.parameters import ParameterError

__all__ = ["HOSTABLE", "main", "preflight"]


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


def _resolved(command_line: CommandLineParameters, section: str, name: str) -> dict[str, Any]:
    """The values ``section``'s node, running as ``name``, will start with (schema
    defaults, files, ``-p``, with ROS's own such as ``use_sim_time`` where given), each
    checked as the node would check it (ParameterError naming it and its source)."""
    from coop_ros.parameters import check_values
    given = command_line.resolve(name, section=section)
    for name, (value, source) in given.items():
        check_values(section, {name: value}, source)
    return {**schema.defaults(section), **{name: value for name, (value, _) in given.items()}}


def preflight(sections: list[str], command_line: CommandLineParameters, ros_arguments: list[str]) -> None:
    """What one process hosting ``sections`` can refuse before any node exists
    (ParameterError): every value (as each node would check it), a node-name remap
    that would rename them all, the simulator's and the controller's modes, the IK's
    clock in real time, and cores the one thread cannot take at once."""
    for flag, value in zip(ros_arguments, ros_arguments[1:]):
        if flag in ("-r", "--remap") and value.startswith(("__node:=", "__name:=")):
            raise ParameterError(f"-r {value} would give every hosted node that name: prefix it "
                                 f"with the node's, e.g. -r coop_sim:{value}")
    running = running_names(ros_arguments, sections)
    twice = sorted({name for name in running.values() if list(running.values()).count(name) > 1})
    if twice:
        raise ParameterError(f"two hosted nodes would run as {twice[0]!r} (the -r __node:= "
                             f"rules): give each its own name")
    values = {section: _resolved(command_line, section, running[section]) for section in sections}
    sim, controller, ik = (values.get(s) for s in ("coop_sim", "coop_controller", "coop_ik"))
    if controller is not None:
        from coop_control.laws import law_class
        law_class(controller["control_law"], "parameter 'control_law'")
    if sim and controller and sim["mode"] != controller["mode"]:
        raise ParameterError(f"the simulator runs {sim['mode']} and the controller "
                             f"{controller['mode']}: give both the same mode (-p mode:=...)")
    if sim and ik and sim["mode"] == "real_time" and ik.get("use_sim_time", True) is not False:
        raise ParameterError("a real-time simulator stamps its states on the wall clock: the IK "
                             "must not follow /clock (-p use_sim_time:=false)")
    settings = {s: LoopSettings.from_parameters(v) for s, v in values.items()
                if all(name in v for name in LoopSettings.NAMES)}
    try:
        LoopSettings.merged(settings)
    except ValueError as exc:
        raise ParameterError(str(exc)) from None


def main(args: list[str] | None = None) -> int:
    """Entry point of ``coop_host`` (``ros2 run coop_bringup coop_host``)."""
    from coop_ros.runtime import run_nodes
    argv = list(sys.argv if args is None else args)
    ros = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    if {"-h", "--help"} & set(argv[1:ros]):
        import re
        print(re.sub(r":\w+:`~?([^`]+)`", r"\1", __doc__.strip()).replace("``", ""))
        return 0
    try:
        names = _node_names(argv[1:])
    except ValueError as exc:
        print(f"coop_host: error: {exc}", file=sys.stderr)
        return 1
    sections = [HOSTABLE[name][0] for name in names]
    try:
        factories = [HOSTABLE[name][1]() for name in names]
        return run_nodes(factories, [argv[0]] + argv[1 + len(names):], hosted=sections,
                         preflight=lambda command_line, ros: preflight(sections, command_line, ros))
    except KeyboardInterrupt:                # Ctrl-C before the signal handlers are in place
        print("coop_host: interrupted while starting", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
