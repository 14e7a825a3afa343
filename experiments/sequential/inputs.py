"""The one place the sequential evaluation reads the campaign's JSON: its report (keys, output
folder, timings) and its clean hours' manifest (row rate, hours, decisions, lanes, chunk files).
When the campaign's records change shape, this module is the one edit.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from detectors.windows import WindowSet
from experiments.campaign.hours import Lane, iter_hours, load_manifest
from experiments.sequential.record import CleanHours, StageEfficiency


@dataclass(frozen=True)
class CampaignInputs:
    """What the sequential evaluation takes from a campaign's report."""

    keys: dict[str, str | None]  #: the campaign's content keys (sessions, hours, evaluation)
    output: Path  #: the campaign's folder (its fitted models under ``models/``)
    timings: dict[str, Any]  #: the campaign's timings as its report wrote them (run metadata)
    efficiency: dict[str, StageEfficiency]  #: the campaign's simulated stages' efficiency (this run)

    def model_path(self, name: str, suffix: str) -> Path:
        """The fitted observation-stream model of detector ``name`` (file ``suffix``)."""
        return self.output / "models" / f"observation-{name}{suffix}"

    def validation_folder(self, out: Path) -> Path:
        """The campaign's validation sessions under the stage folder ``out``."""
        return out / f"sessions-{self.keys['sessions']}" / "validation"

    def hours_folder(self, out: Path) -> Path:
        """The campaign's clean hours under ``out`` (ValueError when it has none)."""
        if self.keys.get("hours") is None:
            raise ValueError("the campaign has no clean hours: no budget can be set")
        return out / f"hours-{self.keys['hours']}"


def campaign_inputs(report: dict[str, Any]) -> CampaignInputs:
    """The fields of ``run_campaign``'s report the sequential evaluation reads."""
    timings = report["timings"]
    eff = timings.get("efficiency", {})
    return CampaignInputs(dict(report["keys"]), Path(report["output"]), timings,
                          {k: StageEfficiency.from_json(e, f"campaign timings.efficiency.{k}") for k, e in eff.items()})


@dataclass(frozen=True)
class HoursInputs:
    """A finished clean-hours folder as the budgets read it."""

    root: Path
    row_rate_hz: float  #: rows/s of the clean hours' logs
    clean_hours: CleanHours  #: hours and decisions per split
    files: int  #: chunk files
    conditions: dict[str, str]  #: lane name -> its condition, ``generator/load``
    manifest: dict[str, Any]  #: the manifest as written (handed back to experiments.campaign.hours only)

    def chunks(self, stream: str) -> Iterator[tuple[np.ndarray, WindowSet]]:
        """(split per window, windows of ``stream``), one chunk file at a time."""
        return iter_hours(self.root, self.manifest, stream)


def lane_conditions(manifest: dict[str, Any]) -> dict[str, str]:
    """Lane name -> ``generator/load`` of the lanes of a clean-hours manifest."""
    return {Lane(**{**ln, "segment_splits": tuple(ln["segment_splits"])}).name: f"{ln['generator']}/{ln['load']}"
            for ln in manifest["lanes"]}


def clean_hours_inputs(root: Path) -> HoursInputs:
    """The clean hours in ``root`` (FileNotFoundError when they are not complete)."""
    manifest = load_manifest(root)
    if manifest is None:
        raise FileNotFoundError(f"{root}: the clean hours are not complete")
    return HoursInputs(root, float(manifest["row_rate_hz"]), CleanHours(manifest["hours"], manifest["decisions"]),
                       len(manifest["files"]), lane_conditions(manifest), manifest)
