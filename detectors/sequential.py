"""Sequential detection: a CUSUM over the stream of a window detector's scores.

A window detector decides on one 1.5 s window; an injection persists over many. The sequential
detector accumulates evidence over consecutive windows of one stream (one procedure, in time
order), so a shift too small to separate one window from clean noise is caught once it has
lasted long enough.

- **Stream and stride**: consecutive non-overlapping windows (stride ``WINDOW`` frames, 30 frames
  of every 5th row: 1.5 s at the twin's 100 rows/s), one decision per window. This is how the
  campaign's clean hours are cut (experiments/campaign/hours.py), so the thresholds are set on
  exactly the decisions a monitor makes, and ``twin.timebase.decisions_per_hour`` counts them.
- **Standardisation** (``Standardiser``): each score becomes z = probit(F(score)), F the mid-rank
  empirical distribution of the base detector's scores on held-out clean windows (frozen), so
  clean z is about N(0, 1) whatever the score's own scale and tails. Above the reference's
  largest score the map continues linearly with the slope of its upper tail (from the 90th
  percentile to the maximum), so a window far outside clean behaviour still counts for what it
  is: a probit alone would cap every window at about 3.2 (700 reference windows) and make even a
  blatant attack wait h / 2.7 windows. Below the smallest reference score z is held there.
- **Statistic** (``cusum``): S_t = max(0, S_{t-1} + z_t - DRIFT), alarm when S_t > h, S reset to
  0 after an alarm (a monitor that raised an alarm starts again); S = 0 at a stream's start.
  DRIFT = 0.5 is the classical reference value for a shift of one standard deviation of z.
  Written here in a few lines: ``changepoint-online`` was not taken, because the threshold must
  be calibrated on our own clean streams with resets, which is the loop below either way.
- **Thresholds** (``sequential_budget``): h per alarm budget is the smallest h at which the
  CUSUM, run over the clean CALIBRATION streams (resets after alarms), raises at most
  budget x calibration hours alarms; the false-alarm rate it gives is measured on the clean
  MEASUREMENT streams (other lanes, other seeds), with a Clopper-Pearson interval over their
  decisions and, given each stream's stratum, a cluster-bootstrap interval that resamples whole
  streams and re-sets h on every resample (``cluster_rate_ci_streams``). It is estimable only
  where both splits expect at least ``MIN_EXPECTED_EXCEEDANCES`` alarms at the budget
  (detectors.evaluation: the same rule as the window budgets).
- **Streams** (``stream_parts``): the clean hours' decisions of one lane in time order. Without
  ``stream_s`` a stream restarts at every command segment (600 s in teleoperation, 150 s
  autonomous), so its thresholds hold for monitoring that restarts as often; with ``stream_s``
  (the sequential preset's 3,600 s lanes) one stream is an hour of a lane, the CUSUM carried over
  the segment boundaries' few unscored windows, so the thresholds hold for an hour of continuous
  monitoring.
- **How far a threshold carries** (``threshold_spread``): a threshold at 1/h set on five
  calibration hours rests on five alarms. Pooling both splits' streams and re-drawing the
  calibration hours at random (whole streams, the same number of hours) shows the spread of the
  measured rate that the choice of clean hours alone produces; the committed split is one draw.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from detectors.evaluation import (
    CLUSTER_BOOT,
    MIN_EXPECTED_EXCEEDANCES,
    AlarmBudget,
    clopper_pearson,
    draw_clusters,
    resample_interval,
)
from twin.timebase import decisions_per_hour

#: CUSUM reference value k, in standard units of z (the shift it is tuned to detect is 2k).
DRIFT = 0.5
#: Bisection steps of the threshold search (h to about 2^-40 of its bracket).
BISECTION_STEPS = 40
#: Thresholds on the spread's grid (log-spaced; adjacent values 2-3 % apart) and its re-splits.
SPREAD_GRID = 400
SPREAD_RESPLITS = 200


def sequential_name(base: str) -> str:
    """The sequential detector's name over window detector ``base`` (contains ``sequential``)."""
    return f"sequential_cusum[{base}]"


def full_rate_name(base: str) -> str:
    """The row-rate monitor's name over full-rate detector ``base``: an alarm at the first row whose
    score passes the threshold (experiments.sequential.evaluate.row_budgets)."""
    return f"full_rate[{base}]"


def base_name(name: str) -> str:
    """The detector (or monitor) a ``sequential_name`` or ``full_rate_name`` is over; other names as they are."""
    for prefix in ("sequential_cusum[", "full_rate["):
        if name.startswith(prefix) and name.endswith("]"):
            return name[len(prefix):-1]
    return name


@dataclass(frozen=True)
class Standardiser:
    """Frozen map of a base detector's scores to standard-normal units (module docstring)."""

    reference: np.ndarray  #: sorted clean training scores

    @classmethod
    def fit(cls, clean_scores: np.ndarray) -> Standardiser:
        """From the base detector's scores on clean training windows (at least 10, finite)."""
        s = np.sort(np.asarray(clean_scores, float).ravel())
        if len(s) < 10:
            raise ValueError(f"Standardiser: need at least 10 clean training scores, got {len(s)}")
        if not np.isfinite(s).all():
            raise ValueError("Standardiser: clean training scores must be finite")
        return cls(s)

    def _probit(self, x: np.ndarray) -> np.ndarray:
        from scipy.special import ndtri

        n = len(self.reference)
        below = np.searchsorted(self.reference, x, side="left")
        upto = np.searchsorted(self.reference, x, side="right")
        return ndtri((below + upto + 1.0) / (2.0 * (n + 1.0)))

    def score_at(self, z: float) -> float:
        """The raw score whose standardised value is ``z`` (the inverse of ``z``): above the
        reference's largest score along the linear continuation, within it the largest reference
        score whose z is at most ``z`` (so ``z(score_at(z)) <= z``)."""
        ref = self.reference
        top, q90 = float(ref[-1]), float(np.quantile(ref, 0.9))
        z_top, z_q90 = self._probit(np.array([top]))[0], self._probit(np.array([q90]))[0]
        if z >= z_top:
            slope = (z_top - z_q90) / (top - q90) if top > q90 else 1.0 / max(float(np.std(ref)), 1e-12)
            return top + (z - z_top) / slope
        zr = self._probit(ref)
        ok = np.flatnonzero(zr <= z)
        return float(ref[ok[-1]]) if len(ok) else float(ref[0])

    def z(self, scores: np.ndarray) -> np.ndarray:
        """probit of the mid-rank empirical CDF of ``scores`` among the reference scores, continued
        linearly above the largest reference score with the upper tail's slope (module docstring)."""
        x = np.asarray(scores, float)
        if not np.isfinite(x).all():
            bad = int(np.argmax(~np.isfinite(x.ravel())))
            raise ValueError(f"Standardiser: score {bad} is not finite ({x.ravel()[bad]!r})")
        ref = self.reference
        top, q90 = float(ref[-1]), float(np.quantile(ref, 0.9))
        z_top, z_q90 = self._probit(np.array([top]))[0], self._probit(np.array([q90]))[0]
        slope = (z_top - z_q90) / (top - q90) if top > q90 else 1.0 / max(float(np.std(ref)), 1e-12)
        z = self._probit(x)
        return np.where(x > top, z_top + (x - top) * slope, z)


def largest_undetected_z(threshold: float, drift: float = DRIFT) -> float:
    """The largest standardised score one decision can carry without an alarm at ``threshold``,
    whatever came before: S >= 0, so a decision with z > threshold + drift alarms on its own. An
    attacker who stays undetected keeps every decision at or below it (the burst the issue's
    bound allows); one who stays there for long must keep z near ``drift`` (its mean) instead."""
    return float(threshold) + drift


def cusum(z: np.ndarray, threshold: float | None = None, drift: float = DRIFT) -> tuple[np.ndarray, np.ndarray]:
    """The CUSUM path S (n,) over one stream of standardised scores and the indices of its alarms
    (S > ``threshold``; S restarts at 0 after each). ``threshold`` None: no alarms, no resets.

    ``z`` (k, n): the any-alarm monitor over k detectors' scores of the same n decisions (``union``):
    one CUSUM per detector, the path their largest, an alarm when any passes the one shared
    threshold, and every CUSUM restarts after it (the monitor restarts). k = 1 is the plain CUSUM."""
    z = np.asarray(z, float)
    if z.ndim == 2:
        return _cusum_any(z, threshold, drift)
    path = np.empty(len(z))
    alarms = []
    s = 0.0
    h = math.inf if threshold is None else float(threshold)
    for i, v in enumerate(z.tolist()):
        s = max(0.0, s + v - drift)
        path[i] = s
        if s > h:
            alarms.append(i)
            s = 0.0
    return path, np.array(alarms, np.int64)


def _cusum_any(z: np.ndarray, threshold: float | None, drift: float) -> tuple[np.ndarray, np.ndarray]:
    """``cusum`` of a (k, n) stream: the largest of k CUSUMs, which restart together."""
    k, n = z.shape
    if k == 1:
        return cusum(z[0], threshold, drift)
    path = np.empty(n)
    alarms = []
    s = np.zeros(k)
    h = math.inf if threshold is None else float(threshold)
    for i in range(n):
        s = np.maximum(0.0, s + (z[:, i] - drift))
        top = float(s.max())
        path[i] = top
        if top > h:
            alarms.append(i)
            s[:] = 0.0
    return path, np.array(alarms, np.int64)


def union(zs: Sequence[np.ndarray], weights: Sequence[float] | None = None, drift: float = DRIFT) -> np.ndarray:
    """The any-alarm monitor's stream (k, n) of k detectors' standardised scores (n,) of the same
    decisions: ``cusum`` of it alarms when any detector's CUSUM passes the shared threshold.

    ``weights`` (k,): each detector's CUSUM in units of its weight (row k becomes (z - drift) / w_k
    + drift, whose CUSUM is S_k / w_k exactly), so that the shared threshold c alarms when any
    detector's own CUSUM passes c w_k: with each detector's own threshold at a budget as its weight,
    c is a common multiple of the detectors' thresholds, and a detector with a heavier clean tail
    (a higher threshold of its own) does not set everyone's."""
    lengths = {len(np.asarray(z)) for z in zs}
    if not zs or len(lengths) != 1:
        raise ValueError(f"union: need one or more score streams of equal length, got lengths {sorted(lengths)}")
    out = np.stack([np.asarray(z, float) for z in zs])
    if weights is None:
        return out
    w = np.asarray(weights, float)
    if w.shape != (len(out),) or not (w > 0).all():
        raise ValueError(f"union: need {len(out)} positive weights, got {weights}")
    return (out - drift) / w[:, None] + drift


def decisions(z: np.ndarray) -> int:
    """The decisions a stream holds: its length, or its last axis for an any-alarm stream (k, n)."""
    return int(np.shape(z)[-1])


def first_crossings(path: np.ndarray, thresholds: Sequence[float | None]) -> list[int | None]:
    """Index of the first S > h in a path without resets, per threshold (None: never or no h)."""
    out: list[int | None] = []
    for h in thresholds:
        if h is None:
            out.append(None)
            continue
        above = np.flatnonzero(path > h)
        out.append(int(above[0]) if len(above) else None)
    return out


def count_alarms(streams: Sequence[np.ndarray], threshold: float, drift: float = DRIFT) -> int:
    """Alarms of the CUSUM with resets over every stream (each from S = 0)."""
    return int(sum(len(cusum(z, threshold, drift)[1]) for z in streams))


def calibrate_threshold(streams: Sequence[np.ndarray], allowed: int, drift: float = DRIFT) -> float:
    """The smallest h (to the bisection's resolution) at which the streams raise at most
    ``allowed`` alarms (``allowed`` >= 1)."""
    if allowed < 1:
        raise ValueError(f"calibrate_threshold: need at least one allowed alarm, got {allowed}")
    lo, hi = 0.0, 1.0
    while count_alarms(streams, hi, drift) > allowed:
        lo, hi = hi, hi * 2.0
        if hi > 1e9:
            raise ValueError("calibrate_threshold: no threshold keeps the alarms within the budget")
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        if count_alarms(streams, mid, drift) > allowed:
            lo = mid
        else:
            hi = mid
    return hi


def _decisions(streams: Sequence[np.ndarray]) -> int:
    return int(sum(decisions(z) for z in streams))


def measured_rate(streams: Sequence[np.ndarray], threshold: float, row_rate_hz: float, drift: float = DRIFT,
                  confidence: float = 0.95) -> tuple[int, float, tuple[float, float]]:
    """Alarms of the CUSUM at ``threshold`` over clean ``streams``, as a count, a rate per hour
    and its Clopper-Pearson interval over the streams' decisions (per hour)."""
    n = _decisions(streams)
    if n < 1:
        raise ValueError("measured_rate: the streams hold no decision")
    dph = decisions_per_hour(row_rate_hz)
    k = count_alarms(streams, threshold, drift)
    lo, hi = clopper_pearson(k, n, confidence)
    return k, k / n * dph, (lo * dph, hi * dph)


def sequential_budget(calibration: Sequence[np.ndarray], measurement: Sequence[np.ndarray], budget_per_hour: float,
                      row_rate_hz: float, drift: float = DRIFT, min_expected: float = MIN_EXPECTED_EXCEEDANCES,
                      confidence: float = 0.95, calibration_strata: Sequence[object] | None = None,
                      measurement_strata: Sequence[object] | None = None, n_boot: int = CLUSTER_BOOT,
                      seed: int = 0, unit: str = "stream") -> AlarmBudget:
    """The CUSUM threshold at ``budget_per_hour`` alarms per procedure hour, set on the clean
    calibration streams and measured on the clean measurement streams (standardised scores, one
    per non-overlapping window of a log at ``row_rate_hz``). ``exceedances`` are alarms;
    ``fpr`` is the budget per decision. Estimable when both splits expect at least
    ``min_expected`` alarms at the budget. With each stream's stratum given on both sides
    (``calibration_strata``, ``measurement_strata``: e.g. its lane's generator/load), the rate's
    cluster-bootstrap interval resampling streams (``cluster_rate_ci_streams``)."""
    if budget_per_hour <= 0:
        raise ValueError(f"alarm budget must be > 0 alarms per hour, got {budget_per_hour}")
    if (calibration_strata is None) != (measurement_strata is None):
        raise ValueError("sequential_budget: give the strata of both splits' streams or of neither")
    dph = decisions_per_hour(row_rate_hz)
    n_cal, n_meas = _decisions(calibration), _decisions(measurement)
    fpr = budget_per_hour / dph
    allowed = math.floor(budget_per_hour * n_cal / dph + 1e-9)
    expected = budget_per_hour * n_meas / dph
    thr = exc = rate = ci = cci = None
    if allowed < 1:
        reason = (f"not estimable: {n_cal / dph:.3g} clean calibration hours allow no alarm at {budget_per_hour:g}/h "
                  f"({dph / budget_per_hour:.0f} decisions needed)")
    else:
        thr = calibrate_threshold(calibration, allowed, drift)
        if n_meas:
            exc, rate, ci = measured_rate(measurement, thr, row_rate_hz, drift, confidence)
            if calibration_strata is not None and measurement_strata is not None:
                cci = cluster_rate_ci_streams(calibration, measurement, budget_per_hour, row_rate_hz, calibration_strata,
                                              measurement_strata, n_boot, seed, confidence, drift)
        if budget_per_hour * n_cal / dph + 1e-9 < min_expected:
            reason = (f"not estimable: {n_cal / dph:.3g} clean calibration hours expect {budget_per_hour * n_cal / dph:.3g} "
                      f"alarms at {budget_per_hour:g}/h, {min_expected:g} needed ({min_expected / budget_per_hour:.3g} hours)")
        elif expected + 1e-9 < min_expected:
            reason = (f"not estimable: {n_meas / dph:.3g} clean measurement hours expect {expected:.3g} false alarms "
                      f"at {budget_per_hour:g}/h, {min_expected:g} needed ({min_expected / budget_per_hour:.3g} hours)")
        else:
            reason = "estimable"
    if cci is None:
        return AlarmBudget(float(budget_per_hour), fpr, dph, n_cal, n_meas, expected, thr, exc, rate, ci,
                           reason == "estimable", reason)
    return AlarmBudget(float(budget_per_hour), fpr, dph, n_cal, n_meas, expected, thr, exc, rate, ci,
                       reason == "estimable", reason, cci, unit, (len(calibration), len(measurement)), n_boot)


def cluster_rate_ci_streams(calibration: Sequence[np.ndarray], measurement: Sequence[np.ndarray], budget_per_hour: float,
                            row_rate_hz: float, calibration_strata: Sequence[object], measurement_strata: Sequence[object],
                            n_boot: int = CLUSTER_BOOT, seed: int = 0, confidence: float = 0.95,
                            drift: float = DRIFT) -> tuple[float, float] | None:
    """The CUSUM's counterpart of detectors.evaluation.cluster_rate_ci: a percentile interval
    (alarms per hour) of the measured false-alarm rate, resampling whole STREAMS within their
    strata on both sides, the threshold re-set on every resampled calibration side (the smallest h
    on a log grid of ``SPREAD_GRID`` values, adjacent 2-3 % apart, with at most budget x hours
    alarms, as ``threshold_spread``) and the rate measured on the resampled measurement streams.
    Resamples that allow no alarm are skipped; None when more than (1 - confidence) / 2 are."""
    cal = [np.asarray(z, float) for z in calibration]
    meas = [np.asarray(z, float) for z in measurement]
    if len(calibration_strata) != len(cal) or len(measurement_strata) != len(meas):
        raise ValueError(f"cluster_rate_ci_streams: {len(cal)} + {len(meas)} streams but {len(calibration_strata)} + "
                         f"{len(measurement_strata)} strata")
    if not cal or not meas or n_boot < 1:
        return None
    top = max(float(cusum(z, None, drift)[0].max(initial=0.0)) for z in (*cal, *meas))
    grid = np.geomspace(0.05, max(top, 0.05) * 1.01 + 1e-9, SPREAD_GRID)
    c_counts = np.stack([alarm_counts(z, grid, drift) for z in cal]).astype(float)  # (streams, grid)
    m_counts = np.stack([alarm_counts(z, grid, drift) for z in meas]).astype(float)
    c_len = np.array([decisions(z) for z in cal], float)
    m_len = np.array([decisions(z) for z in meas], float)
    dph = decisions_per_hour(row_rate_hz)

    def groups(strata: Sequence[object]) -> list[np.ndarray]:
        lab = np.array([str(x) for x in strata], dtype=object)
        return [np.flatnonzero(lab == g) for g in sorted(set(lab.tolist()))]

    gc, gm = groups(calibration_strata), groups(measurement_strata)
    rng = np.random.default_rng(seed)
    rates, skipped = [], 0
    for _ in range(n_boot):
        wc, wm = draw_clusters(gc, len(cal), rng).astype(float), draw_clusters(gm, len(meas), rng).astype(float)
        allowed = math.floor(budget_per_hour * (wc @ c_len) / dph + 1e-9)
        if allowed < 1:
            skipped += 1
            continue
        j = int(np.flatnonzero(wc @ c_counts <= allowed)[0])  # the grid's top has no alarm
        rates.append(float((wm @ m_counts[:, j]) / ((wm @ m_len) / dph)))
    return resample_interval(rates, skipped, n_boot, confidence)


def stream_parts(session: np.ndarray, t_start: np.ndarray, split: np.ndarray, want: str, window_s: float,
                 stream_s: float | None = None) -> list[tuple[object, np.ndarray]]:
    """The streams of split ``want`` among clean-hour decisions, as (lane, indices of its decisions
    in time order). ``stream_s`` None: a new stream wherever the split changes or consecutive
    windows are more than one window apart (a command segment's boundary, whose crossing windows
    are not scored). ``stream_s`` set: a stream is ``stream_s`` of a lane's time (lane time
    [k stream_s, (k + 1) stream_s)), continuing across the segment boundaries' unscored windows as a
    monitor watching the procedure would (a new stream also where the split changes)."""
    session, t_start, split = np.asarray(session), np.asarray(t_start, float), np.asarray(split)
    if stream_s is not None and not stream_s > 0:
        raise ValueError(f"stream_parts: stream_s must be None or > 0 s, got {stream_s}")
    out = []
    for s in sorted(set(session.tolist()), key=str):
        ix = np.flatnonzero(session == s)
        ix = ix[np.argsort(t_start[ix], kind="stable")]
        t = t_start[ix]
        if stream_s is None:
            cut = np.diff(t) > 1.5 * window_s
        else:
            k = np.floor(t / stream_s + 1e-9)
            cut = k[1:] != k[:-1]
        change = split[ix][1:] != split[ix][:-1]
        cuts = np.flatnonzero(cut | change) + 1
        for part in np.split(ix, cuts):
            if len(part) and split[part[0]] == want:
                out.append((s, part))
    return out


def streams_of(session: np.ndarray, t_start: np.ndarray, split: np.ndarray, values: np.ndarray, want: str,
               window_s: float, stream_s: float | None = None) -> list[np.ndarray]:
    """Cut clean-hour decisions into streams (``stream_parts``): the ``values`` of each stream of
    split ``want`` (along the last axis: (k, n) values of an any-alarm monitor give (k, m) streams)."""
    values = np.asarray(values, float)
    return [values[..., part] for _, part in stream_parts(session, t_start, split, want, window_s, stream_s)]


def alarm_counts(z: np.ndarray, thresholds: np.ndarray, drift: float = DRIFT) -> np.ndarray:
    """Alarms of the CUSUM with resets over one stream at each of ``thresholds`` (the same as
    ``count_alarms([z], h)`` per h, all thresholds in one pass; ``z`` (k, n): the any-alarm monitor)."""
    h = np.asarray(thresholds, float)
    z = np.asarray(z, float)
    if z.ndim == 2 and len(z) == 1:
        z = z[0]
    n = np.zeros(len(h), np.int64)
    if z.ndim == 2:
        s2 = np.zeros((len(z), len(h)))
        for i in range(z.shape[1]):
            s2 = np.maximum(0.0, s2 + (z[:, i] - drift)[:, None])
            hit = s2.max(axis=0) > h
            n += hit
            s2[:, hit] = 0.0
        return n
    s = np.zeros(len(h))
    for v in z.tolist():
        s = np.maximum(0.0, s + (v - drift))
        hit = s > h
        n += hit
        s[hit] = 0.0
    return n


def threshold_spread(calibration: Sequence[np.ndarray], measurement: Sequence[np.ndarray],
                     budgets_per_hour: Sequence[float], row_rate_hz: float, resplits: int = SPREAD_RESPLITS,
                     seed: int = 0, drift: float = DRIFT) -> list[dict]:
    """Per budget, the measured false-alarm rate (alarms per hour) over ``resplits`` random
    re-splits of the pooled clean streams: whole streams are drawn in random order into the
    calibration part until it holds as many decisions as ``calibration`` does, the threshold is
    set there as in ``sequential_budget`` (the smallest h, on a log grid of ``SPREAD_GRID``
    values, with at most budget x hours alarms) and the rate is measured on the rest. Returns
    per budget the rate's 5th, 50th and 95th percentiles and the fractions of re-splits above
    the budget and above twice it (None where the calibration hours allow no alarm)."""
    streams = [np.asarray(z, float) for z in (*calibration, *measurement)]
    if not calibration or not measurement:
        raise ValueError("threshold_spread: need calibration and measurement streams")
    lengths = np.array([decisions(z) for z in streams])
    n_cal = _decisions(calibration)
    top = max(float(cusum(z, None, drift)[0].max(initial=0.0)) for z in streams)
    grid = np.geomspace(0.05, max(top, 0.05) * 1.01 + 1e-9, SPREAD_GRID)
    counts = np.stack([alarm_counts(z, grid, drift) for z in streams])  # (streams, grid)
    dph = decisions_per_hour(row_rate_hz)
    rng = np.random.default_rng(seed)
    rates: dict[float, list[float]] = {float(b): [] for b in budgets_per_hour}
    for _ in range(resplits):
        order = rng.permutation(len(streams))
        k = int(np.searchsorted(np.cumsum(lengths[order]), n_cal)) + 1
        cal, meas = order[:k], order[k:]
        if not len(meas):
            raise ValueError("threshold_spread: the calibration part takes every stream")
        c, m = counts[cal].sum(axis=0), counts[meas].sum(axis=0)
        hours_cal, hours_meas = lengths[cal].sum() / dph, lengths[meas].sum() / dph
        for b in rates:
            allowed = math.floor(b * hours_cal + 1e-9)
            if allowed >= 1:
                j = int(np.flatnonzero(c <= allowed)[0])  # the grid's top has no alarm
                rates[b].append(float(m[j] / hours_meas))
    out = []
    for b, r in rates.items():
        if not r:
            out.append({"budget_per_h": b, "resplits": 0, "rate_per_h": None, "above_budget": None, "above_twice": None})
            continue
        x = np.array(r)
        q = np.quantile(x, [0.05, 0.5, 0.95])
        out.append({"budget_per_h": b, "resplits": len(r),
                    "rate_per_h": {"q05": float(q[0]), "q50": float(q[1]), "q95": float(q[2])},
                    "above_budget": float(np.mean(x > b)), "above_twice": float(np.mean(x > 2 * b))})
    return out
