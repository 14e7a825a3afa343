"""Injections on the command and observation paths, as docs/design.md defines them.

Points: ``A`` adds the pattern to the desired joint position; ``B`` adds a capstan torque to
the motor command after the safety clip; ``C`` adds it to the reported joint position (the
log only); ``C-loop`` also feeds the corrupted position to the controller.
Patterns, with onset t0: ``step`` holds m from t0; ``ramp`` grows linearly from t0 and is m at
``end`` and holds m after it (the paper's ramp is only ever looked at up to the window's end,
where the two agree); ``noise`` adds i.i.d. Gaussian samples from t0, scaled so the RMS over the corrupted
span is exactly m. Magnitudes are in joint units (rad, or m on insertion) for A/C, capstan Nm
for B.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from twin.params import ServoGains
from twin.transmission import JOINTS, N_JOINTS, TRANSMISSION

if TYPE_CHECKING:
    from twin.telemetry import Telemetry

POINTS: tuple[str, ...] = ("A", "B", "C", "C-loop")
#: Points that edit only the log: their physics is the clean run's, so nothing is re-simulated.
LOG_ONLY: tuple[str, ...] = ("C",)
#: Points whose attacked log shows the pattern on the reported joint positions.
OBSERVATION_POINTS: tuple[str, ...] = ("C", "C-loop")
PATTERNS: tuple[str, ...] = ("step", "ramp", "noise")


@dataclass(frozen=True)
class Injection:
    """One injection: where, what shape, which joint (0-based), how big, from when (s)."""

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
        if not 0 <= self.joint < N_JOINTS:
            raise ValueError(f"injection joint {self.joint}: expected 0..{N_JOINTS - 1} ({', '.join(JOINTS)})")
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
        attack writes (twin.trial.telemetry_from_run and the campaign's log-only windows use it)."""
        if self.point not in OBSERVATION_POINTS:
            return tel
        return replace(tel, jpos=tel.jpos + self.joint_offsets(tel.time))

    def joint_offsets(self, time: np.ndarray) -> np.ndarray:
        """The injection as a (n, 7) array: the profile on its joint, zero elsewhere."""
        out = np.zeros((len(time), N_JOINTS))
        out[:, self.joint] = self.profile(time)
        return out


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
