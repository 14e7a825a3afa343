"""``python -m experiments.cli.plantfit``: fit the twin's plant to the vendored 1 kHz DAC recording
(calibration.plantfit.run_fit) and write the report and the fitted parameter file. (The committed
results/plantfit_*.json and models/params.json name ``python -m calibration.plantfit``, where this
main lived when they were made.)"""

from __future__ import annotations

import time
from dataclasses import replace

from calibration.plantfit import DEFAULT_RIG, FIELDS, FIT_FIELDS, run_fit


def main(argv: list[str] | None = None) -> int:
    """``python -m experiments.cli.plantfit --json FILE --write-params FILE [--boot N] [--compare-sysid]``."""
    import argparse
    import json
    import sys
    from pathlib import Path

    from twin import realdata
    from twin.atomic import write_text

    ap = argparse.ArgumentParser(prog="python -m experiments.cli.plantfit", description=__doc__.splitlines()[0])
    ap.add_argument("--dac", type=Path, default=realdata.DATA_DIR / realdata.DAC_FILE)
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--write-params", type=Path, required=True)
    ap.add_argument("--boot", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--compare-sysid", action="store_true")
    ap.add_argument("--fix", action="append", default=[], metavar="FIELD=V0,V1,V2",
                    help=f"hold a field at per-motor values instead of fitting it (one of {', '.join(FIT_FIELDS)})")
    ap.add_argument("--start", type=Path, default=None, metavar="PARAMS",
                    help="start from the fitted fields of PARAMS (a TwinParams file; default: the model's values), "
                    "clipped into the bounds")
    ap.add_argument("--limit", action="append", default=[], metavar="FIELD:MOTOR=LO,HI",
                    help="narrow one motor's range of a field (its own units: scale, or Nm for the offset), e.g. "
                    "rotor_inertia_scale:2=0.5,10")
    ap.add_argument("--rig", default=DEFAULT_RIG,
                    help=f"the RAVEN software build the replay runs (twin.rig; default {DEFAULT_RIG}, the recording's own); "
                    "the written parameters keep the start's rig name (public-logs unless --start names another)")
    ap.add_argument("--no-tool-pd", action="store_true", help="leave the tool motors unpowered during the replay")
    ap.add_argument("--fields", default=",".join(FIT_FIELDS), metavar="F,F",
                    help=f"fields to fit (of {', '.join(FIELDS)}; default {','.join(FIT_FIELDS)})")
    ap.add_argument("--score-motors", default="0,1,2", metavar="K,K",
                    help="motors whose velocity error the fit's residual counts (default 0,1,2; all are reported)")
    ap.add_argument("--long-horizon-s", type=float, default=None,
                    help="also fit restarts at this period (s), weighted like the 100 ms ones")
    args = ap.parse_args(argv)
    from twin.rig import get_rig

    try:
        get_rig(args.rig)
    except ValueError as exc:
        ap.error(f"--rig: {exc}")
    try:
        score = tuple(sorted({int(v) for v in args.score_motors.split(",")}))
    except ValueError:
        ap.error(f"--score-motors {args.score_motors!r}: expected motor numbers 0-2, comma-separated")
    if not score or not set(score) <= {0, 1, 2}:
        ap.error(f"--score-motors {args.score_motors!r}: expected motor numbers 0-2, comma-separated")
    fit_fields = tuple(f.strip() for f in args.fields.split(",") if f.strip())
    if not fit_fields or not set(fit_fields) <= set(FIELDS):
        ap.error(f"--fields {args.fields!r}: expected some of {', '.join(FIELDS)}")
    fixed = {}
    for item in args.fix:
        name, _, vals = item.partition("=")
        values = [float(v) for v in vals.split(",")] if vals else []
        if name not in FIELDS or len(values) != 3:
            ap.error(f"--fix {item!r}: expected FIELD=V0,V1,V2 with FIELD one of {', '.join(FIELDS)}")
        fixed[name] = values
    limits: dict[str, dict[int, tuple[float, float]]] = {}
    for item in args.limit:
        head, _, vals = item.partition("=")
        name, _, motor = head.partition(":")
        try:
            a, b = (float(v) for v in vals.split(","))
            k = int(motor)
        except ValueError:
            ap.error(f"--limit {item!r}: expected FIELD:MOTOR=LO,HI")
        if name not in FIELDS or k not in (0, 1, 2) or not a < b:
            ap.error(f"--limit {item!r}: FIELD one of {', '.join(FIELDS)}, MOTOR 0-2, LO < HI")
        limits.setdefault(name, {})[k] = (a, b)
    base = None
    if args.start is not None:
        from twin.params import TwinParams

        start = TwinParams.load(args.start)
        base = replace(TwinParams(), **{f: getattr(start, f) for f in FIELDS}, rig=start.rig)
    t0 = time.perf_counter()
    params, report = run_fit(realdata.read_dac(args.dac), base=base, n_boot=args.boot, seed=args.seed,
                             compare_sysid=args.compare_sysid, long_horizon_s=args.long_horizon_s,
                             fixed=fixed, limits=limits, rig=args.rig, tool_pd=not args.no_tool_pd, score_motors=score,
                             fit_fields=fit_fields,
                             command="python -m experiments.cli.plantfit " + " ".join(sys.argv[1:] if argv is None else argv))
    report["wall_s"] = time.perf_counter() - t0
    report["command"] = params.calibration.get("plant_fit_command")
    from twin.throughput import mj_step_rate

    report["mj_step_per_s"] = mj_step_rate("unloaded", 5.0)
    report["mj_step_rule"] = "twin.throughput.mj_step_rate('unloaded', 5.0) in the same run, single thread"
    write_text(args.json, json.dumps(report, indent=2))
    write_text(args.write_params, params.to_json())
    print(json.dumps({k: report[k] for k in ("scores", "absolute", "wall_s", "mj_step_per_s")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
