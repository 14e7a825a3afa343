"""Per-condition alarm budgets (experiments.campaign.runner.condition_budgets) and their report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from detectors.evaluation import alarm_budget
from detectors.windows import AUX_CHANNELS, N_CHANNELS, WINDOW
from experiments.alarm_conditions import ConditionReport
from experiments.campaign.hours import HoursManifest, Lane, _save_chunk
from experiments.campaign.runner import condition_budgets

ROOT = Path(__file__).resolve().parents[1]


class _Score:
    """A 'detector' whose score is the window's first sample (so the clean hours' values are known)."""

    def score(self, w) -> np.ndarray:
        return np.asarray(w.x[:, 0, 0], float)


def test_each_condition_is_thresholded_on_its_own_lanes(tmp_path):
    rng = np.random.default_rng(2)
    n, rate = 4800, 100.0  # 2 h per lane at 2,400 decisions per hour
    lanes = [Lane(i, "unloaded", g, i, 7200.0, s) for i, (s, g) in
             enumerate([(s, g) for s in ("calibration", "measurement") for g in ("teleop", "sweep")])]
    values = {}
    for ln in lanes:  # teleop lanes run hot, sweep lanes cold
        v = rng.normal(1.0 if ln.generator == "teleop" else -1.0, 1.0, n)
        values[ln.name] = v
        x = np.zeros((n, WINDOW, N_CHANNELS), np.float32)
        x[:, 0, 0] = v
        _save_chunk(tmp_path / f"{ln.name}.npz", {
            "split": np.array([ln.split] * n), "session": np.array([ln.name] * n),
            "t_start": 1.5 * np.arange(n), "x": x, "aux": np.zeros((n, WINDOW, len(AUX_CHANNELS)), np.float32), "x_cmd": x})
    manifest = HoursManifest([f"{ln.name}.npz" for ln in lanes], {}, rate, 2400.0, {}, lanes, 600.0, None)
    got = condition_budgets(tmp_path, manifest, "observation", _Score(), (100.0, 20.0), rate)
    assert set(got) == {"teleop/unloaded", "sweep/unloaded"}
    for cond, bs in got.items():
        cal = next(values[ln.name] for ln in lanes if ln.condition == cond and ln.split == "calibration")
        meas = next(values[ln.name] for ln in lanes if ln.condition == cond and ln.split == "measurement")
        for b, want in zip(bs, (100.0, 20.0)):
            ref = alarm_budget(cal.astype(np.float32), meas.astype(np.float32), want, rate)
            assert b.threshold == ref.threshold and b.exceedances == ref.exceedances and b.estimable
            assert b.clusters == (12, 12) and b.cluster_ci is not None  # 600 s segments of a 2 h lane
    assert got["teleop/unloaded"][0].threshold > got["sweep/unloaded"][0].threshold + 1.0
    assert condition_budgets(None, manifest, "observation", _Score(), (100.0,), rate) == {}


@pytest.mark.skipif(not (ROOT / "results" / "alarm_conditions_quick.json").is_file(), reason="not committed")
def test_the_committed_per_condition_report_reads_back_byte_for_byte():
    path = ROOT / "results" / "alarm_conditions_quick.json"
    doc = json.loads(path.read_text())
    rep = ConditionReport.from_json(doc, str(path))
    assert json.dumps(rep.to_json(), indent=1) == json.dumps(doc, indent=1)
    assert rep.conditions and all(c.condition.startswith("teleop/") for c in rep.conditions)
    with pytest.raises(ValueError, match="not a per-condition alarm report"):
        ConditionReport.from_json({"kind": "floors"}, "x.json")
