"""coop_bag.losses: what a recording missed, from its stamps and the simulator's own
step count.  The messages are serialized by rclpy (not by our encoder); the runs are
constructed here with known drops."""
from __future__ import annotations

import random

import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from coop_bag.losses import LossCounter, describe

PERIOD = 1_000_000          # ns


def _time(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def state(ns: int) -> bytes:
    msg = JointState(name=["a"], position=[0.0])
    msg.header.stamp = _time(ns)
    return serialize_message(msg)


def pose(ns: int) -> bytes:
    msg = PoseStamped()
    msg.header.stamp, msg.header.frame_id = _time(ns), "world"
    return serialize_message(msg)


def clock(ns: int) -> bytes:
    return serialize_message(Clock(clock=_time(ns)))


def run(counter: LossCounter, stamps: list[int], dropped: set[int], every: int = 100,
        first: int = 0, heard_until: int | None = None) -> None:
    """A simulator run: state k at stamps[k], its diagnostics every ``every`` steps and
    at the end (``finished``); the recorder joins at state ``first`` (it sees states and
    diagnostics from there on), misses ``dropped``, and hears nothing after state
    ``heard_until`` (if given)."""
    last = len(stamps) - 1
    for k, stamp in enumerate(stamps):
        if heard_until is not None and k > heard_until:
            break
        if k >= first and k not in dropped:
            counter.message("/joint_states", state(stamp))
            counter.message("/object/pose", pose(stamp))
            counter.message("/clock", clock(k * PERIOD))
        if (k % every == 0 or k == last) and k >= first:    # a late joiner hears them late too
            counter.checkpoint(stamp, k, finished=k == last)


def test_a_lock_step_recording_that_missed_nothing_says_so():
    counter = LossCounter(PERIOD)
    run(counter, [k * PERIOD for k in range(2001)], set())
    report = counter.report()
    assert report["/joint_states"] == {"grid_gaps": 0, "expected": 2001, "received": 2001, "missed": 0,
                                       "run_end_seen": 1, "checked_until_ns": 2000 * PERIOD}
    assert report["/clock"] == {"grid_gaps": 0}
    assert counter.total() == 0
    assert describe(report) == "nothing missed (3 topics checked)"


def test_lock_step_drops_are_counted_exactly_both_ways():
    dropped = {5, 6, 7, 800, 1999}
    counter = LossCounter(PERIOD)
    run(counter, [k * PERIOD for k in range(2001)], dropped)
    report = counter.report()
    for topic in ("/joint_states", "/object/pose"):
        assert report[topic]["grid_gaps"] == len(dropped)
        assert report[topic]["missed"] == len(dropped)
    assert report["/clock"]["grid_gaps"] == len(dropped)
    assert describe(report) == "missed /clock 5, /joint_states 5, /object/pose 5"


def test_real_time_stamps_are_off_the_grid_and_counted_against_the_simulator():
    rng = random.Random(7)
    start = 1_797_000_000_123_456_789
    stamps = [start + k * PERIOD + rng.randrange(0, 400_000) for k in range(4001)]
    dropped = set(rng.sample(range(1, 4000), 37))
    counter = LossCounter(PERIOD)
    run(counter, stamps, dropped)
    report = counter.report()
    assert "grid_gaps" not in report["/joint_states"]            # wall-clock stamps
    assert report["/joint_states"]["missed"] == 37
    assert report["/clock"]["grid_gaps"] == 37                   # /clock is simulated time


def test_a_recorder_that_stopped_hearing_the_simulator_says_its_tail_went_uncounted():
    """Frozen or stopped at state 716 of 2000: nothing after its last checkpoint can be
    counted, and the line says so rather than "nothing missed" alone."""
    counter = LossCounter(PERIOD)
    run(counter, [k * PERIOD for k in range(2001)], set(), heard_until=716)
    entry = counter.report()["/joint_states"]
    assert entry["expected"] == entry["received"] == 701 and entry["run_end_seen"] == 0
    assert entry["checked_until_ns"] == 700 * PERIOD
    assert describe(counter.report()) == (
        "nothing missed (3 topics checked); the run's end was not recorded (the simulator's "
        "last diagnostics in the bag are at t = 0.700 s): what came after is not counted")


def test_a_recorder_that_heard_the_start_but_lost_the_first_states_counts_them_missed():
    """There from state 0 (its diagnostics say steps 0), frozen until state 437: the
    states it lost are missed, not a late join."""
    counter = LossCounter(PERIOD)
    stamps = [k * PERIOD for k in range(2001)]
    for k, stamp in enumerate(stamps):
        if k >= 437:
            counter.message("/joint_states", state(stamp))
            counter.message("/object/pose", pose(stamp))
        if k % 100 == 0 or k == 2000:
            counter.checkpoint(stamp, k, finished=k == 2000)
    report = counter.report()
    assert report["/joint_states"]["expected"] == 2001 and report["/joint_states"]["missed"] == 437
    assert report["/object/pose"]["missed"] == 0      # optional: counted from its first message
    assert describe(report) == "missed /joint_states 437"


def test_a_recorder_that_joined_late_counts_from_its_first_state():
    counter = LossCounter(PERIOD)
    run(counter, [k * PERIOD for k in range(2001)], {1500}, first=437)
    entry = counter.report()["/joint_states"]
    assert entry["expected"] == 2000 - 500 + 1 and entry["missed"] == 1 and entry["grid_gaps"] == 1


def test_a_second_run_is_counted_as_its_own_segment():
    counter = LossCounter(PERIOD)
    run(counter, [k * PERIOD for k in range(1001)], {10})
    run(counter, [k * PERIOD for k in range(1001)], {20, 21})
    entry = counter.report()["/joint_states"]
    assert entry["expected"] == 2002 and entry["missed"] == 3
    assert entry["grid_gaps"] == 3          # stamps going back start the grid afresh


def test_middleware_losses_are_added_per_topic():
    counter = LossCounter(PERIOD)
    counter.dds_lost("/joint_states", 2)
    counter.dds_lost("/joint_states", 3)
    assert counter.report() == {"/joint_states": {"dds_lost": 5}}
    assert describe(counter.report()) == "missed /joint_states 5"


def test_a_topic_with_an_exact_count_is_judged_by_it_not_by_the_middleware():
    """A recorder that joins a running graph gets message-lost events for what was
    published before it joined: not missed by the recording."""
    counter = LossCounter(PERIOD)
    counter.dds_lost("/joint_states", 6)
    run(counter, [k * PERIOD for k in range(2001)], set(), first=783)
    entry = counter.report()["/joint_states"]
    assert entry["dds_lost"] == 6 and entry["grid_gaps"] == 0 and entry["missed"] == 0
    assert counter.total() == 0 and describe(counter.report()).startswith("nothing missed")


def test_topics_that_are_not_per_step_are_not_counted():
    counter = LossCounter(PERIOD)
    counter.message("/scene/markers", state(0))
    counter.message("/joint_reference", b"")
    assert counter.report() == {}
    assert describe({}).startswith("nothing checked")


def test_the_period_must_be_positive():
    with pytest.raises(ValueError, match="period_ns must be > 0, got 0"):
        LossCounter(0)
