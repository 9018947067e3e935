"""What the simulator does with incoming effort commands (ROS-free).

:class:`CommandGate` checks each command, from its serialized bytes, before it can
touch the plant: that it is a JointState at all, joint names and order, size, finite
values, and its stamp against the state it must answer.  Rejected commands are
counted by reason and never applied.

:class:`Fallback` decides the torque when no valid command is there: the last valid
command is held for ``hold_timeout`` seconds of simulated time, then the arms are
braked: ``tau = tau_g(q) - B qd`` with the simulator's own (true) gravity torques and
a damping B, a controlled stop that neither drops nor squeezes the object.

:class:`GroupCommandGate` checks ros2_control's group commands
(std_msgs/Float64MultiArray, :mod:`coop_model.group_interface`) the same way, except
for the stamp they do not carry: size and finite values.
"""
from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from numba import njit

from coop_model import cdr
from coop_model.cdr import align
from coop_model.group_interface import GroupOrder

__all__ = ["CommandRejected", "CommandGate", "GroupCommandGate", "Fallback", "REJECTION_REASONS"]

#: Reasons a command is rejected, as counted and reported on ``diagnostics``.
REJECTION_REASONS = ("joint_names", "size", "non_finite", "stale", "future", "malformed")


class CommandRejected(ValueError):
    """An effort command that must not be applied; ``reason`` is one of REJECTION_REASONS.

    The detail is only formatted when the exception is printed: a storm of junk is
    rejected cheaply and logged at most once a second.  Printing never fails:
    a detail that cannot be formatted is replaced by the error that stopped it."""

    def __init__(self, reason: str, detail: Callable[[], str]) -> None:
        super().__init__(reason)
        self.reason = reason
        self._detail = detail

    def __str__(self) -> str:
        try:
            detail = self._detail()
        except Exception as exc:  # the bytes were junk: say so rather than fail in a log line
            detail = f"(not decodable: {type(exc).__name__}: {exc})"
        return f"{self.reason}: {detail}"


#: what :func:`_scan` finds in a serialized command
_OK, _NAMES, _SIZE, _NON_FINITE, _MALFORMED, _BIG_ENDIAN = range(6)
_REASONS = {_NAMES: "joint_names", _SIZE: "size", _NON_FINITE: "non_finite", _MALFORMED: "malformed"}


@njit(cache=True)
def _u32(buf: np.ndarray, pos: int) -> int:
    return (np.int64(buf[pos]) | (np.int64(buf[pos + 1]) << 8) | (np.int64(buf[pos + 2]) << 16)
            | (np.int64(buf[pos + 3]) << 24))


@njit(cache=True)
def _scan(buf: np.ndarray, names_block: np.ndarray, names_mask: np.ndarray, n: int) -> tuple[int, int, int]:
    """(code, stamp ns, effort offset) of a little-endian CDR sensor_msgs/JointState
    in ``buf`` (uint8): the names compared with ``names_block`` (the expected name
    sequence as CDR, a 4-aligned block whose padding ``names_mask`` hides), the
    effort count with n, the efforts for finiteness.  Compiled, so that a storm of
    junk costs the simulator little more than DDS's own take."""
    size = buf.size
    if size < 24:
        return _MALFORMED, 0, 0
    if buf[0] != 0 or buf[1] > 1:           # not a plain CDR encapsulation
        return _MALFORMED, 0, 0
    if buf[1] == 0:
        return _BIG_ENDIAN, 0, 0
    sec = _u32(buf, 4)
    if sec >= 1 << 31:
        sec -= 1 << 32
    stamp = sec * 1_000_000_000 + _u32(buf, 8)
    frame = _u32(buf, 12)
    if frame < 1 or 16 + frame > size:
        return _MALFORMED, stamp, 0
    pos = align(16 + frame, 4)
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
            pos = align(pos, 4)
            if pos + 4 > size:
                return _MALFORMED, stamp, 0
            pos += 4 + _u32(buf, pos)
            if pos > size:
                return _MALFORMED, stamp, 0
    effort_at, effort_count = 0, 0
    for _ in range(3):                      # position, velocity, effort: the last one stays
        pos = align(pos, 4)
        if pos + 4 > size:
            return _MALFORMED, stamp, 0
        count = _u32(buf, pos)
        pos += 4
        if count:
            pos = align(pos, 8)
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
        self._last_bad: tuple[str, bytes, int, int, int] | None = None
        # compile (or load) the scanner now, not on the first command
        _scan(np.frombuffer(codec.encode(0, effort=np.zeros(len(self.joint_names))), np.uint8),
              self._names_block, self._names_mask, len(self.joint_names))

    def check(self, data: bytes, oldest_ns: int, newest_ns: int,
              repeat_ns: int = -1) -> tuple[int, np.ndarray] | None:
        """(stamp ns, torque) of the command in ``data`` if it is valid for a state
        stamped in [oldest_ns, newest_ns] (lock-step: both the current state's
        stamp); None for a valid repeat of the command stamped ``repeat_ns`` (already
        applied; not counted); else CommandRejected (counted)."""
        verdict, stamp_ns, torque = self._judge(data, oldest_ns, newest_ns, repeat_ns)
        if verdict == "ok":
            return stamp_ns, torque
        if verdict == "repeat":
            return None
        self.rejected[verdict] += 1
        raise self._rejection(verdict, data, stamp_ns, oldest_ns, newest_ns)

    def newest_valid(self, messages: Sequence[bytes], oldest_ns: int, newest_ns: int,
                     repeat_ns: int = -1) -> tuple[int, int, np.ndarray] | None:
        """The newest valid command among ``messages`` (oldest first) as (its index,
        stamp ns, torque), or None.  Each message is judged and counted as
        :meth:`check` would, without raising: a storm's junk costs a scan and a
        count each (:meth:`last_rejection` describes the newest one, for a log line)."""
        best = None
        for index, data in enumerate(messages):
            verdict, stamp_ns, torque = self._judge(data, oldest_ns, newest_ns, repeat_ns)
            if verdict == "ok":
                best = (index, stamp_ns, torque)
            elif verdict != "repeat":
                self.rejected[verdict] += 1
                self._last_bad = (verdict, data, stamp_ns, oldest_ns, newest_ns)
        return best

    def last_rejection(self) -> CommandRejected | None:
        """The newest command :meth:`newest_valid` rejected, as the CommandRejected
        :meth:`check` raises for it, or None."""
        return None if self._last_bad is None else self._rejection(*self._last_bad)

    def _judge(self, data: bytes, oldest_ns: int, newest_ns: int,
               repeat_ns: int) -> tuple[str, int, np.ndarray | None]:
        """("ok", stamp, torque), ("repeat", stamp, None) or (a rejection reason,
        stamp, None): names, size and finiteness first, then the stamp."""
        n = len(self.joint_names)
        code, stamp_ns, detail = _scan(np.frombuffer(data, np.uint8), self._names_block, self._names_mask, n)
        torque = None
        if code == _BIG_ENDIAN:             # rare: decoded the slow way
            reason, stamp_ns, torque = self._judge_decoded(data)
        else:
            reason = _REASONS.get(code)
            if reason is None:
                torque = np.frombuffer(data, "<f8", n, detail).astype(float)
        if reason is None:
            if stamp_ns == repeat_ns:
                return "repeat", stamp_ns, None
            reason = "stale" if stamp_ns < oldest_ns else "future" if stamp_ns > newest_ns else None
        return (reason, stamp_ns, None) if reason else ("ok", stamp_ns, torque)

    def _judge_decoded(self, data: bytes) -> tuple[str | None, int, np.ndarray | None]:
        """(reason or None, stamp, torque) of a command read by the generic decoder."""
        try:
            stamp_ns, names, _, _, efforts = cdr.joint_state(data)
        except (ValueError, IndexError, UnicodeDecodeError, struct.error):
            return "malformed", 0, None
        torque = np.asarray(efforts, dtype=float)
        if tuple(names) != self.joint_names:
            return "joint_names", stamp_ns, None
        if torque.shape != (len(self.joint_names),):
            return "size", stamp_ns, None
        if not np.isfinite(torque).all():
            return "non_finite", stamp_ns, None
        return None, stamp_ns, torque

    def _rejection(self, reason: str, data: bytes, stamp_ns: int, oldest_ns: int,
                   newest_ns: int) -> CommandRejected:
        """The exception for a rejected command; its detail is decoded when printed."""
        details = {
            "malformed": lambda: f"{len(data)} bytes that are not a JointState",
            "joint_names": lambda: f"expected {list(self.joint_names)}, got {cdr.joint_state(data)[1]}",
            "size": lambda: f"expected {len(self.joint_names)} efforts, got {cdr.joint_state(data)[4].size}",
            "non_finite": lambda: f"efforts {cdr.joint_state(data)[4].tolist()}",
            "stale": lambda: f"stamp {stamp_ns} ns older than {oldest_ns} ns",
            "future": lambda: (f"stamp {stamp_ns} ns later than the state {newest_ns} ns" if newest_ns >= 0 else
                               f"stamp {stamp_ns} ns, but this simulator has published no state yet "
                               f"(another simulator's state answered?)"),
        }
        return CommandRejected(reason, details[reason])


@dataclass
class GroupCommandGate:
    """Validates serialized group commands (std_msgs/Float64MultiArray CDR, one effort
    per joint in ``order``) and counts what it rejects, with CommandGate's reasons."""

    order: GroupOrder
    rejected: Counter = field(default_factory=Counter)

    def __post_init__(self) -> None:
        self._last_bad: CommandRejected | None = None

    def newest_valid(self, messages: Sequence[bytes]) -> np.ndarray | None:
        """The torque (the project's joint order) of the newest valid command among
        ``messages`` (oldest first), or None; each invalid one is counted."""
        best = None
        for data in messages:
            try:
                best = self._judge(data)
            except CommandRejected as exc:
                self.rejected[exc.reason] += 1
                self._last_bad = exc
        return best

    def last_rejection(self) -> CommandRejected | None:
        """The newest command :meth:`newest_valid` rejected, or None."""
        return self._last_bad

    def _judge(self, data: bytes) -> np.ndarray:
        n = len(self.order.joints)
        try:
            values = cdr.float64_multi_array(data)
        except (ValueError, IndexError, UnicodeDecodeError, struct.error):
            raise CommandRejected("malformed", lambda: f"{len(data)} bytes that are not a "
                                                       f"Float64MultiArray") from None
        if values.shape != (n,):
            raise CommandRejected("size", lambda: f"expected {n} efforts (joints "
                                                  f"{list(self.order.joints)}), got {values.size}")
        if not np.isfinite(values).all():
            shown = values.tolist()
            raise CommandRejected("non_finite", lambda: f"efforts {shown}")
        return self.order.from_group(values)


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
        if hold:
            self.braking = False
            return self.last_command
        return self.brake(qd, gravity_torque())

    def brake(self, qd: np.ndarray, gravity_torque: np.ndarray) -> np.ndarray:
        """The braking torque ``tau_g(q) - B qd`` (not a missed command by itself)."""
        self.braking = True
        return gravity_torque - self.brake_damping * qd
