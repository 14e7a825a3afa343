"""The campaign's benign sessions and their injected windows (twin or real logs).

Sessions (a command generator, a load and a seed each) are split BY SESSION into train,
validation and test. A session's scored windows are its non-overlapping windows (stride 30
frames) from ``scored_from_s``.

Test sessions: every other scored window is a negative and the windows between them host the
injections, so no injected window's clean twin is among the negatives. Which of the two is which
alternates between a generator x load condition's successive sessions, the other way round on
every other load (``flipped``; real logs: with the session's index), so each position in a
session (the first window after the start from rest, the last before the commands end) is a
negative in about half of each condition's and each generator's sessions and a host in the
others: with the roles fixed, every test session put its negatives at the same times, and the
zero-magnitude control read that position effect as a tilt (docs/controls.md). Every test
session keeps floor(n / 2) of its n scored windows as negatives. The hosts are cut
into ``positives_per_session`` contiguous blocks and every (point, pattern, magnitude) gets one
host drawn at random from each block, its onset drawn from the window's middle third
(detectors.windows.draw_onset) and a ramp ending at the window's last frame. Training and
validation sessions: clean windows every ``train_stride`` frames from the first scored window,
and every scored window hosts
``train_positives_per_window`` injections of a random configuration (point, pattern,
log-uniform magnitude).

Simulation (twin). The clean session runs once, cut at the first tick of every host window
(consecutive ``run_batched`` calls continued from the previous call's physics state, cable
creep and desired-pose history). Each injected window is then its own short trial: from the
clean run's state at its host's first tick, through the window's last row plus
``PIECE_MARGIN_S``, batched with one clean piece per host (the injected window's clean twin,
from the same state). A C injection edits only the log: its attacked telemetry is the clean
piece's (twin.trial.telemetry_from_run with the injection). What each window reports is the
REALISED deviation: the reported-joint deviation against its clean twin (peak; RMS for noise;
deg and mm at the tip through the Jacobian, detectors.windows.make_windows) and the physical
tip displacement (``physical_mm``: the true tip from the link state of the attacked and clean
pieces, twin.kinematics.tip_position, at the window's corrupted frames, peak or RMS; zero for C
by construction).

Autonomous mode (``cfg.mode``, twin.autonomous): the same commands are the target path of the
task-level controller, which corrects jpos_d from the reported pose every detector frame; the
clean session is one controlled run whose state (physics and controller) is kept at every cut,
and every injection, C included, is simulated from it (the controller reads the edited pose, so C
moves the arm and its ``physical_mm`` is what the arm did).

Nominal magnitudes are degrees of joint deviation: rad for A, C, C-loop; for B the capstan
torque whose static deviation against the servo is that many degrees
(twin.injection.nominal_magnitude).

Streams: ``observation`` windows as logged; ``command`` windows (``x_cmd``) cut by the same
make_windows from the telemetry with jpos replaced by jpos_d.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from detectors.windows import WINDOW, WINDOW_FIELDS, WindowSet, concat, draw_onset, make_windows, window_end_time
from experiments.campaign.config import SPLITS, CampaignConfig
from twin.atomic import atomic_path
from twin.autonomous import AutoState, concat_runs, run_continued
from twin.commands import Commands, hold, sweep, teleop
from twin.injection import Injection, nominal_magnitude
from twin.kinematics import MM_PER_M, tip_position
from twin.model import Twin
from twin.params import LOADS, ServoGains, TwinParams
from twin.replay import SETTLE_S, RawRun, run_batched
from twin.telemetry import Telemetry, resample_hold
from twin.timebase import DECIMATION, TICKS_PER_S, WINDOW_SPAN_ROWS, common_rate, frame_rate, twin_log_rate
from twin.timebase import ticks as tick_count
from twin.trial import telemetry_from_run

#: Simulated time kept after a window's last row, s (beyond the gravity feed-forward's last knot).
PIECE_MARGIN_S = 0.05
#: Trials per batched call of the injected pieces (bounds memory; several per thread).
PIECE_BATCH = 96


@dataclass(frozen=True)
class SessionSpec:
    """One benign session: its split, name, and (twin) generator, load and seed, or (data) log files."""

    split: str
    index: int
    name: str
    generator: str = ""
    load: str = ""
    seed: int = 0
    files: tuple[str, ...] = ()

    def rng(self, cfg: CampaignConfig) -> np.random.Generator:
        """The session's own random stream (onsets, draws, noise seeds)."""
        return np.random.default_rng([cfg.seed, SPLITS.index(self.split), self.index, 7919])


def twin_sessions(cfg: CampaignConfig) -> list[SessionSpec]:
    """The twin's benign sessions of every split."""
    out = []
    for split in SPLITS:
        for i, seed in enumerate(cfg.seeds(split)):
            load = cfg.loads[(i // len(cfg.generators)) % len(cfg.loads)]
            gen = "hold" if LOADS[load][1] else cfg.generators[i % len(cfg.generators)]
            out.append(SessionSpec(split, i, f"{split}-{i:02d}-{gen}-{load}-s{seed}", gen, load, seed))
    return out


def session_commands(generator: str, duration: float, seed: int, start: np.ndarray | None = None) -> Commands:
    """Master commands of a twin session (``start``: the first pose; default HOME)."""
    if generator == "hold":
        return hold(duration) if start is None else hold(duration, start)
    gen = {"teleop": teleop, "sweep": sweep}[generator]
    return gen(duration, seed=seed) if start is None else gen(duration, seed=seed, start=start)


@dataclass(frozen=True)
class SessionData:
    """One session's windows (observation stream) and their command-stream inputs.

    ``clean``: clean windows (test: the negatives; train/validation: stride ``train_stride``);
    ``injected``: injected windows with realised deviation; ``injected_clean``: each injected
    window's clean twin (same start, same state); ``level``: grid level of each injected window
    (-1: magnitude drawn off the grid, training); ``physical_mm``: each injected window's true tip
    displacement, mm (NaN for real logs); ``x_cmd``: role -> command-stream ``x``.
    """

    clean: WindowSet
    injected: WindowSet
    injected_clean: WindowSet
    level: np.ndarray
    physical_mm: np.ndarray
    x_cmd: dict[str, np.ndarray]
    seconds: float
    row_rate_hz: float  #: rows/s of the session's log(s), from which its frames and windows were cut
    ticks: int = 0  #: 1 kHz ticks the twin stepped to make it (0 for real logs), its physics cost

    ROLES = ("clean", "injected", "injected_clean")

    def view(self, role: str, stream: str) -> WindowSet:
        """The ``role`` windows as ``stream`` reads them."""
        w = getattr(self, role)
        return w if stream == "observation" else replace(w, x=self.x_cmd[role])


def save_session(path: Path, data: SessionData) -> None:
    """Store a session's windows as one NPZ (strings as unicode arrays, no pickles), atomically."""
    arrays: dict[str, np.ndarray] = {"level": data.level, "physical_mm": data.physical_mm,
                                     "seconds": np.array(data.seconds), "row_rate_hz": np.array(data.row_rate_hz),
                                     "ticks": np.array(data.ticks, np.int64)}
    for role in SessionData.ROLES:
        ws = getattr(data, role)
        for f in fields(WindowSet):
            a = np.asarray(getattr(ws, f.name))
            arrays[f"{role}.{f.name}"] = a.astype(str) if a.dtype == object else a
        arrays[f"{role}.x_cmd"] = data.x_cmd[role]
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def load_window_set(z: np.lib.npyio.NpzFile, prefix: str) -> WindowSet:
    """A WindowSet stored under ``prefix.`` in an NPZ written by ``save_session``."""
    kw = {f.name: z[f"{prefix}.{f.name}"] for f in fields(WindowSet)}
    for name in ("point", "pattern"):
        kw[name] = kw[name].astype(object)
    return WindowSet(**kw)


def load_session(path: Path) -> SessionData:
    """Inverse of ``save_session``."""
    with np.load(path, allow_pickle=False) as z:
        sets = {role: load_window_set(z, role) for role in SessionData.ROLES}
        return SessionData(**sets, level=z["level"], physical_mm=z["physical_mm"],
                           x_cmd={r: z[f"{r}.x_cmd"] for r in SessionData.ROLES},
                           seconds=float(z["seconds"]), row_rate_hz=float(z["row_rate_hz"]),
                           ticks=int(z["ticks"]) if "ticks" in z else 0)


@dataclass(frozen=True)
class Planned:
    """An injected window to make: its start frame, grid level (-1 off grid), injection."""

    start: int
    level: int
    injection: Injection


def scored_starts(n_frames: int, first_frame: int) -> np.ndarray:
    """Non-overlapping window starts (stride 30 frames) from ``first_frame``."""
    return np.arange(first_frame, n_frames - WINDOW + 1, WINDOW, dtype=np.int64)


def _injection(cfg: CampaignConfig, point: str, pattern: str, deg: float, start: int, rng: np.random.Generator,
               gains: ServoGains, rate: float, t0: float) -> Injection:
    joint = cfg.joint_of(pattern)
    end = window_end_time(start, rate, t0) if pattern == "ramp" else None
    return Injection(point, pattern, joint, nominal_magnitude(point, joint, deg, gains), draw_onset(start, rng, rate, t0),
                     end=end, seed=int(rng.integers(2**31 - 1)))


def split_windows(split: str, starts: np.ndarray, flip: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(negative starts, host starts) of a session's scored windows: for test every other window
    (the even-numbered ones the negatives, or with ``flip`` the odd-numbered ones; at most half the
    windows, so that sessions of equal length hold equal shares; an injected window's clean twin is
    never a negative); otherwise every scored window hosts injections (its clean windows are taken
    every ``train_stride`` frames)."""
    if split == "test":
        first = int(flip)
        # every session keeps floor(n / 2) negatives, so each holds the same share of positives
        return starts[first::2][: len(starts) // 2], starts[1 - first::2]
    return starts, starts


def flipped(cfg: CampaignConfig, spec: SessionSpec) -> bool:
    """Whether a twin test session's negatives are its odd-numbered scored windows. Sessions cycle
    through the generator x load conditions (``twin_sessions``); the roles alternate between a
    condition's successive sessions and start the other way round on every other load, so a
    position in the session (the first window, where the motion starts from rest) is a negative in
    about half of each condition's sessions and in half of each generator's (the quick and full
    presets' 12 test sessions: 2 of 3 or 1 of 3 per condition, 3 of 6 per generator, 6 of 12)."""
    n_gen = len(cfg.generators)
    repeat, load = spec.index // (n_gen * len(cfg.loads)), (spec.index // n_gen) % len(cfg.loads)
    return (repeat + load) % 2 == 1


def train_clean_starts(starts: np.ndarray, n_frames: int, stride: int) -> np.ndarray:
    """Clean training windows: every ``stride`` frames from the first scored window (the same
    span as the injected ones, so the start of a session cannot stand in for a label)."""
    first = int(starts[0]) if len(starts) else 0
    return np.arange(first, n_frames - WINDOW + 1, stride, dtype=np.int64)


def plan_injections(cfg: CampaignConfig, split: str, hosts: np.ndarray, rng: np.random.Generator, gains: ServoGains,
                    points: Sequence[str], rate: float, t0: float = 0.0) -> list[Planned]:
    """The injected windows of a session whose log has ``rate`` rows/s: test, one per block of
    hosts per configuration; train and validation, ``train_positives_per_window`` random
    configurations per host."""
    out: list[Planned] = []
    if len(hosts) == 0:
        return out
    grid = cfg.magnitudes_deg
    if split == "test":
        for block in np.array_split(hosts, min(cfg.positives_per_session, len(hosts))):
            for point in points:
                for pattern in cfg.patterns:
                    for level, deg in enumerate(grid):
                        s = int(rng.choice(block))
                        out.append(Planned(s, level, _injection(cfg, point, pattern, float(deg), s, rng, gains, rate, t0)))
        return out
    lo, hi = math.log(cfg.magnitude_min_deg), math.log(cfg.magnitude_max_deg)
    for s in hosts.tolist():
        for _ in range(cfg.train_positives_per_window):
            point = points[int(rng.integers(len(points)))]
            pattern = cfg.patterns[int(rng.integers(len(cfg.patterns)))]
            deg = math.exp(rng.uniform(lo, hi))
            out.append(Planned(s, -1, _injection(cfg, point, pattern, deg, s, rng, gains, rate, t0)))
    return out


def command_view(tel: Telemetry) -> Telemetry:
    """The command stream: the telemetry with its reported positions replaced by the desired ones."""
    return replace(tel, jpos=tel.jpos_d)


def windows_both(tel: Telemetry, session: str, starts: np.ndarray, clean: Telemetry | None = None,
                 injection: Injection | None = None) -> tuple[WindowSet, np.ndarray]:
    """Observation windows (with realised deviation when ``clean``/``injection`` are given) and the
    command stream's ``x`` of the same windows."""
    obs = make_windows(tel, session, clean=clean, injection=injection, starts=starts)
    cmd = make_windows(command_view(tel), session, starts=starts).x
    return obs, cmd


def _tick_of_row(row: int, rate: float) -> int:
    """The 1 kHz tick whose sample a log row at ``rate`` rows/s holds (the latest at or before it)."""
    return int(math.floor(row * TICKS_PER_S / rate + 1e-9))


def _shifted(inj: Injection, seconds: float) -> Injection:
    """``inj`` on a clock that starts ``seconds`` later (a piece's own time)."""
    return replace(inj, onset=inj.onset - seconds, end=None if inj.end is None else inj.end - seconds)


def physical_displacement_mm(attacked: RawRun, clean: RawRun, frame_times: np.ndarray, injection: Injection,
                             offset_s: float) -> float:
    """Peak (RMS for noise) true tip displacement, mm, between two pieces at the window's
    corrupted frames (stamps ``frame_times``, s, on the session clock; the pieces start
    ``offset_s`` into the session)."""
    ticks = np.rint((frame_times - offset_s) * TICKS_PER_S).astype(np.int64)
    on = frame_times >= injection.onset - 1e-12
    if not on.any():
        return 0.0
    d = np.linalg.norm(tip_position(attacked.q_link[ticks[on]]) - tip_position(clean.q_link[ticks[on]]), axis=1) * MM_PER_M
    return float(np.sqrt(np.mean(d**2))) if injection.pattern == "noise" else float(np.max(d))


def _assemble(clean: tuple[WindowSet, np.ndarray], parts: list[tuple[WindowSet, np.ndarray, WindowSet, np.ndarray, int, float]],
              empty: tuple[WindowSet, np.ndarray], seconds: float, rate: float, ticks: int = 0) -> SessionData:
    if parts:
        inj, twin_ = concat([p[0] for p in parts]), concat([p[2] for p in parts])
        inj_cmd, twin_cmd = np.concatenate([p[1] for p in parts]), np.concatenate([p[3] for p in parts])
        level = np.array([p[4] for p in parts], np.int64)
        phys = np.array([p[5] for p in parts], float)
    else:
        inj, inj_cmd, twin_, twin_cmd = empty[0], empty[1], empty[0], empty[1]
        level, phys = np.zeros(0, np.int64), np.zeros(0)
    return SessionData(clean[0], inj, twin_, level, phys,
                       {"clean": clean[1], "injected": inj_cmd, "injected_clean": twin_cmd}, seconds, rate, ticks)


def twin_rate(cfg: CampaignConfig, params: TwinParams) -> float:
    """Rows/s of the twin's logs in this campaign (twin.timebase.twin_log_rate)."""
    return twin_log_rate(params.log_rate_hz, cfg.log_rate_hz, "CampaignConfig.log_rate_hz")


@dataclass(frozen=True)
class SessionPlan:
    """What a twin session will simulate, before any physics: its commands, log rate (rows/s),
    frame count, scored window starts (frames), negatives and hosts (frames), the 1 kHz tick at
    which each host's pieces start, the pieces' length (ticks) and the planned injections in the
    order their windows are stored (``SessionData.injected`` row k is ``plan[k]``)."""

    commands: Commands
    rate: float
    n_frames: int
    starts: np.ndarray
    negatives: np.ndarray
    hosts: np.ndarray
    first_tick: dict[int, int]
    piece_ticks: int
    plan: list[Planned]


def plan_session(cfg: CampaignConfig, spec: SessionSpec, params: TwinParams) -> SessionPlan:
    """The plan of one twin session (deterministic: the session's own random stream draws it;
    experiments.crosscheck rebuilds a campaign's injections from it without simulating)."""
    rng = spec.rng(cfg)
    rate = twin_rate(cfg, params)
    commands = session_commands(spec.generator, cfg.duration_s, spec.seed)
    n_frames = int(math.floor((commands.n - 1) / TICKS_PER_S * rate)) // DECIMATION + 1
    starts = scored_starts(n_frames, int(math.ceil(cfg.scored_from_s * frame_rate(rate) - 1e-9)))
    negatives, hosts = split_windows(spec.split, starts, flipped(cfg, spec))
    piece_ticks = _tick_of_row(WINDOW_SPAN_ROWS - 1, rate) + 2 + tick_count(PIECE_MARGIN_S)
    first_tick = {int(s): max(0, _tick_of_row(DECIMATION * int(s), rate) - 1) for s in hosts.tolist()}
    # a piece starts from the clean run's state at a cut, so a host needs a cut after tick 0
    hosts = np.array([s for s in hosts.tolist() if first_tick[s] > 0 and first_tick[s] + piece_ticks <= commands.n],
                     np.int64)
    plan = plan_injections(cfg, spec.split, hosts, rng, params.gains, cfg.points, rate)
    return SessionPlan(commands, rate, n_frames, starts, negatives, hosts, first_tick, piece_ticks, plan)


def simulate_session(cfg: CampaignConfig, spec: SessionSpec, params: TwinParams, threads: int | None = None,
                     progress: Callable[[int], None] | None = None) -> SessionData:
    """All windows of one twin session (module docstring); ``progress`` gets the pieces done."""
    t_begin = time.perf_counter()
    sp = plan_session(cfg, spec, params)
    rate, commands, n_frames, starts = sp.rate, sp.commands, sp.n_frames, sp.starts
    negatives, hosts, first_tick, piece_ticks, plan = sp.negatives, sp.hosts, sp.first_tick, sp.piece_ticks, sp.plan
    twin = Twin(spec.load, params, servo_in_engine=True)
    cuts = sorted({first_tick[s] for s in hosts.tolist()} - {0})
    # the clean session, continued from cut to cut, keeping the state at each cut
    delay = params.gains.setpoint_delay_ticks
    states: dict[int, tuple[np.ndarray, np.ndarray] | AutoState | None]
    if cfg.mode == "autonomous":  # one run, the controller's state kept at each cut
        session = run_continued(twin, "autonomous", [(commands, None)], rate, snapshots=cuts, threads=1)[0]
        full, states = session.raw, {0: None, **session.snapshots}
    else:
        bounds = [0, *cuts, commands.n]
        runs, states = [], {}
        state = None
        for a, b in itertools.pairwise(bounds):
            states[a] = state
            seg = Commands(commands.jpos_d[a:b], f"{commands.source}[{a}:{b}]")
            hist = None if a == 0 else [commands.jpos_d[max(0, a - delay - 1):a]]
            run = run_batched(twin, [(seg, None)], threads=1, settle_s=SETTLE_S if a == 0 else 0.0,
                              start=None if a == 0 else [state], history=hist)[0]
            runs.append(run)
            state = (run.final_state, run.creep)
        full = concat_runs(runs, bounds[:-1])
    clean_log = resample_hold(telemetry_from_run(full, None, cfg.torque_logging), rate, origin=0.0)
    clean_starts = negatives if spec.split == "test" else train_clean_starts(starts, n_frames, cfg.train_stride)
    clean = windows_both(clean_log, spec.name, clean_starts)
    empty = windows_both(clean_log, spec.name, np.zeros(0, np.int64))
    # pieces: one clean per host in use, one per simulated injection, all piece_ticks long
    used = sorted({p.start for p in plan})
    # (in autonomous mode C is simulated too: the controller reads the edited pose)
    jobs: list[tuple[int, Planned | None]] = [(s, None) for s in used] + [
        (p.start, p) for p in plan if cfg.mode == "autonomous" or not p.injection.log_only]
    results: dict[int, RawRun] = {}
    for lo in range(0, len(jobs), PIECE_BATCH):
        batch = jobs[lo: lo + PIECE_BATCH]
        trials, start, hist = [], [], []
        for s, p in batch:
            a = first_tick[s]
            st = states.get(a)
            if a == 0 or st is None:
                raise AssertionError(f"no clean state at tick {a} of {spec.name}")
            trials.append((Commands(commands.jpos_d[a:a + piece_ticks], f"{commands.source}[{a}:]"),
                           None if p is None else _shifted(p.injection, a / TICKS_PER_S)))
            start.append(st)
            hist.append(commands.jpos_d[max(0, a - delay - 1):a])
        if cfg.mode == "autonomous":
            done = [r.raw for r in run_continued(twin, "autonomous", trials, rate, start=start,  # type: ignore[arg-type]
                                                 tick0=[first_tick[s] for s, _ in batch], threads=threads)]
        else:
            done = run_batched(twin, trials, threads=threads, settle_s=0.0, start=start, history=hist)
        for k, run in enumerate(done):
            results[lo + k] = run
        if progress is not None:
            progress(len(batch))
    clean_piece = {s: results[i] for i, (s, _) in enumerate(jobs) if _ is None}
    attacked_piece = {id(p): results[i] for i, (_, p) in enumerate(jobs) if p is not None}
    rows = WINDOW_SPAN_ROWS
    parts = []
    clean_tel, clean_rows = {}, {}
    for s in used:
        clean_tel[s] = _offset(telemetry_from_run(clean_piece[s], None, cfg.torque_logging), first_tick[s])
        clean_rows[s] = _rows_of(clean_tel[s], DECIMATION * s, rows, rate)
    zero = np.array([0])
    twins = {s: windows_both(clean_rows[s], spec.name, zero) for s in used}
    for p in plan:
        s, a = p.start, first_tick[p.start]
        base = clean_piece[s]
        run = attacked_piece.get(id(p))
        if run is None:  # a log-only point (C): the clean piece's log as the injection edits it
            tel = p.injection.edit_log(clean_tel[s])
        else:
            tel = _offset(telemetry_from_run(run, _shifted(p.injection, a / TICKS_PER_S), cfg.torque_logging), a)
        att = _rows_of(tel, DECIMATION * s, rows, rate)
        obs, cmd = windows_both(att, spec.name, zero, clean_rows[s], p.injection)
        obs_twin, cmd_twin = twins[s]
        phys = 0.0 if run is None else physical_displacement_mm(run, base, att.time[::DECIMATION], p.injection, a / TICKS_PER_S)
        parts.append((obs, cmd, obs_twin, cmd_twin, p.level, phys * float(obs.label[0])))
    ticks = full.ticks + sum(r.ticks for r in results.values())
    return _assemble(clean, parts, empty, time.perf_counter() - t_begin, rate, ticks)


def _offset(tel: Telemetry, ticks: int) -> Telemetry:
    """Telemetry of a piece moved onto the session clock (the piece starts ``ticks`` ticks in)."""
    return dataclasses.replace(tel, time=tel.time + ticks / TICKS_PER_S)


def _rows_of(tel: Telemetry, first_row: int, n_rows: int, rate: float) -> Telemetry:
    """Rows ``first_row`` .. ``first_row + n_rows - 1`` of the log (origin 0, ``rate`` rows/s)
    that the 1 kHz piece ``tel`` (on the session clock) resamples to."""
    log = resample_hold(tel, rate, origin=0.0)
    k0 = int(np.ceil(tel.time[0] * rate - 1e-6))  # resample_hold's first instant
    i = first_row - k0
    if i < 0 or i + n_rows > len(log):
        raise AssertionError(f"rows {first_row}..{first_row + n_rows - 1} are not in the piece (rows {k0}..{k0 + len(log) - 1})")
    return log.take(slice(i, i + n_rows))


# ----------------------------------------------------------------------------------- real logs

#: Telemetry fields a real log is read for: the windows' channels (detectors.windows.WINDOW_FIELDS).
DATA_COLUMNS = WINDOW_FIELDS


def data_sessions(path: str | Path, cfg: CampaignConfig) -> list[SessionSpec]:
    """Sessions of real 252-column logs under ``path`` split by session (a seeded shuffle, in the
    proportions of the configuration's train/validation/test seed counts).

    A folder laid out like the Dryad deposit gives its sessions (twin.dataset.discover; a
    time-decay session's hourly files stay together); any other folder gives one session per
    ``.csv`` file.
    """
    from twin.dataset import DatasetLayoutError, discover

    root = Path(path)
    if root.is_file():
        raise ValueError(f"{root}: --data needs a folder with at least two logs (sessions are split into train and test)")
    try:
        units = [(s.name, tuple(str(f) for f in s.files)) for s in discover(root)]
    except DatasetLayoutError:
        files = sorted(p for p in root.rglob("*.csv") if not any(part.startswith(".") for part in p.relative_to(root).parts))
        units = [(f.relative_to(root).with_suffix("").as_posix(), (str(f),)) for f in files]
    if len(units) < 2:
        raise ValueError(f"{root}: found {len(units)} log session(s); need at least two (train and test)")
    order = np.random.default_rng([cfg.seed, 104729]).permutation(len(units))
    counts = np.array([len(cfg.seeds(s)) for s in SPLITS], float)
    n = len(units)
    n_test = max(1, int(round(n * counts[2] / counts.sum())))
    n_val = min(n - n_test - 1, int(round(n * counts[1] / counts.sum())))
    n_train = n - n_test - n_val
    split_of = ["train"] * n_train + ["validation"] * n_val + ["test"] * n_test
    out, index = [], dict.fromkeys(SPLITS, 0)
    for k, u in zip(order.tolist(), split_of):
        name, files = units[k]
        out.append(SessionSpec(u, index[u], f"{u}-{name}", files=files))
        index[u] += 1
    return out


def read_data_log(path: str, cfg: CampaignConfig) -> Telemetry:
    """A real log's telemetry (the columns the campaign reads, SI units, through the read cache),
    cut to ``cfg.data_max_seconds`` when that is set."""
    from twin.dataset import read_log_cached

    tel = read_log_cached(path, columns=list(DATA_COLUMNS))
    if cfg.data_max_seconds is not None:
        tel = tel.take(tel.time < tel.time[0] + cfg.data_max_seconds)
    return tel


def data_session(cfg: CampaignConfig, spec: SessionSpec, points: Sequence[str] = ("C",),
                 edit: Callable[[Telemetry, Injection], Telemetry] | None = None) -> SessionData:
    """Windows of one real-log session with ``points`` injected analytically into the window's
    rows: by default C as the paper did, the pattern added to the reported jpos only
    (twin.injection.Injection.edit_log), every other channel as recorded; ``edit(rows,
    injection)`` gives other attacked rows (experiments.crosscheck: the paper's A and B). No
    physical tip displacement (NaN)."""
    t_begin = time.perf_counter()
    rng = spec.rng(cfg)
    cleans, parts, empty, rates = [], [], None, []
    for path in spec.files:
        tel = read_data_log(path, cfg)
        k, rate = DECIMATION, tel.rate_hz  # the log's own rate, from its timestamps
        rates.append(rate)
        n_frames = len(tel.time[::k])
        t0 = float(tel.time[0])
        starts = scored_starts(n_frames, int(math.ceil(cfg.scored_from_s * frame_rate(rate) - 1e-9)))
        negatives, hosts = split_windows(spec.split, starts, spec.index % 2 == 1)
        clean_starts = negatives if spec.split == "test" else train_clean_starts(starts, n_frames, cfg.train_stride)
        cleans.append(windows_both(tel, spec.name, clean_starts))
        empty = empty or windows_both(tel, spec.name, np.zeros(0, np.int64))
        for p in plan_injections(cfg, spec.split, hosts, rng, ServoGains(), points, rate, t0):
            rows = tel.take(slice(k * p.start, k * (p.start + WINDOW - 1) + 1))
            attacked = p.injection.edit_log(rows) if edit is None else edit(rows, p.injection)
            obs, cmd = windows_both(attacked, spec.name, np.array([0]), rows, p.injection)
            twin_obs, twin_cmd = windows_both(rows, spec.name, np.array([0]))
            parts.append((obs, cmd, twin_obs, twin_cmd, p.level, float("nan")))
    clean = (concat([c[0] for c in cleans]), np.concatenate([c[1] for c in cleans]))
    assert empty is not None
    return _assemble(clean, parts, empty, time.perf_counter() - t_begin, common_rate(rates, spec.name))
