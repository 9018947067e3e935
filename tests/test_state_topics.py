"""The simulator's state topics (coop_sim.state_topics) go out as the bytes rclpy would
write for the messages of the topic contract (docs/architecture.md, Topics), built here
field by field with rclpy and serialized by it: equal byte for byte but for the
padding (rclpy leaves it uninitialised).  Topics nobody subscribes to are not
published, and the wrenches are not computed unless a wrench topic is subscribed."""
from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from coop_model import cdr
from coop_model.cooperative import CooperativeModel, JOINT_NAMES
from coop_model.parameters import CaseStudyParameters
from coop_ros import topics
from coop_sim.simulator import ClosedChainSimulator
from coop_sim.state_topics import FRAME, SUBSCRIBER_REFRESH, StateTopics

OPTIONAL = [*topics.TIP_WRENCHES, topics.INTERNAL_WRENCH, topics.OBJECT_POSE, topics.OBJECT_TWIST,
            topics.SCENE_MARKERS]


class FakePublisher:
    def __init__(self, node: "FakeNode", msg_type, topic: str) -> None:
        self.node, self.msg_type, self.topic = node, msg_type, topic

    def get_subscription_count(self) -> int:
        return int(self.topic in self.node.subscribed)

    def publish(self, msg) -> None:       # as rclpy's Publisher.publish
        if isinstance(msg, self.msg_type):
            msg = serialize_message(msg)
        elif not isinstance(msg, bytes):
            raise TypeError(f"expected {self.msg_type} or bytes, got {type(msg)}")
        self.node.sent.append((self.topic, msg))


class FakeNode:
    def __init__(self, subscribed) -> None:
        self.subscribed, self.sent = set(subscribed), []

    def create_publisher(self, msg_type, topic, qos):
        return FakePublisher(self, msg_type, topic)


@pytest.fixture
def sim() -> ClosedChainSimulator:
    params = CaseStudyParameters.defaults()
    simulator = ClosedChainSimulator.assembled(CooperativeModel.from_parameters(params, radius=0.105),
                                               params.initial_object_pose)
    rng = np.random.default_rng(16)
    for _ in range(5):       # moving, under a load, so that every field is non-trivial
        simulator.step(rng.normal(0.0, 5.0, 6), 1e-3)
    return simulator


def _header(msg, stamp_ns: int) -> None:
    msg.header.frame_id = FRAME
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)


def _wrench(stamp_ns: int, w) -> WrenchStamped:
    msg = WrenchStamped()
    _header(msg, stamp_ns)
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.torque.z = (float(v) for v in w)
    return msg


def _expected(sim: ClosedChainSimulator, stamp_ns: int) -> dict:
    """The messages of the topic contract, filled with rclpy."""
    state, outputs = sim.state, sim.outputs
    pose = PoseStamped()
    _header(pose, stamp_ns)
    x, y, phi = state.object_pose
    pose.pose.position.x, pose.pose.position.y = float(x), float(y)
    pose.pose.orientation.z, pose.pose.orientation.w = math.sin(0.5 * phi), math.cos(0.5 * phi)
    twist = TwistStamped()
    _header(twist, stamp_ns)
    twist.twist.linear.x, twist.twist.linear.y, twist.twist.angular.z = (float(v) for v in state.object_twist)
    return {topics.TIP_WRENCHES[0]: _wrench(stamp_ns, outputs.tip_wrenches[0]),
            topics.TIP_WRENCHES[1]: _wrench(stamp_ns, outputs.tip_wrenches[1]),
            topics.INTERNAL_WRENCH: _wrench(stamp_ns, outputs.internal_wrench),
            topics.OBJECT_POSE: pose, topics.OBJECT_TWIST: twist}


def _same_but_padding(ours: bytes, rclpy_bytes: bytes, encoder: cdr.StampedEncoder) -> bool:
    return len(ours) == len(rclpy_bytes) and all(
        a == b for i, (a, b) in enumerate(zip(ours, rclpy_bytes)) if i not in encoder.padding)


def test_every_state_topic_is_what_rclpy_writes_for_the_contracts_message(sim):
    node = FakeNode(OPTIONAL)
    stamp_ns, clock_ns = 1_234_000_000, 1_235_000_000
    StateTopics(node).publish(sim, stamp_ns, clock_ns, 0, True)
    sent = dict(node.sent)
    assert [t for t, _ in node.sent] == [*topics.TIP_WRENCHES, topics.INTERNAL_WRENCH, topics.JOINT_STATES,
                                         topics.OBJECT_POSE, topics.OBJECT_TWIST, topics.CLOCK,
                                         topics.SCENE_MARKERS]
    for topic, msg in _expected(sim, stamp_ns).items():
        expected = serialize_message(msg)
        encoder = cdr.StampedEncoder(7 if isinstance(msg, PoseStamped) else 6, FRAME)
        assert _same_but_padding(sent[topic], expected, encoder), topic
        assert deserialize_message(sent[topic], type(msg)) == msg, topic
    state = deserialize_message(sent[topics.JOINT_STATES], JointState)
    assert list(state.name) == list(JOINT_NAMES)
    np.testing.assert_array_equal(state.position, sim.state.q)
    np.testing.assert_array_equal(state.effort, sim.torque)
    clock = deserialize_message(sent[topics.CLOCK], Clock).clock
    assert (clock.sec, clock.nanosec) == (1, 235_000_000)
    markers = deserialize_message(sent[topics.SCENE_MARKERS], MarkerArray).markers
    assert {m.header.stamp.nanosec for m in markers} == {234_000_000}


def test_only_the_subscribed_topics_go_out(sim):
    node = FakeNode([topics.OBJECT_POSE])
    state_topics = StateTopics(node)
    state_topics.publish(sim, 1_000_000, 1_000_000, 0, True)
    assert [t for t, _ in node.sent] == [topics.JOINT_STATES, topics.OBJECT_POSE, topics.CLOCK]
    assert "outputs" not in vars(sim)          # no wrench topic subscribed: none computed
    node.subscribed = {topics.TIP_WRENCHES[1]}
    node.sent.clear()
    state_topics.publish(sim, 2_000_000, 2_000_000, 1, False)     # counted again at step 50 only
    assert [t for t, _ in node.sent] == [topics.JOINT_STATES, topics.OBJECT_POSE, topics.CLOCK]
    node.sent.clear()
    state_topics.publish(sim, 3_000_000, 3_000_000, SUBSCRIBER_REFRESH, False)
    assert [t for t, _ in node.sent] == [topics.TIP_WRENCHES[1], topics.JOINT_STATES, topics.CLOCK]
    assert deserialize_message(node.sent[0][1], WrenchStamped) == _wrench(3_000_000, sim.outputs.tip_wrenches[1])


def test_nothing_optional_goes_out_without_subscribers(sim):
    node = FakeNode([])
    StateTopics(node).publish(sim, 1_000_000, 1_000_000, 0, True)
    assert [t for t, _ in node.sent] == [topics.JOINT_STATES, topics.CLOCK]
    assert "outputs" not in vars(sim)
