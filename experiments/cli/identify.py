"""``raven2-twin identify``: servo identification of one or more 252-column logs.

Per positioning joint J1-J3 (calibration.identify): the lead of jpos_d over reported jpos, an
ARX model in the paper's form with its DC gain, rise and held-out R^2, the Welch ETFE against
the ARX response, Ljung's validation tests and the torque-to-motion fit. Prints a table with a
legend; ``--json FILE`` writes the full result with a ``units`` block. Logs are read through the
cache in ``--cache-dir`` (default: the user's cache folder); nothing is written beside them.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from calibration.targets import PAPER_NA, PAPER_NB
from experiments.cli import add_mkdir_option, add_read_options, check_input, check_output, plain
from experiments.jsonio import write_json

if TYPE_CHECKING:
    from calibration.identify import Identification

#: The printed table's columns: header -> meaning (printed under the table).
LEGEND = {
    "lead": "lead of jpos_d over reported jpos, log rows (velocity cross-correlation peak)",
    "reduct": "fraction by which aligning jpos_d by the lead reduces the tracking residual's SD (1 = all of it)",
    "na/nb/d": "ARX orders (output, input) and input delay, rows",
    "R2 pos": "ARX held-out R^2 on positions",
    "R2 disp": "ARX held-out R^2 on per-row displacements",
    "DC": "ARX DC gain (reported per desired, 1 = no steady-state error)",
    "rise90": "ARX step response's 90 % rise time, rows",
    "|H| 1Hz": "gain at 1 Hz: ARX model / Welch ETFE (reported per desired)",
    "coh": "coherence of desired and reported at 1 Hz",
    "white": "Ljung-Box whiteness of the ARX residual passed (True) or failed",
    "tm R2": "R^2 of the torque-to-motion fit (displacement per frame against capstan torque, at the torque-fit rate)",
}

#: Units of the JSON result's numbers whose key has no unit suffix.
UNITS = {
    "rate_hz": "log rows per second (from the logs' timestamps)",
    "frames": "log rows in all sessions",
    "torque_fit_rate_hz": "frames per second of the torque-to-motion fit (rows decimated)",
    "joints[].lead_frames": "log rows",
    "joints[].lead_residual_reduction": "fraction of the tracking residual's SD (dimensionless)",
    "joints[].arx.delay": "log rows",
    "joints[].arx.rise90_frames": "log rows",
    "joints[].arx.r2_position, r2_displacement, dc_gain, dc_gain_step": "dimensionless",
    "joints[].arx.a, b": "ARX coefficients on rad (J1, J2) or m (J3) per row (dimensionless)",
    "joints[].etfe.*_mag_*hz": "reported per desired (dimensionless)",
    "joints[].etfe.coherence_*hz": "dimensionless, 0-1",
    "joints[].whiteness_p, input_independence_p": "p-values of Ljung's tests",
    "joints[].torque_motion.slope": "rad per frame per Nm (J1, J2), m per frame per Nm (J3): displacement per "
                                    "torque-fit frame per capstan Nm",
    "joints[].torque_motion.intercept": "rad per frame (J1, J2), m per frame (J3)",
    "joints[].torque_motion.residual_sd": "rad per frame (J1, J2), m per frame (J3)",
    "joints[].torque_motion.r2": "dimensionless",
}


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``identify`` subcommand."""
    p = subparsers.add_parser("identify", help="lead, ARX, DC gain, ETFE, validation and torque fit of J1-J3",
                              description=plain(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("paths", nargs="+", type=Path, metavar="LOG.csv",
                   help="252-column logs (one session each; with two or more, the held-out split is by session)")
    p.add_argument("--json", type=Path, default=None, metavar="FILE.json",
                   help="also write the full result as JSON (default: none)")
    p.add_argument("--select-orders", action="store_true",
                   help=f"choose ARX orders on held-out data (default: the paper's na={PAPER_NA}, nb={PAPER_NB})")
    add_read_options(p)
    add_mkdir_option(p)
    p.set_defaults(func=run)


def _fmt(value: object, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def format_table(result: Identification) -> str:
    """The identification as a table with its legend."""
    lines = [f"rate {result.rate_hz:.2f} rows/s, {result.frames} rows, {result.sessions} session(s), "
             f"held-out split {result.split}",
             f"{'joint':>5} {'lead':>5} {'reduct':>7} {'na/nb/d':>8} {'R2 pos':>9} {'R2 disp':>8} {'DC':>7} {'rise90':>6} "
             f"{'|H| 1Hz arx/etfe':>17} {'coh':>5} {'white':>5} {'tm R2':>6}  status"]
    for e in result.joints:
        if e.arx is None or e.etfe is None or e.torque_motion is None:
            lines.append(f"{e.joint:>5}  {e.status}")
            continue
        a, f, t = e.arx, e.etfe, e.torque_motion
        lines.append(
            f"{e.joint:>5} {e.lead_frames:>5} {e.lead_residual_reduction:>7.3f} "
            f"{a.na}/{a.nb}/{a.delay:<4} {_fmt(a.r2_position, '>9.6f')} {_fmt(a.r2_displacement, '>8.3f')} "
            f"{_fmt(a.dc_gain, '>7.4f')} {e.rise90_frames!s:>6} "
            f"{_fmt(f.arx_mag_1hz, '>8.3f')}/{_fmt(f.etfe_mag_1hz, '<8.3f')} {_fmt(f.coherence_1hz, '>5.2f')} "
            f"{e.whiteness_ok!s:>5} {_fmt(t.r2, '>6.3f')}  {e.status}")
    lines += ["", "legend (rows: rows of these logs, at the rate above):"]
    lines += [f"  {k:<8} {v}" for k, v in LEGEND.items()]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Read the logs, identify, print a table and write JSON."""
    for path in args.paths:
        check_input(path, "LOG")
    check_output(args.json, "--json", args.mkdir)
    from calibration.identify import identification
    from twin.dataset import read_log_cached

    sessions = [read_log_cached(p, args.cache_dir, tolerate_truncated_last_row=args.tolerate_truncated)
                for p in args.paths]
    na, nb = (None, None) if args.select_orders else (PAPER_NA, PAPER_NB)
    result = identification(sessions, na, nb)
    print(format_table(result))
    if args.json is not None:
        write_json(args.json, {**result.to_json(), "files": [str(p) for p in args.paths], "units": UNITS})
    return 0

