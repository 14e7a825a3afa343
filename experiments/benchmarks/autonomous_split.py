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

import statistics
import sys
import time
from typing import Any

import twin.autonomous as autonomous
import twin.replay as replay
from experiments.benchmarks.splits import split_main, timed_calls
from twin.commands import sweep
from twin.model import Twin
from twin.params import TwinParams
from twin.throughput import PROBE_S, mj_step_rate

PARTS = ("rollouts_s", "engine_python_s", "record_s", "controller_s")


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
    return split_main("experiments.benchmarks.autonomous_split", __doc__, split, 3, argv)

if __name__ == "__main__":
    sys.exit(main())
