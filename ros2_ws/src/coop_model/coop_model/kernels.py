"""The two-arm model as flat arrays, and the compiled kernels of the stacked
quantities of (8)-(9) over them.

:meth:`CooperativeModel.kernel_arrays` packs a model into one :class:`KernelArrays`;
the model's own methods, the CLIK, the control laws and the closed-chain simulator
all pass that tuple to numba-compiled code.  Both arms have n joints; stacked
vectors follow the paper, q = [q_1; q_2].
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from .kinetostatics import object_pose_through_arm, reported_jacobian
from .planar_arm import arm_dynamics, forward_kinematics, tip_jacobian, tip_jdot_qd

__all__ = ["KernelArrays", "object_poses_jacobian", "arm_gravity", "jacobian_gravity",
           "jacobian_dot_qd", "half_object_weight", "gravity_compensation", "mat_vec", "mat_t_vec"]


class KernelArrays(NamedTuple):
    """The parameters of a two-arm model as float arrays, for compiled kernels."""

    bases: np.ndarray           # (2, 2)
    lengths: np.ndarray         # (2, n) link lengths L_k
    com: np.ndarray             # (2, n) joint to centre of mass lc_k
    mass: np.ndarray            # (2, n)
    inertia: np.ndarray         # (2, n) about the centres of mass
    grasp_points: np.ndarray    # (2, 2) d_j in the object frame
    grasp_angles: np.ndarray    # (2,) alpha_j
    object_mass: float
    object_inertia: float
    gravity: float


@njit(cache=True)
def object_poses_jacobian(arrays, q):
    """The object poses x_oj seen through each arm (2, 3) and J(q) =
    blockdiag(J_1^o, J_2^o) of (8) (6 x 2n)."""
    n = arrays.lengths.shape[1]
    poses = np.empty((2, 3))
    jac = np.zeros((6, 2 * n))
    for j in range(2):
        qj = q[j * n:(j + 1) * n]
        tip = forward_kinematics(arrays.bases[j], arrays.lengths[j], qj)
        poses[j] = object_pose_through_arm(tip, arrays.grasp_points[j], arrays.grasp_angles[j])
        jac[3 * j:3 * j + 3, j * n:(j + 1) * n] = reported_jacobian(
            tip_jacobian(arrays.lengths[j], qj), tip, arrays.grasp_points[j], arrays.grasp_angles[j])
    return poses, jac


@njit(cache=True)
def arm_gravity(arrays, q):
    """The stacked gravity torques g(q) of (9)."""
    n = arrays.lengths.shape[1]
    out = np.empty(2 * n)
    zeros = np.zeros(n)
    for j in range(2):
        out[j * n:(j + 1) * n] = arm_dynamics(arrays.lengths[j], arrays.com[j], arrays.mass[j],
                                              zeros, arrays.gravity, q[j * n:(j + 1) * n], zeros)[2]
    return out


@njit(cache=True)
def jacobian_gravity(arrays, q):
    """J(q) of (8) and g(q) of (9) in one call."""
    return object_poses_jacobian(arrays, q)[1], arm_gravity(arrays, q)


@njit(cache=True)
def mat_vec(mat, vec):
    """mat vec, summed in index order (the same rounding wherever it is called)."""
    out = np.zeros(mat.shape[0])
    for i in range(mat.shape[0]):
        acc = 0.0
        for k in range(mat.shape[1]):
            acc += mat[i, k] * vec[k]
        out[i] = acc
    return out


@njit(cache=True)
def mat_t_vec(mat, vec):
    """mat^T vec, summed in index order."""
    return mat_vec(mat.T, vec)


@njit(cache=True)
def half_object_weight(arrays):
    """W^+ g_o of (3) with g_o = (0, m_o g0, 0) of (1): half the object weight at each
    arm's reported point (6,)."""
    w = 0.5 * (arrays.object_mass * arrays.gravity)
    return np.array([0.0, w, 0.0, 0.0, w, 0.0])


@njit(cache=True)
def gravity_compensation(arrays, q):
    """tau_g = g(q) + J^T(q) W^+ g_o (section 3): the arms' weight plus half the
    object's weight carried by each arm."""
    return arm_gravity(arrays, q) + mat_t_vec(object_poses_jacobian(arrays, q)[1],
                                             half_object_weight(arrays))


@njit(cache=True)
def jacobian_dot_qd(arrays, q, qd):
    """Jdot qd for J of (8): the reported accelerations at zero joint acceleration.

    With s_j = p_oj - p_tip,j and omega_j the end-effector rate,
    d/dt(T_j J_j) qd_j = J_j' qd_j - omega_j^2 (s_j, 0).
    """
    n = arrays.lengths.shape[1]
    out = np.empty(6)
    for j in range(2):
        qj = q[j * n:(j + 1) * n]
        qdj = qd[j * n:(j + 1) * n]
        tip = forward_kinematics(arrays.bases[j], arrays.lengths[j], qj)
        pose = object_pose_through_arm(tip, arrays.grasp_points[j], arrays.grasp_angles[j])
        offset = pose[:2] - tip[:2]
        omega = np.sum(qdj)
        acc = tip_jdot_qd(arrays.lengths[j], qj, qdj)
        acc[0] -= omega * omega * offset[0]
        acc[1] -= omega * omega * offset[1]
        out[3 * j:3 * j + 3] = acc
    return out
