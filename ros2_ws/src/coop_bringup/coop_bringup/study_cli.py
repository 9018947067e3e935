"""The ``coop_study`` command: options parsed and checked, the study run
(:func:`coop_bringup.study.run_study`), its headline printed."""
from __future__ import annotations

import argparse
import math
import signal
import sys
from typing import NoReturn, Sequence

from coop_model.choices import name_list
from coop_model.signals import STOP_SIGNALS
from coop_model.stdout import reader_may_leave

from .study import (MARKER, MAX_CASES, MAX_DURATION, MAX_JOBS, SAMPLERS, StudyError,
                    StudyInterrupted, StudyOptions, StudyResult, run_study)
from .study_engine import ENGINES, default_jobs
from .study_summary import DEFAULT_LIMITS, METRICS, headline_lines
from .sweep_point import STEADY_SPAN

__all__ = ["main_study", "main"]


class _Parser(argparse.ArgumentParser):
    """argparse, its errors as a :class:`StudyError` (one line, no usage dump)."""

    def error(self, message: str) -> NoReturn:
        raise StudyError(f"{message} (see {self.prog} --help)")


def _limit(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    name = name.strip()
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    if not sep or name not in METRICS or not math.isfinite(number) or number <= 0.0:
        raise argparse.ArgumentTypeError(
            f"expected METRIC=VALUE with METRIC one of {', '.join(METRICS)} and VALUE a finite "
            f"number > 0, got {text!r}")
    return name, number


def _parser() -> argparse.ArgumentParser:
    limits = ", ".join(f"{k}={v:g} {METRICS[k].unit}" for k, v in DEFAULT_LIMITS.items())
    parser = _Parser(
        prog="coop_study",
        description="Robustness study of the ROS-free case study: N cases drawn from an "
                    "uncertainty file (plant and controller belief, sensors, delay, "
                    "friction), every law run on each; writes results.parquet (one row per "
                    "case and law), summary.json/.md, ecdf.png, tornado.png and a journal "
                    "of finished cases into --out (a rerun resumes).",
        epilog="Every option and file is checked before anything runs or is written. Exit "
               "status: 0 when the study finished (failed cases are rows: see their status), "
               "1 for a bad option, file or --out, or an unreachable scheduler (nothing "
               "written), 130 when interrupted (finished cases are kept: run the same "
               "command again to resume).")
    parser.add_argument("--study", default=None,
                        help="uncertainty file (default: the shipped config/study.yaml)")
    parser.add_argument("--params", default=None,
                        help="base parameter file (default: the project's case_study.yaml)")
    parser.add_argument("--out", default="bags/study",
                        help=f"output directory: new, empty, or an earlier study's (marked by "
                             f"{MARKER}), which is resumed. Any other existing directory is "
                             f"refused and left untouched (default %(default)s)")
    parser.add_argument("--cases", "-n", type=int, default=1024,
                        help=f"number of cases, 1..{MAX_CASES} (default %(default)s; Sobol' "
                             f"points are best balanced for a power of 2)")
    parser.add_argument("--sampler", choices=SAMPLERS, default="sobol",
                        help="scrambled Sobol' points or a Latin hypercube (default %(default)s)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the design and of the noise (default %(default)s)")
    parser.add_argument("--laws", nargs="+", default=None,
                        help="law names, separated by commas or spaces (default: every "
                             "available law)")
    parser.add_argument("--duration", type=float, default=2.0,
                        help=f"simulated seconds per run, in ({STEADY_SPAN:g}, {MAX_DURATION:g}] "
                             f"(default %(default)s)")
    parser.add_argument("--limit", type=_limit, action="append", default=None, metavar="METRIC=VALUE",
                        help=f"a limit whose exceedance probability is estimated; repeat for "
                             f"several (default {limits})")
    parser.add_argument("--engine", choices=ENGINES, default="local",
                        help="local: a process pool on this machine; dask: Dask distributed "
                             "(default %(default)s)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="with --engine dask: the address of a running scheduler, e.g. "
                             "tcp://10.0.0.5:8786 (default: a local cluster of --jobs workers)")
    parser.add_argument("--jobs", "-j", type=int, default=default_jobs(),
                        help=f"worker processes (local, or the local Dask cluster's), "
                             f"1..{MAX_JOBS} (default: os.cpu_count() = %(default)s)")
    parser.add_argument("--force", action="store_true",
                        help="ignore the journal, recompute every case (the --out rules hold)")
    parser.add_argument("--no-plots", action="store_true", help="write no plots")
    bar = parser.add_mutually_exclusive_group()
    bar.add_argument("--progress", dest="progress", action="store_true", default=None,
                     help="always show a progress bar (default: on a terminal)")
    bar.add_argument("--no-progress", dest="progress", action="store_false")
    return parser


def _options(args: argparse.Namespace) -> StudyOptions:
    if args.laws is not None:            # given, even empty: checked as given
        from coop_control.laws import check_law_names
        check_law_names("--laws", name_list("--laws", args.laws, StudyError), StudyError)
    limits, given = dict(DEFAULT_LIMITS), {}
    for name, value in args.limit or ():
        if name in given and given[name] != value:
            raise StudyError(f"--limit {name} is given twice ({given[name]:g} and {value:g}): "
                             f"give each metric one limit")
        given[name] = limits[name] = value
    return StudyOptions(study_file=args.study, params_file=args.params, cases=args.cases,
                        sampler=args.sampler, seed=args.seed,
                        laws=() if args.laws is None else name_list("--laws", args.laws, StudyError),
                        duration=args.duration, limits=limits, engine=args.engine,
                        scheduler=args.scheduler, jobs=args.jobs)


def _report(result: StudyResult) -> None:
    cases = len({row["case"] for row in result.rows})
    print(f"coop_study: {cases} cases x {len(result.summary['laws'])} laws "
          f"({result.computed} cases computed, {result.reused} from the journal) in "
          f"{result.wall_s:.1f} s on {result.engine}: {result.count('ok')} ok, "
          f"{result.count('unsettled')} unsettled, {result.count('failed')} failed, "
          f"{result.count('rejected')} rejected, {result.count('error')} error rows; "
          f"wrote {result.results_path}")
    loops = result.summary.get("loops", {})
    print("  loops: " + ", ".join(f"{law} {'compiled kernel' if loop == 'compiled' else 'Python loop'}"
                                  for law, loop in loops.items()))
    for line in headline_lines(result.summary):
        print(f"  {line}")


def _raise_interrupt(*_) -> None:
    raise KeyboardInterrupt


def main_study(argv: Sequence[str] | None = None) -> int:
    """The ``coop_study`` command; returns the exit status: 0 done (whatever the
    cases' status, and also when the output's reader closed it early), 1 bad input (one line on stderr, nothing written), 130
    interrupted (finished cases kept)."""
    previous = {signum: signal.signal(signum, _raise_interrupt) for signum in STOP_SIGNALS[1:]}
    try:
        args = _parser().parse_args(argv)
        result = run_study(_options(args), args.out, force=args.force,
                           plots=not args.no_plots, progress=args.progress)
    except StudyError as exc:
        print(f"coop_study: error: {exc}", file=sys.stderr)
        return 1
    except StudyInterrupted as exc:
        print(f"coop_study: interrupted: {exc.done} of {exc.total} cases done and kept in "
              f"{exc.out_dir / 'cases'}; run the same command again to resume", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("coop_study: interrupted before any case ran (what an earlier run of it kept "
              "stays)", file=sys.stderr)
        return 130
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    with reader_may_leave():    # ``coop_study | head``: all is written already
        _report(result)
    return 0


def main() -> None:
    sys.exit(main_study(sys.argv[1:]))


if __name__ == "__main__":
    main()
