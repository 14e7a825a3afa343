"""``raven2-twin realcheck``: the twin against real 1 kHz RAVEN II recordings.

Imports nothing heavy at module level (the CLI starts fast); the checks load in ``run``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from experiments.jsonio import finite
from twin.resources import data_dir

#: The vendored excerpt (data/README.md), the default --uiuc folder.
DEFAULT_UIUC_DIR = data_dir()


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``realcheck`` subcommand."""
    p = subparsers.add_parser("realcheck", help="DAC-to-motion and servo checks on real 1 kHz RAVEN II recordings")
    p.add_argument("--uiuc", type=Path, default=DEFAULT_UIUC_DIR,
                   help="folder with files named and laid out as the UIUC raven2_sim recordings "
                        "(any subset; default: the vendored data/uiuc_raven2_sim)")
    p.add_argument("--params", default="shipped",
                   help="twin parameter file to check, 'shipped' for the shipped calibration (models/raven2_params.json; "
                   "default) or 'facts' for TwinParams() (the facts' values, nothing fitted)")
    p.add_argument("--json", type=Path, required=True, help="write the result as JSON")
    p.add_argument("--trace-dir", type=Path, default=None,
                   help="write realcheck_dac.csv and realcheck_servo.csv (one row per input row) here")
    p.set_defaults(func=run)


def _fmt(x: float | None, w: int = 7, p: int = 3) -> str:
    return f"{'-':>{w}}" if x is None else f"{x:>{w}.{p}f}"


def run(args: argparse.Namespace) -> int:
    """Run the checks, print the table, write JSON (and traces)."""
    from calibration.realcheck import realcheck
    from twin.atomic import write_text
    from twin.params import TwinParams

    params = {"facts": TwinParams, "shipped": TwinParams.default}.get(args.params, lambda: TwinParams.load(args.params))()
    result = realcheck(args.uiuc, params, args.trace_dir, params_label=str(args.params))
    print(f"realcheck of {args.params} on {args.uiuc}")
    for what, why in result["skipped"].items():
        print(f"  skipped {what}: {why}")
    if "dac" in result:
        d = result["dac"]
        print(f"DAC to motion ({d['rows']} rows; fit rows {d['parts']['fit'][0]}-{d['parts']['fit'][1]}, held out "
              f"{d['parts']['held_out'][0]}-{d['parts']['held_out'][1]}; {d['excluded_rows_dac_all_zero']} rows with "
              f"all DAC zero excluded)")
        print(f"{'motor':>5} {'part':>9} {'R2 100ms':>9} {'corr open':>9} {'Li corr':>8} {'|Li|':>6}")
        for k, entry in d["motors"].items():
            for part in ("fit", "held_out"):
                e = entry[part]
                li = e.get("li_velocity_corr")
                print(f"{k:>5} {part:>9} {_fmt(e['velocity_r2_h100'], 9)} {_fmt(e['velocity_corr_open'], 9)} "
                      f"{_fmt(li, 8)} {_fmt(None if li is None else abs(li), 6)}")
            first = entry["open_loop_first_row_at_joint_limit"]
            if first is not None:
                li_b = entry.get("li_velocity_corr_before_limit")
                print(f"      open loop at its joint limit from row {first} ({entry['open_loop_rows_at_joint_limit']} "
                      f"rows); before it: corr {entry['velocity_corr_open_before_limit']:.3f}"
                      + ("" if li_b is None else f", Li {li_b:.3f}"))
    if "servo" in result:
        s = result["servo"]
        ex = s["excluded"]
        print(f"Servo, motor 0 ({s['rows']} rows; excluded: {ex['outside_software_limits']} outside the software "
              f"limits, {ex['recovery']} recovering, {ex['frozen_setpoint']} frozen set point)")
        print(f"{'part':>9} {'rows':>5} {'lead ms robot/twin':>19} {'reduction robot/twin':>21} "
              f"{'SD deg robot/twin':>18} {'err R2':>7}")
        for part in ("fit", "held_out"):
            e = s[part]
            r, t = e["robot"], e["twin"]
            print(f"{part:>9} {e['rows_scored']:>5} {r['lead_ms']:>9.0f}/{t['lead_ms']:<9.0f} "
                  f"{r['alignment_sd_reduction']:>10.3f}/{t['alignment_sd_reduction']:<10.3f} "
                  f"{r['tracking_sd_motor_deg']:>8.1f}/{t['tracking_sd_motor_deg']:<9.1f} {e['tracking_error_r2']:>7.3f}")
    if "transmission" in result:
        t = result["transmission"]
        print(f"Transmission on test_joint123.csv: shoulder ratio {t['shoulder_ratio_fitted']:.3f} "
              f"(facts {t['shoulder_ratio_facts']:.2f}); coupling gap J1/J2 {t['max_gap_deg_j1_j2'][0]:.4f}/"
              f"{t['max_gap_deg_j1_j2'][1]:.4f} deg, J3 {t['max_gap_mm_j3']:.4f} mm")
    write_text(args.json, json.dumps(finite(result), indent=2, allow_nan=False))
    return 0
