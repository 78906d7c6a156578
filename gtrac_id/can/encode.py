"""Encode message samples into CAN frames: the exact inverse of the decoder.

:func:`encode_message` turns physical values into payload bytes (the inverse of
:func:`gtrac_id.can.decode.decode_message`): NaN (or a signal not given) to the 'not
available' raw value, unused bits set to 1; :func:`encode_message_row` gives the same
bytes for one row, in Python integers (a real-time sender's fast path: no array set-up
per message).

The encoder knows the G-trac bus (:data:`BUS_SCHEDULE`: every
message's sender, priority, period and transport) and turns per-message signal arrays
into a :class:`~gtrac_id.can.frames.FrameChunk` in time order: single frames, TP BAM
sessions for EC1 (40 bytes), NMEA 2000 fast packets for 129029, address claims, and the
counters and checksums of the proprietary messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from gtrac_id.can import bits, j1939
from gtrac_id.can.dbc import Database, MessageLayout, SignalLayout
from gtrac_id.can.frames import FLAG_EXTENDED, FrameChunk, concat_chunks
from gtrac_id.can.health import CHECKSUM_PGNS, COUNTER_PGNS, gtrac_checksum
from gtrac_id.can.transport.encode import bam_frames, fast_packet_frames

__all__ = [
    "encode_message", "encode_message_row", "MessageSchedule", "BUS_SCHEDULE", "NODE_ADDRESSES", "encode_samples", "encode_address_claims",
    "merge_frames",
]


# --------------------------------------------------------------------------- messages

_U64 = np.uint64


def _valid_raw_bounds(sig: SignalLayout) -> tuple[int, int]:
    """Smallest and largest raw integers (signed where the field is) that are numbers."""
    L = sig.length
    if sig.is_signed:
        lo, hi = -(1 << (L - 1)), (1 << (L - 1)) - 1
    else:
        lo, hi = 0, bits.mask(L)
    rng = sig.missing_range()
    if rng is not None:
        mlo, _ = rng
        hi = min(hi, mlo - 1)  # the missing range is at the top of the positive values
    return lo, hi


def _to_raw(sig: SignalLayout, v: np.ndarray) -> np.ndarray:
    """Physical float64 -> raw bit pattern uint64 (NaN -> 'not available')."""
    L = sig.length
    nan = np.isnan(v)
    na = _U64(sig.not_available_raw())
    if sig.is_float:
        phys = np.where(nan, 0.0, v)
        if not (sig.scale == 1 and sig.offset == 0):
            phys = (phys - float(sig.offset)) / float(sig.scale)
        if L == 32:
            raw = phys.astype(np.float32).view(np.uint32).astype(_U64)
        else:
            raw = phys.astype(np.float64).view(_U64).copy()
        return raw
    with np.errstate(invalid="ignore", over="ignore"):
        r = np.round((v - float(sig.offset)) / float(sig.scale))
    lo, hi = _valid_raw_bounds(sig)
    if max(abs(lo), abs(hi)) < bits.TWO53:
        # bounds exact in float64: clip there, convert once
        with np.errstate(invalid="ignore"):
            np.clip(r, float(lo), float(hi), out=r)
            ints = r.astype(np.int64)
        raw = ints.view(_U64) & _U64(bits.mask(L)) if sig.is_signed else ints.view(_U64)
        if nan.any():
            raw = raw.copy() if raw.base is not None else raw
            np.copyto(raw, na, where=nan)
        return raw
    r = np.where(nan, 0.0, r)
    too_low = r <= float(lo)
    too_high = r >= float(hi)
    mid = ~(too_low | too_high)
    if sig.is_signed:
        ints = np.zeros(r.shape, np.int64)
        ints[mid] = r[mid].astype(np.int64)
        ints[too_low] = lo
        ints[too_high] = hi
        raw = ints.view(_U64)
        if L < 64:
            raw = raw & _U64(bits.mask(L))
    else:
        raw = np.zeros(r.shape, _U64)
        raw[mid] = r[mid].astype(_U64)
        raw[too_low] = _U64(lo)
        raw[too_high] = _U64(hi)
    raw[nan] = na
    return raw


def encode_message(layout: MessageLayout, values: Mapping[str, object], n: int | None = None) -> np.ndarray:
    """Encode physical values into payloads, the inverse of
    :func:`gtrac_id.can.decode.decode_message`.

    Parameters
    ----------
    layout : MessageLayout
    values : mapping of signal name to scalar or array of shape (n,)
        Physical values.  NaN, and every signal not given, encodes as the signal's
        'not available' raw value (all ones; 0x7F..FF for signed NMEA 2000 fields).
        Values are rounded to the nearest raw step and clipped to the field's
        valid (non-missing) range.
    n : int, optional
        Number of rows; default from the arrays in ``values`` (1 for scalars only).

    Returns
    -------
    uint8 array of shape (n, layout.length_bytes)
        Unused and reserved bits are 1, as J1939 requires.
    """
    unknown = set(values) - {s.name for s in layout.signals}
    if unknown:
        raise KeyError(f"{layout.name} has no signal(s) {sorted(unknown)}")
    if n is None:
        n = 1
        for v in values.values():
            a = np.asarray(v)
            if a.ndim:
                n = a.shape[0]
                break
    Lb = layout.length_bytes
    raws: list[tuple[SignalLayout, np.ndarray | int]] = []
    for sig in layout.signals:
        if sig.name in values:
            v = np.broadcast_to(np.asarray(values[sig.name], dtype=np.float64), (n,))
            raws.append((sig, _to_raw(sig, v)))
        else:
            raws.append((sig, sig.not_available_raw()))

    le_fast = Lb <= 8 and all(s.byte_order == "little_endian" for s in layout.signals)
    if le_fast:
        word = np.full(n, _U64(0xFFFFFFFFFFFFFFFF), _U64)
        for sig, raw in raws:
            m = bits.mask(sig.length) << sig.start_bit
            word &= _U64(~m & 0xFFFFFFFFFFFFFFFF)
            if isinstance(raw, int):
                word |= _U64((raw << sig.start_bit) & m)
            else:
                word |= np.left_shift(raw, _U64(sig.start_bit)) & _U64(m)
        out = word.astype("<u8").view(np.uint8).reshape(n, 8)
        return np.ascontiguousarray(out[:, :Lb])

    out = np.full((n, Lb), 0xFF, np.uint8)
    for sig, raw in raws:
        L = sig.length
        m = bits.mask(L)
        first, last = sig.bit_span()
        if last >= Lb:
            raise ValueError(f"{layout.name}.{sig.name} extends beyond {Lb} bytes")
        for j in range(first, last + 1):
            if sig.byte_order == "little_endian":
                k = 8 * j - sig.start_bit  # raw bit k lands on bit 0 of byte j
            else:
                k = bits.be_stream_pos(sig) + L - 8 - 8 * j
            bm = ((m >> k) if k >= 0 else (m << -k)) & 0xFF
            if isinstance(raw, int):
                part = ((raw >> k) if k >= 0 else (raw << -k)) & 0xFF
                out[:, j] = (out[:, j] & np.uint8(~bm & 0xFF)) | np.uint8(part & bm)
            else:
                part = bits.shift(raw, -k) & _U64(bm)
                out[:, j] = (out[:, j] & np.uint8(~bm & 0xFF)) | part.astype(np.uint8)
    return out


def _raw_scalar(sig: SignalLayout, v: float, bounds: tuple[int, int]) -> int:
    """:func:`_to_raw` of one value, in Python integers (the same bits)."""
    if sig.is_float:
        phys = 0.0 if v != v else v
        if not (sig.scale == 1 and sig.offset == 0):
            phys = (phys - float(sig.offset)) / float(sig.scale)
        if sig.length == 32:
            return int(np.float32(phys).view(np.uint32))
        return int(np.float64(phys).view(_U64))
    if v != v:
        return sig.not_available_raw()
    lo, hi = bounds
    x = (v - float(sig.offset)) / float(sig.scale)
    if x == math.inf:
        r = hi
    elif x == -math.inf:
        r = lo
    elif max(abs(lo), abs(hi)) < bits.TWO53:
        r = min(max(round(x), lo), hi)  # round(): half to even, as np.round
    else:
        # as the array path: compared in float64 at the bounds, converted between them
        rf = float(round(x))
        r = lo if rf <= float(lo) else hi if rf >= float(hi) else int(rf)
    return r & bits.mask(sig.length) if sig.is_signed else r


_ROW_PLANS: dict[int, tuple] = {}


def _row_plan(layout: MessageLayout):
    """Per layout: (layout, names, [(sig, bounds, mask << start)] or None when the
    layout needs the array path (a big-endian signal, or one beyond the payload))."""
    plan = _ROW_PLANS.get(id(layout))
    if plan is None or plan[0] is not layout:
        Lb = layout.length_bytes
        simple = all(s.byte_order == "little_endian" and s.bit_span()[1] < Lb for s in layout.signals)
        sigs = [(s, _valid_raw_bounds(s), bits.mask(s.length) << s.start_bit) for s in layout.signals] if simple else None
        plan = (layout, frozenset(s.name for s in layout.signals), sigs)
        _ROW_PLANS[id(layout)] = plan  # keyed by id, checked by identity: layouts are immutable
    return plan


def encode_message_row(layout: MessageLayout, values: Mapping[str, object]) -> bytes:
    """One payload: the bytes of ``encode_message(layout, values, 1)[0]``, faster.

    Parameters
    ----------
    layout : MessageLayout
    values : mapping of signal name to float (or an array of one element)
        Physical values; NaN and signals not given are sent as 'not available'.

    Returns
    -------
    bytes, of length ``layout.length_bytes``
    """
    _, names, sigs = _row_plan(layout)
    unknown = set(values) - names
    if unknown:
        raise KeyError(f"{layout.name} has no signal(s) {sorted(unknown)}")
    if sigs is None:
        return encode_message(layout, values, 1)[0].tobytes()
    Lb = layout.length_bytes
    word = (1 << (8 * Lb)) - 1
    for sig, bounds, m in sigs:
        x = values.get(sig.name)
        if x is None:
            raw = sig.not_available_raw()
        else:
            raw = _raw_scalar(sig, x.item() if isinstance(x, np.ndarray) else float(x), bounds)
        word = (word & ~m) | ((raw << sig.start_bit) & m)
    return word.to_bytes(Lb, "little")


# --------------------------------------------------------------------------- the bus


@dataclass(frozen=True)
class MessageSchedule:
    """How one message goes on the bus.

    Attributes
    ----------
    pgn : int
    source_address : int
    priority : int
    period_s : float
    transport : str
        'single', 'bam' (ISO 11783-3 / J1939-21 broadcast) or 'fast_packet' (NMEA 2000).
    """

    pgn: int
    source_address: int
    priority: int
    period_s: float
    transport: str = "single"


#: The G-trac bus (the project DBC, dbc/gtrac_isobus.dbc): sender, priority, period and transport of each message.
BUS_SCHEDULE: dict[int, MessageSchedule] = {
    s.pgn: s
    for s in (
        MessageSchedule(61444, 0x00, 3, 0.020),  # EEC1
        MessageSchedule(65251, 0x00, 6, 5.0, "bam"),  # EC1, 40 bytes
        MessageSchedule(65096, 0xF0, 3, 0.100),  # wheel-based speed and distance
        MessageSchedule(65097, 0xF0, 3, 0.100),  # ground-based speed and distance
        MessageSchedule(61449, 0xF0, 6, 0.020),  # VDC2
        MessageSchedule(44032, 0xF0, 3, 0.100),  # Guidance Machine Status
        MessageSchedule(44288, 0x80, 3, 0.100),  # Guidance System Command
        MessageSchedule(129025, 0x1C, 2, 0.100),  # Position, Rapid Update
        MessageSchedule(129026, 0x1C, 2, 0.100),  # COG & SOG, Rapid Update
        MessageSchedule(127250, 0x1C, 2, 0.100),  # Vessel Heading
        MessageSchedule(129029, 0x1C, 3, 1.0, "fast_packet"),  # GNSS Position Data
        MessageSchedule(65267, 0x1C, 6, 1.0),  # Vehicle Position
        MessageSchedule(65296, 0x13, 3, 0.020),  # GTRAC_AxleSteerStatus
        MessageSchedule(65297, 0x80, 3, 0.020),  # GTRAC_SteerCommand
        MessageSchedule(65298, 0x80, 3, 0.020),  # GTRAC_SpeedCommand
        MessageSchedule(65299, 0x03, 6, 0.020),  # GTRAC_DriveStatus
    )
}

#: Node addresses of the bus and their J1939 function codes (industry group 2).
NODE_ADDRESSES: dict[int, int] = {0x00: 0, 0x03: 3, 0x13: 19, 0x1C: 28, 0xF0: 58, 0x80: 130}



def _chunk(t: np.ndarray, ids: np.ndarray, data: np.ndarray, dlc: np.ndarray) -> FrameChunk:
    n = t.shape[0]
    width = max(8, data.shape[1])
    if data.shape[1] < width:
        data = np.pad(data, ((0, 0), (0, width - data.shape[1])), constant_values=0)
    return FrameChunk(
        timestamp_s=np.asarray(t, np.float64),
        can_id=np.asarray(ids, np.uint32),
        flags=np.full(n, FLAG_EXTENDED, np.uint8),
        dlc=np.asarray(dlc, np.uint8),
        data=data.astype(np.uint8, copy=False),
        channel=np.full(n, -1, np.int16),
        records=n,
    )


def encode_samples(
    database: Database,
    pgn: int,
    time_s: np.ndarray,
    signals: Mapping[str, np.ndarray],
    *,
    schedule: MessageSchedule | None = None,
    counter_start: int = 0,
) -> FrameChunk:
    """Encode the samples of one message into frames.

    Parameters
    ----------
    database : Database
    pgn : int
    time_s : ndarray of float64, shape (n,)
        Time of each sample, s; a multi-frame message's frames start there.
    signals : mapping of str to ndarray, each shape (n,)
        Physical values; signals not given are sent as 'not available'.  For the
        proprietary messages, ``Counter`` defaults to a running count from
        ``counter_start`` and ``Checksum`` is always computed from the bytes.
    schedule : MessageSchedule, optional
        Default: the message's entry in :data:`BUS_SCHEDULE`.

    Returns
    -------
    FrameChunk
        The frames, in time order.
    """
    layout = database.messages_by_pgn[pgn]
    sched = schedule or BUS_SCHEDULE[pgn]
    t = np.asarray(time_s, np.float64)
    n = t.shape[0]
    values = dict(signals)
    if pgn in COUNTER_PGNS and "Counter" not in values:
        values["Counter"] = (counter_start + np.arange(n)) % 16
    payload = encode_message(layout, values, n)
    if pgn in CHECKSUM_PGNS:
        payload[:, 7] = (payload[:, 7] & 0x0F) | (gtrac_checksum(payload) << 4).astype(np.uint8)
    if sched.transport == "single":
        can_id = j1939.make_id(pgn, sched.source_address, sched.priority)
        return _chunk(t, np.full(n, can_id, np.uint32), payload, np.full(n, payload.shape[1]))
    parts = []
    for i in range(n):
        if sched.transport == "bam":
            ids, data, ts = bam_frames(pgn, payload[i].tobytes(), sched.source_address, sched.priority, t[i])
        else:
            ids, data, ts = fast_packet_frames(
                pgn, payload[i].tobytes(), sched.source_address, sched.priority, i % 8, t[i]
            )
        parts.append(_chunk(ts, ids, data, np.full(ids.shape[0], 8)))
    return merge_frames(parts)


def encode_address_claims(database: Database, time_s: float, names: Mapping[int, int]) -> FrameChunk:
    """Address Claimed frames (PGN 60928, to global) for ``{address: 64-bit NAME}``."""
    addresses = sorted(names)
    ids = np.array([j1939.make_id(j1939.PGN_ADDRESS_CLAIMED, sa, 6, 0xFF) for sa in addresses], np.uint32)
    data = np.array([np.frombuffer(int(names[sa]).to_bytes(8, "little"), np.uint8) for sa in addresses])
    t = time_s + 0.001 * np.arange(len(addresses))
    return _chunk(t, ids, data.reshape(-1, 8), np.full(len(addresses), 8))


def merge_frames(chunks: list[FrameChunk]) -> FrameChunk:
    """Concatenate frame chunks and sort them by time (stable)."""
    out = concat_chunks(chunks)
    merged = out.select(np.argsort(out.timestamp_s, kind="stable"))
    merged.records = out.records
    return merged
