"""Fit the cable-creep rate to the published session-scale drift of reported vs encoder J1.

Creep is linear in its rate while the drift is small (the drift barely changes the tension
that drives it), so one accelerated probe session measures the e1 slope per unit rate and the
rate follows by scaling. A second probe at twice the rate checks the linearity the scaling
relies on (at the fitted rate itself a short probe drifts less than one encoder count).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from twin.params import CreepParams, TwinParams
from twin.session import SessionConfig, run_session

#: Published: six hours at 500 g drift reported J1 0.800 deg from the external encoder.
PUBLISHED_DRIFT_DEG_PER_S = 0.800 / (6 * 3600)
PROBE_RATE = 3e-7  #: m/(N s), about 100x the expected rate: a 120 s probe drifts ~0.5 deg, far above one count


def e1_slope(params: TwinParams, load: str, out_dir: str, probe_s: float = 120.0, seed: int = 7) -> float:
    """e1 drift rate (deg/s) of a probe session of four chunks of ``probe_s / 4`` s."""
    config = SessionConfig(load=load, hours=4, hour_s=probe_s / 4, chunk_s=probe_s / 4, log_rate_hz=66.0, seed=seed)
    points = run_session(config, out_dir, params)["points"]
    t = np.arange(len(points)) * config.hour_s
    return float(np.degrees(np.polyfit(t, [p["e1"] for p in points], 1)[0]))


def fit_creep_rate(out_dir: str, base: TwinParams | None = None, load: str = "500g",
                   target_deg_per_s: float = PUBLISHED_DRIFT_DEG_PER_S, probe_s: float = 120.0) -> dict:
    """Shoulder-cable creep rate that gives ``target_deg_per_s`` at ``load``; with the check."""
    base = base or TwinParams.default()
    probe = dataclasses.replace(base, creep=CreepParams(rate=(PROBE_RATE, 0, 0, 0, 0, 0, 0)))
    slope = e1_slope(probe, load, f"{out_dir}/probe", probe_s)
    if not slope > 0:
        raise ValueError(f"the probe session did not drift (e1 slope {slope:.3g} deg/s): no creep rate can be fitted")
    rate = PROBE_RATE * target_deg_per_s / slope
    double = dataclasses.replace(base, creep=CreepParams(rate=(2 * PROBE_RATE, 0, 0, 0, 0, 0, 0)))
    slope2 = e1_slope(double, load, f"{out_dir}/probe2", probe_s)
    fitted = dataclasses.replace(base, creep=dataclasses.replace(base.creep, rate=(rate, 0, 0, 0, 0, 0, 0)))
    return {"load": load, "probe_rate": PROBE_RATE, "probe_slope_deg_per_s": slope, "rate": rate,
            "target_deg_per_s": target_deg_per_s, "linearity": slope2 / (2 * slope), "params": fitted}
