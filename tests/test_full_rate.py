"""The full-rate detectors (detectors.full_rate, issue 24 item 2): a score for every log row. The
jerk scale comes from the real teleoperated run; each detector fails on a planted fault in a clean
twin log at its own rate (the layout the sequential evaluation and the monitor read), within a row
or two of the fault; the clean hours keep every row of each decision with its lead-in, continuous
with the rows before it; the row control-law check is the window check's law on every row."""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import pytest

from detectors.control_law import ControlLaw
from detectors.full_rate import EDGE_S, Jerk, RowLaw, real_jerk_scale, real_rows, stream_scores, third_difference
from detectors.registry import FULL_RATE_DETECTORS, spec
from detectors.rows import LEAD, ROW_CHANNELS, ROW_JPOS_D, ROW_TAU, row_blocks, row_channels
from detectors.windows import make_windows
from experiments.monitor import load_detectors, monitor, save_thresholds
from twin.commands import teleop, teleop_usable, usable_spans
from twin.logformat import write_log
from twin.telemetry import Telemetry, resample_hold
from twin.timebase import TICKS_PER_S, WINDOW_ROWS
from twin.trial import run_trials

RATE = 100.0  #: rows/s of the logs here (the twin's own rate)


@functools.cache
def clean_log() -> Telemetry:
    """20 s of clean teleoperation as a 100 rows/s log."""
    return resample_hold(run_trials(teleop(20.0, seed=11), [None], threads=2)[0].clean, RATE, origin=0.0)


def test_the_third_difference_is_what_a_quadratic_extrapolation_misses():
    t = np.arange(10.0)[:, None]
    np.testing.assert_allclose(third_difference(2.0 + 3.0 * t - 0.5 * t**2), 0.0, atol=1e-12)  # a parabola: 0
    np.testing.assert_allclose(third_difference(t**3), 6.0)  # a cubic: 3! per row^3
    step = np.r_[np.zeros(5), np.ones(5)][:, None]
    assert third_difference(step).ravel().tolist() == [0, 0, 1, 2, 1, 0, 0]  # the step's rows: 1, 2, 1


def test_the_jerk_scale_is_the_real_runs_largest_away_from_the_rcm():
    _, usable, _ = teleop_usable()
    spans = usable_spans(usable)
    assert len(spans) == 2 and spans[0][0] == 0  # the run, cut where the tool passes the RCM
    rows = real_rows(RATE)
    assert len(rows) == 2 and sum(len(r) for r in rows) < sum(b - a for a, b in spans) / 10
    scale = real_jerk_scale(RATE)
    # beside the RCM pass the IK jumps by degrees per row: with no edge dropped the scale is that jump
    raw = real_jerk_scale(RATE, edge_s=0.0)
    assert raw[0] > 10 * scale[0]
    assert np.degrees(scale[:2]).max() < 1.0 and scale[2] < 1e-3  # under 1 deg and 1 mm per row^3
    det = spec("command_jerk").fit_rows(None, RATE)
    assert isinstance(det, Jerk) and det.rate_hz_ == RATE and det.config.edge_s == EDGE_S
    assert max(s.max() for s in det.real_scores()) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="fitted at 100 rows/s"):
        det.check_rate(660.0, "run.csv")


def test_rows_and_blocks_keep_every_row_with_its_lead_in():
    tel = clean_log()
    rows = row_channels(tel)
    assert rows.shape == (len(tel), len(ROW_CHANNELS)) and rows.dtype == np.float32
    np.testing.assert_array_equal(rows[:, ROW_JPOS_D], tel.jpos_d[:, :3].astype(np.float32))
    k = len(rows) // WINDOW_ROWS
    blocks = row_blocks(rows[WINDOW_ROWS: k * WINDOW_ROWS], lead_in=rows[WINDOW_ROWS - LEAD: WINDOW_ROWS])
    # block j holds rows (j+1)*150 - 3 .. (j+2)*150 - 1: scoring it equals scoring the continuous log
    det = spec("command_jerk").fit_rows(None, RATE)
    whole = stream_scores(det, rows)
    np.testing.assert_allclose(det.score_rows(blocks).ravel(), whole[WINDOW_ROWS: k * WINDOW_ROWS], rtol=0, atol=0)
    with pytest.raises(ValueError, match="not whole blocks"):
        row_blocks(rows[:WINDOW_ROWS + 1])


def test_the_clean_hours_store_the_rows_of_every_decision(tmp_path):
    from experiments.campaign.config import CampaignConfig
    from experiments.campaign.hours import iter_hour_rows, iter_hours, simulate_hours
    from twin.params import TwinParams

    cfg = CampaignConfig.quick()
    cfg = type(cfg)(**{**cfg.__dict__, "loads": ("500g",), "generators": ("teleop",), "calibration_hours": 30 / 3600,
                       "measurement_hours": 30 / 3600, "clean_lanes": 1, "clean_chunk_s": 15.0, "clean_segment_s": 30.0,
                       "scored_from_s": 3.0, "log_rate_hz": RATE})
    manifest = simulate_hours(cfg, TwinParams.default(), tmp_path)
    (_, w), (_, session, t_start, rows) = next(iter_hours(tmp_path, manifest, "observation")), next(
        iter_hour_rows(tmp_path, manifest))
    assert rows.shape == (len(w), LEAD + WINDOW_ROWS, len(ROW_CHANNELS)) and list(session) == list(w.session)
    np.testing.assert_array_equal(t_start, w.t_start)
    # each window's frames are every 5th of its block's rows after the lead-in
    np.testing.assert_array_equal(rows[:, LEAD::5, 0], w.x[:, :, 0])
    # and the lead-in is the three rows before the block (consecutive decisions of a lane)
    same = (session[1:] == session[:-1]) & np.isclose(t_start[1:] - t_start[:-1], WINDOW_ROWS / RATE)
    assert same.any()
    np.testing.assert_array_equal(rows[1:][same, :LEAD], rows[:-1][same, -LEAD:])


def _planted(det, rows: np.ndarray, k: int, column: int, delta: float) -> tuple[float, float]:
    """(largest clean score, score at row k) after adding ``delta`` to ``column`` from row k on."""
    clean = stream_scores(det, rows)
    bad = rows.copy()
    bad[k:, column] += np.float32(delta)
    return float(clean[LEAD:].max()), float(stream_scores(det, bad)[k])


def test_each_full_rate_detector_fails_on_a_planted_fault_at_its_row():
    tel = clean_log()
    rows = row_channels(tel)
    k = 1234  # a row well inside the log
    command = spec("command_jerk").fit_rows(None, RATE)
    clean_max, hit = _planted(command, rows, k, ROW_JPOS_D.start, np.radians(0.5))  # a 0.5 deg set-point step (A)
    assert hit > 2 * clean_max and hit > 1.0
    response = spec("response_jerk").fit_rows(None, RATE)
    clean_max, hit = _planted(response, rows, k, 0, np.radians(0.5))  # a 0.5 deg step in the logged shoulder (C)
    assert hit > 2 * clean_max
    law = ControlLaw().fit(make_windows(tel, "clean"))
    row_law = spec("control_law_rows").fit_rows(None, RATE, law)
    assert isinstance(row_law, RowLaw)
    np.testing.assert_array_equal(row_law.coef_, law.coef_)
    clean_max, hit = _planted(row_law, rows, k, ROW_TAU.start, 3 * 1.0e-3)  # 3 mNm more logged torque (B, execution)
    assert hit > 2 * clean_max
    # only the row itself is needed: the fault's first row scores, the row before does not
    bad = rows.copy()
    bad[k:, ROW_TAU.start] += np.float32(3e-3)
    s = stream_scores(row_law, bad)
    assert s[k] > 2 * clean_max >= 2 * s[k - 1]
    with pytest.raises(ValueError, match="give one"):
        spec("control_law_rows").fit_rows(None, RATE)


def test_the_row_law_is_the_window_laws_residual_on_every_fifth_row():
    tel = clean_log()
    law = ControlLaw().fit(make_windows(tel, "clean"))
    row_law = RowLaw.of(law)
    w = make_windows(tel, "clean", starts=np.array([0, 30]))
    frames = law.normalised(w).max(axis=2).ravel()
    rows = row_channels(tel)
    per_row = stream_scores(row_law, rows)
    idx = np.r_[np.arange(0, 150, 5), np.arange(150, 300, 5)]
    ok = idx >= LEAD
    np.testing.assert_allclose(per_row[idx[ok]], frames[ok], rtol=1e-6, atol=1e-6)


def test_full_rate_detectors_are_registered_and_not_run_by_window_campaigns():
    assert FULL_RATE_DETECTORS == ("command_jerk", "response_jerk", "control_law_rows")
    for name in FULL_RATE_DETECTORS:
        sp = spec(name)
        assert sp.scale == "row" and "every 5th row" in sp.scale_note and sp.score_meaning
        with pytest.raises(ValueError, match="does not fit on windows"):
            sp.fit(None, None)  # type: ignore[arg-type]
    assert spec("command_jerk").streams == ("command",) and spec("response_jerk").streams == ("observation",)
    with pytest.raises(ValueError, match="not a full-rate detector"):
        spec("tracking").fit_rows(None, RATE)


def test_a_saved_full_rate_detector_reads_back(tmp_path):
    det = spec("response_jerk").fit_rows(None, RATE)
    back = Jerk.load(det.save(tmp_path / "j.json"))
    np.testing.assert_array_equal(back.scale_, det.scale_)
    assert back.config == det.config and back.rate_hz_ == RATE
    rows = row_channels(clean_log())[:400]
    np.testing.assert_array_equal(back.score_rows(rows), det.score_rows(rows))
    assert TICKS_PER_S % RATE == 0  # the real run is held at the log's rows without interpolation


def test_the_monitor_decides_at_the_first_row_above_a_full_rate_threshold(tmp_path):
    """A log (the 252-column format) whose set point steps by 0.5 deg at one row: the monitor's
    set-point jerk alarms at that row's stamp, naming the shoulder, and scores every row of every
    window with the rows before it as history (the offline stream's scores); a log at another rate
    is refused by name."""
    tel = clean_log()
    det = spec("command_jerk").fit_rows(None, RATE)
    det.save(tmp_path / "command_jerk.json")
    clean_scores = stream_scores(det, row_channels(tel))
    save_thresholds(tmp_path, {"command_jerk.json": ("command_jerk", float(clean_scores.max()) * 1.5)}, "tests")
    k = 1234
    jd = tel.jpos_d.copy()
    jd[k:, 0] += np.radians(0.5)
    attacked = replace(tel, jpos_d=jd)
    log = tmp_path / "a.csv"
    write_log(log, attacked)
    dets, _ = load_detectors(tmp_path)
    assert [d.full_rate for d in dets] == [True]
    res = monitor(log, dets)
    assert len(res.alarms) == 1
    a = res.alarms[0]
    assert a.t_end == pytest.approx(tel.time[k], abs=1e-6) and a.joint == "shoulder" and a.window == k // WINDOW_ROWS
    offline = stream_scores(det, row_channels(attacked))  # float32 rows of the log as written
    n = res.windows * WINDOW_ROWS
    np.testing.assert_allclose(res.scores[dets[0].name], offline[:n].reshape(-1, WINDOW_ROWS).max(axis=1), rtol=1e-5)
    fast = tmp_path / "fast.csv"
    write_log(fast, resample_hold(run_trials(teleop(2.0, seed=1), [None], threads=1)[0].clean, 2 * RATE, origin=0.0))
    with pytest.raises(ValueError, match="fitted at 100 rows/s"):
        monitor(fast, dets)
