"""``raven2-twin demo`` on a short span of the real teleoperated run with tiny detectors trained
here: five rows, C moves only the log, C-loop moves the arm, a rerun file, a summary, and
scores equal to the streaming monitor's on the same log."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from experiments.cli import main
from experiments.demo import RUNS, score_run
from experiments.monitor import load_detectors, monitor
from experiments.recording import record_comparison
from experiments.train_detectors import TrainConfig, train_detectors
from twin.commands import uiuc_teleop
from twin.injection import Injection
from twin.logformat import write_log
from twin.params import TwinParams
from twin.telemetry import resample_hold
from twin.timebase import WINDOW_ROWS
from twin.trial import run_trials

#: 4.5 s: at the twin's 100 rows/s, three 150-row decisions; the onset a third in, at 1.5 s.
SPAN = ["--duration", "4.5", "--offset", "10"]


@pytest.fixture(scope="module")
def detectors(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demo-detectors")
    cfg = TrainConfig(budget_per_hour=2000.0, train_sessions=2, validation_sessions=1, session_s=3.0, lstm_hidden=8,
                      lstm_max_epochs=2)
    train_detectors(out, cfg, command="tests/test_demo.py (tiny detectors, not shipped)")
    return out


@pytest.fixture(scope="module")
def demo(detectors: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = tmp_path_factory.mktemp("demo-out")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["demo", "--out", str(out), "--detectors", str(detectors), *SPAN, "--json", str(out / "demo.json"),
                   "--no-progress"])
    return {"rc": rc, "out": out, "stdout": buf.getvalue(), "json": json.loads((out / "demo.json").read_text())}


def test_table_has_the_five_runs(demo: dict) -> None:
    assert demo["rc"] == 0
    lines = demo["stdout"].splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.startswith("injection"))
    body = [ln.split("  ")[0].strip() for ln in lines[head + 2: head + 2 + len(RUNS)]]
    assert body == list(RUNS)
    assert [r["run"] for r in demo["json"]["rows"]] == list(RUNS)
    from detectors.names import PAPER_DETECTORS

    for d in PAPER_DETECTORS:
        assert f"{d} alarm" in lines[head]


def test_c_moves_only_the_log_and_c_loop_moves_the_arm(demo: dict) -> None:
    rows = {r["run"]: r for r in demo["json"]["rows"]}
    assert rows["C step"]["physical_tip_mm_peak"] == 0.0
    assert rows["C step"]["reported_tip_mm_peak"] > 0.1
    assert rows["C-loop step"]["physical_tip_mm_peak"] > 0.1
    assert rows["A ramp"]["physical_tip_mm_peak"] > 0.1 and rows["B step"]["physical_tip_mm_peak"] > 0.01
    assert rows["clean"]["physical_tip_mm_peak"] == 0.0


def test_alarm_columns_follow_the_decisions(demo: dict) -> None:
    onset = demo["json"]["settings"]["onset_s"]
    assert onset == pytest.approx(1.5)
    for r in demo["json"]["rows"]:
        for d in r["detectors"].values():
            assert d["decisions"] == demo["json"]["settings"]["decisions_per_run"] >= 3
            assert d["alarms_before_onset"] <= d["alarms"]
            lat = d["first_alarm_s_after_onset"]
            assert lat is None or lat >= 0


def test_recording_and_summary(demo: dict) -> None:
    rrd = demo["out"] / "demo.rrd"
    assert rrd.read_bytes()[:4] == b"RRF2"
    entities = set(RrdReader(rrd).store().schema().entity_paths())
    expected = {"/world/clean/skeleton", "/world/clean/arm/shoulder_link", "/world/clean/tip_path",
                "/world/C-loop\\ step/skeleton", "/world/A\\ ramp/tip_path", "/plots/true_tip_mm/A\\ ramp",
                "/plots/reported_tip_mm/C\\ step", "/plots/scores/lstm/clean", "/plots/scores/tracking/threshold",
                "/events/B\\ step"}
    assert expected <= entities, sorted(expected - entities)
    summary = (demo["out"] / "summary.md").read_text()
    for run in RUNS:
        assert f"| {run} |" in summary
    assert "raven2-twin demo" in summary


def test_scores_equal_the_monitors_on_the_written_log(detectors: Path, tmp_path: Path) -> None:
    params = TwinParams.default()
    inj = Injection("C", "step", 0, np.radians(0.5), 1.5)
    res = run_trials(uiuc_teleop(4.5, 10.0), [inj], load="500g", params=params, threads=1)[0]
    loaded, _ = load_detectors(detectors, runtime="eager")
    mine = score_run(res.attacked, loaded, params.log_rate_hz, "x")
    log = tmp_path / "attacked.csv"
    write_log(log, resample_hold(res.attacked, params.log_rate_hz, origin=0.0))
    theirs = monitor(log, loaded)
    for d in loaded:
        dec = mine[Path(d.name).stem]
        got = dec.score.reshape(-1, dec.rows_per_decision).max(axis=1)  # a full-rate detector's rows per window
        assert len(got) == theirs.windows == dec.n_decisions and dec.rows_per_decision in (1, WINDOW_ROWS)
        assert (dec.rows_per_decision > 1) == d.full_rate
        np.testing.assert_allclose(got, theirs.scores[d.name], rtol=1e-3, atol=1e-3)


def test_comparison_refuses_runs_of_other_commands(tmp_path: Path) -> None:
    a, b = run_trials([uiuc_teleop(1.0, 10.0), uiuc_teleop(1.2, 10.0)], [None, None], threads=1)
    with pytest.raises(ValueError, match="time axis"):
        record_comparison(tmp_path / "x.rrd", a, {"other": b})


def test_the_recording_and_summary_say_which_clock_a_time_is_on(demo: dict) -> None:
    """Issue 25 item 1: "from 10 s" was both the offset into the real recording and the onset in the run."""
    summary = (demo["out"] / "summary.md").read_text()
    assert "starting 10 s into that recording" in summary
    assert "onset at t = 1.5 s of the run (11.5 s into the real recording)" in summary
    assert "from 10 s" not in summary and "from 1.5 s" not in summary
    chunks = list(RrdReader(demo["out"] / "demo.rrd").stream().to_chunks())
    (doc,) = [c.to_record_batch().to_pydict()["TextDocument:text"][0][0] for c in chunks if c.entity_path == "/description"]
    assert "starting 10 s into that recording" in doc and "`sim_time` is run time" in doc
    for run in RUNS:
        assert f"**{run}**" in doc
    for det in demo["json"]["settings"]["thresholds"]:
        assert f"`{det}`:" in doc
    assert "logit" in demo["json"]["settings"]["score_titles"]["lstm"]
