"""The two-arm cooperative system holding a disk: the model the simulator (with
the true radius), the inverse kinematics and the controllers (with the nominal
radius) all share.  Stacked vectors follow the paper: q = [q_1; q_2] (8)-(9).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from . import kernels
from .kernels import KernelArrays
from .kinetostatics import absolute_relative, rotate
from .parameters import CaseStudyParameters
from .planar_arm import PlanarArm
from .joints import JOINT_NAMES

__all__ = ["CooperativeModel", "JOINT_NAMES", "ELBOW_SIGNS"]

#: Joint names used on every topic (docs/architecture.md).
#: Elbow branch of each arm in the case study: sign of q_2 (docs/theory.md §13).
ELBOW_SIGNS = (-1.0, 1.0)


@dataclass(frozen=True, eq=False)
class CooperativeModel:
    """Two planar arms, one disk of mass m_o, inertia I_o and radius r, tight grasp.

    Grasp points in the object frame d_1 = (-r, 0), d_2 = (r, 0); grasp angles
    alpha = (0, pi): theta_3,j = phi_o + alpha_j (docs/theory.md §1).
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

    def kernel_arrays(self) -> KernelArrays:
        """The model as a fresh :class:`~coop_model.kernels.KernelArrays`, the one
        packing every compiled kernel takes (both arms must have n joints)."""
        arms = self.arms
        if arms[0].dof != arms[1].dof:
            raise ValueError("the compiled kernels take two arms with the same number of joints")
        return KernelArrays(
            bases=np.array([a.base for a in arms]),
            lengths=np.array([a.lengths for a in arms]),
            com=np.array([a.com for a in arms]),
            mass=np.array([a.mass for a in arms]),
            inertia=np.array([a.inertia for a in arms]),
            grasp_points=np.array(self.grasp_points, dtype=float),
            grasp_angles=np.array(self.grasp_angles, dtype=float),
            object_mass=float(self.object_mass),
            object_inertia=float(self.object_inertia),
            gravity=float(self.gravity),
        )

    @cached_property
    def _arrays(self) -> KernelArrays:
        return self.kernel_arrays()

    def tip_poses(self, q: np.ndarray) -> np.ndarray:
        """Tip pose (x, y, theta_3) of each arm, shape (2, 3)."""
        return np.vstack([arm.forward_kinematics(qj) for arm, qj in zip(self.arms, self.split(q))])

    def object_poses(self, q: np.ndarray) -> np.ndarray:
        """Object pose x_oj seen through each arm's kinematics, shape (2, 3)."""
        return kernels.object_poses_jacobian(self._arrays, np.asarray(q, dtype=float))[0]

    def absolute_relative(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x_a, x_r) of section 4 at ``q``: the absolute pose (the object pose, yaw
        averaged on the circle) and the relative pose (zero for a rigid grasp)."""
        return absolute_relative(self.object_poses(q))

    def absolute_object_pose(self, q: np.ndarray) -> np.ndarray:
        """x_a of section 4 at ``q``: the object pose from the joints, the mean of the
        poses seen through the two arms (yaw averaged on the circle)."""
        return self.absolute_relative(q)[0]

    def arm_jacobians(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reported Jacobians (J_1^o, J_2^o) of (8)."""
        jac = self.jacobian(q)
        n1 = self.arms[0].dof
        return jac[:3, :n1].copy(), jac[3:, n1:].copy()

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """J(q) = blockdiag(J_1^o, J_2^o) of (8): v = J qd."""
        return kernels.object_poses_jacobian(self._arrays, np.asarray(q, dtype=float))[1]

    def jacobian_dot_qd(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Jdot qd for J of (8) (:func:`coop_model.kernels.jacobian_dot_qd`)."""
        return kernels.jacobian_dot_qd(self._arrays, np.asarray(q, dtype=float),
                                       np.asarray(qd, dtype=float))

    def arm_gravity(self, q: np.ndarray) -> np.ndarray:
        """Stacked g(q) of (9)."""
        return kernels.arm_gravity(self._arrays, np.asarray(q, dtype=float))

    def gravity_compensation(self, q: np.ndarray) -> np.ndarray:
        """tau_g = g(q) + J^T(q) W^+ g_o (section 3): the arms' weight plus half the
        object's weight carried by each arm."""
        return kernels.gravity_compensation(self._arrays, np.asarray(q, dtype=float))

    def grasp_tip_poses(self, object_pose: np.ndarray) -> np.ndarray:
        """Tip poses that grasp the object at ``object_pose`` = (x, y, phi), shape (2, 3)."""
        object_pose = np.asarray(object_pose, dtype=float)
        phi = float(object_pose[2])
        return np.vstack([np.concatenate([object_pose[:2] + rotate(phi, d), [object_pose[2] + a]])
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
