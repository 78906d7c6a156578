"""ASC, BLF, TRC, CSV, MF4, MCAP readers against python-can; registry; errors."""

from __future__ import annotations

import collections
import gzip
import os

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
from gtrac_id.can.io import detect_format, read_log, write_log
from gtrac_id.errors import LogFormatError, UnreadableLogError


def messages(n=600, fd=True, seed=3, t0=1700000000.0):
    rng = np.random.default_rng(seed)
    t = t0
    out = []
    for i in range(n):
        t += 0.00073
        k = i % 40
        if fd and k == 7:
            m = can.Message(timestamp=t, arbitration_id=0x123, is_extended_id=False,
                            is_fd=True, data=rng.bytes(24), channel=1)
        elif k == 3:
            m = can.Message(timestamp=t, arbitration_id=int(rng.integers(0, 0x7FF)),
                            is_extended_id=False, data=rng.bytes(3), channel=0)
        elif k == 5:
            m = can.Message(timestamp=t, arbitration_id=0x100, is_extended_id=False,
                            is_remote_frame=True, dlc=4, channel=0)
        elif k == 9:
            m = can.Message(timestamp=t, is_error_frame=True, channel=0)
        else:
            m = can.Message(timestamp=t, arbitration_id=int(rng.integers(0, 0x1FFFFFFF)),
                            data=rng.bytes(8), channel=i % 2)
        out.append(m)
    return out


def write_pc(cls, path, msgs):
    w = cls(str(path))
    for m in msgs:
        w.on_message_received(m)
    w.stop()


def read_all(path, **kw):
    chunks = list(read_log(path, **kw))
    for c in chunks:
        assert c.records == len(c) + c.malformed + c.skipped_other_channel
    return concat_chunks(chunks), chunks


def assert_same(c, ref, ts_offset=0.0, exact_ts=True, channel_plus=1):
    assert len(c) == len(ref)
    names = c.channel_names()
    for i, m in enumerate(ref):
        f = int(c.flags[i])
        if exact_ts:
            assert c.timestamp_s[i] == m.timestamp - ts_offset, i
        else:
            assert c.timestamp_s[i] == pytest.approx(m.timestamp - ts_offset, abs=1e-6)
        assert bool(f & FLAG_ERROR) == m.is_error_frame
        assert bool(f & FLAG_REMOTE) == m.is_remote_frame
        assert bool(f & FLAG_FD) == m.is_fd
        if not m.is_error_frame:
            assert bool(f & FLAG_EXTENDED) == m.is_extended_id
            assert int(c.can_id[i]) == m.arbitration_id
        if m.is_remote_frame:
            assert int(c.dlc[i]) == m.dlc
        else:
            assert c.data[i, : c.dlc[i]].tobytes() == bytes(m.data)
            assert not c.data[i, c.dlc[i]:].any()
        if m.channel is not None and channel_plus is not None:
            assert names[i] == str(m.channel + channel_plus)


# -- BLF --------------------------------------------------------------------

def test_blf_matches_python_can(tmp_path):
    p = tmp_path / "a.blf"
    write_pc(can.BLFWriter, p, messages(3000))
    ref = list(can.BLFReader(str(p)))
    c, chunks = read_all(p, chunk_frames=700)
    assert max(len(x) for x in chunks) <= 700
    assert c.records == 3000 and c.malformed == 0 and c.stopped is None
    assert_same(c, ref)


def test_blf_uniform_and_ns_timestamps(tmp_path):
    p = tmp_path / "u.blf"
    msgs = [can.Message(timestamp=1.6e9 + i * 1e-4, arbitration_id=0x18FEF100 + i % 7,
                        data=bytes([i % 256] * 8), channel=0) for i in range(20000)]
    write_pc(can.BLFWriter, p, msgs)
    ref = list(can.BLFReader(str(p)))
    c, _ = read_all(p)
    assert_same(c, ref)


def test_blf_truncated_and_damaged(tmp_path):
    p = tmp_path / "a.blf"
    write_pc(can.BLFWriter, p, messages(20000, fd=False))
    raw = p.read_bytes()
    for cut in (len(raw) // 2, len(raw) - 7, 200, 150):
        q = tmp_path / f"cut{cut}.blf"
        q.write_bytes(raw[:cut])
        c, chunks = read_all(q)
        assert chunks[-1].stopped and "stopped at byte" in chunks[-1].stopped
        ref = []
        reader = can.BLFReader(str(q))
        try:  # python-can reads what it can too, then may raise
            for m in reader:
                ref.append(m)
        except Exception:  # noqa: BLE001
            pass
        finally:
            reader.stop()  # its file stays open after an exception
        assert len(c) == len(ref)
    bad = bytearray(raw)
    bad[len(raw) // 2: len(raw) // 2 + 64] = b"\x00" * 64  # inside a zlib stream
    q = tmp_path / "bad.blf"
    q.write_bytes(bytes(bad))
    c, chunks = read_all(q)
    assert chunks[-1].stopped and 0 < len(c) < 20000


# -- ASC --------------------------------------------------------------------

def test_asc_matches_python_can(tmp_path):
    p = tmp_path / "a.asc"
    write_pc(can.ASCWriter, p, messages(2000))
    ref = list(can.ASCReader(str(p)))
    c, _ = read_all(p, chunk_frames=500)
    assert c.records == len(ref) == 2000
    assert_same(c, ref)


ASC_HAND = """date Mon Dec 14 01:25:31.000 pm 2026
base hex  timestamps absolute
internal events logged
// version 13.0.0
Begin Triggerblock Mon Dec 14 01:25:31.000 pm 2026
   0.000000 Start of measurement
   0.001000 1  18FEF100x       Rx   d 8 01 02 03 04 05 06 07 08  Length = 0 BitCount = 0 ID = 419361024x
   0.002000 2  123             Tx   d 3 AA BB CC
   0.003000 1  ErrorFrame
   0.004000 1  100             Rx   r 4
   0.005000 CANFD   1 Rx        7ff                                   1 0 9 12 00 01 02 03 04 05 06 07 08 09 0a 0b        0    0   3000        0        0        0        0        0
   0.006000 1  18FEF100x       Rx   d 8 01 02 03
   0.007000 1  18FEF100x       Rx   d 8 01 02 03 04 05 06 07 XY
   0.008000 1  Statistic: D 0 R 0 XD 0 XR 0 E 0 O 0 B 0.00%
   0.009000 1  18FEF100x       Rx   d 2 0102 03
End TriggerBlock
"""


def test_asc_hand_written(tmp_path):
    p = tmp_path / "h.asc"
    p.write_text(ASC_HAND.replace("\n", "\r\n"))
    c, _ = read_all(p)
    assert c.records == 8 and len(c) == 5 and c.malformed == 3
    assert int(c.can_id[0]) == 0x18FEF100 and c.flags[0] == FLAG_EXTENDED
    assert c.channel_names().tolist() == ["1", "2", "1", "1", "1"]
    assert c.flags[2] == FLAG_ERROR and c.flags[3] == FLAG_REMOTE and c.dlc[3] == 4
    assert c.flags[4] == FLAG_FD and c.dlc[4] == 12 and c.data[4, 11] == 0x0B
    assert c.timestamp_s.tolist() == [0.001, 0.002, 0.003, 0.004, 0.005]
    assert detect_format(p) == "asc"


def test_asc_decimal_and_relative(tmp_path):
    p = tmp_path / "d.asc"
    p.write_text("base dec  timestamps relative\n"
                 "   0.500000 1  256             Rx   d 2 1 255\n"
                 "   0.250000 1  256             Rx   d 2 16 32\n")
    c, _ = read_all(p)
    assert c.can_id.tolist() == [256, 256]
    assert c.data[0, :2].tolist() == [1, 255]
    assert c.timestamp_s.tolist() == [0.5, 0.75]


def test_asc_classic_dlc_above_8_reads_as_python_can(tmp_path):
    """A classic line whose DLC is above 8 with that many bytes (python-can's ASCWriter
    writes ``d c`` and 12 bytes for a 12-byte message, ``d 40`` for 64) is a frame of its
    first 8 bytes, as python-can's ASCReader reads it; fewer than 8 bytes stays malformed."""
    p = tmp_path / "w.asc"
    sizes = (8, 12, 9, 15, 64)
    write_pc(can.ASCWriter, p, [can.Message(timestamp=1.0 + i, arbitration_id=0x18FEF100,
                                            data=bytes(range(1, n + 1)), check=False)
                                for i, n in enumerate(sizes)])
    with open(p, encoding="ascii") as f:
        text = f.read()
    assert " d c 01 02" in text and " d 40 01 02" in text
    text = text.replace("End TriggerBlock", "   5.000000 1  18FEF100x       Rx   d 12 "
                        + " ".join(f"{b:02X}" for b in range(1, 13)) + "\n"
                        "   6.000000 1  18FEF100x       Rx   d 9 01 02 03\n"
                        "   7.000000 1  18FEF100x       Rx   d 1G 01 02 03 04 05 06 07 08\n"
                        "End TriggerBlock")
    p.write_text(text)
    ref = []
    with can.ASCReader(str(p)) as reader, pytest.raises(ValueError, match="1G"):
        for m in reader:  # python-can rejects the DLC "1G"
            ref.append(m)
    c, _ = read_all(p)
    assert (c.records, len(c), c.malformed) == (8, 6, 2), c.malformed_examples
    # python-can: dlc2len of the DLC, 8 bytes kept; and a 3-byte frame we count as malformed
    assert [m.dlc for m in ref] == [8, 24, 12, 64, 64, 64, 12] and len(ref[-1].data) == 3
    ref = ref[:6]
    assert c.dlc.tolist() == [8] * 6 and c.flags.tolist() == [FLAG_EXTENDED] * 6
    for i in range(6):
        assert c.data[i].tobytes() == bytes(ref[i].data) == bytes(range(1, 9))
    assert c.timestamp_s.tolist() == [m.timestamp for m in ref[:6]]
    reasons = [r for _, r in c.malformed_examples]
    assert reasons == ["ASC frame line: 3 data bytes for a length of 8", "ASC frame line: bad number '1G'"]
    # decimal base: "d 12" is twelve bytes, and 8 of them are read
    q = tmp_path / "d.asc"
    q.write_text("base dec  timestamps absolute\ninternal events logged\n"
                 "   0.500000 1  256             Rx   d 12 1 2 3 4 5 6 7 8 9 10 11 12\n")
    c, _ = read_all(q)
    assert len(c) == 1 and c.dlc[0] == 8 and c.data[0].tolist() == list(range(1, 9))
    with can.ASCReader(str(q)) as reader:
        assert [bytes(m.data) for m in reader] == [bytes(range(1, 9))]


def test_text_readers_refuse_times_that_are_not_finite_or_past_9999(tmp_path):
    """ASC, TRC, python-can CSV and TractorHacking CSV: a record whose time is not finite
    or beyond years 1..9999 is malformed, the frames around it are read, all finite."""
    huge = "9" * 400 + ".000000"  # digits only: float() gives inf
    asc = ("date Mon Dec 14 01:25:31.000 pm 2026\nbase hex  timestamps absolute\n"
           "internal events logged\nBegin Triggerblock Mon Dec 14 01:25:31.000 pm 2026\n"
           "   0.001000 1  18FEF100x       Rx   d 2 01 02\n"
           f"   {huge} 1  18FEF100x       Rx   d 2 01 02\n"
           f"   {huge} 1  18FEF100x       Rx   d 9 01 02 03 04 05 06 07 08\n"
           "   300000000000.000000 1  18FEF100x       Rx   d 2 01 02\n"
           "   0.002000 1  18FEF100x       Rx   d 2 01 02\n"
           "End TriggerBlock\n")
    rel = ("base hex  timestamps relative\n"
           "   0.500000 1  100             Rx   d 1 01\n"
           "   253402300799.900000 1  100             Rx   d 1 02\n"  # valid alone, not summed
           "   0.250000 1  100             Rx   d 1 03\n")
    trc = (";$FILEVERSION=1.1\n;$STARTTIME=42176.7577227546\n"
           "     1)        48.6  Rx     09F11201  2  FF 50\n"
           "     2)         nan  Rx     09F11201  2  FF 50\n"
           "     3)         inf  Rx     09F11201  2  FF 50\n"
           "     4)       1e400  Rx     09F11201  2  FF 50\n"
           "     5)      1e300  Rx     09F11201  2  FF 50\n"
           "     6)        49.0  Rx     09F11201  2  FF 50\n")
    trc2 = (";$FILEVERSION=2.0\n;$COLUMNS=N,O,T,I,d,l,D\n"
            "      1        48.600 DT 09F11201 Rx 2  FF 50\n"
            "      2           NaN DT 09F11201 Rx 2  FF 50\n"
            "      3     -Infinity DT 09F11201 Rx 2  FF 50\n"
            "      4        49.000 DT 09F11201 Rx 2  FF 50\n")
    pcsv = ("timestamp,arbitration_id,extended,remote,error,dlc,data\n"
            "1700000000.0,0x00000123,0,0,0,1,AQ==\n"
            "nan,0x00000123,0,0,0,1,AQ==\n"
            "inf,0x00000123,0,0,0,1,AQ==\n"
            "1e400,0x00000123,0,0,0,1,AQ==\n"
            "1e300,0x00000123,0,0,0,1,AQ==\n"
            ",0x00000123,0,0,0,1,AQ==\n"
            "1700000001.0,0x00000123,0,0,0,1,AQ==\n")
    th = (",time,pgn,priority,source,destination,data,description\n"
          "0,0.0,65265,6,0,255,01 02 ,Unknown\n"
          "1,nan,65265,6,0,255,01 02 ,Unknown\n"
          "2,inf,65265,6,0,255,01 02 ,Unknown\n"
          "3,1e300,65265,6,0,255,01 02 ,Unknown\n"
          "4,5.0,65265,6,0,255,01 02 ,Unknown\n")
    cases = {"a.asc": (asc, [0.001, 0.002], 3), "r.asc": (rel, [0.5, 0.75], 1),
             "a.trc": (trc, [0.0486, 0.049], 4), "b.trc": (trc2, [0.0486, 0.049], 2),
             "p.csv": (pcsv, [1700000000.0, 1700000001.0], 5), "t.csv": (th, [0.0, 0.005], 3)}
    for name, (text, times, bad) in cases.items():
        p = tmp_path / name
        p.write_text(text)
        c, _ = read_all(p)
        assert (len(c), c.malformed) == (len(times), bad), (name, c.malformed_examples)
        assert c.timestamp_s.tolist() == pytest.approx(times), name
        reasons = {r.split(": ", 1)[1] for _, r in c.malformed_examples}
        assert reasons <= {"timestamp is not finite", "timestamp out of range (years 1 to 9999)",
                           "could not convert string to float: ''"}, (name, reasons)


def _blf_objects(raw: bytes) -> list[int]:
    """Where the CAN_MESSAGE objects of an uncompressed python-can BLF start."""
    out, at = [], raw.find(b"LOBJ", 144)
    while at >= 0:
        if int.from_bytes(raw[at + 12: at + 16], "little") in (1, 86):
            out.append(at)
        at = raw.find(b"LOBJ", at + 4)
    return out


@pytest.mark.parametrize("all_ten_us", [False, True])
def test_blf_time_past_9999_is_malformed(tmp_path, all_ten_us):
    """A 64-bit BLF offset in 10 us units reaches years past 9999: that object is
    malformed (on the strided path of one object layout and on the general one)."""
    p = tmp_path / "a.blf"
    w = can.BLFWriter(str(p), compression_level=0)
    for i in range(6):
        w.on_message_received(can.Message(timestamp=1700000000.0 + i, arbitration_id=0x18FEF100 + i,
                                          data=bytes([i] * 8), channel=0))
    w.stop()
    raw = bytearray(p.read_bytes())
    objs = _blf_objects(bytes(raw))
    assert len(objs) == 6
    for k, at in enumerate(objs):
        if all_ten_us or k == 2:  # flags 1: the offset counts 10 us
            stamp = int.from_bytes(raw[at + 24: at + 32], "little")
            raw[at + 16: at + 20] = (1).to_bytes(4, "little")
            raw[at + 24: at + 32] = (2**63 if k == 2 else stamp // 10_000).to_bytes(8, "little")
    p.write_bytes(bytes(raw))
    c, _ = read_all(p)
    assert (c.records, len(c), c.malformed) == (6, 5, 1), c.malformed_examples
    assert c.malformed_examples[0][1] == "BLF object: timestamp out of range (years 1 to 9999)"
    assert c.can_id.tolist() == [0x18FEF100 + i for i in (0, 1, 3, 4, 5)]
    assert c.timestamp_s == pytest.approx(1700000000.0 + np.array([0, 1, 3, 4, 5]), abs=1e-4)


def test_mf4_time_not_finite_is_malformed(tmp_path):
    p = tmp_path / "n.mf4"
    times = (1700000000.0, 1700000000.5, float("nan"), float("inf"), 1700000001.0)
    write_pc(can.MF4Writer, p, [can.Message(timestamp=t, arbitration_id=0x18FEF100, data=bytes(8))
                                for t in times])
    c, _ = read_all(p)
    assert (c.records, len(c), c.malformed) == (5, 3, 2)
    assert c.timestamp_s.tolist() == [1700000000.0, 1700000000.5, 1700000001.0]
    assert [r for _, r in c.malformed_examples] == ["CAN_DataFrame record: timestamp is not finite"] * 2


# -- TRC --------------------------------------------------------------------

TRC_PGNS = {59904: 14, 60928: 33, 61184: 141, 126720: 5627, 126996: 100, 127245: 777,
            127250: 777, 127258: 162, 127508: 783, 129025: 717, 129026: 287, 129029: 504,
            129283: 140, 129284: 700, 129539: 72, 129540: 1440}


def _pgn(can_id: int) -> int:
    pf = (can_id >> 16) & 0xFF
    return (can_id >> 8) & (0x3FFFF if pf >= 240 else 0x3FF00)


def test_trc_canboat_sample(shared_data):
    p = shared_data / "canboat" / "sample3_PCAN-View.trc"
    assert detect_format(p) == "trc"
    c, _ = read_all(p)
    assert len(c) == 12274 and c.records == 12274 and c.malformed == 0
    assert collections.Counter(_pgn(int(i)) for i in c.can_id) == TRC_PGNS
    assert collections.Counter(c.dlc.tolist()) == {8: 11974, 6: 212, 7: 74, 3: 14}
    assert c.timestamp_s[0] == pytest.approx(0.0486)
    assert c.timestamp_s[-1] == pytest.approx(78.2853)
    assert (np.diff(c.timestamp_s) > 0).all()
    sa = collections.Counter((c.can_id & 0xFF).tolist())
    assert sa == {1: 3424, 3: 5560, 4: 1756, 6: 976, 9: 558}
    ref = list(can.TRCReader(str(p)))
    assert len(ref) == 12274
    assert_same(c, ref, ts_offset=ref[0].timestamp - 0.0486, exact_ts=False, channel_plus=None)


def test_trc_header(shared_data):
    from gtrac_id.can.io.trc import trc_header

    h = trc_header(shared_data / "canboat" / "sample3_PCAN-View.trc")
    assert h["version"] == "1.1"
    assert h["start_local"].isoformat().startswith("2015-06-21T18:11:07.24")


def test_trc_python_can_roundtrip(tmp_path):
    p = tmp_path / "w.trc"
    msgs = [m for m in messages(800, fd=False) if not (m.is_error_frame or m.is_remote_frame)]
    write_pc(can.TRCWriter, p, msgs)
    ref = list(can.TRCReader(str(p)))
    c, _ = read_all(p)
    assert len(c) == len(ref) == len(msgs)
    assert_same(c, ref, ts_offset=ref[0].timestamp - c.timestamp_s[0], exact_ts=False,
                channel_plus=0)


TRC_VERSIONS = {
    "1.0": ";##\n;   comment\n     1)      1841  0001  8  00 11 22 33 44 55 66 77\n"
           "     2)      1842  FFFFFFFF  4  00 00 00 00\n     3)      1843  18FEF100  2  AA BB\n"
           "     4)      1844  0100  3  RTR\n",
    "1.1": ";$FILEVERSION=1.1\n;$STARTTIME=42176.7577227546\n"
           "     1)        48.6  Rx     09F11201  8  FF 50 7A FF 7F FF 7F FD \n"
           "     2)        49.0  Warng  FFFFFFFF  4  00 00 00 08  BUSHEAVY\n"
           "     3)        49.2  Tx         0123  2  01 02 \n"
           "     4)        50.0  Rx     09F11201  8  FF 50 7A\n",
    "1.3": ";$FILEVERSION=1.3\n;$STARTTIME=42176.7577227546\n"
           "     1)        48.6 1  Rx     09F11201 -  8    FF 50 7A FF 7F FF 7F FD \n"
           "     2)        49.2 2  Tx         0123 -  2    01 02 \n",
    "2.0": ";$FILEVERSION=2.0\n;$STARTTIME=42176.7577227546\n;$COLUMNS=N,O,T,I,d,l,D\n"
           "      1        48.600 DT 09F11201 Rx 8  FF 50 7A FF 7F FF 7F FD\n"
           "      2        49.000 FD     0123 Rx 12 00 01 02 03 04 05 06 07 08 09 0A 0B\n"
           "      3        49.100 ST          Rx    00 00 00 08\n"
           "      4        49.200 RR     0100 Rx 3\n"
           "      5        49.300 ER          Rx 04 00 00 00 00 00\n",
    "2.1": ";$FILEVERSION=2.1\n;$STARTTIME=42176.7577227546\n;$COLUMNS=N,O,T,B,I,d,R,L,D\n"
           "      1        48.600 DT 1 09F11201 Rx -  8    FF 50 7A FF 7F FF 7F FD\n"
           "      2        49.000 DT 2     0123 Tx -  2    01 02\n"
           "      3        49.100 DT 2     0123 Tx -  9    01 02\n",
}


@pytest.mark.parametrize("version", sorted(TRC_VERSIONS))
def test_trc_versions(tmp_path, version):
    p = tmp_path / f"v{version}.trc"
    p.write_bytes(TRC_VERSIONS[version].replace("\n", "\r\n").encode())
    assert detect_format(p) == "trc"
    c, _ = read_all(p)
    exp = {"1.0": (3, 0), "1.1": (2, 1), "1.3": (2, 0), "2.0": (4, 0), "2.1": (2, 1)}[version]
    assert (len(c), c.malformed) == exp, c.malformed_examples
    assert int(c.can_id[0]) in (0x001, 0x09F11201)
    if version in ("1.3", "2.1"):
        assert c.channel_names().tolist() == ["1", "2"]
    if version == "2.0":
        assert c.flags.tolist() == [FLAG_EXTENDED, FLAG_FD, FLAG_REMOTE, FLAG_ERROR]
        assert c.dlc.tolist()[:3] == [8, 12, 3]
        assert c.timestamp_s[0] == pytest.approx(0.0486)
    if version == "1.0":
        assert c.flags.tolist() == [0, FLAG_EXTENDED, FLAG_REMOTE]
        assert c.timestamp_s[0] == pytest.approx(1.841)


# -- CSV --------------------------------------------------------------------

def test_python_can_csv(tmp_path):
    p = tmp_path / "a.csv"
    msgs = [m for m in messages(500) if not m.is_fd]
    write_pc(can.CSVWriter, p, msgs)
    ref = list(can.CSVReader(str(p)))
    c, _ = read_all(p)
    assert len(c) == len(ref) == len(msgs)
    assert_same(c, ref, channel_plus=None)


@pytest.mark.parametrize("name,frames", [("transmission3withOffSeat", 9284),
                                         ("noStartInGear1", 3371),
                                         ("ignitionOffTurnLights", 41)])
def test_tractorhacking_csv_equals_conversion(shared_data, name, frames):
    a, _ = read_all(shared_data / "tractorhacking" / f"{name}.csv")
    b, _ = read_all(shared_data / "tractorhacking" / f"{name}.candump.log")
    assert len(a) == len(b) == frames and a.malformed == 0
    assert (a.can_id == b.can_id).all() and (a.data == b.data).all()
    assert (a.dlc == b.dlc).all() and (a.timestamp_s == b.timestamp_s).all()


def test_tractorhacking_csv_rules(tmp_path):
    p = tmp_path / "th.csv"
    p.write_text(",time,pgn,priority,source,destination,data,description\n"
                 "0,0.0,61184,6,6,0,01 02 03 04 05 06 07 08 ,Unknown\n"
                 "1,1.0,65265,6,0,255,01 02 ,Unknown\n"
                 "2,2.0,61185,6,0,255,01 ,Unknown\n"
                 "3,3.0,65265,6,0,17,01 ,Unknown\n"
                 "4,4.0,65265,6,0,255,01 02 03 04 05 06 07 08 09 ,Unknown\n"
                 "5,5.0,59904,6,3,0,00 EE 00 ,Unknown\n")
    c, _ = read_all(p)
    assert c.records == 6 and len(c) == 3 and c.malformed == 3
    assert [hex(x) for x in c.can_id.tolist()] == ["0x18ef0006", "0x18fef100", "0x18ea0003"]
    assert c.timestamp_s.tolist() == [0.0, 0.001, 0.005]


# -- MF4 --------------------------------------------------------------------

def test_mf4_matches_python_can(tmp_path):
    p = tmp_path / "a.mf4"
    write_pc(can.MF4Writer, p, messages(1500))
    with can.MF4Reader(str(p)) as reader:  # it keeps its file open otherwise
        ref = list(reader)
    assert detect_format(p) == "mf4"
    c, chunks = read_all(p, chunk_frames=400)
    assert c.records == 1500 and len(ref) == 1500
    assert_same(c, ref, channel_plus=0)


def test_mf4_truncated(tmp_path, capfd):
    p = tmp_path / "a.mf4"
    write_pc(can.MF4Writer, p, messages(500))
    raw = p.read_bytes()
    q = tmp_path / "t.mf4"
    q.write_bytes(raw[: len(raw) // 2])
    chunks = list(read_log(q))
    assert chunks[-1].stopped
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_mf4_roundtrip_writer(tmp_path, shared_data):
    src = shared_data / "canboat" / "candumpSample3.txt"
    a = concat_chunks(read_log(src))
    p = tmp_path / "w.mf4"
    write_log(p, a)
    b = concat_chunks(read_log(p))
    assert len(b) == len(a) and (b.can_id == a.can_id).all() and (b.data == a.data).all()
    assert np.allclose(b.timestamp_s, a.timestamp_s, atol=1e-6)


# -- MCAP -------------------------------------------------------------------

@pytest.mark.parametrize("style", ["raw", "ros2"])
def test_mcap_roundtrip(tmp_path, shared_data, style):
    src = shared_data / "canboat" / "candumpSample3.txt"
    a = concat_chunks(read_log(src))
    p = tmp_path / f"a_{style}.mcap"
    assert write_log(p, a, style=style, topic="/tractor/can0") == len(a)
    assert detect_format(p) == "mcap"
    b, _ = read_all(p, chunk_frames=1000)
    assert len(b) == len(a) and b.malformed == 0
    assert (b.can_id == a.can_id).all() and (b.data == a.data).all()
    assert (b.flags == a.flags).all() and (b.dlc == a.dlc).all()
    assert np.allclose(b.timestamp_s, a.timestamp_s, atol=1e-6)
    assert b.channels == (("slcan0",) if style == "raw" else ("/tractor/can0",))


def test_mcap_ros2_fields(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    c = concat_chunks(read_log(_hand_log(tmp_path)))
    p = tmp_path / "r.mcap"
    write_log(p, c, style="ros2")
    with open(p, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        msgs = [d for _, _, _, d in reader.iter_decoded_messages()]
    assert len(msgs) == len(c)
    m = msgs[0]
    assert m.id == int(c.can_id[0]) and m.is_extended and m.dlc == int(c.dlc[0])
    assert m.header.stamp.sec == 1


@pytest.mark.parametrize("style", ["raw", "ros2"])
def test_mcap_truncated(tmp_path, style):
    rng = np.random.default_rng(1)
    n = 40000
    from gtrac_id.can.frames import FrameChunk

    c = FrameChunk(timestamp_s=np.arange(n) * 1e-3 + 1.0,
                   can_id=rng.integers(0, 0x1FFFFFFF, n).astype(np.uint32),
                   flags=np.full(n, FLAG_EXTENDED, np.uint8), dlc=np.full(n, 8, np.uint8),
                   data=rng.integers(0, 256, (n, 8)).astype(np.uint8),
                   channel=np.zeros(n, np.int16), channels=("can0",))
    p = tmp_path / "a.mcap"
    write_log(p, c if style == "raw" else c.select(np.arange(n) < 8000), style=style)
    raw = p.read_bytes()
    q = tmp_path / "t.mcap"
    q.write_bytes(raw[: len(raw) * 2 // 3])
    b, chunks = read_all(q)
    assert chunks[-1].stopped and "stopped" in chunks[-1].stopped
    assert len(b) > 0
    assert (b.can_id == c.can_id[: len(b)]).all()


# -- gzip, registry, errors, channel filter ------------------------------------

@pytest.mark.parametrize("fmt,cls,suffix", [("asc", can.ASCWriter, ".asc"),
                                            ("blf", can.BLFWriter, ".blf"),
                                            ("csv", can.CSVWriter, ".csv"),
                                            ("trc", can.TRCWriter, ".trc")])
def test_gzip_any_format(tmp_path, fmt, cls, suffix):
    msgs = [m for m in messages(300, fd=False) if not (m.is_error_frame or m.is_remote_frame)]
    p = tmp_path / f"a{suffix}"
    write_pc(cls, p, msgs)
    a, _ = read_all(p)
    gz = tmp_path / f"a{suffix}.gz"
    gz.write_bytes(gzip.compress(p.read_bytes()))
    renamed = tmp_path / "run_01.data"
    renamed.write_bytes(gz.read_bytes())
    for q in (gz, renamed):
        assert detect_format(q) == fmt
        b, _ = read_all(q)
        assert len(b) == len(a) == len(msgs)
        assert (b.can_id == a.can_id).all() and (b.data == a.data).all()


def _hand_log(tmp_path):
    p = tmp_path / "two.log"
    p.write_text("(1.000000) can0 18FEF100#0102030405060708\n"
                 "(1.100000) can1 18FEF101#01020304\n"
                 "(1.200000) can0 18FEF102#ZZ\n"
                 "(1.300000) can1 18FEF103#01\n")
    return p


def test_channel_filter(tmp_path):
    p = _hand_log(tmp_path)
    c, _ = read_all(p, channel="can1")
    assert len(c) == 2 and c.skipped_other_channel == 1 and c.malformed == 1
    assert c.records == 4
    assert c.can_id.tolist() == [0x18FEF101, 0x18FEF103]
    c, _ = read_all(p, channel="nope")
    assert len(c) == 0 and c.skipped_other_channel == 3


def test_detect_format_by_content(tmp_path, shared_data):
    sample = (shared_data / "canboat" / "candumpSample3.txt").read_bytes()
    for name in ("x.txt", "run_01.gen", "noext"):
        q = tmp_path / name
        q.write_bytes(sample)
        assert detect_format(q) == "candump"
    q = tmp_path / "run_01.gen.asc"
    write_pc(can.ASCWriter, q, messages(10))
    assert detect_format(q) == "asc"
    link = tmp_path / "link"
    os.symlink(q, link)
    assert detect_format(link) == "asc"
    blf = tmp_path / "blf.log"
    write_pc(can.BLFWriter, blf, messages(10))
    assert detect_format(blf) == "blf"
    asc_as_log = tmp_path / "asc.log"
    asc_as_log.write_bytes(q.read_bytes())
    assert detect_format(asc_as_log) == "asc"
    trc = tmp_path / "t.txt"
    trc.write_bytes((shared_data / "canboat" / "sample3_PCAN-View.trc").read_bytes()[:3000])
    assert detect_format(trc) == "trc"
    csvp = tmp_path / "c.txt"
    csvp.write_text("timestamp,arbitration_id,extended,remote,error,dlc,data\n")
    assert detect_format(csvp) == "csv"
    plain = tmp_path / "bare.txt"
    plain.write_text("18FEF100#0102\n18FEF100#0103\n")
    assert detect_format(plain) == "candump"


def test_errors(tmp_path):
    with pytest.raises(UnreadableLogError):
        list(read_log(tmp_path / "missing.log"))
    with pytest.raises(UnreadableLogError):
        read_log(tmp_path)
    with pytest.raises(UnreadableLogError):
        detect_format(tmp_path / "missing.blf")
    junk = tmp_path / "junk.bin"
    junk.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(LogFormatError):
        detect_format(junk)
    with pytest.raises(LogFormatError):
        read_log(junk)
    with pytest.raises(LogFormatError):
        read_log(_hand_log(tmp_path), fmt="nope")
    with pytest.raises(LogFormatError):
        write_log(tmp_path / "x.unknown", [])
    if os.geteuid() != 0:
        locked = tmp_path / "locked.log"
        locked.write_text("123#11\n")
        locked.chmod(0)
        with pytest.raises(UnreadableLogError):
            read_log(locked)


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".csv", ".mf4", ".mcap", ".trc"])
def test_write_log_every_format(tmp_path, suffix):
    c = concat_chunks(read_log(_hand_log(tmp_path)))
    p = tmp_path / f"w{suffix}"
    write_log(p, c)
    b = concat_chunks(read_log(p))
    assert len(b) == len(c) == 3
    assert b.can_id.tolist() == c.can_id.tolist()
    assert (b.data == c.data).all()


@pytest.mark.parametrize("suffix", [".blf", ".mf4", ".mcap", ".log"])
def test_gzip_binary_formats(tmp_path, shared_data, suffix):
    src = concat_chunks(read_log(shared_data / "canboat" / "candumpSample3.txt"))
    p = tmp_path / f"a{suffix}"
    write_log(p, src)
    gz = tmp_path / f"a{suffix}.gz"
    gz.write_bytes(gzip.compress(p.read_bytes()))
    fmt = {".log": "candump"}.get(suffix, suffix[1:])
    assert detect_format(gz) == fmt
    b, chunks = read_all(gz, chunk_frames=1000)
    assert len(b) == 2368 and chunks[-1].stopped is None
    assert (b.can_id == src.can_id).all() and (b.data == src.data).all()


def test_empty_file_gives_one_empty_chunk(tmp_path):
    p = tmp_path / "empty.log"
    p.write_bytes(b"")
    chunks = list(read_log(p))
    assert len(chunks) == 1 and len(chunks[0]) == 0 and chunks[0].records == 0
    q = tmp_path / "comments.log"
    q.write_text("# only a comment\n\n")
    c = concat_chunks(read_log(q))
    assert len(c) == 0 and c.records == 0 and c.malformed == 0


def test_trc_writer_counts_what_it_writes(tmp_path):
    p = tmp_path / "hand.log"
    p.write_text("(1.000000) can0 18FEF100#0102\n(1.100000) can0 123#R\n"
                 "(1.200000) can0 20000080#0000000000000000\n(1.300000) can0 123##1" + "00" * 12 + "\n")
    c = concat_chunks(read_log(p))
    assert len(c) == 4
    assert write_log(tmp_path / "o.trc", c) == 1
    assert len(concat_chunks(read_log(tmp_path / "o.trc"))) == 1
