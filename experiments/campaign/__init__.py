"""Attack campaigns: injection point x pattern x magnitude through the twin, scored by every
detector, reported as AUC curves, detection floors (deg of realised reported deviation, mm at the
tip, mm of physical tip motion), alarm budgets set and measured on clean procedure hours, and
retrained negative controls (DESIGN.md; the paper's Evaluation section).

Where things are, in the order a run goes through them:

- ``config``: ``CampaignConfig`` (every field that decides a number), presets ``quick`` and
  ``full``, and the keys of the stages (data keyed apart from the evaluation).
- ``sessions``: the benign sessions, their negatives and injected windows (short continued
  trials from the clean run's state), realised and physical deviation.
- ``hours``: the clean procedure hours, simulated in chunks and scored streaming.
- ``rows``: one (point, pattern, stream, detector) row: AUC curve, floors with bounds, CI, the
  detection probability and floor at each alarm budget.
- ``runner``: ``run_campaign``, the stages in order, resumable, with progress bars; the
  detectors come from detectors.registry; the controls from detectors.evaluation.
- ``tables``: the terminal tables and the README's floors table.
"""

from detectors.evaluation import on_realised
from experiments.campaign.config import (
    CAMPAIGN_VERSION,
    DATA_VERSION,
    GENERATORS,
    HOUR_SPLITS,
    MIN_CI_SESSIONS,
    SPLITS,
    CampaignConfig,
    code_fingerprint,
    evaluation_key,
    stage_key,
)
from experiments.campaign.hours import hour_lanes, score_hours, simulate_hours
from experiments.campaign.rows import evaluate_row
from experiments.campaign.runner import run_campaign
from experiments.campaign.sessions import (
    SessionData,
    SessionSpec,
    load_session,
    save_session,
    simulate_session,
    twin_sessions,
)
from experiments.campaign.tables import format_table, readme_table

__all__ = [
    "CAMPAIGN_VERSION", "DATA_VERSION", "GENERATORS", "HOUR_SPLITS", "MIN_CI_SESSIONS", "SPLITS", "CampaignConfig",
    "SessionData", "SessionSpec", "code_fingerprint", "evaluate_row", "evaluation_key", "format_table", "hour_lanes",
    "load_session", "on_realised", "readme_table", "run_campaign", "save_session", "score_hours", "simulate_hours",
    "simulate_session", "stage_key", "twin_sessions",
]
