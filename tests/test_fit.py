"""The calibration fit: hypotheses map to twin parameters, the staged optimiser keeps its budget."""

import numpy as np
import pytest

from calibration.fit import HYPOTHESES, apply, calibration_commands, fit, held_out, held_out_commands
from calibration.targets import PUBLISHED
from twin.params import TwinParams


def test_named_values_map_to_the_twin_parameters_they_name():
    base = TwinParams()
    params, rate = apply({"log_rate_hz": 90.0, "setpoint_delay_ms": 11.6, "kp_scale_j2": 2.0, "kd_scale_j3": 0.5,
                          "friction_j1": 0.7}, base)
    assert rate == 90.0
    assert params.gains.setpoint_delay == pytest.approx(0.012)  # whole ms
    assert params.gains.kp[1] == pytest.approx(2 * base.gains.kp[1]) and params.gains.kp[0] == base.gains.kp[0]
    assert params.gains.kd[2] == pytest.approx(0.5 * base.gains.kd[2]) and params.gains.kd[1] == base.gains.kd[1]
    assert params.friction_scale == (0.7, 1.0, 1.0)


def test_staged_fit_keeps_its_budget_and_bounds_and_reports_held_out_sessions():
    hyp = HYPOTHESES["delay+gains"]
    commands = calibration_commands(1, 12.0)
    result = fit(hyp, commands, max_evals=24)
    assert result.evaluations <= 24
    # stage 1's Sobol population (32) would take the whole budget; it is capped so stage 2 samples
    assert "Latin-hypercube sample of 6 parameters of joints [2, 3] (" in result.params.calibration["optimizer"]
    assert int(result.params.calibration["optimizer"].rsplit("(", 1)[1].split()[0]) >= 12
    assert "staged" in result.params.calibration["optimizer"]
    for name, _, lo, hi in hyp.parameters:
        assert lo <= result.values[name] <= hi, name
    assert result.params.gains.setpoint_delay_ticks == round(result.values["setpoint_delay_ms"])
    assert len(result.rows) == len(PUBLISHED)
    checked = held_out(result.params, result.log_rate_hz, held_out_commands(2, 1, 12.0))
    assert [(r["signature"], r["joint"]) for r in checked] == [(s.name, s.joint) for s in PUBLISHED]
    assert any(r["values"][0] != r["values"][1] for r in checked)  # other commands, other numbers
    for r in checked:
        v = [x for x in r["values"] if x is not None]
        if len(v) == 2:
            assert r["mean"] == pytest.approx(np.mean(v)) and r["sd"] == pytest.approx(np.std(v, ddof=1))
            assert r["fraction_within"] == np.mean([abs(x - r["target"]) <= r["tolerance"] for x in v])
    with pytest.raises(ValueError, match="too small for two stages"):
        fit(hyp, commands, max_evals=14)
    assert np.isfinite(result.cost)
