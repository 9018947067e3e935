"""The player node ``coop_player``: republishes a bag with its recorded timing.

Driven by an executor (a 1 ms timer publishes every message that is due), so tests can
spin it in-process next to their own nodes; the CLI spins it until done or SIGINT.
The playback clock maps bag time (the recorded log times) to wall time:
``bag_t = t_first + start_offset + rate * (wall - wall_start)``.  With ``clock`` on,
``/clock`` carries bag time (and the recorded ``/clock`` is not replayed).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import yaml
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rosgraph_msgs.msg import Clock

from .checks import RATE, START_DELAY, START_OFFSET, TICK
from .errors import BagError
from .qos import playback_qos
from .reader import open_bag
from .schemas import message_class
from .topics import absolute_topic, valid_topic

__all__ = ["Player", "parse_remaps", "NODE_NAME"]

NODE_NAME = "coop_player"


def parse_remaps(items: Iterable[str]) -> dict[str, str]:
    """``["old:=new", ...]`` -> {"/old": "/new"}; BagError unless both are valid topic names."""
    out = {}
    for item in items:
        if ":=" not in item:
            raise BagError(f"remap {item!r} is not of the form old:=new")
        old, new = item.split(":=", 1)
        if not old.strip() or not new.strip():
            raise BagError(f"remap {item!r} is not of the form old:=new")
        out[valid_topic(old, f"remap {item!r}")] = valid_topic(new, f"remap {item!r}")
    return out


@dataclass
class _Publication:
    log_time: int
    publisher: Any
    data: bytes


class Player(Node):
    """Replay ``bag`` (directory or .mcap) once.

    ``done`` turns true after the last message; ``published`` counts per output topic.
    Bad arguments (``start_offset`` beyond the bag's duration among them) raise
    BagError (naming the argument and its range) before the node exists; a parameter
    the node refuses (a ROS argument ``-p use_sim_time:=maybe``) raises BagError too.
    """

    def __init__(self, bag: str | Path, *, rate: float = 1.0, start_offset: float = 0.0,
                 topics: Iterable[str] | None = None, remap: dict[str, str] | None = None,
                 clock: bool = True, tick: float = 0.001, start_delay: float = 0.0,
                 node_name: str = NODE_NAME, **node_kwargs: Any) -> None:
        RATE.check("rate", rate)
        START_OFFSET.check("start_offset", start_offset)
        START_DELAY.check("start_delay", start_delay)
        TICK.check("tick", tick)
        wanted = None if topics is None else {valid_topic(t, "topics") for t in topics}
        remapped = {valid_topic(old, "remap"): valid_topic(new, "remap")
                    for old, new in (remap or {}).items()}
        self.bag = open_bag(bag)
        stats = self.bag.statistics
        length = stats.message_end_time - stats.message_start_time if stats.message_count else 0
        if round(start_offset * 1e9) > length:
            raise BagError(f"start_offset must be in [0, {length * 1e-9:.9g}] s (the duration "
                           f"of {self.bag.mcap_path}), got {start_offset}")
        try:
            super().__init__(node_name, **node_kwargs)
        except ParameterException as exc:    # e.g. --ros-args -p use_sim_time:=maybe
            raise BagError(f"{node_name}: bad parameter: {exc}") from None
        self.rate = float(rate)
        self.remap = remapped
        self._clock_pub = self.create_publisher(Clock, "/clock", 10) if clock else None
        publishers: dict[int, Any] = {}
        qos_of: dict[int, QoSProfile] = {}
        for cid, channel in self.bag.channels.items():
            topic = absolute_topic(channel.topic)
            if wanted is not None and topic not in wanted:
                continue
            if clock and topic == "/clock":
                continue
            type_name = self.bag.schemas[channel.schema_id].name
            try:
                profiles = yaml.safe_load(channel.metadata.get("offered_qos_profiles", "")) or []
            except yaml.YAMLError:
                profiles = []
            qos = playback_qos(profiles if isinstance(profiles, list) else [])
            qos_of[cid] = qos
            publishers[cid] = self.create_publisher(message_class(type_name),
                                                    self.remap.get(topic, topic), qos)
        self._queue: list[_Publication] = []
        first = None
        for cid, log_time, _pub, data in self.bag.raw_messages(None):
            first = log_time if first is None else min(first, log_time)
            if cid in publishers:
                self._queue.append(_Publication(log_time, publishers[cid], data))
        self._queue.sort(key=lambda p: p.log_time)
        self.first_time = first or 0
        self.start_time = self.first_time + int(round(start_offset * 1e9))
        # Latched topics: their last message before the offset is published at start.
        skipped = [p for p in self._queue if p.log_time < self.start_time]
        latched = {}
        for p in skipped:
            cid = next(c for c, pub in publishers.items() if pub is p.publisher)
            if qos_of[cid].durability == DurabilityPolicy.TRANSIENT_LOCAL:
                latched[cid] = _Publication(self.start_time, p.publisher, p.data)
        self._queue = list(latched.values()) + [p for p in self._queue if p.log_time >= self.start_time]
        self._next = 0
        self.published: dict[str, int] = {}
        self._wall_start: float | None = None
        self._start_delay = float(start_delay)
        self._created = time.perf_counter()
        self.done = not self._queue
        self._timer = self.create_timer(tick, self._tick)

    @property
    def message_count(self) -> int:
        """Messages this player will publish."""
        return len(self._queue)

    def bag_time(self, wall: float | None = None) -> int:
        """Current playback time in bag time (ns)."""
        wall = time.perf_counter() if wall is None else wall
        if self._wall_start is None:
            return self.start_time
        return self.start_time + int((wall - self._wall_start) * self.rate * 1e9)

    def _tick(self) -> None:
        wall = time.perf_counter()
        if self._wall_start is None:
            if wall - self._created < self._start_delay:
                return
            self._wall_start = wall
        now = self.bag_time(wall)
        queue = self._queue
        while self._next < len(queue) and queue[self._next].log_time <= now:
            item = queue[self._next]
            item.publisher.publish(item.data)
            topic = item.publisher.topic_name
            self.published[topic] = self.published.get(topic, 0) + 1
            self._next += 1
        if self._clock_pub is not None:
            stamp = min(now, queue[-1].log_time) if queue else now
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(stamp, 1_000_000_000)
            self._clock_pub.publish(msg)
        if self._next >= len(queue):
            self.done = True
            self._timer.cancel()
