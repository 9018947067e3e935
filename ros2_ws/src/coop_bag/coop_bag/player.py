"""The player node ``coop_player``: republishes a bag with its recorded timing, or in
lock-step with a consumer.

Driven by an executor, so tests can spin it in-process next to their own nodes; the
CLI spins it until done or SIGINT.

**Timed** (the default, as rosbag2's player): a 1 ms timer publishes every message
that is due.  The playback clock maps bag time (the recorded log times) to wall time:
``bag_t = t_first + start_offset + rate * (wall - wall_start)``.  With ``clock`` on,
``/clock`` carries bag time (and the recorded ``/clock`` is not replayed).

**Lock-step** (``lock_step=True``): the same messages in the same order (log time, then
file order: a state's wrist wrenches before it, as the simulator publishes them), but
after each ``joint_states`` message the player waits for the consumer's answer, a
message on ``answer_topic`` (``/effort_commands``, not replayed) whose header stamp is
that state's, before it publishes what follows; so a slow or loaded consumer misses
nothing.  ``/clock`` carries the log time of what goes out (published whenever it
advances).  The player starts once ``start_delay`` has passed and a consumer is there
(a subscriber on ``joint_states`` and a publisher on the answer topic; it logs what it
waits for every 5 s).  The first message of each latched (transient-local) topic, the
``joint_reference`` among them, goes out before the first state, whenever it was
logged: in a lock-step run the simulator steps only once its controller holds the
reference, but a recorder may take a latched message a period or two late (the
history that DDS delivers once the recorder's subscription matches), and a consumer
replayed the states first would wait for it forever.  An answer that does not come
within ``answer_timeout`` wall
seconds ends the replay: ``failure`` names the state.  No busy wait: an answer
publishes what follows from its callback, and a watchdog timer (at most every 50 ms)
checks the timeout.
"""
from __future__ import annotations

import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import yaml
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from coop_model import cdr

from .checks import ANSWER_TIMEOUT, RATE, START_DELAY, START_OFFSET, TICK
from .errors import BagError
from .qos import playback_qos
from .reader import open_bag
from .schemas import message_class
from .topics import absolute_topic, valid_topic

__all__ = ["Player", "parse_remaps", "NODE_NAME", "STATE_TOPIC", "ANSWER_TOPIC",
           "DEFAULT_ANSWER_TIMEOUT"]

NODE_NAME = "coop_player"
#: lock-step: the topic the replay is paced on, the default topic of the answers, and
#: the default wait for one answer [s]
STATE_TOPIC = "/joint_states"
ANSWER_TOPIC = "/effort_commands"
DEFAULT_ANSWER_TIMEOUT = 5.0
#: lock-step: log what the player waits for this often [s]; the watchdog's longest period [s]
WAIT_LOG_PERIOD = 5.0
WATCHDOG_PERIOD = 0.05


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
    #: lock-step: the header stamp [ns] of a joint_states message (None for the others)
    state: int | None = None


def _latched_first(queue: list[_Publication], latched: set) -> list[_Publication]:
    """Lock-step: the first message of each latched topic (``latched``: its publishers)
    moved before the first state, stamped with its log time (module docstring)."""
    first = next((i for i, p in enumerate(queue) if p.state is not None), None)
    if first is None:
        return queue
    seen = {p.publisher for p in queue[:first] if p.publisher in latched}
    head, tail = list(queue[:first]), []
    for p in queue[first:]:
        if p.publisher in latched and p.publisher not in seen:
            seen.add(p.publisher)
            head.append(_Publication(queue[first].log_time, p.publisher, p.data))
        else:
            tail.append(p)
    return head + tail


class Player(Node):
    """Replay ``bag`` (directory or .mcap) once, timed or (``lock_step``) paced on the
    consumer's answers (see the module docstring).

    ``done`` turns true after the last message (in lock-step: and its answers), or on a
    lock-step ``failure`` (a one-line reason naming the unanswered state; None while
    all is well); ``published`` counts per output topic; ``states`` and ``answered``
    count the lock-step replay's joint states and the answers taken; ``wall_s`` is the
    replay's wall time once done.  Bad arguments (``start_offset`` beyond the bag's
    duration among them; in lock-step a bag or a topic selection without
    ``joint_states``, a ``rate`` other than 1, the answer topic among the replayed
    ones) raise BagError (naming the argument and its range) before the node exists; a
    parameter the node refuses (a ROS argument ``-p use_sim_time:=maybe``) raises
    BagError too, as does ``use_sim_time`` true (the player is the clock).
    """

    def __init__(self, bag: str | Path, *, rate: float = 1.0, start_offset: float = 0.0,
                 topics: Iterable[str] | None = None, remap: dict[str, str] | None = None,
                 clock: bool = True, tick: float = 0.001, start_delay: float = 0.0,
                 lock_step: bool = False, answer_topic: str = ANSWER_TOPIC,
                 answer_timeout: float = DEFAULT_ANSWER_TIMEOUT,
                 node_name: str = NODE_NAME, **node_kwargs: Any) -> None:
        RATE.check("rate", rate)
        START_OFFSET.check("start_offset", start_offset)
        START_DELAY.check("start_delay", start_delay)
        TICK.check("tick", tick)
        wanted = None if topics is None else {valid_topic(t, "topics") for t in topics}
        remapped = {valid_topic(old, "remap"): valid_topic(new, "remap")
                    for old, new in (remap or {}).items()}
        answer = None
        if lock_step:
            answer = self._check_lock_step(rate, answer_topic, answer_timeout, wanted, remapped)
        self.bag = open_bag(bag)
        stats = self.bag.statistics
        length = stats.message_end_time - stats.message_start_time if stats.message_count else 0
        if round(start_offset * 1e9) > length:
            raise BagError(f"start_offset must be in [0, {length * 1e-9:.9g}] s (the duration "
                           f"of {self.bag.mcap_path}), got {start_offset}")
        if lock_step:
            self._check_states(start_offset)
        try:
            super().__init__(node_name, **node_kwargs)
        except ParameterException as exc:    # e.g. --ros-args -p use_sim_time:=maybe
            raise BagError(f"{node_name}: bad parameter: {exc}") from None
        if self.get_parameter("use_sim_time").value:
            self.destroy_node()
            raise BagError(f"{node_name} paces the bag on the wall clock and publishes /clock "
                           f"itself: use_sim_time:=true would wait for a /clock that never "
                           f"comes; leave it false")
        self.rate = float(rate)
        self.remap = remapped
        self.lock_step = bool(lock_step)
        self._clock_pub = self.create_publisher(Clock, "/clock", 10) if clock else None
        publishers: dict[int, Any] = {}
        qos_of: dict[int, QoSProfile] = {}
        for cid, channel in self.bag.channels.items():
            topic = absolute_topic(channel.topic)
            if wanted is not None and topic not in wanted:
                continue
            if clock and topic == "/clock":
                continue
            if topic == answer:          # lock-step: the consumer publishes it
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
        states = set(self.bag.channel_ids([STATE_TOPIC])) if lock_step else set()
        self._queue: list[_Publication] = []
        first = None
        for cid, log_time, _pub, data in self.bag.raw_messages(None):
            first = log_time if first is None else min(first, log_time)
            if cid in publishers:
                self._queue.append(_Publication(log_time, publishers[cid], data,
                                                self._state_stamp(data) if cid in states else None))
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
        if lock_step:
            self._queue = _latched_first(self._queue, {publishers[c] for c, q in qos_of.items()
                                                      if q.durability == DurabilityPolicy.TRANSIENT_LOCAL})
        self._next = 0
        self.published: dict[str, int] = {}
        self._wall_start: float | None = None
        self._start_delay = float(start_delay)
        self._created = time.perf_counter()
        self.done = not self._queue
        self.failure: str | None = None
        self.wall_s: float | None = None
        self.states = sum(p.state is not None for p in self._queue)
        self.answered = 0
        if not lock_step:
            self._timer = self.create_timer(tick, self._tick)
            return
        # lock-step
        self.answer_topic = answer
        self.answer_timeout = float(answer_timeout)
        self._state_publishers = [publishers[c] for c in states if c in publishers]
        self._awaiting: _Publication | None = None
        self._waiting_since = 0.0
        self._clock_ns = -1
        self._last_wait_log: tuple[float, str] | None = None
        recorded = [self.bag.channels[c] for c in sorted(self.bag.channel_ids([answer]))]
        answer_type = (message_class(self.bag.schemas[recorded[0].schema_id].name) if recorded
                       else JointState)      # the recorded type, or effort_commands'
        self._answers = self.create_subscription(
            answer_type, answer, self._on_answer,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        self._timer = self.create_timer(max(0.001, min(WATCHDOG_PERIOD, self.answer_timeout / 4)),
                                        self._watchdog)

    # --------------------------------------------------------------- lock-step checks
    @staticmethod
    def _check_lock_step(rate: float, answer_topic: str, answer_timeout: float,
                         wanted: set[str] | None, remapped: dict[str, str]) -> str:
        """The answer topic (absolute) of valid lock-step arguments; else BagError."""
        ANSWER_TIMEOUT.check("answer_timeout", answer_timeout)
        if rate != 1.0:
            raise BagError(f"rate: a lock-step replay goes at the pace of the consumer's answers; "
                           f"give no rate (got {rate})")
        answer = valid_topic(answer_topic, "answer_topic")
        if answer == STATE_TOPIC:
            raise BagError(f"answer_topic: {answer} is the topic the replay is paced on; "
                           f"the answers come on another one (default {ANSWER_TOPIC})")
        if wanted is not None and STATE_TOPIC not in wanted:
            raise BagError(f"topics: a lock-step replay is paced on {STATE_TOPIC}; "
                           f"the selection must include it")
        if wanted is not None and answer in wanted:
            raise BagError(f"topics: {answer} is the answer topic: in lock-step the consumer "
                           f"publishes it and the player does not replay it")
        if answer in remapped.values():
            raise BagError(f"remap: {answer} is the answer topic; nothing may be replayed onto it")
        return answer

    def _check_states(self, start_offset: float) -> None:
        """BagError unless the bag holds a joint_states message at or after the offset."""
        states = self.bag.channel_ids([STATE_TOPIC])
        counts = dict(getattr(self.bag.statistics, "channel_message_counts", {}) or {})
        if not states or not sum(int(counts.get(c, 0)) for c in states):
            raise BagError(f"{self.bag.mcap_path}: no {STATE_TOPIC} messages, which a lock-step "
                           f"replay is paced on (replay it timed, without --lock-step)")
        start = self.bag.statistics.message_start_time + int(round(start_offset * 1e9))
        if not any(log_time >= start for _, log_time, _, _ in self.bag.raw_messages([STATE_TOPIC])):
            raise BagError(f"start_offset {start_offset}: no {STATE_TOPIC} message at or after it "
                           f"in {self.bag.mcap_path}")

    def _state_stamp(self, data: bytes) -> int:
        try:
            return cdr.stamp_ns(data)
        except (ValueError, IndexError, struct.error):
            raise BagError(f"{self.bag.mcap_path}: a {STATE_TOPIC} message without a readable "
                           f"header stamp") from None

    # ------------------------------------------------------------------------ common
    @property
    def message_count(self) -> int:
        """Messages this player will publish."""
        return len(self._queue)

    def bag_time(self, wall: float | None = None) -> int:
        """Current playback time in bag time (ns); in lock-step, the log time of the
        newest message published."""
        if self.lock_step:
            return max(self._clock_ns, self.start_time)
        wall = time.perf_counter() if wall is None else wall
        if self._wall_start is None:
            return self.start_time
        return self.start_time + int((wall - self._wall_start) * self.rate * 1e9)

    def _publish(self, item: _Publication) -> None:
        item.publisher.publish(item.data)
        topic = item.publisher.topic_name
        self.published[topic] = self.published.get(topic, 0) + 1

    def _publish_clock(self, stamp: int) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(stamp, 1_000_000_000)
        self._clock_pub.publish(msg)

    def _finish(self) -> None:
        self.done = True
        self._timer.cancel()
        if self._wall_start is not None:
            self.wall_s = time.perf_counter() - self._wall_start

    # ------------------------------------------------------------------------- timed
    def _tick(self) -> None:
        wall = time.perf_counter()
        if self._wall_start is None:
            if wall - self._created < self._start_delay:
                return
            self._wall_start = wall
        now = self.bag_time(wall)
        queue = self._queue
        while self._next < len(queue) and queue[self._next].log_time <= now:
            self._publish(queue[self._next])
            self._next += 1
        if self._clock_pub is not None:
            self._publish_clock(min(now, queue[-1].log_time) if queue else now)
        if self._next >= len(queue):
            self._finish()

    # --------------------------------------------------------------------- lock-step
    def _waiting_for(self) -> str:
        """What the start still waits for ('' once a consumer is there)."""
        missing = []
        if not any(p.get_subscription_count() for p in self._state_publishers):
            names = sorted({p.topic_name for p in self._state_publishers})
            missing.append(f"a subscriber on {', '.join(names)}")
        if not self._answers.get_publisher_count():
            missing.append(f"a publisher on {self.answer_topic}")
        return " and ".join(missing)

    def _watchdog(self) -> None:
        """Before the start: start once the delay has passed and a consumer is there.
        Then: end the replay when the awaited answer is overdue."""
        if self.done:
            return
        wall = time.perf_counter()
        if self._wall_start is None:
            if wall - self._created < self._start_delay:
                return
            missing = self._waiting_for()
            if missing:
                last = self._last_wait_log
                if last is None or last[1] != missing or wall - last[0] >= WAIT_LOG_PERIOD:
                    self.get_logger().info(f"lock-step: waiting for a consumer: {missing}")
                    self._last_wait_log = (wall, missing)
                return
            self.get_logger().info(f"lock-step: consumer found; replaying {self.states} states, "
                                   f"each answered on {self.answer_topic}")
            self._wall_start = wall
            self._advance()
            return
        awaiting = self._awaiting
        if awaiting is not None and wall - self._waiting_since > self.answer_timeout:
            gone = ("" if self._answers.get_publisher_count()
                    else " (nothing publishes on it any more)")
            self.failure = (f"no answer on {self.answer_topic}{gone} to the {STATE_TOPIC} message "
                            f"stamped {awaiting.state * 1e-9:.9f} s (state {self.answered + 1} of "
                            f"{self.states}) within {self.answer_timeout:g} s; replay stopped "
                            f"after {self.answered} answered states")
            self.get_logger().error(self.failure)
            self._awaiting = None
            self._finish()

    def _advance(self) -> None:
        """Publish from the cursor on, up to and including the next state (then wait
        for its answer), or to the end."""
        queue, clock = self._queue, self._clock_pub
        while self._next < len(queue):
            item = queue[self._next]
            self._next += 1
            if clock is not None and item.log_time > self._clock_ns:
                self._clock_ns = item.log_time
                self._publish_clock(item.log_time)
            if item.state is not None:
                self._awaiting, self._waiting_since = item, time.perf_counter()
                self._publish(item)
                return
            self._publish(item)
        self._finish()

    def _on_answer(self, data: bytes) -> None:
        awaiting = self._awaiting
        if awaiting is None or self.done:
            return
        try:
            stamp = cdr.stamp_ns(data)
        except (ValueError, IndexError, struct.error):
            return                       # not stamped: no answer to any state
        if stamp != awaiting.state:
            return                       # an answer to another (earlier) state
        self._awaiting = None
        self.answered += 1
        self._advance()
