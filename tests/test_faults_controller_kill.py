"""Fault injection (issue 6, item 1b): sim, IK and controller as OS processes in
lock-step (command_timeout 0.05 s wall); the controller process is SIGKILLed mid-run:
the simulator keeps stepping on the fallback and says so on ``diagnostics``; a
restarted controller_node takes over.  Wall times are printed, bounds are generous."""
from __future__ import annotations

import signal
import time

import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from test_faults_helpers import ProcessGraph

SIM = {"mode": "lock_step", "command_timeout": 0.05, "hold_timeout": 0.02,
       "diagnostics_period": 0.01, "duration": 0.0}


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    g = ProcessGraph(tmp_path_factory.mktemp("kill"), sim=SIM, ik={"use_sim_time": True},
                     controller={"use_sim_time": True, "mode": "lock_step"})
    listener = g.listener
    try:
        started = time.monotonic()
        g.up()
        g.spin_until(lambda: listener.steps() >= 300, 60.0, "300 steps")
        before = dict(listener.last())
        g.processes["controller_node"].send_signal(signal.SIGKILL)
        g.processes["controller_node"].wait(timeout=10)
        killed_at = len(listener.diagnostics)
        g.spin_until(lambda: listener.last().get("fallback") == "brake", 30.0, "braking fallback")
        g.spin_for(1.0)
        dead = listener.diagnostics[killed_at:]
        dead_last = dict(listener.last())
        g.launch("controller_node")
        restarted_at = len(listener.diagnostics)
        g.spin_until(lambda: listener.last().get("fallback") == "none", 60.0, "control resumes")
        resumed = dict(listener.last())
        g.spin_until(lambda: listener.steps() >= int(resumed["steps"]) + 300, 60.0, "300 more steps")
        after = dict(listener.last())
        print(f"\ncontroller SIGKILL: before {before['steps']} steps / {before['missed_commands']} missed; "
              f"dead phase to step {dead_last['steps']} ({dead_last['missed_commands']} missed); resumed at "
              f"step {resumed['steps']}; 300 steps later {after['missed_commands']} missed; "
              f"wall {time.monotonic() - started:.1f} s")
        return {"before": before, "dead": dead, "dead_last": dead_last, "resumed": resumed,
                "after": after, "restart": listener.diagnostics[restarted_at:]}
    finally:
        g.close()


def test_sim_keeps_stepping_after_the_controller_process_is_killed(killed):
    assert int(killed["dead_last"]["steps"]) > int(killed["before"]["steps"]) + 20


def test_sim_reports_missed_commands_rising_after_the_kill(killed):
    missed = [int(v["missed_commands"]) for *_, v in killed["dead"]]
    assert missed == sorted(missed)
    assert int(killed["dead_last"]["missed_commands"]) - int(killed["before"]["missed_commands"]) >= 20


def test_sim_reports_the_braking_fallback_at_error_level_after_the_kill(killed):
    braking = [(level, v) for _, _, level, v in killed["dead"] if v["fallback"] == "brake"]
    assert braking
    assert all(level == DiagnosticStatus.ERROR for level, _ in braking)
    assert killed["dead_last"]["fallback"] == "brake"


def test_restarted_controller_process_resumes_control(killed):
    """After the restart commands are answered again: over 300 steps at most 10 % miss
    (a loaded machine can exceed the 50 ms wall timeout now and then)."""
    resumed, after = killed["resumed"], killed["after"]
    steps = int(after["steps"]) - int(resumed["steps"])
    missed = int(after["missed_commands"]) - int(resumed["missed_commands"])
    print(f"\nafter restart: {missed} missed of {steps} steps")
    assert steps >= 300 and missed <= 0.1 * steps
    assert after["fallback"] == "none"
