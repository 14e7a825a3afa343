"""The paper's analytic construction and the cross-check against the twin's propagated floors."""

from __future__ import annotations

import argparse
import functools
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from tiny import TINY_CROSSCHECK

from experiments.campaign import load_session, save_session, twin_sessions
from experiments.campaign.runner import Stages
from experiments.cli import crosscheck as crosscheck_cmd
from experiments.cli import report as report_cmd
from experiments.crosscheck import (
    CrosscheckReport,
    floor_from_curve,
    identify_model,
    ratio_of,
    run_crosscheck,
    training_logs,
    twin_analytic_session,
)
from experiments.records import Bound, Floor, RatioKind
from twin.analytic import AnalyticModel, JointModel, analytic_offsets, held, window_rows
from twin.commands import teleop
from twin.injection import Injection
from twin.logformat import write_log
from twin.params import TwinParams
from twin.telemetry import resample_hold
from twin.trial import run_trials

TINY = TINY_CROSSCHECK
MODEL = AnalyticModel(100.0, {0: JointModel((0.5,), (0.5,), 2, 1e-3)})


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("xc")


@functools.cache
def crosscheck(root: str) -> CrosscheckReport:
    return run_crosscheck(TINY, root)


def test_analytic_offsets_follow_the_papers_construction():
    rows = np.arange(146) / 100.0
    a = Injection("A", "step", 0, 0.01, onset=0.2)
    dq, dqd, dtau = analytic_offsets(a, MODEL, rows, rows)
    first = int(np.argmax(rows >= 0.2))
    assert np.all(dqd[first:] == 0.01) and np.all(dqd[:first] == 0) and np.all(dtau == 0)
    assert np.all(dq[: first + 2] == 0) and dq[first + 2] == pytest.approx(0.005)  # the ARX's delay of 2 rows
    assert dq[-1] == pytest.approx(0.01 * MODEL.joint(0).dc_gain, rel=1e-6)  # from rest to its DC gain
    b = Injection("B", "step", 0, 2.0, onset=0.2)
    dq, dqd, dtau = analytic_offsets(b, MODEL, rows, rows)
    frames = dq[::5]
    growth = np.diff(frames)[first // 5 + 1:]
    np.testing.assert_allclose(growth, 2.0 * 1e-3)  # uncompensated: a constant rise per frame
    assert np.all(dqd == 0) and dtau[-1] == 2.0
    c = Injection("C", "ramp", 0, 0.02, onset=0.2, end=1.0)
    dq, dqd, dtau = analytic_offsets(c, MODEL, rows, rows)
    np.testing.assert_allclose(dq, c.profile(rows))
    with pytest.raises(ValueError, match="C-loop"):
        analytic_offsets(replace(c, point="C-loop"), MODEL, rows, rows)
    with pytest.raises(ValueError, match="joint 2 was not identified"):
        analytic_offsets(Injection("A", "step", 1, 0.01, onset=0.2), MODEL, rows, rows)


def test_held_samples_the_latest_grid_value():
    grid = np.arange(10) / 1000.0
    np.testing.assert_allclose(held(np.arange(10.0), grid, [-0.001, 0.0, 0.0025, 0.02]), [0.0, 0.0, 2.0, 9.0])
    np.testing.assert_allclose(window_rows(10, 100.0)[:2], [0.10, 0.11])


def test_floor_from_curve_and_ratio_kinds():
    assert floor_from_curve([[0.01, 0.5], [0.02, 0.95], [0.04, 1.0]]) == (pytest.approx(0.01 * 2 ** (0.4 / 0.45)), "=")
    # 10x between levels is a jump on the realised axis, but not where the grid itself steps by 10x
    assert floor_from_curve([[0.01, 0.5], [0.1, 0.95], [1.0, 1.0]]) == (0.01, "in jump")
    assert floor_from_curve([[0.01, 0.5], [0.1, 0.95], [1.0, 1.0]], magnitudes=[0.01, 0.1, 1.0]) == (
        pytest.approx(10 ** (-2 + 0.4 / 0.45)), "=")
    assert floor_from_curve([[0.01, 0.95], [0.1, 1.0]]) == (0.01, "<=")
    assert floor_from_curve([[0.01, 0.5], [0.1, 0.6]]) == (None, ">")
    assert floor_from_curve([[0.01, 0.5], [0.02, 0.95], [0.04, 0.85], [0.08, 0.97]])[0] > 0.04  # the sustained crossing
    ok = Floor(Bound.EXACT, nominal_deg=0.4, deg=0.2)
    assert ratio_of(ok, replace(ok, deg=0.1)) == (pytest.approx(2.0), RatioKind.EXACT)
    assert ratio_of(ok, replace(ok, nominal_deg=0.8), "nominal_deg") == (pytest.approx(0.5), RatioKind.EXACT)
    assert ratio_of(replace(ok, bound=Bound.AT_MOST), ok)[1] is RatioKind.AT_MOST
    assert ratio_of(ok, replace(ok, bound=Bound.AT_MOST))[1] is RatioKind.AT_LEAST
    above = Floor(Bound.ABOVE, nominal_deg=1.0, deg=None)
    assert ratio_of(above, ok) == (None, RatioKind.TWIN_NONE)
    assert ratio_of(ok, above) == (None, RatioKind.ANALYTIC_NONE)
    assert ratio_of(above, above) == (None, RatioKind.UNDETERMINED)
    assert ratio_of(None, ok) == (None, RatioKind.UNDETERMINED)  # a row not evaluated has no floor to divide


def check_rederivable(doc: dict) -> int:
    """Every floor of a cross-check re-derives from its curve (realised and injected axes), every
    ratio from its two floors, and C's ratio is 1; returns the number of realised ratios checked."""
    keys = {"point", "pattern", "detector", "stream", "floor_analytic_deg", "floor_twin_deg", "ratio", "ci_analytic_deg",
            "ci_twin_deg"}
    checked = 0
    # a report written before the brackets (no floor "in jump" anywhere) interpolated across jumps
    brackets = '"in jump"' in json.dumps(doc)
    for r in doc["rows"]:
        assert keys <= set(r)
        for side in ("analytic", "twin"):  # every floor re-derives from its curve
            if r[side]["status"] == "ok":
                f, bound = floor_from_curve(r[side]["auc_curve"], magnitudes=r[side]["magnitudes_deg"])
                if bound == "in jump" and not brackets:
                    f, bound = floor_from_curve(r[side]["auc_curve"], magnitudes=r[side]["magnitudes_deg"], brackets=False)
                assert bound == r[f"floor_{side}_bound"]
                if f is not None:
                    assert f == pytest.approx(r[f"floor_{side}_deg"], rel=1e-6)
        if r["ratio"] is not None:
            checked += 1
            a_hi = r.get("floor_analytic_upper_deg", r["floor_analytic_deg"])
            assert r["ratio"] == pytest.approx(r["floor_twin_deg"] / a_hi, rel=1e-9)
            if r["ratio_kind"] == "bracket":
                t_hi = r.get("floor_twin_upper_deg", r["floor_twin_deg"])
                assert r["ratio_upper"] == pytest.approx(t_hi / r["floor_analytic_deg"], rel=1e-9)
        for side in ("analytic", "twin"):  # the injected-magnitude floors re-derive from the nominal curves
            c = r[side]
            if c["status"] == "ok" and c["floor_bound"] == "=":
                f, _ = floor_from_curve(list(zip(c["magnitudes_deg"], c["auc"])), magnitudes=c["magnitudes_deg"])
                assert f == pytest.approx(r[f"floor_{side}_nominal_deg"], rel=1e-6)
        if r["ratio_nominal"] is not None and r["ratio_nominal_kind"] == "=":
            assert r["ratio_nominal"] == pytest.approx(r["floor_twin_nominal_deg"] / r["floor_analytic_nominal_deg"])
        if r["point"] == "C" and r["ratio"] is not None:  # the same edit on both sides
            if r["ratio_kind"] == "bracket":  # both floors in the same jump: the bracket holds 1
                assert r["ratio"] <= 1.0 <= r["ratio_upper"]
            else:
                assert r["ratio"] == pytest.approx(1.0, abs=1e-6), r
    return checked


def test_crosscheck_on_the_twin(out_dir):
    report = crosscheck(str(out_dir))
    doc = report.to_json()
    assert CrosscheckReport.from_json(doc) == report  # the typed report round-trips
    assert json.loads((out_dir / f"eval-{report.results.campaign.keys['evaluation']}" / "crosscheck.json").read_text()) == doc
    assert all(isinstance(r.ratio_kind, RatioKind) and isinstance(r.ratio_nominal_kind, RatioKind) for r in report.rows)
    assert doc["kind"] == "crosscheck" and doc["points"] == ["A", "B", "C"]
    assert {r["point"] for r in doc["rows"]} == {"A", "B", "C"}  # C-loop has no analytic construction
    assert check_rederivable(doc) >= 5
    assert {e["point"] for e in doc["examples"]} == {"A", "B"}
    b = next(e for e in doc["examples"] if e["point"] == "B")
    # uncompensated, the analytic B outgrows the servo's realised deviation by the window's end
    assert b["analytic_deg"][-1] > 1.5 * b["twin_deg"][-1]
    assert doc["millimetres"]["twin_mm_per_deg_home"] == pytest.approx(1.43, abs=0.01)
    assert {c["point"] for c in doc["tables"]["coverage"]} == {"A", "B", "C"}
    assert len(doc["tables"]["patterns"]) == 3 and len(doc["tables"]["cmdstream"]) == 3


def test_analytic_c_windows_are_the_twins(out_dir):
    k = crosscheck(str(out_dir)).results.campaign.keys
    st = Stages(out_dir, k["sessions"], k["hours"], k["evaluation"])
    params = TwinParams.default()
    specs = twin_sessions(TINY)
    model, _ = identify_model(training_logs(TINY, specs, params, None), TINY.torque_logging)
    spec = next(s for s in specs if s.split == "test")
    sd = load_session(st.session(spec))
    an, _ = twin_analytic_session(TINY, spec, sd, params, model)
    twin_c = sd.injected.take(sd.injected.point == "C")
    an_c = an.injected.take(an.injected.point == "C")
    assert len(twin_c) == len(an_c) > 0
    np.testing.assert_allclose(an_c.x, twin_c.x, atol=2e-7)
    np.testing.assert_allclose(an_c.deviation_deg, twin_c.deviation_deg, rtol=1e-5)
    a_twin = sd.injected.take(sd.injected.point == "A")
    a_an = an.injected.take(an.injected.point == "A")
    assert not np.allclose(a_an.x, a_twin.x)  # the ARX is not the servo
    # stored windows that do not match the session's plan are refused
    tampered = replace(sd, injected=replace(sd.injected, magnitude=sd.injected.magnitude * 2))
    path = out_dir / "tampered.npz"
    save_session(path, tampered)
    with pytest.raises(ValueError, match="not its plan"):
        twin_analytic_session(TINY, spec, load_session(path), params, model)


def test_crosscheck_on_logs_laid_out_like_the_deposit(tmp_path):
    folder = tmp_path / "deposit" / "record_1_different_directions"
    for seed in (1, 2, 3, 4):
        tel = resample_hold(run_trials(teleop(4.0, seed=seed), [None], threads=2)[0].clean, TINY.log_rate_hz)
        write_log(folder / f"session{seed}.csv", tel)
    cfg = replace(TINY, detectors=("torque_motion", "tracking"), streams=("observation",), train_seeds=(1, 2),
                  validation_seeds=(), test_seeds=(4, 5))
    report = run_crosscheck(cfg, tmp_path / "out", data=tmp_path / "deposit")
    assert all(r.ratio_kind is RatioKind.NO_TWIN for r in report.rows)
    doc = report.to_json()
    assert CrosscheckReport.from_json(doc) == report
    assert doc["source"].startswith("logs under") and doc["points"] == ["A", "B", "C"]
    assert doc["rows"] and all(r["floor_twin_deg"] is None and r["ratio"] is None for r in doc["rows"])
    assert all("did not simulate" in r["ratio_kind"] for r in doc["rows"])
    rows = [r for r in doc["analytic_rows"] if r["status"] == "ok"]
    assert {r["point"] for r in rows} == {"A", "B", "C"}
    assert doc["model"]["row_rate_hz"] == pytest.approx(TINY.log_rate_hz, rel=0.01)


def test_crosscheck_and_report_commands(out_dir, tmp_path, capsys):
    first = crosscheck(str(out_dir))  # the module's run, whichever test (or worker) made it: the command resumes it
    cfg_path = TINY.dump(tmp_path / "tiny.json")
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    crosscheck_cmd.add_parser(sub)
    report_cmd.add_parser(sub)
    args = parser.parse_args(["crosscheck", "--config", str(cfg_path), "--json", str(tmp_path / "xc.json"),
                              "--out", str(out_dir), "--no-progress"])
    assert args.func(args) == 0
    doc = json.loads((tmp_path / "xc.json").read_text())
    assert doc["timings"]["mj_step_per_s"] > 1000
    report = CrosscheckReport.load(tmp_path / "xc.json")
    assert report.to_json() == doc
    assert report.results == first.results  # resumed: the same results
    assert report.metadata.resumed == ["analytic model"] and report.metadata.computed == []
    md = (tmp_path / "xc-report" / "report.md").read_text()
    assert "The paper's tables beside the twin's" in md and "millimetre" in md
    pngs = sorted(p.name for p in (tmp_path / "xc-report").glob("*.png"))
    assert any("examples" in p for p in pngs) and any("xc-observation" in p for p in pngs)
    for name in pngs:  # every figure the Markdown links exists, and every PNG is linked
        assert f"({name})" in md
    assert "Cross-check" in capsys.readouterr().out
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"hello": 1}))
    args = parser.parse_args(["report", str(bad), "--out", str(tmp_path / "r")])
    with pytest.raises(ValueError, match=r"bad\.json: not a floors, crosscheck or sequential report"):
        args.func(args)


def test_two_runs_of_one_configuration_give_the_same_results(out_dir, tmp_path):
    """A second run from scratch in another folder: every result equal, only the run's metadata differs."""
    first, second = crosscheck(str(out_dir)), run_crosscheck(TINY, tmp_path)
    assert second.metadata.computed == ["analytic model"] and second.metadata.campaign.output != first.metadata.campaign.output
    assert second.results == first.results


def test_the_committed_crosscheck_rederives():
    """results/crosscheck_full.json (the committed full run): every ratio from its two curves."""
    doc = json.loads((Path(__file__).resolve().parents[1] / "results" / "crosscheck_full.json").read_text())
    assert doc["campaign"]["config"]["name"] == "full"
    assert check_rederivable(doc) >= 10


def test_report_of_a_committed_sequential_run(tmp_path):
    """The report command reads a sequential report too: its tables and its adaptive figure."""
    from experiments.report import write_report

    src = Path(__file__).resolve().parents[1] / "results" / "sequential_teleoperation.json"
    md = write_report([src], tmp_path).read_text()
    doc = json.loads(src.read_text())
    assert "Caught before the physical tip moved 1 mm" in md and "The adaptive attacker" in md
    assert (tmp_path / "sequential_teleoperation-adaptive.png").is_file()
    assert md.count("\n| ") >= len(doc["goal"]) + len(doc["adaptive"])  # one table row per goal and adaptive entry
    spread = doc["sequential_budgets"]["sequential_cusum[tracking]"]["threshold_spread"][-1]["rate_per_h"]
    assert f"{spread['q50']:.3g} [{spread['q05']:.3g}, {spread['q95']:.3g}]" in md  # the re-splits column
    assert "Measured rate per procedure type" in md and "| sweep/500g |" in md
