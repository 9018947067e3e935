"""coop_sim.deferred_streams: the optional 1 kHz topics published from a worker thread
through rcl, without the GIL, are the messages the stepping thread would publish: the
same bytes as coop_model.cdr.StampedEncoder with the values of the simulator's own
outputs, received by a real subscription, in order, none lost."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from visualization_msgs.msg import MarkerArray
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

from coop_model import cdr, schema
from coop_model.cooperative import CooperativeModel
from coop_model.parameters import CaseStudyParameters
from coop_ros import topics
from coop_ros.native_publish import SlotTable
from coop_ros.polled import PolledSubscription
from coop_sim.deferred_streams import CAPACITY, STREAMS, DeferredStreams
from coop_sim.scene import scene_markers
from coop_sim.simulator import ClosedChainSimulator

NAMES = ["ds_pose", "ds_twist", "ds_tip1", "ds_tip2", "ds_internal", "ds_markers"]
TYPES = [PoseStamped, TwistStamped, WrenchStamped, WrenchStamped, WrenchStamped, MarkerArray]


@pytest.fixture
def node():
    context = Context()
    rclpy.init(context=context)
    node = Node("deferred_streams_test", context=context)
    yield node
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def moving_simulator(steps: int) -> list[tuple[int, np.ndarray, np.ndarray, object]]:
    """States of the case study under a varying torque: (stamp, x, tau, outputs)."""
    params = CaseStudyParameters.from_parameters(schema.defaults("/**"))
    model = CooperativeModel.from_parameters(params)
    sim = ClosedChainSimulator.assembled(model, params.initial_object_pose)
    rng = np.random.default_rng(3)
    rows = []
    for k in range(steps):
        tau = rng.normal(0.0, 5.0, model.n_joints)
        sim.step(tau, 1e-3)
        x = np.concatenate([sim.state.q, sim.state.object_pose, sim.state.qd, sim.state.object_twist])
        rows.append((1_797_000_000_000_000_000 + k * 1_000_000 + 17, x, sim.torque.copy(), sim.outputs,
                     sim.state))
    return rows, model


def expected_bytes(stamp: int, x: np.ndarray, outputs) -> list[bytes]:
    """What state_topics' synchronous path would publish for this state."""
    sec, nanosec = divmod(stamp, 1_000_000_000)
    pose, six = cdr.StampedEncoder(7, "world"), cdr.StampedEncoder(6, "world")
    _, _, _, _, _, _, px, py, phi = x[:9]
    vx, vy, omega = x[-3:]
    (f1x, f1y, m1), (f2x, f2y, m2) = outputs.tip_wrenches.tolist()
    ix, iy, im = outputs.internal_wrench.tolist()
    return [pose.pack(sec, nanosec, px, py, 0.0, 0.0, 0.0, math.sin(0.5 * phi), math.cos(0.5 * phi)),
            six.pack(sec, nanosec, vx, vy, 0.0, 0.0, 0.0, omega),
            six.pack(sec, nanosec, f1x, f1y, 0.0, 0.0, 0.0, m1),
            six.pack(sec, nanosec, f2x, f2y, 0.0, 0.0, 0.0, m2),
            six.pack(sec, nanosec, ix, iy, 0.0, 0.0, 0.0, im)]


def matched_streams(node) -> tuple[list, list]:
    """A publisher and a subscription per stream, matched."""
    publishers = [node.create_publisher(t, n, topics.STREAM_QOS) for t, n in zip(TYPES, NAMES)]
    readers = [PolledSubscription(node, t, n, QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE),
                                  f"r{i}") for i, (t, n) in enumerate(zip(TYPES, NAMES))]
    deadline = time.monotonic() + 10
    while any(p.get_subscription_count() < 1 for p in publishers) and time.monotonic() < deadline:
        time.sleep(0.02)
    return publishers, readers


def test_every_stream_is_the_synchronous_message_byte_for_byte_in_order(node):
    rows, model = moving_simulator(300)
    publishers, readers = matched_streams(node)
    streams = DeferredStreams(publishers, model, "world")
    try:
        wanted = np.ones(STREAMS, dtype=bool)
        for stamp, x, tau, _, _ in rows:
            streams.push(stamp, x, tau, wanted)
        streams.flush()
    finally:
        streams.close()
    assert streams.failed == 0
    time.sleep(0.2)
    received = [[data for data, _ in reader.take_all()] for reader in readers]
    for stream, messages in enumerate(received[:5]):
        assert len(messages) == len(rows), NAMES[stream]
        for (stamp, x, _, outputs, _), data in zip(rows, messages):
            assert data == expected_bytes(stamp, x, outputs)[stream], NAMES[stream]
    assert len(received[5]) == len(rows)         # the scene: the message scene_markers builds
    for (stamp, _, _, outputs, state), data in zip(rows, received[5]):
        sec, nanosec = divmod(stamp, 1_000_000_000)
        expected = scene_markers(model, state, outputs, Time(sec=sec, nanosec=nanosec))
        assert deserialize_message(data, MarkerArray) == deserialize_message(serialize_message(expected),
                                                                             MarkerArray)
    pose = deserialize_message(received[0][-1], PoseStamped)      # rclpy reads them back
    assert pose.header.frame_id == "world" and pose.pose.position.x == rows[-1][1][6]


def test_only_the_wanted_streams_go_out_and_a_full_ring_is_flushed(node):
    rows, model = moving_simulator(5)
    publishers, readers = matched_streams(node)
    streams = DeferredStreams(publishers, model, "world")
    stamp, x, tau, _, _ = rows[0]
    try:
        only_pose = np.array([True, False, False, False, False, False])
        for k in range(CAPACITY + 10):             # more than the ring holds
            streams.push(stamp + k, x, tau, only_pose)
        streams.flush()
    finally:
        streams.close()
    time.sleep(0.3)
    counts = [len(reader.take_all()) for reader in readers]
    assert counts == [min(CAPACITY + 10, 1000), 0, 0, 0, 0, 0]


def test_a_slot_table_aligns_every_float64_of_a_cdr_message():
    encoder = cdr.StampedEncoder(6, "world")
    table = SlotTable([encoder.pack(1, 2, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)])
    first = (encoder.values_at + 4) // 8
    assert (encoder.values_at + 4) % 8 == 0
    assert table.float64[0, first:first + 6].tolist() == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert table.int32[0, 2:4].tolist() == [1, 2]
    assert table.payload(0) == encoder.pack(1, 2, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)


def test_deferred_streams_need_five_publishers():
    params = CaseStudyParameters.from_parameters(schema.defaults("/**"))
    with pytest.raises(ValueError, match="needs 6 publishers, got 2"):
        DeferredStreams([None, None], CooperativeModel.from_parameters(params), "world")
