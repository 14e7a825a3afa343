"""Master-command generators: ranges, speeds, spectra, determinism, bad input."""

import numpy as np
import pytest
from scipy import signal

from twin.commands import (
    RECORDED_HIGH,
    RECORDED_LOW,
    SPEED_HIGH,
    TELEOP_MOTION,
    Commands,
    from_time_series,
    hold,
    peak_command_acceleration,
    sweep,
    teleop,
    teleop_fold,
)
from twin.kinematics import HOME


@pytest.mark.parametrize("make", [sweep, teleop_fold, teleop])
def test_generators_stay_in_their_ranges_and_are_deterministic(make):
    """sweep and teleop-fold keep to the Peng et al. recorded ranges; teleop to its box, fitted to
    the real teleoperated run's workspace (wider: J1 2-60 deg, J2 47-116 deg, J3 0.30-0.44 m),
    up to its tremor (under 0.2 deg, 0.2 mm)."""
    c = make(60.0, seed=3)
    q = c.jpos_d[:, :3]
    if make is teleop:
        slack = np.array([0.2 * np.pi / 180, 0.2 * np.pi / 180, 2e-4])
        low, high = np.array(TELEOP_MOTION.box_low) - slack, np.array(TELEOP_MOTION.box_high) + slack
    else:
        low, high = RECORDED_LOW, RECORDED_HIGH
    assert np.all(q >= low - 1e-9) and np.all(q <= high + 1e-9)
    np.testing.assert_array_equal(c.jpos_d, make(60.0, seed=3).jpos_d)
    assert not np.array_equal(c.jpos_d, make(60.0, seed=4).jpos_d)


def test_sweep_moves_every_positioning_joint_at_recorded_speeds_with_pauses():
    c = sweep(120.0, seed=1, tremor_deg=0.0)
    v = np.abs(np.diff(c.jpos_d[:, :3], axis=0)) * 1000
    assert np.all(v.max(axis=0) <= SPEED_HIGH * 1.001)
    assert np.all(v.max(axis=0) > 0.3 * SPEED_HIGH)  # every joint moves
    still = np.all(v < 1e-9, axis=1).astype(int)
    starts = np.flatnonzero(np.diff(still) == 1)
    ends = np.flatnonzero(np.diff(still) == -1)
    pauses = [e - s for s, e in zip(starts, ends[ends > starts[0]])]
    assert len(pauses) >= 3 and min(pauses) >= 190  # pauses of 0.2-1 s between moves


def test_teleop_is_band_limited_with_tremor_and_pauses():
    c = teleop(60.0, seed=0, tremor_deg=0.1)
    x = c.jpos_d[:, 0]
    f, p = signal.welch(x - x.mean(), fs=1000, nperseg=8192)
    assert p[f < 3].sum() > 100 * p[(f > 8) & (f < 12)].sum()  # a few hertz carries the motion
    # the tremor is what the same seed adds on top of the motion: 8-12 Hz, of about the asked RMS
    # (less where it is gated off in pauses and folded at the range ends); the real run's own
    # 4-7 Hz to 8-12 Hz power ratio (tests/test_teleop.py) has no tremor peak, so none is asked here
    d = x - teleop(60.0, seed=0, tremor_deg=0.0).jpos_d[:, 0]
    f, p = signal.welch(d, fs=1000, nperseg=8192)
    assert p[(f > 8) & (f < 12)].sum() > 0.7 * p.sum()
    assert 0.4 < np.degrees(d.std()) / 0.1 < 1.0
    v = np.abs(np.diff(c.jpos_d[:, :3], axis=0)).sum(axis=1)
    still = np.mean(v < 0.05 * v.max())
    assert 0.2 < still < 0.8  # pauses: the real run moves about half of the time (twin.commands.TELEOP_PAUSE_S)


def test_hold_and_time_series_replay():
    c = hold(0.5)
    assert c.n == 500 and np.all(c.jpos_d == HOME)
    t = np.array([0.0, 0.01, 0.02])
    q = np.tile(HOME, (3, 1))
    q[:, 0] += [0, 0.01, 0.02]
    r = from_time_series(t, q, "test")
    assert r.n == 21 and np.isclose(r.jpos_d[10, 0], HOME[0] + 0.01)
    with pytest.raises(ValueError, match="sample 2"):
        from_time_series(np.array([0.0, 0.0, 0.1]), q, "bad")


def test_bad_commands_are_refused_with_the_tick_and_joint():
    q = np.tile(HOME, (10, 1))
    q[4, 1] = np.nan
    with pytest.raises(ValueError, match="tick 4 joint elbow"):
        Commands(q, "x")
    q[4, 1] = 3.0
    with pytest.raises(ValueError, match=r"elbow .* tick 4 .*limits"):
        Commands(q, "x")
    with pytest.raises(ValueError, match=r"\(n >= 2, 7\)"):
        Commands(np.zeros((10, 6)), "x")
    with pytest.raises(ValueError, match="positive number of seconds"):
        sweep(-1.0)



def test_teleop_is_smooth_at_the_range_edges_where_teleop_fold_kinks():
    """The fold reflects the path at the range edges with a kink; teleop's sub-movements end on
    targets inside its box, so its raw 1 ms command accelerations stay near the real run's smoothed
    ones (6.1e3 deg/s^2 on its usable spans; teleop-fold's raw peak 7.8e5, docs/motion.md)."""
    new = max(peak_command_acceleration(teleop(60.0, seed=s), smoothed=False) for s in range(3))
    old = max(peak_command_acceleration(teleop_fold(60.0, seed=s), smoothed=False) for s in range(3))
    assert new < 1.5e4 < 5e4 < old


def test_teleop_holds_still_in_its_pauses_and_keeps_the_tool_in_reach():
    c = teleop(60.0, seed=1, tremor_deg=0.0)
    step = np.abs(np.diff(c.jpos_d, axis=0)).max(axis=1)
    assert 0.25 < np.mean(step == 0.0) < 0.8  # every joint still, tool joints too (seeds vary: 0.44 median on 30 s)
    tool = np.degrees(c.jpos_d[:, 3:] - c.jpos_d[0, 3:])
    assert np.abs(tool).max() <= 15.0 + 1e-9  # targets within 3 SD of TOOL_WANDER (5 deg)
