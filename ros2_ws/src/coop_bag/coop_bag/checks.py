"""Allowed ranges of the numeric options (API keywords and CLI flags alike): never nan
or inf, whole numbers where a count is meant; and no empty path.  Checked before
anything is created.  The ranges of every option live here, so that the CLI can
describe them in its help without importing the ROS modules."""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from pathlib import Path

from .errors import BagError

__all__ = ["Range", "CHUNK_SIZE", "CHUNK_INTERVAL", "FREE_BYTES", "QUEUE_DEPTH",
           "DISCOVERY_PERIOD", "RATE", "START_OFFSET", "START_DELAY", "TICK", "ANSWER_TIMEOUT",
           "SECONDS", "SWITCH_TIME", "COUNT", "path_argument"]


def _text(bound: float) -> str:
    return str(int(bound)) if float(bound).is_integer() else repr(float(bound))


@dataclass(frozen=True)
class Range:
    """Finite numbers in [low, high] (``(low, high]`` with ``open_low``); integers
    only with ``integer``; ``high = inf`` means no upper bound (still finite)."""

    low: float
    high: float = math.inf
    integer: bool = False
    open_low: bool = False

    def describe(self) -> str:
        """``an integer in [1, 100000]``, ``a finite number > 0``, ..."""
        kind = "an integer" if self.integer else "a finite number"
        if math.isinf(self.high):
            return f"{kind} {'>' if self.open_low else '>='} {_text(self.low)}"
        return f"{kind} in {'(' if self.open_low else '['}{_text(self.low)}, {_text(self.high)}]"

    def contains(self, value: object) -> bool:
        """Whether ``value`` is a number of this range (bools are not numbers here)."""
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return False
        if self.integer and not isinstance(value, numbers.Integral):
            return False
        if not isinstance(value, numbers.Integral) and not math.isfinite(value):
            return False
        return (value > self.low if self.open_low else value >= self.low) and value <= self.high

    def problem(self, value: object) -> str | None:
        """``must be <range>, got <value>``, or None when ``value`` is allowed."""
        return None if self.contains(value) else f"must be {self.describe()}, got {value!r}"

    def check(self, name: str, value: object) -> float:
        """``value`` when allowed; else BagError naming ``name`` and the range."""
        problem = self.problem(value)
        if problem is not None:
            raise BagError(f"{name} {problem}")
        return value  # type: ignore[return-value]


#: writer: chunk size [bytes], chunk interval [s], free space required [bytes]
CHUNK_SIZE = Range(1, 2**30, integer=True)
CHUNK_INTERVAL = Range(0.0, open_low=True)
FREE_BYTES = Range(0, integer=True)
#: recorder: subscription queue depth, discovery period [s]
QUEUE_DEPTH = Range(1, 100_000, integer=True)
DISCOVERY_PERIOD = Range(0.0, open_low=True)
#: player: speed factor, start offset [s], start delay [s], timer tick [s]
RATE = Range(0.0, 1e6, open_low=True)
START_OFFSET = Range(0.0, 1e9)
START_DELAY = Range(0.0)
TICK = Range(0.0, 1.0, open_low=True)
#: lock-step player: wall seconds to wait for the consumer's answer to a state
ANSWER_TIMEOUT = Range(0.0, 1e6, open_low=True)
#: durations [s] (a run's, a wall-clock stop), switch times [s]
SECONDS = Range(0.0, open_low=True)
SWITCH_TIME = Range(0.0)
#: counts (e.g. of a bag's diagnostics)
COUNT = Range(0, integer=True)


def path_argument(path: str | Path, what: str, kind: str) -> Path:
    """``path`` as a Path; BagError naming ``what`` when it is the empty string (which
    Path would take for the current directory).  ``kind`` says what to give instead."""
    if not str(path):
        raise BagError(f"{what}: an empty path (give {kind})")
    return Path(path)
