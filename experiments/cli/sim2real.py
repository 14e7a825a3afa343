"""``raven2-twin sim2real``: the shipped detectors' clean scores on real recordings beside the twin
replaying the same inputs (experiments/sim2real.py, docs/sim2real.md).

Imports nothing heavy at module level (the CLI starts fast); the study loads in ``run``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.cli import add_recording_options
from experiments.jsonio import json_text
from twin.resources import data_dir, shipped_detectors_dir

#: The vendored excerpt (data/README.md), the default --uiuc folder.
DEFAULT_UIUC_DIR = data_dir()


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``sim2real`` subcommand."""
    p = subparsers.add_parser("sim2real", help="the shipped detectors' clean scores on real recordings against the twin's")
    add_recording_options(p, "to replay")
    p.add_argument("--detectors", type=Path, default=shipped_detectors_dir(),
                   help="folder of fitted detectors (default: the shipped models/detectors)")
    p.add_argument("--rig", default="uiuc-2015", help="the RAVEN build the twin runs (default uiuc-2015, the recordings' own)")
    p.add_argument("--json", type=Path, required=True, help="write the result as JSON")
    p.add_argument("--trace-dir", type=Path, required=True,
                   help="write sim2real_<detector>.csv (t_s,score_real,score_twin; one row per scored window) here")
    p.set_defaults(func=run)


def command_line(args: argparse.Namespace) -> str:
    """The command that reproduces ``args`` (options at their default left out)."""
    words = ["raven2-twin sim2real"]
    if Path(args.uiuc) != DEFAULT_UIUC_DIR:
        words.append(f"--uiuc {args.uiuc}")
    if args.params != "shipped":
        words.append(f"--params {args.params}")
    if Path(args.detectors) != shipped_detectors_dir():
        words.append(f"--detectors {args.detectors}")
    if args.rig != "uiuc-2015":
        words.append(f"--rig {args.rig}")
    return " ".join([*words, f"--json {args.json}", f"--trace-dir {args.trace_dir}"])


def run(args: argparse.Namespace) -> int:
    """Score, print the table, write JSON and traces."""
    import time

    from experiments.sim2real import sim2real, table
    from twin.atomic import write_text
    from twin.params import TwinParams
    from twin.rig import get_rig
    from twin.throughput import mj_step_rate

    get_rig(args.rig)  # a clear error before anything runs
    t0 = time.perf_counter()
    params = {"facts": TwinParams, "shipped": TwinParams.default}.get(args.params, lambda: TwinParams.load(args.params))()
    result = sim2real(args.uiuc, params, args.detectors, args.trace_dir, rig=args.rig)
    result["params"] = str(args.params)
    result["detectors_dir"] = str(args.detectors)
    result["wall_s"] = time.perf_counter() - t0
    result["command"] = command_line(args)
    result["mj_step_per_s"] = mj_step_rate("unloaded", 5.0)
    result["mj_step_rule"] = "twin.throughput.mj_step_rate('unloaded', 5.0) after the scores, same run, single thread"
    print(f"sim2real of {args.params} on {args.uiuc}, rig {args.rig}, windows at {result['log_rate_hz']:g} rows/s "
          f"(frames of {result['frame_ticks']} ticks, every frame a window start); ratio twin / real, band "
          f"{result['ratio_band'][0]}-{result['ratio_band'][1]} at p50 and p99")
    print(table(result))
    for name, e in result["detectors"].items():
        print(f"{name} per channel (p50 / p99 of each window's max |normalised residual|, real vs twin): "
              + "; ".join(f"{c} {v['real']['p50']:.3f}/{v['real']['p99']:.3f} vs {v['twin']['p50']:.3f}/{v['twin']['p99']:.3f}"
                          for c, v in e["per_channel"].items()))
    for name, why in result["skipped"].items():
        print(f"skipped {name}: {why}")
    for name, why in result["not_scored"].items():
        print(f"not scored {name}: {why}")
    print(f"wall {result['wall_s']:.1f} s; raw mj_step {result['mj_step_per_s']:,.0f}/s")
    write_text(args.json, json_text(result))
    return 0
