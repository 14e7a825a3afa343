"""Evaluation shared by all detectors: AUC, floors, their bootstrap, alarm budgets, controls
(including a planted shortcut the retrained controls must catch)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import binomtest, mannwhitneyu, norm

from detectors.base import Detector
from detectors.evaluation import (
    BUDGETS_PER_HOUR,
    ControlData,
    alarm_budget,
    auc,
    auc_curve,
    bootstrap_auc_ci,
    bootstrap_floor_ci,
    clean_threshold,
    clopper_pearson,
    control_verdict,
    decisions_per_hour,
    detection_rates,
    equal_shares,
    floor,
    grid_floor,
    labelled_auc,
    on_realised,
    restored_channel_set,
    retrained_controls,
    shuffle_within_sessions,
    shuffled_labels_auc,
    thin_non_overlapping,
    zero_magnitude_set,
)
from detectors.windows import WINDOW, WindowSet, concat, difference_channel, position_channel, window_set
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


def test_sustained_floor_ignores_a_crossing_the_curve_falls_back_from():
    grid = np.array([0.1, 0.2, 0.4, 0.8, 1.6])
    v = [0.5, 0.95, 0.7, 0.92, 0.99]  # crosses at 0.2, falls back, crosses for good between 0.4 and 0.8
    assert floor(grid, v, kind="first") == pytest.approx(np.exp(np.log(0.1) + 0.4 / 0.45 * np.log(2)))
    sustained = floor(grid, v, kind="sustained")
    assert 0.4 < sustained < 0.8
    assert sustained == pytest.approx(np.exp(np.log(0.4) + (0.2 / 0.22) * np.log(2)))
    assert floor(grid, [0.5, 0.95, 0.99, 0.99, 0.8], kind="sustained") is None
    with pytest.raises(ValueError, match="kind"):
        floor(grid, v, kind="median")


def test_floors_at_the_grid_edges_are_bounds():
    grid = np.array([0.1, 0.2, 0.4])
    assert grid_floor(grid, [0.95, 0.97, 0.99]) == grid_floor(grid, [0.95, 0.97, 0.99], kind="sustained")
    low = grid_floor(grid, [0.95, 0.97, 0.99])
    assert (low.value, low.bound) == (0.1, "<=")
    high = grid_floor(grid, [0.5, 0.6, 0.7])
    assert (high.value, high.bound) == (0.4, ">")
    inside = grid_floor(grid, [0.5, 0.95, 0.99])
    assert inside.bound == "=" and 0.1 < inside.value < 0.2
    # a curve at the level on the first magnitude that falls back and recovers: sustained is inside
    assert grid_floor(grid, [0.95, 0.5, 0.99]).bound == "="
    assert grid_floor(grid, [0.95, 0.5, 0.99], kind="first").bound == "<="


def test_on_realised_matches_floor_on_an_increasing_realised_axis():
    grid = np.geomspace(0.01, 1.0, 5)
    realised = grid * np.array([0.5, 0.6, 0.7, 0.8, 0.9])
    aucs = np.array([0.5, 0.6, 0.85, 0.95, 1.0])
    assert on_realised(floor(grid, aucs), grid, realised) == pytest.approx(floor(realised, aucs))
    assert on_realised(None, grid, realised) is None
    assert on_realised(grid[0], grid, np.r_[0.0, realised[1:]]) == 0.0
    with pytest.raises(ValueError, match="one realised value"):
        on_realised(0.1, grid, realised[:3])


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


def test_clopper_pearson_matches_scipy_and_covers_the_edges():
    for k, n in ((0, 100), (3, 100), (10, 24_000), (50, 50)):
        lo, hi = clopper_pearson(k, n)
        ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
        assert lo == pytest.approx(ref.low, abs=1e-12) and hi == pytest.approx(ref.high, abs=1e-12)
    assert clopper_pearson(0, 10)[0] == 0.0 and clopper_pearson(10, 10)[1] == 1.0
    with pytest.raises(ValueError):
        clopper_pearson(5, 3)


def test_alarm_budget_sets_on_calibration_and_measures_on_other_decisions():
    rng = np.random.default_rng(3)
    dph = decisions_per_hour(RATE)
    cal, meas = rng.normal(0, 1, int(10.5 * dph)), rng.normal(0, 1, int(10.5 * dph))  # 10.5 h of decisions each
    for budget in BUDGETS_PER_HOUR:
        b = alarm_budget(cal, meas, budget, RATE)
        assert b.estimable and b.expected_exceedances >= 10 and b.calibration_expected >= 10 and b.clean_decisions == len(meas)
        assert b.threshold == clean_threshold(cal, budget / dph)
        assert b.exceedances == int(np.sum(meas > b.threshold))
        lo, hi = b.rate_ci
        assert lo <= b.rate_per_h <= hi
        assert b.rate_per_h == pytest.approx(b.exceedances / len(meas) * dph)
    # the interval covers the threshold's exact false-alarm rate (N(0, 1) scores) about 95 % of the time
    covered = []
    for seed in range(40):
        r = np.random.default_rng(100 + seed)
        b = alarm_budget(r.normal(0, 1, 12_000), r.normal(0, 1, 25_200), 5.0, 100.0)
        covered.append(b.rate_ci[0] <= norm.sf(b.threshold) * 2400 <= b.rate_ci[1])
    assert np.mean(covered) >= 0.85
    # a threshold set on the measurement decisions themselves would be biased low; here they differ
    assert alarm_budget(cal, meas, 1.0, RATE).threshold != clean_threshold(meas, 1 / dph)


def test_alarm_budget_is_not_estimable_without_enough_clean_hours():
    rng = np.random.default_rng(4)
    dph = decisions_per_hour(RATE)
    cal, meas = rng.normal(0, 1, int(2 * dph)), rng.normal(0, 1, int(9.5 * dph))
    b = alarm_budget(cal, meas, 1.0, RATE)  # 2 expected calibration exceedances and 9.5 expected false alarms: both < 10
    assert not b.estimable and b.threshold is not None and "not estimable" in b.reason
    assert alarm_budget(cal, meas, 5.0, RATE).estimable
    few = alarm_budget(cal[:100], meas, 1.0, RATE)  # no threshold at 1/h from 100 decisions
    assert not few.estimable and few.threshold is None and few.exceedances is None
    # decisions per hour follow the row rate: at 100 rows/s, 1/h is 1 in 2,400 decisions
    assert alarm_budget(cal, meas, 1.0, 100.0).fpr == pytest.approx(1 / 2400)
    with pytest.raises(ValueError):
        alarm_budget(cal, meas, 0.0, RATE)


def test_detection_rates_and_the_floor_at_a_budget():
    rng = np.random.default_rng(5)
    mags = np.array([0.5, 1.0, 2.0, 4.0, 8.0])
    attacked = [rng.normal(m, 1, 500) for m in mags]
    rates = detection_rates(3.4, attacked)
    assert np.all(np.diff(rates) >= 0) and rates[-1] == 1.0
    f = grid_floor(mags, rates)
    assert f.bound == "=" and 4.0 < f.value < 8.0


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


def test_shuffle_within_sessions_keeps_each_sessions_share():
    labels = np.r_[np.ones(30, int), np.zeros(70, int)]
    sessions = np.repeat(np.arange(4), 25)
    got = shuffle_within_sessions(labels, sessions, seed=1)
    for s in range(4):
        assert got[sessions == s].sum() == labels[sessions == s].sum()
    assert not np.array_equal(got, labels)
    np.testing.assert_array_equal(got, shuffle_within_sessions(labels, sessions, seed=1))


def test_bootstrap_auc_ci_brackets_the_auc():
    rng = np.random.default_rng(6)
    sess = np.repeat(np.arange(12), 30)
    pos, neg = rng.normal(1, 1, len(sess)), rng.normal(0, 1, len(sess))
    lo, hi = bootstrap_auc_ci(pos, sess, neg, sess, n_boot=100, seed=0)
    assert lo < auc(pos, neg) < hi


# --- controls that can fail: a planted shortcut ------------------------------------------------


class MeanLogistic(Detector):
    """A small supervised detector for the control tests: logistic regression on each window's
    channel means (it learns whatever separates the labels, a shortcut included)."""

    from dataclasses import dataclass as _dc

    @_dc(frozen=True)
    class _Cfg:
        seed: int = 0

    config_type = _Cfg

    def fit(self, train: WindowSet) -> MeanLogistic:
        from sklearn.linear_model import LogisticRegression

        self.model_ = LogisticRegression(max_iter=500).fit(train.x.mean(axis=1), train.label)
        self.fitted_ = True
        return self

    def score(self, windows: WindowSet) -> np.ndarray:
        return self.model_.decision_function(windows.x.mean(axis=1))

    def _state(self) -> dict:
        return {}

    def _restore(self, state: dict) -> None:
        pass


def control_split(sessions: range, shortcut: bool, seed: int, per: int = 80) -> ControlData:
    """Synthetic windows of ``sessions``: noise, and injected windows with a step on channel 0 in
    their second half. Clean design: every session has 25 % injected windows. With ``shortcut``,
    odd sessions have 60 % and even ones 10 %, and every window of an odd session carries an
    offset on channel 5: a session feature that predicts the label without the injection."""
    rng = np.random.default_rng(seed)
    clean, inj, twin = [], [], []
    for s in sessions:
        share = (0.6 if s % 2 else 0.1) if shortcut else 0.25
        n_pos = int(round(per * share))
        x = rng.normal(0, 1, (per, WINDOW, 19)).astype(np.float32)
        if shortcut and s % 2:
            x[:, :, 5] += 0.8
        t = np.arange(per) * WINDOW_S
        ses = np.full(per, s)
        xa = x[:n_pos].copy()
        xa[:, WINDOW // 2:, 0] += 1.0
        label1 = np.ones(n_pos, int)
        clean.append(window_set(x[n_pos:], ses[n_pos:], t[n_pos:]))
        twin.append(window_set(x[:n_pos], ses[:n_pos], t[:n_pos]))
        inj.append(window_set(xa, ses[:n_pos], t[:n_pos], label=label1, joint=np.zeros(n_pos, int), point=np.full(n_pos, "C"),
                              pattern=np.full(n_pos, "step")))
    return ControlData(concat(clean), concat(inj), concat(twin))


def run_controls(shortcut: bool) -> dict:
    train, test = control_split(range(0, 24), shortcut, 1), control_split(range(100, 124), shortcut, 2)

    def fresh(tr: WindowSet, va: WindowSet | None) -> Detector:
        return MeanLogistic().fit(tr)

    fitted = fresh(train.windows("attacked"), None)
    return retrained_controls(fresh, fitted, train, None, test, seed=0, n_boot=50)


def test_retrained_controls_pass_on_a_clean_design():
    c = run_controls(shortcut=False)
    # every session holds 25 % positives: the within-session shuffle is fixed at chance and says so
    assert c["shuffled_labels"]["retrained"] and c["shuffled_labels"]["verdict"] == "cannot fail"
    assert c["shuffled_labels"]["passes"] is False
    z = c["zero_magnitude"]
    assert z["retrained"] and z["holds_chance"] and z["ci"][0] < z["auc"] < z["ci"][1]
    # the attacked AUC lies outside the zero-magnitude interval: the control passes, pooled and per cell
    assert c["attacked"]["auc"] > 0.9 and z["attacked_outside"] and z["verdict"] == "pass" and z["passes"]
    assert set(c["cells"]) == {"C/step"} and c["cells"]["C/step"]["zero_magnitude"]["verdict"] == "pass"
    assert not c["restored_channel"]["retrained"]
    assert c["restored_channel"]["verdict"] == "pass"  # the step is all on the restored channel


def test_retrained_controls_catch_a_planted_shortcut():
    c = run_controls(shortcut=True)
    # retrained on data without the attack, the detector still separates the labels through the
    # session offset: both retrained controls fail, as they must (shares differ: the shuffle can fail)
    for name in ("zero_magnitude", "shuffled_labels"):
        assert c[name]["verdict"] == "fail" and not c[name]["holds_chance"] and c[name]["auc"] > 0.6, (name, c[name])
    # the old, unretrained shuffled-labels control (fixed scores, labels permuted) cannot see it
    w = control_split(range(100, 124), True, 2).windows("attacked")
    fitted = MeanLogistic().fit(control_split(range(0, 24), True, 1).windows("attacked"))
    assert abs(shuffled_labels_auc(fitted.score(w), w.label, seed=0) - 0.5) < 0.05


def test_control_verdict_reads_the_interval_and_the_attacked_auc():
    assert control_verdict([0.40, 0.60], 0.95)["verdict"] == "pass"
    assert control_verdict([0.40, 0.60], 0.55) == {"holds_chance": True, "attacked_outside": False,
                                                   "verdict": "uninformative"}
    assert control_verdict([0.514, 0.582], 0.548)["verdict"] == "fail"  # excludes 0.5, though within 0.05 of it
    assert control_verdict([0.45, 0.55], 0.536)["verdict"] == "uninformative"  # an attacked AUC near chance
    assert control_verdict([0.48, 0.52], 0.9, can_fail=False)["verdict"] == "cannot fail"
    assert control_verdict([None, None], 0.9)["verdict"] is None


def test_equal_shares():
    sessions = np.repeat(np.arange(3), 10)
    assert equal_shares(np.tile(np.r_[np.ones(3), np.zeros(7)], 3), sessions)
    assert not equal_shares(np.r_[np.ones(3), np.zeros(7), np.ones(5), np.zeros(5), np.ones(3), np.zeros(7)], sessions)
