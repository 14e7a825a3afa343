"""The typed records read every committed result and write it back key for key."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments.records import KINDS, RUN_METADATA, Bound, Floor, OperatingPoint, Row, kind_of
from experiments.reports import load_report

RESULTS = Path(__file__).resolve().parents[1] / "results"
JSON_FILES = sorted(RESULTS.glob("*.json"))


def _is_report(doc: object) -> bool:
    try:
        return isinstance(doc, dict) and kind_of(doc, "") in KINDS
    except ValueError:
        return False


REPORTS = [p for p in JSON_FILES if _is_report(json.loads(p.read_text()))]


def test_every_committed_json_is_strict_json():
    assert JSON_FILES
    def refuse(constant: str) -> None:
        raise ValueError(f"{constant} is not strict JSON")

    for path in JSON_FILES:
        json.loads(path.read_text(), parse_constant=refuse)


@pytest.mark.parametrize("path", REPORTS, ids=lambda p: p.name)
def test_every_committed_report_reads_into_its_typed_record_and_writes_back_as_committed(path):
    report = load_report(path)
    if report.record is None:  # only the layout before typed reports
        assert report.kind == "floors" and report.doc.get("campaign_version", 0) < 2, path
        return
    assert report.kind == report.record.KIND
    assert json.dumps(report.record.to_json()) == json.dumps(report.doc)  # key for key, in order


def test_the_committed_reports_are_found():
    assert {load_report(p).kind for p in REPORTS} == set(KINDS)


@pytest.mark.parametrize("path", REPORTS, ids=lambda p: p.name)
def test_every_committed_report_loads_and_its_rows_write_back_unchanged(path):
    report = load_report(path)
    doc = json.loads(path.read_text())
    assert report.doc == doc
    assert set(report.metadata) <= set(RUN_METADATA) and {**report.results, **report.metadata} == doc
    if report.rows is not None:
        assert len(report.rows) == len(doc["rows"])
        for row, raw in zip(report.rows, doc["rows"]):
            # key for key, in order: the JSON text is the same
            assert json.dumps(row.to_json()) == json.dumps(raw)


def test_floor_bounds_are_the_enum():
    assert Floor.from_json({"floor_bound": "<=", "floor_nominal_deg": 0.01}, "floor").bound is Bound.AT_MOST
    assert not Floor().found
    with pytest.raises(ValueError):
        Floor.from_json({"floor_bound": "about"}, "floor")


def test_a_row_is_typed_through_and_through():
    report = load_report(RESULTS / "floors_quick.json")
    row = next(r for r in report.rows if r.evaluated and r.operating_points)
    assert isinstance(row, Row) and isinstance(row.floor.bound, Bound)
    assert all(isinstance(op, OperatingPoint) for op in row.operating_points)
    assert "timings" in report.metadata and "timings" not in report.results


def test_load_report_refuses_other_json(tmp_path):
    path = tmp_path / "x.json"
    path.write_text('{"a": 1}')
    with pytest.raises(ValueError, match="not a floors, crosscheck or sequential report"):
        load_report(path)


def test_results_readme_indexes_every_committed_result():
    index = (RESULTS / "README.md").read_text()
    names = [p.name + ("/" if p.is_dir() else "") for p in RESULTS.iterdir() if p.name != "README.md"]
    missing = [n for n in names if f"`{n}`" not in index]
    assert not missing, f"results/README.md does not index {missing}"


def _floors(path: Path) -> bool:
    doc = json.loads(path.read_text())
    return path.name.startswith("floors") or (isinstance(doc, dict) and doc.get("kind") == "floors")


FLOORS = [p for p in JSON_FILES if _floors(p)]


@pytest.mark.parametrize("path", FLOORS, ids=lambda p: p.name)
def test_every_committed_floors_file_is_a_typed_report_that_writes_back_unchanged(path):
    from experiments.records import CampaignReport

    doc = json.loads(path.read_text())
    if doc.get("campaign_version", 0) < 2:  # floors_quick_v3.json: an older layout, not read as a report at all
        with pytest.raises(ValueError, match="campaign_version"):
            CampaignReport.from_json(doc, path.name)
        return
    report = load_report(path)
    typed = report.campaign
    assert isinstance(typed, CampaignReport) and typed.rows == report.rows
    assert json.dumps(typed.to_json()) == json.dumps(doc)  # key for key, in order
    assert set(typed.metadata.to_json()) <= set(RUN_METADATA)  # (the command, when there is one, leads the JSON)
    assert not set(typed.results.to_json()) & set(RUN_METADATA)
    assert CampaignReport.from_json(json.loads(json.dumps(doc))) == typed


def test_the_typed_report_compares_results_not_run_times():
    import dataclasses

    from experiments.records import CampaignReport

    doc = json.loads((RESULTS / "floors_quick.json").read_text())
    other = json.loads(json.dumps(doc))
    other["timings"]["this_run_wall_s"] += 1.0
    other["output"] = "elsewhere"
    for c in other["controls"].values():
        c["seconds"] += 1.0
        c["zero_magnitude"]["fit_seconds"] += 1.0
    for info in other["detector_info"].values():
        if info:
            info["fit_seconds"] = None if info["fit_seconds"] is None else info["fit_seconds"] + 1.0
            info["score_seconds"] += 1.0
    a, b = CampaignReport.from_json(doc), CampaignReport.from_json(other)
    assert a.results == b.results and a.metadata != b.metadata
    assert json.dumps(b.to_json()) == json.dumps(other)
    rows = [dataclasses.replace(r, auc=[0.5 for _ in r.auc]) if r.evaluated else r for r in a.rows]
    assert dataclasses.replace(a.results, rows=rows) != a.results  # a result that differs is seen


def test_a_floors_report_of_another_layout_is_refused_naming_the_file():
    from experiments.records import CampaignReport

    doc = json.loads((RESULTS / "floors_quick.json").read_text())
    del doc["alarm_budgets"]
    with pytest.raises(ValueError, match=r"x\.json: not a campaign report.*alarm_budgets"):
        CampaignReport.from_json(doc, "x.json")
