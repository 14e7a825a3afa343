"""The detector interfaces: window-scale ``Detector``, row-scale ``RowDetector`` (full rate) and
session-scale ``SessionDetector``.

Style: the constructor takes configuration only (keyword arguments, kept as a frozen
``config`` dataclass that nothing mutates); ``fit`` learns and stores fitted state in
attributes with a trailing underscore; ``score`` scores (higher = more likely attacked).
Saved models are written atomically (twin.atomic) and carry their configuration.
"""

from __future__ import annotations

import dataclasses
import json
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np

from detectors.chunks import ChunkPoints
from detectors.windows import Normalizer, WindowSet
from twin.atomic import write_text

#: Version of the JSON model files written by ``Detector.save``.
FORMAT_VERSION = 1


class NotFittedError(RuntimeError):
    """A detector was used before ``fit``."""


class _Configured:
    """Configuration from keyword arguments into a frozen dataclass; the fitted flag."""

    #: The frozen dataclass of this detector's configuration.
    config_type: ClassVar[type]

    def __init__(self, **config: Any) -> None:
        self.config = self.config_type(**config)

    @property
    def is_fitted(self) -> bool:
        """Whether ``fit`` (or ``load``) has set the fitted state."""
        return bool(getattr(self, "fitted_", False))

    def _check_fitted(self) -> None:
        if not self.is_fitted:
            raise NotFittedError(f"{type(self).__name__} is not fitted: call fit() or load() first")


class _Saved(_Configured, ABC):
    """Saving and loading a fitted detector as one JSON document (configuration and state)."""

    @abstractmethod
    def _state(self) -> dict[str, Any]:
        """Fitted state as JSON-serialisable values."""

    @abstractmethod
    def _restore(self, state: dict[str, Any]) -> None:
        """Set fitted state from ``_state``'s output."""

    def save(self, path: str | Path) -> Path:
        """Write configuration and fitted state to ``path`` (JSON, atomically)."""
        self._check_fitted()
        doc = {
            "format": FORMAT_VERSION,
            "detector": type(self).__name__,
            "config": dataclasses.asdict(self.config),
            "state": self._state(),
        }
        self._write(Path(path), doc)
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> Self:
        """Read a model written by ``save``; the file must hold this detector type."""
        doc = cls._read(Path(path))
        check_header(doc, cls, path)
        det = cls(**doc["config"])
        det._restore(doc["state"])
        det.fitted_ = True
        return det

    @staticmethod
    def _write(path: Path, doc: dict[str, Any]) -> None:
        """Store ``doc`` at ``path`` atomically (JSON; a detector with tensors overrides this)."""
        write_text(path, json.dumps(doc, indent=1))

    @staticmethod
    def _read(path: Path) -> dict[str, Any]:
        """Inverse of ``_write``."""
        return json.loads(path.read_text())


class Detector(_Saved):
    """A window-scale detector: fit on clean (or labelled) training windows, score windows."""

    @abstractmethod
    def fit(self, train: WindowSet) -> Self:
        """Learn from training windows (training sessions only) and return self."""

    @abstractmethod
    def score(self, windows: WindowSet) -> np.ndarray:
        """One score per window (n,), higher = more likely attacked."""


class RowDetector(_Saved):
    """A full-rate detector (detectors.full_rate): one score per log row, from the row and the
    ``LEAD`` rows before it (``ROW_CHANNELS`` of detectors.full_rate). Its fit depends on the
    detector (the real recordings, or a fitted window detector); ``rate_hz_`` is the row rate its
    fitted state holds for (rows/s; None: any)."""

    rate_hz_: float | None = None

    @abstractmethod
    def score_rows(self, rows: np.ndarray) -> np.ndarray:
        """Scores (..., L - LEAD) of the rows ``rows`` (..., L, channels) after their first ``LEAD``
        (the lead-in the history needs), higher = more likely attacked."""

    def block_scores(self, blocks: np.ndarray) -> np.ndarray:
        """One score per decision (k,) of ``blocks`` (k, LEAD + rows, channels; detectors.rows.row_blocks):
        its rows' largest, since the decision alarms when any of its rows does."""
        return self.score_rows(blocks).max(axis=-1)

    def check_rate(self, rate_hz: float, where: str = "log") -> None:
        """Raise ValueError naming ``where`` unless its row rate is the fitted one (1 %)."""
        if self.rate_hz_ is not None and abs(rate_hz / self.rate_hz_ - 1.0) > 0.01:
            raise ValueError(f"{where}: {rate_hz:.6g} rows/s, but {type(self).__name__} was fitted at "
                             f"{self.rate_hz_:.6g} rows/s (its scale is per row): refit it at the log's rate")


class ResidualCheck(Detector):
    """A window detector whose score is its largest normalised residual: max over frames and
    channels of |residual - centre| / scale, ``norm_`` (a Normalizer: each channel's clean median
    and largest clean deviation, ``freeze``) frozen on clean training windows. Subclasses give
    ``residuals`` (n, frames, channels) in their own units."""

    @abstractmethod
    def residuals(self, windows: WindowSet) -> np.ndarray:
        """Per-frame residuals (n, 30, channels) of a fitted check, before centring."""

    def normalised(self, windows: WindowSet) -> np.ndarray:
        """|residual - centre| / scale per frame and channel (n, 30, channels)."""
        return np.abs(self.norm_.apply(self.residuals(windows)))

    def score(self, windows: WindowSet) -> np.ndarray:
        """Max over frames and channels of |residual - centre| / scale, per window."""
        self._check_fitted()
        if len(windows) == 0:
            return np.zeros(0)
        return self.normalised(windows).max(axis=(1, 2))

    @staticmethod
    def freeze(r: np.ndarray, floor: np.ndarray | float) -> Normalizer:
        """Each channel's median of clean residuals ``r`` (m, channels) and its largest deviation
        from it, at least ``floor`` (per channel or one value)."""
        centre = np.median(r, axis=0)
        return Normalizer(centre, np.maximum(np.abs(r - centre).max(axis=0), floor))


def check_header(doc: dict[str, Any], cls: type, path: str | Path) -> None:
    """Raise ValueError unless ``doc`` is a saved ``cls`` of the current format."""
    if doc.get("format") != FORMAT_VERSION or doc.get("detector") != cls.__name__:
        raise ValueError(
            f"{path}: expected a {cls.__name__} model of format {FORMAT_VERSION}, "
            f"got {doc.get('detector')!r} format {doc.get('format')!r}"
        )


class SessionDetector(_Configured, ABC):
    """A session-scale detector: fit on a session's first chunks, test its later chunks.

    ``points`` are one session's chunk points (detectors.chunks.ChunkPoints).
    """

    @abstractmethod
    def fit(self, points: ChunkPoints) -> Self:
        """Learn from the calibration chunks of one session and return self."""

    @abstractmethod
    def statistic(self, points: ChunkPoints) -> float:
        """The test statistic of the later chunks (higher = more likely attacked)."""

    @abstractmethod
    def alarm(self, points: ChunkPoints) -> bool:
        """Whether the later chunks raise an alarm."""
