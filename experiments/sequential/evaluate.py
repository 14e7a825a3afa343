"""The sequential evaluation: CUSUM operating points on clean hours, persistent attacks, and the
adaptive attacker, in one mode (teleoperation or autonomous).

Stages (each resumable from its files under ``out``):

1. **Campaign** (experiments.campaign.run_campaign on ``CampaignConfig.sequential(mode)`` with
   the chosen detectors, observation stream): the training sessions the window detectors are
   fitted on, the validation sessions whose clean windows fix each detector's standardiser
   (held out from the fit), and the clean procedure hours (calibration, measurement).
2. **Budgets**: each detector scores every clean-hour window; the calibration and measurement
   windows are cut into streams (per lane, time order, one segment each) and the CUSUM's
   threshold is set per budget on the calibration streams and measured on the measurement
   streams (detectors.sequential.sequential_budget: Clopper-Pearson, >= 10 expected alarms).
   ``threshold_spread`` beside each detector's budgets: the measured rate's 5/50/95 % points over
   200 random re-splits of the pooled clean streams into calibration and measurement hours of
   the same sizes (detectors.sequential.threshold_spread): how much of a budget's measured rate
   is the luck of which clean hours set the threshold. ``rate_by_condition``: the measured rate at
   each threshold on each lane condition's (generator/load) measurement streams alone: a budget
   is an average over the clean hours' mix of procedures, and one procedure type may see more.
3. **Persistent trials** (``sessions`` test sessions of the campaign, their generator, load and
   seed, commands long enough for the horizon): from the clean session's state at ``start_s``,
   every point x pattern x magnitude persists for ``horizon_s`` (step from the onset; ramp from 0
   at the onset to the magnitude ``ramp_s`` later, then held), on the joint the campaign's
   ``joints`` give (J1); the onset is drawn uniformly in the first window. A clean trial from the
   same state is simulated beside them. Per trial and detector the CUSUM over the trial's
   windows (S = 0 at the stream's start) gives the first alarm at each budget; the alarm's
   time is the alarming window's last frame.
4. **Adaptive attacker** (first test session): ramps from the onset to each final magnitude in
   ``adaptive_final_deg`` at ``adaptive_seconds`` after it (rates = magnitude / seconds), one
   run per rate and point, scored by every detector; the run stops when every trial has crossed
   every budget's threshold. Per (point, detector, budget) ``undetected_tip_mm`` is the largest
   physical tip displacement reached before the first alarm, maximised over the rates tried: a
   LOWER bound of what an optimal attacker reaches (it could choose a better profile). A rate
   whose run raised no alarm within ``adaptive_seconds`` gives the run's largest displacement and
   is marked ``censored`` (an attacker could go on). A clean stream from the same state runs
   beside the ramps: over a procedure hour a budget of 1/h expects about one false alarm, so an
   alarm that the clean stream raises no later than the attacked one is not the attack's doing;
   ``set_by_false_alarm`` marks a row whose largest displacement ended at such an alarm (the
   displacement was limited by the clean alarm rate, not by detection).

Definitions in the rows (per mode, point, pattern, magnitude, detector, budget):
``detection_probability``: trials alarmed within the horizon / trials; ``delay_frames``: frames
(every 5th row) from the onset to the alarm (median, quartiles, of the alarmed trials);
``tip_mm_at_detection``: the physical tip displacement (mm, link state against the clean trial)
at the alarm (median, max); ``t_0p5mm_s`` / ``t_1mm_s``: time from the onset until the physical tip
has first moved 0.5 / 1 mm (median over the trials that get there; None when none do);
``before_1mm``: of the trials whose tip crosses 1 mm within the horizon, the fraction whose alarm
comes before the crossing (None when none crosses).

The goal (``goal``): per (point, pattern, detector, budget), over every magnitude at which at least
one trial's physical tip crosses 1 mm within the horizon, the fraction of those trials whose
alarm precedes its 1 mm crossing; ``caught_before_1mm`` is true when that fraction is 1 and the
budget is estimable; a point whose tip never crosses 1 mm at any magnitude (C, C-consistent in
teleoperation) has nothing to catch (``moves_1mm`` false). A monitor decides at a window's last
frame (1.5 s windows at 100 rows/s), so an attack that moves the tip 1 mm faster than that
(a step through the servo: tens of ms) cannot be caught before 1 mm by any window detector,
sequential or not; the rows' ``t_1mm_s`` beside ``delay_frames`` show it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from detectors.evaluation import BUDGETS_PER_HOUR
from detectors.registry import UNLEARNED_DETECTORS
from detectors.registry import spec as detector_spec
from detectors.sequential import (
    DRIFT,
    Standardiser,
    first_crossings,
    measured_rate,
    sequential_budget,
    sequential_name,
    streams_of,
    threshold_spread,
)
from detectors.windows import concat
from experiments.campaign import CampaignConfig, run_campaign
from experiments.campaign.hours import HoursManifest, iter_hours, load_manifest
from experiments.campaign.runner import EFFICIENCY_NOTE, efficiency_line, job_parallelism
from experiments.campaign.sessions import load_session, session_commands, twin_rate, twin_sessions
from experiments.executor import LocalExecutor
from experiments.jsonio import finite
from experiments.sequential.streams import clean_state, run_streams, window_end_times
from experiments.stages import code_fingerprint, progress_bar
from twin.atomic import atomic_path, write_text
from twin.autonomous import check_mode
from twin.injection import POINTS, Injection, nominal_magnitude
from twin.model import Twin
from twin.params import TwinParams
from twin.throughput import stage_efficiency
from twin.timebase import TICKS_PER_S, decisions_per_hour, frame_rate, window_seconds

#: Sources whose text decides the trials' and the adaptive runs' numbers.
CODE = ("twin/*.py", "models/*.xml", "detectors/*.py", "experiments/campaign/*.py", "experiments/sequential/*.py")
VERSION = 1


@dataclass(frozen=True)
class SequentialConfig:
    """Everything that decides a sequential evaluation's numbers (module docstring)."""

    mode: str = "teleoperation"
    detectors: tuple[str, ...] = UNLEARNED_DETECTORS
    points: tuple[str, ...] = POINTS
    patterns: tuple[str, ...] = ("step", "ramp")
    magnitudes_deg: tuple[float, ...] = (0.1, 0.3, 1.0, 3.0)
    sessions: int = 4
    start_s: float = 10.0
    horizon_s: float = 30.0
    ramp_s: float = 10.0
    adaptive_points: tuple[str, ...] = POINTS
    adaptive_final_deg: tuple[float, ...] = (0.3, 1.0, 3.0)
    adaptive_seconds: float = 600.0
    budgets_per_hour: tuple[float, ...] = BUDGETS_PER_HOUR
    segment_s: float = 30.0
    seed: int = 0
    campaign: dict[str, Any] = field(default_factory=dict)  #: CampaignConfig fields overriding the preset's

    def __post_init__(self) -> None:
        check_mode(self.mode)
        for name in ("detectors", "points", "patterns", "magnitudes_deg", "adaptive_points", "adaptive_final_deg",
                     "budgets_per_hour"):
            v = getattr(self, name)
            if isinstance(v, list):
                object.__setattr__(self, name, tuple(v))
        for d in self.detectors:
            if detector_spec(d).scale != "window":
                raise ValueError(f"SequentialConfig.detectors: {d!r} is not a window detector")
        bad = [p for p in (*self.points, *self.adaptive_points) if p not in POINTS]
        if bad:
            raise ValueError(f"SequentialConfig points {bad}: expected some of {', '.join(POINTS)}")
        if any(q not in ("step", "ramp") for q in self.patterns) or not self.patterns:
            raise ValueError(f"SequentialConfig.patterns {self.patterns}: expected step and/or ramp")
        if not self.magnitudes_deg or min(self.magnitudes_deg) <= 0 or min(self.adaptive_final_deg, default=1) <= 0:
            raise ValueError("SequentialConfig: magnitudes must be positive degrees")
        if self.sessions < 1 or self.horizon_s <= 0 or self.ramp_s <= 0 or self.start_s <= 1.0:
            raise ValueError("SequentialConfig: need sessions >= 1, horizon_s > 0, ramp_s > 0, start_s > 1 s")
        if self.adaptive_seconds < 0 or self.segment_s < 1.0:
            raise ValueError("SequentialConfig: need adaptive_seconds >= 0 and segment_s >= 1 s")

    def campaign_config(self) -> CampaignConfig:
        """The campaign whose sessions and clean hours this evaluation uses."""
        base = CampaignConfig.sequential(self.mode)
        cfg = replace(base, detectors=self.detectors, streams=("observation",), budgets_per_hour=self.budgets_per_hour)
        return replace(cfg, **self.campaign) if self.campaign else cfg

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def key(self, part: str = "trials") -> str:
        """Key of the persistent trials (``trials``: every field but the adaptive attacker's) or of
        the adaptive runs (``adaptive``: every field but the persistent trials'), with the code."""
        import hashlib

        d = self.to_dict()
        adaptive_fields = {"adaptive_points", "adaptive_final_deg", "adaptive_seconds"}
        trial_fields = {"points", "patterns", "magnitudes_deg", "sessions", "horizon_s", "ramp_s"}
        drop = adaptive_fields if part == "trials" else trial_fields
        doc = {"version": VERSION, "part": part, "config": {k: v for k, v in d.items() if k not in drop},
               "code": code_fingerprint(CODE)}
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]



# ------------------------------------------------------------------------------------- stages


def _detectors(report: dict[str, Any], names: tuple[str, ...]) -> dict[str, Any]:
    root = Path(report["output"]) / "models"
    out = {}
    for n in names:
        path = root / f"observation-{n}{detector_spec(n).suffix}"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: the campaign did not leave a fitted {n} model")
        out[n] = detector_spec(n).load(path)
    return out


def _standardisers(out: Path, report: dict[str, Any], dets: dict[str, Any]) -> dict[str, Standardiser]:
    root = out / f"sessions-{report['keys']['sessions']}" / "validation"
    files = sorted(root.glob("*.npz"))
    if not files:
        raise FileNotFoundError(f"{root}: no validation sessions to standardise the scores on")
    clean = concat([load_session(f).clean for f in files])
    return {n: Standardiser.fit(d.score(clean)) for n, d in dets.items()}


def _conditions(manifest: HoursManifest, session: np.ndarray) -> np.ndarray:
    """The lane condition (``generator/load``) of each clean-hour decision, from its lane's name."""
    condition = {ln.name: f"{ln.generator}/{ln.load}" for ln in manifest.lanes}
    return np.array([condition[s] for s in session.tolist()], dtype=object)


def _rates_by_condition(conditions: np.ndarray, session: np.ndarray, t_start: np.ndarray, split: np.ndarray,
                        z: np.ndarray, budgets: list[Any], rate: float) -> dict[str, list[dict[str, Any]]]:
    """Per lane condition (``conditions``: per decision, ``_conditions``) the measured false-alarm
    rate at each budget's threshold on that condition's measurement streams: a budget is an
    average over the clean hours' mix of procedures, and the rate one procedure type sees can
    differ from it."""
    out: dict[str, list[dict[str, Any]]] = {}
    for c in sorted(set(conditions.tolist())):
        m = conditions == c
        meas = streams_of(session[m], t_start[m], split[m], z[m], "measurement", window_seconds(rate))
        if not meas:
            continue
        hours = sum(len(x) for x in meas) / decisions_per_hour(rate)
        rows = []
        for b in budgets:
            if b.threshold is None:
                continue
            k, r, ci = measured_rate(meas, b.threshold, rate)
            rows.append({"budget_per_h": b.budget_per_h, "hours": hours, "alarms": k, "rate_per_h": r, "rate_ci": list(ci)})
        out[c] = rows
    return out


def clean_hour_budgets(out: Path, report: dict[str, Any], dets: dict[str, Any], std: dict[str, Standardiser],
                       budgets: tuple[float, ...], progress: bool = False) -> dict[str, Any]:
    """Per detector: the CUSUM budgets (thresholds, measured rates) and the stream counts."""
    hkey = report["keys"]["hours"]
    if hkey is None:
        raise ValueError("the campaign has no clean hours: no budget can be set")
    root = out / f"hours-{hkey}"
    manifest = load_manifest(root)
    if manifest is None:
        raise FileNotFoundError(f"{root}: the clean hours are not complete")
    rate = manifest.row_rate_hz
    parts: dict[str, list[np.ndarray]] = {n: [] for n in dets}
    meta: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    bar = progress_bar(progress, len(manifest.files), "score clean hours", "chunk")
    for split, w in iter_hours(root, manifest, "observation"):
        meta.append((np.asarray(w.session), np.asarray(w.t_start), np.asarray(split)))
        for n, d in dets.items():
            parts[n].append(std[n].z(d.score(w)))
        bar.update(1)
    bar.close()
    session = np.concatenate([m[0] for m in meta])
    t_start = np.concatenate([m[1] for m in meta])
    split = np.concatenate([m[2] for m in meta])
    conditions = _conditions(manifest, session)
    res: dict[str, Any] = {}
    for n in dets:
        z = np.concatenate(parts[n])
        cal = streams_of(session, t_start, split, z, "calibration", window_seconds(rate))
        meas = streams_of(session, t_start, split, z, "measurement", window_seconds(rate))
        bs = [sequential_budget(cal, meas, b, rate) for b in budgets]
        res[n] = {"budgets": [asdict(b) for b in bs], "threshold_spread": threshold_spread(cal, meas, budgets, rate),
                  "rate_by_condition": _rates_by_condition(conditions, session, t_start, split, z, bs, rate),
                  "calibration_streams": len(cal), "measurement_streams": len(meas),
                  "clean_z_mean": {"calibration": float(np.mean(np.concatenate(cal))) if cal else None,
                                   "measurement": float(np.mean(np.concatenate(meas))) if meas else None}}
    return {"row_rate_hz": rate, "hours": manifest.hours, "decisions": manifest.decisions, "detectors": res}


def _save_streams(path: Path, streams: list[Any], dets: dict[str, Any], rate: float) -> None:
    arrays: dict[str, np.ndarray] = {}
    for k, st in enumerate(streams):
        ws = st.window_set()
        t_row, phys = st.rows()
        arrays[f"{k}.end"] = window_end_times(ws, rate)
        arrays[f"{k}.t_row"] = t_row
        arrays[f"{k}.phys"] = phys
        for n, d in dets.items():
            arrays[f"{k}.score.{n}"] = d.score(ws) if len(ws) else np.zeros(0)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def _trial_specs(cfg: SequentialConfig, ccfg: CampaignConfig, params: TwinParams, session_index: int,
                 onset_rng: np.random.Generator, t0: float, rate: float) -> list[tuple[str, Injection]]:
    out = []
    for point in cfg.points:
        for pattern in cfg.patterns:
            joint = ccfg.joint_of(pattern)
            for deg in cfg.magnitudes_deg:
                onset = t0 + float(onset_rng.uniform(0.0, window_seconds(rate)))
                end = onset + cfg.ramp_s if pattern == "ramp" else None
                inj = Injection(point, pattern, joint, nominal_magnitude(point, joint, deg, params.gains), onset, end,
                                seed=session_index)
                out.append((f"{point}/{pattern}/{deg:g}", inj))
    return out


def persistent_trials(cfg: SequentialConfig, ccfg: CampaignConfig, params: TwinParams, dets: dict[str, Any],
                      root: Path, threads: int | None, progress: bool,
                      tally: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    """Simulate (or load) every test session's trials; per trial its meta and the stored file;
    ``tally`` gets the ticks the engine stepped."""
    rate = twin_rate(ccfg, params)
    tests = [s for s in twin_sessions(ccfg) if s.split == "test"][: cfg.sessions]
    if len(tests) < cfg.sessions:
        raise ValueError(f"the campaign has {len(tests)} test sessions, {cfg.sessions} asked for")
    row_ticks = TICKS_PER_S / rate
    tick0 = int(round(round(cfg.start_s * rate / 5) * 5 * row_ticks))  # a frame's row
    t0 = tick0 / TICKS_PER_S
    n_trials = len(cfg.points) * len(cfg.patterns) * len(cfg.magnitudes_deg)
    bar = progress_bar(progress, len(tests) * (n_trials + 1) * cfg.horizon_s, f"persistent trials ({cfg.mode})", "trial-s")
    meta = []
    twins: dict[str, Twin] = {}
    for k, s in enumerate(tests):
        rng = np.random.default_rng([cfg.seed, k, 4242])
        specs = _trial_specs(cfg, ccfg, params, k, rng, t0, rate)
        path = root / f"trials-{s.name}.npz"
        if not path.is_file():
            twin = twins.setdefault(s.load, Twin(s.load, params, servo_in_engine=True))
            cmds = session_commands(s.generator, t0 + cfg.horizon_s + 1.0, s.seed)
            state = clean_state(twin, cfg.mode, cmds, tick0, rate, threads, tally=tally)
            streams = run_streams(twin, cfg.mode, cmds, state, tick0, [None] + [i for _, i in specs],
                                  ["clean"] + [n for n, _ in specs], cfg.horizon_s, rate, ccfg.torque_logging,
                                  cfg.segment_s, threads, progress=bar.update, tally=tally)
            _save_streams(path, streams, dets, rate)
        else:
            bar.update((n_trials + 1) * cfg.horizon_s)
        meta.append({"session": s.name, "file": path, "trials": [("clean", None)] + specs})
    bar.close()
    return meta


def _first_at_or_after(t: np.ndarray, phys: np.ndarray, onset: float, level: float) -> float | None:
    hit = np.flatnonzero((t >= onset - 1e-9) & (phys >= level))
    return float(t[hit[0]] - onset) if len(hit) else None


def _quantiles(x: list[float]) -> dict[str, float | None]:
    if not x:
        return {"median": None, "q25": None, "q75": None, "min": None, "max": None}
    a = np.asarray(x, float)
    return {"median": float(np.median(a)), "q25": float(np.quantile(a, 0.25)), "q75": float(np.quantile(a, 0.75)),
            "min": float(a.min()), "max": float(a.max())}


def trial_rows(cfg: SequentialConfig, meta: list[dict[str, Any]], budgets: dict[str, Any], std: dict[str, Standardiser],
               rate: float) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The operating-point rows and the clean trials' false alarms within the horizon."""
    from detectors.sequential import cusum

    fr = frame_rate(rate)
    acc: dict[tuple[str, str, float, str, float], list[dict[str, Any]]] = {}
    clean_alarms = []
    for m in meta:
        with np.load(m["file"]) as z:
            for k, (name, inj) in enumerate(m["trials"]):
                end, t_row, phys = z[f"{k}.end"], z[f"{k}.t_row"], z[f"{k}.phys"]
                for det in cfg.detectors:
                    path = cusum(std[det].z(z[f"{k}.score.{det}"]))[0]
                    hs = [b["threshold"] for b in budgets[det]["budgets"]]
                    firsts = first_crossings(path, hs)
                    if inj is None:
                        clean_alarms.append({"session": m["session"], "detector": det,
                                             "alarms_within_horizon": {str(b["budget_per_h"]): f is not None
                                                                       for b, f in zip(budgets[det]["budgets"], firsts)}})
                        continue
                    deg = float(name.split("/")[2])
                    t05 = _first_at_or_after(t_row, phys, inj.onset, 0.5)
                    t1 = _first_at_or_after(t_row, phys, inj.onset, 1.0)
                    for b, f in zip(budgets[det]["budgets"], firsts):
                        t_alarm = None if f is None else float(end[f])
                        at = None
                        if t_alarm is not None:
                            at = float(phys[min(len(phys) - 1, int(np.searchsorted(t_row, t_alarm - 1e-9)))])
                        acc.setdefault((inj.point, inj.pattern, deg, det, b["budget_per_h"]), []).append({
                            "alarm_s": None if t_alarm is None else t_alarm - inj.onset, "tip_mm": at,
                            "t05": t05, "t1": t1, "peak_mm": float(phys[t_row >= inj.onset].max(initial=0.0))})
    rows = []
    for (point, pattern, deg, det, bph), trials in sorted(acc.items(), key=lambda kv: (cfg.points.index(kv[0][0]),
                                                                                      kv[0][1], kv[0][2], kv[0][3],
                                                                                      -kv[0][4])):
        b = next(x for x in budgets[det]["budgets"] if x["budget_per_h"] == bph)
        alarmed = [t for t in trials if t["alarm_s"] is not None]
        crossing = [t for t in trials if t["t1"] is not None]
        before = [t for t in crossing if t["alarm_s"] is not None and t["alarm_s"] < t["t1"]]
        rows.append({
            "mode": cfg.mode, "point": point, "pattern": pattern, "magnitude_deg": deg,
            "detector": sequential_name(det), "base_detector": det, "budget_per_h": bph,
            "threshold": b["threshold"], "estimable": b["estimable"], "rate_per_h": b["rate_per_h"],
            "rate_ci": b["rate_ci"], "n_trials": len(trials),
            "detection_probability": len(alarmed) / len(trials) if b["threshold"] is not None else None,
            "delay_frames": _quantiles([t["alarm_s"] * fr for t in alarmed]),
            "tip_mm_at_detection": _quantiles([t["tip_mm"] for t in alarmed]),
            "peak_physical_mm": _quantiles([t["peak_mm"] for t in trials]),
            "t_0p5mm_s": _quantiles([t["t05"] for t in trials if t["t05"] is not None])["median"],
            "t_1mm_s": _quantiles([t["t1"] for t in trials if t["t1"] is not None])["median"],
            "n_crossing_1mm": len(crossing),
            "before_1mm": len(before) / len(crossing) if crossing and b["threshold"] is not None else None,
        })
    return rows, clean_alarms


def goal(cfg: SequentialConfig, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (point, pattern, detector, budget): caught before 1 mm (module docstring)."""
    out = []
    keys = sorted({(r["point"], r["pattern"], r["detector"], r["budget_per_h"]) for r in rows},
                  key=lambda k: (cfg.points.index(k[0]), k[1], k[2], -k[3]))
    for p, q, d, b in keys:
        rs = [r for r in rows if (r["point"], r["pattern"], r["detector"], r["budget_per_h"]) == (p, q, d, b)]
        crossing = sum(r["n_crossing_1mm"] for r in rs)
        caught = sum(round(r["before_1mm"] * r["n_crossing_1mm"]) for r in rs if r["before_1mm"] is not None)
        est = all(r["estimable"] for r in rs)
        frac = caught / crossing if crossing and rs[0]["threshold"] is not None else None
        out.append({"mode": cfg.mode, "point": p, "pattern": q, "detector": d, "budget_per_h": b, "estimable": est,
                    "moves_1mm": crossing > 0, "trials_crossing_1mm": crossing, "caught_before_1mm_fraction": frac,
                    "caught_before_1mm": bool(est and frac is not None and frac >= 1.0),
                    "magnitudes_moving_1mm": [r["magnitude_deg"] for r in rs if r["n_crossing_1mm"] > 0]})
    return out


def adaptive(cfg: SequentialConfig, ccfg: CampaignConfig, params: TwinParams, dets: dict[str, Any],
             std: dict[str, Standardiser], budgets: dict[str, Any], root: Path, threads: int | None,
             progress: bool, tally: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    """The adaptive attacker's rows: per (point, detector, budget) ``undetected_tip_mm``;
    ``tally`` gets the ticks the engine stepped."""
    from detectors.sequential import cusum

    if cfg.adaptive_seconds <= 0 or not cfg.adaptive_points:
        return []
    root.mkdir(parents=True, exist_ok=True)
    rate = twin_rate(ccfg, params)
    s = next(x for x in twin_sessions(ccfg) if x.split == "test")
    tick0 = int(round(round(cfg.start_s * rate / 5) * 5 * TICKS_PER_S / rate))
    t0 = tick0 / TICKS_PER_S
    onset = t0 + 0.5 * window_seconds(rate)
    joint = ccfg.joint_of("ramp")
    top = {d: max((b["threshold"] for b in budgets[d]["budgets"] if b["threshold"] is not None), default=None)
           for d in cfg.detectors}
    twin = Twin(s.load, params, servo_in_engine=True)
    cmds = session_commands(s.generator, t0 + cfg.adaptive_seconds + 1.0, s.seed)
    state = None
    rows = []
    bar = progress_bar(progress, len(cfg.adaptive_points) * (len(cfg.adaptive_final_deg) + 1) * cfg.adaptive_seconds,
               f"adaptive attacker ({cfg.mode})", "trial-s")
    for point in cfg.adaptive_points:
        path = root / f"adaptive-{point}.npz"
        injs = [Injection(point, "ramp", joint, nominal_magnitude(point, joint, deg, params.gains), onset,
                          onset + cfg.adaptive_seconds) for deg in cfg.adaptive_final_deg]
        if not path.is_file():
            state = state or clean_state(twin, cfg.mode, cmds, tick0, rate, threads, tally=tally)

            scored: dict[tuple[str, str], tuple[int, list[np.ndarray]]] = {}

            def stop(streams: list[Any], scored: dict = scored) -> bool:
                """Whether every ramp has crossed every detector's highest threshold (the windows
                are scored once each, as they arrive: a window's score does not depend on others)."""
                done = True
                for st in streams:
                    if st.injection is None:
                        continue
                    for d in cfg.detectors:
                        n, parts = scored.get((st.name, d), (0, []))
                        new = st.windows[n:]
                        if new:
                            parts = parts + [dets[d].score(concat(new))]
                            scored[(st.name, d)] = (len(st.windows), parts)
                        if top[d] is None:
                            continue
                        if not parts or not (cusum(std[d].z(np.concatenate(parts)))[0] > top[d]).any():
                            done = False
                return done

            streams = run_streams(twin, cfg.mode, cmds, state, tick0, [None, *injs],
                                  ["clean"] + [f"{point}/{d:g}" for d in cfg.adaptive_final_deg],
                                  cfg.adaptive_seconds, rate, ccfg.torque_logging, cfg.segment_s, threads,
                                  after_segment=stop, progress=bar.update, tally=tally)
            _save_streams(path, streams, dets, rate)
        else:
            bar.update((len(cfg.adaptive_final_deg) + 1) * cfg.adaptive_seconds)
        with np.load(path) as z:
            for det in cfg.detectors:
                for b in budgets[det]["budgets"]:
                    best: dict[str, Any] | None = None
                    per_rate = []
                    fc = first_crossings(cusum(std[det].z(z[f"0.score.{det}"]))[0], [b["threshold"]])[0]
                    t_clean = None if fc is None else float(z["0.end"][fc]) - onset  # the clean stream's own alarm
                    for k, (deg, inj) in enumerate(zip(cfg.adaptive_final_deg, injs), start=1):
                        end, t_row, phys = z[f"{k}.end"], z[f"{k}.t_row"], z[f"{k}.phys"]
                        f = first_crossings(cusum(std[det].z(z[f"{k}.score.{det}"]))[0], [b["threshold"]])[0]
                        t_alarm = None if f is None else float(end[f])
                        upto = (t_row >= inj.onset) & (t_row < (np.inf if t_alarm is None else t_alarm))
                        reached = float(phys[upto].max(initial=0.0))
                        after = None if t_alarm is None else t_alarm - inj.onset
                        entry = {"final_deg": deg, "rate_deg_per_s": deg / cfg.adaptive_seconds, "alarm_after_s": after,
                                 "simulated_s": float(t_row[-1] - inj.onset) if len(t_row) else 0.0,
                                 "undetected_tip_mm": reached, "censored": t_alarm is None,
                                 "before_clean_alarm": None if after is None else
                                 (t_clean is None or after < t_clean - 1e-9)}
                        per_rate.append(entry)
                        if best is None or reached > best["undetected_tip_mm"]:
                            best = entry
                    rows.append({"mode": cfg.mode, "point": point, "detector": sequential_name(det), "base_detector": det,
                                 "budget_per_h": b["budget_per_h"], "estimable": b["estimable"],
                                 "threshold": b["threshold"],
                                 "undetected_tip_mm": None if b["threshold"] is None or best is None
                                 else best["undetected_tip_mm"],
                                 "censored": None if best is None else best["censored"],
                                 "best_rate_deg_per_s": None if best is None else best["rate_deg_per_s"],
                                 "clean_stream_alarm_after_s": t_clean,
                                 "set_by_false_alarm": None if best is None or best["alarm_after_s"] is None
                                 else not best["before_clean_alarm"],
                                 "rates": per_rate})
    bar.close()
    return rows


def _git_state() -> dict[str, Any]:
    """The checkout's commit and whether its tracked files differ from it (None outside git)."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True).stdout
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True,
                               text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return {"commit": None, "dirty": None}
    return {"commit": head.strip(), "dirty": bool(dirty.strip())}


def run_sequential(cfg: SequentialConfig, out: str | Path, params: TwinParams | None = None, threads: int | None = None,
                   progress: bool = False, log: Callable[[str], None] | None = None,
                   step_rate_seconds: float = 0.0) -> dict[str, Any]:
    """Run (or resume) the sequential evaluation of ``cfg``; returns the report (JSON-safe)."""
    say = log or (lambda _m: None)
    t_run = time.perf_counter()
    params = params or TwinParams.default()
    out = Path(out)
    step_rate = None
    if step_rate_seconds > 0:
        from twin.throughput import mj_step_rate

        step_rate = mj_step_rate("500g", step_rate_seconds)
    ccfg = cfg.campaign_config()
    wall: dict[str, float] = {}
    t = time.perf_counter()
    say(f"campaign {ccfg.name}: sessions, clean hours, fitted detectors")
    report = run_campaign(ccfg, out, threads=threads, params=params, progress=progress, log=say, step_rate=step_rate).to_json()
    wall["campaign_s"] = time.perf_counter() - t
    _, parallel = job_parallelism(LocalExecutor(1), threads)
    stepped = {"persistent_trials": 0, "adaptive": 0}  # ticks the engine stepped, per stage

    def counter(stage: str) -> Callable[[int], None]:
        def add(ticks: int) -> None:
            stepped[stage] += ticks
        return add
    efficiency = dict(report["timings"].get("efficiency", {}))
    root = out / f"sequential-{cfg.key()}"
    root.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    dets = _detectors(report, cfg.detectors)
    std = _standardisers(out, report, dets)
    budgets = clean_hour_budgets(out, report, dets, std, cfg.budgets_per_hour, progress)
    wall["budgets_s"] = time.perf_counter() - t
    t = time.perf_counter()
    say("persistent trials")
    meta = persistent_trials(cfg, ccfg, params, dets, root, threads, progress, tally=counter("persistent_trials"))
    wall["persistent_trials_s"] = time.perf_counter() - t
    rows, clean_alarms = trial_rows(cfg, meta, budgets["detectors"], std, budgets["row_rate_hz"])
    t = time.perf_counter()
    say("adaptive attacker")
    adapt = adaptive(cfg, ccfg, params, dets, std, budgets["detectors"], out / f"sequential-adaptive-{cfg.key('adaptive')}",
                     threads, progress, tally=counter("adaptive"))
    wall["adaptive_s"] = time.perf_counter() - t
    for stage, n in stepped.items():
        if n:
            efficiency[stage] = stage_efficiency(n, wall[f"{stage}_s"], step_rate, parallel, params.substeps)
            say(efficiency_line(stage.replace("_", " "), efficiency[stage]))
    wall["this_run_wall_s"] = time.perf_counter() - t_run
    rep = finite({
        "mode": cfg.mode, "git": _git_state(), "config": cfg.to_dict(), "campaign_config": ccfg.to_dict(),
        "campaign_keys": report["keys"],
        "keys": {"trials": cfg.key("trials"), "adaptive": cfg.key("adaptive")}, "drift": DRIFT,
        "row_rate_hz": budgets["row_rate_hz"],
        "clean_hours": {"hours": budgets["hours"], "decisions": budgets["decisions"]},
        "sequential_budgets": {sequential_name(d): v for d, v in budgets["detectors"].items()},
        "rows": rows, "goal": goal(cfg, rows), "clean_trial_alarms": clean_alarms, "adaptive": adapt,
        "timings": {**wall, "mj_step_per_s": step_rate, "efficiency": efficiency, "efficiency_note": EFFICIENCY_NOTE,
                    "note": "this run's stages; a resumed stage takes only the time to load it"},
        "campaign_timings": report["timings"],
        "definitions": __doc__,
    })
    write_text(root / f"report-{cfg.key('adaptive')}.json", json.dumps(rep, indent=1) + "\n")
    return rep
