"""The twin against the real 1 kHz RAVEN II recordings (``twin.realdata``).

Two checks, each on the earlier (fit) part and the later (held-out) part of a recording:

- **DAC to motion** (``dac_mvel_mpos.txt``): the recorded DAC counts drive the twin's three
  positioning motors as the whole motor command (the controller bypassed, gravity on).
  (a) Restarted from the recorded motor state every ``HORIZON_S``: links at the rigid coupling of
  the motor angles, cables unstretched, velocities likewise; the velocity R^2 of the prediction
  up to 100 ms ahead. (b) Open loop over the whole file from its first row: the velocity
  correlation, beside the published Li model's output on the same DAC.
- **Servo** (``mpos_desired_mpos.csv``): the twin's closed loop (``twin.trial.run_trial``, the
  campaigns' engine) follows the recorded motor-0 set point; lead of set point over motor
  (velocity cross-correlation at 1 kHz), the SD reduction aligning by it brings, the tracking
  error's SD, for the twin and the robot, and the R^2 of the twin's tracking error against the
  robot's.

Exclusion rules (the same rows for twin and robot, counted in the result):
- DAC: rows whose three DAC counts are all zero (no motor command: not in closed loop).
- Servo: rows whose set point lies outside the shoulder's software limits (the arm is held at
  its stop, not servoing: the recording's pedal-up excursion to -4 deg) and the
  ``SERVO_RECOVERY_S`` after each such run; and runs of ``FROZEN_ROWS`` or more identical set
  points (a frozen master).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout

from calibration.identify import r_squared
from twin.commands import Commands
from twin.kinematics import HOME, LOWER, UPPER
from twin.model import Twin
from twin.params import TICK, TwinParams
from twin.realdata import (
    DAC_TORQUE_SIGN,
    DacRecording,
    JointRecording,
    ModelOutput,
    ServoRecording,
    motors_to_positioning_joints,
)
from twin.transmission import COUPLING, NM_PER_COUNT, POSITIONING, TRANSMISSION

HORIZON_S = 0.1  #: s, restart period and prediction horizon of check (a)
#: Fit / held-out split (fraction of each recording's rows): the earlier part is what
#: calibration.plantfit may use, the later part is only scored.
FIT_FRACTION_DAC = 0.6  #: dac_mvel_mpos.txt: 10 s -> rows 1-6000 fit, 6001-10000 held out
FIT_FRACTION_SERVO = 0.5  #: mpos_desired_mpos.csv: 9 s -> 4.5 s and 4.5 s
SERVO_RECOVERY_S = 0.25  #: s excluded after the set point returns inside the software limits
FROZEN_ROWS = 50  #: identical consecutive set points that count as a frozen master
MAX_LEAD_S = 0.2  #: s, the largest lead searched
_P = list(POSITIONING)


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    if np.std(a) == 0 or np.std(b) == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def split_row(n: int, fraction: float) -> int:
    """First row (0-based) of the held-out part of an n-row recording."""
    return int(round(n * fraction))


# --------------------------------------------------------------------------- DAC to motion


class DacPlant:
    """The twin's plant driven by recorded DAC counts: motor actuators take capstan Nm."""

    def __init__(self, params: TwinParams | None = None, load: str = "unloaded") -> None:
        self.params = params or TwinParams()
        self.twin = Twin(load, self.params)
        self.model, self.data = self.twin.model, self.twin.data
        self.twin.set_pose(HOME)
        self._template = self.twin.get_state()
        m = self.model
        self._qpos = 1 + np.arange(m.nq)  # FULLPHYSICS: time, qpos, qvel, ...
        self._qvel = 1 + m.nq + np.arange(m.nv)
        self._rotor_vel = self._qvel[self.twin.dof_rotor[_P]]

    def torque(self, dac: np.ndarray) -> np.ndarray:
        """Capstan Nm (n, nu) for DAC counts (n, 3): the recorded robot's sign, gain and offset."""
        ctrl = np.zeros((len(dac), self.model.nu))
        gain = DAC_TORQUE_SIGN * NM_PER_COUNT[_P] * np.asarray(self.params.dac_gain_scale)
        ctrl[:, self.twin.act_motor[_P]] = np.asarray(dac, float) * gain + np.asarray(self.params.dac_offset_nm)
        return ctrl

    def states(self, mpos: np.ndarray, mvel: np.ndarray) -> np.ndarray:
        """Full states (n, nstate) from recorded motor angles and velocities (n, 3), rad, rad/s:
        links at their rigid coupling, tool joints at home, every cable unstretched."""
        n = len(mpos)
        q = np.tile(HOME, (n, 1))
        q[:, _P] = motors_to_positioning_joints(mpos)
        qd = np.zeros((n, len(HOME)))
        qd[:, _P] = motors_to_positioning_joints(mvel)
        out = np.tile(self._template, (n, 1))
        tw = self.twin
        out[:, self._qpos[tw.qpos_link]] = q
        out[:, self._qpos[tw.qpos_rotor]] = q @ COUPLING.T
        out[:, self._qvel[tw.dof_link]] = qd
        out[:, self._qvel[tw.dof_rotor]] = qd @ COUPLING.T
        return out

    def run(self, state0: np.ndarray, ctrl: np.ndarray) -> np.ndarray:
        """Full states (nbatch, nstep, nstate) after each step of rollouts from ``state0``
        (nbatch, nstate) under ``ctrl`` (nbatch, nstep, nu)."""
        datas = [mujoco.MjData(self.model) for _ in range(min(2, len(state0)))]
        state, _ = rollout.rollout(self.model, datas, state0, ctrl)
        if not np.all(np.isfinite(state)):
            raise ValueError("the DAC-driven twin diverged (non-finite state)")
        return state

    def rotor_velocity(self, state: np.ndarray) -> np.ndarray:
        """Positioning rotor velocities (..., 3), rad/s, of full states."""
        return state[..., self._rotor_vel]

    def link_position(self, state: np.ndarray) -> np.ndarray:
        """Positioning joint positions (..., 3), rad, rad, m, of full states."""
        return state[..., self._qpos[self.twin.qpos_link[_P]]]


def horizon_prediction(plant: DacPlant, rec: DacRecording, horizon: int | None = None) -> np.ndarray:
    """Predicted motor velocities (n, 3), rad/s: every ``horizon`` rows the twin restarts from
    the recorded state and runs on the recorded DAC; row r > 0 holds the prediction made at the
    last restart at or before row r - 1 (1 to ``horizon`` ms ahead), row 0 the recorded value."""
    horizon = horizon or int(round(HORIZON_S / TICK))
    n = len(rec.time)
    starts = np.arange(0, n - 1, horizon)
    state0 = plant.states(rec.mpos[starts], rec.mvel[starts])
    ctrl_rows = plant.torque(rec.dac)
    ctrl = np.zeros((len(starts), horizon, plant.model.nu))
    for b, s in enumerate(starts):
        seg = ctrl_rows[s : s + horizon]
        ctrl[b, : len(seg)] = seg
    vel = plant.rotor_velocity(plant.run(state0, ctrl))
    out = np.empty((n, 3))
    out[0] = rec.mvel[0]
    for b, s in enumerate(starts):
        m = min(horizon, n - 1 - s)
        out[s + 1 : s + 1 + m] = vel[b, :m]
    return out


#: A joint counts as at its limit within this much of it (rad, rad, m).
LIMIT_MARGIN = np.array([np.radians(0.5), np.radians(0.5), 1e-3])


def open_loop(plant: DacPlant, rec: DacRecording) -> tuple[np.ndarray, np.ndarray]:
    """Motor velocities (n, 3), rad/s, and joint positions (n, 3) of one open-loop run on the
    whole DAC from row 0."""
    state = plant.run(plant.states(rec.mpos[:1], rec.mvel[:1]), plant.torque(rec.dac[:-1])[None])[0]
    vel = np.vstack([rec.mvel[:1], plant.rotor_velocity(state)])
    q = np.vstack([rec.jpos[:1], plant.link_position(state)])
    return vel, q


def dac_included(rec: DacRecording) -> np.ndarray:
    """Rows in closed-loop motion: not all three DAC counts zero."""
    return ~np.all(rec.dac == 0, axis=1)


def dac_check(rec: DacRecording, params: TwinParams | None = None, li: ModelOutput | None = None) -> tuple[dict, dict]:
    """Scores of checks (a) and (b) per motor and part, and the traces (motor deg/s)."""
    plant = DacPlant(params)
    h100 = horizon_prediction(plant, rec)
    opened, q_open = open_loop(plant, rec)
    at_limit = (q_open < LOWER[_P] + LIMIT_MARGIN) | (q_open > UPPER[_P] - LIMIT_MARGIN)
    n = len(rec.time)
    split = split_row(n, FIT_FRACTION_DAC)
    keep = dac_included(rec)
    keep[0] = False  # the first row is the initial state, not a prediction
    parts = {"fit": np.arange(n) < split, "held_out": np.arange(n) >= split}
    out: dict = {"rows": n, "excluded_rows_dac_all_zero": int(np.sum(np.all(rec.dac == 0, axis=1))),
                 "parts": {"fit": [1, split], "held_out": [split + 1, n]}, "motors": {}}
    if li is not None and len(li.mvel) != n:
        raise ValueError(f"{li.path}: {len(li.mvel)} rows, expected {n} (one per row of {rec.path})")
    for k in range(3):
        entry: dict = {}
        for part, rows in parts.items():
            sel = rows & keep
            e = {"velocity_r2_h100": r_squared(rec.mvel[sel, k], h100[sel, k]),
                 "velocity_corr_open": _corr(rec.mvel[sel, k], opened[sel, k])}
            if li is not None:
                e["li_velocity_corr"] = _corr(rec.mvel[sel, k], li.mvel[sel, k])
            entry[part] = e
        # diagnostic: an open-loop twin that reaches a joint limit stops following the robot there
        first = int(np.argmax(at_limit[:, k])) if at_limit[:, k].any() else n
        before = keep & (np.arange(n) < first)
        entry["open_loop_rows_at_joint_limit"] = int(at_limit[:, k].sum())
        entry["open_loop_first_row_at_joint_limit"] = first + 1 if first < n else None
        entry["velocity_corr_open_before_limit"] = _corr(rec.mvel[before, k], opened[before, k])
        if li is not None:
            entry["li_velocity_corr_before_limit"] = _corr(rec.mvel[before, k], li.mvel[before, k])
        out["motors"][str(k)] = entry
    traces = {"t_s": rec.time, **{f"mvel{k}_h100": np.degrees(h100[:, k]) for k in range(3)},
              **{f"mvel{k}_open": np.degrees(opened[:, k]) for k in range(3)}}
    return out, traces


# --------------------------------------------------------------------------- servo


def _runs(flag: np.ndarray) -> list[tuple[int, int]]:
    """(start, end exclusive) of each run of True."""
    d = np.diff(np.r_[0, flag.astype(int), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


@dataclass(frozen=True)
class ServoExclusion:
    """Which rows of a servo recording are scored, and why the others are not."""

    keep: np.ndarray
    outside_limits: int
    recovery: int
    frozen: int


def servo_exclusion(rec: ServoRecording) -> ServoExclusion:
    """Rows not in closed-loop motion by the module's rule (the same for twin and robot)."""
    n = len(rec.mpos_d)
    j1 = rec.mpos_d / TRANSMISSION[0]
    outside = (j1 < LOWER[0]) | (j1 > UPPER[0])
    recovery = np.zeros(n, bool)
    rec_rows = int(round(SERVO_RECOVERY_S / TICK))
    for _, end in _runs(outside):
        recovery[end : end + rec_rows] = True
    recovery &= ~outside
    same = np.r_[False, np.diff(rec.mpos_d) == 0]
    frozen = np.zeros(n, bool)
    for start, end in _runs(same):
        if end - start + 1 >= FROZEN_ROWS:
            frozen[max(start - 1, 0) : end] = True
    frozen &= ~(outside | recovery)
    keep = ~(outside | recovery | frozen)
    return ServoExclusion(keep, int(outside.sum()), int(recovery.sum()), int(frozen.sum()))


def masked_lead(u: np.ndarray, y: np.ndarray, keep: np.ndarray, max_lag: int) -> tuple[int, float]:
    """Lead (rows) of u over y at the peak of their velocities' cross-correlation, and the SD
    reduction of u - y that aligning by it brings; only pairs of kept rows count (velocities are
    first differences inside runs of kept rows). ``calibration.identify.lead_frames`` is the
    same definition on a log without exclusions."""
    du, dy = np.diff(u), np.diff(y)
    ok = keep[1:] & keep[:-1]
    du = np.where(ok, du - du[ok].mean(), 0.0)
    dy = np.where(ok, dy - dy[ok].mean(), 0.0)
    n = len(du)
    cc = []
    for lag in range(max_lag + 1):
        both = ok[: n - lag] & ok[lag:]
        cc.append(np.dot(du[: n - lag], dy[lag:]) / max(both.sum(), 1))
    lag = int(np.argmax(cc))
    before = np.std((u - y)[keep])
    pair = keep[: len(u) - lag] & keep[lag:]
    after = np.std((u[: len(u) - lag] - y[lag:])[pair])
    return lag, float(1 - after / before) if before > 0 else float("nan")


def servo_commands(rec: ServoRecording) -> Commands:
    """Joint set points (1 kHz) from the recorded motor-0 set point: J1 = mpos_d0 / the shoulder
    ratio (motor 0 takes up only J1), clipped to the software limits (excluded rows only),
    every other joint held at home."""
    q = np.tile(HOME, (len(rec.mpos_d), 1))
    q[:, 0] = np.clip(rec.mpos_d / COUPLING[0, 0], LOWER[0], UPPER[0])  # COUPLING row 0 is J1 alone
    return Commands(q, f"{rec.path} (motor-0 set point)")


def servo_scores(rec: ServoRecording, twin_mpos: np.ndarray, excl: ServoExclusion) -> dict:
    """Lead, SD reduction, tracking SD (motor deg) of robot and twin; R^2 of the twin's tracking
    error against the robot's; per part."""
    n = len(rec.mpos_d)
    split = split_row(n, FIT_FRACTION_SERVO)
    max_lag = int(round(MAX_LEAD_S / TICK))
    out: dict = {"rows": n, "parts": {"fit": [1, split], "held_out": [split + 1, n]},
                 "excluded": {"outside_software_limits": excl.outside_limits, "recovery": excl.recovery,
                              "frozen_setpoint": excl.frozen}}
    for part, rows in (("fit", np.arange(n) < split), ("held_out", np.arange(n) >= split)):
        keep = excl.keep & rows
        entry: dict = {"rows_scored": int(keep.sum())}
        for who, y in (("robot", rec.mpos), ("twin", twin_mpos)):
            lag, red = masked_lead(rec.mpos_d, y, keep, max_lag)
            entry[who] = {"lead_ms": lag * TICK * 1e3, "alignment_sd_reduction": red,
                          "tracking_sd_motor_deg": float(np.degrees(np.std((rec.mpos_d - y)[keep])))}
        e_robot = (rec.mpos_d - rec.mpos)[keep]
        e_twin = (rec.mpos_d - twin_mpos)[keep]
        entry["tracking_error_r2"] = r_squared(e_robot, e_twin)
        entry["lead_difference_ms"] = entry["twin"]["lead_ms"] - entry["robot"]["lead_ms"]
        out[part] = entry
    return out


def servo_check(rec: ServoRecording, params: TwinParams | None = None, engine: str = "batched") -> tuple[dict, dict]:
    """The twin's closed loop on the recorded set point: scores and the trace (motor deg)."""
    from twin.trial import run_trial

    params = params or TwinParams()
    result = run_trial(servo_commands(rec), None, load="unloaded", params=params, engine=engine)
    twin_mpos = result.clean.mpos[:, 0]
    if len(twin_mpos) != len(rec.mpos_d):
        raise ValueError(f"twin returned {len(twin_mpos)} rows for {len(rec.mpos_d)} set points")
    excl = servo_exclusion(rec)
    out = servo_scores(rec, twin_mpos, excl)
    out["engine"] = engine
    return out, {"t_s": rec.time, "mpos0": np.degrees(twin_mpos)}


def write_trace(path: Path, columns: dict) -> None:
    """CSV with a header, one row per input row (%.9g)."""
    names = list(columns)
    table = np.column_stack([np.asarray(columns[c], float) for c in names])
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, table, delimiter=",", header=",".join(names), comments="", fmt="%.9g")


def realcheck(directory: str | Path, params: TwinParams | None = None, trace_dir: str | Path | None = None,
              params_label: str = "facts") -> dict:
    """Both checks on the recordings in ``directory`` (any subset; a missing file skips its part)."""
    from twin import realdata

    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: not a directory of RAVEN II recordings")
    params = params or TwinParams()
    files = {name: (directory / name).is_file() for name in
             (realdata.DAC_FILE, realdata.LI_FILE, realdata.SERVO_FILE, realdata.JOINT_FILE)}
    out: dict = {"directory": str(directory), "params": params_label, "files_present": files, "skipped": {},
                 "rules": {"dac": "rows with all three DAC counts zero are excluded",
                           "servo": f"rows with the set point outside the shoulder's software limits, the "
                                    f"{SERVO_RECOVERY_S} s after each such run, and runs of >= {FROZEN_ROWS} "
                                    f"identical set points are excluded",
                           "dac_fit_fraction": FIT_FRACTION_DAC, "servo_fit_fraction": FIT_FRACTION_SERVO,
                           "horizon_s": HORIZON_S}}
    trace_dir = Path(trace_dir) if trace_dir is not None else None
    if files[realdata.DAC_FILE]:
        rec = realdata.read_dac(directory / realdata.DAC_FILE)
        li = realdata.read_li(directory / realdata.LI_FILE) if files[realdata.LI_FILE] else None
        if li is None:
            out["skipped"]["li"] = f"{realdata.LI_FILE} not in {directory}: no published-model baseline"
        out["dac"], traces = dac_check(rec, params, li)
        if trace_dir is not None:
            write_trace(trace_dir / "realcheck_dac.csv", traces)
    else:
        out["skipped"]["dac"] = f"{realdata.DAC_FILE} not in {directory}: DAC-to-motion check skipped"
    if files[realdata.SERVO_FILE]:
        rec_s = realdata.read_servo(directory / realdata.SERVO_FILE)
        out["servo"], traces = servo_check(rec_s, params)
        if trace_dir is not None:
            write_trace(trace_dir / "realcheck_servo.csv", traces)
    else:
        out["skipped"]["servo"] = f"{realdata.SERVO_FILE} not in {directory}: servo check skipped"
    if files[realdata.JOINT_FILE]:
        out["transmission"] = transmission_check(realdata.read_joint123(directory / realdata.JOINT_FILE))
    return out


def transmission_check(rec: JointRecording) -> dict:
    """Largest gap between the recorded joints and the facts' coupling of the recorded motors."""
    q = motors_to_positioning_joints(rec.mpos)
    gap = np.abs(q - rec.jpos).max(axis=0)
    ratio = float(np.polyfit(rec.jpos[:, 0], rec.mpos[:, 0], 1)[0])
    return {"max_gap_deg_j1_j2": [float(np.degrees(gap[0])), float(np.degrees(gap[1]))],
            "max_gap_mm_j3": float(gap[2] * 1e3), "shoulder_ratio_fitted": ratio,
            "shoulder_ratio_facts": float(TRANSMISSION[0])}
