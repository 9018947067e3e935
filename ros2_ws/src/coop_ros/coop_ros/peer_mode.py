"""The simulator and the controller must run the same ``mode`` (lock_step or
real_time, docs/architecture.md §4); each reads the other's from its ``diagnostics``
status (key ``mode``) and reports a mismatch on its own."""
from __future__ import annotations

import time
from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from . import topics

__all__ = ["PeerMode", "UNSEEN", "READ_PERIOD"]

#: ``peer_mode`` until the peer's diagnostics are seen
UNSEEN = "unseen"
#: wall seconds between two reads of the peer's diagnostics once its mode is known: the
#: messages come as raw bytes and are decoded only then (a 1 kHz node must not pay a
#: deserialization for every diagnostics message of the graph)
READ_PERIOD = 1.0


class PeerMode:
    """The ``mode`` the node ``peer`` reports, against ``own_mode`` of node ``own``.

    Subscribes ``diagnostics`` on ``node``; on a new mismatch logs one error line and
    calls ``on_change()`` (the node publishes its diagnostics).  ``peer_mode`` is the
    value for the owner's diagnostics (key ``peer_mode``), ``mismatch`` and
    ``message`` what the owner's status says (level ERROR)."""

    def __init__(self, node: Node, own: str, own_mode: str, peer: str,
                 on_change: Callable[[], None], eager: Callable[[], bool] = lambda: False) -> None:
        self._node, self._own, self._own_mode, self._peer = node, own, own_mode, peer
        #: the peer's node name (its status name on diagnostics)
        self.peer_node = peer
        self._on_change, self._eager = on_change, eager
        self._peer_bytes = peer.encode()
        self._next_read = 0.0
        self.peer_mode = UNSEEN
        #: the peer's newest diagnostics values (key -> value), read as READ_PERIOD says
        #: (at every message while ``eager()``)
        self.values: dict[str, str] = {}
        node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_bytes,
                                 topics.STREAM_QOS, raw=True)

    def _on_bytes(self, data: bytes) -> None:
        if self._peer_bytes not in data:
            return
        now = time.monotonic()
        if self.peer_mode != UNSEEN and now < self._next_read and not self._eager():
            return
        self._next_read = now + READ_PERIOD
        self._on_diagnostics(deserialize_message(data, DiagnosticArray))

    @property
    def mismatch(self) -> bool:
        return self.peer_mode not in (UNSEEN, self._own_mode)

    @property
    def message(self) -> str:
        return (f"mode mismatch: {self._own} runs {self._own_mode}, {self._peer} runs {self.peer_mode}; "
                f"set parameter 'mode' to the same value on both nodes (read-only: at launch, "
                f"-p mode:=lock_step or -p mode:=real_time)")

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name != self._peer:
                continue
            self.values = {kv.key: kv.value for kv in status.values}
            mode = self.values.get("mode")
            if mode is None or mode == self.peer_mode:
                continue
            self.peer_mode = mode
            if self.mismatch:
                self._node.get_logger().error(self.message)
                self._on_change()
