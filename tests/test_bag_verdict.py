"""A verdict per run from its bag alone (coop_model.verdict): what passes (the paper's
joint-space run included), what fails and why (diverged, non-finite, incomplete,
missed commands, saturated, unsettled), the thresholds as options, switched runs
named by their laws, two runs of one law by their bag directories, the report's first
line, and the exit status of `coop_bag analyze` (0 all passed, 2 a run failed, after
writing everything; 1 bad input)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from test_bag_helpers import assert_one_line_error, run_cli
from coop_bag.analysis import analyze, nominal_model
from coop_bag.errors import BagError
from coop_bag.metadata import DURATION_KEY, SWITCHES_KEY
from coop_bag.runinfo import run_names
from coop_bag.synthetic import SyntheticRun, write_synthetic_bag
from coop_model.verdict import VerdictThresholds

ASKED = ((DURATION_KEY, "0.5"),)
CLEAN = dict(duration=0.5, motion=0.2, settle=0.2, peak_time=0.1, custom_data=ASKED)
RUNS = {
    "clean": SyntheticRun(law="object_space", error=(1e-4, 2e-4, -3e-4), **CLEAN),
    # the paper's joint-space behaviour: ~4 mm, ~4 mrad off, a 301 N squeeze
    "paper_joint": SyntheticRun(law="joint_space", error=(-0.00136, -0.00379, 0.00389),
                                internal=(278.4, 114.8, 17.4), arm2=(-278.4, -109.9),
                                peak=421.0, **CLEAN),
    "diverged": SyntheticRun(law="joint_space", nan_after=0.3, diagnostics=(("diverged", "true"),),
                             **CLEAN),
    "saturated": SyntheticRun(law="joint_space", diagnostics=(("saturation_steps", "12"),), **CLEAN),
    "missed": SyntheticRun(law="joint_space", diagnostics=(("missed_commands", "3"),), **CLEAN),
    "unsettled": SyntheticRun(law="joint_space", error=(0.02, 0.0, 0.0), **CLEAN),
    "incomplete": SyntheticRun(law="joint_space", **{**CLEAN, "custom_data": ((DURATION_KEY, "1.0"),)}),
    "unasked": SyntheticRun(law="joint_space", **{**CLEAN, "custom_data": ()}),
    "bad_diagnostics": SyntheticRun(law="joint_space", diagnostics=(("missed_commands", "lots"),),
                                    **CLEAN),
    "off_clock": SyntheticRun(law="object_space", controller_diagnostics=(
        ("reference_clock", "joint_reference covers t = 1797895277.499 s to 1797895279.499 s but "
                            "the joint states are stamped t = 0.000 s"),), **CLEAN),
    "switched": SyntheticRun(law="joint_space", duration=1.0, motion=0.2, settle=1.0,
                             custom_data=((DURATION_KEY, "1.0"),
                                          (SWITCHES_KEY, '[[0.5, "object_space"]]'))),
}
SWITCHED_NAME = "joint_space->object_space@0.500s"


@pytest.fixture(scope="module")
def model():
    return nominal_model()


@pytest.fixture(scope="module")
def bags(tmp_path_factory, model) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("verdict")
    for name, run in RUNS.items():
        write_synthetic_bag(root / name, run, full_graph=True, model=model)
    return {name: root / name for name in RUNS}


def _judge(bags, tmp_path, *names, **thresholds):
    document = analyze([bags[n] for n in names], tmp_path / "out", figures=False,
                       thresholds=VerdictThresholds(**thresholds))
    return document["laws"]


def _only(laws: dict) -> dict:
    (entry,) = laws.values()
    return entry


def test_a_clean_run_passes_on_the_facts_of_its_bag(bags, tmp_path):
    entry = _judge(bags, tmp_path, "clean")["object_space"]
    assert entry["verdict"] == {"passed": True, "status": "passed", "failures": [], "reasons": []}
    facts = entry["facts"]
    assert facts["requested_duration"] == 0.5 and facts["simulated_s"] == pytest.approx(0.5, abs=1e-12)
    assert (facts["missed_commands"], facts["saturation_steps"]) == (0, 0)
    assert facts["diverged"] is False       # the simulator's status has no "diverged" key: false
    assert facts["finite"] is True and entry["notes"] == [] and entry["recovered"] is False
    np.testing.assert_allclose(facts["steady_object_error"], RUNS["clean"].error, atol=1e-12)
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["laws"]["object_space"] == entry


def test_the_papers_joint_space_run_passes(bags, tmp_path):
    assert _judge(bags, tmp_path, "paper_joint")["joint_space"]["verdict"]["passed"]


def test_a_diverged_run_fails_as_diverged_and_non_finite(bags, tmp_path):
    entry = _only(_judge(bags, tmp_path, "diverged"))
    assert entry["facts"]["diverged"] is True and entry["facts"]["finite"] is False
    assert entry["verdict"]["failures"] == ["diverged", "non-finite"]
    assert "diverged at t = 0.500 s" in entry["verdict"]["reasons"][0]


def test_a_run_whose_controller_reported_an_off_clock_reference_fails_whatever_its_error(bags, tmp_path):
    """A wall-clock reference on a simulated-time graph: the arms held its first point,
    the object never moved, and its error against that point is tiny.  The
    controller's report on diagnostics fails the run."""
    entry = _only(_judge(bags, tmp_path, "off_clock"))
    assert entry["verdict"]["failures"] == ["off-clock reference"]
    assert "covers t = 1797895277.499 s" in entry["verdict"]["reasons"][0]
    assert entry["facts"]["reference_clock"].startswith("joint_reference covers")


def test_a_saturated_run_fails_unless_the_threshold_allows_it(bags, tmp_path):
    assert _only(_judge(bags, tmp_path, "saturated"))["verdict"]["failures"] == ["saturated"]
    assert _only(_judge(bags, tmp_path, "saturated", max_saturation_steps=12))["verdict"]["passed"]


def test_missed_commands_fail_unless_the_threshold_allows_them(bags, tmp_path):
    entry = _only(_judge(bags, tmp_path, "missed"))
    assert entry["facts"]["missed_commands"] == 3
    assert entry["verdict"]["failures"] == ["missed commands"]
    assert _only(_judge(bags, tmp_path, "missed", max_missed_commands=3))["verdict"]["passed"]


def test_a_run_shorter_than_asked_is_incomplete(bags, tmp_path):
    entry = _only(_judge(bags, tmp_path, "incomplete"))
    assert entry["facts"]["requested_duration"] == 1.0
    assert entry["verdict"]["failures"] == ["incomplete"]
    assert "ended at t = 0.500 s of the 1.000 s asked" in entry["verdict"]["reasons"][0]


def test_an_unsettled_run_fails_and_the_tolerance_is_an_analyze_option(bags, tmp_path):
    out = tmp_path / "strict"
    result = run_cli("analyze", str(bags["unsettled"]), "--out", str(out), "--no-figures")
    assert result.returncode == 2, result.stderr
    assert "joint_space: FAILED (steady object error 20.00 mm" in result.stdout
    loose = run_cli("analyze", str(bags["unsettled"]), "--out", str(tmp_path / "loose"),
                    "--no-figures", "--position-tolerance", "0.03")
    assert loose.returncode == 0, loose.stderr
    assert "joint_space: passed" in loose.stdout


def test_without_coop_duration_completeness_is_not_judged_and_the_report_says_so(bags, tmp_path):
    entry = _only(_judge(bags, tmp_path, "unasked"))
    assert entry["verdict"]["passed"]
    assert entry["facts"]["requested_duration"] == entry["facts"]["simulated_s"]
    assert entry["notes"] == ["no coop.duration in the bag: completeness could not be judged"]
    assert "- note: no coop.duration in the bag: completeness could not be judged" in (
        tmp_path / "out" / "report.md").read_text()


def test_analyze_exits_2_after_writing_everything_when_a_run_failed(bags, tmp_path):
    out = tmp_path / "out"
    result = run_cli("analyze", str(bags["clean"]), str(bags["diverged"]), "--out", str(out))
    assert result.returncode == 2, result.stderr
    assert "object_space: passed" in result.stdout and "joint_space: FAILED (" in result.stdout
    assert "1 of 2 runs failed their verdict" in result.stderr
    for name in ("metrics.json", "report.md", "fig1_joint_reference.png", "comparison.png"):
        assert (out / name).stat().st_size > 0, name
    report = (out / "report.md").read_text()
    first = report.splitlines()[0]
    assert first.startswith("**1 of 2 runs passed. joint_space: FAILED (the integration diverged")
    assert "### joint_space\n\n- verdict: **FAILED (the integration diverged" in report
    assert "### object_space\n\n- verdict: **passed**" in report
    assert "| joint_space |" in report and "| FAILED: diverged, non-finite |" in report


def test_analyze_exits_0_and_the_first_line_says_so_when_every_run_passed(bags, tmp_path):
    out = tmp_path / "out"
    result = run_cli("analyze", str(bags["clean"]), str(bags["paper_joint"]), "--out", str(out),
                     "--no-figures")
    assert result.returncode == 0, result.stderr
    assert (out / "report.md").read_text().splitlines()[0] == "**2 of 2 runs passed**"


@pytest.mark.parametrize("option, value, allowed", [
    ("--position-tolerance", "-0.01", "a finite number >= 0"),
    ("--position-tolerance", "nan", "a finite number >= 0"),
    ("--orientation-tolerance", "inf", "a finite number >= 0"),
    ("--max-missed-commands", "1.5", "an integer >= 0"),
    ("--max-saturation-steps", "-1", "an integer >= 0"),
])
def test_verdict_thresholds_are_validated_before_anything_is_written(bags, tmp_path, option,
                                                                     value, allowed):
    out = tmp_path / "out"
    result = run_cli("analyze", str(bags["clean"]), "--out", str(out), option, value)
    assert_one_line_error(result, option, allowed)
    assert not out.exists()


def test_threshold_defaults_are_documented_in_help():
    text = " ".join(run_cli("analyze", "--help").stdout.split())
    for words in ("--position-tolerance M largest object position error",
                  "(default 0.01)", "(default 0.02)", "--max-missed-commands N",
                  "--max-saturation-steps N"):
        assert words in text


def test_a_switched_run_is_named_by_its_laws_and_gives_the_steady_state_on_both_sides(
        bags, tmp_path):
    laws = _judge(bags, tmp_path, "clean", "switched")
    assert list(laws) == ["object_space", SWITCHED_NAME]
    entry = laws[SWITCHED_NAME]
    assert entry["verdict"]["passed"]
    (switch,) = entry["switches"]
    assert (switch["time_s"], switch["from"], switch["to"]) == (0.5, "joint_space", "object_space")
    # the error ramps as t / settle: its mean over [0.3, 0.5) s and over the last 0.2 s
    ramp_before = np.mean(np.arange(300, 500) * 0.001)
    ramp_after = np.mean(np.arange(800, 1001) * 0.001)
    error = np.asarray(RUNS["switched"].error)
    np.testing.assert_allclose(switch["before"]["object_error"], ramp_before * error, atol=1e-12)
    np.testing.assert_allclose(entry["steady_state"]["object_error"], ramp_after * error, atol=1e-12)
    report = (tmp_path / "out" / "report.md").read_text()
    assert report.splitlines()[0] == (f"**2 of 2 runs passed. {SWITCHED_NAME}: switched "
                                      f"joint_space -> object_space at 0.500 s**")
    assert "- law switch: joint_space -> object_space at 0.500 s" in report
    assert "- steady state under joint_space (the 0.2 s before 0.500 s): object error (" in report
    assert "- steady state under object_space (the last 0.2 s): object error (" in report


def test_a_switched_run_is_analysed_beside_a_plain_run_of_its_first_law(bags, tmp_path):
    result = run_cli("analyze", str(bags["paper_joint"]), str(bags["switched"]), "--out",
                     str(tmp_path / "out"), "--no-figures")
    assert result.returncode == 0, result.stderr
    assert set(json.loads((tmp_path / "out" / "metrics.json").read_text())["laws"]) == {
        "joint_space", SWITCHED_NAME}


def test_two_runs_of_one_law_are_named_by_their_bag_directories(bags, tmp_path):
    """The repro: `analyze rec1 C/object_space` refused two runs named 'object_space'."""
    rec1, other = tmp_path / "rec1", tmp_path / "C" / "object_space"
    shutil.copytree(bags["clean"], rec1)
    shutil.copytree(bags["clean"], other)
    out = tmp_path / "out"
    result = run_cli("analyze", str(rec1), str(other), str(bags["paper_joint"]), "--out",
                     str(out), "--no-figures")
    assert result.returncode == 0, result.stderr
    names = ["object_space (rec1)", "object_space (C/object_space)", "joint_space"]
    assert list(json.loads((out / "metrics.json").read_text())["laws"]) == names
    assert [line.split(":")[0] for line in result.stdout.splitlines()[:3]] == names
    report = (out / "report.md").read_text()
    for name, bag in zip(names, (rec1, other, bags["paper_joint"])):
        assert f"| {name} |" in report and f"### {name}\n\n" in report
        assert f"- bag: {bag}" in report
    again = analyze([other, rec1], tmp_path / "again", figures=False)["laws"]
    assert list(again) == ["object_space (C/object_space)", "object_space (rec1)"]


@pytest.mark.parametrize("names, paths, expected", [
    (["a", "a"], ["/x/rec1", "/x/C/a"], ["a (rec1)", "a (C/a)"]),
    (["a", "a", "b"], ["/p/q/run", "/r/q/run", "/s/run"], ["a (p/q/run)", "a (r/q/run)", "b"]),
    (["a", "b"], ["/x/run", "/y/run"], ["a", "b"]),
])
def test_run_names_use_the_shortest_end_of_the_bag_paths_that_tells_them_apart(
        names, paths, expected):
    assert run_names(names, paths) == expected


def test_one_bag_given_twice_is_a_one_line_error(bags, tmp_path):
    out = tmp_path / "out"
    with pytest.raises(BagError, match="is given twice"):
        analyze([bags["missed"], bags["missed"]], out, figures=False)
    assert_one_line_error(run_cli("analyze", str(bags["missed"]), f"{bags['missed']}/", "--out",
                                  str(out)), str(bags["missed"]), "is given twice")
    assert not out.exists()


def test_malformed_run_data_are_one_line_errors_naming_the_bag_and_key(bags, tmp_path):
    bag = tmp_path / "bad_duration"
    shutil.copytree(bags["clean"], bag)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"]["custom_data"][DURATION_KEY] = "soon"
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))
    assert_one_line_error(run_cli("analyze", str(bag), "--out", str(tmp_path / "a")),
                          str(bag), "coop.duration must be a finite number > 0, got 'soon'")
    assert_one_line_error(run_cli("analyze", str(bags["bad_diagnostics"]), "--out",
                                  str(tmp_path / "b")),
                          str(bags["bad_diagnostics"]), "missed_commands must be an integer >= 0")
