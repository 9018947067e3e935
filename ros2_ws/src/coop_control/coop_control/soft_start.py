"""Bumpless (re)start of a controller far from its reference (ROS-free).

When a controller takes control, or takes it back after the simulator braked (a
dead controller, an emergency stop), the reference has usually moved on and the
joint error is large: the laws of the paper answer it at once with their full
stiffness, a torque spike and a hard squeeze.  :class:`SoftStart` instead shifts the
reference to where the arms are and lets the shift die out with the fifth-order
timing law over ``duration`` seconds:

    q_ref(t) = q_d(t) + (1 - s(tau)) (q_0 - q_d(t_0)),   tau = (t - t_0) / duration

(velocities and accelerations differentiated accordingly), so the error, its rate and
the torque are continuous.  It engages only when the largest joint error exceeds
``threshold`` (the case study starts 10 mrad off its reference, which is the
paper's modelling error, not a fault: the default threshold of 20 mrad leaves it alone).
The controller core (:mod:`coop_control.controller_core`) decides when to engage it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coop_model.trajectory import quintic_timing

from .laws import Reference

__all__ = ["SoftStart", "check_soft_start"]


def check_soft_start(duration: float, threshold: float) -> None:
    """ValueError unless ``duration`` [s] is finite and > 0 and ``threshold`` [rad]
    is >= 0 (infinite: never engage)."""
    if not (math.isfinite(duration) and duration > 0.0):
        raise ValueError(f"soft start duration must be finite and > 0 s, got {duration!r}")
    if not threshold >= 0.0:
        raise ValueError(f"soft start threshold must be >= 0 rad (inf: never), got {threshold!r}")


@dataclass
class SoftStart:
    """The reference shift of the module docstring."""

    duration: float
    threshold: float
    offset: np.ndarray | None = None
    t0: float = 0.0
    engagements: int = 0

    def __post_init__(self) -> None:
        check_soft_start(self.duration, self.threshold)

    @property
    def active(self) -> bool:
        return self.offset is not None

    def engage(self, t: float, q: np.ndarray, reference: Reference) -> bool:
        """Start a soft start at time t if the joint error exceeds the threshold (an
        error that is not a number never does)."""
        error = np.asarray(q, dtype=float) - reference.q
        if not np.max(np.abs(error)) > self.threshold:
            return False
        self.offset, self.t0 = error, float(t)
        self.engagements += 1
        return True

    def apply(self, t: float, reference: Reference) -> Reference:
        """The shifted reference at time t (the reference itself once it has died out)."""
        if self.offset is None:
            return reference
        tau = (t - self.t0) / self.duration
        if tau >= 1.0:
            self.offset = None
            return reference
        s, ds, dds = quintic_timing(tau)
        return Reference(reference.q + (1.0 - s) * self.offset,
                         reference.qd - (ds / self.duration) * self.offset,
                         reference.qdd - (dds / self.duration ** 2) * self.offset)
