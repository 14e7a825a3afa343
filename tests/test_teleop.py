"""Real surgeon motion as master commands: the inverse kinematics, the teleop_range.csv reader
and the replay (twin.kinematics.positioning_ik, twin.realdata.read_teleop, twin.commands.uiuc_teleop)."""

from __future__ import annotations

import numpy as np
import pytest

from twin.commands import (
    MAX_TICK_STEP,
    TELEOP_SPEED_RMS,
    TREMOR_DEG,
    generated_motion_statistics,
    measured_teleop_statistics,
    real_motion_statistics,
    teleop,
    teleop_fold,
    teleop_statistics,
    teleop_usable,
    uiuc_teleop,
)
from twin.kinematics import (
    HOME,
    IK_TOLERANCE_M,
    LOWER,
    SHAFT_OFFSET,
    UPPER,
    IKError,
    frames,
    positioning_ik,
    software_ik,
    solve_positioning,
    tip_position,
    wrist_ik,
)
from twin.realdata import read_teleop


def _random_poses(n: int, seed: int, tool: np.ndarray = HOME[3:]) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = np.tile(np.concatenate([HOME[:3], tool]), (n, 1))
    q[:, :3] = rng.uniform(LOWER[:3], UPPER[:3], (n, 3))
    return q[q[:, 2] < -SHAFT_OFFSET - 0.005]  # the tip beyond the RCM, the branch the IK returns


def test_ik_round_trip_inside_the_limits() -> None:
    q = _random_poses(3000, 0)
    p = tip_position(q)
    qi = positioning_ik(p)
    assert np.linalg.norm(tip_position(qi) - p, axis=1).max() <= IK_TOLERANCE_M
    assert np.abs(qi - q).max() < 1e-9  # and it is the pose that made the point


def test_ik_round_trip_with_a_bent_wrist() -> None:
    tool = np.array([0.4, -0.6, 0.3, 0.2])
    q = _random_poses(2000, 1, tool)
    q = q[q[:, 2] < 0.44]
    p = tip_position(q)
    qi = positioning_ik(p, tool)
    assert np.linalg.norm(tip_position(qi) - p, axis=1).max() <= IK_TOLERANCE_M
    assert np.abs(qi - q).max() < 1e-8


def test_wrist_ik_inverts_the_wrist_point() -> None:
    q = _random_poses(500, 2)
    assert np.abs(wrist_ik(frames(q)[:, 4, :3, 3]) - q[:, :3]).max() < 1e-12


def test_ik_errors_name_the_point() -> None:
    with pytest.raises(IKError, match="too close to the RCM") as e:
        positioning_ik(np.array([[-0.05, 0.0, 0.0], [1e-4, 0.0, 0.0]]))
    assert e.value.index == 1
    far = tip_position(np.array([[np.radians(30), np.radians(90), 0.1, 0, 0, 0, 0]]))  # 0.1 m < 0.23 m insertion
    with pytest.raises(IKError, match=r"insertion J3 .* outside its software limits"):
        positioning_ik(far)
    with pytest.raises(IKError, match="not finite"):
        positioning_ik(np.array([[np.nan, 0.0, 0.0]]))


def test_software_ik_takes_the_branch_nearest_the_current_joints_saturates_and_holds() -> None:
    """As the software's r2_inv_kin: the valid branch nearest the joints of the tick before,
    saturated at the limits, the set point held where the IK fails."""
    q = np.tile(HOME, (50, 1))
    q[:, 0] += np.radians(np.linspace(0, 10, 50))  # a smooth path inside the limits
    path = tip_position(q)
    out, held, sat = software_ik(path, q[0])
    assert np.abs(out - q).max() < 1e-8 and not held.any() and not sat.any()
    mirrored, err = solve_positioning(path[:1], elbow=-1)  # the same tip on the mirrored elbow
    assert err[0] <= IK_TOLERANCE_M and mirrored[0, 1] < 0
    out, held, sat = software_ik(path, mirrored[0])  # nearest that branch: J2 saturates at 45 deg,
    assert out[0, 1] == LOWER[1] and sat[0]  # and from the saturated joints the inside branch is nearer
    assert np.abs(out[1:] - q[1:]).max() < 1e-8 and not sat[1:].any()
    shallow = np.tile(HOME, (4, 1))
    shallow[:, 2] = [0.236, 0.233, 0.228, 0.0]  # towards and past the 0.23 m insertion limit, then far past
    t = tip_position(shallow)
    tips = np.vstack([t[:2], [[1e-4, 0.0, 0.0]], t[2:]])  # the RCM between: the IK fails
    out, held, sat = software_ik(tips, shallow[0])
    assert held.tolist() == [False, False, True, False, True] and np.array_equal(out[2], out[1])
    assert sat.tolist() == [False, False, False, True, False] and out[3, 2] == LOWER[2]
    assert np.array_equal(out[4], out[3])  # 0.23 m away in one tick: no branch near enough, the set point holds


def test_pos_frame_is_frame0_on_the_real_run() -> None:
    """The run's gold tip positions are reachable in frame 0 inside the limits for most of the
    run (identity frame relation); the ITP code's base frame (0.30 m off the RCM) reaches none."""
    rec = read_teleop()
    _, usable, _ = teleop_usable()
    assert usable.mean() > 0.95
    raw = positioning_ik(rec.gold[usable][::20], check_limits=False)
    inside = ((raw[:, :3] >= LOWER[:3] - 1e-9) & (raw[:, :3] <= UPPER[:3] + 1e-9)).all(axis=1)
    assert inside.mean() > 0.85
    rot = np.array([[0, 0, 1], [0, -1, 0], [1, 0, 0]])
    other = rec.gold @ rot.T + np.array([0.007, 0.061, -0.30071])
    reach = -SHAFT_OFFSET - LOWER[2] + 0.013
    assert np.linalg.norm(other, axis=1).min() > reach


def test_reader_time_base_and_bad_rows(tmp_path) -> None:
    rec = read_teleop()
    assert len(rec.time) == 60940 and rec.time[1] == pytest.approx(1e-3)
    assert rec.max_stamp_lag < 0.05  # the bursts stay within 50 ms of the reconstructed ticks
    lines = (rec.path.read_text().splitlines())[:50]
    bad = tmp_path / "t.csv"
    rows = list(lines)
    rows[10] = rows[10].replace(",", ",nan,", 1).rsplit(",", 1)[0]
    bad.write_text("\n".join(rows) + "\n")
    with pytest.raises(ValueError, match=r"row 11, column 2 \(left_x_um\): non-finite"):
        read_teleop(bad)
    rows = list(lines)
    rows[20] = rows[20] + ",1"
    bad.write_text("\n".join(rows) + "\n")
    with pytest.raises(ValueError, match="row 21: 16 cells"):
        read_teleop(bad)
    rows = list(lines)
    rows[30] = rows[29]
    bad.write_text("\n".join(rows) + "\n")
    with pytest.raises(ValueError, match=r"row 31, column 1 .* does not increase"):
        read_teleop(bad)


def test_uiuc_teleop_replay() -> None:
    cmd = uiuc_teleop(20.0, offset=5.0)
    assert cmd.n == 20000 and "uiuc-teleop" in cmd.source
    steps = np.abs(np.diff(cmd.jpos_d[:, :3], axis=0))
    assert (steps <= MAX_TICK_STEP).all()
    assert (cmd.jpos_d[:, 3:] == HOME[3:]).all()
    # where no limit saturates, the commands put the tip exactly on the recorded one
    rec = read_teleop()
    inside = ((cmd.jpos_d > LOWER + 1e-9) & (cmd.jpos_d < UPPER - 1e-9))[:, :3].all(axis=1)
    err = np.linalg.norm(tip_position(cmd.jpos_d) - rec.gold[5000:25000], axis=1)
    assert inside.mean() > 0.8 and err[inside].max() <= IK_TOLERANCE_M
    with pytest.raises(ValueError, match=r"rows .* cannot be replayed.*usable spans"):
        uiuc_teleop(5.0, offset=46.0)
    with pytest.raises(ValueError, match="past the end"):
        uiuc_teleop(10.0, offset=55.0)


def test_teleop_fold_has_the_joint_space_statistics_it_was_fitted_to() -> None:
    """The old generator (teleop_fold) was fitted to the real run's joint-space speed RMS
    (TELEOP_SPEED_RMS, measured on the usable spans of the IK before software_ik: those spans
    included 50.37-50.50 s, right after the RCM, where J2's set point swings at hundreds of deg/s,
    so its J2 RMS was 28.0 deg/s, 22.5 now); teleop is fitted to the tip-space motion statistics
    instead (test_teleop_matches_the_real_runs_check_half)."""
    real = measured_teleop_statistics()  # pooled over the run's usable spans
    synth = teleop_statistics(teleop_fold(60.0, seed=0))
    assert np.allclose(synth["speed_rms"], TELEOP_SPEED_RMS, rtol=0.1)
    assert np.allclose(synth["moving_fraction"], real["moving_fraction"], rtol=0.15)


@pytest.mark.xfail(strict=True, reason="TREMOR_DEG (0.068 deg) was measured on the usable spans of the IK before "
                   "software_ik, which included 50.37-50.50 s after the RCM; on today's spans the 8-12 Hz RMS is 0.061 / "
                   "0.034 deg (J1 / J2), mean 0.048. TREMOR_DEG feeds the calibration sweeps (calibration/fit.py), so "
                   "changing it is left to the lead (docs/motion.md, What remains)")
def test_the_tremor_constant_is_the_measured_one() -> None:
    real = measured_teleop_statistics()
    assert abs(np.mean(real["tremor_rms"][:2]) - TREMOR_DEG) < 0.01  # to the rounding it states


@pytest.mark.parametrize("make", [teleop, teleop_fold])
def test_synthetic_teleop_spectrum_is_the_real_runs(make) -> None:
    """The real run has no tremor peak above its motion's 4-7 Hz band (8-12 Hz over 4-7 Hz mean
    power about 0.1, J1): each synthetic teleop's ratio is within a factor of 2 of it."""
    from scipy import signal

    def ratio(x: np.ndarray) -> float:
        f, p = signal.welch(x - x.mean(), fs=1000, nperseg=8192)
        return float(p[(f > 8) & (f < 12)].mean() / p[(f > 4) & (f < 7)].mean())

    real = ratio(uiuc_teleop(45.0).jpos_d[:, 0])
    synth = ratio(make(60.0, seed=0).jpos_d[:, 0])
    assert 0.5 < synth / real < 2.0


#: The statistics on which teleop is within +-25 % of the real run's check half, the half it was
#: not fitted on (results/motion_stats.json; docs/motion.md gives the others and why they are not).
MATCHED = ("still_fraction", "speed_p50", "speed_p95", "acc_p50", "acc_p95", "acc_p99", "jerk_p50", "power_0_1hz",
           "power_1_3hz", "tip_sd_x_mm")


def test_teleop_matches_the_real_runs_check_half() -> None:
    real = real_motion_statistics("interleaved")
    gen = generated_motion_statistics(teleop, range(12), real["fit"]["seconds"] + 0.2)["median"]
    fold = generated_motion_statistics(teleop_fold, range(12), real["fit"]["seconds"] + 0.2)["median"]
    for key in MATCHED:
        assert abs(gen[key] / real["check"][key] - 1) <= 0.25, (key, gen[key], real["check"][key])
        assert abs(gen[key] / real["fit"][key] - 1) <= 0.6, (key, gen[key], real["fit"][key])
    # the old generator's spectrum sits in 1-3 Hz, the real run's and the new one's below 1 Hz
    assert fold["power_1_3hz"] > 0.35 > 0.2 > gen["power_1_3hz"] and gen["power_0_1hz"] > 0.75
