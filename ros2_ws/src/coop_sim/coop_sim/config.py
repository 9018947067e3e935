"""The simulator node's parameters, validated (ROS-free): the ``coop_sim`` section of
:mod:`coop_model.schema` over the shared one, and the plant they describe."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from coop_model import schema
from coop_model.cooperative import CooperativeModel
from coop_model.parameters import CaseStudyParameters, ParameterError

from .actuation import Actuation, Plant
from .simulator import ClosedChainSimulator

__all__ = ["SimConfig"]



@dataclass(frozen=True, eq=False)
class SimConfig:
    """The simulator node's validated parameters."""

    shared: CaseStudyParameters
    true_radius: float
    mode: str
    duration: float
    autostart: bool
    wait_for_controller: bool
    #: "joint_state" (effort_commands) or "group" (ros2_control's Float64MultiArray)
    command_interface: str
    group_command_topic: str
    joints: tuple[str, ...]
    exit_on_finish: bool
    command_timeout: float
    hold_timeout: float
    brake_damping: np.ndarray
    effort_limit: np.ndarray
    marker_period: float
    diagnostics_period: float

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> "SimConfig":
        """Validated against :mod:`coop_model.schema` (section ``coop_sim``)."""
        shared = CaseStudyParameters.for_graph(values)
        own = schema.validate("coop_sim", values, complete=False)
        for parameter in schema.NODES["coop_sim"]:
            if parameter.name not in own:
                raise ParameterError(f"parameter '{parameter.name}' is missing")
        group = schema.validate("/**", values, complete=False)
        topic, joints = group.get("group_command_topic", ""), group.get("joints", schema.JOINT_NAMES)
        if own["command_interface"] == "group":
            if own["mode"] != "real_time":
                raise ParameterError("parameter 'command_interface' group needs mode real_time: a "
                                     "Float64MultiArray carries no stamp to answer a lock-step "
                                     "state with (use joint_state, or set mode:=real_time)")
            if not topic.strip():
                raise ParameterError("parameter 'command_interface' group needs "
                                     "'group_command_topic', e.g. /effort_controller/commands")
        return cls(shared=shared, true_radius=own["true_radius"], mode=own["mode"],
                   duration=own["duration"], autostart=own["autostart"],
                   wait_for_controller=own["wait_for_controller"],
                   command_interface=own["command_interface"], group_command_topic=topic,
                   joints=tuple(joints), exit_on_finish=own["exit_on_finish"],
                   command_timeout=own["command_timeout"], hold_timeout=own["hold_timeout"],
                   brake_damping=np.array(own["brake_damping"]),
                   effort_limit=np.array(own["effort_limit"]),
                   marker_period=own["marker_period"], diagnostics_period=own["diagnostics_period"])

    def plant(self) -> Plant:
        """The true object (``true_radius``) at rest on its grasp points, stepped through
        the actuation of these parameters; its kernels compiled on a scratch copy (a
        compile inside the lock-step loop would look like a missing command)."""
        model = CooperativeModel.from_parameters(self.shared, radius=self.true_radius)
        pose, period = self.shared.initial_object_pose, self.shared.control_period
        try:
            simulator = ClosedChainSimulator.assembled(model, pose)
        except ValueError as exc:
            raise ParameterError(f"parameter 'initial.object_pose' with 'true_radius' "
                                 f"{self.true_radius}: {exc}") from None
        scratch = ClosedChainSimulator.assembled(model, pose)
        scratch.step(np.zeros(model.n_joints), period)
        scratch.outputs
        return Plant(simulator, Actuation(self.hold_timeout, self.brake_damping, self.effort_limit),
                     period, self.duration)
