"""The ``coop_sweep`` command (also ``case_study sweep``): options parsed and checked,
the sweep run (:func:`coop_bringup.sweep.run_sweep`), a summary printed."""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import NoReturn, Sequence

from coop_model.choices import name_list
from coop_model.stdout import reader_may_leave

from .sweep import (DEFAULT_GAIN_SCALES, DEFAULT_RADIUS_ERRORS_MM, DEFAULT_SCALED_GAINS,
                    MARKER, MAX_DURATION, MAX_GAIN_SCALE, MAX_JOBS, MAX_RADIUS_ERROR_MM,
                    MAX_RANGE_POINTS, SCALABLE_GAINS, SweepError, SweepGrid, SweepResult,
                    default_jobs, run_sweep)
from .sweep_point import STEADY_SPAN
from .sweep_outputs import internal_force_slopes

__all__ = ["main_sweep", "main"]


def _number_list(text: str) -> tuple[float, ...]:
    """'a,b,c' or 'start:stop:step' (stop included)."""
    text = text.strip()
    try:
        if ":" in text:
            start, stop, step = (float(part) for part in text.split(":"))
            if not all(map(math.isfinite, (start, stop, step))) or step <= 0.0 or stop < start:
                raise ValueError
            count = int(math.floor((stop - start) / step + 1e-9)) + 1
            if count > MAX_RANGE_POINTS:
                raise ValueError
            return tuple(round(start + k * step, 9) for k in range(count))
        values = tuple(float(part) for part in text.split(",") if part.strip())
        if not all(map(math.isfinite, values)):
            raise ValueError
        return values
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a comma list of finite numbers or start:stop:step (finite, step > 0, at "
            f"most {MAX_RANGE_POINTS} points), got {text!r}") from None


class _Parser(argparse.ArgumentParser):
    """argparse, its errors as a :class:`SweepError` (one line, no usage dump)."""

    def error(self, message: str) -> NoReturn:
        raise SweepError(f"{message} (see {self.prog} --help)")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="coop_sweep",
        description="Sweep the ROS-free case study over object-radius errors and gain "
                    "scales for every control law; writes sweep.csv (one row per point, "
                    "with its verdict), plots, summary.json and a per-point cache into "
                    "--out (reruns reuse finished points).",
        epilog="Every option is checked before anything runs or is written. Exit status: "
               "0 when the sweep finished (failed points are rows: see the status and "
               "verdict columns and the summary's failed count), 1 for a bad option or an "
               "unusable --out (nothing written).")
    parser.add_argument("--out", default="bags/sweep",
                        help=f"output directory: new, empty, or an earlier sweep's (marked by "
                             f"{MARKER}), which is resumed: its cache is reused and its "
                             f"sweep.csv, summary.json and plots replaced. Any other existing "
                             f"directory is refused and left untouched (default %(default)s)")
    parser.add_argument("--laws", nargs="+", default=None,
                        help="law names, separated by commas or spaces (default: every "
                             "available law)")
    parser.add_argument("--radius-errors", type=_number_list, default=DEFAULT_RADIUS_ERRORS_MM,
                        help=f"true minus nominal radius in mm: a,b,c or start:stop:step, each "
                             f"in (-nominal radius, {MAX_RADIUS_ERROR_MM:g}] (default "
                             f"-10:10:2.5)")
    parser.add_argument("--gain-scales", type=_number_list, default=DEFAULT_GAIN_SCALES,
                        help=f"gain scale factors, each in (0, {MAX_GAIN_SCALE:g}] "
                             f"(default 0.5,1,2)")
    parser.add_argument("--scaled-gains", nargs="+", default=list(DEFAULT_SCALED_GAINS),
                        help=f"gains the scale multiplies, separated by commas or spaces, of "
                             f"{', '.join(SCALABLE_GAINS)} (default {','.join(DEFAULT_SCALED_GAINS)})")
    parser.add_argument("--duration", type=float, default=2.0,
                        help=f"simulated seconds per run, in ({STEADY_SPAN:g}, "
                             f"{MAX_DURATION:g}] (default %(default)s)")
    parser.add_argument("--params", default=None, help="parameter file (default: the project's)")
    parser.add_argument("--jobs", "-j", type=int, default=default_jobs(),
                        help=f"worker processes, 1..{MAX_JOBS} (default: os.cpu_count() = "
                             f"%(default)s)")
    parser.add_argument("--force", action="store_true",
                        help="ignore the cache, recompute every point (the --out rules hold)")
    parser.add_argument("--no-plots", action="store_true", help="write no plots")
    bar = parser.add_mutually_exclusive_group()
    bar.add_argument("--progress", dest="progress", action="store_true", default=None,
                     help="always show a progress bar (default: on a terminal)")
    bar.add_argument("--no-progress", dest="progress", action="store_false")
    return parser


def _grid(args: argparse.Namespace) -> SweepGrid:
    from coop_control.laws import available_laws
    laws = tuple(available_laws()) if args.laws is None else name_list("--laws", args.laws, SweepError)
    return SweepGrid(laws, tuple(args.radius_errors), tuple(args.gain_scales), args.duration,
                     name_list("--scaled-gains", args.scaled_gains, SweepError))


def _report(result: SweepResult) -> None:
    print(f"coop_sweep: {len(result.rows)} points ({result.computed} computed, "
          f"{result.cached} from the cache): {result.count('ok')} ok, "
          f"{result.count('unsettled')} unsettled, {result.failed} failed; "
          f"wrote {result.csv_path}")
    for law, slopes in internal_force_slopes(result.rows).items():
        text = ", ".join(f"x{s}: {v:+.4g}" for s, v in slopes.items())
        print(f"  internal force slope near zero radius error, {law}: {text} N/mm")
    for row in result.rows:
        if row["status"] != "ok":
            print(f"  {row['status']}: {row['law']} dr={row['radius_error_mm']} mm "
                  f"x{row['gain_scale']:g}: {row['message']}")


def main_sweep(argv: Sequence[str] | None = None) -> int:
    """The ``coop_sweep`` command (also ``case_study sweep``); returns the exit
    status: 0 done (whatever the points' status), 1 bad option or output directory
    (one line on stderr, nothing written)."""
    args = None
    try:
        args = _parser().parse_args(argv)
        result = run_sweep(_grid(args), args.out, params_file=args.params, jobs=args.jobs,
                           progress=args.progress, force=args.force, plots=not args.no_plots)
    except SweepError as exc:
        print(f"coop_sweep: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        cache = Path(args.out) / "cache" if args is not None else None
        if cache is not None and cache.is_dir() and any(cache.iterdir()):
            print(f"coop_sweep: interrupted; the points done are cached in {cache}: the same "
                  f"command goes on from them", file=sys.stderr)
        else:
            print("coop_sweep: interrupted before any point was done", file=sys.stderr)
        return 130
    with reader_may_leave():    # ``coop_sweep | head``: all is written already
        _report(result)
    return 0


def main() -> None:
    sys.exit(main_sweep(sys.argv[1:]))


if __name__ == "__main__":
    main()
