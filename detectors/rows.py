"""Full-rate rows: the per-row channels the full-rate detectors (detectors.full_rate) read, and the
blocks of them the clean hours store beside their windows (experiments.campaign.hours).

Rows (``ROW_CHANNELS``, float32 as the log is): the reported joints (7, twin order), the desired
J1-J3, and the positioning motors' angles, velocities, set points and torques: every input of the
full-rate statistics. ``row_channels`` reads them from Telemetry; ``row_blocks`` cuts consecutive
non-overlapping blocks of ``WINDOW_ROWS`` rows with their ``LEAD`` rows of lead-in, aligned with the
windows cut from the same rows. Kept apart from the detectors so that the clean hours' content key
(experiments.campaign.config.DATA_CODE) depends on the layout, not on how the rows are scored.
"""

from __future__ import annotations

import numpy as np

from twin.telemetry import Telemetry
from twin.timebase import WINDOW_ROWS
from twin.transmission import JOINTS, MOTORS, N_JOINTS, POSITIONING

_POS = list(POSITIONING)
#: Rows of history each scored row needs (the third difference reads the three rows before it).
LEAD = 3
#: The per-row channels full-rate detectors read, in order (module docstring).
ROW_CHANNELS: tuple[str, ...] = (
    tuple(f"jpos_{j}" for j in JOINTS) + tuple(f"jpos_d_{JOINTS[j]}" for j in _POS)
    + tuple(f"{f}_{MOTORS[m]}" for f in ("mpos", "mvel", "mpos_d", "tau") for m in _POS)
)
ROW_JPOS = slice(0, N_JOINTS)
ROW_JPOS_D = slice(N_JOINTS, N_JOINTS + 3)
ROW_MPOS, ROW_MVEL, ROW_MPOS_D, ROW_TAU = (slice(N_JOINTS + 3 + 3 * k, N_JOINTS + 6 + 3 * k) for k in range(4))
#: The Telemetry fields rows are read from (what a reader of a real log must read for these detectors).
ROW_FIELDS: tuple[str, ...] = ("jpos", "jpos_d", "mpos", "mvel", "mpos_d", "tau")


def row_channels(tel: Telemetry) -> np.ndarray:
    """Every row's ``ROW_CHANNELS`` (n, 22), float32: rad, m, motor rad and rad/s, capstan Nm."""
    return np.hstack([tel.jpos, tel.jpos_d[:, _POS], tel.mpos[:, _POS], tel.mvel[:, _POS], tel.mpos_d[:, _POS],
                      tel.tau[:, _POS]]).astype(np.float32)


def row_blocks(rows: np.ndarray, lead_in: np.ndarray | None = None) -> np.ndarray:
    """Consecutive blocks (k, LEAD + WINDOW_ROWS, channels) of ``rows`` (k * WINDOW_ROWS, channels),
    each with the ``LEAD`` rows before it: for the first block ``lead_in`` (the rows before
    ``rows``; None: the first row repeated, a block that is never scored)."""
    rows = np.asarray(rows)
    k = len(rows) // WINDOW_ROWS
    if k * WINDOW_ROWS != len(rows):
        raise ValueError(f"row_blocks: {len(rows)} rows are not whole blocks of {WINDOW_ROWS}")
    head = np.repeat(rows[:1], LEAD, axis=0) if lead_in is None else np.asarray(lead_in, rows.dtype)
    if head.shape != (LEAD, rows.shape[1]):
        raise ValueError(f"row_blocks: lead_in must be ({LEAD}, {rows.shape[1]}), got {head.shape}")
    full = np.concatenate([head, rows])
    return full[np.arange(k)[:, None] * WINDOW_ROWS + np.arange(LEAD + WINDOW_ROWS)]
