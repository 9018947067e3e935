"""An example third-party control law for coop_control (see README.md here).

``scaled_joint_space``: the joint-space PD of the paper (10) with its stiffness K_p
multiplied by :attr:`ScaledJointSpaceLaw.stiffness_scale` (0.5), everything else
(damping, feedforward, nominal gravity compensation) unchanged::

    tau = s K_p (q_d - q) - K_D qd + K_D qd_d + g(q) + J^T(q) W^+ g_o

A law is a :class:`coop_control.laws.ControlLaw` subclass with a ``name`` (the
registry name, equal to the entry-point name), the ``gain_names`` it reads from
:class:`coop_model.parameters.Gains` (validated by the base constructor and stored
as read-only diagonals of the same names) and a ``compute(measurement, reference)``
returning a :class:`coop_control.laws.LawOutput`.  Override ``reset()`` when the law
has internal state.
"""
from __future__ import annotations

import numpy as np
from coop_control.laws import ControlLaw, LawOutput, Measurement, Reference

__all__ = ["ScaledJointSpaceLaw"]


class ScaledJointSpaceLaw(ControlLaw):
    """Joint-space PD (10) with the stiffness scaled by ``stiffness_scale``."""

    name = "scaled_joint_space"
    gain_names = ("kp", "kd")
    stiffness_scale = 0.5

    def compute(self, measurement: Measurement, reference: Reference) -> LawOutput:
        q = np.asarray(measurement.q, dtype=float)
        jac, grav = self.jacobian_gravity(q)                 # J(q) of (8), g(q) of (9)
        torque = (self.stiffness_scale * self.kp * (np.asarray(reference.q, dtype=float) - q)
                  + self.common_terms(np.asarray(measurement.qd, dtype=float),
                                      np.asarray(reference.qd, dtype=float), jac, grav))
        return LawOutput(torque, None)
