"""``raven2-twin monitor``: the saved window detectors over a 252-column log, as it grows.

``raven2-twin monitor LOG [--follow] [--json FILE] [--scores-csv FILE] [--detectors DIR]`` scores
LOG window by window (non-overlapping windows of 30 frames of every 5th row, 150 rows, at the
log's own timestamps) with every detector of DIR, printing what each score is and its threshold,
each alarm with its time, detector and joint, and at the end each detector's largest score
against its threshold, the per-window latency p50/p99 on one thread and the rows per second
processed against the log's own rate. ``--json`` carries every window's scores and the
thresholds; ``--scores-csv`` writes ``t_s,detector,score,threshold,alarm`` per window and
detector (``t_s`` the window's last row, where its decision is made). The log is checked as
``raven2-twin inspect`` checks it (the same message, exit 2, e.g. for a log in radians), and a
log shorter than one window is refused (exit 2). ``--follow`` keeps polling a log that is
still being written (complete rows only; a truncated last row waits for its newline) until it
has not grown for ``--idle-timeout`` s; a log truncated, rewritten or replaced (rotated) while
it is followed is read again from its first row, said on a line of its own. DIR holds detectors
saved with their own ``save`` and a ``thresholds.json`` (experiments.monitor); the default,
models/detectors/, is filled by ``raven2-twin train-detectors`` with every window detector of
the registry.

``raven2-twin monitor --benchmark --json results/latency.json`` times the paper's network
(2 layers, hidden 64, 30 x 19 input, batch 1, one thread) on eager PyTorch, TorchScript and ONNX
Runtime (``pip install -e ".[onnx]"``), beside the machine's raw ``mj_step`` rate in the same
run. The top level imports nothing heavy.
"""

from __future__ import annotations

import argparse
import os
import platform
from pathlib import Path

from experiments.cli import UsageError, add_mkdir_option, check_input, check_output, plain
from experiments.jsonio import json_text, write_json

RUNTIME_CHOICES = ("auto", "onnxruntime", "torchscript", "eager")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``monitor`` subcommand."""
    p = subparsers.add_parser("monitor", help="run the saved window detectors over a (growing) 252-column log",
                              description=plain(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", type=Path, nargs="?", default=None, metavar="LOG", help="the 252-column log to monitor")
    p.add_argument("--follow", action="store_true", help="keep reading the log as it grows (default: score it once)")
    p.add_argument("--detectors", type=Path, default=None, metavar="DIR",
                   help="folder of saved detectors and thresholds.json (default models/detectors/)")
    p.add_argument("--runtime", choices=RUNTIME_CHOICES, default="auto",
                   help="LSTM runtime (default auto: onnxruntime when installed, else torchscript)")
    p.add_argument("--poll", type=float, default=0.2, metavar="S", help="with --follow: poll period, s (default 0.2)")
    p.add_argument("--idle-timeout", type=float, default=10.0, metavar="S",
                   help="with --follow: stop when the log has not grown for S s (default 10)")
    p.add_argument("--json", type=Path, default=None, metavar="FILE",
                   help="also write alarms, every window's scores, the thresholds and figures as JSON")
    p.add_argument("--scores-csv", type=Path, default=None, metavar="FILE",
                   help="write every window's scores as CSV: t_s,detector,score,threshold,alarm (t_s: the window's "
                   "last row, s; alarm 1 when score > threshold)")
    p.add_argument("--benchmark", action="store_true",
                   help="time the paper's network on each runtime (and mj_step) instead of monitoring a log")
    p.add_argument("--calls", type=int, default=2000, help="with --benchmark: timed calls per runtime (default 2000)")
    add_mkdir_option(p)
    p.set_defaults(func=run)


def _machine() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}"


def benchmark(calls: int, json_path: Path | None = None) -> dict:
    """The runtime comparison and the raw mj_step rate, measured in one run."""
    from experiments.monitor import runtime_latency
    from twin.throughput import mj_step_rate

    out = runtime_latency(n_calls=calls)
    out["mj_step_per_s"] = mj_step_rate(seconds=5.0)
    out["monitor_1khz"] = monitor_throughput()
    out["machine"] = _machine()
    out["command"] = f"raven2-twin monitor --benchmark --calls {calls}" + (f" --json {json_path}" if json_path else "")
    out["goal_p99_ms"] = 0.2
    return out


#: The throughput benchmark's file of each of the paper's detectors (its JSON's keys) and their options.
BENCH_FILES = {"lstm": "lstm.pt", "torque_motion": "torque.json", "tracking": "tracking.json"}
BENCH_OPTIONS = {"lstm": {"max_epochs": 1}}


def monitor_throughput(seconds: float = 30.0, seed: int = 0) -> dict:
    """The monitor over a simulated 1 kHz log (a sweep at 500 g with a 0.5 deg C step on the
    shoulder from half-way) with the paper-size LSTM (hidden 64, 2 layers; trained one epoch on
    it and its clean twin: latency does not depend on the weights), the torque-to-motion and
    tracking detectors fitted on the same windows, thresholds at their clean maximum: per-window
    latency, alarms and rows/s processed against the log's 1,000."""
    import tempfile

    from detectors.registry import PAPER_DETECTORS, spec
    from detectors.windows import concat, make_windows
    from experiments.monitor import load_detectors, monitor, save_thresholds
    from twin.commands import sweep
    from twin.injection import Injection, nominal_magnitude
    from twin.logformat import write_log
    from twin.params import TwinParams
    from twin.telemetry import resample_hold
    from twin.timebase import TICKS_PER_S
    from twin.trial import run_trial

    attack = Injection("C", "step", joint=0, magnitude=nominal_magnitude("C", 0, 0.5, TwinParams.default().gains),
                       onset=seconds / 2)
    trial = run_trial(sweep(seconds, seed), attack, "500g")
    clean, tel = resample_hold(trial.clean, TICKS_PER_S), resample_hold(trial.attacked, TICKS_PER_S)
    windows = concat([make_windows(clean, "clean"), make_windows(tel, "attacked", injection=attack)])
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        entries = {}
        for kind in PAPER_DETECTORS:
            name, det = BENCH_FILES[kind], spec(kind).make(BENCH_OPTIONS.get(kind))
            det.fit(windows).save(folder / name)
            entries[name] = (kind, float(det.score(windows.take(windows.label == 0)).max()))
        save_thresholds(folder, entries, "raven2-twin monitor --benchmark (benchmark detectors, not shipped)")
        write_log(folder / "bench.csv", tel)
        dets, _ = load_detectors(folder)
        res = monitor(folder / "bench.csv", dets)
    s = res.summary()
    alarms = {d.name: sum(a["detector"] == d.name for a in s["alarms"]) for d in dets}
    first = {d.name: min((a["t_start"] for a in s["alarms"] if a["detector"] == d.name), default=None) for d in dets}
    head = {"alarms": alarms, "first_alarm_t_start_s": first, "onset_s": attack.onset}
    return head | {key: s[key] for key in ("windows", "rows", "latency_p50_ms", "latency_p99_ms", "latency_max_ms",
                                    "rows_per_s_processed", "log_row_rate_hz", "read_parse_s", "score_s",
                                    "runtimes", "threads")} | {"log": f"sweep({seconds:g} s, seed={seed}), 500 g, 1 kHz"}


def run(args: argparse.Namespace) -> int:
    """Monitor LOG (or benchmark the runtimes) and print the alarms and figures."""
    check_output(args.json, "--json", args.mkdir)
    check_output(args.scores_csv, "--scores-csv", args.mkdir)
    if args.benchmark:
        if args.log is not None or args.follow or args.detectors is not None or args.scores_csv is not None:
            raise UsageError("--benchmark times the network alone: drop LOG, --follow, --detectors and --scores-csv")
        if args.calls < 10:
            raise UsageError(f"--calls must be at least 10, got {args.calls}")
        figures = benchmark(args.calls, args.json)
        print(json_text(figures), end="")
        if args.json is not None:
            write_json(args.json, figures)
        return 0
    if args.log is None:
        raise UsageError("give the LOG to monitor (or --benchmark)")
    check_input(args.log, "LOG")
    for name, v in (("--poll", args.poll), ("--idle-timeout", args.idle_timeout)):
        if not (v == v and 0 < v < float("inf")):
            raise UsageError(f"{name} must be a positive number of seconds, got {v}")
    from experiments.monitor import (
        DEFAULT_DIR,
        Alarm,
        Restart,
        load_detectors,
        monitor,
        score_meaning,
        too_short,
        write_scores_csv,
    )

    folder = args.detectors if args.detectors is not None else DEFAULT_DIR
    detectors, trained_by = load_detectors(folder, args.runtime)
    print(f"monitor {args.log}: {len(detectors)} detector(s) from {folder}", flush=True)
    for d in detectors:
        print(f"  {d.name} [{d.runtime}]: alarm when score > {d.threshold:.4g}; score = {score_meaning(d)}", flush=True)

    def show(alarm: Alarm) -> None:
        print(alarm.text(), flush=True)

    def restarted(r: Restart) -> None:
        print(f"RESTART {args.log} {r.reason}: read again from its first row (the old file reached row "
              f"{r.after_row}; {r.dropped_rows} rows of an incomplete window dropped)", flush=True)

    res = monitor(args.log, detectors, follow=args.follow, poll_s=args.poll, idle_timeout_s=args.idle_timeout,
                  on_alarm=show, on_restart=restarted)
    res.trained_by = trained_by
    s = res.summary()
    rate = s["log_row_rate_hz"]
    if not s["windows"]:
        raise ValueError(too_short(args.log, s["rows"], rate) + (f" (ended: {res.ended})" if args.follow else ""))
    print(f"ended: {res.ended}")
    print(f"{s['windows']} windows of {s['rows']} rows, {len(s['alarms'])} alarms")
    for d in detectors:
        sc = res.scores[d.name]
        k = max(range(len(sc)), key=sc.__getitem__)
        t0, t1 = res.window_t[k]
        print(f"  {d.name}: largest score {sc[k]:.4g} (t = {t0:.3f}-{t1:.3f} s) against threshold {d.threshold:.4g}, "
              f"{sum(v > d.threshold for v in sc)} of {len(sc)} windows above")
    if s["windows"]:
        print(f"per-window latency (one thread): p50 {s['latency_p50_ms']:.3f} ms, p99 {s['latency_p99_ms']:.3f} ms, "
              f"max {s['latency_max_ms']:.3f} ms")
        print(f"processed {s['rows_per_s_processed']:,.0f} rows/s (read, parse and score) against the log's "
              f"{rate:,.1f} rows/s and a 1 kHz log's 1,000" if rate else "")
    if args.json is not None:
        write_json(args.json, {**s, "log": str(args.log), "detectors_dir": str(folder), "machine": _machine()})
    if args.scores_csv is not None:
        write_scores_csv(args.scores_csv, res)
    return 0
