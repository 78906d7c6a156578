"""The vectorised path of transport reassembly: complete, in-order sessions built with numpy.

A *run* is a session in its
common shape: its opening frame (fast-packet frame 0, or a TP.CM BAM) followed, among
the frames of its session key and in chunk order, by exactly the frames it declared
(frame 1..k-1, or TP.DT 1..n), every one 8 bytes long, with no gap long enough for a
timeout.  A run whose key has no open session when it opens completes at its last frame
whatever else goes on around it, so its message is built with array indexing and its
frames never reach the state machine.  Whether the key is free is known in numpy for
most runs (the previous frame of the key ended a run); for the others (the first run of
a key that is open at the chunk start, or that follows an irregular frame) the
reassembler asks the state machine at the run's first frame, in bus order, and hands
the run's frames to it if the key is taken (:func:`schedule`).
"""

from __future__ import annotations

import heapq
from typing import Callable, Iterator, NamedTuple

import numpy as np

from gtrac_id.can import j1939
from gtrac_id.can.frames import FrameChunk
from gtrac_id.can.transport.state import (
    CM_BAM, FAST_PACKET_MAX_SIZE, KIND_BAM, KIND_FAST, TP_MAX_SIZE, SessionState, Timeouts,
)

__all__ = [
    "TransportFrames", "Runs", "find_runs", "fast_key", "fast_runs", "bam_runs", "run_messages",
    "find_all_runs", "schedule", "expire_between",
]

_CH_OFFSET = 32768  # int16 channel -> non-negative key field


class TransportFrames(NamedTuple):
    """The transport frames of one chunk, in chunk order (m frames).

    ``index`` (int64) is each frame's index in the chunk; ``t`` (float64), ``pgn``
    (uint32), ``source``, ``destination``, ``priority`` (uint8), ``channel`` (int16) and
    ``length`` (uint8, the data length cut to 8) have shape (m,); ``data`` is (m, 8) uint8.
    """

    index: np.ndarray
    t: np.ndarray
    pgn: np.ndarray
    source: np.ndarray
    destination: np.ndarray
    priority: np.ndarray
    channel: np.ndarray
    length: np.ndarray
    data: np.ndarray

    @classmethod
    def of(cls, chunk: FrameChunk, idx: np.ndarray, pgn, source, destination) -> "TransportFrames":
        """The frames ``idx`` (int64, (m,), ascending) of ``chunk``; ``pgn``, ``source``,
        ``destination``: arrays of shape (n,) for the whole chunk, as :func:`j1939.split_id`."""
        return cls(
            index=idx,
            t=chunk.timestamp_s[idx],
            pgn=np.asarray(pgn)[idx],
            source=np.asarray(source)[idx],
            destination=np.asarray(destination)[idx],
            priority=((chunk.can_id[idx] >> np.uint32(26)) & np.uint32(7)).astype(np.uint8),
            channel=chunk.channel[idx],
            length=np.minimum(chunk.dlc[idx], 8),
            data=np.ascontiguousarray(chunk.data.take(idx, axis=0)[:, :8]),
        )


class Runs:
    """The candidate runs of one kind in one chunk (see the module docstring).

    Attributes
    ----------
    kind : str
        Session kind of the runs (``"fast"`` or ``"tp.bam"``).
    pos : ndarray of int64, shape (g,)
        Transport positions (indices into :class:`TransportFrames`) of the grouped frames,
        sorted by session key, then chunk order.
    head, end : ndarray of int64, shape (r,)
        First and last frame of each run, as indices into ``pos``.
    head_pos : ndarray of int64, shape (r,)
        ``pos[head]``.
    check : ndarray of bool, shape (r,)
        The key's state is unknown in numpy: the state machine is asked at the run's start.
    succ : ndarray of int64, shape (r,)
        The run that starts on the next frame of the same key, or -1: it needs asking if
        this run is refused.
    accepted : ndarray of bool, shape (r,)
        Cleared for each run handed to the state machine (:meth:`refuse_if_taken`).
    table : dict
        The state machine's open sessions of this kind, by session key.
    key_of : callable
        Transport position of a run's first frame -> its key in ``table`` (a tuple).
    """

    def __init__(
        self,
        kind: str,
        table: dict,
        key_of: Callable[[int], tuple],
        pos: np.ndarray,
        head: np.ndarray,
        end: np.ndarray,
        check: np.ndarray,
        succ: np.ndarray,
    ) -> None:
        self.kind = kind
        self.table = table
        self.key_of = key_of
        self.pos = pos
        self.head = head
        self.end = end
        self.head_pos = pos[head]
        self.check = check
        self.succ = succ
        self.accepted = np.ones(head.shape[0], bool)

    def __len__(self) -> int:
        return int(self.head.shape[0])

    def members(self, r: int) -> list[int]:
        """Transport positions of run ``r``'s frames after its first."""
        return self.pos[self.head[r] + 1 : self.end[r] + 1].tolist()

    def refuse_if_taken(self, r: int) -> bool:
        """At run ``r``'s first frame: True (and the run is refused) if its key is open."""
        if self.key_of(int(self.head_pos[r])) in self.table:
            self.accepted[r] = False
            return True
        return False

    def member_positions(self, only_accepted: bool = False) -> np.ndarray:
        """Transport positions of every frame of the (accepted) runs, int64, run by run."""
        sel = np.flatnonzero(self.accepted) if only_accepted else np.arange(len(self))
        h, e = self.head[sel], self.end[sel]
        lens = e - h + 1
        within = np.arange(int(lens.sum())) - np.repeat(np.cumsum(lens) - lens, lens)
        return self.pos[np.repeat(h, lens) + within]


def find_runs(
    sel: np.ndarray,
    key: np.ndarray,
    num: np.ndarray,
    extra: np.ndarray,
    ok: np.ndarray,
    t: np.ndarray,
    pmax: np.ndarray | None,
    timeout: float | None,
    open_keys: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Find candidate runs among one kind's frames.

    Parameters
    ----------
    sel : ndarray of int64, shape (g,)
        Transport positions of the frames (chunk order).
    key : ndarray of int64, shape (g,)
        Session key of each frame, as one integer.
    num : ndarray of int32, shape (g,)
        Frame number within the session: 0 for an opening frame; a run needs its frames
        numbered 0, 1, 2, ... (give frames that never belong to a run a negative number
        that no step can reach).
    extra : ndarray of int64, shape (g,)
        For an opening frame, the number of frames that follow it in its session; -1
        for every other frame.
    ok : ndarray of bool, shape (g,)
        Frames a run may contain (8 data bytes).
    t, pmax : ndarray of float64, shape (m,)
        Timestamps of all transport frames and their running maximum (``np.fmax``: NaN
        timestamps, which expire nothing, are passed over).
    timeout : float or None
        Largest gap between two frames of a session (None: no timeouts).
    open_keys : ndarray of int64
        Keys with a session open at the chunk start.

    Returns
    -------
    pos, head, end, check, succ : ndarrays, as the attributes of :class:`Runs`.
    """
    order = np.argsort(key, kind="stable")
    pos, k, nm, ex = sel[order], key[order], num[order], extra[order]
    same = k[1:] == k[:-1]
    step = same & (nm[1:] == nm[:-1] + 1) & ok[order][1:]
    if timeout is not None:
        # No frame between two frames of the session (up to the second) may be later
        # than the first's deadline: pmax bounds them all.
        step &= pmax[pos[1:]] <= t[pos[:-1]] + timeout
    bad = np.concatenate(([0], np.cumsum(~step)))
    head = np.flatnonzero(ex >= 0)
    end = head + ex[head]
    keep = end < k.shape[0]
    head, end = head[keep], end[keep]
    keep = bad[end] == bad[head]
    head, end = head[keep], end[keep]
    is_end = np.zeros(k.shape[0] + 1, bool)
    is_end[end] = True
    has_pred = np.zeros(head.shape[0], bool)
    nz = head > 0
    has_pred[nz] = same[head[nz] - 1]
    first_open = np.isin(k[head], open_keys) if open_keys.size else np.zeros(head.shape[0], bool)
    check = np.where(has_pred, ~is_end[head - 1], first_open)
    # Successor: the run that opens right after this one's last frame, same key.
    run_at = np.full(k.shape[0] + 1, -1, np.int64)
    run_at[head] = np.arange(head.shape[0])
    nxt = end + 1
    succ = np.where(np.concatenate((same, [False]))[end], run_at[nxt], -1)
    return pos, head, end, check, succ


def fast_key(ch, src, dst, pgn, seq):
    """Fast-packet session keys (channel, source, destination, 18-bit PGN, sequence
    counter) as one int64 each; takes int64 arrays of one shape, or Python ints."""
    return ((ch + _CH_OFFSET) << 37) | (pgn << 19) | (src << 11) | (dst << 3) | seq


def fast_runs(f: TransportFrames, sel: np.ndarray, timeout: float | None, pmax: np.ndarray | None, table: dict) -> Runs:
    """Candidate fast-packet runs among the transport frames ``sel`` (int64, (g,))."""
    d = f.data.take(sel, axis=0)
    i64 = np.int64
    key = fast_key(
        f.channel[sel].astype(i64),
        f.source[sel].astype(i64),
        f.destination[sel].astype(i64),
        f.pgn[sel].astype(i64),
        (d[:, 0] >> 5).astype(i64),
    )
    num = (d[:, 0] & 0x1F).astype(np.int32)
    ok = f.length[sel] == 8
    size = np.minimum(d[:, 1], FAST_PACKET_MAX_SIZE).astype(i64)
    extra = np.where((num == 0) & ok, size // 7, -1)
    open_keys = np.array([fast_key(*k) for k in table], i64)
    found = find_runs(sel, key, num, extra, ok, f.t, pmax, timeout, open_keys)

    def key_of(p: int) -> tuple:
        return (int(f.channel[p]), int(f.source[p]), int(f.destination[p]), int(f.pgn[p]), int(f.data[p, 0]) >> 5)

    return Runs(KIND_FAST, table, key_of, *found)


def bam_runs(f: TransportFrames, sel: np.ndarray, timeout: float | None, pmax: np.ndarray | None, table: dict) -> Runs:
    """Candidate BAM runs (TP.CM BAM, then TP.DT 1..n) among the TP frames ``sel`` (int64, (g,))."""
    i64 = np.int64
    d = f.data.take(sel, axis=0)
    sa, da = f.source[sel].astype(i64), f.destination[sel].astype(i64)
    # A CM from address 255 reaches the sessions (its destination, 255) (a CTS, EOMA or
    # abort names the session by its reversed key): group it there.
    swap = sa == j1939.ADDRESS_GLOBAL
    key = ((f.channel[sel].astype(i64) + _CH_OFFSET) << 16) | (np.where(swap, da, sa) << 8) | np.where(swap, sa, da)
    ok = f.length[sel] == 8
    size = d[:, 1].astype(i64) | (d[:, 2].astype(i64) << 8)
    packets = d[:, 3].astype(i64)
    is_cm = f.pgn[sel] == j1939.PGN_TP_CM
    head = is_cm & ok & (d[:, 0] == CM_BAM) & (da == j1939.ADDRESS_GLOBAL) & ~swap
    head &= (size > 0) & (packets > 0) & (packets * 7 >= size) & (size <= TP_MAX_SIZE)
    num = np.where(is_cm, np.where(head, 0, -1000), d[:, 0]).astype(np.int32)
    extra = np.where(head, packets, -1)
    open_keys = np.array([((c + _CH_OFFSET) << 16) | (s << 8) | t for c, s, t in table], i64)
    found = find_runs(sel, key, num, extra, ok, f.t, pmax, timeout, open_keys)

    def key_of(p: int) -> tuple:
        return (int(f.channel[p]), int(f.source[p]), int(f.destination[p]))

    return Runs(KIND_BAM, table, key_of, *found)


def run_messages(f: TransportFrames, runs: Runs) -> dict:
    """Columns of :class:`~gtrac_id.can.transport.sessions.LongMessages` for the accepted runs.

    Each message is stamped with, and indexed by, its last frame; fast packets take that
    frame's priority, BAMs the TP.CM's.  Data bytes 1..7 of the runs' frames, joined, hold
    every payload in one piece: a fast packet's from its frame 0's byte 2 on, a BAM's from
    its first TP.DT's byte 1 on.
    """
    acc = runs.accepted
    h, e = runs.head[acc], runs.end[acc]
    head_pos, end_pos = runs.pos[h], runs.pos[e]
    lens = e - h + 1
    first = 7 * (np.cumsum(lens) - lens)  # offset of each run's first frame in ``body``
    body = f.data.take(runs.member_positions(only_accepted=True), axis=0)[:, 1:].tobytes()
    d = f.data.take(head_pos, axis=0).astype(np.int64)
    if runs.kind == KIND_FAST:
        first += 1  # frame 0's length byte
        sizes, prio, pgn = np.minimum(d[:, 1], FAST_PACKET_MAX_SIZE), f.priority[end_pos], f.pgn[head_pos]
    else:
        first += 7  # the TP.CM carries no payload
        sizes, prio = d[:, 1] | (d[:, 2] << 8), f.priority[head_pos]
        pgn = d[:, 5] | (d[:, 6] << 8) | ((d[:, 7] & 0x03) << 16)
    payloads = [body[o : o + n] for o, n in zip(first.tolist(), sizes.tolist())]
    return dict(
        timestamp_s=f.t[end_pos].astype(np.float64),
        pgn=pgn.astype(np.uint32),
        source=f.source[head_pos].astype(np.uint8),
        destination=f.destination[head_pos].astype(np.uint8),
        priority=prio.astype(np.uint8),
        channel=f.channel[head_pos].astype(np.int16),
        kind=np.full(len(payloads), runs.kind, "<U6"),
        payload=payloads,
        frame_index=f.index[end_pos].astype(np.int64),
    )


def find_all_runs(f: TransportFrames, timeouts: Timeouts | None, fast_lut: np.ndarray, fast_table: dict, tp_table: dict) -> list[Runs]:
    """The candidate runs of a chunk: fast packets (``fast_lut``: bool, (2**18,)) and TP BAMs.

    ``timeouts`` is the reassembler's :class:`~gtrac_id.can.transport.state.Timeouts` or None;
    the tables are its open fast-packet and TP sessions.
    """
    pmax = None if timeouts is None else np.fmax.accumulate(f.t)
    p = f.pgn
    is_tp = (p == j1939.PGN_TP_CM) | (p == j1939.PGN_TP_DT)
    is_fast = ~is_tp & (p != j1939.PGN_ETP_CM) & (p != j1939.PGN_ETP_DT) & fast_lut[p]
    runs = []
    if is_fast.any():
        runs.append(fast_runs(f, np.flatnonzero(is_fast), None if timeouts is None else timeouts.fast_packet, pmax, fast_table))
    if is_tp.any():
        runs.append(bam_runs(f, np.flatnonzero(is_tp), None if timeouts is None else timeouts.t1, pmax, tp_table))
    return [r for r in runs if len(r)]


def schedule(host: SessionState, f: TransportFrames, runs: list[Runs]) -> Iterator[tuple]:
    """The frames the state machine must see, in chunk order, with every timeout on the way.

    Yields ``(t, pgn, source, destination, priority, channel, data bytes)`` for each
    transport frame of no accepted run, after setting ``host.frame`` (its chunk index)
    and expiring the sessions whose deadline it passes (``host.expire``), as the state
    machine does before each frame.  The expiries the frames of accepted runs would have
    caused are replayed where they fall (:func:`expire_between`).  At the first frame of
    each run marked ``check`` the key's table is asked: if the key is open, the run is
    refused, its frames are yielded in their turn, and the run that follows it on the
    same key is checked in its turn.  With no runs, every frame is yielded.
    """
    m = f.index.shape[0]
    checks: dict[int, tuple] = {}
    pmax = None
    if runs:
        in_run = np.zeros(m, bool)
        for R in runs:
            in_run[R.member_positions()] = True
            for r in np.flatnonzero(R.check).tolist():
                checks[int(R.head_pos[r])] = (R, r)
        keep = ~in_run
        if checks:  # the union, sorted (a mask: np.union1d would import numpy.ma, 15-40 ms)
            keep[np.fromiter(checks, np.int64, len(checks))] = True
        ev = np.flatnonzero(keep)
        if host.timeouts is not None:
            pmax = np.fmax.accumulate(f.t)
    else:
        ev = np.arange(m)
    evl, ts, fi = ev.tolist(), f.t[ev].tolist(), f.index[ev].tolist()
    pg, sa, da = f.pgn[ev].tolist(), f.source[ev].tolist(), f.destination[ev].tolist()
    pr, chs, dl = f.priority[ev].tolist(), f.channel[ev].tolist(), f.length[ev].tolist()
    raw = f.data.take(ev, axis=0).tobytes()
    heap: list[int] = []  # frames of refused runs and the checks they pass on
    n, k, prev = len(evl), 0, -1
    while True:
        if heap and (k >= n or heap[0] < evl[k]):
            p = heapq.heappop(heap)
            t, pgn, src, dst = float(f.t[p]), int(f.pgn[p]), int(f.source[p]), int(f.destination[p])
            prio, ch, d = int(f.priority[p]), int(f.channel[p]), f.data[p, : f.length[p]].tobytes()
            host.frame = int(f.index[p])
        elif k < n:
            p, t, pgn, src, dst, prio, ch = evl[k], ts[k], pg[k], sa[k], da[k], pr[k], chs[k]
            d = raw[8 * k : 8 * k + dl[k]]
            host.frame = fi[k]
            k += 1
        else:
            break
        if pmax is not None and p - prev > 1 and pmax[p - 1] > host.next_deadline:
            expire_between(host, f.t[prev + 1 : p])
        prev = p
        if t > host.next_deadline:
            host.expire(t)
        if checks and p in checks:
            R, r = checks.pop(p)
            if not R.refuse_if_taken(r):
                continue
            for q in R.members(r):
                heapq.heappush(heap, q)
            s = int(R.succ[r])
            if s >= 0:
                checks[int(R.head_pos[s])] = (R, s)
                heapq.heappush(heap, int(R.head_pos[s]))
        yield t, pgn, src, dst, prio, ch, d
    if pmax is not None and prev < m - 1 and pmax[m - 1] > host.next_deadline:
        expire_between(host, f.t[prev + 1 : m])


def expire_between(host: SessionState, t: np.ndarray) -> None:
    """The expiries that frames at times ``t`` (float64, (k,), frames of accepted runs, in
    chunk order) cause, in order: each frame expires what it is later than."""
    while t.size:
        over = t > host.next_deadline
        j = int(over.argmax())
        if not over[j]:
            return
        host.expire(float(t[j]))
        t = t[j + 1 :]
