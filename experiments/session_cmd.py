"""``raven2-twin session``: hours of one or all load conditions as hourly logs (resumable)."""

from __future__ import annotations

import argparse
import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from twin.params import LOADS, TwinParams
from twin.session import GENERATORS, SESSION_LOG_RATE_HZ, SessionConfig, run_session


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``session`` subcommand."""
    p = subparsers.add_parser("session", help="simulate hour-scale sessions as hourly 252-column logs (resumable)")
    p.add_argument("--load", choices=[*LOADS, "all"], default="all")
    p.add_argument("--hours", type=int, default=6)
    p.add_argument("--hour-s", type=float, default=3600.0, help="seconds per 'hour' file (default 3600; smaller for trials)")
    p.add_argument("--chunk-s", type=float, default=60.0, help="seconds simulated per chunk (memory bound)")
    p.add_argument("--log-rate", type=float, default=SESSION_LOG_RATE_HZ,
                   help=f"log rows per second (default {SESSION_LOG_RATE_HZ:g})")
    p.add_argument("--commands", choices=list(GENERATORS), default="sweep")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--params", type=Path, default=None, help="twin parameter file (default: the shipped calibration)")
    p.add_argument("--out", type=Path, required=True, help="output folder (a rerun resumes there)")
    p.add_argument("--workers", type=int, default=None, help="processes for --load all (default: cores)")
    p.add_argument("--json", type=Path, default=None, help="write every session's summary (hourly points, slow path)")
    p.set_defaults(func=run)


def _one(config: SessionConfig, out: Path, params_path: Path | None) -> dict:
    params = TwinParams.load(params_path) if params_path else TwinParams.default()
    return run_session(config, out, params)


def slow_path_report(summary: dict, n_fit: int = 3) -> dict | None:
    """The session-scale consistency test on a session's hourly points (None if too few hours)."""
    import numpy as np

    from detectors.slow_path import ChunkPoints, SlowPath

    pts = summary["points"]
    if len(pts) <= n_fit:
        return None
    points = ChunkPoints(np.array([p["hour"] for p in pts], float) * summary["config"]["hour_s"],
                         np.array([p["e1"] for p in pts]), np.array([p["d"] for p in pts]))
    det = SlowPath(n_fit=n_fit).fit(points)
    result = det.test(points)
    return {"n_fit": n_fit, "slope": float(det.slope_), "intercept_deg": float(np.degrees(det.intercept_)),
            "statistic_deg": float(np.degrees(result.statistic)), "threshold_deg": float(np.degrees(result.threshold)),
            "alarm": bool(result.alarm)}


def run(args: argparse.Namespace) -> int:
    """Run the sessions, one process per load, and print each one's drift."""
    loads = list(LOADS) if args.load == "all" else [args.load]
    configs = [SessionConfig(load, args.hours, args.hour_s, args.chunk_s, args.log_rate, args.commands, args.seed)
               for load in loads]
    workers = min(len(configs), args.workers or os.cpu_count() or 1)
    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            summaries = list(pool.map(_one, configs, [args.out] * len(configs), [args.params] * len(configs)))
    else:
        summaries = [_one(c, args.out, args.params) for c in configs]
    for s in summaries:
        c = s["config"]
        print(f"{c['load']:>9}: {c['hours']} x {c['hour_s']:g} s, e1 drift {s['e1_drift_deg']:+.4f} deg, "
              f"d drift {s['d_drift_counts']:+.1f} counts, {s['wall_s_this_run']:.0f} s wall this run")
        s["slow_path"] = slow_path_report(s)
        if s["slow_path"] is not None:
            sp = s["slow_path"]
            print(f"{'':>9}  slow path (fit on hours 0-{sp['n_fit'] - 1}): a = {sp['slope']:.4g}, "
                  f"b = {sp['intercept_deg']:.4f} deg, statistic {sp['statistic_deg']:.4f} deg "
                  f"vs threshold {sp['threshold_deg']:.4f} deg: "
                  f"{'ALARM' if sp['alarm'] else 'no alarm'}")
    print(json.dumps({"out": str(args.out), "files": [f for s in summaries for f in s["files"]]}))
    if args.json is not None:
        from twin.atomic import write_text

        write_text(args.json, json.dumps(summaries, indent=2))
    return 0
