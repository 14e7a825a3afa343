"""The ``raven2-twin`` command line: a registry of subcommands, imported only when chosen.

``raven2-twin --help`` lists SUBCOMMANDS from this module alone; ``raven2-twin SUB ...`` imports
only SUB's module, whose top level (and ``add_parser``) imports nothing heavy (torch, scipy,
mujoco, rerun, pyarrow, dm_control: HEAVY_MODULES): those are imported inside ``run``. Defaults
that live in heavy modules are read from their source text by ``source_constant`` so that the
help shows them without importing them.

Every failure a user can cause ends with exit status 2 and one line
``raven2-twin CMD: error: ...`` on stderr (argparse's own errors have the same form); ``inspect``
exits 1 when a consistency check fails. JSON written by any subcommand goes through
``experiments.jsonio.json_text``: no NaN or Infinity (null, with the reason under ``null_reasons``).
"""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

#: Subcommand -> (module with ``add_parser(subparsers)`` and ``run(args)``, one-line help).
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("experiments.cli.simulate", "simulate a session (optionally with an injection) and write its log"),
    "inspect": ("experiments.cli.inspect", "summarise a 252-column log or a folder of recordings; exit 1 on a failed check"),
    "identify": ("experiments.cli.identify", "lead, ARX, DC gain, ETFE, validation and torque fit of J1-J3"),
    "calibrate": ("experiments.cli.calibrate", "fit the twin's free parameters to telemetry signatures"),
    "session": ("experiments.cli.session", "simulate hour-scale sessions as hourly 252-column logs (resumable)"),
    "floors": ("experiments.cli.floors", "attack campaign: detection floors, operating points, negative controls"),
    "sequential": ("experiments.cli.sequential", "sequential (CUSUM) detection of persistent attacks, adaptive attacker"),
    "crosscheck": ("experiments.cli.crosscheck", "the paper's ARX-analytic floors against the twin's propagated floors"),
    "report": ("experiments.cli.report", "a Markdown report with figures from floors, crosscheck or sequential JSON"),
    "bench": ("experiments.cli.bench", "measure twin throughput, detector latency and command-line start-up"),
    "bench-io": ("experiments.cli.bench_io", "measure 252-column log read throughput with and without the cache"),
    "realcheck": ("experiments.cli.realcheck", "check the twin against real 1 kHz RAVEN II recordings"),
    "sim2real": ("experiments.cli.sim2real", "the shipped detectors' clean scores on real recordings against the twin's"),
    "monitor": ("experiments.cli.monitor", "run the saved window detectors over a (growing) 252-column log"),
    "demo": ("experiments.cli.demo", "real surgeon motion, four attacks and the shipped detectors: a table, a recording"),
    "train-detectors": ("experiments.cli.train_detectors", "train the shipped window detectors and their alarm thresholds"),
}
#: Modules a parser must not import (seconds of start-up between them).
HEAVY_MODULES = ("torch", "scipy", "mujoco", "rerun", "pyarrow", "dm_control")
#: Exit status of a usage or input error, and of a failed check.
EXIT_USAGE, EXIT_CHECK_FAILED = 2, 1


class UsageError(ValueError):
    """A bad command-line argument or input, with a message for the user (exit status 2)."""


def source_constant(module: str, name: str) -> Any:
    """The value of a module-level ``name = <literal>`` in ``module``'s source, without importing it.

    A dict literal gives its keys (a tuple). Raises LookupError when there is no such literal, so
    that a changed source fails loudly (tests compare every use with the imported value).
    """
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise LookupError(f"{module}: not found")
    tree = ast.parse(Path(spec.origin).read_text(encoding="utf-8"))
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        if any(isinstance(t, ast.Name) and t.id == name for t in targets) and node.value is not None:
            value = node.value
            if isinstance(value, ast.Dict):
                return tuple(ast.literal_eval(k) for k in value.keys if k is not None)
            try:
                return ast.literal_eval(value)
            except ValueError:
                break
    raise LookupError(f"{module}.{name}: not a module-level literal")


def plain(doc: str | None) -> str:
    """A module docstring as help text: without RST markup (double backquotes)."""
    return (doc or "").replace("``", "")


# ---------------------------------------------------------------------------- outputs


def add_mkdir_option(p: argparse.ArgumentParser) -> None:
    """``--mkdir``: create missing parent folders of the output paths instead of refusing them."""
    p.add_argument("--mkdir", action="store_true", help="create missing folders of output paths (default: a missing "
                   "folder is an error)")


def add_read_options(p: argparse.ArgumentParser, cache_condition: str = "") -> None:
    """``--cache-dir`` and ``--tolerate-truncated``, the options of a command that reads logs;
    ``cache_condition`` prefixes the cache option's help (e.g. "with --cache: ")."""
    p.add_argument("--cache-dir", type=Path, default=None, metavar="DIR",
                   help=f"{cache_condition}folder of the read cache (default: $RAVEN2_TWIN_CACHE_DIR, else "
                   "$XDG_CACHE_HOME/raven2-twin, else ~/.cache/raven2-twin)")
    p.add_argument("--tolerate-truncated", action="store_true",
                   help="drop a truncated last row (with a warning) instead of failing (default: fail)")


def add_recording_options(p: argparse.ArgumentParser, params_help: str) -> None:
    """``--uiuc DIR`` and ``--params``, the options of a command that replays the UIUC recordings
    (realcheck, sim2real); ``params_help`` says what the command does with the parameters."""
    from twin.resources import data_dir

    p.add_argument("--uiuc", type=Path, default=data_dir(),
                   help="folder with files named and laid out as the UIUC raven2_sim recordings (any subset; default: "
                        "the vendored data/uiuc_raven2_sim)")
    p.add_argument("--params", default="shipped",
                   help=f"twin parameter file {params_help}, 'shipped' for the shipped calibration "
                        "(models/raven2_params.json; default) or 'facts' for TwinParams() (the facts' values, nothing fitted)")


def check_output(path: Path | None, option: str, mkdir: bool) -> None:
    """Refuse an output file path that is a folder, or whose folder does not exist (unless
    ``mkdir``: then the folder is created)."""
    if path is None:
        return
    if path.is_dir():
        raise UsageError(f"{option} {path}: is a folder, expected a file path")
    _parent_exists(path, option, mkdir)


def check_output_folder(path: Path | None, option: str, mkdir: bool) -> None:
    """Refuse an output folder that is a file, or whose parent folder does not exist (unless
    ``mkdir``); the folder itself may be new."""
    if path is None:
        return
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option} {path}: is a file, expected a folder")
    _parent_exists(path, option, mkdir)


def _parent_exists(path: Path, option: str, mkdir: bool) -> None:
    parent = path.parent
    if parent.exists() and not parent.is_dir():
        raise UsageError(f"{option} {path}: {parent} is a file, not a folder")
    if not parent.exists():
        if not mkdir:
            raise UsageError(f"{option} {path}: folder {parent} does not exist (create it, or pass --mkdir)")
        parent.mkdir(parents=True, exist_ok=True)


def check_input(path: Path, option: str, folder_ok: bool = False) -> None:
    """Refuse a missing input file (or a folder where a file is expected) with a clear message."""
    if not path.exists():
        raise UsageError(f"{option} {path}: no such file")
    if path.is_dir() and not folder_ok:
        raise UsageError(f"{option} {path}: is a folder, expected a file")


# ---------------------------------------------------------------------------- parser and main


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, ``raven2-twin CMD: error: ...``, and a pointer
    to ``--help`` (not the whole usage block); the subparsers it makes are of the same kind."""

    #: The subcommand named on the command line (set by build_parser), for errors the top level finds.
    chosen: str | None = None

    def error(self, message: str) -> NoReturn:
        prog = f"raven2-twin {self.chosen}" if self.prog == "raven2-twin" and self.chosen else self.prog
        self.exit(EXIT_USAGE, f"{prog}: error: {message} (see '{prog} --help')\n")


class Once(argparse.Action):
    """An option that may be given once: a second occurrence is an error naming both values
    (argparse would keep the last silently)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        if getattr(namespace, self.dest, None) is not None:
            parser.error(f"{option_string} given twice ({getattr(namespace, self.dest)}, then {values}): "
                         f"one per session, expected it once")
        setattr(namespace, self.dest, values)


def _chosen(argv: list[str]) -> str | None:
    """The subcommand named in ``argv`` (the first word that is one), if any."""
    return next((a for a in argv if a in SUBCOMMANDS), None)


def build_parser(only: str | None = None, every: bool = False) -> argparse.ArgumentParser:
    """The parser: every subcommand listed; ``only`` (or, with ``every``, all) given its options."""
    parser = OneLineParser(prog="raven2-twin", description="RAVEN II digital-twin integrity testbed. "
                                     "Run 'raven2-twin COMMAND --help' for a command's options. Documentation: "
                                     "README.md and docs/ in the project.")
    parser.chosen = only
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, text) in SUBCOMMANDS.items():
        if every or name == only:
            importlib.import_module(module).add_parser(sub)
        else:
            sub.add_parser(name, help=text)
    return parser


#: Library wording -> the command line's (library messages name Python keywords, users type flags).
FLAG_WORDING = {"read with tolerate_truncated_last_row=True to drop it": "pass --tolerate-truncated to drop it",
                "(a later onset, or another part of the commands)": "(a later --onset, or for --commands uiuc-teleop "
                "another --offset)"}


def _message(exc: BaseException) -> str:
    """A user-facing message: OSErrors as 'PATH: reason' rather than '[Errno N] ...', library
    keywords replaced by the flags of FLAG_WORDING."""
    if isinstance(exc, OSError) and exc.strerror:
        where = exc.filename if exc.filename is not None else ""
        return f"{where}: {exc.strerror[0].lower()}{exc.strerror[1:]}" if where else exc.strerror
    text = str(exc)
    for library, flag in FLAG_WORDING.items():
        text = text.replace(library, flag)
    return text


def fail(command: str, exc: BaseException | str) -> int:
    """Print ``raven2-twin COMMAND: error: ...`` to stderr; returns EXIT_USAGE."""
    text = exc if isinstance(exc, str) else _message(exc)
    print(f"raven2-twin {command}: error: {text}", file=sys.stderr)
    return EXIT_USAGE


def main(argv: list[str] | None = None) -> int:
    """Entry point: parse, run, and turn expected errors into one message and exit status 2."""
    os.environ.setdefault("MUJOCO_GL", "disable")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(_chosen(argv)).parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except Exception as exc:
        if isinstance(exc, _expected()):
            return fail(args.command, exc)
        raise


def _expected() -> tuple[type[BaseException], ...]:
    """Errors that are the user's input, not a bug: ValueError (LogFormatError, UsageError, ...),
    OSError (files), and the simulation's own (SimulationError, EStop) when their modules ran."""
    found: list[type[BaseException]] = [ValueError, OSError]
    for module, name in (("twin.replay", "SimulationError"), ("twin.control", "EStop")):
        if module in sys.modules:
            found.append(getattr(sys.modules[module], name))
    return tuple(found)

