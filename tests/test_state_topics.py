"""The simulator's state topics (coop_sim.state_topics) go out as the bytes rclpy would
write for the messages of the topic contract (docs/architecture.md, Topics), built here
field by field with rclpy and serialized by it: equal byte for byte but for the
padding (rclpy leaves it uninitialised).  Topics nobody subscribes to are not
published, and the wrenches are not computed unless a wrench topic is subscribed.
The pose, the twist and the wrenches come from the worker thread
(coop_sim.deferred_streams) after the state, but the tip wrenches the controller takes,
which come before it.  Real publishers and subscriptions of one rclpy context."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from coop_bag.schemas import message_class
from coop_bag.topics import GRAPH_TOPICS
from coop_model import cdr
from coop_model.cooperative import CooperativeModel, JOINT_NAMES
from coop_model.parameters import CaseStudyParameters
from coop_ros import topics
from coop_ros.polled import PolledSubscription
from coop_sim.simulator import ClosedChainSimulator
from coop_sim.state_topics import FRAME, SUBSCRIBER_REFRESH, StateTopics

OPTIONAL = [*topics.TIP_WRENCHES, topics.INTERNAL_WRENCH, topics.OBJECT_POSE, topics.OBJECT_TWIST,
            topics.SCENE_MARKERS]
ALWAYS = [topics.JOINT_STATES, topics.CLOCK]
TYPES = {t.name.lstrip("/"): message_class(t.type_name) for t in GRAPH_TOPICS}
CONTROLLER = "state_topics_controller"


class Graph:
    """A node with the state topics of ``model`` and subscriptions to them."""

    def __init__(self, name: str, model: CooperativeModel) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node(name, context=self.context)
        self.readers: dict[str, list[PolledSubscription]] = {}
        self.topics = StateTopics(self.node, CONTROLLER, model)

    def subscribe(self, topic: str) -> None:
        reader = PolledSubscription(self.node, TYPES[topic], topic, QoSProfile(
            depth=100, reliability=ReliabilityPolicy.RELIABLE), f"r{sum(map(len, self.readers.values()))}")
        self.readers.setdefault(topic, []).append(reader)
        deadline = time.monotonic() + 10
        while self.node.count_subscribers(topic) < len(self.readers[topic]) and time.monotonic() < deadline:
            time.sleep(0.01)

    def unsubscribe(self, topic: str) -> None:
        for reader in self.readers.pop(topic):
            reader.destroy()

    def received(self) -> list[tuple[int, str, bytes]]:
        """(reception ns, topic, bytes) of everything received, in reception order."""
        got = [(info["received_timestamp"], topic, data) for topic, readers in self.readers.items()
               for reader in readers[:1] for data, info in reader.take_all()]
        for readers in self.readers.values():
            for reader in readers[1:]:
                reader.take_all()
        return sorted(got)

    def close(self) -> None:
        self.topics.close()
        for readers in self.readers.values():
            for reader in readers:
                reader.destroy()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def graph(sim):
    made = Graph("state_topics_test", sim.model)
    yield made
    made.close()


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


def _sent(graph: Graph, sim, stamp_ns: int, clock_ns: int, step: int, markers: bool) -> list[tuple[str, bytes]]:
    """Publish one state, let the worker send its part, and read what went out."""
    graph.topics.publish(sim, stamp_ns, clock_ns, step, markers)
    graph.topics.flush()
    time.sleep(0.05)
    return [(topic, data) for _, topic, data in graph.received()]


def test_every_state_topic_is_what_rclpy_writes_for_the_contracts_message(graph, sim):
    for topic in OPTIONAL + ALWAYS:
        graph.subscribe(topic)
    stamp_ns, clock_ns = 1_234_000_000, 1_235_000_000
    sent = dict(_sent(graph, sim, stamp_ns, clock_ns, 0, True))
    assert set(sent) == set(OPTIONAL + ALWAYS)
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


def test_only_the_subscribed_topics_go_out(graph, sim):
    graph.subscribe(topics.OBJECT_POSE)
    for topic in ALWAYS:
        graph.subscribe(topic)
    sent = _sent(graph, sim, 1_000_000, 1_000_000, 0, True)
    assert sorted(t for t, _ in sent) == sorted([topics.JOINT_STATES, topics.OBJECT_POSE, topics.CLOCK])
    assert "outputs" not in vars(sim)          # no wrench topic subscribed: none computed
    graph.unsubscribe(topics.OBJECT_POSE)
    graph.subscribe(topics.TIP_WRENCHES[1])
    sent = _sent(graph, sim, 2_000_000, 2_000_000, 1, False)     # counted again at step 50 only
    assert sorted(t for t, _ in sent) == sorted(ALWAYS)
    sent = _sent(graph, sim, 3_000_000, 3_000_000, SUBSCRIBER_REFRESH, False)
    assert sorted(t for t, _ in sent) == sorted([topics.TIP_WRENCHES[1], *ALWAYS])
    wrench = next(data for t, data in sent if t == topics.TIP_WRENCHES[1])
    assert deserialize_message(wrench, WrenchStamped) == _wrench(3_000_000, sim.outputs.tip_wrenches[1])


def test_nothing_optional_goes_out_without_subscribers(graph, sim):
    for topic in ALWAYS:
        graph.subscribe(topic)
    sent = _sent(graph, sim, 1_000_000, 1_000_000, 0, True)
    assert sorted(t for t, _ in sent) == sorted(ALWAYS)
    assert "outputs" not in vars(sim)


def test_the_tip_wrenches_the_controller_takes_arrive_before_the_state(graph, sim):
    """A law that uses the tip wrenches reads them when the state comes: the ones the
    controller subscribes to are published before it, on the stepping thread; the
    others (here the internal wrench) follow from the worker."""
    controller = Node(CONTROLLER, context=graph.context)      # as coop_control subscribes
    tip = controller.create_subscription(WrenchStamped, topics.TIP_WRENCHES[0], lambda _: None,
                                         topics.STREAM_QOS, raw=True)
    try:
        deadline = time.monotonic() + 10
        while graph.node.count_subscribers(topics.TIP_WRENCHES[0]) < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        graph.subscribe(topics.INTERNAL_WRENCH)
        graph.subscribe(topics.JOINT_STATES)
        graph.topics.publish(sim, 5_000_000, 5_000_000, 0, False)
        with tip.handle:
            data, info = tip.handle.take_message(WrenchStamped, True)
        assert deserialize_message(data, WrenchStamped) == _wrench(5_000_000, sim.outputs.tip_wrenches[0])
        (state_received, topic, _), *deferred = graph.received()
        assert topic == topics.JOINT_STATES and info["received_timestamp"] < state_received
        graph.topics.flush()
        time.sleep(0.05)
        assert [t for _, t, _ in deferred + graph.received()] == [topics.INTERNAL_WRENCH]
    finally:
        controller.destroy_node()
