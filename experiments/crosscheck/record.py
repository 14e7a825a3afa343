"""The cross-check's typed records (``raven2-twin crosscheck``'s JSON), read and written once.

``CrosscheckReport`` is the whole report: its ``results`` (what two runs of one configuration
share: floors, ratios, curves, tables, the analytic model) apart from its ``metadata`` (the
command, output paths, wall times, what was resumed). ``CrosscheckReport.from_json(doc).to_json()``
gives back ``doc`` key for key and value for value for every layout this code has written
(``CROSSCHECK_VERSION`` 1 and 2); a document that is not one raises ValueError naming the field.

Floors are experiments.records.Floor (bound an experiments.records.Bound), a ratio's kind an
experiments.records.RatioKind; the campaign's rows (the analytic side is scored by the campaign's
row code) are experiments.records.Row.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, fields
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

from detectors.evaluation import AlarmBudget
from experiments.jsonio import read_json
from experiments.records import Bound, Floor, RatioKind, Row
from twin.analytic import AnalyticModel, JointModel

if TYPE_CHECKING:
    from calibration.identify import Identification as CalibrationIdentification

#: Version of the cross-check report's layout: 1 without, 2 with the run's stage provenance
#: (top-level ``resumed`` and ``computed``, run metadata).
CROSSCHECK_VERSION = 2
#: The layouts ``CrosscheckReport.from_json`` reads.
READABLE_VERSIONS = (1, 2)
#: Keys inside the campaign's negative controls that are wall times (run metadata, not results).
CONTROL_TIMING_KEYS = ("seconds", "fit_seconds")

R = TypeVar("R")


def _object(d: object, where: str) -> dict[str, Any]:
    """``d`` checked to be a JSON object (ValueError naming ``where``)."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(d).__name__}")
    return d


def _keys(d: object, names: Iterable[str], where: str, optional: Iterable[str] = ()) -> dict[str, Any]:
    """``d`` checked to be a JSON object with exactly the keys ``names`` and any of ``optional``
    (keys written only when set; ValueError naming ``where``)."""
    d = _object(d, where)
    want, may = list(names), set(optional)
    if set(d) - may != set(want):
        missing, extra = [k for k in want if k not in d], [k for k in d if k not in want and k not in may]
        raise ValueError(f"{where}: " + "; ".join(([f"missing {missing}"] if missing else []) +
                                                   ([f"unexpected {extra}"] if extra else [])))
    return d


def _list(d: object, where: str) -> list[Any]:
    if not isinstance(d, list):
        raise ValueError(f"{where}: expected a JSON list, got {type(d).__name__}")
    return d


def _each(items: object, read: Callable[[Any, str], R], where: str) -> list[R]:
    return [read(x, f"{where}[{i}]") for i, x in enumerate(_list(items, where))]


def enum_of(kind: type[Enum], value: object, where: str) -> Any:
    """``kind(value)``, or ValueError naming ``where`` and the values the enum has."""
    try:
        return kind(value)
    except ValueError:
        raise ValueError(f"{where}: {value!r} is not a {kind.__name__} ({', '.join(repr(k.value) for k in kind)})") from None


def _bound(value: object, where: str) -> Bound | None:
    return None if value is None else enum_of(Bound, value, where)


def _bound_text(bound: Bound | None) -> str | None:
    return None if bound is None else bound.value


class _Plain:
    """A record whose JSON is its fields in order; enums as their values, records as their JSON."""

    def to_json(self) -> dict[str, Any]:
        """The record's JSON, key for key."""
        return {f.name: _value(getattr(self, f.name)) for f in fields(self)}  # type: ignore[arg-type]

    @classmethod
    def _read(cls, d: object, where: str, **typed: Any) -> Any:
        """``cls`` from ``d`` (exactly its fields' keys), with the ``typed`` fields already read."""
        d = _keys(d, [f.name for f in fields(cls)], where)  # type: ignore[arg-type]
        return cls(**{**d, **typed})


def _value(v: object) -> object:
    if isinstance(v, Enum):
        return v.value
    if isinstance(v, _Plain) or hasattr(v, "to_json"):
        return v.to_json()  # type: ignore[attr-defined]
    if isinstance(v, list):
        return [_value(x) for x in v]
    return v


# ----------------------------------------------------------------------------- rows


def _ratio_on(rec: CrosscheckRow | Explanation, axis: str) -> tuple[float | None, RatioKind]:
    if axis == "ratio":
        return rec.ratio, rec.ratio_kind
    if axis == "ratio_nominal":
        return rec.ratio_nominal, rec.ratio_nominal_kind
    raise ValueError(f"a cross-check row has the ratios 'ratio' and 'ratio_nominal', not {axis!r}")


@dataclass(frozen=True)
class CurveOperatingPoint(_Plain):
    """An alarm budget as a cross-check row shows it: whether it is estimable, the floor at that
    budget (``floor``: realised deg, tip mm, bound) and the detection rate per magnitude."""

    budget_per_h: float
    estimable: bool
    floor: Floor
    detection_rate: list[float] | None

    @classmethod
    def of(cls, op: Any) -> CurveOperatingPoint:
        """From a campaign row's experiments.records.OperatingPoint."""
        f = op.floor
        return cls(op.budget_per_h, op.estimable, Floor(f.bound, deg=f.deg, mm=f.mm, upper_deg=f.upper_deg,
                                                        upper_mm=f.upper_mm), op.detection_rate)

    def to_json(self) -> dict[str, Any]:
        return {"budget_per_h": self.budget_per_h, "estimable": self.estimable, "floor_deg": self.floor.deg,
                "floor_mm": self.floor.mm, "floor_bound": _bound_text(self.floor.bound), "detection_rate": self.detection_rate,
                **({"floor_upper_deg": self.floor.upper_deg, "floor_upper_mm": self.floor.upper_mm} if self.floor.bracket
                   else {})}

    @classmethod
    def from_json(cls, d: object, where: str = "operating point") -> CurveOperatingPoint:
        d = _keys(d, ("budget_per_h", "estimable", "floor_deg", "floor_mm", "floor_bound", "detection_rate"), where,
                  ("floor_upper_deg", "floor_upper_mm"))
        return cls(d["budget_per_h"], d["estimable"],
                   Floor(_bound(d["floor_bound"], f"{where}.floor_bound"), deg=d["floor_deg"], mm=d["floor_mm"],
                         upper_deg=d.get("floor_upper_deg"), upper_mm=d.get("floor_upper_mm")),
                   d["detection_rate"])


def _set(d: dict[str, Any]) -> dict[str, Any]:
    """The entries of ``d`` that are set (not None): keys written only when they say something, so
    files written before them read and re-write unchanged."""
    return {k: v for k, v in d.items() if v is not None}


_CURVE_SHORT = ("status", "auc_curve", "ci_deg")
#: A curve's bracket keys (its floor in a jump, experiments.records.Bound.IN_JUMP), written for a bracket only.
_CURVE_UPPER = ("floor_upper_nominal_deg", "floor_upper_mm", "floor_upper_mm_physical")
_CURVE_FULL = ("status", "auc_curve", "magnitudes_deg", "auc", "ci_deg", "floor_bound", "floor_nominal_deg", "floor_mm",
               "floor_mm_physical", "realised_deg_median", "operating_points")


@dataclass(frozen=True)
class CurveView:
    """One side's curve in a cross-check row: the AUC per magnitude ([realised deg, AUC] and the
    nominal grid, deg), the bootstrap interval of its floor (realised deg), the floor (``floor``:
    bound, nominal deg, tip mm, physical tip mm; its realised deg is the row's) and the alarm
    budgets. A side without an evaluated row has its ``status`` (None: no row) and nothing else."""

    status: str | None
    auc_curve: list[list[float]]
    ci_deg: list[float | None]
    magnitudes_deg: list[float] | None = None
    auc: list[float] | None = None
    floor: Floor = field(default_factory=Floor)
    realised_deg_median: list[float] | None = None
    operating_points: list[CurveOperatingPoint] | None = None

    @property
    def evaluated(self) -> bool:
        """Whether the side has an evaluated row (``status`` ``ok``)."""
        return self.status == "ok"

    @classmethod
    def of(cls, row: Row | None) -> CurveView:
        """The view of a campaign row (None: no such row)."""
        if row is None or not row.evaluated:
            return cls(None if row is None else row.status, [], [None, None])
        f = row.floor
        return cls("ok", row.auc_curve, row.ci_deg, row.magnitudes_deg, row.auc,
                   Floor(f.bound, f.nominal_deg, mm=f.mm, mm_physical=f.mm_physical, upper_nominal_deg=f.upper_nominal_deg,
                         upper_mm=f.upper_mm, upper_mm_physical=f.upper_mm_physical), row.realised_deg_median,
                   [CurveOperatingPoint.of(op) for op in row.operating_points])

    def to_json(self) -> dict[str, Any]:
        """The row's ``analytic`` or ``twin`` object, key for key."""
        if not self.evaluated:
            return {"status": self.status, "auc_curve": self.auc_curve, "ci_deg": self.ci_deg}
        f = self.floor
        return {"status": self.status, "auc_curve": self.auc_curve, "magnitudes_deg": self.magnitudes_deg, "auc": self.auc,
                "ci_deg": self.ci_deg, "floor_bound": _bound_text(f.bound), "floor_nominal_deg": f.nominal_deg,
                "floor_mm": f.mm, "floor_mm_physical": f.mm_physical,
                **({k: getattr(f, k.removeprefix("floor_")) for k in _CURVE_UPPER} if f.bracket else {}),
                "realised_deg_median": self.realised_deg_median,
                "operating_points": [op.to_json() for op in self.operating_points or []]}

    @classmethod
    def from_json(cls, d: object, where: str = "curve") -> CurveView:
        if isinstance(d, dict) and d.get("status") != "ok":
            d = _keys(d, _CURVE_SHORT, where)
            return cls(d["status"], d["auc_curve"], d["ci_deg"])
        d = _keys(d, _CURVE_FULL, where, _CURVE_UPPER)
        return cls("ok", d["auc_curve"], d["ci_deg"], d["magnitudes_deg"], d["auc"],
                   Floor(_bound(d["floor_bound"], f"{where}.floor_bound"), d["floor_nominal_deg"], mm=d["floor_mm"],
                         mm_physical=d["floor_mm_physical"],
                         **{k.removeprefix("floor_"): d.get(k) for k in _CURVE_UPPER}), d["realised_deg_median"],
                   _each(d["operating_points"], CurveOperatingPoint.from_json, f"{where}.operating_points"))


_XC_ROW_KEYS = ("point", "pattern", "stream", "detector", "joint", "floor_analytic_deg", "floor_analytic_bound",
                "floor_twin_deg", "floor_twin_bound", "floor_analytic_nominal_deg", "floor_twin_nominal_deg",
                "floor_analytic_mm", "floor_twin_mm", "floor_twin_mm_physical", "ratio", "ratio_kind", "ratio_nominal",
                "ratio_nominal_kind", "ci_analytic_deg", "ci_twin_deg", "analytic", "twin")
#: A row's keys written only for a bracket (a floor in a jump: its upper ends) or when set (a
#: bracket ratio's upper end, the ratio's interval).
_XC_ROW_OPTIONAL = ("floor_analytic_upper_deg", "floor_analytic_upper_nominal_deg", "floor_analytic_upper_mm",
                    "floor_twin_upper_deg", "floor_twin_upper_nominal_deg", "floor_twin_upper_mm",
                    "floor_twin_upper_mm_physical", "ratio_upper", "ratio_nominal_upper", "ratio_ci")


@dataclass(frozen=True)
class CrosscheckRow:
    """One (point, pattern, stream, detector) of the analytic construction against the twin: both
    floors (``analytic``, ``twin``: realised deg, injected deg, tip mm; the twin's also physical
    mm), the ratio twin / analytic on the realised axis (``ratio``) and on the injected one
    (``ratio_nominal``) with what each number is (RatioKind), both floors' bootstrap intervals
    (realised deg) and both curves. A floor in a jump is a bracket (Floor.upper_*); a ratio of
    kind ``bracket`` is [``ratio``, ``ratio_upper``] (``ratio_nominal_upper`` on the injected
    axis); ``ratio_ci`` the realised ratio's paired bootstrap interval (both floors resampled with
    the same session draws, experiments.crosscheck.compare.paired_ratio_ci; an end None where it
    lies among resamples in which either floor is none), None where the ratio is neither a number
    nor a bracket or the report predates it."""

    point: str
    pattern: str
    stream: str
    detector: str
    joint: int
    analytic: Floor
    twin: Floor
    ratio: float | None
    ratio_kind: RatioKind
    ratio_nominal: float | None
    ratio_nominal_kind: RatioKind
    ci_analytic_deg: list[float | None] | None
    ci_twin_deg: list[float | None] | None
    analytic_curve: CurveView
    twin_curve: CurveView
    ratio_upper: float | None = None
    ratio_nominal_upper: float | None = None
    ratio_ci: list[float | None] | None = None

    @property
    def key(self) -> tuple[str, str, str, str]:
        """(point, pattern, stream, detector)."""
        return self.point, self.pattern, self.stream, self.detector

    def ratio_on(self, axis: str) -> tuple[float | None, RatioKind]:
        """The ratio and its kind on ``axis``: ``ratio`` (realised deg) or ``ratio_nominal`` (injected)."""
        return _ratio_on(self, axis)

    def to_json(self) -> dict[str, Any]:
        """The report's row, key for key."""
        a, t = self.analytic, self.twin
        return {"point": self.point, "pattern": self.pattern, "stream": self.stream, "detector": self.detector,
                "joint": self.joint, "floor_analytic_deg": a.deg, "floor_analytic_bound": _bound_text(a.bound),
                "floor_twin_deg": t.deg, "floor_twin_bound": _bound_text(t.bound), "floor_analytic_nominal_deg": a.nominal_deg,
                "floor_twin_nominal_deg": t.nominal_deg, "floor_analytic_mm": a.mm, "floor_twin_mm": t.mm,
                "floor_twin_mm_physical": t.mm_physical, "ratio": self.ratio, "ratio_kind": self.ratio_kind.value,
                "ratio_nominal": self.ratio_nominal, "ratio_nominal_kind": self.ratio_nominal_kind.value,
                "ci_analytic_deg": self.ci_analytic_deg, "ci_twin_deg": self.ci_twin_deg,
                **({"floor_analytic_upper_deg": a.upper_deg, "floor_analytic_upper_nominal_deg": a.upper_nominal_deg,
                    "floor_analytic_upper_mm": a.upper_mm} if a.bracket else {}),
                **({"floor_twin_upper_deg": t.upper_deg, "floor_twin_upper_nominal_deg": t.upper_nominal_deg,
                    "floor_twin_upper_mm": t.upper_mm, "floor_twin_upper_mm_physical": t.upper_mm_physical} if t.bracket else {}),
                **_set({"ratio_upper": self.ratio_upper, "ratio_nominal_upper": self.ratio_nominal_upper,
                        "ratio_ci": self.ratio_ci}),
                "analytic": self.analytic_curve.to_json(), "twin": self.twin_curve.to_json()}

    @classmethod
    def from_json(cls, d: object, where: str = "row") -> CrosscheckRow:
        d = _keys(d, _XC_ROW_KEYS, where, _XC_ROW_OPTIONAL)
        a = Floor(_bound(d["floor_analytic_bound"], f"{where}.floor_analytic_bound"), d["floor_analytic_nominal_deg"],
                  d["floor_analytic_deg"], d["floor_analytic_mm"], upper_nominal_deg=d.get("floor_analytic_upper_nominal_deg"),
                  upper_deg=d.get("floor_analytic_upper_deg"), upper_mm=d.get("floor_analytic_upper_mm"))
        t = Floor(_bound(d["floor_twin_bound"], f"{where}.floor_twin_bound"), d["floor_twin_nominal_deg"],
                  d["floor_twin_deg"], d["floor_twin_mm"], d["floor_twin_mm_physical"],
                  d.get("floor_twin_upper_nominal_deg"), d.get("floor_twin_upper_deg"), d.get("floor_twin_upper_mm"),
                  d.get("floor_twin_upper_mm_physical"))
        return cls(d["point"], d["pattern"], d["stream"], d["detector"], d["joint"], a, t, d["ratio"],
                   enum_of(RatioKind, d["ratio_kind"], f"{where}.ratio_kind"), d["ratio_nominal"],
                   enum_of(RatioKind, d["ratio_nominal_kind"], f"{where}.ratio_nominal_kind"), d["ci_analytic_deg"],
                   d["ci_twin_deg"], CurveView.from_json(d["analytic"], f"{where}.analytic"),
                   CurveView.from_json(d["twin"], f"{where}.twin"), d.get("ratio_upper"), d.get("ratio_nominal_upper"),
                   d.get("ratio_ci"))


# ----------------------------------------------------------------------------- what explains the rows


@dataclass(frozen=True)
class DeviationLevel(_Plain):
    """One magnitude level (injected, deg): the median realised reported deviation of the twin's
    windows and of the analytic ones (deg), the median of their per-window ratio, the windows."""

    nominal_deg: float
    twin_deg_median: float | None
    analytic_deg_median: float | None
    ratio_median: float | None
    n: int

    @classmethod
    def from_json(cls, d: object, where: str = "level") -> DeviationLevel:
        return cls._read(d, where)


@dataclass(frozen=True)
class DeviationRatios(_Plain):
    """Per (point, pattern): the realised deviations of both constructions per magnitude level."""

    point: str
    pattern: str
    levels: list[DeviationLevel]

    @classmethod
    def from_json(cls, d: object, where: str = "deviation ratios") -> DeviationRatios:
        return cls._read(d, where, levels=_each(_keys(d, ("point", "pattern", "levels"), where)["levels"],
                                                DeviationLevel.from_json, f"{where}.levels"))


@dataclass(frozen=True)
class ExampleTrial(_Plain):
    """One test window of A or B: the twin's and the analytic realised reported deviation per
    frame (deg) against the time from the onset (s), the injected magnitude (SI: rad or capstan Nm)."""

    point: str
    pattern: str
    joint: int
    session: str
    nominal_deg: float
    magnitude_si: float
    magnitude_unit: str
    t_from_onset_s: list[float]
    twin_deg: list[float]
    analytic_deg: list[float]
    twin_deviation_deg: float
    analytic_deviation_deg: float

    @classmethod
    def from_json(cls, d: object, where: str = "example") -> ExampleTrial:
        return cls._read(d, where)


@dataclass(frozen=True)
class Explanation(_Plain):
    """What explains one large ratio (observation stream): the mechanism of the point (``cause``)
    and the realised deviations both constructions give at the floors' levels."""

    point: str
    pattern: str
    detector: str
    ratio: float | None
    ratio_kind: RatioKind
    ratio_nominal: float | None
    ratio_nominal_kind: RatioKind
    floor_analytic_nominal_deg: float | None
    floor_twin_nominal_deg: float | None
    cause: str
    realised_deviation_at_floors: str

    def ratio_on(self, axis: str) -> tuple[float | None, RatioKind]:
        """The ratio and its kind on ``axis``: ``ratio`` (realised deg) or ``ratio_nominal`` (injected)."""
        return _ratio_on(self, axis)

    @classmethod
    def from_json(cls, d: object, where: str = "explanation") -> Explanation:
        d = _keys(d, [f.name for f in fields(cls)], where)
        return cls._read(d, where, ratio_kind=enum_of(RatioKind, d["ratio_kind"], f"{where}.ratio_kind"),
                         ratio_nominal_kind=enum_of(RatioKind, d["ratio_nominal_kind"], f"{where}.ratio_nominal_kind"))


# ----------------------------------------------------------------------------- the paper's tables


@dataclass(frozen=True)
class TableFloor:
    """One construction's cell of a paper table: the floor (deg or mm, as the column says) and its
    bound, or None with why (``status``: ``ok``, None when there is no row, the row's status,
    ``no row``, ``not estimable``, ``no such budget``); a bracket across a jump (Bound.IN_JUMP)
    has its upper end in ``upper`` (written for a bracket only)."""

    value: float | None
    bound: Bound | None
    status: str | None
    upper: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {"value": self.value, "bound": _bound_text(self.bound), "status": self.status,
                **({"upper": self.upper} if self.bound is Bound.IN_JUMP else {})}

    @classmethod
    def from_json(cls, d: object, where: str = "cell") -> TableFloor:
        d = _keys(d, ("value", "bound", "status"), where, ("upper",))
        return cls(d["value"], _bound(d["bound"], f"{where}.bound"), d["status"], d.get("upper"))


def _cells(cls: type[_Plain], d: object, where: str, paper: tuple[str, ...]) -> dict[str, Any]:
    """The TableFloor fields of a table row read (every field but ``paper`` and the row's labels)."""
    d = _keys(d, [f.name for f in fields(cls)], where)  # type: ignore[arg-type]
    return {k: TableFloor.from_json(v, f"{where}.{k}") for k, v in d.items() if k not in paper}


@dataclass(frozen=True)
class CoverageCell(_Plain):
    """The coverage table (tip mm of the step floor, observation stream) for one residual detector
    and point: the paper's value (a number, or its qualitative cell), both constructions'."""

    detector: str
    point: str
    pattern: str
    paper_mm: float | str | None
    analytic_mm: TableFloor
    twin_mm: TableFloor
    twin_mm_physical: TableFloor

    @classmethod
    def from_json(cls, d: object, where: str = "coverage") -> CoverageCell:
        return cls._read(d, where, **_cells(cls, d, where, ("detector", "point", "pattern", "paper_mm")))


@dataclass(frozen=True)
class CommandStreamCell(_Plain):
    """The command- against observation-stream table (LSTM, deg) for one pattern."""

    pattern: str
    paper_command_deg: float | None
    paper_observation_deg: float | None
    analytic_command_deg: TableFloor
    twin_command_deg: TableFloor
    analytic_observation_deg: TableFloor
    twin_observation_deg: TableFloor

    @classmethod
    def from_json(cls, d: object, where: str = "cmdstream") -> CommandStreamCell:
        return cls._read(d, where, **_cells(cls, d, where, ("pattern", "paper_command_deg", "paper_observation_deg")))


@dataclass(frozen=True)
class PatternCell(_Plain):
    """The patterns table (point C, observation stream, LSTM) for one pattern: deg, tip mm and tip
    mm at the fixed alarm budget."""

    pattern: str
    paper_deg: float | None
    paper_mm: float | None
    paper_budget_mm: float | None
    analytic_deg: TableFloor
    analytic_mm: TableFloor
    twin_deg: TableFloor
    twin_mm: TableFloor
    analytic_budget_mm: TableFloor
    twin_budget_mm: TableFloor

    @classmethod
    def from_json(cls, d: object, where: str = "patterns") -> PatternCell:
        return cls._read(d, where, **_cells(cls, d, where, ("pattern", "paper_deg", "paper_mm", "paper_budget_mm")))


@dataclass(frozen=True)
class PaperPattern(_Plain):
    """The paper's floor of one pattern (its patterns table): deg, tip mm, mm at a fixed budget."""

    deg: float
    mm: float
    budget_mm: float | None

    @classmethod
    def from_json(cls, d: object, where: str = "pattern") -> PaperPattern:
        return cls._read(d, where)


def _pairs(d: object, where: str) -> dict[str, tuple[float | None, float | None]]:
    out = {}
    for k, v in _object(d, where).items():
        if not isinstance(v, list) or len(v) != 2:
            raise ValueError(f"{where}.{k}: expected a pair [deg, mm] or [command, observation], got {v!r}")
        out[k] = (v[0], v[1])
    return out


@dataclass(frozen=True)
class PaperValues:
    """The paper's published values (its LaTeX source), None where it says "none": the coverage
    table (feature -> point -> tip mm, or the paper's qualitative cell), the command- against
    observation-stream floors (pattern -> (command, observation) deg), the patterns table and its
    other millimetre figures (figure -> (deg or None, mm))."""

    coverage_mm: dict[str, dict[str, float | str]]
    cmdstream_deg: dict[str, tuple[float | None, float | None]]
    patterns: dict[str, PaperPattern]
    other_mm: dict[str, tuple[float | None, float | None]]

    def to_json(self) -> dict[str, Any]:
        return {"coverage_mm": {k: dict(v) for k, v in self.coverage_mm.items()},
                "cmdstream_deg": {k: list(v) for k, v in self.cmdstream_deg.items()},
                "patterns": {k: v.to_json() for k, v in self.patterns.items()},
                "other_mm": {k: list(v) for k, v in self.other_mm.items()}}

    @classmethod
    def from_json(cls, d: object, where: str = "paper") -> PaperValues:
        d = _keys(d, ("coverage_mm", "cmdstream_deg", "patterns", "other_mm"), where)
        patterns = _object(d["patterns"], f"{where}.patterns")
        return cls(_object(d["coverage_mm"], f"{where}.coverage_mm"), _pairs(d["cmdstream_deg"], f"{where}.cmdstream_deg"),
                   {k: PaperPattern.from_json(v, f"{where}.patterns.{k}") for k, v in patterns.items()},
                   _pairs(d["other_mm"], f"{where}.other_mm"))


@dataclass(frozen=True)
class PaperTables(_Plain):
    """The paper's three tables beside both constructions, each with what its cells are."""

    coverage: list[CoverageCell]
    coverage_note: str
    cmdstream: list[CommandStreamCell]
    cmdstream_note: str
    patterns: list[PatternCell]
    patterns_note: str

    @classmethod
    def from_json(cls, d: object, where: str = "tables") -> PaperTables:
        d = _keys(d, [f.name for f in fields(cls)], where)
        return cls._read(d, where, coverage=_each(d["coverage"], CoverageCell.from_json, f"{where}.coverage"),
                         cmdstream=_each(d["cmdstream"], CommandStreamCell.from_json, f"{where}.cmdstream"),
                         patterns=_each(d["patterns"], PatternCell.from_json, f"{where}.patterns"))


@dataclass(frozen=True)
class MillimetreFigure(_Plain):
    """One of the paper's millimetre figures: its deg (or its mm over 7.47 mm/deg) at the twin's
    Jacobian, at home, at the median test pose and over the 5-95 % of the test poses (mm)."""

    figure: str
    paper_deg: float | None
    paper_mm: float
    deg_used: float
    deg_source: str
    twin_mm_home: float
    twin_mm_median_pose: float
    twin_mm_range: list[float]

    @classmethod
    def from_json(cls, d: object, where: str = "figure") -> MillimetreFigure:
        return cls._read(d, where)


@dataclass(frozen=True)
class Millimetres(_Plain):
    """The paper's mm per deg at the tip against the twin's Jacobian (J1, mm/deg) and what each of
    the paper's millimetre figures becomes."""

    paper_mm_per_deg: float
    twin_mm_per_deg_home: float
    twin_mm_per_deg_median: float
    twin_mm_per_deg_p5_p95: list[float]
    n_poses: int
    figures: list[MillimetreFigure]
    note: str

    @classmethod
    def from_json(cls, d: object, where: str = "millimetres") -> Millimetres:
        d = _keys(d, [f.name for f in fields(cls)], where)
        return cls._read(d, where, figures=_each(d["figures"], MillimetreFigure.from_json, f"{where}.figures"))


# ----------------------------------------------------------------------------- the model


@dataclass(frozen=True)
class ArxSummary(_Plain):
    """The identified ARX of one joint as reported: orders, delay (rows), held-out R^2 of the
    position, DC gain, rise to 90 % (rows)."""

    na: int
    nb: int
    delay: int
    r2_position: float
    dc_gain: float
    rise90_frames: int | None

    @classmethod
    def from_json(cls, d: object, where: str = "arx") -> ArxSummary:
        return cls._read(d, where)


@dataclass(frozen=True)
class IdentifiedJoint(_Plain):
    """One joint's identification (1-based ``joint``): its verdict, lead (frames), ARX (None: none)."""

    joint: int
    status: str | None
    lead_frames: int | None
    arx: ArxSummary | None

    @classmethod
    def from_json(cls, d: object, where: str = "joint") -> IdentifiedJoint:
        d = _keys(d, [f.name for f in fields(cls)], where)
        return cls._read(d, where, arx=None if d["arx"] is None else ArxSummary.from_json(d["arx"], f"{where}.arx"))


@dataclass(frozen=True)
class Identification(_Plain):
    """What the analytic model was identified on: row rate (rows/s), rows, sessions, per joint."""

    rate_hz: float
    frames: int
    sessions: int
    joints: list[IdentifiedJoint]

    @classmethod
    def of(cls, identified: CalibrationIdentification) -> Identification:
        """From calibration.identify.identification's record (the parts the cross-check reports, read
        from its JSON form)."""
        ident = identified.to_json()
        return cls(ident["rate_hz"], ident["frames"], ident["sessions"],
                   [IdentifiedJoint(e.get("joint"), e.get("status"), e.get("lead_frames"),
                                    ArxSummary(**{k: e["arx"][k] for k in (f.name for f in fields(ArxSummary))})
                                    if "arx" in e else None) for e in ident["joints"]])

    @classmethod
    def from_json(cls, d: object, where: str = "identification") -> Identification:
        d = _keys(d, [f.name for f in fields(cls)], where)
        return cls._read(d, where, joints=_each(d["joints"], IdentifiedJoint.from_json, f"{where}.joints"))


def model_from_json(d: object, where: str = "model") -> AnalyticModel:
    """twin.analytic.AnalyticModel from its ``to_dict``; ValueError when its stored DC gains are not
    the ones its ARX gives (the model was not written by this code)."""
    d = _keys(d, ("row_rate_hz", "torque_logging", "joints"), where)
    joints = {}
    for name, j in d["joints"].items():
        at = f"{where}.joints.{name}"
        j = _keys(j, ("a", "b", "delay", "dc_gain", "torque_gain_per_frame"), at)
        joints[int(name) - 1] = m = JointModel(tuple(j["a"]), tuple(j["b"]), j["delay"], j["torque_gain_per_frame"])
        if m.dc_gain != j["dc_gain"]:
            raise ValueError(f"{at}.dc_gain: {j['dc_gain']!r} is not its ARX's ({m.dc_gain!r})")
    return AnalyticModel(d["row_rate_hz"], joints, d["torque_logging"])


# ----------------------------------------------------------------------------- the campaign's part


def budget_to_json(b: AlarmBudget) -> dict[str, Any]:
    """A detectors.evaluation.AlarmBudget as the campaign's report writes it, key for key (experiments.records')."""
    from experiments.records import budget_to_json as campaign_budget_json

    return campaign_budget_json(b)


def budget_from_json(d: object, where: str = "alarm budget") -> AlarmBudget:
    """Inverse of ``budget_to_json`` (experiments.records'; the cluster interval's keys optional)."""
    from experiments.records import budget_from_json as campaign_budget

    return campaign_budget(_object(d, where), where)


@dataclass(frozen=True)
class TimingEntry:
    """A wall time taken out of a nested block (``path`` of keys, its ``index`` in its object)."""

    path: tuple[str, ...]
    index: int
    seconds: float | None


def split_timings(obj: dict[str, Any], names: tuple[str, ...] = CONTROL_TIMING_KEYS, path: tuple[str, ...] = ()
                  ) -> tuple[dict[str, Any], list[TimingEntry]]:
    """``obj`` without its keys ``names`` at any depth of objects, and those keys' values with where
    they were (``join_timings`` puts them back, in place)."""
    out: dict[str, Any] = {}
    taken: list[TimingEntry] = []
    for i, (k, v) in enumerate(obj.items()):
        if k in names:
            taken.append(TimingEntry((*path, k), i, v))
        elif isinstance(v, dict):
            out[k], inner = split_timings(v, names, (*path, k))
            taken += inner
        else:
            out[k] = v
    return out, taken


def join_timings(obj: dict[str, Any], taken: list[TimingEntry]) -> dict[str, Any]:
    """Inverse of ``split_timings``: each wall time back at its place, key order included."""
    here = sorted((t for t in taken if len(t.path) == 1), key=lambda t: t.index)
    out: dict[str, Any] = {}
    for k, v in obj.items():
        inner = [TimingEntry(t.path[1:], t.index, t.seconds) for t in taken if len(t.path) > 1 and t.path[0] == k]
        out[k] = join_timings(v, inner) if inner else v
    items = list(out.items())
    for t in here:
        items.insert(t.index, (t.path[0], t.seconds))
    return dict(items)


@dataclass(frozen=True)
class CampaignPart:
    """The campaign's results the cross-check reports (experiments.campaign.run_campaign's report):
    its stage keys, configuration (CampaignConfig.to_dict), row rate (rows/s), session counts,
    negative controls (their wall times taken out: run metadata) and alarm budgets per
    ``stream/detector``."""

    keys: dict[str, str | None]
    config: dict[str, Any]
    row_rate_hz: float
    session_counts: dict[str, int]
    controls: dict[str, Any]
    alarm_budgets: dict[str, list[AlarmBudget]]


@dataclass(frozen=True)
class CampaignRun:
    """The campaign's run metadata in a cross-check: its output folder, its timings (as the
    campaign writes them) and its negative controls' wall times."""

    output: str
    timings: dict[str, Any]
    control_timings: list[TimingEntry]


_CAMPAIGN_KEYS = ("keys", "output", "config", "row_rate_hz", "session_counts", "timings", "controls", "alarm_budgets")


def campaign_to_json(part: CampaignPart, run: CampaignRun) -> dict[str, Any]:
    """The report's ``campaign`` object, key for key."""
    return {"keys": part.keys, "output": run.output, "config": part.config, "row_rate_hz": part.row_rate_hz,
            "session_counts": part.session_counts, "timings": run.timings,
            "controls": join_timings(part.controls, run.control_timings),
            "alarm_budgets": {k: [budget_to_json(b) for b in v] for k, v in part.alarm_budgets.items()}}


def campaign_from_json(d: object, where: str = "campaign") -> tuple[CampaignPart, CampaignRun]:
    """Inverse of ``campaign_to_json``."""
    d = _keys(d, _CAMPAIGN_KEYS, where)
    controls, taken = split_timings(d["controls"])
    budgets = {k: _each(v, budget_from_json, f"{where}.alarm_budgets.{k}") for k, v in d["alarm_budgets"].items()}
    return (CampaignPart(d["keys"], d["config"], d["row_rate_hz"], d["session_counts"], controls, budgets),
            CampaignRun(d["output"], d["timings"], taken))


# ----------------------------------------------------------------------------- the report


@dataclass(frozen=True)
class CrosscheckTimings(_Plain):
    """Wall times of this run (s): identification, the analytic windows, their evaluation, the whole
    run and the campaign's part of it; the raw mj_step rate measured in the campaign (steps/s)."""

    identification_s: float
    analytic_windows_s: float
    analytic_evaluation_s: float
    this_run_wall_s: float
    campaign_this_run_wall_s: float
    mj_step_per_s: float | None

    @classmethod
    def from_json(cls, d: object, where: str = "timings") -> CrosscheckTimings:
        return cls._read(d, where)


@dataclass(frozen=True)
class CrosscheckResults:
    """What a cross-check found (the same for two runs of one configuration): the source (``twin``
    or the logs' folder), the floor level (AUC), the campaign's results, the analytic model and its
    identification, the points compared, the rows (both floors and ratios), the analytic side's
    campaign rows, the realised deviations per level, the example windows, the explanations of the
    large ratios, the paper's tables beside both, the millimetres (None for logs), the paper's
    values (experiments.crosscheck.compare.PAPER) and the notes."""

    crosscheck_version: int
    source: str
    floor_level: float
    campaign: CampaignPart
    model: AnalyticModel
    identification: Identification
    points: list[str]
    rows: list[CrosscheckRow]
    analytic_rows: list[Row]
    deviation_ratios: list[DeviationRatios]
    examples: list[ExampleTrial]
    explanations: list[Explanation]
    tables: PaperTables
    millimetres: Millimetres | None
    paper: PaperValues
    notes: dict[str, str]


@dataclass(frozen=True)
class CrosscheckRun:
    """A cross-check run's metadata (what differs between two runs of one configuration): the
    command line, the campaign's output, timings and control wall times, this run's timings, and
    (layout 2) the stages it resumed and computed."""

    command: str
    campaign: CampaignRun
    timings: CrosscheckTimings
    resumed: list[str] | None = None
    computed: list[str] | None = None


_TOP_KEYS = ("kind", "crosscheck_version", "command", "source", "floor_level", "campaign", "model", "identification",
             "points", "rows", "analytic_rows", "deviation_ratios", "examples", "explanations", "tables", "millimetres",
             "paper", "timings", "notes")


@dataclass(frozen=True)
class CrosscheckReport:
    """A cross-check report: ``results`` and the run's ``metadata``, written as one JSON object."""

    KIND: ClassVar[str] = "crosscheck"

    results: CrosscheckResults
    metadata: CrosscheckRun

    @property
    def rows(self) -> list[CrosscheckRow]:
        """The cross-check rows (``results.rows``)."""
        return self.results.rows

    def to_json(self) -> dict[str, Any]:
        """The report's JSON, key for key (what ``raven2-twin crosscheck --json`` writes)."""
        r, m = self.results, self.metadata
        out = {"kind": self.KIND, "crosscheck_version": r.crosscheck_version, "command": m.command, "source": r.source,
               "floor_level": r.floor_level, "campaign": campaign_to_json(r.campaign, m.campaign),
               "model": r.model.to_dict(), "identification": r.identification.to_json(), "points": r.points,
               "rows": [x.to_json() for x in r.rows], "analytic_rows": [x.to_json() for x in r.analytic_rows],
               "deviation_ratios": [x.to_json() for x in r.deviation_ratios],
               "examples": [x.to_json() for x in r.examples], "explanations": [x.to_json() for x in r.explanations],
               "tables": r.tables.to_json(), "millimetres": None if r.millimetres is None else r.millimetres.to_json(),
               "paper": r.paper.to_json(), "timings": m.timings.to_json(), "notes": r.notes}
        if r.crosscheck_version >= 2:
            out |= {"resumed": list(m.resumed or []), "computed": list(m.computed or [])}
        return out

    @classmethod
    def from_json(cls, d: object, where: str = "crosscheck report") -> CrosscheckReport:
        """Inverse of ``to_json`` (ValueError naming the field that does not fit)."""
        d = _object(d, where)
        version = d.get("crosscheck_version")
        if d.get("kind") != cls.KIND or version not in READABLE_VERSIONS:
            raise ValueError(f"{where}: not a cross-check report of a layout this code reads (kind {d.get('kind')!r}, "
                             f"crosscheck_version {version!r}; expected {cls.KIND!r} and one of {READABLE_VERSIONS})")
        d = _keys(d, _TOP_KEYS + (("resumed", "computed") if version >= 2 else ()), where)
        part, camp = campaign_from_json(d["campaign"], f"{where}.campaign")
        try:
            analytic_rows = [Row.from_json(x) for x in _list(d["analytic_rows"], f"{where}.analytic_rows")]
        except (KeyError, TypeError) as exc:
            raise ValueError(f"{where}.analytic_rows: not a campaign row ({exc})") from None
        results = CrosscheckResults(
            version, d["source"], d["floor_level"], part, model_from_json(d["model"], f"{where}.model"),
            Identification.from_json(d["identification"], f"{where}.identification"), d["points"],
            _each(d["rows"], CrosscheckRow.from_json, f"{where}.rows"), analytic_rows,
            _each(d["deviation_ratios"], DeviationRatios.from_json, f"{where}.deviation_ratios"),
            _each(d["examples"], ExampleTrial.from_json, f"{where}.examples"),
            _each(d["explanations"], Explanation.from_json, f"{where}.explanations"),
            PaperTables.from_json(d["tables"], f"{where}.tables"),
            None if d["millimetres"] is None else Millimetres.from_json(d["millimetres"], f"{where}.millimetres"),
            PaperValues.from_json(d["paper"], f"{where}.paper"), d["notes"])
        run = CrosscheckRun(d["command"], camp, CrosscheckTimings.from_json(d["timings"], f"{where}.timings"),
                            d.get("resumed"), d.get("computed"))
        return cls(results, run)

    @classmethod
    def load(cls, path: str | Path) -> CrosscheckReport:
        """Read a cross-check JSON (ValueError naming the file and the field for anything else)."""
        return cls.from_json(read_json(path), str(path))
