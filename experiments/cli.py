"""The ``raven2-twin`` command line: subcommands register themselves from their modules.

argparse (standard library) is enough for flat subcommands with typed options and keeps
the dependency list short; progress bars come from tqdm.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

#: Subcommand modules, each with add_parser(subparsers) setting ``func``.
SUBCOMMANDS = (
    "experiments.simulate_cmd",
    "experiments.bench_cmd",
    "experiments.inspect_cmd",
    "experiments.bench_io",
    "experiments.identify_cmd",
    "experiments.calibrate_cmd",
    "experiments.session_cmd",
    "experiments.floors_cmd",
)


def build_parser() -> argparse.ArgumentParser:
    """The parser with every available subcommand."""
    parser = argparse.ArgumentParser(prog="raven2-twin", description="RAVEN II digital-twin integrity testbed")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in SUBCOMMANDS:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point: parse, run, and turn expected errors into a message and exit status 2."""
    os.environ.setdefault("MUJOCO_GL", "disable")
    args = build_parser().parse_args(argv)
    from twin.replay import SimulationError

    try:
        return int(args.func(args) or 0)
    except (ValueError, SimulationError, FileNotFoundError) as exc:
        print(f"raven2-twin {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
