"""Sim-to-real of the shipped detectors' clean statistic: their scores on real 1 kHz RAVEN II
recordings beside the twin replaying the same inputs (``raven2-twin sim2real``, docs/sim2real.md).

For each shipped window detector whose input channels a recording holds, both telemetries go
through the same steps: 1 kHz rows -> the twin's log rate (``twin.telemetry.resample_hold`` at
``TwinParams.log_rate_hz``) -> detector windows (``detectors.windows.make_windows``, every frame a
window start: stride 1, so the windows overlap by 29 of 30 frames) -> the shipped detector's own
residuals and frozen normalisation, restricted to the channels the recording holds (the score is
the detector's max over frames of those channels only; unrecorded channels are filled with zero
and never scored). The twin runs the ``uiuc-2015`` rig (the build that recorded the files) on the
given parameters, through ``calibration.realcheck``'s replays:

- **consistency** (``test_joint123.csv``: jpos and mpos of motors 0-2): channels coupling and grid of
  the shoulder, elbow and insertion (fk needs the logged tip, which the file lacks). The twin: the
  DAC replay below, its frames' motor angles through ``twin.trial.telemetry_from_run`` (jpos from
  mpos as the twin's telemetry computes it). ``test_joint123.csv`` is ``dac_mvel_mpos.txt`` one row
  later (measured: its row r + 1 holds the DAC file's row r, mpos equal to the files' 6 digits, its
  first row a copy of its second; ``joint_row_shift``); its rows are aligned by that shift.
- **tracking** (``mpos_desired_mpos.csv``: motor-0 set point and response): joint J1 only (motor 0
  drives J1 alone). The twin: ``realcheck.servo_telemetry``, the campaigns' engine following the
  recorded set point. Windows holding a row that ``realcheck.servo_exclusion`` excludes (set point
  beyond the software limits, the recovery after it, a frozen master) are scored for neither.
- **torque_motion** (``dac_mvel_mpos.txt``: DAC and motion of motors 0-2): all three joints, tau the
  logged capstan torque of the recorded DAC (``DAC_TORQUE_SIGN`` x ``NM_PER_COUNT`` x counts, as the
  software logs it), the same in both. The twin: restarted at every detector frame from the
  recording (``DacPlant.restarts``: the raw state deconvolved from the filtered recording, 50 ms of
  warm-up on the recorded DAC) and run one frame on the recorded DAC; its frame-to-frame
  displacement is the twin's motion over that frame from the recorded state. An open-loop run
  over the whole file is not used: it drifts to a joint limit within seconds (realcheck).

The learned detectors (``NOT_SCORED``) read all 19 channels of the window, which no recording holds.
Ratios are twin / real at p50, p90, p99 and the max; the goal band is ``RATIO_BAND``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from calibration.realcheck import (
    DEFAULT_RIG,
    WARMUP_TICKS,
    DacPlant,
    dac_included,
    servo_exclusion,
    servo_gravity_diagnostic,
    servo_telemetry,
    write_trace,
)
from detectors.consistency import RESIDUALS, Consistency
from detectors.registry import spec
from detectors.torque_motion import TorqueMotion
from detectors.tracking import Tracking, aligned_residuals
from detectors.windows import AUX_MPOS, WINDOW, WindowSet, difference_channel, make_windows, position_channel
from twin import realdata
from twin.params import TICK, TwinParams
from twin.realdata import DAC_TORQUE_SIGN, DacRecording, JointRecording, ServoRecording
from twin.replay import RawRun
from twin.telemetry import Telemetry, resample_hold
from twin.timebase import DECIMATION, TICKS_PER_S
from twin.transmission import COUPLING, N_JOINTS, NM_PER_COUNT, POSITIONING, motors_to_joints
from twin.trial import telemetry_from_run

#: The detectors scored, each with the file its real side reads.
SCORED: dict[str, str] = {"consistency": realdata.JOINT_FILE, "tracking": realdata.SERVO_FILE,
                          "torque_motion": realdata.DAC_FILE}
_NO_TOOL = ("no vendored recording holds the tool joints: dac_mvel_mpos.txt and test_joint123.csv record motors and "
            "joints 0-2 (shoulder, elbow, insertion), mpos_desired_mpos.csv motor 0, teleop_range.csv the tool tips' "
            "positions (no joints, no torques)")
#: Shipped detectors (and the session-scale one) with no real channels, and why.
NOT_SCORED: dict[str, str] = {
    "lstm": "reads all 19 window channels, among them jpos and tau of the roll, wrist and both jaws; " + _NO_TOOL,
    "predictive": "forecasts from all 19 window channels (jpos and tau of the four tool joints among them) and scores "
                  "against FK of all seven joints; " + _NO_TOOL,
    "slow_path": "session-scale (chunk means over hours of one session) and reads the external encoders and the "
                 "roll / jaw-1 motor pair; the recordings are 9-61 s long and hold neither",
}
#: The consistency channels whose inputs test_joint123.csv holds (fk needs the logged tip pos).
CONSISTENCY_CHANNELS: tuple[str, ...] = tuple(f"{k}_{j}" for k in ("coupling", "grid")
                                              for j in ("shoulder", "elbow", "insertion"))
#: The tracking joints mpos_desired_mpos.csv holds (twin joint indices): J1 (motor 0 drives J1 alone).
TRACKING_JOINTS: tuple[int, ...] = (0,)
#: Percentiles reported, and the goal band of twin / real at p50 and p99.
PERCENTILES: tuple[int, ...] = (50, 90, 99)
RATIO_BAND: tuple[float, float] = (0.7, 1.4)
_P = list(POSITIONING)


def frame_ticks(params: TwinParams) -> int:
    """1 kHz ticks per detector frame at the twin's log rate (DECIMATION rows of 1 / log_rate_hz s)."""
    ticks = DECIMATION * TICKS_PER_S / params.log_rate_hz
    if abs(ticks - round(ticks)) > 1e-9:
        raise ValueError(f"log rate {params.log_rate_hz} rows/s: a detector frame is {ticks:g} ticks, not a whole "
                         "number; sim2real restarts the twin on frame boundaries")
    return int(round(ticks))


def recording_telemetry(time: np.ndarray, jpos3: np.ndarray, mpos3: np.ndarray, tau3: np.ndarray | None = None,
                        jpos_d3: np.ndarray | None = None) -> Telemetry:
    """A 1 kHz Telemetry of a recording's positioning channels (n, 3: rad, m, motor rad, capstan Nm);
    every channel it does not hold is zero (never scored)."""
    n = len(time)

    def full(a3: np.ndarray | None) -> np.ndarray:
        out = np.zeros((n, N_JOINTS))
        if a3 is not None:
            out[:, _P] = a3
        return out

    jpos, mpos = full(jpos3), full(mpos3)
    zeros = np.zeros((n, N_JOINTS))
    return Telemetry(time=np.asarray(time, float), jpos=jpos, jpos_d=full(jpos_d3), mpos=mpos, mpos_d=zeros,
                     mvel=zeros, jvel=zeros, tau=full(tau3), dac=zeros, enc=np.zeros((n, 3)), tip=np.zeros((n, 3)))


def log_windows(tel: Telemetry, params: TwinParams) -> WindowSet:
    """Every window (stride 1 frame) of 1 kHz telemetry resampled to the twin's log rate."""
    return make_windows(resample_hold(tel, params.log_rate_hz), session="sim2real", stride=1)


def window_rows(ws: WindowSet, t0: float, ticks: int) -> np.ndarray:
    """1 kHz rows (n, WINDOW) of each window's frames, from their times (s; ``t0`` the first row's)."""
    first = np.round((ws.t_start - t0) / TICK).astype(int)
    return first[:, None] + ticks * np.arange(WINDOW)[None]


def _windows_kept(rows: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Windows whose 1 kHz span (first to last frame's row) holds only kept rows."""
    ok = np.r_[0, np.cumsum(~keep)]
    return ok[rows[:, -1] + 1] - ok[rows[:, 0]] == 0


def logged_tau(dac: np.ndarray) -> np.ndarray:
    """Capstan Nm (n, 3) the software logs for DAC counts (n, 3) of the positioning motors."""
    return DAC_TORQUE_SIGN * np.asarray(dac, float) * NM_PER_COUNT[_P]


def joint_row_shift(joint: JointRecording, dac: DacRecording, tol_deg: float = 1e-3, max_shift: int = 3) -> int | None:
    """Rows s (0..max_shift) with joint row r + s holding dac row r (mpos within ``tol_deg`` motor deg on
    every row both have), or None: is test_joint123.csv the DAC file's run, and how is it aligned?"""
    for s in range(max_shift + 1):
        m = min(len(joint.mpos) - s, len(dac.mpos))
        if m > 1 and np.degrees(np.abs(joint.mpos[s : s + m] - dac.mpos[:m])).max() <= tol_deg:
            return s
    return None


# --------------------------------------------------------------------------- the twin's DAC replay


@dataclass(frozen=True)
class FrameReplay:
    """The twin restarted at every detector frame of a DAC recording and run one frame.

    frame_rows (k,): 1 kHz rows of the frames; start, end: the twin's telemetry (``telemetry_from_run``)
    at each restart (the recorded state, k - 1 rows) and one frame later (k - 1 rows)."""

    frame_rows: np.ndarray
    start: Telemetry
    end: Telemetry

    def jpos(self) -> np.ndarray:
        """The twin's reported joints at every frame (k, 7): frame 0 the first restart, frame i the
        run from frame i - 1."""
        return np.vstack([self.start.jpos[:1], self.end.jpos])

    def mpos(self) -> np.ndarray:
        """The twin's motor angles at every frame (k, 7), as ``jpos``."""
        return np.vstack([self.start.mpos[:1], self.end.mpos])

    def displacement(self) -> np.ndarray:
        """The twin's displacement of J1-J3 over each frame from the recorded state (k, 3); row 0 zero."""
        return np.vstack([np.zeros((1, 3)), (self.end.jpos - self.start.jpos)[:, _P]])


def _raw_run(time: np.ndarray, raw3: np.ndarray, mpos3: np.ndarray, tau3: np.ndarray, dac3: np.ndarray, rig: str) -> RawRun:
    """A RawRun of positioning-motor angles (raw, and as the software read them), the tool at home."""
    q_rotor = DacPlant.all_motors(raw3)
    n = len(time)
    tau = np.zeros((n, N_JOINTS))
    tau[:, _P] = tau3
    counts = np.zeros((n, N_JOINTS), np.int64)
    counts[:, _P] = dac3
    return RawRun(time=time, q_link=motors_to_joints(q_rotor), q_rotor=q_rotor, jpos_d=motors_to_joints(q_rotor),
                  tau_ctrl=tau, tau_written=tau, dac=counts, creep=np.zeros(0), tau_law=tau, dac_cmd=counts,
                  mpos_sw=DacPlant.all_motors(mpos3), rig=rig)


def frame_replay(rec: DacRecording, params: TwinParams, ticks: int, rig: str = DEFAULT_RIG) -> FrameReplay:
    """Restart the twin (``DacPlant`` on ``rig``, tool motors under their PD) at every frame row of
    ``rec`` and run it ``ticks`` steps on the recorded DAC; both ends through the twin's telemetry."""
    plant = DacPlant(params, rig=rig)
    rows = np.arange(0, len(rec.time), ticks)
    starts = rows[:-1]
    r = plant.restarts(rec, starts, ticks, warm=WARMUP_TICKS)
    meas, _ = plant.replay(r)
    tau, ends = logged_tau(rec.dac), starts + ticks
    start = telemetry_from_run(_raw_run(starts * TICK, r.xhist[:, 0, _P], r.yhist[:, 0, _P], tau[starts],
                                        rec.dac[starts], plant.rig.name))
    end = telemetry_from_run(_raw_run(ends * TICK, plant.raw[:, -1], meas[:, -1], tau[ends], rec.dac[ends],
                                      plant.rig.name))
    return FrameReplay(rows, start, end)


# --------------------------------------------------------------------------- scores


def _per_channel(r: np.ndarray) -> np.ndarray:
    """Max over frames of |normalised residual| per channel (n, channels)."""
    return np.nanmax(np.abs(r), axis=1)


def consistency_channels(det: Consistency, ws: WindowSet) -> np.ndarray:
    """|normalised residual| maxed over frames, per recorded channel (n, len(CONSISTENCY_CHANNELS))."""
    idx = [RESIDUALS.index(c) for c in CONSISTENCY_CHANNELS]
    return _per_channel(det.norm_.apply(det.residuals(ws))[:, :, idx])


def tracking_channels(det: Tracking, ws: WindowSet) -> np.ndarray:
    """|normalised aligned residual| maxed over frames, per recorded joint (n, len(TRACKING_JOINTS))."""
    r = det.residual_norm_.apply(aligned_residuals(ws, det.lead_))
    return _per_channel(r[:, :, [POSITIONING.index(j) for j in TRACKING_JOINTS]])


def torque_motion_channels(det: TorqueMotion, ws: WindowSet) -> np.ndarray:
    """|normalised residual| maxed over frame pairs, per joint (n, 3)."""
    return _per_channel(det.residuals(ws))


def quantiles(scores: np.ndarray) -> dict[str, float]:
    """p50, p90, p99 and max of ``scores``."""
    s = np.asarray(scores, float)
    return {**{f"p{p}": float(np.percentile(s, p)) for p in PERCENTILES}, "max": float(s.max())}


def compare(real: np.ndarray, twin: np.ndarray) -> dict:
    """Both quantile sets, their ratios twin / real, and whether p50 and p99 lie in ``RATIO_BAND``."""
    qr, qt = quantiles(real), quantiles(twin)
    ratio = {k: (qt[k] / qr[k] if qr[k] > 0 else None) for k in qr}
    band = {k: ratio[k] is not None and RATIO_BAND[0] <= ratio[k] <= RATIO_BAND[1] for k in ("p50", "p99")}
    return {"windows": len(real), "real": qr, "twin": qt, "ratio": ratio, "in_band": band}


def _channel_table(names: list[str], real: np.ndarray, twin: np.ndarray) -> dict:
    """Per channel: p50 and p99 of its windows' max |normalised residual|, real and twin."""
    return {n: {"real": {k: v for k, v in quantiles(real[:, i]).items() if k in ("p50", "p99")},
                "twin": {k: v for k, v in quantiles(twin[:, i]).items() if k in ("p50", "p99")}}
            for i, n in enumerate(names)}


@dataclass(frozen=True)
class Scored:
    """One detector's clean scores on the recording and the twin, window by window."""

    t_s: np.ndarray
    real: np.ndarray
    twin: np.ndarray
    entry: dict


def score_consistency(det: Consistency, joint: JointRecording, dac: DacRecording, params: TwinParams,
                      replay: FrameReplay, ticks: int) -> Scored:
    """The consistency check on test_joint123.csv and on the twin's DAC replay of the same run."""
    shift = joint_row_shift(joint, dac)
    if shift is None:
        raise ValueError(f"{joint.path}: its mpos is not {dac.path}'s at any shift of 0-3 rows (1e-3 motor deg): "
                         "not the same run, so the twin cannot replay its motion")
    m = min(len(joint.time) - shift, len(dac.time))
    jt = joint.time[shift : shift + m]
    tel = recording_telemetry(jt, joint.jpos[shift : shift + m], joint.mpos[shift : shift + m])
    ws_real = log_windows(tel, params)
    rows = window_rows(ws_real, jt[0], ticks)  # dac rows of the frames
    keep = _windows_kept(rows, dac_included(dac)[:m]) & (rows[:, -1] < len(replay.frame_rows) * ticks)
    ws_real = ws_real.take(keep)
    frames = rows[keep] // ticks
    x = ws_real.x.copy()
    aux = ws_real.aux.copy()
    tj, tm = replay.jpos(), replay.mpos()
    for j in POSITIONING:
        x[:, :, position_channel(j)] = tj[frames, j]
    tm[:, len(POSITIONING) :] = 0.0  # the tool motors: unrecorded, zero as in the real windows
    aux[:, :, AUX_MPOS] = tm[frames]
    ws_twin = replace(ws_real, x=x.astype(np.float32), aux=aux.astype(np.float32))
    cr, ct = consistency_channels(det, ws_real), consistency_channels(det, ws_twin)
    real, twin = cr.max(axis=1), ct.max(axis=1)
    # the measured causes: each channel's residual on the recording against the shipped centre and scale
    r_all = det.residuals(ws_real).reshape(-1, len(RESIDUALS))  # with the shipped check's fitted coupling
    t_all = det.residuals(ws_twin).reshape(-1, len(RESIDUALS))
    causes = {}
    for c in CONSISTENCY_CHANNELS:
        i = RESIDUALS.index(c)
        centre, scale = float(det.norm_.mean[i]), float(det.norm_.std[i])
        causes[c] = {"shipped_centre_counts": centre, "shipped_scale_counts": scale,
                     "real_median_counts": float(np.median(r_all[:, i])), "twin_median_counts": float(np.median(t_all[:, i])),
                     "real_sd_counts": float(np.std(r_all[:, i])), "twin_sd_counts": float(np.std(t_all[:, i])),
                     "real_max_abs_dev_from_own_median": float(np.abs(r_all[:, i] - np.median(r_all[:, i])).max()),
                     "twin_max_abs_dev_from_own_median": float(np.abs(t_all[:, i] - np.median(t_all[:, i])).max())}
    # diagnostic: the score with each side's coupling channels centred on its own median (what a centre
    # refitted on the robot's constant coupling offsets would give); the shipped scale unchanged
    own = []
    for ws in (ws_real, ws_twin):
        r = det.residuals(ws)
        coupling = [RESIDUALS.index(c) for c in CONSISTENCY_CHANNELS if c.startswith("coupling")]
        centre = det.norm_.mean.copy()
        centre[coupling] = np.median(r[:, :, coupling].reshape(-1, len(coupling)), axis=0)
        idx = [RESIDUALS.index(c) for c in CONSISTENCY_CHANNELS]
        own.append((np.abs(r - centre) / det.norm_.std)[:, :, idx].max(axis=(1, 2)))
    entry = {"file": str(joint.path), "twin_input": str(dac.path), "channels": list(CONSISTENCY_CHANNELS),
             "joint_file_rows_after_dac_rows": shift, **compare(real, twin),
             "per_channel": _channel_table(list(CONSISTENCY_CHANNELS), cr, ct), "residuals": causes,
             "diagnostic_coupling_centred_on_own_median": compare(*own)}
    return Scored(ws_real.t_start - joint.time[0], real, twin, entry)


def score_torque_motion(det: TorqueMotion, dac: DacRecording, params: TwinParams, replay: FrameReplay,
                        ticks: int) -> Scored:
    """The torque-to-motion residual on dac_mvel_mpos.txt and on the twin restarted every frame."""
    tel = recording_telemetry(dac.time, dac.jpos, dac.mpos, logged_tau(dac.dac))
    ws_real = log_windows(tel, params)
    rows = window_rows(ws_real, dac.time[0], ticks)
    keep = _windows_kept(rows, dac_included(dac)) & (rows[:, -1] < len(replay.frame_rows) * ticks)
    ws_real = ws_real.take(keep)
    frames = rows[keep] // ticks
    x = ws_real.x.copy()
    dq = replay.displacement()
    for k, j in enumerate(POSITIONING):
        x[:, 1:, difference_channel(j)] = dq[frames[:, 1:], k]
    ws_twin = replace(ws_real, x=x.astype(np.float32))
    cr, ct = torque_motion_channels(det, ws_real), torque_motion_channels(det, ws_twin)
    real, twin = cr.max(axis=1), ct.max(axis=1)
    d_real = ws_real.x[:, 1:, [difference_channel(j) for j in POSITIONING]].reshape(-1, 3).astype(float)
    d_twin = ws_twin.x[:, 1:, [difference_channel(j) for j in POSITIONING]].reshape(-1, 3).astype(float)
    names = ["shoulder", "elbow", "insertion"]
    causes = {n: {"real_displacement_sd": float(d_real[:, k].std()), "twin_displacement_sd": float(d_twin[:, k].std()),
                  "twin_on_real_displacement_r2": float(1 - np.var(d_real[:, k] - d_twin[:, k]) / np.var(d_real[:, k]))
                  if np.var(d_real[:, k]) > 0 else None,
                  "shipped_residual_sd": float(det.residual_norm_.std[k])}
              for k, n in enumerate(names)}
    entry = {"file": str(dac.path), "channels": names, "frame_restart": f"every frame ({ticks} ticks)",
             **compare(real, twin), "per_channel": _channel_table(names, cr, ct), "displacement": causes}
    return Scored(ws_real.t_start - dac.time[0], real, twin, entry)


def score_tracking(det: Tracking, servo: ServoRecording, params: TwinParams, ticks: int,
                   engine: str = "batched") -> Scored:
    """The tracking error of J1 on mpos_desired_mpos.csv and on the twin following its set point."""
    c = COUPLING[0, 0]  # motor 0 drives J1 alone
    j1 = np.zeros((len(servo.time), 3))
    j1d = np.zeros((len(servo.time), 3))
    m0 = np.zeros((len(servo.time), 3))
    j1[:, 0], j1d[:, 0], m0[:, 0] = servo.mpos / c, servo.mpos_d / c, servo.mpos
    ws_real = log_windows(recording_telemetry(servo.time, j1, m0, jpos_d3=j1d), params)
    twin_tel = servo_telemetry(servo, params, engine)
    ws_twin = log_windows(twin_tel, params)
    excl = servo_exclusion(servo)
    rows = window_rows(ws_real, servo.time[0], ticks)
    keep = _windows_kept(rows, excl.keep)
    ws_real, ws_twin = ws_real.take(keep), ws_twin.take(keep)
    cr, ct = tracking_channels(det, ws_real), tracking_channels(det, ws_twin)
    real, twin = cr.max(axis=1), ct.max(axis=1)
    lead = int(det.lead_[0])
    e_real = aligned_residuals(ws_real, det.lead_)[:, lead:, 0].ravel()
    e_twin = aligned_residuals(ws_twin, det.lead_)[:, lead:, 0].ravel()
    gravity = servo_gravity_diagnostic(servo, excl)
    entry = {"file": str(servo.path), "channels": ["J1"], "engine": engine,
             "windows_excluded": int((~keep).sum()), **compare(real, twin),
             "per_channel": _channel_table(["J1"], cr, ct),
             "residual_j1": {"shipped_mean_rad": float(det.residual_norm_.mean[0]),
                             "shipped_sd_rad": float(det.residual_norm_.std[0]), "lead_frames": lead,
                             "real_mean_rad": float(e_real.mean()), "real_sd_rad": float(e_real.std()),
                             "twin_mean_rad": float(e_twin.mean()), "twin_sd_rad": float(e_twin.std()),
                             "real_gravity_coefficient": {p: gravity[p]["gravity_coefficient"] for p in ("fit", "held_out")}}}
    return Scored(ws_real.t_start - servo.time[0], real, twin, entry)


def load_shipped(folder: str | Path, name: str) -> Consistency | Tracking | TorqueMotion:
    """The shipped detector ``name`` from ``folder`` (detectors.registry's file name)."""
    s = spec(name)
    path = Path(folder) / f"{name}{s.suffix}"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no shipped {name} detector (raven2-twin train-detectors writes it)")
    return s.load(path)


def sim2real(directory: str | Path, params: TwinParams, detectors_dir: str | Path, trace_dir: str | Path | None = None,
             rig: str = DEFAULT_RIG, engine: str = "batched") -> dict:
    """Every scorable shipped detector on the recordings in ``directory`` (any subset; a missing file
    skips its detectors, named with the reason) and on the twin (``params`` on ``rig``); traces
    ``sim2real_<detector>.csv`` (t_s, score_real, score_twin) under ``trace_dir``."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: not a directory of RAVEN II recordings")
    params = replace(params, rig=rig)
    ticks = frame_ticks(params)
    have = {name: (directory / name).is_file() for name in (realdata.DAC_FILE, realdata.JOINT_FILE, realdata.SERVO_FILE)}
    out: dict = {"directory": str(directory), "rig": rig, "log_rate_hz": params.log_rate_hz, "frame_ticks": ticks,
                 "window_stride_frames": 1, "files_present": have, "ratio_band": list(RATIO_BAND),
                 "ratio": "twin / real", "t_s": "time of the window's first frame, s from the recording's first row",
                 "detectors": {}, "skipped": {}, "not_scored": dict(NOT_SCORED)}
    dac = realdata.read_dac(directory / realdata.DAC_FILE) if have[realdata.DAC_FILE] else None
    joint = realdata.read_joint123(directory / realdata.JOINT_FILE) if have[realdata.JOINT_FILE] else None
    servo = realdata.read_servo(directory / realdata.SERVO_FILE) if have[realdata.SERVO_FILE] else None
    replay = frame_replay(dac, params, ticks, rig) if dac is not None else None
    results: dict[str, Scored] = {}
    if joint is None or dac is None:
        missing = [f for f in (realdata.JOINT_FILE, realdata.DAC_FILE) if not have[f]]
        out["skipped"]["consistency"] = (f"{', '.join(missing)} not in {directory}: the real side reads "
                                         f"{realdata.JOINT_FILE}, the twin replays the DAC of {realdata.DAC_FILE}")
    else:
        results["consistency"] = score_consistency(load_shipped(detectors_dir, "consistency"), joint, dac, params,
                                                   replay, ticks)
    if servo is None:
        out["skipped"]["tracking"] = f"{realdata.SERVO_FILE} not in {directory}"
    else:
        results["tracking"] = score_tracking(load_shipped(detectors_dir, "tracking"), servo, params, ticks, engine)
    if dac is None:
        out["skipped"]["torque_motion"] = f"{realdata.DAC_FILE} not in {directory}"
    else:
        results["torque_motion"] = score_torque_motion(load_shipped(detectors_dir, "torque_motion"), dac, params,
                                                       replay, ticks)
    for name, s in results.items():
        if len(s.real) == 0:
            raise ValueError(f"{s.entry['file']}: no detector window of {WINDOW} frames ({WINDOW * ticks} rows) "
                             "with every row scored; a longer recording is needed")
        out["detectors"][name] = s.entry
        if trace_dir is not None:
            write_trace(Path(trace_dir) / f"sim2real_{name}.csv", {"t_s": s.t_s, "score_real": s.real,
                                                                    "score_twin": s.twin})
    return out


def table(result: dict) -> str:
    """The printed table: per detector p50 / p90 / p99 / max of real and twin and their ratios."""
    lines = [f"{'detector':<14} {'windows':>7} {'quantile':>8} {'real':>10} {'twin':>10} {'twin/real':>9} {'in band':>7}"]
    for name, e in result["detectors"].items():
        for k in ("p50", "p90", "p99", "max"):
            r = e["ratio"][k]
            band = ("yes" if e["in_band"][k] else "NO") if k in e["in_band"] else ""
            lines.append(f"{name if k == 'p50' else '':<14} {e['windows'] if k == 'p50' else '':>7} {k:>8} "
                         f"{e['real'][k]:>10.3f} {e['twin'][k]:>10.3f} {'-' if r is None else f'{r:.3f}':>9} {band:>7}".rstrip())
    return "\n".join(lines)



