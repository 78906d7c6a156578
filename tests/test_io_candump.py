"""candump reader/writer: accounting rules, fast path vs per-line path, real logs."""

from __future__ import annotations

import collections
import gzip

import can
import numpy as np
import pytest

from gtrac_id.can.frames import (
    FLAG_ERROR,
    FLAG_EXTENDED,
    FLAG_FD,
    FLAG_REMOTE,
    concat_chunks,
)
from gtrac_id.can.io import read_log, write_log
from gtrac_id.can.io.candump import parse_line, read_candump


def _read(path, **kw):
    chunks = list(read_candump(path, **kw))
    for c in chunks:
        assert c.records == len(c) + c.malformed
    return concat_chunks(chunks), chunks


def _pgn(can_id: int) -> int:
    pf = (can_id >> 16) & 0xFF
    return (can_id >> 8) & (0x3FFFF if pf >= 240 else 0x3FF00)


SAMPLE3_PGNS = {59904: 2, 60928: 2, 65306: 17, 65359: 174, 65379: 17, 65384: 17, 126208: 56,
                126720: 160, 127237: 276, 127245: 522, 127250: 175, 127251: 175, 127257: 175,
                128259: 34, 128267: 17, 128275: 51, 129025: 165, 129026: 66, 129038: 20,
                129039: 36, 129793: 12, 129794: 11, 130306: 18, 130311: 34, 130916: 34,
                130919: 102}


def test_canboat_sample3(shared_data):
    c, _ = _read(shared_data / "canboat" / "candumpSample3.txt")
    assert len(c) == 2368 and c.records == 2368 and c.malformed == 0
    assert c.channels == ("slcan0",)
    assert collections.Counter(_pgn(int(i)) for i in c.can_id) == SAMPLE3_PGNS
    assert c.timestamp_s[0] == 1502984866.421964
    assert c.timestamp_s[-1] == 1502984883.826292
    assert (np.diff(c.timestamp_s) > 0).all()
    assert collections.Counter(c.dlc.tolist()) == {8: 2366, 3: 2}
    i = int(np.flatnonzero(c.can_id == 0x09F8012B)[0])
    assert c.data[i].tobytes().hex().upper() == "F12B6B1B8E5E36FF"


@pytest.mark.parametrize("name,frames", [("transmission3withOffSeat", 9284),
                                         ("noStartInGear1", 3371),
                                         ("ignitionOffTurnLights", 41)])
def test_tractorhacking_candump(shared_data, name, frames):
    c, _ = _read(shared_data / "tractorhacking" / f"{name}.candump.log")
    assert len(c) == frames and c.malformed == 0
    assert (c.flags == FLAG_EXTENDED).all()
    assert c.timestamp_s[0] == 0.0


def test_small_blocks_and_chunks_match(shared_data):
    p = shared_data / "canboat" / "candumpSample3.txt"
    ref, _ = _read(p)
    for block, step in ((17, 5), (100, 64), (4096, 1000)):
        c, chunks = _read(p, block_bytes=block, chunk_frames=step)
        assert max(len(x) for x in chunks) <= step
        assert len(c) == len(ref) and c.records == ref.records
        assert (c.can_id == ref.can_id).all() and (c.data == ref.data).all()
        assert (c.timestamp_s == ref.timestamp_s).all()


HAND = b"""# a comment
   # an indented comment

(1502984866.421964) can0 09F112CC#FF725AFF7FFF7FFD
(1502984866.421965) can0 09F112CC#FF725AFF7FFF7FF\r
(1502984866.421966) can0 09F112CC#FF725AFF7FFF7FFD00\r
(1502984866.421967) can0 09F112CC#FF725AFF7FFF7FGD
(1502984866.421968) can1 123#R
(1502984866.421969) can1 123#R5
(1502984866.421970) can0 20000080#0000000000000000
(1502984866.421971) can0 123##1112233445566778899AABBCC
(1502984866.421972) can0 123##311223344556677889
garbage line here
(1502984866.421973) 18FEF100#0102
can0 18FEF100#0102
18FEF100#0102
(1502984866.421974) can0 18FEF100#0102 R
(2026-12-14 01:25:31.500000) vcan0 7FF#
(1502984866.421975) can0 800#00
(1502984866.421976) can0 40000000#00
(1502984866.421977) can0 09F112CC#FF725AFF
(1502984866.421978) can0 09F112CC#FF72"""


def test_hand_written_accounting(tmp_path):
    p = tmp_path / "hand.log"
    p.write_bytes(HAND)
    c, _ = _read(p)
    # 3 comment/blank lines are not records; 19 records, two of them without a timestamp
    assert c.records == 19
    reasons = [r for _, r in c.malformed_examples]
    assert c.malformed == 10, c.malformed_examples
    assert len(c) == 9
    assert np.isfinite(c.timestamp_s).all()
    kinds = [(int(i), int(f), int(d)) for i, f, d in zip(c.can_id, c.flags, c.dlc)]
    assert kinds[0] == (0x09F112CC, FLAG_EXTENDED, 8)
    assert kinds[1] == (0x123, FLAG_REMOTE, 0)
    assert kinds[2] == (0x123, FLAG_REMOTE, 5)
    assert kinds[3] == (0x80, FLAG_ERROR, 8)
    assert kinds[4] == (0x123, FLAG_FD, 12)
    assert c.data.shape[1] == 64
    assert c.data[4, :13].tobytes().hex() == "112233445566778899aabbcc00"
    assert kinds[5:7] == [(0x18FEF100, FLAG_EXTENDED, 2)] * 2
    assert kinds[7] == (0x7FF, 0, 0)
    assert c.timestamp_s[7] == pytest.approx(1797211531.5)
    assert kinds[8] == (0x09F112CC, FLAG_EXTENDED, 4)
    names = list(c.channel_names())
    assert names[:3] == ["can0", "can1", "can1"] and names[5] == "" and names[6] == "can0"
    assert names[7] == "vcan0"
    assert "odd number of data hex digits" in reasons
    assert "more than 8 data bytes for classic CAN" in reasons
    assert "bad hex in data" in reasons or "not a candump record" in reasons


#: Lines whose time is missing or not a valid timestamp, with the reason parse_line gives.
BAD_TIMES = [
    (b"can0 18FEF100#0102", "no timestamp"),
    (b"18FEF100#0102", "no timestamp"),
    (b"(inf) can0 18FEF100#0102", "timestamp is not finite"),
    (b"(-inf) can0 18FEF100#0102", "timestamp is not finite"),
    (b"(nan) can0 18FEF100#0102", "timestamp is not finite"),
    (b"(NaN) 18FEF100#0102", "timestamp is not finite"),
    (b"(1e400) can0 18FEF100#0102", "timestamp is not finite"),
    (b"(" + b"9" * 400 + b".000000) can0 18FEF100#0102", "timestamp is not finite"),
    (b"(1e300) can0 18FEF100#0102", "timestamp out of range (years 1 to 9999)"),
    (b"(253402300801.000000) can0 18FEF100#0102", "timestamp out of range (years 1 to 9999)"),
    (b"(-62135596801.0) can0 18FEF100#0102", "timestamp out of range (years 1 to 9999)"),
    (b"(10000-01-01 00:00:00.000000) can0 18FEF100#0102", "timestamp out of range (years 1 to 9999)"),
    (b"(9999-12-31 23:59:59.000000-01:00) can0 18FEF100#0102", "timestamp out of range (years 1 to 9999)"),
    (b"(0001-01-01 00:30:00+01:00) can0 18FEF100#0102", "timestamp out of range (years 1 to 9999)"),
    (b"(2026-13-01 00:00:00) can0 18FEF100#0102", "bad timestamp"),
]


@pytest.mark.parametrize("line,reason", BAD_TIMES)
def test_a_record_without_a_valid_time_is_malformed(line, reason):
    assert parse_line(line) == reason


def test_times_at_the_ends_of_the_range_are_frames():
    for line, t in ((b"(253402300800.000000) can0 18FEF100#0102", 253402300800.0),
                    (b"(9999-12-31 23:59:59.999999) can0 18FEF100#0102", 253402300800.0),
                    (b"(-62135596800.000000) can0 18FEF100#0102", -62135596800.0),
                    (b"(0001-01-01 00:00:00) can0 18FEF100#0102", -62135596800.0),
                    (b"(9999-12-31 23:59:59+00:00) can0 18FEF100#0102", 253402300799.0)):
        r = parse_line(line)
        assert not isinstance(r, str) and r[0] == t, line


def test_bad_times_in_a_log_are_counted_and_never_frames(tmp_path):
    good = b"(1700000000.000000) can0 18FEF100#0102030405060708"
    lines = []
    for i, (line, _) in enumerate(BAD_TIMES):
        lines += [good.replace(b"00.0", b"%02d.0" % i, 1), line]
    p = tmp_path / "t.log"
    p.write_bytes(b"\n".join(lines) + b"\n")
    for kw in ({}, dict(chunk_frames=3, block_bytes=64)):
        c, _ = _read(p, **kw)
        assert (c.records, len(c), c.malformed) == (2 * len(BAD_TIMES), len(BAD_TIMES), len(BAD_TIMES))
        assert np.isfinite(c.timestamp_s).all()
        assert (c.timestamp_s == 1700000000 + np.arange(len(BAD_TIMES))).all()


def test_decode_of_bad_times_is_one_clean_summary(tmp_path):
    from gtrac_id.decoding.pipeline import decode_to_file

    p = tmp_path / "t.log"
    p.write_bytes(b"(inf) can0 0CF00400#FFFFFF6019FFFFFF\n(1e400) can0 0CF00400#FFFFFF6019FFFFFF\n"
                  b"(nan) can0 0CF00400#FFFFFF6019FFFFFF\n(1.000000) can0 0CF00400#FFFFFF6019FFFFFF\n"
                  b"can0 0CF00400#FFFFFF6019FFFFFF\n")
    s = decode_to_file(p, tmp_path / "t.parquet")
    assert (s["records"], s["frames"], s["malformed_records"], s["decoded_frames"]) == (5, 1, 4, 1)
    assert s["time_span_s"] == {"start": 1.0, "end": 1.0, "duration": 0.0}


def test_times_up_to_9999_decode_everywhere(tmp_path, capsys):
    """Valid times past 2262 (beyond int64 nanoseconds): parquet's ``time`` is null there,
    MCAP's log time is 0, and a grid that would span centuries is one line naming the log."""
    import pyarrow.parquet as pq

    from gtrac_id.cli import main

    p = tmp_path / "late.log"
    p.write_bytes(b"(1700000000.000000) can0 0CF00400#FFFFFF6019FFFFFF\n"
                  b"(253402300799.000000) can0 0CF00400#FFFFFF6019FFFFFF\n")
    assert main(["decode", str(p), "-o", str(tmp_path / "o.parquet"), "-q"]) == 0
    t = pq.read_table(tmp_path / "o.parquet")
    assert t.column("time_s").to_pylist() == [1700000000.0, 253402300799.0]
    assert t.column("time").null_count == 1 and t.column("time")[0].value == 1700000000 * 10**9
    assert main(["decode", str(p), "-o", str(tmp_path / "o.mcap"), "-q"]) == 0
    capsys.readouterr()
    assert main(["decode", str(p), "-o", str(tmp_path / "r.parquet"), "--rate", "10", "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: {p}: --rate 10 Hz: the samples span")


def test_truncated_last_line_is_malformed(tmp_path):
    p = tmp_path / "t.log"
    p.write_bytes(b"(1.000000) can0 18FEF100#0102030405060708\n"
                  b"(1.100000) can0 18FEF100#01020304")
    c, _ = _read(p)
    assert c.records == 2 and len(c) == 1 and c.malformed == 1
    assert c.malformed_examples[0][1] == "truncated last line"
    # the same line with a newline is a (shorter) frame
    p.write_bytes(p.read_bytes() + b"\n")
    c, _ = _read(p)
    assert len(c) == 2 and c.malformed == 0


def test_no_final_newline_complete_line(tmp_path):
    p = tmp_path / "t.log"
    p.write_bytes(b"(1.000000) can0 18FEF100#0102\n(1.100000) can0 18FEF100#0102")
    c, _ = _read(p)
    assert len(c) == 2 and c.malformed == 0


def test_fd_payload(tmp_path):
    p = tmp_path / "fd.log"
    payload = bytes(range(64))
    p.write_bytes(b"(1.000000) can0 12345678##1" + payload.hex().encode() + b"\n")
    c, _ = _read(p)
    assert len(c) == 1 and c.flags[0] == FLAG_EXTENDED | FLAG_FD and c.dlc[0] == 64
    assert c.data[0].tobytes() == payload


def test_matches_python_can(tmp_path):
    rng = np.random.default_rng(5)
    p = tmp_path / "pc.log"
    w = can.CanutilsLogWriter(str(p), channel="can0")
    t = 1700000000.0
    msgs = []
    for i in range(3000):
        t += 0.000713
        if i % 7 == 0:
            m = can.Message(timestamp=t, arbitration_id=int(rng.integers(0, 0x7FF)),
                            is_extended_id=False, data=rng.bytes(int(rng.integers(0, 9))))
        else:
            m = can.Message(timestamp=t, arbitration_id=int(rng.integers(0, 0x1FFFFFFF)),
                            data=rng.bytes(8))
        w.on_message_received(m)
        msgs.append(m)
    w.stop()
    ref = list(can.CanutilsLogReader(str(p)))
    c, _ = _read(p)
    assert len(c) == len(ref) == 3000
    for i, m in enumerate(ref):
        assert c.timestamp_s[i] == m.timestamp
        assert c.can_id[i] == m.arbitration_id
        assert bool(c.flags[i] & FLAG_EXTENDED) == m.is_extended_id
        assert c.data[i, : c.dlc[i]].tobytes() == bytes(m.data)


def test_writer_roundtrip_and_gzip(tmp_path, shared_data):
    src = shared_data / "canboat" / "candumpSample3.txt"
    a, _ = _read(src)
    for name in ("out.log", "out.log.gz"):
        p = tmp_path / name
        assert write_log(p, read_log(src)) == 2368
        b = concat_chunks(read_log(p))
        assert len(b) == 2368 and b.malformed == 0
        assert (b.timestamp_s == a.timestamp_s).all() and (b.can_id == a.can_id).all()
        assert (b.data == a.data).all() and b.channels == a.channels
    assert gzip.open(tmp_path / "out.log.gz").readline() == \
        b"(1502984866.421964) slcan0 09F112CC#FF725AFF7FFF7FFD\n"


def test_writer_all_kinds(tmp_path):
    p = tmp_path / "hand.log"
    p.write_bytes(HAND)
    a, _ = _read(p)
    q = tmp_path / "again.log"
    write_log(q, a)
    b, _ = _read(q)
    assert len(b) == len(a) and b.malformed == 0
    assert (b.can_id == a.can_id).all() and (b.flags == a.flags).all()
    assert (b.dlc == a.dlc).all() and (b.data == a.data).all()


def test_gzip_truncated(tmp_path, shared_data):
    raw = gzip.compress((shared_data / "canboat" / "candumpSample3.txt").read_bytes())
    p = tmp_path / "cut.log.gz"
    p.write_bytes(raw[: len(raw) // 2])
    chunks = list(read_log(p))
    c = concat_chunks(chunks)
    assert 0 < len(c) < 2368
    assert chunks[-1].stopped and "compressed stream" in chunks[-1].stopped


def test_parse_line_shapes():
    assert parse_line(b"") is None and parse_line(b"  # x") is None
    assert isinstance(parse_line(b"(1.0) can0 123#1"), str)
    assert parse_line(b"(1.0) can0 123#11")[2] == 0x123


@pytest.mark.parametrize("rel", ["canboat/candumpSample3.txt",
                                 "tractorhacking/noStartInGear1.candump.log"])
def test_writer_is_byte_exact(tmp_path, shared_data, rel):
    src = (shared_data / rel).read_bytes()
    frames = b"".join(ln.rstrip(b"\r") + b"\n" for ln in src.splitlines() if ln.startswith(b"("))
    p = tmp_path / "w.log"
    write_log(p, read_log(shared_data / rel, chunk_frames=1000))
    assert p.read_bytes() == frames
