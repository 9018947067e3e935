"""Synthetic runs with known answers, written as real bags (tests and the benchmark).

The joint reference moves from the nominal initial configuration with a quintic
timing law over ``motion`` seconds, then holds.  The measured object pose is the
nominal desired pose minus a known error e(t) (a ramp reaching ``error`` at
``settle``, constant afterwards); arm 2's force and the internal wrench settle the same
way, and arm 2's force has one spike of norm ``peak`` at ``peak_time``.  So the steady
state over the last 0.2 s is exactly ``error``, ``internal`` and ``arm2``, and the peak
is ``peak`` (when larger than |arm2|).  With ``full_graph`` the bag also holds the other
topics of the graph at their rates (joint states, commands, twist, arm 1's wrench,
controller error and clock at 1 kHz, markers at 30 Hz, diagnostics at 10 Hz with a
``coop_sim`` status: ``missed_commands`` and ``saturation_steps`` 0 unless
``diagnostics`` says otherwise).

Runs off the happy path: ``nan_after`` makes the joint states, object pose and
wrenches NaN from that time on (a diverged run, with ``diagnostics`` holding
``("diverged", "true")``); ``custom_data`` adds the run's custom data (e.g.
``coop.duration``, ``coop.switches``) to the law.

Any other :class:`RunSeries` (a closed-loop run's, say) can be written the same way,
its parameter file attached (``parameters_yaml``): a bag of a recorded run.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .analysis import desired_object_pose, nominal_model
from .metadata import LAW_KEY
from .qos import qos_to_dict, recording_qos
from .series import RunSeries
from .writer import DEFAULT_CHUNK_SIZE, BagWriter

__all__ = ["SyntheticRun", "synthetic_series", "write_synthetic_bag"]


@dataclass(frozen=True)
class SyntheticRun:
    """Parameters of a synthetic run (SI units)."""

    law: str = "joint_space"
    duration: float = 2.0
    period: float = 0.001
    motion: float = 0.5
    settle: float = 1.0
    error: tuple[float, float, float] = (0.002, -0.001, 0.004)
    internal: tuple[float, float, float] = (12.0, -3.0, 0.5)
    arm2: tuple[float, float] = (4.0, 6.0)
    peak: float = 25.0
    peak_time: float = 0.25
    joint_motion: tuple[float, ...] = (-0.3, 0.2, 0.1, 0.25, -0.2, -0.05)
    t0_ns: int = 0
    nan_after: float | None = None
    diagnostics: tuple[tuple[str, str], ...] = ()
    controller_diagnostics: tuple[tuple[str, str], ...] = ()
    custom_data: tuple[tuple[str, str], ...] = ()


def _ramp(t: np.ndarray, settle: float) -> np.ndarray:
    return np.clip(t / settle, 0.0, 1.0)


def synthetic_series(run: SyntheticRun = SyntheticRun(), model: Any | None = None) -> RunSeries:
    """The in-memory truth of a synthetic run."""
    from coop_model import JOINT_NAMES
    from coop_model.parameters import CaseStudyParameters

    model = nominal_model() if model is None else model
    params = CaseStudyParameters.defaults()
    q0 = np.asarray(params.initial_joint_positions, dtype=float)
    steps = int(round(run.duration / run.period))
    t = np.arange(steps + 1) * run.period
    tau = np.clip(t / run.motion, 0.0, 1.0)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    sd = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / run.motion * (t <= run.motion)
    sdd = (60 * tau - 180 * tau**2 + 120 * tau**3) / run.motion**2 * (t <= run.motion)
    dq = np.asarray(run.joint_motion)
    q_d = q0 + s[:, None] * dq
    desired = desired_object_pose(q_d, model)
    ramp = _ramp(t, run.settle)[:, None]
    pose = desired - ramp * np.asarray(run.error)
    force = ramp * np.asarray(run.arm2)
    spike = int(round(run.peak_time / run.period))
    direction = np.array([0.6, 0.8])
    if spike < len(force):
        force[spike] = run.peak * direction
    internal = ramp * np.asarray(run.internal)
    if run.nan_after is not None:
        diverged = t >= run.nan_after
        pose[diverged] = force[diverged] = internal[diverged] = np.nan
    return RunSeries(law=run.law, reference_time=t, reference_positions=q_d, pose_time=t.copy(),
                     pose=pose, arm2_time=t.copy(), arm2_force=force, internal_time=t.copy(),
                     internal_wrench=internal, reference_velocities=sd[:, None] * dq,
                     reference_accelerations=sdd[:, None] * dq, t0_ns=run.t0_ns,
                     source="synthetic", joint_names=tuple(JOINT_NAMES))


class _Trimmer:
    """rclpy's ``serialize_message`` can return a few bytes past the end of the CDR data
    (its size estimate pads empty float64 sequences); DDS payloads do not.  Strict readers
    (rosbags) reject the surplus, so bags written here drop it: the exact length is found
    once per topic (shapes are constant per topic) by letting rosbags parse prefixes."""

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_typestore
        self._store = get_typestore(Stores.ROS2_JAZZY)
        self._surplus: dict[int, int] = {}

    def __call__(self, channel: int, type_name: str, raw: bytes) -> bytes:
        surplus = self._surplus.get(channel)
        if surplus is None:
            surplus = 0
            for cut in range(0, 64, 4):
                try:
                    self._store.deserialize_cdr(raw[:len(raw) - cut] if cut else raw, type_name)
                except Exception:  # noqa: BLE001 - not this length
                    continue
                surplus = cut
                break
            self._surplus[channel] = surplus
        return raw[:len(raw) - surplus] if surplus else raw


def _stamp(msg: Any, ns: int) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(ns), 1_000_000_000)
    msg.header.frame_id = "world"


def write_synthetic_bag(path: str | Path, run: SyntheticRun = SyntheticRun(), *,
                        full_graph: bool = False, model: Any | None = None,
                        compression: str = "zstd", chunk_size: int = DEFAULT_CHUNK_SIZE,
                        series: RunSeries | None = None, parameters_yaml: str | None = None
                        ) -> RunSeries:
    """Write the synthetic run as a bag at ``path``; returns its in-memory series.

    ``series`` replaces the synthetic series of ``run`` (its four analysis topics share
    the pose times; the law is ``series.law``; ``run`` still gives the custom data and
    the other topics of ``full_graph``); ``parameters_yaml`` is attached as the run's
    parameter file."""
    from builtin_interfaces.msg import Duration
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import Point, PoseStamped, TwistStamped, Vector3Stamped, WrenchStamped
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    from visualization_msgs.msg import Marker, MarkerArray

    series = synthetic_series(run, model) if series is None else series
    bag = BagWriter(path, custom_data={LAW_KEY: series.law, **dict(run.custom_data)},
                    compression=compression, chunk_size=chunk_size, chunk_interval=None,
                    parameters_yaml=parameters_yaml)
    volatile = [qos_to_dict(recording_qos(True, False, 10))]
    latched = [qos_to_dict(recording_qos(True, True, 1))]
    ch = {name: bag.add_topic(name, type_name, latched if name == "/joint_reference" else volatile)
          for name, type_name in [
              ("/joint_reference", "trajectory_msgs/msg/JointTrajectory"),
              ("/object/pose", "geometry_msgs/msg/PoseStamped"),
              ("/arm2/tip_wrench", "geometry_msgs/msg/WrenchStamped"),
              ("/object/internal_wrench", "geometry_msgs/msg/WrenchStamped")]}
    if full_graph:
        for name, type_name in [("/joint_states", "sensor_msgs/msg/JointState"),
                                ("/effort_commands", "sensor_msgs/msg/JointState"),
                                ("/object/twist", "geometry_msgs/msg/TwistStamped"),
                                ("/arm1/tip_wrench", "geometry_msgs/msg/WrenchStamped"),
                                ("/controller/object_space_error", "geometry_msgs/msg/Vector3Stamped"),
                                ("/clock", "rosgraph_msgs/msg/Clock"),
                                ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
                                ("/scene/markers", "visualization_msgs/msg/MarkerArray")]:
            ch[name] = bag.add_topic(name, type_name, volatile)
    trim = _Trimmer()
    types = {name: type_name for name, type_name in bag.topic_types().items()}
    cdr_of = {cid: name for name, cid in ch.items()}

    def write(cid: int, msg: Any, ns: int) -> None:
        bag.write(cid, trim(cid, types[cdr_of[cid]], serialize_message(msg)), ns)

    statuses = {"coop_sim": {"missed_commands": "0", "saturation_steps": "0", **dict(run.diagnostics)},
                "coop_controller": {"loop_ms": "1.0", **dict(run.controller_diagnostics)}}
    t0 = series.t0_ns
    times = t0 + np.round(series.pose_time * 1e9).astype(np.int64)
    traj = JointTrajectory()
    _stamp(traj, t0)
    traj.joint_names = list(series.joint_names)
    for k, tk in enumerate(series.reference_time):
        point = JointTrajectoryPoint()
        point.positions = series.reference_positions[k].tolist()
        point.velocities = series.reference_velocities[k].tolist()
        point.accelerations = series.reference_accelerations[k].tolist()
        point.effort = [0.0] * len(point.positions)  # no empty sequence: see _Trimmer
        sec, nsec = divmod(int(round(tk * 1e9)), 1_000_000_000)
        point.time_from_start = Duration(sec=sec, nanosec=nsec)
        traj.points.append(point)
    write(ch["/joint_reference"], traj, t0)
    pose, wrench = PoseStamped(), WrenchStamped()
    names = list(series.joint_names)
    for k, ns in enumerate(times):
        ns = int(ns)
        x, y, yaw = series.pose[k]
        _stamp(pose, ns)
        pose.pose.position.x, pose.pose.position.y = float(x), float(y)
        pose.pose.orientation.z, pose.pose.orientation.w = float(np.sin(yaw / 2)), float(np.cos(yaw / 2))
        write(ch["/object/pose"], pose, ns)
        _stamp(wrench, ns)
        wrench.wrench.force.x, wrench.wrench.force.y = map(float, series.arm2_force[k])
        write(ch["/arm2/tip_wrench"], wrench, ns)
        fx, fy, mz = map(float, series.internal_wrench[k])
        wrench.wrench.force.x, wrench.wrench.force.y, wrench.wrench.torque.z = fx, fy, mz
        write(ch["/object/internal_wrench"], wrench, ns)
        wrench.wrench.torque.z = 0.0
        if not full_graph:
            continue
        q = series.reference_positions[k].tolist()
        if run.nan_after is not None and series.pose_time[k] >= run.nan_after:
            q = [float("nan")] * len(q)
        state = JointState(name=names, position=q, velocity=[0.0] * 6, effort=[1.0] * 6)
        _stamp(state, ns)
        write(ch["/joint_states"], state, ns)
        command = JointState(name=names, effort=[1.0] * 6)
        _stamp(command, ns)
        write(ch["/effort_commands"], command, ns)
        twist = TwistStamped()
        _stamp(twist, ns)
        write(ch["/object/twist"], twist, ns)
        write(ch["/arm1/tip_wrench"], wrench, ns)
        err = Vector3Stamped()
        _stamp(err, ns)
        err.vector.x, err.vector.y, err.vector.z = map(float, run.error)
        write(ch["/controller/object_space_error"], err, ns)
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = divmod(ns, 1_000_000_000)
        write(ch["/clock"], clock, ns)
        if k % 100 == 0:
            diag = DiagnosticArray()
            _stamp(diag, ns)
            diag.status = [DiagnosticStatus(name=name, message="ok", hardware_id="synthetic",
                                            values=[KeyValue(key=key, value=value)
                                                    for key, value in values.items()])
                           for name, values in statuses.items()]
            write(ch["/diagnostics"], diag, ns)
        if k % 33 == 0:
            markers = MarkerArray()
            for m in range(6):
                marker = Marker(ns="coop", id=m, type=Marker.LINE_STRIP if m < 2 else Marker.ARROW)
                _stamp(marker, ns)
                marker.scale.x = 0.02
                marker.color.a = 1.0
                marker.points = [Point(x=0.1 * i, y=0.2 * i) for i in range(4 if m < 2 else 2)]
                markers.markers.append(marker)
            write(ch["/scene/markers"], markers, ns)
    bag.close()
    return series
