"""The tests' one tiny campaign configuration (3 s sessions at 660 rows/s, a 3-magnitude grid,
seconds of clean hours), shared by the campaign, cross-check, executor and sequential tests."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from experiments.campaign import CampaignConfig

TINY = CampaignConfig(
    name="tiny",
    log_rate_hz=660.0,  # short windows (227 ms) keep 3 s sessions testable; any rate works
    train_seeds=(1, 2),
    validation_seeds=(3,),
    test_seeds=(4, 5, 6),
    duration_s=3.0,
    magnitude_min_deg=0.01,
    magnitude_max_deg=1.0,
    n_magnitudes=3,
    points=("A", "C", "C-loop"),
    positives_per_session=2,
    detector_options={"lstm": {"hidden": 8, "max_epochs": 2, "patience": 2}},
    n_boot=10,
    calibration_hours=30 / 3600,
    measurement_hours=60 / 3600,
    clean_lanes=2,
    clean_chunk_s=15.0,
    clean_segment_s=15.0,
)
#: The cross-check's: the tiny campaign with B, which the cross-check compares too.
TINY_CROSSCHECK = replace(TINY, name="xc-tiny", points=("A", "B", "C", "C-loop"))


def tiny_fields(*names: str) -> dict[str, Any]:
    """TINY's values of ``names`` as campaign overrides (``CampaignConfig.to_dict`` values)."""
    d = TINY.to_dict()
    return {n: d[n] for n in names}
