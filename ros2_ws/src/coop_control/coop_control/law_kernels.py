"""The built-in laws' arithmetic as compiled kernels: what :mod:`coop_control.laws`,
:mod:`coop_control.force_law` and the compiled closed loop
(:mod:`coop_bringup.fused_loop`) all call, so the controller node, the ROS-free loop
and the studies compute every torque with the same operations in the same order.

``arrays`` is the :class:`~coop_model.kernels.KernelArrays` of the model the
controller believes; ``wpinv_go`` is W^+ g_o
(:func:`~coop_model.kernels.half_object_weight`).  W^+ = 1/2 [I_3; I_3] of (3) is
fixed by the grasp, so its products are written out.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from coop_model.kernels import arm_gravity, mat_t_vec, mat_vec, object_poses_jacobian
from coop_model.kinetostatics import (absolute_relative, object_pose_through_arm,
                                      reported_wrench, rotate)
from coop_model.planar_arm import forward_kinematics, tip_jacobian

__all__ = ["common_terms", "object_space_error", "stiffness_torque", "joint_space_torque",
           "object_space_torque", "estimate_object", "measured_internal_wrench",
           "internal_torque", "object_space_force_torque"]


@njit(cache=True)
def common_terms(kd, qd, qd_d, jac, grav, wpinv_go):
    """-K_D qd + K_D qd_d + g(q) + J^T(q) W^+ g_o (docs/theory.md §7)."""
    return kd * (qd_d - qd) + grav + mat_t_vec(jac, wpinv_go)


@njit(cache=True)
def object_space_error(jac, q, q_d):
    """r = W^+T J(q) (q_d - q) of (14)."""
    jerr = mat_vec(jac, q_d - q)
    r = np.empty(3)
    for a in range(3):
        r[a] = 0.5 * jerr[a] + 0.5 * jerr[3 + a]
    return r


@njit(cache=True)
def stiffness_torque(jac, k_object, r):
    """J^T(q) W^+ K r, the stiffness term of (15)."""
    kr = np.empty(6)
    for a in range(3):
        kr[a] = (0.5 * k_object[a]) * r[a]
        kr[3 + a] = kr[a]
    return mat_t_vec(jac, kr)


@njit(cache=True)
def joint_space_torque(arrays, q, qd, q_d, qd_d, kp, kd, wpinv_go):
    """tau of (10): K_p (q_d - q) plus the common terms."""
    jac = object_poses_jacobian(arrays, q)[1]
    return kp * (q_d - q) + common_terms(kd, qd, qd_d, jac, arm_gravity(arrays, q), wpinv_go)


@njit(cache=True)
def object_space_torque(arrays, q, qd, q_d, qd_d, kd, k_object, wpinv_go):
    """(tau, r) of (14)-(15)."""
    jac = object_poses_jacobian(arrays, q)[1]
    r = object_space_error(jac, q, q_d)
    return (stiffness_torque(jac, k_object, r)
            + common_terms(kd, qd, qd_d, jac, arm_gravity(arrays, q), wpinv_go)), r


@njit(cache=True)
def estimate_object(arrays, q):
    """(tips (2, 3), x_a (3,)): the tip poses and the absolute object pose of section 4
    from the joints."""
    n = arrays.lengths.shape[1]
    tips = np.empty((2, 3))
    poses = np.empty((2, 3))
    for j in range(2):
        tips[j] = forward_kinematics(arrays.bases[j], arrays.lengths[j], q[j * n:(j + 1) * n])
        poses[j] = object_pose_through_arm(tips[j], arrays.grasp_points[j], arrays.grasp_angles[j])
    return tips, absolute_relative(poses)[0]


@njit(cache=True)
def measured_internal_wrench(tips, centre, lam):
    """h_i = (h_1 - h_2) / 2 of the tip wrenches ``lam`` (2, 3) reported to ``centre``."""
    h1 = reported_wrench(lam[0].copy(), tips[0, :2] - centre)
    h2 = reported_wrench(lam[1].copy(), tips[1, :2] - centre)
    return 0.5 * (h1 - h2)


@njit(cache=True)
def internal_torque(arrays, q, tips, centre, command):
    """J_a^T V u: the joint torques that make the tips exert +/- u reported to
    ``centre`` (:mod:`coop_control.force_law`)."""
    n = arrays.lengths.shape[1]
    torque = np.empty(2 * n)
    for j in range(2):
        wrench = reported_wrench(command.copy() if j == 0 else -command, centre - tips[j, :2])
        torque[j * n:(j + 1) * n] = mat_t_vec(tip_jacobian(arrays.lengths[j], q[j * n:(j + 1) * n]),
                                              wrench)
    return torque


@njit(cache=True)
def object_space_force_torque(arrays, q, qd, lam, measured, q_d, qd_d, kd, k_object, kf, ki_dt,
                              limit, squeeze, control_period, wpinv_go, integral):
    """(tau, r, h_i, h_i,d) of the internal-force law (:mod:`coop_control.force_law`):
    (15) plus J_a^T V u mapped at the mid-period configuration.  ``measured``: whether
    ``lam`` is a measurement (else h_i is NaN, the integrator frozen and the
    proportional term dropped; likewise when the joints give no estimate);
    ``integral`` is updated in place."""
    jac = object_poses_jacobian(arrays, q)[1]
    r = object_space_error(jac, q, q_d)
    tips, x_a = estimate_object(arrays, q)
    desired = np.empty(3)
    desired[:2] = rotate(x_a[2], squeeze[:2].copy())          # object to world axes
    desired[2] = squeeze[2]
    h_i = measured_internal_wrench(tips, x_a[:2].copy(), lam) if measured else np.full(3, np.nan)
    error = desired - h_i
    if np.isfinite(error).all():
        integral[:] = np.minimum(np.maximum(integral + ki_dt * error, -limit), limit)
        command = desired + kf * error + integral
    else:                         # no measurement (or joints that are not numbers)
        h_i = np.full(3, np.nan)
        command = desired + integral
    q_mid = q + (0.5 * control_period) * qd
    tips_mid, x_mid = estimate_object(arrays, q_mid)
    torque = (stiffness_torque(jac, k_object, r)
              + internal_torque(arrays, q_mid, tips_mid, x_mid[:2].copy(), command)
              + common_terms(kd, qd, qd_d, jac, arm_gravity(arrays, q), wpinv_go))
    return torque, r, h_i, desired
