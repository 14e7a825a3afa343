"""The generated URDF: committed copy is current, and its kinematics are the twin's."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import yourdfpy

from twin.kinematics import LOWER, UPPER, tip_position
from twin.model import Twin
from twin.params import TwinParams
from twin.transmission import JOINTS
from twin.urdf import LINK_BODIES, ROOT_LINK, TIP_LINK, URDF_PATH, mat_to_rpy, quat_to_rpy, rpy_to_mat, urdf_text, write_urdf


@pytest.fixture(scope="module")
def twin() -> Twin:
    return Twin(load="unloaded", params=TwinParams())


@pytest.fixture(scope="module")
def robot() -> yourdfpy.URDF:
    return yourdfpy.URDF.load(str(URDF_PATH), load_meshes=False, build_scene_graph=True)


def test_committed_urdf_is_current(twin: Twin) -> None:
    assert URDF_PATH.read_text() == urdf_text(twin.model), "models/raven2.urdf is stale: run `python -m experiments.cli.urdf`"


def test_write_urdf_round_trip(tmp_path) -> None:
    path = write_urdf(tmp_path / "sub" / "arm.urdf")
    assert path.read_text() == URDF_PATH.read_text()


def test_structure(robot: yourdfpy.URDF) -> None:
    assert robot.base_link == ROOT_LINK
    assert set(robot.link_map) == {ROOT_LINK, *LINK_BODIES, TIP_LINK}
    assert list(robot.actuated_joint_names) == list(JOINTS)
    assert robot.joint_map["insertion"].type == "prismatic"
    assert robot.joint_map["grasper_fixed"].type == "fixed"
    np.testing.assert_allclose(robot.joint_map["elbow"].limit.lower, np.radians(45))
    np.testing.assert_allclose(robot.link_map["elbow_link"].inertial.mass, 0.753)


@pytest.mark.parametrize("rpy", [(0.3, -0.4, 2.0), (0.0, np.pi / 2, -np.pi / 2), (1.2, -np.pi / 2, 0.5), (np.pi, 0.2, -3.0)])
def test_rpy_round_trip(rpy: tuple[float, float, float]) -> None:
    R = rpy_to_mat(np.array(rpy))
    np.testing.assert_allclose(rpy_to_mat(mat_to_rpy(R)), R, atol=1e-12)
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, R.ravel())
    np.testing.assert_allclose(rpy_to_mat(quat_to_rpy(quat)), R, atol=1e-12)


def test_forward_kinematics_matches_mujoco_and_dh(twin: Twin, robot: yourdfpy.URDF) -> None:
    rng = np.random.default_rng(0)
    model, data = twin.model, twin.data
    for _ in range(20):
        q = rng.uniform(LOWER, UPPER)
        robot.update_cfg(dict(zip(JOINTS, q)))
        tip_urdf = robot.get_transform(TIP_LINK, ROOT_LINK)[:3, 3]
        mujoco.mj_resetData(model, data)
        data.qpos[twin.qpos_link] = q
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(tip_urdf, data.site_xpos[twin.tip_site], atol=1e-6)
        np.testing.assert_allclose(tip_urdf, tip_position(q), atol=1e-6)
        # every link frame, not only the tip, is where MuJoCo puts the body
        for name in LINK_BODIES:
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
            pose = robot.get_transform(name, ROOT_LINK)
            np.testing.assert_allclose(pose[:3, 3], data.xpos[body], atol=1e-9)
            np.testing.assert_allclose(pose[:3, :3], data.xmat[body].reshape(3, 3), atol=1e-9)


def test_dh_check_pose(robot: yourdfpy.URDF) -> None:
    q = np.array([np.radians(30), np.radians(90), 0.40, 0.0, 0.0, 0.0, 0.0])
    robot.update_cfg(dict(zip(JOINTS, q)))
    tip = robot.get_transform(TIP_LINK, ROOT_LINK)[:3, 3]
    np.testing.assert_allclose(tip, [-0.0779, -0.0253, 0.0132], atol=1e-4)
