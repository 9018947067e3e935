"""ros2_control's group command interface (ROS-free): a JointGroupEffortController
takes ``std_msgs/Float64MultiArray`` on ``/<controller_name>/commands``, one effort
per entry of its ``joints`` parameter, in that order, with no stamp.

:class:`GroupOrder` maps between that order and the project's (:data:`JOINT_NAMES`,
the order of ``joint_states`` and ``effort_commands``): the controller publishes
``to_group(torque)``, the simulator applies ``from_group(data)``.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .joints import JOINT_NAMES

__all__ = ["GroupOrder"]


class GroupOrder:
    """The permutation between ``joints`` (each joint once, any order) and JOINT_NAMES."""

    def __init__(self, joints: Sequence[str]) -> None:
        if sorted(joints) != sorted(JOINT_NAMES):
            raise ValueError(f"joints must name each of {', '.join(JOINT_NAMES)} once, "
                             f"got {list(joints)!r}")
        self.joints = tuple(joints)
        #: group entry i is the project's joint index[i]
        self.index = np.array([JOINT_NAMES.index(name) for name in joints])

    def to_group(self, torque: np.ndarray) -> list[float]:
        """The project's torque vector as the group's data, in ``joints`` order."""
        return [float(v) for v in np.asarray(torque)[self.index]]

    def from_group(self, data: np.ndarray) -> np.ndarray:
        """The group's data (``joints`` order) as the project's torque vector."""
        torque = np.empty(len(JOINT_NAMES))
        torque[self.index] = data
        return torque
