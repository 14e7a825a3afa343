"""``raven2-twin session``: hours of one or all load conditions as hourly logs (resumable)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import TYPE_CHECKING

from experiments.cli import add_mkdir_option, check_input, check_output, check_output_folder, source_constant
from experiments.jsonio import write_json
from twin.params import LOADS, TwinParams

if TYPE_CHECKING:
    from twin.session import SessionConfig

#: Command generators of a session (keys of twin.session.GENERATORS, read without importing mujoco).
GENERATORS: tuple[str, ...] = source_constant("twin.session", "GENERATORS")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``session`` subcommand."""
    p = subparsers.add_parser("session", help="simulate hour-scale sessions as hourly 252-column logs (resumable)")
    p.add_argument("--load", choices=[*LOADS, "all"], default="all",
                   help="load condition, or all three in parallel processes (default all; idle: the arm holds still)")
    p.add_argument("--hours", type=int, default=6, help="number of hourly log files per load (default 6)")
    p.add_argument("--hour-s", type=float, default=3600.0, metavar="S",
                   help="seconds per 'hour' file (default 3600; smaller for trials)")
    p.add_argument("--chunk-s", type=float, default=60.0, metavar="S",
                   help="seconds simulated per chunk, bounds memory (default 60)")
    p.add_argument("--log-rate", type=float, default=None,
                   help="log rows per second (default: the twin's own, log_rate_hz of the parameter file)")
    p.add_argument("--commands", choices=list(GENERATORS), default="sweep",
                   help="command generator of the moving loads (default sweep; idle holds still)")
    p.add_argument("--seed", type=int, default=0, help="seed of the command generator and noise (default 0)")
    p.add_argument("--params", type=Path, default=None, metavar="FILE.json",
                   help="twin parameter file (default: the shipped calibration)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (required; a rerun resumes there)")
    p.add_argument("--workers", type=int, default=None,
                   help="processes for --load all (default: cores), or CPUs of a local Ray instance with --executor ray")
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="where the loads run: local processes (default) or Ray tasks (optional extra [ray]; "
                   "RAY_ADDRESS picks a cluster, else a local instance); the logs and numbers are the same")
    p.add_argument("--json", type=Path, default=None, metavar="FILE.json",
                   help="also write every session's summary (hourly points, slow path) as JSON (default: none)")
    add_mkdir_option(p)
    p.set_defaults(func=run)


def _one(config: SessionConfig, out: Path, params_path: Path | None) -> dict:
    from twin.session import run_session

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
    from twin.session import SessionConfig

    check_output_folder(args.out, "--out", args.mkdir)
    check_output(args.json, "--json", args.mkdir)
    if args.params is not None:
        check_input(args.params, "--params")
    if args.hours < 1:
        raise ValueError(f"--hours must be >= 1, got {args.hours}")
    if args.load == "idle" and args.commands != "sweep":
        raise ValueError(f"--commands {args.commands} with --load idle would do nothing: the idle arm holds still")
    loads = list(LOADS) if args.load == "all" else [args.load]
    configs = [SessionConfig(load, args.hours, args.hour_s, args.chunk_s, args.log_rate, args.commands, args.seed)
               for load in loads]
    from experiments.executor import close, make_executor

    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    workers = min(len(configs), args.workers or os.cpu_count() or 1)
    executor = make_executor(args.executor, workers if args.executor == "local" else args.workers)
    try:  # each load is one job; its hourly logs are written (and resumable) as it runs
        summaries = executor.run(_one, [(c, args.out, args.params) for c in configs])
    finally:
        close(executor)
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
    files = [f for s in summaries for f in s["files"]]
    print(f"{len(files)} hourly log(s) in {args.out}" + (f"; summary: {args.json}" if args.json is not None else ""))
    if args.json is not None:
        write_json(args.json, summaries)
    return 0
