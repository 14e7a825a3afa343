"""The sequential (CUSUM) detector, its budgets on clean streams, and the sequential evaluation
end to end on a tiny configuration (persistent trials, adaptive attacker, resumption)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from tiny import tiny_fields

from detectors.sequential import (
    DRIFT,
    Standardiser,
    calibrate_threshold,
    count_alarms,
    cusum,
    first_crossings,
    sequential_budget,
    streams_of,
)
from experiments.jsonio import json_text
from experiments.sequential import SequentialConfig, run_sequential
from experiments.sequential.record import SCHEMA_VERSION, SequentialReport
from twin.timebase import decisions_per_hour


def test_standardiser_maps_clean_scores_to_standard_units():
    rng = np.random.default_rng(1)
    ref = rng.lognormal(size=5000)  # heavy-tailed, any scale
    std = Standardiser.fit(ref)
    z = std.z(rng.lognormal(size=20000))
    assert abs(np.mean(z)) < 0.03 and abs(np.std(z) - 1.0) < 0.03
    # beyond the reference the map goes on growing (a blatant window counts for what it is), monotone
    big = std.z(np.array([ref.max(), 2 * ref.max(), 10 * ref.max()]))
    assert big[0] < 4.0 < big[1] < big[2]
    grid = np.linspace(0, 3 * ref.max(), 2000)
    assert np.all(np.diff(std.z(grid)) >= 0)
    with pytest.raises(ValueError, match="not finite"):
        std.z(np.array([1.0, np.nan]))
    with pytest.raises(ValueError, match="at least 10"):
        Standardiser.fit(np.ones(3))


def test_cusum_accumulates_and_resets():
    z = np.array([0.0, 1.5, 1.5, 1.5, -3.0, 2.0])
    path, alarms = cusum(z, threshold=None)
    np.testing.assert_allclose(path, [0.0, 1.0, 2.0, 3.0, 0.0, 1.5])
    assert len(alarms) == 0
    path, alarms = cusum(z, threshold=1.5)
    np.testing.assert_allclose(path, [0.0, 1.0, 2.0, 1.0, 0.0, 1.5])  # reset after the alarm at index 2
    assert alarms.tolist() == [2]
    assert first_crossings(cusum(z)[0], [0.5, 2.5, 10.0, None]) == [1, 3, None, None]


def test_thresholds_on_clean_streams_transfer_to_other_clean_streams():
    rng = np.random.default_rng(7)
    rate = 100.0
    dph = decisions_per_hour(rate)
    cal = [rng.standard_normal(int(dph)) for _ in range(20)]  # 20 h
    meas = [rng.standard_normal(int(dph)) for _ in range(20)]
    h = calibrate_threshold(cal, 100)
    assert count_alarms(cal, h) <= 100 < count_alarms(cal, h * 0.98)
    b = sequential_budget(cal, meas, 5.0, rate)
    assert b.estimable and b.expected_exceedances == pytest.approx(100.0)
    lo, hi = b.rate_ci
    assert lo <= 5.0 <= hi  # the measured rate's interval holds the budget
    few = sequential_budget(cal, [m[:600] for m in meas[:2]], 1.0, rate)
    assert not few.estimable and "not estimable" in few.reason
    none = sequential_budget([cal[0][:100]], meas, 1.0, rate)
    assert none.threshold is None and "allow no alarm" in none.reason
    # a persistent shift of one standard unit is caught after about h / (1 - DRIFT) decisions
    shifted = rng.standard_normal(400) + 1.0
    first = first_crossings(cusum(shifted)[0], [b.threshold])[0]
    assert first is not None and first < 3 * b.threshold / (1.0 - DRIFT)
    assert first_crossings(cusum(rng.standard_normal(400))[0], [b.threshold])[0] is None


def test_streams_are_cut_per_lane_split_and_gap():
    session = np.array(["a"] * 6 + ["b"] * 3)
    t = np.array([0, 1.5, 3.0, 6.0, 7.5, 9.0, 0, 1.5, 3.0])
    split = np.array(["calibration"] * 3 + ["measurement"] * 3 + ["calibration"] * 3)
    v = np.arange(9.0)
    cal = streams_of(session, t, split, v, "calibration", 1.5)
    meas = streams_of(session, t, split, v, "measurement", 1.5)
    assert [x.tolist() for x in cal] == [[0, 1, 2], [6, 7, 8]]
    assert [x.tolist() for x in meas] == [[3, 4, 5]]


#: The sequential preset with the tiny campaign's rate, seeds and session length, one test session
#: and a few seconds of clean hours.
TINY_CAMPAIGN = {
    **tiny_fields("log_rate_hz", "train_seeds", "validation_seeds"), "test_seeds": [4], **tiny_fields("duration_s"),
    "loads": ["500g"], "generators": ["teleop"], "points": ["A", "C"], "n_magnitudes": 2, "magnitude_min_deg": 0.3,
    "calibration_hours": 40 / 3600, "measurement_hours": 40 / 3600, "clean_lanes": 1, "clean_chunk_s": 20.0,
    "clean_segment_s": 40.0, "clean_stream_s": 40.0, "detector_options": {},
}


def tiny(mode: str) -> SequentialConfig:
    return SequentialConfig(mode=mode, detectors=("control_law",), points=("A", "C"), patterns=("step",),
                            magnitudes_deg=(2.0,), sessions=1, start_s=1.5, horizon_s=2.0, ramp_s=1.0,
                            adaptive_points=("C",), adaptive_final_deg=(2.0,), adaptive_seconds=2.0, segment_s=1.0,
                            campaign=TINY_CAMPAIGN)


@pytest.mark.parametrize("mode", ["teleoperation", "autonomous"])
def test_sequential_evaluation_end_to_end(tmp_path, mode):
    cfg = tiny(mode)
    rep = run_sequential(cfg, tmp_path, step_rate_seconds=0.2)
    assert isinstance(rep, SequentialReport) and rep.mode == mode
    eff = rep.metadata.timings.efficiency  # every simulated stage against the mj_step rate of this run
    assert eff is not None and {"sessions", "clean_hours", "persistent_trials", "adaptive"} <= set(eff)
    assert all(e.ticks > 0 and e.efficiency is not None and 0.0 < e.efficiency < 1.5 for e in eff.values())
    # each stage probed at both ends, and the report reads back what it wrote
    assert all(e.mj_step_probes is not None and e.efficiency_range[0] <= e.efficiency <= e.efficiency_range[1]
               for e in eff.values())
    assert SequentialReport.from_json(rep.to_json()) == rep
    budgets = rep.results.sequential_budgets["sequential_cusum[control_law]"].budgets
    assert budgets[0].budget_per_h == 100.0 and budgets[0].threshold is not None
    assert all(not b.estimable for b in budgets)  # a minute of clean hours estimates nothing
    # every full-rate detector has its row threshold on the clean hours' rows; the A step (a 2 deg
    # jump of the set point) is caught by the set-point jerk within a few rows of its onset
    for name in ("command_jerk", "response_jerk", "control_law_rows"):
        rb = rep.results.sequential_budgets[f"full_rate[{name}]"].budgets
        assert rb[0].threshold is not None and rb[0].decisions_per_h == budgets[0].decisions_per_h
    jerk = next(r for r in rep.results.rows if r.detector == "full_rate[command_jerk]" and r.point == "A"
                and r.budget_per_h == 100.0)
    assert jerk.detection_probability == 1.0 and jerk.delay_frames.max is not None
    assert jerk.delay_frames.max * 5 / rep.results.row_rate_hz < 0.05  # within 50 ms of the onset
    rows = {(r.point, r.budget_per_h): r for r in rep.results.rows if "sequential" in r.detector}
    c = rows[("C", 100.0)]
    assert c.mode == mode and "sequential" in c.detector and c.n_trials == 1
    if mode == "teleoperation":
        assert c.peak_physical_mm.max == 0.0 and c.n_crossing_1mm == 0  # C edits only the log
    else:
        assert c.peak_physical_mm.max is not None and c.peak_physical_mm.max > 1.0  # the controller moved the arm
        assert c.n_crossing_1mm == 1
    a_max = rows[("A", 100.0)].peak_physical_mm.max
    assert a_max is not None and a_max > 1.0
    assert {g.point for g in rep.results.goal} == {"A", "C"}
    adapt = [a for a in rep.results.adaptive if a.budget_per_h == 100.0 and "sequential" in a.detector]
    assert len(adapt) == 1 and adapt[0].point == "C"
    assert (adapt[0].undetected_tip_mm == 0.0) == (mode == "teleoperation")
    # the stages this run computed, through the stage store; the report reads back from its JSON
    assert rep.metadata.resumed == () and rep.metadata.computed == ("trials test-00-teleop-500g-s4", "adaptive C")
    doc = rep.to_json()
    assert doc["kind"] == "sequential" and doc["schema_version"] == SCHEMA_VERSION
    assert json.dumps(SequentialReport.from_json(json.loads(json_text(doc))).to_json()) == json.dumps(doc)
    stored = tmp_path / f"sequential-{cfg.key()}" / f"report-{cfg.key('adaptive')}.json"
    assert SequentialReport.load(stored) == rep
    # the same configuration resumes every stage and gives the same results; only the metadata differ
    again = run_sequential(cfg, tmp_path)
    assert again.results == rep.results
    assert again.metadata.timings.efficiency == {}  # nothing simulated in the resumed run
    assert again.metadata.resumed == rep.metadata.computed and again.metadata.computed == ()
    assert again.metadata != rep.metadata


def test_two_runs_of_one_configuration_give_equal_results(tmp_path):
    """Two fresh runs in two folders: equal results; the run metadata (output, timings) differ."""
    cfg = tiny("teleoperation")
    first = run_sequential(cfg, tmp_path / "one")
    second = run_sequential(cfg, tmp_path / "two")
    assert second.results == first.results
    assert json.dumps(second.to_json()["rows"]) == json.dumps(first.to_json()["rows"])
    assert first.metadata.output != second.metadata.output and first.metadata.computed == second.metadata.computed


def test_the_goal_table_of_a_committed_report():
    from pathlib import Path

    from experiments.cli.sequential import format_goal
    from experiments.sequential.evaluate import with_command

    path = Path(__file__).resolve().parents[1] / "results" / "sequential_teleoperation.json"
    rep = SequentialReport.load(path)
    lines = format_goal(rep).splitlines()
    assert lines[0].startswith("mode teleoperation:")
    assert len(lines) == 1 + len(rep.results.goal) + len(rep.results.adaptive)
    assert with_command(rep, "raven2-twin sequential x").to_json()["command"] == "raven2-twin sequential x"
    assert with_command(rep, "x").results == rep.results


def test_bad_configurations_are_refused():
    with pytest.raises(ValueError, match="mode"):
        SequentialConfig(mode="remote")
    with pytest.raises(ValueError, match="not a window detector"):
        SequentialConfig(detectors=("slow_path",))
    with pytest.raises(ValueError, match="not a full-rate detector"):
        SequentialConfig(full_rate=("tracking",))
    with pytest.raises(ValueError, match="add control_law"):
        SequentialConfig(detectors=("tracking",), full_rate=("control_law_rows",))
    with pytest.raises(ValueError, match="patterns"):
        SequentialConfig(patterns=("noise",))
    with pytest.raises(ValueError, match="points"):
        SequentialConfig(points=("D",))


def test_command_line_refuses_bad_input(tmp_path):
    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "experiments.cli", "sequential", *args], capture_output=True,
                              text=True)

    r = run("--json", str(tmp_path / "r.json"), "--magnitudes-deg", "1,x", "--out", str(tmp_path))
    assert r.returncode == 2 and "magnitudes" in r.stderr
    r = run("--json", str(tmp_path / "r.json"), "--adaptive-seconds", "7200", "--out", str(tmp_path))
    assert r.returncode == 2 and "3600" in r.stderr
    r = run("--json", str(tmp_path / "r.json"), "--detectors", "nonsense", "--out", str(tmp_path))
    assert r.returncode == 2 and "nonsense" in r.stderr
    r = run("--json", str(tmp_path / "r.json"), "--full-rate", "tracking", "--out", str(tmp_path))
    assert r.returncode == 2 and "not a full-rate detector" in r.stderr
    r = run("--json", str(tmp_path / "r.json"), "--detectors", "tracking", "--full-rate", "control_law_rows", "--out",
            str(tmp_path))
    assert r.returncode == 2 and "add control_law" in r.stderr
    assert not (tmp_path / "r.json").exists()


def test_alarm_counts_on_a_grid_equal_the_reference_count():
    from detectors.sequential import alarm_counts, count_alarms

    z = np.random.default_rng(3).normal(0.3, 1.0, 2000)
    grid = np.geomspace(0.1, 40.0, 37)
    assert alarm_counts(z, grid).tolist() == [count_alarms([z], h) for h in grid]


def test_threshold_spread_is_narrow_on_stationary_streams_and_flags_a_drifting_pool():
    from detectors.sequential import threshold_spread

    rng = np.random.default_rng(0)
    rate = 100.0  # rows/s: 2400 decisions per hour
    streams = [rng.normal(0.0, 1.0, 100) for _ in range(720)]  # 30 h in 150 s streams
    cal, meas = streams[::3], [z for i, z in enumerate(streams) if i % 3]
    flat = {r["budget_per_h"]: r for r in threshold_spread(cal, meas, (20.0, 1.0), rate, resplits=60)}
    assert 0.6 * 20 < flat[20.0]["rate_per_h"]["q50"] < 1.6 * 20
    assert flat[20.0]["rate_per_h"]["q95"] < 2 * 20
    assert flat[1.0]["rate_per_h"]["q05"] <= flat[1.0]["rate_per_h"]["q50"] <= flat[1.0]["rate_per_h"]["q95"]
    # a pool in which a tenth of the streams run hotter: which hours set the threshold now matters
    hot = [z + (1.2 if i % 10 == 0 else 0.0) for i, z in enumerate(streams)]
    cal_h, meas_h = hot[::3], [z for i, z in enumerate(hot) if i % 3]
    wide = {r["budget_per_h"]: r for r in threshold_spread(cal_h, meas_h, (20.0,), rate, resplits=60)}
    width = lambda r: r["rate_per_h"]["q95"] / r["rate_per_h"]["q05"]  # noqa: E731
    assert width(wide[20.0]) > width(flat[20.0])
    none = threshold_spread(cal[:10], meas, (1.0,), rate, resplits=5)[0]
    assert none["resplits"] == 0 and none["rate_per_h"] is None  # 10 streams (0.4 h) allow no alarm at 1/h


def test_rates_by_condition_split_the_measured_rate_by_procedure_type():
    from detectors.sequential import sequential_budget
    from experiments.campaign.hours import HoursManifest, Lane
    from experiments.records import plain_budget
    from experiments.sequential.evaluate import _conditions, _rates_by_condition
    from experiments.sequential.inputs import lane_conditions

    rng = np.random.default_rng(1)
    lanes = [Lane(i, "unloaded", gen, i + 1, 1500.0, name)
             for i, (name, gen) in enumerate([(n, g) for n in ("calibration", "measurement") for g in ("teleop", "sweep")])]
    manifest = HoursManifest(files=[], decisions={}, row_rate_hz=100.0, decisions_per_hour=2400.0, hours={}, lanes=lanes,
                             segment_s=1500.0, stream_s=None)
    n = 1000  # windows per lane (1.5 s each at 100 rows/s)
    session, t_start, split, z = [], [], [], []
    for ln in lanes:  # the teleop lanes run hotter than the sweep lanes
        session += [ln.name] * n
        t_start += list(1.5 * np.arange(n))
        split += [ln.split] * n
        z += list(rng.normal(0.6 if ln.generator == "teleop" else -0.6, 1.0, n))
    session, t_start, split, z = map(np.array, (session, t_start, split, z))
    cal = [z[session == ln.name] for ln in lanes if ln.split == "calibration"]
    meas = [z[session == ln.name] for ln in lanes if ln.split == "measurement"]
    budget = sequential_budget(cal, meas, 20.0, 100.0)
    budget = plain_budget(budget)
    by = _rates_by_condition(_conditions(lane_conditions(manifest), session), session, t_start, split, z, [budget], 100.0)
    assert set(by) == {"teleop/unloaded", "sweep/unloaded"}
    hot, cold = by["teleop/unloaded"][0], by["sweep/unloaded"][0]
    assert hot.hours == cold.hours == n / 2400
    assert hot.alarms + cold.alarms == budget.exceedances  # the pooled rate splits into the two
    assert budget.rate_per_h is not None
    assert hot.rate_per_h > 1.5 * budget.rate_per_h > 0 and cold.rate_per_h < 0.5 * budget.rate_per_h


def test_the_command_writes_the_report_it_was_given_with_its_command_line(tmp_path, monkeypatch, capsys):
    """``raven2-twin sequential`` writes run_sequential's report, with the command line as metadata, and
    the file reads back into the same report (run_sequential replaced by a committed report's)."""
    import argparse
    from pathlib import Path

    import experiments.sequential as seq
    from experiments.cli import sequential as cli

    committed = SequentialReport.load(Path(__file__).resolve().parents[1] / "results" / "sequential_autonomous.json")
    given = SequentialReport.from_json({**committed.to_json(), "command": None, "schema_version": SCHEMA_VERSION})
    monkeypatch.setattr(seq, "run_sequential", lambda cfg, out, **kw: given)
    parser = argparse.ArgumentParser()
    cli.add_parser(parser.add_subparsers())
    args = parser.parse_args(["sequential", "--mode", "autonomous", "--json", str(tmp_path / "r.json"),
                              "--out", str(tmp_path / "out")])
    assert cli.run(args) == 0
    written = SequentialReport.load(tmp_path / "r.json")
    assert written.results == given.results and written.schema_version == SCHEMA_VERSION
    assert written.metadata.command is not None and written.metadata.command.startswith("raven2-twin sequential")
    assert capsys.readouterr().out.splitlines()[0].startswith("mode autonomous:")
