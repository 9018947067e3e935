"""The motion as a picture: the arms, the disk and the tip forces of one or two recorded
runs over time, drawn with matplotlib (Agg) into a GIF (Pillow) or an MP4 (ffmpeg).

- **What is drawn**, per bag, in one panel: both arms, their links from the forward
  kinematics (:meth:`coop_model.PlanarArm.joint_positions`) of the recorded
  ``/joint_states``; the disk, a circle of the simulated (true) radius at the recorded
  ``/object/pose``, with a radius line along its yaw; the grasp points on it
  (:meth:`coop_model.CooperativeModel.grasp_tip_poses`); the tip forces lambda_j (the
  force each tip applies to the object, ``/arm{1,2}/tip_wrench``, world axes) as
  arrows from the tips; the goal (the ``coop_ik`` ``goal_pose`` of the run, replaced
  from its stamp on by a pose on ``/object/goal``) as a dashed circle; the run's name
  and the time in the title.  Two bags are drawn side by side on the same axes limits,
  the same time base and the same force scale (the key in each panel).
- **The run's own model**: the arms and the disk are the simulator's, built from the
  bag's ``parameters.yaml`` attachment (:mod:`coop_bag.provenance`; the ``coop_sim``
  section over ``/**``, as the simulator read it: the true radius).  A bag without
  it is drawn with the project's default model, and :func:`model_warning` says so.
- **Time**: seconds since the plan's start (the first ``/joint_reference`` stamp, as
  in the analysis; the first joint state without one).  Frame k shows the recorded
  state at or before t_k = t_start + k speed / fps (t_k <= the last state of the
  longer run); a run that ended earlier holds its last state.  The GIF's frame
  delays (whole centiseconds) add up to the exact playing time.
- **Outputs** are checked before anything is read or drawn (:func:`check_output`): a
  ``.gif`` or ``.mp4`` file, never a link nor inside a bag directory, not replaced
  without ``force``, and even then only a GIF or MP4 file (by its content).  The
  animation is written beside it under a hidden name and renamed into place.

Every failure a user can cause is a :class:`~coop_bag.errors.BagError` naming its
cause; matplotlib, Pillow and ffmpeg are imported only when drawing.
"""
from __future__ import annotations

import math
import os
import shutil
import struct
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from coop_model import cdr, schema
from coop_model.cooperative import JOINT_NAMES, CooperativeModel
from coop_model.parameters import CaseStudyParameters, ParameterError, node_sections

from .checks import Range, path_argument
from .errors import BagError
from .outputs import check_writable_directory
from .provenance import parameters_text, parse_parameters
from .reader import BagFile, open_bag
from .runinfo import run_info, run_names

__all__ = ["MotionRun", "FrameGeometry", "Animator", "read_motion", "frame_geometry",
           "frame_times", "frame_delays", "check_output", "check_options", "find_ffmpeg",
           "model_warning", "animate", "FPS", "SPEED", "PIXELS", "DEFAULT_FPS",
           "DEFAULT_SPEED", "DEFAULT_HEIGHT", "MAX_FRAMES", "MAX_PIXELS", "MAX_BAGS", "FORMATS",
           "AnimationResult"]

#: frames per second of the animation (a GIF's frame delay is at least 20 ms: browsers
#: play shorter ones slowly)
FPS = Range(1.0, 50.0)
#: simulated seconds per second of playing time (1: real time)
SPEED = Range(0.01, 100.0)
#: image width and height [px]
PIXELS = Range(160, 4000, integer=True)
DEFAULT_FPS = 25.0
DEFAULT_SPEED = 1.0
DEFAULT_HEIGHT = 450
#: default image width [px] for one and for two bags
DEFAULT_WIDTHS = {1: 450, 2: 800}
#: the most frames, and frame pixels in all (every frame is held in memory for the GIF)
MAX_FRAMES = 3000
MAX_PIXELS = 1_500_000_000
MAX_BAGS = 2
FORMATS = (".gif", ".mp4")
DPI = 100
#: the longest tip force arrow, as a fraction of the larger span of the axes
ARROW_FRACTION = 0.2
_GIF_MAGIC = (b"GIF87a", b"GIF89a")
_EPS = 1e-9

_TOPICS = {"states": "/joint_states", "pose": "/object/pose", "arm1": "/arm1/tip_wrench",
           "arm2": "/arm2/tip_wrench", "reference": "/joint_reference",
           "goal": "/object/goal"}
#: their types (coop_bag.topics.GRAPH_TOPICS, here without importing rclpy for the CLI)
_TYPES = {"/joint_states": "sensor_msgs/msg/JointState",
          "/object/pose": "geometry_msgs/msg/PoseStamped",
          "/arm1/tip_wrench": "geometry_msgs/msg/WrenchStamped",
          "/arm2/tip_wrench": "geometry_msgs/msg/WrenchStamped",
          "/joint_reference": "trajectory_msgs/msg/JointTrajectory",
          "/object/goal": "geometry_msgs/msg/PoseStamped"}
SIM_NODE, IK_NODE = "coop_sim", "coop_ik"


# --------------------------------------------------------------------------- reading

@dataclass(frozen=True, eq=False)
class MotionRun:
    """What one bag says of the motion, as arrays (times in seconds since the plan's
    start, sorted): joint states ``q`` (N, 6) in JOINT_NAMES order, object poses (M, 3)
    = (x, y, yaw), the tip forces of each arm ((K_j,) times, (K_j, 2) forces; empty
    without the topic), the goals ((G,) times, (G, 3) poses; the run's planned goal at
    -inf first), and ``model``: the simulator's arms and true disk."""

    name: str
    source: str
    model: CooperativeModel
    state_time: np.ndarray
    q: np.ndarray
    pose_time: np.ndarray
    pose: np.ndarray
    force_time: tuple[np.ndarray, np.ndarray]
    forces: tuple[np.ndarray, np.ndarray]
    goal_time: np.ndarray
    goals: np.ndarray
    recorded_model: bool = True
    t0_ns: int = 0

    @property
    def start(self) -> float:
        return float(min(self.state_time[0], self.pose_time[0]))

    @property
    def end(self) -> float:
        return float(max(self.state_time[-1], self.pose_time[-1]))

    @property
    def has_forces(self) -> bool:
        return any(t.size for t in self.force_time)


def _merged(sections: dict[str, dict[str, Any]], node: str) -> dict[str, Any]:
    merged: dict[str, Any] = {}
    for section in node_sections(node):
        merged.update(sections.get(section, {}))
    return merged


def _run_model(bag: BagFile) -> tuple[CooperativeModel, np.ndarray, bool]:
    """(the simulator's model with the true radius, the planned goal, whether both came
    from the bag's parameters): as ``coop_sim.config.SimConfig`` builds it."""
    text = parameters_text(bag.attachments, bag.mcap_path)
    sim = schema.defaults(SIM_NODE)
    goal: Any = schema.lookup(IK_NODE, "goal_pose").default
    source = f"{bag.mcap_path}: attachment parameters.yaml"
    if text is not None:
        sections = parse_parameters(text, source)
        sim.update(_merged(sections, SIM_NODE))
        goal = _merged(sections, IK_NODE).get("goal_pose", goal)
    try:
        shared = CaseStudyParameters.for_graph(sim)
        radius = schema.lookup(SIM_NODE, "true_radius").check(sim["true_radius"])
        goal = schema.lookup(IK_NODE, "goal_pose").check(goal)
        model = CooperativeModel.from_parameters(shared, radius=radius)
    except (ParameterError, ValueError) as exc:
        raise BagError(f"{source}: {exc} (in {SIM_NODE} merged over /**)") from None
    return model, np.asarray(goal, dtype=float), text is not None


def _check_channels(bag: BagFile) -> dict[int, str]:
    ids = bag.channel_ids(_TOPICS.values())
    for cid, topic in ids.items():
        channel = bag.channels[cid]
        schema_ = bag.schemas.get(channel.schema_id)
        type_name = schema_.name if schema_ is not None else ""
        if type_name != _TYPES[topic] or channel.message_encoding != "cdr":
            raise BagError(f"{bag.mcap_path}: {topic} has type {type_name!r} / encoding "
                           f"{channel.message_encoding!r}, expected {_TYPES[topic]} / cdr")
    present = set(ids.values())
    for key in ("states", "pose"):
        if _TOPICS[key] not in present:
            raise BagError(f"{bag.mcap_path}: no {_TOPICS[key]} topic; cannot animate this run")
    return ids


def _yaw(quaternion: np.ndarray) -> np.ndarray:
    qx, qy, qz, qw = quaternion.T
    return np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def read_motion(path: str | Path | BagFile, name: str | None = None) -> MotionRun:
    """The motion of one bag (directory or .mcap), drawn with the run's own model."""
    bag = path if isinstance(path, BagFile) else open_bag(path)
    source = str(bag.mcap_path)
    ids = _check_channels(bag)
    model, planned_goal, recorded = _run_model(bag)
    by_topic = {topic: cid for cid, topic in ids.items()}
    cid_of = {key: by_topic.get(topic) for key, topic in _TOPICS.items()}
    states_t: list[int] = []
    states_q: list[np.ndarray] = []
    poses_t: list[int] = []
    poses: list[tuple[float, ...]] = []
    force_t: tuple[list[int], list[int]] = ([], [])
    force_v: tuple[list[tuple[float, ...]], list[tuple[float, ...]]] = ([], [])
    goal_t: list[int] = []
    goal_v: list[tuple[float, ...]] = []
    reference_stamps: list[int] = []
    orders: dict[tuple[str, ...], np.ndarray | None] = {}
    n = len(JOINT_NAMES)
    try:
        for cid, log, _pub, data in bag.raw_messages(_TOPICS.values()):
            if cid == cid_of["states"]:
                stamp, names, position, _v, _e = cdr.joint_state(data)
                key = tuple(names)
                if key not in orders:
                    if list(key) == list(JOINT_NAMES) or (not key and position.size == n):
                        orders[key] = None
                    else:
                        try:
                            orders[key] = np.array([key.index(j) for j in JOINT_NAMES])
                        except ValueError:
                            raise BagError(f"{source}: /joint_states joints {list(key)} lack "
                                           f"some of {list(JOINT_NAMES)}") from None
                order = orders[key]
                if order is not None:
                    position = position[order]
                if position.size != n:
                    raise BagError(f"{source}: /joint_states holds {position.size} positions, "
                                   f"expected {n} ({', '.join(JOINT_NAMES)})")
                states_t.append(stamp)
                states_q.append(position)
            elif cid == cid_of["pose"]:
                stamp, values = cdr.pose_stamped(data)
                poses_t.append(stamp)
                poses.append(values)
            elif cid == cid_of["arm1"] or cid == cid_of["arm2"]:
                j = 0 if cid == cid_of["arm1"] else 1
                stamp, values = cdr.wrench_stamped(data)
                force_t[j].append(stamp)
                force_v[j].append(values[:2])
            elif cid == cid_of["goal"]:
                stamp, values = cdr.pose_stamped(data)
                goal_t.append(stamp or log)         # a goal sent unstamped: when it came
                goal_v.append(values)
            elif cid == cid_of["reference"]:
                reference_stamps.append(cdr.stamp_ns(data))
    except (IndexError, ValueError, UnicodeDecodeError, struct.error) as exc:
        raise BagError(f"{source}: malformed CDR message ({exc})") from None
    if not states_t:
        raise BagError(f"{source}: /joint_states holds no messages; cannot animate this run")
    if not poses_t:
        raise BagError(f"{source}: /object/pose holds no messages; cannot animate this run")
    t0 = min(reference_stamps) if reference_stamps else min(states_t)

    def series(stamps: list[int], values: Any, width: int) -> tuple[np.ndarray, np.ndarray]:
        times = (np.asarray(stamps, dtype=np.int64) - t0) * 1e-9
        array = np.asarray(values, dtype=float).reshape(-1, width)
        order = np.argsort(times, kind="stable")
        return times[order], array[order]

    state_time, q = series(states_t, states_q, n)
    pose_time, raw_pose = series(poses_t, poses, 7)
    pose = np.column_stack([raw_pose[:, 0], raw_pose[:, 1], _yaw(raw_pose[:, 3:7])])
    forces = [series(force_t[j], force_v[j], 2) for j in (0, 1)]
    goal_time, raw_goal = series(goal_t, goal_v, 7)
    goals = np.vstack([planned_goal, np.column_stack(
        [raw_goal[:, 0], raw_goal[:, 1], _yaw(raw_goal[:, 3:7])])])
    return MotionRun(name or bag.law, source, model, state_time, q, pose_time, pose,
                     (forces[0][0], forces[1][0]), (forces[0][1], forces[1][1]),
                     np.concatenate([[-np.inf], goal_time]), goals, recorded, int(t0))


def model_warning(runs: Sequence[MotionRun]) -> str | None:
    """One line naming the runs drawn with the project's default model, None when
    every run had its own."""
    names = [run.name for run in runs if not run.recorded_model]
    if not names:
        return None
    return (f"{', '.join(names)}: drawn with the project's default arms and disk: the bag "
            f"carries no parameters (recorded without --params-file, or by an older version)")


# --------------------------------------------------------------------------- geometry

@dataclass(frozen=True, eq=False)
class FrameGeometry:
    """What one panel shows at time ``time``: ``links`` (2, n + 1, 2) base, joints and
    tip of each arm; the disk ``centre`` (2,), ``yaw`` and ``radius``; the
    ``grasp_points`` (2, 2) on it; the tip ``forces`` (2, 2) (zero without a recorded
    one); the ``goal`` (x, y, yaw); the times of the state and pose drawn."""

    time: float
    state_time: float
    pose_time: float
    links: np.ndarray
    centre: np.ndarray
    yaw: float
    radius: float
    grasp_points: np.ndarray
    forces: np.ndarray
    goal: np.ndarray
    ended: bool

    @property
    def tips(self) -> np.ndarray:
        """The arm tips (2, 2): the links' last points."""
        return self.links[:, -1, :]

    @property
    def yaw_end(self) -> np.ndarray:
        """The far end of the radius line along the yaw."""
        return self.centre + self.radius * np.array([math.cos(self.yaw), math.sin(self.yaw)])


def _at(times: np.ndarray, t: float) -> int:
    """Index of the last sample at or before ``t`` (the first one before them all)."""
    return max(int(np.searchsorted(times, t + _EPS, side="right")) - 1, 0)


def frame_geometry(run: MotionRun, t: float) -> FrameGeometry:
    """The geometry drawn for ``run`` at time ``t`` (module docstring)."""
    k = _at(run.state_time, t)
    m = _at(run.pose_time, t)
    q1, q2 = run.model.split(run.q[k])
    links = np.stack([arm.joint_positions(qj) for arm, qj in zip(run.model.arms, (q1, q2))])
    pose = run.pose[m]
    if np.isfinite(pose).all():
        grasp = run.model.grasp_tip_poses(pose)[:, :2]
    else:
        grasp = np.full((2, 2), np.nan)
    forces = np.zeros((2, 2))
    for j in (0, 1):
        times = run.force_time[j]
        if times.size and times[0] <= t + _EPS:
            forces[j] = run.forces[j][_at(times, t)]
    goal = run.goals[_at(run.goal_time, t)]
    return FrameGeometry(float(t), float(run.state_time[k]), float(run.pose_time[m]), links,
                         np.array(pose[:2]), float(pose[2]), float(run.model.radius), grasp,
                         forces, np.array(goal), t > run.end + _EPS)


def frame_times(runs: Sequence[MotionRun], fps: float, speed: float) -> np.ndarray:
    """t_k = t_start + k speed / fps up to the last state of the longest run."""
    start = min(run.start for run in runs)
    end = max(run.end for run in runs)
    step = speed / fps
    count = int(math.floor((end - start) / step + 1e-6)) + 1
    if count > MAX_FRAMES:
        raise BagError(f"{end - start:.3f} s at --fps {fps:g} and --speed {speed:g} would be "
                       f"{count} frames (at most {MAX_FRAMES}): raise --speed or lower --fps")
    return start + step * np.arange(count)


def frame_delays(count: int, fps: float) -> list[int]:
    """GIF frame delays [ms], whole centiseconds, adding up to ``count / fps`` s."""
    edges = [round(100.0 * k / fps) for k in range(count + 1)]
    return [10 * max(b - a, 1) for a, b in zip(edges, edges[1:])]


# --------------------------------------------------------------------------- outputs

def _is_animation(path: Path) -> bool:
    """Whether ``path`` holds a GIF (``.gif``) or an MP4 (``.mp4``) file, by its content."""
    try:
        with path.open("rb") as handle:
            head = handle.read(12)
    except OSError:
        return False
    if path.suffix.lower() == ".gif":
        return head[:6] in _GIF_MAGIC
    return path.suffix.lower() == ".mp4" and head[4:8] == b"ftyp"


def check_output(out: str | Path, force: bool) -> Path:
    """``out`` may receive the animation (:mod:`coop_bag.outputs` rules): a ``.gif`` or
    ``.mp4`` path whose directory is writable or can be made; an existing file only
    with ``force`` and only a GIF or MP4; never a link.  MP4 needs ffmpeg
    (:func:`find_ffmpeg`).  BagError naming it otherwise."""
    path = path_argument(out, "--out", "a .gif or .mp4 file")
    if path.suffix.lower() not in FORMATS:
        raise BagError(f"--out {path}: the animation is a .gif or .mp4 file, got "
                       f"{path.suffix or 'no suffix'!r}")
    if path.is_symlink():
        raise BagError(f"{path} is a link: not following or replacing it")
    if path.exists():
        if not force:
            raise BagError(f"{path} already exists (from an earlier run?): pass --force to "
                           f"replace it, or choose another output file")
        if path.is_dir() or not _is_animation(path):
            raise BagError(f"{path} exists and is not a {path.suffix.lower()[1:].upper()} file "
                           f"(an animation of this project): not replacing it, even with "
                           f"--force")
    if (path.parent / "metadata.yaml").exists():
        raise BagError(f"--out {path}: {path.parent} is a bag directory, which holds only the "
                       f"bag's own files: choose another place")
    try:
        check_writable_directory(path.parent, "--out")
    except ParameterError as exc:
        raise BagError(str(exc)) from None
    if path.suffix.lower() == ".mp4" and find_ffmpeg() is None:
        raise BagError(f"--out {path}: writing an MP4 needs ffmpeg: `pip install "
                       f"imageio-ffmpeg` into the venv or install an ffmpeg binary "
                       f"(apt-get install ffmpeg); or write a .gif")
    return path


def find_ffmpeg() -> str | None:
    """An ffmpeg executable: imageio-ffmpeg's, else one on the PATH; None without."""
    try:
        import imageio_ffmpeg  # type: ignore[import-not-found]
        exe = imageio_ffmpeg.get_ffmpeg_exe()
        if exe and os.path.exists(exe):
            return str(exe)
    except Exception:  # noqa: BLE001 - not installed, or its binary missing
        pass
    return shutil.which("ffmpeg")


def check_options(fps: float, speed: float, width: int | None, height: int | None) -> None:
    """Every number in its range (BagError naming the option)."""
    FPS.check("--fps", fps)
    SPEED.check("--speed", speed)
    if width is not None:
        PIXELS.check("--width", width)
    if height is not None:
        PIXELS.check("--height", height)


# --------------------------------------------------------------------------- drawing

def _nice(value: float) -> float:
    """The largest 1, 2 or 5 times a power of ten at most ``value`` (> 0)."""
    power = 10.0 ** math.floor(math.log10(value))
    for factor in (5.0, 2.0, 1.0):
        if factor * power <= value * (1 + 1e-12):
            return factor * power
    return power


def _limits(runs: Sequence[MotionRun], geometries: list[list[FrameGeometry]]
            ) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) corners of every point drawn, over all frames (no arrows)."""
    points = []
    for run, frames in zip(runs, geometries):
        points.extend(arm.base for arm in run.model.arms)
        for g in frames:
            points.extend(g.links.reshape(-1, 2))
            for centre, r in ((g.centre, g.radius), (g.goal[:2], g.radius)):
                points.extend([centre - r, centre + r])
    array = np.asarray(points, dtype=float)
    array = array[np.isfinite(array).all(axis=1)]
    if not array.size:
        return np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    return array.min(axis=0), array.max(axis=0)


class Animator:
    """The figure of ``runs`` (one panel each) drawn at any time: its artists are made
    once and moved by :meth:`update`; :meth:`frame` returns the RGB image.  The
    axes limits hold every frame of ``times``; the force scale maps the largest tip
    force of those frames to :data:`ARROW_FRACTION` of the larger span."""

    def __init__(self, runs: Sequence[MotionRun], times: np.ndarray, width: int,
                 height: int) -> None:
        import matplotlib
        matplotlib.use("Agg")
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.lines import Line2D
        from matplotlib.patches import Circle

        self.runs = list(runs)
        self.times = np.asarray(times, dtype=float)
        self.width, self.height = int(width), int(height)
        step = float(np.min(np.diff(self.times))) if self.times.size > 1 else 1.0
        self.decimals = max(2, math.ceil(-math.log10(step) - 1e-9)) if step > 0 else 2
        geometries = [[frame_geometry(run, t) for t in self.times] for run in self.runs]
        low, high = _limits(self.runs, geometries)
        span = float(max(high - low))
        peak = max((float(np.hypot(*g.forces.T).max()) for frames in geometries for g in frames),
                   default=0.0)
        self.force_scale = ARROW_FRACTION * span / peak if peak > 1e-9 else 0.0   # m per N
        if self.force_scale:
            for frames in geometries:
                for g in frames:
                    ends = g.tips + self.force_scale * g.forces
                    ends = ends[np.isfinite(ends).all(axis=1)]
                    if ends.size:
                        low = np.minimum(low, ends.min(axis=0))
                        high = np.maximum(high, ends.max(axis=0))
        self.figure = Figure(figsize=(self.width / DPI, self.height / DPI), dpi=DPI)
        self.canvas = FigureCanvasAgg(self.figure)
        n = len(self.runs)
        left, right, bottom, top, gap = 34, 8, 20, 58, 10      # margins [px]
        panel_width = (self.width - left - right - gap * (n - 1)) / n
        self.figure.subplots_adjust(left=left / self.width, right=1 - right / self.width,
                                    bottom=bottom / self.height, top=1 - top / self.height,
                                    wspace=gap / panel_width)
        axes = self.figure.subplots(1, n, squeeze=False)[0]
        # Equal aspect, filling each panel: grow the limits to the panel's shape.
        box = axes[0].get_position()
        ratio = (box.height * self.height) / (box.width * self.width)
        margin = 0.04 * span
        low, high = low - margin, high + margin
        centre, size = (low + high) / 2, high - low
        if size[1] / size[0] < ratio:
            size[1] = size[0] * ratio
        else:
            size[0] = size[1] / ratio
        xlim, ylim = (centre[0] - size[0] / 2, centre[0] + size[0] / 2), \
            (centre[1] - size[1] / 2, centre[1] + size[1] / 2)
        self.axes = list(axes)
        self.panels: list[dict[str, Any]] = []
        for index, (ax, run) in enumerate(zip(self.axes, self.runs)):
            ax.set_xlim(*xlim)
            ax.set_ylim(*ylim)
            ax.set_aspect("equal", adjustable="box")
            ax.tick_params(labelsize=7, length=2, pad=1)
            ax.grid(True, lw=0.5, color="0.9")      # opaque: it survives the GIF palette
            if index:
                ax.tick_params(labelleft=False)
            bases = np.array([arm.base for arm in run.model.arms])
            ax.plot(bases[:, 0], bases[:, 1], ls="none", marker="^", ms=9, color="0.3", zorder=2)
            goal = Circle((0.0, 0.0), run.model.radius, fill=False, ls="--", lw=1.0,
                          ec="tab:green", zorder=4.5)
            ax.add_patch(goal)
            goal_yaw, = ax.plot([], [], ls="--", lw=1.0, color="tab:green", zorder=4.5)
            disk = Circle((0.0, 0.0), run.model.radius, fc="0.85", ec="0.25", lw=1.2, zorder=3)
            ax.add_patch(disk)
            disk_yaw, = ax.plot([], [], lw=1.2, color="0.25", zorder=4)
            arms = [ax.plot([], [], lw=3.0, marker="o", ms=4, color=color, zorder=5,
                            solid_capstyle="round")[0]
                    for color in ("tab:blue", "tab:orange")]
            grasp, = ax.plot([], [], ls="none", marker="x", ms=6, mew=1.5, color="k", zorder=6)
            arrows = ax.quiver(np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2),
                               angles="xy", scale_units="xy",
                               scale=1.0 / self.force_scale if self.force_scale else 1.0,
                               color="tab:red", width=0.006, zorder=7)
            if self.force_scale:
                key = _nice(peak / 2)
                ax.quiverkey(arrows, 0.09, 0.95, key, f"{key:g} N (tip force on the disk)",
                             labelpos="E", coordinates="axes", fontproperties={"size": 7})
            arrows.set_visible(bool(self.force_scale))
            title = ax.set_title("", fontsize=9, pad=4)
            text = ax.text(0.5, 0.02, "", transform=ax.transAxes, ha="center", va="bottom",
                           fontsize=7)
            self.panels.append(dict(goal=goal, goal_yaw=goal_yaw, disk=disk, disk_yaw=disk_yaw,
                                    arms=arms, grasp=grasp, arrows=arrows, title=title,
                                    text=text))
        handles = [Line2D([], [], lw=3, color="tab:blue", label="arm 1"),
                   Line2D([], [], lw=3, color="tab:orange", label="arm 2"),
                   Line2D([], [], ls="none", marker="o", ms=8, mfc="0.85", mec="0.25",
                          label="disk (true radius)"),
                   Line2D([], [], ls="none", marker="x", color="k", label="grasp points"),
                   Line2D([], [], ls="--", color="tab:green", label="goal")]
        self.figure.legend(handles=handles, loc="upper center", ncol=len(handles),
                           fontsize=7, frameon=False, bbox_to_anchor=(0.5, 1.0),
                           handlelength=1.5, columnspacing=1.0)
        # Blitting: the static parts drawn once, the moving ones over a copy of them.
        self._moving = [(ax, artist) for ax, panel in zip(self.axes, self.panels)
                        for artist in (panel["goal"], panel["goal_yaw"], panel["disk"],
                                       panel["disk_yaw"], *panel["arms"], panel["grasp"],
                                       panel["arrows"], panel["title"], panel["text"])]
        for _ax, artist in self._moving:
            artist.set_animated(True)
        self.canvas.draw()
        self._background = self.canvas.copy_from_bbox(self.figure.bbox)

    def update(self, t: float) -> list[FrameGeometry]:
        """Move every artist to time ``t``; returns the geometry of each panel."""
        out = []
        for run, panel in zip(self.runs, self.panels):
            g = frame_geometry(run, t)
            out.append(g)
            for line, points in zip(panel["arms"], g.links):
                line.set_data(points[:, 0], points[:, 1])
            finite = bool(np.isfinite(g.centre).all() and math.isfinite(g.yaw))
            panel["disk"].set_visible(finite)
            if finite:
                panel["disk"].set_center(tuple(g.centre))
            end = g.yaw_end
            panel["disk_yaw"].set_data([g.centre[0], end[0]], [g.centre[1], end[1]])
            panel["grasp"].set_data(g.grasp_points[:, 0], g.grasp_points[:, 1])
            panel["goal"].set_center(tuple(g.goal[:2]))
            goal_end = g.goal[:2] + g.radius * np.array([math.cos(g.goal[2]), math.sin(g.goal[2])])
            panel["goal_yaw"].set_data([g.goal[0], goal_end[0]], [g.goal[1], goal_end[1]])
            forces = np.where(np.isfinite(g.forces), g.forces, 0.0)
            tips = np.where(np.isfinite(g.tips), g.tips, 0.0)
            panel["arrows"].set_offsets(tips)
            panel["arrows"].set_UVC(forces[:, 0], forces[:, 1])
            state = f"t = {t:.{self.decimals}f} s"
            if g.ended:
                state += f" (run ended at {run.end:.{self.decimals}f} s)"
            panel["title"].set_text(f"{run.name}\n{state}")
            norms = np.hypot(g.forces[:, 0], g.forces[:, 1])
            panel["text"].set_text(
                f"tip force |f1| = {norms[0]:.1f} N, |f2| = {norms[1]:.1f} N"
                if run.has_forces else "no tip wrenches recorded")
        return out

    def frame(self, t: float) -> np.ndarray:
        """The RGB image (height, width, 3) at time ``t``."""
        self.update(t)
        self.canvas.restore_region(self._background)
        for ax, artist in self._moving:
            ax.draw_artist(artist)
        return np.asarray(self.canvas.buffer_rgba())[:, :, :3].copy()

    def close(self) -> None:
        self.figure.clear()


def _frames(animator: Animator, times: np.ndarray, progress: bool | None,
            label: str) -> Iterable[np.ndarray]:
    show = sys.stderr.isatty() if progress is None else bool(progress)
    bar = None
    if show:
        from tqdm import tqdm
        bar = tqdm(total=len(times), desc=label, unit="frame", file=sys.stderr, leave=True)
    try:
        for t in times:
            yield animator.frame(float(t))
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()


def _write_gif(frames: Iterable[np.ndarray], path: Path, delays: list[int]) -> None:
    from PIL import Image
    images = [Image.fromarray(rgb).quantize(colors=255, method=Image.Quantize.FASTOCTREE,
                                            dither=Image.Dither.NONE) for rgb in frames]
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:],
                   duration=delays, loop=0)


def _write_mp4(frames: Iterable[np.ndarray], path: Path, fps: float, size: tuple[int, int],
               ffmpeg: str) -> None:
    width, height = size
    command = [ffmpeg, "-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo",
               "-pix_fmt", "rgb24", "-s", f"{width}x{height}", "-r", f"{fps:g}", "-i", "-",
               "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-c:v", "libx264", "-pix_fmt", "yuv420p",
               "-movflags", "+faststart", "-f", "mp4", str(path)]
    process = subprocess.Popen(command, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert process.stdin is not None
        for rgb in frames:
            process.stdin.write(rgb.tobytes())
        process.stdin.close()
    except BrokenPipeError:
        pass
    finally:
        error = process.stderr.read().decode(errors="replace") if process.stderr else ""
        code = process.wait()
    if code != 0:
        first = error.strip().splitlines()[0] if error.strip() else f"exit status {code}"
        raise BagError(f"{path}: ffmpeg failed ({first})")


@dataclass
class AnimationResult:
    """What :func:`animate` wrote."""

    path: Path
    frames: int
    width: int
    height: int
    fps: float
    speed: float
    start: float
    end: float
    runs: list[MotionRun] = field(default_factory=list)

    def summary(self) -> str:
        names = " | ".join(run.name for run in self.runs)
        return (f"wrote {self.path}: {names}, {self.frames} frames, {self.width}x{self.height} "
                f"px, {self.fps:g} fps, {self.end - self.start:.2f} s simulated at speed "
                f"{self.speed:g}")


def animate(bags: Sequence[str | Path], out: str | Path, *, fps: float = DEFAULT_FPS,
            speed: float = DEFAULT_SPEED, width: int | None = None, height: int | None = None,
            force: bool = False, progress: bool | None = None,
            warn: Callable[[str], None] | None = None) -> AnimationResult:
    """Draw the motion of one or two ``bags`` into ``out`` (.gif or .mp4).

    Everything is checked before anything is written (BagError): the options, the
    number of bags, ``out`` (:func:`check_output`; replaced only with ``force``), every
    bag (missing, foreign or truncated) and the frame count.  ``width`` defaults to
    450 px for one bag and 800 px for two, ``height`` to 450 px; ``progress``: a tqdm
    bar (default: when stderr is a terminal); ``warn`` gets :func:`model_warning`."""
    check_options(fps, speed, width, height)
    bags = list(bags)
    if not 1 <= len(bags) <= MAX_BAGS:
        raise BagError(f"animate takes one bag, or two to compare side by side; got {len(bags)}")
    path = check_output(out, force)
    ffmpeg = find_ffmpeg() if path.suffix.lower() == ".mp4" else None
    opened = [open_bag(b) for b in bags]
    names = run_names([run_info(bag).name for bag in opened], [bag.path for bag in opened])
    runs = [read_motion(bag, name) for bag, name in zip(opened, names)]
    times = frame_times(runs, fps, speed)
    width = DEFAULT_WIDTHS[len(runs)] if width is None else int(width)
    height = DEFAULT_HEIGHT if height is None else int(height)
    if len(times) * width * height > MAX_PIXELS:
        raise BagError(f"{len(times)} frames of {width}x{height} px are too many to hold (at "
                       f"most {MAX_PIXELS:.2g} pixels in all): lower --width/--height or "
                       f"--fps, or raise --speed")
    warning = model_warning(runs)
    if warning and warn is not None:
        warn(warning)
    animator = Animator(runs, times, width, height)
    staging = path.parent / f".{path.name}.writing-{os.getpid()}{path.suffix}"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        frames = _frames(animator, times, progress, path.name)
        if ffmpeg is not None:
            _write_mp4(frames, staging, fps, (width, height), ffmpeg)
        else:
            _write_gif(frames, staging, frame_delays(len(times), fps))
        os.replace(staging, path)
    except OSError as exc:
        raise BagError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        animator.close()
        if staging.exists():
            staging.unlink()
    return AnimationResult(path, len(times), width, height, fps, speed, float(times[0]),
                           float(times[-1]), runs)
