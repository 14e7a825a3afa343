"""``ChunkPoints``: one session's chunk means, the input of the session-scale detectors
(detectors.base.SessionDetector; computed from telemetry by detectors.slow_path.chunk_points)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ChunkPoints:
    """One session's chunk means: t_start (k,) s; e1 (k,) rad; d (k,) motor rad."""

    t_start: np.ndarray
    e1: np.ndarray
    d: np.ndarray
    session: int | str = 0

    def __post_init__(self) -> None:
        k = len(self.t_start)
        if np.shape(self.e1) != (k,) or np.shape(self.d) != (k,):
            raise ValueError(f"ChunkPoints: t_start, e1 and d must all be ({k},)")

    def __len__(self) -> int:
        return len(self.t_start)
