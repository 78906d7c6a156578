"""Encode the whole bus, write it in every format, decode it back: every channel comes back."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gtrac_id.can.dbc import load_database
from gtrac_id.can.io import write_log
from gtrac_id.bus.channels import CANONICAL_CHANNELS
from gtrac_id.decoding.pipeline import DecodeOptions, decode, decode_to_file
from gtrac_id.sim.synthetic import SyntheticDrive, synthetic_bus

DRIVE = SyntheticDrive(duration_s=20.0, setpoint_period_s=5.0)

# Resolution of each channel's field (DBC scale, in channel units) and its source PGN.
RESOLUTION = {
    "front_axle_angle_deg": (65296, "FrontAxleAngle", 0.01),
    "rear_axle_angle_cmd_deg": (65297, "RearAxleAngleCmd", 0.01),
    "engine_speed_rpm": (61444, "EngSpeed", 0.125),
    "engine_reference_torque_nm": (65251, "EngReferenceTorque", 1.0),
    "ground_speed_mps": (65097, "GroundBasedMachineSpeed", 0.001),
    "speed_cmd_mps": (65298, "TargetSpeed", 0.001),
    "drive_speed_ratio": (65299, "DriveSpeedRatio", 1e-5),
    "rear_wheel_speed_radps": (65299, "RearWheelSpeed", 1 / 256),
    "sog_mps": (129026, "SOG", 0.01),
}


@pytest.fixture(scope="module")
def bus():
    db = load_database()
    frames, signals = synthetic_bus(db, DRIVE)
    return db, frames, signals


@pytest.fixture(scope="module")
def logs(bus, tmp_path_factory):
    _, frames, _ = bus
    d = tmp_path_factory.mktemp("logs")
    paths = {}
    for suffix in (".log", ".asc", ".blf"):
        p = d / f"bus{suffix}"
        write_log(p, [frames])
        paths[suffix] = p
    return paths


def test_every_message_and_channel_comes_back(bus, logs):
    db, frames, signals = bus
    table, summary = decode(logs[".log"])
    assert summary["frames"] == len(frames) == summary["records"]
    assert summary["malformed_records"] == 0 and summary["unknown_frames"] == 0
    assert summary["decoded_frames"] + summary["transport_frames"] == summary["frames"]
    for ch in CANONICAL_CHANNELS:
        assert summary["samples"][ch] > 0, ch
    for ch, (pgn, sig, res) in RESOLUTION.items():
        t_true, values = signals[pgn]
        rows = table[table["pgn"] == pgn]
        assert np.allclose(rows["time_s"].to_numpy(), t_true, atol=1e-6), ch
        got = rows[ch].to_numpy()
        want = values[sig]
        if ch == "speed_cmd_mps":
            want = want * np.where(signals[pgn][1]["Direction"] == 0, -1, 1)
        assert np.abs(got - want).max() <= res / 2 + 1e-12, ch


def test_long_messages_are_stamped_with_their_last_frame(bus, logs):
    _, frames, signals = bus
    table, summary = decode(logs[".log"])
    ec1 = table[table["pgn"] == 65251]
    t_sample = signals[65251][0]
    assert len(ec1) == len(t_sample)
    assert np.allclose(ec1["time_s"].to_numpy(), t_sample, rtol=0, atol=1e-6)
    # Each 40-byte BAM is a TP.CM announcing 0x00FEE3, then 6 TP.DT frames 50 ms apart:
    # the message carries the time of its last frame, 0.30 s after the announcement.
    pgn = (frames.can_id >> 8) & 0x3FF00
    cm = (pgn == 0xEC00) & (frames.data[:, 0] == 32) & (frames.data[:, 5] == 0xE3) & (frames.data[:, 6] == 0xFE)
    assert np.allclose(frames.timestamp_s[cm] + 0.30, t_sample, rtol=0, atol=1e-6)
    assert summary["transport"]["completed"]["tp.bam"] == len(t_sample)
    pos = table[table["pgn"] == 129029]
    assert len(pos) == len(signals[129029][0])
    lat = signals[129029][1]["Latitude"]
    assert np.abs(pos["lat_deg"].to_numpy() - lat).max() < 1e-15 * 100


def test_formats_give_identical_tables(logs):
    # ASC writes times relative to its (local-time) header date, candump and BLF absolute
    # ones: each keeps its own clock, so times are compared from each log's first frame.
    tables = {}
    for s, p in logs.items():
        table, summary = decode(p)
        table["time_s"] -= summary["time_span_s"]["start"]
        tables[s] = table
    ref = tables[".log"]
    for s, t in tables.items():
        assert list(t.columns) == list(ref.columns)
        for c in ref.columns:
            if c == "time_s":
                assert np.allclose(t[c].to_numpy(), ref[c].to_numpy(), rtol=0, atol=2e-6), s
            else:
                np.testing.assert_array_equal(t[c].to_numpy(), ref[c].to_numpy(), err_msg=f"{s} {c}")


def test_xy_local_frame_matches_the_drive(bus, logs):
    table, summary = decode(logs[".log"])
    first = table.dropna(subset=["x_m"]).iloc[0]
    # The local frame's origin is the log's first valid fix, where the drive starts.
    assert first["x_m"] == 0.0 and first["y_m"] == 0.0
    pos = table[table["pgn"] == 129029].dropna(subset=["x_m"])
    # 9 ms after the first 129025 at 2 m/s, plus 129025's 1e-7 deg quantisation (about 1 cm).
    assert np.hypot(pos["x_m"].iloc[0], pos["y_m"].iloc[0]) < 0.03
    lf = summary["local_frame"]
    assert lf["lat0_deg"] == pytest.approx(DRIVE.lat0_deg, abs=1e-9)


def test_resampled_output_is_uniform(logs, tmp_path):
    out = tmp_path / "grid.parquet"
    decode_to_file(logs[".log"], out, rate_hz=50.0)
    t = pd.read_parquet(out)
    dt = np.diff(t["time_s"].to_numpy())
    assert np.allclose(dt, 0.02, rtol=0, atol=1e-6)  # float64 epoch seconds: ULP 2.4e-7 s
    # A 20 ms channel is complete on a 50 Hz grid; nothing is NaN inside its span.
    s = t["front_axle_angle_deg"].to_numpy()
    assert np.isfinite(s[1:-1]).all()


def test_cli_decode_summary_json_and_csv(logs, tmp_path):
    out = tmp_path / "o.csv"
    sj = tmp_path / "s.json"
    exe = Path(sys.executable).with_name("gtrac-id")
    r = subprocess.run([str(exe), "decode", str(logs[".asc"]), "-o", str(out), "--summary-json", str(sj)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    s = json.loads(sj.read_text())
    for key in ("records", "frames", "decoded_frames", "transport_frames", "unknown_frames", "malformed_records"):
        assert isinstance(s[key], int)
    assert s["records"] == s["frames"] + s["malformed_records"]
    assert s["frames"] == s["decoded_frames"] + s["transport_frames"] + s["unknown_frames"]
    assert {n["address"] for n in s["nodes"]} == {0x00, 0x03, 0x13, 0x1C, 0xF0, 0x80}
    csv = pd.read_csv(out)
    assert "time_s" in csv.columns and "yaw_rate_dps" in csv.columns
    health = {(m["pgn"], m["source_address"]): m for m in s["messages"]}
    steer = health[(65297, 0x80)]
    assert steer["period_s"] == pytest.approx(0.02) and steer["counter_jumps"] == 0
    assert steer["checksum_failures"] == 0 and steer["dropped_frames"] == 0


def test_several_logs_to_a_folder_and_symlinks(logs, tmp_path):
    link = tmp_path / "run_01.gen.asc"
    link.symlink_to(logs[".asc"])
    outdir = tmp_path / "out"
    exe = Path(sys.executable).with_name("gtrac-id")
    r = subprocess.run([str(exe), "decode", str(logs[".log"]), str(link), "-o", str(outdir), "-q",
                        "--summary-json", str(tmp_path / "s.json")], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in outdir.iterdir()) == ["bus.parquet", "run_01.gen.parquet"]
    s = json.loads((tmp_path / "s.json").read_text())
    assert len(s["logs"]) == 2 and s["frames"] == sum(x["frames"] for x in s["logs"])


def test_source_option_narrows_a_channel(logs):
    table, _ = decode(logs[".log"], options=DecodeOptions(sources={129025: 0x55}))
    assert table.loc[table["pgn"] == 129025].empty
    assert not table.loc[table["pgn"] == 129029].empty


def test_chunking_never_changes_the_result(bus, tmp_path):
    """Damaged lines mid-chunk and transport sessions cut by chunk edges: any chunk size
    gives the same table and the same accounting as the whole log read at once."""
    _, frames, _ = bus
    clean = tmp_path / "clean.log"
    write_log(clean, [frames])
    lines = clean.read_text().splitlines(keepends=True)
    damaged = tmp_path / "damaged.log"
    junk = ["garbage line\n", "(1781000001.000000) can0 18FEF100#0102\n".replace("0102", "010"), "\n", "# note\n"]
    out = []
    for i, line in enumerate(lines):
        out.append(line)
        if i % 997 == 500:
            out.append(junk[(i // 997) % len(junk)])
    damaged.write_text("".join(out))
    ref, ref_summary = decode(damaged, options=DecodeOptions(chunk_frames=1 << 20))
    for chunk_frames in (257, 4096, 65536):
        table, summary = decode(damaged, options=DecodeOptions(chunk_frames=chunk_frames))
        for key in ("records", "frames", "decoded_frames", "transport_frames", "unknown_frames", "malformed_records"):
            assert summary[key] == ref_summary[key], (chunk_frames, key)
        assert summary["transport"] == ref_summary["transport"]
        assert summary["messages"] == ref_summary["messages"]
        pd.testing.assert_frame_equal(table, ref)
    assert ref_summary["malformed_records"] > 0
