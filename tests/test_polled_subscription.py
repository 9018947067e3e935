"""PolledSubscription: a subscription no executor sees, drained on demand over real
DDS (the simulator reads its real-time commands this way)."""
from __future__ import annotations

import time

import pytest
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from coop_model import cdr
from coop_ros.polled import PolledSubscription

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture
def pair(context):
    owner = Node("polled_owner", namespace="/polltest", context=context)
    sender = Node("polled_sender", context=context)
    inbox = PolledSubscription(owner, JointState, "commands", QoSProfile(
        depth=5, reliability=ReliabilityPolicy.RELIABLE), "reader")
    publisher = sender.create_publisher(JointState, "/polltest/commands", RELIABLE)
    deadline = time.monotonic() + 10
    while publisher.get_subscription_count() < 1:
        assert time.monotonic() < deadline, "no discovery"
        time.sleep(0.01)
    yield owner, publisher, inbox
    inbox.destroy()
    owner.destroy_node()
    sender.destroy_node()


def _send(publisher, stamps) -> None:
    codec = cdr.JointStateCodec(["j"])
    for stamp in stamps:
        publisher.publish(codec.encode(stamp, effort=[1.0]))


def test_messages_come_oldest_first_with_their_receive_stamps(pair):
    _, publisher, inbox = pair
    before = time.time_ns()
    _send(publisher, [1, 2, 3])
    time.sleep(0.2)
    items = inbox.take_all()
    assert [cdr.stamp_ns(data) for data, _ in items] == [1, 2, 3]
    assert all(before <= info["received_timestamp"] <= time.time_ns() for _, info in items)
    assert inbox.take_all() == []


def test_only_the_newest_depth_messages_are_kept(pair):
    _, publisher, inbox = pair
    _send(publisher, range(1, 13))
    time.sleep(0.3)
    assert [cdr.stamp_ns(data) for data, _ in inbox.take_all()] == [8, 9, 10, 11, 12]


def test_topic_is_resolved_in_the_owner_namespace(pair):
    owner, _, inbox = pair
    assert inbox.topic == "/polltest/commands"
    names = dict(owner.get_node_names_and_namespaces())
    assert names.get("polled_owner_reader") == "/polltest"


def test_reader_node_offers_no_services(pair):
    owner, _, _ = pair
    time.sleep(0.2)
    assert owner.get_service_names_and_types_by_node("polled_owner_reader", "/polltest") == []


@pytest.mark.parametrize("history, depth", [(HistoryPolicy.KEEP_LAST, 0), (HistoryPolicy.KEEP_ALL, 5)])
@pytest.mark.filterwarnings("ignore:A zero depth with KEEP_LAST")
def test_unbounded_or_empty_history_is_refused(context, history, depth):
    qos = QoSProfile(history=history, depth=depth)
    owner = Node("polled_refusing", context=context)
    try:
        with pytest.raises(ValueError, match="KEEP_LAST history with depth >= 1"):
            PolledSubscription(owner, JointState, "commands", qos, "reader")
    finally:
        owner.destroy_node()
