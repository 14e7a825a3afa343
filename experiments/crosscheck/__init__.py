"""The paper's ARX-analytic floors against the twin's physically propagated floors, on the same
clean sessions, detectors, magnitudes and evaluation code (``raven2-twin crosscheck``).

1. The campaign (experiments.campaign.run_campaign) runs or resumes: its sessions, clean hours,
   fitted detectors, alarm budgets and rows are the twin's propagated side.
2. The analytic model is identified on the clean TRAINING sessions (calibration.identify: the
   ARX of J1-J3 at the log's row rate and the torque-to-motion gains). The twin's training
   sessions are simulated again without injections for this (the same commands, load and
   twin; one continuous run each, where the campaign cut its runs at window boundaries:
   identical up to the continuation's rounding); real logs are read.
3. The analytic side: the campaign's own test windows, each injected window's clean twin
   (``SessionData.injected_clean``, same state, same start) edited by the paper's construction
   (twin.analytic) with the very injection the twin propagated (rebuilt from the session's plan,
   experiments.campaign.sessions.plan_session, and checked against the stored windows), scored
   by the campaign's fitted detectors and evaluated by the campaign's row code
   (experiments.campaign.rows.evaluate_row) against the same negatives and alarm budgets.
4. Per (point, pattern, stream, detector): both floors (sustained AUC 0.9 crossing on the
   nominal grid, expressed in degrees of each construction's own realised reported deviation),
   their ratio twin / analytic, both CIs and AUC curves; the realised deviation of each side
   per magnitude (what explains a ratio); one example window per command-path point; the
   paper's three tables beside both constructions; the millimetre question.

With ``data`` (real 252-column logs, or twin logs laid out like the public deposit) the
analytic construction runs on the logs' own rows (A, B and C) and the floors are the analytic
ones only: the twin cannot propagate an injection through a log it did not simulate, so
``floor_twin_deg`` and ``ratio`` are None with that reason.

The analytic model's identification is a resumable stage (experiments.stages.StageStore, folder
``analytic-<name>-<key>``); the report is experiments.crosscheck.record.CrosscheckReport, its
``results`` apart from the run's ``metadata``.

Modules: ``record`` (the typed report, CrosscheckReport, and its records), ``campaign_side`` (the
one reader of the campaign's report), ``construction`` (the model and the analytic windows),
``compare`` (floors, ratios, rows, explanations, the paper's tables, millimetres), ``run``
(run_crosscheck and the analytic model's stage), ``text`` (tables).
"""

from experiments.crosscheck.compare import (
    FIXED_BUDGET_PER_H,
    LARGE_RATIO,
    PAPER,
    PAPER_MM_PER_DEG,
    crosscheck_rows,
    deviation_ratios,
    example_trials,
    explain,
    floor_from_curve,
    millimetres,
    paper_tables,
    ratio_of,
)
from experiments.crosscheck.construction import (
    data_analytic_session,
    edit_windows,
    identify_model,
    training_logs,
    twin_analytic_session,
    twin_grid,
)
from experiments.crosscheck.record import CROSSCHECK_VERSION, CrosscheckReport, CrosscheckResults, CrosscheckRow, CrosscheckRun
from experiments.crosscheck.run import run_crosscheck
from experiments.crosscheck.text import floor_text, format_crosscheck, main, ratio_text, readme_table

__all__ = [
    "CROSSCHECK_VERSION", "FIXED_BUDGET_PER_H", "LARGE_RATIO", "PAPER", "PAPER_MM_PER_DEG", "CrosscheckReport",
    "CrosscheckResults", "CrosscheckRow", "CrosscheckRun", "crosscheck_rows", "data_analytic_session", "deviation_ratios",
    "edit_windows", "example_trials", "explain", "floor_from_curve", "floor_text", "format_crosscheck", "identify_model",
    "main", "millimetres", "paper_tables", "ratio_of", "ratio_text", "readme_table", "run_crosscheck", "training_logs",
    "twin_analytic_session", "twin_grid",
]
