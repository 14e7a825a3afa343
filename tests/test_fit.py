"""The calibration fit: hypotheses map to twin parameters, the staged optimiser keeps its budget."""

import dataclasses

import numpy as np
import pytest

from calibration.fit import HYPOTHESES, apply, calibration_commands, fit, held_out, held_out_commands, refinement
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


def _fitted(values: dict[str, float], hypothesis: str = "delay+gains") -> TwinParams:
    return dataclasses.replace(TwinParams(), calibration={"hypothesis": hypothesis, "values": values})


def test_refinement_starts_free_parameters_at_the_file_and_holds_the_rest():
    hyp = HYPOTHESES["delay+gains"]
    values = {name: (lo + hi) / 3 for name, _, lo, hi in hyp.parameters}
    restricted, fixed = refinement(hyp, _fitted(values), ["kd_scale_j2", "friction_j2"])
    # the hypothesis's order, not the caller's; bounds unchanged
    assert [p[0] for p in restricted.parameters] == ["friction_j2", "kd_scale_j2"]
    assert all(p[1] == values[p[0]] for p in restricted.parameters)
    bounds = {p[0]: p[2:] for p in hyp.parameters}
    assert all(p[2:] == bounds[p[0]] for p in restricted.parameters)
    assert set(fixed) == {p[0] for p in hyp.parameters} - {"friction_j2", "kd_scale_j2"}
    assert all(fixed[n] == values[n] for n in fixed)
    with pytest.raises(ValueError, match="not parameters of"):
        refinement(hyp, _fitted(values), ["cable_stiffness"])
    with pytest.raises(ValueError, match="not parameters of"):
        refinement(hyp, _fitted(values), [])
    with pytest.raises(ValueError, match="fitted under 'log-timing'"):
        refinement(hyp, _fitted(values, "log-timing"), ["friction_j2"])
    with pytest.raises(ValueError, match="lacks kd_scale_j3"):
        refinement(hyp, _fitted({k: v for k, v in values.items() if k != "kd_scale_j3"}), ["friction_j2"])
    with pytest.raises(ValueError, match="outside its bounds"):
        refinement(hyp, _fitted({**values, "friction_j2": 9.0}), ["friction_j2"])


def test_staged_refinement_of_one_later_joint_skips_stage_one_and_keeps_the_fixed_values():
    hyp = HYPOTHESES["delay+gains"]
    values = {name: start for name, start, _, _ in hyp.parameters}
    values.update(log_rate_hz=170.0, setpoint_delay_ms=2.0, kp_scale_j1=4.0, kd_scale_j1=1.8, friction_j1=1.8)
    restricted, fixed = refinement(hyp, _fitted(values), ["friction_j2", "kp_scale_j2"])
    result = fit(restricted, calibration_commands(1, 12.0), max_evals=6, fixed=fixed)
    assert result.evaluations <= 6
    assert result.params.calibration["optimizer"].startswith("staged: no shared or joint-1 parameter free, then a "
                                                             "Latin-hypercube sample of 2 parameters of joints [2]")
    facts = TwinParams().gains
    assert result.params.gains.kp[0] == pytest.approx(4.0 * facts.kp[0])
    assert result.params.gains.kd[2] == pytest.approx(values["kd_scale_j3"] * facts.kd[2])
    assert result.params.gains.setpoint_delay_ticks == 2 and result.log_rate_hz == 170.0
    record = result.params.calibration
    assert set(record["values"]) == {p[0] for p in hyp.parameters} and record["fixed"] == sorted(fixed)
    assert record["values"]["friction_j3"] == values["friction_j3"]
    assert result.params.friction_scale[1] == pytest.approx(record["values"]["friction_j2"])


def test_rate_profile_reads_one_simulation_at_every_row_rate():
    """Frame counts are rows of the log: the same physics logged twice as fast has leads and
    rises twice as long (within a frame or two of rounding), DC gains unchanged; the fine search
    returns a rate of least cost."""
    from calibration.fit import RATE_TARGETS, best_rate, clean_telemetry, rate_profile

    tel = clean_telemetry(TwinParams(), calibration_commands(2, 20.0, seed=7))
    prof = rate_profile(tel, rates=(60.0, 120.0, 240.0))
    assert [r["rate_hz"] for r in prof] == [60.0, 120.0, 240.0]
    by = {r["rate_hz"]: {(t["signature"], t["joint"]): t["twin"] for t in r["table"]} for r in prof}
    assert all(r["of"] == len(RATE_TARGETS) and r["cost"] > 0 for r in prof)
    for j in (1, 2):
        lead60, lead240 = by[60.0][("lead_frames", j)], by[240.0][("lead_frames", j)]
        assert abs(lead240 - 4 * lead60) <= 4, (j, lead60, lead240)
        assert by[60.0][("dc_gain", j)] == pytest.approx(by[240.0][("dc_gain", j)], abs=0.01)
    # per-frame displacement shrinks with the frame interval
    assert by[240.0][("displacement_sd", 1)] < 0.5 * by[60.0][("displacement_sd", 1)]
    rate, fine = best_rate(prof, lambda rates: rate_profile(tel, rates=rates[::20]), step_hz=1.0)
    assert rate == min([*prof, *fine], key=lambda r: r["cost"])["rate_hz"] and fine
