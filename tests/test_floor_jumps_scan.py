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
    rep = load_report(RESULTS / "floors_full_pre23.json").record  # the full campaign before the rule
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
    assert clip_params(p, None) is p and clip_params(None, None) is None
    assert clip_params(None, 5000) == q  # the shipped parameters, clipped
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


def test_docs_floors_quotes_what_its_commands_print():
    """Every table in docs/floors.md is the output of the command quoted beside it, from the
    committed JSON (a scan's own numbers are not rerun here: the scans take minutes)."""
    from experiments.crosscheck.record import CrosscheckReport
    from experiments.floor_jumps import crosscheck_text, scan_text
    from experiments.jsonio import read_json

    text = (RESULTS.parent / "docs" / "floors.md").read_text()
    assert brackets_text(load_report(RESULTS / "floors_full_pre23.json").record) in text
    assert crosscheck_text(CrosscheckReport.load(RESULTS / "crosscheck_full_pre23.json")) in text
    scans = sorted(RESULTS.glob("floor_jumps_*.json"))
    assert len(scans) == 4
    for path in scans:
        assert f"`python -m experiments.floor_jumps table results/{path.name}`" in text
        assert scan_text(read_json(path)) in text


def test_a_committed_scan_level_regenerates():
    """The first level of the committed B step scan at 2,500 counts, simulated again, is the file's."""
    from experiments.floor_jumps import scan_level
    from experiments.jsonio import read_json

    doc = read_json(RESULTS / "floor_jumps_step_clip2500.json")
    first = doc["levels"][0]
    sessions = [tuple(s) for s in doc["sessions"]]
    again = scan_level(first["nominal_deg"], "step", TwinParams.default(), sessions, doc["onsets_s"], threads=2)
    assert again.__dict__ == pytest.approx(first)


def test_clean_saturation_counts_the_ticks_at_the_clip():
    from experiments.floor_jumps import clean_saturation

    low = clean_saturation(seconds=2.0, seeds=(101,))
    high = clean_saturation(seconds=2.0, seeds=(101,), clip_counts=5000)
    assert [(x["generator"], x["load"]) for x in low] == [(g, ld) for g in ("teleop", "sweep") for ld in ("unloaded", "500g")]
    for a, b in zip(low, high):
        assert all(0 <= s <= 1 for s in a["at_clip"]) and all(sb <= sa for sa, sb in zip(a["at_clip"], b["at_clip"]))
        assert a["max_counts"][1] >= 0
