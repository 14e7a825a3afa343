"""The RAVEN software builds (twin.rig): each difference from the twin before the rigs, shown on
the twin doing what the source does, in both engines where both run it."""

import dataclasses

import numpy as np
import pytest
from scipy import signal

from twin.commands import hold, sweep
from twin.control import Controller, estop_tripped, software_dac
from twin.injection import Injection
from twin.kinematics import HOME, gravity_torque
from twin.model import Twin
from twin.params import TICK, TwinParams
from twin.replay import run_batched, run_reference
from twin.rig import (
    DAC_SIGN,
    LEGACY,
    PUBLIC_LOGS,
    UIUC_2015,
    StateFilter,
    get_rig,
    lowpass,
    oppose_grip_shift,
)
from twin.transmission import MOTOR_ENCODER_CPR, NM_PER_COUNT, quantise_motor
from twin.trial import telemetry_from_run

DEG = np.pi / 180


def _params(rig: str) -> TwinParams:
    return dataclasses.replace(TwinParams.default(), rig=rig)


@pytest.fixture(scope="module")
def public_runs():
    """A short sweep on the default rig through both engines."""
    p = _params("public-logs")
    c = sweep(1.5, seed=3)
    return run_reference(Twin("500g", p), c), run_batched(Twin("500g", p, servo_in_engine=True), [(c, None)])[0]


def test_presets_and_a_clear_error():
    assert TwinParams().rig == "public-logs"
    assert get_rig("uiuc-2015") is UIUC_2015
    with pytest.raises(ValueError, match=r"unknown rig 'bench'.*public-logs, uiuc-2015, legacy"):
        get_rig("bench")
    with pytest.raises(ValueError, match="unknown rig"):
        TwinParams(rig="bench")
    # the UIUC build's parameter file: jaws KP 0.02, KI 0; the rest as the facts
    g = _params("uiuc-2015").servo_gains
    assert g.kp[5:] == (0.02, 0.02) and g.ki[5:] == (0.0, 0.0) and g.kp[:5] == TwinParams().gains.kp[:5]
    assert _params("public-logs").servo_gains == TwinParams.default().gains


def test_dac_truncates_toward_zero_and_logs_the_software_sign():
    tau = np.array([2.9, -2.9, 0.6, -0.6, 0, 0, 0]) * NM_PER_COUNT
    np.testing.assert_array_equal(software_dac(PUBLIC_LOGS, tau)[:4], [2, -2, 0, 0])
    np.testing.assert_array_equal(software_dac(LEGACY, tau)[:4], [3, -3, 1, -1])
    assert DAC_SIGN == -1  # t_to_DAC_val.cpp: dac_val = -tau / 2.7058e-4 on the gold arm


def test_logged_tau_is_the_float_law_and_dac_its_truncated_negative(public_runs):
    for raw in public_runs:
        tel = telemetry_from_run(raw)
        np.testing.assert_array_equal(tel.tau, raw.tau_law)
        counts = np.clip(np.trunc(raw.tau_law / NM_PER_COUNT), -PUBLIC_LOGS.clip, PUBLIC_LOGS.clip)
        np.testing.assert_array_equal(tel.dac, -counts)
        # the law is not on the DAC grid (it is logged before truncation)
        frac = np.abs(raw.tau_law[:, :3] / NM_PER_COUNT[:3] % 1)
        assert np.mean((frac > 0.01) & (frac < 0.99)) > 0.9


def test_one_tick_from_sample_to_actuation(public_runs):
    for raw in public_runs:
        written = raw.tau_written / NM_PER_COUNT
        # what reaches the motors at tick k is what the software commanded at tick k - 1
        np.testing.assert_allclose(written[1:], raw.dac_cmd[:-1], atol=1e-6)
        assert np.any(raw.dac_cmd[1:] != raw.dac_cmd[:-1])  # the check is not vacuous
    legacy = run_reference(Twin("500g", _params("legacy")), sweep(0.5, seed=3))
    np.testing.assert_allclose(legacy.tau_written / NM_PER_COUNT, legacy.dac_cmd, atol=1e-6)


def test_engines_agree_on_the_default_rig(public_runs):
    ref, bat = public_runs
    assert ref.rig == bat.rig == "public-logs"
    diff = np.abs(bat.q_link - ref.q_link)
    assert diff[:, :2].max() < 0.05 * DEG and diff[:, 2].max() < 30e-6
    # the batched engine's recomputed law carries the same gravity and PD as the reference's: the
    # tick-level torque is chaotic (tests/test_replay.py), its 100 ms means are not
    blocks = lambda x: x[: len(x) // 100 * 100, :3].reshape(-1, 100, 3).mean(axis=1)  # noqa: E731
    rms = lambda x: np.sqrt(np.mean(x**2, axis=0))  # noqa: E731
    assert np.all(rms(blocks(bat.tau_law) - blocks(ref.tau_law)) < 0.1 * rms(blocks(ref.tau_law)))


def test_estop_is_tested_before_the_clip():
    tau = np.zeros(7)
    tau[0] = 25000 * NM_PER_COUNT[0]
    assert software_dac(PUBLIC_LOGS, tau)[0] == 2500  # the clip alone would let it through
    assert estop_tripped(PUBLIC_LOGS, tau)
    assert not estop_tripped(LEGACY, tau)  # the twin before the rigs clipped first
    tau[0] = 13000 * NM_PER_COUNT[0]
    assert estop_tripped(UIUC_2015, tau) and not estop_tripped(PUBLIC_LOGS, tau)


@pytest.mark.parametrize("engine", ["reference", "batched"])
def test_a_c_loop_step_trips_the_robots_estop(engine):
    # a 1 deg jump of the reported shoulder puts KD x jump / 1 ms (about 70,000 counts) into the
    # command: the source's e-stop stops the robot; the twin records when and runs on
    p = _params("public-logs")
    inj = Injection("C-loop", "step", 0, 1.0 * DEG, 0.3)
    c = hold(0.6)
    if engine == "reference":
        raw = run_reference(Twin("unloaded", p), c, inj)
    else:
        raw = run_batched(Twin("unloaded", p, servo_in_engine=True), [(c, inj)])[0]
    assert raw.estop_s == pytest.approx(0.3, abs=2e-3)
    clean = run_reference(Twin("unloaded", p), c) if engine == "reference" else \
        run_batched(Twin("unloaded", p, servo_in_engine=True), [(c, None)])[0]
    assert clean.estop_s is None


def test_jaw_2_is_never_clipped():
    tau = np.zeros(7)
    tau[5] = tau[6] = 9000 * NM_PER_COUNT[6]
    counts = software_dac(PUBLIC_LOGS, tau)
    assert counts[5] == 3800 and counts[6] == 9000
    assert software_dac(LEGACY, tau)[6] == 3800


def test_the_state_filter_is_the_sources_butterworth():
    # the source's rounded coefficients against scipy's 3rd-order Butterworth at 120 Hz / 1 kHz
    b, a = signal.butter(3, 120.0, fs=1000.0)
    x = np.r_[np.zeros(10), np.ones(60)]
    f = StateFilter()
    ours = np.array([f.step(v) for v in x])
    np.testing.assert_allclose(ours, signal.lfilter(b, a, x), atol=2e-4)
    np.testing.assert_allclose(lowpass(x), ours, atol=1e-12)
    # the step's half-way point lags the step by about 2.5 ms (the facts' delay)
    assert 2 <= np.argmax(ours >= 0.5) - 10 <= 4
    _, h = signal.freqz([0.02864, 0.08591, 0.08591, 0.02864], [1, -1.5189, 0.96, -0.212], worN=[120.0], fs=1000.0)
    assert abs(abs(h[0]) - 0.707) < 0.01


def test_the_uiuc_rig_filters_in_both_engines_and_the_log_shows_it():
    p = _params("uiuc-2015")
    c = sweep(1.0, seed=5)
    ref = run_reference(Twin("unloaded", p), c)
    bat = run_batched(Twin("unloaded", p, servo_in_engine=True), [(c, None)])[0]
    step = 2 * np.pi / MOTOR_ENCODER_CPR
    for raw in (ref, bat):
        tel = telemetry_from_run(raw)
        # mpos is no longer on the encoder grid, and mvel is its 1 ms difference
        off_grid = np.abs(tel.mpos[:, :3] / step - np.round(tel.mpos[:, :3] / step))
        assert np.median(off_grid) > 0.05
        # (to the log's float32 degrees: the rig's default sensor, twin.sensor, differences the
        # software's float32 angle in rad, and the log rounds both columns to float32 degrees)
        ulp = np.spacing(np.abs(np.degrees(tel.mpos)).astype(np.float32)).astype(float) * DEG
        assert np.all(np.abs(tel.mvel[1:] - np.diff(tel.mpos, axis=0) / TICK) <= 2 * (ulp[1:] + ulp[:-1]) / TICK + 1e-9)
    assert np.abs(bat.q_link - ref.q_link)[:, :2].max() < 0.05 * DEG
    # a planted fault: the raw encoder angle is far from what the filtered rig logs
    raw_grid = quantise_motor(ref.q_rotor)
    assert np.abs(raw_grid - telemetry_from_run(ref).mpos)[:, :3].max() > step
    # both engines log the same filtered joints (to the engines' agreement)
    assert np.abs(telemetry_from_run(bat).jpos - telemetry_from_run(ref).jpos)[:, :2].max() < 0.05 * DEG


def test_uiuc_rig_compensates_no_gravity_and_public_logs_maps_it_diagonally():
    q = HOME.copy()
    q[0], q[1] = 30 * DEG, 70 * DEG
    ctrl = Controller(TwinParams().gains, UIUC_2015)
    np.testing.assert_array_equal(ctrl.gravity(q), np.zeros(7))
    f = gravity_torque(q, g=9.80)
    np.testing.assert_allclose(f, gravity_torque(q) * 9.80 / 9.81, rtol=1e-12)
    diag = Controller(TwinParams().gains, PUBLIC_LOGS).gravity(q)
    np.testing.assert_allclose(diag[:3], f[:3] / np.array([136.20, 121.52, 2158.6]) * 12.25)
    coupled = Controller(TwinParams().gains, LEGACY).gravity(q)
    assert abs(diag[1] - coupled[1]) > 1e-3 * abs(coupled[1])  # the missing coupling terms show


def test_pedal_up_is_gravity_alone_and_the_integral_holds():
    ctrl = Controller(TwinParams().gains, PUBLIC_LOGS)
    q = HOME.copy()
    m = np.linspace(0.1, 0.7, 7)
    ctrl.torque(m, q, m + 0.05)  # pedal down: an error accumulates in the tool's integral
    before = ctrl._integral.copy()
    assert np.any(before != 0)
    up = ctrl.torque(m + 0.01, q, m + 0.5, pedal_down=False)
    np.testing.assert_array_equal(up, ctrl.gravity(q))
    np.testing.assert_array_equal(ctrl._integral, before)


def test_oppose_grip_size_in_the_public_logs():
    # OPPOSE_GRIP reverses jaw 1's coupling to the insertion in the public software: the
    # roll - jaw 1 motor difference then carries 2 m_ins / 2.9087, about 945 counts per mm
    q0, q1 = HOME.copy(), HOME.copy()
    q1[2] += 1e-3
    counts = (oppose_grip_shift(q1) - oppose_grip_shift(q0)) / (2 * np.pi / MOTOR_ENCODER_CPR)
    assert counts == pytest.approx(-945, rel=0.01)
    assert PUBLIC_LOGS.oppose_grip and not UIUC_2015.oppose_grip


def test_simulate_says_when_the_robots_estop_would_have_stopped_it(tmp_path, capsys):
    import json

    from experiments.cli import main

    out = tmp_path / "s.json"
    args = ["simulate", "--commands", "hold", "--duration", "1", "--load", "unloaded", "--out", str(tmp_path / "s.csv"),
            "--inject", "C-loop", "--pattern", "step", "--magnitude-deg", "1", "--onset", "0.5", "--json", str(out)]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "attacked run's command tripped the public-logs software's e-stop at 0.50" in text
    info = json.loads(out.read_text())
    assert info["rig"] == "public-logs" and info["estop_s"]["clean"] is None
    assert info["estop_s"]["attacked"] == pytest.approx(0.5, abs=2e-3)
    # the UIUC build runs when asked, and a wrong name is refused by the parser
    assert main([*args[:-2], "--rig", "uiuc-2015", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["rig"] == "uiuc-2015"
    with pytest.raises(SystemExit):
        main([*args, "--rig", "bench"])
