"""Running the case study through the ROS 2 graph: all nodes in this process
(:func:`run_in_process`) or one OS process per node, started as a user would
(:func:`run_in_processes`).  Both return the simulator's final report and the run's
verdict."""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable

from coop_model.signals import STOP_SIGNALS

from .processes import stop_processes
from .run_options import RunOptions, reference_start_ns, run_verdict

__all__ = ["run_in_process", "run_in_processes", "recorder_command", "recorder_subscribed",
           "stop_on_signals", "STOP", "STALL_TIMEOUT", "RECORDER_NAMESPACE", "RunInterrupted"]

#: wall seconds without a simulated step before a --processes run is declared stalled
STALL_TIMEOUT = 60.0


class RunInterrupted(KeyboardInterrupt):
    """A run that stopped on Ctrl-C and said where (its time, its bag)."""


#: set by SIGINT, SIGTERM or SIGHUP (:func:`stop_on_signals`): the run stops between two callbacks
STOP = threading.Event()


def stop_on_signals() -> Callable[[], None]:
    """SIGINT, SIGTERM and SIGHUP end a run cleanly: they set :data:`STOP`, the run loops raise
    KeyboardInterrupt outside any callback, and their ``finally`` close the recording
    and stop the node processes (a signal raised inside an rclpy callback would kill
    it with a traceback and leave both behind).  Returns what restores the handlers."""
    STOP.clear()
    previous = {signum: signal.signal(signum, lambda *_: STOP.set())
                for signum in STOP_SIGNALS}
    return lambda: [signal.signal(signum, handler) for signum, handler in previous.items()]


def _check_stop() -> None:
    if STOP.is_set():
        raise KeyboardInterrupt


def _progress(total: float, label: str) -> Callable[[float], None]:
    """Called with the simulated time now and then: stops the run on a signal, and
    draws a tqdm bar over simulated time on a terminal."""
    if not sys.stderr.isatty():
        return lambda t: _check_stop()
    from tqdm import tqdm
    bar = tqdm(total=round(total, 3), desc=label, unit="sim s", leave=True,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} sim s [{elapsed}]")

    def update(t: float) -> None:
        _check_stop()
        bar.n = round(min(t, total), 3)
        bar.refresh()
        if t >= total - 1e-9:
            bar.close()
    return update


class _ReferenceListener:
    """A node keeping the newest ``joint_reference`` (for the verdict)."""

    def __init__(self, context=None) -> None:
        from rclpy.node import Node
        from trajectory_msgs.msg import JointTrajectory

        from coop_ros.topics import JOINT_REFERENCE, REFERENCE_QOS
        self.latest = None
        self.node = Node("case_study_reference_listener", context=context,
                         start_parameter_services=False)
        self.node.create_subscription(JointTrajectory, JOINT_REFERENCE,
                                      lambda msg: setattr(self, "latest", msg), REFERENCE_QOS)


def _sim_summary(sim_node: Any, wall: float) -> dict[str, Any]:
    """The in-process simulator's final report, as its diagnostics carry it."""
    return {"missed_commands": sim_node.missed_commands,
            "rejected_commands": sum(sim_node.rejected_commands.values()),
            "saturation_steps": sim_node.saturation_steps,
            "diverged": sim_node.diverged,
            "object_pose": sim_node.simulator.state.object_pose.tolist(),
            "simulated_s": sim_node.simulator.t, "stamp_ns": sim_node.state_stamp_ns, "wall_s": wall}


#: the namespace of this runner's recorder node, which tells its subscriptions apart
#: from those of any other recorder in the ROS domain
RECORDER_NAMESPACE = f"/case_study_{os.getpid()}"


def recorder_command(options: RunOptions, record: Path, parameters_file: Path) -> list[str]:
    """The ``coop_bag record`` command line that records this run into ``record`` (its
    node in :data:`RECORDER_NAMESPACE`); the run's resolved parameters are written to
    ``parameters_file`` for it.  Each value is given as ``--option=value``: a path may
    begin with ``-``."""
    parameters_file.write_text(options.parameters_yaml(), encoding="utf-8")
    argv = [str(Path(sys.executable).with_name("coop_bag")), "record", f"--output={record}",
            f"--law={options.law}", f"--duration={options.duration!r}",
            f"--params-file={parameters_file}"]
    for at, law in options.switches:
        argv += [f"--switch-at={at!r}", f"--switch-to={law}"]
    if options.mode == "lock_step":     # log times on the simulated clock, as in one process
        argv.append("--use-sim-time")
    return argv + ["--ros-args", "-r", f"__ns:={RECORDER_NAMESPACE}"]


def recorder_subscribed(node: Any) -> bool:
    """This runner's recorder has subscribed to ``joint_states``, as ``node`` sees the graph."""
    return any(info.node_namespace == RECORDER_NAMESPACE
               for info in node.get_subscriptions_info_by_topic("/joint_states"))


#: the C library's prctl, looked up here: the child calls it between fork and exec,
#: where loading a library could block on a lock another thread of the runner held
_PRCTL = ctypes.CDLL(None).prctl
_PR_SET_PDEATHSIG = 1


def _exit_on_parent_death() -> None:
    """In the child, before it runs: SIGTERM when the runner dies."""
    _PRCTL(_PR_SET_PDEATHSIG, signal.SIGTERM)


def _recorder_process(options: RunOptions, record: Path, scratch: Path):
    """A ``coop_bag record`` process for a real-time run of this process's graph, and
    what the graph waits for: it has subscribed (it raises when the recorder exited).
    Its own session: a terminal's Ctrl-C reaches the
    runner only, which stops the recorder with SIGTERM (a clean stop once it records,
    a quiet one while it still starts); it gets SIGTERM too if the runner dies."""
    process = subprocess.Popen(recorder_command(options, record, scratch / "parameters.yaml"),
                               stdin=subprocess.DEVNULL, start_new_session=True,
                               preexec_fn=_exit_on_parent_death)

    def subscribed(graph) -> bool:
        if process.poll() is not None:
            raise RuntimeError(f"coop_bag record exited with code {process.returncode} at start")
        return recorder_subscribed(graph.sim_node)
    return process, subscribed


def _stop_recorder(process: subprocess.Popen) -> None:
    """Stop the recorder process: it drains what DDS holds and closes the bag."""
    stop_processes([process], timeout=30.0, signum=signal.SIGTERM)


def _recorder_exit(process: subprocess.Popen, record: Path) -> str:
    return (f"coop_bag record exited with code {process.returncode} "
            f"(coop_bag recover {record} rebuilds what it wrote)")


def _watching(progress: Callable[[float], None],
              failure: Callable[[], str | None]) -> Callable[[float], None]:
    """``progress`` that also ends the run at once when ``failure()`` names why the
    recording stopped (the recorder process died; an in-process recorder's writer
    died or its disk is full)."""
    def update(t: float) -> None:
        reason = failure()
        if reason is not None:
            raise RuntimeError(f"recording failed at t = {t:.3f} s: {reason}")
        progress(t)
    return update


def _finish_recorder(process: subprocess.Popen, record: Path) -> dict[str, int]:
    """Stop the recorder process; the messages it recorded per topic, or RuntimeError
    when it failed."""
    from coop_bag.reader import open_bag

    _stop_recorder(process)
    if process.returncode != 0:
        raise RuntimeError(f"recording failed: {_recorder_exit(process, record)}")
    return open_bag(record).message_counts()


def run_in_process(options: RunOptions, record: Path | None = None,
                   foxglove: bool = False) -> dict[str, Any]:
    """All nodes in this process; returns a summary (the simulator's final report,
    wall time, the verdict, and the messages recorded per topic when recording into
    ``record``, default ``options.record``).  ``foxglove``: with the live bridge
    (:mod:`coop_foxglove.bridge`) in the graph.

    In lock-step the recorder is a node of this process: the simulator waits for
    nothing but the controller, and every message reaches the recorder within its
    step.  In real time it is a ``coop_bag record`` process of its own (as
    ``ros2 bag record`` is): in this process its taking and writing would share the
    1 kHz loop's interpreter lock and make the loop miss commands."""
    from coop_model.loop_settings import LoopSettings

    from .graph import InProcessGraph
    record = record or options.record
    asked = [node for node in ("coop_sim", "coop_controller")
             if LoopSettings.from_parameters(options.node_values(node)).requested]
    if asked:
        print(f"case_study: the loop settings of {' and '.join(asked)} (thread_priority, lock_memory, "
              f"cpu_affinity) apply in a node's own process, not in this runner's graph: run with "
              f"--processes, or the nodes with coop_host", file=sys.stderr)
    recorders = []
    listener: list[_ReferenceListener] = []
    recorder_process, subscribed, scratch = None, None, None
    if record and options.mode == "real_time":
        scratch = tempfile.TemporaryDirectory(prefix="case_study-")   # its parameter file
        recorder_process, subscribed = _recorder_process(options, record, Path(scratch.name))

    def ready(graph) -> bool:       # Ctrl-C while the graph comes up ends the run at once
        _check_stop()
        return subscribed is None or subscribed(graph)

    def recorder(context):
        from coop_bag.recorder import Recorder
        recorders.append(Recorder(record, law=options.law, custom_data=options.recorded_data(),
                                  parameters_yaml=options.parameters_yaml(),
                                  use_sim_time=options.mode == "lock_step",
                                  context=context))
        return recorders[-1]

    def reference_listener(context):
        listener.append(_ReferenceListener(context))
        return listener[-1].node

    def bridge(context):
        from coop_foxglove.bridge import node_factory
        node = node_factory(**options.foxglove)(context)
        print(f"case_study: Foxglove bridge on {node.url}", file=sys.stderr)
        return node

    graph = None
    try:
        graph = InProcessGraph(law=options.law, duration=options.duration,
                               sim=options.overrides("coop_sim", options.sim),
                               ik=options.overrides("coop_ik", options.ik),
                               controller=options.overrides("coop_controller", options.controller),
                               extra_nodes=[reference_listener]
                               + ([recorder] if record and recorder_process is None else [])
                               + ([bridge] if foxglove else []), ready=ready)
        progress = _progress(options.duration, options.label)
        if recorder_process is not None:
            progress = _watching(progress, lambda: None if recorder_process.poll() is None
                                 else _recorder_exit(recorder_process, record))
        elif record:
            progress = _watching(progress, lambda: next(
                (str(r.error) for r in recorders if r.error is not None), None))
        graph.run(options.switches, progress=progress)
        summary = _sim_summary(graph.sim_node, time.monotonic() - graph.started)
        for rec in recorders:
            rec.close()
            if rec.error is not None:
                raise RuntimeError(f"recording failed: {rec.error}")
            summary["recorded"] = rec.message_counts()
        if recorder_process is not None:
            summary["recorded"] = _finish_recorder(recorder_process, record)
        summary["verdict"] = run_verdict(options, summary, listener[0].latest)
    except KeyboardInterrupt:
        for rec in recorders:       # an interrupted run still leaves a complete bag
            rec.close()
        if recorder_process is not None:
            _stop_recorder(recorder_process)
        t = graph.sim_node.simulator.t if graph is not None else 0.0
        print(f"case_study: interrupted at t = {t:.3f} s"
              + (f"; the bag in {record} holds the run so far" if record and record.exists() else ""),
              file=sys.stderr)
        raise RunInterrupted from None
    finally:
        if recorder_process is not None:
            _stop_recorder(recorder_process)
            scratch.cleanup()
        if graph is not None:
            graph.close()
    return summary


def _ros_args(params: dict[str, Any], params_files: list[Path]) -> list[str]:
    args = ["--ros-args"]
    for path in params_files:
        args += ["--params-file", str(path)]
    for name, value in params.items():
        text = str(value).lower() if isinstance(value, bool) else repr(value)
        args += ["-p", f"{name}:={text}"]
    return args


def run_in_processes(options: RunOptions, record: Path | None = None,
                     foxglove: bool = False) -> dict[str, Any]:
    """One OS process per node (the installed executables; ``foxglove``: the bridge
    too); this process drives them through their services and parameters, as a user
    with ``ros2`` would.  Returns the summary of :func:`run_in_process`."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock
    from std_srvs.srv import Trigger
    from trajectory_msgs.msg import JointTrajectory

    from coop_ros.dds import use_project_profile
    from coop_ros.runtime import make_executor
    from coop_ros.topics import JOINT_REFERENCE, REFERENCE_QOS

    bindir = Path(sys.executable).parent
    record = record or options.record
    commands = {
        "coop_ik": ["ik_node", {"use_sim_time": True, **options.ik}],
        "coop_controller": ["controller_node", dict(options.controller)],
        # the runner stops the simulator itself, once it has read its final report
        "coop_sim": ["sim_node", {"autostart": False, "exit_on_finish": False, **options.sim}],
    }
    if foxglove:
        commands["coop_foxglove"] = ["foxglove_bridge", {}]
    if record:
        commands["coop_recorder"] = ["coop_bag", {}]
    processes: dict[str, subprocess.Popen] = {}
    scratch = tempfile.TemporaryDirectory(prefix="case_study-")   # the recorder's parameter file
    use_project_profile()   # before this process's first participant; the nodes inherit it
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("case_study_runner", context=context)
    executor = make_executor(context)
    executor.add_node(node)
    clock = {"t": 0.0}
    node.create_subscription(Clock, "clock", lambda m: clock.__setitem__(
        "t", m.clock.sec + 1e-9 * m.clock.nanosec), QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    simulator: dict[str, str] = {}      # the simulator's latest diagnostics values
    stamp = {"ns": 0}                   # and their stamp: its newest state's
    references: list = []               # the IK's plan is out (the controller latches it too)
    node.create_subscription(JointTrajectory, JOINT_REFERENCE, references.append, REFERENCE_QOS)

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == "coop_sim":
                simulator.update({kv.key: kv.value for kv in status.values})
                stamp["ns"] = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    node.create_subscription(DiagnosticArray, "diagnostics", on_diagnostics,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def wait(future, what: str, timeout: float = 30.0):
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise RuntimeError(f"{what}: no answer after {timeout} s")
            executor.spin_once(timeout_sec=0.05)
            _check_stop()
        return future.result()

    try:
        def launch(names: list[str]) -> None:
            for name in names:
                exe, params = commands[name]
                if exe == "coop_bag":
                    argv = recorder_command(options, record, Path(scratch.name) / "parameters.yaml")
                else:
                    argv = [str(bindir / exe)] + _ros_args(params, options.user_files)
                processes[name] = subprocess.Popen(argv, stdin=subprocess.DEVNULL)

        def come_up(ready: Callable[[], bool], what: str) -> None:
            deadline = time.monotonic() + 60.0
            while not ready():
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the nodes did not come up ({what}) within 60 s")
                for name, process in processes.items():
                    if process.poll() is not None:
                        raise RuntimeError(f"{name} exited with code {process.returncode} at start")
                executor.spin_once(timeout_sec=0.05)
                _check_stop()

        start = node.create_client(Trigger, "/coop_sim/start")

        def graph_up() -> bool:
            return (start.service_is_ready() and node.count_subscribers("/effort_commands") >= 1
                    and node.count_publishers("/effort_commands") >= 1
                    and (not record or recorder_subscribed(node)))
        real_time = options.mode == "real_time"
        # in real time the IK comes last: its motion starts REAL_TIME_LEAD after its plan
        # is out, which must not be before the others are up
        launch([name for name in commands if not (real_time and name == "coop_ik")])
        if real_time:
            come_up(graph_up, "the simulator and the controller")
            launch(["coop_ik"])
        come_up(lambda: graph_up() and bool(references), "with the IK's reference")
        if real_time:       # the motion starts with the run
            motion_ns = reference_start_ns(references[-1])
            while time.time_ns() < motion_ns:
                executor.spin_once(timeout_sec=min(0.05, max(1e-3, (motion_ns - time.time_ns()) * 1e-9)))
                _check_stop()
        else:
            time.sleep(1.0)  # let the controller latch the reference and discovery settle
        started = time.monotonic()
        wait(start.call_async(Trigger.Request()), "starting the simulator")
        progress = _progress(options.duration, options.label)
        pending = list(options.switches)
        setter = node.create_client(SetParameters, "/coop_controller/set_parameters")
        moved = (clock["t"], time.monotonic())
        while clock["t"] < options.duration - 1e-9 and simulator.get("diverged") != "true":
            executor.spin_once(timeout_sec=0.05)
            _check_stop()
            progress(clock["t"])
            if clock["t"] != moved[0]:
                moved = (clock["t"], time.monotonic())
            elif time.monotonic() - moved[1] > STALL_TIMEOUT:
                raise RuntimeError(f"the simulation stalled at t = {clock['t']:.3f} s: no step "
                                   f"for {STALL_TIMEOUT:.0f} s")
            if pending and clock["t"] >= pending[0][0]:
                _, law = pending.pop(0)
                value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=law)
                request = SetParameters.Request(parameters=[ParameterMsg(name="control_law", value=value)])
                result = wait(setter.call_async(request), "switching the law").results[0]
                if not result.successful:
                    raise RuntimeError(f"law switch rejected: {result.reason}")
            for name, process in processes.items():
                if process.poll() is not None and simulator.get("diverged") != "true":
                    raise RuntimeError(f"{name} exited with code {process.returncode} during the run")
        wall = time.monotonic() - started
        progress(options.duration)
        # the simulator's final diagnostics (sent with its last step)
        deadline = time.monotonic() + 5.0
        while simulator.get("finished") != "true" and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            _check_stop()
        if simulator.get("finished") != "true":
            raise RuntimeError("the simulator's final diagnostics did not arrive")
        summary = {"simulated_s": float(simulator.get("simulated_time", clock["t"])), "wall_s": wall,
                   "stamp_ns": stamp["ns"],
                   "missed_commands": int(simulator["missed_commands"]),
                   "rejected_commands": sum(int(v) for k, v in simulator.items()
                                            if k.startswith("rejected_") and v.isdigit()),
                   "saturation_steps": int(simulator.get("saturation_steps", 0)),
                   "diverged": simulator.get("diverged") == "true",
                   "object_pose": [float(v) for v in simulator["object_pose"].split()]}
        summary["verdict"] = run_verdict(options, summary, references[-1] if references else None)
        return summary
    finally:
        stop_processes(processes.values(), timeout=15.0)
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        scratch.cleanup()
