"""The time base, in one place: log rows -> detector frames -> windows -> decisions per hour.

Definitions (docs/design.md, "Time base"):

- A log's **row rate** is a property of that log, read from its timestamps (``row_rate``); it is
  never assumed. The twin's own default row rate is a parameter of the twin
  (``twin.params.TwinParams.log_rate_hz``), recorded in its parameter file with its source.
- **Frames** are every ``DECIMATION``-th row of a log (the paper's log -> detector step: plain
  subsampling, no anti-alias filter). Every frame count (lead, rise, window, stride) is a count
  of rows or of frames of the log it was measured on; it is a time only through that log's rate.
- A **window** is ``WINDOW_FRAMES`` frames; a monitor scoring non-overlapping windows makes
  ``decisions_per_hour(rate)`` decisions per procedure hour.
- Physics (lags, bandwidths, friction) is fitted in seconds, on time-domain evidence.

The paper took its logs to be 660 rows/s (so "132 Hz" frames and 227 ms windows); the recorder
that wrote the public logs throttles to 100 messages/s (facts section 7). Nothing here depends
on either number: both are just rates a log may have.
"""

from __future__ import annotations

import numpy as np

#: Control ticks per second: the RAVEN control loop and the twin's telemetry run at 1 kHz (one row
#: per tick before a log's own row rate; twin.params.TICK is its period, 1 / TICKS_PER_S s).
TICKS_PER_S = 1000
#: s, the control period (one 1 kHz tick); twin.params re-exports it for the control path
TICK = 1.0 / TICKS_PER_S
#: ms per s: the one home of the second-to-millisecond factor (periods and latencies shown in ms).
MS_PER_S = 1000.0
#: Log rows per detector frame: the paper decimates its logs by 5 (plain subsampling).
DECIMATION = 5
#: Frames per detector window (the paper's 30).
WINDOW_FRAMES = 30
#: Log rows per detector window: WINDOW_FRAMES frames of DECIMATION rows (the stride of non-overlapping windows).
WINDOW_ROWS = WINDOW_FRAMES * DECIMATION
#: Log rows a window spans, its first frame's row to its last's, inclusive: (WINDOW_FRAMES - 1) x DECIMATION + 1.
WINDOW_SPAN_ROWS = (WINDOW_FRAMES - 1) * DECIMATION + 1


def ticks(seconds: float) -> int:
    """The whole number of control ticks nearest to ``seconds`` (s)."""
    return int(round(seconds * TICKS_PER_S))


def seconds(n: int | np.ndarray) -> float | np.ndarray:
    """The time (s) of ``n`` control ticks: n / TICKS_PER_S, the correctly rounded quotient (not n * TICK)."""
    return n / TICKS_PER_S


def check_log_rate(rate_hz: float, what: str = "log rate") -> float:
    """``rate_hz`` as a float, if it is rows per second in (0, TICKS_PER_S] (the 1 kHz telemetry is
    the fastest a log can be); ValueError naming ``what`` otherwise."""
    r = float(rate_hz)
    if not (np.isfinite(r) and 0 < r <= TICKS_PER_S):
        raise ValueError(f"{what} must be rows per second in (0, {TICKS_PER_S}] (the telemetry is 1 kHz), got {rate_hz}")
    return r


def twin_log_rate(own_hz: float, rate_hz: float | None = None, what: str = "log rate") -> float:
    """Rows per second of a log the twin writes: ``rate_hz`` if given, else the twin's own
    (``own_hz``: twin.params.TwinParams.log_rate_hz), checked by ``check_log_rate``."""
    return check_log_rate(own_hz if rate_hz is None else rate_hz, what)


def row_rate(time: np.ndarray) -> float:
    """Mean rows per second of a log whose row timestamps (s) are ``time``: (n - 1) / span."""
    t = np.asarray(time, float)
    if t.ndim != 1 or len(t) < 2:
        raise ValueError("a log with fewer than two rows has no row rate")
    span = float(t[-1] - t[0])
    if not np.isfinite(span) or span <= 0:
        raise ValueError(f"a log's timestamps must increase to give a row rate (first {t[0]!r}, last {t[-1]!r} s)")
    return (len(t) - 1) / span


def _check_rate(row_rate_hz: float) -> float:
    r = float(row_rate_hz)
    if not np.isfinite(r) or r <= 0:
        raise ValueError(f"row rate must be a positive number of rows per second, got {row_rate_hz!r}")
    return r


def frame_rate(row_rate_hz: float) -> float:
    """Detector frames per second of a log at ``row_rate_hz`` rows per second."""
    return _check_rate(row_rate_hz) / DECIMATION


def window_seconds(row_rate_hz: float) -> float:
    """Duration (s) of one detector window of a log at ``row_rate_hz`` rows per second."""
    return WINDOW_FRAMES / frame_rate(row_rate_hz)


def decisions_per_hour(row_rate_hz: float) -> float:
    """Decisions per procedure hour of a monitor scoring non-overlapping windows of a log at
    ``row_rate_hz`` rows per second: rate x 3600 / (WINDOW_FRAMES x DECIMATION)."""
    return 3600.0 / window_seconds(row_rate_hz)


#: Relative spread of row rates that still counts as one rate (the stamp jitter of real logs).
RATE_SPREAD = 0.01


def common_rate(rates: list[float] | tuple[float, ...] | np.ndarray, what: str) -> float:
    """The one row rate (rows/s) of logs read together; different rates are an error, because
    windows, lags and decisions per hour are counted in rows."""
    r = np.asarray(rates, float)
    if len(r) == 0:
        raise ValueError(f"{what}: no logs")
    if r.max() - r.min() > RATE_SPREAD * r.max():
        raise ValueError(f"{what}: logs at different row rates ({', '.join(f'{x:.2f}' for x in r)} rows/s); "
                         "read logs of one rate together")
    return float(r.mean())
