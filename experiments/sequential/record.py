"""Typed records of the sequential evaluation, read and written once: ``SequentialReport`` and its
parts, each with ``to_json`` / ``from_json`` that give back the JSON ``raven2-twin sequential``
writes key for key (every committed ``results/sequential_*.json`` reads and re-writes unchanged).

A report is its ``results`` (``SequentialResults``: what two runs of one configuration share) and
its run ``metadata`` (``SequentialMetadata``: the command line, the checkout, timings, what was
resumed or computed, the output folder). Units are in the keys (``_s``, ``_mm``, ``_deg``,
``_per_h``); every definition is in experiments.sequential.evaluate's docstring (the report's
``definitions``).

Schema: ``SCHEMA_VERSION`` is written as ``schema_version``; a report written before the
records (no ``schema_version``) has the same layout and reads as ``schema_version`` None, and
writes back without it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from detectors.evaluation import AlarmBudget
from experiments.jsonio import read_json
from experiments.records import BUDGET_FIELD_ORDER, BUDGET_OPTIONAL, budget_from_json, budget_to_json
from experiments.sequential.config import SequentialConfig

#: Version of the sequential report's JSON layout.
SCHEMA_VERSION = 1
R = TypeVar("R")


# ------------------------------------------------------------------------------------ helpers


def _keys(d: object, names: Sequence[str], where: str, optional: Sequence[str] = ()) -> dict[str, Any]:
    """``d`` checked to be a JSON object with the keys ``names`` (and perhaps ``optional``), no other."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(d).__name__}")
    missing = [n for n in names if n not in d]
    extra = [k for k in d if k not in names and k not in optional]
    if missing or extra:
        raise ValueError(f"{where}: missing keys {missing}, unexpected keys {extra}")
    return d


def _names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in fields(cls))


def _list(d: object, where: str, item: Callable[[Any, str], R]) -> tuple[R, ...]:
    if not isinstance(d, list):
        raise ValueError(f"{where}: expected a JSON list, got {type(d).__name__}")
    return tuple(item(x, f"{where}[{i}]") for i, x in enumerate(d))


def _pair(v: object) -> tuple[float, float] | None:
    return None if v is None else (v[0], v[1])  # type: ignore[index]


def _maybe_tuple(v: list[str] | None) -> tuple[str, ...] | None:
    return None if v is None else tuple(v)


def _flat(obj: object) -> dict[str, Any]:
    """A record of JSON scalars as its JSON object, in field order (tuples as lists)."""
    return {f.name: list(v) if isinstance(v := getattr(obj, f.name), tuple) else v for f in fields(obj)}  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- clean-hour budgets


def _budget(d: object, where: str) -> AlarmBudget:
    """An alarm budget of a sequential report (its keys an AlarmBudget's fields, the optional ones perhaps not)."""
    return budget_from_json(_keys(d, [k for k in BUDGET_FIELD_ORDER if k not in BUDGET_OPTIONAL], where,
                                  sorted(BUDGET_OPTIONAL)), where)


@dataclass(frozen=True)
class SpreadRate:
    """The 5/50/95 % points of a budget's measured rate over the re-splits (alarms per hour)."""

    q05: float
    q50: float
    q95: float


@dataclass(frozen=True)
class ThresholdSpread:
    """A budget's measured rate over random re-splits of the pooled clean streams
    (detectors.sequential.threshold_spread); ``rate_per_h`` None when no re-split allows an alarm."""

    budget_per_h: float
    resplits: int
    rate_per_h: SpreadRate | None
    above_budget: float | None
    above_twice: float | None

    def to_json(self) -> dict[str, Any]:
        d = _flat(self)
        d["rate_per_h"] = None if self.rate_per_h is None else _flat(self.rate_per_h)
        return d

    @classmethod
    def from_json(cls, d: object, where: str = "threshold_spread") -> ThresholdSpread:
        d = _keys(d, _names(cls), where)
        r = d["rate_per_h"]
        return cls(**{**d, "rate_per_h": None if r is None else SpreadRate(**_keys(r, _names(SpreadRate),
                                                                                   f"{where}.rate_per_h"))})


@dataclass(frozen=True)
class ConditionRate:
    """The measured rate at one budget's threshold on one lane condition's measurement streams."""

    budget_per_h: float
    hours: float
    alarms: int
    rate_per_h: float
    rate_ci: tuple[float, float]

    def to_json(self) -> dict[str, Any]:
        return _flat(self)

    @classmethod
    def from_json(cls, d: object, where: str = "rate_by_condition") -> ConditionRate:
        d = _keys(d, _names(cls), where)
        return cls(**{**d, "rate_ci": _pair(d["rate_ci"])})


@dataclass(frozen=True)
class SplitMean:
    """Mean standardised clean score per clean-hour split (None: the split has no stream)."""

    calibration: float | None
    measurement: float | None


@dataclass(frozen=True)
class DetectorBudgets:
    """One detector's CUSUM budgets on the clean hours, their re-split spread, the rate per lane
    condition (``generator/load``), the stream counts and the mean clean z per split."""

    budgets: tuple[AlarmBudget, ...]  #: their JSON in the fields' order (records.BUDGET_FIELD_ORDER)
    threshold_spread: tuple[ThresholdSpread, ...]
    rate_by_condition: dict[str, tuple[ConditionRate, ...]]
    calibration_streams: int
    measurement_streams: int
    clean_z_mean: SplitMean

    def budget(self, budget_per_h: float) -> AlarmBudget:
        """The budget at ``budget_per_h`` (KeyError when there is none)."""
        for b in self.budgets:
            if b.budget_per_h == budget_per_h:
                return b
        raise KeyError(f"no sequential budget at {budget_per_h:g}/h")

    def thresholds(self) -> list[float | None]:
        """Each budget's threshold, in budget order."""
        return [b.threshold for b in self.budgets]

    def to_json(self) -> dict[str, Any]:
        return {"budgets": [budget_to_json(b, BUDGET_FIELD_ORDER) for b in self.budgets],
                "threshold_spread": [s.to_json() for s in self.threshold_spread],
                "rate_by_condition": {c: [r.to_json() for r in rs] for c, rs in self.rate_by_condition.items()},
                "calibration_streams": self.calibration_streams, "measurement_streams": self.measurement_streams,
                "clean_z_mean": _flat(self.clean_z_mean)}

    @classmethod
    def from_json(cls, d: object, where: str = "sequential_budgets") -> DetectorBudgets:
        d = _keys(d, _names(cls), where)
        rbc = _keys(d["rate_by_condition"], list(d["rate_by_condition"]), f"{where}.rate_by_condition")
        return cls(_list(d["budgets"], f"{where}.budgets", _budget),
                   _list(d["threshold_spread"], f"{where}.threshold_spread", ThresholdSpread.from_json),
                   {c: _list(rs, f"{where}.rate_by_condition.{c}", ConditionRate.from_json) for c, rs in rbc.items()},
                   d["calibration_streams"], d["measurement_streams"],
                   SplitMean(**_keys(d["clean_z_mean"], _names(SplitMean), f"{where}.clean_z_mean")))


@dataclass(frozen=True)
class CleanHours:
    """How much clean time set and measured the budgets: hours and decisions per split."""

    hours: dict[str, float]
    decisions: dict[str, int]

    def to_json(self) -> dict[str, Any]:
        return {"hours": dict(self.hours), "decisions": dict(self.decisions)}

    @classmethod
    def from_json(cls, d: object, where: str = "clean_hours") -> CleanHours:
        d = _keys(d, _names(cls), where)
        return cls(dict(d["hours"]), dict(d["decisions"]))


@dataclass(frozen=True)
class CleanHourBudgets:
    """The budgets stage's output: the clean hours' row rate (rows/s) and size, each base
    detector's budgets (keyed by the base detector's name) and, per detector that has one, its
    largest normalised clean residual per channel on the calibration hours (``clean_peaks``)."""

    row_rate_hz: float
    clean_hours: CleanHours
    detectors: dict[str, DetectorBudgets]
    clean_peaks: dict[str, np.ndarray] = field(default_factory=dict)


# ------------------------------------------------------------------------------ trials and goal


@dataclass(frozen=True)
class Quantiles:
    """Median, quartiles and range of some trials' values (all None over no trial)."""

    median: float | None
    q25: float | None
    q75: float | None
    min: float | None
    max: float | None

    @classmethod
    def of(cls, x: Sequence[float]) -> Quantiles:
        """Of the values ``x`` (empty: all None)."""
        import numpy as np

        if not len(x):
            return cls(None, None, None, None, None)
        a = np.asarray(x, float)
        return cls(float(np.median(a)), float(np.quantile(a, 0.25)), float(np.quantile(a, 0.75)), float(a.min()),
                   float(a.max()))

    @classmethod
    def from_json(cls, d: object, where: str = "quantiles") -> Quantiles:
        return cls(**_keys(d, _names(cls), where))


@dataclass(frozen=True)
class TrialRow:
    """One (mode, point, pattern, magnitude, detector, budget) of the persistent trials
    (definitions: experiments.sequential.evaluate)."""

    mode: str
    point: str
    pattern: str
    magnitude_deg: float
    detector: str
    base_detector: str
    budget_per_h: float
    threshold: float | None
    estimable: bool
    rate_per_h: float | None
    rate_ci: tuple[float, float] | None
    n_trials: int
    detection_probability: float | None
    delay_frames: Quantiles
    tip_mm_at_detection: Quantiles
    peak_physical_mm: Quantiles
    t_0p5mm_s: float | None
    t_1mm_s: float | None
    n_crossing_1mm: int
    before_1mm: float | None

    def to_json(self) -> dict[str, Any]:
        d = _flat(self)
        for q in ("delay_frames", "tip_mm_at_detection", "peak_physical_mm"):
            d[q] = _flat(d[q])
        return d

    @classmethod
    def from_json(cls, d: object, where: str = "rows") -> TrialRow:
        d = _keys(d, _names(cls), where)
        q = {k: Quantiles.from_json(d[k], f"{where}.{k}") for k in ("delay_frames", "tip_mm_at_detection",
                                                                     "peak_physical_mm")}
        return cls(**{**d, **q, "rate_ci": _pair(d["rate_ci"])})


@dataclass(frozen=True)
class GoalRow:
    """Per (point, pattern, detector, budget): whether the alarm comes before the tip moved 1 mm."""

    mode: str
    point: str
    pattern: str
    detector: str
    budget_per_h: float
    estimable: bool
    moves_1mm: bool
    trials_crossing_1mm: int
    caught_before_1mm_fraction: float | None
    caught_before_1mm: bool
    magnitudes_moving_1mm: tuple[float, ...]

    def to_json(self) -> dict[str, Any]:
        return _flat(self)

    @classmethod
    def from_json(cls, d: object, where: str = "goal") -> GoalRow:
        d = _keys(d, _names(cls), where)
        return cls(**{**d, "magnitudes_moving_1mm": tuple(d["magnitudes_moving_1mm"])})


@dataclass(frozen=True)
class CleanTrialAlarms:
    """Whether a session's clean trial raised an alarm within the horizon, per budget (alarms/h)."""

    session: str
    detector: str
    alarms_within_horizon: dict[float, bool]

    def to_json(self) -> dict[str, Any]:
        return {"session": self.session, "detector": self.detector,
                "alarms_within_horizon": {str(b): a for b, a in self.alarms_within_horizon.items()}}

    @classmethod
    def from_json(cls, d: object, where: str = "clean_trial_alarms") -> CleanTrialAlarms:
        d = _keys(d, _names(cls), where)
        raw = d["alarms_within_horizon"]
        out = {float(k): v for k, v in raw.items()}
        if [str(b) for b in out] != list(raw):
            raise ValueError(f"{where}.alarms_within_horizon: keys {list(raw)} are not budgets written as floats")
        return cls(d["session"], d["detector"], out)


# ---------------------------------------------------------------------------- adaptive attacker


@dataclass(frozen=True)
class AdaptiveRate:
    """One ramp rate of the adaptive attacker at one (point, detector, budget)."""

    final_deg: float
    rate_deg_per_s: float
    alarm_after_s: float | None
    simulated_s: float
    undetected_tip_mm: float
    censored: bool
    before_clean_alarm: bool | None

    def to_json(self) -> dict[str, Any]:
        return _flat(self)

    @classmethod
    def from_json(cls, d: object, where: str = "rates") -> AdaptiveRate:
        return cls(**_keys(d, _names(cls), where))


@dataclass(frozen=True)
class AdaptiveRow:
    """The adaptive attacker's result at one (point, detector, budget): the largest undetected
    physical tip displacement over the rates tried (a lower bound of an optimal attacker's)."""

    mode: str
    point: str
    detector: str
    base_detector: str
    budget_per_h: float
    estimable: bool
    threshold: float | None
    undetected_tip_mm: float | None
    censored: bool | None
    best_rate_deg_per_s: float | None
    clean_stream_alarm_after_s: float | None
    set_by_false_alarm: bool | None
    rates: tuple[AdaptiveRate, ...]
    #: the analytic bound of the undetected tip displacement (mm) where one is derived
    #: (experiments.sequential.evaluate.undetected_bound), and how; None in reports before issue 24
    bound_tip_mm: float | None = None
    bound: str | None = None

    def to_json(self) -> dict[str, Any]:
        d = _flat(self)
        d["rates"] = [r.to_json() for r in self.rates]
        if self.bound is None:
            del d["bound_tip_mm"], d["bound"]
        return d

    @classmethod
    def from_json(cls, d: object, where: str = "adaptive") -> AdaptiveRow:
        names = tuple(n for n in _names(cls) if n not in ("bound_tip_mm", "bound"))
        d = _keys(d, names, where, optional=("bound_tip_mm", "bound"))
        return cls(**{**d, "rates": _list(d["rates"], f"{where}.rates", AdaptiveRate.from_json)})


# ------------------------------------------------------------------------------------- metadata


@dataclass(frozen=True)
class StageEfficiency:
    """A simulated stage's physics cost against the physics limit (twin.throughput.stage_efficiency)."""

    ticks: int
    wall_s: float
    parallel: int
    substeps: int
    mj_step_per_s: float | None
    limit_s: float | None
    efficiency: float | None
    mj_step_equivalents: float | None
    #: the raw rate probed right before and right after the stage, and the efficiency at each (the
    #: faster probe first); None in a report made before the stages were probed at both ends
    mj_step_probes: tuple[float, float] | None = None
    efficiency_range: tuple[float, float] | None = None

    def to_json(self) -> dict[str, Any]:
        return {k: v for k, v in _flat(self).items() if k not in _PROBED or v is not None}

    @classmethod
    def from_json(cls, d: object, where: str = "efficiency") -> StageEfficiency:
        d = _keys(d, [n for n in _names(cls) if n not in _PROBED], where, optional=_PROBED)
        return cls(**{k: tuple(v) if k in _PROBED and v is not None else v for k, v in d.items()})


_PROBED = ("mj_step_probes", "efficiency_range")  # StageEfficiency's fields a report made before them lacks


@dataclass(frozen=True)
class SequentialTimings:
    """This run's wall seconds per stage (a resumed stage counts only its loading), the raw
    mj_step rate, and each simulated stage's efficiency (None: a report from before they were
    recorded, written without the keys)."""

    campaign_s: float
    budgets_s: float
    persistent_trials_s: float
    adaptive_s: float
    this_run_wall_s: float
    mj_step_per_s: float | None
    efficiency: dict[str, StageEfficiency] | None
    efficiency_note: str | None
    note: str

    def to_json(self) -> dict[str, Any]:
        d = _flat(self)
        if self.efficiency is None:
            del d["efficiency"]
        else:
            d["efficiency"] = {k: e.to_json() for k, e in self.efficiency.items()}
        if self.efficiency_note is None:
            del d["efficiency_note"]
        return d

    @classmethod
    def from_json(cls, d: object, where: str = "timings") -> SequentialTimings:
        opt = ("efficiency", "efficiency_note")
        d = _keys(d, [n for n in _names(cls) if n not in opt], where, opt)
        eff = d.get("efficiency")
        return cls(**{**d, "efficiency": None if eff is None else
                      {k: StageEfficiency.from_json(e, f"{where}.efficiency.{k}") for k, e in eff.items()},
                      "efficiency_note": d.get("efficiency_note")})


@dataclass(frozen=True)
class GitState:
    """The checkout's commit and whether its tracked files differed from it (None outside git)."""

    commit: str | None
    dirty: bool | None


@dataclass(frozen=True)
class SequentialMetadata:
    """What differs between two runs of one configuration: the command line (None when run from
    Python), the checkout, this run's timings, the campaign's timings (the campaign report's own
    JSON), and (None in reports from before the stage store: not written) the output folder and
    the stages this run resumed from their files or computed."""

    command: str | None
    git: GitState
    timings: SequentialTimings
    campaign_timings: dict[str, Any]
    output: str | None = None
    resumed: tuple[str, ...] | None = None
    computed: tuple[str, ...] | None = None


# --------------------------------------------------------------------------------------- report


@dataclass(frozen=True)
class StageKeys:
    """Content keys of the persistent trials and the adaptive runs (SequentialConfig.key)."""

    trials: str
    adaptive: str


@dataclass(frozen=True)
class RealMotionCheck:
    """A full-rate jerk detector's threshold at one budget against the real teleoperated run
    (detectors.full_rate.Jerk.real_scores): the run's decisions (blocks of a window's rows, as the
    clean hours count them), those holding a row above the threshold, their rate per hour with its
    Clopper-Pearson interval, and the run's largest score (1 by the scale's definition)."""

    detector: str
    budget_per_h: float
    threshold: float | None
    real_seconds: float
    real_decisions: int
    real_alarms: int | None
    rate_per_h: float | None
    rate_ci: tuple[float, float] | None
    real_max_score: float

    def to_json(self) -> dict[str, Any]:
        return _flat(self)

    @classmethod
    def from_json(cls, d: object, where: str = "real_motion") -> RealMotionCheck:
        d = _keys(d, _names(cls), where)
        return cls(**{**d, "rate_ci": _pair(d["rate_ci"])})


@dataclass(frozen=True)
class SequentialResults:
    """What two runs of one configuration share: the configuration, the keys, the clean-hour
    budgets (keyed by the sequential detector's name), the persistent trials' rows, the goal, the
    clean trials' alarms, the adaptive attacker's rows and the definitions (the evaluation's
    docstring)."""

    config: SequentialConfig
    campaign_config: dict[str, Any]  #: the campaign's CampaignConfig.to_dict, as the campaign wrote it
    campaign_keys: dict[str, str | None]
    keys: StageKeys
    drift: float
    row_rate_hz: float
    clean_hours: CleanHours
    sequential_budgets: dict[str, DetectorBudgets]
    rows: tuple[TrialRow, ...]
    goal: tuple[GoalRow, ...]
    clean_trial_alarms: tuple[CleanTrialAlarms, ...]
    adaptive: tuple[AdaptiveRow, ...]
    definitions: str
    #: the full-rate jerk thresholds against the real run (empty: no full-rate detector, or a report before them)
    real_motion: tuple[RealMotionCheck, ...] = ()

    @property
    def mode(self) -> str:
        """teleoperation or autonomous."""
        return self.config.mode


#: Top-level keys, in the order written: (key, part) with part ``results``, ``metadata`` or ``head``.
_LAYOUT: tuple[tuple[str, str], ...] = (
    ("kind", "head"), ("schema_version", "head"), ("command", "metadata"), ("mode", "results"), ("git", "metadata"),
    ("config", "results"), ("campaign_config", "results"), ("campaign_keys", "results"), ("keys", "results"),
    ("drift", "results"), ("row_rate_hz", "results"), ("clean_hours", "results"), ("sequential_budgets", "results"),
    ("rows", "results"), ("goal", "results"), ("clean_trial_alarms", "results"), ("adaptive", "results"),
    ("real_motion", "results"), ("timings", "metadata"), ("campaign_timings", "metadata"), ("output", "metadata"),
    ("resumed", "metadata"), ("computed", "metadata"), ("definitions", "results"))
#: Top-level keys a report may lack (older reports; a report run from Python has no command line).
_OPTIONAL = ("schema_version", "command", "output", "resumed", "computed", "real_motion")


@dataclass(frozen=True)
class SequentialReport:
    """A sequential evaluation's report: ``results`` apart from the run's ``metadata``.
    ``schema_version`` None: read from a report written before the layout was versioned."""

    results: SequentialResults
    metadata: SequentialMetadata
    schema_version: int | None = SCHEMA_VERSION

    KIND = "sequential"

    @property
    def mode(self) -> str:
        """teleoperation or autonomous."""
        return self.results.mode

    def to_json(self) -> dict[str, Any]:
        """The report's JSON, key for key as ``raven2-twin sequential`` writes it."""
        r, m = self.results, self.metadata
        value: dict[str, Any] = {
            "kind": self.KIND, "schema_version": self.schema_version, "command": m.command, "mode": r.mode,
            "git": _flat(m.git), "config": r.config.to_dict(), "campaign_config": dict(r.campaign_config),
            "campaign_keys": dict(r.campaign_keys), "keys": _flat(r.keys), "drift": r.drift, "row_rate_hz": r.row_rate_hz,
            "clean_hours": r.clean_hours.to_json(),
            "sequential_budgets": {d: b.to_json() for d, b in r.sequential_budgets.items()},
            "rows": [x.to_json() for x in r.rows], "goal": [x.to_json() for x in r.goal],
            "clean_trial_alarms": [x.to_json() for x in r.clean_trial_alarms], "adaptive": [x.to_json() for x in r.adaptive],
            "real_motion": [x.to_json() for x in r.real_motion] if r.real_motion else None,
            "timings": m.timings.to_json(), "campaign_timings": m.campaign_timings, "output": m.output,
            "resumed": None if m.resumed is None else list(m.resumed),
            "computed": None if m.computed is None else list(m.computed), "definitions": r.definitions}
        return {k: value[k] for k, _ in _LAYOUT if not (k in _OPTIONAL and value[k] is None)}

    @classmethod
    def from_json(cls, doc: object, where: str = "sequential report") -> SequentialReport:
        """Inverse of ``to_json``; ValueError naming ``where`` and the field for anything else."""
        d = _keys(doc, [k for k, _ in _LAYOUT if k not in _OPTIONAL], where, _OPTIONAL)
        if d["kind"] != cls.KIND:
            raise ValueError(f"{where}: kind {d['kind']!r}, expected {cls.KIND!r}")
        version = d.get("schema_version")
        if version is not None and version != SCHEMA_VERSION:
            raise ValueError(f"{where}: schema_version {version!r}, this code reads {SCHEMA_VERSION}")
        config = SequentialConfig.from_dict(_keys(d["config"], list(d["config"]), f"{where}.config"), f"{where}.config")
        if d["mode"] != config.mode:
            raise ValueError(f"{where}: mode {d['mode']!r} is not the configuration's {config.mode!r}")
        budgets = _keys(d["sequential_budgets"], list(d["sequential_budgets"]), f"{where}.sequential_budgets")
        results = SequentialResults(
            config, dict(d["campaign_config"]), dict(d["campaign_keys"]),
            StageKeys(**_keys(d["keys"], _names(StageKeys), f"{where}.keys")), d["drift"], d["row_rate_hz"],
            CleanHours.from_json(d["clean_hours"], f"{where}.clean_hours"),
            {n: DetectorBudgets.from_json(b, f"{where}.sequential_budgets.{n}") for n, b in budgets.items()},
            _list(d["rows"], f"{where}.rows", TrialRow.from_json), _list(d["goal"], f"{where}.goal", GoalRow.from_json),
            _list(d["clean_trial_alarms"], f"{where}.clean_trial_alarms", CleanTrialAlarms.from_json),
            _list(d["adaptive"], f"{where}.adaptive", AdaptiveRow.from_json), d["definitions"],
            _list(d.get("real_motion", []), f"{where}.real_motion", RealMotionCheck.from_json))
        metadata = SequentialMetadata(
            d.get("command"), GitState(**_keys(d["git"], _names(GitState), f"{where}.git")),
            SequentialTimings.from_json(d["timings"], f"{where}.timings"), dict(d["campaign_timings"]), d.get("output"),
            _maybe_tuple(d.get("resumed")), _maybe_tuple(d.get("computed")))
        return cls(results, metadata, version)

    @classmethod
    def load(cls, path: str | Path) -> SequentialReport:
        """Read a sequential report's JSON file (ValueError naming the file and the field)."""
        return cls.from_json(read_json(path), str(path))
