"""The typed records read every committed result and write it back key for key."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments.records import KINDS, RUN_METADATA, Bound, Floor, OperatingPoint, Row, kind_of, load_report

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
