"""Re-timing a CAN log as a real logger would have stamped it (issue 17).

Every log the project makes is written by its own encoder on a perfect clock.  A real
logger stamps frames with jitter and drift, loses some, pauses, and writes its own
clock.  :func:`retime` reads any log (:func:`gtrac_id.can.io.read_log`), perturbs the
frames' timestamps and losses as :class:`Retiming` says, and writes it back through the
project's writers (:func:`gtrac_id.can.io.write_log`, the format from the suffix).  The
frames themselves (identifier, data, order) are never changed: only which of them are
written and with what time.

The model of the logger, applied in this order to the source's frames, whose timestamps
are taken as the true bus times and whose file order as the order of arrival:

1. **Gaps** (``gaps``): a logger overflow: every frame whose true time, counted from the
   source's first frame, falls in ``[t, t + duration)`` is lost.
2. **Drops** (``drop_fraction``, ``drop_run``): that fraction of the remaining frames is
   lost, exactly (rounded to a frame), in runs of 1 to ``drop_run`` consecutive frames
   (random lengths, with a kept frame between two runs).
3. **Clock** (``drift_ppm``, ``clock``): the logger's clock runs ``drift_ppm`` parts per
   million fast (negative: slow) from the source's first frame on, and reads there the
   source's own time (``"keep"``), 0 (``"zero"``: a clock from the logger's start),
   :data:`EPOCH_S` (``"epoch"``: an absolute clock), or the source's time plus a number
   of seconds (a float: the whole clock shifted).
4. **Bursts** (``burst_max``): a USB logger takes the frames in packets of 1 to
   ``burst_max`` consecutive frames (random sizes) and stamps every frame of a packet
   with one time, that of the packet's last frame (it is complete then): equal
   timestamps, each at or after its frame's true time.
5. **Jitter** (``jitter_s``): each stamp (each packet's, with bursts) is off its true time
   by a uniform random error in ``[-jitter_s, +jitter_s]`` (host stamping latency).
6. **Order** (``monotonic``): a logger writes frames in the order they arrive.  With
   ``monotonic=True`` (the default) it stamps them one after another on one clock, so a
   stamp is never earlier than the one before (each stamp is the running maximum; it
   stays within ``jitter_s`` of the frame's true time, since every earlier frame arrived
   before it).  With ``monotonic=False`` the jittered stamps are written as they are, in
   arrival order, so that they may step back by up to ``2 jitter_s`` (a logger that
   stamps in one thread and writes in another); the file is still never re-sorted, and
   no stamp is earlier than the first (python-can's ASC and BLF writers cannot write
   one).
7. **Quantisation** (``quantum_s``): the clock ticks in steps of ``quantum_s`` (1 ms for
   PCAN-View's TRC 1.1, 10 us for a Vector ASC, 1 us for candump): each stamp is
   truncated to a whole tick of the logger's clock (a tick counter does not round).

The writers then store the stamps as their formats do (candump and TRC 2.1 to the
microsecond, ASC to the microsecond from its first frame, BLF to the nanosecond from a
start time rounded down to the millisecond, ...); :class:`RetimeStats` gives the stamps
before that, and which source frames were written.

All random choices come from ``seed`` (one independent stream per perturbation, so that
switching one on does not change the draws of another).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gtrac_id.can.frames import FrameChunk, concat_chunks
from gtrac_id.can.io import read_log, write_log

__all__ = ["EPOCH_S", "Retiming", "RetimeStats", "retime", "retime_frames", "read_frames"]

#: The absolute clock of ``clock="epoch"``: epoch seconds (2026-05-28 20:26:40 UTC), an
#: integer so that every quantum divides it.
EPOCH_S = 1_780_000_000.0

_STREAMS = ("drops", "bursts", "jitter")


@dataclass(frozen=True)
class Retiming:
    """How a logger stamps and loses the frames of a log (see the module doc).

    Attributes
    ----------
    jitter_s : float
        Half-width of the uniform stamping error, s (e.g. 0.002 for +-2 ms).
    burst_max : int
        Largest number of consecutive frames stamped with one time (1: no bursts).
    drift_ppm : float
        Rate error of the logger's clock, parts per million (positive: fast).
    drop_fraction : float
        Fraction of the frames (outside the gaps) lost, 0 to 1.
    drop_run : int
        Largest run of consecutive frames lost together (run lengths 1 to this).
    gaps : tuple of (float, float)
        Logger overflows: (start, duration), s from the source's first frame; every
        frame in them is lost.
    quantum_s : float or None
        Tick of the logger's clock, s (stamps truncated to it); None: no quantisation.
    clock : {"keep", "zero", "epoch"} or float
        What the logger's clock reads at the source's first frame: the source's time,
        0, :data:`EPOCH_S`, or the source's time plus this many seconds.
    monotonic : bool
        Stamps never step back (the running maximum), else as jittered.
    seed : int
        Seed of every random choice.
    """

    jitter_s: float = 0.0
    burst_max: int = 1
    drift_ppm: float = 0.0
    drop_fraction: float = 0.0
    drop_run: int = 1
    gaps: tuple[tuple[float, float], ...] = ()
    quantum_s: float | None = None
    clock: str | float = "keep"
    monotonic: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if not (self.jitter_s >= 0 and math.isfinite(self.jitter_s)):
            raise ValueError(f"jitter_s {self.jitter_s} must be >= 0")
        if int(self.burst_max) < 1 or int(self.drop_run) < 1:
            raise ValueError("burst_max and drop_run must be >= 1")
        if not 0.0 <= self.drop_fraction < 1.0:
            raise ValueError(f"drop_fraction {self.drop_fraction} must be in [0, 1)")
        if self.quantum_s is not None and not self.quantum_s > 0:
            raise ValueError(f"quantum_s {self.quantum_s} must be > 0")
        if not (isinstance(self.clock, (int, float)) or self.clock in ("keep", "zero", "epoch")):
            raise ValueError(f"clock {self.clock!r}: 'keep', 'zero', 'epoch' or an offset in seconds")
        for start, duration in self.gaps:
            if not duration > 0:
                raise ValueError(f"gap at {start} s: duration {duration} must be > 0")

    def origin_s(self, source_first_s: float) -> float:
        """What the logger's clock reads at the source's first frame, s."""
        if self.clock == "keep":
            return float(source_first_s)
        if self.clock == "zero":
            return 0.0
        if self.clock == "epoch":
            return EPOCH_S
        return float(source_first_s) + float(self.clock)

    def logger_time(self, true_s: np.ndarray, source_first_s: float) -> np.ndarray:
        """The logger's clock (no jitter, bursts or ticks) at true times ``true_s``, s."""
        rel = np.asarray(true_s, np.float64) - source_first_s
        return self.origin_s(source_first_s) + rel * (1.0 + 1e-6 * self.drift_ppm)


@dataclass
class RetimeStats:
    """What :func:`retime` did.

    Attributes
    ----------
    frames_in : int
        Frames of the source.
    frames_written : int
        Frames the writer wrote (a TRC writer leaves out error, remote and FD frames).
    dropped : int
        Frames lost: ``dropped_in_gaps + dropped_random``.
    dropped_in_gaps, dropped_random : int
    kept : ndarray of bool, shape (frames_in,)
        Which source frames were written, in the source's order.
    true_s : ndarray, shape (k,)
        The source timestamps of the written frames, s.
    stamp_s : ndarray, shape (k,)
        Their new timestamps as the logger stamped them (before the writer's rounding), s.
    origin_s : float
        What the logger's clock read at the source's first frame, s.
    source_first_s : float
        The source's first timestamp, s.
    """

    frames_in: int
    frames_written: int
    dropped_in_gaps: int
    dropped_random: int
    kept: np.ndarray = field(repr=False)
    true_s: np.ndarray = field(repr=False)
    stamp_s: np.ndarray = field(repr=False)
    origin_s: float = 0.0
    source_first_s: float = 0.0

    @property
    def dropped(self) -> int:
        return self.dropped_in_gaps + self.dropped_random


def read_frames(path: str | Path) -> FrameChunk:
    """Every frame of a log as one chunk (for small logs: tests)."""
    return concat_chunks(read_log(path))


def _rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_STREAMS.index(name),)))


def _drop_runs(n: int, fraction: float, max_run: int, rng: np.random.Generator) -> np.ndarray:
    """A mask of ``round(fraction n)`` lost entries of n, in runs of 1 to ``max_run``
    entries (random lengths) with at least one kept entry between two runs, placed
    uniformly at random (bool, shape (n,))."""
    lost = np.zeros(n, bool)
    target = int(round(fraction * n))
    if target == 0:
        return lost
    lengths = []
    total = 0
    while total < target:
        length = min(int(rng.integers(1, max_run + 1)), target - total)
        lengths.append(length)
        total += length
    lengths = np.array(lengths, np.int64)
    rng.shuffle(lengths)
    m = lengths.size
    if m > n - target + 1:
        raise ValueError(f"cannot separate {m} runs of lost frames among {n} frames")
    # run j starts at u_j plus the lengths of the runs before it, the u_j distinct and
    # increasing: at least one kept entry between runs, the last ending by n
    slots = np.sort(rng.choice(n - target + 1, size=m, replace=False))
    starts = slots + np.concatenate([[0], np.cumsum(lengths)[:-1]])
    for s, length in zip(starts.tolist(), lengths.tolist()):
        lost[s:s + length] = True
    return lost


def retime_frames(frames: FrameChunk, retiming: Retiming) -> tuple[FrameChunk, RetimeStats]:
    """Perturb the timestamps and losses of frames in memory (see the module doc).

    Parameters
    ----------
    frames : FrameChunk
        The source frames, in arrival (file) order; their timestamps are the true times, s.
    retiming : Retiming

    Returns
    -------
    FrameChunk
        The frames written, in the same order, with the logger's stamps (s).
    RetimeStats
        ``frames_written`` is the number of frames returned.
    """
    r = retiming
    t = np.asarray(frames.timestamp_s, np.float64)
    n = t.size
    if n == 0:
        raise ValueError("no frames to re-time")
    first = float(t[0])
    rel = t - first
    keep = np.ones(n, bool)
    for start, duration in r.gaps:
        keep &= ~((rel >= start) & (rel < start + duration))
    in_gaps = n - int(keep.sum())
    candidates = np.flatnonzero(keep)
    lost = _drop_runs(candidates.size, r.drop_fraction, int(r.drop_run), _rng(r.seed, "drops"))
    keep[candidates[lost]] = False
    idx = np.flatnonzero(keep)
    k = idx.size
    if k == 0:
        raise ValueError("the retiming loses every frame")

    # the logger's clock at each frame's arrival, relative to its origin (s); the
    # origin is added last so that the perturbations keep their digits
    drift = 1.0 + 1e-6 * r.drift_ppm
    arrival = rel[idx] * drift
    if r.burst_max > 1:
        sizes = _rng(r.seed, "bursts").integers(1, r.burst_max + 1, size=k)
        ends = np.cumsum(sizes)
        ends = ends[ends < k]
        burst = np.zeros(k, np.int64)
        burst[ends] = 1
        burst = np.cumsum(burst)  # burst number of each frame
        last = np.flatnonzero(np.append(burst[1:] != burst[:-1], True))  # each burst's last frame
        stamp = arrival[last][burst]
        n_bursts = last.size
    else:
        burst = np.arange(k)
        stamp = arrival.copy()
        n_bursts = k
    if r.jitter_s > 0:
        stamp = stamp + _rng(r.seed, "jitter").uniform(-r.jitter_s, r.jitter_s, size=n_bursts)[burst]
    if r.monotonic:
        stamp = np.maximum.accumulate(stamp)
    else:
        stamp = np.maximum(stamp, stamp[0])
    origin = r.origin_s(first)
    stamp = origin + stamp
    if r.quantum_s is not None:
        ticks = np.floor(stamp / r.quantum_s + 1e-9)
        stamp = ticks * r.quantum_s
    out = frames.select(idx)
    out.timestamp_s = stamp
    stats = RetimeStats(frames_in=n, frames_written=k, dropped_in_gaps=in_gaps, dropped_random=int(lost.sum()),
                        kept=keep, true_s=t[idx], stamp_s=stamp, origin_s=origin, source_first_s=first)
    return out, stats


def retime(src: str | Path | FrameChunk, dst: str | Path, retiming: Retiming, **write_options) -> RetimeStats:
    """Read a log, re-time it as ``retiming`` says and write it (format from the suffix).

    Parameters
    ----------
    src : str, Path or FrameChunk
        A log in any format the readers know, or its frames already read.
    dst : str or Path
        The output log: ``.log`` candump, ``.asc``, ``.blf``, ``.trc`` (TRC 2.1),
        ``.csv``, ``.mf4``, ``.mcap``, optionally ``.gz`` for the text formats.
    retiming : Retiming
    **write_options
        Passed to :func:`gtrac_id.can.io.write_log`.

    Returns
    -------
    RetimeStats
        ``frames_written`` as the writer counts them.
    """
    frames = src if isinstance(src, FrameChunk) else read_frames(src)
    out, stats = retime_frames(frames, retiming)
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    stats.frames_written = int(write_log(dst, [out], **write_options))
    return stats
