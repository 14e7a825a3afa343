"""Typed result records of the campaign, read and written once: ``Floor`` (with its ``Bound``),
``OperatingPoint`` and ``Row``, each with ``to_json`` / ``from_json`` that give back the JSON the
campaign writes key for key (so every committed report reads and re-writes unchanged); and
``load_report(path)``, the one reader of a floors, crosscheck or sequential JSON, which keeps the
run's metadata (timings, paths, what was resumed) apart from its results.

Schema: ``SCHEMA_VERSION`` of these records; a campaign report states its layout in
``campaign_version`` (experiments.campaign.config.CAMPAIGN_VERSION).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

#: Version of the records' JSON layout (rows and operating points of campaign_version 2).
SCHEMA_VERSION = 1
#: Report kinds ``load_report`` reads.
KINDS: tuple[str, ...] = ("floors", "crosscheck", "sequential")
#: Top-level keys of a report that describe the run, not its results (they differ between two runs
#: of the same configuration).
RUN_METADATA: tuple[str, ...] = ("timings", "resumed", "computed", "output", "git", "campaign_timings", "wall_s")


class Bound(StrEnum):
    """Where a floor lies on the magnitude grid (detectors.evaluation.grid_floor)."""

    #: a crossing inside the grid
    EXACT = "="
    #: at or below the grid's first magnitude (the value is that magnitude)
    AT_MOST = "<="
    #: above the grid's last magnitude (the value is that magnitude; the level is not held)
    ABOVE = ">"


class RatioKind(StrEnum):
    """What a cross-check ratio (twin floor over analytic floor) is; the value is the JSON's text."""

    #: both floors found: the ratio is a number
    EXACT = "="
    #: the twin's floor is at or below the grid's first magnitude: the ratio is an upper bound
    AT_MOST = "<="
    #: the analytic floor is at or below the grid's first magnitude: the ratio is a lower bound
    AT_LEAST = ">="
    #: no ratio can be stated
    UNDETERMINED = "undetermined"
    #: only the analytic construction reaches a floor on the grid
    TWIN_NONE = "twin never reaches the floor on the grid (the analytic one does)"
    #: only the twin reaches a floor on the grid
    ANALYTIC_NONE = "the analytic construction never reaches the floor on the grid (the twin does)"
    #: a cross-check of recorded logs: the twin cannot propagate an injection through them
    NO_TWIN = ("no twin floor: the twin cannot propagate an injection through a log it did not simulate (the analytic "
               "construction is all a recorded log allows)")


def _bound(text: str | None) -> Bound | None:
    return None if text is None else Bound(text)


#: A floor's axes, in the order a row writes them after the bound and the nominal value.
FLOOR_AXES: tuple[str, ...] = ("deg", "mm", "mm_physical")


@dataclass(frozen=True)
class Floor:
    """A floor on every axis: the nominal grid (deg) with its ``bound``, the realised reported
    deviation (deg), the tip through the Jacobian (mm) and the physical tip motion (mm); all None
    when there is no floor to state (a row not evaluated, a budget not estimable)."""

    bound: Bound | None = None
    nominal_deg: float | None = None
    deg: float | None = None
    mm: float | None = None
    mm_physical: float | None = None

    @property
    def found(self) -> bool:
        """Whether the floor was evaluated (it has a bound)."""
        return self.bound is not None

    def to_json(self, prefix: str, order: str = "evaluated") -> dict[str, Any]:
        """The ``prefix_*`` keys of a row: ``evaluated`` order (bound, nominal, axes) as an
        evaluated row writes them, ``placeholder`` order (axes, nominal, bound) as a row or budget
        written before evaluation has them."""
        axes = {f"{prefix}_{a}": getattr(self, a) for a in FLOOR_AXES}
        head = {f"{prefix}_bound": None if self.bound is None else self.bound.value, f"{prefix}_nominal_deg": self.nominal_deg}
        if order == "evaluated":
            return {**head, **axes}
        return {**axes, f"{prefix}_nominal_deg": self.nominal_deg, f"{prefix}_bound": head[f"{prefix}_bound"]}

    @classmethod
    def from_json(cls, d: dict[str, Any], prefix: str) -> Floor:
        """The floor under ``prefix`` in a row or operating point (missing axes read as None)."""
        return cls(_bound(d.get(f"{prefix}_bound")), d.get(f"{prefix}_nominal_deg"),
                   *(d.get(f"{prefix}_{a}") for a in FLOOR_AXES))


#: Keys of an operating point before its floor, in the order the campaign writes them.
_OP_KEYS = ("budget_per_h", "threshold", "clean_decisions", "calibration_decisions", "exceedances", "expected_exceedances",
            "rate_per_h", "rate_ci", "estimable", "reason", "detection_rate")


@dataclass(frozen=True)
class OperatingPoint:
    """One alarm budget of a row: the threshold set on clean calibration hours, the false alarms
    measured on clean measurement hours, and (when estimable) the detection rate per magnitude and
    the floor at that budget."""

    budget_per_h: float
    threshold: float | None
    clean_decisions: int
    calibration_decisions: int
    exceedances: int | None
    expected_exceedances: float
    rate_per_h: float | None
    rate_ci: list[float] | None
    estimable: bool
    reason: str
    detection_rate: list[float] | None = None
    floor: Floor = field(default_factory=Floor)

    def to_json(self) -> dict[str, Any]:
        """The campaign's JSON of this budget, key for key."""
        rate_ci = None if self.rate_ci is None else list(self.rate_ci)
        head = {k: getattr(self, k) for k in _OP_KEYS}
        head["rate_ci"] = rate_ci
        return {**head, **self.floor.to_json("floor", "placeholder")}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> OperatingPoint:
        """Inverse of ``to_json``."""
        return cls(**{k: d[k] for k in _OP_KEYS}, floor=Floor.from_json(d, "floor"))


#: Keys of a row, in the order the campaign writes them: identity, curve, then floors and interval.
_ROW_ID = ("point", "pattern", "joint", "stream", "detector", "status", "note")
_ROW_CURVE = ("magnitudes_deg", "auc", "auc_curve", "realised_deg_median", "realised_mm_median", "physical_mm_median",
              "n_pos", "n_neg")
_ROW_CI = ("ci_deg", "ci_none_fraction", "ci_sessions")


@dataclass(frozen=True)
class Row:
    """One (point, pattern, stream, detector) row of a campaign: the AUC per magnitude level with
    the level's realised medians, the sustained and first floors, the bootstrap interval of the
    sustained floor (realised deg), and the alarm budgets. ``status`` ``ok`` when evaluated,
    otherwise why not (``note``); ``mode`` the campaign's, once the report is assembled."""

    point: str
    pattern: str
    joint: int
    stream: str
    detector: str
    status: str
    note: str
    magnitudes_deg: list[float]
    auc: list[float]
    auc_curve: list[list[float]]
    realised_deg_median: list[float]
    realised_mm_median: list[float]
    physical_mm_median: list[float]
    n_pos: list[int]
    n_neg: int
    floor: Floor
    floor_first: Floor
    ci_deg: list[float | None]
    ci_none_fraction: float | None
    ci_sessions: int
    operating_points: list[OperatingPoint]
    mode: str | None = None

    @property
    def evaluated(self) -> bool:
        """Whether the row was evaluated (``status`` ``ok``)."""
        return self.status == "ok"

    def to_json(self) -> dict[str, Any]:
        """The campaign's JSON of this row, key for key (an unevaluated row keeps its short layout)."""
        out = {k: getattr(self, k) for k in _ROW_ID + _ROW_CURVE}
        if self.evaluated:
            out.update(self.floor.to_json("floor"))
            out.update(self.floor_first.to_json("floor_first"))
        else:
            out.update(self.floor.to_json("floor", "placeholder"))
            out.update({"floor_first_deg": self.floor_first.deg,
                        "floor_first_bound": None if self.floor_first.bound is None else self.floor_first.bound.value})
        out.update({k: getattr(self, k) for k in _ROW_CI})
        out["operating_points"] = [op.to_json() for op in self.operating_points]
        if self.mode is not None:
            out["mode"] = self.mode
        return out

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Row:
        """Inverse of ``to_json``."""
        return cls(**{k: d[k] for k in _ROW_ID + _ROW_CURVE + _ROW_CI}, floor=Floor.from_json(d, "floor"),
                   floor_first=Floor.from_json(d, "floor_first"),
                   operating_points=[OperatingPoint.from_json(o) for o in d["operating_points"]], mode=d.get("mode"))


def kind_of(doc: dict[str, Any], path: str | Path) -> str:
    """``floors``, ``crosscheck`` or ``sequential``: the report's ``kind``, or what its keys show in
    a report written before reports named their kind; ValueError otherwise."""
    kind = doc.get("kind")
    if kind is None:
        kind = "crosscheck" if "analytic_rows" in doc else "floors" if {"rows", "config", "alarm_budgets"} <= set(doc) \
            else None
    if kind is None and {"goal", "adaptive", "sequential_budgets"} <= set(doc):
        kind = "sequential"
    if kind not in KINDS:
        raise ValueError(f"{path}: not a floors, crosscheck or sequential report (expected the JSON that 'raven2-twin "
                         f"floors', 'crosscheck' or 'sequential' writes, with a 'kind' or 'rows' and 'config')")
    return kind


@dataclass(frozen=True)
class Report:
    """A report as read: its ``kind``, the JSON as written, its ``results`` apart from the run's
    ``metadata``, and, for a floors report of the current layout, its ``rows`` typed."""

    path: Path
    kind: str
    doc: dict[str, Any]  #: the report as written
    rows: list[Row] | None = None

    @property
    def results(self) -> dict[str, Any]:
        """The report without the run's metadata: what two runs of one configuration share."""
        return {k: v for k, v in self.doc.items() if k not in RUN_METADATA}

    @property
    def metadata(self) -> dict[str, Any]:
        """The run's metadata (``RUN_METADATA`` keys present)."""
        return {k: v for k, v in self.doc.items() if k in RUN_METADATA}


def load_report(path: str | Path) -> Report:
    """Read a floors, crosscheck or sequential JSON (ValueError naming the file for anything else)."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{p}: cannot read a JSON report ({exc})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{p}: not a JSON report (a {type(doc).__name__}, expected an object)")
    kind = kind_of(doc, p)
    rows = [Row.from_json(r) for r in doc["rows"]] if kind == "floors" and doc.get("campaign_version", 0) >= 2 else None
    return Report(p, kind, doc, rows)
