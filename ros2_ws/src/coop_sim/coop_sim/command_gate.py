"""What the simulator does with incoming effort commands (ROS-free).

:class:`CommandGate` checks each command, from its serialized bytes, before it can
touch the plant: that it is a JointState at all, joint names and order, size, finite
values, and its stamp against the state it must answer.  Rejected commands are
counted by reason and never applied.

:class:`Fallback` decides the torque when no valid command is there: the last valid
command is held for ``hold_timeout`` seconds of simulated time, then the arms are
braked: ``tau = tau_g(q) - B qd`` with the simulator's own (true) gravity torques and
a damping B, a controlled stop that neither drops nor squeezes the object.
"""
from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from numba import njit

from coop_model import cdr

__all__ = ["CommandRejected", "CommandGate", "Fallback", "REJECTION_REASONS"]

#: Reasons a command is rejected, as counted and reported on ``diagnostics``.
REJECTION_REASONS = ("joint_names", "size", "non_finite", "stale", "future", "malformed")


class CommandRejected(ValueError):
    """An effort command that must not be applied; ``reason`` is one of REJECTION_REASONS.

    The detail is only formatted when the exception is printed: a storm of junk is
    rejected at a few us each and logged at most once a second."""

    def __init__(self, reason: str, detail: Callable[[], str]) -> None:
        super().__init__(reason)
        self.reason = reason
        self._detail = detail

    def __str__(self) -> str:
        return f"{self.reason}: {self._detail()}"


#: what :func:`_scan` finds in a serialized command
_OK, _NAMES, _SIZE, _NON_FINITE, _MALFORMED, _BIG_ENDIAN = range(6)
_REASONS = {_NAMES: "joint_names", _SIZE: "size", _NON_FINITE: "non_finite", _MALFORMED: "malformed"}


@njit(cache=True)
def _u32(buf: np.ndarray, pos: int) -> int:
    return (np.int64(buf[pos]) | (np.int64(buf[pos + 1]) << 8) | (np.int64(buf[pos + 2]) << 16)
            | (np.int64(buf[pos + 3]) << 24))


@njit(cache=True)
def _aligned(pos: int, size: int) -> int:
    """Next CDR offset aligned to ``size`` (alignment counts from byte 4)."""
    return pos + (size - (pos - 4) % size) % size


@njit(cache=True)
def _scan(buf: np.ndarray, names_block: np.ndarray, names_mask: np.ndarray, n: int) -> tuple[int, int, int]:
    """(code, stamp ns, effort offset) of a little-endian CDR sensor_msgs/JointState
    in ``buf`` (uint8): the names compared with ``names_block`` (the expected name
    sequence as CDR, a 4-aligned block whose padding ``names_mask`` hides), the
    effort count with n, the efforts for finiteness.  About 1 us, so that a storm of
    junk costs the simulator little more than DDS's own take."""
    size = buf.size
    if size < 24:
        return _MALFORMED, 0, 0
    if buf[1] != 1:
        return _BIG_ENDIAN, 0, 0
    sec = _u32(buf, 4)
    if sec >= 1 << 31:
        sec -= 1 << 32
    stamp = sec * 1_000_000_000 + _u32(buf, 8)
    frame = _u32(buf, 12)
    if frame < 1 or 16 + frame > size:
        return _MALFORMED, stamp, 0
    pos = _aligned(16 + frame, 4)
    block = names_block.size
    names_ok = pos + block <= size
    if names_ok:
        for i in range(block):
            if (buf[pos + i] ^ names_block[i]) & names_mask[i]:
                names_ok = False
                break
    if names_ok:
        pos += block
    else:                                   # walk the names to tell junk from garbage
        if pos + 4 > size:
            return _MALFORMED, stamp, 0
        count = _u32(buf, pos)
        pos += 4
        if count > size:
            return _MALFORMED, stamp, 0
        for _ in range(count):
            pos = _aligned(pos, 4)
            if pos + 4 > size:
                return _MALFORMED, stamp, 0
            pos += 4 + _u32(buf, pos)
            if pos > size:
                return _MALFORMED, stamp, 0
    effort_at, effort_count = 0, 0
    for _ in range(3):                      # position, velocity, effort: the last one stays
        pos = _aligned(pos, 4)
        if pos + 4 > size:
            return _MALFORMED, stamp, 0
        count = _u32(buf, pos)
        pos += 4
        if count:
            pos = _aligned(pos, 8)
            if pos + 8 * count > size:
                return _MALFORMED, stamp, 0
        effort_at, effort_count = pos, count
        pos += 8 * count
    if not names_ok:
        return _NAMES, stamp, 0
    if effort_count != n:
        return _SIZE, stamp, effort_count
    efforts = buf[effort_at:effort_at + 8 * n].view(np.float64)
    for i in range(n):
        if not np.isfinite(efforts[i]):
            return _NON_FINITE, stamp, effort_at
    return _OK, stamp, effort_at


@dataclass
class CommandGate:
    """Validates serialized effort commands (sensor_msgs/JointState CDR) and counts
    what it rejects."""

    joint_names: tuple[str, ...]
    rejected: Counter = field(default_factory=Counter)

    def __post_init__(self) -> None:
        codec = cdr.JointStateCodec(self.joint_names)
        block, padding = codec.names_block()
        self._names_block = np.frombuffer(block, np.uint8)
        self._names_mask = np.array([0 if i in padding else 0xFF for i in range(len(block))], np.uint8)
        self._last_bad: tuple[bytes, int, int] | None = None

    def check(self, data: bytes, oldest_ns: int, newest_ns: int,
              repeat_ns: int = -1) -> tuple[int, np.ndarray] | None:
        """(stamp ns, torque) of the command in ``data`` if it is valid for a state
        stamped in [oldest_ns, newest_ns] (lock-step: both the current state's
        stamp); None for a valid repeat of the command stamped ``repeat_ns`` (already
        applied; not counted); else CommandRejected (counted)."""
        try:
            stamp_ns, torque = self._check(data)
            if stamp_ns == repeat_ns:
                return None
            if stamp_ns < oldest_ns:
                raise CommandRejected("stale", lambda: f"stamp {stamp_ns} ns older than {oldest_ns} ns")
            if stamp_ns > newest_ns:
                raise CommandRejected("future", lambda: f"stamp {stamp_ns} ns later than the state {newest_ns} ns")
            return stamp_ns, torque
        except CommandRejected as exc:
            self.rejected[exc.reason] += 1
            raise

    def newest_valid(self, messages: Sequence[bytes], oldest_ns: int, newest_ns: int,
                     repeat_ns: int = -1) -> tuple[int, int, np.ndarray] | None:
        """The newest valid command among ``messages`` (oldest first) as (its index,
        stamp ns, torque), or None.  Each message is judged and counted as
        :meth:`check` would, without raising: a storm's junk costs a scan (~1 us) and a
        count each (:meth:`last_rejection` describes the newest one, for a log line)."""
        n, best = len(self.joint_names), None
        for index, data in enumerate(messages):
            code, stamp_ns, detail = _scan(np.frombuffer(data, np.uint8), self._names_block, self._names_mask, n)
            if code == _BIG_ENDIAN:         # rare: the slow way
                try:
                    checked = self.check(data, oldest_ns, newest_ns, repeat_ns)
                except CommandRejected:
                    self._last_bad = (data, oldest_ns, newest_ns)
                    continue
                if checked is not None:
                    best = (index, *checked)
                continue
            reason = _REASONS.get(code)
            if reason is None and stamp_ns != repeat_ns:
                reason = "stale" if stamp_ns < oldest_ns else "future" if stamp_ns > newest_ns else None
                if reason is None:
                    best = (index, stamp_ns, np.frombuffer(data, "<f8", n, detail).astype(float))
                    continue
            if reason is not None:
                self.rejected[reason] += 1
                self._last_bad = (data, oldest_ns, newest_ns)
        return best

    def last_rejection(self) -> CommandRejected | None:
        """The newest command :meth:`newest_valid` rejected, as the CommandRejected
        :meth:`check` raises for it (not counted again), or None."""
        if self._last_bad is None:
            return None
        data, oldest_ns, newest_ns = self._last_bad
        try:
            CommandGate(self.joint_names).check(data, oldest_ns, newest_ns)
        except CommandRejected as exc:
            return exc
        return None

    def _check(self, data: bytes) -> tuple[int, np.ndarray]:
        """(stamp ns, torque) of a well-formed command (names, size, finite), else
        CommandRejected."""
        n = len(self.joint_names)
        code, stamp_ns, detail = _scan(np.frombuffer(data, np.uint8), self._names_block, self._names_mask, n)
        if code == _BIG_ENDIAN:             # rare: decoded the slow way, then the same checks
            return self._check_decoded(data)
        if code == _MALFORMED:
            raise CommandRejected("malformed", lambda: f"{len(data)} bytes that are not a JointState")
        if code == _NAMES:
            raise CommandRejected("joint_names", lambda: f"expected {list(self.joint_names)}, "
                                                         f"got {cdr.joint_state(data)[1]}")
        if code == _SIZE:
            raise CommandRejected("size", lambda: f"expected {n} efforts, got {detail}")
        torque = np.frombuffer(data, "<f8", n, detail).astype(float)
        if code == _NON_FINITE:
            raise CommandRejected("non_finite", lambda: f"efforts {torque.tolist()}")
        return stamp_ns, torque

    def _check_decoded(self, data: bytes) -> tuple[int, np.ndarray]:
        try:
            stamp_ns, names, _, _, efforts = cdr.joint_state(data)
        except (ValueError, IndexError, UnicodeDecodeError, struct.error):
            raise CommandRejected("malformed", lambda: f"{len(data)} bytes that are not a JointState") from None
        if tuple(names) != self.joint_names:
            raise CommandRejected("joint_names", lambda: f"expected {list(self.joint_names)}, got {names}")
        torque = np.asarray(efforts, dtype=float)
        if torque.shape != (len(self.joint_names),):
            raise CommandRejected("size", lambda: f"expected {len(self.joint_names)} efforts, got {torque.size}")
        if not np.isfinite(torque).all():
            raise CommandRejected("non_finite", lambda: f"efforts {torque.tolist()}")
        return stamp_ns, torque


@dataclass
class Fallback:
    """Hold the last valid command for ``hold_timeout`` s, then brake with damping B."""

    hold_timeout: float
    brake_damping: np.ndarray
    last_command: np.ndarray | None = None
    last_command_time: float = 0.0
    missed: int = 0
    braking: bool = False

    def accept(self, torque: np.ndarray, t: float) -> None:
        """A valid command arrived at simulated time t."""
        self.last_command = torque
        self.last_command_time = t
        self.braking = False

    def torque(self, t: float, qd: np.ndarray, gravity_torque: Callable[[], np.ndarray],
               force_brake: bool = False) -> np.ndarray:
        """The torque to apply at time t without a fresh command (counts a miss);
        ``gravity_torque()`` is only evaluated when braking."""
        self.missed += 1
        hold = (self.last_command is not None and not force_brake
                and t - self.last_command_time <= self.hold_timeout)
        self.braking = not hold
        if hold:
            return self.last_command
        return gravity_torque() - self.brake_damping * qd
