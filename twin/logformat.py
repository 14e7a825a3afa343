"""The robot's 252-column telemetry log (facts section 5): layout, units, writer and reader.

This module is the one home of the column layout (``LAYOUT``) and of the unit conversions at
the log boundary. Inside the code everything is SI (twin.telemetry.Telemetry); in the log:

- 16-wide arrays (gold slots 0-7, green 8-15; gold slot 3 unused) hold angles in DEGREES:
  jpos, jpos_d, mpos, mpos_d, mvel (deg/s), jvel (deg/s). The insertion joint (gold slot 2)
  of jpos, jpos_d and jvel is the SI metre value times 180/pi ("metres x 57.2958"); the
  insertion *motor* (mpos, mpos_d, mvel slot 2) is an ordinary motor angle in degrees. Both
  cases are the same multiplication by 180/pi, done once in ``si_to_log`` / ``log_to_si``.
- tau: capstan Nm (no conversion). dac_val: DAC counts. encVals: motor encoder counts
  (mpos * 4000 / 2 pi, integers). encoffsets: zero.
- pos, pos_d: tip position per arm in micrometres; ori, ori_d: tip rotation per arm, 3x3
  row-major.
- External encoders (columns 1-3): absolute J1 rad, J2 rad, J3 m. They were zeroed at the
  homing hard stop (J1 0 deg, J2 130 deg, J3 0.572467 m) *to those joint values*: a public
  loader of the deposit compares column 3 x 57.3 with the insertion column (20-24), which only
  holds for absolute metres. ``raven2-twin inspect`` reports the encoder-minus-reported offset,
  so a real file that disagrees shows it at once.
- Time columns 0, 4, 12 in s. The reader takes ``Telemetry.time`` from column 12 (the
  ravenstate stamp, the sample's own publish time) exactly as stored (no rebasing); column 0 is
  written as seconds since the first ravenstate stamp, column 4 (CRTK) equals column 12.

Number format: floats are written as the shortest decimal string that round-trips the float64
(Arrow's CSV writer, up to 17 significant digits), integers as integers. Reading back returns
the identical float64 of every logged value (in log units); the SI values differ from the
originals only by the unit conversion's rounding (a few ulp, relative ~1e-15).

Reading: one fast pass counts the lines (every line is a row; a blank line is an error), then
pyarrow's streaming CSV reader parses blocks of about 1 MB, converting only the columns the
requested fields need, into output arrays allocated once: memory is the output plus ~100 MB.
Only those columns are validated (a bad value in an unread column passes).
"""

from __future__ import annotations

import contextlib
import math
import re
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from twin.atomic import atomic_path
from twin.kinematics import tip_pose
from twin.telemetry import Telemetry
from twin.transmission import LOG_SLOT, MOTOR_ENCODER_CPR, N_JOINTS, motors_to_joints

#: Columns per row.
N_COLUMNS = 252
#: Table name -> (first column, width), 0-based. Tiles 0..251 exactly (tests/test_logformat.py).
LAYOUT: dict[str, tuple[int, int]] = {
    "ext_time": (0, 1),
    "enc": (1, 3),
    "crtk_time": (4, 1),
    "crtk_js": (5, 7),
    "ravenstate_time": (12, 1),
    "jpos": (13, 16),
    "runlevel": (29, 1),
    "sublevel": (30, 1),
    "last_seq": (31, 1),
    "type": (32, 2),
    "pos": (34, 6),
    "ori": (40, 18),
    "ori_d": (58, 18),
    "pos_d": (76, 6),
    "encVals": (82, 16),
    "dac_val": (98, 16),
    "tau": (114, 16),
    "mpos": (130, 16),
    "mvel": (146, 16),
    "jvel": (162, 16),
    "mpos_d": (178, 16),
    "jpos_d": (194, 16),
    "grasp_d": (210, 2),
    "encoffsets": (212, 16),
    "jac_vel": (228, 12),
    "jac_f": (240, 12),
}
#: Tables written as integers.
INTEGER_TABLES = frozenset({"runlevel", "sublevel", "last_seq", "type", "encVals", "dac_val", "encoffsets"})
#: Column names the reader gives the CSV (no header in the file): c0 .. c251.
COLUMN_NAMES: tuple[str, ...] = tuple(f"c{i}" for i in range(N_COLUMNS))

#: Degrees per radian: every 16-array position/velocity (insertion: metres x 57.2958).
DEG_PER_RAD = 180.0 / math.pi
#: Micrometres per metre (pos, pos_d).
UM_PER_M = 1e6
#: Values the writer puts in the status columns: runlevel 3 (pedal down / running), sublevel 0,
#: and the arm type ids (gold 0, green 1) in type[2]. last_seq is the row's 1-based counter.
RUNLEVEL = 3
SUBLEVEL = 0
ARM_TYPE = (0, 1)
#: Column of the time the reader uses (the ravenstate stamp).
TIME_COLUMN = LAYOUT["ravenstate_time"][0]
#: Default largest allowed interval between consecutive rows, s.
MAX_GAP_S = 0.1
#: Plausible range of the logged insertion jpos (metres x 57.2958; software limits 0.23-0.56 m are 13.2-32.1).
INSERTION_LOG_RANGE = (10.0, 40.0)
#: Plausible range of the logged elbow jpos in degrees (software limits 45-135 deg).
ELBOW_LOG_RANGE = (30.0, 150.0)
#: Bump when the reader's output for the same file changes (keys the cache in twin.dataset).
READER_VERSION = 1
#: Rows per batch when writing.
WRITE_CHUNK_ROWS = 20_000
#: Target rows per parsed block when reading.
READ_CHUNK_ROWS = 1_024
#: Largest parsed block, bytes: pyarrow's streaming reader keeps many blocks in flight, so its
#: memory grows with the block size (measured on 2 cores, 215 MB file: peak RSS ~+100 MB besides
#: the output at 1 MB blocks, ~+175 MB at 2 MB, ~+300 MB at 8 MB; 512 KB is 10 % slower).
MAX_BLOCK_BYTES = 1 << 20

_SLOTS = np.asarray(LOG_SLOT)
#: Telemetry fields that live in a 16-wide gold array, and that table.
_ARRAY_FIELD = {
    "jpos": "jpos",
    "jpos_d": "jpos_d",
    "mpos": "mpos",
    "mpos_d": "mpos_d",
    "mvel": "mvel",
    "jvel": "jvel",
    "tau": "tau",
    "dac": "dac_val",
}
#: Telemetry fields in degrees in the log (everything else: tau Nm, dac counts).
_DEGREE_FIELDS = frozenset({"jpos", "jpos_d", "mpos", "mpos_d", "mvel", "jvel"})
#: Every Telemetry field, in declaration order.
FIELDS: tuple[str, ...] = tuple(f.name for f in fields(Telemetry))


def _field_columns(name: str) -> tuple[int, ...]:
    if name == "time":
        return (TIME_COLUMN,)
    if name == "enc":
        first = LAYOUT["enc"][0]
        return (first, first + 1, first + 2)
    if name == "tip":
        first = LAYOUT["pos"][0]
        return (first, first + 1, first + 2)
    return tuple(int(LAYOUT[_ARRAY_FIELD[name]][0] + s) for s in _SLOTS)


#: Telemetry field -> the log columns it is read from, in the field's column order.
FIELD_COLUMNS: dict[str, tuple[int, ...]] = {name: _field_columns(name) for name in FIELDS}


def column_label(col: int) -> str:
    """Human name of a 0-based column, e.g. ``jpos[2]``."""
    for name, (first, width) in LAYOUT.items():
        if first <= col < first + width:
            return name if width == 1 else f"{name}[{col - first}]"
    return f"beyond the {N_COLUMNS} columns"


def si_to_log(x: np.ndarray) -> np.ndarray:
    """SI joint or motor values (rad, rad/s; insertion joint m, m/s) -> the log's degree scale."""
    return np.asarray(x, float) * DEG_PER_RAD


def log_to_si(x: np.ndarray) -> np.ndarray:
    """The log's degree-scaled values -> SI (rad, rad/s; insertion joint m, m/s)."""
    return np.asarray(x, float) / DEG_PER_RAD


class LogFormatError(ValueError):
    """A log that does not follow the 252-column format; names the file, 1-based row, 0-based column."""

    def __init__(self, path: Path | str, row: int | None, column: int | None, message: str) -> None:
        self.path = Path(path)
        self.row = row
        self.column = column
        where = []
        if row is not None:
            where.append(f"row {row}")
        if column is not None:
            where.append(f"column {column} ({column_label(column)})")
        super().__init__(f"{self.path}: {', '.join(where)}: {message}" if where else f"{self.path}: {message}")


@dataclass(frozen=True)
class LogReport:
    """What a read did: rows kept, rows dropped (and why), bytes, fields read."""

    path: Path
    rows: int
    dropped_rows: int
    bytes: int
    fields: tuple[str, ...]
    dropped_reason: str = ""


# ----------------------------------------------------------------------------------- writer


def _int_columns() -> np.ndarray:
    mask = np.zeros(N_COLUMNS, bool)
    for name in INTEGER_TABLES:
        first, width = LAYOUT[name]
        mask[first : first + width] = True
    return mask


_IS_INT = _int_columns()
_SCHEMA = pa.schema([(n, pa.int64() if _IS_INT[i] else pa.float64()) for i, n in enumerate(COLUMN_NAMES)])


def _batch(tel: Telemetry, lo: int, hi: int, t0: float, seq0: int = 0) -> pa.RecordBatch:
    """Rows lo..hi of ``tel`` as one record batch of the 252 columns (``seq0`` rows precede them
    in the file)."""
    m = hi - lo
    f = np.zeros((N_COLUMNS, m))
    k = np.zeros((N_COLUMNS, m), np.int64)
    t = np.asarray(tel.time[lo:hi], float)
    f[LAYOUT["ext_time"][0]] = t - t0
    f[LAYOUT["crtk_time"][0]] = t
    f[TIME_COLUMN] = t
    first = LAYOUT["enc"][0]
    f[first : first + 3] = tel.enc[lo:hi].T
    first = LAYOUT["crtk_js"][0]
    f[first : first + N_JOINTS] = np.asarray(tel.jpos[lo:hi], float).T
    for name, table in _ARRAY_FIELD.items():
        if name == "dac":
            continue
        values = getattr(tel, name)[lo:hi]
        f[LAYOUT[table][0] + _SLOTS] = (si_to_log(values) if name in _DEGREE_FIELDS else np.asarray(values, float)).T
    # the software's pose: FK of the encoder-derived joints (before an observation-path edit of jpos)
    pose = tip_pose(motors_to_joints(tel.mpos[lo:hi]))
    f[LAYOUT["pos"][0] : LAYOUT["pos"][0] + 3] = (np.asarray(tel.tip[lo:hi], float) * UM_PER_M).T
    f[LAYOUT["ori"][0] : LAYOUT["ori"][0] + 9] = pose[:, :3, :3].reshape(m, 9).T
    pose_d = tip_pose(tel.jpos_d[lo:hi])
    f[LAYOUT["pos_d"][0] : LAYOUT["pos_d"][0] + 3] = (pose_d[:, :3, 3] * UM_PER_M).T
    f[LAYOUT["ori_d"][0] : LAYOUT["ori_d"][0] + 9] = pose_d[:, :3, :3].reshape(m, 9).T
    # grasp_d (gold): desired jaw opening jaw_1 + jaw_2, degrees (a twin decision; the reader ignores it)
    f[LAYOUT["grasp_d"][0]] = si_to_log(tel.jpos_d[lo:hi, 5] + tel.jpos_d[lo:hi, 6])
    k[LAYOUT["runlevel"][0]] = RUNLEVEL
    k[LAYOUT["sublevel"][0]] = SUBLEVEL
    k[LAYOUT["last_seq"][0]] = np.arange(seq0 + lo + 1, seq0 + hi + 1)
    k[LAYOUT["type"][0]], k[LAYOUT["type"][0] + 1] = ARM_TYPE
    k[LAYOUT["encVals"][0] + _SLOTS] = np.rint(np.asarray(tel.mpos[lo:hi], float) * (MOTOR_ENCODER_CPR / (2 * math.pi))).T
    k[LAYOUT["dac_val"][0] + _SLOTS] = np.rint(np.asarray(tel.dac[lo:hi], float)).T
    arrays = [pa.array(k[i]) if _IS_INT[i] else pa.array(f[i]) for i in range(N_COLUMNS)]
    return pa.RecordBatch.from_arrays(arrays, schema=_SCHEMA)


class LogWriter:
    """Append telemetry to one 252-column log; the file appears, complete, when the writer
    closes without an error (twin.atomic), so an interrupted job never leaves half a log.

    Column 0 counts from the first appended sample; last_seq runs on across appends. Use as a
    context manager: ``with LogWriter(path) as log: log.append(tel)``.
    """

    def __init__(self, path: Path | str, chunk_rows: int = WRITE_CHUNK_ROWS) -> None:
        self.path = Path(path)
        self.chunk_rows = chunk_rows
        self.rows = 0
        self._t0: float | None = None
        self._last_t = -math.inf
        self._stack: contextlib.ExitStack | None = None
        self._writer: pacsv.CSVWriter | None = None

    def __enter__(self) -> LogWriter:
        stack = contextlib.ExitStack()
        tmp = stack.enter_context(atomic_path(self.path))
        sink = stack.enter_context(pa.OSFile(str(tmp), "wb"))
        self._writer = stack.enter_context(pacsv.CSVWriter(sink, _SCHEMA, write_options=pacsv.WriteOptions(include_header=False)))
        self._stack = stack
        return self

    def append(self, tel: Telemetry) -> None:
        """Append samples; their time must continue the file's."""
        if self._writer is None:
            raise RuntimeError(f"{self.path}: LogWriter.append outside its with-block")
        if len(tel) == 0:
            return
        bad = [f for f in FIELDS if not np.all(np.isfinite(np.asarray(getattr(tel, f), float)))]
        if bad:
            raise ValueError(f"{self.path}: telemetry has non-finite values in {', '.join(bad)}")
        if tel.time[0] <= self._last_t:
            raise ValueError(f"{self.path}: appended time {tel.time[0]:.6f} s does not follow {self._last_t:.6f} s")
        if self._t0 is None:
            self._t0 = float(tel.time[0])
        for lo in range(0, len(tel), self.chunk_rows):
            self._writer.write_batch(_batch(tel, lo, min(len(tel), lo + self.chunk_rows), self._t0, self.rows))
        self.rows += len(tel)
        self._last_t = float(tel.time[-1])

    def __exit__(self, *exc: object) -> None:
        assert self._stack is not None
        if exc[0] is None and self.rows == 0:
            self._stack.__exit__(ValueError, ValueError("empty"), None)
            raise ValueError(f"{self.path}: refusing to write a log with no samples")
        self._stack.__exit__(*exc)


def write_log(path: Path | str, tel: Telemetry, chunk_rows: int = WRITE_CHUNK_ROWS) -> Path:
    """Write ``tel`` as a 252-column log (no header, one row per sample), atomically.

    The file appears complete or not at all (twin.atomic: a temporary file beside it replaces
    ``path`` when done). pos is ``tel.tip``; ori the tip rotation from FK of the
    encoder-derived joints (motors_to_joints(mpos)); pos_d, ori_d from FK of jpos_d. Arm 2
    (green), gold slot 3 and unmodelled fields (jac_vel, jac_f, encoffsets) are zero. Returns
    the path.
    """
    path = Path(path)
    if len(tel) == 0:
        raise ValueError(f"{path}: refusing to write a log with no samples")
    with LogWriter(path, chunk_rows) as log:
        log.append(tel)
    return path


# ----------------------------------------------------------------------------------- reader


def _tail(path: Path, size: int) -> tuple[bool, int, str]:
    """(ends with a newline, fields in the last line, the last line's text)."""
    window = min(size, 1 << 20)
    with open(path, "rb") as fh:
        fh.seek(size - window)
        data = fh.read(window)
    if data.endswith(b"\n"):
        return True, -1, ""
    cut = data.rfind(b"\n")
    line = data[cut + 1 :].rstrip(b"\r")
    return False, line.count(b",") + 1, line.decode("utf-8", "replace")


def _count_newlines(path: Path) -> int:
    n = 0
    with open(path, "rb") as fh:
        while block := fh.read(1 << 23):
            n += block.count(b"\n")
    return n


def _bytes_per_row(path: Path, size: int) -> int:
    with open(path, "rb") as fh:
        head = fh.read(min(size, 1 << 20))
    cut = head.find(b"\n")
    return len(head) if cut < 0 else cut + 1


class _RowCheck:
    """pyarrow invalid-row handler: records the first bad row; skips a tolerated truncated tail."""

    def __init__(self, tail_text: str | None) -> None:
        self.tail_text = tail_text
        self.bad: tuple[int | None, int, str] | None = None
        self.dropped = 0

    def __call__(self, row: pacsv.InvalidRow) -> str:
        if self.tail_text is not None and row.text.rstrip("\r") == self.tail_text and self.dropped == 0:
            self.dropped = 1
            return "skip"
        if self.bad is None:
            self.bad = (row.number, row.actual_columns, row.text)
        return "error"


def _first_unparsable(path: Path, col: int, block_size: int) -> tuple[int, str] | None:
    """The 1-based row and text of the first value in column ``col`` that is not a number."""
    name = COLUMN_NAMES[col]
    reader = pacsv.open_csv(
        path,
        read_options=pacsv.ReadOptions(column_names=list(COLUMN_NAMES), block_size=block_size, use_threads=False),
        parse_options=pacsv.ParseOptions(invalid_row_handler=lambda row: "skip", ignore_empty_lines=False),
        convert_options=pacsv.ConvertOptions(
            include_columns=[name], column_types={name: pa.string()}, null_values=[""], strings_can_be_null=True
        ),
    )
    offset = 0
    for batch in reader:
        arr = batch.column(0)
        try:
            pc.cast(arr, pa.float64())
        except pa.ArrowInvalid:
            lo, hi = 0, len(arr)  # the first failing element lies in [lo, hi)
            while hi - lo > 1:
                mid = (lo + hi) // 2
                try:
                    pc.cast(arr.slice(lo, mid - lo), pa.float64())
                    lo = mid
                except pa.ArrowInvalid:
                    hi = mid
            return offset + lo + 1, str(arr[lo].as_py())
        offset += len(arr)
    return None


def _describe_insertion(v: float) -> str:
    if 0.1 <= abs(v) <= 1.0:
        return f"insertion jpos {v:.6g} looks like metres"
    if 100.0 <= abs(v) <= 1000.0:
        return f"insertion jpos {v:.6g} looks like millimetres"
    return f"insertion jpos {v:.6g} is implausible"


def _check_finite(path: Path, batch: pa.RecordBatch, x: np.ndarray, used: list[int], offset: int) -> None:
    finite = np.isfinite(x)
    if finite.all():
        return
    j, i = (int(v) for v in np.argwhere(~finite)[0])
    if not batch.column(i).is_null()[j].as_py():
        what = repr(float(x[j, i]))
    elif all(batch.column(k).is_null()[j].as_py() for k in range(len(used))):
        what = "an empty line"
    else:
        what = "an empty field"
    raise LogFormatError(path, offset + j + 1, used[i], f"{what}: expected a finite number")


def _check_time(path: Path, t: np.ndarray, last_t: float, offset: int, max_gap_s: float | None) -> None:
    dt = np.diff(t, prepend=last_t)
    if (dt <= 0).any():
        j = int(np.argmax(dt <= 0))
        prev = last_t if j == 0 else float(t[j - 1])
        msg = f"time {float(t[j])!r} s after {prev!r} s in the previous row: expected increasing stamps"
        raise LogFormatError(path, offset + j + 1, TIME_COLUMN, msg)
    if max_gap_s is not None:
        gap = dt > max_gap_s
        gap[0] &= offset > 0
        if gap.any():
            j = int(np.argmax(gap))
            msg = f"gap of {dt[j]:.6g} s since the previous row: expected at most {max_gap_s} s (max_gap_s)"
            raise LogFormatError(path, offset + j + 1, TIME_COLUMN, msg)


def _check_units(path: Path, x: np.ndarray, pos: dict[int, int], offset: int) -> None:
    ins_col, elbow_col = FIELD_COLUMNS["jpos"][2], FIELD_COLUMNS["jpos"][1]
    v = x[:, pos[ins_col]]
    bad = (v < INSERTION_LOG_RANGE[0]) | (v > INSERTION_LOG_RANGE[1])
    if bad.any():
        j = int(np.argmax(bad))
        msg = f"{_describe_insertion(float(v[j]))}: expected metres x 57.2958 in {INSERTION_LOG_RANGE} (check_units)"
        raise LogFormatError(path, offset + j + 1, ins_col, msg)
    v = x[:, pos[elbow_col]]
    bad = (v < ELBOW_LOG_RANGE[0]) | (v > ELBOW_LOG_RANGE[1])
    if bad.any():
        j = int(np.argmax(bad))
        msg = f"elbow jpos {float(v[j]):.6g} is not in degrees: expected a value in {ELBOW_LOG_RANGE} deg (check_units)"
        raise LogFormatError(path, offset + j + 1, elbow_col, msg)


def _to_si(path: Path, name: str, block: np.ndarray, offset: int) -> np.ndarray:
    """A field's log columns (rows x width) in SI units."""
    if name == "enc":
        return np.asarray(block, float)
    if name == "tip":
        return block / UM_PER_M
    if name == "dac":
        frac = block != np.rint(block)
        if frac.any():
            j, k = (int(v) for v in np.argwhere(frac)[0])
            msg = f"DAC value {float(block[j, k])!r}: expected integer counts"
            raise LogFormatError(path, offset + j + 1, FIELD_COLUMNS["dac"][k], msg)
        return block
    if name in _DEGREE_FIELDS:
        return log_to_si(block)
    return block


class _Reader:
    """One streaming pass over a log: parse, validate and convert the needed columns."""

    def __init__(self, path: Path, want: tuple[str, ...], block_size: int, tail_text: str | None) -> None:
        self.path = path
        self.want = want
        self.block_size = block_size
        self.used = sorted({c for name in want for c in FIELD_COLUMNS[name]})
        self.pos = {c: i for i, c in enumerate(self.used)}
        self.index = {name: np.array([self.pos[c] for c in FIELD_COLUMNS[name]]) for name in want}
        self.check = _RowCheck(tail_text)
        self.rows = 0

    def error_from(self, exc: pa.ArrowInvalid) -> LogFormatError:
        """The LogFormatError behind a pyarrow parse or conversion error."""
        if self.check.bad is not None:
            number, actual, text = self.check.bad
            row = number if number is not None else self.rows + 1
            msg = f"expected {N_COLUMNS} columns, got {actual}: {text[:60]!r}..."
            return LogFormatError(self.path, row, min(actual, N_COLUMNS), msg)
        m = re.search(r"column #(\d+)", str(exc))
        if m:
            col = int(m.group(1))
            found = _first_unparsable(self.path, col, self.block_size)
            if found is not None:
                return LogFormatError(self.path, found[0], col, f"non-numeric value {found[1]!r}: expected a number")
            return LogFormatError(self.path, None, col, f"could not parse as numbers: {exc}")
        return LogFormatError(self.path, self.rows + 1, None, f"could not parse at or after this row: {exc}")

    def run(self, n_rows: int, max_gap_s: float | None, check_units: bool) -> dict[str, np.ndarray]:
        """The wanted fields in SI units, (n_rows, width) each, filled in place (n_rows: the line count)."""
        names = [COLUMN_NAMES[c] for c in self.used]
        out = {name: np.empty((n_rows, len(FIELD_COLUMNS[name])), np.int64 if name == "dac" else float) for name in self.want}
        last_t = -math.inf
        try:
            reader = pacsv.open_csv(
                self.path,
                read_options=pacsv.ReadOptions(column_names=list(COLUMN_NAMES), block_size=self.block_size, use_threads=False),
                parse_options=pacsv.ParseOptions(invalid_row_handler=self.check, ignore_empty_lines=False),
                convert_options=pacsv.ConvertOptions(
                    include_columns=names, column_types={n: pa.float64() for n in names}, null_values=[""]
                ),
            )
            for batch in reader:
                m = batch.num_rows
                if m == 0:
                    continue
                if self.rows + m > n_rows:
                    msg = f"more rows than the {n_rows} lines counted: did the file change?"
                    raise LogFormatError(self.path, n_rows + 1, None, msg)
                x = np.empty((m, len(self.used)))
                for i in range(len(self.used)):
                    x[:, i] = batch.column(i).to_numpy(zero_copy_only=False)
                _check_finite(self.path, batch, x, self.used, self.rows)
                t = x[:, self.pos[TIME_COLUMN]]
                _check_time(self.path, t, last_t, self.rows, max_gap_s)
                last_t = float(t[-1])
                if check_units and "jpos" in self.want:
                    _check_units(self.path, x, self.pos, self.rows)
                for name in self.want:
                    out[name][self.rows : self.rows + m] = _to_si(self.path, name, x[:, self.index[name]], self.rows)
                self.rows += m
        except pa.ArrowInvalid as exc:
            raise self.error_from(exc) from exc
        if self.check.bad is not None:  # an invalid row reported without an exception
            raise self.error_from(pa.ArrowInvalid("invalid row"))
        return out


def read_log_with_report(
    path: Path | str,
    columns: Iterable[str] | None = None,
    chunk_rows: int = READ_CHUNK_ROWS,
    tolerate_truncated_last_row: bool = False,
    max_gap_s: float | None = MAX_GAP_S,
    check_units: bool = True,
) -> tuple[Telemetry, LogReport]:
    """Read a 252-column log into SI ``Telemetry`` (see ``read_log``) and a ``LogReport``."""
    path = Path(path)
    want = FIELDS if columns is None else tuple(dict.fromkeys(columns))
    unknown = [c for c in want if c not in FIELDS]
    if unknown:
        raise ValueError(f"unknown telemetry fields {unknown}: expected some of {', '.join(FIELDS)}")
    if "time" not in want:
        want = ("time", *want)
    size = path.stat().st_size
    if size == 0:
        raise LogFormatError(path, 1, 0, f"empty file: expected rows of {N_COLUMNS} comma-separated numbers")
    ends_nl, tail_fields, tail_text = _tail(path, size)
    truncated = not ends_nl and tail_fields < N_COLUMNS
    lines = _count_newlines(path)
    if truncated and not tolerate_truncated_last_row:
        msg = (
            f"truncated last row: expected {N_COLUMNS} columns, got {tail_fields} and no newline at the end of the file; "
            "read with tolerate_truncated_last_row=True to drop it"
        )
        raise LogFormatError(path, lines + 1, tail_fields, msg)
    n_rows = lines + (0 if ends_nl or truncated else 1)
    row_bytes = _bytes_per_row(path, size)
    block_size = int(max(min(chunk_rows * row_bytes, MAX_BLOCK_BYTES), 4 * row_bytes, 1 << 16))
    reader = _Reader(path, want, block_size, tail_text if truncated else None)
    out = reader.run(n_rows, max_gap_s, check_units)
    rows = reader.rows
    if rows == 0:
        raise LogFormatError(path, 1, 0, f"no complete rows: expected rows of {N_COLUMNS} comma-separated numbers")
    if truncated and reader.check.dropped == 0:
        raise LogFormatError(path, rows + 1, tail_fields, "truncated last row was not where expected")
    if rows != n_rows:
        raise LogFormatError(path, rows + 1, None, f"read {rows} rows but counted {n_rows} lines: did the file change?")
    for name in FIELDS:
        if name not in out:  # not requested: a read-only NaN view that costs no memory
            out[name] = np.broadcast_to(np.nan, (rows, len(FIELD_COLUMNS[name])))
    out["time"] = out["time"][:, 0]
    dropped = reader.check.dropped
    report = LogReport(
        path=path,
        rows=rows,
        dropped_rows=dropped,
        bytes=size,
        fields=tuple(f for f in FIELDS if f in want),
        dropped_reason=f"truncated last row ({tail_fields} of {N_COLUMNS} columns, no newline)" if dropped else "",
    )
    return Telemetry(**out), report


def read_log(path: Path | str, **options: Any) -> Telemetry:
    """Read a 252-column log as SI ``Telemetry`` (joints (n, 7) in twin order via LOG_SLOT).

    ``columns``: the Telemetry fields to read (default all); the others come back NaN-filled
    (float), time is always read. Streams blocks of about ``chunk_rows`` rows, converting only
    the needed columns, so memory stays near the output size. time is column 12 (s, as stored);
    enc absolute (rad, rad, m); tip m; dac int64 counts. Raises ``LogFormatError`` naming the
    file, 1-based row and 0-based column on a wrong column count, a non-numeric or non-finite
    value in a used column, time not increasing, a gap above ``max_gap_s`` (None: no limit),
    implausible units (``check_units``: insertion jpos not metres x 57.2958, elbow jpos not
    degrees), an empty file, or a truncated last row (fewer columns, no trailing newline)
    unless ``tolerate_truncated_last_row``: then it is dropped with a warning, and
    ``read_log_with_report`` says so in ``LogReport.dropped_rows``.
    """
    tel, report = read_log_with_report(path, **options)
    warn_dropped(report)
    return tel


def warn_dropped(report: LogReport) -> None:
    """Warn (never silently) when a read dropped rows."""
    if report.dropped_rows:
        warnings.warn(f"{report.path}: dropped {report.dropped_rows} row(s): {report.dropped_reason}", stacklevel=3)
