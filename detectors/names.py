"""Named groups of registered detectors (detectors.registry), importable without the detectors
themselves (no torch): the one home of every list of detector names."""

from __future__ import annotations

#: The paper's three window detectors (its learned fast path and two model-based residuals), in its order.
PAPER_DETECTORS: tuple[str, ...] = ("lstm", "torque_motion", "tracking")
#: The paper's model-based residuals, the detectors its learned one is compared against.
RESIDUAL_DETECTORS: tuple[str, ...] = ("torque_motion", "tracking")
#: The window detectors shipped in models/detectors (raven2-twin train-detectors), in the demo table's order.
SHIPPED_DETECTORS: tuple[str, ...] = ("torque_motion", "tracking", "consistency", "control_law", "predictive", "lstm")
#: The window detectors that train no network (the sequential study's default).
UNLEARNED_DETECTORS: tuple[str, ...] = ("torque_motion", "tracking", "consistency", "control_law")
#: The full-rate detectors (detectors.full_rate: a score per log row; the sequential study's
#: row-rate monitors): the command stream's jerk, the response's jerk, the control law per row.
FULL_RATE_DETECTORS: tuple[str, ...] = ("command_jerk", "response_jerk", "control_law_rows")
