"""How much a campaign's negative controls move between campaigns that differ only in their random
draws: the spread of each detector's control AUC over several floors reports, beside the bootstrap
interval each report gives alone. A control whose AUC stays on one side of 0.5 in every report,
by more than its spread across them, is a systematic effect of the layout (an artefact of how the
positives are made), not sampling noise; one that scatters around 0.5 is noise.

``python -m experiments.control_spread FLOORS.json ... [--json FILE]``
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from experiments.jsonio import write_json
from experiments.records import CONTROLS, CampaignReport
from experiments.reports import load_report


@dataclass(frozen=True)
class ControlSpread:
    """One detector's control ``control`` over the reports: each report's AUC and bootstrap
    interval width, their mean and SD, and how many reports lie below 0.5."""

    detector: str
    control: str
    aucs: tuple[float, ...]
    ci_widths: tuple[float, ...]
    mean: float
    sd: float
    below_half: int

    def to_json(self) -> dict[str, object]:
        return {"detector": self.detector, "control": self.control, "aucs": list(self.aucs),
                "ci_widths": list(self.ci_widths), "mean": self.mean, "sd": self.sd, "below_half": self.below_half}


def control_spread(reports: Sequence[CampaignReport], controls: Sequence[str] = CONTROLS) -> list[ControlSpread]:
    """Per detector and control, the AUC across ``reports`` (at least two, the same detectors)."""
    if len(reports) < 2:
        raise ValueError("control_spread: need at least two floors reports")
    out = []
    for det in reports[0].results.controls:
        for ctl in controls:
            entries = [getattr(r.results.controls[det], ctl) for r in reports]
            aucs = tuple(float(e.auc) for e in entries if e.auc is not None)
            if len(aucs) < 2:
                continue
            widths = tuple(float(e.ci[1] - e.ci[0]) for e in entries if e.ci and None not in e.ci)
            out.append(ControlSpread(det, ctl, aucs, widths, statistics.fmean(aucs), statistics.stdev(aucs),
                                     sum(a < 0.5 for a in aucs)))
    return out


def main(argv: list[str] | None = None) -> int:
    """Print (and optionally write) the spread of the controls over the given floors reports."""
    ap = argparse.ArgumentParser(prog="python -m experiments.control_spread", description=__doc__.splitlines()[0])
    ap.add_argument("reports", nargs="+", type=Path, metavar="FLOORS.json")
    ap.add_argument("--json", type=Path, default=None, metavar="FILE.json")
    args = ap.parse_args(argv)
    reports = []
    for p in args.reports:
        rec = load_report(p).campaign
        if rec is None:
            ap.error(f"{p}: not a floors report of the typed layout (campaign_version 2)")
        reports.append(rec)
    rows = control_spread(reports)
    for s in rows:
        print(f"{s.detector:14s} {s.control:17s} " + " ".join(f"{a:.3f}" for a in s.aucs)
              + f"  mean {s.mean:.3f} sd {s.sd:.3f}  below 0.5: {s.below_half}/{len(s.aucs)}  "
              f"CI width {min(s.ci_widths, default=float('nan')):.2f}-{max(s.ci_widths, default=float('nan')):.2f}")
    if args.json is not None:
        write_json(args.json, {"command": "python -m experiments.control_spread " + " ".join(map(str, args.reports)),
                               "reports": [str(p) for p in args.reports],
                               "keys": [r.keys.to_json() for r in reports], "spread": [s.to_json() for s in rows]})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
