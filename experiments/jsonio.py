"""Strict JSON, the one writer of every JSON file the experiments and commands write: no NaN or
Infinity (``finite`` makes them null), numpy values as Python numbers and lists."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any


def finite(obj: Any, reasons: dict[str, str] | None = None, where: str = "") -> Any:
    """``obj`` with numpy scalars and arrays as Python numbers and lists, tuples as lists, paths
    as text, and every NaN or infinity replaced by None; each replacement's JSON path goes into
    ``reasons`` when given. Keys stay as they are when text or integers (JSON writes an integer key
    as its digits), otherwise become text. Raises TypeError on a value JSON cannot hold."""
    if isinstance(obj, dict):
        return {(k if isinstance(k, str) or (isinstance(k, int) and not isinstance(k, bool)) else str(k)):
                finite(v, reasons, f"{where}/{k}") for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite(v, reasons, f"{where}/{i}") for i, v in enumerate(obj)]
    if hasattr(obj, "tolist") and not isinstance(obj, str | bytes):  # numpy scalar or array
        return finite(obj.tolist(), reasons, where)
    if isinstance(obj, bool) or obj is None or isinstance(obj, int | str):
        return obj
    if isinstance(obj, float):
        if math.isfinite(obj):
            return obj
        if reasons is not None:
            reasons.setdefault(where or "/", f"not a finite number ({obj!r})")
        return None
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{where or '/'}: {type(obj).__name__} is not JSON")


def json_text(obj: Any, indent: int | None = 2) -> str:
    """Strict JSON of ``obj`` (see ``finite``); a dict gets ``null_reasons`` for each null made
    from a non-finite number (reasons already given by the caller are kept)."""
    reasons: dict[str, str] = {}
    clean = finite(obj, reasons)
    if isinstance(clean, dict) and reasons:
        given = clean.get("null_reasons") or {}
        clean["null_reasons"] = {**reasons, **given}
    return json.dumps(clean, indent=indent, allow_nan=False) + "\n"


def write_json(path: Path | str, obj: Any, indent: int | None = 2) -> Path:
    """Write ``json_text(obj)`` atomically; returns the path."""
    from twin.atomic import write_text

    return write_text(path, json_text(obj, indent))


def table_main(argv: list[str] | None, usage: str, table: Callable[[Any], str]) -> int:
    """``python -m MODULE REPORT.json``: print ``table(report)`` (a README table from a report);
    exit 2 with ``usage`` on other arguments."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print(f"usage: {usage}", file=sys.stderr)
        return 2
    print(table(json.loads(Path(args[0]).read_text())))
    return 0


def read_json(path: str | Path) -> Any:
    """The JSON document in ``path`` (ValueError naming the file when it cannot be read or parsed)."""
    p = Path(path)
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{p}: cannot read a JSON report ({exc})") from None
