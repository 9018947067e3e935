"""The uncertainty file of a robustness study (coop_bringup.study_file, issue 15): the
distributions against scipy's, the plant/belief split, the design (seeded, reproducible)
and a clear one-line error for every bad field."""
from __future__ import annotations

import numpy as np
import pytest
import yaml
from scipy import stats

from coop_bringup.study import design_points
from coop_bringup.study_file import (StudyFileError, load_study_file, parse_study, point_values,
                                     resolve_case, study_file)
from coop_model import schema

SHARED = schema.defaults("/**")


def _spec(text: str):
    return parse_study(yaml.safe_load(text), "study file t.yaml")


def test_the_shipped_file_is_valid_and_names_its_dimensions_in_a_fixed_order():
    spec = load_study_file(study_file())
    columns = [d.column for d in spec.dimensions()]
    assert columns[0] == "plant.arm.link_mass[link1]"
    assert "plant.object.radius" in columns and "actuation.delay_periods" in columns
    assert "sensors.encoder_bias[arm2_joint3]" in columns
    assert "actuation.viscous_friction" in columns            # shared: one dimension
    assert not any(c.startswith("belief.") for c in columns)  # the belief is the base file's
    # the key order of the file does not change the design
    document = yaml.safe_load(study_file().read_text())
    reordered = {k: dict(reversed(list(v.items()))) if isinstance(v, dict) else v
                 for k, v in reversed(list(document.items()))}
    assert [d.column for d in parse_study(reordered).dimensions()] == columns


@pytest.mark.parametrize("text, reference", [
    ("{distribution: uniform, low: 0.08, high: 0.12}", stats.uniform(0.08, 0.04)),
    ("{distribution: normal, mean: 0.0, std: 2.0e-4}", stats.norm(0.0, 2e-4)),
    ("{distribution: truncated_normal, mean: 0.1, std: 0.02, low: 0.09, high: 0.2}",
     stats.truncnorm(-0.5, 5.0, loc=0.1, scale=0.02)),
    ("{distribution: log_uniform, low: 1.0e-3, high: 1.0}", stats.loguniform(1e-3, 1.0)),
])
def test_each_distribution_has_scipys_quantiles(text, reference):
    field = "encoder_bias" if "normal, mean: 0.0" in text else "ft_force_noise"
    dist = _spec(f"sensors: {{{field}: {text}}}").sensors[0][1]
    u = np.linspace(0.01, 0.99, 25)
    assert np.allclose(dist.ppf(u), reference.ppf(u), rtol=1e-9, atol=1e-15)
    draws = np.array(dist.ppf(np.random.default_rng(1).random(20000)))
    assert abs(draws.mean() - reference.mean()) < 4 * reference.std() / np.sqrt(draws.size)
    low, high = dist.support()
    assert np.all((draws >= low) & (draws <= high))


def test_a_fixed_value_is_no_dimension_and_a_bare_number_is_fixed():
    spec = _spec("sensors: {encoder_noise: 1.0e-4, ft_force_noise: {distribution: fixed, "
                 "value: 0.5}}")
    assert spec.dimensions() == ()
    inputs = resolve_case(spec, {}, SHARED, 0.105)
    assert inputs.sensors["encoder_noise"] == 1e-4 and inputs.sensors["ft_force_noise"] == 0.5
    assert inputs.sensors["velocity_noise"] == 0.0                  # not listed: ideal
    assert inputs.actuation["coulomb_slip_velocity"] == 0.02


def test_the_delay_is_uniform_over_the_integers_low_to_high():
    spec = _spec("actuation: {delay_periods: {distribution: uniform, low: 0, high: 3}}")
    points = design_points(spec.dimensions(), 1024, "sobol", 7)
    delays = [p["actuation.delay_periods"] for p in points]
    assert all(isinstance(d, int) for d in delays)
    # a Sobol' net puts exactly a quarter of 1024 points in each quarter of the axis
    assert np.bincount(delays).tolist() == [256, 256, 256, 256]


def test_the_plant_and_the_belief_are_set_apart():
    spec = _spec("""
model:
  object.radius: {plant: {distribution: uniform, low: 0.08, high: 0.12}, belief: base}
  object.mass: {plant: {distribution: uniform, low: 0.9, high: 1.1, relative: true}, belief: plant}
  arm.link_mass:
    plant: base
    belief: {distribution: uniform, low: 0.5, high: 2.0, relative: true, shared: true}
  arm.link_inertia: {plant: {distribution: uniform, low: 0.9, high: 1.1, relative: true}, belief: base}
""")
    columns = [d.column for d in spec.dimensions()]
    assert columns == ["belief.arm.link_mass"] + [f"plant.arm.link_inertia[link{k}]" for k in (1, 2, 3)] \
        + ["plant.object.mass", "plant.object.radius"]
    point = dict(zip(columns, [1.5, 0.9, 1.0, 1.1, 1.05, 0.11]))
    inputs = resolve_case(spec, point, SHARED, 0.105)
    assert inputs.plant["object.radius"] == 0.11 and inputs.belief["object.radius"] == 0.1
    assert inputs.plant["object.mass"] == inputs.belief["object.mass"] == pytest.approx(1.05)
    assert inputs.plant["arm.link_mass"] == SHARED["arm.link_mass"]
    assert inputs.belief["arm.link_mass"] == pytest.approx([4.5, 3.0, 1.5])   # one shared factor
    assert inputs.plant["arm.link_inertia"] == pytest.approx(
        [f * i for f, i in zip((0.9, 1.0, 1.1), SHARED["arm.link_inertia"])])
    assert inputs.belief["arm.link_inertia"] == SHARED["arm.link_inertia"]
    # the rows show the values the case got, not the factors drawn
    shown = point_values(spec, inputs)
    assert shown["plant.object.mass"] == pytest.approx(1.05)
    assert shown["belief.arm.link_mass"] == pytest.approx(4.5)


def test_a_plant_radius_left_at_base_is_the_true_radius_of_the_base_file():
    inputs = resolve_case(_spec("model: {object.mass: {plant: base, belief: base}}"), {},
                          SHARED, 0.105)
    assert inputs.plant["object.radius"] == 0.105 and "object.radius" not in inputs.belief


@pytest.mark.parametrize("sampler", ["sobol", "lhs"])
def test_the_design_is_seeded_and_reproducible(sampler):
    dims = load_study_file(study_file()).dimensions()
    first = design_points(dims, 64, sampler, 3)
    assert design_points(dims, 64, sampler, 3) == first
    assert design_points(dims, 64, sampler, 4) != first
    for j, dim in enumerate(dims):
        low, high = dim.distribution.support()
        assert all(low <= p[dim.column] <= high for p in first)


def test_the_first_sobol_points_do_not_depend_on_the_number_of_cases():
    dims = load_study_file(study_file()).dimensions()
    assert design_points(dims, 1024, "sobol", 0)[:128] == design_points(dims, 128, "sobol", 0)


BAD = [
    ("[1, 2]", "expected a mapping with description, model, sensors, actuation"),
    ("sensor: {}", "sensor: unknown key (did you mean 'sensors'?)"),
    ("model: {object.radius: {plant: base}}", "model.object.radius: 'belief' is missing"),
    ("model: {object.radius: 0.1}", "model.object.radius: expected a mapping with 'plant'"),
    ("model: {object.radus: {plant: base, belief: base}}",
     "unknown model parameter (did you mean 'object.radius'?)"),
    ("model: {encoder_noise: {plant: base, belief: base}}", "encoder_noise belongs in 'sensors'"),
    ("model: {gains.kp: {plant: base, belief: base}}", "unknown model parameter"),
    ("model: {object.radius: {plant: plant, belief: base}}",
     "model.object.radius.plant: unknown value 'plant'"),
    ("model: {object.radius: {plant: base, belief: nominal}}",
     "model.object.radius.belief: unknown value 'nominal'"),
    ("model: {object.radius: {plant: base, belief: base, beleif: 1}}",
     "model.object.radius.beleif: unknown key (did you mean 'belief'?)"),
    ("model: {object.radius: {plant: {distribution: uniform, low: 0.12, high: 0.08}, belief: base}}",
     "model.object.radius.plant: uniform needs low < high, got low=0.12, high=0.08"),
    ("model: {object.radius: {plant: {distribution: normal, mean: 0.1, std: 0.01}, belief: base}}",
     "object.radius must be > 0 [m]: use truncated_normal"),
    ("model: {object.mass: {plant: {distribution: uniform, low: -1.0, high: 2.0, relative: true}, "
     "belief: base}}", "object.mass factors must be > 0"),
    ("sensors: {encoder_noise: {distribution: gaussian, mean: 0, std: 1}}",
     "sensors.encoder_noise.distribution: unknown distribution 'gaussian'"),
    ("sensors: {encoder_noise: {distribution: normal, mean: 1.0e-4, std: 1.0e-5}}",
     "encoder_noise must be in [0, inf] [rad]"),
    ("sensors: {encoder_noise: -1.0e-4}", "the value -0.0001 is out of range: encoder_noise must be in [0, inf]"),
    ("sensors: {encoder_noise: {low: 0.0, high: 1.0}}", "sensors.encoder_noise: no 'distribution' given"),
    ("sensors: {encoder_noise: {distribution: uniform, low: 0.0}}",
     "a uniform distribution needs low, high; 'high' is missing"),
    ("sensors: {encoder_noise: {distribution: uniform, low: 0.0, hihg: 1.0}}",
     "sensors.encoder_noise.hihg: not a key of a uniform distribution (did you mean 'high'?)"),
    ("sensors: {encoder_noise: {distribution: uniform, low: 0.0, high: .nan}}",
     "sensors.encoder_noise.high: must be finite"),
    ("sensors: {encoder_noise: {distribution: uniform, low: 0.0, high: 'x'}}",
     "sensors.encoder_noise.high: must be a number, got 'x'"),
    ("sensors: {encoder_bias: {distribution: normal, mean: 0.0, std: 0.0}}",
     "sensors.encoder_bias.std: must be > 0"),
    ("sensors: {encoder_bias: {distribution: truncated_normal, mean: 0.0, std: 1.0, low: 40.0, "
     "high: 41.0}}", "holds no probability"),
    ("sensors: {ft_force_noise: {distribution: log_uniform, low: 0.0, high: 1.0}}",
     "a log_uniform distribution needs low > 0"),
    ("sensors: {encoder_bias: {distribution: uniform, low: 0.0, high: 1.0, relative: true}}",
     "sensors.encoder_bias.relative: encoder_bias has no base value"),
    ("sensors: {encoder_noise: {distribution: uniform, low: 0.0, high: 1.0, shared: true}}",
     "encoder_noise is a single value: 'shared' applies"),
    ("sensors: {encoder_bias: {distribution: uniform, low: 0.0, high: 1.0, shared: 1}}",
     "sensors.encoder_bias.shared: must be true or false"),
    ("sensors: {encoder_noise: {distribution: fixed, value: 1.0, shared: true}}",
     "not a key of a fixed distribution"),
    ("sensors: {delay_periods: 1}", "delay_periods belongs in 'actuation'"),
    ("actuation: {delay_periods: {distribution: normal, mean: 1, std: 1}}",
     "delay_periods is a whole number of periods: give a fixed integer or a uniform"),
    ("actuation: {delay_periods: 1.5}", "actuation.delay_periods.value: delay_periods is a whole number"),
    ("actuation: {delay_periods: -1}", "delay_periods must be in [0, 1000]"),
    ("actuation: {coulomb_friction: 0.5, coulomb_slip_velocity: 0.001}",
     "the joint friction can reach a slope b + c / v_s of 500 N m s/rad"),
    ("actuation: {viscous_friction: {distribution: uniform, low: 0.0, high: 50.0}}",
     "at most 30 is resolved"),
    ("description: 3", "description: must be text"),
]


@pytest.mark.parametrize("text, message", BAD, ids=[m[:40] for _, m in BAD])
def test_every_bad_field_is_one_clear_line_naming_the_file_and_the_key(text, message):
    with pytest.raises(StudyFileError) as caught:
        _spec(text)
    text_of = str(caught.value)
    assert message in text_of and text_of.startswith("study file t.yaml: ")
    assert "\n" not in text_of


def test_a_key_given_twice_and_a_missing_file_are_refused(tmp_path):
    twice = tmp_path / "twice.yaml"
    twice.write_text("sensors:\n  encoder_noise: 1.0e-4\n  encoder_noise: 2.0e-4\n")
    with pytest.raises(StudyFileError, match="not valid YAML .*given twice"):
        load_study_file(twice)
    with pytest.raises(StudyFileError, match="cannot read it"):
        load_study_file(tmp_path / "missing.yaml")
