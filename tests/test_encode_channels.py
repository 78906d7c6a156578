"""Canonical channels -> frames -> log -> decode: every channel comes back (encode_channels)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from gtrac_id.geo import LocalFrame
from gtrac_id.can import j1939
from gtrac_id.can.dbc import load_database
from gtrac_id.can.decode import decode_message
from gtrac_id.can.encode import BUS_SCHEDULE
from gtrac_id.bus.encode_channels import (
    DEFAULT_START_S,
    ChannelNoise,
    default_node_names,
    encode_run,
    sample_times,
)
from gtrac_id.can.io import write_log
from gtrac_id.decoding.pipeline import DecodeOptions, decode

START = DEFAULT_START_S
DT = 0.001

# Resolution of each channel's field, in channel units, per carrying PGN (the project
# DBC's scales, converted by hand: this table is the test's own reading of the conventions).
DEG_PER_RAD = 180.0 / np.pi
RES = {
    ("front_axle_angle_deg", 65296): 0.01,
    ("rear_axle_angle_deg", 65296): 0.01,
    ("front_axle_angle_cmd_deg", 65297): 0.01,
    ("rear_axle_angle_cmd_deg", 65297): 0.01,
    ("engine_speed_rpm", 61444): 0.125,
    ("engine_torque_pct", 61444): 1.0,
    ("engine_reference_torque_nm", 65251): 1.0,
    ("wheel_speed_mps", 65096): 0.001,
    ("ground_speed_mps", 65097): 0.001,
    ("speed_cmd_mps", 65298): 0.001,
    ("lat_deg", 129025): 1e-7,
    ("lon_deg", 129025): 1e-7,
    ("lat_deg", 65267): 1e-7,
    ("lon_deg", 65267): 1e-7,
    ("lat_deg", 129029): 1e-16,
    ("lon_deg", 129029): 1e-16,
    ("heading_deg", 127250): 1e-4 * DEG_PER_RAD,
    ("course_deg", 129026): 1e-4 * DEG_PER_RAD,
    ("sog_mps", 129026): 0.01,
    ("yaw_rate_dps", 61449): 2.0**-13 * DEG_PER_RAD,
    ("ay_mps2", 61449): 2.0**-11,
    ("ax_mps2", 61449): 0.1,
    ("drive_speed_ratio", 65299): 1e-5,
    ("front_wheel_speed_radps", 65299): 1 / 256,
    ("rear_wheel_speed_radps", 65299): 1 / 256,
    ("curvature_cmd_per_m", 44288): 0.25e-3,
    ("curvature_per_m", 44032): 0.25e-3,
}


def smooth_run(duration_s: float = 20.0) -> dict[str, np.ndarray]:
    """Smooth channels on a 1 ms grid: speeds that reverse (t in 5.2..15.7 s), turns both
    ways, heading and course through north (358 -> 2 deg)."""
    t = np.round(np.arange(0.0, duration_s + DT / 2, DT), 9)
    w = 0.3
    v = 2.0 * np.cos(w * t)
    return {
        "time_s": t,
        "front_axle_angle_deg": 20.0 * np.sin(0.5 * t),
        "rear_axle_angle_deg": -6.0 * np.sin(0.5 * t),
        "front_axle_angle_cmd_deg": 22.0 * np.sin(0.5 * t + 0.1),
        "rear_axle_angle_cmd_deg": -7.0 * np.sin(0.5 * t + 0.1),
        "engine_speed_rpm": 1500.0 + 300.0 * np.sin(0.2 * t),
        "engine_torque_pct": 40.0 + 30.0 * np.sin(0.25 * t),
        "engine_reference_torque_nm": np.full(t.size, 560.0),
        "wheel_speed_mps": 1.03 * v,
        "ground_speed_mps": v,
        "speed_cmd_mps": 2.0 * np.cos(w * t + 0.05),
        "lat_deg": 47.47 + 2e-5 * np.sin(0.1 * t),
        "lon_deg": 11.99 + 3e-5 * np.sin(0.07 * t),
        "heading_deg": np.mod(358.0 + 0.2 * t, 360.0),
        "course_deg": np.mod(358.5 + 0.2 * t, 360.0),
        "sog_mps": np.abs(v),
        "yaw_rate_dps": 8.0 * np.sin(0.4 * t),
        "ax_mps2": -2.0 * w * np.sin(w * t),
        "ay_mps2": 1.5 * np.sin(0.4 * t),
        "drive_speed_ratio": 0.02 + 0.005 * np.sin(0.2 * t),
        "front_wheel_speed_radps": v / 0.65,
        "rear_wheel_speed_radps": v / 0.80,
        "curvature_cmd_per_m": 0.12 * np.sin(0.4 * t + 0.1),
        "curvature_per_m": 0.1 * np.sin(0.4 * t),
    }


@pytest.fixture(scope="module")
def db():
    return load_database()


@pytest.fixture(scope="module")
def clean(db, tmp_path_factory):
    run = smooth_run()
    frames = encode_run(db, run, start_s=START)
    path = tmp_path_factory.mktemp("enc") / "run.log"
    write_log(path, [frames])
    table, summary = decode(path)
    return run, frames, table, summary


def _truth(run, channel, t_rel):
    from gtrac_id.bus.encode_signals import HELD_CHANNELS

    v = run[channel]
    if channel in HELD_CHANNELS:  # a command holds until the next: its last value at or before t
        k = np.clip(np.searchsorted(run["time_s"], t_rel + 1e-9, side="right") - 1, 0, v.size - 1)
        return v[k]
    if channel in ("heading_deg", "course_deg"):
        return np.mod(np.interp(t_rel, run["time_s"], np.unwrap(v, period=360.0)), 360.0)
    return np.interp(t_rel, run["time_s"], v)


def _error(channel, got, want):
    d = got - want
    if channel in ("heading_deg", "course_deg"):
        d = (d + 180.0) % 360.0 - 180.0
    return np.abs(d)


def _rows(table, pgn):
    return table[table["pgn"] == pgn]


def test_every_channel_comes_back_within_half_a_step(clean):
    run, _, table, _ = clean
    for (channel, pgn), res in RES.items():
        rows = _rows(table, pgn)
        assert len(rows) > 0, (channel, pgn)
        t_rel = rows["time_s"].to_numpy() - START
        t_grid = np.round(t_rel, 6)  # the log keeps microseconds
        assert np.abs(t_rel - t_grid).max() < 1e-6
        got = rows[channel].to_numpy()
        assert np.isfinite(got).all(), (channel, pgn)
        want = _truth(run, channel, t_grid)
        tol = res / 2 + 4 * np.spacing(np.abs(want)) + 1e-12
        err = _error(channel, got, want)
        assert (err <= tol).all(), (channel, pgn, err.max(), res / 2)


def test_messages_come_exactly_at_their_periods(clean):
    run, _, table, summary = clean
    health = {(m["pgn"], m["source_address"]): m for m in summary["messages"]}
    for pgn, sched in BUS_SCHEDULE.items():
        rows = _rows(table, pgn)
        t = rows["time_s"].to_numpy() - START
        want = sample_times(pgn, 0.0, float(run["time_s"][-1]))
        assert t.size == want.size, pgn
        assert np.abs(t - want).max() < 1e-6, pgn
        assert np.abs(np.diff(t) - sched.period_s).max() < 1e-6, pgn
        assert (rows["source_address"] == sched.source_address).all()
        h = health[(pgn, sched.source_address)]
        assert h["period_s"] == pytest.approx(sched.period_s, abs=1e-6)
        assert h["dropped_frames"] == 0 and h["counter_jumps"] == 0 and h["checksum_failures"] == 0, pgn


def test_frame_accounting(clean, db):
    run, frames, _, summary = clean
    n_ec1 = sample_times(65251, 0.0, 20.0).size
    n_gnss = sample_times(129029, 0.0, 20.0).size
    assert frames.records == len(frames)
    assert summary["records"] == summary["frames"] == len(frames)
    assert summary["malformed_records"] == 0 and summary["unknown_frames"] == 0
    assert summary["decoded_frames"] + summary["transport_frames"] + summary["unknown_frames"] == summary["frames"]
    # EC1: TP.CM + 6 TP.DT; 129029 (43 bytes): 7 fast-packet frames.
    assert summary["transport_frames"] == 7 * n_ec1 + 7 * n_gnss
    assert summary["transport"]["completed"]["tp.bam"] == n_ec1
    assert summary["transport"]["completed"]["fast"] == n_gnss
    singles = sum(sample_times(p, 0.0, 20.0).size for p, s in BUS_SCHEDULE.items() if s.transport == "single")
    assert summary["decoded_frames"] == singles + len(default_node_names())
    # Address claims first, every node of the bus (can/encode.NODE_ADDRESSES).
    assert {n["address"] for n in summary["nodes"]} == {0x00, 0x03, 0x13, 0x1C, 0xF0, 0x80}
    first = frames.select(np.arange(6))
    assert (j1939.pgn_of(first.can_id) == j1939.PGN_ADDRESS_CLAIMED).all()
    assert np.all(np.diff(frames.timestamp_s) >= 0)


def _frames_of(frames, pgn):
    return frames.select(j1939.pgn_of(frames.can_id) == pgn)


def test_reverse_sets_the_direction_bits(clean, db):
    run, frames, table, _ = clean
    for pgn, channel, signal, direction in (
        (65096, "wheel_speed_mps", "WheelBasedMachineSpeed", "WheelBasedMachineDirection"),
        (65097, "ground_speed_mps", "GroundBasedMachineSpeed", "GroundBasedMachineDirection"),
        (65298, "speed_cmd_mps", "TargetSpeed", "Direction"),
    ):
        f = _frames_of(frames, pgn)
        sig = decode_message(db.messages_by_pgn[pgn], f.data[:, :8])
        truth = _truth(run, channel, np.round(f.timestamp_s - START, 6))
        reverse = truth < -0.001
        assert reverse.sum() > 10 and (~reverse).sum() > 10
        assert (sig[direction][reverse] == 0).all() and (sig[direction][truth > 0.001] == 1).all()
        assert (sig[signal] >= 0).all()  # the wire carries the magnitude
        got = _rows(table, pgn)[channel].to_numpy()
        assert (got[reverse] < 0).all(), channel


def test_left_turn_keeps_its_sign(db, tmp_path):
    """A steady left turn: positive yaw rate, curvature, lateral acceleration and front
    axle angle (ISO 8855); on the wire ISO 11783-7 curvature is negative (positive right)."""
    t = np.arange(0.0, 2.0 + DT / 2, DT)
    run = pd.DataFrame(
        {
            "yaw_rate_dps": 9.0,
            "ay_mps2": 0.6,
            "curvature_per_m": 0.08,
            "curvature_cmd_per_m": 0.09,
            "front_axle_angle_deg": 12.0,
            "rear_axle_angle_deg": -4.0,
        },
        index=pd.Index(t, name="time_s"),
    )
    frames = encode_run(db, run)
    gms = decode_message(db.messages_by_pgn[44032], _frames_of(frames, 44032).data[:, :8])
    assert np.allclose(gms["EstimatedCurvature"], -80.0)  # 1/km, positive right
    gsc = decode_message(db.messages_by_pgn[44288], _frames_of(frames, 44288).data[:, :8])
    assert np.allclose(gsc["CurvatureCmd"], -90.0)
    vdc2 = decode_message(db.messages_by_pgn[61449], _frames_of(frames, 61449).data[:, :8])
    assert np.allclose(vdc2["YawRate"], np.radians(9.0), atol=2**-13)
    write_log(tmp_path / "left.log", [frames])
    table, _ = decode(tmp_path / "left.log")
    for channel, value, res in (
        ("yaw_rate_dps", 9.0, 2.0**-13 * DEG_PER_RAD),
        ("ay_mps2", 0.6, 2.0**-11),
        ("curvature_per_m", 0.08, 0.25e-3),
        ("curvature_cmd_per_m", 0.09, 0.25e-3),
        ("front_axle_angle_deg", 12.0, 0.01),
        ("rear_axle_angle_deg", -4.0, 0.01),
    ):
        got = table[channel].dropna().to_numpy()
        assert got.size > 0 and np.abs(got - value).max() <= res / 2 + 1e-12, channel
    # Only the messages whose channels the run has (and the claims) are sent.
    assert set(table["pgn"].unique()) == {44032, 44288, 61449, 65296}


def test_heading_wraps_through_north(db, tmp_path):
    # 359 -> 1 deg, through north just before a sample (the 1 ms grid step that holds the
    # wrap then holds a sample: interpolating it without unwrapping would give ~324 deg).
    t = np.arange(0.0, 4.0 + DT / 2, DT)
    cross = {"heading_deg": 2.0 + sample_times(127250, 0, 1)[0], "course_deg": 2.0 + sample_times(129026, 0, 1)[0]}
    run = {"time_s": t, **{c: np.mod(360.0 + 0.5 * (t - tc + 1e-5), 360.0) for c, tc in cross.items()}}
    frames = encode_run(db, run)
    write_log(tmp_path / "north.log", [frames])
    table, _ = decode(tmp_path / "north.log")
    for channel, tc in cross.items():
        rows = table.dropna(subset=[channel])
        tt = np.round(rows["time_s"].to_numpy() - START, 6)
        want = np.mod(360.0 + 0.5 * (tt - tc + 1e-5), 360.0)
        v = rows[channel].to_numpy()
        assert ((v >= 0) & (v < 360)).all()
        assert ((v > 358.9) | (v < 1.1)).all()  # never the long way round through 180
        assert (v < 1.0).sum() > 10 and (v > 359.0).sum() > 10
        assert np.any(np.isclose(tt, tc, atol=1e-9))
        assert _error(channel, v, want).max() <= 0.5e-4 * DEG_PER_RAD + 1e-9


def test_positions_from_x_y_and_an_origin(db, tmp_path):
    origin = LocalFrame(47.47, 11.99, 520.0)
    t = np.arange(0.0, 10.0 + DT / 2, DT)
    radius = 8.0
    run = {"time_s": t, "x_m": radius * np.sin(0.25 * t), "y_m": radius * (1 - np.cos(0.25 * t))}
    frames = encode_run(db, run, origin=origin)
    write_log(tmp_path / "xy.log", [frames])
    table, _ = decode(tmp_path / "xy.log", options=DecodeOptions(frame=origin))
    for pgn, tol in ((129025, 0.006), (65267, 0.006), (129029, 1e-6)):
        rows = _rows(table, pgn)
        assert len(rows) > 0
        tt = np.round(rows["time_s"].to_numpy() - START, 6)
        dx = rows["x_m"].to_numpy() - np.interp(tt, t, run["x_m"])
        dy = rows["y_m"].to_numpy() - np.interp(tt, t, run["y_m"])
        assert np.abs(dx).max() < tol and np.abs(dy).max() < tol, pgn
    with pytest.raises(ValueError, match="origin"):
        encode_run(db, run, messages=[129025])


def test_noise_statistics_are_as_asked_and_seeded(db, tmp_path):
    t = np.arange(0.0, 200.0 + DT / 2, DT)
    run = {
        "time_s": t,
        "front_axle_angle_deg": 10.0 + 0.5 * np.sin(0.05 * t),
        "yaw_rate_dps": np.full(t.size, 3.0),
        "engine_speed_rpm": np.full(t.size, 1600.0),
        "lat_deg": np.full(t.size, 47.47),
        "lon_deg": np.full(t.size, 11.99),
        "front_axle_angle_cmd_deg": np.full(t.size, 10.0),
    }
    noise = ChannelNoise(front_axle_angle_deg=0.05, yaw_rate_dps=0.1, engine_speed_rpm=3.0, position_m=0.01)
    frames = encode_run(db, run, noise=noise, seed=11)
    again = encode_run(db, run, noise=noise, seed=11)
    other = encode_run(db, run, noise=noise, seed=12)
    np.testing.assert_array_equal(frames.data, again.data)
    np.testing.assert_array_equal(frames.timestamp_s, again.timestamp_s)
    assert not np.array_equal(frames.data, other.data)
    write_log(tmp_path / "noisy.log", [frames])
    frame = LocalFrame(47.47, 11.99, 0.0)
    table, _ = decode(tmp_path / "noisy.log", options=DecodeOptions(frame=frame))
    for channel, pgn, sd, res in (
        ("front_axle_angle_deg", 65296, 0.05, 0.01),
        ("yaw_rate_dps", 61449, 0.1, 2.0**-13 * DEG_PER_RAD),
        ("engine_speed_rpm", 61444, 3.0, 0.125),
        ("x_m", 129029, 0.01, 0.0),  # 129029 positions at 1e-16 deg: no quantisation
        ("y_m", 129029, 0.01, 0.0),
    ):
        rows = _rows(table, pgn)
        got = rows[channel].to_numpy()
        if channel in ("x_m", "y_m"):
            want = 0.0
        else:
            want = np.interp(np.round(rows["time_s"].to_numpy() - START, 6), t, run[channel])
        err = got - want
        expected = np.sqrt(sd**2 + res**2 / 12)  # noise, then the encoding's rounding
        assert abs(err.std() - expected) < 0.1 * expected, channel
        assert abs(err.mean()) < 4 * expected / np.sqrt(err.size) + res / 2, channel
    # A command is never noisy.
    cmd = _rows(table, 65297)["front_axle_angle_cmd_deg"].to_numpy()
    assert np.all(cmd == 10.0)


def test_drop_fraction_drops_whole_messages_and_health_sees_them(db, tmp_path):
    run = smooth_run(60.0)
    full = encode_run(db, run, seed=5)
    frames = encode_run(db, run, seed=5, drop_fraction=0.1)
    claims = len(default_node_names())
    fraction = 1 - (len(frames) - claims) / (len(full) - claims)
    assert abs(fraction - 0.1) < 0.015
    write_log(tmp_path / "lossy.log", [frames])
    table, summary = decode(tmp_path / "lossy.log")
    assert summary["records"] == summary["frames"] == len(frames)
    # No session is ever cut: every BAM and fast packet that starts completes.
    tr = summary["transport"]
    assert sum(tr["failed"].values()) == 0 and tr["open_sessions"] == 0
    assert summary["decoded_frames"] + summary["transport_frames"] == summary["frames"]
    health = {(m["pgn"], m["source_address"]): m for m in summary["messages"]}
    total_dropped = 0
    for pgn, sched in BUS_SCHEDULE.items():
        want = sample_times(pgn, 0.0, 60.0)
        got = np.round(_rows(table, pgn)["time_s"].to_numpy() - START, 6)
        kept = np.isin(np.round(want, 6), got)
        assert kept.sum() == got.size, pgn  # the survivors are exactly on the schedule
        inside = np.flatnonzero(kept)
        lost = ~kept[inside[0]: inside[-1] + 1]  # losses between the first and last kept
        h = health[(pgn, sched.source_address)]
        assert h["dropped_frames"] == int(lost.sum()), pgn
        total_dropped += int((~kept).sum()) * (7 if sched.transport != "single" else 1)
        if pgn in (65296, 65297, 65298, 65299):
            runs = int(np.count_nonzero(np.diff(lost.astype(np.int8)) == 1) + lost[0])
            assert h["counter_jumps"] == runs, pgn
            assert h["checksum_failures"] == 0
    assert len(full) - len(frames) == total_dropped
    # The noise (none here) and the schedule do not depend on the losses.
    assert _rows(table, 65296)["front_axle_angle_deg"].notna().all()


def test_status_fields_and_missing_values(db, tmp_path):
    t = np.arange(0.0, 1.0 + DT / 2, DT)
    state = np.where(t < 0.5, 1.0, 2.0)
    angle = np.where((t > 0.2) & (t < 0.3), np.nan, 5.0)
    run = {
        "time_s": t,
        "front_axle_angle_deg": angle,
        "rear_axle_angle_deg": 0.0,
        "front_axle_angle_cmd_deg": 5.0,
        "speed_cmd_mps": -1.2,
        "curvature_per_m": 0.0,
        "steer_state": state,
        "steer_mode_cmd": 1.0,
        "command_status": 0.0,
        "max_accel_mps2": 0.4,
    }
    frames = encode_run(db, run)
    ass = _frames_of(frames, 65296)
    s = decode_message(db.messages_by_pgn[65296], ass.data[:, :8])
    tt = ass.timestamp_s - START
    assert np.array_equal(s["SteerState"], np.where(tt < 0.5, 1.0, 2.0))
    assert (s["SteerMode"] == 1).all()  # follows the commanded mode
    assert np.array_equal(np.isnan(s["FrontAxleAngle"]), (tt > 0.2) & (tt < 0.3))  # NaN -> not available
    assert np.array_equal(s["Counter"], np.arange(tt.size) % 16)
    cmd = decode_message(db.messages_by_pgn[65297], _frames_of(frames, 65297).data[:, :8])
    assert (cmd["SteerModeCmd"] == 1).all() and (cmd["CommandStatus"] == 0).all()
    assert np.isnan(cmd["RearAxleAngleCmd"]).all()  # not in the run: not available
    spd = decode_message(db.messages_by_pgn[65298], _frames_of(frames, 65298).data[:, :8])
    assert np.allclose(spd["MaxAcceleration"], 0.4) and (spd["Direction"] == 0).all()
    gms_f = _frames_of(frames, 44032)
    gms = decode_message(db.messages_by_pgn[44032], gms_f.data[:, :8])
    ready = np.where(gms_f.timestamp_s - START < 0.5, 1.0, 0.0)
    assert np.array_equal(gms["GuidanceSteeringSystemReadiness"], ready)  # a fault: not ready
    write_log(tmp_path / "status.log", [frames])
    _, summary = decode(tmp_path / "status.log")
    health = {(m["pgn"], m["source_address"]): m for m in summary["messages"]}
    assert health[(65297, 0x80)]["checksum_failures"] == 0 and health[(65298, 0x80)]["checksum_failures"] == 0


def test_inputs_are_the_inverse_of_channels_py():
    from gtrac_id.bus.encode_channels import MESSAGE_CHANNEL_INPUTS
    from gtrac_id.bus.channels import MESSAGE_CHANNELS

    assert set(MESSAGE_CHANNEL_INPUTS) == set(MESSAGE_CHANNELS) == set(BUS_SCHEDULE)
    for pgn, specs in MESSAGE_CHANNELS.items():
        assert set(MESSAGE_CHANNEL_INPUTS[pgn]) == {s.channel for s in specs}, pgn


def test_a_decoded_table_with_extra_columns_is_a_run(db):
    run = pd.DataFrame(smooth_run(1.0))
    run["pgn"] = 0
    run["test"] = "turn_20_0"  # metadata columns are ignored
    assert len(encode_run(db, run)) == len(encode_run(db, smooth_run(1.0)))


def test_bad_inputs(db):
    with pytest.raises(ValueError, match="time_s"):
        encode_run(db, {"yaw_rate_dps": np.zeros(3)})
    with pytest.raises(ValueError, match="increasing"):
        encode_run(db, {"time_s": np.array([0.0, 0.0, 1.0]), "yaw_rate_dps": np.zeros(3)})
    with pytest.raises(ValueError, match="drop_fraction"):
        encode_run(db, smooth_run(1.0), drop_fraction=1.0)


def test_sample_times_phase_locked_to_an_anchor():
    # every whole period from the anchor, backwards too, inside the run's span
    t = sample_times(65296, 1.0, 2.0, anchor_s=5.0123)
    assert t[0] == pytest.approx(1.0123, abs=1e-9) and t[-1] == pytest.approx(1.9923, abs=1e-9)
    assert np.allclose(np.diff(t), 0.020, atol=1e-9) and t.size == 50
    t = sample_times(129029, 0.0, 10.0, anchor_s=0.25, period_s=0.999)
    assert t[0] == pytest.approx(0.25) and np.allclose(np.diff(t), 0.999, atol=1e-9)
    assert sample_times(65251, 0.0, 1.0, anchor_s=7.0).size == 0  # 2.0 and 7.0: outside
    with pytest.raises(ValueError, match="period"):
        sample_times(65296, 0.0, 1.0, anchor_s=0.0, period_s=0.0)


def test_encode_run_sends_phase_locked_messages_at_their_anchors(db, tmp_path):
    run = smooth_run(6.0)
    # a single frame, a BAM and a fast packet, each locked to its own anchor and period
    phases = {65296: (START - 0.0075, 0.020), 65251: (START + 1.2345, 2.0), 129029: (START + 0.3, 0.5)}
    path = tmp_path / "locked.log"
    write_log(path, [encode_run(db, run, start_s=START, phases=phases)])
    table, _ = decode(path)
    for pgn, (anchor, period) in phases.items():
        t = _rows(table, pgn)["time_s"].to_numpy()
        k = (t - anchor) / period
        assert np.abs(k - np.round(k)).max() * period < 2e-6, pgn  # on the anchor's grid
        assert np.abs(np.diff(t) - period).max() < 2e-6, pgn
        assert t[0] - START < period + 1e-6 and t[-1] - START > 6.0 - period - 1e-6, pgn  # the whole run
        assert t.min() >= START - 1e-6 and t.max() <= START + 6.0 + 1e-6
    # and the values are the run's at those times (half a step: 0.005 deg)
    rows = _rows(table, 65296)
    want = np.interp(rows["time_s"].to_numpy() - START, run["time_s"], run["front_axle_angle_deg"])
    assert np.abs(rows["front_axle_angle_deg"].to_numpy() - want).max() <= 0.005 + 1e-9
    # messages without a phase keep the default schedule
    t = _rows(table, 61444)["time_s"].to_numpy() - START
    assert np.abs(t - sample_times(61444, 0.0, 6.0)).max() < 1e-6


# ----------------------------------------------------------------------------- one sample at a time

def _one_by_one(db, run, pgns, **kw):
    """The frames MessageEncoder makes for every sample of every message, as (time, id, data)."""
    from gtrac_id.bus.encode_channels import ChannelRun, MessageEncoder

    r = ChannelRun(run)
    out = {}
    for pgn in pgns:
        enc = MessageEncoder(db, pgn, **kw)
        rows = []
        for i, s in enumerate(sample_times(pgn, float(r.t[0]), float(r.t[-1]))):
            rows += enc.encode(r, s, index=i, start_s=START, rng=np.random.default_rng(i))
        out[pgn] = rows
    return out


def test_message_encoder_gives_encode_runs_frames_sample_by_sample(db):
    """Every message (single frames, the EC1 BAM, the 129029 fast packet, counters and
    checksums), sample by sample: the same identifiers, bytes and times as encode_run."""
    from gtrac_id.bus.encode_channels import MESSAGE_CHANNEL_INPUTS

    run = smooth_run(12.0)
    run["steer_mode"] = np.where(run["time_s"] < 6.0, 3.0, 1.0)
    run["steer_state"] = np.where(run["time_s"] < 8.0, 1.0, 2.0)
    pgns = [p for p in BUS_SCHEDULE if p in MESSAGE_CHANNEL_INPUTS]
    ref = encode_run(db, run, start_s=START, names={})
    mine = _one_by_one(db, run, pgns)
    pgn_of = j1939.pgn_of(ref.can_id)
    # a BAM's TP.CM / TP.DT frames carry their own PGNs: group the reference by sender + time
    total = 0
    for pgn, rows in mine.items():
        assert rows, pgn
        t = np.array([r[0] for r in rows]) + START
        ids = np.array([r[1] for r in rows], np.uint32)
        if BUS_SCHEDULE[pgn].transport == "bam":
            sel = np.isin(pgn_of, (60416, 60160)) & ((ref.can_id & 0xFF) == BUS_SCHEDULE[pgn].source_address)
        else:
            sel = pgn_of == pgn
        assert sel.sum() == len(rows), pgn
        np.testing.assert_array_equal(ids, ref.can_id[sel], err_msg=str(pgn))
        np.testing.assert_allclose(t, ref.timestamp_s[sel], rtol=0, atol=1e-6, err_msg=str(pgn))
        for (_t, _i, data), want, dlc in zip(rows, ref.data[sel], ref.dlc[sel]):
            assert data == bytes(want[:dlc]), pgn
        total += len(rows)
    assert total == len(ref)


def test_message_encoder_noise_and_run_distances(db):
    """Noise as asked (VDC2 yaw rate, 0.05 deg/s, 500 samples: the sample std within 10 %,
    the mean within 4 standard errors); a short run carrying distances integrated since an
    earlier start sends those distances, not its own integral."""
    from gtrac_id.bus.encode_channels import ChannelNoise, ChannelRun, MessageEncoder

    run = smooth_run(10.0)
    r = ChannelRun(run)
    enc = MessageEncoder(db, 61449, noise=ChannelNoise(yaw_rate_dps=0.05))
    rng = np.random.default_rng(3)
    ts = sample_times(61449, 0.0, 10.0)
    data = np.array([list(enc.encode(r, s, index=i, rng=rng)[0][2]) for i, s in enumerate(ts)], np.uint8)
    got = np.degrees(decode_message(db[61449], data)["YawRate"])
    err = got - np.interp(ts, run["time_s"], run["yaw_rate_dps"])
    assert err.size == 500
    assert abs(err.std() / 0.05 - 1.0) < 0.1 and abs(err.mean()) < 4 * 0.05 / np.sqrt(err.size)
    with pytest.raises(ValueError, match="rng"):
        enc.encode(r, 1.0, index=0)
    # distances: two grid points at 100.000 / 100.001 s, 1234.5 m travelled by then
    t = np.array([100.0, 100.001])
    cols = {"wheel_speed_mps": np.array([2.0, 2.0]), "ground_speed_mps": np.array([2.0, 2.0])}
    short = ChannelRun.from_columns(t, cols, {"wheel_speed_mps": np.array([1234.5, 1234.502]),
                                              "ground_speed_mps": np.array([1000.0, 1000.002])})
    s = MessageEncoder(db, 65096).signals(short, 100.0005)
    assert s["WheelBasedMachineDistance"][0] == pytest.approx(1234.501, abs=1e-9)
    plain = ChannelRun.from_columns(t, cols)  # without: the integral from the run's start
    assert MessageEncoder(db, 65096).signals(plain, 100.0005)["WheelBasedMachineDistance"][0] == pytest.approx(0.001)
    with pytest.raises(KeyError):
        MessageEncoder(db, 60928)


def test_encode_message_row_equals_the_array_path(db):
    """The one-row fast path gives the array path's bytes for every message of the DBC,
    with values in and out of range, on and half-way between steps, NaN and infinite."""
    from gtrac_id.can.encode import encode_message, encode_message_row

    rng = np.random.default_rng(11)
    n = 0
    for pgn in db.pgns:
        layout = db[pgn]
        for _ in range(150):
            values = {}
            for sig in layout.signals:
                kind = int(rng.integers(0, 7))
                if kind == 0:
                    continue  # not given: not available
                span = 2.0**sig.length * sig.scale
                v = {1: np.nan,
                     2: float(rng.choice([np.inf, -np.inf, 1e300, -1e300])),
                     3: sig.offset + sig.scale * (float(rng.integers(-2**min(sig.length, 60), 2**min(sig.length, 60)))
                                                  + 0.5),
                     }.get(kind, sig.offset + rng.uniform(-0.2, 1.2) * span)
                values[sig.name] = np.array([v]) if kind % 2 else v
            with np.errstate(all="ignore"):
                want = encode_message(layout, values, 1)[0].tobytes()
            assert encode_message_row(layout, values) == want, (layout.name, values)
            n += 1
    assert n == 150 * len(db.pgns)
    with pytest.raises(KeyError, match="no signal"):
        encode_message_row(db[65296], {"NoSuchSignal": 1.0})


def test_encode_channels_takes_the_public_names_of_encode_signals_and_channels():
    from gtrac_id.bus import channels
    from gtrac_id.bus import encode_channels as ec
    from gtrac_id.bus import encode_signals as es

    assert ec.ChannelRun is es.ChannelRun and ec.ChannelNoise is es.ChannelNoise
    assert ec.STATUS_FIELDS is es.STATUS_FIELDS and ec.MESSAGE_CHANNEL_INPUTS is es.MESSAGE_CHANNEL_INPUTS
    assert es.MESSAGE_CHANNEL_INPUTS is channels.MESSAGE_CHANNEL_INPUTS