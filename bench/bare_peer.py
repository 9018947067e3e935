"""The real-time benchmark's peer: the same contract as simulator + controller, with
bare rclpy and no work.  ``ping`` publishes a 6-joint JointState on a 1 kHz timer and,
at each tick, takes the replies (as the simulator takes commands); ``echo`` answers
each message as it arrives (as the controller does).  Run as two OS processes by
bench/realtime.py; ``ping`` prints its figures as JSON: the round trip, the fraction
of ticks that found a reply newer than the last one used (as the simulator counts
fresh commands), and the period between replies
(DDS receive stamps, as bench/realtime.py measures the commands).

Usage: python bench/bare_peer.py ping|echo SECONDS
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from coop_model import cdr
from coop_ros.polled import PolledSubscription
from coop_ros.runtime import make_executor

QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
NAMES = [f"joint{i}" for i in range(6)]


def echo(node: Node) -> None:
    pong = node.create_publisher(JointState, "bare_pong", QOS)
    node.create_subscription(JointState, "bare_ping", pong.publish, QOS, raw=True)


def ping(node: Node) -> dict:
    pub = node.create_publisher(JointState, "bare_ping", QOS)
    replies = PolledSubscription(node, JointState, "bare_pong", QoSProfile(
        depth=50, reliability=ReliabilityPolicy.RELIABLE), "replies")
    codec = cdr.JointStateCodec(NAMES)
    state = {"k": 0, "answered": -1, "used": -1}
    sent: dict[int, int] = {}
    round_trip_us: list[float] = []
    received: list[int] = []
    fresh: list[bool] = []

    def tick() -> None:
        for data, info in replies.take_all():
            k = cdr.stamp_ns(data)
            received.append(info["received_timestamp"])
            state["answered"] = max(state["answered"], k)
            if k in sent:
                round_trip_us.append((info["received_timestamp"] - sent.pop(k)) * 1e-3)
        if pub.get_subscription_count():    # fresh as the simulator counts it: a reply newer than the last used
            fresh.append(state["answered"] > state["used"])
            state["used"] = state["answered"]
        state["k"] += 1
        sent[state["k"]] = time.time_ns()
        pub.publish(codec.encode(state["k"], [0.0] * 6, [0.0] * 6, [0.0] * 6))
    node.create_timer(1e-3, tick)
    return {"round_trip_us": round_trip_us, "fresh": fresh, "received": received}


def main(role: str, seconds: float) -> int:
    rclpy.init()
    node = Node(f"bench_bare_{role}")
    executor = make_executor()
    executor.add_node(node)
    figures = ping(node) if role == "ping" else echo(node)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    if figures is not None:
        skip = 1000                                      # discovery and warm-up
        rt = np.array(figures["round_trip_us"][skip:])
        fresh = figures["fresh"][skip:]
        periods_ms = np.diff(figures["received"][skip:]) * 1e-6
        print(json.dumps({"bare_round_trip_us_p50": round(float(np.percentile(rt, 50)), 1),
                          "bare_round_trip_us_p99": round(float(np.percentile(rt, 99)), 1),
                          "bare_fresh_fraction": round(sum(fresh) / max(len(fresh), 1), 6),
                          "bare_reply_period_p50_ms": round(float(np.percentile(periods_ms, 50)), 4),
                          "bare_reply_period_p99_ms": round(float(np.percentile(periods_ms, 99)), 4),
                          "bare_ticks": len(fresh)}))
    executor.remove_node(node)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("ping", "echo"):
        sys.exit("usage: " + __doc__.split("Usage: ")[1].strip())
    sys.exit(main(sys.argv[1], float(sys.argv[2])))
