"""The MJCF: loads through dm_control.mjcf, matches the DH table and the facts, steps stably."""

import mujoco
import numpy as np
import pytest
from dm_control import mjcf

from twin.kinematics import HOME, LOWER, UPPER, tip_mm_per_unit, tip_position
from twin.model import MODEL_PATH, Twin, build_mjcf
from twin.params import TwinParams
from twin.transmission import JOINTS, MOTORS, cable_coefficients

CHECK_POSE = np.array([np.radians(30), np.radians(90), 0.40, 0.0, 0.0, 0.0, 0.0])


def test_dm_control_mjcf_pair_builds_and_steps_the_model():
    root = mjcf.from_path(str(MODEL_PATH))
    physics = mjcf.Physics.from_mjcf_model(root)
    physics.named.data.qpos["insertion"] = 0.40
    physics.named.data.qpos["insertion_rotor"] = 2158.6 * 0.40
    for _ in range(50):
        physics.step()
    assert np.all(np.isfinite(physics.data.qpos))
    assert physics.data.time == pytest.approx(0.05)


def test_tip_site_matches_the_dh_check_pose_to_a_tenth_of_a_millimetre():
    twin = Twin("unloaded")
    twin.set_pose(CHECK_POSE)
    expected = np.array([-0.0779, -0.0253, 0.0132])
    assert np.abs(twin.data.site_xpos[twin.tip_site] - expected).max() < 1e-4
    wrist = twin.data.site_xpos[mujoco.mj_name2id(twin.model, mujoco.mjtObj.mjOBJ_SITE, "wrist_point")]
    assert np.abs(wrist - np.array([-0.0657, -0.0213, 0.0112])).max() < 1e-4


def test_mujoco_tip_agrees_with_the_dh_kinematics_at_random_poses():
    twin = Twin("unloaded")
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(LOWER, UPPER)
        twin.set_pose(q)
        np.testing.assert_allclose(twin.data.site_xpos[twin.tip_site], tip_position(q), atol=1e-9)


def test_tip_displacement_per_degree_scales_with_depth_as_the_facts_say():
    # facts: about 1.2 mm/deg (J1) and 0.96 mm/deg (J2) at home for the wrist point at 0.07 m
    # depth; the tip sits 0.083 m out, so it moves 0.083/0.07 as far.
    mm_per_deg = tip_mm_per_unit(HOME)[:2] * np.pi / 180
    np.testing.assert_allclose(mm_per_deg * 0.07 / 0.083, [1.2, 0.96], rtol=0.03)
    deeper = HOME.copy()
    deeper[2] = 0.33
    assert np.all(tip_mm_per_unit(deeper)[:2] > tip_mm_per_unit(HOME)[:2])


def test_cable_tendons_carry_the_coupling_of_the_transmission_module():
    twin = Twin("unloaded")
    m = twin.model
    expected = cable_coefficients()
    dofs = list(twin.dof_link) + list(twin.dof_rotor)
    for k, tendon in enumerate(twin.tendon):
        coef = np.zeros(len(dofs))
        for w in range(m.tendon_adr[tendon], m.tendon_adr[tendon] + m.tendon_num[tendon]):
            assert m.wrap_type[w] == mujoco.mjtWrap.mjWRAP_JOINT
            coef[dofs.index(m.jnt_dofadr[m.wrap_objid[w]])] = m.wrap_prm[w]
        np.testing.assert_allclose(coef, expected[k], rtol=2e-5, atol=1e-12, err_msg=f"cable of {JOINTS[k]}")


def test_unstretched_cables_at_the_rigid_coupling_and_a_dead_band():
    twin = Twin("unloaded")
    twin.set_pose(HOME)
    lengths = twin.data.ten_length[twin.tendon]
    np.testing.assert_allclose(lengths, 0.0, atol=1e-9)
    lo, hi = twin.model.tendon_lengthspring[twin.tendon].T
    assert np.all(lo < 0) and np.all(hi > 0)


def test_mass_matrix_at_home_matches_the_facts():
    twin = Twin("unloaded")
    twin.set_pose(HOME)
    full = np.zeros((twin.model.nv, twin.model.nv))
    mujoco.mj_fullM(twin.model, twin.data, full)
    d = twin.dof_link
    assert full[d[0], d[0]] == pytest.approx(0.216, rel=0.01)
    assert full[d[1], d[1]] == pytest.approx(0.100, rel=0.01)


def test_payload_per_load_condition():
    masses = {}
    for load in ("idle", "unloaded", "500g"):
        twin = Twin(load)
        masses[load] = twin.model.body_mass[mujoco.mj_name2id(twin.model, mujoco.mjtObj.mjOBJ_BODY, "payload")]
    assert masses["idle"] < 1e-6 and masses["unloaded"] < 1e-6
    assert masses["500g"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="unknown load"):
        Twin("1kg")


def test_everything_is_named_and_collisions_are_off():
    m = Twin("unloaded", servo_in_engine=True).model
    for obj, count in ((mujoco.mjtObj.mjOBJ_JOINT, m.njnt), (mujoco.mjtObj.mjOBJ_TENDON, m.ntendon),
                       (mujoco.mjtObj.mjOBJ_ACTUATOR, m.nu), (mujoco.mjtObj.mjOBJ_SENSOR, m.nsensor)):
        names = [mujoco.mj_id2name(m, obj, i) for i in range(count)]
        assert all(names), f"unnamed {obj}"
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert {f"{j}_servo" for j in JOINTS} <= {m.actuator(i).name for i in range(m.nu)}
    assert set(MOTORS) <= {m.joint(i).name for i in range(m.njnt)}


def test_bad_timestep_is_refused():
    with pytest.raises(ValueError, match="divide the 1 ms"):
        build_mjcf("unloaded", TwinParams(timestep=0.0007))


def test_halving_the_timestep_changes_reported_telemetry_by_under_a_tenth_of_the_tracking_error():
    from twin.commands import sweep
    from twin.replay import run_batched
    from twin.trial import telemetry_from_run

    c = sweep(10.0, seed=3)
    tel = {}
    for dt in (1e-3, 5e-4):
        twin = Twin("500g", TwinParams(timestep=dt), servo_in_engine=True)
        tel[dt] = telemetry_from_run(run_batched(twin, [(c, None)])[0])
    rms = lambda x: np.sqrt(np.mean(x**2, axis=0))  # noqa: E731
    track = rms(tel[1e-3].jpos_d - tel[1e-3].jpos)[:3]
    change = rms(tel[5e-4].jpos - tel[1e-3].jpos)[:3]
    assert np.all(change < 0.1 * track), (change, track)


def test_the_friction_band_is_coulomb_friction_over_the_servos_stiffness():
    """twin.model.Twin.friction_band: twice the gains, half the band; the model's own friction."""
    from dataclasses import replace

    base = TwinParams.default()
    stiff = replace(base, gains=replace(base.gains, kp=tuple(2 * k for k in base.gains.kp)))
    a, b = Twin("unloaded", base, servo_in_engine=True), Twin("unloaded", stiff, servo_in_engine=True)
    for j in range(3):
        assert a.friction_band(j) > 0
        assert b.friction_band(j) == pytest.approx(a.friction_band(j) / 2, rel=1e-12)
    assert np.degrees(a.friction_band(0)) == pytest.approx(0.111, abs=0.002)  # the shoulder's, shipped parameters
