"""``raven2-twin calibrate``: fit the twin to published signatures or to a folder of logs."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from calibration.targets import PUBLISHED
from experiments.cli import add_mkdir_option, check_input, check_output, source_constant
from experiments.jsonio import write_json
from twin.atomic import write_text
from twin.params import DEFAULT_PARAMS_PATH, TwinParams
from twin.timebase import TICKS_PER_S

if TYPE_CHECKING:
    from twin.commands import Commands

#: Units of the report's numbers whose key has no unit suffix.
UNITS = {
    "table[], held_out_table[]: target, twin, difference, tolerance, mean, sd": "the signature's own unit: "
    "lead_frames and rise90_frames in log rows (frames); lead_residual_reduction, dc_gain and torque_motion_r2 "
    "dimensionless; displacement_sd and torque_motion_residual_sd in rad (printed in deg)",
    "values, log_rate_hz": "fitted parameters: log_rate_hz rows/s, setpoint_delay_ms ms, *_scale and friction_* "
    "dimensionless factors",
    "cost": "sum of squared (difference / tolerance) over the signatures (a missing one costs 100), dimensionless",
    "seconds": "s of wall time",
}

# Read from their modules' source so that the parser imports neither scipy nor mujoco.
HYPOTHESIS_NAMES: tuple[str, ...] = source_constant("calibration.fit", "HYPOTHESES")  #: keys of HYPOTHESES
OPTIMIZERS: tuple[str, ...] = source_constant("calibration.fit", "OPTIMIZERS")
TREMOR_DEG: float = source_constant("twin.commands", "TREMOR_DEG")  #: deg RMS


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``calibrate`` subcommand."""
    p = subparsers.add_parser("calibrate", help="fit the twin's free parameters to telemetry signatures")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--targets", choices=["published"], default="published", help="fit to the published signatures (default)")
    src.add_argument("--data", type=Path, default=None, help="a 252-column log or a folder of them: fit to their signatures, "
                     "replaying their jpos_d (default: the published signatures)")
    p.add_argument("--hypothesis", choices=[*HYPOTHESIS_NAMES, "all"], default="all",
                   help="which explanation(s) to fit (default all)")
    p.add_argument("--optimizer", choices=OPTIMIZERS, default=None,
                   help="default: each hypothesis's own (staged for delay+gains, else differential evolution)")
    p.add_argument("--max-evals", type=int, default=150, help="twin evaluations per hypothesis (the budget; default 150)")
    p.add_argument("--sessions", type=int, default=12, help="calibration sessions (published targets; default 12)")
    p.add_argument("--duration", type=float, default=60.0, help="seconds per calibration session (default 60)")
    p.add_argument("--tremor-deg", type=float, default=TREMOR_DEG,
                   help=f"8-12 Hz tremor RMS of the calibration sweeps, deg (default {TREMOR_DEG}; the lead signature "
                   "depends on it)")
    p.add_argument("--held-out-sets", type=int, default=4, help="command sets of other seeds the fit is checked on "
                   "(published targets; default 4, 0 skips): their mean and spread per signature")
    p.add_argument("--no-creep", action="store_true", help="skip the session-scale creep fit")
    p.add_argument("--creep-hour-s", type=float, default=3600.0,
                   help="length of the creep probe's 'hours', s (default 3600: the default session's own hours)")
    p.add_argument("--creep-exponent", type=float, default=None, metavar="N",
                   help="hold the creep law's Norton exponent at N (1: linear) instead of fitting it to the published "
                   "500 g / idle drift ratio (default: fitted)")
    p.add_argument("--check", type=Path, default=None, metavar="PARAMS",
                   help="fit nothing: the signature table of PARAMS (e.g. models/raven2_params.json) on the fit's "
                   "command set and the held-out sets (default: fit)")
    p.add_argument("--scan-gains", type=int, default=None, choices=(1, 2, 3), metavar="JOINT",
                   help="with --check: also that joint's signatures on the fit's command set with its KP and KD both "
                   "multiplied by each of --scales (same KD/KP lag, a stiffer servo): a what-if, fits nothing (default: none)")
    p.add_argument("--scales", default="1,2,3,4", help="with --scan-gains: comma-separated positive factors "
                   "(default 1,2,3,4)")
    p.add_argument("--profile-rate", type=Path, default=None, metavar="PARAMS",
                   help="hold the physics of PARAMS and fit only the log's row rate to the published signatures: the "
                   "misfit profile over 50-700 rows/s (100, the recorder's, and 660, the paper's, marked), a 1 row/s "
                   "search around the best, and the held-out sets at the chosen rate; --write-params records it")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="with --profile-rate: record this row rate instead of the least-cost one (say why in the report)")
    p.add_argument("--rates", default=None, metavar="HZ,HZ,...",
                   help="with --profile-rate: the grid of row rates (default: 50-700 rows/s log-spaced, 100 and 660 included)")
    p.add_argument("--rate-step", type=float, default=1.0, metavar="HZ",
                   help="with --profile-rate: step of the search around the least-cost grid rate (default 1 row/s)")
    p.add_argument("--creep-only", type=Path, default=None, metavar="PARAMS",
                   help="keep the servo parameters of PARAMS (e.g. models/raven2_params.json) and refit only the creep law "
                   "(default: fit everything)")
    p.add_argument("--refine", type=Path, default=None, metavar="PARAMS",
                   help="start from the fitted values recorded in PARAMS and refit only --free, holding the rest "
                   "(published targets; the hypothesis is PARAMS's own; default: a fresh fit)")
    p.add_argument("--free", default=None, metavar="NAMES",
                   help="with --refine: comma-separated parameter names to refit (e.g. friction_j2,kp_scale_j2; no default)")
    p.add_argument("--json", type=Path, required=True, metavar="FILE.json", help="write the fit report here (required)")
    p.add_argument("--write-params", type=Path, default=None, metavar="FILE.json",
                   help="write the best parameters here (default: not written; the shipped parameters are "
                   f"{DEFAULT_PARAMS_PATH.parent.name}/{DEFAULT_PARAMS_PATH.name})")
    add_mkdir_option(p)
    p.set_defaults(func=run)


def _commands(args: argparse.Namespace) -> list[Commands]:
    """The fit's command set of published-target mode: sweeps with the chosen tremor."""
    from calibration.fit import calibration_commands

    return calibration_commands(args.sessions, args.duration, tremor_deg=args.tremor_deg)


def _data(path: Path) -> tuple[list[Commands], tuple, float]:
    from calibration.fit import targets_from_data
    from twin.commands import from_log
    from twin.dataset import read_log_cached

    files = sorted(path.rglob("*.csv")) if path.is_dir() else [path]
    if not files:
        raise ValueError(f"{path}: no .csv logs found")
    sessions = [read_log_cached(f) for f in files]
    commands = [from_log(f) for f in files]
    return commands, targets_from_data(sessions), float(sessions[0].rate_hz)


def run(args: argparse.Namespace) -> int:
    """Fit, print the table per hypothesis, write the report (and the best parameters)."""
    from tqdm import tqdm

    from calibration.fit import HYPOTHESES, fit, held_out, held_out_commands, held_out_seeds, refinement

    check_output(args.json, "--json", args.mkdir)
    check_output(args.write_params, "--write-params", args.mkdir)
    for path, flag in ((args.data, "--data"), (args.check, "--check"), (args.creep_only, "--creep-only"),
                       (args.refine, "--refine"), (args.profile_rate, "--profile-rate")):
        if path is not None:
            check_input(path, flag, folder_ok=flag == "--data")
    if args.sessions < 1:
        raise ValueError(f"--sessions must be >= 1, got {args.sessions}")
    if not (np.isfinite(args.duration) and args.duration > 0):
        raise ValueError(f"--duration must be a positive number of seconds, got {args.duration}")
    if args.held_out_sets < 0:
        raise ValueError(f"--held-out-sets must be >= 0, got {args.held_out_sets}")
    if args.scales != "1,2,3,4" and args.scan_gains is None:
        raise ValueError("--scales is for --scan-gains: it would do nothing")
    if args.no_creep and (args.creep_exponent is not None or args.creep_hour_s != 3600.0):
        raise ValueError("--creep-exponent / --creep-hour-s with --no-creep would do nothing")
    if args.max_evals < 1:
        raise ValueError(f"--max-evals must be >= 1, got {args.max_evals}")
    if not (np.isfinite(args.tremor_deg) and 0 <= args.tremor_deg <= 1):
        raise ValueError(f"--tremor-deg: expected 0 to 1 deg RMS, got {args.tremor_deg}")
    if args.scan_gains is not None and args.check is None:
        raise ValueError("--scan-gains is a what-if on a parameter file: it needs --check PARAMS")
    try:
        scales = [float(x) for x in args.scales.split(",")]
    except ValueError:
        raise ValueError(f"--scales: expected comma-separated numbers, got {args.scales!r}") from None
    if not scales or not all(x > 0 for x in scales):
        raise ValueError(f"--scales: expected positive factors, got {args.scales!r}")
    args.scales = scales
    if args.creep_only is not None:
        params, creep = _fit_creep(TwinParams.load(args.creep_only), args.creep_hour_s, args.creep_exponent)
        report = {"source": f"creep only, servo parameters of {args.creep_only}", "creep": creep}
        write_json(args.json, {**report, "units": UNITS})
        if args.write_params is not None:
            write_text(args.write_params, params.to_json() + "\n")
        return 0
    if args.check is not None:
        return _check(args)
    if args.profile_rate is None and (args.rate is not None or args.rates is not None or args.rate_step != 1.0):
        raise ValueError("--rate, --rates and --rate-step are for --profile-rate: they would do nothing")
    if args.profile_rate is not None:
        return _profile_rate(args)
    if (args.refine is None) != (args.free is None):
        raise ValueError("--refine PARAMS and --free NAMES go together")
    names = list(HYPOTHESES) if args.hypothesis == "all" else [args.hypothesis]
    if args.refine is not None:
        if args.data is not None:
            raise ValueError("--refine refits a fit to the published signatures; it does not take --data")
        start = TwinParams.load(args.refine)
        name = start.calibration.get("hypothesis") if args.hypothesis == "all" else args.hypothesis
        if name not in HYPOTHESES:
            raise ValueError(f"{args.refine}: no calibration record of a known hypothesis (found {name!r})")
        hyp, fixed = refinement(HYPOTHESES[name], start, [n.strip() for n in args.free.split(",") if n.strip()])
        commands, targets, base = _commands(args), PUBLISHED, TwinParams()
        hypotheses = [hyp]
        source = f"published; refine {', '.join(p[0] for p in hyp.parameters)} of {args.refine}"
    elif args.data is not None:
        commands, targets, rate = _data(args.data)
        # The data's rate is read from its timestamps: the log-timing hypothesis has nothing to fit.
        hypotheses = [dataclasses.replace(h, parameters=tuple(p for p in h.parameters if p[0] != "log_rate_hz"))
                      for h in (HYPOTHESES[n] for n in names) if h.name != "log-timing" or len(names) == 1]
        base = TwinParams()
        fixed = {"log_rate_hz": rate}  # the twin is logged at the data's own rate
        source = f"data {args.data} ({rate:.1f} Hz)"
    else:
        commands, targets, base = _commands(args), PUBLISHED, TwinParams()
        source = "published"
        fixed = {}
        hypotheses = [HYPOTHESES[n] for n in names]
    check = None if args.data is not None or args.held_out_sets < 1 else \
        held_out_commands(args.held_out_sets, args.sessions, args.duration, args.tremor_deg)
    report = {"source": source, "sessions": len(commands), "hypotheses": [],
              "tremor_deg": None if args.data is not None else args.tremor_deg}
    results = []
    for hyp in hypotheses:
        with tqdm(total=args.max_evals, desc=f"fit {hyp.name}", unit="eval", disable=None) as bar:
            def tick(n: int, c: float, bar: tqdm = bar) -> None:
                bar.update(1)
                bar.set_postfix(cost=f"{c:.1f}")

            result = fit(hyp, commands, base, targets, args.max_evals, progress=tick, optimizer=args.optimizer,
                         fixed=fixed)
        results.append(result)
        print(f"\nhypothesis {hyp.name}: cost {result.cost:.2f} after {result.evaluations} evaluations, "
              f"{result.seconds:.0f} s; values {json.dumps({k: round(v, 4) for k, v in result.values.items()})}")
        checked = held_out(result.params, result.log_rate_hz, check, targets) if check is not None else None
        _print_table(result.rows, checked)
        report["hypotheses"].append({"hypothesis": result.hypothesis, "values": result.values, "cost": result.cost,
                                     "evaluations": result.evaluations, "seconds": result.seconds,
                                     "optimizer": result.params.calibration.get("optimizer"),
                                     "log_rate_hz": result.log_rate_hz, "table": result.rows,
                                     "all_within": all(r["within"] for r in result.rows),
                                     "held_out_seeds": None if check is None else held_out_seeds(args.held_out_sets),
                                     "held_out_table": checked,
                                     "held_out_within": None if checked is None else sum(r["within"] for r in checked)})
    best = min(results, key=lambda r: r.cost)
    report["best"] = best.hypothesis
    print(f"\nbest: {best.hypothesis} (cost {best.cost:.2f}); "
          f"{sum(r['within'] for r in best.rows)}/{len(best.rows)} signatures within tolerance")
    params = best.params
    if not args.no_creep:
        params, report["creep"] = _fit_creep(params, args.creep_hour_s, args.creep_exponent)
    write_json(args.json, {**report, "units": UNITS})
    if args.write_params is not None:
        write_text(args.write_params, params.to_json() + "\n")
    return 0


def _profile_rate(args: argparse.Namespace) -> int:
    """``--profile-rate PARAMS``: the row-rate misfit profile with the physics of PARAMS held."""
    import time

    from calibration.fit import (
        PROFILE_RATES,
        RATE_TARGETS,
        best_rate,
        clean_telemetry,
        held_out,
        held_out_commands,
        held_out_seeds,
        rate_profile,
    )
    from calibration.targets import PAPER_RATE_HZ
    from twin.params import DEFAULT_LOG_RATE_HZ

    t0 = time.perf_counter()
    params = TwinParams.load(args.profile_rate)
    print(f"simulating {args.sessions} x {args.duration:g} s calibration sweeps with the physics of {args.profile_rate}")
    grid = PROFILE_RATES if args.rates is None else _rates(args.rates)
    if not (np.isfinite(args.rate_step) and args.rate_step > 0):
        raise ValueError(f"--rate-step must be a positive number of rows/s, got {args.rate_step}")
    tel = clean_telemetry(params, _commands(args))
    profile = rate_profile(tel, grid, RATE_TARGETS)
    best, fine = best_rate(profile, lambda rates: rate_profile(tel, rates, RATE_TARGETS), args.rate_step)
    chosen = best if args.rate is None else float(args.rate)
    print(f"{'rows/s':>8}{'cost':>10}{'within':>8}  mark")
    for r in profile:
        mark = {DEFAULT_LOG_RATE_HZ: "the recorder's throttle", PAPER_RATE_HZ: "the paper's assumption"}.get(r["rate_hz"], "")
        cost = "-" if r["cost"] is None else f"{r['cost']:.1f}"
        print(f"{r['rate_hz']:>8.1f}{cost:>10}{r['within']:>5}/{r['of']:<3} {mark}")
    print(f"least cost at {best:.1f} rows/s (1 row/s search between the neighbouring grid rates); recorded: {chosen:.1f}")
    params = dataclasses.replace(params, log_rate_hz=chosen, calibration={
        **params.calibration, "log_rate_hz": chosen, "log_rate_source": (
            "fitted to the published signatures (calibrate --profile-rate), physics held" if args.rate is None else
            f"given (--rate {chosen:g}); the profile's least-cost rate was {best:.1f}")})
    checked = held_out(params, chosen, held_out_commands(args.held_out_sets, args.sessions, args.duration, args.tremor_deg),
                       RATE_TARGETS) if args.held_out_sets > 0 else None
    at = next((r for r in [*profile, *fine] if r["rate_hz"] == chosen), None)
    if at is None:
        at = rate_profile(tel, (chosen,), RATE_TARGETS)[0]
    _print_table(at["table"], checked)
    report = {"source": f"profile-rate {args.profile_rate}", "sessions": args.sessions, "duration_s": args.duration,
              "tremor_deg": args.tremor_deg, "profile": profile, "fine": fine, "least_cost_rate_hz": best,
              "chosen_rate_hz": chosen, "marks": {"recorder": DEFAULT_LOG_RATE_HZ, "paper": PAPER_RATE_HZ},
              "table": at["table"], "held_out_table": checked, "held_out_seeds": held_out_seeds(args.held_out_sets),
              "seconds": time.perf_counter() - t0}
    write_json(args.json, {**report, "units": UNITS})
    if args.write_params is not None:
        write_text(args.write_params, params.to_json() + "\n")
    return 0


def _rates(text: str) -> tuple[float, ...]:
    """``--rates``: comma-separated row rates in (0, TICKS_PER_S] rows/s, increasing."""
    try:
        rates = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"--rates: expected comma-separated numbers of rows/s, got {text!r}") from None
    if not rates or not all(np.isfinite(r) and 0 < r <= TICKS_PER_S for r in rates) or list(rates) != sorted(set(rates)):
        raise ValueError(f"--rates: expected increasing rates in (0, {TICKS_PER_S}] rows/s, got {text!r}")
    return rates


def _check(args: argparse.Namespace) -> int:
    """``--check PARAMS``: the signatures of given parameters, at the log rate they record."""
    from calibration.fit import RATE_TARGETS, held_out, held_out_commands, held_out_seeds, table, twin_signatures
    params = TwinParams.load(args.check)
    rate = params.log_rate_hz
    commands = _commands(args)
    rows = table(twin_signatures(params, rate, commands), RATE_TARGETS)
    checked = held_out(params, rate, held_out_commands(args.held_out_sets, args.sessions, args.duration, args.tremor_deg),
                       RATE_TARGETS) if args.held_out_sets > 0 else None
    label = params.calibration.get("hypothesis") or params.calibration.get("version") or "no calibration record"
    print(f"check {args.check} ({label}, log rate {rate:.2f} rows/s)")
    _print_table(rows, checked)
    report = {"source": f"check {args.check}", "calibration": params.calibration, "log_rate_hz": rate,
              "sessions": args.sessions, "duration_s": args.duration, "tremor_deg": args.tremor_deg,
              "table": rows, "held_out_table": checked,
              "held_out_seeds": held_out_seeds(args.held_out_sets)}
    if args.scan_gains is not None:
        report["gain_scan"] = _scan_gains(params, rate, args.scan_gains, args.scales, commands)
    write_json(args.json, {**report, "units": UNITS})
    return 0


def _scan_gains(params: TwinParams, rate: float, joint: int, scales: list[float], commands: list[Commands]) -> dict:
    """Joint ``joint``'s signatures with its KP and KD both multiplied by each scale."""
    from calibration.fit import apply, table, twin_signatures

    rows = []
    print(f"\njoint {joint}: KP and KD x scale (fit's command set)")
    print(f"{'scale':>6}" + "".join(f"{s.name:>26}" for s in PUBLISHED if s.joint == joint))
    for scale in scales:
        scaled, _ = apply({f"kp_scale_j{joint}": scale, f"kd_scale_j{joint}": scale}, params)
        own = [r for r in table(twin_signatures(scaled, rate, commands), PUBLISHED) if r["joint"] == joint]
        rows.append({"scale": scale, "kp": scaled.gains.kp[joint - 1], "kd": scaled.gains.kd[joint - 1], "table": own})
        print(f"{scale:>6.2f}" + "".join(f"{'-' if r['twin'] is None else format(r['twin'], '.3f'):>20}"
                                         f"{'' if r['within'] else ' (out)':>6}" for r in own))
    return {"joint": joint, "rows": rows}


def _print_table(rows: list[dict], checked: list[dict] | None) -> None:
    """The signature table: target, fitted twin, difference, tolerance, and the held-out sets'
    mean +- SD with the fraction of sets within tolerance."""
    extra = f"{'held-out mean':>15}{'sd':>7}  within  sets" if checked is not None else ""
    print(f"{'signature':<26}{'joint':>5}{'target':>9}{'twin':>9}{'diff':>9}{'tol':>7}  within{extra}")
    fmt = lambda v, spec: "-" if v is None else format(v, spec)  # noqa: E731
    for i, r in enumerate(rows):
        k = float(np.degrees(1.0)) if r["signature"].endswith("_sd") else 1.0  # the absolute SDs print in deg
        deg = lambda v, k=k: None if v is None else v * k  # noqa: E731
        name = r["signature"] + (" (deg)" if k != 1.0 else "")
        line = (f"{name:<26}{r['joint']:>5}{r['target'] * k:>9.3f}{fmt(deg(r['twin']), '.3f'):>9}"
                f"{fmt(deg(r['difference']), '+.3f'):>9}{r['tolerance'] * k:>7.3f}  {r['within']!s:<6}")
        if checked is not None:
            c = checked[i]
            line += (f"{fmt(deg(c['mean']), '.3f'):>15}{fmt(deg(c['sd']), '.3f'):>7}  {c['within']!s:<6}"
                     f"{c['fraction_within']:>6.2f}")
        print(line)
    if checked is not None:
        print(f"within tolerance: fitted {sum(r['within'] for r in rows)}/{len(rows)}, held-out mean "
              f"{sum(c['within'] for c in checked)}/{len(checked)}")


def _fit_creep(params: TwinParams, hour_s: float = 3600.0, exponent: float | None = None) -> tuple[TwinParams, dict]:
    """Fit the shoulder-cable creep law to the published 500 g drift (rate) and 500 g / idle
    ratio (Norton exponent, unless ``exponent`` fixes it); report every load's drift."""
    import tempfile
    import time

    from calibration.creep import (
        PUBLISHED_DRIFT_DEG_PER_S,
        e1_slope,
        fit_creep_exponent,
        fit_creep_rate,
        with_exponent,
        with_rate,
    )

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        search = None if exponent is not None else fit_creep_exponent(tmp, params, hour_s)
        params = with_exponent(params, search["exponent"] if search is not None else exponent)
        known = search["probe_slopes"] if search is not None else {}
        fitted = fit_creep_rate(tmp, params, hour_s=hour_s, slope=known.get("500g"))
        probe = with_rate(params, fitted["probe_rate"])
        slopes = {load: known[load] if load in known else e1_slope(probe, load, f"{tmp}/{load}", hour_s=hour_s)
                  for load in ("idle", "unloaded")}
    slopes = {load: v * fitted["rate"] / fitted["probe_rate"] for load, v in slopes.items()}
    slopes["500g"] = PUBLISHED_DRIFT_DEG_PER_S
    out = {"rate_m_per_N_s": fitted["rate"], "exponent": params.creep.exponent,
           "exponent_search": None if search is None else
           [{"exponent": e["exponent"], "ratio_500g_to_idle": e["ratio"]} for e in search["search"]],
           "linearity_at_2x": fitted["linearity"],
           "deg_per_hour": {k: v * 3600 for k, v in slopes.items()},
           "six_hour_drift_deg": {k: v * 6 * 3600 for k, v in slopes.items()},
           "ratio_500g_to_idle": slopes["500g"] / slopes["idle"] if slopes["idle"] > 0 else None,
           "published": "0.800 deg in six hours at 500 g; 3.9 to 6.4 times the idle control",
           "seconds": time.perf_counter() - t0}
    print(f"creep: rate {fitted['rate']:.3g} m/(N s) at {params.creep.exponent:.3f}; six-hour J1 drift "
          + ", ".join(f"{k} {v:.3f} deg" for k, v in out["six_hour_drift_deg"].items())
          + (f"; 500g/idle {out['ratio_500g_to_idle']:.1f}x" if out["ratio_500g_to_idle"] else ""))
    params = fitted["params"]
    record = dict(params.calibration)
    record["sources"] = {**record.get("sources", {}), "creep": (
        "fitted to the published 0.800 deg of J1 drift in six hours at 500 g (rate) and the 500 g / idle ratio "
        "3.9-6.4 (Norton exponent" + (f", held at {exponent:g}" if exponent is not None else "") + "): calibrate --creep-only")}
    return dataclasses.replace(params, calibration=record), out
