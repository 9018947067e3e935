"""Test-side ROS helpers: a probe node recording topics of an in-process graph, and
small converters from messages to arrays.  Used by the node and graph tests."""
from __future__ import annotations

from typing import Any, Callable, Iterable

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Log
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


class Probe(Node):
    """Records ``joint_states``, ``effort_commands``, ``diagnostics`` (by status name)
    and the log lines on ``/rosout``; with ``publish_efforts`` it can also publish
    effort commands of its own (``effort_publisher``)."""

    def __init__(self, context, name: str = "test_probe", publish_efforts: bool = False,
                 **kwargs: Any) -> None:
        super().__init__(name, context=context, **kwargs)
        self.joint_states: list[JointState] = []
        self.effort_commands: list[JointState] = []
        self.diagnostics: dict[str, list[dict[str, str]]] = {}
        self.log: list[Log] = []
        self.create_subscription(JointState, "joint_states", self.joint_states.append, RELIABLE)
        self.create_subscription(JointState, "effort_commands", self.effort_commands.append, RELIABLE)
        self.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics, RELIABLE)
        self.create_subscription(Log, "/rosout", self.log.append, RELIABLE)
        self.effort_publisher = (self.create_publisher(JointState, "effort_commands", RELIABLE)
                                 if publish_efforts else None)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            self.diagnostics.setdefault(status.name, []).append(
                {kv.key: kv.value for kv in status.values})

    def last_diagnostics(self, name: str) -> dict[str, str]:
        return self.diagnostics[name][-1]

    def log_lines(self, node_name: str) -> list[str]:
        return [entry.msg for entry in self.log if entry.name == node_name]


def probe_factory(store: list, **kwargs: Any) -> Callable:
    """An ``InProcessGraph`` extra-node factory that keeps the probe in ``store``."""

    def factory(context):
        probe = Probe(context, **kwargs)
        store.append(probe)
        return probe
    return factory


def effort_command(names, efforts, stamp: int) -> JointState:
    """An effort command (JointState with names and efforts) stamped ``stamp`` ns."""
    msg = JointState(name=list(names), effort=[float(e) for e in efforts])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
    return msg


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def arrays(messages: Iterable[JointState], field: str) -> np.ndarray:
    return np.array([list(getattr(m, field)) for m in messages], dtype=float)
