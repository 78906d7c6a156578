"""Bus health per message: period, gaps, dropped frames, counter jumps, checksum failures.

Streaming: each (PGN, source address) keeps its last timestamp and counter across
chunks, so the figures of a log read in chunks equal those of the log read whole.
The period of a message is the median of its first intervals (up to
``PERIOD_SAMPLES``); intervals longer than 1.5 periods are gaps, and a gap of ``k``
periods (rounded) counts ``k - 1`` dropped frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["MessageHealth", "HealthTracker", "gtrac_checksum", "EVENT_PGNS", "COUNTER_PGNS", "CHECKSUM_PGNS"]

#: Proprietary messages whose byte 7 carries Counter (bits 0-3) and, for the commands,
#: Checksum (bits 4-7): docs/twin.md ('Checksum, length, values').  The decoder checks them, the encoder sets them.
COUNTER_PGNS = frozenset({65296, 65297, 65298, 65299})
CHECKSUM_PGNS = frozenset({65297, 65298})

#: Messages sent on request or on events, not at a period: no gaps are counted for them
#: (Request, Acknowledgment, Address Claimed, Commanded Address, DM1 is periodic).
EVENT_PGNS = frozenset({59904, 59392, 60928, 65240})

PERIOD_SAMPLES = 1000
GAP_FACTOR = 1.5


def gtrac_checksum(data: np.ndarray, counter: np.ndarray | None = None) -> np.ndarray:
    """The G-trac command checksum: (sum of bytes 0..6 + Counter) & 0x0F.

    Parameters
    ----------
    data : ndarray of uint8, shape (n, >=7)
    counter : ndarray of int, shape (n,), optional
        Default: the Counter the frames carry (byte 7, bits 0-3).
    """
    # byte by byte into uint16 (at most 7 x 255): 5x faster than a sum over axis 1 of an
    # int64 copy, which numpy does row by row (a million-frame decode: 6 ms to 1 ms)
    total = data[:, 0].astype(np.uint16)
    for i in range(1, 7):
        total += data[:, i]
    if counter is None:
        return ((total + (data[:, 7] & 0x0F)) & 0x0F).astype(np.int64)
    return (total.astype(np.int64) + np.asarray(counter).astype(np.int64)) & 0x0F


def _median(x: np.ndarray) -> float:
    """``float(np.median(x))`` of a 1-D float array without NaN, the same number, without
    the import of numpy.ma that np.median makes (15-40 ms of a decode's start-up)."""
    s = np.sort(x)
    h = s.size // 2
    return float(s[h]) if s.size % 2 else float((s[h - 1] + s[h]) / 2)


@dataclass
class MessageHealth:
    """Health of one (PGN, source address) stream; see the module docstring."""

    name: str
    pgn: int
    source_address: int
    samples: int = 0
    first_s: float = float("nan")
    last_s: float = float("nan")
    period_s: float = float("nan")
    gaps: int = 0
    max_gap_s: float = 0.0
    dropped_frames: int = 0
    counter_jumps: int = 0
    checksum_failures: int = 0
    periodic: bool = True
    _pending: list = field(default_factory=list, repr=False)
    _n_pending: int = 0
    _last_counter: int = -1

    def _count_gaps(self, dt: np.ndarray) -> None:
        if dt.size == 0 or not np.isfinite(self.period_s) or self.period_s <= 0:
            return
        big = dt[dt > GAP_FACTOR * self.period_s]
        if big.size:
            self.gaps += int(big.size)
            self.max_gap_s = max(self.max_gap_s, float(big.max()))
            self.dropped_frames += int(np.maximum(np.rint(big / self.period_s) - 1, 0).sum())

    def add(self, t: np.ndarray, counter: np.ndarray | None = None, checksum_ok: np.ndarray | None = None) -> None:
        """Add the samples of one chunk (timestamps in order of arrival)."""
        if t.size == 0:
            return
        prev = self.last_s
        dt = np.diff(t) if np.isnan(prev) else np.diff(t, prepend=prev)
        if np.isnan(self.first_s):
            self.first_s = float(t[0])
        self.last_s = float(t[-1])
        self.samples += int(t.size)
        if not self.periodic:
            pass
        elif np.isnan(self.period_s):
            self._pending.append(dt)
            self._n_pending += dt.size
            if self._n_pending >= PERIOD_SAMPLES:
                self._settle()
        else:
            self._count_gaps(dt)
        if counter is not None:
            c = counter[np.isfinite(counter)].astype(np.int64)
            if c.size:
                seq = c if self._last_counter < 0 else np.concatenate([[self._last_counter], c])
                self.counter_jumps += int(((np.diff(seq) - 1) % 16 != 0).sum())
                self._last_counter = int(c[-1])
        if checksum_ok is not None:
            self.checksum_failures += int((~checksum_ok).sum())

    def _settle(self) -> None:
        dts = np.concatenate(self._pending) if self._pending else np.empty(0)
        self._pending, self._n_pending = [], 0
        pos = dts[dts > 0]
        if pos.size:
            self.period_s = _median(pos[:PERIOD_SAMPLES])
        self._count_gaps(dts)

    def finish(self) -> None:
        """Settle the period of a stream shorter than ``PERIOD_SAMPLES`` intervals."""
        if self.periodic and np.isnan(self.period_s):
            self._settle()

    def to_dict(self) -> dict:
        """JSON-ready figures (NaN becomes None)."""

        def num(v: float) -> float | None:
            return None if not np.isfinite(v) else round(float(v), 9)

        return {
            "name": self.name,
            "pgn": self.pgn,
            "source_address": self.source_address,
            "samples": self.samples,
            "first_s": num(self.first_s),
            "last_s": num(self.last_s),
            "periodic": self.periodic,
            "period_s": num(self.period_s),
            "gaps": self.gaps,
            "max_gap_s": num(self.max_gap_s) if self.gaps else 0.0,
            "dropped_frames": self.dropped_frames,
            "counter_jumps": self.counter_jumps,
            "checksum_failures": self.checksum_failures,
        }


class HealthTracker:
    """Health of every (PGN, source address) stream of a log."""

    def __init__(self) -> None:
        self.streams: dict[tuple[int, int], MessageHealth] = {}

    def stream(self, name: str, pgn: int, source_address: int) -> MessageHealth:
        key = (pgn, source_address)
        h = self.streams.get(key)
        if h is None:
            h = self.streams[key] = MessageHealth(name, pgn, source_address, periodic=pgn not in EVENT_PGNS)
        return h

    def finish(self) -> list[dict]:
        """Settle every stream and return their figures, sorted by PGN and address."""
        out = []
        for key in sorted(self.streams):
            h = self.streams[key]
            h.finish()
            out.append(h.to_dict())
        return out
