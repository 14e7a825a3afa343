"""The report a reviewer reads to the end: ``raven2-twin report`` on every committed result file
it accepts gives prose with no Python repr, no long sentence twice, sentences that start
uppercase, and no table rows that carry no value (missing rows collapse into one line)."""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import pytest

from experiments import report as report_module
from experiments.reports import load_report

ROOT = Path(__file__).resolve().parents[1]


def _accepted() -> list[Path]:
    found = []
    for p in sorted((ROOT / "results").glob("*.json")):
        try:
            load_report(p)
        except ValueError:
            continue
        found.append(p)
    return found


ACCEPTED = _accepted()
#: What a repr looks like in prose: a dict or list literal, a constructor call, a bare None.
REPR = re.compile(r"\{'|\['|\bdict\(|\barray\(|\bNone\b|\bTrue\b|\bFalse\b")
#: A table cell that carries no value.
EMPTY = {"", "none", "–", "-", "n/a"}
#: The one line a table may carry for the rows it leaves out.
MISSING = "Rows left out"
#: A sentence of more words than this may appear once in a report.
LONG = 6


def render(paths: list[Path], out: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """The report's Markdown, its figures drawn (so a figure that fails to draw fails) but not written."""
    def drawn_not_written(fig, folder, name, top=1.0):
        report_module._plt().close(fig)
        return name

    monkeypatch.setattr(report_module, "_save", drawn_not_written)
    return report_module.write_report(paths, out).read_text()


def prose(md: str) -> list[str]:
    """The report's prose lines: not headings, tables, figures or code."""
    return [ln for ln in md.splitlines() if ln.strip() and not ln.startswith(("#", "|", "!["))]


def sentences(line: str) -> list[str]:
    return [s.strip() for s in re.split(r"(?<=[.!?])\s+", line.removeprefix("- ")) if s.strip()]


def tables(md: str) -> list[tuple[list[list[str]], list[str]]]:
    """Each table's body rows (cells) and the prose lines after it up to the next heading or table."""
    lines, found, i = md.splitlines(), [], 0
    while i < len(lines):
        if lines[i].startswith("|") and i + 1 < len(lines) and lines[i + 1].startswith("|---"):
            j = i + 2
            rows = []
            while j < len(lines) and lines[j].startswith("|"):
                rows.append([c.strip() for c in lines[j].strip("|").split("|")])
                j += 1
            after = []
            while j < len(lines) and not lines[j].startswith(("#", "|")):
                after.append(lines[j])
                j += 1
            found.append((rows, after))
            i = j
        else:
            i += 1
    return found


def empty_row(cells: list[str]) -> bool:
    """A row with no number in it and at least two empty cells: labels and nothing measured."""
    return not any(re.search(r"\d", c) for c in cells) and sum(c.lower() in EMPTY for c in cells) >= 2


def check_text(md: str) -> list[str]:
    """What a reviewer would stumble on, one line each (empty: nothing)."""
    problems = []
    for ln in prose(md):
        if REPR.search(re.sub(r"`[^`]*`", "", ln)):
            problems.append(f"repr in prose: {ln[:120]}")
        first = ln.removeprefix("- ").lstrip("*(")
        if first[:1].islower():
            problems.append(f"starts lowercase: {ln[:120]}")
    counts = Counter(s for ln in prose(md) for s in sentences(ln) if len(s.split()) > LONG)
    problems += [f"said {n} times: {s[:120]}" for s, n in counts.items() if n > 1]
    for rows, after in tables(md):
        blank = [r for r in rows if empty_row(r)]
        if blank:
            problems.append(f"{len(blank)} empty rows, e.g. {' | '.join(blank[0])}")
        if sum(MISSING in ln for ln in after) > 1:
            problems.append(f"more than one line for missing rows after a table: {after}")
    return problems


def test_the_checks_catch_what_they_look_for():
    md = ("Made by x; keys {'a': 1}.\n\nthe lowercase start.\n\n"
          "A long sentence of more than six words here. A long sentence of more than six words here.\n\n"
          "| a | b | c |\n|---|---|---|\n| A | none | – |\n| B | 1 | 2 |\n")
    problems = check_text(md)
    assert any(p.startswith("repr") for p in problems)
    assert any(p.startswith("starts lowercase") for p in problems)
    assert any(p.startswith("said 2 times") for p in problems)
    assert any("1 empty rows" in p for p in problems)
    assert check_text("A sentence. Another one.\n\n| a | b |\n|---|---|\n| A | 1 |\n\nRows left out: none.\n") == []


def test_every_accepted_committed_result_is_covered():
    kinds = {load_report(p).kind for p in ACCEPTED}
    assert kinds == {"floors", "crosscheck", "sequential"}, kinds


@pytest.mark.parametrize("src", ACCEPTED, ids=lambda p: p.name)
def test_a_committed_result_reports_readably(src, tmp_path, monkeypatch):
    md = render([src], tmp_path / "report", monkeypatch)
    problems = check_text(md)
    assert not problems, f"{src.name}: " + "\n".join(problems[:15])


def _committed_commands() -> list[tuple[str, list[Path]]]:
    """Each committed ``results/*-report/``'s folder and the result files its regeneration command names."""
    out = []
    for md in sorted((ROOT / "results").glob("*-report/report.md")):
        match = re.search(r"Regenerate with `raven2-twin report (.+?) --out (\S+)`", md.read_text())
        assert match, f"{md}: no regeneration command"
        out.append((md.parent.name, [ROOT / p for p in match.group(1).split()]))
    return out


@pytest.mark.parametrize(("folder", "paths"), _committed_commands(), ids=lambda x: x if isinstance(x, str) else "")
def test_a_committed_report_reads_without_repeats(folder, paths, tmp_path, monkeypatch):
    """Several files in one report (the sequential report has four): each explanation said once."""
    problems = check_text(render(paths, tmp_path / folder, monkeypatch))
    assert not problems, f"{folder}: " + "\n".join(problems[:15])
