"""The decode's writer process writes exactly what the writer thread writes, and fails loudly.

The CLI's decode forks its writer (gtrac_id.decoding.writer_process) when it runs on Linux as a
single thread; these tests force each writer and compare the files, cell by cell (NaN
equal to NaN), and the summaries, on chunk sizes that cut transport sessions and reuse
every shared buffer many times.  Then the failures: a file the child cannot create, a
child killed halfway, an abort by the caller, and a chunk larger than the buffers.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from gtrac_id.can.dbc import load_database
from gtrac_id.can.io import write_log
from gtrac_id.bus.channels import CANONICAL_CHANNELS
from gtrac_id.decoding.pipeline import DecodeOptions, decode_to_file
from gtrac_id.decoding.rows import ChannelRows
from gtrac_id.sim.synthetic import SyntheticDrive, synthetic_bus

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the writer process is Linux-only")

from gtrac_id.decoding.writer_process import (  # noqa: E402
    ProcessTableWriter,
    SharedChunkBuffers,
    WriterProcessError,
    process_writer_available,
)


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    frames, _ = synthetic_bus(load_database(), SyntheticDrive(duration_s=12.0, setpoint_period_s=4.0))
    path = tmp_path_factory.mktemp("pw") / "bus.log"
    write_log(path, [frames])
    return path


def assert_same_file(a: Path, b: Path) -> None:
    ta, tb = pq.read_table(a), pq.read_table(b)
    assert ta.schema.equals(tb.schema, check_metadata=True)
    assert ta.num_rows == tb.num_rows > 0
    for name in ta.column_names:
        x, y = ta.column(name).to_numpy(), tb.column(name).to_numpy()
        np.testing.assert_array_equal(x, y, err_msg=name)  # NaN equals NaN here


@pytest.mark.parametrize("chunk_frames", [211, 65536])
def test_process_and_thread_writers_write_the_same_file(log, tmp_path, chunk_frames):
    opts = DecodeOptions(chunk_frames=chunk_frames)
    s_thread = decode_to_file(log, tmp_path / "thread.parquet", options=opts, writer="thread")
    s_proc = decode_to_file(log, tmp_path / "process.parquet", options=opts, writer="process")
    assert_same_file(tmp_path / "thread.parquet", tmp_path / "process.parquet")
    assert json.dumps(s_thread, sort_keys=True, default=str) == json.dumps(s_proc, sort_keys=True, default=str)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["process.parquet", "thread.parquet"]  # no temporary
    if chunk_frames == 211:  # many chunks: every buffer went round many times
        assert pq.ParquetFile(tmp_path / "process.parquet").metadata.num_row_groups > 10


def test_the_writer_process_with_the_numpy_kernels(log, tmp_path):
    """Without the compiled assembly the child fills its matrix with NaN and sets back
    only what each chunk wrote: the same file."""
    from gtrac_id import kernels

    opts = DecodeOptions(chunk_frames=500)
    decode_to_file(log, tmp_path / "compiled.parquet", options=opts, writer="process")
    previous = kernels.set_enabled(False)
    try:
        decode_to_file(log, tmp_path / "numpy.parquet", options=opts, writer="process")
    finally:
        kernels.set_enabled(previous)
    assert_same_file(tmp_path / "compiled.parquet", tmp_path / "numpy.parquet")


def test_a_relative_clock_log_through_the_writer_process(log, tmp_path):
    """ASC counts from the start of the recording: the child writes a null ``time``, as the
    thread does."""
    from gtrac_id.can.io import read_log

    asc = tmp_path / "bus.asc"
    write_log(asc, read_log(log))
    opts = DecodeOptions(chunk_frames=3000)
    decode_to_file(asc, tmp_path / "thread.parquet", options=opts, writer="thread")
    decode_to_file(asc, tmp_path / "process.parquet", options=opts, writer="process")
    assert_same_file(tmp_path / "thread.parquet", tmp_path / "process.parquet")
    t = pq.read_table(tmp_path / "process.parquet")
    assert t.num_rows > 0 and t.column("time").null_count == t.num_rows


def test_csv_through_the_writer_process(log, tmp_path):
    opts = DecodeOptions(chunk_frames=5000)
    decode_to_file(log, tmp_path / "t.csv", options=opts, writer="thread")
    decode_to_file(log, tmp_path / "p.csv", options=opts, writer="process")
    assert (tmp_path / "t.csv").read_bytes() == (tmp_path / "p.csv").read_bytes()


def test_the_cli_decode_forks_its_writer_and_writes_the_same(log, tmp_path):
    """The real entry point, as a user runs it: single-threaded, so the writer process is
    chosen ('auto'); the file equals the thread writer's."""
    exe = Path(sys.executable).with_name("gtrac-id")
    probe = ("import os, sys; os.environ['OPENBLAS_NUM_THREADS'] = '1'; import gtrac_id.decoding.pipeline; "
             "from gtrac_id.decoding.writer_process import process_writer_available as a; print(a())")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=600)
    assert r.stdout.strip() == "True", r.stderr  # what the CLI's decode finds
    r = subprocess.run([str(exe), "decode", str(log), "-o", str(tmp_path / "cli.parquet"), "-q"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    decode_to_file(log, tmp_path / "thread.parquet", writer="thread")
    assert_same_file(tmp_path / "cli.parquet", tmp_path / "thread.parquet")


def test_auto_keeps_the_thread_in_a_threaded_process():
    # pytest's process runs OpenBLAS's threads at least, or the check itself is wrong
    assert len(os.listdir("/proc/self/task")) > 1
    assert not process_writer_available()


def _rows(n: int, seed: int = 0) -> ChannelRows:
    rng = np.random.default_rng(seed)
    m = np.full((len(CANONICAL_CHANNELS), n), np.nan)
    m[rng.integers(0, len(CANONICAL_CHANNELS), n), np.arange(n)] = rng.normal(size=n)
    return ChannelRows(1.7e9 + np.arange(n) * 0.01, np.full(n, 61444, np.uint32),
                       np.zeros(n, np.uint8), m, frozenset())


def test_a_chunk_larger_than_the_buffers_goes_through_in_parts(tmp_path):
    pool = SharedChunkBuffers(100, slots=2)
    w = ProcessTableWriter(tmp_path / "x.parquet", ".parquet", pool)
    parts = [_rows(250, 1), _rows(40, 2), _rows(0, 3), _rows(130, 4)]
    for r in parts:
        w.put(r)
    w.close()
    t = pq.read_table(tmp_path / "x.parquet")
    assert t.num_rows == 420
    want = np.concatenate([r.matrix for r in parts], axis=1)
    for i, name in enumerate(CANONICAL_CHANNELS):
        np.testing.assert_array_equal(t.column(name).to_numpy(), want[i], err_msg=name)
    np.testing.assert_array_equal(t.column("time_s").to_numpy(), np.concatenate([r.time_s for r in parts]))
    # 250 rows in ranges of <= 100 (halved: 62, 63, 62, 63), 40 in one, none for 0, 130
    # in two: two buffers reused five times, the child's matrix set back to NaN in
    # between (the values above say so)
    meta = pq.ParquetFile(tmp_path / "x.parquet").metadata
    sizes = [meta.row_group(i).num_rows for i in range(meta.num_row_groups)]
    assert sizes == [62, 63, 62, 63, 40, 65, 65]


def test_a_file_the_child_cannot_write_raises_its_error_here(tmp_path):
    pool = SharedChunkBuffers(100)
    w = ProcessTableWriter(tmp_path / "no" / "such" / "x.parquet", ".parquet", pool)
    with pytest.raises(OSError) as info:
        for _ in range(5):
            w.put(_rows(100))
        w.close()
    assert info.value.errno == 2  # ENOENT, as pyarrow raised it in the child
    cause = str(info.value.__cause__)  # the child's traceback, for --debug
    assert "in _child" in cause and "No such file or directory" in cause
    with pytest.raises(ChildProcessError):
        os.waitpid(w._pid, os.WNOHANG)  # reaped


def test_a_killed_writer_is_an_error_naming_the_file(tmp_path):
    pool = SharedChunkBuffers(100)
    out = tmp_path / "x.parquet"
    w = ProcessTableWriter(out, ".parquet", pool)
    w.put(_rows(50))
    os.kill(w._pid, signal.SIGKILL)
    with pytest.raises(WriterProcessError, match="killed by signal 9") as info:
        for _ in range(10):
            w.put(_rows(50))
        w.close()
    assert info.value.path == str(out)


def test_abort_stops_the_writer(tmp_path, log):
    pool = SharedChunkBuffers(100)
    w = ProcessTableWriter(tmp_path / "x.parquet", ".parquet", pool)
    w.put(_rows(80))
    w.abort()
    with pytest.raises(ChildProcessError):
        os.waitpid(w._pid, os.WNOHANG)
    w.abort()  # twice is harmless


def test_a_failed_decode_leaves_no_partial_file(tmp_path):
    bad = tmp_path / "bad.log"
    bad.write_bytes(b"")
    with pytest.raises(Exception):
        decode_to_file(bad, tmp_path / "o.parquet", writer="process")
    assert not list(tmp_path.glob("o.parquet*"))


def test_unknown_writer_is_refused(log, tmp_path):
    with pytest.raises(ValueError, match="writer must be"):
        decode_to_file(log, tmp_path / "o.parquet", writer="fork")


def test_the_direct_parquet_writer_writes_what_pyarrow_parquet_writes(tmp_path):
    """parquet_file_writer skips pyarrow.parquet's import; the bytes must not change."""
    from gtrac_id.decoding.rows import parquet_schema, parquet_table, parquet_writer_options
    from gtrac_id.decoding.table_writer import parquet_file_writer

    table = parquet_table(_rows(3000, 7).to_arrow(), True)
    opts = dict(compression="lz4", **parquet_writer_options(table.schema))
    w = parquet_file_writer(tmp_path / "direct.parquet", parquet_schema(), **opts)
    assert type(w).__module__ == "pyarrow._parquet"  # the fast path, on the pyarrow CI installs
    w.write_table(table)
    w.write_table(table)
    w.close()
    with pq.ParquetWriter(tmp_path / "public.parquet", parquet_schema(), **opts) as w:
        w.write_table(table)
        w.write_table(table)
    assert (tmp_path / "direct.parquet").read_bytes() == (tmp_path / "public.parquet").read_bytes()


def test_pandas_version_of_the_metadata_is_the_installed_one():
    from importlib.metadata import version

    from gtrac_id.decoding.rows import _installed_pandas_version

    assert _installed_pandas_version() == version("pandas")


def test_a_progress_bar_starts_no_thread():
    """A decode at a terminal shows a tqdm bar; its monitor thread would make the process
    multi-threaded, and the decode could not fork its writer."""
    import threading

    from gtrac_id.fleet.runner import map_logs

    before = threading.active_count()
    seen = map_logs(lambda _: threading.active_count(), ["a"], jobs=1, progress=True)
    assert seen == [before]


def test_no_fork_possible_falls_back_to_the_thread(log, tmp_path, monkeypatch):
    import gtrac_id.decoding.writer_process as pw

    def no_fork():
        raise BlockingIOError(11, "Resource temporarily unavailable")

    monkeypatch.setattr(pw, "process_writer_available", lambda: True)
    monkeypatch.setattr(pw.os, "fork", no_fork)
    decode_to_file(log, tmp_path / "auto.parquet")  # 'auto': the thread writes it
    decode_to_file(log, tmp_path / "thread.parquet", writer="thread")
    assert_same_file(tmp_path / "auto.parquet", tmp_path / "thread.parquet")
    with pytest.raises(OSError):
        decode_to_file(log, tmp_path / "forced.parquet", writer="process")
    assert not list(tmp_path.glob("forced.parquet*"))


def test_a_chunk_of_more_frames_than_the_buffers_goes_through_in_ranges(log, tmp_path):
    """RowParts of 2,000 frames into buffers made for 60 (the worst case: every channel
    in every frame): cut into ranges of frames, whose rows put together are the chunk's
    own rows."""
    from gtrac_id.decoding.pipeline import ChannelStream
    from gtrac_id.decoding.writer_process import packed_size, parts_between
    from gtrac_id.decoding.rows import RowParts

    chunk = next(ChannelStream(log, DecodeOptions(chunk_frames=2000)).iter_parts())
    buffers = SharedChunkBuffers(60)
    assert packed_size(chunk.parts) > 3 * buffers.slot_bytes
    w = ProcessTableWriter(tmp_path / "x.parquet", ".parquet", buffers)
    w.put(chunk)
    w.close()
    meta = pq.ParquetFile(tmp_path / "x.parquet").metadata
    assert meta.num_row_groups >= 4  # 2000 frames in halves of halves
    want = RowParts(chunk.parts, chunk.n_frames, chunk.pool).build()
    t = pq.read_table(tmp_path / "x.parquet")
    assert t.num_rows == len(want)
    np.testing.assert_array_equal(t.column("time_s").to_numpy(), want.time_s)
    np.testing.assert_array_equal(t.column("pgn").to_numpy(), want.pgn)
    for i, name in enumerate(CANONICAL_CHANNELS):
        np.testing.assert_array_equal(t.column(name).to_numpy(), want.matrix[i], err_msg=name)
    # a range's frame indices count from its start
    part = parts_between(chunk.parts, 1000, 1500)
    assert all(0 <= p[3].min() and p[3].max() < 500 for p in part)
    assert sum(len(p[0]) for p in part) == sum(int(((p[3] >= 1000) & (p[3] < 1500)).sum()) for p in chunk.parts)


def test_the_decode_does_not_wait_for_the_writer_to_exit(log, tmp_path):
    """Once the child has closed the file the decode returns; a child still exiting is
    reaped, without waiting, by the next writer."""
    import time

    import gtrac_id.decoding.writer_process as pw

    w = ProcessTableWriter(tmp_path / "a.parquet", ".parquet", SharedChunkBuffers(100))
    w.put(_rows(50))
    w.close()
    assert pq.read_table(tmp_path / "a.parquet").num_rows == 50  # complete at close()
    first = w._pid
    deadline = time.monotonic() + 10
    while first in pw._UNREAPED and time.monotonic() < deadline:
        time.sleep(0.01)
        ProcessTableWriter(tmp_path / "b.parquet", ".parquet", SharedChunkBuffers(10)).close()
    assert first not in pw._UNREAPED
    with pytest.raises(ChildProcessError):
        os.waitpid(first, os.WNOHANG)  # reaped, by close() or by a later writer


def test_an_output_replaces_the_old_one_whole_and_never_a_folder(tmp_path):
    from gtrac_id.outputs import TEMP_SUFFIX, AtomicOutput

    out = tmp_path / "o.parquet"
    out.write_bytes(b"old")
    with AtomicOutput(out) as target:
        target.open().write(b"new")
        assert out.read_bytes() == b"old"  # the old file until the rename
    assert out.read_bytes() == b"new"
    with AtomicOutput(tmp_path / "fresh.parquet") as target:  # nothing there before
        target.open().write(b"newer")
    assert (tmp_path / "fresh.parquet").read_bytes() == b"newer"
    (tmp_path / "folder").mkdir()
    with pytest.raises(IsADirectoryError):  # a folder is not replaced: before anything is written
        AtomicOutput(tmp_path / "folder")
    assert (tmp_path / "folder").is_dir()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(TEMP_SUFFIX)]
