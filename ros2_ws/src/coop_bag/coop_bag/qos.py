"""QoS profiles as rosbag2 (metadata version 9) writes them, and back to rclpy."""
from __future__ import annotations

from typing import Any, Iterable

import yaml
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile,
                       ReliabilityPolicy)

__all__ = ["qos_to_dict", "qos_from_dict", "dump_qos_list", "recording_qos", "playback_qos",
           "INFINITE_NS"]

#: rmw's "infinite" duration, as rosbag2 stores it: sec 9223372036, nsec 854775807.
INFINITE_NS = 9223372036854775807


def _duration(value: Any) -> dict[str, int]:
    ns = int(getattr(value, "nanoseconds", value or 0))
    if ns <= 0 or ns >= INFINITE_NS:
        ns = INFINITE_NS
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_to_dict(profile: QoSProfile) -> dict[str, Any]:
    """One QoS profile in rosbag2's v9 layout (``offered_qos_profiles`` entry)."""
    return {
        "history": profile.history.name.lower(),
        "depth": int(profile.depth),
        "reliability": profile.reliability.name.lower(),
        "durability": profile.durability.name.lower(),
        "deadline": _duration(profile.deadline),
        "lifespan": _duration(profile.lifespan),
        "liveliness": profile.liveliness.name.lower(),
        "liveliness_lease_duration": _duration(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


def _policy(enum: type, value: Any, default: Any) -> Any:
    try:
        return enum[str(value).upper()] if not isinstance(value, int) else enum(value)
    except (KeyError, ValueError):
        return default


def qos_from_dict(entry: dict[str, Any], depth: int | None = None) -> QoSProfile:
    """An rclpy profile from a stored entry (unknown policies -> reliable/volatile)."""
    reliability = _policy(ReliabilityPolicy, entry.get("reliability"), ReliabilityPolicy.RELIABLE)
    if reliability not in (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT):
        reliability = ReliabilityPolicy.RELIABLE
    durability = _policy(DurabilityPolicy, entry.get("durability"), DurabilityPolicy.VOLATILE)
    if durability not in (DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL):
        durability = DurabilityPolicy.VOLATILE
    stored_depth = int(entry.get("depth") or 0)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST,
                      depth=depth if depth is not None else max(stored_depth, 1),
                      reliability=reliability, durability=durability)


def dump_qos_list(profiles: Iterable[dict[str, Any]]) -> str:
    """The YAML text rosbag2 puts into the MCAP channel's ``offered_qos_profiles``."""
    return yaml.safe_dump(list(profiles), default_flow_style=False, sort_keys=False).strip()


def recording_qos(reliable: bool, transient_local: bool, depth: int) -> QoSProfile:
    """Subscription profile that matches the publishers (rosbag2's adaptation rule)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE)


def playback_qos(profiles: list[dict[str, Any]], depth: int = 1000) -> QoSProfile:
    """Publisher profile for replay: the recorded publisher's reliability and durability;
    a latched (transient local) topic keeps its own depth so late joiners get the same."""
    if not profiles:
        return recording_qos(True, False, depth)
    first = qos_from_dict(profiles[0])
    latched = first.durability == DurabilityPolicy.TRANSIENT_LOCAL
    reliable = all(qos_from_dict(p).reliability == ReliabilityPolicy.RELIABLE for p in profiles)
    return recording_qos(reliable, latched, max(first.depth, 1) if latched else depth)


