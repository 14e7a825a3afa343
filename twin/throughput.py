"""The twin's raw physics rate, measured: ``raven2-twin bench`` reports it, and the campaign,
sequential, realcheck and plant-fit runs keep it in their timings (so each run's times can be read
against the machine). In twin/: it measures the model alone, and every layer may import it."""

from __future__ import annotations

import time

import numpy as np

#: Simulated seconds of a campaign's or sequential run's raw-rate probe, taken at its start and right
#: after each simulated stage (about 0.2-0.4 s of wall each): long enough that one scheduling
#: hiccup does not set a stage's denominator
PROBE_S = 30.0


def mj_step_rate(load: str = "500g", seconds: float = 20.0) -> float:
    """Raw single-thread ``mj_step`` rate of the model (steps/s), stepped in C by rollout."""
    return mj_step_rates(load, seconds)[0]


def mj_step_rates(load: str = "500g", seconds: float = 20.0) -> tuple[float, float]:
    """``mj_step_rate`` per wall second and per CPU second of this process, from the same
    rollout (steps/s). On a machine shared with other work the CPU rate is the steadier one: a
    run's CPU seconds against it say what this process spent, whatever the others took."""
    import mujoco
    from mujoco import rollout

    from twin.model import Twin
    from twin.timebase import TICKS_PER_S

    twin = Twin(load)
    twin.set_pose()
    state0 = twin.get_state()[None]
    nstep = int(seconds / twin.model.opt.timestep)
    control = np.zeros((1, nstep, twin.model.nu))
    data = [mujoco.MjData(twin.model)]
    rollout.rollout(twin.model, data, state0, control[:, :TICKS_PER_S])  # warm-up: one second
    t, c = time.perf_counter(), time.process_time()
    rollout.rollout(twin.model, data, state0, control)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    return nstep / wall, nstep / cpu


def mj_step_rate_threads(load: str = "500g", seconds: float = 10.0, threads: int = 2) -> float:
    """Raw ``mj_step`` rate of ``threads`` rollouts stepped at once (total steps/s over all of
    them, one MjData and one thread each): what the physics alone reaches on that many threads of
    this machine, which is less than ``threads x mj_step_rate`` where the cores share caches,
    memory bandwidth or a turbo budget (the batched engine's own denominator, beside the nominal
    one)."""
    import mujoco
    from mujoco import rollout

    from twin.model import Twin
    from twin.timebase import TICKS_PER_S

    twin = Twin(load)
    twin.set_pose()
    state0 = np.repeat(twin.get_state()[None], threads, axis=0)
    nstep = int(seconds / twin.model.opt.timestep)
    control = np.zeros((threads, nstep, twin.model.nu))
    data = [mujoco.MjData(twin.model) for _ in range(threads)]
    rollout.rollout(twin.model, data, state0, control[:, :TICKS_PER_S])  # warm-up: one second
    t = time.perf_counter()
    rollout.rollout(twin.model, data, state0, control)
    return threads * nstep / (time.perf_counter() - t)


def cores_available() -> int:
    """CPUs this process may run on (its affinity where the platform tells it, else the count)."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on every platform
        return os.cpu_count() or 1


def stage_efficiency(ticks: int, wall_s: float, mj_step_per_s: float | None, parallel: int, substeps: int,
                     mj_step_after: float | None = None) -> dict:
    """A stage's physics cost against the physics limit, both from the same run.

    ``ticks``: 1 kHz control ticks the stage stepped (each ``substeps`` mj_steps); ``wall_s``: its
    wall time (s); ``mj_step_per_s``: the raw single-thread rate measured in the same run
    (``mj_step_rate``) before the stage; ``mj_step_after``: the same probe right after it (None: not
    probed). A shared machine's speed drifts over a long run (this one's 83k-163k steps/s within
    minutes), so with both probes the stage is read against their mean (``mj_step_per_s``), and
    ``efficiency_range`` gives its efficiency at each probe's rate (the faster probe first: the
    lower efficiency); the machine may still have varied between them. ``parallel``: the cores the
    stage could use (threads x workers, at most the machine's). ``limit_s`` = ticks x substeps /
    (mj_step_per_s x parallel) is the time MuJoCo alone needs on those cores; ``efficiency`` =
    limit_s / wall_s (1: nothing but physics, at full use of the cores). None where the rate was
    not measured or nothing was stepped.
    """
    probes = [r for r in (mj_step_per_s, mj_step_after) if r]
    rate = None if not mj_step_per_s else float(np.mean(probes))

    def eff(r: float | None) -> float | None:
        return None if not r or ticks <= 0 or wall_s <= 0 else ticks * substeps / (r * parallel) / wall_s

    limit = None if rate is None or ticks <= 0 else ticks * substeps / (rate * parallel)
    out = {"ticks": int(ticks), "wall_s": float(wall_s), "parallel": int(parallel), "substeps": int(substeps),
           "mj_step_per_s": rate, "limit_s": limit,
           "efficiency": eff(rate),
           "mj_step_equivalents": None if rate is None else float(wall_s * rate)}
    if mj_step_per_s and mj_step_after:
        out["mj_step_probes"] = [float(mj_step_per_s), float(mj_step_after)]
        out["efficiency_range"] = [eff(max(probes)), eff(min(probes))]
    return out
