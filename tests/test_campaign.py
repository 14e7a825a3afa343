"""The attack campaign end to end on a tiny configuration: rows, alarm budgets on clean hours,
retrained controls, physical millimetres, stage keys and resumption; and the latency variants."""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from tiny import TINY

from detectors.registry import DETECTORS, REGISTRY
from experiments.benchmarks.latency import NumpyLSTM, lstm_latency
from experiments.campaign import (
    CAMPAIGN_VERSION,
    CampaignConfig,
    format_table,
    load_session,
    readme_table,
    run_campaign,
)
from experiments.campaign.hours import hour_lanes, load_manifest
from experiments.campaign.sessions import concat_runs
from experiments.cli import floors as floors_cmd
from experiments.records import CampaignReport
from twin.commands import Commands, teleop
from twin.injection import POINTS, Injection
from twin.logformat import write_log
from twin.model import Twin
from twin.params import TwinParams
from twin.replay import run_batched
from twin.telemetry import resample_hold
from twin.timebase import decisions_per_hour, window_seconds
from twin.transmission import motors_to_joints
from twin.trial import run_trials, telemetry_from_run

ROW_KEYS = {"point", "pattern", "stream", "detector", "auc_curve", "floor_deg", "floor_mm", "floor_mm_physical",
            "floor_bound", "floor_first_deg", "floor_first_bound", "ci_deg", "operating_points"}
OP_KEYS = {"budget_per_h", "threshold", "clean_decisions", "exceedances", "rate_per_h", "rate_ci", "estimable",
           "floor_deg", "floor_mm"}


@functools.cache
def first_run(root: str) -> tuple[CampaignReport, float]:
    t = time.perf_counter()
    report = run_campaign(TINY, root)
    return report, time.perf_counter() - t


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("campaign")


def test_config_round_trips_and_is_validated(tmp_path):
    for cfg in (CampaignConfig.quick(), CampaignConfig.full(), TINY):
        assert CampaignConfig.load(cfg.dump(tmp_path / f"{cfg.name}.json")) == cfg
    q = CampaignConfig.quick()
    assert len(q.magnitudes_deg) == 8 and q.magnitudes_deg[0] == pytest.approx(0.003) and q.magnitudes_deg[-1] == 1.0
    assert np.allclose(np.diff(np.log(q.magnitudes_deg)), np.log(q.magnitudes_deg[1] / q.magnitudes_deg[0]))
    full = CampaignConfig.preset("full")
    assert len(full.test_seeds) >= 12 and full.n_magnitudes >= 12 and full.points == POINTS and len(full.patterns) == 3
    assert full.measurement_hours * min(full.budgets_per_hour) >= 10  # >= 10 expected false alarms at 1/h
    with pytest.raises(ValueError, match="distinct"):
        replace(TINY, test_seeds=(1,))
    with pytest.raises(ValueError, match="unknown keys"):
        CampaignConfig.from_dict({"nonsense": 1})
    with pytest.raises(ValueError, match="points"):
        replace(TINY, points=("D",))
    with pytest.raises(ValueError, match="unknown options"):
        replace(TINY, detector_options={"lstm": {"epochs": 3}})
    with pytest.raises(ValueError, match="preset"):
        CampaignConfig.preset("huge")
    with pytest.raises(ValueError, match="must be whole milliseconds and divide"):
        replace(TINY, clean_chunk_s=7.0)


def test_continued_runs_reproduce_the_single_run():
    # the campaign cuts a session's clean run at every host window and starts the injected pieces
    # from the states there: the continued run must be the single run (to well under an encoder count)
    params = TwinParams.default()
    twin = Twin("500g", params, servo_in_engine=True)
    cmd = teleop(3.0, seed=9)
    whole = run_batched(twin, [(cmd, None)], threads=1)[0]
    cuts, runs, state = [0, 1000, 1777, cmd.n], [], None
    delay = params.gains.setpoint_delay_ticks
    for a, b in itertools.pairwise(cuts):
        seg = Commands(cmd.jpos_d[a:b], "piece")
        run = run_batched(twin, [(seg, None)], threads=1, settle_s=0.5 if a == 0 else 0.0,
                          start=None if a == 0 else [state], history=None if a == 0 else [cmd.jpos_d[a - delay - 1:a]])[0]
        runs.append(run)
        state = (run.final_state, run.creep)
    joined = concat_runs(runs, cuts[:-1])
    np.testing.assert_allclose(joined.time, whole.time, atol=1e-12)
    np.testing.assert_array_equal(joined.q_rotor[:1001], whole.q_rotor[:1001])  # identical up to the first cut
    # after a cut the runs drift apart by a perturbation's growth (the engine's continuation is not
    # bit-exact), well under the batched engine's 0.01 deg agreement with the reference loop
    dj = np.degrees(np.abs(motors_to_joints(joined.q_rotor) - motors_to_joints(whole.q_rotor)))[:, :3]
    assert dj.max() < 0.005


def test_c_from_the_clean_run_equals_the_simulated_c():
    cmd = teleop(1.5, seed=9)
    inj = Injection("C", "noise", 0, np.radians(0.05), onset=0.8, seed=3)
    tr = run_trials(cmd, [inj], threads=2)[0]
    np.testing.assert_array_equal(telemetry_from_run(tr.clean_run, inj).jpos, tr.attacked.jpos)
    clean = tr.clean
    np.testing.assert_array_equal(clean.jpos + inj.joint_offsets(clean.time), tr.attacked.jpos)  # what sessions.py does


def test_campaign_rows_budgets_controls_and_tables(out_dir):
    typed, _ = first_run(str(out_dir))
    report = typed.to_json()  # the JSON the campaign writes
    assert CampaignReport.from_json(report) == typed and json.loads((Path(typed.metadata.output) / "report.json")
                                                                   .read_text()) == report
    assert report["campaign_version"] == CAMPAIGN_VERSION and report["points_evaluated"] == ["A", "C", "C-loop"]
    rows = report["rows"]
    assert len(rows) == 3 * 3 * 2 * len(DETECTORS)  # every (point, pattern, stream, detector)
    for r in rows:
        assert set(r) >= ROW_KEYS
        if r["status"] == "ok":
            assert len(r["auc_curve"]) == 3 and all(0.0 <= a <= 1.0 for _, a in r["auc_curve"])
            assert r["floor_bound"] in ("=", "<=", ">", "in jump") and isinstance(r["floor_deg"], float)
            if r["floor_bound"] == "in jump":  # a bracket of two grid levels (docs/floors.md)
                assert r["floor_nominal_deg"] < r["floor_upper_nominal_deg"] and r["floor_deg"] != r["floor_upper_deg"]
            assert isinstance(r["floor_mm_physical"], float)
            assert [op["budget_per_h"] for op in r["operating_points"]] == [100, 20, 5, 1]
            for op in r["operating_points"]:
                assert set(op) >= OP_KEYS
            if r["point"] == "C":  # C edits only the log: nothing physical moves
                assert r["physical_mm_median"] == [0.0, 0.0, 0.0] and r["floor_mm_physical"] == 0.0
            if r["point"] == "C-loop":  # C-loop moves the arm
                assert min(r["physical_mm_median"]) > 0
            assert r["ci_deg"] == [None, None] and r["ci_sessions"] == 3  # fewer than 12 test sessions: no CI
    status = {(r["stream"], r["detector"]): r["status"] for r in rows}
    assert status[("observation", "slow_path")] == "not run" and status[("command", "tracking")] == "not applicable"
    assert status[("observation", "lstm")] == status[("command", "torque_motion")] == "ok"
    c_step = next(r for r in rows if (r["point"], r["pattern"], r["stream"], r["detector"]) == ("C", "step", "observation",
                                                                                              "lstm"))
    np.testing.assert_allclose([m for m, _ in c_step["auc_curve"]], TINY.magnitudes_deg, rtol=1e-5)
    # alarm budgets: 30 s of calibration and 60 s of measurement hours cannot support any budget
    hours = report["clean_hours"]
    dph = decisions_per_hour(660.0)
    assert hours["decisions"]["measurement"] <= 60 / window_seconds(660.0)
    for b in report["alarm_budgets"]["observation/torque_motion"]:
        assert b["clean_decisions"] == hours["decisions"]["measurement"]
        assert b["expected_exceedances"] == pytest.approx(b["budget_per_h"] / dph * b["clean_decisions"])
        assert not b["estimable"]
    # the controls: per detector on the observation stream, retrained where they say so
    c = report["controls"]
    assert set(c) == {n for n in DETECTORS if REGISTRY[n].scale == "window"}
    for cd in c.values():
        for k, retrained in (("zero_magnitude", True), ("shuffled_labels", True), ("restored_channel", False)):
            assert cd[k]["retrained"] is retrained and 0.0 <= cd[k]["auc"] <= 1.0 and len(cd[k]["ci"]) == 2
    info = report["detector_info"]["observation/lstm"]
    assert len(info["val_history"]) == info["epochs"] and info["stopped"] in ("early stopping", "max_epochs")
    text = format_table(typed)
    assert text == format_table(report)
    assert "Detection floors, observation stream" in text and "Negative controls" in text and "Alarm budgets" in text
    table = readme_table(typed)
    assert "| C-loop | step |" in table
    # the full-rate detectors run in sequential, not here: a line under the table, not columns of "not run"
    unrun = [d for d in TINY.detectors if REGISTRY[d].scale == "row"]
    assert unrun and not any(d in table.splitlines()[0] for d in unrun) and "not run" not in table.split("\n\n")[0]
    assert f"Not run on the observation stream: {', '.join(unrun)}" in table
    json.dumps(report, allow_nan=False)


def test_injected_windows_are_stored_with_realised_and_physical_deviation(out_dir):
    report, _ = first_run(str(out_dir))
    root = Path(report.metadata.output).parent / f"sessions-{report.keys.sessions}"
    test_files = sorted((root / "test").glob("*.npz"))
    assert len(test_files) == 3
    sd = load_session(test_files[0])
    assert np.all(sd.injected.label == 1) and np.all(sd.clean.label == 0)
    assert np.array_equal(sd.injected.t_start, sd.injected_clean.t_start)
    # no injected window's clean twin is among the negatives
    assert not set(np.round(sd.injected.t_start, 6)) & set(np.round(sd.clean.t_start, 6))
    # one injected window per block (2) per configuration (3 points x 3 patterns x 3 levels)
    assert len(sd.injected) == 2 * 3 * 3 * 3 and set(sd.level.tolist()) == {0, 1, 2}
    a = sd.injected.point == "A"
    assert np.all(sd.injected.deviation_deg[a] >= 0) and np.all(np.isfinite(sd.injected.deviation_mm))
    assert np.all(sd.physical_mm[sd.injected.point == "C"] == 0) and np.all(sd.physical_mm[a] > 0)
    # the clean twins come from the same state as the attacked pieces: A's desired pose before the onset agrees
    np.testing.assert_allclose(sd.injected.aux[:, 0], sd.injected_clean.aux[:, 0], atol=1e-9)
    np.testing.assert_allclose(sd.x_cmd["clean"][:, :, :3], sd.clean.aux[:, :, :3], rtol=1e-6)
    c = sd.injected.point == "C"
    np.testing.assert_array_equal(sd.x_cmd["injected"][c], sd.x_cmd["injected_clean"][c])
    assert not np.array_equal(sd.injected.x[c], sd.injected_clean.x[c])


def test_clean_hours_are_consecutive_decisions_of_every_lane(out_dir):
    report, _ = first_run(str(out_dir))
    root = Path(report.metadata.output).parent / f"hours-{report.keys.hours}"
    manifest = load_manifest(root)
    assert manifest.to_json() == json.loads((root / "manifest.json").read_text())
    assert manifest.lanes == hour_lanes(TINY)
    lanes = hour_lanes(TINY)
    # 30 s calibration and 60 s measurement in 15 s lanes: 2 + 4 lanes, each lane in one split
    assert [ln.split for ln in lanes] == ["calibration"] * 2 + ["measurement"] * 4
    assert len({ln.seed for ln in lanes}) == len(lanes) and all(ln.seconds == TINY.clean_segment_s for ln in lanes)
    win = window_seconds(660.0)
    per_segment = int((TINY.clean_segment_s - TINY.scored_from_s) // win)  # a segment's first 0.5 s is not scored
    for split, segments in (("calibration", 2), ("measurement", 4)):
        assert abs(manifest.decisions[split] - segments * per_segment) <= segments
    splits_of: dict[str, set[str]] = {}
    for name in manifest.files:
        z = np.load(root / name)
        for s, sp in zip(z["session"].tolist(), z["split"].tolist()):
            splits_of.setdefault(s, set()).add(sp)
    assert splits_of == {ln.name: {ln.split} for ln in lanes}  # no lane holds decisions of both splits
    z = np.load(root / manifest.files[0])
    first = z["session"] == z["session"][0]
    t = z["t_start"][first]
    assert np.allclose(np.diff(t), win, atol=1.5e-3) and t[0] >= TINY.scored_from_s


def test_calibration_and_measurement_lanes_are_disjoint_and_hold_the_same_mix():
    from experiments.campaign.hours import lane_plan

    for cfg in (CampaignConfig.full(), CampaignConfig.quick(), CampaignConfig.sequential("autonomous")):
        lanes = hour_lanes(cfg)
        _, counts = lane_plan(cfg)
        assert len({ln.seconds for ln in lanes}) == 1 and len({ln.seed for ln in lanes}) == len(lanes)
        mix = {s: sorted(ln.condition for ln in lanes if ln.split == s) for s in ("calibration", "measurement")}
        n = len(cfg.loads) * len(cfg.generators)
        for s, conds in mix.items():
            assert len(conds) == counts[s] and counts[s] % n == 0
            assert all(conds.count(c) == counts[s] // n for c in set(conds))  # every condition in equal shares
            assert counts[s] * lanes[0].seconds / 3600 >= cfg.hours_of(s)
    full = lane_plan(CampaignConfig.full())
    assert full == (8, {"calibration": 8, "measurement": 8})  # 80 min lanes, 10.67 h per split
    assert lane_plan(CampaignConfig.sequential())[0] * 600 == 3600  # an hour-long continuous stream per lane
    with pytest.raises(ValueError, match="clean_stream_s"):
        CampaignConfig(clean_stream_s=900.0)


def test_rerun_resumes_and_gives_identical_numbers(out_dir):
    report, first_s = first_run(str(out_dir))
    t = time.perf_counter()
    again = run_campaign(TINY, out_dir)
    second_s = time.perf_counter() - t
    assert again.metadata.computed == [] and len(again.metadata.resumed) > 0
    assert second_s < 0.5 * first_s
    assert again.results == report.results  # the run's times and stages are metadata: nothing to strip


def test_same_config_from_scratch_is_deterministic(out_dir, tmp_path):
    report, _ = first_run(str(out_dir))
    fresh = run_campaign(TINY, tmp_path / "fresh")
    assert fresh.metadata.resumed == []
    assert fresh.results == report.results
    assert fresh.to_json() != report.to_json()  # they differ in their metadata (times, the output folder)


def test_a_changed_bootstrap_count_reuses_every_simulated_session(out_dir):
    report, _ = first_run(str(out_dir))
    changed = run_campaign(replace(TINY, n_boot=11), out_dir)
    assert changed.keys.sessions == report.keys.sessions and changed.keys.hours == report.keys.hours
    assert changed.keys.evaluation != report.keys.evaluation
    assert not any(s.startswith(("session", "clean hours")) for s in changed.metadata.computed)
    assert any(s.startswith("results") for s in changed.metadata.computed)


def test_changed_twin_parameters_resimulate(out_dir):
    report, _ = first_run(str(out_dir))
    params = replace(TwinParams.default(), friction_scale=tuple(1.01 * f for f in TwinParams.default().friction_scale))
    from experiments.campaign.config import stage_key
    from experiments.campaign.runner import _provenance

    specs = []
    assert stage_key(TINY, "sessions", _provenance(None, specs, params)) != report.keys.sessions.split("-", 1)[1]
    assert stage_key(TINY, "hours", _provenance(None, specs, params)) != report.keys.hours.split("-", 1)[1]


def test_floors_subcommand_with_a_config_file(out_dir, tmp_path, capsys):
    cfg_path = TINY.dump(tmp_path / "tiny.json")
    parser = argparse.ArgumentParser()
    floors_cmd.add_parser(parser.add_subparsers())
    args = parser.parse_args(["floors", "--config", str(cfg_path), "--json", str(tmp_path / "f.json"), "--out", str(out_dir),
                              "--progress"])
    assert args.func(args) == 0
    doc = json.loads((tmp_path / "f.json").read_text())
    assert {"rows", "controls", "config", "timings", "alarm_budgets"} <= set(doc)
    assert doc["timings"]["mj_step_per_s"] > 1000  # the raw physics rate, measured in the same run
    out = capsys.readouterr()
    assert "Detection floors" in out.out
    assert "sessions: 100%" in out.err and "6/6" in out.err  # a progress bar with counts


def test_real_logs_evaluate_c_only(tmp_path):
    folder = tmp_path / "logs"
    for seed in (1, 2, 3):
        tel = resample_hold(run_trials(teleop(2.5, seed=seed), [None], threads=2)[0].clean, TINY.log_rate_hz)
        write_log(folder / f"session{seed}.csv", tel)
    cfg = replace(TINY, points=("C",), streams=("observation",), detectors=("torque_motion", "slow_path"),
                  train_seeds=(1,), validation_seeds=(), test_seeds=(4, 5))
    report = run_campaign(cfg, tmp_path / "out", data=folder).results
    assert report.points_evaluated == ["C"] and "A, B and C-loop" in report.points_note
    assert report.session_counts == {"train": 1, "validation": 0, "test": 2}
    row = next(r for r in report.rows if (r.pattern, r.detector) == ("step", "torque_motion"))
    assert row.evaluated and report.clean_hours is None and report.keys.hours is None
    assert not any(op.estimable for op in row.operating_points)
    np.testing.assert_allclose([m for m, _ in row.auc_curve], cfg.magnitudes_deg, rtol=1e-4)


def test_latency_variants_agree_with_eager():
    out = lstm_latency(n_calls=5, warmup=1, hidden=16)
    assert out["n_calls"] == 5 and out["threads"] == 1 and out["eager"]["p50_ms"] > 0
    for name in ("torchscript", "numpy_fused"):
        v = out["variants"][name]
        assert v["allclose"] and v["max_abs_diff"] <= 1e-5 and v["p50_ms"] > 0
    assert out["fastest"] in out["variants"]


def test_numpy_lstm_matches_torch_on_a_trained_shape():
    import torch

    from detectors.lstm import TwoHeadLSTM

    torch.manual_seed(1)
    net = TwoHeadLSTM(19, 64, 2).eval()
    x = np.random.default_rng(2).standard_normal((30, 19)).astype(np.float32) * 3
    with torch.no_grad():
        logit, disp = net(torch.from_numpy(x)[None])
    got_logit, got_disp = NumpyLSTM(net)(x)
    assert got_logit == pytest.approx(float(logit[0]), abs=1e-5)
    np.testing.assert_allclose(got_disp, disp[0].numpy(), atol=1e-5)


def test_clean_hour_rows_are_the_resampled_telemetry():
    from experiments.campaign.hours import logged_rows

    run = run_batched(Twin("unloaded", TwinParams.default(), servo_in_engine=True), [(teleop(1.3, seed=2), None)], threads=1)[0]
    tick0 = 61_000  # a chunk starting 61 s into its lane
    full = telemetry_from_run(run)
    want = resample_hold(replace(full, time=full.time + tick0 / 1000.0), 176.5, origin=0.0)
    got = logged_rows(run, tick0, 176.5, "execution")
    for name in ("time", "jpos", "jpos_d", "mpos", "mpos_d", "mvel", "jvel", "tau", "dac", "enc", "tip"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    assert np.abs(got.mvel).max() > 0  # the arm moves: the velocities are the controller's, not zero
