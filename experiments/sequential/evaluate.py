"""The sequential evaluation: CUSUM operating points on clean hours, persistent attacks, and the
adaptive attacker, in one mode (teleoperation or autonomous).

Stages (each resumable from its files under ``out``):

1. **Campaign** (experiments.campaign.run_campaign on ``CampaignConfig.sequential(mode)`` with
   the chosen detectors, observation stream): the training sessions the window detectors are
   fitted on, the validation sessions whose clean windows fix each detector's standardiser
   (held out from the fit), and the clean procedure hours (calibration, measurement).
2. **Budgets**: each detector scores every clean-hour window; the calibration and measurement
   windows are cut into streams (per lane, time order: an hour of a lane each with the preset's
   ``clean_stream_s``, else one command segment each; detectors.sequential.stream_parts) and the
   CUSUM's threshold is set per budget on the calibration streams and measured on the
   measurement streams, other lanes with other seeds (detectors.sequential.sequential_budget:
   Clopper-Pearson and a cluster bootstrap resampling streams within their generator/load, >= 10
   expected alarms on both splits).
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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from detectors.base import Detector, RowDetector
from detectors.control_law import ControlLaw, undetected_counts
from detectors.evaluation import AlarmBudget, alarm_budget, clopper_pearson
from detectors.full_rate import Jerk, RowLaw
from detectors.registry import spec as detector_spec
from detectors.sequential import (
    DRIFT,
    Standardiser,
    cusum,
    first_crossings,
    full_rate_name,
    largest_undetected_z,
    measured_rate,
    sequential_budget,
    sequential_name,
    stream_parts,
    streams_of,
    threshold_spread,
    union,
)
from detectors.windows import concat
from experiments.campaign import CampaignConfig, run_campaign
from experiments.campaign.hours import MANIFEST, hour_clusters
from experiments.campaign.runner import EFFICIENCY_NOTE, efficiency_line, job_parallelism, rate_probe
from experiments.campaign.sessions import SessionSpec, load_session, session_commands, twin_rate, twin_sessions
from experiments.executor import LocalExecutor
from experiments.jsonio import finite
from experiments.records import plain_budget
from experiments.sequential.config import SequentialConfig
from experiments.sequential.inputs import CampaignInputs, HoursInputs, campaign_inputs, clean_hours_inputs
from experiments.sequential.record import (
    AdaptiveRate,
    AdaptiveRow,
    CleanHourBudgets,
    CleanTrialAlarms,
    ConditionRate,
    DetectorBudgets,
    GitState,
    GoalRow,
    Quantiles,
    RealMotionCheck,
    SequentialMetadata,
    SequentialReport,
    SequentialResults,
    SequentialTimings,
    SplitMean,
    StageEfficiency,
    StageKeys,
    ThresholdSpread,
    TrialRow,
)
from experiments.sequential.streams import Stream, clean_state, run_streams, window_end_times
from experiments.stages import StageStore, progress_bar
from twin.atomic import atomic_path, write_text
from twin.autonomous import AutoState
from twin.injection import TORQUE_POINTS, Injection, nominal_magnitude, servo_joint_stiffness
from twin.kinematics import tip_mm_per_unit
from twin.model import Twin
from twin.params import ServoGains, TwinParams
from twin.throughput import stage_efficiency
from twin.timebase import TICKS_PER_S, WINDOW_ROWS, decisions_per_hour, frame_rate, window_seconds
from twin.transmission import JOINTS, NM_PER_COUNT, POSITIONING
from twin.trial import logged_torque

__all__ = ["SequentialConfig", "run_sequential"]

#: What a cluster of the CUSUM budgets' bootstrap is (AlarmBudget.cluster_unit).
STREAM_UNIT = "clean stream within generator/load"
#: The any-alarm monitor's name among the detectors' (issue 24 item 4): the CUSUMs of every
#: detector of the evaluation over the same decisions, an alarm when any passes its threshold,
#: every detector's threshold at a budget the same multiple c of its own single-detector threshold
#: at that budget (detectors.sequential.union with those thresholds as weights), and c set on the
#: clean calibration hours so that the union holds the budget, its rate measured on the clean
#: measurement hours like every single detector's. Its ``threshold`` in the rows is c.
UNION = "any"


def monitors(detectors: Sequence[str]) -> tuple[str, ...]:
    """The monitors an evaluation of ``detectors`` reports: each detector's CUSUM, and with two or
    more the any-alarm monitor over all of them (``UNION``)."""
    return (*detectors, UNION) if len(detectors) > 1 else tuple(detectors)


def all_monitors(cfg: SequentialConfig) -> tuple[str, ...]:
    """Every monitor an evaluation of ``cfg`` reports: the window detectors' CUSUMs (and their
    union, ``monitors``), then the full-rate detectors' row thresholds."""
    return (*monitors(cfg.detectors), *cfg.full_rate)


def monitor_name(cfg: SequentialConfig, det: str) -> str:
    """The report's name of monitor ``det``: ``full_rate[...]`` for a full-rate detector, else
    ``sequential_cusum[...]``."""
    return full_rate_name(det) if det in cfg.full_rate else sequential_name(det)


def union_weights(singles: dict[str, DetectorBudgets], detectors: Sequence[str], budget_per_h: float) -> np.ndarray | None:
    """The union's weights at ``budget_per_h``: each detector's own threshold there (None when one has none)."""
    w = [singles[d].budget(budget_per_h).threshold for d in detectors]
    return None if any(x is None for x in w) else np.array(w, float)


def first_alarms(name: str, scores: dict[str, np.ndarray], std: dict[str, Standardiser],
                 budgets: dict[str, DetectorBudgets], at: Sequence[AlarmBudget]) -> list[int | None]:
    """Monitor ``name``'s first alarm (decision index; None: none) on one stream of raw ``scores``
    per detector, at each budget of ``at`` (its thresholds): a detector's CUSUM path once, the
    union's per budget with that budget's weights (``union_weights``)."""
    if name != UNION:
        return first_crossings(cusum(std[name].z(scores[name]))[0], [b.threshold for b in at])
    dets = list(std)
    zs = [std[d].z(scores[d]) for d in dets]
    out: list[int | None] = []
    for b in at:
        w = union_weights(budgets, dets, b.budget_per_h)
        out.append(None if w is None or b.threshold is None else
                   first_crossings(cusum(union(zs, w))[0], [b.threshold])[0])
    return out


def alarm_times(det: str, st: ScoredStream, std: dict[str, Standardiser], budgets: dict[str, DetectorBudgets],
                at: Sequence[AlarmBudget], full_rate: Sequence[str] = ()) -> list[float | None]:
    """Monitor ``det``'s first alarm time (s, session clock; None: none) on stream ``st`` at each
    budget of ``at``: a window monitor's at its alarming window's last frame (``first_alarms``), a
    full-rate detector's (``full_rate``) at the first row whose score passes the threshold."""
    if det not in full_rate:
        return [None if f is None else float(st.end[f]) for f in first_alarms(det, st.scores, std, budgets, at)]
    if det not in st.row_scores:
        raise ValueError(f"a stored stream has no row scores of {det!r} (written before the full-rate detectors): "
                         "simulate the stage again")
    s = st.row_scores[det]
    out: list[float | None] = []
    for b in at:
        hit = np.flatnonzero(s > b.threshold) if b.threshold is not None else np.zeros(0, np.int64)
        out.append(float(st.t_row[hit[0]]) if len(hit) else None)
    return out


# ------------------------------------------------------------------------------------- stages


def _detectors(camp: CampaignInputs, names: tuple[str, ...]) -> dict[str, Detector]:
    out = {}
    for n in names:
        path = camp.model_path(n, detector_spec(n).suffix)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: the campaign did not leave a fitted {n} model")
        out[n] = detector_spec(n).load(path)
    return out


def row_detectors(cfg: SequentialConfig, dets: dict[str, Detector], rate: float) -> dict[str, RowDetector]:
    """The full-rate detectors of ``cfg`` for logs at ``rate`` rows/s: the jerk statistics fitted on the
    real run, the row control-law check from the campaign's fitted ``control_law``."""
    law = dets.get(LAW)
    return {n: detector_spec(n).fit_rows(None, rate, law if isinstance(law, ControlLaw) else None) for n in cfg.full_rate}


def _standardisers(out: Path, camp: CampaignInputs, dets: dict[str, Detector]) -> dict[str, Standardiser]:
    root = camp.validation_folder(out)
    files = sorted(root.glob("*.npz"))
    if not files:
        raise FileNotFoundError(f"{root}: no validation sessions to standardise the scores on")
    clean = concat([load_session(f).clean for f in files])
    return {n: Standardiser.fit(d.score(clean)) for n, d in dets.items()}


def _conditions(condition: dict[str, str], session: np.ndarray) -> np.ndarray:
    """The lane condition (``generator/load``) of each clean-hour decision, from its lane's name
    (``condition``: lane name -> condition, experiments.sequential.inputs.lane_conditions)."""
    return np.array([condition[s] for s in session.tolist()], dtype=object)


def _rates_by_condition(conditions: np.ndarray, session: np.ndarray, t_start: np.ndarray, split: np.ndarray,
                        z: np.ndarray, budgets: Sequence[AlarmBudget],
                        rate: float, stream_s: float | None = None) -> dict[str, tuple[ConditionRate, ...]]:
    """Per lane condition (``conditions``: per decision, ``_conditions``) the measured false-alarm
    rate at each budget's threshold on that condition's measurement streams: a budget is an
    average over the clean hours' mix of procedures, and the rate one procedure type sees can
    differ from it."""
    out: dict[str, tuple[ConditionRate, ...]] = {}
    for c in sorted(set(conditions.tolist())):
        m = conditions == c
        meas = streams_of(session[m], t_start[m], split[m], z[..., m], "measurement", window_seconds(rate), stream_s)
        if not meas:
            continue
        hours = sum(x.shape[-1] for x in meas) / decisions_per_hour(rate)
        rows = []
        for b in budgets:
            if b.threshold is None:
                continue
            k, r, ci = measured_rate(meas, b.threshold, rate)
            rows.append(ConditionRate(b.budget_per_h, hours, k, r, (ci[0], ci[1])))
        out[c] = tuple(rows)
    return out


def _decision_meta(meta: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
                   hours: HoursInputs) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(lane, start stamp s, split, lane condition) of every clean-hour decision, from the chunks'
    (lane, start, split) in reading order."""
    session = np.concatenate([m[0] for m in meta])
    return (session, np.concatenate([m[1] for m in meta]), np.concatenate([m[2] for m in meta]),
            _conditions(hours.conditions, session))


def clean_hour_budgets(hours: HoursInputs, dets: dict[str, Detector], std: dict[str, Standardiser],
                       budgets: tuple[float, ...], progress: bool = False) -> CleanHourBudgets:
    """Per detector: the CUSUM budgets (thresholds, measured rates) and the stream counts; per
    detector with a ``clean_peak`` (the control-law check), the largest normalised clean residual
    per channel over the CALIBRATION hours (the split thresholds are set on), which the adaptive
    attacker's bound reads (``undetected_bound``), from the same pass over the clean hours."""
    rate = hours.row_rate_hz
    parts: dict[str, list[np.ndarray]] = {n: [] for n in dets}
    peaks: dict[str, np.ndarray] = {}
    meta: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    bar = progress_bar(progress, hours.files, "score clean hours", "chunk")
    for split, w in hours.chunks("observation"):
        meta.append((np.asarray(w.session), np.asarray(w.t_start), np.asarray(split)))
        cal = w.take(np.asarray(split) == "calibration")
        for n, d in dets.items():
            parts[n].append(std[n].z(d.score(w)))
            if isinstance(d, ControlLaw) and len(cal):
                peaks[n] = np.maximum(peaks.get(n, 0.0), d.clean_peak(cal))
        bar.update(1)
    bar.close()
    session, t_start, split, conditions = _decision_meta(meta, hours)
    res: dict[str, DetectorBudgets] = {}
    zs = {n: np.concatenate(parts[n]) for n in dets}
    cal_parts = stream_parts(session, t_start, split, "calibration", window_seconds(rate), hours.stream_s)
    meas_parts = stream_parts(session, t_start, split, "measurement", window_seconds(rate), hours.stream_s)
    strata = ([hours.conditions[str(ln)] for ln, _ in cal_parts], [hours.conditions[str(ln)] for ln, _ in meas_parts])

    def at(z: np.ndarray, budget: float) -> tuple[list[np.ndarray], list[np.ndarray], AlarmBudget]:
        cal, meas = [z[..., ix] for _, ix in cal_parts], [z[..., ix] for _, ix in meas_parts]
        return cal, meas, plain_budget(sequential_budget(cal, meas, budget, rate, calibration_strata=strata[0],
                                                         measurement_strata=strata[1], unit=STREAM_UNIT))

    for n in monitors(tuple(dets)):
        per: list[tuple[np.ndarray, list[np.ndarray], list[np.ndarray], AlarmBudget]] = []
        for b in budgets:
            w = union_weights(res, list(dets), b) if n == UNION else None
            z = zs[n] if n != UNION else union([zs[d] for d in dets], w if w is not None else np.ones(len(dets)))
            cal, meas, bud = at(z, b)
            if n == UNION and w is None:  # a member has no threshold at this budget: nor has the union
                bud = replace(bud, threshold=None, exceedances=None, rate_per_h=None, rate_ci=None, cluster_ci=None,
                              estimable=False, reason=f"not estimable: a detector has no threshold at {b:g}/h")
            per.append((z, cal, meas, bud))
        bs = tuple(p[3] for p in per)
        spread = tuple(ThresholdSpread.from_json(finite(threshold_spread(cal, meas, [b], rate)[0]),
                                                 f"threshold_spread of {n}") for b, (_, cal, meas, _) in zip(budgets, per))
        by_condition: dict[str, list[ConditionRate]] = {}
        for z, _, _, bud in per:
            for c, rows in _rates_by_condition(conditions, session, t_start, split, z, [bud], rate,
                                               hours.stream_s).items():
                by_condition.setdefault(c, []).extend(rows)
        cal, meas = per[0][1], per[0][2]
        raw = union([zs[d] for d in dets]) if n == UNION else zs[n]
        cal_raw, meas_raw = [raw[..., ix] for _, ix in cal_parts], [raw[..., ix] for _, ix in meas_parts]
        res[n] = DetectorBudgets(bs, spread, {c: tuple(r) for c, r in by_condition.items()}, len(cal), len(meas),
                                 SplitMean(float(np.mean(np.concatenate(cal_raw, axis=-1))) if cal_raw else None,
                                           float(np.mean(np.concatenate(meas_raw, axis=-1))) if meas_raw else None))
    return CleanHourBudgets(rate, hours.clean_hours, res, peaks)


def row_budgets(hours: HoursInputs, rdets: dict[str, RowDetector], budgets: tuple[float, ...],
                progress: bool = False) -> tuple[dict[str, DetectorBudgets], dict[str, np.ndarray]]:
    """Per full-rate detector the budgets of its row threshold on the clean hours, and the row
    control-law check's largest normalised clean residual per motor over the calibration rows.

    A full-rate monitor decides every row: it alarms at the first row whose score passes its
    threshold. Its false alarms are counted per clean-hour decision (the ``WINDOW_ROWS`` rows of
    one window, 1.5 s at 100 rows/s): a decision whose rows hold any score above the threshold is
    one alarm, as an operator would see one alarm, not several, for a burst of rows. So the
    threshold at a budget is the window budgets' (detectors.evaluation.alarm_budget, Clopper-Pearson
    and the cluster bootstrap over the lanes' command segments) on each decision's largest row
    score; blocks straddling two decisions count twice (conservative)."""
    rate = hours.row_rate_hz
    maxima: dict[str, list[np.ndarray]] = {n: [] for n in rdets}
    peaks: dict[str, np.ndarray] = {}
    meta: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    bar = progress_bar(progress, hours.files, "score clean-hour rows", "chunk")
    for split, session, t_start, rows in hours.row_chunks():
        meta.append((np.asarray(session), np.asarray(t_start, float), np.asarray(split)))
        cal = np.asarray(split) == "calibration"
        for n, d in rdets.items():
            maxima[n].append(d.block_scores(rows))
            if isinstance(d, RowLaw) and cal.any():
                peaks[n] = np.maximum(peaks.get(n, 0.0), d.clean_peak(rows[cal]))
        bar.update(1)
    bar.close()
    session, t_start, split, conditions = _decision_meta(meta, hours)
    cal_m, meas_m = split == "calibration", split == "measurement"
    clusters = {k: hour_clusters(hours.manifest, session[m], t_start[m]) for k, m in (("cal", cal_m), ("meas", meas_m))}
    n_streams = [len(stream_parts(session, t_start, split, want, window_seconds(rate), hours.stream_s))
                 for want in ("calibration", "measurement")]
    dph = decisions_per_hour(rate)
    out: dict[str, DetectorBudgets] = {}
    for n in rdets:
        m = np.concatenate(maxima[n])
        bs = tuple(plain_budget(alarm_budget(m[cal_m], m[meas_m], b, rate, calibration_clusters=clusters["cal"],
                                             measurement_clusters=clusters["meas"])) for b in budgets)
        by_condition: dict[str, tuple[ConditionRate, ...]] = {}
        for c in sorted(set(conditions.tolist())):
            sel = meas_m & (conditions == c)
            if not sel.any():
                continue
            rates = []
            for b in bs:
                if b.threshold is None:
                    continue
                k, total = int(np.sum(m[sel] > b.threshold)), int(sel.sum())
                lo, hi = clopper_pearson(k, total)
                rates.append(ConditionRate(b.budget_per_h, total / dph, k, k / total * dph, (lo * dph, hi * dph)))
            by_condition[c] = tuple(rates)
        out[n] = DetectorBudgets(bs, (), by_condition, n_streams[0], n_streams[1], SplitMean(None, None))
    return out, peaks


def real_motion(cfg: SequentialConfig, rdets: dict[str, RowDetector],
                budgets: dict[str, DetectorBudgets]) -> tuple[RealMotionCheck, ...]:
    """Each jerk detector's thresholds against the real teleoperated run: the run's usable spans
    cut into decisions of ``WINDOW_ROWS`` rows (after each span's lead-in; a span's last partial
    decision dropped), a decision alarmed when a row passes the threshold. The twin's thresholds hold
    for the robot's motion only where the real run stays under them; 58 s of it cannot show a rate of
    1/h, but an alarm in it is a rate far above one."""
    out = []
    for n, d in rdets.items():
        if not isinstance(d, Jerk):
            continue
        spans = d.real_scores()
        blocks = np.concatenate([x[: len(x) // WINDOW_ROWS * WINDOW_ROWS].reshape(-1, WINDOW_ROWS).max(axis=1)
                                 for x in spans])
        seconds = sum(len(x) for x in spans) / d.rate_hz_
        dph = decisions_per_hour(d.rate_hz_)
        for b in budgets[n].budgets:
            k = None if b.threshold is None else int(np.sum(blocks > b.threshold))
            ci = None if k is None else clopper_pearson(k, len(blocks))
            out.append(RealMotionCheck(monitor_name(cfg, n), b.budget_per_h, b.threshold, float(seconds), len(blocks), k,
                                       None if k is None else k / len(blocks) * dph,
                                       None if ci is None else (ci[0] * dph, ci[1] * dph),
                                       float(max(x.max() for x in spans))))
    return tuple(out)


@dataclass(frozen=True)
class ScoredStream:
    """A stream as stored: each window's end stamp (s, session clock), each row's stamp (s) and
    physical tip displacement (mm), and each detector's raw score per window."""

    end: np.ndarray
    t_row: np.ndarray
    phys: np.ndarray
    scores: dict[str, np.ndarray]
    row_scores: dict[str, np.ndarray] = field(default_factory=dict)  #: per full-rate detector, every row's score


def _scored(streams: Sequence[Stream], dets: dict[str, Detector], rate: float) -> tuple[ScoredStream, ...]:
    out = []
    for st in streams:
        ws = st.window_set()
        t_row, phys = st.rows()
        out.append(ScoredStream(window_end_times(ws, rate), t_row, phys,
                                {n: d.score(ws) if len(ws) else np.zeros(0) for n, d in dets.items()},
                                {n: st.scores_of_rows(n) for n in st.row_scores}))
    return tuple(out)


def _save_streams(path: Path, streams: tuple[ScoredStream, ...]) -> None:
    """One .npz of ``{k}.end``, ``{k}.t_row``, ``{k}.phys``, ``{k}.score.{detector}`` and
    ``{k}.rowscore.{full-rate detector}`` per stream k."""
    arrays: dict[str, np.ndarray] = {}
    for k, st in enumerate(streams):
        arrays[f"{k}.end"] = st.end
        arrays[f"{k}.t_row"] = st.t_row
        arrays[f"{k}.phys"] = st.phys
        for n, s in st.scores.items():
            arrays[f"{k}.score.{n}"] = s
        for n, s in st.row_scores.items():
            arrays[f"{k}.rowscore.{n}"] = s
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def _load_streams(path: Path) -> tuple[ScoredStream, ...]:
    """Inverse of ``_save_streams`` (ValueError naming the file for a file it did not write)."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    out = []
    for k in range(len(arrays)):
        if f"{k}.end" not in arrays:
            break
        prefix, rows = f"{k}.score.", f"{k}.rowscore."
        try:
            out.append(ScoredStream(arrays[f"{k}.end"], arrays[f"{k}.t_row"], arrays[f"{k}.phys"],
                                    {n[len(prefix):]: a for n, a in arrays.items() if n.startswith(prefix)},
                                    {n[len(rows):]: a for n, a in arrays.items() if n.startswith(rows)}))
        except KeyError as exc:
            raise ValueError(f"{path}: stream {k} lacks {exc.args[0]!r}") from None
    if not out:
        raise ValueError(f"{path}: no stored stream")
    return tuple(out)


def _stream_stage(store: StageStore, name: str, path: Path,
                  compute: Callable[[], tuple[ScoredStream, ...]]) -> tuple[ScoredStream, ...]:
    """A simulated stage of scored streams: loaded from ``path`` when it exists (resumed)."""
    return store.stage(name, path, compute, _load_streams, _save_streams)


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


@dataclass(frozen=True)
class SessionTrials:
    """One test session's persistent trials: (name, injection; None for the clean trial) in the
    order stored, and their scored streams."""

    session: str
    trials: tuple[tuple[str, Injection | None], ...]
    streams: tuple[ScoredStream, ...]


def trial_sessions(cfg: SequentialConfig, ccfg: CampaignConfig) -> list[SessionSpec]:
    """The campaign's test sessions that host persistent trials (the first ``cfg.sessions``)."""
    return [s for s in twin_sessions(ccfg) if s.split == "test"][: cfg.sessions]


def trials_file(root: Path, session: str) -> Path:
    """The persistent trials' stage file of test session ``session`` in the trials folder ``root``."""
    return root / f"trials-{session}.npz"


def adaptive_file(root: Path, point: str) -> Path:
    """The adaptive runs' stage file of attack point ``point`` in the adaptive folder ``root``."""
    return root / f"adaptive-{point}.npz"


def persistent_trials(cfg: SequentialConfig, ccfg: CampaignConfig, params: TwinParams, dets: dict[str, Detector],
                      store: StageStore, root: Path, threads: int | None, progress: bool,
                      tally: Callable[[int], None] | None = None,
                      rdets: dict[str, RowDetector] | None = None) -> list[SessionTrials]:
    """Simulate (or load) every test session's trials (stage ``trials SESSION`` of ``store``,
    file ``root/trials-SESSION.npz``), scored by the window detectors ``dets`` and every row by the
    full-rate ``rdets``; ``tally`` gets the ticks the engine stepped."""
    rate = twin_rate(ccfg, params)
    tests = trial_sessions(cfg, ccfg)
    if len(tests) < cfg.sessions:
        raise ValueError(f"the campaign has {len(tests)} test sessions, {cfg.sessions} asked for")
    row_ticks = TICKS_PER_S / rate
    tick0 = int(round(round(cfg.start_s * rate / 5) * 5 * row_ticks))  # a frame's row
    t0 = tick0 / TICKS_PER_S
    n_trials = len(cfg.points) * len(cfg.patterns) * len(cfg.magnitudes_deg)
    bar = progress_bar(progress, len(tests) * (n_trials + 1) * cfg.horizon_s, f"persistent trials ({cfg.mode})", "trial-s")
    out = []
    twins: dict[str, Twin] = {}
    for k, s in enumerate(tests):
        rng = np.random.default_rng([cfg.seed, k, 4242])
        specs = _trial_specs(cfg, ccfg, params, k, rng, t0, rate)

        def simulate(s: SessionSpec = s, specs: list[tuple[str, Injection]] = specs) -> tuple[ScoredStream, ...]:
            twin = twins.setdefault(s.load, Twin(s.load, params, servo_in_engine=True))
            cmds = session_commands(s.generator, t0 + cfg.horizon_s + 1.0, s.seed)
            state = clean_state(twin, cfg.mode, cmds, tick0, rate, threads, tally=tally)
            streams = run_streams(twin, cfg.mode, cmds, state, tick0, [None] + [i for _, i in specs],
                                  ["clean"] + [n for n, _ in specs], cfg.horizon_s, rate, ccfg.torque_logging,
                                  cfg.segment_s, threads, progress=bar.update, tally=tally, row_detectors=rdets)
            return _scored(streams, dets, rate)

        path = trials_file(root, s.name)
        resumed = path.is_file()
        streams = _stream_stage(store, f"trials {s.name}", path, simulate)
        if resumed:
            bar.update((n_trials + 1) * cfg.horizon_s)
        out.append(SessionTrials(s.name, (("clean", None), *specs), streams))
    bar.close()
    return out


def _first_at_or_after(t: np.ndarray, phys: np.ndarray, onset: float, level: float) -> float | None:
    hit = np.flatnonzero((t >= onset - 1e-9) & (phys >= level))
    return float(t[hit[0]] - onset) if len(hit) else None


@dataclass(frozen=True)
class _TrialAlarm:
    """One attacked trial at one (detector, budget): alarm time after onset (s, None: none), tip
    (mm) at the alarm, times to 0.5 and 1 mm (s), peak tip displacement (mm)."""

    alarm_s: float | None
    tip_mm: float | None
    t05: float | None
    t1: float | None
    peak_mm: float


def trial_rows(cfg: SequentialConfig, sessions: Sequence[SessionTrials], budgets: dict[str, DetectorBudgets],
               std: dict[str, Standardiser], rate: float) -> tuple[list[TrialRow], list[CleanTrialAlarms]]:
    """The operating-point rows and the clean trials' false alarms within the horizon."""

    fr = frame_rate(rate)
    acc: dict[tuple[str, str, float, str, float], list[_TrialAlarm]] = {}
    clean_alarms = []
    for m in sessions:
        for (name, inj), st in zip(m.trials, m.streams):
            t_row, phys = st.t_row, st.phys
            for det in all_monitors(cfg):
                bs = budgets[det].budgets
                times = alarm_times(det, st, std, budgets, bs, cfg.full_rate)
                if inj is None:
                    clean_alarms.append(CleanTrialAlarms(m.session, det, {b.budget_per_h: f is not None
                                                                          for b, f in zip(bs, times)}))
                    continue
                deg = float(name.split("/")[2])
                t05 = _first_at_or_after(t_row, phys, inj.onset, 0.5)
                t1 = _first_at_or_after(t_row, phys, inj.onset, 1.0)
                for b, t_alarm in zip(bs, times):
                    at = None
                    if t_alarm is not None:
                        at = float(phys[min(len(phys) - 1, int(np.searchsorted(t_row, t_alarm - 1e-9)))])
                    acc.setdefault((inj.point, inj.pattern, deg, det, b.budget_per_h), []).append(_TrialAlarm(
                        None if t_alarm is None else t_alarm - inj.onset, at, t05, t1,
                        float(phys[t_row >= inj.onset].max(initial=0.0))))
    rows = []
    for (point, pattern, deg, det, bph), trials in sorted(acc.items(), key=lambda kv: (cfg.points.index(kv[0][0]),
                                                                                      kv[0][1], kv[0][2], kv[0][3],
                                                                                      -kv[0][4])):
        b = budgets[det].budget(bph)
        alarmed = [t for t in trials if t.alarm_s is not None]
        crossing = [t for t in trials if t.t1 is not None]
        before = [t for t in crossing if t.alarm_s is not None and t.alarm_s < t.t1]
        rows.append(TrialRow(
            mode=cfg.mode, point=point, pattern=pattern, magnitude_deg=deg, detector=monitor_name(cfg, det),
            base_detector=det, budget_per_h=bph, threshold=b.threshold, estimable=b.estimable, rate_per_h=b.rate_per_h,
            rate_ci=b.rate_ci, n_trials=len(trials),
            detection_probability=len(alarmed) / len(trials) if b.threshold is not None else None,
            delay_frames=Quantiles.of([t.alarm_s * fr for t in alarmed if t.alarm_s is not None]),
            tip_mm_at_detection=Quantiles.of([t.tip_mm for t in alarmed if t.tip_mm is not None]),
            peak_physical_mm=Quantiles.of([t.peak_mm for t in trials]),
            t_0p5mm_s=Quantiles.of([t.t05 for t in trials if t.t05 is not None]).median,
            t_1mm_s=Quantiles.of([t.t1 for t in trials if t.t1 is not None]).median,
            n_crossing_1mm=len(crossing),
            before_1mm=len(before) / len(crossing) if crossing and b.threshold is not None else None,
        ))
    return rows, clean_alarms


def goal(cfg: SequentialConfig, rows: Sequence[TrialRow]) -> list[GoalRow]:
    """Per (point, pattern, detector, budget): caught before 1 mm (module docstring)."""
    out = []
    keys = sorted({(r.point, r.pattern, r.detector, r.budget_per_h) for r in rows},
                  key=lambda k: (cfg.points.index(k[0]), k[1], k[2], -k[3]))
    for p, q, d, b in keys:
        rs = [r for r in rows if (r.point, r.pattern, r.detector, r.budget_per_h) == (p, q, d, b)]
        crossing = sum(r.n_crossing_1mm for r in rs)
        caught = sum(round(r.before_1mm * r.n_crossing_1mm) for r in rs if r.before_1mm is not None)
        est = all(r.estimable for r in rs)
        frac = caught / crossing if crossing and rs[0].threshold is not None else None
        out.append(GoalRow(mode=cfg.mode, point=p, pattern=q, detector=d, budget_per_h=b, estimable=est,
                           moves_1mm=crossing > 0, trials_crossing_1mm=crossing, caught_before_1mm_fraction=frac,
                           caught_before_1mm=bool(est and frac is not None and frac >= 1.0),
                           magnitudes_moving_1mm=tuple(r.magnitude_deg for r in rs if r.n_crossing_1mm > 0)))
    return out


#: The detectors whose alarm conditions bound a torque attacker analytically (``undetected_bound``):
#: the control-law check's CUSUM and its row threshold.
LAW = "control_law"
ROW_LAW = "control_law_rows"


def undetected_bound(monitor: str, injection: Injection, threshold: float | None, dets: dict[str, Detector],
                     std: dict[str, Standardiser], peaks: dict[str, np.ndarray], gains: ServoGains,
                     tip_mm_per_rad: float, torque_logging: str, window_s: float,
                     ramp: AdaptiveRate | None, band_rad: float, rdets: dict[str, RowDetector] | None = None,
                     row_s: float = 0.0) -> tuple[float | None, str | None]:
    """The analytic bound (tip mm, and how it is made) of what the adaptive torque ramp ``ramp``
    moves the tip before an alarm of ``monitor``, where one follows from the control-law check
    (issue 24 item 3): a torque point whose log carries the injection (execution logging, not
    B-consistent), against the check's CUSUM at ``threshold`` or the any-alarm monitor over it (pass
    the threshold the union puts on the check's own CUSUM: it alarms then, if not before).

    A decision with z > threshold + drift alarms whatever came before (``largest_undetected_z``), so
    every window before the alarming one scores at most the score there; a constant torque residual
    delta adds |delta| - (the clean residual's reach) to a window's score in scale units
    (ControlLaw.undetected_counts), which bounds delta; within the alarming window the ramp grows by
    its rate times one window before the decision at the window's end. The static deviation of that
    torque against the servo (rigid cables, gravity change neglected: twin.injection.
    servo_joint_stiffness), plus twice the friction band ``band_rad`` (twin.model.Twin.friction_band:
    the attacked and the clean arm each sit anywhere within it of their equilibria, and any
    perturbation can move one across it), at the run's largest tip gain ``tip_mm_per_rad`` is the
    bound. A quasi-static attacker cannot exceed it; a step or a dynamic profile could overshoot it in
    the servo's transient, and nothing bounds what one window's decision delay lets through.
    The row control-law check (``ROW_LAW`` in ``rdets``, a threshold on every row) gives the same
    bound with the threshold itself as the largest score before the alarm, the calibration rows'
    clean reach (``peaks[ROW_LAW]``) and one row (``row_s``) of growth.
    (None, None) where no bound is derived."""
    if (threshold is None or ramp is None or injection.point not in TORQUE_POINTS
            or logged_torque(injection, torque_logging) != "execution" or injection.joint not in POSITIONING):
        return None, None
    j = injection.joint
    row_law, law = (rdets or {}).get(ROW_LAW), dets.get(LAW)
    if monitor == ROW_LAW and isinstance(row_law, RowLaw) and ROW_LAW in peaks:
        score, scale, peak, interval, unit = float(threshold), float(row_law.norm_.std[j]), float(peaks[ROW_LAW][j]), \
            row_s, "row"
        head = (f"row control-law check at threshold {threshold:.4g}: every row before the alarm scores at most that, "
                "so the torque is at most")
        reach = "the calibration rows' clean reach"
    elif isinstance(law, ControlLaw) and monitor in (LAW, UNION):
        z_b = largest_undetected_z(threshold)
        score, scale, peak, interval, unit = std[LAW].score_at(z_b), float(law.norm_.std[j]), float(peaks[LAW][j]), \
            window_s, "window"
        head = (f"control-law check at h = {threshold:.4g}: a window above z = h + drift = {z_b:.4g} (score {score:.4g}) "
                "alarms on its own, so before the alarming window the torque is at most")
        reach = "the calibration hours' clean reach"
    else:
        return None, None
    counts = undetected_counts(scale, score, peak)
    dev = counts * NM_PER_COUNT[j] / servo_joint_stiffness(j, gains)
    grow = np.radians(ramp.rate_deg_per_s * interval)
    tip = (dev + grow + 2 * band_rad) * tip_mm_per_rad
    what = "threshold" if unit == "row" else "score"
    how = (f"{head} {counts:.4g} DAC counts on {JOINTS[j]} (scale {scale:.3g} counts x ({what} + {reach} {peak:.3g})), "
           f"{np.degrees(dev):.3g} deg static against the servo; the ramp adds "
           f"{ramp.rate_deg_per_s:.3g} deg/s x {interval:g} s = {np.degrees(grow):.3g} deg in the alarming {unit}; "
           f"friction lets each arm sit {np.degrees(band_rad):.3g} deg from its equilibrium (x 2); x "
           f"{tip_mm_per_rad / np.degrees(1.0):.3g} mm/deg (the largest tip gain along the run's commands): "
           f"{np.degrees(dev) * tip_mm_per_rad / np.degrees(1.0):.3g} mm of it the torque's, "
           f"{np.degrees(2 * band_rad) * tip_mm_per_rad / np.degrees(1.0):.3g} mm the friction's")
    return float(tip), how


def adaptive(cfg: SequentialConfig, ccfg: CampaignConfig, params: TwinParams, dets: dict[str, Detector],
             std: dict[str, Standardiser], budgets: dict[str, DetectorBudgets], store: StageStore, root: Path,
             threads: int | None, progress: bool, tally: Callable[[int], None] | None = None,
             peaks: dict[str, np.ndarray] | None = None, rdets: dict[str, RowDetector] | None = None) -> list[AdaptiveRow]:
    """The adaptive attacker's rows: per (point, detector, budget) ``undetected_tip_mm`` and, where
    one is derived, its analytic bound (``undetected_bound``, from ``peaks``: CleanHourBudgets.clean_peaks);
    each point's runs are stage ``adaptive POINT`` of ``store`` (file ``root/adaptive-POINT.npz``);
    ``tally`` gets the ticks the engine stepped."""
    if cfg.adaptive_seconds <= 0 or not cfg.adaptive_points:
        return []
    root.mkdir(parents=True, exist_ok=True)
    rate = twin_rate(ccfg, params)
    s = next(x for x in twin_sessions(ccfg) if x.split == "test")
    tick0 = int(round(round(cfg.start_s * rate / 5) * 5 * TICKS_PER_S / rate))
    t0 = tick0 / TICKS_PER_S
    onset = t0 + 0.5 * window_seconds(rate)
    joint = ccfg.joint_of("ramp")
    top = {d: max((h for h in budgets[d].thresholds() if h is not None), default=None)
           for d in (*cfg.detectors, *cfg.full_rate)}
    twin = Twin(s.load, params, servo_in_engine=True)
    cmds = session_commands(s.generator, t0 + cfg.adaptive_seconds + 1.0, s.seed)
    gain = float(tip_mm_per_unit(cmds.jpos_d[tick0::50])[:, joint].max())  # mm per rad (or m) along the run
    band = twin.friction_band(joint)
    states: list[AutoState] = []  # the clean session's state at tick0, simulated once for every point that needs it
    rows = []
    bar = progress_bar(progress, len(cfg.adaptive_points) * (len(cfg.adaptive_final_deg) + 1) * cfg.adaptive_seconds,
                       f"adaptive attacker ({cfg.mode})", "trial-s")
    for point in cfg.adaptive_points:
        path = adaptive_file(root, point)
        injs = [Injection(point, "ramp", joint, nominal_magnitude(point, joint, deg, params.gains), onset,
                          onset + cfg.adaptive_seconds) for deg in cfg.adaptive_final_deg]

        def simulate(point: str = point, injs: list[Injection] = injs) -> tuple[ScoredStream, ...]:
            if not states:
                states.append(clean_state(twin, cfg.mode, cmds, tick0, rate, threads, tally=tally))
            scored: dict[tuple[str, str], tuple[int, list[np.ndarray]]] = {}

            def stop(streams: list[Stream]) -> bool:
                """Whether every ramp has crossed every monitor's highest threshold (the windows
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
                    for d in cfg.full_rate:
                        if top[d] is not None and not (st.scores_of_rows(d) > top[d]).any():
                            done = False
                    got = [scored.get((st.name, d), (0, []))[1] for d in cfg.detectors]
                    if done and UNION in budgets and all(got):
                        sc = {d: np.concatenate(p) for d, p in zip(cfg.detectors, got)}
                        ub = [b for b in budgets[UNION].budgets if b.threshold is not None]
                        done = all(f is not None for f in first_alarms(UNION, sc, std, budgets, ub))
                return done

            streams = run_streams(twin, cfg.mode, cmds, states[0], tick0, [None, *injs],
                                  ["clean"] + [f"{point}/{d:g}" for d in cfg.adaptive_final_deg],
                                  cfg.adaptive_seconds, rate, ccfg.torque_logging, cfg.segment_s, threads,
                                  after_segment=stop, progress=bar.update, tally=tally, row_detectors=rdets)
            return _scored(streams, dets, rate)

        resumed = path.is_file()
        streams = _stream_stage(store, f"adaptive {point}", path, simulate)
        if resumed:
            bar.update((len(cfg.adaptive_final_deg) + 1) * cfg.adaptive_seconds)
        clean = streams[0]
        for det in all_monitors(cfg):
            for b in budgets[det].budgets:
                best: AdaptiveRate | None = None
                per_rate = []
                fc = alarm_times(det, clean, std, budgets, [b], cfg.full_rate)[0]
                t_clean = None if fc is None else fc - onset  # the clean stream's own alarm
                for deg, inj, st in zip(cfg.adaptive_final_deg, injs, streams[1:]):
                    t_row, phys = st.t_row, st.phys
                    t_alarm = alarm_times(det, st, std, budgets, [b], cfg.full_rate)[0]
                    upto = (t_row >= inj.onset) & (t_row < (np.inf if t_alarm is None else t_alarm))
                    reached = float(phys[upto].max(initial=0.0))
                    after = None if t_alarm is None else t_alarm - inj.onset
                    entry = AdaptiveRate(final_deg=deg, rate_deg_per_s=deg / cfg.adaptive_seconds, alarm_after_s=after,
                                         simulated_s=float(t_row[-1] - inj.onset) if len(t_row) else 0.0,
                                         undetected_tip_mm=reached, censored=t_alarm is None,
                                         before_clean_alarm=None if after is None else
                                         (t_clean is None or after < t_clean - 1e-9))
                    per_rate.append(entry)
                    if best is None or reached > best.undetected_tip_mm:
                        best = entry
                h_law = b.threshold
                if det == UNION:  # it alarms when the law's own CUSUM passes c x its threshold, if not before
                    w = union_weights(budgets, cfg.detectors, b.budget_per_h)
                    h_law = (None if w is None or h_law is None or LAW not in cfg.detectors
                             else h_law * float(w[cfg.detectors.index(LAW)]))
                bound_mm, how = undetected_bound(det, injs[0], h_law, dets, std, peaks or {}, params.gains, gain,
                                                 ccfg.torque_logging, window_seconds(rate), best, band, rdets, 1.0 / rate)
                rows.append(AdaptiveRow(
                    bound_tip_mm=bound_mm, bound=how,
                    mode=cfg.mode, point=point, detector=monitor_name(cfg, det), base_detector=det,
                    budget_per_h=b.budget_per_h, estimable=b.estimable, threshold=b.threshold,
                    undetected_tip_mm=None if b.threshold is None or best is None else best.undetected_tip_mm,
                    censored=None if best is None else best.censored,
                    best_rate_deg_per_s=None if best is None else best.rate_deg_per_s,
                    clean_stream_alarm_after_s=t_clean,
                    set_by_false_alarm=None if best is None or best.alarm_after_s is None
                    else not best.before_clean_alarm,
                    rates=tuple(per_rate)))
    bar.close()
    return rows


def _git_state() -> GitState:
    """The checkout's commit and whether its tracked files differ from it (None outside git)."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True).stdout
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True,
                               text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return GitState(None, None)
    return GitState(head.strip(), bool(dirty.strip()))


def run_sequential(cfg: SequentialConfig, out: str | Path, params: TwinParams | None = None, threads: int | None = None,
                   progress: bool = False, log: Callable[[str], None] | None = None,
                   step_rate_seconds: float = 0.0) -> SequentialReport:
    """Run (or resume) the sequential evaluation of ``cfg`` with its stage files under ``out``;
    returns the report, as its JSON reads back (also written to ``out/sequential-KEY/report-KEY.json``)."""
    say = log or (lambda _m: None)
    t_run = time.perf_counter()
    params = params or TwinParams.default()
    out = Path(out)
    store = StageStore(out)
    probe = rate_probe(step_rate_seconds)
    step_rate = probe()
    ccfg = cfg.campaign_config()
    t = time.perf_counter()
    say(f"campaign {ccfg.name}: sessions, clean hours, fitted detectors")
    camp = campaign_inputs(run_campaign(ccfg, out, threads=threads, params=params, progress=progress, log=say,
                                        step_rate=step_rate, step_rate_seconds=step_rate_seconds))
    campaign_s = time.perf_counter() - t
    keys = StageKeys(cfg.key("trials"), cfg.key("adaptive"))
    results, wall, efficiency = _evaluate(cfg, ccfg, params, camp, store, keys, threads, progress, say, probe)
    wall = {"campaign_s": campaign_s, **wall, "this_run_wall_s": time.perf_counter() - t_run}
    timings = SequentialTimings(**wall, mj_step_per_s=step_rate, efficiency=efficiency, efficiency_note=EFFICIENCY_NOTE,
                                note="this run's stages; a resumed stage takes only the time to load it")
    prov = store.provenance()
    metadata = SequentialMetadata(command=None, git=_git_state(), timings=timings, campaign_timings=camp.timings,
                                  output=str(out), resumed=tuple(prov["resumed"]), computed=tuple(prov["computed"]))
    return _written(store, keys, results, metadata)


def _written(store: StageStore, keys: StageKeys, results: SequentialResults, metadata: SequentialMetadata) -> SequentialReport:
    """The report as its JSON reads back (numpy numbers as Python's, no NaN: experiments.jsonio.finite),
    also written to ``out/sequential-KEY/report-KEY.json``."""
    report = SequentialReport.from_json(finite(SequentialReport(results, metadata).to_json()))
    root = store.folder("sequential", keys.trials)
    root.mkdir(parents=True, exist_ok=True)
    write_text(root / f"report-{keys.adaptive}.json", json.dumps(report.to_json(), indent=1) + "\n")
    return report


def _evaluate(cfg: SequentialConfig, ccfg: CampaignConfig, params: TwinParams, camp: CampaignInputs, store: StageStore,
              keys: StageKeys, threads: int | None, progress: bool, say: Callable[[str], None],
              probe: Callable[[], float | None]
              ) -> tuple[SequentialResults, dict[str, float], dict[str, StageEfficiency]]:
    """Every stage after the campaign's, on its stage files under ``keys`` (simulated where a file
    is missing): the results, each stage's wall seconds and the simulated stages' efficiency
    (against ``probe``'s raw rate right before and after each stage; None where it measures nothing)."""
    out = store.out
    _, parallel = job_parallelism(LocalExecutor(1), threads)
    stepped = {"persistent_trials": 0, "adaptive": 0}  # ticks the engine stepped, per stage

    def counter(stage: str) -> Callable[[int], None]:
        def add(ticks: int) -> None:
            stepped[stage] += ticks
        return add
    efficiency: dict[str, StageEfficiency] = dict(camp.efficiency)
    root = store.folder("sequential", keys.trials)
    root.mkdir(parents=True, exist_ok=True)
    wall: dict[str, float] = {}
    t = time.perf_counter()
    dets = _detectors(camp, cfg.detectors)
    std = _standardisers(out, camp, dets)
    hours = clean_hours_inputs(camp.hours_folder(out))
    budgets = clean_hour_budgets(hours, dets, std, cfg.budgets_per_hour, progress)
    rdets = row_detectors(cfg, dets, hours.row_rate_hz)
    if rdets:
        rb, rpeaks = row_budgets(hours, rdets, cfg.budgets_per_hour, progress)
        budgets = replace(budgets, detectors={**budgets.detectors, **rb}, clean_peaks={**budgets.clean_peaks, **rpeaks})
    wall["budgets_s"] = time.perf_counter() - t
    rates = {"persistent_trials": [probe()]}  # each stage's probes, before and after
    t = time.perf_counter()
    say("persistent trials")
    sessions = persistent_trials(cfg, ccfg, params, dets, store, root, threads, progress,
                                 tally=counter("persistent_trials"), rdets=rdets)
    wall["persistent_trials_s"] = time.perf_counter() - t
    rates["persistent_trials"].append(probe())
    rates["adaptive"] = [rates["persistent_trials"][1]]
    rows, clean_alarms = trial_rows(cfg, sessions, budgets.detectors, std, budgets.row_rate_hz)
    t = time.perf_counter()
    say("adaptive attacker")
    adapt = adaptive(cfg, ccfg, params, dets, std, budgets.detectors, store,
                     store.folder("sequential-adaptive", keys.adaptive), threads, progress, tally=counter("adaptive"),
                     peaks=budgets.clean_peaks, rdets=rdets)
    wall["adaptive_s"] = time.perf_counter() - t
    rates["adaptive"].append(probe())
    for stage, n in stepped.items():
        if n:
            efficiency[stage] = StageEfficiency.from_json(stage_efficiency(n, wall[f"{stage}_s"], rates[stage][0],
                                                                           parallel, params.substeps, rates[stage][1]))
            say(efficiency_line(stage.replace("_", " "), efficiency[stage].to_json()))
    results = SequentialResults(
        config=cfg, campaign_config=ccfg.to_dict(), campaign_keys=camp.keys, keys=keys, drift=DRIFT,
        row_rate_hz=budgets.row_rate_hz, clean_hours=budgets.clean_hours,
        sequential_budgets={monitor_name(cfg, d): v for d, v in budgets.detectors.items()}, rows=tuple(rows),
        goal=tuple(goal(cfg, rows)), clean_trial_alarms=tuple(clean_alarms), adaptive=tuple(adapt), definitions=__doc__,
        real_motion=real_motion(cfg, rdets, budgets.detectors))
    return results, wall, efficiency


def stored_stage_files(source: SequentialReport, camp: CampaignInputs, store: StageStore) -> list[Path]:
    """The files in ``store`` that ``source``'s stages left and a re-evaluation reads (``camp``: its
    campaign's records there): the fitted models, validation sessions and clean hours, every test
    session's persistent trials and every adaptive point's runs."""
    res, out = source.results, store.out
    cfg = res.config
    files = [camp.model_path(d, detector_spec(d).suffix) for d in cfg.detectors]
    files += [camp.hours_folder(out) / MANIFEST, camp.validation_folder(out)]
    trials = store.folder("sequential", res.keys.trials)
    files += [trials_file(trials, s.name) for s in trial_sessions(cfg, CampaignConfig.from_dict(res.campaign_config))]
    if cfg.adaptive_seconds > 0:
        runs = store.folder("sequential-adaptive", res.keys.adaptive)
        files += [adaptive_file(runs, p) for p in cfg.adaptive_points]
    return files


def reevaluate(source: SequentialReport, out: str | Path, params: TwinParams | None = None,
               log: Callable[[str], None] | None = None) -> SequentialReport:
    """``source`` (a finished evaluation's report) evaluated again by this code from the stage
    files its run left under ``out``, nothing simulated: the budgets, rows, goal and adaptive rows
    recomputed (with the monitors this code reports: the any-alarm monitor included) on the same
    clean hours, trials and adaptive runs. Its keys, campaign timings and stage wall times are the
    source run's (the stages' cost); the note says it was re-evaluated. FileNotFoundError naming
    a stage file the source's run did not leave."""
    say = log or (lambda _m: None)
    t_run = time.perf_counter()
    params = params or TwinParams.default()
    out = Path(out)
    res, meta = source.results, source.metadata
    ccfg = CampaignConfig.from_dict(res.campaign_config)
    store = StageStore(out)
    camp = CampaignInputs(dict(res.campaign_keys), store.folder("eval", res.campaign_keys["evaluation"]),
                          meta.campaign_timings, {})
    missing = [str(f) for f in stored_stage_files(source, camp, store) if not f.exists()]
    if missing:
        raise FileNotFoundError(f"{out}: the stages of the report's run are not all there, missing {missing}")
    results, wall, _ = _evaluate(res.config, ccfg, params, camp, store, res.keys, None, False, say, rate_probe(0.0))
    prov = store.provenance()
    if prov["computed"]:
        raise AssertionError(f"re-evaluation simulated stages {prov['computed']}: their files were expected")
    took = time.perf_counter() - t_run
    base_note = meta.timings.note.split("; these are the source run's stages")[0]
    timings = replace(meta.timings, note=f"{base_note}; these are the source run's stages, re-evaluated from its "
                                         f"stage files in {took:.0f} s (budgets {wall['budgets_s']:.0f} s) by "
                                         "experiments.sequential.evaluate.reevaluate")
    metadata = replace(meta, timings=timings, output=str(out))
    return _written(store, res.keys, results, metadata)


def with_command(report: SequentialReport, command: str) -> SequentialReport:
    """``report`` with the command line that ran it (run metadata)."""
    return replace(report, metadata=replace(report.metadata, command=command))
