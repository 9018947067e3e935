"""What the simulator does with incoming effort commands (ROS-free).

:class:`CommandGate` checks each command before it can touch the plant: joint names
and order, size, finite values, and its stamp against the state it must answer.
Rejected commands are counted by reason and never applied.

:class:`Fallback` decides the torque when no valid command is there: the last valid
command is held for ``hold_timeout`` seconds of simulated time, then the arms are
braked: ``tau = tau_g(q) - B qd`` with the simulator's own (true) gravity torques and
a damping B, a controlled stop that neither drops nor squeezes the object.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

__all__ = ["CommandRejected", "CommandGate", "Fallback", "REJECTION_REASONS"]

#: Reasons a command is rejected, as counted and reported on ``diagnostics``.
REJECTION_REASONS = ("joint_names", "size", "non_finite", "stale", "future", "malformed")


class CommandRejected(ValueError):
    """An effort command that must not be applied; ``reason`` is one of REJECTION_REASONS."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass
class CommandGate:
    """Validates effort commands and counts what it rejects."""

    joint_names: tuple[str, ...]
    rejected: Counter = field(default_factory=Counter)

    def check(self, names: Sequence[str], efforts: Sequence[float], stamp_ns: int,
              oldest_ns: int, newest_ns: int) -> np.ndarray:
        """The command's torque if it is valid for a state stamped in
        [oldest_ns, newest_ns] (lock-step: both the current state's stamp), else
        CommandRejected (counted)."""
        try:
            return self._check(names, efforts, stamp_ns, oldest_ns, newest_ns)
        except CommandRejected as exc:
            self.rejected[exc.reason] += 1
            raise

    def _check(self, names, efforts, stamp_ns, oldest_ns, newest_ns) -> np.ndarray:
        if tuple(names) != self.joint_names:
            raise CommandRejected("joint_names", f"expected {list(self.joint_names)}, got {list(names)}")
        torque = np.asarray(efforts, dtype=float)
        if torque.shape != (len(self.joint_names),):
            raise CommandRejected("size", f"expected {len(self.joint_names)} efforts, got {torque.size}")
        if not np.isfinite(torque).all():
            raise CommandRejected("non_finite", f"efforts {torque.tolist()}")
        if stamp_ns < oldest_ns:
            raise CommandRejected("stale", f"stamp {stamp_ns} ns older than {oldest_ns} ns")
        if stamp_ns > newest_ns:
            raise CommandRejected("future", f"stamp {stamp_ns} ns later than the state {newest_ns} ns")
        return torque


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
