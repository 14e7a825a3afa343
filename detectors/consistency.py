"""The free consistency check: does the reported jpos agree with the log's other copies of the joints?

The RAVEN log carries the joints three ways from the same motor encoders (twin.trial.
telemetry_from_run, docs/log-format.md): ``mpos`` (the encoder angles, ``encVals`` x 2 pi / 4000),
``jpos`` (the inverse coupling of ``mpos``) and ``pos`` (the forward kinematics of that jpos). The
paper's C edits jpos alone, so it breaks identities that no benign log breaks. Per frame of a
window (``WindowSet.aux`` holds mpos and pos, ``x`` the reported jpos), the residuals are

- ``coupling`` (7): jpos - C^-1 mpos per joint, in encoder counts of the joint's own motor (one
  count is 2 pi / 4000 / TRANSMISSION[j] joint units);
- ``fk`` (3): pos - FK(jpos), micrometres (twin.kinematics.tip_position);
- ``grid`` (7): mpos x 4000 / 2 pi minus the nearest integer, counts (the logged encoder values are
  whole counts; the twin's mpos is on the grid exactly, a real log's may sit at a fixed offset).

Fitting on clean windows freezes, per residual channel, its median (``centre_``: a real log's fixed
offsets, e.g. its software's own coupling constants) and ``scale_``: the largest |residual -
centre| on the clean training frames, at least the configured floor (``floor_counts`` for the count
channels, ``floor_um`` for fk: the float32 rounding of the stored windows is ~0.01-0.04 counts). A
window's score is max over frames and channels of |residual - centre| / scale: 1 is the largest
clean training residual. An edit of one count on a joint's reported value moves its coupling
residual by one count, so it scores about 1 / scale (20 at the default floor).

It sees C (and C-loop: the controller then moves the arm, the encoders report the truth, jpos
not) at the encoder's resolution. It cannot see an attacker who edits every copy consistently
(twin.injection ``C-consistent``), nor A and B, whose logs are truthful. Observation stream only:
on the command stream jpos is replaced by jpos_d, which no identity ties to the encoders.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from detectors.base import Detector
from detectors.windows import AUX_MPOS, AUX_TIP, Normalizer, WindowSet, reported_joints
from twin.kinematics import tip_position
from twin.transmission import JOINTS, MOTOR_ENCODER_CPR, TRANSMISSION, motors_to_joints

#: Joint units per encoder count of each joint's own motor (rad or m).
JOINT_PER_COUNT = 2 * np.pi / MOTOR_ENCODER_CPR / TRANSMISSION
#: Micrometres per metre.
UM_PER_M = 1e6
#: Names of the residual channels, in the order ``residuals`` returns them.
RESIDUALS: tuple[str, ...] = (
    tuple(f"coupling_{j}" for j in JOINTS) + ("fk_x", "fk_y", "fk_z") + tuple(f"grid_{j}" for j in JOINTS)
)
_COUNT_CHANNELS = np.r_[0:7, 10:17]


def _check(windows: WindowSet) -> None:
    aux = windows.aux
    if len(windows) and not np.isfinite(aux[:, :, AUX_MPOS.start : AUX_TIP.stop]).all():
        bad = int(np.argmax(~np.isfinite(aux[:, :, AUX_MPOS.start : AUX_TIP.stop]).all(axis=(1, 2))))
        raise ValueError(f"consistency: window {bad} (session {windows.session[bad]!r}) has non-finite mpos or pos in "
                         "WindowSet.aux: the log's mpos and pos columns are needed (read them with the jpos)")


def residuals(windows: WindowSet) -> np.ndarray:
    """Per-frame identity residuals (n, 30, 17): coupling (counts), fk (um), grid (counts); module docstring."""
    _check(windows)
    jpos = reported_joints(windows.x)
    mpos = windows.aux[:, :, AUX_MPOS].astype(float)
    tip = windows.aux[:, :, AUX_TIP].astype(float)
    coupling = (jpos - motors_to_joints(mpos)) / JOINT_PER_COUNT
    fk = (tip - tip_position(jpos)) * UM_PER_M
    counts = mpos * (MOTOR_ENCODER_CPR / (2 * np.pi))
    grid = counts - np.round(counts)
    return np.concatenate([coupling, fk, grid], axis=2)


@dataclass(frozen=True)
class ConsistencyConfig:
    """Configuration: the smallest scale of a count channel (encoder counts) and of fk (um)."""

    floor_counts: float = 0.05
    floor_um: float = 0.1

    def __post_init__(self) -> None:
        if not (self.floor_counts > 0 and self.floor_um > 0):
            raise ValueError(f"ConsistencyConfig: floors must be > 0, got {self.floor_counts} counts, {self.floor_um} um")


class Consistency(Detector):
    """Largest violation of the log's jpos / mpos / pos / encoder-grid identities, in clean-training units.

    Fitted: ``centre_`` and ``scale_`` (17,) per residual channel (``RESIDUALS``; counts or um) as a
    Normalizer.
    """

    config_type = ConsistencyConfig

    def fit(self, train: WindowSet) -> Self:
        """Freeze each residual's clean median and largest clean deviation (clean training windows only)."""
        clean = train.take(train.label == 0)
        if len(clean) == 0:
            raise ValueError("Consistency.fit: no clean training windows")
        r = residuals(clean).reshape(-1, len(RESIDUALS))
        centre = np.median(r, axis=0)
        floor = np.full(len(RESIDUALS), self.config.floor_um)
        floor[_COUNT_CHANNELS] = self.config.floor_counts
        self.norm_ = Normalizer(centre, np.maximum(np.abs(r - centre).max(axis=0), floor))
        self.fitted_ = True
        return self

    def score(self, windows: WindowSet) -> np.ndarray:
        """Max over frames and channels of |residual - centre| / scale, per window."""
        self._check_fitted()
        if len(windows) == 0:
            return np.zeros(0)
        return np.abs(self.norm_.apply(residuals(windows))).max(axis=(1, 2))

    def _state(self) -> dict[str, Any]:
        return {"norm": self.norm_.to_dict(), "residuals": list(RESIDUALS)}

    def _restore(self, state: dict[str, Any]) -> None:
        if list(state.get("residuals", [])) != list(RESIDUALS):
            raise ValueError(f"Consistency model: residual channels {state.get('residuals')} differ from {list(RESIDUALS)}")
        self.norm_ = Normalizer.from_dict(state["norm"])
