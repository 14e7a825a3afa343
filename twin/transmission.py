"""RAVEN II gold-arm transmission: joint order, ratios and the rigid cable coupling.

This module is the one home of the cable coupling and the motor constants
(docs/raven2-facts.md sections 2 and 3). Units are SI: joints in rad (insertion
in m), motor angles in motor-shaft rad (before the gearbox), torques at the gearbox
output (capstan) in Nm.
"""

from __future__ import annotations

import numpy as np

#: Arm joints in the twin's order (the log's gold array puts an unused slot at index 3).
JOINTS: tuple[str, ...] = ("shoulder", "elbow", "insertion", "roll", "wrist", "jaw_1", "jaw_2")
#: One motor per joint, same order.
MOTORS: tuple[str, ...] = tuple(f"{j}_rotor" for j in JOINTS)
N_JOINTS = len(JOINTS)
#: Positioning joints (J1..J3), index into JOINTS.
POSITIONING = (0, 1, 2)
#: Index of each twin joint in the log's 8-wide gold array (slot 3 unused).
LOG_SLOT: tuple[int, ...] = (0, 1, 2, 4, 5, 6, 7)

#: Gearbox ratio per motor (RE40 49/4 on J1-J3, RE30 26/7 on the tool).
GEARBOX = np.array([12.25, 12.25, 12.25, 26 / 7, 26 / 7, 26 / 7, 26 / 7])
#: Motor capstan radius per motor (m).
CAPSTAN_RADIUS = np.array([5.675e-3] * 3 + [5.005e-3] * 4)
#: Transmission ratio, motor rad per joint unit (rad or m).
TRANSMISSION = np.array([136.20, 121.52, 2158.6, 5.395, 8.992, 8.992, 8.992])
#: Elbow cables wrap the shoulder: m2 = tr2 * (th2 + ELBOW_ON_SHOULDER * th1).
ELBOW_ON_SHOULDER = 0.14545
#: Insertion cable couples to both: m3 = tr3 * (d3 + a*th1 + b*th2).
INSERTION_ON_SHOULDER = 0.0077974
INSERTION_ON_ELBOW = 0.0080774
#: Each tool motor pays out m_ins / TOOL_ON_INSERTION (same sign on all four, a decision).
TOOL_ON_INSERTION = 2.9087

#: Motor torque constant (Nm/A) and DAC counts per ampere.
TORQUE_CONSTANT = np.array([0.0603] * 3 + [0.0538] * 4)
COUNTS_PER_AMP = np.array([2730.0] * 3 + [5461.0] * 4)
#: Capstan torque per DAC count (Nm/count): Kt * gearbox / counts-per-amp.
NM_PER_COUNT = TORQUE_CONSTANT * GEARBOX / COUNTS_PER_AMP
#: Soft clip of the DAC command (counts) and the e-stop level.
DAC_SOFT_CLIP = np.array([2500, 2500, 2000, 3000, 3000, 3800, 3800])
DAC_ESTOP = 20000
#: Motor encoder resolution (counts per motor revolution).
MOTOR_ENCODER_CPR = 4000
#: Joint units per encoder count of each joint's own motor (rad or m): one count through the transmission.
JOINT_PER_COUNT = 2 * np.pi / MOTOR_ENCODER_CPR / TRANSMISSION
#: External encoders: rotary counts per rev (J1, J2) and linear resolution (J3, m).
EXTERNAL_ROTARY_CPR = 80000
EXTERNAL_LINEAR_RES = 5e-6


def coupling_matrix() -> np.ndarray:
    """C (7x7) with motor angles m = C @ q; rows motors, columns joints (rad or m)."""
    c = np.diag(TRANSMISSION).astype(float)
    c[1, 0] = TRANSMISSION[1] * ELBOW_ON_SHOULDER
    c[2, 0] = TRANSMISSION[2] * INSERTION_ON_SHOULDER
    c[2, 1] = TRANSMISSION[2] * INSERTION_ON_ELBOW
    for tool in range(3, N_JOINTS):
        c[tool, :3] = c[2, :3] / TOOL_ON_INSERTION
    return c


COUPLING = coupling_matrix()
COUPLING_INV = np.linalg.inv(COUPLING)


def joints_to_motors(q: np.ndarray) -> np.ndarray:
    """Motor angles (rad) from joint positions (..., 7) through the rigid coupling."""
    return np.asarray(q) @ COUPLING.T


def motors_to_joints(m: np.ndarray) -> np.ndarray:
    """Joint positions (..., 7) from motor angles (rad): the firmware's inverse coupling."""
    return np.asarray(m) @ COUPLING_INV.T


def joint_forces_to_capstan(f_joint: np.ndarray) -> np.ndarray:
    """Capstan torques (Nm) that produce joint-space forces f (Nm or N) through rigid cables.

    With m = C q, generalised motor-shaft forces f_m satisfy C^T f_m = f; the capstan
    torque is gearbox * f_m.
    """
    f_m = np.linalg.solve(COUPLING.T, np.asarray(f_joint, float).T).T
    return f_m * GEARBOX


def cable_coefficients() -> np.ndarray:
    """Fixed-tendon coefficients (7 cables x 14 dofs: 7 joints then 7 rotors), m per unit.

    Cable stretch of motor k is D_k = (r_k / N_k) * (m_k - (C q)_k): the motor pays out
    r/N metres of cable per shaft radian, the joints take it up through the coupling.
    """
    r_over_n = CAPSTAN_RADIUS / GEARBOX
    coef = np.zeros((N_JOINTS, 2 * N_JOINTS))
    coef[:, :N_JOINTS] = -r_over_n[:, None] * COUPLING
    coef[:, N_JOINTS:] = np.diag(r_over_n)
    return coef


def quantise_motor(m: np.ndarray) -> np.ndarray:
    """Motor angle (rad) as the 4000-cpr encoder reports it."""
    step = 2 * np.pi / MOTOR_ENCODER_CPR
    return np.round(np.asarray(m) / step) * step


def quantise_external(q3: np.ndarray) -> np.ndarray:
    """External-encoder reading of J1, J2 (rad) and J3 (m), shape (..., 3)."""
    q3 = np.asarray(q3, float)
    out = np.empty_like(q3)
    rot = 2 * np.pi / EXTERNAL_ROTARY_CPR
    out[..., :2] = np.round(q3[..., :2] / rot) * rot
    out[..., 2] = np.round(q3[..., 2] / EXTERNAL_LINEAR_RES) * EXTERNAL_LINEAR_RES
    return out
