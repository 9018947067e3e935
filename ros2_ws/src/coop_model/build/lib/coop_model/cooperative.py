"""The two-arm cooperative system holding a disk: the model the simulator (with
the true radius), the inverse kinematics and the controllers (with the nominal
radius) all share.  Stacked vectors follow the paper: q = [q_1; q_2] (8)-(9).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .kinetostatics import (grasp_matrix_pinv, object_pose_through_arm, reported_jacobian,
                            rotation)
from .parameters import CaseStudyParameters
from .planar_arm import PlanarArm

__all__ = ["CooperativeModel", "JOINT_NAMES", "ELBOW_SIGNS"]

#: Joint names used on every topic (architecture.md).
JOINT_NAMES = tuple(f"arm{j}_joint{k}" for j in (1, 2) for k in (1, 2, 3))
#: Elbow branch of each arm in the case study: sign of q_2 (case-study.md section 5).
ELBOW_SIGNS = (-1.0, 1.0)


@dataclass(frozen=True, eq=False)
class CooperativeModel:
    """Two planar arms, one disk of mass m_o, inertia I_o and radius r, tight grasp.

    Grasp points in the object frame d_1 = (-r, 0), d_2 = (r, 0); grasp angles
    alpha = (0, pi): theta_3,j = phi_o + alpha_j (case-study.md section 1).
    """

    arms: tuple[PlanarArm, PlanarArm]
    object_mass: float
    object_inertia: float
    radius: float
    gravity: float
    grasp_points: np.ndarray = field(init=False)
    grasp_angles: tuple[float, float] = field(init=False)

    @classmethod
    def from_parameters(cls, params: CaseStudyParameters,
                        radius: float | None = None) -> "CooperativeModel":
        """The model of ``params``, with the nominal radius unless ``radius`` is given."""
        arm = params.arm
        arms = tuple(PlanarArm(base, arm.link_lengths, arm.link_com, arm.link_mass,
                               arm.link_inertia, params.gravity) for base in params.bases)
        return cls(arms, params.object.mass, params.object.inertia,
                   params.object.radius if radius is None else float(radius), params.gravity)

    def __post_init__(self) -> None:
        if self.radius <= 0.0 or not np.isfinite(self.radius):
            raise ValueError(f"object radius must be positive and finite, got {self.radius!r}")
        points = np.array([[-self.radius, 0.0], [self.radius, 0.0]])
        points.setflags(write=False)
        object.__setattr__(self, "grasp_points", points)
        object.__setattr__(self, "grasp_angles", (0.0, float(np.pi)))


    @property
    def arm_dof(self) -> int:
        """Joints per arm."""
        return self.arms[0].dof

    @property
    def n_joints(self) -> int:
        """Joints of the whole system (length of the stacked q)."""
        return self.arms[0].dof + self.arms[1].dof

    def split(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q_1, q_2) of a stacked joint vector."""
        q = np.asarray(q, dtype=float)
        n1 = self.arms[0].dof
        return q[:n1], q[n1:]

    @property
    def object_inertia_matrix(self) -> np.ndarray:
        """M_o = diag(m_o, m_o, I_o) of (1)."""
        return np.diag([self.object_mass, self.object_mass, self.object_inertia])

    def object_gravity(self) -> np.ndarray:
        """g_o = (0, m_o g0, 0) of (1)."""
        return np.array([0.0, self.object_mass * self.gravity, 0.0])

    def tip_poses(self, q: np.ndarray) -> np.ndarray:
        """Tip pose (x, y, theta_3) of each arm, shape (2, 3)."""
        return np.vstack([arm.forward_kinematics(qj) for arm, qj in zip(self.arms, self.split(q))])

    def object_poses(self, q: np.ndarray) -> np.ndarray:
        """Object pose x_oj seen through each arm's kinematics, shape (2, 3)."""
        return np.vstack([
            object_pose_through_arm(arm.forward_kinematics(qj), d, a)
            for arm, qj, d, a in zip(self.arms, self.split(q), self.grasp_points, self.grasp_angles)
        ])

    def arm_jacobians(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reported Jacobians (J_1^o, J_2^o) of (8)."""
        return tuple(
            reported_jacobian(arm.jacobian(qj), arm.forward_kinematics(qj), d, a)
            for arm, qj, d, a in zip(self.arms, self.split(q), self.grasp_points, self.grasp_angles))

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """J(q) = blockdiag(J_1^o, J_2^o) of (8): v = J qd."""
        j1, j2 = self.arm_jacobians(q)
        out = np.zeros((6, self.n_joints))
        out[:3, : j1.shape[1]] = j1
        out[3:, j1.shape[1]:] = j2
        return out

    def jacobian_dot_qd(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Jdot qd for J of (8): the reported accelerations at zero joint acceleration.

        With s_j = p_oj - p_tip,j and omega_j the end-effector rate,
        d/dt(T_j J_j) qd_j = J_j' qd_j - omega_j^2 (s_j, 0).
        """
        out = np.empty(6)
        for j, (arm, qj, qdj) in enumerate(zip(self.arms, self.split(q), self.split(qd))):
            tip = arm.forward_kinematics(qj)
            offset = object_pose_through_arm(tip, self.grasp_points[j], self.grasp_angles[j])[:2] - tip[:2]
            omega = float(np.sum(qdj))
            acc = arm.jdot_qd(qj, qdj)
            acc[:2] -= omega * omega * offset
            out[3 * j: 3 * j + 3] = acc
        return out

    def arm_gravity(self, q: np.ndarray) -> np.ndarray:
        """Stacked g(q) of (9)."""
        return np.concatenate([arm.gravity_torque(qj) for arm, qj in zip(self.arms, self.split(q))])

    def gravity_compensation(self, q: np.ndarray) -> np.ndarray:
        """tau_g = g(q) + J^T(q) W^+ g_o (section 3): the arms' weight plus half the
        object's weight carried by each arm."""
        return self.arm_gravity(q) + self.jacobian(q).T @ (grasp_matrix_pinv() @ self.object_gravity())

    def grasp_tip_poses(self, object_pose: np.ndarray) -> np.ndarray:
        """Tip poses that grasp the object at ``object_pose`` = (x, y, phi), shape (2, 3)."""
        object_pose = np.asarray(object_pose, dtype=float)
        rot = rotation(float(object_pose[2]))
        return np.vstack([np.concatenate([object_pose[:2] + rot @ d, [object_pose[2] + a]])
                          for d, a in zip(self.grasp_points, self.grasp_angles)])

    def assemble(self, object_pose: np.ndarray,
                 elbow_signs: tuple[float, float] = ELBOW_SIGNS) -> np.ndarray:
        """Stacked q that puts each tip on its grasp point of the object at
        ``object_pose`` (analytic IK per arm on the given elbow branches, section 5).
        Raises ValueError naming the arm when a grasp point is out of reach."""
        parts = []
        for j, (arm, tip, sign) in enumerate(zip(self.arms, self.grasp_tip_poses(object_pose),
                                                 elbow_signs), start=1):
            try:
                parts.append(arm.inverse_kinematics(tip, sign))
            except ValueError as exc:
                raise ValueError(f"arm {j}: {exc}") from None
        return np.concatenate(parts)
