"""Time series of one run, as plain arrays: what the analysis needs from a bag.

:func:`series_from_bag` decodes only the four topics the analysis uses, with the fast
CDR decoders; the lead's in-memory runs build a :class:`RunSeries` directly.  Times are
seconds relative to ``t0`` (the first joint reference's header stamp: the start of the
plan), computed from integer nanoseconds so that wall-clock stamps lose no precision.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from coop_model import cdr
from .errors import BagError
from .reader import BagFile, open_bag

__all__ = ["RunSeries", "series_from_bag", "merge_plans", "ANALYSIS_TOPICS"]

ANALYSIS_TOPICS = {"reference": "/joint_reference", "pose": "/object/pose",
                   "arm2": "/arm2/tip_wrench", "internal": "/object/internal_wrench"}


@dataclass
class RunSeries:
    """One run.  Shapes: reference (K,) and (K, 6) in JOINT_NAMES order; pose (N,) and
    (N, 3) = (x, y, yaw); arm2 (M,) and (M, 2) = (fx, fy); internal (L,) and (L, 3) =
    (fx, fy, mz).  SI units, times in seconds since the plan's start."""

    law: str
    reference_time: np.ndarray
    reference_positions: np.ndarray
    pose_time: np.ndarray
    pose: np.ndarray
    arm2_time: np.ndarray
    arm2_force: np.ndarray
    internal_time: np.ndarray
    internal_wrench: np.ndarray
    reference_velocities: np.ndarray | None = None
    reference_accelerations: np.ndarray | None = None
    t0_ns: int = 0
    source: str = ""
    joint_names: tuple[str, ...] = field(default_factory=tuple)


def merge_plans(plans: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One reference from successive plans (stamp ns, times ns (K,), q, qd, qdd): a later
    plan replaces an earlier one from its own stamp on.  Returns absolute times (ns)."""
    plans = sorted(plans, key=lambda p: p[0])
    parts = []
    for i, (stamp, times, q, qd, qdd) in enumerate(plans):
        absolute = stamp + times
        if i + 1 < len(plans):
            keep = absolute < plans[i + 1][0]
            absolute, q, qd, qdd = absolute[keep], q[keep], qd[keep], qdd[keep]
        parts.append((absolute, q, qd, qdd))
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(4))  # type: ignore[return-value]


def _reorder(names: list[str], joint_names: tuple[str, ...], source: str) -> np.ndarray | None:
    if not names or list(names) == list(joint_names):
        return None
    try:
        return np.array([names.index(n) for n in joint_names])
    except ValueError:
        raise BagError(f"{source}: joint_reference joints {names} lack some of {list(joint_names)}") from None


def series_from_bag(path: str | Path | BagFile, law: str | None = None) -> RunSeries:
    """Read the analysis series of one bag (directory or .mcap)."""
    from coop_model import JOINT_NAMES

    bag = path if isinstance(path, BagFile) else open_bag(path)
    source = str(bag.mcap_path)
    ids = bag.channel_ids(ANALYSIS_TOPICS.values())
    by_topic = {topic: cid for cid, topic in ids.items()}
    for key in ("reference", "pose"):
        if ANALYSIS_TOPICS[key] not in by_topic:
            raise BagError(f"{source}: no {ANALYSIS_TOPICS[key]} topic; cannot analyse this run")
    expected = {"/joint_reference": "trajectory_msgs/msg/JointTrajectory",
                "/object/pose": "geometry_msgs/msg/PoseStamped",
                "/arm2/tip_wrench": "geometry_msgs/msg/WrenchStamped",
                "/object/internal_wrench": "geometry_msgs/msg/WrenchStamped"}
    for topic, cid in by_topic.items():
        channel = bag.channels[cid]
        type_name = bag.schemas[channel.schema_id].name if channel.schema_id in bag.schemas else ""
        if type_name != expected[topic] or channel.message_encoding != "cdr":
            raise BagError(f"{source}: {topic} has type {type_name!r} / encoding "
                           f"{channel.message_encoding!r}, expected {expected[topic]} / cdr")
    cid_ref, cid_pose = by_topic["/joint_reference"], by_topic["/object/pose"]
    cid_arm2, cid_int = by_topic.get("/arm2/tip_wrench"), by_topic.get("/object/internal_wrench")
    plans = []
    pose_t, pose_v, arm2_t, arm2_v, int_t, int_v = [], [], [], [], [], []
    pose_dec, wrench_dec = cdr.pose_stamped, cdr.wrench_stamped
    try:
        for cid, _log, _pub, data in bag.raw_messages(ANALYSIS_TOPICS.values()):
            if cid == cid_pose:
                stamp, v = pose_dec(data)
                pose_t.append(stamp)
                pose_v.append(v)
            elif cid == cid_arm2:
                stamp, v = wrench_dec(data)
                arm2_t.append(stamp)
                arm2_v.append(v)
            elif cid == cid_int:
                stamp, v = wrench_dec(data)
                int_t.append(stamp)
                int_v.append(v)
            elif cid == cid_ref:
                stamp, names, times, q, qd, qdd = cdr.joint_trajectory(data)
                order = _reorder(names, JOINT_NAMES, source)
                if order is not None:
                    q, qd, qdd = q[:, order], qd[:, order], qdd[:, order]
                plans.append((stamp, times, q, qd, qdd))
    except (IndexError, ValueError, UnicodeDecodeError, struct.error) as exc:
        raise BagError(f"{source}: malformed CDR message ({exc})") from None
    if not plans or not plans[0][1].size:
        raise BagError(f"{source}: /joint_reference holds no trajectory points")
    if not pose_t:
        raise BagError(f"{source}: /object/pose holds no messages")
    t0 = min(p[0] for p in plans)
    ref_abs, q, qd, qdd = merge_plans(plans)

    def rel(stamps: list[int] | np.ndarray) -> np.ndarray:
        return (np.asarray(stamps, dtype=np.int64) - t0) * 1e-9

    pose_arr = np.asarray(pose_v, dtype=float).reshape(-1, 7)
    qx, qy, qz, qw = pose_arr[:, 3], pose_arr[:, 4], pose_arr[:, 5], pose_arr[:, 6]
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    arm2 = np.asarray(arm2_v, dtype=float).reshape(-1, 6)
    internal = np.asarray(int_v, dtype=float).reshape(-1, 6)
    return RunSeries(
        law=law or bag.law,
        reference_time=rel(ref_abs), reference_positions=q,
        pose_time=rel(pose_t), pose=np.column_stack([pose_arr[:, 0], pose_arr[:, 1], yaw]),
        arm2_time=rel(arm2_t), arm2_force=arm2[:, :2],
        internal_time=rel(int_t), internal_wrench=internal[:, [0, 1, 5]],
        reference_velocities=qd, reference_accelerations=qdd, t0_ns=int(t0), source=source,
        joint_names=tuple(JOINT_NAMES))     # the columns were put in this order above
