"""Graph benchmark: the lock-step case study through the full ROS 2 graph.

- ``rtf_in_process``: simulated s per wall s, every node in one process on the events
  executor (median of 3 runs of the 2 s case study, object-space law);
- ``rtf_processes``: the same with one OS process per node (median of 2 runs);
- ``rtf_in_process_recording``: in one process with the recorder taking every topic
  (then every 1 kHz topic is filled and serialized; without subscribers they are not);
- ``recording_speed_ratio`` (:func:`recording_figures`): the stepping alone with the
  recorder in the graph's process (its writer a process of its own, as in every
  recording) over the same without it, median of 3 interleaved
  rounds (``_rounds``: each round's), and ``recording_vs_subscribed``: over an unread
  subscriber on every topic (the recorder's own share); ``recording_peer_speed_ratio``:
  the same for the bare peer recorder in the same rounds (``bare_recorder``: raw rclpy
  subscriptions on every topic, their executor callbacks writing each message to a
  rosbags MCAP writer, the shortest recorder a user writes), and
  ``recording_vs_peer``: ours over it;
- ``step_us``: the in-process graph's wall time per 1 ms step;
- ``bare_roundtrip_us``: in the same run, a bare rclpy JointState ping-pong between two
  nodes on the same executor, spun the same way (spin_once loop): the floor for one
  command/state exchange;
- ``step_vs_bare_roundtrip``: how many bare round trips one graph step costs.

The Foxglove bridge (:func:`foxglove_figures`; in-process graph, 2 s, object-space law,
real-time factor of the stepping alone, medians over 3 interleaved rounds):

- ``foxglove_speed_ratio``: the graph with the bridge and a client (its own process,
  bench/foxglove_client.py) subscribed to every channel, over the graph without one;
  ``foxglove_speed_ratio_spread``: the lowest and highest of the rounds' own ratios
  (each round runs every variant back to back: the machine's load drifts less within
  a round than across rounds);
- ``foxglove_speed_ratio_throttled``: the same with the bridge's ``max_rate`` at
  ``THROTTLED_RATE`` (the newest message per topic when due, a live view's rate), and
  its ``_spread``;
- ``foxglove_speed_ratio_bridge_process``: the same with the bridge as its own process
  (``foxglove_bridge``, as ``ros2 run coop_foxglove foxglove_bridge`` starts it), and its
  ``_spread``;
- ``foxglove_idle_ratio``: the bridge with no client, over the graph without one;
- ``subscribed_speed_ratio``: the cheapest subscriber (depth 1, never read) on every topic,
  over the graph without one: what any subscriber costs the graph, because the
  simulator fills and publishes ``object/pose``, ``object/twist``, the wrenches (computed
  only then) and the markers only while someone subscribes;
- ``foxglove_relay_ratio``: the bridge with its client over that subscriber: the
  bridge's own share;
- ``foxglove_relayed_fraction``: ``joint_states`` messages the client received over
  those published;
- ``rtf_stepping_plain``, ``_idle``, ``_sink``, ``_client``, ``_throttled``,
  ``_client_process``: the medians behind them.
"""
from __future__ import annotations

import json
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from coop_bag.schemas import message_class
from coop_bag.topics import GRAPH_TOPICS
from coop_bringup.case_study import RunOptions, run_in_process, run_in_processes
from coop_bringup.graph import InProcessGraph
from coop_foxglove.bridge import node_factory
from coop_ros.polled import PolledSubscription
from coop_ros.runtime import make_executor

DURATION = 2.0
#: the bridge's max_rate for ``foxglove_speed_ratio_throttled`` (Hz)
THROTTLED_RATE = 50.0


def bare_roundtrip_us(count: int = 3000, warmup: int = 200) -> float:
    """Median round trip of a JointState ping-pong between two nodes of one executor."""
    context = Context()
    rclpy.init(context=context)
    ping, pong = Node("bench_ping", context=context), Node("bench_pong", context=context)
    executor = make_executor(context)
    for node in (ping, pong):
        executor.add_node(node)
    to_pong = ping.create_publisher(JointState, "bench_ping", 10)
    to_ping = pong.create_publisher(JointState, "bench_pong", 10)
    stamps: list[int] = []
    message = JointState(name=[f"j{k}" for k in range(6)], position=[0.0] * 6, velocity=[0.0] * 6)

    def on_pong(msg: JointState) -> None:
        stamps.append(time.perf_counter_ns())
        if len(stamps) < count + warmup:
            to_pong.publish(msg)

    pong.create_subscription(JointState, "bench_ping", to_ping.publish, 10)
    ping.create_subscription(JointState, "bench_pong", on_pong, 10)
    while to_pong.get_subscription_count() < 1 or to_ping.get_subscription_count() < 1:
        executor.spin_once(timeout_sec=0.01)
    to_pong.publish(message)
    deadline = time.monotonic() + 60
    while len(stamps) < count + warmup and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    for node in (ping, pong):
        executor.remove_node(node)
        node.destroy_node()
    executor.shutdown()
    rclpy.try_shutdown(context=context)
    gaps = [(b - a) / 1e3 for a, b in zip(stamps[warmup:], stamps[warmup + 1:])]
    return statistics.median(gaps)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _stepping_rtf(variant: str) -> tuple[float, dict]:
    """One 2 s lock-step run in this process: ``plain``, ``idle`` (bridge, no client),
    ``sink`` (an unread depth-1 subscriber on every topic), ``client`` (bridge and a
    client on every channel), ``throttled`` (the same, ``max_rate`` THROTTLED_RATE) or
    ``client_process`` (the bridge as its own process, the ``foxglove_bridge``
    executable, and a client), ``recorder`` (coop_bag's) or ``bare_recorder`` (the
    peer of :func:`_bare_recorder`); simulated s per wall s from the first state to the
    last, and the client's message counts per topic."""
    made: list = []
    bridge_process = None
    if variant == "client_process":
        port = _free_port()
        bridge_process = subprocess.Popen([str(Path(sys.executable).with_name("foxglove_bridge")),
                                           "--ros-args", "-p", f"port:={port}"],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def bridge(context):
        rate = {"max_rate": THROTTLED_RATE} if variant == "throttled" else {}
        made.append(node_factory(port=0, **rate)(context))
        return made[-1]

    def recorder(context):
        from coop_bag.recorder import Recorder
        made.append(Recorder(Path(tempfile.mkdtemp(prefix="bench_recording_")) / "bag",
                             use_sim_time=True, context=context))
        return made[-1]

    def bare_recorder(context):
        made.append(_bare_recorder(Path(tempfile.mkdtemp(prefix="bench_peer_")) / "bag", context))
        return made[-1]

    def sink(context):
        node = Node("bench_sink", context=context)
        # the cheapest subscriber: DDS keeps one sample per topic, nothing reads it (a deep
        # history that fills up costs more per sample than the bridge's drained one)
        node.readers = [PolledSubscription(node, message_class(t.type_name), t.name, QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE), f"r{i}")
            for i, t in enumerate(GRAPH_TOPICS) if not t.transient_local]
        return node

    extra = {"plain": [], "idle": [bridge], "client": [bridge], "throttled": [bridge],
             "sink": [sink], "client_process": [], "recorder": [recorder],
             "bare_recorder": [bare_recorder]}[variant]
    graph = InProcessGraph(law="object_space", duration=DURATION, extra_nodes=extra)
    client = None
    counts: dict = {}
    try:
        graph.spin_until(graph.discovered, 30.0, "discovery")
        if variant in ("client", "throttled", "client_process"):
            url = made[0].url if made else f"ws://127.0.0.1:{port}"
            deadline = time.monotonic() + 60
            while made == [] and time.monotonic() < deadline:     # the bridge process listens
                with socket.socket() as probe:
                    if probe.connect_ex(("127.0.0.1", port)) == 0:
                        break
                time.sleep(0.1)
            client = subprocess.Popen([sys.executable, str(Path(__file__).with_name("foxglove_client.py")),
                                       url], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            client.stdout.readline()

            def subscribed() -> bool:
                return all(any(e.node_name.startswith("coop_foxglove")
                               for e in graph.sim_node.get_subscriptions_info_by_topic(t.name))
                           for t in GRAPH_TOPICS if graph.sim_node.count_publishers(t.name))
            graph.spin_until(subscribed, 30.0, "the bridge's subscriptions")
        settle = time.monotonic() + 0.5
        while time.monotonic() < settle:
            graph.executor.spin_once(timeout_sec=0.01)
        graph.sim_node.start()
        graph.spin_until(lambda: graph.sim_node.finished, 300.0, "the run")
        rtf = graph.sim_node.simulator.t / graph.sim_node.run_wall_time
        if client is not None:
            settle = time.monotonic() + 0.5
            while time.monotonic() < settle:
                graph.executor.spin_once(timeout_sec=0.01)
            output, _ = client.communicate("", timeout=30)
            counts = json.loads(output.strip().splitlines()[-1])
        if variant == "recorder":
            made[0].close()
            counts = made[0].message_counts()
            shutil.rmtree(made[0].path.parent, ignore_errors=True)
        if variant == "bare_recorder":
            counts = made[0].close()
        return rtf, counts
    finally:
        if client is not None and client.poll() is None:
            client.kill()
            client.wait()
        if bridge_process is not None:
            bridge_process.send_signal(signal.SIGINT)
            try:
                bridge_process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                bridge_process.kill()
                bridge_process.wait()
        graph.close()


def _bare_recorder(path: Path, context: Context) -> Node:
    """The peer recorder: a bare rclpy node with a raw subscription (reliable, depth
    5000) on every topic of the graph, each executor callback writing its message,
    stamped with the wall clock, to a rosbags rosbag2 writer (MCAP storage); its
    ``close()`` finishes the bag and returns the messages written per topic."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    node = Node("bench_bare_recorder", context=context)
    writer = Writer(path, version=8, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    typestore = get_typestore(Stores.ROS2_JAZZY)
    counts: dict[str, int] = {}
    qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    for topic in GRAPH_TOPICS:
        if topic.transient_local:
            continue
        connection = writer.add_connection(topic.name, topic.type_name, typestore=typestore)

        def write(data: bytes, connection=connection, name=topic.name) -> None:
            writer.write(connection, time.time_ns(), data)
            counts[name] = counts.get(name, 0) + 1
        node.create_subscription(message_class(topic.type_name), topic.name, write, qos, raw=True)

    def close() -> dict[str, int]:
        writer.close()
        shutil.rmtree(path.parent, ignore_errors=True)
        return counts
    node.close = close
    return node


def recording_figures(rounds: int = 3) -> dict:
    """The recorder's cost, in interleaved rounds of the stepping alone: the graph
    recording every topic (``coop_bag.recorder``, in its process) over the graph
    alone (``recording_speed_ratio``) and over the unread subscriber on every topic
    (``recording_vs_subscribed``: the recorder's own share, beyond what any
    subscriber costs the simulator), with each round's ratio."""
    rtf: dict[str, list[float]] = {v: [] for v in ("plain", "sink", "recorder", "bare_recorder")}
    for _ in range(rounds):
        for variant in rtf:
            rtf[variant].append(_stepping_rtf(variant)[0])
    median = {v: statistics.median(values) for v, values in rtf.items()}
    return {"recording_speed_ratio": round(median["recorder"] / median["plain"], 3),
            "recording_speed_ratio_rounds": [round(a / b, 3) for a, b in zip(rtf["recorder"], rtf["plain"])],
            "recording_vs_subscribed": round(median["recorder"] / median["sink"], 3),
            "recording_peer_speed_ratio": round(median["bare_recorder"] / median["plain"], 3),
            "recording_peer_speed_ratio_rounds": [round(a / b, 3) for a, b in
                                                  zip(rtf["bare_recorder"], rtf["plain"])],
            "recording_vs_peer": round(median["recorder"] / median["bare_recorder"], 3),
            "recording_rounds_subscribed_speed_ratio": round(median["sink"] / median["plain"], 3),
            **{f"rtf_stepping_recording_{v}": round(m, 3) for v, m in median.items()}}


def foxglove_figures(rounds: int = 3) -> dict:
    """The Foxglove figures of the module docstring."""
    rtf: dict[str, list[float]] = {v: [] for v in ("plain", "idle", "sink", "client", "throttled",
                                                   "client_process")}
    relayed = []
    for _ in range(rounds):
        for variant in rtf:
            value, counts = _stepping_rtf(variant)
            rtf[variant].append(value)
            if variant == "client":
                relayed.append(counts.get("/joint_states", 0) / (round(DURATION / 1e-3) + 1))
    median = {v: statistics.median(values) for v, values in rtf.items()}

    def spread(variant: str) -> list[float]:
        ratios = [a / b for a, b in zip(rtf[variant], rtf["plain"])]
        return [round(min(ratios), 3), round(max(ratios), 3)]
    return {"foxglove_speed_ratio": round(median["client"] / median["plain"], 3),
            "foxglove_speed_ratio_spread": spread("client"),
            "foxglove_speed_ratio_bridge_process": round(median["client_process"] / median["plain"], 3),
            "foxglove_speed_ratio_bridge_process_spread": spread("client_process"),
            "foxglove_speed_ratio_throttled": round(median["throttled"] / median["plain"], 3),
            "foxglove_speed_ratio_throttled_spread": spread("throttled"),
            "foxglove_idle_ratio": round(median["idle"] / median["plain"], 3),
            "subscribed_speed_ratio": round(median["sink"] / median["plain"], 3),
            "foxglove_relay_ratio": round(median["client"] / median["sink"], 3),
            "foxglove_relayed_fraction": round(min(relayed), 4),
            **{f"rtf_stepping_{v}": round(m, 3) for v, m in median.items()}}


def run() -> dict:
    options = RunOptions("object_space", DURATION, None, None, None, None, None)
    in_process = [run_in_process(options) for _ in range(3)]
    processes = [run_in_processes(options) for _ in range(2)]
    with tempfile.TemporaryDirectory() as tmp:
        recording = run_in_process(RunOptions("object_space", DURATION, None, None, None, None,
                                              Path(tmp) / "bag"))
    rtf = statistics.median(s["simulated_s"] / s["wall_s"] for s in in_process)
    rtf_processes = statistics.median(s["simulated_s"] / s["wall_s"] for s in processes)
    step_us = statistics.median(s["wall_s"] for s in in_process) / round(DURATION / 1e-3) * 1e6
    bare = bare_roundtrip_us()
    return {"rtf_in_process": round(rtf, 3), "rtf_processes": round(rtf_processes, 3),
            "rtf_in_process_recording": round(recording["simulated_s"] / recording["wall_s"], 3),
            "step_us": round(step_us, 1), "bare_roundtrip_us": round(bare, 1),
            "step_vs_bare_roundtrip": round(step_us / bare, 2),
            "missed_commands": sum(s["missed_commands"] for s in in_process),
            **recording_figures(), **foxglove_figures()}
