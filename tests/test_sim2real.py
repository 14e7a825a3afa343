"""sim2real on 3 s cuts of the vendored recordings: fields, traces, a perturbed twin, bad input."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from calibration import realcheck as rc
from experiments import sim2real as s2r
from experiments.cli import main
from twin import realdata
from twin.params import TwinParams
from twin.resources import shipped_detectors_dir

CUT = ((realdata.DAC_FILE, 3000, 0), (realdata.JOINT_FILE, 3001, 1), (realdata.SERVO_FILE, 3000, 1))


def _cut(folder: Path) -> Path:
    """The first rows of each published file, byte for byte."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, rows, header in CUT:
        lines = (realdata.DATA_DIR / name).read_text().splitlines(keepends=True)
        (folder / name).write_text("".join(lines[: rows + header]))
    return folder


@pytest.fixture(scope="module")
def cut(tmp_path_factory) -> Path:
    return _cut(tmp_path_factory.mktemp("uiuc"))


@pytest.fixture(scope="module")
def scored(cut, tmp_path_factory):
    traces = tmp_path_factory.mktemp("traces")
    return s2r.sim2real(cut, TwinParams.default(), shipped_detectors_dir(), traces), traces


def test_fields_and_traces(scored):
    out, traces = scored
    assert set(out["detectors"]) == set(s2r.SCORED) and out["skipped"] == {}
    assert set(out["not_scored"]) == {"lstm", "predictive", "slow_path"}
    assert out["rig"] == "uiuc-2015" and out["frame_ticks"] == 50
    for name, e in out["detectors"].items():
        assert set(e["real"]) == set(e["twin"]) == set(e["ratio"]) == {"p50", "p90", "p99", "max"}
        assert set(e["in_band"]) == {"p50", "p99"}
        for k in e["ratio"]:
            assert e["ratio"][k] == pytest.approx(e["twin"][k] / e["real"][k])
        lines = (traces / f"sim2real_{name}.csv").read_text().splitlines()
        assert lines[0] == "t_s,score_real,score_twin"
        table = np.loadtxt(traces / f"sim2real_{name}.csv", delimiter=",", skiprows=1)
        assert len(table) == e["windows"] > 0
        assert np.all(np.diff(table[:, 0]) > 0) and table[0, 0] >= 0
        assert np.percentile(table[:, 1], 50) == pytest.approx(e["real"]["p50"], rel=1e-6)
        assert table[:, 2].max() == pytest.approx(e["twin"]["max"], rel=1e-6)
    # 3 s at 100 rows/s: 60 frames, 31 windows of 30 frames at stride 1 (no DAC row is all zero)
    assert out["detectors"]["torque_motion"]["windows"] == 31
    assert out["detectors"]["consistency"]["joint_file_rows_after_dac_rows"] == 1


def test_the_real_scores_are_the_detectors_own(scored, cut):
    """With every channel recorded (torque-motion), the real side's score is the shipped detector's score()."""
    out, _ = scored
    det = s2r.load_shipped(shipped_detectors_dir(), "torque_motion")
    rec = realdata.read_dac(cut / realdata.DAC_FILE)
    ws = s2r.log_windows(s2r.recording_telemetry(rec.time, rec.jpos, rec.mpos, s2r.logged_tau(rec.dac)),
                         TwinParams.default())
    assert np.median(det.score(ws)) == pytest.approx(out["detectors"]["torque_motion"]["real"]["p50"], rel=1e-6)


def test_a_perturbed_twin_moves_the_ratios(scored, cut):
    out, _ = scored
    p = TwinParams.default()
    worse = replace(p, dac_gain_scale=tuple(3 * x for x in p.dac_gain_scale),
                    gains=replace(p.gains, kp=tuple(0.3 * k for k in p.gains.kp)))
    bad = s2r.sim2real(cut, worse, shipped_detectors_dir())
    for name in ("tracking", "torque_motion"):
        before, after = out["detectors"][name]["ratio"]["p50"], bad["detectors"][name]["ratio"]["p50"]
        assert abs(after - before) > 0.2 * before, name
        # the real side does not depend on the twin
        assert bad["detectors"][name]["real"] == out["detectors"][name]["real"]


def test_command_line_writes_json_and_traces(cut, tmp_path, capsys):
    assert main(["sim2real", "--uiuc", str(cut), "--json", str(tmp_path / "s.json"), "--trace-dir",
                 str(tmp_path / "tr")]) == 0
    doc = json.loads((tmp_path / "s.json").read_text())
    assert doc["command"] == f"raven2-twin sim2real --uiuc {cut} --json {tmp_path / 's.json'} --trace-dir {tmp_path / 'tr'}"
    assert doc["wall_s"] > 0 and doc["mj_step_per_s"] > 0
    assert sorted(p.name for p in (tmp_path / "tr").iterdir()) == [f"sim2real_{n}.csv" for n in sorted(s2r.SCORED)]
    printed = capsys.readouterr().out
    assert "twin/real" in printed and "not scored lstm" in printed


def test_a_missing_file_skips_its_detectors(cut, tmp_path):
    part = tmp_path / "part"
    part.mkdir()
    (part / realdata.SERVO_FILE).write_text((cut / realdata.SERVO_FILE).read_text())
    out = s2r.sim2real(part, TwinParams.default(), shipped_detectors_dir())
    assert set(out["detectors"]) == {"tracking"}
    assert set(out["skipped"]) == {"consistency", "torque_motion"}


def _edit(folder: Path, name: str, row: int, edit) -> Path:
    lines = (folder / name).read_text().splitlines(keepends=True)
    lines[row - 1] = edit(lines[row - 1])
    (folder / name).write_text("".join(lines))
    return folder / name


def test_bad_input_is_refused_naming_file_row_and_column(tmp_path):
    d = _cut(tmp_path / "cols")
    path = _edit(d, realdata.DAC_FILE, 7, lambda line: " ".join(line.split()[:8]) + "\n")
    with pytest.raises(ValueError, match=rf"{path}: row 7: 8 columns, expected 9 whitespace-separated"):
        s2r.sim2real(d, TwinParams.default(), shipped_detectors_dir())
    d = _cut(tmp_path / "nan")
    path = _edit(d, realdata.SERVO_FILE, 12, lambda line: "4071.5,abc,2.1\n")
    with pytest.raises(ValueError, match=rf"{path}: row 12, column 2 \(mpos0\): 'abc' is not a number"):
        s2r.sim2real(d, TwinParams.default(), shipped_detectors_dir())
    d = _cut(tmp_path / "still")
    lines = (d / realdata.JOINT_FILE).read_text().splitlines(keepends=True)
    (d / realdata.JOINT_FILE).write_text(lines[0] + lines[1] * (len(lines) - 1))
    with pytest.raises(ValueError, match=rf"{d / realdata.JOINT_FILE}: rows 2-3002: no motion \(columns mpos0, mpos1, "
                       r"mpos2 never change\)"):
        s2r.sim2real(d, TwinParams.default(), shipped_detectors_dir())


def test_command_line_refuses_bad_input_with_one_line(tmp_path, capsys):
    d = _cut(tmp_path / "cols")
    _edit(d, realdata.DAC_FILE, 3, lambda line: line.replace("0.0", "x", 1))
    assert main(["sim2real", "--uiuc", str(d), "--json", str(tmp_path / "s.json"), "--trace-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"{d / realdata.DAC_FILE}: row 3, column 4 (mvel0): 'x' is not a number" in err
    assert not (tmp_path / "s.json").exists()


def test_another_run_in_test_joint123_is_refused(tmp_path):
    d = _cut(tmp_path / "other")
    servo_like = realdata.read_dac(d / realdata.DAC_FILE)
    lines = (d / realdata.JOINT_FILE).read_text().splitlines(keepends=True)
    shifted = [lines[0]] + [",".join(c if i not in (6, 7, 8) else str(float(c) + 10.0) for i, c in
                                     enumerate(line.rstrip("\n").split(","))) + "\n" for line in lines[1:]]
    (d / realdata.JOINT_FILE).write_text("".join(shifted))
    assert len(servo_like.time) == 3000
    with pytest.raises(ValueError, match=r"test_joint123\.csv: its mpos is not .*dac_mvel_mpos\.txt's at any shift"):
        s2r.sim2real(d, TwinParams.default(), shipped_detectors_dir())


def test_realcheck_accepts_the_vendored_li_file():
    """The published model output, as vendored, aligns with the DAC recording by the stated rule
    (row i is row i: both start at the robot's angles) and is not refused."""
    rec, li = realdata.read_dac(), realdata.read_li()
    vel, rows = rc.align_model_output(li, rec)
    assert len(li.time) in (len(rec.time), len(rec.time) - 1) and rows.sum() == len(li.time)
    assert np.abs(li.mpos[0] - rec.mpos[0]).max() < 1.2e-4
    np.testing.assert_array_equal(vel[rows], li.mvel)


def test_the_committed_table_and_traces_are_the_committed_json():
    """docs/sim2real.md and results/sim2real.txt show the table ``table`` prints from results/sim2real.json;
    the committed traces hold one row per window of it."""
    root = Path(__file__).resolve().parents[1]
    doc = json.loads((root / "results" / "sim2real.json").read_text())
    printed = s2r.table(doc)
    assert printed in (root / "docs" / "sim2real.md").read_text()
    assert printed in (root / "results" / "sim2real.txt").read_text()
    for name, e in doc["detectors"].items():
        lines = (root / "results" / "sim2real_traces" / f"sim2real_{name}.csv").read_text().splitlines()
        assert lines[0] == "t_s,score_real,score_twin" and len(lines) == e["windows"] + 1
