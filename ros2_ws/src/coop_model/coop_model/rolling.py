"""A rolling window of timing samples, cheap to feed at 1 kHz and to summarise
(ROS-free).  The nodes report their real-time figures (command round trip, time per
step, compute time) over the last ``capacity`` samples on ``diagnostics``."""
from __future__ import annotations

import numpy as np

__all__ = ["RollingSamples"]


class RollingSamples:
    """The last ``capacity`` values appended (a ring of floats: an append is one store)."""

    def __init__(self, capacity: int = 1000) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self._ring = np.empty(capacity)
        self._count = 0

    def __len__(self) -> int:
        return min(self._count, self._ring.size)

    def append(self, value: float) -> None:
        self._ring[self._count % self._ring.size] = value
        self._count += 1

    def percentiles(self, *q: float) -> tuple[float, ...]:
        """Nearest-rank percentiles (0-100) of the window: the smallest sample with at
        least q % of the window at or below it; one partial sort (far cheaper than
        ``np.percentile``).  ValueError when empty."""
        n = len(self)
        if n == 0:
            raise ValueError("no samples yet")
        ranks = [min(n - 1, max(0, int(np.ceil(p / 100.0 * n)) - 1)) for p in q]
        window = np.partition(self._ring[:n], sorted(set(ranks)))
        return tuple(float(window[r]) for r in ranks)

    def max(self) -> float:
        if not len(self):
            raise ValueError("no samples yet")
        return float(self._ring[:len(self)].max())
