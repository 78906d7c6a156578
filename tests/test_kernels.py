"""The compiled kernels (gtrac_id.kernels) against their numpy twins, on the same data.

Each test runs one thing twice, with the extension and with the numpy kernels
(``kernels.set_enabled``), and asks for identical results: frames and frame accounting
of a candump log with damaged lines in the middle of chunks and transport sessions
split across chunks, the decoded table and summary, the parquet file, and every signal
of random message layouts bit for bit (NaN included).  The candump property tests of
test_io_candump_runs.py / test_io_hypothesis.py also run here with the numpy kernels,
so that the fallback stays tested where the extension is built.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gtrac_id import kernels
from gtrac_id.can.dbc import MessageLayout, SignalLayout, load_database
from gtrac_id.can.decode import decode_message
from gtrac_id.can.decode_rows import decode_message_at
from gtrac_id.can.frames import FrameChunk
from gtrac_id.can.io import write_log
from gtrac_id.can.io.candump import parse_line, read_candump

CHUNK = 97  # frames per chunk: a BAM session (6 packets, 50 ms apart) spans chunks


def _compiler_present() -> bool:
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    return shutil.which(cc) is not None


needs_ext = pytest.mark.skipif(not kernels.HAVE_EXTENSION, reason="the C extension is not built")


@contextmanager
def _path(compiled: bool):
    previous = kernels.set_enabled(compiled)
    try:
        yield
    finally:
        kernels.set_enabled(previous)


def test_extension_is_built_where_a_compiler_is():
    if not kernels.HAVE_EXTENSION:
        if _compiler_present():
            pytest.fail("a C compiler is here but gtrac_id._ckernels was not built (pip install -e .)")
        pytest.skip("no C compiler: the numpy kernels are used")
    assert kernels.extension() is not None or os.environ.get("GTRAC_ID_NO_EXTENSION")


def test_environment_switch():
    code = "import gtrac_id.kernels as k; print(k.HAVE_EXTENSION, k.enabled())"
    env = dict(os.environ, GTRAC_ID_NO_EXTENSION="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == [str(kernels.HAVE_EXTENSION), "False"]
    env.pop("GTRAC_ID_NO_EXTENSION")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == [str(kernels.HAVE_EXTENSION)] * 2


# --------------------------------------------------------------------- a damaged log

@pytest.fixture(scope="module")
def damaged_log(tmp_path_factory):
    """A 25 s candump log of the whole bus (BAMs, fast packets, address claims) with
    damaged and odd lines in the middle of chunks and no final newline."""
    from gtrac_id.sim.synthetic import SyntheticDrive, synthetic_bus

    db = load_database()
    frames, _ = synthetic_bus(db, SyntheticDrive(duration_s=25.0))
    path = tmp_path_factory.mktemp("k") / "bus.log"
    write_log(path, [frames])
    lines = path.read_bytes().split(b"\n")[:-1]
    good = lines[1500]
    odd = {
        1500: good.replace(b"#", b"#G", 1)[:len(good)],       # bad hex digit
        1501: good[:-3],                                       # odd number of data digits
        1502: b"",                                             # blank: no record
        1503: b"# a comment",
        1504: good + b"\r",                                    # CRLF
        1505: good.replace(b" can0 ", b" can1 "),              # another bus
        1506: good[:-6],                                       # shorter payload
        1507: good[:20] + b"can0 20000080#0000000000000000",   # error frame
        1508: good[:20] + b"can0 123#R",                       # remote frame
        1509: good[:20] + b"can0 18FEF10#0102",                # 7-digit identifier
        1510: good + b"AABB",                                  # 10 data bytes
        1511: good[:20] + b"can0 78FEF100#0102",               # identifier out of range
        1512: good.replace(b"(", b"(x", 1),                    # bad timestamp
        1513: good.replace(b" can0 ", b" ca\x80 "),            # not a bus name
        1514: b"(inf) " + good[20:],                           # times that are not finite
        1515: b"(nan) " + good[20:],
        1516: b"(1e400) " + good[20:],
        1517: b"(" + b"9" * 400 + b".000000) " + good[20:],
        1518: good[20:],                                       # no timestamp
        1519: good[25:],                                       # neither timestamp nor bus
        1520: b"(253402300801.000000) " + good[20:],           # after year 9999
        1521: b"(10000-01-01 00:00:00.000000) " + good[20:],
        1522: b"(9999-12-31 23:59:59.000000-01:00) " + good[20:],
        1523: b"(9999-12-31 23:59:59.000000) " + good[20:],    # the last second: a frame
        1524: b"(-62135596800.000000) " + good[20:],           # the first one: a frame
        2999: good + b" R",                                    # direction token
    }
    for i, line in odd.items():
        lines[i] = line
    path.write_bytes(b"\n".join(lines))  # the last line has no newline
    # the reference accounting: the per-line parser on every line
    results = [parse_line(ln.rstrip(b"\r")) for ln in lines]
    malformed = sum(isinstance(r, str) for r in results)
    records = sum(r is not None for r in results)
    assert malformed >= 5
    assert [results[i] for i in range(1514, 1523)] == ["timestamp is not finite"] * 4 + ["no timestamp"] * 2 + [
        "timestamp out of range (years 1 to 9999)"] * 3
    assert results[1523][0] == 253402300799.0 and results[1524][0] == -62135596800.0
    return path, frames, (records, malformed)


def _chunks(path, **kw):
    return list(read_candump(path, **kw))


@needs_ext
@pytest.mark.parametrize("kw", [dict(chunk_frames=CHUNK), dict(chunk_frames=CHUNK, block_bytes=4096), {}])
def test_candump_frames_and_accounting_equal(damaged_log, kw):
    path, _, (records, malformed) = damaged_log
    with _path(True):
        a = _chunks(path, **kw)
    with _path(False):
        b = _chunks(path, **kw)
    assert len(a) == len(b)
    assert (sum(c.records for c in a), sum(c.malformed for c in a)) == (records, malformed)
    for ca, cb in zip(a, b):
        assert (len(ca), ca.records, ca.malformed) == (len(cb), cb.records, cb.malformed)
        assert ca.malformed_examples == cb.malformed_examples
        assert ca.channels == cb.channels
        for name in ("timestamp_s", "can_id", "flags", "dlc", "channel"):
            assert np.array_equal(getattr(ca, name), getattr(cb, name)), name
        assert np.array_equal(ca.data, cb.data)
        assert np.isfinite(ca.timestamp_s).all()
    # the frames are those of the per-line parser, in order
    frames = [r for r in (parse_line(ln.rstrip(b"\r")) for ln in path.read_bytes().split(b"\n"))
              if r is not None and not isinstance(r, str)]
    ts = np.concatenate([c.timestamp_s for c in a])
    assert ts.shape[0] == len(frames) and np.array_equal(ts, [r[0] for r in frames])


@needs_ext
def test_decoded_table_and_summary_equal(damaged_log):
    """The decode (reader, signal kernel, row assembly) gives the same table and summary,
    with transport sessions split across chunks."""
    import pandas as pd

    from gtrac_id.decoding.pipeline import DecodeOptions, decode

    path, frames, (records, malformed) = damaged_log
    # BAM sessions (TP.CM 0xEC00 with control byte 0x20) end in another chunk than they start
    pgn = (frames.can_id >> 8) & 0x3FF00
    cm = np.flatnonzero((pgn == 0xEC00) & (frames.data[:, 0] == 0x20))
    dt = np.flatnonzero(pgn == 0xEB00)
    ends = [dt[np.searchsorted(dt, i) + int(frames.data[i, 3]) - 1] for i in cm]
    assert len(cm) >= 3 and any(i // CHUNK != e // CHUNK for i, e in zip(cm, ends))
    options = DecodeOptions(chunk_frames=CHUNK)
    with _path(True):
        ta, sa = decode(path, options=options)
    with _path(False):
        tb, sb = decode(path, options=options)
    whole, _ = decode(path)
    pd.testing.assert_frame_equal(ta, tb, check_exact=True)
    # chunking changes nothing but the local frame's height (taken in the first chunk)
    pd.testing.assert_frame_equal(ta.drop(columns=["x_m", "y_m"]), whole.drop(columns=["x_m", "y_m"]),
                                  check_exact=True)
    assert sa == sb
    done = sa["transport"]["completed"]
    assert done["tp.bam"] >= 3 and done["fast"] >= 10 and sa["transport"]["failed"]["incomplete"] == 0
    assert (sa["records"], sa["malformed_records"]) == (records, malformed)
    assert sa["decoded_frames"] > 0.9 * sa["frames"]


@needs_ext
def test_parquet_equal_and_pool_reuse(damaged_log, tmp_path):
    """decode_to_file reuses two matrix buffers (NaN written back only where a chunk
    wrote): its file equals the in-memory decode, on both paths, and keeps the schema."""
    import pyarrow.parquet as pq

    from gtrac_id.decoding.pipeline import DecodeOptions, decode, decode_to_file
    from gtrac_id.decoding.rows import parquet_schema

    path = damaged_log[0]
    options = DecodeOptions(chunk_frames=1000)
    ref, _ = decode(path, options=options)
    tables = {}
    for compiled in (True, False):
        out = tmp_path / f"{compiled}.parquet"
        with _path(compiled):
            decode_to_file(path, out, options=options)
        f = pq.ParquetFile(out)
        assert f.num_row_groups > 5
        assert f.schema_arrow.equals(parquet_schema(), check_metadata=True)
        rg = f.metadata.row_group(0)
        names = f.schema_arrow.names
        assert rg.column(names.index("time_s")).statistics is not None
        assert rg.column(names.index("yaw_rate_dps")).statistics is None
        tables[compiled] = f.read().to_pandas()
    import pandas as pd

    pd.testing.assert_frame_equal(tables[True], tables[False], check_exact=True)
    pd.testing.assert_frame_equal(tables[True].drop(columns=["time"]), ref, check_exact=True)
    # timestamp[ns] holds 1677..2262: the rows of years 9999 and 1 (lines 1523-1524) are null
    held = np.abs(ref["time_s"].to_numpy()) < 9.2e9
    assert (~held).sum() == 2 and tables[True]["time"][~held].isna().all()
    t = tables[True]["time"][held].astype("int64").to_numpy()
    assert (t == np.round(ref["time_s"][held].to_numpy() * 1e6).astype("int64") * 1000).all()


# ------------------------------------------------------------------ signal decoding

_SCALES = [1, 2, 40, -1, 0.5, 0.1, 0.03125, 1e-7, 1 / 128, 0.001]
_OFFSETS = [0, -40, 1.5, -273.15, 1000, -1e-3, -125]


@st.composite
def _layouts(draw):
    width = draw(st.sampled_from([8, 8, 3, 12, 64]))
    sigs = []
    for j in range(draw(st.integers(1, 8))):
        kind = draw(st.sampled_from(["int", "int", "int", "wide", "float"]))
        L = (draw(st.integers(1, 52)) if kind == "int" else draw(st.integers(53, 64)) if kind == "wide"
             else 32)
        span = 8 * max(width, 8)
        L = min(L, span)
        big = draw(st.booleans())
        pos = draw(st.integers(0, span - L))  # first bit in the bit stream of its order
        start = (pos // 8) * 8 + (7 - pos % 8) if big else pos
        sigs.append(SignalLayout(
            name=f"s{j}", start_bit=start, length=L, byte_order="big_endian" if big else "little_endian",
            is_signed=draw(st.booleans()) and kind != "float", is_float=kind == "float",
            scale=draw(st.sampled_from(_SCALES)), offset=draw(st.sampled_from(_OFFSETS)),
            missing_rule=draw(st.sampled_from(["j1939", "nmea2000", "none"]))))
    return MessageLayout(name="M", pgn=0xFF00, length_bytes=width, signals=tuple(sigs)), width


@needs_ext
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=_layouts(), seed=st.integers(0, 2**32 - 1))
def test_signal_kernel_equals_numpy_bit_for_bit(case, seed):
    layout, width = case
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 300))
    data = rng.integers(0, 256, (m, width), dtype=np.uint8)
    data[rng.random(m) < 0.2] = 0xFF  # 'not available' patterns
    length = rng.integers(0, width + 1, m).astype(np.uint8)
    length[rng.random(m) < 0.5] = width
    idx = rng.integers(0, m, int(rng.integers(1, 2 * m)))
    with np.errstate(invalid="ignore"), _path(True):  # (float32 NaN payloads)
        ref = decode_message(layout, data[idx], length[idx])
        got = decode_message_at(layout, data, idx, length)
    assert list(got) == list(ref)
    for name, v in ref.items():
        assert got[name].dtype == v.dtype and got[name].shape == v.shape
        assert np.array_equal(got[name].view(np.uint64), v.view(np.uint64)), name


@needs_ext
def test_signal_kernel_on_the_project_dbc():
    """Every message of the DBC, random payloads and lengths: both paths, same bits."""
    db = load_database()
    rng = np.random.default_rng(7)
    for layout in db.messages_by_pgn.values():
        w = max(8, layout.length_bytes)
        data = rng.integers(0, 256, (500, w), dtype=np.uint8)
        length = rng.integers(0, w + 1, 500)
        idx = np.sort(rng.choice(500, 200, replace=False))
        ref = decode_message(layout, data[idx], length[idx])
        with _path(True):
            got = decode_message_at(layout, data, idx, length)
        for name, v in ref.items():
            assert np.array_equal(got[name].view(np.uint64), v.view(np.uint64)), (layout.name, name)


@needs_ext
def test_kernels_refuse_bad_arguments():
    ext = kernels._ext
    plan = np.zeros((1, 12))
    plan[0, :5] = (7, 2, 0, 0, 8)  # a window past the 8-byte payload
    with pytest.raises(ValueError):
        ext.decode_signals(np.zeros((4, 8), np.uint8), 8, np.arange(4), np.full(4, 8), plan, 1, np.empty(4))
    plan[0, :5] = (0, 1, 0, 0, 8)
    with pytest.raises(IndexError):
        ext.decode_signals(np.zeros((4, 8), np.uint8), 8, np.array([0, 4]), np.full(2, 8), plan, 1, np.empty(2))
    small = np.empty(2)
    with pytest.raises(ValueError):
        ext.candump_lines(np.zeros(64, np.uint8), 0, 64, 4, b"can0", 0, 8, small, small, small, small,
                          small, small, small, small, small, small, small)


# ------------------------------------------------- the property tests, numpy kernels

@needs_ext
@pytest.mark.skipif(os.environ.get("GTRAC_ID_SLOW_TESTS") != "1",
                    reason="the candump property tests again on the numpy kernels (7 s): set GTRAC_ID_SLOW_TESTS=1")
def test_candump_properties_with_numpy_kernels(tmp_path_factory):
    import test_io_candump_runs as runs
    import test_io_hypothesis as hyp

    with _path(False):
        runs.test_runs_equal_line_parser(tmp_path_factory)
        runs.test_runs_gzip_and_unterminated(tmp_path_factory.mktemp("g"))
        hyp.test_candump_fast_path_equals_line_parser(tmp_path_factory)
        hyp.test_candump_any_ending(tmp_path_factory)


def test_frames_survive_a_round_trip_on_the_active_path(tmp_path):
    """Whatever path is active: known frames written as candump come back exactly."""
    rng = np.random.default_rng(3)
    n = 5000
    dlc = rng.integers(0, 9, n).astype(np.uint8)
    data = rng.integers(0, 256, (n, 8), dtype=np.uint8)
    data[np.arange(8) >= dlc[:, None]] = 0
    chunk = FrameChunk(
        timestamp_s=1.7e9 + np.cumsum(rng.integers(1, 5000, n)) * 1e-6,
        can_id=rng.integers(0, 2**29, n).astype(np.uint32), flags=np.ones(n, np.uint8), dlc=dlc,
        data=data, channel=np.zeros(n, np.int16), channels=("can0",), records=n)
    p = tmp_path / "x.log"
    write_log(p, [chunk])
    from gtrac_id.can.frames import concat_chunks

    c = concat_chunks(read_candump(p, chunk_frames=999))
    assert len(c) == n and c.malformed == 0
    assert np.array_equal(c.can_id, chunk.can_id) and np.array_equal(c.dlc, dlc)
    assert np.array_equal(c.data, data)
    assert np.array_equal(np.round(c.timestamp_s * 1e6), np.round(chunk.timestamp_s * 1e6))


def test_decode_imports_numpy_and_pyarrow_and_nothing_heavier(damaged_log, tmp_path):
    """Start-up: a candump decode loads no pandas, cantools, python-can, scipy, casadi,
    pyproj or numpy.ma (np.median, np.unique and np.union1d import numpy.ma: 15-40 ms)."""
    heavy = ["pandas", "cantools", "can", "scipy", "casadi", "pyproj", "numpy.ma", "matplotlib", "dask"]
    code = ("import sys; from gtrac_id.cli import main; "
            f"r = main(['decode', {str(damaged_log[0])!r}, '-o', {str(tmp_path / 'o.parquet')!r}, '-q']); "
            f"print(r, [m for m in {heavy!r} if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path)
    assert out.stdout.split(None, 1) == ["0", "[]\n"], out.stdout + out.stderr


def test_health_median_equals_numpy_median():
    from gtrac_id.can.health import _median

    rng = np.random.default_rng(5)
    for n in range(1, 300):
        x = rng.random(n) * rng.choice([1e-3, 0.05, 1.0, 1e6])
        x[rng.random(n) < 0.3] = x[0]  # ties, as periods of one stream have
        assert _median(x) == float(np.median(x))


@needs_ext
def test_epoch_ns_kernel_equals_numpy():
    """The parquet ``time`` column: same nanoseconds, ties at half a microsecond included."""
    from gtrac_id.decoding.rows import epoch_ns

    rng = np.random.default_rng(1)
    t = 1.78e9 + np.cumsum(rng.integers(0, 5000, 100_000)) * 1e-6
    whole = np.floor(t[:500])
    t = np.concatenate([t, whole + 0.5e-6, whole + 2.5e-6, [1e8, 0.0, 3.0000005, 1700000000.9999995]])
    with _path(True), np.errstate(invalid="ignore"):
        a = epoch_ns(t)
        odd = epoch_ns(np.array([1.7e9, np.nan]))  # not finite: the numpy path's answer
    with _path(False), np.errstate(invalid="ignore"):
        b = epoch_ns(t)
        odd_ref = epoch_ns(np.array([1.7e9, np.nan]))
    assert np.array_equal(a, b) and np.array_equal(odd, odd_ref)
    assert a[0] == round(t[0] * 1e6) * 1000


# ------------------------------------------------------------------ row assembly

def _random_parts(rng, frames: int) -> list:
    """RowParts.parts of one chunk: disjoint frame sets per message (some unsorted, one
    empty), a few random channels each, NaN among the values."""
    from gtrac_id.bus.channels import CANONICAL_CHANNELS

    carried = rng.permutation(frames)[: int(rng.integers(frames // 2, frames))]
    parts = []
    for i, sel in enumerate(np.split(carried, np.sort(rng.integers(0, carried.size, 6)))):
        fi = (np.sort(sel) if i % 2 else sel).astype(np.int64)
        chans = rng.choice(len(CANONICAL_CHANNELS), int(rng.integers(1, 6)), replace=False)
        values = {CANONICAL_CHANNELS[c]: np.where(rng.random(fi.size) < 0.1, np.nan, rng.normal(size=fi.size))
                  for c in chans}
        parts.append((rng.normal(size=fi.size), 61000 + i, rng.integers(0, 256, fi.size).astype(np.uint8), fi,
                      values))
    return parts


@needs_ext
@pytest.mark.parametrize("seed", range(6))
def test_row_assembly_kernel_equals_numpy(seed):
    """RowParts.build: the compiled assembly writes every cell (a reused buffer full of
    another chunk's values included) and gives the numpy assembly's rows bit for bit."""
    from gtrac_id.decoding.rows import RowParts
    from gtrac_id.decoding.table_writer import MatrixPool

    rng = np.random.default_rng(seed)
    frames = int(rng.integers(1, 700))
    pool = MatrixPool(slots=1)
    with _path(True):
        m, slot = pool.take(frames, fill=False)
        m[:] = 7.0  # what an earlier chunk left in the buffer
        pool.release(slot)
        parts = _random_parts(rng, frames)
        a = RowParts(parts, frames, pool).build()
    with _path(False):
        b = RowParts(parts, frames, MatrixPool()).build()
    assert len(a) == len(b) == sum(len(p[0]) for p in parts)
    assert a.carried == b.carried
    for name in ("time_s", "pgn", "source_address"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.matrix.view(np.uint64), b.matrix.view(np.uint64))
    # the numpy path after the kernel's use of the same buffer: NaN-filled again
    with _path(False):
        pool.release(a.buffer)
        c = RowParts(parts, frames, pool).build()
    assert np.array_equal(c.matrix.view(np.uint64), b.matrix.view(np.uint64))


@needs_ext
def test_row_assembly_kernel_refuses_bad_arguments():
    ext = kernels._ext
    n = 4
    t, sa, fi = np.zeros(n), np.zeros(n, np.uint8), np.arange(n, dtype=np.int64)
    out = (np.empty(n), np.empty(n, np.uint32), np.empty(n, np.uint8), np.empty(3 * n))

    def part(fi=fi, cis=np.array([1]), values=(np.zeros(n),)):
        return (t, 61444, sa, fi, cis, values)

    assert ext.assemble_rows(n, (part(),), *out, n) == n
    with pytest.raises(IndexError):  # a frame index beyond the chunk
        ext.assemble_rows(n, (part(fi=np.arange(1, n + 1, dtype=np.int64)),), *out, n)
    with pytest.raises(ValueError):  # a channel the matrix does not have
        ext.assemble_rows(n, (part(cis=np.array([3])),), *out, n)
    with pytest.raises(ValueError):  # one value array for two channel indices
        ext.assemble_rows(n, (part(cis=np.array([0, 1])),), *out, n)
    with pytest.raises(ValueError):  # more rows than the outputs hold
        ext.assemble_rows(n, (part(),), np.empty(2), out[1], out[2], out[3], n)
    with pytest.raises(ValueError):  # values shorter than the samples
        ext.assemble_rows(n, (part(values=(np.zeros(2),)),), *out, n)
    with pytest.raises(TypeError):
        ext.assemble_rows(n, ((t, 61444),), *out, n)
