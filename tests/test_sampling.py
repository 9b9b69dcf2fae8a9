"""Frame subsampling: evenly spaced, first and last kept, no repeats."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, strategies as st

from gvl.errors import InputError
from gvl.method.sampling import sample_indices


@given(st.integers(1, 5000), st.integers(2, 60))
def test_indices_are_unique_sorted_and_keep_the_ends(total, n):
    indices = sample_indices(total, n)
    assert indices == sorted(set(indices))
    assert len(indices) == min(total, n)
    assert indices[0] == 0 and indices[-1] == total - 1
    assert all(0 <= i < total for i in indices)


@given(st.integers(31, 5000))
def test_indices_are_evenly_spaced(total):
    gaps = np.diff(sample_indices(total, 30))
    assert gaps.max() - gaps.min() <= 1


def test_short_episode_uses_every_frame():
    assert sample_indices(7, 30) == list(range(7))


def test_known_values():
    assert sample_indices(10, 4) == [0, 3, 6, 9]
    assert sample_indices(100, 2) == [0, 99]


def test_single_frame_is_the_last():
    assert sample_indices(50, 1) == [49]
    assert sample_indices(1, 1) == [0]


@pytest.mark.parametrize("total, n", [(0, 30), (-3, 30), (10, 0)])
def test_bad_counts_raise(total, n):
    with pytest.raises(InputError):
        sample_indices(total, n)
