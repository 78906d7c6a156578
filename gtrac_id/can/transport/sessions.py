"""Multi-frame messages: J1939-21 TP (BAM, RTS/CTS), ETP, and NMEA 2000 fast packets.

:class:`Reassembler` is fed the chunks a reader yields, one after another.  For each it
returns the boolean mask of transport frames (TP.CM, TP.DT, ETP.CM, ETP.DT and every
frame of a fast-packet PGN) and the long messages completed in that chunk, as
:class:`LongMessages`.  Sessions still open at the end of a chunk are carried into the next.

Everything is computed for the whole chunk at once but the state machine below, which
sees one frame at a time: by default (``Reassembler(vectorised=True)``) only the frames
that are not part of a complete, in-order fast packet or BAM (see
:mod:`gtrac_id.can.transport.runs`); those are built with numpy, with the same result.

A long message takes the timestamp of its last frame (the frame that completes it).

Rules (what a passive monitor of the bus can check):

TP (PGN 60416 / 60160), sessions per (channel, source, destination):
  - BAM (control 32) or RTS (16) opens a session: size (bytes 1-2), packets (byte 3),
    PGN (bytes 5-7).  A BAM/RTS for a pair that already has an open session closes the
    old one as ``superseded``.  A CM is ignored (``invalid_cm``) when shorter than 8
    bytes, when size or packets is 0, when packets * 7 < size, or when size > 1785.
  - DT: sequence number 1..packets, 7 bytes at (seq - 1) * 7; the message is complete
    when every sequence number has arrived (repeats overwrite: a CTS may ask for
    retransmission); the announced size cuts the payload.  DT frames with no open
    session or a sequence number out of range are counted and ignored.
  - CTS (17) and EndOfMsgAck (19) come from the receiver (so the session key is
    reversed).  An EndOfMsgAck for a session still missing packets closes it as
    ``incomplete`` (the logger lost DT frames the receiver got).
  - Abort (255), from either end, closes the sessions of the pair in both directions,
    whatever PGN it names (canboat's iso-tp test aborts a BAM with PGN 0).
ETP (PGN 51200 / 50944): RTS 20 (size bytes 1-4), CTS 21 (next packet bytes 2-4), DPO 22
  (packet offset bytes 2-4), EOMA 23, abort 255; DT packet number = offset + seq.
Fast packet, sessions per (channel, source, destination, PGN, sequence counter), the
  rules of canboat's analyzer (recombine-frames test): frame 0 carries the length
  (capped at 223) and 6 bytes, frame k >= 1 carries 7 bytes at 6 + 7 (k - 1); frames
  may come in any order; a frame index that the session already holds closes it as
  ``incomplete`` and restarts it with that frame; a frame 0 whose declared frames are
  all already held (the body of an earlier burst whose frame 0 was lost) closes the
  held frames as ``incomplete`` and starts afresh; the message is complete when frame
  0 and exactly the declared frames are held.

Timeouts (J1939-21, 5.12.3), measured on the log's timestamps, see :class:`Timeouts`:
  T1 = 0.75 s between DT packets, T2 = 1.25 s from CTS to DT, T3 = 1.25 s from the last
  DT of a CTS window (or the RTS) to the next CTS, T4 = 1.05 s after a hold CTS (0
  packets); Tr (200 ms) and Th (500 ms) bind the senders and are not checked.  (The same
  values are in ISO 11783-3:2018.)  A BAM times out T1 after its CM or last DT.  NMEA 2000 gives no fast-packet
  timeout in public text; 0.75 s (T1) is used.  ``Reassembler(timeouts=None)`` turns
  timeouts off (canboat's analyzer has none).

Aborted, superseded, incomplete and timed-out sessions are counted by (kind, reason,
PGN, source) and never emitted; :meth:`Reassembler.finish` closes what is still open as
``incomplete``.

The inverse, for the encoder and the twin: :func:`~gtrac_id.can.transport.encode.bam_frames` and
:func:`~gtrac_id.can.transport.encode.fast_packet_frames` return the frames of one long message as arrays.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from gtrac_id.can import j1939
from gtrac_id.can.frames import FLAG_ERROR, FLAG_EXTENDED, FLAG_FD, FLAG_REMOTE, FrameChunk
from gtrac_id.can.transport.fastpacket import fast_frame
from gtrac_id.can.transport.runs import Runs, TransportFrames, find_all_runs, run_messages, schedule
from gtrac_id.can.transport.state import (
    CM_ABORT, CM_BAM, CM_CTS, CM_EOMA, CM_RTS, ECM_CTS, ECM_DPO, ECM_EOMA, ECM_RTS, ETP_MAX_SIZE,
    FAST_PACKET_MAX_SIZE, J1939_TIMEOUTS, KIND_BAM, KIND_ETP, KIND_FAST, KIND_RTS, KINDS,
    REASON_ABORTED, REASON_INCOMPLETE, REASON_SUPERSEDED, REASON_TIMEOUT, TP_MAX_SIZE,
    SessionState, Timeouts,
)

__all__ = [
    "KIND_BAM", "KIND_RTS", "KIND_ETP", "KIND_FAST", "TP_MAX_SIZE", "ETP_MAX_SIZE",
    "FAST_PACKET_MAX_SIZE", "Timeouts", "J1939_TIMEOUTS", "LongMessages", "Reassembled",
    "Reassembler",
]

_FLAG_NOT_DATA = np.uint8(FLAG_REMOTE | FLAG_ERROR | FLAG_FD)


# ------------------------------------------------------------------ output shapes


@dataclass
class LongMessages:
    """Long messages completed in one chunk, in completion order (light columns).

    Attributes
    ----------
    timestamp_s : ndarray of float64, shape (n,)
        Timestamp of the message's last frame.
    pgn : ndarray of uint32
        The PGN carried (for TP/ETP the announced PGN; PDU1 PGNs have PS = 0).
    source, destination : ndarray of uint8
        Originator and receiver (0xFF for BAM and PDU2 fast packets).
    priority : ndarray of uint8
        Priority of the TP.CM / ETP.CM that opened the session, or of the last fast-packet frame.
    channel : ndarray of int16
        Channel index of the frames, as in the chunk (-1 where unknown).
    kind : ndarray of str
        ``"tp.bam"``, ``"tp.rts"``, ``"etp"`` or ``"fast"``.
    payload : list of bytes
        The reassembled payloads, cut to the announced size.
    frame_index : ndarray of int64
        Index, in the chunk fed, of the frame that completed the message (to merge long
        messages in bus order with single frames).
    """

    timestamp_s: np.ndarray
    pgn: np.ndarray
    source: np.ndarray
    destination: np.ndarray
    priority: np.ndarray
    channel: np.ndarray
    kind: np.ndarray
    payload: list
    frame_index: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))

    def __len__(self) -> int:
        return len(self.payload)

    @property
    def length(self) -> np.ndarray:
        """Payload length of each message, int64, shape (n,)."""
        return np.fromiter((len(p) for p in self.payload), dtype=np.int64, count=len(self.payload))

    def select(self, mask) -> "LongMessages":
        """The messages where ``mask`` (boolean or index array, shape (n,)) selects."""
        idx = np.arange(len(self))[mask]
        cols = {c: getattr(self, c)[idx] for c in _ARRAY_COLUMNS}
        return LongMessages(payload=[self.payload[i] for i in idx.tolist()], **cols)

    def padded(self, width: int | None = None, fill: int = 0xFF) -> np.ndarray:
        """Payloads as one (n, width) uint8 array, cut or filled with ``fill``.

        ``width`` defaults to the longest payload (at least 8).
        """
        if width is None:
            width = max([8] + [len(p) for p in self.payload])
        out = np.full((len(self), width), fill, dtype=np.uint8)
        for row, p in enumerate(self.payload):
            b = np.frombuffer(p, dtype=np.uint8)[:width]
            out[row, : b.size] = b
        return out

    def records(self) -> list[dict]:
        """One dict per message (payload as upper-case hex), for tests and messages."""
        cols = {c: [p.hex().upper() for p in self.payload] if c == "payload" else getattr(self, c).tolist() for c in _ROW_ORDER}
        return [{c: cols[c][i] for c in _ROW_ORDER} for i in range(len(self))]

    @classmethod
    def empty(cls) -> "LongMessages":
        return cls._from_rows([])

    @classmethod
    def _from_rows(cls, rows: list[tuple]) -> "LongMessages":
        # rows: (t, pgn, src, dst, prio, channel, kind, payload, frame_index)
        cols = list(zip(*rows)) if rows else [()] * 9
        arrays = {c: np.array(cols[i], dtype=_DTYPES[c]) for i, c in enumerate(_ROW_ORDER) if c != "payload"}
        return cls(payload=list(cols[7]), **arrays)

    @classmethod
    def concat(cls, parts) -> "LongMessages":
        parts = list(parts)
        if not parts:
            return cls.empty()
        arrays = {c: np.concatenate([getattr(p, c).astype("<U6") if c == "kind" else getattr(p, c) for p in parts]) for c in _ARRAY_COLUMNS}
        return cls(payload=[b for p in parts for b in p.payload], **arrays)


_ROW_ORDER = ("timestamp_s", "pgn", "source", "destination", "priority", "channel", "kind", "payload", "frame_index")
_DTYPES = {
    "timestamp_s": np.float64, "pgn": np.uint32, "source": np.uint8, "destination": np.uint8,
    "priority": np.uint8, "channel": np.int16, "kind": "<U6", "frame_index": np.int64,
}
_ARRAY_COLUMNS = tuple(_DTYPES)


class Reassembled(NamedTuple):
    """What :meth:`Reassembler.feed` returns for one chunk."""

    transport: np.ndarray  # bool, shape (n,): transport frames of the chunk
    messages: LongMessages  # long messages completed in the chunk


# ------------------------------------------------------------------ sessions


class _Session:
    """One TP or ETP session: announced size and packets, the packets held."""

    __slots__ = (
        "kind", "pgn", "src", "dst", "prio", "channel", "size", "packets", "buf",
        "got", "ngot", "deadline", "window_end", "offset",
    )

    def __init__(self, kind: str, pgn: int, src: int, dst: int, prio: int, channel: int, size: int, packets: int) -> None:
        self.kind, self.pgn, self.src, self.dst, self.prio, self.channel = kind, pgn, src, dst, prio, channel
        self.size, self.packets = size, packets
        self.deadline = np.inf
        self.window_end = 0  # last packet number of the current CTS window (RTS/ETP)
        self.offset = 0  # ETP data packet offset (DPO)
        self.buf = bytearray(b"\xff" * (packets * 7))
        self.got = bytearray(packets)
        self.ngot = 0


_TP_PGNS = (j1939.PGN_TP_CM, j1939.PGN_TP_DT, j1939.PGN_ETP_CM, j1939.PGN_ETP_DT)


class Reassembler(SessionState):
    """Reassemble TP, ETP and fast-packet messages, chunk after chunk.

    Parameters
    ----------
    timeouts : Timeouts or None
        Session timeouts (default J1939-21); None turns them off.
    fast_packet_pgns : iterable of int or None
        The PGNs to treat as fast packets; default ``j1939.FAST_PACKET_PGNS``.  On a pure
        J1939 bus, leave out 126720 (there it is Proprietary A2, a single frame).
    vectorised : bool
        Build complete in-order fast packets and BAMs with numpy (default) and give only
        the other frames to the state machine; False runs every transport frame through
        the state machine.  The results are the same (tests/test_transport.py checks it).

    Use::

        r = Reassembler()
        for chunk in chunks:
            transport_mask, messages = r.feed(chunk)
        r.finish()
        r.summary()
    """

    def __init__(self, timeouts: Timeouts | None = J1939_TIMEOUTS, fast_packet_pgns=None, vectorised: bool = True) -> None:
        super().__init__(timeouts)
        self.vectorised = bool(vectorised)
        self._fast_lut = j1939.fast_packet_lut(fast_packet_pgns)
        self._transport_lut = self._fast_lut.copy()
        self._transport_lut[list(_TP_PGNS)] = True
        self._finished = False

    # ------------------------------------------------------------ public

    def transport_mask(self, chunk: FrameChunk, pgn=None, j1939_mask=None) -> np.ndarray:
        """Boolean mask of the chunk's transport frames, shape (n,) (no state is touched)."""
        if pgn is None:
            pgn = j1939.pgn_of(chunk.can_id)
        if j1939_mask is None:
            j1939_mask = ((chunk.flags & np.uint8(FLAG_EXTENDED)) != 0) & ((chunk.flags & _FLAG_NOT_DATA) == 0)
        p = np.asarray(pgn)
        try:  # one lookup (PGN mod 2**18), the fastest numpy has
            is_transport = self._transport_lut.take(p, mode="wrap")
        except TypeError:
            is_transport = self._transport_lut[p & 0x3FFFF]
        return j1939_mask & is_transport

    def feed(self, chunk: FrameChunk, pgn=None, source=None, destination=None, j1939_mask=None) -> Reassembled:
        """Take one chunk; return its transport-frame mask and the messages it completed.

        ``pgn``, ``source``, ``destination`` (from :func:`j1939.split_id`, each shape
        (n,)) and ``j1939_mask`` (bool (n,): 29-bit data frames) may be passed when the
        caller has them.
        """
        if self._finished:
            raise RuntimeError("Reassembler.feed() after finish()")
        if pgn is None or source is None or destination is None:
            _prio, pgn, destination, source = j1939.split_id(chunk.can_id)
        mask = self.transport_mask(chunk, pgn, j1939_mask)
        idx = np.flatnonzero(mask)
        self.out = []
        parts = []
        if idx.size:
            f = TransportFrames.of(chunk, idx, pgn, source, destination)
            runs = find_all_runs(f, self.timeouts, self._fast_lut, self.fast, self.tp) if self.vectorised else []
            self._frames(f, runs)
            parts = [self._run_messages(f, r) for r in runs if r.accepted.any()]
        if len(chunk) and self.timeouts is not None:
            t_end = float(chunk.timestamp_s[-1])
            if t_end > self.next_deadline:
                self.expire(t_end)
        out = LongMessages._from_rows(self.out)
        self.out = []
        if parts:
            out = LongMessages.concat([out] + parts)
            out = out.select(np.argsort(out.frame_index, kind="stable"))
        return Reassembled(mask, out)

    def finish(self) -> list[dict]:
        """End of log: close every open session as ``incomplete``; return those records."""
        closed = []
        for table in (self.tp, self.etp, self.fast):
            for s in list(table.values()):
                closed.append(self.fail(s, REASON_INCOMPLETE, None))
            table.clear()
        self.next_deadline = np.inf
        self._finished = True
        return closed

    def summary(self, incomplete=None) -> dict:
        """JSON-ready counters.

        Returns
        -------
        dict with
            ``completed``: {kind: n} for every kind;
            ``failed``: {reason: n} over all kinds;
            ``failed_sessions``: list of {kind, reason, pgn, source, count}, sorted;
            ``ignored_frames``: {category: n} (``orphan_dt``, ``bad_sequence``,
            ``invalid_cm``, ``invalid_fast``);
            ``open_sessions``: sessions open now (0 after :meth:`finish`);
            ``failures``: the first 1000 failure records {time_s, kind, reason, pgn,
            source, destination, received, expected} (``incomplete`` is accepted for
            compatibility and ignored: :meth:`finish` has counted them).
        """
        st = self.stats
        by_reason = Counter()
        for (_kind, reason, _pgn, _src), n in st.failed.items():
            by_reason[reason] += n
        return {
            "completed": {k: int(st.completed.get(k, 0)) for k in KINDS},
            "failed": {r: int(by_reason.get(r, 0)) for r in (REASON_ABORTED, REASON_SUPERSEDED, REASON_TIMEOUT, REASON_INCOMPLETE)},
            "failed_sessions": [
                {"kind": k, "reason": r, "pgn": int(p), "source": int(s), "count": int(n)}
                for (k, r, p, s), n in sorted(st.failed.items(), key=lambda kv: (kv[0][2], kv[0][3], kv[0][0], kv[0][1]))
            ],
            "ignored_frames": {k: int(v) for k, v in sorted(st.ignored.items())},
            "open_sessions": self.open_sessions,
            "failures": list(st.failures),
        }

    # ------------------------------------------------------------ the frame loop

    def _frames(self, f: TransportFrames, runs: list[Runs]) -> None:
        """Hand the frames :func:`schedule` gives (all of them when there are no runs) to
        the state machine, in chunk order; the schedule also does the timeouts."""
        fast_lut = self._fast_lut
        for t, pgn, src, dst, prio, ch, d in schedule(self, f, runs):
            if pgn == j1939.PGN_TP_DT:
                self._tp_dt(t, src, dst, ch, d)
            elif pgn == j1939.PGN_TP_CM:
                self._tp_cm(t, src, dst, prio, ch, d)
            elif pgn == j1939.PGN_ETP_DT:
                self._etp_dt(t, src, dst, ch, d)
            elif pgn == j1939.PGN_ETP_CM:
                self._etp_cm(t, src, dst, prio, ch, d)
            elif fast_lut[pgn]:
                fast_frame(self, t, pgn, src, dst, prio, ch, d)

    def _run_messages(self, f: TransportFrames, runs: Runs) -> LongMessages:
        """The messages of the accepted runs, counted as completed."""
        cols = run_messages(f, runs)
        self.stats.completed[runs.kind] += len(cols["payload"])
        return LongMessages(**cols)

    # ------------------------------------------------------------ TP

    def _open_cm(self, table, key, kind, t, src, dst, prio, ch, pgn, size, packets, which):
        old = table.pop(key, None)
        if old is not None:
            self.fail(old, REASON_SUPERSEDED, t)
        s = _Session(kind, pgn, src, dst, prio, ch, size, packets)
        table[key] = s
        self.set_deadline(s, t, which)
        return s

    def _tp_cm(self, t, src, dst, prio, ch, d: bytes) -> None:
        if not d:
            self.stats.ignored["invalid_cm"] += 1
            return
        control = d[0]
        if control == CM_ABORT:
            self._abort(self.tp, t, ch, src, dst)
            return
        if len(d) < 8:
            self.stats.ignored["invalid_cm"] += 1
            return
        pgn = d[5] | (d[6] << 8) | ((d[7] & 0x03) << 16)
        if control in (CM_BAM, CM_RTS):
            size = d[1] | (d[2] << 8)
            packets = d[3]
            if size == 0 or packets == 0 or packets * 7 < size or size > TP_MAX_SIZE or (control == CM_RTS and dst == j1939.ADDRESS_GLOBAL):
                self.stats.ignored["invalid_cm"] += 1
                return
            kind = KIND_BAM if control == CM_BAM else KIND_RTS
            self._open_cm(self.tp, (ch, src, dst), kind, t, src, dst, prio, ch, pgn, size, packets, "t1" if kind == KIND_BAM else "t3")
        elif control == CM_CTS:
            s = self.tp.get((ch, dst, src))  # from the receiver to the originator
            if s is None or s.kind != KIND_RTS:
                return
            n, nxt = d[1], d[2]
            if n == 0:
                self.set_deadline(s, t, "t4")
            else:
                s.window_end = nxt + n - 1
                self.set_deadline(s, t, "t2")
        elif control == CM_EOMA:
            key = (ch, dst, src)
            s = self.tp.get(key)
            if s is not None and s.kind == KIND_RTS:
                del self.tp[key]
                self.fail(s, REASON_INCOMPLETE, t)

    def _abort(self, table, t, ch, src, dst) -> None:
        for key in ((ch, src, dst), (ch, dst, src)):
            s = table.pop(key, None)
            if s is not None:
                self.fail(s, REASON_ABORTED, t)

    def _tp_dt(self, t, src, dst, ch, d: bytes) -> None:
        s = self.tp.get((ch, src, dst))
        if s is None:
            self.stats.ignored["orphan_dt"] += 1
            return
        if not d or d[0] == 0 or d[0] > s.packets:
            self.stats.ignored["bad_sequence"] += 1
            return
        self._store_packet(s, d[0], d)
        if s.ngot == s.packets:
            del self.tp[(ch, src, dst)]
            self.emit(t, s, s.buf[: s.size])
        elif s.kind == KIND_RTS and d[0] >= s.window_end:
            self.set_deadline(s, t, "t3")
        else:
            self.set_deadline(s, t, "t1")

    @staticmethod
    def _store_packet(s: _Session, number: int, d: bytes) -> None:
        i = number - 1
        chunk = d[1:8]
        s.buf[7 * i : 7 * i + len(chunk)] = chunk
        if len(chunk) < 7:
            s.buf[7 * i + len(chunk) : 7 * i + 7] = b"\xff" * (7 - len(chunk))
        if not s.got[i]:
            s.got[i] = 1
            s.ngot += 1

    # ------------------------------------------------------------ ETP

    def _etp_cm(self, t, src, dst, prio, ch, d: bytes) -> None:
        if not d:
            self.stats.ignored["invalid_cm"] += 1
            return
        control = d[0]
        if control == CM_ABORT:
            self._abort(self.etp, t, ch, src, dst)
            return
        if len(d) < 8:
            self.stats.ignored["invalid_cm"] += 1
            return
        pgn = d[5] | (d[6] << 8) | ((d[7] & 0x03) << 16)
        if control == ECM_RTS:
            size = d[1] | (d[2] << 8) | (d[3] << 16) | (d[4] << 24)
            if size == 0 or size > ETP_MAX_SIZE or dst == j1939.ADDRESS_GLOBAL:
                self.stats.ignored["invalid_cm"] += 1
                return
            packets = -(-size // 7)
            self._open_cm(self.etp, (ch, src, dst), KIND_ETP, t, src, dst, prio, ch, pgn, size, packets, "t3")
        elif control == ECM_CTS:
            s = self.etp.get((ch, dst, src))
            if s is None:
                return
            n = d[1]
            nxt = d[2] | (d[3] << 8) | (d[4] << 16)
            if n == 0:
                self.set_deadline(s, t, "t4")
            else:
                s.window_end = nxt + n - 1
                self.set_deadline(s, t, "t2")
        elif control == ECM_DPO:
            s = self.etp.get((ch, src, dst))
            if s is None:
                return
            s.offset = d[2] | (d[3] << 8) | (d[4] << 16)
            self.set_deadline(s, t, "t1")
        elif control == ECM_EOMA:
            key = (ch, dst, src)
            s = self.etp.pop(key, None)
            if s is not None:
                self.fail(s, REASON_INCOMPLETE, t)

    def _etp_dt(self, t, src, dst, ch, d: bytes) -> None:
        s = self.etp.get((ch, src, dst))
        if s is None:
            self.stats.ignored["orphan_dt"] += 1
            return
        if not d or d[0] == 0:
            self.stats.ignored["bad_sequence"] += 1
            return
        number = s.offset + d[0]
        if number > s.packets:
            self.stats.ignored["bad_sequence"] += 1
            return
        self._store_packet(s, number, d)
        if s.ngot == s.packets:
            del self.etp[(ch, src, dst)]
            self.emit(t, s, s.buf[: s.size])
        elif number >= s.window_end:
            self.set_deadline(s, t, "t3")
        else:
            self.set_deadline(s, t, "t1")
