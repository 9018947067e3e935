"""User-defined control laws through the entry-point group ``coop_control.laws``
(issue 7): the example package examples/coop_law_example and a package of broken
plugins are pip-installed into the venv for this module and uninstalled after."""
from __future__ import annotations

import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest
from coop_bringup.closed_loop import run_case_study
from coop_control.laws import (ControlLaw, JointSpaceLaw, LawPluginWarning, Measurement,
                               Reference, available_laws, make_law, plugin_errors)
from coop_model import CooperativeModel

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "coop_law_example"
DISTRIBUTIONS = ("coop-law-example", "coop-law-broken-plugins")

BROKEN_PYPROJECT = """\
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "coop-law-broken-plugins"
version = "0.0.1"

[project.entry-points."coop_control.laws"]
broken_import = "coop_law_broken.missing_module:Law"
not_a_law = "coop_law_broken:NOT_A_LAW"
joint_space = "coop_law_broken:ClashingLaw"

[tool.setuptools]
packages = ["coop_law_broken"]
"""

BROKEN_MODULE = """\
from coop_control.laws import JointSpaceLaw

NOT_A_LAW = {"name": "not_a_law"}


class ClashingLaw(JointSpaceLaw):
    name = "joint_space"
"""


def _pip(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "pip", "--disable-pip-version-check", "-q", *args],
                   check=True, capture_output=True, text=True)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """Laws before the install, then install both packages (copies, so the source
    tree stays clean) and uninstall them at teardown."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LawPluginWarning)
        before = available_laws()
    root = tmp_path_factory.mktemp("plugins")
    example = root / "coop_law_example"
    shutil.copytree(EXAMPLE, example, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    broken = root / "coop_law_broken_plugins"
    (broken / "coop_law_broken").mkdir(parents=True)
    (broken / "pyproject.toml").write_text(BROKEN_PYPROJECT)
    (broken / "coop_law_broken" / "__init__.py").write_text(textwrap.dedent(BROKEN_MODULE))
    _pip("install", "--no-deps", "--no-build-isolation", str(example), str(broken))
    try:
        yield before
    finally:
        _pip("uninstall", "-y", *DISTRIBUTIONS)


def _laws():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LawPluginWarning)
        return available_laws()


def test_installed_example_plugin_is_listed_by_available_laws(installed):
    laws = _laws()
    assert "scaled_joint_space" in laws
    assert issubclass(laws["scaled_joint_space"], ControlLaw)
    assert laws["scaled_joint_space"].__module__ == "coop_law_example"


def test_available_laws_rescans_entry_points_in_a_running_process(installed):
    assert "scaled_joint_space" not in installed      # scanned before the install
    assert "scaled_joint_space" in _laws()            # same process, after it


def test_make_law_builds_the_plugin_law_with_validated_gains(installed, params):
    model = CooperativeModel.from_parameters(params)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LawPluginWarning)
        law = make_law("scaled_joint_space", model, params.gains)
    assert law.name == "scaled_joint_space"
    q = params.initial_joint_positions
    q_d = q + 1e-3
    ref = Reference(q_d, np.zeros(6), np.zeros(6))
    stiff = JointSpaceLaw(model, params.gains).compute(Measurement(q, np.zeros(6)), ref).torque
    soft = law.compute(Measurement(q, np.zeros(6)), ref).torque
    gravity = model.gravity_compensation(q)
    np.testing.assert_allclose(soft - gravity, 0.5 * (stiff - gravity), rtol=1e-9, atol=1e-9)


def test_closed_loop_runs_with_the_plugin_law(installed, params):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LawPluginWarning)
        run = run_case_study(params, "scaled_joint_space", 0.105, 0.3)
    assert run.law_names == ("scaled_joint_space",)
    assert np.all(np.isfinite(run.tau)) and np.all(np.isfinite(run.internal_wrench))
    assert np.max(np.abs(run.object_error)) < 0.01


def test_bad_plugins_are_reported_and_skipped_without_stopping_the_others(installed):
    with pytest.warns(LawPluginWarning) as record:
        laws = available_laws()
    messages = [str(w.message) for w in record]
    problems = plugin_errors()
    assert sorted(messages) == sorted(problems)
    assert any("'broken_import'" in m and "cannot be loaded" in m and "ModuleNotFoundError" in m
               for m in problems)
    assert any("'not_a_law'" in m and "not a subclass" in m for m in problems)
    assert any("'joint_space'" in m and "clashes with the built-in" in m for m in problems)
    assert "broken_import" not in laws and "not_a_law" not in laws
    assert laws["joint_space"] is JointSpaceLaw                      # the built-in wins
    assert "scaled_joint_space" in laws                              # the good plugin loads


def test_running_controller_selects_the_plugin_law_live(installed, params):
    """Through the ROS graph: control_law switched to the plug-in at t = 0.1 s gives the
    same motion as the ROS-free loop with the same switch."""
    from coop_bringup.graph import InProcessGraph

    from helpers.ros_probe import probe_factory

    probes = []
    with InProcessGraph(law="joint_space", duration=0.2, ik={"motion_hold": 0.0},
                        extra_nodes=[probe_factory(probes)]) as graph:
        graph.run(switches=[(0.1, "scaled_joint_space")])
        assert graph.controller_node.law.name == "scaled_joint_space"
        states = np.array([m.position for m in probes[0].joint_states])
    run = run_case_study(params, "joint_space", duration=0.2, switch=(0.1, "scaled_joint_space"))
    np.testing.assert_allclose(states, run.q, rtol=0, atol=1e-9)
