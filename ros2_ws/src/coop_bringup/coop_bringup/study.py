"""Robustness studies of the ROS-free case study (``coop_study``, issue 15): N cases
drawn from an uncertainty file (:mod:`coop_bringup.study_file`), every chosen law run
on each (:mod:`coop_bringup.study_case`), on this machine or a Dask cluster
(:mod:`coop_bringup.study_engine`), one row per (case, law) in ``results.parquet``,
and a summary (:mod:`coop_bringup.study_summary`)::

    coop_study --out bags/study                        # 1024 cases, every law, shipped file
    coop_study --out /tmp/s --cases 64 --laws joint_space,object_space --duration 1
    coop_study --out bags/study --engine dask --scheduler tcp://10.0.0.5:8786

**Design.** The sampled quantities are the dimensions of a unit cube (in a fixed
order, :meth:`~coop_bringup.study_file.StudySpec.dimensions`); ``--sampler sobol``
(default: scrambled Sobol' points) or ``lhs`` (Latin hypercube) draws N points of it
with ``scipy.stats.qmc``, seeded by ``--seed``, and each dimension's quantile
function maps them to values.  The same seed gives the same cases on every machine
(with the pinned scipy).  The first N Sobol' points do not depend on N: a study of
1024 cases holds the 128 of a 128-case study of the same seed and reuses them.  The
noise of case i is drawn from (seed, i) (:func:`~coop_bringup.study_sensors.noise_rng`).

**The journal.** Each finished case is written at once, as one JSON file
``cases/<key>/<case>.json`` (``key``: a hash of everything a row depends on: the
uncertainty file's meaning, the base parameter file, the laws, the duration, the
sampler and seed, and for ``lhs`` the number of cases; case files of other keys are
left alone).  A rerun with the same options (after Ctrl-C, a crash, a power cut)
loads the finished cases, checks each holds its own design point, and computes only
the others; a case with an ``error`` row is computed again.  ``--force`` recomputes
every case.  Ctrl-C (or SIGTERM) stops submitting, keeps the cases that were
running when they finish, and ends with exit status 130.

**Outputs** in ``--out``, which must be new, empty, or an earlier study's (it holds
the marker :data:`MARKER`, written first); anything else is refused and left
untouched: ``results.parquet`` (:data:`~coop_bringup.study_case.ROW_FIELDS` and the
design point's columns, sorted by case then law), ``summary.json`` and
``summary.md`` (per law: quantiles, the probability of exceeding each limit with a
95 % confidence interval, the parameters ranked by influence), ``ecdf.png`` and
``tornado.png``, and ``cases/``.  The result files are replaced as a whole (written
beside, then renamed); nothing else in the directory is touched.

Parquet (pyarrow) rather than CSV: typed columns (the integer delay stays an integer,
a missing value is a null, not an empty string), floats stored bit for bit, one file
any dataframe library reads column by column.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
import os
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from coop_model import schema
from coop_model.parameters import (CaseStudyParameters, ParameterError, check_parameter_file,
                                   load_parameter_file)
from coop_model.verdict import VerdictThresholds

from .closed_loop import CaseStudyTask
from .config import parameter_file
from .fused_loop import loop_of
from .study_case import OUTCOME_FIELDS, CaseResult, CaseTask, StudyContext
from .study_engine import ENGINES, EngineError, default_jobs, open_engine
from .study_file import (Dimension, StudyFileError, StudySpec, load_study_file, point_values,
                         resolve_case, study_file)
from .study_summary import DEFAULT_LIMITS, METRICS, summarize, write_plots, write_summary
from .sweep_outputs import replace_file
from .sweep_point import STEADY_SPAN

__all__ = ["STUDY_VERSION", "MARKER", "SAMPLERS", "MAX_CASES", "MAX_JOBS", "MAX_DURATION",
           "StudyError", "StudyInterrupted", "StudyOptions", "StudyResult", "design_points",
           "run_study", "read_results"]

#: Bumped when the meaning of a row changes (a new key for every case).
STUDY_VERSION = 1
MARKER = ".coop_study"
RESULTS = "results.parquet"
OUTPUT_FILES = (RESULTS, "summary.json", "summary.md", "ecdf.png", "tornado.png")
SAMPLERS = ("sobol", "lhs")
MAX_CASES = 1_000_000
MAX_JOBS = 256
MAX_DURATION = 60.0
MAX_SEED = 2 ** 63 - 1


class StudyError(RuntimeError):
    """A study that cannot run at all (bad option or file, unusable output directory,
    unreachable cluster): nothing was written."""


class StudyInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM: ``done`` of ``total`` cases are in the journal."""

    def __init__(self, done: int, total: int, out_dir: Path) -> None:
        super().__init__(f"{done} of {total} cases done")
        self.done, self.total, self.out_dir = done, total, out_dir


@dataclass(frozen=True)
class StudyOptions:
    """What to study: the uncertainty file (None: the shipped one), the base parameter
    file (None: the shipped one), the number of cases, the sampler and its seed, the
    laws (empty: every available law), the simulated duration of each run, the limits
    whose exceedance is estimated ({metric: limit}, :data:`~coop_bringup.study_summary.METRICS`),
    and where to run (engine, scheduler address, jobs: processes or local Dask workers)."""

    study_file: str | Path | None = None
    params_file: str | Path | None = None
    cases: int = 1024
    sampler: str = "sobol"
    seed: int = 0
    laws: tuple[str, ...] = ()
    duration: float = 2.0
    limits: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_LIMITS))
    engine: str = "local"
    scheduler: str | None = None
    jobs: int | None = None


@dataclass
class StudyResult:
    """The rows (sorted by case, then law), how many cases were computed and how many
    came from the journal, the study's key, the summary and the files written."""

    rows: list[dict[str, Any]]
    computed: int
    reused: int
    key: str
    dimensions: tuple[Dimension, ...]
    summary: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    engine: str = ""
    results_path: Path | None = None
    files: tuple[Path, ...] = ()

    def count(self, *statuses: str) -> int:
        return sum(row["status"] in statuses for row in self.rows)


# -- options -------------------------------------------------------------------------------

def _integer(option: str, value, low: int, high: int, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not low <= value <= high:
        raise StudyError(f"{option}: {value!r} is out of range: {what} must be an integer in "
                         f"{low}..{high}")
    return int(value)


def _validate(options: StudyOptions) -> tuple[tuple[str, ...], int, dict[str, float]]:
    """The laws, the jobs and the limits of valid options (StudyError otherwise)."""
    from coop_control.laws import available_laws, check_law_names
    laws = tuple(options.laws) or tuple(available_laws())
    check_law_names("--laws", laws, StudyError)
    _integer("--cases", options.cases, 1, MAX_CASES, "the number of cases")
    if options.sampler not in SAMPLERS:
        raise StudyError(f"--sampler: unknown sampler {options.sampler!r}; known: "
                         f"{', '.join(SAMPLERS)}")
    _integer("--seed", options.seed, 0, MAX_SEED, "the seed")
    duration = options.duration
    if isinstance(duration, bool) or not isinstance(duration, numbers.Real) \
            or not math.isfinite(duration) or not STEADY_SPAN < duration <= MAX_DURATION:
        raise StudyError(f"--duration: {duration!r} is out of range: the duration [s] must be "
                         f"finite and in ({STEADY_SPAN:g}, {MAX_DURATION:g}] (longer than the "
                         f"{STEADY_SPAN:g} s steady-state window)")
    limits = {}
    for name, value in dict(options.limits).items():
        if name not in METRICS:
            raise StudyError(f"--limit: unknown metric {name!r}; known: {', '.join(METRICS)}")
        if isinstance(value, bool) or not isinstance(value, numbers.Real) \
                or not math.isfinite(value) or value <= 0.0:
            raise StudyError(f"--limit {name}: {value!r} must be a finite number > 0 "
                             f"[{METRICS[name].unit}]")
        limits[name] = float(value)
    if options.engine not in ENGINES:
        raise StudyError(f"--engine: unknown engine {options.engine!r}; known: {', '.join(ENGINES)}")
    if options.scheduler is not None:
        if options.engine != "dask":
            raise StudyError("--scheduler is an address for --engine dask; the local engine "
                             "takes --jobs")
        if not str(options.scheduler).strip():
            raise StudyError("--scheduler is empty: give the scheduler's address, e.g. "
                             "tcp://10.0.0.5:8786")
    jobs = default_jobs() if options.jobs is None else options.jobs
    jobs = _integer("--jobs", jobs, 1, MAX_JOBS, "worker processes")
    return laws, min(jobs, MAX_JOBS), limits


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


@dataclass(frozen=True)
class _Base:
    shared: dict[str, Any]
    true_radius: float
    task: tuple[tuple[float, ...], float, float]
    effort_limit: tuple[float, ...]
    links: int


def _load_base(params_file: Path) -> _Base:
    """The base parameter file, validated as the nodes take it (schema defaults, then
    the file)."""
    try:
        check_parameter_file(params_file)
        shared = {k: _jsonable(v) for k, v in
                  {**schema.defaults("/**"), **load_parameter_file(params_file)}.items()}
        params = CaseStudyParameters.from_parameters(shared)
        links = params.arm.link_lengths.size
        sim = {**schema.defaults("coop_sim"), **load_parameter_file(params_file, "coop_sim")}
        sim = schema.validate("coop_sim", {k: sim[k] for k in ("true_radius", "effort_limit")},
                              complete=False, links=links)
        task = CaseStudyTask.from_file(params_file)
    except ParameterError as exc:
        text = str(exc)
        raise StudyError(text if text.startswith("parameter file") else
                         f"parameter file {params_file}: {text}") from None
    return _Base(shared, float(sim["true_radius"]),
                 (tuple(float(v) for v in task.goal_pose), float(task.motion_duration),
                  float(task.k_clik)), tuple(float(v) for v in sim["effort_limit"]), links)


def study_key(spec: StudySpec, base: _Base, laws: Sequence[str], duration: float, sampler: str,
              seed: int, cases: int) -> str:
    """SHA-256 (hex) of everything a row depends on (module docstring)."""
    meaning = {k: v for k, v in spec.as_dict().items() if k != "description"}
    blob = json.dumps({"version": STUDY_VERSION, "spec": meaning,
                       "shared": dict(sorted(base.shared.items())),
                       "true_radius": base.true_radius, "task": base.task,
                       "effort_limit": base.effort_limit, "laws": list(laws),
                       "duration": float(duration), "sampler": sampler, "seed": int(seed),
                       "cases": int(cases) if sampler == "lhs" else None,
                       "thresholds": dataclasses.asdict(VerdictThresholds()),
                       "steady_span": STEADY_SPAN}, sort_keys=True, default=_jsonable)
    return hashlib.sha256(blob.encode()).hexdigest()


def design_points(dims: Sequence[Dimension], cases: int, sampler: str,
                  seed: int) -> list[dict[str, float | int]]:
    """The design: one {column: value} per case (module docstring)."""
    if not dims:
        return [{} for _ in range(cases)]
    from scipy.stats import qmc
    if sampler == "sobol":
        engine = qmc.Sobol(len(dims), scramble=True, rng=seed)
    else:
        engine = qmc.LatinHypercube(len(dims), rng=seed)
    with warnings.catch_warnings():     # Sobol' balance is best for powers of 2: a note only
        warnings.simplefilter("ignore", UserWarning)
        unit = engine.random(cases)
    columns = []
    for j, dim in enumerate(dims):
        values = dim.distribution.ppf(unit[:, j])
        columns.append([int(v) for v in values] if dim.distribution.integer else
                       [float(v) for v in values])
    return [{dim.column: columns[j][i] for j, dim in enumerate(dims)} for i in range(cases)]


# -- the output directory --------------------------------------------------------------------

def _unusable(out_dir: Path, cause: str) -> StudyError:
    return StudyError(f"output directory {out_dir} is not usable: {cause} (choose a writable --out)")


def _check_output_dir(out_dir: Path, key: str, force: bool) -> None:
    """Refuse, changing nothing, a directory the study may not write into: one that
    is not a study's, or (without ``force``) one holding another study's results."""
    existing = out_dir
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise _unusable(out_dir, f"{existing} is not a directory")
    try:    # a real probe (as root, os.access says yes everywhere)
        os.rmdir(tempfile.mkdtemp(prefix=".coop-probe-", dir=existing))
    except OSError as exc:
        raise _unusable(out_dir, f"cannot create anything in {existing} ({exc.strerror})") from None
    if existing != out_dir:
        return
    entries = sorted(entry.name for entry in out_dir.iterdir())
    if entries and MARKER not in entries:
        raise StudyError(f"output directory {out_dir} already holds {len(entries)} "
                         f"entr{'y' if len(entries) == 1 else 'ies'} (e.g. {entries[0]!r}) that "
                         f"no study wrote (no {MARKER} marker); nothing was changed: choose a "
                         f"new or empty --out")
    cases = out_dir / "cases"
    if cases.is_symlink() or (cases.exists() and not cases.is_dir()):
        raise _unusable(out_dir, f"{cases} is not a plain directory")
    for name in OUTPUT_FILES:
        path = out_dir / name
        if path.is_dir() and not path.is_symlink():
            raise _unusable(out_dir, f"{path} is a directory")
    try:
        earlier = json.loads((out_dir / "summary.json").read_text()).get("key")
    except (OSError, ValueError, AttributeError):
        earlier = None
    if earlier and earlier != key and not force:
        raise StudyError(f"output directory {out_dir} holds the results of another study (key "
                         f"{str(earlier)[:16]}: other cases, laws, seed or files); nothing was "
                         f"changed: choose another --out, rerun that study's command to resume "
                         f"it, or pass --force to replace its results")


def _prepare_output_dir(out_dir: Path, key: str) -> Path:
    """Create the directory, its marker (first) and the journal directory of ``key``."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        marker = out_dir / MARKER
        if not marker.exists():
            marker.write_text("written by coop_study: a rerun with this --out resumes from "
                              "cases/ and replaces results.parquet, summary.* and the plots\n")
        journal = out_dir / "cases" / key[:16]
        journal.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=journal, prefix=".write-test-"):
            pass
    except OSError as exc:
        raise _unusable(out_dir, exc.strerror or str(exc)) from None
    return journal


def _case_path(journal: Path, index: int) -> Path:
    return journal / f"{index:07d}.json"


def _load_case(journal: Path, task: CaseTask) -> CaseResult | None:
    """The journaled result of ``task``, or None (missing, unreadable, another
    study's or point's, or with an error row: computed again)."""
    try:
        doc = json.loads(_case_path(journal, task.index).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("key") != task.context.key \
            or doc.get("index") != task.index or doc.get("point") != dict(task.point):
        return None
    rows = doc.get("rows")
    if not isinstance(rows, list) or [r.get("law") for r in rows if isinstance(r, dict)] \
            != list(task.context.laws) or any(r.get("status") == "error" for r in rows):
        return None
    return CaseResult(task.index, rows, float(doc.get("wall_s", 0.0)), str(doc.get("worker", "")))


def _save_case(journal: Path, task: CaseTask, result: CaseResult) -> None:
    doc = {"key": task.context.key, "index": task.index, "point": dict(task.point),
           "rows": result.rows, "wall_s": result.wall_s, "worker": result.worker}
    replace_file(_case_path(journal, task.index), lambda tmp: tmp.write_text(json.dumps(doc)))


# -- results ---------------------------------------------------------------------------------

def _schema(dims: Sequence[Dimension]):
    import pyarrow as pa
    fields = [pa.field("case", pa.int64()), pa.field("law", pa.string())]
    fields += [pa.field(d.column, pa.int64() if d.distribution.integer else pa.float64())
               for d in dims]
    for name in OUTCOME_FIELDS:
        kind = (pa.string() if name in ("status", "verdict", "message") else
                pa.bool_() if name in ("stable", "settled", "finite") else
                pa.int64() if name == "saturation_steps" else pa.float64())
        fields.append(pa.field(name, kind))
    return pa.schema(fields)


def write_results(rows: Sequence[Mapping[str, Any]], dims: Sequence[Dimension], path: Path,
                  metadata: Mapping[str, str]) -> Path:
    """``rows`` as a Parquet file (zstd), replaced as a whole."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    schema_ = _schema(dims).with_metadata({k: str(v) for k, v in metadata.items()})
    table = pa.Table.from_pylist([dict(r) for r in rows], schema=schema_)
    return replace_file(path, lambda tmp: pq.write_table(table, tmp, compression="zstd"))


def read_results(path: str | Path):
    """A study's ``results.parquet`` as a pyarrow Table."""
    import pyarrow.parquet as pq
    return pq.read_table(path)


# -- the study -------------------------------------------------------------------------------

def run_study(options: StudyOptions, out_dir: str | Path, *, force: bool = False,
              plots: bool = True, progress: bool | None = None,
              on_result: Callable[[int, int], None] | None = None) -> StudyResult:
    """Run (or load from the journal) every case and write the results, the summary
    and the plots into ``out_dir`` (module docstring).  ``progress``: a tqdm bar
    (default: when stderr is a terminal); ``on_result(done, total)`` is called after
    each case is journaled.  Raises :class:`StudyError`, having written nothing, for
    bad options or an unusable output directory, and :class:`StudyInterrupted` on
    Ctrl-C / SIGTERM (the finished cases kept); failing cases are rows."""
    start = time.perf_counter()
    if not str(out_dir).strip():
        raise StudyError("--out is empty: name the output directory")
    out_dir = Path(out_dir)
    laws, jobs, limits = _validate(options)
    base = _load_base(Path(options.params_file or parameter_file()))
    try:
        spec = load_study_file(options.study_file or study_file(), base.links)
    except StudyFileError as exc:
        raise StudyError(str(exc)) from None
    dims = spec.dimensions()
    key = study_key(spec, base, laws, options.duration, options.sampler, options.seed,
                    options.cases)
    context = StudyContext(key, tuple(sorted(base.shared.items())), base.task,
                           base.effort_limit, float(options.duration), laws, int(options.seed))
    points = design_points(dims, options.cases, options.sampler, options.seed)
    tasks = []
    for index, point in enumerate(points):
        try:
            inputs = resolve_case(spec, point, base.shared, base.true_radius)
        except (KeyError, ValueError) as exc:   # pragma: no cover - the file is validated
            raise StudyError(f"case {index}: {exc}") from None
        tasks.append(CaseTask(context, index, tuple(point_values(spec, inputs).items()), inputs))
    _check_output_dir(out_dir, key, force)
    try:
        engine = open_engine(options.engine, jobs, options.scheduler)
        engine.__enter__()
    except EngineError as exc:
        raise StudyError(str(exc)) from None
    try:
        journal = _prepare_output_dir(out_dir, key)
        results: dict[int, CaseResult] = {}
        if not force:
            for task in tasks:
                found = _load_case(journal, task)
                if found is not None:
                    results[task.index] = found
        reused = len(results)
        todo = [task for task in tasks if task.index not in results]
        _compute(engine, todo, results, journal, len(tasks), progress, on_result, out_dir)
        description = engine.describe()
    finally:
        engine.__exit__(None, None, None)
    rows = [row for index in range(len(tasks)) for row in results[index].rows]
    result = StudyResult(rows, len(todo), reused, key, dims, engine=description)
    header = {"key": key, "study_file": str(options.study_file or study_file()),
              "params_file": str(options.params_file or parameter_file()),
              "cases": options.cases, "sampler": options.sampler, "seed": options.seed,
              "laws": list(laws), "loops": {law: loop_of(law) for law in laws},
              "duration": options.duration, "spec": spec.as_dict(),
              "computed": len(todo), "reused": reused,
              "compute_s": round(sum(results[t.index].wall_s for t in todo), 3)}
    try:
        result.results_path = write_results(rows, dims, out_dir / RESULTS,
                                            {"coop_study.key": key,
                                             "coop_study.version": STUDY_VERSION})
        result.summary = summarize(rows, dims, laws, limits, header)
        files = [result.results_path, *write_summary(result.summary, out_dir)]
        if plots:
            files += write_plots(rows, dims, result.summary, out_dir)
        result.files = tuple(files)
    except OSError as exc:
        raise StudyError(f"cannot write the results into {out_dir}: {exc.strerror or exc}") from None
    result.wall_s = time.perf_counter() - start
    return result


def _compute(engine, todo: Sequence[CaseTask], results: dict[int, CaseResult], journal: Path,
             total: int, progress: bool | None, on_result, out_dir: Path) -> None:
    by_index = {task.index: task for task in todo}
    show = sys.stderr.isatty() if progress is None else bool(progress)
    bar = None
    if show and todo:
        from tqdm import tqdm
        bar = tqdm(total=len(todo), desc="study", unit="case", file=sys.stderr)

    def done(result: CaseResult) -> None:
        if result.index in results:         # a case run twice (a lost worker): kept once
            return
        task = by_index[result.index]
        if not any(row["status"] == "error" for row in result.rows):
            _save_case(journal, task, result)
        results[result.index] = result
        if bar is not None:
            bar.update(1)
        if on_result is not None:
            on_result(len(results), total)

    try:
        if todo:
            engine.run(todo, done)
    except KeyboardInterrupt:
        raise StudyInterrupted(sum(1 for i in results if _case_path(journal, i).exists()),
                               total, out_dir) from None
    finally:
        if bar is not None:
            bar.close()
