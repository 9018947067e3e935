"""The recorder node ``coop_recorder``: subscribes (raw CDR) to the chosen topics and
writes them to a :class:`~coop_bag.writer.BagWriter` from a background thread.

- Topics: the graph contract (:data:`~coop_bag.topics.GRAPH_TOPICS`) from the start,
  plus every other topic that appears in the graph (polled every
  ``discovery_period``); or only the topics given.
- QoS: reliable unless a publisher is best effort; transient local when every
  publisher is (``joint_reference``); deep subscription queues (``queue_depth``) so
  bursts at 1 kHz are buffered in the middleware, not dropped.
- Taking: no executor callback per message.  Each topic is a
  :class:`~coop_ros.polled.PolledSubscription`, drained every :data:`POLL_PERIOD` by
  one timer, with the middleware's receive and source timestamps; the writer thread
  gets what one drain took as one batch, in the order received (the bag's order:
  what a lock-step replay sends first among messages of one log time).
- Log time: the receive time on the node's clock.  On the wall clock that is the
  middleware's receive timestamp; with ``use_sim_time`` it is the simulated time
  :class:`~coop_ros.timeline.Timeline` gives it from ``/clock``'s receive times (the
  Foxglove bridge's rule: the first tick at or after the message, so in lock-step a
  state is logged at its own stamp, what follows ``/clock`` in a step a period or a
  few later).  A message waits for that tick up to
  :data:`TICK_WAIT` s (then it takes the newest).  Publish time: the publisher's
  source timestamp (wall clock), as rosbag2 stores it.
- Serialisation to chunks and compression run on the writer thread.
  :meth:`Recorder.close` takes what is left, drains the queue and finishes the bag.
- What it missed (:mod:`coop_bag.losses`: stamp gaps on the step grid, the count
  against the simulator's ``steps``, the middleware's message-lost events) goes on
  its ``diagnostics`` (status ``coop_recorder``, every second), into its log, into the
  bag's custom data (``coop.lost_messages``, one line) and into the MCAP metadata
  record ``coop_bag.losses`` (per topic), which ``coop_bag info`` shows.
"""
from __future__ import annotations

import collections
import threading
import time
from pathlib import Path
from typing import Any, Iterable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from coop_model import schema
from coop_model.parameters import ParameterError
from coop_ros.diagnostics import DiagnosticsMessage, Throttle, heartbeat
from coop_ros.polled import PolledSubscription, reader_suffix
from coop_ros.timeline import Timeline, clock_ns

from .checks import DISCOVERY_PERIOD, QUEUE_DEPTH
from .errors import BagError
from .losses import LossCounter, describe, missed_count
from .metadata import LAW_KEY, LOSSES_KEY, LOSSES_RECORD
from .qos import qos_to_dict, recording_qos
from .schemas import message_class
from .topics import GRAPH_TOPICS, valid_topic
from .writer import DEFAULT_CHUNK_SIZE, BagWriter

__all__ = ["Recorder", "NODE_NAME", "SIMULATOR_STATUS", "POLL_PERIOD", "TICK_WAIT"]

NODE_NAME = "coop_recorder"
#: the simulator's diagnostics status, whose ``steps`` the losses are checked against
SIMULATOR_STATUS = "coop_sim"
#: wall seconds between two takes of every subscription
POLL_PERIOD = 0.002
#: wall seconds a message waits for the ``/clock`` tick that times it (``use_sim_time``)
TICK_WAIT = 0.2
CLOCK = "/clock"


class Recorder(Node):
    """Record topics into a new bag directory ``output``.

    ``topics=None`` records every topic of the graph.  ``law`` is stored as custom data
    ``coop.control_law`` (what ``coop_bag analyze`` names the run by);
    ``parameters_yaml``, the run's resolved parameter file (text), as the attachment
    ``parameters.yaml`` (the analysis's nominal model).  Bad arguments
    (topic names, a selection that ``exclude`` empties, queue depth, discovery period,
    and what :class:`BagWriter` checks) raise BagError before any file or ROS entity
    exists; a parameter the node refuses (a ROS argument ``-p use_sim_time:=maybe``)
    raises BagError and leaves no bag.  ``control_period`` (s) is the step grid of
    the loss count (the shipped parameters' by default).
    """

    def __init__(self, output: str | Path, *, topics: Iterable[str] | None = None,
                 law: str | None = None, custom_data: dict[str, str] | None = None,
                 use_sim_time: bool = False, compression: str = "zstd",
                 chunk_size: int = DEFAULT_CHUNK_SIZE, chunk_interval: float = 1.0,
                 queue_depth: int = 5000, discovery_period: float = 0.25,
                 exclude: Iterable[str] = (), node_name: str = NODE_NAME,
                 parameters_yaml: str | None = None, control_period: float | None = None,
                 **node_kwargs: Any) -> None:
        wanted = None if topics is None else {valid_topic(t, "topics") for t in topics}
        excluded = {valid_topic(t, "exclude") for t in exclude}
        if wanted is not None and not wanted - excluded:
            raise BagError(f"topics {sorted(wanted)} minus exclude {sorted(excluded)} leaves "
                           f"nothing to record: select at least one topic that is not excluded")
        QUEUE_DEPTH.check("queue_depth", queue_depth)
        DISCOVERY_PERIOD.check("discovery_period", discovery_period)
        if control_period is None:
            control_period = schema.defaults("/**")["control_period"]
        try:
            schema.lookup("/**", "control_period").check(control_period, source="control_period")
        except ParameterError as exc:
            raise BagError(str(exc)) from None
        self._losses = LossCounter(round(control_period * 1e9))
        custom = dict(custom_data or {})
        if law:
            custom[LAW_KEY] = law
        # Fails (BagError) before any ROS entity exists: exists / unwritable / disk full.
        self.writer = BagWriter(output, compression=compression, chunk_size=chunk_size,
                                chunk_interval=chunk_interval, custom_data=custom,
                                parameters_yaml=parameters_yaml)
        overrides = list(node_kwargs.pop("parameter_overrides", []))
        if use_sim_time:
            overrides.append(Parameter("use_sim_time", Parameter.Type.BOOL, True))
        try:
            super().__init__(node_name, parameter_overrides=overrides, **node_kwargs)
        except ParameterException as exc:    # e.g. --ros-args -p use_sim_time:=maybe
            self.writer.discard()
            raise BagError(f"{node_name}: bad parameter: {exc}") from None
        self._wanted = wanted
        self._exclude = excluded
        self._depth = int(queue_depth)
        self._sim_time = bool(use_sim_time)
        self._queue: collections.deque = collections.deque()    # batches (:meth:`_enqueue`)
        self._queued = self._dequeued = 0       # messages in, by the taking / writing thread
        self._subs: dict[str, PolledSubscription] = {}
        self._timeline = Timeline()
        self._clock_reader: PolledSubscription | None = None    # /clock when not recorded
        self._waiting: list[tuple[str, bytes, dict]] = []       # for their /clock tick
        self._last_tick = time.monotonic()
        self._lost_check = Throttle(0.1)
        self._channel: dict[str, int] = {}
        self._types: dict[str, str] = {}
        self._reliable: dict[str, bool] = {}
        self._fallback_qos: dict[str, list[dict[str, Any]]] = {}
        self._error: BagError | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._loss_report: dict[str, dict[str, int]] = {}      # the writer thread's, each second
        self._loss_refresh = Throttle(1.0)
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 100)
        self._diagnostics = DiagnosticsMessage(node_name, "recording")
        self._heartbeat = heartbeat(self, self._publish_diagnostics)
        for topic in GRAPH_TOPICS:
            if self._selected(topic.name):
                self._subscribe(topic.name, topic.type_name, True, topic.transient_local)
        if self._sim_time and not self._selected(CLOCK):
            self._clock_reader = PolledSubscription(self, message_class("rosgraph_msgs/msg/Clock"),
                                                    CLOCK, recording_qos(False, False, self._depth),
                                                    reader_suffix(CLOCK))
        self._discover()
        self._discovery_timer = self.create_timer(discovery_period, self._discover)
        self._poll_timer = self.create_timer(POLL_PERIOD, self._take)
        self._thread = threading.Thread(target=self._write_loop, name="coop_recorder_writer",
                                        daemon=True)
        self._thread.start()
        self.get_logger().info(f"recording to {self.writer.path}")

    # -- topics -------------------------------------------------------------------------
    def _selected(self, name: str) -> bool:
        if name in self._exclude:
            return False
        if self._wanted is not None:
            return name in self._wanted
        return not any(part.startswith("_") for part in name.split("/"))

    def _subscribe(self, name: str, type_name: str, reliable: bool, transient_local: bool) -> None:
        try:
            msg_type = message_class(type_name)
        except BagError as exc:
            self.get_logger().warning(f"not recording {name}: {exc}")
            self._types[name] = type_name
            return
        depth = 10 if transient_local else self._depth
        qos = recording_qos(reliable, transient_local, depth)
        self._fallback_qos[name] = [qos_to_dict(qos)]
        old = self._subs.pop(name, None)
        if old is not None:
            old.destroy()
        self._types[name] = type_name
        try:
            self._subs[name] = PolledSubscription(self, msg_type, name, qos, reader_suffix(name),
                                                  count_lost=True)
        except Exception as exc:  # noqa: BLE001 - e.g. a type clash in this process
            self.get_logger().warning(f"not recording {name} [{type_name}]: {exc}")
            return
        self._reliable[name] = reliable

    def _discover(self) -> None:
        """Subscribe to new topics; adapt QoS to the publishers now visible."""
        for name, types in self.get_topic_names_and_types():
            if not self._selected(name) or not types:
                continue
            publishers = self.get_publishers_info_by_topic(name)
            if not publishers:
                continue
            reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers)
            latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                          for p in publishers)
            known = self._types.get(name)
            if known is None:
                self._subscribe(name, types[0], reliable, latched)
                self.get_logger().info(f"recording {name} [{types[0]}]")
                continue
            if known not in types:
                continue
            if name in self._subs and self._reliable.get(name) and not reliable:
                self.get_logger().warning(f"{name}: best-effort publisher, re-subscribing best effort")
                self._subscribe(name, known, False, latched)

    def _channel_for(self, name: str) -> int:
        """Channel of ``name``, registered at its first message with the QoS its
        publishers offer (the same list goes to metadata.yaml, as rosbag2 does)."""
        channel = self._channel.get(name)
        if channel is None:
            try:
                offered = [qos_to_dict(p.qos_profile) for p in self.get_publishers_info_by_topic(name)]
            except Exception:  # noqa: BLE001 - context shutting down: use the subscription's
                offered = []
            channel = self.writer.add_topic(name, self._types[name],
                                            offered or self._fallback_qos[name])
            self._channel[name] = channel
        return channel

    # -- taking -------------------------------------------------------------------------
    def _take(self, final: bool = False) -> None:
        """Every subscription's new messages to the writer thread as one batch, in the
        order they were received, with their log and publish times (module
        docstring); ``final``: the messages still waiting for a tick take the newest."""
        taken = [(name, sub.take_all()) for name, sub in list(self._subs.items())]
        if self._lost_check.ready() or final:
            for name, sub in list(self._subs.items()):
                lost = sub.lost()
                if lost:
                    self._losses.dds_lost(name, lost)
        if not self._sim_time:
            self._enqueue([(info["received_timestamp"], name, data, info["received_timestamp"],
                            info["source_timestamp"]) for name, items in taken for data, info in items])
            return
        ticks = self._clock_reader.take_all() if self._clock_reader is not None else \
            next((items for name, items in taken if name == CLOCK), [])
        timeline = self._timeline
        if ticks:
            timeline.extend([(info["received_timestamp"], clock_ns(data)) for data, info in ticks])
            self._last_tick = time.monotonic()
        covered = timeline.received[-1] if timeline.received else None
        settle = final or time.monotonic() - self._last_tick > TICK_WAIT
        waiting = self._waiting + [(name, data, info) for name, items in taken for data, info in items]
        self._waiting, ready = [], []
        for name, data, info in waiting:
            received = info["received_timestamp"]
            if settle or covered is not None and received <= covered:
                ready.append((received, name, data, timeline.at(received), info["source_timestamp"]))
            else:                               # its tick has not come yet
                self._waiting.append((name, data, info))
        self._enqueue(ready)

    def _enqueue(self, batch: list[tuple[int, str, bytes, int, int]]) -> None:
        """(received, topic, data, log time, publish time) of each message, to the
        writer in the order received."""
        if batch:
            batch.sort(key=lambda item: item[0])
            self._queued += len(batch)
            self._queue.append(batch)

    # -- writing ------------------------------------------------------------------------
    def _write_loop(self) -> None:
        queue = self._queue
        while True:
            try:
                batch = queue.popleft()
            except IndexError:
                if self._stop.is_set():
                    return
                if self._loss_refresh.ready():
                    self._loss_report = self._losses.report()
                time.sleep(0.002)
                with self._lock:
                    if self._error is None and not self.writer.closed:
                        try:
                            self.writer.maybe_flush()
                        except BagError as exc:
                            self._fail(exc)
                continue
            self._dequeued += len(batch)
            if self._error is not None:
                continue
            with self._lock:
                try:
                    channel_for, write = self._channel_for, self.writer.write
                    for _, name, data, log_time, publish_time in batch:
                        write(channel_for(name), data, log_time, publish_time)
                except BagError as exc:
                    self._fail(exc)
                    continue
            message = self._losses.message
            for _, name, data, _, _ in batch:
                message(name, data)
                if name == "/diagnostics":
                    self._checkpoint(data)

    def _checkpoint(self, data: bytes) -> None:
        """The simulator's step count and stamp from its diagnostics (:mod:`coop_bag.losses`)."""
        try:
            message = deserialize_message(data, DiagnosticArray)
        except Exception:  # noqa: BLE001 - a malformed message is recorded, not checked
            return
        for status in message.status:
            if status.name == SIMULATOR_STATUS:
                steps = next((kv.value for kv in status.values if kv.key == "steps"), None)
                if steps is not None and steps.isdigit():
                    stamp = message.header.stamp
                    self._losses.checkpoint(stamp.sec * 1_000_000_000 + stamp.nanosec, int(steps))

    def _publish_diagnostics(self) -> None:
        report = self._loss_report
        missed = {topic: missed_count(entry) for topic, entry in report.items()}
        values = {"messages": str(sum(self.message_counts().values())), "pending": str(self.pending),
                  "missed": str(sum(missed.values())), "lost_check": describe(report),
                  **{f"missed{topic.replace('/', '_')}": str(count) for topic, count in missed.items()}}
        if self._error is not None:
            level, message = DiagnosticStatus.ERROR, f"recording stopped: {self._error}"
        elif any(missed.values()):
            level, message = DiagnosticStatus.WARN, describe(report)
        else:
            level, message = DiagnosticStatus.OK, f"recording to {self.writer.path}"
        self._pub_diag.publish(self._diagnostics.fill(self.get_clock().now().to_msg(), level,
                                                      message, values))

    def _fail(self, exc: BagError) -> None:
        self._error = exc
        self.get_logger().error(f"recording stopped: {exc}")

    @property
    def error(self) -> BagError | None:
        """The write error that stopped recording, if any (e.g. disk full)."""
        return self._error

    @property
    def pending(self) -> int:
        """Messages received but not yet written."""
        return self._queued - self._dequeued + len(self._waiting)

    def message_counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        with self._lock:
            return self.writer.topic_counts()

    def silent_topics(self) -> list[str]:
        """The topics selected by name (``topics``, not excluded) of which no message
        was written so far, sorted; none when every topic is recorded."""
        if self._wanted is None:
            return []
        counts = self.message_counts()
        return sorted(t for t in self._wanted - self._exclude if not counts.get(t))

    @property
    def losses(self) -> dict[str, dict[str, int]]:
        """What the recording missed, per topic (:meth:`coop_bag.losses.LossCounter.report`;
        final once closed)."""
        return self._loss_report

    def close(self) -> dict[str, Any]:
        """Stop subscribing, write what is queued, finish the bag with what it missed;
        returns its metadata."""
        self._discovery_timer.cancel()
        self._poll_timer.cancel()
        self._heartbeat.cancel()
        self._take(final=True)
        for sub in [*self._subs.values(), *([self._clock_reader] if self._clock_reader else [])]:
            sub.destroy()
        self._subs.clear()
        self._clock_reader = None
        self._stop.set()
        self._thread.join()
        self._loss_report = report = self._losses.report()
        line = describe(report)
        with self._lock:
            if self._error is None and not self.writer.closed:
                self.writer.custom_data[LOSSES_KEY] = line
                self.writer.add_metadata(LOSSES_RECORD, {
                    topic: " ".join(f"{k}={v}" for k, v in entry.items()) for topic, entry in report.items()})
            document = self.writer.close()
        log = self.get_logger().warning if self._losses.total() else self.get_logger().info
        log(f"bag {self.writer.path} closed: {self.writer.message_count} messages; {line}")
        return document

    def destroy_node(self) -> None:
        """Close the bag (if still open) and destroy the node."""
        if not self.writer.closed:
            self.close()
        super().destroy_node()
