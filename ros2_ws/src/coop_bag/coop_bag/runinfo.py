"""What a bag's custom data says of its run: the law, the duration asked for, the law
switches, whether ``coop_bag recover`` rebuilt it; and the run's name in the analysis.

A plain run is named by its law (``joint_space``); a switched one by its laws and
switch times (``joint_space->object_space@1.000s``), so that it can be analysed beside
a plain run of its first law.
"""
from __future__ import annotations

from dataclasses import dataclass

from .errors import BagError
from .metadata import RECOVERED_KEY, Switches, parse_run_data
from .reader import BagFile

__all__ = ["RunInfo", "run_info"]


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
