"""Jumps of the realised deviation between neighbouring grid levels, and whether they are physical
(``python -m experiments.floor_jumps``; docs/floors.md).

``brackets``: a committed floors report's rows re-read with the jump rule: each row's floor from
its own curve (nominal grid, AUC, realised medians) through the campaign's row code
(experiments.campaign.rows.row_floor, detectors.evaluation.in_jump), so the floors the current
code writes from those curves, beside the floor the file states. ``crosscheck``: the same for a
committed cross-check's two sides, with the ratios as brackets and the realised ratio's interval.
Nothing is simulated.

``scan``: the twin's own trial path (twin.trial.run_trials, the batched engine, the shipped
parameters) at nominal B magnitudes between two grid levels, bisected (geometric midpoints) in the
interval of the largest ratio of neighbouring medians until every neighbouring pair is within
``STOP_RATIO`` (1.5x) or the interval holding the jump is narrower than ``SHARP`` (1 % of the
magnitude: a threshold, not a slope). Trials: the campaign's generators and loads at a few
seeds, ``onsets`` per session; each trial's realised deviation is the reported J1 deviation
against its clean twin at 1 kHz over the corrupted part of a mean window (from the onset to
half a detector window after it: the onset is drawn in a window's middle third; a ramp reaches
its magnitude there), the peak (what the campaign's windows report, there on the log's rows).
Beside it, the share of those ticks at which the controller's law (PD + gravity, before the
clip) asks more than the DAC soft clip of J1 (``saturated``): a runaway at the clip saturates.
``clip_counts`` replaces the soft clip of J1 and J2 (the facts: 2,500 counts in the default
moderate mode, at most 5,000) in the twin's control path for that scan only; the static
equivalent of the clip (the clip's torque over the servo's stiffness, deg) is reported beside it.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from detectors.evaluation import FLOOR_LEVEL, grid_floor, in_jump, jumps, on_realised
from experiments.campaign.rows import row_floor
from experiments.campaign.sessions import session_commands
from experiments.crosscheck.record import CrosscheckReport
from experiments.records import Bound, CampaignReport, Floor
from twin.injection import Injection, nominal_magnitude, servo_joint_stiffness
from twin.params import TwinParams
from twin.rig import Rig
from twin.timebase import TICKS_PER_S, window_seconds
from twin.transmission import DAC_ESTOP, NM_PER_COUNT

#: Bisection stops when every pair of neighbouring medians is within this factor ...
STOP_RATIO = 1.5
#: ... or when the interval holding the largest ratio is narrower than this (relative) in magnitude.
SHARP = 0.01
#: The scan's default sessions: the campaign's generators and loads, a few test-like seeds.
GENERATORS = ("teleop", "sweep")
LOADS = ("unloaded", "500g")
SEEDS = (300, 301)


# ------------------------------------------------------------------ brackets from a committed report


@dataclass(frozen=True)
class RowBracket:
    """One row of a committed report re-read with the jump rule: its floor as the file states it
    (bound, realised deg) and as the current row code states it from the same curve."""

    point: str
    pattern: str
    stream: str
    detector: str
    stated_bound: str | None
    stated_deg: float | None
    floor: Floor


def brackets(report: CampaignReport) -> tuple[list[dict[str, Any]], list[RowBracket]]:
    """(jumps, rows): per (point, pattern) the grid intervals whose realised medians jump (the
    first evaluated row's medians: every detector of a point and pattern shares the windows of the
    observation stream), and every evaluated row whose sustained floor the jump rule makes a bracket."""
    seen: dict[tuple[str, str], dict[str, Any]] = {}
    out = []
    for r in report.rows:
        if not r.evaluated:
            continue
        grid = np.asarray(r.magnitudes_deg, float)
        realised = np.asarray(r.realised_deg_median, float)
        key = (r.point, r.pattern)
        if key not in seen:
            seen[key] = {"point": r.point, "pattern": r.pattern,
                         "jumps": [{"nominal_deg": [float(grid[i - 1]), float(grid[i])],
                                    "realised_deg": [float(realised[i - 1]), float(realised[i])],
                                    "ratio": float(realised[i] / realised[i - 1]) if realised[i - 1] > 0 else None}
                                   for i in jumps(realised, magnitudes=grid)]}
        axes = {"deg": realised, "mm": np.asarray(r.realised_mm_median, float),
                "mm_physical": np.asarray(r.physical_mm_median, float)}
        f = row_floor(grid_floor(grid, r.auc, FLOOR_LEVEL, "sustained"), grid, axes)
        if f.bracket:
            out.append(RowBracket(r.point, r.pattern, r.stream, r.detector,
                                  None if r.floor.bound is None else r.floor.bound.value, r.floor.deg, f))
    return [v for v in seen.values() if v["jumps"]], out


def brackets_text(report: CampaignReport) -> str:
    """The jumps and the bracketed rows of ``report`` as Markdown (docs/floors.md quotes it)."""
    found, rows = brackets(report)
    lines = ["| point | pattern | injected deg | realised median deg | ratio |", "|---|---|---|---|---|"]
    for j in found:
        for g in j["jumps"]:
            ratio = "-" if g["ratio"] is None else f"{g['ratio']:.3g}"
            lines.append(f"| {j['point']} | {j['pattern']} | {g['nominal_deg'][0]:.3g} -> {g['nominal_deg'][1]:.3g} | "
                         f"{g['realised_deg'][0]:.3g} -> {g['realised_deg'][1]:.3g} | {ratio} |")
    lines += ["", "| point | pattern | stream | detector | stated floor, deg | bracket, realised deg | bracket, injected deg "
              "| bracket, tip mm |", "|---|---|---|---|---|---|---|---|"]
    for b in rows:
        f = b.floor
        stated = "-" if b.stated_deg is None else ("" if b.stated_bound in (None, "=") else f"{b.stated_bound} ") + \
            f"{b.stated_deg:.3g}"
        lines.append(f"| {b.point} | {b.pattern} | {b.stream} | {b.detector} | {stated} | [{f.deg:.3g}, {f.upper_deg:.3g}] "
                     f"| [{f.nominal_deg:.3g}, {f.upper_nominal_deg:.3g}] | [{f.mm:.3g}, {f.upper_mm:.3g}] |")
    return "\n".join(lines)


def curve_floor(grid: Sequence[float], auc: Sequence[float], realised: Sequence[float]) -> Floor:
    """The sustained floor of one curve on the nominal grid and the realised axis (deg), a
    bracket inside a jump (the row code's rule, on the two axes a cross-check row keeps)."""
    g = np.asarray(grid, float)
    r = np.asarray(realised, float)
    f = in_jump(grid_floor(g, auc, FLOOR_LEVEL, "sustained"), g, r)
    upper = {} if f.upper is None else {"upper_nominal_deg": f.upper, "upper_deg": on_realised(f.upper, g, r)}
    return Floor(Bound(f.bound), f.value, on_realised(f.value, g, r), **upper)


def crosscheck_brackets(report: CrosscheckReport, stream: str = "observation") -> list[dict[str, Any]]:
    """Every row of a committed cross-check (``stream``) whose floors the jump rule makes a
    bracket, or that has a ratio: both floors re-derived from their curves (``curve_floor``), the
    ratio on both axes as a bracket where one is (experiments.crosscheck.compare.ratio_bracket),
    the ratio stated in the file, and the realised ratio's interval from the file's two floor
    intervals (experiments.crosscheck.compare.ratio_interval; those intervals were converted to
    the realised axis by interpolation, across a jump too, in files from before the brackets)."""
    from experiments.crosscheck.compare import ratio_bracket, ratio_interval

    out = []
    for r in report.rows:
        if r.stream != stream or not (r.analytic_curve.evaluated and r.twin_curve.evaluated):
            continue
        sides = {}
        for name, c in (("analytic", r.analytic_curve), ("twin", r.twin_curve)):
            sides[name] = curve_floor(c.magnitudes_deg or [], c.auc or [], c.realised_deg_median or [])
        lo, hi, kind = ratio_bracket(sides["twin"], sides["analytic"])
        lo_n, hi_n, kind_n = ratio_bracket(sides["twin"], sides["analytic"], "nominal_deg")
        if lo is None and lo_n is None:
            continue
        out.append({"point": r.point, "pattern": r.pattern, "detector": r.detector, "analytic": sides["analytic"],
                    "twin": sides["twin"], "ratio": [lo, hi], "ratio_kind": kind.value, "ratio_nominal": [lo_n, hi_n],
                    "ratio_nominal_kind": kind_n.value, "stated_ratio": r.ratio, "stated_ratio_nominal": r.ratio_nominal,
                    "ratio_ci": ratio_interval(r.ci_twin_deg, r.ci_analytic_deg)})
    return out


def crosscheck_text(report: CrosscheckReport) -> str:
    """``crosscheck_brackets`` as Markdown (docs/floors.md quotes it)."""
    def floor(f: Floor, axis: str) -> str:
        if f.bound is Bound.ABOVE:
            return "none"
        v = getattr(f, axis)
        return f"[{v:.3g}, {f.upper(axis):.3g}]" if f.bracket else ("&le; " if f.bound is Bound.AT_MOST else "") + f"{v:.3g}"

    def ratio(pair: list[float | None], kind: str) -> str:
        lo, hi = pair
        if lo is None:
            return "-"
        return f"[{lo:.3g}, {hi:.3g}]" if kind == "bracket" else ("" if kind == "=" else f"{kind} ") + f"{lo:.3g}"

    def num(x: float | None) -> str:
        return "-" if x is None else f"{x:.3g}"

    lines = ["| point | pattern | detector | analytic, realised deg | twin, realised deg | ratio (stated) | ratio's interval "
             "| analytic, injected deg | twin, injected deg | ratio injected (stated) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for x in crosscheck_brackets(report):
        ci = "-" if x["ratio_ci"] is None else f"{x['ratio_ci'][0]:.2g}-{x['ratio_ci'][1]:.2g}"
        lines.append(f"| {x['point']} | {x['pattern']} | {x['detector']} | {floor(x['analytic'], 'deg')} | "
                     f"{floor(x['twin'], 'deg')} | {ratio(x['ratio'], x['ratio_kind'])} ({num(x['stated_ratio'])}) | {ci} | "
                     f"{floor(x['analytic'], 'nominal_deg')} | {floor(x['twin'], 'nominal_deg')} | "
                     f"{ratio(x['ratio_nominal'], x['ratio_nominal_kind'])} ({num(x['stated_ratio_nominal'])}) |")
    return "\n".join(lines)


# ------------------------------------------------------------------ the runaway scan


@dataclass(frozen=True)
class ClipParams(TwinParams):
    """The twin's parameters with the soft clip of J1 and J2 replaced (``clip_counts``, DAC counts;
    None: the rig's own): the one change a scan at another clip makes."""

    clip_counts: float | None = None

    @property
    def rig_spec(self) -> Rig:
        rig = super().rig_spec
        if self.clip_counts is None:
            return rig
        clips = list(rig.clip_counts)
        clips[0] = clips[1] = float(self.clip_counts)
        return replace(rig, clip_counts=tuple(clips))


def clip_params(params: TwinParams | None, clip_counts: float | None) -> TwinParams | None:
    """``params`` (None: the shipped ones, TwinParams.default()) with J1's and J2's soft clip at
    ``clip_counts``; ``clip_counts`` None returns ``params`` as given. ValueError unless
    0 < clip_counts < the e-stop level."""
    if clip_counts is None:
        return params
    if not 0 < clip_counts < DAC_ESTOP:
        raise ValueError(f"clip_counts must lie in (0, {DAC_ESTOP}) DAC counts (the e-stop level), got {clip_counts}")
    base = params or TwinParams.default()
    return ClipParams(**{k: getattr(base, k) for k in base.__dataclass_fields__}, clip_counts=float(clip_counts))


def clip_deg(params: TwinParams, joint: int = 0) -> float:
    """The static deviation (deg) whose servo torque is the joint's soft clip: the injected B
    magnitude at which the servo, clipped, can no longer take the torque back even at rest."""
    clip = float(params.rig_spec.clip[joint] * NM_PER_COUNT[joint])
    return math.degrees(clip / servo_joint_stiffness(joint, params.gains))


@dataclass(frozen=True)
class ScanLevel:
    """One nominal magnitude of a scan: the realised peak deviation of its trials (deg; median and
    the 10th / 90th percentiles), the median share of corrupted ticks whose law exceeds the clip."""

    nominal_deg: float
    realised_deg_median: float
    realised_deg_p10: float
    realised_deg_p90: float
    saturated_median: float
    n: int


def scan_level(deg: float, pattern: str, params: TwinParams, sessions: list[tuple[str, str, int]], onsets: list[float],
               threads: int | None = None) -> ScanLevel:
    """One nominal B magnitude (deg of static deviation on J1) through the twin on ``sessions``
    (generator, load, seed) at each onset (s): realised peak deviations and saturation (the module's
    docstring)."""
    from twin.trial import run_trials

    span = window_seconds(params.log_rate_hz) / 2
    duration = max(onsets) + span + 0.5
    clip = float(params.rig_spec.clip[0])
    dev, sat = [], []
    by_load: dict[str, list[tuple[Any, Injection]]] = {}
    for gen, load, seed in sessions:
        cmds = session_commands(gen, duration, seed)
        for t in onsets:
            inj = Injection("B", pattern, 0, nominal_magnitude("B", 0, deg, params.gains), t,
                            end=t + span if pattern == "ramp" else None)
            by_load.setdefault(load, []).append((cmds, inj))
    for load, trials in by_load.items():
        results = run_trials([c for c, _ in trials], [i for _, i in trials], load=load, params=params, threads=threads)
        for res, (_c, inj) in zip(results, trials):
            tm = res.clean.time
            on = (tm >= inj.onset) & (tm <= inj.onset + span)
            dev.append(math.degrees(float(np.max(np.abs(res.attacked.jpos[on, 0] - res.clean.jpos[on, 0])))))
            law = res.attacked_run.tau_law
            if law is None:
                raise ValueError("scan: the run records no controller law (tau_law); a rig before the rigs cannot be scanned")
            ticks = np.rint(tm[on] * TICKS_PER_S).astype(np.int64)
            sat.append(float(np.mean(np.abs(law[ticks, 0]) / NM_PER_COUNT[0] >= clip)))
    d = np.asarray(dev)
    return ScanLevel(float(deg), float(np.median(d)), float(np.percentile(d, 10)), float(np.percentile(d, 90)),
                     float(np.median(sat)), len(d))


def scan(lo_deg: float, hi_deg: float, pattern: str = "step", clip_counts: float | None = None, max_levels: int = 8,
         sessions: list[tuple[str, str, int]] | None = None, onsets: list[float] | None = None,
         params: TwinParams | None = None, threads: int | None = None) -> dict[str, Any]:
    """Bisect [``lo_deg``, ``hi_deg``] (nominal B magnitudes on J1, deg) until neighbouring medians
    are within ``STOP_RATIO``, the jump's interval is narrower than ``SHARP``, or ``max_levels``
    magnitudes were added; returns the levels (sorted), why it stopped, and the clip's static
    equivalent. Deterministic (the twin and the generators are)."""
    if pattern not in ("step", "ramp"):
        raise ValueError(f"scan pattern {pattern!r}: expected 'step' or 'ramp' (noise has no single magnitude to bisect)")
    if not 0 < lo_deg < hi_deg:
        raise ValueError(f"scan: need 0 < lo_deg < hi_deg, got {lo_deg}, {hi_deg}")
    base = clip_params(params or TwinParams.default(), clip_counts) or TwinParams.default()
    sessions = sessions or [(g, ld, s) for g in GENERATORS for ld in LOADS for s in SEEDS]
    onsets = onsets or [2.0, 3.0]
    levels = {lo_deg: scan_level(lo_deg, pattern, base, sessions, onsets, threads),
              hi_deg: scan_level(hi_deg, pattern, base, sessions, onsets, threads)}
    reason = f"added {max_levels} magnitudes"
    for _ in range(max_levels):
        xs = sorted(levels)
        med = [levels[x].realised_deg_median for x in xs]
        ratios = [max(b, a) / max(min(a, b), 1e-12) for a, b in itertools.pairwise(med)]
        k = int(np.argmax(ratios))
        if ratios[k] <= STOP_RATIO:
            reason = f"every neighbouring pair within {STOP_RATIO}x"
            break
        if xs[k + 1] / xs[k] - 1 < SHARP:
            reason = (f"the jump ({ratios[k]:.3g}x) sits between {xs[k]:.5g} and {xs[k + 1]:.5g} deg injected, "
                      f"narrower than {SHARP:.0%}: a threshold")
            break
        mid = math.sqrt(xs[k] * xs[k + 1])
        levels[mid] = scan_level(mid, pattern, base, sessions, onsets, threads)
    xs = sorted(levels)
    clips = base.rig_spec.clip_counts
    return {"pattern": pattern, "joint": 0, "clip_counts": float(clips[0]) if clips[0] is not None else None,
            "clip_static_deg": clip_deg(base), "sessions": [list(s) for s in sessions], "onsets_s": onsets,
            "span_s": window_seconds(base.log_rate_hz) / 2, "stopped": reason,
            "levels": [levels[x].__dict__ for x in xs]}


def clean_saturation(seconds: float = 20.0, seeds: Sequence[int] = (100, 101), clip_counts: float | None = None,
                     threads: int | None = None) -> list[dict[str, Any]]:
    """How often CLEAN sessions reach the soft clip: per generator, load and seed, the share of
    ticks at which the controller's law asks more than the clip of J1 and of J2, the largest ask
    (counts) and when the e-stop level was first passed (s, None: never). A clip the clean motion
    reaches shapes the clean training data too, not only the attack."""
    from twin.trial import run_trials

    params = clip_params(TwinParams.default(), clip_counts) or TwinParams.default()
    clip = params.rig_spec.clip[:2]
    out = []
    for gen in GENERATORS:
        for load in LOADS:
            cmds = [session_commands(gen, seconds, s) for s in seeds]
            for seed, res in zip(seeds, run_trials(cmds, [None] * len(cmds), load=load, params=params, threads=threads)):
                law = np.abs(res.clean_run.tau_law[:, :2]) / NM_PER_COUNT[:2]
                out.append({"generator": gen, "load": load, "seed": seed, "at_clip": (law >= clip).mean(axis=0).tolist(),
                            "max_counts": law.max(axis=0).tolist(), "estop_s": res.clean_run.estop_s})
    return out


def scan_text(doc: dict[str, Any]) -> str:
    """A scan (``scan``'s JSON, as committed) as Markdown: per injected magnitude the realised
    deviation (median, 10th-90th percentile) and the share of saturated ticks."""
    lines = [f"B {doc['pattern']} on J1, soft clip {doc['clip_counts']:g} counts (static equivalent "
             f"{doc['clip_static_deg']:.3g} deg); {len(doc['sessions'])} sessions x {len(doc['onsets_s'])} onsets; "
             f"stopped: {doc['stopped']}", "",
             "| injected deg | realised deg, median | p10-p90 | saturated |", "|---|---|---|---|"]
    for lv in doc["levels"]:
        lines.append(f"| {lv['nominal_deg']:.4g} | {lv['realised_deg_median']:.3g} | {lv['realised_deg_p10']:.3g}-"
                     f"{lv['realised_deg_p90']:.3g} | {lv['saturated_median']:.0%} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m experiments.floor_jumps brackets REPORT.json`` or ``... scan LO HI [--pattern]
    [--clip COUNTS] [--json OUT]``."""
    ap = argparse.ArgumentParser(prog="python -m experiments.floor_jumps", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("brackets", help="a floors report's jumps and the floors they make brackets (Markdown)")
    b.add_argument("report")
    x = sub.add_parser("crosscheck", help="a cross-check report's floors and ratios re-read with the jump rule (Markdown)")
    x.add_argument("report")
    t = sub.add_parser("table", help="a committed scan as Markdown")
    t.add_argument("scan_json")
    c = sub.add_parser("clean", help="how often clean sessions reach the soft clip (J1, J2)")
    c.add_argument("--seconds", type=float, default=20.0)
    c.add_argument("--clip", type=float, default=None)
    c.add_argument("--threads", type=int, default=None)
    s = sub.add_parser("scan", help="bisect a jump of B's realised deviation through the twin")
    s.add_argument("lo_deg", type=float)
    s.add_argument("hi_deg", type=float)
    s.add_argument("--pattern", default="step", choices=("step", "ramp"))
    s.add_argument("--clip", type=float, default=None, help="soft clip of J1 and J2, DAC counts (default: the rig's)")
    s.add_argument("--max-levels", type=int, default=8)
    s.add_argument("--threads", type=int, default=None)
    s.add_argument("--json", default=None, help="write the scan here")
    args = ap.parse_args(argv)
    if args.cmd == "brackets":
        from experiments.reports import load_report

        rep = load_report(args.report)
        if not isinstance(rep.record, CampaignReport):
            raise SystemExit(f"{args.report}: not a floors report of the typed layout")
        print(brackets_text(rep.record))
        return 0
    if args.cmd == "crosscheck":
        print(crosscheck_text(CrosscheckReport.load(args.report)))
        return 0
    if args.cmd == "clean":
        for x in clean_saturation(args.seconds, clip_counts=args.clip, threads=args.threads):
            estop = "never passed" if x["estop_s"] is None else f"first passed at {x['estop_s']:.3g} s"
            print(f"{x['generator']} {x['load']} seed {x['seed']}: at the clip J1 {x['at_clip'][0]:.1%}, J2 "
                  f"{x['at_clip'][1]:.1%}; largest ask {x['max_counts'][0]:,.0f} / {x['max_counts'][1]:,.0f} counts; "
                  f"e-stop level {estop}")
        return 0
    if args.cmd == "table":
        from experiments.jsonio import read_json

        print(scan_text(read_json(args.scan_json)))
        return 0
    out = scan(args.lo_deg, args.hi_deg, args.pattern, args.clip, args.max_levels, threads=args.threads)
    out = {"command": " ".join(["python -m experiments.floor_jumps", *sys.argv[1:]] if argv is None else
                               ["python -m experiments.floor_jumps", *argv]), **out}
    text = json.dumps(out, indent=1)
    if args.json:
        from twin.atomic import write_text

        write_text(args.json, text + "\n")
    for lv in out["levels"]:
        print(f"{lv['nominal_deg']:.5g} deg injected: realised median {lv['realised_deg_median']:.3g} deg "
              f"(p10 {lv['realised_deg_p10']:.3g}, p90 {lv['realised_deg_p90']:.3g}), saturated {lv['saturated_median']:.0%}")
    print(f"clip {out['clip_counts']} counts = {out['clip_static_deg']:.4g} deg static; stopped: {out['stopped']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["ClipParams", "RowBracket", "ScanLevel", "brackets", "brackets_text", "clean_saturation", "clip_deg",
           "clip_params", "crosscheck_brackets", "crosscheck_text", "curve_floor", "main", "scan", "scan_level", "scan_text"]
