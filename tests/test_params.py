"""Twin parameter files round-trip and bad ones are refused."""

import json

import numpy as np
import pytest

from twin.params import CREEP_REFERENCE_TENSION, CreepParams, ServoGains, TwinParams


def test_params_round_trip(tmp_path):
    p = TwinParams(timestep=5e-4, gains=ServoGains(velocity_feedforward=0.5), creep=CreepParams(rate=(1e-8,) * 7, exponent=1.7))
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


def test_creep_law_is_nortons_with_the_rate_stated_at_the_reference_tension():
    t = np.array([-25.0, -CREEP_REFERENCE_TENSION, 0.0, 3.0, CREEP_REFERENCE_TENSION, 40.0, 1.0])
    rate = (1e-8, 2e-8, 0.0, 1e-9, 1e-8, 1e-8, 5e-9)
    linear = CreepParams(rate=rate).elongation_rate(t)
    np.testing.assert_allclose(linear, np.array(rate) * t, rtol=1e-12)  # exponent 1: rate * tension
    steep = CreepParams(rate=rate, exponent=2.0).elongation_rate(t)
    at_ref = np.abs(t) == CREEP_REFERENCE_TENSION
    np.testing.assert_allclose(steep[at_ref], linear[at_ref], rtol=1e-12)
    np.testing.assert_allclose(steep, linear * np.abs(t) / CREEP_REFERENCE_TENSION, rtol=1e-12)
    assert np.all(np.sign(steep) == np.sign(linear))
    for bad in (0.5, float("nan"), 9.0):
        with pytest.raises(ValueError, match="creep exponent"):
            CreepParams(exponent=bad)


def test_a_parameter_file_from_before_the_creep_exponent_loads_as_linear(tmp_path):
    raw = json.loads(TwinParams().to_json())
    del raw["creep"]["exponent"]
    path = tmp_path / "old.json"
    path.write_text(json.dumps(raw))
    assert TwinParams.load(path).creep.exponent == 1.0
