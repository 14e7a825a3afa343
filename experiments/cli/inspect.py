"""``raven2-twin inspect PATH [--json FILE]``: what a 252-column log (or a folder of them) holds.

For a file: row count, duration, row rate from the timestamps, per-field ranges (degrees for
rotary joints and motor angles, m for insertion, mm for the tip, Nm, DAC counts) and three
consistency checks: reported and desired joints within the software limits, judged as the
software does (it limits only the inverse kinematics' output, so overshoot is reported with its
size and fails only beyond 5 deg, 12.5 mm on the insertion); reported J1-J3
against the external encoders (correlation, judged only where the joint moved at least 1 deg
on J1, J2 or 5 mm on J3; mean offset, largest difference); the logged tip (pos) against
forward kinematics of the reported joints (largest error, mm). For a folder: one line per
discovered session.

Exit status: 0 when every check passes (or cannot be judged), 1 when a check fails (0 with
--lenient), 2 with the error on a bad file or folder.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from experiments.cli import (
    EXIT_CHECK_FAILED,
    UsageError,
    add_mkdir_option,
    add_read_options,
    check_output,
    fail,
    plain,
    source_constant,
)
from experiments.jsonio import write_json
from twin.kinematics import LOWER, MM_PER_M, UPPER, display_unit, tip_position
from twin.timebase import MS_PER_S, TICKS_PER_S
from twin.transmission import JOINTS, POSITIONING

if TYPE_CHECKING:
    from twin.telemetry import Telemetry

#: Largest allowed row interval by default, s (twin.logformat.MAX_GAP_S, read without importing pyarrow).
MAX_GAP_S: float = source_constant("twin.logformat", "MAX_GAP_S")

#: Largest |FK(reported joints) - logged tip| that passes, mm.
TIP_TOLERANCE_MM = 1.0
#: Smallest correlation of reported J1-J3 with the external encoders that passes.
MIN_ENCODER_CORRELATION = 0.99
#: Smallest range of motion (deg on J1, J2; mm on J3) for the correlation to be judged.
MIN_CORRELATION_RANGE = (1.0, 1.0, 5.0)
#: Joint-limit tolerance (rad or m) for rounding at the boundary.
LIMIT_TOLERANCE = 1e-9
#: Overshoot beyond the software limits that passes, deg on the rotary joints. The RAVEN software
#: limits only the inverse kinematics' output (raven2_sim ``apply_joint_limits``; the uw master
#: copy has even that call commented out): nothing bounds the measured joints. Two measurements
#: (``python -m experiments.cli.inspect --margin-evidence``, results/motion_stats.inspect_margin.json,
#: docs/motion.md): the real teleoperated run (data/uiuc_raven2_sim/teleop_range.csv) held its
#: elbow up to 2.7 deg below its 45 deg limit whatever tool angle is assumed, and the twin
#: replaying that run (uiuc-teleop) overshoots the elbow limit by up to 2.6 deg where the
#: saturated set point stops at it. 5 deg is about twice both.
LIMIT_MARGIN_DEG = 5.0
#: The same margin on the insertion, mm: the tip displacement of 5 deg at the real run's median
#: depth past the RCM (0.143 m), 12.5 mm (neither the real run nor the twin overshoots the
#: insertion limits).
LIMIT_MARGIN_MM = 12.5

_DEG = 180.0 / np.pi
#: Field -> (display unit per joint column, scale per column) for the range table.
_JOINT_UNITS = ["deg", "deg", "m", "deg", "deg", "deg", "deg"]
_JOINT_SCALE = np.array([_DEG, _DEG, 1.0, _DEG, _DEG, _DEG, _DEG])


def _display(tel: Telemetry) -> dict[str, tuple[list[str], list[str], np.ndarray]]:
    """Field -> (column names, units, values in display units)."""
    motors = [f"{j}_motor" for j in JOINTS]
    return {
        "jpos": (list(JOINTS), _JOINT_UNITS, tel.jpos * _JOINT_SCALE),
        "jpos_d": (list(JOINTS), _JOINT_UNITS, tel.jpos_d * _JOINT_SCALE),
        "jvel": (list(JOINTS), [u + "/s" for u in _JOINT_UNITS], tel.jvel * _JOINT_SCALE),
        "mpos": (motors, ["deg"] * 7, tel.mpos * _DEG),
        "mpos_d": (motors, ["deg"] * 7, tel.mpos_d * _DEG),
        "mvel": (motors, ["deg/s"] * 7, tel.mvel * _DEG),
        "tau": (motors, ["Nm"] * 7, tel.tau),
        "dac": (motors, ["counts"] * 7, np.asarray(tel.dac, float)),
        "enc": (["J1", "J2", "J3"], ["deg", "deg", "m"], tel.enc * _JOINT_SCALE[:3]),
        "tip": (["x", "y", "z"], ["mm"] * 3, tel.tip * MM_PER_M),
    }


#: Per joint: (display unit, scale from SI) of an overshoot, and the margin in that unit.
_OVERSHOOT_UNITS = [display_unit(k) for k in range(len(JOINTS))]
_MARGINS = np.array([LIMIT_MARGIN_MM if k == 2 else LIMIT_MARGIN_DEG for k in range(len(JOINTS))])


def _limits_check(tel: Telemetry) -> dict[str, Any]:
    """Overshoot of reported and desired joints beyond the software limits: rows outside, the
    largest overshoot per joint (deg, insertion mm), pass while none exceeds the margin
    (``LIMIT_MARGIN_DEG``, ``LIMIT_MARGIN_MM``)."""
    out: dict[str, Any] = {"margin": {"rotary_deg": LIMIT_MARGIN_DEG, "insertion_mm": LIMIT_MARGIN_MM}}
    for name in ("jpos", "jpos_d"):
        q = getattr(tel, name)
        over = np.maximum(LOWER - q, 0.0) + np.maximum(q - UPPER, 0.0)
        outside = over > LIMIT_TOLERANCE
        size = over.max(axis=0) * np.array([scale for _, scale in _OVERSHOOT_UNITS])
        per_joint = {j: int(outside[:, k].sum()) for k, j in enumerate(JOINTS)}
        overshoot = {j: {"max": float(size[k]), "unit": _OVERSHOOT_UNITS[k][0]} for k, j in enumerate(JOINTS)}
        beyond = {j: int((over[:, k] * _OVERSHOOT_UNITS[k][1] > _MARGINS[k]).sum()) for k, j in enumerate(JOINTS)}
        out[name] = {"samples_outside": per_joint, "max_overshoot": overshoot, "samples_beyond_margin": beyond,
                     "pass": not any(beyond.values())}
    out["pass"] = all(out[n]["pass"] for n in ("jpos", "jpos_d"))
    return out


def _encoder_check(tel: Telemetry) -> dict[str, Any]:
    out: dict[str, Any] = {}
    verdicts = []
    for k in POSITIONING:
        rep, enc = tel.jpos[:, k], tel.enc[:, k]
        unit, scale = display_unit(k)
        diff = (enc - rep) * scale
        r = float(np.corrcoef(rep, enc)[0, 1]) if rep.std() > 0 and enc.std() > 0 else None
        moved = float(np.ptp(rep) * scale)
        ok = None if r is None or moved < MIN_CORRELATION_RANGE[k] else r >= MIN_ENCODER_CORRELATION
        verdicts.append(ok)
        out[JOINTS[k]] = {
            "correlation": r,
            "range_of_motion": moved,
            "mean_offset": float(diff.mean()),
            "max_abs_difference": float(np.abs(diff).max()),
            "unit": unit,
            "pass": ok,
        }
    judged = [v for v in verdicts if v is not None]
    out["pass"] = all(judged) if judged else None
    return out


def _tip_check(tel: Telemetry) -> dict[str, Any]:
    err = np.linalg.norm(tip_position(tel.jpos) - tel.tip, axis=1) * MM_PER_M
    return {"max_error_mm": float(err.max()), "mean_error_mm": float(err.mean()), "pass": bool(err.max() <= TIP_TOLERANCE_MM)}


def inspect_file(
    path: Path | str,
    max_gap_s: float | None = MAX_GAP_S,
    tolerate_truncated_last_row: bool = False,
    cached: bool = False,
    cache_dir: Path | str | None = None,
) -> dict[str, Any]:
    """Summary of one log as a JSON-ready dict (rate from timestamps, ranges, checks); with
    ``cached`` read through the cache in ``cache_dir`` (default: the user's cache folder)."""
    from twin.dataset import read_log_cached_with_report
    from twin.logformat import read_log_with_report

    options = {"max_gap_s": max_gap_s, "tolerate_truncated_last_row": tolerate_truncated_last_row}
    tel, report = read_log_cached_with_report(path, cache_dir, **options) if cached else read_log_with_report(path, **options)
    dt = np.diff(tel.time)
    ranges = {}
    for name, (cols, units, values) in _display(tel).items():
        ranges[name] = {
            c: {"min": float(values[:, k].min()), "max": float(values[:, k].max()), "unit": u}
            for k, (c, u) in enumerate(zip(cols, units))
        }
    checks = {"limits": _limits_check(tel), "encoders": _encoder_check(tel), "tip_fk": _tip_check(tel)}
    return {
        "file": str(report.path),
        "bytes": report.bytes,
        "rows": report.rows,
        "dropped_rows": report.dropped_rows,
        "dropped_reason": report.dropped_reason,
        "start_s": float(tel.time[0]),
        "duration_s": float(tel.time[-1] - tel.time[0]),
        "rate_hz": float(tel.rate_hz) if len(tel) > 1 else None,
        "median_interval_s": float(np.median(dt)) if len(dt) else None,
        "max_interval_s": float(dt.max()) if len(dt) else None,
        "ranges": ranges,
        "checks": checks,
        "pass": all(c["pass"] is not False for c in checks.values()),
    }


def _verdict(ok: bool | None) -> str:
    return "n/a" if ok is None else ("ok" if ok else "FAIL")


def format_file_summary(s: dict[str, Any]) -> str:
    """The summary of ``inspect_file`` as a readable table."""
    rate = "n/a" if s["rate_hz"] is None else f"{s['rate_hz']:.3f} Hz"
    dropped = f" ({s['dropped_rows']} dropped: {s['dropped_reason']})" if s["dropped_rows"] else ""
    lines = [
        f"file      {s['file']}",
        f"size      {s['bytes'] / 1e6:.1f} MB, {s['rows']} rows{dropped}",
        f"duration  {s['duration_s']:.3f} s from t = {s['start_s']:.6f} s",
        f"rate      {rate} (from timestamps; median interval {MS_PER_S * (s['median_interval_s'] or 0):.3f} ms, "
        f"max {MS_PER_S * (s['max_interval_s'] or 0):.3f} ms)",
        "",
        f"{'field':<8} {'column':<16} {'min':>14} {'max':>14}  unit",
    ]
    for name, cols in s["ranges"].items():
        for col, r in cols.items():
            lines.append(f"{name:<8} {col:<16} {r['min']:>14.6g} {r['max']:>14.6g}  {r['unit']}")
    c = s["checks"]
    lines += ["", "checks"]
    margin = c["limits"]["margin"]
    for name in ("jpos", "jpos_d"):
        lim = c["limits"][name]
        bad = [f"{j} {n} rows, up to {lim['max_overshoot'][j]['max']:.3g} {lim['max_overshoot'][j]['unit']}"
               for j, n in lim["samples_outside"].items() if n]
        outside = f" (outside: {', '.join(bad)})" if bad else ""
        lines.append(f"  {name} within software limits + margin ({margin['rotary_deg']:g} deg, {margin['insertion_mm']:g} mm): "
                     f"{_verdict(lim['pass'])}{outside}")
    for j in (JOINTS[k] for k in POSITIONING):
        e = c["encoders"][j]
        r = "n/a (constant)" if e["correlation"] is None else f"{e['correlation']:.6f}"
        why = f" (moved {e['range_of_motion']:.3g} {e['unit']}: too little to judge)" if e["pass"] is None else ""
        lines.append(
            f"  {j} reported vs external encoder: r = {r}, mean offset {e['mean_offset']:.4g} {e['unit']}, "
            f"max |diff| {e['max_abs_difference']:.4g} {e['unit']}: {_verdict(e['pass'])}{why}"
        )
    t = c["tip_fk"]
    lines.append(
        f"  tip FK(jpos) vs pos: max error {t['max_error_mm']:.4g} mm (mean {t['mean_error_mm']:.4g}): {_verdict(t['pass'])}"
    )
    return "\n".join(lines)


def inspect_folder(path: Path | str) -> list[dict[str, Any]]:
    """One dict per discovered session: name, kind, condition, files, hours, bytes."""
    from twin.dataset import discover

    return [
        {
            "name": s.name,
            "kind": s.kind,
            "condition": s.condition,
            "files": [str(f) for f in s.files],
            "hours": list(s.hours),
            "bytes": s.bytes,
        }
        for s in discover(path)
    ]


def format_folder_summary(sessions: list[dict[str, Any]]) -> str:
    """One readable line per session."""
    lines = []
    for s in sessions:
        hours = f" hours {s['hours'][0]}-{s['hours'][-1]}" if s["hours"] else ""
        files = f"{len(s['files']):>2} file(s) {s['bytes'] / 1e6:>9.1f} MB"
        lines.append(f"{s['name']:<60} {s['kind']:<20} {s['condition'] or '-':<24} {files}{hours}")
    return "\n".join(lines)


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``inspect`` on an argparse subparsers object."""
    p = subparsers.add_parser("inspect", help="summarise a 252-column log or a folder of recordings; exit 1 on a failed check",
                              description=plain(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("path", type=Path, metavar="PATH", help="a log file, or a folder laid out like the Dryad deposit")
    p.add_argument("--json", type=Path, default=None, metavar="FILE.json", help="also write the summary as JSON (default: none)")
    p.add_argument("--max-gap", type=float, default=MAX_GAP_S, metavar="S",
                   help=f"largest allowed row interval, s (default {MAX_GAP_S}; 0: no limit)")
    p.add_argument("--cache", action="store_true", help="read through the read cache (default: parse the CSV)")
    add_read_options(p, cache_condition="with --cache: ")
    p.add_argument("--lenient", action="store_true",
                   help="exit 0 even when a consistency check fails (default: exit 1)")
    add_mkdir_option(p)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``inspect``; returns the exit status (0 pass, 1 a failed check, 2 a bad input)."""
    from twin.dataset import DatasetLayoutError
    from twin.logformat import LogFormatError

    try:
        check_output(args.json, "--json", getattr(args, "mkdir", False))
        if getattr(args, "cache_dir", None) is not None and not args.cache:
            raise UsageError("--cache-dir without --cache would do nothing: add --cache or drop it")
        if not args.path.exists():
            raise FileNotFoundError(2, "No such file or folder", str(args.path))
        if args.path.is_dir():
            summary: Any = inspect_folder(args.path)
            print(format_folder_summary(summary))
            ok = True
        else:
            summary = inspect_file(
                args.path,
                max_gap_s=args.max_gap if args.max_gap and args.max_gap > 0 else None,
                tolerate_truncated_last_row=args.tolerate_truncated,
                cached=args.cache,
                cache_dir=getattr(args, "cache_dir", None),
            )
            print(format_file_summary(summary))
            ok = summary["pass"]
    except (LogFormatError, DatasetLayoutError, ValueError, OSError) as exc:
        return fail("inspect", exc)
    if args.json is not None:
        write_json(args.json, summary)
    if not ok:
        print("inspect: a consistency check FAILED (see above)" + ("; --lenient: exit 0" if args.lenient else ""))
        return 0 if args.lenient else EXIT_CHECK_FAILED
    return 0


def real_overshoot_evidence(roll_step_deg: float = 10.0, wrist_step_deg: float = 5.0, every: int = 5) -> dict[str, Any]:
    """How far the real teleoperated run's measured joints left the software limits whatever tool
    angle is assumed: every ``every``-th usable tick of data/uiuc_raven2_sim/teleop_range.csv,
    its tip (the software's ``pos``, from the measured joints) through the IK with the roll and
    wrist on a grid (``roll_step_deg`` over +-180 deg, ``wrist_step_deg`` over +-70 deg; the jaws
    do not move the tip), and per tick the smallest violation over the grid. Returns per joint
    the ticks outside (scaled back by ``every``) and the largest such violation (deg, mm)."""
    from twin.commands import teleop_usable
    from twin.kinematics import HOME, IK_TOLERANCE_M, solve_positioning
    from twin.realdata import read_teleop

    tip = read_teleop().gold
    _, usable, _ = teleop_usable()
    rows = np.flatnonzero(usable)[::every]
    # the grid holds the tool angles of the replay (roll 0, wrist 0), so only ticks whose replay leaves
    # the limits can leave them whatever the tool angle
    q0, err0 = solve_positioning(tip[rows], HOME[3:])
    examined = len(rows)
    rows = rows[(err0 <= IK_TOLERANCE_M) & np.any((q0[:, :3] < LOWER[:3]) | (q0[:, :3] > UPPER[:3]), axis=1)]
    best = np.full((len(rows), 3), np.inf)
    for roll in np.radians(np.arange(-180.0, 180.0, roll_step_deg)):
        for wrist in np.radians(np.arange(-70.0, 70.0 + 1e-9, wrist_step_deg)):  # includes roll 0, wrist 0
            q, err = solve_positioning(tip[rows], np.array([roll, wrist, HOME[5], HOME[6]]))
            v = np.maximum(LOWER[:3] - q[:, :3], 0.0) + np.maximum(q[:, :3] - UPPER[:3], 0.0)
            v[~(err <= IK_TOLERANCE_M)] = np.inf
            best = np.minimum(best, v)
    out: dict[str, Any] = {"file": "data/uiuc_raven2_sim/teleop_range.csv", "ticks_examined": examined, "every": every,
                           "ticks_outside_with_the_replays_tool": int(len(rows) * every),
                           "roll_step_deg": roll_step_deg, "wrist_step_deg": wrist_step_deg}
    for k, name in enumerate(("shoulder", "elbow", "insertion")):
        x = best[np.isfinite(best[:, k]), k] * display_unit(k)[1]
        out[name] = {"ticks_outside": int((x > 0).sum() * every), "max_overshoot": float(x.max()) if len(x) else None,
                     "unit": "mm" if k == 2 else "deg"}
    return out


def twin_overshoot_evidence(runs: tuple[tuple[str, float, float], ...] | None = None,
                            loads: tuple[str, ...] = ("unloaded", "500g")) -> list[dict[str, Any]]:
    """The largest overshoot of the twin's clean logs beyond the software limits: each (command
    source, offset s, duration s) of ``runs`` (default: a 60 s sweep and teleop, and the real run's
    usable spans) simulated on each load, then ``inspect_file``'s limit check."""
    import tempfile

    from experiments.cli import main as cli_main
    from twin.commands import _spans, teleop_usable

    if runs is None:
        _, usable, _ = teleop_usable()
        spans = [(a / TICKS_PER_S, (b - a) / TICKS_PER_S - 0.01) for a, b in _spans(usable) if b - a >= 2 * TICKS_PER_S]
        runs = (("sweep", 0.0, 60.0), ("teleop", 0.0, 60.0), *(("uiuc-teleop", a, d) for a, d in spans))
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for source, offset, duration in runs:
            for load in loads:
                log = Path(tmp) / "log.csv"
                argv = ["simulate", "--commands", source, "--duration", f"{duration:.3f}", "--load", load, "--out", str(log)]
                if source == "uiuc-teleop":
                    argv += ["--offset", f"{offset:.3f}"]
                if cli_main(argv) != 0:
                    raise RuntimeError(f"simulate failed: {' '.join(argv)}")
                lim = inspect_file(log)["checks"]["limits"]
                out.append({"commands": source, "offset_s": offset, "duration_s": duration, "load": load,
                            "jpos_max_overshoot": lim["jpos"]["max_overshoot"],
                            "jpos_rows_outside": lim["jpos"]["samples_outside"],
                            "jpos_d_rows_outside": lim["jpos_d"]["samples_outside"], "pass": lim["pass"]})
    return out


def main_evidence(argv: list[str] | None = None) -> int:
    """``python -m experiments.cli.inspect --margin-evidence FILE``: the evidence behind the limit
    margin (``real_overshoot_evidence``, ``twin_overshoot_evidence``) as JSON."""
    import json

    ap = argparse.ArgumentParser(prog="python -m experiments.cli.inspect")
    ap.add_argument("--margin-evidence", required=True, type=Path, metavar="FILE.json")
    args = ap.parse_args(argv)
    real = real_overshoot_evidence()
    twin = twin_overshoot_evidence()
    doc = {"command": f"python -m experiments.cli.inspect --margin-evidence {args.margin_evidence}",
           "margin": {"rotary_deg": LIMIT_MARGIN_DEG, "insertion_mm": LIMIT_MARGIN_MM}, "real_run": real, "twin_clean_logs": twin}
    args.margin_evidence.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"real run: elbow {real['elbow']['max_overshoot']:.3g} deg beyond on {real['elbow']['ticks_outside']} ticks, "
          f"shoulder {real['shoulder']['max_overshoot']:.3g} deg; twin clean logs: "
          + ", ".join(f"{r['commands']}@{r['offset_s']:g}/{r['load']}: "
                      + "/".join(f"{o['max']:.2g}" for o in r["jpos_max_overshoot"].values()) for r in twin))
    return 0


if __name__ == "__main__":
    raise SystemExit(main_evidence())
