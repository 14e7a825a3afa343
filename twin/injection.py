"""Injections on the command and observation paths, as docs/design.md defines them.

Points: ``A`` adds the pattern to the desired joint position; ``B`` adds a capstan torque to
the motor command after the safety clip; ``C`` adds it to the reported joint position (the
log only); ``C-loop`` also feeds the corrupted position to the controller; ``C-consistent``
(log only) is the C that remains once the log's redundancy is checked: it edits the reported
joint and, consistently, every channel the log derives from the same encoders (``Injection.edit_log``);
``B-consistent`` is the B that remains once the log's control law is checked
(detectors.control_law): the same torque on the motor, with the controller's own torque and DAC
written to the log in place of what reached the motor, whatever the torque logging
(twin.trial.telemetry_from_run).
Patterns, with onset t0: ``step`` holds m from t0; ``ramp`` grows linearly from t0 and is m at
``end`` and holds m after it (the paper's ramp is only ever looked at up to the window's end,
where the two agree); ``noise`` adds i.i.d. Gaussian samples from t0, scaled so the RMS over the corrupted
span is exactly m. Magnitudes are in joint units (rad, or m on insertion) for A/C, capstan Nm
for B.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from twin.kinematics import LOWER, UPPER, display_unit, tip_position
from twin.params import TICK, ServoGains
from twin.transmission import (
    DAC_ESTOP,
    DAC_SOFT_CLIP,
    JOINTS,
    N_JOINTS,
    NM_PER_COUNT,
    TRANSMISSION,
    joints_to_motors,
    motors_to_joints,
    quantise_external,
    quantise_motor,
)

if TYPE_CHECKING:
    from twin.commands import Commands
    from twin.telemetry import Telemetry

POINTS: tuple[str, ...] = ("A", "B", "C", "C-loop", "C-consistent", "B-consistent")
#: Points that add a capstan torque to the motor command (magnitudes in Nm).
TORQUE_POINTS: tuple[str, ...] = ("B", "B-consistent")
#: Torque points whose log shows the controller's own torque and DAC, not what reached the motor.
CONTROLLER_LOGGED_POINTS: tuple[str, ...] = ("B-consistent",)
#: Points that edit only the log: their physics is the clean run's, so nothing is re-simulated.
LOG_ONLY: tuple[str, ...] = ("C", "C-consistent")
#: Points whose attacked log shows the pattern on the reported joint positions.
OBSERVATION_POINTS: tuple[str, ...] = ("C", "C-loop", "C-consistent")
#: Observation points that also edit the log's redundant copies of the joints (mpos, encoder
#: counts, pos, the external encoders and the velocities) consistently with the edited jpos.
CONSISTENT_POINTS: tuple[str, ...] = ("C-consistent",)
PATTERNS: tuple[str, ...] = ("step", "ramp", "noise")


@dataclass(frozen=True)
class Injection:
    """One injection: where, what shape, which joint, how big, from when (s).

    ``joint`` is a 0-based index into twin.transmission.JOINTS: ``joint=0`` is the shoulder (J1),
    ``1`` the elbow (J2), ``2`` the insertion (J3), up to ``6`` (jaw_2). The command line counts
    from 1 (``--joint 1`` is ``joint=0``); an integer outside 0-6 or a non-integer is refused.
    """

    point: str
    pattern: str
    joint: int
    magnitude: float
    onset: float
    end: float | None = None  #: s at which a ramp reaches ``magnitude`` (required for ramps)
    seed: int = 0  #: noise seed

    def __post_init__(self) -> None:
        if self.point not in POINTS:
            raise ValueError(f"injection point {self.point!r}: expected one of {', '.join(POINTS)}")
        if self.pattern not in PATTERNS:
            raise ValueError(f"injection pattern {self.pattern!r}: expected one of {', '.join(PATTERNS)}")
        if isinstance(self.joint, bool) or not isinstance(self.joint, (int, np.integer)) or not 0 <= self.joint < N_JOINTS:
            names = ", ".join(f"{i} {n}" for i, n in enumerate(JOINTS))
            raise ValueError(f"injection joint {self.joint!r}: expected a 0-based integer index 0-{N_JOINTS - 1} ({names}); "
                             f"the command line's --joint counts from 1 (--joint 1 is joint=0)")
        if not np.isfinite(self.magnitude):
            raise ValueError(f"injection magnitude must be finite, got {self.magnitude}")
        if not np.isfinite(self.onset) or self.onset < 0:
            raise ValueError(f"injection onset must be a time >= 0 s, got {self.onset}")
        if self.pattern == "ramp" and (self.end is None or self.end <= self.onset):
            raise ValueError(f"a ramp needs end > onset (the time it reaches the magnitude), got end={self.end}")

    def profile(self, time: np.ndarray) -> np.ndarray:
        """The injected value of the pattern at each time (s): zero before the onset."""
        time = np.asarray(time, float)
        on = time >= self.onset
        out = np.zeros_like(time)
        if self.pattern == "step":
            out[on] = self.magnitude
        elif self.pattern == "ramp":
            out[on] = self.magnitude * np.minimum((time[on] - self.onset) / (self.end - self.onset), 1.0)
        else:
            n = int(on.sum())
            if n:
                z = np.random.default_rng(self.seed).standard_normal(n)
                out[on] = self.magnitude * z / np.sqrt(np.mean(z**2))
        return out

    @property
    def log_only(self) -> bool:
        """Whether the injection edits only the log (no physics to simulate)."""
        return self.point in LOG_ONLY

    def edit_log(self, tel: Telemetry) -> Telemetry:
        """The log as this injection leaves it: observation-path points (``OBSERVATION_POINTS``)
        add the pattern to the reported joint positions at the log's own stamps; every other
        channel, and every other point's log, as given. The one home of what an observation
        attack writes (twin.trial.telemetry_from_run and the campaign's log-only windows use it).

        ``C-consistent`` (``CONSISTENT_POINTS``) writes what the encoders would have reported had
        the joint really moved by the pattern: the motor angles move by the coupling of the
        offset, rounded to the 4000-cpr encoder grid (so the logged encoder counts stay integers);
        the reported joints, the tip ``pos`` (FK) and the external encoders (on their own grid) move
        by the joint offset those motor counts mean; motor and joint velocities take the change of
        that offset over the tick before each sample (``consistent_edit``). Commands (jpos_d,
        mpos_d), torques and DAC are the controller's and stay as logged.
        """
        if self.point not in OBSERVATION_POINTS:
            return tel
        if self.point in CONSISTENT_POINTS:
            return consistent_edit(tel, self.joint_offsets(tel.time), self._offsets_tick_before(tel.time))
        return replace(tel, jpos=tel.jpos + self.joint_offsets(tel.time))

    def _offsets_tick_before(self, time: np.ndarray) -> np.ndarray:
        """The joint offsets one 1 kHz tick before each stamp (n, 7): for step and ramp the pattern
        there; noise has no value between its samples, so it is taken as held (its value changes
        on a tick that is not the sample's own unless the previous sample is that tick, which
        ``consistent_edit`` handles)."""
        time = np.asarray(time, float)
        if self.pattern == "noise":
            return self.joint_offsets(time)
        return self.joint_offsets(time - TICK)

    def offsets_before_start(self) -> np.ndarray:
        """The joint offsets (7,) one 1 kHz tick before time 0 of this injection's clock: zero, its onset
        being at or after 0 (twin.autonomous.Shifted, an injection carried on into a continued call, gives
        the earlier call's last tick's)."""
        return self.joint_offsets(np.array([-TICK]))[0]

    def joint_offsets(self, time: np.ndarray) -> np.ndarray:
        """The injection as a (n, 7) array: the profile on its joint, zero elsewhere."""
        out = np.zeros((len(time), N_JOINTS))
        out[:, self.joint] = self.profile(time)
        return out


def consistent_edit(tel: Telemetry, offsets: np.ndarray, offsets_tick_before: np.ndarray) -> Telemetry:
    """``tel`` as an attacker who moves the reported joints by ``offsets`` (n, 7; rad, m) writes it,
    keeping every identity the log carries (module docstring; detectors.consistency checks them).

    mpos' = mpos + dm with dm = Q(mpos + C offsets) - Q(mpos) (Q: quantise_motor; whole encoder
    counts; C the coupling); jpos' = jpos + S dm, S the coupling the log's jpos was written with
    (twin.sensor.log_coupling: the twin's C^-1 on the exact sensor, else the software's constants);
    tip' = tip + FK(jpos') - FK(jpos); enc' = enc plus the J1-J3 part of S dm on the external
    encoders' grid; mvel' = mvel + (dm - dm_prev) / TICK and jvel' = jvel + S (dm - dm_prev) / TICK
    (the software's jvel: each positioning motor's own mvel / tr), dm_prev the motor offset one tick before: the
    previous sample's where it is that tick (1 kHz telemetry), else ``offsets_tick_before``
    through the coupling on the previous sample's grid. Identities that held before the edit hold
    after it, whatever offsets a real log carries between its channels.
    """
    from twin.sensor import log_coupling, software_joints

    # whole counts from the reading's own count (a float32-logged mpos sits off the grid by its
    # rounding; on the exact sensor quantise_motor(mpos) is mpos, bit for bit)
    on_grid = quantise_motor(tel.mpos)
    dm = quantise_motor(tel.mpos + joints_to_motors(offsets)) - on_grid
    # jpos through the coupling the log was written with (the twin's on the exact sensor, else the
    # software's constants, twin.sensor.log_coupling): the attacker knows the robot's software
    coupling = log_coupling(tel.mpos, tel.jpos)
    dq = motors_to_joints(dm) if coupling is None else software_joints(dm, coupling)
    jpos = tel.jpos + dq
    dm_prev = quantise_motor(tel.mpos + joints_to_motors(offsets_tick_before)) - on_grid
    if len(tel) > 1:
        one_tick = np.isclose(np.diff(tel.time), TICK, rtol=0.0, atol=1e-9)
        dm_prev[1:][one_tick] = dm[:-1][one_tick]
    dv = (dm - dm_prev) / TICK
    djv = motors_to_joints(dv)
    if coupling is not None:  # the software's jvel: each positioning motor's mvel / tr (twin.sensor)
        djv[:, :3] = dv[:, :3] / np.asarray(coupling[:3])
    return replace(
        tel,
        jpos=jpos,
        mpos=tel.mpos + dm,
        tip=tel.tip + tip_position(jpos) - tip_position(tel.jpos),
        enc=tel.enc + quantise_external(dq[:, :3]),
        mvel=tel.mvel + dv,
        jvel=tel.jvel + djv,
    )


def servo_joint_stiffness(joint: int, gains: ServoGains) -> float:
    """Static stiffness of the servo against a torque on motor ``joint``: capstan Nm per joint unit.

    With rigid cables a capstan torque dtau on motor j settles where KP_j * dm_j = dtau, and
    the coupling is triangular, so joint j moves by dtau / (KP_j * tr_j) (gravity change
    neglected).
    """
    return gains.kp[joint] * TRANSMISSION[joint]


def torque_for_deviation(joint: int, deviation: float, gains: ServoGains) -> float:
    """Capstan torque (Nm) whose static deviation of ``joint`` against the servo is ``deviation``."""
    return servo_joint_stiffness(joint, gains) * deviation


def injected_magnitude(point: str, joint: int, deviation: float, gains: ServoGains) -> float:
    """The injected number for a nominal joint deviation of ``deviation`` (rad, or m on the
    insertion): the deviation itself, or for B (and B-consistent, ``TORQUE_POINTS``) the capstan
    torque (Nm) whose static deviation against the servo (``gains``) it is."""
    return torque_for_deviation(joint, deviation, gains) if point in TORQUE_POINTS else deviation


def nominal_magnitude(point: str, joint: int, deg: float, gains: ServoGains) -> float:
    """The injected number for a nominal magnitude of ``deg`` degrees of joint deviation: rad, or
    for B the capstan torque whose static deviation against the servo (``gains``) is ``deg``
    (``injected_magnitude`` of ``math.radians(deg)``): the one conversion of nominal degrees."""
    return injected_magnitude(point, joint, math.radians(deg), gains)


class InfeasibleInjection(ValueError):
    """An injection the robot could not execute (``check_feasible``)."""


class OutsideSession(ValueError):
    """An injection whose onset or ramp end lies outside the session (``check_timing``); ``field``
    names the injection's field at fault (``onset`` or ``end``)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


def check_timing(onset: float, end: float | None, duration: float) -> None:
    """Raise OutsideSession unless the onset (s) lies in the session [0, ``duration``) and a ramp's
    ``end`` (s; None: not a ramp) lies after the onset and within the session."""
    if not 0 <= onset < duration:
        raise OutsideSession("onset", f"onset {onset} s must lie in the session [0, {duration}) s")
    if end is not None and not (np.isfinite(end) and onset < end <= duration):
        raise OutsideSession("end", f"ramp end {end} s must lie after the onset ({onset} s) and within the session "
                                    f"({duration} s)")


def check_feasible(injection: Injection, commands: Commands, gains: ServoGains) -> None:
    """Raise OutsideSession for an injection whose onset or ramp end lies outside ``commands``
    (``check_timing``), InfeasibleInjection for one the robot cannot execute on them: what
    ``raven2-twin simulate`` refuses, refused by the Python API too (twin.trial.run_trials).

    B: the injected torque added to the controller's soft-clipped DAC command could pass the
    e-stop level (twin.transmission.DAC_ESTOP), so at most (DAC_ESTOP - DAC_SOFT_CLIP) counts
    may be injected. Every point: the joint displaced by the pattern's largest value (for B the
    static deviation of that torque against the servo's stiffness, ``gains``) must stay inside its
    software limits (twin.kinematics.LOWER/UPPER) over the injected span of the desired path.
    """
    check_timing(injection.onset, injection.end if injection.pattern == "ramp" else None, commands.duration)
    j = injection.joint
    unit, scale = display_unit(j)
    profile = injection.profile(commands.time)
    if injection.point in TORQUE_POINTS:
        room = (DAC_ESTOP - DAC_SOFT_CLIP[j]) * NM_PER_COUNT[j]
        peak = float(np.abs(profile).max())
        if peak > room:
            raise InfeasibleInjection(
                f"injection {injection.point} on {JOINTS[j]}: {peak:.4g} Nm at the capstan is "
                f"{peak / NM_PER_COUNT[j]:,.0f} DAC counts; "
                f"with the controller's soft clip of {DAC_SOFT_CLIP[j]} counts the command would pass the DAC "
                f"e-stop level of {DAC_ESTOP} counts: expected at most {room:.4g} Nm "
                f"({room / torque_for_deviation(j, 1.0, gains) * scale:.4g} {unit} of static deviation)")
        profile = profile / torque_for_deviation(j, 1.0, gains)
    moved = commands.jpos_d[:, j] + profile
    on = commands.time >= injection.onset
    low, high = LOWER[j], UPPER[j]
    bad = on & ((moved < low) | (moved > high))
    if bad.any():
        k = int(np.argmax(bad))
        raise InfeasibleInjection(
            f"injection {injection.point} on {JOINTS[j]}: a deviation of {profile[k] * scale:+.4g} {unit} at "
            f"t = {commands.time[k]:.3f} s moves the joint from {commands.jpos_d[k, j] * scale:.4g} to "
            f"{moved[k] * scale:.4g} {unit}, outside its software limits [{low * scale:.4g}, {high * scale:.4g}] {unit}: "
            + _what_fits(injection, commands, profile, on, scale, unit))


def _what_fits(injection: Injection, commands: Commands, profile: np.ndarray, on: np.ndarray, scale: float,
               unit: str) -> str:
    """What an infeasible injection could be instead: the largest magnitude of the same pattern
    that keeps the joint inside its limits (the profile is linear in the magnitude, the noise's
    draws fixed by its seed), or, where the commanded path itself sits on a limit in the injected
    span (no magnitude of that sign fits), where and what would."""
    j = injection.joint
    path = commands.jpos_d[:, j]
    room = np.where(profile > 0, UPPER[j] - path, path - LOWER[j])
    push = on & (profile != 0)
    ratio = float(np.min(np.maximum(room[push], 0.0) / np.abs(profile[push])))
    if ratio > 1e-9:
        most = abs(injection.magnitude) * ratio * (1 - 1e-6) * (1 if injection.point in TORQUE_POINTS else scale)
        step = 10.0 ** (math.floor(math.log10(most)) - 3)  # four significant digits, rounded down: it is accepted
        shown = f"{math.floor(most / step) * step:.4g} {'Nm' if injection.point in TORQUE_POINTS else unit}"
        return f"expected a magnitude that keeps the joint inside them: at most {shown} for this {injection.pattern}"
    pinned = on & ((np.abs(path - LOWER[j]) < 1e-9) | (np.abs(path - UPPER[j]) < 1e-9))
    t = commands.time[pinned]
    where = f"from t = {t[0]:.3f} s to {t[-1]:.3f} s" if t.size else "in the injected span"
    side = "lower" if pinned.any() and abs(path[np.argmax(pinned)] - LOWER[j]) < 1e-9 else "upper"
    inward = "+" if side == "lower" else "-"
    two_sided = "noise goes both ways, so no noise magnitude fits" if injection.pattern == "noise" else \
        "no magnitude of this sign fits"
    return (f"the commands hold the joint at its {side} software limit at times {where} (the set point "
            f"saturated there), and {two_sided}: inject on a stretch where the joint has room (a later onset, or "
            f"another part of the commands), or a step or ramp of sign {inward}, which moves it inside")
