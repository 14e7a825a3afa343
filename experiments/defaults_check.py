"""Do the defaults hold together? ``raven2-twin simulate`` with no options, then ``raven2-twin identify``
on what it wrote, on fresh seeds, against the published signatures.

This is the path a user runs, through the command line itself (not the library behind it): the
log is written at the twin's own row rate and read back from disk, and ``identify`` reads the rate
from its timestamps. Each seed is one default session (the README's main job, a 60 s sweep at
500 g by default); the table has, per signature, each seed's value, their mean and SD, and whether
the mean is within the published tolerance.

    python -m experiments.defaults_check --seeds 5 --json results/defaults_check.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

#: First seed of the check's sessions: far from the calibration's (100-123) and held-out (1100+) seeds.
FIRST_SEED = 5000


def run_defaults(seeds: list[int], duration: float | None = None, work: Path | None = None) -> dict:
    """simulate (defaults, or ``--duration``) + identify per seed, through ``experiments.cli.main``."""
    from calibration.fit import RATE_TARGETS, _within
    from calibration.targets import signatures_of
    from experiments.cli import main
    from twin.params import TwinParams

    params = TwinParams.default()
    per_seed = []
    with tempfile.TemporaryDirectory(dir=work) as tmp:
        for seed in seeds:
            log, ident = Path(tmp) / f"s{seed}.csv", Path(tmp) / f"s{seed}.json"
            extra = [] if duration is None else ["--duration", f"{duration:g}"]
            if main(["simulate", "--seed", str(seed), "--out", str(log), *extra]) != 0:
                raise RuntimeError(f"simulate --seed {seed} failed")
            if main(["identify", str(log), "--json", str(ident)]) != 0:
                raise RuntimeError(f"identify of seed {seed} failed")
            doc = json.loads(ident.read_text())
            per_seed.append({"seed": seed, "rate_hz": doc["rate_hz"], "signatures": signatures_of(doc),
                             "status": [e.get("status") for e in doc["joints"]]})
    rows = []
    for s in RATE_TARGETS:
        v = np.array([np.nan if p["signatures"].get((s.name, s.joint)) is None else p["signatures"][(s.name, s.joint)]
                      for p in per_seed], float)
        ok = np.isfinite(v)
        mean = float(v[ok].mean()) if ok.any() else None
        rows.append({"signature": s.name, "joint": s.joint, "target": s.target, "tolerance": s.tolerance,
                     "values": [None if not np.isfinite(x) else float(x) for x in v], "mean": mean,
                     "sd": float(v[ok].std(ddof=1)) if ok.sum() > 1 else None, "within": _within(mean, s),
                     "fraction_within": float(np.mean([_within(x, s) for x in v]))})
    return {"params": params.calibration.get("version", "shipped"), "log_rate_hz": params.log_rate_hz,
            "seeds": seeds, "duration_s": duration, "rates_read_hz": [p["rate_hz"] for p in per_seed],
            "status": {p["seed"]: p["status"] for p in per_seed}, "table": rows,
            "within": sum(r["within"] for r in rows), "of": len(rows)}


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python -m experiments.defaults_check --seeds N --json FILE``."""
    from experiments.jsonio import write_json

    ap = argparse.ArgumentParser(prog="python -m experiments.defaults_check", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="fresh seeds, one default session each (default 5)")
    ap.add_argument("--duration", type=float, default=None, help="session length, s (default: simulate's own)")
    ap.add_argument("--json", type=Path, required=True, help="write the table here")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error("--seeds must be >= 1")
    t0 = time.perf_counter()
    report = run_defaults(list(range(FIRST_SEED, FIRST_SEED + args.seeds)), args.duration)
    report["wall_s"] = time.perf_counter() - t0
    report["command"] = "python -m experiments.defaults_check " + " ".join(argv or [])
    k = float(np.degrees(1.0))
    print(f"simulate (defaults) + identify, {args.seeds} fresh seeds, logs at {report['log_rate_hz']:g} rows/s")
    print(f"{'signature':<34}{'joint':>5}{'target':>9}{'mean':>9}{'sd':>8}{'tol':>7}  within")
    for r in report["table"]:
        f = k if r["signature"].endswith("_sd") else 1.0
        mean = "-" if r["mean"] is None else f"{r['mean'] * f:.3f}"
        sd = "-" if r["sd"] is None else f"{r['sd'] * f:.3f}"
        name = r["signature"] + (" (deg)" if f != 1.0 else "")
        print(f"{name:<34}{r['joint']:>5}{r['target'] * f:>9.3f}{mean:>9}{sd:>8}{r['tolerance'] * f:>7.3f}  {r['within']}")
    print(f"within tolerance: {report['within']}/{report['of']} ({report['wall_s']:.0f} s)")
    write_json(args.json, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
