"""URDF of the gold arm's kinematic chain, generated from the compiled MuJoCo model.

One source of truth: links, joints, inertials and visuals all come from models/raven2.xml as
MuJoCo compiles it (``twin.model.Twin(load="unloaded").model``), so the URDF cannot drift
from the twin. The root link ``rcm`` is DH frame 0 (the remote centre of motion, x0 up); a
``tip`` link is fixed at the ``tip`` site (DH frame 6 origin). Lengths in m, angles in rad,
masses in kg, inertia in kg m^2. The payload body (a load condition, not a link) is left out.

Regenerate the committed file with ``python -m experiments.cli.urdf [PATH]`` (default models/raven2.urdf).
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from twin.resources import models_dir
from twin.transmission import DAC_SOFT_CLIP, GEARBOX, JOINTS, NM_PER_COUNT, TRANSMISSION

#: Where the generated URDF is committed.
URDF_PATH = models_dir() / "raven2.urdf"
#: URDF root link: DH frame 0, the world of the MJCF.
ROOT_LINK = "rcm"
#: MJCF bodies emitted as URDF links, parents before children.
LINK_BODIES: tuple[str, ...] = (
    "shoulder_link", "elbow_link", "insertion_link", "tool_shaft", "wrist_link", "grasper", "jaw_1_link", "jaw_2_link",
)
#: The fixed end-effector link (at the MJCF ``tip`` site) and the body that carries it.
TIP_LINK = "tip"
TIP_PARENT = "grasper"
#: URDF requires a velocity limit; the facts give none, so this (rad/s or m/s) is a placeholder.
NOMINAL_VELOCITY = 1.0
#: Effort limit per joint (Nm, N on insertion): the DAC soft clip seen at the joint through the
#: transmission ratio (coupling terms ignored).
EFFORT_LIMIT = DAC_SOFT_CLIP * NM_PER_COUNT * TRANSMISSION / GEARBOX

_ZERO = 1e-12  # entries smaller than this are written as 0 (numerical noise of the compiler)


def _fmt(x: float) -> str:
    """Fixed float format: 10 significant digits, no negative zero."""
    x = float(x)
    if abs(x) < _ZERO:
        return "0"
    return f"{x:.10g}"


def _vec(v: np.ndarray) -> str:
    return " ".join(_fmt(x) for x in v)


def quat_to_rpy(quat: np.ndarray) -> np.ndarray:
    """URDF rpy (rad) of a MuJoCo quaternion (w, x, y, z): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, float) / np.linalg.norm(quat))
    return mat_to_rpy(mat.reshape(3, 3))


def mat_to_rpy(R: np.ndarray) -> np.ndarray:
    """URDF rpy (rad) of a rotation matrix: R = Rz(yaw) Ry(pitch) Rx(roll), angles in (-pi, pi]."""
    R = np.where(np.abs(R) < _ZERO, 0.0, np.asarray(R, float)) + 0.0  # drop noise and -0.0
    cp = np.hypot(R[0, 0], R[1, 0])
    pitch = np.arctan2(-R[2, 0], cp)
    if cp > 1e-9:
        roll = np.arctan2(R[2, 1], R[2, 2])
        yaw = np.arctan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: pitch = +-90 deg, put the whole turn in yaw
        roll = 0.0
        yaw = np.arctan2(-R[0, 1], R[1, 1])
    rpy = np.array([roll, pitch, yaw])
    return np.where(np.isclose(rpy, -np.pi, rtol=0.0, atol=1e-12), np.pi, rpy)


def rpy_to_mat(rpy: np.ndarray) -> np.ndarray:
    """Rotation matrix of URDF rpy (rad): Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _origin(pos: np.ndarray, quat: np.ndarray) -> str:
    return f'<origin xyz="{_vec(pos)}" rpy="{_vec(quat_to_rpy(quat))}"/>'


def _model() -> mujoco.MjModel:
    from twin.model import Twin  # deferred: building the twin pulls in dm_control
    from twin.params import TwinParams

    # the MJCF's own values (TwinParams()), so calibration does not rewrite the URDF
    return Twin(load="unloaded", params=TwinParams()).model


def _model_name(model: mujoco.MjModel) -> str:
    names = bytes(model.names)
    return names[: names.index(b"\0")].decode() or "raven2"


def _color_key(rgba: np.ndarray) -> str:
    return _vec(np.round(np.asarray(rgba, np.float64), 4))


def _visuals(model: mujoco.MjModel, body: int, materials: dict[str, str]) -> list[str]:
    """URDF <visual> elements approximating the body's geoms (capsule = cylinder + two spheres)."""
    out: list[str] = []
    for g in range(model.body_geomadr[body], model.body_geomadr[body] + model.body_geomnum[body]):
        kind, size = int(model.geom_type[g]), model.geom_size[g]
        pos, quat = model.geom_pos[g], model.geom_quat[g]
        mat = materials.setdefault(_color_key(model.geom_rgba[g]), f"color_{len(materials)}")
        shapes: list[tuple[np.ndarray, str]] = []
        if kind == int(mujoco.mjtGeom.mjGEOM_BOX):
            shapes.append((pos, f'<box size="{_vec(2 * size)}"/>'))
        elif kind == int(mujoco.mjtGeom.mjGEOM_SPHERE):
            shapes.append((pos, f'<sphere radius="{_fmt(size[0])}"/>'))
        elif kind in (int(mujoco.mjtGeom.mjGEOM_CYLINDER), int(mujoco.mjtGeom.mjGEOM_CAPSULE)):
            shapes.append((pos, f'<cylinder radius="{_fmt(size[0])}" length="{_fmt(2 * size[1])}"/>'))
            if kind == int(mujoco.mjtGeom.mjGEOM_CAPSULE):
                rot = np.empty(9)
                mujoco.mju_quat2Mat(rot, quat)
                axis = rot.reshape(3, 3)[:, 2] * size[1]
                for end in (pos - axis, pos + axis):
                    shapes.append((end, f'<sphere radius="{_fmt(size[0])}"/>'))
        else:
            continue  # no URDF primitive for planes, ellipsoids, meshes: leave them out
        for p, geometry in shapes:
            out.append(
                f"    <visual>\n      {_origin(p, quat)}\n      <geometry>{geometry}</geometry>\n"
                f'      <material name="{mat}"/>\n    </visual>'
            )
    return out


def _link(model: mujoco.MjModel, name: str, body: int | None, materials: dict[str, str]) -> str:
    if body is None or (model.body_mass[body] <= 0 and model.body_geomnum[body] == 0):
        return f'  <link name="{name}"/>'
    parts = [f'  <link name="{name}">']
    if model.body_mass[body] > 0:
        inertia = model.body_inertia[body]
        parts.append(
            "    <inertial>\n"
            f"      {_origin(model.body_ipos[body], model.body_iquat[body])}\n"
            f'      <mass value="{_fmt(model.body_mass[body])}"/>\n'
            f'      <inertia ixx="{_fmt(inertia[0])}" ixy="0" ixz="0" iyy="{_fmt(inertia[1])}" iyz="0"'
            f' izz="{_fmt(inertia[2])}"/>\n'
            "    </inertial>"
        )
    parts += _visuals(model, body, materials)
    parts.append("  </link>")
    return "\n".join(parts)


def _fixed_joint(name: str, parent: str, child: str, origin: str) -> str:
    return (
        f'  <joint name="{name}" type="fixed">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f"    {origin}\n  </joint>"
    )


def _joint(model: mujoco.MjModel, body: int, parent: str, child: str) -> str:
    origin = _origin(model.body_pos[body], model.body_quat[body])
    njnt = model.body_jntnum[body]
    if njnt == 0:
        return _fixed_joint(f"{child}_fixed", parent, child, origin)
    if njnt > 1:
        raise ValueError(f"body {child} has {njnt} joints; a URDF link has one")
    j = model.body_jntadr[body]
    name = model.joint(j).name
    kinds = {int(mujoco.mjtJoint.mjJNT_HINGE): "revolute", int(mujoco.mjtJoint.mjJNT_SLIDE): "prismatic"}
    kind = int(model.jnt_type[j])
    if kind not in kinds:
        raise ValueError(f"joint {name}: only hinge and slide joints map to URDF")
    if np.any(np.abs(model.jnt_pos[j]) > _ZERO):
        raise ValueError(f"joint {name}: an anchor off the body origin ({model.jnt_pos[j]}) is not supported")
    if not model.jnt_limited[j]:
        raise ValueError(f"joint {name}: a URDF revolute/prismatic joint needs limits")
    lo, hi = model.jnt_range[j]
    effort = EFFORT_LIMIT[JOINTS.index(name)] if name in JOINTS else 0.0
    dof = model.jnt_dofadr[j]
    return (
        f'  <joint name="{name}" type="{kinds[kind]}">\n'
        f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n    {origin}\n'
        f'    <axis xyz="{_vec(model.jnt_axis[j])}"/>\n'
        f'    <limit lower="{_fmt(lo)}" upper="{_fmt(hi)}" effort="{_fmt(effort)}" velocity="{_fmt(NOMINAL_VELOCITY)}"/>\n'
        f'    <dynamics damping="{_fmt(model.dof_damping[dof])}" friction="{_fmt(model.dof_frictionloss[dof])}"/>\n'
        "  </joint>"
    )


def urdf_text(model: mujoco.MjModel | None = None) -> str:
    """The URDF (XML text) of the gold arm's chain, from ``model`` (default: the unloaded twin)."""
    model = model if model is not None else _model()
    body_of = {name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) for name in LINK_BODIES}
    if min(body_of.values()) < 0:
        raise ValueError(f"the model lacks bodies {[n for n, b in body_of.items() if b < 0]}")
    materials: dict[str, str] = {}
    links = [_link(model, ROOT_LINK, None, materials)]
    joints = []
    for name in LINK_BODIES:
        body = body_of[name]
        parent_id = model.body_parentid[body]
        parent = ROOT_LINK if parent_id == 0 else model.body(parent_id).name
        if parent != ROOT_LINK and parent not in LINK_BODIES:
            raise ValueError(f"body {name}: parent {parent} is not a link of the chain")
        links.append(_link(model, name, body, materials))
        joints.append(_joint(model, body, parent, name))
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, TIP_LINK)
    if site < 0 or model.body(model.site_bodyid[site]).name != TIP_PARENT:
        raise ValueError(f"the model needs a site {TIP_LINK!r} on body {TIP_PARENT!r}")
    links.append(_link(model, TIP_LINK, None, materials))
    joints.append(_fixed_joint(f"{TIP_LINK}_fixed", TIP_PARENT, TIP_LINK, _origin(model.site_pos[site], model.site_quat[site])))
    mats = [f'  <material name="{name}"><color rgba="{rgba}"/></material>' for rgba, name in materials.items()]
    header = (
        '<?xml version="1.0"?>\n'
        "<!-- Generated by twin/urdf.py from the compiled models/raven2.xml (unloaded). Do not edit:\n"
        "     regenerate with `python -m experiments.cli.urdf`. Root link rcm = DH frame 0 (x up); SI units. -->\n"
        f'<robot name="{_model_name(model)}">'
    )
    return "\n".join([header, *mats, *links, *joints, "</robot>"]) + "\n"


def write_urdf(path: str | Path = URDF_PATH) -> Path:
    """Write ``urdf_text()`` to ``path`` (default models/raven2.urdf); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(urdf_text())
    return path

