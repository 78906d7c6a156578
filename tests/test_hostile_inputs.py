"""Work bounded by the input's information (issue 18, section 4): hostile logs made in the
test (tests/hostile_logs.py) end in one line naming the file and the problem, the frames
before the problem decoded and counted, no traceback, and peak memory within
:data:`MEMORY_MARGIN_MIB` of a normal decode measured in the same test.

Time is not asserted (tests must not depend on the machine's speed); the work is: how many
bytes were inflated before reading stopped, how many records were read.  The 1 GiB lines
(plain and gzipped) run with ``GTRAC_ID_SLOW_TESTS=1``.
"""

from __future__ import annotations

import json
import os

import pytest

import hostile_logs as hl
from gtrac_id.can.io import read_log
from gtrac_id.can.io._common import (
    INFLATE_RATIO_FLOOR_BYTES,
    LONG_LINE,
    MAX_INFLATE_RATIO,
    MAX_RECORD_BYTES,
    TextLines,
)
from gtrac_id.can.io.blf import BLF_MAX_CONTAINER_BYTES
from gtrac_id.cli import main

#: A hostile decode may take at most this much more memory than a normal one, MiB: the
#: issue's decode-memory figure.
MEMORY_MARGIN_MIB = 60

GOOD = 1000  # good frames of each file

slow = pytest.mark.skipif(os.environ.get("GTRAC_ID_SLOW_TESTS") != "1",
                          reason="a 1 GiB line takes seconds: set GTRAC_ID_SLOW_TESTS=1")


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    """Peak memory of a normal decode of a small log, per format (MiB), measured once."""
    d = tmp_path_factory.mktemp("baseline")
    peaks = {}
    for name in ("good.log", "good.blf"):
        log = hl.good_log(d / name, GOOD)
        m = hl.run_measured("decode", str(log), "-q", "-o", str(d / f"{name}.parquet"), report=d / "report")
        assert m.status == 0, m.stderr
        peaks[name.split(".")[1]] = m.peak_mib
    return peaks


def _decode(log, tmp_path, *extra):
    """Decode ``log`` in a fresh process: (Measured, the summary JSON)."""
    summary = tmp_path / "summary.json"
    m = hl.run_measured("decode", str(log), "-q", "-o", str(tmp_path / "out.parquet"),
                        "--summary-json", str(summary), *extra, report=tmp_path / "report")
    assert "Traceback" not in m.stderr
    return m, json.loads(summary.read_text())


def _one_warning(m, log, *words):
    """The decode ended well with one line: ``warning: LOG: stopped ...`` holding ``words``."""
    assert m.status == 0, m.stderr
    assert m.stderr.count("\n") == 1 and m.stderr.startswith(f"warning: {log}: "), m.stderr
    assert m.stderr.rstrip().endswith("; decoded what it holds")
    for w in words:
        assert w in m.stderr, (w, m.stderr)


def _within(m, baseline_mib):
    assert m.peak_mib <= baseline_mib + MEMORY_MARGIN_MIB, (m.peak_mib, baseline_mib)


# -- text logs: one record at most MAX_RECORD_BYTES -------------------------------------

@pytest.mark.parametrize("block", [16, 1000, MAX_RECORD_BYTES, 1 << 20])
def test_text_lines_cut_at_the_record_cap(tmp_path, block):
    """Lines at the cap (LF, CR LF, none at the end) are kept; one byte more is LONG_LINE."""
    cap = MAX_RECORD_BYTES
    lines = [b"a\n", b"x" * cap + b"\n", b"y" * cap + b"\r\n", b"z" * (cap + 1) + b"\n",
             b"w" * (cap + 1) + b"\r\n", b"b\n", b"v" * (3 * cap) + b"\n", b"c\r\n"]
    for last in (b"e" * cap, b"e" * (cap + 1), b"e" * cap + b"\r"):
        p = tmp_path / "t.txt"
        p.write_bytes(b"".join(lines) + last)
        with open(p, "rb") as f:
            got = list(TextLines(f, block_bytes=block))
        want = [x.decode("latin-1") for x in lines]
        want[3] = want[4] = want[6] = LONG_LINE
        want.append(last.decode("latin-1") if len(last.rstrip(b"\r")) <= cap else LONG_LINE)
        assert len(got) == len(want) and all(g == w for g, w in zip(got, want))
        assert all(g is LONG_LINE for g, w in zip(got, want) if w is LONG_LINE)


@pytest.mark.parametrize("suffix", [".log", ".asc", ".trc", ".csv", ".log.gz", ".asc.gz"])
def test_long_lines_among_good_ones_are_malformed_records(tmp_path, suffix):
    """Lines of the cap plus one, ten times it and 8 MiB (blanks, a comment, digits) amid a
    log's records: each one malformed record, every good frame decoded."""
    log = hl.good_log(tmp_path / f"good{suffix}", GOOD)
    text = read_bytes(log).splitlines(keepends=True)
    long_lines = [b" " * (MAX_RECORD_BYTES + 1) + b"\n", b"// " + b"x" * (10 * MAX_RECORD_BYTES) + b"\n",
                  b"1" * (8 << 20) + b"\r\n"]
    mid = len(text) // 2
    text[mid:mid] = long_lines
    bad = tmp_path / f"bad{suffix}"
    write_bytes(bad, b"".join(text))
    chunks = list(read_log(bad))
    assert sum(len(c) for c in chunks) == GOOD
    assert sum(c.malformed for c in chunks) == len(long_lines)
    assert not any(c.stopped for c in chunks)
    summary = tmp_path / "s.json"
    assert main(["decode", str(bad), "-q", "-o", str(tmp_path / "o.parquet"), "--summary-json", str(summary)]) == 0
    s = json.loads(summary.read_text())
    good = json.loads(_summary_of(log, tmp_path))
    assert (s["frames"], s["decoded_frames"]) == (good["frames"], good["decoded_frames"]) == (GOOD, GOOD)
    assert s["malformed_records"] == good["malformed_records"] + len(long_lines)
    assert s["records"] == good["records"] + len(long_lines)


def read_bytes(path):
    import gzip

    data = path.read_bytes()
    return gzip.decompress(data) if path.name.endswith(".gz") else data


def write_bytes(path, data):
    import gzip

    path.write_bytes(gzip.compress(data) if path.name.endswith(".gz") else data)


def _summary_of(log, tmp_path):
    summary = tmp_path / "good.json"
    assert main(["decode", str(log), "-q", "-o", str(tmp_path / "g.parquet"), "--summary-json", str(summary)]) == 0
    return summary.read_text()


@pytest.mark.parametrize("line_mib", [256, pytest.param(1024, marks=slow)])
def test_a_giant_line_is_one_malformed_record(tmp_path, baseline, line_mib):
    """A plain candump with a line of ``line_mib`` MiB (a sparse file: no disk used) between
    good frames."""
    good = hl.good_candump(GOOD)
    log = hl.sparse_text(tmp_path / "giant.log", good, line_mib << 20, b"\n" + hl.good_candump(GOOD, 1700001000))
    m, s = _decode(log, tmp_path)
    assert m.status == 0 and m.stderr == ""
    assert (s["frames"], s["malformed_records"], s["records"]) == (2 * GOOD, 1, 2 * GOOD + 1)
    _within(m, baseline["log"])


@pytest.mark.parametrize("suffix", [".log", ".asc"])
def test_an_endless_line_without_newline(tmp_path, baseline, suffix):
    """256 MiB that never end their line, after good records: one malformed record."""
    good = read_bytes(hl.good_log(tmp_path / f"good{suffix}", GOOD))
    log = hl.sparse_text(tmp_path / f"endless{suffix}", good, 256 << 20, b"x")
    m, s = _decode(log, tmp_path)
    assert m.status == 0 and m.stderr == ""
    assert (s["frames"], s["malformed_records"]) == (GOOD, 1)
    _within(m, baseline["log"])


# -- gzip: inflated at most MAX_INFLATE_RATIO times the compressed bytes ---------------------

def _inflated_mib(stderr: str) -> int:
    return int(stderr.split("stopped after ")[1].split(" MiB")[0])


@pytest.mark.parametrize("line_mib", [128, pytest.param(1024, marks=slow)])
def test_gzip_long_line_stops_at_the_ratio(tmp_path, baseline, line_mib):
    """A gzipped candump whose middle line is ``line_mib`` MiB of '0' (1000 times smaller
    compressed): reading stops once 250 times the compressed bytes are out."""
    log = hl.gzip_long_line(tmp_path / "line.log.gz", line_mib << 20, GOOD)
    m, s = _decode(log, tmp_path)
    _one_warning(m, log, "stopped after", f"over {MAX_INFLATE_RATIO} times its compressed size",
                 "decompression bomb", "gunzip it")
    # the work: the floor plus at most one piece (256 KiB in, 1 MiB out)
    assert INFLATE_RATIO_FLOOR_BYTES >> 20 <= _inflated_mib(m.stderr) <= (INFLATE_RATIO_FLOOR_BYTES >> 20) + 1
    assert (s["frames"], s["malformed_records"]) == (GOOD, 1)
    _within(m, baseline["log"])


def test_gzip_bomb_of_valid_lines(tmp_path, baseline):
    """128 MiB of one valid line repeated, gzipped 340 to 1: the frames up to the stop are
    decoded, then one line."""
    log = hl.gzip_bomb(tmp_path / "bomb.log.gz", 128 << 20, GOOD)
    m, s = _decode(log, tmp_path)
    _one_warning(m, log, "stopped after", "decompression bomb")
    inflated = (_inflated_mib(m.stderr) + 1) << 20
    line = len(hl.CANDUMP_LINE % (1700000100, 0))
    assert GOOD < s["frames"] <= GOOD + inflated // line and s["malformed_records"] <= 1
    assert s["frames"] == s["decoded_frames"]
    _within(m, baseline["log"])


# -- BLF: containers inflated in pieces, each at most BLF_MAX_CONTAINER_BYTES ------------------

CAN_OBJ = hl.CAN_OBJECT_BYTES


def test_blf_container_past_the_cap(tmp_path, baseline):
    """A container of valid CAN objects inflating to 4 times the cap: the frames of the
    containers before and of the container's first 16 MiB, then one line."""
    good = hl.good_log(tmp_path / "good.blf", GOOD)
    log = hl.blf_container_bomb(tmp_path / "bomb.blf", good, 4 * BLF_MAX_CONTAINER_BYTES)
    m, s = _decode(log, tmp_path)
    _one_warning(m, log, f"stopped at byte {good.stat().st_size}:",
                 f"a container inflating to over {BLF_MAX_CONTAINER_BYTES >> 20} MiB", "decompression bomb")
    assert s["frames"] == s["records"] == GOOD + BLF_MAX_CONTAINER_BYTES // CAN_OBJ
    _within(m, baseline["blf"])


def test_blf_containers_past_the_ratio(tmp_path, baseline):
    """Containers each under the cap, together inflating 1000 to 1: stopped by the whole
    file's ratio once the floor is out."""
    good = hl.good_log(tmp_path / "good.blf", GOOD)
    per = BLF_MAX_CONTAINER_BYTES - (1 << 20)
    count = 2 * INFLATE_RATIO_FLOOR_BYTES // per
    log = hl.blf_ratio_bomb(tmp_path / "ratio.blf", good, count, per)
    m, s = _decode(log, tmp_path)
    _one_warning(m, log, "stopped after", f"over {MAX_INFLATE_RATIO} times its compressed size", "(the container at byte")
    inflated = _inflated_mib(m.stderr)  # the work: the floor plus at most one piece of 1 MiB
    assert INFLATE_RATIO_FLOOR_BYTES >> 20 <= inflated <= (INFLATE_RATIO_FLOOR_BYTES >> 20) + 1
    assert GOOD < s["frames"] <= GOOD + ((inflated + 1) << 20) // CAN_OBJ
    _within(m, baseline["blf"])


def test_blf_huge_top_level_object(tmp_path):
    """A top-level object declaring 4 GiB: stopped before reading it, the frames before kept."""
    good = hl.good_log(tmp_path / "good.blf", GOOD)
    huge = hl.blf_container(b"x" * 64, 0)
    huge = huge[:8] + (0xFFFFFFF0).to_bytes(4, "little") + huge[12:]
    log = hl.blf_with(tmp_path / "huge.blf", good, huge)
    chunks = list(read_log(log))
    assert sum(len(c) for c in chunks) == GOOD
    assert chunks[-1].stopped == (f"stopped at byte {good.stat().st_size}: an object of {0xFFFFFFF0} bytes, "
                                  f"over the {BLF_MAX_CONTAINER_BYTES >> 20} MiB an object may hold")


def test_blf_huge_inner_object(tmp_path):
    """An object inside the container data declaring 4 GiB: stopped when it is seen, not
    after gathering the rest of the file to complete it."""
    good = hl.good_log(tmp_path / "good.blf", GOOD)
    inner = hl.can_object(0) * 10 + hl.can_object(0, size=0xFFFFFFF0) + hl.can_object(0) * 100_000
    container = hl.blf_container(hl.deflate_repeated(inner, len(inner)), len(inner))
    log = hl.blf_with(tmp_path / "inner.blf", good, container)
    chunks = list(read_log(log))
    assert sum(len(c) for c in chunks) == GOOD + 10
    assert chunks[-1].stopped == (f"stopped inside the container data: an object of {0xFFFFFFF0} bytes, "
                                  f"over the {BLF_MAX_CONTAINER_BYTES >> 20} MiB an object may hold")


def test_blf_stored_and_compressed_containers_read_in_pieces(tmp_path):
    """Containers of 3 MiB (stored and compressed) straddling objects: every frame, in order."""
    good = hl.good_log(tmp_path / "good.blf", 0)
    objs = b"".join(hl.can_object(i * 10_000_000) for i in range(3 * (1 << 20) // CAN_OBJ * 2))
    half = len(objs) // 2 + 7  # an object cut between the containers
    stored = hl.blf_container(objs[:half], half)
    stored = stored[:16] + (0).to_bytes(2, "little") + stored[18:]  # method 0: stored
    compressed = hl.blf_container(hl.deflate_repeated(objs[half:], len(objs) - half), len(objs) - half)
    log = hl.blf_with(tmp_path / "pieces.blf", good, stored, compressed)
    chunks = list(read_log(log))
    n = len(objs) // CAN_OBJ
    assert sum(len(c) for c in chunks) == n and not any(c.stopped for c in chunks)
    import numpy as np

    t = np.concatenate([c.timestamp_s for c in chunks])
    assert np.array_equal(np.diff(t) > 0, np.ones(n - 1, bool))


# -- --rate: at most MAX_GRID_RATE_HZ, the grid made and written in pieces -----------------

def test_rate_above_10_khz_is_one_usage_line(tmp_path, capsys):
    log = hl.good_log(tmp_path / "good.log", 10)
    for rate in ("1e6", "10000.5", "1e9"):
        assert main(["decode", str(log), "-q", "--rate", rate, "-o", str(tmp_path / "o.parquet")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("error: ") and "at most 10000 Hz" in err, err
        assert not (tmp_path / "o.parquet").exists()
    assert main(["decode", str(log), "-q", "--rate", "10000", "-o", str(tmp_path / "o.parquet")]) == 0


def test_grid_pieces_are_the_whole_grid():
    """resample_chunks gives resample's values, NaN for NaN, whatever the piece size."""
    import numpy as np

    from gtrac_id.bus.channels import resample, resample_chunks

    rng = np.random.default_rng(7)
    t = np.sort(rng.uniform(0, 20, 500))
    t = t[(t < 8) | (t > 11)]  # a gap
    samples = {"heading_deg": (t, rng.uniform(0, 360, t.size)),
               "speed_mps": (t[::3], np.where(rng.random(t[::3].size) < 0.1, np.nan, 1.0 + t[::3])),
               "yaw_rate_dps": (np.array([5.0]), np.array([2.0])),
               "ax_mps2": (np.empty(0), np.empty(0))}
    whole = resample(samples, 37.0)
    for rows in (1, 7, 100, 10_000):
        pieces = list(resample_chunks(samples, 37.0, chunk_rows=rows))
        assert all(len(p["time_s"]) <= rows for p in pieces)
        for name, column in whole.items():
            assert np.array_equal(np.concatenate([p[name] for p in pieces]), column, equal_nan=True), name
    empty = list(resample_chunks({"ax_mps2": (np.empty(0), np.empty(0))}, 10.0))
    assert len(empty) == 1 and empty[0]["time_s"].shape == (0,)


def test_a_long_grid_is_written_in_pieces(tmp_path):
    """Three frames 400 s apart at 10 kHz: 4 million rows (832 MB of columns if made whole)
    in the peak memory of a grid of two pieces (140,000 rows), plus the margin: the memory
    of the pieces is in both, so only a grid growing with the log could tell them apart."""
    import pyarrow.parquet as pq

    from gtrac_id.bus.channels import GRID_CHUNK_ROWS

    def log(name, span_s):
        lines = [hl.CANDUMP_LINE % (1700000000, 0), hl.CANDUMP_LINE % (1700000000, 10000),
                 hl.CANDUMP_LINE % (1700000000 + span_s, 0)]
        (tmp_path / name).write_bytes(b"".join(lines))
        return tmp_path / name

    small, long_ = log("short.log", 14), log("long.log", 400)
    base, _ = _decode(small, tmp_path, "--rate", "10000")
    m, s = _decode(long_, tmp_path, "--rate", "10000")
    assert base.status == m.status == 0 and m.stderr == ""
    meta = pq.ParquetFile(tmp_path / "out.parquet").metadata
    assert meta.num_rows == 400 * 10_000 + 1
    assert max(meta.row_group(i).num_rows for i in range(meta.num_row_groups)) == GRID_CHUNK_ROWS
    _within(m, base.peak_mib)
