"""Frames -> decoded message samples, chunk by chunk, with the frame accounting.

:class:`LogDecoder` takes the chunks a reader yields and, for each, classifies every
frame (decoded, transport, unknown), reassembles transport sessions (kept open across
chunks), decodes all frames of a PGN at once against the DBC, and keeps the node table,
the bus health and the counts of docs/commands/decode.md ('Frame accounting')::

    records = frames + malformed
    frames  = decoded + transport + unknown
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from gtrac_id.can import j1939
from gtrac_id.can.dbc import Database, MessageLayout
from gtrac_id.can.decode import decode_reference_stations
from gtrac_id.can.decode_rows import decode_message_at
from gtrac_id.can.frames import FLAG_ERROR, FLAG_EXTENDED, FLAG_FD, FLAG_REMOTE, FrameChunk
from gtrac_id.can.health import CHECKSUM_PGNS, COUNTER_PGNS, HealthTracker, gtrac_checksum
from gtrac_id.can.nodes import NodeTable
from gtrac_id.can.transport.sessions import Reassembler

__all__ = ["MessageSamples", "FrameCounts", "LogDecoder"]

_NO_MESSAGE = 0xFFFF  # code of a PGN the database does not hold
_ANY = -1  # a message decoded from every sender
_BY_FUNCTION = -3  # from the address a NAME function holds (never a source address)


@dataclass
class MessageSamples:
    """All samples of one message (one PGN, every source address) in one chunk.

    Attributes
    ----------
    layout : MessageLayout
    time_s : ndarray of float64, shape (n,)
        Timestamp of each sample (of the last frame for a multi-frame message).
    source_address : ndarray of uint8, shape (n,)
    signals : dict of str to ndarray of float64, each shape (n,)
        Physical values, NaN where missing or erroneous.
    frame_index : ndarray of int64, shape (n,)
        Index in the chunk of the frame that carried (or completed) each sample, so
        that samples of all messages can be put back in bus order without a sort.
    extra : dict
        Message-specific parts the DBC cannot describe (129029's reference stations).
    """

    layout: MessageLayout
    time_s: np.ndarray
    source_address: np.ndarray
    signals: dict[str, np.ndarray]
    frame_index: np.ndarray
    extra: dict = field(default_factory=dict)

    @property
    def pgn(self) -> int:
        return self.layout.pgn

    def __len__(self) -> int:
        return int(self.time_s.shape[0])


@dataclass
class FrameCounts:
    """The frame accounting of a log (docs/commands/decode.md, 'Frame accounting')."""

    records: int = 0
    frames: int = 0
    decoded_frames: int = 0
    transport_frames: int = 0
    unknown_frames: int = 0
    malformed_records: int = 0

    def to_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class LogDecoder:
    """Decode a log's chunks one after another.

    A message that the database says only certain senders send (:class:`MessageLayout`
    ``source_address`` / ``sender_function``: the G-trac proprietary 65296-65299, whose
    numbers other vehicles use for other messages) is decoded only from them; its
    frames from any other address are unknown frames.  The sender is that fixed address,
    or, for a message of a NAME function (the automation computer's commands, function
    130), the address that function's NAME holds by the Address Claimed frames before
    the frame (:meth:`NodeTable.function_address`: 0x80 while it has not claimed, as the
    tractor takes commands).  ``sources`` (``--source PGN=SA``) names the one sender of
    such a message instead.  Every path that decodes a log (decode, metrics and
    analysis, replay, the twin's tests) goes through here, so the rule holds on all.

    Parameters
    ----------
    database : Database
        The messages to decode, by PGN.
    sources : mapping of int to int, optional
        PGN -> source address: for a message restricted to certain senders, the one
        address it is decoded from (other messages are decoded from every address; the
        decode's channels narrow them afterwards).
    """

    def __init__(self, database: Database, sources: Mapping[int, int] | None = None) -> None:
        self.database = database
        self.sources = {int(k): int(v) for k, v in (sources or {}).items()}
        # PGN -> small message code by table lookup: replaces np.isin, and a stable sort
        # of uint16 codes is a radix sort (a fifth of the cost of sorting the PGNs).
        self._layouts = [database.messages_by_pgn[p] for p in sorted(database.messages_by_pgn)]
        self._code_of_pgn = np.full(1 << 18, _NO_MESSAGE, np.uint16)
        for code, layout in enumerate(self._layouts):
            self._code_of_pgn[layout.pgn] = code
        # Messages decoded only from certain senders, by message code: the one address
        # (int16), or _BY_FUNCTION for a message of a NAME function (its address follows
        # the claims: self._functions), or _ANY.
        self._sender_of_code = np.full(len(self._layouts), _ANY, np.int16)
        self._functions: dict[int, tuple[int, int]] = {}  # code -> (NAME function, address before a claim)
        for code, layout in enumerate(self._layouts):
            if layout.source_address is None:
                continue
            if layout.pgn in self.sources:
                self._sender_of_code[code] = self.sources[layout.pgn]
            elif layout.sender_function is not None:
                self._sender_of_code[code] = _BY_FUNCTION
                self._functions[code] = (layout.sender_function, layout.source_address)
            else:
                self._sender_of_code[code] = layout.source_address
        self._restricted = np.zeros(1 << 16, bool)  # by code (0xFFFF: no message)
        self._restricted[: len(self._layouts)] = self._sender_of_code != _ANY
        self._any_restricted = bool(self._restricted.any())
        self._claims_taken = False  # this chunk's claims already in the node table
        self.counts = FrameCounts()
        # On a J1939 bus PGN 126720 (0x1EF00) is Proprietary A2, sent as single frames
        # (809 of them in the John Deere logs); NMEA 2000 uses it for proprietary fast
        # packets.  This is a tractor bus: take it as J1939.
        self.reassembler = Reassembler(fast_packet_pgns=j1939.FAST_PACKET_PGNS - {j1939.PGN_PROPRIETARY_A2})
        self.nodes = NodeTable()
        self.health = HealthTracker()
        self.long_messages_unknown = 0
        self.other_channel_frames = 0
        self.malformed_examples: list[tuple[int, str]] = []
        self.stopped: str | None = None
        self.first_s = np.inf
        self.last_s = -np.inf

    def feed(self, chunk: FrameChunk) -> list[MessageSamples]:
        """Account and decode one chunk; return its samples per message, in PGN order."""
        c = self.counts
        n = len(chunk)
        # Frames of other buses (--channel) are not records of the bus decoded.
        skipped = getattr(chunk, "skipped_other_channel", 0)
        self.other_channel_frames += skipped
        c.records += chunk.records - skipped
        c.malformed_records += chunk.malformed
        c.frames += n
        if chunk.malformed_examples and len(self.malformed_examples) < 20:
            self.malformed_examples.extend(chunk.malformed_examples[: 20 - len(self.malformed_examples)])
        if chunk.stopped:
            self.stopped = chunk.stopped
        if n == 0:
            return []
        self.first_s = min(self.first_s, float(chunk.timestamp_s.min()))
        self.last_s = max(self.last_s, float(chunk.timestamp_s.max()))

        # Data frames of 29-bit identifiers are J1939 traffic; 11-bit, remote, error and
        # CAN FD frames are unknown on this bus.
        j1939_frame = (chunk.flags & (FLAG_EXTENDED | FLAG_REMOTE | FLAG_ERROR | FLAG_FD)) == FLAG_EXTENDED
        _prio, pgn, dest, src = j1939.split_id(chunk.can_id)
        transport_mask, long_msgs = self.reassembler.feed(chunk, pgn, src, dest, j1939_frame)
        code = self._code_of_pgn[pgn]
        decodable = j1939_frame & ~transport_mask & (code != _NO_MESSAGE)
        self._claims_taken = False
        if self._any_restricted:
            restricted = decodable & self._restricted[code]
            if restricted.any():
                self._from_senders(chunk, decodable, restricted, code, pgn, src)
        n_transport = int(np.count_nonzero(transport_mask))
        n_decoded = int(np.count_nonzero(decodable))
        c.transport_frames += n_transport
        c.decoded_frames += n_decoded
        c.unknown_frames += n - n_transport - n_decoded

        out: list[MessageSamples] = []
        idx = np.flatnonzero(decodable)
        if idx.size:
            k = code[idx]
            order = np.argsort(k, kind="stable")
            idx, k = idx[order], k[order]
            cuts = np.flatnonzero(np.diff(k)) + 1
            for group in np.split(idx, cuts):
                layout = self._layouts[int(code[group[0]])]
                out.append(self._samples(layout, chunk.timestamp_s[group], src[group], chunk.data, chunk.dlc,
                                         group, group))
        out.extend(self._long_samples(long_msgs))
        out.sort(key=lambda m: m.pgn)
        return out

    def _samples(
        self,
        layout: MessageLayout,
        t: np.ndarray,
        sa: np.ndarray,
        data: np.ndarray,
        length: np.ndarray,
        rows: np.ndarray,
        frame_index: np.ndarray,
    ) -> MessageSamples:
        """The samples of one message: rows ``rows`` of ``data`` (payloads) and ``length``."""
        signals = decode_message_at(layout, data, rows, length)
        ms = MessageSamples(layout, t, sa.astype(np.uint8), signals, np.asarray(frame_index, np.int64))
        needs_payload = layout.pgn == j1939.PGN_ADDRESS_CLAIMED or (
            layout.pgn in CHECKSUM_PGNS and "Checksum" in signals)
        payload = data[rows] if needs_payload else None
        self._track(ms, payload)
        if layout.pgn == j1939.PGN_ADDRESS_CLAIMED and not self._claims_taken:
            self.nodes.update(t, sa, payload)
        return ms

    def _from_senders(self, chunk: FrameChunk, decodable: np.ndarray, restricted: np.ndarray, code: np.ndarray,
                      pgn: np.ndarray, src: np.ndarray) -> None:
        """Clear ``decodable`` (in place) where a restricted message (``restricted``) comes
        from another sender than its own.

        A message of a NAME function is judged, frame by frame, by the claims before it:
        then this chunk's Address Claimed frames go to the node table here, one by one
        (and not again in :meth:`_samples`).
        """
        idx = np.flatnonzero(restricted)
        c = code[idx]
        allowed = self._sender_of_code[c]
        by_function = allowed == _BY_FUNCTION
        ok = src[idx] == allowed  # False where by function, for now
        if by_function.any():
            decodable[idx[~ok & ~by_function]] = False  # the fixed senders first: claims may be one
            sel = np.flatnonzero(by_function)
            at, cf = idx[sel], c[sel]
            claims = np.flatnonzero(decodable & (pgn == j1939.PGN_ADDRESS_CLAIMED))
            present = np.flatnonzero(np.bincount(cf))  # (np.unique imports numpy.ma: 8 ms of start-up)
            held = self._held_addresses(chunk, src, claims, set(present.tolist()))
            k = np.searchsorted(claims, at)  # claims before each frame
            sender = np.empty(sel.size, np.int64)
            for code_k, addresses in held.items():
                mine = cf == code_k
                sender[mine] = addresses[k[mine]]
            ok[sel] = src[at] == sender
        decodable[idx[~ok]] = False

    def _held_addresses(self, chunk: FrameChunk, src: np.ndarray, claims: np.ndarray,
                        codes: set[int]) -> dict[int, np.ndarray]:
        """Feed the chunk's claims (rows ``claims``) to the node table one by one; return per
        message code of ``codes`` its sender's address before them and after each
        (int64, -1 for none; :meth:`NodeTable.function_address`)."""
        rules = {k: self._functions[k] for k in codes}
        out = {k: [self.nodes.function_address(f, a)] for k, (f, a) in rules.items()}
        t, data = chunk.timestamp_s, chunk.data
        for i in claims.tolist():
            self.nodes.update(t[i: i + 1], src[i: i + 1], data[i: i + 1])
            for k, (f, a) in rules.items():
                out[k].append(self.nodes.function_address(f, a))
        self._claims_taken = True
        return {k: np.array([-1 if a is None else a for a in v], np.int64) for k, v in out.items()}

    def _long_samples(self, long_msgs) -> list[MessageSamples]:
        out = []
        if long_msgs is None or len(long_msgs) == 0:
            return out
        pgns = np.asarray(long_msgs.pgn)
        for p in sorted(set(pgns.tolist())):
            layout = self.database.messages_by_pgn.get(int(p))
            sel = np.flatnonzero(pgns == p)
            if layout is None:
                self.long_messages_unknown += int(sel.size)
                continue
            payloads = [long_msgs.payload[i] for i in sel]
            width = max(max(len(b) for b in payloads), 8)
            data = np.zeros((sel.size, width), np.uint8)
            lengths = np.empty(sel.size, np.int64)
            for row, b in enumerate(payloads):
                data[row, : len(b)] = np.frombuffer(b, np.uint8)
                lengths[row] = len(b)
            t = np.asarray(long_msgs.timestamp_s)[sel]
            sa = np.asarray(long_msgs.source)[sel]
            ms = self._samples(layout, t, sa, data, lengths, np.arange(sel.size),
                               np.asarray(long_msgs.frame_index)[sel])
            if layout.pgn == 129029:
                ms.extra["reference_stations"] = decode_reference_stations(payloads)
            out.append(ms)
        return out

    def _track(self, ms: MessageSamples, data: np.ndarray | None) -> None:
        """Feed the bus-health figures of one message's samples, per source address
        (``data``: the samples' payloads, needed only for checksummed messages)."""
        sas = ms.source_address
        one_source = sas.size == 0 or sas.min() == sas.max()
        # the sources present, sorted (bincount of uint8: cheaper than np.unique)
        for sa in (sas[:1] if one_source else np.flatnonzero(np.bincount(sas, minlength=256))):
            sel = slice(None) if one_source else sas == sa
            h = self.health.stream(ms.layout.name, ms.pgn, int(sa))
            counter = ms.signals.get("Counter") if ms.pgn in COUNTER_PGNS else None
            checksum_ok = None
            if ms.pgn in CHECKSUM_PGNS and "Checksum" in ms.signals:
                d = data[sel]
                checksum_ok = gtrac_checksum(d) == (d[:, 7] >> 4)
            h.add(ms.time_s[sel], None if counter is None else counter[sel], checksum_ok)

    def finish(self) -> dict:
        """End of log: settle sessions and streams; return the summary parts."""
        incomplete = self.reassembler.finish()
        return {
            "counts": self.counts.to_dict(),
            "nodes": self.nodes.to_records(),
            "messages": self.health.finish(),
            "transport": self.reassembler.summary(incomplete),
            "long_messages_unknown": self.long_messages_unknown,
            "other_channel_frames": self.other_channel_frames,
            "malformed_examples": [{"at": a, "reason": r} for a, r in self.malformed_examples],
            "stopped": self.stopped,
            "time_span_s": None
            if not np.isfinite(self.first_s)
            else {"start": self.first_s, "end": self.last_s, "duration": self.last_s - self.first_s},
        }
