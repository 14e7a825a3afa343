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
- ``delay+gains``: as ``log-timing``, and the log's jpos_d is not the servo's set point: the
  servo acts on it a fitted ``setpoint_delay_ms`` later (whole ms); and the rig ran other gains
  (``kp_scale_jN``, ``kd_scale_jN`` per positioning joint). Joint 1's torque-to-motion R^2
  moves with its friction only (not with its gains), and at the friction that gives the
  published 0.56 the facts' gains are too slow for its rise: joint 1 needs its own gains too.

The ``staged`` optimiser uses the near-independence of the joints' signatures: first a
differential evolution of the shared parameters and joint 1's own against joint 1's
signatures only, then, with those frozen, one Latin-hypercube sample of all the other joints'
parameters at once, each joint taking the sample that best meets its own signatures.

Each is fitted by differential evolution or Nelder-Mead (scipy.optimize) on the same twin sessions (same commands,
same seeds: a deterministic objective), every evaluation a batched rollout of all sessions
through ``mujoco.rollout`` followed by ``calibration.identify``. The cost is the sum of
squared signature misses in units of their tolerances.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import optimize, stats

from calibration.identify import IdentificationError, identification
from calibration.targets import ABSOLUTE, PAPER_NA, PAPER_NB, PAPER_RATE_HZ, PUBLISHED, Signature
from twin.commands import TREMOR_DEG, Commands, sweep
from twin.params import DEFAULT_LOG_RATE_HZ, TwinParams
from twin.telemetry import Telemetry, resample_hold
from twin.timebase import DECIMATION
from twin.trial import run_trials

OPTIMIZERS = ("differential-evolution", "nelder-mead", "staged")


@dataclass(frozen=True)
class Hypothesis:
    """A named explanation with its free parameters (name, start, lower, upper) and the
    optimiser that suits them."""

    name: str
    parameters: tuple[tuple[str, float, float, float], ...]
    optimizer: str = "differential-evolution"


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
    "delay+gains": Hypothesis("delay+gains", (
        ("log_rate_hz", 80.0, 60.0, 250.0), ("setpoint_delay_ms", 25.0, 0.0, 60.0),
        ("friction_j1", 1.5, 0.0, 3.0), ("kp_scale_j1", 1.5, 0.5, 6.0), ("kd_scale_j1", 1.0, 0.2, 3.0),
        ("friction_j2", 1.0, 0.0, 2.5), ("kp_scale_j2", 2.0, 0.5, 6.0), ("kd_scale_j2", 1.0, 0.2, 3.0),
        ("friction_j3", 1.0, 0.0, 2.5), ("kp_scale_j3", 2.0, 0.5, 6.0), ("kd_scale_j3", 1.0, 0.2, 3.0),
    ), optimizer="staged"),
    "feedforward": Hypothesis("feedforward", (
        ("velocity_feedforward", 0.8, 0.0, 1.0),
        ("friction_j1", 0.3, 0.0, 2.0), ("friction_j2", 0.3, 0.0, 2.0), ("friction_j3", 0.3, 0.0, 2.0),
    )),
}


def apply(values: dict[str, float], base: TwinParams) -> tuple[TwinParams, float]:
    """Twin parameters and log rate (rows/s, also recorded as ``log_rate_hz`` of the parameters)
    for named parameter values; a rate not among them is the base's."""
    friction = tuple(values.get(f"friction_j{j}", base.friction_scale[j - 1]) for j in (1, 2, 3))
    kp = tuple(k * values.get(f"kp_scale_j{j + 1}", 1.0) if j < 3 else k for j, k in enumerate(base.gains.kp))
    kd = tuple(k * values.get(f"kd_scale_j{j + 1}", 1.0) if j < 3 else k for j, k in enumerate(base.gains.kd))
    delay = round(values["setpoint_delay_ms"]) * 1e-3 if "setpoint_delay_ms" in values else base.gains.setpoint_delay
    gains = dataclasses.replace(base.gains, kp=kp, kd=kd, setpoint_delay=delay,
                                velocity_feedforward=values.get("velocity_feedforward", base.gains.velocity_feedforward))
    rate = float(values.get("log_rate_hz", base.log_rate_hz))
    params = dataclasses.replace(base, friction_scale=friction, gains=gains, log_rate_hz=rate)
    return params, rate


def twin_signatures(params: TwinParams, log_rate_hz: float, commands: list[Commands], load: str = "unloaded",
                    threads: int | None = None) -> dict[tuple[str, int], float | None]:
    """Signatures of twin sessions driven by ``commands``, logged at ``log_rate_hz``."""
    results = run_trials(commands, [None] * len(commands), load, params, "batched", threads)
    sessions = [resample_hold(r.clean, log_rate_hz) for r in results]
    return identification(sessions, PAPER_NA, PAPER_NB, decimate=DECIMATION).signatures()


def cost(signatures: dict[tuple[str, int], float | None], targets: tuple[Signature, ...] = PUBLISHED) -> float:
    """Sum of squared misses in tolerance units; a missing signature costs 100."""
    total = 0.0
    for s in targets:
        v = signatures.get((s.name, s.joint))
        total += 100.0 if v is None or not np.isfinite(v) else ((v - s.target) / s.tolerance) ** 2
    return float(total)


def _within(value: float | None, s: Signature) -> bool:
    """Whether a signature value is present, finite and within its tolerance of the target."""
    return value is not None and bool(np.isfinite(value)) and abs(value - s.target) <= s.tolerance


def table(signatures: dict[tuple[str, int], float | None], targets: tuple[Signature, ...] = PUBLISHED) -> list[dict]:
    """Rows of target, twin value, difference and whether it is within tolerance."""
    rows = []
    for s in targets:
        v = signatures.get((s.name, s.joint))
        ok = _within(v, s)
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


def _joint_of(name: str) -> int | None:
    """The joint a parameter belongs to (``..._j2`` -> 2), None for a shared one."""
    return int(name[-1]) if name[-3:-1] == "_j" and name[-1].isdigit() else None


class _Objective:
    """Cost of named parameter values: one twin evaluation each, cached, within a budget."""

    def __init__(self, names: list[str], base: TwinParams, commands: list[Commands], targets: tuple[Signature, ...],
                 max_evals: int, load: str, threads: int | None, progress: Callable[[int, float], None] | None,
                 fixed: dict[str, float] | None = None) -> None:
        self.names, self.base, self.commands, self.targets = names, base, commands, targets
        self.fixed = dict(fixed or {})
        self.max_evals, self.load, self.threads, self.progress = max_evals, load, threads, progress
        self.cache: dict[tuple[float, ...], tuple[float, dict]] = {}

    def signatures(self, x: np.ndarray, limit: int | None = None) -> dict | None:
        """Signatures at ``x`` (a vector over ``names``), None when over budget (``max_evals``,
        or ``limit`` evaluations in all when that is smaller)."""
        key = tuple(np.round(np.asarray(x, float), 10))
        if key not in self.cache:
            if len(self.cache) >= min(self.max_evals, limit or self.max_evals):
                return None
            params, rate = apply({**self.fixed, **dict(zip(self.names, key))}, self.base)
            try:
                sig = twin_signatures(params, rate, self.commands, self.load, self.threads)
            except IdentificationError:
                sig = {}
            self.cache[key] = (cost(sig, self.targets), sig)
            if self.progress is not None:
                self.progress(len(self.cache), self.cache[key][0])
        return self.cache[key][1]

    def __call__(self, x: np.ndarray, targets: tuple[Signature, ...] | None = None, limit: int | None = None) -> float:
        sig = self.signatures(x, limit)
        return 1e12 if sig is None else cost(sig, self.targets if targets is None else targets)


def _population(popsize: int, n: int) -> int:
    """Differential evolution's population: scipy rounds a Sobol initialisation of
    ``popsize * n`` members up to a power of two."""
    return 2 ** math.ceil(math.log2(popsize * n)) if n > 1 else popsize * n


def _staged(objective: _Objective, x0: np.ndarray, bounds: list[tuple[float, float]], seed: int) -> tuple[np.ndarray, str]:
    """Stage 1: differential evolution of the shared and joint-1 parameters on joint 1's
    signatures, its generations sized from the budget's share by dimension (its Sobol
    population is rounded up to a power of two, so it may take more: 128 of the shipped fit's
    240 against a share of 109). Stage 2: a Latin-hypercube sample of the other joints'
    parameters (the rest of the budget), each joint keeping its own best sample."""
    joints = [_joint_of(n) for n in objective.names]
    first = [i for i, j in enumerate(joints) if j in (None, 1)]
    later = sorted({j for j in joints if j not in (None, 1)})
    budget = objective.max_evals
    n_rest = sum(j in later for j in joints)
    if not first:  # a refinement of other joints only (``refinement``): no stage 1
        return _stage2(objective, np.array(x0, float), bounds, seed, joints, later,
                       "staged: no shared or joint-1 parameter free")
    # stage 1 may overrun its share (see above) but always leaves stage 2 two samples per
    # parameter plus the start and the combination
    cap = budget - (2 * n_rest + 2 if later else 0)
    if cap < 1:
        raise ValueError(f"staged fit: a budget of {budget} evaluations is too small for two stages "
                         f"(at least {2 * n_rest + 3})")
    stage1 = max(1, budget * len(first) // (len(first) + n_rest)) if later else budget  # split by dimension
    j1 = tuple(t for t in objective.targets if t.joint == 1)
    x = np.array(x0, float)

    def at_first(z: np.ndarray) -> np.ndarray:
        out = x.copy()
        out[first] = z
        return out

    popsize = 5
    generations = max(0, stage1 // (popsize * len(first)) - 1)
    optimize.differential_evolution(lambda z: objective(at_first(z), j1, cap), [bounds[i] for i in first], x0=x[first],
                                    popsize=popsize, maxiter=generations, seed=seed, polish=False, tol=0.0,
                                    init="sobol" if len(first) > 1 else "latinhypercube")
    stage1_keys = list(objective.cache)
    best1 = min(stage1_keys, key=lambda k: cost(objective.cache[k][1], j1))
    x[first] = np.asarray(best1)[first]
    message = f"staged: differential evolution of {len(first)} parameters on joint 1 ({len(stage1_keys)} evaluations)"
    if not later:
        return x, message
    return _stage2(objective, x, bounds, seed, joints, later, message)


def _stage2(objective: _Objective, x: np.ndarray, bounds: list[tuple[float, float]], seed: int,
            joints: list[int | None], later: list[int], message: str) -> tuple[np.ndarray, str]:
    """The staged fit's second stage: a Latin-hypercube sample of joints ``later``'s
    parameters around the frozen rest of ``x``, each joint keeping its own best sample."""
    budget = objective.max_evals
    rest = [i for i, j in enumerate(joints) if j in later]
    n_sample = max(0, budget - len(objective.cache) - 2)  # the start and the combination take one each
    unit = stats.qmc.LatinHypercube(len(rest), seed=seed).random(n_sample)
    lo, hi = np.array([bounds[i][0] for i in rest]), np.array([bounds[i][1] for i in rest])
    samples = np.vstack([x[rest], lo + unit * (hi - lo)])
    tried = []
    for row in samples:
        cand = x.copy()
        cand[rest] = row
        if objective.signatures(cand) is None:
            break
        tried.append(cand)
    if len(tried) < 2:
        raise ValueError(f"staged fit: a budget of {budget} evaluations leaves stage 2 no sample (stage 1 "
                         f"took {len(objective.cache) - len(tried)}); raise --max-evals")
    for j in later:
        own = tuple(t for t in objective.targets if t.joint == j)
        idx = [i for i in rest if joints[i] == j]
        best = min(tried, key=lambda c: objective(c, own))
        x[idx] = best[idx]
    objective.signatures(x)  # the combination (cached when it is a sample; a slot is kept for it)
    return x, message + f", then a Latin-hypercube sample of {len(rest)} parameters of joints {later} ({len(tried)} evaluations)"


def fit(
    hypothesis: Hypothesis,
    commands: list[Commands],
    base: TwinParams | None = None,
    targets: tuple[Signature, ...] = PUBLISHED,
    max_evals: int = 80,
    load: str = "unloaded",
    threads: int | None = None,
    progress: Callable[[int, float], None] | None = None,
    optimizer: str | None = None,
    seed: int = 0,
    fixed: dict[str, float] | None = None,
) -> FitResult:
    """Fit one hypothesis; about ``max_evals`` twin evaluations (the best one seen is kept,
    except under ``staged``, which keeps its per-joint combination). ``fixed``: named values
    held constant (e.g. the measured ``log_rate_hz`` of real logs)."""
    base = base or TwinParams()
    optimizer = optimizer or hypothesis.optimizer
    names = [p[0] for p in hypothesis.parameters]
    x0 = np.array([p[1] for p in hypothesis.parameters])
    bounds = [(p[2], p[3]) for p in hypothesis.parameters]
    objective = _Objective(names, base, commands, targets, max_evals, load, threads, progress, fixed)
    t0 = time.perf_counter()
    best_x = None
    if optimizer == "nelder-mead":
        steps = np.array([0.3 * (hi - lo) for lo, hi in bounds])
        simplex = np.vstack([x0] + [np.clip(x0 + np.eye(len(x0))[i] * steps[i] * (1 if x0[i] + steps[i] <= bounds[i][1] else -1),
                                            *bounds[i]) for i in range(len(x0))])
        res = optimize.minimize(objective, x0, method="Nelder-Mead", bounds=bounds,
                                options={"maxfev": max_evals, "initial_simplex": simplex, "xatol": 1e-3, "fatol": 1e-3})
        message = f"Nelder-Mead ({res.message})"
    elif optimizer == "differential-evolution":
        # The signatures are integers (frames) or noisy: a population search copes with the steps.
        popsize = 5
        generations = max(0, max_evals // (popsize * len(x0)) - 1)
        res = optimize.differential_evolution(objective, bounds, x0=x0, popsize=popsize, maxiter=generations, seed=seed,
                                              polish=False, tol=0.0, init="sobol" if len(x0) > 1 else "latinhypercube")
        message = (f"differential evolution, {generations} generations of {_population(popsize, len(x0))} "
                   f"({res.message}; {len(objective.cache)} evaluations)")
    elif optimizer == "staged":
        best_x, message = _staged(objective, x0, bounds, seed)
    else:
        raise ValueError(f"optimizer {optimizer!r}: expected one of {', '.join(OPTIMIZERS)}")
    cache = objective.cache
    best_key = tuple(np.round(best_x, 10)) if best_x is not None else min(cache, key=lambda k: cache[k][0])
    values = dict(zip(names, map(float, best_key)))
    params, rate = apply({**(fixed or {}), **values}, base)
    best_cost, best_sig = cache[best_key]
    calibration = {"hypothesis": hypothesis.name, "values": {**(fixed or {}), **values}, "cost": best_cost,
                   "log_rate_hz": rate, "targets": "published", "evaluations": len(cache), "optimizer": message}
    if fixed:
        calibration["fixed"] = sorted(fixed)
    params = dataclasses.replace(params, calibration=calibration)
    return FitResult(hypothesis.name, values, best_cost, len(cache), time.perf_counter() - t0, table(best_sig, targets),
                     params, rate)


def refinement(hypothesis: Hypothesis, params: TwinParams, free: list[str]) -> tuple[Hypothesis, dict[str, float]]:
    """Refit only ``free`` parameters of a fitted file: the hypothesis restricted to them,
    each started at ``params``'s recorded value, and every other recorded value held fixed.
    ``params`` must carry a calibration record of ``hypothesis``."""
    record = params.calibration or {}
    if record.get("hypothesis") != hypothesis.name:
        raise ValueError(f"refine: the parameters were fitted under {record.get('hypothesis')!r}, "
                         f"not {hypothesis.name!r}")
    values = dict(record.get("values", {}))
    known = [p[0] for p in hypothesis.parameters]
    missing = [n for n in known if n not in values]
    if missing:
        raise ValueError(f"refine: the parameters' calibration record lacks {', '.join(missing)}")
    unknown = [n for n in free if n not in known]
    if unknown or not free:
        raise ValueError(f"refine: free parameters {unknown or free!r} are not parameters of {hypothesis.name!r} "
                         f"(expected some of {', '.join(known)})")
    restricted = tuple((n, float(values[n]), lo, hi) for n, _, lo, hi in hypothesis.parameters if n in free)
    for n, v, lo, hi in restricted:
        if not lo <= v <= hi:
            raise ValueError(f"refine: {n} = {v} lies outside its bounds [{lo}, {hi}]")
    fixed = {n: float(values[n]) for n in known if n not in free}
    return dataclasses.replace(hypothesis, parameters=restricted), fixed


def held_out(params: TwinParams, log_rate_hz: float, command_sets: list[list[Commands]],
             targets: tuple[Signature, ...] = PUBLISHED, load: str = "unloaded", threads: int | None = None) -> list[dict]:
    """The twin's signatures (``params`` logged at ``log_rate_hz``) on command sets a fit never
    saw (other seeds), per
    signature: each set's value, their mean and SD, the mean's difference from the target and
    whether the mean is within tolerance, and the fraction of sets within tolerance. The
    spread is the signature's own estimation noise at this amount of data."""
    per_set = []
    for c in command_sets:
        try:
            per_set.append(twin_signatures(params, log_rate_hz, c, load, threads))
        except IdentificationError:
            per_set.append({})  # this set's signatures are missing, not the whole check
    rows = []
    for s in targets:
        raw = [sig.get((s.name, s.joint)) for sig in per_set]
        v = np.array([np.nan if x is None else x for x in raw], float)
        ok = np.isfinite(v)
        mean = float(v[ok].mean()) if ok.any() else None
        sd = float(v[ok].std(ddof=1)) if ok.sum() > 1 else None
        rows.append({"signature": s.name, "joint": s.joint, "target": s.target,
                     "values": [None if x is None else float(x) for x in raw],
                     "mean": mean, "sd": sd, "difference": None if mean is None else mean - s.target,
                     "tolerance": s.tolerance, "within": _within(mean, s),
                     "fraction_within": float(np.mean([_within(x, s) for x in v]))})
    return rows


def held_out_commands(sets: int, sessions: int, duration: float,
                      tremor_deg: float = TREMOR_DEG) -> list[list[Commands]]:
    """``sets`` command sets like the fit's, from seeds the fit never uses."""
    if sessions > 100:
        raise ValueError(f"held-out command sets are 100 seeds apart: at most 100 sessions per set, got {sessions}")
    return [calibration_commands(sessions, duration, seed, tremor_deg) for seed in held_out_seeds(sets)]


def held_out_seeds(sets: int) -> list[int]:
    """First command seed of each held-out set (a set's sessions take the seeds after it)."""
    return [HELD_OUT_SEED + 100 * k for k in range(sets)]


#: Command seeds of the sessions a fit is checked on (never fitted).
HELD_OUT_SEED = 1100


def calibration_commands(sessions: int = 12, duration: float = 60.0, seed: int = 100,
                         tremor_deg: float = TREMOR_DEG) -> list[Commands]:
    """The twin sessions calibration drives: sweeps like the public calibration recordings,
    with the operator's 8-12 Hz tremor of ``tremor_deg`` RMS. The lead signature leans on that
    tremor: on smooth sweeps the velocity cross-correlation locks onto the friction-delayed
    onsets of moves instead (README, Calibration)."""
    return [sweep(duration, seed=seed + i, tremor_deg=tremor_deg) for i in range(sessions)]


#: Row rates (rows/s) of the misfit profile: 50 to 700 log-spaced, with the recorder's rate
#: (DEFAULT_LOG_RATE_HZ, facts s.7) and the paper's assumed rate (PAPER_RATE_HZ) on the grid.
PROFILE_RATES: tuple[float, ...] = tuple(sorted({*(float(r) for r in np.geomspace(50.0, 700.0, 23).round(1)),
                                                 DEFAULT_LOG_RATE_HZ, PAPER_RATE_HZ}))
#: Every signature a row-rate fit reads: the frame-count signatures and the two absolute SDs.
RATE_TARGETS: tuple[Signature, ...] = PUBLISHED + ABSOLUTE


def clean_telemetry(params: TwinParams, commands: list[Commands], load: str = "unloaded",
                    threads: int | None = None) -> list[Telemetry]:
    """The 1 kHz clean telemetry of twin sessions driven by ``commands`` (batched engine)."""
    return [r.clean for r in run_trials(commands, [None] * len(commands), load, params, "batched", threads)]


def rate_profile(telemetry: list[Telemetry], rates: tuple[float, ...] = PROFILE_RATES,
                 targets: tuple[Signature, ...] = RATE_TARGETS) -> list[dict]:
    """The signatures' misfit as a function of the log's row rate, the physics held.

    ``telemetry``: 1 kHz sessions (``clean_telemetry``), simulated once: the row rate is how the
    telemetry is logged, not the physics. Each is logged at every rate in ``rates``; each row has
    the rate, the cost (sum of squared misses in tolerance units), how many signatures are within
    tolerance, and the table.
    """
    rows = []
    for rate in rates:
        try:
            sig = identification([resample_hold(t, rate) for t in telemetry], PAPER_NA, PAPER_NB,
                                 decimate=DECIMATION).signatures()
        except IdentificationError as exc:
            rows.append({"rate_hz": float(rate), "cost": None, "within": 0, "of": len(targets), "error": str(exc)})
            continue
        t = table(sig, targets)
        rows.append({"rate_hz": float(rate), "cost": cost(sig, targets), "within": sum(r["within"] for r in t),
                     "of": len(targets), "table": t})
    return rows


def best_rate(profile: list[dict], refine: Callable[[tuple[float, ...]], list[dict]] | None = None,
              step_hz: float = 1.0) -> tuple[float, list[dict]]:
    """The row rate of least cost on ``profile``; with ``refine`` (a function giving profile rows
    for given rates), the neighbourhood between the best grid rate's neighbours is profiled again
    every ``step_hz`` rows/s and the least-cost rate of both is returned with the fine rows.

    The cost is a step function of the rate (frame counts are integers), so a fine grid search
    is used rather than a derivative-based optimiser."""
    ok = [r for r in profile if r["cost"] is not None]
    if not ok:
        raise ValueError("rate profile: no rate gave signatures")
    i = min(range(len(ok)), key=lambda k: ok[k]["cost"])
    if refine is None:
        return ok[i]["rate_hz"], []
    lo = ok[max(i - 1, 0)]["rate_hz"]
    hi = ok[min(i + 1, len(ok) - 1)]["rate_hz"]
    fine = refine(tuple(float(x) for x in np.arange(np.ceil(lo), np.floor(hi) + 1e-9, step_hz)))
    both = ok + [r for r in fine if r["cost"] is not None]
    return min(both, key=lambda r: r["cost"])["rate_hz"], fine


def targets_from_data(sessions: list[Telemetry]) -> tuple[Signature, ...]:
    """Signatures of real logs as targets (their own rate, the paper's orders), same tolerances."""
    measured = identification(sessions, PAPER_NA, PAPER_NB, decimate=DECIMATION).signatures()
    out = []
    for s in PUBLISHED:
        v = measured.get((s.name, s.joint))
        if v is not None and np.isfinite(v):
            out.append(dataclasses.replace(s, target=float(v)))
    return tuple(out)



