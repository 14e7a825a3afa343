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
  negatives and its negatives as hosts): if the tilt follows the roles, it is a position effect;
- the mean within-session AUC of hosts against negatives beside its null: the same windows'
  scores with the roles drawn at random within each session (the same counts), ``n_perm`` times,
  and the share of draws at or above the observed mean. A tilt that random roles reach often is
  the luck of which windows host, not an artefact of the pieces or of the alternating layout.

With ``--uninterrupted NAME`` (twin sessions in teleoperation only) it also simulates every test
session again as one uninterrupted run (``run_batched`` from the start, no cuts at the hosts) and
gives detector NAME's within-session AUC of the host positions against the negative positions in
that run beside the stored, cut-continued one: a tilt that stays without the cuts does not come
from them.

``python -m experiments.control_positions FLOORS.json --out STAGE_ROOT [--json OUT.json]
[--uninterrupted NAME]`` (STAGE_ROOT: the ``--out`` folder of the run that wrote FLOORS.json).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from detectors.evaluation import auc, bootstrap_auc_ci
from detectors.registry import spec as detector_spec
from experiments.campaign.runner import REPORTED_STREAM, Stages
from experiments.campaign.sessions import SessionData, load_session
from experiments.jsonio import finite, write_json
from experiments.records import CampaignReport
from experiments.reports import load_report
from twin.params import TwinParams


def _campaign(report_path: str | Path, out: str | Path) -> tuple[CampaignReport, Stages]:
    """The floors report at ``report_path`` and its stage store under ``out``."""
    rep = load_report(report_path).record
    if not isinstance(rep, CampaignReport):
        raise ValueError(f"{report_path}: expected a floors report (campaign_version >= 2)")
    return rep, Stages.of(out, rep.keys)


def _fitted(st: Stages, name: str) -> Any:
    """Detector ``name`` as the run fitted it on the observation stream, from its stage store."""
    path = st.model(REPORTED_STREAM, name)
    if not path.exists():
        raise FileNotFoundError(f"{path}: the fitted {name} model is not in the stage store")
    return detector_spec(name).load(path)


def _distinct_hosts(sd: SessionData) -> Any:
    _, first = np.unique(np.round(sd.injected_clean.t_start, 9), return_index=True)
    return sd.injected_clean.take(np.sort(first))


def role_null(pos: Sequence[np.ndarray], neg: Sequence[np.ndarray], n_perm: int = 2000,
              seed: int = 0) -> dict[str, Any]:
    """Mean over sessions of the within-session AUC of ``pos`` against ``neg`` (one score array each
    per session) and its null under roles drawn at random within each session (module docstring)."""
    if len(pos) != len(neg) or not len(pos):
        raise ValueError(f"role_null: {len(pos)} host and {len(neg)} negative score arrays, expected one each per session")
    per_session = [float(auc(p, n)) for p, n in zip(pos, neg)]
    observed = float(np.mean(per_session))
    rng = np.random.default_rng(seed)
    pooled = [(np.concatenate([p, n]), len(p)) for p, n in zip(pos, neg)]
    null = np.empty(n_perm)
    for k in range(n_perm):
        v = []
        for s, n_pos in pooled:
            order = rng.permutation(len(s))
            v.append(auc(s[order[:n_pos]], s[order[n_pos:]]))
        null[k] = np.mean(v)
    return {"mean_within_session_auc": observed, "null_mean": float(null.mean()), "null_sd": float(null.std()),
            "p_at_or_above": float((null >= observed).mean()), "p_at_or_below": float((null <= observed).mean()),
            "n_perm": n_perm, "per_session": per_session}


def positions(sessions: Sequence[SessionData], score: Any, n_boot: int = 200, seed: int = 0,
              n_perm: int = 2000) -> dict[str, Any]:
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
            "hosts_vs_negatives": pooled(False), "odd_sessions_exchanged": pooled(True),
            "random_roles": role_null(ps, ns, n_perm, seed)}


def control_positions(report_path: str | Path, out: str | Path, n_boot: int = 200,
                      n_perm: int = 2000) -> dict[str, Any]:
    """``positions`` of every detector with controls in a floors report, read from its stage store."""
    rep, st = _campaign(report_path, out)
    files = sorted((st.sessions_root / "test").glob("*.npz"))
    if not files:
        raise FileNotFoundError(f"{st.sessions_root / 'test'}: no test sessions (is --out the run's stage folder?)")
    sessions = [load_session(f) for f in files]
    got: dict[str, Any] = {"report": str(report_path), "sessions": [f.stem for f in files], "detectors": {}}
    for name in rep.results.controls:
        got["detectors"][name] = positions(sessions, _fitted(st, name).score, n_boot, rep.config.seed, n_perm)
    return got


def uninterrupted(report_path: str | Path, out: str | Path, name: str, params: TwinParams | None = None,
                  threads: int | None = None) -> dict[str, Any]:
    """Detector ``name``'s within-session AUC, hosts against negatives, per test session: stored
    (cut-continued) and re-simulated with ``params`` (default TwinParams.default(); they must be the
    run's own, which the stage store keys but does not hold) as one uninterrupted run (module docstring)."""
    from detectors.windows import make_windows
    from experiments.campaign.sessions import plan_session, resample_hold, twin_sessions
    from twin.model import Twin
    from twin.replay import SETTLE_S, run_batched
    from twin.trial import telemetry_from_run

    rep, st = _campaign(report_path, out)
    cfg = rep.config
    if cfg.mode != "teleoperation":
        raise ValueError(f"{report_path}: --uninterrupted needs twin sessions in teleoperation (mode {cfg.mode!r})")
    det = _fitted(st, name)
    params = params or TwinParams.default()
    rows: list[dict[str, Any]] = []
    for spec in (s for s in twin_sessions(cfg) if s.split == "test"):
        sp = plan_session(cfg, spec, params)
        run = run_batched(Twin(spec.load, params, servo_in_engine=True), [(sp.commands, None)], threads=threads,
                          settle_s=SETTLE_S)[0]
        log = resample_hold(telemetry_from_run(run, None, cfg.torque_logging), sp.rate, origin=0.0)
        sd = load_session(st.sessions_root / "test" / f"{spec.name}.npz")
        hosts = np.unique(np.asarray(sp.hosts))
        one = auc(det.score(make_windows(log, spec.name, starts=hosts)),
                  det.score(make_windows(log, spec.name, starts=np.asarray(sp.negatives))))
        rows.append({"session": spec.name, "cut_continued": auc(det.score(_distinct_hosts(sd)), det.score(sd.clean)),
                     "uninterrupted": one})
    return {"detector": name, "sessions": rows,
            "mean_cut_continued": float(np.mean([r["cut_continued"] for r in rows])),
            "mean_uninterrupted": float(np.mean([r["uninterrupted"] for r in rows]))}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("report", help="a floors JSON")
    ap.add_argument("--out", required=True, help="the stage folder (--out) of the run that wrote it")
    ap.add_argument("--n-boot", type=int, default=200)
    ap.add_argument("--n-perm", type=int, default=2000, help="random role draws of the null (default 2000)")
    ap.add_argument("--json", help="also write the result here")
    ap.add_argument("--uninterrupted", metavar="NAME", help="also re-simulate the test sessions without cuts and "
                    "give detector NAME's host/negative AUC in them (module docstring)")
    ap.add_argument("--clip", type=float, metavar="COUNTS", help="with --uninterrupted: the run's soft clip, as "
                    "crosscheck --clip (default: the shipped parameters)")
    a = ap.parse_args(argv)
    got = control_positions(a.report, a.out, a.n_boot, a.n_perm)
    if a.uninterrupted:
        from experiments.floor_jumps import clip_params

        got["uninterrupted"] = uninterrupted(a.report, a.out, a.uninterrupted, clip_params(None, a.clip))
    got = finite(got)
    if a.json:
        write_json(a.json, got, indent=1)
    for name, d in got["detectors"].items():
        h, x = d["hosts_vs_negatives"], d["odd_sessions_exchanged"]
        print(f"{name}: hosts vs negatives {h['auc']:.3f} [{h['ci'][0]:.3f}, {h['ci'][1]:.3f}]; odd sessions' roles "
              f"exchanged {x['auc']:.3f} [{x['ci'][0]:.3f}, {x['ci'][1]:.3f}]")
        r = d["random_roles"]
        print(f"   mean within-session AUC {r['mean_within_session_auc']:.3f}; random roles {r['null_mean']:.3f} +- "
              f"{r['null_sd']:.3f}, P(>= observed) {r['p_at_or_above']:.4f}, P(<= observed) {r['p_at_or_below']:.4f}")
        print(f"   median score by start (s), negatives {d['median_score_negatives']}")
        print(f"   hosts {d['median_score_hosts']}")
    if "uninterrupted" in got:
        u = got["uninterrupted"]
        print(f"{u['detector']}: within-session AUC, mean over test sessions: cut-continued "
              f"{u['mean_cut_continued']:.3f}, uninterrupted {u['mean_uninterrupted']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
