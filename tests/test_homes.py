"""One home per concept (issue 22): the literal 1000 appears in the packages only as the value of
a named constant in its home, so a new copy of the tick rate (or of the m -> mm, s -> ms factors)
fails here instead of drifting.

What counts: every number token of value 1000 (``1000``, ``1000.0``, ``1e3``, ``1_000``, ...) in
the code of twin/, calibration/, detectors/ and experiments/ (comments and prose do not count),
and the interval ``(0, 1000]`` in any string (a rate limit spelled out instead of TICKS_PER_S).
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("twin", "calibration", "detectors", "experiments")

#: (file, constant) whose value is the literal: the homes.
HOMES = {
    ("twin/timebase.py", "TICKS_PER_S"): "control ticks per second",
    ("twin/timebase.py", "MS_PER_S"): "s -> ms",
    ("twin/kinematics.py", "MM_PER_M"): "m -> mm",
    ("twin/session.py", "SEEDS_PER_SESSION"): "generator seeds per session seed (not a rate)",
    ("calibration/identify.py", "MIN_FRAMES"): "fewest rows identify accepts (not a rate)",
    ("detectors/evaluation.py", "CLUSTER_BOOT"): "cluster-bootstrap resamples of an alarm rate (not a rate)",
}
#: Files not yet folded (owned elsewhere while this was written), with at most this many literal
#: 1000s each; lower a count when a copy is folded, never raise one.
PENDING = {
    "calibration/plantfit.py": 1,  # LOG_BOUNDS 1e3: a bound, not a unit
    "experiments/train_detectors.py": 2,  # first training seed
    "twin/logformat.py": 1,  # a plausibility bound of logged degrees
}
INTERVAL = re.compile(r"\(0, 1000(\.0)?\]")


def _thousands(path: Path) -> list[tuple[int, str]]:
    """(line, token) of every number token of value 1000 in ``path``."""
    out = []
    for tok in tokenize.generate_tokens(io.StringIO(path.read_text()).readline):
        if tok.type == tokenize.NUMBER and ast.literal_eval(tok.string) == 1000:
            out.append((tok.start[0], tok.string))
    return out


def _home_lines(path: Path, rel: str) -> set[int]:
    """Lines of module-level ``NAME = <literal>`` assignments of this file's homes."""
    names = {name for file, name in HOMES if file == rel}
    lines = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and isinstance(node.value, ast.Constant):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and t.id in names for t in targets):
                lines.add(node.lineno)
    return lines


def _files() -> list[tuple[str, Path]]:
    return [(p.relative_to(ROOT).as_posix(), p) for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))]


def test_the_literal_1000_lives_only_in_its_homes():
    strays, over = [], []
    for rel, path in _files():
        found = [(line, tok) for line, tok in _thousands(path) if line not in _home_lines(path, rel)]
        if rel in PENDING:
            if len(found) > PENDING[rel]:
                over.append(f"{rel}: {len(found)} literal 1000s, at most {PENDING[rel]} (lines {[n for n, _ in found]})")
        else:
            strays += [f"{rel}:{line}: {tok}" for line, tok in found]
    assert not strays and not over, (
        "a literal 1000 outside its home: use twin.timebase.TICKS_PER_S (ticks/s, or ticks()/seconds()), "
        "twin.timebase.MS_PER_S (s -> ms) or twin.kinematics.MM_PER_M (m -> mm):\n" + "\n".join(strays + over))


def test_every_home_holds_its_literal_and_every_pending_file_exists():
    for (rel, name), what in HOMES.items():
        assert _home_lines(ROOT / rel, rel), f"{rel}: no module-level {name} = 1000 ({what})"
        assert any(line in _home_lines(ROOT / rel, rel) for line, _ in _thousands(ROOT / rel)), f"{rel}: {name}"
    for rel in PENDING:
        assert (ROOT / rel).is_file(), f"PENDING names {rel}, which is gone: drop it"


def test_no_string_spells_out_the_tick_rate_as_a_limit():
    bad = []
    for rel, path in _files():
        for tok in tokenize.generate_tokens(io.StringIO(path.read_text()).readline):
            if tok.type == tokenize.STRING and INTERVAL.search(tok.string):
                bad.append(f"{rel}:{tok.start[0]}")
    assert not bad, "write the limit as (0, {TICKS_PER_S}]: " + ", ".join(bad)


def test_the_scan_sees_every_spelling():
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "x.py"
        f.write_text("a = 1000\nb = 1000.0 * x  # 1000 in a comment\nc = 1e3\nd = '1000'\ne = 1_000\nf = 1000.5\n"
                     "g = 0o1750 + 1000j\n")
        assert [line for line, _ in _thousands(f)] == [1, 2, 3, 5, 7]


def test_the_time_and_unit_homes_say_what_the_copies_said():
    import numpy as np
    import pytest

    from twin.kinematics import MM_PER_M, display_unit
    from twin.timebase import (
        DECIMATION,
        TICKS_PER_S,
        WINDOW_FRAMES,
        WINDOW_ROWS,
        WINDOW_SPAN_ROWS,
        check_log_rate,
        seconds,
        ticks,
        twin_log_rate,
    )

    k = np.arange(0, 5_000_000, 7)
    assert np.array_equal(seconds(k), k / 1000.0)  # the quotient the copies computed, bit for bit (not k * TICK)
    assert all(ticks(seconds(int(n))) == n for n in k[:1000])
    assert WINDOW_ROWS == WINDOW_FRAMES * DECIMATION == 150 and WINDOW_SPAN_ROWS == 146 and TICKS_PER_S == 1000
    assert display_unit(2) == ("mm", MM_PER_M) and display_unit(0) == ("deg", 180 / np.pi)
    assert twin_log_rate(100.0) == 100.0 and twin_log_rate(100.0, 660) == 660.0 and twin_log_rate(100.0, 1000) == 1000.0
    for bad in (0.0, -1.0, 1000.5, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"--log-rate must be rows per second in \(0, 1000\]"):
            check_log_rate(bad, "--log-rate")
