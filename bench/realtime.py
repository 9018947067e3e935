"""Real-time benchmark: one OS process per node, real-time mode, 3 rounds of 10 s.

The simulator steps on its 1 kHz wall-clock timer with the newest command; the
controller answers each state as it arrives.  Measured here, by a separate listener
process (this one), over 10 s once the controller has taken control: the period
between consecutive ``effort_commands`` arrivals (p50, p99, max, in ms; DDS's receive
stamps, so that the listener's own scheduling stays out) and, from the
simulator's ``diagnostics`` counters over the same window, the fraction of steps that
found a command newer than the last (``fresh_command_fraction``), the step rate, the
command round trip (state sent to command received) and the simulator's time per
tick (p50, p99 over its last 1000).

Peers, measured in the same run: a bare rclpy 1 kHz timer in this process, spun the
same way (``bare_timer_period_*``), and bench/bare_peer.py: the same contract as
simulator + controller between two bare rclpy processes doing no work
(``bare_fresh_fraction``, ``bare_round_trip_us_*``); ``fresh_vs_bare`` is ours over
that.  Each figure is the median over ROUNDS rounds, each round our graph then the
peer (``*_rounds`` list the fresh fractions of every round): this machine's speed
drifts by tens of percent between minutes.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from coop_bringup.processes import stop_processes
from coop_ros.polled import PolledSubscription
from coop_ros.runtime import make_executor

DURATION = 10.0
ROUNDS = 3


def _percentiles(periods_ms: np.ndarray) -> dict:
    return {"p50_ms": round(float(np.percentile(periods_ms, 50)), 4),
            "p99_ms": round(float(np.percentile(periods_ms, 99)), 4),
            "max_ms": round(float(periods_ms.max()), 3)}


def _bare_timer(context: Context, seconds: float = 3.0) -> np.ndarray:
    node = Node("bench_bare_timer", context=context)
    executor = make_executor(context)
    executor.add_node(node)
    ticks: list[float] = []
    node.create_timer(1e-3, lambda: ticks.append(time.perf_counter()))
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)
    executor.remove_node(node)
    node.destroy_node()
    return np.diff(ticks) * 1e3


def run() -> dict:
    """ROUNDS rounds of (our graph for DURATION, the bare peer for DURATION), each
    figure the median over the rounds (the machine's speed drifts between runs; each
    round pairs ours with the peer measured right after it)."""
    rounds = [(_our_graph(), _bare_peer()) for _ in range(ROUNDS)]
    out: dict = {}
    for key in rounds[0][0]:
        out[key] = _median([ours[key] for ours, _ in rounds])
    for key in rounds[0][1]:
        out[key] = _median([bare[key] for _, bare in rounds])
    out["fresh_vs_bare"] = _median([round(ours["fresh_command_fraction"] / bare["bare_fresh_fraction"], 4)
                                    for ours, bare in rounds])
    out["fresh_command_fraction_rounds"] = [ours["fresh_command_fraction"] for ours, _ in rounds]
    out["bare_fresh_fraction_rounds"] = [bare["bare_fresh_fraction"] for _, bare in rounds]
    out["rounds"] = ROUNDS
    context = Context()
    rclpy.init(context=context)
    out.update({f"bare_timer_period_{k}": v for k, v in _percentiles(_bare_timer(context)).items()})
    rclpy.try_shutdown(context=context)
    return out


def _median(values: list) -> float | int:
    median = float(np.median(values))
    return int(median) if all(isinstance(v, int) for v in values) else round(median, 6)


def _our_graph() -> dict:
    bindir = Path(sys.executable).parent
    common = ["-p", "use_sim_time:=false"]
    commands = [
        [str(bindir / "sim_node"), "--ros-args", "-p", "mode:=real_time", "-p", "autostart:=false",
         "-p", f"duration:={DURATION + 3.0}", *common],
        [str(bindir / "ik_node"), "--ros-args", "-p", "start_delay:=3.0", *common],
        [str(bindir / "controller_node"), "--ros-args", "-p", "mode:=real_time",
         "-p", "control_law:=object_space", *common],
    ]
    context = Context()
    rclpy.init(context=context)
    listener = Node("bench_realtime_listener", context=context)
    executor = make_executor(context)
    executor.add_node(listener)
    arrivals: list[int] = []       # DDS receive times (ns) of effort_commands in this process
    history: list[tuple[float, dict[str, str]]] = []   # (arrival, the simulator's diagnostics)
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    # read by polling, with DDS's receive stamps: this process's own scheduling stays out
    inbox = PolledSubscription(listener, JointState, "effort_commands", reliable, "commands")

    def spin() -> None:
        executor.spin_once(timeout_sec=0.02)
        arrivals.extend(info["received_timestamp"] for _, info in inbox.take_all())

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == "coop_sim":
                history.append((time.perf_counter(), {kv.key: kv.value for kv in status.values}))
    listener.create_subscription(DiagnosticArray, "diagnostics", on_diagnostics, reliable)
    processes = [subprocess.Popen(c, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL) for c in commands]
    try:
        from std_srvs.srv import Trigger
        start = listener.create_client(Trigger, "/coop_sim/start")
        deadline = time.monotonic() + 60
        while not (start.service_is_ready() and listener.count_publishers("/effort_commands") >= 1):
            for command, process in zip(commands, processes):
                if process.poll() is not None:
                    raise RuntimeError(f"{Path(command[0]).name} exited with code {process.returncode} "
                                       f"at start; run it by hand to see why: {' '.join(command)}")
            if time.monotonic() > deadline:
                raise RuntimeError("real-time graph did not come up in 60 s")
            executor.spin_once(timeout_sec=0.05)
        time.sleep(1.0)
        future = start.call_async(Trigger.Request())
        while not future.done():
            executor.spin_once(timeout_sec=0.05)
        settle = time.monotonic()
        while time.monotonic() - settle < 1.0:     # the controller takes control
            spin()
        began = time.monotonic()
        window_start = time.perf_counter()
        arrivals.clear()
        while time.monotonic() - began < DURATION:
            spin()
        window_end = time.perf_counter()
        measured = list(arrivals)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            spin()
    finally:
        stop_processes(processes)
    periods = np.diff(measured) * 1e-6
    executor.remove_node(listener)
    listener.destroy_node()
    rclpy.try_shutdown(context=context)
    out = {f"period_{k}": v for k, v in _percentiles(periods).items()}
    inside = [h for h in history if window_start <= h[0] <= window_end]
    (wall0, first), (wall1, last) = inside[0], inside[-1]
    steps0, steps1 = int(first["steps"]), int(last["steps"])
    fresh0, fresh1 = float(first["fresh_command_fraction"]), float(last["fresh_command_fraction"])
    steps = steps1 - steps0
    out.update({"commands": len(measured),
                "fresh_command_fraction": round((fresh1 * steps1 - fresh0 * steps0) / steps, 6),
                "sim_steps": steps, "sim_step_rate_hz": round(steps / (wall1 - wall0), 1),
                "missed_commands": int(last["missed_commands"]) - int(first["missed_commands"])})
    # the simulator's own figures over its last 1000 ticks, at the window's end
    out.update({key: float(last[key]) for key in ("command_round_trip_us_p50", "command_round_trip_us_p99",
                                                  "tick_us_p50", "tick_us_p99")})
    return out


def _bare_peer() -> dict:
    """bench/bare_peer.py as two processes for DURATION (+ 1 s of warm-up)."""
    script = str(Path(__file__).with_name("bare_peer.py"))
    seconds = str(DURATION + 1.0)
    echo = subprocess.Popen([sys.executable, script, "echo", str(DURATION + 3.0)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        ping = subprocess.run([sys.executable, script, "ping", seconds], stdin=subprocess.DEVNULL,
                              capture_output=True, text=True, timeout=DURATION + 60, check=True)
    finally:
        try:
            echo.wait(timeout=30)           # it stops on its own after DURATION + 3 s
        except subprocess.TimeoutExpired:
            echo.kill()
    return json.loads(ping.stdout.strip().splitlines()[-1])
