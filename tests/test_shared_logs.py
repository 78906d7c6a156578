"""Real logs that no one here wrote (../shared/data), decoded and checked against
canboat's reference decode, hand decoding of the standard's byte layout, and pysobus."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from gtrac_id.can.dbc import load_database
from gtrac_id.can.frames import FLAG_EXTENDED, FrameChunk
from gtrac_id.can.stream import LogDecoder
from gtrac_id.decoding.pipeline import decode


def _reference(path):
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _check_positions(table, refs, pgn, time_of, raw_scale, tol_deg):
    """tol_deg against the reference's raw integer field; canboat's printed 7 decimals
    agree within half their last digit."""
    rows = table[table["pgn"] == pgn]
    want = [r for r in refs if r["pgn"] == pgn]
    assert len(rows) == len(want) > 0
    t = rows["time_s"].to_numpy()
    lat = rows["lat_deg"].to_numpy()
    lon = rows["lon_deg"].to_numpy()
    sa = rows["source_address"].to_numpy()
    for i, r in enumerate(want):
        assert t[i] == pytest.approx(time_of(r), abs=1e-6)
        assert sa[i] == r["src"]
        if r["latitude"] is None:
            assert math.isnan(lat[i]) and math.isnan(lon[i])
        else:
            assert abs(lat[i] - r["latitude"]) <= 5.0001e-8 and abs(lon[i] - r["longitude"]) <= 5.0001e-8
            assert abs(lat[i] - r["latitude_raw"] * raw_scale) <= tol_deg
            assert abs(lon[i] - r["longitude_raw"] * raw_scale) <= tol_deg
    return rows


def test_candump_sample3_positions_equal_canboat(shared_data):
    table, summary = decode(shared_data / "canboat" / "candumpSample3.txt")
    refs = _reference(shared_data / "reference" / "candumpSample3.gnss-reference.jsonl")
    _check_positions(table, refs, 129025, lambda r: float(r["log_ts"]), 1e-7, 1e-7)
    assert summary["records"] == summary["frames"] == 2368 and summary["malformed_records"] == 0


def test_pcan_trc_positions_equal_canboat_and_sentinels_are_nan(shared_data):
    table, summary = decode(shared_data / "canboat" / "sample3_PCAN-View.trc")
    refs = _reference(shared_data / "reference" / "sample3_PCAN-View.gnss-reference.jsonl")
    # A .trc time is the offset from $STARTTIME (local time): seconds from the trace start.
    rapid = _check_positions(table, refs, 129025, lambda r: float(r["log_ts"]) / 1000.0, 1e-7, 1e-7)
    full = _check_positions(table, refs, 129029, lambda r: float(r["log_ts"]) / 1000.0, 1e-16, 1e-9)
    assert np.isfinite(rapid["lat_deg"]).sum() == 100 and np.isnan(rapid["lat_deg"]).sum() == 617
    assert np.isfinite(full["lat_deg"]).sum() == 10 and np.isnan(full["lat_deg"]).sum() == 62
    assert summary["frames"] == 12274 and summary["records"] == 12274
    assert summary["transport"]["completed"]["fast"] >= 72


_LINE = re.compile(r"^\((\d+\.\d+)\) \S+ ([0-9A-F]{8})#([0-9A-F]*)$")


def _candump_frames(path):
    out = []
    for line in path.read_text().splitlines():
        m = _LINE.match(line.strip())
        if m:
            out.append((float(m.group(1)), int(m.group(2), 16), bytes.fromhex(m.group(3))))
    return out


def _pgn(can_id):
    pgn = (can_id >> 8) & 0x3FFFF
    return pgn & 0x3FF00 if ((pgn >> 8) & 0xFF) < 240 else pgn


@pytest.mark.parametrize("name", ["transmission3withOffSeat", "noStartInGear1"])
def test_john_deere_engine_speed_and_reference_torque(shared_data, name):
    log = shared_data / "tractorhacking" / f"{name}.candump.log"
    frames = _candump_frames(log)
    # EEC1 engine speed, SPN 190: bytes 4-5 (1-based), 0.125 rpm/bit.
    eec1 = [(t, d) for t, i, d in frames if _pgn(i) == 61444]
    want_rpm = [((d[3] | d[4] << 8) * 0.125) if (d[3] | d[4] << 8) < 0xFE00 else math.nan for _, d in eec1]
    # EC1 by TP: rebuild each session's payload by hand (TP.CM BAM/RTS for 0x00FEE3,
    # then TP.DT packets 1..n of 7 bytes) and read SPN 544, bytes 20-21 (1-based), 1 Nm/bit.
    sessions, open_ = [], {}
    for t, i, d in frames:
        p, sa = _pgn(i), i & 0xFF
        if p == 60416 and d[0] in (16, 32) and d[5:8] == bytes([0xE3, 0xFE, 0x00]):
            open_[sa] = {"size": d[1] | d[2] << 8, "n": d[3], "packets": {}}
        elif p == 60160 and sa in open_:
            s = open_[sa]
            s["packets"][d[0]] = d[1:8]
            if len(s["packets"]) == s["n"]:
                payload = b"".join(s["packets"][k] for k in range(1, s["n"] + 1))[: s["size"]]
                sessions.append((t, payload[19] | payload[20] << 8))
                del open_[sa]
    assert len(sessions) >= 3
    table, summary = decode(log)
    got = table[table["pgn"] == 61444]
    assert len(got) == len(eec1) > 600
    np.testing.assert_array_equal(got["engine_speed_rpm"].to_numpy(), np.array(want_rpm))
    np.testing.assert_allclose(got["time_s"].to_numpy(), [t for t, _ in eec1], rtol=0, atol=1e-6)
    ec1 = table[table["pgn"] == 65251]
    assert [(round(t, 6), v) for t, v in zip(ec1["time_s"], ec1["engine_reference_torque_nm"])] == [
        (round(t, 6), float(v)) for t, v in sessions
    ]
    assert summary["records"] == len(frames) == summary["frames"]
    nodes = {n["address"]: n for n in summary["nodes"]}
    assert {n["manufacturer_code"] for n in nodes.values()} == {33}


def test_john_deere_csv_decodes_like_its_candump(shared_data):
    a, sa = decode(shared_data / "tractorhacking" / "noStartInGear1.csv")
    b, sb = decode(shared_data / "tractorhacking" / "noStartInGear1.candump.log")
    for key in ("records", "frames", "decoded_frames", "transport_frames", "unknown_frames"):
        assert sa[key] == sb[key], key
    np.testing.assert_array_equal(a["engine_speed_rpm"].to_numpy(), b["engine_speed_rpm"].to_numpy())
    # The CSV has 1 ms resolution from the first frame; the candump keeps those times.
    np.testing.assert_allclose(a["time_s"].to_numpy(), b["time_s"].to_numpy(), rtol=0, atol=6e-4)


def _pysobus_chunk(path):
    ts, ids, datas = [], [], []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        fields = line.split("\t")
        ts.append(float(fields[0]))
        ids.append(int(fields[1][:8], 16))
        datas.append(np.frombuffer(bytes.fromhex(fields[1][8:24]), np.uint8))
    n = len(ts)
    return FrameChunk(
        timestamp_s=np.array(ts), can_id=np.array(ids, np.uint32), flags=np.full(n, FLAG_EXTENDED, np.uint8),
        dlc=np.full(n, 8, np.uint8), data=np.array(datas), channel=np.full(n, -1, np.int16), records=n,
    ), [json.loads(line.split("\t")[3]) for line in path.read_text().splitlines() if line.strip()]


@pytest.mark.parametrize("name", ["jd.txt", "case.txt"])
def test_pysobus_vectors(shared_data, name):
    chunk, expected = _pysobus_chunk(shared_data / "pysobus" / name)
    dec = LogDecoder(load_database())
    msgs = {m.pgn: m for m in dec.feed(chunk)}
    vp = msgs[65267]
    assert vp.signals["Latitude"][0] == pytest.approx(43.5670333, abs=1e-9)
    assert vp.signals["Longitude"][0] == pytest.approx(-83.4225806, abs=1e-9)
    if name == "case.txt":
        want = [e for e in expected if e and "Latitude" in e and len(e) == 2][-1]
        pos = msgs[129029]
        assert pos.signals["Latitude"][0] == pytest.approx(want["Latitude"], abs=1e-12)
        assert pos.signals["Longitude"][0] == pytest.approx(want["Longitude"], abs=1e-12)
        assert pos.signals["NumberOfSVs"][0] == 9 and pos.signals["HDOP"][0] == pytest.approx(0.99)
        assert pos.signals["Altitude"][0] == pytest.approx(169.557713, abs=1e-6)
        stations = pos.extra["reference_stations"]
        assert list(stations["station_id"]) == [133] and list(stations["age_s"]) == pytest.approx([7.0])
        assert pos.time_s[0] == chunk.timestamp_s[-2]  # stamped with its last frame
