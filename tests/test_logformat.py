"""The 252-column log: layout, round trips, validation errors, the read cache, discovery, CLI."""

from __future__ import annotations

import argparse
import itertools
import json
import math
import re
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from experiments.benchmarks import io as bench_measure
from experiments.cli import bench_io
from experiments.cli import inspect as inspect_cmd
from twin import dataset
from twin.commands import sweep
from twin.kinematics import LOWER, UPPER
from twin.logformat import (
    DEG_PER_RAD,
    FIELD_COLUMNS,
    FIELDS,
    LAYOUT,
    N_COLUMNS,
    LogFormatError,
    read_log,
    read_log_with_report,
    write_log,
)
from twin.telemetry import Telemetry, resample_hold
from twin.transmission import LOG_SLOT, MOTOR_ENCODER_CPR
from twin.trial import run_trial

#: Relative rounding of the SI <-> log unit conversion (a few ulp).
RTOL = 2e-15
#: Absolute rounding of the external encoders (joint - stop + stop), rad or m.
ENC_ATOL = 1e-15


@pytest.fixture(scope="module")
def session() -> Telemetry:
    """A short twin session at the log rate."""
    return resample_hold(run_trial(sweep(2.0, seed=0), None, engine="batched").clean, 660.0)


@pytest.fixture(scope="module")
def session_log(session: Telemetry, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_log(tmp_path_factory.mktemp("log") / "session.csv", session)


@pytest.fixture()
def small_log(session: Telemetry, tmp_path: Path) -> Path:
    """The first 40 rows of the session, to corrupt."""
    return write_log(tmp_path / "small.csv", session.take(slice(0, 40)))


def assert_same(a: Telemetry, b: Telemetry) -> None:
    """b equals a to the format's rounding: time and dac exact, the rest to a few ulp."""
    assert len(a) == len(b)
    np.testing.assert_array_equal(b.time, a.time)
    np.testing.assert_array_equal(b.dac, a.dac)
    assert b.dac.dtype == np.int64
    for name in FIELDS:
        if name in ("time", "dac"):
            continue
        want, got = np.asarray(getattr(a, name), float), getattr(b, name)
        atol = ENC_ATOL if name == "enc" else 0.0
        np.testing.assert_allclose(got, want, rtol=RTOL, atol=atol, err_msg=name)


def rows_of(path: Path) -> list[list[str]]:
    return [line.split(",") for line in path.read_text().splitlines()]


def write_rows(path: Path, rows: list[list[str]], final_newline: bool = True) -> Path:
    path.write_text("\n".join(",".join(r) for r in rows) + ("\n" if final_newline else ""))
    return path


def raises_at(path: Path, row: int, column: int, match: str, **kw: object) -> LogFormatError:
    with pytest.raises(LogFormatError, match=match) as info:
        read_log(path, **kw)
    err = info.value
    assert (err.row, err.column) == (row, column)
    assert str(path) in str(err) and f"row {row}" in str(err) and f"column {column}" in str(err)
    return err


# ------------------------------------------------------------------------------ (a) layout


def test_layout_tiles_the_252_columns() -> None:
    covered = np.zeros(N_COLUMNS, int)
    for first, width in LAYOUT.values():
        covered[first : first + width] += 1
    assert np.all(covered == 1)
    ends = sorted((first, first + width) for first, width in LAYOUT.values())
    assert ends[0][0] == 0 and ends[-1][1] == N_COLUMNS
    assert all(a[1] == b[0] for a, b in itertools.pairwise(ends))


def test_field_columns_follow_log_slot() -> None:
    assert FIELD_COLUMNS["jpos"] == tuple(13 + s for s in LOG_SLOT)
    assert FIELD_COLUMNS["jpos_d"] == tuple(194 + s for s in LOG_SLOT)
    assert FIELD_COLUMNS["enc"] == (1, 2, 3) and FIELD_COLUMNS["tip"] == (34, 35, 36) and FIELD_COLUMNS["time"] == (12,)


# ------------------------------------------------------------------- (b) a twin session


def test_twin_session_round_trip(session: Telemetry, session_log: Path) -> None:
    back, report = read_log_with_report(session_log)
    assert_same(session, back)
    assert report.rows == len(session) and report.dropped_rows == 0
    assert back.rate_hz == pytest.approx(660.0, rel=1e-3)


def test_written_columns_have_the_log_units(session: Telemetry, session_log: Path) -> None:
    row = np.array(rows_of(session_log)[10], float)
    k = 10
    assert row[0] == session.time[k] - session.time[0] and row[4] == row[12] == session.time[k]
    np.testing.assert_array_equal(row[1:4], session.enc[k])
    np.testing.assert_array_equal(row[5:12], session.jpos[k])  # CRTK js in rad/m
    assert row[13 + 2] == pytest.approx(session.jpos[k, 2] * 57.2958, rel=1e-6)  # insertion: m x 57.2958
    assert 13.0 < row[15] < 32.2
    assert row[130 + 2] == pytest.approx(math.degrees(session.mpos[k, 2]), rel=1e-15)  # insertion motor: deg
    np.testing.assert_allclose(row[34:37], session.tip[k] * 1e6, rtol=1e-15)
    assert (row[29], row[30], row[31]) == (3, 0, k + 1)
    counts = row[82 + np.array(LOG_SLOT)]
    np.testing.assert_array_equal(counts, np.rint(session.mpos[k] * MOTOR_ENCODER_CPR / (2 * np.pi)))
    np.testing.assert_array_equal(row[98 + np.array(LOG_SLOT)], session.dac[k])
    rot = row[40:49].reshape(3, 3)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.all(row[[13 + 3, 130 + 3]] == 0) and np.all(row[13 + 8 : 13 + 16] == 0)  # unused slot, green arm
    assert np.all(row[212:252] == 0)


def test_write_is_atomic_and_replaces(session: Telemetry, tmp_path: Path) -> None:
    path = tmp_path / "x.csv"
    write_log(path, session.take(slice(0, 5)))
    write_log(path, session.take(slice(0, 7)))
    assert [p.name for p in tmp_path.iterdir()] == ["x.csv"]
    assert len(read_log(path)) == 7
    bad = Telemetry(**{f: getattr(session.take(slice(0, 3)), f) for f in FIELDS} | {"tau": np.full((3, 7), np.nan)})
    with pytest.raises(ValueError, match="non-finite"):
        write_log(tmp_path / "y.csv", bad)
    assert [p.name for p in tmp_path.iterdir()] == ["x.csv"]


def test_columns_subset_and_rate_from_timestamps(session: Telemetry, tmp_path: Path) -> None:
    slow = resample_hold(session, 150.0)
    path = write_log(tmp_path / "slow.csv", slow)
    tel = read_log(path, columns=["jpos", "tau"])
    assert tel.rate_hz == pytest.approx(slow.rate_hz, rel=1e-12) and tel.rate_hz == pytest.approx(150.0, rel=1e-3)
    np.testing.assert_allclose(tel.jpos, slow.jpos, rtol=RTOL)
    np.testing.assert_array_equal(tel.tau, slow.tau)
    assert np.isnan(tel.mpos).all() and np.isnan(tel.enc).all()
    with pytest.raises(ValueError, match="unknown telemetry fields"):
        read_log(path, columns=["jpos", "nope"])


def test_resampled_pieces_join_into_the_whole_log(session: Telemetry) -> None:
    """A 1 kHz stream cut anywhere (here at 37 and 1234 ms, not multiples of the 660 Hz
    pattern) and resampled piece by piece with one origin gives the rows of the whole."""
    stream = run_trial(sweep(2.0, seed=0), None, engine="batched").clean
    whole = resample_hold(stream, 660.0, origin=0.0)
    cuts = [0, 37, 1234, len(stream)]
    pieces = [resample_hold(stream.take(slice(a, b)), 660.0, origin=0.0) for a, b in itertools.pairwise(cuts)]
    joined = np.concatenate([p.time for p in pieces])
    np.testing.assert_array_equal(joined, whole.time)
    np.testing.assert_array_equal(np.concatenate([p.jpos for p in pieces]), whole.jpos)
    assert np.all(np.diff(joined) > 0) and np.diff(joined).max() <= 0.002 + 1e-12


def test_small_chunks_give_the_same_result(session: Telemetry, session_log: Path) -> None:
    assert_same(session, read_log(session_log, chunk_rows=7))


# ------------------------------------------------------------------ (c) property test


@st.composite
def telemetries(draw: st.DrawFn) -> Telemetry:
    n = draw(st.integers(1, 12))
    unit = hnp.arrays(np.float64, (n, 7), elements=st.floats(0.0, 1.0))

    def within(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        return lo + draw(unit) * (hi - lo)

    dt = draw(hnp.arrays(np.float64, n, elements=st.floats(1e-4, 0.09)))
    t0 = draw(st.one_of(st.floats(0.0, 1e4), st.floats(1.6e9, 1.8e9)))
    wide = np.full(7, 1e3)
    tip = within(np.full(7, -0.3), np.full(7, 0.3))[:, :3]
    return Telemetry(
        time=t0 + np.cumsum(dt) - dt[0],
        jpos=within(LOWER, UPPER),
        jpos_d=within(LOWER, UPPER),
        mpos=within(-wide, wide),
        mpos_d=within(-wide, wide),
        mvel=within(-wide, wide),
        jvel=within(-np.ones(7), np.ones(7)),
        tau=within(-np.ones(7), np.ones(7)),
        dac=draw(hnp.arrays(np.int64, (n, 7), elements=st.integers(-20000, 20000))),
        enc=within(LOWER, UPPER)[:, :3],
        tip=tip,
    )


@settings(max_examples=40, deadline=None)
@given(telemetries())
def test_random_telemetry_round_trips(tel: Telemetry) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = write_log(Path(folder) / "r.csv", tel)
        assert_same(tel, read_log(path, max_gap_s=None if len(tel) < 2 else 0.1))


# --------------------------------------------------------------------- (d) bad input


def test_row_with_fewer_columns_in_the_middle(small_log: Path) -> None:
    rows = rows_of(small_log)
    rows[9] = rows[9][:200]
    raises_at(write_rows(small_log, rows), 10, 200, "expected 252 columns, got 200")


def test_row_with_more_columns_in_the_middle(small_log: Path) -> None:
    rows = rows_of(small_log)
    rows[20].append("1")
    raises_at(write_rows(small_log, rows), 21, 252, "expected 252 columns, got 253")


def test_wrong_column_count_everywhere(small_log: Path) -> None:
    raises_at(write_rows(small_log, [r[:251] for r in rows_of(small_log)]), 1, 251, "got 251")


def test_non_numeric_value_in_a_used_column(small_log: Path) -> None:
    rows = rows_of(small_log)
    rows[4][15] = "abc"
    raises_at(write_rows(small_log, rows), 5, 15, "non-numeric value 'abc'")


def test_non_numeric_value_in_an_unused_column_is_ignored(small_log: Path) -> None:
    rows = rows_of(small_log)
    rows[4][45] = "abc"  # ori: not a Telemetry field
    assert len(read_log(write_rows(small_log, rows))) == 40


def test_nan_and_empty_fields(small_log: Path) -> None:
    rows = rows_of(small_log)
    rows[6][130] = "nan"
    raises_at(write_rows(small_log, rows), 7, 130, "nan: expected a finite number")
    rows[6][130] = ""
    raises_at(write_rows(small_log, rows), 7, 130, "empty field")
    rows[6][130] = "inf"
    raises_at(write_rows(small_log, rows), 7, 130, "inf")


def test_time_going_backwards(small_log: Path) -> None:
    rows = rows_of(small_log)
    rows[20][12] = rows[18][12]
    raises_at(write_rows(small_log, rows), 21, 12, "expected increasing stamps")
    rows[20][12] = rows[19][12]  # a repeated stamp is not an increase either
    raises_at(write_rows(small_log, rows), 21, 12, "expected increasing stamps")


def test_gap_longer_than_the_limit(small_log: Path) -> None:
    rows = rows_of(small_log)
    for r in rows[30:]:
        r[12] = repr(float(r[12]) + 0.5)
    path = write_rows(small_log, rows)
    raises_at(path, 31, 12, "gap of 0.50")
    raises_at(path, 31, 12, "at most 0.2 s", max_gap_s=0.2)
    assert len(read_log(path, max_gap_s=None)) == 40
    assert len(read_log(path, max_gap_s=1.0)) == 40


def test_errors_across_chunk_boundaries(session: Telemetry, tmp_path: Path) -> None:
    path = write_log(tmp_path / "long.csv", session.take(slice(0, 120)))
    rows = rows_of(path)
    for k in range(28, 48):  # 64 KB blocks of ~37 rows: the first boundary lies in here
        shifted = [r.copy() for r in rows]
        for r in shifted[k:]:
            r[12] = repr(float(r[12]) + 0.5)
        raises_at(write_rows(path, shifted), k + 1, 12, "gap of 0.50", chunk_rows=5)
        shifted[k][12] = repr(float(rows[k - 1][12]) - 1e-3)
        raises_at(write_rows(path, shifted), k + 1, 12, "expected increasing stamps", chunk_rows=5)
    bad = [r.copy() for r in rows]
    bad[100] = bad[100][:17]
    raises_at(write_rows(path, bad), 101, 17, "got 17", chunk_rows=5)
    bad = [r.copy() for r in rows]
    bad[90][200] = "x1"
    raises_at(write_rows(path, bad), 91, 200, "non-numeric value 'x1'", chunk_rows=5)


def test_truncated_last_row(small_log: Path) -> None:
    text = small_log.read_text()
    small_log.write_text(text[: len(text) - 1 - 1500])  # cut into the last row, no newline at the end
    with pytest.raises(LogFormatError, match="truncated last row") as info:
        read_log(small_log)
    assert info.value.row == 40 and "row 40" in str(info.value) and f"column {info.value.column}" in str(info.value)
    assert 0 < info.value.column < N_COLUMNS
    with pytest.warns(UserWarning, match="dropped 1 row"):
        tel = read_log(small_log, tolerate_truncated_last_row=True)
    assert len(tel) == 39
    _, report = read_log_with_report(small_log, tolerate_truncated_last_row=True)
    assert report.dropped_rows == 1 and "truncated" in report.dropped_reason and report.rows == 39


def test_full_last_row_without_newline_is_fine(small_log: Path) -> None:
    small_log.write_text(small_log.read_text().rstrip("\n"))
    assert len(read_log(small_log)) == 40


def test_insertion_in_metres_or_millimetres(small_log: Path) -> None:
    rows = rows_of(small_log)
    for r in rows:
        r[15] = repr(float(r[15]) / DEG_PER_RAD)
    raises_at(write_rows(small_log, rows), 1, 15, "looks like metres")
    for r in rows:
        r[15] = repr(float(r[15]) * 1000.0)
    path = write_rows(small_log, rows)
    raises_at(path, 1, 15, "looks like millimetres")
    assert len(read_log(path, check_units=False)) == 40


def test_elbow_in_radians(small_log: Path) -> None:
    rows = rows_of(small_log)
    rows[3][14] = repr(math.radians(float(rows[3][14])))
    raises_at(write_rows(small_log, rows), 4, 14, "not in degrees")


def test_empty_file_and_blank_line(small_log: Path, tmp_path: Path) -> None:
    raises_at(write_rows(tmp_path / "empty.csv", [], final_newline=False), 1, 0, "empty file")
    rows = rows_of(small_log)
    small_log.write_text("\n".join(",".join(r) for r in rows[:5]) + "\n\n" + "\n".join(",".join(r) for r in rows[5:]) + "\n")
    with pytest.raises(LogFormatError, match=r"row 6.*empty line"):
        read_log(small_log)


# -------------------------------------------------------------------- (e) cache, discovery


def test_cache_hit_skips_parsing_and_invalidates_on_change(
    session: Telemetry, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = write_log(tmp_path / "c.csv", session)
    first = dataset.read_log_cached(path)
    entries = list(dataset.cache_folder(path).glob("*.npz"))
    assert len(entries) == 1 and entries[0].name.startswith(f"{path.stat().st_size}-{path.stat().st_mtime_ns}-v")

    def boom(*args: object, **kw: object) -> None:
        raise AssertionError("parsed the CSV although the cache is fresh")

    monkeypatch.setattr(dataset, "read_log_with_report", boom)
    assert_same(session, dataset.read_log_cached(path))
    assert_same(first, dataset.read_log_cached(path))
    monkeypatch.undo()
    write_log(path, session.take(slice(0, 100)))  # the file changes: size and mtime move on
    assert len(dataset.read_log_cached(path)) == 100
    entries = list(dataset.cache_folder(path).glob("*.npz"))
    assert len(entries) == 1 and entries[0].name.startswith(f"{path.stat().st_size}-")
    sub = dataset.read_log_cached(path, columns=["jpos"])  # other options: another entry
    assert np.isnan(sub.tau).all() and len(list(dataset.cache_folder(path).glob("*.npz"))) == 2
    assert [p.name for p in tmp_path.iterdir() if not p.name.endswith(".raven-cache")] == ["c.csv"]


def test_cache_keeps_the_dropped_row_report(small_log: Path) -> None:
    text = small_log.read_text()
    small_log.write_text(text[: len(text) - 100])
    for _ in range(2):
        with pytest.warns(UserWarning, match="dropped 1 row"):
            assert len(dataset.read_log_cached(small_log, tolerate_truncated_last_row=True)) == 39
    _, report = dataset.read_log_cached_with_report(small_log, tolerate_truncated_last_row=True)
    assert report.dropped_rows == 1


def _touch(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("")


def test_discovery_of_a_dryad_like_folder(tmp_path: Path) -> None:
    root = tmp_path / "raven2_dataset"
    _touch(root / "record_1_different_directions" / "dir_b.csv")
    _touch(root / "record_1_different_directions" / "dir_a.csv")
    _touch(root / "record_1_different_directions" / "README.txt")
    _touch(root / "record_2_diff_sparsity" / "inner" / "sparse_1.csv")
    for h in (3, 0, 5, 1, 4, 2):
        _touch(root / "record_3_time_decay_500gload" / f"load_h{h}.csv")
    for h in (1, 0):
        _touch(root / "record_3_time_decay_idle" / f"idle_h{h}.csv")
    _touch(root / "record_4_home_decay_with_home_in_training" / "home.csv")
    (root / "record_3_time_decay_unloaded").mkdir()
    (root / "notes").mkdir()
    with pytest.warns(UserWarning, match="record_3_time_decay_unloaded"):
        sessions = dataset.discover(tmp_path)
    by_name = {s.name: s for s in sessions}
    assert set(by_name) == {
        "record_1_different_directions/dir_a",
        "record_1_different_directions/dir_b",
        "record_2_diff_sparsity/inner/sparse_1",
        "record_3_time_decay_500gload",
        "record_3_time_decay_idle",
        "record_4_home_decay_with_home_in_training/home",
    }
    load = by_name["record_3_time_decay_500gload"]
    assert load.kind == "time_decay" and load.condition == "500gload" and load.hours == (0, 1, 2, 3, 4, 5)
    assert [f.name for f in load.files] == [f"load_h{h}.csv" for h in range(6)]
    assert by_name["record_1_different_directions/dir_a"].kind == "different_directions"
    assert by_name["record_1_different_directions/dir_a"].files == (root / "record_1_different_directions" / "dir_a.csv",)
    home = by_name["record_4_home_decay_with_home_in_training/home"]
    assert home.kind == "home_decay" and home.condition == "with_home_in_training"
    one = dataset.discover(root / "record_3_time_decay_idle")
    assert len(one) == 1 and one[0].hours == (0, 1)


def test_discovery_errors_name_the_folder(tmp_path: Path) -> None:
    (tmp_path / "something_else").mkdir()
    with pytest.raises(dataset.DatasetLayoutError, match=re.escape(str(tmp_path))):
        dataset.discover(tmp_path)
    bad = tmp_path / "record_3_time_decay_idle"
    _touch(bad / "idle_h0.csv")
    _touch(bad / "copy_of_h0_h0.csv")
    with pytest.raises(dataset.DatasetLayoutError, match="two logs for hour 0"):
        dataset.discover(tmp_path)
    (bad / "copy_of_h0_h0.csv").rename(bad / "idle.csv")
    with pytest.raises(dataset.DatasetLayoutError, match="no _h<hour>"):
        dataset.discover(tmp_path)


# ------------------------------------------------------------------ inspect and bench-io


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="raven2-twin")
    sub = parser.add_subparsers(dest="command")
    inspect_cmd.add_parser(sub)
    bench_io.add_parser(sub)
    return parser.parse_args(argv)


def test_inspect_a_file(session_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "summary.json"
    assert inspect_cmd.run(_parse(["inspect", str(session_log), "--json", str(out)])) == 0
    text = capsys.readouterr().out
    assert re.search(r"660\.\d{3} Hz", text) and "tip FK(jpos) vs pos" in text
    s = json.loads(out.read_text())
    assert s["rows"] == 1320 and s["rate_hz"] == pytest.approx(660.0, rel=1e-3)
    assert s["checks"]["tip_fk"]["max_error_mm"] < 1e-6 and s["checks"]["limits"]["pass"]
    shoulder = s["checks"]["encoders"]["shoulder"]
    assert shoulder["correlation"] > 0.99 and shoulder["max_abs_difference"] < 0.1
    insertion = s["ranges"]["jpos"]["insertion"]
    assert insertion["unit"] == "m" and 0.39 < insertion["min"] <= insertion["max"] < 0.41


def test_inspect_a_bad_file_and_a_folder(small_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rows = rows_of(small_log)
    rows[9] = rows[9][:100]
    write_rows(small_log, rows)
    assert inspect_cmd.run(_parse(["inspect", str(small_log)])) == 2
    assert "row 10, column 100" in capsys.readouterr().err
    folder = tmp_path / "record_1_different_directions"
    _touch(folder / "a.csv")
    assert inspect_cmd.run(_parse(["inspect", str(tmp_path)])) == 0
    assert "record_1_different_directions/a" in capsys.readouterr().out
    assert inspect_cmd.run(_parse(["inspect", str(tmp_path / "nothing_here")])) == 2


def test_bench_read_on_a_small_file(session_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    res = bench_measure.bench_read(session_log, out, memory=False)
    assert json.loads(out.read_text())["rows"] == res["rows"] == 1320
    for name in ("read_log", "read_log_cached_build", "read_log_cached_hit", "pandas_read_csv_c"):
        assert res["results"][name]["mb_per_s"] > 0 and res["results"][name]["rows_per_s"] > 0
    assert res["columns_read"] == len({c for f in FIELDS for c in FIELD_COLUMNS[f]})


def test_tile_keeps_times_increasing(session: Telemetry) -> None:
    big = bench_measure.tile(session.take(slice(0, 50)), 3)
    assert len(big) == 150 and np.all(np.diff(big.time) > 0)
    assert big.rate_hz == pytest.approx(660.0)


def test_no_stray_warnings_on_a_clean_read(session_log: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_log(session_log)
