"""Rerun recordings of a trial: the file is written, readable, and holds the expected entities."""

from __future__ import annotations

import numpy as np
import pytest
import yourdfpy
from rerun.chunk import RrdReader

from experiments.recording import link_poses, record_trial
from twin import commands
from twin.injection import Injection
from twin.kinematics import LOWER, UPPER, tip_position
from twin.transmission import JOINTS
from twin.trial import TrialResult, run_trial
from twin.urdf import LINK_BODIES, ROOT_LINK, TIP_LINK, URDF_PATH


@pytest.fixture(scope="module")
def attacked() -> TrialResult:
    return run_trial(commands.sweep(1.0, seed=0), Injection("C-loop", "step", 0, np.radians(0.5), onset=0.5), engine="batched")


def _entities(path) -> set[str]:
    return set(RrdReader(path).store().schema().entity_paths())


def test_link_poses_match_yourdfpy() -> None:
    robot = yourdfpy.URDF.load(str(URDF_PATH), load_meshes=False, build_scene_graph=True)
    q = np.random.default_rng(1).uniform(LOWER, UPPER, size=(5, 7))
    poses = link_poses(robot, q)
    np.testing.assert_allclose(poses[TIP_LINK][:, :3, 3], tip_position(q), atol=1e-9)
    for k in range(len(q)):
        robot.update_cfg(dict(zip(JOINTS, q[k])))
        for link in (*LINK_BODIES, TIP_LINK):
            np.testing.assert_allclose(poses[link][k], robot.get_transform(link, ROOT_LINK), atol=1e-12)


def test_record_attacked_trial(tmp_path, attacked: TrialResult) -> None:
    t = np.arange(0.0, 1.0, 0.227)
    scores = {"arx residual": (t, np.linspace(0.0, 1.0, len(t)))}
    alarms = {"arx residual": np.array([0.681])}
    path = record_trial(tmp_path / "trial.rrd", attacked, scores=scores, alarms=alarms)
    assert path.exists() and path.stat().st_size > 10_000
    assert path.read_bytes()[:4] == b"RRF2"  # rerun's file magic
    entities = _entities(path)
    expected = {f"/world/arm/{link}" for link in (*LINK_BODIES, TIP_LINK)} | {
        "/world/arm/skeleton",
        "/world/tip_path/clean",
        "/world/tip_path/attacked",
        "/world/tip/attacked",
        "/plots/deviation_mm",
        "/plots/jpos/J1_deg/reported",
        "/plots/jpos/J2_deg/desired",
        "/plots/jpos/J3_mm/reported",
        "/plots/tau/J3_Nm/logged",
        "/plots/scores/arx\\ residual",
        "/plots/alarms/arx\\ residual",
        "/events/injection",
    }
    assert expected <= entities, sorted(expected - entities)
    # one timeline, sim_time, for every temporal column
    schema = RrdReader(path).store().schema()
    assert {c.name for c in schema.index_columns()} == {"sim_time"}


def test_record_clean_trial_has_one_path(tmp_path) -> None:
    clean = run_trial(commands.hold(0.3), None, engine="batched")
    entities = _entities(record_trial(tmp_path / "clean.rrd", clean, rate_hz=20.0))
    assert "/world/tip_path/clean" in entities
    assert not any("attacked" in e or "injection" in e or "clean_arm" in e for e in entities)


def test_record_rejects_bad_rate(tmp_path, attacked: TrialResult) -> None:
    with pytest.raises(ValueError, match="positive"):
        record_trial(tmp_path / "bad.rrd", attacked, rate_hz=0.0)
