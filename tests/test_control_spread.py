"""The spread of the negative controls across floors reports."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from experiments.control_spread import control_spread
from experiments.reports import load_report

RESULTS = Path(__file__).resolve().parents[1] / "results"


def test_the_same_report_twice_has_no_spread_and_a_shifted_one_shows_it():
    rep = load_report(RESULTS / "floors_quick.json").campaign
    same = control_spread([rep, rep])
    assert same and all(s.sd == 0 and s.aucs[0] == s.aucs[1] == s.mean for s in same)
    # a planted shift of one detector's zero-magnitude AUC is what the spread reports
    det = next(iter(rep.results.controls))
    c = rep.results.controls[det]
    shifted = replace(c, zero_magnitude=replace(c.zero_magnitude, auc=c.zero_magnitude.auc + 0.1))
    other = replace(rep, results=replace(rep.results, controls={**rep.results.controls, det: shifted}))
    row = next(s for s in control_spread([rep, other]) if (s.detector, s.control) == (det, "zero_magnitude"))
    assert row.sd == pytest.approx(0.1 / 2**0.5) and row.mean == pytest.approx(c.zero_magnitude.auc + 0.05)


def test_one_report_is_refused():
    with pytest.raises(ValueError, match="at least two"):
        control_spread([load_report(RESULTS / "floors_quick.json").campaign])
