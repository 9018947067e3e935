"""coop_bag play in-process: a Player node driven by an executor republishes a bag with
its recorded timing, remaps topics and publishes /clock."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from test_bag_helpers import spinning, wait_for
from coop_bag.player import Player, parse_remaps
from coop_bag.qos import qos_to_dict, recording_qos
from coop_bag.writer import BagWriter

PERIOD_NS = 20_000_000
COUNT = 50
BASE_NS = 5_000_000_000


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    """/chatter every 20 ms for 1 s (log times from 5 s), /other alongside."""
    path = tmp_path_factory.mktemp("play") / "timed"
    writer = BagWriter(path)
    qos = [qos_to_dict(recording_qos(True, False, 10))]
    chatter = writer.add_topic("/chatter", "std_msgs/msg/String", qos)
    other = writer.add_topic("/other", "std_msgs/msg/String", qos)
    for k in range(COUNT):
        writer.write(chatter, serialize_message(String(data=str(k))), BASE_NS + k * PERIOD_NS)
        writer.write(other, serialize_message(String(data="o")), BASE_NS + k * PERIOD_NS)
    writer.close()
    return path


def _play(context, bag: Path, listen: list[str], **kwargs) -> tuple[dict[str, list], list[int]]:
    """Play ``bag``; returns arrival (perf_counter, data) per listened topic and clocks."""
    sink = rclpy.create_node("bag_play_sink", context=context)
    arrivals: dict[str, list] = {t: [] for t in listen}
    clocks: list[int] = []
    for topic in listen:
        sink.create_subscription(String, topic, lambda m, t=topic: arrivals[t].append(
            (time.perf_counter(), m.data)), 100)
    sink.create_subscription(Clock, "/clock", lambda m: clocks.append(
        m.clock.sec * 1_000_000_000 + m.clock.nanosec), 1000)
    player = Player(bag, start_delay=1.0, context=context, **kwargs)
    with spinning(context, player, sink):
        assert wait_for(lambda: player.done, 20)
        time.sleep(0.2)
    player.destroy_node()
    sink.destroy_node()
    return arrivals, clocks


def test_replay_reproduces_the_recorded_timing(context, bag):
    arrivals, _ = _play(context, bag, ["/chatter"], topics=["/chatter"], clock=False)
    times = np.array([t for t, _ in arrivals["/chatter"]])
    assert [d for _, d in arrivals["/chatter"]] == [str(k) for k in range(COUNT)]
    span = times[-1] - times[0]
    assert abs(span - (COUNT - 1) * PERIOD_NS * 1e-9) < 0.05
    assert abs(np.median(np.diff(times)) - PERIOD_NS * 1e-9) < 0.004


def test_rate_scales_the_replay_timing(context, bag):
    arrivals, _ = _play(context, bag, ["/chatter"], topics=["/chatter"], rate=2.0, clock=False)
    times = np.array([t for t, _ in arrivals["/chatter"]])
    assert len(times) == COUNT
    assert abs((times[-1] - times[0]) - (COUNT - 1) * PERIOD_NS * 1e-9 / 2.0) < 0.04


def test_remap_publishes_on_the_new_name_only(context, bag):
    arrivals, _ = _play(context, bag, ["/chatter", "/renamed"],
                        remap=parse_remaps(["chatter:=renamed"]), clock=False)
    assert len(arrivals["/renamed"]) == COUNT
    assert arrivals["/chatter"] == []


def test_topic_selection_and_start_offset(context, bag):
    arrivals, _ = _play(context, bag, ["/chatter", "/other"], topics=["/other"],
                        start_offset=0.5, clock=False)
    assert arrivals["/chatter"] == []
    assert len(arrivals["/other"]) == COUNT - int(0.5e9 // PERIOD_NS)


def test_clock_carries_bag_time(context, bag):
    _, clocks = _play(context, bag, [])
    assert clocks and all(b >= a for a, b in zip(clocks, clocks[1:]))
    assert BASE_NS <= clocks[0] and clocks[-1] == BASE_NS + (COUNT - 1) * PERIOD_NS
