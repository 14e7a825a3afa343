"""``inspect`` judges the software limits as the RAVEN software does (it limits only the inverse
kinematics' output, so measured joints may overshoot): overshoot is reported with its size and
fails only beyond the stated margin; and the twin's own clean logs pass on every command source
and both loads."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from experiments.cli import main
from experiments.cli.inspect import LIMIT_MARGIN_DEG, LIMIT_MARGIN_MM, format_file_summary, inspect_file
from twin.kinematics import LOWER, UPPER


def _simulate(tmp_path, name: str, *args: str) -> object:
    out = tmp_path / f"{name}.csv"
    assert main(["simulate", *args, "--out", str(out)]) == 0
    return out


def test_overshoot_is_reported_with_its_size_and_fails_only_beyond_the_margin(tmp_path, capsys) -> None:
    from twin.logformat import read_log, write_log

    log = _simulate(tmp_path, "clean", "--duration", "2")
    tel = read_log(log)
    for over_deg, over_mm, ok in ((0.5, 2.0, True), (LIMIT_MARGIN_DEG + 0.5, 2.0, False), (0.5, LIMIT_MARGIN_MM + 1.0, False)):
        jpos = np.array(tel.jpos)
        jpos[10:20, 1] = LOWER[1] - np.radians(over_deg)  # the elbow below its 45 deg limit
        jpos[30:35, 2] = UPPER[2] + over_mm / 1000  # the insertion beyond its limit
        bad = tmp_path / "over.csv"
        write_log(bad, dataclasses.replace(tel, jpos=jpos))
        s = inspect_file(bad)
        lim = s["checks"]["limits"]["jpos"]
        assert lim["samples_outside"]["elbow"] == 10 and lim["samples_outside"]["insertion"] == 5
        assert lim["max_overshoot"]["elbow"]["max"] == pytest.approx(over_deg, abs=1e-6)
        assert lim["max_overshoot"]["insertion"]["max"] == pytest.approx(over_mm, abs=1e-6)
        assert lim["pass"] is ok and s["checks"]["limits"]["pass"] is ok
        text = format_file_summary(s)
        assert f"elbow 10 rows, up to {over_deg:.3g} deg" in text and ("ok (outside" if ok else "FAIL (outside") in text
    capsys.readouterr()


#: Short clean logs of every command source: the generators from their start, and the real run
#: (uiuc-teleop) in stretches of its usable spans where the software limits saturate its set points
#: (5-11 s: the elbow at 45 deg, the shoulder at 0 deg) and after the tool passes the RCM.
SOURCES = (("sweep", ()), ("teleop", ()), ("uiuc-teleop", ("--offset", "5")), ("uiuc-teleop", ("--offset", "14")),
           ("uiuc-teleop", ("--offset", "52")))


@pytest.mark.parametrize("load", ["unloaded", "500g"])
@pytest.mark.parametrize("source,extra", SOURCES)
def test_the_twins_clean_logs_pass_inspect(tmp_path, capsys, source, extra, load) -> None:
    log = _simulate(tmp_path, source, "--commands", source, *extra, "--duration", "6", "--load", load)
    s = inspect_file(log)
    lim = s["checks"]["limits"]
    assert lim["pass"], format_file_summary(s)
    for j, o in lim["jpos"]["max_overshoot"].items():  # inside the margin with room (the twin's largest: 2.6 deg)
        assert o["max"] < 0.7 * (LIMIT_MARGIN_MM if o["unit"] == "mm" else LIMIT_MARGIN_DEG), (j, o)
    assert not any(lim["jpos_d"]["samples_outside"].values())  # the set points never leave the limits
    assert s["pass"], format_file_summary(s)
    capsys.readouterr()
