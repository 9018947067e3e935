"""One point of a parameter sweep (:mod:`coop_bringup.sweep`): the closed loop of
:mod:`coop_bringup.closed_loop` at one law, radius error and gain scale, its steady
state (mean over the last 0.2 s) and its verdict (:func:`coop_model.verdict.judge`).

Row ``status``:

- ``ok``: the verdict passed and the internal force settled;
- ``unsettled``: the verdict passed, but the internal force still varies by more
  than max(1 N, 5 %) over the last 0.2 s (e.g. the slow mode of the object-space
  law on short runs): a warning, not a failure;
- ``failed``: the verdict failed; ``verdict`` names the failures (diverged,
  non-finite, incomplete, saturated, unsettled) and ``message`` their reasons.  A
  run that diverged has no steady state (its values are empty);
- ``rejected``: the point could not start (the law refused the scaled gains, or
  the true object cannot be assembled); ``verdict`` is ``not run``;
- ``error``: any other exception, with its message; ``verdict`` is ``not run``;
  not cached, so a rerun retries it.  Also a run whose law refused every state (it
  raised, or gave no finite torque): ``message`` says why.

``failed``, ``rejected`` and ``error`` are :data:`FAILED_STATUSES`.  ``stable`` is
the verdict's ``passed``; ``settled``: passed and the internal force settled.

Saturation: this loop applies every torque as commanded, while the ROS simulator
clips it to its ``coop_sim.effort_limit``; every applied step with a command beyond
that limit counts in ``saturation_steps`` (the verdict allows none).
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Sequence

import numpy as np

from coop_control.laws import make_law
from coop_ik.clik import JointTrajectory
from coop_model.cooperative import CooperativeModel
from coop_model.parameters import (CaseStudyParameters, Gains, load_parameter_file,
                                   require_vector)
from coop_model.verdict import RunFacts, Verdict, judge
from coop_sim.simulator import ClosedChainSimulator

from .closed_loop import CaseStudyTask, ClosedLoopRun, plan_case_study, run_closed_loop

__all__ = ["CSV_FIELDS", "STATUSES", "FAILED_STATUSES", "NOT_RUN", "STEADY_SPAN",
           "PointSetup", "effort_limit", "point_setup", "scale_gains", "blank_row", "run_point"]

#: Columns of sweep.csv.  Forces in N, moments in N m, errors in m / rad, radius in mm.
CSV_FIELDS = (
    "law", "radius_error_mm", "gain_scale", "true_radius_m", "status", "verdict", "stable",
    "settled", "finite", "simulated_s", "saturation_steps",
    "internal_force_norm", "internal_force_normal", "internal_force_x", "internal_force_y",
    "internal_moment", "object_error_x", "object_error_y", "object_error_yaw",
    "arm2_tip_force_norm", "message", "wall_s", "params_hash",
)
STATUSES = ("ok", "unsettled", "failed", "rejected", "error")
FAILED_STATUSES = ("failed", "rejected", "error")
#: the ``verdict`` of a point that never ran
NOT_RUN = "not run"

#: Steady-state window (s) and the settling thresholds of the internal force.
STEADY_SPAN = 0.2
UNSETTLED_FORCE_ABS = 1.0
UNSETTLED_FORCE_REL = 0.05


@dataclass(frozen=True, eq=False)
class PointSetup:
    """What every point of a sweep shares: the parameters, the CLIK reference over
    ``n_steps`` control periods and the effort limit [N m] per joint."""

    params: CaseStudyParameters
    reference: JointTrajectory
    n_steps: int
    effort_limit: np.ndarray

    @property
    def requested_duration(self) -> float:
        """The duration the loop runs: a whole number of control periods."""
        return self.n_steps * self.params.control_period


def effort_limit(params_file: str, n_joints: int) -> np.ndarray:
    """The ``coop_sim`` section's ``effort_limit`` (what the ROS simulator clips to)."""
    return require_vector(load_parameter_file(params_file, "coop_sim"), "effort_limit",
                          n_joints, positive=True)


@lru_cache(maxsize=4)
def point_setup(params_file: str, duration: float) -> PointSetup:
    """The setup of a worker (the reference planned once per process)."""
    params = CaseStudyParameters.from_file(params_file)
    n_steps = int(round(duration / params.control_period))
    reference = plan_case_study(params, n_steps * params.control_period,
                                CaseStudyTask.from_file(params_file))
    return PointSetup(params, reference, n_steps,
                      effort_limit(params_file, 2 * params.arm.link_lengths.size))


def scale_gains(gains: Gains, names: Sequence[str], scale: float) -> Gains:
    """``gains`` with the fields ``names`` multiplied by ``scale``."""
    return dataclasses.replace(gains, **{name: np.asarray(getattr(gains, name), dtype=float)
                                         * scale for name in names})


class _WatchedSimulator(ClosedChainSimulator):
    """The simulator, counting the steps commanded beyond ``effort_limit``."""

    effort_limit: np.ndarray = np.array([math.inf])
    saturation_steps: int = 0

    def step(self, tau: np.ndarray, dt: float) -> None:
        if np.any(np.abs(np.asarray(tau, dtype=float)) > self.effort_limit):
            self.saturation_steps += 1
        super().step(tau, dt)


def blank_row(law: str, radius_error_mm: float, gain_scale: float, digest: str) -> dict[str, Any]:
    """A row of a point that has not (yet) run."""
    row: dict[str, Any] = {field: "" for field in CSV_FIELDS}
    row.update(law=law, radius_error_mm=float(radius_error_mm), gain_scale=float(gain_scale),
               verdict=NOT_RUN, stable=False, settled=False, finite=False, params_hash=digest)
    return row


def _judged(verdict: Verdict, facts: RunFacts) -> dict[str, Any]:
    return dict(verdict=verdict.status, stable=verdict.passed, finite=facts.finite,
                simulated_s=facts.simulated_s, saturation_steps=facts.saturation_steps,
                status="ok" if verdict.passed else "failed", message="; ".join(verdict.reasons))


def _diverged(setup: PointSetup, simulator: _WatchedSimulator, exc: Exception) -> dict[str, Any]:
    facts = RunFacts(setup.requested_duration, simulator.t, None, diverged=True,
                     saturation_steps=simulator.saturation_steps)
    row = _judged(judge(facts), facts)
    row["message"] += f" ({type(exc).__name__}: {exc})"
    return row


def _finished(setup: PointSetup, run: ClosedLoopRun, saturation_steps: int) -> dict[str, Any]:
    arrays = (run.q, run.qd, run.tau, run.object_pose, run.tip_wrenches, run.internal_wrench)
    facts = RunFacts(setup.requested_duration, float(run.t[-1]),
                     tuple(run.steady_state(run.object_error, STEADY_SPAN).tolist()),
                     saturation_steps=saturation_steps,
                     finite=bool(all(np.all(np.isfinite(a)) for a in arrays)))
    row = _judged(judge(facts), facts)
    row.update(_steady_values(run))
    window = run.window(run.t[-1] - STEADY_SPAN)
    force = np.linalg.norm(run.internal_wrench[window, :2], axis=1)
    spread = float(np.ptp(force))
    row["settled"] = bool(row["stable"] and spread <= max(
        UNSETTLED_FORCE_ABS, UNSETTLED_FORCE_REL * float(np.mean(force))))
    if row["stable"] and not row["settled"]:
        row.update(status="unsettled", message=f"internal force not settled in the last "
                                               f"{STEADY_SPAN} s (spread {spread:.3g} N)")
    if run.refused == len(run):          # the law never gave a torque: nothing was tested
        row.update(status="error", message=f"the law refused every state: {run.refusal}")
    elif run.refused:
        row["message"] = "; ".join(m for m in (row["message"], f"the law refused {run.refused} "
                                               f"of {len(run)} states (first: {run.refusal})") if m)
    return row


def _steady_values(run: ClosedLoopRun) -> dict[str, float]:
    window = run.window(run.t[-1] - STEADY_SPAN)
    h_i = run.steady_state(run.internal_wrench, STEADY_SPAN)
    err = run.steady_state(run.object_error, STEADY_SPAN)
    tip2 = run.steady_state(run.tip_wrenches[:, 1, :2], STEADY_SPAN)
    phi = run.object_pose[:, 2]
    normal = run.internal_wrench[:, 0] * np.cos(phi) + run.internal_wrench[:, 1] * np.sin(phi)
    return dict(internal_force_norm=float(np.linalg.norm(h_i[:2])),
                internal_force_normal=float(np.mean(normal[window])),
                internal_force_x=float(h_i[0]), internal_force_y=float(h_i[1]),
                internal_moment=float(h_i[2]), object_error_x=float(err[0]),
                object_error_y=float(err[1]), object_error_yaw=float(err[2]),
                arm2_tip_force_norm=float(np.linalg.norm(tip2)))


def _run(params_file: str, law: str, radius_error_mm: float, gain_scale: float,
         duration: float, scaled_gains: Sequence[str]) -> dict[str, Any]:
    """The row values of one point.  The loop is assembled here rather than by
    ``run_case_study`` to keep the simulator: its time when it refuses a step and
    its count of commands beyond the effort limit."""
    setup = point_setup(params_file, duration)
    params, dt = setup.params, setup.params.control_period
    true_radius = params.object.radius + 1e-3 * radius_error_mm
    gains = scale_gains(params.gains, scaled_gains, gain_scale)
    try:
        controller = make_law(law, CooperativeModel.from_parameters(params), gains,
                              control_period=dt)
        simulator = _WatchedSimulator.assembled(
            CooperativeModel.from_parameters(params, radius=true_radius),
            params.initial_object_pose)
    except ValueError as exc:          # ParameterError too: the point cannot start
        return dict(true_radius_m=true_radius, status="rejected", message=str(exc))
    simulator.effort_limit = setup.effort_limit
    try:
        with np.errstate(all="ignore"):   # overflow is judged (non-finite), not printed
            run = run_closed_loop(simulator, [controller], [(0, 0)], setup.reference,
                                  setup.n_steps, dt, gains)
    except (ValueError, ZeroDivisionError, FloatingPointError, np.linalg.LinAlgError) as exc:
        return dict(true_radius_m=true_radius, **_diverged(setup, simulator, exc))
    return dict(true_radius_m=true_radius, **_finished(setup, run, simulator.saturation_steps))


def run_point(params_file: str, law: str, radius_error_mm: float, gain_scale: float,
              duration: float, scaled_gains: Sequence[str], digest: str = "") -> dict[str, Any]:
    """Run one grid point and return its row (:data:`CSV_FIELDS`); never raises for
    a point that fails (the status and the verdict say what happened)."""
    start = time.perf_counter()
    row = blank_row(law, radius_error_mm, gain_scale, digest)
    try:
        row.update(_run(str(params_file), law, float(radius_error_mm), float(gain_scale),
                        float(duration), tuple(scaled_gains)))
    except Exception as exc:  # noqa: BLE001 - a failing point is recorded, not fatal
        row.update(status="error", message=f"{type(exc).__name__}: {exc}")
    for key in CSV_FIELDS:
        if isinstance(row[key], float) and not math.isfinite(row[key]):
            row[key] = "nan" if math.isnan(row[key]) else ("inf" if row[key] > 0 else "-inf")
    row["wall_s"] = round(time.perf_counter() - start, 3)
    return row
