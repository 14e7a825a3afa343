"""``run_crosscheck``: the campaign run (or resumed), the analytic model identified (a resumable
stage of experiments.stages.StageStore), the analytic windows built and scored, the report
assembled as experiments.crosscheck.record.CrosscheckReport and written."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from detectors.evaluation import FLOOR_LEVEL
from detectors.registry import PAPER_DETECTORS
from detectors.registry import spec as detector_spec
from experiments.campaign import CampaignConfig, run_campaign
from experiments.campaign.rows import evaluate_row
from experiments.campaign.runner import SplitSet, split_sets
from experiments.campaign.sessions import SessionData, SessionSpec, data_sessions, load_session, twin_sessions
from experiments.crosscheck.campaign_side import CampaignSide, campaign_side
from experiments.crosscheck.compare import (
    PAPER,
    crosscheck_rows,
    deviation_ratios,
    example_trials,
    explain,
    millimetres,
    paired_ratio_ci,
    paper_tables,
)
from experiments.crosscheck.construction import data_analytic_session, identify_model, training_logs, twin_analytic_session
from experiments.crosscheck.record import (
    CROSSCHECK_VERSION,
    CrosscheckReport,
    CrosscheckResults,
    CrosscheckRun,
    CrosscheckTimings,
    Identification,
    model_from_json,
)
from experiments.jsonio import finite
from experiments.records import RatioKind, Row
from experiments.stages import StageStore, code_fingerprint, content_key
from twin.analytic import ANALYTIC_POINTS, AnalyticModel
from twin.atomic import write_text
from twin.params import TwinParams

#: Version of the analytic model stage's file (its content key).
MODEL_STAGE_VERSION = 1
#: The code the identified model depends on beyond the campaign's sessions (their key covers the twin).
MODEL_CODE = ("calibration/*.py", "twin/analytic.py", "experiments/crosscheck/construction.py",
              "experiments/crosscheck/record.py")

NOTES = {
    "floors": ("sustained AUC 0.9 crossing on the nominal grid, in degrees of each construction's own realised "
               "reported deviation (twin: against the window's clean twin; analytic: the edit itself); ratio = "
               "twin / analytic; ratio_nominal the same on the injected magnitude (the attacker's effort: rad, "
               "or for B the torque of that static deviation); kind '=' both found, '<=' / '>=' one side a "
               "grid-edge bound"),
    "same_data": ("the analytic windows are the campaign's test windows' clean twins with the very injections "
                  "the twin propagated, against the same negatives, scored by the same fitted detectors and "
                  "evaluated by the same row code and alarm budgets"),
    "c_loop": "C-loop has no analytic construction (the paper had none) and is not cross-checked",
}


def model_stage(store: StageStore, cfg: CampaignConfig, camp: CampaignSide, specs: list[SessionSpec], params: TwinParams,
                data: str | Path | None, threads: int | None) -> tuple[AnalyticModel, Identification]:
    """The analytic model identified on the clean training sessions, or loaded from its stage file
    (``analytic-<name>-<key>/model.json``; the key: the campaign's sessions key, the torque logged,
    the identification's code). A computed and a resumed model are the same numbers (the value
    used is the one read back from the file)."""
    key = content_key({"version": MODEL_STAGE_VERSION, "sessions": camp.part.keys["sessions"],
                       "torque_logging": cfg.torque_logging, "code": code_fingerprint(MODEL_CODE)})
    path = store.folder("analytic", f"{cfg.name}-{key}") / "model.json"

    def compute() -> dict[str, object]:
        model, ident = identify_model(training_logs(cfg, specs, params, data, threads), cfg.torque_logging)
        return {"model": model.to_dict(), "identification": ident.to_json()}

    doc = store.json_stage("analytic model", path, compute)
    return model_from_json(doc["model"], f"{path}: model"), Identification.from_json(doc["identification"],
                                                                                     f"{path}: identification")


def _analytic_rows(cfg: CampaignConfig, camp: CampaignSide, stream: str, name: str, test: SplitSet,
                   points: list[str], twin_test: SplitSet | None = None) -> tuple[list[Row], dict[tuple[str, str, str, str],
                                                                                        list[float | None]]]:
    """The analytic windows' rows of one (stream, detector), scored by the campaign's fitted
    detector against the campaign's negatives and budgets (``test``: the campaign's split_sets),
    and, given the twin's test windows (``twin_test``), each row's paired bootstrap interval of
    the realised ratio twin / analytic (experiments.crosscheck.compare.paired_ratio_ci) by key."""
    sp = detector_spec(name)
    path = camp.stages.model(stream, name)
    if not sp.applies_to(stream) or not path.is_file():
        return [], {}
    det = sp.load(path)
    neg, pos = det.score(test.clean), det.score(test.injected)
    budgets = camp.budgets(stream, name)
    rows = [evaluate_row(cfg, p, q, stream, name, test, neg, pos, budgets) for p in points for q in cfg.patterns]
    cis: dict[tuple[str, str, str, str], list[float | None]] = {}
    if twin_test is not None:
        twin_pos = det.score(twin_test.injected)
        for p in points:
            for q in cfg.patterns:
                ci = paired_ratio_ci(cfg, p, q, twin_test, twin_pos, test, pos, neg)
                if ci is not None:
                    cis[(p, q, stream, name)] = ci
    return rows, cis


def _twin_side(sd: SessionData) -> SessionData:
    """A twin test session's windows of the points with an analytic construction (C-loop dropped)."""
    keep = np.array([p in ANALYTIC_POINTS for p in sd.injected.point], bool)
    return SessionData(sd.clean, sd.injected.take(keep), sd.injected_clean.take(keep), sd.level[keep], sd.physical_mm[keep],
                       {r: (v if r == "clean" else v[keep]) for r, v in sd.x_cmd.items()}, sd.seconds, sd.row_rate_hz)


def run_crosscheck(cfg: CampaignConfig, out: str | Path, data: str | Path | None = None, threads: int | None = None,
                   params: TwinParams | None = None, log: Callable[[str], None] | None = None, progress: bool = False,
                   executor: Any | None = None, step_rate_seconds: float = 0.0, command: str | None = None
                   ) -> CrosscheckReport:
    """Run (or resume) the campaign, then the analytic construction on its sessions (the package's
    docstring); writes ``crosscheck.json`` in the campaign's evaluation folder and returns the
    report as read back from that JSON."""
    say = log or (lambda _m: None)
    t_run = time.perf_counter()
    params = params or TwinParams.default()
    camp = campaign_side(run_campaign(cfg, out, data=data, threads=threads, params=params, log=log, progress=progress,
                                      executor=executor, step_rate_seconds=step_rate_seconds), out)
    store = StageStore(Path(out))
    specs = twin_sessions(cfg) if data is None else data_sessions(data, cfg)
    t0 = time.perf_counter()
    say("identifying the analytic model on the clean training sessions")
    model, ident = model_stage(store, cfg, camp, specs, params, data, threads)
    t_ident = time.perf_counter() - t0
    t0 = time.perf_counter()
    tests = [s for s in specs if s.split == "test"]
    twin_sd: list[SessionData] = []
    analytic_sd: list[SessionData] = []
    examples = []
    for i, spec in enumerate(tests):
        if data is None:
            sd = load_session(camp.stages.session(spec))
            an, injections = twin_analytic_session(cfg, spec, sd, params, model)
            twin_sd.append(_twin_side(sd))
            if i == 0:
                examples = example_trials(cfg, spec, twin_sd[-1], an, injections)
        else:
            an = data_analytic_session(cfg, spec, model)
        analytic_sd.append(an)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    points = [p for p in ANALYTIC_POINTS if data is not None or p in cfg.points]
    analytic_rows: list[Row] = []
    ratio_cis: dict[tuple[str, str, str, str], list[float | None]] = {}
    for stream in cfg.streams:
        test = split_sets(list(zip(tests, analytic_sd)), "test", stream)
        if test is None:
            raise ValueError(f"campaign {cfg.name}: no test sessions to cross-check")
        twin_test = split_sets(list(zip(tests, twin_sd)), "test", stream) if data is None else None
        for name in (d for d in cfg.detectors if d in PAPER_DETECTORS):
            rows_, cis = _analytic_rows(cfg, camp, stream, name, test, points, twin_test)
            analytic_rows += rows_
            ratio_cis.update(cis)
            say(f"analytic rows {stream}/{name}")
    t_eval = time.perf_counter() - t0
    twin_rows = [r for r in camp.rows if r.point in points and r.detector in PAPER_DETECTORS] if data is None else []
    rows = crosscheck_rows(twin_rows, analytic_rows, ratio_cis)
    if data is not None:
        rows = [replace(r, ratio_kind=RatioKind.NO_TWIN) for r in rows]
    ratios = deviation_ratios(twin_sd, analytic_sd, cfg.magnitudes_deg, points, cfg.patterns) if data is None else []
    results = CrosscheckResults(
        CROSSCHECK_VERSION, "twin" if data is None else f"logs under {data}", FLOOR_LEVEL, camp.part, model, ident, points,
        rows, analytic_rows, ratios, examples, explain(rows, ratios, model, params.gains) if data is None else [],
        paper_tables(twin_rows, analytic_rows), millimetres(twin_sd) if data is None else None, PAPER, NOTES)
    timings = CrosscheckTimings(t_ident, t_build, t_eval, time.perf_counter() - t_run, camp.this_run_wall_s,
                                camp.mj_step_per_s)
    run = CrosscheckRun(command or " ".join(["raven2-twin", *sys.argv[1:]]), camp.run, timings, **store.provenance())
    doc = finite(CrosscheckReport(results, run).to_json())
    write_text(camp.stages.root / "crosscheck.json", json.dumps(doc, indent=1) + "\n")
    return CrosscheckReport.from_json(doc, str(camp.stages.root / "crosscheck.json"))
