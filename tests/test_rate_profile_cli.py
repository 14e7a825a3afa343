"""``calibrate --profile-rate``: the physics held, only the row rate fitted, and recorded."""

import json

import pytest

from experiments.cli import main
from twin.params import TwinParams


def test_profile_rate_records_the_chosen_rate_and_keeps_the_physics(tmp_path):
    src = tmp_path / "facts.json"
    src.write_text(TwinParams().to_json())
    out, written = tmp_path / "profile.json", tmp_path / "params.json"
    small = ["--sessions", "2", "--duration", "12", "--held-out-sets", "0", "--rates", "80,100,125", "--rate-step", "5"]
    assert main(["calibrate", "--profile-rate", str(src), *small, "--json", str(out), "--write-params", str(written)]) == 0
    doc = json.loads(out.read_text())
    assert [r["rate_hz"] for r in doc["profile"]] == [80.0, 100.0, 125.0] and doc["fine"]
    assert doc["marks"] == {"recorder": 100.0, "paper": 660.0}
    costs = [r["cost"] for r in doc["profile"] + doc["fine"] if r["cost"] is not None]
    assert doc["chosen_rate_hz"] == doc["least_cost_rate_hz"] and min(costs) == pytest.approx(
        next(r["cost"] for r in doc["profile"] + doc["fine"] if r["rate_hz"] == doc["chosen_rate_hz"]))
    got = TwinParams.load(written)
    assert got.log_rate_hz == doc["chosen_rate_hz"] and got.gains == TwinParams().gains
    # --rate records a given rate instead, and says so; without --profile-rate it is refused
    assert main(["calibrate", "--profile-rate", str(src), "--rate", "100", *small[:6], "--rates", "100",
                 "--json", str(out), "--write-params", str(written)]) == 0
    assert TwinParams.load(written).log_rate_hz == 100.0
    assert "given (--rate 100)" in TwinParams.load(written).calibration["log_rate_source"]
    assert main(["calibrate", "--rate", "100", "--json", str(out)]) == 2
