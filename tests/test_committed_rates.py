"""Every alarm rate committed under results/ and models/ carries what issue 23 asks of it: a
cluster-bootstrap interval beside its Clopper-Pearson one, and, where it is called estimable, at
least 10 expected exceedances on the calibration side as well as the measurement side.

The files made before that evaluation are kept only where a document re-reads them as the
superseded result (results/README.md names each); they are listed here, so that a new file
without the intervals fails and an old one cannot slip back in unnoticed."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Files written before issue 23's alarm evaluation, kept as the superseded results that
#: docs/floors.md, docs/detection.md and the records' tests re-read (results/README.md).
BEFORE_CLUSTER_INTERVALS = {
    "results/floors_full_pre23.json",
    "results/crosscheck_full_pre23.json",
    "results/consistency_quick.json",
}
#: The fewest expected exceedances on either split for a budget to be estimable (detectors.evaluation).
MIN_EXPECTED = 10


def _rates(node: Any, where: str) -> Iterator[tuple[str, dict[str, Any]]]:
    """Every dict in a JSON tree that reports a measured alarm rate with its Clopper-Pearson interval."""
    if isinstance(node, dict):
        if "rate_ci" in node and "rate_per_h" in node:
            yield where, node
        for k, v in node.items():
            yield from _rates(v, f"{where}.{k}")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _rates(v, f"{where}[{i}]")


def _committed() -> list[Path]:
    return sorted(p for d in ("results", "models") for p in (ROOT / d).rglob("*.json"))


#: Breakdowns of a rate checked elsewhere: a sequential report's rate_by_condition splits the pooled
#: measurement by generator x load at the pooled threshold.
BREAKDOWNS = (".rate_by_condition.",)


@pytest.mark.parametrize("path", _committed(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_committed_rate_has_a_cluster_interval_and_both_sides_expect_ten(path):
    rel = path.relative_to(ROOT).as_posix()
    rates = [(w, r) for w, r in _rates(json.loads(path.read_text()), rel) if r["rate_per_h"] is not None]
    if rel in BEFORE_CLUSTER_INTERVALS:
        assert rates and not any("cluster_ci" in r for _, r in rates), \
            f"{rel} is listed as written before the cluster intervals: drop it from the list"
        return
    budgets = {r["threshold"] for w, r in rates if "cluster_ci" in r and "threshold" in r}
    for where, r in rates:
        if any(k in where for k in BREAKDOWNS):
            continue
        # a floor's operating point or a sequential row restates the budget it was read at (the same
        # threshold): that budget's entry must carry the intervals
        assert "cluster_ci" in r or r.get("threshold") in budgets, \
            f"{where}: a rate without a cluster-bootstrap interval, nor the restatement of a budget with one"
        if "cluster_ci" not in r:
            continue
        if r.get("estimable"):
            for side in ("calibration_decisions", "clean_decisions"):
                expected = r[side] * r["fpr"]
                assert expected >= MIN_EXPECTED - 1e-9, f"{where}: estimable with {expected:.3g} expected on {side}"
