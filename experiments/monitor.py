"""A streaming monitor: the saved window detectors over a 252-column log, window by window.

The log is read as it grows (``LogTail``: complete rows only; a truncated last row waits for its
newline; a file truncated, rewritten or replaced under the reader is read again from its first
row), checked as ``raven2-twin inspect`` checks it (columns, numbers, finite used cells, increasing
time, plausible units), cut into non-overlapping detector windows of ``WINDOW_FRAMES x DECIMATION``
rows (twin.timebase: 150 rows; frames are every 5th row, windows 30 frames, ``detectors.windows``),
and each window is scored by every detector of a folder of saved detectors
(``load_detectors``), with an alarm when a score exceeds that detector's threshold. A full-rate
detector (detectors.full_rate: ``command_jerk``, ``response_jerk``, ``control_law_rows``) scores
every row of the window, the three rows before it as its history (carried from the window before;
a file's first three rows have none); its window score is its largest row score, and its alarm is
at the first row above the threshold (``Alarm.t_end``: that row's stamp). Every window's scores are
kept (``MonitorResult.per_window``, ``write_scores_csv``). Times are the log's own timestamps; the
row rate is read from them (twin.timebase.row_rate), and a full-rate detector fitted at another
rate is refused.

A detector folder holds the detectors' own saved files (``Detector.save``) and ``thresholds.json``:

    {"format": 1, "trained_by": "<the command that trained them>",
     "detectors": {"<file>": {"type": "lstm", "threshold": 1.5}, ...}}

with ``type`` a window or full-rate detector's name in detectors.registry (``lstm``, ``torque_motion``,
``tracking``, ``consistency``, ``control_law``, ``predictive``, ``command_jerk``, ...); ``score_meaning``
says what each one's score is, with its unit.

The LSTM fast path can run on another runtime than eager PyTorch (``FastLSTM``: TorchScript, or
ONNX Runtime from the optional ``[onnx]`` extra), chosen by ``experiments.monitor`` 's benchmark
(``runtime_latency``); its scores are checked against the detector's own on the first window.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from detectors.base import Detector, RowDetector
from detectors.full_rate import Jerk, RowLaw, stream_scores
from detectors.rows import LEAD, ROW_FIELDS, row_channels
from detectors.windows import WINDOW, WINDOW_FIELDS, WindowSet, make_windows
from twin.logformat import FIELD_COLUMNS, N_COLUMNS, TIME_COLUMN, UM_PER_M, LogFormatError, column_label, log_to_si
from twin.logformat import _check_units as check_units  # inspect's units check, the same message
from twin.resources import shipped_detectors_dir
from twin.telemetry import Telemetry
from twin.timebase import MS_PER_S, WINDOW_ROWS, row_rate, window_seconds
from twin.transmission import JOINTS, N_JOINTS

#: The default folder of shipped detectors (filled by ``raven2-twin train-detectors``).
DEFAULT_DIR = shipped_detectors_dir()
THRESHOLDS_FILE = "thresholds.json"
THRESHOLDS_FORMAT = 1
#: LSTM runtimes, fastest first on this machine (results/latency.json).
RUNTIMES = ("onnxruntime", "torchscript", "eager")
#: Largest |fast runtime score - detector score| accepted on the check window.
RUNTIME_ATOL = 1e-4
_FIELDS_NEEDED = tuple(dict.fromkeys(WINDOW_FIELDS + ROW_FIELDS))
#: Bytes at the start of a followed log compared on every poll: a file rewritten in place shows there.
HEAD_BYTES = 4096


class NoDetectorsError(FileNotFoundError):
    """The detector folder is missing or holds no thresholds file."""


def _window_specs() -> dict[str, Any]:
    """The detectors of detectors.registry a monitor runs (window and full-rate), by name."""
    from detectors.registry import REGISTRY

    return {name: sp for name, sp in REGISTRY.items() if sp.scale in ("window", "row")}


@dataclass
class Loaded:
    """One saved detector, its alarm threshold and the scorer the monitor calls."""

    name: str
    detector: Detector
    threshold: float
    scorer: Callable[[WindowSet], np.ndarray]
    runtime: str = "numpy"
    kind: str = ""

    @property
    def full_rate(self) -> bool:
        """Whether the detector scores every row (detectors.full_rate) rather than the window."""
        return isinstance(self.detector, RowDetector)


def _declared(kind: str, field: str) -> str:
    """The registry's ``field`` (score_meaning or score_title) of detector ``kind``; "<kind> score" where none."""
    sp = _window_specs().get(kind)
    return getattr(sp, field) if sp is not None and getattr(sp, field) else f"{kind} score"


def score_title(d: Loaded) -> str:
    """A short title of what ``d``'s score is, with its unit, for plot panels (detectors.registry's
    ``score_title``; the LSTM's logit or probability)."""
    if d.kind == "lstm":
        if getattr(d.detector.config, "score_output", "logit") == "logit":
            return f"LSTM logit (log-odds; threshold {d.threshold:.3g} = probability {1 / (1 + math.exp(-d.threshold)):.3g})"
        return "LSTM attack probability, 0-1"
    return _declared(d.kind, "score_title")


def score_meaning(d: Loaded) -> str:
    """What ``d``'s score is, with its unit (detectors.registry's ``score_meaning``; the LSTM's logit or probability)."""
    if d.kind == "lstm":
        if getattr(d.detector.config, "score_output", "logit") == "logit":
            p = 1.0 / (1.0 + math.exp(-d.threshold))
            return (f"LSTM attack logit (log-odds, unitless; probability = sigmoid(logit), the threshold "
                    f"{d.threshold:.3g} is a probability of {p:.3g})")
        return "LSTM attack probability (sigmoid of the classification logit, 0-1)"
    return _declared(d.kind, "score_meaning")


def save_thresholds(folder: str | Path, entries: dict[str, tuple[str, float]], trained_by: str) -> Path:
    """Write ``thresholds.json`` for saved detectors ``{file: (registry name, threshold)}``
    (names of detectors.registry.REGISTRY, e.g. ``lstm``, ``torque_motion``, ``tracking``)."""
    doc = {"format": THRESHOLDS_FORMAT, "trained_by": trained_by,
           "detectors": {f: {"type": t, "threshold": float(th)} for f, (t, th) in entries.items()}}
    path = Path(folder) / THRESHOLDS_FILE
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path


def load_detectors(folder: str | Path, runtime: str = "auto") -> tuple[list[Loaded], str]:
    """The detectors of ``folder`` with their thresholds, and the folder's ``trained_by`` line.

    Raises ``NoDetectorsError`` when the folder or its thresholds file is missing, and
    ``ValueError`` naming the file and field for a bad thresholds file or detector file.
    """
    folder = Path(folder)
    path = folder / THRESHOLDS_FILE
    if not path.is_file():
        raise NoDetectorsError(
            f"{folder}: no {THRESHOLDS_FILE}: no detectors are shipped there yet (the folder is filled by "
            f"`raven2-twin train-detectors --out {folder}`); pass --detectors DIR with saved detectors and a "
            f"{THRESHOLDS_FILE}")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != THRESHOLDS_FORMAT or not isinstance(doc.get("detectors"), dict):
        raise ValueError(f"{path}: expected {{'format': {THRESHOLDS_FORMAT}, 'detectors': {{file: {{type, threshold}}}}}}")
    if not doc["detectors"]:
        raise NoDetectorsError(f"{path}: lists no detectors")
    types = _window_specs()
    out = []
    for name, entry in doc["detectors"].items():
        where = f"{path}: detectors[{name!r}]"
        if not isinstance(entry, dict) or entry.get("type") not in types:
            raise ValueError(f"{where}.type: expected a window or full-rate detector of detectors.registry "
                             f"({', '.join(types)}), got {entry!r}")
        th = entry.get("threshold")
        if isinstance(th, bool) or not isinstance(th, (int, float)) or not np.isfinite(th):
            raise ValueError(f"{where}.threshold: expected a finite number, got {th!r}")
        file = folder / name
        if not file.is_file():
            raise ValueError(f"{where}: no such detector file {file}")
        det = types[entry["type"]].load(file)
        out.append(Loaded(name, det, float(th), det.block_scores if isinstance(det, RowDetector) else det.score,
                          kind=entry["type"]))
    for d in out:
        if d.kind == "lstm":
            d.runtime, d.scorer = _fast_scorer(d.detector, runtime)
    return out, str(doc.get("trained_by", ""))


def available_runtimes() -> list[str]:
    """The LSTM runtimes importable here, fastest first."""
    out = []
    try:
        import onnxruntime  # noqa: F401

        out.append("onnxruntime")
    except ImportError:
        pass
    return out + ["torchscript", "eager"]


class FastLSTM:
    """An LSTMDetector's score (its frozen normalisation, then the classification head) on one
    thread, batch 1, through ``runtime``: ``eager`` PyTorch, ``torchscript`` (trace + freeze) or
    ``onnxruntime`` (the network exported to ONNX, one intra-op thread)."""

    def __init__(self, detector: Any, runtime: str) -> None:
        import torch

        if runtime not in RUNTIMES:
            raise ValueError(f"LSTM runtime {runtime!r}: expected one of {', '.join(RUNTIMES)}")
        torch.set_num_threads(1)
        self.runtime = runtime
        self.norm = detector.x_norm_
        self.sigmoid = detector.config.score_output != "logit"
        net = detector.net_.eval()
        example = torch.zeros((1, WINDOW, detector.x_norm_.mean.shape[-1]), dtype=torch.float32)
        if runtime == "eager":
            def run(x: np.ndarray) -> float:
                with torch.no_grad():
                    return float(net(torch.from_numpy(x))[0][0])
        elif runtime == "torchscript":
            import warnings

            with torch.no_grad(), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                scripted = torch.jit.freeze(torch.jit.trace(net, example).eval())

            def run(x: np.ndarray) -> float:
                with torch.inference_mode():
                    return float(scripted(torch.from_numpy(x))[0][0])
        else:
            session = onnx_session(net, example)

            def run(x: np.ndarray) -> float:
                return float(session.run(["logit"], {"x": x})[0][0])
        self._run = run

    def __call__(self, windows: WindowSet) -> np.ndarray:
        x = self.norm.apply(windows.x).astype(np.float32)
        out = np.array([self._run(np.ascontiguousarray(x[i : i + 1])) for i in range(len(x))])
        return 1.0 / (1.0 + np.exp(-out)) if self.sigmoid else out


def onnx_session(net: Any, example: Any) -> Any:
    """An ONNX Runtime session (one thread, sequential, all graph optimisations) of ``net``
    exported with input ``x`` and outputs ``logit``, ``disp``. Needs the ``[onnx]`` extra."""
    import io
    import warnings

    import onnxruntime as ort
    import torch

    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(net, (example,), buf, input_names=["x"], output_names=["logit", "disp"], dynamo=False)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(buf.getvalue(), opts, providers=["CPUExecutionProvider"])


def _fast_scorer(det: Any, runtime: str) -> tuple[str, Callable[[WindowSet], np.ndarray]]:
    names = available_runtimes() if runtime == "auto" else [runtime]
    if runtime != "auto" and runtime not in available_runtimes():
        raise ValueError(f"LSTM runtime {runtime!r} is not available here (install the [onnx] extra for onnxruntime)")
    return names[0], FastLSTM(det, names[0])


def alarm_joint(det: Detector, windows: WindowSet) -> str:
    """The positioning joint whose residual made a residual detector's score (``-`` for the
    LSTM, which scores the window as a whole)."""
    from detectors.torque_motion import TorqueMotion
    from detectors.tracking import Tracking, aligned_residuals

    if isinstance(det, TorqueMotion):
        k = int(np.argmax(np.abs(det.residuals(windows)[0]).max(axis=0)))
        return JOINTS[det.config.joints[k]]
    if isinstance(det, Tracking):
        r = np.abs(det.residual_norm_.apply(aligned_residuals(windows, det.lead_))[0])
        return JOINTS[int(np.argmax(np.nanmax(r, axis=0)))]
    return "-"


@dataclass(frozen=True)
class FileRestart:
    """A followed log read again from its first row (truncated, rewritten in place, or replaced):
    the rows read from the old file, why, and the bytes of an incomplete last line dropped."""

    after_row: int
    reason: str
    dropped_partial_bytes: int


@dataclass(frozen=True)
class Restart(FileRestart):
    """A ``FileRestart`` as the monitor saw it: also the windows scored before it and the rows of
    an incomplete window it dropped (windows never mix two files)."""

    after_window: int
    dropped_rows: int

    def to_json(self) -> dict[str, int | str]:
        """The summary JSON's entry, in its key order."""
        return {"after_row": self.after_row, "reason": self.reason, "dropped_partial_bytes": self.dropped_partial_bytes,
                "after_window": self.after_window, "dropped_rows": self.dropped_rows}


class LogTail:
    """Complete rows of a growing 252-column log, parsed and checked (SI units).

    ``poll()`` returns the rows completed since the last call as (k, 252) floats; a last row
    without its newline is held back until it is completed. Errors are ``LogFormatError``
    naming the file, 1-based row and 0-based column: a wrong column count, a cell that is not a
    number, NaN in a column the detectors read, time that does not increase, implausible units
    (the insertion or elbow jpos out of its range: ``raven2-twin inspect``'s check and message).

    A file that shrinks under the reader (truncated), whose first ``HEAD_BYTES`` change (rewritten
    in place) or whose path now names another file (rotated or replaced: the rest of the old file
    is read first) is read again from its first row: ``restarts`` records each (the row the old
    file had reached, why, the bytes of an incomplete row dropped), and row numbers in errors are
    the new file's. A path that is missing for a moment (between a rotation's rename and the new
    file) reads as no new rows.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.offset = 0
        self.rows = 0
        self.partial = b""
        self.last_time = -np.inf
        self.used = sorted({c for f in _FIELDS_NEEDED for c in FIELD_COLUMNS[f]} | {TIME_COLUMN})
        self.restarts: list[FileRestart] = []
        self._fh: Any = None
        self._id: tuple[int, int] | None = None
        self._head = b""
        self._replaced = False
        self._opened = False

    def close(self) -> None:
        """Close the file (``poll`` opens it again)."""
        if self._fh is not None:
            self._fh.close()
        self._fh, self._id = None, None

    def _open(self) -> bool:
        try:
            fh = open(self.path, "rb")  # noqa: SIM115 (held open across polls, closed by close())
        except FileNotFoundError:
            if not self._opened:
                raise
            return False
        st = os.fstat(fh.fileno())
        self._fh, self._id, self._opened = fh, (st.st_dev, st.st_ino), True
        return True

    def _restart(self, reason: str) -> None:
        self.restarts.append(FileRestart(self.rows, reason, len(self.partial)))
        self.offset, self.rows, self.partial, self.last_time, self._head = 0, 0, b"", -np.inf, b""

    def _changed(self) -> str | None:
        """Why the open file must be read again from its start (None: it only grew, or not)."""
        assert self._fh is not None
        size = os.fstat(self._fh.fileno()).st_size
        if size < self.offset:
            return f"truncated to {size} bytes after {self.offset} were read"
        if self._head:
            now = os.pread(self._fh.fileno(), len(self._head), 0)
            if now != self._head:
                return "rewritten in place (its first bytes changed)"
        return None

    def poll(self) -> np.ndarray:
        """The newly completed rows, (k, N_COLUMNS)."""
        if self._replaced:  # the old file was drained on the last poll: read the new one from its start
            self.close()
            self._replaced = False
            self._restart("replaced (the path names a new file: rotated or written atomically)")
        if self._fh is None and not self._open():
            return np.zeros((0, N_COLUMNS))
        why = self._changed()
        if why is not None:
            self._restart(why)
        try:
            st = os.stat(self.path)
            self._replaced = (st.st_dev, st.st_ino) != self._id
        except FileNotFoundError:  # renamed away: drain the old file, then wait for the new one
            self._replaced = True
        self._fh.seek(self.offset)
        data = self._fh.read()
        if len(self._head) < HEAD_BYTES and self.offset < HEAD_BYTES:
            self._head = (self._head + data)[:HEAD_BYTES]
        self.offset += len(data)
        data = self.partial + data
        cut = data.rfind(b"\n")
        if cut < 0:
            self.partial = data
            return np.zeros((0, N_COLUMNS))
        self.partial = data[cut + 1 :]
        lines = data[:cut].decode(errors="replace").split("\n")
        lines = [ln[:-1] if ln.endswith("\r") else ln for ln in lines]
        return self._parse(lines)

    @property
    def truncated(self) -> bool:
        """Whether a row without its newline is waiting."""
        return bool(self.partial.strip())

    def _parse(self, lines: list[str]) -> np.ndarray:
        first = self.rows + 1
        for i, ln in enumerate(lines):
            if ln.count(",") != N_COLUMNS - 1:
                raise LogFormatError(self.path, first + i, None,
                                     f"{ln.count(',') + 1} columns, expected {N_COLUMNS} comma-separated")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                flat = np.fromstring(",".join(lines), dtype=float, sep=",")
        except ValueError:  # a cell that is not a number: found below
            flat = np.zeros(0)
        if flat.size == len(lines) * N_COLUMNS:
            x = flat.reshape(len(lines), N_COLUMNS)
        else:
            for i, ln in enumerate(lines):
                for j, cell in enumerate(ln.split(",")):
                    try:
                        float(cell)
                    except ValueError:
                        raise LogFormatError(self.path, first + i, j,
                                             f"{cell!r} in {column_label(j)} is not a number") from None
            raise LogFormatError(self.path, first, None, "rows that could not be parsed as numbers")
        bad = ~np.isfinite(x[:, self.used])
        if bad.any():
            i, k = (int(v) for v in np.argwhere(bad)[0])
            col = self.used[k]
            raise LogFormatError(self.path, first + i, col, f"non-finite value in {column_label(col)}")
        t = x[:, TIME_COLUMN]
        prev = np.r_[self.last_time, t[:-1]]
        back = t <= prev
        if back.any():
            i = int(np.argmax(back))
            raise LogFormatError(self.path, first + i, TIME_COLUMN,
                                 f"time {t[i]!r} s does not increase on the row before ({prev[i]!r} s)")
        check_units(self.path, x, _ALL_COLUMNS, self.rows)
        self.last_time = float(t[-1])
        self.rows += len(lines)
        return x


_ALL_COLUMNS = {c: c for c in range(N_COLUMNS)}


def rows_to_telemetry(x: np.ndarray) -> Telemetry:
    """Telemetry (SI) of 252-column rows, with the fields the window detectors read (time and
    detectors.windows.WINDOW_FIELDS); the others are zero."""
    n = len(x)
    zeros = np.zeros((n, N_JOINTS))

    def cols(name: str) -> np.ndarray:
        return x[:, list(FIELD_COLUMNS[name])]

    return Telemetry(time=x[:, TIME_COLUMN].copy(), jpos=log_to_si(cols("jpos")), jpos_d=log_to_si(cols("jpos_d")),
                     mpos=log_to_si(cols("mpos")), mpos_d=log_to_si(cols("mpos_d")), mvel=log_to_si(cols("mvel")),
                     jvel=zeros, tau=cols("tau").copy(), dac=zeros,
                     enc=np.zeros((n, 3)), tip=cols("tip") / UM_PER_M)


@dataclass(frozen=True)
class Alarm:
    """One alarm: a window's score above its detector's threshold. ``window`` counts the log's
    scored windows from 0; ``t_start``, ``t_end`` its first and last row's timestamps (s; the
    decision is at ``t_end``; a full-rate detector's at its first row above the threshold, whose
    stamp ``t_end`` is then); ``detector`` the detector's file in the folder; ``joint`` the
    positioning joint whose residual made the score (``-`` for the LSTM: ``alarm_joint``)."""

    window: int
    t_start: float
    t_end: float
    detector: str
    score: float
    threshold: float
    joint: str

    def to_json(self) -> dict[str, Any]:
        """The alarm as the monitor's JSON writes it (``alarms[]``)."""
        return {"window": self.window, "t_start": self.t_start, "t_end": self.t_end, "detector": self.detector,
                "score": self.score, "threshold": self.threshold, "joint": self.joint}

    def text(self) -> str:
        """The alarm as one printed line."""
        return (f"ALARM t = {self.t_start:.3f}-{self.t_end:.3f} s  {self.detector}  joint {self.joint}  "
                f"score {self.score:.4g} > {self.threshold:.4g}")


@dataclass(frozen=True)
class WindowDecision:
    """One scored window: its index, first and last row's timestamps (s; the decision is at
    ``t_end_s``), each detector's score, and the detectors that alarmed (score > threshold), in
    the folder's order."""

    window: int
    t_start_s: float
    t_end_s: float
    scores: dict[str, float]
    alarms: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        """The decision as the monitor's JSON writes it (``per_window[]``)."""
        return {"window": self.window, "t_start_s": self.t_start_s, "t_end_s": self.t_end_s, "scores": dict(self.scores),
                "alarms": list(self.alarms)}


@dataclass
class MonitorResult:
    """What a monitor run saw: alarms (``Alarm``), per-window latencies (s), every window's scores per
    detector with its start and end time (s), the detectors' thresholds, rows, their timestamps
    (of the file as last read), the files' restarts (``LogTail.restarts``) and the time spent
    reading and parsing (s)."""

    alarms: list[Alarm] = field(default_factory=list)
    latency_s: list[float] = field(default_factory=list)
    windows: int = 0
    rows: int = 0
    times: list[np.ndarray] = field(default_factory=list)
    scores: dict[str, list[float]] = field(default_factory=dict)
    window_t: list[tuple[float, float]] = field(default_factory=list)
    thresholds: dict[str, float] = field(default_factory=dict)
    meanings: dict[str, str] = field(default_factory=dict)
    restarts: list[Restart] = field(default_factory=list)
    runtime_check: dict[str, float] = field(default_factory=dict)
    read_s: float = 0.0
    ended: str = "end of log"
    runtimes: dict[str, str] = field(default_factory=dict)
    trained_by: str = ""
    row_tail: np.ndarray | None = None  #: the last rows' full-rate channels (the next window's history)

    def per_window(self) -> list[WindowDecision]:
        """One decision per scored window (``WindowDecision``)."""
        out = []
        for i, (t0, t1) in enumerate(self.window_t):
            sc = {name: v[i] for name, v in self.scores.items()}
            out.append(WindowDecision(i, t0, t1, sc, tuple(n for n, v in sc.items() if v > self.thresholds[n])))
        return out

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary: alarms, every window's scores with the thresholds, latency p50/p99
        (ms), rows/s processed, the log's rate, restarts of a followed file."""
        lat = np.asarray(self.latency_s) * MS_PER_S
        busy = float(np.sum(self.latency_s)) + self.read_s
        t = np.concatenate(self.times) if self.times else np.zeros(0)
        return {
            "windows": self.windows, "rows": self.rows, "alarms": [a.to_json() for a in self.alarms], "ended": self.ended,
            "thresholds": self.thresholds,
            "detectors": {n: {"threshold": th, "score": self.meanings.get(n, ""), "runtime": self.runtimes.get(n)}
                          for n, th in self.thresholds.items()},
            "per_window": [w.to_json() for w in self.per_window()],
            "restarts": [r.to_json() for r in self.restarts],
            "latency_p50_ms": float(np.percentile(lat, 50)) if len(lat) else None,
            "latency_p99_ms": float(np.percentile(lat, 99)) if len(lat) else None,
            "latency_max_ms": float(lat.max()) if len(lat) else None,
            "threads": 1,
            "rows_per_s_processed": self.rows / busy if busy > 0 else None,
            "log_row_rate_hz": row_rate(t) if len(t) > 1 else None,
            "read_parse_s": self.read_s, "score_s": float(np.sum(self.latency_s)),
            "runtimes": self.runtimes, "runtime_max_abs_diff_first_window": self.runtime_check,
            "trained_by": self.trained_by,
            "units": {"time": "s (the log's timestamps; a window's decision is at t_end_s)", "latency": "ms",
                      "scores": "per detector, see detectors.<name>.score"},
        }


#: Columns of ``write_scores_csv``.
SCORES_CSV_COLUMNS = ("t_s", "detector", "score", "threshold", "alarm")


def write_scores_csv(path: str | Path, res: MonitorResult) -> Path:
    """Write every window's score per detector as CSV (``SCORES_CSV_COLUMNS``, with a header):
    ``t_s`` the window's decision time (its last row's timestamp, s), ``alarm`` 1 when the score
    exceeds the threshold, else 0; rows in window order, detectors in the folder's order."""
    from twin.atomic import atomic_path

    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow(SCORES_CSV_COLUMNS)
        for w in res.per_window():
            for name, score in w.scores.items():
                th = res.thresholds[name]
                out.writerow([repr(w.t_end_s), name, repr(score), repr(th), int(score > th)])
    return path


def too_short(path: str | Path, rows: int, rate_hz: float | None) -> str:
    """The message for a log that holds no complete window."""
    rate = f" ({window_seconds(rate_hz):.3g} s at its {rate_hz:.4g} rows/s)" if rate_hz else ""
    return (f"{path}: {rows} complete row{'s' if rows != 1 else ''}, fewer than one detector window of {WINDOW_ROWS} "
            f"rows{rate}: nothing to score")


def monitor(path: str | Path, detectors: list[Loaded], follow: bool = False, poll_s: float = 0.2,
            idle_timeout_s: float = 10.0, on_alarm: Callable[[Alarm], None] | None = None,
            sleep: Callable[[float], None] = time.sleep,
            on_restart: Callable[[Restart], None] | None = None) -> MonitorResult:
    """Score every complete window of ``path`` (non-overlapping, ``WINDOW_ROWS`` rows).

    With ``follow`` the file is polled every ``poll_s`` s for new rows until it has not grown
    for ``idle_timeout_s`` s (``ended`` says so, and whether a truncated last row was left);
    without, the rows present are scored once. A file truncated, rewritten or replaced while it is
    read (``LogTail``) is read again from its first row: the rows of its incomplete window are
    dropped (windows never mix two files) and ``on_restart`` is called with the restart. Latency
    is per window, from its rows to every detector's verdict (window cut, channels, scores), on
    one thread.
    """
    import torch

    torch.set_num_threads(1)
    tail = LogTail(path)
    res = MonitorResult(runtimes={d.name: d.runtime for d in detectors},
                        thresholds={d.name: d.threshold for d in detectors},
                        meanings={d.name: score_meaning(d) for d in detectors})
    pending = np.zeros((0, N_COLUMNS))
    idle = 0.0
    clock = time.perf_counter
    try:
        while True:
            t0 = clock()
            seen = len(tail.restarts)
            new = tail.poll()
            res.read_s += clock() - t0
            for r in tail.restarts[seen:]:
                r = Restart(r.after_row, r.reason, r.dropped_partial_bytes, res.windows, len(pending))
                res.restarts.append(r)
                pending, res.times, res.row_tail = np.zeros((0, N_COLUMNS)), [], None
                if on_restart is not None:
                    on_restart(r)
            if len(new):
                idle = 0.0
                res.rows += len(new)
                res.times.append(new[:, TIME_COLUMN].copy())
                pending = np.vstack([pending, new]) if len(pending) else new
                while len(pending) >= WINDOW_ROWS:
                    block, pending = pending[:WINDOW_ROWS], pending[WINDOW_ROWS:]
                    _score_window(block, detectors, res, on_alarm)
            if not follow:
                if tail.truncated:
                    res.ended = f"end of log; its last row (row {tail.rows + 1}) is truncated and was not scored"
                break
            if not len(new):
                if idle >= idle_timeout_s:
                    res.ended = (f"the log did not grow for {idle_timeout_s:g} s"
                                 + (f"; its last row (row {tail.rows + 1}) is still truncated" if tail.truncated else ""))
                    break
                sleep(poll_s)
                idle += poll_s
    finally:
        tail.close()
    if len(pending):
        res.ended += f"; {len(pending)} rows after the last complete window were not scored"
    return res


def _score_window(block: np.ndarray, detectors: list[Loaded], res: MonitorResult,
                  on_alarm: Callable[[Alarm], None] | None) -> None:
    t = time.perf_counter()
    tel = rows_to_telemetry(block)
    ws = make_windows(tel, "monitor", starts=np.array([0]))
    rows = None
    if any(d.full_rate for d in detectors):  # every row, the rows before the block as its history
        ch = row_channels(tel)
        rows = ch if res.row_tail is None else np.concatenate([res.row_tail, ch])
        res.row_tail = rows[-LEAD:]
    row_scores: dict[str, np.ndarray] = {}
    verdicts = []
    for d in detectors:
        if d.full_rate:
            if res.windows == 0 and len(block) > 1:
                d.detector.check_rate(row_rate(block[:, TIME_COLUMN]), "the log")
            s = stream_scores(d.detector, rows)[len(rows) - len(block):]
            row_scores[d.name] = s
            verdicts.append((d, float(s.max())))
        else:
            verdicts.append((d, float(d.scorer(ws)[0])))
    res.latency_s.append(time.perf_counter() - t)
    if res.windows == 0:
        res.runtime_check = check_runtime(detectors, ws)  # the fast runtime scores as the detector does
    res.windows += 1
    t_start, t_end = float(block[0, TIME_COLUMN]), float(block[-1, TIME_COLUMN])
    res.window_t.append((t_start, t_end))
    for d, score in verdicts:
        res.scores.setdefault(d.name, []).append(score)
        if score > d.threshold:
            if d.full_rate:  # the decision is at the first row above the threshold
                k = int(np.argmax(row_scores[d.name] > d.threshold))
                at, joint = float(block[k, TIME_COLUMN]), row_joint(d.detector, rows, len(rows) - len(block) + k)
            else:
                at, joint = t_end, alarm_joint(d.detector, ws)
            alarm = Alarm(res.windows - 1, t_start, at, d.name, score, d.threshold, joint)
            res.alarms.append(alarm)
            if on_alarm is not None:
                on_alarm(alarm)


def row_joint(det: RowDetector, rows: np.ndarray, k: int) -> str:
    """The positioning joint (or its motor's joint) whose term made full-rate detector ``det``'s score at row ``k``."""
    if k < LEAD or not isinstance(det, (Jerk, RowLaw)):
        return "-"
    part = rows[k - LEAD: k + 1]
    per = det.joint_scores(part) if isinstance(det, Jerk) else det.motor_scores(part)
    return JOINTS[int(np.argmax(per[-1]))]


def check_runtime(detectors: list[Loaded], windows: WindowSet) -> dict[str, float]:
    """Largest |scorer - detector.score| per LSTM detector on ``windows``; ValueError beyond ``RUNTIME_ATOL``."""
    out = {}
    for d in detectors:
        if d.runtime == "numpy":  # scored by the detector itself
            continue
        diff = float(np.max(np.abs(d.scorer(windows) - d.detector.score(windows))))
        if diff > RUNTIME_ATOL:
            raise ValueError(f"{d.name}: the {d.runtime} scores differ from the detector's own by {diff:.3g}")
        out[d.name] = diff
    return out


def runtime_latency(n_calls: int = 2000, warmup: int = 200, hidden: int = 64, layers: int = 2,
                    seed: int = 0) -> dict[str, Any]:
    """One-thread batch-1 latency (ms p50/p99) of the paper's network on eager PyTorch,
    TorchScript and ONNX Runtime (when installed), interleaved call by call, with each
    runtime's largest output difference from eager's; and the fastest matching runtime."""
    import torch

    from detectors.lstm import TwoHeadLSTM
    from detectors.windows import N_CHANNELS
    from experiments.benchmarks.latency import ATOL, _percentiles

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    net = TwoHeadLSTM(N_CHANNELS, hidden, layers).eval()
    rng = np.random.default_rng(seed)
    inputs = [rng.standard_normal((1, WINDOW, N_CHANNELS)).astype(np.float32) for _ in range(8)]
    example = torch.from_numpy(inputs[0])
    import warnings

    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scripted = torch.jit.freeze(torch.jit.trace(net, example).eval())

    def eager(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            lg, d = net(torch.from_numpy(x))
        return np.r_[lg.numpy(), d.numpy()[0]]

    def torchscript(x: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            lg, d = scripted(torch.from_numpy(x))
        return np.r_[lg.numpy(), d.numpy()[0]]

    variants: dict[str, Callable[[np.ndarray], np.ndarray]] = {"eager": eager, "torchscript": torchscript}
    if "onnxruntime" in available_runtimes():
        session = onnx_session(net, example)

        def onnxruntime(x: np.ndarray) -> np.ndarray:
            lg, d = session.run(None, {"x": x})
            return np.r_[lg, d[0]]

        variants["onnxruntime"] = onnxruntime
    names = list(variants)
    diff = {n: max(float(np.max(np.abs(variants[n](x) - eager(x)))) for x in inputs) for n in names}
    times: dict[str, list[float]] = {n: [] for n in names}
    clock = time.perf_counter
    for k in range(warmup + n_calls):
        x = inputs[k % len(inputs)]
        rot = k % len(names)
        for n in names[rot:] + names[:rot]:
            t = clock()
            variants[n](x)
            dt = clock() - t
            if k >= warmup:
                times[n].append(dt)
    stats = {n: {**_percentiles(times[n]), "max_abs_diff_vs_eager": diff[n], "allclose": diff[n] <= ATOL}
             for n in names}
    ok = [n for n in names if stats[n]["allclose"]]
    return {"runtimes": stats, "fastest_p99": min(ok, key=lambda n: stats[n]["p99_ms"]),
            "fastest_p50": min(ok, key=lambda n: stats[n]["p50_ms"]), "n_calls": n_calls, "warmup": warmup,
            "hidden": hidden, "layers": layers, "batch": 1, "window": [WINDOW, N_CHANNELS], "threads": 1,
            "torch": torch.__version__}

