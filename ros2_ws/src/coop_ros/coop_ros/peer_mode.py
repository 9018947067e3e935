"""The simulator and the controller must run the same ``mode`` (lock_step or
real_time, docs/architecture.md §4); each reads the other's from its ``diagnostics``
status (key ``mode``) and reports a mismatch on its own."""
from __future__ import annotations

from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from . import topics

__all__ = ["PeerMode", "UNSEEN"]

#: ``peer_mode`` until the peer's diagnostics are seen
UNSEEN = "unseen"


class PeerMode:
    """The ``mode`` the node ``peer`` reports, against ``own_mode`` of node ``own``.

    Subscribes ``diagnostics`` on ``node``; on a new mismatch logs one error line and
    calls ``on_change()`` (the node publishes its diagnostics).  ``peer_mode`` is the
    value for the owner's diagnostics (key ``peer_mode``), ``mismatch`` and
    ``message`` what the owner's status says (level ERROR)."""

    def __init__(self, node: Node, own: str, own_mode: str, peer: str,
                 on_change: Callable[[], None]) -> None:
        self._node, self._own, self._own_mode, self._peer = node, own, own_mode, peer
        self._on_change = on_change
        self.peer_mode = UNSEEN
        #: the peer's newest diagnostics values (key -> value)
        self.values: dict[str, str] = {}
        node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics,
                                 topics.STREAM_QOS)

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
