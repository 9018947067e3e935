"""The fast CDR encoder writes messages rclpy's deserializer reads back as the
message that was meant, and the fast decoder agrees (rclpy is the independent
reference).  Bytes are not compared: CDR leaves padding bytes unspecified and rclpy's
serializer leaves them uninitialised."""
from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from coop_model import cdr
from coop_model.cooperative import JOINT_NAMES

CASES = [
    ((), (), ()),
    ((), (), (1.5, -2.0, 3.25, 0.0, -1e-300, 7e10)),
    ((0.1,) * 6, (-0.2,) * 6, (0.3,) * 6),
    ((1.0, 2.0), (), (3.0,)),
    ((), (math.inf, -math.inf, 0.5), ()),
]


@pytest.mark.parametrize("names, frame_id", [(JOINT_NAMES, ""), (("a", "bc", "def", ""), "world"),
                                             (("ü-joint",), "wörld/x")])
@pytest.mark.parametrize("position, velocity, effort", CASES)
def test_joint_state_encoder_writes_what_rclpy_reads_as_the_message(names, frame_id, position, velocity, effort):
    stamp_ns = 1_797_170_958_730_435_021
    encoder = cdr.JointStateCodec(names, frame_id)
    msg = JointState(name=list(names), position=list(position), velocity=list(velocity), effort=list(effort))
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    assert deserialize_message(encoder.encode(stamp_ns, position, velocity, effort), JointState) == msg


def test_encoded_joint_state_decodes_to_the_same_values_with_rclpy_and_ours():
    encoder = cdr.JointStateCodec(JOINT_NAMES)
    q, qd, tau = np.linspace(-1, 1, 6), np.linspace(2, 3, 6), np.array([math.nan, 1, 2, 3, 4, 5.0])
    data = encoder.encode(12_000_000_001, q, qd, tau)
    msg = deserialize_message(data, JointState)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 1)
    assert list(msg.name) == list(JOINT_NAMES)
    np.testing.assert_array_equal(msg.position, q)
    stamp, names, position, velocity, effort = cdr.joint_state(data)
    assert stamp == 12_000_000_001 and names == list(JOINT_NAMES)
    np.testing.assert_array_equal(velocity, qd)
    np.testing.assert_array_equal(effort, tau)


@pytest.mark.parametrize("names, frame_id", [(JOINT_NAMES, ""), (("a", "bc"), "world")])
@pytest.mark.parametrize("position, velocity, effort", CASES)
def test_codec_decodes_rclpy_bytes_like_the_generic_decoder(names, frame_id, position, velocity, effort):
    msg = JointState(name=list(names), position=list(position), velocity=list(velocity), effort=list(effort))
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = 3, 4
    data = serialize_message(msg)
    ours = cdr.JointStateCodec(names, frame_id).decode(data)
    generic = cdr.joint_state(data)
    assert ours[0] == generic[0] == 3_000_000_004
    assert list(ours[1]) == generic[1] == list(names)
    for a, b, expected in zip(ours[2:], generic[2:], (position, velocity, effort)):
        np.testing.assert_array_equal(a, expected)
        np.testing.assert_array_equal(b, expected)


def test_codec_decodes_other_names_with_the_generic_decoder():
    data = serialize_message(JointState(name=["x"] * 6, effort=[1.0] * 6))
    assert cdr.JointStateCodec(JOINT_NAMES).decode(data)[1] == ["x"] * 6


def test_codec_rejects_a_truncated_message():
    data = cdr.JointStateCodec(JOINT_NAMES).encode(1, effort=np.ones(6))
    with pytest.raises((ValueError, IndexError)):
        cdr.JointStateCodec(JOINT_NAMES).decode(data[:-9])
