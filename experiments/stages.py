"""The one stage store of the pipelines (campaign, sequential, cross-check, train-detectors).

A pipeline is a chain of stages (sessions -> fit -> clean hours -> thresholds -> evaluation); each
stage's output lives in a folder named by a *content key*: the hash of everything the output
depends on (the configuration fields the stage reads, its data's provenance, a layout version and
the source of the code that computes it, ``code_fingerprint``). A stage whose file exists is
loaded, not recomputed (resume); one that is computed is written atomically before the next
starts, so an interrupted run loses at most the stage in progress. The store records what this run
resumed and what it computed (provenance kept apart from the results: experiments.records
.RUN_METADATA) and draws the progress bars.

Keys: ``content_key(doc)`` is ``sha256(json.dumps(doc, sort_keys=True))[:16]``; each pipeline
composes its own ``doc`` (so its keys, recorded in its reports, stay what they were).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from experiments.jsonio import json_text, read_json
from twin.atomic import write_text

T = TypeVar("T")

#: The checkout (or install) root the code fingerprints are taken under.
ROOT = Path(__file__).resolve().parents[1]


def code_fingerprint(patterns: tuple[str, ...]) -> str:
    """Hash of the source files matching ``patterns`` (globs relative to the project root)."""
    h = hashlib.sha256()
    for pattern in patterns:
        for f in sorted(ROOT.glob(pattern)):
            h.update(f.relative_to(ROOT).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def content_key(doc: Any) -> str:
    """The 16-hex-digit key of a JSON-able description of a stage's inputs."""
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def progress_bar(progress: bool, total: float, desc: str, unit: str) -> Any:
    """A tqdm bar on stderr, left on screen when done (disabled, a no-op, when ``progress`` is false)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not progress, dynamic_ncols=True, leave=True, smoothing=0.1)


@dataclass
class StageStore:
    """A pipeline's folder of stages, and what this run loaded (``resumed``) or computed."""

    out: Path
    resumed: list[str] = field(default_factory=list)
    computed: list[str] = field(default_factory=list)

    def folder(self, stage: str, key: str) -> Path:
        """The folder of ``stage`` at content key ``key``: ``out/<stage>-<key>``."""
        return self.out / f"{stage}-{key}"

    def note(self, name: str, resumed: bool) -> None:
        """Record that stage ``name`` was resumed from its files (or computed in this run)."""
        (self.resumed if resumed else self.computed).append(name)

    def stage(self, name: str, path: Path, compute: Callable[[], T], load: Callable[[Path], T],
              save: Callable[[Path, T], None]) -> T:
        """``load(path)`` when ``path`` exists (resumed), else ``compute()`` then ``save(path, value)``
        (which must write atomically: twin.atomic); the stage is recorded either way."""
        if path.exists():
            self.note(name, True)
            return load(path)
        value = compute()
        path.parent.mkdir(parents=True, exist_ok=True)
        save(path, value)
        self.note(name, False)
        return value

    def json_stage(self, name: str, path: Path, compute: Callable[[], Any]) -> Any:
        """``stage`` for a JSON-able result, written with the strict writer (experiments.jsonio); a
        computed value is returned as its strict text parses (what a resumed run reads), so a computed
        and a resumed run agree, and the file is read once or not at all."""
        def strict() -> Any:
            return json.loads(json_text(compute()))

        return self.stage(name, path, strict, read_json, lambda p, v: write_text(p, json_text(v)))

    def provenance(self) -> dict[str, list[str]]:
        """What this run resumed and computed (run metadata, not results)."""
        return {"resumed": list(self.resumed), "computed": list(self.computed)}
