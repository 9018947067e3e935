"""Fault injection (issue 6, item 3): a message storm in real time.  Sim, IK and
controller as OS processes (mode real_time, use_sim_time false); the test process
publishes malformed effort commands (NaN efforts, wrong names) on ``effort_commands``
at ~10 kHz for 3 s.  The simulator is not starved (before its commands were read at
the tick, its 1 kHz timer stopped under such a storm): its step rate, measured from
its own diagnostics ``steps``, stays above half the rate just before the storm (on a
quiet machine 959-999 Hz against 989-1000 Hz; the speed itself is not a test's
business: the machine's other load moves it by more than the storm does).  It rejects
the junk, applies none, and the valid controller keeps the object near its goal.  The simulator reads commands at its tick, not through the
executor (coop_sim.sim_node), and checks them from their bytes (command_gate)."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from coop_model.cooperative import JOINT_NAMES
from test_faults_helpers import ProcessGraph

# timing under load (busy cores, a message storm): alone, after the parallel tests
pytestmark = pytest.mark.alone

GOAL = np.array([0.3, 0.3])        # the parameter file's goal_pose (x, y)
STORM_S, RATE_HZ = 3.0, 10_000.0


def _window(diagnostics, t0: float, t1: float) -> dict:
    """Step rate and fresh-command fraction between the first and last diagnostics
    bracketing [t0, t1] (system time, ns; diagnostics come every 100 steps), from the simulator's own stamps and counters."""
    before = [d for d in diagnostics if d[1] <= t0]
    after = [d for d in diagnostics if d[1] >= t1]
    (_, s0, _, a), (_, s1, _, b) = before[-1], after[0]
    steps = int(b["steps"]) - int(a["steps"])
    fresh = float(b["fresh_command_fraction"]) * int(b["steps"]) - float(a["fresh_command_fraction"]) * int(a["steps"])
    rejected = sum(int(b[f"rejected_{r}"]) - int(a[f"rejected_{r}"]) for r in ("joint_names", "non_finite"))
    return {"rate_hz": steps / ((s1 - s0) * 1e-9), "fresh": fresh / steps, "steps": steps,
            "tick_us": (b.get("tick_us_p50"), b.get("tick_us_p99")),
            "rejected": rejected, "span_s": (s1 - s0) * 1e-9}


def _pose_error(diagnostics, t0: float, t1: float) -> float:
    """Largest object position error in [t0, t1] from the simulator's diagnostics
    (``object_pose``, every 100 steps)."""
    poses = [np.array(d[3]["object_pose"].split(), dtype=float) for d in diagnostics if t0 <= d[1] <= t1]
    return max(float(np.hypot(*(pose[:2] - GOAL))) for pose in poses)


@pytest.fixture(scope="module")
def storm(tmp_path_factory):
    g = ProcessGraph(tmp_path_factory.mktemp("storm"),
                     sim={"mode": "real_time", "use_sim_time": False, "duration": 0.0},
                     ik={"use_sim_time": False}, controller={"use_sim_time": False, "mode": "real_time"})
    listener = g.listener
    try:
        g.up()
        g.spin_for(2.5)                       # the 0.5 s motion is over; settle
        base0 = time.time_ns()
        g.spin_for(1.5)
        base1 = time.time_ns()
        junk = [serialize_message(JointState(name=list(JOINT_NAMES), effort=[math.nan] * 6)),
                serialize_message(JointState(name=[f"junk{i}" for i in range(6)], effort=[1e6] * 6))]
        sent = 0
        start = time.monotonic()
        start_ns = time.time_ns()
        slot = time.perf_counter()
        while time.monotonic() - start < STORM_S:
            # 10 per 1 ms slot, sleeping in between: a flood at RATE_HZ that leaves the
            # simulator's machine the CPU a busy-waiting sender would take
            due = int((time.perf_counter() - slot) * RATE_HZ) - sent
            for _ in range(max(0, min(due, 50))):
                listener.effort.publish(junk[sent % 2])
                sent += 1
            if sent % 100 < 10:
                g.executor.spin_once(timeout_sec=0.0)
            time.sleep(0.0005)
        end = time.monotonic()
        end_ns = time.time_ns()
        g.spin_for(1.0)                       # the last diagnostics of the window
        result = {"sent": sent, "junk_hz": sent / (end - start),
                  "baseline": _window(listener.diagnostics, base0, base1),
                  "during": _window(listener.diagnostics, start_ns, end_ns),
                  "error_baseline": _pose_error(listener.diagnostics, base0, base1),
                  "error_during": _pose_error(listener.diagnostics, start_ns, end_ns),
                  "alive": {exe: p.poll() is None for exe, p in g.processes.items()}}
        b, d = result["baseline"], result["during"]
        print(f"\nstorm: {sent} junk commands at {result['junk_hz']:.0f} Hz for {end - start:.1f} s; "
              f"sim step rate {b['rate_hz']:.0f} Hz before, {d['rate_hz']:.0f} Hz during; fresh command "
              f"fraction {b['fresh']:.3f} before, {d['fresh']:.3f} during; {d['rejected']} rejected in the "
              f"window; object error {result['error_baseline'] * 1e3:.2f} mm before, "
              f"{result['error_during'] * 1e3:.2f} mm during; tick p50/p99 {b['tick_us']} us before, "
              f"{d['tick_us']} us during")
        return result
    finally:
        g.close()


def test_storm_was_a_storm(storm):
    assert storm["junk_hz"] > 3000.0   # the target is 10 kHz; a loaded machine gets less


def test_simulator_keeps_stepping_under_the_storm(storm):
    """Judged against the rate the same machine reached just before: a starved timer
    would fall to a small fraction of it."""
    before, during = storm["baseline"]["rate_hz"], storm["during"]["rate_hz"]
    print(f"\nstep rate {before:.0f} Hz before the storm, {during:.0f} Hz during")
    assert during >= 0.5 * before


def test_simulator_rejects_the_junk_of_the_storm(storm):
    """The junk is counted as rejected (on a quiet machine all of it: at 10 kHz the
    simulator's 50-deep command queue drops none between two ticks; a tick delayed by
    other load can find more waiting, and DDS drops the oldest); none is applied (the
    controller keeps control, below)."""
    print(f"\n{storm['during']['rejected']} junk commands rejected of {storm['sent']} sent")
    assert storm["during"]["rejected"] >= 0.8 * storm["sent"]


def test_valid_controller_keeps_control_under_the_storm(storm):
    assert storm["during"]["fresh"] >= 0.5
    assert storm["error_during"] < storm["error_baseline"] + 0.005
    assert storm["error_during"] < 0.02


def test_no_node_dies_under_the_storm(storm):
    assert all(storm["alive"].values()), storm["alive"]
