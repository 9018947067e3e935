"""The actuation core (coop_sim.actuation), without ROS: what reaches the joints each
period, and the plant stepped with it, as the simulator node and the ROS-free loop run
them.  A command is applied clipped to the effort limit (counted when clipped); no
command holds the last one for hold_timeout, then brakes (counted missed); an
emergency stop brakes fresh commands (not missed); the plant stamps state k at k
periods, ends at its duration, and ends at a diverging step on the last good state."""
from __future__ import annotations

import math

import numpy as np
import pytest

from coop_model import CooperativeModel
from coop_sim.actuation import Actuation, Plant
from coop_sim.simulator import ClosedChainSimulator, SimulationDiverged

DAMPING = np.array([25.0, 20.0, 15.0, 25.0, 20.0, 15.0])
Q = np.full(6, 0.3)
QD = np.linspace(-1.0, 1.0, 6)
COMMAND = np.array([100.0, -100.0, 10.0, 0.0, 49.0, -51.0])


def gravity(q: np.ndarray) -> np.ndarray:
    return 2.0 * q


def brake() -> np.ndarray:
    return gravity(Q) - DAMPING * QD


def test_a_command_within_the_limit_is_applied_as_it_is():
    actuation = Actuation(0.05, DAMPING, 1000.0)
    np.testing.assert_array_equal(actuation.apply(0.0, Q, QD, COMMAND, gravity), COMMAND)
    assert (actuation.missed, actuation.saturation_steps, actuation.braking) == (0, 0, False)


def test_a_command_beyond_the_limit_is_clipped_and_counted():
    actuation = Actuation(0.05, DAMPING, 50.0)
    applied = actuation.apply(0.0, Q, QD, COMMAND, gravity)
    np.testing.assert_array_equal(applied, [50.0, -50.0, 10.0, 0.0, 49.0, -50.0])
    np.testing.assert_array_equal(actuation.saturated, [True, True, False, False, False, True])
    assert actuation.saturation_steps == 1


def test_without_a_command_the_last_is_held_for_hold_timeout_then_the_arms_are_braked():
    actuation = Actuation(0.002, DAMPING)
    actuation.apply(0.0, Q, QD, COMMAND, gravity)
    for t in (0.001, 0.002):
        np.testing.assert_array_equal(actuation.apply(t, Q, QD, None, gravity), COMMAND)
    np.testing.assert_array_equal(actuation.apply(0.003, Q, QD, None, gravity), brake())
    assert actuation.missed == 3 and actuation.braking


def test_before_any_command_the_arms_are_braked_at_once():
    actuation = Actuation(0.05, DAMPING)
    np.testing.assert_array_equal(actuation.apply(0.0, Q, QD, None, gravity), brake())
    assert actuation.missed == 1


def test_an_emergency_stop_brakes_fresh_commands_without_counting_them_missed():
    actuation = Actuation(0.05, DAMPING)
    actuation.emergency_stop = True
    np.testing.assert_array_equal(actuation.apply(0.0, Q, QD, COMMAND, gravity), brake())
    np.testing.assert_array_equal(actuation.apply(0.001, Q, QD, None, gravity), brake())  # no hold
    assert actuation.missed == 1 and actuation.braking
    actuation.emergency_stop = False
    np.testing.assert_array_equal(actuation.apply(0.002, Q, QD, COMMAND, gravity), COMMAND)
    assert not actuation.braking


def test_gravity_is_only_evaluated_to_brake():
    def unused(q):
        raise AssertionError("evaluated")
    actuation = Actuation(0.05, DAMPING)
    actuation.apply(0.0, Q, QD, COMMAND, unused)
    actuation.apply(0.001, Q, QD, None, unused)


@pytest.mark.parametrize("settings, reason", [
    ((-1.0, DAMPING, 50.0), "hold_timeout must be finite and >= 0 s"),
    ((0.05, DAMPING[:5], 50.0), "brake_damping must be 6 values finite and > 0"),
    ((0.05, np.full(6, math.inf), 50.0), "brake_damping must be 6 values finite and > 0"),
    ((0.05, DAMPING, 0.0), "effort_limit must be 6 values > 0"),
    ((0.05, DAMPING, math.nan), "effort_limit must be 6 values > 0"),
], ids=["hold", "damping_size", "damping_inf", "limit_zero", "limit_nan"])
def test_bad_settings_are_refused_naming_them_and_the_old_ones_kept(settings, reason):
    actuation = Actuation(0.05, DAMPING, 50.0)
    with pytest.raises(ValueError, match=reason):
        actuation.configure(*settings)
    np.testing.assert_array_equal(actuation.apply(0.0, Q, QD, COMMAND, gravity)[:2], [50.0, -50.0])


@pytest.fixture
def simulator(params):
    return ClosedChainSimulator.assembled(CooperativeModel.from_parameters(params, radius=0.105),
                                          params.initial_object_pose)


def test_the_plant_stamps_state_k_at_k_periods_and_counts_fresh_steps(simulator):
    plant = Plant(simulator, Actuation(0.05, DAMPING), 0.001)
    hold = simulator.model.gravity_compensation(simulator.state.q)
    for command in (hold, None, hold):
        assert plant.advance(command)
    assert (plant.steps, plant.fresh_steps, plant.stamp_ns) == (3, 2, 3_000_000)
    np.testing.assert_array_equal(simulator.torque, hold)


def test_the_plant_ends_at_its_duration(simulator):
    plant = Plant(simulator, Actuation(0.05, DAMPING), 0.001, duration=0.003)
    assert [plant.advance(None) for _ in range(4)] == [True, True, True, False]
    assert plant.finished and plant.divergence is None and plant.steps == 3


def test_the_plant_ends_at_a_diverging_step_on_the_last_good_state(simulator):
    plant = Plant(simulator, Actuation(0.05, DAMPING), 0.001)
    before = simulator.state
    assert not plant.advance(np.full(6, 1e6))
    assert isinstance(plant.divergence, SimulationDiverged) and plant.finished
    assert simulator.t == 0.0 and plant.steps == 0
    np.testing.assert_array_equal(simulator.state.q, before.q)
    assert not plant.advance(None) and plant.actuation.missed == 0   # nothing more applied


@pytest.mark.parametrize("period, duration", [(0.0, 0.0), (math.nan, 0.0), (0.001, -1.0)])
def test_the_plant_refuses_a_bad_period_or_duration(simulator, period, duration):
    with pytest.raises(ValueError, match="period must be finite and > 0 s|duration must be finite"):
        Plant(simulator, Actuation(0.05, DAMPING), period, duration)
