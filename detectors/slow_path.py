"""The slow path: a session-scale consistency test between cable creep and a tool-motor pair.

Per chunk of a session (an hour by default, any equal length allowed) two means are taken:
e1 = mean(external encoder J1 - reported J1) (rad) and d = mean(mpos[roll] - mpos[jaw_1])
(motor rad; twin joints 3 and 5 are the log's gold indices 4 and 6, the tool-motor pair whose
difference is stable in motion and moves with cable stretch). ``SlowPath`` fits e1 = a d + b by
least squares on the first ``n_fit`` chunks, freezes a and b, and tests the later chunks with
statistic = max |e1 - (a d + b)| over them (rad; ``SlowPathResult.statistic_deg`` in degrees).
An attacker who writes a drift to reported J1 moves e1 without moving d; the adaptive attacker
also writes Delta d = rho Delta e1 / a to d and evades the test as rho -> 1.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Self

import numpy as np

from detectors.base import SessionDetector
from detectors.chunks import ChunkPoints
from twin.telemetry import TOOL_PAIR, Telemetry, creep_feature, pair_feature

#: Twin joints whose motors form the pair of the consistency test (twin.telemetry.TOOL_PAIR).
PAIR: tuple[int, int] = TOOL_PAIR
#: Default chunk length, s.
CHUNK_S = 3600.0


def chunk_points(tel: Telemetry, chunk_s: float = CHUNK_S, session: int | str = 0) -> ChunkPoints:
    """Chunk means of ``tel`` over consecutive chunks of ``chunk_s`` s from its first sample.

    Only whole chunks are kept (a trailing partial chunk is dropped, so every point averages
    the same span).
    """
    if not chunk_s > 0:
        raise ValueError(f"chunk length must be > 0 s, got {chunk_s}")
    dt = 1.0 / tel.rate_hz
    # rows resampled from the 1 kHz stream carry their ticks' stamps, up to 1 ms before the
    # logging instant: a chunk counts as whole if its last row is within 1.5 row periods of its end
    n_chunks = int(np.floor((tel.time[-1] - tel.time[0] + 1.5 * dt) / chunk_s + 1e-9))
    if n_chunks < 1:
        raise ValueError(f"telemetry of {tel.time[-1] - tel.time[0] + dt:.6g} s holds no whole chunk of {chunk_s:g} s")
    k = np.floor((tel.time - tel.time[0]) / chunk_s + 1e-9).astype(np.int64)
    keep = k < n_chunks
    e1, d = creep_feature(tel), pair_feature(tel)
    counts = np.bincount(k[keep], minlength=n_chunks)
    return ChunkPoints(
        t_start=tel.time[0] + chunk_s * np.arange(n_chunks),
        e1=np.bincount(k[keep], weights=e1[keep], minlength=n_chunks) / counts,
        d=np.bincount(k[keep], weights=d[keep], minlength=n_chunks) / counts,
        session=session,
    )


@dataclass(frozen=True)
class SlowPathConfig:
    """``n_fit`` calibration chunks; ``threshold`` (rad) fixed from clean sessions
    (threshold_from_clean), or None to use ``sd_factor`` x the fit's residual SD."""

    n_fit: int = 3
    threshold: float | None = None
    sd_factor: float = 5.0

    def __post_init__(self) -> None:
        if self.n_fit < 3:
            raise ValueError(f"SlowPathConfig.n_fit must be >= 3 (two parameters and a residual), got {self.n_fit}")
        if self.threshold is not None and not self.threshold > 0:
            raise ValueError(f"SlowPathConfig.threshold must be > 0 rad or None, got {self.threshold}")
        if not self.sd_factor > 0:
            raise ValueError(f"SlowPathConfig.sd_factor must be > 0, got {self.sd_factor}")


@dataclass(frozen=True)
class SlowPathResult:
    """The test of a session's later chunks: residuals (rad), statistic (rad), threshold, alarm."""

    residuals: np.ndarray
    statistic: float
    threshold: float
    alarm: bool

    @property
    def statistic_deg(self) -> float:
        """The statistic in degrees."""
        return float(np.degrees(self.statistic))


class SlowPath(SessionDetector):
    """e1 = a d + b on the first chunks, frozen; alarm when a later chunk leaves the line.

    Fitted: ``slope_`` a (rad of e1 per motor rad of d), ``intercept_`` b (rad),
    ``residual_sd_`` (rad, n_fit - 2 degrees of freedom), ``threshold_`` (rad).
    """

    config_type = SlowPathConfig

    def fit(self, points: ChunkPoints) -> Self:
        """Least squares on the first ``n_fit`` chunks of ``points``."""
        n = self.config.n_fit
        if len(points) < n:
            raise ValueError(f"SlowPath.fit: {len(points)} chunks, {n} needed to fit")
        d, e1 = points.d[:n], points.e1[:n]
        if np.ptp(d) == 0:
            raise ValueError("SlowPath.fit: d does not vary over the calibration chunks; the slope is not identifiable")
        (a, b), *_ = np.linalg.lstsq(np.column_stack([d, np.ones(n)]), e1, rcond=None)
        self.slope_, self.intercept_ = float(a), float(b)
        self.residual_sd_ = float(np.sqrt(np.sum((e1 - a * d - b) ** 2) / (n - 2)))
        fixed = self.config.threshold
        self.threshold_ = fixed if fixed is not None else self.config.sd_factor * self.residual_sd_
        self.fitted_ = True
        return self

    def residuals(self, points: ChunkPoints) -> np.ndarray:
        """e1 - (a d + b) of the chunks after the calibration chunks, rad."""
        self._check_fitted()
        later = slice(self.config.n_fit, None)
        return points.e1[later] - (self.slope_ * points.d[later] + self.intercept_)

    def statistic(self, points: ChunkPoints) -> float:
        """max |e1 - (a d + b)| over the later chunks, rad (0 when there are none)."""
        r = self.residuals(points)
        return float(np.abs(r).max()) if len(r) else 0.0

    def alarm(self, points: ChunkPoints) -> bool:
        """Whether the statistic exceeds the threshold."""
        return self.statistic(points) > self.threshold_

    def test(self, points: ChunkPoints) -> SlowPathResult:
        """Residuals, statistic, threshold and alarm of the later chunks."""
        stat = self.statistic(points)
        return SlowPathResult(self.residuals(points), stat, self.threshold_, stat > self.threshold_)


def threshold_from_clean(clean_statistics: np.ndarray, margin: float = 1.0) -> float:
    """A slow-path threshold (rad) from the statistics of clean sessions: their max x ``margin``."""
    s = np.asarray(clean_statistics, float)
    if len(s) == 0 or not np.isfinite(s).all() or margin <= 0:
        raise ValueError("threshold_from_clean: need finite clean statistics and a margin > 0")
    return float(s.max() * margin)


def linear_drift(points: ChunkPoints, total: float, start_chunk: int) -> np.ndarray:
    """A drift of e1 per chunk (rad): zero before ``start_chunk``, then growing linearly to
    ``total`` at the last chunk (an observation-path attack slower than any window sees)."""
    k = len(points)
    if not 0 <= start_chunk < k:
        raise ValueError(f"start_chunk must be in 0..{k - 1}, got {start_chunk}")
    steps = np.arange(k) - start_chunk + 1
    return np.where(steps > 0, total * steps / (k - start_chunk), 0.0)


def _check_attacker(rho: float, slope: float) -> None:
    if not 0 <= rho <= 1:
        raise ValueError(f"fidelity rho must be in [0, 1], got {rho}")
    if slope == 0:
        raise ValueError("the attacker's slope estimate must be non-zero")


def adaptive_attack(points: ChunkPoints, delta_e1: np.ndarray, slope: float, rho: float) -> ChunkPoints:
    """Chunk points after an attacker writes a drift to reported J1 and compensates d.

    Writing -delta_e1 to reported J1 moves e1 = encoder - reported by +delta_e1 (rad per chunk);
    with fidelity rho in [0, 1] the attacker also writes Delta d = rho delta_e1 / ``slope`` (its
    estimate of a) to the pair difference. rho = 0 is the plain drift; rho = 1 with the true a
    leaves the residual unchanged.
    """
    _check_attacker(rho, slope)
    delta = np.asarray(delta_e1, float)
    if delta.shape != (len(points),):
        raise ValueError(f"delta_e1 must have one value per chunk ({len(points)}), got {delta.shape}")
    return replace(points, e1=points.e1 + delta, d=points.d + rho * delta / slope)


def adaptive_attack_telemetry(tel: Telemetry, delta_e1: np.ndarray, slope: float, rho: float) -> Telemetry:
    """The same attack on telemetry: reported J1 -= delta_e1 (rad, per sample) and the roll
    motor's reported position += rho delta_e1 / slope (motor rad), so d moves by that much."""
    _check_attacker(rho, slope)
    delta = np.asarray(delta_e1, float)
    if delta.shape != (len(tel),):
        raise ValueError(f"delta_e1 must have one value per sample ({len(tel)}), got {delta.shape}")
    jpos, mpos = tel.jpos.copy(), tel.mpos.copy()
    jpos[:, 0] -= delta
    mpos[:, PAIR[0]] += rho * delta / slope
    return replace(tel, jpos=jpos, mpos=mpos)
