"""Master commands: desired joint positions jpos_d at the 1 kHz control rate.

Generators: ``hold`` (the arm holds still), ``sweep`` (all positioning joints back and forth
across the ranges and at the speeds of the public calibration recordings), ``teleop`` (surgeon motion fitted
to the real teleoperated run: sub-movements, pauses, tremor; ``teleop_fold``, the generator before it, kept for
comparison); replay of the ``jpos_d`` columns of a 252-column log; and ``uiuc_teleop``, real surgeon motion (the
vendored teleoperated run's gold tool positions through the software's inverse kinematics). The motion
statistics that compare them (``motion_statistics``, ``motion_report``; docs/motion.md):
``python -m experiments.cli.motion_stats --motion-stats FILE.json --figure FILE.png``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy import signal

from twin.kinematics import HOME, LOWER, MM_PER_M, UPPER
from twin.timebase import TICKS_PER_S
from twin.transmission import JOINTS, N_JOINTS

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
        return np.arange(self.n) / TICKS_PER_S

    @property
    def duration(self) -> float:
        """Length in s."""
        return self.n / TICKS_PER_S


def _ticks(duration: float) -> int:
    if not np.isfinite(duration) or duration <= 0:
        raise ValueError(f"duration must be a positive number of seconds, got {duration}")
    return max(2, int(round(duration * TICKS_PER_S)))


def hold(duration: float, pose: np.ndarray = HOME) -> Commands:
    """The arm holds ``pose`` for ``duration`` s."""
    return Commands(np.tile(np.asarray(pose, float), (_ticks(duration), 1)), "hold")


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _tremor(n: int, rng: np.random.Generator, tremor_deg: float) -> np.ndarray:
    """(n, 3) physiological tremor: band-passed 8-12 Hz noise of ``tremor_deg`` RMS on J1, J2 and
    the same arc at 0.07 m depth on J3 (m)."""
    band = signal.butter(2, [8.0, 12.0], btype="bandpass", fs=TICKS_PER_S, output="sos")
    tremor = signal.sosfiltfilt(band, rng.standard_normal((n, 3)), axis=0)
    tremor *= (tremor_deg * _DEG) / np.maximum(tremor.std(axis=0), 1e-12)
    tremor[:, 2] *= 0.07
    return tremor


#: deg RMS, the default 8-12 Hz tremor of the operator's hand on generated commands: measured on
#: the real teleoperated run (data/uiuc_raven2_sim/teleop_range.csv, gold arm, its usable spans,
#: joint space after twin.kinematics.positioning_ik): the 8-12 Hz band-passed RMS of J1 and J2,
#: averaged, rounded to 0.001 deg (``teleop_statistics``; results/teleop_stats.json,
#: ``python -m experiments.cli.motion_stats --teleop-stats results/teleop_stats.json``). It replaces 0.01 deg, a choice.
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
        length = int(np.ceil(rng.uniform(*SWEEP_MOVE_S) * TICKS_PER_S))
        # minimum jerk peaks at 1.875 x the mean speed: distance = peak speed x duration / 1.875
        distance = rng.uniform(SPEED_LOW, SPEED_HIGH) * (length / TICKS_PER_S) / 1.875
        target = cur + direction * distance
        beyond = ((target > RECORDED_HIGH) & (direction > 0)) | ((target < RECORDED_LOW) & (direction < 0))
        direction = np.where(beyond, -direction, direction)
        target = np.where(beyond, cur + direction * distance, target)
        seg = _min_jerk(np.linspace(0, 1, length))[:, None]
        end = min(n, k + length)
        q[k:end, :3] = cur + seg[: end - k] * (target - cur)
        k, cur = end, target
        pause = int(rng.uniform(0.2, 1.0) * TICKS_PER_S)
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


def teleop_fold(duration: float, seed: int = 0, start: np.ndarray = HOME, tremor_deg: float = TREMOR_DEG,
                speed_rms: np.ndarray = TELEOP_SPEED_RMS) -> Commands:
    """The synthetic teleop before ``teleop`` (kept for comparison as ``teleop-fold``):
    band-limited (< ~2 Hz) velocity with pauses, plus 8-12 Hz tremor, folded into the recorded ranges.

    Its fold is a reflection of the path with a kink at the range edges (command accelerations up
    to 1.9e5 deg/s^2, against the real run's 7.5e3); see docs/motion.md.

    Velocity per positioning joint is low-passed Gaussian noise gated by pauses (moves of
    ``TELEOP_MOVE_S``, pauses of ``TELEOP_PAUSE_S`` s, uniform, smoothed over 0.2 s), scaled so
    that its RMS is ``speed_rms`` (J1, J2 deg/s, J3 mm/s; default ``TELEOP_SPEED_RMS``, the real
    run's; the generator before the fit used a third of ``SPEED_HIGH``); the path is folded back into the
    recorded ranges; tremor is band-passed 8-12 Hz noise of ``tremor_deg`` RMS (J3: the same
    arc at 0.07 m depth). Tool joints wander slowly around their start.
    """
    n = _ticks(duration)
    rng = np.random.default_rng(seed)
    lowpass = signal.butter(4, 2.0, fs=TICKS_PER_S, output="sos")
    vel = signal.sosfiltfilt(lowpass, rng.standard_normal((n, 3)), axis=0)
    gate = np.ones(n)
    k = int(rng.uniform(*TELEOP_MOVE_S) * TICKS_PER_S)
    while k < n:
        length = int(rng.uniform(*TELEOP_PAUSE_S) * TICKS_PER_S)
        gate[k : k + length] = 0.0
        k += length + int(rng.uniform(*TELEOP_MOVE_S) * TICKS_PER_S)
    window = np.hanning(201)
    gate = np.convolve(gate, window / window.sum(), mode="same")
    vel *= gate[:, None]
    target = np.asarray(speed_rms, float) * _TELEOP_UNIT_SI
    vel *= target / np.maximum(np.sqrt(np.mean(vel**2, axis=0)), 1e-12)
    path = np.asarray(start, float)[:3] + np.cumsum(vel, axis=0) / TICKS_PER_S
    low, span = RECORDED_LOW, RECORDED_HIGH - RECORDED_LOW
    path = path + _tremor(n, rng, tremor_deg) * gate[:, None]
    q = np.tile(np.asarray(start, float), (n, 1))
    q[:, :3] = low + span - np.abs(np.mod(path - low, 2 * span) - span)  # fold into range
    slow = signal.sosfiltfilt(lowpass, rng.standard_normal((n, N_JOINTS - 3)), axis=0)
    q[:, 3:] += 5 * _DEG * slow / np.maximum(slow.std(axis=0), 1e-12)
    return Commands(np.clip(q, LOWER, UPPER), f"teleop-fold(seed={seed})")


#: How far inside the software limits ``TeleopMotion``'s box stays, rad, rad, m (a choice: room for
#: the tremor and the servo's tracking error, 2 deg and 5 mm).
BOX_MARGIN = np.array([2 * _DEG, 2 * _DEG, 5e-3])


@dataclass(frozen=True)
class TeleopMotion:
    """Parameters of ``teleop``, the surgeon-motion generator (fitted on the fit half of the real
    run, ``fit_teleop_motion``; docs/motion.md). Durations s, tip distances mm, joints rad / m.

    Motion comes in episodes (log-normal duration: median ``episode_s``, log-SD ``episode_sigma``)
    separated by still pauses (log-normal: ``pause_s``, ``pause_sigma``). An episode is a chain of
    overlapping minimum-jerk sub-movements (durations log-uniform in ``sub_s``); each starts when the one
    before has run ``overlap`` of its duration, and moves the tip a log-normal distance (median
    ``step_mm``, log-SD ``step_sigma``; with probability ``quick_p`` a quick correction instead:
    durations log-uniform in ``quick_s``, median distance ``quick_mm``) in a random direction, mapped to the joints through the
    positioning Jacobian at the sub-movement's start target; a target outside the box
    ``box_low``-``box_high`` is drawn again. The operator's 8-12 Hz tremor (``tremor_deg`` RMS on
    J1, J2; J3 the same arc at 0.07 m) is added while the hand moves.
    """

    episode_s: float = 2.93
    episode_sigma: float = 0.8
    pause_s: float = 3.59
    pause_sigma: float = 0.8
    sub_s: tuple[float, float] = (0.595, 2.04)
    overlap: float = 0.361
    step_mm: float = 62.9
    step_sigma: float = 0.288
    tremor_deg: float = 0.0139
    quick_p: float = 0.407
    quick_s: tuple[float, float] = (0.12, 0.35)
    quick_mm: float = 25.2
    #: the fit half's 1st-99th percentile of J1, J2 (rad) and J3 (m) through the IK, moved at least
    #: ``BOX_MARGIN`` inside the software limits (where the fit half sits on a limit: J1 0, J2 45 deg)
    box_low: tuple[float, float, float] = (2 * _DEG, 47 * _DEG, 0.304)
    box_high: tuple[float, float, float] = (60.3 * _DEG, 116.4 * _DEG, 0.441)


#: The default ``teleop`` parameters: ``fit_teleop_motion`` on the real run's fit half (interleaved
#: split), 12 seeds, 160 Nelder-Mead evaluations from a hand start, misfit 1.07 (the sum over the
#: 18 statistics of the squared log ratio), rounded to 3 figures; the log-SDs of the episode and
#: pause lengths (0.8) and the quick corrections' durations are choices, not fitted (docs/motion.md).
TELEOP_MOTION = TeleopMotion()


#: Noise drawn before and after a generated span and dropped, s: zero-phase filtering of white
#: noise starts from the first sample (its edge transient can reach 15 times the filtered noise's SD).
_NOISE_BURN_S = 2.0


def _filtered_noise(rng: np.random.Generator, n: int, cols: int, sos: np.ndarray) -> np.ndarray:
    """(n, cols) zero-phase filtered white noise of unit SD per column, without edge transients
    (``_NOISE_BURN_S`` of noise on each side is filtered and dropped)."""
    burn = int(_NOISE_BURN_S * TICKS_PER_S)
    x = signal.sosfiltfilt(sos, rng.standard_normal((n + 2 * burn, cols)), axis=0)[burn : burn + n]
    return x / np.maximum(x.std(axis=0), 1e-12)


#: SD of the tool joints' sub-movement targets around their start, rad (a choice, as the 5 deg
#: wander of ``teleop_fold``: the real run records no tool angles); targets beyond 3 SD are clipped.
TOOL_WANDER = 5 * _DEG


def _submovement_path(n: int, start: np.ndarray, rng: np.random.Generator, m: TeleopMotion) -> tuple[np.ndarray, np.ndarray]:
    """(n, 7) joint path from ``start`` and the (n,) moving gate (1 inside an episode)."""
    from twin.kinematics import tip_jacobian

    low, high = np.asarray(m.box_low, float), np.asarray(m.box_high, float)
    start = np.asarray(start, float)
    q = np.zeros((n, N_JOINTS))
    steps = np.zeros((n + 1, N_JOINTS))
    gate = np.zeros(n)
    target = start.copy()
    pose = start.copy()
    k = 0
    while k < n:
        episode_end = k + int(m.episode_s * np.exp(m.episode_sigma * rng.standard_normal()) * TICKS_PER_S)
        seg_start, prev_end = k, k
        while seg_start < min(episode_end, n):
            quick = rng.uniform() < m.quick_p
            length = int(np.exp(rng.uniform(*np.log(m.quick_s if quick else m.sub_s))) * TICKS_PER_S)
            step_mm = m.quick_mm if quick else m.step_mm
            end = max(seg_start + length, prev_end + 1)
            pose[:3] = target[:3]
            jac = tip_jacobian(pose)[:, :3] * MM_PER_M  # mm per joint unit
            for _ in range(20):
                direction = rng.standard_normal(3)
                dp = direction / np.linalg.norm(direction) * step_mm * np.exp(m.step_sigma * rng.standard_normal())
                new = target[:3] + np.linalg.solve(jac, dp)
                if np.all(new >= low) and np.all(new <= high):
                    break
            else:
                new = np.clip(new, low, high)
            tool = start[3:] + TOOL_WANDER * np.clip(rng.standard_normal(N_JOINTS - 3), -3, 3)
            new = np.concatenate([new, tool])
            delta = new - target
            a, b = seg_start, min(end, n)
            if a < n:
                s = (np.arange(a, b) - seg_start + 1) / (end - seg_start)
                q[a:b] += delta * _min_jerk(s)[:, None]
                steps[b] += delta
                gate[a:b] = 1.0
            target, prev_end = new, end
            seg_start = seg_start + max(1, int(m.overlap * (end - seg_start)))
        k = prev_end + int(m.pause_s * np.exp(m.pause_sigma * rng.standard_normal()) * TICKS_PER_S)
    q += start + np.cumsum(steps[:n], axis=0)
    return q, gate


def teleop(duration: float, seed: int = 0, start: np.ndarray = HOME, tremor_deg: float | None = None,
           motion: TeleopMotion = TELEOP_MOTION) -> Commands:
    """Surgeon-like motion fitted to the real teleoperated run (``TeleopMotion``): episodes of
    overlapping minimum-jerk sub-movements of the tip, still pauses between them, 8-12 Hz tremor
    while moving.

    Every sub-movement ends on a target inside ``motion.box_low``-``motion.box_high`` (joint space,
    inside the software limits), and the sub-movements' starts and ends are ordered, so the path is
    a convex combination of the start and the targets: it stays in the box without folding, and is
    smooth everywhere (no kink at the range edges). ``tremor_deg`` (deg RMS) overrides the fitted
    tremor. The tool joints move with the same sub-movements, to targets drawn around their start
    (``TOOL_WANDER``), and hold still in the pauses. Deterministic in ``seed``.
    """
    n = _ticks(duration)
    rng = np.random.default_rng(seed)
    path, gate = _submovement_path(n, np.asarray(start, float), rng, motion)
    amp = motion.tremor_deg if tremor_deg is None else tremor_deg
    q = path
    if amp > 0:
        band = signal.butter(2, [8.0, 12.0], btype="bandpass", fs=TICKS_PER_S, output="sos")
        tremor = _filtered_noise(rng, n, 3, band) * (amp * _DEG)
        tremor[:, 2] *= 0.07
        window = np.hanning(201)
        q[:, :3] += tremor * np.convolve(gate, window / window.sum(), mode="same")[:, None]
    return Commands(np.clip(q, LOWER, UPPER), f"teleop(seed={seed})")


def from_time_series(time: np.ndarray, jpos_d: np.ndarray, source: str) -> Commands:
    """Commands from desired joints sampled at arbitrary increasing times (s), linearly
    interpolated onto the 1 kHz grid starting at the first sample."""
    time = np.asarray(time, float)
    if np.any(np.diff(time) <= 0):
        row = int(np.argmax(np.diff(time) <= 0)) + 1
        raise ValueError(f"{source}: time does not increase at sample {row + 1}")
    grid = time[0] + np.arange(int(np.floor((time[-1] - time[0]) * TICKS_PER_S)) + 1) / TICKS_PER_S
    q = np.column_stack([np.interp(grid, time, jpos_d[:, j]) for j in range(N_JOINTS)])
    return Commands(q, source)


def from_log(path: str | Path, duration: float | None = None) -> Commands:
    """Replay the ``jpos_d`` columns of a 252-column log (its own timestamps, rebased to 0),
    resampled to 1 kHz; at most ``duration`` s of it. The whole log is read and checked as
    ``raven2-twin inspect`` reads it (every column finite, plausible units), not only jpos_d."""
    from twin.dataset import read_log_cached

    tel = read_log_cached(path)
    cmd = from_time_series(tel.time - tel.time[0], tel.jpos_d, f"log {path}")
    if duration is None:
        return cmd
    return Commands(cmd.jpos_d[: max(2, int(round(duration * TICKS_PER_S)))], cmd.source)


#: Largest set-point step per 1 ms tick that ``uiuc_teleop`` replays (rad, rad, m): 1 deg and
#: 1 mm per tick (1000 deg/s, 1 m/s). The real run moves at most 0.3 deg and 0.12 mm per tick
#: outside the stretch where the tool passes the RCM (tests/test_teleop.py); there the shaft's
#: direction is undefined and the IK jumps by up to 90 deg in a tick.
MAX_TICK_STEP = np.array([1.0 * _DEG, 1.0 * _DEG, 1e-3])


def teleop_usable(path: str | Path | None = None, tool: np.ndarray = HOME[3:]) -> tuple[np.ndarray, np.ndarray, int]:
    """The real run's gold-arm set points (n, 7) at 1 kHz (row k = tick k), a mask (n,) of the
    ticks that can be replayed, and how many ticks the software limits saturated.

    Each row's tip position goes through ``twin.kinematics.software_ik`` with the tool joints at
    ``tool`` (the recording has no tool angles), as the RAVEN software's ``r2_inv_kin`` does: of
    the positioning branches, the one nearest the joints of the tick before (tick 0: the
    branch inside the limits), saturated at the software limits (``apply_joint_limits``), the
    set point held where the IK fails. A tick is unusable where the IK fails (the tool within
    ``RCM_CLEARANCE_M`` of the RCM, no convergence, or no branch near enough) or the set point
    steps by more than ``MAX_TICK_STEP`` from the tick before or to the tick after."""
    from twin.realdata import DATA_DIR, TELEOP_FILE

    src = Path(path) if path is not None else DATA_DIR / TELEOP_FILE
    sat, usable, saturated = _teleop_usable(str(src.resolve()), src.stat().st_mtime_ns, tuple(np.asarray(tool, float)))
    return sat.copy(), usable.copy(), saturated


@lru_cache(maxsize=4)
def _teleop_usable(path: str, mtime_ns: int, tool: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray, int]:
    """``teleop_usable`` for one version of one file (its modification time in the key)."""
    from twin.kinematics import IK_TOLERANCE_M, software_ik, solve_positioning
    from twin.realdata import read_teleop

    rec = read_teleop(path)
    first, err = solve_positioning(rec.gold[:1], np.array(tool))
    start = first[0] if err[0] <= IK_TOLERANCE_M else np.asarray(HOME, float)
    sat, held, clamped = software_ik(rec.gold, start, np.array(tool))
    saturated = int(clamped.sum())
    jump = np.any(np.abs(np.diff(sat[:, :3], axis=0)) > MAX_TICK_STEP, axis=1)
    usable = ~held
    usable[1:] &= ~jump
    usable[:-1] &= ~jump
    return sat, usable, saturated


def _spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index spans where ``mask`` is True."""
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def usable_spans(usable: np.ndarray, min_s: float = 2.0) -> list[tuple[int, int]]:
    """[start, end) tick spans of ``min_s`` s or more where ``usable`` (``teleop_usable``'s mask) is True."""
    return [(a, b) for a, b in _spans(usable) if b - a >= min_s * TICKS_PER_S]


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
    if not np.isfinite(offset) or offset < 0 or offset * TICKS_PER_S >= n - 1:
        raise ValueError(f"{src}: offset {offset} s is outside the run (0 to {(n - 2) / TICKS_PER_S:.3f} s)")
    start = int(round(offset * TICKS_PER_S))
    stop = n if duration is None else start + _ticks(duration)
    if stop > n:
        raise ValueError(f"{src}: {offset} s + {duration} s runs past the end of the run ({n / TICKS_PER_S:.3f} s); "
                         f"at most {(n - start) / TICKS_PER_S:.3f} s from offset {offset} s")
    bad = ~usable[start:stop]
    if bad.any():
        first = start + int(np.argmax(bad))
        last = start + len(bad) - 1 - int(np.argmax(bad[::-1]))
        spans = ", ".join(f"{a / TICKS_PER_S:.3f}-{b / TICKS_PER_S:.3f} s" for a, b in _spans(usable) if b - a >= 2 * TICKS_PER_S)
        raise ValueError(
            f"{src}: rows {first + 2}-{last + 2} (t = {first / TICKS_PER_S:.3f}-{last / TICKS_PER_S:.3f} s) cannot be replayed: "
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
    scale = np.array([1 / _DEG, 1 / _DEG, MM_PER_M])
    low = signal.butter(4, 5.0, fs=TICKS_PER_S, output="sos")
    band = signal.butter(2, [8.0, 12.0], btype="bandpass", fs=TICKS_PER_S, output="sos")
    speed = np.abs(np.gradient(signal.sosfiltfilt(low, q, axis=0), axis=0)) * TICKS_PER_S * scale
    tremor = signal.sosfiltfilt(band, q - q.mean(axis=0), axis=0).std(axis=0) * scale
    out: dict = {"source": commands.source, "duration_s": commands.duration, "joints": ["J1 deg", "J2 deg", "J3 mm"]}
    out["speed_p50"], out["speed_p90"], out["speed_p99"] = (np.percentile(speed, p, axis=0).tolist() for p in (50, 90, 99))
    out["speed_rms"] = np.sqrt(np.mean(speed**2, axis=0)).tolist()
    out["moving_fraction"] = np.mean(speed > 0.2, axis=0).tolist()
    out["tremor_rms"] = tremor.tolist()
    out["tremor_rms_j3_arc_deg_at_70mm"] = float(tremor[2] / MM_PER_M / 0.07 / _DEG)
    return out


def measured_teleop_statistics(path: str | Path | None = None) -> dict:
    """``teleop_statistics`` of every usable span of 2 s or more of the real run, pooled by
    duration weights, with the spans; the source of ``TREMOR_DEG``."""
    q, usable, saturated = teleop_usable(path)
    spans = usable_spans(usable)
    parts = [teleop_statistics(Commands(q[a:b], f"uiuc-teleop[{a}:{b}]")) for a, b in spans]
    w = np.array([p["duration_s"] for p in parts])
    keys = ["speed_p50", "speed_p90", "speed_p99", "speed_rms", "moving_fraction", "tremor_rms"]
    pooled = {k: (np.average([p[k] for p in parts], axis=0, weights=w)).tolist() for k in keys}
    pooled["tremor_rms"] = np.sqrt(np.average(np.square([p["tremor_rms"] for p in parts]), axis=0, weights=w)).tolist()
    return {"file": "data/uiuc_raven2_sim/teleop_range.csv",
            "usable_spans_s": [[a / TICKS_PER_S, b / TICKS_PER_S] for a, b in spans],
            "saturated_ticks": saturated, "joints": ["J1 deg", "J2 deg", "J3 mm"], **pooled,
            "tremor_deg_j1_j2_mean": float(np.mean(pooled["tremor_rms"][:2])), "spans": parts}


#: Corner of the light smoothing before derivatives in ``tip_derivatives``, Hz (4th-order
#: Butterworth, zero phase): above the 8-12 Hz band the statistics measure, below the 1 um
#: quantisation of the recorded tool position (which alone gives jerks of order 1e5 mm/s^3 at 1 kHz).
MOTION_SMOOTH_HZ = 20.0
#: Tip speed below which the hand counts as nearly still, mm/s (the real run's still fraction is
#: 0.52-0.55 for any threshold of 1-10 mm/s: its pauses are truly still).
MOTION_STILL_MM_S = 2.0
#: Dropped at each end of every piece before statistics, s (the zero-phase filter's edges).
MOTION_TRIM_S = 0.1
#: Velocity power bands, Hz.
MOTION_BANDS_HZ = ((0.0, 1.0), (1.0, 3.0), (3.0, 8.0), (8.0, 12.0))
#: Welch segment for the velocity spectrum, samples (4.1 s at 1 kHz, 0.24 Hz resolution; Hann, 50 % overlap).
MOTION_WELCH = 4096


def tip_derivatives(tip: np.ndarray, rate_hz: float = TICKS_PER_S) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The one derivative rule of the motion statistics, for real and generated paths alike.

    ``tip`` (n, 3) m is a tip path on a uniform grid of ``rate_hz`` (the real run's rows are on
    its reconstructed 1 ms tick grid, ``twin.realdata.read_teleop``: its bursty stamps, about 40
    rows 0.02-0.05 ms apart then a 39 ms gap, are replaced by row k at k ms; the generated
    commands are on the 1 kHz control grid). It is smoothed by a zero-phase 4th-order
    Butterworth low-pass at ``MOTION_SMOOTH_HZ`` (20 Hz), then differentiated three times by
    central differences (``np.gradient``). Returns the smoothed path (m) and its velocity,
    acceleration and jerk in mm/s, mm/s^2, mm/s^3, each (n, 3)."""
    p = np.asarray(tip, float)
    sos = signal.butter(4, MOTION_SMOOTH_HZ, fs=rate_hz, output="sos")
    smooth = signal.sosfiltfilt(sos, p, axis=0)
    vel = np.gradient(smooth, axis=0) * rate_hz * MM_PER_M
    acc = np.gradient(vel, axis=0) * rate_hz
    jerk = np.gradient(acc, axis=0) * rate_hz
    return smooth, vel, acc, jerk


def motion_statistics(pieces: list[np.ndarray], rate_hz: float = TICKS_PER_S) -> dict:
    """Surgeon-motion statistics of one sample set: tip paths ``pieces`` (each (n, 3) m, uniform
    grid, at least 1 s), pooled.

    Through ``tip_derivatives`` on each piece, ``MOTION_TRIM_S`` dropped at each end:
    ``still_fraction`` (tip speed below ``MOTION_STILL_MM_S``), speed (mm/s), acceleration
    (mm/s^2) and jerk (mm/s^3) magnitudes while moving as p50 / p95 / p99 (``speed_p50`` is the
    median speed while moving), the share of velocity power in ``MOTION_BANDS_HZ`` (Welch,
    ``MOTION_WELCH`` samples, x + y + z, of all power; the pieces' power spectra added in
    proportion to their lengths, so a still piece adds next to nothing), and the
    workspace covered: the SD of the tip position along x, y, z of frame 0 and its radius of
    gyration (RMS distance from the mean), mm, of the pooled positions."""
    trim = int(MOTION_TRIM_S * rate_hz)
    speed, acc, jerk, pos, shares, totals = [], [], [], [], [], []
    for tip in pieces:
        tip = np.asarray(tip, float)
        if len(tip) < max(2 * trim + 2, int(rate_hz)):
            raise ValueError(f"motion statistics: a piece of {len(tip)} samples; at least {int(rate_hz)} (1 s) needed")
        _, v, a, j = tip_derivatives(tip, rate_hz)
        keep = slice(trim, len(tip) - trim)
        speed.append(np.linalg.norm(v[keep], axis=1))
        acc.append(np.linalg.norm(a[keep], axis=1))
        jerk.append(np.linalg.norm(j[keep], axis=1))
        pos.append(tip[keep] * MM_PER_M)
        f, pw = signal.welch(v[keep], fs=rate_hz, nperseg=min(MOTION_WELCH, len(v[keep])), axis=0, detrend="constant")
        pw = pw.sum(axis=1) * len(v[keep])  # power density x length: pieces add as their energy
        shares.append([float(pw[(f >= lo) & (f < hi)].sum()) for lo, hi in MOTION_BANDS_HZ])
        totals.append(float(pw.sum()))
    sp, ac, jk, xyz = (np.concatenate(x) for x in (speed, acc, jerk, pos))
    moving = sp >= MOTION_STILL_MM_S
    out: dict = {"seconds": float(len(sp) / rate_hz), "still_fraction": float(1 - moving.mean())}
    for name, x in (("speed", sp), ("acc", ac), ("jerk", jk)):
        for pct in (50, 95, 99):
            out[f"{name}_p{pct}"] = float(np.percentile(x[moving], pct)) if moving.any() else None
    share = np.sum(shares, axis=0) / max(sum(totals), 1e-300)
    for (lo, hi), v in zip(MOTION_BANDS_HZ, share):
        out[f"power_{lo:g}_{hi:g}hz"] = float(v)
    for axis, sd in zip("xyz", xyz.std(axis=0)):
        out[f"tip_sd_{axis}_mm"] = float(sd)
    out["tip_gyration_mm"] = float(np.sqrt(np.mean(np.sum((xyz - xyz.mean(axis=0)) ** 2, axis=1))))
    return out


#: Units of the ``motion_statistics`` keys.
MOTION_UNITS = {"seconds": "s", "still_fraction": "1", "speed": "mm/s (while moving)", "acc": "mm/s^2 (while moving)",
                "jerk": "mm/s^3 (while moving)", "power": "share of all velocity power", "tip_sd": "mm", "tip_gyration": "mm"}
#: Blocks of the interleaved split of the real run (``real_motion_halves``).
MOTION_BLOCKS = 10


def real_motion_halves(split: str = "interleaved", path: str | Path | None = None) -> dict[str, list[tuple[int, int]]]:
    """Tick spans [start, end) of the real run's two halves, inside its usable spans (pieces of 1 s or more).

    ``interleaved`` (the fit / check split of ``teleop``): the run cut into ``MOTION_BLOCKS`` equal
    blocks of 6.09 s, the fit half the 1st, 3rd, 5th, 7th and 9th, the check half the others;
    the run is not stationary on 30 s scales (its first half moves 62 % of the time, its second
    33 %, with a 24 s pause), so each half holds moves and the long pause. ``contiguous``: the
    first and the second 30.47 s."""
    q, usable, _ = teleop_usable(path)
    n = len(q)
    spans = usable_spans(usable)
    if split == "interleaved":
        edges = np.linspace(0, n, MOTION_BLOCKS + 1).round().astype(int)
        blocks = {"fit": [(edges[i], edges[i + 1]) for i in range(0, MOTION_BLOCKS, 2)],
                  "check": [(edges[i], edges[i + 1]) for i in range(1, MOTION_BLOCKS, 2)]}
    elif split == "contiguous":
        blocks = {"fit": [(0, n // 2)], "check": [(n // 2, n)]}
    else:
        raise ValueError(f"split {split!r}: expected interleaved or contiguous")
    out: dict[str, list[tuple[int, int]]] = {}
    for name, parts in blocks.items():
        out[name] = [(max(a, s0), min(b, s1)) for a, b in parts for s0, s1 in spans if min(b, s1) - max(a, s0) >= TICKS_PER_S]
    return out


def real_motion_statistics(split: str = "interleaved", path: str | Path | None = None) -> dict[str, dict]:
    """``motion_statistics`` of the real run's halves (``real_motion_halves``), the tip path of its
    commands (``uiuc_teleop``'s set points through forward kinematics, where the software limits
    clamp them, the clamped path)."""
    from twin.kinematics import tip_position

    q, _, _ = teleop_usable(path)
    tip = tip_position(q)
    return {name: {**motion_statistics([tip[a:b] for a, b in spans]),
                   "spans_s": [[a / TICKS_PER_S, b / TICKS_PER_S] for a, b in spans]}
            for name, spans in real_motion_halves(split, path).items()}


def _positioning_only(q: np.ndarray) -> np.ndarray:
    """Joint set points with the tool joints at HOME's, as ``uiuc_teleop`` holds them (the real run
    records no tool angles): the motion statistics compare the positioning motion alone."""
    q = np.array(q, float)
    q[:, 3:] = HOME[3:]
    return q


def generated_motion_statistics(make=None, seeds: range = range(12), duration: float = 30.47) -> dict:
    """``motion_statistics`` of generated commands (``make(duration, seed)``, default ``teleop``),
    one sample set per seed of ``duration`` s (default: the length of a half of the real run), and
    their median over the seeds; the tip path of the positioning joints, the tool joints held at
    HOME's as in the real run's replay."""
    from twin.kinematics import tip_position

    make = teleop if make is None else make
    per_seed = [motion_statistics([tip_position(_positioning_only(make(duration, seed).jpos_d))]) for seed in seeds]
    keys = [k for k in per_seed[0] if per_seed[0][k] is not None]
    return {"median": {k: float(np.median([p[k] for p in per_seed if p[k] is not None])) for k in keys},
            "seeds": list(seeds), "duration_s": duration, "per_seed": per_seed}


#: The statistics ``fit_teleop_motion`` matches (all of ``motion_statistics`` but the length).
MOTION_KEYS = ("still_fraction", "speed_p50", "speed_p95", "speed_p99", "acc_p50", "acc_p95", "acc_p99", "jerk_p50",
               "jerk_p95", "jerk_p99", "power_0_1hz", "power_1_3hz", "power_3_8hz", "power_8_12hz", "tip_sd_x_mm",
               "tip_sd_y_mm", "tip_sd_z_mm", "tip_gyration_mm")
#: ``TeleopMotion`` fields ``fit_teleop_motion`` fits (the box is set from the fit half's joint range).
FIT_FIELDS = ("episode_s", "pause_s", "sub_lo", "sub_hi", "overlap", "step_mm", "step_sigma", "tremor_deg", "quick_p",
              "quick_mm")


def _motion_from_vector(x: np.ndarray, base: TeleopMotion) -> TeleopMotion:
    from dataclasses import replace

    e, p, lo, hi, ov, st, sg, tr, qp, qm = (float(v) for v in x)
    lo, hi = np.exp(lo), np.exp(hi)
    return replace(base, episode_s=float(np.exp(e)), pause_s=float(np.exp(p)), sub_s=(min(lo, hi), max(lo, hi) + 1e-3),
                   overlap=float(np.clip(ov, 0.1, 1.0)), step_mm=float(np.exp(st)), step_sigma=float(abs(sg)),
                   tremor_deg=float(np.exp(tr)), quick_p=float(np.clip(qp, 0.0, 1.0)), quick_mm=float(np.exp(qm)))


def motion_misfit(gen: dict, real: dict, keys: tuple[str, ...] = MOTION_KEYS) -> float:
    """Sum over ``keys`` of the squared log ratio of generated to real statistics."""
    return float(sum(np.log(max(gen[k], 1e-12) / max(real[k], 1e-12)) ** 2 for k in keys))


def fit_teleop_motion(real_fit: dict, base: TeleopMotion = TELEOP_MOTION, seeds: range = range(12),
                      max_evals: int = 150) -> tuple[TeleopMotion, float]:
    """``TeleopMotion`` whose ``generated_motion_statistics`` (seeds ``seeds``, the fit half's
    length) best match ``real_fit`` (the real run's fit half): Nelder-Mead on ``motion_misfit``
    over ``FIT_FIELDS`` (log scales), from ``base``, at most ``max_evals`` evaluations. Returns
    the parameters and their misfit."""
    from scipy.optimize import minimize

    duration = real_fit["seconds"] + 2 * MOTION_TRIM_S
    x0 = np.array([np.log(base.episode_s), np.log(base.pause_s), np.log(base.sub_s[0]), np.log(base.sub_s[1]),
                   base.overlap, np.log(base.step_mm), base.step_sigma, np.log(base.tremor_deg), base.quick_p,
                   np.log(base.quick_mm)])

    def cost(x: np.ndarray) -> float:
        gen = generated_motion_statistics(lambda d, s: teleop(d, s, motion=_motion_from_vector(x, base)), seeds, duration)
        return motion_misfit(gen["median"], real_fit)

    res = minimize(cost, x0, method="Nelder-Mead", options={"maxfev": max_evals, "xatol": 1e-3, "fatol": 1e-3})
    return _motion_from_vector(res.x, base), float(res.fun)


def peak_command_acceleration(commands: Commands, smoothed: bool = True) -> float:
    """Largest |acceleration| of the J1 and J2 set points, deg/s^2: with ``smoothed``, through the
    motion statistics' derivative rule (``tip_derivatives``' 20 Hz zero-phase low-pass, central
    differences), ``MOTION_TRIM_S`` dropped at each end; else the raw second difference over 1 ms
    ticks (where the software limits saturate a set point, one tick stops it)."""
    q = np.asarray(commands.jpos_d, float)[:, :2] / _DEG
    if len(q) < 3:
        return 0.0
    if not smoothed:
        return float(np.abs(np.diff(q, 2, axis=0)).max() * TICKS_PER_S**2)
    sos = signal.butter(4, MOTION_SMOOTH_HZ, fs=TICKS_PER_S, output="sos")
    acc = np.gradient(np.gradient(signal.sosfiltfilt(sos, q, axis=0), axis=0), axis=0) * TICKS_PER_S**2
    trim = int(MOTION_TRIM_S * TICKS_PER_S)
    return float(np.abs(acc[trim : len(acc) - trim]).max())


def _velocity_psd(pieces: list[np.ndarray], rate_hz: float = TICKS_PER_S) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies (Hz) and the velocity power density (x + y + z, (mm/s)^2/Hz) of tip paths, the
    pieces' spectra added in proportion to their lengths (as ``motion_statistics``)."""
    trim = int(MOTION_TRIM_S * rate_hz)
    total, length, f = None, 0, None
    for tip in pieces:
        _, v, _, _ = tip_derivatives(tip, rate_hz)
        v = v[trim : len(v) - trim]
        f, pw = signal.welch(v, fs=rate_hz, nperseg=MOTION_WELCH, axis=0, detrend="constant")
        total = pw.sum(axis=1) * len(v) if total is None else total + pw.sum(axis=1) * len(v)
        length += len(v)
    return f, total / length


def motion_report(seeds: range = range(12)) -> dict:
    """The motion comparison: the real run's halves (interleaved, the fit / check split, and
    contiguous, to show the run's drift), ``teleop`` and ``teleop_fold`` (``seeds``, each the
    length of a half), the table of ratios, and the peak J1 / J2 command accelerations (60 s per
    seed; smoothed and raw, ``peak_command_acceleration``)."""
    from twin.kinematics import tip_position

    real = real_motion_statistics("interleaved")
    contiguous = real_motion_statistics("contiguous")
    duration = real["fit"]["seconds"] + 2 * MOTION_TRIM_S
    gen = generated_motion_statistics(teleop, seeds, duration)
    fold = generated_motion_statistics(teleop_fold, seeds, duration)
    rows = []
    for k in MOTION_KEYS:
        g, fit, chk = gen["median"][k], real["fit"][k], real["check"][k]
        rows.append({"statistic": k, "real_fit": fit, "real_check": chk, "teleop": g, "teleop_fold": fold["median"][k],
                     "ratio_fit": g / fit, "ratio_check": g / chk, "within_25pct_of_check": bool(abs(g / chk - 1) <= 0.25),
                     "within_25pct_of_fit": bool(abs(g / fit - 1) <= 0.25),
                     "real_halves_within_25pct": bool(abs(chk / fit - 1) <= 0.25)})
    q, usable, _ = teleop_usable()
    spans = usable_spans(usable)
    peak = {}
    for smoothed in (True, False):
        peak["smoothed" if smoothed else "raw_1ms"] = {
            "uiuc_teleop_usable_spans": max(peak_command_acceleration(Commands(q[a:b], "real"), smoothed) for a, b in spans),
            "teleop": max(peak_command_acceleration(teleop(60.0, s), smoothed) for s in seeds),
            "teleop_fold": max(peak_command_acceleration(teleop_fold(60.0, s), smoothed) for s in seeds)}
    tip = tip_position(q)
    halves = real_motion_halves("interleaved")
    curves = {"real_fit": _velocity_psd([tip[a:b] for a, b in halves["fit"]]),
              "real_check": _velocity_psd([tip[a:b] for a, b in halves["check"]]),
              "teleop": _velocity_psd([tip_position(_positioning_only(teleop(duration, s).jpos_d)) for s in seeds]),
              "teleop_fold": _velocity_psd([tip_position(_positioning_only(teleop_fold(duration, s).jpos_d)) for s in seeds])}
    return {"real": real, "real_contiguous": contiguous, "teleop": gen, "teleop_fold": fold, "table": rows,
            "peak_command_acceleration_deg_s2": peak, "_psd": curves}


def _speeds(pieces: list[np.ndarray]) -> np.ndarray:
    trim = int(MOTION_TRIM_S * TICKS_PER_S)
    out = [np.linalg.norm(tip_derivatives(p)[1][trim : len(p) - trim], axis=1) for p in pieces]
    return np.concatenate(out)


def motion_figure(report: dict, path: str | Path, seeds: range = range(12)) -> None:
    """Real against generated: velocity power spectra and speed histograms while moving (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from twin.kinematics import tip_position

    q, _, _ = teleop_usable()
    tip = tip_position(q)
    halves = real_motion_halves("interleaved")
    duration = report["teleop"]["duration_s"]
    speeds = {"real, fit half": _speeds([tip[a:b] for a, b in halves["fit"]]),
              "real, check half": _speeds([tip[a:b] for a, b in halves["check"]]),
              "teleop (new)": _speeds([tip_position(_positioning_only(teleop(duration, s).jpos_d)) for s in seeds]),
              "teleop-fold (old)": _speeds([tip_position(_positioning_only(teleop_fold(duration, s).jpos_d)) for s in seeds])}
    styles = {"real, fit half": ("k", "-"), "real, check half": ("0.5", "--"), "teleop (new)": ("C0", "-"),
              "teleop-fold (old)": ("C3", ":")}
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    for (f, pw), label in zip(report["_psd"].values(), styles):
        c, ls = styles[label]
        keep = (f > 0) & (f <= 20)
        ax[0].loglog(f[keep], pw[keep], color=c, ls=ls, label=label)
    for _, hi in MOTION_BANDS_HZ:
        ax[0].axvline(hi, color="0.85", lw=0.8, zorder=0)
    ax[0].set(xlabel="frequency (Hz)", ylabel="tip velocity power density ((mm/s)$^2$/Hz, x+y+z)",
              title="velocity spectra (band edges 1, 3, 8, 12 Hz)")
    ax[0].legend()
    bins = np.linspace(0, 300, 61)
    for label, sp in speeds.items():
        c, ls = styles[label]
        moving = sp[sp >= MOTION_STILL_MM_S]
        still = 1 - len(moving) / len(sp)
        ax[1].hist(moving, bins=bins, density=True, histtype="step", color=c, ls=ls, lw=1.5,
                   label=f"{label} (still {still:.0%}, pooled)")
    ax[1].set(xlabel=f"tip speed while moving (mm/s, >= {MOTION_STILL_MM_S:g})", ylabel="density",
              title="speed while moving")
    ax[1].legend()
    fig.suptitle("Surgeon motion: the real teleoperated run (teleop_range.csv through the IK) against the generators")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
