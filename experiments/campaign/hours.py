"""Clean procedure hours: the decisions on which alarm budgets are set and measured.

The two clean-hours splits (``calibration``: thresholds; ``measurement``: false-alarm rates)
hold at least ``cfg.hours_of(split)`` hours of clean twin telemetry each, on DIFFERENT long
sessions ("lanes"), each lane its own seed: a threshold is measured on procedures it was not set
on. Every lane has the same length (``lane_plan``: a whole number of ``clean_segment_s`` command
segments; ``clean_stream_s`` long when that is set, else the calibration hours over
``clean_lanes``), so both splits cover the same spread of time since a lane's start; each split
has as many lanes as its hours need, rounded up to a whole cycle of the conditions, and its lane
j runs load ``loads[j % len]`` with generator ``generators[(j // len(loads)) % len]``, so both
splits hold the same mix of procedures. A lane's commands are generated ``clean_segment_s`` at a
time, each segment from its own seed starting at the last one's final pose (its first
``scored_from_s`` and any window crossing a segment boundary are not scored, as at the start of
a session). Lanes are simulated ``clean_chunk_s`` at a time through the batched engine, every lane
of one load in the same call, each chunk continued from the previous chunk's physics state, cable
creep and desired-pose history. Each chunk is resampled to the log rate and cut into consecutive
non-overlapping windows (30 frames, every 5th row), each a separate decision; windows are written
per (load, chunk) as float32 NPZ files (observation and command streams, and every row of each
window with the three before it for the full-rate detectors: ``rows``, detectors.rows.row_blocks)
and read back one file at a time for scoring, so memory stays bounded by a chunk. In autonomous mode (``cfg.mode``) the
lanes' commands are the task-level controller's path (twin.autonomous), its state carried from
chunk to chunk with the physics.

Clusters (``hour_clusters``): a decision's cluster for the alarm budgets' cluster bootstrap
(detectors.evaluation.cluster_rate_ci) is its lane's command segment (one generated procedure
piece, its own seed), resampled within its lane's condition (generator/load).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from detectors.evaluation import Clusters
from detectors.rows import LEAD, row_blocks, row_channels
from detectors.windows import WINDOW, WindowSet, window_set
from experiments.campaign.config import HOUR_SPLITS, CampaignConfig
from experiments.campaign.sessions import session_commands, twin_rate, windows_both
from experiments.records import HoursCount
from twin.atomic import atomic_path, write_text
from twin.autonomous import AutoState, run_continued
from twin.commands import Commands
from twin.model import Twin
from twin.params import LOADS, TwinParams
from twin.replay import SETTLE_S, RawRun, run_batched
from twin.session import SEEDS_PER_SESSION
from twin.telemetry import Telemetry
from twin.timebase import TICKS_PER_S, WINDOW_ROWS, decisions_per_hour, window_seconds
from twin.timebase import ticks as tick_count
from twin.trial import sampled_velocities, telemetry_from_run

MANIFEST = "manifest.json"
TIMING = "timing.json"  #: run metadata of the stage, apart from its results (manifest and chunks)


@dataclass(frozen=True)
class Lane:
    """One long clean session, all of it in one split (calibration or measurement)."""

    index: int
    load: str
    generator: str
    seed: int
    seconds: float
    split: str

    @property
    def name(self) -> str:
        return f"lane{self.index}-{self.generator}-{self.load}"

    @property
    def condition(self) -> str:
        """``generator/load``: the procedure type the lane runs."""
        return f"{self.generator}/{self.load}"

    def to_json(self) -> dict[str, Any]:
        """The manifest's JSON of this lane (dataclasses.asdict)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Lane:
        """Inverse of ``to_json``."""
        return cls(d["index"], d["load"], d["generator"], d["seed"], d["seconds"], d["split"])


@dataclass(frozen=True)
class HoursManifest:
    """A finished clean-hours folder's contents: its chunk files in scoring order, the decisions
    per split, the row rate (rows/s), decisions per hour, the hours per split, the lanes, the
    command segment's length (s) and the continuous stream's (s; None: a segment)."""

    files: list[str]
    decisions: dict[str, int]
    row_rate_hz: float
    decisions_per_hour: float
    hours: dict[str, float]
    lanes: list[Lane]
    segment_s: float
    stream_s: float | None

    def to_json(self) -> dict[str, Any]:
        """``manifest.json`` as written (key for key)."""
        return {"files": list(self.files), "decisions": dict(self.decisions), "row_rate_hz": self.row_rate_hz,
                "decisions_per_hour": self.decisions_per_hour, "hours": dict(self.hours),
                "lanes": [ln.to_json() for ln in self.lanes], "segment_s": self.segment_s, "stream_s": self.stream_s}

    @classmethod
    def from_json(cls, d: dict[str, Any], where: str = MANIFEST) -> HoursManifest:
        """Inverse of ``to_json`` (ValueError naming ``where`` and the field for a malformed one)."""
        try:
            return cls(list(d["files"]), dict(d["decisions"]), float(d["row_rate_hz"]), float(d["decisions_per_hour"]),
                       dict(d["hours"]), [Lane.from_json(ln) for ln in d["lanes"]], float(d["segment_s"]),
                       None if d["stream_s"] is None else float(d["stream_s"]))
        except KeyError as exc:
            raise ValueError(f"{where}: no field {exc}") from None

    def conditions(self) -> dict[str, str]:
        """Lane name -> its condition (``generator/load``)."""
        return {ln.name: ln.condition for ln in self.lanes}

    def count(self) -> HoursCount:
        """The decisions and hours a report states (experiments.records.HoursCount)."""
        return HoursCount(dict(self.decisions), dict(self.hours), self.row_rate_hz, self.decisions_per_hour)


@dataclass(frozen=True)
class LoadTiming:
    """One load's share of the clean hours: ticks stepped and wall time (s) when it was simulated."""

    ticks: int
    seconds: float


@dataclass(frozen=True)
class HoursTiming:
    """``timing.json``, the clean-hours stage's run record (apart from its results): the stage's
    wall time (s) in the run that finished it, the ticks stepped, each load's and the loads that run
    found already done."""

    seconds: float
    ticks: int
    loads: dict[str, LoadTiming]
    resumed_loads: list[str]

    def to_json(self) -> dict[str, Any]:
        return {"seconds": self.seconds, "ticks": self.ticks,
                "loads": {ld: {"ticks": t.ticks, "seconds": t.seconds} for ld, t in self.loads.items()},
                "resumed_loads": list(self.resumed_loads)}

    @classmethod
    def from_json(cls, d: dict[str, Any], where: str = TIMING) -> HoursTiming:
        try:
            return cls(d["seconds"], int(d["ticks"]), {ld: LoadTiming(int(t["ticks"]), t["seconds"])
                                                       for ld, t in d["loads"].items()}, list(d["resumed_loads"]))
        except KeyError as exc:
            raise ValueError(f"{where}: no field {exc}") from None

    @property
    def computed_ticks(self) -> int:
        """Ticks of the loads simulated in the run that finished the stage (not found done)."""
        return self.ticks - sum(t.ticks for ld, t in self.loads.items() if ld in self.resumed_loads)


def lane_plan(cfg: CampaignConfig) -> tuple[int, dict[str, int]]:
    """(command segments per lane, lanes per split) of the clean hours. A lane is
    ``clean_stream_s`` long when that is set, else long enough for the calibration hours (the
    measurement hours when there are none) in ``clean_lanes`` lanes; each split has as many lanes
    as its hours need, rounded up to a multiple of the conditions cycled (loads x generators; at
    most ``clean_lanes``), so each split holds every condition in equal shares when
    ``clean_lanes`` is a multiple of them."""
    seg = cfg.clean_segment_s
    hours = {s: cfg.hours_of(s) for s in HOUR_SPLITS}
    if cfg.clean_stream_s is not None:
        per_lane = int(round(cfg.clean_stream_s / seg))
    else:
        base = hours[HOUR_SPLITS[0]] or hours[HOUR_SPLITS[1]]
        per_lane = max(1, math.ceil(base * 3600.0 / cfg.clean_lanes / seg - 1e-9))
    cycle = max(1, min(cfg.clean_lanes, len(cfg.loads) * len(cfg.generators)))
    lanes = {s: cycle * math.ceil(math.ceil(h * 3600.0 / (per_lane * seg) - 1e-9) / cycle) for s, h in hours.items()}
    return per_lane, lanes


def hour_lanes(cfg: CampaignConfig) -> list[Lane]:
    """The clean-hours lanes (``lane_plan``): first the calibration split's, then the measurement
    split's, each split cycling the conditions from its first lane, every lane its own seed."""
    per_lane, counts = lane_plan(cfg)
    out = []
    for split in HOUR_SPLITS:
        for j in range(counts[split]):
            i = len(out)
            load = cfg.loads[j % len(cfg.loads)]
            gen = "hold" if LOADS[load][1] else cfg.generators[(j // len(cfg.loads)) % len(cfg.generators)]
            out.append(Lane(i, load, gen, 1_000_003 + 7919 * i + cfg.seed, per_lane * cfg.clean_segment_s, split))
    return out


def _cat(a: Telemetry | None, b: Telemetry) -> Telemetry:
    if a is None or len(a) == 0:
        return b
    return Telemetry(**{f.name: np.concatenate([getattr(a, f.name), getattr(b, f.name)]) for f in fields(Telemetry)})


@dataclass
class _LaneState:
    lane: Lane
    commands: Commands | None = None  #: the present segment's commands
    segment: int = -1
    state: tuple[np.ndarray, np.ndarray] | None = None
    history: np.ndarray | None = None
    buffer: Telemetry | None = None  #: logged rows not yet cut into windows, frame-aligned
    buffer_row0: int = 0  #: the buffer's first row (global row index of the lane's log)
    pose: np.ndarray | None = None
    auto: AutoState | None = None  #: autonomous mode: physics and controller state at the chunk's end
    tail: np.ndarray | None = None  #: the last ``LEAD`` rows' full-rate channels of the rows cut so far


def logged_rows(run: RawRun, tick0: int, rate: float, torque_logging: str) -> Telemetry:
    """The clean log rows (origin 0, ``rate`` rows/s) of a run that starts ``tick0`` ticks into
    its lane: the run's ticks the rows hold (resample_hold's rule) are picked first and only they
    go through twin.trial.telemetry_from_run, so the tip's kinematics runs on the rows, not on every
    tick. Every per-sample field equals resample_hold(telemetry_from_run(run)), mvel and jvel (a
    first difference over 1 kHz ticks) through twin.trial.sampled_velocities."""
    t = run.time + tick0 / TICKS_PER_S
    k0 = int(np.ceil(t[0] * rate - 1e-6))
    k1 = int(np.ceil((t[-1] + 1e-3) * rate - 1e-6)) - 1
    idx = np.clip(np.searchsorted(t, np.arange(k0, k1 + 1) / rate + 1e-9, side="right") - 1, 0, len(t) - 1)
    rows = dataclasses.replace(run.take(idx), time=t[idx], final_state=None)
    tel = telemetry_from_run(rows, None, torque_logging)
    mvel, jvel = sampled_velocities(run, idx)
    return dataclasses.replace(tel, mvel=mvel, jvel=jvel)


def _scored(t_start: np.ndarray, cfg: CampaignConfig, rate: float) -> np.ndarray:
    """Windows that neither start within ``scored_from_s`` of a segment start nor cross one."""
    seg = cfg.clean_segment_s
    t_end = t_start + window_seconds(rate)
    same = np.floor(t_start / seg + 1e-9) == np.floor((t_end - 1e-6) / seg + 1e-9)
    return same & (np.mod(t_start + 1e-9, seg) >= cfg.scored_from_s)


@dataclass
class LoadHours:
    """One load's clean hours, as a job returns them: its chunk files' names in order, the
    arrays of those not yet written (``chunks``, empty when the job wrote them itself), the
    decisions per split, the ticks it stepped and its wall time (s)."""

    load: str
    files: list[str]
    chunks: list[dict[str, np.ndarray]]
    decisions: dict[str, int]
    ticks: int
    seconds: float


def simulate_load(cfg: CampaignConfig, params: TwinParams, load: str, threads: int | None = None,
                  root: Path | None = None, progress: Callable[[float], None] | None = None) -> LoadHours:
    """Simulate every lane of ``load`` (one batched call per chunk, all its lanes together) and
    cut its windows: an executor's job. With ``root`` each chunk file is written there as it is
    made (in this process); without, the arrays come back in ``LoadHours.chunks`` for the caller
    to write (a worker process or a Ray task). ``progress`` gets simulated lane-seconds done."""
    t0 = time.perf_counter()
    rate = twin_rate(cfg, params)
    rows_per_window = WINDOW_ROWS
    seg_ticks = tick_count(cfg.clean_segment_s)
    chunk_ticks = tick_count(cfg.clean_chunk_s)
    delay = params.gains.setpoint_delay_ticks
    out = LoadHours(load, [], [], {s: 0 for s in HOUR_SPLITS}, 0, 0.0)
    twin = Twin(load, params, servo_in_engine=True)
    states = [_LaneState(ln) for ln in hour_lanes(cfg) if ln.load == load]
    n_chunks = max(int(round(ls.lane.seconds / cfg.clean_chunk_s)) for ls in states)
    for c in range(n_chunks):
        active = [ls for ls in states if c * cfg.clean_chunk_s < ls.lane.seconds - 1e-9]
        tick0 = c * chunk_ticks
        trials = []
        for ls in active:
            seg = tick0 // seg_ticks
            if seg != ls.segment:
                ls.commands = session_commands(ls.lane.generator, cfg.clean_segment_s, ls.lane.seed * SEEDS_PER_SESSION + seg,
                                               ls.pose)
                ls.segment = seg
            a = tick0 - seg * seg_ticks
            piece = ls.commands.jpos_d[a: a + chunk_ticks]
            if len(piece) < chunk_ticks:  # a chunk crossing a segment's end: continue with the next segment
                raise ValueError("CampaignConfig: clean_chunk_s must divide clean_segment_s")
            trials.append(Commands(piece, f"{ls.lane.name}[{tick0}:]"))
        first = c == 0
        if cfg.mode == "autonomous":  # the controller's state is carried from chunk to chunk
            cont = run_continued(twin, "autonomous", [(t, None) for t in trials], rate,
                                 start=None if first else [ls.auto for ls in active], tick0=tick0, threads=threads)
            runs = [r.raw for r in cont]
            for ls, r in zip(active, cont):
                ls.auto = r.state
        else:
            runs = run_batched(twin, [(t, None) for t in trials], threads=threads,
                               settle_s=SETTLE_S if first else 0.0,
                               start=None if first else [ls.state for ls in active],
                               history=None if first else [ls.history for ls in active])
        out.ticks += sum(r.ticks for r in runs)
        obs_parts = []
        for ls, cmds, run in zip(active, trials, runs):
            ls.history = (cmds.jpos_d if ls.history is None else np.vstack([ls.history, cmds.jpos_d]))[-(delay + 1):]
            ls.state = (run.final_state, run.creep)
            ls.pose = cmds.jpos_d[-1]
            ls.buffer = _cat(ls.buffer, logged_rows(run, tick0, rate, cfg.torque_logging))
            n_win = len(ls.buffer) // rows_per_window
            if n_win == 0:
                continue
            cut = ls.buffer.take(slice(0, n_win * rows_per_window))
            ls.buffer = ls.buffer.take(slice(n_win * rows_per_window, None))
            ls.buffer_row0 += n_win * rows_per_window
            obs, cmd = windows_both(cut, ls.lane.name, np.arange(n_win, dtype=np.int64) * WINDOW)
            rows = row_channels(cut)
            blocks = row_blocks(rows, ls.tail)
            ls.tail = rows[-LEAD:]
            keep = _scored(obs.t_start, cfg, rate)
            split = np.full(len(obs), ls.lane.split, dtype=object)
            obs_parts.append((split[keep], obs.take(keep), cmd[keep], blocks[keep]))
            for name in HOUR_SPLITS:
                out.decisions[name] += int(np.sum(split[keep] == name))
        if obs_parts:
            name = f"{load}-{c:05d}.npz"
            arrays = _chunk_arrays(obs_parts)
            if root is None:
                out.chunks.append(arrays)
            else:
                _save_chunk(root / name, arrays)
            out.files.append(name)
        if progress is not None:
            progress(len(active) * cfg.clean_chunk_s)
    out.seconds = time.perf_counter() - t0
    return out


@dataclass(frozen=True)
class LoadRecord:
    """``load-<load>.json``: a finished load's chunk files, decisions per split, ticks and wall time (s)."""

    files: list[str]
    decisions: dict[str, int]
    ticks: int
    seconds: float


def _load_record(root: Path, load: str) -> Path:
    """Where a finished load's record lives (written after its chunk files: a load without one is redone)."""
    return root / f"load-{load}.json"


def simulate_hours(cfg: CampaignConfig, params: TwinParams, root: Path, threads: int | None = None,
                   progress: Callable[[float], None] | None = None, executor: Any | None = None) -> HoursManifest:
    """Simulate every lane and write its windows under ``root``; returns the manifest (also
    written as ``root/manifest.json`` last, so a folder without one is incomplete).

    One job per load (``simulate_load``), on ``executor`` (experiments.executor; None or a local
    one of one worker: in this process, chunk by chunk); each finished load's files and record
    (``load-<load>.json``: its files, decisions, ticks and wall time) are written as it ends, so a
    rerun redoes only the loads not finished. The chunk files and the manifest do not depend on
    where the jobs ran (the manifest holds no timing; ``timing.json`` beside it does: the stage's
    wall time, ticks and each load's). ``progress`` gets simulated lane-seconds done (chunk by
    chunk in this process, load by load on workers)."""
    t0 = time.perf_counter()
    rate = twin_rate(cfg, params)
    lanes = hour_lanes(cfg)
    loads = sorted({ln.load for ln in lanes}, key=cfg.loads.index)
    seconds_of = {ld: sum(ln.seconds for ln in lanes if ln.load == ld) for ld in loads}
    done: dict[str, LoadRecord] = {}
    for load in loads:
        rec = _load_record(root, load)
        if rec.is_file():
            d = json.loads(rec.read_text())
            done[load] = LoadRecord(list(d["files"]), dict(d["decisions"]), int(d["ticks"]), d["seconds"])
            if progress is not None:
                progress(seconds_of[load])

    def finished(load: str, res: LoadHours) -> None:  # in this process: write the load's files, then its record
        for name, arrays in zip(res.files, res.chunks):
            _save_chunk(root / name, arrays)
        done[load] = LoadRecord(res.files, res.decisions, res.ticks, res.seconds)
        write_text(_load_record(root, load), json.dumps(dataclasses.asdict(done[load]), indent=1) + "\n")

    todo = [ld for ld in loads if ld not in done]
    if executor is None or executor.in_process:
        for load in todo:
            finished(load, simulate_load(cfg, params, load, threads, root, progress))
    elif todo:
        def landed(k: int, res: LoadHours) -> None:
            finished(todo[k], res)
            if progress is not None:
                progress(seconds_of[todo[k]])

        executor.run(simulate_load, [(cfg, params, load, threads) for load in todo], on_done=landed)
    counts = {s: sum(done[ld].decisions[s] for ld in loads) for s in HOUR_SPLITS}
    manifest = HoursManifest([f for ld in loads for f in done[ld].files], counts, rate, decisions_per_hour(rate),
                             {s: counts[s] / decisions_per_hour(rate) for s in HOUR_SPLITS}, lanes, cfg.clean_segment_s,
                             cfg.clean_stream_s)
    timing = HoursTiming(time.perf_counter() - t0, sum(done[ld].ticks for ld in loads),
                         {ld: LoadTiming(done[ld].ticks, done[ld].seconds) for ld in loads},
                         [ld for ld in loads if ld not in todo])
    write_text(root / TIMING, json.dumps(timing.to_json(), indent=1) + "\n")
    write_text(root / MANIFEST, json.dumps(manifest.to_json(), indent=1) + "\n")
    return manifest


def _chunk_arrays(parts: list[tuple[np.ndarray, WindowSet, np.ndarray, np.ndarray]]) -> dict[str, np.ndarray]:
    return {
        "split": np.concatenate([p[0] for p in parts]).astype(str),
        "session": np.concatenate([p[1].session for p in parts]).astype(str),
        "t_start": np.concatenate([p[1].t_start for p in parts]),
        "x": np.concatenate([p[1].x for p in parts]).astype(np.float32),
        "aux": np.concatenate([p[1].aux for p in parts]).astype(np.float32),
        "x_cmd": np.concatenate([p[2] for p in parts]).astype(np.float32),
        "rows": np.concatenate([p[3] for p in parts]).astype(np.float32),
    }


def _save_chunk(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """One chunk's windows as an NPZ, atomically (np.savez stamps no time: same arrays, same bytes)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def load_timing(root: Path) -> HoursTiming | None:
    """The run record of a finished clean-hours folder (wall time, ticks), or None."""
    path = root / TIMING
    return HoursTiming.from_json(json.loads(path.read_text()), str(path)) if path.is_file() else None


def load_manifest(root: Path) -> HoursManifest | None:
    """The manifest of a finished clean-hours folder, or None when it is not finished."""
    path = root / MANIFEST
    return HoursManifest.from_json(json.loads(path.read_text()), str(path)) if path.is_file() else None


def iter_hours(root: Path, manifest: HoursManifest, stream: str) -> Iterator[tuple[np.ndarray, WindowSet]]:
    """(split per window, windows as ``stream`` reads them), one chunk file at a time."""
    for name in manifest.files:
        with np.load(root / name, allow_pickle=False) as z:
            x = z["x"] if stream == "observation" else z["x_cmd"]
            yield z["split"], window_set(x, z["session"], z["t_start"], aux=z["aux"])


def iter_hour_rows(root: Path, manifest: HoursManifest) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """(split, lane name, start stamp s, and the block of rows, per decision), one chunk file at a
    time: each decision's ``WINDOW_ROWS`` rows with their ``LEAD`` rows of lead-in
    (detectors.rows.row_blocks, ``ROW_CHANNELS``), the rows its window was cut from."""
    for name in manifest.files:
        with np.load(root / name, allow_pickle=False) as z:
            if "rows" not in z.files:
                raise ValueError(f"{root / name}: a clean-hours chunk without the rows the full-rate detectors read "
                                 "(written before them): simulate the clean hours again")
            yield z["split"], z["session"], z["t_start"], z["rows"]


#: What a clean-hours cluster is (detectors.evaluation.AlarmBudget.cluster_unit).
CLUSTER_UNIT = "command segment within generator/load"


def hour_clusters(manifest: HoursManifest, session: np.ndarray, t_start: np.ndarray) -> Clusters:
    """The cluster of each clean-hour decision (its lane and command segment) and its stratum (the
    lane's condition, generator/load), from the decisions' lane names and start stamps (s)."""
    cond = manifest.conditions()
    names = np.asarray(session).tolist()
    unknown = sorted(set(names) - set(cond))
    if unknown:
        raise ValueError(f"hour_clusters: decisions of lanes {unknown[:3]} the manifest does not list")
    seg = np.floor(np.asarray(t_start, float) / manifest.segment_s + 1e-9).astype(np.int64)
    return Clusters(np.array([f"{n}#{k}" for n, k in zip(names, seg.tolist())], dtype=object),
                    np.array([cond[n] for n in names], dtype=object), CLUSTER_UNIT)


#: The ``stream`` of ``score_hours_clustered`` that reads each decision's block of rows (a full-rate detector's).
ROWS = "rows"


def _decisions(root: Path, manifest: HoursManifest, stream: str) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, Any]]:
    """(split, lane, start stamp, what a scorer reads) per chunk: windows of ``stream``, or the blocks of rows."""
    if stream == ROWS:
        yield from iter_hour_rows(root, manifest)
        return
    for split, w in iter_hours(root, manifest, stream):
        yield split, np.asarray(w.session), np.asarray(w.t_start, float), w


def score_hours_clustered(root: Path, manifest: HoursManifest, stream: str, score: Callable[[Any], np.ndarray],
                          progress: Callable[[int], None] | None = None
                          ) -> tuple[dict[str, np.ndarray], dict[str, Clusters]]:
    """Scores of every clean-hour decision per split and their clusters (``hour_clusters``),
    streamed chunk by chunk: ``score`` gets the chunk's windows of ``stream``, or with ``ROWS``
    its decisions' blocks of rows (detectors.base.RowDetector.block_scores)."""
    out: dict[str, list[np.ndarray]] = {s: [] for s in HOUR_SPLITS}
    sess: dict[str, list[np.ndarray]] = {s: [] for s in HOUR_SPLITS}
    t0: dict[str, list[np.ndarray]] = {s: [] for s in HOUR_SPLITS}
    for split, session, t_start, data in _decisions(root, manifest, stream):
        s = score(data)
        for name in HOUR_SPLITS:
            m = split == name
            out[name].append(s[m])
            sess[name].append(np.asarray(session)[m])
            t0[name].append(np.asarray(t_start, float)[m])
        if progress is not None:
            progress(1)

    def cat(v: list[np.ndarray], dtype: Any) -> np.ndarray:
        return np.concatenate(v) if v else np.zeros(0, dtype)

    scores = {k: cat(v, float) for k, v in out.items()}
    clusters = {k: hour_clusters(manifest, cat(sess[k], object), cat(t0[k], float)) for k in HOUR_SPLITS}
    return scores, clusters


def score_hours(root: Path, manifest: HoursManifest, stream: str, score: Callable[[WindowSet], np.ndarray],
                progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Scores of every clean-hour decision per split, streamed chunk by chunk."""
    return score_hours_clustered(root, manifest, stream, score, progress)[0]
