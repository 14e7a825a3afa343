"""The streaming monitor (experiments.monitor, ``raven2-twin monitor``): tiny detectors trained
here on a short simulated log, run over clean and attacked logs, finished and growing."""

from __future__ import annotations

import numpy as np
import pytest

from detectors.consistency import Consistency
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
            "consistency.json": Consistency().fit(windows),
            "lstm.pt": LSTMDetector(hidden=8, layers=1, max_epochs=2, balance=True).fit(labelled)}
    entries = {}
    for name, det in dets.items():
        det.save(folder / name)
        kind = {"tracking.json": "tracking", "torque.json": "torque_motion", "lstm.pt": "lstm",
                "consistency.json": "consistency"}[name]
        entries[name] = (kind, float(det.score(windows).max()) * 1.5)
    save_thresholds(folder, entries, "tests/test_monitor.py (tiny detectors, not shipped)")
    clean_log, attacked_log, other_log = folder / "clean.csv", folder / "attacked.csv", folder / "other.csv"
    write_log(clean_log, resample_hold(test.clean, RATE))
    write_log(attacked_log, attacked_tel)
    write_log(other_log, clean_tel)
    return {"dir": folder, "clean": clean_log, "attacked": attacked_log, "other": other_log,
            "tel": resample_hold(test.clean, RATE), "other_tel": clean_tel}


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
    track = [a for a in res.alarms if a.detector == "tracking.json"]
    assert track, "a 0.5 deg C step on the shoulder must alarm the tracking error"
    assert all(a.t_end >= ONSET for a in track)  # nothing before the injection
    assert min(a.t_start for a in track) <= ONSET + 0.15  # the window holding the onset, or the next
    assert {a.joint for a in track} == {"shoulder"}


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


# ------------------------------------------------------------------ issue 25 item 3: a monitor that shows its scores


def test_the_shipped_folder_holds_every_registered_window_detector_but_the_baselines() -> None:
    from detectors.registry import REGISTRY
    from experiments.monitor import DEFAULT_DIR, score_meaning
    from experiments.train_detectors import SHIPPED, SHIPPED_FULL_RATE

    window = {name for name, sp in REGISTRY.items() if sp.scale == "window" and not sp.baseline_of}
    rows = {name for name, sp in REGISTRY.items() if sp.scale == "row"}
    assert set(SHIPPED) == window  # a trivial baseline (tracking_raw) is a campaign's comparison, not shipped
    assert set(SHIPPED_FULL_RATE) == rows
    dets, trained_by = load_detectors(DEFAULT_DIR, runtime="eager")
    assert {d.kind for d in dets} == window | rows and "consistency" in window
    assert all(d.full_rate == (d.kind in rows) for d in dets)
    assert "train-detectors" in trained_by
    assert all(score_meaning(d) and score_meaning(d) != "score" for d in dets)
    lstm = next(d for d in dets if d.kind == "lstm")
    assert "logit" in score_meaning(lstm) or "probability" in score_meaning(lstm)


def test_json_and_scores_csv_carry_every_windows_score_and_threshold(logs: dict, tmp_path, capsys) -> None:
    import csv
    import json

    from experiments.cli import main
    from experiments.monitor import SCORES_CSV_COLUMNS

    js, sc = tmp_path / "m.json", tmp_path / "scores.csv"
    assert main(["monitor", str(logs["attacked"]), "--detectors", str(logs["dir"]), "--json", str(js),
                 "--scores-csv", str(sc)]) == 0
    out = capsys.readouterr().out
    assert "largest score" in out and "against threshold" in out and "score = " in out
    doc = json.loads(js.read_text())
    dets, _ = load_detectors(logs["dir"])
    n = len(logs["tel"]) // WINDOW_ROWS
    assert doc["thresholds"] == {d.name: d.threshold for d in dets}
    assert len(doc["per_window"]) == doc["windows"] == n
    w = doc["per_window"][-1]
    assert set(w["scores"]) == {d.name for d in dets} and w["t_end_s"] > w["t_start_s"]
    assert sum(len(w["alarms"]) for w in doc["per_window"]) == len(doc["alarms"])
    assert all(doc["detectors"][d.name]["score"] for d in dets)
    with sc.open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == SCORES_CSV_COLUMNS == ("t_s", "detector", "score", "threshold", "alarm")
    assert len(rows) - 1 == n * len(dets)
    for _t_s, det, score, th, alarm in rows[1:]:
        assert alarm == str(int(float(score) > float(th))) and float(th) == doc["thresholds"][det]
    alarmed = {(float(t), d) for t, d, _, _, a in rows[1:] if a == "1"}
    assert alarmed == {(a["t_end"], a["detector"]) for a in doc["alarms"]}


def _inspect_and_monitor(path, folder, capsys) -> tuple[str, str]:
    from experiments.cli import main

    assert main(["inspect", str(path)]) == 2
    inspect_err = capsys.readouterr().err.strip()
    assert main(["monitor", str(path), "--detectors", str(folder)]) == 2
    monitor_err = capsys.readouterr().err.strip()
    return inspect_err.split(": error: ", 1)[1], monitor_err.split(": error: ", 1)[1]


def test_a_log_in_radians_is_refused_as_inspect_refuses_it(logs: dict, tmp_path, capsys) -> None:
    from twin.logformat import FIELD_COLUMNS

    x = np.loadtxt(logs["clean"], delimiter=",", max_rows=400)
    for f in ("jpos", "jpos_d", "mpos", "mpos_d"):
        x[:, list(FIELD_COLUMNS[f])] = np.radians(x[:, list(FIELD_COLUMNS[f])])
    rad = tmp_path / "radians.csv"
    np.savetxt(rad, x, delimiter=",", fmt="%.17g")
    inspect_msg, monitor_msg = _inspect_and_monitor(rad, logs["dir"], capsys)
    assert monitor_msg == inspect_msg and "looks like metres" in monitor_msg


def test_a_log_shorter_than_one_window_is_refused(logs: dict, tmp_path, capsys) -> None:
    from experiments.cli import main

    short = tmp_path / "short.csv"
    short.write_text("\n".join(logs["clean"].read_text().splitlines()[: WINDOW_ROWS - 1]) + "\n")
    assert main(["monitor", str(short), "--detectors", str(logs["dir"])]) == 2
    err = capsys.readouterr().err
    assert f"{WINDOW_ROWS - 1} complete rows, fewer than one detector window of {WINDOW_ROWS} rows" in err


def _follow(live, dets, changes) -> object:
    steps = iter(changes)

    def change(_: float) -> None:
        step = next(steps, None)
        if step is not None:
            step()
    return monitor(live, dets, follow=True, poll_s=0.01, idle_timeout_s=0.03, sleep=change)


def _whole(text: bytes) -> int:
    return text.count(b"\n") // WINDOW_ROWS


@pytest.mark.parametrize("how", ["truncated", "rewritten", "replaced", "rotated"])
def test_follow_reads_a_log_truncated_rewritten_or_replaced_under_it_again(logs: dict, tmp_path, how: str) -> None:
    import os

    dets, _ = load_detectors(logs["dir"])
    old, new = logs["clean"].read_bytes(), logs["other"].read_bytes()
    lines = old.splitlines(keepends=True)
    first = b"".join(lines[: 3 * WINDOW_ROWS + 40])  # three windows and 40 rows of a fourth
    repl = new if how != "truncated" else b"".join(new.splitlines(keepends=True)[: 2 * WINDOW_ROWS + 5])
    live = tmp_path / "live.csv"
    live.write_bytes(first)

    def swap() -> None:
        if how in ("truncated", "rewritten"):  # in place: same file, new bytes
            live.write_bytes(repl)
        elif how == "replaced":  # written beside and renamed over it
            (tmp_path / "tmp.csv").write_bytes(repl)
            os.replace(tmp_path / "tmp.csv", live)
        else:  # moved away; the new file appears on a later poll
            os.rename(live, tmp_path / "live.csv.1")

    changes = [swap] + ([lambda: live.write_bytes(repl)] if how == "rotated" else [])
    res = _follow(live, dets, changes)
    assert len(res.restarts) == 1
    r = res.restarts[0]
    assert r.after_window == 3 and r.dropped_rows == 40 and r.after_row == 3 * WINDOW_ROWS + 40
    assert {"truncated": "truncated", "rewritten": "rewritten", "replaced": "replaced", "rotated": "replaced"}[how] \
        in r.reason
    assert res.windows == 3 + _whole(repl)
    if how != "truncated":  # after the restart the windows are the new file's, scored from its first row
        offline = make_windows(logs["other_tel"], "x", stride=30)
        for d in dets:
            np.testing.assert_allclose(res.scores[d.name][3:], d.detector.score(offline)[: _whole(repl)],
                                       rtol=1e-4, atol=1e-4)


def test_alarms_and_decisions_are_typed_records_written_as_before(logs: dict) -> None:
    """MonitorResult holds frozen Alarm and WindowDecision records; the JSON keeps its keys and order."""
    import dataclasses

    from experiments.monitor import Alarm, WindowDecision

    dets, _ = load_detectors(logs["dir"])
    seen: list[Alarm] = []
    res = monitor(logs["attacked"], dets, on_alarm=seen.append)
    assert res.alarms and seen == res.alarms and all(isinstance(a, Alarm) for a in res.alarms)
    s = res.summary()
    assert s["alarms"] == [a.to_json() for a in res.alarms]
    assert all(list(a) == ["window", "t_start", "t_end", "detector", "score", "threshold", "joint"] for a in s["alarms"])
    decisions = res.per_window()
    assert all(isinstance(w, WindowDecision) for w in decisions) and len(decisions) == res.windows
    assert all(list(w) == ["window", "t_start_s", "t_end_s", "scores", "alarms"] for w in s["per_window"])
    # every alarm is its window's decision, and nothing else alarmed
    assert {(a.window, a.detector) for a in res.alarms} == {(w.window, n) for w in decisions for n in w.alarms}
    a = res.alarms[0]
    assert a.text().startswith(f"ALARM t = {a.t_start:.3f}-{a.t_end:.3f} s  {a.detector}  joint {a.joint}")
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.score = 0.0  # type: ignore[misc]
