"""The fast CDR encoders write messages rclpy's deserializer reads back as the
message that was meant, and the fast decoder agrees (rclpy is the independent
reference).  The stamped geometry encoder's bytes are also compared with rclpy's
serializer's, but for the padding: CDR leaves padding bytes unspecified and rclpy's
serializer leaves them uninitialised (ours are zero)."""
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


# ------------------------------------------------------------ stamped geometry messages
def _set_pose(msg, v):
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z, o.x, o.y, o.z, o.w = v


def _set_twist(msg, v):
    a, b = msg.twist.linear, msg.twist.angular
    a.x, a.y, a.z, b.x, b.y, b.z = v


def _set_wrench(msg, v):
    a, b = msg.wrench.force, msg.wrench.torque
    a.x, a.y, a.z, b.x, b.y, b.z = v


def _set_vector(msg, v):
    msg.vector.x, msg.vector.y, msg.vector.z = v


def _set_point(msg, v):
    msg.point.x, msg.point.y, msg.point.z = v


STAMPED = {"PoseStamped": _set_pose, "TwistStamped": _set_twist, "WrenchStamped": _set_wrench,
           "Vector3Stamped": _set_vector, "PointStamped": _set_point}
VALUES = [1.5, -2.0, 3.25, 0.0, -1e-300, 7e10, math.inf, 0.125]


def _stamped(type_name: str, frame_id: str, stamp_ns: int, values):
    import geometry_msgs.msg
    msg = getattr(geometry_msgs.msg, type_name)()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    STAMPED[type_name](msg, values)
    return msg


@pytest.mark.parametrize("type_name", sorted(STAMPED))
@pytest.mark.parametrize("frame_id", ["", "world", "abc", "abcdefg", "wörld/x", "a" * 40])
@pytest.mark.parametrize("stamp_ns", [0, 1_797_170_958_730_435_021, 2**31 * 1_000_000_000 - 1])
def test_stamped_encoder_writes_rclpys_bytes(type_name, frame_id, stamp_ns):
    """Byte for byte what rclpy's serializer writes, but for the padding bytes (rclpy
    leaves them uninitialised, ours are zero); and rclpy reads it back as the message."""
    encoder = cdr.StampedEncoder.for_type(f"geometry_msgs/msg/{type_name}", frame_id)
    values = VALUES[:encoder.count]
    msg = _stamped(type_name, frame_id, stamp_ns, values)
    expected = serialize_message(msg)
    ours = encoder.encode(stamp_ns, values)
    assert ours == encoder.pack(*divmod(stamp_ns, 1_000_000_000), *values)
    assert len(ours) == len(expected) == encoder.size
    assert [i for i in range(len(ours)) if ours[i] != expected[i] and i not in encoder.padding] == []
    assert all(ours[i] == 0 for i in encoder.padding)
    assert encoder.padding <= set(range(12, encoder.values_at))
    assert deserialize_message(ours, type(msg)) == msg


@pytest.mark.parametrize("type_name", sorted(STAMPED))
def test_stamped_encoder_bytes_decode_with_ours_and_keep_nan(type_name):
    encoder = cdr.StampedEncoder.for_type(f"geometry_msgs/msg/{type_name}", "world")
    values = [math.nan, *VALUES[1:encoder.count]]
    data = encoder.encode(5_000_000_006, values)
    stamp, decoded = cdr.stamp_ns(data), np.frombuffer(data, "<f8", encoder.count, encoder.values_at)
    assert stamp == 5_000_000_006
    np.testing.assert_array_equal(decoded, values)
    if encoder.count == 7:
        assert cdr.pose_stamped(data)[0] == stamp
        np.testing.assert_array_equal(cdr.pose_stamped(data)[1], values)
    if encoder.count == 6:
        np.testing.assert_array_equal(cdr.wrench_stamped(data)[1], values)


def test_stamped_encoder_refuses_other_types_and_a_wrong_count():
    with pytest.raises(ValueError, match="PoseWithCovarianceStamped"):
        cdr.StampedEncoder.for_type("geometry_msgs/msg/PoseWithCovarianceStamped")
    with pytest.raises(ValueError):
        cdr.StampedEncoder(0)
    with pytest.raises(Exception):
        cdr.StampedEncoder(6, "world").pack(1, 2, 1.0, 2.0)     # 2 values for 6 fields
