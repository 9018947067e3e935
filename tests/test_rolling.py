"""Rolling timing samples: the window holds the newest values and its percentiles are
the nearest-rank ones (checked against a sort)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, strategies as st

from coop_model.rolling import RollingSamples


def test_window_keeps_only_the_newest_values():
    samples = RollingSamples(3)
    for value in (9.0, 1.0, 2.0, 3.0):
        samples.append(value)
    assert len(samples) == 3
    assert samples.max() == 3.0
    assert samples.percentiles(0, 100) == (1.0, 3.0)


@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=300), st.floats(0.0, 100.0))
def test_percentile_is_the_nearest_rank_of_the_sorted_window(values, q):
    samples = RollingSamples(1000)
    for value in values:
        samples.append(value)
    ordered = sorted(values)
    rank = max(1, int(np.ceil(q / 100.0 * len(values))))
    assert samples.percentiles(q) == (ordered[rank - 1],)


def test_median_and_p99_of_one_to_a_thousand():
    samples = RollingSamples(1000)
    for value in range(1, 1001):
        samples.append(float(value))
    assert samples.percentiles(50, 99) == (500.0, 990.0)


def test_empty_window_has_no_percentiles():
    with pytest.raises(ValueError, match="no samples"):
        RollingSamples(10).percentiles(50)
    with pytest.raises(ValueError):
        RollingSamples(0)
