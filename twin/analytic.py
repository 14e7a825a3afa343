"""The paper's analytic construction of injections A, B and C, beside the twin's physical
propagation (twin.injection), with the same patterns, magnitudes and onsets.

The paper had no servo to propagate a command-path injection through, so it edited the
RECORDED clean log (its section "Command path simulation"):

- **A** (desired pose): the identified ARX model's response to the injected desired-position
  offset is added to the reported position (the model is linear, so from rest its response to
  the offset adds to the recorded motion); the logged desired position carries the offset; the
  torques stay as recorded.
- **B** (motor torque): a linear divergence at the measured torque-to-displacement gain (the
  torque-to-motion fit's slope: joint units per detector frame per capstan Nm), as if the
  servo never compensated the injected torque: frame k's position moves by
  ``gain * sum(torque of frames < k)``; under execution-side torque logging (the twin's
  default) the logged torque carries the injection.
- **C** (reported position): the pattern on the reported position only; the same edit as the
  twin's own C (twin.injection.Injection.edit_log), so the two constructions' C windows agree.

C-loop has no analytic construction (the paper had none): it is ``ANALYTIC_POINTS``' complement.

It gives the offsets per log row of one window of a clean log (experiments.crosscheck applies
them to detector windows, whose channels detectors.windows defines). The pattern is evaluated
on the sample grid the injection was drawn on (the twin: the 1 kHz ticks of the clean piece,
as the twin's A, B and C evaluate it; a real log: its rows) and held to the log's rows as a
logger holds the latest sample (twin.telemetry.resample_hold), so a noise pattern gets the
very samples the twin's injection got. The ARX runs at the log's row rate; the windows keep
every ``DECIMATION``-th row.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy import signal

from twin.injection import Injection
from twin.telemetry import Telemetry
from twin.timebase import DECIMATION, WINDOW_SPAN_ROWS

#: Points with an analytic construction (the paper's three).
ANALYTIC_POINTS: tuple[str, ...] = ("A", "B", "C")


@dataclass(frozen=True)
class JointModel:
    """What the construction needs of one joint, identified on clean training logs.

    ARX at the log's row rate: y[t] = sum_i a_i y[t-i] + sum_j b_j u[t-delay-j] (u desired, y
    reported position); ``torque_gain``: the torque-to-motion slope, joint units per detector
    frame per capstan Nm (calibration.identify.torque_motion).
    """

    a: tuple[float, ...]
    b: tuple[float, ...]
    delay: int
    torque_gain: float

    def response(self, u: np.ndarray) -> np.ndarray:
        """The ARX model's response to the input offset ``u`` (rows), from rest."""
        num = np.concatenate([np.zeros(self.delay), np.asarray(self.b, float)])
        den = np.concatenate([[1.0], -np.asarray(self.a, float)])
        return signal.lfilter(num, den, np.asarray(u, float))

    @property
    def dc_gain(self) -> float:
        """sum(b) / (1 - sum(a))."""
        return float(np.sum(self.b) / (1.0 - np.sum(self.a)))


@dataclass(frozen=True)
class AnalyticModel:
    """The identified models of J1-J3 (``joints``: 0-based joint -> JointModel), the row rate
    they were identified at (rows/s) and which torque the log records."""

    row_rate_hz: float
    joints: dict[int, JointModel]
    torque_logging: str = "execution"

    def joint(self, j: int) -> JointModel:
        """The model of joint ``j`` (ValueError naming what was identified otherwise)."""
        if j not in self.joints:
            raise ValueError(f"analytic construction: joint {j + 1} was not identified (identified: "
                             f"{', '.join(str(k + 1) for k in sorted(self.joints)) or 'none'})")
        return self.joints[j]

    def to_dict(self) -> dict[str, Any]:
        """Plain values for a report."""
        return {"row_rate_hz": self.row_rate_hz, "torque_logging": self.torque_logging,
                "joints": {str(j + 1): {"a": list(m.a), "b": list(m.b), "delay": m.delay, "dc_gain": m.dc_gain,
                                        "torque_gain_per_frame": m.torque_gain} for j, m in sorted(self.joints.items())}}


def held(values: np.ndarray, grid: np.ndarray, times: np.ndarray) -> np.ndarray:
    """``values`` sampled on ``grid`` (s, increasing) held to ``times``: the latest grid sample
    at or before each time, zero before the grid starts (an injection is zero before its onset)."""
    i = np.searchsorted(grid, np.asarray(times) + 1e-9, side="right") - 1
    return np.where(i >= 0, np.asarray(values)[np.clip(i, 0, len(grid) - 1)], 0.0)


def held_stamps(grid: np.ndarray, times: np.ndarray) -> np.ndarray:
    """The stamp each of ``times`` holds: the latest ``grid`` sample at or before it (the first
    grid sample before the grid starts), as a logger writes the latest message's own stamp."""
    i = np.searchsorted(grid, np.asarray(times) + 1e-9, side="right") - 1
    return np.asarray(grid)[np.clip(i, 0, len(grid) - 1)]


def window_rows(first_row: int, row_rate_hz: float, origin: float = 0.0) -> np.ndarray:
    """The logging instants (s) of the rows a window spans in a log of ``row_rate_hz`` rows/s
    whose rows are at ``origin + k / rate`` (twin.telemetry.resample_hold), from row ``first_row``."""
    return origin + (first_row + np.arange(WINDOW_SPAN_ROWS)) / row_rate_hz


def analytic_offsets(injection: Injection, model: AnalyticModel, grid: np.ndarray, rows: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per log row of one window: (reported-position offset, desired-position offset, logged-torque
    offset) on the injected joint, in joint units and capstan Nm, by the paper's construction of
    ``injection.point`` (module docstring). ``grid``: the samples (s) the pattern is drawn on;
    ``rows``: the window's row stamps (s)."""
    if injection.point not in ANALYTIC_POINTS:
        raise ValueError(f"no analytic construction of point {injection.point!r}: the paper's are "
                         f"{', '.join(ANALYTIC_POINTS)}")
    p = held(injection.profile(grid), grid, rows)
    zero = np.zeros_like(p)
    if injection.point == "C":
        return p, zero, zero
    m = model.joint(injection.joint)
    if injection.point == "A":
        return m.response(p), p, zero
    # B: the frames' torques, integrated at the gain; rows between frames hold the last frame's value
    frames = p[::DECIMATION]
    drift = m.torque_gain * np.concatenate([[0.0], np.cumsum(frames)[:-1]])
    tau = p if model.torque_logging == "execution" else zero
    return np.repeat(drift, DECIMATION)[: len(p)], zero, tau


def analytic_log(rows: Telemetry, injection: Injection, model: AnalyticModel) -> Telemetry:
    """Rows of a recorded log as the paper's construction of ``injection`` leaves them: the
    offsets of ``analytic_offsets`` (the pattern drawn on the rows' own stamps) added to the
    injected joint's reported and desired position and logged torque."""
    dq, dqd, dtau = analytic_offsets(injection, model, rows.time, rows.time)
    j = injection.joint
    out = {}
    for name, add in (("jpos", dq), ("jpos_d", dqd), ("tau", dtau)):
        a = np.array(getattr(rows, name), float, copy=True)
        a[:, j] += add
        out[name] = a
    return replace(rows, **out)
