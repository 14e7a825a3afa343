"""The result tables of the README and docs/, generated from the committed JSON.

A generated table sits between two HTML comments (invisible when the Markdown is rendered)::

    <!-- generated: python -m experiments.doctables floors results/floors_full.json -->
    | point | pattern | ... |
    <!-- /generated -->

The opening comment is the command that prints the block's text: ``TABLES[name]`` applied to the
result files it names (paths relative to the repository root). ``python -m experiments.doctables
--write`` rewrites every block of README.md and docs/*.md from its files; ``--check`` (the
default) lists the stale ones and exits 1; ``NAME FILE...`` prints one table. tests/test_results_tables.py
holds the committed text equal to what the command prints, so a rerun that moves a number moves
its table or fails the tests.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.jsonio import read_json
from twin.timebase import MS_PER_S, frame_rate

ROOT = Path(__file__).resolve().parents[1]
#: The documents whose generated blocks ``--write`` and ``--check`` cover.
DOCUMENTS: tuple[str, ...] = ("README.md", "docs/*.md")

_OPEN = re.compile(r"^<!-- generated: python -m experiments\.doctables (?P<args>[^>]*?) -->\n", re.M)
_CLOSE = "<!-- /generated -->"


def _floors(path: Path, stream: str = "observation") -> str:
    from experiments.campaign.tables import readme_table
    from experiments.reports import load_report

    return readme_table(load_report(path).doc, stream)


def _controls(path: Path) -> str:
    """A campaign's negative controls, pooled over its cells, each with its verdict (the report's
    per-cell table is in its Markdown report)."""
    from experiments.campaign.tables import CONTROL_HEADER, control_rows
    from experiments.reports import load_report

    pooled, _ = control_rows(load_report(path).campaign.results.controls)
    if not pooled:
        raise ValueError(f"{path}: its controls have no verdicts (written before issue 23); rerun the campaign")
    return markdown(list(CONTROL_HEADER), pooled)


def _budgets(path: Path, stream: str = "observation") -> str:
    """A campaign's alarm budgets on one stream: thresholds, measured rates and both intervals."""
    from experiments.campaign.tables import budget_rows
    from experiments.reports import load_report

    budgets = load_report(path).campaign.results.alarm_budgets
    header, rows = budget_rows({k: v for k, v in budgets.items() if k.startswith(stream + "/")})
    return markdown(header, rows)


def _crosscheck(path: Path) -> str:
    from experiments.crosscheck import readme_table
    from experiments.reports import load_report

    return readme_table(load_report(path).doc)


def _sim2real(path: Path) -> str:
    from experiments.sim2real import table

    return "```\n" + table(read_json(path)) + "\n```"


def _g(x: float) -> str:
    return f"{x:.3g}"


def _motion_unit(statistic: str) -> str:
    """A motion statistic's unit as a table column gives it (twin.commands.MOTION_UNITS, shortened)."""
    from twin.commands import MOTION_UNITS

    key = next(k for k in sorted(MOTION_UNITS, key=len, reverse=True) if statistic.startswith(k))
    unit = MOTION_UNITS[key].split(" (")[0].replace("^2", "²").replace("^3", "³")
    return {"1": "", "share of all velocity power": "share"}.get(unit, unit)


def _motion(path: Path) -> str:
    """docs/motion.md's comparison: the real run's fit and check halves against the generators."""
    head = ["statistic", "unit", "real, fit half", "real, check half", "`teleop` (new)", "new / fit", "new / check",
            "within ±25 % of check", "`teleop-fold` (old)"]
    rows = [[r["statistic"], _motion_unit(r["statistic"]), _g(r["real_fit"]), _g(r["real_check"]),
             _g(r["teleop"]), f"{r['ratio_fit']:.2f}", f"{r['ratio_check']:.2f}",
             "yes" if r["within_25pct_of_check"] else "**no**", _g(r["teleop_fold"])]
            for r in read_json(path)["table"]]
    return markdown(head, rows)


def _efficiency(path: Path) -> str:
    """docs/benchmarks.md's stage table: each simulation stage's ticks, wall time and efficiency
    against the raw ``mj_step`` rate measured in the same run (a campaign report's timings)."""
    from experiments.reports import load_report
    from twin.timebase import TICKS_PER_S

    doc = load_report(path).doc
    eff = doc["timings"]["efficiency"]
    sessions = sum(doc["session_counts"].values())
    lanes = _lanes(doc)
    names = {"sessions": f"sessions ({sessions})", "clean_hours": "clean hours ({h:.1f} h of ticks" + f"{lanes})"}
    probed = any("efficiency_range" in e for e in eff.values())  # a run that probed each stage's two ends
    rows = []
    for stage, e in eff.items():
        label = names.get(stage, stage).format(h=e["ticks"] / TICKS_PER_S / 3600)
        row = [label, f"{e['ticks']:,}", f"{e['wall_s']:.1f}", f"{e['limit_s']:.1f}", f"{e['efficiency']:.2f}"]
        if probed:
            lo, hi = e.get("efficiency_range") or (None, None)
            row += ["-" if lo is None else " / ".join(f"{r:,.0f}" for r in e["mj_step_probes"]),
                    "-" if lo is None else f"{lo:.2f}-{hi:.2f}"]
        rows.append(row)
    parallel = {e["parallel"] for e in eff.values()}
    cores = f"{parallel.pop()} cores" if len(parallel) == 1 else "its jobs' cores"
    head = ["stage", "ticks", "wall s", f"physics limit s ({cores})", "efficiency"]
    return markdown(head + (["mj_step/s before / after", "efficiency at each"] if probed else []), rows)


def _lanes(doc: dict[str, Any]) -> str:
    """', N + M lanes' (calibration + measurement) of a report's clean hours, as today's lane_plan
    lays them out (reports since the splits' lanes were disjoint, issue 23)."""
    from experiments.campaign import CampaignConfig
    from experiments.campaign.hours import lane_plan

    _, per_split = lane_plan(CampaignConfig.from_dict(doc["config"]))
    return ", " + " + ".join(str(n) for n in per_split.values()) + " lanes"


def _bench_io(path: Path) -> str:
    """docs/benchmarks.md's log-reading table (``raven2-twin bench-io``)."""
    r = read_json(path)["results"]
    names = {"read_log": "`read_log` (validated, SI)",
             "read_log_cached_build": "`read_log_cached`, first read (builds the cache)",
             "read_log_cached_hit": "`read_log_cached`, second read",
             "pandas_read_csv_c": "`pandas.read_csv`, C engine (no validation, no conversion)",
             "pandas_read_csv_pyarrow": "`pandas.read_csv`, pyarrow engine (no validation, no conversion)"}
    return markdown(["reader", "s", "MB/s"], [[names.get(k, k), f"{v['seconds']:.2g}", f"{v['mb_per_s']:,.0f}"]
                                             for k, v in r.items()])


def _sequential(path: Path) -> str:
    """docs/sequential.md: a sequential report's CUSUM budgets per window detector, with both
    intervals and the spread over random re-splits of its clean streams."""

    doc = read_json(path)
    rows = []
    for name, entry in doc["sequential_budgets"].items():
        spread = {x["budget_per_h"]: x["rate_per_h"] for x in entry.get("threshold_spread", [])}
        for b in entry["budgets"]:
            ci = "-" if b.get("rate_ci") is None else f"[{b['rate_ci'][0]:.3g}, {b['rate_ci'][1]:.3g}]"
            cl = "-" if b.get("cluster_ci") is None else f"[{b['cluster_ci'][0]:.3g}, {b['cluster_ci'][1]:.3g}]"
            q = spread.get(b["budget_per_h"])
            sp = "-" if q is None else f"{q['q50']:.3g} [{q['q05']:.3g}, {q['q95']:.3g}]"
            rate = "?" if b.get("rate_per_h") is None else f"{b['rate_per_h']:.3g}"
            rows.append([_monitor_label(name), f"{b['budget_per_h']:g}",
                         str(b["calibration_decisions"]), str(b["clean_decisions"]), rate, ci, cl, sp,
                         "yes" if b["estimable"] else "no"])
    return markdown(["detector", "budget/h", "calibration decisions", "measurement decisions", "rate/h", "95 % CI",
                     "cluster 95 % CI", "re-splits: median [5 %, 95 %]", "estimable"], rows)


def _monitor_label(name: str) -> str:
    """A sequential report's monitor name as the tables show it: the detector, and ``every row`` for a
    full-rate one (``full_rate[...]``; a window detector's CUSUM is named by its detector alone)."""
    from detectors.sequential import base_name  # here: it imports scipy.stats, which no other table needs

    return f"{base_name(name)}, every row" if name.startswith("full_rate[") else base_name(name)


def _sequential_real_motion(path: Path) -> str:
    """docs/sequential.md: a sequential report's full-rate jerk thresholds against the real
    teleoperated run (its ``real_motion``): per detector and budget the threshold, the run's
    decisions above it of all, and that rate per hour with its Clopper-Pearson interval."""
    doc = read_json(path)
    rows = []
    for r in doc.get("real_motion", []):
        if r["threshold"] is None:
            continue
        ci = "-" if r["rate_ci"] is None else f"[{r['rate_ci'][0]:.3g}, {r['rate_ci'][1]:.3g}]"
        rows.append([_monitor_label(r["detector"]), f"{r['budget_per_h']:g}", f"{r['threshold']:.3g}",
                     f"{r['real_alarms']} of {r['real_decisions']} ({r['real_seconds']:.0f} s)",
                     f"{r['rate_per_h']:.3g}", ci])
    return markdown(["detector", "budget/h", "threshold (x the real run's largest)", "real-run decisions above it",
                     "rate/h on the real run", "95 % CI"], rows)


def _sequential_answer(path: Path, budget: float = 1.0) -> str:
    """README: per attack point and pattern of a sequential report, at ``budget`` alarms per hour,
    among the monitors whose measured rate holds it (``holds``), the one that catches the most
    trials before the tip moves 1 mm (ties: the shorter median
    delay) with its measured false-alarm rate and cluster interval there, its fraction, median
    delay (ms), tip displacement at detection and the time the tip takes to move 1 mm; on the
    ramp rows the adaptive attacker's undetected displacement against the monitor it does worst
    against (censored: no alarm within the run, a lower bound) with the analytic bound where one
    is derived (experiments.sequential.evaluate.undetected_bound)."""

    doc = read_json(path)
    frame_ms = MS_PER_S / frame_rate(float(doc["row_rate_hz"]))
    goal = [g for g in doc["goal"] if g["budget_per_h"] == budget]
    rows_by = {}
    for r in doc["rows"]:
        if r["budget_per_h"] == budget:
            rows_by.setdefault((r["point"], r["pattern"], r["detector"]), []).append(r)

    def median(xs: list[float]) -> float | None:
        return float(np.median(xs)) if xs else None

    def holds(detector: str) -> bool:
        """Whether the monitor's measured rate is compatible with the budget: the lower end of its
        cluster interval (Clopper-Pearson where it has none) at or below the budget."""
        b = next(x for x in doc["sequential_budgets"][detector]["budgets"] if x["budget_per_h"] == budget)
        ci = b.get("cluster_ci") or b.get("rate_ci")
        return ci is not None and ci[0] <= budget

    def rate_text(detector: str) -> str:
        """The monitor's measured false-alarm rate at the budget and its cluster interval."""
        b = next(x for x in doc["sequential_budgets"][detector]["budgets"] if x["budget_per_h"] == budget)
        ci = b.get("cluster_ci")
        return f"{b['rate_per_h']:.2g}/h" + ("" if ci is None else f" [{ci[0]:.2g}, {ci[1]:.2g}]")

    def delay(p: str, q: str, d: str) -> float | None:
        return median([r["delay_frames"]["median"] for r in rows_by.get((p, q, d), []) if r["n_crossing_1mm"] > 0
                       and r["delay_frames"]["median"] is not None])

    out = []
    for p, q in dict.fromkeys((g["point"], g["pattern"]) for g in goal):
        cands = [g for g in goal if (g["point"], g["pattern"]) == (p, q) and g["estimable"] and holds(g["detector"])]
        if not cands:
            continue
        moving = [g for g in cands if g["moves_1mm"]]
        if moving:
            best = max(moving, key=lambda g: (g["caught_before_1mm_fraction"] or 0.0,
                                              -(delay(p, q, g["detector"]) or np.inf)))
            frac = best["caught_before_1mm_fraction"]
            caught = f"{frac:.2f} of {best['trials_crossing_1mm']}" if frac is not None else "-"
            rs = [r for r in rows_by.get((p, q, best["detector"]), []) if r["n_crossing_1mm"] > 0]
            dl = delay(p, q, best["detector"])
            tip = median([r["tip_mm_at_detection"]["median"] for r in rs if r["tip_mm_at_detection"]["median"] is not None])
            t1 = median([r["t_1mm_s"] for r in rs if r["t_1mm_s"] is not None])
            t1_text = "-" if t1 is None else f"{MS_PER_S * t1:.0f}"
            if not frac:  # no monitor catches any trial before 1 mm: no best one to name
                cells = ["none", caught, "-", "-", t1_text]
            else:
                cells = [f"{_monitor_label(best['detector'])} ({rate_text(best['detector'])})", caught,
                         "-" if dl is None else f"{dl * frame_ms:.0f}", "-" if tip is None else f"{tip:.3g}", t1_text]
        else:
            cells = ["-", "never moves 1 mm", "-", "-", "-"]
        adapt = "-"
        if q == "ramp":
            ads = [a for a in doc["adaptive"] if a["point"] == p and a["budget_per_h"] == budget and a["estimable"]
                   and a["undetected_tip_mm"] is not None and holds(a["detector"])]
            if ads:
                a = min(ads, key=lambda a: a["undetected_tip_mm"])
                bound = "" if a.get("bound_tip_mm") is None else f" (bound {a['bound_tip_mm']:.3g})"
                cens = ", censored" if a["censored"] else ""
                adapt = f"{a['undetected_tip_mm']:.3g}{bound} ({_monitor_label(a['detector'])}{cens})"
        out.append([p, q, *cells, adapt])
    return markdown(["point", "pattern", f"best monitor at {budget:g}/h", "caught before 1 mm", "median delay ms",
                     "tip mm at detection", "tip reaches 1 mm after ms", "adaptive ramp: undetected tip mm (monitor)"], out)


def _jump_brackets(path: Path) -> str:
    """docs/floors.md: a floors report's jumps of the realised deviation and the floors inside them."""
    from experiments.floor_jumps import brackets_text
    from experiments.reports import load_report

    return brackets_text(load_report(path).record)


#: The published signatures' row labels in the docs' signature tables (calibration.targets names).
_SIGNATURE_LABELS = {"lead_frames": "lead (frames)", "lead_residual_reduction": "lead-alignment SD reduction",
                     "rise90_frames": "ARX rise to 90 % (frames)", "dc_gain": "ARX DC gain",
                     "torque_motion_r2": "torque-to-motion R^2", "displacement_sd": "per-frame displacement SD (deg)",
                     "torque_motion_residual_sd": "torque-to-motion residual SD (deg)"}


def _signature_value(signature: str, value: float, mean: bool = False) -> str:
    """One signature value in its table unit: frames as counted (a mean to 0.1 frame), the two
    absolute SDs from rad to deg, the rest dimensionless to 3 decimals."""
    import math

    if signature.endswith("_frames"):
        return f"{value:.1f}" if mean else f"{value:g}"
    return f"{math.degrees(value) if signature.endswith('_sd') else value:.3f}"


def _signature_table(rows: list[dict[str, Any]], cell: Callable[[dict[str, Any]], str]) -> str:
    """A signature table: one row per published signature, J1-J3 columns of ``cell(row)`` (bold where
    the row's ``within`` is false), then the tolerance in the signature's table unit."""
    by_name: dict[str, dict[int, dict[str, Any]]] = {}
    for r in rows:
        by_name.setdefault(r["signature"], {})[r["joint"]] = r
    body = []
    for name, joints in by_name.items():
        cells = ["" if j not in joints else (cell(joints[j]) if joints[j]["within"] else f"**{cell(joints[j])}**")
                 for j in (1, 2, 3)]
        tol = next(iter(joints.values()))["tolerance"]
        body.append([_SIGNATURE_LABELS.get(name, name), *cells,
                     f"{tol:g}" if name.endswith("_frames") else _signature_value(name, tol)])
    return markdown(["signature", "J1", "J2", "J3", "tolerance"], body)


def _defaults(path: Path) -> str:
    """experiments.defaults_check: target / mean of the seeds per signature (frames, deg or
    dimensionless), bold where the mean is outside tolerance."""
    def cell(r: dict[str, Any]) -> str:
        mean = "-" if r["mean"] is None else _signature_value(r["signature"], r["mean"], mean=True)
        return f"{_signature_value(r['signature'], r['target'])} / {mean}"

    return _signature_table(read_json(path)["table"], cell)


def _signatures_held_out(path: Path) -> str:
    """A calibration's signatures (``raven2-twin calibrate``'s JSON): target / fit set / held-out
    mean +- SD (frames, deg or dimensionless), bold where the held-out mean is outside tolerance."""
    doc = read_json(path)
    held = {(r["signature"], r["joint"]): r for r in doc["held_out_table"]}

    def cell(r: dict[str, Any]) -> str:
        h, name = held[r["signature"], r["joint"]], r["signature"]
        sd = lambda v: f"{v:.2f}" if name.endswith("_frames") else _signature_value(name, v)  # noqa: E731
        twin = "-" if r["twin"] is None else _signature_value(name, r["twin"])
        return f"{_signature_value(name, r['target'])} / {twin} / {sd(h['mean'])} +- {sd(h['sd'])}"

    rows = [{**r, "within": held[r["signature"], r["joint"]]["within"]} for r in doc["table"]]
    return _signature_table(rows, cell)


def _rate_profile(path: Path) -> str:
    """``calibrate --profile-rate``: the misfit (cost, dimensionless) and the signatures within
    tolerance at every row rate of the profile (rows/s), the marked rates named."""
    doc = read_json(path)
    marks = {v: k for k, v in doc.get("marks", {}).items()}
    n = doc["profile"][0]["of"]
    rows = [[f"{p['rate_hz']:g}" + (f" (the {marks[p['rate_hz']]})" if p["rate_hz"] in marks else ""),
             f"{p['cost']:,.1f}", str(p["within"])] for p in doc["profile"]]
    return markdown(["rows/s", "cost (sum of squared misses in tolerances)", f"signatures within tolerance (of {n})"],
                    rows)


def _sessions(path: Path) -> str:
    """``raven2-twin session --load all``: each load's e1 drift (deg) from the first hour's mean to
    the last's, scaled to the whole session, against the published 500 g drift and load ratio."""
    from calibration.creep import PUBLISHED_DRIFT_DEG_PER_S, PUBLISHED_LOAD_RATIO

    runs = {r["config"]["load"]: r for r in read_json(path)}
    order = [k for k in ("500g", "unloaded", "idle") if k in runs] + [k for k in runs if k not in ("500g", "unloaded", "idle")]
    hours = {k: r["config"]["hours"] for k, r in runs.items()}
    per = {k: r["e1_drift_deg"] * hours[k] / (hours[k] - 1) for k, r in runs.items()}
    h = hours[order[0]]
    rows = []
    for k in order:
        published = ""
        if k == "500g":
            published = f"{PUBLISHED_DRIFT_DEG_PER_S * h * 3600:.3f} deg"
        elif k == "idle" and "500g" in per:
            lo, hi = PUBLISHED_LOAD_RATIO
            published = f"500 g is {lo:g}-{hi:g}x idle; the twin: {per['500g'] / per['idle']:.1f}x"
        rows.append([k.replace("g", " g") if k.endswith("0g") else k, f"{runs[k]['e1_drift_deg']:.3f} deg",
                     f"{per[k]:.3f} deg", published])
    return markdown(["load", f"e1 (encoder - reported J1) drift, hour 0 to hour {h - 1} means",
                     f"per {_words(h)} hours (x {h}/{h - 1})", "published"], rows)


def _words(n: int) -> str:
    """A small count as the docs write it (one to twelve in words)."""
    names = ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten", "eleven", "twelve")
    return names[n] if 0 <= n < len(names) else str(n)


def _sensor_check(path: Path) -> str:
    """calibration.sensorfit: the check rows' statistics per motor, robot / exact sensor / fitted
    sensor (counts, deg/s or 0-1, as each statistic's label says)."""
    doc = read_json(path)
    labels = {"coupling_sd": "jpos - twin coupling of mpos, SD after the median (counts)",
              "coupling_maxdev": "the same, largest deviation (counts)",
              "coupling_sd_linear": "the same after a linear fit on mpos (counts)",
              "step_frac_mean": "1 ms mpos steps: mean distance from whole counts",
              "step_min": "smallest non-zero 1 ms step (counts)",
              "comb_r": "coherence of the filter's 500 Hz comb (0-1)",
              "mvel_vs_diff_sd": "mvel - 1 ms difference of logged mpos, SD (deg/s)",
              "jvel_vs_coupled_sd": "jvel - twin coupling of mvel, SD (deg/s)"}
    stats = doc["statistics"]["check"]
    fitted = next(k for k in stats if k not in ("real", "exact"))
    rows = [[labels.get(name, name), *(" / ".join(f"{stats[s][name][m]:.3g}" for s in ("real", "exact", fitted))
                                       for m in range(3))]
            for name in stats["real"]]
    return markdown(["statistic", "shoulder real / exact / fitted", "elbow", "insertion"], rows)


def _sensor_consistency(path: Path) -> str:
    """experiments.sensor_consistency: the consistency detector's clean scores (normalised, 1 = its
    clean scale) for each pair of sensors it was trained and scored on."""
    doc = read_json(path)
    name = lambda s: "fitted" if s == doc["rig"] else s  # noqa: E731
    rows = []
    for key, q in doc["scores"].items():
        trained, scored = key.removeprefix("trained_").split("_scored_")
        cells = [f"{q[k]:.1f}" if q[k] >= 10 else f"{q[k]:.2f}" for k in ("p50", "p99", "max")]
        rows.append([name(trained), name(scored), *cells])
    return markdown(["trained on", "scored on", "p50", "p99", "max"], rows)


def _motion_halves(path: Path) -> str:
    """docs/motion.md's table 2: the real run's statistics on its contiguous halves (units as in
    table 1, twin.commands.MOTION_UNITS)."""
    doc = read_json(path)["real_contiguous"]
    ends = [s for half in doc.values() for s in half["spans_s"]]
    half_s = (max(e for _, e in ends) - min(b for b, _ in ends)) / 2
    stats = [k for k in doc["fit"] if k not in ("seconds", "spans_s")]
    return markdown(["statistic", f"real, first {half_s:.3g} s", f"real, second {half_s:.3g} s"],
                    [[k, _g(doc["fit"][k]), _g(doc["check"][k])] for k in stats])


_MOTORS = ("0 shoulder", "1 elbow", "2 insertion")


def _plant_name(doc: dict[str, Any]) -> str:
    """A realcheck's plant as the docs name it: 'facts', or the version in its params file's name."""
    m = re.search(r"_(v\d+)_", doc["params"])
    return m.group(1) if m else doc["params"]


def _parts(fmt: Callable[[float], str], part: dict[str, Any], key: str) -> str:
    """'fit / held-out' of one key of a realcheck's per-part results."""
    return " / ".join(fmt(part[p][key]) for p in ("fit", "held_out"))


def _r2(x: float) -> str:
    return f"{x:.3f}" if abs(x) < 10 else f"{x:.1f}"


def _skill(x: float) -> str:
    return f"{x:.3f}" if abs(x) < 10 else f"{x:.0f}"


def _range(lo_hi: list[float]) -> str:
    lo, hi = lo_hi
    return f"{_skill(lo)} to {_skill(hi)}" if lo < 0 or hi < 0 else f"{_skill(lo)}-{_skill(hi)}"


def _gravity(path: Path) -> str:
    """realcheck's servo.gravity_in_tracking_error: the tracking error's fit on G / KP per part
    (coefficient dimensionless, lag s, R^2, SD in motor deg)."""
    g = read_json(path)["servo"]["gravity_in_tracking_error"]
    rows = [[name, f"{g[p]['gravity_coefficient']:.2f}", f"{g[p]['lag_s']:.3f}",
             f"{g[p]['r2_without_gravity']:.3f} -> {g[p]['r2_with_gravity']:.3f}",
             f"{g[p]['gravity_over_kp_sd_motor_deg']:.1f}"] for p, name in (("fit", "fit"), ("held_out", "later"))]
    return markdown(["part", "coefficient of G / KP (1: uncompensated, 0: compensated)", "lag term, s",
                     "R^2 without -> with the gravity term", "SD of G / KP, motor deg"], rows)


def _realcheck_skill(before: Path, after: Path) -> str:
    """Two realchecks' 100 ms velocity prediction per motor, fit / held-out part: R^2 and skill over
    persistence (dimensionless) of each plant, the second's leave-one-segment-out range, persistence's
    R^2 and the second's skill with the tool motors unpowered."""
    a, b = read_json(before), read_json(after)
    na, nb = _plant_name(a), _plant_name(b)
    rows = []
    for k, motor in enumerate(_MOTORS):
        ma, mb = a["dac"]["motors"][str(k)], b["dac"]["motors"][str(k)]
        rows.append([motor, _parts(_r2, ma, "velocity_r2_h100"), _parts(_skill, ma, "skill_h100"),
                     _parts(_r2, mb, "velocity_r2_h100"), f"**{_parts(_skill, mb, 'skill_h100')}**",
                     " / ".join(_range(mb[p]["skill_h100_leave_one_segment_out"]) for p in ("fit", "held_out")),
                     _parts(_r2, mb, "persistence_r2_h100"), _parts(_skill, mb, "skill_h100_without_tool_pd")])
    return markdown(["motor", f"{na} plant: R^2", f"{na}: skill", f"**{nb} plant: R^2**", f"**{nb}: skill**",
                     f"{nb} skill, any one segment left out", "persistence R^2", f"{nb} skill, tool motors unpowered"],
                    rows)


def _realcheck_servo(before: Path, after: Path) -> str:
    """Two realchecks' servo on motor 0 per part: leads (ms), tracking SDs (motor deg), R^2 of the
    tracking error and of the best pure delay, and the skill over that delay (bold: the second plant)."""
    rows = []
    for path, bold in ((before, False), (after, True)):
        doc = read_json(path)
        for p, name in (("fit", "fit"), ("held_out", "later")):
            s = doc["servo"][p]
            skill = f"{s['skill_over_pure_delay']:.3f}"
            rows.append([_plant_name(doc), name, f"{s['robot']['lead_ms']:.0f} / {s['twin']['lead_ms']:.0f}",
                         f"{s['robot']['tracking_sd_motor_deg']:.1f} / {s['twin']['tracking_sd_motor_deg']:.1f}",
                         f"{s['tracking_error_r2']:.3f}", f"{s['pure_delay_r2']:.4f}", f"**{skill}**" if bold else skill])
    return markdown(["plant", "part", "lead ms robot / twin", "tracking SD deg robot / twin", "tracking-error R^2",
                     "pure-delay R^2", "skill over pure delay"], rows)


def _realcheck_servo_v5(facts: Path, shipped: Path) -> str:
    """docs/calibration.md's servo table: motor 0's lead (ms), alignment SD reduction, tracking SD
    (motor deg) robot / twin and tracking-error R^2, for the facts' plant and the shipped one."""
    rows = []
    for path, name in ((facts, "facts"), (shipped, "shipped")):
        doc = read_json(path)
        for p, part in (("fit", "fit part"), ("held_out", "later part")):
            s = doc["servo"][p]
            pair = lambda key, fmt, s=s: f"{format(s['robot'][key], fmt)} / {format(s['twin'][key], fmt)}"  # noqa: E731
            rows.append([f"{name}, {part}", pair("lead_ms", ".0f"), pair("alignment_sd_reduction", ".3f"),
                         pair("tracking_sd_motor_deg", ".1f"), f"{s['tracking_error_r2']:.3f}"])
    return markdown(["servo, motor 0", "lead ms, robot / twin", "SD reduction, robot / twin",
                     "tracking SD (motor deg), robot / twin", "tracking-error R^2"], rows)


def _realcheck_dac_v5(facts: Path, shipped: Path) -> str:
    """docs/calibration.md's DAC table: per motor, fit / held-out part, the 100 ms velocity R^2 and
    the open-loop velocity correlation (dimensionless) of the facts' plant and the shipped one, and
    the Li model's correlation."""
    f, s = read_json(facts)["dac"]["motors"], read_json(shipped)["dac"]["motors"]
    rows = [[motor, _parts(_r2, f[str(k)], "velocity_r2_h100"), _parts(_r2, s[str(k)], "velocity_r2_h100"),
             _parts(_r2, f[str(k)], "velocity_corr_open"), _parts(_r2, s[str(k)], "velocity_corr_open"),
             _parts(_r2, s[str(k)], "li_velocity_corr")] for k, motor in enumerate(_MOTORS)]
    return markdown(["motor", "100 ms R^2, facts", "100 ms R^2, shipped", "open-loop corr, facts",
                     "open-loop corr, shipped", "Li model's corr"], rows)


def _bench(path: Path) -> str:
    """docs/benchmarks.md's throughput table (``raven2-twin bench``): rates in steps or ticks per s,
    efficiencies and ratios dimensionless, the rounds' ranges beside their medians, start-up in s."""
    d = read_json(path)
    rounds = d.get("rounds", [])

    def spread(key: str, fmt: str, unit: str = "", *more: str) -> str:
        vals = [r[key] for r in rounds if r.get(key) is not None]
        notes = ([f"rounds {min(vals):{fmt}}-{max(vals):{fmt}}{unit}"] if len(vals) > 1 else []) + list(more)
        return f" ({'; '.join(notes)})" if notes else ""

    cpu = [f"CPU {d['autonomous_over_batched_cpu']:.2f}x"] if "autonomous_over_batched_cpu" in d else []
    ratio = f"{d['batched_over_autonomous']:.2f}x" + spread("batched_over_autonomous", ".2f", "x", *cpu)
    eff = d["efficiency"]
    rows = [
        ["`mj_step_per_s` (raw single-thread `mj_step` of the model, stepped in C, same run)", f"{d['mj_step_per_s']:,.0f}"],
        ["`mj_step_per_cpu_s` (the same, per CPU second of the process)", f"{d['mj_step_per_cpu_s']:,.0f}"],
        ["`substeps` (physics steps per 1 kHz tick)", str(d["substeps"])],
        ["`threads`", str(d["threads"])],
        ["`batched_ticks_per_s` (all threads)", f"{d['batched_ticks_per_s']:,.0f}"],
        *([["`mj_step_probes_per_s` (the raw rate probed at each round's start, right after the batched run and at "
            "its end)", " / ".join(f"{d['mj_step_probes_per_s'][k]:,.0f}" for k in ("start", "after_batched", "end"))]]
          if "mj_step_probes_per_s" in d else []),
        ["`efficiency.batched.efficiency` (batched over `mj_step_per_s * threads / substeps`"
         + (", the rate the mean of the probes before and after it; at each probe "
            + "-".join(f"{e:.2f}" for e in eff["batched"]["efficiency_range"]) if "efficiency_range" in eff["batched"]
            else "") + ")",
         f"{eff['batched']['efficiency']:.2f}" + spread("batched_efficiency", ".2f")],
        *([["`batched_efficiency_at_start_probe` (the same against the round's first probe alone, the bench's "
            "reading before its probes bracketed the run)",
            f"{d['pair_medians']['batched_efficiency_at_start_probe']:.2f}" + spread("batched_efficiency_at_start_probe", ".2f")]]
          if "batched_efficiency_at_start_probe" in d.get("pair_medians", {}) else []),
        ["`efficiency.batched_1_thread.efficiency` (the same trials on one thread, over `mj_step_per_s`)",
         f"{eff['batched_1_thread']['efficiency']:.2f}" + spread("batched_1_thread_efficiency", ".2f")],
        *([["`mj_step_threads_per_s` / `threads_scaling` (raw `mj_step` on all threads at once; over `threads x mj_step_per_s`)",
            f"{d['mj_step_threads_per_s']:,.0f} / {d['threads_scaling']:.2f}"],
           ["`batched_efficiency_vs_threads_rate` (batched over the measured all-thread rate)",
            f"{d['batched_efficiency_vs_threads_rate']:.2f}" + spread("batched_efficiency_vs_threads_rate", ".2f")]]
          if "threads_scaling" in d and "batched_outside_rollout_s" in d else []),
        *([["`batched_rollout_efficiency` (the slowest thread's time inside MuJoCo's rollouts alone, over the limit)",
            f"{d['pair_medians']['batched_rollout_efficiency']:.2f}" + spread("batched_rollout_efficiency", ".2f")],
           ["`batched_outside_rollout_s` (the batched run's wall less that: the Python around the rollouts)",
            f"{d['batched_outside_rollout_s']:.3f} s" + spread("batched_outside_rollout_s", ".3f", " s")]]
          if "batched_outside_rollout_s" in d else []),
        ["`cpu_efficiency.batched` (CPU seconds against `mj_step_per_cpu_s`)", f"{d['cpu_efficiency']['batched']:.2f}"],
        ["`autonomous_ticks_per_s` (the same trials in autonomous mode: the controller corrects them every 50 ms"
         + (f"; engine `{d['autonomous_engine']}`)" if "autonomous_engine" in d else ")"),
         f"{d['autonomous_ticks_per_s']:,.0f}"],
        ["`batched_over_autonomous` (autonomous mode's wall time over the batched engine's, as a ratio)", ratio],
        *([["`autonomous_python_over_batched` (the same on the Python engine, `engine=\"python\"`)",
            f"{d['autonomous_python_over_batched']:.2f}x" + spread("autonomous_python_over_batched", ".2f", "x")]]
          if "autonomous_python_over_batched" in d else []),
        ["`python_ticks_per_s` (reference loop, one thread)", f"{d['python_ticks_per_s']:,.0f}"],
        [f"`cli_help_s` / `cli_simulate_help_s` (median of {d['cli_repeats']} fresh processes)",
         f"{d['cli_help_s']:.3f} / {d['cli_simulate_help_s']:.3f} s"],
    ]
    return markdown(["key", "value"], rows)


def _batched_split(path: Path) -> str:
    """docs/benchmarks.md's profile of the batched engine (python -m experiments.benchmarks.batched_split):
    the slowest group thread's seconds per part and their shares of the run's wall time, medians of the
    rounds with their ranges."""
    d = read_json(path)
    rounds, med = d["rounds"], d["medians"]

    def row(label: str, key: str) -> list[str]:
        vals = [r[key] for r in rounds]
        return [label, f"{med[key]:.3f}", f"{min(vals):.3f}-{max(vals):.3f}", f"{med[key] / med['wall_s']:.0%}"]

    rows = [row("MuJoCo's rollouts (the trials' physics and the C servo callback)", "rollouts_s"),
            row("gravity feed-forward (the knots' kinematics, the interpolation)", "gravity_s"),
            row("servo controls (`_servo_controls`)", "controls_s"),
            row("the rest of the chunk loop (slices, divergence check, creep law)", "loop_s"),
            row("the group's record (`record_segments`)", "record_s"),
            row("the calling thread before and after the groups", "outside_groups_s"),
            row("the run's wall time", "wall_s"),
            row("of the slowest thread's time, waited (its wall less its CPU)", "waited_s")]
    effs = [r["efficiency"] for r in rounds]
    rows.append(["efficiency (over the mean of the probes before and after)", f"{med['efficiency']:.2f}",
                 f"{min(effs):.2f}-{max(effs):.2f}", ""])
    return markdown(["part (slowest group thread)", "s, median", "rounds", "of the wall"], rows)


def _bench_ab(folder: Path) -> str:
    """docs/benchmarks.md's before/after table of whole ``raven2-twin bench`` runs alternated on one
    machine: ``folder``'s files ``COMMIT_runN.json``, in run order (N, then the file name), each
    against its own run's raw mj_step; the efficiencies dimensionless, the ratio as a factor."""
    files = sorted(Path(folder).glob("*_run*.json"), key=lambda f: (int(f.stem.rsplit("_run", 1)[1]), f.name))
    if not files:
        raise ValueError(f"{folder}: no COMMIT_runN.json files")
    rows = []
    for f in files:
        d = read_json(f)
        effs = [r["batched_efficiency"] for r in d.get("rounds", [])]
        span = f" ({min(effs):.2f}-{max(effs):.2f})" if len(effs) > 1 else ""
        inside = d.get("pair_medians", {}).get("batched_rollout_efficiency")
        outside = d.get("batched_outside_rollout_s")
        rows.append([f.stem.rsplit("_run", 1)[0], f"{d['mj_step_per_s']:,.0f}", f"{d['threads_scaling']:.2f}",
                     f"{d['efficiency']['batched']['efficiency']:.2f}" + span,
                     "-" if inside is None else f"{inside:.2f}", "-" if outside is None else f"{outside:.3f}",
                     f"{d['efficiency']['autonomous']['efficiency']:.2f}", f"{d['batched_over_autonomous']:.2f}x"])
    return markdown(["code", "`mj_step_per_s`", "`threads_scaling`", "batched efficiency (rounds)",
                     "rollouts alone", "outside the rollouts, s", "autonomous efficiency", "autonomous / batched"], rows)


def _e(x: float) -> str:
    """``x`` to 3 significant figures, an exponent without its padding zero (1.83e-7)."""
    return re.sub(r"e([+-])0*(\d)", lambda m: "e" + m.group(1).replace("+", "") + m.group(2), f"{x:.3g}")


def _plantfit(path: Path) -> str:
    """``calibration.plantfit``'s fitted plant per positioning motor: each free field's scale of the
    model's value (dimensionless; the rotor inertia also in kg m^2 on the shaft) with its bootstrap
    5-95 % range, the DAC offset in Nm; '(held)' where the fit's limits pin the field, '(the bound)'
    where it ended on one."""
    doc = read_json(path)
    names = {"rotor_inertia_scale": "rotor inertia on the shaft, kg m^2 (x model) [5-95 %]",
             "motor_friction_scale": "motor Coulomb (x model)", "motor_viscous_scale": "motor viscous (x model)",
             "dac_offset_nm": "DAC offset, Nm", "cable_stiffness_scales": "cable stiffness (x model)"}
    fields = [f for f in doc["fields"] if f in doc["values"]]
    rows = []
    for k, motor in enumerate(("shoulder", "elbow", "insertion")):
        cells = [motor]
        for f in fields:
            v = doc["values"][f]
            lo_hi = doc.get("limits", {}).get(f, {}).get(str(k))
            held = lo_hi is not None and lo_hi[1] - lo_hi[0] <= 1e-5 * max(1.0, abs(lo_hi[1]))
            x = v["value"][k]
            if f == "dac_offset_nm":
                cell = "0 (held)" if held else f"{x:+.2g}"
            elif held:
                cell = f"{x:.3g} (held)"
            elif v["at_bound"][k]:
                cell = f"{x:.3g} (the bound)"
            else:
                cell = f"{x:.3g} [{v['bootstrap_p5'][k]:.3g}-{v['bootstrap_p95'][k]:.3g}]"
            if f == "rotor_inertia_scale":
                inertia = _e(doc["absolute"]["rotor_inertia_kg_m2_shaft"][k])
                cell = f"{inertia} ({cell.replace(' (held)', ', held')})"
            cells.append(cell)
        rows.append(cells)
    return markdown(["motor", *(names.get(f, f) for f in fields)], rows)


def markdown(header: list[str], rows: list[list[str]]) -> str:
    """A Markdown table: header, separator, rows (cells as given)."""
    line = lambda cells: "| " + " | ".join(cells) + " |"  # noqa: E731
    return "\n".join([line(header), "|" + "---|" * len(header), *(line(r) for r in rows)])


#: the tables that read a folder of result files where the others read files
FOLDER_TABLES = frozenset({"bench-ab"})
#: name -> (the table's function of the result files, how many files it reads, what it is).
TABLES: dict[str, tuple[Callable[..., str], int, str]] = {
    "floors": (_floors, 1, "a campaign's sustained floors, observation stream (experiments.campaign.tables.readme_table)"),
    "controls": (_controls, 1, "a campaign's negative controls pooled, with interval and verdict (experiments.campaign.tables)"),
    "budgets": (_budgets, 1, "a campaign's alarm budgets on the observation stream, Clopper-Pearson and cluster intervals"),
    "crosscheck": (_crosscheck, 1, "the cross-check's twin-against-analytic table (experiments.crosscheck.readme_table)"),
    "sim2real": (_sim2real, 1, "sim2real's clean-score quantiles, real against twin (experiments.sim2real.table)"),
    "efficiency": (_efficiency, 1, "a campaign's simulation stages against the physics limit (its timings.efficiency)"),
    "bench": (_bench, 1, "the twin's throughput against raw mj_step, medians of the rounds (raven2-twin bench)"),
    "plantfit": (_plantfit, 1, "a plant fit's scales per motor with bootstrap ranges (calibration.plantfit)"),
    "bench-io": (_bench_io, 1, "log reading against pandas (raven2-twin bench-io)"),
    "bench-ab": (_bench_ab, 1, "whole bench runs of two commits alternated, each against its own mj_step (a folder)"),
    "batched-split": (_batched_split, 1, "where the batched engine's wall time goes, thread by thread "
                      "(experiments.benchmarks.batched_split)"),
    "sequential": (_sequential, 1, "a sequential report's CUSUM budgets with both intervals and the re-split spread"),
    "sequential-real-motion": (_sequential_real_motion, 1, "a sequential report's full-rate jerk thresholds against "
                               "the real teleoperated run"),
    "sequential-answer": (_sequential_answer, 1, "a sequential report's answer per point and pattern at 1/h: the best "
                          "monitor, caught before 1 mm, delay, the adaptive attacker and its bound"),
    "jump-brackets": (_jump_brackets, 1, "a floors report's jumps and bracketed floors (experiments.floor_jumps)"),
    "motion": (_motion, 1, "the surgeon-motion statistics against the real run's halves (results/motion_stats.json)"),
    "motion-halves": (_motion_halves, 1, "the real run's motion statistics on its contiguous halves (results/motion_stats.json)"),
    "defaults": (_defaults, 1, "simulate + identify on fresh seeds against the published signatures (defaults_check)"),
    "signatures": (_signatures_held_out, 1, "a calibration's signatures: target / fit set / held-out mean +- SD (calibrate)"),
    "rate-profile": (_rate_profile, 1, "the signatures' misfit at every log row rate (raven2-twin calibrate --profile-rate)"),
    "sessions": (_sessions, 1, "six-hour sessions' e1 drift per load against the published drift (raven2-twin session)"),
    "gravity": (_gravity, 1, "the servo's tracking error against gravity / KP (realcheck servo.gravity_in_tracking_error)"),
    "realcheck-skill": (_realcheck_skill, 2, "two plants' 100 ms velocity R^2 and skill over persistence (realcheck)"),
    "realcheck-servo": (_realcheck_servo, 2, "two plants' servo: leads, tracking SD, skill over a pure delay (realcheck)"),
    "realcheck-dac-v5": (_realcheck_dac_v5, 2, "facts' and shipped plant's 100 ms R^2 and open-loop corr (realcheck)"),
    "realcheck-servo-v5": (_realcheck_servo_v5, 2, "facts' and shipped plant's servo on motor 0 (realcheck)"),
    "sensor-check": (_sensor_check, 1, "the sensor's held-out statistics, robot / exact / fitted (calibration.sensorfit)"),
    "sensor-consistency": (_sensor_consistency, 1, "the consistency check's clean scores across sensors (sensor_consistency)"),
}


@dataclass(frozen=True)
class Block:
    """One generated block of a document: its command's arguments, and where its text lies."""

    document: Path
    name: str
    files: tuple[str, ...]
    start: int  #: offset of the block's text (after the opening comment)
    end: int  #: offset of the closing comment

    @property
    def command(self) -> str:
        return " ".join(["python -m experiments.doctables", self.name, *self.files])


def render(name: str, files: list[str] | tuple[str, ...], root: Path = ROOT) -> str:
    """The text of table ``name`` from its result ``files`` (ValueError naming what is wrong)."""
    if name not in TABLES:
        raise ValueError(f"unknown table {name!r}: expected one of {', '.join(TABLES)}")
    fn, n, _ = TABLES[name]
    if len(files) != n:
        raise ValueError(f"table {name!r} reads {n} result file(s), got {len(files)}: {' '.join(files) or 'none'}")
    missing = [f for f in files if not ((root / f).is_dir() if name in FOLDER_TABLES else (root / f).is_file())]
    if missing:
        raise ValueError(f"table {name!r}: no such result file {', '.join(missing)} (paths are relative to {root})")
    return fn(*(root / f for f in files))


def blocks(path: Path, text: str | None = None) -> list[Block]:
    """The generated blocks of the document at ``path`` (ValueError naming the line of an unclosed one)."""
    text = path.read_text(encoding="utf-8") if text is None else text
    out = []
    for m in _OPEN.finditer(text):
        end = text.find(_CLOSE, m.end())
        nxt = _OPEN.search(text, m.end())
        if end < 0 or (nxt is not None and nxt.start() < end):
            line = text.count("\n", 0, m.start()) + 1
            raise ValueError(f"{path}:{line}: generated block without its closing {_CLOSE}")
        args = m.group("args").split()
        if not args:
            raise ValueError(f"{path}:{text.count(chr(10), 0, m.start()) + 1}: generated block names no table")
        out.append(Block(path, args[0], tuple(args[1:]), m.end(), end))
    return out


def refreshed(path: Path, root: Path = ROOT) -> str:
    """The document at ``path`` with every generated block's text replaced by its command's output."""
    text = path.read_text(encoding="utf-8")
    parts, at = [], 0
    for b in blocks(path, text):
        parts += [text[at:b.start], render(b.name, b.files, root), "\n"]
        at = b.end
    return "".join(parts) + text[at:]


def documents(root: Path = ROOT) -> list[Path]:
    """README.md and docs/*.md under ``root``."""
    return [p for pattern in DOCUMENTS for p in sorted(root.glob(pattern))]


def main(argv: list[str] | None = None) -> int:
    """``python -m experiments.doctables [--check | --write] | NAME FILE...``."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m experiments.doctables", description=__doc__.split("\n\n")[0],
                                 epilog="tables: " + "; ".join(f"{k}: {v[2]}" for k, v in TABLES.items()))
    ap.add_argument("--write", action="store_true", help="rewrite every generated block of README.md and docs/*.md")
    ap.add_argument("--check", action="store_true", help="list stale blocks and exit 1 if any (the default)")
    ap.add_argument("table", nargs="*", help="NAME FILE...: print one table")
    args = ap.parse_args(argv)
    try:
        if args.table:
            print(render(args.table[0], args.table[1:]))
            return 0
        stale: list[str] = []
        for doc in documents():
            new = refreshed(doc)
            if new != doc.read_text(encoding="utf-8"):
                stale.append(str(doc.relative_to(ROOT)))
                if args.write:
                    doc.write_text(new, encoding="utf-8")
    except ValueError as exc:
        print(f"doctables: {exc}", file=sys.stderr)
        return 2
    if stale:
        print(("rewrote: " if args.write else "stale: ") + ", ".join(stale))
    return 1 if stale and not args.write else 0


if __name__ == "__main__":
    raise SystemExit(main())
