"""The simulator core: a closed-chain model built once, a state, ``step(tau, dt)``.

Mirrors MuJoCo's model/data split: :class:`ClosedChainSimulator` holds an immutable
:class:`~coop_model.CooperativeModel` (with the *true* object radius) and a state it
advances.  Invalid input raises and leaves the state as it was; so does a step
whose result is no state of the system (:class:`SimulationDiverged`).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from coop_model.cooperative import ELBOW_SIGNS, CooperativeModel
from coop_model.kinetostatics import internal_wrench, reported_wrench, rotate

from . import closed_chain

__all__ = ["SimState", "SimOutputs", "ClosedChainSimulator", "SimulationDiverged",
           "MAX_SPEED", "MAX_CONSTRAINT_VIOLATION"]

#: Largest speed of a state [rad/s for the joints and the object's rotation, m/s for
#: the object's centre].  The case study peaks at 9 rad/s and 3 m/s; at 1e3 rad/s a
#: joint turns a radian per 1 ms step, which no RK4 step of the trigonometric
#: dynamics resolves: past it the state is numerical, not physical.
MAX_SPEED = 1e3
#: Largest grasp-constraint violation |Phi| of a state [m, rad]: the tolerance an
#: initial state is admitted with; a step's projection leaves ~1e-13 (§6 asks < 1e-8).
MAX_CONSTRAINT_VIOLATION = 1e-6


@dataclass(frozen=True, eq=False)
class SimState:
    """The simulated system at time t: joints, object pose (x, y, phi) and twist."""

    t: float
    q: np.ndarray
    qd: np.ndarray
    object_pose: np.ndarray
    object_twist: np.ndarray


@dataclass(frozen=True, eq=False)
class SimOutputs:
    """Ground-truth wrenches at the current state under the held torque (§2, §6).

    ``tip_wrenches[j]`` is lambda_j, the wrench end effector j exerts on the object
    (world axes, at the tip; what an ideal wrist sensor reads); ``reported_wrenches[j]``
    is h_j = G_j^T lambda_j at the object centre; ``internal_wrench`` is h_i of (3).
    """

    tip_wrenches: np.ndarray
    reported_wrenches: np.ndarray
    internal_wrench: np.ndarray
    torque: np.ndarray


class SimulationDiverged(ValueError):
    """A step whose result is no state of the system: non-finite, the object beyond
    the arms' reach, faster than :data:`MAX_SPEED`, off the grasp by more than
    :data:`MAX_CONSTRAINT_VIOLATION`, or a singular constraint system.  The state is
    left as it was, at time ``t``; ``reason`` names the bound and the value."""

    def __init__(self, t: float, dt: float, reason: str) -> None:
        super().__init__(f"integration diverged at t = {t:.6g} s (the step to {t + dt:.6g} s): "
                         f"{reason}; state left unchanged")


class ClosedChainSimulator:
    """Exact closed-chain dynamics of two arms holding a disk (docs/theory.md §4).

    The state vector is (q, p_o, phi_o, qd, v_o).  Construct it with
    :meth:`assembled` to start at rest on the true grasp points (§5).
    """

    def __init__(self, model: CooperativeModel, q: np.ndarray, object_pose: np.ndarray,
                 qd: np.ndarray | None = None, object_twist: np.ndarray | None = None,
                 t: float = 0.0) -> None:
        self.model = model
        self._arrays = model.kernel_arrays()
        n = model.n_joints
        q = _vector("q", q, n)
        object_pose = _vector("object_pose", object_pose, 3)
        qd = np.zeros(n) if qd is None else _vector("qd", qd, n)
        object_twist = np.zeros(3) if object_twist is None else _vector("object_twist", object_twist, 3)
        x = np.concatenate([q, object_pose, qd, object_twist])
        violation = np.max(np.abs(closed_chain.constraint_residual(self._arrays, x)))
        if violation > 1e-6:
            raise ValueError(f"initial state violates the grasp constraints by {violation:.3g}: "
                             f"the tips are not on the object's grasp points")
        for _ in range(3):  # Gauss-Newton: from the 1e-6 admitted here to rounding
            x = closed_chain.project(self._arrays, x)
        self._x = x
        self._t = float(t)
        self._tau = np.zeros(n)

    @classmethod
    def assembled(cls, model: CooperativeModel, object_pose: np.ndarray,
                  elbow_signs: tuple[float, float] = ELBOW_SIGNS) -> "ClosedChainSimulator":
        """At rest with the object at ``object_pose`` and each arm on its grasp point,
        found by the arm's analytic IK on the given elbow branch (§5).  A pose out of
        reach is a ValueError naming the arm."""
        object_pose = _vector("object_pose", object_pose, 3)
        return cls(model, model.assemble(object_pose, elbow_signs), object_pose)

    @property
    def state(self) -> SimState:
        """A copy of the current state."""
        n = self.model.n_joints
        x = self._x
        return SimState(self._t, x[:n].copy(), x[n + 3:2 * n + 3].copy(), x[n:n + 3].copy(),
                        x[2 * n + 3:].copy())

    @property
    def t(self) -> float:
        """Simulated time (s)."""
        return self._t

    @property
    def torque(self) -> np.ndarray:
        """The torque currently held (the last one stepped with)."""
        return self._tau.copy()

    def step(self, tau: np.ndarray, dt: float) -> None:
        """Advance by dt with ``tau`` held constant (zero-order hold).

        A torque of the wrong size or with a non-finite entry, or a non-positive dt,
        raises ValueError and changes nothing; a result that is no state of the
        system raises :class:`SimulationDiverged` and changes nothing.
        """
        tau = _vector("torque", tau, self.model.n_joints)
        if not (np.isfinite(dt) and dt > 0.0):
            raise ValueError(f"time step must be positive and finite, got {dt!r}")
        try:
            x, code, index, value = self._integrate(tau, float(dt))
        except ZeroDivisionError:
            raise SimulationDiverged(self._t, float(dt), "the constraint system became singular") from None
        if code != closed_chain.SANE:
            raise SimulationDiverged(self._t, float(dt), self._divergence_reason(code, index, value))
        self._x = x
        self._t += float(dt)
        self._tau = tau
        self.__dict__.pop("outputs", None)

    def _integrate(self, tau: np.ndarray, dt: float) -> tuple[np.ndarray, int, int, float]:
        """The state vector one step of dt on, under the held ``tau`` (RK4, then the
        projection), and the first bound it breaks (:func:`closed_chain.divergence`),
        in one compiled call.  A subclass may add joint forces here, as the
        robustness studies' joint friction does (:mod:`coop_bringup.study_sensors`),
        with :meth:`_joint_torque` to match."""
        return closed_chain.checked_rk4_step(self._arrays, self._x, tau, dt, MAX_SPEED,
                                             MAX_CONSTRAINT_VIOLATION)

    def wrench_inputs(self) -> tuple[np.ndarray, np.ndarray]:
        """(state vector, generalised joint force) of which :attr:`outputs` gives the
        wrenches (for a compiled copy of it: :mod:`coop_sim.deferred_streams`); read-only."""
        return self._x, self._joint_torque()

    def _joint_torque(self) -> np.ndarray:
        """The generalised joint force at the current state, of which :attr:`outputs`
        gives the constraint wrenches: the held torque."""
        return self._tau

    def _divergence_reason(self, code: int, index: int, value: float) -> str:
        """The bound :func:`closed_chain.divergence` found broken, in words."""
        n, dof = self.model.n_joints, self.model.arm_dof
        if code == closed_chain.NON_FINITE:
            return f"entry {index} of the state (q, p_o, phi_o, qd, v_o) is {value}"
        if code == closed_chain.OUT_OF_REACH:
            reach = float(closed_chain.object_reach(self._arrays, index))
            return (f"the object centre is {value:.6g} m from arm {index + 1}'s base, beyond the "
                    f"arm's reach of {reach:.6g} m (links plus the object radius)")
        if code == closed_chain.TOO_FAST:
            if index < n:
                what = f"arm {index // dof + 1} joint {index % dof + 1} speed {value:.6g} rad/s"
            elif index < n + 2:
                what = f"object {'xy'[index - n]} speed {value:.6g} m/s"
            else:
                what = f"object angular speed {value:.6g} rad/s"
            return f"{what} beyond the bound {MAX_SPEED:g}"
        part = ("x", "y", "angle")[index % 3]
        return (f"arm {index // 3 + 1}'s grasp constraint ({part}) violated by {value:.6g} "
                f"(bound {MAX_CONSTRAINT_VIOLATION:g} m, rad)")

    @cached_property
    def outputs(self) -> SimOutputs:
        """Tip, reported and internal wrenches at the current state under the held torque."""
        _, lam = closed_chain.derivative(self._arrays, self._x, self._joint_torque())
        pose = self._x[self.model.n_joints:self.model.n_joints + 3]
        phi = float(pose[2])
        reported = np.vstack([reported_wrench(lam[j], rotate(phi, self.model.grasp_points[j]))
                              for j in range(2)])
        return SimOutputs(lam.copy(), reported, internal_wrench(reported[0], reported[1]),
                          self._tau.copy())

    def energy(self) -> float:
        """Total mechanical energy (kinetic + gravitational) of arms and object."""
        return float(closed_chain.energy(self._arrays, self._x))

    def constraint_violation(self) -> tuple[float, float]:
        """Worst grasp-constraint violation: (position in m, angle in rad)."""
        residual = closed_chain.constraint_residual(self._arrays, self._x).reshape(2, 3)
        return float(np.max(np.abs(residual[:, :2]))), float(np.max(np.abs(residual[:, 2])))


def _vector(name: str, value, size: int) -> np.ndarray:
    """A private float copy of ``value`` if it is ``size`` finite numbers, else ValueError."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {size} numbers, got {value!r}") from None
    if array.shape != (size,):
        raise ValueError(f"{name} must have {size} values, got shape {array.shape}: "
                         f"{array.tolist()!r}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite, got {array.tolist()!r}")
    return array
