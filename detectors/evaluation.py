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
- Jump: neighbouring grid levels whose realised deviations differ by more than ``JUMP_RATIO``
  (3x) and by more than the grid's own step (``jumps``; e.g. the servo's runaway once a torque
  injection passes the DAC soft clip). A floor whose crossing lies inside a jump is a bracket
  (bound ``in jump``: the two levels, ``in_jump``), and an interval end inside one widens to the
  gap's edge (``on_realised_end``): interpolating the realised axis across the gap would state a
  number the grid did not measure (docs/floors.md).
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
from detectors.windows import (
    AUX_MPOS,
    AUX_MPOS_D,
    AUX_MVEL,
    WindowSet,
    concat,
    desired_channel,
    difference_channel,
    position_channel,
)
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
#: The rule committed reports before issue 23 used: a retrained control passed when its AUC was
#: within this of chance (0.5). Today's rule is ``control_verdict``'s (interval and attacked AUC).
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
#: magnitude, above its last (never reached there), or inside a jump of the realised deviation
#: between two neighbouring levels (a bracket: ``in_jump``).
BOUNDS: tuple[str, ...] = ("=", "<=", ">", "in jump")
#: Neighbouring grid levels whose realised deviations differ by more than this factor are a jump:
#: a floor whose crossing lies between them is a bracket, not an interpolation (``in_jump``).
JUMP_RATIO = 3.0


@dataclass(frozen=True)
class Floor:
    """A floor on the nominal grid: ``value`` (magnitude units) and ``bound``: ``=`` a crossing
    inside the grid, ``<=`` at or below the grid's first magnitude (the value is that magnitude),
    ``>`` above the grid's last magnitude (the value is that magnitude; the level is not held),
    ``in jump`` between two neighbouring levels whose realised deviations jump (``in_jump``): the
    floor lies in (``value``, ``upper``], the two levels."""

    value: float
    bound: str
    kind: str
    upper: float | None = None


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


def jumps(realised: Sequence[float], ratio: float = JUMP_RATIO, magnitudes: Sequence[float] | None = None) -> list[int]:
    """Indices ``i`` where the realised deviation per grid level jumps from level ``i - 1`` to
    level ``i``: by more than ``ratio`` either way and, given the nominal grid ``magnitudes``, by
    more than the grid's own step there (on a grid coarser than ``ratio`` per level, growth in
    proportion to the magnitude is not a jump). A level at or below zero beside a positive one is
    a jump; two at or below zero are not."""
    r = np.asarray(realised, float)
    if r.ndim != 1 or not np.isfinite(r).all():
        raise ValueError(f"jumps: realised must be a finite 1-D array, got shape {r.shape}")
    if not ratio > 1:
        raise ValueError(f"jumps: ratio must exceed 1, got {ratio}")
    m = None if magnitudes is None else _check_grid(np.asarray(magnitudes))
    if m is not None and m.shape != r.shape:
        raise ValueError(f"jumps: need one realised value per grid level, got {r.shape} for {m.shape}")
    out = []
    for i in range(1, len(r)):
        a, b = abs(float(r[i - 1])), abs(float(r[i]))
        lo, hi = min(a, b), max(a, b)
        limit = ratio if m is None else max(ratio, float(m[i] / m[i - 1]))
        if hi > 0 and (lo <= 0 or hi / lo > limit):
            out.append(i)
    return out


def in_jump(f: Floor, magnitudes: Sequence[float], realised: Sequence[float], ratio: float = JUMP_RATIO) -> Floor:
    """``f`` as a bracket (bound ``in jump``, value the lower level, ``upper`` the upper one) when
    it is a crossing (``=``) strictly between two grid levels whose realised deviations (one per
    level, e.g. the medians in deg) jump by more than ``ratio`` (``jumps``): there the
    log-linear interpolation of the realised axis says nothing about where in the gap the floor
    lies. Any other floor is returned unchanged."""
    m = _check_grid(np.asarray(magnitudes))
    r = np.asarray(realised, float)
    if r.shape != m.shape:
        raise ValueError(f"in_jump: need one realised value per grid level, got {r.shape} for {m.shape}")
    if f.bound != "=":
        return f
    i = int(np.searchsorted(m, f.value, side="left"))
    if i == 0 or i >= len(m) or math.isclose(f.value, float(m[i]), rel_tol=1e-12):
        return f
    if not jumps(r[i - 1:i + 1], ratio, m[i - 1:i + 1]):
        return f
    return replace(f, value=float(m[i - 1]), bound="in jump", upper=float(m[i]))


def on_realised_end(nominal: float | None, grid: Sequence[float], realised: Sequence[float], side: str,
                    ratio: float = JUMP_RATIO) -> float | None:
    """An interval end (``side`` ``lo`` or ``hi``) on the nominal grid expressed on the realised
    axis: ``on_realised``, except inside a jump (``jumps``), where the end widens to the realised
    value of the gap's lower level (``lo``) or upper level (``hi``) instead of interpolating."""
    if side not in ("lo", "hi"):
        raise ValueError(f"on_realised_end: side {side!r}, expected 'lo' or 'hi'")
    if nominal is None:
        return None
    g = _check_grid(np.asarray(grid))
    r = np.asarray(realised, float)
    i = int(np.searchsorted(g, nominal, side="left"))
    if 0 < i < len(g) and not math.isclose(nominal, float(g[i]), rel_tol=1e-12) and jumps(r[i - 1:i + 1], ratio,
                                                                                          g[i - 1:i + 1]):
        return float(r[i - 1] if side == "lo" else r[i])
    return on_realised(nominal, g, r)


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


@dataclass(frozen=True)
class RatioCI:
    """A bootstrap interval of a ratio of two floors on their realised axes; None: the end lies
    among resamples where either floor is none."""

    lo: float | None
    hi: float | None
    n_boot: int
    none_fraction: float  #: share of resamples where either floor is none


def _realised_ends(nominal: float, grid: np.ndarray, realised: np.ndarray) -> tuple[float, float]:
    """A nominal floor on the realised axis as (low, high): one value, or a jump's two edges."""
    return on_realised_end(nominal, grid, realised, "lo") or 0.0, on_realised_end(nominal, grid, realised, "hi") or 0.0


def bootstrap_ratio_ci(
    magnitudes: Sequence[float],
    num: tuple[Sequence[np.ndarray], Sequence[np.ndarray], Sequence[float]],
    den: tuple[Sequence[np.ndarray], Sequence[np.ndarray], Sequence[float]],
    neg_scores: tuple[np.ndarray, np.ndarray],
    neg_sessions: np.ndarray,
    n_boot: int = 200,
    seed: int = 0,
    confidence: float = 0.95,
    level: float = FLOOR_LEVEL,
    kind: str = "sustained",
) -> RatioCI:
    """Percentile interval of floor(num) / floor(den) on their realised axes, the two floors
    resampled TOGETHER: each resample draws sessions with replacement (as ``bootstrap_floor_ci``)
    and takes the same draw for both constructions, which share their sessions (a cross-check
    scores both on the same test sessions). ``num`` and ``den``: (positive scores per magnitude,
    their sessions per magnitude, realised value per magnitude, fixed); ``neg_scores``: the clean
    scores under each construction's detector (num's, den's), on windows of ``neg_sessions``.
    A floor inside a jump of its realised axis counts as its bracket: the interval's low end is
    taken over num's low edge / den's high edge, its high end over the reverse (``on_realised_end``)."""
    if n_boot < 1 or not 0 < confidence < 1:
        raise ValueError(f"bootstrap_ratio_ci: need n_boot >= 1 and 0 < confidence < 1, got {n_boot}, {confidence}")
    m = _check_grid(np.asarray(magnitudes))
    sides = []
    for name, (ps, ss, real) in (("num", num), ("den", den)):
        if len(ps) != len(m) or len(ss) != len(m) or len(real) != len(m):
            raise ValueError(f"bootstrap_ratio_ci: {name} needs scores, sessions and a realised value per magnitude")
        sides.append(([np.asarray(p, float) for p in ps], [np.asarray(x) for x in ss], np.asarray(real, float)))
    nsess = np.asarray(neg_sessions)
    negs = [np.asarray(n, float) for n in neg_scores]
    units = sorted(set(nsess.tolist()).union(*[set(x.tolist()) for _, ss, _ in sides for x in ss]), key=str)
    rng = np.random.default_rng(seed)
    low, high = np.full(n_boot, np.inf), np.full(n_boot, np.inf)
    for b in range(n_boot):
        drawn = rng.integers(len(units), size=len(units))
        counts: dict[object, int] = {}
        for k in drawn.tolist():
            counts[units[k]] = counts.get(units[k], 0) + 1
        ends = []
        for (ps, ss, real), neg in zip(sides, negs):
            n_b = _resample(neg, nsess, counts)
            p_b = [_resample(p, x, counts) for p, x in zip(ps, ss)]
            f = None if len(n_b) == 0 or any(len(p) == 0 for p in p_b) else floor(m, auc_curve(p_b, n_b), level, kind)
            ends.append(None if f is None else _realised_ends(f, m, real))
        if ends[0] is None or ends[1] is None or min(ends[1]) <= 0:
            continue
        low[b], high[b] = ends[0][0] / ends[1][1], ends[0][1] / ends[1][0]
    alpha = (1 - confidence) / 2
    lo = float(np.quantile(low, alpha, method="inverted_cdf"))
    hi = float(np.quantile(high, 1 - alpha, method="inverted_cdf"))
    return RatioCI(None if np.isinf(lo) else lo, None if np.isinf(hi) else hi, n_boot, float(np.isinf(low).mean()))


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


def resample_interval(rates: Sequence[float], skipped: int, n_boot: int,
                      confidence: float = 0.95) -> tuple[float, float] | None:
    """The percentile interval (in the rates' unit) of ``rates``, the kept ones of ``n_boot``
    resamples; None when more than (1 - confidence) / 2 of the resamples were ``skipped``."""
    if skipped > (1 - confidence) / 2 * n_boot:
        return None
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(np.array(rates), [alpha, 1 - alpha])
    return float(lo), float(hi)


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
    return resample_interval(rates, skipped, n_boot, confidence)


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
    the desired-position aux channel (J1-J3) with the motor set points it moves (AUX_MPOS_D) and
    the log's other readings of the same encoders (the aux mpos, ``pos`` and motor velocity
    channels, detectors.windows.AUX_MPOS / AUX_TIP / AUX_MVEL) are replaced by the clean twin's;
    the other channels (torques, for A and B) keep the attack. Exact for C and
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
            aux[rows, :, AUX_MPOS_D] = clean.aux[rows, :, AUX_MPOS_D]  # the set points move with the desired joint
        aux[rows, :, AUX_MPOS.start:AUX_MVEL.stop] = clean.aux[rows, :, AUX_MPOS.start:AUX_MVEL.stop]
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
#: Every control, in the order the campaign writes them (experiments.records.CONTROLS).
ALL_CONTROLS: tuple[str, ...] = (*RETRAINED_CONTROLS, "restored_channel")
#: A control's verdicts (``control_verdict``).
VERDICTS: tuple[str, ...] = ("pass", "fail", "uninformative", "cannot fail")


def equal_shares(labels: np.ndarray, sessions: np.ndarray) -> bool:
    """Whether every session holds the same share of positives (to 1e-9): the layout in which a
    within-session label shuffle has expected AUC exactly 0.5 for any scores, so cannot fail."""
    labels, sessions = np.asarray(labels), np.asarray(sessions)
    shares = [float(np.mean(labels[sessions == s] == 1)) for s in sorted(set(sessions.tolist()), key=str)]
    return bool(shares) and max(shares) - min(shares) <= 1e-9


def control_verdict(ci: Sequence[float | None] | None, attacked_auc: float | None,
                    can_fail: bool = True) -> dict[str, Any]:
    """A control's verdict from its bootstrap interval ``ci`` and the same cell's attacked AUC.

    ``holds_chance``: the interval holds 0.5; ``attacked_outside``: the attacked AUC lies outside
    the interval (the control could tell the attack from chance). Verdict: ``fail`` when the
    interval excludes 0.5; ``pass`` when it holds 0.5 and the attacked AUC lies outside it;
    ``uninformative`` when both lie inside (the control cannot separate the attack from nothing);
    ``cannot fail`` when the layout fixes the control's AUC at 0.5 whatever the scores
    (``can_fail`` false, e.g. a within-session shuffle with equal shares, ``equal_shares``).
    Without an interval (None) every field is None.
    """
    if ci is None or ci[0] is None or ci[1] is None:
        return {"holds_chance": None, "attacked_outside": None, "verdict": None}
    lo, hi = float(ci[0]), float(ci[1])
    holds = bool(lo <= 0.5 <= hi)
    outside = None if attacked_auc is None else bool(not lo <= attacked_auc <= hi)
    if not can_fail:
        verdict = "cannot fail"
    elif not holds:
        verdict = "fail"
    else:
        verdict = "pass" if outside else "uninformative"
    return {"holds_chance": holds, "attacked_outside": outside, "verdict": verdict}


def _auc_entry(scores: np.ndarray, w: WindowSet, n_boot: int, seed: int, retrained: bool) -> dict[str, Any]:
    pos, neg = w.label == 1, w.label == 0
    a = auc(scores[pos], scores[neg])
    lo, hi = bootstrap_auc_ci(scores[pos], w.session[pos], scores[neg], w.session[neg], n_boot, seed)
    return {"auc": a, "ci": [lo, hi], "retrained": retrained, "n_pos": int(pos.sum()), "n_neg": int(neg.sum())}


def _judged(entry: dict[str, Any], attacked: dict[str, Any], can_fail: bool = True) -> dict[str, Any]:
    """``entry`` with its verdict against ``attacked`` (``control_verdict``); ``passes``: verdict pass."""
    v = control_verdict(entry["ci"], attacked["auc"], can_fail)
    return {**entry, **v, "passes": None if v["verdict"] is None else v["verdict"] == "pass"}


def cell_keys(w: WindowSet) -> list[str]:
    """The cells (``point/pattern``) of ``w``'s positive windows, sorted."""
    pos = w.label == 1
    return sorted({f"{p}/{q}" for p, q in zip(w.point[pos].tolist(), w.pattern[pos].tolist())})


def _in_cell(w: WindowSet, cell: str) -> np.ndarray:
    """Rows of ``w`` in ``cell``: its negatives and the positives of that point and pattern."""
    point, pattern = cell.split("/", 1)
    return (w.label == 0) | ((w.label == 1) & (w.point == point) & (w.pattern == pattern))


def retrained_controls(train_fresh: Callable[[WindowSet, WindowSet | None], Detector], fitted: Detector,
                       train: ControlData, validation: ControlData | None, test: ControlData, seed: int = 0,
                       n_boot: int = 200) -> dict[str, Any]:
    """The three negative controls of one detector, scored on the held-out ``test`` split, pooled
    and per cell (point x pattern), each with its session-bootstrap interval beside the attacked AUC.

    ``zero_magnitude`` and ``shuffled_labels``: ``train_fresh(train_windows, validation_windows)``
    fits a new detector (same configuration and budget) on the control's view of ``train`` (a
    detector that stops early does so on the same view of ``validation``), scored on the
    control's view of ``test``. ``restored_channel``: the ``fitted`` detector scores the test's
    injected windows with the attacked joint's channels restored (retrained false; exact for
    point C only). ``attacked``: the fitted detector on the test split as simulated.

    Each control entry: ``auc``, session-bootstrap ``ci``, ``retrained``, counts, its verdict
    against the attacked AUC of the same cell (``control_verdict``: ``holds_chance``,
    ``attacked_outside``, ``verdict``; ``passes`` = verdict pass) and for retrained controls
    ``fit_seconds``. The shuffled labels' verdict is ``cannot fail`` where every test session
    holds the same share of positives (``equal_shares``). ``cells``: cell -> control (and
    ``attacked``) -> entry, the cell's positives against all the test negatives; the shuffle
    permutes the cell's labels within sessions.
    """
    scored: dict[str, tuple[np.ndarray, WindowSet]] = {}
    fit_seconds: dict[str, float] = {}
    for k, control in enumerate(RETRAINED_CONTROLS):
        t0 = time.perf_counter()
        det = train_fresh(train.windows(control, seed + k),
                          None if validation is None else validation.windows(control, seed + 100 + k))
        w = test.windows(control, seed + 200 + k)
        scored[control] = (det.score(w), w)
        fit_seconds[control] = time.perf_counter() - t0
    w = concat([test.clean, restored_channel_set(test.injected_clean, test.injected)])
    scored["restored_channel"] = (fitted.score(w), w)
    w = test.windows("attacked")
    scored["attacked"] = (fitted.score(w), w)
    # the shuffled view's labels are permuted; its cells are cut from the unshuffled labels
    sh_scores, sh_w = scored["shuffled_labels"]
    unshuffled = test.windows("attacked")

    def entries(keep: Callable[[WindowSet], np.ndarray], salt: int) -> dict[str, dict[str, Any]]:
        att_scores, att_w = scored["attacked"]
        m = keep(att_w)
        attacked = _auc_entry(att_scores[m], att_w.take(m), n_boot, seed + salt, False)
        out: dict[str, dict[str, Any]] = {}
        for control in ALL_CONTROLS:
            if control == "shuffled_labels":
                m = keep(unshuffled)
                sub = unshuffled.take(m)
                sub = replace(sub, label=shuffle_within_sessions(sub.label, sub.session, seed + 300 + salt))
                sc = sh_scores[m]
                can_fail = not equal_shares(sub.label, sub.session)
            else:
                sc, ww = scored[control]
                m = keep(ww)
                sub, sc, can_fail = ww.take(m), sc[m], True
            out[control] = _judged(_auc_entry(sc, sub, n_boot, seed + salt, control in RETRAINED_CONTROLS), attacked,
                                   can_fail)
            if control in fit_seconds and salt == 0:
                out[control]["fit_seconds"] = fit_seconds[control]
        out["attacked"] = attacked
        return out

    pooled = entries(lambda w: np.ones(len(w), bool), 0)
    del sh_w
    cells = {cell: entries(lambda w, c=cell: _in_cell(w, c), 1 + i) for i, cell in enumerate(cell_keys(unshuffled))}
    return {**pooled, "cells": cells}
