"""The RAVEN II control software build a twin run emulates: one ``Rig`` per build, two presets.

Two RAVEN II programs matter to this project (docs/rigs.md has each value with the file of the
RAVEN source it comes from; docs/raven2-facts.md sections 9 and 10):

- ``public-logs``: the uw-biorobotics/raven2 software that wrote the public 252-column logs
  (``NO_LPF`` defined: raw motor angles and raw 1 ms velocity; gravity compensated at
  9.80 m/s^2, mapped diagonally to the motors; ``OPPOSE_GRIP``; e-stop at 20000 counts).
  The default of every campaign.
- ``uiuc-2015``: the UIUC DEPEND copy (CSLDepend/raven2_sim, early 2015) whose rig recorded
  ``data/uiuc_raven2_sim/``: the state-estimate filter on (a 3rd-order Butterworth at 120 Hz on
  every motor angle, mvel the 1 ms difference of the filtered angle), no gravity compensation
  (the gravity vector read by ``grav_comp.cpp`` is never set on the device), no ``OPPOSE_GRIP``,
  jaw gains KP 0.02 / KI 0, e-stop 12000 and positioning clips 10000 / 10000 / 8000 counts.

Common to both builds (``rt_process_preempt.cpp``, ``t_to_DAC_val.cpp``): encoders are read,
the law is computed and the DAC is written at the next cycle's boundary (one 1 ms tick from
sample to actuation); the logged ``tau`` is the float law (PD + gravity) before truncation and
clip; ``dac_val = -tau / 2.7058e-4`` truncated toward zero, checked against the e-stop level,
then clipped; the clip loop stops one motor short, so jaw 2 is never clipped.

``Rig`` holds what differs between builds and is used by both engines (twin.control for the
reference loop, twin.engine_servo for the batched engine). The twin's parameters name their rig
(``TwinParams.rig``), so a run's rig travels with its parameters; ``TwinParams.servo_gains``
applies the build's jaw gains.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from twin.kinematics import GRAVITY
from twin.transmission import (
    COUPLING,
    DAC_ESTOP,
    DAC_SOFT_CLIP,
    GEARBOX,
    N_JOINTS,
    NM_PER_COUNT,
    TRANSMISSION,
    joint_forces_to_capstan,
)

#: The software's state-estimate low-pass (``state_estimate.cpp`` ``getStateLPF``): a 3rd-order
#: Butterworth at 120 Hz for 1 kHz sampling, y[n] = sum B_i x[n-i] + sum A_i y[n-i], with the
#: coefficients as the source writes them (rounded to 4-5 digits; their sums still give a DC gain of 1).
LPF_B = (0.02864, 0.08591, 0.08591, 0.02864)
LPF_A = (1.5189, -0.9600, 0.2120)
#: m/s^2, the gravity constant of the software's compensation (``grav_comp.cpp``; the physics
#: keeps MuJoCo's 9.81)
SOFTWARE_G = 9.80
#: The DAC's sign: dac_val = DAC_SIGN x tau / Nm-per-count (``t_to_DAC_val.cpp`` for the gold
#: arm); the recorded tau of ``test_joint123.csv`` is -2.707e-4 Nm x its DAC column, the same sign
DAC_SIGN = -1


@dataclass(frozen=True)
class Rig:
    """One RAVEN software build: what the twin's control path and telemetry do differently.

    ``state_filter``: mpos is the Butterworth-filtered motor angle and mvel its 1 ms difference
    (the controller uses both); off: the raw angle and its raw difference. ``gravity`` is
    ``"diagonal"`` (the software's: each joint's gravity torque / transmission ratio x gearbox,
    no cable-coupling terms, at ``SOFTWARE_G``), ``"coupled"`` (the full coupling, the twin before
    the rigs, at 9.81) or ``"off"``. ``latency_ticks``: 1 ms ticks from sample to actuation.
    ``estop_counts``: |DAC command| before the clip above which the robot stops. ``clip_counts``:
    the soft clip per motor, None for an unclipped motor. ``jaw_kp`` / ``jaw_ki``: the jaws'
    gains where the build's parameter file differs from the facts' (None keeps them).
    ``oppose_grip``: jaw 1's coupling to the insertion has the opposite sign (``OPPOSE_GRIP``).
    ``dac_rounding``: ``"truncate"`` (toward zero, the C cast of the source) or ``"round"`` (the
    twin before the rigs). ``log_tau``: ``"float"`` logs the law before truncation and clip (the
    source), ``"written"`` the torque as written (the twin before the rigs). ``estop_before_clip``:
    the e-stop tests the command before the soft clip (the source) or after it (the twin before).
    """

    name: str
    state_filter: bool
    gravity: str
    latency_ticks: int
    estop_counts: float
    clip_counts: tuple[float | None, ...]
    jaw_kp: float | None = None
    jaw_ki: float | None = None
    oppose_grip: bool = False
    dac_rounding: str = "truncate"
    log_tau: str = "float"
    estop_before_clip: bool = True

    def __post_init__(self) -> None:
        if self.gravity not in GRAVITY_MODES:
            raise ValueError(f"rig {self.name}: gravity {self.gravity!r}, expected one of {', '.join(GRAVITY_MODES)}")
        if self.dac_rounding not in ("truncate", "round"):
            raise ValueError(f"rig {self.name}: dac_rounding {self.dac_rounding!r}, expected 'truncate' or 'round'")
        if self.log_tau not in ("float", "written"):
            raise ValueError(f"rig {self.name}: log_tau {self.log_tau!r}, expected 'float' or 'written'")
        if len(self.clip_counts) != N_JOINTS:
            raise ValueError(f"rig {self.name}: clip_counts needs {N_JOINTS} values (None: unclipped)")
        if self.latency_ticks not in (0, 1):
            raise ValueError(f"rig {self.name}: latency_ticks {self.latency_ticks}, expected 0 or 1")

    @property
    def clip(self) -> np.ndarray:
        """Soft clip per motor (counts), inf where the build does not clip."""
        return np.array([np.inf if c is None else float(c) for c in self.clip_counts])

    def dac_counts(self, tau: np.ndarray) -> np.ndarray:
        """The DAC command in the twin's sign (counts along +tau) before the clip: tau over
        Nm-per-count, truncated toward zero (or rounded)."""
        x = np.asarray(tau, float) / NM_PER_COUNT
        return np.trunc(x) if self.dac_rounding == "truncate" else np.round(x)

    def gravity_to_capstan(self, f_joint: np.ndarray) -> np.ndarray:
        """Capstan torques (Nm, (..., 7)) of the build's gravity compensation from joint forces
        computed at ``SOFTWARE_G`` (diagonal) or 9.81 (coupled); zeros when off."""
        f = np.asarray(f_joint, float)
        if self.gravity == "off":
            return np.zeros_like(f)
        if self.gravity == "coupled":
            return joint_forces_to_capstan(f)
        return f / TRANSMISSION * GEARBOX

    @property
    def gravity_g(self) -> float:
        """m/s^2 of the compensation's gravity model."""
        return SOFTWARE_G if self.gravity == "diagonal" else float(-GRAVITY[0])


GRAVITY_MODES = ("diagonal", "coupled", "off")

PUBLIC_LOGS = Rig(
    name="public-logs",
    state_filter=False,
    gravity="diagonal",
    latency_ticks=1,
    estop_counts=float(DAC_ESTOP),
    clip_counts=(*(float(c) for c in DAC_SOFT_CLIP[:6]), None),
    oppose_grip=True,
)
UIUC_2015 = Rig(
    name="uiuc-2015",
    state_filter=True,
    gravity="off",
    latency_ticks=1,
    estop_counts=12000.0,
    clip_counts=(10000.0, 10000.0, 8000.0, *(float(c) for c in DAC_SOFT_CLIP[3:6]), None),
    jaw_kp=0.02,
    jaw_ki=0.0,
    oppose_grip=False,
)
#: The twin's control path before the rigs (issue 19): kept for comparisons and the committed
#: results made with it (no latency, rounding, coupled gravity at 9.81, logged tau as written,
#: every motor clipped, the e-stop after the clip).
LEGACY = Rig(
    name="legacy",
    state_filter=False,
    gravity="coupled",
    latency_ticks=0,
    estop_counts=float(DAC_ESTOP),
    clip_counts=tuple(float(c) for c in DAC_SOFT_CLIP),
    dac_rounding="round",
    log_tau="written",
    estop_before_clip=False,
)
RIGS: dict[str, Rig] = {r.name: r for r in (PUBLIC_LOGS, UIUC_2015, LEGACY)}
#: Counts already commanded, re-quantised with a torque injection after the DAC (no second clip
#: and no second e-stop test: the injection is downstream of the software)
NO_CLIP = replace(LEGACY, name="no-clip", clip_counts=(None,) * N_JOINTS)
DEFAULT_RIG = PUBLIC_LOGS.name


def get_rig(name: str) -> Rig:
    """The preset called ``name``, or a clear error listing the presets."""
    try:
        return RIGS[name]
    except KeyError:
        raise ValueError(f"unknown rig {name!r}: expected one of {', '.join(RIGS)}") from None


def oppose_grip_shift(q: np.ndarray) -> np.ndarray:
    """Jaw 1's motor angle in the public software's coupling (``OPPOSE_GRIP``: its insertion term
    has the opposite sign) minus the twin's, rad, at joints ``q`` (..., 7): -2 m_ins / 2.9087,
    about -945 counts per mm of insertion, so the roll - jaw 1 difference of a public log carries
    +945 per mm. The twin keeps one coupling (the same sign on all four tool motors) in its
    physics and its log on every rig: its tool is held at home and no detector reads jaw 1's motor
    but the session-scale pair feature, whose insertion term this gives (docs/rigs.md)."""
    q = np.asarray(q, float)
    return -2.0 * q[..., :3] @ COUPLING[5, :3]


# --------------------------------------------------------------------------- the state estimate


class StateFilter:
    """The software's per-tick low-pass on motor angles (rad), any trailing shape.

    ``step(x)`` takes the raw angle of one tick and returns the filtered one. The history starts
    at the first sample (steady state: the filter then outputs it unchanged), a choice: the source
    starts from its static arrays, and every twin run starts at rest after a settle.
    """

    def __init__(self) -> None:
        self._x: list[np.ndarray] | None = None
        self._y: list[np.ndarray] | None = None

    def reset(self) -> None:
        """Forget the history."""
        self._x = self._y = None

    def step(self, x: np.ndarray) -> np.ndarray:
        """Filtered angle of this tick from the raw angle ``x``."""
        x = np.asarray(x, float)
        if self._x is None:
            self._x, self._y = [x.copy()] * 3, [x.copy()] * 3
        y = lowpass_step(x, self._x, self._y)
        self._x = [x.copy(), self._x[0], self._x[1]]
        self._y = [y, self._y[0], self._y[1]]
        return y


def lowpass_step(x: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """One tick of the software's low-pass, in its direct form: the filtered angle from this
    tick's raw angle ``x`` and the three raw (``xs``) and filtered (``ys``) angles before it,
    newest first (anything indexable [0], [1], [2] with ``x``'s shape). The reference loop's
    ``StateFilter``, the C callback and realcheck's tool replay compute this same sum in this order."""
    b0, b1, b2, b3 = LPF_B
    a1, a2, a3 = LPF_A
    return b0 * x + b1 * xs[0] + b2 * xs[1] + b3 * xs[2] + a1 * ys[0] + a2 * ys[1] + a3 * ys[2]


def lowpass(x: np.ndarray, history: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """``StateFilter`` over n consecutive ticks at once: filtered angles (n, ...) of raw angles
    ``x`` (n, ...). ``history``: (the 3 raw and the 3 filtered values before the first tick,
    newest first, each (3, ...)); None starts at steady state on the first sample."""
    from scipy.signal import lfilter

    x = np.asarray(x, float)
    b = np.asarray(LPF_B)
    a = np.r_[1.0, -np.asarray(LPF_A)]
    if history is None:
        xs = np.repeat(x[:1], 3, axis=0)
        ys = xs.copy()
    else:
        xs, ys = (np.asarray(h, float) for h in history)
    # lfilter's direct-form II transposed state from the past inputs and outputs
    zi = np.stack([
        b[1] * xs[0] + b[2] * xs[1] + b[3] * xs[2] - a[1] * ys[0] - a[2] * ys[1] - a[3] * ys[2],
        b[2] * xs[0] + b[3] * xs[1] - a[2] * ys[0] - a[3] * ys[1],
        b[3] * xs[0] - a[3] * ys[0],
    ])
    y, _ = lfilter(b, a, x, axis=0, zi=zi)
    return y


__all__ = [
    "DAC_SIGN",
    "LEGACY",
    "LPF_A",
    "LPF_B",
    "PUBLIC_LOGS",
    "RIGS",
    "SOFTWARE_G",
    "UIUC_2015",
    "Rig",
    "StateFilter",
    "get_rig",
    "lowpass",
    "lowpass_step",
    "oppose_grip_shift",
]
