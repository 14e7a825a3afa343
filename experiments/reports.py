"""The one reader of a report file: ``load_report(path)`` reads a floors, crosscheck or sequential
JSON into its typed record (experiments.records.CampaignReport,
experiments.crosscheck.record.CrosscheckReport, experiments.sequential.record.SequentialReport)
and keeps the JSON as written beside it.

It lives apart from experiments.records because the cross-check's and the sequential study's
records import the campaign's (records -> reports would be an import circle).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.crosscheck.record import CrosscheckReport
from experiments.jsonio import read_json
from experiments.records import RUN_METADATA, CampaignReport, Row, kind_of
from experiments.sequential.record import SequentialReport

#: A report's typed record.
Record = CampaignReport | CrosscheckReport | SequentialReport


@dataclass(frozen=True)
class Report:
    """A report as read: its ``kind``, the JSON as written (``doc``) and its typed ``record``
    (None only for a floors report of the layout before typed reports, campaign_version 1:
    results/floors_quick_v3.json, read generically)."""

    path: Path
    kind: str
    doc: dict[str, Any]  #: the report as written
    record: Record | None = None

    @property
    def campaign(self) -> CampaignReport | None:
        """The typed floors report (None for the other kinds and the oldest layout)."""
        return self.record if isinstance(self.record, CampaignReport) else None

    @property
    def rows(self) -> list[Row] | None:
        """A floors report's rows, typed (None for the other kinds and the oldest layout)."""
        return None if self.campaign is None else self.campaign.rows

    @property
    def results(self) -> dict[str, Any]:
        """The JSON without the run's metadata (``RUN_METADATA``): what two runs of one
        configuration share."""
        return {k: v for k, v in self.doc.items() if k not in RUN_METADATA}

    @property
    def metadata(self) -> dict[str, Any]:
        """The run's metadata (``RUN_METADATA`` keys present), as JSON."""
        return {k: v for k, v in self.doc.items() if k in RUN_METADATA}


def load_report(path: str | Path) -> Report:
    """Read a floors, crosscheck or sequential JSON into its record (ValueError naming the file
    for anything else, and naming the field for a report whose fields are not its kind's)."""
    p = Path(path)
    doc = read_json(p)
    if not isinstance(doc, dict):
        raise ValueError(f"{p}: not a JSON report (a {type(doc).__name__}, expected an object)")
    kind = kind_of(doc, p)
    record: Record | None = None
    if kind == "floors":
        if doc.get("campaign_version", 0) >= 2:
            record = CampaignReport.from_json(doc, str(p))
    elif kind == "crosscheck":
        record = CrosscheckReport.from_json(doc, str(p))
    else:
        record = SequentialReport.from_json(doc, str(p))
    return Report(p, kind, doc, record)
