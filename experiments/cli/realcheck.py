"""``raven2-twin realcheck``: the twin against real 1 kHz RAVEN II recordings.

Imports nothing heavy at module level (the CLI starts fast); the checks load in ``run``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from experiments.cli import add_recording_options
from experiments.jsonio import finite
from twin.resources import data_dir

#: The vendored excerpt (data/README.md), the default --uiuc folder.
DEFAULT_UIUC_DIR = data_dir()


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``realcheck`` subcommand."""
    p = subparsers.add_parser("realcheck", help="DAC-to-motion and servo checks on real 1 kHz RAVEN II recordings")
    add_recording_options(p, "to check")
    p.add_argument("--json", type=Path, required=True, help="write the result as JSON")
    p.add_argument("--rig", default="uiuc-2015",
                   help="the RAVEN software build to replay and run the recordings on (twin.rig: uiuc-2015, the "
                   "build that recorded them, default; public-logs; legacy, the twin before the rigs)")
    p.add_argument("--no-tool-pd", action="store_true",
                   help="leave the four tool motors unpowered during the DAC replay (default: under the rig's PD, "
                   "their set points following the measured insertion)")
    p.add_argument("--warmup-ticks", type=int, default=50,
                   help="ticks of recorded DAC each 100 ms restart runs first to build the cable stretch the recording "
                   "does not show (default 50; 0: restart at the rigid coupling, the replay before the rigs)")
    p.add_argument("--trace-dir", type=Path, default=None,
                   help="write realcheck_dac.csv and realcheck_servo.csv (one row per input row) here")
    p.set_defaults(func=run)


def _fmt(x: float | None, w: int = 7, p: int = 3) -> str:
    return f"{'-':>{w}}" if x is None else f"{x:>{w}.{p}f}"


def _loo(pair: list) -> str:
    lo, hi = pair
    return "-" if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)) else f"{lo:.3f} to {hi:.3f}"


def run(args: argparse.Namespace) -> int:
    """Run the checks, print the table, write JSON (and traces)."""
    import time

    from calibration.realcheck import realcheck
    from twin.atomic import write_text
    from twin.params import TwinParams
    from twin.rig import get_rig

    get_rig(args.rig)  # a clear error before anything runs
    if not 0 <= args.warmup_ticks <= 100:
        raise ValueError(f"--warmup-ticks: expected 0 to 100 ticks, got {args.warmup_ticks}")
    t0 = time.perf_counter()
    params = {"facts": TwinParams, "shipped": TwinParams.default}.get(args.params, lambda: TwinParams.load(args.params))()
    result = realcheck(args.uiuc, params, args.trace_dir, params_label=str(args.params), rig=args.rig,
                       tool_pd=not args.no_tool_pd, warm=args.warmup_ticks)
    result["wall_s"] = time.perf_counter() - t0
    import sys

    from twin.throughput import mj_step_rate

    result["command"] = "raven2-twin " + " ".join(sys.argv[1:])
    result["mj_step_per_s"] = mj_step_rate("unloaded", 5.0)
    result["mj_step_rule"] = "twin.throughput.mj_step_rate('unloaded', 5.0) after the checks, same run, single thread"
    print(f"realcheck of {args.params} on {args.uiuc}, rig {args.rig}"
          f"{'' if args.no_tool_pd else ' (tool motors under their PD)'}")
    for what, why in result["skipped"].items():
        print(f"  skipped {what}: {why}")
    if "dac" in result:
        d = result["dac"]
        print(f"DAC to motion ({d['rows']} rows; fit rows {d['parts']['fit'][0]}-{d['parts']['fit'][1]}, held out "
              f"{d['parts']['held_out'][0]}-{d['parts']['held_out'][1]}; {d['excluded_rows_dac_all_zero']} rows with "
              f"all DAC zero excluded)")
        print(f"restart state: {d['restart_state']}; warm-up {d['warmup_ticks']} ticks; DAC acts {d['dac_latency_ticks']} "
              "tick(s) after its row")
        alt = "without" if d["tool_pd"] else "with"
        print(f"{'motor':>5} {'part':>9} {'R2 100ms':>9} {'persist R2':>10} {'skill':>9} {'leave-1-segment-out':>19} "
              f"{'skill ' + alt + ' tool PD':>22} {'corr open':>9} {'Li corr':>8} {'|Li|':>6}")
        for k, entry in d["motors"].items():
            for part in ("fit", "held_out"):
                e = entry[part]
                li = e.get("li_velocity_corr")
                print(f"{k:>5} {part:>9} {_fmt(e['velocity_r2_h100'], 9)} {_fmt(e['persistence_r2_h100'], 10)} "
                      f"{_fmt(e['skill_h100'], 9)} {_loo(e['skill_h100_leave_one_segment_out']):>19} "
                      f"{_fmt(e[f'skill_h100_{alt}_tool_pd'], 22)} "
                      f"{_fmt(e['velocity_corr_open'], 9)} {_fmt(li, 8)} {_fmt(None if li is None else abs(li), 6)}")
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
        print(f"engine {s['engine']} on rig {s['rig']}; best pure delay of the set point (fit part) {s['pure_delay_ms']:.0f} ms")
        print(f"{'part':>9} {'rows':>5} {'lead ms robot/twin':>19} {'reduction robot/twin':>21} "
              f"{'SD deg robot/twin':>18} {'err R2':>7} {'delay R2':>8} {'skill/delay':>11}")
        for part in ("fit", "held_out"):
            e = s[part]
            r, t = e["robot"], e["twin"]
            print(f"{part:>9} {e['rows_scored']:>5} {r['lead_ms']:>9.0f}/{t['lead_ms']:<9.0f} "
                  f"{r['alignment_sd_reduction']:>10.3f}/{t['alignment_sd_reduction']:<10.3f} "
                  f"{r['tracking_sd_motor_deg']:>8.1f}/{t['tracking_sd_motor_deg']:<9.1f} {e['tracking_error_r2']:>7.3f} "
                  f"{_fmt(e['pure_delay_r2'], 8)} {_fmt(e['skill_over_pure_delay'], 11)}")
        gv = s["gravity_in_tracking_error"]
        print("gravity in the recorded tracking error (coefficient of G/KP; 1: uncompensated, 0: compensated): "
              + ", ".join(f"{p} {gv[p]['gravity_coefficient']:.2f} (R2 {gv[p]['r2_without_gravity']:.3f} -> "
                          f"{gv[p]['r2_with_gravity']:.3f})" for p in ("fit", "held_out")))
    if "transmission" in result:
        t = result["transmission"]
        print(f"Transmission on test_joint123.csv: shoulder ratio {t['shoulder_ratio_fitted']:.3f} "
              f"(facts {t['shoulder_ratio_facts']:.2f}); coupling gap J1/J2 {t['max_gap_deg_j1_j2'][0]:.4f}/"
              f"{t['max_gap_deg_j1_j2'][1]:.4f} deg, J3 {t['max_gap_mm_j3']:.4f} mm")
    print(f"wall {result['wall_s']:.1f} s; raw mj_step {result['mj_step_per_s']:,.0f}/s")
    write_text(args.json, json.dumps(finite(result), indent=2, allow_nan=False))
    return 0
