"""Issue 25 item 4: no silent exit 0 on wrong input.

A repeated ``--inject`` refused, a ``--duration`` longer than the command log refused naming the
log's length (and the log's length by default), the command log read with ``inspect``'s checks,
option conflicts before physical checks, a refused injection saying what would be accepted,
messages naming commands, and argparse errors as one line with a pointer to ``--help``.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from experiments.cli import SUBCOMMANDS, main


@pytest.fixture(autouse=True)
def _cache_in_tmp(tmp_path, monkeypatch):
    """Keep the read cache of these tests in the test's own folder."""
    monkeypatch.setenv("RAVEN2_TWIN_CACHE_DIR", str(tmp_path / "user-cache"))


@pytest.fixture(scope="module")
def short_log(tmp_path_factory) -> Path:
    """A 2 s clean 252-column log of the arm holding still."""
    path = tmp_path_factory.mktemp("log") / "hold2s.csv"
    assert main(["simulate", "--commands", "hold", "--load", "unloaded", "--duration", "2", "--out", str(path)]) == 0
    return path


def error_of(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The stderr of a command that must fail with exit status 2 (argparse's or ours)."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    assert code == 2, f"{argv}: exit {code}"
    return capsys.readouterr().err


def test_a_repeated_inject_is_refused_not_the_last_kept(tmp_path, capsys):
    err = error_of(["simulate", "--inject", "A", "--inject", "B", "--magnitude-deg", "0.1",
                    "--out", str(tmp_path / "x.csv")], capsys)
    assert "--inject given twice (A, then B)" in err
    err = error_of(["simulate", "--inject", "A", "--magnitude-deg", "0.1", "--magnitude-deg", "0.2",
                    "--out", str(tmp_path / "x.csv")], capsys)
    assert "--magnitude-deg given twice" in err


def test_a_duration_longer_than_the_command_log_is_refused_naming_its_length(short_log, tmp_path, capsys):
    err = error_of(["simulate", "--commands", str(short_log), "--duration", "30", "--out", str(tmp_path / "x.csv")],
                   capsys)
    m = re.search(r"longer than the command log .*\((\d+\.\d+) s of jpos_d\)", err)
    assert m, err
    assert 1.9 < float(m.group(1)) <= 2.0


def test_without_duration_a_command_log_is_replayed_whole(short_log, tmp_path, capsys):
    assert main(["simulate", "--commands", str(short_log), "--out", str(tmp_path / "x.csv")]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    seconds = float(re.search(r"simulated (\S+) s", first).group(1))
    assert 1.9 < seconds <= 2.0, first  # not the generators' 60 s, and not refused


def test_a_command_log_is_checked_as_inspect_checks_it(short_log, tmp_path, capsys):
    """A NaN in a column simulate does not replay (jpos, not jpos_d): the same refusal as inspect's."""
    lines = short_log.read_text().splitlines()
    cells = lines[50].split(",")
    cells[20] = "nan"  # jpos[7]
    lines[50] = ",".join(cells)
    bad = tmp_path / "nan.csv"
    bad.write_text("\n".join(lines) + "\n")
    inspect_err = error_of(["inspect", str(bad)], capsys)
    simulate_err = error_of(["simulate", "--commands", str(bad), "--out", str(tmp_path / "x.csv")], capsys)
    assert "row 51" in inspect_err and "expected a finite number" in inspect_err
    assert simulate_err.split("error: ", 1)[1] == inspect_err.split("error: ", 1)[1]


def test_an_option_conflict_is_reported_before_a_physical_check(tmp_path, capsys):
    err = error_of(["simulate", "--mode", "autonomous", "--inject", "A", "--pattern", "noise", "--magnitude-deg", "50",
                    "--out", str(tmp_path / "x.csv")], capsys)
    assert "--mode autonomous does not support --pattern noise" in err and "limits" not in err


def test_a_noise_injection_on_a_joint_held_at_its_limit_says_what_would_be_accepted(tmp_path, capsys):
    """uiuc-teleop holds the shoulder on its lower software limit (0 deg) from 3.07 s: any noise leaves it."""
    err = error_of(["simulate", "--commands", "uiuc-teleop", "--duration", "5", "--inject", "A", "--pattern", "noise",
                    "--magnitude-deg", "0.001", "--out", str(tmp_path / "x.csv")], capsys)
    assert "lower software limit" in err and "no noise magnitude fits" in err
    assert "a later --onset" in err and "--offset" in err and "sign +" in err
    # what it suggests is accepted: the injection after the pinned stretch, and a step of the inward sign
    assert main(["simulate", "--commands", "uiuc-teleop", "--duration", "2", "--offset", "20", "--inject", "A",
                 "--pattern", "noise", "--magnitude-deg", "0.001", "--out", str(tmp_path / "x.csv")]) == 0


def test_a_too_large_magnitude_is_refused_with_the_largest_accepted():
    from twin.commands import sweep
    from twin.injection import InfeasibleInjection, Injection, check_feasible
    from twin.params import TwinParams

    commands, gains = sweep(5.0, 0), TwinParams.default().gains
    with pytest.raises(InfeasibleInjection) as exc:
        check_feasible(Injection("A", "step", 0, 1.4, 2.5, None), commands, gains)
    most = float(re.search(r"at most (\S+) deg for this step", str(exc.value)).group(1))
    check_feasible(Injection("A", "step", 0, float(__import__("numpy").radians(most)), 2.5, None), commands, gains)
    with pytest.raises(InfeasibleInjection):
        check_feasible(Injection("A", "step", 0, float(__import__("numpy").radians(most * 1.01)), 2.5, None),
                       commands, gains)


def test_demo_names_the_command_that_makes_detectors(tmp_path, capsys):
    for folder in (tmp_path / "missing", tmp_path):
        err = error_of(["demo", "--detectors", str(folder), "--out", str(tmp_path / "demo")], capsys)
        assert "raven2-twin train-detectors" in err and "lead" not in err, err


@pytest.mark.parametrize("command", [None, *SUBCOMMANDS])
def test_an_argparse_error_is_one_line_and_points_to_help(command, capsys):
    argv = ["--no-such-option"] if command is None else [command, "--no-such-option"]
    err = error_of(argv, capsys)
    prog = "raven2-twin" if command is None else f"raven2-twin {command}"
    assert err.count("\n") == 1 and "usage:" not in err, err
    assert err.startswith(f"{prog}: error: ") and f"'{prog} --help'" in err, err


def test_an_invalid_choice_is_one_line_too(capsys):
    err = error_of(["simulate", "--inject", "Z"], capsys)
    assert err.count("\n") == 1 and "invalid choice: 'Z'" in err and "--help" in err
