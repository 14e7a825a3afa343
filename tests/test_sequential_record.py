"""The sequential report's typed records: every committed results/sequential_*.json reads into a
``SequentialReport`` and writes back key for key, value for value (and byte for byte through the
strict writer); results and run metadata are apart; bad input is refused naming the field."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from detectors.evaluation import AlarmBudget
from experiments.jsonio import json_text
from experiments.sequential.config import SequentialConfig
from experiments.sequential.record import (
    SCHEMA_VERSION,
    AdaptiveRow,
    DetectorBudgets,
    SequentialReport,
    TrialRow,
)

RESULTS = Path(__file__).resolve().parents[1] / "results"
COMMITTED = sorted(RESULTS.glob("sequential_*.json"))


def test_the_committed_sequential_reports_are_found():
    assert len(COMMITTED) == 4, COMMITTED


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: p.name)
def test_every_committed_sequential_report_round_trips(path):
    text = path.read_text()
    doc = json.loads(text)
    report = SequentialReport.load(path)
    back = report.to_json()
    assert back == doc
    assert json.dumps(back) == json.dumps(doc)  # key order and int / float kept
    assert json_text(back) == text  # the strict writer gives the committed file byte for byte
    # written before the layout had a version, or since (the rerun of issue 23 writes the schema's)
    assert report.schema_version in (None, SCHEMA_VERSION)
    # typed through and through
    r = report.results
    assert isinstance(r.config, SequentialConfig) and r.mode == doc["mode"]
    assert all(isinstance(x, TrialRow) for x in r.rows) and all(isinstance(x, AdaptiveRow) for x in r.adaptive)
    assert all(isinstance(b, DetectorBudgets) for b in r.sequential_budgets.values())
    assert all(isinstance(x, AlarmBudget) for b in r.sequential_budgets.values() for x in b.budgets)
    assert len(r.rows) == len(doc["rows"]) and len(r.goal) == len(doc["goal"])
    b = next(iter(r.sequential_budgets.values())).budgets[-1]  # 1/h: every committed budget is estimable there
    assert b.estimable and b.calibration_hours == pytest.approx(r.clean_hours.hours["calibration"])
    assert b.measurement_hours == pytest.approx(r.clean_hours.hours["measurement"])


def test_results_and_metadata_are_apart():
    report = SequentialReport.load(COMMITTED[0])
    doc = report.to_json()
    other = copy.deepcopy(doc)  # a second run of the same configuration: other timings, checkout, command
    other["timings"]["this_run_wall_s"] += 1.0
    other["git"] = {"commit": "0" * 40, "dirty": False}
    other["command"] = "raven2-twin sequential --json elsewhere.json"
    second = SequentialReport.from_json(other)
    assert second.results == report.results and second.metadata != report.metadata
    other["rows"][0]["n_trials"] += 1  # a different result is one
    assert SequentialReport.from_json(other).results != report.results


def test_a_report_with_the_stage_store_metadata_round_trips():
    doc = SequentialReport.load(COMMITTED[0]).to_json()
    new = {"kind": "sequential", "schema_version": 1, **{k: v for k, v in doc.items() if k != "kind"}}
    new = {**new, "output": "/tmp/out", "resumed": ["trials a"], "computed": ["adaptive C"]}
    report = SequentialReport.from_json(new)
    assert report.schema_version == 1 and report.metadata.resumed == ("trials a",)
    assert report.to_json() == new and list(report.to_json())[:3] == ["kind", "schema_version", "command"]


def test_bad_reports_are_refused_naming_the_field(tmp_path):
    doc = json.loads(COMMITTED[0].read_text())
    bad = copy.deepcopy(doc)
    del bad["rows"][3]["before_1mm"]
    with pytest.raises(ValueError, match=r"rows\[3\]: missing keys \['before_1mm'\]"):
        SequentialReport.from_json(bad)
    bad = copy.deepcopy(doc)
    bad["adaptive"][0]["rates"][1]["surprise"] = 1
    with pytest.raises(ValueError, match=r"adaptive\[0\]\.rates\[1\]: .*unexpected keys \['surprise'\]"):
        SequentialReport.from_json(bad)
    with pytest.raises(ValueError, match="kind 'floors'"):
        SequentialReport.from_json({**doc, "kind": "floors"})
    with pytest.raises(ValueError, match="schema_version 99"):
        SequentialReport.from_json({**doc, "schema_version": 99})
    with pytest.raises(ValueError, match="mode 'remote'"):
        SequentialReport.from_json({**doc, "mode": "remote"})
    path = tmp_path / "r.json"
    path.write_text("[1]")
    with pytest.raises(ValueError, match=r"r\.json: expected a JSON object"):
        SequentialReport.load(path)


def test_config_keys_are_the_content_keys_of_the_same_document():
    """The stage store's content_key over the document the keys always hashed: existing keys stay."""
    import hashlib

    cfg = SequentialConfig()
    for part in ("trials", "adaptive"):
        doc = cfg.key_document(part)
        assert cfg.key(part) == hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]
        assert set(doc) == {"version", "part", "config", "code"} and doc["part"] == part
    assert "adaptive_seconds" not in cfg.key_document("trials")["config"]
    assert "horizon_s" not in cfg.key_document("adaptive")["config"]
    assert SequentialConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unexpected"):
        SequentialConfig.from_dict({**cfg.to_dict(), "extra": 1})


