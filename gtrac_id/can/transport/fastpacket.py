"""NMEA 2000 fast packets: the state machine, one frame at a time.

The exact rules of canboat's analyzer (see the module docstring of
:mod:`gtrac_id.can.transport.sessions`): :func:`fast_frame` takes one frame into the
open sessions of a :class:`~gtrac_id.can.transport.state.SessionState`.  Complete,
in-order fast packets are built without it by :mod:`gtrac_id.can.transport.runs`; the
frames of a fast packet are made by :func:`gtrac_id.can.transport.encode.fast_packet_frames`.
"""

from __future__ import annotations

import numpy as np

from gtrac_id.can.transport.state import FAST_PACKET_MAX_SIZE, KIND_FAST, REASON_INCOMPLETE, SessionState

__all__ = ["FastSession", "fast_frame"]


class FastSession:
    """One fast-packet session being reassembled (frames held, declared length)."""

    __slots__ = ("kind", "pgn", "src", "dst", "prio", "channel", "size", "buf", "frames", "need", "deadline")

    def __init__(self, pgn: int, src: int, dst: int, prio: int, channel: int) -> None:
        self.kind = KIND_FAST
        self.pgn = pgn
        self.src = src
        self.dst = dst
        self.prio = prio
        self.channel = channel
        self.size = 0
        self.buf = bytearray(b"\xff" * FAST_PACKET_MAX_SIZE)
        self.frames = 0  # bit k: frame k held
        self.need = 0  # bit mask of the frames frame 0 declared (0: frame 0 not yet seen)
        self.deadline = np.inf


def fast_frame(state: SessionState, t: float, pgn: int, src: int, dst: int, prio: int, ch: int, d: bytes) -> None:
    """Take one fast-packet frame (``d``: its 0..8 data bytes) into ``state``
    (its ``fast`` table: (channel, source, destination, pgn, sequence counter) ->
    :class:`FastSession`)."""
    if not d:
        state.stats.ignored["invalid_fast"] += 1
        return
    frame = d[0] & 0x1F
    seq = d[0] >> 5
    if frame == 0 and len(d) < 2:
        state.stats.ignored["invalid_fast"] += 1
        return
    key = (ch, src, dst, pgn, seq)
    s = state.fast.get(key)
    if s is None:
        s = FastSession(pgn, src, dst, prio, ch)
        state.fast[key] = s
    bit = 1 << frame
    if s.frames & bit:
        # A frame index already held: the previous burst was incomplete.
        state.fail(s, REASON_INCOMPLETE, t)
        s = FastSession(pgn, src, dst, prio, ch)
        state.fast[key] = s
    if frame == 0:
        size = min(d[1], FAST_PACKET_MAX_SIZE)
        need = (1 << (1 + size // 7)) - 1
        if s.frames and need != 1 and ((s.frames | 1) & need) == need:
            # Held frames would complete the declared mask the moment frame 0 lands:
            # they are the body of an earlier burst whose frame 0 was lost.
            state.fail(s, REASON_INCOMPLETE, t)
            s = FastSession(pgn, src, dst, prio, ch)
            state.fast[key] = s
        s.size = size
        s.need = need
        part = d[2:8]
        s.buf[0 : len(part)] = part
        s.buf[len(part) : 6] = b"\xff" * (6 - len(part))
    else:
        part = d[1:8]
        i = 6 + 7 * (frame - 1)
        s.buf[i : i + len(part)] = part
        s.buf[i + len(part) : i + 7] = b"\xff" * (7 - len(part))
    s.frames |= bit
    s.prio = prio
    if s.need and s.frames == s.need:
        del state.fast[key]
        state.emit(t, s, s.buf[: s.size])
    else:
        state.set_deadline(s, t, "fast_packet")
