"""Gold-arm forward kinematics from the modified-DH table (King et al., UWEETR-2012-0006).

The one home of the DH table: the MJCF (models/raven2.xml), the URDF and the controller's
gravity model are all checked against it. Frame 0 is the remote centre of motion, x0 up.
All functions take joint arrays shaped (..., 7) in the twin's joint order (rad, insertion m).
"""

from __future__ import annotations

import numpy as np

_DEG = np.pi / 180.0
#: mm per m: the one home of the metre-to-millimetre factor of tip distances and insertion (display only;
#: the twin computes in SI).
MM_PER_M = 1000.0
#: Index of the insertion joint (J3, prismatic, m) in the twin's joint order; the others are rotary (rad).
INSERTION = 2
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


def display_unit(joint: int) -> tuple[str, float]:
    """Display unit of joint ``joint`` (0-based) and its SI-to-display factor: mm on the insertion
    (``MM_PER_M``), deg on the rotary joints."""
    return ("mm", MM_PER_M) if joint == INSERTION else ("deg", float(np.degrees(1.0)))


def tip_mm_per_unit(q: np.ndarray) -> np.ndarray:
    """Tip displacement per unit deviation of each joint at pose q, mm per rad (or per m).

    ``tip_mm_per_unit(q)[..., j] * dq`` is the tip displacement in mm of a deviation dq on
    joint j alone, from the Jacobian at that pose (DESIGN.md: never one constant).
    """
    return MM_PER_M * np.linalg.norm(tip_jacobian(q), axis=-2)


#: The controller's gravity model (facts section 3): masses (kg) and COMs in frames 1..3.
CONTROLLER_LINK_MASS = (0.494, 0.750, 0.231)
CONTROLLER_LINK_COM = ((0.0065, 0.09775, -0.13771), (-0.002, -0.18274, -0.23053), (0.0, 0.0, 0.0))


def gravity_torque(
    q: np.ndarray,
    masses: tuple[float, ...] = CONTROLLER_LINK_MASS,
    coms: tuple[tuple[float, float, float], ...] = CONTROLLER_LINK_COM,
    g: float = -GRAVITY[0],
) -> np.ndarray:
    """Joint forces (..., 7) that hold links 1..3 against gravity (Nm, N on insertion); ``g``
    m/s^2 along -x0 (the physics' 9.81 by default; the RAVEN software's own is 9.80, twin.rig).

    This is the RAVEN gravity compensation, tau_g = -sum_i J_com_i^T m_i g, evaluated per
    joint k as -z_k . (sum_{i >= k} m_i (c_i - o_k) x g) for revolute joints and
    -z_k . (sum_{i >= k} m_i g) for the prismatic one (c_i the COM of link i, o_k the origin of
    frame k): the same sum without building Jacobians, since the batched engine evaluates it
    at every tick of every trial.
    """
    q = np.asarray(q, float)
    f = frames(q, upto=len(masses))
    m = np.asarray(masses, float)
    gravity = GRAVITY * (g / -GRAVITY[0])
    com = np.stack([(f[..., i, :3, :3] @ np.asarray(c)) + f[..., i, :3, 3] for i, c in enumerate(coms)], axis=-2)
    out = np.zeros(q.shape)
    for k, (_, _, _, _, j, kind) in enumerate(DH_ROWS[: len(masses)]):
        z = f[..., k, :3, 2]
        outer = slice(k, len(masses))
        if kind == "prismatic":
            out[..., j] = -np.einsum("...i,i->...", z, m[outer].sum() * gravity)
        else:
            moment = np.einsum("i,...ij->...j", m[outer], com[..., outer, :] - f[..., k, None, :3, 3])
            out[..., j] = -np.einsum("...i,...i->...", z, np.cross(moment, gravity))
    return out


#: Insertion offset of the shaft (m): the wrist point sits (d3 + SHAFT_OFFSET) along z3 from the RCM.
SHAFT_OFFSET = DH_ROWS[3][3]
#: The RAVEN software's ``pos`` (the log's and the real recordings' tool position, um) is the
#: frame-6 origin in frame 0 at the RCM: ``r2_fwd_kin`` (raven2 / raven2_sim
#: ``src/raven/r2_kinematics.cpp``) writes ``getFKTransform(0, 6)``'s origin x 1e6 with the same
#: DH table as ``DH_ROWS``, its base-frame tilt (``zrot_l``) commented out. So the RAVEN base
#: frame of ``pos`` is frame 0 here (identity), checked on ``teleop_range.csv`` in
#: tests/test_teleop.py (every row reachable inside the joint limits; with the 0.30 m
#: ``ravenbase2ravenrcm_L`` offset of the ITP code none would be).
POS_FRAME_TO_FRAME0 = np.eye(4)
#: Round-trip tolerance of ``positioning_ik``: |FK(IK(p)) - p| at most this, m (0.1 um).
IK_TOLERANCE_M = 1e-7
#: Closest approach of a tip position to the RCM that ``positioning_ik`` accepts, m (a choice:
#: at the RCM the shaft's direction, so J1 and J2, is undefined).
RCM_CLEARANCE_M = 1e-3


class IKError(ValueError):
    """A tool position the gold arm cannot reach inside its software limits; ``index`` is the
    0-based position in the input that failed."""

    def __init__(self, message: str, index: int) -> None:
        super().__init__(message)
        self.index = index


def wrist_ik(wrist: np.ndarray, elbow: int = 1, beyond: bool = True) -> np.ndarray:
    """J1, J2 (rad) and J3 (m), shape (..., 3), that put the wrist point (frame-4/5 origin) at
    ``wrist`` (..., 3) m in frame 0. The default branch (``elbow`` 1, ``beyond``) has J2 in
    (0, 180) deg and the wrist beyond the RCM (J3 < -SHAFT_OFFSET), the one inside the software
    limits; ``elbow`` -1 is the mirrored elbow (J2 in (-180, 0) deg, J1 turned to match) and
    ``beyond`` False the wrist on the near side of the RCM (J3 > -SHAFT_OFFSET): the other three
    of the software's four positioning solutions (``inv_kin``; its other four differ in the tool
    joints, which the twin holds).

    The wrist point is (J3 + SHAFT_OFFSET) z3 = -depth z3, and z3's frame-0 z component depends on J2 alone
    (its cosine), so J2 comes from z, then J1 from the x-y direction. No limit check here.
    """
    w = np.asarray(wrist, float)
    depth = np.linalg.norm(w, axis=-1)
    sign = -1.0 if beyond else 1.0
    u = sign * w / np.maximum(depth, 1e-300)[..., None]  # z3 (beyond: the wrist is along -z3 from the RCM)
    a1, a2 = DH_ROWS[1][0], DH_ROWS[2][0]
    # z3 = Rz(th1) Rx(a1) Rz(th2) Rx(a2) e_z; its z component: -sin a1 sin a2 cos th2 + cos a1 cos a2
    c2 = (np.cos(a1) * np.cos(a2) - u[..., 2]) / (np.sin(a1) * np.sin(a2))
    th2 = -elbow * np.arccos(np.clip(c2, -1.0, 1.0))  # elbow 1: J2 = th2 - 180 deg in (0, 180) deg, sin th2 < 0
    # in frame 1: v = Rx(a1) Rz(th2) Rx(a2) e_z; th1 rotates v's x-y part onto u's
    vx = np.sin(th2) * np.sin(a2)
    vy = -np.cos(a1) * np.cos(th2) * np.sin(a2) - np.sin(a1) * np.cos(a2)
    th1 = np.arctan2(u[..., 1], u[..., 0]) - np.arctan2(vy, vx)
    j1 = np.mod(th1 - DH_ROWS[0][2] + np.pi, 2 * np.pi) - np.pi
    j2 = np.mod(th2 - DH_ROWS[1][2], 2 * np.pi)
    if elbow != 1:
        j2 = np.mod(j2 + np.pi, 2 * np.pi) - np.pi
    return np.stack([j1, j2, -SHAFT_OFFSET + sign * depth], axis=-1)


def _tool_offset(tool: np.ndarray) -> np.ndarray:
    """The tip in frame-3 coordinates relative to (0, 0, d3 + SHAFT_OFFSET), m: set by the tool
    joints (roll, wrist, jaws; rad) alone."""
    q0 = np.concatenate([HOME[:2], [0.0], tool])
    f0 = frames(q0)
    return (np.linalg.inv(f0[2]) @ f0[5])[:3, 3] - np.array([0.0, 0.0, SHAFT_OFFSET])


def solve_positioning(tip: np.ndarray, tool: np.ndarray = HOME[3:], iterations: int = 20, elbow: int = 1,
                      beyond: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Joint set points (n, 7) for tip positions (n, 3) m in frame 0 with the tool joints at
    ``tool`` (4 values, rad), and each one's residual |FK - tip| (n,) m; no checks (see
    ``positioning_ik``). Rows within ``RCM_CLEARANCE_M`` of the RCM get residual inf. ``elbow``
    and ``beyond`` pick the branch (``wrist_ik``; default: the one inside the limits)."""
    p = np.atleast_2d(np.asarray(tip, float))
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"tip positions must be shaped (n, 3) m, got {np.shape(tip)}")
    tool = np.asarray(tool, float)
    if tool.shape != (4,):
        raise ValueError(f"tool joints must be 4 values (roll, wrist, jaw 1, jaw 2 rad), got {tool.shape}")
    o = _tool_offset(tool)
    r = np.linalg.norm(p, axis=1)
    ok = np.isfinite(r) & (r >= RCM_CLEARANCE_M) & (r**2 > o[0] ** 2 + o[1] ** 2)
    safe = np.where(ok[:, None], p, [[0.0, 0.0, -0.1]])
    q = np.empty((len(p), 7))
    q[:, 3:] = tool
    # |tip| fixes d3 (the branch with the tip beyond the RCM, along -z3); the tip's direction
    # gives J1, J2, exactly for a straight wrist
    q[:, :3] = wrist_ik(safe, elbow, beyond)
    root = np.sqrt(np.maximum(np.sum(safe**2, axis=1) - o[0] ** 2 - o[1] ** 2, 0.0))
    q[:, 2] = -SHAFT_OFFSET - o[2] + (-root if beyond else root)
    for _ in range(iterations):
        f = frames(q)
        res = safe - f[:, 5, :3, 3]
        todo = np.linalg.norm(res, axis=1) > IK_TOLERANCE_M * 1e-3
        if not todo.any():
            break
        jac = point_jacobian(q[todo], 6, np.zeros(3), f[todo])[:, :, :3]
        q[todo, :3] += np.einsum("nij,nj->ni", np.linalg.pinv(jac, rcond=1e-10), res[todo])
    err = np.where(ok, np.linalg.norm(safe - tip_position(q), axis=1), np.inf)
    return q, err


def positioning_ik(tip: np.ndarray, tool: np.ndarray = HOME[3:], iterations: int = 20,
                   check_limits: bool = True) -> np.ndarray:
    """Joint set points (n, 7) whose forward kinematics puts the tip (frame-6 origin, the
    software's ``pos``) at ``tip`` (n, 3) m in frame 0, with the tool joints (roll, wrist,
    jaws: rad, 4 values) held at ``tool``.

    J3 follows in closed form from the tip's distance to the RCM (the branch with the tip beyond
    the RCM); J1, J2 from its direction (exact for a straight wrist, wrist joint 0), refined by
    Newton steps on the 3x3 positioning Jacobian until |FK - tip| <= ``IK_TOLERANCE_M``. Raises
    ``IKError`` (naming the 0-based index, the joint and the limit) where the point is too close
    to the RCM, the iteration does not converge, or the solution leaves the software limits
    ``LOWER``-``UPPER`` (with ``check_limits``).
    """
    p = np.atleast_2d(np.asarray(tip, float))
    q, err = solve_positioning(p, tool, iterations)
    bad = ~(err <= IK_TOLERANCE_M)
    if bad.any():
        i = int(np.argmax(bad))
        r = float(np.linalg.norm(p[i])) if np.isfinite(p[i]).all() else float("nan")
        if np.isinf(err[i]):
            raise IKError(f"tip position {i} ({p[i]} m, {r * MM_PER_M:.3f} mm from the RCM) is not finite or too close "
                          f"to the RCM (at least {RCM_CLEARANCE_M * MM_PER_M:g} mm, beyond the tool's lateral offset, "
                          f"is needed): the shaft's direction is undefined", i)
        raise IKError(f"inverse kinematics did not converge at tip position {i} ({p[i]} m): residual "
                      f"{err[i]:.3g} m after {iterations} Newton steps (a singular pose?)", i)
    if check_limits:
        names = ("shoulder J1", "elbow J2", "insertion J3")
        out = (q[:, :3] < LOWER[:3]) | (q[:, :3] > UPPER[:3])
        if out.any():
            i, j = (int(v) for v in np.argwhere(out)[0])
            unit, scale = ("m", 1.0) if j == 2 else ("deg", 180 / np.pi)
            raise IKError(
                f"tip position {i} ({p[i] * MM_PER_M} mm in frame 0) needs {names[j]} = {q[i, j] * scale:.4g} {unit}, "
                f"outside its software limits [{LOWER[j] * scale:.4g}, {UPPER[j] * scale:.4g}] {unit}", i)
    return q


#: The software's branch metric weighs insertion (m) by this against angles (rad): ``check_solutions``
#: adds (100 x the d3 difference)^2 to the squared theta differences (raven2 / raven2_sim ``r2_kinematics.cpp``).
IK_INSERTION_WEIGHT = 100.0
#: Largest branch metric (rad^2) at which the software accepts the nearest solution (``check_solutions``:
#: ``eps = M_PI``); beyond it the IK fails and the set point holds.
IK_BRANCH_MAX = np.pi
#: The software's four positioning branches (``elbow``, ``beyond`` of ``wrist_ik``).
IK_BRANCHES = ((1, True), (-1, True), (1, False), (-1, False))


def _thetas(q: np.ndarray) -> np.ndarray:
    """The software's DH thetas of J1, J2 (``joint2theta``: offset, wrapped to [-pi, pi]) and d3 (m)."""
    th = np.array(q[..., :3], float)
    th[..., 0] += DH_ROWS[0][2]
    th[..., 1] += DH_ROWS[1][2]
    th[..., :2] = np.mod(th[..., :2] + np.pi, 2 * np.pi) - np.pi
    return th


def software_ik(tip: np.ndarray, current: np.ndarray, tool: np.ndarray = HOME[3:],
                iterations: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint set points (n, 7) for a path of tip positions (n, 3) m in frame 0, as the RAVEN
    software's ``r2_inv_kin`` makes them tick by tick (raven2_sim, the UIUC rig's copy).

    Each tick solves the four positioning branches (``IK_BRANCHES``; the tool joints held at
    ``tool``), picks the valid one nearest the current joints in the software's metric (squared
    DH-theta differences of J1 and J2 plus (``IK_INSERTION_WEIGHT`` x the d3 difference)^2), and
    saturates it at the software limits ``LOWER``-``UPPER`` (``apply_joint_limits``). Where no
    branch is valid (the tip within ``RCM_CLEARANCE_M`` of the RCM or no convergence) or the
    nearest is farther than ``IK_BRANCH_MAX``, the IK fails and the set point holds. The current
    joints of tick k are the set point of tick k - 1 (the twin's stand-in for the measured joints
    the software compares with); of tick 0, ``current`` (7 values). Returns the set points, a
    (n,) mask of the ticks where the IK failed and the set point held, and a (n,) mask of the
    ticks whose solution the limits saturated."""
    p = np.atleast_2d(np.asarray(tip, float))
    sols, ok = [], []
    for elbow, beyond in IK_BRANCHES:
        q, err = solve_positioning(p, tool, iterations, elbow, beyond)
        sols.append(q)
        ok.append(err <= IK_TOLERANCE_M)
    qs = np.stack(sols, axis=1)  # (n, 4, 7)
    valid = np.stack(ok, axis=1)
    th = _thetas(qs)
    th[..., 2] *= IK_INSERTION_WEIGHT
    th[~valid] = np.inf
    n, nb = len(p), len(IK_BRANCHES)
    sat = np.minimum(np.maximum(qs, LOWER), UPPER)  # each branch saturated at the limits
    sat_th = _thetas(sat)
    sat_th[..., 2] *= IK_INSERTION_WEIGHT
    th_list, sat_list = th.tolist(), sat_th.tolist()
    choice = np.full(n, -1)
    c = _thetas(np.asarray(current, float))
    c[2] *= IK_INSERTION_WEIGHT
    c0, c1, c2 = (float(v) for v in c)
    inf = float("inf")
    for k in range(n):  # plain floats: the choice depends on the tick before
        best, dbest = -1, inf
        for b in range(nb):
            t0, t1, t2 = th_list[k][b]
            d = (t0 - c0) ** 2 + (t1 - c1) ** 2 + (t2 - c2) ** 2
            if d < dbest:
                best, dbest = b, d
        if best >= 0 and dbest <= IK_BRANCH_MAX:
            choice[k] = best
            c0, c1, c2 = sat_list[k][best]
    held = choice < 0
    idx = np.where(held, 0, choice)
    out = sat[np.arange(n), idx]
    raw = qs[np.arange(n), idx]
    saturated = ~held & np.any(out != raw, axis=1)
    # a held tick repeats the last chosen set point (tick 0 held: ``current``)
    last = np.maximum.accumulate(np.where(held, -1, np.arange(n)))
    out = np.where((last >= 0)[:, None], out[np.maximum(last, 0)], np.asarray(current, float))
    return out, held, saturated
