"""The ROS arguments of ``coop_bag record`` and ``coop_bag play``.

As rcl reads them, they run from ``--ros-args`` to the next ``--`` or the end of the
line (``coop_bag record -o run --ros-args -p use_sim_time:=true -- --stop-after 5``),
so a coop_bag option among them is taken for a ROS argument.  They are checked with
rcl's own parser (which, unlike ``rclpy.init``, logs nothing) before anything starts;
its refusal becomes one line.
"""
from __future__ import annotations

from typing import Sequence

from .errors import BagError

__all__ = ["split_ros_args", "check_ros_args", "ROS_ARGS_HELP"]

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


def check_ros_args(ros_args: Sequence[str]) -> None:
    """BagError (one line) unless rcl takes every one of ``ros_args``."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as rcl
    from rclpy.utilities import remove_ros_args

    try:
        remove_ros_args(["coop_bag", *ros_args])
    except rcl.UnknownROSArgsError as exc:
        raise BagError(f"unknown ROS argument(s) {exc}: {ROS_ARGS_HELP}") from None
    except rcl.RCLError as exc:     # its text: the rule, rcl's reason, then C file locations
        reason = str(exc).split("\n")[0].removeprefix("Failed to parse ROS arguments: ")
        raise BagError(f"bad ROS arguments: {reason.split(', at /')[0].strip()}") from None
