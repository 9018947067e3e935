"""What a bag's custom data says of its run: the law, the duration asked for, the law
switches, whether ``coop_bag recover`` rebuilt it; and the run's name in the analysis.

A plain run is named by its law (``joint_space``); a switched one by its laws and
switch times (``joint_space->object_space@1.000s``), so that it can be analysed beside
a plain run of its first law.  Runs of one name (two runs of one law) are told apart
by the end of their bag paths (:func:`run_names`).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from .errors import BagError
from .metadata import RECOVERED_KEY, Switches, parse_run_data
from .reader import BagFile

__all__ = ["RunInfo", "run_info", "run_names"]


@dataclass(frozen=True)
class RunInfo:
    """``duration`` is None when the bag does not say (completeness cannot be judged)."""

    law: str
    duration: float | None = None
    switches: Switches = ()
    recovered: bool = False

    @property
    def name(self) -> str:
        """The run's name in metrics.json and report.md."""
        return self.law + "".join(f"->{law}@{t:.3f}s" for t, law in self.switches)

    def transitions(self) -> list[tuple[float, str, str]]:
        """(switch time, law before, law after) of every switch."""
        laws = [self.law] + [law for _, law in self.switches]
        return [(t, laws[k], laws[k + 1]) for k, (t, _) in enumerate(self.switches)]


def run_info(bag: BagFile) -> RunInfo:
    """The run of ``bag``; BagError naming the file when its custom data are malformed."""
    try:
        duration, switches = parse_run_data(bag.custom_data)
    except BagError as exc:
        raise BagError(f"{bag.mcap_path}: {exc}") from None
    return RunInfo(bag.law, duration, switches, bag.custom_data.get(RECOVERED_KEY) == "true")


def run_names(names: Sequence[str], paths: Sequence[str | Path]) -> list[str]:
    """``names`` (one per bag at ``paths``) made distinct: runs sharing a name are named
    by it and the shortest end of their bag paths that tells them all apart, one
    directory longer where that end is the name itself (``object_space (rec1)``,
    ``object_space (C/object_space)``); the others keep theirs.  BagError when one bag
    is given twice."""
    parts = [Path(os.path.abspath(p)).parts for p in paths]
    out = list(names)
    for name in dict.fromkeys(names):
        group = [i for i, n in enumerate(names) if n == name]
        if len(group) < 2:
            continue
        seen: dict[tuple[str, ...], int] = {}
        for i in group:
            if parts[i] in seen:
                raise BagError(f"bag {paths[i]} is given twice (as {paths[seen[parts[i]]]} and "
                               f"{paths[i]}): give each bag once")
            seen[parts[i]] = i
        depth = next(k for k in range(1, max(len(parts[i]) for i in group) + 1)
                     if len({parts[i][-k:] for i in group}) == len(group))
        for i in group:
            tail = parts[i][-depth:]
            out[i] = f"{name} ({Path(*(parts[i][-2:] if tail == (name,) else tail))})"
    return out
