"""The parameter file and its validation: a bad value is a clear error naming the
field and the value."""
import math

import numpy as np
import pytest
import yaml

from coop_bringup.config import parameter_file as default_parameter_file
from coop_model.parameters import (CaseStudyParameters, ParameterError, load_parameter_file)


def _shared():
    return load_parameter_file(default_parameter_file(), "coop_sim")


def test_default_file_loads_the_case_study_values():
    params = CaseStudyParameters.from_file(default_parameter_file(), "coop_sim")
    np.testing.assert_allclose(params.arm.link_lengths, [0.5, 0.3, 0.1])
    np.testing.assert_allclose(params.bases, [[0.0, 0.0], [1.0, 0.0]])
    assert params.object.radius == 0.1 and params.object.mass == 1.0 and params.object.inertia == 0.05
    np.testing.assert_allclose(params.initial_joint_positions,
                               [math.pi / 2, -math.pi / 2, 0, math.pi / 2, math.pi / 2, 0])


def test_node_section_adds_to_the_shared_section():
    flat = _shared()
    assert flat["true_radius"] == 0.105
    assert flat["object.radius"] == 0.1
    assert "k_clik" not in flat


@pytest.mark.parametrize("key,value,message", [
    ("arm.link_lengths", [0.5, 0.3], "'arm.link_com' must have 2 values"),
    ("arm.link_mass", [3.0, 2.0, -1.0], "'arm.link_mass' must be positive, got \\[3.0, 2.0, -1.0\\]"),
    ("arm.link_inertia", [0.1, float("nan"), 0.1], "'arm.link_inertia' must be finite"),
    ("gains.kp", [1.0] * 5, "'gains.kp' must have 6 values \\(one per joint of both arms\\), got 5"),
    ("gains.kd", [1.0, 1.0, 1.0, 1.0, 1.0, 0.0], "'gains.kd' must be positive"),
    ("object.radius", 0.0, "'object.radius' must be positive, got 0.0"),
    ("object.mass", float("inf"), "'object.mass' must be finite"),
    ("gravity", "9.81", "'gravity' must be a number, got '9.81'"),
    ("arm1_base", [0.0], "'arm1_base' must have 2 values"),
    ("arm.link_com", [0.6, 0.15, 0.05], "'arm.link_com' must lie on the links"),
    ("gains.k_object", "high", "'gains.k_object' must be a list of numbers, got 'high'"),
])
def test_bad_value_is_an_error_naming_the_field_and_value(key, value, message):
    flat = _shared()
    flat[key] = value
    with pytest.raises(ParameterError, match=message):
        CaseStudyParameters.from_parameters(flat)


def test_missing_value_is_an_error_naming_the_field():
    flat = _shared()
    del flat["object.inertia"]
    with pytest.raises(ParameterError, match="parameter 'object.inertia' is missing"):
        CaseStudyParameters.from_parameters(flat)


def test_unreadable_or_malformed_file_is_an_error_naming_the_file(tmp_path):
    with pytest.raises(ParameterError, match="nope.yaml: cannot read it"):
        load_parameter_file(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**: [unclosed")
    with pytest.raises(ParameterError, match="bad.yaml: not valid YAML"):
        load_parameter_file(bad)
    bad.write_text(yaml.safe_dump({"/**": {"parameters": {}}}))
    with pytest.raises(ParameterError, match="section '/\\*\\*' has no 'ros__parameters'"):
        load_parameter_file(bad)
    bad.write_text("- a list")
    with pytest.raises(ParameterError, match="expected a mapping"):
        load_parameter_file(bad)
