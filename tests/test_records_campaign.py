"""The campaign's typed records that are not the report: the clean-hours manifest and timing as
written and read, and an alarm budget read from either JSON shape (the campaign's report and the
shipped detectors' provenance.json)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from tiny import TINY

from detectors.evaluation import AlarmBudget
from experiments.campaign.hours import HoursManifest, HoursTiming, LoadTiming, hour_lanes, load_manifest, load_timing
from experiments.records import BUDGET_KEYS, BUDGET_OPTIONAL, budget_from_json, budget_to_json

ROOT = Path(__file__).resolve().parents[1]


def _manifest() -> HoursManifest:
    return HoursManifest(["unloaded-00000.npz"], {"calibration": 3, "measurement": 5}, 660.0, 15840.0,
                         {"calibration": 3 / 15840.0, "measurement": 5 / 15840.0}, hour_lanes(TINY), TINY.clean_segment_s,
                         None)


def test_the_manifest_is_written_and_read_as_the_same_json(tmp_path):
    m = _manifest()
    doc = m.to_json()
    assert list(doc) == ["files", "decisions", "row_rate_hz", "decisions_per_hour", "hours", "lanes", "segment_s",
                         "stream_s"]
    assert doc["lanes"][0] == {"index": 0, "load": TINY.loads[0], "generator": m.lanes[0].generator,
                               "seed": m.lanes[0].seed, "seconds": m.lanes[0].seconds, "split": "calibration"}
    (tmp_path / "manifest.json").write_text(json.dumps(doc, indent=1) + "\n")
    assert load_manifest(tmp_path) == m and load_manifest(tmp_path / "missing") is None
    assert load_manifest(tmp_path).lanes[0].name == m.lanes[0].name


def test_a_malformed_manifest_or_timing_names_the_file_and_field(tmp_path):
    doc = _manifest().to_json()
    del doc["files"]
    (tmp_path / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"manifest\.json: no field 'files'"):
        load_manifest(tmp_path)
    (tmp_path / "timing.json").write_text(json.dumps({"seconds": 1.0, "ticks": 5}))
    with pytest.raises(ValueError, match=r"timing\.json: no field 'loads'"):
        load_timing(tmp_path)


def test_the_timing_counts_what_the_finishing_run_simulated(tmp_path):
    t = HoursTiming(2.5, 300, {"unloaded": LoadTiming(100, 1.0), "500g": LoadTiming(200, 1.5)}, ["unloaded"])
    (tmp_path / "timing.json").write_text(json.dumps(t.to_json()))
    assert load_timing(tmp_path) == t and t.computed_ticks == 200


def test_an_alarm_budget_reads_from_the_campaign_and_from_provenance():
    floors = json.loads((ROOT / "results" / "floors_quick.json").read_text())
    raw = floors["alarm_budgets"]["observation/lstm"][0]
    b = budget_from_json(raw)
    assert isinstance(b, AlarmBudget) and json.dumps(budget_to_json(b)) == json.dumps(raw)
    assert tuple(raw) == BUDGET_KEYS  # the campaign's order, with the cluster interval
    assert b.cluster_ci is not None and b.clusters is not None and b.cluster_boot is not None
    old = json.loads((ROOT / "results" / "floors_full_pre23.json").read_text())["alarm_budgets"]["observation/lstm"][0]
    assert set(BUDGET_KEYS) - set(old) == BUDGET_OPTIONAL  # written before the cluster interval: its keys stay missing
    ob = budget_from_json(old)
    assert ob.cluster_ci is None and ob.clusters is None and json.dumps(budget_to_json(ob)) == json.dumps(old)
    shipped = json.loads((ROOT / "models" / "detectors" / "provenance.json").read_text())["thresholds"]["lstm"]
    s = budget_from_json(shipped)
    assert s.threshold == shipped["threshold"] and s.rate_ci == tuple(shipped["rate_ci"]) and s.estimable
    with pytest.raises(ValueError, match="thresholds/lstm: missing"):
        budget_from_json({"budget_per_h": 20.0}, "thresholds/lstm")
