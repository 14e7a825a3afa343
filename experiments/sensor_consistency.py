"""How the consistency detector's clean score moves with the fitted UIUC sensor (twin.sensor).

``python -m experiments.sensor_consistency --json results/sensor_consistency.json``: three clean
8 s sweeps on the ``uiuc-2015`` rig (500 g), logged through the ``exact`` and the fitted
``uiuc-2015`` sensor; the detector (default config) is fitted on the clean windows of seeds 1-2
and scores the clean windows of seed 3, for each pair (trained on, scored on) of sensors. A quick
measurement of the floor's scale, not a campaign: 2 training sessions, about 50 windows scored.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from detectors.consistency import RESIDUALS, Consistency
from detectors.windows import concat, make_windows
from twin.commands import sweep
from twin.params import TwinParams
from twin.telemetry import resample_hold
from twin.trial import run_trials

SEEDS_TRAIN, SEED_TEST, SECONDS = (1, 2), 3, 8.0


def main(argv: list[str] | None = None) -> int:
    """Run, print and optionally write the scores."""
    ap = argparse.ArgumentParser(prog="python -m experiments.sensor_consistency")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    cmds = [sweep(SECONDS, seed=s) for s in (*SEEDS_TRAIN, SEED_TEST)]
    windows = {}
    for sensor in ("exact", "uiuc-2015"):
        p = dataclasses.replace(TwinParams.default(), rig="uiuc-2015", sensor=sensor)
        trials = run_trials(cmds, [None] * len(cmds), "500g", p, threads=2)
        rate = p.log_rate_hz
        windows[sensor] = [make_windows(resample_hold(t.clean, rate, origin=0.0), f"s{i}") for i, t in enumerate(trials)]
    out: dict = {"command": "python -m experiments.sensor_consistency --json results/sensor_consistency.json",
                 "rig": "uiuc-2015", "load": "500g", "seconds": SECONDS, "train_seeds": list(SEEDS_TRAIN),
                 "test_seed": SEED_TEST, "scores": {}, "scale_coupling_counts": {}}
    for trained in windows:
        det = Consistency().fit(concat(windows[trained][:2]))
        scale = det.norm_.to_dict()
        out["scale_coupling_counts"][trained] = dict(zip(RESIDUALS[:3], [float(v) for v in np.asarray(scale["std"])[:3]]))
        for scored in windows:
            s = det.score(windows[scored][2])
            q = {k: float(v) for k, v in zip(("p50", "p99", "max"), np.percentile(s, [50, 99, 100]))}
            out["scores"][f"trained_{trained}_scored_{scored}"] = {**q, "windows": len(s)}
            print(f"trained on {trained:9s} scored on {scored:9s}: " + ", ".join(f"{k} {v:.3f}" for k, v in q.items()))
    print("coupling scale (counts, J1-J3):", out["scale_coupling_counts"])
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
