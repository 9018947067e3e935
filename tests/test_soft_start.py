"""The controller's soft start: a bumpless (re)start far from the reference."""
import math

import numpy as np
import pytest

from coop_control.laws import Reference
from coop_control.soft_start import SoftStart

REFERENCE = Reference(np.full(6, 0.5), np.full(6, 0.2), np.zeros(6))


def test_soft_start_leaves_small_errors_alone():
    soft = SoftStart(duration=0.5, threshold=0.02)
    assert not soft.engage(0.0, REFERENCE.q + 0.01, REFERENCE)
    assert soft.apply(0.1, REFERENCE) is REFERENCE


def test_soft_start_begins_at_the_measured_joints_with_the_references_velocity():
    soft = SoftStart(duration=0.5, threshold=0.02)
    q = REFERENCE.q + np.linspace(-0.3, 0.3, 6)
    assert soft.engage(1.0, q, REFERENCE)
    shifted = soft.apply(1.0, REFERENCE)
    np.testing.assert_allclose(shifted.q, q)
    np.testing.assert_allclose(shifted.qd, REFERENCE.qd)


def test_soft_start_shift_dies_out_after_its_duration():
    soft = SoftStart(duration=0.5, threshold=0.02)
    soft.engage(1.0, REFERENCE.q + 0.3, REFERENCE)
    halfway = soft.apply(1.25, REFERENCE)
    np.testing.assert_allclose(halfway.q, REFERENCE.q + 0.15)   # s(1/2) = 1/2
    assert soft.apply(1.5, REFERENCE) is REFERENCE
    assert not soft.active and soft.engagements == 1


def test_soft_start_shift_velocity_is_the_derivative_of_its_position():
    """The shift q_ref - q_d and its velocity qd_ref - qd_d agree (no jumps)."""
    times = np.linspace(0.0, 0.5, 501)[:-1]
    soft = SoftStart(duration=0.5, threshold=0.02, offset=np.full(6, 0.3))
    shifted = [soft.apply(t, REFERENCE) for t in times]
    shift = np.array([r.q[0] for r in shifted]) - REFERENCE.q[0]
    shift_rate = np.array([r.qd[0] for r in shifted]) - REFERENCE.qd[0]
    np.testing.assert_allclose(np.gradient(shift, times), shift_rate, atol=5e-3)


@pytest.mark.parametrize("duration, threshold", [(0.0, 0.02), (math.nan, 0.02), (0.5, -0.1), (0.5, math.nan)],
                         ids=["zero_duration", "nan_duration", "negative_threshold", "nan_threshold"])
def test_soft_start_refuses_a_duration_not_above_zero_or_a_negative_threshold(duration, threshold):
    with pytest.raises(ValueError, match=r"soft start (duration must be finite and > 0 s|threshold must be >= 0)"):
        SoftStart(duration=duration, threshold=threshold)
