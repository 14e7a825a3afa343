"""Issue 14: a fast, strict, self-explaining command line.

Start-up without heavy imports, absurd inputs refused with exit 2 and a message, inspect's exit
status on a failed check, strict JSON, the cache kept away from the input's folder, and the
default sweep identifiable on all three joints.
"""

import argparse
import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments import cli
from experiments.cli import HEAVY_MODULES, SUBCOMMANDS, build_parser, main, source_constant
from experiments.jsonio import json_text
from twin.commands import RECORDED_HIGH, RECORDED_LOW, SPEED_LOW, sweep
from twin.kinematics import HOME

REPO = Path(__file__).resolve().parents[1]
#: Subcommand modules of this project's command line (realcheck belongs to another module's owner).
OWN = [name for name in SUBCOMMANDS if name != "realcheck"]


@pytest.fixture(autouse=True)
def _cache_in_tmp(tmp_path, monkeypatch):
    """Keep every read cache of these tests in the test's own folder."""
    monkeypatch.setenv("RAVEN2_TWIN_CACHE_DIR", str(tmp_path / "user-cache"))


def strict_json(text: str):
    """json.loads that refuses NaN and Infinity (what strict parsers do)."""
    def refuse(token: str):
        raise ValueError(f"non-standard JSON constant {token}")

    return json.loads(text, parse_constant=refuse)


# ------------------------------------------------------------------------------- fast start


_PROBE = """
import sys, io, contextlib
from experiments.cli import main
try:
    with contextlib.redirect_stdout(io.StringIO()):
        main(sys.argv[1:])
except SystemExit as exc:
    assert exc.code == 0, exc.code
print(",".join(m for m in {heavy!r} if m in sys.modules))
"""


@pytest.mark.parametrize("command", [None, *SUBCOMMANDS])
def test_help_imports_nothing_heavy(command):
    argv = ([command] if command else []) + ["--help"]
    out = subprocess.run([sys.executable, "-c", _PROBE.format(heavy=HEAVY_MODULES), *argv], cwd=REPO,
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"{' '.join(argv)} imported {out.stdout.strip()}"


def test_top_level_help_is_under_a_second():
    from experiments.benchmarks.throughput import cli_help_seconds

    figures = cli_help_seconds(repeats=3)
    assert figures["cli_help_s"] < 1.0 and figures["cli_simulate_help_s"] < 1.0


def test_defaults_read_from_source_are_the_modules_values():
    from calibration import fit
    from experiments.cli import calibrate as calibrate_cmd
    from experiments.cli import inspect as inspect_cmd
    from experiments.cli import session as session_cmd
    from experiments.cli import simulate as simulate_cmd
    from twin import commands, logformat, session, trial

    assert simulate_cmd.ENGINES == trial.ENGINES
    assert tuple(fit.HYPOTHESES) == calibrate_cmd.HYPOTHESIS_NAMES
    assert calibrate_cmd.OPTIMIZERS == fit.OPTIMIZERS
    assert calibrate_cmd.TREMOR_DEG == commands.TREMOR_DEG
    assert tuple(session.GENERATORS) == session_cmd.GENERATORS
    assert inspect_cmd.MAX_GAP_S == logformat.MAX_GAP_S
    with pytest.raises(LookupError):
        source_constant("twin.commands", "sweep")  # a function, not a literal: refused, not guessed


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def test_every_option_has_help_with_no_markup_and_the_registry_help_is_the_modules():
    parser = build_parser(every=True)
    listed = {a.dest: a.help for a in parser._subparsers._group_actions[0]._choices_actions}
    for name, sub in _subparsers(parser).items():
        if name in OWN:
            assert listed[name] == SUBCOMMANDS[name][1]
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            assert action.help and action.help != argparse.SUPPRESS, f"{name} {action.option_strings or action.dest}"
        text = sub.format_help()
        assert "``" not in text and ":func:" not in text, name


def test_floors_help_states_the_cost_of_each_preset(capsys):
    with pytest.raises(SystemExit):
        main(["floors", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    # each preset's measured wall time, memory and the commit it was measured on
    assert re.search(r"--quick: \d+ min \d+ s wall, peak resident memory [\d.]+ GB .*commit [0-9a-f]{7}", text)
    assert re.search(r"Full preset \(the default\): [\d.]+ min of campaign, peak resident memory [\d.]+ GB", text)


# ------------------------------------------------------------------------------- strict inputs


@pytest.mark.parametrize(
    ("args", "messages"),
    [
        (["--inject", "B", "--magnitude-deg", "200"], ["e-stop level of 20000 counts", "expected at most"]),
        (["--inject", "B", "--magnitude-nm", "6"], ["e-stop", "Nm"]),
        (["--inject", "A", "--magnitude-deg", "80"], ["outside its software limits", "[0, 90] deg"]),
        (["--inject", "C", "--joint", "3", "--magnitude-mm", "500"], ["outside its software limits", "mm"]),
        (["--magnitude-deg", "0.5"], ["--magnitude-deg without --inject would do nothing"]),
        (["--pattern", "ramp", "--onset", "1"], ["--pattern, --onset without --inject"]),
        (["--inject", "A", "--magnitude-deg", "0.1", "--ramp-end", "2"], ["--ramp-end is for --pattern ramp"]),
        (["--inject", "A", "--pattern", "ramp", "--magnitude-deg", "0.1", "--onset", "1", "--ramp-end", "0.5"],
         ["--ramp-end 0.5 s must lie after the onset"]),
        (["--log-rate", "0"], ["--log-rate"]),
        (["--log-rate", "2000"], ["(0, 1000]"]),
        (["--params", "nowhere.json"], ["--params nowhere.json: no such file"]),
    ],
)
def test_absurd_simulate_inputs_exit_2_with_what_was_expected(tmp_path, capsys, args, messages):
    out = tmp_path / "x.csv"
    assert main(["simulate", "--duration", "2", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("raven2-twin simulate: error: ")
    for m in messages:
        assert m in err
    assert not out.exists()  # refused before anything was written


def test_a_torque_inside_the_e_stop_margin_runs(tmp_path):
    assert main(["simulate", "--duration", "1", "--out", str(tmp_path / "x.csv"), "--inject", "B",
                 "--magnitude-nm", "0.05", "--onset", "0.5"]) == 0


def test_outputs_in_missing_folders_are_errors_unless_mkdir(tmp_path, capsys):
    out = tmp_path / "no" / "such" / "x.csv"
    assert main(["simulate", "--duration", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and "--mkdir" in err and not (tmp_path / "no").exists()
    assert main(["simulate", "--duration", "1", "--out", str(out), "--mkdir"]) == 0
    assert out.is_file()
    assert main(["identify", str(out), "--json", str(tmp_path / "gone" / "i.json")]) == 2
    assert main(["inspect", str(out), "--json", str(tmp_path / "gone" / "i.json")]) == 2


def test_one_error_format_and_no_raw_errno(tmp_path, capsys):
    for argv in (["identify", str(tmp_path / "missing.csv")], ["inspect", str(tmp_path / "missing.csv")],
                 ["calibrate", "--check", str(tmp_path / "missing.json"), "--json", str(tmp_path / "c.json")],
                 ["bench-io", "not-a-size"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"raven2-twin {argv[0]}: error: ") and ("missing" in err or "not-a-size" in err)
        assert "Errno" not in err
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--load", "moon"])
    assert exc.value.code == 2
    assert "raven2-twin simulate: error: argument --load" in capsys.readouterr().err


def test_a_truncated_row_names_the_flag_not_the_keyword(tmp_path, capsys):
    log = tmp_path / "t.csv"
    assert main(["simulate", "--duration", "1", "--out", str(log)]) == 0
    text = log.read_text()
    log.write_text(text[: len(text) - 200].rstrip("\n"))  # cut into the last row, no newline
    assert main(["identify", str(log)]) == 2
    err = capsys.readouterr().err
    assert "--tolerate-truncated" in err and "tolerate_truncated_last_row" not in err


# ------------------------------------------------------------------------------- inspect's exit status


def test_inspect_exits_non_zero_on_a_failed_check_unless_lenient(tmp_path, capsys):
    from twin.logformat import read_log, write_log

    good, bad = tmp_path / "good.csv", tmp_path / "bad.csv"
    assert main(["simulate", "--duration", "2", "--out", str(good)]) == 0
    assert main(["inspect", str(good)]) == 0
    tel = read_log(good)
    write_log(bad, dataclasses.replace(tel, tip=tel.tip + 0.01))  # the logged tip 17 mm from FK(jpos)
    capsys.readouterr()
    assert main(["inspect", str(bad)]) == cli.EXIT_CHECK_FAILED
    out = capsys.readouterr().out
    assert "FAIL" in out and "FAILED" in out
    assert main(["inspect", str(bad), "--lenient"]) == 0


# ------------------------------------------------------------------------------- strict outputs


def test_json_text_writes_null_with_a_reason_for_non_finite_numbers():
    text = json_text({"a": float("nan"), "b": [1.0, np.float64("inf")], "c": np.int64(3), "d": np.array([0.5])})
    doc = strict_json(text)
    assert doc["a"] is None and doc["b"] == [1.0, None] and doc["c"] == 3 and doc["d"] == [0.5]
    assert set(doc["null_reasons"]) == {"/a", "/b/1"} and "nan" in doc["null_reasons"]["/a"]
    assert "null_reasons" not in strict_json(json_text({"a": 1.0}))


def test_an_insertion_run_writes_strict_json_with_units(tmp_path, capsys):
    summary = tmp_path / "s.json"
    assert main(["simulate", "--duration", "2", "--out", str(tmp_path / "x.csv"), "--json", str(summary),
                 "--inject", "C", "--joint", "3", "--magnitude-mm", "1", "--onset", "1"]) == 0
    doc = strict_json(summary.read_text())
    dev = doc["deviation"]
    assert dev["reported_deg"] is None and "/deviation/reported_deg" in doc["null_reasons"]
    assert dev["reported_mm"] == pytest.approx(1.0, rel=1e-6) and dev["statistic"] == "peak"
    assert "deviation.reported" in doc["units"] and "injection.magnitude" in doc["units"]
    out = capsys.readouterr().out
    assert "realised deviation (peak over the corrupted span)" in out and "1 mm" in out


def test_a_noise_injection_is_summarised_as_rms(tmp_path, capsys):
    assert main(["simulate", "--duration", "2", "--out", str(tmp_path / "x.csv"), "--inject", "C",
                 "--pattern", "noise", "--magnitude-deg", "0.05", "--onset", "1"]) == 0
    assert "realised deviation (RMS over the corrupted span)" in capsys.readouterr().out


# ------------------------------------------------------------------------------- defaults that work


def test_default_sweep_identifies_all_three_joints_and_leaves_the_input_folder_alone(tmp_path, capsys, monkeypatch):
    data = tmp_path / "data"
    data.mkdir()
    log = data / "session.csv"
    assert main(["simulate", "--duration", "20", "--out", str(log)]) == 0  # default commands and load
    before = sorted(p.name for p in data.iterdir())
    cache = tmp_path / "my-cache"
    result_path = tmp_path / "ident.json"
    assert main(["identify", str(log), "--json", str(result_path), "--cache-dir", str(cache)]) == 0
    assert sorted(p.name for p in data.iterdir()) == before == ["session.csv"]
    assert any(cache.rglob("*.npz"))  # the cache went where it was asked to
    result = strict_json(result_path.read_text())
    for joint in result["joints"]:
        assert "arx" in joint and "lead_frames" in joint, joint["status"]
        assert "not identifiable" not in joint["status"]
    assert "joints[].torque_motion.slope" in result["units"]
    out = capsys.readouterr().out
    assert "legend" in out and "reduct" in out and "tm R2" in out
    # without --cache-dir the cache goes to the user's cache folder (here RAVEN2_TWIN_CACHE_DIR), not beside the log
    assert main(["identify", str(log)]) == 0
    assert sorted(p.name for p in data.iterdir()) == ["session.csv"]
    assert any((tmp_path / "user-cache").rglob("*.npz"))


def test_default_cache_dir_follows_xdg(monkeypatch, tmp_path):
    from twin.dataset import cache_folder, default_cache_dir

    monkeypatch.delenv("RAVEN2_TWIN_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "raven2-twin"
    a, b = cache_folder(tmp_path / "x" / "s.csv"), cache_folder(tmp_path / "y" / "s.csv")
    assert a.parent == b.parent == default_cache_dir() and a != b  # same name, different logs: different folders


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["inspect", "x.csv", "--cache-dir", "c"], "--cache-dir without --cache would do nothing"),
        (["bench", "--cli-only", "--threads", "2"], "--threads with --cli-only would do nothing"),
        (["calibrate", "--no-creep", "--creep-exponent", "1", "--json", "c.json"], "with --no-creep would do nothing"),
        (["calibrate", "--scales", "1,2", "--json", "c.json"], "--scales is for --scan-gains"),
    ],
)
def test_options_that_would_do_nothing_are_refused(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "x.csv").write_text("")
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"raven2-twin {argv[0]}: error: ") and message in err


def test_a_short_sweep_moves_all_three_joints_across_the_recorded_ranges():
    """The default commands must give identify something to identify on every joint (issue 14)."""
    for seed in range(5):
        q = sweep(20.0, seed=seed, tremor_deg=0.0).jpos_d[:, :3]
        span = RECORDED_HIGH - RECORDED_LOW
        assert np.all(np.ptp(q, axis=0) > 0.25 * span), seed  # each joint crosses a quarter of its range in 20 s
        v = np.abs(np.diff(q, axis=0)) * 1000
        assert np.all(v.max(axis=0) >= SPEED_LOW), seed  # and reaches the recorded speeds
    long = sweep(90.0, seed=0, tremor_deg=0.0).jpos_d[:, :3]
    assert np.all(np.ptp(long, axis=0) > 0.8 * (RECORDED_HIGH - RECORDED_LOW))  # most of each range in 90 s


def test_a_sweep_started_outside_the_recorded_ranges_moves_into_them():
    start = HOME.copy()
    start[0] = RECORDED_LOW[0] - np.radians(5)
    q = sweep(30.0, seed=0, start=start, tremor_deg=0.0).jpos_d[:, 0]
    assert q[-1] > RECORDED_LOW[0] and np.all(np.diff(q)[: 1000] >= 0)
