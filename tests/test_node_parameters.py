"""Every declared parameter of the simulator, IK and controller nodes is validated at
start (a bad override is a ParameterError naming it; the executables exit non-zero
naming it) and at run time (a bad ``set_parameters`` is refused with a reason and
changes nothing; read-only parameters cannot change; good changes take effect).

The cases are generated from the schema (coop_model.schema), so a parameter
added to a node is covered (or fails here until its bad values are understood)."""
from __future__ import annotations

import gc
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter

from coop_bringup.config import parameter_file as default_parameter_file
from coop_control.controller_node import ControllerNode
from coop_ik.ik_node import IkNode
from coop_model import schema
from coop_model.parameters import ParameterError, load_parameter_file
from coop_ros.runtime import make_executor
from coop_sim.sim_node import SimNode

VENV_BIN = Path(sys.executable).parent

#: Per node: class, its name (parameter file section), its specs, start overrides that
#: keep a test node passive, and the parameters it may change at run time.
NODES = {
    "sim": (SimNode, "coop_sim", schema.parameters_of("coop_sim"), {"autostart": False},
            {"command_timeout", "hold_timeout", "brake_damping", "effort_limit"}),
    "ik": (IkNode, "coop_ik", schema.parameters_of("coop_ik"), {},
           {"k_clik", "motion_duration", "motion_hold"}),
    "controller": (ControllerNode, "coop_controller", schema.parameters_of("coop_controller"), {},
                   {"gains.kp", "gains.kd", "gains.k_object", "gains.kf", "gains.ki",
                    "gains.force_integral_limit", "gains.squeeze", "control_law",
                    "soft_start_threshold", "soft_start_time"}),
}

#: Parameters whose values may be zero or negative (positions, poses, the squeeze
#: force, where negative pulls); every other number must be positive (or, for the
#: doubles, at least the declared minimum).
SIGNED = {"arm1_base", "arm2_base", "initial.joint_positions", "initial.object_pose",
          "goal_pose", "gains.squeeze"}


def bad_values(spec, default) -> dict[str, object]:
    """Values of the spec's kind that the node must refuse, by label."""
    if spec.kind == "double":
        values = {"wrong_type": "text", "integer_for_double": 1, "nan": math.nan, "inf": math.inf}
        if spec.name not in SIGNED:
            values["negative"] = -1.0
        return values
    if spec.kind == "double_array":
        values = {"wrong_type": "text", "wrong_size": list(default) + [float(default[-1])],
                  "nan": [math.nan] * len(default), "inf": [math.inf] * len(default)}
        if spec.name not in SIGNED:
            values["non_positive"] = [0.0] + list(default[1:])
        return values
    if spec.kind == "string" and spec.name == "group_command_topic":     # any topic name
        return {"wrong_type": 1.0, "not_a_topic_name": "effort controller/commands"}
    if spec.kind == "string":
        return {"wrong_type": 1.0, "unknown_choice": "no_such_choice"}
    if spec.kind == "string_array":
        return {"wrong_type": "text", "unknown_joint": list(default[:-1]) + ["arm3_joint1"],
                "repeated_joint": list(default[:-1]) + [default[0]], "too_few": list(default[:-1])}
    if spec.kind == "bool":
        return {"wrong_type": "yes"}
    if spec.kind == "integer":
        return {"wrong_type": "text", "double_for_integer": 1.0,
                "below_range": int(spec.minimum) - 1, "above_range": int(spec.maximum) + 1}
    raise AssertionError(f"no bad values for kind {spec.kind} of {spec.name}")


def cases(runtime: bool):
    for key, (cls, section, specs, _, mutable) in NODES.items():
        defaults = load_parameter_file(default_parameter_file(), section)
        for spec in specs:
            if runtime and spec.name not in mutable:
                continue
            for label, value in bad_values(spec, defaults[spec.name]).items():
                yield pytest.param(key, spec.name, value, id=f"{key}-{spec.name}-{label}")


def read_only_cases():
    for key, (cls, section, specs, _, mutable) in NODES.items():
        defaults = load_parameter_file(default_parameter_file(), section)
        for spec in specs:
            if spec.name not in mutable:
                yield pytest.param(key, spec.name, plausible_change(defaults[spec.name]),
                                   id=f"{key}-{spec.name}")


def plausible_change(value):
    """A valid-looking different value of the same type."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 1.5 + 0.01
    if isinstance(value, str):
        return "real_time" if value != "real_time" else "lock_step"
    if all(isinstance(v, str) for v in value):
        return list(reversed(value))
    return [float(v) * 1.01 + 0.001 for v in value]


@pytest.fixture(scope="module")
def context():
    context = Context()
    rclpy.init(context=context)
    yield context
    gc.collect()   # the nodes whose construction failed (never returned, never destroyed)
    rclpy.try_shutdown(context=context)


def make_node(context, key: str, **overrides):
    cls, _, _, passive, _ = NODES[key]
    values = {**passive, **overrides}
    return cls(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])


@pytest.fixture(scope="module")
def running(context):
    """One node of each kind with the file's parameters, shared by the rejection
    tests (a correct node is unchanged by them)."""
    nodes = {key: make_node(context, key) for key in NODES}
    yield nodes
    for node in nodes.values():
        node.destroy_node()


@pytest.fixture()
def fresh(context):
    """A node of the requested kind, for tests that change parameters."""
    made = []

    def make(key: str, **overrides):
        node = make_node(context, key, **overrides)
        made.append(node)
        return node
    yield make
    for node in made:
        node.destroy_node()


def test_every_declared_parameter_has_a_default_in_the_parameter_file():
    for key, (_, section, specs, _, _) in NODES.items():
        defaults = load_parameter_file(default_parameter_file(), section)
        assert [s.name for s in specs if s.name not in defaults] == [], key


def test_nodes_declare_exactly_their_specs(running):
    for key, node in running.items():
        declared = set(node.list_parameters([], 0).names) - {"use_sim_time",
                                                              "start_type_description_service"}
        assert declared == {s.name for s in NODES[key][2]}, key


# -- at start ------------------------------------------------------------------------

@pytest.mark.parametrize("key, name, value", list(cases(runtime=False)))
def test_bad_start_value_is_a_parameter_error_naming_the_parameter(context, key, name, value):
    with pytest.raises(ParameterError) as caught:
        node = make_node(context, key, **{name: value})
        node.destroy_node()
    assert f"'{name}'" in str(caught.value)


@pytest.mark.parametrize("key, name", [("sim", "control_period"), ("sim", "true_radius"),
                                       ("sim", "object.mass"), ("ik", "k_clik"),
                                       ("ik", "motion_duration"), ("sim", "command_timeout")])
def test_zero_for_a_positive_quantity_is_rejected_at_start(context, key, name):
    with pytest.raises(ParameterError, match=f"'{name}'"):
        make_node(context, key, **{name: 0.0}).destroy_node()


def test_link_lengths_of_another_size_name_the_link_table(context):
    with pytest.raises(ParameterError, match="'arm.link_lengths'"):
        make_node(context, "sim", **{"arm.link_lengths": [0.5, 0.3]}).destroy_node()


def test_unreachable_goal_pose_is_rejected_at_start_naming_it(context):
    with pytest.raises(ValueError, match="'goal_pose'"):
        make_node(context, "ik", goal_pose=[3.0, 3.0, 0.0]).destroy_node()


EXECUTABLES = [("sim_node", "true_radius:=-1.0", "true_radius"),
               ("ik_node", "k_clik:=-1.0", "k_clik"),
               ("controller_node", "control_law:=no_such_law", "control_law")]


@pytest.mark.parametrize("exe, assignment, name", EXECUTABLES, ids=[e[0] for e in EXECUTABLES])
def test_executable_with_a_bad_parameter_exits_non_zero_naming_it(exe, assignment, name):
    result = subprocess.run([str(VENV_BIN / exe), "--ros-args", "-p", assignment],
                            capture_output=True, text=True, timeout=120, env=dict(os.environ))
    assert result.returncode != 0
    assert name in result.stderr
    assert "Traceback" not in result.stderr


# -- at run time ---------------------------------------------------------------------

@pytest.mark.parametrize("key, name, value", list(cases(runtime=True)))
def test_bad_run_time_value_is_refused_with_a_reason_and_changes_nothing(running, key, name, value):
    node = running[key]
    before = node.get_parameter(name).value
    result = node.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful
    assert result.reason
    after = node.get_parameter(name).value
    assert (list(after) == list(before)) if isinstance(before, (list, np.ndarray)) else after == before


@pytest.mark.parametrize("key, name, value", list(read_only_cases()))
def test_structural_parameter_is_read_only_at_run_time(running, key, name, value):
    node = running[key]
    before = node.get_parameter(name).value
    result = node.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful
    assert "read-only" in result.reason
    after = node.get_parameter(name).value
    assert (list(after) == list(before)) if isinstance(before, (list, np.ndarray)) else after == before


def test_refused_change_in_a_batch_leaves_the_valid_ones_of_the_batch_unapplied(fresh):
    controller = fresh("controller")
    results = controller.set_parameters_atomically([Parameter("control_law", value="object_space"),
                                                    Parameter("gains.kd", value=[1.0] * 5)])
    assert not results.successful
    assert controller.get_parameter("control_law").value == "joint_space"
    assert controller.law.name == "joint_space"


def test_control_law_switch_at_run_time_takes_effect(fresh):
    controller = fresh("controller")
    result = controller.set_parameters([Parameter("control_law", value="object_space")])[0]
    assert result.successful, result.reason
    assert controller.get_parameter("control_law").value == "object_space"
    assert controller.law.name == "object_space"
    assert controller.law_switches == 1


def test_unknown_control_law_at_run_time_keeps_the_active_law(running):
    controller = running["controller"]
    law = controller.law
    result = controller.set_parameters([Parameter("control_law", value="no_such_law")])[0]
    assert not result.successful and "control_law" in result.reason
    assert controller.law is law


def test_gain_change_at_run_time_takes_effect(fresh):
    controller = fresh("controller")
    kd = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    result = controller.set_parameters([Parameter("gains.kd", value=kd)])[0]
    assert result.successful, result.reason
    assert list(controller.get_parameter("gains.kd").value) == kd
    np.testing.assert_array_equal(controller.law.kd, kd)


def test_ik_gain_change_at_run_time_takes_effect(fresh):
    ik = fresh("ik")
    result = ik.set_parameters([Parameter("k_clik", value=250.0)])[0]
    assert result.successful, result.reason
    assert ik.get_parameter("k_clik").value == 250.0
    assert ik._planner.k_clik == 250.0


def test_command_timeout_change_at_run_time_takes_effect(context, fresh):
    """A lock-step simulator with nobody commanding and a long timeout waits; once the
    timeout is lowered at run time it steps on the fallback (counting missed commands)."""
    sim = fresh("sim", command_timeout=60.0, duration=0.005, wait_for_controller=False)
    executor = make_executor(context)
    executor.add_node(sim)
    try:
        sim.start()
        for _ in range(10):
            executor.spin_once(timeout_sec=0.01)
        assert sim.missed_commands == 0 and sim.simulator.t == 0.0
        result = sim.set_parameters([Parameter("command_timeout", value=0.001)])[0]
        assert result.successful, result.reason
        assert sim.get_parameter("command_timeout").value == 0.001
        for _ in range(3000):
            if sim.finished:
                break
            executor.spin_once(timeout_sec=0.01)
        assert sim.finished
        assert sim.missed_commands == 5
    finally:
        executor.remove_node(sim)
        executor.shutdown()
