"""decode LOG -o OUT.mcap, read back with the mcap library: one message per decoded sample
on each group's topic with the decoded values, the GNSS track as foxglove.LocationFix,
and the raw frames as can_msgs/msg/Frame that decode back to the same table."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from gtrac_id import decode
from gtrac_id.geo import preferred_fixes
from gtrac_id.can.frames import FLAG_EXTENDED, FLAG_FD, FrameChunk, concat_chunks
from gtrac_id.can.io import read_log
from gtrac_id.cli import main
from gtrac_id.decoding.pipeline import DecodeOptions
from gtrac_id.decoding.mcap import GROUP_TOPICS, LOCATION_FIX_SCHEMA, LOCATION_TOPIC, RAW_TOPIC, cdr_frames, decode_to_mcap
from gtrac_id.analysis.logdata import read_log_data
from scale_helpers import DRIVE, write_synthetic

DURATION_S = 25.0


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    return write_synthetic(tmp_path_factory.mktemp("mcap") / "drive.log", duration_s=DURATION_S)


@pytest.fixture(scope="module")
def exported(log, tmp_path_factory):
    """The export, written with small chunks (1500 frames) so that GNSS epochs straddle them."""
    out = tmp_path_factory.mktemp("mcap_out") / "drive.mcap"
    summary = decode_to_mcap(log, out, options=DecodeOptions(chunk_frames=1500))
    from mcap.reader import make_reader

    by_topic: dict[str, list] = defaultdict(list)
    schemas = {}
    with open(out, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            by_topic[channel.topic].append(message)
            schemas[channel.topic] = (schema, channel)
    return out, summary, by_topic, schemas


def test_every_decoded_sample_is_one_message_with_its_values(log, exported):
    _, summary, by_topic, schemas = exported
    table, _ = decode(log)
    for topic in set(GROUP_TOPICS.values()):
        rows = table[table["pgn"].isin([p for p, t in GROUP_TOPICS.items() if t == topic])]
        msgs = [json.loads(m.data) for m in by_topic[topic]]
        assert len(msgs) == len(rows) > 0, topic
        assert summary["mcap"]["messages"][topic] == len(rows)
        schema, channel = schemas[topic]
        assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
        props = json.loads(schema.data)["properties"]
        channels = [c for c in props if c not in ("timestamp", "time_s", "pgn", "source_address")]
        np.testing.assert_array_equal([m["time_s"] for m in msgs], rows["time_s"].to_numpy())
        np.testing.assert_array_equal([m["pgn"] for m in msgs], rows["pgn"].to_numpy())
        np.testing.assert_array_equal([m["source_address"] for m in msgs], rows["source_address"].to_numpy())
        for c in channels:
            got = np.array([np.nan if m[c] is None else m[c] for m in msgs])
            np.testing.assert_array_equal(got, rows[c].to_numpy(), err_msg=f"{topic} {c}")
        # Log time is the sample's time in ns; the timestamp field says the same.
        ns = np.array([m.log_time for m in by_topic[topic]], np.int64)
        stamp = np.array([m["timestamp"]["sec"] * 10**9 + m["timestamp"]["nsec"] for m in msgs], np.int64)
        np.testing.assert_array_equal(ns, stamp)
        assert np.abs(ns / 1e9 - rows["time_s"].to_numpy()).max() < 1e-6


def test_messages_follow_their_schemas(exported):
    jsonschema = pytest.importorskip("jsonschema")
    _, _, by_topic, schemas = exported
    for topic, msgs in by_topic.items():
        if topic == RAW_TOPIC:
            continue
        schema = json.loads(schemas[topic][0].data)
        validator = jsonschema.Draft202012Validator(schema)
        for m in msgs[:: max(1, len(msgs) // 50)]:
            validator.validate(json.loads(m.data))
    assert json.loads(schemas[LOCATION_TOPIC][0].data) == LOCATION_FIX_SCHEMA
    assert schemas[LOCATION_TOPIC][0].name == "foxglove.LocationFix"


def test_the_gnss_track_is_one_location_fix_per_epoch(log, exported):
    _, _, by_topic, _ = exported
    table, _ = decode(log)
    pos = table[np.isfinite(table["lat_deg"].to_numpy())]
    keep = preferred_fixes(pos["time_s"].to_numpy(), pos["pgn"].to_numpy())
    best = pos[keep].sort_values("time_s", kind="stable")
    fixes = [json.loads(m.data) for m in by_topic[LOCATION_TOPIC]]
    # Each epoch once, at its best message, although small chunks split epochs.
    assert len(fixes) == len(best)
    assert len(fixes) == pytest.approx(10 * DURATION_S, abs=2)  # 10 Hz epochs (129029's 1 Hz among them)
    assert (best["pgn"] == 129029).sum() == pytest.approx(DURATION_S, abs=1)
    np.testing.assert_array_equal([f["latitude"] for f in fixes], best["lat_deg"].to_numpy())
    np.testing.assert_array_equal([f["longitude"] for f in fixes], best["lon_deg"].to_numpy())
    # Altitude: the latest 129029 altitude at or before the fix (the first one before any).
    ta, alt = read_log_data(log).signal(129029, "Altitude")
    k = np.searchsorted(ta, best["time_s"].to_numpy(), side="right") - 1
    np.testing.assert_array_equal([f["altitude"] for f in fixes], alt[np.maximum(k, 0)])
    # ... the synthetic receiver at the drive's 520 m (plus the curvature of the earth)
    assert max(abs(f["altitude"] - DRIVE.height_m) for f in fixes) < 1e-3
    assert {f["frame_id"] for f in fixes} == {"gnss"} and {f["position_covariance_type"] for f in fixes} == {0}
    assert all(len(f["position_covariance"]) == 9 for f in fixes)
    t = np.array([m.log_time for m in by_topic[LOCATION_TOPIC]])
    assert np.all(np.diff(t) > 0)


def test_raw_frames_are_ros2_can_frames_of_the_log(log, exported):
    from mcap_ros2.decoder import DecoderFactory

    _, summary, by_topic, schemas = exported
    frames = concat_chunks(list(read_log(log)))
    schema, channel = schemas[RAW_TOPIC]
    assert (schema.name, schema.encoding, channel.message_encoding) == ("can_msgs/msg/Frame", "ros2msg", "cdr")
    dec = DecoderFactory().decoder_for("cdr", schema)
    msgs = [dec(m.data) for m in by_topic[RAW_TOPIC]]
    assert len(msgs) == len(frames) == summary["frames"] == summary["mcap"]["messages"][RAW_TOPIC]
    np.testing.assert_array_equal([m.id for m in msgs], frames.can_id)
    np.testing.assert_array_equal([m.dlc for m in msgs], frames.dlc)
    assert all(m.is_extended for m in msgs) and not any(m.is_rtr or m.is_error for m in msgs)
    np.testing.assert_array_equal(np.array([list(m.data) for m in msgs], np.uint8), frames.data[:, :8])
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in msgs])
    assert np.abs(stamps - frames.timestamp_s).max() < 1e-6


def test_the_export_decodes_back_to_the_same_table(log, exported, tmp_path):
    out = exported[0]
    again, s_again = decode(out)
    table, s = decode(log)
    assert list(again.columns) == list(table.columns) and len(again) == len(table)
    for c in table.columns:
        if c == "time_s":
            assert np.abs(again[c].to_numpy() - table[c].to_numpy()).max() < 1e-6
        else:
            np.testing.assert_array_equal(again[c].to_numpy(), table[c].to_numpy(), err_msg=c)
    assert (s_again["frames"], s_again["decoded_frames"]) == (s["frames"], s["decoded_frames"])


def test_cdr_payloads_match_the_ros2_encoder_and_fd_frames_are_left_out():
    from mcap_ros2._dynamic import serialize_dynamic

    from gtrac_id.can.io.mcaplog import FRAME_MSGDEF

    data = np.zeros((3, 64), np.uint8)
    data[0, :8] = np.arange(1, 9)
    data[2, :8] = 7
    chunk = FrameChunk(timestamp_s=np.array([1_781_000_000.25, 1_781_000_001.0, 3.5]),
                       can_id=np.array([0x18FEF100, 0x123, 0x7FF], np.uint32),
                       flags=np.array([FLAG_EXTENDED, FLAG_FD, 0], np.uint8), dlc=np.array([8, 64, 3], np.uint8),
                       data=data, channel=np.full(3, -1, np.int16), channels=(), records=3)
    payloads, index = cdr_frames(chunk)
    assert index.tolist() == [0, 2]
    encode = serialize_dynamic("can_msgs/msg/Frame", FRAME_MSGDEF)["can_msgs/msg/Frame"]
    for row, i in zip(payloads, index):
        t = float(chunk.timestamp_s[i])
        ns = int(t) * 10**9 + round((t - int(t)) * 1e9)  # whole seconds first: exact
        ref = encode({"header": {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": ""},
                      "id": int(chunk.can_id[i]), "is_rtr": False, "is_extended": bool(chunk.flags[i] & FLAG_EXTENDED),
                      "is_error": False, "dlc": int(chunk.dlc[i]), "data": list(chunk.data[i, :8])})
        assert bytes(row) == bytes(ref)


def test_cli_writes_mcap_and_refuses_a_rate(log, tmp_path, capsys):
    out = tmp_path / "o.mcap"
    assert main(["decode", str(log), "-o", str(out), "-q"]) == 0
    assert out.read_bytes()[:8] == b"\x89MCAP0\r\n"
    assert main(["decode", str(log), "-o", str(tmp_path / "r.mcap"), "--rate", "10"]) == 2
    assert "MCAP holds the native-rate samples" in capsys.readouterr().err
