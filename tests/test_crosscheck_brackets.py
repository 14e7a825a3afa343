"""Cross-check ratios across a jump: a twin floor in a jump makes the ratio a bracket, ratios carry
an interval from both floors' bootstrap intervals, and the new keys are written only when set."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from experiments.crosscheck.compare import floor_from_curve, ratio_bracket, ratio_interval, ratio_of
from experiments.crosscheck.record import CrosscheckRow, TableFloor
from experiments.crosscheck.text import bracket_floor_text, ratio_text
from experiments.records import Bound, Floor, RatioKind

RESULTS = Path(__file__).resolve().parents[1] / "results"

TWIN_JUMP = Floor(Bound.IN_JUMP, 0.7, 0.811, 1.6, 1.7, 1.45, 53.9, 105.0, 110.0)
ANALYTIC = Floor(Bound.EXACT, 0.39, 2.24, 4.4)


def test_a_twin_floor_in_a_jump_gives_a_bracket_ratio():
    lo, hi, kind = ratio_bracket(TWIN_JUMP, ANALYTIC)
    assert kind is RatioKind.BRACKET
    assert (lo, hi) == pytest.approx((0.811 / 2.24, 53.9 / 2.24))
    lo_n, hi_n, _ = ratio_bracket(TWIN_JUMP, ANALYTIC, "nominal_deg")
    assert (lo_n, hi_n) == pytest.approx((0.7 / 0.39, 1.45 / 0.39))
    assert ratio_of(TWIN_JUMP, ANALYTIC) == (lo, RatioKind.BRACKET)
    # both in a jump: the widest ratio either allows
    both = ratio_bracket(TWIN_JUMP, replace(ANALYTIC, bound=Bound.IN_JUMP, upper_nominal_deg=0.5, upper_deg=4.0))
    assert both[:2] == pytest.approx((0.811 / 4.0, 53.9 / 2.24))


def test_a_bracket_beside_a_bound_is_not_a_number():
    assert ratio_bracket(TWIN_JUMP, replace(ANALYTIC, bound=Bound.AT_MOST))[2] is RatioKind.UNDETERMINED
    assert ratio_bracket(TWIN_JUMP, replace(ANALYTIC, bound=Bound.ABOVE))[2] is RatioKind.ANALYTIC_NONE
    assert ratio_bracket(replace(ANALYTIC, bound=Bound.ABOVE), TWIN_JUMP)[2] is RatioKind.TWIN_NONE
    # without a jump nothing changes
    assert ratio_bracket(Floor(Bound.EXACT, 1.0, 6.0), ANALYTIC) == (6.0 / 2.24, 6.0 / 2.24, RatioKind.EXACT)


def test_the_ratio_interval_is_both_intervals_divided_crosswise():
    assert ratio_interval([17.6, 24.0], [2.0, 2.5]) == pytest.approx([17.6 / 2.5, 24.0 / 2.0])
    assert ratio_interval([17.6, None], [2.0, 2.5]) is None
    assert ratio_interval([0.0, 1.0], [2.0, 2.5]) is None
    assert ratio_interval(None, [2.0, 2.5]) is None


def test_floor_from_curve_reports_the_lower_end_of_a_jump():
    curve = [[0.36, 0.52], [0.811, 0.559], [53.9, 1.0], [55.7, 1.0]]
    assert floor_from_curve(curve) == (0.811, Bound.IN_JUMP)
    smooth = [[0.36, 0.52], [0.811, 0.559], [1.6, 1.0], [3.2, 1.0]]
    value, bound = floor_from_curve(smooth)
    assert bound is Bound.EXACT and 0.811 < value < 1.6


def _committed_row() -> dict:
    doc = json.loads((RESULTS / "crosscheck_full.json").read_text())
    return next(r for r in doc["rows"] if r["point"] == "B" and r["pattern"] == "step" and r["twin"]["status"] == "ok")


def test_a_bracket_row_round_trips_and_an_old_row_keeps_its_keys():
    raw = _committed_row()
    row = CrosscheckRow.from_json(raw)
    assert json.dumps(row.to_json()) == json.dumps(raw)  # no new key appears in an old row
    lo, hi, kind = ratio_bracket(TWIN_JUMP, row.analytic)
    new = replace(row, twin=TWIN_JUMP, ratio=lo, ratio_kind=kind, ratio_upper=hi, ratio_ci=[0.1, 30.0])
    doc = new.to_json()
    assert doc["floor_twin_upper_deg"] == 53.9 and doc["ratio_upper"] == hi and doc["ratio_ci"] == [0.1, 30.0]
    assert CrosscheckRow.from_json(json.loads(json.dumps(doc))) == new
    assert ratio_text(new) == f"[{lo:.3g}, {hi:.3g}] (CI 0.1-30)"
    assert ratio_text(doc) == ratio_text(new)
    assert bracket_floor_text(new.twin) == "[0.811, 53.9]" and bracket_floor_text(new.twin, "nominal_deg") == "[0.7, 1.45]"
    with pytest.raises(ValueError, match="unexpected"):
        CrosscheckRow.from_json({**raw, "ratio_upper_typo": 1.0})


def test_a_table_cell_keeps_its_upper_end_only_when_set():
    assert TableFloor(1.0, Bound.EXACT, "ok").to_json() == {"value": 1.0, "bound": "=", "status": "ok"}
    cell = TableFloor(0.811, Bound.IN_JUMP, "ok", 53.9)
    assert TableFloor.from_json(cell.to_json()) == cell



def test_the_paired_ratio_interval_of_c_is_one(tmp_path, monkeypatch):
    """C is the same edit on both sides: resampled together, a resample's ratio is 1 (the two
    floors' own intervals divided crosswise say 0.27-3.7 on the committed full run)."""
    import sys

    import experiments.crosscheck.compare as compare
    from experiments.crosscheck import run_crosscheck

    sys.path.insert(0, str(Path(__file__).parent))
    from test_crosscheck import TINY

    monkeypatch.setattr(compare, "MIN_CI_SESSIONS", 1)  # the tiny campaign has fewer test sessions than a CI needs
    rep = run_crosscheck(replace(TINY, n_boot=50), tmp_path)
    c_rows = [r for r in rep.rows if r.point == "C" and r.ratio_kind is RatioKind.EXACT]
    # exactly 1 where no resample's floor falls into a jump (the tiny grid steps 10x, so some do:
    # there a resample's ratio is a bracket of the jump's two levels, and the interval widens)
    assert any(r.ratio_ci == [pytest.approx(1.0), pytest.approx(1.0)] for r in c_rows)
    assert all(r.ratio_ci[0] <= 1 + 1e-9 and (r.ratio_ci[1] is None or r.ratio_ci[1] >= 1 - 1e-9) for r in c_rows)
    others = [r for r in rep.rows if r.point != "C" and r.ratio_kind in (RatioKind.EXACT, RatioKind.BRACKET)]
    assert others and all(r.ratio_ci is not None for r in others)
    for r in others:  # the interval holds the ratio, or overlaps the bracket
        lo, hi = r.ratio_ci
        if None not in (lo, hi):
            assert lo <= (r.ratio_upper or r.ratio) and r.ratio <= hi
    assert CrosscheckRow.from_json(others[0].to_json()) == others[0]


def test_an_explanation_of_a_bracket_says_it_is_one():
    assert ratio_text({"ratio": 0.36, "ratio_kind": "bracket"}) == "bracket from 0.36"
