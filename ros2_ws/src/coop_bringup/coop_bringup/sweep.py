"""Parameter sweeps of the ROS-free case study (issue 7): every law x object-radius
error x gain scale, in parallel worker processes, cached per grid point.

For each point the closed loop of :mod:`coop_bringup.closed_loop` runs the case study
with the simulated radius ``nominal + radius_error`` and the gains named in
``scaled_gains`` (default kp, k_object, kf, ki: the stiffness and force-loop gains;
the damping K_D is kept) multiplied by the gain scale; the steady state (mean over
the last 0.2 s) and the run's verdict (:mod:`coop_model.verdict`) go to one CSV row
(:mod:`coop_bringup.sweep_point`: columns, ``status`` and ``verdict``)::

    coop_sweep --out bags/sweep                      # -10..+10 mm step 2.5, scales 0.5 1 2
    coop_sweep --out /tmp/s --laws joint_space,object_space --radius-errors=-5:5:5 \\
               --gain-scales 1 --jobs 2

Every option is checked before anything is computed or written; a refused sweep
changes nothing.  Law and gain names must be known (:data:`SCALABLE_GAINS`; a near
miss is suggested), lists non-empty and without repeats, radius errors in
(-nominal radius, :data:`MAX_RADIUS_ERROR_MM`] mm, gain scales in
(0, :data:`MAX_GAIN_SCALE`], the duration in (0.2, :data:`MAX_DURATION`] s, the
jobs in 1..:data:`MAX_JOBS`, the grid at most :data:`MAX_GRID_POINTS` points, and
the parameter file valid.

``--out`` must be new, empty, or the directory of an earlier sweep (it holds the
marker :data:`MARKER`, the first file a sweep writes).  Anything else is refused and
left untouched; no option writes into it.  An earlier sweep's directory is resumed:
its cache is reused, and its ``sweep.csv``, ``summary.json`` and plots are replaced
(each written beside, then renamed into place); nothing else in it is touched.
Cache file names are single file names inside ``cache/``.

Outputs in ``--out``: ``sweep.csv`` (:data:`CSV_FIELDS`, one row per point),
``internal_force.png`` and ``object_error.png`` (steady-state internal force norm
and object error x / y / yaw against the radius error, one line per law and gain
scale), ``summary.json`` (the number of points, of failed points and of each status,
and the slope of the internal force per mm of radius error near zero error, per law
and scale), and ``cache/`` with one JSON file per finished point, keyed by law,
radius error, gain scale and a hash of the parameters (the parameter file's shared
and ``coop_ik`` sections, its ``coop_sim`` effort limit, the duration, the scaled
gains, the verdict thresholds and :data:`SWEEP_VERSION`).  A rerun of the same grid
loads them and computes nothing; ``--force`` recomputes.  The cache does not see
code changes: use ``--force`` (or a new ``--out``) after changing a law.  No point's
status stops the sweep.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
import os
import re
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from coop_model.choices import check_names, check_unique
from coop_model.parameters import (CaseStudyParameters, ParameterError, check_parameter_file,
                                   load_parameter_file)
from coop_model.verdict import VerdictThresholds

from .closed_loop import CaseStudyTask
from .config import parameter_file
from .processes import Stopping, pool_worker_start, shutdown_pool, sigint_blocked
from .sweep_outputs import internal_force_slopes, replace_file, write_csv, write_plots
from .sweep_point import (CSV_FIELDS, FAILED_STATUSES, STATUSES, STEADY_SPAN, blank_row,
                          effort_limit, point_setup, run_point)

__all__ = ["SWEEP_VERSION", "CSV_FIELDS", "SCALABLE_GAINS", "MARKER", "SweepError",
           "SweepGrid", "SweepResult", "parameters_hash", "run_point", "run_sweep",
           "internal_force_slopes", "write_csv", "write_plots"]

#: Bumped when the meaning of a row changes (invalidates every cache).
SWEEP_VERSION = 2

DEFAULT_RADIUS_ERRORS_MM = tuple(np.round(np.arange(-10.0, 10.0 + 1e-9, 2.5), 6).tolist())
DEFAULT_GAIN_SCALES = (0.5, 1.0, 2.0)
DEFAULT_SCALED_GAINS = ("kp", "k_object", "kf", "ki")
#: the gains a scale may multiply (the anti-windup clamp and the squeeze are not gains)
SCALABLE_GAINS = ("kp", "kd", "k_object", "kf", "ki")
#: what the sweep says on Ctrl-C, and on a second one
_STOPPING = Stopping("coop_sweep", "points", "cached")

#: Ranges of the options (module docstring).
MAX_RADIUS_ERROR_MM = 1000.0
MAX_GAIN_SCALE = 1e12
MAX_DURATION = 60.0
MAX_JOBS = 256
MAX_GRID_POINTS = 100_000
#: the most points a start:stop:step range may expand to
MAX_RANGE_POINTS = 10_000

#: The file marking a directory as a sweep's own (written first).
MARKER = ".coop_sweep"
OUTPUT_FILES = ("sweep.csv", "summary.json", "internal_force.png", "object_error.png")



class SweepError(RuntimeError):
    """A sweep that cannot run at all (bad option, unusable output directory)."""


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

    def count(self, *statuses: str) -> int:
        """How many rows have one of ``statuses``."""
        return sum(row["status"] in statuses for row in self.rows)

    @property
    def failed(self) -> int:
        """Rows whose point failed its verdict, was rejected or raised."""
        return self.count(*FAILED_STATUSES)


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
    gain scale: the flattened shared and ``coop_ik`` parameters, the ``coop_sim``
    effort limit, the duration, the scaled gain names, the verdict thresholds and
    :data:`SWEEP_VERSION`."""
    flat = load_parameter_file(params_file, "coop_ik")
    limit = load_parameter_file(params_file, "coop_sim").get("effort_limit")
    blob = json.dumps({"params": {k: _jsonable(v) for k, v in sorted(flat.items())},
                       "effort_limit": _jsonable(limit), "duration": float(duration),
                       "scaled_gains": list(scaled_gains),
                       "thresholds": dataclasses.asdict(VerdictThresholds()),
                       "version": SWEEP_VERSION}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _cache_name(law: str, dr_mm: float, scale: float, digest: str) -> str:
    """One plain file name (no separator: it stays inside ``cache/``)."""
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", law)
    return f"{safe}__dr{dr_mm:+.6f}mm__x{scale:.6g}__{digest[:16]}.json"


def _worker_init(params_file: str, duration: float) -> None:
    pool_worker_start()
    point_setup(params_file, duration)      # plan the reference once per worker


# -- validation (nothing is written before it passes) ---------------------------------------

def _check_range(option: str, value, low: float, high: float, what: str,
                 note: str = "") -> None:
    """``value`` is a finite real number in (low, high]."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) \
            or not math.isfinite(value) or not low < value <= high:
        raise SweepError(f"{option}: {value!r} is out of range: {what} must be finite and "
                         f"in ({low:g}, {high:g}]{note}")


def _check_numbers(option: str, values: Sequence, low: float, high: float, what: str,
                   note: str = "") -> None:
    """``values`` is non-empty, without repeats, and each in (low, high]."""
    if not values:
        raise SweepError(f"{option}: no values given; {what} must be finite and in "
                         f"({low:g}, {high:g}]{note}")
    for value in values:
        _check_range(option, value, low, high, what, note)
    check_unique(option, values, SweepError)


def _validate_grid(grid: SweepGrid, nominal_radius: float) -> None:
    from coop_control.laws import check_law_names
    check_law_names("--laws", grid.laws, SweepError)
    check_names("--scaled-gains", "gain", "gains", grid.scaled_gains, SCALABLE_GAINS, SweepError)
    _check_numbers("--radius-errors", grid.radius_errors_mm, -1e3 * nominal_radius,
                   MAX_RADIUS_ERROR_MM, "radius errors [mm]", f" (the true radius, nominal "
                   f"{nominal_radius:g} m + error, must stay positive)")
    _check_numbers("--gain-scales", grid.gain_scales, 0.0, MAX_GAIN_SCALE, "gain scales")
    _check_range("--duration", grid.duration, STEADY_SPAN, MAX_DURATION, "the duration [s]",
                 f" (longer than the {STEADY_SPAN:g} s steady-state window)")
    size = len(grid.laws) * len(grid.radius_errors_mm) * len(grid.gain_scales)
    if size > MAX_GRID_POINTS:
        raise SweepError(f"the grid has {size} points (laws x radius errors x gain scales); "
                         f"at most {MAX_GRID_POINTS} are allowed")


def default_jobs() -> int:
    """``os.cpu_count()``, at most :data:`MAX_JOBS`."""
    return min(os.cpu_count() or 1, MAX_JOBS)


def _validate_jobs(jobs) -> None:
    if isinstance(jobs, bool) or not isinstance(jobs, numbers.Integral) \
            or not 1 <= jobs <= MAX_JOBS:
        raise SweepError(f"--jobs: {jobs!r} is out of range: worker processes must be an "
                         f"integer in 1..{MAX_JOBS}")


def _load_parameters(params_file: Path) -> CaseStudyParameters:
    """The shared parameters of a valid parameter file (its task and effort limit
    checked too)."""
    try:
        check_parameter_file(params_file)
        params = CaseStudyParameters.from_file(params_file)
        CaseStudyTask.from_file(params_file)
        effort_limit(str(params_file), 2 * params.arm.link_lengths.size)
    except ParameterError as exc:
        text = str(exc)
        raise SweepError(text if text.startswith("parameter file") else
                         f"parameter file {params_file}: {text}") from None
    return params


def _unusable(out_dir: Path, cause: str) -> SweepError:
    return SweepError(f"output directory {out_dir} is not usable: {cause} "
                      f"(choose a writable --out)")


def _check_output_dir(out_dir: Path) -> None:
    """Refuse, changing nothing, an output directory the sweep may not write into:
    only a new, empty or earlier sweep's directory is accepted (module docstring)."""
    existing = out_dir
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise _unusable(out_dir, f"{existing} is not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise _unusable(out_dir, f"{existing} is not writable")
    if existing == out_dir:
        _check_earlier_sweep(out_dir)


def _check_earlier_sweep(out_dir: Path) -> None:
    try:
        entries = sorted(entry.name for entry in out_dir.iterdir())
    except OSError as exc:
        raise _unusable(out_dir, exc.strerror or str(exc)) from None
    if entries and MARKER not in entries:
        raise SweepError(f"output directory {out_dir} already holds {len(entries)} "
                         f"entr{'y' if len(entries) == 1 else 'ies'} (e.g. {entries[0]!r}) "
                         f"that no sweep wrote (no {MARKER} marker); nothing was changed: "
                         f"choose a new or empty --out")
    cache = out_dir / "cache"
    if cache.is_symlink() or (cache.exists() and not cache.is_dir()):
        raise _unusable(out_dir, f"{cache} is not a plain directory")
    for name in OUTPUT_FILES:
        if (out_dir / name).is_dir() and not (out_dir / name).is_symlink():
            raise _unusable(out_dir, f"{out_dir / name} is a directory")


def _prepare_output_dir(out_dir: Path) -> None:
    """Create the directory, its marker (first) and ``cache/``."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        marker = out_dir / MARKER
        if not marker.exists():
            marker.write_text("written by coop_sweep: a rerun with this --out reuses cache/ "
                              "and replaces sweep.csv, summary.json and the plots\n")
        (out_dir / "cache").mkdir(exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out_dir / "cache", prefix=".write-test-"):
            pass
    except OSError as exc:
        raise _unusable(out_dir, exc.strerror or str(exc)) from None


# -- the sweep -----------------------------------------------------------------------------

def _load_cached(path: Path, digest: str,
                 point: tuple[str, float, float]) -> dict[str, Any] | None:
    """The cached row of ``point``, or None (missing, unreadable, stale, another point's)."""
    try:
        row = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(row, dict) or row.get("params_hash") != digest \
            or (row.get("law"), row.get("radius_error_mm"), row.get("gain_scale")) != point:
        return None
    return {field: row.get(field, "") for field in CSV_FIELDS}


def _cached_rows(points, out_dir: Path, digest: str) -> dict[tuple[str, float, float], dict]:
    """{point: row} of the ``points`` found in the cache."""
    rows = {}
    for point in points:
        row = _load_cached(out_dir / "cache" / _cache_name(*point, digest), digest, point)
        if row is not None:
            rows[point] = row
    return rows


def run_sweep(grid: SweepGrid, out_dir: str | Path, *, params_file: str | Path | None = None,
              jobs: int | None = None, progress: bool | None = None, force: bool = False,
              plots: bool = True) -> SweepResult:
    """Run (or load from the cache) every point of ``grid``; write the CSV, the plots
    and the summary into ``out_dir``.  ``jobs``: worker processes (default
    ``os.cpu_count()``, at most :data:`MAX_JOBS`; 1 runs in this process);
    ``progress``: a tqdm bar (default: when stderr is a terminal).  Raises
    :class:`SweepError`, having written nothing, for a bad option or an unusable
    output directory (module docstring); failing points are rows, not exceptions."""
    if not str(out_dir).strip():
        raise SweepError("--out is empty: name the output directory")
    out_dir = Path(out_dir)
    params_file = Path(params_file or parameter_file())
    jobs = default_jobs() if jobs is None else jobs
    params = _load_parameters(params_file)
    _validate_grid(grid, params.object.radius)
    _validate_jobs(jobs)
    digest = parameters_hash(params_file, grid.duration, grid.scaled_gains)
    _check_output_dir(out_dir)
    _prepare_output_dir(out_dir)
    points = grid.points()
    rows = {} if force else _cached_rows(points, out_dir, digest)
    n_cached = len(rows)
    todo = [point for point in points if point not in rows]
    if todo:
        _compute(todo, rows, out_dir, str(params_file), grid, digest, jobs, progress)
    result = SweepResult([rows[p] for p in points], computed=len(todo), cached=n_cached)
    _write_outputs(result, out_dir, {"params_hash": digest, "params_file": str(params_file),
                                     "duration": grid.duration,
                                     "scaled_gains": list(grid.scaled_gains)}, plots)
    return result


def _write_outputs(result: SweepResult, out_dir: Path, header: dict[str, Any],
                   plots: bool) -> None:
    """sweep.csv, summary.json (``header`` + counts + slopes) and the plots."""
    summary = dict(header, points=len(result.rows), failed_points=result.failed,
                   status_counts={status: result.count(status) for status in STATUSES},
                   internal_force_slope_N_per_mm=internal_force_slopes(result.rows))
    try:
        result.csv_path = write_csv(result.rows, out_dir / "sweep.csv")
        result.summary_path = replace_file(out_dir / "summary.json", lambda tmp: tmp.write_text(
            json.dumps(summary, indent=2) + "\n"))
        if plots:
            result.plots = write_plots(result.rows, out_dir)
    except OSError as exc:
        raise SweepError(f"cannot write the results into {out_dir}: "
                         f"{exc.strerror or exc}") from None


def _compute(todo, rows, out_dir: Path, params_file: str, grid: SweepGrid, digest: str,
             jobs: int, progress: bool | None) -> None:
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
            replace_file(path, lambda tmp: tmp.write_text(json.dumps(row, sort_keys=True)))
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
        pool = ProcessPoolExecutor(max_workers=jobs, mp_context=context,
                                   initializer=_worker_init,
                                   initargs=(params_file, grid.duration))
        stopping = False
        try:
            with sigint_blocked():          # the workers are spawned by the submits
                futures = {pool.submit(run_point, params_file, *point, *args): point
                           for point in todo}
            for future in as_completed(futures):
                point = futures[future]
                try:
                    row = future.result()
                except Exception as exc:  # noqa: BLE001 - e.g. a worker killed
                    row = blank_row(*point, digest)
                    row.update(status="error",
                               message=f"worker failed: {type(exc).__name__}: {exc}")
                finish(point, row)
        except KeyboardInterrupt:
            stopping = True
            _STOPPING.first()
            raise
        finally:                            # Ctrl-C: the running points end, no new one
            shutdown_pool(pool, _STOPPING.again if stopping else None)
    finally:
        if bar is not None:
            bar.close()
