"""A report a person reads: Markdown with PNG figures (matplotlib), from the JSON that
``raven2-twin floors``, ``crosscheck`` and ``sequential`` write (``raven2-twin report``; floors
and crosscheck write it by default beside their JSON).

Everything in a report comes from the JSON files it was given, each named with the command
that made it: nothing is recomputed, so a figure cannot disagree with the numbers it shows.

Floors reports: AUC against realised deviation per point x pattern (one figure per stream,
one line per detector, the sustained floor and its bootstrap interval marked), the floors
table, the detection probability against magnitude at each alarm budget (one figure per
detector, estimable budgets only), the alarm budgets and the retrained negative controls.
Cross-check reports: the analytic against the propagated AUC curve per point x pattern (one
figure per detector), the two floors against each other, the cross-check table, the paper's
three tables beside both constructions, the millimetre question, the servo's realised
deviation against the analytic one for A and B over one example window, and what explains
each large ratio. Sequential reports: the sequential alarm budgets, the caught-before-1-mm table
and the adaptive attacker's undetected tip displacement per budget (a figure and a table).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from experiments.crosscheck.record import CrosscheckReport, CrosscheckRow, CurveView, Explanation, PaperTables, TableFloor
from experiments.records import CONTROLS, Bound, CampaignReport, ControlAUC, DetectorControls, Floor, Row
from experiments.reports import Report, load_report
from experiments.sequential.record import SequentialReport
from twin.atomic import write_text

#: Report layout version.
REPORT_VERSION = 1
#: Figure size of one point x pattern panel, inches.
PANEL_IN = (3.2, 2.4)


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _num(x: float | None, fmt: str = ".3g") -> str:
    return "–" if x is None else format(x, fmt)


def _cellv(c: TableFloor | None, unit: str = "") -> str:
    """A paper table's cell (value, bound, status) as text."""
    if c is None or c.value is None:
        if c is not None and c.bound == Bound.ABOVE:
            return "none on the grid"
        return "–" if c is None or not c.status or c.status == "ok" else str(c.status)
    if c.bound is Bound.IN_JUMP and c.upper is not None:
        return f"[{_num(c.value)}, {_num(c.upper)}]{unit}"
    mark = "" if c.bound in (None, Bound.EXACT) else {"<=": "≤ ", ">": "> "}.get(c.bound.value, c.bound.value)
    return f"{mark}{_num(c.value)}{unit}"


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
                      *("| " + " | ".join(r) + " |" for r in rows)])


def _sentence(text: str) -> str:
    """``text`` as a sentence: its first letter uppercase, a full stop at the end."""
    text = text.strip()
    if not text:
        return ""
    return text[0].upper() + text[1:] + ("" if text.endswith((".", "?", "!")) else ".")


def _counts(counts: dict[str, int] | None) -> str:
    """A {name: count} mapping as prose ("24 train, 6 validation"); "not recorded" for none."""
    return ", ".join(f"{v} {k}" for k, v in counts.items()) if counts else "not recorded"


def _caption(question: str, how: str = "") -> list[str]:
    """A figure's caption: the one question it answers, then how to read it."""
    return [f"*{question}* {_sentence(how)}".rstrip(), ""]


def _once(said: set[str], key: str, lines: list[str]) -> list[str]:
    """``lines`` the first time ``key`` is explained in a report, a pointer back afterwards."""
    if key in said:
        return ["Columns as above.", ""]
    said.add(key)
    return lines


def _missing_line(what: str, labels: Sequence[str]) -> list[str]:
    """The one line that stands for a table's left-out rows: which, and why."""
    return [f"Rows left out ({what}): {', '.join(labels)}.", ""] if labels else []


def _grid(n_rows: int, n_cols: int) -> tuple[Any, Any]:
    plt = _plt()
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(PANEL_IN[0] * n_cols, PANEL_IN[1] * n_rows), squeeze=False,
                             sharey=True)
    return fig, axes


def _save(fig: Any, out: Path, name: str, top: float = 1.0) -> str:
    """Write ``fig`` as ``out/name`` (``top``: the fraction of the height the panels may use, the
    rest kept for a title and a legend above them)."""
    out.mkdir(parents=True, exist_ok=True)
    fig.tight_layout(rect=(0, 0, 1, top))
    tmp = out / f".{name}.tmp.png"
    fig.savefig(tmp, dpi=110)
    tmp.replace(out / name)
    _plt().close(fig)
    return name


def _ok_curve(row: Row | None) -> bool:
    return row is not None and row.status == "ok" and bool(row.auc_curve)


def _xy(curve: list[list[float]]) -> tuple[list[float], list[float]]:
    pts = [(x, y) for x, y in curve if x is not None and y is not None and x > 0]
    return [p[0] for p in pts], [p[1] for p in pts]


# ----------------------------------------------------------------------------- floors


def _row(rows: Sequence[Row], stream: str, det: str, point: str, pattern: str) -> Row | None:
    return next((r for r in rows if (r.stream, r.detector, r.point, r.pattern) == (stream, det, point, pattern)), None)


def _auc_low(curves: Sequence[Sequence[float]]) -> float:
    """The AUC axis's lower end: 0.4, or lower where a curve goes below it (every point shown)."""
    low = min((y for c in curves for y in c), default=0.4)
    return min(0.4, math.floor((low - 0.02) * 20) / 20)


def _auc_axes(ax: Any, level: float, title: str, bottom: bool, left: bool, stream: str, low: float = 0.4) -> None:
    """An AUC-against-deviation panel's frame: the floor level, log x, labels on the outer panels
    (the x label names the stream the deviation is measured on)."""
    ax.axhline(level, color="0.5", lw=0.6)
    ax.set_xscale("log")
    ax.set_ylim(low, 1.02)
    ax.set_title(title, fontsize=9)
    if bottom:
        ax.set_xlabel(f"realised deviation, deg ({stream} stream)", fontsize=8)
    if left:
        ax.set_ylabel("AUC", fontsize=8)
    ax.tick_params(labelsize=7)


def auc_figure(rep: CampaignReport, stream: str, out: Path, name: str) -> str | None:
    """AUC against the realised deviation (deg) per point x pattern, one line per detector; the
    floor level, each sustained floor (dashed) and its bootstrap interval (a bar at the level)."""
    cfg, rows = rep.config, rep.rows
    points, patterns = rep.results.points_evaluated, cfg.patterns
    dets = [d for d in cfg.detectors if any(_ok_curve(_row(rows, stream, d, p, q)) for p in points for q in patterns)]
    if not dets:
        return None
    fig, axes = _grid(len(points), len(patterns))
    level = rep.results.floor_level
    low = _auc_low([_xy(r.auc_curve)[1] for r in rows if r.stream == stream and r.detector in dets and _ok_curve(r)])
    for i, p in enumerate(points):
        for k, q in enumerate(patterns):
            ax = axes[i][k]
            for n, d in enumerate(dets):
                r = _row(rows, stream, d, p, q)
                if r is None or not _ok_curve(r):
                    continue
                x, y = _xy(r.auc_curve)
                line, = ax.plot(x, y, "o-", ms=3, lw=1.2, label=d)
                if r.floor.deg and r.floor.bound == Bound.EXACT:
                    ax.axvline(r.floor.deg, color=line.get_color(), ls="--", lw=0.8)
                elif r.floor.bracket and r.floor.deg and r.floor.upper_deg:  # the floor lies somewhere in the jump
                    ax.axvspan(r.floor.deg, r.floor.upper_deg, color=line.get_color(), alpha=0.08, lw=0)
                ci = r.ci_deg or [None, None]
                if ci[0] and ci[1]:
                    ax.plot(ci, [level - 0.015 * (n + 1)] * 2, color=line.get_color(), lw=3, alpha=0.6)
            _auc_axes(ax, level, f"{p} / {q}", i == len(points) - 1, k == 0, stream, low)
    handles = {h.get_label(): h for row_axes in axes for ax in row_axes for h in ax.get_lines() if h.get_label() in dets}
    fig.legend([handles[d] for d in dets if d in handles], [d for d in dets if d in handles], fontsize=8,
               loc="upper center", bbox_to_anchor=(0.5, 1 - 0.35 / fig.get_figheight()), ncol=len(dets), frameon=False)
    fig.suptitle(f"AUC against realised deviation, {stream} stream (dashed: sustained floor; bar: bootstrap CI)",
                 fontsize=10)
    return _save(fig, out, name, top=1 - 0.7 / fig.get_figheight())  # the legend above the panels covers no data


def budget_figure(rep: CampaignReport, stream: str, det: str, out: Path, name: str) -> str | None:
    """Detection probability against the nominal magnitude at each estimable alarm budget, per
    point x pattern, for one detector."""
    cfg, rows = rep.config, rep.rows
    points, patterns = rep.results.points_evaluated, cfg.patterns
    have = [r for p in points for q in patterns if _ok_curve(r := _row(rows, stream, det, p, q)) and r is not None]
    if not have or not any(op.estimable for r in have for op in r.operating_points):
        return None
    fig, axes = _grid(len(points), len(patterns))
    for i, p in enumerate(points):
        for k, q in enumerate(patterns):
            ax = axes[i][k]
            r = _row(rows, stream, det, p, q)
            if r is not None and _ok_curve(r):
                for op in r.operating_points:
                    if op.estimable and op.detection_rate:
                        ax.plot(r.magnitudes_deg, op.detection_rate, "o-", ms=3, lw=1, label=f"{op.budget_per_h:g}/h")
            ax.axhline(0.9, color="0.5", lw=0.6)
            ax.set_xscale("log")
            ax.set_ylim(-0.02, 1.02)
            ax.set_title(f"{p} / {q}", fontsize=9)
            if i == len(points) - 1:
                ax.set_xlabel(f"injected magnitude, deg ({stream} stream)", fontsize=8)
            if k == 0:
                ax.set_ylabel("fraction of attacked windows alarmed", fontsize=7)
            ax.tick_params(labelsize=7)
    handles, labels = axes[0][0].get_legend_handles_labels()
    if not handles:
        for row_axes in axes:
            for ax in row_axes:
                handles, labels = ax.get_legend_handles_labels()
                if handles:
                    break
            if handles:
                break
    if handles:
        fig.legend(handles, labels, fontsize=7, loc="upper right")
    fig.suptitle(f"Operating points: {det}, {stream} stream (thresholds on clean calibration hours)", fontsize=10)
    return _save(fig, out, name)


def _control_entries(controls: dict[str, DetectorControls]) -> list[tuple[str, str, ControlAUC]]:
    """(detector, control, entry) of a report's ``controls``, in the order the tables show them."""
    return [(det, ctl, getattr(c, ctl)) for det, c in controls.items() for ctl in (*CONTROLS, "attacked")]


def controls_figure(controls: dict[str, DetectorControls], out: Path, name: str) -> str | None:
    """The negative controls' AUC with their intervals: against 0.5 (reports with verdicts) or the 0.5 +- 0.05 band
    (reports written before issue 23)."""
    items = [(f"{det}: {ctl.replace('_', ' ')}", e.auc, e.ci or [None, None], e.retrained)
             for det, ctl, e in _control_entries(controls) if e.auc is not None]
    if not items:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.0, 1.0 + 0.22 * len(items)))  # one row per control: labels never overlap
    judged = any(c.cells is not None for c in controls.values())  # issue 23's rule: intervals, not a band
    if judged:
        ax.axvline(0.5, color="0.6", ls=":")
    else:
        ax.axvspan(0.45, 0.55, color="0.9")
    for i, (_label, auc, ci, retrained) in enumerate(items):
        color = "C0" if retrained else "C3"
        if ci[0] is not None:  # a percentile bootstrap interval need not contain its point estimate: drawn as it is
            ax.hlines(i, ci[0], ci[1], color=color)
            ax.vlines([ci[0], ci[1]], i - 0.2, i + 0.2, color=color)
        ax.plot(auc, i, "o" if retrained else "s", color=color)
    ax.set_yticks(range(len(items)), [t[0] for t in items], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("AUC of the control (test windows)", fontsize=8)
    lo = min([0.3, *(v for _, auc, ci, _ in items for v in (auc, ci[0]) if v is not None)])
    ax.set_xlim(lo - 0.02, 1.02)
    ax.tick_params(axis="x", labelsize=7)
    ax.set_title("Circles: retrained; squares: not retrained; a control's interval must hold 0.5 (dotted) and "
                 "not its detector's attacked AUC" if judged else
                 "Circles: retrained, must lie in the grey band; squares: not retrained", fontsize=8)
    return _save(fig, out, name)


def _provenance_lines(title: str, src: str, command: str | None, source: str | None, wall_s: float | None,
                      mj_step_per_s: float | None, facts: str) -> list[str]:
    """A section's title and provenance: the file, the command that made it, what it ran on, the
    wall time and the raw mj_step rate of the same run."""
    made = f"`{command}`" if command else "a command it did not record"
    return [f"## {title}: `{src}`", "",
            f"Made by {made}; source {source or 'not recorded'}; {facts}; "
            f"this run {_num(wall_s, '.0f')} s wall, raw mj_step {_num(mj_step_per_s, '.0f')} "
            "steps/s measured in the same run.", ""]


def floors_section(rep: CampaignReport, src: str, out: Path, tag: str, said: set[str]) -> list[str]:
    """The Markdown of one floors report (``said``: what the report has explained already)."""
    from experiments.campaign.tables import readme_table

    cfg, res, timings = rep.config, rep.results, rep.metadata.timings
    level = res.floor_level
    lines = _provenance_lines("Floors", src, rep.metadata.command, res.source, timings.this_run_wall_s,
                              timings.mj_step_per_s, f"campaign `{cfg.name}`, {res.row_rate_hz} rows/s, sessions "
                              f"{_counts(res.session_counts)}")
    lines += _once(said, "floors-figures", [
        f"Each stream below has the same three parts. First a figure of AUC against the realised deviation: one panel "
        f"per point and pattern, one line per detector, the grey line at AUC {level:g}, dashed the sustained floor (the "
        f"smallest deviation from which the AUC stays at or above {level:g}) and a bar its bootstrap interval. Then the "
        "floors table, each cell in deg of realised reported deviation / mm at the tip (Jacobian) / mm of physical tip "
        "motion, with ≤ and > marking the grid's edges" + (
            ", and [lo, hi] a floor inside a jump of the realised deviation between two neighbouring grid levels (a "
            "bracket of those levels, shaded in the figure; docs/floors.md)" if any(r.floor.bracket for r in rep.rows)
            else "") + ". Then one figure per detector of the fraction of attacked "
        "windows alarmed against the injected magnitude, one line per estimable alarm budget, the grey line at 0.9.", ""])
    for stream in cfg.streams:
        fig = auc_figure(rep, stream, out, f"{tag}-auc-{stream}.png")
        lines += [f"### {stream.capitalize()} stream", ""]
        if fig:
            lines += [f"![AUC against deviation, {stream}]({fig})", ""]
            lines += _caption(f"How large a deviation on the {stream} stream does each detector need before it tells "
                              "attacked from clean windows?")
        lines += [readme_table(rep, stream), ""]
        figs = [(det, bf) for det in cfg.detectors
                if (bf := budget_figure(rep, stream, det, out, f"{tag}-budgets-{stream}-{det}.png"))]
        if figs:
            lines += _caption(f"At each alarm budget, from which injected magnitude does each detector alarm on the "
                              f"attacked {stream} windows?")
            for det, bf in figs:
                lines += [f"![operating points {det} {stream}]({bf})", ""]
    body = []
    for key, budgets in res.alarm_budgets.items():
        for b in budgets:
            ci = "–" if b.rate_ci is None else f"[{b.rate_ci[0]:.3g}, {b.rate_ci[1]:.3g}]"
            body.append([key, f"{b.budget_per_h:g}", str(b.clean_decisions), _num(b.expected_exceedances),
                         "–" if b.exceedances is None else str(b.exceedances), _num(b.rate_per_h), ci,
                         "yes" if b.estimable else "no"])
    if body:
        lines += ["### Alarm budgets", "", "Thresholds set on clean calibration hours; false alarms counted on other "
                  "clean (measurement) hours; Clopper-Pearson 95 %; estimable with at least 10 expected false alarms.", "",
                  _md_table(["stream/detector", "budget/h", "decisions", "expected", "alarms", "rate/h", "95 % CI",
                             "estimable"], body), ""]
    lines += controls_lines(res.controls, out, f"{tag}-controls.png")
    return lines


def controls_lines(controls: dict[str, DetectorControls], out: Path, name: str) -> list[str]:
    """The controls' figure and table: does any detector score above chance where there is nothing
    to find?"""
    if not controls:
        return []
    fig = controls_figure(controls, out, name)
    body = []
    for det, ctl, e in _control_entries(controls):
        ci = e.ci or [None, None]
        verdict = ("pass" if e.passes else "FAIL") if e.retrained else "–"
        body.append([det, ctl, _num(e.auc, ".3f"), "–" if ci[0] is None else f"[{ci[0]:.3f}, {ci[1]:.3f}]",
                     verdict])
    out_lines = ["### Negative controls", ""]
    if any(c.cells is not None for c in controls.values()):
        from experiments.campaign.tables import CELL_HEADER, CONTROL_HEADER, control_rows

        pooled, cells = control_rows(controls)
        if fig:
            out_lines += [f"![controls]({fig})", ""]
            out_lines += _caption("Does any detector tell classes apart where there is nothing to find?",
                                  "each control's AUC and its 95 % session-bootstrap interval, pooled over every "
                                  "point and pattern; a control passes when its interval holds 0.5 and the attacked "
                                  "AUC lies outside it (docs/controls.md)")
        return out_lines + [_md_table(CONTROL_HEADER, pooled), "", "Per cell (AUC [95 % CI] verdict):", "",
                            _md_table(CELL_HEADER, cells), ""]
    if fig:
        out_lines += [f"![controls]({fig})", ""]
        out_lines += _caption("Does any detector tell classes apart where there is nothing to find?",
                              "each control's AUC and its 95 % interval; a retrained control passes inside 0.5 ± 0.05")
    return out_lines + [_md_table(["detector", "control", "AUC", "95 % CI", "within 0.05 of 0.5"], body), ""]


# ----------------------------------------------------------------------------- cross-check


def _sides(r: CrosscheckRow) -> tuple[tuple[str, CurveView, Floor], tuple[str, CurveView, Floor]]:
    """(side, curve, floor) of a cross-check row's two constructions: analytic, then the twin's."""
    return ("analytic", r.analytic_curve, r.analytic), ("twin", r.twin_curve, r.twin)


def crosscheck_figure(rep: CrosscheckReport, det: str, stream: str, out: Path, name: str) -> str | None:
    """Analytic against propagated AUC curves per point x pattern for one detector."""
    rows = [r for r in rep.results.rows if r.detector == det and r.stream == stream]
    if not rows:
        return None
    points = [p for p in rep.results.points if any(r.point == p for r in rows)]
    patterns = list(dict.fromkeys(r.pattern for r in rows))
    fig, axes = _grid(len(points), len(patterns))
    level = rep.results.floor_level
    low = _auc_low([_xy(c.auc_curve)[1] for r in rows for _, c, _ in _sides(r) if c.status == "ok" and c.auc_curve])
    for i, p in enumerate(points):
        for k, q in enumerate(patterns):
            ax = axes[i][k]
            r = next((r for r in rows if (r.point, r.pattern) == (p, q)), None)
            if r is None:
                continue
            for (side, c, f), style, colour in zip(_sides(r), ("s--", "o-"), ("C1", "C0")):
                if c.status == "ok" and c.auc_curve:
                    x, y = _xy(c.auc_curve)
                    ax.plot(x, y, style, ms=3, lw=1.1, color=colour, label="analytic (paper's construction)"
                            if side == "analytic" else "twin, propagated")
                    if f.deg and f.bound == Bound.EXACT:
                        ax.axvline(f.deg, color=colour, ls=":", lw=0.9)
            ratio = "" if r.ratio is None else f", ratio {r.ratio:.3g}"
            _auc_axes(ax, level, f"{p} / {q}{ratio}", i == len(points) - 1, k == 0, stream, low)
    axes[0][0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"Analytic against propagated: {det}, {stream} stream (dotted: floors)", fontsize=10)
    return _save(fig, out, name)


def scatter_points(rep: CrosscheckReport) -> dict[str, list[CrosscheckRow]]:
    """The cross-check rows the floors scatter draws, by kind: ``both`` (both floors on the grid),
    ``one_sided`` (one construction never reaches the floor: its value is the grid's top, a lower
    bound) and ``neither`` (not drawn)."""
    def found(f: Floor) -> bool:
        return bool(f.deg) and f.bound in (Bound.EXACT, Bound.AT_MOST)

    out: dict[str, list[CrosscheckRow]] = {"both": [], "one_sided": [], "neither": []}
    for r in rep.results.rows:
        n = found(r.analytic) + found(r.twin)
        if n == 1 and not (r.analytic.deg and r.twin.deg):
            n = 0  # the other side has no value at all: nothing to draw
        out[("neither", "one_sided", "both")[n]].append(r)
    return out


def floors_scatter(rep: CrosscheckReport, out: Path, name: str) -> str | None:
    """Twin floor against analytic floor (deg of realised deviation, log-log), both constructions
    on the twin's test windows: filled markers the observation stream, hollow the command stream;
    a row where one side never reaches the floor drawn at the grid's top with an arrow (a lower
    bound)."""
    from detectors.names import PAPER_DETECTORS

    kinds = scatter_points(rep)
    pts = kinds["both"] + kinds["one_sided"]
    if not pts:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.6, 4.4))
    marks = {"A": "o", "B": "s", "C": "D"}
    colours = dict(zip(PAPER_DETECTORS, ("C0", "C1", "C2")))
    lo = min(min(r.analytic.deg, r.twin.deg) for r in pts) / 2
    hi = max(max(r.analytic.deg, r.twin.deg) for r in pts) * 2
    for r in pts:
        x, y = r.analytic.deg, r.twin.deg
        c = colours.get(r.detector, "C3")
        ax.scatter(x, y, marker=marks.get(r.point, "x"), s=24, edgecolors=c,
                   facecolors=c if r.stream == "observation" else "none")
        for f, dx, dy in ((r.analytic, 1.6, 1.0), (r.twin, 1.0, 1.6)):
            if f.bound == Bound.ABOVE:  # never reached: the true floor lies beyond the grid's top
                ax.annotate("", xy=(x * dx, y * dy), xytext=(x, y), arrowprops={"arrowstyle": "->", "color": c, "lw": 0.8})
    ax.plot([lo, hi], [lo, hi], color="0.5", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_xlabel("analytic floor (the paper's construction on the twin's windows), deg realised", fontsize=7)
    ax.set_ylabel("twin's propagated floor, deg realised", fontsize=8)
    ax.set_title(f"{len(kinds['both'])} rows with both floors, {len(kinds['one_sided'])} one-sided (arrows: a lower "
                 f"bound),\n{len(kinds['neither'])} with neither (not drawn)", fontsize=8)
    for det, colour in colours.items():
        ax.scatter([], [], color=colour, label=det, s=12)
    for p, m in marks.items():
        ax.scatter([], [], marker=m, color="0.3", label=f"point {p}", s=12)
    ax.scatter([], [], marker="o", edgecolors="0.3", facecolors="none", label="hollow: command stream", s=12)
    ax.legend(fontsize=6, loc="upper left")
    return _save(fig, out, name)


def examples_figure(rep: CrosscheckReport, out: Path, name: str) -> str | None:
    """The twin's realised reported deviation against the analytic one over one example window
    for A and B."""
    ex = rep.results.examples
    if not ex:
        return None
    plt = _plt()
    fig, axes = plt.subplots(1, len(ex), figsize=(4.0 * len(ex), 2.8), squeeze=False)
    for ax, e in zip(axes[0], ex):
        ax.plot(e.t_from_onset_s, e.twin_deg, "o-", ms=3, label="twin, propagated")
        ax.plot(e.t_from_onset_s, e.analytic_deg, "s--", ms=3, label="analytic (paper's construction)")
        ax.axhline(e.nominal_deg, color="0.5", lw=0.6)
        ax.axvline(0.0, color="0.7", lw=0.6)
        ax.set_title(f"{e.point} step, J{e.joint + 1}, nominal {e.nominal_deg:.3g} deg", fontsize=9)
        ax.set_xlabel("time from onset, s", fontsize=8)
        ax.set_ylabel("reported deviation, deg (observation stream)", fontsize=7)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7)
    return _save(fig, out, name)


def _ratio_text(r: CrosscheckRow | Explanation, key: str = "ratio") -> str:
    from experiments.crosscheck import ratio_text

    return ratio_text(r, key, {"<=": "≤ ", ">=": "≥ "})


def _floor_md(value: float | None, bound: Bound | None) -> str:
    from experiments.crosscheck import floor_text

    return floor_text(value, bound, {"<=": "≤ "})


def _xc_floor_md(f: Floor, axis: str) -> str:
    """A cross-check floor on ``axis`` (``deg`` or ``nominal_deg``), a bracket across a jump as ``[lo, hi]``."""
    from experiments.crosscheck.text import bracket_floor_text

    return bracket_floor_text(f, axis, {"<=": "≤ "})


#: A number in an explanation's text (what may differ between two explanations of one mechanism).
_NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e[-+]?\d+)?(?![\w.])")


def grouped_explanations(items: Sequence[tuple[str, str]]) -> list[str]:
    """Explanations said once each: ``items`` are (row label, text) pairs; each text's clauses
    (split at "; ") are grouped by their wording with the numbers taken out, the clauses that
    explain the same rows stated once together with those rows, and a number that differs between
    rows shown as a letter with a table of its values per row."""
    groups: dict[tuple[str, ...], dict[str, list[str]]] = {}
    for label, text in items:
        for clause in (c.strip() for c in text.split("; ")):
            if clause:
                groups.setdefault(tuple(_NUMBER.split(clause)), {}).setdefault(clause, []).append(label)
    by_rows: dict[tuple[str, ...], list[tuple[tuple[str, ...], dict[str, list[str]]]]] = {}
    for words, variants in groups.items():
        rows = tuple(dict.fromkeys(r for labels in variants.values() for r in labels))
        by_rows.setdefault(rows, []).append((words, variants))
    lines: list[str] = []
    for rows, clauses in by_rows.items():
        texts, columns, per_row = [], [], {}
        for words, variants in clauses:
            values = [_NUMBER.findall(v) for v in variants]
            vary = [i for i in range(len(words) - 1) if len({v[i] for v in values}) > 1]
            letters = {i: chr(ord("a") + len(columns) + n) for n, i in enumerate(vary)}
            columns += letters.values()
            texts.append("".join(w + ("" if i == len(words) - 1 else f"*{letters[i]}*" if i in letters else values[0][i])
                                 for i, w in enumerate(words)))
            for labels, v in zip(variants.values(), values):
                key = ", ".join(dict.fromkeys(labels))
                per_row.setdefault(key, {}).update({letters[i]: v[i] for i in vary})
        lines += [f"- {_sentence('; '.join(texts))} Rows: {', '.join(rows)}.", ""]
        if columns:
            table_rows = {}  # rows sharing every value in one line
            for key, vals in per_row.items():
                table_rows.setdefault(tuple(vals.get(c, "") for c in columns), []).append(key)
            lines += [_md_table(["rows", *columns], [[", ".join(keys), *vals] for vals, keys in table_rows.items()]), ""]
    return lines


def crosscheck_section(rep: CrosscheckReport, src: str, out: Path, tag: str, said: set[str]) -> list[str]:
    """The Markdown of one cross-check report (``said``: what the report has explained already)."""
    from detectors.names import PAPER_DETECTORS

    res, meta = rep.results, rep.metadata
    camp = res.campaign
    keys = ", ".join(f"{k} `{v}`" for k, v in camp.keys.items())
    lines = _provenance_lines("Cross-check", src, meta.command, res.source, meta.timings.this_run_wall_s,
                              meta.timings.mj_step_per_s, f"campaign `{camp.config.get('name')}` (stage keys {keys}), "
                              f"{camp.row_rate_hz} rows/s, sessions {_counts(camp.session_counts)}")
    lines += [_sentence(res.notes.get("same_data", "")), ""]
    ident = res.identification
    body = [[str(j.joint), str(j.status), *(["–"] * 4 if j.arx is None else
            [str(j.arx.delay), _num(j.arx.r2_position, ".6f"), _num(j.arx.dc_gain, ".4f"), str(j.arx.rise90_frames)]),
             _num(m.torque_gain if (m := res.model.joints.get(j.joint - 1)) is not None else None)]
            for j in ident.joints]
    lines += ["### The analytic model", "",
              f"Identified on {ident.sessions} clean training sessions ({ident.frames} rows at "
              f"{_num(ident.rate_hz)} rows/s), the paper's orders (na 6, nb 4):", "",
              _md_table(["joint", "status", "ARX delay (rows)", "held-out R² (position)", "DC gain",
                         "rise to 90 % (rows)", "torque gain (rad or m / frame / Nm)"], body), ""]
    figs = [(det, stream, fig) for stream in ("observation", "command") for det in PAPER_DETECTORS
            if (fig := crosscheck_figure(rep, det, stream, out, f"{tag}-xc-{stream}-{det}.png"))]
    if figs:
        lines += _caption("Does the paper's analytic construction give a detector the same AUC curve as the twin's "
                          "propagated attack?", "one figure per detector and stream, one panel per point and pattern; "
                          "dotted: each construction's floor")
        for det, stream, fig in figs:
            lines += [f"![analytic vs propagated {det} {stream}]({fig})", ""]
    level = res.floor_level
    shown, left = [], []
    for r in res.rows:
        a, w = r.analytic, r.twin
        cells = [_xc_floor_md(a, "deg"), _xc_floor_md(w, "deg"), _ratio_text(r),
                 _xc_floor_md(a, "nominal_deg"), _xc_floor_md(w, "nominal_deg"), _ratio_text(r, "ratio_nominal")]
        if a.bound == Bound.ABOVE and w.bound == Bound.ABOVE:
            left.append(f"{r.stream} {r.detector} {r.point} {r.pattern}")
        else:
            shown.append([r.point, r.pattern, r.stream, r.detector, *cells])
    lines += ["### Floors, analytic against propagated", "",
              f"Sustained AUC {level:g} floors on the nominal grid, in deg of each construction's own realised reported "
              "deviation (twin: against the window's clean twin; analytic: the edit itself) and in deg injected (the "
              "attacker's magnitude: rad, or for B the torque whose static deviation is that many degrees). The ratio is "
              "twin / analytic; none: that construction never reaches the floor on the grid; ≤: reached at the grid's "
              "first magnitude.", "",
              _md_table(["point", "pattern", "stream", "detector", "analytic, realised", "twin, realised", "ratio",
                         "analytic, injected", "twin, injected", "ratio, injected"], shown), ""]
    lines += _missing_line("neither construction reaches the floor on the grid, so there is no floor and no ratio", left)
    sc = floors_scatter(rep, out, f"{tag}-xc-floors.png")
    if sc:
        kinds = scatter_points(rep)
        lines += [f"![floors]({sc})", ""]
        lines += _caption("Where both constructions give a floor, does the twin's agree with the analytic one?",
                          f"the table's floors in deg realised, both constructions on the twin's test windows: "
                          f"{len(kinds['both'])} rows with both floors, {len(kinds['one_sided'])} where one side never "
                          "reaches it (drawn at the grid's top with an arrow, a lower bound), the rows left out above "
                          "not drawn; filled markers the observation stream, hollow the command stream; grey the "
                          "diagonal")
    lines += paper_table_lines(res.tables)
    if res.millimetres is not None:
        mm = res.millimetres
        body = [[f.figure, _num(f.paper_deg), _num(f.paper_mm), _num(f.twin_mm_median_pose),
                 f"{_num(f.twin_mm_range[0])}–{_num(f.twin_mm_range[1])}"] for f in mm.figures]
        lines += ["### The millimetre question", "",
                  f"The paper converts degrees to millimetres with one factor, {mm.paper_mm_per_deg} mm/deg. The twin's "
                  f"Jacobian gives {mm.twin_mm_per_deg_home:.3g} mm/deg of J1 at home and "
                  f"{mm.twin_mm_per_deg_median:.3g} mm/deg at the median test pose (5–95 %: "
                  f"{mm.twin_mm_per_deg_p5_p95[0]:.3g}–{mm.twin_mm_per_deg_p5_p95[1]:.3g}, {mm.n_poses} poses). "
                  "What each of the paper's millimetre figures becomes:", "",
                  _md_table(["figure", "paper deg", "paper mm", "twin mm (median pose)", "twin mm (5–95 %)"], body), ""]
    ef = examples_figure(rep, out, f"{tag}-xc-examples.png")
    if ef:
        lines += ["### The servo's realised deviation against the analytic one", "", f"![examples]({ef})", ""]
        lines += _caption("Over one window, does the twin's servo realise the deviation the analytic model predicts "
                          "for the same injection?", "grey: the injected (nominal) magnitude; the onset at 0 s")
        for e in res.examples:
            lines.append(f"- {e.point} step on J{e.joint + 1} at nominal {e.nominal_deg:.3g} deg "
                         f"({e.magnitude_si:.3g} {e.magnitude_unit}), session {e.session}: realised "
                         f"{e.twin_deviation_deg:.3g} deg in the twin, {e.analytic_deviation_deg:.3g} deg analytic.")
        lines.append("")
    if res.deviation_ratios:
        body = []
        for d in res.deviation_ratios:
            for lv in d.levels[::2]:
                body.append([d.point, d.pattern, _num(lv.nominal_deg), _num(lv.twin_deg_median),
                             _num(lv.analytic_deg_median), _num(lv.ratio_median)])
        lines += ["### Realised deviation of the same injections", "",
                  "Median over the windows of each level (every other level shown; all in the JSON):", "",
                  _md_table(["point", "pattern", "nominal deg", "twin deg", "analytic deg", "median ratio"], body), ""]
    if res.explanations:
        def label(e: Explanation) -> str:
            return f"{e.point} {e.pattern} {e.detector}"

        body = [[e.point, e.pattern, e.detector, _ratio_text(e), _ratio_text(e, "ratio_nominal"),
                 "; ".join(dict.fromkeys(e.realised_deviation_at_floors.split("; ")))] for e in res.explanations]
        lines += ["### Large ratios and what explains them", "",
                  "The observation stream's rows whose ratio lies far from 1 on either axis (twin / analytic), with the "
                  "median realised deviation both constructions give the same injections at the levels of the floors:",
                  "", _md_table(["point", "pattern", "detector", "ratio, realised", "ratio, injected",
                                 "realised deviation at the floors"], body), "",
                  "What explains them, each mechanism once with the rows it explains:", ""]
        lines += grouped_explanations([(label(e), e.cause) for e in res.explanations])
    lines += controls_lines({d: DetectorControls.from_json(c) for d, c in camp.controls.items()}, out,
                            f"{tag}-controls.png")
    return lines


def paper_table_lines(tables: PaperTables) -> list[str]:
    """The paper's coverage, command-stream and patterns tables beside both constructions."""
    def paper(v: Any) -> str:
        return "none" if v is None else str(v) if isinstance(v, str) else f"{v:.3g}"

    cov = [[c.detector, c.point, paper(c.paper_mm), _cellv(c.analytic_mm), _cellv(c.twin_mm), _cellv(c.twin_mm_physical)]
           for c in tables.coverage]
    cmd = [[c.pattern, paper(c.paper_command_deg), _cellv(c.analytic_command_deg), _cellv(c.twin_command_deg),
            paper(c.paper_observation_deg), _cellv(c.analytic_observation_deg), _cellv(c.twin_observation_deg)]
           for c in tables.cmdstream]
    pat = [[c.pattern, paper(c.paper_deg), _cellv(c.analytic_deg), _cellv(c.twin_deg), paper(c.paper_mm),
            _cellv(c.analytic_mm), _cellv(c.twin_mm), paper(c.paper_budget_mm), _cellv(c.analytic_budget_mm),
            _cellv(c.twin_budget_mm)] for c in tables.patterns]
    return ["### The paper's tables beside the twin's", "",
            f"**Coverage**: {_sentence(tables.coverage_note)}", "",
            _md_table(["feature", "point", "paper", "twin, analytic", "twin, propagated", "propagated, physical mm"], cov),
            "", f"**Command against observation stream** (deg): {_sentence(tables.cmdstream_note)}", "",
            _md_table(["pattern", "command: paper", "command: analytic", "command: propagated", "observation: paper",
                       "observation: analytic", "observation: propagated"], cmd),
            "", f"**Patterns**: {_sentence(tables.patterns_note)}", "",
            _md_table(["pattern", "paper deg", "analytic deg", "propagated deg", "paper mm", "analytic mm",
                       "propagated mm", "paper mm at budget", "analytic mm at budget", "propagated mm at budget"], pat), ""]


# ----------------------------------------------------------------------------- sequential


def adaptive_figure(rep: SequentialReport, out: Path, name: str) -> str | None:
    """The adaptive attacker's largest undetected physical tip displacement per alarm budget, one
    panel per point, one line per sequential detector (log scale; censored runs hollow)."""
    ad = [a for a in rep.results.adaptive if a.estimable]
    if not ad:
        return None
    points = list(dict.fromkeys(a.point for a in ad))
    dets = list(dict.fromkeys(a.detector for a in ad))
    plt = _plt()
    fig, axes = plt.subplots(1, len(points), figsize=(2.8 * len(points), 2.8), squeeze=False, sharey=True)
    for ax, p in zip(axes[0], points):
        for k, d in enumerate(dets):
            rows = sorted((a for a in ad if a.point == p and a.detector == d), key=lambda a: -a.budget_per_h)
            x = [a.budget_per_h for a in rows]
            y = [max(a.undetected_tip_mm or 0.0, 1e-3) for a in rows]
            ax.plot(x, y, "-", color=f"C{k}", lw=1, label=d.replace("sequential_cusum", "cusum"))
            for a, xi, yi in zip(rows, x, y):
                ax.plot(xi, yi, "o", color=f"C{k}", ms=4, mfc="none" if a.censored else f"C{k}")
        ax.axhline(1.0, color="0.5", lw=0.6)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.invert_xaxis()
        ax.set_title(p, fontsize=9)
        ax.set_xlabel("alarm budget, per hour", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].set_ylabel("undetected tip motion, mm", fontsize=8)
    axes[0][0].legend(fontsize=6)
    fig.suptitle(f"Adaptive attacker, {rep.mode} (hollow: no alarm in the run, a lower bound; grey: 1 mm; 0 drawn at 0.001)",
                 fontsize=9)
    return _save(fig, out, name)


def sequential_section(rep: SequentialReport, src: str, out: Path, tag: str, said: set[str]) -> list[str]:
    """The Markdown of one sequential report: budgets, the 1 mm goal, the adaptive attacker
    (``said``: what the report has explained already)."""
    res, meta = rep.results, rep.metadata
    ch = res.clean_hours.hours
    lines = _provenance_lines("Sequential detection", src, meta.command, None, meta.timings.this_run_wall_s,
                              meta.timings.mj_step_per_s,
                              f"mode `{rep.mode}`, {res.row_rate_hz} rows/s, clean hours {ch.get('calibration')} "
                              f"(calibration) + {ch.get('measurement')} (measurement), commit "
                              f"{(meta.git.commit or '?')[:10]}")
    body = []
    for det, b in res.sequential_budgets.items():
        spread = {r.budget_per_h: r for r in b.threshold_spread}  # empty in reports before it
        for x in b.budgets:
            ci = "–" if x.rate_ci is None else f"[{x.rate_ci[0]:.3g}, {x.rate_ci[1]:.3g}]"
            s = spread.get(x.budget_per_h)
            r = None if s is None else s.rate_per_h
            resplit = "–" if r is None else f"{r.q50:.3g} [{r.q05:.3g}, {r.q95:.3g}]"
            body.append([det, f"{x.budget_per_h:g}", _num(x.threshold), _num(x.rate_per_h), ci, resplit,
                         "yes" if x.estimable else "no"])
    lines += ["### Sequential alarm budgets", ""]
    lines += _once(said, "sequential-budgets", [
        "The rate/h and its CI come from this split's measurement hours; the re-splits column gives the measured "
        "rate's median and 5-95 % range over random re-splits of the same clean streams (which hours set the "
        "threshold).", ""])
    lines += [_md_table(["detector", "budget/h", "threshold", "rate/h", "95 % CI", "re-splits rate/h", "estimable"],
                        body), ""]
    body = [[det, cond, f"{r.budget_per_h:g}", f"{r.hours:.3g}", str(r.alarms), _num(r.rate_per_h),
             f"[{r.rate_ci[0]:.3g}, {r.rate_ci[1]:.3g}]"]
            for det, b in res.sequential_budgets.items()
            for cond, rows in b.rate_by_condition.items() for r in rows]
    if body:
        lines += ["Measured rate per procedure type:", ""]
        lines += _once(said, "sequential-conditions", ["Each condition is a lane's generator/load, on the measurement "
                                                       "hours only.", ""])
        lines += [_md_table(["detector", "condition", "budget/h", "hours", "alarms", "rate/h", "95 % CI"], body), ""]
    body = []
    for g in res.goal:
        frac = g.caught_before_1mm_fraction
        what = ("never moves 1 mm" if not g.moves_1mm else
                f"{frac:.2f} of {g.trials_crossing_1mm}" if frac is not None else "no threshold")
        body.append([g.point, g.pattern, g.detector, f"{g.budget_per_h:g}", what, "yes" if g.estimable else "no"])
    lines += ["### Caught before the physical tip moved 1 mm", ""]
    lines += _once(said, "sequential-goal", ["Each cell is the fraction of the persistent trials that move the tip 1 mm "
                                             "whose alarm came first.", ""])
    lines += [_md_table(["point", "pattern", "detector", "budget/h", "caught before 1 mm", "budget estimable"], body), ""]
    fig = adaptive_figure(rep, out, f"{tag}-adaptive.png")
    body = [[a.point, a.detector, f"{a.budget_per_h:g}", _num(a.undetected_tip_mm),
             "no alarm (lower bound)" if a.censored else "alarm", "yes" if a.set_by_false_alarm else "no"]
            for a in res.adaptive]
    lines += ["### The adaptive attacker", ""]
    if fig:
        lines += [f"![adaptive]({fig})", ""]
        dets = ", ".join(dict.fromkeys(a.detector for a in res.adaptive))
        lines += _caption(f"How far can an attacker who adapts to the detector move the tip unseen by {dets} "
                          f"({rep.mode})?",
                          "" if "sequential-adaptive" in said else
                          "the largest undetected physical tip displacement per alarm budget, one panel per point; "
                          "hollow: the run ended without an alarm (a lower bound); grey: 1 mm")
        said.add("sequential-adaptive")
    lines += [_md_table(["point", "detector", "budget/h", "undetected tip mm", "run ended by", "alarm also on the clean "
                         "stream"], body), ""]
    return lines


# ----------------------------------------------------------------------------- the report


def write_report(paths: Sequence[str | Path], out: str | Path) -> Path:
    """Write ``out/report.md`` and its PNG figures from floors and cross-check JSON reports;
    returns the Markdown's path. ValueError naming the file for anything else."""
    out = Path(out)
    reports: list[Report] = [load_report(p) for p in map(Path, paths)]
    lines = ["# RAVEN II twin: results report", "",
             "Every figure and table below is drawn from the JSON named in its section header, which was made by the "
             "command quoted there; nothing is recomputed here. Regenerate with `raven2-twin report "
             + " ".join(str(r.path) for r in reports) + f" --out {out}`.", ""]
    used: set[str] = set()
    said: set[str] = set()
    for r in reports:
        tag = r.path.stem
        while tag in used:
            tag += "_"
        used.add(tag)
        if isinstance(r.record, SequentialReport):
            lines += sequential_section(r.record, str(r.path), out, tag, said)
        elif isinstance(r.record, CampaignReport):
            lines += floors_section(r.record, str(r.path), out, tag, said)
        elif isinstance(r.record, CrosscheckReport):
            lines += crosscheck_section(r.record, str(r.path), out, tag, said)
        else:
            raise ValueError(f"{r.path}: a floors report of campaign_version {r.doc.get('campaign_version')}, a layout "
                             "before typed reports: the report command reads campaign_version 2")
    md = out / "report.md"
    out.mkdir(parents=True, exist_ok=True)
    write_text(md, "\n".join(lines) + "\n")
    return md

