"""Telemetry: what the RAVEN software publishes, in SI units, and its resampling.

``Telemetry`` is the one type shared by the twin, the log reader and the detectors. Joint
arrays are (n, 7) in the twin's joint order (twin.transmission.JOINTS): rad, insertion m.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from twin.timebase import row_rate
from twin.transmission import N_JOINTS


@dataclass(frozen=True)
class Telemetry:
    """One arm's telemetry; every array has the same first dimension n.

    time s; jpos, jpos_d reported and desired joints (rad, m); mpos, mpos_d motor angles
    (rad); mvel motor velocity (rad/s); jvel joint velocity (rad/s, m/s); tau commanded
    capstan torque (Nm); dac DAC counts; enc external encoders J1, J2 (rad) and J3 (m);
    tip the end effector in frame 0 as the software reports it (the log's ``pos`` field: FK of
    the encoder-derived joints, before an observation-path injection edits jpos), m. The true
    simulated tip lives with the raw run (twin.replay.RawRun.q_link).
    """

    time: np.ndarray
    jpos: np.ndarray
    jpos_d: np.ndarray
    mpos: np.ndarray
    mpos_d: np.ndarray
    mvel: np.ndarray
    jvel: np.ndarray
    tau: np.ndarray
    dac: np.ndarray
    enc: np.ndarray
    tip: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.time)
        widths = {"enc": 3, "tip": 3, "time": None}
        for f in fields(self):
            arr = getattr(self, f.name)
            want = widths.get(f.name, N_JOINTS)
            shape = (n,) if want is None else (n, want)
            if np.shape(arr) != shape:
                raise ValueError(f"telemetry field {f.name}: expected shape {shape}, got {np.shape(arr)}")
        if n > 1 and np.any(np.diff(self.time) <= 0):
            row = int(np.argmax(np.diff(self.time) <= 0)) + 1
            raise ValueError(f"telemetry time does not increase at sample {row}")

    def __len__(self) -> int:
        return len(self.time)

    @property
    def rate_hz(self) -> float:
        """Mean sample (row) rate from the timestamps, Hz: the one reading of twin.timebase.row_rate."""
        if len(self.time) < 2:
            raise ValueError("telemetry with fewer than two samples has no rate")
        return row_rate(self.time)

    def take(self, index: np.ndarray | slice) -> Telemetry:
        """The samples at ``index`` (an index array or slice)."""
        return replace(self, **{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def decimate(self, factor: int) -> Telemetry:
        """Every ``factor``-th sample, no anti-alias filter (the paper's log -> detector-frame step,
        twin.timebase.DECIMATION)."""
        if factor < 1:
            raise ValueError(f"decimation factor must be >= 1, got {factor}")
        return self.take(slice(0, None, factor))


#: Twin joint indices of the tool-motor pair whose position difference the slow path watches
#: (roll and jaw 1: gold-array indices 4 and 6, facts section 6).
TOOL_PAIR: tuple[int, int] = (3, 5)


def creep_feature(tel: Telemetry) -> np.ndarray:
    """e1 per row: external encoder J1 minus reported J1 (rad), the cable creep the slow path watches."""
    return tel.enc[:, 0] - tel.jpos[:, 0]


def pair_feature(tel: Telemetry) -> np.ndarray:
    """d per row: mpos[roll] - mpos[jaw_1] (motor rad; the tool-motor pair ``TOOL_PAIR``)."""
    return tel.mpos[:, TOOL_PAIR[0]] - tel.mpos[:, TOOL_PAIR[1]]


def resample_hold(tel: Telemetry, rate_hz: float, origin: float | None = None) -> Telemetry:
    """Resample to ``rate_hz`` like a logger subscribing to the 1 kHz stream: at each logging
    instant ``origin + k / rate_hz`` (default origin: the first sample) the row is the latest
    published sample, with that sample's own timestamp, as a logger writes a message's stamp.

    A rate that does not divide 1 kHz gives rows 1 or 2 ms apart in a repeating pattern (e.g. 33
    rows at 660 Hz), ``rate_hz`` per second on average. The twin's own rate is
    ``TwinParams.log_rate_hz``. Consecutive pieces of one stream resampled with the same origin
    join into one log.
    """
    if not np.isfinite(rate_hz) or rate_hz <= 0 or rate_hz > tel.rate_hz * (1 + 1e-9):
        raise ValueError(f"log rate must be in (0, {tel.rate_hz:.6g}] Hz, got {rate_hz}")
    origin = tel.time[0] if origin is None else origin
    # The piece owns the instants from its first sample up to (not including) the sample that
    # would follow its last: consecutive pieces cut anywhere share no instant and miss none.
    t_next = tel.time[-1] + 1.0 / tel.rate_hz
    k0 = int(np.ceil((tel.time[0] - origin) * rate_hz - 1e-6))
    k1 = int(np.ceil((t_next - origin) * rate_hz - 1e-6)) - 1
    t = origin + np.arange(k0, k1 + 1) / rate_hz
    idx = np.clip(np.searchsorted(tel.time, t + 1e-9, side="right") - 1, 0, len(tel) - 1)
    return tel.take(idx)
