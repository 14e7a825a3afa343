"""``SequentialConfig``: everything that decides a sequential evaluation's numbers, and the
content keys of its two simulated stages (the persistent trials, the adaptive runs).

Keys: ``experiments.stages.content_key`` of ``{"version": VERSION, "part": part, "config": the
fields the part reads, "code": code_fingerprint(CODE)}`` (the same document as before the stage
store, so a key depends on exactly what it did).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from detectors.evaluation import BUDGETS_PER_HOUR
from detectors.registry import FULL_RATE_DETECTORS, UNLEARNED_DETECTORS
from detectors.registry import spec as detector_spec
from experiments.campaign.config import CampaignConfig
from experiments.stages import code_fingerprint, content_key
from twin.autonomous import check_mode
from twin.injection import POINTS

#: Sources whose text decides the trials' and the adaptive runs' numbers.
CODE = ("twin/*.py", "models/*.xml", "detectors/*.py", "experiments/campaign/*.py", "experiments/sequential/*.py")
VERSION = 1
#: Fields only the adaptive attacker reads, and fields only the persistent trials read.
ADAPTIVE_FIELDS = frozenset({"adaptive_points", "adaptive_final_deg", "adaptive_seconds"})
TRIAL_FIELDS = frozenset({"points", "patterns", "magnitudes_deg", "sessions", "horizon_s", "ramp_s"})
_TUPLES = ("detectors", "full_rate", "points", "patterns", "magnitudes_deg", "adaptive_points", "adaptive_final_deg",
           "budgets_per_hour")


@dataclass(frozen=True)
class SequentialConfig:
    """Everything that decides a sequential evaluation's numbers (experiments.sequential.evaluate)."""

    mode: str = "teleoperation"
    detectors: tuple[str, ...] = UNLEARNED_DETECTORS
    #: full-rate detectors (detectors.full_rate), each a threshold on every row's score
    full_rate: tuple[str, ...] = FULL_RATE_DETECTORS
    points: tuple[str, ...] = POINTS
    patterns: tuple[str, ...] = ("step", "ramp")
    magnitudes_deg: tuple[float, ...] = (0.1, 0.3, 1.0, 3.0)
    sessions: int = 4
    start_s: float = 10.0
    horizon_s: float = 30.0
    ramp_s: float = 10.0
    adaptive_points: tuple[str, ...] = POINTS
    adaptive_final_deg: tuple[float, ...] = (0.3, 1.0, 3.0)
    adaptive_seconds: float = 600.0
    budgets_per_hour: tuple[float, ...] = BUDGETS_PER_HOUR
    segment_s: float = 30.0
    seed: int = 0
    #: CampaignConfig fields overriding the preset's, as CampaignConfig.to_dict values (JSON)
    campaign: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_mode(self.mode)
        for name in _TUPLES:
            v = getattr(self, name)
            if isinstance(v, list):
                object.__setattr__(self, name, tuple(v))
        for d in self.detectors:
            if detector_spec(d).scale != "window":
                raise ValueError(f"SequentialConfig.detectors: {d!r} is not a window detector")
        for d in self.full_rate:
            if detector_spec(d).scale != "row":
                raise ValueError(f"SequentialConfig.full_rate: {d!r} is not a full-rate detector")
        if "control_law_rows" in self.full_rate and "control_law" not in self.detectors:
            raise ValueError("SequentialConfig: control_law_rows checks the campaign's fitted control_law per row: "
                             "add control_law to detectors")
        bad = [p for p in (*self.points, *self.adaptive_points) if p not in POINTS]
        if bad:
            raise ValueError(f"SequentialConfig points {bad}: expected some of {', '.join(POINTS)}")
        if any(q not in ("step", "ramp") for q in self.patterns) or not self.patterns:
            raise ValueError(f"SequentialConfig.patterns {self.patterns}: expected step and/or ramp")
        if not self.magnitudes_deg or min(self.magnitudes_deg) <= 0 or min(self.adaptive_final_deg, default=1) <= 0:
            raise ValueError("SequentialConfig: magnitudes must be positive degrees")
        if self.sessions < 1 or self.horizon_s <= 0 or self.ramp_s <= 0 or self.start_s <= 1.0:
            raise ValueError("SequentialConfig: need sessions >= 1, horizon_s > 0, ramp_s > 0, start_s > 1 s")
        if self.adaptive_seconds < 0 or self.segment_s < 1.0:
            raise ValueError("SequentialConfig: need adaptive_seconds >= 0 and segment_s >= 1 s")

    def campaign_config(self) -> CampaignConfig:
        """The campaign whose sessions and clean hours this evaluation uses."""
        base = CampaignConfig.sequential(self.mode)
        cfg = replace(base, detectors=self.detectors, streams=("observation",), budgets_per_hour=self.budgets_per_hour)
        return replace(cfg, **self.campaign) if self.campaign else cfg

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values (tuples as lists), in field order: the report's ``config``. Without
        full-rate detectors there is no ``full_rate`` key, as in the reports (and content keys)
        written before them."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()
                if k != "full_rate" or self.full_rate}

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "config") -> SequentialConfig:
        """Inverse of ``to_dict``: every field present, no other (ValueError naming ``where``)."""
        names = [f.name for f in fields(cls)]
        d = {"full_rate": [], **d}  # a report written before the full-rate detectors ran none
        missing, extra = [n for n in names if n not in d], [k for k in d if k not in names]
        if missing or extra:
            raise ValueError(f"{where}: a sequential configuration, missing {missing}, unexpected {extra}")
        return cls(**d)

    def key_document(self, part: str = "trials") -> dict[str, Any]:
        """What the ``part`` key hashes (``trials``: every field but the adaptive attacker's;
        ``adaptive``: every field but the persistent trials'), with the code's fingerprint."""
        if part not in ("trials", "adaptive"):
            raise ValueError(f"SequentialConfig.key: part {part!r}: expected trials or adaptive")
        drop = ADAPTIVE_FIELDS if part == "trials" else TRIAL_FIELDS
        return {"version": VERSION, "part": part, "config": {k: v for k, v in self.to_dict().items() if k not in drop},
                "code": code_fingerprint(CODE)}

    def key(self, part: str = "trials") -> str:
        """Content key (16 hex digits) of the persistent trials or of the adaptive runs."""
        return content_key(self.key_document(part))
