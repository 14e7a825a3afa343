"""The dependency rule, read from the source: ``experiments -> detectors -> calibration -> twin``,
no import circle, and no study importing a command-line module (shared helpers live below the
commands: experiments.jsonio, twin.throughput). Every import counts, also one inside a
function or under ``TYPE_CHECKING``."""

from __future__ import annotations

import ast
from pathlib import Path

from experiments.cli import SUBCOMMANDS

ROOT = Path(__file__).resolve().parents[1]
#: The layers, lowest first: a module may import its own layer and those below it.
LAYERS = ("twin", "calibration", "detectors", "experiments")

#: Studies allowed to import the command line, and why.
CLI_CLIENTS = {
    # runs ``simulate`` then ``identify`` through experiments.cli.main on purpose: the path a user runs
    "experiments.defaults_check",
}
#: Circles not opened yet, each with where it is to be opened.
KNOWN_CIRCLES: set[frozenset[str]] = set()


def _modules() -> dict[str, Path]:
    found = {}
    for layer in LAYERS:
        for path in (ROOT / layer).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


MODULES = _modules()
#: Command-line modules: the package experiments.cli (the entry point, each subcommand's module and
#: the ``python -m`` scripts) and ``python -m experiments.campaign``.
CLI_MODULES = {m for m in MODULES if m == "experiments.cli" or m.startswith("experiments.cli.")} | {
    "experiments.campaign.__main__"}


def _imports(name: str, path: Path) -> set[str]:
    """The project's modules that ``name`` imports (``from a import b`` counts ``a.b`` when it is a module)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            out.add(module)
            out.update(f"{module}.{a.name}" for a in node.names if f"{module}.{a.name}" in MODULES)
    return {m for m in out if m in MODULES and m != name}


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _layer(module: str) -> int:
    return LAYERS.index(module.split(".")[0])


def test_imports_point_down_the_layers():
    upward = sorted(f"{m} imports {d}" for m, deps in GRAPH.items() for d in deps if _layer(d) > _layer(m))
    assert not upward, upward


def test_every_subcommand_lives_in_the_command_line_package():
    outside = sorted(m for m, _ in SUBCOMMANDS.values() if m not in CLI_MODULES or m not in MODULES)
    assert not outside, outside


def test_no_main_below_experiments():
    """The library layers (twin, calibration, detectors) hold no ``python -m`` script: experiment
    mains live in experiments.cli."""
    found = sorted(name for name, path in MODULES.items() if _layer(name) < LAYERS.index("experiments")
                   and 'if __name__ == "__main__"' in path.read_text(encoding="utf-8"))
    assert not found, found


def test_no_study_imports_a_command_line_module():
    studies = set(MODULES) - CLI_MODULES - CLI_CLIENTS
    found = sorted(f"{m} imports {d}" for m in studies for d in GRAPH[m] if d in CLI_MODULES)
    assert not found, found


def _circles() -> list[frozenset[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                circles.append(frozenset(comp))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    return circles


def test_no_import_circle():
    assert set(_circles()) <= KNOWN_CIRCLES, [sorted(c) for c in _circles() if c not in KNOWN_CIRCLES]


def test_the_rule_sees_what_it_checks():
    # the graph is read: the detectors import the twin, and the commands the command line
    assert "twin.atomic" in GRAPH["detectors.base"]
    assert "experiments.cli" in GRAPH["experiments.cli.simulate"]
