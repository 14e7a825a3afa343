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
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from detectors.evaluation import (
    FLOOR_LEVEL,
    ControlData,
    alarm_budget,
    auc,
    labelled_auc,
    retrained_controls,
)
from detectors.registry import RESIDUAL_DETECTORS
from detectors.registry import spec as detector_spec
from detectors.windows import concat
from experiments.campaign.config import (
    CAMPAIGN_VERSION,
    HOUR_SPLITS,
    SPLITS,
    CampaignConfig,
    evaluation_key,
    stage_key,
)
from experiments.campaign.hours import hour_lanes, load_manifest, load_timing, score_hours, simulate_hours
from experiments.campaign.rows import empty_row, evaluate_row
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
from experiments.jsonio import finite
from experiments.stages import progress_bar
from twin.atomic import write_text
from twin.params import TwinParams
from twin.throughput import cores_available, stage_efficiency
from twin.timebase import common_rate, decisions_per_hour

#: The stream whose detectors carry the negative controls (the paper's reported stream).
REPORTED_STREAM = "observation"



@dataclass
class Stages:
    """Where a campaign's stage files live, and what this run loaded rather than computed."""

    out: Path
    sessions_key: str
    hours_key: str | None
    eval_key: str
    resumed: list[str] = field(default_factory=list)
    computed: list[str] = field(default_factory=list)

    @property
    def sessions_root(self) -> Path:
        return self.out / f"sessions-{self.sessions_key}"

    @property
    def hours_root(self) -> Path | None:
        return None if self.hours_key is None else self.out / f"hours-{self.hours_key}"

    @property
    def root(self) -> Path:
        return self.out / f"eval-{self.eval_key}"

    def session(self, spec: SessionSpec) -> Path:
        return self.sessions_root / spec.split / f"{spec.name.replace('/', '__')}.npz"

    def model(self, stream: str, detector: str, control: str = "") -> Path:
        tag = f"-{control}" if control else ""
        return self.root / "models" / f"{stream}-{detector}{tag}{detector_spec(detector).suffix}"

    def result(self, stream: str, detector: str) -> Path:
        return self.root / "results" / f"{stream}-{detector}.json"


def split_sets(data: list[tuple[SessionSpec, SessionData]], split: str, stream: str) -> dict[str, Any]:
    """One split's windows as ``stream`` reads them: clean, injected, injected_clean, level,
    physical_mm, row_rate_hz; {} when the split has no sessions."""
    items = [d for s, d in data if s.split == split]
    if not items:
        return {}
    out: dict[str, Any] = {role: concat([d.view(role, stream) for d in items]) for role in SessionData.ROLES}
    out["level"] = np.concatenate([d.level for d in items])
    out["physical_mm"] = np.concatenate([d.physical_mm for d in items])
    out["row_rate_hz"] = common_rate([d.row_rate_hz for d in items], f"the {split} split")
    return out


def _provenance(data: str | Path | None, specs: list[SessionSpec], params: TwinParams) -> dict[str, Any]:
    if data is None:
        return {"twin_params": json.loads(params.to_json())}
    files = sorted({f for s in specs for f in s.files})
    return {"logs": [[f, Path(f).stat().st_size, Path(f).stat().st_mtime_ns] for f in files]}


EFFICIENCY_NOTE = ("per simulated stage computed in this run: ticks stepped, wall s, the cores it could use (parallel), "
                   "limit_s = ticks x substeps / (mj_step_per_s x parallel), the time MuJoCo alone needs, and "
                   "efficiency = limit_s / wall_s (twin.throughput.stage_efficiency); a stage resumed from its files "
                   "counts only what this run computed")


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


def efficiency_line(stage: str, e: dict[str, Any]) -> str:
    """One line of --progress output on a finished stage's physics efficiency."""
    if e["efficiency"] is None:
        return f"{stage}: {e['ticks']:,} ticks in {e['wall_s']:.1f} s (mj_step rate not measured: no efficiency)"
    return (f"{stage}: {e['ticks']:,} ticks in {e['wall_s']:.1f} s on {e['parallel']} core(s), "
            f"{e['efficiency']:.2f} of the physics limit ({e['limit_s']:.1f} s at {e['mj_step_per_s']:,.0f} mj_step/s)")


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
) -> dict[str, Any]:
    """Run (or resume) a campaign; returns the report (rows, alarm budgets, controls, config, timings).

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
    prov = _provenance(data, specs, params)
    skey = f"{cfg.name}-{stage_key(cfg, 'sessions', prov)}"
    want_hours = data is None and any(cfg.hours_of(s) > 0 for s in HOUR_SPLITS)
    hkey = f"{cfg.name}-{stage_key(cfg, 'hours', prov)}" if want_hours else None
    ekey = f"{cfg.name}-{evaluation_key(cfg, {'sessions': skey, 'hours': hkey or ''})}"
    st = Stages(Path(out), skey, hkey, ekey)
    write_text(st.root / "config.json", json.dumps({"keys": {"sessions": skey, "hours": hkey, "evaluation": ekey},
                                                     "campaign_version": CAMPAIGN_VERSION, "config": cfg.to_dict()},
                                                    indent=1) + "\n")
    wall: dict[str, float] = {}
    if step_rate is None and step_rate_seconds > 0:
        from twin.throughput import mj_step_rate

        step_rate = mj_step_rate("500g", step_rate_seconds)
    from experiments.executor import LocalExecutor

    executor = executor or LocalExecutor(1)
    job_threads, parallel = job_parallelism(executor, threads)
    efficiency: dict[str, dict[str, Any]] = {}

    def tell(msg: str) -> None:  # a stage's summary: in the log, or under the progress bars
        if progress and log is None:
            from tqdm import tqdm

            tqdm.write(msg, file=sys.stderr)
        say(msg)
    # -- 1. sessions --
    t0 = time.perf_counter()
    sessions: list[tuple[SessionSpec, SessionData]] = []
    gen_seconds = dict.fromkeys(SPLITS, 0.0)
    bar = progress_bar(progress, len(specs), "sessions", "session")
    done: dict[int, SessionData] = {}
    for i, spec in enumerate(specs):
        if st.session(spec).is_file():
            done[i] = load_session(st.session(spec))
            st.resumed.append(f"session {spec.name}")
            bar.update(1)
    todo = [i for i in range(len(specs)) if i not in done]

    def finished(k: int, sd: SessionData) -> None:  # in this process, as each job ends: write it at once
        spec = specs[todo[k]]
        save_session(st.session(spec), sd)
        st.computed.append(f"session {spec.name}")
        done[todo[k]] = sd
        bar.set_postfix_str(spec.name)
        bar.update(1)

    if todo:
        say(f"{'simulating' if data is None else 'reading'} {len(todo)} session(s)")
        executor.run(_session_job, [(cfg, specs[i], params, job_threads, data) for i in todo], on_done=finished)
    for i, spec in enumerate(specs):
        gen_seconds[spec.split] += done[i].seconds
        sessions.append((spec, done[i]))
    bar.close()
    wall["sessions_s"] = time.perf_counter() - t0
    if data is None and todo:
        efficiency["sessions"] = stage_efficiency(sum(done[i].ticks for i in todo), wall["sessions_s"], step_rate,
                                                  parallel, params.substeps)
        tell(efficiency_line("sessions", efficiency["sessions"]))
    # -- 2. clean hours --
    t0 = time.perf_counter()
    manifest = None
    if st.hours_root is not None:
        manifest = load_manifest(st.hours_root)
        if manifest is None:
            lanes = hour_lanes(cfg)
            say(f"simulating {sum(ln.seconds for ln in lanes) / 3600:.2f} clean hours in {len(lanes)} lanes")
            bar = progress_bar(progress, sum(ln.seconds for ln in lanes), "clean hours", "lane-s")
            manifest = simulate_hours(cfg, params, st.hours_root, job_threads, progress=bar.update, executor=executor)
            bar.close()
            st.computed.append("clean hours")
            timing = load_timing(st.hours_root) or {}
            resumed_ticks = sum(int(v["ticks"]) for k, v in timing.get("loads", {}).items()
                                if k in timing.get("resumed_loads", []))
            efficiency["clean_hours"] = stage_efficiency(int(timing.get("ticks", 0)) - resumed_ticks,
                                                         time.perf_counter() - t0, step_rate, parallel, params.substeps)
            tell(efficiency_line("clean hours", efficiency["clean_hours"]))
        else:
            st.resumed.append("clean hours")
    wall["clean_hours_s"] = time.perf_counter() - t0
    # -- 3. evaluation --
    t0 = time.perf_counter()
    results: dict[tuple[str, str], dict[str, Any]] = {}
    for stream in cfg.streams:
        sets = {split: split_sets(sessions, split, stream) for split in SPLITS}
        for name in cfg.detectors:
            rpath = st.result(stream, name)
            if rpath.is_file():
                results[(stream, name)] = json.loads(rpath.read_text())
                st.resumed.append(f"results {stream}/{name}")
                continue
            say(f"{stream} / {name}")
            res = evaluate_detector(cfg, st, stream, name, sets, points, manifest, progress)
            write_text(rpath, json.dumps(finite(res), indent=1) + "\n")
            st.computed.append(f"results {stream}/{name}")
            results[(stream, name)] = json.loads(rpath.read_text())
    wall["evaluation_s"] = time.perf_counter() - t0
    report = build_report(cfg, st, sessions, results, gen_seconds, points, data, manifest, wall,
                          time.perf_counter() - t_run)
    report["timings"]["mj_step_per_s"] = step_rate
    report["timings"]["efficiency"] = finite(efficiency)
    report["timings"]["efficiency_note"] = EFFICIENCY_NOTE
    write_text(st.root / "report.json", json.dumps(report, indent=1) + "\n")
    return report


def _control_data(split: dict[str, Any]) -> ControlData | None:
    if not split or not len(split["injected"]):
        return None
    return ControlData(split["clean"], split["injected"], split["injected_clean"])


def _fit_with_bar(cfg: CampaignConfig, name: str, train: Any, val: Any, desc: str, progress: bool) -> Any:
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


def _fit(cfg: CampaignConfig, st: Stages, stream: str, name: str, train: Any, val: Any, control: str = "",
         progress: bool = False) -> tuple[Any, float | None]:
    """Fit (or load) one detector; returns it and the fit time (None when loaded)."""
    sp = detector_spec(name)
    path = st.model(stream, name, control)
    if path.is_file():
        st.resumed.append(f"model {stream}/{name}{'/' + control if control else ''}")
        return sp.load(path), None
    t = time.perf_counter()
    det = _fit_with_bar(cfg, name, train, val, f"fit {stream}/{name}{'/' + control if control else ''}", progress)
    seconds = time.perf_counter() - t
    det.save(path)
    st.computed.append(f"model {stream}/{name}{'/' + control if control else ''}")
    return det, seconds


def _cells(w: Any) -> dict[str, int]:
    pos = w.label == 1
    keys = [f"{p}/{q}" for p, q in zip(w.point[pos].tolist(), w.pattern[pos].tolist())]
    out: dict[str, int] = {}
    for k in keys:
        out[k] = out.get(k, 0) + 1
    return dict(sorted(out.items()))


def evaluate_detector(cfg: CampaignConfig, st: Stages, stream: str, name: str, sets: dict[str, dict[str, Any]],
                      points: Sequence[str], manifest: dict[str, Any] | None, progress: bool) -> dict[str, Any]:
    """Fit (or load) one detector on one stream, score the test sessions and the clean hours,
    evaluate every row; on the reported stream run the negative controls."""
    sp = detector_spec(name)
    pairs = [(p, q) for p in points for q in cfg.patterns]
    if sp.scale != "window" or not sp.applies_to(stream):
        status, note = ("not run", sp.scale_note) if sp.scale != "window" else ("not applicable", sp.stream_note)
        return {"rows": [empty_row(p, q, cfg.joint_of(q), stream, name, status, note).to_json() for p, q in pairs],
                "alarm_budgets": [], "controls": {}, "info": {}}
    train, val, test = sets["train"], sets["validation"], sets["test"]
    fit_on = concat([train["clean"], train["injected"]])
    val_w = concat([val["clean"], val["injected"]]) if val else None
    det, fit_seconds = _fit(cfg, st, stream, name, fit_on, val_w, progress=progress)
    t1 = time.perf_counter()
    neg_scores = det.score(test["clean"])
    pos_scores = det.score(test["injected"])
    rate = test["row_rate_hz"]
    # alarm budgets: thresholds on calibration hours, false alarms measured on measurement hours
    hour_scores = {s: np.zeros(0) for s in HOUR_SPLITS}
    if manifest is not None and st.hours_root is not None:
        if abs(manifest["row_rate_hz"] - rate) > 1e-6 * rate:
            raise ValueError(f"clean hours at {manifest['row_rate_hz']} rows/s, test sessions at {rate} rows/s")
        bar = progress_bar(progress, len(manifest["files"]), f"clean hours {stream}/{name}", "chunk")
        hour_scores = score_hours(st.hours_root, manifest, stream, det.score, progress=bar.update)
        bar.close()
    budgets = [alarm_budget(hour_scores["calibration"], hour_scores["measurement"], b, rate) for b in cfg.budgets_per_hour]
    bar = progress_bar(progress, len(pairs), f"rows {stream}/{name}", "row")
    rows = []
    for p, q in pairs:
        rows.append(evaluate_row(cfg, p, q, stream, name, test, neg_scores, pos_scores, budgets).to_json())
        bar.update(1)
    bar.close()
    score_seconds = time.perf_counter() - t1
    attacked_auc = auc(pos_scores[test["level"] >= 0], neg_scores)
    controls: dict[str, Any] = {}
    if stream == REPORTED_STREAM:
        t2 = time.perf_counter()
        ctrain, cval, ctest = _control_data(train), _control_data(val), _control_data(test)
        if ctrain is not None and ctest is not None:
            def fresh(tr: Any, va: Any) -> Any:
                return _fit_with_bar(cfg, name, tr, va, f"control fit {stream}/{name}", progress)
            controls = retrained_controls(fresh, det, ctrain, cval, ctest, seed=cfg.seed, n_boot=cfg.n_boot)
            controls["attacked"] = {"auc": attacked_auc, "retrained": False, "n_pos": int(np.sum(test["level"] >= 0)),
                                    "n_neg": len(test["clean"])}
            controls["seconds"] = time.perf_counter() - t2
    curve = (learning_curve(cfg, name, val_w, test, fit_on, progress)
             if sp.fits_on == "labelled" and stream == REPORTED_STREAM else [])
    diag = None
    if val_w is not None and (val_w.label == 1).any() and (val_w.label == 0).any():
        diag = labelled_auc(det.score(val_w), val_w.label)
    info: dict[str, Any] = {
        "fits_on": sp.fits_on, "fit_seconds": fit_seconds, "score_seconds": score_seconds,
        "n_train_windows": int(len(fit_on) if sp.fits_on == "labelled" else int((fit_on.label == 0).sum())),
        "train_cells": _cells(fit_on) if sp.fits_on == "labelled" else {},
        "validation_auc": diag, "test_auc_pooled": attacked_auc, "learning_curve": curve,
    }
    for attr in ("loss_history_", "val_history_", "val_cls_history_", "best_epoch_", "stopped_", "epochs_",
                 "train_seconds_"):
        if hasattr(det, attr):
            info[attr.rstrip("_")] = getattr(det, attr)
    alarm = [{"budget_per_h": b.budget_per_h, "threshold": b.threshold, "fpr": b.fpr, "decisions_per_h": b.decisions_per_h,
              "calibration_decisions": b.calibration_decisions, "clean_decisions": b.clean_decisions,
              "expected_exceedances": b.expected_exceedances, "exceedances": b.exceedances, "rate_per_h": b.rate_per_h,
              "rate_ci": None if b.rate_ci is None else list(b.rate_ci), "estimable": b.estimable, "reason": b.reason}
             for b in budgets]
    return {"rows": rows, "alarm_budgets": alarm, "controls": controls, "info": info}


def learning_curve(cfg: CampaignConfig, name: str, val_w: Any, test: dict[str, Any], fit_on: Any,
                   progress: bool = False) -> list[dict[str, Any]]:
    """The detector retrained on the first fraction of the training sessions (each of
    ``cfg.learning_curve``), its pooled test AUC: whether more data would help (the detector
    trained on all of them is the campaign's own, ``test_auc_pooled``)."""
    sessions = sorted(set(np.asarray(fit_on.session).tolist()), key=str)
    neg, pos = test["clean"], test["injected"].take(test["level"] >= 0)
    out = []
    for f in cfg.learning_curve:
        keep = set(sessions[: max(1, math.ceil(f * len(sessions)))])
        sub = fit_on.take(np.isin(np.asarray(fit_on.session), list(keep)))
        if not ((sub.label == 1).any() and (sub.label == 0).any()):
            continue
        det = _fit_with_bar(cfg, name, sub, val_w, f"learning curve {name} {f:g}", progress)
        out.append({"fraction": f, "sessions": len(keep), "n_windows": len(sub),
                    "test_auc": auc(det.score(pos), det.score(neg)), "epochs": getattr(det, "epochs_", None)})
    return out


def _comparison(rows: list[dict[str, Any]], points: Sequence[str], patterns: Sequence[str]) -> dict[str, Any]:
    """Whether the learned detector's floor (observation stream) is below both residuals', per cell."""
    cells, wins, losses = {}, 0, 0
    for p in points:
        for q in patterns:
            got = {r["detector"]: r for r in rows if (r["stream"], r["point"], r["pattern"]) == (REPORTED_STREAM, p, q)
                   and r["status"] == "ok"}
            if "lstm" not in got:
                continue
            others = [got[d] for d in RESIDUAL_DETECTORS if d in got]
            if not others:
                continue
            best = min(others, key=lambda r: r["floor_nominal_deg"])
            lstm_better = got["lstm"]["floor_nominal_deg"] < best["floor_nominal_deg"]
            cells[f"{p}/{q}"] = {"lstm_floor_deg": got["lstm"]["floor_deg"], "lstm_bound": got["lstm"]["floor_bound"],
                                 "best_residual": best["detector"], "residual_floor_deg": best["floor_deg"],
                                 "residual_bound": best["floor_bound"], "lstm_lower": lstm_better}
            wins += int(lstm_better)
            losses += int(got["lstm"]["floor_nominal_deg"] > best["floor_nominal_deg"])
    return {"cells": cells, "lstm_lower_floor": wins, "residual_lower_floor": losses,
            "note": "floors compared on the nominal grid (sustained crossing of AUC 0.9, observation stream)"}


def build_report(cfg: CampaignConfig, st: Stages, sessions: list[tuple[SessionSpec, SessionData]],
                 results: dict[tuple[str, str], dict[str, Any]], gen_seconds: dict[str, float], points: Sequence[str],
                 data: str | Path | None, manifest: dict[str, Any] | None, wall: dict[str, float],
                 run_wall: float) -> dict[str, Any]:
    """The campaign's report (JSON-safe)."""
    rows = [{**r, "mode": cfg.mode} for res in results.values() for r in res["rows"]]
    controls = {d: res["controls"] for (s, d), res in results.items() if s == REPORTED_STREAM and res.get("controls")}
    counts = {split: sum(1 for s, _ in sessions if s.split == split) for split in SPLITS}
    windows = {split: {"clean": sum(len(d.clean) for s, d in sessions if s.split == split),
                       "injected": sum(len(d.injected) for s, d in sessions if s.split == split)} for split in SPLITS}
    rate = sessions[0][1].row_rate_hz if sessions else None
    timings = {
        "data_generation_s": sum(gen_seconds.values()),
        "data_generation_by_split_s": gen_seconds,
        "clean_hours_simulation_s": None if st.hours_root is None else (load_timing(st.hours_root) or {}).get("seconds"),
        "stages_this_run_s": wall,
        "this_run_wall_s": run_wall,
        "fit_s": {f"{s}/{d}": r.get("info", {}).get("fit_seconds") for (s, d), r in results.items()},
        "score_and_rows_s": {f"{s}/{d}": r.get("info", {}).get("score_seconds") for (s, d), r in results.items()},
        "controls_s": {d: c.get("seconds") for d, c in controls.items()},
        "note": "stage times are as recorded when each stage was computed (a resumed stage keeps its original time)",
    }
    return finite({
        "keys": {"sessions": st.sessions_key, "hours": st.hours_key, "evaluation": st.eval_key},
        "campaign_version": CAMPAIGN_VERSION,
        "config": cfg.to_dict(),
        "mode": cfg.mode,
        "source": "twin" if data is None else f"logs under {data}",
        "row_rate_hz": rate,
        "decisions_per_hour": None if rate is None else decisions_per_hour(rate),
        "floor_level": FLOOR_LEVEL,
        "points_evaluated": list(points),
        "points_note": ("" if data is None else "real logs: only C (observation path) is evaluated, injected analytically "
                        "into jpos; A, B and C-loop need the twin to propagate through servo and cables; no clean hours, "
                        "so no alarm budget is estimable"),
        "sessions": {split: [s.name for s, _ in sessions if s.split == split] for split in SPLITS},
        "session_counts": counts,
        "windows": windows,
        "clean_hours": None if manifest is None else {k: manifest[k] for k in ("decisions", "hours", "row_rate_hz",
                                                                                 "decisions_per_hour")},
        "rows": rows,
        "alarm_budgets": {f"{s}/{d}": r.get("alarm_budgets", []) for (s, d), r in results.items()},
        "controls": controls,
        "controls_note": ("per detector on the observation stream: zero_magnitude and shuffled_labels (within sessions) "
                          "retrain the detector from scratch with the same options and budget and score the held-out "
                          "test sessions' control view (passes: AUC within 0.05 of 0.5); restored_channel rescores the "
                          "fitted detector with the attacked joint's position channels restored from clean twins that "
                          "are not among the negatives (exact for C only: for A, B and C-loop the torques keep the "
                          "attack); attacked: the fitted detector's pooled AUC"),
        "detector_info": {f"{s}/{d}": r.get("info", {}) for (s, d), r in results.items()},
        "lstm_vs_residuals": _comparison(rows, points, cfg.patterns),
        "timings": timings,
        "resumed": list(st.resumed),
        "computed": list(st.computed),
        "output": str(st.root),
    })
