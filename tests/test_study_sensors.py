"""Sensor errors, the control delay and joint friction of the robustness studies
(coop_bringup.study_sensors, issue 15), each against an expectation that does not come
from the code under test: a delay of d periods shifts the applied torque sequence by d
samples; viscous friction b takes b |qd|^2 out of the arms' energy (Coulomb c,
c qd tanh(qd / v_s)); zero-mean noise leaves the mean steady state where it was within
its standard error; a wrist force offset b_1 on arm 1 leaves the force law's true
internal force at -b_1 / 2.  And a case with none of them is the sweep's point."""
from __future__ import annotations

import math

import numpy as np
import pytest

from coop_bringup.closed_loop import plan_case_study, run_closed_loop
from coop_bringup.config import parameter_file
from coop_bringup.study import StudyOptions, run_study
from coop_bringup.study_sensors import JointFriction, SensorModel, StudySimulator
from coop_bringup.sweep_point import run_point
from coop_control.laws import ControlLaw, LawOutput, make_law
from coop_model import CaseStudyParameters, CooperativeModel
from coop_sim.simulator import ClosedChainSimulator

DURATION = 0.4


@pytest.fixture(scope="module")
def setup():
    params = CaseStudyParameters.defaults()
    n_steps = int(round(DURATION / params.control_period))
    reference = plan_case_study(params, n_steps * params.control_period)
    return params, reference, n_steps


def _run(setup, law, *, radius=0.105, sensors=None, seed=0, delay=0, friction=None):
    params, reference, n_steps = setup
    simulator = StudySimulator.assembled(CooperativeModel.from_parameters(params, radius=radius),
                                         params.initial_object_pose)
    simulator.friction = friction
    if isinstance(law, str):
        law = make_law(law, CooperativeModel.from_parameters(params), params.gains,
                       control_period=params.control_period)
    measure = None if sensors is None else sensors.measurement(n_steps + 1, seed, 0)
    return run_closed_loop(simulator, [law], [(0, 0)], reference, n_steps,
                           params.control_period, params.gains, sensors=measure,
                           command_delay=delay)


class _OpenLoop(ControlLaw):
    """Torques from the reference alone (the nominal gravity torques at q_d plus a
    feedforward): the same sequence whatever the arms do."""

    name = "open_loop"

    def compute(self, measurement, reference):
        return LawOutput(self.model.gravity_compensation(reference.q) + self.kd * reference.qd)


@pytest.mark.parametrize("delay", [1, 3])
def test_a_delay_of_d_periods_shifts_the_applied_torques_by_d_samples(setup, delay):
    params = setup[0]
    law = _OpenLoop(CooperativeModel.from_parameters(params), params.gains)
    prompt = _run(setup, law).effort          # effort[k]: the torque held before sample k
    late = _run(setup, law, delay=delay).effort
    assert np.array_equal(late[1 + delay:], prompt[1:len(prompt) - delay])
    assert np.array_equal(late[1:1 + delay], np.repeat(prompt[1:2], delay, axis=0))  # held tau_0


def test_in_closed_loop_the_answer_to_state_k_is_applied_over_period_k_plus_d(setup):
    run = _run(setup, "object_space", delay=2)
    k = np.arange(len(run) - 1)
    assert np.array_equal(run.effort[1:], run.tau[np.maximum(k - 2, 0)])


def _energy_balance(friction, steps=400):
    """Energy lost by the falling, unactuated arms, and the friction's work, over
    ``steps`` periods (trapezoidal rule on the recorded speeds)."""
    params = CaseStudyParameters.defaults()
    simulator = StudySimulator.assembled(CooperativeModel.from_parameters(params, radius=0.105),
                                         params.initial_object_pose)
    simulator.friction = friction
    dt = params.control_period
    energy = [simulator.energy()]
    power = [0.0]
    for _ in range(steps):
        simulator.step(np.zeros(6), dt)
        qd = simulator.state.qd
        energy.append(simulator.energy())
        power.append(float(friction.torque(qd) @ qd))
        assert np.array_equal(simulator.torque, np.zeros(6))   # effort: the motor's only
    work = float(np.sum(0.5 * dt * (np.array(power[1:]) + np.array(power[:-1]))))
    return energy[-1] - energy[0], work, np.abs(simulator.state.qd).max()


def test_viscous_friction_b_dissipates_b_qd_squared():
    b = np.array([0.5, 0.4, 0.3, 0.5, 0.4, 0.3])
    lost, work, speed = _energy_balance(JointFriction(b, np.zeros(6)))
    assert speed > 1.0                      # the arms really move
    assert work < -0.5                      # and friction really takes energy out
    assert lost == pytest.approx(work, rel=1e-4)


def test_coulomb_friction_dissipates_c_qd_tanh_qd_over_the_slip_velocity():
    lost, work, _ = _energy_balance(JointFriction(np.zeros(6), np.full(6, 0.5), 0.02))
    assert work < -0.5
    assert lost == pytest.approx(work, rel=1e-4)


def test_without_friction_the_study_simulator_is_the_simulator():
    params = CaseStudyParameters.defaults()
    model = CooperativeModel.from_parameters(params, radius=0.105)
    plain = ClosedChainSimulator.assembled(model, params.initial_object_pose)
    study = StudySimulator.assembled(model, params.initial_object_pose)
    study.friction = JointFriction(np.zeros(6), np.zeros(6))
    for k in range(50):
        tau = model.gravity_compensation(plain.state.q) + 0.1 * math.sin(k)
        plain.step(tau, 1e-3)
        study.step(tau, 1e-3)
    assert np.array_equal(plain.state.q, study.state.q)
    assert np.array_equal(plain.outputs.tip_wrenches, study.outputs.tip_wrenches)


def _steady(run):
    return np.concatenate([run.steady_state(run.object_error), run.steady_state(run.internal_wrench)])


@pytest.mark.parametrize("law, noise, compared", [
    ("object_space", dict(encoder_noise=1e-4, velocity_noise=1e-3), slice(0, 6)),
    # wrist noise moves the object only at second order (~1e-10 m): the wrench is compared
    ("object_space_force", dict(ft_force_noise=0.5, ft_moment_noise=0.01), slice(3, 6)),
])
def test_zero_mean_noise_leaves_the_mean_steady_state_within_its_standard_error(
        setup, law, noise, compared):
    """Steady object error (x, y, yaw) and internal wrench (fx, fy, mz): the noiseless
    run against the mean of eight noise draws, within 4 standard errors of that mean."""
    exact = _steady(_run(setup, law))[compared]
    sensors = SensorModel.from_values(noise, 6)
    noisy = np.array([_steady(_run(setup, law, sensors=sensors, seed=seed))[compared]
                      for seed in range(8)])
    error = noisy.std(axis=0, ddof=1) / math.sqrt(len(noisy))
    assert np.all(error > 0.0)              # the noise did reach the steady state
    assert np.all(np.abs(noisy.mean(axis=0) - exact) <= 4.0 * error), \
        (noisy.mean(axis=0) - exact) / error


def test_a_wrist_force_offset_moves_the_force_laws_true_internal_force_by_minus_half_of_it(setup):
    """The loop drives the measured h_i = h_i,true + (b_1 - b_2) / 2 to its set point."""
    bias = SensorModel.from_values({"ft_force_bias": [2.0, -1.0, 0.0, 0.0]}, 6)
    biased = _run(setup, "object_space_force", sensors=bias).internal_wrench[-1, :2]
    exact = _run(setup, "object_space_force").internal_wrench[-1, :2]
    assert biased - exact == pytest.approx([-1.0, 0.5], abs=1e-3)


def test_the_noise_of_a_case_is_its_own_and_the_same_for_every_law():
    sensors = SensorModel.from_values({"encoder_noise": 1e-4, "ft_force_noise": 0.5}, 6)
    first = sensors.offsets(10, 0, 3)
    assert all(np.array_equal(a, b) for a, b in zip(first, sensors.offsets(10, 0, 3)))
    assert not np.array_equal(first[0], sensors.offsets(10, 0, 4)[0])
    # switching another noise on leaves the encoder's draws as they were
    more = SensorModel.from_values({"encoder_noise": 1e-4, "velocity_noise": 1e-3}, 6)
    assert np.array_equal(first[0], more.offsets(10, 0, 3)[0])


def test_a_case_with_no_uncertainty_but_the_radius_is_the_sweeps_point(tmp_path):
    radius = 0.1 + 1e-3 * 5.0               # the sweep's true radius at +5 mm
    study = tmp_path / "radius.yaml"
    study.write_text(f"model:\n  object.radius: {{plant: {radius!r}, belief: base}}\n")
    result = run_study(StudyOptions(study_file=study, cases=1, duration=0.5, jobs=1),
                       tmp_path / "out", plots=False, progress=False)
    for row in result.rows:
        point = run_point(str(parameter_file()), row["law"], 5.0, 1.0, 0.5,
                          ("kp", "k_object", "kf", "ki"))
        for column in ("status", "verdict", "internal_force_norm", "internal_force_normal",
                       "internal_moment", "object_error_x", "object_error_y", "object_error_yaw",
                       "arm2_tip_force_norm", "saturation_steps", "simulated_s"):
            assert row[column] == point[column], (row["law"], column)
