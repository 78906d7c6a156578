"""Encode message samples into CAN frames: the exact inverse of the decoder.

The encoder knows the bus of ../shared/can-interface.md (:data:`BUS_SCHEDULE`: every
message's sender, priority, period and transport) and turns per-message signal arrays
into a :class:`~gtrac_id.can.frames.FrameChunk` in time order: single frames, TP BAM
sessions for EC1 (40 bytes), NMEA 2000 fast packets for 129029, address claims, and the
counters and checksums of the proprietary messages.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from gtrac_id.can import j1939
from gtrac_id.can.dbc import Database
from gtrac_id.can.decode import encode_message
from gtrac_id.can.frames import FLAG_EXTENDED, FrameChunk, concat_chunks
from gtrac_id.can.health import CHECKSUM_PGNS, COUNTER_PGNS, gtrac_checksum
from gtrac_id.can.transport.encode import bam_frames, fast_packet_frames

__all__ = ["MessageSchedule", "BUS_SCHEDULE", "NODE_ADDRESSES", "encode_samples", "encode_address_claims", "merge_frames"]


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


#: The G-trac bus (can-interface.md): sender, priority, period and transport of each message.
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
