"""One case of a robustness study (``coop_study``): every chosen law run on the case's
plant, belief, sensors and actuation, one row per law.

A case runs the path of a sweep point (:mod:`coop_bringup.sweep_point`): the law built
on the model the controller *believes* (the case's belief parameters, their gains),
the simulator assembled on the *plant* (the case's plant parameters, its true radius)
at the nominal initial object pose, the CLIK reference planned on the belief, and
:func:`~coop_bringup.closed_loop.run_closed_loop` over them, judged as a sweep point
is (steady state over the last 0.2 s, :func:`coop_model.verdict.judge`, the sweep's
statuses).  On top, the case's sensor errors, control delay and joint friction
(:mod:`coop_bringup.study_sensors`).  With none of them, and the belief the base
file's, a case's row holds exactly the values of the sweep point of the same true
radius (``tests/test_study_sensors.py``).

A row (:data:`ROW_FIELDS`) is ``case``, ``law``, the case's design point (one column
per sampled dimension, :meth:`~coop_bringup.study_file.StudySpec.dimensions`), then
the outcome: ``status`` (``ok``, ``unsettled``, ``failed``, ``rejected``, ``error``:
as in the sweeps), ``verdict``, ``message``, ``stable``, ``settled``, ``finite``,
``simulated_s``, ``saturation_steps``, the steady internal wrench
(``internal_force_norm`` |h_i,f| [N], ``internal_force_normal`` along the grasp axis,
``internal_force_x/y``, ``internal_moment`` [N m]), the steady object error
(``object_error_x/y`` [m], ``object_error_yaw`` [rad], ``object_error_norm`` =
|(e_x, e_y)|), ``arm2_tip_force_norm`` (steady) and ``peak_tip_force``: the largest
|(f_x, f_y)| of either wrist over the whole run [N].  A value a case did not produce
(it diverged, was rejected) is None.  A row depends on its case alone: the same case
gives the same row, bit for bit, in any process (the timing is kept apart, in
:class:`CaseResult`).
"""
from __future__ import annotations

import json
import math
import os
import socket
import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from coop_control.laws import ControlLaw, available_laws, make_law
from coop_model.cooperative import CooperativeModel
from coop_model.parameters import CaseStudyParameters

from .closed_loop import CaseStudyTask, plan_case_study, run_closed_loop
from .study_file import CaseInputs
from .study_sensors import JointFriction, SensorModel, StudySimulator
from .sweep_point import NOT_RUN, PointSetup, _diverged, _finished

__all__ = ["OUTCOME_FIELDS", "ROW_FIELDS", "StudyContext", "CaseTask", "CaseResult", "run_case",
           "error_result", "blank_row"]

#: the outcome columns of a row, after ``case``, ``law`` and the design point
OUTCOME_FIELDS = (
    "status", "verdict", "message", "stable", "settled", "finite", "simulated_s",
    "saturation_steps", "internal_force_norm", "internal_force_normal", "internal_force_x",
    "internal_force_y", "internal_moment", "object_error_x", "object_error_y",
    "object_error_yaw", "object_error_norm", "arm2_tip_force_norm", "peak_tip_force",
)
ROW_FIELDS = ("case", "law") + OUTCOME_FIELDS
_BOOLEAN = ("stable", "settled", "finite")
_TEXT = ("status", "verdict", "message")
_NUMBERS = tuple(f for f in OUTCOME_FIELDS if f not in _BOOLEAN + _TEXT + ("saturation_steps",))


@dataclass(frozen=True)
class StudyContext:
    """What every case of a study shares, sent with each case (a worker on another
    machine needs no file): the study's ``key``, the base file's shared parameters
    (flattened, as (name, value) pairs), the task (goal pose, motion duration, CLIK
    gain), the effort limit per joint, the duration, the laws and the seed."""

    key: str
    shared: tuple[tuple[str, Any], ...]
    task: tuple[tuple[float, ...], float, float]
    effort_limit: tuple[float, ...]
    duration: float
    laws: tuple[str, ...]
    seed: int

    def parameters(self, overrides: dict[str, Any]) -> CaseStudyParameters:
        """The shared parameters with ``overrides``, validated."""
        return CaseStudyParameters.from_parameters({**dict(self.shared), **overrides})


@dataclass(frozen=True)
class CaseTask:
    """One case: its index, its design point ((column, value) pairs) and what it
    sets (:class:`~coop_bringup.study_file.CaseInputs`)."""

    context: StudyContext
    index: int
    point: tuple[tuple[str, float | int], ...]
    inputs: CaseInputs


@dataclass
class CaseResult:
    """The rows of one case (one per law, in the study's law order), the wall time it
    took and where it ran (``host:pid``)."""

    index: int
    rows: list[dict[str, Any]]
    wall_s: float = 0.0
    worker: str = field(default_factory=lambda: f"{socket.gethostname()}:{os.getpid()}")


def blank_row(task: CaseTask, law: str) -> dict[str, Any]:
    """The row of a law that has not (yet) run on the case."""
    row: dict[str, Any] = {"case": int(task.index), "law": law}
    row.update((column, value) for column, value in task.point)
    row.update({name: None for name in OUTCOME_FIELDS})
    row.update(status="error", verdict=NOT_RUN, message="", stable=False, settled=False,
               finite=False)
    return row


def error_result(task: CaseTask, message: str) -> CaseResult:
    """A case whose every row is an ``error`` with ``message`` (e.g. its worker died)."""
    rows = [blank_row(task, law) for law in task.context.laws]
    for row in rows:
        row["message"] = message
    return CaseResult(task.index, rows)


@dataclass(frozen=True, eq=False)
class _Prepared:
    setup: PointSetup
    plant: CooperativeModel
    nominal: CooperativeModel
    sensors: SensorModel
    friction: JointFriction
    delay: int


#: {(study key, belief): setup} of this process, the newest few
_SETUPS: dict[tuple[str, str], PointSetup] = {}
_MAX_SETUPS = 8


def _setup(context: StudyContext, belief_key: str) -> PointSetup:
    """The belief's parameters and CLIK reference (planned once per worker and belief)."""
    key = (context.key, belief_key)
    if key not in _SETUPS:
        if len(_SETUPS) >= _MAX_SETUPS:
            _SETUPS.pop(next(iter(_SETUPS)))
        _SETUPS[key] = _plan(context, belief_key)
    return _SETUPS[key]


def _plan(context: StudyContext, belief_key: str) -> PointSetup:
    params = context.parameters(json.loads(belief_key))
    n_steps = int(round(context.duration / params.control_period))
    goal, motion, k_clik = context.task
    reference = plan_case_study(params, n_steps * params.control_period,
                                CaseStudyTask(tuple(goal), motion, k_clik))
    return PointSetup(params, reference, n_steps, np.array(context.effort_limit))


class _Rejected(ValueError):
    """A case whose plant or belief cannot be built (e.g. a centre of mass off its
    link, a reference that cannot be planned)."""


def _prepare(task: CaseTask) -> _Prepared:
    """Everything the laws of a case share; :class:`_Rejected` says why the case
    cannot run."""
    context, inputs = task.context, task.inputs
    try:
        plant_params = context.parameters(inputs.plant)
    except ValueError as exc:
        raise _Rejected(f"the plant: {exc}") from None
    try:
        setup = _setup(context, json.dumps(inputs.belief, sort_keys=True))
    except ValueError as exc:
        raise _Rejected(f"the belief: {exc}") from None
    n_joints = 2 * setup.params.arm.link_lengths.size
    return _Prepared(setup, CooperativeModel.from_parameters(plant_params),
                     CooperativeModel.from_parameters(setup.params),
                     SensorModel.from_values(inputs.sensors, n_joints),
                     JointFriction.from_values(inputs.actuation, n_joints),
                     int(inputs.actuation.get("delay_periods", 0)))


#: the laws known when this process ran its first case (name -> class)
_known_laws = lru_cache(maxsize=1)(available_laws)


def _make_law(name: str, model: CooperativeModel, gains, dt: float) -> ControlLaw:
    """``make_law``, with the law classes looked up once per process (``make_law``
    scans the plug-in entry points at every call, which costs more than a case's
    closed loop); a name not known then goes through ``make_law`` (its error)."""
    cls = _known_laws().get(name)
    if cls is None:
        return make_law(name, model, gains, control_period=dt)
    return cls(model, gains, control_period=dt)


def _run_law(task: CaseTask, case: _Prepared, law: str) -> dict[str, Any]:
    """The outcome of one law on the case (the sweep point's path, module docstring)."""
    setup = case.setup
    params, dt = setup.params, setup.params.control_period
    try:
        controller = _make_law(law, case.nominal, params.gains, dt)
        simulator = StudySimulator.assembled(case.plant, params.initial_object_pose)
    except ValueError as exc:          # ParameterError too: the case cannot start
        return dict(status="rejected", message=str(exc))
    simulator.effort_limit = setup.effort_limit
    simulator.friction = case.friction
    measure = case.sensors.measurement(setup.n_steps + 1, task.context.seed, task.index)
    try:
        with np.errstate(all="ignore"):   # overflow is judged (non-finite), not printed
            run = run_closed_loop(simulator, [controller], [(0, 0)], setup.reference,
                                  setup.n_steps, dt, params.gains, sensors=measure,
                                  command_delay=case.delay)
    except (ValueError, ZeroDivisionError, FloatingPointError, np.linalg.LinAlgError) as exc:
        return _diverged(setup, simulator, exc)
    row = _finished(setup, run, simulator.saturation_steps)
    row["object_error_norm"] = math.hypot(row["object_error_x"], row["object_error_y"])
    with np.errstate(all="ignore"):
        row["peak_tip_force"] = float(np.max(np.linalg.norm(run.tip_wrenches[:, :, :2], axis=2)))
    return row


def _plain(row: dict[str, Any]) -> dict[str, Any]:
    """Python scalars only: numpy ones converted, flags as bool, texts as str, the
    outcome's numbers as float (None where there is none)."""
    out = {}
    for key, value in row.items():
        if isinstance(value, np.generic):
            value = value.item()
        if key in _BOOLEAN:
            value = bool(value)
        elif key in _TEXT:
            value = "" if value is None else str(value)
        elif key == "saturation_steps":
            value = None if value is None else int(value)
        elif key in _NUMBERS:
            value = None if value is None or value == "" else float(value)
        out[key] = value
    return out


def run_case(task: CaseTask) -> CaseResult:
    """Run every law of the study on one case; never raises for a case that fails
    (each row's status says what happened)."""
    start = time.perf_counter()
    try:
        prepared: _Prepared | Exception = _prepare(task)
    except _Rejected as exc:
        prepared = exc
    except Exception as exc:  # noqa: BLE001 - a failing case is recorded, not fatal
        prepared = RuntimeError(f"{type(exc).__name__}: {exc}")
    rows = []
    for law in task.context.laws:
        row = blank_row(task, law)
        try:
            if isinstance(prepared, _Rejected):
                row.update(status="rejected", message=str(prepared))
            elif isinstance(prepared, Exception):
                row.update(status="error", message=str(prepared))
            else:
                row.update(_run_law(task, prepared, law))
        except Exception as exc:  # noqa: BLE001 - a failing law is recorded, not fatal
            row.update(status="error", message=f"{type(exc).__name__}: {exc}")
        rows.append(_plain(row))
    return CaseResult(task.index, rows, round(time.perf_counter() - start, 3))
