"""Floors across a jump of the realised deviation: a crossing between two grid levels whose
realised deviations differ by more than 3x is a bracket (``in jump``), not an interpolation;
typed, written only when set (older files read unchanged), and printed as ``[lo, hi]``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from detectors.evaluation import auc_curve, bootstrap_ratio_ci, floor, grid_floor, in_jump, jumps, on_realised, on_realised_end
from experiments.campaign.rows import row_floor
from experiments.campaign.tables import cell, floor_text, op_cell
from experiments.records import Bound, Floor, OperatingPoint, Row

#: A grid and realised medians shaped like point B in results/floors_full.json: the servo holds the
#: static deviation up to 0.7 deg injected, and past the DAC soft clip the arm runs away.
GRID = np.array([0.1, 0.2, 0.35, 0.7, 1.45, 3.0])
REALISED = np.array([0.1, 0.2, 0.36, 0.81, 53.9, 55.7])
AXES = {"deg": REALISED, "mm": REALISED * 2.0, "mm_physical": REALISED * 2.5}


def test_jumps_finds_neighbours_more_than_the_ratio_apart_either_way():
    assert jumps(REALISED) == [4]
    assert jumps(REALISED[::-1]) == [2]  # a fall is a jump too
    assert jumps([1.0, 2.9, 8.6]) == []  # under 3x each
    assert jumps([1.0, 3.01]) == [1]
    assert jumps([0.0, 0.0, 1e-6]) == [2]  # zero beside a positive value: no ratio bounds it
    with pytest.raises(ValueError, match="ratio"):
        jumps(REALISED, ratio=1.0)


def test_a_crossing_inside_a_jump_is_a_bracket_of_the_two_levels():
    aucs = [0.5, 0.5, 0.52, 0.56, 1.0, 1.0]
    f = grid_floor(GRID, aucs)
    assert f.bound == "=" and 0.7 < f.value < 1.45  # the interpolation the bracket replaces
    b = in_jump(f, GRID, REALISED)
    assert (b.bound, b.value, b.upper, b.kind) == ("in jump", 0.7, 1.45, f.kind)
    # the interpolated realised floor the bracket replaces would state a value nobody measured
    assert 0.81 < on_realised(f.value, GRID, REALISED) < 53.9


def test_floors_outside_a_jump_are_unchanged():
    smooth = GRID * 1.1
    aucs = [0.5, 0.5, 0.52, 0.56, 1.0, 1.0]
    f = grid_floor(GRID, aucs)
    assert in_jump(f, GRID, smooth) == f
    # the crossing lies in an interval without a jump, though the curve has one elsewhere
    g = grid_floor(GRID, [0.5, 0.8, 0.95, 0.99, 1.0, 1.0])
    assert g.bound == "=" and in_jump(g, GRID, REALISED) == g
    # on a grid level exactly (no interpolation) and at the grid's edges: unchanged
    on_level = grid_floor(GRID, [0.5, 0.5, 0.5, 0.5, 0.9, 1.0])
    assert on_level.value == 1.45 and in_jump(on_level, GRID, REALISED) == on_level
    for edge in (grid_floor(GRID, [0.95] * 6), grid_floor(GRID, [0.5] * 6)):
        assert in_jump(edge, GRID, REALISED) == edge
    with pytest.raises(ValueError, match="one realised value"):
        in_jump(f, GRID, REALISED[:3])


def test_an_interval_end_inside_a_jump_widens_to_the_gap_edge():
    assert on_realised_end(1.0, GRID, REALISED, "lo") == 0.81
    assert on_realised_end(1.0, GRID, REALISED, "hi") == 53.9
    assert on_realised_end(0.5, GRID, REALISED, "hi") == on_realised(0.5, GRID, REALISED)
    assert on_realised_end(None, GRID, REALISED, "lo") is None
    with pytest.raises(ValueError, match="side"):
        on_realised_end(1.0, GRID, REALISED, "mid")


def test_a_row_floor_in_a_jump_carries_both_levels_on_every_axis_and_round_trips():
    f = row_floor(grid_floor(GRID, [0.5, 0.5, 0.52, 0.56, 1.0, 1.0]), GRID, AXES)
    assert f.bound is Bound.IN_JUMP and f.bracket
    assert (f.nominal_deg, f.deg, f.mm, f.mm_physical) == (0.7, 0.81, 1.62, 0.81 * 2.5)
    assert (f.upper_nominal_deg, f.upper_deg, f.upper_mm, f.upper_mm_physical) == (1.45, 53.9, 107.8, 53.9 * 2.5)
    assert f.upper("deg") == 53.9
    doc = f.to_json("floor")
    assert doc["floor_bound"] == "in jump" and doc["floor_upper_deg"] == 53.9
    assert Floor.from_json(json.loads(json.dumps(doc)), "floor") == f
    # a smooth axis gives a plain floor whose JSON has no upper keys
    plain = row_floor(grid_floor(GRID, [0.5, 0.5, 0.52, 0.56, 1.0, 1.0]), GRID, {a: GRID * 1.1 for a in AXES})
    assert plain.bound is Bound.EXACT and plain.upper("deg") == plain.deg
    assert not any("upper" in k for k in plain.to_json("floor"))


def test_a_file_from_before_the_brackets_reads_and_writes_unchanged():
    old = {"floor_bound": "=", "floor_nominal_deg": 1.23, "floor_deg": 20.8, "floor_mm": 40.0, "floor_mm_physical": 41.0}
    f = Floor.from_json(old, "floor")
    assert f.upper_deg is None and json.dumps(f.to_json("floor")) == json.dumps(old)
    op = {"budget_per_h": 20.0, "threshold": 1.0, "clean_decisions": 10, "calibration_decisions": 10, "exceedances": 1,
          "expected_exceedances": 1.0, "rate_per_h": 1.0, "rate_ci": [0.1, 2.0], "estimable": True, "reason": "",
          "detection_rate": [0.1], "floor_deg": None, "floor_mm": None, "floor_mm_physical": None,
          "floor_nominal_deg": None, "floor_bound": None}
    assert json.dumps(OperatingPoint.from_json(op).to_json()) == json.dumps(op)


def _row(f: Floor, first: Floor | None = None, op_floor: Floor | None = None) -> Row:
    ops = [] if op_floor is None else [OperatingPoint(20.0, 1.0, 100, 100, 10, 10.0, 20.0, [10.0, 30.0], True, "",
                                                      [0.5], op_floor)]
    return Row("B", "step", 0, "observation", "lstm", "ok", "", list(GRID), [0.5] * 6, [], list(REALISED),
               list(REALISED), list(REALISED), [1] * 6, 1, f, first or f, [None, None], None, 0, ops)


def test_tables_print_a_bracket_as_its_two_ends():
    f = row_floor(grid_floor(GRID, [0.5, 0.5, 0.52, 0.56, 1.0, 1.0]), GRID, AXES)
    assert floor_text(f) == "[0.81, 53.9]° / [1.62, 108] mm / [2.03, 135] mm phys"
    assert cell(_row(f)) == floor_text(f)
    earlier = row_floor(grid_floor(GRID, [0.5, 0.8, 0.95, 0.99, 1.0, 1.0]), GRID, AXES)
    assert cell(_row(f, first=earlier)).endswith(f"(first {earlier.deg:.3g}°)")
    assert cell(_row(earlier, first=f)).endswith("(first [0.81, 53.9]°)")
    assert op_cell(_row(f, op_floor=f)) == "20:[0.81, 53.9]°"


def _sides(gain_num: float, gain_den: float, n_sessions: int = 12, per: int = 20, seed: int = 0):
    """Scores per magnitude for two constructions on the same sessions: injected ~ N(gain * m, 1)
    plus a session offset shared by both (what a paired bootstrap keeps), clean the same windows."""
    rng = np.random.default_rng(seed)
    mags = np.geomspace(0.05, 1.6, 6)
    offset = rng.normal(0, 0.5, n_sessions)
    sess = np.repeat(np.arange(n_sessions), per)
    neg = rng.normal(0, 1, len(sess)) + offset[sess]
    noise = [rng.normal(0, 1, len(sess)) for _ in mags]
    num = ([gain_num * m + z + offset[sess] for m, z in zip(mags, noise)], [sess] * len(mags), list(mags))
    den = ([gain_den * m + z + offset[sess] for m, z in zip(mags, noise)], [sess] * len(mags), list(mags))
    return mags, num, den, neg, sess


def test_a_paired_ratio_interval_is_exactly_one_for_the_same_construction():
    mags, num, den, neg, sess = _sides(4.0, 4.0)
    ci = bootstrap_ratio_ci(mags, num, den, (neg, neg), sess, n_boot=100)
    assert (ci.lo, ci.hi) == (pytest.approx(1.0), pytest.approx(1.0)) and ci.none_fraction == 0.0


def test_a_paired_ratio_interval_holds_the_ratio_of_the_two_floors():
    mags, num, den, neg, sess = _sides(4.0, 8.0)  # num needs twice the magnitude
    ci = bootstrap_ratio_ci(mags, num, den, (neg, neg), sess, n_boot=200)
    point = floor(mags, auc_curve(num[0], neg), kind="sustained") / floor(mags, auc_curve(den[0], neg), kind="sustained")
    assert ci.lo < point < ci.hi and ci.lo > 1.3 and ci.hi < 3.0


def test_a_paired_ratio_interval_widens_to_a_jumps_edges():
    mags, num, den, neg, sess = _sides(4.0, 8.0)
    realised = np.array(num[2]) * np.where(np.arange(len(mags)) >= 4, 50.0, 1.0)  # a runaway above the 4th level
    jumped = bootstrap_ratio_ci(mags, (num[0], num[1], list(realised)), den, (neg, neg), sess, n_boot=200)
    smooth = bootstrap_ratio_ci(mags, num, den, (neg, neg), sess, n_boot=200)
    assert jumped.lo <= smooth.lo and jumped.hi > 10 * smooth.hi
    with pytest.raises(ValueError, match="num needs"):
        bootstrap_ratio_ci(mags, (num[0][:3], num[1], num[2]), den, (neg, neg), sess)
