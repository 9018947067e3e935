"""What the controller does with bad input on its topics: a malformed reference is
rejected and the one it had is kept; malformed or non-finite joint states are counted
once and never answered."""
from __future__ import annotations

import math

import numpy as np
import pytest
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from coop_control.controller_node import ControllerNode
from coop_model import cdr
from coop_model.cooperative import JOINT_NAMES

Q0 = [0.3, 0.8, 0.6, -0.3, -0.8, -0.6]


def reference(offsets_ns) -> JointTrajectory:
    msg = JointTrajectory(joint_names=list(JOINT_NAMES))
    for offset in offsets_ns:
        point = JointTrajectoryPoint(positions=Q0, velocities=[0.0] * 6, accelerations=[0.0] * 6)
        point.time_from_start.sec, point.time_from_start.nanosec = divmod(offset, 1_000_000_000)
        msg.points.append(point)
    return msg


@pytest.fixture
def controller(context):
    node = ControllerNode(context=context)
    node._on_reference(reference([0, 1_000_000, 2_000_000]))
    yield node
    node.destroy_node()


@pytest.mark.parametrize("offsets", [[0, 0, 0], [0, 2_000_000, 1_000_000], [0, 1_000_000, 3_000_000]])
def test_reference_not_evenly_spaced_in_increasing_time_is_rejected_and_the_old_one_kept(controller, offsets):
    kept = controller.core.reference
    controller._on_reference(reference(offsets))
    assert controller.core.reference is kept


def test_reference_time_counts_from_its_first_point(context):
    node = ControllerNode(context=context)
    try:
        node._on_reference(reference([5_000_000, 6_000_000]))
        assert node.core.reference.t0_ns == 5_000_000
    finally:
        node.destroy_node()


@pytest.mark.parametrize("position", [[math.nan] + Q0[1:], Q0[:5]])
def test_bad_joint_state_is_counted_once_and_not_answered(controller, position):
    data = cdr.JointStateCodec(JOINT_NAMES).encode(1_000_000, position, np.zeros(6), np.zeros(6))
    controller._on_state(data)
    controller._on_reference(reference([0, 1_000_000, 2_000_000]))   # a later trigger to answer
    assert controller.rejected_states == 1
    assert controller.commands == 0


@pytest.mark.parametrize("data", [b"", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + b"\xff" * 40])
def test_undecodable_joint_state_is_counted_and_not_answered(controller, data):
    controller._on_state(data)
    assert controller.rejected_states == 1 and controller.commands == 0
