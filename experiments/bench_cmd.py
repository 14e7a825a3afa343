"""``raven2-twin bench``: throughput of the twin (physics, batched engine, reference loop)."""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout

from twin.atomic import write_text
from twin.commands import sweep
from twin.model import Twin
from twin.params import TwinParams
from twin.replay import SETTLE_S, run_batched, run_reference


def mj_step_rate(load: str = "500g", seconds: float = 20.0) -> float:
    """Raw single-thread ``mj_step`` rate of the model (steps/s), stepped in C by rollout."""
    twin = Twin(load)
    twin.set_pose()
    state0 = twin.get_state()[None]
    nstep = int(seconds / twin.model.opt.timestep)
    control = np.zeros((1, nstep, twin.model.nu))
    data = [mujoco.MjData(twin.model)]
    rollout.rollout(twin.model, data, state0, control[:, :1000])  # warm-up
    t = time.perf_counter()
    rollout.rollout(twin.model, data, state0, control)
    return nstep / (time.perf_counter() - t)


def benchmark(load: str = "500g", seconds: float = 10.0, threads: int | None = None, python_seconds: float = 3.0,
              detector_latency: bool = True) -> dict:
    """Measure the figures of the README's benchmark table (see ``add_parser``); with
    ``detector_latency`` also the fast path's single-thread batch-1 inference p50/p99 (ms),
    eager PyTorch beside the faster variants, measured in the same run."""
    threads = threads or os.cpu_count() or 1
    params = TwinParams.default()
    step_rate = mj_step_rate(load)
    trials = 4 * threads
    cmds = [sweep(seconds, seed=i) for i in range(trials)]
    twin = Twin(load, params, servo_in_engine=True)
    run_batched(twin, [(cmds[0], None)], threads=1)  # warm-up
    t = time.perf_counter()
    run_batched(twin, [(c, None) for c in cmds], threads=threads)
    wall = time.perf_counter() - t
    ticks = trials * (seconds + SETTLE_S) * 1000
    ref_twin = Twin(load, params)
    py_cmd = sweep(python_seconds, seed=0)
    t = time.perf_counter()
    run_reference(ref_twin, py_cmd)
    py_wall = time.perf_counter() - t
    from experiments.latency import lstm_latency

    latency = lstm_latency() if detector_latency else None
    substeps = params.substeps
    batched = ticks / wall
    limit = step_rate * threads / substeps
    return {
        "mj_step_per_s": step_rate,
        "substeps": substeps,
        "threads": threads,
        "batched_ticks_per_s": batched,
        "batched_realtime_factor": batched / 1000.0,
        "python_ticks_per_s": (python_seconds + SETTLE_S) * 1000 / py_wall,
        "physics_limit_ticks_per_s": limit,
        "batched_vs_physics_limit": limit / batched,
        "trials": trials,
        "trial_seconds": seconds,
        "load": load,
        "detector_latency": latency,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}, "
                   f"mujoco {mujoco.__version__}",
    }


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``bench`` subcommand."""
    p = subparsers.add_parser("bench", help="measure twin throughput (physics, batched engine, reference loop)")
    p.add_argument("--json", type=Path, default=None, help="write the figures as JSON")
    p.add_argument("--load", default="500g")
    p.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per batched trial (default 10)")
    p.add_argument("--threads", type=int, default=None, help="threads for the batched engine (default: all cores)")
    p.add_argument("--no-latency", action="store_true", help="skip the detector inference latency")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print (and optionally save) the figures."""
    figures = benchmark(args.load, args.seconds, args.threads, detector_latency=not args.no_latency)
    text = json.dumps(figures, indent=2)
    print(text)
    if args.json is not None:
        write_text(args.json, text + "\n")
    return 0
