"""``metadata.yaml`` of a rosbag2 bag directory (version 9, as rosbag2 Jazzy writes it)."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from .checks import SECONDS, SWITCH_TIME
from .errors import BagError

__all__ = ["TopicRecord", "build_metadata", "write_metadata", "read_metadata", "METADATA_FILE",
           "LAW_KEY", "DURATION_KEY", "SWITCHES_KEY", "RECOVERED_KEY", "LOSSES_KEY", "LOSSES_RECORD",
           "ROS_DISTRO",
           "run_custom_data", "parse_run_data", "Switches"]

METADATA_FILE = "metadata.yaml"
#: custom_data key holding the control law of a run (``coop_bag record --law``).
LAW_KEY = "coop.control_law"
#: custom_data key: the simulated seconds the run was asked for (``"2.0"``).
DURATION_KEY = "coop.duration"
#: custom_data key: the law switches, JSON ``[[time_s, law], ...]`` (times ascending).
SWITCHES_KEY = "coop.switches"
#: custom_data key set to ``"true"`` by ``coop_bag recover``: the run may be incomplete.
RECOVERED_KEY = "coop.recovered"
#: custom data key: one line saying what the recording missed (coop_bag.losses)
LOSSES_KEY = "coop.lost_messages"
#: MCAP metadata record written at close: per topic, what it missed
LOSSES_RECORD = "coop_bag.losses"
ROS_DISTRO = "jazzy"

#: (simulated time [s], law switched to), ascending in time
Switches = tuple[tuple[float, str], ...]


def run_custom_data(duration: float | None = None,
                    switches: Sequence[tuple[float, str]] = ()) -> dict[str, str]:
    """The custom_data entries describing a run (what :func:`parse_run_data` reads)."""
    data = {} if duration is None else {DURATION_KEY: repr(float(duration))}
    if switches:
        data[SWITCHES_KEY] = json.dumps([[float(t), str(law)] for t, law in switches])
    return data


def _switches(text: str) -> Switches:
    try:
        value = json.loads(text)
    except ValueError:
        value = None
    shape = "a JSON list of [time_s, law] pairs, e.g. [[1.0, \"object_space\"]]"
    if not isinstance(value, list) or not all(isinstance(p, list) and len(p) == 2 for p in value):
        raise BagError(f"custom_data {SWITCHES_KEY} must be {shape}, got {text!r}")
    switches = []
    for time_s, law in value:
        SWITCH_TIME.check(f"custom_data {SWITCHES_KEY} switch time", time_s)
        if not isinstance(law, str) or not law.strip():
            raise BagError(f"custom_data {SWITCHES_KEY} law must be a non-empty string, got {law!r}")
        if switches and time_s <= switches[-1][0]:
            raise BagError(f"custom_data {SWITCHES_KEY} times must ascend, got {text!r}")
        switches.append((float(time_s), law))
    return tuple(switches)


def parse_run_data(custom: Mapping[str, str]) -> tuple[float | None, Switches]:
    """(requested duration or None, switches) from custom_data; BagError naming the key
    and its allowed range when either is malformed or a switch lies after the end."""
    duration = None
    if DURATION_KEY in custom:
        text = custom[DURATION_KEY]
        try:
            duration = float(text)
        except (TypeError, ValueError):
            duration = text  # type: ignore[assignment]
        SECONDS.check(f"custom_data {DURATION_KEY}", duration)
    switches = _switches(custom[SWITCHES_KEY]) if SWITCHES_KEY in custom else ()
    if duration is not None and switches and switches[-1][0] > duration:
        raise BagError(f"custom_data {SWITCHES_KEY}: a switch at {switches[-1][0]} s lies after "
                       f"the end of the run ({DURATION_KEY} {duration} s); allowed: [0, {duration}]")
    return duration, switches


@dataclass
class TopicRecord:
    """What the bag knows about one topic."""

    name: str
    type_name: str
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_hash: str = ""
    message_count: int = 0


def build_metadata(files: list[tuple[str, int, int, int]], topics: list[TopicRecord],
                   custom_data: dict[str, str] | None) -> dict[str, Any]:
    """The metadata document.  ``files``: (relative path, start ns, end ns, count)."""
    starts = [f[1] for f in files if f[3]]
    ends = [f[2] for f in files if f[3]]
    start = min(starts) if starts else 0
    duration = (max(ends) - start) if ends else 0
    return {"rosbag2_bagfile_information": {
        "version": 9,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": int(duration)},
        "starting_time": {"nanoseconds_since_epoch": int(start)},
        "message_count": int(sum(f[3] for f in files)),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type_name,
                                "serialization_format": "cdr",
                                "offered_qos_profiles": t.offered_qos_profiles,
                                "type_description_hash": t.type_hash},
             "message_count": int(t.message_count)} for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f[0] for f in files],
        "files": [{"path": f[0], "starting_time": {"nanoseconds_since_epoch": int(f[1] if f[3] else 0)},
                   "duration": {"nanoseconds": int(f[2] - f[1] if f[3] else 0)},
                   "message_count": int(f[3])} for f in files],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ROS_DISTRO,
    }}


def dump_metadata(document: dict[str, Any]) -> str:
    """YAML text of a metadata document."""
    return yaml.safe_dump(document, default_flow_style=False, sort_keys=False)


def write_metadata(directory: Path, document: dict[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically into ``directory``."""
    path = Path(directory) / METADATA_FILE
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(dump_metadata(document), encoding="utf-8")
    tmp.replace(path)
    return path


def read_metadata(directory: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a bag directory."""
    path = Path(directory) / METADATA_FILE
    try:
        document = yaml.safe_load(path.read_text(encoding="utf-8"))
        info = document["rosbag2_bagfile_information"]
    except FileNotFoundError:
        raise BagError(f"{path}: no such file") from None
    except (yaml.YAMLError, TypeError, KeyError, UnicodeDecodeError) as exc:
        raise BagError(f"{path}: not a rosbag2 metadata file ({exc.__class__.__name__})") from None
    if not isinstance(info, dict):
        raise BagError(f"{path}: not a rosbag2 metadata file")
    return info
