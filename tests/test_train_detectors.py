"""``raven2-twin train-detectors`` on a tiny budget: loadable detectors, thresholds the monitor
accepts, thresholds set and measured on separate clean splits, provenance, determinism, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from detectors.evaluation import MIN_EXPECTED_EXCEEDANCES
from experiments.cli import main
from experiments.monitor import load_detectors
from experiments.train_detectors import PROVENANCE_FILE, SHIPPED, SHIPPED_FULL_RATE, TrainConfig, sha256_file
from twin.params import DEFAULT_PARAMS_PATH, TwinParams
from twin.timebase import decisions_per_hour

#: A tiny run: two 3 s training sessions, one validation session, a 2-epoch 8-unit LSTM, and a
#: budget of 2000 alarms/h so that a few clean minutes hold 10 expected false alarms.
TINY = ["--train-sessions", "2", "--validation-sessions", "1", "--session-s", "3", "--lstm-hidden", "8",
        "--lstm-max-epochs", "2", "--budget-per-hour", "2000", "--no-progress"]


def _train(out: Path) -> None:
    assert main(["train-detectors", "--out", str(out), *TINY]) == 0


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("train") / "detectors"
    _train(out)
    return out


def test_writes_loadable_detectors_the_monitor_accepts(trained: Path) -> None:
    loaded, trained_by = load_detectors(trained, runtime="eager")
    assert sorted(d.kind for d in loaded) == sorted(SHIPPED + SHIPPED_FULL_RATE)
    assert trained_by.startswith("raven2-twin train-detectors")
    prov = json.loads((trained / PROVENANCE_FILE).read_text())
    for d in loaded:
        assert d.threshold == pytest.approx(prov["thresholds"][d.kind]["threshold"])
        assert 0 < (trained / d.name).stat().st_size < 1_000_000


def test_thresholds_set_on_calibration_measured_on_measurement(trained: Path) -> None:
    prov = json.loads((trained / PROVENANCE_FILE).read_text())
    rate = TwinParams.default().log_rate_hz
    tb = prov["time_base"]
    assert tb["row_rate_hz"] == pytest.approx(rate)
    assert tb["decisions_per_hour"] == pytest.approx(decisions_per_hour(rate))
    for name, b in prov["thresholds"].items():
        assert b["estimable"], (name, b["reason"])
        assert b["budget_per_h"] == 2000
        assert b["expected_exceedances"] >= MIN_EXPECTED_EXCEEDANCES
        assert b["calibration_decisions"] * b["fpr"] >= MIN_EXPECTED_EXCEEDANCES
        # the realised rate is the measurement split's exceedances per decision, per hour
        assert b["rate_per_h"] == pytest.approx(b["exceedances"] / b["clean_decisions"] * tb["decisions_per_hour"])
        assert b["rate_ci"][0] <= b["rate_per_h"] <= b["rate_ci"][1]
        assert b["cluster_ci"][0] <= b["rate_per_h"] <= b["cluster_ci"][1] and b["cluster_boot"] > 0
        assert "other lanes" in b["rate_measured_on"]
    lanes = prov["seeds"]["clean_hour_lanes"]  # what "other lanes, other seeds" says: disjoint seeds
    assert lanes["calibration"] and lanes["measurement"] and not set(lanes["calibration"]) & set(lanes["measurement"])
    assert prov["clean_hours"]["decisions"]["calibration"] == prov["thresholds"]["lstm"]["calibration_decisions"]
    assert prov["clean_hours"]["decisions"]["measurement"] == prov["thresholds"]["lstm"]["clean_decisions"]


def test_provenance(trained: Path) -> None:
    prov = json.loads((trained / PROVENANCE_FILE).read_text())
    assert prov["twin_params"]["sha256"] == sha256_file(DEFAULT_PARAMS_PATH)
    assert prov["git"]["commit"] is None or len(prov["git"]["commit"]) == 40
    assert prov["seeds"]["seed"] == 0 and len(prov["seeds"]["train_sessions"]) == 2
    assert len(prov["sessions"]["train"]) == 2 and len(prov["sessions"]["validation"]) == 1
    assert prov["windows"]["train_injected"] > 0 and prov["windows"]["train_clean"] > 0
    assert prov["wall_s"]["total_s"] > 0
    for f, d in prov["detectors"].items():
        assert d["sha256"] == sha256_file(trained / f)


def test_deterministic_for_a_seed(trained: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    _train(again)
    a = json.loads((trained / PROVENANCE_FILE).read_text())["thresholds"]
    b = json.loads((again / PROVENANCE_FILE).read_text())["thresholds"]
    assert {k: v["threshold"] for k, v in a.items()} == {k: v["threshold"] for k, v in b.items()}
    for f in ("torque_motion.json", "tracking.json"):
        assert (trained / f).read_bytes() == (again / f).read_bytes()
    wa, wb = (torch.load(p / "lstm.pt", weights_only=False) for p in (trained, again))
    sa, sb = _weights(wa), _weights(wb)
    assert sa.keys() == sb.keys() and all(np.array_equal(sa[k], sb[k]) for k in sa)


def _weights(doc: object) -> dict[str, np.ndarray]:
    """Every tensor in a saved LSTM file, by its path in the document."""
    out: dict[str, np.ndarray] = {}

    def walk(x: object, where: str) -> None:
        if isinstance(x, torch.Tensor):
            out[where] = x.numpy()
        elif isinstance(x, dict):
            for k, v in x.items():
                walk(v, f"{where}/{k}")
    walk(doc, "")
    assert out, "no tensors found in the saved LSTM"
    return out


def test_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["train-detectors", "--out", str(tmp_path / "d"), "--budget-per-hour", "0"]) == 2
    assert "budget_per_hour" in capsys.readouterr().err
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["train-detectors", "--out", str(f)]) == 2
    assert "is a file" in capsys.readouterr().err
    assert main(["train-detectors", "--out", str(tmp_path / "d"), "--hours-per-split", "0.01"]) == 2
    assert "false alarms" in capsys.readouterr().err
    with pytest.raises(ValueError, match="train_sessions"):
        TrainConfig(train_sessions=0)
