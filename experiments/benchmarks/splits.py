"""What the split benchmarks share (``autonomous_split``, ``batched_split``): the timing of the calls a
run makes, and their command line."""

from __future__ import annotations

import argparse
import contextlib
import json
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


@contextlib.contextmanager
def timed_calls(module: Any, name: str, acc: dict[str, float], key: str, per_thread: bool = False) -> Iterator[None]:
    """``module.name`` (a function, or a method when ``module`` is a class) wrapped so that its wall
    seconds add to ``acc[key]``, for the measurement only (restored on exit). ``per_thread``: to
    ``acc[key@THREAD]`` instead, THREAD the calling thread's name, and its CPU seconds on that thread
    (``time.thread_time``: the wall less the waits, for the interpreter's lock among them) to
    ``acc[key_cpu@THREAD]``."""
    fn: Callable[..., Any] = getattr(module, name)

    def wrapped(*args: Any, **kwargs: Any) -> Any:
        t, c = time.perf_counter(), time.thread_time()
        try:
            return fn(*args, **kwargs)
        finally:
            if per_thread:
                thread = threading.current_thread().name
                acc[f"{key}@{thread}"] = acc.get(f"{key}@{thread}", 0.0) + time.perf_counter() - t
                acc[f"{key}_cpu@{thread}"] = acc.get(f"{key}_cpu@{thread}", 0.0) + time.thread_time() - c
            else:
                acc[key] += time.perf_counter() - t

    setattr(module, name, wrapped)
    try:
        yield
    finally:
        setattr(module, name, fn)


def split_main(prog: str, doc: str | None, split: Callable[[int, float, int], dict[str, Any]], rounds: int,
               argv: list[str] | None = None) -> int:
    """A split benchmark's command line: ``split(trials, seconds, rounds)`` run, each round's and the
    medians' figures printed (``rounds`` the default count), the whole result written with ``--json``."""
    ap = argparse.ArgumentParser(prog=f"python -m {prog}", description=(doc or "").split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per trial (default 10)")
    ap.add_argument("--rounds", type=int, default=rounds)
    ap.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the figures as JSON")
    args = ap.parse_args(argv)
    res = split(args.trials, args.seconds, args.rounds)
    for r in res["rounds"]:
        print(" ".join(f"{k} {r[k]:.3f}" for k in res["medians"]))
    rate = f" (mj_step {res['mj_step_per_s']:,.0f}/s)" if "mj_step_per_s" in res else ""
    print(f"medians: {json.dumps({k: round(v, 4) for k, v in res['medians'].items()})}{rate}")
    if args.json is not None:
        from experiments.jsonio import write_json

        write_json(args.json, res)
    return 0
