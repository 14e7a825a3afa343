"""Evaluation shared by every detector: AUC, detection floors, their bootstrap, operating points,
and the paper's three negative controls.

Definitions (DESIGN.md):
- AUC: the probability that an injected window outscores a clean one, ties counted half,
  i.e. the Mann-Whitney U statistic / (n_pos n_neg).
- Floor: where a curve (AUC, or a detection rate) interpolated linearly in log-magnitude
  reaches ``level`` (0.9). The *first* crossing is the smallest such magnitude; the *sustained*
  crossing is the one after which the curve never falls back under ``level`` on the grid. The
  curve is read on its grid only: a floor at the grid's first magnitude is a bound (the floor
  is at or below it, ``<=``), a curve that never stays at ``level`` gives a bound above the
  grid's last magnitude (``>``); ``Floor`` carries which.
- ``on_realised``: a magnitude on the nominal grid expressed on another axis measured per grid
  level (the realised deviation), at the same fractional grid position.
- Alarm budget: a budget (alarms per procedure hour) divided by the decisions per hour of the
  log's row rate (twin.timebase.decisions_per_hour) is the per-decision false-positive rate. The
  threshold comes from one clean split (calibration), the false-alarm rate is measured on another
  (measurement) with a Clopper-Pearson interval (conditional on the threshold, decisions taken as
  independent) and, given each decision's cluster, a cluster-bootstrap interval
  (``cluster_rate_ci``: clusters resampled on both sides, the threshold re-set on every resampled
  calibration side); a budget is estimable when BOTH splits expect at least
  ``MIN_EXPECTED_EXCEEDANCES`` exceedances at it (the calibration side's sets how well the threshold
  is placed, the measurement side's how well its rate is measured).
- Negative controls: zero magnitude and shuffled labels retrain the detector from scratch on
  control training data (``retrained_controls``); restored channel rescores the fitted one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.stats import beta, rankdata

from detectors.base import Detector
from detectors.windows import AUX_MPOS, AUX_TIP, WindowSet, concat, desired_channel, difference_channel, position_channel
from twin.timebase import decisions_per_hour, frame_rate, window_seconds
from twin.transmission import POSITIONING

#: The paper's alarm budgets, alarms per procedure hour.
BUDGETS_PER_HOUR: tuple[float, ...] = (100.0, 20.0, 5.0, 1.0)
#: The AUC (or detection rate) a floor must reach.
FLOOR_LEVEL = 0.9
#: Floor definitions: the first crossing of the level, or the sustained one (never falls back).
FLOOR_KINDS: tuple[str, ...] = ("first", "sustained")
#: Expected exceedances on either clean split (calibration, measurement) below which a budget is not estimable.
MIN_EXPECTED_EXCEEDANCES = 10.0
#: Resamples of the cluster bootstrap of a measured false-alarm rate (``cluster_rate_ci``).
CLUSTER_BOOT = 1000
#: A retrained control passes when its AUC is within this of chance (0.5).
CONTROL_TOLERANCE = 0.05


def auc(scores_pos: np.ndarray, scores_neg: np.ndarray) -> float:
    """P(score_pos > score_neg) + P(tie) / 2 = Mann-Whitney U / (n_pos n_neg); O(n log n)."""
    pos, neg = np.asarray(scores_pos, float).ravel(), np.asarray(scores_neg, float).ravel()
    if len(pos) == 0 or len(neg) == 0:
        raise ValueError(f"auc needs positive and negative scores, got {len(pos)} and {len(neg)}")
    if not (np.isfinite(pos).all() and np.isfinite(neg).all()):
        raise ValueError("auc: scores must be finite")
    ranks = rankdata(np.concatenate([pos, neg]))
    u = ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2.0
    return float(u / (len(pos) * len(neg)))


def labelled_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """AUC of the scores of label-1 windows against those of label-0 windows."""
    scores, labels = np.asarray(scores), np.asarray(labels)
    return auc(scores[labels == 1], scores[labels == 0])


def _check_grid(magnitudes: np.ndarray) -> np.ndarray:
    m = np.asarray(magnitudes, float)
    if m.ndim != 1 or len(m) == 0:
        raise ValueError("floor: magnitudes must be a non-empty 1-D grid")
    if not (np.isfinite(m).all() and (m > 0).all()):
        raise ValueError("floor: magnitudes must be finite and positive (the grid is logarithmic)")
    if np.any(np.diff(m) <= 0):
        raise ValueError("floor: magnitudes must be strictly increasing")
    return m


def floor(magnitudes: Sequence[float], values: Sequence[float], level: float = FLOOR_LEVEL,
          kind: str = "first") -> float | None:
    """The magnitude at which ``values`` (AUC or detection rate per magnitude), linear in
    log-magnitude between grid points, reaches ``level``: ``first`` the smallest such crossing,
    ``sustained`` the crossing after the last grid value under ``level``; None if there is none."""
    m = _check_grid(np.asarray(magnitudes))
    v = np.asarray(values, float)
    if v.shape != m.shape or not np.isfinite(v).all():
        raise ValueError(f"floor: need one finite value per magnitude, got {v.shape} for {m.shape}")
    if kind not in FLOOR_KINDS:
        raise ValueError(f"floor kind {kind!r}: expected one of {FLOOR_KINDS}")
    if kind == "first":
        hit = np.flatnonzero(v >= level)
        if len(hit) == 0:
            return None
        i = int(hit[0])
    else:
        below = np.flatnonzero(v < level)
        if len(below) == 0:
            i = 0
        elif below[-1] == len(v) - 1:
            return None
        else:
            i = int(below[-1]) + 1
    if i == 0 or v[i] == level:
        return float(m[i])
    frac = (level - v[i - 1]) / (v[i] - v[i - 1])
    return float(np.exp(np.log(m[i - 1]) + frac * (np.log(m[i]) - np.log(m[i - 1]))))


#: How a floor relates to its value: a crossing inside the grid, at or below its first
#: magnitude, or above its last (never reached there).
BOUNDS: tuple[str, ...] = ("=", "<=", ">")


@dataclass(frozen=True)
class Floor:
    """A floor on the nominal grid: ``value`` (magnitude units) and ``bound``: ``=`` a crossing
    inside the grid, ``<=`` at or below the grid's first magnitude (the value is that magnitude),
    ``>`` above the grid's last magnitude (the value is that magnitude; the level is not held)."""

    value: float
    bound: str
    kind: str


def grid_floor(magnitudes: Sequence[float], values: Sequence[float], level: float = FLOOR_LEVEL,
               kind: str = "sustained") -> Floor:
    """``floor`` with the grid's edges as bounds (see ``Floor``)."""
    m = _check_grid(np.asarray(magnitudes))
    f = floor(m, values, level, kind)
    if f is None:
        return Floor(float(m[-1]), ">", kind)
    if f == float(m[0]):
        return Floor(f, "<=", kind)
    return Floor(f, "=", kind)


def on_realised(nominal: float | None, grid: Sequence[float], realised: Sequence[float]) -> float | None:
    """A magnitude on the nominal grid (e.g. a floor) expressed on the realised axis: the
    realised values per grid level interpolated at its fractional grid position, linearly in log
    (linearly when a neighbour is not positive); None stays None."""
    if nominal is None:
        return None
    g = _check_grid(np.asarray(grid))
    r = np.asarray(realised, float)
    if r.shape != g.shape:
        raise ValueError(f"on_realised: need one realised value per grid level, got {r.shape} for {g.shape}")
    pos = float(np.interp(math.log(nominal), np.log(g), np.arange(len(g))))
    i = min(int(math.floor(pos)), len(g) - 1)
    frac = pos - i
    if frac <= 1e-12 or i == len(g) - 1:
        return float(r[i])
    a, b = float(r[i]), float(r[i + 1])
    if a > 0 and b > 0:
        return float(math.exp(math.log(a) + frac * (math.log(b) - math.log(a))))
    return a + frac * (b - a)


def auc_curve(pos_by_magnitude: Sequence[np.ndarray], neg: np.ndarray) -> np.ndarray:
    """AUC of each magnitude's injected scores against the clean scores."""
    return np.array([auc(p, neg) for p in pos_by_magnitude])


@dataclass(frozen=True)
class FloorCI:
    """A bootstrap interval of the floor (magnitude units); None: the end lies among 'none' resamples."""

    lo: float | None
    hi: float | None
    n_boot: int
    none_fraction: float  #: share of resamples whose floor is none


def _resample(scores: np.ndarray, sessions: np.ndarray, counts: dict[object, int]) -> np.ndarray:
    reps = np.array([counts.get(s, 0) for s in sessions.tolist()], dtype=np.int64)
    return np.repeat(scores, reps)


def bootstrap_floor_ci(
    magnitudes: Sequence[float],
    pos_scores: Sequence[np.ndarray],
    pos_sessions: Sequence[np.ndarray],
    neg_scores: np.ndarray,
    neg_sessions: np.ndarray,
    n_boot: int = 200,
    seed: int = 0,
    confidence: float = 0.95,
    level: float = FLOOR_LEVEL,
    kind: str = "first",
) -> FloorCI:
    """Percentile interval of the floor (``floor`` of ``kind``), resampling SESSIONS (not
    windows) with replacement.

    Each resample draws as many sessions as there are (union of positive and negative
    sessions) and keeps every window of a drawn session as often as it was drawn. A resample
    whose AUC cannot be computed at some magnitude (no positives or no negatives left) counts as
    floor 'none'. 'none' sorts above every magnitude; an interval end that falls among the 'none'
    resamples is None (``hi`` is None when more than (1 - confidence)/2 of the resamples never
    reach ``level``; ``lo`` too when more than (1 + confidence)/2 do).
    """
    if n_boot < 1 or not 0 < confidence < 1:
        raise ValueError(f"bootstrap_floor_ci: need n_boot >= 1 and 0 < confidence < 1, got {n_boot}, {confidence}")
    m = _check_grid(np.asarray(magnitudes))
    pos = [np.asarray(p, float) for p in pos_scores]
    psess = [np.asarray(s) for s in pos_sessions]
    neg, nsess = np.asarray(neg_scores, float), np.asarray(neg_sessions)
    if len(pos) != len(m) or len(psess) != len(m):
        raise ValueError("bootstrap_floor_ci: need positive scores and sessions per magnitude")
    units = sorted(set(nsess.tolist()).union(*[set(s.tolist()) for s in psess]), key=str)
    rng = np.random.default_rng(seed)
    floors = np.empty(n_boot)
    for b in range(n_boot):
        drawn = rng.integers(len(units), size=len(units))
        counts: dict[object, int] = {}
        for k in drawn.tolist():
            counts[units[k]] = counts.get(units[k], 0) + 1
        n_b = _resample(neg, nsess, counts)
        p_b = [_resample(p, s, counts) for p, s in zip(pos, psess)]
        if len(n_b) == 0 or any(len(p) == 0 for p in p_b):
            floors[b] = np.inf
            continue
        f = floor(m, auc_curve(p_b, n_b), level, kind)
        floors[b] = np.inf if f is None else f
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(floors, [alpha, 1 - alpha], method="inverted_cdf")
    return FloorCI(
        lo=None if np.isinf(lo) else float(lo),
        hi=None if np.isinf(hi) else float(hi),
        n_boot=n_boot,
        none_fraction=float(np.isinf(floors).mean()),
    )


def thin_non_overlapping(session: np.ndarray, t_start: np.ndarray, row_rate_hz: float) -> np.ndarray:
    """Indices of a greedy set of non-overlapping windows per session (each starts at least one
    window of a log at ``row_rate_hz`` after the previous kept one, less half a frame), so the kept
    scores are separate decisions. The slack absorbs stamp jitter: logged rows carry their 1 kHz
    sample's stamp, so windows 30 frames apart can be stamped a millisecond under a window apart."""
    window_s = window_seconds(row_rate_hz)
    sessions = np.asarray(session).tolist()
    t = np.asarray(t_start, float)
    if len(sessions) != len(t):
        raise ValueError("thin_non_overlapping: session and t_start differ in length")
    keep: list[int] = []
    last: dict[object, float] = {}
    for i in sorted(range(len(t)), key=lambda k: (str(sessions[k]), t[k])):
        s = sessions[i]
        if s not in last or t[i] >= last[s] + window_s - 0.5 / frame_rate(row_rate_hz):
            keep.append(i)
            last[s] = float(t[i])
    return np.sort(np.asarray(keep, dtype=np.int64))


def _session_counts(units: list[object], rng: np.random.Generator) -> dict[object, int]:
    counts: dict[object, int] = {}
    for k in rng.integers(len(units), size=len(units)).tolist():
        counts[units[k]] = counts.get(units[k], 0) + 1
    return counts


def bootstrap_auc_ci(pos_scores: np.ndarray, pos_sessions: np.ndarray, neg_scores: np.ndarray, neg_sessions: np.ndarray,
                     n_boot: int = 200, seed: int = 0, confidence: float = 0.95) -> tuple[float | None, float | None]:
    """Percentile interval of the AUC resampling sessions with replacement (as
    ``bootstrap_floor_ci``); resamples without positives or negatives are skipped; (None, None)
    when none is left."""
    pos, neg = np.asarray(pos_scores, float), np.asarray(neg_scores, float)
    ps, ns = np.asarray(pos_sessions), np.asarray(neg_sessions)
    units = sorted(set(ps.tolist()) | set(ns.tolist()), key=str)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_boot):
        counts = _session_counts(units, rng)
        p, n = _resample(pos, ps, counts), _resample(neg, ns, counts)
        if len(p) and len(n):
            out.append(auc(p, n))
    if not out:
        return None, None
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(out, [alpha, 1 - alpha])
    return float(lo), float(hi)


def clean_threshold(clean_scores: np.ndarray, fpr: float) -> float:
    """The score above which at most floor(fpr * n) of the n clean scores lie: the
    (n - k)-th smallest with k = floor(fpr n) (needs k >= 1)."""
    s = np.sort(np.asarray(clean_scores, float))
    k = int(math.floor(fpr * len(s) + 1e-9))
    if k < 1:
        raise ValueError(f"{len(s)} clean decisions cannot place a quantile at false-positive rate {fpr:.3g}")
    return float(s[len(s) - k - 1])


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) interval of a binomial proportion with ``k`` successes in ``n``."""
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"clopper_pearson: need 0 <= k <= n and n >= 1, got k={k}, n={n}")
    alpha = 1 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(alpha / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - alpha / 2, k + 1, n - k))
    return lo, hi


@dataclass(frozen=True)
class AlarmBudget:
    """A detector's threshold at one alarm budget, set on clean calibration decisions and
    measured on other clean decisions.

    ``fpr`` = budget / ``decisions_per_h``; ``threshold``: alarm when score > threshold (None if
    the calibration split holds fewer than 1 / fpr decisions); ``exceedances`` of the
    ``clean_decisions`` measurement decisions, ``rate_per_h`` (alarms per procedure hour) and its
    Clopper-Pearson ``rate_ci`` (given the threshold, decisions independent); ``estimable`` when a
    threshold exists and both splits expect at least ``min_expected`` exceedances at the budget
    (``expected_exceedances``: the measurement split's; ``calibration_expected``: the calibration
    split's). ``cluster_ci``: the rate's cluster-bootstrap interval (alarms per hour;
    ``cluster_rate_ci``) over ``clusters`` (calibration, measurement) clusters of kind
    ``cluster_unit``, from ``cluster_boot`` resamples; None where no clusters were given or no
    threshold exists (and in reports written before it existed: the key stays missing).
    """

    budget_per_h: float
    fpr: float
    decisions_per_h: float
    calibration_decisions: int
    clean_decisions: int
    expected_exceedances: float
    threshold: float | None
    exceedances: int | None
    rate_per_h: float | None
    rate_ci: tuple[float, float] | None
    estimable: bool
    reason: str
    cluster_ci: tuple[float, float] | None = None
    cluster_unit: str | None = None
    clusters: tuple[int, int] | None = None
    cluster_boot: int | None = None

    @property
    def calibration_hours(self) -> float:
        """Clean procedure hours the threshold was set on."""
        return self.calibration_decisions / self.decisions_per_h

    @property
    def measurement_hours(self) -> float:
        """Clean procedure hours the rate was measured on."""
        return self.clean_decisions / self.decisions_per_h

    @property
    def calibration_expected(self) -> float:
        """Exceedances the calibration split expects at the budget (fpr x its decisions)."""
        return self.fpr * self.calibration_decisions


@dataclass(frozen=True)
class Clusters:
    """Which cluster (and stratum) each clean decision of one split belongs to, for the cluster
    bootstrap (``cluster_rate_ci``): ``cluster`` labels the unit resampled (for the campaign's clean
    hours a lane's command segment), ``stratum`` the group it is resampled within (its lane's
    generator/load, so every resample keeps the split's mix of procedures; None: one stratum);
    ``unit`` says in words what a cluster is."""

    cluster: np.ndarray
    stratum: np.ndarray | None = None
    unit: str = "cluster"

    def __post_init__(self) -> None:
        if self.stratum is not None and len(self.stratum) != len(self.cluster):
            raise ValueError(f"Clusters: stratum has {len(self.stratum)} labels, cluster {len(self.cluster)}")

    def count(self) -> int:
        """Distinct clusters (a cluster label counted once per stratum it appears in)."""
        st = [0] * len(self.cluster) if self.stratum is None else np.asarray(self.stratum).tolist()
        return len(set(zip(st, np.asarray(self.cluster).tolist())))

    def take(self, keep: np.ndarray) -> Clusters:
        """The labels of the decisions ``keep`` selects (a mask or indices)."""
        return Clusters(np.asarray(self.cluster)[keep], None if self.stratum is None else np.asarray(self.stratum)[keep],
                        self.unit)


def _cluster_index(c: Clusters, n: int, side: str) -> tuple[np.ndarray, list[np.ndarray]]:
    """(cluster index of every decision, the cluster indices of each stratum)."""
    cl = np.asarray(c.cluster)
    if len(cl) != n:
        raise ValueError(f"cluster_rate_ci: {side} has {n} scores but {len(cl)} cluster labels")
    st = np.zeros(n, np.int64) if c.stratum is None else np.asarray(c.stratum)
    pairs = np.array([f"{s}\x00{k}" for s, k in zip(st.tolist(), cl.tolist())], dtype=object)
    keys, index = np.unique(pairs, return_inverse=True)
    strata = np.array([k.split("\x00", 1)[0] for k in keys.tolist()], dtype=object)
    groups = [np.flatnonzero(strata == s) for s in sorted(set(strata.tolist()))]
    return index.astype(np.int64), groups


def draw_clusters(groups: list[np.ndarray], n_clusters: int, rng: np.random.Generator) -> np.ndarray:
    """How often each of ``n_clusters`` clusters is drawn in one resample: within each stratum
    (``groups``: the cluster indices of each), as many draws with replacement as it has clusters."""
    counts = np.zeros(n_clusters, np.int64)
    for g in groups:
        np.add.at(counts, g[rng.integers(len(g), size=len(g))], 1)
    return counts


def cluster_rate_ci(calibration_scores: np.ndarray, calibration_clusters: Clusters, measurement_scores: np.ndarray,
                    measurement_clusters: Clusters, budget_per_hour: float, row_rate_hz: float,
                    n_boot: int = CLUSTER_BOOT, seed: int = 0, confidence: float = 0.95) -> tuple[float, float] | None:
    """Percentile interval (alarms per procedure hour) of the false-alarm rate a threshold set at
    ``budget_per_hour`` gives, resampling clusters on BOTH sides: each resample draws, within each
    stratum, as many clusters with replacement as the stratum has, on the calibration and on the
    measurement side independently; re-sets the threshold on the resampled calibration decisions
    (``clean_threshold``, so the threshold's own estimation is in the interval) and measures the rate
    on the resampled measurement decisions. Decisions correlated within a cluster (a lane's offset,
    a procedure's segment) widen it where Clopper-Pearson, conditional on one threshold and counting
    decisions as independent, cannot. Resamples whose calibration side cannot place the threshold
    are skipped; None when more than (1 - confidence) / 2 of them are (or n_boot < 1)."""
    if budget_per_hour <= 0 or not 0 < confidence < 1:
        raise ValueError(f"cluster_rate_ci: need budget_per_hour > 0 and 0 < confidence < 1, got {budget_per_hour}, "
                         f"{confidence}")
    cal = np.asarray(calibration_scores, float).ravel()
    meas = np.asarray(measurement_scores, float).ravel()
    if not len(cal) or not len(meas) or n_boot < 1:
        return None
    dph = decisions_per_hour(row_rate_hz)
    fpr = budget_per_hour / dph
    c_ix, c_groups = _cluster_index(calibration_clusters, len(cal), "calibration")
    m_ix, m_groups = _cluster_index(measurement_clusters, len(meas), "measurement")
    c_order = np.argsort(cal, kind="stable")[::-1]  # descending: the threshold is the (k+1)-th largest
    c_sorted, c_cl = cal[c_order], c_ix[c_order]
    m_order = np.argsort(meas, kind="stable")[::-1]
    m_sorted, m_cl = meas[m_order], m_ix[m_order]
    n_c, n_m = int(c_ix.max()) + 1, int(m_ix.max()) + 1
    rng = np.random.default_rng(seed)
    rates = []
    skipped = 0
    for _ in range(n_boot):
        wc = draw_clusters(c_groups, n_c, rng)[c_cl]
        wm = draw_clusters(m_groups, n_m, rng)[m_cl]
        k = math.floor(fpr * wc.sum() + 1e-9)
        if k < 1 or wm.sum() == 0:
            skipped += 1
            continue
        thr = c_sorted[int(np.searchsorted(np.cumsum(wc), k + 1))]  # as clean_threshold on the repeated decisions
        above = int(np.searchsorted(-m_sorted, -thr, side="left"))  # measurement decisions > thr (descending order)
        rates.append(float(wm[:above].sum()) / float(wm.sum()) * dph)
    if skipped > (1 - confidence) / 2 * n_boot:
        return None
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(np.array(rates), [alpha, 1 - alpha])
    return float(lo), float(hi)


def alarm_budget(calibration_scores: np.ndarray, measurement_scores: np.ndarray, budget_per_hour: float,
                 row_rate_hz: float, min_expected: float = MIN_EXPECTED_EXCEEDANCES,
                 confidence: float = 0.95, calibration_clusters: Clusters | None = None,
                 measurement_clusters: Clusters | None = None, n_boot: int = CLUSTER_BOOT,
                 seed: int = 0) -> AlarmBudget:
    """Threshold at ``budget_per_hour`` from the calibration decisions (``clean_threshold``) and
    the false-alarm rate it gives on the measurement decisions, with its Clopper-Pearson interval
    and, when both sides' ``Clusters`` are given, its cluster-bootstrap interval
    (``cluster_rate_ci``, ``n_boot`` resamples from ``seed``). Both score arrays must be separate
    decisions (non-overlapping windows of clean logs at ``row_rate_hz`` rows/s). Estimable when both
    splits expect at least ``min_expected`` exceedances at the budget."""
    if budget_per_hour <= 0:
        raise ValueError(f"alarm budget must be > 0 alarms per hour, got {budget_per_hour}")
    cal = np.asarray(calibration_scores, float).ravel()
    meas = np.asarray(measurement_scores, float).ravel()
    if not (np.isfinite(cal).all() and np.isfinite(meas).all()):
        raise ValueError("alarm_budget: clean scores must be finite")
    if (calibration_clusters is None) != (measurement_clusters is None):
        raise ValueError("alarm_budget: give the clusters of both splits or of neither")
    dph = decisions_per_hour(row_rate_hz)
    fpr = budget_per_hour / dph
    expected = fpr * len(meas)
    thr = exc = rate = ci = cci = None
    if fpr >= 1:
        reason = f"budget {budget_per_hour:g}/h allows an alarm on every decision"
    elif math.floor(fpr * len(cal) + 1e-9) < 1:
        reason = (f"not estimable: {len(cal)} clean calibration decisions cannot place a threshold at a "
                  f"false-positive rate of {fpr:.3g} ({math.ceil(1 / fpr - 1e-9)} needed)")
    else:
        thr = clean_threshold(cal, fpr)
        if len(meas):
            exc = int(np.sum(meas > thr))
            lo, hi = clopper_pearson(exc, len(meas), confidence)
            rate, ci = exc / len(meas) * dph, (lo * dph, hi * dph)
            if calibration_clusters is not None and measurement_clusters is not None:
                cci = cluster_rate_ci(cal, calibration_clusters, meas, measurement_clusters, budget_per_hour,
                                      row_rate_hz, n_boot, seed, confidence)
        if fpr * len(cal) + 1e-9 < min_expected:
            reason = (f"not estimable: {len(cal)} clean calibration decisions expect {fpr * len(cal):.3g} exceedances at "
                      f"{budget_per_hour:g}/h, {min_expected:g} needed ({math.ceil(min_expected / fpr - 1e-9)} decisions)")
        elif expected + 1e-9 < min_expected:
            reason = (f"not estimable: {len(meas)} clean measurement decisions expect {expected:.3g} false alarms at "
                      f"{budget_per_hour:g}/h, {min_expected:g} needed ({math.ceil(min_expected / fpr - 1e-9)} decisions)")
        else:
            reason = "estimable"
    if cci is None or calibration_clusters is None or measurement_clusters is None:
        return AlarmBudget(float(budget_per_hour), fpr, dph, len(cal), len(meas), expected, thr, exc, rate, ci,
                           reason == "estimable", reason)
    return AlarmBudget(float(budget_per_hour), fpr, dph, len(cal), len(meas), expected, thr, exc, rate, ci,
                       reason == "estimable", reason, cci, calibration_clusters.unit,
                       (calibration_clusters.count(), measurement_clusters.count()), n_boot)


def detection_rates(threshold: float, attacked_scores_by_magnitude: Sequence[np.ndarray]) -> np.ndarray:
    """Fraction of attacked scores above ``threshold`` per magnitude."""
    return np.array([float(np.mean(np.asarray(a, float) > threshold)) for a in attacked_scores_by_magnitude])


def shuffle_within_sessions(labels: np.ndarray, sessions: np.ndarray, seed: int = 0) -> np.ndarray:
    """``labels`` permuted at random within each session: every window-level association is
    destroyed, each session keeps its share of positives (so a shortcut tied to sessions survives)."""
    labels, sessions = np.asarray(labels), np.asarray(sessions)
    out = labels.copy()
    rng = np.random.default_rng(seed)
    for s in sorted(set(sessions.tolist()), key=str):
        ix = np.flatnonzero(sessions == s)
        out[ix] = labels[rng.permutation(ix)]
    return out


def shuffled_labels_auc(scores: np.ndarray, labels: np.ndarray, seed: int = 0) -> float:
    """Negative control 3: the AUC after randomly permuting the labels (should be near 0.5)."""
    perm = np.random.default_rng(seed).permutation(np.asarray(labels))
    return labelled_auc(scores, perm)


def _check_paired(clean: WindowSet, attacked: WindowSet) -> None:
    if len(clean) != len(attacked) or not np.array_equal(clean.t_start, attacked.t_start):
        raise ValueError("control: the clean and attacked WindowSets must hold the same windows in the same order")


def zero_magnitude_set(clean: WindowSet, attacked: WindowSet) -> WindowSet:
    """Negative control 1: the attacked set as a zero-magnitude injection leaves it, labels kept.

    ``clean[i]`` must be the clean twin of ``attacked[i]`` (same trial without the injection). A
    zero injection adds nothing, so every channel is the clean one; labels and points are kept.
    """
    _check_paired(clean, attacked)
    zero = np.zeros(len(attacked))
    return replace(
        attacked, x=clean.x, aux=clean.aux, target=clean.target, magnitude=zero, deviation=zero,
        deviation_deg=zero.copy(), deviation_mm=zero.copy(),
    )


def restored_channel_set(clean: WindowSet, attacked: WindowSet) -> WindowSet:
    """Negative control 2: each injected window with its attacked joint's columns restored.

    For a window injected on joint j, the position channel, the first-difference channel (J1-J3),
    the desired-position aux channel (J1-J3) and the log's other readings of the same encoders
    (the aux mpos and ``pos`` channels, detectors.windows.AUX_MPOS / AUX_TIP) are replaced by the
    clean twin's; the other channels (torques, for A and B) keep the attack. Exact for C and
    C-consistent, which write only those readings.
    """
    _check_paired(clean, attacked)
    x, aux = attacked.x.copy(), attacked.aux.copy()
    for j in np.unique(attacked.joint[attacked.joint >= 0]).tolist():
        rows = attacked.joint == j
        cols = [position_channel(j)] + ([difference_channel(j)] if j in POSITIONING else [])
        x[np.ix_(rows, np.arange(x.shape[1]), cols)] = clean.x[np.ix_(rows, np.arange(x.shape[1]), cols)]
        d = desired_channel(j)
        if d is not None:
            aux[rows, :, d] = clean.aux[rows, :, d]
        aux[rows, :, AUX_MPOS.start:AUX_TIP.stop] = clean.aux[rows, :, AUX_MPOS.start:AUX_TIP.stop]
    return replace(attacked, x=x, aux=aux)


def zero_magnitude_auc(detector: Detector, clean: WindowSet, attacked: WindowSet) -> float:
    """Control 1's AUC (labels of ``attacked`` on the zero-magnitude set): should be near 0.5."""
    w = zero_magnitude_set(clean, attacked)
    return labelled_auc(detector.score(w), w.label)


def restored_channel_auc(detector: Detector, clean: WindowSet, attacked: WindowSet) -> float:
    """Control 2's AUC (attacked joint's columns restored): should be near 0.5."""
    w = restored_channel_set(clean, attacked)
    return labelled_auc(detector.score(w), w.label)


@dataclass(frozen=True)
class ControlData:
    """One split's windows for the controls: ``clean`` (label 0), ``injected`` (label 1) and
    ``injected_clean``, each injected window's clean twin (same trial without the injection)."""

    clean: WindowSet
    injected: WindowSet
    injected_clean: WindowSet

    def windows(self, control: str, seed: int = 0) -> WindowSet:
        """The split as ``control`` sees it: ``attacked`` (as simulated), ``zero_magnitude``
        (injected windows replaced by their clean twins, labels kept) or ``shuffled_labels``
        (labels permuted within sessions)."""
        if control == "attacked":
            return concat([self.clean, self.injected])
        if control == "zero_magnitude":
            return concat([self.clean, zero_magnitude_set(self.injected_clean, self.injected)])
        if control == "shuffled_labels":
            w = concat([self.clean, self.injected])
            return replace(w, label=shuffle_within_sessions(w.label, w.session, seed))
        raise ValueError(f"control {control!r}: expected attacked, zero_magnitude or shuffled_labels")


#: The retrained controls and the rescored one.
RETRAINED_CONTROLS: tuple[str, ...] = ("zero_magnitude", "shuffled_labels")


def _auc_entry(scores: np.ndarray, w: WindowSet, n_boot: int, seed: int, retrained: bool) -> dict[str, Any]:
    pos, neg = w.label == 1, w.label == 0
    a = auc(scores[pos], scores[neg])
    lo, hi = bootstrap_auc_ci(scores[pos], w.session[pos], scores[neg], w.session[neg], n_boot, seed)
    entry: dict[str, Any] = {"auc": a, "ci": [lo, hi], "retrained": retrained, "n_pos": int(pos.sum()),
                             "n_neg": int(neg.sum())}
    if retrained:
        entry["passes"] = bool(abs(a - 0.5) <= CONTROL_TOLERANCE)
    return entry


def retrained_controls(train_fresh: Callable[[WindowSet, WindowSet | None], Detector], fitted: Detector,
                       train: ControlData, validation: ControlData | None, test: ControlData, seed: int = 0,
                       n_boot: int = 200) -> dict[str, dict[str, Any]]:
    """The three negative controls of one detector, scored on the held-out ``test`` split.

    ``zero_magnitude`` and ``shuffled_labels``: ``train_fresh(train_windows, validation_windows)``
    fits a new detector (same configuration and budget) on the control's view of ``train`` (a
    detector that stops early does so on the same view of ``validation``), scored on the
    control's view of ``test``; each should give AUC 0.5 (``passes``: within
    CONTROL_TOLERANCE). ``restored_channel``: the ``fitted`` detector scores the test's
    injected windows with the attacked joint's channels restored (retrained false; exact for
    point C only). Each entry: ``auc``, session-bootstrap ``ci``,
    ``retrained``, counts, and for retrained controls ``passes`` and ``fit_seconds``.
    """
    out: dict[str, dict[str, Any]] = {}
    for k, control in enumerate(RETRAINED_CONTROLS):
        t0 = time.perf_counter()
        det = train_fresh(train.windows(control, seed + k),
                          None if validation is None else validation.windows(control, seed + 100 + k))
        w = test.windows(control, seed + 200 + k)
        out[control] = {**_auc_entry(det.score(w), w, n_boot, seed, True), "fit_seconds": time.perf_counter() - t0}
    w = concat([test.clean, restored_channel_set(test.injected_clean, test.injected)])
    out["restored_channel"] = _auc_entry(fitted.score(w), w, n_boot, seed, False)
    return out
