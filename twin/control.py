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

    Returns (counts, torque actually written in Nm). Raises EStop past 20000 counts.
    """
    counts = np.clip(np.round(tau / NM_PER_COUNT), -DAC_SOFT_CLIP, DAC_SOFT_CLIP)
    if injected is not None:
        counts = np.round((counts * NM_PER_COUNT + injected) / NM_PER_COUNT)
    if np.any(np.abs(counts) > DAC_ESTOP):
        k = int(np.argmax(np.abs(counts)))
        raise EStop(f"DAC command {counts[k]:.0f} counts on motor {k} passed the e-stop level {DAC_ESTOP}")
    return counts.astype(np.int64), counts * NM_PER_COUNT


@dataclass
class Controller:
    """Motor-space PID with gravity compensation; state is the last positions and integral."""

    gains: ServoGains

    def __post_init__(self) -> None:
        self._kp = np.asarray(self.gains.kp)
        self._kd = np.asarray(self.gains.kd)
        self._ki = np.asarray(self.gains.ki)
        self._prev_mpos: np.ndarray | None = None
        self._prev_mpos_d: np.ndarray | None = None
        self._integral = np.zeros_like(self._kp)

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
        pid = self._kp * err + self._kd * (self.gains.velocity_feedforward * mvel_d - mvel) + self._ki * self._integral
        return pid + joint_forces_to_capstan(gravity_torque(jpos))
