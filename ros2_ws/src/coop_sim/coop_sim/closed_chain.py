"""Closed-chain rigid dynamics of two arms rigidly grasping one object (docs/theory.md §4).

Generalised coordinates x = (q_1, q_2, p_o, phi_o) (2n + 3 of them), velocities
(qd_1, qd_2, v_o) with v_o = (xd_o, yd_o, omega_o).  The six grasp constraints
(docs/theory.md §1)

    Phi_j = [ p_tip_j(q_j) - p_o - R(phi_o) d_j ;  theta_3,j(q_j) - phi_o - alpha_j ] = 0

have the Jacobian A = [[J_1, 0, -G_1], [0, J_2, -G_2]] with G_j the twist transfer from
the object centre to grasp point j.  Every evaluation solves the saddle-point system

    [ Mbar  A^T ] [ a      ]   [ tau - c - g ; -g_o ]
    [ A     0   ] [ lambda ] = [ -Jdot qd + Gdot v_o ]

where Mbar = blockdiag(M_1, M_2, M_o): the arm dynamics (9), the object dynamics (1)
with h_o = sum_j G_j^T lambda_j, and the constraints differentiated twice.  lambda_j is
the exact wrench end effector j exerts on the object (world axes, at the tip).

One step is a classical RK4 step with the torque held, followed by a projection of
positions and velocities back onto the constraint manifold in the metric of Mbar
(the smallest change of kinetic energy).  The kernels are numba-compiled functions of
the model's :class:`~coop_model.kernels.KernelArrays` (``model.kernel_arrays()``).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from coop_model.angles import wrap_angle
from coop_model.kinetostatics import rotate, twist_transfer
from coop_model.planar_arm import (arm_dynamics, forward_kinematics, potential_energy,
                                   tip_jacobian, tip_jdot_qd)


@njit(cache=True)
def _saddle_system(arrays, x):
    """Mbar, A, the bias forces -(c + g; g_o) and the constraint rhs b at state x."""
    n = arrays.lengths.shape[1]
    nq = 2 * n + 3
    big_m = np.zeros((nq, nq))
    bias = np.zeros(nq)
    jac = np.zeros((6, nq))
    rhs = np.zeros(6)
    phi = x[2 * n + 2]
    omega = x[nq + 2 * n + 2]
    for j in range(2):
        s = slice(j * n, (j + 1) * n)
        qj = x[j * n:(j + 1) * n]
        qdj = x[nq + j * n:nq + (j + 1) * n]
        m_j, c_j, g_j = arm_dynamics(arrays.lengths[j], arrays.com[j], arrays.mass[j],
                                     arrays.inertia[j], arrays.gravity, qj, qdj)
        big_m[s, s] = m_j
        bias[s] = -(c_j + g_j)
        rd = rotate(phi, arrays.grasp_points[j])   # R(phi) d_j
        jac[3 * j:3 * j + 3, s] = tip_jacobian(arrays.lengths[j], qj)
        jac[3 * j:3 * j + 3, 2 * n:2 * n + 3] = -twist_transfer(rd)
        acc = tip_jdot_qd(arrays.lengths[j], qj, qdj)
        rhs[3 * j] = -acc[0] - omega * omega * rd[0]
        rhs[3 * j + 1] = -acc[1] - omega * omega * rd[1]
        rhs[3 * j + 2] = -acc[2]
    big_m[2 * n, 2 * n] = arrays.object_mass
    big_m[2 * n + 1, 2 * n + 1] = arrays.object_mass
    big_m[2 * n + 2, 2 * n + 2] = arrays.object_inertia
    bias[2 * n + 1] = -arrays.object_mass * arrays.gravity
    return big_m, jac, bias, rhs


@njit(cache=True)
def _solve_dense(mat, rhs):
    """Gaussian elimination with partial pivoting for small systems (no LAPACK call);
    ``rhs`` is (size, k); both arguments are overwritten.  A zero pivot raises
    ZeroDivisionError."""
    size = rhs.shape[0]
    for col in range(size):
        pivot = col
        for row in range(col + 1, size):
            if abs(mat[row, col]) > abs(mat[pivot, col]):
                pivot = row
        if mat[pivot, col] == 0.0:
            raise ZeroDivisionError("singular saddle-point system")
        if pivot != col:
            for k in range(col, size):
                mat[col, k], mat[pivot, k] = mat[pivot, k], mat[col, k]
            for k in range(rhs.shape[1]):
                rhs[col, k], rhs[pivot, k] = rhs[pivot, k], rhs[col, k]
        inv = 1.0 / mat[col, col]
        for row in range(col + 1, size):
            factor = mat[row, col] * inv
            if factor != 0.0:
                for k in range(col + 1, size):
                    mat[row, k] -= factor * mat[col, k]
                for k in range(rhs.shape[1]):
                    rhs[row, k] -= factor * rhs[col, k]
    for row in range(size - 1, -1, -1):
        for c in range(rhs.shape[1]):
            acc = rhs[row, c]
            for k in range(row + 1, size):
                acc -= mat[row, k] * rhs[k, c]
            rhs[row, c] = acc / mat[row, row]
    return rhs


@njit(cache=True)
def _kkt_matrix(big_m, jac):
    """The saddle-point matrix [[Mbar, A^T], [A, 0]]."""
    nq = big_m.shape[0]
    nc = jac.shape[0]
    kkt = np.zeros((nq + nc, nq + nc))
    kkt[:nq, :nq] = big_m
    kkt[:nq, nq:] = jac.T
    kkt[nq:, :nq] = jac
    return kkt


@njit(cache=True)
def derivative(arrays, x, tau):
    """State derivative and tip wrenches lambda (2, 3) at state x under torque tau."""
    n = arrays.lengths.shape[1]
    nq = 2 * n + 3
    big_m, jac, bias, rhs = _saddle_system(arrays, x)
    force = bias.copy()
    force[:2 * n] += tau
    column = np.empty((nq + 6, 1))
    column[:nq, 0] = force
    column[nq:, 0] = rhs
    sol = _solve_dense(_kkt_matrix(big_m, jac), column)
    xdot = np.empty(2 * nq)
    xdot[:nq] = x[nq:]
    xdot[nq:] = sol[:nq, 0]
    return xdot, sol[nq:, 0].copy().reshape(2, 3)


@njit(cache=True)
def constraint_residual(arrays, x):
    """Phi(x): the six grasp constraints, positions (m) then angle (rad) per arm."""
    n = arrays.lengths.shape[1]
    p_o = x[2 * n:2 * n + 2]
    phi = x[2 * n + 2]
    out = np.empty(6)
    for j in range(2):
        tip = forward_kinematics(arrays.bases[j], arrays.lengths[j], x[j * n:(j + 1) * n])
        rd = rotate(phi, arrays.grasp_points[j])   # R(phi) d_j
        out[3 * j] = tip[0] - p_o[0] - rd[0]
        out[3 * j + 1] = tip[1] - p_o[1] - rd[1]
        out[3 * j + 2] = wrap_angle(tip[2] - phi - arrays.grasp_angles[j])
    return out


@njit(cache=True)
def project(arrays, x):
    """Project the state back onto the constraint manifold in the metric of Mbar.

    One Gauss-Newton step for the positions, A dx = -Phi, and the velocity correction
    A dv = -A v, both the smallest change in the kinetic-energy metric, solved with one
    saddle-point factorisation at x (after an RK4 step |Phi| is ~1e-13, so the
    Jacobian's change over dx is far below rounding).
    """
    nq = x.size // 2
    big_m, jac, _, _ = _saddle_system(arrays, x)
    out = x.copy()
    rhs = np.zeros((nq + 6, 2))
    rhs[nq:, 0] = -constraint_residual(arrays, x)
    rhs[nq:, 1] = -(jac @ x[nq:])
    sol = _solve_dense(_kkt_matrix(big_m, jac), rhs)
    out[:nq] += sol[:nq, 0]
    out[nq:] += sol[:nq, 1]
    return out


#: what :func:`divergence` finds
SANE, NON_FINITE, OUT_OF_REACH, TOO_FAST, OFF_GRASP = range(5)


@njit(cache=True)
def object_reach(arrays, j):
    """How far the object centre can be from arm j's base: the arm's reach sum(L)
    plus the distance |d_j| of its grasp point from the centre."""
    return np.sum(arrays.lengths[j]) + np.sqrt(np.sum(arrays.grasp_points[j] ** 2))


@njit(cache=True)
def divergence(arrays, x, max_speed, max_violation):
    """(code, index, value) of the first bound state x breaks, in this order: a
    non-finite entry (its index); the object centre farther from arm j's base than
    the arm's reach sum(L) plus the grasp radius plus ``max_violation`` (j, the
    distance); a velocity coordinate (qd, then v_o) above ``max_speed`` (its index,
    the speed); a grasp constraint Phi violated by more than ``max_violation``
    (its index, the violation).  (SANE, 0, 0.0) when none."""
    n = arrays.lengths.shape[1]
    nq = 2 * n + 3
    for i in range(x.size):
        if not np.isfinite(x[i]):
            return NON_FINITE, i, x[i]
    for j in range(2):
        dx = x[2 * n] - arrays.bases[j, 0]
        dy = x[2 * n + 1] - arrays.bases[j, 1]
        distance = np.sqrt(dx * dx + dy * dy)
        if distance > object_reach(arrays, j) + max_violation:
            return OUT_OF_REACH, j, distance
    for i in range(nq):
        if abs(x[nq + i]) > max_speed:
            return TOO_FAST, i, abs(x[nq + i])
    residual = constraint_residual(arrays, x)
    for i in range(6):
        if abs(residual[i]) > max_violation:
            return OFF_GRASP, i, abs(residual[i])
    return SANE, 0, 0.0


@njit(cache=True)
def rk4_step(arrays, x, tau, dt):
    """One classical Runge-Kutta step of length dt with the torque held, then projection."""
    k1, _ = derivative(arrays, x, tau)
    k2, _ = derivative(arrays, x + 0.5 * dt * k1, tau)
    k3, _ = derivative(arrays, x + 0.5 * dt * k2, tau)
    k4, _ = derivative(arrays, x + dt * k3, tau)
    return project(arrays, x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4))


@njit(cache=True)
def energy(arrays, x):
    """Total energy: kinetic (arms + object) plus gravitational potential."""
    n = arrays.lengths.shape[1]
    nq = 2 * n + 3
    big_m, _, _, _ = _saddle_system(arrays, x)
    v = x[nq:]
    total = 0.5 * (v @ (big_m @ v)) + arrays.object_mass * arrays.gravity * x[2 * n + 1]
    for j in range(2):
        total += potential_energy(arrays.bases[j], arrays.lengths[j], arrays.com[j],
                                  arrays.mass[j], arrays.gravity, x[j * n:(j + 1) * n])
    return total
