"""Fault injection (issue 6, item 2): malformed effort commands in REAL-TIME mode
(lock-step is covered in test_graph_lockstep.py).  A real-time simulator without a
controller, driven by a test node: one valid command, then wrong names, wrong order,
wrong length, NaN, Inf, a stale and a future stamp; each is rejected, counted under
its reason, reported on diagnostics and never applied."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from coop_bringup.graph import InProcessGraph
from coop_model.cooperative import JOINT_NAMES
from coop_sim.command_gate import REJECTION_REASONS
from helpers.ros_probe import arrays, effort_command, probe_factory, stamp_ns

BAD = 123.0
EXPECTED = {"joint_names": 2, "size": 1, "non_finite": 2, "stale": 1, "future": 1, "malformed": 0}


@pytest.fixture(scope="module")
def real_time():
    probes: list = []
    g = InProcessGraph(with_controller=False, duration=0.0,
                       sim={"mode": "real_time", "use_sim_time": False, "diagnostics_period": 0.01},
                       extra_nodes=[probe_factory(probes, publish_efforts=True)])
    try:
        probe, sim = probes[0], g.sim_node
        g.spin_until(g.discovered, 30.0, "discovery")
        g.spin_until(lambda: probe.effort_publisher.get_subscription_count() >= 1, 30.0, "discovery")
        sim.start()
        g.spin_until(lambda: len(probe.joint_states) >= 5, 30.0, "joint states")
        state = probe.joint_states[-1]
        good_stamp = stamp_ns(state.header.stamp)
        good = sim.simulator.model.gravity_compensation(np.array(state.position))
        probe.effort_publisher.publish(effort_command(JOINT_NAMES, good, good_stamp))
        g.spin_until(lambda: sim._last_applied_ns == good_stamp, 10.0, "valid command applied")
        g.spin_until(lambda: len(probe.joint_states) >= 10, 30.0, "joint states")
        now = stamp_ns(probe.joint_states[-1].header.stamp)
        bad = [
            effort_command(tuple(reversed(JOINT_NAMES)), [BAD] * 6, now),
            effort_command([f"joint{i}" for i in range(6)], [BAD] * 6, now),
            effort_command(JOINT_NAMES, [BAD] * 5, now),
            effort_command(JOINT_NAMES, [BAD] * 5 + [math.nan], now),
            effort_command(JOINT_NAMES, [BAD] * 5 + [math.inf], now),
            effort_command(JOINT_NAMES, [BAD] * 6, good_stamp - 1_000_000),     # older than the applied one
            effort_command(JOINT_NAMES, [BAD] * 6, now + 1_000_000_000),        # 1 s ahead of any state
        ]
        sent_at = len(probe.joint_states)
        for msg in bad:
            probe.effort_publisher.publish(msg)
        g.spin_until(lambda: sum(sim.rejected_commands.values()) >= len(bad), 10.0, "rejections")
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            g.executor.spin_once(timeout_sec=0.01)
        return {"graph": g, "sim": sim, "probe": probe, "good_stamp": good_stamp, "good": good,
                "sent_at": sent_at, "rejected": dict(sim.rejected_commands),
                "last_applied": sim._last_applied_ns, "diagnostics": dict(probe.last_diagnostics("coop_sim"))}
    finally:
        g.close()


@pytest.mark.parametrize("reason", REJECTION_REASONS)
def test_real_time_malformed_command_is_rejected_and_counted_under_its_reason(real_time, reason):
    assert real_time["rejected"][reason] == EXPECTED[reason]


@pytest.mark.parametrize("reason", REJECTION_REASONS)
def test_real_time_rejections_are_reported_on_diagnostics_per_reason(real_time, reason):
    assert real_time["diagnostics"][f"rejected_{reason}"] == str(EXPECTED[reason])
    assert real_time["diagnostics"]["mode"] == "real_time"


def test_real_time_malformed_commands_are_never_applied(real_time):
    efforts = arrays(real_time["probe"].joint_states, "effort")
    assert np.isfinite(efforts).all()
    assert not np.any(np.isclose(efforts, BAD))
    assert real_time["last_applied"] == real_time["good_stamp"]   # nothing newer was taken


def test_real_time_valid_command_before_the_malformed_ones_was_applied(real_time):
    efforts = arrays(real_time["probe"].joint_states, "effort")
    assert any(np.array_equal(e, real_time["good"]) for e in efforts)


def test_real_time_rejection_is_logged_with_its_reason(real_time):
    lines = real_time["probe"].log_lines("coop_sim")
    assert any(line.startswith("rejected effort command: ") for line in lines), lines
