"""The recorder node ``coop_recorder``: subscribes (raw CDR) to the chosen topics and
hands them to a :class:`~coop_bag.writer.BagWriter` in a process of its own
(:mod:`coop_bag.writer_process`).

- Topics: the graph contract (:data:`~coop_bag.topics.GRAPH_TOPICS`) from the start,
  plus every other topic that appears in the graph (polled every
  ``discovery_period``); or only the topics given.
- QoS: reliable unless a publisher is best effort; transient local when every
  publisher is (``joint_reference``); deep subscription queues (``queue_depth``) so
  bursts at 1 kHz are buffered in the middleware, not dropped.
- Taking: no executor callback per message.  Each topic is a
  :class:`~coop_ros.polled.PolledSubscription`, drained every :data:`POLL_PERIOD` by
  one timer, with the middleware's receive and source timestamps; the writer process
  gets what one drain took as one batch, in the order received (the bag's order:
  what a lock-step replay sends first among messages of one log time).
- Log time: the receive time.  On the wall clock that is the middleware's receive
  timestamp; with ``use_sim_time`` it is the simulated time
  :class:`~coop_ros.timeline.Timeline` gives it from ``/clock``'s receive times (the
  Foxglove bridge's rule: the first tick at or after the message, so in lock-step a
  state is logged at its own stamp, what follows ``/clock`` in a step a period or a
  few later).  A message waits for that tick up to
  :data:`TICK_WAIT` s (then it takes the newest).  Publish time: the publisher's
  source timestamp (wall clock), as rosbag2 stores it.  The node itself keeps no
  ``/clock`` subscription of rclpy's (an executor callback every step): its timers
  run on the steady clock, and its diagnostics carry the newest simulated time.
- Serialisation to chunks, compression and the loss count run in the writer
  process, off this process's interpreter lock (a graph in one process keeps its
  speed).  :meth:`Recorder.close` takes what is left, waits for the writer to write
  it and finishes the bag.
- What it missed (:mod:`coop_bag.losses`: stamp gaps on the step grid, the count
  against the simulator's ``steps``, the middleware's message-lost events) goes on
  its ``diagnostics`` (status ``coop_recorder``, every second), into its log, into the
  bag's custom data (``coop.lost_messages``, one line) and into the MCAP metadata
  record ``coop_bag.losses`` (per topic), which ``coop_bag info`` shows.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Iterable

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.exceptions import ParameterException
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.time import Time
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from coop_model import schema
from coop_model.parameters import ParameterError
from coop_ros.diagnostics import DiagnosticsMessage, Throttle, heartbeat
from coop_ros.native_take import NativeTaker
from coop_ros.polled import PolledSubscription, reader_suffix
from coop_ros.timeline import Timeline, clock_ns

from .checks import DISCOVERY_PERIOD, QUEUE_DEPTH
from .errors import BagError
from .losses import describe, missed_count
from .metadata import LAW_KEY
from .qos import qos_to_dict, recording_qos
from .schemas import message_class
from .topics import GRAPH_TOPICS, valid_topic
from .writer import DEFAULT_CHUNK_SIZE
from .writer_process import WriterProcess

__all__ = ["Recorder", "NODE_NAME", "SIMULATOR_STATUS", "POLL_PERIOD", "TICK_WAIT"]

NODE_NAME = "coop_recorder"
#: the simulator's diagnostics status, whose ``steps`` the losses are checked against
SIMULATOR_STATUS = "coop_sim"
#: wall seconds between two takes of every subscription (each take is one compiled call;
#: at 1 kHz ten messages a topic wait in the middleware, far below ``queue_depth``)
POLL_PERIOD = 0.01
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
        custom = dict(custom_data or {})
        if law:
            custom[LAW_KEY] = law
        # Fails (BagError) before any ROS entity exists: exists / unwritable / disk full.
        self._bag = WriterProcess(output, period_ns=round(control_period * 1e9),
                                  compression=compression, chunk_size=chunk_size,
                                  chunk_interval=chunk_interval, custom_data=custom,
                                  parameters_yaml=parameters_yaml)
        self.path = self._bag.path
        try:
            super().__init__(node_name, **node_kwargs)
        except ParameterException as exc:    # e.g. --ros-args -p use_sim_time:=maybe
            self._bag.discard()
            raise BagError(f"{node_name}: bad parameter: {exc}") from None
        self._wanted = wanted
        self._exclude = excluded
        self._depth = int(queue_depth)
        # ``--ros-args -p use_sim_time:=true`` means what use_sim_time=True does
        self._sim_time = bool(use_sim_time) or self.get_parameter("use_sim_time").value
        self._queued = 0                        # messages handed to the writer process
        self._subs: dict[str, PolledSubscription] = {}
        self._timeline = Timeline()
        self._clock_reader: PolledSubscription | None = None    # /clock when not recorded
        self._waiting = np.zeros((0, 5), dtype=np.int64)        # rows for their /clock tick
        self._waiting_blob = b""
        self._topic_ids: dict[str, int] = {}
        self._topic_names: list[str] = []
        self._last_tick = time.monotonic()
        self._lost_check = Throttle(0.1)
        self._announced: set[int] = set()       # topic ids registered with the writer
        self._types: dict[str, str] = {}
        self._reliable: dict[str, bool] = {}
        self._fallback_qos: dict[str, list[dict[str, Any]]] = {}
        self._error_logged = False
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 100)
        self._diagnostics = DiagnosticsMessage(node_name, "recording")
        for topic in GRAPH_TOPICS:
            if self._selected(topic.name):
                self._subscribe(topic.name, topic.type_name, True, topic.transient_local)
        if self._sim_time and not self._selected(CLOCK):
            self._clock_reader = PolledSubscription(self, message_class("rosgraph_msgs/msg/Clock"),
                                                    CLOCK, recording_qos(False, False, self._depth),
                                                    reader_suffix(CLOCK))
        try:
            self._bag.wait_open()       # the writer process has started meanwhile
        except BagError:
            self.destroy_node()
            raise
        self._taker = NativeTaker()
        self._taker.take([], [])        # compiled (or loaded from the cache) now, not mid-run
        self._discover()
        self._heartbeat = heartbeat(self, self._publish_diagnostics)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._discovery_timer = self.create_timer(discovery_period, self._discover, clock=steady)
        self._poll_timer = self.create_timer(POLL_PERIOD, self._take, clock=steady)
        self.get_logger().info(f"recording to {self.path}")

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

    def _announce(self, topic_id: int) -> None:
        """Register a topic with the writer at its first message, with the QoS its
        publishers offer (the same list goes to metadata.yaml, as rosbag2 does)."""
        name = self._topic_names[topic_id]
        try:
            offered = [qos_to_dict(p.qos_profile) for p in self.get_publishers_info_by_topic(name)]
        except Exception:  # noqa: BLE001 - context shutting down: use the subscription's
            offered = []
        self._bag.add_topic(topic_id, name, self._types[name], offered or self._fallback_qos[name])
        self._announced.add(topic_id)

    # -- taking -------------------------------------------------------------------------
    def _topic_id(self, name: str | None) -> int:
        """The writer's id of topic ``name`` (-1: the ``/clock`` read only for timing)."""
        if name is None:
            return -1
        topic_id = self._topic_ids.get(name)
        if topic_id is None:
            topic_id = self._topic_ids[name] = len(self._topic_names)
            self._topic_names.append(name)
        return topic_id

    def _take(self, final: bool = False) -> None:
        """Every subscription's new messages to the writer as one batch, in the order
        they were received, with their log and publish times (module docstring), taken
        in one compiled call (:class:`~coop_ros.native_take.NativeTaker`); ``final``:
        the messages still waiting for a tick take the newest."""
        readers: list[tuple[str | None, PolledSubscription]] = list(self._subs.items())
        if self._clock_reader is not None:
            readers.append((None, self._clock_reader))
        blob, rows = self._taker.take([reader.address for _, reader in readers],
                                      [reader.depth for _, reader in readers])
        ids = np.array([self._topic_id(name) for name, _ in readers] or [-1], dtype=np.int64)
        rows[:, 0] = ids[rows[:, 0]]
        if self._lost_check.ready() or final:
            for name, sub in list(self._subs.items()):
                lost = sub.lost()
                if lost:
                    self._bag.dds_lost(name, lost)
        if self._sim_time:
            blob, rows, log = self._timed(blob, rows, final)
        else:
            log = rows[:, 4]
        self._enqueue(blob, rows, log)

    def _timed(self, blob: bytes, rows: np.ndarray, final: bool) -> tuple[bytes, np.ndarray, np.ndarray]:
        """With ``use_sim_time``: the ``/clock`` ticks among ``rows`` extend the
        timeline; the messages whose tick has come (all with ``final`` or after
        :data:`TICK_WAIT` s without one), with those that waited for theirs, and their
        log times; the rest wait."""
        clock = self._topic_ids[CLOCK] if CLOCK in self._subs else -1
        timeline = self._timeline
        ticks = rows[rows[:, 0] == clock]
        if len(ticks):
            timeline.extend([(received, clock_ns(blob[offset:offset + length]))
                             for _, offset, length, _, received in ticks.tolist()])
            self._last_tick = time.monotonic()
        rows = rows[rows[:, 0] >= 0]
        if len(self._waiting):
            rows[:, 1] += len(self._waiting_blob)
            blob = self._waiting_blob + blob
            rows = np.concatenate([self._waiting, rows])
        covered = timeline.received[-1] if timeline.received else None
        if final or time.monotonic() - self._last_tick > TICK_WAIT:
            ready = np.ones(len(rows), dtype=bool)
        elif covered is None:
            ready = np.zeros(len(rows), dtype=bool)
        else:
            ready = rows[:, 4] <= covered
        waiting = rows[~ready]                      # their ticks have not come yet
        self._waiting_blob = b"".join(blob[offset:offset + length]
                                      for _, offset, length, _, _ in waiting.tolist())
        waiting[:, 1] = np.cumsum(waiting[:, 2]) - waiting[:, 2]
        self._waiting = waiting
        rows = rows[ready]
        return blob, rows, timeline.at_many(rows[:, 4])

    def _enqueue(self, blob: bytes, rows: np.ndarray, log: np.ndarray) -> None:
        """The messages of ``rows`` (topic id, offset into ``blob``, length, publish
        time, receive time) with their log times ``log``, to the writer in the order
        received, with the simulator's step counts its diagnostics carry
        (:meth:`_checkpoint`)."""
        self._poll()
        if not len(rows):
            return
        order = np.argsort(rows[:, 4], kind="stable")
        rows, log = rows[order], log[order]
        for topic_id in set(np.unique(rows[:, 0]).tolist()) - self._announced:
            self._announce(topic_id)
        checkpoints = {}
        diagnostics = self._topic_ids.get("/diagnostics")
        for i in np.flatnonzero(rows[:, 0] == diagnostics).tolist():
            offset, length = int(rows[i, 1]), int(rows[i, 2])
            checkpoint = self._checkpoint(blob[offset:offset + length])
            if checkpoint is not None:
                checkpoints[i] = checkpoint
        self._queued += len(rows)
        self._bag.write(blob, np.column_stack([rows[:, :3], log, rows[:, 3]]), checkpoints)

    @staticmethod
    def _checkpoint(data: bytes) -> tuple[int, int, bool] | None:
        """The simulator's (stamp ns, step count, whether the run ended) from its
        diagnostics (:mod:`coop_bag.losses`), if ``data`` carries them."""
        try:
            message = deserialize_message(data, DiagnosticArray)
        except Exception:  # noqa: BLE001 - a malformed message is recorded, not checked
            return None
        for status in message.status:
            if status.name == SIMULATOR_STATUS:
                values = {kv.key: kv.value for kv in status.values}
                steps = values.get("steps")
                if steps is not None and steps.isdigit():
                    stamp = message.header.stamp
                    return (stamp.sec * 1_000_000_000 + stamp.nanosec, int(steps),
                            values.get("finished") == "true")
        return None

    def _publish_diagnostics(self) -> None:
        self._poll()
        report = self._bag.report
        missed = {topic: missed_count(entry) for topic, entry in report.items()}
        values = {"messages": str(self._bag.written), "pending": str(self.pending),
                  "missed": str(sum(missed.values())), "lost_check": describe(report),
                  **{f"missed{topic.replace('/', '_')}": str(count) for topic, count in missed.items()}}
        if self.error is not None:
            level, message = DiagnosticStatus.ERROR, f"recording stopped: {self.error}"
        elif any(missed.values()):
            level, message = DiagnosticStatus.WARN, describe(report)
        else:
            level, message = DiagnosticStatus.OK, f"recording to {self.path}"
        if self._sim_time:
            stamp = Time(nanoseconds=self._timeline.latest or 0).to_msg()
        else:
            stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(self._diagnostics.fill(stamp, level, message, values))

    def _poll(self) -> None:
        """Take in the writer's reports; log the error that stopped it, once."""
        self._bag.poll()
        if self._bag.error is not None and not self._error_logged:
            self._error_logged = True
            self.get_logger().error(f"recording stopped: {self._bag.error}")

    @property
    def error(self) -> BagError | None:
        """The write error that stopped recording, if any (e.g. disk full, or the
        writer process gone)."""
        self._poll()
        return self._bag.error

    @property
    def pending(self) -> int:
        """Messages received but not yet written."""
        return self._queued - self._bag.written + len(self._waiting)

    def message_counts(self) -> dict[str, int]:
        """Messages written per topic so far (as the writer last reported them, every
        :data:`~coop_bag.writer_process.STATUS_PERIOD` s; final once closed)."""
        self._poll()
        return dict(self._bag.counts)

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
        return self._bag.report

    def close(self) -> dict[str, Any]:
        """Stop subscribing, write what is left, finish the bag with what it missed;
        returns its metadata."""
        if self._bag.closed:
            return self._bag.close()
        self._discovery_timer.cancel()
        self._poll_timer.cancel()
        self._heartbeat.cancel()
        self._take(final=True)
        for sub in [*self._subs.values(), *([self._clock_reader] if self._clock_reader else [])]:
            sub.destroy()
        self._subs.clear()
        self._clock_reader = None
        self._taker.close()
        document = self._bag.close()
        if self.error is not None:
            self.get_logger().error(f"bag {self.path} not finished: {self.error}")
            return document
        report = self._bag.report
        missed = sum(missed_count(entry) for entry in report.values())
        log = self.get_logger().warning if missed else self.get_logger().info
        log(f"bag {self.path} closed: {self._bag.written} messages; {describe(report)}")
        return document

    def destroy_node(self) -> None:
        """Close the bag (if still open) and destroy the node."""
        if not self._bag.closed:
            self.close()
        super().destroy_node()
