"""The published signatures of real RAVEN II telemetry (facts section 6) and their tolerances.

Frame counts are rows of the published logs, whatever their rate (twin.timebase); torque-to-motion
is on every 5th row (the detector frames).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Signature:
    """One signature of one joint: its published value and the tolerance calibration must meet."""

    name: str
    joint: int  #: 1-3
    target: float
    tolerance: float


#: (key, per-joint targets J1..J3, tolerance)
_TABLE: tuple[tuple[str, tuple[float, float, float], float], ...] = (
    ("lead_frames", (4, 4, 6), 1.0),
    ("lead_residual_reduction", (0.545, 0.571, 0.697), 0.10),
    ("rise90_frames", (12, 6, 17), 3.0),
    ("dc_gain", (1.012, 0.997, 1.001), 0.02),
    ("torque_motion_r2", (0.56, 0.76, 0.81), 0.10),
)
PUBLISHED: tuple[Signature, ...] = tuple(
    Signature(name, j + 1, values[j], tol) for name, values, tol in _TABLE for j in range(3)
)
#: The two absolute numbers of facts section 6 (joint 1, per detector frame of the published
#: logs): the SD of the frame-to-frame displacement of reported J1 (0.17 deg) and of the
#: torque-to-motion residual (0.11 deg), in rad. Their tolerances (0.05 and 0.04 deg, about 30 %)
#: are the project's choice: the paper gives no uncertainty.
ABSOLUTE: tuple[Signature, ...] = (
    Signature("displacement_sd", 1, float(np.radians(0.17)), float(np.radians(0.05))),
    Signature("torque_motion_residual_sd", 1, float(np.radians(0.11)), float(np.radians(0.04))),
)
#: Rows per second the paper took its logs to have (facts s.6-7; the recorder's code says 100).
#: Not a time base of this project: only a mark on the row-rate misfit profile.
PAPER_RATE_HZ = 660.0
#: The paper's ARX orders.
PAPER_NA, PAPER_NB = 6, 4


def signatures_of(identification: dict) -> dict[tuple[str, int], float | None]:
    """The signature values of an ``identify`` result, keyed by (name, joint); None if missing."""
    out: dict[tuple[str, int], float | None] = {}
    for entry in identification["joints"]:
        j = entry["joint"]
        arx = entry.get("arx", {})
        out[("lead_frames", j)] = entry.get("lead_frames")
        out[("lead_residual_reduction", j)] = entry.get("lead_residual_reduction")
        out[("rise90_frames", j)] = arx.get("rise90_frames")
        out[("dc_gain", j)] = arx.get("dc_gain")
        out[("torque_motion_r2", j)] = entry.get("torque_motion", {}).get("r2")
        out[("displacement_sd", j)] = entry.get("torque_motion", {}).get("displacement_sd")
        out[("torque_motion_residual_sd", j)] = entry.get("torque_motion", {}).get("residual_sd")
    return out
