"""Real-time benchmark: one OS process per node, and composed, real-time mode, 3 rounds of 10 s.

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
that, and ``period_p99_vs_bare`` our command period p99 over the peer's reply period
p99, each the median of the rounds' own ratios.  Each figure is the median over
ROUNDS rounds, each round our graph then the peer (``*_rounds`` list the fresh
fractions of every round): this machine's speed drifts by tens of percent between
minutes.

The loop-settings variant (``rt_*``): the same graph with the simulator and the
controller at ``thread_priority`` 50, ``lock_memory`` and ``cpu_affinity`` (simulator on
core 0, controller on core 1; ``LOOP_SETTINGS``), measured in the same rounds as the
default graph and the peer, the two graphs' order alternating from round to round.
``rt_applied`` is what the two processes' spinning threads ran with, read from /proc
during the window.

The composed variant (``composed_*``): the simulator and the controller in one
``coop_host`` process (one thread spins both, default settings), the IK in its own,
measured the same way in the same rounds; its command period p99 is set against the
bare 1 kHz timer's p99 of the same round (``composed_period_p99_over_timer_ms``, the
bare timer now measured in every round), and against the bare peer's 1 kHz timer
messages received by this listener in the same round, the same path as our commands
(``composed_period_p99_over_listener_timer_ms``; ``bare_timer_listener_period_*``).
``composed_rt_*``: the composed graph with ``COMPOSED_SETTINGS`` (its one thread at
SCHED_FIFO 50, memory locked), in the same rounds; the four graphs' order reverses
from round to round.  ``python bench/realtime.py [--rounds N]`` prints the figures as JSON.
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
#: the composed variant's loop settings (one thread for both nodes: no core of its own)
COMPOSED_SETTINGS = {"sim": ["thread_priority:=50", "lock_memory:=true"]}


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
    rounds, tuned, composed, composed_rt, timers = [], [], [], [], []
    for index in range(rounds_wanted):
        variants = [lambda: _our_graph(), lambda: _our_graph(LOOP_SETTINGS),
                    lambda: _our_graph(composed=True), lambda: _our_graph(COMPOSED_SETTINGS, composed=True)]
        order = range(4) if index % 2 == 0 else reversed(range(4))
        results = {i: variants[i]() for i in order}
        ours, rt, host, host_rt = (results[i] for i in range(4))
        bare = _bare_peer()
        rounds.append((ours, bare))
        tuned.append((rt, bare))
        composed.append(host)
        composed_rt.append(host_rt)
        context = Context()
        rclpy.init(context=context)
        timers.append(_percentiles(_bare_timer(context)))
        rclpy.try_shutdown(context=context)
    out: dict = {}
    for key in rounds[0][0]:
        if key != "applied":
            out[key] = _median([ours[key] for ours, _ in rounds])
    out["applied"] = rounds[-1][0]["applied"]
    for key in rounds[0][1]:
        out[key] = _median([bare[key] for _, bare in rounds])
    out["fresh_vs_bare"] = _median([round(ours["fresh_command_fraction"] / bare["bare_fresh_fraction"], 4)
                                    for ours, bare in rounds])
    out["period_p99_vs_bare"] = _median([round(ours["period_p99_ms"] / bare["bare_reply_period_p99_ms"], 4)
                                         for ours, bare in rounds])
    out["fresh_command_fraction_rounds"] = [ours["fresh_command_fraction"] for ours, _ in rounds]
    out["bare_fresh_fraction_rounds"] = [bare["bare_fresh_fraction"] for _, bare in rounds]
    out["period_p99_ms_rounds"] = [ours["period_p99_ms"] for ours, _ in rounds]
    for key in tuned[0][0]:
        if key != "applied":
            out[f"rt_{key}"] = _median([rt[key] for rt, _ in tuned])
    out["rt_fresh_vs_bare"] = _median([round(rt["fresh_command_fraction"] / bare["bare_fresh_fraction"], 4)
                                       for rt, bare in tuned])
    out["rt_period_p99_vs_bare"] = _median([round(rt["period_p99_ms"] / bare["bare_reply_period_p99_ms"], 4)
                                            for rt, bare in tuned])
    out["rt_fresh_command_fraction_rounds"] = [rt["fresh_command_fraction"] for rt, _ in tuned]
    out["rt_period_p99_ms_rounds"] = [rt["period_p99_ms"] for rt, _ in tuned]
    out["rt_settings"] = {node: " ".join(values) for node, values in LOOP_SETTINGS.items()}
    out["rt_applied"] = tuned[-1][0]["applied"]
    out["rounds"] = rounds_wanted
    for key in timers[0]:
        out[f"bare_timer_period_{key}"] = _median([timer[key] for timer in timers])
    out["bare_timer_period_p99_ms_rounds"] = [timer["p99_ms"] for timer in timers]
    # composed: simulator and controller in one coop_host process
    out["composed_fresh_fraction"] = _median([host["fresh_command_fraction"] for host in composed])
    out["composed_fresh_fraction_rounds"] = [host["fresh_command_fraction"] for host in composed]
    out["composed_period_p99_ms"] = _median([host["period_p99_ms"] for host in composed])
    out["composed_period_p99_ms_rounds"] = [host["period_p99_ms"] for host in composed]
    out["composed_period_p99_over_timer_ms"] = _median(
        [round(host["period_p99_ms"] - timer["p99_ms"], 4) for host, timer in zip(composed, timers)])
    out["composed_period_p99_over_listener_timer_ms"] = _median(
        [round(host["period_p99_ms"] - bare["bare_timer_listener_period_p99_ms"], 4)
         for host, (_, bare) in zip(composed, rounds)])
    for key in ("period_p50_ms", "period_max_ms", "missed_commands", "sim_step_rate_hz",
                "command_round_trip_us_p50", "command_round_trip_us_p99"):
        out[f"composed_{key}"] = _median([host[key] for host in composed])
    # the same with COMPOSED_SETTINGS (SCHED_FIFO 50, memory locked)
    for key in ("fresh_command_fraction", "period_p50_ms", "period_p99_ms", "period_max_ms",
                "missed_commands", "sim_step_rate_hz"):
        out[f"composed_rt_{key}"] = _median([host[key] for host in composed_rt])
    out["composed_rt_period_p99_ms_rounds"] = [host["period_p99_ms"] for host in composed_rt]
    out["composed_rt_period_p99_over_listener_timer_ms"] = _median(
        [round(host["period_p99_ms"] - bare["bare_timer_listener_period_p99_ms"], 4)
         for host, (_, bare) in zip(composed_rt, rounds)])
    out["composed_rt_settings"] = " ".join(COMPOSED_SETTINGS["sim"])
    out["composed_rt_applied"] = composed_rt[-1]["applied"]["sim"]
    return out


def _median(values: list) -> float | int:
    median = float(np.median(values))
    return int(median) if all(isinstance(v, int) for v in values) else round(median, 6)


def _our_graph(settings: dict[str, list[str]] | None = None, composed: bool = False) -> dict:
    """One run of the real-time graph; ``settings``: extra -p assignments of the
    simulator and the controller (LOOP_SETTINGS); ``composed``: the two in one
    ``coop_host`` process (the IK in its own)."""
    bindir = Path(sys.executable).parent
    common = ["-p", "use_sim_time:=false"]
    extra = {node: [a for value in (settings or {}).get(node, []) for a in ("-p", value)]
             for node in ("sim", "controller")}
    sim = ["-p", "mode:=real_time", "-p", "autostart:=false", "-p", f"duration:={DURATION + 3.0}"]
    controller = ["-p", "mode:=real_time", "-p", "control_law:=object_space"]
    ik = [str(bindir / "ik_node"), "--ros-args", "-p", "start_delay:=3.0", *common]
    if composed:
        commands = [[str(bindir / "coop_host"), "sim", "controller", "--ros-args", *sim,
                     *controller, *common, *extra["sim"]], ik]
    else:
        commands = [[str(bindir / "sim_node"), "--ros-args", *sim, *common, *extra["sim"]], ik,
                    [str(bindir / "controller_node"), "--ros-args", *controller, *common,
                     *extra["controller"]]]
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
                   "controller": describe_thread(processes[-1 if composed else 2].pid)}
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
    """bench/bare_peer.py as two processes for DURATION (+ 1 s of warm-up); meanwhile
    this process listens to the ping's 1 kHz timer messages as it listens to our
    commands (DDS receive stamps, a polled subscription): ``bare_timer_listener_period_*``,
    the platform's period jitter along the path our composed graph's is measured on."""
    script = str(Path(__file__).with_name("bare_peer.py"))
    seconds = str(DURATION + 1.0)
    context = Context()
    rclpy.init(context=context)
    listener = Node("bench_bare_listener", context=context)
    executor = make_executor(context)
    executor.add_node(listener)
    inbox = PolledSubscription(listener, JointState, "bare_ping", QoSProfile(
        depth=1000, reliability=ReliabilityPolicy.RELIABLE), "pings")
    arrivals: list[int] = []
    echo = subprocess.Popen([sys.executable, script, "echo", str(DURATION + 3.0)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        ping = subprocess.Popen([sys.executable, script, "ping", seconds], stdin=subprocess.DEVNULL,
                                stdout=subprocess.PIPE, text=True)
        while ping.poll() is None:
            executor.spin_once(timeout_sec=0.02)
            arrivals.extend(info["received_timestamp"] for _, info in inbox.take_all())
        out, _ = ping.communicate(timeout=DURATION + 60)
        if ping.returncode != 0:
            raise RuntimeError(f"bare_peer.py ping exited with {ping.returncode}")
    finally:
        try:
            echo.wait(timeout=30)           # it stops on its own after DURATION + 3 s
        except subprocess.TimeoutExpired:
            echo.kill()
        executor.remove_node(listener)
        listener.destroy_node()
        rclpy.try_shutdown(context=context)
    figures = json.loads(out.strip().splitlines()[-1])
    periods = np.diff(arrivals[1000:]) * 1e-6          # as bare_peer.py: skip the warm-up
    figures.update({f"bare_timer_listener_period_{k}": v for k, v in _percentiles(periods).items()})
    return figures


if __name__ == "__main__":
    import argparse
    parser = argparse.ArgumentParser(description="the real-time benchmark, with and without the loop settings")
    parser.add_argument("--rounds", type=int, default=ROUNDS)
    print(json.dumps(run(parser.parse_args().rounds), indent=2, sort_keys=True))
