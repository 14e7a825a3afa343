"""Every result table regenerates from the committed JSON byte for byte: the README's and docs'
tables (each printed by the command quoted beside it) and the committed reports' Markdown
(``raven2-twin report``, its figures drawn but not written)."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest

from experiments.campaign.tables import readme_table
from experiments.crosscheck import readme_table as crosscheck_table
from experiments.reports import load_report
from experiments.sim2real import table as sim2real_table

ROOT = Path(__file__).resolve().parents[1]
#: ``python -m MODULE results/X.json`` in a document -> the table function that command prints.
TABLES = {"experiments.campaign": readme_table, "experiments.crosscheck": crosscheck_table,
          "experiments.sim2real": sim2real_table}
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
REPORTS = sorted((ROOT / "results").glob("*-report/report.md"))


def _quoted_tables() -> list[tuple[Path, str, str]]:
    found = []
    for doc in DOCUMENTS:
        for module, result in re.findall(r"`python -m (experiments\.\w+) (results/[\w.-]+\.json)`", doc.read_text()):
            if module in TABLES:
                found.append((doc, module, result))
    return found


QUOTED = _quoted_tables()


def test_the_documents_quote_their_tables():
    assert {m for _, m, _ in QUOTED} == set(TABLES)


@pytest.mark.parametrize(("doc", "module", "result"), QUOTED, ids=lambda x: str(x).rpartition("/")[2])
def test_a_quoted_table_is_what_its_command_prints(doc, module, result):
    doc_json = load_report(ROOT / result).doc if module != "experiments.sim2real" else json.loads((ROOT / result).read_text())
    table = TABLES[module](doc_json)
    assert table in doc.read_text(), f"{doc.name}: the table of `python -m {module} {result}` differs from its JSON"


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
