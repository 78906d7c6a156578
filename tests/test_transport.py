"""Transport protocol and fast-packet reassembly (gtrac_id.can.transport.sessions).

canboat's analyzer test vectors (../shared/data/canboat/analyzer-tests) are read in
place; their 'plain' text format is parsed here, since it is no log format of gtrac-id.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gtrac_id.can import j1939
from gtrac_id.can.frames import FLAG_EXTENDED, FrameChunk, concat_chunks
from gtrac_id.can.transport.sessions import (
    J1939_TIMEOUTS,
    KIND_BAM,
    KIND_ETP,
    KIND_FAST,
    KIND_RTS,
    LongMessages,
    Reassembler,
    Timeouts,
)
from gtrac_id.can.transport.encode import bam_frames, fast_packet_frames

# ------------------------------------------------------------------ helpers


def parse_plain(path):
    """canboat 'plain' lines -> (FrameChunk of the <= 8-byte frames, list of longer lines).

    ``YYYY-MM-DD-HH:MM:SS.mmm,prio,pgn,src,dst,len,b0,...`` (or an ISO ``T...Z`` time);
    ``#`` comments and blank lines are skipped; CRLF and LF may be mixed.
    """
    text = path.read_bytes().decode("utf-8")
    ts, ids, dlc, data, long_lines = [], [], [], [], []
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        f = line.split(",")
        stamp = f[0]
        if "T" in stamp:
            when = _dt.datetime.strptime(stamp.rstrip("Z"), "%Y-%m-%dT%H:%M:%S.%f")
        else:
            when = _dt.datetime.strptime(stamp, "%Y-%m-%d-%H:%M:%S.%f")
        t = when.replace(tzinfo=_dt.timezone.utc).timestamp()
        prio, pgn, src, dst, n = (int(x) for x in f[1:6])
        payload = bytes(int(x, 16) for x in f[6 : 6 + n])
        assert len(payload) == n
        if n > 8:
            long_lines.append({"t": t, "prio": prio, "pgn": pgn, "src": src, "dst": dst, "payload": payload})
            continue
        ts.append(t)
        ids.append(j1939.make_id(pgn, src, prio, dst))
        dlc.append(n)
        data.append(payload + bytes(8 - n))
    k = len(ts)
    chunk = FrameChunk(
        timestamp_s=np.array(ts, np.float64),
        can_id=np.array(ids, np.uint32),
        flags=np.full(k, FLAG_EXTENDED, np.uint8),
        dlc=np.array(dlc, np.uint8),
        data=np.frombuffer(b"".join(data), np.uint8).reshape(k, 8).copy(),
        channel=np.full(k, -1, np.int16),
        records=k,
    )
    return chunk, long_lines


def parse_text_out(path):
    """canboat's text output lines -> list of (pgn, src, dst, {field: 'value text'}, line)."""
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        m = re.match(r"(\S+) (\d+) +(\d+) +(\d+) (\d+) ", line)
        assert m, line
        out.append((int(m.group(5)), int(m.group(3)), int(m.group(4)), line))
    return out


def _value(x):
    return x["value"] if isinstance(x, dict) and "value" in x else x


def chunk_of(frames: list[tuple]) -> FrameChunk:
    """[(t, can_id, data bytes)] -> FrameChunk."""
    k = len(frames)
    data = np.zeros((k, 8), np.uint8)
    for i, (_t, _cid, d) in enumerate(frames):
        data[i, : len(d)] = np.frombuffer(bytes(d), np.uint8)
    return FrameChunk(
        timestamp_s=np.array([f[0] for f in frames], np.float64),
        can_id=np.array([f[1] for f in frames], np.uint32),
        flags=np.full(k, FLAG_EXTENDED, np.uint8),
        dlc=np.array([len(f[2]) for f in frames], np.uint8),
        data=data,
        channel=np.full(k, -1, np.int16),
        records=k,
    )


def split_chunk(chunk: FrameChunk, at: int) -> tuple[FrameChunk, FrameChunk]:
    n = len(chunk)
    a = np.zeros(n, bool)
    a[:at] = True
    return chunk.select(a), chunk.select(~a)


def lat_lon_129029(payload: bytes) -> tuple[float, float]:
    lat = int.from_bytes(payload[7:15], "little", signed=True) * 1e-16
    lon = int.from_bytes(payload[15:23], "little", signed=True) * 1e-16
    return lat, lon


def sats_129540(payload: bytes) -> tuple[int, list[dict]]:
    n = payload[2]
    sats = []
    for i in range(n):
        r = payload[3 + 12 * i : 15 + 12 * i]
        sats.append(
            {
                "PRN": r[0],
                "Elevation": np.degrees(int.from_bytes(r[1:3], "little", signed=True) * 1e-4),
                "Azimuth": np.degrees(int.from_bytes(r[3:5], "little") * 1e-4),
                "SNR": int.from_bytes(r[5:7], "little") * 0.01,
            }
        )
    return n, sats


def run_all(chunks, **kw) -> tuple[Reassembler, LongMessages, list[np.ndarray]]:
    r = Reassembler(**kw)
    outs, masks = [], []
    for c in chunks:
        mask, msgs = r.feed(c)
        outs.append(msgs)
        masks.append(mask)
    r.finish()
    return r, LongMessages.concat(outs), masks


# ------------------------------------------------------------------ canboat vectors


def test_recombine_frames_matches_canboat(shared_data):
    d = shared_data / "canboat" / "analyzer-tests"
    chunk, long_lines = parse_plain(d / "recombine-frames.in")
    assert not long_lines and len(chunk) == 89
    r = Reassembler()
    mask, msgs = r.feed(chunk)
    # The analyzer prints each single frame where it comes and each fast packet where it
    # completes: merge our two outputs in the same order and compare with the .out.
    _p, pgn, _d, src = j1939.split_id(chunk.can_id)
    events = [(int(i), int(pgn[i]), int(src[i]), None) for i in np.flatnonzero(~mask)]
    events += [(int(msgs.frame_index[k]), int(msgs.pgn[k]), int(msgs.source[k]), msgs.payload[k]) for k in range(len(msgs))]
    events.sort(key=lambda e: e[0])
    golden = parse_text_out(d / "recombine-frames.out")
    assert [(e[1], e[2]) for e in events] == [(g[0], g[1]) for g in golden]
    assert len(msgs) == 7 and list(msgs.kind) == [KIND_FAST] * 7
    for (_i, p, _s, payload), (_gp, _gs, _gd, line) in zip(events, golden):
        if payload is None:
            continue
        if p == 129029:
            lat, lon = lat_lon_129029(payload)
            glat = float(re.search(r"Latitude = (-?[\d.]+)", line).group(1))
            glon = float(re.search(r"Longitude = (-?[\d.]+)", line).group(1))
            assert round(lat, 7) == glat and round(lon, 7) == glon
            lat_bytes = re.search(r'Latitude = [^(]*\(bytes = "([0-9A-F ]+)"', line).group(1)
            assert payload[7:15].hex(" ").upper() == lat_bytes
            assert len(payload) == 47
        else:
            # Proprietary: 'Data' is the payload after the header (126720: manufacturer
            # and industry, 2 bytes; Navico 130823: 7 bytes up to the report part).
            hdr = 2 if p == 126720 else 7
            data_hex = re.search(r'Data = [0-9A-F ]+ \(bytes = "([0-9A-F ]+)"\)', line).group(1)
            assert payload[hdr:].hex(" ").upper() == data_hex
    assert len(msgs.payload[5]) == 223  # 130823: the 32-frame maximum
    # The stale body of the last scenario has 0xE6 at payload byte 13; the retransmission 0xE5.
    assert msgs.payload[-1][13] == 0xE5
    # .err: two 'Received incomplete fast packet PGN 129029 from source 0'.
    err = (d / "recombine-frames.err").read_text().splitlines()
    assert len(err) == 2 and all("incomplete fast packet PGN 129029 from source 0" in e for e in err)
    assert r.finish() == []
    s = r.summary()
    assert s["failed_sessions"] == [{"kind": KIND_FAST, "reason": "incomplete", "pgn": 129029, "source": 0, "count": 2}]
    assert s["completed"][KIND_FAST] == 7
    # The same, one frame per chunk: sessions carry across chunks.
    r2 = Reassembler()
    one_by_one = LongMessages.concat(r2.feed(chunk.select(np.arange(len(chunk)) == i)).messages for i in range(len(chunk)))
    assert one_by_one.payload == msgs.payload
    assert r2.summary()["failed_sessions"] == s["failed_sessions"]


def test_iso_tp_bam_matches_canboat(shared_data):
    d = shared_data / "canboat" / "analyzer-tests"
    chunk, _ = parse_plain(d / "iso-tp-test.in")
    r, msgs, masks = run_all([chunk])
    assert masks[0].all()  # every frame is TP.CM or TP.DT
    golden = json.loads((d / "iso-tp-test.out").read_text().splitlines()[0])
    assert len(msgs) == 1 and len((d / "iso-tp-test.out").read_text().splitlines()) == 1
    assert (int(msgs.pgn[0]), int(msgs.source[0]), int(msgs.destination[0])) == (golden["pgn"], golden["src"], golden["dst"])
    assert msgs.kind[0] == KIND_BAM and len(msgs.payload[0]) == 219
    # Stamped with its LAST frame (the 32nd DT); canboat prints the TP.CM's time.
    assert msgs.timestamp_s[0] == chunk.timestamp_s[32]
    assert golden["timestamp"] == "2026-06-30T23:30:33.151Z"
    n, sats = sats_129540(msgs.payload[0])
    fields = golden["fields"]
    assert msgs.payload[0][0] == _value(fields["SID"]) and n == _value(fields["Sats in View"]) == 18
    assert len(fields["list"]) == 18
    for ours, theirs in zip(sats, fields["list"]):
        assert ours["PRN"] == _value(theirs["PRN"])
        assert abs(ours["Elevation"] - _value(theirs["Elevation"])) < 0.06
        assert abs(ours["Azimuth"] - _value(theirs["Azimuth"])) < 0.06
        assert abs(ours["SNR"] - _value(theirs["SNR"])) < 0.006
    # Then: a second BAM (5 bytes), an abort (control 255, PGN 0) and an orphan DT.
    s = r.summary()
    assert s["failed_sessions"] == [{"kind": KIND_BAM, "reason": "aborted", "pgn": 129540, "source": 23, "count": 1}]
    assert s["ignored_frames"] == {"orphan_dt": 1}
    assert s["completed"][KIND_BAM] == 1 and s["open_sessions"] == 0


def test_iso_tp_large_payload_matches_canboat(shared_data):
    d = shared_data / "canboat" / "analyzer-tests"
    chunk, _ = parse_plain(d / "iso-tp-large-payload-test.in")
    assert len(chunk) == 256
    # canboat has no timeouts; this test sends one DT a second (J1939-21 T1 is 0.75 s).
    r, msgs, _ = run_all([chunk], timeouts=None)
    assert len(msgs) == 1 and len(msgs.payload[0]) == 1779
    assert msgs.timestamp_s[0] == chunk.timestamp_s[-1]
    golden = json.loads((d / "iso-tp-large-payload-test.out").read_text())
    assert (int(msgs.pgn[0]), int(msgs.source[0])) == (golden["pgn"], golden["src"]) == (129540, 23)
    n, sats = sats_129540(msgs.payload[0])
    assert n == _value(golden["fields"]["Sats in View"]) == 148 == len(golden["fields"]["list"])
    for i in (0, 1, 77, 147):
        theirs = golden["fields"]["list"][i]
        assert sats[i]["PRN"] == _value(theirs["PRN"])
        assert abs(sats[i]["Elevation"] - _value(theirs["Elevation"])) < 0.06
        assert abs(sats[i]["Azimuth"] - _value(theirs["Azimuth"])) < 0.06
    assert (d / "iso-tp-large-payload-test.err").read_text() == ""
    assert r.summary()["failed_sessions"] == []
    # The pre-assembled vector carries the same 1779 bytes on one line.
    _c, long_lines = parse_plain(d / "iso-tp-preassembled-test.in")
    assert len(long_lines) == 1 and len(long_lines[0]["payload"]) == 1779
    assert long_lines[0]["payload"] == msgs.payload[0]
    # With J1939-21 timeouts the 1-second gaps time the session out: nothing is emitted.
    r2, msgs2, _ = run_all([chunk])
    assert len(msgs2) == 0
    s2 = r2.summary()
    assert s2["failed"]["timeout"] == 1
    assert s2["ignored_frames"]["orphan_dt"] == 254


# ------------------------------------------------------------------ round trips


def test_bam_round_trip_and_split_across_chunks():
    payload = bytes(range(40))  # EC1 is 40 bytes
    fa = bam_frames(65251, payload, source=0x00, priority=7, start_time_s=10.0)
    assert fa.can_id[0] == 0x1CECFF00 and (fa.can_id[1:] == 0x1CEBFF00).all()
    assert list(fa.data[0]) == [32, 40, 0, 6, 0xFF, 0xE3, 0xFE, 0x00]
    assert list(fa.data[-1]) == [6, 35, 36, 37, 38, 39, 0xFF, 0xFF]
    ids, data, ts = fa  # unpacks as ids, data, timestamps
    assert ts[1] - ts[0] == pytest.approx(0.05) and data.shape == (7, 8) and ids.dtype == np.uint32
    chunk = fa.to_chunk()
    for at in range(len(chunk) + 1):
        a, b = split_chunk(chunk, at)
        r, msgs, masks = run_all([a, b])
        assert msgs.payload == [payload], at
        assert msgs.timestamp_s[0] == pytest.approx(10.3) and msgs.kind[0] == KIND_BAM
        assert all(m.all() for m in masks)
        assert r.summary()["failed_sessions"] == []


@pytest.mark.parametrize("size", [0, 1, 6, 7, 13, 14, 100, 222, 223])
def test_fast_packet_round_trip(size):
    payload = bytes((7 * i + 3) & 0xFF for i in range(size))
    fa = fast_packet_frames(129029, payload, source=0x1C, priority=3, sequence=5, start_time_s=1.0, dt_s=0.002)
    assert len(fa.can_id) == 1 + size // 7 and fa.can_id[0] == 0x0DF8051C
    assert (fa.data[:, 0] >> 5 == 5).all()
    r, msgs, _ = run_all([fa.to_chunk()])
    assert msgs.payload == [payload]
    assert msgs.timestamp_s[0] == fa.timestamp_s[-1]
    assert (int(msgs.pgn[0]), int(msgs.source[0]), int(msgs.priority[0])) == (129029, 0x1C, 3)


def test_encoders_reject_bad_sizes():
    with pytest.raises(ValueError):
        bam_frames(65251, bytes(8), 0)
    with pytest.raises(ValueError):
        bam_frames(65251, bytes(1786), 0)
    with pytest.raises(ValueError):
        fast_packet_frames(129029, bytes(224), 0)
    with pytest.raises(ValueError):
        fast_packet_frames(129029, bytes(10), 0, sequence=8)


def test_bam_round_trip_largest():
    payload = bytes(i % 251 for i in range(1785))
    r, msgs, _ = run_all([bam_frames(65251, payload, 3).to_chunk()])
    assert msgs.payload == [payload]


# ------------------------------------------------------------------ RTS/CTS, ETP


def rts_session(pgn, payload, src, dst, t0=0.0, window=3, lose=()):
    """Frames of a TP RTS/CTS transfer, CTS windows of ``window`` packets, then EOMA."""
    size = len(payload)
    n = -(-size // 7)
    body = payload + b"\xff" * (7 * n - size)
    cm_o = j1939.make_id(j1939.PGN_TP_CM, src, 7, dst)
    cm_r = j1939.make_id(j1939.PGN_TP_CM, dst, 7, src)
    dt = j1939.make_id(j1939.PGN_TP_DT, src, 7, dst)
    pg = [pgn & 0xFF, (pgn >> 8) & 0xFF, pgn >> 16]
    t = t0
    frames = [(t, cm_o, bytes([16, size & 0xFF, size >> 8, n, window] + pg))]
    nxt = 1
    while nxt <= n:
        k = min(window, n - nxt + 1)
        t += 0.01
        frames.append((t, cm_r, bytes([17, k, nxt, 0xFF, 0xFF] + pg)))
        for s in range(nxt, nxt + k):
            t += 0.01
            if s not in lose:
                frames.append((t, dt, bytes([s]) + body[7 * (s - 1) : 7 * s]))
        nxt += k
    t += 0.01
    frames.append((t, cm_r, bytes([19, size & 0xFF, size >> 8, n, 0xFF] + pg)))
    return frames


def test_rts_cts_session_like_the_deere_log():
    # SA 6 asks SA 0 for EC1 (65251): RTS 0->6, CTS 6->0, five DT, EOMA (data/README.md).
    payload = bytes(range(100, 134))
    frames = rts_session(65251, payload, src=0, dst=6, window=5)
    assert frames[0][1] == 0x1CEC0600 and frames[0][2].hex() == "1022000505e3fe00"
    chunk = chunk_of(frames)
    for at in range(len(chunk) + 1):
        r, msgs, _ = run_all(split_chunk(chunk, at))
        assert msgs.payload == [payload]
        assert (int(msgs.source[0]), int(msgs.destination[0]), msgs.kind[0]) == (0, 6, KIND_RTS)
        assert msgs.timestamp_s[0] == pytest.approx(frames[-2][0])  # the last DT
        assert r.summary()["failed_sessions"] == []


def test_rts_missing_packet_is_incomplete_at_eoma():
    frames = rts_session(65251, bytes(range(34)), src=0, dst=6, lose={3})
    r, msgs, _ = run_all([chunk_of(frames)])
    assert len(msgs) == 0
    assert r.summary()["failed_sessions"] == [{"kind": KIND_RTS, "reason": "incomplete", "pgn": 65251, "source": 0, "count": 1}]


def test_new_bam_supersedes_and_abort():
    a = bam_frames(65251, bytes(range(40)), 0, start_time_s=0.0)
    b = bam_frames(65251, bytes(range(50, 90)), 0, start_time_s=0.12)  # starts mid-way through a
    frames = [(t, int(c), bytes(d)) for t, c, d in zip(a.timestamp_s[:3], a.can_id[:3], a.data[:3])]
    frames += [(t, int(c), bytes(d)) for t, c, d in zip(b.timestamp_s, b.can_id, b.data)]
    r, msgs, _ = run_all([chunk_of(frames)])
    assert msgs.payload == [bytes(range(50, 90))]
    assert r.summary()["failed_sessions"] == [{"kind": KIND_BAM, "reason": "superseded", "pgn": 65251, "source": 0, "count": 1}]
    # An abort from the receiver (6 -> 0) ends an RTS session 0 -> 6.
    f = rts_session(65251, bytes(range(34)), src=0, dst=6)[:3]
    f.append((0.5, j1939.make_id(j1939.PGN_TP_CM, 6, 7, 0), bytes([255, 3, 0xFF, 0xFF, 0xFF, 0xE3, 0xFE, 0])))
    f += rts_session(65251, bytes(range(34)), src=0, dst=6, t0=0.6)[3:6]  # DT after the abort: orphans
    r, msgs, _ = run_all([chunk_of(f)])
    assert len(msgs) == 0
    s = r.summary()
    assert s["failed"]["aborted"] == 1 and s["ignored_frames"]["orphan_dt"] >= 1


def test_timeouts():
    fa = bam_frames(65251, bytes(range(40)), 0, dt_s=0.2)
    chunk = fa.to_chunk()
    r, msgs, _ = run_all([chunk])
    assert len(msgs) == 1
    ts = chunk.timestamp_s.copy()
    ts[4:] += 0.8  # a gap of 1.0 s > T1 before DT 4
    chunk.timestamp_s = ts
    r, msgs, _ = run_all([chunk])
    assert len(msgs) == 0
    s = r.summary()
    assert s["failed"]["timeout"] == 1 and s["ignored_frames"]["orphan_dt"] == 3
    assert s["failures"][0]["time_s"] == pytest.approx(0.6 + J1939_TIMEOUTS.t1)
    r, msgs, _ = run_all([chunk], timeouts=None)
    assert len(msgs) == 1
    # A session that times out while only other traffic flows is closed at the chunk's end.
    other = chunk_of([(5.0, 0x0CF00400, bytes(8))])
    r = Reassembler()
    r.feed(fa.to_chunk().select(np.arange(7) < 3))
    assert r.open_sessions == 1
    r.feed(other)
    assert r.open_sessions == 0 and r.summary()["failed"]["timeout"] == 1


def test_finish_reports_open_sessions_as_incomplete():
    fa = fast_packet_frames(129029, bytes(range(47)), 0x1C)
    r = Reassembler()
    r.feed(fa.to_chunk().select(np.arange(7) < 4))
    closed = r.finish()
    assert [(c["kind"], c["reason"], c["pgn"], c["source"], c["received"], c["expected"]) for c in closed] == [
        (KIND_FAST, "incomplete", 129029, 0x1C, 4, 7)
    ]
    with pytest.raises(RuntimeError):
        r.feed(fa.to_chunk())


def etp_session(pgn, payload, src, dst, window=255):
    size = len(payload)
    n = -(-size // 7)
    body = payload + b"\xff" * (7 * n - size)
    cm_o = j1939.make_id(j1939.PGN_ETP_CM, src, 7, dst)
    cm_r = j1939.make_id(j1939.PGN_ETP_CM, dst, 7, src)
    dt = j1939.make_id(j1939.PGN_ETP_DT, src, 7, dst)
    pg = [pgn & 0xFF, (pgn >> 8) & 0xFF, pgn >> 16]
    t = 0.0
    frames = [(t, cm_o, bytes([20]) + size.to_bytes(4, "little") + bytes(pg))]
    nxt = 1
    while nxt <= n:
        k = min(window, n - nxt + 1)
        t += 0.001
        frames.append((t, cm_r, bytes([21, k]) + nxt.to_bytes(3, "little") + bytes(pg)))
        t += 0.001
        frames.append((t, cm_o, bytes([22, k]) + (nxt - 1).to_bytes(3, "little") + bytes(pg)))
        for s in range(1, k + 1):
            t += 0.001
            p = nxt - 1 + s
            frames.append((t, dt, bytes([s]) + body[7 * (p - 1) : 7 * p]))
        nxt += k
    t += 0.001
    frames.append((t, cm_r, bytes([23]) + size.to_bytes(4, "little") + bytes(pg)))
    return frames


def test_etp_round_trip():
    payload = bytes((i * 31) & 0xFF for i in range(4000))  # 572 packets, three DPO windows
    frames = etp_session(0xD700, payload, src=0x26, dst=0x80)
    chunk = chunk_of(frames)
    r, msgs, masks = run_all(split_chunk(chunk, 300))
    assert msgs.payload == [payload] and msgs.kind[0] == KIND_ETP
    assert (int(msgs.pgn[0]), int(msgs.source[0]), int(msgs.destination[0])) == (0xD700, 0x26, 0x80)
    assert all(m.all() for m in masks)
    assert r.summary()["failed_sessions"] == []


# ------------------------------------------------------------------ masks and robustness


def test_transport_mask_is_by_pgn_and_29_bit_data_frames():
    ids = [0x1CECFF00, 0x1CEBFF00, 0x18C80600, 0x18C70600, 0x0DF8051C, 0x0CF00400, 0x7DF, 0x19FF0001]
    chunk = chunk_of([(0.0, i, bytes([0xFF] * 8)) for i in ids])
    chunk.flags[6] = 0  # 11-bit
    mask = Reassembler().transport_mask(chunk)
    assert mask.tolist() == [True, True, True, True, True, False, False, True]
    no_126720 = Reassembler(fast_packet_pgns=j1939.FAST_PACKET_PGNS - {126720})
    c2 = chunk_of([(0.0, 0x0DEF0603, bytes.fromhex("0101FFFFFFFFFFF5"))])
    assert not no_126720.transport_mask(c2).any() and Reassembler().transport_mask(c2).all()


def _frames_of(fa):
    return [(int(c), bytes(d)) for c, d in zip(fa.can_id, fa.data)]


messages_st = st.lists(
    st.tuples(
        st.sampled_from(["bam", "fast"]),
        st.integers(0, 253),  # source
        st.binary(min_size=9, max_size=223),
        st.integers(0, 7),  # fast-packet sequence counter
    ),
    min_size=1,
    max_size=6,
    unique_by=lambda m: (m[0], m[1]),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(messages_st, st.randoms(use_true_random=False), st.integers(0, 200))
def test_interleavings_complete_and_never_corrupt(msgs, rnd, cut):
    """Interleave several messages (each in its own order): all complete, intact."""
    queues, expect = [], {}
    for kind, src, payload, seq in msgs:
        fa = bam_frames(65251, payload, src) if kind == "bam" else fast_packet_frames(129029, payload, src, sequence=seq)
        queues.append(_frames_of(fa))
        expect[(KIND_BAM if kind == "bam" else KIND_FAST, src)] = payload
    order = []
    while any(queues):
        q = rnd.choice([q for q in queues if q])
        order.append(q.pop(0))
    chunk = chunk_of([(0.001 * i, c, d) for i, (c, d) in enumerate(order)])
    r, out, _ = run_all(split_chunk(chunk, cut % (len(chunk) + 1)))
    got = {(str(k), int(s)): p for k, s, p in zip(out.kind, out.source, out.payload)}
    assert got == expect and len(out) == len(expect)
    assert r.summary()["failed_sessions"] == []


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(st.sampled_from(["bam", "fast"]), st.integers(0, 3), st.binary(min_size=9, max_size=100)),
        min_size=1,
        max_size=5,
        unique_by=lambda m: (m[0], m[1]),
    ),
    st.randoms(use_true_random=False),
    st.integers(0, 30),
)
def test_shuffled_and_dropped_frames_never_corrupt(msgs, rnd, drop):
    """Any order, frames lost, duplicates: never a crash, never a payload that was not sent.

    (Two BAMs of one source in flight at once cannot be told apart by any receiver: TP.DT
    frames carry no message identity; so each (kind, source) sends one message here.)
    """
    sent = set()
    pool = []
    for i, (kind, src, payload) in enumerate(msgs):
        fa = bam_frames(65251, payload, src) if kind == "bam" else fast_packet_frames(129029, payload, src, sequence=i % 8)
        pool += _frames_of(fa)
        sent.add(((KIND_BAM if kind == "bam" else KIND_FAST), src, payload))
    rnd.shuffle(pool)
    pool = pool[: max(1, len(pool) - drop)]
    pool += rnd.sample(pool, min(len(pool), drop // 3))  # some duplicates
    chunk = chunk_of([(0.001 * i, c, d) for i, (c, d) in enumerate(pool)])
    _r, out, _ = run_all([chunk])
    for k, s, p in zip(out.kind, out.source, out.payload):
        assert (str(k), int(s), p) in sent


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from([0x1CECFF00, 0x1CEC0600, 0x1CEC0006, 0x1CEBFF00, 0x1CEB0600, 0x18C80600, 0x18C80006, 0x18C70600, 0x0DF8051C, 0x0DEF0603]),
            st.binary(min_size=0, max_size=8),
            st.floats(0, 0.5),
        ),
        max_size=60,
    )
)
def test_random_transport_frames_never_crash(frames):
    t = 0.0
    rows = []
    for cid, d, dt in frames:
        t += dt
        rows.append((t, cid, d))
    r = Reassembler()
    if rows:
        _mask, out = r.feed(chunk_of(rows))
        assert len(out.payload) == len(out.pgn) == len(out.timestamp_s)
    r.finish()
    s = r.summary()
    json.dumps(s)
    assert s["open_sessions"] == 0


def test_long_messages_helpers():
    r = Reassembler()
    c = concat_chunks([fast_packet_frames(129029, bytes(range(47)), 0x1C).to_chunk(), bam_frames(65251, bytes(range(40)), 0, start_time_s=1).to_chunk()])
    _m, out = r.feed(c)
    assert len(out) == 2 and out.length.tolist() == [47, 40]
    p = out.padded()
    assert p.shape == (2, 47) and p[1, 40:].tolist() == [0xFF] * 7
    assert out.select(out.pgn == 65251).payload == [bytes(range(40))]
    rec = out.records()
    assert rec[0]["kind"] == KIND_FAST and rec[1]["payload"].startswith("000102")
    json.dumps(rec)
    assert len(LongMessages.empty()) == 0


# ------------------------------------------------------------------ real samples


def read_trc(path):
    """PCAN-View 1.1 trace -> (FrameChunk with ms offsets as seconds, the line number of each frame)."""
    rows, lines = [], []
    for lineno, line in enumerate(path.read_text(encoding="ascii").splitlines(), start=1):
        if line.startswith(";") or not line.strip():
            continue
        f = line.split()
        n = int(f[4])
        rows.append((float(f[1]) / 1000.0, int(f[3], 16), bytes(int(x, 16) for x in f[5 : 5 + n])))
        lines.append(lineno)
    return chunk_of(rows), lines


def test_pcan_sample_129029_matches_canboat_reference(shared_data):
    chunk, lines = read_trc(shared_data / "canboat" / "sample3_PCAN-View.trc")
    assert len(chunk) == 12274
    ref = [
        json.loads(x)
        for x in (shared_data / "reference" / "sample3_PCAN-View.gnss-reference.jsonl").read_text().splitlines()
        if '"pgn":129029' in x
    ]
    assert len(ref) == 72
    # Three chunks, cut in the middle of fast packets.
    cuts = [0, 4001, 8003, len(chunk)]
    parts = [chunk.select((np.arange(len(chunk)) >= a) & (np.arange(len(chunk)) < b)) for a, b in zip(cuts, cuts[1:])]
    r = Reassembler()
    got = []
    for off, part in zip(cuts, parts):
        _m, msgs = r.feed(part)
        for k in range(len(msgs)):
            got.append((msgs, k, off + int(msgs.frame_index[k])))
    r.finish()
    g29 = [(m, k, i) for m, k, i in got if m.pgn[k] == 129029]
    assert len(g29) == 72
    for (m, k, i), rec in zip(g29, ref):
        assert m.payload[k].hex().upper() == rec["payload"]
        assert int(m.source[k]) == rec["src"] == 3
        assert lines[i] == rec["frame_lines"][-1]  # completed on the last frame...
        assert m.timestamp_s[k] == pytest.approx(float(rec["log_ts"]) / 1000.0)  # ...and stamped with it
        if rec["latitude_raw"] != 9223372036854775806:
            assert int.from_bytes(m.payload[k][7:15], "little", signed=True) == rec["latitude_raw"]
    s = r.summary()
    # Neither reassembler found a broken fast packet in this sample (data/README.md, section 4).
    assert [f for f in s["failed_sessions"] if f["pgn"] == 129029] == []


# ------------------------------------------------------------------ vectorised path == state machine


def _fast_and_exact(chunks, **kw):
    """Feed the same chunks to the vectorised path and to the pure state machine; both must
    give the same masks, messages (every column, in order), open sessions and counters."""
    fast, exact = Reassembler(vectorised=True, **kw), Reassembler(vectorised=False, **kw)
    out = []
    for c in chunks:
        (ma, oa), (mb, ob) = fast.feed(c), exact.feed(c)
        assert np.array_equal(ma, mb)
        assert repr(oa.records()) == repr(ob.records())  # repr: NaN timestamps compare
        for col in ("timestamp_s", "pgn", "source", "destination", "priority", "channel", "kind", "frame_index"):
            assert getattr(oa, col).dtype == getattr(ob, col).dtype, col
        # Same open sessions, in the same (dict) order: later expiries record in that order.
        assert [list(t) for t in (fast.tp, fast.etp, fast.fast)] == [list(t) for t in (exact.tp, exact.etp, exact.fast)]
        assert repr(fast.summary()) == repr(exact.summary())
        out.append(ob)
    assert repr(fast.finish()) == repr(exact.finish())
    assert repr(fast.summary()) == repr(exact.summary())
    return exact, LongMessages.concat(out)


def _cut(chunk, cuts):
    cuts = [0] + sorted(cuts) + [len(chunk)]
    i = np.arange(len(chunk))
    return [chunk.select((i >= a) & (i < b)) for a, b in zip(cuts, cuts[1:])]


def bus_scenario(rnd) -> FrameChunk:
    """A small random bus: fast packets and BAMs (alone and as periodic streams, with
    colliding keys), RTS/CTS, ETP, single frames and noise on transport identifiers;
    frames shuffled, dropped, duplicated or cut short, time gaps beyond the timeouts,
    timestamps out of order, two channels."""
    rows = []  # (t, can_id, data, channel)
    sources = rnd.sample([0, 1, 3, 0x1C, 255], rnd.randint(1, 3))
    two_channels = rnd.random() < 0.3

    def burst(kind, src, start, dt, seq, size):
        if kind == "fast":
            pgn, dst = rnd.choice([(129029, 255), (129029, 255), (130823, 255), (126720, 3)])
            fa = fast_packet_frames(pgn, rnd.randbytes(size), src, rnd.randint(2, 7), seq, start, dt, dst)
        else:
            fa = bam_frames(rnd.choice([65251, 0xFECA]), rnd.randbytes(max(size, 9)), src, 7, start, dt)
        return [(float(t), int(c), bytes(d)) for t, c, d in zip(fa.timestamp_s, fa.can_id, fa.data)]

    for _ in range(rnd.randint(1, 7)):
        what = rnd.choice(["fast", "fast", "bam", "stream", "stream", "rts", "etp", "single", "noise"])
        src, start, ch = rnd.choice(sources), rnd.uniform(0, 3), (rnd.randint(0, 1) if two_channels else -1)
        dt = rnd.choice([0.0005, 0.002, 0.02, 0.3, 0.8])
        size = rnd.choice([0, 5, 6, 7, 13, 14, 40, 47, 100, 223])
        if what in ("fast", "bam"):
            frames = burst(what, src, start, dt, rnd.randint(0, 7), size)
        elif what == "stream":
            kind, seq, period = rnd.choice(["fast", "fast", "bam"]), rnd.randint(0, 7), rnd.choice([0.004, 0.1, 1.0])
            step = rnd.choice([0, 1])
            frames = [f for i in range(rnd.randint(2, 5)) for f in burst(kind, src, start + i * period, dt / 10, (seq + step * i) % 8, size)]
        elif what == "rts":
            frames = [(t + start, c, d) for t, c, d in rts_session(65251, rnd.randbytes(rnd.randint(9, 40)), src, rnd.choice([6, 255]), window=rnd.randint(1, 5))]
        elif what == "etp":
            frames = [(t + start, c, d) for t, c, d in etp_session(0xD700, rnd.randbytes(rnd.randint(1786, 1900)), src, 6)]
        elif what == "single":
            frames = [(start + 0.01 * i, 0x0CF00400, rnd.randbytes(8)) for i in range(rnd.randint(1, 10))]
        else:
            ids = [0x1CECFF00, 0x1CEBFF00, 0x18C80600, 0x18C70600, 0x0DF8051C, 0x1CECFF00 | src, 0x1CEBFF00 | src, 0x09F80100 | src]
            frames = [(start + 0.01 * i, rnd.choice(ids), rnd.randbytes(rnd.randint(0, 8))) for i in range(rnd.randint(1, 6))]
        op = rnd.random()
        if op < 0.1:
            rnd.shuffle(frames)
        elif op < 0.25 and len(frames) > 1:
            del frames[rnd.randrange(len(frames))]
        elif op < 0.35:
            frames += rnd.sample(frames, rnd.randint(1, len(frames)))
            frames.sort(key=lambda f: f[0])
        elif op < 0.45:
            i = rnd.randrange(len(frames))
            frames[i] = (frames[i][0], frames[i][1], frames[i][2][: rnd.randint(0, 7)])
        rows += [(t, c, d, ch) for t, c, d in frames]
    rows.sort(key=lambda r: r[0])
    for _ in range(rnd.choice([0, 0, 1, 3])):  # a few frames out of time order
        i = rnd.randrange(len(rows))
        j = min(len(rows) - 1, i + rnd.randint(1, 4))
        rows[i], rows[j] = rows[j], rows[i]
    if rows and rnd.random() < 0.15:  # a timestamp far ahead of the others, or none
        i = rnd.randrange(len(rows))
        rows[i] = (rows[i][0] + rnd.choice([10.0, np.nan, np.inf]),) + rows[i][1:]
    chunk = chunk_of([r[:3] for r in rows])
    chunk.channel = np.array([r[3] for r in rows], np.int16)
    return chunk


_TIMEOUT_CHOICES = [J1939_TIMEOUTS, None, Timeouts(t1=0.05, fast_packet=0.004)]


#: Examples of the vectorised-against-state-machine property: 300 with the slow tests
#: (``GTRAC_ID_SLOW_TESTS=1``, 10 s), 75 in the README's test command.
EQUIVALENCE_EXAMPLES = 300 if os.environ.get("GTRAC_ID_SLOW_TESTS") == "1" else 75


@settings(max_examples=EQUIVALENCE_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.randoms(use_true_random=False), st.sampled_from(_TIMEOUT_CHOICES), st.lists(st.integers(0, 10_000), max_size=5))
def test_vectorised_equals_state_machine(rnd, timeouts, cuts):
    chunk = bus_scenario(rnd)
    n = len(chunk)
    _fast_and_exact([chunk], timeouts=timeouts)
    _fast_and_exact(_cut(chunk, [c % (n + 1) for c in cuts]), timeouts=timeouts)
    if n <= 120:  # a session split at every position
        for at in range(1, n):
            _fast_and_exact(_cut(chunk, [at]), timeouts=timeouts)


@settings(max_examples=100, deadline=None)
@given(messages_st, st.randoms(use_true_random=False), st.integers(0, 30))
def test_vectorised_equals_state_machine_interleaved(msgs, rnd, drop):
    pool = []
    for i, (kind, src, payload, seq) in enumerate(msgs):
        fa = bam_frames(65251, payload, src) if kind == "bam" else fast_packet_frames(129029, payload, src, sequence=seq)
        q = _frames_of(fa)
        if i % 2:
            rnd.shuffle(q)
        pool.append(q)
    order = []
    while any(pool):
        q = rnd.choice([q for q in pool if q])
        order.append(q.pop(0))
    order = [f for f in order if rnd.random() > drop / 100]
    order += rnd.sample(order, min(len(order), drop // 10))
    chunk = chunk_of([(0.001 * i, c, d) for i, (c, d) in enumerate(order)])
    for at in range(0, len(chunk) + 1, max(1, len(chunk) // 25)):
        _fast_and_exact(_cut(chunk, [at]))


def test_vectorised_equals_state_machine_on_canboat_and_pcan(shared_data):
    d = shared_data / "canboat" / "analyzer-tests"
    for name in ("recombine-frames.in", "iso-tp-test.in", "iso-tp-large-payload-test.in"):
        chunk, _ = parse_plain(d / name)
        for timeouts in (J1939_TIMEOUTS, None):
            _fast_and_exact([chunk], timeouts=timeouts)
            _fast_and_exact([chunk.select(np.arange(len(chunk)) == i) for i in range(len(chunk))], timeouts=timeouts)
            for at in range(1, len(chunk)):
                _fast_and_exact(_cut(chunk, [at]), timeouts=timeouts)
    chunk, _ = read_trc(shared_data / "canboat" / "sample3_PCAN-View.trc")
    rng = np.random.default_rng(7)
    exact, msgs = _fast_and_exact([chunk])
    assert (msgs.pgn == 129029).sum() == 72
    for cuts in [[4001, 8003]] + [rng.integers(0, len(chunk), rng.integers(1, 40)).tolist() for _ in range(20)]:
        _fast_and_exact(_cut(chunk, cuts))
        _fast_and_exact(_cut(chunk, cuts), timeouts=None)


def test_vectorised_equals_state_machine_on_the_gtrac_bus():
    from gtrac_id.can.dbc import load_database
    from gtrac_id.sim.synthetic import SyntheticDrive, synthetic_bus

    chunk, _ = synthetic_bus(load_database(), SyntheticDrive(duration_s=30))
    rng = np.random.default_rng(3)
    keep = rng.random(len(chunk)) > 0.002  # lose a few frames
    for c in (chunk, chunk.select(keep)):
        exact, msgs = _fast_and_exact(_cut(c, list(range(997, len(c), 997))))
        assert len(msgs) > 30


def test_vectorised_replays_expiries_past_a_missing_timestamp():
    """A frame of a run expires what its time passes, also after a NaN timestamp."""
    a = _frames_of(fast_packet_frames(129029, bytes(range(47)), 0x1C, sequence=1))
    b = _frames_of(fast_packet_frames(129029, bytes(range(5)), 0x1D, sequence=0))  # one frame
    rows = [(0.0, *a[0]), (np.nan, 0x1CEBFF00, bytes(8)), (5.0, *b[0]), (0.5, *a[1]), (0.6, *a[2])]
    for timeouts in (J1939_TIMEOUTS, None):
        exact, msgs = _fast_and_exact([chunk_of(rows)], timeouts=timeouts)
        assert msgs.payload == [bytes(range(5))]
    assert exact.summary()["failed"]["incomplete"] == 1
