"""The one place the sequential evaluation reads the campaign's records: its report (keys, output
folder, timings; experiments.records.CampaignReport) and its clean hours' manifest (row rate,
hours, decisions, lanes, chunk files; experiments.campaign.hours.HoursManifest).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from detectors.windows import WindowSet
from experiments.campaign.hours import HoursManifest, iter_hour_rows, iter_hours, load_manifest
from experiments.sequential.record import CleanHours, StageEfficiency

if TYPE_CHECKING:
    from experiments.records import CampaignReport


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


def campaign_inputs(report: CampaignReport) -> CampaignInputs:
    """The fields of ``run_campaign``'s report the sequential evaluation reads."""
    timings = report.metadata.timings.to_json()
    eff = timings.get("efficiency", {})
    return CampaignInputs(report.keys.to_json(), Path(report.metadata.output), timings,
                          {k: StageEfficiency.from_json(e, f"campaign timings.efficiency.{k}") for k, e in eff.items()})


@dataclass(frozen=True)
class HoursInputs:
    """A finished clean-hours folder as the budgets read it."""

    root: Path
    row_rate_hz: float  #: rows/s of the clean hours' logs
    clean_hours: CleanHours  #: hours and decisions per split
    files: int  #: chunk files
    conditions: dict[str, str]  #: lane name -> its condition, ``generator/load``
    manifest: HoursManifest  #: the manifest (handed back to experiments.campaign.hours.iter_hours)

    @property
    def stream_s(self) -> float | None:
        """A continuous stream's length (s; the campaign's ``clean_stream_s``), None: a command segment."""
        return self.manifest.stream_s

    def chunks(self, stream: str) -> Iterator[tuple[np.ndarray, WindowSet]]:
        """(split per window, windows of ``stream``), one chunk file at a time."""
        return iter_hours(self.root, self.manifest, stream)

    def row_chunks(self) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """(split, lane, start stamp s and block of rows per decision), one chunk file at a time
        (experiments.campaign.hours.iter_hour_rows)."""
        return iter_hour_rows(self.root, self.manifest)


def lane_conditions(manifest: HoursManifest) -> dict[str, str]:
    """Lane name -> ``generator/load`` of the lanes of a clean-hours manifest."""
    return manifest.conditions()


def clean_hours_inputs(root: Path) -> HoursInputs:
    """The clean hours in ``root`` (FileNotFoundError when they are not complete)."""
    manifest = load_manifest(root)
    if manifest is None:
        raise FileNotFoundError(f"{root}: the clean hours are not complete")
    return HoursInputs(root, manifest.row_rate_hz, CleanHours(dict(manifest.hours), dict(manifest.decisions)),
                       len(manifest.files), lane_conditions(manifest), manifest)
