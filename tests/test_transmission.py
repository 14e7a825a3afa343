"""The coupling, its inverse, the torque map and the quantisers."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.control import EStop, dac_write
from twin.kinematics import LOWER, UPPER
from twin.transmission import (
    COUPLING,
    DAC_SOFT_CLIP,
    GEARBOX,
    NM_PER_COUNT,
    TRANSMISSION,
    joint_forces_to_capstan,
    joints_to_motors,
    motors_to_joints,
    quantise_external,
    quantise_motor,
)

joints = st.lists(st.floats(0, 1), min_size=7, max_size=7).map(lambda u: LOWER + np.array(u) * (UPPER - LOWER))


def test_coupling_matches_the_facts():
    q = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])
    m = joints_to_motors(q)
    assert np.isclose(m[0], 136.20 * 0.1)
    assert np.isclose(m[1], 121.52 * (0.2 + 0.14545 * 0.1))
    assert np.isclose(m[2], 2158.6 * (0.3 + 0.0077974 * 0.1 + 0.0080774 * 0.2))
    assert np.isclose(m[3], 5.395 * 0.4 + m[2] / 2.9087)
    assert np.isclose(m[6], 8.992 * 0.7 + m[2] / 2.9087)


def test_transmission_ratios_follow_from_gearbox_and_radii():
    np.testing.assert_allclose(TRANSMISSION[0], 12.25 * 63.095 / 5.675, rtol=1e-4)
    np.testing.assert_allclose(TRANSMISSION[2], 12.25 / 5.675e-3, rtol=1e-4)
    np.testing.assert_allclose(NM_PER_COUNT[0], 2.706e-4, rtol=1e-3)


@given(joints)
def test_inverse_coupling_round_trips(q):
    np.testing.assert_allclose(motors_to_joints(joints_to_motors(q)), q, atol=1e-12)


@settings(max_examples=50)
@given(joints, st.lists(st.floats(-1, 1), min_size=7, max_size=7))
def test_capstan_torques_do_the_same_work_as_the_joint_forces(q, f):
    # virtual work: f . dq == sum(tau / N * dm) for any small dq with dm = C dq
    f = np.array(f)
    tau = joint_forces_to_capstan(f)
    dq = np.linspace(-1, 1, 7) * 1e-3
    np.testing.assert_allclose(f @ dq, (tau / GEARBOX) @ (COUPLING @ dq), rtol=1e-9, atol=1e-15)


def test_quantisers_step_sizes():
    step = 2 * np.pi / 4000
    assert np.isclose(quantise_motor(np.array([0.4 * step]))[0], 0.0)
    assert np.isclose(quantise_motor(np.array([0.6 * step]))[0], step)
    enc = quantise_external(np.array([[1e-5, 0.0, 0.4000026]]))
    assert np.isclose(enc[0, 0], 0.0) and np.isclose(enc[0, 2], 0.400005)


def test_dac_quantises_soft_clips_and_adds_injection_after_the_clip():
    tau = np.array([0.01, 10.0, -10.0, 0.0, 0.0, 0.0, 0.0])
    counts, written = dac_write(tau)
    assert counts[0] == round(0.01 / NM_PER_COUNT[0])
    assert counts[1] == DAC_SOFT_CLIP[1] and counts[2] == -DAC_SOFT_CLIP[2]
    np.testing.assert_allclose(written, counts * NM_PER_COUNT)
    counts_b, _ = dac_write(tau, np.array([0.0, 0.5, 0, 0, 0, 0, 0]))
    assert counts_b[1] == DAC_SOFT_CLIP[1] + round(0.5 / NM_PER_COUNT[1])  # past the clip


def test_dac_estop():
    import pytest

    with pytest.raises(EStop, match="e-stop"):
        dac_write(np.zeros(7), np.array([6.0, 0, 0, 0, 0, 0, 0]))
