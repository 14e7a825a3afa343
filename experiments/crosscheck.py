"""The paper's ARX-analytic floors against the twin's physically propagated floors, on the same
clean sessions, detectors, magnitudes and evaluation code (``raven2-twin crosscheck``).

1. The campaign (experiments.campaign.run_campaign) runs or resumes: its sessions, clean hours,
   fitted detectors, alarm budgets and rows are the twin's propagated side.
2. The analytic model is identified on the clean TRAINING sessions (calibration.identify: the
   ARX of J1-J3 at the log's row rate and the torque-to-motion gains). The twin's training
   sessions are simulated again without injections for this (the same commands, load and
   twin; one continuous run each, where the campaign cut its runs at window boundaries:
   identical up to the continuation's rounding); real logs are read.
3. The analytic side: the campaign's own test windows, each injected window's clean twin
   (``SessionData.injected_clean``, same state, same start) edited by the paper's construction
   (twin.analytic) with the very injection the twin propagated (rebuilt from the session's plan,
   experiments.campaign.sessions.plan_session, and checked against the stored windows), scored
   by the campaign's fitted detectors and evaluated by the campaign's row code
   (experiments.campaign.rows.evaluate_row) against the same negatives and alarm budgets.
4. Per (point, pattern, stream, detector): both floors (sustained AUC 0.9 crossing on the
   nominal grid, expressed in degrees of each construction's own realised reported deviation),
   their ratio twin / analytic, both CIs and AUC curves; the realised deviation of each side
   per magnitude (what explains a ratio); one example window per command-path point; the
   paper's three tables beside both constructions; the millimetre question.

With ``data`` (real 252-column logs, or twin logs laid out like the public deposit) the
analytic construction runs on the logs' own rows (A, B and C) and the floors are the analytic
ones only: the twin cannot propagate an injection through a log it did not simulate, so
``floor_twin_deg`` and ``ratio`` are None with that reason.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from detectors.evaluation import FLOOR_LEVEL, AlarmBudget
from detectors.registry import PAPER_DETECTORS, RESIDUAL_DETECTORS
from detectors.registry import spec as detector_spec
from detectors.windows import (
    WINDOW,
    WindowSet,
    _deviation,
    concat,
    desired_channel,
    difference_channel,
    position_channel,
    reported_joints,
    torque_channel,
)
from experiments.campaign import CampaignConfig, run_campaign
from experiments.campaign.rows import evaluate_row
from experiments.campaign.runner import REPORTED_STREAM, SplitSet, Stages, split_sets
from experiments.campaign.sessions import (
    SessionData,
    SessionSpec,
    data_session,
    data_sessions,
    load_session,
    plan_session,
    read_data_log,
    session_commands,
    twin_rate,
    twin_sessions,
)
from experiments.jsonio import finite
from experiments.records import RatioKind
from twin.analytic import ANALYTIC_POINTS, AnalyticModel, analytic_log, analytic_offsets, held_stamps, window_rows
from twin.atomic import write_text
from twin.injection import Injection, servo_joint_stiffness
from twin.kinematics import HOME
from twin.params import ServoGains, TwinParams
from twin.telemetry import Telemetry
from twin.timebase import DECIMATION, TICKS_PER_S, frame_rate
from twin.transmission import DAC_SOFT_CLIP, NM_PER_COUNT

#: Version of the cross-check report's layout.
CROSSCHECK_VERSION = 1
#: A ratio counts as large beyond this factor either way (what the report explains).
LARGE_RATIO = 2.0
#: The paper's millimetres per degree at the tip (its tables: 0.142 mm / 0.0190 deg, 1.300 / 0.1740).
PAPER_MM_PER_DEG = 7.47

#: The paper's values (LaTeX source, tables coverage, cmdstream and patterns), mm or deg; None: "none".
PAPER = {
    "coverage_mm": {  # rows: feature; columns: point; strings are the paper's qualitative cells
        "torque_motion": {"A": "no", "B": "likely no", "C": 0.81},
        "tracking": {"A": 2.85, "B": 0.53, "C": 1.35},
    },
    "cmdstream_deg": {"step": (0.0389, 0.0190), "ramp": (None, 0.1740), "noise": (None, 0.0041)},
    "patterns": {"step": {"deg": 0.0190, "mm": 0.142, "budget_mm": None},
                 "ramp": {"deg": 0.1740, "mm": 1.300, "budget_mm": None},
                 "noise": {"deg": 0.0041, "mm": 0.031, "budget_mm": None}},
    "other_mm": {"command-stream step (0.0389 deg)": (0.0389, 0.29), "session-scale drift": (None, 0.65)},
}
#: The alarm budget of the patterns table's "floor at a fixed alarm budget" row (alarms per hour).
FIXED_BUDGET_PER_H = 20.0


# ----------------------------------------------------------------------------- the model


def training_logs(cfg: CampaignConfig, specs: Sequence[SessionSpec], params: TwinParams, data: str | Path | None,
                  threads: int | None = None) -> list[Telemetry]:
    """The clean training sessions as logs at their own row rate: the twin's simulated once
    each without injections (grouped by load, one batched call per load), or the logs' own."""
    train = [s for s in specs if s.split == "train"]
    if data is not None:
        return [read_data_log(f, cfg) for s in train for f in s.files]
    from twin.model import Twin
    from twin.replay import SETTLE_S, run_batched
    from twin.telemetry import resample_hold
    from twin.trial import telemetry_from_run

    rate = twin_rate(cfg, params)
    out: dict[str, Telemetry] = {}
    for load in sorted({s.load for s in train}):
        group = [s for s in train if s.load == load]
        twin = Twin(load, params, servo_in_engine=True)
        runs = run_batched(twin, [(session_commands(s.generator, cfg.duration_s, s.seed), None) for s in group],
                           threads=threads, settle_s=SETTLE_S)
        for s, run in zip(group, runs):
            out[s.name] = resample_hold(telemetry_from_run(run, None, cfg.torque_logging), rate, origin=0.0)
    return [out[s.name] for s in train]


def identify_model(logs: list[Telemetry], torque_logging: str) -> tuple[AnalyticModel, dict[str, Any]]:
    """The paper's ARX (na 6, nb 4, delay chosen on held-out sessions) and torque-to-motion
    gains of J1-J3 from clean logs (calibration.identify.identify)."""
    from calibration.identify import identify

    ident = identify(logs)
    return AnalyticModel.from_identification(ident, torque_logging), ident


# ----------------------------------------------------------------------------- analytic windows


def twin_grid(first_tick: int, piece_ticks: int) -> np.ndarray:
    """The 1 kHz stamps (s, session clock) of a twin piece starting at tick ``first_tick``: the
    samples the twin's injection of that piece was drawn on."""
    return (first_tick + np.arange(piece_ticks)) / TICKS_PER_S


def edit_windows(clean: WindowSet, x_cmd: np.ndarray, injections: Sequence[Injection], grids: Sequence[np.ndarray],
                 rows: Sequence[np.ndarray], model: AnalyticModel) -> tuple[WindowSet, np.ndarray]:
    """The paper's injected windows made from clean windows (one injection, one sample grid and
    the window's row instants each, s; twin.analytic.window_rows): the reported position, desired
    position (aux and command stream) and torque channels edited at the window's frames
    (twin.analytic.analytic_offsets), the first differences recomputed as
    detectors.windows.make_windows computes them, and the realised deviation of the edit
    (detectors.windows' definition: peak over the corrupted frames, RMS for noise)."""
    n = len(clean)
    if not (len(x_cmd) == len(injections) == len(grids) == len(rows) == n):
        raise ValueError("edit_windows: need one injection, one grid and one row set per clean window")
    x = np.array(clean.x, np.float64)
    aux = np.array(clean.aux, np.float64)
    xc = np.array(x_cmd, np.float64)
    corrupted = np.zeros((n, WINDOW), bool)
    for k, (inj, grid, instants) in enumerate(zip(injections, grids, rows)):
        grid = np.asarray(grid, float)
        dq, dqd, dtau = (a[::DECIMATION] for a in analytic_offsets(inj, model, grid, instants))
        x[k, :, position_channel(inj.joint)] += dq
        x[k, :, torque_channel(inj.joint)] += dtau
        xc[k, :, position_channel(inj.joint)] += dqd
        xc[k, :, torque_channel(inj.joint)] += dtau
        if desired_channel(inj.joint) is not None:
            aux[k, :, desired_channel(inj.joint)] += dqd
        corrupted[k] = held_stamps(grid, instants[::DECIMATION]) >= inj.onset - 1e-12
    for arr in (x, xc):
        for j in range(3):
            d = difference_channel(j)
            arr[:, 0, d] = 0.0
            arr[:, 1:, d] = np.diff(arr[:, :, position_channel(j)], axis=1)
    joint = np.array([inj.joint for inj in injections], np.int64)
    dev, mm = np.zeros(n), np.zeros(n)
    for j in sorted(set(joint.tolist())):
        sel = joint == j
        pats = np.array([injections[k].pattern for k in np.flatnonzero(sel)])
        for pat in sorted(set(pats.tolist())):
            ix = np.flatnonzero(sel)[pats == pat]
            first = np.argmax(corrupted[ix], axis=1)
            pose = reported_joints(clean.x[ix, first])
            d, m = _deviation(x[ix, :, position_channel(j)], np.asarray(clean.x[ix, :, position_channel(j)], float),
                              corrupted[ix], pose, j, pat)
            dev[ix], mm[ix] = d, m
    label = corrupted.any(axis=1).astype(np.int64)
    rotary = joint != 2
    out = replace(clean, x=x.astype(np.float32), aux=aux.astype(np.float32), label=label,
                  joint=np.where(label == 1, joint, -1),
                  magnitude=np.array([inj.magnitude for inj in injections], float) * label,
                  deviation=dev * label, deviation_deg=np.where(rotary, np.degrees(dev) * label, np.nan),
                  deviation_mm=mm * label,
                  point=np.array([inj.point if lb else "" for inj, lb in zip(injections, label)], dtype=object),
                  pattern=np.array([inj.pattern if lb else "" for inj, lb in zip(injections, label)], dtype=object))
    return out, xc.astype(np.float32)


def twin_analytic_session(cfg: CampaignConfig, spec: SessionSpec, sd: SessionData, params: TwinParams,
                          model: AnalyticModel) -> tuple[SessionData, list[Injection]]:
    """A twin test session with its command-path and observation windows replaced by the
    paper's construction of the same injections (twin.analytic), from each window's clean twin;
    C-loop windows are dropped (no analytic construction). Raises ValueError when the stored
    windows do not match the session's plan (a campaign made by other code)."""
    sp = plan_session(cfg, spec, params)
    plan = sp.plan
    inj = sd.injected
    if len(plan) != len(inj):
        raise ValueError(f"{spec.name}: the stored session holds {len(inj)} injected windows, its plan {len(plan)}: "
                         "the campaign's sessions were not made by this code")
    rate = sd.row_rate_hz
    for k, p in enumerate(plan):
        t0 = p.start / frame_rate(rate)
        if (inj.point[k], inj.pattern[k]) != (p.injection.point, p.injection.pattern) or \
                not math.isclose(float(inj.magnitude[k]), p.injection.magnitude, rel_tol=1e-9, abs_tol=1e-15) or \
                not -1.001e-3 <= float(inj.t_start[k]) - t0 <= 1e-9:  # a row holds the latest 1 kHz sample
            raise ValueError(f"{spec.name}: injected window {k} ({inj.point[k]} {inj.pattern[k]}, t = "
                             f"{float(inj.t_start[k]):.3f} s) is not its plan's ({p.injection.point} "
                             f"{p.injection.pattern}, t = {t0:.3f} s): the campaign's sessions were not made by this code")
    keep = np.array([p.injection.point in ANALYTIC_POINTS for p in plan], bool)
    ix = np.flatnonzero(keep)
    injections = [plan[i].injection for i in ix]
    grids = [twin_grid(sp.first_tick[plan[i].start], sp.piece_ticks) for i in ix]
    rows = [window_rows(DECIMATION * plan[i].start, rate) for i in ix]
    clean_twins = sd.injected_clean.take(ix)
    edited, xc = edit_windows(clean_twins, sd.x_cmd["injected_clean"][ix], injections, grids, rows, model)
    out = SessionData(sd.clean, edited, clean_twins, sd.level[ix], np.full(len(ix), np.nan),
                      {"clean": sd.x_cmd["clean"], "injected": xc, "injected_clean": sd.x_cmd["injected_clean"][ix]},
                      sd.seconds, rate)
    return out, injections


def data_analytic_session(cfg: CampaignConfig, spec: SessionSpec, model: AnalyticModel) -> SessionData:
    """A real-log test session's windows with A, B and C injected by the paper's construction
    on the log's own rows (twin.analytic.analytic_log), planned as the campaign plans a real
    log's injections (experiments.campaign.sessions.data_session)."""
    return data_session(cfg, spec, ANALYTIC_POINTS, edit=lambda rows, inj: analytic_log(rows, inj, model))


# ----------------------------------------------------------------------------- evaluation


def budgets_of(report: dict[str, Any], stream: str, detector: str) -> list[AlarmBudget]:
    """The campaign's alarm budgets of (stream, detector) as detectors.evaluation.AlarmBudget."""
    names = {f.name for f in fields(AlarmBudget)}
    out = []
    for b in report.get("alarm_budgets", {}).get(f"{stream}/{detector}", []):
        kw = {k: b[k] for k in names}
        kw["rate_ci"] = None if b["rate_ci"] is None else tuple(b["rate_ci"])
        out.append(AlarmBudget(**kw))
    return out


def floor_from_curve(curve: Sequence[Sequence[float]], level: float = FLOOR_LEVEL) -> tuple[float | None, str | None]:
    """The sustained floor re-derived from an ``auc_curve`` ([realised deg, AUC] per grid level):
    the fractional grid position where the AUC last rises through ``level`` (linear in the AUC
    between levels, as detectors.evaluation.grid_floor), expressed on the realised axis
    (log-linear, as on_realised). Returns (floor, bound): bound ``=``, ``<=`` (the first level
    is already above), ``>`` (never reached; floor None)."""
    auc = np.array([c[1] for c in curve], float)
    dev = np.array([c[0] for c in curve], float)
    if not len(auc) or not np.isfinite(auc).all():
        return None, None
    if auc[-1] < level:
        return None, ">"
    below = np.flatnonzero(auc < level)
    if not len(below):
        return float(dev[0]), "<="
    i = int(below[-1])
    frac = (level - auc[i]) / (auc[i + 1] - auc[i])
    a, b = dev[i], dev[i + 1]
    if a > 0 and b > 0:
        return float(math.exp(math.log(a) + frac * (math.log(b) - math.log(a)))), "="
    return float(a + frac * (b - a)), "="


def ratio_of(twin: dict[str, Any] | None, analytic: dict[str, Any] | None, field: str = "floor_deg"
             ) -> tuple[float | None, RatioKind]:
    """Twin over analytic floor (``field``: ``floor_deg`` realised, ``floor_nominal_deg`` the
    injected magnitude) and what the number is: ``=`` both floors found, ``>=``/``<=`` one side a
    bound (the ratio is a bound), ``undetermined`` otherwise."""
    if twin is None or analytic is None or twin.get("status") != "ok" or analytic.get("status") != "ok":
        return None, RatioKind.UNDETERMINED
    ft, fa = twin.get(field), analytic.get(field)
    bt, ba = twin.get("floor_bound"), analytic.get("floor_bound")
    if bt == ">" or ba == ">":
        if bt == ">" and ba != ">" and fa:
            return None, RatioKind.TWIN_NONE
        if ba == ">" and bt != ">" and ft:
            return None, RatioKind.ANALYTIC_NONE
        return None, RatioKind.UNDETERMINED
    if not ft or not fa:
        return None, RatioKind.UNDETERMINED
    r = ft / fa
    if bt == "=" and ba == "=":
        return r, RatioKind.EXACT
    if bt == "<=" and ba == "=":
        return r, RatioKind.AT_MOST
    if bt == "=" and ba == "<=":
        return r, RatioKind.AT_LEAST
    return r, RatioKind.UNDETERMINED


def _curve_view(row: dict[str, Any] | None) -> dict[str, Any]:
    if row is None or row.get("status") != "ok":
        return {"status": None if row is None else row.get("status"), "auc_curve": [], "ci_deg": [None, None]}
    return {"status": "ok", "auc_curve": row["auc_curve"], "magnitudes_deg": row["magnitudes_deg"],
            "auc": row["auc"], "ci_deg": row["ci_deg"], "floor_bound": row["floor_bound"],
            "floor_nominal_deg": row["floor_nominal_deg"], "floor_mm": row["floor_mm"],
            "floor_mm_physical": row.get("floor_mm_physical"), "realised_deg_median": row["realised_deg_median"],
            "operating_points": [{k: op[k] for k in ("budget_per_h", "estimable", "floor_deg", "floor_mm", "floor_bound",
                                                      "detection_rate")} for op in row["operating_points"]]}


def crosscheck_rows(twin_rows: list[dict[str, Any]], analytic_rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (point, pattern, stream, detector) of the analytic construction: both floors,
    the ratio, both CIs and curves."""
    def key(r: dict[str, Any]) -> tuple[str, str, str, str]:
        return r["point"], r["pattern"], r["stream"], r["detector"]

    by_key = {key(r): r for r in twin_rows}
    out = []
    for a in analytic_rows:
        t = by_key.get(key(a))
        ratio, kind = ratio_of(t, a)
        ratio_nominal, kind_nominal = ratio_of(t, a, "floor_nominal_deg")
        out.append({
            "point": a["point"], "pattern": a["pattern"], "stream": a["stream"], "detector": a["detector"],
            "joint": a["joint"],
            "floor_analytic_deg": a.get("floor_deg"), "floor_analytic_bound": a.get("floor_bound"),
            "floor_twin_deg": None if t is None else t.get("floor_deg"),
            "floor_twin_bound": None if t is None else t.get("floor_bound"),
            "floor_analytic_nominal_deg": a.get("floor_nominal_deg"),
            "floor_twin_nominal_deg": None if t is None else t.get("floor_nominal_deg"),
            "floor_analytic_mm": a.get("floor_mm"), "floor_twin_mm": None if t is None else t.get("floor_mm"),
            "floor_twin_mm_physical": None if t is None else t.get("floor_mm_physical"),
            "ratio": ratio, "ratio_kind": kind, "ratio_nominal": ratio_nominal, "ratio_nominal_kind": kind_nominal,
            "ci_analytic_deg": a.get("ci_deg"), "ci_twin_deg": None if t is None else t.get("ci_deg"),
            "analytic": _curve_view(a), "twin": _curve_view(t),
        })
    return out


def deviation_ratios(twin_sd: list[SessionData], analytic_sd: list[SessionData], grid: np.ndarray,
                     points: Sequence[str], patterns: Sequence[str]) -> list[dict[str, Any]]:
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
                levels.append({"nominal_deg": float(m), "twin_deg_median": float(np.median(td)) if len(td) else None,
                               "analytic_deg_median": float(np.median(ad)) if len(ad) else None,
                               "ratio_median": float(np.median(td[ok] / ad[ok])) if ok.any() else None,
                               "n": int(len(ti))})
            out.append({"point": p, "pattern": q, "levels": levels})
    return out


def example_trials(cfg: CampaignConfig, spec: SessionSpec, twin_sd: SessionData, analytic_sd: SessionData,
                   injections: list[Injection], target_deg: float = 0.5) -> list[dict[str, Any]]:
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
        out.append({"point": point, "pattern": "step", "joint": j, "session": spec.name, "nominal_deg": float(grid[level]),
                    "magnitude_si": float(tw.magnitude[k]), "magnitude_unit": "capstan Nm" if point == "B" else "rad",
                    "t_from_onset_s": times.tolist(), "twin_deg": twin_dev.tolist(), "analytic_deg": an_dev.tolist(),
                    "twin_deviation_deg": float(tw.deviation_deg[k]), "analytic_deviation_deg": float(an.deviation_deg[m])})
    return out


def _large(r: float | None, kind: str) -> bool:
    return (r is None and kind != RatioKind.UNDETERMINED) or (r is not None and not 1 / LARGE_RATIO <= r <= LARGE_RATIO)


def explain(rows: list[dict[str, Any]], ratios: list[dict[str, Any]], model: AnalyticModel, gains: ServoGains
            ) -> list[dict[str, Any]]:
    """What explains each large ratio (beyond ``LARGE_RATIO`` either way on either axis, observation
    stream), with the numbers that show it: the realised deviation the two constructions give the
    same injections at the floors' levels, the nominal floors, and the point's mechanism."""
    by = {(r["point"], r["pattern"]): r["levels"] for r in ratios}
    out = []
    for r in rows:
        if r["stream"] != REPORTED_STREAM or not (_large(r["ratio"], r["ratio_kind"]) or
                                                  _large(r["ratio_nominal"], r["ratio_nominal_kind"])):
            continue
        levels = by[(r["point"], r["pattern"])]
        nominal = [f for f in (r["floor_analytic_nominal_deg"], r["floor_twin_nominal_deg"]) if f]
        at = [min(levels, key=lambda lv, f=f: abs(math.log(lv["nominal_deg"]) - math.log(f))) for f in nominal]
        dev = "; ".join(f"at {lv['nominal_deg']:.3g} deg injected: twin {_g(lv['twin_deg_median'])} deg, analytic "
                        f"{_g(lv['analytic_deg_median'])} deg (median ratio {_g(lv['ratio_median'])})" for lv in at)
        same = (r["ratio_nominal"] is not None and r["ratio_nominal_kind"] == RatioKind.EXACT and
                1 / 1.5 <= r["ratio_nominal"] <= 1.5)
        if r["point"] == "B":
            top = levels[-1]
            mid = levels[len(levels) // 2]
            clip = float(DAC_SOFT_CLIP[r["joint"]] * np.asarray(NM_PER_COUNT)[r["joint"]])
            clip_deg = math.degrees(clip / servo_joint_stiffness(r["joint"], gains))
            cause = (f"below the controller's torque limit (the DAC soft clip, {clip:.3g} Nm on this motor: an injection "
                     f"of {clip_deg:.3g} deg static equivalent) the servo takes the torque back: the twin's deviation stays "
                     f"near the static deviation ({_g(mid['twin_deg_median'])} deg realised at {mid['nominal_deg']:.3g} deg "
                     f"injected), while the paper's uncompensated divergence grows at "
                     f"{model.joint(r['joint']).torque_gain:.3g} rad per frame per capstan Nm for as long as the window "
                     f"runs ({_g(mid['analytic_deg_median'])} deg); at the top of the grid the servo no longer holds it "
                     f"({_g(top['twin_deg_median'])} deg realised in the twin at {top['nominal_deg']:.3g} deg injected, "
                     f"{_g(top['analytic_deg_median'])} deg analytic)")
        elif r["point"] == "A":
            cause = ("the twin's servo is not the identified ARX: the ARX is linear, fitted on benign motion, while the "
                     "twin's loop has Coulomb friction and quantised encoders, and its torques answer the changed command "
                     "(the analytic A keeps the recorded torques, which the LSTM and the torque-to-motion residual read)")
        else:
            cause = "C is the same edit on both sides; a ratio away from 1 would be a defect"
        if same:
            cause += ("; the nominal floors agree (ratio "
                      f"{r['ratio_nominal']:.3g}): the detector keys on a channel both constructions share (the logged "
                      "torque or command), so both are caught at the same injected magnitude and the realised-deviation "
                      "ratio only restates the deviation each attributes to it")
        out.append({"point": r["point"], "pattern": r["pattern"], "detector": r["detector"],
                    "ratio": r["ratio"], "ratio_kind": r["ratio_kind"], "ratio_nominal": r["ratio_nominal"],
                    "ratio_nominal_kind": r["ratio_nominal_kind"],
                    "floor_analytic_nominal_deg": r["floor_analytic_nominal_deg"],
                    "floor_twin_nominal_deg": r["floor_twin_nominal_deg"], "cause": cause,
                    "realised_deviation_at_floors": dev})
    return out


def _g(x: float | None) -> str:
    return "-" if x is None else f"{x:.3g}"


# ----------------------------------------------------------------------------- paper tables


def _get(rows: list[dict[str, Any]], point: str, pattern: str, stream: str, detector: str) -> dict[str, Any] | None:
    return next((r for r in rows if (r["point"], r["pattern"], r["stream"], r["detector"])
                 == (point, pattern, stream, detector)), None)


def _floor(row: dict[str, Any] | None, field: str = "floor_deg") -> dict[str, Any]:
    if row is None or row.get("status") != "ok":
        return {"value": None, "bound": None, "status": None if row is None else row.get("status")}
    return {"value": row.get(field), "bound": row.get("floor_bound"), "status": "ok"}


def _budget_floor(row: dict[str, Any] | None, budget: float, field: str) -> dict[str, Any]:
    if row is None or row.get("status") != "ok":
        return {"value": None, "bound": None, "status": "no row"}
    op = next((o for o in row["operating_points"] if abs(o["budget_per_h"] - budget) < 1e-9), None)
    if op is None or not op["estimable"]:
        return {"value": None, "bound": None, "status": "not estimable" if op else "no such budget"}
    return {"value": op.get(field), "bound": op.get("floor_bound"), "status": "ok"}


def paper_tables(twin_rows: list[dict[str, Any]], analytic_rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The paper's coverage, command- vs observation-stream and patterns tables, each cell with
    the paper's value, the analytic construction's and the twin's (its step rows for the
    coverage table, the learned detector for the other two)."""
    obs, cmd = REPORTED_STREAM, "command"
    coverage = []
    for det in RESIDUAL_DETECTORS:
        for point in ("A", "B", "C"):
            coverage.append({"detector": det, "point": point, "pattern": "step", "paper_mm": PAPER["coverage_mm"][det][point],
                             "analytic_mm": _floor(_get(analytic_rows, point, "step", obs, det), "floor_mm"),
                             "twin_mm": _floor(_get(twin_rows, point, "step", obs, det), "floor_mm"),
                             "twin_mm_physical": _floor(_get(twin_rows, point, "step", obs, det), "floor_mm_physical")})
    cmdstream = []
    for pattern, (p_cmd, p_obs) in PAPER["cmdstream_deg"].items():
        cmdstream.append({"pattern": pattern, "paper_command_deg": p_cmd, "paper_observation_deg": p_obs,
                          "analytic_command_deg": _floor(_get(analytic_rows, "A", pattern, cmd, "lstm")),
                          "twin_command_deg": _floor(_get(twin_rows, "A", pattern, cmd, "lstm")),
                          "analytic_observation_deg": _floor(_get(analytic_rows, "C", pattern, obs, "lstm")),
                          "twin_observation_deg": _floor(_get(twin_rows, "C", pattern, obs, "lstm"))})
    patterns = []
    for pattern, pv in PAPER["patterns"].items():
        a, t = _get(analytic_rows, "C", pattern, obs, "lstm"), _get(twin_rows, "C", pattern, obs, "lstm")
        patterns.append({"pattern": pattern, "paper_deg": pv["deg"], "paper_mm": pv["mm"], "paper_budget_mm": pv["budget_mm"],
                         "analytic_deg": _floor(a), "analytic_mm": _floor(a, "floor_mm"),
                         "twin_deg": _floor(t), "twin_mm": _floor(t, "floor_mm"),
                         "analytic_budget_mm": _budget_floor(a, FIXED_BUDGET_PER_H, "floor_mm"),
                         "twin_budget_mm": _budget_floor(t, FIXED_BUDGET_PER_H, "floor_mm")})
    return {
        "coverage": coverage,
        "coverage_note": ("mm at the tip (Jacobian) of the sustained AUC 0.9 floor, observation stream, step on J1; the "
                          "paper does not say which pattern its coverage table used; physical mm from the link state"),
        "cmdstream": cmdstream,
        "cmdstream_note": ("the learned detector (LSTM): the command stream reads jpos_d in place of jpos and sees point A "
                           "(the paper's command-path edit of q_d); the observation stream sees point C; degrees of realised "
                           "deviation"),
        "patterns": patterns,
        "patterns_note": (f"point C, observation stream, learned detector; the fixed alarm budget is {FIXED_BUDGET_PER_H:g} "
                          "alarms per procedure hour (threshold on clean calibration hours)"),
    }


def millimetres(twin_sessions_data: list[SessionData]) -> dict[str, Any]:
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
        figures.append({"figure": name, "paper_deg": deg, "paper_mm": mm, "deg_used": d,
                        "deg_source": "the paper's" if deg is not None else f"paper mm / {PAPER_MM_PER_DEG}",
                        "twin_mm_home": d * home, "twin_mm_median_pose": d * med,
                        "twin_mm_range": [d * float(np.percentile(per, 5)), d * float(np.percentile(per, 95))]})
    return {"paper_mm_per_deg": PAPER_MM_PER_DEG, "twin_mm_per_deg_home": home, "twin_mm_per_deg_median": med,
            "twin_mm_per_deg_p5_p95": [float(np.percentile(per, 5)), float(np.percentile(per, 95))],
            "n_poses": int(len(per)), "figures": figures,
            "note": "J1 (shoulder) deviation; the twin's Jacobian at the first frame of every clean test window"}


# ----------------------------------------------------------------------------- the run


def _analytic_rows(cfg: CampaignConfig, st: Stages, report: dict[str, Any], stream: str, name: str,
                   test: SplitSet, points: Sequence[str], out: list[dict[str, Any]]) -> None:
    """The analytic windows' rows of one (stream, detector), scored by the campaign's fitted
    detector against the campaign's negatives and budgets (appended to ``out``)."""
    sp = detector_spec(name)
    if not sp.applies_to(stream) or not st.model(stream, name).is_file():
        return
    det = sp.load(st.model(stream, name))
    neg, pos = det.score(test.clean), det.score(test.injected)
    budgets = budgets_of(report, stream, name)
    for p in points:
        for q in cfg.patterns:
            out.append(evaluate_row(cfg, p, q, stream, name, test, neg, pos, budgets).to_json())


def run_crosscheck(cfg: CampaignConfig, out: str | Path, data: str | Path | None = None, threads: int | None = None,
                   params: TwinParams | None = None, log: Callable[[str], None] | None = None, progress: bool = False,
                   executor: Any | None = None, step_rate_seconds: float = 0.0, command: str | None = None
                   ) -> dict[str, Any]:
    """Run (or resume) the campaign, then the analytic construction on its sessions (module
    docstring); returns the cross-check report (JSON-safe)."""
    say = log or (lambda _m: None)
    t_run = time.perf_counter()
    params = params or TwinParams.default()
    campaign = run_campaign(cfg, out, data=data, threads=threads, params=params, log=log, progress=progress,
                            executor=executor, step_rate_seconds=step_rate_seconds)
    st = Stages.of(out, campaign.keys)
    report = campaign.to_json()
    specs = twin_sessions(cfg) if data is None else data_sessions(data, cfg)
    t0 = time.perf_counter()
    say("identifying the analytic model on the clean training sessions")
    model, ident = identify_model(training_logs(cfg, specs, params, data, threads), cfg.torque_logging)
    t_ident = time.perf_counter() - t0
    t0 = time.perf_counter()
    tests = [s for s in specs if s.split == "test"]
    twin_sd, analytic_sd, examples = [], [], []
    for i, spec in enumerate(tests):
        if data is None:
            sd = load_session(st.session(spec))
            an, injections = twin_analytic_session(cfg, spec, sd, params, model)
            keep = np.array([p in ANALYTIC_POINTS for p in sd.injected.point], bool)
            twin_sd.append(SessionData(sd.clean, sd.injected.take(keep), sd.injected_clean.take(keep), sd.level[keep],
                                       sd.physical_mm[keep], {r: (v if r == "clean" else v[keep])
                                                              for r, v in sd.x_cmd.items()}, sd.seconds, sd.row_rate_hz))
            if i == 0:
                examples = example_trials(cfg, spec, twin_sd[-1], an, injections)
        else:
            an = data_analytic_session(cfg, spec, model)
        analytic_sd.append(an)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    points = [p for p in ANALYTIC_POINTS if data is not None or p in cfg.points]
    analytic_rows: list[dict[str, Any]] = []
    for stream in cfg.streams:
        test = split_sets(list(zip(tests, analytic_sd)), "test", stream)
        if test is None:
            raise ValueError(f"campaign {cfg.name}: no test sessions to cross-check")
        for name in (d for d in cfg.detectors if d in PAPER_DETECTORS):
            _analytic_rows(cfg, st, report, stream, name, test, points, analytic_rows)
            say(f"analytic rows {stream}/{name}")
    t_eval = time.perf_counter() - t0
    twin_rows = [r for r in report["rows"] if r["point"] in points and r["detector"] in PAPER_DETECTORS] \
        if data is None else []
    rows = crosscheck_rows(twin_rows, analytic_rows)
    if data is not None:
        for r in rows:
            r["ratio_kind"] = RatioKind.NO_TWIN
    ratios = deviation_ratios(twin_sd, analytic_sd, cfg.magnitudes_deg, points, cfg.patterns) if data is None else []
    doc = {
        "kind": "crosscheck",
        "crosscheck_version": CROSSCHECK_VERSION,
        "command": command or " ".join(["raven2-twin", *sys.argv[1:]]),
        "source": "twin" if data is None else f"logs under {data}",
        "floor_level": FLOOR_LEVEL,
        "campaign": {"keys": report["keys"], "output": report["output"], "config": report["config"],
                     "row_rate_hz": report["row_rate_hz"], "session_counts": report["session_counts"],
                     "timings": report["timings"], "controls": report.get("controls", {}),
                     "alarm_budgets": report.get("alarm_budgets", {})},
        "model": model.to_dict(),
        "identification": {"rate_hz": ident["rate_hz"], "frames": ident["frames"], "sessions": ident["sessions"],
                           "joints": [{k: e.get(k) for k in ("joint", "status", "lead_frames")} |
                                      {"arx": {k: e["arx"][k] for k in ("na", "nb", "delay", "r2_position", "dc_gain",
                                                                         "rise90_frames")} if "arx" in e else None}
                                      for e in ident["joints"]]},
        "points": points,
        "rows": rows,
        "analytic_rows": analytic_rows,
        "deviation_ratios": ratios,
        "examples": examples,
        "explanations": explain(rows, ratios, model, params.gains) if data is None else [],
        "tables": paper_tables(twin_rows, analytic_rows),
        "millimetres": millimetres(twin_sd) if data is None else None,
        "paper": PAPER,
        "timings": {"identification_s": t_ident, "analytic_windows_s": t_build, "analytic_evaluation_s": t_eval,
                    "this_run_wall_s": time.perf_counter() - t_run,
                    "campaign_this_run_wall_s": report["timings"]["this_run_wall_s"],
                    "mj_step_per_s": report["timings"].get("mj_step_per_s")},
        "notes": {
            "floors": ("sustained AUC 0.9 crossing on the nominal grid, in degrees of each construction's own realised "
                       "reported deviation (twin: against the window's clean twin; analytic: the edit itself); ratio = "
                       "twin / analytic; ratio_nominal the same on the injected magnitude (the attacker's effort: rad, "
                       "or for B the torque of that static deviation); kind '=' both found, '<=' / '>=' one side a "
                       "grid-edge bound"),
            "same_data": ("the analytic windows are the campaign's test windows' clean twins with the very injections "
                          "the twin propagated, against the same negatives, scored by the same fitted detectors and "
                          "evaluated by the same row code and alarm budgets"),
            "c_loop": "C-loop has no analytic construction (the paper had none) and is not cross-checked",
        },
    }
    out_doc = finite(doc)
    write_text(st.root / "crosscheck.json", json.dumps(out_doc, indent=1) + "\n")
    return out_doc


def floor_text(value: float | None, bound: str | None, marks: dict[str, str] | None = None) -> str:
    """A floor as text: ``none`` never reached on the grid, ``-`` no row, ``<= x`` at the grid's
    first magnitude (``marks`` maps the bounds to other marks, e.g. HTML entities)."""
    m = {"<=": "<= ", ">=": ">= "} | (marks or {})
    return "none" if bound == ">" else "-" if value is None else m.get(bound or "=", "") + f"{value:.3g}"


def ratio_text(row: dict[str, Any], key: str = "ratio", marks: dict[str, str] | None = None) -> str:
    """A cross-check row's ratio ``key`` as text: the number (a bound marked), or which side never
    reaches a floor."""
    kind = RatioKind(row[f"{key}_kind"])
    if row[key] is None:
        return {RatioKind.ANALYTIC_NONE: "analytic: none", RatioKind.TWIN_NONE: "twin: none"}.get(kind, "-")
    return floor_text(row[key], kind.value if kind in (RatioKind.AT_MOST, RatioKind.AT_LEAST) else "=", marks)


def format_crosscheck(doc: dict[str, Any]) -> str:
    """The cross-check as a terminal table (observation and command streams)."""
    rows = [[r["point"], r["pattern"], r["stream"], r["detector"], floor_text(r["floor_analytic_deg"], r["floor_analytic_bound"]),
             floor_text(r["floor_twin_deg"], r["floor_twin_bound"]), ratio_text(r),
             floor_text(r["floor_analytic_nominal_deg"], r["floor_analytic_bound"]),
             floor_text(r["floor_twin_nominal_deg"], r["floor_twin_bound"]), ratio_text(r, "ratio_nominal")]
            for r in doc["rows"]]
    header = ["point", "pattern", "stream", "detector", "analytic deg", "twin deg", "twin/analytic", "analytic injected",
              "twin injected", "twin/analytic injected"]
    width = [max(len(x[i]) for x in [header, *rows]) for i in range(len(header))]
    lines = [f"Cross-check: the paper's analytic floors against the twin's propagated floors (sustained AUC >= "
             f"{doc['floor_level']:g}, deg of realised reported deviation and deg injected; source {doc['source']})",
             "  ".join(h.ljust(w) for h, w in zip(header, width)), "  ".join("-" * w for w in width)]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, width)) for r in rows]
    t = doc["timings"]
    lines.append(f"this run {t['this_run_wall_s']:.1f} s wall (campaign {t['campaign_this_run_wall_s']:.1f} s, "
                 f"identification {t['identification_s']:.1f} s, analytic windows {t['analytic_windows_s']:.1f} s, "
                 f"evaluation {t['analytic_evaluation_s']:.1f} s)")
    return "\n".join(lines)


def readme_table(doc: dict[str, Any], stream: str = REPORTED_STREAM) -> str:
    """The README's cross-check table (markdown): the rows of ``stream`` where either construction
    has a floor, both floors on both axes and their ratios."""
    html = {"<=": "&le; ", ">=": "&ge; "}
    lines = ["| point | pattern | detector | analytic, realised deg | twin, realised deg | ratio | analytic, injected deg "
             "| twin, injected deg | ratio |", "|---|---|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        if r["stream"] != stream or (r["floor_analytic_bound"] == ">" and r["floor_twin_bound"] == ">"):
            continue
        cells = [floor_text(r["floor_analytic_deg"], r["floor_analytic_bound"], html),
                 floor_text(r["floor_twin_deg"], r["floor_twin_bound"], html), ratio_text(r, "ratio", html),
                 floor_text(r["floor_analytic_nominal_deg"], r["floor_analytic_bound"], html),
                 floor_text(r["floor_twin_nominal_deg"], r["floor_twin_bound"], html), ratio_text(r, "ratio_nominal", html)]
        lines.append(f"| {r['point']} | {r['pattern']} | {r['detector']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m experiments.crosscheck RESULTS.json``: print the README's cross-check table."""
    from experiments.jsonio import table_main

    return table_main(argv, "python -m experiments.crosscheck RESULTS.json", readme_table)

if __name__ == "__main__":
    sys.exit(main())
