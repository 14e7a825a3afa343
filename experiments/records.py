"""Typed result records of the campaign, read and written once: ``Floor`` (with its ``Bound``),
``OperatingPoint`` and ``Row``, each with ``to_json`` / ``from_json`` that give back the JSON the
campaign writes key for key (so every committed report reads and re-writes unchanged). The one
reader of a report file, whatever its kind, is experiments.reports.load_report.

The campaign's report, typed: ``CampaignReport`` (``results`` apart from the run's ``metadata``),
and the records it is made of (keys, the clean hours' counts, alarm budgets,
negative controls, detector diagnostics, the LSTM-against-residuals comparison, timings).

``CampaignReport.from_json(doc).to_json()`` gives back a floors report of ``campaign_version`` 2
key for key and in order: every committed one (``results/floors_*.json``, and those written before
campaigns had modes or kept efficiencies, such as ``results/consistency_quick.json``: their missing
keys read as None and stay missing). The older layout of version 1 (``results/floors_quick_v3.json``)
is refused (experiments.reports.load_report reads it generically). Times measured by the run (fit, scoring and control seconds
inside the per-detector records) are fields that ``==`` does not compare, so two runs of one
configuration have equal ``results`` without anything stripped; ``metadata`` holds what describes
the run (timings, the stages resumed and computed, the output folder, the command).

An alarm budget is detectors.evaluation.AlarmBudget itself; ``budget_to_json`` writes it in the
campaign's key order and ``budget_from_json`` reads it from a campaign report or a shipped
detectors' provenance.json (whose key order, dataclasses.asdict's with two notes, is kept by
experiments.train_detectors: the committed files differ in order only).

Schema: ``SCHEMA_VERSION`` of these records; a campaign report states its layout in
``campaign_version`` (experiments.campaign.config.CAMPAIGN_VERSION).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from detectors.evaluation import AlarmBudget
from experiments.jsonio import finite

if TYPE_CHECKING:  # imported where it is used: the campaign package imports this module
    from experiments.campaign.config import CampaignConfig

#: Version of the records' JSON layout (rows and operating points of campaign_version 2).
SCHEMA_VERSION = 1
#: Report kinds experiments.reports.load_report reads.
KINDS: tuple[str, ...] = ("floors", "crosscheck", "sequential")
#: Top-level keys of a report that describe the run, not its results (they differ between two runs
#: of the same configuration).
RUN_METADATA: tuple[str, ...] = ("command", "timings", "resumed", "computed", "output", "git", "campaign_timings", "wall_s")


class Bound(StrEnum):
    """Where a floor lies on the magnitude grid (detectors.evaluation.grid_floor)."""

    #: a crossing inside the grid
    EXACT = "="
    #: at or below the grid's first magnitude (the value is that magnitude)
    AT_MOST = "<="
    #: above the grid's last magnitude (the value is that magnitude; the level is not held)
    ABOVE = ">"
    #: between two neighbouring levels whose realised deviations jump by more than 3x
    #: (detectors.evaluation.in_jump): a bracket, the value the lower level, ``Floor.upper_*`` the upper
    IN_JUMP = "in jump"


class RatioKind(StrEnum):
    """What a cross-check ratio (twin floor over analytic floor) is; the value is the JSON's text."""

    #: both floors found: the ratio is a number
    EXACT = "="
    #: a floor in a jump on either side (Bound.IN_JUMP), the other found or in a jump too: the
    #: ratio is a bracket (``ratio`` its lower end, ``ratio_upper`` its upper end)
    BRACKET = "bracket"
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


#: The upper end of a bracket (Bound.IN_JUMP) on the nominal grid and every axis, as ``Floor`` fields.
UPPER_FIELDS: tuple[str, ...] = ("upper_nominal_deg", *(f"upper_{a}" for a in FLOOR_AXES))


@dataclass(frozen=True)
class Floor:
    """A floor on every axis: the nominal grid (deg) with its ``bound``, the realised reported
    deviation (deg), the tip through the Jacobian (mm) and the physical tip motion (mm); all None
    when there is no floor to state (a row not evaluated, a budget not estimable). A bracket
    (``Bound.IN_JUMP``) holds its lower level in those fields and its upper level in ``upper_*``
    (the floor lies above the lower and at or below the upper); None for any other bound."""

    bound: Bound | None = None
    nominal_deg: float | None = None
    deg: float | None = None
    mm: float | None = None
    mm_physical: float | None = None
    upper_nominal_deg: float | None = None
    upper_deg: float | None = None
    upper_mm: float | None = None
    upper_mm_physical: float | None = None

    @property
    def found(self) -> bool:
        """Whether the floor was evaluated (it has a bound)."""
        return self.bound is not None

    @property
    def bracket(self) -> bool:
        """Whether the floor is a bracket across a jump (``Bound.IN_JUMP``)."""
        return self.bound is Bound.IN_JUMP

    def upper(self, axis: str) -> float | None:
        """The bracket's upper end on ``axis`` (``nominal_deg`` or one of FLOOR_AXES); for a floor
        that is not a bracket, its value on that axis."""
        return getattr(self, f"upper_{axis}") if self.bracket else getattr(self, axis)

    def to_json(self, prefix: str, order: str = "evaluated") -> dict[str, Any]:
        """The ``prefix_*`` keys of a row: ``evaluated`` order (bound, nominal, axes) as an
        evaluated row writes them, ``placeholder`` order (axes, nominal, bound) as a row or budget
        written before evaluation has them; a bracket's ``prefix_upper_*`` keys follow (written for
        a bracket only, so files from before the brackets read and re-write unchanged)."""
        axes = {f"{prefix}_{a}": getattr(self, a) for a in FLOOR_AXES}
        head = {f"{prefix}_bound": None if self.bound is None else self.bound.value, f"{prefix}_nominal_deg": self.nominal_deg}
        upper = {f"{prefix}_{k}": getattr(self, k) for k in UPPER_FIELDS} if self.bracket else {}
        if order == "evaluated":
            return {**head, **axes, **upper}
        return {**axes, f"{prefix}_nominal_deg": self.nominal_deg, f"{prefix}_bound": head[f"{prefix}_bound"], **upper}

    @classmethod
    def from_json(cls, d: dict[str, Any], prefix: str) -> Floor:
        """The floor under ``prefix`` in a row or operating point (missing axes read as None)."""
        return cls(_bound(d.get(f"{prefix}_bound")), d.get(f"{prefix}_nominal_deg"),
                   *(d.get(f"{prefix}_{a}") for a in FLOOR_AXES), *(d.get(f"{prefix}_{k}") for k in UPPER_FIELDS))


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


# ------------------------------------------------------------------ the campaign's report

#: The report's layout version these records read and write (experiments.campaign.config.CAMPAIGN_VERSION).
TYPED_VERSION = 2

#: An alarm budget's keys in the order the campaign writes them.
BUDGET_KEYS: tuple[str, ...] = ("budget_per_h", "threshold", "fpr", "decisions_per_h", "calibration_decisions",
                                "clean_decisions", "expected_exceedances", "exceedances", "rate_per_h", "rate_ci",
                                "estimable", "reason", "cluster_ci", "cluster_unit", "clusters", "cluster_boot")
#: Keys of an alarm budget that reports written before them lack: read as None, written only when set
#: (so an old report re-writes byte for byte and a budget without a cluster interval has none).
BUDGET_OPTIONAL: frozenset[str] = frozenset({"cluster_ci", "cluster_unit", "clusters", "cluster_boot"})
_BUDGET_FIELDS = frozenset(f.name for f in fields(AlarmBudget))
_BUDGET_PAIRS = ("rate_ci", "cluster_ci", "clusters")  #: tuple-valued fields (JSON lists)


#: An alarm budget's keys in its fields' order: the order of the sequential reports and of the
#: shipped detectors' provenance.json (dataclasses.asdict's), kept so the committed files read back.
BUDGET_FIELD_ORDER: tuple[str, ...] = tuple(f.name for f in fields(AlarmBudget))


def budget_to_json(b: AlarmBudget, order: tuple[str, ...] = BUDGET_KEYS) -> dict[str, Any]:
    """One alarm budget as JSON, keys in ``order`` (``BUDGET_KEYS``: the campaign's;
    ``BUDGET_FIELD_ORDER``: the sequential reports' and provenance.json's), tuples as lists or null;
    the ``BUDGET_OPTIONAL`` keys only when set."""
    out: dict[str, Any] = {}
    for k in order:
        v = getattr(b, k)
        if v is None and k in BUDGET_OPTIONAL:
            continue
        out[k] = list(v) if k in _BUDGET_PAIRS and v is not None else v
    return out


def plain_budget(b: AlarmBudget) -> AlarmBudget:
    """``b`` with Python numbers where the computation left numpy ones (as its JSON reads back)."""
    num = {n: (v.item() if hasattr(v, "item") else v) for n in BUDGET_FIELD_ORDER if not isinstance(v := getattr(b, n), tuple)}
    for n in _BUDGET_PAIRS:
        v = getattr(b, n)
        num[n] = None if v is None else tuple(x.item() if hasattr(x, "item") else x for x in v)
    return AlarmBudget(**num)


def budget_from_json(d: dict[str, Any], where: str = "alarm budget") -> AlarmBudget:
    """An alarm budget from its JSON (the campaign's or provenance.json's; notes beside it ignored;
    a missing ``BUDGET_OPTIONAL`` key reads as None)."""
    missing = sorted(_BUDGET_FIELDS - BUDGET_OPTIONAL - set(d))
    if missing:
        raise ValueError(f"{where}: missing {missing}")
    kw = {k: d.get(k) for k in _BUDGET_FIELDS}
    for k in _BUDGET_PAIRS:
        kw[k] = None if kw[k] is None else tuple(kw[k])
    return AlarmBudget(**kw)


@dataclass(frozen=True)
class CampaignKeys:
    """The content keys of the campaign's stages (experiments.campaign.config): sessions, clean
    hours (None when the campaign has none) and evaluation, each ``<name>-<16 hex digits>``."""

    sessions: str
    hours: str | None
    evaluation: str

    def to_json(self) -> dict[str, str | None]:
        return {"sessions": self.sessions, "hours": self.hours, "evaluation": self.evaluation}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> CampaignKeys:
        return cls(d["sessions"], d["hours"], d["evaluation"])


@dataclass(frozen=True)
class HoursCount:
    """The clean hours' decisions and hours per split (calibration, measurement), at ``row_rate_hz``
    rows/s and ``decisions_per_hour``."""

    decisions: dict[str, int]
    hours: dict[str, float]
    row_rate_hz: float
    decisions_per_hour: float

    def to_json(self) -> dict[str, Any]:
        return {"decisions": dict(self.decisions), "hours": dict(self.hours), "row_rate_hz": self.row_rate_hz,
                "decisions_per_hour": self.decisions_per_hour}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> HoursCount:
        return cls(dict(d["decisions"]), dict(d["hours"]), d["row_rate_hz"], d["decisions_per_hour"])


@dataclass(frozen=True)
class ControlAUC:
    """One negative control's (or the attacked view's) AUC with its session-bootstrap ``ci``
    (None: not computed), whether the detector was retrained for it, the window counts, and its
    verdict against the same cell's attacked AUC (detectors.evaluation.control_verdict:
    ``holds_chance``, ``attacked_outside``, ``verdict``; ``passes`` = verdict pass). Reports
    written before issue 23 carry no verdict; their ``passes`` (retrained controls only) is the old
    rule, AUC within 0.05 of 0.5. ``fit_seconds``: the retraining's wall time (s, not compared)."""

    auc: float | None
    ci: list[float | None] | None
    retrained: bool
    n_pos: int
    n_neg: int
    passes: bool | None = None
    fit_seconds: float | None = field(default=None, compare=False)
    holds_chance: bool | None = None
    attacked_outside: bool | None = None
    verdict: str | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"auc": self.auc}
        if self.ci is not None:
            out["ci"] = list(self.ci)
        out.update(retrained=self.retrained, n_pos=self.n_pos, n_neg=self.n_neg)
        if self.passes is not None:
            out["passes"] = self.passes
        for k in ("holds_chance", "attacked_outside", "verdict"):
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        if self.fit_seconds is not None:
            out["fit_seconds"] = self.fit_seconds
        return out

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ControlAUC:
        return cls(d["auc"], None if "ci" not in d else list(d["ci"]), d["retrained"], d["n_pos"], d["n_neg"],
                   d.get("passes"), d.get("fit_seconds"), d.get("holds_chance"), d.get("attacked_outside"),
                   d.get("verdict"))


#: A detector's negative controls, in the order the campaign writes them (detectors.evaluation.retrained_controls).
CONTROLS: tuple[str, ...] = ("zero_magnitude", "shuffled_labels", "restored_channel")


@dataclass(frozen=True)
class DetectorControls:
    """One detector's negative controls on the reported stream, pooled over every point and
    pattern, and its attacked AUC; ``cells``: the same per cell (``point/pattern`` -> control or
    ``attacked`` -> entry; None in reports written before issue 23); ``seconds`` the controls'
    wall time (not compared)."""

    zero_magnitude: ControlAUC
    shuffled_labels: ControlAUC
    restored_channel: ControlAUC
    attacked: ControlAUC
    seconds: float | None = field(default=None, compare=False)
    cells: dict[str, dict[str, ControlAUC]] | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: getattr(self, k).to_json() for k in (*CONTROLS, "attacked")}
        if self.cells is not None:
            out["cells"] = {c: {k: e.to_json() for k, e in v.items()} for c, v in self.cells.items()}
        if self.seconds is not None:
            out["seconds"] = self.seconds
        return out

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> DetectorControls:
        cells = None if "cells" not in d else {c: {k: ControlAUC.from_json(e) for k, e in v.items()}
                                               for c, v in d["cells"].items()}
        return cls(*(ControlAUC.from_json(d[k]) for k in (*CONTROLS, "attacked")), seconds=d.get("seconds"), cells=cells)


@dataclass(frozen=True)
class LearningPoint:
    """The detector retrained on the first ``fraction`` of the training sessions: its pooled test AUC."""

    fraction: float
    sessions: int
    n_windows: int
    test_auc: float | None
    epochs: int | None

    def to_json(self) -> dict[str, Any]:
        return {"fraction": self.fraction, "sessions": self.sessions, "n_windows": self.n_windows,
                "test_auc": self.test_auc, "epochs": self.epochs}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> LearningPoint:
        return cls(d["fraction"], d["sessions"], d["n_windows"], d["test_auc"], d["epochs"])


#: A trained detector's history attributes, in the order the campaign writes them (when the detector has them).
HISTORY: tuple[str, ...] = ("loss_history", "val_history", "val_cls_history", "best_epoch", "stopped", "epochs")


@dataclass(frozen=True)
class DetectorInfo:
    """One (stream, detector)'s diagnostics: what it fits on, the training windows and cells, the
    validation and pooled test AUC, the learning curve and, for detectors trained in epochs, their
    history; the fit, scoring and training wall times (s) are not compared."""

    fits_on: str
    n_train_windows: int
    train_cells: dict[str, int]
    validation_auc: float | None
    test_auc_pooled: float | None
    learning_curve: list[LearningPoint]
    loss_history: list[float | None] | None = None
    val_history: list[float | None] | None = None
    val_cls_history: list[float | None] | None = None
    best_epoch: int | None = None
    stopped: str | None = None
    epochs: int | None = None
    fit_seconds: float | None = field(default=None, compare=False)
    score_seconds: float | None = field(default=None, compare=False)
    train_seconds: float | None = field(default=None, compare=False)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"fits_on": self.fits_on, "fit_seconds": self.fit_seconds,
                               "score_seconds": self.score_seconds, "n_train_windows": self.n_train_windows,
                               "train_cells": dict(self.train_cells), "validation_auc": self.validation_auc,
                               "test_auc_pooled": self.test_auc_pooled,
                               "learning_curve": [p.to_json() for p in self.learning_curve]}
        out.update({k: getattr(self, k) for k in HISTORY if getattr(self, k) is not None})
        if self.train_seconds is not None:
            out["train_seconds"] = self.train_seconds
        return out

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> DetectorInfo:
        return cls(d["fits_on"], d["n_train_windows"], dict(d["train_cells"]), d["validation_auc"], d["test_auc_pooled"],
                   [LearningPoint.from_json(p) for p in d["learning_curve"]], **{k: d.get(k) for k in HISTORY},
                   fit_seconds=d["fit_seconds"], score_seconds=d["score_seconds"], train_seconds=d.get("train_seconds"))


@dataclass(frozen=True)
class ComparisonCell:
    """One (point, pattern): the LSTM's floor against the best residual detector's (observation stream)."""

    lstm_floor_deg: float | None
    lstm_bound: str | None
    best_residual: str
    residual_floor_deg: float | None
    residual_bound: str | None
    lstm_lower: bool

    def to_json(self) -> dict[str, Any]:
        return {k.name: getattr(self, k.name) for k in fields(self)}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ComparisonCell:
        return cls(**{k.name: d[k.name] for k in fields(cls)})


@dataclass(frozen=True)
class Comparison:
    """Whether the learned detector's floor is below both residuals', per ``point/pattern`` cell."""

    cells: dict[str, ComparisonCell]
    lstm_lower_floor: int
    residual_lower_floor: int
    note: str

    def to_json(self) -> dict[str, Any]:
        return {"cells": {k: c.to_json() for k, c in self.cells.items()}, "lstm_lower_floor": self.lstm_lower_floor,
                "residual_lower_floor": self.residual_lower_floor, "note": self.note}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Comparison:
        return cls({k: ComparisonCell.from_json(c) for k, c in d["cells"].items()}, d["lstm_lower_floor"],
                   d["residual_lower_floor"], d["note"])


#: One simulated stage's physics efficiency (twin.throughput.stage_efficiency).
Efficiency = dict[str, float | int | None]


@dataclass(frozen=True)
class CampaignTimings:
    """The run's times (s): data generation (per split), the clean hours' simulation, this run's
    stages and wall time, per (stream/detector) fit and scoring, per detector the controls, the
    raw mj_step rate and each simulated stage's efficiency against it."""

    data_generation_s: float
    data_generation_by_split_s: dict[str, float]
    clean_hours_simulation_s: float | None
    stages_this_run_s: dict[str, float]
    this_run_wall_s: float
    fit_s: dict[str, float | None]
    score_and_rows_s: dict[str, float | None]
    controls_s: dict[str, float | None]
    note: str
    mj_step_per_s: float | None
    efficiency: dict[str, Efficiency] | None = None  #: None: a report written before efficiencies were kept
    efficiency_note: str | None = None

    def to_json(self) -> dict[str, Any]:
        out = {k.name: getattr(self, k.name) for k in fields(self)}
        return {k: v for k, v in out.items() if k not in ("efficiency", "efficiency_note") or v is not None}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> CampaignTimings:
        return cls(**{k.name: d[k.name] for k in fields(cls) if k.name in d})


@dataclass(frozen=True)
class CampaignResults:
    """What two runs of one campaign configuration share (the report without its run metadata)."""

    keys: CampaignKeys
    campaign_version: int
    config: CampaignConfig
    mode: str | None  #: None: a report written before campaigns had modes (teleoperation)
    source: str
    row_rate_hz: float | None
    decisions_per_hour: float | None
    floor_level: float
    points_evaluated: list[str]
    points_note: str
    sessions: dict[str, list[str]]
    session_counts: dict[str, int]
    windows: dict[str, dict[str, int]]  #: per split: clean and injected window counts
    clean_hours: HoursCount | None
    rows: list[Row]
    alarm_budgets: dict[str, list[AlarmBudget]]  #: per ``stream/detector``
    controls: dict[str, DetectorControls]  #: per detector, reported stream
    controls_note: str
    detector_info: dict[str, DetectorInfo | None]  #: per ``stream/detector`` (None: not fitted)
    lstm_vs_residuals: Comparison
    #: The configuration's keys as the report wrote them, when they are not all of CampaignConfig.to_dict's (a
    #: report written before a field existed; the field's default is what the campaign ran with).
    config_keys: tuple[str, ...] | None = field(default=None, compare=False, repr=False)

    def config_json(self) -> dict[str, Any]:
        """The configuration as the report writes it."""
        d = self.config.to_dict()
        return d if self.config_keys is None else {k: d[k] for k in self.config_keys}

    def to_json(self) -> dict[str, Any]:
        mode = {} if self.mode is None else {"mode": self.mode}
        return {
            "keys": self.keys.to_json(), "campaign_version": self.campaign_version, "config": self.config_json(),
            **mode, "source": self.source, "row_rate_hz": self.row_rate_hz,
            "decisions_per_hour": self.decisions_per_hour, "floor_level": self.floor_level,
            "points_evaluated": list(self.points_evaluated), "points_note": self.points_note,
            "sessions": {k: list(v) for k, v in self.sessions.items()}, "session_counts": dict(self.session_counts),
            "windows": {k: dict(v) for k, v in self.windows.items()},
            "clean_hours": None if self.clean_hours is None else self.clean_hours.to_json(),
            "rows": [r.to_json() for r in self.rows],
            "alarm_budgets": {k: [budget_to_json(b) for b in v] for k, v in self.alarm_budgets.items()},
            "controls": {k: c.to_json() for k, c in self.controls.items()}, "controls_note": self.controls_note,
            "detector_info": {k: {} if v is None else v.to_json() for k, v in self.detector_info.items()},
            "lstm_vs_residuals": self.lstm_vs_residuals.to_json(),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> CampaignResults:
        from experiments.campaign.config import CampaignConfig

        config = CampaignConfig.from_dict(d["config"])
        written = tuple(d["config"])
        return cls(
            CampaignKeys.from_json(d["keys"]), d["campaign_version"], config, d.get("mode"),
            d["source"], d["row_rate_hz"], d["decisions_per_hour"], d["floor_level"], list(d["points_evaluated"]),
            d["points_note"], {k: list(v) for k, v in d["sessions"].items()}, dict(d["session_counts"]),
            {k: dict(v) for k, v in d["windows"].items()},
            None if d["clean_hours"] is None else HoursCount.from_json(d["clean_hours"]),
            [Row.from_json(r) for r in d["rows"]],
            {k: [budget_from_json(b, f"alarm_budgets/{k}") for b in v] for k, v in d["alarm_budgets"].items()},
            {k: DetectorControls.from_json(c) for k, c in d["controls"].items()}, d["controls_note"],
            {k: DetectorInfo.from_json(v) if v else None for k, v in d["detector_info"].items()},
            Comparison.from_json(d["lstm_vs_residuals"]), None if written == tuple(config.to_dict()) else written)


@dataclass(frozen=True)
class CampaignMetadata:
    """What describes one run of a campaign, not its results: the command that ran it (None when
    called from Python), its timings, the stages it resumed from files and computed, and the
    evaluation folder it wrote."""

    timings: CampaignTimings
    resumed: list[str]
    computed: list[str]
    output: str
    command: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {"timings": self.timings.to_json(), "resumed": list(self.resumed), "computed": list(self.computed),
                "output": self.output}


@dataclass(frozen=True)
class CampaignReport:
    """A campaign's report: its ``results`` and the run's ``metadata``; ``to_json`` is the JSON that
    ``raven2-twin floors`` writes (``kind``, then ``command`` when there is one, the results, the
    metadata), ``from_json`` its inverse (ValueError naming ``where`` for another layout)."""

    KIND: ClassVar[str] = "floors"

    results: CampaignResults
    metadata: CampaignMetadata

    @property
    def rows(self) -> list[Row]:
        return self.results.rows

    @property
    def keys(self) -> CampaignKeys:
        return self.results.keys

    @property
    def config(self) -> CampaignConfig:
        return self.results.config

    def to_json(self) -> dict[str, Any]:
        head: dict[str, Any] = {"kind": self.KIND}
        if self.metadata.command is not None:
            head["command"] = self.metadata.command
        return finite({**head, **self.results.to_json(), **self.metadata.to_json()})

    @classmethod
    def from_json(cls, d: dict[str, Any], where: str = "campaign report") -> CampaignReport:
        if d.get("kind", cls.KIND) != cls.KIND:
            raise ValueError(f"{where}: kind {d.get('kind')!r}, expected {cls.KIND!r}")
        if d.get("campaign_version") != TYPED_VERSION:
            raise ValueError(f"{where}: campaign_version {d.get('campaign_version')!r}; the typed report reads version "
                             f"{TYPED_VERSION} (older layouts: experiments.reports.load_report's generic path)")
        try:
            results = CampaignResults.from_json(d)
            meta = CampaignMetadata(CampaignTimings.from_json(d["timings"]), list(d["resumed"]), list(d["computed"]),
                                    d["output"], d.get("command"))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"{where}: not a campaign report of version {TYPED_VERSION} ({exc!r})") from None
        return cls(results, meta)


# ------------------------------------------------------------------ reading any report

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
