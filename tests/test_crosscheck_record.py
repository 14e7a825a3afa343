"""The cross-check's typed report: every committed cross-check JSON reads into it and writes back
key for key; ratio kinds and bounds are enums, read strictly; a malformed report names its field."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from experiments.crosscheck import PAPER, CrosscheckReport, ratio_text, readme_table
from experiments.crosscheck.record import join_timings, split_timings
from experiments.records import Bound, RatioKind
from experiments.reports import load_report

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = sorted((ROOT / "results").glob("crosscheck*.json"))


def test_there_is_a_committed_crosscheck():
    assert COMMITTED


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: p.name)
def test_a_committed_crosscheck_round_trips(path):
    doc = json.loads(path.read_text())
    report = CrosscheckReport.load(path)
    assert report.to_json() == doc
    assert json.dumps(report.to_json(), indent=1) == json.dumps(doc, indent=1)  # key order too
    assert CrosscheckReport.from_json(report.to_json()) == report
    assert load_report(path).kind == CrosscheckReport.KIND
    assert readme_table(report) == readme_table(doc)  # the typed report and its JSON print the same table


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: p.name)
def test_results_and_metadata_are_apart(path):
    """Changing every wall time and path of a report changes its metadata, not its results."""
    doc = json.loads(path.read_text())
    other = copy.deepcopy(doc)
    other["command"] = "raven2-twin crosscheck --out elsewhere"
    other["campaign"]["output"] = "elsewhere"
    other["timings"] = {k: 0.0 for k in other["timings"]}
    other["campaign"]["timings"]["this_run_wall_s"] = -1.0
    for det in other["campaign"]["controls"].values():
        det["seconds"] = -1.0
        for c in det.values():
            if isinstance(c, dict) and "fit_seconds" in c:
                c["fit_seconds"] = -1.0
    a, b = CrosscheckReport.from_json(doc), CrosscheckReport.from_json(other)
    assert a.results == b.results and a.metadata != b.metadata
    assert b.to_json() == other


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: p.name)
def test_a_committed_crosscheck_quotes_the_papers_values(path):
    assert CrosscheckReport.load(path).results.paper == PAPER


def test_ratio_kinds_are_the_enum():
    report = CrosscheckReport.load(COMMITTED[0])
    kinds = {r.ratio_kind for r in report.rows} | {r.ratio_nominal_kind for r in report.rows}
    assert kinds <= set(RatioKind) and RatioKind.ANALYTIC_NONE in kinds
    assert all(isinstance(r.analytic.bound, Bound | None) and isinstance(r.twin.bound, Bound | None) for r in report.rows)
    row = next(r for r in report.rows if r.ratio_kind is RatioKind.ANALYTIC_NONE)
    assert ratio_text(row) == ratio_text(row.to_json()) == "analytic: none"
    with pytest.raises(ValueError, match="'ratio' and 'ratio_nominal'"):
        row.ratio_on("floor_deg")


def test_a_malformed_report_names_its_field():
    doc = json.loads(COMMITTED[0].read_text())
    bad = copy.deepcopy(doc)
    bad["rows"][3]["ratio_kind"] = "twin never reaches the floor"  # English that is not the enum's text
    with pytest.raises(ValueError, match=r"rows\[3\]\.ratio_kind: .* is not a RatioKind"):
        CrosscheckReport.from_json(bad)
    bad = copy.deepcopy(doc)
    bad["tables"]["patterns"][1]["twin_mm"]["bound"] = "~"
    with pytest.raises(ValueError, match=r"tables\.patterns\[1\]\.twin_mm\.bound: '~' is not a Bound"):
        CrosscheckReport.from_json(bad)
    bad = copy.deepcopy(doc)
    del bad["rows"][0]["floor_twin_mm"]
    with pytest.raises(ValueError, match=r"rows\[0\]: missing \['floor_twin_mm'\]"):
        CrosscheckReport.from_json(bad)
    bad = copy.deepcopy(doc)
    bad["crosscheck_version"] = 99
    with pytest.raises(ValueError, match="crosscheck_version 99"):
        CrosscheckReport.from_json(bad)
    bad = copy.deepcopy(doc)
    bad["model"]["joints"]["1"]["dc_gain"] += 1.0
    with pytest.raises(ValueError, match=r"model\.joints\.1\.dc_gain"):
        CrosscheckReport.from_json(bad)


def test_timings_split_and_join_in_place():
    controls = {"lstm": {"zero": {"auc": 0.5, "fit_seconds": 1.0, "n": 3}, "attacked": {"auc": 0.9}, "seconds": 2.0},
                "tracking": {"seconds": 0.5, "zero": {"auc": 0.4}}}
    stripped, taken = split_timings(controls)
    assert stripped == {"lstm": {"zero": {"auc": 0.5, "n": 3}, "attacked": {"auc": 0.9}}, "tracking": {"zero": {"auc": 0.4}}}
    joined = join_timings(stripped, taken)
    assert json.dumps(joined) == json.dumps(controls)
