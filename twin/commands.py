"""Master commands: desired joint positions jpos_d at the 1 kHz control rate.

Generators: ``hold`` (the arm holds still), ``sweep`` (all positioning joints back and forth
across the ranges and at the speeds of the public calibration recordings), ``teleop`` (band-limited surgeon motion with tremor
and pauses); and replay of the ``jpos_d`` columns of a 252-column log.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import signal

from twin.kinematics import HOME, LOWER, UPPER
from twin.transmission import JOINTS, N_JOINTS

RATE_HZ = 1000.0  #: control rate, Hz
_DEG = np.pi / 180.0
#: Joint ranges seen in the Peng et al. recordings (J1, J2 rad; J3 m).
RECORDED_LOW = np.array([20 * _DEG, 55 * _DEG, 0.33])
RECORDED_HIGH = np.array([60 * _DEG, 110 * _DEG, 0.42])
#: Speeds seen in those recordings (rad/s, rad/s, m/s).
SPEED_LOW = np.array([1.0 * _DEG, 1.5 * _DEG, 2.5e-3])
SPEED_HIGH = np.array([3.0 * _DEG, 4.0 * _DEG, 7.0e-3])
#: Duration range of one sweep move, s (a choice: long enough to reach the recorded speeds over
#: a few degrees, short enough that a 20 s sweep has several moves).
SWEEP_MOVE_S = (1.5, 4.0)


@dataclass(frozen=True)
class Commands:
    """Desired joint positions (n, 7) at 1 kHz, SI units, and where they came from."""

    jpos_d: np.ndarray
    source: str

    def __post_init__(self) -> None:
        q = np.asarray(self.jpos_d)
        if q.ndim != 2 or q.shape[1] != N_JOINTS or len(q) < 2:
            raise ValueError(f"commands ({self.source}): expected (n >= 2, {N_JOINTS}) joint positions, got {q.shape}")
        bad = ~np.isfinite(q)
        if bad.any():
            row, col = np.argwhere(bad)[0]
            raise ValueError(f"commands ({self.source}): non-finite value at tick {row} joint {JOINTS[col]}")
        tol = 1e-9
        out = (q < LOWER - tol) | (q > UPPER + tol)
        if out.any():
            row, col = np.argwhere(out)[0]
            raise ValueError(
                f"commands ({self.source}): {JOINTS[col]} = {q[row, col]:.6g} at tick {row} is outside its software "
                f"limits [{LOWER[col]:.6g}, {UPPER[col]:.6g}]"
            )

    @property
    def n(self) -> int:
        """Number of 1 ms ticks."""
        return len(self.jpos_d)

    @property
    def time(self) -> np.ndarray:
        """Tick times from 0, s."""
        return np.arange(self.n) / RATE_HZ

    @property
    def duration(self) -> float:
        """Length in s."""
        return self.n / RATE_HZ


def _ticks(duration: float) -> int:
    if not np.isfinite(duration) or duration <= 0:
        raise ValueError(f"duration must be a positive number of seconds, got {duration}")
    return max(2, int(round(duration * RATE_HZ)))


def hold(duration: float, pose: np.ndarray = HOME) -> Commands:
    """The arm holds ``pose`` for ``duration`` s."""
    return Commands(np.tile(np.asarray(pose, float), (_ticks(duration), 1)), "hold")


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _tremor(n: int, rng: np.random.Generator, tremor_deg: float) -> np.ndarray:
    """(n, 3) physiological tremor: band-passed 8-12 Hz noise of ``tremor_deg`` RMS on J1, J2 and
    the same arc at 0.07 m depth on J3 (m)."""
    band = signal.butter(2, [8.0, 12.0], btype="bandpass", fs=RATE_HZ, output="sos")
    tremor = signal.sosfiltfilt(band, rng.standard_normal((n, 3)), axis=0)
    tremor *= (tremor_deg * _DEG) / np.maximum(tremor.std(axis=0), 1e-12)
    tremor[:, 2] *= 0.07
    return tremor


#: deg RMS, the default 8-12 Hz tremor of the operator's hand on generated commands (a choice, not in the facts).
TREMOR_DEG = 0.01


def sweep(duration: float, seed: int = 0, start: np.ndarray = HOME, tremor_deg: float = TREMOR_DEG) -> Commands:
    """Back-and-forth moves of J1-J3 together across the recorded ranges at recorded speeds.

    Every move moves all three positioning joints along a minimum-jerk profile of one duration
    (``SWEEP_MOVE_S`` s); each joint's distance is drawn so that its peak speed lies in the
    recorded speed range (``SPEED_LOW``-``SPEED_HIGH``: 1-3 deg/s J1, 1.5-4 deg/s J2, 2.5-7 mm/s
    J3), in its current direction, which reverses at the end of the recorded range
    (``RECORDED_LOW``-``RECORDED_HIGH``: 20-60 deg, 55-110 deg, 0.33-0.42 m). So every joint
    moves from the first move on, and a 60 s sweep covers about two thirds of each range (seeds
    0-9: 66-77 %). Moves are separated by pauses of 0.2-1 s. The operator's hand
    adds tremor (``tremor_deg`` RMS, 8-12 Hz; 0 for none). Tool joints hold their start values.
    """
    n = _ticks(duration)
    rng = np.random.default_rng(seed)
    q = np.tile(np.asarray(start, float), (n, 1))
    cur = q[0, :3].copy()
    mid = (RECORDED_LOW + RECORDED_HIGH) / 2
    direction = np.where(cur == mid, rng.choice([-1.0, 1.0], 3), np.sign(mid - cur))
    k = 0
    while k < n:
        length = int(np.ceil(rng.uniform(*SWEEP_MOVE_S) * RATE_HZ))
        # minimum jerk peaks at 1.875 x the mean speed: distance = peak speed x duration / 1.875
        distance = rng.uniform(SPEED_LOW, SPEED_HIGH) * (length / RATE_HZ) / 1.875
        target = cur + direction * distance
        beyond = ((target > RECORDED_HIGH) & (direction > 0)) | ((target < RECORDED_LOW) & (direction < 0))
        direction = np.where(beyond, -direction, direction)
        target = np.where(beyond, cur + direction * distance, target)
        seg = _min_jerk(np.linspace(0, 1, length))[:, None]
        end = min(n, k + length)
        q[k:end, :3] = cur + seg[: end - k] * (target - cur)
        k, cur = end, target
        pause = int(rng.uniform(0.2, 1.0) * RATE_HZ)
        q[k : k + pause, :3] = cur
        k += pause
    if tremor_deg > 0:
        q[:, :3] += _tremor(n, rng, tremor_deg)
    return Commands(np.clip(q, LOWER, UPPER), f"sweep(seed={seed})")


def teleop(duration: float, seed: int = 0, start: np.ndarray = HOME, tremor_deg: float = TREMOR_DEG) -> Commands:
    """Surgeon-like motion: band-limited (< ~2 Hz) velocity with pauses, plus 8-12 Hz tremor.

    Velocity per positioning joint is low-passed Gaussian noise with an RMS a third of the
    top recorded speed, gated by random pauses (0.3-1.5 s, smoothed); the path is folded
    back into the recorded ranges; tremor is band-passed 8-12 Hz noise of ``tremor_deg``
    RMS (J3: the same arc at 0.07 m depth). Tool joints wander slowly around their start.
    """
    n = _ticks(duration)
    rng = np.random.default_rng(seed)
    lowpass = signal.butter(4, 2.0, fs=RATE_HZ, output="sos")
    vel = signal.sosfiltfilt(lowpass, rng.standard_normal((n, 3)), axis=0)
    vel *= (SPEED_HIGH / 3) / np.maximum(vel.std(axis=0), 1e-12)
    gate = np.ones(n)
    k = int(rng.uniform(1.0, 4.0) * RATE_HZ)
    while k < n:
        length = int(rng.uniform(0.3, 1.5) * RATE_HZ)
        gate[k : k + length] = 0.0
        k += length + int(rng.uniform(1.0, 4.0) * RATE_HZ)
    window = np.hanning(201)
    gate = np.convolve(gate, window / window.sum(), mode="same")
    path = np.asarray(start, float)[:3] + np.cumsum(vel * gate[:, None], axis=0) / RATE_HZ
    low, span = RECORDED_LOW, RECORDED_HIGH - RECORDED_LOW
    path = low + span - np.abs(np.mod(path - low, 2 * span) - span)  # fold into range
    tremor = _tremor(n, rng, tremor_deg)
    q = np.tile(np.asarray(start, float), (n, 1))
    q[:, :3] = path + tremor * gate[:, None]
    slow = signal.sosfiltfilt(lowpass, rng.standard_normal((n, N_JOINTS - 3)), axis=0)
    q[:, 3:] += 5 * _DEG * slow / np.maximum(slow.std(axis=0), 1e-12)
    return Commands(np.clip(q, LOWER, UPPER), f"teleop(seed={seed})")


def from_time_series(time: np.ndarray, jpos_d: np.ndarray, source: str) -> Commands:
    """Commands from desired joints sampled at arbitrary increasing times (s), linearly
    interpolated onto the 1 kHz grid starting at the first sample."""
    time = np.asarray(time, float)
    if np.any(np.diff(time) <= 0):
        row = int(np.argmax(np.diff(time) <= 0)) + 1
        raise ValueError(f"{source}: time does not increase at sample {row + 1}")
    grid = time[0] + np.arange(int(np.floor((time[-1] - time[0]) * RATE_HZ)) + 1) / RATE_HZ
    q = np.column_stack([np.interp(grid, time, jpos_d[:, j]) for j in range(N_JOINTS)])
    return Commands(q, source)


def from_log(path: str | Path, duration: float | None = None) -> Commands:
    """Replay the ``jpos_d`` columns of a 252-column log (its own timestamps, rebased to 0),
    resampled to 1 kHz; at most ``duration`` s of it."""
    from twin.dataset import read_log_cached

    tel = read_log_cached(path, columns=["jpos_d"])
    cmd = from_time_series(tel.time - tel.time[0], tel.jpos_d, f"log {path}")
    if duration is None:
        return cmd
    return Commands(cmd.jpos_d[: max(2, int(round(duration * RATE_HZ)))], cmd.source)
