"""The compiled closed loop (coop_bringup.fused_loop, issue 15) is the Python loop of
coop_bringup.closed_loop, run in one numba call: for every built-in law, with and
without the studies' uncertainty, through the fallback, the brake, the soft start,
the effort limit and a divergence, both paths record the same run (the same kernels
in the same order: equal to the last bit, asserted to 1e-12 of each series' scale),
leave the simulator in the same state and raise the same error.  What the kernel does
not model takes the Python path, and says so."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from coop_bringup.closed_loop import (ClosedLoopRun, plan_case_study, run_case_study,
                                      run_closed_loop)
from coop_bringup.fused_loop import fusable, loop_of
from coop_bringup.study_sensors import JointFriction, SensorModel, SensorOffsets, StudySimulator
from coop_bringup.sweep_point import scale_gains
from coop_control.soft_start import SoftStart
from coop_control.laws import JointSpaceLaw, make_law
from coop_model import CaseStudyParameters, CooperativeModel
from coop_sim.actuation import Actuation
from coop_sim.simulator import SimulationDiverged

LAWS = ("joint_space", "object_space", "object_space_force")
DURATION = 0.4
SERIES = ("q", "qd", "tau", "effort", "object_pose", "object_twist", "tip_wrenches",
          "internal_wrench", "object_space_error")


@pytest.fixture(scope="module")
def setup():
    params = CaseStudyParameters.defaults()
    n_steps = int(round(DURATION / params.control_period))
    return params, plan_case_study(params, n_steps * params.control_period), n_steps


def assert_same_run(fused: ClosedLoopRun, python: ClosedLoopRun) -> None:
    assert (fused.path, python.path) == ("fused", "python")
    for name in SERIES:
        a, b = getattr(fused, name), getattr(python, name)
        assert np.array_equal(np.isnan(a), np.isnan(b)), name
        scale = max(1.0, float(np.nanmax(np.abs(b), initial=0.0)))
        assert float(np.nanmax(np.abs(a - b), initial=0.0)) <= 1e-12 * scale, name


def both_paths(setup, law: str, *, plant_radius=0.105, belief=None, sensors=None, delay=0,
               friction=None, effort_limit=np.inf, soft_start=None, actuation=None):
    """(fused run, Python run, fused simulator, Python simulator) of one loop."""
    params, reference, n_steps = setup
    runs, sims = [], []
    for fused in (True, False):
        simulator = StudySimulator.assembled(
            CooperativeModel.from_parameters(params, radius=plant_radius), params.initial_object_pose)
        simulator.friction = friction
        simulator.effort_limit = np.full(6, effort_limit)
        nominal = belief or CooperativeModel.from_parameters(params)
        controller = make_law(law, nominal, params.gains, control_period=params.control_period)
        runs.append(run_closed_loop(simulator, [controller], [(0, 0)], reference, n_steps,
                                    params.control_period, params.gains, sensors=sensors,
                                    command_delay=delay, fused=fused,
                                    soft_start=None if soft_start is None else soft_start(),
                                    actuation=None if actuation is None else actuation()))
        sims.append(simulator)
    return runs[0], runs[1], sims[0], sims[1]


@pytest.mark.parametrize("law", LAWS)
def test_the_case_study_runs_compiled_and_matches_the_python_loop(setup, law):
    params, reference, _ = setup
    fused = run_case_study(params, law, duration=DURATION, trajectory=reference)
    assert fused.path == "fused"                   # what run_case_study picks by itself
    _, slow, _, _ = both_paths(setup, law)
    assert_same_run(fused, slow)


@pytest.mark.parametrize("law", LAWS)
def test_with_every_uncertainty_of_a_study_both_paths_agree(setup, law):
    params = setup[0]
    sensors = SensorModel.from_values({"encoder_bias": 1e-3, "encoder_noise": 2e-4,
                                       "velocity_noise": 1e-3, "ft_force_bias": [0.5, -0.2, 0.1, 0.3],
                                       "ft_force_noise": 0.3, "ft_moment_noise": 0.01}, 6)
    friction = JointFriction(np.full(6, 0.2), np.full(6, 0.1), 0.02)
    nominal = CooperativeModel.from_parameters(params)
    belief = dataclasses.replace(nominal, arms=tuple(dataclasses.replace(arm, mass=arm.mass * 1.1)
                                                     for arm in nominal.arms))
    fused, python, sim_f, sim_p = both_paths(
        setup, law, plant_radius=0.108, belief=belief, delay=1, friction=friction,
        sensors=sensors.measurement(setup[2] + 1, 7, 3))
    assert_same_run(fused, python)
    assert np.array_equal(sim_f.state.q, sim_p.state.q) and sim_f.t == sim_p.t
    assert not np.array_equal(fused.effort[1:], fused.tau[:-1])   # the delay is in effect


def test_refused_states_hold_then_brake_then_soft_start_the_same_way(setup):
    """NaN encoder readings over samples 100-199 make every law refuse those states:
    the actuation holds the last command for hold_timeout, then brakes; when the
    readings come back the arms are off the reference and not in control, so the
    controller soft-starts."""
    n = setup[2] + 1
    offsets = np.zeros((n, 6))
    offsets[100:200] = np.nan
    sensors = SensorOffsets(offsets, np.zeros((n, 6)), np.zeros((n, 2, 3)))
    soft_starts: list[SoftStart] = []

    def soft_start() -> SoftStart:
        soft_starts.append(SoftStart(0.1, 0.005))
        return soft_starts[-1]

    for law in LAWS:
        fused, python, _, _ = both_paths(setup, law, sensors=sensors, soft_start=soft_start)
        assert_same_run(fused, python)
        assert np.isnan(fused.tau[100:200]).all() and np.isfinite(fused.tau[200:]).all()
        assert np.array_equal(fused.effort[101:150], np.repeat(fused.tau[99:100], 49, axis=0))  # held
        assert not np.array_equal(fused.effort[152], fused.tau[99])                             # braked
    fused_engagements = [s.engagements for s in soft_starts[0::2]]
    python_engagements = [s.engagements for s in soft_starts[1::2]]
    assert fused_engagements == python_engagements and min(fused_engagements) >= 1


def test_the_effort_limit_clips_and_counts_alike(setup):
    limit = np.full(6, 15.0)
    actuation = lambda: Actuation(0.05, np.array([25.0, 20.0, 15.0] * 2), limit)  # noqa: E731
    for law in LAWS:
        fused, python, sim_f, sim_p = both_paths(setup, law, actuation=actuation, effort_limit=15.0)
        assert_same_run(fused, python)
        assert np.abs(fused.effort).max() <= 15.0 and np.abs(fused.tau).max() > 15.0


def test_a_divergence_raises_the_same_error_at_the_same_state(setup):
    n = setup[2] + 1
    offsets = np.zeros((n, 6))
    offsets[50:] = 3.0                      # the encoders jump by 3 rad: the arms are flung
    sensors = SensorOffsets(offsets, np.zeros((n, 6)), np.zeros((n, 2, 3)))
    errors, states = [], []
    for fused in (True, False):
        params, reference, n_steps = setup
        simulator = StudySimulator.assembled(CooperativeModel.from_parameters(params, radius=0.105),
                                             params.initial_object_pose)
        law = make_law("joint_space", CooperativeModel.from_parameters(params),
                       scale_gains(params.gains, ["kp"], 50.0))
        with pytest.raises(SimulationDiverged) as caught:
            run_closed_loop(simulator, [law], [(0, 0)], reference, n_steps, params.control_period,
                            params.gains, sensors=sensors, fused=fused)
        errors.append(str(caught.value))
        states.append((simulator.t, simulator.state.q, simulator.saturation_steps))
    assert errors[0] == errors[1]
    assert states[0][0] == states[1][0] and np.array_equal(states[0][1], states[1][1])
    assert states[0][2] == states[1][2]


class _Halved(JointSpaceLaw):
    """A plug-in-style subclass of a built-in law: the kernel does not know it."""

    name = "halved"

    def compute(self, measurement, reference):
        out = super().compute(measurement, reference)
        return type(out)(0.5 * out.torque, None)


def test_what_the_kernel_does_not_model_takes_the_python_path_and_says_why(setup):
    params, reference, n_steps = setup
    nominal = CooperativeModel.from_parameters(params)
    simulator = StudySimulator.assembled(CooperativeModel.from_parameters(params, radius=0.105),
                                         params.initial_object_pose)
    plug_in = _Halved(nominal, params.gains)
    assert "_Halved" in fusable(simulator, [plug_in], [(0, 0)])
    run = run_closed_loop(simulator, [plug_in], [(0, 0)], reference, 20, params.control_period,
                          params.gains)
    assert run.path == "python"
    with pytest.raises(ValueError, match="cannot run compiled: its law _Halved"):
        run_closed_loop(simulator, [plug_in], [(0, 0)], reference, 20, params.control_period,
                        params.gains, fused=True)
    laws = [make_law(name, nominal, params.gains) for name in ("joint_space", "object_space")]
    assert fusable(simulator, laws, [(0, 0), (10, 1)]) == "it switches laws"
    assert "Python callable" in fusable(simulator, laws[:1], [(0, 0)], sensors=lambda *a: a)
    assert [loop_of(name) for name in LAWS] == ["compiled"] * 3


class _Raising(JointSpaceLaw):
    """A plug-in law with a bug: it raises at every state."""

    name = "raising"

    def compute(self, measurement, reference):
        raise RuntimeError("my bug")


def test_a_law_that_never_answers_is_a_study_error_naming_its_exception(setup):
    """Both paths count the refused states and keep the first reason; a case whose law
    refused every state is an ``error`` row saying why, not a run judged on the
    braking arms."""
    from coop_bringup.sweep_point import PointSetup, _finished
    params, reference, n_steps = setup
    simulator = StudySimulator.assembled(CooperativeModel.from_parameters(params, radius=0.105),
                                         params.initial_object_pose)
    law = _Raising(CooperativeModel.from_parameters(params), params.gains)
    run = run_closed_loop(simulator, [law], [(0, 0)], reference, n_steps, params.control_period,
                          params.gains)
    assert run.path == "python" and run.refused == len(run)
    assert "law raising fails at the state stamped 0.000000 s: RuntimeError: my bug" in run.refusal
    row = _finished(PointSetup(params, reference, n_steps, np.full(6, np.inf)), run, 0)
    assert row["status"] == "error" and "my bug" in row["message"]
    n = n_steps + 1
    offsets = np.zeros((n, 6))
    offsets[10:20] = np.nan
    fused, python, _, _ = both_paths(setup, "object_space",
                                     sensors=SensorOffsets(offsets, np.zeros((n, 6)), np.zeros((n, 2, 3))))
    assert fused.refused == python.refused == 10
    assert fused.refusal == python.refusal == ("law object_space returns a torque that is not 6 "
                                               "finite values at the state stamped 0.010000 s")
