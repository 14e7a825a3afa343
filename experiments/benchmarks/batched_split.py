"""Where the batched engine's wall time goes, thread by thread (issue 21 item 1: the profile of the gap
between ``twin.replay.run_batched`` and ``mj_step x threads``).

``raven2-twin bench``'s trials (8 sweep trials of 10 s, a group of trials per thread) run through
``run_batched`` with the functions it calls wrapped for the measurement only
(``splits.timed_calls``, per thread: wall and CPU seconds): on each group's thread its
chunk loop (``_step_group``) split into MuJoCo's rollouts (``_timed_rollout``), the gravity
feed-forward (``_ChunkedGravity``: the knots' kinematics and the interpolation), the servo controls
(``_servo_controls``) and the rest of the loop (slices, the divergence check, the creep law), then
the group's record (``record_segments``); on the calling thread what comes before the groups start
and after they end (plans, start poses, model copies). A thread's wall less its CPU seconds in a
part is what it waited there (for the interpreter's lock, or for a core). Each round is read against
the raw ``mj_step`` rate probed right before and right after it (their mean), as the bench does.

What the numbers answer: the share of the slowest thread's time that is not physics, and which of
it the teleoperation path's controls computed in the C callback (as autonomous mode's C engine does)
would remove, the gravity and servo-control parts, against what would stay (the loop, the record).

Not registered in the CLI: ``python -m experiments.benchmarks.batched_split [--trials 8]
[--seconds 10] [--rounds 5] [--json FILE]``; one round takes about a second on 2 cores.
"""

from __future__ import annotations

import contextlib
import statistics
import sys
import time
from typing import Any

import twin.replay as replay
from experiments.benchmarks.splits import split_main, timed_calls
from twin.commands import sweep
from twin.model import Twin
from twin.params import TwinParams
from twin.throughput import mj_step_rate
from twin.timebase import TICKS_PER_S

#: the wrapped calls: (where, name, part)
CALLS = ((replay, "_step_group", "group"), (replay, "_timed_rollout", "rollouts"),
         (replay._ChunkedGravity, "__init__", "gravity_knots"), (replay._ChunkedGravity, "chunk", "gravity_chunks"),
         (replay, "_servo_controls", "controls"), (replay, "record_segments", "record"))
#: a group thread's parts, summing to its chunk loop and record
PARTS = ("rollouts", "gravity", "controls", "loop", "record")


def _thread_parts(acc: dict[str, float], thread: str, cpu: bool) -> dict[str, float]:
    """One thread's seconds (wall, or CPU with ``cpu``) per part of ``PARTS``."""
    suffix = f"{'_cpu' if cpu else ''}@{thread}"

    def get(part: str) -> float:
        return acc.get(part + suffix, 0.0)

    gravity = get("gravity_knots") + get("gravity_chunks")
    return {"rollouts": get("rollouts"), "gravity": gravity, "controls": get("controls"),
            "loop": get("group") - get("rollouts") - gravity - get("controls"), "record": get("record")}


def split(trials: int = 8, seconds: float = 10.0, rounds: int = 5, threads: int = 2) -> dict[str, Any]:
    """Per round: the batched run's wall seconds, each group thread's parts (wall and CPU seconds),
    the calling thread's share outside the groups, and the run's efficiency against the probes on
    either side of it; the medians of the rounds."""
    params = TwinParams.default()
    twin = Twin("500g", params, servo_in_engine=True)
    jobs = [(sweep(seconds, seed=i), None) for i in range(trials)]
    replay.run_batched(twin, jobs[:1], threads=1)  # warm-up
    ticks = trials * (seconds + replay.SETTLE_S) * TICKS_PER_S
    out = []
    for _ in range(rounds):
        acc: dict[str, float] = {}
        before = mj_step_rate("500g")
        with contextlib.ExitStack() as stack:
            for where, name, part in CALLS:
                stack.enter_context(timed_calls(where, name, acc, part, per_thread=True))
            t = time.perf_counter()
            replay.run_batched(twin, jobs, threads=threads, engine=replay.BatchedEngine(twin, trials, threads))
            wall = time.perf_counter() - t
        after = mj_step_rate("500g")
        names = sorted({k.split("@", 1)[1] for k in acc if k.startswith("group@")})
        per = {n: {"wall": _thread_parts(acc, n, False), "cpu": _thread_parts(acc, n, True)} for n in names}
        busy = {n: sum(p["wall"].values()) for n, p in per.items()}
        slowest = max(busy, key=busy.__getitem__)
        rate = (before + after) / 2
        out.append({"wall_s": wall, "mj_step_probes": [before, after],
                    "efficiency": ticks * params.substeps / (rate * threads * wall),
                    "threads": per, "slowest": slowest, "outside_groups_s": wall - busy[slowest],
                    **{f"{k}_s": per[slowest]["wall"][k] for k in PARTS},
                    "waited_s": sum(per[slowest]["wall"].values()) - sum(per[slowest]["cpu"].values()),
                    "not_physics_share": 1 - per[slowest]["wall"]["rollouts"] / wall})
    keys = [k for k in out[0] if isinstance(out[0][k], float)]
    return {"trials": trials, "trial_seconds": seconds, "threads": threads, "ticks": ticks,
            "medians": {k: statistics.median(r[k] for r in out) for k in keys}, "rounds": out}


def main(argv: list[str] | None = None) -> int:
    return split_main("experiments.benchmarks.batched_split", __doc__, split, 5, argv)

if __name__ == "__main__":
    sys.exit(main())
