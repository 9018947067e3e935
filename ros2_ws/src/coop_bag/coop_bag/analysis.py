"""The case-study metrics on plain arrays (docs/theory.md §13).

- Object location error: desired minus measured object pose, e = x_d - x (the sign of
  the controller's r), yaw wrapped to [-pi, pi).  The desired pose is the NOMINAL
  kinematics applied to the joint reference, x_d = mean of the two arms' object poses
  ``model.object_poses(q_d)`` (yaw averaged on the circle), with q_d interpolated
  linearly at the measured pose times (held outside the plan).
- Steady state: the mean over the last ``window`` = 0.2 s of each series (samples with
  t >= t_last - window, t_last the series' last time).
- Peak: max over the run of |(fx, fy)| of arm 2's tip force.
- A switched run also gets the steady state before each switch: the mean over the
  ``window`` before the switch time (samples with t_s - window <= t < t_s).
- Every run gets its verdict (:mod:`coop_bag.verdicts`) under ``thresholds``.
- The nominal model of a run is the one its controller believed: the parameters its
  bag carries (:mod:`coop_bag.provenance`); a bag without them (recorded without
  ``--params-file``, or by an older version) is analysed with the project's default
  model, and metrics.json, the report and the CLI say so.
- Runs are named by :func:`coop_bag.runinfo.run_names`: two runs of one law by the
  law and their bag directories.
- The results replace only what is recognisably an earlier analysis
  (:func:`coop_bag.outputs.check_results_directory`), and are written into a hidden
  directory beside them first, then renamed into place: a link is never followed.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from coop_model.angles import wrap_angle
from coop_model.kinetostatics import absolute_relative
from coop_model.parameters import CaseStudyParameters, ParameterError
from coop_model.verdict import VerdictThresholds

from .checks import path_argument
from .errors import BagError
from .outputs import check_results_directory
from .provenance import recorded_parameters
from .reader import open_bag
from .runinfo import RunInfo, run_info, run_names
from .series import RunSeries, series_from_bag
from .verdicts import verdict_entry

__all__ = ["nominal_model", "desired_object_pose", "object_error", "steady_state_mean",
           "metrics_from_series", "metrics_document", "switch_metrics", "analyze",
           "model_warning", "STEADY_WINDOW", "RECORDED_MODEL", "DEFAULT_MODEL"]

#: "steady state means the mean over the last 0.2 s" (docs/theory.md §13).
STEADY_WINDOW = 0.2
_EPS = 1e-9
#: metrics.json ``model`` of a run: from its bag's parameters, or the project's default
RECORDED_MODEL = "recorded"
DEFAULT_MODEL = "default (the bag carries no parameters)"


def nominal_model(parameters: CaseStudyParameters | None = None):
    """The nominal cooperative model of ``parameters`` (default: the project's
    shipped parameters, :mod:`coop_model.schema`)."""
    from coop_model import CooperativeModel
    if parameters is None:
        parameters = CaseStudyParameters.defaults()
    return CooperativeModel.from_parameters(parameters)


def model_warning(document: dict[str, Any]) -> str | None:
    """One line naming the runs of a metrics document analysed with the default model,
    None when every run had its own."""
    names = [name for name, m in document["laws"].items() if m["model"] != RECORDED_MODEL]
    if not names:
        return None
    return (f"{', '.join(names)}: analysed with the project's default nominal model: the "
            f"bag carries no parameters (recorded without --params-file, or by an older "
            f"version), so the object error holds only if the run used the default parameters")


def interpolate_reference(series: RunSeries, times: np.ndarray) -> np.ndarray:
    """q_d at ``times`` (linear per joint, held before the first / after the last point)."""
    ref_t, ref_q = series.reference_time, series.reference_positions
    return np.column_stack([np.interp(times, ref_t, ref_q[:, j]) for j in range(ref_q.shape[1])])


def desired_object_pose(q_d: np.ndarray, model: Any) -> np.ndarray:
    """Desired object pose (N, 3) from joint references (N, 6): the absolute pose x_a of
    the two arms' nominal object poses (coop_model.kinetostatics.absolute_relative)."""
    out = np.empty((q_d.shape[0], 3))
    cache: dict[bytes, np.ndarray] = {}
    for i, q in enumerate(q_d):
        key = q.tobytes()
        pose = cache.get(key)
        if pose is None:
            pose = cache[key] = absolute_relative(model.object_poses(q))[0]
        out[i] = pose
    return out


def object_error(series: RunSeries, model: Any | None = None) -> np.ndarray:
    """Object location error e = x_d - x at the measured pose times, (N, 3)."""
    model = nominal_model() if model is None else model
    desired = desired_object_pose(interpolate_reference(series, series.pose_time), model)
    error = desired - series.pose
    error[:, 2] = wrap_angle(error[:, 2])
    return error


def steady_state_mean(times: np.ndarray, values: np.ndarray,
                      window: float = STEADY_WINDOW) -> np.ndarray:
    """Mean of ``values`` over the samples with t >= t_last - window."""
    if len(times) == 0:
        return np.full(values.shape[1] if values.ndim == 2 else 1, np.nan)
    mask = times >= times[-1] - window - _EPS
    return values[mask].mean(axis=0)


def _between(times: np.ndarray, start: float, end: float) -> np.ndarray:
    return (times >= start - _EPS) & (times < end - _EPS)


def _floats(values: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=float).ravel()]


def metrics_from_series(series: RunSeries, model: Any | None = None,
                        error: np.ndarray | None = None,
                        window: float = STEADY_WINDOW) -> dict[str, Any]:
    """The per-law entry of metrics.json for one run."""
    error = object_error(series, model) if error is None else error
    force = np.asarray(series.arm2_force, dtype=float).reshape(-1, 2)
    internal = np.asarray(series.internal_wrench, dtype=float).reshape(-1, 3)
    peak = float(np.max(np.hypot(force[:, 0], force[:, 1]))) if len(force) else float("nan")
    return {
        "steady_state": {
            "object_error": _floats(steady_state_mean(series.pose_time, error, window)),
            "internal_wrench": _floats(steady_state_mean(series.internal_time, internal, window)),
            "arm2_tip_force": _floats(steady_state_mean(series.arm2_time, force, window)),
        },
        "peak": {"arm2_tip_force_norm": peak},
        "samples": int(len(series.pose_time)),
    }


def switch_metrics(series: RunSeries, error: np.ndarray, info: RunInfo,
                   window: float = STEADY_WINDOW) -> list[dict[str, Any]]:
    """Per switch of ``info``: its time, the laws before and after, and the steady state
    over the ``window`` before it (``before`` is None when no pose falls in it)."""
    signals = [("object_error", series.pose_time, error),
               ("internal_wrench", series.internal_time,
                np.asarray(series.internal_wrench, dtype=float).reshape(-1, 3)),
               ("arm2_tip_force", series.arm2_time,
                np.asarray(series.arm2_force, dtype=float).reshape(-1, 2))]
    out = []
    for time_s, before, after in info.transitions():
        end = time_s - series.t0_ns * 1e-9      # switch times are simulation times
        steady = None
        if _between(series.pose_time, end - window, end).any():
            steady = {}
            for key, times, values in signals:
                mask = _between(times, end - window, end)
                steady[key] = _floats(values[mask].mean(axis=0) if mask.any()
                                      else np.full(values.shape[1], np.nan))
        out.append({"time_s": time_s, "from": before, "to": after, "before": steady})
    return out


def metrics_document(runs: Iterable[RunSeries], model: Any | None = None,
                     errors: dict[str, np.ndarray] | None = None) -> dict[str, Any]:
    """{"laws": {name: metrics}} for several runs (``run.law`` names them; they must be
    distinct); ``errors`` by name, else computed with ``model`` (default: the project's)."""
    laws: dict[str, Any] = {}
    sources: dict[str, str] = {}
    for run in runs:
        if run.law in laws:
            raise BagError(f"two runs named {run.law!r} ({sources[run.law]} and {run.source}); "
                           f"give each run a name of its own")
        sources[run.law] = run.source
        err = errors.get(run.law) if errors else None
        laws[run.law] = metrics_from_series(run, model, err)
    return {"laws": laws}


def _write_results(out: Path, document: dict[str, Any], runs: list[RunSeries],
                   errors: dict[str, np.ndarray], figures: bool) -> None:
    """metrics.json, the figures and report.md into a hidden directory in ``out``, then
    each renamed into place (replacing a file, never following a link)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=".coop_bag-analysis-", dir=out))
        try:
            (staging / "metrics.json").write_text(json.dumps(document, indent=2) + "\n",
                                                  encoding="utf-8")
            names: list[str] = []
            if figures:
                from .figures import write_figures
                names = write_figures(runs, errors, staging)
            from .report import report_markdown
            (staging / "report.md").write_text(report_markdown(document, runs, names),
                                               encoding="utf-8")
            for name in ["metrics.json", *names, "report.md"]:
                os.replace(staging / name, out / name)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
    except OSError as exc:
        raise BagError(f"cannot write results to {out}: {exc.strerror or exc}") from None


def analyze(bags: Iterable[str | Path], out_dir: str | Path, *, figures: bool = True,
            thresholds: VerdictThresholds | None = None, force: bool = True) -> dict[str, Any]:
    """Read ``bags``, judge every run under ``thresholds`` (default
    :class:`VerdictThresholds`), write metrics.json, report.md and the figures into
    ``out_dir``; returns the metrics document (``document["laws"][name]["verdict"]``;
    ``["model"]`` is :data:`RECORDED_MODEL` or :data:`DEFAULT_MODEL`).

    ``out_dir`` is checked before any bag is read (BagError): an earlier analysis in it
    is replaced only with ``force`` (the CLI's ``--force``; default True for callers
    that checked it themselves, as ``case_study all`` does), and a file that is not
    this project's, or a link, never."""
    out = path_argument(out_dir, "output directory", "a directory")
    try:
        check_results_directory(out, force)
    except ParameterError as exc:
        raise BagError(str(exc)) from None
    thresholds = VerdictThresholds() if thresholds is None else thresholds
    opened = [open_bag(b) for b in bags]
    if not opened:
        raise BagError("no bags given")
    infos = [run_info(bag) for bag in opened]
    names = run_names([info.name for info in infos], [bag.path for bag in opened])
    recorded = [recorded_parameters(bag) for bag in opened]
    default = nominal_model() if any(p is None for p in recorded) else None
    models = [default if p is None else nominal_model(p) for p in recorded]
    runs = [series_from_bag(bag, name) for bag, name in zip(opened, names)]
    errors = {r.law: object_error(r, m) for r, m in zip(runs, models)}
    document = metrics_document(runs, errors=errors)
    for bag, info, run, parameters in zip(opened, infos, runs, recorded):
        entry = document["laws"][run.law]
        entry.update(verdict_entry(bag, info, entry["steady_state"]["object_error"], thresholds))
        entry["switches"] = switch_metrics(run, errors[run.law], info)
        entry["model"] = DEFAULT_MODEL if parameters is None else RECORDED_MODEL
    _write_results(out, document, runs, errors, figures)
    return document
