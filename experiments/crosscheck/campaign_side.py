"""The one place the cross-check reads the campaign's report (experiments.records.CampaignReport,
run_campaign's result): its stage folders, its rows and alarm budgets typed, the results and run
metadata it reports (the campaign's config, controls and timings are recorded as the campaign
wrote them, so they are taken from its JSON)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from detectors.evaluation import AlarmBudget
from experiments.campaign.runner import Stages
from experiments.crosscheck.record import CampaignPart, CampaignRun, budget_from_json, split_timings
from experiments.records import Row

if TYPE_CHECKING:
    from experiments.records import CampaignReport


@dataclass(frozen=True)
class CampaignSide:
    """The campaign as the cross-check uses it: its stage folders (``stages``), results
    (``part``), run metadata (``run``), its rows, and its wall time this run and raw mj_step rate
    (s, steps/s)."""

    stages: Stages
    part: CampaignPart
    run: CampaignRun
    rows: list[Row]
    this_run_wall_s: float
    mj_step_per_s: float | None

    def budgets(self, stream: str, detector: str) -> list[AlarmBudget]:
        """The campaign's alarm budgets of (stream, detector)."""
        return self.part.alarm_budgets.get(f"{stream}/{detector}", [])


def campaign_side(campaign: CampaignReport, out: str | Path) -> CampaignSide:
    """Read run_campaign's report (written under ``out``); ValueError naming the key it lacks."""
    report = campaign.to_json()  # the parts recorded verbatim: config, controls, timings
    try:
        keys = report["keys"]
        timings = report["timings"]
        controls, control_timings = split_timings(report.get("controls", {}))
        budgets = {k: [budget_from_json(b, f"campaign alarm_budgets.{k}[{i}]") for i, b in enumerate(v)]
                   for k, v in report.get("alarm_budgets", {}).items()}
        part = CampaignPart(keys, report["config"], report["row_rate_hz"], report["session_counts"], controls, budgets)
        run = CampaignRun(report["output"], timings, control_timings)
        rows: list[Row] = list(campaign.rows)
        return CampaignSide(Stages.of(Path(out), campaign.keys), part, run, rows,
                            timings["this_run_wall_s"], timings.get("mj_step_per_s"))
    except KeyError as exc:
        raise ValueError(f"the campaign's report under {out} has no {exc} (not a report of this code's campaign)") from None
