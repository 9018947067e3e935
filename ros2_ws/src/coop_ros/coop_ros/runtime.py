"""A node's ``main`` and the executor loop.

Why ``spin_once`` in a loop rather than ``executor.spin()``: with the Jazzy wheels'
``rclpy.experimental.EventsExecutor``, ``spin()`` keeps the interpreter lock while it
waits, so timers stop firing and Python signal handlers never run.  ``spin_once``
with a timeout returns to Python between events: timers keep their period and
Ctrl-C works.
"""
from __future__ import annotations

import gc
import signal
import sys
import threading
from typing import Callable

import rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from coop_model.command_line import split_ros_arguments
from coop_model.parameters import ParameterError, check_parameter_file

from .dds import use_project_profile
from .parameters import register_command_line

__all__ = ["make_executor", "spin_until", "run_node", "ros_argument_error"]


def make_executor(context=None):
    """The events executor (several times cheaper per message than the default one)."""
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def spin_until(executor, stop: Callable[[], bool], context=None, timeout: float = 0.02) -> None:
    """Run callbacks in this thread until ``stop()`` is true or the context shuts down."""
    while not stop() and rclpy.ok(context=context):
        executor.spin_once(timeout_sec=timeout)


def _one_line(exc: BaseException) -> str:
    """An rcl error as one line (its text carries a C backtrace after the message)."""
    text = str(exc).strip().splitlines()
    return text[0].rstrip(",. ") if text else type(exc).__name__


def ros_argument_error(exc: BaseException, args: list[str]) -> str:
    """One line for rcl's refusal of ``args`` (an unknown flag, a malformed rule)."""
    if type(exc).__name__ == "UnknownROSArgsError":
        unknown = [a for a in args if a.startswith("-") and a in str(exc)]
        return (f"unknown ROS argument(s) {', '.join(unknown) or _one_line(exc)} (known: "
                f"-p name:=value, --params-file FILE, -r from:=to, --log-level LEVEL, -e ENCLAVE)")
    return f"bad ROS arguments: {_one_line(exc)}"


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Create the node, spin it until SIGINT/SIGTERM, shut down cleanly.

    The command line's ``--params-file`` files are checked first (readable, YAML, no
    unknown section or key) and its parameters resolved (files, then -p)
    (:func:`declare_parameters`).  Returns 0 on a clean exit, 1 when the node cannot
    start (a bad parameter, file or ROS argument: one line names it); a node that sets
    its attribute ``exit_code`` (not None) ends the process with that status.
    """
    argv = list(sys.argv if args is None else args)
    try:
        rcl_args, command_line = split_ros_arguments(argv)
        for path in command_line.files:
            check_parameter_file(path)
    except ParameterError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    try:
        extra = rclpy.utilities.remove_ros_args(rcl_args)[1:]
    except Exception as exc:  # rcl's argument parser: malformed ROS arguments
        print(f"error: {ros_argument_error(exc, rcl_args)}", file=sys.stderr)
        return 1
    if extra:
        print(f"error: unexpected argument(s) {' '.join(extra)}: a node takes its settings as "
              f"ROS arguments, e.g. --ros-args -p duration:=1.0 (see docs/parameters.md)",
              file=sys.stderr)
        return 1
    use_project_profile()
    try:
        rclpy.init(args=rcl_args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rcl's UnknownROSArgsError / RCLError: bad ROS arguments
        print(f"error: {ros_argument_error(exc, rcl_args)}", file=sys.stderr)
        return 1
    register_command_line(rclpy.get_default_context(), command_line)
    stopping = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stopping.set())
    try:
        try:
            node = factory()
        except (ParameterError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        executor = make_executor()
        executor.add_node(node)
        # what start-up built is permanent: freezing it keeps full collections (which
        # would walk it and cost 1 kHz periods) off the hot path
        gc.freeze()
        try:
            spin_until(executor, lambda: stopping.is_set() or getattr(node, "exit_code", None) is not None)
        finally:
            executor.remove_node(node)
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return int(getattr(node, "exit_code", None) or 0)
