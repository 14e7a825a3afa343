"""The two constructions compared: floors re-derived from curves, ratios twin / analytic and what
each is (experiments.records.RatioKind), the cross-check rows, the realised deviations per level,
example windows, what explains the large ratios, the paper's tables and the millimetres."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from detectors.evaluation import FLOOR_LEVEL, bootstrap_ratio_ci, jumps
from detectors.registry import RESIDUAL_DETECTORS
from detectors.windows import WINDOW, concat, position_channel, reported_joints
from experiments.campaign import CampaignConfig
from experiments.campaign.config import MIN_CI_SESSIONS
from experiments.campaign.runner import REPORTED_STREAM, SplitSet
from experiments.campaign.sessions import SessionData, SessionSpec
from experiments.crosscheck.record import (
    CommandStreamCell,
    CoverageCell,
    CrosscheckRow,
    CurveView,
    DeviationLevel,
    DeviationRatios,
    ExampleTrial,
    Explanation,
    MillimetreFigure,
    Millimetres,
    PaperPattern,
    PaperTables,
    PaperValues,
    PatternCell,
    TableFloor,
)
from experiments.records import Bound, Floor, RatioKind, Row
from twin.analytic import AnalyticModel
from twin.injection import Injection, servo_joint_stiffness
from twin.kinematics import HOME
from twin.params import ServoGains
from twin.timebase import frame_rate
from twin.transmission import DAC_SOFT_CLIP, NM_PER_COUNT

#: A ratio counts as large beyond this factor either way (what the report explains).
LARGE_RATIO = 2.0
#: The paper's millimetres per degree at the tip (its tables: 0.142 mm / 0.0190 deg, 1.300 / 0.1740).
PAPER_MM_PER_DEG = 7.47

#: The paper's values (LaTeX source, tables coverage, cmdstream and patterns), mm or deg; None: "none".
PAPER = PaperValues(
    coverage_mm={  # rows: feature; columns: point; strings are the paper's qualitative cells
        "torque_motion": {"A": "no", "B": "likely no", "C": 0.81},
        "tracking": {"A": 2.85, "B": 0.53, "C": 1.35},
    },
    cmdstream_deg={"step": (0.0389, 0.0190), "ramp": (None, 0.1740), "noise": (None, 0.0041)},
    patterns={"step": PaperPattern(0.0190, 0.142, None), "ramp": PaperPattern(0.1740, 1.300, None),
              "noise": PaperPattern(0.0041, 0.031, None)},
    other_mm={"command-stream step (0.0389 deg)": (0.0389, 0.29), "session-scale drift": (None, 0.65)},
)
#: The alarm budget of the patterns table's "floor at a fixed alarm budget" row (alarms per hour).
FIXED_BUDGET_PER_H = 20.0


def floor_from_curve(curve: Sequence[Sequence[float]], level: float = FLOOR_LEVEL,
                     magnitudes: Sequence[float] | None = None, brackets: bool = True) -> tuple[float | None, Bound | None]:
    """The sustained floor re-derived from an ``auc_curve`` ([realised deg, AUC] per grid level):
    the fractional grid position where the AUC last rises through ``level`` (linear in the AUC
    between levels, as detectors.evaluation.grid_floor), expressed on the realised axis
    (log-linear, as on_realised). Returns (floor, bound): bound ``=``, ``<=`` (the first level
    is already above), ``>`` (never reached; floor None), ``in jump`` (the crossing lies between
    two levels whose realised deviations jump, detectors.evaluation.jumps on the nominal grid
    ``magnitudes`` (None: 3x without the grid's step): the floor returned is the lower level's
    deviation, the bracket's lower end; ``brackets`` False: interpolated across it, as reports
    written before the brackets did)."""
    auc = np.array([c[1] for c in curve], float)
    dev = np.array([c[0] for c in curve], float)
    if not len(auc) or not np.isfinite(auc).all():
        return None, None
    if auc[-1] < level:
        return None, Bound.ABOVE
    below = np.flatnonzero(auc < level)
    if not len(below):
        return float(dev[0]), Bound.AT_MOST
    i = int(below[-1])
    frac = (level - auc[i]) / (auc[i + 1] - auc[i])
    a, b = dev[i], dev[i + 1]
    if brackets and 0 < frac < 1 and jumps([a, b], magnitudes=None if magnitudes is None else magnitudes[i:i + 2]):
        return float(a), Bound.IN_JUMP
    if a > 0 and b > 0:
        return float(math.exp(math.log(a) + frac * (math.log(b) - math.log(a)))), Bound.EXACT
    return float(a + frac * (b - a)), Bound.EXACT


def evaluated_floor(row: Row | None) -> Floor | None:
    """A campaign row's sustained floor, None when there is no row or it was not evaluated."""
    return row.floor if row is not None and row.evaluated else None


def ratio_of(twin: Floor | None, analytic: Floor | None, axis: str = "deg") -> tuple[float | None, RatioKind]:
    """Twin over analytic floor on ``axis`` (``deg`` realised, ``nominal_deg`` the injected
    magnitude; None: no evaluated floor) and what the number is: ``=`` both floors found,
    ``>=``/``<=`` one side a bound (the ratio is a bound), ``bracket`` a floor in a jump (the
    number is the bracket's lower end: ``ratio_bracket``), which side never reaches the floor, or
    ``undetermined``."""
    lo, _hi, kind = ratio_bracket(twin, analytic, axis)
    return lo, kind


def ratio_bracket(twin: Floor | None, analytic: Floor | None, axis: str = "deg"
                  ) -> tuple[float | None, float | None, RatioKind]:
    """``ratio_of`` with the upper end: (lower, upper, kind); lower == upper except for a
    ``bracket`` (a floor in a jump on either side, experiments.records.Bound.IN_JUMP, the other
    found or in a jump too), which is [twin's lower / analytic's upper, twin's upper / analytic's
    lower]; a bracket beside a grid-edge bound is ``undetermined``."""
    if twin is None or analytic is None:
        return None, None, RatioKind.UNDETERMINED
    if Bound.IN_JUMP in (twin.bound, analytic.bound) and Bound.ABOVE not in (twin.bound, analytic.bound):
        if {twin.bound, analytic.bound} <= {Bound.IN_JUMP, Bound.EXACT}:
            t_lo, t_hi, a_lo, a_hi = getattr(twin, axis), twin.upper(axis), getattr(analytic, axis), analytic.upper(axis)
            if t_lo and t_hi and a_lo and a_hi:
                return t_lo / a_hi, t_hi / a_lo, RatioKind.BRACKET
        return None, None, RatioKind.UNDETERMINED
    r, kind = _ratio(twin, analytic, axis)
    return r, r, kind


def ratio_interval(ci_twin: Sequence[float | None] | None, ci_analytic: Sequence[float | None] | None
                   ) -> list[float] | None:
    """An interval of the ratio twin / analytic from the two floors' bootstrap intervals (realised
    deg): [twin's low / analytic's high, twin's high / analytic's low]. It holds the ratio whenever
    both intervals hold their floors (at least 90 % for two 95 % intervals, Bonferroni; the two
    sides share their test sessions, so a paired bootstrap would be narrower). None where either
    interval has an open or non-positive end (a floor 'none' in too many resamples)."""
    if ci_twin is None or ci_analytic is None or len(ci_twin) != 2 or len(ci_analytic) != 2:
        return None
    (t_lo, t_hi), (a_lo, a_hi) = ci_twin, ci_analytic
    if not all(v is not None and v > 0 for v in (t_lo, t_hi, a_lo, a_hi)):
        return None
    return [float(t_lo) / float(a_hi), float(t_hi) / float(a_lo)]  # type: ignore[arg-type]


def _ratio(twin: Floor, analytic: Floor, axis: str) -> tuple[float | None, RatioKind]:
    ft, fa = getattr(twin, axis), getattr(analytic, axis)
    bt, ba = twin.bound, analytic.bound
    if Bound.ABOVE in (bt, ba):
        if bt == Bound.ABOVE and ba != Bound.ABOVE and fa:
            return None, RatioKind.TWIN_NONE
        if ba == Bound.ABOVE and bt != Bound.ABOVE and ft:
            return None, RatioKind.ANALYTIC_NONE
        return None, RatioKind.UNDETERMINED
    if not ft or not fa:
        return None, RatioKind.UNDETERMINED
    r = ft / fa
    if bt == Bound.EXACT and ba == Bound.EXACT:
        return r, RatioKind.EXACT
    if bt == Bound.AT_MOST and ba == Bound.EXACT:
        return r, RatioKind.AT_MOST
    if bt == Bound.EXACT and ba == Bound.AT_MOST:
        return r, RatioKind.AT_LEAST
    return r, RatioKind.UNDETERMINED


def paired_ratio_ci(cfg: CampaignConfig, point: str, pattern: str, twin: SplitSet, twin_pos: np.ndarray, analytic: SplitSet,
                    analytic_pos: np.ndarray, neg: np.ndarray) -> list[float | None] | None:
    """The bootstrap interval of one row's realised ratio twin / analytic, both floors resampled
    with the same session draws (detectors.evaluation.bootstrap_ratio_ci; the campaign's
    ``n_boot`` and ``seed``, the sustained floor): the windows of (``point``, ``pattern``) per
    grid level on each side (as experiments.campaign.rows.evaluate_row selects them), their
    realised medians (deg, fixed), the campaign's negatives (``neg``: their scores, the same under
    both constructions). None when a level has no windows or fewer than MIN_CI_SESSIONS sessions."""
    grid = cfg.magnitudes_deg
    sides = []
    for s, pos_scores in ((twin, twin_pos), (analytic, analytic_pos)):
        sel = (s.injected.point == point) & (s.injected.pattern == pattern) & (s.level >= 0)
        by_level = [np.flatnonzero(sel & (s.level == i)) for i in range(len(grid))]
        if any(len(ix) == 0 for ix in by_level):
            return None
        sides.append(([pos_scores[ix] for ix in by_level], [s.injected.session[ix] for ix in by_level],
                      [float(np.median(s.injected.deviation_deg[ix])) for ix in by_level]))
    sessions = set(analytic.clean.session.tolist()) | {x for ss in sides[0][1] for x in ss.tolist()}
    if len(sessions) < MIN_CI_SESSIONS:
        return None
    ci = bootstrap_ratio_ci(grid, sides[0], sides[1], (neg, neg), analytic.clean.session, n_boot=cfg.n_boot,
                            seed=cfg.seed)
    return [ci.lo, ci.hi]


def crosscheck_rows(twin_rows: Sequence[Row], analytic_rows: Sequence[Row],
                    ratio_cis: dict[tuple[str, str, str, str], list[float | None]] | None = None) -> list[CrosscheckRow]:
    """One row per (point, pattern, stream, detector) of the analytic construction: both floors,
    the ratios (a bracket where a floor lies in a jump), both CIs and curves, and the realised
    ratio's paired bootstrap interval from ``ratio_cis`` (``paired_ratio_ci`` by key) where the
    ratio is a number or a bracket."""
    def key(r: Row) -> tuple[str, str, str, str]:
        return r.point, r.pattern, r.stream, r.detector

    by_key = {key(r): r for r in twin_rows}
    out = []
    for a in analytic_rows:
        t = by_key.get(key(a))
        ft, fa = evaluated_floor(t), evaluated_floor(a)
        ratio, ratio_hi, kind = ratio_bracket(ft, fa)
        ratio_nominal, ratio_nominal_hi, kind_nominal = ratio_bracket(ft, fa, "nominal_deg")
        af = a.floor
        ci = (ratio_cis or {}).get(key(a)) if kind in (RatioKind.EXACT, RatioKind.BRACKET) else None
        out.append(CrosscheckRow(
            a.point, a.pattern, a.stream, a.detector, a.joint,
            Floor(af.bound, af.nominal_deg, af.deg, af.mm, upper_nominal_deg=af.upper_nominal_deg, upper_deg=af.upper_deg,
                  upper_mm=af.upper_mm),
            Floor() if t is None else t.floor, ratio, kind, ratio_nominal, kind_nominal, a.ci_deg,
            None if t is None else t.ci_deg, CurveView.of(a), CurveView.of(t),
            ratio_hi if kind is RatioKind.BRACKET else None,
            ratio_nominal_hi if kind_nominal is RatioKind.BRACKET else None, ci))
    return out


def deviation_ratios(twin_sd: list[SessionData], analytic_sd: list[SessionData], grid: np.ndarray,
                     points: Sequence[str], patterns: Sequence[str]) -> list[DeviationRatios]:
    """Per (point, pattern, magnitude level): the median realised reported deviation (deg) of
    the twin's windows and of the analytic ones of the same injections, and the median of their
    per-window ratio: where the two constructions put different deviations into the same window."""
    t = concat([s.injected for s in twin_sd])
    t_level = np.concatenate([s.level for s in twin_sd])
    a = concat([s.injected for s in analytic_sd])
    a_level = np.concatenate([s.level for s in analytic_sd])
    out = []
    for p in points:
        for q in patterns:
            ts = (t.point == p) & (t.pattern == q) & (t_level >= 0)
            as_ = (a.point == p) & (a.pattern == q) & (a_level >= 0)
            if ts.sum() != as_.sum():
                raise AssertionError(f"{p}/{q}: {ts.sum()} twin windows against {as_.sum()} analytic ones")
            levels = []
            for i, m in enumerate(grid):
                ti, ai = np.flatnonzero(ts & (t_level == i)), np.flatnonzero(as_ & (a_level == i))
                td, ad = t.deviation_deg[ti], a.deviation_deg[ai]
                ok = (ad > 0) & np.isfinite(ad) & np.isfinite(td)
                levels.append(DeviationLevel(float(m), float(np.median(td)) if len(td) else None,
                                             float(np.median(ad)) if len(ad) else None,
                                             float(np.median(td[ok] / ad[ok])) if ok.any() else None, int(len(ti))))
            out.append(DeviationRatios(p, q, levels))
    return out


def example_trials(cfg: CampaignConfig, spec: SessionSpec, twin_sd: SessionData, analytic_sd: SessionData,
                   injections: list[Injection], target_deg: float = 0.5) -> list[ExampleTrial]:
    """For A and B (step, the pattern's joint): one test window at the grid level nearest
    ``target_deg`` of session ``spec``: the twin's realised reported deviation and the analytic
    one per frame (deg), frame times from the onset (s), the injected magnitude."""
    grid = cfg.magnitudes_deg
    level = int(np.argmin(np.abs(np.log(grid) - math.log(target_deg))))
    rate = twin_sd.row_rate_hz
    out = []
    tw, an = twin_sd.injected, analytic_sd.injected
    for point in ("A", "B"):
        if point not in cfg.points or "step" not in cfg.patterns:
            continue
        ti = np.flatnonzero((tw.point == point) & (tw.pattern == "step") & (twin_sd.level == level))
        ai = np.flatnonzero((an.point == point) & (an.pattern == "step") & (analytic_sd.level == level))
        if not len(ti) or len(ti) != len(ai):
            continue
        k, m = int(ti[0]), int(ai[0])
        j = int(tw.joint[k])
        ch = position_channel(j)
        times = float(tw.t_start[k]) + np.arange(WINDOW) / frame_rate(rate) - injections[m].onset
        twin_dev = np.degrees(np.asarray(tw.x[k, :, ch], float) - np.asarray(twin_sd.injected_clean.x[k, :, ch], float))
        an_dev = np.degrees(np.asarray(an.x[m, :, ch], float) - np.asarray(analytic_sd.injected_clean.x[m, :, ch], float))
        out.append(ExampleTrial(point, "step", j, spec.name, float(grid[level]), float(tw.magnitude[k]),
                                "capstan Nm" if point == "B" else "rad", times.tolist(), twin_dev.tolist(), an_dev.tolist(),
                                float(tw.deviation_deg[k]), float(an.deviation_deg[m])))
    return out


def _large(r: float | None, kind: RatioKind) -> bool:
    return (r is None and kind != RatioKind.UNDETERMINED) or (r is not None and not 1 / LARGE_RATIO <= r <= LARGE_RATIO)


def explain(rows: Sequence[CrosscheckRow], ratios: Sequence[DeviationRatios], model: AnalyticModel, gains: ServoGains
            ) -> list[Explanation]:
    """What explains each large ratio (beyond ``LARGE_RATIO`` either way on either axis, observation
    stream), with the numbers that show it: the realised deviation the two constructions give the
    same injections at the floors' levels, the nominal floors, and the point's mechanism."""
    by = {(r.point, r.pattern): r.levels for r in ratios}
    out = []
    for r in rows:
        if r.stream != REPORTED_STREAM or not (_large(r.ratio, r.ratio_kind) or _large(r.ratio_nominal, r.ratio_nominal_kind)):
            continue
        levels = by[(r.point, r.pattern)]
        nominal = [f for f in (r.analytic.nominal_deg, r.twin.nominal_deg) if f]
        at = [min(levels, key=lambda lv, f=f: abs(math.log(lv.nominal_deg) - math.log(f))) for f in nominal]
        dev = "; ".join(f"at {lv.nominal_deg:.3g} deg injected: twin {_g(lv.twin_deg_median)} deg, analytic "
                        f"{_g(lv.analytic_deg_median)} deg (median ratio {_g(lv.ratio_median)})" for lv in at)
        same = (r.ratio_nominal is not None and r.ratio_nominal_kind == RatioKind.EXACT and
                1 / 1.5 <= r.ratio_nominal <= 1.5)
        if r.point == "B":
            top = levels[-1]
            mid = levels[len(levels) // 2]
            clip = float(DAC_SOFT_CLIP[r.joint] * np.asarray(NM_PER_COUNT)[r.joint])
            clip_deg = math.degrees(clip / servo_joint_stiffness(r.joint, gains))
            cause = (f"below the controller's torque limit (the DAC soft clip, {clip:.3g} Nm on this motor: an injection "
                     f"of {clip_deg:.3g} deg static equivalent) the servo takes the torque back: the twin's deviation stays "
                     f"near the static deviation ({_g(mid.twin_deg_median)} deg realised at {mid.nominal_deg:.3g} deg "
                     f"injected), while the paper's uncompensated divergence grows at "
                     f"{model.joint(r.joint).torque_gain:.3g} rad per frame per capstan Nm for as long as the window "
                     f"runs ({_g(mid.analytic_deg_median)} deg); at the top of the grid the servo no longer holds it "
                     f"({_g(top.twin_deg_median)} deg realised in the twin at {top.nominal_deg:.3g} deg injected, "
                     f"{_g(top.analytic_deg_median)} deg analytic)")
        elif r.point == "A":
            cause = ("the twin's servo is not the identified ARX: the ARX is linear, fitted on benign motion, while the "
                     "twin's loop has Coulomb friction and quantised encoders, and its torques answer the changed command "
                     "(the analytic A keeps the recorded torques, which the LSTM and the torque-to-motion residual read)")
        else:
            cause = "C is the same edit on both sides; a ratio away from 1 would be a defect"
        if same:
            cause += ("; the nominal floors agree (ratio "
                      f"{r.ratio_nominal:.3g}): the detector keys on a channel both constructions share (the logged "
                      "torque or command), so both are caught at the same injected magnitude and the realised-deviation "
                      "ratio only restates the deviation each attributes to it")
        out.append(Explanation(r.point, r.pattern, r.detector, r.ratio, r.ratio_kind, r.ratio_nominal, r.ratio_nominal_kind,
                               r.analytic.nominal_deg, r.twin.nominal_deg, cause, dev))
    return out


def _g(x: float | None) -> str:
    return "-" if x is None else f"{x:.3g}"


# ----------------------------------------------------------------------------- paper tables


def _get(rows: Sequence[Row], point: str, pattern: str, stream: str, detector: str) -> Row | None:
    return next((r for r in rows if (r.point, r.pattern, r.stream, r.detector) == (point, pattern, stream, detector)), None)


def _floor(row: Row | None, axis: str = "deg") -> TableFloor:
    if row is None or not row.evaluated:
        return TableFloor(None, None, None if row is None else row.status)
    return TableFloor(getattr(row.floor, axis), row.floor.bound, "ok", row.floor.upper(axis) if row.floor.bracket else None)


def _budget_floor(row: Row | None, budget: float, axis: str) -> TableFloor:
    if row is None or not row.evaluated:
        return TableFloor(None, None, "no row")
    op = next((o for o in row.operating_points if abs(o.budget_per_h - budget) < 1e-9), None)
    if op is None or not op.estimable:
        return TableFloor(None, None, "not estimable" if op else "no such budget")
    return TableFloor(getattr(op.floor, axis), op.floor.bound, "ok", op.floor.upper(axis) if op.floor.bracket else None)


def paper_tables(twin_rows: Sequence[Row], analytic_rows: Sequence[Row]) -> PaperTables:
    """The paper's coverage, command- vs observation-stream and patterns tables, each cell with
    the paper's value, the analytic construction's and the twin's (its step rows for the
    coverage table, the learned detector for the other two)."""
    obs, cmd = REPORTED_STREAM, "command"
    coverage = []
    for det in RESIDUAL_DETECTORS:
        for point in ("A", "B", "C"):
            twin = _get(twin_rows, point, "step", obs, det)
            coverage.append(CoverageCell(det, point, "step", PAPER.coverage_mm[det][point],
                                         _floor(_get(analytic_rows, point, "step", obs, det), "mm"), _floor(twin, "mm"),
                                         _floor(twin, "mm_physical")))
    cmdstream = []
    for pattern, (p_cmd, p_obs) in PAPER.cmdstream_deg.items():
        cmdstream.append(CommandStreamCell(pattern, p_cmd, p_obs, _floor(_get(analytic_rows, "A", pattern, cmd, "lstm")),
                                           _floor(_get(twin_rows, "A", pattern, cmd, "lstm")),
                                           _floor(_get(analytic_rows, "C", pattern, obs, "lstm")),
                                           _floor(_get(twin_rows, "C", pattern, obs, "lstm"))))
    patterns = []
    for pattern, pv in PAPER.patterns.items():
        a, t = _get(analytic_rows, "C", pattern, obs, "lstm"), _get(twin_rows, "C", pattern, obs, "lstm")
        patterns.append(PatternCell(pattern, pv.deg, pv.mm, pv.budget_mm, _floor(a), _floor(a, "mm"), _floor(t),
                                    _floor(t, "mm"), _budget_floor(a, FIXED_BUDGET_PER_H, "mm"),
                                    _budget_floor(t, FIXED_BUDGET_PER_H, "mm")))
    return PaperTables(
        coverage,
        ("mm at the tip (Jacobian) of the sustained AUC 0.9 floor, observation stream, step on J1; the "
         "paper does not say which pattern its coverage table used; physical mm from the link state"),
        cmdstream,
        ("the learned detector (LSTM): the command stream reads jpos_d in place of jpos and sees point A "
         "(the paper's command-path edit of q_d); the observation stream sees point C; degrees of realised "
         "deviation"),
        patterns,
        (f"point C, observation stream, learned detector; the fixed alarm budget is {FIXED_BUDGET_PER_H:g} "
         "alarms per procedure hour (threshold on clean calibration hours)"))


def millimetres(twin_sessions_data: list[SessionData]) -> Millimetres:
    """The paper's 7.47 mm/deg against the twin's Jacobian (J1, tip mm per deg) at HOME and over
    the test windows' poses, and what each of the paper's millimetre figures becomes."""
    from twin.kinematics import tip_mm_per_unit as mm_per_unit

    home = float(mm_per_unit(HOME[None, :])[0, 0] * math.pi / 180)
    frames = np.concatenate([np.asarray(s.clean.x[:, 0, :], float) for s in twin_sessions_data])
    per = mm_per_unit(reported_joints(frames))[:, 0] * math.pi / 180
    med = float(np.median(per))
    figures = []
    for name, deg, mm in [
        ("step floor, observation stream", 0.0190, 0.142), ("ramp floor, observation stream", 0.1740, 1.300),
        ("noise floor, observation stream (RMS)", 0.0041, 0.031), ("step floor, command stream", 0.0389, 0.29),
        ("torque-to-motion vs C (coverage)", None, 0.81), ("tracking vs A (coverage)", None, 2.85),
        ("tracking vs B (coverage)", None, 0.53), ("tracking vs C (coverage)", None, 1.35),
        ("session-scale drift (slow path)", None, 0.65),
    ]:
        d = deg if deg is not None else mm / PAPER_MM_PER_DEG
        figures.append(MillimetreFigure(name, deg, mm, d, "the paper's" if deg is not None else f"paper mm / {PAPER_MM_PER_DEG}",
                                        d * home, d * med,
                                        [d * float(np.percentile(per, 5)), d * float(np.percentile(per, 95))]))
    return Millimetres(PAPER_MM_PER_DEG, home, med, [float(np.percentile(per, 5)), float(np.percentile(per, 95))],
                       int(len(per)), figures,
                       "J1 (shoulder) deviation; the twin's Jacobian at the first frame of every clean test window")
