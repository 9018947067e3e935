"""``case_study``: run the paper's case study through the ROS 2 graph.

    case_study run --law object_space [--switch-at 1.0 --switch-to joint_space]
                   [--duration 2.0] [--true-radius 0.105] [--params FILE]
                   [--processes] [--record DIR]
    case_study all --bags bags [--force]   # the main job: both laws, recorded and analysed
    case_study sweep --out bags/sweep      # radius errors x gain scales x laws (coop_sweep)

``run`` starts the simulator, IK and controller (by default all in this process on
an events executor; ``--processes``: one OS process per node, as ``ros2 run`` would),
runs the lock-step task and judges it (:mod:`coop_model.verdict`): it exits with 0
when the run passed (complete, finite, every command answered, no saturation, the
object settled at its reference), 2 when it ran but failed its verdict or could not
run, 1 on bad input.  Every input is validated before anything starts or any file is
touched; nothing that exists is replaced without ``--force`` (:mod:`.outputs`).  A
progress bar shows on a terminal and stays quiet otherwise.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from coop_model import schema
from coop_model.parameters import (CaseStudyParameters, ParameterError, check_parameter_file,
                                   load_parameter_file)
from coop_model.verdict import RunFacts, Verdict, VerdictThresholds, judge

from . import outputs
from .processes import stop_processes

__all__ = ["main", "RunOptions", "run_in_process", "run_in_processes"]

LAWS_HELP = "joint_space, object_space, or any installed plug-in law"
#: wall seconds without a simulated step before a --processes run is declared stalled
STALL_TIMEOUT = 60.0
NODES = ("coop_sim", "coop_ik", "coop_controller")


def _finite(value: float, option: str, low: float, high: float, *, strict_low: bool = True) -> float:
    if not math.isfinite(value) or value < low or (strict_low and value == low) or value > high:
        bound = "(" if strict_low else "["
        raise ParameterError(f"{option} must lie in {bound}{low:g}, {high:g}], got {value}")
    return value


class RunOptions:
    """What to run: validated command-line options (nothing is started or written
    here; a bad option or parameter file is a ParameterError naming it)."""

    def __init__(self, law: str, duration: float, true_radius: float | None, params: Path | None,
                 switch_at: float | None, switch_to: str | None, record: Path | None,
                 thresholds: VerdictThresholds = VerdictThresholds()) -> None:
        from coop_control.laws import available_laws
        from coop_ros.parameters import check_values
        laws = available_laws()
        for name in (law, switch_to):
            if name is not None and name not in laws:
                raise ParameterError(f"unknown law {name!r}; known: {', '.join(sorted(laws))}")
        _finite(duration, "--duration", 0.0, 1e6)
        if (switch_at is None) != (switch_to is None):
            raise ParameterError("--switch-at and --switch-to go together")
        if switch_at is not None:
            _finite(switch_at, "--switch-at", 0.0, duration, strict_low=False)
        if true_radius is not None:
            _finite(true_radius, "--true-radius", 0.0, 10.0)
        self.user_file = Path(params) if params else None
        user: dict[str, dict[str, Any]] = {node: {} for node in NODES}
        if self.user_file is not None:
            check_parameter_file(self.user_file)     # unknown sections or keys: refused
            # read every section once: a broken file is an error before anything starts
            user = {node: load_parameter_file(self.user_file, node) for node in NODES}
            for node in NODES:
                check_values(node, user[node], f"parameter file {self.user_file}")
        #: the user's file's values per node (empty without --params), and in force
        self.file_values = user
        self.values = {node: {**schema.defaults(node), **user[node]} for node in NODES}
        self.nominal = CaseStudyParameters.from_parameters(self.values["coop_controller"])
        motion = self.values["coop_ik"]["motion_duration"]
        self.law, self.duration, self.switch_at, self.switch_to = law, duration, switch_at, switch_to
        self.record = Path(record) if record else None
        self.thresholds = thresholds
        self.sim = {"duration": duration, **({"true_radius": true_radius} if true_radius else {})}
        self.ik = {"motion_hold": max(0.0, duration - motion)}
        self.controller = {"control_law": law}

    @property
    def switches(self) -> list[tuple[float, str]]:
        return [] if self.switch_at is None else [(self.switch_at, self.switch_to)]

    @property
    def label(self) -> str:
        """The run's name: the law, or ``law->other@T s`` for a switch."""
        if self.switch_at is None:
            return self.law
        return f"{self.law}->{self.switch_to}@{self.switch_at:.3f}s"

    def recorded_data(self) -> dict[str, str]:
        """What a bag of this run carries besides its law (``coop_bag analyze`` reads it)."""
        from coop_bag.metadata import DURATION_KEY, SWITCHES_KEY
        data = {DURATION_KEY: repr(self.duration)}
        if self.switches:
            data[SWITCHES_KEY] = json.dumps([[t, law] for t, law in self.switches])
        return data

    def overrides(self, node: str, extra: dict[str, Any]) -> dict[str, Any]:
        """The user's parameter file section for ``node`` (if one was given) under ``extra``."""
        return {**self.file_values[node], **extra}


def reference_sample(msg: Any, stamp_ns: int) -> np.ndarray:
    """q_d of a ``joint_reference`` message for a state stamped ``stamp_ns``: the
    controller's rule (the sample round((t - t0) / dt), held outside the plan)."""
    offsets = [p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec for p in msg.points]
    t0 = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec + offsets[0]
    dt = (offsets[1] - offsets[0]) if len(offsets) > 1 else 1
    k = min(max(int(round((stamp_ns - t0) / dt)), 0), len(offsets) - 1)
    return np.array(msg.points[k].positions, dtype=float)


def run_verdict(options: RunOptions, summary: dict[str, Any], reference: Any | None) -> Verdict:
    """Judge a finished run from the simulator's final report (``summary``) and the
    IK's reference: the object error is the final one, x_d(t_end) - x(t_end), x_d the
    nominal kinematics of the reference (as ``coop_bag analyze`` takes it, which
    judges a bag by the mean over its last 0.2 s instead)."""
    from coop_bag.analysis import desired_object_pose, wrap
    from coop_model import CooperativeModel
    pose = summary.get("object_pose")
    error = None
    if pose is not None and reference is not None and reference.points:
        q_d = reference_sample(reference, int(round(summary["simulated_s"] * 1e9)))
        desired = desired_object_pose(q_d[None, :], CooperativeModel.from_parameters(options.nominal))[0]
        error = desired - np.asarray(pose, dtype=float)
        error[2] = float(wrap(error[2]))
    finite = bool(np.all(np.isfinite(pose))) if pose is not None else True
    facts = RunFacts(requested_duration=options.duration, simulated_s=summary["simulated_s"],
                     steady_object_error=None if error is None else error.tolist(),
                     missed_commands=int(summary.get("missed_commands", 0)),
                     saturation_steps=int(summary.get("saturation_steps", 0)),
                     diverged=bool(summary.get("diverged", False)), finite=finite)
    return judge(facts, options.thresholds)


def _progress(total: float, label: str) -> Callable[[float], None]:
    """A tqdm bar over simulated time on a terminal; nothing otherwise."""
    if not sys.stderr.isatty():
        return lambda t: None
    from tqdm import tqdm
    bar = tqdm(total=round(total, 3), desc=label, unit="sim s", leave=True,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} sim s [{elapsed}]")

    def update(t: float) -> None:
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
            "simulated_s": sim_node.simulator.t, "wall_s": wall}


def run_in_process(options: RunOptions, record: Path | None = None) -> dict[str, Any]:
    """All nodes in this process; returns a summary (the simulator's final report,
    wall time, the verdict, and the messages recorded per topic when recording into
    ``record``, default ``options.record``)."""
    from .graph import InProcessGraph
    record = record or options.record
    recorders = []
    listener: list[_ReferenceListener] = []

    def recorder(context):
        from coop_bag.recorder import Recorder
        recorders.append(Recorder(record, law=options.law, custom_data=options.recorded_data(),
                                  use_sim_time=True, context=context))
        return recorders[-1]

    def reference_listener(context):
        listener.append(_ReferenceListener(context))
        return listener[-1].node

    graph = InProcessGraph(law=options.law, duration=options.duration,
                           sim=options.overrides("coop_sim", options.sim),
                           ik=options.overrides("coop_ik", options.ik),
                           controller=options.overrides("coop_controller", options.controller),
                           extra_nodes=[reference_listener] + ([recorder] if record else []))
    try:
        started = time.monotonic()
        graph.run(options.switches, progress=_progress(options.duration, options.label))
        summary = _sim_summary(graph.sim_node, time.monotonic() - started)
        for rec in recorders:
            rec.close()
            if rec.error is not None:
                raise RuntimeError(f"recording failed: {rec.error}")
            summary["recorded"] = rec.message_counts()
        summary["verdict"] = run_verdict(options, summary, listener[0].latest)
    finally:
        graph.close()
    return summary


def _ros_args(params: dict[str, Any], params_file: Path | None) -> list[str]:
    args = ["--ros-args"]
    if params_file is not None:
        args += ["--params-file", str(params_file)]
    for name, value in params.items():
        text = str(value).lower() if isinstance(value, bool) else repr(value)
        args += ["-p", f"{name}:={text}"]
    return args


def run_in_processes(options: RunOptions, record: Path | None = None) -> dict[str, Any]:
    """One OS process per node (the installed executables); this process drives them
    through their services and parameters, as a user with ``ros2`` would.  Returns
    the summary of :func:`run_in_process`."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from std_srvs.srv import Trigger
    from trajectory_msgs.msg import JointTrajectory

    from coop_ros.runtime import make_executor
    from coop_ros.topics import JOINT_REFERENCE, REFERENCE_QOS

    bindir = Path(sys.executable).parent
    record = record or options.record
    user_file = options.user_file
    commands = {
        "coop_ik": ["ik_node", {"use_sim_time": True, **options.ik}],
        "coop_controller": ["controller_node", dict(options.controller)],
        "coop_sim": ["sim_node", {"autostart": False, **options.sim}],
    }
    if record:
        commands["coop_recorder"] = ["coop_bag", {}]
    processes: dict[str, subprocess.Popen] = {}
    context = Context()
    rclpy.init(context=context)
    node = Node("case_study_runner", context=context)
    executor = make_executor(context)
    executor.add_node(node)
    clock = {"t": 0.0}
    node.create_subscription(Clock, "clock", lambda m: clock.__setitem__(
        "t", m.clock.sec + 1e-9 * m.clock.nanosec), QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    simulator: dict[str, str] = {}      # the simulator's latest diagnostics values
    references: list = []               # the IK's plan is out (the controller latches it too)
    node.create_subscription(JointTrajectory, JOINT_REFERENCE, references.append, REFERENCE_QOS)

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == "coop_sim":
                simulator.update({kv.key: kv.value for kv in status.values})
    node.create_subscription(DiagnosticArray, "diagnostics", on_diagnostics,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def wait(future, what: str, timeout: float = 30.0):
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise RuntimeError(f"{what}: no answer after {timeout} s")
            executor.spin_once(timeout_sec=0.05)
        return future.result()

    try:
        for name, (exe, params) in commands.items():
            if exe == "coop_bag":
                argv = [str(bindir / exe), "record", "--output", str(record), "--law", options.law,
                        "--duration", repr(options.duration)]
                for at, law in options.switches:
                    argv += ["--switch-at", repr(at), "--switch-to", law]
            else:
                argv = [str(bindir / exe)] + _ros_args(params, user_file)
            processes[name] = subprocess.Popen(argv, stdin=subprocess.DEVNULL)
        start = node.create_client(Trigger, "/coop_sim/start")
        deadline = time.monotonic() + 60.0
        while not (start.service_is_ready() and node.count_subscribers("/effort_commands") >= 1
                   and node.count_publishers("/effort_commands") >= 1 and references
                   and (not record or node.count_subscribers("/joint_states") >= 2)):
            if time.monotonic() > deadline:
                raise RuntimeError("the nodes did not come up (with the IK's reference) within 60 s")
            for name, process in processes.items():
                if process.poll() is not None:
                    raise RuntimeError(f"{name} exited with code {process.returncode} at start")
            executor.spin_once(timeout_sec=0.05)
        time.sleep(1.0)  # let the controller latch the reference and discovery settle
        started = time.monotonic()
        wait(start.call_async(Trigger.Request()), "starting the simulator")
        progress = _progress(options.duration, options.label)
        pending = list(options.switches)
        setter = node.create_client(SetParameters, "/coop_controller/set_parameters")
        moved = (clock["t"], time.monotonic())
        while clock["t"] < options.duration - 1e-9 and simulator.get("diverged") != "true":
            executor.spin_once(timeout_sec=0.05)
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
        if simulator.get("finished") != "true":
            raise RuntimeError("the simulator's final diagnostics did not arrive")
        summary = {"simulated_s": float(simulator.get("simulated_time", clock["t"])), "wall_s": wall,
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


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="case_study", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the case study for one law (or a switch)")
    run.add_argument("--law", default="object_space", help=LAWS_HELP)
    run.add_argument("--switch-at", type=float, help="simulated time of a law switch [s]")
    run.add_argument("--switch-to", help="law to switch to at --switch-at")
    run.add_argument("--record", type=Path, help="record every topic into this new bag directory")
    _common(run)
    every = sub.add_parser("all", help="the main job: both laws, recorded and analysed")
    every.add_argument("--bags", type=Path, default=Path("bags"), help="output directory")
    every.add_argument("--laws", nargs="+", default=["joint_space", "object_space"], help=LAWS_HELP)
    every.add_argument("--force", action="store_true",
                       help="replace the bags and results of an earlier run in --bags (only "
                            "bag directories and metrics.json, report.md, *.png are replaced)")
    _common(every)
    sub.add_parser("sweep", help="sweep radius errors and gain scales for every law "
                   "(see case_study sweep --help)", add_help=False)
    return parser


def _common(parser: argparse.ArgumentParser) -> None:
    defaults = VerdictThresholds()
    parser.add_argument("--duration", type=float, default=2.0, help="simulated seconds (default 2)")
    parser.add_argument("--true-radius", type=float, help="radius of the simulated object [m]")
    parser.add_argument("--params", type=Path, help="a ROS 2 parameter file (default: the project's)")
    parser.add_argument("--processes", action="store_true", help="one OS process per node")
    verdict = parser.add_argument_group("verdict (a run outside these limits fails: exit 2)")
    verdict.add_argument("--position-tolerance", type=float, default=defaults.position_tolerance,
                         help="largest final object position error [m] (default %(default)s)")
    verdict.add_argument("--orientation-tolerance", type=float,
                         default=defaults.orientation_tolerance,
                         help="largest final object yaw error [rad] (default %(default)s)")
    verdict.add_argument("--max-missed-commands", type=int, default=defaults.max_missed_commands,
                         help="states the simulator may step on its fallback (default %(default)s)")
    verdict.add_argument("--max-saturation-steps", type=int, default=defaults.max_saturation_steps,
                         help="steps whose command may exceed the effort limit (default %(default)s)")


def _thresholds(args: argparse.Namespace) -> VerdictThresholds:
    try:
        return VerdictThresholds(position_tolerance=args.position_tolerance,
                                 orientation_tolerance=args.orientation_tolerance,
                                 max_missed_commands=args.max_missed_commands,
                                 max_saturation_steps=args.max_saturation_steps)
    except ValueError as exc:
        raise ParameterError(str(exc).replace("verdict threshold '", "--").replace("_", "-")
                             .replace("' must", " must")) from None


def _plan_all(args: argparse.Namespace) -> list[tuple[RunOptions, Path]]:
    """Validate everything ``all`` will do before anything is written: the laws (known,
    distinct, plain names), the options and the parameter file once per law, and the
    outputs (nothing replaced without --force, and only our own)."""
    if not args.laws:
        raise ParameterError("--laws needs at least one law")
    if len(set(args.laws)) != len(args.laws):
        raise ParameterError(f"--laws names a law twice: {' '.join(args.laws)}")
    out: Path = args.bags
    thresholds = _thresholds(args)
    plans = []
    for law in args.laws:
        final = outputs.child_path(out, law, "law")
        options = RunOptions(law, args.duration, args.true_radius, args.params, None, None, final,
                             thresholds)
        outputs.check_replaceable(final, args.force)
        plans.append((options, final))
    if out.is_dir():
        for entry in out.iterdir():
            if entry.name in outputs.ANALYSIS_FILES or entry.suffix == ".png":
                outputs.check_replaceable(entry, args.force)
    outputs.check_writable_directory(out, "--bags")
    return plans


def _run_all(args: argparse.Namespace) -> int:
    from coop_bag.analysis import analyze
    plans = _plan_all(args)
    out: Path = args.bags
    out.mkdir(parents=True, exist_ok=True)
    runner = run_in_processes if args.processes else run_in_process
    bags, failed = [], []
    for options, final in plans:
        staging = outputs.staging_path(final)
        try:
            summary = runner(options, record=staging)
        except BaseException:
            if staging.exists():
                print(f"case_study: the partial recording of {options.law} is kept in {staging}",
                      file=sys.stderr)
            raise
        outputs.commit(staging, final)
        verdict: Verdict = summary["verdict"]
        print(f"{options.label}: {summary['simulated_s']:.3f} s simulated in "
              f"{summary['wall_s']:.1f} s wall: {verdict.summary()}")
        bags.append(final)
    document = analyze(bags, out, thresholds=plans[0][0].thresholds)
    report = (out / "report.md").read_text()
    print(report.split("\n## Runs")[0].strip())
    print(f"\nbags, metrics.json, report.md and figures in {out}/")
    for name, entry in document["laws"].items():
        if not entry.get("verdict", {}).get("passed", False):
            failed.append(f"{name}: {entry.get('verdict', {}).get('status', 'no verdict')}")
    if failed:
        print(f"case_study: {len(failed)} of {len(bags)} runs failed their verdict: "
              f"{'; '.join(failed)}", file=sys.stderr)
        return 2
    return 0


def _run_one(args: argparse.Namespace) -> int:
    options = RunOptions(args.law, args.duration, args.true_radius, args.params,
                         args.switch_at, args.switch_to, args.record, _thresholds(args))
    if options.record is not None:
        outputs.check_new_directory(options.record, "--record")
    summary = (run_in_processes if args.processes else run_in_process)(options)
    verdict: Verdict = summary["verdict"]
    missed = summary.get("missed_commands", 0)
    print(f"case study ({options.label}): {summary['simulated_s']:.3f} s simulated in "
          f"{summary['wall_s']:.2f} s wall (real-time factor "
          f"{summary['simulated_s'] / max(summary['wall_s'], 1e-9):.2f})"
          + (f", {missed} missed commands" if missed else "") + f": {verdict.summary()}")
    return 0 if verdict.passed else 2


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``case_study`` (``ros2 run coop_bringup case_study``)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["sweep"]:
        from .sweep import main_sweep
        return main_sweep(argv[1:])
    args = _parser().parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from coop_bag.errors import BagError
    try:
        return _run_all(args) if args.command == "all" else _run_one(args)
    except (ParameterError, ValueError) as exc:
        print(f"case_study: error: {exc}", file=sys.stderr)
        return 1
    except (RuntimeError, TimeoutError, OSError, BagError) as exc:
        print(f"case_study: run failed: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("case_study: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
