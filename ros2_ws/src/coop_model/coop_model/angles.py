"""Angle wrapping, defined once for the whole project (docs/theory.md, Angles)."""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["wrap_angle"]


@njit(cache=True)
def wrap_angle(angle):
    """Angle wrapped to [-pi, pi) as (angle + pi) mod 2 pi - pi: a float, or an array
    element-wise; callable from numba-compiled code too."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi
