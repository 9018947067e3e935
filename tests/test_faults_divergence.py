"""Off the happy path, item 1: a diverged simulation ends the run.

The finding: with ``control_period: 0.1`` the integration diverged at t = 0.3 s and
the simulator then refused every step ("step refused, braking: integration diverged
...", once a second) without ever finishing, so ``InProcessGraph.run`` and the
case-study runner never returned; the last states it had published held
|q| ~ 1e21 rad (finite, so not caught).

The rule: a step whose result is no state of the system (non-finite, the object
beyond the arms' reach, a speed above MAX_SPEED, the grasp off by more than
MAX_CONSTRAINT_VIOLATION) is refused by the simulator core and ends the run: that
state is never published, nothing more is integrated, the final diagnostics say
ERROR, ``diverged: true`` and ``finished: true`` (``diverged: false`` before), the
in-process graph returns with ``sim_node.diverged``, and a process with a
``duration`` exits with status 2 after one error line.

Deterministic repro without a controller: at 0.1 s the braking fallback
tau = g(q) - B qd is itself unstable (B dt / I >> 2): the speeds grow some sixtyfold a
step until a step throws the object out of the arms' reach.  Where exactly the run
stops is computed here with the simulator core alone (:func:`core_braking_only`),
and the graph and the process must stop there."""
from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from std_srvs.srv import Trigger

from coop_bringup.graph import InProcessGraph
from coop_bringup.processes import stop_processes
from coop_model import CooperativeModel
from coop_bringup.config import parameter_file as default_parameter_file
from coop_ros.runtime import make_executor
from coop_sim.simulator import (MAX_CONSTRAINT_VIOLATION, MAX_SPEED, ClosedChainSimulator,
                                SimulationDiverged)
from helpers.ros_probe import arrays, stamp_ns
from test_bag_helpers import ros_env
from test_faults_controller_death import FaultProbe
from test_faults_helpers import VENV_BIN, Listener, StatusProbe, start_node

COARSE = {"control_period": 0.1}
#: no controller: every step is the fallback, and at once
BRAKING_ONLY = {**COARSE, "command_timeout": 0.001, "wait_for_controller": False}
DAMPING = np.array([25.0, 20.0, 15.0, 25.0, 20.0, 15.0])   # the shipped brake_damping
REACH = 0.9 + 0.105        # each arm's links plus the true object radius [m]
BASES = np.array([[0.0, 0.0], [1.0, 0.0]])


def _sane(probe) -> None:
    """Every published state is finite and within the divergence bounds (the object
    centre from the simulator's diagnostics, sent with every state at 0.1 s, and once
    more with the divergence)."""
    q, qd = arrays(probe.joint_states, "position"), arrays(probe.joint_states, "velocity")
    assert np.isfinite(q).all() and np.isfinite(qd).all()
    assert np.abs(qd).max() <= MAX_SPEED
    centres = np.array([[float(v) for v in values["object_pose"].split()[:2]]
                        for _, _, values in probe.levels])
    assert len(centres) == len(q) + 1
    assert np.linalg.norm(centres[:, None, :] - BASES[None], axis=2).max() <= REACH


def _probes(store: dict):
    """Extra-node factories: the fault probe (states, poses, sim levels) and a status
    probe (every node's level and message)."""
    def fault(context):
        store["fault"] = FaultProbe(context)
        return store["fault"]

    def status(context):
        store["status"] = StatusProbe(context)
        return store["status"]
    return [fault, status]


def _spin(g: InProcessGraph, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        g.executor.spin_once(timeout_sec=0.01)


def core_braking_only(params) -> tuple[float, str]:
    """The braking-only run through the simulator core alone: (time of its last good
    state, the core's refusal of the next step)."""
    sim = ClosedChainSimulator.assembled(CooperativeModel.from_parameters(params, radius=0.105),
                                         params.initial_object_pose)
    for _ in range(20):
        state = sim.state
        try:
            sim.step(sim.model.gravity_compensation(state.q) - DAMPING * state.qd, 0.1)
        except SimulationDiverged as exc:
            return sim.t, str(exc).split(": ", 1)[1]
    raise AssertionError("the braking-only run did not diverge within 2 s")


@pytest.fixture(scope="module")
def diverges(params) -> tuple[float, str]:
    t, reason = core_braking_only(params)
    assert 0.5 <= t <= 1.5 and "state left unchanged" in reason
    return t, reason


@pytest.fixture(scope="module")
def braking_only():
    """The simulator alone at 0.1 s, run for 2 s, then 0.5 s more of spinning."""
    probes: dict = {}
    g = InProcessGraph(with_controller=False, duration=2.0, sim=BRAKING_ONLY, extra_nodes=_probes(probes))
    try:
        g.run(timeout=60.0)
        steps_at_return = len(probes["fault"].joint_states)
        _spin(g, 0.5)
        return {"sim": g.sim_node, "probe": probes["fault"], "status": probes["status"],
                "steps_at_return": steps_at_return}
    finally:
        g.close()


def test_graph_run_returns_when_the_simulation_diverges(braking_only, diverges):
    sim = braking_only["sim"]
    assert sim.diverged and sim.finished
    assert sim.simulator.t == pytest.approx(diverges[0])


def test_diverged_simulator_integrates_and_publishes_nothing_more(braking_only, diverges):
    states = braking_only["probe"].joint_states
    assert len(states) == braking_only["steps_at_return"] == round(diverges[0] / 0.1) + 1
    assert stamp_ns(states[-1].header.stamp) == round(diverges[0] * 1e9)
    assert braking_only["sim"].simulator.t == pytest.approx(diverges[0])


def test_the_diverged_state_is_never_published(braking_only):
    probe = braking_only["probe"]
    _sane(probe)
    np.testing.assert_array_equal(np.array(probe.joint_states[-1].position),
                                  braking_only["sim"].simulator.state.q)


def test_final_diagnostics_are_an_error_naming_the_divergence_and_its_time(braking_only, diverges):
    t, reason = diverges
    stamp, level, values = braking_only["probe"].levels[-1]
    assert level == DiagnosticStatus.ERROR
    assert values["diverged"] == "true" and values["finished"] == "true"
    assert stamp == round(t * 1e9)
    _, message, _ = braking_only["status"].last("coop_sim")
    assert message.startswith(f"finished; integration diverged at t = {t:.6g} s (the step to "
                              f"{t + 0.1:.6g} s): ")
    assert reason.split(";")[0] in message


def test_diagnostics_say_not_diverged_until_the_divergence(braking_only):
    levels = braking_only["probe"].levels
    assert len(levels) >= 2
    assert all(values["diverged"] == "false" and values["finished"] == "false" for _, _, values in levels[:-1])


def test_diverged_run_with_a_duration_asks_for_exit_status_2(braking_only):
    assert braking_only["sim"].exit_code == 2


def test_diverged_run_without_a_duration_stops_but_keeps_its_process():
    """``duration: 0`` runs until stopped: the divergence ends the stepping and is
    reported, the node stays up (no exit status)."""
    probes: dict = {}
    with InProcessGraph(with_controller=False, duration=0.0, sim=BRAKING_ONLY,
                        extra_nodes=_probes(probes)) as g:
        g.run(timeout=60.0)
        _spin(g, 0.2)
        assert g.sim_node.diverged and g.sim_node.exit_code is None
        _, level, values = probes["fault"].levels[-1]
        assert level == DiagnosticStatus.ERROR and values["diverged"] == "true"


def test_the_reported_repro_with_a_controller_at_0_1_s_ends_instead_of_hanging():
    """Controller, IK (k_clik lowered to keep its own RK4 stable) and simulator at
    0.1 s: the joint-space law diverges the closed loop; the graph returns."""
    probes: dict = {}
    with InProcessGraph(law="joint_space", duration=2.0, sim=COARSE, controller=COARSE,
                        ik={**COARSE, "k_clik": 20.0}, extra_nodes=_probes(probes)) as g:
        g.run(timeout=60.0)
        _spin(g, 0.2)
        assert g.sim_node.diverged
        _sane(probes["fault"])
        _, level, values = probes["fault"].levels[-1]
        assert level == DiagnosticStatus.ERROR and values["diverged"] == "true"


# -- the simulator core ---------------------------------------------------------------

@pytest.fixture
def sim(params):
    return ClosedChainSimulator.assembled(CooperativeModel.from_parameters(params, radius=0.105),
                                          params.initial_object_pose)


@pytest.mark.parametrize("torque, dt, reason", [
    (1e300, 1e-3, "entry .* of the state .* is -?(nan|inf)"),  # overflows: non-finite
    (1e6, 1e-3, "beyond the arm's reach"),       # the object thrown a metre in one step
    (1e8, 1e-5, "speed .* beyond the bound 1000"),   # 8e3 rad/s before it has moved
], ids=["non_finite", "out_of_reach", "too_fast"])
def test_a_step_beyond_a_bound_is_refused_naming_it_and_leaves_the_state(sim, torque, dt, reason):
    before = sim.state
    with pytest.raises(SimulationDiverged, match=f"integration diverged at t = 0 s.*{reason}") as caught:
        sim.step(np.full(6, torque), dt)
    assert isinstance(caught.value, ValueError)
    assert sim.t == 0.0
    np.testing.assert_array_equal(sim.state.q, before.q)
    np.testing.assert_array_equal(sim.state.qd, before.qd)


def test_a_step_off_the_grasp_is_refused(sim):
    """20 N m on every joint held over one 0.1 s step from rest: RK4 cannot follow the
    chain, and its result is millimetres off the grasp (the projection's single
    Gauss-Newton step does not bring it back)."""
    before = sim.state
    with pytest.raises(SimulationDiverged, match=r"at t = 0 s .*grasp constraint .*violated by"):
        sim.step(np.full(6, 20.0), 0.1)
    assert sim.t == 0.0
    np.testing.assert_array_equal(sim.state.q, before.q)
    assert sim.constraint_violation()[0] <= MAX_CONSTRAINT_VIOLATION


# -- as processes ---------------------------------------------------------------------

@pytest.fixture
def listener():
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Listener(context)
    executor = make_executor(context)
    executor.add_node(node)
    yield node, executor
    executor.remove_node(node)
    node.destroy_node()
    executor.shutdown()
    rclpy.try_shutdown(context=context)


def _spin_until(executor, done, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
    return done()


def test_diverging_sim_node_process_exits_with_status_2_after_one_error_line(listener, tmp_path,
                                                                           diverges):
    node, executor = listener
    process = start_node("sim_node", {**BRAKING_ONLY, "duration": 2.0, "autostart": False}, tmp_path)
    try:
        start = node.triggers["start"]
        assert _spin_until(executor, lambda: start.service_is_ready() and process.poll() is None, 120.0)
        future = start.call_async(Trigger.Request())
        assert _spin_until(executor, lambda: process.poll() is not None, 60.0), "sim_node did not exit"
        _spin_until(executor, lambda: node.last().get("diverged") == "true", 5.0)
    finally:
        stop_processes([process])
    log = "\n".join(p.read_text(errors="replace") for p in tmp_path.glob("sim_node.*.log"))
    assert future.done() and future.result().success
    assert process.returncode == 2, log
    errors = [line for line in log.splitlines() if "[ERROR]" in line]
    assert len(errors) == 1, log
    assert f"integration diverged at t = {diverges[0]:.6g} s" in errors[0]
    assert "exiting with status 2" in errors[0]
    assert "Traceback" not in log
    _, _, level, values = node.diagnostics[-1]
    assert level == DiagnosticStatus.ERROR and values["diverged"] == "true" and values["finished"] == "true"


def test_case_study_runner_with_a_coarse_parameter_file_returns_with_a_failure(tmp_path):
    """The reported repro end to end: ``case_study run --processes --params F`` with
    ``control_period: 0.1`` (and a CLIK gain its RK4 can take) returns, status 2."""
    document = yaml.safe_load(default_parameter_file().read_text())
    document["/**"]["ros__parameters"]["control_period"] = 0.1
    document["coop_ik"]["ros__parameters"]["k_clik"] = 20.0
    params = tmp_path / "coarse.yaml"
    params.write_text(yaml.safe_dump(document))
    result = subprocess.run([str(VENV_BIN / "case_study"), "run", "--law", "joint_space", "--processes",
                             "--params", str(params), "--duration", "2.0"],
                            capture_output=True, text=True, timeout=300, env=ros_env())
    assert result.returncode == 2, result.stderr[-3000:]
    assert "diverged" in result.stdout + result.stderr
    assert "Traceback" not in result.stderr
