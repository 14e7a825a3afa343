"""The alarm budget's cluster-bootstrap interval (detectors.evaluation.cluster_rate_ci) and the
>= 10 expected exceedances rule on both clean splits."""

from __future__ import annotations

import numpy as np
import pytest

from detectors.evaluation import Clusters, alarm_budget, clean_threshold, cluster_rate_ci
from twin.timebase import decisions_per_hour

RATE = 100.0  #: rows/s: 2,400 decisions per hour
SEGMENT = 400  #: decisions per cluster (a 600 s command segment at 100 rows/s)


def _split(rng: np.random.Generator, hours: float, offset_sd: float) -> tuple[np.ndarray, Clusters]:
    """``hours`` of clean decisions in segments of SEGMENT, each segment's scores shifted by its own
    N(0, offset_sd) offset (0: independent decisions)."""
    n_seg = int(hours * decisions_per_hour(RATE)) // SEGMENT
    offsets = np.repeat(rng.normal(0.0, offset_sd, n_seg), SEGMENT)
    return rng.normal(0.0, 1.0, n_seg * SEGMENT) + offsets, Clusters(np.repeat(np.arange(n_seg), SEGMENT), None, "segment")


def _budgets(budget: float, hours: float, offset_sd: float, seeds: int) -> list:
    out = []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        (cal, cc), (meas, mc) = _split(rng, hours, offset_sd), _split(rng, hours, offset_sd)
        out.append(alarm_budget(cal, meas, budget, RATE, calibration_clusters=cc, measurement_clusters=mc,
                                n_boot=300, seed=seed))
    return out


def test_under_perfect_transfer_the_cluster_interval_covers_the_budget():
    # independent N(0, 1) decisions on both sides: the threshold transfers; what varies is which
    # clean decisions set it and which measure it. The interval holds both, so it covers the budget.
    bs = _budgets(20.0, 5.0, 0.0, 30)
    covered = [b.cluster_ci[0] <= 20.0 <= b.cluster_ci[1] for b in bs]
    assert np.mean(covered) >= 0.85
    for b in bs:
        assert b.estimable and b.cluster_unit == "segment" and b.clusters == (30, 30) and b.cluster_boot == 300
        assert b.cluster_ci[0] <= b.rate_per_h <= b.cluster_ci[1]


def test_with_clustered_decisions_it_is_wider_than_clopper_pearson_and_still_covers():
    # every segment's clean scores carry an offset (a lane's, a procedure's): decisions are not
    # independent, Clopper-Pearson (given the threshold, independent decisions) is too narrow
    bs = _budgets(20.0, 5.0, 0.3, 30)
    width_cp = np.mean([b.rate_ci[1] - b.rate_ci[0] for b in bs])
    width_cl = np.mean([b.cluster_ci[1] - b.cluster_ci[0] for b in bs])
    assert width_cl > 1.8 * width_cp
    cp_covered = np.mean([b.rate_ci[0] <= 20.0 <= b.rate_ci[1] for b in bs])
    cl_covered = np.mean([b.cluster_ci[0] <= 20.0 <= b.cluster_ci[1] for b in bs])
    assert cl_covered >= 0.85 and cp_covered < 0.75


def test_identical_clusters_give_the_point_estimate_exactly():
    # every cluster holds the same scores: any resample is the same multiset repeated, so the
    # re-set threshold and the measured rate are alarm_budget's own (the weighted quantile is clean_threshold's)
    rng = np.random.default_rng(7)
    one_c, one_m = rng.normal(0, 1, 1000), rng.normal(0.1, 1, 1000)
    cal, meas = np.tile(one_c, 10), np.tile(one_m, 12)
    cc, mc = Clusters(np.repeat(np.arange(10), 1000)), Clusters(np.repeat(np.arange(12), 1000))
    dph = decisions_per_hour(RATE)
    for budget in (100.0, 20.0):
        b = alarm_budget(cal, meas, budget, RATE, calibration_clusters=cc, measurement_clusters=mc, n_boot=50)
        assert b.threshold == clean_threshold(cal, budget / dph)
        assert b.cluster_ci == pytest.approx((b.rate_per_h, b.rate_per_h), abs=1e-9)


def test_strata_keep_the_mix_of_procedures():
    # two procedure types, one never alarming: resampling within them keeps half of each side in
    # each, resampling across them does not, so the stratified interval is narrower
    rng = np.random.default_rng(11)
    n = 20 * SEGMENT

    def side() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        quiet, loud = rng.normal(-3, 0.3, n), rng.normal(0, 1, n)
        return (np.concatenate([quiet, loud]), np.repeat(np.arange(40), SEGMENT),
                np.array(["sweep"] * n + ["teleop"] * n, dtype=object))

    (c, cl_c, st_c), (m, cl_m, st_m) = side(), side()
    strat = cluster_rate_ci(c, Clusters(cl_c, st_c), m, Clusters(cl_m, st_m), 20.0, RATE, n_boot=300)
    flat = cluster_rate_ci(c, Clusters(cl_c), m, Clusters(cl_m), 20.0, RATE, n_boot=300)
    assert strat is not None and flat is not None
    assert strat[1] - strat[0] < flat[1] - flat[0]
    assert cluster_rate_ci(c, Clusters(cl_c, st_c), m, Clusters(cl_m, st_m), 20.0, RATE, n_boot=300) == strat  # seeded


def test_bad_cluster_input_names_what_is_wrong():
    c, m = np.zeros(100), np.zeros(100)
    with pytest.raises(ValueError, match="calibration has 100 scores but 99 cluster labels"):
        cluster_rate_ci(c, Clusters(np.zeros(99)), m, Clusters(np.zeros(100)), 20.0, RATE)
    with pytest.raises(ValueError, match="clusters of both splits or of neither"):
        alarm_budget(c, m, 20.0, RATE, calibration_clusters=Clusters(np.zeros(100)))
    with pytest.raises(ValueError, match="stratum has 3 labels"):
        Clusters(np.zeros(4), np.zeros(3))


def test_a_budget_needs_ten_expected_exceedances_on_the_calibration_side_too():
    rng = np.random.default_rng(4)
    dph = decisions_per_hour(RATE)
    meas = rng.normal(0, 1, int(10.5 * dph))
    cal = rng.normal(0, 1, int(5 * dph))  # 5 h: 5 expected exceedances at 1/h
    b = alarm_budget(cal, meas, 1.0, RATE)
    assert b.threshold is not None and b.rate_per_h is not None  # placed and measured, but not estimable
    assert not b.estimable and "calibration decisions expect 5 exceedances" in b.reason
    assert b.calibration_expected == pytest.approx(5.0)
    assert alarm_budget(cal, meas, 5.0, RATE).estimable  # 25 and 52.5 expected
    assert alarm_budget(rng.normal(0, 1, int(10.5 * dph)), meas, 1.0, RATE).estimable


def test_hour_long_streams_carry_the_cusum_over_segment_boundaries():
    from detectors.sequential import stream_parts, streams_of

    # one lane, 1.5 s windows, a segment boundary (a missing window) at 6 s, an hour boundary at 9 s
    t = np.array([0.0, 1.5, 3.0, 4.5, 7.5, 9.0, 10.5])
    session, split, v = np.array(["a"] * 7), np.array(["calibration"] * 7), np.arange(7.0)
    per_segment = streams_of(session, t, split, v, "calibration", 1.5)
    assert [x.tolist() for x in per_segment] == [[0, 1, 2, 3], [4, 5, 6]]  # restarts at the gap
    hourly = stream_parts(session, t, split, "calibration", 1.5, stream_s=9.0)
    assert [(lane, ix.tolist()) for lane, ix in hourly] == [("a", [0, 1, 2, 3, 4]), ("a", [5, 6])]
    with pytest.raises(ValueError, match="stream_s"):
        stream_parts(session, t, split, "calibration", 1.5, stream_s=0.0)


def test_the_cusum_budget_has_a_stream_bootstrap_and_the_calibration_rule():
    from detectors.sequential import sequential_budget

    dph = decisions_per_hour(RATE)

    def streams(rng: np.random.Generator, n: int, offset_sd: float) -> list[np.ndarray]:
        return [rng.standard_normal(int(dph)) + rng.normal(0, offset_sd) for _ in range(n)]

    widths = {}
    for sd in (0.0, 0.3):
        rng = np.random.default_rng(5)
        cal, meas = streams(rng, 12, sd), streams(rng, 12, sd)
        strata = ["teleop/unloaded", "sweep/unloaded"] * 6
        b = sequential_budget(cal, meas, 20.0, RATE, calibration_strata=strata, measurement_strata=strata,
                              n_boot=200, unit="stream")
        assert b.estimable and b.clusters == (12, 12) and b.cluster_unit == "stream" and b.cluster_boot == 200
        assert b.cluster_ci[0] <= b.rate_per_h <= b.cluster_ci[1]
        widths[sd] = b.cluster_ci[1] - b.cluster_ci[0]
    assert widths[0.3] > 1.5 * widths[0.0]  # stream offsets widen it
    rng = np.random.default_rng(6)
    five = sequential_budget(streams(rng, 5, 0.0), streams(rng, 12, 0.0), 1.0, RATE)  # 5 h: 5 alarms allowed
    assert five.threshold is not None and not five.estimable and "calibration hours expect 5" in five.reason
