"""Per-condition alarm budgets: thresholds set per procedure type (generator x load) on that
condition's own clean calibration lanes and measured on its own measurement lanes.

A campaign's alarm budget is set on the pooled clean hours, an average over their mix of
procedures; the residual detectors raise almost no clean alarm on sweep lanes and many on teleop
lanes, so a pooled threshold over-alarms on one procedure type and under-alarms on another. A
monitor that knows the procedure it watches can be set per condition instead; this module says
what that gives, beside the pooled budget (experiments.campaign.runner.condition_budgets, each
budget with its Clopper-Pearson and cluster-bootstrap intervals; clusters: the condition's command
segments).

It runs (or resumes, from the stage store under ``out``) the campaign of a preset and reads its
fitted models and clean hours: nothing is refitted or resimulated when the campaign is there.

    python -m experiments.alarm_conditions --preset quick --out /tmp/alarm/q \\
        --generator teleop --json results/alarm_conditions_quick.json
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from detectors.evaluation import AlarmBudget
from detectors.registry import spec as detector_spec
from experiments.campaign.config import HOUR_SPLITS, CampaignConfig
from experiments.campaign.hours import load_manifest, score_hours_clustered
from experiments.campaign.runner import Stages, condition_budgets, run_campaign
from experiments.jsonio import finite
from experiments.records import budget_from_json, budget_to_json

KIND = "alarm_conditions"


@dataclass(frozen=True)
class ConditionBudgets:
    """One condition's (``generator/load``) lanes and decisions per split, its budgets per
    ``stream/detector`` and, beside them, the rate (alarms per hour) the POOLED threshold at each
    budget gives on this condition's measurement lanes (None where the pooled budget has none)."""

    condition: str
    lanes: dict[str, int]
    decisions: dict[str, int]
    budgets: dict[str, list[AlarmBudget]]
    pooled_rate_per_h: dict[str, list[float | None]]

    def to_json(self) -> dict[str, Any]:
        return {"condition": self.condition, "lanes": dict(self.lanes), "decisions": dict(self.decisions),
                "budgets": {k: [budget_to_json(b) for b in v] for k, v in self.budgets.items()},
                "pooled_rate_per_h": {k: list(v) for k, v in self.pooled_rate_per_h.items()}}

    @classmethod
    def from_json(cls, d: dict[str, Any], where: str = "condition") -> ConditionBudgets:
        try:
            return cls(d["condition"], dict(d["lanes"]), dict(d["decisions"]),
                       {k: [budget_from_json(b, f"{where}.budgets.{k}") for b in v] for k, v in d["budgets"].items()},
                       {k: list(v) for k, v in d["pooled_rate_per_h"].items()})
        except KeyError as exc:
            raise ValueError(f"{where}: no field {exc}") from None


@dataclass(frozen=True)
class ConditionReport:
    """The per-condition budgets of one campaign beside its pooled ones."""

    command: str | None
    preset: str
    keys: dict[str, str | None]
    row_rate_hz: float
    budgets_per_hour: tuple[float, ...]
    pooled: dict[str, list[AlarmBudget]]
    conditions: tuple[ConditionBudgets, ...]

    def to_json(self) -> dict[str, Any]:
        return {"kind": KIND, "command": self.command, "preset": self.preset, "keys": dict(self.keys),
                "row_rate_hz": self.row_rate_hz, "budgets_per_hour": list(self.budgets_per_hour),
                "pooled": {k: [budget_to_json(b) for b in v] for k, v in self.pooled.items()},
                "conditions": [c.to_json() for c in self.conditions], "definitions": __doc__}

    @classmethod
    def from_json(cls, d: dict[str, Any], where: str = "alarm conditions") -> ConditionReport:
        """Inverse of ``to_json`` (ValueError naming ``where`` and the field)."""
        if d.get("kind") != KIND:
            raise ValueError(f"{where}: not a per-condition alarm report (kind {d.get('kind')!r})")
        try:
            return cls(d["command"], d["preset"], dict(d["keys"]), d["row_rate_hz"], tuple(d["budgets_per_hour"]),
                       {k: [budget_from_json(b, f"{where}.pooled.{k}") for b in v] for k, v in d["pooled"].items()},
                       tuple(ConditionBudgets.from_json(c, f"{where}.conditions[{i}]")
                             for i, c in enumerate(d["conditions"])))
        except KeyError as exc:
            raise ValueError(f"{where}: no field {exc}") from None


def condition_report(cfg: CampaignConfig, out: str | Path, generators: tuple[str, ...] | None = None,
                     command: str | None = None, threads: int | None = None, progress: bool = False) -> ConditionReport:
    """Run (or resume) the campaign ``cfg`` under ``out`` and set its budgets per condition (only
    the conditions whose generator is in ``generators``; None: every one)."""
    report = run_campaign(cfg, out, threads=threads, progress=progress)
    keys = report.keys
    if keys.hours is None:
        raise ValueError(f"campaign {cfg.name}: no clean hours, no budget to set")
    st = Stages(Path(out), keys.sessions, keys.hours, keys.evaluation)
    manifest = load_manifest(st.hours_root) if st.hours_root is not None else None
    if manifest is None:
        raise FileNotFoundError(f"{st.hours_root}: the clean hours are not complete")
    rate = manifest.row_rate_hz
    per: dict[str, dict[str, list[AlarmBudget]]] = {}
    pooled_rates: dict[str, dict[str, list[float | None]]] = {}
    for key, pooled in report.results.alarm_budgets.items():
        if not pooled:  # a detector the campaign gives no window budget (not fitted on this stream, or not a window one)
            continue
        stream, name = key.split("/", 1)
        path = st.model(stream, name)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: the campaign left no fitted {key} model")
        det = detector_spec(name).load(path)
        for cond, bs in condition_budgets(st.hours_root, manifest, stream, det, cfg.budgets_per_hour, rate).items():
            per.setdefault(cond, {})[key] = bs
        scores, clusters = score_hours_clustered(st.hours_root, manifest, stream, det.score)
        meas, strata = scores[HOUR_SPLITS[1]], np.asarray(clusters[HOUR_SPLITS[1]].stratum)
        for cond in per:
            m = meas[strata == cond]
            pooled_rates.setdefault(cond, {})[key] = [
                None if b.threshold is None or not len(m) else float(np.sum(m > b.threshold)) / len(m) * b.decisions_per_h
                for b in pooled]
    conds = []
    for cond in sorted(per):
        if generators is not None and cond.split("/", 1)[0] not in generators:
            continue
        lanes = {s: sum(1 for ln in manifest.lanes if ln.condition == cond and ln.split == s) for s in HOUR_SPLITS}
        first = next(iter(per[cond].values()))[0]
        conds.append(ConditionBudgets(cond, lanes, {"calibration": first.calibration_decisions,
                                                    "measurement": first.clean_decisions}, per[cond],
                                      pooled_rates[cond]))
    doc = ConditionReport(command, cfg.name, keys.to_json(), rate, tuple(cfg.budgets_per_hour),
                          {k: v for k, v in report.results.alarm_budgets.items() if v},
                          tuple(conds)).to_json()
    return ConditionReport.from_json(finite(doc))  # as its JSON reads back


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.alarm_conditions", description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="quick", help="campaign preset (quick, full)")
    ap.add_argument("--out", required=True, help="the campaign's stage folder (resumed when there)")
    ap.add_argument("--generator", action="append", help="only conditions of this generator (repeatable)")
    ap.add_argument("--json", help="write the report here")
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args(argv)
    cfg = CampaignConfig.preset(args.preset)
    gens = None if not args.generator else tuple(args.generator)
    command = "python -m experiments.alarm_conditions " + " ".join(argv if argv is not None else sys.argv[1:])
    rep = condition_report(cfg, args.out, gens, command, args.threads)
    for c in rep.conditions:
        for key, bs in c.budgets.items():
            for b in bs:
                cl = "-" if b.cluster_ci is None else f"{b.cluster_ci[0]:.3g}-{b.cluster_ci[1]:.3g}"
                rate = "-" if b.rate_per_h is None else f"{b.rate_per_h:.3g}"
                pr = c.pooled_rate_per_h[key][bs.index(b)]
                print(f"{c.condition:18s} {key:26s} {b.budget_per_h:6g}/h rate {rate:>6s} cluster {cl:>12s} "
                      f"{'estimable' if b.estimable else 'not estimable':13s} pooled threshold here: "
                      f"{'-' if pr is None else f'{pr:.3g}'}/h")
    if args.json:
        from experiments.jsonio import write_json

        write_json(args.json, rep.to_json(), indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
