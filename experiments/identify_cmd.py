"""``raven2-twin identify``: servo identification of one or more 252-column logs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from calibration.identify import identify
from calibration.targets import PAPER_NA, PAPER_NB
from twin.atomic import write_text


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``identify`` subcommand."""
    p = subparsers.add_parser("identify", help="lead, ARX, DC gain, ETFE, validation and torque fit of J1-J3")
    p.add_argument("paths", nargs="+", type=Path, help="252-column logs (one session each; the split is by session)")
    p.add_argument("--json", type=Path, default=None, help="write the result as JSON")
    p.add_argument("--select-orders", action="store_true",
                   help=f"choose ARX orders on held-out data instead of the paper's na={PAPER_NA}, nb={PAPER_NB}")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Read the logs, identify, print a table and write JSON."""
    from twin.dataset import read_log_cached

    sessions = [read_log_cached(p) for p in args.paths]
    na, nb = (None, None) if args.select_orders else (PAPER_NA, PAPER_NB)
    result = identify(sessions, na, nb)
    result["files"] = [str(p) for p in args.paths]
    print(f"rate {result['rate_hz']:.2f} Hz, {result['frames']} frames, {result['sessions']} session(s), split {result['split']}")
    print(f"{'joint':>5} {'lead':>5} {'reduct':>7} {'na/nb/d':>8} {'R2 pos':>9} {'R2 disp':>8} {'DC':>7} {'rise90':>6} "
          f"{'|H| 1Hz arx/etfe':>17} {'coh':>5} {'white':>5} {'tm R2':>6}  status")
    for e in result["joints"]:
        if "arx" not in e:
            print(f"{e['joint']:>5}  {e['status']}")
            continue
        a, f, t = e["arx"], e["etfe"], e["torque_motion"]
        print(f"{e['joint']:>5} {e['lead_frames']:>5} {e['lead_residual_reduction']:>7.3f} {a['na']}/{a['nb']}/{a['delay']:<4} "
              f"{a['r2_position']:>9.6f} {a['r2_displacement']:>8.3f} {a['dc_gain']:>7.4f} {a['rise90_frames']!s:>6} "
              f"{f['arx_mag_1hz']:>8.3f}/{f['etfe_mag_1hz']:<8.3f} {f['coherence_1hz']:>5.2f} {e['whiteness_ok']!s:>5} "
              f"{t['r2']:>6.3f}  {e['status']}")
    if args.json is not None:
        write_text(args.json, json.dumps(result, indent=2))
    return 0
