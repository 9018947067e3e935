"""coop_bag analyze on synthetic bags whose metrics are known by construction
(coop_bag.synthetic): steady state over the last 0.2 s, peak, layout of metrics.json,
law names, report and figures; the CDR decoders against rclpy's."""
from __future__ import annotations

import json
import math
import subprocess

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.serialization import serialize_message
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from test_bag_helpers import COOP_BAG, ros_env
from coop_model import cdr
from coop_bag.analysis import analyze, metrics_from_series, nominal_model, object_error
from coop_bag.series import RunSeries, series_from_bag
from coop_bag.synthetic import SyntheticRun, write_synthetic_bag

JOINT = SyntheticRun(law="joint_space", error=(0.002, -0.001, 0.004), internal=(12.0, -3.0, 0.5),
                     arm2=(4.0, 6.0), peak=25.0)
OBJECT = SyntheticRun(law="object_space", error=(1e-4, 2e-4, -3e-4), internal=(0.3, 0.1, -0.02),
                      arm2=(0.2, 0.4), peak=7.5)


@pytest.fixture(scope="module")
def model():
    return nominal_model()


@pytest.fixture(scope="module")
def bags(tmp_path_factory, model):
    root = tmp_path_factory.mktemp("analysis")
    truths = {run.law: write_synthetic_bag(root / f"run_{run.law}", run, model=model)
              for run in (JOINT, OBJECT)}
    return root, truths


@pytest.fixture(scope="module")
def analyzed(bags, tmp_path_factory):
    root, _ = bags
    out = tmp_path_factory.mktemp("analysis_out")
    result = subprocess.run([COOP_BAG, "analyze", str(root / "run_joint_space"),
                             str(root / "run_object_space"), "--out", str(out)],
                            env=ros_env(), capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return out


def test_steady_state_and_peak_equal_the_constructed_values(analyzed):
    laws = json.loads((analyzed / "metrics.json").read_text())["laws"]
    for run in (JOINT, OBJECT):
        m = laws[run.law]
        np.testing.assert_allclose(m["steady_state"]["object_error"], run.error, rtol=0, atol=1e-12)
        np.testing.assert_allclose(m["steady_state"]["internal_wrench"], run.internal, atol=1e-12)
        np.testing.assert_allclose(m["steady_state"]["arm2_tip_force"], run.arm2, atol=1e-12)
        assert m["peak"]["arm2_tip_force_norm"] == pytest.approx(run.peak, abs=1e-12)
        assert m["samples"] == 2001


def test_metrics_json_has_exactly_the_agreed_layout(analyzed):
    document = json.loads((analyzed / "metrics.json").read_text())
    assert list(document) == ["laws"]
    assert set(document["laws"]) == {"joint_space", "object_space"}
    for m in document["laws"].values():
        assert set(m) == {"steady_state", "peak", "samples", "verdict", "facts", "notes",
                          "recovered", "switches", "model"}
        assert set(m["steady_state"]) == {"object_error", "internal_wrench", "arm2_tip_force"}
        assert [len(m["steady_state"][k]) for k in ("object_error", "internal_wrench",
                                                    "arm2_tip_force")] == [3, 3, 2]
        assert set(m["peak"]) == {"arm2_tip_force_norm"} and isinstance(m["samples"], int)
        assert set(m["verdict"]) == {"passed", "status", "failures", "reasons"}
        assert set(m["facts"]) == {"requested_duration", "simulated_s", "steady_object_error",
                                   "missed_commands", "saturation_steps", "diverged", "finite",
                                   "reference_clock"}
        assert m["facts"]["reference_clock"] is None     # the IK followed /clock
        assert m["recovered"] is False and m["switches"] == []
        assert m["model"] == "default (the bag carries no parameters)"
        assert all(isinstance(note, str) for note in m["notes"])


def test_report_and_figures_are_written(analyzed):
    report = (analyzed / "report.md").read_text()
    assert "| joint_space |" in report and "| object_space |" in report
    for name in ("fig1_joint_reference.png", "fig2_joint_space.png", "fig3_object_space.png",
                 "comparison.png"):
        assert (analyzed / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f"({name})" in report


def test_series_from_bag_matches_the_in_memory_run_to_1e9(bags, model):
    root, truths = bags
    truth = truths["joint_space"]
    series = series_from_bag(root / "run_joint_space")
    for field in ("reference_time", "reference_positions", "pose_time", "pose", "arm2_time",
                  "arm2_force", "internal_time", "internal_wrench"):
        np.testing.assert_allclose(getattr(series, field), getattr(truth, field), atol=1e-9)
    from_bag = metrics_from_series(series, model)
    in_memory = metrics_from_series(truth, model)
    for key in ("object_error", "internal_wrench", "arm2_tip_force"):
        np.testing.assert_allclose(from_bag["steady_state"][key], in_memory["steady_state"][key],
                                   atol=1e-9)


def test_law_comes_from_custom_data_else_the_bag_name(bags, tmp_path, model):
    root, _ = bags
    assert series_from_bag(root / "run_joint_space").law == "joint_space"
    # Same data under a directory name, without custom_data: the name is the law.
    plain = tmp_path / "my_law"
    plain.mkdir()
    source = root / "run_object_space"
    (plain / "my_law_0.mcap").write_bytes(next(source.glob("*.mcap")).read_bytes())
    # the law also lives in the MCAP file itself (metadata record "coop_bag")
    assert series_from_bag(plain).law == "object_space"
    from coop_bag.writer import BagWriter
    bare = BagWriter(tmp_path / "named_run")
    bare.close()
    from coop_bag.reader import open_bag
    assert open_bag(tmp_path / "named_run").law == "named_run"


class _FixedModel:
    """A model whose arms see the object at yaws just either side of +-pi."""

    def object_poses(self, q):
        return np.array([[0.1, 0.2, math.pi - 0.01], [0.3, 0.4, -math.pi + 0.01]])


def test_yaw_error_is_wrapped_across_pi():
    t = np.array([0.0, 1.0])
    series = RunSeries("x", t, np.zeros((2, 6)), t, np.array([[0.2, 0.3, -math.pi + 0.02]] * 2),
                       t, np.zeros((2, 2)), t, np.zeros((2, 3)))
    error = object_error(series, _FixedModel())
    np.testing.assert_allclose(error[:, :2], 0.0, atol=1e-15)
    np.testing.assert_allclose(error[:, 2], -0.02, atol=1e-12)


def test_fast_cdr_decoders_agree_with_rclpy():
    pose = PoseStamped()
    pose.header.stamp.sec, pose.header.stamp.nanosec, pose.header.frame_id = 7, 123, "world_frame"
    pose.pose.position.x, pose.pose.orientation.z, pose.pose.orientation.w = 0.3, 0.38, 0.92
    assert cdr.pose_stamped(serialize_message(pose)) == (7_000_000_123, (0.3, 0.0, 0.0, 0.0, 0.0,
                                                                          0.38, 0.92))
    wrench = WrenchStamped()
    wrench.header.frame_id = "w"
    wrench.wrench.force.x, wrench.wrench.torque.z = -1.5, 2.5
    assert cdr.wrench_stamped(serialize_message(wrench))[1] == (-1.5, 0.0, 0.0, 0.0, 0.0, 2.5)
    plan = JointTrajectory(joint_names=["a", "bb", "ccc"])
    plan.points = [JointTrajectoryPoint(positions=[1.0, 2.0, 3.0], velocities=[], effort=[4.0],
                                        accelerations=[0.5, 0.5, 0.5])]
    plan.points[0].time_from_start.sec, plan.points[0].time_from_start.nanosec = 1, 5
    stamp, names, times, q, qd, qdd = cdr.joint_trajectory(serialize_message(plan))
    assert names == ["a", "bb", "ccc"] and times.tolist() == [1_000_000_005]
    assert q.tolist() == [[1.0, 2.0, 3.0]] and np.isnan(qd).all() and qdd.tolist() == [[0.5] * 3]


def test_analysis_python_api_writes_the_same_metrics(bags, tmp_path, analyzed):
    root, _ = bags
    document = analyze([root / "run_joint_space", root / "run_object_space"], tmp_path,
                       figures=False)
    assert document == json.loads((analyzed / "metrics.json").read_text())


