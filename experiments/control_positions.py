"""Where in a session the zero-magnitude control's windows lie, and what their position does to it.

The zero-magnitude positives of a test session are its hosts' clean pieces, which equal the
session's own windows there bit for bit (tests/test_controls_layout.py), so that control compares
the session's windows at the host positions with those at the negative positions. This reads a
floors run's stage store and reports, per detector on the observation stream (the fitted model:
for a clean-fit detector the zero-magnitude retrain fits the same windows; for the LSTM it is an
indication only):

- the median score of the clean windows at each window start (s), negatives and hosts apart;
- the AUC of the distinct host windows against the negatives with its session-bootstrap interval;
- the same AUC with the roles of every odd-indexed test session exchanged (its hosts read as
  negatives and its negatives as hosts): if the tilt follows the roles, it is a position effect.

``python -m experiments.control_positions FLOORS.json --out STAGE_ROOT [--json OUT.json]``
(STAGE_ROOT: the ``--out`` folder of the run that wrote FLOORS.json).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from detectors.evaluation import auc, bootstrap_auc_ci
from detectors.registry import spec as detector_spec
from experiments.campaign.runner import REPORTED_STREAM, Stages
from experiments.campaign.sessions import SessionData, load_session
from experiments.jsonio import finite
from experiments.records import CampaignReport
from experiments.reports import load_report


def _distinct_hosts(sd: SessionData) -> Any:
    _, first = np.unique(np.round(sd.injected_clean.t_start, 9), return_index=True)
    return sd.injected_clean.take(np.sort(first))


def positions(sessions: Sequence[SessionData], score: Any, n_boot: int = 200, seed: int = 0) -> dict[str, Any]:
    """One detector's ``score`` on the test sessions' negatives and distinct host windows (module docstring)."""
    neg = [(i, sd.clean) for i, sd in enumerate(sessions)]
    pos = [(i, _distinct_hosts(sd)) for i, sd in enumerate(sessions)]
    ns = [score(w) for _, w in neg]
    ps = [score(w) for _, w in pos]

    def by_start(parts: list[tuple[int, Any]], scores: list[np.ndarray]) -> dict[str, float]:
        t = np.round(np.concatenate([w.t_start for _, w in parts]), 3)
        s = np.concatenate(scores)
        return {f"{v:g}": float(np.median(s[t == v])) for v in np.unique(t)}

    def pooled(exchange: bool) -> dict[str, Any]:
        p, n, p_s, n_s = [], [], [], []
        for (i, wn), (_, wp), sn, sp in zip(neg, pos, ns, ps):
            if exchange and i % 2 == 1:
                wn, wp, sn, sp = wp, wn, sp, sn
            p.append(sp)
            n.append(sn)
            p_s.append(np.full(len(sp), i))
            n_s.append(np.full(len(sn), i))
        pa, na, psa, nsa = map(np.concatenate, (p, n, p_s, n_s))
        return {"auc": auc(pa, na), "ci": list(bootstrap_auc_ci(pa, psa, na, nsa, n_boot, seed)),
                "n_pos": len(pa), "n_neg": len(na)}

    return {"median_score_negatives": by_start(neg, ns), "median_score_hosts": by_start(pos, ps),
            "hosts_vs_negatives": pooled(False), "odd_sessions_exchanged": pooled(True)}


def control_positions(report_path: str | Path, out: str | Path, n_boot: int = 200) -> dict[str, Any]:
    """``positions`` of every detector with controls in a floors report, read from its stage store."""
    rep = load_report(report_path).record
    if not isinstance(rep, CampaignReport):
        raise ValueError(f"{report_path}: expected a floors report (campaign_version >= 2)")
    st = Stages.of(out, rep.keys)
    files = sorted((st.sessions_root / "test").glob("*.npz"))
    if not files:
        raise FileNotFoundError(f"{st.sessions_root / 'test'}: no test sessions (is --out the run's stage folder?)")
    sessions = [load_session(f) for f in files]
    got: dict[str, Any] = {"report": str(report_path), "sessions": [f.stem for f in files], "detectors": {}}
    for name in rep.results.controls:
        path = st.model(REPORTED_STREAM, name)
        if not path.exists():
            raise FileNotFoundError(f"{path}: the fitted {name} model is not in the stage store")
        det = detector_spec(name).load(path)
        got["detectors"][name] = positions(sessions, det.score, n_boot, rep.config.seed)
    return got


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("report", help="a floors JSON")
    ap.add_argument("--out", required=True, help="the stage folder (--out) of the run that wrote it")
    ap.add_argument("--n-boot", type=int, default=200)
    ap.add_argument("--json", help="also write the result here")
    a = ap.parse_args(argv)
    got = finite(control_positions(a.report, a.out, a.n_boot))
    text = json.dumps(got, indent=1)
    if a.json:
        Path(a.json).write_text(text + "\n")
    for name, d in got["detectors"].items():
        h, x = d["hosts_vs_negatives"], d["odd_sessions_exchanged"]
        print(f"{name}: hosts vs negatives {h['auc']:.3f} [{h['ci'][0]:.3f}, {h['ci'][1]:.3f}]; odd sessions' roles "
              f"exchanged {x['auc']:.3f} [{x['ci'][0]:.3f}, {x['ci'][1]:.3f}]")
        print(f"   median score by start (s), negatives {d['median_score_negatives']}")
        print(f"   hosts {d['median_score_hosts']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
