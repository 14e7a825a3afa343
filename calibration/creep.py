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


def probe_rate(seconds: float) -> float:
    """Creep rate (m/(N s)) for a probe of ``seconds``: its whole drift stays near 0.5 deg, well
    above encoder resolution and small enough not to change the tension that drives it."""
    return PROBE_RATE * PROBE_DRIFT_S / seconds


def e1_slope(params: TwinParams, load: str, out_dir: str, hours: int = 2, hour_s: float = 3600.0, seed: int = 0) -> float:
    """e1 drift rate (deg/s) over ``hours`` hours of the default session configuration."""
    chunk_s = hour_s / max(1, round(hour_s / 60.0))  # about a minute per chunk, dividing the hour
    config = SessionConfig(load=load, hours=hours, hour_s=hour_s, chunk_s=chunk_s, log_rate_hz=6.6, seed=seed)
    points = run_session(config, out_dir, params)["points"]
    t = np.arange(len(points)) * config.hour_s
    return float(np.degrees(np.polyfit(t, [p["e1"] for p in points], 1)[0]))


def with_rate(params: TwinParams, rate: float) -> TwinParams:
    """``params`` with the shoulder-cable creep rate set (m/(N s)), the other cables not creeping."""
    return dataclasses.replace(params, creep=dataclasses.replace(params.creep, rate=(rate, 0, 0, 0, 0, 0, 0)))


def fit_creep_rate(out_dir: str, base: TwinParams | None = None, load: str = "500g",
                   target_deg_per_s: float = PUBLISHED_DRIFT_DEG_PER_S, hour_s: float = 3600.0) -> dict:
    """Shoulder-cable creep rate that gives ``target_deg_per_s`` at ``load``, with the check."""
    base = base or TwinParams.default()
    probe = probe_rate(2 * hour_s)
    slope = e1_slope(with_rate(base, probe), load, f"{out_dir}/probe", hour_s=hour_s)
    if not slope > 0:
        raise ValueError(f"the probe session did not drift (e1 slope {slope:.3g} deg/s): no creep rate can be fitted")
    rate = probe * target_deg_per_s / slope
    short = min(hour_s, 60.0)
    once = e1_slope(with_rate(base, probe_rate(4 * short)), load, f"{out_dir}/lin1", hours=4, hour_s=short)
    twice = e1_slope(with_rate(base, 2 * probe_rate(4 * short)), load, f"{out_dir}/lin2", hours=4, hour_s=short)
    return {"load": load, "probe_rate": probe, "probe_slope_deg_per_s": slope, "rate": rate,
            "target_deg_per_s": target_deg_per_s, "linearity": twice / (2 * once), "params": with_rate(base, rate)}
