"""Fast decoders for the CDR (XCDR1, plain) messages the bag analysis and the
nodes read, a fast codec for the JointState messages the nodes exchange at 1 kHz and a
fast encoder for the stamped geometry messages the simulator publishes at 1 kHz
(ROS-free: struct, numpy and numba only).

Each decoder returns plain numbers (no message objects), faster than rclpy's or
rosbags' generic deserialisers (bench/results.json); :class:`JointStateCodec`
and :class:`StampedEncoder` write the bytes rclpy's ``publish`` takes as they are
(no message to fill and serialise); the codec reads its own layout by comparing bytes.  Alignment
(:func:`align`) is relative to the end of the 4-byte encapsulation header; byte
order comes from that header.  Every decoder is cross-checked against rclpy's
``deserialize_message`` in the tests.
"""
from __future__ import annotations

import struct
from typing import Sequence

import numpy as np
from numba import njit

__all__ = ["align", "stamp_ns", "pose_stamped", "wrench_stamped", "joint_state",
           "joint_trajectory", "float64_multi_array", "JointStateCodec", "StampedEncoder"]

_ORDER = {0: ">", 1: "<", 2: ">", 3: "<"}
_LE = {"I": struct.Struct("<I"), "iI": struct.Struct("<iI"), "7d": struct.Struct("<7d"),
       "6d": struct.Struct("<6d")}


def _structs(data: bytes) -> dict[str, struct.Struct]:
    order = _ORDER.get(data[1], "<")
    if order == "<":
        return _LE
    return {k: struct.Struct(">" + k) for k in _LE}


@njit(cache=True)
def align(pos: int, size: int) -> int:
    """The first offset at or after ``pos`` aligned to ``size``, offsets counting
    from the end of the encapsulation header (byte 4); numba-compiled, for the
    scanners of serialized bytes (coop_sim.command_gate)."""
    return pos + (-(pos - 4)) % size


#: :func:`align` as plain Python, for the decoders here (no dispatch per call).
_align = align.py_func


def _time_ns(s: dict[str, struct.Struct], data: bytes, pos: int) -> int:
    """A builtin_interfaces Time or Duration (sec, nanosec) at ``pos``, in ns."""
    sec, nanosec = s["iI"].unpack_from(data, pos)
    return sec * 1_000_000_000 + nanosec


def _header(data: bytes, s: dict[str, struct.Struct]) -> tuple[int, int]:
    """(stamp ns, offset after header) of a std_msgs/Header at the message start."""
    (length,) = s["I"].unpack_from(data, 12)
    return _time_ns(s, data, 4), 16 + length


def stamp_ns(data: bytes) -> int:
    """header.stamp in ns of any message that starts with a std_msgs/Header."""
    return _time_ns(_structs(data), data, 4)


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
        value = _time_ns(self.s, self.data, self.pos)
        self.pos += 8
        return value


def joint_state(data: bytes) -> tuple[int, list[str], np.ndarray, np.ndarray, np.ndarray]:
    """(stamp ns, names, position, velocity, effort) of sensor_msgs/JointState."""
    stamp, pos = _header(data, _structs(data))
    cur = _Cursor(data, pos)
    names = cur.strings()
    return stamp, names, cur.doubles(), cur.doubles(), cur.doubles()


def float64_multi_array(data: bytes) -> np.ndarray:
    """``data`` of std_msgs/Float64MultiArray (the layout is read past: ros2_control's
    group controllers ignore it too)."""
    cur = _Cursor(data, 4)
    for _ in range(cur.uint32()):            # layout.dim: label, size, stride
        cur.string()
        cur.uint32()
        cur.uint32()
    cur.uint32()                             # layout.data_offset
    return cur.doubles()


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


class JointStateCodec:
    """sensor_msgs/JointState with fixed ``names`` and ``frame_id``, to and from CDR
    (little-endian out, either byte order in), as rclpy's (de)serializer would
    (cross-checked in the tests).

    The header's frame and the names are encoded once.  :meth:`encode` writes the
    stamp and the three arrays (each empty or of any length); :meth:`decode` reads a
    message with the same frame and names by comparing that block of bytes, padding
    masked out (rclpy's serializer leaves padding bytes uninitialised), and any other
    message with :func:`joint_state`.
    """

    def __init__(self, names: Sequence[str], frame_id: str = "") -> None:
        self.names = tuple(names)
        self._name_list = list(self.names)
        padding: set[int] = set()
        out = bytearray(b"\x00\x01\x00\x00") + bytes(8)          # encapsulation, stamp
        self._string(out, frame_id, padding)
        self._pad(out, 4, padding)
        block, block_padding = self.names_block()
        padding.update(len(out) + i for i in block_padding)
        out.extend(block)
        self._prefix = bytes(out)
        # frame and names, after the stamp, as one integer; padding bytes masked out
        self._mask = int.from_bytes(bytes(0 if i in padding else 0xFF
                                          for i in range(12, len(out))), "little")
        self._fixed = int.from_bytes(self._prefix[12:], "little") & self._mask

    def names_block(self) -> tuple[bytes, set[int]]:
        """The names as CDR (count, then each string), and the offsets of its padding
        bytes.  The block starts 4-aligned, so its layout is the same wherever it lies
        in a message (whatever the frame_id)."""
        out = bytearray(4)                     # a stand-in for the encapsulation header
        padding: set[int] = set()
        self._uint32(out, len(self.names), padding)
        for name in self.names:
            self._string(out, name, padding)
        return bytes(out[4:]), {i - 4 for i in padding}

    @staticmethod
    def _pad(out: bytearray, size: int, padding: set[int] | None = None) -> None:
        """Zero bytes up to the next multiple of ``size``; their offsets go to ``padding``."""
        pad = _align(len(out), size) - len(out)
        if padding is not None:
            padding.update(range(len(out), len(out) + pad))
        out.extend(bytes(pad))

    @classmethod
    def _uint32(cls, out: bytearray, value: int, padding: set[int] | None = None) -> None:
        cls._pad(out, 4, padding)
        out.extend(_LE["I"].pack(value))

    @classmethod
    def _string(cls, out: bytearray, text: str, padding: set[int]) -> None:
        encoded = text.encode("utf-8")
        cls._uint32(out, len(encoded) + 1, padding)
        out.extend(encoded)
        out.append(0)

    def encode(self, stamp_ns: int, position: Sequence[float] = (), velocity: Sequence[float] = (),
               effort: Sequence[float] = ()) -> bytes:
        """The serialized message stamped ``stamp_ns`` (>= 0)."""
        out = bytearray(self._prefix)
        _LE["iI"].pack_into(out, 4, *divmod(int(stamp_ns), 1_000_000_000))
        for values in (position, velocity, effort):
            self._uint32(out, len(values))
            if len(values):
                self._pad(out, 8)
                out.extend(np.asarray(values, dtype="<f8").tobytes())
        return bytes(out)

    def decode(self, data: bytes) -> tuple[int, list[str], np.ndarray, np.ndarray, np.ndarray]:
        """(stamp ns, names, position, velocity, effort), as :func:`joint_state`."""
        end = len(self._prefix)
        if data[1] != 1 or int.from_bytes(data[12:end], "little") & self._mask != self._fixed:
            return joint_state(data)
        cur = _Cursor(data, end)
        return (_time_ns(_LE, data, 4), self._name_list, cur.doubles(), cur.doubles(),
                cur.doubles())


class StampedEncoder:
    """A message made of a std_msgs/Header with a fixed ``frame_id`` and then ``count``
    float64 fields and nothing else, to CDR (little-endian) as rclpy's serializer writes
    it (cross-checked byte for byte in the tests, padding aside: ours is zero, rclpy's
    is left uninitialised): geometry_msgs/PoseStamped (7: position x y z, orientation
    x y z w), TwistStamped and WrenchStamped (6: linear/force x y z, angular/torque
    x y z), Vector3Stamped and PointStamped (3).

    The encapsulation header and the frame are laid out once; one ``struct`` call
    writes the stamp and the values (the simulator's 1 kHz topics build no message).
    """

    #: the field counts of the geometry_msgs types this layout fits
    COUNTS = {"geometry_msgs/msg/PoseStamped": 7, "geometry_msgs/msg/TwistStamped": 6,
              "geometry_msgs/msg/WrenchStamped": 6, "geometry_msgs/msg/Vector3Stamped": 3,
              "geometry_msgs/msg/PointStamped": 3}

    def __init__(self, count: int, frame_id: str = "") -> None:
        if count < 1:
            raise ValueError(f"a stamped message needs at least one float64, got {count}")
        self.count = count
        self.frame_id = frame_id
        out = bytearray(12)                      # encapsulation, stamp
        padding: set[int] = set()
        JointStateCodec._string(out, frame_id, padding)
        JointStateCodec._pad(out, 8, padding)
        self._frame = bytes(out[12:])            # frame length, text, NUL, padding to 8
        #: offsets of the padding bytes (zero here; rclpy leaves them uninitialised)
        self.padding = frozenset(padding)
        #: offset of the first float64
        self.values_at = len(out)
        self.size = len(out) + 8 * count
        self._struct = struct.Struct(f"<4siI{len(self._frame)}s{count}d")

    @classmethod
    def for_type(cls, type_name: str, frame_id: str = "") -> "StampedEncoder":
        """The encoder of one of :attr:`COUNTS`' types (``geometry_msgs/msg/PoseStamped``)."""
        try:
            return cls(cls.COUNTS[type_name], frame_id)
        except KeyError:
            raise ValueError(f"{type_name} is not a header followed by float64 fields only "
                             f"(known: {', '.join(cls.COUNTS)})") from None

    def pack(self, sec: int, nanosec: int, *values: float) -> bytes:
        """The serialized message stamped (``sec``, ``nanosec``) holding ``values`` (exactly
        ``count`` of them, in field order)."""
        return self._struct.pack(b"\x00\x01\x00\x00", sec, nanosec, self._frame, *values)

    def encode(self, stamp_ns: int, values: Sequence[float]) -> bytes:
        """The serialized message stamped ``stamp_ns`` (>= 0) holding ``values``."""
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        return self._struct.pack(b"\x00\x01\x00\x00", sec, nanosec, self._frame, *values)
