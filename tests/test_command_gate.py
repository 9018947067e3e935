"""The simulator's command gate reads serialized JointState commands (rclpy's
serializer is the independent writer here): valid ones give their stamp and torque,
each kind of bad one is rejected under its reason and counted."""
from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from coop_model.cooperative import JOINT_NAMES
from coop_sim.command_gate import CommandGate, CommandRejected

STAMP = 5_000_000_123
TORQUE = [1.0, -2.0, 3.5, 0.0, 1e-3, -40.0]


def command(names=JOINT_NAMES, effort=TORQUE, stamp_ns=STAMP, frame_id="", **fields) -> bytes:
    msg = JointState(name=list(names), effort=list(effort), **fields)
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    return serialize_message(msg)


@pytest.mark.parametrize("data", [command(), command(frame_id="world"), command(position=[0.5] * 6),
                                  command(velocity=[1.0, 2.0], frame_id="a-longer-frame")])
def test_valid_command_gives_its_stamp_and_torque(data):
    stamp, torque = CommandGate(JOINT_NAMES).check(data, STAMP, STAMP)
    assert stamp == STAMP
    np.testing.assert_array_equal(torque, TORQUE)
    assert torque.flags.writeable


@pytest.mark.parametrize("reason, data", [
    ("joint_names", command(names=[f"junk{i}" for i in range(6)])),
    ("joint_names", command(names=JOINT_NAMES[::-1])),
    ("joint_names", command(names=JOINT_NAMES[:5])),
    ("size", command(effort=TORQUE[:5])),
    ("size", command(effort=[])),
    ("non_finite", command(effort=[math.nan] + TORQUE[1:])),
    ("non_finite", command(effort=TORQUE[:5] + [-math.inf])),
    ("malformed", b""),
    ("malformed", b"\x00\x01\x00\x00" + bytes(10)),
    ("malformed", command()[:-9]),
    ("malformed", b"\x00\x01\x00\x00" + b"\xff" * 60),
    ("malformed", command()[:1] + b"\x02" + command()[2:]),          # a parameter-list encoding
    ("joint_names", command().replace(b"arm1_joint1", b"arm1_joint\xff")),   # not UTF-8
])
def test_bad_command_is_rejected_under_its_reason_and_counted(reason, data):
    gate = CommandGate(JOINT_NAMES)
    with pytest.raises(CommandRejected) as caught:
        gate.check(data, STAMP, STAMP)
    assert caught.value.reason == reason
    assert reason in str(caught.value)
    assert dict(gate.rejected) == {reason: 1}


def test_stamps_outside_the_window_are_stale_or_future():
    gate = CommandGate(JOINT_NAMES)
    for reason, stamp in (("stale", STAMP - 1), ("future", STAMP + 1)):
        with pytest.raises(CommandRejected, match=reason):
            gate.check(command(stamp_ns=stamp), STAMP, STAMP)
    assert dict(gate.rejected) == {"stale": 1, "future": 1}


def test_a_repeat_of_the_applied_command_is_ignored_not_counted():
    gate = CommandGate(JOINT_NAMES)
    assert gate.check(command(stamp_ns=STAMP - 7), STAMP, STAMP + 10, repeat_ns=STAMP - 7) is None
    assert not gate.rejected


def test_big_endian_command_is_read_the_slow_way():
    stamp, torque = CommandGate(JOINT_NAMES).check(command(), STAMP, STAMP)
    big = _to_big_endian(JOINT_NAMES, TORQUE, STAMP)
    stamp_big, torque_big = CommandGate(JOINT_NAMES).check(big, STAMP, STAMP)
    assert stamp_big == stamp and np.array_equal(torque_big, torque)


def _to_big_endian(names, effort, stamp_ns) -> bytes:
    """A big-endian CDR JointState written by hand (rclpy writes little-endian only)."""
    import struct
    out = bytearray(b"\x00\x00\x00\x00")
    def align(size):
        out.extend(bytes(-(len(out) - 4) % size))
    def u32(v):
        align(4)
        out.extend(struct.pack(">I", v))
    def string(text):
        u32(len(text) + 1)
        out.extend(text.encode() + b"\x00")
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    out.extend(struct.pack(">iI", sec, nanosec))
    string("")
    u32(len(names))
    for name in names:
        string(name)
    u32(0)
    u32(0)
    u32(len(effort))
    align(8)
    out.extend(struct.pack(f">{len(effort)}d", *effort))
    return bytes(out)


def test_newest_valid_picks_the_last_valid_command_and_counts_the_rest_as_check_does():
    batch = [command(stamp_ns=STAMP - 2), command(names=["x"] * 6), command(effort=[math.nan] * 6),
             command(stamp_ns=STAMP - 1, effort=[2.0] * 6), b"junk", command(effort=TORQUE[:2]),
             command(stamp_ns=STAMP + 1), command(stamp_ns=STAMP - 9), command(stamp_ns=STAMP - 5)]
    gate, reference = CommandGate(JOINT_NAMES), CommandGate(JOINT_NAMES)
    index, stamp, torque = gate.newest_valid(batch, STAMP - 3, STAMP, repeat_ns=STAMP - 5)
    assert (index, stamp) == (3, STAMP - 1)
    np.testing.assert_array_equal(torque, [2.0] * 6)
    for data in batch:
        try:
            reference.check(data, STAMP - 3, STAMP, repeat_ns=STAMP - 5)
        except CommandRejected:
            pass
    assert gate.rejected == reference.rejected == {"joint_names": 1, "non_finite": 1, "malformed": 1,
                                                   "size": 1, "future": 1, "stale": 1}


def test_newest_valid_of_junk_only_is_none_and_describes_the_newest_rejection():
    gate = CommandGate(JOINT_NAMES)
    assert gate.last_rejection() is None
    assert gate.newest_valid([command(names=["x"] * 6), command(effort=[math.inf] * 6)], STAMP, STAMP) is None
    rejection = gate.last_rejection()
    assert rejection.reason == "non_finite" and "inf" in str(rejection)
    assert sum(gate.rejected.values()) == 2


def test_newest_valid_reads_big_endian_commands_too():
    found = CommandGate(JOINT_NAMES).newest_valid([_to_big_endian(JOINT_NAMES, TORQUE, STAMP)], STAMP, STAMP)
    assert found[:2] == (0, STAMP)
    np.testing.assert_array_equal(found[2], TORQUE)
