"""Runs that carry their parameters: a bag holds the run's parameter file (attachment
parameters.yaml) and the software version (metadata record coop.software), both read
back by the independent mcap reader and kept by `coop_bag recover`; `coop_bag analyze`
judges each run against the nominal model its controller believed (from its own bag),
and warns, on stderr, in metrics.json and at the top of the report, about a bag without
parameters (analysed with the default model); `record --params-file` refuses a bad file
in one line before anything exists."""
from __future__ import annotations

import importlib.metadata
import json
import platform
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import Writer

from test_bag_helpers import assert_one_line_error, run_cli
from coop_bringup.config import parameter_file as default_parameter_file
from coop_bag.analysis import metrics_from_series, nominal_model
from coop_bag.errors import BagError
from coop_bag.provenance import check_parameters, parameter_file_text
from coop_bag.recorder import Recorder
from coop_bag.recover import recover_bag
from coop_bag.series import series_from_bag
from coop_bag.synthetic import SyntheticRun, write_synthetic_bag
from coop_bag.writer import BagWriter
from coop_bringup.closed_loop import CaseStudyTask, run_case_study, run_series
from coop_bringup.config import parameter_file
from coop_model import CaseStudyParameters, CooperativeModel, load_parameter_file

LAW = "object_space"
DURATION = 0.6
OLD = SyntheticRun(law="joint_space", duration=0.6, motion=0.3, settle=0.3)
DEFAULT_MODEL = "default (the bag carries no parameters)"


def _longer_first_links() -> dict:
    """The shipped parameter file with first links of 0.55 m instead of 0.5 m: the same
    joint configuration then holds the object 0.05 m higher, and the goal moves up with
    it (the shipped goal would bring arm 1's wrist out of reach)."""
    document = yaml.safe_load(parameter_file().read_text())
    shared = document["/**"]["ros__parameters"]
    shared["arm"]["link_lengths"] = [0.55, 0.3, 0.1]
    shared["initial"]["object_pose"] = [0.5, 0.55, 0.0]
    document["coop_ik"]["ros__parameters"]["goal_pose"] = [0.3, 0.35, 0.7853981633974483]
    return document


def _software_records(mcap: Path) -> list:
    with mcap.open("rb") as stream:
        return [r for r in make_reader(stream).iter_metadata() if r.name == "coop.software"]


def _attachments(mcap: Path) -> list:
    with mcap.open("rb") as stream:
        return list(make_reader(stream).iter_attachments())


@pytest.fixture(scope="module")
def other(tmp_path_factory):
    """A closed-loop run of the other arms, its bag (written from the run alone, its
    parameter file attached) and its true nominal model."""
    root = tmp_path_factory.mktemp("parameters")
    text = yaml.safe_dump(_longer_first_links(), sort_keys=False)
    path = root / "other.yaml"
    path.write_text(text)
    params = CaseStudyParameters.from_file(path, "coop_controller")
    run = run_case_study(params, LAW, duration=DURATION, task=CaseStudyTask.from_file(path))
    series = run_series(run, LAW)
    bag = root / "other_arms"
    write_synthetic_bag(bag, series=series, parameters_yaml=text)
    return {"bag": bag, "text": text, "file": path, "series": series,
            "model": CooperativeModel.from_parameters(params)}


@pytest.fixture(scope="module")
def old_bag(tmp_path_factory) -> Path:
    """A bag as older versions wrote it: no parameters."""
    bag = tmp_path_factory.mktemp("old") / "old"
    write_synthetic_bag(bag, OLD)
    return bag


@pytest.fixture(scope="module")
def analysed(other, old_bag, tmp_path_factory):
    out = tmp_path_factory.mktemp("analysed")
    result = run_cli("analyze", str(other["bag"]), str(old_bag), "--out", str(out), "--no-figures",
                     timeout=120)
    assert result.returncode == 0, result.stderr
    return out, result


def test_the_parameters_and_the_software_read_back_with_the_mcap_reader(other):
    mcap = next(other["bag"].glob("*.mcap"))
    (attachment,) = _attachments(mcap)
    assert (attachment.name, attachment.media_type) == ("parameters.yaml", "application/yaml")
    assert attachment.data.decode("utf-8") == other["text"]
    (record,) = _software_records(mcap)
    software = dict(record.metadata)
    assert software["version"] == importlib.metadata.version("coop_bag")
    assert software["python"] == platform.python_version()
    assert software["rclpy"] and software["ros_distro"]
    # the checkout's HEAD, "-dirty" while it has uncommitted changes
    assert re.fullmatch(r"[0-9a-f]{40}(-dirty)?", software.get("git_commit", "0" * 40))
    info = yaml.safe_load((other["bag"] / "metadata.yaml").read_text())
    assert info["rosbag2_bagfile_information"]["custom_data"]["coop.parameters"] == \
        "attachment parameters.yaml"


def test_a_run_of_other_arms_is_analysed_from_its_bag_alone_with_its_own_model(other, analysed):
    out, _ = analysed
    entry = json.loads((out / "metrics.json").read_text())["laws"][LAW]
    assert entry["model"] == "recorded"
    truth = metrics_from_series(other["series"], other["model"])
    for key in ("object_error", "internal_wrench", "arm2_tip_force"):
        np.testing.assert_allclose(entry["steady_state"][key], truth["steady_state"][key],
                                   rtol=0, atol=1e-12)
    assert entry["peak"]["arm2_tip_force_norm"] == pytest.approx(
        truth["peak"]["arm2_tip_force_norm"], abs=1e-12)
    assert entry["samples"] == truth["samples"] == round(DURATION * 1000) + 1
    # the default model puts the desired object 0.05 m lower: a wrong e_y
    wrong = metrics_from_series(series_from_bag(other["bag"]), nominal_model())["steady_state"]
    assert abs(wrong["object_error"][1] - entry["steady_state"]["object_error"][1]) > 0.04


def test_an_old_bag_beside_it_gets_the_default_model_and_a_warning_everywhere(analysed):
    out, result = analysed
    laws = json.loads((out / "metrics.json").read_text())["laws"]
    assert laws[OLD.law]["model"] == DEFAULT_MODEL
    np.testing.assert_allclose(laws[OLD.law]["steady_state"]["object_error"], OLD.error,
                               rtol=0, atol=1e-12)
    (warning,) = [line for line in result.stderr.splitlines() if "warning" in line]
    assert warning == (f"coop_bag analyze: warning: {OLD.law}: analysed with the project's "
                       f"default nominal model: the bag carries no parameters (recorded "
                       f"without --params-file, or by an older version), so the object error "
                       f"holds only if the run used the default parameters")
    assert LAW + ":" not in warning
    report = (out / "report.md").read_text().splitlines()
    assert report[0] == "**2 of 2 runs passed**"
    assert report[2].startswith(f"**Warning: {OLD.law}: analysed with the project's default")
    assert f"- nominal model: {DEFAULT_MODEL}" in report and "- nominal model: recorded" in report


def test_info_says_whether_a_bag_carries_parameters_and_which_software_wrote_it(other, old_bag):
    new = json.loads(run_cli("info", str(other["bag"])).stdout)
    assert new["parameters"] == {"attachment": "parameters.yaml", "media_type": "application/yaml",
                                 "bytes": len(other["text"].encode())}
    assert new["software"]["version"] == importlib.metadata.version("coop_bag")
    assert json.loads(run_cli("info", str(old_bag)).stdout)["parameters"] is None


def test_recover_keeps_the_parameters_and_the_software_record(other, tmp_path):
    bag = tmp_path / "killed"
    write_synthetic_bag(bag, OLD, parameters_yaml=other["text"], chunk_size=16384)
    mcap = next(bag.glob("*.mcap"))
    (software,) = _software_records(mcap)
    mcap.write_bytes(mcap.read_bytes()[: int(mcap.stat().st_size * 0.6)])
    recover_bag(bag)
    (attachment,) = _attachments(mcap)
    assert (attachment.name, attachment.data.decode()) == ("parameters.yaml", other["text"])
    assert [dict(r.metadata) for r in _software_records(mcap)] == [dict(software.metadata)]
    custom = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"][
        "custom_data"]
    assert custom["coop.parameters"] == "attachment parameters.yaml"
    assert custom["coop.recovered"] == "true"


def test_the_recorder_node_stores_the_parameters_it_is_given(other, context, tmp_path):
    recorder = Recorder(tmp_path / "rec", topics=["/bag_parameters/none"],
                        parameters_yaml=other["text"], context=context)
    recorder.destroy_node()
    (attachment,) = _attachments(next((tmp_path / "rec").glob("*.mcap")))
    assert attachment.data.decode() == other["text"]


def test_record_params_file_is_stored(other, tmp_path):
    out = tmp_path / "rec"
    result = run_cli("record", "-o", str(out), "--topics", "/bag_parameters/none",
                     "--params-file", str(other["file"]), "--stop-after", "0.2")
    assert result.returncode == 0, result.stderr
    (attachment,) = _attachments(next(out.glob("*.mcap")))
    assert attachment.data.decode() == other["text"]


def test_resolved_values_make_a_ros_2_parameter_file_with_the_controllers_model(other, tmp_path):
    """What the runner records: every node's values in force, as flat names."""
    from rclpy.parameter import parameter_dict_from_yaml_file
    nodes = ("coop_sim", "coop_ik", "coop_controller")
    sections = {"/**": load_parameter_file(other["file"]),
                **{node: load_parameter_file(other["file"], node) for node in nodes}}
    sections["coop_controller"]["control_law"] = LAW
    path = tmp_path / "resolved.yaml"
    path.write_text(parameter_file_text(sections))
    ros = parameter_dict_from_yaml_file(str(path), use_wildcard=True,
                                        target_nodes=["coop_controller"])
    assert list(ros["arm.link_lengths"].value.double_array_value) == [0.55, 0.3, 0.1]
    assert ros["control_law"].value.string_value == LAW
    nominal = check_parameters(path.read_text(), str(path))
    assert nominal.arm.link_lengths.tolist() == [0.55, 0.3, 0.1]
    assert nominal.initial_object_pose.tolist() == [0.5, 0.55, 0.0]


@pytest.mark.parametrize("edit, cause", [
    (("control_law: joint_space", "control_law: bogus"), "parameter 'control_law' (--params-file"),
    (("kd: [25.0,", "kd: [25,"), "must be a list of floats"),
    (("    duration: 0.0", "    duration: -5.0"), "parameter 'duration' (--params-file"),
    (("mode: lock_step", "mode: lockstep"), "must be one of lock_step, real_time"),
])
def test_record_checks_every_value_of_the_params_file_as_its_node_would(tmp_path, edit, cause):
    """Before: only the controller's model was built from it, so a file no node would
    start with went into the bag as the run's parameters."""
    path = tmp_path / "edited.yaml"
    text = default_parameter_file().read_text()
    assert edit[0] in text
    path.write_text(text.replace(edit[0], edit[1], 1))
    out = tmp_path / "rec"
    assert_one_line_error(run_cli("record", "-o", str(out), "--params-file", str(path)),
                          "coop_bag record: error:", cause)
    assert not out.exists()


def test_a_partial_params_file_is_told_to_be_complete(tmp_path):
    path = tmp_path / "overlay.yaml"
    path.write_text("coop_controller:\n  ros__parameters:\n    control_law: object_space\n")
    assert_one_line_error(run_cli("record", "-o", str(tmp_path / "rec"), "--params-file", str(path)),
                          "is missing", "the file must hold every parameter", "case_study.yaml")


@pytest.mark.parametrize("content, cause", [
    (None, "cannot read it"),
    ("/**: [unclosed", "not valid YAML"),
    ("- a list\n", "expected a mapping of node sections, got list"),
    ("coop_sim:\n  true_radius: 0.1\n", "section 'coop_sim' has no 'ros__parameters' mapping"),
    ("coop_sim:\n  ros__parameters:\n    true_radius: 0.1\n", "is missing"),
    ("coop_sim:\n  ros__parameters:\n    duraton: 2.0\n",        # named before what is missing
     "unknown parameter 'duraton' in section 'coop_sim' (did you mean 'duration'?)"),
    ("coop_simm:\n  ros__parameters:\n    duration: 2.0\n",
     "unknown section 'coop_simm' (did you mean 'coop_sim'?)"),
])
def test_a_bad_params_file_is_one_line_before_anything_exists(tmp_path, content, cause):
    path = tmp_path / "bad.yaml"
    if content is not None:
        path.write_text(content)
    out = tmp_path / "rec"
    assert_one_line_error(run_cli("record", "-o", str(out), "--params-file", str(path)),
                          "coop_bag record: error: --params-file", str(path), cause)
    assert not out.exists()
    if content is not None:
        with pytest.raises(BagError, match=re.escape(cause)):
            BagWriter(out, parameters_yaml=content)
        assert not out.exists()


def test_a_bag_whose_attachment_is_no_parameter_file_is_a_one_line_error(tmp_path):
    foreign = tmp_path / "foreign"     # another tool's bag: BagWriter refuses such text
    foreign.mkdir()
    with (foreign / "foreign_0.mcap").open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros2")
        writer.add_attachment(0, 0, "parameters.yaml", "application/yaml", b"- not a file")
        writer.finish()
    result = run_cli("analyze", str(foreign), "--out", str(tmp_path / "out"))
    assert_one_line_error(result, "attachment parameters.yaml", "expected a mapping")
