"""The fifth-order timing law of the case study (paper section 4, docs/theory.md §6).

A point-to-point motion x(t) = x_0 + s(tau) (x_1 - x_0), tau = (t - t_0) / T, with
s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5: zero velocity and acceleration at both ends.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["quintic_timing", "QuinticSegment"]


def quintic_timing(tau: float) -> tuple[float, float, float]:
    """s, ds/dtau and d2s/dtau2 of the quintic timing law, clamped outside [0, 1]."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    t3 = t2 * tau
    return (10.0 * t3 - 15.0 * t3 * tau + 6.0 * t3 * t2,
            30.0 * t2 - 60.0 * t3 + 30.0 * t2 * t2,
            60.0 * tau - 180.0 * t2 + 120.0 * t3)


@dataclass(frozen=True, eq=False)
class QuinticSegment:
    """Straight-line motion from ``start`` to ``goal`` (any dimension) over
    ``duration`` seconds, starting at ``t0``; holds ``goal`` afterwards."""

    start: np.ndarray
    goal: np.ndarray
    duration: float
    t0: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", np.array(self.start, dtype=float))
        object.__setattr__(self, "goal", np.array(self.goal, dtype=float))
        if self.start.shape != self.goal.shape:
            raise ValueError(f"start {self.start.tolist()} and goal {self.goal.tolist()} "
                             f"differ in size")
        if not (np.all(np.isfinite(self.start)) and np.all(np.isfinite(self.goal))):
            raise ValueError("start and goal must be finite")
        if not (np.isfinite(self.duration) and self.duration > 0.0):
            raise ValueError(f"duration must be positive and finite, got {self.duration!r}")

    @property
    def t_end(self) -> float:
        """Time at which the goal is reached."""
        return self.t0 + self.duration

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration at time t."""
        s, ds, dds = quintic_timing((t - self.t0) / self.duration)
        delta = self.goal - self.start
        return (self.start + s * delta, (ds / self.duration) * delta,
                (dds / self.duration ** 2) * delta)
