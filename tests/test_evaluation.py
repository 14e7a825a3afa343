"""Evaluation shared by all detectors: AUC, floors, their bootstrap, operating points, controls."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import mannwhitneyu

from detectors.evaluation import (
    BUDGETS_PER_HOUR,
    auc,
    auc_curve,
    bootstrap_floor_ci,
    clean_threshold,
    decisions_per_hour,
    floor,
    labelled_auc,
    operating_point,
    restored_channel_set,
    shuffled_labels_auc,
    thin_non_overlapping,
    zero_magnitude_set,
)
from detectors.windows import WINDOW, difference_channel, position_channel, window_set
from twin.timebase import window_seconds

RATE = 660.0  #: rows/s of the synthetic decisions below (the paper's assumed rate; any rate works)
WINDOW_S = window_seconds(RATE)

# --- AUC -------------------------------------------------------------------------------------

scores = st.lists(st.integers(-5, 5).map(float), min_size=1, max_size=40)


@settings(max_examples=60, deadline=None)
@given(scores, scores)
def test_auc_is_the_mann_whitney_u_over_the_pair_count(pos, neg):
    u = mannwhitneyu(pos, neg, alternative="two-sided").statistic
    assert auc(np.array(pos), np.array(neg)) == pytest.approx(u / (len(pos) * len(neg)), abs=1e-12)


def test_auc_counts_ties_half_and_orders_correctly():
    assert auc(np.array([2.0, 3.0]), np.array([0.0, 1.0])) == 1.0
    assert auc(np.array([0.0]), np.array([1.0])) == 0.0
    assert auc(np.ones(5), np.ones(7)) == 0.5
    assert auc(np.array([1.0, 2.0]), np.array([1.0])) == 0.75
    with pytest.raises(ValueError):
        auc(np.array([]), np.array([1.0]))
    with pytest.raises(ValueError):
        auc(np.array([np.nan]), np.array([1.0]))


@pytest.mark.skipif(importlib.util.find_spec("sklearn") is None, reason="scikit-learn not installed")
def test_auc_matches_sklearn():
    from sklearn.metrics import roc_auc_score

    rng = np.random.default_rng(0)
    pos, neg = rng.normal(1, 1, 300).round(1), rng.normal(0, 1, 500).round(1)
    y = np.r_[np.ones(300), np.zeros(500)]
    assert auc(pos, neg) == pytest.approx(roc_auc_score(y, np.r_[pos, neg]))


def test_auc_is_fast_on_large_sets():
    rng = np.random.default_rng(1)
    a = auc(rng.normal(0.1, 1, 200_000), rng.normal(0, 1, 200_000))
    assert 0.5 < a < 0.6


# --- floors ----------------------------------------------------------------------------------

GRID = np.array([0.01, 0.1, 1.0])


def test_floor_interpolates_linearly_in_log_magnitude():
    assert floor(GRID, [0.5, 0.8, 1.0]) == pytest.approx(np.sqrt(0.1 * 1.0))
    assert floor(GRID, [0.5, 0.85, 0.95]) == pytest.approx(10 ** (-1 + 0.5))
    assert floor(GRID, [0.5, 0.6, 0.7], level=0.65) == pytest.approx(10 ** -0.5)


def test_floor_at_a_grid_point_and_never():
    assert floor(GRID, [0.5, 0.9, 1.0]) == 0.1
    assert floor(GRID, [0.95, 0.99, 1.0]) == 0.01  # at or below the grid
    assert floor(GRID, [0.5, 0.7, 0.89]) is None
    assert floor(GRID, [0.5, 0.95, 0.7]) == pytest.approx(10 ** (-2 + 0.4 / 0.45))  # the first crossing


@pytest.mark.parametrize("grid", [[0.1, 0.1, 1.0], [1.0, 0.1, 0.01], [0.0, 0.1, 1.0], [-1.0, 0.1, 1.0]])
def test_floor_rejects_bad_grids(grid):
    with pytest.raises(ValueError, match="magnitudes"):
        floor(grid, [0.5, 0.7, 0.9])


def test_floor_rejects_mismatched_values():
    with pytest.raises(ValueError):
        floor(GRID, [0.5, 0.9])
    with pytest.raises(ValueError):
        floor(GRID, [0.5, np.nan, 0.9])


# --- bootstrap over sessions -----------------------------------------------------------------


def synthetic_campaign(n_sessions: int = 12, per: int = 20, gain: float = 4.0, seed: int = 0):
    """Scores per magnitude: injected ~ N(gain * m, 1) + a session offset, clean ~ N(0, 1) + offset."""
    rng = np.random.default_rng(seed)
    mags = np.array([0.05, 0.1, 0.2, 0.4, 0.8])
    offset = rng.normal(0, 0.3, n_sessions)
    sess = np.repeat(np.arange(n_sessions), per)
    neg = rng.normal(0, 1, len(sess)) + offset[sess]
    pos = [rng.normal(gain * m, 1, len(sess)) + offset[sess] for m in mags]
    return mags, pos, [sess] * len(mags), neg, sess


def test_bootstrap_ci_resamples_sessions_and_brackets_the_floor():
    mags, pos, psess, neg, nsess = synthetic_campaign()
    point = floor(mags, auc_curve(pos, neg))
    ci = bootstrap_floor_ci(mags, pos, psess, neg, nsess, n_boot=100, seed=1)
    assert point is not None and ci.lo is not None and ci.hi is not None
    assert ci.lo <= point <= ci.hi and ci.none_fraction == 0.0
    again = bootstrap_floor_ci(mags, pos, psess, neg, nsess, n_boot=100, seed=1)
    assert again == ci
    wider = bootstrap_floor_ci(mags, pos, psess, neg, nsess, n_boot=100, seed=1, confidence=0.99)
    assert wider.lo <= ci.lo and wider.hi >= ci.hi


def test_bootstrap_ci_is_none_where_the_floor_is_none():
    mags, pos, psess, neg, nsess = synthetic_campaign(gain=0.3)
    assert floor(mags, auc_curve(pos, neg)) is None
    ci = bootstrap_floor_ci(mags, pos, psess, neg, nsess, n_boot=50, seed=0)
    assert ci.hi is None and ci.none_fraction > 0.5


def test_bootstrap_treats_whole_sessions_as_units():
    # two sessions: one where injections are obvious, one where they are invisible. Pooled, the
    # AUC stays near 0.75 (floor none), and so would nearly every window-level resample; drawing
    # sessions gives session 0 alone in a quarter of the resamples, and a floor there.
    mags = np.array([0.1, 1.0])
    sess = np.repeat([0, 1], 200)
    rng = np.random.default_rng(3)
    neg = rng.normal(0, 1, 400)
    pos = [np.where(sess == 0, 10.0, 0.0) * m + rng.normal(0, 1, 400) for m in mags]
    ci = bootstrap_floor_ci(mags, pos, [sess, sess], neg, sess, n_boot=200, seed=0)
    assert floor(mags, auc_curve(pos, neg)) is None
    assert ci.hi is None and ci.lo is not None and 0.65 < ci.none_fraction < 0.85


# --- operating points ------------------------------------------------------------------------


def test_decisions_per_hour_counts_non_overlapping_windows():
    # rate x 3600 / (30 frames x 5 rows): DESIGN's 15,840 at 660 rows/s and 2,400 at 100
    assert decisions_per_hour(660.0) == pytest.approx(15_840.0)
    assert decisions_per_hour(100.0) == pytest.approx(2_400.0)
    assert window_seconds(100.0) == pytest.approx(1.5) and abs(WINDOW_S - 30 / 132) < 1e-15
    with pytest.raises(ValueError, match="positive"):
        decisions_per_hour(0.0)
    assert BUDGETS_PER_HOUR == (100.0, 20.0, 5.0, 1.0)


def test_thinning_keeps_non_overlapping_windows_per_session():
    t = np.tile(np.arange(60) * 5 / 132, 2)  # stride-5 windows in two sessions
    sess = np.repeat(["a", "b"], 60)
    keep = thin_non_overlapping(sess, t, RATE)
    assert len(keep) == 20
    for s in ("a", "b"):
        starts = np.sort(t[keep][sess[keep] == s])
        assert np.all(np.diff(starts) >= WINDOW_S - 1e-9)


def test_clean_threshold_allows_at_most_the_rate():
    s = np.arange(1000.0)
    thr = clean_threshold(s, 0.01)
    assert np.sum(s > thr) == 10
    with pytest.raises(ValueError):
        clean_threshold(s, 1e-4)


def clean_scores(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return rng.normal(0, 1, n), np.zeros(n, dtype=int), np.arange(n) * WINDOW_S


def test_operating_point_is_not_estimable_with_few_clean_decisions():
    scores, sess, t = clean_scores(1000)
    mags = [0.1, 1.0]
    attacked = [np.full(10, 5.0), np.full(10, 50.0)]
    op = operating_point(scores, sess, t, mags, attacked, budget_per_hour=1.0, row_rate_hz=RATE)
    assert not op.estimable and op.threshold is None and op.floor is None
    assert op.n_needed == 15_840 and "not estimable" in op.reason
    assert operating_point(scores, sess, t, mags, attacked, budget_per_hour=100.0, row_rate_hz=RATE).estimable
    # overlapping windows do not count as separate decisions
    t_overlap = np.arange(1000) * WINDOW_S / 6
    op = operating_point(scores, sess, t_overlap, mags, attacked, budget_per_hour=100.0, row_rate_hz=RATE)
    assert op.n_clean == 167 and op.estimable
    op = operating_point(scores[:600], sess[:600], t_overlap[:600], mags, attacked, budget_per_hour=100.0, row_rate_hz=RATE)
    assert not op.estimable and op.n_clean == 100


def test_operating_point_with_many_clean_decisions_gives_a_threshold_and_a_floor():
    scores, sess, t = clean_scores(40_000, seed=2)
    rng = np.random.default_rng(5)
    mags = np.array([0.5, 1.0, 2.0, 4.0, 8.0])
    attacked = [rng.normal(m, 1, 500) for m in mags]
    op = operating_point(scores, sess, t, mags, attacked, budget_per_hour=5.0, row_rate_hz=RATE)
    assert op.estimable and op.n_clean == 40_000
    assert op.realised_fpr <= op.fpr == pytest.approx(5 / 15_840)
    assert 3.0 < op.threshold < 4.0  # the 1 - 3.2e-4 quantile of N(0, 1) is ~3.4
    assert op.detection_rate == tuple(sorted(op.detection_rate))
    assert op.floor == floor(mags, op.detection_rate)
    assert 4.0 < op.floor < 8.0
    never = operating_point(scores, sess, t, mags, [rng.normal(0, 1, 500) for _ in mags], budget_per_hour=5.0, row_rate_hz=RATE)
    assert never.estimable and never.floor is None


# --- negative controls -----------------------------------------------------------------------


def test_shuffled_labels_give_chance():
    rng = np.random.default_rng(0)
    labels = np.r_[np.ones(500, int), np.zeros(1500, int)]
    scores = labels * 3.0 + rng.normal(0, 1, 2000)
    assert labelled_auc(scores, labels) > 0.95
    aucs = [shuffled_labels_auc(scores, labels, seed=s) for s in range(10)]
    assert abs(np.mean(aucs) - 0.5) < 0.03 and max(abs(a - 0.5) for a in aucs) < 0.06


def paired_sets(joint: int = 1):
    """Clean windows and the same windows with an analytic step on ``joint``'s position in half."""
    rng = np.random.default_rng(4)
    n = 40
    x = rng.normal(0, 1, (n, WINDOW, 19)).astype(np.float32)
    label = np.r_[np.ones(n // 2, int), np.zeros(n // 2, int)]
    clean = window_set(x, np.zeros(n, int), np.arange(n) * WINDOW_S)
    xa = x.copy()
    xa[: n // 2, 15:, position_channel(joint)] += 0.5
    xa[: n // 2, 15, difference_channel(joint)] += 0.5
    xa[: n // 2, :, 8 + joint] += 0.1  # a command-path attack would also move the torque
    attacked = window_set(
        xa, clean.session, clean.t_start, label=label, joint=np.where(label == 1, joint, -1),
        magnitude=label * 0.5, point=np.where(label == 1, "C", ""),
    )
    return clean, attacked


def test_zero_magnitude_control_keeps_labels_and_removes_the_injection():
    clean, attacked = paired_sets()
    z = zero_magnitude_set(clean, attacked)
    np.testing.assert_array_equal(z.x, clean.x)
    np.testing.assert_array_equal(z.label, attacked.label)
    assert np.all(z.magnitude == 0) and list(z.point) == list(attacked.point)


def test_restored_channel_control_restores_only_the_attacked_joints_columns():
    clean, attacked = paired_sets(joint=1)
    r = restored_channel_set(clean, attacked)
    cols = [position_channel(1), difference_channel(1)]
    np.testing.assert_array_equal(r.x[..., cols], clean.x[..., cols])
    np.testing.assert_array_equal(r.x[..., 9], attacked.x[..., 9])  # the torque keeps the attack
    np.testing.assert_array_equal(r.label, attacked.label)
    with pytest.raises(ValueError, match="same windows"):
        restored_channel_set(clean.take(slice(1, None)), attacked)
