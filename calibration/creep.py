"""Fit the cable-creep rate to the published session-scale drift of reported vs encoder J1.

Creep is linear in its rate while the drift is small (the drift barely changes the tension
that drives it), so one accelerated probe measures the e1 slope per unit rate and the rate
follows by scaling. The probe is the first two hours of the default session (``raven2-twin
session``: sweeps, seed 0) at the probe rate, so the fitted rate reproduces the target on the
sessions users run: the tension that drives creep depends on the poses the commands visit
(a 120 s probe of other sweeps set a rate that six simulated hours then drifted 35 % short of).
The probe's rate keeps its whole drift near 0.5 deg: faster, the drift itself moves the arm and
the tension (at 100x the rate two hours drift J1 by ~20 deg, and the scaling fails). A short
probe at twice its rate checks the linearity the scaling relies on.

The creep law is Norton's power law (``twin.params.CreepParams``): its exponent sets how much
faster high tensions creep. A linear law on the twin's shoulder-cable tensions makes the 500 g
drift 2.1 times the idle control's against the published 3.9 to 6.4, so the exponent is fitted
to that ratio first (a secant search in log ratio on pairs of 500 g / idle probes), and the rate
at it. Both are fitted on the same probe sessions, so the rate's 500 g probe is the search's.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from twin.params import TwinParams
from twin.session import SessionConfig, run_session

#: Published: six hours at 500 g drift reported J1 0.800 deg from the external encoder.
PUBLISHED_DRIFT_DEG_PER_S = 0.800 / (6 * 3600)
PROBE_RATE = 3e-7  #: m/(N s): drifts J1 ~0.004 deg/s, about 100x the published rate (short probes)
PROBE_DRIFT_S = 120.0  #: a probe's rate is PROBE_RATE * PROBE_DRIFT_S / its length: ~0.5 deg drift in all
#: rows/s of a probe's hourly logs: the slope needs only the hourly mean of e1, so probes log
#: sparsely (a probe's logs are scratch files, not the twin's telemetry).
PROBE_LOG_RATE_HZ = 6.0


def probe_rate(seconds: float) -> float:
    """Creep rate (m/(N s)) for a probe of ``seconds``: its whole drift stays near 0.5 deg, well
    above encoder resolution and small enough not to change the tension that drives it."""
    return PROBE_RATE * PROBE_DRIFT_S / seconds


def e1_slope(params: TwinParams, load: str, out_dir: str, hours: int = 2, hour_s: float = 3600.0, seed: int = 0) -> float:
    """e1 drift rate (deg/s) over ``hours`` hours of the default session configuration."""
    chunk_s = hour_s / max(1, round(hour_s / 60.0))  # about a minute per chunk, dividing the hour
    config = SessionConfig(load=load, hours=hours, hour_s=hour_s, chunk_s=chunk_s, log_rate_hz=PROBE_LOG_RATE_HZ,
                           seed=seed)
    points = run_session(config, out_dir, params)["points"]
    t = np.arange(len(points)) * config.hour_s
    return float(np.degrees(np.polyfit(t, [p["e1"] for p in points], 1)[0]))


def with_rate(params: TwinParams, rate: float) -> TwinParams:
    """``params`` with the shoulder-cable creep rate set (m/(N s)), the other cables not creeping."""
    return dataclasses.replace(params, creep=dataclasses.replace(params.creep, rate=(rate, 0, 0, 0, 0, 0, 0)))


#: Published: the 500 g drift is 3.9 to 6.4 times the idle control's (their geometric middle is
#: the exponent search's target).
PUBLISHED_LOAD_RATIO = (3.9, 6.4)


def with_exponent(params: TwinParams, exponent: float) -> TwinParams:
    """``params`` with the creep law's Norton exponent set."""
    return dataclasses.replace(params, creep=dataclasses.replace(params.creep, exponent=float(exponent)))


def _probe_slopes(base: TwinParams, exponent: float, loads: tuple[str, ...], out_dir: str, hour_s: float) -> dict:
    """e1 drift rates (deg/s) of the probe sessions at ``exponent``, per load."""
    params = with_rate(with_exponent(base, exponent), probe_rate(2 * hour_s))
    return {load: e1_slope(params, load, f"{out_dir}/n{exponent:.4f}_{load}", hour_s=hour_s) for load in loads}


def fit_creep_exponent(out_dir: str, base: TwinParams, hour_s: float = 3600.0,
                       ratio: tuple[float, float] = PUBLISHED_LOAD_RATIO, bracket: tuple[float, float] = (1.0, 3.0),
                       max_pairs: int = 6) -> dict:
    """Norton exponent at which the probe sessions' 500 g / idle drift ratio reaches the middle
    of ``ratio``: the bracket's ends, then secant steps in log ratio, each a pair of probes
    (at most ``max_pairs``), stopping within 5 % of the middle. Returns the exponent, the
    search and the chosen exponent's probe slopes (deg/s per load)."""
    target = float(np.sqrt(ratio[0] * ratio[1]))
    search: list[dict] = []

    def pair(n: float) -> float:
        slopes = _probe_slopes(base, n, ("500g", "idle"), out_dir, hour_s)
        if not (slopes["500g"] > 0 and slopes["idle"] > 0):
            raise ValueError(f"creep exponent {n:.3f}: probes did not drift forward ({slopes}); no ratio to fit")
        search.append({"exponent": n, "ratio": slopes["500g"] / slopes["idle"], "slopes": slopes})
        return float(np.log(search[-1]["ratio"] / target))

    lo, hi = bracket
    f_lo = pair(lo)
    if f_lo >= 0:  # the linear law already reaches the ratio
        best = search[0]
    else:
        f_hi = pair(hi)
        if f_hi <= 0:
            raise ValueError(f"creep exponent: even {hi} gives a 500 g / idle ratio of {search[-1]['ratio']:.2f}, "
                             f"below {target:.2f}")
        while len(search) < max_pairs:
            n = hi - f_hi * (hi - lo) / (f_hi - f_lo)
            f = pair(n)
            if abs(f) < np.log(1.05):
                break
            lo, f_lo, hi, f_hi = (n, f, hi, f_hi) if f < 0 else (lo, f_lo, n, f)
        best = min(search, key=lambda e: abs(np.log(e["ratio"] / target)))
    return {"exponent": best["exponent"], "ratio": best["ratio"], "target_ratio": target, "search": search,
            "probe_slopes": best["slopes"]}


def fit_creep_rate(out_dir: str, base: TwinParams | None = None, load: str = "500g",
                   target_deg_per_s: float = PUBLISHED_DRIFT_DEG_PER_S, hour_s: float = 3600.0,
                   slope: float | None = None) -> dict:
    """Shoulder-cable creep rate that gives ``target_deg_per_s`` at ``load`` (at ``base``'s
    exponent), with the check. ``slope``: the probe's e1 drift rate (deg/s) when already run."""
    base = base or TwinParams.default()
    probe = probe_rate(2 * hour_s)
    if slope is None:
        slope = e1_slope(with_rate(base, probe), load, f"{out_dir}/probe", hour_s=hour_s)
    if not slope > 0:
        raise ValueError(f"the probe session did not drift (e1 slope {slope:.3g} deg/s): no creep rate can be fitted")
    rate = probe * target_deg_per_s / slope
    short = min(hour_s, 60.0)
    once = e1_slope(with_rate(base, probe_rate(4 * short)), load, f"{out_dir}/lin1", hours=4, hour_s=short)
    twice = e1_slope(with_rate(base, 2 * probe_rate(4 * short)), load, f"{out_dir}/lin2", hours=4, hour_s=short)
    return {"load": load, "probe_rate": probe, "probe_slope_deg_per_s": slope, "rate": rate,
            "target_deg_per_s": target_deg_per_s, "linearity": twice / (2 * once), "params": with_rate(base, rate)}
