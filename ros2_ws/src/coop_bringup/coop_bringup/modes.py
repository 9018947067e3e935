"""The slow mode, explained (issue 15, item 5): the closed loop of each law linearized
at the goal, its eigenvalues and slowest time constant, and the simulated decay it
predicts.  ROS-free; ``case_study modes`` prints it (:mod:`coop_bringup.modes_cli`).

**What is linearized.**  The closed loop of docs/theory.md §11 with the reference
held at its last sample (the goal, after the motion): the true plant is the
simulator's closed chain (:mod:`coop_sim.closed_chain`, true radius), the controller
the law on the nominal model, the torque held for one control period T (zero-order
hold).  One period of that loop is a map z[k+1] = F(z[k]): the law answers state k,
then one RK4 step with projection, exactly the kernel
:meth:`coop_sim.simulator.ClosedChainSimulator.step` calls (``closed_chain.rk4_step``).
The map, not the continuous vector field, is linearized: it holds the sampling and
the hold, and the force law cannot be written in continuous time at all (its wrench
loop is algebraic with a one-step delay, theory.md §8.3: one of its poles is
negative real, z = -0.26, at the Nyquist frequency).  Eigenvalues z of the Jacobian
dF/dz (central differences) have the continuous equivalents s = ln(z) / T; a mode's
time constant is tau = -1/Re(s) and its damping ratio -Re(s)/|s|.  For the laws
without state the continuous linearization (torque applied continuously, no hold)
is computed too, and shows why the sampling matters: the object-space law's slow mode
is the same without it (to 1e-5), but the joint-space law's slowest mode, a lightly
damped 26 Hz oscillation of its stiff PD, decays with 34 ms in continuous time and
with 43 ms sampled (the hold's half-period delay takes some of its damping) and
simulated.

**Coordinates.**  The chain has 9 position coordinates (q_1, q_2, p_o, phi_o) and 6
grasp constraints: 3 degrees of freedom (theory.md §4).  The map works on the
minimal state z = (object pose x, y, phi; object twist), plus, for a law that reads
the wrist wrenches, the torque held over the previous period (the wrenches measured
with state k are the constraint forces under it, §4 "Outputs"), plus the law's own
state (the force law's integrator).  A pose and twist are lifted to the simulator's
state by the arms' analytic inverse kinematics on their elbow branches (what
``ClosedChainSimulator.assembled`` does) and the tip Jacobians; after the step the
object pose and twist are read back from the simulator's state.  So every state the
Jacobian sees lies on the constraint manifold, and there are no constraint
directions to drop.  (The chart needs both arms away from their singularities; at
the goal arm 1 has sin q_2 = -0.23, arm 2 0.83.)  As a check (``full_check``) the map
is also linearized in the simulator's own 18 coordinates: it has 12 more eigenvalues,
all z = 0: the 6 position and 6 velocity directions off the manifold, which the
projection removes within one step (their eigenvectors violate the linearized
constraints, the others do not); the remaining eigenvalues equal the chart's.

**The equilibrium** is the fixed point of F near the goal, found by Newton's method
(with the same finite-difference Jacobian) from the desired goal pose at rest: not
the reference itself.  With the radius error the object-space law settles 0.18 mm
below its goal with an internal moment of -0.0173 N m (theory.md §7.2); the joint-space
law squeezes with its 301 N.

**The check against simulation** (:func:`simulated_decay`) runs the case study
through :func:`coop_bringup.closed_loop.run_case_study` and fits the decay of the
internal wrench after the motion: c + a e^(-t/tau) + b e^(-2t/tau) per component with
one shared tau (times cos/sin(omega t) for an oscillatory slowest mode), by variable
projection.  The e^(-2t/tau) term is the slow mode's square: the loop is nonlinear,
and over the case study's amplitudes it is what a single exponential misses (it
biases tau by up to 1 %).  The fit starts when the next-slowest mode has decayed (12
of its time constants after the motion) and spans 3 slowest time constants; its
initial guess comes from the data (Prony's method on the differences), not from the
linearization.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import scipy.linalg
from scipy.optimize import least_squares

from coop_control.force_law import ObjectSpaceForceLaw
from coop_control.laws import ControlLaw, Measurement, ObjectSpaceLaw, Reference, make_law
from coop_model import schema
from coop_model.cooperative import ELBOW_SIGNS, JOINT_NAMES, CooperativeModel
from coop_model.kinetostatics import internal_wrench, reported_wrench, rotate, twist_transfer
from coop_model.parameters import CaseStudyParameters, Gains, ParameterError
from coop_sim import closed_chain

from .closed_loop import CaseStudyTask, plan_case_study, run_case_study
from .sweep import DEFAULT_GAIN_SCALES, DEFAULT_SCALED_GAINS
from .sweep_point import scale_gains

__all__ = ["DEADBEAT", "PLANT_STEP", "CONTROLLER_STEP", "FIT_START_CONSTANTS", "FIT_SPAN_CONSTANTS",
           "MAX_DECAY_DURATION", "DEFAULT_TOLERANCE", "DEFAULT_GAIN_SCALES", "DEFAULT_SCALED_GAINS",
           "ModesError", "LawStateError", "central_jacobian", "newton_fixed_point",
           "continuous_equivalents", "time_constants", "damping_ratios", "modal_participation",
           "ClosedLoopMap", "Mode", "Linearization", "goal_reference", "linearize", "DecayFit",
           "fit_decay", "simulated_decay", "ModeRow", "analyse", "format_table",
           "format_eigenvalues", "document"]

#: |z| below this: a deadbeat mode (gone after one period; no continuous equivalent)
DEADBEAT = 1e-6
#: central-difference steps: plant coordinates (m, rad, m/s, rad/s) and controller
#: coordinates (held torque N m, integrator N or N m); the map is smooth, the results
#: agree with steps 10x larger and smaller to ~1e-7 in z
PLANT_STEP = 1e-6
CONTROLLER_STEP = 1e-4
#: the fixed point is accepted when F(z) - z is below this many central-difference
#: steps in every coordinate (it reaches ~1e-8 of a step, rounding)
FIXED_POINT_TOLERANCE = 1e-4
#: the fit window: it starts this many next-slowest time constants after the motion
#: and spans this many slowest time constants
FIT_START_CONSTANTS = 12.0
FIT_SPAN_CONSTANTS = 3.0
#: the longest case study simulated for a fit [s]
MAX_DECAY_DURATION = 60.0
#: the relative disagreement of the fitted and linearized tau that fails the check
DEFAULT_TOLERANCE = 0.2
#: a component of the internal wrench counts in the fit when its range over the
#: window exceeds this [N, N m] and this fraction of the largest component's range
_FLAT_ABSOLUTE = 1e-12
_FLAT_RELATIVE = 1e-9
_PLANT = ("object x", "object y", "object yaw", "object vx", "object vy", "object omega")
_ROLES = ("shoulder", "elbow", "wrist")


class ModesError(RuntimeError):
    """A linearization or fit that could not be done (no equilibrium found, a fit
    without signal): a result of the computation, not bad input."""


class LawStateError(ParameterError):
    """A law that keeps state between calls the linearization cannot set."""


# -- generic helpers ------------------------------------------------------------------

def central_jacobian(f: Callable[[np.ndarray], np.ndarray], x: np.ndarray,
                     steps: np.ndarray | float) -> np.ndarray:
    """df/dx at x by central differences, column i with the step ``steps[i]``."""
    x = np.asarray(x, dtype=float)
    steps = np.broadcast_to(np.asarray(steps, dtype=float), x.shape)
    columns = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = steps[i]
        columns.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2.0 * steps[i]))
    return np.column_stack(columns)


def newton_fixed_point(f: Callable[[np.ndarray], np.ndarray], x0: np.ndarray,
                       steps: np.ndarray | float, *, tolerance: float = FIXED_POINT_TOLERANCE,
                       max_iterations: int = 30) -> tuple[np.ndarray, float, int]:
    """A fixed point x = f(x) by Newton's method on f(x) - x with the central-difference
    Jacobian, from x0.  Returns (x, max |f(x) - x| / step, iterations); it stops when
    the residual is below ``tolerance`` steps and no longer shrinks (rounding), or after
    ``max_iterations``; the caller judges the residual."""
    x = np.asarray(x0, dtype=float).copy()
    steps = np.broadcast_to(np.asarray(steps, dtype=float), x.shape)
    best = (x.copy(), math.inf)
    for iteration in range(1, max_iterations + 1):
        residual = np.asarray(f(x)) - x
        size = float(np.max(np.abs(residual) / steps))
        if not math.isfinite(size):
            break
        if size < best[1]:
            best = (x.copy(), size)
        elif size < tolerance:          # converged: no longer shrinking
            break
        jac = central_jacobian(f, x, steps)
        x = x - np.linalg.solve(jac - np.eye(x.size), residual)
    return best[0], best[1], iteration


def continuous_equivalents(z: np.ndarray, period: float) -> np.ndarray:
    """s = ln(z) / T (principal branch); -inf for a deadbeat |z| < :data:`DEADBEAT`."""
    z = np.array(z, dtype=complex)
    real = np.abs(z.imag) <= 1e-9 * np.abs(z)      # a real z, up to rounding: Im(s) 0 or pi/T
    z[real] = z[real].real
    s = np.full(z.shape, -np.inf + 0j)
    live = np.abs(z) >= DEADBEAT
    s[live] = np.log(z[live]) / period
    return s


def time_constants(s: np.ndarray) -> np.ndarray:
    """tau = -1/Re(s) [s]: 0 for a deadbeat mode, inf on the stability boundary and
    negative for a growing mode."""
    re = np.real(np.asarray(s, dtype=complex))
    with np.errstate(divide="ignore"):
        tau = -1.0 / re
    return np.where(np.isneginf(re), 0.0, tau)


def damping_ratios(s: np.ndarray) -> np.ndarray:
    """zeta = -Re(s)/|s| (1 for a real decaying mode, 1 for a deadbeat one)."""
    s = np.asarray(s, dtype=complex)
    out = np.ones(s.shape)
    live = np.isfinite(s) & (np.abs(s) > 0)
    out[live] = -s[live].real / np.abs(s[live])
    return out


def modal_participation(jac: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(eigenvalues, right eigenvectors (columns), participation factors): p[i, k] =
    |l_i,k r_i,k| / sum_i |l_i,k r_i,k| is how much coordinate i takes part in mode k
    (unit-free: l and r are the left and right eigenvectors, scipy.linalg.eig)."""
    w, left, right = scipy.linalg.eig(jac, left=True, right=True)
    products = np.abs(np.conj(left) * right)
    totals = products.sum(axis=0)
    totals[totals == 0.0] = 1.0
    return w, right, products / totals


# -- the closed loop over one period ---------------------------------------------------

def _law_state_attributes(law: ControlLaw) -> tuple[str, ...]:
    """The attributes holding a law's state between calls: a plug-in declares them in a
    class attribute ``linearization_state``; the force law's is its integrator."""
    names = getattr(type(law), "linearization_state", None)
    if names is None:
        names = ("integral",) if isinstance(law, ObjectSpaceForceLaw) else ()
    return tuple(names)


class ClosedLoopMap:
    """One control period of the closed loop at a held reference (module docstring):
    ``loop(z)`` is z one period on, with z = (object pose, object twist[, held torque]
    [, the law's state]); ``loop.full(w)`` is the same map in the simulator's own
    coordinates, w = (q, p_o, phi_o, qd, v_o[, held torque][, the law's state]).

    ``law``: the controller (its model is the nominal one), ``plant``: the true model,
    ``reference``: the reference sample held, ``period``: T [s]."""

    def __init__(self, law: ControlLaw, plant: CooperativeModel, reference: Reference,
                 period: float) -> None:
        self.law, self.plant, self.reference, self.period = law, plant, reference, float(period)
        self._arrays = plant.kernel_arrays()
        self.n_joints = plant.n_joints
        self.reads_wrenches = bool(getattr(law, "uses_tip_wrenches", False))
        self.state_attributes = _law_state_attributes(law)
        law.reset()
        sizes = []
        for name in self.state_attributes:
            value = getattr(law, name, None)
            if value is None:
                raise LawStateError(f"law {law.name}: linearization_state names {name!r}, which "
                                    f"the law does not have after reset()")
            sizes.append(int(np.size(value)))
        self._state_sizes = tuple(sizes)
        held = [f"held torque {name}" for name in _joint_names(self.n_joints)] if self.reads_wrenches else []
        state = [f"{name}[{i}]" if size > 1 else name
                 for name, size in zip(self.state_attributes, sizes) for i in range(size)]
        if isinstance(law, ObjectSpaceForceLaw) and self.state_attributes == ("integral",):
            state = [f"force integrator {c}" for c in ("fx", "fy", "mz")]
        #: what each coordinate of z is
        self.labels = tuple(_PLANT) + tuple(held) + tuple(state)
        #: how many coordinates of z are the plant's (the rest are the controller's)
        self.plant_size = len(_PLANT)
        #: central-difference steps per coordinate of z
        self.steps = np.array([PLANT_STEP] * len(_PLANT)
                              + [CONTROLLER_STEP] * (len(held) + len(state)))

    @property
    def size(self) -> int:
        return len(self.labels)

    # the chart: object pose and twist -> the simulator's state
    def joints(self, pose: np.ndarray) -> np.ndarray:
        """The joints holding the true object at ``pose`` (analytic IK, elbow branches)."""
        return self.plant.assemble(np.asarray(pose, dtype=float), ELBOW_SIGNS)

    def chart_jacobian(self, pose: np.ndarray) -> np.ndarray:
        """dq/d(pose) (n x 3) at ``pose``: also the joint rates of a unit object twist
        (J_j qd_j = G_j v_o per arm)."""
        pose = np.asarray(pose, dtype=float)
        q = self.joints(pose)
        blocks = []
        for j, (arm, qj) in enumerate(zip(self.plant.arms, self.plant.split(q))):
            grasp = twist_transfer(rotate(float(pose[2]), self.plant.grasp_points[j]))
            blocks.append(np.linalg.solve(arm.jacobian(qj), grasp))
        return np.vstack(blocks)

    def lift(self, pose: np.ndarray, twist: np.ndarray) -> np.ndarray:
        """The simulator's state (q, p_o, phi_o, qd, v_o) of an object pose and twist."""
        pose = np.asarray(pose, dtype=float)
        q = self.joints(pose)
        qd = self.chart_jacobian(pose) @ np.asarray(twist, dtype=float)
        return np.concatenate([q, pose, qd, twist])

    def _split_controller(self, rest: np.ndarray) -> tuple[np.ndarray | None, list[np.ndarray]]:
        held = None
        if self.reads_wrenches:
            held, rest = rest[:self.n_joints], rest[self.n_joints:]
        states, start = [], 0
        for size in self._state_sizes:
            states.append(rest[start:start + size])
            start += size
        return held, states

    def _controller(self, x: np.ndarray, held: np.ndarray | None,
                    states: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """The law's torque at simulator state x (the wrenches measured under ``held``)
        from its state ``states``, and its state after the call."""
        n, nq = self.n_joints, self.n_joints + 3
        for name, value in zip(self.state_attributes, states):
            current = getattr(self.law, name)
            setattr(self.law, name, np.array(value, dtype=float).reshape(np.shape(current)))
        wrenches = None
        if held is not None:
            _, wrenches = closed_chain.derivative(self._arrays, x, np.asarray(held, dtype=float))
        measurement = Measurement(x[:n].copy(), x[nq:nq + n].copy(), wrenches)
        torque = np.asarray(self.law.compute(measurement, self.reference).torque, dtype=float)
        after = [np.ravel(np.asarray(getattr(self.law, name), dtype=float)) for name in self.state_attributes]
        return torque, (np.concatenate(after) if after else np.empty(0))

    def _step(self, x: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        held, states = self._split_controller(rest)
        torque, state = self._controller(x, held, states)
        x1 = closed_chain.rk4_step(self._arrays, x, torque, self.period)
        controller = [torque] if self.reads_wrenches else []
        return x1, np.concatenate(controller + [state])

    def __call__(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        x1, rest = self._step(self.lift(z[:3], z[3:6]), z[6:])
        n = self.n_joints
        return np.concatenate([x1[n:n + 3], x1[2 * n + 3:2 * n + 6], rest])

    def full(self, w: np.ndarray) -> np.ndarray:
        """The map in the simulator's coordinates (class docstring)."""
        w = np.asarray(w, dtype=float)
        size = 2 * (self.n_joints + 3)
        x1, rest = self._step(w[:size], w[size:])
        return np.concatenate([x1, rest])

    def full_point(self, z: np.ndarray) -> np.ndarray:
        """z in the simulator's coordinates."""
        z = np.asarray(z, dtype=float)
        return np.concatenate([self.lift(z[:3], z[3:6]), z[6:]])

    def continuous(self, z: np.ndarray) -> np.ndarray:
        """d(pose, twist)/dt with the law's torque applied continuously (no sampling);
        only for a law without state that reads no wrenches."""
        if self.size != self.plant_size:
            raise ModesError("a law with state or wrench feedback has no continuous-time loop")
        z = np.asarray(z, dtype=float)
        x = self.lift(z[:3], z[3:6])
        torque, _ = self._controller(x, None, [])
        xdot, _ = closed_chain.derivative(self._arrays, x, torque)
        n = self.n_joints
        return np.concatenate([xdot[n:n + 3], xdot[2 * n + 3:2 * n + 6]])

    def start(self, pose: np.ndarray) -> np.ndarray:
        """z at rest at ``pose``, no held torque, the law's state after reset()."""
        self.law.reset()
        state = [np.ravel(np.asarray(getattr(self.law, a), dtype=float)) for a in self.state_attributes]
        parts = [np.asarray(pose, dtype=float), np.zeros(3)]
        if self.reads_wrenches:
            parts.append(np.zeros(self.n_joints))
        return np.concatenate(parts + state)

    def check_static(self, z: np.ndarray) -> None:
        """A law whose torque differs between two identical calls keeps state the
        linearization does not know: :class:`LawStateError`."""
        x = self.lift(z[:3], z[3:6])
        held, states = self._split_controller(np.asarray(z[6:], dtype=float))
        first, _ = self._controller(x, held, states)
        second, _ = self._controller(x, held, states)
        if not np.array_equal(first, second):
            raise LawStateError(f"law {self.law.name} keeps state between calls that the "
                                f"linearization cannot set (two identical calls gave different "
                                f"torques); name its state attributes in the class attribute "
                                f"'linearization_state'")

    def outputs(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(torque, tip wrenches lambda (2, 3), internal wrench h_i) at z: the law's
        answer and the constraint wrenches under it (at a fixed point it is held)."""
        z = np.asarray(z, dtype=float)
        x = self.lift(z[:3], z[3:6])
        held, states = self._split_controller(z[6:])
        torque, _ = self._controller(x, held, states)
        _, lam = closed_chain.derivative(self._arrays, x, torque)
        phi = float(z[2])
        reported = [reported_wrench(lam[j].copy(), rotate(phi, self.plant.grasp_points[j])) for j in range(2)]
        return torque, lam, internal_wrench(*reported)


def _joint_names(n: int) -> tuple[str, ...]:
    return JOINT_NAMES if n == len(JOINT_NAMES) else tuple(f"joint{i + 1}" for i in range(n))


def _joint_label(i: int, n: int) -> str:
    name = _joint_names(n)[i]
    return f"{name} ({_ROLES[i % 3]})" if n == len(JOINT_NAMES) else name


# -- the linearization ----------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Mode:
    """One eigenvalue of the one-period map: z, s = ln(z)/T [1/s], tau = -1/Re(s) [s],
    the damping ratio, the frequency Im(s)/2pi [Hz]; ``kind``: ``motion`` (the plant's
    coordinates take most part), ``controller`` (the held torque or the law's state)
    or ``deadbeat``; ``plant_share``: the plant coordinates' participation;
    ``dominant``: the joint that moves most in a motion mode (its displacement in rad,
    from the object displacement through the chart), else the coordinate that takes
    most part; ``joint_shape``: |dq| per joint, largest 1 (motion modes)."""

    z: complex
    s: complex
    tau: float
    damping: float
    frequency_hz: float
    kind: str
    plant_share: float
    dominant: str
    joint_shape: tuple[float, ...] | None
    object_shape: tuple[float, ...] | None

    def as_dict(self) -> dict[str, Any]:
        return {"z": _complex(self.z), "s": _complex(self.s), "tau_s": _number(self.tau),
                "damping_ratio": _number(self.damping), "frequency_hz": _number(self.frequency_hz),
                "kind": self.kind, "plant_share": _number(self.plant_share), "dominant": self.dominant,
                "joint_shape": None if self.joint_shape is None else list(self.joint_shape),
                "object_shape": None if self.object_shape is None else list(self.object_shape)}


@dataclass(frozen=True, eq=False)
class Linearization:
    """The closed loop of ``law`` at gain scale ``gain_scale`` linearized at its
    equilibrium at the goal (module docstring).  ``modes`` are sorted by Re(s), the
    slowest first (deadbeat ones last)."""

    law: str
    gain_scale: float
    scaled_gains: tuple[str, ...]
    period: float
    true_radius: float
    nominal_radius: float
    motion_end: float
    coordinates: tuple[str, ...]
    equilibrium: np.ndarray
    residual: float
    iterations: int
    joints: np.ndarray
    torque: np.ndarray
    internal_wrench: np.ndarray
    jacobian: np.ndarray
    modes: tuple[Mode, ...]
    continuous: tuple[complex, ...] | None
    conditioning: dict[str, Any]
    quasi_static: dict[str, Any] | None
    full_check: dict[str, Any] | None

    @property
    def spectral_radius(self) -> float:
        return float(max(abs(m.z) for m in self.modes))

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0

    @property
    def slowest(self) -> Mode:
        """The slowest mode that is not deadbeat (of a pair, the one with Im(s) >= 0)."""
        return self.modes[0]

    @property
    def next_slowest(self) -> Mode | None:
        """The slowest mode decaying faster than :attr:`slowest` (not its conjugate)."""
        first = self.slowest.s.real
        for mode in self.modes[1:]:
            if mode.kind != "deadbeat" and mode.s.real < first - 1e-9 * abs(first):
                return mode
        return None

    @property
    def continuous_slowest_tau(self) -> float | None:
        if not self.continuous:
            return None
        return float(-1.0 / max(s.real for s in self.continuous))

    def as_dict(self) -> dict[str, Any]:
        slowest = self.slowest
        return {
            "law": self.law, "gain_scale": self.gain_scale, "scaled_gains": list(self.scaled_gains),
            "stable": self.stable, "spectral_radius": self.spectral_radius,
            "slowest": {"tau_s": _number(slowest.tau), "damping_ratio": _number(slowest.damping),
                        "frequency_hz": _number(slowest.frequency_hz), "kind": slowest.kind,
                        "dominant": slowest.dominant},
            "continuous_slowest_tau_s": _number(self.continuous_slowest_tau),
            "equilibrium": {"coordinates": list(self.coordinates),
                            "state": self.equilibrium.tolist(),
                            "fixed_point_residual_steps": self.residual,
                            "newton_iterations": self.iterations,
                            "object_pose": self.equilibrium[:3].tolist(),
                            "joints": self.joints.tolist(), "torque": self.torque.tolist(),
                            "internal_wrench": self.internal_wrench.tolist()},
            "modes": [m.as_dict() for m in self.modes],
            "jacobian": self.jacobian.tolist(),
            "continuous_eigenvalues": None if self.continuous is None
            else [_complex(s) for s in self.continuous],
            "conditioning": self.conditioning, "quasi_static": self.quasi_static,
            "full_coordinates_check": self.full_check,
        }


def goal_reference(params: CaseStudyParameters, task: CaseStudyTask) -> tuple[Reference, np.ndarray]:
    """The reference held after the motion (the CLIK's last sample, once its error has
    died: at least 40 / k_clik after the motion) and the desired object pose there."""
    hold = max(1.0, 40.0 / task.k_clik)
    plan = plan_case_study(params, task.motion_duration + hold, task)
    reference = Reference(plan.q[-1].copy(), plan.qd[-1].copy(), plan.qdd[-1].copy())
    return reference, np.array(plan.object_pose[-1], dtype=float)


def _build_law(law: str | type, model: CooperativeModel, gains: Gains, period: float) -> ControlLaw:
    if isinstance(law, str):
        return make_law(law, model, gains, control_period=period)
    return law(model, gains, control_period=period)


def _modes(jac: np.ndarray, loop: ClosedLoopMap, z_eq: np.ndarray) -> tuple[Mode, ...]:
    w, right, share = modal_participation(jac)
    s = continuous_equivalents(w, loop.period)
    tau, zeta = time_constants(s), damping_ratios(s)
    shape_map = loop.chart_jacobian(z_eq[:3])
    n = loop.n_joints
    modes = []
    for k in range(w.size):
        plant = float(share[:loop.plant_size, k].sum())
        if abs(w[k]) < DEADBEAT:
            kind = "deadbeat"
        else:
            kind = "motion" if plant >= 0.5 else "controller"
        joint_shape = object_shape = None
        if kind == "motion":
            displacement = right[:3, k]
            dq = np.abs(shape_map @ displacement)
            joint_shape = tuple((dq / dq.max()).round(4).tolist())
            dominant = _joint_label(int(np.argmax(dq)), n)
            dof = loop.plant.arm_dof
            arm = int(np.argmax(dq)) // dof
            energy = dq ** 2
            share_arm = float(energy[arm * dof:(arm + 1) * dof].sum() / energy.sum())
            dominant += f"; arm {arm + 1}: {100 * share_arm:.0f} %"
            phase = displacement[np.argmax(np.abs(displacement))]
            aligned = np.real(displacement * np.conj(phase) / abs(phase))
            object_shape = tuple((aligned / np.max(np.abs(aligned))).round(4).tolist())
        else:
            dominant = loop.labels[int(np.argmax(share[:, k]))]
        modes.append(Mode(complex(w[k]), complex(s[k]), float(tau[k]), float(zeta[k]),
                          float(abs(s[k].imag) / (2 * math.pi)) if np.isfinite(s[k]) else 0.0,
                          kind, plant, dominant, joint_shape, object_shape))
    # slowest first; of a conjugate pair the one with Im >= 0 first; deadbeat last
    modes.sort(key=lambda m: (m.kind == "deadbeat", -m.s.real if np.isfinite(m.s.real) else math.inf,
                              -m.s.imag))
    return tuple(modes)


def _conditioning(nominal: CooperativeModel, q: np.ndarray) -> dict[str, Any]:
    """Per arm at the equilibrium: sin q_2, the singular values of the reported
    Jacobian J_j^o of (8) (nominal model; m/rad and rad/rad) and of the tip Jacobian."""
    out = {}
    reported = nominal.arm_jacobians(q)
    for j, (arm, qj) in enumerate(zip(nominal.arms, nominal.split(q))):
        out[f"arm{j + 1}"] = {
            "sin_q2": float(math.sin(qj[1])) if qj.size > 1 else None,
            "reported_jacobian_singular_values": np.linalg.svd(reported[j], compute_uv=False).tolist(),
            "tip_jacobian_singular_values": np.linalg.svd(arm.jacobian(qj), compute_uv=False).tolist()}
    return out


def _quasi_static(law: ControlLaw, nominal: CooperativeModel, q: np.ndarray) -> dict[str, Any] | None:
    """The object-space law's slow mode in one formula.  Its stiffness acts on the
    object, K; its damping -K_D qd acts on the joints, so the object feels
    D_o = sum_j J_j^o^-T K_D,j J_j^o^-1, which grows as 1/sigma^2 along a nearly
    singular arm's weak direction.  Without inertia the motion decays with the time
    constants of D_o u = tau K u (scipy.linalg.eigh); the largest is the slow mode."""
    if not isinstance(law, ObjectSpaceLaw):
        return None
    stiffness = np.diag(np.asarray(law.k_object, dtype=float))
    kd = np.asarray(law.kd, dtype=float)
    parts = []
    start = 0
    for jac in nominal.arm_jacobians(q):
        inverse = np.linalg.inv(jac)
        dof = jac.shape[1]
        parts.append(inverse.T @ np.diag(kd[start:start + dof]) @ inverse)
        start += dof
    damping = sum(parts)
    taus, vectors = scipy.linalg.eigh(damping, stiffness)
    u = vectors[:, -1]
    total = float(u @ damping @ u)
    return {"tau_s": float(taus[-1]), "all_tau_s": taus[::-1].tolist(),
            "object_direction": (u / np.max(np.abs(u))).tolist(),
            "damping_share_per_arm": [float(u @ p @ u) / total for p in parts]}


def _full_check(loop: ClosedLoopMap, z_eq: np.ndarray, chart: np.ndarray) -> dict[str, Any]:
    """The map linearized in the simulator's coordinates (module docstring)."""
    w = loop.full_point(z_eq)
    size = 2 * (loop.n_joints + 3)
    steps = np.concatenate([np.full(size, PLANT_STEP), loop.steps[loop.plant_size:]])
    jac = central_jacobian(loop.full, w, steps)
    values, vectors, share = modal_participation(jac)
    nq = size // 2
    arrays = loop.plant.kernel_arrays()
    # A = dPhi/dx at the equilibrium; at rest the linearized velocity constraint is A dv = 0
    constraint = central_jacobian(
        lambda x: closed_chain.constraint_residual(arrays, np.concatenate([x, w[nq:size]])), w[:nq], PLANT_STEP)
    plant = vectors[:size]
    violation = np.linalg.norm(constraint @ plant[:nq], axis=0) + np.linalg.norm(constraint @ plant[nq:], axis=0)
    off = violation / np.maximum(np.linalg.norm(plant, axis=0), 1e-300)
    zero = np.abs(values) < DEADBEAT
    motion = share[:size].sum(axis=0) >= 0.5
    chart_zero = np.abs(chart) < DEADBEAT
    live_full = sorted(values[~zero], key=lambda v: (v.real, v.imag))
    live_chart = list(chart[~chart_zero])
    difference = 0.0
    if len(live_full) == len(live_chart):
        remaining = list(live_full)
        for value in live_chart:
            nearest = min(range(len(remaining)), key=lambda i: abs(remaining[i] - value))
            difference = max(difference, abs(remaining.pop(nearest) - value))
    else:
        difference = math.inf
    return {"coordinates": int(w.size), "zero_eigenvalues": int(zero.sum()),
            "zero_eigenvalues_chart": int(chart_zero.sum()),
            "constraint_directions": int(zero.sum() - chart_zero.sum()),
            "constraint_directions_expected": 12,
            "largest_zero_eigenvalue": float(np.max(np.abs(values[zero]))) if zero.any() else None,
            "zero_modes_off_manifold": int(np.sum(off[zero] > 1e-3)),
            "largest_off_manifold_of_motion_modes": float(np.max(off[~zero & motion]))
            if (~zero & motion).any() else None,
            "largest_eigenvalue_difference": float(difference)}


def linearize(law: str | type, gain_scale: float = 1.0, *, params: CaseStudyParameters | None = None,
              true_radius: float | None = None, task: CaseStudyTask | None = None,
              scaled_gains: Sequence[str] = DEFAULT_SCALED_GAINS,
              reference: tuple[Reference, np.ndarray] | None = None,
              full_check: bool = True) -> Linearization:
    """Linearize the closed loop of ``law`` (a registered name, or a ControlLaw
    subclass) with ``scaled_gains`` multiplied by ``gain_scale`` (as ``coop_sweep``
    does, :func:`coop_bringup.sweep_point.scale_gains`) at its equilibrium at the goal.
    ``params``: the nominal parameters (default the shipped ones); ``true_radius``:
    the simulated object's (default ``coop_sim.true_radius``); ``task``: the motion
    (default the shipped one); ``reference``: a :func:`goal_reference` to reuse.

    A law that refuses the gains raises its ParameterError; a law with hidden state
    :class:`LawStateError`; no equilibrium found :class:`ModesError`."""
    params = params or CaseStudyParameters.defaults()
    task = task or CaseStudyTask.from_file()
    if true_radius is None:
        true_radius = schema.lookup("coop_sim", "true_radius").default
    period = params.control_period
    gains = scale_gains(params.gains, scaled_gains, gain_scale)
    nominal = CooperativeModel.from_parameters(params)
    plant = CooperativeModel.from_parameters(params, radius=true_radius)
    controller = _build_law(law, nominal, gains, period)
    name = controller.name or type(controller).__name__
    held, goal_pose = reference or goal_reference(params, task)
    loop = ClosedLoopMap(controller, plant, held, period)
    try:
        z0 = loop.start(goal_pose)
        loop.check_static(z0)
        with np.errstate(all="ignore"):
            z_eq, residual, iterations = newton_fixed_point(loop, z0, loop.steps)
    except (ValueError, ZeroDivisionError, np.linalg.LinAlgError) as exc:
        if isinstance(exc, ParameterError):
            raise
        raise ModesError(f"{name}: no equilibrium found near the goal: {exc}") from None
    if not residual <= FIXED_POINT_TOLERANCE:
        raise ModesError(f"{name}: no equilibrium found near the goal (Newton's method left a "
                         f"residual of {residual:.3g} central-difference steps)")
    jac = central_jacobian(loop, z_eq, loop.steps)
    modes = _modes(jac, loop, z_eq)
    continuous = None
    if loop.size == loop.plant_size:
        cont = np.linalg.eigvals(central_jacobian(loop.continuous, z_eq, loop.steps))
        continuous = tuple(complex(v) for v in sorted(cont, key=lambda v: (-v.real, -v.imag)))
    torque, _, h_i = loop.outputs(z_eq)
    q_eq = loop.joints(z_eq[:3])
    chart_values = np.array([m.z for m in modes])
    return Linearization(
        law=name, gain_scale=float(gain_scale), scaled_gains=tuple(scaled_gains), period=period,
        true_radius=float(true_radius), nominal_radius=float(nominal.radius),
        motion_end=float(task.motion_duration), coordinates=loop.labels, equilibrium=z_eq,
        residual=float(residual), iterations=int(iterations), joints=q_eq, torque=torque,
        internal_wrench=h_i, jacobian=jac, modes=modes, continuous=continuous,
        conditioning=_conditioning(nominal, q_eq), quasi_static=_quasi_static(controller, nominal, q_eq),
        full_check=_full_check(loop, z_eq, chart_values) if full_check else None)


# -- the check against simulation -----------------------------------------------------

@dataclass(frozen=True, eq=False)
class DecayFit:
    """A decay fitted to a simulated signal: ``tau`` [s], ``omega`` [rad/s] (0 for a
    real mode), over ``window`` (t_a, t_b) of a run of ``duration`` s; ``final`` is
    the fitted constant per component (what the signal decays to), ``residual`` the
    rms misfit over the rms signal (both normalized per component), ``initial_tau``
    Prony's estimate the fit started from, ``single_tau`` the fit without the
    squared term."""

    tau: float
    omega: float
    window: tuple[float, float]
    duration: float
    signal: str
    final: np.ndarray
    residual: float
    initial_tau: float
    single_tau: float

    def as_dict(self) -> dict[str, Any]:
        return {"tau_s": self.tau, "omega_rad_s": self.omega, "window_s": list(self.window),
                "duration_s": self.duration, "signal": self.signal, "final": self.final.tolist(),
                "relative_residual": self.residual, "prony_tau_s": self.initial_tau,
                "single_exponential_tau_s": self.single_tau}


def _prony(t: np.ndarray, y: np.ndarray, oscillatory: bool) -> tuple[float, float]:
    """(sigma, omega) of the slowest decay in y (columns normalized) by linear
    prediction on the first differences (which remove the constant)."""
    d = np.diff(y, axis=0)
    order = 2 if oscillatory else 1
    rows = [np.column_stack([d[i:d.shape[0] - order + i, c] for i in range(order)]) for c in range(d.shape[1])]
    rhs = [d[order:, c] for c in range(d.shape[1])]
    coefficients = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    roots = np.roots(np.concatenate([[1.0], -coefficients[::-1]]))
    step = float(t[1] - t[0])
    if oscillatory:
        roots = roots[np.abs(roots.imag) > 0]
    roots = roots[(np.abs(roots) > 0) & (np.abs(roots) < 1) & ((roots.real > 0) | (np.abs(roots.imag) > 0))]
    if roots.size == 0:
        raise ModesError("Prony's method finds no decaying " + ("oscillation" if oscillatory else "exponential"))
    z = roots[np.argmax(np.abs(roots))]
    return float(np.log(abs(z)) / step), float(abs(np.angle(z)) / step)


def _basis(t: np.ndarray, tau: float, omega: float, oscillatory: bool, order: int) -> np.ndarray:
    e = np.exp(-t / tau)
    columns = [np.ones_like(t)]
    for m in range(1, order + 1):
        if oscillatory:
            columns += [e ** m * np.cos(m * omega * t), e ** m * np.sin(m * omega * t)]
            if m % 2 == 0:
                columns.append(e ** m)
        else:
            columns.append(e ** m)
    return np.column_stack(columns)


def fit_decay(t: np.ndarray, y: np.ndarray, oscillatory: bool = False, *, order: int = 2,
              signal: str = "signal") -> DecayFit:
    """Fit y(t) (samples x components) by c + a e^(-t'/tau) + ... + (order terms)
    with one tau shared by the components (module docstring; t' = t - t[0]).
    ``oscillatory``: the exponentials carry cos/sin(m omega t').  The nonlinear
    parameters start from Prony's estimate on the data and are refined by
    scipy.optimize.least_squares with the linear coefficients projected out."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if t.size < 10 or y.shape[0] != t.size:
        raise ModesError(f"a decay fit needs at least 10 samples of every component, got {t.size}")
    stride = max(1, t.size // 600)
    t0 = t[0]
    ts, ys = t[::stride] - t0, y[::stride]
    spread = np.ptp(ys, axis=0)
    keep = (spread > _FLAT_ABSOLUTE) & (spread > _FLAT_RELATIVE * spread.max())
    if not keep.any():
        raise ModesError(f"the {signal} does not change over the fit window")
    mean = ys.mean(axis=0)
    scaled = (ys[:, keep] - mean[keep]) / spread[keep]
    sigma, omega = _prony(ts, scaled, oscillatory)
    initial_tau = -1.0 / sigma

    def residuals(theta, terms):
        basis = _basis(ts, math.exp(theta[0]), theta[1] if oscillatory else 0.0, oscillatory, terms)
        coefficients = np.linalg.lstsq(basis, scaled, rcond=None)[0]
        return (scaled - basis @ coefficients).ravel()

    def solve(terms, start):
        return least_squares(residuals, start, args=(terms,), x_scale="jac").x

    start = [math.log(initial_tau)] + ([omega] if oscillatory else [])
    single = solve(1, start)
    theta = solve(order, single) if order > 1 else single
    tau, freq = math.exp(theta[0]), (float(theta[1]) if oscillatory else 0.0)
    basis = _basis(ts, tau, freq, oscillatory, order)
    coefficients = np.linalg.lstsq(basis, scaled, rcond=None)[0]
    final = mean.copy()
    final[keep] = mean[keep] + spread[keep] * coefficients[0]
    misfit = float(np.sqrt(np.mean((scaled - basis @ coefficients) ** 2)) / max(np.std(scaled), 1e-300))
    return DecayFit(tau, abs(freq), (float(t[0]), float(t[-1])), float(t[-1]), signal, final, misfit,
                    float(initial_tau), float(math.exp(single[0])))


def simulated_decay(lin: Linearization, law: str, *, params: CaseStudyParameters | None = None,
                    task: CaseStudyTask | None = None, controller: Mapping[str, Any] | None = None,
                    sim: Mapping[str, Any] | None = None,
                    max_duration: float = MAX_DECAY_DURATION) -> DecayFit:
    """Run the case study (:func:`run_case_study`, the law ``law`` with ``lin``'s gains
    and true radius) long enough and fit the decay of its internal wrench after the
    motion (module docstring): the window starts :data:`FIT_START_CONSTANTS` next-slowest
    time constants after the motion and spans :data:`FIT_SPAN_CONSTANTS` slowest ones
    (the linearization only places the window)."""
    if not lin.stable:
        raise ModesError("the linearized loop is unstable: there is no decay to fit")
    params = params or CaseStudyParameters.defaults()
    task = task or CaseStudyTask.from_file()
    slow = lin.slowest.tau
    following = lin.next_slowest
    wait = FIT_START_CONSTANTS * (following.tau if following is not None else 0.0)
    start = lin.motion_end + max(min(wait, 4.0 * slow), 10 * lin.period)
    end = start + FIT_SPAN_CONSTANTS * slow
    if end > max_duration:
        raise ModesError(f"the fit would need a {end:.3g} s run (the slowest time constant is "
                         f"{slow:.3g} s), beyond {max_duration:g} s")
    period = params.control_period
    duration = math.ceil(end / period - 1e-9) * period
    gains = scale_gains(params.gains, lin.scaled_gains, lin.gain_scale)
    with np.errstate(all="ignore"):
        run = run_case_study(params, law, lin.true_radius, duration, gains, task=task,
                             controller=controller, sim=sim)
    window = run.window(start)
    oscillatory = abs(lin.slowest.s.imag) > 0.0
    return fit_decay(run.t[window], run.internal_wrench[window], oscillatory,
                     signal="internal wrench (fx, fy, mz)")


# -- the table ------------------------------------------------------------------------

@dataclass(eq=False)
class ModeRow:
    """One (law, gain scale): ``status`` ``ok`` (linearized and checked within the
    tolerance), ``disagrees`` (checked, off by more), ``unchecked`` (linearized, no
    fit: unstable, too slow or no signal; ``message`` says why), ``rejected`` (the
    law refuses the scaled gains) or ``failed`` (no equilibrium, or the simulation
    diverged)."""

    law: str
    gain_scale: float
    status: str
    message: str = ""
    linearization: Linearization | None = None
    decay: DecayFit | None = None

    @property
    def difference(self) -> float | None:
        """The fitted tau relative to the linearized one, minus 1."""
        if self.linearization is None or self.decay is None:
            return None
        return self.decay.tau / self.linearization.slowest.tau - 1.0

    def as_dict(self) -> dict[str, Any]:
        return {"law": self.law, "gain_scale": self.gain_scale, "status": self.status,
                "message": self.message,
                "linearization": None if self.linearization is None else self.linearization.as_dict(),
                "simulated_decay": None if self.decay is None else self.decay.as_dict(),
                "relative_difference": _number(self.difference)}


def analyse(laws: Sequence[str], gain_scales: Sequence[float] = DEFAULT_GAIN_SCALES, *,
            params: CaseStudyParameters | None = None, true_radius: float | None = None,
            task: CaseStudyTask | None = None, scaled_gains: Sequence[str] = DEFAULT_SCALED_GAINS,
            controller: Mapping[str, Any] | None = None, sim: Mapping[str, Any] | None = None,
            tolerance: float = DEFAULT_TOLERANCE, simulate: bool = True,
            progress: Callable[[ModeRow], None] | None = None) -> list[ModeRow]:
    """Linearize every law at every gain scale and check each against its simulated
    decay; one :class:`ModeRow` each, in order.  A point that cannot be done is a row
    with its status, never an exception (bad names and values are the caller's to
    check)."""
    params = params or CaseStudyParameters.defaults()
    task = task or CaseStudyTask.from_file()
    reference = goal_reference(params, task)
    rows = []
    for law in laws:
        for scale in gain_scales:
            row = _row(law, float(scale), params, true_radius, task, tuple(scaled_gains), reference,
                       controller, sim, tolerance, simulate)
            rows.append(row)
            if progress is not None:
                progress(row)
    return rows


def _row(law, scale, params, true_radius, task, scaled_gains, reference, controller, sim, tolerance,
         simulate) -> ModeRow:
    try:
        lin = linearize(law, scale, params=params, true_radius=true_radius, task=task,
                        scaled_gains=scaled_gains, reference=reference)
    except LawStateError as exc:
        return ModeRow(law, scale, "failed", str(exc))
    except ParameterError as exc:
        return ModeRow(law, scale, "rejected", str(exc))
    except ModesError as exc:
        return ModeRow(law, scale, "failed", str(exc))
    except Exception as exc:  # noqa: BLE001 - a plug-in law may fail in any way: a row
        return ModeRow(law, scale, "failed", f"{type(exc).__name__}: {exc}")
    if not lin.stable:
        return ModeRow(law, scale, "unchecked", f"unstable: the largest |z| is {lin.spectral_radius:.6f}",
                       lin)
    if not simulate:
        return ModeRow(law, scale, "unchecked", "not simulated", lin)
    try:
        decay = simulated_decay(lin, law, params=params, task=task, controller=controller, sim=sim)
    except ModesError as exc:
        return ModeRow(law, scale, "unchecked", str(exc), lin)
    except Exception as exc:  # noqa: BLE001 - a diverged run, a failing plug-in: a row
        return ModeRow(law, scale, "failed", f"the simulation failed: {type(exc).__name__}: {exc}", lin)
    row = ModeRow(law, scale, "ok", "", lin, decay)
    if not abs(row.difference) <= tolerance:
        row.status = "disagrees"
        row.message = (f"the simulated decay's tau differs from the linearization's by "
                       f"{100 * row.difference:+.1f} % (tolerance {100 * tolerance:g} %)")
    return row


def _format_tau(tau: float | None) -> str:
    if tau is None:
        return "-"
    if not math.isfinite(tau):
        return "inf"
    if tau < 0:
        return f"grows ({-tau:.4g})"
    return f"{tau:.4g}" if tau >= 1e-3 else f"{tau:.3g}"


def format_table(rows: Sequence[ModeRow]) -> str:
    """The results as a Markdown table (one line per law and gain scale)."""
    header = ("| law | gain scale | max \\|z\\| | slowest tau [s] | damping | f [Hz] | slowest mode "
              "(largest joint motion) | tau without sampling [s] | simulated tau [s] | difference "
              "| sigma_min(J_1^o) | status |")
    lines = [header, "|" + "---|" * 12]
    for row in rows:
        lin = row.linearization
        if lin is None:
            lines.append(f"| {row.law} | {row.gain_scale:g} | - | - | - | - | - | - | - | - | - | "
                         f"{row.status}: {row.message} |")
            continue
        slow = lin.slowest
        sigma = min(lin.conditioning["arm1"]["reported_jacobian_singular_values"])
        diff = row.difference
        status = row.status if not row.message or row.status == "ok" else f"{row.status}: {row.message}"
        lines.append(
            f"| {lin.law} | {lin.gain_scale:g} | {lin.spectral_radius:.6f} | {_format_tau(slow.tau)} | "
            f"{slow.damping:.3f} | {slow.frequency_hz:.3g} | {slow.kind}: {slow.dominant} | "
            f"{_format_tau(lin.continuous_slowest_tau)} | "
            f"{_format_tau(row.decay.tau) if row.decay else '-'} | "
            f"{'-' if diff is None else f'{100 * diff:+.2f} %'} | {sigma:.4f} | {status} |")
    return "\n".join(lines)


def _format_s(s: complex, period: float) -> str:
    if not np.isfinite(s.real):
        return "deadbeat"
    if abs(abs(s.imag) * period - math.pi) < 1e-6:        # a negative real z
        return f"{s.real:.4g}+{abs(s.imag):.4g}j (z < 0)"
    if abs(s.imag) > 0.0:
        return f"{s.real:.4g}±{abs(s.imag):.4g}j"
    return f"{s.real:.4g}"


def format_eigenvalues(lin: Linearization) -> str:
    """One line: the continuous equivalents s = ln(z)/T [1/s], slowest first, a
    conjugate pair once, repeats counted, grouped by kind."""
    groups: dict[str, list[str]] = {}
    seen: list[tuple[str, complex, int]] = []
    for mode in lin.modes:
        if mode.s.imag < 0:
            continue
        for i, (kind, value, count) in enumerate(seen):
            if kind == mode.kind and (abs(value - mode.s) <= 1e-6 * max(abs(value), 1.0)
                                      or (not np.isfinite(value.real) and not np.isfinite(mode.s.real))):
                seen[i] = (kind, value, count + 1)
                break
        else:
            seen.append((mode.kind, mode.s, 1))
    for kind, value, count in seen:
        if kind == "deadbeat":
            groups.setdefault("deadbeat (z = 0)", []).append(f"x{count}")
            continue
        groups.setdefault(kind, []).append(_format_s(value, lin.period) + (f" (x{count})" if count > 1 else ""))
    return f"{lin.law} x{lin.gain_scale:g}: " + "; ".join(f"{kind}: {', '.join(values)}"
                                                          for kind, values in groups.items())


def document(rows: Sequence[ModeRow], inputs: Mapping[str, Any]) -> dict[str, Any]:
    """The JSON document of ``case_study modes --json``."""
    return _clean({"kind": DOCUMENT_KIND, "version": 1, "inputs": dict(inputs),
            "method": "discrete-time map over one control period (ZOH, RK4 and projection as the "
                      "simulator steps), central-difference Jacobian at the fixed point near the goal, "
                      "s = ln(z)/T; coordinates: object pose and twist (+ held torque, + law state)",
            "rows": [row.as_dict() for row in rows]})


#: the ``kind`` of the JSON document (what ``--force`` may replace)
DOCUMENT_KIND = "case_study modes"


def _number(value: float | None) -> float | str | None:
    if value is None:
        return None
    value = float(value)
    if math.isfinite(value):
        return value
    return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")


def _complex(value: complex) -> list:
    return [_number(value.real), _number(value.imag)]


def _clean(value: Any) -> Any:
    """``value`` with every float JSON can hold (non-finite ones as strings)."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (bool, str)) or value is None:
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return _number(value)
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
    return str(value)
