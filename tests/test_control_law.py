"""The control-law check (detectors.control_law) and the attacker who keeps the logged torque the
controller's (twin.injection B-consistent): the law identified from clean twin logs is the servo's,
a torque injection under execution logging is caught at a few DAC counts, the same injection under
controller logging and the B-consistent attacker are not, and a planted one-row torque edit in a
clean log fails the check. Also the velocities the law reads: every logged row's mvel is the
controller's difference, also at a continued run's first tick and in the hours' sampled rows."""

from __future__ import annotations

import functools
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from detectors.control_law import ControlLaw
from detectors.windows import AUX_MVEL, WINDOW, WindowSet, concat, draw_onset, make_windows, torque_channel
from twin.commands import Commands, sweep, teleop
from twin.injection import CONTROLLER_LOGGED_POINTS, POINTS, TORQUE_POINTS, Injection, nominal_magnitude
from twin.model import Twin
from twin.params import TICK, TwinParams
from twin.replay import run_batched
from twin.telemetry import Telemetry, resample_hold
from twin.transmission import GEARBOX, NM_PER_COUNT, TRANSMISSION, quantise_motor
from twin.trial import logged_torque, run_trials, sampled_velocities, telemetry_from_run

RATE = 100.0  #: rows/s of the logs here (the twin's own rate)
GAINS = TwinParams.default().gains


def log(tel: Telemetry) -> Telemetry:
    return resample_hold(tel, RATE, origin=0.0)


@functools.cache
def clean_1khz(kind: str, seed: int) -> Telemetry:
    gen = {"teleop": teleop, "sweep": sweep}[kind]
    return run_trials(gen(12.0, seed=seed), [None], threads=2)[0].clean


@functools.cache
def fitted() -> ControlLaw:
    train = concat([make_windows(log(clean_1khz(k, s)), f"{k}{s}") for k, s in (("teleop", 1), ("sweep", 2))])
    return ControlLaw().fit(train)


@functools.cache
def b_trials(point: str, deg: float, torque_logging: str) -> tuple[WindowSet, WindowSet]:
    """Windows of a teleoperation session under a shoulder step of ``deg`` nominal degrees at
    ``point`` (attacked, and the clean twin's), one injection per non-overlapping window."""
    cmds = teleop(12.0, seed=7)
    n_frames = int(12.0 * RATE) // 5
    rng = np.random.default_rng(3)
    starts = np.arange(10, n_frames - WINDOW + 1, WINDOW)
    injs = [Injection(point, "step", 0, nominal_magnitude(point, 0, deg, GAINS), draw_onset(s, rng, RATE)) for s in starts]
    res = run_trials(cmds, injs, threads=2, torque_logging=torque_logging)
    att = concat([make_windows(log(r.attacked), "b", clean=log(r.clean), injection=r.injection, starts=np.array([s]))
                  for r, s in zip(res, starts)])
    clean = concat([make_windows(log(r.clean), "b", starts=np.array([s])) for r, s in zip(res, starts)])
    return att, clean


def test_the_consistent_torque_point_is_a_torque_point_that_logs_the_controller():
    assert "B-consistent" in POINTS and set(TORQUE_POINTS) == {"B", "B-consistent"}
    assert CONTROLLER_LOGGED_POINTS == ("B-consistent",)
    inj = Injection("B-consistent", "step", 0, 0.01, 1.0)
    assert logged_torque(inj, "execution") == "controller" and logged_torque(None, "execution") == "execution"
    assert logged_torque(Injection("B", "step", 0, 0.01, 1.0), "execution") == "execution"
    # the same torque in Nm as B for a nominal deviation
    assert nominal_magnitude("B-consistent", 0, 0.1, GAINS) == nominal_magnitude("B", 0, 0.1, GAINS)


def test_the_law_identified_from_clean_logs_is_the_servos():
    det = fitted()
    np.testing.assert_allclose(det.gains_["kp"], GAINS.kp[:3], rtol=0.01)
    np.testing.assert_allclose(det.gains_["kd"], GAINS.kd[:3], rtol=0.01)
    # the batched engine's gravity feed-forward is at the desired pose, mapped diagonally (twin.replay)
    diag = np.array([det.coef_[m, 5 + m] for m in range(3)])
    np.testing.assert_allclose(diag[:2], (np.asarray(GEARBOX) / TRANSMISSION)[:2], rtol=0.05)
    # the clean scale: a few DAC counts at most (float64 law against the float32 log, twin.sensor)
    assert np.all(det.norm_.std < 5.0) and np.all(det.norm_.std >= det.config.floor_counts)


def test_held_out_clean_logs_stay_near_the_clean_scale():
    # 1 is the largest of two 12 s training sessions; a held-out session reaches about twice that
    # (thresholds are set on clean hours, not here)
    held = make_windows(log(clean_1khz("teleop", 11)), "held")
    assert fitted().score(held).max() < 4.0


def test_a_torque_injection_under_execution_logging_is_caught_at_a_few_counts():
    att, clean = b_trials("B", 0.001, "execution")
    det = fitted()
    counts = nominal_magnitude("B", 0, 0.001, GAINS) / NM_PER_COUNT[0]
    assert 2.0 < counts < 5.0  # 0.001 deg of static deviation is a few DAC counts
    s_att, s_clean = det.score(att), det.score(clean)
    assert s_att.min() > 1.5 * s_clean.max(), (s_att, s_clean)
    # the residual is the injected torque, in counts, from the onset on (to the float32 log's
    # rounding along the moved path: a fraction of a count)
    r = det.residuals(att)[:, :, 0] - det.residuals(clean)[:, :, 0]
    np.testing.assert_allclose(np.abs(r).max(axis=1), counts, atol=0.5)


@pytest.mark.parametrize(("point", "logging"), [("B", "controller"), ("B-consistent", "execution")])
def test_the_same_torque_logged_as_the_controller_computed_it_is_invisible(point, logging):
    att, clean = b_trials(point, 0.1, logging)
    det = fitted()
    counts = nominal_magnitude("B", 0, 0.1, GAINS) / NM_PER_COUNT[0]  # 26 counts
    # the arm moved (its log's angles differ) but the law still holds on every row: what changes
    # is the float32 log's rounding along another path (a count or two), not the injected torque
    assert np.abs(att.aux[:, :, AUX_MVEL] - clean.aux[:, :, AUX_MVEL]).max() > 0
    r = np.abs(det.residuals(att)).max(axis=(1, 2))
    assert r.max() < 0.2 * counts and r.max() < 2 * np.abs(det.residuals(clean)).max()
    seen, _ = b_trials("B", 0.1, "execution")
    assert det.score(att).max() < 0.2 * det.score(seen).min()


def test_a_planted_one_row_torque_edit_fails_the_check():
    held = make_windows(log(clean_1khz("teleop", 11)), "held")
    det = fitted()
    x = held.x.copy()
    x[3, 17, torque_channel(1)] += 3 * NM_PER_COUNT[1]  # three DAC counts on the elbow, one frame
    planted = replace(held, x=x)
    s0, s1 = det.score(held), det.score(planted)
    assert s1[3] > 3.0 / det.norm_.std[1] - s0[3] and s1[3] > 1.0
    np.testing.assert_array_equal(np.delete(s1, 3), np.delete(s0, 3))


def test_missing_velocity_columns_are_refused_naming_the_window():
    held = make_windows(log(clean_1khz("teleop", 11)), "held")
    aux = held.aux.copy()
    aux[2, :, AUX_MVEL] = np.nan
    with pytest.raises(ValueError, match=r"window 2 .*mvel"):
        fitted().score(replace(held, aux=aux))


def test_a_continued_runs_first_velocity_is_the_controllers_and_sampled_rows_match_every_tick():
    twin = Twin("unloaded", TwinParams.default(), servo_in_engine=True)
    cmd = teleop(4.0, seed=2)
    a = 2000
    full = run_batched(twin, [(cmd, None)])[0]
    head = run_batched(twin, [(Commands(cmd.jpos_d[:a], "head"), None)])[0]
    piece = run_batched(twin, [(Commands(cmd.jpos_d[a:], "piece"), None)], settle_s=0.0,
                        start=[(head.final_state, head.creep)], history=[cmd.jpos_d[:a]])[0]
    tf, tp = telemetry_from_run(full), telemetry_from_run(piece)
    assert np.abs(tf.mvel[a, :3]).min() > 0  # the arm moves at the cut
    np.testing.assert_array_equal(tp.mvel[0], tf.mvel[a])
    # the software's velocity at that tick is its encoder difference against the tick before
    # (to the float32 log's rounding of the angles, twin.sensor)
    np.testing.assert_allclose(tp.mvel[0, :3], (piece.mpos_sw[0, :3] - quantise_motor(piece.q_rotor_before[:3])) / TICK,
                               rtol=2e-3)
    for run, tel in ((full, tf), (piece, tp)):
        idx = np.array([0, 1, 7, 999, len(run.time) - 1])
        mvel, jvel = sampled_velocities(run, idx)
        np.testing.assert_array_equal(mvel, tel.mvel[idx])
        np.testing.assert_array_equal(jvel, tel.jvel[idx])


def test_the_campaign_layout_catches_b_and_not_its_consistent_twin(tmp_path: Path):
    """Through run_campaign on the tests' tiny layout: B caught at every magnitude of the grid,
    B-consistent and A at chance, and the zero-magnitude control passing in B's cells (the pooled
    control over three test sessions and 15 negatives is too coarse to read here)."""
    sys.path.insert(0, str(Path(__file__).parent))
    from tiny import TINY

    from experiments.campaign import run_campaign

    cfg = replace(TINY, name="cl-tiny", points=("A", "B", "B-consistent"), detectors=("control_law",),
                  streams=("observation",), patterns=("step", "ramp"))
    rep = run_campaign(cfg, tmp_path)
    auc = {(r.point, r.pattern): r.auc for r in rep.rows}
    for pattern in ("step", "ramp"):
        assert min(auc[("B", pattern)]) > 0.95, auc
        assert max(auc[("B-consistent", pattern)]) < 0.8, auc
        assert max(auc[("A", pattern)]) < 0.8, auc
    cells = rep.results.controls["control_law"].cells
    assert all(cells[f"B/{p}"]["zero_magnitude"].verdict == "pass" for p in ("step", "ramp")), cells
