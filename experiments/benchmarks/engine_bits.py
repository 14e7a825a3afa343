"""Are the engines' outputs the same bits as at another commit? The check behind every
"byte-identical" claim of a speed change (issue 21: keep results bit-identical).

Runs a fixed set of scenarios through ``twin.replay.run_batched`` and
``twin.autonomous.run_continued`` (three rigs, cable creep on and off, 1, 2 and 7 trials on 1, 2 and
3 threads, every injection point, runs continued from their end, a shared engine, autonomous chains
on both engines (``python`` and ``c``, the latter named ``autonomous-c``) and teleoperation chains
with staggered phases, snapshots and a run continued from one, the teleoperation generator) and
keeps every array of every run (``RawRun`` fields, autonomous states, snapshots and corrections)
under a name that says where it came from. ``save`` writes them to an ``.npz``; ``compare``
recomputes them and lists each name whose dtype, shape or bytes differ, or that one side lacks.

Not registered in the CLI. Run at the old commit and then at the new one (about 20 s each on 2 cores):
``python -m experiments.benchmarks.engine_bits save BITS.npz`` and
``python -m experiments.benchmarks.engine_bits compare BITS.npz`` (exit status 1 on any difference).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from twin.autonomous import c_engine_drives, run_continued
from twin.commands import sweep, teleop
from twin.injection import Injection
from twin.model import Twin
from twin.params import TwinParams
from twin.replay import BatchedEngine, run_batched
from twin.timebase import TICKS_PER_S

DEG = np.pi / 180
SNAP = TICKS_PER_S  #: the tick of the snapshot the continued chains start from (1 s into a 2 s run)


def _keep(out: dict[str, np.ndarray], name: str, runs: list) -> None:
    """Every array of ``runs`` (RawRun or ContinuedRun) into ``out`` under ``name/i/field``."""
    for i, r in enumerate(runs):
        raw = getattr(r, "raw", r)
        for f in dataclasses.fields(raw):
            v = getattr(raw, f.name)
            if isinstance(v, np.ndarray):
                out[f"{name}/{i}/{f.name}"] = v
            elif v is not None:
                out[f"{name}/{i}/{f.name}"] = np.array(repr(v))
        if hasattr(r, "state"):
            for f in dataclasses.fields(r.state):
                out[f"{name}/{i}/state.{f.name}"] = getattr(r.state, f.name)
            for k, s in r.snapshots.items():
                for f in dataclasses.fields(s):
                    out[f"{name}/{i}/snap{k}.{f.name}"] = getattr(s, f.name)
            out[f"{name}/{i}/correction"] = r.correction


def scenarios(quick: bool = False) -> dict[str, np.ndarray]:
    """The arrays of every scenario (``quick``: one rig, a handful of runs, for the tests)."""
    out: dict[str, np.ndarray] = {}
    injs = [None, Injection("A", "step", 0, 1.0 * DEG, 1.0), Injection("B", "ramp", 1, 0.01, 0.5, 2.5),
            Injection("C-loop", "step", 2, 0.002, 1.2), Injection("C", "step", 0, 0.5 * DEG, 0.8),
            Injection("B", "step", 0, 0.02, 1.5), Injection("A", "ramp", 1, 2.0 * DEG, 0.5, 2.0)]
    base = TwinParams.default()
    nocreep = dataclasses.replace(base, creep=dataclasses.replace(base.creep, rate=(0.0,) * len(base.creep.rate)))
    seconds = 0.6 if quick else 3.0
    for rig in ("public-logs",) if quick else ("public-logs", "uiuc-2015", "legacy"):
        for pname, p in (("creep", base), ("nocreep", nocreep)):
            if pname == "nocreep" and (quick or rig != "public-logs"):
                continue
            params = dataclasses.replace(p, rig=rig)
            for load in ("500g",) if rig != "public-logs" or quick else ("500g", "unloaded"):
                twin = Twin(load, params, servo_in_engine=True)
                for n in (3,) if quick else (7, 2, 1):
                    trials = [(sweep(seconds, seed=10 + i), injs[i % len(injs)]) for i in range(n)]
                    for th in (2, 1) if quick else (2, 1, 3):
                        key = f"batched/{rig}/{pname}/{load}/n{n}/t{th}"
                        runs = run_batched(twin, trials, threads=th)
                        _keep(out, key, runs)
                        if rig != "uiuc-2015" and n > 1:  # continued from their ends (the filtered rig cannot)
                            more = [(sweep(0.4 * seconds, seed=30 + i), injs[(i + 2) % len(injs)]) for i in range(n)]
                            _keep(out, key + "/cont", run_batched(
                                twin, more, threads=th, settle_s=0.0, start=[(r.final_state, r.creep) for r in runs],
                                history=[r.jpos_d[-3:] for r in runs]))
                if rig == "uiuc-2015" or quick:
                    continue
                trials = [(sweep(2.0, seed=50 + i), injs[(i + 1) % len(injs)]) for i in range(5)]
                engine = BatchedEngine(twin, 5, threads=2)
                for rep in range(2):
                    _keep(out, f"engine/{rig}/{pname}/{load}/rep{rep}", run_batched(twin, trials, threads=2, engine=engine))
                # autonomous mode on both engines (the Python one under its name from before the C engine)
                for mode, engine, label in (("autonomous", "python", "autonomous"), ("autonomous", "c", "autonomous-c"),
                                            ("teleoperation", None, "teleoperation")):
                    if engine == "c" and not c_engine_drives(twin):
                        continue
                    for th in (2, 1):
                        key = f"cont/{rig}/{pname}/{load}/{label}/t{th}"
                        first = run_continued(twin, mode, trials, 100.0, tick0=[0, 7, 0, 23, 7],
                                              snapshots=(333, SNAP), threads=th, engine=engine)
                        _keep(out, key, first)
                        more = [(sweep(1.0, seed=70 + i), injs[(i + 3) % len(injs)]) for i in range(5)]
                        _keep(out, key + "/from_snap", run_continued(
                            twin, mode, more, 100.0, start=[r.snapshots[SNAP] for r in first],
                            tick0=[SNAP + t for t in (0, 7, 0, 23, 7)], threads=th, engine=engine))
                _keep(out, f"teleop/{rig}/{pname}/{load}", run_batched(
                    Twin(load, params, servo_in_engine=True), [(teleop(2.0, seed=3), injs[1]), (teleop(2.0, seed=4), None)],
                    threads=2))
    return out


def differences(saved: dict[str, np.ndarray], now: dict[str, np.ndarray]) -> list[str]:
    """The names whose dtype, shape or bytes differ between ``saved`` and ``now``, or that one lacks."""
    bad = [k for k in saved if k not in now or now[k].dtype != saved[k].dtype or now[k].shape != saved[k].shape
           or now[k].tobytes() != saved[k].tobytes()]
    return bad + [f"{k} (not saved)" for k in now if k not in saved]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.benchmarks.engine_bits", description=__doc__.split("\n")[0])
    parser.add_argument("action", choices=("save", "compare"))
    parser.add_argument("file", type=Path, help="the .npz of the saved arrays")
    parser.add_argument("--quick", action="store_true", help="the tests' small set of scenarios")
    args = parser.parse_args(argv)
    now = scenarios(args.quick)
    if args.action == "save":
        np.savez(args.file, **now)
        print(f"saved {len(now)} arrays to {args.file}")
        return 0
    if not args.file.is_file():
        parser.error(f"{args.file}: no such file (save it at the other commit first)")
    with np.load(args.file) as z:
        saved = {k: z[k] for k in z.files}
    bad = differences(saved, now)
    print(f"compared {len(saved)} saved arrays with {len(now)} now: {len(bad)} differ")
    for k in bad[:50]:
        print(f"  {k}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
