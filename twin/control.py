"""The RAVEN II control path for one arm, one 1 ms tick at a time (the reference law).

desired joints -> inverse cable coupling -> motor-space PID + gravity compensation (the float
law, which the software logs as tau) -> DAC: truncation toward zero, e-stop before the clip,
soft clip -> written at the next tick (the rig's latency) -> [torque injection] -> motors.
Velocity is the 1 ms difference of the software's motor angle estimate: the quantised encoder
angle, or its low-pass on a build with the state filter (twin.rig). What differs between RAVEN
software builds is the ``Rig``; ``LEGACY`` reproduces the twin before the rigs exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from twin.kinematics import gravity_torque
from twin.params import TICK, ServoGains
from twin.rig import LEGACY, Rig
from twin.transmission import DAC_ESTOP, NM_PER_COUNT


class EStop(RuntimeError):
    """The DAC command passed the e-stop level: the robot would have stopped."""


def _estop(counts: np.ndarray, level: float, what: str) -> None:
    if np.any(np.abs(counts) > level):
        where = np.unravel_index(int(np.argmax(np.abs(counts))), counts.shape)
        tick = f" at tick {where[0]}" if counts.ndim == 2 else ""
        raise EStop(f"{what} {counts[where]:.0f} counts on motor {where[-1]}{tick} passed the e-stop level {level:.0f}")


def software_dac(rig: Rig, tau: np.ndarray) -> np.ndarray:
    """The DAC counts (the twin's sign: along +tau) a build commands for the float law ``tau``
    (capstan Nm, (7,) or (n, 7)): truncated toward zero (or rounded), then soft-clipped (jaw 2
    never, on the source's builds). Whether the command trips the e-stop: ``estop_tripped``."""
    return np.clip(rig.dac_counts(tau), -rig.clip, rig.clip)


def estop_tripped(rig: Rig, tau: np.ndarray) -> np.ndarray:
    """Per tick (shape of ``tau`` without its last axis), whether any motor's command passes the
    build's e-stop level: the command before the soft clip on the source's builds, after it on
    the legacy rig (where, without an injection, it never can). The twin records the first such
    tick (``RawRun.estop_s``) and runs on, as if the e-stop were disabled, so that a campaign can
    count the robot's own safety stop as a detection instead of losing the trial."""
    counts = rig.dac_counts(tau)
    if not rig.estop_before_clip:
        counts = np.clip(counts, -rig.clip, rig.clip)
    return np.any(np.abs(counts) > rig.estop_counts, axis=-1)


def dac_write(tau: np.ndarray, injected: np.ndarray | None = None, rig: Rig = LEGACY) -> tuple[np.ndarray, np.ndarray]:
    """Quantise capstan torques (Nm) to DAC counts as ``rig`` does; add an injection after it.

    ``tau`` is (7,) for one tick or (n, 7) for n ticks. Returns (counts, torque actually
    written in Nm). Raises EStop when the command (or, with an injection, the written counts)
    passes the e-stop level.
    """
    counts = software_dac(rig, tau)
    if injected is not None:
        counts = np.round((counts * NM_PER_COUNT + injected) / NM_PER_COUNT)
    _estop(counts, DAC_ESTOP, "DAC command")
    return counts.astype(np.int64), counts * NM_PER_COUNT


@dataclass
class Controller:
    """Motor-space PID with the build's gravity compensation; state is the last positions and
    the integral. ``rig``: the software build (its gravity mode and constant)."""

    gains: ServoGains
    rig: Rig = field(default=LEGACY)

    def __post_init__(self) -> None:
        self._prev_mpos: np.ndarray | None = None
        self._prev_mpos_d: np.ndarray | None = None
        self._integral = np.zeros(len(self.gains.kp))

    def reset(self) -> None:
        """Forget history (the first tick then has zero velocity)."""
        self._prev_mpos = self._prev_mpos_d = None
        self._integral[:] = 0.0

    def gravity(self, jpos: np.ndarray) -> np.ndarray:
        """The build's gravity compensation (capstan Nm) at the reported joints ``jpos``."""
        return self.rig.gravity_to_capstan(gravity_torque(jpos, g=self.rig.gravity_g))

    def torque(self, mpos: np.ndarray, jpos: np.ndarray, mpos_d: np.ndarray, pedal_down: bool = True) -> np.ndarray:
        """The float law (capstan Nm, before the DAC) from the software's motor angles, reported
        joints and set point. Pedal up (``pedal_down=False``): no PID, the torque is gravity
        compensation alone, and the set point follows the measured angle (so the integral holds:
        the source never resets it in teleoperation)."""
        if not pedal_down:
            mpos_d = mpos
        mvel = np.zeros_like(mpos) if self._prev_mpos is None else (mpos - self._prev_mpos) / TICK
        mvel_d = np.zeros_like(mpos) if self._prev_mpos_d is None else (mpos_d - self._prev_mpos_d) / TICK
        self._prev_mpos, self._prev_mpos_d = mpos.copy(), mpos_d.copy()
        if not pedal_down:
            return self.gravity(jpos)
        err = mpos_d - mpos
        self._integral += err * TICK
        return pid_torque(self.gains, err, mvel, mvel_d, self._integral) + self.gravity(jpos)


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
