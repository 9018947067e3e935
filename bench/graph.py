"""Graph benchmark: the lock-step case study through the full ROS 2 graph.

- ``rtf_in_process``: simulated s per wall s, every node in one process on the events
  executor (median of 3 runs of the 2 s case study, object-space law);
- ``rtf_processes``: the same with one OS process per node (median of 2 runs);
- ``rtf_in_process_recording``: in one process with the recorder taking every topic
  (then every 1 kHz topic is filled and serialized; without subscribers they are not);
- ``step_us``: the in-process graph's wall time per 1 ms step;
- ``bare_roundtrip_us``: in the same run, a bare rclpy JointState ping-pong between two
  nodes on the same executor, spun the same way (spin_once loop): the floor for one
  command/state exchange;
- ``step_vs_bare_roundtrip``: how many bare round trips one graph step costs.
"""
from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from sensor_msgs.msg import JointState

from coop_bringup.case_study import RunOptions, run_in_process, run_in_processes
from coop_ros.runtime import make_executor

DURATION = 2.0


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
            "missed_commands": sum(s["missed_commands"] for s in in_process)}
