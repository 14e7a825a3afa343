"""The sensor model (twin.sensor): the fitted UIUC sensor reproduces the recordings' held-out
statistics, the exact sensor today's telemetry, and both engines log the same sensed columns."""

import dataclasses

import numpy as np
import pytest

from calibration import sensorfit
from twin.commands import sweep
from twin.params import TICK, TwinParams
from twin.rig import UIUC_2015
from twin.sensor import EXACT, UIUC_2015_SENSOR, get_sensor, read, sensor_for
from twin.transmission import motors_to_joints, quantise_motor
from twin.trial import run_trial

#: held-out tolerance per statistic: relative, except comb_r (absolute coherence)
TOLERANCE = {"coupling_sd": 0.10, "coupling_maxdev": 0.25, "coupling_sd_linear": 0.20, "step_frac_mean": 0.05,
             "step_min": 0.10, "comb_r": 0.05, "mvel_vs_diff_sd": 0.05, "jvel_vs_coupled_sd": 0.05}


@pytest.fixture(scope="module")
def fit():
    return sensorfit.run()


def _close(stat: str, twin: float, real: float) -> bool:
    tol = TOLERANCE[stat]
    return abs(twin - real) <= (tol if stat == "comb_r" else tol * abs(real))


def test_fitted_sensor_reproduces_the_held_out_statistics_and_the_exact_one_does_not(fit):
    check = fit["statistics"]["check"]
    for stat in sensorfit.STATS:
        for k in range(3):
            assert _close(stat, check["uiuc-2015"][stat][k], check["real"][stat][k]), (stat, k, check["uiuc-2015"][stat][k],
                                                                                         check["real"][stat][k])
    # the exact sensor misses what the filter alone does not explain (the residual, float32, jvel)
    for stat in ("coupling_sd", "step_min", "comb_r", "mvel_vs_diff_sd", "jvel_vs_coupled_sd"):
        assert not any(_close(stat, check["exact"][stat][k], check["real"][stat][k]) for k in range(3)), stat
    # the filter alone already puts mpos off the grid: the exact sensor's step fractions are the real ones'
    assert all(_close("step_frac_mean", check["exact"]["step_frac_mean"][k], check["real"]["step_frac_mean"][k])
               for k in range(2))


def test_the_code_carries_the_fitted_values_and_the_data_pick_4000_cpr_and_120_hz(fit):
    got = fit["fitted"]["coupling"]
    want = dict(zip(("tr1", "tr2", "tr4", "c01", "c02", "c12"), UIUC_2015_SENSOR.coupling))
    for name, value in want.items():
        assert abs(got[name] - value) <= 1e-5 * abs(value), name
    assert fit["fitted"]["filter_corner_best_hz"] == 120
    cpr = fit["fitted"]["encoder_cpr_comb_r"]
    assert cpr["4000"] > 2 * max(v for k, v in cpr.items() if k != "4000")
    assert abs(fit["fitted"]["encoder_offset_counts_mod_1_8"] - UIUC_2015_SENSOR.encoder_offset_counts) < 0.005
    assert min(fit["checks"]["dac_is_trunc_of_logged_tau"]) > 0.999


def test_defaults_and_names():
    assert sensor_for("uiuc-2015") is UIUC_2015_SENSOR
    # the software's sensing on both builds (the filter is the rig's); the legacy twin keeps the exact one
    assert sensor_for("public-logs") is UIUC_2015_SENSOR and sensor_for("legacy") is EXACT
    assert sensor_for("uiuc-2015", "exact") is EXACT
    assert dataclasses.replace(TwinParams(), rig="uiuc-2015").sensor_spec is UIUC_2015_SENSOR
    with pytest.raises(ValueError, match=r"unknown sensor 'x'.*exact, uiuc-2015"):
        get_sensor("x")
    with pytest.raises(ValueError, match="unknown sensor"):
        TwinParams(sensor="x")


@pytest.fixture(scope="module")
def uiuc_runs():
    c = sweep(0.3, seed=4)
    out = {}
    for sensor in (None, "exact"):
        p = dataclasses.replace(TwinParams.default(), rig="uiuc-2015", sensor=sensor)
        out[sensor] = {e: run_trial(c, None, "unloaded", p, e) for e in ("reference", "batched")}
    return out


def test_exact_sensor_is_todays_telemetry_bit_for_bit(uiuc_runs):
    for trial in uiuc_runs["exact"].values():
        raw, tel = trial.clean_run, trial.clean
        assert raw.sensor == "exact"
        np.testing.assert_array_equal(tel.mpos, raw.mpos_sw)
        np.testing.assert_array_equal(tel.jpos, motors_to_joints(raw.mpos_sw))
        mvel = np.vstack([np.zeros((1, 7)), np.diff(raw.mpos_sw, axis=0) / TICK])
        np.testing.assert_array_equal(tel.mvel, mvel)
        np.testing.assert_array_equal(tel.jvel, motors_to_joints(mvel))


def test_fitted_sensor_is_deterministic_and_the_same_in_both_engines(uiuc_runs):
    ref, bat = (uiuc_runs[None][e].clean for e in ("reference", "batched"))
    for f in ("mpos", "jpos", "mvel", "jvel"):
        a, b = getattr(ref, f), getattr(bat, f)
        # the engines' float64 angles agree to the last bits; float32 rounding may split a tie
        ulp = np.spacing(np.abs(np.degrees(a)).astype(np.float32)).astype(float) * np.pi / 180
        assert np.all(np.abs(a - b) <= 2 * ulp + 1e-12), f
    raw = uiuc_runs[None]["reference"].clean_run
    again = read(UIUC_2015_SENSOR, UIUC_2015, raw.q_rotor, raw.mpos_sw)
    np.testing.assert_array_equal(again.jpos, ref.jpos)
    # and it differs from the exact sensor's log by the float32 and coupling terms, not more
    exact = uiuc_runs["exact"]["reference"].clean
    assert 0 < np.abs(ref.mpos - exact.mpos)[:, :3].max() < 0.5 * 2 * np.pi / 4000
    assert np.array_equal(quantise_motor(raw.q_rotor), quantise_motor(uiuc_runs["exact"]["reference"].clean_run.q_rotor))
