"""Diagnostics and logging on hot paths."""
from __future__ import annotations

import time
from typing import Callable, Mapping

#: wall seconds between two diagnostics of an idle node (one waiting for its peers)
HEARTBEAT_PERIOD = 1.0

__all__ = ["DiagnosticsMessage", "Throttle", "heartbeat", "HEARTBEAT_PERIOD"]


class DiagnosticsMessage:
    """A diagnostic_msgs/DiagnosticArray holding one status, built once and refilled
    (refilling the values costs a fraction of building the KeyValues, which matters
    on a 1 kHz loop)."""

    def __init__(self, name: str, hardware_id: str) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        self._status = DiagnosticStatus(name=name, hardware_id=hardware_id)
        self._array = DiagnosticArray(status=[self._status])
        self._keys: tuple[str, ...] = ()
        self._pairs: list = []

    def fill(self, stamp, level: bytes, message: str, values: Mapping[str, str]):
        """The message with this stamp, level, message and ``values`` as KeyValues."""
        keys = tuple(values)
        if keys != self._keys:
            from diagnostic_msgs.msg import KeyValue
            self._pairs = [KeyValue(key=key) for key in keys]
            self._status.values = self._pairs
            self._keys = keys
        for pair, value in zip(self._pairs, values.values()):
            pair.value = value
        self._status.level, self._status.message = level, message
        self._array.header.stamp = stamp
        return self._array


class Throttle:
    """At most one ``ready()`` per ``period`` wall seconds.  For log lines on hot paths:
    rclpy's own ``throttle_duration_sec`` inspects the caller's source on every call,
    which a storm of bad messages turns into the bottleneck."""

    def __init__(self, period: float = 1.0) -> None:
        self.period = float(period)
        self._next = 0.0

    def ready(self) -> bool:
        now = time.monotonic()
        if now < self._next:
            return False
        self._next = now + self.period
        return True


def heartbeat(node, publish: Callable[[], None], period: float = HEARTBEAT_PERIOD):
    """A wall-clock timer that calls ``publish`` every ``period`` s, so that a node whose
    diagnostics follow its work (states, goals) still shows on ``diagnostics`` while it
    waits: it runs on the steady clock, whatever ``use_sim_time`` says."""
    from rclpy.clock import Clock, ClockType
    return node.create_timer(period, publish, clock=Clock(clock_type=ClockType.STEADY_TIME))
