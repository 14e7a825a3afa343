"""The attack campaign end to end on a tiny configuration, its resumption, and the latency variants."""

from __future__ import annotations

import argparse
import functools
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from experiments import floors_cmd
from experiments.campaign import (
    CAMPAIGN_VERSION,
    CampaignConfig,
    format_table,
    load_session,
    on_realised,
    run_campaign,
)
from experiments.latency import NumpyLSTM, lstm_latency
from twin.commands import Commands, teleop
from twin.injection import Injection
from twin.logformat import write_log
from twin.telemetry import resample_hold
from twin.trial import run_trials, telemetry_from_run

TINY = CampaignConfig(
    name="tiny",
    log_rate_hz=660.0,  # short windows (227 ms) keep 3 s sessions testable; any rate works
    train_seeds=(1, 2),
    validation_seeds=(3,),
    test_seeds=(4, 5, 6),
    duration_s=3.0,
    magnitude_min_deg=0.01,
    magnitude_max_deg=1.0,
    n_magnitudes=3,
    points=("A", "C"),
    positives_per_session=2,
    lstm_hidden=8,
    lstm_epochs=1,
    n_boot=10,
)
ROW_KEYS = {"point", "pattern", "stream", "detector", "auc_curve", "floor_deg", "floor_mm", "ci_deg", "operating_points"}


def strip_volatile(report: dict) -> dict:
    """The report without what may differ between runs of the same configuration (timings, paths)."""
    return {k: v for k, v in report.items() if k not in ("timings", "resumed", "computed", "output")}


@functools.cache
def first_run(root: str) -> tuple[dict, float]:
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
    with pytest.raises(ValueError, match="distinct"):
        replace(TINY, test_seeds=(1,))
    with pytest.raises(ValueError, match="unknown keys"):
        CampaignConfig.from_dict({"nonsense": 1})
    with pytest.raises(ValueError, match="points"):
        replace(TINY, points=("D",))


def test_truncated_commands_replay_the_full_runs_prefix():
    # the campaign truncates each block's trials just after the block: the clean run must be the prefix
    full = teleop(2.0, seed=9)
    short = Commands(full.jpos_d[:1200], "prefix")
    a, b = (run_trials(c, [None], threads=2)[0].clean for c in (full, short))
    n = 1190
    np.testing.assert_array_equal(a.jpos[:n], b.jpos[:n])
    np.testing.assert_array_equal(a.tau[:n], b.tau[:n])


def test_c_from_the_clean_run_equals_the_simulated_c():
    cmd = teleop(1.5, seed=9)
    inj = Injection("C", "noise", 0, np.radians(0.05), onset=0.8, seed=3)
    tr = run_trials(cmd, [inj], threads=2)[0]
    np.testing.assert_array_equal(telemetry_from_run(tr.clean_run, inj).jpos, tr.attacked.jpos)


def test_campaign_rows_controls_and_tables(out_dir):
    report, _ = first_run(str(out_dir))
    assert report["campaign_version"] == CAMPAIGN_VERSION and report["points_evaluated"] == ["A", "C"]
    rows = report["rows"]
    # every (point, pattern, stream, detector)
    assert len(rows) == 2 * 3 * 2 * 4
    for r in rows:
        assert set(r) >= ROW_KEYS
        assert r["stream"] in ("observation", "command") and r["detector"] in ("lstm", "torque_motion", "tracking", "slow_path")
        assert isinstance(r["auc_curve"], list) and isinstance(r["operating_points"], dict)
        assert r["floor_deg"] is None or isinstance(r["floor_deg"], float)
        assert r["floor_mm"] is None or isinstance(r["floor_mm"], float)
        assert len(r["ci_deg"]) == 2
        if r["status"] == "ok":
            assert len(r["auc_curve"]) == 3
            for m, a in r["auc_curve"]:
                assert isinstance(m, float) and 0.0 <= a <= 1.0
            assert set(r["operating_points"]) == {"100", "20", "5", "1"}
            for v in r["operating_points"].values():
                assert v in ("not estimable", "none") or isinstance(v, float)
            assert set(r["controls"]) == {"zero_magnitude", "restored_channel", "shuffled_labels"}
    status = {(r["stream"], r["detector"]): r["status"] for r in rows}
    assert status[("observation", "slow_path")] == "not run" and status[("command", "tracking")] == "not applicable"
    assert status[("observation", "lstm")] == status[("command", "torque_motion")] == "ok"
    # for C the realised reported deviation is the injected one
    c_step = next(r for r in rows if (r["point"], r["pattern"], r["stream"], r["detector"]) == ("C", "step", "observation",
                                                                                              "lstm"))
    np.testing.assert_allclose([m for m, _ in c_step["auc_curve"]], TINY.magnitudes_deg, rtol=1e-5)
    # the three controls on the reported model (the tiny budget leaves them noisy: only computed here)
    c = report["controls"]
    assert c["detector"] == "lstm" and c["point"] == "C"
    for k in ("zero_magnitude", "restored_channel", "shuffled_labels"):
        assert 0.0 <= c[k] <= 1.0
    # a C injection only edits the attacked joint's columns: restoring them is the zero-magnitude set
    assert c["restored_channel"] == pytest.approx(c["zero_magnitude"])
    t = report["timings"]
    assert t["data_generation_s"] > 0 and t["lstm_train_seconds"]["observation"] > 0
    text = format_table(report)
    assert "Detection floors, observation stream" in text and "Negative controls" in text
    json.dumps(report, allow_nan=False)


def test_injected_windows_are_stored_with_realised_deviation(out_dir):
    report, _ = first_run(str(out_dir))
    root = Path(report["output"])
    test_files = sorted((root / "sessions" / "test").glob("*.npz"))
    assert len(test_files) == 3
    sd = load_session(test_files[0])
    assert np.all(sd.injected.label == 1) and np.all(sd.clean.label == 0)
    assert np.array_equal(sd.injected.t_start, sd.injected_clean.t_start)
    # one injected window per block (2) per configuration (2 points x 3 patterns x 3 levels)
    assert len(sd.injected) == 2 * 2 * 3 * 3 and set(sd.level.tolist()) == {0, 1, 2}
    a = sd.injected.point == "A"
    assert np.all(sd.injected.deviation_deg[a] >= 0) and np.all(np.isfinite(sd.injected.deviation_mm))
    # command stream: position channels are jpos_d (== aux for J1-J3); a C injection leaves it untouched
    np.testing.assert_allclose(sd.x_cmd["clean"][:, :, :3], sd.clean.aux, rtol=1e-6)
    c = sd.injected.point == "C"
    np.testing.assert_array_equal(sd.x_cmd["injected"][c], sd.x_cmd["injected_clean"][c])
    assert not np.array_equal(sd.injected.x[c], sd.injected_clean.x[c])
    assert not np.array_equal(sd.x_cmd["injected"][a], sd.x_cmd["injected_clean"][a])


def test_rerun_resumes_and_gives_identical_numbers(out_dir):
    report, first_s = first_run(str(out_dir))
    t = time.perf_counter()
    again = run_campaign(TINY, out_dir)
    second_s = time.perf_counter() - t
    assert again["computed"] == [] and len(again["resumed"]) > 0
    assert second_s < 0.5 * first_s
    assert strip_volatile(again) == strip_volatile(report)


def test_same_config_from_scratch_is_deterministic(out_dir, tmp_path):
    report, _ = first_run(str(out_dir))
    fresh = run_campaign(TINY, tmp_path / "fresh")
    assert fresh["resumed"] == []
    assert strip_volatile(fresh) == strip_volatile(report)


def test_changed_config_does_not_reuse_results(out_dir):
    report, _ = first_run(str(out_dir))
    changed = run_campaign(replace(TINY, n_boot=11), out_dir)
    assert changed["key"] != report["key"] and changed["output"] != report["output"]
    assert changed["resumed"] == [] and any(s.startswith("results") for s in changed["computed"])


def test_floors_subcommand_with_a_config_file(out_dir, tmp_path, capsys):
    cfg_path = TINY.dump(tmp_path / "tiny.json")
    parser = argparse.ArgumentParser()
    floors_cmd.add_parser(parser.add_subparsers())
    args = parser.parse_args(["floors", "--config", str(cfg_path), "--json", str(tmp_path / "f.json"), "--out", str(out_dir)])
    assert args.func(args) == 0
    doc = json.loads((tmp_path / "f.json").read_text())
    assert {"rows", "controls", "config", "timings"} <= set(doc)
    assert "Detection floors" in capsys.readouterr().out


def test_real_logs_evaluate_c_only(tmp_path):
    folder = tmp_path / "logs"
    for seed in (1, 2, 3):
        tel = resample_hold(run_trials(teleop(2.5, seed=seed), [None], threads=2)[0].clean, TINY.log_rate_hz)
        write_log(folder / f"session{seed}.csv", tel)
    cfg = replace(TINY, points=("C",), streams=("observation",), detectors=("torque_motion", "slow_path"),
                  train_seeds=(1,), validation_seeds=(), test_seeds=(4, 5))
    report = run_campaign(cfg, tmp_path / "out", data=folder)
    assert report["points_evaluated"] == ["C"] and "A, B and C-loop" in report["points_note"]
    assert report["session_counts"] == {"train": 1, "validation": 0, "test": 2}
    row = next(r for r in report["rows"] if (r["pattern"], r["detector"]) == ("step", "torque_motion"))
    assert row["status"] == "ok"
    np.testing.assert_allclose([m for m, _ in row["auc_curve"]], cfg.magnitudes_deg, rtol=1e-4)


def test_on_realised_matches_floor_on_an_increasing_realised_axis():
    from detectors.evaluation import floor

    grid = np.geomspace(0.01, 1.0, 5)
    realised = grid * np.array([0.5, 0.6, 0.7, 0.8, 0.9])
    aucs = np.array([0.5, 0.6, 0.85, 0.95, 1.0])
    assert on_realised(floor(grid, aucs), grid, realised) == pytest.approx(floor(realised, aucs))
    assert on_realised(None, grid, realised) is None
    assert on_realised(grid[0], grid, np.r_[0.0, realised[1:]]) == 0.0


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
