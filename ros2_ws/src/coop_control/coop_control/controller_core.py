"""The controller's behaviour for one state, without ROS: what the controller node
(:mod:`coop_control.controller_node`) and the ROS-free loop
(:mod:`coop_bringup.closed_loop`) both run, as a ros2_control controller runs its
``update(time, period)``.

:class:`JointReference` is a received plan as arrays, checked once (bounds
:data:`MAX_REFERENCE_POSITION`, :data:`MAX_REFERENCE_VELOCITY`,
:data:`MAX_REFERENCE_ACCELERATION`).  :class:`ControllerCore` holds the law (built
once from the nominal model), the soft start and the controller's state: the
reference, its recent commands and its counters.  :meth:`ControllerCore.update`
answers one state (theory.md §10-11):

1. no reference yet, or a state stamped like the last one answered (or refused):
   no answer;
2. a law with ``uses_tip_wrenches`` and no wrist wrenches for this state: in
   lock-step it waits for them (no answer); in real time it answers without them;
3. the reference sample for a state stamped t is round((t - t0) / dt), held before
   the plan's start and after its end;
4. not in control (the torque the simulator applied before this state is none of
   the last :data:`RECENT_COMMANDS` commands within :data:`IN_CONTROL_TOLERANCE`:
   at start, after a hold, a brake or a clip) and more than the threshold off the
   reference: a soft start (:mod:`coop_control.soft_start`);
5. the law, (10), (14)-(15) or another: one that raises, or returns a torque that
   is not n finite values, refuses the state (:func:`law_output`; counted in
   ``refused``, no answer);
6. the command is remembered for step 4 and counted in ``commands``.

Invalid input changes nothing: a reference, a soft-start setting or a law is
checked before it is taken.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coop_model.cooperative import JOINT_NAMES

from .laws import ControlLaw, LawOutput, Measurement, Reference
from .soft_start import SoftStart, check_soft_start

__all__ = ["MAX_REFERENCE_POSITION", "MAX_REFERENCE_VELOCITY", "MAX_REFERENCE_ACCELERATION",
           "RECENT_COMMANDS", "IN_CONTROL_TOLERANCE", "MAX_REFERENCE_LAG", "ANSWERED", "WAITING", "REFUSED",
           "JointReference", "LawRefused", "law_output", "ControllerCore"]

#: Bounds of an accepted joint reference.  Positions: one turn either way [rad]; every
#: configuration of a revolute joint has an angle within it (the case study's
#: reference stays within 3 rad).  Velocities [rad/s] and accelerations [rad/s^2]:
#: about ten and a hundred times the case study's peaks (9 rad/s, 81 rad/s^2), far
#: beyond what the arms can follow.  A reference past them is a unit or encoding error.
MAX_REFERENCE_POSITION = 2.0 * math.pi
MAX_REFERENCE_VELOCITY = 100.0
MAX_REFERENCE_ACCELERATION = 1e4
#: commands remembered to tell whether the simulator applies ours
RECENT_COMMANDS = 20
#: largest difference [N m] between an applied torque and one of our commands
IN_CONTROL_TOLERANCE = 1e-9
#: a state stamped this long [s] before the reference's start or after its end is on
#: another clock
MAX_REFERENCE_LAG = 60.0
#: what :meth:`ControllerCore.update` did (``ControllerCore.outcome``)
ANSWERED, WAITING, REFUSED = "answered", "waiting", "refused"

_BOUNDS = (("position", MAX_REFERENCE_POSITION, "rad"), ("velocity", MAX_REFERENCE_VELOCITY, "rad/s"),
           ("acceleration", MAX_REFERENCE_ACCELERATION, "rad/s^2"))


def _joint_name(index: int, joints: int) -> str:
    return JOINT_NAMES[index] if joints == len(JOINT_NAMES) else f"joint {index + 1}"


@dataclass(frozen=True, eq=False)
class JointReference:
    """A joint plan sampled every ``dt_ns`` from ``t0_ns`` (the first point's time):
    q_d, qd_d, qdd_d (N, n).  Construction copies and checks the arrays: a
    ValueError names the point, the joint and the bound of a value the controller
    must not follow (module docstring)."""

    t0_ns: int
    dt_ns: int
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray

    def __post_init__(self) -> None:
        arrays = [np.array(a, dtype=float) for a in (self.q, self.qd, self.qdd)]
        shape = arrays[0].shape
        if arrays[0].size == 0:
            raise ValueError("joint_reference has no points")
        if len(shape) != 2 or any(a.shape != shape for a in arrays):
            raise ValueError(f"joint_reference positions, velocities and accelerations must be arrays of "
                             f"one shape (points, joints), got {[a.shape for a in arrays]}")
        if not all(np.isfinite(a).all() for a in arrays):
            raise ValueError("joint_reference holds non-finite values")
        for values, (label, bound, unit) in zip(arrays, _BOUNDS):
            k, i = np.unravel_index(np.argmax(np.abs(values)), shape)
            if abs(values[k, i]) > bound:
                article = "an" if label[0] in "aeiou" else "a"
                raise ValueError(f"joint_reference point {k} asks {_joint_name(i, shape[1])} for {article} "
                                 f"{label} of {values[k, i]:.6g} {unit}, beyond the bound of ±{bound:.6g} {unit}")
        if self.dt_ns <= 0:
            raise ValueError(f"joint_reference sample period must be positive, got {self.dt_ns} ns")
        for name, array in zip(("q", "qd", "qdd"), arrays):
            object.__setattr__(self, name, array)

    @classmethod
    def from_times(cls, times_ns: np.ndarray, q: np.ndarray, qd: np.ndarray,
                   qdd: np.ndarray) -> "JointReference":
        """The plan of points at ``times_ns`` (int, one per point), which must be
        evenly spaced in increasing time; a single point is held for every state."""
        times = np.asarray(times_ns, dtype=np.int64)
        dt_ns = int(times[1] - times[0]) if times.size > 1 else 1
        if times.size and (dt_ns <= 0 or np.any(np.diff(times) != dt_ns)):
            raise ValueError("joint_reference points must be evenly spaced in increasing time_from_start")
        return cls(int(times[0]) if times.size else 0, dt_ns, q, qd, qdd)

    def __len__(self) -> int:
        return len(self.q)

    @property
    def end_ns(self) -> int:
        """The time of the plan's last point."""
        return self.t0_ns + (len(self.q) - 1) * self.dt_ns

    def clock_mismatch(self, stamp_ns: int, lock_step: bool = True) -> str | None:
        """Why a state stamped ``stamp_ns`` cannot be on this plan's clock (more than
        :data:`MAX_REFERENCE_LAG` before its start or after its end), or None.  A state
        somewhat before the start is normal: the IK's ``start_delay``.  In lock-step
        the likely cause is a wall-clock plan on a simulated-time graph (or the other
        way round); in real time, where both run on the wall clock, a plan that ended
        long ago (or starts far ahead)."""
        lag = MAX_REFERENCE_LAG * 1e9
        if self.t0_ns - lag <= stamp_ns <= self.end_ns + lag:
            return None
        covers = (f"joint_reference covers t = {self.t0_ns * 1e-9:.3f} s to {self.end_ns * 1e-9:.3f} s "
                  f"but the joint states are stamped t = {stamp_ns * 1e-9:.3f} s")
        if lock_step:
            return (f"{covers}: the IK and the simulator run on different clocks (in lock-step "
                    f"every node must follow the simulator's /clock: use_sim_time:=true on the IK)")
        when = ("ended" if stamp_ns > self.end_ns else "starts")
        return (f"{covers}: the plan {when} {abs(stamp_ns - (self.end_ns if when == 'ended' else self.t0_ns)) * 1e-9:.1f} s "
                f"{'ago' if when == 'ended' else 'ahead'}, or the IK runs on another clock than the "
                f"states (real time: use_sim_time:=false on every node); publish a new goal on "
                f"object/goal for a new plan")

    def sample(self, stamp_ns: int) -> Reference:
        """The sample for a state stamped ``stamp_ns``: round((t - t0) / dt), held
        outside the plan."""
        k = int(round((stamp_ns - self.t0_ns) / self.dt_ns))
        k = min(max(k, 0), len(self.q) - 1)
        return Reference(self.q[k], self.qd[k], self.qdd[k])


class LawRefused(ValueError):
    """A law that raised, or returned a torque that is not n finite values."""


def law_output(law: ControlLaw, measurement: Measurement, reference: Reference, where: str) -> LawOutput:
    """``law.compute`` if its torque is ``measurement.q.size`` finite values, else
    :class:`LawRefused` naming the law and ``where`` (e.g. "at the state stamped 0.001000 s").
    An overflow inside the law is judged here, not warned about."""
    try:
        with np.errstate(all="ignore"):
            output = law.compute(measurement, reference)
        torque_ok = np.shape(output.torque) == measurement.q.shape and bool(np.isfinite(output.torque).all())
    except Exception as exc:  # a plug-in law may fail in any way: refuse, keep running
        raise LawRefused(f"law {law.name} fails {where}: {type(exc).__name__}: {exc}") from None
    if not torque_ok:
        raise LawRefused(f"law {law.name} returns a torque that is not {measurement.q.size} finite "
                         f"values {where}")
    return output


class ControllerCore:
    """The controller's per-state behaviour (module docstring).

    ``soft_start``: None for none.  ``lock_step``: a wrench law waits for the
    state's wrenches (else it answers without them).  After each :meth:`update`,
    ``outcome`` is :data:`ANSWERED`, :data:`WAITING` or :data:`REFUSED`, ``reason``
    says why there is no answer, and ``soft_started`` whether a soft start began.
    """

    def __init__(self, law: ControlLaw, soft_start: SoftStart | None = None, *,
                 lock_step: bool = True) -> None:
        self._law = law
        law.reset()
        self.soft_start = soft_start
        self.lock_step = bool(lock_step)
        self.reference: JointReference | None = None
        self._recent = np.full((RECENT_COMMANDS, law.model.n_joints), np.nan)
        self._answered_ns: int | None = None
        self.commands = 0
        self.refused = 0
        self.law_switches = 0
        self.outcome, self.reason, self.soft_started = WAITING, "no state yet", False
        #: why the states and the reference are on different clocks (the first state
        #: that showed it; None while they agree)
        self.clock_mismatch: str | None = None

    @property
    def law(self) -> ControlLaw:
        """The active law."""
        return self._law

    @property
    def last_command(self) -> np.ndarray | None:
        """The newest torque answered, or None before the first."""
        return None if self.commands == 0 else self._recent[(self.commands - 1) % RECENT_COMMANDS].copy()

    def set_law(self, law: ControlLaw) -> None:
        """Use ``law`` from the next state on, ``reset()`` first; a law of another name
        counts as a switch."""
        if law.model.n_joints != self._recent.shape[1]:
            raise ValueError(f"law {law.name} drives {law.model.n_joints} joints, the controller "
                             f"{self._recent.shape[1]}")
        law.reset()
        if law.name != self._law.name:
            self.law_switches += 1
        self._law = law

    def set_reference(self, reference: JointReference) -> None:
        """Follow ``reference`` from the next state on."""
        joints = reference.q.shape[1]
        if joints != self._recent.shape[1]:
            raise ValueError(f"joint_reference has {joints} joints, the controller {self._recent.shape[1]}")
        self.reference = reference
        self.clock_mismatch = None

    def set_soft_start(self, duration: float, threshold: float) -> None:
        """Soft-start settings (theory.md §10); a soft start under way keeps its shift."""
        check_soft_start(duration, threshold)
        if self.soft_start is None:
            self.soft_start = SoftStart(duration, threshold)
        else:
            self.soft_start.duration, self.soft_start.threshold = float(duration), float(threshold)

    def in_control(self, applied_effort: np.ndarray) -> bool:
        """Whether ``applied_effort`` (the torque the simulator held before the
        state) is one of our recent commands."""
        effort = np.asarray(applied_effort)
        if effort.shape != (self._recent.shape[1],):
            return False
        return bool((np.abs(self._recent - effort).max(axis=1) <= IN_CONTROL_TOLERANCE).any())

    def update(self, stamp_ns: int, q: np.ndarray, qd: np.ndarray, applied_effort: np.ndarray,
               wrenches: np.ndarray | None = None) -> LawOutput | None:
        """The command for the state stamped ``stamp_ns`` (q, qd: finite (n,) arrays;
        ``wrenches``: the state's wrist wrenches (2, 3) or None), or None (``outcome``,
        ``reason``)."""
        self.soft_started = False
        reference, law = self.reference, self._law
        if reference is None:
            return self._none(WAITING, "no reference yet")
        if stamp_ns == self._answered_ns:
            return self._none(WAITING, "this state is answered already")
        if not law.uses_tip_wrenches:
            wrenches = None
        elif wrenches is None and self.lock_step:
            return self._none(WAITING, "waiting for the wrist wrenches of this state")
        if self.clock_mismatch is None:
            self.clock_mismatch = reference.clock_mismatch(stamp_ns, self.lock_step)
        t = stamp_ns * 1e-9
        sample = reference.sample(stamp_ns)
        soft = self.soft_start
        if soft is not None:
            if not soft.active and not self.in_control(applied_effort):
                self.soft_started = soft.engage(t, q, sample)
            sample = soft.apply(t, sample)
        self._answered_ns = stamp_ns          # answered or refused, once
        try:
            output = law_output(law, Measurement(q, qd, wrenches), sample, f"at the state stamped {t:.6f} s")
        except LawRefused as exc:
            self.refused += 1
            return self._none(REFUSED, str(exc))
        self._recent[self.commands % RECENT_COMMANDS] = output.torque
        self.commands += 1
        self.outcome, self.reason = ANSWERED, ""
        return output

    def _none(self, outcome: str, reason: str) -> None:
        self.outcome, self.reason = outcome, reason
        return None
