"""A node's ``main`` and the executor loop.

Why ``spin_once`` in a loop rather than ``executor.spin()``: with the Jazzy wheels'
``rclpy.experimental.EventsExecutor``, ``spin()`` keeps the interpreter lock while it
waits, so timers stop firing and Python signal handlers never run.  ``spin_once``
with a timeout returns to Python between events: timers keep their period and
Ctrl-C works.

The loop settings (``thread_priority``, ``lock_memory``, ``cpu_affinity`` of a node's
section, :mod:`coop_model.loop_settings`) are applied by :func:`run_nodes` only (a
node's own process, or ``coop_host``'s nodes), to the thread that then spins: nodes
created in another process's executor (the in-process graph, the tests) are never
given them.
"""
from __future__ import annotations

import gc
import signal
import sys
import threading
from typing import Callable, Sequence

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from coop_model.signals import STOP_SIGNALS
from coop_model.command_line import CommandLineParameters, running_names, split_ros_arguments
from coop_model.loop_settings import LoopSettings, describe_thread
from coop_model.parameters import ParameterError, check_parameter_file

from .dds import use_project_profile
from .parameters import check_hosted_assignments, register_command_line

__all__ = ["make_executor", "on_first_spin", "spin_until", "run_node", "run_nodes", "ros_argument_error",
           "apply_node_loop_settings"]


def make_executor(context=None):
    """The events executor (several times cheaper per message than the default one)."""
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def on_first_spin(node: Node, callback: Callable[[], None]) -> None:
    """Run ``callback`` once, in the first spin of ``node``'s executor after now (a
    one-shot timer on the steady clock, so that a node on simulated time, whose clock
    stands still before the simulator runs, gets it too).  What a node starts at its
    first spin starts when the whole process is up: in a process hosting several nodes
    (``coop_host``), once they all exist."""
    def once() -> None:
        node.destroy_timer(timer)
        callback()
    timer = node.create_timer(0.0, once, clock=Clock(clock_type=ClockType.STEADY_TIME))


def spin_until(executor, stop: Callable[[], bool], context=None, timeout: float = 0.02) -> None:
    """Run callbacks in this thread until ``stop()`` is true or the context shuts down.

    Never a busy wait, so that it is safe at real-time priority (``thread_priority``):
    ``spin_once(timeout)`` sleeps on the events queue's condition variable until an event
    or the timeout (an idle loop at SCHED_FIFO uses no measurable CPU,
    tests/test_loop_settings.py); ``timeout`` only bounds how late ``stop()`` is noticed.
    A timeout of 0 would poll, and a polling SCHED_FIFO thread leaves the rest of its
    core the kernel's RT-throttling share (5 % here): refused.
    """
    if not timeout > 0.0:
        raise ValueError(f"spin_until needs a timeout > 0 (a blocking wait), got {timeout!r}")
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


def _loop_settings(node: Node) -> LoopSettings | None:
    """``node``'s loop settings, if it declares them."""
    if not all(node.has_parameter(name) for name in LoopSettings.NAMES):
        return None
    return LoopSettings.from_parameters({name: node.get_parameter(name).value
                                         for name in LoopSettings.NAMES})


def apply_node_loop_settings(nodes: Sequence[Node]) -> LoopSettings | None:
    """Apply the loop settings of ``nodes`` (their parameters ``thread_priority``,
    ``lock_memory``, ``cpu_affinity``, where they declare them) to the calling thread,
    which must be the one that spins them all; each setting the system does not permit
    is one warning line on the first node's log, and the nodes run on without it.
    Several nodes share the thread's settings (:meth:`LoopSettings.merged`; nodes asking
    for different cores: ValueError).  Returns the settings applied (None: no node has any)."""
    declared = {node.get_name(): s for node in nodes if (s := _loop_settings(node)) is not None}
    if not declared:
        return None
    settings = LoopSettings.merged(declared)
    if settings.requested:
        logger = nodes[0].get_logger()
        for warning in settings.apply():
            logger.warning(warning)
        logger.info(f"loop settings: spinning thread {describe_thread()}"
                    + (f" (for {', '.join(declared)})" if len(nodes) > 1 else ""))
    return settings


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """:func:`run_nodes` of one node: its process's ``main``."""
    return run_nodes([factory], args)


def run_nodes(factories: Sequence[Callable[[], Node]], args: list[str] | None = None,
              hosted: Sequence[str] = (),
              preflight: Callable[[CommandLineParameters, list[str]], None] | None = None) -> int:
    """Create the nodes, spin them on one events executor in this thread until
    SIGINT, SIGTERM or SIGHUP, shut down cleanly.

    The command line's ``--params-file`` files are checked first (readable, YAML, no
    unknown section or key) and its parameters resolved (files, then -p)
    (:func:`declare_parameters`); ``hosted``: the schema sections of several nodes
    sharing the process (``coop_host``), a ``-p`` then applies to each that declares
    it; ``preflight(command_line, ros_arguments)`` checks them further before any node
    exists (ParameterError).  Returns 0 on a clean exit, 1 when a node cannot start (a
    bad parameter, file or ROS argument: one line names it); once a node sets its attribute ``exit_code``
    (not None) the process ends with the largest status set; on a signal, each node's
    method ``interrupted()``, if it has one, runs before the nodes are destroyed.  The
    nodes' loop settings are applied to this thread before it spins
    (:func:`apply_node_loop_settings`; after the nodes and their executor exist, so
    DDS's threads keep the default policy).
    """
    argv = list(sys.argv if args is None else args)
    try:
        rcl_args, command_line = split_ros_arguments(argv)
        for path in command_line.files:
            check_parameter_file(path)
        if hosted:
            check_hosted_assignments(command_line, hosted, running_names(rcl_args, hosted))
        if preflight is not None:
            preflight(command_line, rcl_args)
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
    register_command_line(rclpy.get_default_context(), command_line, hosted=bool(hosted))
    stopping = threading.Event()
    for signum in STOP_SIGNALS:
        signal.signal(signum, lambda *_: stopping.set())
    nodes: list[Node] = []
    executor = None
    try:
        try:
            for factory in factories:
                nodes.append(factory())
            executor = make_executor()
            for node in nodes:
                executor.add_node(node)
            apply_node_loop_settings(nodes)
        except (ParameterError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        # what start-up built is permanent: freezing it keeps full collections (which
        # would walk it and cost 1 kHz periods) off the hot path
        gc.freeze()
        spin_until(executor, lambda: stopping.is_set() or any(
            getattr(node, "exit_code", None) is not None for node in nodes))
        if stopping.is_set():
            for node in nodes:
                if hasattr(node, "interrupted"):
                    node.interrupted()
    finally:
        for node in nodes:
            if executor is not None:
                executor.remove_node(node)
            node.destroy_node()
        rclpy.try_shutdown()
    return max((int(getattr(node, "exit_code", None) or 0) for node in nodes), default=0)
