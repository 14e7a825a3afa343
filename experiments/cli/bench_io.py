"""raven2-twin bench-io TARGET [--json FILE]: read throughput of the 252-column log reader.

TARGET is a log file, or a size in MB: then a log of at least that size is generated from twin
telemetry (a short simulated sweep at 660 rows/s, tiled with shifted times and a small
per-copy perturbation) and kept for reuse. Measured on the same file, page cache warm:
read_log (no cache), read_log_cached building its cache, read_log_cached again
(from the cache), and pandas.read_csv of the same columns (C engine, and the pyarrow engine).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from experiments.benchmarks.io import bench_read, format_bench
from experiments.cli import UsageError, add_mkdir_option, check_output, fail


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``bench-io`` on an argparse subparsers object."""
    p = subparsers.add_parser("bench-io", help="measure 252-column log read throughput with and without the cache",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("target", metavar="TARGET", help="a log file, or a size in MB of a log to generate (e.g. 200)")
    p.add_argument("--json", type=Path, default=None, metavar="FILE.json", help="also write the result as JSON (default: none)")
    p.add_argument("--workdir", type=Path, default=None, metavar="DIR",
                   help="where a generated log is kept (default: raven2-twin-bench in the system temp folder)")
    p.add_argument("--cache-dir", type=Path, default=None, metavar="DIR",
                   help="folder of the read cache (default: $RAVEN2_TWIN_CACHE_DIR, else $XDG_CACHE_HOME/raven2-twin, "
                   "else ~/.cache/raven2-twin)")
    p.add_argument("--no-memory", action="store_true", help="skip the peak-memory measurement (default: measure it)")
    add_mkdir_option(p)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``bench-io``; returns the exit status."""
    target: Path | float
    try:
        check_output(args.json, "--json", getattr(args, "mkdir", False))
        if Path(args.target).exists():
            target = Path(args.target)
        else:
            try:
                target = float(args.target)
            except ValueError:
                raise UsageError(f"{args.target}: no such file, and not a size in MB") from None
            if not (math.isfinite(target) and target > 0):
                raise UsageError(f"{args.target}: expected a positive size in MB")
        res = bench_read(target, args.json, args.workdir, memory=not args.no_memory,
                         cache_dir=getattr(args, "cache_dir", None))
    except (OSError, ValueError) as exc:
        return fail("bench-io", exc)
    print(format_bench(res))
    return 0
