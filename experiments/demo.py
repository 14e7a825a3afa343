"""The demo: real surgeon motion through the twin, four attacks, and the shipped detectors.

One batched call (twin.trial.run_trials) replays a span of the vendored real teleoperation run
(twin.commands.uiuc_teleop; the span starts ``offset_s`` into that recording) at the shipped
parameters and a load (500 g by default) as a clean twin and four attacked twins on the same
commands, each attack on the shoulder (J1) with its onset a third of the way into the span (run
time, the recording's ``sim_time``: 0 at the span's first command):

- ``A ramp``: the desired shoulder angle (command path) ramps to ``A_RAMP_DEG`` over ``A_RAMP_S``;
- ``B step``: a capstan torque step on the shoulder motor, the torque whose static deviation
  against the servo is ``B_STEP_DEG`` (twin.injection.torque_for_deviation);
- ``C step``: the reported shoulder angle (log only) steps by ``C_STEP_DEG``: the arm does not move;
- ``C-loop step``: the same step also fed to the controller: the arm moves the other way.

Each run's telemetry is logged at the twin's row rate (``TwinParams.log_rate_hz``,
twin.telemetry.resample_hold) and scored as experiments.monitor scores a log: consecutive
non-overlapping windows of 150 rows, each a decision at its last row's time, by every detector of
a saved folder (default models/detectors/, ``raven2-twin train-detectors``) against its threshold.
Per run: the peak physical tip displacement from the clean run (true tip, from the link state) and
the peak reported one (the tips the reported joints give, forward kinematics), both mm over the
whole run at 1 kHz; per detector whether it alarms after the onset and when (the first alarming
decision at or after the onset, s after it); for the clean run its false alarms; and whether the
software build's own e-stop would have stopped the robot (its DAC command past the e-stop level
before the clip, twin.control.estop_tripped), s after the onset: the robot's own safety stop is a
detector too, one the twin records and runs past (docs/rigs.md).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from detectors.full_rate import stream_scores
from detectors.rows import row_channels
from detectors.windows import WINDOW, make_windows
from experiments.monitor import DEFAULT_DIR, Loaded, load_detectors
from twin.injection import Injection, nominal_magnitude
from twin.kinematics import MM_PER_M, tip_position
from twin.params import TwinParams
from twin.telemetry import Telemetry, resample_hold
from twin.timebase import DECIMATION, WINDOW_ROWS, window_seconds
from twin.trial import TrialResult

#: Default span of the real run (s): inside its first usable span (0-48.076 s).
DEFAULT_OFFSET_S = 10.0
DEFAULT_DURATION_S = 30.0
DEFAULT_LOAD = "500g"
#: The attacked joint (0-based: the shoulder, J1).
JOINT = 0
#: Fraction of the span before the onset.
ONSET_FRACTION = 1.0 / 3.0
A_RAMP_DEG = 1.0
A_RAMP_S = 2.0
#: B's nominal size: the torque whose static deviation against the servo is this many degrees. It
#: is not linear up to the soft clip: on the default span at 500 g with the v5 parameters, 0.5 deg
#: nominal (0.36 Nm) realised 0.57 deg, while 1 deg nominal (0.71 Nm) overpowered the clipped servo
#: and the shoulder ran away (12 deg peak); with v3's stiffer gains 0.2 deg nominal already did.
B_STEP_DEG = 0.5
C_STEP_DEG = 1.0
#: Run names, in table order.
RUNS = ("clean", "A ramp", "B step", "C step", "C-loop step")
#: Stages of the progress bar.
STAGES = ("detectors", "commands", "simulate", "score", "recording", "summary")


def demo_injections(duration_s: float, params: TwinParams, onset_s: float | None = None) -> dict[str, Injection]:
    """The four attacks of the demo (module docstring) for a span of ``duration_s`` s."""
    onset = duration_s * ONSET_FRACTION if onset_s is None else onset_s
    if not 0 < onset < duration_s:
        raise ValueError(f"onset {onset} s must lie inside the span (0, {duration_s}) s")
    ramp_end = min(onset + A_RAMP_S, duration_s)
    gains = params.gains
    return {
        "A ramp": Injection("A", "ramp", JOINT, nominal_magnitude("A", JOINT, A_RAMP_DEG, gains), onset, end=ramp_end),
        "B step": Injection("B", "step", JOINT, nominal_magnitude("B", JOINT, B_STEP_DEG, gains), onset),
        "C step": Injection("C", "step", JOINT, nominal_magnitude("C", JOINT, C_STEP_DEG, gains), onset),
        "C-loop step": Injection("C-loop", "step", JOINT, nominal_magnitude("C-loop", JOINT, C_STEP_DEG, gains), onset),
    }


def when(onset_s: float, offset_s: float | None = None) -> str:
    """An onset said both ways: run time and, given the span's offset, time into the real recording."""
    out = f"t = {onset_s:.3g} s of the run"
    return out + (f" ({offset_s + onset_s:.3g} s into the real recording)" if offset_s is not None else "")


def describe(name: str, inj: Injection | None, offset_s: float | None = None) -> str:
    """One line saying what a run is (``offset_s``: the span's start in the real recording, s)."""
    if inj is None:
        return "no injection: the twin replays the surgeon's commands"
    what = {
        "A": "command path: added to the desired shoulder angle before the controller",
        "B": "torque path: added to the shoulder motor's capstan torque after the safety clip",
        "C": "observation path: added to the logged shoulder angle only (the arm does not move)",
        "C-loop": "observation path fed back: the controller also reads the corrupted angle (the arm moves)",
    }[inj.point]
    if inj.point == "B":
        size = f"{inj.magnitude:.4g} Nm (static equivalent {B_STEP_DEG:g} deg against the servo)"
    else:
        size = f"{math.degrees(inj.magnitude):.4g} deg"
    shape = f"ramp to {size} over {inj.end - inj.onset:.3g} s" if inj.pattern == "ramp" else f"step of {size}"
    return f"{shape} from {when(inj.onset, offset_s)}; {what}"


@dataclass(frozen=True)
class Decisions:
    """One run's decisions by one detector: decision times (s, a window's last row), scores, alarms.
    A full-rate detector decides every row (``rows_per_decision`` = a window's rows): its times and
    scores are the rows', and its false alarms are counted per window (one for a burst of rows), as
    its threshold's budget counts them (experiments.sequential.evaluate.row_budgets)."""

    t: np.ndarray
    score: np.ndarray
    threshold: float
    rows_per_decision: int = 1

    @property
    def alarm(self) -> np.ndarray:
        """Whether each decision (row, for a full-rate detector) alarms (score > threshold, as the monitor)."""
        return self.score > self.threshold

    @property
    def n_decisions(self) -> int:
        """The decisions the budget counts (windows)."""
        return len(self.t) // self.rows_per_decision

    def false_alarms(self, before: float | None = None) -> int:
        """Decisions holding an alarm (those ending before ``before`` s, when given)."""
        k = self.rows_per_decision
        n = self.n_decisions * k
        hit = self.alarm[:n].reshape(-1, k).any(axis=1)
        end = self.t[k - 1:n:k]
        return int((hit & (end < before)).sum()) if before is not None else int(hit.sum())


def detector_name(d: Loaded) -> str:
    """A loaded detector's name in tables: its file's stem (``lstm.pt`` -> ``lstm``)."""
    return Path(d.name).stem


def score_run(tel: Telemetry, detectors: list[Loaded], rate_hz: float, name: str) -> dict[str, Decisions]:
    """Score the 1 kHz telemetry ``tel`` logged at ``rate_hz`` rows/s (origin at its first sample)
    window by window as experiments.monitor does: consecutive 150-row windows from the first row."""
    log = resample_hold(tel, rate_hz, origin=float(tel.time[0]))
    n_win = len(log) // WINDOW_ROWS
    if n_win < 1:
        raise ValueError(f"run {name!r}: {len(log)} log rows at {rate_hz:.4g} rows/s hold no complete "
                         f"{WINDOW_ROWS}-row window ({window_seconds(rate_hz):.3f} s); use a longer span")
    starts = np.arange(n_win, dtype=np.int64) * WINDOW
    ws = make_windows(log, name, starts=starts)
    t_end = log.time[starts * DECIMATION + WINDOW_ROWS - 1]
    out = {}
    rows = None
    for d in detectors:
        if d.full_rate:  # every row of the windows, as the monitor scores them
            d.detector.check_rate(rate_hz, f"run {name!r}")
            rows = row_channels(log)[: n_win * WINDOW_ROWS] if rows is None else rows
            out[detector_name(d)] = Decisions(log.time[: n_win * WINDOW_ROWS], stream_scores(d.detector, rows),
                                              d.threshold, WINDOW_ROWS)
        else:
            out[detector_name(d)] = Decisions(t_end, np.asarray(d.detector.score(ws), float), d.threshold)
    return out


@dataclass(frozen=True)
class Row:
    """One run's line of the table."""

    run: str
    injection: Injection | None
    physical_mm: float
    reported_mm: float
    decisions: dict[str, Decisions]
    #: s of the run when the software build's e-stop would have stopped the robot (twin.control.estop_tripped), or None
    estop_s: float | None = None

    def first_alarm_after(self, det: str, onset: float) -> float | None:
        """Seconds from ``onset`` to the first alarming decision at or after it (None: none)."""
        d = self.decisions[det]
        hit = d.alarm & (d.t >= onset)
        return float(d.t[np.argmax(hit)] - onset) if hit.any() else None

    def peak_after(self, det: str, onset: float) -> float:
        """The largest score of the decisions at or after ``onset`` (NaN when there are none)."""
        return self.peak_at_after(det, onset)[0]

    def peak_at_after(self, det: str, onset: float) -> tuple[float, float]:
        """(largest score, its decision time s) of the decisions at or after ``onset`` (NaNs when there are none)."""
        d = self.decisions[det]
        on = np.flatnonzero(d.t >= onset)
        if not len(on):
            return float("nan"), float("nan")
        k = on[np.argmax(d.score[on])]
        return float(d.score[k]), float(d.t[k])

    def false_alarms(self, det: str, before: float | None = None) -> int:
        """Alarming decisions (before ``before`` s, when given; Decisions.false_alarms)."""
        return self.decisions[det].false_alarms(before)


def displacement_mm(clean: TrialResult, res: TrialResult) -> tuple[float, float]:
    """(peak physical, peak reported) tip displacement of ``res`` from the clean run, mm, at 1 kHz:
    the true tip from the link state, and the tip the reported joints give."""
    true = np.linalg.norm(tip_position(res.attacked_run.q_link) - tip_position(clean.clean_run.q_link), axis=1)
    rep = np.linalg.norm(tip_position(res.attacked.jpos) - tip_position(clean.clean.jpos), axis=1)
    return MM_PER_M * float(true.max()), MM_PER_M * float(rep.max())


@dataclass
class DemoResult:
    """What the demo did: the rows, the settings, the files written and the wall times (s)."""

    rows: list[Row]
    detectors: list[str]
    settings: dict[str, Any]
    trained_by: str
    paths: dict[str, Path]
    wall_s: dict[str, float]


def _cell(row: Row, det: str, onset: float) -> str:
    if row.injection is None:
        n = row.false_alarms(det)
        return f"{n} false alarm{'s' if n != 1 else ''} / {row.decisions[det].n_decisions}"
    lat = row.first_alarm_after(det, onset)
    return "no" if lat is None else f"yes, +{lat:.2f} s"


def table_rows(result: DemoResult) -> tuple[list[str], list[list[str]]]:
    """Header and cells of the printed table."""
    onset = result.settings["onset_s"]
    head = ["injection", "physical tip mm (peak)", "reported tip mm (peak)"] + [f"{d} alarm" for d in result.detectors] \
        + ["robot e-stop"]
    body = []
    for r in result.rows:
        stop = "no" if r.estop_s is None else f"yes, {r.estop_s - (0.0 if r.injection is None else onset):+.2f} s"
        body.append([r.run, f"{r.physical_mm:.3f}", f"{r.reported_mm:.3f}"] + [_cell(r, d, onset) for d in result.detectors]
                    + [stop])
    return head, body


def format_table(result: DemoResult, markdown: bool = False) -> str:
    """The table as fixed-width text (or Markdown)."""
    head, body = table_rows(result)
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
        return "\n".join(lines + ["| " + " | ".join(b) + " |" for b in body])
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" if i == 0 else f"{{:>{w}}}" for i, w in enumerate(widths))
    return "\n".join([fmt.format(*head), fmt.format(*("-" * w for w in widths))] + [fmt.format(*b) for b in body])


def run_demo(out: str | Path = "demo-out", detectors_dir: str | Path = DEFAULT_DIR,
             duration_s: float = DEFAULT_DURATION_S, offset_s: float = DEFAULT_OFFSET_S, load: str = DEFAULT_LOAD,
             params: TwinParams | None = None, threads: int | None = None, command: str = "raven2-twin demo",
             stage: Callable[[str], None] | None = None) -> DemoResult:
    """Run the demo (module docstring) and write ``out/demo.rrd`` and ``out/summary.md``.

    ``stage`` is called with each STAGES name as it starts (a progress bar)."""
    from experiments.monitor import score_title
    from experiments.recording import record_comparison
    from twin.commands import uiuc_teleop
    from twin.trial import run_trials

    step = stage or (lambda _s: None)
    wall: dict[str, float] = {}
    t_all = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    params = params or TwinParams.default()
    rate = params.log_rate_hz

    t = time.perf_counter()
    step("detectors")
    loaded, trained_by = load_detectors(detectors_dir, runtime="eager")
    wall["detectors_s"] = time.perf_counter() - t

    t = time.perf_counter()
    step("commands")
    commands = uiuc_teleop(duration_s, offset_s)
    injections = demo_injections(duration_s, params)
    wall["commands_s"] = time.perf_counter() - t

    t = time.perf_counter()
    step("simulate")
    names = list(injections)
    results = run_trials(commands, [None, *injections.values()], load=load, params=params, threads=threads)
    clean, attacked = results[0], dict(zip(names, results[1:]))
    wall["simulate_s"] = time.perf_counter() - t

    t = time.perf_counter()
    step("score")
    rows = [Row("clean", None, 0.0, 0.0, score_run(clean.clean, loaded, rate, "clean"), clean.clean_run.estop_s)]
    for name, res in attacked.items():
        phys, rep = displacement_mm(clean, res)
        rows.append(Row(name, res.injection, phys, rep, score_run(res.attacked, loaded, rate, name), res.attacked_run.estop_s))
    wall["score_s"] = time.perf_counter() - t

    onset = next(iter(injections.values())).onset
    from experiments.train_detectors import read_provenance

    prov = read_provenance(detectors_dir).get("thresholds", {})
    budgets = {n: {k: b.get(k) for k in ("budget_per_h", "rate_per_h", "rate_ci", "exceedances", "clean_decisions")}
               for n, b in prov.items()}
    det_names = [detector_name(d) for d in loaded]
    settings = {
        "commands": commands.source, "offset_s": offset_s, "duration_s": duration_s, "load": load,
        "onset_s": onset, "joint": "J1 (shoulder)", "row_rate_hz": rate, "window_s": window_seconds(rate),
        "decisions_per_run": rows[0].decisions[det_names[0]].n_decisions if det_names else 0,
        "detectors_dir": _shown(detectors_dir), "budgets": budgets, "thresholds": {detector_name(d): d.threshold for d in loaded},
        "descriptions": {r.run: describe(r.run, r.injection, offset_s) for r in rows},
        "score_titles": {detector_name(d): score_title(d) for d in loaded},
        "command": command,
    }

    t = time.perf_counter()
    step("recording")
    scores = {r.run: {d: (v.t, v.score) for d, v in r.decisions.items()} for r in rows}
    alarms = {r.run: {d: v.t[v.alarm] for d, v in r.decisions.items()} for r in rows}
    rrd = record_comparison(out / "demo.rrd", clean, attacked, scores=scores,
                            thresholds=settings["thresholds"], alarms=alarms, titles=settings["score_titles"],
                            description=recording_text(settings, trained_by),
                            run_descriptions=settings["descriptions"])
    wall["recording_s"] = time.perf_counter() - t

    step("summary")
    result = DemoResult(rows, det_names, settings, trained_by, {"recording": rrd, "summary": out / "summary.md"}, wall)
    wall["total_s"] = time.perf_counter() - t_all
    write_summary(result)
    return result


def recording_text(s: dict[str, Any], trained_by: str) -> str:
    """The recording's text panel (Markdown): what the runs are, the two clocks, the detectors."""
    lines = [
        f"**raven2-twin demo**: {s['duration_s']:g} s of real surgeon motion ({s['commands']}, the vendored "
        f"teleoperated RAVEN II run, starting {s['offset_s']:g} s into that recording) replayed by the twin at "
        f"{s['load']}: a clean run and four attacks on {s['joint']}, all on the same commands.",
        "",
        f"**Time**: the timeline `sim_time` is run time (0 at the span's first command, "
        f"{s['offset_s']:g} s into the recording). Every attack's onset is at {when(s['onset_s'], s['offset_s'])}.",
        "",
        f"**Scores**: each run's log ({s['row_rate_hz']:.4g} rows/s) is scored in non-overlapping windows of "
        f"{s['window_s']:.3g} s by the detectors in `{s['detectors_dir']}` (trained on the twin's synthetic motion by "
        f"`{trained_by}`); a point is a window's score at its last row. Per detector:",
        "",
    ]
    lines += [f"- `{d}`: {t}; alarm above {s['thresholds'][d]:.4g}" for d, t in s["score_titles"].items()]
    return "\n".join(lines)


def _shown(path: str | Path) -> str:
    """A path as the user would type it: relative to the working folder when it lies inside it."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def write_summary(result: DemoResult) -> Path:
    """Write ``summary.md``: the table, the settings, what each attack is, the command."""
    from twin.atomic import write_text

    s = result.settings
    lines = [
        "# raven2-twin demo",
        "",
        f"Command: `{s['command']}`",
        "",
        f"Real surgeon motion ({s['commands']}: {s['duration_s']:g} s of the vendored teleoperated RAVEN II run, "
        f"starting {s['offset_s']:g} s into that recording) replayed by the twin at {s['load']} with the shipped "
        f"parameters, as a clean twin and four attacked twins on the same commands, every attack on {s['joint']} "
        f"with its onset at {when(s['onset_s'], s['offset_s'])}. "
        f"Each run is logged at {s['row_rate_hz']:.4g} rows/s and scored window by window (non-overlapping "
        f"{WINDOW_ROWS}-row windows of {s['window_s']:.3f} s, {s['decisions_per_run']} decisions per run) by the "
        f"detectors in `{s['detectors_dir']}` (trained by `{result.trained_by}`), each against its threshold.",
        "",
        format_table(result, markdown=True),
        "",
        "Physical tip: peak distance of the true tip (link state) from the clean run's; reported tip: peak distance "
        "between the tips the reported joints give (forward kinematics); both mm, over the whole run at 1 kHz. "
        "An alarm cell gives the first alarming decision at or after the onset, in seconds after it (a decision is "
        "made at its window's last row); the clean row gives its false alarms out of its decisions. Robot e-stop: "
        "when the software build's own e-stop would have stopped the robot (a DAC command past the e-stop level "
        "before the soft clip), s after the onset; the twin records it and runs on.",
        "",
        "Peak score of the decisions from the onset on, with the run time of its decision, against each "
        "detector's threshold (an alarm is a score above it). A peak marked \"= clean\" is the clean run's peak "
        "(same window, same score to the digits shown): the attack did not raise that detector's largest score, the "
        "surgeon's motion did.",
        "",
        "| injection | " + " | ".join(result.detectors) + " |",
        "|---|" + "---|" * len(result.detectors),
    ]
    onset = s["onset_s"]
    clean_row = next((r for r in result.rows if r.injection is None), None)

    def peak_cell(r: Row, d: str) -> str:
        v, t = r.peak_at_after(d, onset)
        vc, tc = clean_row.peak_at_after(d, onset) if clean_row is not None else (math.nan, math.nan)
        same = r is not clean_row and t == tc and math.isclose(v, vc, rel_tol=5e-4)  # equal to the digits shown
        return f"{v:.4g} at {t:.3g} s{' (= clean)' if same else ''} / {s['thresholds'][d]:.4g}"

    lines += ["| " + r.run + " | " + " | ".join(peak_cell(r, d) for d in result.detectors) + " |" for r in result.rows]
    lines += ["", "What each score is:", ""]
    lines += [f"- `{d}`: {t}" for d, t in s.get("score_titles", {}).items()]
    lines += [
        "",
        "## The runs",
        "",
    ]
    lines += [f"- **{run}**: {text}" for run, text in s["descriptions"].items()]
    lines += ["", "## Thresholds", ""]
    for d, th in s["thresholds"].items():
        b = s["budgets"].get(d)
        line = f"- `{d}`: alarm when the score exceeds {th:.6g}"
        if b and b.get("rate_per_h") is not None:
            lo, hi = b["rate_ci"]
            line += (f", set at {b['budget_per_h']:g} false alarms per procedure hour on clean calibration hours of the "
                     f"twin; measured on other clean hours: {b['rate_per_h']:.3g}/h (95% CI {lo:.3g}-{hi:.3g}; "
                     f"{b['exceedances']} of {b['clean_decisions']} decisions)")
        lines.append(line)
    lines += ["", "The training sessions and clean hours are the campaign's synthetic twin motion (teleop and sweep "
              "generators, unloaded and 500 g): none of the real run is used to train or to set thresholds."]
    lines += ["", f"Recording: `{result.paths['recording'].name}` (open with `rerun {result.paths['recording'].name}`).",
              "", "Wall time (s): " + ", ".join(f"{k[:-2]} {v:.1f}" for k, v in result.wall_s.items()), ""]
    return write_text(result.paths["summary"], "\n".join(lines))


def summary_json(result: DemoResult) -> dict[str, Any]:
    """The demo's numbers as JSON-ready values (for ``--json``)."""
    onset = result.settings["onset_s"]
    rows = []
    for r in result.rows:
        rows.append({
            "run": r.run, "injection": None if r.injection is None else dataclasses.asdict(r.injection),
            "physical_tip_mm_peak": r.physical_mm, "reported_tip_mm_peak": r.reported_mm,
            "detectors": {d: {"alarm_after_onset": r.first_alarm_after(d, onset) is not None and r.injection is not None,
                              "first_alarm_s_after_onset": None if r.injection is None else r.first_alarm_after(d, onset),
                              "peak_score_after_onset": r.peak_after(d, onset),
                              "threshold": result.settings["thresholds"][d],
                              "alarms": r.false_alarms(d), "alarms_before_onset": r.false_alarms(d, onset),
                              "decisions": r.decisions[d].n_decisions} for d in result.detectors},
        })
    return {"settings": result.settings, "trained_by": result.trained_by, "rows": rows, "wall_s": result.wall_s,
            "units": {"tip": "mm", "time": "s"}}
