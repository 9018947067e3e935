"""What a recording missed, counted two ways (ROS-free; :class:`coop_bag.recorder.Recorder`
feeds it every message it writes).

- **Grid gaps.** A lock-step run stamps its per-step topics (:data:`STEP_TOPICS`) on
  the grid t_k = k * control_period, exactly.  Two consecutive messages of such a
  topic n periods apart mean n - 1 messages missed between them.  A topic whose
  stamps leave the grid (real time: stamps are the wall clock) is not counted this
  way (``on_grid`` false); stamps going back (a new run) start the count afresh.
- **Against the simulator's own count.** The simulator's ``diagnostics`` carry the
  number of steps taken, ``steps``, stamped with the newest state's stamp: k steps at
  stamp s means states 0..k, and no later one, are stamped <= s.  From the first
  such checkpoint's state to the last one's, both included, the recording must hold
  every state of each topic the simulator publishes once per step
  (:data:`SIMULATOR_TOPICS`); the difference is what it missed, in either mode.  A topic is counted
  from the first checkpoint at or after its first message (the simulator starts an
  optional topic only once it sees a subscriber), but ``joint_states``, which goes out
  from the first state, from the run's first checkpoint when the recording holds it
  (steps 0: the recorder was there from the start, so a head it lost, frozen or
  overloaded, is missed, not a late join); a count that goes back (a new simulator
  run) closes one segment and opens the next.
- **The run's end.** What came after the last checkpoint recorded cannot be counted:
  a recorder that stopped hearing the simulator (frozen, overloaded, stopped early)
  would otherwise report its lost tail as nothing missed.  Each simulator-counted
  topic's entry says whether the last checkpoint was the run's end (the simulator's
  diagnostics say ``finished: true``): ``run_end_seen`` 1 or 0, with that
  checkpoint's stamp ``checked_until_ns``; :func:`describe` says so when it was not.
- **Middleware.** Message-lost events of the subscriptions (:meth:`LossCounter.dds_lost`);
  they also count what was published before the recorder joined, so a topic with
  either exact count above is judged by it.

:meth:`LossCounter.report` gives the per-topic figures; :func:`describe` one line.
"""
from __future__ import annotations

from array import array
from dataclasses import dataclass, field

import numpy as np

from coop_model import cdr

__all__ = ["STEP_TOPICS", "SIMULATOR_TOPICS", "LossCounter", "describe", "missed_count"]

#: topics the simulator publishes once per step stamped with the state's stamp (the
#: stamps its diagnostics carry)
SIMULATOR_TOPICS = frozenset({"/joint_states", "/object/pose", "/object/twist",
                              "/arm1/tip_wrench", "/arm2/tip_wrench", "/object/internal_wrench"})
#: topics with one message per step, on the step grid in lock-step (``/clock``, simulated
#: time, in real time too)
STEP_TOPICS = SIMULATOR_TOPICS | {"/clock", "/effort_commands", "/controller/object_space_error"}
#: the simulator topic published from a run's first state whoever subscribes
FROM_THE_START = "/joint_states"


@dataclass
class _Grid:
    last: int | None = None
    gaps: int = 0
    on_grid: bool = True


@dataclass
class _Segment:
    """One simulator run's checkpoints and each topic's stamps in it."""
    checkpoints: list[tuple[int, int]] = field(default_factory=list)    # (stamp ns, steps)
    stamps: dict[str, array] = field(default_factory=dict)          # 8 bytes a message
    finished: bool = False          # the last checkpoint is the run's end

    def missed(self) -> dict[str, tuple[int, int]]:
        """(expected, received) per topic: the states from its first checkpoint's to
        the last checkpoint's, both included."""
        result = {}
        if not self.checkpoints:
            return result
        last_stamp, last_steps = self.checkpoints[-1]
        heard_the_start = self.checkpoints[0][1] == 0
        for topic, stamps in self.stamps.items():
            first = stamps[0]
            if topic == FROM_THE_START and heard_the_start:
                start = self.checkpoints[0]
            else:
                start = next(((s, k) for s, k in self.checkpoints if s >= first), None)
            if start is None or start[0] >= last_stamp:
                continue
            ordered = np.sort(np.frombuffer(stamps, dtype=np.int64))
            received = int(np.searchsorted(ordered, last_stamp, side="right")
                           - np.searchsorted(ordered, start[0], side="left"))
            result[topic] = (last_steps - start[1] + 1, received)
        return result


class LossCounter:
    """The counts of the module docstring for one recording; ``period_ns`` is the
    control period (the step grid)."""

    def __init__(self, period_ns: int) -> None:
        if period_ns <= 0:
            raise ValueError(f"period_ns must be > 0, got {period_ns}")
        self.period_ns = int(period_ns)
        self._grids: dict[str, _Grid] = {}
        self._segments: list[_Segment] = [_Segment()]
        self._dds: dict[str, int] = {}

    def message(self, topic: str, data: bytes) -> None:
        """A message written to the bag (its CDR bytes); only :data:`STEP_TOPICS` count."""
        if topic not in STEP_TOPICS or len(data) < 12:
            return
        stamp = cdr.stamp_ns(data)          # Clock's time sits where a header's stamp does
        grid = self._grids.setdefault(topic, _Grid())
        if stamp % self.period_ns:
            grid.on_grid = False
        elif grid.on_grid and grid.last is not None and stamp > grid.last:
            grid.gaps += (stamp - grid.last) // self.period_ns - 1
        grid.last = stamp
        if topic in SIMULATOR_TOPICS:
            self._segments[-1].stamps.setdefault(topic, array("q")).append(stamp)

    def checkpoint(self, stamp_ns: int, steps: int, finished: bool = False) -> None:
        """The simulator's diagnostics: ``steps`` steps taken at state stamp ``stamp_ns``;
        ``finished``: the run ended there."""
        checkpoints = self._segments[-1].checkpoints
        if checkpoints and (steps < checkpoints[-1][1] or stamp_ns < checkpoints[-1][0]):
            old, new = self._segments[-1], _Segment()      # a new run
            for topic, stamps in old.stamps.items():
                # its first states came before this checkpoint: the tail after the
                # stamps went back (lock-step stamps restart at 0)
                back = next((i for i in range(len(stamps) - 1, 0, -1) if stamps[i] < stamps[i - 1]), None)
                if back is not None:
                    new.stamps[topic] = stamps[back:]
                    del stamps[back:]
            self._segments.append(new)
            checkpoints = new.checkpoints
        checkpoints.append((int(stamp_ns), int(steps)))
        self._segments[-1].finished = bool(finished)

    def dds_lost(self, topic: str, count: int) -> None:
        """``count`` more messages of ``topic`` reported lost by the middleware."""
        self._dds[topic] = self._dds.get(topic, 0) + int(count)

    def report(self) -> dict[str, dict[str, int]]:
        """Per topic, the counts that apply: ``grid_gaps`` (lock-step stamps),
        ``expected`` / ``received`` / ``missed`` (against the simulator's steps, summed
        over its runs), ``dds_lost``."""
        result: dict[str, dict[str, int]] = {}
        for topic, grid in self._grids.items():
            if grid.on_grid:
                result.setdefault(topic, {})["grid_gaps"] = grid.gaps
        for segment in self._segments:
            for topic, (expected, received) in segment.missed().items():
                entry = result.setdefault(topic, {})
                entry["expected"] = entry.get("expected", 0) + expected
                entry["received"] = entry.get("received", 0) + received
                entry["missed"] = entry["expected"] - entry["received"]
                entry["run_end_seen"] = int(segment.finished)          # the newest run's
                entry["checked_until_ns"] = segment.checkpoints[-1][0]
        for topic, count in self._dds.items():
            result.setdefault(topic, {})["dds_lost"] = count
        return dict(sorted(result.items()))

    def total(self) -> int:
        """Messages missed on all topics: per topic the largest of its counts."""
        return sum(missed_count(entry) for entry in self.report().values())


def missed_count(entry: dict[str, int]) -> int:
    """Messages a topic missed: its exact counts (grid gaps, against the simulator)
    where it has them, else the middleware's (which also counts what was published
    before the recorder joined)."""
    if "grid_gaps" in entry or "missed" in entry:
        return max(entry.get("grid_gaps", 0), entry.get("missed", 0))
    return entry.get("dds_lost", 0)


def describe(report: dict[str, dict[str, int]]) -> str:
    """One line: ``nothing missed (...)`` or the topics that missed messages, and
    whether what came after the last simulator checkpoint recorded went uncounted."""
    lost = {topic: missed_count(entry) for topic, entry in report.items() if missed_count(entry)}
    checked = sorted(t for t, e in report.items() if "missed" in e or "grid_gaps" in e)
    if not lost:
        line = f"nothing missed ({len(checked)} topics checked)" if checked else \
            "nothing checked (no per-step topic and no simulator diagnostics recorded)"
    else:
        line = "missed " + ", ".join(f"{topic} {count}" for topic, count in sorted(lost.items()))
    unseen = [e["checked_until_ns"] for e in report.values() if e.get("run_end_seen") == 0]
    if unseen:
        line += (f"; the run's end was not recorded (the simulator's last diagnostics in the bag "
                 f"are at t = {max(unseen) * 1e-9:.3f} s): what came after is not counted")
    return line
