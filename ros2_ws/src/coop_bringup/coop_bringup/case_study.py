"""``case_study``: run the paper's case study through the ROS 2 graph.

    case_study run --law object_space [--switch-at 1.0 --switch-to joint_space]
                   [--duration 2.0] [--true-radius 0.105] [--params FILE ...]
                   [--mode real_time] [--processes] [--record DIR] [--foxglove]
    case_study all --bags bags [--force]   # the main job: both laws, recorded, analysed, animated
    case_study sweep --out bags/sweep      # radius errors x gain scales x laws (coop_sweep)
    case_study modes [--laws ...] [--gain-scales 0.5 1 2] [--json OUT]   # the loop linearized at the goal

``run`` starts the simulator, IK and controller (by default all in this process on
an events executor; ``--processes``: one OS process per node, as ``ros2 run`` would),
runs the task (lock-step, or ``--mode real_time``: the simulator on its 1 kHz
wall-clock timer, the IK and controller on the wall clock, the motion starting with
the run) and judges it (:mod:`coop_model.verdict`): it exits with 0
when the run passed (complete, finite, every command answered, no saturation, the
object settled at its reference), 2 when it ran but failed its verdict or could not
run, 1 on bad input.  ``all`` records each law's bag into ``--bags``, analyses them
(metrics.json, report.md, figures) and draws ``motion.gif``: the motion of the first
two laws' runs side by side (:mod:`coop_bag.animate`; the one run with one law).
Every input is validated before anything starts or any file is touched; nothing that
exists is replaced without ``--force`` (:mod:`coop_bag.outputs`).  A progress bar shows
on a terminal and stays quiet otherwise.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from coop_bag import outputs
from coop_model.choices import name_list
from coop_model.parameters import ParameterError
from coop_model.stdout import reader_may_leave
from coop_model.verdict import Verdict, add_threshold_arguments, thresholds_from_arguments

from .run_options import DEFAULT_LAW, MODES, RunOptions
from .runs import RunInterrupted, run_in_process, run_in_processes, stop_on_signals

__all__ = ["main", "RunOptions", "run_in_process", "run_in_processes"]

LAWS_HELP = "joint_space, object_space, or any installed plug-in law"
#: the animation ``all`` writes into --bags, of the first ANIMATED_LAWS laws' runs
MOTION_FILE = "motion.gif"
ANIMATED_LAWS = 2


class _Parser(argparse.ArgumentParser):
    """argparse, its errors a ParameterError: one line, no usage dump, exit 1."""

    def error(self, message: str):
        raise ParameterError(f"{message} (see {self.prog} --help)")


def _directory(text: str) -> Path:
    """An output directory option: a path, never empty (``''`` would mean ``.``)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path (give a directory)")
    return Path(text)


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="case_study", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the case study for one law (or a switch)")
    run.add_argument("--law", help=f"{LAWS_HELP} (default: the control_law of the last --params "
                                    f"file that sets one, else {DEFAULT_LAW})")
    run.add_argument("--switch-at", type=float, help="simulated time of a law switch [s]")
    run.add_argument("--switch-to", help="law to switch to at --switch-at")
    run.add_argument("--record", type=_directory, help="record every topic into this new bag directory")
    run.add_argument("--foxglove", action="store_true",
                     help="serve the graph live to the Foxglove app (coop_foxglove's bridge, "
                          "ws://127.0.0.1:8765 unless a --params file's coop_foxglove section "
                          "says otherwise)")
    _common(run)
    every = sub.add_parser("all", help="the main job: both laws, recorded, analysed and "
                                        "animated")
    every.add_argument("--bags", type=_directory, default=Path("bags"), help="output directory")
    every.add_argument("--laws", nargs="+", default=["joint_space", "object_space"], help=LAWS_HELP)
    every.add_argument("--force", action="store_true",
                       help="replace the bags and results of an earlier run in --bags (only "
                            "bag directories and metrics.json, report.md, *.png and a GIF "
                            f"{MOTION_FILE} are replaced)")
    _common(every)
    sub.add_parser("sweep", help="sweep radius errors and gain scales for every law "
                   "(see case_study sweep --help)", add_help=False)
    from .modes_cli import add_modes_parser
    add_modes_parser(sub)
    return parser


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=2.0, help="simulated seconds (default 2)")
    parser.add_argument("--true-radius", type=float, help="radius of the simulated object [m]")
    parser.add_argument("--params", type=Path, action="append",
                        help="a ROS 2 parameter file over the shipped parameters (repeat to layer "
                             "several: later files win)")
    parser.add_argument("--processes", action="store_true", help="one OS process per node")
    parser.add_argument("--mode", choices=MODES, default="lock_step",
                        help="lock_step (default): the simulator owns time and waits for each "
                             "answer; real_time: it steps on a 1 kHz wall-clock timer with the "
                             "newest command, the nodes composed in this process (or one process "
                             "each with --processes)")
    add_threshold_arguments(parser)


def _plan_all(args: argparse.Namespace) -> list[tuple[RunOptions, Path]]:
    """Validate everything ``all`` will do before anything is written: the laws (known,
    distinct, plain names), the options and the parameter file once per law, and the
    outputs (nothing replaced without --force, and only our own)."""
    from coop_control.laws import check_law_names
    laws = name_list("--laws", args.laws, ParameterError)
    check_law_names("--laws", laws, ParameterError)
    out: Path = args.bags
    thresholds = thresholds_from_arguments(args)
    plans = []
    for law in laws:
        final = outputs.child_path(out, law, "law")
        options = RunOptions(law, args.duration, args.true_radius, args.params, None, None, final,
                             thresholds, args.mode, args.processes)
        outputs.check_replaceable(final, args.force)
        plans.append((options, final))
    outputs.check_results_directory(out, args.force)
    from coop_bag.animate import check_output
    from coop_bag.errors import BagError
    try:
        check_output(out / MOTION_FILE, args.force)
    except BagError as exc:
        raise ParameterError(str(exc)) from None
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
    from coop_bag.animate import animate
    animate(bags[:ANIMATED_LAWS], out / MOTION_FILE, force=True)   # checked in _plan_all
    report = (out / "report.md").read_text()
    print(report.split("\n## Runs")[0].strip())
    print(f"\nbags, metrics.json, report.md, figures and {MOTION_FILE} in {out}/")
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
                         args.switch_at, args.switch_to, args.record, thresholds_from_arguments(args),
                         args.mode, args.processes)
    if options.record is not None:
        outputs.check_new_directory(options.record, "--record")
        from coop_bag.errors import BagError
        from coop_bag.writer import check_bag_options
        try:                    # free space too, before any node exists
            check_bag_options(options.record)
        except BagError as exc:
            raise ParameterError(f"--record: {exc}") from None
    summary = (run_in_processes if args.processes else run_in_process)(options, foxglove=args.foxglove)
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
        from .sweep_cli import main_sweep
        return main_sweep(argv[1:])
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    restore_signals = stop_on_signals()
    from coop_bag.errors import BagError
    try:
        args = _parser().parse_args(argv)
        with reader_may_leave():            # ``case_study ... | head``: what ran is done
            if args.command == "modes":
                from .modes_cli import run_modes
                return run_modes(args)
            return _run_all(args) if args.command == "all" else _run_one(args)
        return 0
    except (ParameterError, ValueError) as exc:
        print(f"case_study: error: {exc}", file=sys.stderr)
        return 1
    except (RuntimeError, TimeoutError, OSError, BagError) as exc:
        print(f"case_study: run failed: {exc}", file=sys.stderr)
        return 2
    except RunInterrupted:               # said where it stopped
        return 130
    except KeyboardInterrupt:
        print("case_study: interrupted", file=sys.stderr)
        return 130
    finally:
        restore_signals()


if __name__ == "__main__":
    raise SystemExit(main())
