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

Fitting on clean windows first fits the coupling the log's jpos was computed with
(``fit_coupling``: the software's own constants, a line in the motor angles against the twin's
coupling), then freezes, per residual channel, its median (``centre_``: a real log's fixed
offsets) and ``scale_``: the largest |residual -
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

from detectors.base import ResidualCheck
from detectors.windows import AUX_MPOS, AUX_TIP, Normalizer, WindowSet, reported_joints
from twin.kinematics import tip_position
from twin.transmission import JOINT_PER_COUNT, JOINTS, MOTOR_ENCODER_CPR, motors_to_joints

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


#: Which motors each joint's coupling reads (the nonzero pattern of the twin's C^-1): joint j's
#: coupling correction (``Consistency.coupling_``) is fitted on these motors' angles only.
COUPLING_PATTERN = np.abs(motors_to_joints(np.eye(7))).T > 0  # (joint, motor)


def residuals(windows: WindowSet, correction: np.ndarray | None = None) -> np.ndarray:
    """Per-frame identity residuals (n, 30, 17): coupling (counts), fk (um), grid (counts); module
    docstring. ``correction`` (7, 8): a fitted correction of the coupling residual, counts per motor
    rad and a constant per joint (``Consistency.coupling_``); None: the twin's coupling alone."""
    _check(windows)
    jpos = reported_joints(windows.x)
    mpos = windows.aux[:, :, AUX_MPOS].astype(float)
    tip = windows.aux[:, :, AUX_TIP].astype(float)
    coupling = (jpos - motors_to_joints(mpos)) / JOINT_PER_COUNT
    fk = (tip - tip_position(jpos)) * UM_PER_M
    counts = mpos * (MOTOR_ENCODER_CPR / (2 * np.pi))
    grid = counts - np.round(counts)
    r = np.concatenate([coupling, fk, grid], axis=2)
    return r if correction is None else corrected(r, mpos, correction)


def corrected(r: np.ndarray, mpos: np.ndarray, correction: np.ndarray) -> np.ndarray:
    """Residuals ``r`` (..., 17) with the fitted coupling ``correction`` (7, 8) taken from their
    coupling channels at the motor angles ``mpos`` (..., 7, rad)."""
    out = r.copy()
    out[..., :7] = r[..., :7] - (mpos @ correction[:, :7].T + correction[:, 7])
    return out


def fit_coupling(raw: np.ndarray, mpos: np.ndarray) -> np.ndarray:
    """The coupling the clean log's jpos was computed with, as a correction of the twin's (7, 8),
    from clean windows' ``residuals`` against the twin's coupling alone (..., 17) and their motor
    angles ``mpos`` (..., 7, rad).

    Per joint, the clean coupling residual (counts) regressed by least squares on the angles of
    the motors its coupling reads (``COUPLING_PATTERN``) and a constant. The software computes
    jpos from mpos with its own constants (twin.sensor: tr1 136.196 where the twin has 136.20), so
    the residual against the twin's coupling is a line in the motor angles (up to a few counts at
    the recorded angles), not a constant a median removes; on the twin's exact sensor the fit is
    zero. A joint whose motors do not move in the training windows gets the constant only. (The
    source's six constants themselves are fitted by calibration.sensorfit.fit_coupling; this form
    assumes none of them and covers every joint and a homing offset.)
    """
    mpos = mpos.reshape(-1, 7)
    r = raw[..., :7].reshape(-1, 7)
    out = np.zeros((7, 8))
    for j in range(7):
        motors = np.flatnonzero(COUPLING_PATTERN[j])
        x = mpos[:, motors]
        moving = x.max(axis=0) - x.min(axis=0) > 1e-6
        design = np.column_stack([x[:, moving] - x[:, moving].mean(axis=0), np.ones(len(x))])
        beta = np.linalg.lstsq(design, r[:, j], rcond=None)[0]
        out[j, motors[moving]] = beta[:-1]
        out[j, 7] = beta[-1] - float(x[:, moving].mean(axis=0) @ beta[:-1])
    return out


@dataclass(frozen=True)
class ConsistencyConfig:
    """Configuration: the smallest scale of a count channel (encoder counts) and of fk (um)."""

    floor_counts: float = 0.05
    floor_um: float = 0.1

    def __post_init__(self) -> None:
        if not (self.floor_counts > 0 and self.floor_um > 0):
            raise ValueError(f"ConsistencyConfig: floors must be > 0, got {self.floor_counts} counts, {self.floor_um} um")


class Consistency(ResidualCheck):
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
        raw = residuals(clean)  # against the twin's coupling, once: the fit and the scales read it
        mpos = clean.aux[:, :, AUX_MPOS].astype(float)
        self.coupling_ = fit_coupling(raw, mpos)
        r = corrected(raw, mpos, self.coupling_).reshape(-1, len(RESIDUALS))
        floor = np.full(len(RESIDUALS), self.config.floor_um)
        floor[_COUNT_CHANNELS] = self.config.floor_counts
        self.norm_ = self.freeze(r, floor)
        self.fitted_ = True
        return self

    def residuals(self, windows: WindowSet) -> np.ndarray:
        """The residuals (n, 30, 17) with the fitted coupling correction, before centring (units of ``residuals``)."""
        self._check_fitted()
        return residuals(windows, self.coupling_)

    def _state(self) -> dict[str, Any]:
        return {"norm": self.norm_.to_dict(), "residuals": list(RESIDUALS), "coupling": self.coupling_.tolist()}

    def _restore(self, state: dict[str, Any]) -> None:
        if list(state.get("residuals", [])) != list(RESIDUALS):
            raise ValueError(f"Consistency model: residual channels {state.get('residuals')} differ from {list(RESIDUALS)}")
        self.norm_ = Normalizer.from_dict(state["norm"])
        # models saved before the fitted coupling read the twin's coupling alone
        self.coupling_ = np.asarray(state.get("coupling", np.zeros((7, 8))), float)
