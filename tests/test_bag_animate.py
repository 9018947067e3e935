"""coop_bag animate and the motion.gif of `case_study all`: two short runs recorded
through the ROS graph (`case_study all`, as `make case-study` does), drawn into GIFs
whose frame count, timing and size follow the options; the geometry drawn is the
forward kinematics of the recorded joints and the recorded object pose (read here with
the independent rosbags reader), the tips sit on the grasp points of the true disk;
every bad input is one line, exit 1, and writes nothing."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from coop_bag import animate as animate_module
from coop_bag.animate import Animator, frame_geometry, frame_times, read_motion
from coop_bag.cli import main
from coop_bringup import case_study
from coop_bringup.config import parameter_file
from coop_model import CaseStudyParameters, CooperativeModel

VENV_BIN = Path(sys.executable).parent
DURATION = 0.4          # s per run: frames at 0, 0.04, ..., 0.40 at the default 25 fps
TRUE_RADIUS = 0.105     # the shipped coop_sim true_radius
LAWS = ("joint_space", "object_space")


@pytest.fixture(scope="module")
def main_job(tmp_path_factory) -> Path:
    """`case_study all` (both laws, DURATION s each) in a fresh directory."""
    out = tmp_path_factory.mktemp("animate") / "bags"
    result = subprocess.run([str(VENV_BIN / "case_study"), "all", "--bags", str(out),
                             "--duration", str(DURATION)], capture_output=True, text=True,
                            timeout=120, stdin=subprocess.DEVNULL)
    assert result.returncode == 0, result.stderr
    assert f"motion.gif in {out}/" in result.stdout
    return out


@pytest.fixture(scope="module")
def model() -> CooperativeModel:
    """The arms of the recorded runs (the shipped parameters) with the true disk."""
    return CooperativeModel.from_parameters(CaseStudyParameters.from_file(parameter_file()),
                                            radius=TRUE_RADIUS)


def _cli(capsys, *args: str) -> tuple[int, str, str]:
    try:
        code = main(list(args))
    except SystemExit as exc:           # argparse's errors
        code = exc.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _gif(path: Path) -> tuple[tuple[int, int], int, list[int]]:
    """(size, frame count, frame delays [ms]) of a GIF, decoded with Pillow."""
    with Image.open(path) as image:
        assert image.format == "GIF"
        delays = []
        for k in range(image.n_frames):
            image.seek(k)
            image.convert("RGB")                    # every frame decodes
            delays.append(image.info["duration"])
        return image.size, image.n_frames, delays


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


def _recorded(bag: Path) -> dict[str, dict[int, np.ndarray]]:
    """Joint positions, object poses (x, y, yaw) and tip forces by stamp [ns], read with
    rosbags (not the project's reader)."""
    out: dict[str, dict[int, np.ndarray]] = {"q": {}, "pose": {}, "f1": {}, "f2": {}}
    topics = {"/joint_states": "q", "/object/pose": "pose", "/arm1/tip_wrench": "f1",
              "/arm2/tip_wrench": "f2"}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        connections = [c for c in reader.connections if c.topic in topics]
        for connection, _, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, connection.msgtype)
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            key = topics[connection.topic]
            if key == "q":
                names = list(msg.name)
                order = [names.index(f"arm{j}_joint{k}") for j in (1, 2) for k in (1, 2, 3)]
                out[key][stamp] = np.asarray(msg.position)[order]
            elif key == "pose":
                o = msg.pose.orientation
                yaw = math.atan2(2 * (o.w * o.z + o.x * o.y), 1 - 2 * (o.y ** 2 + o.z ** 2))
                out[key][stamp] = np.array([msg.pose.position.x, msg.pose.position.y, yaw])
            else:
                out[key][stamp] = np.array([msg.wrench.force.x, msg.wrench.force.y])
    return out


def test_the_main_job_writes_motion_gif_comparing_the_two_laws(main_job):
    size, frames, delays = _gif(main_job / "motion.gif")
    assert size == (800, 450)                       # two panels, side by side
    assert frames == round(DURATION * 25) + 1       # t = 0, 0.04, ..., 0.40
    assert delays == [40] * frames                  # 25 fps, real time


def test_one_bag_at_the_defaults_and_force_replaces_only_our_own(main_job, tmp_path, capsys):
    out = tmp_path / "one.gif"
    code, stdout, _ = _cli(capsys, "animate", str(main_job / "object_space"), "--out", str(out))
    assert code == 0 and stdout.startswith(f"wrote {out}: object_space, 11 frames, 450x450 px")
    size, frames, delays = _gif(out)
    assert (size, frames, sum(delays)) == ((450, 450), 11, 440)
    code, _, _ = _cli(capsys, "animate", str(main_job / "joint_space"), "--out", str(out),
                      "--force", "--fps", "10", "--speed", "0.5", "--width", "640",
                      "--height", "360")
    assert code == 0
    size, frames, delays = _gif(out)                # 0.4 s at 0.05 s of simulated time a frame
    assert (size, frames, delays) == ((640, 360), 9, [100] * 9)


def test_two_bags_give_a_wider_image_on_one_time_base(main_job, tmp_path, capsys):
    out = tmp_path / "two.gif"
    code, stdout, _ = _cli(capsys, "animate", *(str(main_job / law) for law in LAWS),
                           "--out", str(out), "--fps", "12.5")
    assert code == 0 and "joint_space | object_space" in stdout
    size, frames, delays = _gif(out)
    assert size == (800, 450) and size[0] > 450
    assert frames == 6 and delays == [80] * 6       # t = 0, 0.08, ..., 0.40


def test_gif_delays_add_up_to_the_playing_time_at_any_fps():
    for fps in (25.0, 30.0, 7.0, 50.0):
        delays = animate_module.frame_delays(90, fps)
        assert all(d % 10 == 0 and d >= 10 for d in delays)
        assert abs(sum(delays) - 90 * 1000 / fps) <= 5


def test_the_drawn_geometry_is_the_recorded_motion(main_job, model):
    bag = main_job / "joint_space"                  # the one that squeezes the disk
    run = read_motion(bag)
    recorded = _recorded(bag)
    times = frame_times([run], 25.0, 1.0)
    animator = Animator([run], times, 450, 450)
    try:
        for t in times:
            stamp = int(round(t * 1e9))             # the runs start at simulated time 0
            (g,) = animator.update(float(t))
            assert g.state_time == pytest.approx(t, abs=1e-9) and not g.ended
            q, pose = recorded["q"][stamp], recorded["pose"][stamp]
            for j, (arm, qj) in enumerate(zip(model.arms, (q[:3], q[3:]))):
                # every joint and the tip: forward kinematics of the recorded angles
                theta = np.cumsum(qj)
                steps = arm.lengths[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
                joints = arm.base + np.vstack([np.zeros(2), np.cumsum(steps, axis=0)])
                np.testing.assert_allclose(g.links[j], joints, rtol=0, atol=1e-12)
                np.testing.assert_allclose(g.tips[j], arm.forward_kinematics(qj)[:2],
                                           rtol=0, atol=1e-12)
            np.testing.assert_allclose(g.centre, pose[:2], rtol=0, atol=1e-12)
            assert g.yaw == pytest.approx(pose[2], abs=1e-12) and g.radius == TRUE_RADIUS
            # the tips hold the true disk at its grasp points d_1 = (-r, 0), d_2 = (r, 0)
            axis = np.array([math.cos(pose[2]), math.sin(pose[2])])
            grasp = np.array([pose[:2] - TRUE_RADIUS * axis, pose[:2] + TRUE_RADIUS * axis])
            np.testing.assert_allclose(g.grasp_points, grasp, rtol=0, atol=1e-12)
            np.testing.assert_allclose(g.tips, grasp, rtol=0, atol=1e-9)
            np.testing.assert_allclose(g.yaw_end, grasp[1], rtol=0, atol=1e-12)
            np.testing.assert_allclose(g.forces, [recorded["f1"][stamp], recorded["f2"][stamp]],
                                       rtol=0, atol=1e-12)
            # ... and that is what the artists hold
            panel = animator.panels[0]
            for j in (0, 1):
                np.testing.assert_allclose(panel["arms"][j].get_xydata(), g.links[j], atol=1e-12)
            np.testing.assert_allclose(panel["disk"].get_center(), g.centre, atol=1e-12)
            np.testing.assert_allclose(panel["grasp"].get_xydata(), g.grasp_points, atol=1e-12)
            np.testing.assert_allclose(panel["arrows"].get_offsets(), g.tips, atol=1e-12)
            np.testing.assert_allclose(np.column_stack([panel["arrows"].U, panel["arrows"].V]),
                                       g.forces, atol=1e-12)
            assert panel["title"].get_text() == f"joint_space\nt = {t:.2f} s"
        # the law squeezes: the tip forces point into the disk, hundreds of newtons
        assert all(np.dot(g.forces[j], g.centre - g.tips[j]) > 0 for j in (0, 1))
        assert np.hypot(*g.forces.T).min() > 100
        later = frame_geometry(run, DURATION + 0.1)     # after its end: the last state, held
        assert later.ended and later.state_time == pytest.approx(DURATION, abs=1e-9)
    finally:
        animator.close()


@pytest.mark.parametrize("case", ["fps_0", "speed_nan", "width_10", "three_bags", "missing_bag",
                                  "same_bag_twice", "truncated_bag", "foreign_bag", "png_out",
                                  "existing_out", "not_ours_with_force", "out_in_a_bag",
                                  "mp4_without_ffmpeg"])
def test_bad_input_is_one_line_exit_1_and_writes_nothing(main_job, tmp_path, capsys,
                                                         monkeypatch, case):
    js, os_ = str(main_job / "joint_space"), str(main_job / "object_space")
    out = tmp_path / "motion.gif"
    (tmp_path / "truncated.mcap").write_bytes(next((main_job / "joint_space").glob(
        "*.mcap")).read_bytes()[:20000])
    (tmp_path / "foreign.mcap").write_text("not a bag")
    if case in ("existing_out", "not_ours_with_force"):
        out.write_bytes(b"GIF89a earlier" if case == "existing_out" else b"my own drawing")
    monkeypatch.setattr(animate_module, "find_ffmpeg", lambda: None)
    args = {"fps_0": [js, "--fps", "0"], "speed_nan": [js, "--speed", "nan"],
            "width_10": [js, "--width", "10"], "three_bags": [js, os_, js],
            "missing_bag": [str(tmp_path / "nope")], "same_bag_twice": [js, js],
            "truncated_bag": [str(tmp_path / "truncated.mcap")],
            "foreign_bag": [str(tmp_path / "foreign.mcap")],
            "png_out": [js, "--out", str(tmp_path / "motion.png")],
            "existing_out": [js], "not_ours_with_force": [js, "--force"],
            "out_in_a_bag": [js, "--out", str(main_job / "joint_space" / "motion.gif")],
            "mp4_without_ffmpeg": [js, "--out", str(tmp_path / "motion.mp4")]}[case]
    if "--out" not in args:
        args += ["--out", str(out)]
    words = {"fps_0": "--fps", "speed_nan": "--speed", "width_10": "--width",
             "three_bags": "got 3", "missing_bag": "no such file", "same_bag_twice": "twice",
             "truncated_bag": "truncated", "foreign_bag": "not an MCAP file",
             "png_out": ".gif or .mp4", "existing_out": "--force",
             "not_ours_with_force": "not replacing it", "out_in_a_bag": "bag directory",
             "mp4_without_ffmpeg": "imageio-ffmpeg"}[case]
    before, bags_before = _snapshot(tmp_path), _snapshot(main_job)
    code, stdout, stderr = _cli(capsys, "animate", *args)
    assert code == 1 and stdout == ""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("coop_bag animate: error: "), stderr
    assert words in lines[0], lines[0]
    assert _snapshot(tmp_path) == before and _snapshot(main_job) == bags_before


@pytest.mark.parametrize("content, force, words", [
    (b"my own drawing", ["--force"], "not replacing it"),
    (b"GIF89a an earlier one", [], "--force")], ids=["users_file_with_force", "gif_without_force"])
def test_all_checks_motion_gif_before_anything_runs(tmp_path, capsys, content, force, words):
    bags = tmp_path / "B"
    bags.mkdir()
    (bags / "motion.gif").write_bytes(content)
    before = _snapshot(tmp_path)
    assert case_study.main(["all", "--bags", str(bags), *force]) == 1
    line = capsys.readouterr().err.strip()
    assert line.startswith("case_study: error: ") and "\n" not in line, line
    assert str(bags / "motion.gif") in line and words in line, line
    assert _snapshot(tmp_path) == before
