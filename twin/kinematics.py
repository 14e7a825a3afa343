"""Gold-arm forward kinematics from the modified-DH table (King et al., UWEETR-2012-0006).

The one home of the DH table: the MJCF (models/raven2.xml), the URDF and the controller's
gravity model are all checked against it. Frame 0 is the remote centre of motion, x0 up.
All functions take joint arrays shaped (..., 7) in the twin's joint order (rad, insertion m).
"""

from __future__ import annotations

import numpy as np

_DEG = np.pi / 180.0
#: Modified DH rows (alpha(i-1) rad, a(i-1) m, theta offset rad, d offset m, joint index or
#: None, joint type). theta_i = q + offset for revolute rows; d_i = q + offset for prismatic.
DH_ROWS: tuple[tuple[float, float, float, float, int | None, str], ...] = (
    (0.0, 0.0, 205 * _DEG, 0.0, 0, "revolute"),
    (75 * _DEG, 0.0, 180 * _DEG, 0.0, 1, "revolute"),
    (128 * _DEG, 0.0, 90 * _DEG, 0.0, 2, "prismatic"),
    (0.0, 0.0, 0.0, -0.47, 3, "revolute"),
    (90 * _DEG, 0.0, -90 * _DEG, 0.0, 4, "revolute"),
    (90 * _DEG, 0.013, 0.0, 0.0, None, "fixed"),
)
#: Home pose (facts section 1): J1 30 deg, J2 90 deg, J3 0.40 m, roll 0, wrist 0, jaws 45 deg.
HOME = np.array([30 * _DEG, 90 * _DEG, 0.40, 0.0, 0.0, 45 * _DEG, 45 * _DEG])
#: Gravity in frame 0 (m/s^2).
GRAVITY = np.array([-9.81, 0.0, 0.0])
#: Joint limits (facts section 1), rad or m.
LOWER = np.array([0.0, 45 * _DEG, 0.23, -182 * _DEG, -70 * _DEG, -105 * _DEG, -105 * _DEG])
UPPER = np.array([90 * _DEG, 135 * _DEG, 0.56, 182 * _DEG, 70 * _DEG, 105 * _DEG, 105 * _DEG])


def _dh(alpha: float, a: float, theta: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Rx(alpha) Tx(a) Rz(theta) Tz(d) for arrays of theta and d, shape (..., 4, 4)."""
    theta, d = np.broadcast_arrays(np.asarray(theta, float), np.asarray(d, float))
    ca, sa = np.cos(alpha), np.sin(alpha)
    ct, st = np.cos(theta), np.sin(theta)
    t = np.zeros(theta.shape + (4, 4))
    t[..., 0, 0], t[..., 0, 1], t[..., 0, 3] = ct, -st, a
    t[..., 1, 0], t[..., 1, 1], t[..., 1, 2], t[..., 1, 3] = st * ca, ct * ca, -sa, -sa * d
    t[..., 2, 0], t[..., 2, 1], t[..., 2, 2], t[..., 2, 3] = st * sa, ct * sa, ca, ca * d
    t[..., 3, 3] = 1.0
    return t


def frames(q: np.ndarray, upto: int = 6) -> np.ndarray:
    """Frames 1..``upto`` in frame 0 for joints q (..., 7): shape (..., upto, 4, 4)."""
    q = np.asarray(q, float)
    out = np.empty(q.shape[:-1] + (upto, 4, 4))
    for i, (alpha, a, th0, d0, j, kind) in enumerate(DH_ROWS[:upto]):
        qj = q[..., j] if j is not None else np.zeros(q.shape[:-1])
        theta = th0 + (qj if kind == "revolute" else 0.0)
        d = d0 + (qj if kind == "prismatic" else 0.0)
        step = _dh(alpha, a, theta, d)
        out[..., i, :, :] = step if i == 0 else out[..., i - 1, :, :] @ step
    return out


def tip_position(q: np.ndarray) -> np.ndarray:
    """Tip (frame-6 origin, the jaw axis) in frame 0, m, shape (..., 3)."""
    return frames(q)[..., 5, :3, 3]


def tip_pose(q: np.ndarray) -> np.ndarray:
    """Tip frame (..., 4, 4) in frame 0."""
    return frames(q)[..., 5, :, :]


def point_jacobian(q: np.ndarray, link: int, point_local: np.ndarray, f: np.ndarray | None = None) -> np.ndarray:
    """Jacobian d p / d q of a point fixed in frame ``link`` (1-based DH frame), (..., 3, 7).

    Revolute joint k contributes z_k x (p - o_k); the prismatic insertion contributes z_3.
    ``f`` may pass ``frames(q)`` when it is already computed.
    """
    f = frames(q, upto=link) if f is None else f
    p_local = np.append(np.asarray(point_local, float), 1.0)
    p = (f[..., link - 1, :, :] @ p_local)[..., :3]
    jac = np.zeros(np.shape(q)[:-1] + (3, 7))
    for i, (_, _, _, _, j, kind) in enumerate(DH_ROWS[:link]):
        if j is None:
            continue
        z = f[..., i, :3, 2]
        o = f[..., i, :3, 3]
        jac[..., :, j] = z if kind == "prismatic" else np.cross(z, p - o)
    return jac


def tip_jacobian(q: np.ndarray) -> np.ndarray:
    """Translational Jacobian of the tip, m per joint unit, shape (..., 3, 7)."""
    return point_jacobian(q, 6, np.zeros(3))


def tip_mm_per_unit(q: np.ndarray) -> np.ndarray:
    """Tip displacement per unit deviation of each joint at pose q, mm per rad (or per m).

    ``tip_mm_per_unit(q)[..., j] * dq`` is the tip displacement in mm of a deviation dq on
    joint j alone, from the Jacobian at that pose (DESIGN.md: never one constant).
    """
    return 1000.0 * np.linalg.norm(tip_jacobian(q), axis=-2)


#: The controller's gravity model (facts section 3): masses (kg) and COMs in frames 1..3.
CONTROLLER_LINK_MASS = (0.494, 0.750, 0.231)
CONTROLLER_LINK_COM = ((0.0065, 0.09775, -0.13771), (-0.002, -0.18274, -0.23053), (0.0, 0.0, 0.0))


def gravity_torque(
    q: np.ndarray,
    masses: tuple[float, ...] = CONTROLLER_LINK_MASS,
    coms: tuple[tuple[float, float, float], ...] = CONTROLLER_LINK_COM,
) -> np.ndarray:
    """Joint forces (..., 7) that hold links 1..3 against gravity (Nm, N on insertion).

    This is the RAVEN gravity compensation, tau_g = -sum_i J_com_i^T m_i g, evaluated per
    joint k as -z_k . (sum_{i >= k} m_i (c_i - o_k) x g) for revolute joints and
    -z_k . (sum_{i >= k} m_i g) for the prismatic one (c_i the COM of link i, o_k the origin of
    frame k): the same sum without building Jacobians, since the batched engine evaluates it
    at every tick of every trial.
    """
    q = np.asarray(q, float)
    f = frames(q, upto=len(masses))
    m = np.asarray(masses, float)
    com = np.stack([(f[..., i, :3, :3] @ np.asarray(c)) + f[..., i, :3, 3] for i, c in enumerate(coms)], axis=-2)
    out = np.zeros(q.shape)
    for k, (_, _, _, _, j, kind) in enumerate(DH_ROWS[: len(masses)]):
        z = f[..., k, :3, 2]
        outer = slice(k, len(masses))
        if kind == "prismatic":
            out[..., j] = -np.einsum("...i,i->...", z, m[outer].sum() * GRAVITY)
        else:
            moment = np.einsum("i,...ij->...j", m[outer], com[..., outer, :] - f[..., k, None, :3, 3])
            out[..., j] = -np.einsum("...i,...i->...", z, np.cross(moment, GRAVITY))
    return out
