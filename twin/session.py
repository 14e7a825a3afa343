"""Session-scale runs: hours of one load condition, streamed hour by hour to disk, resumable.

Like the public ``record_3_time_decay_{idle,unloaded,500gload}`` folders, a session is written
as hourly 252-column logs ``<stem>_h0.csv`` .. ``_h5.csv``. Memory stays bounded: the twin
runs in chunks (``chunk_s``), each chunk's telemetry is resampled to the log rate and appended
to the hour's log, and only running sums are kept. After each hour a checkpoint (physics
state, cable creep, last command, hourly points) is written atomically, so an interrupted
session resumes at the first unfinished hour and reproduces the same numbers.

Hourly points (the slow path's input) are the hour's means of e1 = external encoder J1 minus
reported J1 (rad) and d = mpos[roll] - mpos[jaw_1] (motor rad, the tool-motor pair of gold
indices 4 and 6), and the within-hour SD of d.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twin.atomic import atomic_path, write_text
from twin.commands import Commands, hold, sweep, teleop
from twin.kinematics import HOME
from twin.logformat import LogWriter
from twin.model import Twin
from twin.params import LOADS, TwinParams
from twin.replay import SETTLE_S, run_batched
from twin.telemetry import creep_feature, pair_feature, resample_hold
from twin.timebase import seconds, ticks, twin_log_rate
from twin.trial import telemetry_from_run

SESSION_VERSION = 1
GENERATORS: dict[str, Callable[..., Commands]] = {"sweep": sweep, "teleop": teleop}
#: Generator seeds per session seed: hour h of session seed s draws its commands with seed s * SEEDS_PER_SESSION + h.
SEEDS_PER_SESSION = 1000


@dataclass(frozen=True)
class SessionConfig:
    """What one session simulates (times in s, rate in Hz)."""

    load: str = "500g"
    hours: int = 6
    hour_s: float = 3600.0
    chunk_s: float = 60.0
    #: rows per second of the hourly logs; None: the twin's own (TwinParams.log_rate_hz)
    log_rate_hz: float | None = None
    commands: str = "sweep"  #: sweep or teleop (``idle`` always holds still)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.load not in LOADS:
            raise ValueError(f"unknown load {self.load!r}: expected one of {', '.join(LOADS)}")
        if self.commands not in GENERATORS:
            raise ValueError(f"session commands {self.commands!r}: expected one of {', '.join(GENERATORS)}")
        if self.hours < 1 or self.hour_s <= 0 or self.chunk_s <= 0:
            raise ValueError("session needs hours >= 1, hour_s > 0 and chunk_s > 0")
        if abs(self.hour_s / self.chunk_s - round(self.hour_s / self.chunk_s)) > 1e-9:
            raise ValueError(f"chunk_s {self.chunk_s} must divide hour_s {self.hour_s}")

    @property
    def stem(self) -> str:
        """File stem, like the public folders' (``twin_time_decay_500gload``)."""
        return f"twin_time_decay_{self.load}{'load' if self.load == '500g' else ''}"


def _key(config: SessionConfig, params: TwinParams) -> str:
    text = json.dumps({"v": SESSION_VERSION, "config": dataclasses.asdict(config), "params": params.to_json()},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _hour_commands(config: SessionConfig, hour: int, start: np.ndarray) -> Commands:
    if LOADS[config.load][1]:
        return hold(config.hour_s, start)
    return GENERATORS[config.commands](config.hour_s, seed=config.seed * SEEDS_PER_SESSION + hour, start=start)


@dataclass(frozen=True)
class HourPoint:
    """One hour's slow-path point."""

    hour: int
    e1: float  #: mean external-encoder minus reported J1, rad
    d: float  #: mean mpos[roll] - mpos[jaw_1], motor rad
    d_sd: float  #: within-hour SD of d, motor rad
    rows: int


def run_session(
    config: SessionConfig,
    out_dir: str | Path,
    params: TwinParams | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> dict:
    """Simulate (or resume) a session; returns the summary also written as ``<stem>_points.json``.

    ``progress`` is called with (hour, simulated seconds done in that hour).
    """
    params = params or TwinParams.default()
    rate = twin_log_rate(params.log_rate_hz, config.log_rate_hz)  # checked: rows/s in (0, 1 kHz]
    if config.log_rate_hz is None:  # the twin's own row rate, recorded with its parameters
        config = dataclasses.replace(config, log_rate_hz=rate)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    key = _key(config, params)
    checkpoint = out / f"{config.stem}.checkpoint.npz"
    twin = Twin(config.load, params, servo_in_engine=True)
    hour0, state, creep, pose, points = 0, None, np.zeros(7), HOME.copy(), []
    delay = params.gains.setpoint_delay_ticks
    history = None  # the last logged desired poses, which a delayed servo still acts on
    if checkpoint.exists():
        saved = np.load(checkpoint, allow_pickle=False)
        if str(saved["key"]) != key:
            raise ValueError(f"{checkpoint}: written for a different session config or twin parameters; "
                             "use another output folder or delete it")
        hour0, state, creep, pose = int(saved["next_hour"]), saved["state"], saved["creep"], saved["pose"]
        history = saved["history"]
        points = [HourPoint(**p) for p in json.loads(str(saved["points"]))]
    started = time.perf_counter()
    n_chunk = ticks(config.chunk_s)
    for hour in range(hour0, config.hours):
        commands = _hour_commands(config, hour, pose)
        sums = np.zeros(4)  # e1 sum, d sum, d^2 sum, rows
        with LogWriter(out / f"{config.stem}_h{hour}.csv") as log:
            for k in range(0, commands.n, n_chunk):
                chunk = Commands(commands.jpos_d[k : k + n_chunk], commands.source)
                first = state is None
                run = run_batched(twin, [(chunk, None)], threads=1, settle_s=SETTLE_S if first else 0.0,
                                  start=None if first else [(state, creep)], history=None if first else [history])[0]
                history = (chunk.jpos_d if first else np.vstack([history, chunk.jpos_d]))[-(delay + 1):]
                state, creep = run.final_state, run.creep
                tel = telemetry_from_run(run)
                tel = dataclasses.replace(tel, time=tel.time + hour * config.hour_s + seconds(k))
                logged = resample_hold(tel, config.log_rate_hz, origin=0.0)
                log.append(logged)
                e1, d = creep_feature(logged), pair_feature(logged)
                sums += [e1.sum(), d.sum(), (d**2).sum(), len(d)]
                if progress is not None:
                    progress(hour, seconds(k + chunk.n))
        pose = commands.jpos_d[-1]
        mean_d = sums[1] / sums[3]
        points.append(HourPoint(hour, float(sums[0] / sums[3]), float(mean_d),
                                float(np.sqrt(max(sums[2] / sums[3] - mean_d**2, 0.0))), int(sums[3])))
        with atomic_path(checkpoint) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, key=key, next_hour=hour + 1, state=state, creep=creep, pose=pose, history=history,
                     points=json.dumps([dataclasses.asdict(p) for p in points]))
    summary = {"config": dataclasses.asdict(config), "key": key, "creep_m": [float(c) for c in creep],
               "points": [dataclasses.asdict(p) for p in points],
               "e1_drift_deg": float(np.degrees(points[-1].e1 - points[0].e1)),
               "d_drift_counts": float((points[-1].d - points[0].d) * 4000 / (2 * np.pi)),
               "wall_s_this_run": time.perf_counter() - started,
               "files": [f"{config.stem}_h{h}.csv" for h in range(config.hours)]}
    write_text(out / f"{config.stem}_points.json", json.dumps(summary, indent=2))
    return summary
