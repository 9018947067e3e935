"""The third law, ``object_space_force`` (coop_control.force_law, issue 7): the
object-space law (15) plus an internal-force PI loop on the wrist wrenches.

The 2 s case study (true radius 0.105) is run once per setting for the module."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from coop_bringup.closed_loop import plan_case_study, run_case_study
from coop_control.force_law import ObjectSpaceForceLaw, force_loop_poles
from coop_control.laws import Measurement, Reference, available_laws
from coop_model import CooperativeModel
from coop_bringup.config import parameter_file as default_parameter_file
from coop_model import schema
from coop_model.parameters import Gains, ParameterError, load_parameter_file
from coop_sim.simulator import ClosedChainSimulator

TRUE = 0.105
SQUEEZE = 20.0


@pytest.fixture(scope="module")
def runs(params):
    reference = plan_case_study(params, 2.0)
    squeezed = dataclasses.replace(params.gains, squeeze=np.array([SQUEEZE, 0.0, 0.0]))
    return {
        "object_space": run_case_study(params, "object_space", TRUE, 2.0, trajectory=reference),
        "force_0": run_case_study(params, "object_space_force", TRUE, 2.0, trajectory=reference),
        "force_20": run_case_study(params, "object_space_force", TRUE, 2.0, gains=squeezed,
                                   trajectory=reference),
    }


def _force_error(run, squeeze):
    phi = run.object_pose[:, 2]
    desired = squeeze * np.c_[np.cos(phi), np.sin(phi)]   # along the grasp axis, world axes
    return np.linalg.norm(run.steady_state(run.internal_wrench[:, :2] - desired))


def _at_rest_state(params):
    true = CooperativeModel.from_parameters(params, radius=TRUE)
    return ClosedChainSimulator.assembled(true, params.initial_object_pose)


def test_registered_as_object_space_force():
    assert available_laws()["object_space_force"] is ObjectSpaceForceLaw


def test_zero_squeeze_internal_force_is_below_50_mN_in_the_case_study(runs):
    assert _force_error(runs["force_0"], 0.0) <= 0.05
    assert _force_error(runs["object_space"], 0.0) > 0.1        # what the loop removes


def test_20_N_squeeze_along_the_grasp_axis_is_held_within_1_percent(runs):
    assert _force_error(runs["force_20"], SQUEEZE) <= 0.01 * SQUEEZE


def test_internal_moment_is_regulated_to_zero_unlike_the_object_space_law(runs):
    assert abs(runs["force_0"].steady_state(runs["force_0"].internal_wrench)[2]) < 1e-3
    assert abs(runs["object_space"].steady_state(runs["object_space"].internal_wrench)[2]) > 0.01


@pytest.mark.parametrize("setting", ["force_0", "force_20"])
def test_object_error_is_no_worse_than_the_object_space_law(runs, setting):
    """Every component; the force loop is workless on the object motion up to the
    zero-order hold (a few nm here), hence the 0.1 % allowance."""
    reference = np.abs(runs["object_space"].steady_state(runs["object_space"].object_error))
    error = np.abs(runs[setting].steady_state(runs[setting].object_error))
    assert np.all(error <= reference * (1.0 + 1e-3)), (error, reference)


def test_force_loop_torque_moves_nothing_and_adds_exactly_the_commanded_internal_wrench(
        params, model):
    """J_a^T V u is absorbed by the grasp of the true (larger) disk: stepping from
    rest with it added leaves the motion unchanged and shifts h_i by u."""
    law = ObjectSpaceForceLaw(model, params.gains)
    base, pushed = _at_rest_state(params), _at_rest_state(params)
    q = base.state.q
    tips, centre, _ = law.estimate_object(q)
    u = np.array([3.0, -2.0, 0.4])
    tau = model.gravity_compensation(q)
    base.step(tau, 1e-3)
    pushed.step(tau + law.internal_torque(q, tips, centre, u), 1e-3)
    np.testing.assert_allclose(pushed.state.object_pose, base.state.object_pose, atol=1e-12)
    np.testing.assert_allclose(pushed.state.q, base.state.q, atol=1e-12)
    np.testing.assert_allclose(pushed.outputs.internal_wrench - base.outputs.internal_wrench,
                               u, atol=1e-6)


def test_measured_internal_wrench_equals_the_simulator_ground_truth(params, model):
    sim = _at_rest_state(params)
    sim.step(model.gravity_compensation(sim.state.q) + 1.0, 1e-3)
    law = ObjectSpaceForceLaw(model, params.gains)
    tips, centre, _ = law.estimate_object(sim.state.q)
    np.testing.assert_allclose(law.measured_internal_wrench(tips, centre,
                                                            sim.outputs.tip_wrenches),
                               sim.outputs.internal_wrench, atol=1e-9)


def _one_measurement(params):
    sim = _at_rest_state(params)
    q = sim.state.q
    return Measurement(q, np.zeros(6), sim.outputs.tip_wrenches), Reference(q, np.zeros(6),
                                                                            np.zeros(6))


def test_reset_clears_the_integrator(params, model):
    law = ObjectSpaceForceLaw(model, dataclasses.replace(params.gains,
                                                         squeeze=np.array([10.0, 0, 0])))
    measurement, reference = _one_measurement(params)
    first = law.compute(measurement, reference).torque
    law.compute(measurement, reference)
    assert np.any(law.integral != 0.0)
    law.reset()
    np.testing.assert_array_equal(law.integral, 0.0)
    np.testing.assert_array_equal(law.compute(measurement, reference).torque, first)


def test_without_force_measurement_the_integrator_is_frozen(params, model):
    law = ObjectSpaceForceLaw(model, params.gains)
    measurement, reference = _one_measurement(params)
    law.compute(measurement, reference)
    held = law.integral.copy()
    blind = Measurement(measurement.q, measurement.qd, None)
    law.compute(blind, reference)
    assert not law.force_measured
    np.testing.assert_array_equal(law.integral, held)


def test_integrator_is_clamped_to_the_anti_windup_limit(params, model):
    gains = dataclasses.replace(params.gains, squeeze=np.array([1e4, 0.0, 0.0]))
    law = ObjectSpaceForceLaw(model, gains)
    measurement, reference = _one_measurement(params)
    for _ in range(50):
        law.compute(measurement, reference)
    assert np.all(np.abs(law.integral) <= law.force_integral_limit + 1e-12)
    assert abs(law.integral[0]) == pytest.approx(law.force_integral_limit[0])


@pytest.mark.parametrize("kf, ki", [(1.0, 100.0), (0.5, 1000.0)])
def test_gains_outside_the_one_step_delay_stability_region_are_rejected(params, model, kf, ki):
    gains = dataclasses.replace(params.gains, kf=np.full(3, kf), ki=np.full(3, ki))
    with pytest.raises(ParameterError, match="'kf'.*'ki'.*unstable"):
        ObjectSpaceForceLaw(model, gains)


@pytest.mark.parametrize("field, value", [("kf", [0.2, -0.1, 0.2]), ("ki", [300.0, 300.0]),
                                          ("force_integral_limit", [1.0, 0.0, 1.0]),
                                          ("squeeze", [1.0, float("nan"), 0.0])])
def test_bad_force_gains_are_rejected_naming_the_gain(params, model, field, value):
    with pytest.raises(ParameterError, match=f"'{field}'"):
        ObjectSpaceForceLaw(model, dataclasses.replace(params.gains, **{field: value}))


def test_default_gains_are_stable_with_the_one_step_delay_and_a_plant_gain_margin(params):
    kf, ki = params.gains.kf, params.gains.ki
    for a in (0.5, 1.0, 2.0):
        poles = force_loop_poles(kf[0], ki[0], params.control_period, plant_gain=a)
        assert np.max(np.abs(poles)) < 1.0, (a, poles)


def test_force_gains_come_from_the_parameter_file_and_are_optional(tmp_path):
    flat = load_parameter_file(default_parameter_file())
    gains = Gains.from_parameters(flat, 6)
    np.testing.assert_array_equal(gains.kf, flat["gains.kf"])
    np.testing.assert_array_equal(gains.squeeze, [float(flat["gains.squeeze"]), 0.0, 0.0])
    legacy = {k: v for k, v in flat.items()
              if k not in {"gains.kf", "gains.ki", "gains.squeeze", "gains.force_integral_limit"}}
    old = Gains.from_parameters(legacy, 6)
    np.testing.assert_array_equal(old.ki, schema.lookup("/**", "gains.ki").default)
    np.testing.assert_array_equal(old.squeeze, [0.0, 0.0, 0.0])
    vector = Gains.from_parameters({**flat, "gains.squeeze": [5.0, 1.0, 0.0]}, 6)
    np.testing.assert_array_equal(vector.squeeze, [5.0, 1.0, 0.0])
