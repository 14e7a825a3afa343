"""realcheck on short slices of the vendored recordings: scores, traces, exclusions, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration import realcheck as rc
from twin import realdata
from twin.params import TwinParams
from twin.transmission import TRANSMISSION


def _slice(tmp_path, name, rows, header):
    lines = (realdata.DATA_DIR / name).read_text().splitlines()
    (tmp_path / name).write_text("\n".join(lines[: rows + header]) + "\n")


@pytest.fixture(scope="module")
def checked(tmp_path_factory):
    d = tmp_path_factory.mktemp("uiuc")
    _slice(d, realdata.DAC_FILE, 1000, 0)
    _slice(d, realdata.LI_FILE, 1000, 0)
    _slice(d, realdata.SERVO_FILE, 1500, 1)
    traces = d / "traces"
    return d, rc.realcheck(d, TwinParams(), traces), traces


def test_realcheck_scores_and_skips(checked):
    _, out, _ = checked
    assert out["skipped"] == {}
    assert "transmission" not in out  # test_joint123.csv absent from the slice: not checked
    for k in "012":
        for part in ("fit", "held_out"):
            e = out["dac"]["motors"][k][part]
            assert {"velocity_r2_h100", "velocity_corr_open", "li_velocity_corr"} <= set(e)
    s = out["servo"]
    assert s["rows"] == 1500 and s["fit"]["rows_scored"] == 750
    # the real servo's set point leads its motor by tens of ms (facts s.7: roughly 30-40)
    assert 10 <= s["fit"]["robot"]["lead_ms"] <= 60
    json.dumps(out, allow_nan=False)


def test_traces_one_row_per_input_row(checked):
    d, _, traces = checked
    dac = (traces / "realcheck_dac.csv").read_text().splitlines()
    assert dac[0] == "t_s,mvel0_h100,mvel1_h100,mvel2_h100,mvel0_open,mvel1_open,mvel2_open"
    table = np.loadtxt(traces / "realcheck_dac.csv", delimiter=",", skiprows=1)
    rec = realdata.read_dac(d / realdata.DAC_FILE)
    assert table.shape == (1000, 7)
    assert table[:, 0] == pytest.approx(rec.time)
    assert table[0, 1:4] == pytest.approx(np.degrees(rec.mvel[0]))  # row 0: the recorded start
    # a prediction 1 ms after a restart is close to the recorded velocity there (motor deg/s)
    after = np.arange(1, 1000, 100)
    assert np.median(np.abs(table[after, 1] - np.degrees(rec.mvel[after, 0]))) < 0.2 * np.std(np.degrees(rec.mvel[:, 0]))
    servo = (traces / "realcheck_servo.csv").read_text().splitlines()
    assert servo[0] == "t_s,mpos0" and len(servo) == 1501


def test_missing_files_skip_their_part(tmp_path):
    _slice(tmp_path, realdata.SERVO_FILE, 300, 1)
    out = rc.realcheck(tmp_path, TwinParams())
    assert "dac" not in out and "dac" in out["skipped"] and "servo" in out


def test_bad_input_names_file_and_row(tmp_path):
    lines = (realdata.DATA_DIR / realdata.DAC_FILE).read_text().splitlines()[:100]
    lines[41] += " 7"
    (tmp_path / realdata.DAC_FILE).write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"dac_mvel_mpos\.txt: row 42: 10 columns"):
        rc.realcheck(tmp_path, TwinParams())


def test_masked_lead_recovers_a_shift():
    rng = np.random.default_rng(3)
    u = np.cumsum(np.convolve(rng.normal(size=3000), np.ones(30) / 30, mode="same"))
    y = np.r_[np.full(17, u[0]), u[:-17]]
    keep = np.ones(3000, bool)
    keep[1000:1400] = False
    lag, reduction = rc.masked_lead(u, y, keep, 100)
    assert lag == 17 and reduction > 0.99


def test_servo_exclusion_rule():
    rec = realdata.read_servo()
    ex = rc.servo_exclusion(rec)
    j1 = rec.mpos_d / TRANSMISSION[0]
    assert not ex.keep[j1 < 0].any()  # the set point below the shoulder's 0 deg limit
    assert ex.outside_limits == int((j1 < 0).sum()) and ex.recovery == int(rc.SERVO_RECOVERY_S * 1000)


def test_plant_scales_by_array_equal_plant_scales_by_mjcf():
    """The fit edits compiled models (mj_setConst after armature); TwinParams edits the MJCF: same physics."""
    from calibration.plantfit import FIT_FIELDS, PlantProblem

    rec = realdata.read_dac()
    p = PlantProblem(rec, TwinParams(), FIT_FIELDS, rows=(0, 400))
    x = p.x0() + np.r_[np.log([3, 2, 1.5, 2, 1, 3, 4, 1, 2]), 1.0, -2.0, 3.0]
    a = p.predict(x)[0]
    q = PlantProblem(rec, p.params_for(x), FIT_FIELDS, rows=(0, 400))
    b = q.predict(q.x0())[0]
    assert np.abs(a - b).max() < 1e-9 * np.abs(a).max()
    # the inertia really changes the motion (MuJoCo 4 ignores a bare dof_armature edit)
    x2 = x.copy()
    x2[0] += np.log(10)
    assert np.abs(p.predict(x2)[0] - a).max() > 1e-3 * np.abs(a).max()


def test_default_params_unchanged_by_plant_fields():
    from twin.model import Twin

    t = Twin("unloaded", TwinParams())
    assert t.model.dof_armature[t.dof_rotor[:3]] == pytest.approx([1.8972e-6] * 3)
    assert t.model.tendon_stiffness[t.tendon[:3]] == pytest.approx([1.44e6, 3.52e5, 18500])
    # a file written before the plant fields (calibration v3) loads with the model's plant
    old = TwinParams.load(realdata.DATA_DIR.parents[1] / "results" / "params_v3_delay_gains.json")
    assert old.dac_offset_nm == (0, 0, 0) and old.rotor_inertia_scale == (1, 1, 1)


def test_fit_lowers_the_cost_on_a_slice():
    from calibration.plantfit import FIT_FIELDS, PlantProblem, fit_scipy

    p = PlantProblem(realdata.read_dac(), TwinParams(), FIT_FIELDS, rows=(0, 1000))
    r0 = p.residual(p.x0())
    x, info = fit_scipy(p, max_nfev=4)
    assert info["cost"] < 0.5 * float(r0 @ r0)
    assert p.r2(x)[0] > p.r2(p.x0())[0]
