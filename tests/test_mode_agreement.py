"""``mode`` (lock_step | real_time) must be set alike on the simulator and the
controller.  Each reads the other's from the other's ``diagnostics`` status (key
``mode``) and reports it as ``peer_mode`` on its own; on a mismatch its level is
ERROR, its message names both modes and the parameter to set, and it logs one error
line.  A lock-step simulator and a real-time controller in one process, and an
agreeing pair."""
from __future__ import annotations

import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from coop_bringup.graph import InProcessGraph
from helpers.ros_probe import probe_factory
from test_faults_helpers import StatusProbe

NODES = ("coop_sim", "coop_controller")


def run(controller_mode: str) -> dict:
    probes, statuses = [], []

    def status_probe(context):
        statuses.append(StatusProbe(context))
        return statuses[-1]
    with InProcessGraph(law="joint_space", duration=0.2, controller={"mode": controller_mode},
                        extra_nodes=[probe_factory(probes), status_probe]) as g:
        g.run()
        g.spin_until(lambda: all(statuses[0].statuses.get(name) for name in NODES), 10.0, "diagnostics")
        return {"probe": probes[0], "statuses": statuses[0].statuses}


@pytest.fixture(scope="module")
def mismatched():
    return run("real_time")


@pytest.fixture(scope="module")
def agreeing():
    return run("lock_step")


@pytest.mark.parametrize("node, own, peer", [("coop_sim", "lock_step", "real_time"),
                                             ("coop_controller", "real_time", "lock_step")])
def test_a_mode_mismatch_is_reported_at_error_naming_both_modes_and_the_parameter(mismatched, node, own,
                                                                                  peer):
    level, message, values = mismatched["statuses"][node][-1]
    assert (values["mode"], values["peer_mode"]) == (own, peer)
    assert level == DiagnosticStatus.ERROR
    assert f"{node} runs {own}" in message and f"runs {peer}" in message
    assert "set parameter 'mode' to the same value on both" in message


@pytest.mark.parametrize("node", NODES)
def test_a_mode_mismatch_is_logged_once(mismatched, node):
    lines = [line for line in mismatched["probe"].log_lines(node) if "mode mismatch" in line]
    assert len(lines) == 1, lines


@pytest.mark.parametrize("node", NODES)
def test_agreeing_modes_report_the_peer_and_no_error(agreeing, node):
    level, message, values = agreeing["statuses"][node][-1]
    assert values["peer_mode"] == "lock_step"
    assert level != DiagnosticStatus.ERROR and "mismatch" not in message
    assert not [line for line in agreeing["probe"].log_lines(node) if "mode mismatch" in line]
