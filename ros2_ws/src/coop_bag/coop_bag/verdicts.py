"""The verdict on a recorded run (:mod:`coop_model.verdict`), from its bag alone.

The facts of a run (:class:`~coop_model.verdict.RunFacts`):

- ``requested_duration``: custom data ``coop.duration``; without it the simulated
  time itself (so completeness is not judged, which the notes say).
- ``simulated_s``: the simulator's own ``simulated_time`` on its last ``coop_sim``
  status (in real time the stamps are the wall clock, and a late tick pauses the
  plant); without one, the last ``/joint_states`` stamp (lock-step: simulation time,
  from 0), or the last ``/object/pose`` stamp when the bag holds no joint states.
- ``missed_commands``, ``saturation_steps``, ``diverged``: the last ``coop_sim``
  status on ``/diagnostics`` (no ``diverged`` key: false); without such a status
  they are 0 / false and the notes say so.
- ``finite``: every joint state (positions, velocities, efforts), object pose and
  wrench holds finite numbers only.
- ``steady_object_error``: the analysis's steady-state mean.
"""
from __future__ import annotations

import struct
from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np

from coop_model import cdr
from coop_model.verdict import RunFacts, Verdict, VerdictThresholds, judge

from .checks import COUNT
from .errors import BagError
from .metadata import DURATION_KEY, RECOVERED_KEY
from .reader import BagFile
from .runinfo import RunInfo
from .schemas import message_class
from .topics import GRAPH_TOPICS, absolute_topic

__all__ = ["StateScan", "scan_states", "run_facts", "verdict_entry", "verdict_of", "SIM_STATUS"]

#: the simulator's status name on /diagnostics
SIM_STATUS = "coop_sim"
CONTROLLER_STATUS = "coop_controller"
_WRENCHES = ("/arm1/tip_wrench", "/arm2/tip_wrench", "/object/internal_wrench")
_TOPICS = ("/joint_states", "/object/pose", "/diagnostics") + _WRENCHES
_TYPES = {t.name: t.type_name for t in GRAPH_TOPICS}


@dataclass(frozen=True)
class StateScan:
    """What the state topics of a bag say: last stamps (ns, None without messages),
    whether every value was finite, the last simulator status (None without one)."""

    last_state_ns: int | None
    last_pose_ns: int | None
    finite: bool
    status: dict[str, str] | None
    #: the controller's report that its reference is on another clock than the states
    #: (its diagnostics' ``reference_clock``), or None
    reference_clock: str | None = None


def _channels(bag: BagFile) -> dict[int, str]:
    source = bag.mcap_path
    ids = {cid: absolute_topic(topic) for cid, topic in bag.channel_ids(_TOPICS).items()}
    for cid, topic in ids.items():
        channel = bag.channels[cid]
        schema = bag.schemas.get(channel.schema_id)
        type_name = schema.name if schema is not None else ""
        if type_name != _TYPES[topic] or channel.message_encoding != "cdr":
            raise BagError(f"{source}: {topic} has type {type_name!r} / encoding "
                           f"{channel.message_encoding!r}, expected {_TYPES[topic]} / cdr")
    return ids


def _statuses(data: bytes, source: object) -> dict[str, dict[str, str]]:
    """{status name: its values} of one /diagnostics message."""
    from rclpy.serialization import deserialize_message
    try:
        message = deserialize_message(data, message_class(_TYPES["/diagnostics"]))
    except Exception as exc:  # noqa: BLE001 - rclpy raises assorted errors on bad CDR
        raise BagError(f"{source}: malformed CDR message on /diagnostics ({exc})") from None
    return {status.name: {kv.key: kv.value for kv in status.values} for status in message.status}


def scan_states(bag: BagFile) -> StateScan:
    """One pass over the joint states, poses, wrenches and diagnostics of ``bag``."""
    source = bag.mcap_path
    ids = _channels(bag)
    last_state = last_pose = None
    finite = True
    status: dict[str, str] | None = None
    status_time = -1
    reference_clock = None
    try:
        for cid, log_time, _pub, data in bag.raw_messages(_TOPICS):
            topic = ids[cid]
            if topic == "/joint_states":
                stamp, _names, position, velocity, effort = cdr.joint_state(data)
                finite = finite and bool(np.isfinite(np.concatenate(
                    [position, velocity, effort])).all())
                last_state = stamp if last_state is None else max(last_state, stamp)
            elif topic == "/object/pose":
                stamp, values = cdr.pose_stamped(data)
                finite = finite and bool(np.isfinite(values).all())
                last_pose = stamp if last_pose is None else max(last_pose, stamp)
            elif topic == "/diagnostics":
                statuses = _statuses(data, source)
                found = statuses.get(SIM_STATUS)
                if found is not None and log_time >= status_time:
                    status, status_time = found, log_time
                clock = statuses.get(CONTROLLER_STATUS, {}).get("reference_clock", "agrees")
                if reference_clock is None and clock != "agrees":
                    reference_clock = clock
            else:
                finite = finite and bool(np.isfinite(cdr.wrench_stamped(data)[1]).all())
    except (IndexError, ValueError, UnicodeDecodeError, struct.error) as exc:
        raise BagError(f"{source}: malformed CDR message ({exc})") from None
    return StateScan(last_state, last_pose, finite, status, reference_clock)


def _count(status: dict[str, str], key: str, source: object, notes: list[str]) -> int:
    if key not in status:
        notes.append(f"the {SIM_STATUS} diagnostics lack {key}: taken as 0")
        return 0
    try:
        value: object = int(status[key])
    except ValueError:
        value = status[key]
    COUNT.check(f"{source}: {SIM_STATUS} diagnostics value {key}", value)
    return int(value)  # type: ignore[arg-type]


def run_facts(bag: BagFile, info: RunInfo, steady_object_error: Sequence[float] | None
              ) -> tuple[RunFacts, list[str]]:
    """The facts of the run in ``bag`` (module docstring) and notes on what could not
    be judged."""
    source = bag.mcap_path
    scan = scan_states(bag)
    notes: list[str] = []
    last = scan.last_state_ns
    if last is None:
        last = scan.last_pose_ns or 0
        notes.append("no /joint_states: simulated time taken from the last object pose")
    simulated = last * 1e-9
    reported = (scan.status or {}).get("simulated_time")
    if reported is not None:
        try:
            simulated = float(reported)
        except ValueError:
            simulated = float("nan")
        if not 0.0 <= simulated < float("inf"):
            raise BagError(f"{source}: {SIM_STATUS} diagnostics value simulated_time must be a "
                           f"finite number >= 0, got {reported!r}")
    requested = info.duration
    if requested is None:
        requested = simulated
        notes.append(f"no {DURATION_KEY} in the bag: completeness could not be judged")
    missed = saturation = 0
    diverged = False
    if scan.status is None:
        notes.append(f"no {SIM_STATUS} diagnostics: missed commands, saturation and "
                     f"divergence could not be judged")
    else:
        missed = _count(scan.status, "missed_commands", source, notes)
        saturation = _count(scan.status, "saturation_steps", source, notes)
        flag = scan.status.get("diverged", "false")
        if flag not in ("true", "false"):
            raise BagError(f"{source}: {SIM_STATUS} diagnostics value diverged must be "
                           f"'true' or 'false', got {flag!r}")
        diverged = flag == "true"
    if info.recovered:
        notes.append(f"recovered bag ({RECOVERED_KEY}): the run may be incomplete")
    error = None if steady_object_error is None else [float(v) for v in steady_object_error]
    return RunFacts(requested, simulated, error, missed, saturation, diverged, scan.finite,
                    scan.reference_clock), notes


def verdict_entry(bag: BagFile, info: RunInfo, steady_object_error: Sequence[float] | None,
                  thresholds: VerdictThresholds) -> dict[str, Any]:
    """What metrics.json adds to a run's metrics: ``verdict``, the ``facts`` judged,
    ``notes`` and ``recovered``."""
    facts, notes = run_facts(bag, info, steady_object_error)
    return {"verdict": judge(facts, thresholds).as_dict(), "facts": asdict(facts),
            "notes": notes, "recovered": info.recovered}


def verdict_of(entry: dict[str, Any]) -> Verdict:
    """The :class:`Verdict` of a run's metrics.json entry."""
    verdict = entry["verdict"]
    return Verdict(bool(verdict["passed"]), tuple(verdict["failures"]), tuple(verdict["reasons"]))
