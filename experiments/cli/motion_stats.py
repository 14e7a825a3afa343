"""``python -m experiments.cli.motion_stats``: the surgeon-motion statistics of twin.commands
(docs/motion.md) written as JSON, with their table and figure; ``--teleop-stats``: the older
joint-space statistics. (The committed ``results/motion_stats.json`` and ``teleop_stats.json``
name ``python -m twin.commands``, where this main lived when they were made.)"""

from __future__ import annotations

from pathlib import Path

from twin.commands import (
    MOTION_BANDS_HZ,
    MOTION_SMOOTH_HZ,
    MOTION_STILL_MM_S,
    MOTION_TRIM_S,
    MOTION_UNITS,
    MOTION_WELCH,
    TELEOP_MOTION,
    TELEOP_MOVE_S,
    TELEOP_PAUSE_S,
    TELEOP_SPEED_RMS,
    TREMOR_DEG,
    generated_motion_statistics,
    measured_teleop_statistics,
    motion_figure,
    motion_report,
    motion_statistics,
    real_motion_halves,
    teleop_fold,
    teleop_statistics,
    tip_derivatives,
)


def _format_table(rows: list[dict]) -> str:
    lines = [f"{'statistic':<18} {'real fit':>10} {'real check':>10} {'teleop':>10} {'/fit':>6} {'/check':>6}  "
             f"{'teleop-fold':>11}"]
    for r in rows:
        mark = "" if r["within_25pct_of_check"] else "  *"
        lines.append(f"{r['statistic']:<18} {r['real_fit']:>10.4g} {r['real_check']:>10.4g} {r['teleop']:>10.4g} "
                     f"{r['ratio_fit']:>6.2f} {r['ratio_check']:>6.2f}  {r['teleop_fold']:>11.4g}{mark}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m experiments.cli.motion_stats --motion-stats FILE [--figure FILE.png]``: the surgeon-motion
    comparison (``motion_report``: the real run's fit and check halves, ``teleop``, ``teleop-fold``)
    as JSON, its table printed, and the figure; ``--teleop-stats FILE``: the older joint-space
    statistics (``teleop_statistics``) of the real run and ``teleop_fold``."""
    import argparse
    import json

    ap = argparse.ArgumentParser(prog="python -m experiments.cli.motion_stats")
    ap.add_argument("--motion-stats", metavar="FILE.json", help="write the motion comparison as JSON")
    ap.add_argument("--figure", metavar="FILE.png", help="with --motion-stats: draw spectra and speed histograms")
    ap.add_argument("--teleop-stats", metavar="FILE", help="write the joint-space statistics of the real run and teleop-fold")
    args = ap.parse_args(argv)
    if not args.motion_stats and not args.teleop_stats:
        ap.error("nothing to do: give --motion-stats FILE (and --figure FILE.png) or --teleop-stats FILE")
    if args.figure and not args.motion_stats:
        ap.error("--figure needs --motion-stats")
    if args.teleop_stats:
        out = {"command": "python -m experiments.cli.motion_stats --teleop-stats " + args.teleop_stats,
               "real": measured_teleop_statistics(),
               "synthetic_teleop": [teleop_statistics(teleop_fold(60.0, seed)) for seed in range(4)],
               "TREMOR_DEG": TREMOR_DEG, "TELEOP_SPEED_RMS": TELEOP_SPEED_RMS.tolist(),
               "TELEOP_MOVE_S": TELEOP_MOVE_S, "TELEOP_PAUSE_S": TELEOP_PAUSE_S}
        Path(args.teleop_stats).write_text(json.dumps(out, indent=1) + "\n")
        real = out["real"]
        print(f"real run: tremor {real['tremor_rms']} (J1 deg, J2 deg, J3 mm), speed RMS {real['speed_rms']}, "
              f"moving {real['moving_fraction']}")
    if args.motion_stats:
        from dataclasses import asdict

        report = motion_report()
        cmd = (f"python -m experiments.cli.motion_stats --motion-stats {args.motion_stats}"
               + (f" --figure {args.figure}" if args.figure else ""))
        doc = {"command": cmd,
               "definitions": {"derivatives": plain_doc(tip_derivatives), "statistics": plain_doc(motion_statistics),
                               "halves": plain_doc(real_motion_halves), "generated": plain_doc(generated_motion_statistics),
                               "smooth_hz": MOTION_SMOOTH_HZ, "still_mm_s": MOTION_STILL_MM_S, "trim_s": MOTION_TRIM_S,
                               "bands_hz": MOTION_BANDS_HZ, "welch_samples": MOTION_WELCH, "units": MOTION_UNITS},
               "teleop_motion": asdict(TELEOP_MOTION),
               **{k: v for k, v in report.items() if not k.startswith("_")}}
        Path(args.motion_stats).write_text(json.dumps(doc, indent=1) + "\n")
        print(_format_table(report["table"]))
        n_ok = sum(r["within_25pct_of_check"] for r in report["table"])
        print(f"{n_ok} of {len(report['table'])} statistics within +-25 % of the check half (* outside); "
              f"peak 1 ms command acceleration, deg/s^2: {report['peak_command_acceleration_deg_s2']}")
        if args.figure:
            motion_figure(report, args.figure)
            print(f"figure: {args.figure}")
    return 0


def plain_doc(obj: object) -> str:
    """An object's docstring on one line."""
    return " ".join((obj.__doc__ or "").split())


if __name__ == "__main__":
    raise SystemExit(main())
