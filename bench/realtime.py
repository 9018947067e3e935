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

The loop-settings variant (``rt_*``): the same graph with the simulator and the
controller at ``thread_priority`` 50, ``lock_memory`` and ``cpu_affinity`` (simulator on
core 0, controller on core 1; ``LOOP_SETTINGS``), measured in the same rounds as the
default graph and the peer, the two graphs' order alternating from round to round.
``rt_applied`` is what the two processes' spinning threads ran with, read from /proc
during the window.  ``python bench/realtime.py [--rounds N]`` prints the figures as JSON.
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
from coop_model.loop_settings import describe_thread
from coop_ros.polled import PolledSubscription
from coop_ros.runtime import make_executor

DURATION = 10.0
ROUNDS = 3
#: the loop-settings variant: -p assignments of the simulator and of the controller
LOOP_SETTINGS = {"sim": ["thread_priority:=50", "lock_memory:=true", "cpu_affinity:='0'"],
                 "controller": ["thread_priority:=50", "lock_memory:=true", "cpu_affinity:='1'"]}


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


def run(rounds_wanted: int = ROUNDS) -> dict:
    """ROUNDS rounds of (our graph for DURATION, the same with LOOP_SETTINGS, the bare
    peer for DURATION), each figure the median over the rounds (the machine's speed
    drifts between runs; each round pairs ours with the peer measured right after it)."""
    rounds, tuned = [], []
    for index in range(rounds_wanted):
        if index % 2 == 0:
            ours, rt = _our_graph(), _our_graph(LOOP_SETTINGS)
        else:
            rt, ours = _our_graph(LOOP_SETTINGS), _our_graph()
        bare = _bare_peer()
        rounds.append((ours, bare))
        tuned.append((rt, bare))
    out: dict = {}
    for key in rounds[0][0]:
        if key != "applied":
            out[key] = _median([ours[key] for ours, _ in rounds])
    out["applied"] = rounds[-1][0]["applied"]
    for key in rounds[0][1]:
        out[key] = _median([bare[key] for _, bare in rounds])
    out["fresh_vs_bare"] = _median([round(ours["fresh_command_fraction"] / bare["bare_fresh_fraction"], 4)
                                    for ours, bare in rounds])
    out["fresh_command_fraction_rounds"] = [ours["fresh_command_fraction"] for ours, _ in rounds]
    out["bare_fresh_fraction_rounds"] = [bare["bare_fresh_fraction"] for _, bare in rounds]
    out["period_p99_ms_rounds"] = [ours["period_p99_ms"] for ours, _ in rounds]
    for key in tuned[0][0]:
        if key != "applied":
            out[f"rt_{key}"] = _median([rt[key] for rt, _ in tuned])
    out["rt_fresh_vs_bare"] = _median([round(rt["fresh_command_fraction"] / bare["bare_fresh_fraction"], 4)
                                       for rt, bare in tuned])
    out["rt_fresh_command_fraction_rounds"] = [rt["fresh_command_fraction"] for rt, _ in tuned]
    out["rt_period_p99_ms_rounds"] = [rt["period_p99_ms"] for rt, _ in tuned]
    out["rt_settings"] = {node: " ".join(values) for node, values in LOOP_SETTINGS.items()}
    out["rt_applied"] = tuned[-1][0]["applied"]
    out["rounds"] = rounds_wanted
    context = Context()
    rclpy.init(context=context)
    out.update({f"bare_timer_period_{k}": v for k, v in _percentiles(_bare_timer(context)).items()})
    rclpy.try_shutdown(context=context)
    return out


def _median(values: list) -> float | int:
    median = float(np.median(values))
    return int(median) if all(isinstance(v, int) for v in values) else round(median, 6)


def _our_graph(settings: dict[str, list[str]] | None = None) -> dict:
    """One run of the real-time graph; ``settings``: extra -p assignments of the
    simulator and the controller (LOOP_SETTINGS)."""
    bindir = Path(sys.executable).parent
    common = ["-p", "use_sim_time:=false"]
    extra = {node: [a for value in (settings or {}).get(node, []) for a in ("-p", value)]
             for node in ("sim", "controller")}
    commands = [
        [str(bindir / "sim_node"), "--ros-args", "-p", "mode:=real_time", "-p", "autostart:=false",
         "-p", f"duration:={DURATION + 3.0}", *common, *extra["sim"]],
        [str(bindir / "ik_node"), "--ros-args", "-p", "start_delay:=3.0", *common],
        [str(bindir / "controller_node"), "--ros-args", "-p", "mode:=real_time",
         "-p", "control_law:=object_space", *common, *extra["controller"]],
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
        # what the spinning threads (each process's main thread) ran with
        applied = {"sim": describe_thread(processes[0].pid),
                   "controller": describe_thread(processes[2].pid)}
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
                "missed_commands": int(last["missed_commands"]) - int(first["missed_commands"]),
                "applied": applied})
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


if __name__ == "__main__":
    import argparse
    parser = argparse.ArgumentParser(description="the real-time benchmark, with and without the loop settings")
    parser.add_argument("--rounds", type=int, default=ROUNDS)
    print(json.dumps(run(parser.parse_args().rounds), indent=2, sort_keys=True))
