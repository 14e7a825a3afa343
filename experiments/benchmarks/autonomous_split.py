"""Where autonomous mode's wall time goes, beside the batched engine on the same trials (issue 21
item 4: autonomous within 1.3x of the batched engine).

The Python engine of ``twin.autonomous.run_continued`` (``engine="python"``, the reference since
the C engine became the default) continues its trials once per correction period (50 ms at 100
rows/s), each period one ``twin.replay.step_batched`` call. This splits the wall seconds of one
autonomous run into MuJoCo's rollouts (``twin.replay._timed_rollout``), the engine's Python around
them in each call (``step_batched`` less its rollouts: plans, gravity knots, controls, checks, creep),
the record (``record_segments``, once per run) and the rest (the controller: reported joints,
correction kinematics, the commands of each period), timing the same functions the runs call, wrapped
for the measurement only. Each round also times ``run_batched`` on the same trials, so the ratio is
read within one round on a machine whose speed drifts.

Not registered in the CLI: ``python -m experiments.benchmarks.autonomous_split [--trials 8]
[--seconds 10] [--rounds 3] [--json FILE]``; one round takes about 2 s on 2 cores.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import twin.autonomous as autonomous
import twin.replay as replay
from twin.commands import sweep
from twin.model import Twin
from twin.params import TwinParams
from twin.throughput import PROBE_S, mj_step_rate

PARTS = ("rollouts_s", "engine_python_s", "record_s", "controller_s")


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


def split(trials: int = 8, seconds: float = 10.0, rounds: int = 3, threads: int = 2) -> dict[str, Any]:
    """Per round: one autonomous run's wall seconds split into ``PARTS``, and the batched engine's
    wall seconds on the same trials; the medians of the rounds, and the raw ``mj_step`` rate
    (steps/s) probed before the first round."""
    params = TwinParams.default()
    twin = Twin("500g", params, servo_in_engine=True)
    jobs = [(sweep(seconds, seed=i), None) for i in range(trials)]
    rate = params.log_rate_hz
    autonomous.run_continued(twin, "autonomous", jobs[:2], rate, threads=threads, engine="python")  # warm-up
    step_rate = mj_step_rate("500g", PROBE_S)
    out = []
    for _ in range(rounds):
        acc = dict.fromkeys(("rollouts_s", "step_batched_s", "record_s"), 0.0)
        with timed_calls(replay, "_timed_rollout", acc, "rollouts_s"), \
                timed_calls(autonomous, "step_batched", acc, "step_batched_s"), \
                timed_calls(autonomous, "record_segments", acc, "record_s"):
            t = time.perf_counter()
            autonomous.run_continued(twin, "autonomous", jobs, rate, threads=threads, engine="python")
            wall = time.perf_counter() - t
        t = time.perf_counter()
        replay.run_batched(twin, jobs, threads=threads)
        batched = time.perf_counter() - t
        out.append({"autonomous_wall_s": wall, "rollouts_s": acc["rollouts_s"],
                    "engine_python_s": acc["step_batched_s"] - acc["rollouts_s"], "record_s": acc["record_s"],
                    "controller_s": wall - acc["step_batched_s"] - acc["record_s"], "batched_wall_s": batched,
                    "autonomous_over_batched": wall / batched})
    keys = out[0].keys()
    return {"trials": trials, "trial_seconds": seconds, "threads": threads, "mj_step_per_s": step_rate,
            "medians": {k: statistics.median(r[k] for r in out) for k in keys}, "rounds": out}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.benchmarks.autonomous_split", description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per trial (default 10)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the figures as JSON")
    args = ap.parse_args(argv)
    res = split(args.trials, args.seconds, args.rounds)
    for r in res["rounds"]:
        print(" ".join(f"{k} {v:.3f}" for k, v in r.items()))
    print(f"medians: {json.dumps({k: round(v, 4) for k, v in res['medians'].items()})} "
          f"(mj_step {res['mj_step_per_s']:,.0f}/s)")
    if args.json is not None:
        from experiments.jsonio import write_json

        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
