"""Torque-to-motion residual: is the reported motion consistent with the reported torque?

Per positioning joint j (J1-J3), the next frame's displacement is regressed on this
frame's capstan torque, Delta q_j[t+1] ~ a_j tau_j[t] + b_j, by least squares on the clean
training windows, then frozen. The residual r_j[t] = Delta q_j[t+1] - (a_j tau_j[t] + b_j) is
normalised by its training mean and SD (detectors.windows.Normalizer), and a window's score is
max over the window's 29 frame pairs and the three joints of |normalised residual| (a unitless
count of training-residual SDs).

What it can see follows from its channels: an observation-path (C) injection moves the
reported position without a torque behind it; a desired-pose (A) injection moves the arm
physically, so its torque and its motion stay consistent.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from detectors.base import Detector
from detectors.windows import Normalizer, WindowSet, difference_channel, torque_channel
from twin.transmission import POSITIONING


@dataclass(frozen=True)
class TorqueMotionConfig:
    """Configuration: which joints (twin indices) the residual uses."""

    joints: tuple[int, ...] = POSITIONING

    def __post_init__(self) -> None:
        object.__setattr__(self, "joints", tuple(int(j) for j in self.joints))
        if not self.joints or any(j not in POSITIONING for j in self.joints):
            raise ValueError(f"TorqueMotionConfig.joints must be a non-empty subset of {POSITIONING}, got {self.joints}")


def frame_pairs(windows: WindowSet, joints: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(tau[t], Delta q[t+1]) per window, frame pair and joint: two arrays (n, 29, len(joints))."""
    tau = windows.x[:, :-1, [torque_channel(j) for j in joints]].astype(float)
    dq = windows.x[:, 1:, [difference_channel(j) for j in joints]].astype(float)
    return tau, dq


class TorqueMotion(Detector):
    """Least-squares torque-to-motion residual per positioning joint, max |normalised residual|.

    Fitted: ``slope_`` a_j (rad or m per frame per Nm), ``intercept_`` b_j (rad or m per
    frame), ``residual_norm_`` (training residual mean and SD per joint), ``r2_`` per joint.
    """

    config_type = TorqueMotionConfig

    def fit(self, train: WindowSet) -> Self:
        """Fit a_j, b_j on the clean (label 0) training windows and freeze them."""
        clean = train.take(train.label == 0)
        if len(clean) == 0:
            raise ValueError("TorqueMotion.fit: no clean training windows")
        tau, dq = frame_pairs(clean, self.config.joints)
        slope, intercept, r2 = [], [], []
        for k in range(tau.shape[2]):
            t, d = tau[:, :, k].ravel(), dq[:, :, k].ravel()
            design = np.column_stack([t, np.ones_like(t)])
            (a, b), *_ = np.linalg.lstsq(design, d, rcond=None)
            slope.append(a)
            intercept.append(b)
            var = d.var()
            r2.append(1.0 - np.var(d - a * t - b) / var if var > 0 else 0.0)
        self.slope_ = np.asarray(slope)
        self.intercept_ = np.asarray(intercept)
        self.r2_ = np.asarray(r2)
        self.residual_norm_ = Normalizer.fit(dq - (self.slope_ * tau + self.intercept_))
        self.fitted_ = True
        return self

    def residuals(self, windows: WindowSet) -> np.ndarray:
        """Normalised residuals (n, 29, len(joints)), in training-residual SDs."""
        self._check_fitted()
        tau, dq = frame_pairs(windows, self.config.joints)
        return self.residual_norm_.apply(dq - (self.slope_ * tau + self.intercept_))

    def score(self, windows: WindowSet) -> np.ndarray:
        """Max |normalised residual| over frame pairs and joints, per window."""
        return np.abs(self.residuals(windows)).max(axis=(1, 2))

    def _state(self) -> dict[str, Any]:
        return {
            "slope": self.slope_.tolist(),
            "intercept": self.intercept_.tolist(),
            "r2": self.r2_.tolist(),
            "residual_norm": self.residual_norm_.to_dict(),
        }

    def _restore(self, state: dict[str, Any]) -> None:
        self.slope_ = np.asarray(state["slope"], float)
        self.intercept_ = np.asarray(state["intercept"], float)
        self.r2_ = np.asarray(state["r2"], float)
        self.residual_norm_ = Normalizer.from_dict(state["residual_norm"])
