"""Twin parameter files round-trip and bad ones are refused."""

import pytest

from twin.params import CreepParams, ServoGains, TwinParams


def test_params_round_trip(tmp_path):
    p = TwinParams(timestep=5e-4, gains=ServoGains(velocity_feedforward=0.5), creep=CreepParams(rate=(1e-8,) * 7))
    path = tmp_path / "p.json"
    path.write_text(p.to_json())
    assert TwinParams.load(path) == p
    assert TwinParams.load(path).substeps == 2


def test_bad_param_files(tmp_path):
    path = tmp_path / "p.json"
    path.write_text('{"version": 2}')
    with pytest.raises(ValueError, match="version 1"):
        TwinParams.load(path)
    path.write_text('{"version": 1, "gains": {"kp": [1, 2]}, "creep": {"rate": [0], "update_period": 1}}')
    with pytest.raises(ValueError, match="kp"):
        TwinParams.load(path)
    with pytest.raises(ValueError, match="expected 7 finite gains"):
        ServoGains(kd=(0.0,) * 6)
