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
the exact wrench end effector j exerts on the object (world axes, at the tip).  It is
solved by blocks: Mbar is block diagonal and symmetric positive definite, so with the
Cholesky factors of M_1 and M_2 the constraint-space inertia S = A Mbar^-1 A^T (6 x 6,
positive definite while the six constraints are independent) gives
S lambda = A Mbar^-1 (tau - c - g; -g_o) - b and a = Mbar^-1 (f - A^T lambda): the
same solution as the dense system at a fraction of its cost.

One step is a classical RK4 step with the torque held, followed by a projection of
positions and velocities back onto the constraint manifold in the metric of Mbar
(the smallest change of kinetic energy).  The kernels are numba-compiled functions of
the model's :class:`~coop_model.kernels.KernelArrays` (``model.kernel_arrays()``).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from coop_model.angles import wrap_angle
from coop_model.kinetostatics import rotate
from coop_model.planar_arm import (arm_dynamics, arm_dynamics_into, forward_kinematics,
                                   potential_energy, tip_terms)


@njit(cache=True)
def _cholesky(a):
    """The lower Cholesky factor of the symmetric positive definite ``a``, in place
    (its lower triangle; the upper one is left as it was).  A pivot that is zero or
    negative raises ZeroDivisionError; a NaN one (a state that is not a number) goes
    through, so that the result is not finite either."""
    size = a.shape[0]
    for j in range(size):
        d = a[j, j]
        for k in range(j):
            d -= a[j, k] * a[j, k]
        if d <= 0.0:
            raise ZeroDivisionError("singular constraint system")
        d = np.sqrt(d)
        a[j, j] = d
        for i in range(j + 1, size):
            acc = a[i, j]
            for k in range(j):
                acc -= a[i, k] * a[j, k]
            a[i, j] = acc / d
    return a


@njit(cache=True)
def _cholesky_solve(chol, b):
    """Solve L L^T x = b for the columns of ``b`` (size, k) in place, L the lower
    triangle of ``chol``."""
    size = b.shape[0]
    for c in range(b.shape[1]):
        for i in range(size):
            acc = b[i, c]
            for k in range(i):
                acc -= chol[i, k] * b[k, c]
            b[i, c] = acc / chol[i, i]
        for i in range(size - 1, -1, -1):
            acc = b[i, c]
            for k in range(i + 1, size):
                acc -= chol[k, i] * b[k, c]
            b[i, c] = acc / chol[i, i]
    return b


@njit(cache=True)
def workspace(n):
    """Scratch arrays for the evaluations of one step (:func:`_chain`), n joints per
    arm: reused by the four RK4 stages and the projection."""
    nq = 2 * n + 3
    return (np.empty((2, n, n)), np.empty((2, n, 3)), np.empty((2, 3, n)), np.empty((2, 2)),
            np.empty((6, 6)), np.empty(nq), np.empty(6), np.empty((5, n)), np.empty((2, n)),
            np.empty(3), np.empty((nq, 2)), np.empty((6, 2)))


@njit(cache=True)
def _chain(arrays, x, work):
    """The closed chain at state x by blocks, into ``work`` (:func:`workspace`).  With
    Mbar = blockdiag(M_1, M_2, M_o) and A = [[J_1, 0, -G_1], [0, J_2, -G_2]] (module
    docstring), it holds

    - ``chol`` (2, n, n): the Cholesky factors of M_j;
    - ``y`` (2, n, 3): Y_j = M_j^-1 J_j^T;
    - ``jac`` (2, 3, n): the tip Jacobians J_j;
    - ``rd`` (2, 2): R(phi) d_j, of which G_j = twist_transfer(R(phi) d_j);
    - ``s_chol`` (6, 6): the Cholesky factor of the constraint-space inertia
      S = A Mbar^-1 A^T, blocks S_jk = delta_jk J_j Y_j + G_j M_o^-1 G_k^T;
    - ``bias`` (2n + 3): -(c + g; g_o);
    - ``rhs`` (6): -Jdot qd + Gdot v_o, the constraints differentiated twice.
    """
    chol, y, jac, rd, s_mat, bias, rhs, trig, c_g, acc = work[:10]
    n = arrays.lengths.shape[1]
    nq = 2 * n + 3
    phi = x[2 * n + 2]
    omega = x[nq + 2 * n + 2]
    inv_mo = (1.0 / arrays.object_mass, 1.0 / arrays.object_mass, 1.0 / arrays.object_inertia)
    s_mat[:, :] = 0.0
    bias[:] = 0.0
    for j in range(2):
        qj = x[j * n:(j + 1) * n]
        qdj = x[nq + j * n:nq + (j + 1) * n]
        arm_dynamics_into(arrays.lengths[j], arrays.com[j], arrays.mass[j], arrays.inertia[j],
                          arrays.gravity, qj, qdj, chol[j], c_g[0], c_g[1], trig)
        for i in range(n):
            bias[j * n + i] = -(c_g[0, i] + c_g[1, i])
        _cholesky(chol[j])
        tip_terms(arrays.lengths[j], trig[0], trig[1], trig[2], jac[j], acc)
        for i in range(n):
            for a in range(3):
                y[j, i, a] = jac[j, a, i]
        _cholesky_solve(chol[j], y[j])
        r = rotate(phi, arrays.grasp_points[j])
        rd[j, 0], rd[j, 1] = r[0], r[1]
        rhs[3 * j] = -acc[0] - omega * omega * r[0]
        rhs[3 * j + 1] = -acc[1] - omega * omega * r[1]
        rhs[3 * j + 2] = -acc[2]
        for a in range(3):                     # J_j Y_j
            for b in range(3):
                acc_ab = 0.0
                for k in range(n):
                    acc_ab += jac[j, a, k] * y[j, k, b]
                s_mat[3 * j + a, 3 * j + b] = acc_ab
    for j in range(2):                         # + G_j M_o^-1 G_k^T
        for k in range(2):
            gj0, gj1 = -rd[j, 1], rd[j, 0]     # G_j's third column (its first two: e_x, e_y)
            gk0, gk1 = -rd[k, 1], rd[k, 0]
            s_mat[3 * j, 3 * k] += inv_mo[0] + gj0 * inv_mo[2] * gk0
            s_mat[3 * j, 3 * k + 1] += gj0 * inv_mo[2] * gk1
            s_mat[3 * j + 1, 3 * k] += gj1 * inv_mo[2] * gk0
            s_mat[3 * j + 1, 3 * k + 1] += inv_mo[1] + gj1 * inv_mo[2] * gk1
            s_mat[3 * j, 3 * k + 2] += gj0 * inv_mo[2]
            s_mat[3 * j + 1, 3 * k + 2] += gj1 * inv_mo[2]
            s_mat[3 * j + 2, 3 * k] += inv_mo[2] * gk0
            s_mat[3 * j + 2, 3 * k + 1] += inv_mo[2] * gk1
            s_mat[3 * j + 2, 3 * k + 2] += inv_mo[2]
    bias[2 * n + 1] = -arrays.object_mass * arrays.gravity
    _cholesky(s_mat)


@njit(cache=True)
def _constraint_velocity(jac, rd, v, n, out):
    """A v into ``out`` (6): the grasp-constraint rates at generalised velocity v."""
    vo = v[2 * n:2 * n + 3]
    for j in range(2):
        for a in range(3):
            acc = 0.0
            for k in range(n):
                acc += jac[j, a, k] * v[j * n + k]
            out[3 * j + a] = acc
        out[3 * j] -= vo[0] - rd[j, 1] * vo[2]
        out[3 * j + 1] -= vo[1] + rd[j, 0] * vo[2]
        out[3 * j + 2] -= vo[2]
    return out


@njit(cache=True)
def _mbar_inv_at(arrays, y, rd, lam, n, out):
    """out += Mbar^-1 A^T lam for each column of ``lam`` (6, k) into ``out`` (2n + 3, k):
    Y_j lam_j on the arms, -M_o^-1 sum_j G_j^T lam_j on the object."""
    for c in range(lam.shape[1]):
        fx = fy = mz = 0.0
        for j in range(2):
            l0, l1, l2 = lam[3 * j, c], lam[3 * j + 1, c], lam[3 * j + 2, c]
            for i in range(n):
                out[j * n + i, c] += y[j, i, 0] * l0 + y[j, i, 1] * l1 + y[j, i, 2] * l2
            fx += l0
            fy += l1
            mz += -rd[j, 1] * l0 + rd[j, 0] * l1 + l2
        out[2 * n, c] -= fx / arrays.object_mass
        out[2 * n + 1, c] -= fy / arrays.object_mass
        out[2 * n + 2, c] -= mz / arrays.object_inertia
    return out


@njit(cache=True)
def _solve_into(arrays, x, tau, work, xdot):
    """The state derivative into ``xdot`` and the tip wrenches into the first column
    of the workspace's last array (:func:`derivative`), from the chain of state x
    already in ``work`` (:func:`_chain`)."""
    n = arrays.lengths.shape[1]
    nq = 2 * n + 3
    chol, y, jac, rd, s_chol, bias, rhs = work[:7]
    accel, lam = work[10], work[11]
    for j in range(2):                          # Mbar^-1 f in accel[:, 0]
        for i in range(n):
            accel[j * n + i, 0] = bias[j * n + i] + tau[j * n + i]
        _cholesky_solve(chol[j], accel[j * n:(j + 1) * n, :1])
    accel[2 * n, 0] = bias[2 * n] / arrays.object_mass
    accel[2 * n + 1, 0] = bias[2 * n + 1] / arrays.object_mass
    accel[2 * n + 2, 0] = bias[2 * n + 2] / arrays.object_inertia
    _constraint_velocity(jac, rd, accel[:, 0], n, lam[:, 0])
    for i in range(6):                          # S lambda = A Mbar^-1 f - b
        lam[i, 0] -= rhs[i]
    _cholesky_solve(s_chol, lam[:, :1])
    for i in range(6):
        lam[i, 1] = -lam[i, 0]                  # a = Mbar^-1 (f - A^T lambda)
    _mbar_inv_at(arrays, y, rd, lam[:, 1:], n, accel[:, :1])
    xdot[:nq] = x[nq:]
    xdot[nq:] = accel[:, 0]
    return xdot


@njit(cache=True)
def _derivative_into(arrays, x, tau, work, xdot):
    """:func:`_solve_into` after the chain of state x."""
    _chain(arrays, x, work)
    return _solve_into(arrays, x, tau, work, xdot)


@njit(cache=True)
def derivative(arrays, x, tau):
    """State derivative and tip wrenches lambda (2, 3) at state x under torque tau:
    the saddle-point system of the module docstring solved by blocks (its Schur
    complement on the constraints, S lambda = A Mbar^-1 f - b)."""
    work = workspace(arrays.lengths.shape[1])
    xdot = _derivative_into(arrays, x, tau, work, np.empty(x.size))
    return xdot, work[11][:, 0].copy().reshape(2, 3)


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
def _project_with(arrays, x, work):
    n = arrays.lengths.shape[1]
    nq = 2 * n + 3
    _chain(arrays, x, work)
    y, jac, rd, s_chol = work[1], work[2], work[3], work[4]
    rhs, step = work[11], work[10]
    rhs[:, 0] = -constraint_residual(arrays, x)
    _constraint_velocity(jac, rd, x[nq:], n, rhs[:, 1])
    rhs[:, 1] = -rhs[:, 1]
    step[:, :] = 0.0
    _mbar_inv_at(arrays, y, rd, _cholesky_solve(s_chol, rhs), n, step)
    out = x.copy()
    out[:nq] += step[:, 0]
    out[nq:] += step[:, 1]
    return out


@njit(cache=True)
def project(arrays, x):
    """Project the state back onto the constraint manifold in the metric of Mbar.

    One Gauss-Newton step for the positions, A dx = -Phi, and the velocity correction
    A dv = -A v, both the smallest change in the kinetic-energy metric,
    d = Mbar^-1 A^T S^-1 c, from one factorisation at x (after an RK4 step |Phi| is
    ~1e-13, so the Jacobian's change over dx is far below rounding).
    """
    return _project_with(arrays, x, workspace(arrays.lengths.shape[1]))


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
def friction_torque(qd, viscous, coulomb, slip_velocity):
    """tau_f = -b qd - c tanh(qd / v_s) per joint: viscous and smoothed Coulomb joint
    friction (the robustness studies' simulated arms, :mod:`coop_bringup.study_sensors`)."""
    return -viscous * qd - coulomb * np.tanh(qd / slip_velocity)


@njit(cache=True)
def _rk4(arrays, x, tau, dt, viscous, coulomb, slip_velocity, friction, work, chained):
    """RK4 with the torque held (plus, if ``friction``, the joint friction of each
    stage's velocities), then the projection; ``chained``: ``work`` already holds the
    chain of x (:func:`wrenches_into`), which the first stage then reuses."""
    nq = x.size // 2
    nj = tau.size
    k = np.empty((4, x.size))
    stage = x.copy()
    for i in range(4):
        if i > 0:
            stage = x + (0.5 * dt if i < 3 else dt) * k[i - 1]
        force = tau + friction_torque(stage[nq:nq + nj], viscous, coulomb, slip_velocity) \
            if friction else tau
        if i > 0 or not chained:
            _chain(arrays, stage, work)
        _solve_into(arrays, stage, force, work, k[i])
    return _project_with(arrays, x + (dt / 6.0) * (k[0] + 2.0 * k[1] + 2.0 * k[2] + k[3]), work)


@njit(cache=True)
def wrenches_into(arrays, x, tau, work):
    """The tip wrenches lambda (2, 3) at state x under torque tau (:func:`derivative`),
    leaving the chain of x in ``work`` for :func:`step_from`."""
    _chain(arrays, x, work)
    _solve_into(arrays, x, tau, work, np.empty(x.size))
    return work[11][:, 0].copy().reshape(2, 3)


@njit(cache=True)
def step_from(arrays, x, tau, dt, viscous, coulomb, slip_velocity, friction, work):
    """:func:`rk4_step` (``friction`` False) or :func:`friction_rk4_step` (True) from
    the state x whose chain :func:`wrenches_into` left in ``work``: the same step, one
    chain evaluation fewer."""
    return _rk4(arrays, x, tau, dt, viscous, coulomb, slip_velocity, friction, work, True)


@njit(cache=True)
def rk4_step(arrays, x, tau, dt):
    """One classical Runge-Kutta step of length dt with the torque held, then projection."""
    return _rk4(arrays, x, tau, dt, tau, tau, 1.0, False, workspace(arrays.lengths.shape[1]),
                False)


@njit(cache=True)
def friction_rk4_step(arrays, x, tau, dt, viscous, coulomb, slip_velocity):
    """:func:`rk4_step` with the joint friction (:func:`friction_torque`) of each stage's
    velocities added to the held torque."""
    return _rk4(arrays, x, tau, dt, viscous, coulomb, slip_velocity, True,
                workspace(arrays.lengths.shape[1]), False)


@njit(cache=True)
def checked_rk4_step(arrays, x, tau, dt, max_speed, max_violation):
    """:func:`rk4_step` and the :func:`divergence` of its result, in one call:
    (new state, code, index, value)."""
    x1 = rk4_step(arrays, x, tau, dt)
    code, index, value = divergence(arrays, x1, max_speed, max_violation)
    return x1, code, index, value


@njit(cache=True)
def energy(arrays, x):
    """Total energy: kinetic (arms + object) plus gravitational potential."""
    n = arrays.lengths.shape[1]
    nq = 2 * n + 3
    v = x[nq:]
    total = 0.5 * (arrays.object_mass * (v[2 * n] ** 2 + v[2 * n + 1] ** 2)
                   + arrays.object_inertia * v[2 * n + 2] ** 2)
    total += arrays.object_mass * arrays.gravity * x[2 * n + 1]
    for j in range(2):
        qj = x[j * n:(j + 1) * n]
        vj = v[j * n:(j + 1) * n]
        m_j = arm_dynamics(arrays.lengths[j], arrays.com[j], arrays.mass[j], arrays.inertia[j],
                           0.0, qj, vj)[0]
        total += 0.5 * (vj @ (m_j @ vj))
        total += potential_energy(arrays.bases[j], arrays.lengths[j], arrays.com[j],
                                  arrays.mass[j], arrays.gravity, qj)
    return total
