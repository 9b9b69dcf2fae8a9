"""The application metrics against hand-computed values and independent formulas."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.stats import mannwhitneyu

from gvl.apps.metrics import (
    PAPER_THRESHOLDS,
    auroc,
    awr_weights,
    best_threshold,
    bootstrap_mean_ci,
    calibrate_threshold,
    classify,
    clip_and_normalize,
    predict_success,
    roc_curve,
    threshold_sweep,
    vocs_for_mean,
)

# A constructed example, worked by hand in the comments: a tie at 0.7 across the classes
# and a failed prediction scored -1.
SCORES = [0.9, 0.7, 0.7, 0.4, 0.2, -1.0]
LABELS = [True, True, False, True, False, False]


def test_detection_at_half_matches_hand_count():
    # above 0.5: 0.9 (success), 0.7 (success), 0.7 (failure) -> tp 2, fp 1; 0.4 missed -> fn 1
    result = classify(predict_success(SCORES, 0.5), LABELS)
    assert (result.tp, result.fp, result.tn, result.fn) == (2, 1, 2, 1)
    assert result.accuracy == pytest.approx(4 / 6)
    assert result.precision == pytest.approx(2 / 3)
    assert result.recall == pytest.approx(2 / 3)
    assert result.f1 == pytest.approx(2 / 3)


def test_auroc_counts_pairs_by_hand():
    # successes 0.9, 0.7, 0.4 vs failures 0.7, 0.2, -1: 3 + (0.5 + 2) + 2 = 7.5 of 9 pairs
    assert auroc(SCORES, LABELS) == pytest.approx(7.5 / 9)


def test_threshold_sweep_on_constructed_example():
    rows = {row.threshold: row for row in threshold_sweep(SCORES, LABELS)}
    assert tuple(rows) == PAPER_THRESHOLDS
    expected = {  # threshold: (tp, fp, tn, fn)
        -1.0: (3, 2, 1, 0),  # everything but the -1 failure kept
        0.0: (3, 2, 1, 0),
        0.25: (3, 1, 2, 0),
        0.5: (2, 1, 2, 1),
        0.75: (1, 0, 3, 2),
    }
    for t, counts in expected.items():
        r = rows[t].result
        assert (r.tp, r.fp, r.tn, r.fn) == counts, t
        assert rows[t].kept == counts[0] + counts[1]
    assert rows[0.25].result.accuracy == pytest.approx(5 / 6)
    assert rows[0.25].result.f1 == pytest.approx(6 / 7)
    assert rows[0.75].result.precision == 1.0
    assert rows[0.75].result.recall == pytest.approx(1 / 3)


def test_roc_points_on_constructed_example():
    roc = roc_curve(SCORES, LABELS)
    assert roc.thresholds[0] == math.inf
    assert roc.thresholds[1:] == (0.9, 0.7, 0.4, 0.2, -1.0)
    assert roc.false_positive_rate == pytest.approx((0, 0, 1 / 3, 1 / 3, 2 / 3, 1))
    assert roc.true_positive_rate == pytest.approx((0, 1 / 3, 2 / 3, 1, 1, 1))
    assert np.trapezoid(roc.true_positive_rate, roc.false_positive_rate) == pytest.approx(5 / 6)


def test_best_threshold_picks_the_most_accurate_cut():
    # the cut between 0.2 and 0.4 (0.3) misclassifies only the 0.7 failure: 5/6
    assert best_threshold(SCORES, LABELS) == pytest.approx(0.3)
    assert best_threshold(SCORES, LABELS, "f1") == pytest.approx(0.3)


def test_calibration_never_sees_the_evaluation_episodes():
    scores = np.linspace(-1, 1, 40)
    labels = scores > 0.1
    cal = calibrate_threshold(scores, labels, fraction=0.5, seed=3)
    assert set(cal.calibration_indices).isdisjoint(cal.evaluation_indices)
    assert len(cal.calibration_indices) == 20 and len(cal.evaluation_indices) == 20
    assert cal.on_calibration.accuracy == 1.0
    # separable data: the calibrated cut lies between the classes of the calibration half
    cal_scores = scores[list(cal.calibration_indices)]
    assert cal_scores[cal_scores <= 0.1].max() <= cal.threshold < cal_scores[cal_scores > 0.1].min()
    assert calibrate_threshold(scores, labels, 0.5, seed=3) == cal  # seeded
    assert calibrate_threshold(scores, labels, 0.5, seed=4).calibration_indices != cal.calibration_indices


def test_calibration_rejects_bad_fraction():
    with pytest.raises(ValueError):
        calibrate_threshold([0.1, 0.2], [True, False], fraction=1.0)


def test_auroc_undefined_with_one_class():
    assert math.isnan(auroc([0.1, 0.5], [True, True]))


def test_bootstrap_is_seeded_and_brackets_the_mean():
    x = np.random.default_rng(0).normal(0.4, 0.2, 50)
    a = bootstrap_mean_ci(x, seed=1)
    assert a == bootstrap_mean_ci(x, seed=1)
    assert a.low < a.mean < a.high
    assert a.mean == pytest.approx(x.mean())
    # the percentile interval is close to the normal-theory one for a normal sample
    half = 1.96 * x.std(ddof=1) / math.sqrt(x.size)
    assert a.high - a.low == pytest.approx(2 * half, rel=0.15)
    single = bootstrap_mean_ci([0.3])
    assert (single.low, single.high) == (0.3, 0.3)
    assert math.isnan(bootstrap_mean_ci([]).mean)


def test_vocs_for_mean_failure_conventions():
    assert vocs_for_mean([0.5, None, float("nan")]).tolist() == [0.5]
    assert vocs_for_mean([0.5, None], failures_as=-1.0).tolist() == [0.5, -1.0]


def test_awr_weights_on_a_known_curve():
    v = [0.0, 0.1, 0.3, 0.3, 0.2, 1.0]
    w = awr_weights(v, tau=2.0)
    expected = [math.exp(2 * 0.1), math.exp(2 * 0.2), 1.0, math.exp(2 * -0.1), math.exp(2 * 0.8), 1.0]
    assert w == pytest.approx(expected)


def test_clip_then_normalize():
    w = clip_and_normalize(np.array([0.1, 1.0, 10.0]), clip=(0.5, 2.0), normalize=True)
    assert w == pytest.approx(np.array([0.5, 1.0, 2.0]) / (3.5 / 3))
    with pytest.raises(ValueError):
        clip_and_normalize(np.ones(2), clip=(2.0, 1.0))


# ---------------------------------------------------------------------------- properties

scores_and_labels = st.integers(2, 40).flatmap(lambda n: st.tuples(
    st.lists(st.sampled_from([-1.0, -0.5, 0.0, 0.25, 0.5, 0.7, 1.0]) | st.floats(-1, 1), min_size=n, max_size=n),
    st.lists(st.booleans(), min_size=n, max_size=n),
))


@given(scores_and_labels)
@settings(max_examples=150, deadline=None)
def test_auroc_equals_mann_whitney_brute_force_and_roc_area(data):
    scores, labels = data
    y = np.asarray(labels)
    if y.all() or not y.any():
        assert math.isnan(auroc(scores, labels))
        return
    s = np.asarray(scores)
    pos, neg = s[y], s[~y]
    brute = np.mean([(p > q) + 0.5 * (p == q) for p in pos for q in neg])
    u = mannwhitneyu(pos, neg, alternative="two-sided").statistic
    value = auroc(scores, labels)
    assert value == pytest.approx(brute)
    assert value == pytest.approx(u / (pos.size * neg.size))
    roc = roc_curve(scores, labels)
    assert np.trapezoid(roc.true_positive_rate, roc.false_positive_rate) == pytest.approx(value)
    assert auroc(-s, labels) == pytest.approx(1 - value)


@given(scores_and_labels, st.floats(-1, 1))
@settings(max_examples=100, deadline=None)
def test_classification_is_consistent(data, threshold):
    scores, labels = data
    r = classify(predict_success(scores, threshold), labels)
    assert r.n == len(scores)
    assert r.tp + r.fn == sum(labels)
    assert r.predicted_success == sum(s > threshold for s in scores)
    if r.precision + r.recall > 0:
        assert r.f1 == pytest.approx(2 * r.precision * r.recall / (r.precision + r.recall))


@given(scores_and_labels)
@example(([-1.0] * 16 + [0.9999999999999999, 1.0], [False] * 17 + [True]))  # adjacent floats: no midpoint
@settings(max_examples=60, deadline=None)
def test_best_threshold_is_optimal_over_every_observed_cut(data):
    scores, labels = data
    best = classify(predict_success(scores, best_threshold(scores, labels)), labels).accuracy
    for t in [-1.0, *scores]:
        assert classify(predict_success(scores, t), labels).accuracy <= best + 1e-12


curves = st.lists(st.floats(0, 1), min_size=1, max_size=50)


@given(curves, st.floats(0.01, 20))
@settings(max_examples=100, deadline=None)
def test_awr_weights_follow_the_formula(values, tau):
    w = awr_weights(values, tau)
    assert w.size == len(values) and w[-1] == 1.0
    assert np.log(w[:-1]) == pytest.approx(tau * np.diff(values), abs=1e-9)
    # weights telescope: their product is exp(tau * total progress gained)
    assert np.log(w).sum() == pytest.approx(tau * (values[-1] - values[0]), abs=1e-9)


@given(st.lists(st.floats(0.01, 100), min_size=1, max_size=60), st.booleans())
@settings(max_examples=100, deadline=None)
def test_clip_and_normalize_bounds_and_mean(weights, normalize):
    w = clip_and_normalize(np.asarray(weights), clip=(0.1, 5.0), normalize=normalize)
    if normalize:
        assert w.mean() == pytest.approx(1.0)
    else:
        assert w.min() >= 0.1 and w.max() <= 5.0


@given(st.lists(st.floats(-1, 1), min_size=2, max_size=60), st.integers(0, 10))
@settings(max_examples=50, deadline=None)
def test_bootstrap_interval_within_sample_range(values, seed):
    ci = bootstrap_mean_ci(values, resamples=500, seed=seed)
    assert min(values) - 1e-12 <= ci.low <= ci.high <= max(values) + 1e-12
