"""Cooperative kineto-statics of two arms grasping one object (paper section 2).

Wrenches and velocities are planar triples (x, y, angular).  Everything "reported
to the object frame origin" is expressed in world axes at the object centre.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .angles import wrap_angle

__all__ = [
    "grasp_matrix",
    "grasp_matrix_pinv",
    "internal_basis",
    "rotation",
    "rotate",
    "twist_transfer",
    "object_pose_through_arm",
    "reported_jacobian",
    "reported_wrench",
    "internal_wrench",
    "absolute_relative",
]

_I3 = np.eye(3)


def grasp_matrix() -> np.ndarray:
    """W = [I_3 I_3] of (2): h_o = W h, mapping the reported wrenches to the object."""
    return np.hstack([_I3, _I3])


def grasp_matrix_pinv() -> np.ndarray:
    """W^+ = 1/2 [I_3; I_3], the pseudo-inverse of W (3)."""
    return 0.5 * np.vstack([_I3, _I3])


def internal_basis() -> np.ndarray:
    """V = [I_3; -I_3] of (4), spanning the null space of W."""
    return np.vstack([_I3, -_I3])


@njit(cache=True)
def rotation(angle: float) -> np.ndarray:
    """Planar rotation matrix R(angle)."""
    c = np.cos(angle)
    s = np.sin(angle)
    out = np.empty((2, 2))
    out[0, 0] = c
    out[0, 1] = -s
    out[1, 0] = s
    out[1, 1] = c
    return out


@njit(cache=True)
def rotate(angle: float, v: np.ndarray) -> np.ndarray:
    """R(angle) v for a planar vector v."""
    c = np.cos(angle)
    s = np.sin(angle)
    out = np.empty(2)
    out[0] = c * v[0] - s * v[1]
    out[1] = s * v[0] + c * v[1]
    return out


@njit(cache=True)
def twist_transfer(offset: np.ndarray) -> np.ndarray:
    """Matrix taking a planar twist at point A to the twist at point A + offset.

    [[1, 0, -offset_y], [0, 1, offset_x], [0, 0, 1]].  With offset = p_tip - p_o it is
    the G_j of docs/theory.md §3 (object velocity to tip velocity); its
    transpose reports a tip wrench to the object centre.  With offset = p_oj - p_tip
    it is the T_j that turns a tip Jacobian into the reported Jacobian J_j^o (8).
    """
    out = np.eye(3)
    out[0, 2] = -offset[1]
    out[1, 2] = offset[0]
    return out


@njit(cache=True)
def object_pose_through_arm(tip_pose: np.ndarray, grasp_point: np.ndarray,
                            grasp_angle: float) -> np.ndarray:
    """Object pose x_oj seen through arm j's kinematics (docs/theory.md §3).

    p_oj = p_tip - R(theta_3 - alpha_j) d_j,  phi_oj = theta_3 - alpha_j, with d_j
    the grasp point in the object frame and alpha_j the grasp angle.
    """
    phi = tip_pose[2] - grasp_angle
    rd = rotate(phi, grasp_point)
    out = np.empty(3)
    out[0] = tip_pose[0] - rd[0]
    out[1] = tip_pose[1] - rd[1]
    out[2] = phi
    return out


@njit(cache=True)
def reported_jacobian(tip_jac: np.ndarray, tip_pose: np.ndarray, grasp_point: np.ndarray,
                      grasp_angle: float) -> np.ndarray:
    """J_j^o = T_j J_j of (8): joint velocities to the velocity of the object frame
    origin as if rigidly attached to end effector j."""
    object_pose = object_pose_through_arm(tip_pose, grasp_point, grasp_angle)
    ox = object_pose[0] - tip_pose[0]
    oy = object_pose[1] - tip_pose[1]
    out = np.empty_like(tip_jac)       # twist_transfer(o) @ tip_jac, written out
    for i in range(tip_jac.shape[1]):
        out[0, i] = tip_jac[0, i] - oy * tip_jac[2, i]
        out[1, i] = tip_jac[1, i] + ox * tip_jac[2, i]
        out[2, i] = tip_jac[2, i]
    return out


@njit(cache=True)
def reported_wrench(tip_wrench: np.ndarray, tip_offset: np.ndarray) -> np.ndarray:
    """h_j = G_j^T lambda_j: the tip wrench reported to the object centre.

    ``tip_offset`` is p_tip - p_o; the moment picks up (p_tip - p_o) x f.
    """
    out = tip_wrench.copy()            # twist_transfer(offset).T @ tip_wrench, written out
    out[2] = tip_wrench[2] - tip_offset[1] * tip_wrench[0] + tip_offset[0] * tip_wrench[1]
    return out


def internal_wrench(h1: np.ndarray, h2: np.ndarray) -> np.ndarray:
    """h_i of (3) with V of (4): h_i = (h_1 - h_2) / 2 (the squeeze on the object)."""
    return 0.5 * (np.asarray(h1, dtype=float) - np.asarray(h2, dtype=float))


@njit(cache=True)
def absolute_relative(object_poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x_a, x_r) of section 4 from the object poses x_o1, x_o2 seen through the two
    arms (the rows of ``object_poses``): x_r = x_o1 - x_o2 and
    x_a = x_o2 + x_r / 2 = (x_o1 + x_o2) / 2, the yaws wrapped (so x_a's yaw is the
    mean on the circle)."""
    x_r = object_poses[0] - object_poses[1]
    x_r[2] = wrap_angle(x_r[2])
    x_a = object_poses[1] + 0.5 * x_r
    x_a[2] = wrap_angle(x_a[2])
    return x_a, x_r
