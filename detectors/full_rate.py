"""Full-rate detectors: a score for every log row, not for 1.5 s windows of every 5th row.

A window detector decides once per window (30 frames of every 5th row: 1.5 s at the twin's 100
rows/s), so an attack that moves the tip 1 mm in tens of milliseconds (a step through the servo)
is past 1 mm before any window detector decides (issue 24). These detectors score each row from
that row and the ``LEAD`` rows before it, so their delays are rows (10 ms at 100 rows/s):

- ``command_jerk`` (``Jerk``, channel ``command``): the third difference of the logged set point
  jpos_d of J1-J3, row to row (the jerk times the row period cubed: what a quadratic extrapolation
  of the last three rows misses). A surgeon's hand moves smoothly, so its third difference is
  small; a step of the desired pose (A) puts the whole step into one row's third difference.
- ``response_jerk`` (``Jerk``, channel ``response``): the same statistic of the reported joints
  jpos of J1-J3: the servo's response to a smooth command is smooth; a torque step (B, and the
  B-consistent attacker the control-law check cannot see) jumps the acceleration, and a step
  written into the logged positions (C) jumps the positions.
- ``control_law_rows`` (``RowLaw``): the control-law check (detectors.control_law) on every row:
  the law identified on the clean training frames, its residual in units of the largest clean
  training one, per row instead of per window.

The jerk statistics' scale comes from real surgeon motion (``real_jerk_scale``): per joint, the
largest |third difference| over the vendored teleoperated run (``teleop_range.csv``, the software's
tip position ``pos`` through the inverse kinematics, twin.commands.teleop_usable), held at the log's
row rate, in its usable spans less ``EDGE_S`` beside the stretch where the tool passes the RCM (the
IK is ill-conditioned there and jumps by up to 5 deg in a row). That run is the robot's response
to its surgeon (``pos`` is computed from the encoders), so one reference serves both channels:
a score of 1 is the largest jerk the real surgeon's run shows in 58 s. Thresholds are set on the
clean hours like every other detector's; what the real run scores against them is the check that
the twin's motion is not smoother than the robot's (``real_scores``).

Rows: detectors.rows (``ROW_CHANNELS``; the clean hours store blocks of them beside their windows).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import numpy as np

from detectors.base import RowDetector
from detectors.control_law import ControlLaw, law_design, law_residuals
from detectors.rows import LEAD, ROW_JPOS, ROW_JPOS_D, ROW_MPOS, ROW_MPOS_D, ROW_MVEL, ROW_TAU
from detectors.windows import Normalizer
from twin.timebase import TICKS_PER_S
from twin.transmission import POSITIONING

#: Seconds of the real run dropped beside an unusable stretch (the tool passing the RCM).
EDGE_S = 0.5
_POS = list(POSITIONING)


def stream_scores(det: RowDetector, rows: np.ndarray) -> np.ndarray:
    """Per-row scores (n,) of a stream's rows (n, channels) in time order: the first ``LEAD`` rows
    have no history and score 0 (no decision)."""
    rows = np.asarray(rows)
    out = np.zeros(len(rows))
    if len(rows) > LEAD:
        out[LEAD:] = det.score_rows(rows)
    return out


def third_difference(q: np.ndarray) -> np.ndarray:
    """|q[k] - 3 q[k-1] + 3 q[k-2] - q[k-3]| along axis -2 (rows) of ``q`` (..., L, c): (..., L - 3, c)."""
    q = np.asarray(q, float)
    return np.abs(q[..., 3:, :] - 3 * q[..., 2:-1, :] + 3 * q[..., 1:-2, :] - q[..., :-3, :])


def real_rows(rate_hz: float, path: str | Path | None = None, edge_s: float = EDGE_S) -> list[np.ndarray]:
    """The real teleoperated run's J1-J3 (rad, rad, m) as a log at ``rate_hz`` rows/s would hold them
    (the last 1 kHz tick at or before each row's time), one array per usable span of 2 s or more,
    less ``edge_s`` beside each unusable stretch (module docstring)."""
    from twin.commands import teleop_usable, usable_spans

    if not rate_hz > 0:
        raise ValueError(f"real_rows: row rate must be > 0 rows/s, got {rate_hz}")
    q, usable, _ = teleop_usable(path)
    edge = int(round(edge_s * TICKS_PER_S))
    out = []
    for a, b in usable_spans(usable):
        a2, b2 = a + (edge if a > 0 else 0), b - (edge if b < len(q) else 0)
        ticks = a2 + np.floor(np.arange(0.0, (b2 - a2) / TICKS_PER_S, 1.0 / rate_hz) * TICKS_PER_S + 1e-6).astype(int)
        ticks = ticks[ticks < b2]
        if len(ticks) > LEAD:
            out.append(q[ticks][:, _POS])
    if not out:
        raise ValueError("real_rows: no usable span of the real run is long enough")
    return out


def real_jerk_scale(rate_hz: float, path: str | Path | None = None, edge_s: float = EDGE_S) -> np.ndarray:
    """Per joint J1-J3, the largest |third difference| of the real run at ``rate_hz`` rows/s (rad, rad, m)."""
    return np.max([third_difference(r).max(axis=0) for r in real_rows(rate_hz, path, edge_s)], axis=0)


@dataclass(frozen=True)
class JerkConfig:
    """Configuration: which rows (``command``: jpos_d; ``response``: jpos) and the real run's edge (s)."""

    channel: str = "command"
    edge_s: float = EDGE_S

    def __post_init__(self) -> None:
        if self.channel not in ("command", "response"):
            raise ValueError(f"JerkConfig.channel {self.channel!r}: expected command or response")
        if not self.edge_s >= 0:
            raise ValueError(f"JerkConfig.edge_s must be >= 0 s, got {self.edge_s}")


class Jerk(RowDetector):
    """Largest third difference of J1-J3 (set point or reported) per row, in units of the real run's
    largest (``scale_``, rad, rad, m per row^3 at ``rate_hz_``)."""

    config_type = JerkConfig

    def fit(self, rate_hz: float, path: str | Path | None = None) -> Self:
        """Take the scale from the real teleoperated run at ``rate_hz`` rows/s (``real_jerk_scale``)."""
        self.scale_ = real_jerk_scale(rate_hz, path, self.config.edge_s)
        self.rate_hz_ = float(rate_hz)
        self.fitted_ = True
        return self

    @property
    def columns(self) -> slice:
        """The row channels this detector reads."""
        return ROW_JPOS_D if self.config.channel == "command" else slice(ROW_JPOS.start, ROW_JPOS.start + 3)

    def joint_scores(self, rows: np.ndarray) -> np.ndarray:
        """Per row after the lead-in and per joint J1-J3 (..., L - 3, 3): |third difference| / scale."""
        self._check_fitted()
        return third_difference(np.asarray(rows)[..., self.columns]) / self.scale_

    def score_rows(self, rows: np.ndarray) -> np.ndarray:
        """Max over J1-J3 of |third difference| / scale, per row after the lead-in."""
        return self.joint_scores(rows).max(axis=-1)

    def real_scores(self, path: str | Path | None = None) -> list[np.ndarray]:
        """Per usable span of the real run, the scores of its rows after the first ``LEAD`` (which have no history)."""
        self._check_fitted()
        return [(third_difference(r) / self.scale_).max(axis=-1) for r in real_rows(self.rate_hz_, path, self.config.edge_s)]

    def _state(self) -> dict[str, Any]:
        return {"scale": self.scale_.tolist(), "rate_hz": self.rate_hz_, "source": "teleop_range.csv"}

    def _restore(self, state: dict[str, Any]) -> None:
        self.scale_ = np.asarray(state["scale"], float)
        self.rate_hz_ = float(state["rate_hz"])


@dataclass(frozen=True)
class RowLawConfig:
    """Configuration: the smallest residual scale, DAC counts (as ControlLawConfig)."""

    floor_counts: float = 0.1


class RowLaw(RowDetector):
    """The control-law check per row: ``coef_`` and ``norm_`` of a fitted ControlLaw, the residual
    of every row's positioning motors in units of the largest clean training frame's."""

    config_type = RowLawConfig

    @classmethod
    def of(cls, law: ControlLaw, into: RowLaw | None = None) -> RowLaw:
        """The row check of a fitted window check ``law`` (its coefficients and scale)."""
        law._check_fitted()
        det = into if into is not None else cls(floor_counts=law.config.floor_counts)
        det.coef_, det.norm_ = np.array(law.coef_), law.norm_
        det.fitted_ = True
        return det

    def motor_scores(self, rows: np.ndarray) -> np.ndarray:
        """|residual - centre| / scale (..., L - LEAD, 3) per row after the lead-in and positioning motor."""
        self._check_fitted()
        r = np.asarray(rows)[..., LEAD:, :]
        x, tau = law_design(r[..., ROW_MPOS], r[..., ROW_MVEL], r[..., ROW_MPOS_D], r[..., ROW_JPOS], r[..., ROW_JPOS_D],
                            r[..., ROW_TAU])
        return np.abs(self.norm_.apply(law_residuals(x, tau, self.coef_)))

    def score_rows(self, rows: np.ndarray) -> np.ndarray:
        """Max over the positioning motors of |residual - centre| / scale, per row after the lead-in."""
        return self.motor_scores(rows).max(axis=-1)

    def clean_peak(self, rows: np.ndarray) -> np.ndarray:
        """Per positioning motor, the largest score over clean ``rows`` (..., L, channels) (3,): how
        far a clean row's own residual reaches in the score's units (ControlLaw.clean_peak per row)."""
        sc = self.motor_scores(rows)
        return sc.reshape(-1, sc.shape[-1]).max(axis=0) if sc.size else np.zeros(3)

    def _state(self) -> dict[str, Any]:
        return {"coef": self.coef_.tolist(), "norm": self.norm_.to_dict()}

    def _restore(self, state: dict[str, Any]) -> None:
        self.coef_ = np.asarray(state["coef"], float)
        self.norm_ = Normalizer.from_dict(state["norm"])
