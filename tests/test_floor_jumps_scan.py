"""experiments.floor_jumps: the committed campaign's jumps re-read as brackets, and the twin's B
runaway at the DAC soft clip (a tiny scan: one session, one onset)."""

from __future__ import annotations

from pathlib import Path

import pytest

from experiments.floor_jumps import brackets, brackets_text, clip_deg, clip_params, scan
from experiments.records import Bound
from experiments.reports import load_report
from twin.params import TwinParams

RESULTS = Path(__file__).resolve().parents[1] / "results"
TINY = {"sessions": [("sweep", "unloaded", 300)], "onsets": [2.0]}


def test_the_committed_b_floors_are_brackets_of_the_jump():
    rep = load_report(RESULTS / "floors_full.json").record
    found, rows = brackets(rep)
    b_step = next(j for j in found if (j["point"], j["pattern"]) == ("B", "step"))
    assert [g["realised_deg"] for g in b_step["jumps"]] == [[pytest.approx(0.811, abs=1e-3), pytest.approx(53.9, abs=0.1)]]
    lstm = next(r for r in rows if (r.point, r.pattern, r.stream, r.detector) == ("B", "step", "observation", "lstm"))
    assert lstm.stated_bound == "=" and lstm.floor.bound is Bound.IN_JUMP
    assert lstm.floor.deg < lstm.stated_deg < lstm.floor.upper_deg  # the stated value was inside the gap
    assert "| B | step | observation | lstm | 20.8 | [0.811, 53.9] | [0.7, 1.45] |" in brackets_text(rep)
    assert all(r.point in ("B", "C-loop") for r in rows)  # A and C have no jump under a floor


def test_the_clip_replaces_j1_and_j2_only_and_is_checked():
    p = TwinParams.default()
    q = clip_params(p, 5000)
    assert q.rig_spec.clip_counts[:2] == (5000.0, 5000.0) and q.rig_spec.clip_counts[2:] == p.rig_spec.clip_counts[2:]
    assert clip_deg(q) == pytest.approx(2 * clip_deg(p))
    assert clip_params(p, None) is p
    assert q.to_json() != p.to_json()  # a campaign keys its stages by the parameters: another clip, other stages
    with pytest.raises(ValueError, match="clip_counts"):
        clip_params(p, 30000)


def test_the_runaway_sits_at_the_clip():
    at_2500 = scan(0.7, 1.45, "step", max_levels=1, **TINY)
    lo, mid, hi = at_2500["levels"]
    assert mid["nominal_deg"] == pytest.approx((0.7 * 1.45) ** 0.5)
    assert at_2500["clip_static_deg"] == pytest.approx(0.9485, abs=1e-3)
    assert hi["realised_deg_median"] > 10 * lo["realised_deg_median"]  # runs away past the clip ...
    assert hi["saturated_median"] > 0.5 > lo["saturated_median"]  # ... with the law held at the clip
    at_5000 = scan(0.7, 1.45, "step", clip_counts=5000, max_levels=1, **TINY)
    lo5, _, hi5 = at_5000["levels"]
    assert hi5["realised_deg_median"] < 3 * lo5["realised_deg_median"]  # a clip twice as high: no jump there
    with pytest.raises(ValueError, match="pattern"):
        scan(0.7, 1.45, "noise")
