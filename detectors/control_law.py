"""The control-law check: does the logged torque equal the law applied to the logged set point and encoders?

The RAVEN software logs, every row, each positioning motor's set point ``mpos_d``, its angle
estimate ``mpos`` and velocity ``mvel`` (the 1 ms difference of that estimate), the joints ``jpos``
and the torque ``tau`` it computed from them (twin.control: motor-space PD on the encoder velocity
plus gravity compensation at the reported joints; the float law before the DAC's truncation and
clip, raven2-facts section 10). For the shoulder, elbow and insertion motors (no integral term) the
law is memoryless, so every logged row can be checked on its own:

    tau_m = KP_m (mpos_d_m - mpos_m) - KD_m mvel_m + sum_j c_mj G_j(jpos) + d_m,

with G_j the controller's gravity model (twin.kinematics.gravity_torque at the software's 9.80
m/s^2, twin.rig.SOFTWARE_G). ``fit`` identifies the six coefficients per motor by least squares on
clean training frames (``fit_law``): the gains the build runs (the UIUC build's differ), its
gravity constants and mapping (diagonal or through the coupling: both are linear in the three G_j;
a build without gravity compensation fits c = 0) and a constant (a fixed offset between the logged
and the used angle). ``gains_`` holds the fitted KP and KD beside the configuration; on the twin
they are the servo's own (tests/test_control_law.py). The residual is

    r_m = (tau_m - law_m) / NM_PER_COUNT_m   (DAC counts),

and a window's score is max over frames and motors of |r - centre| / scale, ``scale`` the largest
clean training |r - centre| (at least ``floor_counts``): 1 is the largest clean residual.

What it sees, by torque logging (twin.trial.telemetry_from_run):
- ``execution`` (the log carries what reached the motor): a torque injection B appears whole in the
  residual, at 1 / scale per DAC count from the first row after onset. So does anything that edits
  the encoder copies without the torque the controller computed from them: C-consistent moves mpos
  and mvel by whole counts and the law by KP per count (about 1.7 counts of shoulder torque per
  encoder count), and C-loop, whose controller read the edited angle while the log keeps the true
  one. A (the desired pose) is a legitimate set point: the law holds exactly and nothing shows.
- ``controller`` (the log carries the software's own values): B is invisible: the log is the law.
  So is ``B-consistent`` (twin.injection), the attacker who writes the controller's torque and DAC
  to the log whatever reached the motors; only the physical consequence (the arm moved without a
  command) is left for the other detectors.

The clean scale. On the robot the logged values are the ones the law used, computed in float32
(facts section 9): what is left is float32 rounding (at 52,000 motor degrees, KP times half an
ulp of the angle is about 0.03 counts) and the log's printing. No vendored recording holds set
point, encoders and torque together (data/README.md), so the robot's own clean scale is not
measured here. On the twin it is larger: the batched engine takes gravity at the desired pose every
fifth tick where the software takes it at the reported pose every tick, and computes the law in
float64 from angles the log shows in float32 (twin.sensor); the fitted scale is that mismatch,
so the twin's floors for this detector are conservative for the robot.

Observation stream only: the law reads the log's own encoder, velocity and set-point columns
(``WindowSet.aux``), which the command stream does not replace, so a second stream would repeat
the first. Pedal-up rows (torque = gravity alone) break the law; the twin never lifts the pedal
and a real log's pedal-up rows must be dropped before windows are cut.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from detectors.base import ResidualCheck
from detectors.windows import (
    AUX_MPOS,
    AUX_MPOS_D,
    AUX_MVEL,
    Normalizer,
    WindowSet,
    desired_channel,
    reported_joints,
    torque_channel,
)
from twin.kinematics import gravity_torque
from twin.rig import SOFTWARE_G
from twin.transmission import MOTORS, NM_PER_COUNT, POSITIONING

#: The motors whose law is checked: the positioning motors (no integral term, a memoryless law).
LAW_MOTORS: tuple[int, ...] = tuple(POSITIONING)
#: Names of the law's regressors per motor, in the order of ``design``'s last axis.
TERMS: tuple[str, ...] = ("kp", "minus_kd") + tuple(f"gravity_{w}_J{j + 1}" for w in ("reported", "desired")
                                                    for j in POSITIONING) + ("constant",)
_POS = list(POSITIONING)


def _check(windows: WindowSet) -> None:
    aux = windows.aux
    cols = np.r_[AUX_MPOS.start + np.array(_POS), np.arange(AUX_MVEL.start, AUX_MPOS_D.stop)]
    if len(windows) and not np.isfinite(aux[:, :, cols]).all():
        bad = int(np.argmax(~np.isfinite(aux[:, :, cols]).all(axis=(1, 2))))
        raise ValueError(f"control_law: window {bad} (session {windows.session[bad]!r}) has non-finite mpos, mvel or "
                         "mpos_d in WindowSet.aux: the log's mpos, mvel and mpos_d columns of the positioning motors "
                         "are needed")


def design(windows: WindowSet) -> tuple[np.ndarray, np.ndarray]:
    """The law's regressors (n, 30, 3, 9) per frame and motor (``TERMS``: set-point error motor rad,
    minus the motor velocity rad/s, the controller's gravity forces of J1-J3 at the reported and
    at the desired joints Nm or N, 1) and the logged torques (n, 30, 3), capstan Nm."""
    _check(windows)
    aux = windows.aux.astype(float)
    return law_design(aux[:, :, AUX_MPOS][:, :, _POS], aux[:, :, AUX_MVEL], aux[:, :, AUX_MPOS_D],
                      reported_joints(windows.x), aux[:, :, [desired_channel(j) for j in _POS]],
                      windows.x[:, :, [torque_channel(m) for m in _POS]].astype(float))


def law_design(mpos: np.ndarray, mvel: np.ndarray, mpos_d: np.ndarray, jpos: np.ndarray, jpos_d: np.ndarray,
               tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``design`` from arrays of any leading shape: the positioning motors' angles, velocities and
    set points (..., 3; motor rad, rad/s), the reported joints (..., 7) and the desired J1-J3
    (..., 3), rad and m, and the positioning motors' logged torques (..., 3), capstan Nm. Returns
    the regressors (..., 3, 9) and the torques (..., 3) as floats: the one home of the law's terms,
    for windows' frames and for every log row (detectors.full_rate)."""
    mpos, mvel, mpos_d, jpos, jpos_d, tau = (np.asarray(a, float) for a in (mpos, mvel, mpos_d, jpos, jpos_d, tau))
    desired = jpos.copy()
    desired[..., _POS] = jpos_d
    grav = [gravity_torque(q, g=SOFTWARE_G)[..., _POS] for q in (jpos, desired)]
    x = np.empty((*mpos.shape, len(TERMS)))
    x[..., 0], x[..., 1] = mpos_d - mpos, -mvel
    x[..., 2:5] = grav[0][..., None, :]
    x[..., 5:8] = grav[1][..., None, :]
    x[..., 8] = 1.0
    return x, tau


def fit_law(x: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Per motor, the least-squares coefficients (3, 9) of the logged torque on the law's
    regressors (``design``'s output, any leading shape), from clean frames."""
    x, tau = x.reshape(-1, len(_POS), len(TERMS)), tau.reshape(-1, len(_POS))
    return np.stack([np.linalg.lstsq(x[:, m], tau[:, m], rcond=None)[0] for m in range(len(_POS))])


def law_residuals(x: np.ndarray, tau: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """The residuals (..., 3) of ``design``'s regressors ``x`` and torques ``tau`` against the law
    with coefficients ``coef`` (3, 9), DAC counts of each positioning motor."""
    return (tau - np.einsum("...mk,mk->...m", x, coef)) / NM_PER_COUNT[_POS]


def residuals(windows: WindowSet, coef: np.ndarray) -> np.ndarray:
    """Per-frame law residuals (n, 30, 3), DAC counts of each positioning motor: logged torque minus
    the law with coefficients ``coef`` (3, 9)."""
    return law_residuals(*design(windows), coef)


def undetected_counts(scale: float, score: float, clean_peak: float) -> float:
    """The largest constant torque residual (DAC counts) a decision can carry with its score at most
    ``score``, for a motor whose residual scale is ``scale`` counts and whose clean residual reaches
    ``clean_peak`` in the score's units: |delta| <= scale (score + clean_peak)
    (ControlLaw.undetected_counts; the row check's bound per row)."""
    return float(scale) * (float(score) + float(clean_peak))


@dataclass(frozen=True)
class ControlLawConfig:
    """Configuration: the smallest residual scale, DAC counts."""

    floor_counts: float = 0.1

    def __post_init__(self) -> None:
        if not self.floor_counts > 0:
            raise ValueError(f"ControlLawConfig: floor_counts must be > 0, got {self.floor_counts}")


class ControlLaw(ResidualCheck):
    """Largest violation of the logged control law, in units of the largest clean-training violation.

    Fitted: ``coef_`` (3, 9) the law identified per positioning motor (``TERMS``), ``norm_`` each
    motor's residual centre and scale (DAC counts); ``gains_`` the fitted KP and KD (motor units).
    """

    config_type = ControlLawConfig

    def fit(self, train: WindowSet) -> Self:
        """Identify the law and freeze the residuals' clean median and largest deviation (clean windows only)."""
        clean = train.take(train.label == 0)
        if len(clean) == 0:
            raise ValueError("ControlLaw.fit: no clean training windows")
        x, tau = design(clean)
        self.coef_ = fit_law(x, tau)
        r = law_residuals(x, tau, self.coef_).reshape(-1, len(_POS))
        self.norm_ = self.freeze(r, self.config.floor_counts)
        self.fitted_ = True
        return self

    @property
    def gains_(self) -> dict[str, list[float]]:
        """The identified KP (Nm per motor rad) and KD (Nm s per motor rad) per positioning motor."""
        self._check_fitted()
        return {"kp": self.coef_[:, 0].tolist(), "kd": self.coef_[:, 1].tolist()}

    def clean_peak(self, windows: WindowSet) -> np.ndarray:
        """Per positioning motor, the largest |residual - centre| / scale over clean ``windows``
        (3,): how far a clean window's own residual reaches in the score's units."""
        if len(windows) == 0:
            return np.zeros(len(_POS))
        return self.normalised(windows).max(axis=(0, 1))

    def undetected_counts(self, score: float, motor: int, clean_peak: float) -> float:
        """The largest constant torque residual (DAC counts) on positioning ``motor`` that a
        window can carry with its score at most ``score``: the score is at least (|delta| -
        |clean residual - centre|) / scale on every frame, so |delta| <= scale (score + the clean
        residual's reach, ``clean_peak`` in the score's units)."""
        self._check_fitted()
        return undetected_counts(float(self.norm_.std[motor]), score, clean_peak)

    def residuals(self, windows: WindowSet) -> np.ndarray:
        """The residuals (n, 30, 3), DAC counts, before centring."""
        self._check_fitted()
        return residuals(windows, self.coef_)

    def _state(self) -> dict[str, Any]:
        return {"coef": self.coef_.tolist(), "terms": list(TERMS), "motors": [MOTORS[m] for m in _POS],
                "norm": self.norm_.to_dict()}

    def _restore(self, state: dict[str, Any]) -> None:
        if list(state.get("terms", [])) != list(TERMS):
            raise ValueError(f"ControlLaw model: terms {state.get('terms')} differ from {list(TERMS)}")
        self.coef_ = np.asarray(state["coef"], float)
        self.norm_ = Normalizer.from_dict(state["norm"])
