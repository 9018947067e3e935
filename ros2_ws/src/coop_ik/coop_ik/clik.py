"""Closed-loop inverse kinematics (CLIK) on absolute and relative variables of the
two-arm system (the paper's first stage, its ref. [11]; docs/theory.md §5).

With x_oj the object pose seen through arm j's kinematics (nominal model):

    x_r = x_o1 - x_o2                      relative variables (0 for a rigid grasp)
    x_a = (x_o1 + x_o2) / 2 = x_o2 + x_r/2 absolute variables (the object pose)

(angles wrapped).  Their Jacobians are J_a = W^+T J and J_r = V^T J, with J of (8)
and W^+, V of (3)-(4), so with A(q) = [J_a; J_r] the CLIK law is

    qd = A(q)^-1 ( [xd_a,d; 0] + K_clik [e_a; e_r] ),   e_a = x_a,d - x_a,  e_r = -x_r

integrated with the classical fourth-order Runge-Kutta method at the control
period (explicit Euler at 1 ms and K_clik = 500 leaves task errors near 2e-5;
RK4 keeps them below 1e-7).  The task errors then obey e' = -K_clik e, which RK4
integrates stably only while K_clik dt < :data:`RK4_STABILITY_LIMIT`: beyond it
the errors grow every step, so the planner refuses such a gain and period.  The
reference velocity at sample k is the CLIK law evaluated at (t_k, q_k).  The
reference acceleration is its exact time derivative along the solution:
differentiating A qd = b gives

    A qdd = [xdd_a,d; 0] + K_clik ([xd_a,d; 0] - A qd) - [W^+T; V^T] Jdot qd

with Jdot qd from :func:`coop_model.kernels.jacobian_dot_qd`.

Before anything is integrated, the planned object path is checked analytically:
every grasp point must be within reach of its arm, and each arm must stay away
from its singular configurations along the path.  A 3R planar arm's tip Jacobian
(x, y, theta_3) has determinant L1 L2 sin q_2, so "singular" means |sin q_2| below
:data:`SINGULARITY_THRESHOLD` = 0.05 (an elbow within about 2.9 degrees of
straight or folded).  Arm 1 legitimately ends the case study at sin q_2 ~ -0.26,
five times above the threshold.  The same test guards every integrated sample.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from coop_model.angles import wrap_angle
from coop_model.cooperative import CooperativeModel
from coop_model.kernels import jacobian_dot_qd, object_poses_jacobian
from coop_model.kinetostatics import absolute_relative
from coop_model.trajectory import QuinticSegment
from numba import njit

__all__ = [
    "IkError",
    "JointTrajectory",
    "ClikPlanner",
    "SINGULARITY_THRESHOLD",
    "RK4_STABILITY_LIMIT",
]

#: |sin q_2| below which an arm counts as singular (see the module docstring).
SINGULARITY_THRESHOLD = 0.05
#: Largest K_clik dt: RK4 is stable on e' = -K e for K dt in (0, 2.785) (the real
#: stability interval of the classical Runge-Kutta method).
RK4_STABILITY_LIMIT = 2.785


class IkError(ValueError):
    """A goal the inverse kinematics refuses: out of reach or through a singular
    configuration; the message names the arm and the reason."""


@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """Joint reference sampled at the control period: times t (N,) and q_d, qd_d,
    qdd_d (N, 6), stacked [arm 1; arm 2].  ``object_pose`` (N, 3), when known, is
    the desired object pose x_a,d at each sample."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    object_pose: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t.size)


# -- compiled kernels: the CLIK law over the model's KernelArrays (two 3-link arms) ------

@njit(cache=True)
def _task_rows(m):
    """[W^+T; V^T] m for the six rows of m (a vector or a matrix): the absolute and
    relative parts of a stacked reported quantity."""
    out = np.empty_like(m)
    out[:3] = 0.5 * (m[:3] + m[3:])
    out[3:] = m[:3] - m[3:]
    return out


@njit(cache=True)
def _task_terms(arrays, q):
    """x_a, x_r (angles wrapped) and A = [W^+T J; V^T J] at q."""
    poses, jac = object_poses_jacobian(arrays, q)
    x_a, x_r = absolute_relative(poses)
    return x_a, x_r, _task_rows(jac)


@njit(cache=True)
def _clik_velocity(arrays, q, x_d, xd_d, k_clik):
    """qd = A^-1 ([xd_a,d; 0] + K_clik [e_a; e_r]), and A."""
    x_a, x_r, a = _task_terms(arrays, q)
    b = np.empty(6)
    b[:3] = xd_d + k_clik * (x_d - x_a)
    b[2] = xd_d[2] + k_clik * wrap_angle(x_d[2] - x_a[2])
    b[3:] = -k_clik * x_r
    return np.linalg.solve(a, b), a


@njit(cache=True)
def _integrate(arrays, q0, x_d, xd_d, xdd_d, k_clik, dt, threshold):
    """RK4 of the CLIK law; x_d, xd_d at t_k and t_k + dt/2 (2n - 1 rows), xdd_d at
    t_k (n rows).  Returns q, qd, qdd (n, 6) and the first sample index at which an
    arm is singular (-1 if none)."""
    n = xdd_d.shape[0]
    q_out = np.empty((n, 6))
    qd_out = np.empty((n, 6))
    qdd_out = np.empty((n, 6))
    q = q0.copy()
    for k in range(n):
        if abs(np.sin(q[1])) < threshold or abs(np.sin(q[4])) < threshold:
            q_out[k] = q
            return q_out, qd_out, qdd_out, k
        i = 2 * k
        qd, a = _clik_velocity(arrays, q, x_d[i], xd_d[i], k_clik)
        # d/dt (A qd = b): A qdd = [xdd_d; 0] + K ([xd_d; 0] - A qd) - [W^+T; V^T] Jdot qd
        rhs = -k_clik * (a @ qd) - _task_rows(jacobian_dot_qd(arrays, q, qd))
        rhs[:3] += xdd_d[k] + k_clik * xd_d[i]
        q_out[k] = q
        qd_out[k] = qd
        qdd_out[k] = np.linalg.solve(a, rhs)
        if k + 1 == n:
            break
        k2 = _clik_velocity(arrays, q + 0.5 * dt * qd, x_d[i + 1], xd_d[i + 1], k_clik)[0]
        k3 = _clik_velocity(arrays, q + 0.5 * dt * k2, x_d[i + 1], xd_d[i + 1], k_clik)[0]
        k4 = _clik_velocity(arrays, q + dt * k3, x_d[i + 2], xd_d[i + 2], k_clik)[0]
        q = q + (dt / 6.0) * (qd + 2.0 * k2 + 2.0 * k3 + k4)
    return q_out, qd_out, qdd_out, -1


class ClikPlanner:
    """CLIK of the nominal two-arm model at a fixed control period ``dt`` and gain
    ``k_clik`` (1/s).  Build once, then :meth:`plan` any number of motions."""

    def __init__(self, model: CooperativeModel, dt: float, k_clik: float,
                 singularity_threshold: float = SINGULARITY_THRESHOLD) -> None:
        for label, value in (("dt", dt), ("k_clik", k_clik),
                             ("singularity_threshold", singularity_threshold)):
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"{label} must be positive and finite, got {value!r}")
        if k_clik * dt >= RK4_STABILITY_LIMIT:
            raise ValueError(f"k_clik * dt must be below {RK4_STABILITY_LIMIT} (beyond it RK4 makes "
                             f"the CLIK errors grow every step), got {k_clik:g} * {dt:g} = {k_clik * dt:g}")
        if model.arm_dof != 3 or len(model.arms) != 2:
            raise ValueError("the CLIK planner needs two 3-link arms")
        self.model = model
        self.dt = float(dt)
        self.k_clik = float(k_clik)
        self.singularity_threshold = float(singularity_threshold)
        self._arrays = model.kernel_arrays()

    # -- checks ---------------------------------------------------------------------

    def _singular(self, arm: int, t: float, sin_q2: float) -> IkError:
        return IkError(f"arm {arm}: the inverse kinematics reaches a singular configuration "
                       f"at t = {t:.4f} s: |sin q2| = {abs(sin_q2):.3g} "
                       f"< {self.singularity_threshold:g}")

    @np.errstate(over="ignore", invalid="ignore")
    def check_path(self, segment: QuinticSegment, samples: int = 2001) -> None:
        """Reject a straight object path that leaves an arm's workspace or passes
        near a singular configuration, analytically: for each arm and each point of
        the path (``samples`` points of the path parameter s in [0, 1]), the wrist
        (tip minus the last link) must satisfy |cos q_2| <= 1 with
        |sin q_2| >= the threshold (so the elbow branch cannot change on the way).
        A goal so far out that the arithmetic overflows is out of reach like any
        other (no numpy warning)."""
        model = self.model
        s = np.linspace(0.0, 1.0, samples)[:, None]
        poses = segment.start[None, :] + s * (segment.goal - segment.start)[None, :]
        for j, (arm, point, alpha) in enumerate(zip(model.arms, model.grasp_points,
                                                    model.grasp_angles), start=1):
            c, sn = np.cos(poses[:, 2]), np.sin(poses[:, 2])
            tip_x = poses[:, 0] + c * point[0] - sn * point[1]
            tip_y = poses[:, 1] + sn * point[0] + c * point[1]
            wx, wy, cos_q2 = arm.wrist(tip_x, tip_y, poses[:, 2] + alpha)
            bad = np.flatnonzero(~(np.abs(cos_q2) <= 1.0))      # NaN included
            if bad.size:
                k = bad[0]
                raise IkError(f"arm {j}: " + arm.out_of_reach(
                    f"the object pose {np.round(poses[k], 6).tolist()} at "
                    f"{100 * s[k, 0]:.1f}% of the path", wx[k], wy[k]))
            sin_q2 = np.sqrt(np.clip(1.0 - cos_q2 * cos_q2, 0.0, None))
            near = np.flatnonzero(sin_q2 < self.singularity_threshold)
            if near.size:
                k = near[0]
                raise IkError(
                    f"arm {j}: the path passes through a singular configuration at the "
                    f"object pose {np.round(poses[k], 6).tolist()} ({100 * s[k, 0]:.1f}% of "
                    f"the path): |sin q2| = {sin_q2[k]:.3g} < {self.singularity_threshold:g} "
                    f"(elbow {'straight' if cos_q2[k] > 0 else 'folded'})")

    def _check_state(self, q: np.ndarray, t: float) -> None:
        for j in (1, 2):
            value = float(np.sin(q[3 * j - 2]))
            if abs(value) < self.singularity_threshold:
                raise self._singular(j, t, value)

    def plan(self, q_start: np.ndarray, goal_pose: np.ndarray, duration: float, *,
             t0: float = 0.0, hold: float = 0.0,
             start_pose: np.ndarray | None = None) -> JointTrajectory:
        """Joint reference for a straight object motion with the fifth-order timing
        law from ``start_pose`` (default: the absolute pose x_a of ``q_start``) to
        ``goal_pose`` (x, y, phi) over ``duration`` seconds from ``t0``, then
        ``hold`` seconds at the goal.  Samples t_k = t0 + k dt, k = 0..N-1, with
        N - 1 = round((duration + hold) / dt).

        Raises :class:`IkError` (naming the arm) for an unreachable goal or a path
        through a singular configuration, before integrating anything.
        """
        q_start = np.array(q_start, dtype=float)
        goal_pose = np.array(goal_pose, dtype=float)
        if q_start.shape != (self.model.n_joints,) or not np.all(np.isfinite(q_start)):
            raise ValueError(f"q_start must be {self.model.n_joints} finite values, "
                             f"got {q_start.tolist()}")
        if goal_pose.shape != (3,) or not np.all(np.isfinite(goal_pose)):
            raise ValueError(f"goal pose must be 3 finite values (x, y, phi), "
                             f"got {goal_pose.tolist()}")
        if not (np.isfinite(hold) and hold >= 0.0):
            raise ValueError(f"hold must be non-negative and finite, got {hold!r}")
        if start_pose is None:
            start_pose = self.model.absolute_object_pose(q_start)
        segment = QuinticSegment(start_pose, goal_pose, duration, t0)
        self._check_state(q_start, t0)
        self.check_path(segment)

        dt = self.dt
        n = int(round((duration + hold) / dt)) + 1
        t = t0 + dt * np.arange(n)
        # desired absolute pose, velocity, acceleration at t_k and t_k + dt/2
        half_t = t0 + dt * (np.arange(2 * n - 1) / 2.0)
        samples = [segment.sample(float(tk)) for tk in half_t]
        x_d = np.array([s_[0] for s_ in samples])
        xd_d = np.array([s_[1] for s_ in samples])
        xdd_d = np.array([s_[2] for s_ in samples[::2]])
        q_out, qd_out, qdd_out, failed = _integrate(
            self._arrays, q_start, x_d, xd_d, xdd_d, self.k_clik, dt, self.singularity_threshold)
        if failed >= 0:
            self._check_state(q_out[failed], float(t[failed]))
            raise self._singular(2, float(t[failed]), float(np.sin(q_out[failed, 4])))
        x_out = x_d[::2].copy()
        for arr in (t, q_out, qd_out, qdd_out, x_out):
            arr.setflags(write=False)
        return JointTrajectory(t, q_out, qd_out, qdd_out, x_out)
