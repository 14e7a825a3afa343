"""raven2-twin bench-io TARGET [--json FILE]: read throughput of the 252-column log reader.

TARGET is a log file, or a size in MB: then a log of at least that size is generated from twin
telemetry (a short simulated sweep at 660 rows/s, tiled with shifted times and a small
per-copy perturbation) and kept for reuse. Measured on the same file, page cache warm:
read_log (no cache), read_log_cached building its cache, read_log_cached again
(from the cache), and pandas.read_csv of the same columns (C engine, and the pyarrow engine).
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from calibration.targets import PAPER_RATE_HZ
from experiments.jsonio import write_json
from twin.telemetry import Telemetry, resample_hold

#: Simulated seconds of the session that is tiled into a benchmark log.
BASE_SESSION_S = 10.0
#: Log rate of the generated file, rows/s: the rate the paper took its logs to have (dense rows make
#: the reader's per-row costs show; the figures in the README were measured at it).
BENCH_RATE_HZ = PAPER_RATE_HZ
#: Per-copy perturbation of the joints, rad (or m): keeps tiles distinct, inside the limits.
PERTURB = 1e-4
_REPO = Path(__file__).resolve().parents[2]


def base_session(seed: int = 0) -> Telemetry:
    """A short simulated sweep at the log rate (the tile of a benchmark log)."""
    from twin.commands import sweep
    from twin.trial import run_trial

    return resample_hold(run_trial(sweep(BASE_SESSION_S, seed=seed), None, engine="batched").clean, BENCH_RATE_HZ)


def tile(tel: Telemetry, copies: int, seed: int = 0) -> Telemetry:
    """``copies`` back-to-back copies of ``tel`` with continuing times and a small per-copy offset."""
    from twin.logformat import FIELDS

    n = len(tel)
    idx = np.tile(np.arange(n), copies)
    rng = np.random.default_rng(seed)
    offset = np.repeat(rng.uniform(-PERTURB, PERTURB, (copies, 7)), n, axis=0)
    time_ = tel.time[0] + np.arange(n * copies) / BENCH_RATE_HZ
    out = {f: getattr(tel, f)[idx] for f in FIELDS}
    out["time"] = time_
    out["jpos"] = out["jpos"] + offset
    out["jpos_d"] = out["jpos_d"] + offset
    out["enc"] = out["enc"] + offset[:, :3]
    return Telemetry(**out)


def make_bench_log(path: Path | str, size_mb: float, seed: int = 0) -> Path:
    """Write a log of at least ``size_mb`` MB (1e6 bytes) at ``path`` from tiled twin telemetry."""
    from twin.logformat import write_log

    path = Path(path)
    base = base_session(seed)
    probe = write_log(path, base)
    per_row = probe.stat().st_size / len(base)
    copies = max(1, math.ceil(size_mb * 1e6 / per_row / len(base) * 1.02))
    write_log(path, tile(base, copies, seed))
    return path


def _timed(fn: Any) -> tuple[float, Any]:
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


_HWM = "import re; print(re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read()).group(1))"


def _peak_rss_mb(path: Path) -> float | None:
    """Peak resident memory (MB) a fresh process adds by one uncached read_log of ``path``.

    Uses VmHWM from /proc (Linux; ru_maxrss would carry the parent's peak across exec).
    """
    code = f"import sys; from twin.logformat import read_log; read_log(sys.argv[1]); {_HWM}"
    base = f"import twin.logformat; {_HWM}"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(_REPO), os.environ.get("PYTHONPATH", "")])))
    try:
        full = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True, env=env)
        idle = subprocess.run([sys.executable, "-c", base], capture_output=True, text=True, check=True, env=env)
    except (OSError, subprocess.CalledProcessError):
        return None
    return (int(full.stdout.split()[-1]) - int(idle.stdout.split()[-1])) / 1024.0  # kB -> MiB


def bench_read(
    path_or_size_mb: Path | str | float,
    json_path: Path | str | None = None,
    workdir: Path | str | None = None,
    memory: bool = True,
    cache_dir: Path | str | None = None,
) -> dict[str, Any]:
    """Read throughput (MB/s, rows/s) of read_log, its cache and pandas on one log; returns a dict.

    ``path_or_size_mb``: an existing log, or a size in MB to generate (reused from ``workdir``,
    default a folder in the system temp dir). ``memory``: also measure the peak RSS increase of
    an uncached read in a fresh process (MB). ``cache_dir``: the read cache's folder (default:
    the user's cache folder; the log's entry is removed first). Written to ``json_path`` if given.
    """
    import pandas as pd

    from twin.dataset import cache_folder, read_log_cached
    from twin.logformat import FIELD_COLUMNS, FIELDS, read_log

    if isinstance(path_or_size_mb, (int, float)) and not isinstance(path_or_size_mb, bool):
        size_mb = float(path_or_size_mb)
        folder = Path(workdir) if workdir is not None else Path(tempfile.gettempdir()) / "raven2-twin-bench"
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"bench_{size_mb:g}mb.csv"
        generated_s = 0.0
        if not path.is_file() or path.stat().st_size < size_mb * 1e6:
            generated_s, _ = _timed(lambda: make_bench_log(path, size_mb))
    else:
        path, generated_s = Path(path_or_size_mb), 0.0
    size = path.stat().st_size
    shutil.rmtree(cache_folder(path, cache_dir), ignore_errors=True)
    used = sorted({c for f in FIELDS for c in FIELD_COLUMNS[f]})

    results: dict[str, dict[str, float]] = {}

    def record(name: str, seconds: float, rows: int) -> None:
        results[name] = {"seconds": seconds, "mb_per_s": size / 1e6 / seconds, "rows_per_s": rows / seconds}

    with open(path, "rb") as fh:  # warm the page cache so every reader sees the same state
        while fh.read(1 << 24):
            pass
    t, tel = _timed(lambda: read_log(path))
    rows = len(tel)
    record("read_log", t, rows)
    t, _ = _timed(lambda: read_log_cached(path, cache_dir))
    record("read_log_cached_build", t, rows)
    t, cached = _timed(lambda: read_log_cached(path, cache_dir))
    record("read_log_cached_hit", t, rows)
    if not np.array_equal(cached.jpos, tel.jpos):
        raise AssertionError("cached telemetry differs from the parsed telemetry")
    t, df = _timed(lambda: pd.read_csv(path, header=None, usecols=used, engine="c"))
    record("pandas_read_csv_c", t, len(df))
    del df
    t, df = _timed(lambda: pd.read_csv(path, header=None, usecols=used, engine="pyarrow"))
    record("pandas_read_csv_pyarrow", t, len(df))
    del df
    out: dict[str, Any] = {
        "file": str(path),
        "bytes": size,
        "mb": size / 1e6,
        "rows": rows,
        "columns_read": len(used),
        "generated_s": generated_s,
        "results": results,
        "cache_speedup": results["read_log"]["seconds"] / results["read_log_cached_hit"]["seconds"],
        "time_vs_pandas_c": results["read_log"]["seconds"] / results["pandas_read_csv_c"]["seconds"],
        "peak_rss_mb_read_log": _peak_rss_mb(path) if memory else None,
    }
    if json_path is not None:
        write_json(json_path, out)
    return out


def format_bench(res: dict[str, Any]) -> str:
    """A readable table of ``bench_read``'s result."""
    lines = [f"file {res['file']}: {res['mb']:.1f} MB, {res['rows']} rows, {res['columns_read']} of 252 columns read", ""]
    lines.append(f"{'reader':<26} {'s':>8} {'MB/s':>9} {'rows/s':>12}")
    for name, r in res["results"].items():
        lines.append(f"{name:<26} {r['seconds']:>8.3f} {r['mb_per_s']:>9.1f} {r['rows_per_s']:>12.0f}")
    lines.append("")
    lines.append(
        f"cache hit: {res['cache_speedup']:.1f}x faster than parsing; "
        f"read_log takes {res['time_vs_pandas_c']:.2f}x the time of pandas.read_csv (C engine, no validation or SI conversion)"
    )
    if res["peak_rss_mb_read_log"] is not None:
        lines.append(f"peak RSS increase of one uncached read_log: {res['peak_rss_mb_read_log']:.0f} MB")
    return "\n".join(lines)
