"""The wheel ships what the code reads: every package, and every file of the resource packages."""

from __future__ import annotations

import fnmatch
import tomllib
from pathlib import Path

from twin.resources import data_dir, models_dir, shipped_detectors_dir

ROOT = Path(__file__).resolve().parents[1]
CONFIG = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def _source_packages() -> set[str]:
    """Dotted names of the checkout's folders that hold Python code (tests and caches aside)."""
    found = set()
    for init in ROOT.rglob("__init__.py"):
        rel = init.parent.relative_to(ROOT)
        if rel.parts and rel.parts[0] not in {"tests", ".venv", "build", "dist"} and not rel.parts[0].startswith("."):
            found.add(".".join(rel.parts))
    return found


def test_every_package_is_listed_in_pyproject():
    assert _source_packages() == set(CONFIG["packages"])


def _matches(path: str, pattern: str) -> bool:
    """Whether setuptools' package-data ``pattern`` takes ``path`` (a ``*`` stays within one folder)."""
    return path.count("/") == pattern.count("/") and fnmatch.fnmatch(path, pattern)


def test_every_resource_file_is_package_data():
    for package in ("models", "data"):
        folder = ROOT / package
        patterns = CONFIG["package-data"][package]
        files = [p.relative_to(folder).as_posix() for p in folder.rglob("*")
                 if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".py"]
        missing = [f for f in files if not any(_matches(f, pat) for pat in patterns)]
        assert files and not missing, f"{package}/: files the wheel would leave out: {missing}"


def test_resources_resolve_to_the_shipped_files():
    assert (models_dir() / "raven2.xml").is_file()
    assert (data_dir() / "teleop_range.csv").is_file()
    assert (shipped_detectors_dir() / "thresholds.json").is_file()
