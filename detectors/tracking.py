"""Servo tracking error: is the reported motion consistent with what the controller asked for?

The residual of positioning joint j is the lead-aligned tracking error
r_j[t] = q_d,j[t - L_j] - q_j[t] inside a window (frames t = L_j .. 29), with q_d from
``WindowSet.aux`` and q the reported position from ``WindowSet.x``. The lead L_j (in
frames) is the L in 0..max_lead that minimises the SD of r_j pooled over the clean training
windows; it is then frozen, with the residual's training mean and SD (Normalizer). A window's
score is max over frames and joints of |normalised residual| (training SDs).

It sees desired-pose (A) and torque (B) injections: the arm lags a corrupted command, or is
pushed away from an honest one. A reported-position (C) injection also shows (q moves, q_d not).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from detectors.base import Detector
from detectors.windows import WINDOW, Normalizer, WindowSet, position_channel
from twin.transmission import POSITIONING


@dataclass(frozen=True)
class TrackingConfig:
    """Configuration: the largest lead tried (frames)."""

    max_lead: int = 5

    def __post_init__(self) -> None:
        if not 0 <= self.max_lead < WINDOW - 1:
            raise ValueError(f"TrackingConfig.max_lead must be in 0..{WINDOW - 2} frames, got {self.max_lead}")


def tracking_residual(windows: WindowSet, joint: int, lead: int) -> np.ndarray:
    """q_d[t - lead] - q[t] for t = lead .. 29 of each window: (n, 30 - lead), rad or m."""
    qd = windows.aux[:, : WINDOW - lead, joint].astype(float)
    q = windows.x[:, lead:, position_channel(joint)].astype(float)
    return qd - q


def estimate_lead(windows: WindowSet, joint: int, max_lead: int) -> int:
    """The lead (frames) in 0..max_lead minimising the pooled SD of the tracking residual."""
    sds = [tracking_residual(windows, joint, lead).std() for lead in range(max_lead + 1)]
    return int(np.argmin(sds))


def aligned_residuals(windows: WindowSet, leads: np.ndarray) -> np.ndarray:
    """Lead-aligned residuals of J1-J3, (n, 30, 3) rad or m; NaN at frames t < L_j."""
    out = np.full((len(windows), WINDOW, len(POSITIONING)), np.nan)
    for k, (j, lead) in enumerate(zip(POSITIONING, leads)):
        out[:, int(lead) :, k] = tracking_residual(windows, j, int(lead))
    return out


class Tracking(Detector):
    """Lead-aligned servo tracking error on J1-J3, max |normalised residual|.

    Fitted: ``lead_`` (3,) frames, ``residual_norm_`` (training mean and SD of the
    aligned residual per joint, rad or m).
    """

    config_type = TrackingConfig

    def fit(self, train: WindowSet) -> Self:
        """Estimate and freeze the leads and the residual statistics on clean training windows."""
        clean = train.take(train.label == 0)
        if len(clean) == 0:
            raise ValueError("Tracking.fit: no clean training windows")
        self.lead_ = np.array([estimate_lead(clean, j, self.config.max_lead) for j in POSITIONING])
        self.residual_norm_ = Normalizer.fit(aligned_residuals(clean, self.lead_))
        self.fitted_ = True
        return self

    def score(self, windows: WindowSet) -> np.ndarray:
        """Max |normalised aligned residual| over frames and joints, per window."""
        self._check_fitted()
        r = self.residual_norm_.apply(aligned_residuals(windows, self.lead_))
        return np.nanmax(np.abs(r), axis=(1, 2))

    def _state(self) -> dict[str, Any]:
        return {"lead": self.lead_.tolist(), "residual_norm": self.residual_norm_.to_dict()}

    def _restore(self, state: dict[str, Any]) -> None:
        self.lead_ = np.asarray(state["lead"], int)
        self.residual_norm_ = Normalizer.from_dict(state["residual_norm"])
