"""Fast decoders for the CDR (XCDR1, plain) messages the bag analysis and the
simulator's command gate read (ROS-free: struct and numpy only).

Each returns plain numbers (no message objects): about 1-2 us per message instead of
rclpy's or rosbags' generic deserialisers.  Alignment is relative to the end of the
4-byte encapsulation header; byte order comes from that header.  Every decoder is
cross-checked against rclpy's ``deserialize_message`` in the tests.
"""
from __future__ import annotations

import struct

import numpy as np

__all__ = ["stamp_ns", "pose_stamped", "wrench_stamped", "vector3_stamped", "joint_state",
           "joint_trajectory", "clock_ns"]

_ORDER = {0: ">", 1: "<", 2: ">", 3: "<"}
_LE = {"I": struct.Struct("<I"), "iI": struct.Struct("<iI"), "7d": struct.Struct("<7d"),
       "6d": struct.Struct("<6d"), "3d": struct.Struct("<3d")}


def _structs(data: bytes) -> dict[str, struct.Struct]:
    order = _ORDER.get(data[1], "<")
    if order == "<":
        return _LE
    return {k: struct.Struct(">" + k) for k in _LE}


def _align(pos: int, size: int) -> int:
    """Next offset aligned to ``size`` (offsets count from byte 4)."""
    rel = pos - 4
    return pos + (-rel % size)


def _header(data: bytes, s: dict[str, struct.Struct]) -> tuple[int, int]:
    """(stamp ns, offset after header) of a std_msgs/Header at the message start."""
    sec, nanosec = s["iI"].unpack_from(data, 4)
    (length,) = s["I"].unpack_from(data, 12)
    return sec * 1_000_000_000 + nanosec, 16 + length


def stamp_ns(data: bytes) -> int:
    """header.stamp in ns of any message that starts with a std_msgs/Header."""
    s = _structs(data)
    sec, nanosec = s["iI"].unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


def clock_ns(data: bytes) -> int:
    """rosgraph_msgs/Clock.clock in ns."""
    return stamp_ns(data)


def pose_stamped(data: bytes) -> tuple[int, tuple[float, ...]]:
    """(stamp ns, (px, py, pz, qx, qy, qz, qw)) of geometry_msgs/PoseStamped."""
    s = _structs(data)
    stamp, pos = _header(data, s)
    return stamp, s["7d"].unpack_from(data, _align(pos, 8))


def wrench_stamped(data: bytes) -> tuple[int, tuple[float, ...]]:
    """(stamp ns, (fx, fy, fz, tx, ty, tz)) of geometry_msgs/WrenchStamped (also
    TwistStamped: (vx, vy, vz, wx, wy, wz))."""
    s = _structs(data)
    stamp, pos = _header(data, s)
    return stamp, s["6d"].unpack_from(data, _align(pos, 8))


def vector3_stamped(data: bytes) -> tuple[int, tuple[float, ...]]:
    """(stamp ns, (x, y, z)) of geometry_msgs/Vector3Stamped."""
    s = _structs(data)
    stamp, pos = _header(data, s)
    return stamp, s["3d"].unpack_from(data, _align(pos, 8))


class _Cursor:
    """Sequential CDR reads over one message."""

    __slots__ = ("data", "pos", "s", "dtype")

    def __init__(self, data: bytes, pos: int) -> None:
        self.data = data
        self.pos = pos
        self.s = _structs(data)
        self.dtype = np.dtype("<f8") if self.s is _LE else np.dtype(">f8")

    def uint32(self) -> int:
        self.pos = _align(self.pos, 4)
        (value,) = self.s["I"].unpack_from(self.data, self.pos)
        self.pos += 4
        return value

    def string(self) -> str:
        length = self.uint32()
        text = self.data[self.pos:self.pos + max(length - 1, 0)].decode("utf-8")
        self.pos += length
        return text

    def strings(self) -> list[str]:
        return [self.string() for _ in range(self.uint32())]

    def doubles(self) -> np.ndarray:
        count = self.uint32()
        if count == 0:
            return np.empty(0)
        self.pos = _align(self.pos, 8)
        out = np.frombuffer(self.data, self.dtype, count, self.pos)
        self.pos += 8 * count
        return out

    def duration_ns(self) -> int:
        self.pos = _align(self.pos, 4)
        sec, nanosec = self.s["iI"].unpack_from(self.data, self.pos)
        self.pos += 8
        return sec * 1_000_000_000 + nanosec


def joint_state(data: bytes) -> tuple[int, list[str], np.ndarray, np.ndarray, np.ndarray]:
    """(stamp ns, names, position, velocity, effort) of sensor_msgs/JointState."""
    stamp, pos = _header(data, _structs(data))
    cur = _Cursor(data, pos)
    names = cur.strings()
    return stamp, names, cur.doubles(), cur.doubles(), cur.doubles()


def joint_trajectory(data: bytes) -> tuple[int, list[str], np.ndarray, np.ndarray, np.ndarray,
                                           np.ndarray]:
    """(stamp ns, joint names, time_from_start ns (K,), positions, velocities,
    accelerations (K, n) each; NaN where a point lacks the field) of
    trajectory_msgs/JointTrajectory."""
    stamp, pos = _header(data, _structs(data))
    cur = _Cursor(data, pos)
    names = cur.strings()
    count = cur.uint32()
    times = np.empty(count, dtype=np.int64)
    rows: list[list[np.ndarray]] = [[], [], []]
    for k in range(count):
        for field_rows in rows:
            field_rows.append(cur.doubles())
        cur.doubles()  # effort
        times[k] = cur.duration_ns()
    width = len(names) or max((r.size for f in rows for r in f), default=0)
    arrays = []
    for field_rows in rows:
        out = np.full((count, width), np.nan)
        for k, values in enumerate(field_rows):
            n = min(values.size, width)
            if n:
                out[k, :n] = values[:n]
        arrays.append(out)
    return stamp, names, times, arrays[0], arrays[1], arrays[2]
