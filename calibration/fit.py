"""Fit the twin's free parameters so its telemetry has the signatures of the real robot.

The facts' controller gains and inertias give a servo far slower than the published
signatures say when the published frame counts are read at 660 Hz (a J1 lag of KD/KP =
26.7 ms against a published lead of 4 frames = 6 ms). Each candidate explanation is an
explicit, named hypothesis with its own free parameters; all share the per-joint Coulomb
friction scales, which no source pins down:

- ``log-timing``: the log's rows are not 660 per second; the published frame counts are read
  at a fitted ``log_rate_hz`` (the facts' gains and law unchanged).
- ``log-timing+gains``: as ``log-timing``, and the rig ran other derivative gains: a fitted
  scale of KD per positioning joint (``kd_scale_j1`` .. ``_j3``).
- ``feedforward``: the rows are 660 per second and the rig's servo adds the desired velocity
  to the D term (RAVEN's own ``errVel = mvel_d - mvel``), scaled by a fitted
  ``velocity_feedforward``.

Each is fitted by differential evolution or Nelder-Mead (scipy.optimize) on the same twin sessions (same commands,
same seeds: a deterministic objective), every evaluation a batched rollout of all sessions
through ``mujoco.rollout`` followed by ``calibration.identify``. The cost is the sum of
squared signature misses in units of their tolerances.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from calibration.identify import IdentificationError, identify
from calibration.targets import PAPER_NA, PAPER_NB, PUBLISHED, Signature, signatures_of
from twin.commands import Commands, sweep
from twin.params import TwinParams
from twin.telemetry import LOG_RATE_HZ, Telemetry, resample_hold
from twin.trial import run_trials

PAPER_DECIMATION = 5  #: the paper's log -> detector decimation (660 -> 132 Hz)
OPTIMIZERS = ("differential-evolution", "nelder-mead")


@dataclass(frozen=True)
class Hypothesis:
    """A named explanation with its free parameters (name, start, lower, upper)."""

    name: str
    parameters: tuple[tuple[str, float, float, float], ...]


HYPOTHESES: dict[str, Hypothesis] = {
    "log-timing": Hypothesis("log-timing", (
        ("log_rate_hz", 150.0, 60.0, 700.0),
        ("friction_j1", 0.3, 0.0, 2.0), ("friction_j2", 0.3, 0.0, 2.0), ("friction_j3", 0.3, 0.0, 2.0),
    )),
    "log-timing+gains": Hypothesis("log-timing+gains", (
        ("log_rate_hz", 150.0, 60.0, 700.0),
        ("friction_j1", 0.5, 0.0, 2.0), ("friction_j2", 0.5, 0.0, 2.0), ("friction_j3", 0.5, 0.0, 2.0),
        ("kd_scale_j1", 1.0, 0.2, 3.0), ("kd_scale_j2", 1.0, 0.2, 3.0), ("kd_scale_j3", 1.0, 0.2, 3.0),
    )),
    "feedforward": Hypothesis("feedforward", (
        ("velocity_feedforward", 0.8, 0.0, 1.0),
        ("friction_j1", 0.3, 0.0, 2.0), ("friction_j2", 0.3, 0.0, 2.0), ("friction_j3", 0.3, 0.0, 2.0),
    )),
}


def apply(values: dict[str, float], base: TwinParams) -> tuple[TwinParams, float]:
    """Twin parameters and log rate for named parameter values."""
    friction = tuple(values.get(f"friction_j{j}", base.friction_scale[j - 1]) for j in (1, 2, 3))
    kp = tuple(k * values.get(f"kp_scale_j{j + 1}", 1.0) if j < 3 else k for j, k in enumerate(base.gains.kp))
    kd = tuple(k * values.get(f"kd_scale_j{j + 1}", 1.0) if j < 3 else k for j, k in enumerate(base.gains.kd))
    gains = dataclasses.replace(base.gains, kp=kp, kd=kd, velocity_feedforward=values.get("velocity_feedforward",
                                                                                   base.gains.velocity_feedforward))
    params = dataclasses.replace(base, friction_scale=friction, gains=gains)
    return params, float(values.get("log_rate_hz", LOG_RATE_HZ))


def twin_signatures(params: TwinParams, log_rate_hz: float, commands: list[Commands], load: str = "unloaded",
                    threads: int | None = None) -> dict[tuple[str, int], float | None]:
    """Signatures of twin sessions driven by ``commands``, logged at ``log_rate_hz``."""
    results = run_trials(commands, [None] * len(commands), load, params, "batched", threads)
    sessions = [resample_hold(r.clean, log_rate_hz) for r in results]
    return signatures_of(identify(sessions, PAPER_NA, PAPER_NB, decimate=PAPER_DECIMATION))


def cost(signatures: dict[tuple[str, int], float | None], targets: tuple[Signature, ...] = PUBLISHED) -> float:
    """Sum of squared misses in tolerance units; a missing signature costs 100."""
    total = 0.0
    for s in targets:
        v = signatures.get((s.name, s.joint))
        total += 100.0 if v is None or not np.isfinite(v) else ((v - s.target) / s.tolerance) ** 2
    return float(total)


def table(signatures: dict[tuple[str, int], float | None], targets: tuple[Signature, ...] = PUBLISHED) -> list[dict]:
    """Rows of target, twin value, difference and whether it is within tolerance."""
    rows = []
    for s in targets:
        v = signatures.get((s.name, s.joint))
        ok = v is not None and np.isfinite(v) and abs(v - s.target) <= s.tolerance
        rows.append({"signature": s.name, "joint": s.joint, "target": s.target, "twin": v,
                     "difference": None if v is None else v - s.target, "tolerance": s.tolerance, "within": bool(ok)})
    return rows


@dataclass(frozen=True)
class FitResult:
    """The outcome of fitting one hypothesis."""

    hypothesis: str
    values: dict[str, float]
    cost: float
    evaluations: int
    seconds: float
    rows: list[dict]
    params: TwinParams
    log_rate_hz: float


def fit(
    hypothesis: Hypothesis,
    commands: list[Commands],
    base: TwinParams | None = None,
    targets: tuple[Signature, ...] = PUBLISHED,
    max_evals: int = 80,
    load: str = "unloaded",
    threads: int | None = None,
    progress: Callable[[int, float], None] | None = None,
    optimizer: str = "differential-evolution",
    seed: int = 0,
) -> FitResult:
    """Fit one hypothesis; about ``max_evals`` twin evaluations (the best one seen is kept)."""
    base = base or TwinParams()
    names = [p[0] for p in hypothesis.parameters]
    x0 = np.array([p[1] for p in hypothesis.parameters])
    bounds = [(p[2], p[3]) for p in hypothesis.parameters]
    cache: dict[tuple[float, ...], tuple[float, dict]] = {}
    t0 = time.perf_counter()

    def evaluate(x: np.ndarray) -> float:
        key = tuple(np.round(x, 10))
        if key not in cache and len(cache) >= max_evals:
            return 1e12  # over budget: the optimiser may ask, the twin is not run
        if key not in cache:
            params, rate = apply(dict(zip(names, x)), base)
            try:
                sig = twin_signatures(params, rate, commands, load, threads)
            except IdentificationError:
                sig = {}
            cache[key] = (cost(sig, targets), sig)
            if progress is not None:
                progress(len(cache), cache[key][0])
        return cache[key][0]

    if optimizer == "nelder-mead":
        steps = np.array([0.3 * (hi - lo) for lo, hi in bounds])
        simplex = np.vstack([x0] + [np.clip(x0 + np.eye(len(x0))[i] * steps[i] * (1 if x0[i] + steps[i] <= bounds[i][1] else -1),
                                            *bounds[i]) for i in range(len(x0))])
        res = optimize.minimize(evaluate, x0, method="Nelder-Mead", bounds=bounds,
                                options={"maxfev": max_evals, "initial_simplex": simplex, "xatol": 1e-3, "fatol": 1e-3})
        message = f"Nelder-Mead ({res.message})"
    elif optimizer == "differential-evolution":
        # The signatures are integers (frames) or noisy: a population search copes with the steps.
        popsize = 5
        generations = max(0, max_evals // (popsize * len(x0)) - 1)
        res = optimize.differential_evolution(evaluate, bounds, x0=x0, popsize=popsize, maxiter=generations, seed=seed,
                                              polish=False, tol=0.0, init="sobol" if len(x0) > 1 else "latinhypercube")
        message = f"differential evolution, {generations} generations of {popsize * len(x0)} ({res.message})"
    else:
        raise ValueError(f"optimizer {optimizer!r}: expected one of {', '.join(OPTIMIZERS)}")
    best_key = min(cache, key=lambda k: cache[k][0])
    values = dict(zip(names, map(float, best_key)))
    params, rate = apply(values, base)
    best_cost, best_sig = cache[best_key]
    calibration = {"hypothesis": hypothesis.name, "values": values, "cost": best_cost, "log_rate_hz": rate,
                   "targets": "published", "evaluations": len(cache), "optimizer": message}
    params = dataclasses.replace(params, calibration=calibration)
    return FitResult(hypothesis.name, values, best_cost, len(cache), time.perf_counter() - t0, table(best_sig, targets),
                     params, rate)


def calibration_commands(sessions: int = 3, duration: float = 40.0, seed: int = 100) -> list[Commands]:
    """The twin sessions calibration drives: sweeps like the public calibration recordings."""
    return [sweep(duration, seed=seed + i) for i in range(sessions)]


def targets_from_data(sessions: list[Telemetry]) -> tuple[Signature, ...]:
    """Signatures of real logs as targets (their own rate, the paper's orders), same tolerances."""
    measured = signatures_of(identify(sessions, PAPER_NA, PAPER_NB, decimate=PAPER_DECIMATION))
    out = []
    for s in PUBLISHED:
        v = measured.get((s.name, s.joint))
        if v is not None and np.isfinite(v):
            out.append(dataclasses.replace(s, target=float(v)))
    return tuple(out)



