"""``case_study``: run the paper's case study through the ROS 2 graph.

    case_study run --law object_space [--switch-at 1.0 --switch-to joint_space]
                   [--duration 2.0] [--true-radius 0.105] [--params FILE]
                   [--processes] [--record DIR]
    case_study all --bags bags          # the main job: both laws, recorded and analysed
    case_study sweep --out bags/sweep   # radius errors x gain scales x laws (coop_sweep)

``run`` starts the simulator, IK and controller (by default all in this process on
an events executor; ``--processes``: one OS process per node, as ``ros2 run`` would),
runs the lock-step task and exits with 0 when it ran to the end with every command
answered, 2 when commands were missed or the run failed, 1 on bad input.  A progress
bar shows on a terminal and stays quiet otherwise.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

from coop_model.parameters import (ParameterError, default_parameter_file, load_parameter_file,
                                   require_scalar)

from .processes import stop_processes

__all__ = ["main", "RunOptions", "run_in_process", "run_in_processes"]

LAWS_HELP = "joint_space, object_space, or any installed plug-in law"


class RunOptions:
    """What to run: validated command-line options."""

    def __init__(self, law: str, duration: float, true_radius: float | None, params: Path | None,
                 switch_at: float | None, switch_to: str | None, record: Path | None) -> None:
        from coop_control.laws import available_laws
        laws = available_laws()
        for name in (law, switch_to):
            if name is not None and name not in laws:
                raise ParameterError(f"unknown law {name!r}; known: {', '.join(sorted(laws))}")
        if not (duration > 0.0 and duration < 1e6):
            raise ParameterError(f"--duration must be positive and below 1e6 s, got {duration}")
        if (switch_at is None) != (switch_to is None):
            raise ParameterError("--switch-at and --switch-to go together")
        if switch_at is not None and not 0.0 <= switch_at <= duration:
            raise ParameterError(f"--switch-at must lie in [0, {duration}], got {switch_at}")
        if true_radius is not None and not true_radius > 0.0:
            raise ParameterError(f"--true-radius must be positive, got {true_radius}")
        self.params_file = Path(params) if params else default_parameter_file()
        # read every section once: a broken file is an error before anything starts
        self.file_values = {node: load_parameter_file(self.params_file, node)
                            for node in ("coop_sim", "coop_ik", "coop_controller")}
        motion = require_scalar(self.file_values["coop_ik"], "duration")
        self.law, self.duration, self.switch_at, self.switch_to = law, duration, switch_at, switch_to
        self.record = Path(record) if record else None
        self.sim = {"duration": duration, **({"true_radius": true_radius} if true_radius else {})}
        self.ik = {"hold": max(0.0, duration - motion)}
        self.controller = {"control_law": law}

    @property
    def switches(self) -> list[tuple[float, str]]:
        return [] if self.switch_at is None else [(self.switch_at, self.switch_to)]

    def overrides(self, node: str, extra: dict[str, Any]) -> dict[str, Any]:
        """The user's parameter file section for ``node`` (if one was given) under ``extra``."""
        user = self.file_values[node] if self.params_file != default_parameter_file() else {}
        return {**user, **extra}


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


def run_in_process(options: RunOptions) -> dict[str, Any]:
    """All nodes in this process; returns a summary (missed commands, wall time, and
    the messages recorded per topic when recording)."""
    from .graph import InProcessGraph
    recorders = []

    def recorder(context):
        from coop_bag.recorder import Recorder
        recorders.append(Recorder(options.record, law=options.law, use_sim_time=True, context=context))
        return recorders[-1]

    graph = InProcessGraph(law=options.law, duration=options.duration,
                           sim=options.overrides("coop_sim", options.sim),
                           ik=options.overrides("coop_ik", options.ik),
                           controller=options.overrides("coop_controller", options.controller),
                           extra_nodes=[recorder] if options.record else [])
    try:
        started = time.monotonic()
        graph.run(options.switches, progress=_progress(options.duration, options.law))
        wall = time.monotonic() - started
        summary = {"missed_commands": graph.sim_node.missed_commands,
                   "rejected_commands": sum(graph.sim_node.rejected_commands.values()),
                   "simulated_s": graph.sim_node.simulator.t, "wall_s": wall}
        for rec in recorders:
            rec.close()
            if rec.error is not None:
                raise RuntimeError(f"recording failed: {rec.error}")
            summary["recorded"] = rec.message_counts()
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


def run_in_processes(options: RunOptions) -> dict[str, Any]:
    """One OS process per node (the installed executables); this process drives them
    through their services and parameters, as a user with ``ros2`` would."""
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

    from coop_ik.ik_node import REFERENCE_QOS
    from coop_model.ros_support import make_executor

    bindir = Path(sys.executable).parent
    user_file = options.params_file if options.params_file != default_parameter_file() else None
    commands = {
        "coop_ik": ["ik_node", {"use_sim_time": True, **options.ik}],
        "coop_controller": ["controller_node", dict(options.controller)],
        "coop_sim": ["sim_node", {"autostart": False, **options.sim}],
    }
    if options.record:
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
    node.create_subscription(JointTrajectory, "joint_reference", references.append, REFERENCE_QOS)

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
                argv = [str(bindir / exe), "record", "--output", str(options.record), "--law", options.law]
            else:
                argv = [str(bindir / exe)] + _ros_args(params, user_file)
            processes[name] = subprocess.Popen(argv, stdin=subprocess.DEVNULL)
        start = node.create_client(Trigger, "/coop_sim/start")
        deadline = time.monotonic() + 60.0
        while not (start.service_is_ready() and node.count_subscribers("/effort_commands") >= 1
                   and node.count_publishers("/effort_commands") >= 1 and references
                   and (not options.record or node.count_subscribers("/joint_states") >= 2)):
            if time.monotonic() > deadline:
                raise RuntimeError("the nodes did not come up (with the IK's reference) within 60 s")
            for name, process in processes.items():
                if process.poll() is not None:
                    raise RuntimeError(f"{name} exited with code {process.returncode} at start")
            executor.spin_once(timeout_sec=0.05)
        time.sleep(1.0)  # let the controller latch the reference and discovery settle
        started = time.monotonic()
        wait(start.call_async(Trigger.Request()), "starting the simulator")
        progress = _progress(options.duration, options.law)
        pending = list(options.switches)
        setter = node.create_client(SetParameters, "/coop_controller/set_parameters")
        while clock["t"] < options.duration - 1e-9:
            executor.spin_once(timeout_sec=0.05)
            progress(clock["t"])
            if pending and clock["t"] >= pending[0][0]:
                _, law = pending.pop(0)
                value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=law)
                request = SetParameters.Request(parameters=[ParameterMsg(name="control_law", value=value)])
                result = wait(setter.call_async(request), "switching the law").results[0]
                if not result.successful:
                    raise RuntimeError(f"law switch rejected: {result.reason}")
            for name, process in processes.items():
                if process.poll() is not None:
                    raise RuntimeError(f"{name} exited with code {process.returncode} during the run")
        wall = time.monotonic() - started
        progress(options.duration)
        # the simulator's final diagnostics (sent with its last step)
        deadline = time.monotonic() + 5.0
        while simulator.get("finished") != "true" and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if simulator.get("finished") != "true":
            raise RuntimeError("the simulator's final diagnostics did not arrive")
        return {"simulated_s": clock["t"], "wall_s": wall,
                "missed_commands": int(simulator["missed_commands"])}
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
    run.add_argument("--record", type=Path, help="record every topic into this bag directory")
    _common(run)
    every = sub.add_parser("all", help="the main job: both laws, recorded and analysed")
    every.add_argument("--bags", type=Path, default=Path("bags"), help="output directory")
    every.add_argument("--laws", nargs="+", default=["joint_space", "object_space"], help=LAWS_HELP)
    _common(every)
    sub.add_parser("sweep", help="sweep radius errors and gain scales for every law "
                   "(see case_study sweep --help)", add_help=False)
    return parser


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=2.0, help="simulated seconds (default 2)")
    parser.add_argument("--true-radius", type=float, help="radius of the simulated object [m]")
    parser.add_argument("--params", type=Path, help="a ROS 2 parameter file (default: the project's)")
    parser.add_argument("--processes", action="store_true", help="one OS process per node")


def _run_all(args: argparse.Namespace) -> int:
    from coop_bag.analysis import analyze
    out: Path = args.bags
    out.mkdir(parents=True, exist_ok=True)
    bags = []
    missed = 0
    for law in args.laws:
        bag = out / law
        if bag.exists():
            shutil.rmtree(bag)
        options = RunOptions(law, args.duration, args.true_radius, args.params, None, None, bag)
        summary = (run_in_processes if args.processes else run_in_process)(options)
        missed += summary.get("missed_commands", 0)
        print(f"{law}: {summary['simulated_s']:.3f} s simulated in {summary['wall_s']:.1f} s wall"
              f"{'' if not summary.get('missed_commands') else ', missed ' + str(summary['missed_commands'])}")
        bags.append(bag)
    analyze(bags, out)
    report = (out / "report.md").read_text()
    print(report.split("\n## Runs")[0].strip())
    print(f"\nbags, metrics.json, report.md and figures in {out}/")
    if missed:
        print(f"case_study: warning: {missed} commands were missed (the simulator applied its "
              f"fallback): the runs are not the paper's", file=sys.stderr)
        return 2
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``case_study`` (``ros2 run coop_bringup case_study``)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["sweep"]:
        from .sweep import main_sweep
        return main_sweep(argv[1:])
    args = _parser().parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        if args.command == "all":
            return _run_all(args)
        options = RunOptions(args.law, args.duration, args.true_radius, args.params,
                             args.switch_at, args.switch_to, args.record)
        summary = (run_in_processes if args.processes else run_in_process)(options)
    except (ParameterError, ValueError) as exc:
        print(f"case_study: error: {exc}", file=sys.stderr)
        return 1
    except (RuntimeError, TimeoutError, OSError) as exc:
        print(f"case_study: run failed: {exc}", file=sys.stderr)
        return 2
    missed = summary.get("missed_commands", 0)
    print(f"case study ({args.law}{', switch to ' + args.switch_to if args.switch_to else ''}): "
          f"{summary['simulated_s']:.3f} s simulated in {summary['wall_s']:.2f} s wall "
          f"(real-time factor {summary['simulated_s'] / summary['wall_s']:.2f})"
          + (f", {missed} missed commands" if missed else ""))
    return 2 if missed else 0


if __name__ == "__main__":
    raise SystemExit(main())
