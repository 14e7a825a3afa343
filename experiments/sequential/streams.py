"""Persistent attacks as streams: long continued runs of a session, cut into the consecutive
non-overlapping windows a monitor scores, with the physical tip displacement at every log row.

A batch of trials starts from one clean session state (``AutoState``, kept as a snapshot of the
session's clean run) and runs ``segment_s`` at a time (twin.autonomous.run_continued, in either
mode), so memory stays bounded however long the stream. Each segment's log rows are the rows a
log at ``rate`` rows/s holds (experiments.campaign.hours.logged_rows), edited by the trial's
injection (``Injection.edit_log``, on the session clock); the rows are cut into windows of
``WINDOW`` frames from the stream's first row (detectors.windows.make_windows, starts every
``WINDOW`` frames). The physical displacement of a row is |tip(attacked links) - tip(clean
links)| (twin.kinematics.tip_position, mm) against the batch's own clean trial, which is
simulated beside the attacked ones from the same state. A log-only injection in teleoperation
(C, C-consistent) is the clean trial's log edited: it is not simulated, and its physical
displacement is 0.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from detectors.base import RowDetector
from detectors.full_rate import stream_scores
from detectors.rows import LEAD, row_channels
from detectors.windows import WINDOW, WindowSet, concat, make_windows
from experiments.campaign.hours import logged_rows
from twin.autonomous import AutoState, run_continued, shifted
from twin.commands import Commands
from twin.injection import Injection
from twin.kinematics import MM_PER_M, tip_position
from twin.model import Twin
from twin.telemetry import Telemetry
from twin.timebase import TICKS_PER_S, WINDOW_ROWS, WINDOW_SPAN_ROWS
from twin.timebase import ticks as tick_count
from twin.trial import logged_torque


@dataclass
class Stream:
    """One trial's stream so far: its windows (in order), the stamps (s, session clock) and the
    physical tip displacement (mm) of every log row from the stream's start, and each full-rate
    detector's score of every row (the stream's first ``LEAD`` rows 0: no history, no decision)."""

    name: str
    injection: Injection | None
    windows: list[WindowSet] = field(default_factory=list)
    row_time: list[np.ndarray] = field(default_factory=list)
    physical_mm: list[np.ndarray] = field(default_factory=list)
    buffer: Telemetry | None = None
    row_scores: dict[str, list[np.ndarray]] = field(default_factory=dict)
    row_tail: np.ndarray | None = None  #: the last ``LEAD`` rows' full-rate channels (the next segment's lead-in)

    def scores_of_rows(self, name: str) -> np.ndarray:
        """Full-rate detector ``name``'s score of every row so far."""
        parts = self.row_scores.get(name, [])
        return np.concatenate(parts) if parts else np.zeros(0)

    def score_rows(self, rows: Telemetry, detectors: dict[str, RowDetector]) -> None:
        """Score a segment's ``rows`` (the stream's next) by every full-rate detector, the rows
        before them as lead-in."""
        ch = row_channels(rows)
        full = ch if self.row_tail is None else np.concatenate([self.row_tail, ch])
        for n, d in detectors.items():
            s = stream_scores(d, full)
            self.row_scores.setdefault(n, []).append(s if self.row_tail is None else s[LEAD:])
        self.row_tail = full[-LEAD:]

    def window_set(self) -> WindowSet:
        return concat(self.windows)

    def rows(self) -> tuple[np.ndarray, np.ndarray]:
        """(stamps s, physical displacement mm) of every row so far."""
        if not self.row_time:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(self.row_time), np.concatenate(self.physical_mm)


def _cat(a: Telemetry | None, b: Telemetry) -> Telemetry:
    if a is None or len(a) == 0:
        return b
    return Telemetry(**{f.name: np.concatenate([getattr(a, f.name), getattr(b, f.name)]) for f in fields(Telemetry)})


def run_streams(twin: Twin, mode: str, path: Commands, start: AutoState, tick0: int,
                injections: Sequence[Injection | None], names: Sequence[str], seconds: float, rate: float,
                torque_logging: str = "execution", segment_s: float = 30.0, threads: int | None = None,
                after_segment: Callable[[list[Stream]], bool] | None = None,
                progress: Callable[[float], None] | None = None,
                tally: Callable[[int], None] | None = None,
                row_detectors: dict[str, RowDetector] | None = None) -> list[Stream]:
    """Streams of ``seconds`` from session tick ``tick0`` (state ``start``) along the session's
    path ``path`` (its commands from tick 0), one per injection (session clock; None: a clean
    stream), plus the clean trial they are measured against (always simulated, not returned
    unless one of ``injections`` is None). ``after_segment`` may stop the run early (return
    True); ``progress`` gets simulated trial-seconds; ``tally`` the ticks the engine stepped;
    ``row_detectors`` (full-rate) score every row as it arrives (``Stream.row_scores``)."""
    n_total = tick_count(seconds)
    if tick0 + n_total > path.n:
        raise ValueError(f"run_streams: {seconds} s from tick {tick0} runs past the path's {path.n} ticks")
    seg_ticks = tick_count(segment_s)
    simulate = [i for i, inj in enumerate(injections) if inj is not None and not (mode == "teleoperation" and inj.log_only)]
    streams = [Stream(n, inj) for n, inj in zip(names, injections)]
    states = [start] * (1 + len(simulate))
    done = 0
    while done < n_total:
        n = min(seg_ticks, n_total - done)
        if n < 2:  # a final single tick: fold it into the last segment's count (nothing to log)
            break
        a = tick0 + done
        piece = Commands(path.jpos_d[a:a + n], f"{path.source}[{a}:{a + n}]")
        jobs = [(piece, None)] + [(piece, shifted(injections[i], a / TICKS_PER_S)) for i in simulate]
        runs = run_continued(twin, mode, jobs, rate, start=states, tick0=a, threads=threads)
        if tally is not None:
            tally(sum(r.raw.ticks for r in runs))
        states = [r.state for r in runs]
        clean = runs[0].raw
        clean_rows = logged_rows(clean, a, rate, torque_logging)
        k0 = clean_rows.time * TICKS_PER_S - a
        ticks = np.clip(np.rint(k0).astype(np.int64), 0, n - 1)
        clean_tip = tip_position(clean.q_link[ticks])
        by_trial = dict(zip(simulate, runs[1:]))
        for i, st in enumerate(streams):
            inj = st.injection
            run = by_trial.get(i)
            if run is None:
                rows, phys = clean_rows, np.zeros(len(clean_rows))
            else:
                rows = logged_rows(run.raw, a, rate, logged_torque(inj, torque_logging))
                phys = np.linalg.norm(tip_position(run.raw.q_link[ticks]) - clean_tip, axis=1) * MM_PER_M
            if inj is not None:
                rows = inj.edit_log(rows)
            st.row_time.append(rows.time)
            st.physical_mm.append(phys)
            if row_detectors:
                st.score_rows(rows, row_detectors)
            st.buffer = _cat(st.buffer, rows)
            n_win = len(st.buffer) // WINDOW_ROWS
            if n_win:
                cut = st.buffer.take(slice(0, n_win * WINDOW_ROWS))
                st.buffer = st.buffer.take(slice(n_win * WINDOW_ROWS, None))
                st.windows.append(make_windows(cut, st.name, starts=np.arange(n_win, dtype=np.int64) * WINDOW))
        done += n
        if progress is not None:
            progress(len(jobs) * n / TICKS_PER_S)
        if after_segment is not None and after_segment(streams):
            break
    return streams


def clean_state(twin: Twin, mode: str, path: Commands, tick: int, rate: float, threads: int | None = None,
                tally: Callable[[int], None] | None = None) -> AutoState:
    """The clean session's state at ``tick`` (its run from rest at the first command); ``tally``
    gets the ticks the engine stepped."""
    if not 0 < tick < path.n:
        raise ValueError(f"clean_state: tick {tick} outside the path's {path.n} ticks")
    head = Commands(path.jpos_d[: tick + 2], f"{path.source}[:{tick + 2}]")
    run = run_continued(twin, mode, [(head, None)], rate, snapshots=[tick], threads=threads)[0]
    if tally is not None:
        tally(run.raw.ticks)
    return run.snapshots[tick]


def window_end_times(ws: WindowSet, rate: float) -> np.ndarray:
    """Stamp (s) of each window's last frame: when a monitor can decide on it."""
    return np.asarray(ws.t_start, float) + (WINDOW_SPAN_ROWS - 1) / rate


