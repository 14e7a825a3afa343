"""The paper's analytic construction on the campaign's windows: the model identified on the clean
training sessions, and each test session's injected windows rebuilt by the paper's construction
(twin.analytic) from their clean twins, or from a real log's own rows."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from detectors.windows import (
    WINDOW,
    WindowSet,
    _deviation,
    desired_channel,
    difference_channel,
    position_channel,
    reported_joints,
    torque_channel,
)
from experiments.campaign import CampaignConfig
from experiments.campaign.sessions import (
    SessionData,
    SessionSpec,
    data_session,
    plan_session,
    read_data_log,
    session_commands,
    twin_rate,
)
from experiments.crosscheck.record import Identification
from twin.analytic import ANALYTIC_POINTS, AnalyticModel, analytic_log, analytic_offsets, held_stamps, window_rows
from twin.injection import Injection
from twin.params import TwinParams
from twin.telemetry import Telemetry
from twin.timebase import DECIMATION, TICKS_PER_S, frame_rate


def training_logs(cfg: CampaignConfig, specs: Sequence[SessionSpec], params: TwinParams, data: str | Path | None,
                  threads: int | None = None) -> list[Telemetry]:
    """The clean training sessions as logs at their own row rate: the twin's simulated once
    each without injections (grouped by load, one batched call per load), or the logs' own."""
    train = [s for s in specs if s.split == "train"]
    if data is not None:
        return [read_data_log(f, cfg) for s in train for f in s.files]
    from twin.model import Twin
    from twin.replay import SETTLE_S, run_batched
    from twin.telemetry import resample_hold
    from twin.trial import telemetry_from_run

    rate = twin_rate(cfg, params)
    out: dict[str, Telemetry] = {}
    for load in sorted({s.load for s in train}):
        group = [s for s in train if s.load == load]
        twin = Twin(load, params, servo_in_engine=True)
        runs = run_batched(twin, [(session_commands(s.generator, cfg.duration_s, s.seed), None) for s in group],
                           threads=threads, settle_s=SETTLE_S)
        for s, run in zip(group, runs):
            out[s.name] = resample_hold(telemetry_from_run(run, None, cfg.torque_logging), rate, origin=0.0)
    return [out[s.name] for s in train]


def identify_model(logs: list[Telemetry], torque_logging: str) -> tuple[AnalyticModel, Identification]:
    """The paper's ARX (na 6, nb 4, delay chosen on held-out sessions) and torque-to-motion
    gains of J1-J3 from clean logs (calibration.identify.identification), and what it was identified on."""
    from calibration.identify import identification

    ident = identification(logs)
    return ident.analytic_model(torque_logging), Identification.of(ident)



# ----------------------------------------------------------------------------- analytic windows


def twin_grid(first_tick: int, piece_ticks: int) -> np.ndarray:
    """The 1 kHz stamps (s, session clock) of a twin piece starting at tick ``first_tick``: the
    samples the twin's injection of that piece was drawn on."""
    return (first_tick + np.arange(piece_ticks)) / TICKS_PER_S


def edit_windows(clean: WindowSet, x_cmd: np.ndarray, injections: Sequence[Injection], grids: Sequence[np.ndarray],
                 rows: Sequence[np.ndarray], model: AnalyticModel) -> tuple[WindowSet, np.ndarray]:
    """The paper's injected windows made from clean windows (one injection, one sample grid and
    the window's row instants each, s; twin.analytic.window_rows): the reported position, desired
    position (aux and command stream) and torque channels edited at the window's frames
    (twin.analytic.analytic_offsets), the first differences recomputed as
    detectors.windows.make_windows computes them, and the realised deviation of the edit
    (detectors.windows' definition: peak over the corrupted frames, RMS for noise)."""
    n = len(clean)
    if not (len(x_cmd) == len(injections) == len(grids) == len(rows) == n):
        raise ValueError("edit_windows: need one injection, one grid and one row set per clean window")
    x = np.array(clean.x, np.float64)
    aux = np.array(clean.aux, np.float64)
    xc = np.array(x_cmd, np.float64)
    corrupted = np.zeros((n, WINDOW), bool)
    for k, (inj, grid, instants) in enumerate(zip(injections, grids, rows)):
        grid = np.asarray(grid, float)
        dq, dqd, dtau = (a[::DECIMATION] for a in analytic_offsets(inj, model, grid, instants))
        x[k, :, position_channel(inj.joint)] += dq
        x[k, :, torque_channel(inj.joint)] += dtau
        xc[k, :, position_channel(inj.joint)] += dqd
        xc[k, :, torque_channel(inj.joint)] += dtau
        if desired_channel(inj.joint) is not None:
            aux[k, :, desired_channel(inj.joint)] += dqd
        corrupted[k] = held_stamps(grid, instants[::DECIMATION]) >= inj.onset - 1e-12
    for arr in (x, xc):
        for j in range(3):
            d = difference_channel(j)
            arr[:, 0, d] = 0.0
            arr[:, 1:, d] = np.diff(arr[:, :, position_channel(j)], axis=1)
    joint = np.array([inj.joint for inj in injections], np.int64)
    dev, mm = np.zeros(n), np.zeros(n)
    for j in sorted(set(joint.tolist())):
        sel = joint == j
        pats = np.array([injections[k].pattern for k in np.flatnonzero(sel)])
        for pat in sorted(set(pats.tolist())):
            ix = np.flatnonzero(sel)[pats == pat]
            first = np.argmax(corrupted[ix], axis=1)
            pose = reported_joints(clean.x[ix, first])
            d, m = _deviation(x[ix, :, position_channel(j)], np.asarray(clean.x[ix, :, position_channel(j)], float),
                              corrupted[ix], pose, j, pat)
            dev[ix], mm[ix] = d, m
    label = corrupted.any(axis=1).astype(np.int64)
    rotary = joint != 2
    out = replace(clean, x=x.astype(np.float32), aux=aux.astype(np.float32), label=label,
                  joint=np.where(label == 1, joint, -1),
                  magnitude=np.array([inj.magnitude for inj in injections], float) * label,
                  deviation=dev * label, deviation_deg=np.where(rotary, np.degrees(dev) * label, np.nan),
                  deviation_mm=mm * label,
                  point=np.array([inj.point if lb else "" for inj, lb in zip(injections, label)], dtype=object),
                  pattern=np.array([inj.pattern if lb else "" for inj, lb in zip(injections, label)], dtype=object))
    return out, xc.astype(np.float32)


def twin_analytic_session(cfg: CampaignConfig, spec: SessionSpec, sd: SessionData, params: TwinParams,
                          model: AnalyticModel) -> tuple[SessionData, list[Injection]]:
    """A twin test session with its command-path and observation windows replaced by the
    paper's construction of the same injections (twin.analytic), from each window's clean twin;
    C-loop windows are dropped (no analytic construction). Raises ValueError when the stored
    windows do not match the session's plan (a campaign made by other code)."""
    sp = plan_session(cfg, spec, params)
    plan = sp.plan
    inj = sd.injected
    if len(plan) != len(inj):
        raise ValueError(f"{spec.name}: the stored session holds {len(inj)} injected windows, its plan {len(plan)}: "
                         "the campaign's sessions were not made by this code")
    rate = sd.row_rate_hz
    for k, p in enumerate(plan):
        t0 = p.start / frame_rate(rate)
        if (inj.point[k], inj.pattern[k]) != (p.injection.point, p.injection.pattern) or \
                not math.isclose(float(inj.magnitude[k]), p.injection.magnitude, rel_tol=1e-9, abs_tol=1e-15) or \
                not -1.001e-3 <= float(inj.t_start[k]) - t0 <= 1e-9:  # a row holds the latest 1 kHz sample
            raise ValueError(f"{spec.name}: injected window {k} ({inj.point[k]} {inj.pattern[k]}, t = "
                             f"{float(inj.t_start[k]):.3f} s) is not its plan's ({p.injection.point} "
                             f"{p.injection.pattern}, t = {t0:.3f} s): the campaign's sessions were not made by this code")
    keep = np.array([p.injection.point in ANALYTIC_POINTS for p in plan], bool)
    ix = np.flatnonzero(keep)
    injections = [plan[i].injection for i in ix]
    grids = [twin_grid(sp.first_tick[plan[i].start], sp.piece_ticks) for i in ix]
    rows = [window_rows(DECIMATION * plan[i].start, rate) for i in ix]
    clean_twins = sd.injected_clean.take(ix)
    edited, xc = edit_windows(clean_twins, sd.x_cmd["injected_clean"][ix], injections, grids, rows, model)
    out = SessionData(sd.clean, edited, clean_twins, sd.level[ix], np.full(len(ix), np.nan),
                      {"clean": sd.x_cmd["clean"], "injected": xc, "injected_clean": sd.x_cmd["injected_clean"][ix]},
                      sd.seconds, rate)
    return out, injections


def data_analytic_session(cfg: CampaignConfig, spec: SessionSpec, model: AnalyticModel) -> SessionData:
    """A real-log test session's windows with A, B and C injected by the paper's construction
    on the log's own rows (twin.analytic.analytic_log), planned as the campaign plans a real
    log's injections (experiments.campaign.sessions.data_session)."""
    return data_session(cfg, spec, ANALYTIC_POINTS, edit=lambda rows, inj: analytic_log(rows, inj, model))

