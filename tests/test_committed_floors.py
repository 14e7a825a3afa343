"""No committed floor is an interpolation across a jump of the realised deviation (issue 23): every
campaign and cross-check report under results/, re-read from its own curves with today's jump rule
(experiments.floor_jumps), states each floor that lies in a jump as a bracket ("in jump").

The reports written before the rule are kept only as the superseded results that docs/floors.md
re-reads; they are listed here, so that a new file with an interpolated floor fails and a listed one
must still hold the interpolation it is kept to show."""

from __future__ import annotations

from pathlib import Path

import pytest

from experiments.crosscheck.record import CrosscheckReport
from experiments.floor_jumps import brackets, crosscheck_brackets
from experiments.jsonio import read_json
from experiments.records import CampaignReport, kind_of
from experiments.reports import load_report

ROOT = Path(__file__).resolve().parents[1]
#: Reports from before the jump rule (results/README.md): docs/floors.md re-reads the first two; the
#: third is issue 13's quick campaign, kept as the report from before the rigs that records.py reads.
BEFORE_THE_RULE = {"results/floors_full_pre23.json", "results/crosscheck_full_pre23.json",
                   "results/consistency_quick.json"}


def _reports() -> list[Path]:
    """The campaign and cross-check reports under results/, picked by their kind alone (building
    each record is the test's work, once, not the collection's)."""
    out = []
    for p in sorted((ROOT / "results").glob("*.json")):
        doc = read_json(p)
        try:
            kind = kind_of(doc, p) if isinstance(doc, dict) else None
        except ValueError:
            continue  # not a floors, cross-check or sequential report
        if kind == "crosscheck" or (kind == "floors" and doc.get("campaign_version", 0) >= 2):
            out.append(p)
    return out


@pytest.mark.parametrize("path", _reports(), ids=lambda p: p.name)
def test_no_committed_floor_interpolates_across_a_jump(path):
    rel = path.relative_to(ROOT).as_posix()
    rec = load_report(path).record
    assert isinstance(rec, (CampaignReport, CrosscheckReport)), f"{rel}: read as {type(rec).__name__}"
    if isinstance(rec, CampaignReport):
        unlabelled = [f"{b.point}/{b.pattern}/{b.stream}/{b.detector}: stated {b.stated_bound} {b.stated_deg}"
                      for b in brackets(rec)[1] if b.stated_bound != "in jump"]
    else:
        rows = {x.key: x for x in rec.rows}
        unlabelled = []
        for r in crosscheck_brackets(rec):
            row = rows[r["point"], r["pattern"], "observation", r["detector"]]
            for side in ("analytic", "twin"):
                stated = getattr(row, side)
                if r[side].bracket and (stated.bound is None or stated.bound.value != "in jump"):
                    unlabelled.append(f"{r['point']}/{r['pattern']}/{r['detector']} {side}")
    if rel in BEFORE_THE_RULE:
        assert unlabelled, f"{rel} is listed as written before the jump rule, but states every jump as a bracket"
    else:
        assert not unlabelled, f"{rel}: floors interpolated across a jump: {unlabelled}"
