"""Readers for the real RAVEN II recordings in ``data/uiuc_raven2_sim/`` (SI units inside).

The files (provenance and units in ``data/README.md``) are 1 kHz recordings of a real RAVEN II
gold arm from the UIUC DEPEND group's ``raven2_sim`` repository, and one published model's
output on the same DAC. Every reader checks the layout row by row and raises ``ValueError``
naming the file, the 1-based row (line of the file) and the column, and refuses a recording
without motion. Motor angles are converted from motor degrees to motor-shaft rad; joints go
through the facts' rigid coupling (``twin.transmission``), never through a private ratio.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twin.logformat import UM_PER_M
from twin.params import TICK
from twin.resources import data_dir
from twin.transmission import N_JOINTS, POSITIONING, joints_to_motors, motors_to_joints

#: The vendored excerpt (package data: twin.resources).
DATA_DIR = data_dir()
#: File names as in the source repository.
DAC_FILE = "dac_mvel_mpos.txt"
JOINT_FILE = "test_joint123.csv"
SERVO_FILE = "mpos_desired_mpos.csv"
LI_FILE = "Li_DYN_model_output.csv"

DAC_COLUMNS = ("mpos0", "mpos1", "mpos2", "mvel0", "mvel1", "mvel2", "dac0", "dac1", "dac2")
JOINT_COLUMNS = ("jpos0", "jpos1", "jpos2", "jvel0", "jvel1", "jvel2", "mpos0", "mpos1", "mpos2",
                 "mvel0", "mvel1", "mvel2", "tau0", "tau1", "tau2")
SERVO_COLUMNS = ("mpos_d0", "mpos0", "diff")
LI_COLUMNS = ("mpos0", "mvel0", "mpos1", "mvel1", "mpos2", "mvel2")

#: Sign of the capstan torque a positive DAC count writes, in the motor-angle direction of the
#: recordings: test_joint123.csv's tau is -2.707e-4 Nm per count of the DAC column of
#: dac_mvel_mpos.txt on all three motors (correlation -0.998 or stronger; tests/test_realdata.py).
DAC_TORQUE_SIGN = -1.0
#: The recordings' sample period (s): one ravenstate message per 1 ms control tick.
SAMPLE_PERIOD = TICK
_DEG = np.pi / 180.0


@dataclass(frozen=True)
class DacRecording:
    """DAC counts and motor motion of the three positioning motors (shoulder, elbow, insertion).

    time s from the first row; mpos motor-shaft rad; mvel motor rad/s; dac counts (as written
    by the RAVEN software: the whole motor command, PD plus gravity compensation).
    """

    path: Path
    time: np.ndarray
    mpos: np.ndarray
    mvel: np.ndarray
    dac: np.ndarray

    @property
    def jpos(self) -> np.ndarray:
        """Joint positions (n, 3), rad, rad, m, from the motors through the rigid coupling."""
        return motors_to_positioning_joints(self.mpos)


@dataclass(frozen=True)
class JointRecording:
    """``test_joint123.csv``: joints (rad, rad, m; velocities per s), motors (rad, rad/s), tau (Nm)."""

    path: Path
    time: np.ndarray
    jpos: np.ndarray
    jvel: np.ndarray
    mpos: np.ndarray
    mvel: np.ndarray
    tau: np.ndarray


@dataclass(frozen=True)
class ServoRecording:
    """Motor 0 (shoulder) set point and measured angle, motor-shaft rad, 1 kHz."""

    path: Path
    time: np.ndarray
    mpos_d: np.ndarray
    mpos: np.ndarray


@dataclass(frozen=True)
class ModelOutput:
    """A published model's estimate of the three motors (``Li_DYN_model_output.csv``), rad, rad/s,
    in the file's own sign convention (see ``data/README.md``)."""

    path: Path
    time: np.ndarray
    mpos: np.ndarray
    mvel: np.ndarray


def motors_to_positioning_joints(mpos3: np.ndarray) -> np.ndarray:
    """Positioning joints (n, 3) from the three positioning motor angles (n, 3), rad.

    The coupling is block lower-triangular (tool motors follow the carriage, not the other way),
    so the first three joints depend only on the first three motors.
    """
    m = np.zeros((len(mpos3), N_JOINTS))
    m[:, list(POSITIONING)] = mpos3
    return motors_to_joints(m)[:, list(POSITIONING)]


def positioning_joints_to_motors(q3: np.ndarray) -> np.ndarray:
    """The three positioning motor angles (n, 3), rad, from joints (n, 3), rad, rad, m."""
    q = np.zeros((len(q3), N_JOINTS))
    q[:, list(POSITIONING)] = q3
    return joints_to_motors(q)[:, list(POSITIONING)]


def _read_table(path: Path, columns: tuple[str, ...], header: bool, delimiter: str | None) -> np.ndarray:
    """Parse a numeric table row by row; errors name the file, 1-based row and column."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such recording")
    text = path.read_text(errors="replace")
    lines = text.splitlines()
    layout = (f"{len(columns)} {'comma' if delimiter == ',' else 'whitespace'}-separated columns "
              f"({', '.join(columns)})" + (" after a header row" if header else ", no header"))
    if not lines:
        raise ValueError(f"{path}: empty file, expected {layout}")
    start = 0
    if header:
        names = tuple(c.strip() for c in lines[0].split(delimiter))
        if names != columns:
            raise ValueError(f"{path}: row 1: header {', '.join(names)!s} is not this recording's layout; "
                             f"expected {layout}")
        start = 1
    out = np.empty((len(lines) - start, len(columns)))
    n = 0
    for i in range(start, len(lines)):
        line = lines[i]
        if not line.strip():
            if i == len(lines) - 1:
                break
            raise ValueError(f"{path}: row {i + 1}: empty line inside the table; expected {layout}")
        cells = line.split(delimiter)
        if delimiter == ",":
            cells = [c.strip() for c in cells]
        if len(cells) != len(columns):
            raise ValueError(f"{path}: row {i + 1}: {len(cells)} columns, expected {layout}")
        for j, cell in enumerate(cells):
            try:
                v = float(cell)
            except ValueError:
                raise ValueError(f"{path}: row {i + 1}, column {j + 1} ({columns[j]}): {cell!r} is not a number; "
                                 f"expected {layout}") from None
            if not np.isfinite(v):
                raise ValueError(f"{path}: row {i + 1}, column {j + 1} ({columns[j]}): non-finite value {cell!r}")
            out[n, j] = v
        n += 1
    out = out[:n]
    if n < 2:
        raise ValueError(f"{path}: {n} data rows; expected at least 2 rows of {layout}")
    return out


def _require_motion(path: Path, positions: np.ndarray, names: tuple[str, ...], first_row: int) -> None:
    """A recording whose positions never change holds no dynamics: refuse it, naming the columns."""
    still = np.all(positions == positions[:1], axis=0)
    if np.all(still):
        raise ValueError(f"{path}: rows {first_row}-{first_row + len(positions) - 1}: no motion "
                         f"(columns {', '.join(names)} never change); a recording in motion is needed")


def _time(n: int) -> np.ndarray:
    return np.arange(n) * SAMPLE_PERIOD


def read_dac(path: str | Path | None = None) -> DacRecording:
    """``dac_mvel_mpos.txt``: 9 whitespace-separated columns, motor deg, deg/s, DAC counts."""
    path = Path(path) if path is not None else DATA_DIR / DAC_FILE
    raw = _read_table(path, DAC_COLUMNS, header=False, delimiter=None)
    _require_motion(path, raw[:, 0:3], DAC_COLUMNS[0:3], 1)
    frac = raw[:, 6:9] != np.round(raw[:, 6:9])
    if frac.any():
        row, col = np.argwhere(frac)[0]
        raise ValueError(f"{path}: row {row + 1}, column {col + 7} ({DAC_COLUMNS[col + 6]}): "
                         f"{raw[row, col + 6]} is not a whole DAC count")
    return DacRecording(path, _time(len(raw)), raw[:, 0:3] * _DEG, raw[:, 3:6] * _DEG, raw[:, 6:9].astype(np.int64))


def read_joint123(path: str | Path | None = None) -> JointRecording:
    """``test_joint123.csv``: joint deg (insertion in the software's deg-like unit, m x 57.2958),
    motor deg, per-second velocities, tau Nm."""
    path = Path(path) if path is not None else DATA_DIR / JOINT_FILE
    raw = _read_table(path, JOINT_COLUMNS, header=True, delimiter=",")
    _require_motion(path, raw[:, 6:9], JOINT_COLUMNS[6:9], 2)
    # every position column is published in degrees; insertion's "degrees" are m * 180/pi
    return JointRecording(path, _time(len(raw)), raw[:, 0:3] * _DEG, raw[:, 3:6] * _DEG, raw[:, 6:9] * _DEG,
                          raw[:, 9:12] * _DEG, raw[:, 12:15].copy())


def read_servo(path: str | Path | None = None) -> ServoRecording:
    """``mpos_desired_mpos.csv``: motor-0 set point, measured angle and mpos0 - mpos_d0, motor deg."""
    path = Path(path) if path is not None else DATA_DIR / SERVO_FILE
    raw = _read_table(path, SERVO_COLUMNS, header=True, delimiter=",")
    _require_motion(path, raw[:, 1:2], SERVO_COLUMNS[1:2], 2)
    bad = np.abs(raw[:, 1] - raw[:, 0] - raw[:, 2]) > 1e-3 * np.maximum(1.0, np.abs(raw[:, 2]))
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{path}: row {i + 2}, column 3 (diff): {raw[i, 2]} is not mpos0 - mpos_d0 = "
                         f"{raw[i, 1] - raw[i, 0]}; is this another file's layout?")
    return ServoRecording(path, _time(len(raw)), raw[:, 0] * _DEG, raw[:, 1] * _DEG)


def read_li(path: str | Path | None = None) -> ModelOutput:
    """``Li_DYN_model_output.csv``: 6 comma-separated columns, no header, rad and rad/s."""
    path = Path(path) if path is not None else DATA_DIR / LI_FILE
    raw = _read_table(path, LI_COLUMNS, header=False, delimiter=",")
    _require_motion(path, raw[:, 0::2], LI_COLUMNS[0::2], 1)
    return ModelOutput(path, _time(len(raw)), raw[:, 0::2].copy(), raw[:, 1::2].copy())


# --- teleop_range.csv (real surgeon motion) ---------------------------------------------------
TELEOP_FILE = "teleop_range.csv"
#: Cells per row of teleop_range.csv: time, 6 tool coordinates, then 8 cells of a two-row
#: max/min summary (ignored).
TELEOP_CELLS = 15
TELEOP_COLUMNS = ("time_ns", "left_x_um", "left_y_um", "left_z_um", "right_x_um", "right_y_um", "right_z_um")


@dataclass(frozen=True)
class TeleopRecording:
    """``teleop_range.csv``: both tools' positions (the software's ``pos``, frame 0 at the RCM;
    twin.kinematics.POS_FRAME_TO_FRAME0), m, one row per 1 ms control tick.

    stamp s: the ROS receive times from the first row (they arrive in bursts of ~40 rows every
    ~40 ms); time s: the reconstructed uniform tick times, row k at k ms (``SAMPLE_PERIOD``).
    """

    path: Path
    stamp: np.ndarray
    time: np.ndarray
    gold: np.ndarray
    green: np.ndarray

    @property
    def max_stamp_lag(self) -> float:
        """Largest |stamp - uniform tick time| after removing the mean offset, s."""
        lag = self.stamp - self.time
        return float(np.max(np.abs(lag - np.median(lag))))


def read_teleop(path: str | Path | None = None) -> TeleopRecording:
    """``teleop_range.csv``: ROS time ns, left (gold) and right tool x, y, z um; columns from
    the 9th on (a max/min summary in rows 2-3) are ignored.

    The rows are one ravenstate message per 1 ms tick (60,940 rows in 60.94 s of stamps); the
    stamps arrive in bursts, so the time base is reconstructed as row k at k ms. Raises
    ``ValueError`` naming the file and 1-based row for a wrong cell count, a non-number, NaN,
    time that does not increase, or stamps whose mean rate is not the 1 kHz tick (1 %).
    """
    path = Path(path) if path is not None else DATA_DIR / TELEOP_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such recording")
    lines = path.read_text(errors="replace").splitlines()
    layout = f"{TELEOP_CELLS} comma-separated cells after a header row ({', '.join(TELEOP_COLUMNS)}, then a summary)"
    if len(lines) < 3:
        raise ValueError(f"{path}: {max(len(lines) - 1, 0)} data rows; expected at least 2 rows of {layout}")
    stamps = np.empty(len(lines) - 1, dtype=np.int64)
    pos = np.empty((len(lines) - 1, 6))
    n = 0
    for i in range(1, len(lines)):
        line = lines[i]
        if not line.strip() and i == len(lines) - 1:
            break
        cells = line.split(",")
        if len(cells) != TELEOP_CELLS:
            raise ValueError(f"{path}: row {i + 1}: {len(cells)} cells, expected {layout}")
        for j in range(7):
            cell = cells[j].strip()
            try:
                v = int(cell) if j == 0 else float(cell)
            except ValueError:
                raise ValueError(f"{path}: row {i + 1}, column {j + 1} ({TELEOP_COLUMNS[j]}): {cell!r} is not a "
                                 f"number; expected {layout}") from None
            if j == 0:
                stamps[n] = v
            elif not np.isfinite(v):
                raise ValueError(f"{path}: row {i + 1}, column {j + 1} ({TELEOP_COLUMNS[j]}): non-finite value {cell!r}")
            else:
                pos[n, j - 1] = v
        if n and stamps[n] <= stamps[n - 1]:
            raise ValueError(f"{path}: row {i + 1}, column 1 (time_ns): {stamps[n]} does not increase on the row "
                             f"before ({stamps[n - 1]})")
        n += 1
    stamps, pos = stamps[:n], pos[:n]
    if n < 2:
        raise ValueError(f"{path}: {n} data rows; expected at least 2 rows of {layout}")
    stamp = (stamps - stamps[0]) * 1e-9
    rate = (n - 1) / stamp[-1]
    if abs(rate * SAMPLE_PERIOD - 1.0) > 0.01:
        raise ValueError(f"{path}: rows 2-{n + 1}: the stamps give {rate:.1f} rows/s, not one row per "
                         f"{SAMPLE_PERIOD * 1e3:g} ms tick; the reconstructed time base would be wrong")
    _require_motion(path, pos[:, :3], TELEOP_COLUMNS[1:4], 2)
    return TeleopRecording(path, stamp, _time(n), pos[:, :3] / UM_PER_M, pos[:, 3:] / UM_PER_M)
