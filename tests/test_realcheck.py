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


# --------------------------------------------------------------------------- the UIUC rig's replay (issue 19)


def _rec_slice(rows: int) -> realdata.DacRecording:
    rec = realdata.read_dac()
    return realdata.DacRecording(rec.path, rec.time[:rows], rec.mpos[:rows], rec.mvel[:rows], rec.dac[:rows])


@pytest.fixture(scope="module")
def synthetic():
    """A 'recording' made by the twin itself on the uiuc-2015 rig: its raw motor angles through
    the rig's filter, mvel their 1 ms difference, on the real DAC of rows 1-1001."""
    sl = _rec_slice(1001)
    gen = rc.DacPlant(TwinParams(), rig="uiuc-2015", tool_pd=False)
    meas, vel = gen.replay(gen.restarts(sl, np.array([0]), len(sl.time) - 1, warm=0))
    return realdata.DacRecording(sl.path, sl.time, np.vstack([sl.mpos[:1], meas[0]]), np.vstack([sl.mvel[:1], vel[0]]),
                                 sl.dac)


def _scores(plant, rec):
    pred = rc.horizon_prediction(plant, rec)
    held = rc.persistence_prediction(rec)
    r2 = [rc.r_squared(rec.mvel[1:, k], pred[1:, k]) for k in range(3)]
    sk = [rc.skill(rec.mvel[1:, k], pred[1:, k], held[1:, k]) for k in range(3)]
    return r2, sk


def test_replay_of_the_twins_own_filtered_output_is_near_perfect(synthetic):
    """Restarted from the filtered 'recording' (deconvolved raw state, filter history, warm-up),
    the same twin on the same rig predicts its own filtered velocity almost exactly."""
    r2, sk = _scores(rc.DacPlant(TwinParams(), rig="uiuc-2015", tool_pd=False), synthetic)
    assert min(r2) > 0.995 and min(sk) > 0.99


def test_filter_off_fails_the_filtered_comparison(synthetic):
    """Planted fault: the same replay with the rig's filter off (public-logs: raw angles, else
    the same replay for a DAC-driven plant) compares raw velocities with filtered ones."""
    _, sk_on = _scores(rc.DacPlant(TwinParams(), rig="uiuc-2015", tool_pd=False), synthetic)
    _, sk_off = _scores(rc.DacPlant(TwinParams(), rig="public-logs", tool_pd=False), synthetic)
    # the squared error over persistence's: at least 3x larger on the shoulder and the elbow (measured 4.5x, 13x)
    assert 1 - sk_off[0] > 3 * (1 - sk_on[0]) and 1 - sk_off[1] > 3 * (1 - sk_on[1])


def test_warm_up_builds_the_cable_stretch(synthetic):
    """Planted fault: restarting at the rigid coupling (no warm-up) rings: the shoulder's skill
    on the twin's own output drops by far more than the warm-up leaves."""
    plant = rc.DacPlant(TwinParams(), rig="uiuc-2015", tool_pd=False)
    n = len(synthetic.time)
    starts = rc.restart_rows(n, 100)
    _, cold = plant.replay(plant.restarts(synthetic, starts, 100, warm=0))
    _, warm = plant.replay(plant.restarts(synthetic, starts, 100))
    target = np.stack([synthetic.mvel[s + 1 : s + 101] for s in starts[:-1]])
    err = lambda v: np.sum((v[:-1, :, 0] - target[:, :, 0]) ** 2)  # noqa: E731
    assert err(warm) < 0.1 * err(cold)


def test_raw_estimate_undoes_the_filter():
    """A smooth raw angle plus encoder steps, filtered by the rig: the causal deconvolution
    recovers the raw angle at the restart far better than the filtered angle does (which lags
    by about 2.5 ms), and its velocity better than the filtered 1 ms difference."""
    from twin.rig import lowpass

    t = np.arange(3000) * 1e-3
    x = 0.5 * np.sin(2 * np.pi * 3.0 * t) + 0.2 * np.sin(2 * np.pi * 11.0 * t + 1.0)
    xq = np.round(x / (2 * np.pi / 4000)) * (2 * np.pi / 4000) + 0.3
    y = lowpass(xq[:, None])
    starts = np.arange(200, 3000, 100)
    hist, vel = rc.raw_estimate(y, starts)
    v_true = 2 * np.pi * (1.5 * np.cos(2 * np.pi * 3.0 * t) + 2.2 * np.cos(2 * np.pi * 11.0 * t + 1.0))
    est = np.abs(hist[:, 0, 0] - (x[starts] + 0.3)).mean()
    lag = np.abs(y[starts, 0] - (x[starts] + 0.3)).mean()
    assert est < 0.25 * lag
    # the velocity, on the same angle without the encoder's steps (their 1.6 rad/s jumps are noise to both)
    ys = lowpass(x[:, None] + 0.3)
    _, vel = rc.raw_estimate(ys, starts)
    v_filt = (ys[starts, 0] - ys[starts - 1, 0]) / 1e-3
    # the newest sample is the least determined (B0 = 0.029): the endpoint velocity is only somewhat
    # better than the filtered difference (measured 1.45 against 1.66 rad/s), the angle 14x better
    assert np.abs(vel[:, 0] - v_true[starts]).mean() < 0.95 * np.abs(v_filt - v_true[starts]).mean()
    # the history holds the last three raw angles, newest first
    assert np.abs(hist[:, 1, 0] - (x[starts - 1] + 0.3)).mean() < 0.25 * lag


def test_persistence_holds_each_restarts_recorded_velocity():
    """Planted faults a wrong baseline would show: holding the next row's velocity, or the
    previous restart's, fails these equalities."""
    rec = _rec_slice(450)
    held = rc.persistence_prediction(rec, 100)
    for s in (0, 100, 200, 300, 400):
        rows = np.arange(s + 1, min(s + 101, 450))
        assert np.array_equal(held[rows], np.repeat(rec.mvel[s][None], len(rows), axis=0))
    assert np.array_equal(held[0], rec.mvel[0])
    # skill: 0 for the baseline itself, 1 for a perfect prediction, SSE ratio otherwise
    a, b = rec.mvel[1:, 0], held[1:, 0]
    assert rc.skill(a, b, b) == 0.0 and rc.skill(a, a, b) == 1.0
    assert rc.skill(a, 0.5 * (a + b), b) == pytest.approx(0.75)


def test_tool_pd_follows_the_insertion_and_changes_it():
    """The tool law is zero at the rigid coupling at rest (its set point follows the measured
    insertion), pulls when a tool motor lags, and its pull changes the insertion's replay; with
    all tool gains zero the loop reproduces the unpowered (single-rollout) replay exactly."""
    from dataclasses import replace

    from twin.params import ServoGains

    plant = rc.DacPlant(TwinParams(), rig="uiuc-2015")
    m3 = np.array([[1.0, 2.0, 900.0]])
    y = plant.all_motors(m3)
    assert np.abs(plant._tool_law(y, y, np.zeros((1, 4)))).max() == 0.0
    lag = y.copy()
    lag[0, 3] -= 0.05  # the roll motor 0.05 rad behind its set point
    tau = plant._tool_law(lag, lag, np.zeros((1, 4)))
    assert tau[0, 0] > 0 and np.all(tau[0, 1:] == 0)
    # uiuc-2015's jaw gains (KP 0.02, KI 0) reach the tool law
    assert plant.params.servo_gains.kp[5] == 0.02 and plant.params.servo_gains.ki[5] == 0.0
    sl = _rec_slice(401)
    starts = rc.restart_rows(401, 100)
    off = rc.DacPlant(TwinParams(), rig="uiuc-2015", tool_pd=False)
    _, v_off = off.replay(off.restarts(sl, starts, 100))
    _, v_on = plant.replay(plant.restarts(sl, starts, 100))
    assert np.abs(v_on[..., 2] - v_off[..., 2]).max() > 0.05 * np.abs(v_off[..., 2]).max()
    zero = replace(TwinParams(), gains=ServoGains(kp=(0.3, 0.3, 0.15, 0, 0, 0, 0), kd=(0.008, 0.008, 0.012, 0, 0, 0, 0),
                                                  ki=(0,) * 7))
    z = rc.DacPlant(zero, rig="legacy")  # legacy: no jaw-gain override
    zo = rc.DacPlant(zero, rig="legacy", tool_pd=False)
    _, a = z.replay(z.restarts(sl, starts, 100))
    _, b = zo.replay(zo.restarts(sl, starts, 100))
    assert np.abs(a - b).max() < 1e-9 * np.abs(b).max()


def test_best_delay_and_servo_skill():
    rng = np.random.default_rng(5)
    u = np.cumsum(np.convolve(rng.normal(size=3000), np.ones(40) / 40, mode="same"))
    y = np.r_[np.full(23, u[0]), u[:-23]]
    keep = np.ones(3000, bool)
    assert rc.best_delay(u, y, keep, 100) == 23
    assert rc.best_delay(u, u, keep, 100) == 0


def test_model_output_one_row_fewer_is_aligned(tmp_path):
    rec = _rec_slice(300)
    li = realdata.read_li()
    short = realdata.ModelOutput(li.path, li.time[:299], li.mpos[:299], li.mvel[:299])
    vel, rows = rc.align_model_output(short, rec)
    assert vel.shape == (300, 3) and rows[:299].all() and not rows[299]
    assert np.array_equal(vel[:299], li.mvel[:299])
    bad = realdata.ModelOutput(li.path, li.time[:298], li.mpos[:298], li.mvel[:298])
    with pytest.raises(ValueError, match=r"Li_DYN_model_output\.csv: 298 rows, expected 300 or 299"):
        rc.align_model_output(bad, rec)


def test_realcheck_records_the_rig(checked):
    _, out, _ = checked
    assert out["rig"] == "uiuc-2015" and out["dac"]["rig"] == "uiuc-2015" and out["servo"]["rig"] == "uiuc-2015"
    for k in "012":
        e = out["dac"]["motors"][k]["held_out"]
        assert {"persistence_r2_h100", "skill_h100", "skill_h100_without_tool_pd"} <= set(e)
    for part in ("fit", "held_out"):
        assert "skill_over_pure_delay" in out["servo"][part]
    with pytest.raises(ValueError, match="unknown rig"):
        rc.realcheck(checked[0], TwinParams(), rig="nonesuch")


def test_plant_problem_scores_skill_and_chosen_motors():
    """The fit's residual counts only ``score_motors``; its skill is realcheck's (persistence of
    each restart's recorded velocity), on the uiuc-2015 replay by default."""
    from calibration.plantfit import FIT_FIELDS, PlantProblem

    rec = realdata.read_dac()
    p = PlantProblem(rec, TwinParams(), FIT_FIELDS, rows=(0, 401), score_motors=(0, 1))
    assert p.rig == "uiuc-2015" and p.tool_pd
    pred = p.predict(p.x0())[0]
    assert p.residual_of(pred).size == len(p.starts) * p.h * 2
    s = p.scores(p.x0())
    for k in range(3):
        held = np.repeat(rec.mvel[p.starts][:, None, k], p.h, axis=1)
        assert s["skill"][k] == pytest.approx(rc.skill(p.target[:, :, k], pred[:, :, k], held))
    assert np.array_equal(p.held[:, :, 0], np.repeat(rec.mvel[p.starts, 0][:, None], p.h, axis=1))


def test_leave_one_segment_out_skill():
    """Three 2-row segments; leaving each out in turn gives the skills computed by hand."""
    a = np.array([0.0, 1, 1, 1, 1, 1, 1])
    p = np.array([0.0, 1, 1, 1, 1, 0, 0])  # wrong only in the third segment (rows 5, 6)
    b = np.array([0.0, 0, 0, 0, 0, 0, 0])  # baseline wrong everywhere: SSE 2 per segment
    rows = np.r_[False, np.ones(6, bool)]
    lo, hi = rc.leave_one_out_skill(a, p, b, rows, 2)
    assert lo == pytest.approx(1 - 2 / 4) and hi == pytest.approx(1.0)
    assert rc.skill(a[rows], p[rows], b[rows]) == pytest.approx(1 - 2 / 6)


def test_fitted_offset_and_gain_equal_the_parameter_file_in_any_order():
    """Planted fault: applying the offset before the gain scaled the fitted offset by the gain, so
    the written parameters were not the fitted plant. The compiled-model edit (any field order,
    a non-zero base offset) must equal the TwinParams model the file describes."""
    from dataclasses import replace

    from calibration.plantfit import PlantProblem

    rec = realdata.read_dac()
    base = replace(TwinParams(), dac_offset_nm=(0.002, -0.003, 0.001))
    for fields in (("dac_offset_nm", "dac_gain_scale"), ("dac_gain_scale", "dac_offset_nm")):
        p = PlantProblem(rec, base, fields, rows=(0, 301), tool_pd=False)
        x = p.x0().copy()
        i_off, i_gain = fields.index("dac_offset_nm"), fields.index("dac_gain_scale")
        x[3 * i_off : 3 * i_off + 3] = np.array([0.01, 0.02, 0.3]) / 0.01
        x[3 * i_gain : 3 * i_gain + 3] = np.log([0.5, 3.0, 0.05])
        a = p.predict(x)[0]
        q = PlantProblem(rec, p.params_for(x), fields, rows=(0, 301), tool_pd=False)
        b = q.predict(q.x0())[0]
        assert np.abs(a - b).max() < 1e-6 * np.abs(b).max()
