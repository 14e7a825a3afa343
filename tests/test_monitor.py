"""The streaming monitor (experiments.monitor, ``raven2-twin monitor``): tiny detectors trained
here on a short simulated log, run over clean and attacked logs, finished and growing."""

from __future__ import annotations

import numpy as np
import pytest

from detectors.lstm import LSTMDetector
from detectors.torque_motion import TorqueMotion
from detectors.tracking import Tracking
from detectors.windows import concat, make_windows
from experiments.monitor import (
    WINDOW_ROWS,
    NoDetectorsError,
    available_runtimes,
    check_runtime,
    load_detectors,
    monitor,
    save_thresholds,
)
from twin.commands import sweep
from twin.injection import Injection
from twin.logformat import LogFormatError, write_log
from twin.telemetry import resample_hold
from twin.trial import run_trials

RATE = 1000.0  # a 1 kHz log: 150 rows = one 0.15 s window
ONSET = 7.0


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict:
    folder = tmp_path_factory.mktemp("monitor")
    cmd = sweep(10.0, seed=7)
    attack = Injection("C", "step", joint=0, magnitude=np.radians(0.5), onset=ONSET)
    train, test = run_trials([sweep(10.0, seed=6), cmd], [None, attack], threads=1)
    clean_tel = resample_hold(train.clean, RATE)
    attacked_tel = resample_hold(test.attacked, RATE)
    windows = make_windows(clean_tel, "train", stride=5)
    labelled = concat([windows, make_windows(attacked_tel, "attacked", stride=5, injection=attack)])
    dets = {"tracking.json": Tracking().fit(windows), "torque.json": TorqueMotion().fit(windows),
            "lstm.pt": LSTMDetector(hidden=8, layers=1, max_epochs=2, balance=True).fit(labelled)}
    entries = {}
    for name, det in dets.items():
        det.save(folder / name)
        kind = {"tracking.json": "tracking", "torque.json": "torque_motion", "lstm.pt": "lstm"}[name]
        entries[name] = (kind, float(det.score(windows).max()) * 1.5)
    save_thresholds(folder, entries, "tests/test_monitor.py (tiny detectors, not shipped)")
    clean_log, attacked_log = folder / "clean.csv", folder / "attacked.csv"
    write_log(clean_log, resample_hold(test.clean, RATE))
    write_log(attacked_log, attacked_tel)
    return {"dir": folder, "clean": clean_log, "attacked": attacked_log, "tel": resample_hold(test.clean, RATE)}


def test_monitor_scores_are_the_detectors_offline_scores(logs: dict) -> None:
    dets, _ = load_detectors(logs["dir"])
    res = monitor(logs["clean"], dets)
    n = len(logs["tel"]) // WINDOW_ROWS
    assert res.windows == n and res.rows == len(logs["tel"])
    offline = make_windows(logs["tel"], "x", stride=30)  # non-overlapping: 30 frames = 150 rows
    for d in dets:
        np.testing.assert_allclose(res.scores[d.name], d.detector.score(offline)[:n], rtol=1e-4, atol=1e-4)
    s = res.summary()
    assert s["log_row_rate_hz"] == pytest.approx(RATE, rel=1e-3)
    assert s["latency_p99_ms"] >= s["latency_p50_ms"] > 0
    assert s["rows_per_s_processed"] > 0


def test_monitor_alarms_after_the_onset_with_the_joint(logs: dict) -> None:
    dets, _ = load_detectors(logs["dir"])
    res = monitor(logs["attacked"], dets)
    track = [a for a in res.alarms if a["detector"] == "tracking.json"]
    assert track, "a 0.5 deg C step on the shoulder must alarm the tracking error"
    assert all(a["t_end"] >= ONSET for a in track)  # nothing before the injection
    assert min(a["t_start"] for a in track) <= ONSET + 0.15  # the window holding the onset, or the next
    assert {a["joint"] for a in track} == {"shoulder"}


def test_fast_runtimes_match_the_detector(logs: dict) -> None:
    windows = make_windows(logs["tel"], "x", stride=30)
    for runtime in available_runtimes():
        dets, _ = load_detectors(logs["dir"], runtime)
        diffs = check_runtime(dets, windows)
        assert set(diffs) == {"lstm.pt"} and diffs["lstm.pt"] <= 1e-4


def test_follow_a_growing_log_with_a_truncated_last_row(logs: dict, tmp_path) -> None:
    dets, _ = load_detectors(logs["dir"])
    text = logs["clean"].read_bytes()
    live = tmp_path / "live.csv"
    live.write_bytes(b"")
    cuts = iter([1000, 250_000, 250_001, 800_000, 1_700_000, len(text) - 30])  # mid-row cuts

    def grow(_: float) -> None:
        k = next(cuts, None)
        if k is not None:
            live.write_bytes(text[:k])
    res = monitor(live, dets, follow=True, poll_s=0.01, idle_timeout_s=0.05, sleep=grow)
    whole = text[: len(text) - 30].count(b"\n")
    assert res.rows == whole and res.windows == whole // WINDOW_ROWS
    assert "did not grow" in res.ended and "truncated" in res.ended


def test_bad_logs_are_named_by_row_and_column(logs: dict, tmp_path) -> None:
    dets, _ = load_detectors(logs["dir"])
    lines = logs["clean"].read_text().splitlines()
    bad = tmp_path / "nan.csv"
    cells = lines[199].split(",")
    cells[13] = "nan"  # jpos[0]
    bad.write_text("\n".join(lines[:199] + [",".join(cells)] + lines[200:400]) + "\n")
    with pytest.raises(LogFormatError, match=r"row 200.*column 13"):
        monitor(bad, dets)
    bad.write_text("\n".join(lines[:50] + [lines[50] + ",0"] + lines[51:400]) + "\n")
    with pytest.raises(LogFormatError, match="row 51"):
        monitor(bad, dets)


def test_no_detectors_is_a_clear_message(tmp_path, logs: dict, capsys: pytest.CaptureFixture) -> None:
    from experiments.cli import main

    with pytest.raises(NoDetectorsError, match="no detectors are shipped"):
        load_detectors(tmp_path)
    assert main(["monitor", str(logs["clean"]), "--detectors", str(tmp_path)]) == 2
    assert "no detectors are shipped" in capsys.readouterr().err
    assert main(["monitor", str(logs["attacked"]), "--detectors", str(logs["dir"])]) == 0
    out = capsys.readouterr().out
    assert "ALARM" in out and "p99" in out and "rows/s" in out


def test_a_cell_that_is_not_a_number_is_named(logs: dict, tmp_path) -> None:
    dets, _ = load_detectors(logs["dir"])
    lines = logs["clean"].read_text().splitlines()
    cells = lines[9].split(",")
    cells[200] = "x1"
    bad = tmp_path / "text.csv"
    bad.write_text("\n".join(lines[:9] + [",".join(cells)] + lines[10:300]) + "\n")
    with pytest.raises(LogFormatError, match=r"row 10.*column 200.*not a number"):
        monitor(bad, dets)
