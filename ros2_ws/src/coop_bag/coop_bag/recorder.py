"""The recorder node ``coop_recorder``: subscribes (raw CDR) to the chosen topics and
writes them to a :class:`~coop_bag.writer.BagWriter` from a background thread.

- Topics: the graph contract (:data:`~coop_bag.topics.GRAPH_TOPICS`) from the start,
  plus every other topic that appears in the graph (polled every
  ``discovery_period``); or only the topics given.
- QoS: reliable unless a publisher is best effort; transient local when every
  publisher is (``joint_reference``); deep subscription queues (``queue_depth``) so
  bursts at 1 kHz are buffered in the middleware, not dropped.
- Log time: the node's clock (simulation time with ``use_sim_time``); publish time:
  the same (rclpy hands raw subscription callbacks no message info under the events
  executor, so the publisher's source timestamp is not available here).
- The callbacks only append to a queue; serialisation to chunks and compression run
  on the writer thread.  :meth:`Recorder.close` drains the queue and finishes the bag.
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
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from coop_model import schema
from coop_model.parameters import ParameterError
from coop_ros.diagnostics import DiagnosticsMessage, Throttle, heartbeat

from .checks import DISCOVERY_PERIOD, QUEUE_DEPTH
from .errors import BagError
from .losses import LossCounter, describe, missed_count
from .metadata import LAW_KEY, LOSSES_KEY, LOSSES_RECORD
from .qos import qos_to_dict, recording_qos
from .schemas import message_class
from .topics import GRAPH_TOPICS, valid_topic
from .writer import DEFAULT_CHUNK_SIZE, BagWriter

__all__ = ["Recorder", "NODE_NAME", "SIMULATOR_STATUS"]

NODE_NAME = "coop_recorder"
#: the simulator's diagnostics status, whose ``steps`` the losses are checked against
SIMULATOR_STATUS = "coop_sim"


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
        self._queue: collections.deque = collections.deque()
        self._subs: dict[str, Any] = {}
        self._channel: dict[str, int] = {}
        self._types: dict[str, str] = {}
        self._reliable: dict[str, bool] = {}
        self._fallback_qos: dict[str, list[dict[str, Any]]] = {}
        self._received = collections.Counter()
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
        self._discover()
        self._discovery_timer = self.create_timer(discovery_period, self._discover)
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
        queue_append = self._queue.append
        now = self.get_clock().now

        def callback(data: bytes) -> None:
            queue_append((name, data, now().nanoseconds))

        old = self._subs.pop(name, None)
        if old is not None:
            self.destroy_subscription(old)
        self._types[name] = type_name
        losses = self._losses

        def lost(info) -> None:
            losses.dds_lost(name, info.total_count_change)
        try:
            self._subs[name] = self.create_subscription(
                msg_type, name, callback, qos, raw=True,
                event_callbacks=SubscriptionEventCallbacks(message_lost=lost))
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

    # -- writing ------------------------------------------------------------------------
    def _write_loop(self) -> None:
        queue = self._queue
        while True:
            try:
                name, data, log_time = queue.popleft()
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
            if self._error is not None:
                continue
            with self._lock:
                try:
                    self.writer.write(self._channel_for(name), data, log_time)
                except BagError as exc:
                    self._fail(exc)
                    continue
            self._losses.message(name, data)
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
        return len(self._queue)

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
        for sub in list(self._subs.values()):
            self.destroy_subscription(sub)
        self._subs.clear()
        self._discovery_timer.cancel()
        self._heartbeat.cancel()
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
