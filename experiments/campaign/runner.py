"""The campaign's stages, in order, each resumable from its files:

1. sessions (``<out>/sessions-<key>/``): one NPZ per benign session (experiments/campaign/sessions.py);
2. clean hours (``<out>/hours-<key>/``, twin only): the alarm budgets' clean decisions
   (experiments/campaign/hours.py);
3. evaluation (``<out>/eval-<key>/``): per (stream, detector) the fitted model, the clean-hour
   scores, the rows (experiments/campaign/rows.py), the retrained negative controls (reported
   stream) and the report.

Keys (experiments/campaign/config.py): the data stages are keyed by the fields they read, the
twin's parameters (or the logs' identities) and the simulation code; the evaluation by both
data keys, the evaluation fields and the evaluation code. Progress bars (tqdm, on stderr) show
counts and the time left on every long stage when ``progress`` is true.

The stages are functions of one stage store (``Stages``, an experiments.stages.StageStore named by
``campaign_stages``): ``sessions_stage``, ``hours_stage``, ``fit_stage`` and ``hour_budgets``
(thresholds on the clean hours), which experiments.train_detectors composes too; the report is an
experiments.records.CampaignReport.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from detectors.base import RowDetector
from detectors.evaluation import (
    FLOOR_LEVEL,
    AlarmBudget,
    ControlData,
    alarm_budget,
    auc,
    labelled_auc,
    retrained_controls,
)
from detectors.registry import RESIDUAL_DETECTORS
from detectors.registry import spec as detector_spec
from detectors.windows import WindowSet, concat
from experiments.campaign.config import (
    CAMPAIGN_VERSION,
    HOUR_SPLITS,
    SPLITS,
    CampaignConfig,
    evaluation_key,
    stage_key,
)
from experiments.campaign.hours import (
    ROWS,
    HoursManifest,
    hour_lanes,
    load_manifest,
    load_timing,
    score_hours_clustered,
    simulate_hours,
)
from experiments.campaign.rows import SplitSet, empty_row, evaluate_row, split_sets
from experiments.campaign.sessions import (
    SessionData,
    SessionSpec,
    data_session,
    data_sessions,
    load_session,
    save_session,
    simulate_session,
    twin_sessions,
)
from experiments.jsonio import finite, read_json
from experiments.records import (
    CONTROLS,
    CampaignKeys,
    CampaignMetadata,
    CampaignReport,
    CampaignResults,
    CampaignTimings,
    Comparison,
    ComparisonCell,
    ControlAUC,
    DetectorControls,
    DetectorInfo,
    Efficiency,
    LearningPoint,
    Row,
    budget_from_json,
    budget_to_json,
)
from experiments.stages import StageStore, progress_bar
from twin.atomic import write_text
from twin.params import TwinParams
from twin.throughput import cores_available, stage_efficiency
from twin.timebase import decisions_per_hour

#: The stream whose detectors carry the negative controls (the paper's reported stream).
REPORTED_STREAM = "observation"



class Stages(StageStore):
    """The campaign's stage store (experiments.stages.StageStore): where its stage files live under
    ``out`` (``sessions-<key>``, ``hours-<key>``, ``eval-<key>``), and what this run loaded
    (``resumed``) rather than computed."""

    def __init__(self, out: Path, sessions_key: str, hours_key: str | None, eval_key: str) -> None:
        super().__init__(Path(out))
        self.sessions_key, self.hours_key, self.eval_key = sessions_key, hours_key, eval_key

    @classmethod
    def of(cls, out: str | Path, keys: CampaignKeys) -> Stages:
        """The stages of a campaign whose report states ``keys``."""
        return cls(Path(out), keys.sessions, keys.hours, keys.evaluation)

    @property
    def keys(self) -> CampaignKeys:
        return CampaignKeys(self.sessions_key, self.hours_key, self.eval_key)

    @property
    def sessions_root(self) -> Path:
        return self.folder("sessions", self.sessions_key)

    @property
    def hours_root(self) -> Path | None:
        return None if self.hours_key is None else self.folder("hours", self.hours_key)

    @property
    def root(self) -> Path:
        return self.folder("eval", self.eval_key)

    def session(self, spec: SessionSpec) -> Path:
        return self.sessions_root / spec.split / f"{spec.name.replace('/', '__')}.npz"

    def model(self, stream: str, detector: str, control: str = "") -> Path:
        tag = f"-{control}" if control else ""
        return self.root / "models" / f"{stream}-{detector}{tag}{detector_spec(detector).suffix}"

    def result(self, stream: str, detector: str) -> Path:
        return self.root / "results" / f"{stream}-{detector}.json"


@dataclass(frozen=True)
class DetectorResult:
    """The evaluation stage's result for one (stream, detector): its rows, alarm budgets, negative
    controls (reported stream; None otherwise or when not run) and diagnostics (None when the
    detector was not fitted); ``results/<stream>-<detector>.json`` in the evaluation folder."""

    rows: list[Row]
    alarm_budgets: list[AlarmBudget]
    controls: DetectorControls | None
    info: DetectorInfo | None

    def to_json(self) -> dict[str, Any]:
        return {"rows": [r.to_json() for r in self.rows], "alarm_budgets": [budget_to_json(b) for b in self.alarm_budgets],
                "controls": {} if self.controls is None else self.controls.to_json(),
                "info": {} if self.info is None else self.info.to_json()}

    @classmethod
    def from_json(cls, d: dict[str, Any], where: str = "result") -> DetectorResult:
        return cls([Row.from_json(r) for r in d["rows"]], [budget_from_json(b, where) for b in d["alarm_budgets"]],
                   DetectorControls.from_json(d["controls"]) if d["controls"] else None,
                   DetectorInfo.from_json(d["info"]) if d["info"] else None)


def _provenance(data: str | Path | None, specs: list[SessionSpec], params: TwinParams) -> dict[str, Any]:
    if data is None:
        return {"twin_params": json.loads(params.to_json())}
    files = sorted({f for s in specs for f in s.files})
    return {"logs": [[f, Path(f).stat().st_size, Path(f).stat().st_mtime_ns] for f in files]}


EFFICIENCY_NOTE = ("per simulated stage computed in this run: ticks stepped, wall s, the cores it could use (parallel), "
                   "limit_s = ticks x substeps / (mj_step_per_s x parallel), the time MuJoCo alone needs, and "
                   "efficiency = limit_s / wall_s (twin.throughput.stage_efficiency); mj_step_per_s is the mean of "
                   "the raw single-thread probes right before and right after the stage (mj_step_probes), and "
                   "efficiency_range the efficiency at each of them, the faster first (the machine's speed drifts "
                   "over a run); a stage resumed from its files counts only what this run computed")


def rate_probe(seconds: float) -> Callable[[], float | None]:
    """The raw single-thread ``mj_step`` probe of a run (twin.throughput.mj_step_rate over ``seconds``
    of simulated time at 500 g, steps/s); where ``seconds`` <= 0 it measures nothing and gives None."""
    if seconds <= 0:
        return lambda: None
    from twin.throughput import mj_step_rate

    return lambda: mj_step_rate("500g", seconds)


def job_parallelism(executor: Any, threads: int | None) -> tuple[int | None, int]:
    """Threads each simulation job runs with, and the cores a stage could use.

    In this process a job uses ``threads`` (default: all cores); with local worker processes or
    Ray tasks each job gets ``threads`` or, by default, the cores shared out among the workers
    (at least 1), so the workers do not oversubscribe the machine."""
    cores = cores_available()
    if executor.name == "ray":
        cpus = int(executor.describe().get("cpus", cores)) or cores
        return threads or 1, cpus
    if executor.in_process:
        return threads, min(cores, threads or cores)
    per_job = threads or max(1, cores // executor.workers)
    return per_job, min(cores, executor.workers * per_job)


def efficiency_line(stage: str, e: Efficiency) -> str:
    """One line of --progress output on a finished stage's physics efficiency."""
    if e["efficiency"] is None:
        return f"{stage}: {e['ticks']:,} ticks in {e['wall_s']:.1f} s (mj_step rate not measured: no efficiency)"
    span = ""
    if e.get("efficiency_range"):
        lo, hi = e["efficiency_range"]
        span = f", {lo:.2f}-{hi:.2f} at the probes {', '.join(f'{r:,.0f}' for r in e['mj_step_probes'])} before and after"
    return (f"{stage}: {e['ticks']:,} ticks in {e['wall_s']:.1f} s on {e['parallel']} core(s), "
            f"{e['efficiency']:.2f} of the physics limit ({e['limit_s']:.1f} s at {e['mj_step_per_s']:,.0f} mj_step/s"
            f"{span})")


def _session_job(cfg: CampaignConfig, spec: SessionSpec, params: TwinParams, threads: int | None,
                 data: str | Path | None) -> SessionData:
    """One session's windows: simulated by the twin, or read from real logs (an executor's job)."""
    return simulate_session(cfg, spec, params, threads) if data is None else data_session(cfg, spec)


def run_campaign(
    cfg: CampaignConfig,
    out: str | Path,
    data: str | Path | None = None,
    threads: int | None = None,
    params: TwinParams | None = None,
    log: Callable[[str], None] | None = None,
    progress: bool = False,
    step_rate_seconds: float = 0.0,
    executor: Any | None = None,
    step_rate: float | None = None,
) -> CampaignReport:
    """Run (or resume) a campaign; returns its report (experiments.records.CampaignReport:
    rows, alarm budgets, controls, config, keys; timings and the stages resumed in its metadata),
    also written as ``eval-<key>/report.json``.

    ``data``: a folder of real 252-column logs to use as the benign sessions (point C only,
    injected analytically; no clean hours, so no alarm budget is estimable); otherwise the twin
    simulates every session and the clean hours with ``params`` (default TwinParams.default()).
    ``step_rate_seconds`` > 0: first measure the raw single-thread ``mj_step`` rate of the model
    over that much simulated time (twin.throughput.mj_step_rate), kept in the report's timings
    with each simulated stage's efficiency against it; ``step_rate``: a rate measured already.
    ``executor`` (experiments.executor; default: this process): where the sessions not yet on disk
    are simulated (local processes, a Ray cluster); each is written as it finishes, and the
    numbers do not depend on where it ran.
    """
    say = log or (lambda _msg: None)
    t_run = time.perf_counter()
    params = params or TwinParams.default()
    specs = twin_sessions(cfg) if data is None else data_sessions(data, cfg)
    points = tuple(cfg.points) if data is None else ("C",)
    st = campaign_stages(cfg, out, specs, params, data)
    write_text(st.root / "config.json", json.dumps({"keys": st.keys.to_json(), "campaign_version": CAMPAIGN_VERSION,
                                                     "config": cfg.to_dict()}, indent=1) + "\n")
    wall: dict[str, float] = {}
    probe = rate_probe(step_rate_seconds)
    if step_rate is None:
        step_rate = probe()
    before = step_rate  # each simulated stage is read between the probe before it and one right after
    from experiments.executor import LocalExecutor

    executor = executor or LocalExecutor(1)
    job_threads, parallel = job_parallelism(executor, threads)
    efficiency: dict[str, Efficiency] = {}

    def tell(msg: str) -> None:  # a stage's summary: in the log, or under the progress bars
        if progress and log is None:
            from tqdm import tqdm

            tqdm.write(msg, file=sys.stderr)
        say(msg)
    # -- 1. sessions --
    t0 = time.perf_counter()
    sessions, computed = sessions_stage(st, cfg, specs, params, executor, job_threads, data, progress, say)
    gen_seconds = dict.fromkeys(SPLITS, 0.0)
    for spec, sd in sessions:
        gen_seconds[spec.split] += sd.seconds
    wall["sessions_s"] = time.perf_counter() - t0
    if data is None and computed:
        after = probe()
        efficiency["sessions"] = stage_efficiency(sum(sessions[i][1].ticks for i in computed), wall["sessions_s"],
                                                  before, parallel, params.substeps, after)
        before = after or before
        tell(efficiency_line("sessions", efficiency["sessions"]))
    # -- 2. clean hours --
    t0 = time.perf_counter()
    manifest, simulated = hours_stage(st, cfg, params, job_threads, executor, progress, say)
    wall["clean_hours_s"] = time.perf_counter() - t0
    if simulated:
        timing = load_timing(st.hours_root) if st.hours_root is not None else None
        efficiency["clean_hours"] = stage_efficiency(0 if timing is None else timing.computed_ticks,
                                                     wall["clean_hours_s"], before, parallel, params.substeps, probe())
        tell(efficiency_line("clean hours", efficiency["clean_hours"]))
    # -- 3. evaluation --
    t0 = time.perf_counter()
    results: dict[tuple[str, str], DetectorResult] = {}
    for stream in cfg.streams:
        sets = {split: split_sets(sessions, split, stream) for split in SPLITS}
        for name in cfg.detectors:
            def evaluate(stream: str = stream, name: str = name, sets: dict[str, SplitSet | None] = sets
                         ) -> DetectorResult:
                say(f"{stream} / {name}")
                return evaluate_detector(cfg, st, stream, name, sets, points, manifest, progress)

            rpath = st.result(stream, name)
            st.stage(f"results {stream}/{name}", rpath, evaluate, _load_result, _save_result)
            results[(stream, name)] = _load_result(rpath)  # as read back: a computed and a resumed run agree
    wall["evaluation_s"] = time.perf_counter() - t0
    report = build_report(cfg, st, sessions, results, gen_seconds, points, data, manifest, wall,
                          time.perf_counter() - t_run, step_rate, efficiency)
    doc = report.to_json()
    write_text(st.root / "report.json", json.dumps(doc, indent=1) + "\n")
    return CampaignReport.from_json(json.loads(json.dumps(doc)), str(st.root / "report.json"))


def campaign_stages(cfg: CampaignConfig, out: str | Path, specs: Sequence[SessionSpec], params: TwinParams,
                    data: str | Path | None = None) -> Stages:
    """The stage store of a campaign under ``out``, its folders named by the content keys
    (experiments.campaign.config.stage_key, evaluation_key) of ``cfg``, the twin's ``params`` (or the
    logs of ``specs`` under ``data``) and the code; no clean hours with ``data`` or none asked."""
    prov = _provenance(data, list(specs), params)
    skey = f"{cfg.name}-{stage_key(cfg, 'sessions', prov)}"
    want_hours = data is None and any(cfg.hours_of(s) > 0 for s in HOUR_SPLITS)
    hkey = f"{cfg.name}-{stage_key(cfg, 'hours', prov)}" if want_hours else None
    ekey = f"{cfg.name}-{evaluation_key(cfg, {'sessions': skey, 'hours': hkey or ''})}"
    return Stages(Path(out), skey, hkey, ekey)


def sessions_stage(st: Stages, cfg: CampaignConfig, specs: Sequence[SessionSpec], params: TwinParams, executor: Any,
                   threads: int | None, data: str | Path | None = None, progress: bool = False,
                   say: Callable[[str], None] | None = None, desc: str = "sessions"
                   ) -> tuple[list[tuple[SessionSpec, SessionData]], list[int]]:
    """The sessions stage: each of ``specs`` loaded from ``st`` when its file is there, the others
    simulated (or read from the logs under ``data``) on ``executor`` and each written as it
    finishes; returns (spec, session) in ``specs``' order and the indices computed in this run."""
    say = say or (lambda _m: None)
    bar = progress_bar(progress, len(specs), desc, "session")
    done: dict[int, SessionData] = {}
    for i, spec in enumerate(specs):
        if st.session(spec).is_file():
            done[i] = load_session(st.session(spec))
            st.note(f"session {spec.name}", resumed=True)
            bar.update(1)
    todo = [i for i in range(len(specs)) if i not in done]

    def finished(k: int, sd: SessionData) -> None:  # in this process, as each job ends: write it at once
        spec = specs[todo[k]]
        save_session(st.session(spec), sd)
        st.note(f"session {spec.name}", resumed=False)
        done[todo[k]] = sd
        bar.set_postfix_str(spec.name)
        bar.update(1)

    if todo:
        say(f"{'simulating' if data is None else 'reading'} {len(todo)} session(s)")
        executor.run(_session_job, [(cfg, specs[i], params, threads, data) for i in todo], on_done=finished)
    bar.close()
    return [(spec, done[i]) for i, spec in enumerate(specs)], todo


def hours_stage(st: Stages, cfg: CampaignConfig, params: TwinParams, threads: int | None, executor: Any | None = None,
                progress: bool = False, say: Callable[[str], None] | None = None, desc: str = "clean hours"
                ) -> tuple[HoursManifest | None, bool]:
    """The clean-hours stage: the finished folder's manifest, or the lanes simulated into
    ``st.hours_root`` (experiments.campaign.hours.simulate_hours); returns the manifest (None when
    the campaign has no clean hours) and whether this run simulated them."""
    if st.hours_root is None:
        return None, False
    manifest = load_manifest(st.hours_root)
    if manifest is not None:
        st.note("clean hours", resumed=True)
        return manifest, False
    lanes = hour_lanes(cfg)
    (say or (lambda _m: None))(f"simulating {sum(ln.seconds for ln in lanes) / 3600:.3f} clean hours in {len(lanes)} lanes")
    bar = progress_bar(progress, sum(ln.seconds for ln in lanes), desc, "lane-s")
    manifest = simulate_hours(cfg, params, st.hours_root, threads, progress=bar.update, executor=executor)
    bar.close()
    st.note("clean hours", resumed=False)
    return manifest, True


def hour_budgets(st: Stages, manifest: HoursManifest | None, stream: str, det: Any, budgets_per_hour: Sequence[float],
                 rate: float, progress: bool = False, desc: str = "clean hours") -> list[AlarmBudget]:
    """The thresholds stage of one fitted detector: its scores on every clean-hour decision
    (streamed chunk by chunk), the threshold at each budget (alarms per procedure hour) set on the
    calibration hours and the false alarms measured on the measurement hours (other lanes), at
    ``rate`` rows/s, with Clopper-Pearson and cluster-bootstrap intervals (clusters: the lanes'
    command segments within their generator/load; detectors.evaluation.alarm_budget; without
    clean hours no budget is estimable). A full-rate detector (detectors.base.RowDetector) scores
    each decision's rows, the decision its largest row score (it alarms when any row does)."""
    hour_scores = {s: np.zeros(0) for s in HOUR_SPLITS}
    clusters = None
    if manifest is not None and st.hours_root is not None:
        if abs(manifest.row_rate_hz - rate) > 1e-6 * rate:
            raise ValueError(f"clean hours at {manifest.row_rate_hz} rows/s, test sessions at {rate} rows/s")
        bar = progress_bar(progress, len(manifest.files), desc, "chunk")
        rows = isinstance(det, RowDetector)
        hour_scores, clusters = score_hours_clustered(st.hours_root, manifest, ROWS if rows else stream,
                                                      det.block_scores if rows else det.score, progress=bar.update)
        bar.close()
    return [alarm_budget(hour_scores["calibration"], hour_scores["measurement"], b, rate,
                         calibration_clusters=None if clusters is None else clusters["calibration"],
                         measurement_clusters=None if clusters is None else clusters["measurement"])
            for b in budgets_per_hour]


def condition_budgets(hours_root: Path | None, manifest: HoursManifest | None, stream: str, det: Any,
                      budgets_per_hour: Sequence[float], rate: float) -> dict[str, list[AlarmBudget]]:
    """Per-condition alarm budgets (the option beside ``hour_budgets``): per lane condition
    (generator/load), the threshold at each budget set on that condition's own calibration lanes
    and the rate measured on its own measurement lanes, with both intervals (clusters: the
    condition's command segments). A pooled budget is an average over the clean hours' mix of
    procedures; these are what a monitor that knows the procedure type would be set to. {} without
    clean hours (``hours_root``: the clean-hours folder)."""
    if manifest is None or hours_root is None:
        return {}
    if abs(manifest.row_rate_hz - rate) > 1e-6 * rate:
        raise ValueError(f"clean hours at {manifest.row_rate_hz} rows/s, test sessions at {rate} rows/s")
    scores, clusters = score_hours_clustered(hours_root, manifest, stream, det.score)
    out: dict[str, list[AlarmBudget]] = {}
    for cond in sorted({ln.condition for ln in manifest.lanes}):
        m = {s: np.asarray(clusters[s].stratum) == cond for s in HOUR_SPLITS}
        cal, meas = (scores[s][m[s]] for s in HOUR_SPLITS)
        cc, mc = (clusters[s].take(m[s]) for s in HOUR_SPLITS)
        out[cond] = [alarm_budget(cal, meas, b, rate, calibration_clusters=cc, measurement_clusters=mc)
                     for b in budgets_per_hour]
    return out


def _load_result(path: Path) -> DetectorResult:
    return DetectorResult.from_json(read_json(path), str(path))


def _save_result(path: Path, res: DetectorResult) -> None:
    write_text(path, json.dumps(finite(res.to_json()), indent=1) + "\n")


def _control_data(split: SplitSet | None) -> ControlData | None:
    if split is None or not len(split.injected):
        return None
    return ControlData(split.clean, split.injected, split.injected_clean)


def _fit_with_bar(cfg: CampaignConfig, name: str, train: WindowSet, val: WindowSet | None, desc: str,
                  progress: bool) -> Any:
    """Fit detector ``name`` with a bar over its epochs (when it trains in epochs)."""
    sp = detector_spec(name)
    if not sp.stops_early:
        return sp.fit(cfg.options(name), train, val)
    bar = progress_bar(progress, cfg.options(name).get("max_epochs", 0), desc, "epoch")

    def tick(done: int, total: int) -> None:
        bar.update(done - bar.n)

    det = sp.fit(cfg.options(name), train, val, epoch_callback=tick)
    bar.close()
    return det


def fit_stage(cfg: CampaignConfig, st: Stages, stream: str, name: str, train: WindowSet, val: WindowSet | None,
         control: str = "", progress: bool = False) -> tuple[Any, float | None]:
    """Fit (or load) one detector through the stage store; returns it and the fit time (None when loaded)."""
    sp = detector_spec(name)
    label = f"{stream}/{name}{'/' + control if control else ''}"
    seconds: list[float] = []

    def fit() -> Any:
        t = time.perf_counter()
        det = _fit_with_bar(cfg, name, train, val, f"fit {label}", progress)
        seconds.append(time.perf_counter() - t)
        return det

    det = st.stage(f"model {label}", st.model(stream, name, control), fit, sp.load, lambda p, d: d.save(p))
    return det, seconds[0] if seconds else None


def _cells(w: WindowSet) -> dict[str, int]:
    pos = w.label == 1
    keys = [f"{p}/{q}" for p, q in zip(w.point[pos].tolist(), w.pattern[pos].tolist())]
    out: dict[str, int] = {}
    for k in keys:
        out[k] = out.get(k, 0) + 1
    return dict(sorted(out.items()))


def _control(d: dict[str, Any]) -> ControlAUC:
    """detectors.evaluation's control entry (plain values) as a ControlAUC."""
    return ControlAUC.from_json(finite(d))


def evaluate_detector(cfg: CampaignConfig, st: Stages, stream: str, name: str, sets: dict[str, SplitSet | None],
                      points: Sequence[str], manifest: HoursManifest | None, progress: bool) -> DetectorResult:
    """Fit (or load) one detector on one stream, score the test sessions and the clean hours,
    evaluate every row; on the reported stream run the negative controls."""
    sp = detector_spec(name)
    pairs = [(p, q) for p in points for q in cfg.patterns]
    if sp.scale != "window" or not sp.applies_to(stream):
        status, note = ("not run", sp.scale_note) if sp.scale != "window" else ("not applicable", sp.stream_note)
        return DetectorResult([empty_row(p, q, cfg.joint_of(q), stream, name, status, note) for p, q in pairs], [], None,
                              None)
    train, val, test = sets["train"], sets["validation"], sets["test"]
    if train is None or test is None:
        raise ValueError(f"campaign {cfg.name}: the {'train' if train is None else 'test'} split has no sessions")
    fit_on = concat([train.clean, train.injected])
    val_w = concat([val.clean, val.injected]) if val is not None else None
    det, fit_seconds = fit_stage(cfg, st, stream, name, fit_on, val_w, progress=progress)
    t1 = time.perf_counter()
    neg_scores = det.score(test.clean)
    pos_scores = det.score(test.injected)
    rate = test.row_rate_hz
    # alarm budgets: thresholds on calibration hours, false alarms measured on measurement hours
    budgets = hour_budgets(st, manifest, stream, det, cfg.budgets_per_hour, rate, progress, f"clean hours {stream}/{name}")
    bar = progress_bar(progress, len(pairs), f"rows {stream}/{name}", "row")
    rows = []
    for p, q in pairs:
        rows.append(evaluate_row(cfg, p, q, stream, name, test, neg_scores, pos_scores, budgets))
        bar.update(1)
    bar.close()
    score_seconds = time.perf_counter() - t1
    attacked_auc = auc(pos_scores[test.level >= 0], neg_scores)
    controls = None
    if stream == REPORTED_STREAM:
        t2 = time.perf_counter()
        ctrain, cval, ctest = _control_data(train), _control_data(val), _control_data(test)
        if ctrain is not None and ctest is not None:
            def fresh(tr: WindowSet, va: WindowSet | None) -> Any:
                return _fit_with_bar(cfg, name, tr, va, f"control fit {stream}/{name}", progress)
            got = retrained_controls(fresh, det, ctrain, cval, ctest, seed=cfg.seed, n_boot=cfg.n_boot)
            cells = {c: {k: _control(e) for k, e in v.items()} for c, v in got["cells"].items()}
            controls = DetectorControls(*(_control(got[k]) for k in (*CONTROLS, "attacked")),
                                        seconds=time.perf_counter() - t2, cells=cells)
    curve = (learning_curve(cfg, name, val_w, test, fit_on, progress)
             if sp.fits_on == "labelled" and stream == REPORTED_STREAM else [])
    diag = None
    if val_w is not None and (val_w.label == 1).any() and (val_w.label == 0).any():
        diag = labelled_auc(det.score(val_w), val_w.label)
    history = {attr.rstrip("_"): getattr(det, attr) for attr in ("loss_history_", "val_history_", "val_cls_history_",
                                                                 "best_epoch_", "stopped_", "epochs_", "train_seconds_")
               if hasattr(det, attr)}
    info = DetectorInfo(
        sp.fits_on, int(len(fit_on) if sp.fits_on == "labelled" else int((fit_on.label == 0).sum())),
        _cells(fit_on) if sp.fits_on == "labelled" else {}, diag, attacked_auc, curve, **history,
        fit_seconds=fit_seconds, score_seconds=score_seconds)
    return DetectorResult(rows, budgets, controls, info)


def learning_curve(cfg: CampaignConfig, name: str, val_w: WindowSet | None, test: SplitSet, fit_on: WindowSet,
                   progress: bool = False) -> list[LearningPoint]:
    """The detector retrained on the first fraction of the training sessions (each of
    ``cfg.learning_curve``), its pooled test AUC: whether more data would help (the detector
    trained on all of them is the campaign's own, ``test_auc_pooled``)."""
    sessions = sorted(set(np.asarray(fit_on.session).tolist()), key=str)
    neg, pos = test.clean, test.injected.take(test.level >= 0)
    out = []
    for f in cfg.learning_curve:
        keep = set(sessions[: max(1, math.ceil(f * len(sessions)))])
        sub = fit_on.take(np.isin(np.asarray(fit_on.session), list(keep)))
        if not ((sub.label == 1).any() and (sub.label == 0).any()):
            continue
        det = _fit_with_bar(cfg, name, sub, val_w, f"learning curve {name} {f:g}", progress)
        out.append(LearningPoint(f, len(keep), len(sub), auc(det.score(pos), det.score(neg)), getattr(det, "epochs_", None)))
    return out


def _comparison(rows: list[Row], points: Sequence[str], patterns: Sequence[str]) -> Comparison:
    """Whether the learned detector's floor (observation stream) is below both residuals', per cell."""
    cells, wins, losses = {}, 0, 0
    for p in points:
        for q in patterns:
            got = {r.detector: r for r in rows if (r.stream, r.point, r.pattern) == (REPORTED_STREAM, p, q) and r.evaluated}
            if "lstm" not in got:
                continue
            others = [got[d] for d in RESIDUAL_DETECTORS if d in got]
            if not others:
                continue
            best = min(others, key=lambda r: r.floor.nominal_deg)
            lstm = got["lstm"].floor
            lstm_better = lstm.nominal_deg < best.floor.nominal_deg
            cells[f"{p}/{q}"] = ComparisonCell(lstm.deg, None if lstm.bound is None else lstm.bound.value, best.detector,
                                               best.floor.deg, None if best.floor.bound is None else best.floor.bound.value,
                                               lstm_better)
            wins += int(lstm_better)
            losses += int(lstm.nominal_deg > best.floor.nominal_deg)
    return Comparison(cells, wins, losses,
                      "floors compared on the nominal grid (sustained crossing of AUC 0.9, observation stream)")


CONTROLS_NOTE = ("per detector on the observation stream, pooled and per cell (point/pattern), each with its "
                 "session-bootstrap 95 % interval: zero_magnitude and shuffled_labels (within sessions) retrain the "
                 "detector from scratch with the same options and budget and score the held-out test sessions' "
                 "control view; restored_channel rescores the fitted detector with the attacked joint's position "
                 "channels restored from clean twins that are not among the negatives (exact for C only: for A, B "
                 "and C-loop the torques keep the attack); attacked: the fitted detector on the test split as "
                 "simulated. Verdict (detectors.evaluation.control_verdict): pass when the control's interval holds "
                 "0.5 and the cell's attacked AUC lies outside it, fail when the interval excludes 0.5, "
                 "uninformative when both lie inside, cannot fail for the within-session shuffle where every "
                 "test session holds the same share of positives (docs/controls.md)")
TIMINGS_NOTE = "stage times are as recorded when each stage was computed (a resumed stage keeps its original time)"


def build_report(cfg: CampaignConfig, st: Stages, sessions: list[tuple[SessionSpec, SessionData]],
                 results: dict[tuple[str, str], DetectorResult], gen_seconds: dict[str, float], points: Sequence[str],
                 data: str | Path | None, manifest: HoursManifest | None, wall: dict[str, float], run_wall: float,
                 step_rate: float | None = None, efficiency: dict[str, Efficiency] | None = None) -> CampaignReport:
    """The campaign's report from its stages' results (``step_rate``: the raw mj_step rate measured,
    ``efficiency``: the simulated stages' efficiency in this run)."""
    rows = [dataclasses.replace(r, mode=cfg.mode) for res in results.values() for r in res.rows]
    controls = {d: res.controls for (s, d), res in results.items() if s == REPORTED_STREAM and res.controls is not None}
    counts = {split: sum(1 for s, _ in sessions if s.split == split) for split in SPLITS}
    windows = {split: {"clean": sum(len(d.clean) for s, d in sessions if s.split == split),
                       "injected": sum(len(d.injected) for s, d in sessions if s.split == split)} for split in SPLITS}
    rate = float(sessions[0][1].row_rate_hz) if sessions else None
    hours_timing = None if st.hours_root is None else load_timing(st.hours_root)
    timings = CampaignTimings(
        data_generation_s=sum(gen_seconds.values()), data_generation_by_split_s=gen_seconds,
        clean_hours_simulation_s=None if hours_timing is None else hours_timing.seconds, stages_this_run_s=wall,
        this_run_wall_s=run_wall,
        fit_s={f"{s}/{d}": None if r.info is None else r.info.fit_seconds for (s, d), r in results.items()},
        score_and_rows_s={f"{s}/{d}": None if r.info is None else r.info.score_seconds for (s, d), r in results.items()},
        controls_s={d: c.seconds for d, c in controls.items()}, note=TIMINGS_NOTE, mj_step_per_s=step_rate,
        efficiency=finite(efficiency or {}), efficiency_note=EFFICIENCY_NOTE)
    res = CampaignResults(
        keys=st.keys, campaign_version=CAMPAIGN_VERSION, config=cfg, mode=cfg.mode,
        source="twin" if data is None else f"logs under {data}", row_rate_hz=rate,
        decisions_per_hour=None if rate is None else decisions_per_hour(rate), floor_level=FLOOR_LEVEL,
        points_evaluated=list(points),
        points_note=("" if data is None else "real logs: only C (observation path) is evaluated, injected analytically "
                     "into jpos; A, B and C-loop need the twin to propagate through servo and cables; no clean hours, "
                     "so no alarm budget is estimable"),
        sessions={split: [s.name for s, _ in sessions if s.split == split] for split in SPLITS},
        session_counts=counts, windows=windows, clean_hours=None if manifest is None else manifest.count(), rows=rows,
        alarm_budgets={f"{s}/{d}": r.alarm_budgets for (s, d), r in results.items()}, controls=controls,
        controls_note=CONTROLS_NOTE, detector_info={f"{s}/{d}": r.info for (s, d), r in results.items()},
        lstm_vs_residuals=_comparison(rows, points, cfg.patterns))
    return CampaignReport(res, CampaignMetadata(timings, list(st.resumed), list(st.computed), str(st.root)))
