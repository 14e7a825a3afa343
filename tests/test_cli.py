"""The command line end to end on small budgets, and its errors on bad arguments."""

import json

import numpy as np
import pytest

from calibration.targets import ABSOLUTE, PUBLISHED
from experiments.cli import main
from twin.commands import TREMOR_DEG
from twin.logformat import read_log
from twin.params import TwinParams


def test_simulate_with_injection_writes_log_clean_log_recording_and_summary(tmp_path, capsys):
    out, clean, rrd, summary = (tmp_path / n for n in ("a.csv", "c.csv", "a.rrd", "s.json"))
    # sweep: the bound below (the logged C-loop deviation at most the 1 kHz one) was set on the old teleop's slow
    # motion; on the new teleop's real-speed motion the attacked arm's own divergence adds 0.3 % (docs/motion.md)
    code = main(["simulate", "--commands", "sweep", "--duration", "2", "--load", "unloaded", "--out", str(out),
                 "--clean-out", str(clean), "--rrd", str(rrd), "--json", str(summary), "--inject", "C-loop",
                 "--pattern", "step", "--joint", "1", "--magnitude-deg", "0.2", "--onset", "1.0"])
    assert code == 0
    attacked, reference = read_log(out), read_log(clean)
    assert attacked.rate_hz == pytest.approx(TwinParams.default().log_rate_hz, rel=2e-3)  # the twin's own rate
    after = attacked.time - attacked.time[0] > 1.0
    # the log's rows sample the C-loop step after the onset, as the servo starts to take it back (one row is
    # 10 ms at the twin's 100 rows/s): at most the 0.2 deg the 1 kHz deviation below measures exactly, and
    # not below 80 % of it
    logged = np.degrees(np.abs(attacked.jpos[after, 0] - reference.jpos[after, 0])).max()
    assert 0.8 * 0.2 <= logged <= 0.2 + 1e-6
    info = json.loads(summary.read_text())
    assert info["deviation"]["reported_deg"] == pytest.approx(0.2, rel=1e-6)
    assert info["deviation"]["physical_tip_mm"] > 0.1
    assert rrd.stat().st_size > 10_000


def test_simulate_replays_a_log_and_idle_holds_still(tmp_path):
    first = tmp_path / "first.csv"
    assert main(["simulate", "--duration", "1.5", "--out", str(first)]) == 0
    again = tmp_path / "again.csv"
    assert main(["simulate", "--commands", str(first), "--duration", "1.0", "--out", str(again)]) == 0
    a, b = read_log(first), read_log(again)
    n = len(b)
    assert np.abs(a.jpos_d[:n, :3] - b.jpos_d[:, :3]).max() < 1e-3  # same desired path, resampled
    idle = tmp_path / "idle.csv"
    assert main(["simulate", "--load", "idle", "--duration", "1", "--out", str(idle)]) == 0
    assert np.ptp(read_log(idle).jpos_d, axis=0).max() == 0.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--load", "idle", "--commands", "sweep"], "holds still"),
        (["--inject", "A"], "needs a magnitude"),
        (["--inject", "A", "--joint", "3", "--magnitude-deg", "1"], "prismatic"),
        (["--inject", "A", "--magnitude-nm", "0.1"], "torque injections"),
        (["--inject", "A", "--joint", "9", "--magnitude-deg", "1"], "--joint"),
        (["--inject", "C", "--magnitude-deg", "1", "--onset", "50"], "--onset"),
        (["--commands", "nowhere.csv"], "no such file"),
        (["--duration", "-1"], "positive"),
    ],
)
def test_simulate_bad_arguments_exit_2_with_a_message(tmp_path, capsys, args, message):
    code = main(["simulate", "--duration", "1", "--out", str(tmp_path / "x.csv"), *args])
    assert code == 2
    assert message in capsys.readouterr().err


def test_identify_and_calibrate_run_on_small_budgets(tmp_path):
    log = tmp_path / "s.csv"
    # 12 s: identify needs 1000 rows (calibration.identify.MIN_FRAMES), 10 s at the twin's 100 rows/s
    assert main(["simulate", "--commands", "teleop", "--duration", "12", "--load", "unloaded", "--out", str(log)]) == 0
    ident = tmp_path / "ident.json"
    assert main(["identify", str(log), "--json", str(ident)]) == 0
    result = json.loads(ident.read_text())
    assert result["rate_hz"] == pytest.approx(TwinParams.default().log_rate_hz, rel=2e-3)
    assert [j["joint"] for j in result["joints"]] == [1, 2, 3]
    report, params = tmp_path / "cal.json", tmp_path / "params.json"
    assert main(["calibrate", "--targets", "published", "--hypothesis", "log-timing", "--max-evals", "2",
                 "--sessions", "1", "--duration", "20", "--creep-hour-s", "10", "--creep-exponent", "1",
                 "--json", str(report),
                 "--write-params", str(params)]) == 0
    cal = json.loads(report.read_text())
    assert cal["best"] == "log-timing" and cal["hypotheses"][0]["evaluations"] <= 2
    assert len(cal["hypotheses"][0]["table"]) == len(PUBLISHED)

    fitted = TwinParams.load(params)
    assert fitted.calibration["hypothesis"] == "log-timing"
    assert fitted.creep.rate[0] == pytest.approx(cal["creep"]["rate_m_per_N_s"]) and fitted.creep.rate[0] > 0
    check = tmp_path / "check.json"
    assert main(["calibrate", "--check", str(params), "--sessions", "1", "--duration", "12", "--held-out-sets", "2",
                 "--scan-gains", "3", "--scales", "1,2", "--json", str(check)]) == 0
    checked = json.loads(check.read_text())
    assert checked["tremor_deg"] == TREMOR_DEG
    scan = checked["gain_scan"]["rows"]
    assert [r["scale"] for r in scan] == [1.0, 2.0] and scan[1]["kd"] == pytest.approx(2 * scan[0]["kd"])
    assert scan[0]["table"] == [r for r in checked["table"] if r["joint"] == 3]  # scale 1 is the check itself
    assert scan[1]["table"] != scan[0]["table"]
    assert checked["log_rate_hz"] == pytest.approx(fitted.calibration["log_rate_hz"])
    # --check scores the published signatures and the two absolute SDs
    assert len(checked["table"]) == len(PUBLISHED) + len(ABSOLUTE)
    assert all(len(r["values"]) == 2 for r in checked["held_out_table"])
    refined, refined_params = tmp_path / "refine.json", tmp_path / "refined.json"
    assert main(["calibrate", "--refine", str(params), "--free", "friction_j2", "--max-evals", "2", "--sessions", "1",
                 "--duration", "20", "--held-out-sets", "0", "--no-creep", "--json", str(refined),
                 "--write-params", str(refined_params)]) == 0
    again = TwinParams.load(refined_params).calibration
    assert again["hypothesis"] == "log-timing" and again["evaluations"] <= 2 and "friction_j2" not in again["fixed"]
    assert {k: v for k, v in again["values"].items() if k != "friction_j2"} == \
        {k: v for k, v in fitted.calibration["values"].items() if k != "friction_j2"}
    assert main(["calibrate", "--refine", str(params), "--json", str(refined)]) == 2  # --free missing
    assert main(["calibrate", "--scan-gains", "3", "--json", str(refined)]) == 2  # no --check
    assert main(["calibrate", "--check", str(params), "--tremor-deg", "-0.1", "--json", str(refined)]) == 2
    assert main(["calibrate", "--check", str(params), "--scan-gains", "3", "--scales", "1,x", "--json", str(refined)]) == 2
    creep = tmp_path / "creep.json"
    # the exponent is held at 1: on 10 s "hours" of the default sweep no exponent up to 3 reaches the published
    # 500 g / idle ratio (a short probe's tension history; the ratio is fitted on 3600 s hours)
    assert main(["calibrate", "--creep-only", str(params), "--creep-hour-s", "10", "--creep-exponent", "1",
                 "--json", str(creep)]) == 0
    assert json.loads(creep.read_text())["creep"]["rate_m_per_N_s"] == pytest.approx(fitted.creep.rate[0], rel=1e-9)


def test_inspect_a_bad_file_exits_non_zero(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2,3\n")
    assert main(["inspect", str(bad)]) != 0
    assert "bad.csv" in capsys.readouterr().err


def test_session_command_writes_hourly_logs_and_runs_the_slow_path(tmp_path, capsys):
    out, summary = tmp_path / "sessions", tmp_path / "s.json"
    assert main(["session", "--load", "500g", "--hours", "4", "--hour-s", "2", "--chunk-s", "1", "--out", str(out),
                 "--json", str(summary)]) == 0
    assert sorted(p.name for p in out.glob("*.csv")) == [f"twin_time_decay_500gload_h{h}.csv" for h in range(4)]
    report = json.loads(summary.read_text())[0]
    assert len(report["points"]) == 4 and set(report["slow_path"]) >= {"slope", "statistic_deg", "alarm"}
    assert "slow path" in capsys.readouterr().out


def test_calibrate_on_logs_logs_the_twin_at_the_logs_own_rate(tmp_path):
    log = tmp_path / "slow.csv"
    assert main(["simulate", "--commands", "sweep", "--duration", "16", "--load", "unloaded", "--log-rate", "150",
                 "--out", str(log)]) == 0
    report = tmp_path / "cal.json"
    assert main(["calibrate", "--data", str(log), "--hypothesis", "log-timing", "--max-evals", "2", "--no-creep",
                 "--json", str(report)]) == 0
    cal = json.loads(report.read_text())
    assert "150.0 Hz" in cal["source"]
    assert cal["hypotheses"][0]["log_rate_hz"] == pytest.approx(150.0, rel=1e-3)  # not the 660 Hz default
