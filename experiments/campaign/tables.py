"""Text tables of a campaign report: floors, alarm budgets, controls (terminal and README)."""

from __future__ import annotations

from typing import Any

from detectors.evaluation import FLOOR_LEVEL
from experiments.records import CONTROLS, Bound, CampaignReport, ControlAUC, DetectorControls, Floor, Row

#: A floor's bound as the README's Markdown marks it.
_HTML_MARK = {Bound.EXACT: "", Bound.ABOVE: "&gt; ", Bound.AT_MOST: "&le; "}


def _num(x: float | None) -> str:
    return "?" if x is None else f"{x:.3g}"


def as_report(report: CampaignReport | dict[str, Any]) -> CampaignReport:
    """``report`` typed: a CampaignReport as it is, a floors JSON document (as read from a file) through
    ``CampaignReport.from_json``."""
    return report if isinstance(report, CampaignReport) else CampaignReport.from_json(report)


def bracket_text(f: Floor, axis: str) -> str:
    """A bracket's two ends on ``axis`` (``nominal_deg`` or one of experiments.records.FLOOR_AXES):
    ``[0.811, 53.9]``."""
    return f"[{_num(getattr(f, axis))}, {_num(f.upper(axis))}]"


def value_text(f: Floor, axis: str = "deg") -> str:
    """A floor's value on ``axis`` with its bound's mark (``<= x``, ``> x``), a bracket as
    ``[lo, hi]``; ``none`` without a bound."""
    if f.bound is None:
        return "none"
    if f.bracket:
        return bracket_text(f, axis)
    mark = "" if f.bound is Bound.EXACT else f"{f.bound.value} "
    return f"{mark}{_num(getattr(f, axis))}"


def floor_text(f: Floor) -> str:
    """A floor as text: ``0.012° / 0.018 mm / 0.019 mm phys``, bounds as ``<= x`` or ``> x``, a
    bracket across a jump as ``[0.811, 53.9]°`` on each axis."""
    if f.bound is None:
        return "none"
    return f"{value_text(f, 'deg')}° / {value_text(f, 'mm')} mm / {value_text(f, 'mm_physical')} mm phys"


def cell(row: Row | None) -> str:
    """A floors-table cell: the sustained floor, and the first crossing where it differs."""
    if row is None:
        return "-"
    if not row.evaluated:
        return {"not run": "not run", "not applicable": "n/a"}.get(row.status, row.status)
    text = floor_text(row.floor)
    first = row.floor_first
    if first.nominal_deg != row.floor.nominal_deg:
        if first.bracket:
            text += f" (first {bracket_text(first, 'deg')}°)"
        else:
            mark = "" if first.bound is Bound.EXACT else ("None" if first.bound is None else first.bound.value)
            text += f" (first {mark}{_num(first.deg)}°)"
    return text


def op_cell(row: Row | None) -> str:
    """Floors at each alarm budget (deg; n/e = not estimable)."""
    if row is None or not row.evaluated:
        return cell(row)
    parts = []
    for op in row.operating_points:
        if not op.estimable:
            v = "n/e"
        elif op.floor.bracket:
            v = f"{bracket_text(op.floor, 'deg')}°"
        else:
            mark = "" if op.floor.bound is Bound.EXACT else ("None" if op.floor.bound is None else op.floor.bound.value)
            v = f"{mark}{_num(op.floor.deg)}°"
        parts.append(f"{op.budget_per_h:g}:{v}")
    return " ".join(parts)


def _table(title: str, header: list[str], body: list[list[str]]) -> str:
    width = [max(len(r[i]) for r in [header, *body]) for i in range(len(header))]
    line = lambda r: "  ".join(c.ljust(w) for c, w in zip(r, width))  # noqa: E731
    return "\n".join([title, line(header), "  ".join("-" * w for w in width), *(line(r) for r in body)])


def _row(rows: list[Row], stream: str, det: str, point: str, pattern: str) -> Row | None:
    return next((r for r in rows if (r.stream, r.detector, r.point, r.pattern) == (stream, det, point, pattern)), None)


def format_table(report: CampaignReport | dict[str, Any]) -> str:
    """The paper-style tables: per stream, rows point x pattern, columns detectors, cells the
    sustained floor in deg of realised reported deviation / mm at the tip (Jacobian) / mm of
    physical tip motion; then the floors at each alarm budget, the budgets and the controls."""
    rep = as_report(report)
    res, cfg = rep.results, rep.config
    rows = res.rows
    out = []
    dets = list(cfg.detectors)
    for stream in cfg.streams:
        body, ops = [], []
        for point in res.points_evaluated:
            for pattern in cfg.patterns:
                body.append([point, pattern, *(cell(_row(rows, stream, d, point, pattern)) for d in dets)])
                ops.append([point, pattern, *(op_cell(_row(rows, stream, d, point, pattern)) for d in dets
                                              if d != "slow_path")])
        out.append(_table(f"Detection floors, {stream} stream (sustained AUC >= {FLOOR_LEVEL:g}; realised reported "
                          "deviation / tip mm / physical tip mm; <= and > mark the grid's edges, [lo, hi] a bracket "
                          "across a jump of the realised deviation, docs/floors.md)",
                          ["point", "pattern", *dets], body))
        out.append(_table(f"Floors at alarm budgets, {stream} stream (alarms/h: floor; n/e = not estimable)",
                          ["point", "pattern", *[d for d in dets if d != "slow_path"]], ops))
    header, rows_b = budget_rows(res.alarm_budgets)
    if rows_b:
        out.append(_table("Alarm budgets (threshold on calibration hours; false alarms measured on measurement hours; "
                          "Clopper-Pearson 95 %, and the cluster bootstrap's where the report has it)", header, rows_b))
    if any(c.cells is not None for c in res.controls.values()):
        pooled, cells = control_rows(res.controls)
        out.append(_table("Negative controls, pooled (observation stream; verdict: the control's 95 % interval holds "
                          "0.5 and the attacked AUC lies outside it)", CONTROL_HEADER, pooled))
        out.append(_table("Negative controls per cell (AUC [95 % CI] verdict)", CELL_HEADER, cells))
    else:
        ctl = []
        for det, c in res.controls.items():
            for name in CONTROLS:
                e = getattr(c, name)
                ci = "-" if e.ci is None or e.ci[0] is None else f"[{e.ci[0]:.3f}, {e.ci[1]:.3f}]"
                verdict = ("pass" if e.passes else "FAIL") if e.retrained else "-"
                ctl.append([det, name, f"{e.auc:.3f}", ci, "yes" if e.retrained else "no", verdict])
            ctl.append([det, "attacked", f"{c.attacked.auc:.3f}", "-", "no", "-"])
        if ctl:
            out.append(_table("Negative controls (observation stream, every point and pattern pooled)",
                              ["detector", "control", "AUC", "95 % CI", "retrained", "within 0.05 of 0.5"], ctl))
    t, meta = rep.metadata.timings, rep.metadata
    out.append(f"Data generation {t.data_generation_s:.1f} s; this run {t.this_run_wall_s:.1f} s wall; "
               f"{len(meta.resumed)} stage(s) resumed from {meta.output}")
    return "\n\n".join(out)


def readme_table(report: CampaignReport | dict[str, Any], stream: str = "observation") -> str:
    """The README's floors table (markdown) from a report: sustained floors, deg / mm / physical mm."""
    rep = as_report(report)
    cfg = rep.config
    rows: dict[tuple[str, str, str, str], Row] = {}
    for r in rep.rows:
        rows.setdefault((r.stream, r.detector, r.point, r.pattern), r)  # the first, as _row finds it
    # a detector the campaign did not run on this stream at all (the full-rate ones, which run in
    # sequential and monitor) gets a line under the table instead of a column of "not run"
    statuses: dict[str, set[str]] = {}
    for r in rep.rows:
        if r.stream == stream:
            statuses.setdefault(r.detector, set()).add(r.status)
    unrun = [d for d in cfg.detectors if d != "slow_path" and statuses.get(d) == {"not run"}]
    dets = [d for d in cfg.detectors if d != "slow_path" and d not in unrun]
    names = {"lstm": "LSTM fast path", "torque_motion": "torque-to-motion", "tracking": "tracking error",
             "tracking_raw": "raw tracking error (trivial)", "control_law": "control law"}
    lines = ["| point | pattern | " + " | ".join(names.get(d, d) for d in dets) + " |",
             "|---|---|" + "---|" * len(dets)]
    for point in rep.results.points_evaluated:
        for pattern in cfg.patterns:
            cells = []
            for d in dets:
                r = rows.get((stream, d, point, pattern))
                if r is None or not r.evaluated:
                    cells.append("-" if r is None else r.status)
                    continue
                f = r.floor
                if f.bracket:
                    cells.append(" / ".join(bracket_text(f, a) for a in ("deg", "mm", "mm_physical")))
                else:
                    cells.append(f"{_HTML_MARK[f.bound]}{_num(f.deg)} / {_num(f.mm)} / {_num(f.mm_physical)}")
            lines.append(f"| {point} | {pattern} | " + " | ".join(cells) + " |")
    if unrun:
        notes = sorted({r.note for r in rep.rows if r.stream == stream and r.detector in unrun and r.note})
        lines += ["", f"Not run on the {stream} stream: {', '.join(unrun)}" + (f" ({'; '.join(notes)})" if notes else "") + "."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m experiments.campaign REPORT.json``: print the README's floors table."""
    from experiments.jsonio import table_main

    return table_main(argv, "python -m experiments.campaign REPORT.json", readme_table)


#: Columns of the pooled controls table (``control_rows``).
CONTROL_HEADER = ["detector", "control", "AUC", "95 % CI", "retrained", "attacked AUC [95 % CI]", "verdict"]
#: Columns of the per-cell controls table (``control_rows``).
CELL_HEADER = ["detector", "cell", "attacked", *CONTROLS]


def _ci_text(e: ControlAUC) -> str:
    return "-" if e.ci is None or e.ci[0] is None or e.ci[1] is None else f"[{e.ci[0]:.3f}, {e.ci[1]:.3f}]"


def _entry_text(e: ControlAUC, verdict: bool = True) -> str:
    """``0.441 [0.287, 0.637] pass``: a control's AUC, interval and (``verdict``) verdict."""
    auc = "?" if e.auc is None else f"{e.auc:.3f}"
    return f"{auc} {_ci_text(e)}" + (f" {e.verdict}" if verdict and e.verdict else "")


def budget_rows(alarm_budgets: dict[str, list[Any]]) -> tuple[list[str], list[list[str]]]:
    """The alarm budgets as table rows (header, rows): threshold, decisions on both sides, expected
    and measured false alarms, the rate with its Clopper-Pearson interval and, when any budget has
    one (reports since issue 23), its cluster-bootstrap interval."""
    clustered = any(b.cluster_ci is not None for bs in alarm_budgets.values() for b in bs)
    header = ["stream/detector", "budget/h", "threshold", "calibration decisions", "decisions", "expected", "alarms",
              "rate/h", "95 % CI", *(["cluster 95 % CI"] if clustered else []), "estimable"]
    rows = []
    for key, budgets in alarm_budgets.items():
        for b in budgets:
            ci = "-" if b.rate_ci is None else f"[{b.rate_ci[0]:.3g}, {b.rate_ci[1]:.3g}]"
            cl = "-" if b.cluster_ci is None else f"[{b.cluster_ci[0]:.3g}, {b.cluster_ci[1]:.3g}]"
            rows.append([key, f"{b.budget_per_h:g}", _num(b.threshold), str(b.calibration_decisions), str(b.clean_decisions),
                         f"{b.expected_exceedances:.3g}", "-" if b.exceedances is None else str(b.exceedances),
                         _num(b.rate_per_h), ci, *([cl] if clustered else []), "yes" if b.estimable else "no"])
    return header, rows


def control_rows(controls: dict[str, DetectorControls]) -> tuple[list[list[str]], list[list[str]]]:
    """The controls of a report written with verdicts (issue 23) as table rows: pooled
    (CONTROL_HEADER) and per cell (CELL_HEADER); the terminal and Markdown reports share them."""
    pooled, cells = [], []
    for det, c in controls.items():
        for name in CONTROLS:
            e = getattr(c, name)
            pooled.append([det, name, "?" if e.auc is None else f"{e.auc:.3f}", _ci_text(e),
                           "yes" if e.retrained else "no", _entry_text(c.attacked), e.verdict or "-"])
        for cell, got in (c.cells or {}).items():
            cells.append([det, cell, _entry_text(got["attacked"], False),
                          *(_entry_text(got[n]) if n in got else "-" for n in CONTROLS)])
    return pooled, cells
