"""A planar n-link serial arm with revolute joints: kinematics and rigid-body dynamics.

Conventions (docs/theory.md §1): joint angle q_k is relative to the previous
link, the absolute angle of link k is theta_k = q_1 + ... + q_k, theta = 0 points
along +x, gravity g0 acts along -y.  The tip "pose" is (x, y, theta_n).

The dynamics are those of the paper's arm model (9),
``M(q) qdd + c(q, qd) + g(q) = tau - J^T(q) lambda``.  Each link k is a rigid body
with mass m_k, centre of mass at distance lc_k from its joint along the link, and
moment of inertia I_k about its centre of mass.  Using d'Alembert's principle,

    M(q)     = sum_k  m_k Jv_k^T Jv_k + I_k Jw_k^T Jw_k
    c(q, qd) = sum_k  m_k Jv_k^T (Jv_k' qd)        (planar: no gyroscopic term)
    g(q)     = sum_k  m_k g0 Jv_k^T e_y

where Jv_k, Jw_k are the Jacobians of the centre of mass of link k.

The numeric kernels are plain functions over arrays compiled with numba, so that
the simulator can call them inside its integrator without Python overhead; the
:class:`PlanarArm` model bundles the parameters and offers them as methods.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .angles import wrap_angle

__all__ = [
    "PlanarArm",
    "arm_dynamics",
    "arm_dynamics_into",
    "potential_energy",
    "forward_kinematics",
    "tip_jacobian",
    "tip_terms",
    "tip_jdot_qd",
    "mass_matrix",
    "coriolis_vector",
    "gravity_vector",
    "joint_positions",
]


@njit(cache=True)
def forward_kinematics(base: np.ndarray, lengths: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Tip pose (x, y, theta_n) of the arm in world coordinates."""
    out = np.empty(3)
    x, y, theta = base[0], base[1], 0.0
    for k in range(q.size):
        theta += q[k]
        x += lengths[k] * np.cos(theta)
        y += lengths[k] * np.sin(theta)
    out[0] = x
    out[1] = y
    out[2] = theta
    return out


@njit(cache=True)
def joint_positions(base: np.ndarray, lengths: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Positions of the base, every joint and the tip, shape (n + 1, 2)."""
    theta = np.cumsum(q)
    n = q.size
    points = np.empty((n + 1, 2))
    points[0, 0] = base[0]
    points[0, 1] = base[1]
    for k in range(n):
        points[k + 1, 0] = points[k, 0] + lengths[k] * np.cos(theta[k])
        points[k + 1, 1] = points[k, 1] + lengths[k] * np.sin(theta[k])
    return points


@njit(cache=True)
def tip_terms(lengths: np.ndarray, sin: np.ndarray, cos: np.ndarray, omega2: np.ndarray,
              jac: np.ndarray, jdot_qd: np.ndarray) -> None:
    """The tip Jacobian (3 x n) into ``jac`` and Jdot qd (3,) into ``jdot_qd``, from
    sin theta_k, cos theta_k and omega_k^2 of the absolute link angles and rates
    (what :func:`arm_dynamics_into` leaves in its ``trig``)."""
    sum_s = 0.0
    sum_c = 0.0
    acc_x = 0.0
    acc_y = 0.0
    for i in range(lengths.size - 1, -1, -1):
        sum_s += lengths[i] * sin[i]
        sum_c += lengths[i] * cos[i]
        jac[0, i] = -sum_s
        jac[1, i] = sum_c
        jac[2, i] = 1.0
        acc_x -= lengths[i] * omega2[i] * cos[i]
        acc_y -= lengths[i] * omega2[i] * sin[i]
    jdot_qd[0] = acc_x
    jdot_qd[1] = acc_y
    jdot_qd[2] = 0.0


@njit(cache=True)
def _absolute(q: np.ndarray, qd: np.ndarray, trig: np.ndarray) -> np.ndarray:
    """sin theta_k, cos theta_k and omega_k^2 into the first three rows of ``trig``."""
    theta = 0.0
    omega = 0.0
    for k in range(q.size):
        theta += q[k]
        omega += qd[k]
        trig[0, k] = np.sin(theta)
        trig[1, k] = np.cos(theta)
        trig[2, k] = omega * omega
    return trig


@njit(cache=True)
def tip_jacobian(lengths: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Jacobian (3 x n) of the tip pose (x, y, theta_n) with respect to q."""
    trig = _absolute(q, q, np.empty((3, q.size)))
    jac = np.empty((3, q.size))
    tip_terms(lengths, trig[0], trig[1], trig[2], jac, np.empty(3))
    return jac


@njit(cache=True)
def tip_jdot_qd(lengths: np.ndarray, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """The term Jdot(q, qd) qd: the tip acceleration when qdd = 0 (centripetal part)."""
    trig = _absolute(q, qd, np.empty((3, q.size)))
    out = np.empty(3)
    tip_terms(lengths, trig[0], trig[1], trig[2], np.empty((3, q.size)), out)
    return out


@njit(cache=True)
def arm_dynamics_into(lengths: np.ndarray, com: np.ndarray, mass: np.ndarray, inertia: np.ndarray,
                      gravity: float, q: np.ndarray, qd: np.ndarray, big_m: np.ndarray,
                      bias_c: np.ndarray, bias_g: np.ndarray, trig: np.ndarray):
    """:func:`arm_dynamics` written into ``big_m`` (n x n), ``bias_c`` and ``bias_g``
    (n,), with ``trig`` (5 x n) as scratch; it leaves sin theta_k, cos theta_k and
    omega_k^2 in ``trig[:3]`` (for :func:`tip_terms`)."""
    n = q.size
    _absolute(q, qd, trig)
    s, c, omega2, jvx, jvy = trig[0], trig[1], trig[2], trig[3], trig[4]
    big_m[:, :] = 0.0
    bias_c[:] = 0.0
    bias_g[:] = 0.0
    ax_joint = 0.0  # acceleration of joint k at qdd = 0
    ay_joint = 0.0
    for k in range(n):
        acc_x = -com[k] * s[k]
        acc_y = com[k] * c[k]
        for i in range(k, -1, -1):
            if i < k:
                acc_x -= lengths[i] * s[i]
                acc_y += lengths[i] * c[i]
            jvx[i] = acc_x
            jvy[i] = acc_y
        ax = ax_joint - com[k] * omega2[k] * c[k]
        ay = ay_joint - com[k] * omega2[k] * s[k]
        for i in range(k + 1):
            for l in range(k + 1):
                big_m[i, l] += mass[k] * (jvx[i] * jvx[l] + jvy[i] * jvy[l]) + inertia[k]
            bias_c[i] += mass[k] * (jvx[i] * ax + jvy[i] * ay)
            bias_g[i] += mass[k] * gravity * jvy[i]
        ax_joint -= lengths[k] * omega2[k] * c[k]
        ay_joint -= lengths[k] * omega2[k] * s[k]
    return big_m, bias_c, bias_g


@njit(cache=True)
def arm_dynamics(lengths: np.ndarray, com: np.ndarray, mass: np.ndarray, inertia: np.ndarray,
                 gravity: float, q: np.ndarray, qd: np.ndarray):
    """M(q), c(q, qd) and g(q) of (9) in one pass over the links (the simulator's kernel).

    With Jv_k the Jacobian of the centre of mass of link k, whose column i <= k is
    sum_{j=i}^{k-1} L_j e_perp(theta_j) + lc_k e_perp(theta_k), and a_k its
    acceleration at qdd = 0:  M = sum m_k Jv_k^T Jv_k + I_k Jw_k^T Jw_k,
    c = sum m_k Jv_k^T a_k,  g = sum m_k g0 Jv_k^T e_y.
    """
    n = q.size
    return arm_dynamics_into(lengths, com, mass, inertia, gravity, q, qd, np.empty((n, n)),
                             np.empty(n), np.empty(n), np.empty((5, n)))


def mass_matrix(lengths: np.ndarray, com: np.ndarray, mass: np.ndarray,
                inertia: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Joint-space inertia matrix M(q) of (9), symmetric positive definite (n x n)."""
    return arm_dynamics(lengths, com, mass, inertia, 0.0, q, np.zeros_like(q))[0]


def coriolis_vector(lengths: np.ndarray, com: np.ndarray, mass: np.ndarray,
                    q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Coriolis and centrifugal torques c(q, qd) of (9)."""
    return arm_dynamics(lengths, com, mass, np.zeros_like(mass), 0.0, q, qd)[1]


def gravity_vector(lengths: np.ndarray, com: np.ndarray, mass: np.ndarray,
                   gravity: float, q: np.ndarray) -> np.ndarray:
    """Gravity torques g(q) of (9), gravity of magnitude ``gravity`` along -y."""
    return arm_dynamics(lengths, com, mass, np.zeros_like(mass), gravity, q, np.zeros_like(q))[2]


@njit(cache=True)
def potential_energy(base: np.ndarray, lengths: np.ndarray, com: np.ndarray,
                     mass: np.ndarray, gravity: float, q: np.ndarray) -> float:
    """Gravitational potential energy of the links (zero at y = 0)."""
    theta = np.cumsum(q)
    y = base[1]
    energy = 0.0
    for k in range(q.size):
        energy += mass[k] * gravity * (y + com[k] * np.sin(theta[k]))
        y += lengths[k] * np.sin(theta[k])
    return energy


@dataclass(frozen=True, eq=False)
class PlanarArm:
    """Model of one planar arm: parameters only, never mutated (states are arrays).

    ``lengths``, ``com`` (joint to centre of mass), ``mass`` and ``inertia`` (about
    the centre of mass) are arrays of n link values; ``base`` is the world position
    of joint 1; ``gravity`` is g0 (acting along -y).
    """

    base: np.ndarray
    lengths: np.ndarray
    com: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    gravity: float

    def __post_init__(self) -> None:
        for name in ("base", "lengths", "com", "mass", "inertia"):
            value = np.array(getattr(self, name), dtype=float)
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "gravity", float(self.gravity))
        if self.base.shape != (2,):
            raise ValueError(f"arm base must have 2 coordinates, got {self.base.tolist()}")
        n = self.lengths.size
        for name in ("com", "mass", "inertia"):
            if getattr(self, name).shape != (n,):
                raise ValueError(f"arm {name} must have {n} values (one per link), "
                                 f"got {getattr(self, name).tolist()}")

    @property
    def dof(self) -> int:
        """Number of joints n."""
        return int(self.lengths.size)

    def forward_kinematics(self, q: np.ndarray) -> np.ndarray:
        """Tip pose (x, y, theta_n)."""
        return forward_kinematics(self.base, self.lengths, np.asarray(q, dtype=float))

    def joint_positions(self, q: np.ndarray) -> np.ndarray:
        """Base, joint and tip positions, shape (n + 1, 2), e.g. for drawing."""
        return joint_positions(self.base, self.lengths, np.asarray(q, dtype=float))

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Tip Jacobian J_j (3 x n) of (9)."""
        return tip_jacobian(self.lengths, np.asarray(q, dtype=float))

    def jdot_qd(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Jdot qd, the tip acceleration at zero joint acceleration."""
        return tip_jdot_qd(self.lengths, np.asarray(q, dtype=float), np.asarray(qd, dtype=float))

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) of (9)."""
        return mass_matrix(self.lengths, self.com, self.mass, self.inertia,
                           np.asarray(q, dtype=float))

    def coriolis(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """c(q, qd) of (9)."""
        return coriolis_vector(self.lengths, self.com, self.mass,
                               np.asarray(q, dtype=float), np.asarray(qd, dtype=float))

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """g(q) of (9)."""
        return gravity_vector(self.lengths, self.com, self.mass, self.gravity,
                              np.asarray(q, dtype=float))

    def potential_energy(self, q: np.ndarray) -> float:
        """Potential energy of the links in gravity."""
        return potential_energy(self.base, self.lengths, self.com, self.mass, self.gravity,
                                np.asarray(q, dtype=float))

    def kinetic_energy(self, q: np.ndarray, qd: np.ndarray) -> float:
        """Kinetic energy 1/2 qd^T M(q) qd."""
        qd = np.asarray(qd, dtype=float)
        return 0.5 * float(qd @ self.mass_matrix(q) @ qd)

    def wrist(self, x, y, theta):
        """(wx, wy, cos q_2) of a 3-link arm with its tip at (x, y, theta_3): the wrist
        (tip minus the last link) relative to the base, and the cosine of the elbow
        angle that reaches it; the pose is in reach iff |cos q_2| <= 1.  Floats or
        arrays (element-wise)."""
        l1, l2, l3 = self.lengths
        wx = x - l3 * np.cos(theta) - self.base[0]
        wy = y - l3 * np.sin(theta) - self.base[1]
        return wx, wy, (wx * wx + wy * wy - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)

    def out_of_reach(self, what: str, wx: float, wy: float) -> str:
        """The message for ``what`` (a pose, in words) out of reach, its wrist at
        (wx, wy) from the base (:meth:`wrist`)."""
        l1, l2 = self.lengths[:2]
        return (f"{what} is out of reach: the wrist would be {float(np.hypot(wx, wy)):.6g} m "
                f"from the base, reachable range is [{abs(l1 - l2):.6g}, {l1 + l2:.6g}] m")

    def inverse_kinematics(self, tip_pose: np.ndarray, elbow_sign: float) -> np.ndarray:
        """Analytic inverse kinematics of a 3-link arm for a tip pose (x, y, theta_3).

        ``elbow_sign`` selects the branch: the sign of q_2 (docs/theory.md §13).
        Raises ValueError when the pose is out of reach.
        """
        if self.dof != 3:
            raise ValueError(f"analytic inverse kinematics needs 3 links, this arm has {self.dof}")
        x, y, theta = (float(v) for v in tip_pose)
        l1, l2 = self.lengths[:2]
        wx, wy, cos_q2 = self.wrist(x, y, theta)
        if not -1.0 <= cos_q2 <= 1.0:
            raise ValueError(self.out_of_reach(f"tip pose ({x:.6g}, {y:.6g}, {theta:.6g})", wx, wy))
        q2 = float(np.copysign(np.arccos(cos_q2), elbow_sign))
        q1 = float(np.arctan2(wy, wx) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2)))
        q1 = wrap_angle(q1)
        q3 = wrap_angle(theta - q1 - q2)
        return np.array([q1, q2, q3])
