"""The cross-check as text: floors and ratios as cells, the terminal table and the README's
table (``python -m experiments.crosscheck RESULTS.json``)."""

from __future__ import annotations

from typing import Any

from experiments.campaign.runner import REPORTED_STREAM
from experiments.crosscheck.record import CrosscheckReport, CrosscheckRow, Explanation, enum_of
from experiments.records import Bound, RatioKind


def floor_text(value: float | None, bound: Bound | str | None, marks: dict[str, str] | None = None) -> str:
    """A floor as text: ``none`` never reached on the grid, ``-`` no row, ``<= x`` at the grid's
    first magnitude (``marks`` maps the bounds to other marks, e.g. HTML entities)."""
    m = {"<=": "<= ", ">=": ">= "} | (marks or {})
    return "none" if bound == ">" else "-" if value is None else m.get(str(bound or "="), "") + f"{value:.3g}"


def ratio_text(row: CrosscheckRow | Explanation | dict[str, Any], key: str = "ratio", marks: dict[str, str] | None = None
               ) -> str:
    """A cross-check row's (or explanation's) ratio ``key`` (``ratio`` or ``ratio_nominal``) as
    text: the number (a bound marked), or which side never reaches a floor. ``row`` may be the JSON
    of either (experiments.report reads the report's JSON)."""
    if isinstance(row, CrosscheckRow | Explanation):
        value, kind = row.ratio_on(key)
    else:
        value, kind = row[key], enum_of(RatioKind, row[f"{key}_kind"], f"{key}_kind")
    if value is None:
        return {RatioKind.ANALYTIC_NONE: "analytic: none", RatioKind.TWIN_NONE: "twin: none"}.get(kind, "-")
    return floor_text(value, kind.value if kind in (RatioKind.AT_MOST, RatioKind.AT_LEAST) else "=", marks)


def _floor_cells(r: CrosscheckRow, marks: dict[str, str] | None = None) -> list[str]:
    """Both floors on both axes and both ratios: analytic deg, twin deg, ratio, analytic injected,
    twin injected, ratio injected."""
    a, t = r.analytic, r.twin
    return [floor_text(a.deg, a.bound, marks), floor_text(t.deg, t.bound, marks), ratio_text(r, "ratio", marks),
            floor_text(a.nominal_deg, a.bound, marks), floor_text(t.nominal_deg, t.bound, marks),
            ratio_text(r, "ratio_nominal", marks)]


def format_crosscheck(report: CrosscheckReport) -> str:
    """The cross-check as a terminal table (observation and command streams)."""
    rows = [[r.point, r.pattern, r.stream, r.detector, *_floor_cells(r)] for r in report.rows]
    header = ["point", "pattern", "stream", "detector", "analytic deg", "twin deg", "twin/analytic", "analytic injected",
              "twin injected", "twin/analytic injected"]
    width = [max(len(x[i]) for x in [header, *rows]) for i in range(len(header))]
    lines = [f"Cross-check: the paper's analytic floors against the twin's propagated floors (sustained AUC >= "
             f"{report.results.floor_level:g}, deg of realised reported deviation and deg injected; source "
             f"{report.results.source})",
             "  ".join(h.ljust(w) for h, w in zip(header, width)), "  ".join("-" * w for w in width)]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, width)) for r in rows]
    t = report.metadata.timings
    lines.append(f"this run {t.this_run_wall_s:.1f} s wall (campaign {t.campaign_this_run_wall_s:.1f} s, "
                 f"identification {t.identification_s:.1f} s, analytic windows {t.analytic_windows_s:.1f} s, "
                 f"evaluation {t.analytic_evaluation_s:.1f} s)")
    return "\n".join(lines)


def readme_table(report: CrosscheckReport | dict[str, Any], stream: str = REPORTED_STREAM) -> str:
    """The README's cross-check table (markdown): the rows of ``stream`` where either construction
    has a floor, both floors on both axes and their ratios (``report`` or its JSON)."""
    html = {"<=": "&le; ", ">=": "&ge; "}
    lines = ["| point | pattern | detector | analytic, realised deg | twin, realised deg | ratio | analytic, injected deg "
             "| twin, injected deg | ratio |", "|---|---|---|---|---|---|---|---|---|"]
    if not isinstance(report, CrosscheckReport):  # the JSON, as ``python -m`` and experiments.reports.load_report give it
        report = CrosscheckReport.from_json(report)
    for r in report.rows:
        if r.stream != stream or (r.analytic.bound == Bound.ABOVE and r.twin.bound == Bound.ABOVE):
            continue
        lines.append(f"| {r.point} | {r.pattern} | {r.detector} | " + " | ".join(_floor_cells(r, html)) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m experiments.crosscheck RESULTS.json``: print the README's cross-check table."""
    from experiments.jsonio import table_main

    return table_main(argv, "python -m experiments.crosscheck RESULTS.json", readme_table)
