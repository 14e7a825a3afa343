"""Identification: recovers a known servo, flags what it cannot trust, refuses what it cannot do."""

import dataclasses

import numpy as np
import pytest

from calibration.identify import ArxFit, IdentificationError, fit_arx, identification, lead_frames, portmanteau, torque_motion
from twin.commands import Commands, hold, teleop, teleop_fold
from twin.kinematics import HOME
from twin.params import CreepParams, TwinParams
from twin.telemetry import resample_hold
from twin.trial import run_trials

# A linear servo (no Coulomb friction, no creep): what ARX can represent.
LINEAR = dataclasses.replace(TwinParams(), friction_scale=(0.0, 0.0, 0.0), creep=CreepParams(rate=(0.0,) * 7))
#: Slow surgeon-like motion (J1, J2 deg/s, J3 mm/s RMS; a third of the Peng recordings' top speeds),
#: where the servo's lag behind a ramp is what the cross-correlation reads
SLOW = np.array([1.0, 4.0 / 3.0, 7.0 / 3.0])


@pytest.fixture(scope="module")
def linear_twin():
    steps, ramps = [], []
    for j, m, v in ((0, np.radians(0.2), np.radians(2.0)), (1, np.radians(0.2), np.radians(2.5)), (2, 0.002, 0.005)):
        q = np.tile(HOME, (3000, 1))
        q[1000:, j] += m
        steps.append((j, m, Commands(q, f"step J{j + 1}")))
        q = np.tile(HOME, (3000, 1))
        q[1000:, j] += v * np.arange(2000) / 1000
        ramps.append((j, v, Commands(q, f"ramp J{j + 1}")))
    sessions = [teleop_fold(25.0, seed=i, tremor_deg=0.02, speed_rms=SLOW) for i in range(3)]
    step_runs = run_trials([c for _, _, c in steps], [None] * len(steps), params=LINEAR)
    session_runs = run_trials(sessions, [None] * len(sessions), params=LINEAR)
    truth = {}
    for (j, m, _), r in zip(steps, step_runs):
        tel = resample_hold(r.clean, 660.0)
        y = tel.jpos[:, j] - tel.jpos[np.searchsorted(tel.time, 0.99), j]
        k0 = np.searchsorted(tel.time, 1.0)
        final = y[-300:].mean()
        truth[j] = {"rise90": int(np.argmax(y[k0:] >= 0.9 * final)), "dc": final / m}
    for (j, v, _), r in zip(ramps, run_trials([c for _, _, c in ramps], [None] * len(ramps), params=LINEAR)):
        err = r.clean.jpos_d[:, j] - r.clean.jpos[:, j]
        steady, before = r.clean.time > 2.0, (r.clean.time > 0.5) & (r.clean.time < 1.0)  # (gravity-model offset)
        truth[j]["lag_frames"] = float((err[steady].mean() - err[before].mean()) / v * 660)
    logs = [resample_hold(r.clean, 660.0) for r in session_runs]
    smooth = run_trials([teleop_fold(25.0, seed=10 + i, tremor_deg=0.0, speed_rms=SLOW) for i in range(2)], [None] * 2,
                        params=LINEAR)
    return truth, identify(logs), identify([resample_hold(r.clean, 660.0) for r in smooth])


def identify(sessions, na=6, nb=4, decimate=None):
    """The JSON form of ``identification`` (what ``raven2-twin identify`` writes), read by the tests below."""
    return identification(sessions, na, nb, decimate).to_json()


def test_identification_recovers_the_twins_servo(linear_twin):
    truth, ident, smooth = linear_twin
    for entry in ident["joints"]:
        j = entry["joint"] - 1
        arx = entry["arx"]
        assert abs(arx["rise90_frames"] - truth[j]["rise90"]) <= 3, (j, arx["rise90_frames"], truth[j])
        assert abs(arx["dc_gain"] - truth[j]["dc"]) < 0.02
        assert abs(arx["dc_gain"] - arx["dc_gain_step"]) < 1e-3
        assert entry["etfe"]["coherence_1hz"] > 0.9
        assert abs(entry["etfe"]["arx_mag_1hz"] - entry["etfe"]["etfe_mag_1hz"]) < 0.05
    # lead: the servo's lag behind a constant-velocity ramp (about KD/KP: 17.6 frames J1/J2, 53 J3
    # at 660 Hz), measured on the twin, against the paper's estimator (velocity cross-correlation
    # peak) on smooth motion. The peak weights the frequencies the motion's velocity has (up to
    # ~2 Hz here), where a second-order servo's delay is no longer its DC value: measured 24 (J1)
    # against 16.8 frames on these seeds with the engine's quantised servo (23 without). So the
    # estimator is held to 45 % of the true lag, and the README says the lead is a
    # cross-correlation statistic, not the servo's lag.
    for entry in smooth["joints"]:
        lag = truth[entry["joint"] - 1]["lag_frames"]
        assert abs(entry["lead_frames"] - lag) <= 0.45 * lag, (entry["joint"], entry["lead_frames"], lag)
        assert entry["lead_residual_reduction"] > 0.5


def _arx_plant(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A known second-order ARX plant driven by white input with white equation noise."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    e = 0.05 * rng.standard_normal(n)
    y = np.zeros(n)
    for t in range(2, n):
        y[t] = 1.5 * y[t - 1] - 0.7 * y[t - 2] + 0.1 * u[t - 1] + 0.1 * u[t - 2] + e[t]
    return y, u


def test_whiteness_passes_the_right_order_and_flags_a_wrong_one():
    y, u = _arx_plant(20_000)
    train, held = [(y[:14_000], u[:14_000])], [(y[14_000:], u[14_000:])]
    for (na, nb, delay), should_pass in (((2, 1, 1), True), ((1, 0, 1), False)):
        theta = fit_arx(train, na, nb, delay)
        fit = ArxFit(na, nb, delay, tuple(theta[:na]), tuple(theta[na:]), 0, 0)
        res = held[0][0][max(na, delay + nb):] - fit.predict(*held[0])
        _, white = portmanteau(res)
        assert white is should_pass, (na, nb, delay)
    theta = fit_arx(train, 2, 1, 1)
    np.testing.assert_allclose(theta, [1.5, -0.7, 0.1, 0.1], atol=0.01)
    fit = ArxFit(2, 1, 1, tuple(theta[:2]), tuple(theta[2:]), 0, 0)
    assert fit.dc_gain == pytest.approx(0.2 / 0.2, rel=0.05)


def test_lead_of_a_pure_delay():
    t = np.arange(5000) / 660.0
    u = np.sin(2 * np.pi * 0.7 * t) + 0.1 * np.sin(2 * np.pi * 9 * t)
    lag, reduction = lead_frames(u, np.roll(u, 7), t)
    assert lag == 7 and reduction > 0.95


def test_torque_motion_fit_recovers_a_linear_relation():
    rng = np.random.default_rng(0)
    tau = rng.standard_normal(2000)
    q = np.concatenate([[0.0], np.cumsum(0.3 * tau[:-1] + 0.01 + 0.05 * rng.standard_normal(1999))])
    fit = torque_motion([(q, tau)])
    assert fit.slope == pytest.approx(0.3, rel=0.03) and fit.intercept == pytest.approx(0.01, abs=0.005)
    assert fit.r2 > 0.9 and fit.residual_sd == pytest.approx(0.05, rel=0.1)


def test_bad_input_is_refused_or_flagged():
    short = run_trials(teleop(1.0, seed=0), [None])[0].clean
    with pytest.raises(IdentificationError, match="too short"):
        identify([resample_hold(short, 660.0)])
    still = resample_hold(run_trials(hold(5.0), [None])[0].clean, 660.0)
    result = identify([still])
    assert all("not identifiable" in e["status"] and "arx" not in e for e in result["joints"])
    with pytest.raises(IdentificationError, match="no sessions"):
        identify([])
    # any row rate is accepted (one time base: frames are every 5th row of the log itself)
    odd = identify([resample_hold(run_trials(teleop(12.0, seed=1), [None])[0].clean, 93.0)])
    assert odd["rate_hz"] == pytest.approx(93.0, rel=1e-3) and odd["torque_fit_rate_hz"] == pytest.approx(93.0 / 5, rel=1e-3)


def test_a_lead_that_worsens_the_aligned_residual_is_flagged():
    # The shipped (frictional) twin on tremor-free sweeps: the velocity cross-correlation locks
    # onto friction-delayed move onsets, and aligning by that "lead" makes the residual worse.
    from twin.commands import sweep

    params = TwinParams.default()
    rate = params.log_rate_hz
    out = {}
    for tremor in (0.0, 0.01):
        runs = run_trials([sweep(30.0, seed=100 + i, tremor_deg=tremor) for i in range(2)], [None] * 2, params=params)
        out[tremor] = identify([resample_hold(r.clean, rate) for r in runs], decimate=5)["joints"]  # the paper's x5
    smooth, shaky = out[0.0], out[0.01]
    for e in smooth + shaky:
        assert e["lead_ok"] == (e["lead_residual_reduction"] > 0)
        assert ("lead is not a servo lag" in e["status"]) == (not e["lead_ok"])
    assert all(e["lead_ok"] for e in shaky)


#: The keys of ``raven2-twin identify``'s JSON, in order (its readers: experiments.crosscheck's record,
#: calibration.targets.signatures_of, experiments.defaults_check).
RESULT_KEYS = ["rate_hz", "frames", "torque_fit_rate_hz", "sessions", "split", "joints"]
JOINT_KEYS = ["joint", "lead_frames", "lead_residual_reduction", "arx", "etfe", "whiteness_ok", "whiteness_p",
              "input_independence_ok", "input_independence_p", "torque_motion", "lead_ok", "status"]
ARX_KEYS = ["na", "nb", "delay", "r2_position", "r2_displacement", "dc_gain", "dc_gain_step", "rise90_frames", "a", "b"]
ETFE_KEYS = ["arx_mag_1hz", "arx_mag_10hz", "etfe_mag_1hz", "etfe_mag_10hz", "coherence_1hz", "coherence_10hz"]
TM_KEYS = ["slope", "intercept", "r2", "residual_sd", "displacement_sd"]


def test_the_typed_identification_is_the_json_record():
    from calibration.identify import Identification, JointIdentification, identification

    runs = run_trials([teleop(12.0, seed=1), hold(12.0)], [None, None])
    moving, still = (resample_hold(r.clean, 100.0) for r in runs)
    rec = identification([moving])
    assert isinstance(rec, Identification) and all(isinstance(j, JointIdentification) for j in rec.joints)
    sig = rec.signatures()
    assert sig[("dc_gain", 1)] == rec.joints[0].arx.dc_gain and sig[("lead_frames", 2)] == rec.joints[1].lead_frames
    assert sig[("torque_motion_r2", 3)] == rec.joints[2].torque_motion.r2
    model = rec.analytic_model()
    assert sorted(model.joints) == [0, 1, 2] and model.joints[0].a == rec.joints[0].arx.a
    out = rec.to_json()
    assert list(out) == RESULT_KEYS and [e["joint"] for e in out["joints"]] == [1, 2, 3]
    for e, j in zip(out["joints"], rec.joints):
        assert j.identified and list(e) == JOINT_KEYS
        assert list(e["arx"]) == ARX_KEYS and list(e["etfe"]) == ETFE_KEYS and list(e["torque_motion"]) == TM_KEYS
        assert e["arx"]["a"] == list(j.arx.a) and e["arx"]["dc_gain"] == j.arx.dc_gain
        assert e["lead_frames"] == j.lead_frames and e["status"] == j.status
    idle = identification([still])
    assert not any(j.identified for j in idle.joints)
    assert all(list(e) == ["joint", "status"] for e in idle.to_json()["joints"])
    with pytest.raises(dataclasses.FrozenInstanceError):
        rec.rate_hz = 1.0  # type: ignore[misc]
