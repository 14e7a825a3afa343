"""Autonomous mode (twin.autonomous): the task-level controller on the reported pose, its
continued runs, the campaign's autonomous sessions and the simulate command."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from experiments.campaign import CampaignConfig
from experiments.campaign.sessions import simulate_session, twin_sessions
from twin.autonomous import correction_ticks, default_engine, positioning_tip, run_continued, shifted, step_response
from twin.commands import hold, sweep, teleop_fold, uiuc_teleop
from twin.injection import Injection
from twin.kinematics import tip_mm_per_unit, tip_position
from twin.model import Twin
from twin.params import TwinParams
from twin.trial import telemetry_from_run

PARAMS = TwinParams.default()
RATE = PARAMS.log_rate_hz


@pytest.fixture(scope="module")
def twin() -> Twin:
    return Twin("500g", PARAMS, servo_in_engine=True)


def test_c_step_moves_the_arm_only_in_autonomous_mode(twin):
    path = hold(3.0)
    inj = Injection("C", "step", 0, np.radians(1.0), onset=1.0)
    auto = run_continued(twin, "autonomous", [(path, None), (path, inj)], RATE)
    tele = run_continued(twin, "teleoperation", [(path, None), (path, inj)], RATE)
    t = auto[0].raw.time
    d_auto = np.degrees(auto[1].raw.q_link[:, 0] - auto[0].raw.q_link[:, 0])
    d_tele = np.degrees(tele[1].raw.q_link[:, 0] - tele[0].raw.q_link[:, 0])
    assert np.all(d_tele == 0.0)  # C edits the log only: the surgeon does not see it
    assert np.all(np.abs(d_auto[t < 1.0]) < 1e-9)
    # the controller drives the reported pose back onto the path: the true joint moves by -1 deg
    assert np.mean(d_auto[t > 2.5]) == pytest.approx(-1.0, abs=0.03)
    phys = np.linalg.norm(tip_position(auto[1].raw.q_link) - tip_position(auto[0].raw.q_link), axis=1) * 1e3
    # what 1 deg of J1 means at the tip at this pose (Jacobian)
    assert phys[t > 2.5].mean() == pytest.approx(tip_mm_per_unit(path.jpos_d[0])[0] * np.radians(1.0), rel=0.05)
    # the reported pose of the attacked run is back on the clean one once the loop has settled
    rep = telemetry_from_run(auto[1].raw, inj).jpos[:, 0] - telemetry_from_run(auto[0].raw).jpos[:, 0]
    assert np.degrees(np.abs(rep[t > 2.5])).max() < 0.05


def test_clean_tracking_and_settling_are_measured():
    r = step_response(duration=4.0)
    assert r["c_step_settling_s"] < 1.0
    assert r["c_step_final_deviation_deg"] == pytest.approx(-1.0, abs=0.03)
    assert r["teleoperation_c_step_physical_peak_mm"] == 0.0 and r["autonomous_c_step_physical_peak_mm"] > 2.0
    # the controller tracks the real path about as the servo alone does (it cannot see cable stretch)
    assert r["autonomous_reported_rms_mm"] < 1.5 * r["teleoperation_reported_rms_mm"] + 0.1
    assert r["autonomous_true_peak_mm"] < 10.0


def test_tracking_stays_bounded_on_fast_synthetic_motion(twin):
    # the synthetic teleop starts with moves the servo cannot follow; the anti-windup keeps the loop stable
    path = teleop_fold(6.0, seed=3)  # the motion this bound was set on (the old generator)
    r = run_continued(twin, "autonomous", [(path, None)], RATE)[0]
    err = np.linalg.norm(positioning_tip(telemetry_from_run(r.raw).jpos, path.jpos_d) - tip_position(path.jpos_d), axis=1)
    assert np.sqrt(np.mean(err[2000:] ** 2)) * 1e3 < 3.0
    assert np.degrees(np.abs(r.correction[:, :2])).max() < 5.0


def test_a_continued_run_is_the_single_run(twin):
    path = uiuc_teleop(2.0, 20.0)
    inj = Injection("C", "ramp", 0, np.radians(0.5), onset=0.6, end=1.4)
    cut = 999  # one tick before a correction instant (where the campaign's pieces start)
    whole = run_continued(twin, "autonomous", [(path, inj)], RATE, snapshots=[cut])[0]
    tail = type(path)(path.jpos_d[cut:], "tail")
    later = shifted(inj, cut / 1000)  # the ramp half-way, on the continued run's clock
    cont = run_continued(twin, "autonomous", [(tail, later)], RATE, start=[whole.snapshots[cut]], tick0=cut)[0]
    np.testing.assert_array_equal(cont.correction[0], whole.correction[cut])
    dj = np.degrees(np.abs(cont.raw.q_link[:, :3] - whole.raw.q_link[cut:, :3]))
    assert dj.max() < 0.005


def test_bad_input_is_refused(twin):
    path = hold(1.0)
    with pytest.raises(ValueError, match="mode"):
        run_continued(twin, "remote", [(path, None)], RATE)
    with pytest.raises(ValueError, match="noise"):
        run_continued(twin, "autonomous", [(path, Injection("C", "noise", 0, 0.01, 0.5))], RATE)
    with pytest.raises(ValueError, match="snapshot"):
        run_continued(twin, "autonomous", [(path, None)], RATE, snapshots=[5000])
    with pytest.raises(ValueError, match="rows/s"):
        correction_ticks(0.0)
    with pytest.raises(ValueError, match="noise"):
        replace(CampaignConfig.quick(), mode="autonomous")
    with pytest.raises(ValueError, match="mode"):
        replace(CampaignConfig.quick(), mode="remote")


def test_autonomous_campaign_session_simulates_c():
    cfg = CampaignConfig(name="auto-tiny", mode="autonomous", train_seeds=(1,), validation_seeds=(), test_seeds=(4,),
                         generators=("teleop",), loads=("500g",), duration_s=4.0, magnitude_min_deg=0.3,
                         magnitude_max_deg=1.0, n_magnitudes=2, points=("A", "C"), patterns=("step",),
                         joints=(("step", 0),), positives_per_session=1, calibration_hours=0, measurement_hours=0)
    spec = next(s for s in twin_sessions(cfg) if s.split == "test")
    data = simulate_session(cfg, spec, PARAMS, threads=2)
    tele = simulate_session(replace(cfg, mode="teleoperation"), spec, PARAMS, threads=2)
    is_c = data.injected.point == "C"
    assert is_c.any() and (~is_c).any()
    assert np.all(tele.physical_mm[tele.injected.point == "C"] == 0.0)
    assert np.all(data.physical_mm[is_c] > 0.1)  # the controller read the edit and moved the arm
    # the clean windows differ between the modes (the controller adds its corrections), the layout does not
    assert data.clean.x.shape == tele.clean.x.shape and not np.array_equal(data.clean.x, tele.clean.x)


def test_simulate_command_writes_an_autonomous_log(tmp_path):
    out = tmp_path / "auto.csv"
    res = subprocess.run([sys.executable, "-m", "experiments.cli", "simulate", "--mode", "autonomous", "--duration", "2",
                          "--offset", "20", "--inject", "C", "--magnitude-deg", "0.5", "--onset", "1", "--out", str(out)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "mm (true)" in res.stdout and " 0 mm (true)" not in res.stdout
    assert len(out.read_text().splitlines()[0].split(",")) == 252
    bad = subprocess.run([sys.executable, "-m", "experiments.cli", "simulate", "--mode", "autonomous", "--duration", "2",
                          "--offset", "20", "--inject", "C", "--pattern", "noise", "--magnitude-deg", "0.5",
                          "--out", str(tmp_path / "x.csv")], capture_output=True, text=True)
    assert bad.returncode == 2 and "noise" in bad.stderr


def test_floors_mode_option_gives_the_autonomous_campaign(tmp_path):
    import argparse

    from experiments.cli import floors as floors_cmd

    parser = argparse.ArgumentParser()
    floors_cmd.add_parser(parser.add_subparsers())
    args = parser.parse_args(["floors", "--quick", "--mode", "autonomous", "--json", str(tmp_path / "r.json"),
                              "--out", str(tmp_path)])
    cfg, _, _ = floors_cmd.campaign_inputs(args)
    assert cfg.mode == "autonomous" and "noise" not in cfg.patterns and cfg.name == "quick-autonomous"
    args = parser.parse_args(["floors", "--quick", "--json", str(tmp_path / "r.json"), "--out", str(tmp_path)])
    cfg, _, _ = floors_cmd.campaign_inputs(args)
    assert cfg == CampaignConfig.quick()  # the default mode is the unchanged preset


# ---- the C engine (issue 21 item 4: the loop of periods in the callback) against the Python one ----

def _tip_mm(raw) -> np.ndarray:
    return tip_position(raw.q_link) * 1e3


def test_c_engine_follows_the_python_engine(twin):
    path = sweep(3.0, seed=3)
    injs = [None, Injection("A", "step", 0, np.radians(1.0), 1.0), Injection("B", "step", 1, 0.5, 1.2),
            Injection("C", "ramp", 1, np.radians(1.0), 0.8, end=2.0), Injection("C-consistent", "step", 0, np.radians(1.0), 1.0)]
    jobs = [(path, i) for i in injs]
    py = run_continued(twin, "autonomous", jobs, RATE, engine="python")
    c = run_continued(twin, "autonomous", jobs, RATE, engine="c")
    for inj, a, b in zip(injs, py, c):
        # the same law in another discretisation: apart by encoder counts, not by the attack
        assert np.abs(_tip_mm(a.raw) - _tip_mm(b.raw)).max() < 0.05, inj
        assert np.abs(a.correction - b.correction).max() < 1e-4, inj
        dev_py = np.linalg.norm(_tip_mm(a.raw) - _tip_mm(py[0].raw), axis=1).max()
        dev_c = np.linalg.norm(_tip_mm(b.raw) - _tip_mm(c[0].raw), axis=1).max()
        assert dev_c == pytest.approx(dev_py, rel=0.02, abs=0.02), inj
        assert (a.raw.estop_s is None) == (b.raw.estop_s is None), inj
        # the record: what the callback wrote is what the DAC applied one tick later (the rig's latency)
        if inj is None or inj.point != "B":
            np.testing.assert_array_equal(b.raw.dac[1:], b.raw.dac_cmd[:-1])
    assert np.linalg.norm(_tip_mm(c[3].raw) - _tip_mm(c[0].raw), axis=1).max() > 1.0  # C moved the arm


def test_c_engine_kicks_the_d_term_at_a_c_loop_step_as_the_replay_engines_do(twin):
    # a C-loop step on a correction period's first tick: the controller's velocity estimate jumps
    # there (twin.replay.run_reference and run_batched trip the e-stop on that tick); the Python
    # engine, a call per period, restarted each call's offset rate at zero and missed it, until each
    # continued call took the offset of the tick before it (twin.replay._Plan.loop_previous)
    path = sweep(2.0, seed=3)
    inj = Injection("C-loop", "step", 0, np.radians(1.0), 1.0)
    c = run_continued(twin, "autonomous", [(path, inj)], RATE, engine="c")[0].raw
    tele = run_continued(twin, "teleoperation", [(path, inj)], RATE)[0].raw
    py = run_continued(twin, "autonomous", [(path, inj)], RATE, engine="python")[0].raw
    assert tele.estop_s == pytest.approx(1.0) and c.estop_s == pytest.approx(1.0) and py.estop_s == pytest.approx(1.0)
    k = int(np.searchsorted(c.time, 1.0))
    assert c.tau_law[k, 0] == pytest.approx(tele.tau_law[k, 0], rel=0.01)


def test_c_engine_trials_are_their_own_bits(twin):
    paths = [sweep(1.5, seed=i) for i in range(3)]
    inj = Injection("C", "step", 0, np.radians(1.0), 0.7)
    jobs = [(paths[0], None), (paths[1], inj), (paths[2], None)]
    ref = run_continued(twin, "autonomous", jobs, RATE, threads=1, tick0=[0, 7, 0])
    other = run_continued(twin, "autonomous", jobs, RATE, threads=3, tick0=[0, 7, 0])
    alone = run_continued(twin, "autonomous", [jobs[1]], RATE, threads=1, tick0=7)
    for a, b in zip(ref + [ref[1]], other + alone):
        for field in ("q_link", "q_rotor", "jpos_d", "dac", "tau_law", "mpos_sw"):
            np.testing.assert_array_equal(getattr(a.raw, field), getattr(b.raw, field))
        np.testing.assert_array_equal(a.correction, b.correction)


def test_c_engine_continues_from_a_snapshot_bit_for_bit(twin):
    path = sweep(2.5, seed=5)
    inj = Injection("C", "ramp", 0, np.radians(0.5), 0.6, end=1.8)
    cut = 1000
    whole = run_continued(twin, "autonomous", [(path, inj)], RATE, snapshots=[cut])[0]
    tail = type(path)(path.jpos_d[cut:], "tail")
    cont = run_continued(twin, "autonomous", [(tail, shifted(inj, cut / 1000))], RATE, start=[whole.snapshots[cut]],
                         tick0=cut)[0]
    for field in ("q_link", "q_rotor", "jpos_d", "dac"):
        np.testing.assert_array_equal(getattr(cont.raw, field), getattr(whole.raw, field)[cut:])
    np.testing.assert_array_equal(cont.correction, whole.correction[cut:])
    np.testing.assert_array_equal(cont.state.physics, whole.state.physics)


def test_c_engine_continues_a_c_loop_ramp_with_its_rate(twin):
    # the snapshot's continuation carries the ramp on (a sequential stream's next segment): its first
    # tick's offset rate is the ramp's, as in the run that kept the snapshot (it was zero there, a
    # 0.02 Nm step of the D term on J1); the shifted clock's last bits aside, the same run
    path = sweep(2.5, seed=5)
    inj = Injection("C-loop", "ramp", 0, 0.2, 0.6, end=1.8)
    cut = 1000
    whole = run_continued(twin, "autonomous", [(path, inj)], RATE, snapshots=[cut])[0]
    tail = type(path)(path.jpos_d[cut:], "tail")
    cont = run_continued(twin, "autonomous", [(tail, shifted(inj, cut / 1000))], RATE, start=[whole.snapshots[cut]],
                         tick0=cut)[0]
    np.testing.assert_allclose(cont.raw.tau_law[0], whole.raw.tau_law[cut], rtol=0, atol=1e-9)
    for field in ("q_link", "q_rotor", "dac"):
        np.testing.assert_array_equal(getattr(cont.raw, field), getattr(whole.raw, field)[cut:])


def test_c_engine_refuses_what_it_does_not_drive():
    legacy = Twin("500g", replace(PARAMS, rig="legacy"), servo_in_engine=True)
    with pytest.raises(ValueError, match="python"):
        run_continued(legacy, "autonomous", [(hold(0.5), None)], RATE, engine="c")
    # by default the legacy rig's PID plugin runs on the Python engine
    assert default_engine(legacy) == "python" and default_engine(Twin("500g", PARAMS, servo_in_engine=True)) == "c"
    assert len(run_continued(legacy, "autonomous", [(hold(0.2), None)], RATE)[0].raw.time) == 200
    with pytest.raises(ValueError, match="engine"):
        run_continued(legacy, "autonomous", [(hold(0.2), None)], RATE, engine="fortran")


def test_c_engine_runs_the_filtered_rig_in_one_call():
    # the Python engine cannot continue a run on the state-filtered build (uiuc-2015) from one
    # period to the next; the C engine steps the whole trial in one call, the filter in its activations
    uiuc = Twin("500g", replace(PARAMS, rig="uiuc-2015"), servo_in_engine=True)
    path = sweep(2.5, seed=2)
    inj = Injection("C", "step", 0, np.radians(1.0), 1.0)
    clean, att = run_continued(uiuc, "autonomous", [(path, None), (path, inj)], RATE)
    assert np.degrees(np.mean(att.raw.q_link[-300:, 0] - clean.raw.q_link[-300:, 0])) == pytest.approx(-1.0, abs=0.05)
    with pytest.raises(ValueError, match="filtered rig"):
        run_continued(uiuc, "autonomous", [(path, None)], RATE, engine="python")
