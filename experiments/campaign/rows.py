"""Row evaluation: one (point, pattern, stream, detector) row (experiments.records.Row) from the
test scores and the detector's alarm budgets.

Per magnitude level: AUC of the level's injected test windows against the clean test windows
(the even-numbered scored windows of the test sessions), the medians of the level's realised
deviation (deg, mm at the tip through the Jacobian) and of its physical tip displacement (mm,
from the link state). Floors (detectors.evaluation.grid_floor, AUC 0.9, linear in log-magnitude)
are found on the nominal grid, which fixes their fractional position between two grid levels,
and expressed on each realised axis at that position (detectors.evaluation.on_realised): the
reported floor is the sustained crossing (the AUC never falls back under 0.9 above it), the
first crossing is reported beside it, and a floor at a grid edge is a bound (``<=`` the first
level, ``>`` the last). A crossing between two levels whose realised deviation (deg) jumps by
more than 3x is a bracket (``in jump``: both levels on every axis; detectors.evaluation.in_jump).
The bootstrap interval resamples test sessions (needs MIN_CI_SESSIONS); an end inside a jump
widens to the gap's edge (detectors.evaluation.on_realised_end).
Per alarm budget (thresholds set on clean calibration hours, false alarms measured on clean
measurement hours): the detection probability per level (injected windows above the threshold)
and the floor at that budget (90 % detected), when the budget is estimable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from detectors.evaluation import (
    FLOOR_LEVEL,
    AlarmBudget,
    auc_curve,
    bootstrap_floor_ci,
    detection_rates,
    grid_floor,
    in_jump,
    on_realised,
    on_realised_end,
)
from detectors.evaluation import Floor as GridFloor
from detectors.windows import WindowSet, concat
from experiments.campaign.config import MIN_CI_SESSIONS, CampaignConfig
from experiments.campaign.sessions import SessionData, SessionSpec
from experiments.records import FLOOR_AXES, Bound, Floor, OperatingPoint, Row
from twin.timebase import common_rate


@dataclass(frozen=True, eq=False)
class SplitSet:
    """One split's windows as a stream reads them: the clean windows (negatives), the injected
    windows with their clean twins, each injected window's magnitude level (index into the grid,
    -1: off the grid) and physical tip displacement (mm), and the split's row rate (rows/s)."""

    clean: WindowSet
    injected: WindowSet
    injected_clean: WindowSet
    level: np.ndarray
    physical_mm: np.ndarray
    row_rate_hz: float


def split_sets(data: list[tuple[SessionSpec, SessionData]], split: str, stream: str) -> SplitSet | None:
    """One split's windows as ``stream`` reads them (``SplitSet``); None when the split has no sessions."""
    items = [d for s, d in data if s.split == split]
    if not items:
        return None
    views = {role: concat([d.view(role, stream) for d in items]) for role in SessionData.ROLES}
    return SplitSet(views["clean"], views["injected"], views["injected_clean"],
                    np.concatenate([d.level for d in items]), np.concatenate([d.physical_mm for d in items]),
                    common_rate([d.row_rate_hz for d in items], f"the {split} split"))


def empty_row(point: str, pattern: str, joint: int, stream: str, detector: str, status: str, note: str) -> Row:
    """A row that was not evaluated (``status`` and ``note`` say why)."""
    return Row(point, pattern, joint, stream, detector, status, note, magnitudes_deg=[], auc=[], auc_curve=[],
               realised_deg_median=[], realised_mm_median=[], physical_mm_median=[], n_pos=[], n_neg=0, floor=Floor(),
               floor_first=Floor(), ci_deg=[None, None], ci_none_fraction=None, ci_sessions=0, operating_points=[])


def row_floor(f: GridFloor, grid: np.ndarray, axes: dict[str, np.ndarray]) -> Floor:
    """A nominal-grid floor (detectors.evaluation.grid_floor) on every axis; a crossing inside a
    jump of the realised deviation (deg axis; detectors.evaluation.in_jump) as a bracket, both
    grid levels on every axis."""
    f = in_jump(f, grid, axes["deg"])
    lower = [on_realised(f.value, grid, axes[a]) for a in FLOOR_AXES]
    if f.upper is None:
        return Floor(Bound(f.bound), f.value, *lower)
    return Floor(Bound(f.bound), f.value, *lower, f.upper, *(on_realised(f.upper, grid, axes[a]) for a in FLOOR_AXES))


def evaluate_row(cfg: CampaignConfig, point: str, pattern: str, stream: str, detector: str, test: SplitSet,
                 neg_scores: np.ndarray, pos_scores: np.ndarray, budgets: list[AlarmBudget]) -> Row:
    """One row: curve, floors (sustained and first, bounds marked), CI, the alarm budgets' rows."""
    grid = cfg.magnitudes_deg
    pos: WindowSet = test.injected
    neg: WindowSet = test.clean
    level, phys = test.level, test.physical_mm
    sel = (pos.point == point) & (pos.pattern == pattern) & (level >= 0)
    by_level = [np.flatnonzero(sel & (level == i)) for i in range(len(grid))]
    joint = cfg.joint_of(pattern)
    if any(len(ix) == 0 for ix in by_level):
        return empty_row(point, pattern, joint, stream, detector, "no data", "a magnitude level has no injected test windows")
    p_scores = [pos_scores[ix] for ix in by_level]
    aucs = auc_curve(p_scores, neg_scores)
    axes = {
        "deg": np.array([np.median(pos.deviation_deg[ix]) for ix in by_level]),
        "mm": np.array([np.median(pos.deviation_mm[ix]) for ix in by_level]),
        "mm_physical": np.array([np.median(phys[ix]) for ix in by_level]),
    }
    sustained = grid_floor(grid, aucs, FLOOR_LEVEL, "sustained")
    first = grid_floor(grid, aucs, FLOOR_LEVEL, "first")
    n_sessions = len(set(neg.session.tolist()) | set(pos.session[sel].tolist()))
    ci_deg, none_fraction = [None, None], None
    if n_sessions >= MIN_CI_SESSIONS:
        ci = bootstrap_floor_ci(grid, p_scores, [pos.session[ix] for ix in by_level], neg_scores, neg.session,
                                n_boot=cfg.n_boot, seed=cfg.seed, kind="sustained")
        ci_deg = [on_realised_end(ci.lo, grid, axes["deg"], "lo"), on_realised_end(ci.hi, grid, axes["deg"], "hi")]
        none_fraction = ci.none_fraction
    ops = []
    for b in budgets:
        rates, f = None, Floor()
        if b.estimable and b.threshold is not None:
            rates = detection_rates(b.threshold, p_scores)
            f = row_floor(grid_floor(grid, rates, FLOOR_LEVEL, "sustained"), grid, axes)
        ops.append(OperatingPoint(
            b.budget_per_h, b.threshold, b.clean_decisions, b.calibration_decisions, b.exceedances, b.expected_exceedances,
            b.rate_per_h, None if b.rate_ci is None else list(b.rate_ci), b.estimable, b.reason,
            None if rates is None else rates.tolist(), f))
    return Row(point, pattern, joint, stream, detector, "ok", "", magnitudes_deg=grid.tolist(), auc=aucs.tolist(),
               auc_curve=[[float(d), float(a)] for d, a in zip(axes["deg"], aucs)],
               realised_deg_median=axes["deg"].tolist(), realised_mm_median=axes["mm"].tolist(),
               physical_mm_median=axes["mm_physical"].tolist(), n_pos=[len(ix) for ix in by_level], n_neg=len(neg),
               floor=row_floor(sustained, grid, axes), floor_first=row_floor(first, grid, axes), ci_deg=ci_deg,
               ci_none_fraction=none_fraction, ci_sessions=n_sessions, operating_points=ops)
