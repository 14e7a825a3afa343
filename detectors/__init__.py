"""Telemetry integrity detectors of the RAVEN II twin testbed.

Window scale (30-frame windows of every 5th log row, detectors.windows): the two-head LSTM fast path
(detectors.lstm), the torque-to-motion residual (detectors.torque_motion) and the servo
tracking error (detectors.tracking), all behind detectors.base.Detector. Session scale: the
slow-path consistency test (detectors.slow_path). Evaluation shared by all: detectors.evaluation.
"""

import twin  # noqa: F401  (before mujoco loads: twin sets a headless MUJOCO_GL default)
