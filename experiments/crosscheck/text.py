"""The cross-check as text: floors and ratios as cells, the terminal table and the README's
table (``python -m experiments.crosscheck RESULTS.json``)."""

from __future__ import annotations

from typing import Any

from experiments.campaign.runner import REPORTED_STREAM
from experiments.crosscheck.record import CrosscheckReport, CrosscheckRow, Explanation, enum_of
from experiments.records import Bound, Floor, RatioKind


def floor_text(value: float | None, bound: Bound | str | None, marks: dict[str, str] | None = None) -> str:
    """A floor as text: ``none`` never reached on the grid, ``-`` no row, ``<= x`` at the grid's
    first magnitude (``marks`` maps the bounds to other marks, e.g. HTML entities)."""
    m = {"<=": "<= ", ">=": ">= "} | (marks or {})
    return "none" if bound == ">" else "-" if value is None else m.get(str(bound or "="), "") + f"{value:.3g}"


def bracket_floor_text(f: Floor, axis: str = "deg", marks: dict[str, str] | None = None) -> str:
    """A cross-check floor on ``axis`` (``deg`` or ``nominal_deg``): ``floor_text``, a bracket across
    a jump (Bound.IN_JUMP) as ``[lo, hi]``."""
    lo, hi = getattr(f, axis), f.upper(axis)
    if f.bracket and lo is not None and hi is not None:
        return f"[{lo:.3g}, {hi:.3g}]"
    return floor_text(lo, f.bound, marks)


def ratio_text(row: CrosscheckRow | Explanation | dict[str, Any], key: str = "ratio", marks: dict[str, str] | None = None
               ) -> str:
    """A cross-check row's (or explanation's) ratio ``key`` (``ratio`` or ``ratio_nominal``) as
    text: the number (a bound marked), a bracket ``[lo, hi]``, or which side never reaches a floor;
    a row's realised ratio with its interval (``ratio_ci``) as ``9.3 (CI 5.1-14)``. ``row`` may be
    the JSON of either (experiments.report reads the report's JSON)."""
    if isinstance(row, CrosscheckRow | Explanation):
        value, kind = row.ratio_on(key)
        upper = getattr(row, f"{key}_upper", None)
        ci = getattr(row, "ratio_ci", None) if key == "ratio" else None
    else:
        value, kind = row[key], enum_of(RatioKind, row[f"{key}_kind"], f"{key}_kind")
        upper, ci = row.get(f"{key}_upper"), row.get("ratio_ci") if key == "ratio" else None
    if value is None:
        return {RatioKind.ANALYTIC_NONE: "analytic: none", RatioKind.TWIN_NONE: "twin: none"}.get(kind, "-")
    if kind is RatioKind.BRACKET:  # an explanation keeps the lower end only
        text = f"[{value:.3g}, {upper:.3g}]" if upper is not None else f"bracket from {value:.3g}"
    else:
        text = floor_text(value, kind.value if kind in (RatioKind.AT_MOST, RatioKind.AT_LEAST) else "=", marks)
    if ci is None:
        return text
    lo, hi = ("none" if v is None else f"{v:.2g}" for v in ci)
    return f"{text} (CI {lo}-{hi})"


def _floor_cells(r: CrosscheckRow, marks: dict[str, str] | None = None) -> list[str]:
    """Both floors on both axes and both ratios: analytic deg, twin deg, ratio, analytic injected,
    twin injected, ratio injected."""
    a, t = r.analytic, r.twin
    return [bracket_floor_text(a, "deg", marks), bracket_floor_text(t, "deg", marks), ratio_text(r, "ratio", marks),
            bracket_floor_text(a, "nominal_deg", marks), bracket_floor_text(t, "nominal_deg", marks),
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
