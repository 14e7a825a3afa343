"""A campaign's configuration: what decides its numbers, its presets, and the keys of its stages.

Three keys, so that a change re-runs only what it changes (experiments/campaign/runner.py):
the **sessions** key (the benign sessions and their injected windows) and the **hours** key (the
clean procedure hours of the alarm budgets) hash the configuration fields they read, the twin's
parameters and a fingerprint of the code that simulates and windows (twin/, the MJCF,
detectors/windows.py and the campaign's simulation modules); the **evaluation** key hashes both
data keys, the evaluation fields (detectors, their options, bootstrap count, budgets, streams)
and the code that fits and evaluates (detectors/, the campaign's evaluation modules). A changed
bootstrap count therefore reuses every simulated session and clean hour.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from detectors.evaluation import BUDGETS_PER_HOUR
from detectors.registry import DETECTORS, STREAMS, spec
from experiments.stages import code_fingerprint, content_key
from twin.atomic import write_text
from twin.injection import PATTERNS, POINTS
from twin.params import LOADS
from twin.timebase import TICKS_PER_S

#: Bump when the campaign's report for the same configuration and data changes.
CAMPAIGN_VERSION = 2
#: Bump when the simulated sessions or clean hours for the same configuration change.
DATA_VERSION = 2
#: Benign command generators.
GENERATORS: tuple[str, ...] = ("teleop", "sweep")
SPLITS: tuple[str, ...] = ("train", "validation", "test")
#: The clean hours' two splits: thresholds are set on the first, false alarms measured on the second.
HOUR_SPLITS: tuple[str, ...] = ("calibration", "measurement")
#: Test sessions below which no bootstrap interval is reported.
MIN_CI_SESSIONS = 12

#: The fast path's campaign options: converged by early stopping on the validation sessions.
LSTM_OPTIONS: dict[str, Any] = {"hidden": 64, "layers": 2, "batch_size": 64, "max_epochs": 150, "patience": 12,
                                "learning_rate": 1e-3, "balance": True, "threads": 1}
DEFAULT_DETECTOR_OPTIONS: dict[str, dict[str, Any]] = {"lstm": LSTM_OPTIONS, "tracking": {"max_lead": 5}}

#: Configuration fields each stage reads (the rest of the fields are the evaluation's).
SESSION_FIELDS: tuple[str, ...] = (
    "mode", "loads", "generators", "train_seeds", "validation_seeds", "test_seeds", "duration_s", "scored_from_s",
    "magnitude_min_deg", "magnitude_max_deg", "n_magnitudes", "points", "patterns", "joints", "positives_per_session",
    "train_positives_per_window", "train_stride", "log_rate_hz", "torque_logging", "data_max_seconds", "seed",
)
HOURS_FIELDS: tuple[str, ...] = (
    "mode", "loads", "generators", "scored_from_s", "log_rate_hz", "seed", "calibration_hours",
    "measurement_hours", "clean_lanes", "clean_chunk_s", "clean_segment_s", "clean_stream_s",
)
#: Sources whose text decides each stage's simulated data, and those that decide the evaluation.
DATA_CODE: dict[str, tuple[str, ...]] = {
    "sessions": ("twin/*.py", "models/*.xml", "detectors/windows.py", "experiments/campaign/sessions.py"),
    "hours": ("twin/*.py", "models/*.xml", "detectors/windows.py", "detectors/rows.py",
              "experiments/campaign/sessions.py", "experiments/campaign/hours.py"),
}
EVAL_CODE: tuple[str, ...] = ("detectors/*.py", "experiments/campaign/rows.py", "experiments/campaign/runner.py")


@dataclass(frozen=True)
class CampaignConfig:
    """Everything that decides a campaign's numbers (JSON round-trip; presets ``quick``, ``full``).

    ``mode``: teleoperation or autonomous (twin.autonomous; sessions and clean hours under the
    task-level controller, C simulated). Sessions: split ``s`` has one session per seed in
    ``<s>_seeds``; session i of a split uses
    generator ``generators[i % len]`` and load ``loads[(i // len(generators)) % len]`` (an
    ``idle`` load holds still), ``duration_s`` long. Scored windows start at ``scored_from_s``.
    Magnitudes: ``n_magnitudes`` log-spaced from ``magnitude_min_deg`` to ``magnitude_max_deg``
    (degrees of joint deviation). ``joints`` maps each pattern to the 0-based rotary joint it
    targets (the paper: J1 for all three). ``detector_options``: per detector, the keyword
    arguments of its configuration (detectors.registry). Clean hours: at least
    ``calibration_hours`` and ``measurement_hours`` of clean procedure telemetry on different long
    sessions of equal length (the calibration split in ``clean_lanes`` of them, or each
    ``clean_stream_s`` long when that is set: a sequential detector's continuous stream), cycling
    loads and generators, commands generated in ``clean_segment_s`` pieces, simulated in
    ``clean_chunk_s`` chunks (h, s; experiments/campaign/hours.py).
    """

    name: str = "full"
    #: ``teleoperation`` (the commands drive the servo) or ``autonomous`` (they are the path of the
    #: task-level controller that reads the reported pose, twin.autonomous; no noise pattern)
    mode: str = "teleoperation"
    loads: tuple[str, ...] = ("unloaded", "500g")
    generators: tuple[str, ...] = GENERATORS
    train_seeds: tuple[int, ...] = tuple(range(100, 124))
    validation_seeds: tuple[int, ...] = tuple(range(200, 206))
    test_seeds: tuple[int, ...] = tuple(range(300, 312))
    duration_s: float = 60.0
    scored_from_s: float = 0.5
    magnitude_min_deg: float = 0.001
    magnitude_max_deg: float = 3.0
    n_magnitudes: int = 12
    points: tuple[str, ...] = POINTS
    patterns: tuple[str, ...] = PATTERNS
    joints: tuple[tuple[str, int], ...] = (("step", 0), ("ramp", 0), ("noise", 0))
    positives_per_session: int = 10
    train_positives_per_window: int = 2
    train_stride: int = 10
    streams: tuple[str, ...] = STREAMS
    detectors: tuple[str, ...] = DETECTORS
    detector_options: dict[str, dict[str, Any]] = field(default_factory=lambda: json.loads(json.dumps(DEFAULT_DETECTOR_OPTIONS)))
    n_boot: int = 500
    #: fractions of the training sessions a learned detector is also trained on (same options):
    #: its test AUC against the amount of data (whether data volume limits it)
    learning_curve: tuple[float, ...] = (0.25, 0.5)
    budgets_per_hour: tuple[float, ...] = BUDGETS_PER_HOUR
    #: rows/s of the twin's logs; None: the twin's own (TwinParams.log_rate_hz). With --data each
    #: log's own rate (read from its timestamps) is used and this is ignored.
    log_rate_hz: float | None = None
    torque_logging: str = "execution"
    data_max_seconds: float | None = None  #: --data: at most this much of each log (s); None: all
    seed: int = 0
    calibration_hours: float = 10.5
    measurement_hours: float = 10.5
    clean_lanes: int = 8
    clean_chunk_s: float = 60.0
    clean_segment_s: float = 600.0
    #: a clean lane's length when set (s, whole segments): the continuous stream a sequential
    #: detector is thresholded and measured on (experiments.sequential); None: lanes sized by
    #: ``clean_lanes``
    clean_stream_s: float | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list):
                object.__setattr__(self, f.name, tuple(tuple(x) if isinstance(x, list) else x for x in v))
        from twin.autonomous import check_mode

        check_mode(self.mode)
        if self.mode == "autonomous" and "noise" in self.patterns:
            raise ValueError("CampaignConfig: autonomous mode does not support the noise pattern (twin.autonomous: the "
                             "controller's continued runs would redraw it every period); give patterns without it")
        bad = [x for x in self.loads if x not in LOADS]
        if not self.loads or bad:
            raise ValueError(f"CampaignConfig.loads {bad or '()'}: expected some of {', '.join(LOADS)}")
        if not self.generators or any(g not in GENERATORS for g in self.generators):
            raise ValueError(f"CampaignConfig.generators {self.generators}: expected some of {', '.join(GENERATORS)}")
        if not self.train_seeds or not self.test_seeds:
            raise ValueError("CampaignConfig: need at least one training and one test session")
        seen: set[int] = set()
        for split in SPLITS:
            seeds = self.seeds(split)
            if len(set(seeds)) != len(seeds) or seen & set(seeds):
                raise ValueError(f"CampaignConfig: session seeds must be distinct within and across splits ({split})")
            seen |= set(seeds)
        if not self.duration_s > 0 or not 0 <= self.scored_from_s < self.duration_s:
            raise ValueError("CampaignConfig: need duration_s > 0 and 0 <= scored_from_s < duration_s")
        if not 0 < self.magnitude_min_deg < self.magnitude_max_deg or self.n_magnitudes < 2:
            raise ValueError("CampaignConfig: need 0 < magnitude_min_deg < magnitude_max_deg and n_magnitudes >= 2")
        if not self.points or any(p not in POINTS for p in self.points):
            raise ValueError(f"CampaignConfig.points {self.points}: expected some of {', '.join(POINTS)}")
        if not self.patterns or any(p not in PATTERNS for p in self.patterns):
            raise ValueError(f"CampaignConfig.patterns {self.patterns}: expected some of {', '.join(PATTERNS)}")
        order = {p: i for i, p in enumerate(PATTERNS)}
        object.__setattr__(self, "joints", tuple(sorted(((str(p), int(j)) for p, j in self.joints),
                                                        key=lambda pj: (order.get(pj[0], len(order)), pj[0]))))
        joints = dict(self.joints)
        missing = [p for p in self.patterns if p not in joints]
        if missing or any(j not in (0, 1) for j in joints.values()):
            raise ValueError(f"CampaignConfig.joints {joints}: need a rotary joint (0 or 1) for each of {self.patterns}")
        if not self.streams or any(s not in STREAMS for s in self.streams):
            raise ValueError(f"CampaignConfig.streams {self.streams}: expected some of {', '.join(STREAMS)}")
        if not self.detectors or any(d not in DETECTORS for d in self.detectors):
            raise ValueError(f"CampaignConfig.detectors {self.detectors}: expected some of {', '.join(DETECTORS)}")
        if not isinstance(self.detector_options, dict):
            raise ValueError("CampaignConfig.detector_options: expected a mapping of detector name to options")
        for name, opts in self.detector_options.items():
            if not isinstance(opts, dict):
                raise ValueError(f"CampaignConfig.detector_options[{name!r}]: expected a mapping of option to value")
            spec(name).check_options(opts)
        if self.positives_per_session < 1 or self.train_positives_per_window < 1 or self.train_stride < 1:
            raise ValueError("CampaignConfig: positives_per_session, train_positives_per_window and train_stride must be >= 1")
        if any(not 0 < f < 1 for f in self.learning_curve):
            raise ValueError(f"CampaignConfig.learning_curve {self.learning_curve}: fractions must be in (0, 1)")
        if self.n_boot < 1 or not self.budgets_per_hour or min(self.budgets_per_hour) <= 0:
            raise ValueError("CampaignConfig: need n_boot >= 1 and positive alarm budgets")
        if self.torque_logging not in ("execution", "controller"):
            raise ValueError(f"CampaignConfig.torque_logging {self.torque_logging!r}: expected execution or controller")
        if self.calibration_hours < 0 or self.measurement_hours < 0 or self.clean_lanes < 1:
            raise ValueError("CampaignConfig: need calibration_hours, measurement_hours >= 0 and clean_lanes >= 1")
        if not (0 < self.clean_chunk_s <= self.clean_segment_s) or self.scored_from_s >= self.clean_segment_s:
            raise ValueError("CampaignConfig: need 0 < clean_chunk_s <= clean_segment_s and scored_from_s < clean_segment_s")
        if self.clean_stream_s is not None and not (
                self.clean_stream_s >= self.clean_segment_s
                and abs(self.clean_stream_s / self.clean_segment_s - round(self.clean_stream_s / self.clean_segment_s)) < 1e-9):
            raise ValueError(f"CampaignConfig.clean_stream_s: expected None or a whole number of clean_segment_s "
                             f"({self.clean_segment_s} s), got {self.clean_stream_s}")
        ratio = self.clean_segment_s / self.clean_chunk_s
        chunk_ticks = self.clean_chunk_s * TICKS_PER_S
        if abs(ratio - round(ratio)) > 1e-9 or abs(chunk_ticks - round(chunk_ticks)) > 1e-6:
            raise ValueError(f"CampaignConfig: clean_chunk_s {self.clean_chunk_s} must be whole milliseconds and divide "
                             f"clean_segment_s {self.clean_segment_s}")

    # -- derived --

    def seeds(self, split: str) -> tuple[int, ...]:
        """Session seeds of ``split``."""
        return {"train": self.train_seeds, "validation": self.validation_seeds, "test": self.test_seeds}[split]

    @property
    def magnitudes_deg(self) -> np.ndarray:
        """The nominal magnitude grid, degrees of joint deviation (log-spaced)."""
        return np.geomspace(self.magnitude_min_deg, self.magnitude_max_deg, self.n_magnitudes)

    def joint_of(self, pattern: str) -> int:
        """The 0-based joint ``pattern`` targets."""
        return dict(self.joints)[pattern]

    def options(self, detector: str) -> dict[str, Any]:
        """The options of ``detector`` (its configuration's defaults where none are given); the
        campaign's seed seeds every detector that takes one."""
        opts = dict(self.detector_options.get(detector, {}))
        if "seed" in {f.name for f in fields(spec(detector).config_type)}:
            opts.setdefault("seed", self.seed)
        return opts

    def hours_of(self, split: str) -> float:
        """Clean procedure hours of clean-hours ``split`` (calibration or measurement)."""
        return {"calibration": self.calibration_hours, "measurement": self.measurement_hours}[split]

    # -- JSON --

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values (``joints`` as a pattern -> joint mapping)."""
        d = dataclasses.asdict(self)
        d["joints"] = {p: j for p, j in self.joints}
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CampaignConfig:
        """Inverse of ``to_dict``; unknown keys are an error, missing ones take the defaults."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"campaign config: unknown keys {unknown}")
        d = dict(d)
        if isinstance(d.get("joints"), dict):
            d["joints"] = tuple((p, int(j)) for p, j in d["joints"].items())
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

    def to_json(self) -> str:
        """The configuration as JSON text."""
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> CampaignConfig:
        """Inverse of ``to_json``."""
        return cls.from_dict(json.loads(text))

    def dump(self, path: str | Path) -> Path:
        """Write the configuration to ``path`` (atomically)."""
        return write_text(path, self.to_json() + "\n")

    @classmethod
    def load(cls, path: str | Path) -> CampaignConfig:
        """Read a configuration written by ``dump`` (or by hand)."""
        try:
            return cls.from_json(Path(path).read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not a JSON campaign config ({exc})") from exc

    # -- presets --

    @classmethod
    def quick(cls) -> CampaignConfig:
        """A few minutes on 2 cores: 12 train, 2 validation and 12 test sessions of 10 s across
        teleop/sweep and unloaded/500 g, 8 magnitudes 0.003..1 deg, 2 injected windows per test
        session and configuration, 100 bootstrap resamples, 0.5 + 1 clean hours asked for, on
        4 + 8 lanes of 10 min (0.67 + 1.33 h: 100/h and 20/h estimable, 5/h and 1/h reported as
        not estimable)."""
        return cls(
            name="quick",
            train_seeds=tuple(range(11, 23)),
            validation_seeds=(31, 32),
            test_seeds=tuple(range(41, 53)),
            duration_s=10.0,
            magnitude_min_deg=0.003,
            magnitude_max_deg=1.0,
            n_magnitudes=8,
            positives_per_session=2,
            train_stride=5,
            detector_options={"lstm": {**LSTM_OPTIONS, "max_epochs": 60, "patience": 8}, "tracking": {"max_lead": 5}},
            n_boot=100,
            calibration_hours=0.5,
            measurement_hours=1.0,
            clean_lanes=4,
            clean_segment_s=300.0,
        )

    @classmethod
    def full(cls) -> CampaignConfig:
        """The default campaign: 42 sessions of 60 s (24 train, 6 validation, 12 test), every
        point and pattern, 12 magnitudes 0.001..3 deg, 10 injected windows per test session and
        configuration, 2 per training window (clean training windows every 10 frames), 500
        bootstrap resamples, 10.5 + 10.5 clean hours on different lanes (8 + 8 lanes of 80 min:
        every budget estimable, at 1/h both splits expecting 10 exceedances or more)."""
        return cls()

    @classmethod
    def sequential(cls, mode: str = "teleoperation") -> CampaignConfig:
        """The sessions and clean hours the sequential evaluation (experiments.sequential) trains
        and thresholds on: the full preset's 42 sessions, step and ramp only (autonomous mode has
        no noise), 4 magnitudes and 1 injected window per test session and configuration (the
        window floors are a by-product here), no learning curve. Clean hours in both modes: lanes of
        one hour each (``clean_stream_s``: the CUSUM runs over an hour without a restart), 10.5 h
        asked for per split, so 12 lanes each (a whole cycle of the 4 conditions; at 1/h both
        splits expect 10 alarms or more: every budget estimable). Autonomous mode cuts them in
        150 s segments and 75 s chunks: its controller continues each run once per correction
        period."""
        base = cls(name=f"sequential-{mode}", mode=mode, patterns=("step", "ramp"), n_magnitudes=4,
                   magnitude_min_deg=0.01, positives_per_session=1, n_boot=100, learning_curve=(),
                   calibration_hours=10.5, measurement_hours=10.5, clean_stream_s=3600.0)
        if mode == "autonomous":
            return dataclasses.replace(base, clean_segment_s=150.0, clean_chunk_s=75.0)
        return base

    @classmethod
    def preset(cls, name: str) -> CampaignConfig:
        """The preset called ``name`` (``quick`` or ``full``)."""
        presets = {"quick": cls.quick, "full": cls.full}
        if name not in presets:
            raise ValueError(f"unknown campaign preset {name!r}: expected one of {', '.join(presets)}")
        return presets[name]()


def stage_key(cfg: CampaignConfig, stage: str, provenance: dict[str, Any]) -> str:
    """Key of the ``sessions`` or ``hours`` stage: the fields it reads, DATA_VERSION, what the
    data come from (``provenance``: twin parameters or log files) and the simulation code."""
    names = {"sessions": SESSION_FIELDS, "hours": HOURS_FIELDS}[stage]
    d = cfg.to_dict()
    return content_key({"stage": stage, "version": DATA_VERSION, "fields": {k: d[k] for k in names},
                    "provenance": provenance, "code": code_fingerprint(DATA_CODE[stage])})


def evaluation_key(cfg: CampaignConfig, data_keys: dict[str, str]) -> str:
    """Key of the evaluation: the data keys, the evaluation fields, CAMPAIGN_VERSION and the code
    that fits and evaluates."""
    d = cfg.to_dict()
    skip = set(SESSION_FIELDS) | set(HOURS_FIELDS) | {"name"}
    return content_key({"version": CAMPAIGN_VERSION, "data": data_keys, "fields": {k: v for k, v in d.items() if k not in skip},
                    "code": code_fingerprint(EVAL_CODE)})
