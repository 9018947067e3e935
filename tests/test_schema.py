"""One declaration per parameter (coop_model.schema): the shipped parameter file, the
parameter reference in docs/, the nodes' descriptors and their validation all come
from it, and this file fails when any of them disagrees."""
from __future__ import annotations

import gc
import math
from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter

from coop_bringup.config import parameter_file
from coop_control.controller_node import ControllerNode
from coop_ik.ik_node import IkNode
from coop_model import schema
from coop_model.parameters import ParameterError, check_parameter_file, read_parameter_document
from coop_sim.sim_node import SimNode

ROOT = Path(__file__).resolve().parents[1]
NODES = {"coop_sim": (SimNode, {"autostart": False}), "coop_ik": (IkNode, {}),
         "coop_controller": (ControllerNode, {})}


def test_the_shipped_parameter_file_is_the_one_generated_from_the_schema():
    assert parameter_file().read_text() == schema.parameter_file_text(), \
        "regenerate it: python -m coop_model.schema > ros2_ws/src/coop_bringup/config/case_study.yaml"


def test_the_parameter_reference_is_the_one_generated_from_the_schema():
    assert (ROOT / "docs" / "parameters.md").read_text() == schema.reference_markdown(), \
        "regenerate it: python -m coop_model.schema --markdown > docs/parameters.md"


def test_the_shipped_file_holds_exactly_the_schema_defaults():
    document = read_parameter_document(parameter_file())
    assert set(document) == set(schema.SECTIONS)
    for section in schema.SECTIONS:
        own = schema.SHARED if section == "/**" else schema.NODES[section]
        assert document[section] == {p.name: p.default for p in own}, section


def test_every_default_passes_its_own_declaration():
    for section in schema.SECTIONS:
        for parameter in schema.parameters_of(section):
            assert parameter.check(parameter.default) == parameter.default, parameter.name


@pytest.fixture(scope="module")
def nodes():
    context = Context()
    rclpy.init(context=context)
    made = {section: cls(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in passive.items()])
            for section, (cls, passive) in NODES.items()}
    yield made
    for node in made.values():
        node.destroy_node()
    gc.collect()
    rclpy.try_shutdown(context=context)


@pytest.mark.parametrize("section", sorted(NODES))
def test_each_node_declares_the_schema_with_its_descriptors(nodes, section):
    node = nodes[section]
    declared = set(node.list_parameters([], 0).names) - set(schema.ROS_BUILTIN)
    assert declared == {p.name for p in schema.parameters_of(section)}
    for parameter in schema.parameters_of(section):
        descriptor = node.describe_parameter(parameter.name)
        assert descriptor.read_only == (section not in parameter.mutable_on), parameter.name
        assert parameter.description in descriptor.description, parameter.name
        ranges = list(descriptor.floating_point_range)
        if parameter.kind == "double" and (parameter.minimum is not None or parameter.maximum is not None):
            (bounds,) = ranges
            assert parameter.minimum in (None, bounds.from_value) and parameter.maximum in (None, bounds.to_value)
        else:
            assert not ranges, parameter.name


@pytest.mark.parametrize("section", sorted(NODES))
def test_a_value_breaking_a_declared_rule_is_refused_at_start_naming_it(nodes, section):
    """The rules the descriptors cannot carry (sizes, positivity of arrays) hold too."""
    cls, passive = NODES[section]
    context = nodes[section].context
    for parameter in schema.parameters_of(section):
        bad = None
        if parameter.kind == "double_array" and parameter.positive:
            bad = [-1.0] * len(parameter.default)
        elif parameter.kind == "double_array":
            bad = list(parameter.default) + [0.0]
        elif parameter.kind == "double" and parameter.positive and parameter.minimum is None:
            bad = -1.0
        if bad is None:
            continue
        with pytest.raises(ParameterError, match=f"'{parameter.name}'"):
            cls(context=context, parameter_overrides=[
                Parameter(k, value=v) for k, v in {**passive, parameter.name: bad}.items()]).destroy_node()


@pytest.mark.parametrize("old, new", [("duration", "motion_duration"), ("hold", "motion_hold")])
def test_renamed_ik_parameters_are_refused_with_their_new_name(tmp_path, old, new):
    path = tmp_path / "old.yaml"
    path.write_text(f"coop_ik:\n  ros__parameters:\n    {old}: 0.5\n")
    with pytest.raises(ParameterError, match=f"'{old}' in section 'coop_ik' is now called '{new}'"):
        check_parameter_file(path)


def test_validation_names_the_rule_and_the_allowed_range():
    with pytest.raises(ParameterError, match=r"'soft_start_time' must lie in \[0.001, 60\], got 100.0"):
        schema.validate("coop_controller", {"soft_start_time": 100.0}, complete=False)
    with pytest.raises(ParameterError, match=r"'gains.kp' must have 6 values \(one per joint"):
        schema.validate("/**", {"gains.kp": [1.0] * 5}, complete=False)
    with pytest.raises(ParameterError, match="'mode' must be one of lock_step, real_time"):
        schema.validate("coop_sim", {"mode": "fast"}, complete=False)
    with pytest.raises(ParameterError, match="'object.mass' must be finite"):
        schema.validate("/**", {"object.mass": math.nan}, complete=False)
