"""The ROS arguments of ``coop_bag record`` and ``coop_bag play``.

As rcl reads them, they run from ``--ros-args`` to the next ``--`` or the end of the
line (``coop_bag record -o run --ros-args -p use_sim_time:=true -- --stop-after 5``),
so a coop_bag option among them is taken for a ROS argument.  They are checked with
rcl's own parser (which, unlike ``rclpy.init``, logs nothing) before anything starts;
its refusal becomes one line.
"""
from __future__ import annotations

from typing import Any, Sequence

from coop_model.choices import did_you_mean

from .errors import BagError

__all__ = ["split_ros_args", "check_ros_args", "assigned", "ROS_ARGS_HELP", "NODE_PARAMETERS"]

ROS_ARGS_HELP = ("ROS arguments for the node (-r FROM:=TO, -p NAME:=VALUE, --params-file FILE, "
                 "--log-level LEVEL, -e ENCLAVE) follow --ros-args and run until '--' or the end "
                 "of the line: give coop_bag options before --ros-args or after '--'")


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """(coop_bag's arguments, the ROS arguments: each run of them led by its
    ``--ros-args``, without the ``--`` that ends it)."""
    own: list[str] = []
    ros: list[str] = []
    inside = False
    for arg in argv:
        if arg == "--ros-args":
            inside = True
            ros.append(arg)
        elif inside and arg == "--":
            inside = False
        else:
            (ros if inside else own).append(arg)
    return own, ros


#: the parameters of coop_bag's nodes: rclpy's own (the options are coop_bag's)
NODE_PARAMETERS = ("use_sim_time", "start_type_description_service")


def check_ros_args(ros_args: Sequence[str], node_name: str) -> None:
    """BagError (one line) unless rcl takes every one of ``ros_args``, each ``-p``
    (``-p name:=v`` or ``-p NODE:name:=v``, NODE this node, perhaps renamed with
    ``-r __node:=``) and each key of the node's section of a ``--params-file`` names one
    of its parameters (rcl would drop any other silently)."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as rcl
    from rclpy.utilities import remove_ros_args

    from coop_model.command_line import running_names, scoped, split_ros_arguments
    from coop_model.parameters import ParameterError, read_parameter_document

    try:
        _, command_line = split_ros_arguments(["coop_bag", *ros_args])
    except ParameterError as exc:
        raise BagError(f"bad ROS arguments: {exc}") from None
    names = {running_names(ros_args, [node_name])[node_name]}     # rcl matches that name only
    foreign = command_line.foreign(sorted(names))
    if foreign is not None:
        raise BagError(f"-p {foreign}: names node {scoped(foreign)[0]!r}, but this command runs "
                       f"only {' or '.join(sorted(names))}")
    for kind, value in command_line.sources:
        if kind == "file":
            try:
                document = read_parameter_document(value)
            except ParameterError as exc:
                raise BagError(f"bad ROS arguments: {exc}") from None
            unknown = {f"{section}: {key}" for section in document if section.strip("/") in names
                       for key in document[section] if key not in NODE_PARAMETERS}
            if unknown:
                raise BagError(f"--params-file {value}: unknown parameter(s) of {node_name}: "
                               f"{', '.join(sorted(unknown))} (it has "
                               f"{' and '.join(NODE_PARAMETERS)})")
            continue
        name = scoped(value[0])[1]
        if name not in NODE_PARAMETERS:
            raise BagError(f"-p {value[0]}: unknown parameter of {node_name}"
                           f"{did_you_mean(name, NODE_PARAMETERS)}: it has "
                           f"{' and '.join(NODE_PARAMETERS)}; the rest are coop_bag's "
                           f"options, see --help")
    try:
        remove_ros_args(["coop_bag", *ros_args])
    except rcl.UnknownROSArgsError as exc:
        raise BagError(f"unknown ROS argument(s) {exc}: {ROS_ARGS_HELP}") from None
    except rcl.RCLError as exc:     # its text: the rule, rcl's reason, then C file locations
        reason = str(exc).split("\n")[0].removeprefix("Failed to parse ROS arguments: ")
        raise BagError(f"bad ROS arguments: {reason.split(', at /')[0].strip()}") from None


def assigned(ros_args: Sequence[str], node_name: str, name: str) -> Any:
    """The value ``ros_args`` give the node's ``name`` (its ``--params-file`` sections,
    then the last ``-p`` for it; None if none does); ``ros_args`` passed
    :func:`check_ros_args`."""
    from coop_model.command_line import running_names, split_ros_arguments

    _, command_line = split_ros_arguments(["coop_bag", *ros_args])
    running = running_names(ros_args, [node_name])[node_name]   # as rcl applies them
    return command_line.resolve(running).get(name, (None, ""))[0]
