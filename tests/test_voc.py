"""VOC: Spearman of values against time, over answered frames only."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, strategies as st
from scipy.stats import spearmanr

from gvl.method.voc import mean_voc, voc

# Integer-valued percentages, as models give them, make ties common.
values = st.lists(st.integers(0, 10).map(float), min_size=2, max_size=40)


@given(values)
def test_voc_equals_scipy_spearman_with_ties(vals):
    assume(len(set(vals)) > 1)
    expected = spearmanr(vals, np.arange(len(vals))).statistic
    assert voc(vals) == pytest.approx(expected, abs=1e-9)


@given(st.lists(st.one_of(st.integers(0, 10).map(float), st.just(math.nan)), min_size=2, max_size=40))
def test_missing_frames_keep_their_time_positions(vals):
    times = [t for t, v in enumerate(vals) if not math.isnan(v)]
    kept = [v for v in vals if not math.isnan(v)]
    assume(len(kept) >= 2 and len(set(kept)) > 1)
    expected = spearmanr(kept, times).statistic
    assert voc(vals) == pytest.approx(expected, abs=1e-9)


def test_known_values():
    assert voc([0, 10, 20, 30]) == pytest.approx(1.0)
    assert voc([30, 20, 10, 0]) == pytest.approx(-1.0)
    # without the NaN mask, positions would shift and this would not be perfect
    assert voc([0.0, math.nan, 0.5, 1.0]) == pytest.approx(1.0)


def test_too_few_frames_give_none_and_constant_gives_zero():
    assert voc([]) is None
    assert voc([0.3]) is None
    assert voc([math.nan, 0.2, math.nan]) is None
    assert voc([0.5, 0.5, 0.5]) == 0.0


def test_mean_voc_leaves_out_or_penalises_failures():
    assert mean_voc([0.5, None, 1.0]) == pytest.approx(0.75)
    assert mean_voc([0.5, None, 1.0], failures_as=-1.0) == pytest.approx(0.5 / 3)
    assert mean_voc([0.5, math.nan], failures_as=-1.0) == pytest.approx(-0.25)
    assert mean_voc([None, None]) is None
    assert mean_voc([]) is None
