"""Fault injection (issue 6, item 7): two in-process graphs in different ROS domains
on one machine do not see each other.  Graph A (the session's ROS_DOMAIN_ID, its
simulator not started) and graph B (domain 201, outside the 1..100 range the test
sessions draw from) with a marker topic ``/only_in_b``; B runs lock-step while
a probe in A watches.  ``InProcessGraph(domain_id=...)`` passes the domain to
rclpy.init: ROS_DOMAIN_ID is read at context init."""
from __future__ import annotations

import os
import time

import pytest
from rclpy.node import Node
from std_msgs.msg import String

from coop_bringup.graph import InProcessGraph
from helpers.ros_probe import probe_factory

MARKER = "/only_in_b"


def marker_factory(store: list):
    def factory(context):
        node = Node("b_marker", context=context)
        node.publisher = node.create_publisher(String, MARKER, 10)
        store.append(node)
        return node
    return factory


@pytest.fixture(scope="module")
def two_domains():
    domain_a = int(os.environ["ROS_DOMAIN_ID"])
    domain_b = 201 if domain_a != 201 else 202   # <= 232 (FastDDS port limit), outside 1..100
    probes_a, probes_b, markers = [], [], []
    a = InProcessGraph(with_controller=False, domain_id=domain_a, extra_nodes=[probe_factory(probes_a)])
    try:
        b = InProcessGraph(duration=0.1, domain_id=domain_b,
                           extra_nodes=[probe_factory(probes_b, name="probe_b"), marker_factory(markers)])
        try:
            b.spin_until(lambda: MARKER in dict(probes_b[0].get_topic_names_and_types()), 30.0, "B sees B")
            b.run()
            for _ in range(10):
                markers[0].publisher.publish(String(data="b"))
                b.executor.spin_once(timeout_sec=0.01)
            end = time.monotonic() + 1.0      # give A every chance to discover B
            while time.monotonic() < end:
                a.executor.spin_once(timeout_sec=0.01)
                b.executor.spin_once(timeout_sec=0.01)
            probe_a = probes_a[0]
            return {"a_topics": dict(probe_a.get_topic_names_and_types()),
                    "a_nodes": probe_a.get_node_names(),
                    "a_joint_states": len(probe_a.joint_states),
                    "a_publishers_of_joint_states": probe_a.count_publishers("/joint_states"),
                    "b_joint_states": len(probes_b[0].joint_states),
                    "b_nodes": probes_b[0].get_node_names(), "domains": (domain_a, domain_b)}
        finally:
            b.close()
    finally:
        a.close()


def test_graph_b_runs_and_sees_its_own_marker_topic(two_domains):
    assert two_domains["b_joint_states"] == 101
    assert "b_marker" in two_domains["b_nodes"]


def test_probe_in_domain_a_sees_no_topic_of_domain_b(two_domains):
    assert MARKER not in two_domains["a_topics"]
    assert "b_marker" not in two_domains["a_nodes"] and "probe_b" not in two_domains["a_nodes"]


def test_probe_in_domain_a_gets_no_message_of_domain_b(two_domains):
    assert two_domains["a_joint_states"] == 0                 # A's own simulator never started
    assert two_domains["a_publishers_of_joint_states"] == 1   # only A's simulator
