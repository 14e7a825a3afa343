"""The RAVEN II control path for one arm, one 1 ms tick at a time (the reference law).

desired joints -> inverse cable coupling -> motor-space PID + gravity compensation ->
DAC quantisation and soft clip -> [torque injection] -> DAC write. Velocity is the raw
first difference of the quantised encoder angle, as in the RAVEN software.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.kinematics import gravity_torque
from twin.params import TICK, ServoGains
from twin.transmission import DAC_ESTOP, DAC_SOFT_CLIP, NM_PER_COUNT, joint_forces_to_capstan


class EStop(RuntimeError):
    """The DAC command passed the e-stop level: the robot would have stopped."""


def dac_write(tau: np.ndarray, injected: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Quantise capstan torques (Nm) to DAC counts with the soft clip; add an injection after it.

    ``tau`` is (7,) for one tick or (n, 7) for n ticks. Returns (counts, torque actually
    written in Nm). Raises EStop past 20000 counts.
    """
    counts = np.clip(np.round(tau / NM_PER_COUNT), -DAC_SOFT_CLIP, DAC_SOFT_CLIP)
    if injected is not None:
        counts = np.round((counts * NM_PER_COUNT + injected) / NM_PER_COUNT)
    if np.any(np.abs(counts) > DAC_ESTOP):
        where = np.unravel_index(int(np.argmax(np.abs(counts))), counts.shape)
        tick = f" at tick {where[0]}" if counts.ndim == 2 else ""
        raise EStop(f"DAC command {counts[where]:.0f} counts on motor {where[-1]}{tick} passed the e-stop level {DAC_ESTOP}")
    return counts.astype(np.int64), counts * NM_PER_COUNT


@dataclass
class Controller:
    """Motor-space PID with gravity compensation; state is the last positions and integral."""

    gains: ServoGains

    def __post_init__(self) -> None:
        self._prev_mpos: np.ndarray | None = None
        self._prev_mpos_d: np.ndarray | None = None
        self._integral = np.zeros(len(self.gains.kp))

    def reset(self) -> None:
        """Forget history (the first tick then has zero velocity)."""
        self._prev_mpos = self._prev_mpos_d = None
        self._integral[:] = 0.0

    def torque(self, mpos: np.ndarray, jpos: np.ndarray, mpos_d: np.ndarray) -> np.ndarray:
        """Capstan torque (Nm) before the DAC from encoder angles, reported joints, set point."""
        mvel = np.zeros_like(mpos) if self._prev_mpos is None else (mpos - self._prev_mpos) / TICK
        mvel_d = np.zeros_like(mpos) if self._prev_mpos_d is None else (mpos_d - self._prev_mpos_d) / TICK
        self._prev_mpos, self._prev_mpos_d = mpos.copy(), mpos_d.copy()
        err = mpos_d - mpos
        self._integral += err * TICK
        return pid_torque(self.gains, err, mvel, mvel_d, self._integral) + joint_forces_to_capstan(gravity_torque(jpos))


def pid_torque(gains: ServoGains, err: np.ndarray, mvel: np.ndarray, mvel_d: np.ndarray, integral: np.ndarray) -> np.ndarray:
    """The RAVEN motor-space PID (capstan Nm): KP err + KD (ff mvel_d - mvel) + KI integral.

    err motor rad, velocities motor rad/s, integral motor rad s; any leading shape (..., 7).
    """
    kp, kd, ki = np.asarray(gains.kp), np.asarray(gains.kd), np.asarray(gains.ki)
    return kp * err + kd * (gains.velocity_feedforward * mvel_d - mvel) + ki * integral


def control_torque(
    gains: ServoGains,
    mpos: np.ndarray,
    mpos_d: np.ndarray,
    gravity: np.ndarray,
    mpos_before: np.ndarray | None = None,
    mpos_d_before: np.ndarray | None = None,
    integral_before: np.ndarray | None = None,
) -> np.ndarray:
    """``Controller.torque`` over n consecutive ticks at once (n, 7), capstan Nm before the DAC.

    ``mpos`` (n, 7) the motor angles the controller reads (quantised encoders, rad), ``mpos_d``
    its set points (rad), ``gravity`` the compensation (n, 7) capstan Nm (at the reported joints
    in the reference law). ``mpos_before``/``mpos_d_before``: the tick before the first (a
    continued run); None gives the first tick zero velocity, as after ``Controller.reset``.
    ``integral_before``: the integral (motor rad s) before the first tick (default 0).
    """
    mpos, mpos_d = np.asarray(mpos, float), np.asarray(mpos_d, float)
    first = mpos[:1] if mpos_before is None else np.asarray(mpos_before, float)[None]
    first_d = mpos_d[:1] if mpos_d_before is None else np.asarray(mpos_d_before, float)[None]
    mvel = np.diff(np.vstack([first, mpos]), axis=0) / TICK
    mvel_d = np.diff(np.vstack([first_d, mpos_d]), axis=0) / TICK
    err = mpos_d - mpos
    integral = np.cumsum(err * TICK, axis=0) + (0.0 if integral_before is None else np.asarray(integral_before, float))
    return pid_torque(gains, err, mvel, mvel_d, integral) + gravity
