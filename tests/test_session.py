"""Session-scale runs: continuity, streaming to hourly logs, resume, creep fit."""

import dataclasses
import itertools
import json

import numpy as np
import pytest

from twin.commands import Commands
from twin.kinematics import HOME
from twin.logformat import read_log
from twin.model import Twin
from twin.params import CreepParams, TwinParams
from twin.replay import run_batched
from twin.session import SessionConfig, run_session

FAST_CREEP = dataclasses.replace(TwinParams(), creep=CreepParams(rate=(3e-7, 0, 0, 0, 0, 0, 0), update_period=1.0))


@pytest.mark.parametrize(("params", "tol"), [
    (dataclasses.replace(TwinParams(), creep=CreepParams(rate=(0.0,) * 7)), 1e-8),
    # creep steps land at other times when the run is split, and through Coulomb friction (stick or
    # slip) a tiny difference can move the arm by more than the creep itself (3.2e-5 rad on a 4 s
    # sweep, seed 2, against 2.9e-5 rad of J1 creep in that run). Held to 0.01 deg, a tenth of the servo's
    # tracking error; the creep-free case above is the continuation's exactness.
    (FAST_CREEP, float(np.radians(0.01))),
])
def test_a_run_continued_from_its_final_state_matches_one_long_run(params, tol):
    # With creep, the quantised servo turns the split's shifted creep steps into encoder-count flips
    # (a 1.57 rad/s velocity spike each): the continuation's own exactness is the creep-free case,
    # on the quantised servo; the creep bookkeeping is checked on the smooth one.
    creep = any(params.creep.rate)
    twin = Twin("500g", params, servo_in_engine=True, quantised_servo=not creep)
    # a slow one-way J1 ramp under load: the shoulder cable's tension keeps one sign, so its creep
    # is a well-conditioned number to compare (a back-and-forth sweep's nets out near zero)
    q = np.tile(HOME, (4000, 1))
    q[:, 0] += np.radians(2.0) * np.arange(4000) / 1000.0
    c = Commands(q, "J1 ramp")
    whole = run_batched(twin, [(c, None)])[0]

    first = run_batched(twin, [(Commands(c.jpos_d[:2000], "a"), None)])[0]
    second = run_batched(twin, [(Commands(c.jpos_d[2000:], "b"), None)], settle_s=0.0,
                         start=[(first.final_state, first.creep)])[0]
    joined = np.vstack([first.q_link, second.q_link])
    assert np.abs(joined - whole.q_link).max() < tol
    # the split falls inside an update period, whose creep is then credited in two parts at two tensions
    np.testing.assert_allclose(second.creep, whole.creep, rtol=3e-2, atol=1e-12)


def test_session_streams_hourly_logs_and_resumes(tmp_path):
    config = SessionConfig(load="500g", hours=3, hour_s=6.0, chunk_s=3.0, log_rate_hz=66.0)
    summary = run_session(config, tmp_path, FAST_CREEP)
    logs = [read_log(tmp_path / f) for f in summary["files"]]
    assert [len(t) for t in logs] == [396, 396, 396]
    assert all(t.rate_hz == pytest.approx(66.0, rel=1e-3) for t in logs)
    assert logs[1].time[0] == pytest.approx(6.0) and np.all(np.diff(np.concatenate([t.time for t in logs])) > 0)
    e1 = [p["e1"] for p in summary["points"]]
    assert e1[0] < e1[1] < e1[2]  # load-driven creep: monotone drift of encoder against reported J1
    # resume: delete the last hour and its checkpoint entry by rerunning from a checkpoint of hour 2
    again = run_session(config, tmp_path, FAST_CREEP)
    assert again["points"] == summary["points"] and again["wall_s_this_run"] < summary["wall_s_this_run"]
    longer = dataclasses.replace(config, hours=4)
    with pytest.raises(ValueError, match="different session config"):
        run_session(longer, tmp_path, FAST_CREEP)


def test_interrupted_hour_leaves_no_partial_log_and_resumes_identically(tmp_path, monkeypatch):
    config = SessionConfig(load="unloaded", hours=2, hour_s=4.0, chunk_s=2.0)
    reference = run_session(config, tmp_path / "ref", FAST_CREEP)
    import twin.session as session

    calls = {"n": 0}
    original = session.run_batched

    def failing(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:  # first chunk of the second hour
            raise KeyboardInterrupt
        return original(*args, **kwargs)

    monkeypatch.setattr(session, "run_batched", failing)
    with pytest.raises(KeyboardInterrupt):
        run_session(config, tmp_path / "run", FAST_CREEP)
    assert (tmp_path / "run" / f"{config.stem}_h0.csv").exists()
    assert not (tmp_path / "run" / f"{config.stem}_h1.csv").exists()
    monkeypatch.setattr(session, "run_batched", original)
    resumed = run_session(config, tmp_path / "run", FAST_CREEP)
    assert resumed["points"] == reference["points"]
    assert json.loads((tmp_path / "run" / f"{config.stem}_points.json").read_text())["points"] == reference["points"]


def test_creep_is_load_driven_and_its_rate_fits_the_published_drift(tmp_path):
    from calibration.creep import PUBLISHED_DRIFT_DEG_PER_S, fit_creep_rate

    fitted = fit_creep_rate(str(tmp_path), TwinParams(), hour_s=10.0)
    assert fitted["rate"] > 0 and abs(fitted["linearity"] - 1) < 0.05
    assert fitted["target_deg_per_s"] == PUBLISHED_DRIFT_DEG_PER_S


def test_creep_exponent_search_reaches_the_published_load_ratio(tmp_path):
    from calibration.creep import PUBLISHED_LOAD_RATIO, fit_creep_exponent

    found = fit_creep_exponent(str(tmp_path), TwinParams(), hour_s=30.0)  # 10 s "hours" are settling transients
    lo, hi = PUBLISHED_LOAD_RATIO
    assert found["target_ratio"] == pytest.approx((lo * hi) ** 0.5)
    assert lo <= found["ratio"] <= hi and 1.0 <= found["exponent"] <= 3.0
    tried = sorted(found["search"], key=lambda e: e["exponent"])
    assert len(tried) >= 2 and all(a["ratio"] < b["ratio"] for a, b in itertools.pairwise(tried))  # steeper law, higher ratio
    with pytest.raises(ValueError, match="below"):
        fit_creep_exponent(str(tmp_path / "x"), TwinParams(), hour_s=10.0, ratio=(400.0, 500.0), bracket=(1.0, 1.5))
