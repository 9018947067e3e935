"""Parameter sweeps of the ROS-free case study (issue 7): every law x object-radius
error x gain scale, in parallel worker processes, cached per grid point.

For each point the closed loop of :mod:`coop_bringup.closed_loop` runs the case study
with the simulated radius ``nominal + radius_error`` and the gains named in
``scaled_gains`` (default kp, k_object, kf, ki: the stiffness and force-loop gains;
the damping K_D is kept) multiplied by the gain scale; the steady state (mean over
the last 0.2 s) goes to one CSV row::

    coop_sweep --out bags/sweep                      # -10..+10 mm step 2.5, scales 0.5 1 2
    coop_sweep --out /tmp/s --laws joint_space,object_space --radius-errors=-5:5:5 \\
               --gain-scales 1 --jobs 2

Outputs in ``--out``: ``sweep.csv`` (:data:`CSV_FIELDS`, one row per point),
``internal_force.png`` and ``object_error.png`` (steady-state internal force norm
and object error x / y / yaw against the radius error, one line per law and gain
scale), ``summary.json`` (the slope of the internal force per mm of radius error
near zero error, per law and scale), and ``cache/`` with one JSON file per finished
point, keyed by law, radius error, gain scale and a hash of the parameters (the
parameter file's shared and ``coop_ik`` sections, the duration, the scaled gains and
:data:`SWEEP_VERSION`).  A rerun of the same grid loads them and computes nothing;
``--force`` recomputes.  The cache does not see code changes: use ``--force`` (or
a new ``--out``) after changing a law.

Point status: ``ok`` (stable and settled); ``unsettled`` (stable, but the internal
force still varies by more than max(1 N, 5 %) over the last 0.2 s, e.g. the slow
mode of the object-space law on short runs); ``unstable`` (the simulator diverged
or became singular, a non-finite value, or an object error above 1 cm in the last
0.2 s); ``rejected`` (the law refused the scaled gains, e.g. the force loop's
stability bound); ``error`` (any other exception, with its message; not cached, so
a rerun retries it).  Columns ``stable`` (ok or unsettled), ``settled`` and
``finite`` are booleans.  No status is fatal to the sweep.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import json
import math
import os
import re
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

__all__ = ["SWEEP_VERSION", "CSV_FIELDS", "SweepError", "SweepGrid", "SweepResult",
           "parameters_hash", "run_point", "run_sweep", "internal_force_slopes",
           "write_csv", "write_plots", "main_sweep", "main"]

#: Bumped when the meaning of a row changes (invalidates every cache).
SWEEP_VERSION = 1

#: Columns of sweep.csv.  Forces in N, moments in N m, errors in m / rad, radius in mm.
CSV_FIELDS = (
    "law", "radius_error_mm", "gain_scale", "true_radius_m", "status", "stable", "settled",
    "finite",
    "internal_force_norm", "internal_force_normal", "internal_force_x", "internal_force_y",
    "internal_moment", "object_error_x", "object_error_y", "object_error_yaw",
    "arm2_tip_force_norm", "message", "wall_s", "params_hash",
)

DEFAULT_RADIUS_ERRORS_MM = tuple(np.round(np.arange(-10.0, 10.0 + 1e-9, 2.5), 6).tolist())
DEFAULT_GAIN_SCALES = (0.5, 1.0, 2.0)
DEFAULT_SCALED_GAINS = ("kp", "k_object", "kf", "ki")

#: Settling thresholds of the ``stable`` flag (module docstring).
UNSETTLED_OBJECT_ERROR = 0.01
UNSETTLED_FORCE_ABS = 1.0
UNSETTLED_FORCE_REL = 0.05
STEADY_SPAN = 0.2
#: Smallest internal force drawn on the log-scale plot (a perfect model gives ~1e-12 N).
LOG_FLOOR = 1e-5


class SweepError(RuntimeError):
    """A sweep that cannot run at all (bad grid, unwritable output directory)."""


@dataclass(frozen=True)
class SweepGrid:
    """The grid: law names, radius errors (mm, true minus nominal radius), gain
    scales, the run duration (s) and the gains the scale multiplies."""

    laws: tuple[str, ...]
    radius_errors_mm: tuple[float, ...] = DEFAULT_RADIUS_ERRORS_MM
    gain_scales: tuple[float, ...] = DEFAULT_GAIN_SCALES
    duration: float = 2.0
    scaled_gains: tuple[str, ...] = DEFAULT_SCALED_GAINS

    def points(self) -> list[tuple[str, float, float]]:
        return [(law, float(dr), float(scale)) for law in self.laws
                for scale in self.gain_scales for dr in self.radius_errors_mm]


@dataclass
class SweepResult:
    """Rows (dicts with :data:`CSV_FIELDS`, grid order), how many points were
    computed and how many came from the cache, and the files written."""

    rows: list[dict[str, Any]]
    computed: int
    cached: int
    csv_path: Path | None = None
    plots: tuple[Path, ...] = ()
    summary_path: Path | None = None


# -- parameters and cache keys -----------------------------------------------------------

def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def parameters_hash(params_file: str | Path, duration: float,
                    scaled_gains: Sequence[str]) -> str:
    """SHA-256 (hex) of everything a point depends on besides law, radius error and
    gain scale: the flattened shared and ``coop_ik`` parameters, the duration, the
    scaled gain names and :data:`SWEEP_VERSION`."""
    from coop_model.parameters import load_parameter_file
    flat = load_parameter_file(params_file, "coop_ik")
    blob = json.dumps({"params": {k: _jsonable(v) for k, v in sorted(flat.items())},
                       "duration": float(duration), "scaled_gains": list(scaled_gains),
                       "version": SWEEP_VERSION}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _cache_name(law: str, dr_mm: float, scale: float, digest: str) -> str:
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", law)
    return f"{safe}__dr{dr_mm:+.6f}mm__x{scale:.6g}__{digest[:16]}.json"


# -- one grid point (runs in a worker process) ---------------------------------------------

@lru_cache(maxsize=4)
def _setup(params_file: str, duration: float):
    """Parameters, task and reference of a worker (planned once per process)."""
    from coop_bringup.closed_loop import CaseStudyTask, plan_case_study
    from coop_model.parameters import CaseStudyParameters
    params = CaseStudyParameters.from_file(params_file)
    task = CaseStudyTask.from_file(params_file)
    return params, task, plan_case_study(params, duration, task)


def _scaled(gains, names: Sequence[str], scale: float):
    changes = {}
    for name in names:
        if hasattr(gains, name):
            changes[name] = np.asarray(getattr(gains, name), dtype=float) * scale
    return dataclasses.replace(gains, **changes)


def _summarise(run, row: dict[str, Any]) -> dict[str, Any]:
    window = run.window(run.t[-1] - STEADY_SPAN)
    arrays = (run.q, run.qd, run.tau, run.object_pose, run.tip_wrenches, run.internal_wrench)
    finite = bool(all(np.all(np.isfinite(a)) for a in arrays))
    h_i = run.steady_state(run.internal_wrench, STEADY_SPAN)
    err = run.steady_state(run.object_error, STEADY_SPAN)
    tip2 = run.steady_state(run.tip_wrenches[:, 1, :2], STEADY_SPAN)
    phi = run.object_pose[:, 2]
    normal = run.internal_wrench[:, 0] * np.cos(phi) + run.internal_wrench[:, 1] * np.sin(phi)
    force = np.linalg.norm(run.internal_wrench[window, :2], axis=1)
    spread = float(np.ptp(force)) if force.size else math.inf
    stable = finite and float(np.max(np.abs(run.object_error[window]))) < UNSETTLED_OBJECT_ERROR
    settled = stable and spread <= max(UNSETTLED_FORCE_ABS,
                                       UNSETTLED_FORCE_REL * float(np.mean(force)))
    status = "ok" if settled else ("unsettled" if stable else "unstable")
    row.update(
        status=status, stable=bool(stable), settled=bool(settled), finite=finite,
        internal_force_norm=float(np.linalg.norm(h_i[:2])),
        internal_force_normal=float(np.mean(normal[window])),
        internal_force_x=float(h_i[0]), internal_force_y=float(h_i[1]),
        internal_moment=float(h_i[2]), object_error_x=float(err[0]),
        object_error_y=float(err[1]), object_error_yaw=float(err[2]),
        arm2_tip_force_norm=float(np.linalg.norm(tip2)),
        message={"ok": "", "unsettled": f"not settled in the last {STEADY_SPAN} s (internal "
                                        f"force spread {spread:.3g} N)"}.get(
            status, "non-finite values" if not finite else
            f"object error above {UNSETTLED_OBJECT_ERROR} m in the last {STEADY_SPAN} s"))
    return row


def run_point(params_file: str, law: str, radius_error_mm: float, gain_scale: float,
              duration: float, scaled_gains: Sequence[str], digest: str = "") -> dict[str, Any]:
    """Run one grid point and return its row; never raises for a point that fails
    (the status says what happened)."""
    from coop_bringup.closed_loop import run_case_study
    from coop_model.parameters import ParameterError
    start = time.perf_counter()
    row: dict[str, Any] = {field: "" for field in CSV_FIELDS}
    row.update(law=law, radius_error_mm=float(radius_error_mm), gain_scale=float(gain_scale),
               stable=False, settled=False, finite=False, params_hash=digest)
    try:
        params, task, reference = _setup(str(params_file), float(duration))
        true_radius = params.object.radius + 1e-3 * float(radius_error_mm)
        row["true_radius_m"] = true_radius
        gains = _scaled(params.gains, scaled_gains, float(gain_scale))
        run = run_case_study(params, law, true_radius, duration, gains=gains, task=task,
                             trajectory=reference)
        _summarise(run, row)
    except ParameterError as exc:
        row.update(status="rejected", message=str(exc))
    except (ValueError, ZeroDivisionError, FloatingPointError, np.linalg.LinAlgError) as exc:
        row.update(status="unstable", message=f"{type(exc).__name__}: {exc}")
    except Exception as exc:  # noqa: BLE001 - a failing point is recorded, not fatal
        row.update(status="error", message=f"{type(exc).__name__}: {exc}")
    for key in CSV_FIELDS:
        if isinstance(row[key], float) and not math.isfinite(row[key]):
            row[key] = "nan" if math.isnan(row[key]) else ("inf" if row[key] > 0 else "-inf")
    row["wall_s"] = round(time.perf_counter() - start, 3)
    return row


def _worker_init(params_file: str, duration: float) -> None:
    _setup(params_file, duration)      # plan the reference once per worker


# -- the sweep -----------------------------------------------------------------------------

def _check_output_dir(out_dir: Path) -> None:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "cache").mkdir(exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out_dir / "cache", prefix=".write-test-"):
            pass
    except OSError as exc:
        raise SweepError(f"output directory {out_dir} is not usable: "
                         f"{exc.strerror or exc} (choose a writable --out)") from None


def _validate_grid(grid: SweepGrid) -> None:
    from coop_control.laws import available_laws
    if not grid.laws:
        raise SweepError("no laws to sweep")
    known = available_laws()
    unknown = [law for law in grid.laws if law not in known]
    if unknown:
        raise SweepError(f"unknown control law(s) {', '.join(unknown)}; known laws: "
                         f"{', '.join(sorted(known))}")
    for name, values in (("radius errors", grid.radius_errors_mm),
                         ("gain scales", grid.gain_scales)):
        if not values or not all(math.isfinite(v) for v in values):
            raise SweepError(f"{name} must be a non-empty list of finite numbers, got {values}")
    if any(s <= 0.0 for s in grid.gain_scales):
        raise SweepError(f"gain scales must be positive, got {grid.gain_scales}")
    if not (math.isfinite(grid.duration) and grid.duration > STEADY_SPAN):
        raise SweepError(f"duration must exceed the {STEADY_SPAN} s steady-state window, "
                         f"got {grid.duration}")


def _load_cached(path: Path, digest: str) -> dict[str, Any] | None:
    try:
        row = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(row, dict) or row.get("params_hash") != digest:
        return None
    return {field: row.get(field, "") for field in CSV_FIELDS}


def run_sweep(grid: SweepGrid, out_dir: str | Path, *, params_file: str | Path | None = None,
              jobs: int | None = None, progress: bool | None = None, force: bool = False,
              plots: bool = True) -> SweepResult:
    """Run (or load from the cache) every point of ``grid``; write the CSV, the plots
    and the summary into ``out_dir``.  ``jobs``: worker processes (default
    ``os.cpu_count()``; 1 runs in this process); ``progress``: a tqdm bar (default:
    when stderr is a terminal).  Raises :class:`SweepError` for a bad grid or an
    unusable output directory; failing points are rows, not exceptions."""
    from coop_model.parameters import ParameterError, default_parameter_file
    out_dir = Path(out_dir)
    params_file = Path(params_file or default_parameter_file())
    _validate_grid(grid)
    _check_output_dir(out_dir)
    try:
        digest = parameters_hash(params_file, grid.duration, grid.scaled_gains)
    except ParameterError as exc:
        raise SweepError(str(exc)) from None
    points = grid.points()
    rows: dict[tuple[str, float, float], dict[str, Any]] = {}
    todo = []
    for point in points:
        cached = None if force else _load_cached(out_dir / "cache" / _cache_name(*point, digest),
                                                 digest)
        if cached is not None:
            rows[point] = cached
        else:
            todo.append(point)
    n_cached = len(rows)
    if todo:
        _compute(todo, rows, out_dir, str(params_file), grid, digest, jobs, progress)
    ordered = [rows[p] for p in points]
    result = SweepResult(ordered, computed=len(todo), cached=n_cached)
    result.csv_path = write_csv(ordered, out_dir / "sweep.csv")
    summary = {"params_hash": digest, "params_file": str(params_file),
               "duration": grid.duration, "scaled_gains": list(grid.scaled_gains),
               "internal_force_slope_N_per_mm": internal_force_slopes(ordered)}
    result.summary_path = out_dir / "summary.json"
    result.summary_path.write_text(json.dumps(summary, indent=2) + "\n")
    if plots:
        result.plots = write_plots(ordered, out_dir)
    return result


def _compute(todo, rows, out_dir: Path, params_file: str, grid: SweepGrid, digest: str,
             jobs: int | None, progress: bool | None) -> None:
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    jobs = min(jobs, len(todo))
    show = sys.stderr.isatty() if progress is None else bool(progress)
    bar = None
    if show:
        from tqdm import tqdm
        bar = tqdm(total=len(todo), desc="sweep", unit="run", file=sys.stderr)

    def finish(point, row):
        rows[point] = row
        if row["status"] != "error":           # deterministic outcomes are cached
            path = out_dir / "cache" / _cache_name(*point, digest)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(row, sort_keys=True))
            os.replace(tmp, path)
        if bar is not None:
            bar.update(1)

    args = (grid.duration, tuple(grid.scaled_gains), digest)
    try:
        if jobs == 1:
            for point in todo:
                finish(point, run_point(params_file, *point, *args))
            return
        import multiprocessing
        context = multiprocessing.get_context("spawn")   # safe beside threads (rclpy)
        with ProcessPoolExecutor(max_workers=jobs, mp_context=context,
                                 initializer=_worker_init,
                                 initargs=(params_file, grid.duration)) as pool:
            futures = {pool.submit(run_point, params_file, *point, *args): point
                       for point in todo}
            for future in as_completed(futures):
                point = futures[future]
                try:
                    row = future.result()
                except Exception as exc:  # noqa: BLE001 - e.g. a worker killed
                    row = {field: "" for field in CSV_FIELDS}
                    row.update(law=point[0], radius_error_mm=point[1], gain_scale=point[2],
                               status="error", stable=False, settled=False, finite=False,
                               params_hash=digest,
                               message=f"worker failed: {type(exc).__name__}: {exc}")
                finish(point, row)
    finally:
        if bar is not None:
            bar.close()


# -- outputs -------------------------------------------------------------------------------

def write_csv(rows: Iterable[dict[str, Any]], path: Path) -> Path:
    """The rows as CSV with the :data:`CSV_FIELDS` header."""
    path = Path(path)
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow(row)
    return path


def _number(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _curves(rows, column: str):
    """{(law, scale): (radius errors, values)} of the ok/unstable-but-finite rows."""
    curves: dict[tuple[str, float], list[tuple[float, float]]] = {}
    for row in rows:
        value = _number(row.get(column))
        key = (row["law"], float(row["gain_scale"]))
        curves.setdefault(key, [])
        if row.get("status") in ("ok", "unsettled", "unstable") and math.isfinite(value):
            curves[key].append((float(row["radius_error_mm"]), value))
    return {k: tuple(np.array(v).T) if v else (np.array([]), np.array([]))
            for k, v in curves.items()}


def internal_force_slopes(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Slope of the steady-state internal normal force (along the grasp axis) with
    respect to the radius error near zero error, N/mm: a least-squares line through
    the stable points with |radius error| <= 2.5 mm (or, on a coarser grid, the two
    stable points nearest zero), per law and gain scale ({law: {scale: slope}}; NaN
    with fewer than two stable points)."""
    out: dict[str, dict[str, float]] = {}
    for (law, scale), (dr, value) in sorted(_curves(rows, "internal_force_normal").items()):
        stable = {(float(r["radius_error_mm"])) for r in rows
                  if r["law"] == law and float(r["gain_scale"]) == scale and r.get("stable")
                  in (True, "True", "true")}
        candidates = sorted(((d, v) for d, v in zip(dr, value) if d in stable),
                            key=lambda pair: abs(pair[0]))
        keep = [(d, v) for d, v in candidates if abs(d) <= 2.5 + 1e-9]
        if len({d for d, _ in keep}) < 2:
            keep = candidates[:2]                 # a coarse grid: the two nearest zero
        slope = math.nan
        if len({d for d, _ in keep}) >= 2:
            x, y = np.array(keep).T
            slope = float(np.polyfit(x, y, 1)[0])
        out.setdefault(law, {})[f"{scale:g}"] = slope
    return out


def write_plots(rows: Sequence[dict[str, Any]], out_dir: Path) -> tuple[Path, ...]:
    """internal_force.png and object_error.png (matplotlib, Agg)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out_dir = Path(out_dir)
    laws = sorted({row["law"] for row in rows})
    scales = sorted({float(row["gain_scale"]) for row in rows})
    colours = {law: f"C{i % 10}" for i, law in enumerate(laws)}
    styles = ["-", "--", ":", "-.", (0, (5, 1)), (0, (3, 1, 1, 1))]
    style = {s: styles[i % len(styles)] for i, s in enumerate(scales)}
    markers = {s: m for s, m in zip(scales, "os^vD<>")}

    def draw(ax, column, scale_factor=1.0, log=False):
        for (law, s), (dr, value) in sorted(_curves(rows, column).items()):
            if dr.size == 0:
                continue
            order = np.argsort(dr)
            y = np.maximum(np.abs(value[order]), LOG_FLOOR) if log else value[order] * scale_factor
            ax.plot(dr[order], y, color=colours[law], linestyle=style[s],
                    marker=markers.get(s, "o"), markersize=3, label=f"{law} (gains x{s:g})")
        ax.grid(True, alpha=0.3)
        if log:
            ax.set_yscale("log")

    paths = []
    fig, ax = plt.subplots(figsize=(8, 5))
    draw(ax, "internal_force_norm", log=True)
    ax.set_xlabel("object radius error (true - nominal) [mm]")
    ax.set_ylabel(f"steady-state internal force |h_i,f| [N] (floor {LOG_FLOOR:g})")
    ax.set_title("Internal force against the radius error (mean over the last 0.2 s)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(out_dir / "internal_force.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    for ax, column, label in zip(axes, ("object_error_x", "object_error_y", "object_error_yaw"),
                                 ("x [mm]", "y [mm]", "yaw [mrad]")):
        draw(ax, column, scale_factor=1e3)
        ax.set_ylabel(f"object error {label}")
    axes[0].set_title("Steady-state object error x_d - x against the radius error")
    axes[-1].set_xlabel("object radius error (true - nominal) [mm]")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    paths.append(out_dir / "object_error.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return tuple(paths)


# -- command line --------------------------------------------------------------------------

#: the most points a start:stop:step range may expand to
MAX_RANGE_POINTS = 10_000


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


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="coop_sweep",
        description="Sweep the ROS-free case study over object-radius errors and gain "
                    "scales for every control law; writes sweep.csv, plots and a "
                    "per-point cache into --out (reruns reuse finished points).")
    parser.add_argument("--out", default="bags/sweep", help="output directory (default %(default)s)")
    parser.add_argument("--laws", default=None,
                        help="comma-separated law names (default: every available law)")
    parser.add_argument("--radius-errors", type=_number_list, default=DEFAULT_RADIUS_ERRORS_MM,
                        help="true minus nominal radius in mm: a,b,c or start:stop:step "
                             "(default -10:10:2.5)")
    parser.add_argument("--gain-scales", type=_number_list, default=DEFAULT_GAIN_SCALES,
                        help="gain scale factors (default 0.5,1,2)")
    parser.add_argument("--scaled-gains", default=",".join(DEFAULT_SCALED_GAINS),
                        help="gains multiplied by the scale (default %(default)s)")
    parser.add_argument("--duration", type=float, default=2.0,
                        help="simulated seconds per run (default %(default)s)")
    parser.add_argument("--params", default=None, help="parameter file (default: the project's)")
    parser.add_argument("--jobs", "-j", type=int, default=os.cpu_count() or 1,
                        help="worker processes (default: os.cpu_count() = %(default)s)")
    parser.add_argument("--force", action="store_true", help="ignore the cache, recompute all")
    parser.add_argument("--no-plots", action="store_true", help="write the CSV only")
    bar = parser.add_mutually_exclusive_group()
    bar.add_argument("--progress", dest="progress", action="store_true", default=None,
                     help="always show a progress bar (default: on a terminal)")
    bar.add_argument("--no-progress", dest="progress", action="store_false")
    return parser


def main_sweep(argv: Sequence[str] | None = None) -> int:
    """The ``coop_sweep`` command (also meant for ``case_study sweep``); returns the
    exit status: 0 done (whatever the points' status), 2 usage or output error."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    from coop_control.laws import available_laws
    laws = (tuple(name.strip() for name in args.laws.split(",") if name.strip())
            if args.laws else tuple(available_laws()))
    grid = SweepGrid(laws, tuple(args.radius_errors), tuple(args.gain_scales), args.duration,
                     tuple(n.strip() for n in args.scaled_gains.split(",") if n.strip()))
    try:
        result = run_sweep(grid, args.out, params_file=args.params, jobs=args.jobs,
                           progress=args.progress, force=args.force, plots=not args.no_plots)
    except SweepError as exc:
        print(f"coop_sweep: error: {exc}", file=sys.stderr)
        return 2
    bad = [r for r in result.rows if r["status"] != "ok"]
    print(f"coop_sweep: {len(result.rows)} points ({result.computed} computed, "
          f"{result.cached} from the cache), {len(bad)} not ok; wrote {result.csv_path}")
    for law, slopes in internal_force_slopes(result.rows).items():
        text = ", ".join(f"x{s}: {v:+.4g}" for s, v in slopes.items())
        print(f"  internal force slope near zero radius error, {law}: {text} N/mm")
    for row in bad:
        print(f"  {row['status']}: {row['law']} dr={row['radius_error_mm']} mm "
              f"x{row['gain_scale']}: {row['message']}")
    return 0


def main() -> None:
    sys.exit(main_sweep(sys.argv[1:]))


if __name__ == "__main__":
    main()
