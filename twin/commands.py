"""Master commands: desired joint positions jpos_d at the 1 kHz control rate.

Generators: ``hold`` (the arm holds still), ``sweep`` (all positioning joints back and forth
across the ranges and at the speeds of the public calibration recordings), ``teleop`` (band-limited surgeon motion with tremor
and pauses); replay of the ``jpos_d`` columns of a 252-column log; and ``uiuc_teleop``, real
surgeon motion (the vendored teleoperated run's gold tool positions through the inverse kinematics).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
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


#: deg RMS, the default 8-12 Hz tremor of the operator's hand on generated commands: measured on
#: the real teleoperated run (data/uiuc_raven2_sim/teleop_range.csv, gold arm, its usable spans,
#: joint space after twin.kinematics.positioning_ik): the 8-12 Hz band-passed RMS of J1 and J2,
#: averaged, rounded to 0.001 deg (``teleop_statistics``; results/teleop_stats.json,
#: ``python -m twin.commands --teleop-stats results/teleop_stats.json``). It replaces 0.01 deg, a choice.
TREMOR_DEG = 0.068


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


#: The synthetic teleop's targets, fitted to the real teleoperated run (``measured_teleop_statistics``,
#: results/teleop_stats.json): RMS speed of the motion below 5 Hz, J1 deg/s, J2 deg/s, J3 mm/s
#: (pooled over the run's usable spans, rounded to 0.1), and the lengths of its moves and pauses
#: (s; the run's 22 moves have a median 0.7 s and 90th percentile 5.9 s, its 20 pauses a median
#: 3.2 s up to 10.8 s; uniform ranges that give its moving fraction, 0.52).
TELEOP_SPEED_RMS = np.array([19.0, 28.0, 27.2])
TELEOP_MOVE_S = (0.5, 6.0)
TELEOP_PAUSE_S = (0.2, 6.0)
_TELEOP_UNIT_SI = np.array([_DEG, _DEG, 1e-3])  # deg/s, deg/s, mm/s -> rad/s, rad/s, m/s


def teleop(duration: float, seed: int = 0, start: np.ndarray = HOME, tremor_deg: float = TREMOR_DEG,
           speed_rms: np.ndarray = TELEOP_SPEED_RMS) -> Commands:
    """Surgeon-like motion with the real run's statistics: band-limited (< ~2 Hz) velocity with
    pauses, plus 8-12 Hz tremor.

    Velocity per positioning joint is low-passed Gaussian noise gated by pauses (moves of
    ``TELEOP_MOVE_S``, pauses of ``TELEOP_PAUSE_S`` s, uniform, smoothed over 0.2 s), scaled so
    that its RMS is ``speed_rms`` (J1, J2 deg/s, J3 mm/s; default ``TELEOP_SPEED_RMS``, the real
    run's; the generator before the fit used a third of ``SPEED_HIGH``); the path is folded back into the
    recorded ranges; tremor is band-passed 8-12 Hz noise of ``tremor_deg`` RMS (J3: the same
    arc at 0.07 m depth). Tool joints wander slowly around their start.
    """
    n = _ticks(duration)
    rng = np.random.default_rng(seed)
    lowpass = signal.butter(4, 2.0, fs=RATE_HZ, output="sos")
    vel = signal.sosfiltfilt(lowpass, rng.standard_normal((n, 3)), axis=0)
    gate = np.ones(n)
    k = int(rng.uniform(*TELEOP_MOVE_S) * RATE_HZ)
    while k < n:
        length = int(rng.uniform(*TELEOP_PAUSE_S) * RATE_HZ)
        gate[k : k + length] = 0.0
        k += length + int(rng.uniform(*TELEOP_MOVE_S) * RATE_HZ)
    window = np.hanning(201)
    gate = np.convolve(gate, window / window.sum(), mode="same")
    vel *= gate[:, None]
    target = np.asarray(speed_rms, float) * _TELEOP_UNIT_SI
    vel *= target / np.maximum(np.sqrt(np.mean(vel**2, axis=0)), 1e-12)
    path = np.asarray(start, float)[:3] + np.cumsum(vel, axis=0) / RATE_HZ
    low, span = RECORDED_LOW, RECORDED_HIGH - RECORDED_LOW
    path = path + _tremor(n, rng, tremor_deg) * gate[:, None]
    q = np.tile(np.asarray(start, float), (n, 1))
    q[:, :3] = low + span - np.abs(np.mod(path - low, 2 * span) - span)  # fold into range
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


#: Largest set-point step per 1 ms tick that ``uiuc_teleop`` replays (rad, rad, m): 1 deg and
#: 1 mm per tick (1000 deg/s, 1 m/s). The real run moves at most 0.3 deg and 0.12 mm per tick
#: outside the stretch where the tool passes the RCM (tests/test_teleop.py); there the shaft's
#: direction is undefined and the IK jumps by up to 90 deg in a tick.
MAX_TICK_STEP = np.array([1.0 * _DEG, 1.0 * _DEG, 1e-3])


def teleop_usable(path: str | Path | None = None, tool: np.ndarray = HOME[3:]) -> tuple[np.ndarray, np.ndarray, int]:
    """The real run's gold-arm set points (n, 7) at 1 kHz (row k = tick k), a mask (n,) of the
    ticks that can be replayed, and how many ticks the software limits saturated.

    Each row's tip position goes through ``twin.kinematics.solve_positioning`` with the tool
    joints at ``tool`` (the recording has no tool angles); the solution is saturated at the
    software limits as the RAVEN software's ``apply_joint_limits`` does. A tick is unusable where
    the IK fails (the tool within ``RCM_CLEARANCE_M`` of the RCM, or no convergence) or the
    saturated set point steps by more than ``MAX_TICK_STEP`` from the tick before or to the
    tick after."""
    from twin.realdata import DATA_DIR, TELEOP_FILE

    src = Path(path) if path is not None else DATA_DIR / TELEOP_FILE
    sat, usable, saturated = _teleop_usable(str(src.resolve()), src.stat().st_mtime_ns, tuple(np.asarray(tool, float)))
    return sat.copy(), usable.copy(), saturated


@lru_cache(maxsize=4)
def _teleop_usable(path: str, mtime_ns: int, tool: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray, int]:
    """``teleop_usable`` for one version of one file (its modification time in the key)."""
    from twin.kinematics import IK_TOLERANCE_M, solve_positioning
    from twin.realdata import read_teleop

    rec = read_teleop(path)
    q, err = solve_positioning(rec.gold, np.array(tool))
    ok = err <= IK_TOLERANCE_M
    q = np.where(ok[:, None], q, np.asarray(HOME, float))
    sat = np.clip(q, LOWER, UPPER)
    saturated = int(np.sum(ok & np.any(sat != q, axis=1)))
    jump = np.any(np.abs(np.diff(sat[:, :3], axis=0)) > MAX_TICK_STEP, axis=1)
    usable = ok.copy()
    usable[1:] &= ~jump
    usable[:-1] &= ~jump
    return sat, usable, saturated


def _spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index spans where ``mask`` is True."""
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def uiuc_teleop(duration: float | None = None, offset: float = 0.0, path: str | Path | None = None,
                tool: np.ndarray = HOME[3:]) -> Commands:
    """Real surgeon motion: ``duration`` s (default: to the end) of the vendored teleoperated
    run (``teleop_range.csv``, gold arm) from ``offset`` s, as joint set points at 1 kHz.

    The run's rows are one per 1 ms tick (its bursty stamps are replaced by row k at k ms,
    ``twin.realdata.read_teleop``), so no resampling is needed; each tip position goes through
    the twin's inverse kinematics (``teleop_usable``; tool joints held at ``tool``). A span
    that includes unusable ticks (the tool passing the RCM, 47.9-50.6 s of the run) is refused
    with the file rows and the usable spans.
    """
    from twin.realdata import DATA_DIR, TELEOP_FILE

    src = Path(path) if path is not None else DATA_DIR / TELEOP_FILE
    q, usable, _ = teleop_usable(src, tool)
    n = len(q)
    if not np.isfinite(offset) or offset < 0 or offset * RATE_HZ >= n - 1:
        raise ValueError(f"{src}: offset {offset} s is outside the run (0 to {(n - 2) / RATE_HZ:.3f} s)")
    start = int(round(offset * RATE_HZ))
    stop = n if duration is None else start + _ticks(duration)
    if stop > n:
        raise ValueError(f"{src}: {offset} s + {duration} s runs past the end of the run ({n / RATE_HZ:.3f} s); "
                         f"at most {(n - start) / RATE_HZ:.3f} s from offset {offset} s")
    bad = ~usable[start:stop]
    if bad.any():
        first = start + int(np.argmax(bad))
        last = start + len(bad) - 1 - int(np.argmax(bad[::-1]))
        spans = ", ".join(f"{a / RATE_HZ:.3f}-{b / RATE_HZ:.3f} s" for a, b in _spans(usable) if b - a >= 2 * RATE_HZ)
        raise ValueError(
            f"{src}: rows {first + 2}-{last + 2} (t = {first / RATE_HZ:.3f}-{last / RATE_HZ:.3f} s) cannot be replayed: "
            f"the tool passes close to the RCM, where the shaft's direction is undefined (the IK fails or "
            f"steps by more than 1 deg / 1 mm per tick); usable spans of 2 s or more: {spans}")
    tag = "" if duration is None else f", duration={duration:g}"
    return Commands(q[start:stop], f"uiuc-teleop(offset={offset:g}{tag})")


def teleop_statistics(commands: Commands) -> dict:
    """Motion statistics of a command set's positioning joints (J1, J2 deg; J3 mm): speed of the
    motion below 5 Hz (4th-order Butterworth low-pass, zero phase; central differences) as
    percentiles and RMS, the fraction of ticks moving faster than 0.2 deg/s (J3 0.2 mm/s), and
    the 8-12 Hz tremor band's RMS (the ``_tremor`` band filter: 2nd-order Butterworth band-pass,
    zero phase) with J3 also as the arc at 0.07 m, in deg, as ``_tremor`` states it."""
    q = np.asarray(commands.jpos_d, float)[:, :3]
    scale = np.array([1 / _DEG, 1 / _DEG, 1e3])
    low = signal.butter(4, 5.0, fs=RATE_HZ, output="sos")
    band = signal.butter(2, [8.0, 12.0], btype="bandpass", fs=RATE_HZ, output="sos")
    speed = np.abs(np.gradient(signal.sosfiltfilt(low, q, axis=0), axis=0)) * RATE_HZ * scale
    tremor = signal.sosfiltfilt(band, q - q.mean(axis=0), axis=0).std(axis=0) * scale
    out: dict = {"source": commands.source, "duration_s": commands.duration, "joints": ["J1 deg", "J2 deg", "J3 mm"]}
    out["speed_p50"], out["speed_p90"], out["speed_p99"] = (np.percentile(speed, p, axis=0).tolist() for p in (50, 90, 99))
    out["speed_rms"] = np.sqrt(np.mean(speed**2, axis=0)).tolist()
    out["moving_fraction"] = np.mean(speed > 0.2, axis=0).tolist()
    out["tremor_rms"] = tremor.tolist()
    out["tremor_rms_j3_arc_deg_at_70mm"] = float(tremor[2] / 1e3 / 0.07 / _DEG)
    return out


def measured_teleop_statistics(path: str | Path | None = None) -> dict:
    """``teleop_statistics`` of every usable span of 2 s or more of the real run, pooled by
    duration weights, with the spans; the source of ``TREMOR_DEG``."""
    q, usable, saturated = teleop_usable(path)
    spans = [(a, b) for a, b in _spans(usable) if b - a >= 2 * RATE_HZ]
    parts = [teleop_statistics(Commands(q[a:b], f"uiuc-teleop[{a}:{b}]")) for a, b in spans]
    w = np.array([p["duration_s"] for p in parts])
    keys = ["speed_p50", "speed_p90", "speed_p99", "speed_rms", "moving_fraction", "tremor_rms"]
    pooled = {k: (np.average([p[k] for p in parts], axis=0, weights=w)).tolist() for k in keys}
    pooled["tremor_rms"] = np.sqrt(np.average(np.square([p["tremor_rms"] for p in parts]), axis=0, weights=w)).tolist()
    return {"file": "data/uiuc_raven2_sim/teleop_range.csv", "usable_spans_s": [[a / RATE_HZ, b / RATE_HZ] for a, b in spans],
            "saturated_ticks": saturated, "joints": ["J1 deg", "J2 deg", "J3 mm"], **pooled,
            "tremor_deg_j1_j2_mean": float(np.mean(pooled["tremor_rms"][:2])), "spans": parts}


def main(argv: list[str] | None = None) -> int:
    """``python -m twin.commands --teleop-stats FILE``: write the real run's and the synthetic
    teleop's (seeds 0-3, 60 s) statistics as JSON."""
    import argparse
    import json

    ap = argparse.ArgumentParser(prog="python -m twin.commands")
    ap.add_argument("--teleop-stats", required=True, metavar="FILE")
    args = ap.parse_args(argv)
    out = {"command": "python -m twin.commands --teleop-stats " + args.teleop_stats,
           "real": measured_teleop_statistics(),
           "synthetic_teleop": [teleop_statistics(teleop(60.0, seed)) for seed in range(4)],
           "TREMOR_DEG": TREMOR_DEG, "TELEOP_SPEED_RMS": TELEOP_SPEED_RMS.tolist(),
           "TELEOP_MOVE_S": TELEOP_MOVE_S, "TELEOP_PAUSE_S": TELEOP_PAUSE_S}
    Path(args.teleop_stats).write_text(json.dumps(out, indent=1) + "\n")
    real = out["real"]
    print(f"real run: tremor {real['tremor_rms']} (J1 deg, J2 deg, J3 mm), speed RMS {real['speed_rms']}, "
          f"moving {real['moving_fraction']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
