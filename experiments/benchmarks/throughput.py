"""``raven2-twin bench``: throughput of the twin (physics, batched engine, autonomous mode,
reference loop), the detector's inference latency and the command line's start-up time
(``cli_help_s``)."""

from __future__ import annotations

import dataclasses
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from twin.params import TwinParams
from twin.throughput import mj_step_rate_threads, mj_step_rates, stage_efficiency
from twin.timebase import TICKS_PER_S

_REPO = Path(__file__).resolve().parents[2]


def cli_help_seconds(repeats: int = 5) -> dict:
    """Wall time (s) of ``raven2-twin --help`` and ``raven2-twin simulate --help``, each in a fresh
    Python process (``python -m experiments.cli``, the entry point's code): median and max of
    ``repeats`` runs, start-up of the interpreter included."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(_REPO), os.environ.get("PYTHONPATH", "")])))
    out = {}
    for key, argv in (("cli_help_s", ["--help"]), ("cli_simulate_help_s", ["simulate", "--help"])):
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "experiments.cli", *argv], check=True, capture_output=True, env=env)
            times.append(time.perf_counter() - t)
        out[key] = statistics.median(times)
        out[key[:-2] + "_max_s"] = max(times)
    out["cli_repeats"] = repeats
    return out


def _timed(run: Callable[[], object]) -> tuple[float, float]:
    """Wall and CPU seconds (this process, all its threads) of ``run()``."""
    t, c = time.perf_counter(), time.process_time()
    run()
    return time.perf_counter() - t, time.process_time() - c


def benchmark(load: str = "500g", seconds: float = 10.0, threads: int | None = None, python_seconds: float = 3.0,
              detector_latency: bool = True, rig: str | None = None, repeats: int = 3) -> dict:
    """Measure the figures of the README's benchmark table (see ``add_parser``); with
    ``detector_latency`` also the fast path's single-thread batch-1 inference p50/p99 (ms),
    eager PyTorch beside the faster variants, measured in the same run; and the command line's
    start-up (``cli_help_seconds``). ``rig``: the software build the engines run (twin.rig; default:
    the shipped parameter file's). ``repeats``: rounds of (mj_step rate, batched on all threads, mj_step
    rate, batched on one, autonomous, mj_step rate), each kept under ``rounds``; each engine is read
    against the mean of the raw-rate probes on either side of it (a shared machine's speed moves
    between a probe and the run after it); the top-level figures are the rounds' medians, and
    ``pair_medians`` the medians of each round's own ratios."""
    import mujoco

    from twin.autonomous import default_engine, run_continued
    from twin.commands import sweep
    from twin.model import Twin
    from twin.replay import SETTLE_S, BatchedEngine, run_batched, run_reference

    threads = threads or os.cpu_count() or 1
    params = TwinParams.default()
    if rig is not None:
        params = dataclasses.replace(params, rig=rig)
    trials = 4 * threads
    cmds = [sweep(seconds, seed=i) for i in range(trials)]
    twin = Twin(load, params, servo_in_engine=True)
    run_batched(twin, [(cmds[0], None)], threads=1)  # warm-up
    ticks = trials * (seconds + SETTLE_S) * TICKS_PER_S
    rounds = []
    for _ in range(repeats):
        # each round: the raw rate, then the engines right after it (the pairs' ratios hold when
        # the machine's speed drifts between rounds; the figures below are the rounds' medians)
        rate, rate_cpu = mj_step_rates(load)
        rate_threads = mj_step_rate_threads(load, threads=threads)
        engine = BatchedEngine(twin, trials, threads)  # fresh: its rollout_s are this run's
        wall, cpu = _timed(lambda e=engine: run_batched(twin, [(c, None) for c in cmds], threads=threads, engine=e))
        rollout_s = max(engine.rollout_s)  # the slowest group's physics; the rest of the wall is Python
        # the raw rate again right after it: the batched run is read against the mean of the probes on
        # either side (the floors' stages' way, twin.throughput.stage_efficiency; the machine's speed moves
        # between a probe and the run after it), the later engines against this one and the round's last
        rate_after, _ = mj_step_rates(load)
        rate_b = (rate + rate_after) / 2
        # the same trials on one thread: what a thread costs, apart from how the threads scale
        wall1, cpu1 = _timed(lambda: run_batched(twin, [(c, None) for c in cmds], threads=1))
        # autonomous mode: the same trials with the task controller correcting them once per period,
        # on its default engine (the C loop of periods where it drives the build) and on the Python one
        auto_wall, auto_cpu = _timed(lambda: run_continued(twin, "autonomous", [(c, None) for c in cmds],
                                                           params.log_rate_hz, threads=threads))
        auto_py_wall, _ = _timed(lambda: run_continued(twin, "autonomous", [(c, None) for c in cmds],
                                                       params.log_rate_hz, threads=threads, engine="python"))
        rate_end, _ = mj_step_rates(load)
        rate_later = (rate_after + rate_end) / 2
        rounds.append({"mj_step_per_s": rate, "mj_step_per_cpu_s": rate_cpu, "mj_step_threads_per_s": rate_threads,
                       "mj_step_after_batched_per_s": rate_after, "mj_step_end_per_s": rate_end,
                       "batched_mj_step_per_s": rate_b, "later_mj_step_per_s": rate_later,
                       "batched_wall_s": wall, "batched_cpu_s": cpu, "batched_rollout_s": list(engine.rollout_s),
                       "batched_outside_rollout_s": wall - rollout_s,
                       "batched_rollout_efficiency": ticks * params.substeps / (rate_b * threads * rollout_s),
                       "batched_1_thread_wall_s": wall1, "batched_1_thread_cpu_s": cpu1, "autonomous_wall_s": auto_wall,
                       "autonomous_cpu_s": auto_cpu, "autonomous_python_wall_s": auto_py_wall,
                       "batched_efficiency": ticks * params.substeps / (rate_b * threads * wall),
                       "batched_efficiency_at_start_probe": ticks * params.substeps / (rate * threads * wall),
                       "batched_efficiency_vs_threads_rate": ticks * params.substeps / (rate_threads * wall),
                       "batched_1_thread_efficiency": ticks * params.substeps / (rate_later * wall1),
                       "batched_over_autonomous": auto_wall / wall, "autonomous_python_over_batched": auto_py_wall / wall})

    def med(key: str) -> float:
        return statistics.median(r[key] for r in rounds)

    step_rate, step_rate_cpu = med("mj_step_per_s"), med("mj_step_per_cpu_s")
    rate_after, rate_end = med("mj_step_after_batched_per_s"), med("mj_step_end_per_s")
    step_rate_threads = med("mj_step_threads_per_s")
    wall, wall1, auto_wall = med("batched_wall_s"), med("batched_1_thread_wall_s"), med("autonomous_wall_s")
    cpu, cpu1, auto_cpu = med("batched_cpu_s"), med("batched_1_thread_cpu_s"), med("autonomous_cpu_s")
    ref_twin = Twin(load, params)
    py_cmd = sweep(python_seconds, seed=0)
    t = time.perf_counter()
    run_reference(ref_twin, py_cmd)
    py_wall = time.perf_counter() - t
    from experiments.benchmarks.latency import lstm_latency

    latency = lstm_latency() if detector_latency else None
    substeps = params.substeps
    batched = ticks / wall
    # the batched run read against the probes on either side of it (their medians' mean)
    eff_batched = stage_efficiency(int(ticks), wall, step_rate, threads, substeps, mj_step_after=rate_after)
    limit = eff_batched["mj_step_per_s"] * threads / substeps
    return {
        "mj_step_per_s": step_rate,
        "substeps": substeps,
        "threads": threads,
        "batched_ticks_per_s": batched,
        "batched_realtime_factor": batched / TICKS_PER_S,
        "autonomous_ticks_per_s": ticks / auto_wall,
        "autonomous_realtime_factor": ticks / auto_wall / TICKS_PER_S,
        "batched_over_autonomous": auto_wall / wall,
        # the engine autonomous mode ran on (twin.autonomous.default_engine), and the Python engine beside it
        "autonomous_engine": default_engine(twin),
        "autonomous_python_over_batched": med("autonomous_python_wall_s") / wall,
        "python_ticks_per_s": (python_seconds + SETTLE_S) * TICKS_PER_S / py_wall,
        "physics_limit_ticks_per_s": limit,
        # the physics on ``threads`` threads at once, measured (twin.throughput.mj_step_rate_threads): the
        # limit the cores reach together, and the batched engine against it
        "mj_step_threads_per_s": step_rate_threads,
        "threads_scaling": step_rate_threads / (step_rate * threads),
        "batched_efficiency_vs_threads_rate": ticks * substeps / (step_rate_threads * wall),
        "batched_vs_physics_limit": limit / batched,
        # each engine against the raw-rate probes on either side of it: the batched run between the round's
        # first probe and the one right after it, the later engines between that one and the round's last
        "mj_step_probes_per_s": {"start": step_rate, "after_batched": rate_after, "end": rate_end},
        "efficiency": {"batched": eff_batched,
                       "autonomous": stage_efficiency(int(ticks), auto_wall, rate_after, threads, substeps,
                                                      mj_step_after=rate_end),
                       "batched_1_thread": stage_efficiency(int(ticks), wall1, rate_after, 1, substeps,
                                                            mj_step_after=rate_end)},
        # per CPU second of this process (all its threads) against mj_step's own CPU rate: what the
        # engines spend beyond the physics, whatever share of the cores other work left them
        "mj_step_per_cpu_s": step_rate_cpu,
        "cpu_s": {"batched": cpu, "batched_1_thread": cpu1, "autonomous": auto_cpu},
        "cpu_efficiency": {"batched": ticks * substeps / (step_rate_cpu * cpu),
                           "batched_1_thread": ticks * substeps / (step_rate_cpu * cpu1),
                           "autonomous": ticks * substeps / (step_rate_cpu * auto_cpu)},
        "autonomous_over_batched_cpu": auto_cpu / cpu,
        "rounds": rounds,
        "pair_medians": {k: med(k) for k in ("batched_efficiency", "batched_efficiency_at_start_probe",
                                             "batched_efficiency_vs_threads_rate",
                                             "batched_1_thread_efficiency", "batched_over_autonomous",
                                             "autonomous_python_over_batched", "batched_rollout_efficiency")},
        # where the batched run's wall time went: each thread's group inside MuJoCo's rollouts (the
        # slowest one's) and the rest, the Python around them (twin.replay.BatchedEngine.rollout_s)
        "batched_outside_rollout_s": med("batched_outside_rollout_s"),
        "trials": trials,
        "trial_seconds": seconds,
        "load": load,
        "rig": params.rig,
        "detector_latency": latency,
        **cli_help_seconds(),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}, "
                   f"mujoco {mujoco.__version__}",
    }
