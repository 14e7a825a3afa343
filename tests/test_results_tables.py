"""Every generated result table regenerates from the committed JSON byte for byte: the README's and
docs' blocks (experiments.doctables, each under the command that prints it) and the committed
reports' Markdown (``raven2-twin report``, its figures drawn but not written)."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from experiments import doctables
from experiments.doctables import TABLES, blocks, documents, refreshed, render

ROOT = Path(__file__).resolve().parents[1]
REPORTS = sorted((ROOT / "results").glob("*-report/report.md"))
BLOCKS = [b for doc in documents(ROOT) for b in blocks(doc)]


def test_every_table_kind_is_generated_somewhere():
    assert {b.name for b in BLOCKS} == set(TABLES)
    assert any(b.document.name == "README.md" for b in BLOCKS)


@pytest.mark.parametrize("block", BLOCKS, ids=lambda b: f"{b.document.name}:{b.name}")
def test_a_generated_table_is_what_its_command_prints(block):
    text = block.document.read_text(encoding="utf-8")[block.start:block.end]
    assert text == render(block.name, block.files, ROOT) + "\n", f"{block.document.name}: `{block.command}` prints another table"


def test_a_stale_or_broken_block_is_found(tmp_path, monkeypatch):
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "motion_stats.json").symlink_to(ROOT / "results" / "motion_stats.json")
    (tmp_path / "docs").mkdir()
    good = render("motion", ["results/motion_stats.json"], ROOT)
    doc = tmp_path / "docs" / "a.md"
    head = "<!-- generated: python -m experiments.doctables motion results/motion_stats.json -->"
    doc.write_text(f"x\n{head}\n{good.replace('0.493', '0.494')}\n<!-- /generated -->\ny\n")
    assert refreshed(doc, tmp_path) != doc.read_text()
    monkeypatch.setattr(doctables, "ROOT", tmp_path)
    monkeypatch.setattr(doctables, "documents", lambda root=tmp_path: [doc])
    assert doctables.main(["--check"]) == 1 and "0.494" in doc.read_text()
    assert doctables.main(["--write"]) == 0 and doctables.main(["--check"]) == 0
    assert doc.read_text() == f"x\n{head}\n{good}\n<!-- /generated -->\ny\n"
    doc.write_text(f"{head}\n| a |\n")
    with pytest.raises(ValueError, match=r"a\.md:1: generated block without its closing"):
        blocks(doc)
    with pytest.raises(ValueError, match="no such result file"):
        render("motion", ["results/none.json"], tmp_path)
    with pytest.raises(ValueError, match="unknown table 'nope'"):
        render("nope", [], tmp_path)


@pytest.mark.parametrize("md", REPORTS, ids=lambda p: p.parent.name)
def test_a_committed_report_regenerates_byte_for_byte(md, tmp_path, monkeypatch):
    from experiments import report as report_module

    text = md.read_text()
    match = re.search(r"Regenerate with `raven2-twin report (.+?) --out (\S+)`", text)
    assert match, f"{md}: no regeneration command"
    paths, out = match.group(1).split(), match.group(2)
    (tmp_path / "results").mkdir()
    for p in paths:
        (tmp_path / p).symlink_to(ROOT / p)

    def drawn_not_written(fig, folder, name, top=1.0):  # the figure is drawn (so its name is decided), not rendered to PNG
        report_module._plt().close(fig)
        return name

    monkeypatch.setattr(report_module, "_save", drawn_not_written)
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        new = report_module.write_report(paths, out).read_text()
    finally:
        os.chdir(cwd)
    assert new == text
