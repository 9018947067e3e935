"""The closed loop of :mod:`coop_bringup.closed_loop` as one compiled kernel, for
sweeps and robustness studies.

:func:`run_closed_loop <coop_bringup.closed_loop.run_closed_loop>` steps the
simulator core, the actuation core and the controller core from Python, period by
period.  :func:`run_fused` runs the same loop (its module docstring, steps 1-4) in
one numba call: the simulator's RK4 step and projection (:mod:`coop_sim.closed_chain`,
the same compiled functions the simulator core calls, joint friction included), its
wrist wrenches, the sensor offsets, the controller core (reference sample,
in-control test, soft start, refusal of a torque that is not finite), the built-in
laws (10), (14)-(15) and the internal-force law, the command delay and the actuation
core (fallback hold and brake, effort limit).  The laws compute through
:mod:`coop_control.law_kernels` and the brake through
:func:`coop_model.kernels.gravity_compensation`, the kernels the Python objects call, so
both paths record the same run to the last bit (``tests/test_fused_loop.py``, for every
built-in law, with and without uncertainty).

What the kernel does not model takes the Python path (:func:`fusable` says why):
a law that is not one of :data:`FUSED_LAWS` exactly (a plug-in, or a subclass), law
switches, an emergency stop, a simulator subclass other than the sweeps' and
studies', or a sensors callable other than
:class:`~coop_bringup.study_sensors.SensorOffsets`.

A step that fails (it diverges, or its torque is not finite) ends the kernel with
the simulator at the last good state; :func:`run_fused` then makes that last step
through the simulator core itself, so the failure raises exactly the exception of
the Python path.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from numba import njit

from coop_control.controller_core import IN_CONTROL_TOLERANCE, RECENT_COMMANDS
from coop_control.force_law import ObjectSpaceForceLaw
from coop_control.laws import ControlLaw, JointSpaceLaw, ObjectSpaceLaw
from coop_control.soft_start import SoftStart
from coop_control import law_kernels
from coop_model.kernels import gravity_compensation, half_object_weight
from coop_model.kinetostatics import reported_wrench, rotate
from coop_sim import closed_chain
from coop_sim.actuation import Actuation
from coop_sim.simulator import MAX_CONSTRAINT_VIOLATION, MAX_SPEED, ClosedChainSimulator

from .study_sensors import SensorOffsets, StudySimulator
from .sweep_point import _WatchedSimulator

__all__ = ["FUSED_LAWS", "FUSED_SIMULATORS", "fusable", "loop_of", "run_fused"]

#: the laws the kernel computes, by their code in it
FUSED_LAWS = {JointSpaceLaw: 0, ObjectSpaceLaw: 1, ObjectSpaceForceLaw: 2}

#: how the kernel's loop ended: every sample recorded; a step failed (the state is the
#: last good one); the wrenches of a state could not be computed
_FINISHED, _STEP_FAILED, _OUTPUTS_FAILED = 0, 1, 2


#: the simulator cores the kernel models (their steps, wrenches and counters)
FUSED_SIMULATORS = (ClosedChainSimulator, _WatchedSimulator, StudySimulator)


def fusable(simulator: ClosedChainSimulator, laws: Sequence[ControlLaw],
            schedule: Sequence[tuple[int, int]], *, emergency_stop=None, sensors=None,
            soft_start: SoftStart | None = None) -> str | None:
    """Why this loop cannot run as the kernel, or None when it can."""
    if len(laws) != 1 or len(schedule) != 1:
        return "it switches laws"
    if type(laws[0]) not in FUSED_LAWS:
        return f"its law {type(laws[0]).__name__} ({laws[0].name}) is not compiled"
    if emergency_stop is not None:
        return "it has an emergency stop"
    if type(simulator) not in FUSED_SIMULATORS:
        return f"its simulator is a {type(simulator).__name__}"
    if sensors is not None and not isinstance(sensors, SensorOffsets):
        return "its sensors are a Python callable"
    if soft_start is not None and soft_start.active:
        return "a soft start is under way"
    return None


def loop_of(law_name: str) -> str:
    """Which loop the sweeps and studies run law ``law_name`` in: ``compiled`` (this
    kernel) or ``python`` (a plug-in law, or a subclass of a built-in one)."""
    from coop_control.laws import available_laws
    return "compiled" if available_laws().get(law_name) in FUSED_LAWS else "python"


@njit(cache=True)
def _max_abs(vec):
    """max |vec|, NaN if any entry is NaN (as numpy's max)."""
    worst = 0.0
    for v in vec:
        if np.isnan(v):
            return np.nan
        worst = max(worst, abs(v))
    return worst


@njit(cache=True)
def _finite(vec):
    for v in vec:
        if not np.isfinite(v):
            return False
    return True


@njit(cache=True)
def _law(code, belief, q, qd, wrenches, q_d, qd_d, gains, squeeze, control_period, wpinv_go,
         integral):
    """(torque, r) of law ``code`` (:data:`FUSED_LAWS`) through the kernels its
    ``compute`` calls (r NaN for (10)); ``gains`` rows: K_p, K_D (n each), then K,
    K_F, K_I dt and the integrator limit (3 each)."""
    nj = q.size
    kd = gains[1, :nj]
    if code == 0:
        return (law_kernels.joint_space_torque(belief, q, qd, q_d, qd_d, gains[0, :nj], kd,
                                               wpinv_go), np.full(3, np.nan))
    if code == 1:
        return law_kernels.object_space_torque(belief, q, qd, q_d, qd_d, kd, gains[2, :3],
                                               wpinv_go)
    torque, r, _, _ = law_kernels.object_space_force_torque(
        belief, q, qd, wrenches, _finite(wrenches.ravel()), q_d, qd_d, kd, gains[2, :3],
        gains[3, :3], gains[4, :3], gains[5, :3], squeeze, control_period, wpinv_go, integral)
    return torque, r


@njit(cache=True)
def _quintic(tau):
    """s and ds/dtau of :func:`coop_model.trajectory.quintic_timing`."""
    if tau <= 0.0:
        return 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0
    t2 = tau * tau
    t3 = t2 * tau
    return 10.0 * t3 - 15.0 * t3 * tau + 6.0 * t3 * t2, 30.0 * t2 - 60.0 * t3 + 30.0 * t2 * t2


@njit(cache=True)
def _loop(plant, x, tau_held, t, belief, code, gains, squeeze, control_period, ref_q, ref_qd,
          ref_index, soft, actuation, last_command, has_last, last_time, friction, offsets,
          delay, n_steps, dt, period_ns):
    """The loop of :mod:`coop_bringup.closed_loop` (steps 1-4) from state ``x`` (held
    torque ``tau_held``, simulated time ``t``); the arguments are those
    :func:`run_fused` packs.  Returns (how it ended, the sample it ended at, the
    records, the simulator's and the actuation's state, the counters)."""
    nj = tau_held.size
    samples = n_steps + 1
    soft_on, soft_duration, soft_threshold = soft[0] > 0.0, soft[1], soft[2]
    hold_timeout = actuation[0, 0]
    brake_damping, clip_limit, count_limit = actuation[1], actuation[2], actuation[3]
    friction_on, viscous, coulomb, slip = friction[2, 0] > 0.0, friction[0], friction[1], friction[2, 1]
    dq, dqd, dw = offsets
    sensors_on = dq.shape[0] > 0
    records = (np.empty((samples, nj)), np.empty((samples, nj)), np.full((samples, nj), np.nan),
               np.empty((samples, nj)), np.empty((samples, 3)), np.empty((samples, 3)),
               np.empty((samples, 2, 3)), np.empty((samples, 3)), np.full((samples, 3), np.nan))
    rec_q, rec_qd, rec_tau, rec_effort, rec_pose, rec_twist, rec_wrench, rec_internal, rec_error = records
    wpinv_go = half_object_weight(belief)
    integral = np.zeros(3)
    work = closed_chain.workspace(plant.lengths.shape[1])
    recent = np.full((RECENT_COMMANDS, nj), np.nan)
    answered = np.zeros(samples, dtype=np.bool_)
    counts = np.zeros(6, dtype=np.int64)     # commands, refused, soft starts, missed, clipped, watched
    soft_on_now = False
    soft_offset = np.zeros(nj)
    soft_t0 = 0.0
    applied = np.zeros(nj)
    ending = _FINISHED
    for k in range(samples):
        q = x[:nj].copy()                                                # 1. measure
        qd = x[nj + 3:2 * nj + 3].copy()
        force = tau_held.copy()
        if friction_on:
            force += closed_chain.friction_torque(qd, viscous, coulomb, slip)
        try:
            lam = closed_chain.wrenches_into(plant, x, force, work)
        except Exception:  # noqa: BLE001 - a singular constraint system at this state
            return (_OUTPUTS_FAILED, k, records, answered, x, tau_held, t, applied, last_command,
                    has_last, last_time, counts, integral)
        phi = x[nj + 2]
        h1 = reported_wrench(lam[0].copy(), rotate(phi, plant.grasp_points[0]))
        h2 = reported_wrench(lam[1].copy(), rotate(phi, plant.grasp_points[1]))
        rec_q[k] = q
        rec_qd[k] = qd
        rec_effort[k] = tau_held
        rec_pose[k] = x[nj:nj + 3]
        rec_twist[k] = x[2 * nj + 3:]
        rec_wrench[k] = lam
        rec_internal[k] = 0.5 * (h1 - h2)
        if sensors_on:                                                   # what is measured
            q_m, qd_m, w_m = q + dq[k], qd + dqd[k], lam + dw[k]
        else:
            q_m, qd_m, w_m = q, qd, lam
        t_c = (k * period_ns) * 1e-9                                     # 3. the controller core
        q_d = ref_q[ref_index[k]].copy()
        qd_d = ref_qd[ref_index[k]].copy()
        if soft_on:
            if not soft_on_now:
                in_control = False
                for i in range(RECENT_COMMANDS):
                    if _max_abs(recent[i] - tau_held) <= IN_CONTROL_TOLERANCE:    # NaN rows never are
                        in_control = True
                if not in_control and _max_abs(q_m - q_d) > soft_threshold:
                    soft_on_now, soft_t0, soft_offset = True, t_c, q_m - q_d
                    counts[2] += 1
            if soft_on_now:
                tau_s = (t_c - soft_t0) / soft_duration
                if tau_s >= 1.0:
                    soft_on_now = False
                else:
                    s, ds = _quintic(tau_s)
                    q_d = q_d + (1.0 - s) * soft_offset
                    qd_d = qd_d - (ds / soft_duration) * soft_offset
        torque, r = _law(code, belief, q_m, qd_m, w_m, q_d, qd_d, gains, squeeze, control_period,
                         wpinv_go, integral)
        if _finite(torque):
            recent[counts[0] % RECENT_COMMANDS] = torque
            counts[0] += 1
            answered[k] = True
            rec_tau[k] = torque
            rec_error[k] = r
        else:
            counts[1] += 1
        if k == n_steps:
            break
        source = max(0, k - delay)                                       # 4. actuation, step
        if answered[source]:
            applied = rec_tau[source].copy()
            last_command, has_last, last_time = applied, True, t
        else:
            counts[3] += 1
            if has_last and t - last_time <= hold_timeout:
                applied = last_command
            else:
                applied = gravity_compensation(plant, q) - brake_damping * qd
        if np.any(np.abs(applied) > clip_limit):
            counts[4] += 1
        applied = np.minimum(np.maximum(applied, -clip_limit), clip_limit)
        if not _finite(applied):
            ending = _STEP_FAILED
            break
        try:
            x1 = closed_chain.step_from(plant, x, applied, dt, viscous, coulomb, slip,
                                        friction_on, work)
            sane = closed_chain.divergence(plant, x1, MAX_SPEED, MAX_CONSTRAINT_VIOLATION)[0] \
                == closed_chain.SANE
        except Exception:  # noqa: BLE001 - a singular constraint system
            sane = False
        if not sane:
            ending = _STEP_FAILED
            break
        if np.any(np.abs(applied) > count_limit):
            counts[5] += 1
        x = x1
        t += dt
        tau_held = applied.copy()
    return (ending, k, records, answered, x, tau_held, t, applied, last_command, has_last,
            last_time, counts, integral)


def _gains(law: ControlLaw) -> tuple[np.ndarray, np.ndarray]:
    """The law's validated gains as the kernel's rows (see :func:`_law`) and its squeeze."""
    n = law.model.n_joints
    rows = np.zeros((6, max(n, 3)))
    for row, name in enumerate(("kp", "kd", "k_object", "kf")):
        value = getattr(law, name, None)
        if value is not None:
            rows[row, :value.size] = value
    if isinstance(law, ObjectSpaceForceLaw):
        rows[4, :3] = law._ki_dt
        rows[5, :3] = law.force_integral_limit
        return rows, np.array(law.squeeze, dtype=float)
    return rows, np.zeros(3)


def run_fused(simulator: ClosedChainSimulator, law: ControlLaw, reference, n_steps: int,
              dt: float, *, soft_start: SoftStart | None, actuation: Actuation,
              sensors: SensorOffsets | None = None, command_delay: int = 0) -> dict[str, Any]:
    """Run the loop of :func:`~coop_bringup.closed_loop.run_closed_loop` (one law from
    sample 0, ``reference`` a checked :class:`~coop_control.controller_core.JointReference`)
    in the kernel; leaves ``simulator``, ``actuation``, ``soft_start`` and ``law`` as
    the Python path leaves them, and raises what it raises for a step that fails.
    Returns the records: ``q``, ``qd``, ``tau``, ``effort``, ``object_pose``,
    ``object_twist``, ``tip_wrenches``, ``internal_wrench``, ``object_space_error``."""
    nj = simulator.model.n_joints
    period_ns = int(round(dt * 1e9))
    stamps = np.arange(n_steps + 1, dtype=np.int64) * period_ns
    ref_index = np.clip(np.rint((stamps - reference.t0_ns) / reference.dt_ns), 0,
                        len(reference) - 1).astype(np.int64)          # JointReference.sample
    soft = np.zeros(3) if soft_start is None else \
        np.array([1.0, soft_start.duration, soft_start.threshold], dtype=float)
    fallback = actuation._fallback
    limits = np.empty((4, nj))
    limits[0] = fallback.hold_timeout
    limits[1] = fallback.brake_damping
    limits[2] = np.broadcast_to(actuation._effort_limit, (nj,))
    limits[3] = np.broadcast_to(getattr(simulator, "effort_limit", math.inf), (nj,))
    friction = np.zeros((3, nj))
    joint_friction = getattr(simulator, "friction", None)
    if joint_friction is not None and joint_friction.active:
        friction[0], friction[1] = joint_friction.viscous, joint_friction.coulomb
        friction[2, :2] = 1.0, joint_friction.slip_velocity
    if sensors is None:
        offsets = (np.zeros((0, nj)), np.zeros((0, nj)), np.zeros((0, 2, 3)))
    else:
        offsets = tuple(np.ascontiguousarray(a, dtype=float)
                        for a in (sensors.q, sensors.qd, sensors.wrenches))
    law.reset()
    gains, squeeze = _gains(law)
    last = fallback.last_command
    (ending, k, records, answered, x, tau_held, t, applied, last_command, has_last, last_time,
     counts, integral) = _loop(
        simulator._arrays, simulator._x.copy(), simulator.torque, float(simulator.t),
        law._arrays, FUSED_LAWS[type(law)], gains, squeeze, float(law.control_period),
        reference.q, reference.qd, ref_index, soft, limits,
        np.zeros(nj) if last is None else np.array(last, dtype=float), last is not None,
        float(fallback.last_command_time), friction, offsets, int(command_delay), int(n_steps),
        float(dt), period_ns)
    # leave the cores as the Python path leaves them
    simulator._x, simulator._t, simulator._tau = x, float(t), tau_held
    simulator.__dict__.pop("outputs", None)
    if isinstance(simulator, _WatchedSimulator):
        simulator.saturation_steps += int(counts[5])
    fallback.missed += int(counts[3])
    if has_last:
        fallback.last_command, fallback.last_command_time = last_command, float(last_time)
    actuation.saturation_steps += int(counts[4])
    if soft_start is not None:
        soft_start.engagements += int(counts[2])
    if isinstance(law, ObjectSpaceForceLaw):
        law.integral = integral
    if ending == _OUTPUTS_FAILED:
        simulator.outputs                      # raises as the Python path does
    if ending == _STEP_FAILED:
        simulator.step(applied, dt)            # the same step: raises as the Python path does
        raise AssertionError(f"the kernel's step {k} failed but the simulator core's did not")
    names = ("q", "qd", "tau", "effort", "object_pose", "object_twist", "tip_wrenches",
             "internal_wrench", "object_space_error")
    return dict(zip(names, records))
