"""The public recordings (Peng et al., Dryad doi:10.5061/dryad.tqjq2bw84): discovery and a read cache.

Discovery maps a folder laid out like the Dryad deposit (``record_*`` folders of 252-column
CSV logs, possibly nested one level by unzipping) to sessions:

- ``record_1_different_directions``, ``record_2_diff_sparsity``, ``record_4_home_decay_*``:
  one file = one session;
- ``record_3_time_decay_{idle,unloaded,500gload}``: one condition = one session whose files
  are the hourly logs ``*_h0`` .. ``*_h5`` in hour order.

The cache keeps the SI telemetry of a log as an uncompressed NPZ in one cache directory
(``default_cache_dir``: ``$RAVEN2_TWIN_CACHE_DIR``, else ``$XDG_CACHE_HOME/raven2-twin``, else
``~/.cache/raven2-twin``; or the ``cache_dir`` a caller passes), in a folder per log named after the
log and a hash of its absolute path, keyed on the file's size, mtime_ns, ``READER_VERSION`` and the
read options. Nothing is written beside the log unless ``cache_dir`` is its own folder.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from twin.atomic import atomic_path
from twin.logformat import FIELD_COLUMNS, FIELDS, READER_VERSION, LogReport, read_log_with_report, warn_dropped
from twin.telemetry import Telemetry

#: Record folder name pattern -> session kind. The condition is the pattern's group, if any.
RECORD_KINDS: tuple[tuple[re.Pattern[str], str], ...] = (
    (re.compile(r"record_1_different_directions"), "different_directions"),
    (re.compile(r"record_2_diff_sparsity"), "diff_sparsity"),
    (re.compile(r"record_3_time_decay_(idle|unloaded|500gload)"), "time_decay"),
    (re.compile(r"record_4_home_decay_(.+)"), "home_decay"),
)
#: Suffix of a log file (case-insensitive).
LOG_SUFFIX = ".csv"
#: Suffix of a log's cache folder (older versions put it beside the log; discovery skips those).
CACHE_SUFFIX = ".raven-cache"
#: Environment variable that overrides the default cache directory.
CACHE_ENV = "RAVEN2_TWIN_CACHE_DIR"
_HOUR = re.compile(r"_h(\d+)(?!.*_h\d)")


class DatasetLayoutError(ValueError):
    """A folder that is not laid out like the Dryad deposit (the message names it)."""


@dataclass(frozen=True)
class Session:
    """One recording session: its name, record-folder kind, condition and log files in order.

    kind is ``different_directions``, ``diff_sparsity``, ``time_decay`` or ``home_decay``;
    condition the time-decay load (``idle``, ``unloaded``, ``500gload``) or home-decay variant,
    else None; hours the hour index of each file (time decay only).
    """

    name: str
    kind: str
    condition: str | None
    files: tuple[Path, ...]
    folder: Path
    hours: tuple[int, ...] = ()

    @property
    def bytes(self) -> int:
        """Total size of the session's files, bytes."""
        return sum(f.stat().st_size for f in self.files)


def _record_kind(name: str) -> tuple[str, str | None] | None:
    for pattern, kind in RECORD_KINDS:
        m = pattern.fullmatch(name)
        if m:
            return kind, (m.group(1) if m.groups() else None)
    return None


def _logs(folder: Path) -> list[Path]:
    """Log files under ``folder`` (recursively, skipping hidden entries and caches), sorted."""
    out = []
    for p in folder.rglob("*"):
        rel = p.relative_to(folder).parts
        if any(part.startswith(".") or part.endswith(CACHE_SUFFIX) for part in rel):
            continue
        if p.is_file() and p.suffix.lower() == LOG_SUFFIX:
            out.append(p)
    return sorted(out)


def _record_folders(root: Path, depth: int = 3) -> list[Path]:
    if _record_kind(root.name):
        return [root]
    if depth == 0:
        return []
    found: list[Path] = []
    for child in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        found.extend(_record_folders(child, depth - 1))
    return found


def _sessions_of(folder: Path) -> list[Session]:
    matched = _record_kind(folder.name)
    if matched is None:
        raise DatasetLayoutError(f"{folder}: not a record folder")
    kind, condition = matched
    logs = _logs(folder)
    if not logs:
        warnings.warn(f"{folder}: record folder without {LOG_SUFFIX} logs, skipped", stacklevel=3)
        return []
    if kind != "time_decay":
        return [
            Session(f"{folder.name}/{f.relative_to(folder).with_suffix('').as_posix()}", kind, condition, (f,), folder)
            for f in logs
        ]
    by_hour: dict[int, Path] = {}
    for f in logs:
        m = _HOUR.search(f.stem)
        if m is None:
            raise DatasetLayoutError(f"{folder}: time-decay log {f.name} has no _h<hour> in its name (expected *_h0 .. *_h5)")
        hour = int(m.group(1))
        if hour in by_hour:
            raise DatasetLayoutError(f"{folder}: two logs for hour {hour}: {by_hour[hour].name} and {f.name}")
        by_hour[hour] = f
    hours = tuple(sorted(by_hour))
    return [Session(folder.name, kind, condition, tuple(by_hour[h] for h in hours), folder, hours)]


def discover(root: Path | str) -> tuple[Session, ...]:
    """Sessions under ``root`` (the deposit, a folder above it, or one record folder).

    Raises DatasetLayoutError naming the folder when no record folder with logs is found.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetLayoutError(f"{root}: not a folder")
    folders = _record_folders(root)
    if not folders:
        raise DatasetLayoutError(
            f"{root}: no Dryad record folders found (expected record_1_different_directions, record_2_diff_sparsity, "
            f"record_3_time_decay_{{idle,unloaded,500gload}} or record_4_home_decay_* within three levels)"
        )
    sessions = [s for folder in folders for s in _sessions_of(folder)]
    if not sessions:
        raise DatasetLayoutError(f"{root}: record folders found ({', '.join(f.name for f in folders)}) but no {LOG_SUFFIX} logs")
    return tuple(sessions)


# ------------------------------------------------------------------------------------ cache


def default_cache_dir() -> Path:
    """The user's cache directory for log caches: ``$RAVEN2_TWIN_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/raven2-twin``, else ``~/.cache/raven2-twin`` (not created here)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "raven2-twin"


def cache_folder(path: Path | str, cache_dir: Path | str | None = None) -> Path:
    """A log's cache folder: ``<cache_dir>/<file name>-<hash of its absolute path>.raven-cache``
    (``cache_dir`` default: ``default_cache_dir()``)."""
    path = Path(path)
    root = default_cache_dir() if cache_dir is None else Path(cache_dir)
    digest = hashlib.sha1(str(path.expanduser().resolve()).encode()).hexdigest()[:16]
    return root / f"{path.name}-{digest}{CACHE_SUFFIX}"


def cache_key(path: Path | str, **options: object) -> str:
    """Cache key of a log: its size, mtime_ns, READER_VERSION and a hash of the read options."""
    st = Path(path).stat()
    digest = hashlib.sha1(json.dumps(options, sort_keys=True, default=str).encode()).hexdigest()[:12]
    return f"{st.st_size}-{st.st_mtime_ns}-v{READER_VERSION}-{digest}"


def _load(entry: Path, path: Path) -> tuple[Telemetry, LogReport]:
    with np.load(entry, allow_pickle=False) as z:
        rows = int(z["report_rows"])
        arrays = {f: z[f] if f in z.files else np.broadcast_to(np.nan, (rows, len(FIELD_COLUMNS[f]))) for f in FIELDS}
        tel = Telemetry(**arrays)
        report = LogReport(
            path=path,
            rows=rows,
            dropped_rows=int(z["report_dropped_rows"]),
            bytes=int(z["report_bytes"]),
            fields=tuple(str(s) for s in z["report_fields"]),
            dropped_reason=str(z["report_dropped_reason"]),
        )
    return tel, report


def _store(folder: Path, key: str, tel: Telemetry, report: LogReport) -> None:
    arrays = {f: getattr(tel, f) for f in report.fields}  # fields not read stay NaN views, not stored
    arrays.update(
        report_rows=np.array(report.rows),
        report_dropped_rows=np.array(report.dropped_rows),
        report_bytes=np.array(report.bytes),
        report_fields=np.array(report.fields),
        report_dropped_reason=np.array(report.dropped_reason),
    )
    with atomic_path(folder / f"{key}.npz") as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    stamp = key.rsplit("-", 1)[0]
    for old in folder.glob("*.npz"):  # entries of an older version of the file or reader
        if not old.name.startswith(stamp + "-"):
            old.unlink(missing_ok=True)


#: The reader's options (bound once: the cache key is built from their values with defaults).
_READ_OPTIONS = inspect.signature(read_log_with_report)


def read_log_cached_with_report(
    path: Path | str, cache_dir: Path | str | None = None, **options: Any
) -> tuple[Telemetry, LogReport]:
    """``read_log_with_report`` through the cache in ``cache_dir`` (see ``read_log_cached``); same options."""
    path = Path(path)
    bound = _READ_OPTIONS.bind(path, **options)
    bound.apply_defaults()
    opts = dict(bound.arguments)
    del opts["path"], opts["chunk_rows"]  # how the file is read in blocks does not change the result
    if opts["columns"] is not None:
        opts["columns"] = list(dict.fromkeys(opts["columns"]))
        options = {**options, "columns": opts["columns"]}
    key = cache_key(path, **opts)
    folder = cache_folder(path, cache_dir)
    entry = folder / f"{key}.npz"
    if entry.is_file():
        try:
            return _load(entry, path)
        except (OSError, ValueError, KeyError) as exc:
            warnings.warn(f"{entry}: unreadable cache entry ({exc}); reading the log again", stacklevel=2)
    tel, report = read_log_with_report(path, **options)
    try:
        _store(folder, key, tel, report)
    except OSError as exc:
        warnings.warn(f"{folder}: could not write the cache ({exc}); continuing without it", stacklevel=2)
    return tel, report


def read_log_cached(path: Path | str, cache_dir: Path | str | None = None, **options: Any) -> Telemetry:
    """``twin.logformat.read_log`` with an NPZ cache (SI telemetry) in ``cache_dir``; same options.

    The first read parses the CSV and stores the result atomically in
    ``cache_folder(path, cache_dir)/<size>-<mtime_ns>-v<READER_VERSION>-<options hash>.npz``
    (``cache_dir`` default: ``default_cache_dir()``, never the log's folder unless passed); later
    reads with the same options load it. Editing the file or bumping READER_VERSION invalidates
    it. A dropped truncated row is warned about on every read, cached or not.
    """
    tel, report = read_log_cached_with_report(path, cache_dir, **options)
    warn_dropped(report)
    return tel
