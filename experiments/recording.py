"""Rerun recordings of a trial: the arm, clean and attacked tip paths, deviation, telemetry, scores.

Everything lies on one timeline, ``sim_time`` (s, trial time: 0 at the first command). Entity
tree (3D in metres, frame 0 = the RCM, x up):

- ``world/arm/<link>``: each URDF link's pose (Transform3D, from the URDF's forward kinematics
  of the attacked run's *true* link positions), with its URDF visuals logged once beneath it
  (``.../boxes``, ``.../cylinders``, ``.../spheres``); ``world/arm/skeleton`` a line strip through
  the joint origins to the tip; ``world/clean_arm/skeleton`` the same for the clean run.
- ``world/tip_path/clean`` and ``world/tip_path/attacked``: the complete true tip paths (static
  line strips); ``world/tip/clean`` and ``world/tip/attacked``: the current tip (points).
- ``plots/deviation_mm``: true tip distance attacked vs clean (mm).
- ``plots/jpos/J1_deg``, ``J2_deg``, ``J3_mm``: reported jpos (``reported``), desired jpos_d
  (``desired``) and the clean run's reported jpos (``clean``); ``plots/tau/J1_Nm`` .. ``J3_Nm``:
  the logged capstan torque (``logged``, ``clean``); ``plots/injection/<joint>_<unit>``: the
  injected pattern.
- ``plots/scores/<name>``, ``plots/alarms/<name>`` and ``events/...`` text events.

``record_comparison`` writes several runs of the same commands into one recording (a clean run and
attacked ones: their arms, tip paths, physical and reported tip displacement, detector scores with
thresholds and alarms; its docstring lists the entities), with a blueprint that opens on the comparison.

Series are sent column-wise (``send_columns``) so a 60 s trial records in well under a second.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import yourdfpy
from scipy.spatial.transform import Rotation

from twin.injection import TORQUE_POINTS, Injection
from twin.kinematics import MM_PER_M, display_unit, tip_position
from twin.transmission import JOINTS
from twin.trial import TrialResult
from twin.urdf import ROOT_LINK, TIP_LINK, URDF_PATH

TIMELINE = "sim_time"
APPLICATION_ID = "raven2_twin"
PLOT_RATE_HZ = 200.0  #: Hz, rate of the telemetry and deviation series
CLEAN_COLOR = (60, 180, 75)
ATTACKED_COLOR = (230, 25, 75)
DESIRED_COLOR = (128, 128, 128)
ALARM_COLOR = (255, 140, 0)
_PLOT_JOINTS = ((0, "J1_deg", np.degrees), (1, "J2_deg", np.degrees), (2, "J3_mm", lambda x: MM_PER_M * np.asarray(x)))


def _every(time: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices that downsample samples at ``time`` (s) to about ``rate_hz`` (never upsample)."""
    if not np.isfinite(rate_hz) or rate_hz <= 0:
        raise ValueError(f"rate must be a positive number of Hz, got {rate_hz}")
    if len(time) < 2:
        return np.arange(len(time))
    src = (len(time) - 1) / (time[-1] - time[0])
    return np.arange(0, len(time), max(1, round(src / rate_hz)))


def _axis_rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) about unit ``axis`` by ``angle`` (n,) rad."""
    x, y, z = axis / np.linalg.norm(axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def link_poses(robot: yourdfpy.URDF, q: np.ndarray) -> dict[str, np.ndarray]:
    """Pose (n, 4, 4) in the root link of every URDF link for joint rows q (n, 7) in twin order (rad, m).

    Vectorised forward kinematics over the URDF's joints (origin, then motion about/along the
    axis); agrees with yourdfpy's ``get_transform`` (tests/test_recording.py).
    """
    q = np.atleast_2d(np.asarray(q, float))
    n = len(q)
    poses = {robot.base_link: np.broadcast_to(np.eye(4), (n, 4, 4))}
    pending = list(robot.robot.joints)
    while pending:
        ready = [j for j in pending if j.parent in poses]
        if not ready:
            raise ValueError(f"URDF joints {[j.name for j in pending]} do not hang from {robot.base_link}")
        for joint in ready:
            motion = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
            axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), float)
            if joint.type in ("revolute", "continuous"):
                motion[:, :3, :3] = _axis_rotation(axis, q[:, JOINTS.index(joint.name)])
            elif joint.type == "prismatic":
                motion[:, :3, 3] = axis[None, :] * q[:, JOINTS.index(joint.name), None]
            elif joint.type != "fixed":
                raise ValueError(f"URDF joint {joint.name}: type {joint.type} is not supported")
            origin = joint.origin if joint.origin is not None else np.eye(4)
            poses[joint.child] = poses[joint.parent] @ origin @ motion
            pending.remove(joint)
    return poses


def _chain(robot: yourdfpy.URDF, link: str) -> list[str]:
    """Links from the root to ``link``."""
    parent_of = {j.child: j.parent for j in robot.robot.joints}
    out = [link]
    while out[-1] != robot.base_link:
        out.append(parent_of[out[-1]])
    return out[::-1]


def _rgba(robot: yourdfpy.URDF, visual: yourdfpy.Visual) -> tuple[int, int, int, int]:
    mat = visual.material
    color = mat.color if mat is not None else None
    if mat is not None and color is None:
        color = next((m.color for m in robot.robot.materials if m.name == mat.name), None)
    rgba = color.rgba if color is not None else (0.7, 0.7, 0.7, 1.0)
    return tuple(int(round(255 * c)) for c in rgba)


def _log_link_visuals(rec: rr.RecordingStream, robot: yourdfpy.URDF, link: str, entity: str) -> None:
    """The link's URDF visual primitives, static, in the link frame."""
    shapes: dict[str, list[tuple]] = {"boxes": [], "cylinders": [], "spheres": []}
    for visual in robot.link_map[link].visuals:
        origin = visual.origin if visual.origin is not None else np.eye(4)
        center, quat = origin[:3, 3], Rotation.from_matrix(origin[:3, :3]).as_quat()  # x, y, z, w
        g, color = visual.geometry, _rgba(robot, visual)
        if g.box is not None:
            shapes["boxes"].append((center, quat, np.asarray(g.box.size) / 2, color))
        elif g.cylinder is not None:
            shapes["cylinders"].append((center, quat, (g.cylinder.length, g.cylinder.radius), color))
        elif g.sphere is not None:
            shapes["spheres"].append((center, quat, g.sphere.radius, color))
    fill = rr.components.FillMode.Solid
    if shapes["boxes"]:
        c, qt, h, col = zip(*shapes["boxes"])
        rec.log(f"{entity}/boxes", rr.Boxes3D(centers=c, quaternions=qt, half_sizes=h, colors=col, fill_mode=fill), static=True)
    if shapes["cylinders"]:
        c, qt, lr, col = zip(*shapes["cylinders"])
        lengths, radii = zip(*lr)
        rec.log(
            f"{entity}/cylinders",
            rr.Cylinders3D(centers=c, quaternions=qt, lengths=lengths, radii=radii, colors=col, fill_mode=fill),
            static=True,
        )
    if shapes["spheres"]:
        c, _, r, col = zip(*shapes["spheres"])
        rec.log(
            f"{entity}/spheres",
            rr.Ellipsoids3D(centers=c, half_sizes=[(x, x, x) for x in r], colors=col, fill_mode=fill),
            static=True,
        )


def _send(rec: rr.RecordingStream, entity: str, time: np.ndarray, columns: rr.ComponentColumnList) -> None:
    rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(time, float))], columns=columns)


def _series(rec: rr.RecordingStream, entity: str, time: np.ndarray, values: np.ndarray, name: str, color: tuple) -> None:
    """One scalar series (static style + column-wise values)."""
    rec.log(entity, rr.SeriesLines(names=name, colors=[color]), static=True)
    _send(rec, entity, time, rr.Scalars.columns(scalars=np.asarray(values, float)))


def _log_arm(
    rec: rr.RecordingStream, robot: yourdfpy.URDF, time: np.ndarray, q_link: np.ndarray, clean_q: np.ndarray | None
) -> None:
    poses = link_poses(robot, q_link)
    for link, pose in poses.items():
        if link == robot.base_link:
            continue
        entity = f"world/arm/{link}"
        quat = Rotation.from_matrix(pose[:, :3, :3]).as_quat()
        _send(rec, entity, time, rr.Transform3D.columns(translation=pose[:, :3, 3], quaternion=quat))
        _log_link_visuals(rec, robot, link, entity)
    rec.log(f"world/arm/{TIP_LINK}/axes", rr.TransformAxes3D(0.01), static=True)
    chain = _chain(robot, TIP_LINK)
    for entity, qs, color in (("world/arm/skeleton", q_link, ATTACKED_COLOR), ("world/clean_arm/skeleton", clean_q, CLEAN_COLOR)):
        if qs is None:
            continue
        p = link_poses(robot, qs) if qs is not q_link else poses
        strips = np.stack([p[link][:, :3, 3] for link in chain], axis=1)
        rec.log(entity, rr.LineStrips3D.from_fields(colors=[color], radii=0.0015), static=True)
        _send(rec, entity, time, rr.LineStrips3D.columns(strips=list(strips)))


def _log_tip_paths(rec: rr.RecordingStream, result: TrialResult, frames: np.ndarray, path_idx: np.ndarray) -> None:
    time = result.attacked_run.time
    runs = [("clean", result.clean_run.q_link, CLEAN_COLOR)]
    if result.injection is not None:
        runs.append(("attacked", result.attacked_run.q_link, ATTACKED_COLOR))
    for name, q, color in runs:
        tip = tip_position(q)
        rec.log(f"world/tip_path/{name}", rr.LineStrips3D([tip[path_idx]], colors=[color], radii=0.0004), static=True)
        rec.log(f"world/tip/{name}", rr.Points3D.from_fields(colors=[color], radii=0.002), static=True)
        _send(rec, f"world/tip/{name}", time[frames], rr.Points3D.columns(positions=tip[frames]))


def _log_telemetry(rec: rr.RecordingStream, result: TrialResult, idx: np.ndarray) -> None:
    att, clean = result.attacked, result.clean
    t = att.time[idx]
    dev = tip_position(result.attacked_run.q_link[idx]) - tip_position(result.clean_run.q_link[idx])
    dev_mm = MM_PER_M * np.linalg.norm(dev, axis=1)
    _series(rec, "plots/deviation_mm", t, dev_mm, "true tip deviation (mm)", ATTACKED_COLOR)
    for j, label, conv in _PLOT_JOINTS:
        _series(rec, f"plots/jpos/{label}/reported", t, conv(att.jpos[idx, j]), "reported", ATTACKED_COLOR)
        _series(rec, f"plots/jpos/{label}/desired", t, conv(att.jpos_d[idx, j]), "desired", DESIRED_COLOR)
        _series(rec, f"plots/tau/J{j + 1}_Nm/logged", t, att.tau[idx, j], "logged", ATTACKED_COLOR)
        if result.injection is not None:
            _series(rec, f"plots/jpos/{label}/clean", t, conv(clean.jpos[idx, j]), "clean", CLEAN_COLOR)
            _series(rec, f"plots/tau/J{j + 1}_Nm/clean", t, clean.tau[idx, j], "clean", CLEAN_COLOR)


def _injection_label(inj: Injection) -> tuple[str, float]:
    """(plot unit suffix, factor from the injection's units) for an injection."""
    if inj.point in TORQUE_POINTS:
        return "Nm", 1.0
    return display_unit(inj.joint)


def _log_injection(rec: rr.RecordingStream, result: TrialResult, idx: np.ndarray) -> None:
    inj = result.injection
    if inj is None:
        return
    t = result.attacked.time[idx]
    unit, factor = _injection_label(inj)
    label = f"{inj.point} {inj.pattern}"
    _series(rec, f"plots/injection/J{inj.joint + 1}_{unit}", t, factor * inj.profile(t), label, ATTACKED_COLOR)
    text = f"injection {label} on {JOINTS[inj.joint]}: {factor * inj.magnitude:.4g} {unit} from {inj.onset:.3f} s"
    dev = result.deviation
    if dev is not None:
        joint_unit, scale = display_unit(inj.joint)
        reported = f"{scale * dev.reported:.4g} {joint_unit}"
        text += f" (realised: reported {reported}, tip {dev.tip_mm:.4g} mm, true tip {dev.physical_tip_mm:.4g} mm)"
    _send(rec, "events/injection", [inj.onset], rr.TextLog.columns(text=[text], level=["WARN"]))


def _log_scores(
    rec: rr.RecordingStream,
    scores: Mapping[str, tuple[np.ndarray, np.ndarray]] | None,
    alarms: Mapping[str, np.ndarray] | None,
) -> None:
    for name, (times, values) in (scores or {}).items():
        times, values = np.asarray(times, float), np.asarray(values, float)
        if times.shape != values.shape or times.ndim != 1:
            raise ValueError(f"scores {name!r}: times {times.shape} and scores {values.shape} must be equal 1-d arrays")
        _series(rec, f"plots/scores/{rr.escape_entity_path_part(name)}", times, values, name, DESIRED_COLOR)
    for name, times in (alarms or {}).items():
        times = np.sort(np.asarray(times, float).ravel())
        part = rr.escape_entity_path_part(name)
        style = rr.SeriesPoints(names=f"{name} alarm", colors=[ALARM_COLOR], marker_sizes=[4.0])
        rec.log(f"plots/alarms/{part}", style, static=True)
        if len(times):
            _send(rec, f"plots/alarms/{part}", times, rr.Scalars.columns(scalars=np.ones(len(times))))
            text = [f"{name}: alarm at {t:.3f} s" for t in times]
            _send(rec, f"events/alarms/{part}", times, rr.TextLog.columns(text=text, level=["WARN"] * len(times)))


def _blueprint(result: TrialResult, scores: Mapping | None, alarms: Mapping | None) -> rrb.Blueprint:
    plots = [rrb.TimeSeriesView(origin="plots/deviation_mm", name="true tip deviation (mm)")]
    plots += [rrb.TimeSeriesView(origin=f"plots/jpos/{label}", name=f"jpos {label}") for _, label, _ in _PLOT_JOINTS]
    plots.append(rrb.TimeSeriesView(origin="plots/tau", name="tau (capstan Nm)"))
    if result.injection is not None:
        plots.append(rrb.TimeSeriesView(origin="plots/injection", name="injected pattern"))
    if scores or alarms:
        plots.append(rrb.TimeSeriesView(origin="plots", contents=["plots/scores/**", "plots/alarms/**"], name="detector scores"))
    scene = rrb.Vertical(rrb.Spatial3DView(origin="world", name="arm (m)"), rrb.TextLogView(origin="events"))
    return rrb.Blueprint(rrb.Horizontal(scene, rrb.Vertical(*plots)), collapse_panels=True)


def record_trial(
    path: str | Path,
    result: TrialResult,
    rate_hz: float = 50.0,
    scores: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
    alarms: dict[str, np.ndarray] | None = None,
) -> Path:
    """Write a headless rerun recording (.rrd) of ``result`` to ``path``; returns the path.

    The arm and current tips are logged at ``rate_hz`` (Hz, downsampled from the 1 kHz run),
    the deviation (mm) and telemetry (J1, J2 deg; J3 mm; tau capstan Nm) at ``PLOT_RATE_HZ``.
    ``scores`` maps a detector name to (times s, scores); ``alarms`` a name to alarm times (s),
    both on the trial's time axis. 3D positions are in metres in frame 0 (the RCM).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    robot = yourdfpy.URDF.load(str(URDF_PATH), load_meshes=False, build_scene_graph=True, load_collision_meshes=False)
    if robot.base_link != ROOT_LINK:
        raise ValueError(f"{URDF_PATH}: root link {robot.base_link!r}, expected {ROOT_LINK!r}")
    time = result.attacked_run.time
    frames = _every(time, rate_hz)
    plot_idx = _every(time, PLOT_RATE_HZ)
    rec = rr.RecordingStream(APPLICATION_ID)
    rec.save(path, default_blueprint=_blueprint(result, scores, alarms))  # before logging: everything goes to the file
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    try:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_X_UP, static=True)
        clean_q = result.clean_run.q_link[frames] if result.injection is not None else None
        _log_arm(rec, robot, time[frames], result.attacked_run.q_link[frames], clean_q)
        _log_tip_paths(rec, result, frames, plot_idx)
        _log_telemetry(rec, result, plot_idx)
        _log_injection(rec, result, plot_idx)
        _log_scores(rec, scores, alarms)
        rec.flush()
    finally:
        rec.disconnect()  # closes the file and writes its footer
    return path


# ------------------------------------------------------------------ several runs in one recording

#: Colours of the runs of a comparison after the clean one (CLEAN_COLOR), in order: bright on
#: Rerun's dark theme, and none of them the threshold's white.
RUN_COLORS = ((230, 25, 75), (245, 130, 48), (66, 165, 245), (240, 50, 230), (70, 240, 240), (255, 225, 25))
#: The names the colour key uses.
COLOR_NAMES = {CLEAN_COLOR: "green", (230, 25, 75): "red", (245, 130, 48): "orange", (66, 165, 245): "light blue",
               (240, 50, 230): "magenta", (70, 240, 240): "cyan", (255, 225, 25): "yellow"}
#: Alarm thresholds: white, wider than the score lines (the viewer's background is near black).
THRESHOLD_COLOR = (255, 255, 255)
THRESHOLD_WIDTH = 3.0
SCORE_WIDTH = 1.5
#: Alarming windows on the score plots: a diamond in the run's colour at the window's score.
ALARM_MARKER = "Diamond"
ALARM_MARKER_SIZE = 7.0
#: Radius (m) of the 3-D marker at the tip where an alarm was raised.
ALARM_RADIUS_M = 0.004
#: Vertical field of view (deg) the camera distance is computed for: below the viewer's default, so a
#: narrow panel still holds the whole scene.
CAMERA_FOV_DEG = 50.0
#: The entity of the text panel that says what the recording holds.
DESCRIPTION_ENTITY = "description"


def _part(name: str) -> str:
    return rr.escape_entity_path_part(name)


def run_colors(names: list[str]) -> dict[str, tuple[int, int, int]]:
    """The colour of each attacked run of a comparison, by its position (RUN_COLORS, cycled)."""
    return {n: RUN_COLORS[i % len(RUN_COLORS)] for i, n in enumerate(names)}


def _basis(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, true up) unit vectors of a camera at ``eye`` looking at ``target``."""
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    return fwd, right, np.cross(right, fwd)


def camera(points: np.ndarray, fov_deg: float = CAMERA_FOV_DEG, up: tuple[float, float, float] = (1.0, 0.0, 0.0),
           margin: float = 1.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(eye position, look target, eye up), m: an orbital camera that holds every point (n, 3) in view.

    It looks at the centre of the points' bounding box along their thinnest principal direction
    (the scene's broad side towards the camera), tilted a quarter towards ``up``, from the distance
    at which the points, ``margin`` times their extent, fit a square view of ``fov_deg`` (a wider
    panel only adds room at the sides).
    """
    p = np.asarray(points, float).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    if not len(p):
        raise ValueError("camera: no finite points to frame")
    centre = (p.min(axis=0) + p.max(axis=0)) / 2
    upv = np.asarray(up, float) / np.linalg.norm(up)
    _, _, vt = np.linalg.svd(p - p.mean(axis=0), full_matrices=False)
    side = vt[-1] - np.dot(vt[-1], upv) * upv  # the thinnest direction, made horizontal
    if np.linalg.norm(side) < 1e-6:
        side = np.cross(upv, (0.0, 0.0, 1.0) if abs(upv[2]) < 0.9 else (0.0, 1.0, 0.0))
    view = side / np.linalg.norm(side) + 0.25 * upv
    view /= np.linalg.norm(view)
    fwd, right, cam_up = _basis(centre + view, centre, upv)
    rel = p - centre
    x, y, z = np.abs(rel @ right), np.abs(rel @ cam_up), rel @ -fwd  # z: towards the camera
    tan = np.tan(np.radians(fov_deg) / 2)
    distance = float(np.max(margin * np.maximum(x, y) / tan + z))
    distance = max(distance, 0.05)
    return centre + distance * view, centre, upv


def in_view(points: np.ndarray, eye: np.ndarray, target: np.ndarray, up: np.ndarray, fov_deg: float) -> np.ndarray:
    """Whether each point (n, 3) lies in front of the camera inside a square view of ``fov_deg``."""
    fwd, right, cam_up = _basis(np.asarray(eye, float), np.asarray(target, float), np.asarray(up, float))
    d = np.asarray(points, float).reshape(-1, 3) - eye
    depth = d @ fwd
    tan = np.tan(np.radians(fov_deg) / 2)
    return (depth > 0) & (np.abs(d @ right) <= tan * depth + 1e-12) & (np.abs(d @ cam_up) <= tan * depth + 1e-12)


def visual_points(robot: yourdfpy.URDF, poses: Mapping[str, np.ndarray]) -> np.ndarray:
    """Points (m, frame 0) that bound the links' URDF visuals at every pose (``link_poses``): a box's
    corners, a cylinder's end-cap rims, a sphere's axis extremes."""
    out = []
    for link, pose in poses.items():
        local = []
        for visual in robot.link_map[link].visuals:
            origin = visual.origin if visual.origin is not None else np.eye(4)
            g = visual.geometry
            if g.box is not None:
                h = np.asarray(g.box.size) / 2
                corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
            elif g.cylinder is not None:
                r, half = g.cylinder.radius, g.cylinder.length / 2
                corners = np.array([[x, y, z] for z in (-half, half) for x, y in ((r, 0), (-r, 0), (0, r), (0, -r))])
            elif g.sphere is not None:
                corners = np.vstack([np.eye(3), -np.eye(3)]) * g.sphere.radius
            else:
                continue
            local.append(corners @ origin[:3, :3].T + origin[:3, 3])
        if local:
            pts = np.concatenate(local)
            out.append((pose[:, None, :3, :3] @ pts[None, :, :, None])[..., 0] + pose[:, None, :3, 3])
    return np.concatenate([o.reshape(-1, 3) for o in out]) if out else np.zeros((0, 3))


def _score_view(det: str, title: str | None, threshold: float | None) -> rrb.TimeSeriesView:
    name = f"{det} score: {title}" if title else f"{det} score"
    if threshold is not None:
        name += f"; white line = alarm threshold {threshold:.4g}"
    return rrb.TimeSeriesView(origin=f"plots/scores/{_part(det)}", name=name, plot_legend=rrb.PlotLegend(visible=False))


def _comparison_blueprint(detectors: list[str], titles: Mapping[str, str], thresholds: Mapping[str, float],
                          eye: tuple[np.ndarray, np.ndarray, np.ndarray]) -> rrb.Blueprint:
    hidden = rrb.PlotLegend(visible=False)  # the colour key is in the text panel: no legend over the data
    plots = [
        rrb.TimeSeriesView(origin="plots/true_tip_mm", name="physical tip displacement from the clean run, mm",
                           plot_legend=hidden),
        rrb.TimeSeriesView(origin="plots/reported_tip_mm", name="reported tip displacement from the clean run, mm",
                           plot_legend=hidden),
    ]
    plots += [_score_view(d, titles.get(d), thresholds.get(d)) for d in detectors]
    position, target, up = eye
    view3d = rrb.Spatial3DView(
        origin="world", name="clean arm and every run's skeleton, tip path and alarms (m)",
        eye_controls=rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=position, look_target=target, eye_up=up))
    scene = rrb.Vertical(view3d, rrb.TextDocumentView(origin=DESCRIPTION_ENTITY, name="what this recording shows"),
                         rrb.TextLogView(origin="events", name="injections and alarms"), row_shares=[4, 5, 2])
    # opens at the end of the run (every score, alarm and tip path drawn); the time panel scrubs back
    return rrb.Blueprint(rrb.Horizontal(scene, rrb.Vertical(*plots), column_shares=[1, 1]),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="following"))


def colour_key(runs: Mapping[str, tuple[int, int, int]], descriptions: Mapping[str, str] | None = None) -> str:
    """The Markdown colour key of a comparison: each run's colour (and what it is), the threshold and the alarms."""
    lines = ["**The runs**, by colour in every plot and in the 3-D view:", ""]
    for name, color in runs.items():
        what = (descriptions or {}).get(name)
        lines.append(f"- {COLOR_NAMES.get(tuple(color), str(tuple(color)))}: **{name}**" + (f": {what}" if what else ""))
    lines += ["", "White horizontal line: the detector's alarm threshold (a window alarms when its score is above it). "
              "Diamonds: alarming windows, at the window's decision time (its last log row) and score. "
              "Spheres in the 3-D view: where the run's physical tip was at each alarm."]
    return "\n".join(lines)


def record_comparison(
    path: str | Path,
    clean: TrialResult,
    attacked: Mapping[str, TrialResult],
    scores: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]] | None = None,
    thresholds: Mapping[str, float] | None = None,
    alarms: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    rate_hz: float = 25.0,
    titles: Mapping[str, str] | None = None,
    description: str | None = None,
    run_descriptions: Mapping[str, str] | None = None,
) -> Path:
    """Write one rerun recording (.rrd) of a clean run and several attacked runs of the same commands.

    ``clean`` is a trial whose clean run is the reference (its ``clean_run``); ``attacked`` maps a
    run name to a trial on the same commands. Entities (``sim_time``, s; 3D in metres, frame 0):
    ``world/clean/arm/<link>`` the clean arm's URDF links, ``world/<run>/skeleton`` each run's
    (clean and attacked) joint-origin line strip at ``rate_hz``, ``world/<run>/tip_path`` its
    whole true tip path, ``world/<run>/tip`` the current tip, ``world/<run>/alarms`` the tip where
    each alarm so far was raised (points, labelled with the detector); ``plots/true_tip_mm/<run>``
    the physical (true) tip's distance from the clean one and ``plots/reported_tip_mm/<run>`` the
    distance between the tips the reported joints give (mm, at ``PLOT_RATE_HZ``);
    ``plots/scores/<detector>/<run>`` scores (``scores[run][detector]`` = (times s, scores)),
    ``plots/scores/<detector>/threshold`` the alarm threshold (white, ``THRESHOLD_COLOR``),
    ``plots/scores/<detector>/alarms_<run>`` the alarming scores as diamonds; ``events/<run>`` the
    injection and alarm texts (``alarms[run][detector]`` = alarm times, s); ``description`` a
    Markdown text panel: ``description`` (what the recording is) and the colour key, with
    ``run_descriptions[run]`` beside each run. ``titles[detector]`` says what its score is, with
    its unit (the panel's title). The blueprint opens on the comparison with no legend over the
    data and a camera that frames the whole arm and every tip path (``camera``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    robot = yourdfpy.URDF.load(str(URDF_PATH), load_meshes=False, build_scene_graph=True, load_collision_meshes=False)
    ref = clean.clean_run
    time = ref.time
    for name, res in attacked.items():
        if res.attacked_run.time.shape != time.shape or not np.array_equal(res.attacked_run.time, time):
            raise ValueError(f"run {name!r}: its time axis differs from the clean run's (same commands expected)")
    detectors = sorted({d for per in (scores or {}).values() for d in per})
    colors = run_colors(list(attacked))
    frames = _every(time, rate_hz)
    idx = _every(time, PLOT_RATE_HZ)
    chain = _chain(robot, TIP_LINK)
    poses = link_poses(robot, ref.q_link[frames])
    runs = [("clean", ref, CLEAN_COLOR, None)] + [(n, r.attacked_run, colors[n], r) for n, r in attacked.items()]
    run_poses = {name: poses if run is ref else link_poses(robot, run.q_link[frames]) for name, run, _, _ in runs}
    tips = {name: tip_position(run.q_link) for name, run, _, _ in runs}
    scene = np.concatenate([np.concatenate([p[link][:, :3, 3] for link in chain]) for p in run_poses.values()]
                           + [t[idx] for t in tips.values()] + [visual_points(robot, poses)])
    eye = camera(scene)
    rec = rr.RecordingStream(APPLICATION_ID)
    rec.save(path, default_blueprint=_comparison_blueprint(detectors, titles or {}, thresholds or {}, eye))
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    try:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_X_UP, static=True)
        key = colour_key({"clean": CLEAN_COLOR, **colors}, run_descriptions)
        head, _, rest = (description or "").strip().partition("\n\n")  # the key after the first paragraph
        text = "\n\n".join(part for part in (head, key, rest) if part)
        rec.log(DESCRIPTION_ENTITY, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
        for link, pose in poses.items():
            if link == robot.base_link:
                continue
            entity = f"world/clean/arm/{link}"
            quat = Rotation.from_matrix(pose[:, :3, :3]).as_quat()
            _send(rec, entity, time[frames], rr.Transform3D.columns(translation=pose[:, :3, 3], quaternion=quat))
            _log_link_visuals(rec, robot, link, entity)
        clean_tip = tips["clean"]
        clean_rep = tip_position(clean.clean.jpos[idx])
        for name, _, color, res in runs:
            part = _part(name)
            p = run_poses[name]
            strips = np.stack([p[link][:, :3, 3] for link in chain], axis=1)
            rec.log(f"world/{part}/skeleton", rr.LineStrips3D.from_fields(colors=[color], radii=0.0012), static=True)
            _send(rec, f"world/{part}/skeleton", time[frames], rr.LineStrips3D.columns(strips=list(strips)))
            tip = tips[name]
            rec.log(f"world/{part}/tip_path", rr.LineStrips3D([tip[idx]], colors=[color], radii=0.0003), static=True)
            rec.log(f"world/{part}/tip", rr.Points3D.from_fields(colors=[color], radii=0.0015), static=True)
            _send(rec, f"world/{part}/tip", time[frames], rr.Points3D.columns(positions=tip[frames]))
            if res is None:
                continue
            true_mm = MM_PER_M * np.linalg.norm(tip[idx] - clean_tip[idx], axis=1)
            rep_mm = MM_PER_M * np.linalg.norm(tip_position(res.attacked.jpos[idx]) - clean_rep, axis=1)
            _series(rec, f"plots/true_tip_mm/{part}", time[idx], true_mm, name, color)
            _series(rec, f"plots/reported_tip_mm/{part}", time[idx], rep_mm, name, color)
            inj = res.injection
            if inj is not None:
                unit, factor = _injection_label(inj)
                text = (f"{name}: {inj.point} {inj.pattern} on {JOINTS[inj.joint]}, {factor * inj.magnitude:.4g} {unit}, "
                        f"onset t = {inj.onset:.3f} s of the run" + (f" (reached at t = {inj.end:.3f} s)"
                                                                       if inj.end is not None else ""))
                _send(rec, f"events/{part}", [inj.onset], rr.TextLog.columns(text=[text], level=["WARN"]))
        t_span = np.array([time[0], time[-1]])
        for det in detectors:
            dpart = _part(det)
            if thresholds is not None and det in thresholds:
                entity = f"plots/scores/{dpart}/threshold"
                rec.log(entity, rr.SeriesLines(names="alarm threshold", colors=[THRESHOLD_COLOR], widths=[THRESHOLD_WIDTH]),
                        static=True)
                _send(rec, entity, t_span, rr.Scalars.columns(scalars=np.full(2, float(thresholds[det]))))
            for name, color in [("clean", CLEAN_COLOR), *colors.items()]:
                if det not in (scores or {}).get(name, {}):
                    continue
                st, sv = (np.asarray(a, float) for a in scores[name][det])
                if st.shape != sv.shape or st.ndim != 1:
                    raise ValueError(f"scores[{name!r}][{det!r}]: times {st.shape} and scores {sv.shape} must be equal "
                                     "1-d arrays")
                entity = f"plots/scores/{dpart}/{_part(name)}"
                rec.log(entity, rr.SeriesLines(names=name, colors=[color], widths=[SCORE_WIDTH]), static=True)
                _send(rec, entity, st, rr.Scalars.columns(scalars=sv))
                at = np.sort(np.asarray((alarms or {}).get(name, {}).get(det, []), float).ravel())
                if len(at):
                    hit = sv[np.clip(np.searchsorted(st, at), 0, len(st) - 1)]
                    entity = f"plots/scores/{dpart}/alarms_{_part(name)}"
                    rec.log(entity, rr.SeriesPoints(names=f"{name}: {det} alarm", colors=[color], markers=[ALARM_MARKER],
                                                    marker_sizes=[ALARM_MARKER_SIZE]), static=True)
                    _send(rec, entity, at, rr.Scalars.columns(scalars=hit))
                    text = [f"{name}: {det} alarm at t = {t:.3f} s (score {s:.4g} > threshold "
                            f"{(thresholds or {}).get(det, float('nan')):.4g})" for t, s in zip(at, hit)]
                    _send(rec, f"events/{_part(name)}", at, rr.TextLog.columns(text=text, level=["ERROR"] * len(at)))
        _log_alarm_markers(rec, time, tips, {"clean": CLEAN_COLOR, **colors}, alarms or {})
        rec.flush()
    finally:
        rec.disconnect()
    return path


def _log_alarm_markers(rec: rr.RecordingStream, time: np.ndarray, tips: Mapping[str, np.ndarray],
                       colors: Mapping[str, tuple[int, int, int]], alarms: Mapping[str, Mapping[str, np.ndarray]]) -> None:
    """``world/<run>/alarms``: at each alarm time, every alarm of the run so far at the tip where it was raised."""
    for name, per in alarms.items():
        events = sorted((float(t), det) for det, ts in per.items() for t in np.asarray(ts, float).ravel())
        if not events or name not in tips:
            continue
        at = np.array([t for t, _ in events])
        k = np.clip(np.searchsorted(time, at), 0, len(time) - 1)
        pos = tips[name][k]
        labels = [f"{det} alarm" for _, det in events]
        entity = f"world/{_part(name)}/alarms"
        # labels are kept for hovering; drawn, a run's many alarms would stack them over the arm
        rec.log(entity, rr.Points3D.from_fields(colors=[colors[name]], radii=ALARM_RADIUS_M, show_labels=False),
                static=True)
        n = np.arange(1, len(events) + 1)
        _send(rec, entity, at, rr.Points3D.columns(positions=np.concatenate([pos[:i] for i in n]),
                                                    labels=[lb for i in n for lb in labels[:i]]).partition(n))
