"""The free consistency check (detectors.consistency) and the attacker who keeps the log consistent
(twin.injection C-consistent): clean windows at the encoder's resolution, a C edit of one encoder
count caught, the consistent edit not, and the consistent edit's identities exact."""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import numpy as np
import pytest

from detectors.consistency import JOINT_PER_COUNT, RESIDUALS, Consistency, residuals
from detectors.registry import spec
from detectors.windows import AUX_MPOS, WINDOW, WindowSet, concat, draw_onset, make_windows
from twin.commands import sweep, teleop
from twin.injection import LOG_ONLY, OBSERVATION_POINTS, POINTS, Injection
from twin.kinematics import tip_position
from twin.params import TICK, TwinParams
from twin.telemetry import Telemetry, resample_hold
from twin.transmission import EXTERNAL_LINEAR_RES, EXTERNAL_ROTARY_CPR, MOTOR_ENCODER_CPR, motors_to_joints
from twin.trial import run_trials

RATE = 100.0  #: rows/s of the logs here (the twin's own rate)


@functools.cache
def clean_1khz(kind: str, seed: int, sensor: str | None = None) -> Telemetry:
    """Clean 1 kHz telemetry of a 12 s session (``sensor``: twin.sensor's, None: the rig's default)."""
    gen = {"teleop": teleop, "sweep": sweep}[kind]
    params = replace(TwinParams.default(), sensor=sensor)
    return run_trials(gen(12.0, seed=seed), [None], params=params, threads=2)[0].clean


def log(tel: Telemetry) -> Telemetry:
    return resample_hold(tel, RATE, origin=0.0)


@functools.cache
def fitted() -> Consistency:
    train = concat([make_windows(log(clean_1khz(k, s)), f"{k}{s}") for k, s in (("teleop", 1), ("sweep", 2))])
    return Consistency().fit(train)


def injected_windows(tel: Telemetry, point: str, pattern: str, magnitude: float, joint: int = 0) -> WindowSet:
    """One window per non-overlapping start of the 1 kHz ``tel``, each with its own injection
    (onset in its middle third, edited at 1 kHz as the campaign does, then logged at RATE)."""
    clean = log(tel)
    n_frames = len(clean.time[::5])
    rng = np.random.default_rng(5)
    out = []
    for s in range(10, n_frames - WINDOW + 1, WINDOW):
        onset = draw_onset(s, rng, RATE)
        inj = Injection(point, pattern, joint, magnitude, onset, end=onset + 0.5 if pattern == "ramp" else None, seed=s)
        out.append(make_windows(log(inj.edit_log(tel)), "test", clean=clean, injection=inj, starts=np.array([s])))
    return concat(out)


def test_consistent_point_is_a_log_only_observation_point():
    assert "C-consistent" in POINTS and "C-consistent" in LOG_ONLY and "C-consistent" in OBSERVATION_POINTS
    assert Injection("C-consistent", "step", 0, 0.01, 1.0).log_only
    assert spec("consistency").fits_on == "clean" and not spec("consistency").applies_to("command")


def test_clean_windows_score_at_the_encoders_resolution():
    det = fitted()
    held_out = make_windows(log(clean_1khz("teleop", 3)), "t3")
    r = det.residuals(held_out) - det.norm_.mean  # with the fitted coupling, about the clean centre
    count = [i for i, n in enumerate(RESIDUALS) if not n.startswith("fk")]
    fk = [i for i, n in enumerate(RESIDUALS) if n.startswith("fk")]
    # the software's float32 and the stored windows' float32: clean residuals are their rounding, a
    # few hundredths of a count, about 0.1 on the insertion (its motor near 50,000 deg, where one
    # float32 step of the logged degrees is 0.04 counts)
    assert np.abs(r[:, :, count]).max() < 0.15 and np.abs(r[:, :, fk]).max() < 0.1  # counts, um
    assert np.abs(np.delete(r[:, :, count], [2, 9], axis=2)).max() < 0.05
    # against the twin's coupling alone the software's constants leave a line of up to a few counts
    assert np.abs(residuals(held_out)[:, :, :3]).max() > 0.5
    assert det.score(held_out).max() < 1.5  # 1 = the largest clean training residual
    # a window whose mpos is missing (a real log read without it) is an error, not a score
    bad = replace(held_out, aux=held_out.aux.copy())
    bad.aux[2, 4, AUX_MPOS.start] = np.nan
    with pytest.raises(ValueError, match=r"window 2 .*mpos"):
        det.score(bad)


def test_a_c_step_of_one_encoder_count_is_caught_and_half_a_count_of_consistent_edit_is_nothing():
    det = fitted()
    tel = clean_1khz("teleop", 3)
    clean_max = det.score(make_windows(log(tel), "t3")).max()
    one_count = injected_windows(tel, "C", "step", float(JOINT_PER_COUNT[0]))
    assert np.all(one_count.label == 1)
    s = det.score(one_count)
    assert s.min() > 5 * clean_max  # every window, by a wide margin
    # the same count on the elbow, and a ramp to one count on the shoulder
    assert det.score(injected_windows(tel, "C", "step", float(JOINT_PER_COUNT[1]), joint=1)).min() > 5 * clean_max
    assert det.score(injected_windows(tel, "C", "ramp", float(JOINT_PER_COUNT[0]))).min() > 3 * clean_max
    # the consistent attacker cannot write less than its encoder's resolution: 0.4 count is rounded away
    tiny = injected_windows(tel, "C-consistent", "step", 0.4 * float(JOINT_PER_COUNT[0]))
    assert np.all(tiny.deviation == 0)


@pytest.mark.parametrize("pattern", ["step", "ramp", "noise"])
def test_the_consistent_attacker_is_not_caught(pattern):
    det = fitted()
    tel = clean_1khz("teleop", 3)
    clean_max = det.score(make_windows(log(tel), "t3")).max()
    mag = math.radians(0.5)  # 0.5 deg: about 760 counts of the shoulder motor
    plain = injected_windows(tel, "C", pattern, mag)
    consistent = injected_windows(tel, "C-consistent", pattern, mag)
    # the reported joint moved as much as plain C's (within one count), yet the check sees nothing
    np.testing.assert_allclose(consistent.deviation, plain.deviation, atol=JOINT_PER_COUNT[0])
    assert np.all(consistent.deviation > 0.5 * mag) if pattern != "ramp" else np.all(consistent.deviation > 0)
    assert det.score(plain).min() > 100 * clean_max
    assert det.score(consistent).max() <= 1.2 * max(clean_max, 1.0)


def test_the_consistent_attacker_writes_the_softwares_coupling():
    """At 2.5 deg (about 3,800 shoulder counts) the twin's coupling constants, 2.7e-5 off the
    software's, would leave 0.1 counts: twice the check's scale. The attacker writes jpos with the
    software's constants (twin.sensor.log_coupling), so the check sees its clean rounding only."""
    det = fitted()
    tel = clean_1khz("teleop", 3)
    clean_max = det.score(make_windows(log(tel), "t3")).max()
    big = injected_windows(tel, "C-consistent", "step", math.radians(2.5))
    assert np.all(big.deviation > math.radians(2.0))
    assert det.score(big).max() <= 1.2 * max(clean_max, 1.0)


def test_the_consistent_edit_keeps_every_identity_of_the_log():
    """Exactly on the twin's exact sensor (where jpos is the twin's coupling of mpos in float64);
    on the software's float32 sensor the fitted check sees no more than its clean rounding."""
    det = fitted()
    soft = clean_1khz("sweep", 2)
    for pattern in ("step", "ramp", "noise"):
        inj = Injection("C-consistent", pattern, 0, math.radians(0.3), 4.0, end=5.0 if pattern == "ramp" else None, seed=3)
        edited = make_windows(log(inj.edit_log(soft)), "s2")
        assert det.score(edited).max() <= 1.2 * max(det.score(make_windows(log(soft), "s2")).max(), 1.0)
    tel = clean_1khz("sweep", 2, "exact")
    for pattern in ("step", "ramp", "noise"):
        inj = Injection("C-consistent", pattern, 0, math.radians(0.3), 4.0, end=5.0 if pattern == "ramp" else None, seed=3)
        a = inj.edit_log(tel)
        counts = a.mpos * MOTOR_ENCODER_CPR / (2 * np.pi)
        assert np.abs(counts - np.round(counts)).max() < 1e-6  # whole encoder counts
        np.testing.assert_allclose(a.jpos, motors_to_joints(a.mpos), atol=1e-12)
        np.testing.assert_allclose(a.tip, tip_position(a.jpos), atol=1e-12)
        np.testing.assert_allclose(a.mvel[1:], np.diff(a.mpos, axis=0) / TICK, atol=1e-6)  # 1 kHz: mvel is the difference
        np.testing.assert_allclose(a.jvel, motors_to_joints(a.mvel), atol=1e-9)
        rot = a.enc[:, :2] * EXTERNAL_ROTARY_CPR / (2 * np.pi)
        assert np.abs(rot - np.round(rot)).max() < 1e-6 and np.abs(a.enc[:, 2] / EXTERNAL_LINEAR_RES % 1 - 0.5).min() > 0.49
        # the joint moved by the pattern to within a count; before the onset nothing changed
        before = tel.time < 4.0
        for f in ("jpos", "mpos", "tip", "enc", "mvel", "jvel"):
            np.testing.assert_array_equal(getattr(a, f)[before], getattr(tel, f)[before])
        for f in ("jpos_d", "mpos_d", "tau", "dac", "time"):
            np.testing.assert_array_equal(getattr(a, f), getattr(tel, f))
        dq = a.jpos[:, 0] - tel.jpos[:, 0]
        assert np.abs(dq - inj.profile(tel.time)).max() <= JOINT_PER_COUNT[0]
    # on a log at its row rate (rows 10 ms apart) a ramp's velocities carry its slope through the coupling
    rows = log(tel)
    inj = Injection("C-consistent", "ramp", 0, math.radians(0.3), 4.0, end=5.0)
    a = inj.edit_log(rows)
    mid = (rows.time > 4.1) & (rows.time < 4.9)
    slope = math.radians(0.3) / 1.0
    dv = a.jvel[mid, 0] - rows.jvel[mid, 0]
    assert np.abs(dv - slope).max() < JOINT_PER_COUNT[0] / TICK  # whole counts per tick


def test_save_and_load_give_the_same_scores(tmp_path):
    det = fitted()
    w = injected_windows(clean_1khz("teleop", 3), "C", "step", math.radians(0.01))
    again = Consistency.load(det.save(tmp_path / "c.json"))
    np.testing.assert_array_equal(again.score(w), det.score(w))
    with pytest.raises(ValueError, match="floors must be > 0"):
        Consistency(floor_counts=0.0)
