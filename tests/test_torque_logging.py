"""The two torque-logging modes (twin.trial.telemetry_from_run): they differ only where a torque
injection (point B) is in the run, so the campaign's clean hours are one stage for both, and the
floors command runs either mode for chosen points (``--torque-logging``, ``--points``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from experiments.campaign import CampaignConfig
from experiments.campaign.config import stage_key
from experiments.cli.floors import _overridden
from twin.commands import teleop
from twin.injection import Injection
from twin.trial import run_trials, telemetry_from_run


def _fields(tel: object) -> dict[str, np.ndarray]:
    return {f.name: getattr(tel, f.name) for f in dataclasses.fields(tel) if isinstance(getattr(tel, f.name), np.ndarray)}


@pytest.fixture(scope="module")
def b_trial():
    cmd = teleop(1.2, seed=5)
    inj = Injection("B", "step", 0, 0.2, onset=0.6)  # 0.2 Nm on J1 (about 0.3 deg static)
    return run_trials(cmd, [inj], threads=2)[0], inj


def test_a_clean_run_logs_the_same_in_both_modes(b_trial):
    tr, _ = b_trial
    ex = _fields(telemetry_from_run(tr.clean_run, None, "execution"))
    ctl = _fields(telemetry_from_run(tr.clean_run, None, "controller"))
    assert ex.keys() == ctl.keys() and "tau" in ex and "dac" in ex
    for k in ex:
        np.testing.assert_array_equal(ex[k], ctl[k], err_msg=k)


def test_a_torque_injection_shows_only_under_execution_logging(b_trial):
    tr, inj = b_trial
    ex = telemetry_from_run(tr.attacked_run, inj, "execution")
    ctl = telemetry_from_run(tr.attacked_run, inj, "controller")
    raw = tr.attacked_run
    # the controller mode logs the software's own law (what the RAVEN II source writes to its log)
    np.testing.assert_array_equal(ctl.tau, raw.tau_law)
    # execution logging adds the torque as written: 0.2 Nm on J1 from onset on, nothing before or elsewhere
    np.testing.assert_array_equal(ex.tau - ctl.tau, raw.tau_written - raw.tau_ctrl)
    after, before = ex.time >= inj.onset + 0.002, ex.time < inj.onset
    np.testing.assert_allclose(ex.tau[after, 0] - ctl.tau[after, 0], 0.2, atol=1e-9)
    assert np.all(ex.tau[before] == ctl.tau[before]) and np.all(ex.tau[:, 1:] == ctl.tau[:, 1:])
    assert np.any(ex.dac[after, 0] != ctl.dac[after, 0])
    np.testing.assert_array_equal(ex.jpos, ctl.jpos)  # the same motion: only the log's torque columns differ


def test_the_clean_hours_are_one_stage_for_both_modes_and_the_sessions_are_not():
    cfg = CampaignConfig.quick()
    other = dataclasses.replace(cfg, torque_logging="controller")
    prov = {"params": "x"}
    assert stage_key(cfg, "hours", prov) == stage_key(other, "hours", prov)
    assert stage_key(cfg, "sessions", prov) != stage_key(other, "sessions", prov)


def test_floors_options_pick_the_mode_and_the_points():
    cfg = CampaignConfig.full()
    out = _overridden(cfg, "controller", "B")
    assert (out.torque_logging, out.points, out.name) == ("controller", ("B",), "full")  # shares the preset's stages
    assert _overridden(cfg, None, None) is cfg and _overridden(cfg, "execution", None) is cfg
    with pytest.raises(ValueError, match="points"):
        _overridden(cfg, None, "B,Z")
    with pytest.raises(ValueError, match="--points"):
        _overridden(cfg, None, " , ")
