"""``case_study modes`` (issue 15, item 5): the closed loop linearized at the goal.

The generic helpers on systems with known answers (an exact discrete oscillator, a
map with a known fixed point, synthetic decays); the one-period map against the
closed loop itself; the shipped laws' eigenvalues inside the unit circle; the
object-space slow mode and its explanation; the force loop's poles against their
closed form (theory.md §8.3); the constraint directions of the simulator's own
coordinates; the slowest time constant against the simulated decay; plug-ins; and
the command's bad inputs."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.linalg

from coop_bringup import case_study
from coop_bringup.closed_loop import CaseStudyTask, run_closed_loop
from coop_bringup.modes import (DEADBEAT, ClosedLoopMap, LawStateError, central_jacobian,
                                continuous_equivalents, damping_ratios, fit_decay, goal_reference,
                                linearize, newton_fixed_point, simulated_decay, time_constants)
from coop_control.force_law import force_loop_poles
from coop_control.laws import JointSpaceLaw, LawOutput, make_law
from coop_ik.clik import JointTrajectory
from coop_model import CaseStudyParameters, CooperativeModel
from coop_sim.simulator import ClosedChainSimulator

LAWS = ("joint_space", "object_space", "object_space_force")
T = 1e-3


@pytest.fixture(scope="module")
def shipped():
    return CaseStudyParameters.defaults()


@pytest.fixture(scope="module")
def reference(shipped):
    return goal_reference(shipped, CaseStudyTask.from_file())


@pytest.fixture(scope="module")
def linearized(reference):
    """Every shipped law at gain scale 1, with the full-coordinate check."""
    return {law: linearize(law, reference=reference) for law in LAWS}


# -- the generic helpers ---------------------------------------------------------------

def test_the_linearized_exact_map_of_a_damped_oscillator_gives_its_continuous_eigenvalues():
    omega, zeta = 40.0, 0.3
    a = np.array([[0.0, 1.0], [-omega ** 2, -2 * zeta * omega]])
    step = scipy.linalg.expm(a * T)                    # the exact one-period map
    jac = central_jacobian(lambda x: step @ x, np.array([0.1, -0.2]), 1e-6)
    s = np.sort_complex(continuous_equivalents(np.linalg.eigvals(jac), T))
    assert np.allclose(s, np.sort_complex(np.linalg.eigvals(a)), rtol=1e-7, atol=1e-7)
    assert np.allclose(time_constants(s), 1 / (zeta * omega), rtol=1e-7)
    assert np.allclose(damping_ratios(s), zeta, rtol=1e-7)


def test_newton_finds_the_fixed_point_of_a_nonlinear_map():
    centre = np.array([0.7, -1.2])

    def f(x):   # one Euler step of a damped pendulum about `centre`
        return x + T * np.array([x[1] - centre[1], -np.sin(x[0] - centre[0]) - 0.5 * (x[1] - centre[1])])
    x, residual, iterations = newton_fixed_point(f, np.array([1.2, -1.0]), 1e-6)
    assert np.allclose(x, centre, atol=1e-10) and residual < 1e-4 and iterations < 15


def test_continuous_equivalents_of_a_negative_and_a_deadbeat_z():
    s = continuous_equivalents(np.array([-0.5 + 1e-13j, 0.0, 0.5 * DEADBEAT]), T)
    assert s[0] == pytest.approx(math.log(0.5) / T + 1j * math.pi / T)
    assert np.isneginf(s[1].real) and np.isneginf(s[2].real)
    assert list(time_constants(s[1:])) == [0.0, 0.0]


@pytest.mark.parametrize("oscillatory", [False, True])
def test_a_decay_fit_recovers_a_synthetic_decay_and_its_square(oscillatory):
    tau, omega = 0.3, (25.0 if oscillatory else 0.0)
    t = np.arange(0.0, 1.0, T)
    e = np.exp(-t / tau)
    wave = np.cos(omega * t + 0.4) if oscillatory else 1.0
    y = np.column_stack([5.0 + 2.0 * e * wave + 0.5 * e ** 2, -1.0 - 0.3 * e * wave])
    fit = fit_decay(t + 2.0, y, oscillatory)
    assert fit.tau == pytest.approx(tau, rel=1e-6)
    assert fit.omega == pytest.approx(omega, abs=1e-6)
    assert fit.final == pytest.approx([5.0, -1.0], abs=1e-6)
    assert fit.residual < 1e-6


# -- the closed loop as a map ----------------------------------------------------------

@pytest.mark.parametrize("law_name", LAWS)
def test_the_map_is_one_period_of_the_closed_loop(shipped, reference, linearized, law_name):
    """From a state off the equilibrium, five periods of the map are five samples of
    the closed loop (run_closed_loop, the same simulator and controller core).  (The
    simulator's one-step projection leaves a velocity-constraint drift of order
    |position correction| |velocity| that the chart does not carry: second order at
    the equilibrium, and below 1e-10 this close to it.)"""
    held, goal = reference
    nominal = CooperativeModel.from_parameters(shipped)
    plant = CooperativeModel.from_parameters(shipped, radius=0.105)
    loop = ClosedLoopMap(make_law(law_name, nominal, shipped.gains, control_period=T), plant, held, T)
    z = loop.start(linearized[law_name].equilibrium[:3] + np.array([1e-4, -2e-4, 3e-4]))
    z[3:6] = [1e-3, 0.0, -2e-3]
    x = loop.lift(z[:3], z[3:6])
    simulator = ClosedChainSimulator(plant, x[:6], x[6:9], x[9:15], x[15:18])
    steps = 5
    hold = JointTrajectory(np.arange(steps + 1) * T, *(np.repeat(a[None], steps + 1, 0)
                                                        for a in (held.q, held.qd, held.qdd, goal)))
    run = run_closed_loop(simulator, [make_law(law_name, nominal, shipped.gains, control_period=T)],
                          [(0, 0)], hold, steps, T, shipped.gains)
    for k in range(1, steps + 1):
        z = loop(z)
        assert np.abs(z[:3] - run.object_pose[k]).max() < 1e-12
        assert np.abs(z[3:6] - run.object_twist[k]).max() < 1e-10
        if loop.reads_wrenches:
            assert np.abs(z[6:12] - run.effort[k]).max() < 1e-9


@pytest.mark.parametrize("scale", [0.5, 1.0, 2.0])
@pytest.mark.parametrize("law_name", LAWS)
def test_every_shipped_law_is_stable_at_the_sweep_gain_scales(reference, law_name, scale):
    lin = linearize(law_name, scale, reference=reference, full_check=False)
    assert lin.residual < 1e-4                       # a fixed point, to rounding
    assert lin.spectral_radius < 1.0 and lin.stable
    assert all(abs(m.z) < 1.0 for m in lin.modes)


def test_the_equilibria_are_not_the_reference(linearized, reference):
    """With the radius error the object-space law settles with r = 0 and only the
    moment of its nominal gravity compensation, -0.005 cos(pi/4) m_o g0 / 2 N m
    (theory.md §7.2); the force law with none; the joint-space law squeezes."""
    h = linearized["object_space"].internal_wrench
    assert np.abs(h[:2]).max() < 1e-8 and h[2] == pytest.approx(-0.005 * math.cos(math.pi / 4) * 4.905, rel=1e-3)
    assert np.abs(linearized["object_space_force"].internal_wrench).max() < 1e-8
    assert linearized["joint_space"].internal_wrench == pytest.approx([278.357, 114.764, 17.431], abs=1e-2)
    goal = reference[1]
    assert 1e-4 < abs(linearized["object_space"].equilibrium[1] - goal[1]) < 1e-3   # 0.18 mm low
    assert np.allclose(linearized["object_space"].equilibrium[3:], 0.0, atol=1e-12)  # at rest


def test_the_object_space_slow_mode_is_arm_1_near_its_singularity(linearized, reference):
    lin = linearized["object_space"]
    slow = lin.slowest
    assert 0.5 < slow.tau < 0.75                       # 0.62 s (the README's "about 0.5 s")
    assert slow.kind == "motion" and slow.damping == 1.0 and slow.s.imag == 0.0
    shape = np.array(slow.joint_shape)
    assert np.sum(shape[:3] ** 2) / np.sum(shape ** 2) > 0.9        # arm 1 moves
    cond = lin.conditioning
    assert min(cond["arm1"]["reported_jacobian_singular_values"]) < 0.5 * min(
        cond["arm2"]["reported_jacobian_singular_values"])
    assert -0.3 < cond["arm1"]["sin_q2"] < -0.2
    # explained: the joint damping seen by the object over its stiffness, mostly arm 1's
    assert lin.quasi_static["tau_s"] == pytest.approx(slow.tau, rel=0.1)
    assert lin.quasi_static["damping_share_per_arm"][0] > 0.9
    # the sampling does not matter for it: the continuous loop has the same slow mode
    assert lin.continuous_slowest_tau == pytest.approx(slow.tau, rel=1e-3)
    # overdamped, K_D fixed: tau scales with 1 / (gain scale)
    doubled = linearize("object_space", 2.0, reference=reference, full_check=False)
    assert doubled.slowest.tau == pytest.approx(slow.tau / 2, rel=0.05)


def test_the_sampling_matters_for_the_joint_space_law(linearized):
    """Its slowest mode is a lightly damped 26 Hz oscillation; the hold's delay takes
    some of its damping: 43 ms sampled, 34 ms without sampling."""
    lin = linearized["joint_space"]
    assert lin.slowest.s.imag != 0.0 and 0.1 < lin.slowest.damping < 0.2
    assert lin.slowest.tau > 1.1 * lin.continuous_slowest_tau


def test_the_force_law_adds_its_force_loop_poles_to_the_object_space_modes(linearized, shipped):
    force, plain = linearized["object_space_force"], linearized["object_space"]
    motion = sorted((m.z for m in force.modes if m.kind == "motion"), key=lambda z: (z.real, z.imag))
    assert np.allclose(motion, sorted((m.z for m in plain.modes), key=lambda z: (z.real, z.imag)),
                       atol=1e-7)
    poles = force_loop_poles(shipped.gains.kf[0], shipped.gains.ki[0], T)
    controller = np.array([m.z for m in force.modes if m.kind == "controller"])
    assert controller.size == 6
    for pole in poles:          # each of the three components (fx, fy, mz)
        assert np.sum(np.abs(controller - pole) < 1e-6) == 3
    assert sum(m.kind == "deadbeat" for m in force.modes) == 3   # the held torque it does not read
    assert force.continuous is None


@pytest.mark.parametrize("law_name", LAWS)
def test_the_simulator_coordinates_add_twelve_constraint_directions_at_z_0(linearized, law_name):
    check = linearized[law_name].full_check
    assert check["constraint_directions"] == 12
    assert check["largest_zero_eigenvalue"] < 1e-6
    assert check["largest_eigenvalue_difference"] < 1e-6
    assert check["largest_off_manifold_of_motion_modes"] < 1e-6


@pytest.mark.parametrize("law_name", LAWS)
def test_the_slowest_time_constant_agrees_with_the_simulated_decay(shipped, linearized, law_name):
    lin = linearized[law_name]
    decay = simulated_decay(lin, law_name, params=shipped)
    assert decay.tau == pytest.approx(lin.slowest.tau, rel=0.02)      # measured: < 0.1 %
    assert decay.omega == pytest.approx(abs(lin.slowest.s.imag), rel=0.02, abs=1e-9)
    assert decay.final == pytest.approx(lin.internal_wrench, abs=1e-3)
    assert decay.residual < 1e-3
    assert decay.window[0] > lin.motion_end


# -- plug-in laws ------------------------------------------------------------------------

class _HalfStiffness(JointSpaceLaw):
    name = "half_stiffness_test"

    def compute(self, measurement, reference):
        jac, grav = self.jacobian_gravity(measurement.q)
        torque = 0.5 * self.kp * (reference.q - measurement.q) + self.common_terms(
            measurement.qd, reference.qd, jac, grav)
        return LawOutput(torque, None)


class _HiddenIntegrator(JointSpaceLaw):
    """A leaky integrator of the joint error (state the law keeps between calls)."""

    name = "hidden_integrator_test"

    def reset(self):
        self.memory = np.zeros(6)

    def compute(self, measurement, reference):
        self.memory = 0.9 * self.memory + 1e-3 * (reference.q - measurement.q)
        out = super().compute(measurement, reference)
        return LawOutput(out.torque + 100.0 * self.memory, None)


class _DeclaredIntegrator(_HiddenIntegrator):
    name = "declared_integrator_test"
    linearization_state = ("memory",)


def test_a_plugin_law_is_linearized_by_class(reference):
    plugin = linearize(_HalfStiffness, reference=reference, full_check=False)
    same = linearize("joint_space", 0.5, scaled_gains=("kp",), reference=reference, full_check=False)
    assert np.allclose([m.z for m in plugin.modes], [m.z for m in same.modes], atol=1e-8)


def test_a_law_with_undeclared_state_is_refused_and_a_declared_one_linearized(reference):
    with pytest.raises(LawStateError, match="linearization_state"):
        linearize(_HiddenIntegrator, reference=reference, full_check=False)
    lin = linearize(_DeclaredIntegrator, reference=reference, full_check=False)
    assert len(lin.coordinates) == 12               # the plant's 6 and the law's 6
    assert any(m.kind == "controller" for m in lin.modes) and lin.stable


# -- the command -------------------------------------------------------------------------

def _run(capsys, *argv):
    code = case_study.main(["modes", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_the_command_prints_the_table_and_writes_json(capsys, tmp_path):
    out = tmp_path / "modes.json"
    code, stdout, stderr = _run(capsys, "--laws", "joint_space", "--gain-scales", "1", "--json", str(out))
    assert code == 0, stderr
    assert "| joint_space | 1 |" in stdout and "| ok |" in stdout
    document = json.loads(out.read_text())
    assert document["kind"] == "case_study modes" and len(document["rows"]) == 1
    row = document["rows"][0]
    assert row["status"] == "ok" and row["linearization"]["stable"]
    assert abs(row["relative_difference"]) < 0.02
    # an earlier result: refused without --force, replaced with it
    assert _run(capsys, "--laws", "joint_space", "--gain-scales", "1", "--json", str(out))[0] == 1
    code, _, stderr = _run(capsys, "--laws", "joint_space", "--gain-scales", "1", "--no-simulation",
                           "--json", str(out), "--force")
    assert code == 0, stderr
    assert json.loads(out.read_text())["rows"][0]["status"] == "unchecked"


@pytest.mark.parametrize("argv, message", [
    (["--laws", "nope"], "--laws: unknown control law 'nope'; known laws: "),
    (["--laws", "joint_space", "joint_space"], "twice"),
    (["--laws"], "expected at least one argument"),
    (["--gain-scales", "0"], "out of range"),
    (["--gain-scales", "-1"], "out of range"),
    (["--gain-scales", "nan"], "out of range"),
    (["--gain-scales", "inf"], "out of range"),
    (["--gain-scales", "x"], "invalid float value"),
    (["--gain-scales", "1", "1"], "twice"),
    (["--scaled-gains", "kpp"], "did you mean 'kp'"),
    (["--true-radius", "-0.1"], "--true-radius"),
    (["--true-radius", "nan"], "--true-radius"),
    (["--true-radius", "0.5"], "cannot hold the true object"),
    (["--tolerance", "0"], "--tolerance"),
    (["--params", "/nonexistent/file.yaml"], "cannot read"),
    (["--json", ""], "empty path"),
    (["--bogus"], "unrecognized arguments"),
])
def test_bad_input_is_one_line_and_exit_1(capsys, argv, message):
    code, stdout, stderr = _run(capsys, *argv)
    assert code == 1
    assert message in stderr and len(stderr.strip().splitlines()) == 1
    assert stdout == ""


def test_bad_parameter_files_and_outputs_are_refused_before_anything_is_written(capsys, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    gains:\n      kpp: [1.0]\n")
    code, _, stderr = _run(capsys, "--params", str(bad))
    assert code == 1 and "kpp" in stderr
    foreign = tmp_path / "notes.json"
    foreign.write_text('{"mine": true}\n')
    code, _, stderr = _run(capsys, "--json", str(foreign), "--force")
    assert code == 1 and "not a result of 'case_study modes'" in stderr
    assert foreign.read_text() == '{"mine": true}\n'
    code, _, stderr = _run(capsys, "--json", str(tmp_path))
    assert code == 1 and "is a directory" in stderr
    code, _, stderr = _run(capsys, "--json", str(foreign / "inside.json"))
    assert code == 1 and "not a directory" in stderr
    link = tmp_path / "link.json"
    link.symlink_to(tmp_path / "elsewhere.json")
    code, _, stderr = _run(capsys, "--json", str(link))
    assert code == 1 and "link" in stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml", "link.json", "notes.json"]


def test_the_help_states_the_defaults_in_force(capsys):
    from coop_bringup.modes import DEFAULT_GAIN_SCALES, DEFAULT_SCALED_GAINS, DEFAULT_TOLERANCE
    with pytest.raises(SystemExit) as exit_:
        case_study.main(["modes", "--help"])
    assert exit_.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert f"(default {' '.join(f'{s:g}' for s in DEFAULT_GAIN_SCALES)})" in text
    assert f"(default {' '.join(DEFAULT_SCALED_GAINS)}," in text
    assert f"(default {DEFAULT_TOLERANCE:g})" in text
