"""The session state that the transport state machines and the vectorised path share.

The open sessions (TP, ETP and fast packet, each a table by session key), the counters,
the messages completed so far in the chunk, the earliest deadline, and the bookkeeping
that every state machine uses: a session failed, a message emitted, a deadline set,
the sessions past their deadline expired.  :class:`gtrac_id.can.transport.sessions.Reassembler`
is a :class:`SessionState`; :mod:`gtrac_id.can.transport.fastpacket` (the fast-packet
state machine) and :mod:`gtrac_id.can.transport.runs` (the vectorised path) take one.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "KIND_BAM", "KIND_RTS", "KIND_ETP", "KIND_FAST", "KINDS", "TP_MAX_SIZE", "ETP_MAX_SIZE",
    "FAST_PACKET_MAX_SIZE", "CM_BAM", "CM_RTS", "CM_CTS", "CM_EOMA", "CM_ABORT", "ECM_RTS",
    "ECM_CTS", "ECM_DPO", "ECM_EOMA", "REASON_ABORTED", "REASON_SUPERSEDED", "REASON_TIMEOUT",
    "REASON_INCOMPLETE", "MAX_FAILURE_RECORDS", "Timeouts", "J1939_TIMEOUTS", "Stats", "SessionState",
]

# Session kinds
KIND_BAM = "tp.bam"
KIND_RTS = "tp.rts"
KIND_ETP = "etp"
KIND_FAST = "fast"
KINDS = (KIND_BAM, KIND_RTS, KIND_ETP, KIND_FAST)

# Largest payloads
TP_MAX_SIZE = 1785  # 255 packets of 7 bytes
ETP_MAX_SIZE = 117_440_505  # (2**24 - 1) packets of 7 bytes
FAST_PACKET_MAX_SIZE = 223  # 6 + 31 * 7

# TP.CM / ETP.CM control bytes
CM_RTS = 16
CM_CTS = 17
CM_EOMA = 19
CM_BAM = 32
CM_ABORT = 255
ECM_RTS = 20
ECM_CTS = 21
ECM_DPO = 22
ECM_EOMA = 23

# Failure reasons
REASON_ABORTED = "aborted"
REASON_SUPERSEDED = "superseded"
REASON_TIMEOUT = "timeout"
REASON_INCOMPLETE = "incomplete"

MAX_FAILURE_RECORDS = 1000


@dataclass(frozen=True)
class Timeouts:
    """J1939-21 transport timeouts, seconds."""

    t1: float = 0.75  # receiver: between DT packets (and BAM CM -> first DT)
    t2: float = 1.25  # receiver: after CTS, waiting for DT
    t3: float = 1.25  # originator: after the last DT of a window (or RTS), waiting for CTS/EOMA
    t4: float = 1.05  # originator: after a hold CTS (0 packets), waiting for the next CTS
    fast_packet: float = 0.75  # between frames of one fast packet (not standardized; T1)


J1939_TIMEOUTS = Timeouts()


@dataclass
class Stats:
    """Counters of the sessions and frames seen."""

    completed: Counter = field(default_factory=Counter)  # kind -> n
    failed: Counter = field(default_factory=Counter)  # (kind, reason, pgn, source) -> n
    ignored: Counter = field(default_factory=Counter)  # frame category -> n
    failures: list = field(default_factory=list)  # first MAX_FAILURE_RECORDS failure records


class SessionState:
    """Open sessions, counters and completed messages, with their bookkeeping.

    Attributes
    ----------
    timeouts : Timeouts or None
        Session timeouts; None turns them off.
    tp, etp : dict
        (channel, source, destination) -> open TP / ETP session.
    fast : dict
        (channel, source, destination, pgn, sequence counter) -> open fast-packet session.
    next_deadline : float
        At most the earliest deadline of an open session.
    stats : Stats
    out : list of tuple
        Messages completed in the current chunk: (t, pgn, source, destination, priority,
        channel, kind, payload, frame_index).
    frame : int
        Index, in the chunk, of the frame the state machine is taking.

    A session has ``kind``, ``pgn``, ``src``, ``dst``, ``prio``, ``channel`` and
    ``deadline``; a fast-packet one ``frames`` and ``need`` (bit masks), a TP/ETP one
    ``ngot`` and ``packets``.
    """

    def __init__(self, timeouts: Timeouts | None) -> None:
        self.timeouts = timeouts
        self.tp: dict[tuple, object] = {}
        self.etp: dict[tuple, object] = {}
        self.fast: dict[tuple, object] = {}
        self.next_deadline = np.inf
        self.stats = Stats()
        self.out: list[tuple] = []
        self.frame = -1

    @property
    def open_sessions(self) -> int:
        """Sessions open now (carried into the next chunk)."""
        return len(self.tp) + len(self.etp) + len(self.fast)

    def fail(self, s, reason: str, t) -> dict:
        """Count session ``s`` as failed for ``reason`` at time ``t`` (None: end of log);
        return its failure record."""
        if s.kind == KIND_FAST:
            received, expected = bin(s.frames).count("1"), (bin(s.need).count("1") if s.need else None)
        else:
            received, expected = s.ngot, s.packets
        rec = {"time_s": None if t is None else float(t), "kind": s.kind, "reason": reason, "pgn": int(s.pgn),
               "source": int(s.src), "destination": int(s.dst), "received": received, "expected": expected}
        self.stats.failed[(s.kind, reason, int(s.pgn), int(s.src))] += 1
        if len(self.stats.failures) < MAX_FAILURE_RECORDS:
            self.stats.failures.append(rec)
        return rec

    def emit(self, t, s, payload) -> None:
        """Session ``s`` completed at time ``t`` with ``payload``."""
        self.stats.completed[s.kind] += 1
        self.out.append((t, s.pgn, s.src, s.dst, s.prio, s.channel, s.kind, bytes(payload), self.frame))

    def set_deadline(self, s, t: float, which: str) -> None:
        """Session ``s`` times out ``timeouts.<which>`` after ``t``."""
        if self.timeouts is None:
            s.deadline = np.inf
            return
        s.deadline = t + getattr(self.timeouts, which)
        if s.deadline < self.next_deadline:
            self.next_deadline = s.deadline

    def expire(self, t: float) -> None:
        """Fail (``timeout``) every session whose deadline is before ``t``."""
        nxt = np.inf
        for table in (self.tp, self.etp, self.fast):
            dead = [k for k, s in table.items() if s.deadline < t]
            for k in dead:
                s = table.pop(k)
                self.fail(s, REASON_TIMEOUT, s.deadline)
            for s in table.values():
                if s.deadline < nxt:
                    nxt = s.deadline
        self.next_deadline = nxt
