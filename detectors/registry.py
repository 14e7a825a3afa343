"""The detectors a campaign can run, each declaring what it fits on, which streams it reads and
how its fitted model is stored: the one place that maps a detector's name to its class.

``fits_on``: ``labelled`` (clean and injected training windows, both labels used) or ``clean``
(only the label-0 windows are used; the detector's own ``fit`` drops the rest).
``streams``: the campaign streams it applies to (``observation``: reported jpos as logged;
``command``: jpos replaced by jpos_d); on another stream its rows are "not applicable" with
``stream_note``. ``scale`` ``window`` detectors score windows; ``session`` detectors (the slow
path) test hours of one session and are not run on window campaigns (``scale_note``).
``scale`` ``row`` detectors (detectors.full_rate) score every log row; the campaign's windows
hold every 5th row, so window campaigns do not run them (``scale_note``); ``fit_rows`` fits one.
``fits_on`` ``real`` (a row detector): fitted on the vendored real recordings at the log's rate.
``stops_early``: its ``fit`` takes validation windows and stops training on them.
``score_meaning`` / ``score_title``: what a window score is, with its unit, at length and as a plot
title (experiments.monitor; empty where it depends on the fitted model, as the LSTM's output does).
Options (a campaign's ``detector_options[name]``) are the keyword arguments of ``config_type``;
``fixed_options`` are set by the declaration and cannot be given.

``baseline_of``: the detector is the trivial version of that one (the same statistic without the
modelling step the other adds), run beside it so that a floor table shows what the modelling buys:
``tracking_raw`` is the tracking error without lead alignment (lead 0 on every joint).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from detectors.base import Detector, RowDetector, SessionDetector
from detectors.consistency import Consistency, ConsistencyConfig
from detectors.control_law import ControlLaw, ControlLawConfig
from detectors.full_rate import Jerk, JerkConfig, RowLaw, RowLawConfig
from detectors.lstm import LSTMConfig, LSTMDetector
from detectors.names import FULL_RATE_DETECTORS, PAPER_DETECTORS, RESIDUAL_DETECTORS, SHIPPED_DETECTORS, UNLEARNED_DETECTORS
from detectors.predictive import Predictive, PredictiveConfig
from detectors.slow_path import SlowPath, SlowPathConfig
from detectors.torque_motion import TorqueMotion, TorqueMotionConfig
from detectors.tracking import Tracking, TrackingConfig
from detectors.windows import WindowSet

#: What the detectors read as positions: the log as written, or the commands in its place.
STREAMS: tuple[str, ...] = ("observation", "command")


@dataclass(frozen=True)
class DetectorSpec:
    """One detector's declaration (module docstring)."""

    name: str
    cls: type
    config_type: type
    fits_on: str
    streams: tuple[str, ...]
    suffix: str
    scale: str = "window"
    stops_early: bool = False
    stream_note: str = ""
    scale_note: str = ""
    score_meaning: str = ""
    score_title: str = ""
    fixed_options: dict[str, Any] = dataclasses.field(default_factory=dict)
    baseline_of: str = ""

    def make(self, options: dict[str, Any] | None = None) -> Detector | SessionDetector:
        """An unfitted detector with ``options`` (keyword arguments of ``config_type``)."""
        self.check_options(options or {})
        return self.cls(**{**(options or {}), **self.fixed_options})

    def check_options(self, options: dict[str, Any]) -> None:
        """Raise ValueError naming the detector unless ``options`` build a valid configuration."""
        known = {f.name for f in dataclasses.fields(self.config_type)} - set(self.fixed_options)
        unknown = sorted(set(options) - known)
        if unknown:
            fixed = f" ({', '.join(sorted(self.fixed_options))} fixed by its declaration)" if self.fixed_options else ""
            raise ValueError(f"detector {self.name!r}: unknown options {unknown}; expected some of {sorted(known)}{fixed}")
        try:
            self.config_type(**{**options, **self.fixed_options})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"detector {self.name!r} options {options}: {exc}") from exc

    def fit(self, options: dict[str, Any] | None, train: WindowSet, validation: WindowSet | None = None,
            epoch_callback: Callable[[int, int], None] | None = None) -> Detector:
        """A new detector with ``options`` fitted on ``train`` (and ``validation`` if it stops
        early); ``epoch_callback(done, total)`` follows a detector that trains in epochs."""
        if self.scale != "window":
            raise ValueError(f"detector {self.name!r} is session-scale: it does not fit on windows")
        det = self.make(options)
        if epoch_callback is not None and hasattr(det, "epoch_callback"):
            det.epoch_callback = epoch_callback
        if self.fits_on == "clean":
            train = train.take(train.label == 0)
        return det.fit(train, validation) if self.stops_early else det.fit(train)  # type: ignore[call-arg]

    def fit_rows(self, options: dict[str, Any] | None, rate_hz: float, law: ControlLaw | None = None) -> RowDetector:
        """A full-rate detector with ``options`` fitted for logs at ``rate_hz`` rows/s: the jerk
        statistics on the real run, the row control-law check from the fitted window check ``law``."""
        if self.scale != "row":
            raise ValueError(f"detector {self.name!r} is {self.scale}-scale, not a full-rate detector")
        det = self.make(options)
        if isinstance(det, RowLaw):
            if law is None:
                raise ValueError(f"detector {self.name!r} checks a fitted control_law model per row: give one")
            return RowLaw.of(law, det)
        return det.fit(rate_hz)  # type: ignore[union-attr]

    def load(self, path: str | Path) -> Detector:
        """A fitted detector saved by ``save`` at ``path``."""
        return self.cls.load(path)

    def applies_to(self, stream: str) -> bool:
        """Whether this detector's rows on ``stream`` are evaluated."""
        return stream in self.streams


_ROW_NOTE = ("not run: a full-rate detector scores every log row and the campaign's windows hold every 5th row; "
             "it runs in `sequential` and `monitor`")


def _jerk(name: str, channel: str, what: str, rows: str) -> DetectorSpec:
    """A jerk statistic's declaration (detectors.full_rate.Jerk on ``channel``: the command stream's
    set point or the observation stream's reported joints)."""
    return DetectorSpec(
        name, Jerk, JerkConfig, "real", ("command",) if channel == "command" else ("observation",), ".json",
        scale="row", fixed_options={"channel": channel}, scale_note=_ROW_NOTE,
        score_meaning=f"{what} jerk: largest |third difference of {rows}| row to row over J1-J3, in units of the real "
        "teleoperated run's largest at the log's rate (1 = the real surgeon's jerkiest row)",
        score_title=f"{what} jerk, x the real run's largest",
    )


REGISTRY: dict[str, DetectorSpec] = {
    "lstm": DetectorSpec("lstm", LSTMDetector, LSTMConfig, "labelled", STREAMS, ".pt", stops_early=True),
    "torque_motion": DetectorSpec(
        "torque_motion", TorqueMotion, TorqueMotionConfig, "clean", STREAMS, ".json",
        score_meaning="torque-to-motion residual: largest |residual| over frames and J1-J3, in clean-training SDs",
        score_title="torque-to-motion residual, clean-training SDs",
    ),
    "tracking": DetectorSpec(
        "tracking", Tracking, TrackingConfig, "clean", ("observation",), ".json",
        stream_note="not applicable: on the command stream the tracking error would compare jpos_d with itself",
        score_meaning="servo tracking error: largest |lead-aligned residual| over frames and J1-J3, in clean-training SDs",
        score_title="servo tracking error, clean-training SDs",
    ),
    "tracking_raw": DetectorSpec(
        "tracking_raw", Tracking, TrackingConfig, "clean", ("observation",), ".json",
        stream_note="not applicable: on the command stream the tracking error would compare jpos_d with itself",
        score_meaning="raw servo tracking error (no lead alignment): largest |jpos_d - jpos| over frames and J1-J3, "
        "in clean-training SDs",
        score_title="raw servo tracking error, clean-training SDs",
        fixed_options={"max_lead": 0}, baseline_of="tracking",
    ),
    "consistency": DetectorSpec(
        "consistency", Consistency, ConsistencyConfig, "clean", ("observation",), ".json",
        stream_note="not applicable: on the command stream jpos is replaced by jpos_d, which no identity ties to the "
        "encoders",
        score_meaning="log identity violation (jpos vs motor encoders vs pos): largest |residual| in units of the "
        "largest clean-training residual (1 = the largest clean one)",
        score_title="log identity violation, x the largest clean residual",
    ),
    "control_law": DetectorSpec(
        "control_law", ControlLaw, ControlLawConfig, "clean", ("observation",), ".json",
        stream_note="not run: the law reads the log's own encoder, velocity and set-point columns, which the command "
        "stream does not replace, so it would repeat the observation stream's rows",
        score_meaning="control-law violation: largest |logged torque - the law of the logged set point, encoders and "
        "velocity| over frames and the J1-J3 motors, in units of the largest clean-training violation (DAC counts; "
        "1 = the largest clean one)",
        score_title="control-law violation, x the largest clean residual",
    ),
    "predictive": DetectorSpec(
        "predictive", Predictive, PredictiveConfig, "clean", STREAMS, ".pt", stops_early=True,
        score_meaning="tip forecast error: distance between forecast and realised tip displacement, mm",
        score_title="tip forecast error, mm",
    ),
    "command_jerk": _jerk("command_jerk", "command", "set-point", "jpos_d"),
    "response_jerk": _jerk("response_jerk", "response", "response", "the reported jpos"),
    "control_law_rows": DetectorSpec(
        "control_law_rows", RowLaw, RowLawConfig, "clean", ("observation",), ".json", scale="row", scale_note=_ROW_NOTE,
        score_meaning="control-law violation per row: |logged torque - the law| over the J1-J3 motors, in units of the "
        "largest clean-training frame's (the control_law check on every row)",
        score_title="control-law violation per row, x the largest clean residual",
    ),
    "slow_path": DetectorSpec(
        "slow_path", SlowPath, SlowPathConfig, "clean", ("observation",), ".json", scale="session",
        scale_note="not run: the slow path is session-scale (chunk means over hours of one session); the campaign's "
        "sessions are window-scale",
    ),
}
#: Names, in the registry's order.
DETECTORS: tuple[str, ...] = tuple(REGISTRY)


#: Groups of names (detectors.names, light to import), re-exported beside the registry.
__all__ = ["DETECTORS", "FULL_RATE_DETECTORS", "PAPER_DETECTORS", "REGISTRY", "RESIDUAL_DETECTORS", "SHIPPED_DETECTORS",
           "STREAMS", "UNLEARNED_DETECTORS", "DetectorSpec", "spec"]


def spec(name: str) -> DetectorSpec:
    """The declaration of detector ``name`` (ValueError naming the known ones otherwise)."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown detector {name!r}: expected one of {', '.join(REGISTRY)}") from None
