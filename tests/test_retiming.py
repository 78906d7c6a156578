"""The re-timing layer itself (tests/retiming.py): each perturbation does what it says,
measured on the frames it writes and on the logs read back through the readers."""

from __future__ import annotations

import numpy as np
import pytest

from gtrac_id.can.frames import FLAG_EXTENDED, FrameChunk
from retiming import EPOCH_S, Retiming, read_frames, retime, retime_frames

START_S = 1_781_000_000.0


def _bus(seconds: float = 60.0) -> FrameChunk:
    """A periodic bus like the G-trac's, in time order: five 20 ms messages staggered by
    up to 3 ms and two 100 ms ones (no two frames at one time), extended identifiers, a
    frame number in bytes 0-1."""
    ids, times = [], []
    for j, (pgn, period, offset) in enumerate(((61444, 0.02, 0.0071), (61449, 0.02, 0.0101), (65296, 0.02, 0.0181),
                                               (65297, 0.02, 0.0191), (65298, 0.02, 0.0195),
                                               (65096, 0.1, 0.0081), (127250, 0.1, 0.0151))):
        t = offset + period * np.arange(int(seconds / period))
        times.append(np.round(t, 6))
        ids.append(np.full(t.size, (3 << 26) | (pgn << 8) | j, np.uint32))
    t, can_id = np.concatenate(times), np.concatenate(ids)
    order = np.argsort(t, kind="stable")
    n = t.size
    data = np.zeros((n, 8), np.uint8)
    data[:, 0] = np.arange(n) % 256
    data[:, 1] = np.arange(n) // 256 % 256
    return FrameChunk(timestamp_s=START_S + t[order], can_id=can_id[order], flags=np.full(n, FLAG_EXTENDED, np.uint8),
                      dlc=np.full(n, 8, np.uint8), data=data, channel=np.full(n, -1, np.int16))


@pytest.fixture(scope="module")
def bus() -> FrameChunk:
    return _bus()


def _rel(stats) -> tuple[np.ndarray, np.ndarray]:
    """(logger clock from its origin, true time from the source's first frame), s."""
    return stats.stamp_s - stats.origin_s, stats.true_s - stats.source_first_s


@pytest.mark.parametrize("monotonic", [False, True])
def test_jitter_is_uniform_within_its_bound(bus, monotonic):
    j = 0.002
    _, st = retime_frames(bus, Retiming(jitter_s=j, monotonic=monotonic, seed=3))
    stamp, true = _rel(st)
    err = stamp - true
    assert np.abs(err).max() <= j + 1e-9  # the running maximum stays within the bound too
    if monotonic:
        assert np.all(np.diff(stamp) >= 0)
        assert np.std(err) < j / np.sqrt(3)  # stepping back is taken out: less spread
    else:
        assert (np.diff(stamp) < 0).any()  # 1-3 ms spacings: jitter of 2 ms steps back
        assert np.std(err) == pytest.approx(j / np.sqrt(3), rel=0.02)  # uniform on [-j, j]
        assert abs(np.mean(err)) < 3 * j / np.sqrt(3 * err.size)
        assert stamp[1:].min() >= stamp[0]  # nothing before the first frame
    assert st.frames_written == st.frames_in == len(bus) and st.dropped == 0


def test_bursts_stamp_runs_of_frames_with_their_last_frames_time(bus):
    out, st = retime_frames(bus, Retiming(burst_max=8, seed=4))
    stamp, true = _rel(st)
    # runs of equal stamps: at most 8 frames, each stamped with the true time of its
    # last frame (at or after every frame's own)
    edges = np.flatnonzero(np.diff(stamp) != 0) + 1
    runs = np.split(np.arange(stamp.size), edges)
    assert max(r.size for r in runs) == 8 and min(r.size for r in runs) == 1
    assert np.mean([r.size for r in runs]) == pytest.approx(4.5, rel=0.05)  # sizes uniform on 1..8
    for r in runs[:500]:
        assert stamp[r[0]] == pytest.approx(true[r[-1]], abs=1e-9)
    assert np.all(stamp >= true - 1e-9) and np.all(np.diff(stamp) >= 0)
    assert np.array_equal(out.can_id, bus.can_id)  # the order of the frames is kept


@pytest.mark.parametrize("ppm", [200.0, -200.0, 37.5])
def test_drift_scales_the_logger_clock(bus, ppm):
    _, st = retime_frames(bus, Retiming(drift_ppm=ppm))
    stamp, true = _rel(st)
    slope = np.polyfit(true, stamp, 1)[0]
    assert (slope - 1.0) * 1e6 == pytest.approx(ppm, abs=1e-3)
    assert stamp[-1] - true[-1] == pytest.approx(true[-1] * ppm * 1e-6, abs=1e-7)  # 12 ms over 60 s


def test_drops_are_exact_and_come_in_runs_up_to_drop_run(bus):
    _, st = retime_frames(bus, Retiming(drop_fraction=0.02, drop_run=10, seed=5))
    assert st.dropped_random == round(0.02 * len(bus)) and st.dropped_in_gaps == 0
    assert st.frames_written == len(bus) - st.dropped_random == int(st.kept.sum())
    lost = np.flatnonzero(~st.kept)
    runs = np.split(lost, np.flatnonzero(np.diff(lost) > 1) + 1)
    lengths = np.array([r.size for r in runs])
    assert lengths.max() == 10 and lengths.min() == 1 and lengths.sum() == st.dropped_random
    assert 3 < lengths.mean() < 8  # lengths spread over 1..10, not all single frames
    # spread over the whole log, not bunched
    assert np.histogram(lost, bins=4, range=(0, len(bus)))[0].min() > 0.1 * lost.size


def test_gaps_lose_every_frame_in_them(bus):
    gaps = ((12.0, 3.0), (40.5, 0.75))
    _, st = retime_frames(bus, Retiming(gaps=gaps, drop_fraction=0.01, seed=6))
    true = bus.timestamp_s - bus.timestamp_s[0]
    in_gap = np.zeros(len(bus), bool)
    for a, d in gaps:
        in_gap |= (true >= a) & (true < a + d)
    assert st.dropped_in_gaps == int(in_gap.sum()) > 0
    assert not st.kept[in_gap].any()
    assert st.dropped_random == round(0.01 * (~in_gap).sum())  # the fraction of the frames outside them
    stamp, _ = _rel(st)
    assert np.sort(np.diff(stamp))[-1] == pytest.approx(3.0, abs=0.03)  # the logger paused 3 s
    assert st.frames_written + st.dropped == st.frames_in


@pytest.mark.parametrize("quantum", [1e-3, 1e-5, 1e-6])
@pytest.mark.parametrize("clock", ["zero", "keep"])
def test_quantisation_truncates_to_whole_ticks(bus, quantum, clock):
    r = Retiming(quantum_s=quantum, jitter_s=0.0003, clock=clock, seed=7)
    _, st = retime_frames(bus, r)
    ticks = st.stamp_s / quantum
    assert np.abs(ticks - np.round(ticks)).max() < (1e-6 if clock == "zero" else 3e-7 / quantum)
    unquantised, _ = retime_frames(bus, Retiming(jitter_s=0.0003, clock=clock, seed=7))
    lag = unquantised.timestamp_s - st.stamp_s  # truncation: the tick at or before
    slack = 1e-9 if clock == "zero" else 5e-7
    assert lag.min() >= -slack and lag.max() < quantum + slack
    if quantum == 1e-3:  # coarser than the 1 ms stagger of the messages: equal stamps
        assert (np.diff(st.stamp_s) == 0).mean() > 0.1


def test_one_millisecond_ticks_survive_the_epoch_clock_through_candump(bus, tmp_path):
    # float64 epoch seconds have 0.24 us steps: 1 ms ticks still come back as whole ms
    st = retime(bus, tmp_path / "ticks.log", Retiming(quantum_s=1e-3, jitter_s=0.0004, clock="epoch", seed=8))
    back = read_frames(tmp_path / "ticks.log").timestamp_s
    assert back.size == st.frames_written
    ms = (back - EPOCH_S) * 1e3
    assert np.abs(ms - np.round(ms)).max() < 1e-3


@pytest.mark.parametrize("clock, first", [("keep", START_S + 0.0071), ("zero", 0.0), ("epoch", EPOCH_S),
                                          (-7.25 * 3600, START_S + 0.0071 - 7.25 * 3600)])
def test_clock_modes_set_what_the_logger_reads_at_the_first_frame(bus, clock, first):
    out, st = retime_frames(bus, Retiming(clock=clock, drift_ppm=100.0))
    assert out.timestamp_s[0] == first == st.origin_s
    assert out.timestamp_s[-1] - out.timestamp_s[0] == pytest.approx(
        (bus.timestamp_s[-1] - bus.timestamp_s[0]) * (1 + 1e-4), abs=1e-6)


def test_each_perturbation_draws_from_its_own_stream(bus):
    drops = Retiming(drop_fraction=0.02, drop_run=10, seed=9)
    everything = Retiming(drop_fraction=0.02, drop_run=10, seed=9, jitter_s=0.002, burst_max=5, drift_ppm=50.0)
    _, a = retime_frames(bus, drops)
    _, b = retime_frames(bus, everything)
    _, c = retime_frames(bus, everything)
    assert np.array_equal(a.kept, b.kept)  # switching on the jitter does not move the drops
    assert np.array_equal(b.stamp_s, c.stamp_s)  # the seed decides everything
    _, d = retime_frames(bus, Retiming(drop_fraction=0.02, drop_run=10, seed=10))
    assert not np.array_equal(a.kept, d.kept)


@pytest.mark.parametrize("kwargs", [dict(jitter_s=-0.001), dict(burst_max=0), dict(drop_fraction=1.0),
                                    dict(drop_run=0), dict(quantum_s=0.0), dict(clock="gps"),
                                    dict(gaps=((1.0, 0.0),))])
def test_nonsense_retimings_are_refused(kwargs):
    with pytest.raises(ValueError):
        Retiming(**kwargs)


ALL = Retiming(jitter_s=0.002, burst_max=8, drift_ppm=-200.0, drop_fraction=0.02, drop_run=10,
               gaps=((20.0, 4.0),), quantum_s=1e-5, clock="zero", seed=11)

# suffix -> whether the reader gives times from the first frame (else the logger's clock)
FORMATS = {".log": False, ".log.gz": False, ".asc": True, ".blf": False, ".trc": True, ".csv": False,
           ".mcap": False, ".mf4": False}


@pytest.mark.parametrize("suffix", list(FORMATS))
def test_everything_together_through_every_writer(bus, tmp_path, suffix):
    src = bus.select(np.arange(3000))  # 8.6 s: the MF4 writer takes 60 us a frame
    r = Retiming(**{**ALL.__dict__, "gaps": ((5.0, 2.0),), "clock": 3600.0})
    st = retime(src, tmp_path / f"all{suffix}", r)
    back = read_frames(tmp_path / f"all{suffix}")
    assert len(back) == st.frames_written == st.frames_in - st.dropped
    assert back.records == len(back) and back.malformed == 0
    kept = src.select(st.kept)
    assert np.array_equal(back.can_id, kept.can_id) and np.array_equal(back.data[:, :8], kept.data)
    expected = st.stamp_s - (st.stamp_s[0] if FORMATS[suffix] else 0.0)
    assert np.abs(back.timestamp_s - expected).max() < 1.5e-6  # every writer keeps the microsecond
    assert np.all(np.diff(back.timestamp_s) >= 0)


@pytest.mark.xfail(strict=True, reason="python-can's BLFWriter writes no start time before 1990 and counts from "
                   "the first frame's millisecond, so a BLF of a clock from zero reads back shifted by it "
                   "(gtrac_id/can/io/blf.py writes through it; decoders' side)")
def test_a_clock_from_zero_through_blf(bus, tmp_path):
    st = retime(bus.select(np.arange(1000)), tmp_path / "zero.blf", Retiming(clock="zero", jitter_s=0.0005, seed=12))
    back = read_frames(tmp_path / "zero.blf").timestamp_s
    assert np.abs(back - st.stamp_s).max() < 1.5e-6
