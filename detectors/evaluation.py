"""Evaluation shared by every detector: AUC, detection floors, their bootstrap, operating points,
and the paper's three negative controls.

Definitions (DESIGN.md):
- AUC: the probability that an injected window outscores a clean one, ties counted half,
  i.e. the Mann-Whitney U statistic / (n_pos n_neg).
- Floor: the smallest magnitude at which a curve (AUC, or a detection rate) interpolated
  linearly in log-magnitude reaches ``level`` (0.9); None ("none") if it never does. The curve is
  read on its grid only: a curve already at ``level`` on the grid's first magnitude gives that
  magnitude (the floor is at or below the grid; nothing is extrapolated below it).
- Operating point: an alarm budget (alarms per procedure hour) divided by the decisions per hour
  (non-overlapping 227 ms windows: 15,840) is the per-decision false-positive rate; the threshold
  is the matching upper quantile of held-out clean scores thinned to non-overlapping windows.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.stats import rankdata

from detectors.base import Detector
from detectors.windows import WindowSet, difference_channel, position_channel
from twin.timebase import decisions_per_hour, frame_rate, window_seconds
from twin.transmission import POSITIONING

#: The paper's alarm budgets, alarms per procedure hour.
BUDGETS_PER_HOUR: tuple[float, ...] = (100.0, 20.0, 5.0, 1.0)
#: The AUC (or detection rate) a floor must reach.
FLOOR_LEVEL = 0.9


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


def floor(magnitudes: Sequence[float], values: Sequence[float], level: float = FLOOR_LEVEL) -> float | None:
    """Smallest magnitude at which ``values`` (AUC or detection rate per magnitude), linear in
    log-magnitude between grid points, first reaches ``level``; None if it never does."""
    m = _check_grid(np.asarray(magnitudes))
    v = np.asarray(values, float)
    if v.shape != m.shape or not np.isfinite(v).all():
        raise ValueError(f"floor: need one finite value per magnitude, got {v.shape} for {m.shape}")
    hit = np.flatnonzero(v >= level)
    if len(hit) == 0:
        return None
    i = int(hit[0])
    if i == 0 or v[i] == level:
        return float(m[i])
    frac = (level - v[i - 1]) / (v[i] - v[i - 1])
    return float(np.exp(np.log(m[i - 1]) + frac * (np.log(m[i]) - np.log(m[i - 1]))))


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
) -> FloorCI:
    """Percentile interval of the floor, resampling SESSIONS (not windows) with replacement.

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
        f = floor(m, auc_curve(p_b, n_b), level)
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


@dataclass(frozen=True)
class OperatingPoint:
    """A detector at one alarm budget.

    ``fpr`` per-decision false-positive rate = budget / decisions per hour; ``n_needed`` =
    ceil(1 / fpr) held-out clean decisions needed to place the threshold; ``threshold``: alarm
    when score > threshold; ``detection_rate`` per magnitude at that threshold; ``floor`` the
    smallest magnitude where the detection rate (log-interpolated) reaches 0.9, None if never.
    When not estimable, threshold, detection_rate and floor are None and ``reason`` says why.
    """

    budget_per_hour: float
    fpr: float
    n_clean: int
    n_needed: int
    estimable: bool
    reason: str
    threshold: float | None = None
    realised_fpr: float | None = None
    detection_rate: tuple[float, ...] | None = None
    floor: float | None = None


def clean_threshold(clean_scores: np.ndarray, fpr: float) -> float:
    """The score above which at most floor(fpr * n) of the n clean scores lie: the
    (n - k)-th smallest with k = floor(fpr n) (needs k >= 1)."""
    s = np.sort(np.asarray(clean_scores, float))
    k = int(math.floor(fpr * len(s) + 1e-9))
    if k < 1:
        raise ValueError(f"{len(s)} clean decisions cannot place a quantile at false-positive rate {fpr:.3g}")
    return float(s[len(s) - k - 1])


def operating_point(
    clean_scores: np.ndarray,
    clean_session: np.ndarray,
    clean_t_start: np.ndarray,
    magnitudes: Sequence[float],
    attacked_scores_by_magnitude: Sequence[np.ndarray],
    budget_per_hour: float,
    row_rate_hz: float,
    level: float = FLOOR_LEVEL,
) -> OperatingPoint:
    """Threshold and detection floor at an alarm budget.

    The held-out clean scores are first thinned to non-overlapping decisions
    (thin_non_overlapping on their sessions and start times, s). Rule: with
    fpr = budget / decisions_per_hour(row_rate_hz) (twin.timebase), the budget is estimable only if the thinned
    clean count n_clean >= ceil(1 / fpr), i.e. the clean set is expected to hold at least one
    false positive at the threshold; otherwise the point is 'not estimable' (nothing is
    extrapolated into the unseen tail). The threshold is ``clean_threshold``; the floor is
    ``floor`` of the detection rates (fraction of attacked scores > threshold) on the grid.
    """
    if budget_per_hour <= 0:
        raise ValueError(f"alarm budget must be > 0 alarms per hour, got {budget_per_hour}")
    if len(attacked_scores_by_magnitude) != len(magnitudes):
        raise ValueError("operating_point: need one array of attacked scores per magnitude")
    clean = np.asarray(clean_scores, float)[thin_non_overlapping(clean_session, clean_t_start, row_rate_hz)]
    fpr = budget_per_hour / decisions_per_hour(row_rate_hz)
    n_needed = int(math.ceil(1.0 / fpr - 1e-9))
    base = OperatingPoint(budget_per_hour, fpr, len(clean), n_needed, False, "")
    if fpr >= 1:
        return replace(base, reason=f"budget {budget_per_hour:g}/h allows an alarm on every decision")
    if len(clean) < n_needed:
        return replace(
            base,
            reason=(
                f"not estimable: {len(clean)} held-out clean decisions, {n_needed} needed "
                f"for a false-positive rate of {fpr:.3g}"
            ),
        )
    thr = clean_threshold(clean, fpr)
    rates = tuple(float(np.mean(np.asarray(a, float) > thr)) for a in attacked_scores_by_magnitude)
    return replace(
        base,
        estimable=True,
        reason="estimable",
        threshold=thr,
        realised_fpr=float(np.mean(clean > thr)),
        detection_rate=rates,
        floor=floor(magnitudes, rates, level),
    )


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

    For a window injected on joint j, the position channel, the first-difference channel (J1-J3)
    and the desired-position aux channel (J1-J3) are replaced by the clean twin's; the other
    channels (torques, for A and B) keep the attack. Exact for C, where only jpos is written.
    """
    _check_paired(clean, attacked)
    x, aux = attacked.x.copy(), attacked.aux.copy()
    for j in np.unique(attacked.joint[attacked.joint >= 0]).tolist():
        rows = attacked.joint == j
        cols = [position_channel(j)] + ([difference_channel(j)] if j in POSITIONING else [])
        x[np.ix_(rows, np.arange(x.shape[1]), cols)] = clean.x[np.ix_(rows, np.arange(x.shape[1]), cols)]
        if j in POSITIONING:
            aux[rows, :, j] = clean.aux[rows, :, j]
    return replace(attacked, x=x, aux=aux)


def zero_magnitude_auc(detector: Detector, clean: WindowSet, attacked: WindowSet) -> float:
    """Control 1's AUC (labels of ``attacked`` on the zero-magnitude set): should be near 0.5."""
    w = zero_magnitude_set(clean, attacked)
    return labelled_auc(detector.score(w), w.label)


def restored_channel_auc(detector: Detector, clean: WindowSet, attacked: WindowSet) -> float:
    """Control 2's AUC (attacked joint's columns restored): should be near 0.5."""
    w = restored_channel_set(clean, attacked)
    return labelled_auc(detector.score(w), w.label)
