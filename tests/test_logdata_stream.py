"""The analysis' streaming read (read_log_data) and the block-wise command profile.

What the metrics read of a log is kept whole and nothing else: the chunked read gives
the same arrays bit for bit as one chunk and as a read of every signal, the metrics of
the compact read equal those of the full one, the kept bytes per second of log stay at
the reference bus's figure, and the block-wise stretches of the command profile equal
those of the whole held channels.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from gtrac_id.analysis.logdata import ANALYSIS_SIGNALS, CommandProfile, command_profile, read_log_data
from gtrac_id.analysis.maneuvers import command_stretches, find_tests, profile_stretches
from gtrac_id.analysis.metrics import log_metrics
from scale_helpers import write_synthetic


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    """120 s of the synthetic bus (every message), setpoints every 5 s: many stretches."""
    return write_synthetic(tmp_path_factory.mktemp("ld") / "drive.log", duration_s=120.0)


@pytest.fixture(scope="module")
def data(log):
    return read_log_data(log)


def _same(a, b) -> None:
    assert list(a.messages) == list(b.messages)
    for pgn, msg in a.messages.items():
        assert list(msg) == list(b.messages[pgn])
        for k, v in msg.items():
            np.testing.assert_array_equal(v, b.messages[pgn][k], err_msg=f"{pgn} {k}")
    assert a.frame == b.frame and a.time_span_s == b.time_span_s


def test_chunked_read_is_bit_identical_to_one_chunk(log, data):
    one = read_log_data(log, chunk_frames=10**7)
    many = read_log_data(log, chunk_frames=997)  # a prime: chunks end mid-transport-session
    _same(data, one)
    _same(many, one)
    assert data.messages[61449]["time_s"].size > 5000


def test_keeps_exactly_the_selection_and_the_full_read_agrees(log, data):
    full = read_log_data(log, signals=None)
    assert set(data.messages) == set(ANALYSIS_SIGNALS) & set(full.messages)
    for pgn, msg in data.messages.items():
        assert set(msg) == {"time_s", *ANALYSIS_SIGNALS[pgn]} & set(full.messages[pgn])
        for k, v in msg.items():
            np.testing.assert_array_equal(v, full.messages[pgn][k], err_msg=f"{pgn} {k}")
            assert not v.flags.writeable  # shared with every caller: read-only
    assert "source_address" in full.messages[61449] and "YawRate" in full.messages[61449]
    with pytest.raises(KeyError, match="ANALYSIS_SIGNALS"):
        data.signal(61449, "YawRate")  # decoded, but not kept: asking is a bug
    assert full.signal(61449, "YawRate")[0].size > 5000
    t, v = data.signal(61449, "yaw_rate_dps")
    assert t.size == v.size == data.messages[61449]["time_s"].size and np.isfinite(v).all()


@pytest.mark.parametrize("name", ["real/turn_20_0.asc.gz", "real/acceleration.log.gz", "twin/min_turn_radius.blf"])
def test_metrics_of_the_compact_read_equal_the_full_read(name):
    """Every figure the metrics compute from the kept signals is the one they compute from
    every decoded signal, to the bit (the sample suite's turn, acceleration and minimum
    turn radius tests)."""
    from report_helpers import LOGS

    path = LOGS / name
    a = log_metrics(path, data=read_log_data(path))
    b = log_metrics(path, data=read_log_data(path, signals=None))
    assert json.dumps(a) == json.dumps(b)
    assert a["test"] != "other" and a["tests_found"] >= 1


def test_kept_bytes_per_second_of_log(data):
    """What grows with the log's length: the selected series, float64 (24.5 MB per hour
    of the reference bus), where every signal of every message was ten times more."""
    kept = sum(v.nbytes for m in data.messages.values() for v in m.values())
    duration = data.time_span_s[1] - data.time_span_s[0]
    # 50 Hz: 61444, 61449 (2 arrays), 65296, 65298 (3), 65297 (4); 10 Hz: 65096, 65097,
    # 127250 (2), 129026 (3), 129025 (5); 1 Hz: 129029 (6), 65267 (5).
    expected = 8 * (50 * 14 + 10 * 14 + 1 * 11)
    assert kept / duration == pytest.approx(expected, rel=0.02)


def test_profile_stretches_block_by_block_equal_the_whole_channels(data, monkeypatch):
    prof = command_profile(data)
    names = ["front_deg", "rear_deg", "speed_mps", "command_status"]
    tols = [0.005, 0.005, 0.0005, 0.5]
    held = [getattr(prof, n) for n in names]
    assert len(prof) < CommandProfile.BLOCK  # one block: the reference is the whole arrays at once
    whole = command_stretches(prof.time_s, held, tols)
    assert len(whole) >= 20
    for block in (1, 2, 7, 1000, 1 << 16):
        monkeypatch.setattr(CommandProfile, "BLOCK", block)
        assert profile_stretches(prof, names, tols) == whole, block
        assert command_stretches(prof.time_s, held, tols) == whole, block
    # A gap longer than the watchdog ends a run too, also across a block boundary.
    cut = prof.time_s.size // 2
    t = np.concatenate([prof.time_s[:cut], prof.time_s[cut:] + 1.0])
    gapped = CommandProfile(time_s=t, sources={n: (np.concatenate([s[0][s[0] <= prof.time_s[cut - 1]],
                                                                  s[0][s[0] > prof.time_s[cut - 1]] + 1.0]), s[1])
                                               for n, s in prof.sources.items()})
    monkeypatch.setattr(CommandProfile, "BLOCK", cut)
    runs = profile_stretches(gapped, names, tols)
    assert runs == command_stretches(t, [getattr(gapped, n) for n in names], tols)
    assert any(i0 == cut for i0, _ in runs)


def test_held_channels_and_tests_of_the_profile(data):
    prof = command_profile(data)
    i = int(prof.time_s.size * 0.37)
    assert prof.held("front_deg", i) == prof.front_deg[i]
    np.testing.assert_array_equal(prof.held("speed_mps", slice(10, 50)), prof.speed_mps[10:50])
    assert prof.has_steer and prof.has_speed and len(prof) == prof.time_s.size
    # The synthetic drive's setpoints change every 5 s: no stretch is the 8 s a turn needs.
    assert find_tests(data, prof) == []
    empty = command_profile(read_log_data(data.path, signals={61449: ("yaw_rate_dps",)}))
    assert len(empty) == 0 and not empty.has_steer and profile_stretches(empty, ["front_deg"], [0.1]) == []
