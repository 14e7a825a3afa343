"""Attack campaigns: injection point x pattern x magnitude through the twin, scored by every
detector, reported as AUC curves, detection floors, alarm-budget operating points and the three
negative controls (DESIGN.md; the paper's Evaluation section).

Data. Benign sessions (a command generator, a load and a seed each) are split BY SESSION into
train, validation and test. For every test session and every (point, pattern, magnitude) the
campaign injects ``positives_per_session`` scored windows: the session's non-overlapping scored
windows (stride 30 frames) are cut into that many contiguous blocks and each configuration gets
one window drawn at random from each block, its onset drawn from the window's middle third
(detectors.windows.draw_onset) and a ramp ending at the window's last frame (window_end_time).
Each injected window is its own trial (an injection persists after its onset). A block's trials
run in one ``run_trials`` call on the commands truncated just after the block's last window, so
they share one clean twin and cost half a session on average; the simulation is causal, so the
truncated clean run is the full clean run's prefix (tested). Point C edits only the log, so its
attacked telemetry is the block's clean run through ``twin.trial.telemetry_from_run`` with the
injection (what run_trials would simulate twice). Negatives are every scored window of the full
clean session. Training and validation sessions get one injected window per scored window, with
a configuration drawn at random (point, pattern, log-uniform magnitude), plus clean windows at
stride ``train_stride``. Nominal magnitudes are degrees of joint deviation: rad for A, C, C-loop;
for B the capstan torque whose static deviation against the servo is that many degrees
(twin.injection.torque_for_deviation). What each window reports is the REALISED deviation the
simulation produced (make_windows with the clean twin: peak, RMS for noise; deg and mm).

Streams. ``observation``: the detectors read the telemetry as logged (reported jpos, tau).
``command``: the paper's command-stream view, built by the same make_windows on the telemetry
with ``jpos`` replaced by ``jpos_d`` (all eight position channels and the three first
differences come from the desired positions; torques and the aux jpos_d channels unchanged).
Window metadata (labels, realised deviation) are the observation stream's, so both streams are
plotted against the same realised reported deviation. Each stream gets its own fitted detectors.
Tracking error reads jpos_d against jpos; on the command stream it would compare jpos_d with
itself, so its rows there are "not applicable".

Evaluation per (point, pattern, stream, detector) on the TEST sessions: AUC per magnitude level
(that level's injected windows against all clean test windows); the curve is reported against
the median realised deviation of the level's windows. The floor is detectors.evaluation.floor
(AUC 0.9, linear in log-magnitude) on the nominal grid, which fixes the floor's fractional
position between two grid levels; the floor in realised degrees and in mm is the median realised
deviation (deg, mm) interpolated at that same position, linearly in log (linearly when a
neighbour's median is 0, as happens below the encoder's resolution). With strictly increasing
positive medians this is exactly ``floor`` applied to the realised axis. The bootstrap interval
resamples test sessions (bootstrap_floor_ci on the nominal grid) and maps its ends the same way.
Operating points use the clean test windows for the threshold (operating_point; "not estimable"
when too few clean decisions). The three negative controls run on the fitted detector that is
reported: zero magnitude with labels kept, the attacked joint's channels restored from the clean
twin (exact for C only: for A, B and C-loop the torque channels keep the attack, so that control
is expected to stay above chance there), and shuffled labels.

Resumption. Every finished stage is written atomically under ``<out>/<key>/``: one NPZ per
session, one model file per (stream, detector), one JSON of results per (stream, detector), and
the report. ``key`` hashes the configuration, CAMPAIGN_VERSION, the twin parameters (or the
logs' identities in data mode) and a fingerprint of the sources the numbers depend on (twin/,
detectors/, the MJCF, this module); a rerun with the same key skips what is done, a different
configuration (or changed code) never sees another key's files.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from detectors.evaluation import (
    BUDGETS_PER_HOUR,
    FLOOR_LEVEL,
    auc,
    auc_curve,
    bootstrap_floor_ci,
    floor,
    labelled_auc,
    operating_point,
    restored_channel_auc,
    shuffled_labels_auc,
    zero_magnitude_auc,
)
from detectors.lstm import LSTMDetector
from detectors.torque_motion import TorqueMotion
from detectors.tracking import Tracking
from detectors.windows import WINDOW, WindowSet, concat, draw_onset, make_windows, window_end_time
from twin.atomic import atomic_path, write_text
from twin.commands import Commands, hold, sweep, teleop
from twin.injection import PATTERNS, POINTS, Injection, torque_for_deviation
from twin.params import LOADS, ServoGains, TwinParams
from twin.telemetry import Telemetry, resample_hold
from twin.timebase import DECIMATION, frame_rate
from twin.trial import run_trials, telemetry_from_run

#: Bump when the campaign's output for the same configuration changes (keys the stage files).
CAMPAIGN_VERSION = 1
#: Detector streams: what the detectors read as positions.
STREAMS: tuple[str, ...] = ("observation", "command")
#: Detectors a campaign can run; ``slow_path`` is session-scale (reported as not run).
DETECTORS: tuple[str, ...] = ("lstm", "torque_motion", "tracking", "slow_path")
#: Benign command generators.
GENERATORS: tuple[str, ...] = ("teleop", "sweep")
SPLITS: tuple[str, ...] = ("train", "validation", "test")
#: Simulated time kept after a block's last scored frame, s (beyond the gravity feed-forward's last knot).
TRUNCATION_MARGIN_S = 0.05
#: Injected training windows per truncation block (trades clean reruns against truncated length).
TRAIN_BLOCK_WINDOWS = 8
#: Stage file names of fitted detectors.
_MODEL_SUFFIX = {"lstm": ".pt", "torque_motion": ".json", "tracking": ".json"}


# --------------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class CampaignConfig:
    """Everything that decides a campaign's numbers (JSON round-trip; presets ``quick``, ``full``).

    Sessions: split ``s`` has one session per seed in ``<s>_seeds``; session i of a split uses
    generator ``generators[i % len]`` and load ``loads[(i // len(generators)) % len]`` (an
    ``idle`` load holds still), ``duration_s`` long. Scored windows start at ``scored_from_s``.
    Magnitudes: ``n_magnitudes`` log-spaced from ``magnitude_min_deg`` to ``magnitude_max_deg``
    (degrees of joint deviation). ``joints`` maps each pattern to the 0-based rotary joint it
    targets (the paper: J1 for all three). ``lstm_*``: the fast path's network and training
    budget (``lstm_max_seconds`` makes results depend on machine speed when it binds).
    """

    name: str = "full"
    loads: tuple[str, ...] = ("unloaded", "500g")
    generators: tuple[str, ...] = GENERATORS
    train_seeds: tuple[int, ...] = tuple(range(100, 124))
    validation_seeds: tuple[int, ...] = tuple(range(200, 204))
    test_seeds: tuple[int, ...] = tuple(range(300, 312))
    duration_s: float = 30.0
    scored_from_s: float = 0.5
    magnitude_min_deg: float = 0.001
    magnitude_max_deg: float = 3.0
    n_magnitudes: int = 12
    points: tuple[str, ...] = POINTS
    patterns: tuple[str, ...] = PATTERNS
    joints: tuple[tuple[str, int], ...] = (("step", 0), ("ramp", 0), ("noise", 0))
    positives_per_session: int = 10
    train_positives_per_window: int = 1
    train_stride: int = 5
    streams: tuple[str, ...] = STREAMS
    detectors: tuple[str, ...] = DETECTORS
    lstm_hidden: int = 64
    lstm_layers: int = 2
    lstm_epochs: int = 30
    lstm_batch_size: int = 64
    lstm_max_windows: int | None = None
    lstm_max_seconds: float | None = None
    tracking_max_lead: int = 5
    n_boot: int = 500
    budgets_per_hour: tuple[float, ...] = BUDGETS_PER_HOUR
    #: rows/s of the twin's logs; None: the twin's own (TwinParams.log_rate_hz). With --data each
    #: log's own rate (read from its timestamps) is used and this is ignored.
    log_rate_hz: float | None = None
    torque_logging: str = "execution"
    data_max_seconds: float | None = None  #: --data: at most this much of each log (s); None: all
    seed: int = 0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list):
                object.__setattr__(self, f.name, tuple(tuple(x) if isinstance(x, list) else x for x in v))
        bad = [x for x in self.loads if x not in LOADS]
        if not self.loads or bad:
            raise ValueError(f"CampaignConfig.loads {bad or '()'}: expected some of {', '.join(LOADS)}")
        if not self.generators or any(g not in GENERATORS for g in self.generators):
            raise ValueError(f"CampaignConfig.generators {self.generators}: expected some of {', '.join(GENERATORS)}")
        if not self.train_seeds or not self.test_seeds:
            raise ValueError("CampaignConfig: need at least one training and one test session")
        seen: set[int] = set()
        for split in SPLITS:
            seeds = self.seeds(split)
            if len(set(seeds)) != len(seeds) or seen & set(seeds):
                raise ValueError(f"CampaignConfig: session seeds must be distinct within and across splits ({split})")
            seen |= set(seeds)
        if not self.duration_s > 0 or not 0 <= self.scored_from_s < self.duration_s:
            raise ValueError("CampaignConfig: need duration_s > 0 and 0 <= scored_from_s < duration_s")
        if not 0 < self.magnitude_min_deg < self.magnitude_max_deg or self.n_magnitudes < 2:
            raise ValueError("CampaignConfig: need 0 < magnitude_min_deg < magnitude_max_deg and n_magnitudes >= 2")
        if not self.points or any(p not in POINTS for p in self.points):
            raise ValueError(f"CampaignConfig.points {self.points}: expected some of {', '.join(POINTS)}")
        if not self.patterns or any(p not in PATTERNS for p in self.patterns):
            raise ValueError(f"CampaignConfig.patterns {self.patterns}: expected some of {', '.join(PATTERNS)}")
        order = {p: i for i, p in enumerate(PATTERNS)}
        object.__setattr__(self, "joints", tuple(sorted(((str(p), int(j)) for p, j in self.joints),
                                                        key=lambda pj: (order.get(pj[0], len(order)), pj[0]))))
        joints = dict(self.joints)
        missing = [p for p in self.patterns if p not in joints]
        if missing or any(j not in (0, 1) for j in joints.values()):
            raise ValueError(f"CampaignConfig.joints {joints}: need a rotary joint (0 or 1) for each of {self.patterns}")
        if not self.streams or any(s not in STREAMS for s in self.streams):
            raise ValueError(f"CampaignConfig.streams {self.streams}: expected some of {', '.join(STREAMS)}")
        if not self.detectors or any(d not in DETECTORS for d in self.detectors):
            raise ValueError(f"CampaignConfig.detectors {self.detectors}: expected some of {', '.join(DETECTORS)}")
        if self.positives_per_session < 1 or self.train_positives_per_window < 1 or self.train_stride < 1:
            raise ValueError("CampaignConfig: positives_per_session, train_positives_per_window and train_stride must be >= 1")
        if self.n_boot < 1 or not self.budgets_per_hour or min(self.budgets_per_hour) <= 0:
            raise ValueError("CampaignConfig: need n_boot >= 1 and positive alarm budgets")
        if self.torque_logging not in ("execution", "controller"):
            raise ValueError(f"CampaignConfig.torque_logging {self.torque_logging!r}: expected execution or controller")

    # -- derived --

    def seeds(self, split: str) -> tuple[int, ...]:
        """Session seeds of ``split``."""
        return {"train": self.train_seeds, "validation": self.validation_seeds, "test": self.test_seeds}[split]

    @property
    def magnitudes_deg(self) -> np.ndarray:
        """The nominal magnitude grid, degrees of joint deviation (log-spaced)."""
        return np.geomspace(self.magnitude_min_deg, self.magnitude_max_deg, self.n_magnitudes)

    def joint_of(self, pattern: str) -> int:
        """The 0-based joint ``pattern`` targets."""
        return dict(self.joints)[pattern]

    # -- JSON --

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values (``joints`` as a pattern -> joint mapping)."""
        d = dataclasses.asdict(self)
        d["joints"] = {p: j for p, j in self.joints}
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CampaignConfig:
        """Inverse of ``to_dict``; unknown keys are an error, missing ones take the defaults."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"campaign config: unknown keys {unknown}")
        d = dict(d)
        if isinstance(d.get("joints"), dict):
            d["joints"] = tuple((p, int(j)) for p, j in d["joints"].items())
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

    def to_json(self) -> str:
        """The configuration as JSON text."""
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> CampaignConfig:
        """Inverse of ``to_json``."""
        return cls.from_dict(json.loads(text))

    def dump(self, path: str | Path) -> Path:
        """Write the configuration to ``path`` (atomically)."""
        return write_text(path, self.to_json() + "\n")

    @classmethod
    def load(cls, path: str | Path) -> CampaignConfig:
        """Read a configuration written by ``dump`` (or by hand)."""
        try:
            return cls.from_json(Path(path).read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not a JSON campaign config ({exc})") from exc

    # -- presets --

    @classmethod
    def quick(cls) -> CampaignConfig:
        """A few minutes on 2 cores: 18 short sessions (12 train, 1 validation, 5 test) of 10 s
        across teleop/sweep and unloaded/500 g, 8 magnitudes 0.003..1 deg, 4 injected windows per
        test session and configuration, a small LSTM budget (40 epochs), 100 bootstrap resamples."""
        return cls(
            name="quick",
            train_seeds=tuple(range(11, 23)),
            validation_seeds=(31,),
            test_seeds=(41, 42, 43, 44, 45),
            duration_s=10.0,
            magnitude_min_deg=0.003,
            magnitude_max_deg=1.0,
            n_magnitudes=8,
            positives_per_session=4,
            lstm_hidden=64,
            lstm_epochs=40,
            lstm_max_seconds=240.0,
            n_boot=100,
        )

    @classmethod
    def full(cls) -> CampaignConfig:
        """The default campaign (tens of minutes on 2 cores): 40 sessions of 30 s, 12 magnitudes
        0.001..3 deg, 10 injected windows per test session and configuration."""
        return cls()


def config_key(cfg: CampaignConfig, provenance: dict[str, Any]) -> str:
    """Hash of the configuration, CAMPAIGN_VERSION and what the data come from (twin parameters
    or log files): the folder of a campaign's stage files."""
    doc = json.dumps({"version": CAMPAIGN_VERSION, "config": cfg.to_dict(), "provenance": provenance}, sort_keys=True)
    return f"{cfg.name}-{hashlib.sha256(doc.encode()).hexdigest()[:16]}"


# ------------------------------------------------------------------------------------ sessions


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


def session_commands(spec: SessionSpec, duration: float) -> Commands:
    """Master commands of a twin session."""
    if spec.generator == "hold":
        return hold(duration)
    return {"teleop": teleop, "sweep": sweep}[spec.generator](duration, seed=spec.seed)


@dataclass(frozen=True)
class SessionData:
    """One session's windows (observation stream) and their command-stream inputs.

    ``clean``: clean windows (test: every scored window, the negatives; train/validation: stride
    ``train_stride``); ``injected``: injected windows with realised deviation; ``injected_clean``:
    each injected window's clean twin (same start); ``level``: grid level of each injected window
    (-1: magnitude drawn off the grid, training); ``x_cmd``: role -> command-stream ``x``.
    """

    clean: WindowSet
    injected: WindowSet
    injected_clean: WindowSet
    level: np.ndarray
    x_cmd: dict[str, np.ndarray]
    seconds: float
    row_rate_hz: float  #: rows/s of the session's log(s), from which its frames and windows were cut

    ROLES = ("clean", "injected", "injected_clean")

    def view(self, role: str, stream: str) -> WindowSet:
        """The ``role`` windows as ``stream`` reads them."""
        w = getattr(self, role)
        return w if stream == "observation" else replace(w, x=self.x_cmd[role])


def save_session(path: Path, data: SessionData) -> None:
    """Store a session's windows as one NPZ (strings as unicode arrays, no pickles), atomically."""
    arrays: dict[str, np.ndarray] = {"level": data.level, "seconds": np.array(data.seconds),
                                     "row_rate_hz": np.array(data.row_rate_hz)}
    for role in SessionData.ROLES:
        ws = getattr(data, role)
        for f in fields(WindowSet):
            a = np.asarray(getattr(ws, f.name))
            arrays[f"{role}.{f.name}"] = a.astype(str) if a.dtype == object else a
        arrays[f"{role}.x_cmd"] = data.x_cmd[role]
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def load_session(path: Path) -> SessionData:
    """Inverse of ``save_session``."""
    with np.load(path, allow_pickle=False) as z:
        sets = {}
        for role in SessionData.ROLES:
            kw = {f.name: z[f"{role}.{f.name}"] for f in fields(WindowSet)}
            for name in ("point", "pattern"):
                kw[name] = kw[name].astype(object)
            sets[role] = WindowSet(**kw)
        return SessionData(**sets, level=z["level"], x_cmd={r: z[f"{r}.x_cmd"] for r in SessionData.ROLES},
                           seconds=float(z["seconds"]), row_rate_hz=float(z["row_rate_hz"]))


@dataclass(frozen=True)
class _Planned:
    """An injected window to make: its start frame, grid level (-1 off grid), block, injection."""

    start: int
    level: int
    block: int
    injection: Injection


def scored_starts(n_frames: int, first_frame: int) -> np.ndarray:
    """Non-overlapping window starts (stride 30 frames) from ``first_frame``."""
    return np.arange(first_frame, n_frames - WINDOW + 1, WINDOW, dtype=np.int64)


def nominal_to_si(point: str, joint: int, deg: float, gains: ServoGains) -> float:
    """The injected number for a nominal magnitude in degrees: rad, or for B the capstan torque
    whose static deviation against the servo is ``deg``."""
    rad = math.radians(deg)
    return torque_for_deviation(joint, rad, gains) if point == "B" else rad


def _injection(cfg: CampaignConfig, point: str, pattern: str, deg: float, start: int, rng: np.random.Generator,
               gains: ServoGains, rate: float, t0: float) -> Injection:
    joint = cfg.joint_of(pattern)
    end = window_end_time(start, rate, t0) if pattern == "ramp" else None
    return Injection(point, pattern, joint, nominal_to_si(point, joint, deg, gains), draw_onset(start, rng, rate, t0),
                     end=end, seed=int(rng.integers(2**31 - 1)))


def plan_injections(cfg: CampaignConfig, split: str, starts: np.ndarray, rng: np.random.Generator, gains: ServoGains,
                    points: Sequence[str], rate: float, t0: float = 0.0) -> list[_Planned]:
    """The injected windows of a session whose log has ``rate`` rows/s: test, one per block per
    configuration; train and validation, ``train_positives_per_window`` random configurations per
    scored window."""
    out: list[_Planned] = []
    if len(starts) == 0:
        return out
    grid = cfg.magnitudes_deg
    if split == "test":
        blocks = np.array_split(starts, min(cfg.positives_per_session, len(starts)))
        for b, block in enumerate(blocks):
            for point in points:
                for pattern in cfg.patterns:
                    for level, deg in enumerate(grid):
                        s = int(rng.choice(block))
                        out.append(_Planned(s, level, b, _injection(cfg, point, pattern, float(deg), s, rng, gains, rate, t0)))
        return out
    n_blocks = max(1, math.ceil(len(starts) / TRAIN_BLOCK_WINDOWS))
    lo, hi = math.log(cfg.magnitude_min_deg), math.log(cfg.magnitude_max_deg)
    for b, block in enumerate(np.array_split(starts, n_blocks)):
        for s in block.tolist():
            for _ in range(cfg.train_positives_per_window):
                point = points[int(rng.integers(len(points)))]
                pattern = cfg.patterns[int(rng.integers(len(cfg.patterns)))]
                deg = math.exp(rng.uniform(lo, hi))
                out.append(_Planned(s, -1, b, _injection(cfg, point, pattern, deg, s, rng, gains, rate, t0)))
    return out


def command_view(tel: Telemetry) -> Telemetry:
    """The command stream: the telemetry with its reported positions replaced by the desired ones."""
    return replace(tel, jpos=tel.jpos_d)


def _windows_both(tel: Telemetry, session: str, starts: np.ndarray, clean: Telemetry | None = None,
                  injection: Injection | None = None) -> tuple[WindowSet, np.ndarray]:
    """Observation windows (with realised deviation when ``clean``/``injection`` are given) and the
    command stream's ``x`` of the same windows."""
    obs = make_windows(tel, session, clean=clean, injection=injection, starts=starts)
    cmd = make_windows(command_view(tel), session, starts=starts).x
    return obs, cmd


def _assemble(clean: tuple[WindowSet, np.ndarray], parts: list[tuple[WindowSet, np.ndarray, WindowSet, np.ndarray, int]],
              empty: tuple[WindowSet, np.ndarray], seconds: float, rate: float) -> SessionData:
    if parts:
        inj = concat([p[0] for p in parts])
        inj_cmd = np.concatenate([p[1] for p in parts])
        twin_ = concat([p[2] for p in parts])
        twin_cmd = np.concatenate([p[3] for p in parts])
        level = np.array([p[4] for p in parts], np.int64)
    else:
        inj, inj_cmd, twin_, twin_cmd, level = empty[0], empty[1], empty[0], empty[1], np.zeros(0, np.int64)
    return SessionData(clean[0], inj, twin_, level, {"clean": clean[1], "injected": inj_cmd, "injected_clean": twin_cmd},
                       seconds, rate)


def simulate_session(cfg: CampaignConfig, spec: SessionSpec, params: TwinParams, threads: int | None = None) -> SessionData:
    """All windows of one twin session (see the module docstring for the design)."""
    t_begin = time.perf_counter()
    rng = spec.rng(cfg)
    commands = session_commands(spec, cfg.duration_s)
    rate = params.log_rate_hz if cfg.log_rate_hz is None else cfg.log_rate_hz
    full = run_trials(commands, [None], spec.load, params, threads=threads, torque_logging=cfg.torque_logging)[0]
    clean_log = resample_hold(full.clean, rate)
    n_frames = len(clean_log.time[::DECIMATION])
    starts = scored_starts(n_frames, int(math.ceil(cfg.scored_from_s * frame_rate(rate) - 1e-9)))
    clean_starts = starts if spec.split == "test" else np.arange(0, n_frames - WINDOW + 1, cfg.train_stride)
    clean = _windows_both(clean_log, spec.name, clean_starts)
    plan = plan_injections(cfg, spec.split, starts, rng, params.gains, cfg.points, rate)
    parts = []
    for b in sorted({p.block for p in plan}):
        todo = [p for p in plan if p.block == b]
        last = max(p.start for p in todo) + WINDOW - 1
        ticks = min(commands.n, int(math.ceil((last / frame_rate(rate) + TRUNCATION_MARGIN_S) * 1000.0)) + 1)
        cmds = Commands(commands.jpos_d[:ticks], f"{commands.source}[:{ticks}]")
        sim = [p for p in todo if p.injection.point != "C"]
        trials = run_trials(cmds, [p.injection for p in sim] or [None], spec.load, params, threads=threads,
                            torque_logging=cfg.torque_logging)
        base = trials[0]
        block_clean = resample_hold(base.clean, rate)
        attacked = {id(p): tr.attacked for p, tr in zip(sim, trials)}
        for p in todo:
            tel = attacked.get(id(p))
            if tel is None:  # C edits only the log: the clean run with the injection added to jpos
                tel = telemetry_from_run(base.clean_run, p.injection, cfg.torque_logging)
            s = np.array([p.start])
            obs, cmd = _windows_both(resample_hold(tel, rate), spec.name, s, block_clean, p.injection)
            obs_twin, cmd_twin = _windows_both(block_clean, spec.name, s)
            parts.append((obs, cmd, obs_twin, cmd_twin, p.level))
    empty = _windows_both(clean_log, spec.name, np.zeros(0, np.int64))
    return _assemble(clean, parts, empty, time.perf_counter() - t_begin, rate)


DATA_COLUMNS = ("jpos", "jpos_d", "tau", "tip")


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


def _read_log(path: str, cfg: CampaignConfig) -> Telemetry:
    from twin.dataset import read_log_cached

    tel = read_log_cached(path, columns=list(DATA_COLUMNS))
    if cfg.data_max_seconds is not None:
        tel = tel.take(tel.time < tel.time[0] + cfg.data_max_seconds)
    return tel


def data_session(cfg: CampaignConfig, spec: SessionSpec) -> SessionData:
    """Windows of one real-log session with C injected analytically, as the paper did: the
    pattern (twin.injection.Injection.joint_offsets) added to the reported jpos of the window's
    rows only; every other channel as recorded."""
    t_begin = time.perf_counter()
    rng = spec.rng(cfg)
    cleans, parts, empty, rates = [], [], None, []
    for path in spec.files:
        tel = _read_log(path, cfg)
        k, rate = DECIMATION, tel.rate_hz  # the log's own rate, from its timestamps
        rates.append(rate)
        n_frames = len(tel.time[::k])
        t0 = float(tel.time[0])
        starts = scored_starts(n_frames, int(math.ceil(cfg.scored_from_s * frame_rate(rate) - 1e-9)))
        clean_starts = starts if spec.split == "test" else np.arange(0, n_frames - WINDOW + 1, cfg.train_stride)
        cleans.append(_windows_both(tel, spec.name, clean_starts))
        empty = empty or _windows_both(tel, spec.name, np.zeros(0, np.int64))
        for p in plan_injections(cfg, spec.split, starts, rng, ServoGains(), ("C",), rate, t0):
            rows = tel.take(slice(k * p.start, k * (p.start + WINDOW - 1) + 1))
            attacked = replace(rows, jpos=rows.jpos + p.injection.joint_offsets(rows.time))
            obs, cmd = _windows_both(attacked, spec.name, np.array([0]), rows, p.injection)
            twin_obs, twin_cmd = _windows_both(rows, spec.name, np.array([0]))
            parts.append((obs, cmd, twin_obs, twin_cmd, p.level))
    clean = (concat([c[0] for c in cleans]), np.concatenate([c[1] for c in cleans]))
    assert empty is not None
    return _assemble(clean, parts, empty, time.perf_counter() - t_begin, _common_rate(rates, spec.name))


# ---------------------------------------------------------------------------------- evaluation


def _finite(x: Any) -> Any:
    """JSON-safe: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def on_realised(nominal: float | None, grid: np.ndarray, realised: np.ndarray) -> float | None:
    """A magnitude on the nominal grid (e.g. a floor) expressed on the realised axis: the
    realised medians interpolated at its fractional grid position, linearly in log (linearly
    when a neighbour is not positive); None stays None."""
    if nominal is None:
        return None
    pos = float(np.interp(math.log(nominal), np.log(grid), np.arange(len(grid))))
    i = min(int(math.floor(pos)), len(grid) - 1)
    frac = pos - i
    if frac <= 1e-12 or i == len(grid) - 1:
        return float(realised[i])
    a, b = float(realised[i]), float(realised[i + 1])
    if a > 0 and b > 0:
        return float(math.exp(math.log(a) + frac * (math.log(b) - math.log(a))))
    return a + frac * (b - a)


def _controls(det: Any, pos: WindowSet, pos_clean: WindowSet, neg: WindowSet, seed: int) -> dict[str, float]:
    """The three negative controls on the fitted detector ``det``."""
    attacked, clean = concat([pos, neg]), concat([pos_clean, neg])
    return {
        "zero_magnitude": zero_magnitude_auc(det, clean, attacked),
        "restored_channel": restored_channel_auc(det, clean, attacked),
        "shuffled_labels": shuffled_labels_auc(det.score(attacked), attacked.label, seed=seed),
    }


def _empty_row(point: str, pattern: str, joint: int, stream: str, detector: str, status: str, note: str) -> dict[str, Any]:
    return {
        "point": point, "pattern": pattern, "joint": joint, "stream": stream, "detector": detector,
        "status": status, "note": note, "magnitudes_deg": [], "auc": [], "auc_curve": [],
        "realised_deg_median": [], "realised_mm_median": [], "n_pos": [], "n_neg": 0,
        "floor_deg": None, "floor_mm": None, "floor_nominal_deg": None, "ci_deg": [None, None], "ci_none_fraction": None,
        "operating_points": {}, "operating_points_detail": {}, "controls": {},
    }


def evaluate_row(cfg: CampaignConfig, det: Any, point: str, pattern: str, stream: str, detector: str,
                 test: dict[str, WindowSet], level: np.ndarray, neg_scores: np.ndarray, pos_scores: np.ndarray,
                 row_rate_hz: float) -> dict[str, Any]:
    """One (point, pattern, stream, detector) row: curve, floor, CI, operating points, controls;
    decisions per hour follow the test logs' ``row_rate_hz``."""
    grid = cfg.magnitudes_deg
    pos, pos_clean, neg = test["injected"], test["injected_clean"], test["clean"]
    sel = (pos.point == point) & (pos.pattern == pattern) & (level >= 0)
    by_level = [np.flatnonzero(sel & (level == i)) for i in range(len(grid))]
    joint = cfg.joint_of(pattern)
    if any(len(ix) == 0 for ix in by_level):
        return _empty_row(point, pattern, joint, stream, detector, "no data", "a magnitude level has no injected test windows")
    p_scores = [pos_scores[ix] for ix in by_level]
    aucs = auc_curve(p_scores, neg_scores)
    r_deg = np.array([np.median(pos.deviation_deg[ix]) for ix in by_level])
    r_mm = np.array([np.median(pos.deviation_mm[ix]) for ix in by_level])
    f_nom = floor(grid, aucs, FLOOR_LEVEL)
    ci = bootstrap_floor_ci(grid, p_scores, [pos.session[ix] for ix in by_level], neg_scores, neg.session,
                            n_boot=cfg.n_boot, seed=cfg.seed)
    ops, detail = {}, {}
    for budget in cfg.budgets_per_hour:
        op = operating_point(neg_scores, neg.session, neg.t_start, grid, p_scores, budget, row_rate_hz)
        key = f"{budget:g}"
        if not op.estimable:
            ops[key] = "not estimable"
        else:
            f = on_realised(op.floor, grid, r_deg)
            ops[key] = "none" if f is None else f
        detail[key] = {
            "estimable": op.estimable, "reason": op.reason, "fpr": op.fpr, "n_clean": op.n_clean, "n_needed": op.n_needed,
            "threshold": op.threshold, "realised_fpr": op.realised_fpr,
            "detection_rate": None if op.detection_rate is None else list(op.detection_rate),
            "floor_deg": on_realised(op.floor, grid, r_deg), "floor_mm": on_realised(op.floor, grid, r_mm),
        }
    rows = np.flatnonzero(sel)
    controls = _controls(det, pos.take(rows), pos_clean.take(rows), neg, cfg.seed)
    return {
        "point": point, "pattern": pattern, "joint": joint, "stream": stream, "detector": detector,
        "status": "ok", "note": "" if point == "C" else "restored_channel keeps the attacked torques (exact for C only)",
        "magnitudes_deg": grid.tolist(), "auc": aucs.tolist(),
        "auc_curve": [[float(d), float(a)] for d, a in zip(r_deg, aucs)],
        "realised_deg_median": r_deg.tolist(), "realised_mm_median": r_mm.tolist(),
        "n_pos": [len(ix) for ix in by_level], "n_neg": len(neg),
        "floor_deg": on_realised(f_nom, grid, r_deg), "floor_mm": on_realised(f_nom, grid, r_mm), "floor_nominal_deg": f_nom,
        "ci_deg": [on_realised(ci.lo, grid, r_deg), on_realised(ci.hi, grid, r_deg)], "ci_none_fraction": ci.none_fraction,
        "operating_points": ops, "operating_points_detail": detail, "controls": controls,
    }


def make_detector(cfg: CampaignConfig, name: str) -> Any:
    """An unfitted detector of the campaign's configuration."""
    if name == "lstm":
        return LSTMDetector(hidden=cfg.lstm_hidden, layers=cfg.lstm_layers, max_epochs=cfg.lstm_epochs,
                            batch_size=cfg.lstm_batch_size, max_windows=cfg.lstm_max_windows,
                            max_seconds=cfg.lstm_max_seconds, seed=cfg.seed, threads=1)
    if name == "torque_motion":
        return TorqueMotion()
    if name == "tracking":
        return Tracking(max_lead=cfg.tracking_max_lead)
    raise ValueError(f"no window-scale detector {name!r}")


def _load_detector(name: str, path: Path) -> Any:
    return {"lstm": LSTMDetector, "torque_motion": TorqueMotion, "tracking": Tracking}[name].load(path)


# ------------------------------------------------------------------------------------- runner


@dataclass
class _Stages:
    """Where a campaign's stage files live, and what this run loaded rather than computed."""

    root: Path
    resumed: list[str] = field(default_factory=list)
    computed: list[str] = field(default_factory=list)

    def session(self, spec: SessionSpec) -> Path:
        return self.root / "sessions" / spec.split / f"{spec.name.replace('/', '__')}.npz"

    def model(self, stream: str, detector: str) -> Path:
        return self.root / "models" / f"{stream}-{detector}{_MODEL_SUFFIX[detector]}"

    def result(self, stream: str, detector: str) -> Path:
        return self.root / "results" / f"{stream}-{detector}.json"


def _split_sets(data: list[tuple[SessionSpec, SessionData]], split: str, stream: str) -> dict[str, Any]:
    items = [d for s, d in data if s.split == split]
    if not items:
        return {}
    out: dict[str, Any] = {role: concat([d.view(role, stream) for d in items]) for role in SessionData.ROLES}
    out["level"] = np.concatenate([d.level for d in items])
    out["row_rate_hz"] = _common_rate([d.row_rate_hz for d in items], f"the {split} split")
    return out


#: Relative spread of row rates that still counts as one rate (stamp jitter of real logs).
RATE_SPREAD = 0.01


def _common_rate(rates: Sequence[float], what: str) -> float:
    """The one row rate (rows/s) of logs evaluated together; different rates are an error,
    because windows and decisions per hour are counted in rows."""
    r = np.asarray(rates, float)
    if len(r) == 0:
        raise ValueError(f"{what}: no logs")
    if r.max() - r.min() > RATE_SPREAD * r.max():
        raise ValueError(f"{what}: logs at different row rates ({', '.join(f'{x:.2f}' for x in r)} rows/s); "
                         "evaluate logs of one rate together")
    return float(r.mean())


#: Sources whose text decides the campaign's numbers (fingerprinted into the key).
CODE_FILES: tuple[str, ...] = ("twin/*.py", "detectors/*.py", "models/*.xml", "experiments/campaign.py")


def code_fingerprint() -> str:
    """Hash of the sources the numbers depend on (the twin, the detectors, the model, this
    module), so stage files computed by other code are never reused."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for pattern in CODE_FILES:
        for f in sorted(root.glob(pattern)):
            h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def _provenance(data: str | Path | None, specs: list[SessionSpec], params: TwinParams) -> dict[str, Any]:
    code = code_fingerprint()
    if data is None:
        return {"code": code, "twin_params": json.loads(params.to_json())}
    files = sorted({f for s in specs for f in s.files})
    return {"code": code, "logs": [[f, Path(f).stat().st_size, Path(f).stat().st_mtime_ns] for f in files]}


def run_campaign(
    cfg: CampaignConfig,
    out: str | Path,
    data: str | Path | None = None,
    threads: int | None = None,
    params: TwinParams | None = None,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) a campaign; returns the report (rows, controls, config, timings).

    ``data``: a folder of real 252-column logs to use as the benign sessions (point C only,
    injected analytically); otherwise the twin simulates every session with ``params``
    (default TwinParams.default()). Stage files go under ``<out>/<key>/``.
    """
    say = log or (lambda _msg: None)
    t_run = time.perf_counter()
    params = params or TwinParams.default()
    specs = twin_sessions(cfg) if data is None else data_sessions(data, cfg)
    points = tuple(cfg.points) if data is None else ("C",)
    key = config_key(cfg, _provenance(data, specs, params))
    stages = _Stages(Path(out) / key)
    write_text(stages.root / "config.json", json.dumps({"key": key, "campaign_version": CAMPAIGN_VERSION,
                                                          "config": cfg.to_dict()}, indent=1) + "\n")
    # -- data --
    sessions: list[tuple[SessionSpec, SessionData]] = []
    gen_seconds = dict.fromkeys(SPLITS, 0.0)
    for spec in specs:
        path = stages.session(spec)
        if path.is_file():
            sd = load_session(path)
            stages.resumed.append(f"session {spec.name}")
        else:
            say(f"simulating {spec.name}" if data is None else f"reading {spec.name}")
            sd = simulate_session(cfg, spec, params, threads) if data is None else data_session(cfg, spec)
            save_session(path, sd)
            stages.computed.append(f"session {spec.name}")
        gen_seconds[spec.split] += sd.seconds
        sessions.append((spec, sd))
    # -- detectors per stream --
    results: dict[tuple[str, str], dict[str, Any]] = {}
    for stream in cfg.streams:
        train = _split_sets(sessions, "train", stream)
        val = _split_sets(sessions, "validation", stream)
        test = _split_sets(sessions, "test", stream)
        for name in cfg.detectors:
            rpath = stages.result(stream, name)
            if rpath.is_file():
                results[(stream, name)] = json.loads(rpath.read_text())
                stages.resumed.append(f"results {stream}/{name}")
                continue
            say(f"{stream} / {name}")
            results[(stream, name)] = _evaluate_detector(cfg, stages, stream, name, train, val, test, points)
            write_text(rpath, json.dumps(_finite(results[(stream, name)]), indent=1) + "\n")
            stages.computed.append(f"results {stream}/{name}")
            results[(stream, name)] = json.loads(rpath.read_text())
    report = _report(cfg, key, stages, sessions, results, gen_seconds, points, data, time.perf_counter() - t_run)
    write_text(stages.root / "report.json", json.dumps(report, indent=1) + "\n")
    return report


def _evaluate_detector(cfg: CampaignConfig, stages: _Stages, stream: str, name: str, train: dict[str, Any],
                       val: dict[str, Any], test: dict[str, Any], points: Sequence[str]) -> dict[str, Any]:
    """Fit (or load) one detector on one stream, score the test sessions, evaluate every row."""
    pairs = [(p, q) for p in points for q in cfg.patterns]
    if name == "slow_path":
        note = ("not run: the slow path is session-scale (chunk means over hours of a session); these sessions are "
                f"{cfg.duration_s:g} s and the twin's hour-scale session generator is not part of this campaign")
        return {"rows": [_empty_row(p, q, cfg.joint_of(q), stream, name, "not run", note) for p, q in pairs],
                "fit_seconds": None, "score_seconds": None, "lstm_train_seconds": None, "pooled_controls": {}}
    if name == "tracking" and stream == "command":
        note = "not applicable: on the command stream the tracking error would compare jpos_d with itself"
        return {"rows": [_empty_row(p, q, cfg.joint_of(q), stream, name, "not applicable", note) for p, q in pairs],
                "fit_seconds": None, "score_seconds": None, "lstm_train_seconds": None, "pooled_controls": {}}
    mpath = stages.model(stream, name)
    t0 = time.perf_counter()
    if mpath.is_file():
        det = _load_detector(name, mpath)
        stages.resumed.append(f"model {stream}/{name}")
        fit_seconds = None
    else:
        fit_on = concat([train["clean"], train["injected"]]) if name == "lstm" else train["clean"]
        det = make_detector(cfg, name).fit(fit_on)
        fit_seconds = time.perf_counter() - t0
        det.save(mpath)
        stages.computed.append(f"model {stream}/{name}")
    t1 = time.perf_counter()
    neg_scores = det.score(test["clean"])
    pos_scores = det.score(test["injected"])
    score_seconds = time.perf_counter() - t1
    rate = test["row_rate_hz"]
    rows = [evaluate_row(cfg, det, p, q, stream, name, test, test["level"], neg_scores, pos_scores, rate) for p, q in pairs]
    pooled = {}
    for p in points:
        sel = np.flatnonzero((test["injected"].point == p) & (test["level"] >= 0))
        if len(sel):
            c = _controls(det, test["injected"].take(sel), test["injected_clean"].take(sel), test["clean"], cfg.seed)
            pooled[p] = {**c, "n_pos": len(sel), "n_neg": len(test["clean"]), "auc": auc(pos_scores[sel], neg_scores)}
    diag = None
    if val and len(val["injected"]) and len(val["clean"]):
        w = concat([val["clean"], val["injected"]])
        diag = labelled_auc(det.score(w), w.label)
    return {
        "rows": rows,
        "fit_seconds": fit_seconds,
        "score_seconds": score_seconds,
        "evaluate_seconds": time.perf_counter() - t1,
        "lstm_train_seconds": getattr(det, "train_seconds_", None),
        "lstm_epochs": getattr(det, "epochs_", None),
        "n_train_windows": int(len(train["clean"]) + (len(train["injected"]) if name == "lstm" else 0)),
        "validation_auc_diagnostic": diag,
        "pooled_controls": pooled,
    }


def _report(cfg: CampaignConfig, key: str, stages: _Stages, sessions: list[tuple[SessionSpec, SessionData]],
            results: dict[tuple[str, str], dict[str, Any]], gen_seconds: dict[str, float], points: Sequence[str],
            data: str | Path | None, wall: float) -> dict[str, Any]:
    rows = [r for res in results.values() for r in res["rows"]]
    head = None
    for det in ("lstm", "torque_motion", "tracking"):
        pooled = results.get(("observation", det), {}).get("pooled_controls", {})
        if "C" in pooled:
            head = (det, pooled["C"])
            break
    controls: dict[str, Any] = {"zero_magnitude": None, "restored_channel": None, "shuffled_labels": None}
    if head is not None:
        controls = {
            **{k: head[1][k] for k in ("zero_magnitude", "restored_channel", "shuffled_labels")},
            "detector": head[0], "stream": "observation", "point": "C", "patterns": list(cfg.patterns),
            "n_pos": head[1]["n_pos"], "n_neg": head[1]["n_neg"], "attacked_auc": head[1]["auc"],
        }
    controls["by_detector"] = {f"{s}/{d}": res.get("pooled_controls", {}) for (s, d), res in results.items()}
    counts = {split: sum(1 for s, _ in sessions if s.split == split) for split in SPLITS}
    windows = {split: {"clean": sum(len(d.clean) for s, d in sessions if s.split == split),
                       "injected": sum(len(d.injected) for s, d in sessions if s.split == split)} for split in SPLITS}
    timings = {
        "data_generation_s": sum(gen_seconds.values()),
        "data_generation_by_split_s": gen_seconds,
        "training_s": {f"{s}/{d}": r.get("fit_seconds") for (s, d), r in results.items()},
        "lstm_train_seconds": {s: r.get("lstm_train_seconds") for (s, d), r in results.items() if d == "lstm"},
        "scoring_s": {f"{s}/{d}": r.get("score_seconds") for (s, d), r in results.items()},
        "evaluation_s": {f"{s}/{d}": r.get("evaluate_seconds") for (s, d), r in results.items()},
        "this_run_wall_s": wall,
        "note": "stage times are as recorded when each stage was computed (a resumed stage keeps its original time)",
    }
    return _finite({
        "key": key,
        "campaign_version": CAMPAIGN_VERSION,
        "config": cfg.to_dict(),
        "source": "twin" if data is None else f"logs under {data}",
        "points_evaluated": list(points),
        "points_note": ("" if data is None else "real logs: only C (observation path) is evaluated, injected analytically "
                        "into jpos; A, B and C-loop need the twin to propagate through servo and cables"),
        "sessions": {split: [s.name for s, _ in sessions if s.split == split] for split in SPLITS},
        "session_counts": counts,
        "windows": windows,
        "rows": rows,
        "controls": controls,
        "detector_info": {f"{s}/{d}": {k: r.get(k) for k in ("lstm_epochs", "n_train_windows", "validation_auc_diagnostic")}
                          for (s, d), r in results.items()},
        "timings": timings,
        "resumed": list(stages.resumed),
        "computed": list(stages.computed),
        "output": str(stages.root),
    })


# --------------------------------------------------------------------------------------- table


def _cell(row: dict[str, Any]) -> str:
    if row["status"] != "ok":
        return {"not run": "not run", "not applicable": "n/a"}.get(row["status"], row["status"])
    if row["floor_deg"] is None:
        return "none"
    mm = "?" if row["floor_mm"] is None else f"{row['floor_mm']:.3g}"
    return f"{row['floor_deg']:.3g}° / {mm} mm"


def _op_cell(row: dict[str, Any]) -> str:
    if row["status"] != "ok":
        return _cell(row)
    parts = []
    for budget, v in row["operating_points"].items():
        parts.append(f"{budget}:{'n/e' if v == 'not estimable' else ('none' if v == 'none' else f'{v:.3g}°')}")
    return " ".join(parts)


def _table(title: str, header: list[str], body: list[list[str]]) -> str:
    width = [max(len(r[i]) for r in [header, *body]) for i in range(len(header))]
    line = lambda r: "  ".join(c.ljust(w) for c, w in zip(r, width))  # noqa: E731
    return "\n".join([title, line(header), "  ".join("-" * w for w in width), *(line(r) for r in body)])


def format_table(report: dict[str, Any]) -> str:
    """The paper-style tables: per stream, rows point x pattern, columns detectors, cells the
    floor in deg of realised reported deviation / mm at the tip; then the operating points."""
    cfg = report["config"]
    rows = report["rows"]
    out = []
    dets = [d for d in cfg["detectors"]]
    for stream in cfg["streams"]:
        body, ops = [], []
        for point in report["points_evaluated"]:
            for pattern in cfg["patterns"]:
                cells, opc = [point, pattern], [point, pattern]
                for d in dets:
                    r = next((r for r in rows if (r["stream"], r["detector"], r["point"], r["pattern"]) ==
                              (stream, d, point, pattern)), None)
                    cells.append("-" if r is None else _cell(r))
                    if d != "slow_path":
                        opc.append("-" if r is None else _op_cell(r))
                body.append(cells)
                ops.append(opc)
        out.append(_table(f"Detection floors, {stream} stream (AUC >= {FLOOR_LEVEL:g}; realised reported deviation / tip mm)",
                          ["point", "pattern", *dets], body))
        out.append(_table(f"Operating points, {stream} stream (floor at budget alarms/h; n/e = not estimable)",
                          ["point", "pattern", *[d for d in dets if d != "slow_path"]], ops))
    c = report["controls"]
    if c.get("zero_magnitude") is not None:
        out.append(
            f"Negative controls ({c['detector']}, {c['stream']} stream, point C, patterns pooled, {c['n_pos']} injected vs "
            f"{c['n_neg']} clean test windows; attacked AUC {c['attacked_auc']:.3f}): zero magnitude "
            f"{c['zero_magnitude']:.3f}, restored channel {c['restored_channel']:.3f}, shuffled labels {c['shuffled_labels']:.3f}"
        )
    t = report["timings"]
    out.append(f"Data generation {t['data_generation_s']:.1f} s; this run {t['this_run_wall_s']:.1f} s wall; "
               f"{len(report['resumed'])} stage(s) resumed from {report['output']}")
    return "\n\n".join(out)
