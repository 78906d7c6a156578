"""The frames of one long message, for the encoder and the twin: NMEA 2000 fast
packets (:func:`fast_packet_frames`) and TP.CM BAM broadcasts (:func:`bam_frames`)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gtrac_id.can import j1939
from gtrac_id.can.frames import FLAG_EXTENDED, FrameChunk
from gtrac_id.can.transport.state import CM_BAM, FAST_PACKET_MAX_SIZE, TP_MAX_SIZE

__all__ = ["FrameArrays", "payload_array", "fast_packet_frames", "bam_frames"]


class FrameArrays(NamedTuple):
    """Frames of one long message, ready to go into a FrameChunk.

    Unpacks as ``ids, data, timestamps = bam_frames(...)``.
    """

    can_id: np.ndarray  # uint32 (n,)
    data: np.ndarray  # uint8 (n, 8)
    timestamp_s: np.ndarray  # float64 (n,)

    @property
    def dlc(self) -> np.ndarray:
        """uint8 (n,): every frame carries 8 bytes."""
        return np.full(self.can_id.shape[0], 8, np.uint8)

    def to_chunk(self, channel: int = -1, channels: tuple[str, ...] = ()) -> FrameChunk:
        n = self.timestamp_s.shape[0]
        return FrameChunk(
            timestamp_s=self.timestamp_s,
            can_id=self.can_id,
            flags=np.full(n, FLAG_EXTENDED, np.uint8),
            dlc=self.dlc,
            data=self.data,
            channel=np.full(n, channel, np.int16),
            channels=channels,
            records=n,
        )


def payload_array(payload) -> np.ndarray:
    """``payload`` (bytes-like or array) as a flat uint8 array."""
    if isinstance(payload, np.ndarray):
        return payload.astype(np.uint8, copy=False).ravel()
    return np.frombuffer(bytes(payload), dtype=np.uint8)


def fast_packet_frames(
    pgn: int,
    payload,
    source: int,
    priority: int = 3,
    sequence: int = 0,
    start_time_s: float = 0.0,
    dt_s: float = 0.001,
    destination: int = j1939.ADDRESS_GLOBAL,
) -> FrameArrays:
    """The NMEA 2000 fast-packet frames of ``payload`` (0..223 bytes).

    Frame 0: ``sequence << 5 | 0``, the length, 6 bytes; frame k: ``sequence << 5 | k``,
    7 bytes; the last frame is padded with 0xFF.  Frame k goes at ``start_time_s + k * dt_s``.
    Returns n = 1 + len(payload) // 7 frames: can_id (n,), data (n, 8), timestamp_s (n,).
    """
    b = payload_array(payload)
    size = int(b.size)
    if size > FAST_PACKET_MAX_SIZE:
        raise ValueError(f"a fast packet carries at most {FAST_PACKET_MAX_SIZE} bytes, not {size}")
    if not 0 <= int(sequence) <= 7:
        raise ValueError("the fast-packet sequence counter takes 3 bits (0..7)")
    nframes = 1 + size // 7  # 6 bytes in frame 0, then 7 per frame
    body = np.full(6 + 7 * (nframes - 1), 0xFF, np.uint8)
    body[:size] = b
    data = np.full((nframes, 8), 0xFF, np.uint8)
    data[:, 0] = (int(sequence) << 5) | np.arange(nframes, dtype=np.uint8)
    data[0, 1] = size
    data[0, 2:] = body[:6]
    if nframes > 1:
        data[1:, 1:] = body[6:].reshape(nframes - 1, 7)
    ids = np.full(nframes, j1939.make_id(int(pgn), source, priority, destination), np.uint32)
    ts = float(start_time_s) + float(dt_s) * np.arange(nframes, dtype=np.float64)
    return FrameArrays(ids, data, ts)


def bam_frames(pgn: int, payload, source: int, priority: int = 7, start_time_s: float = 0.0, dt_s: float = 0.05) -> FrameArrays:
    """The TP.CM BAM and TP.DT frames that broadcast ``payload`` (9..1785 bytes).

    The CM goes at ``start_time_s`` and DT packet k (1-based) at ``start_time_s + k *
    dt_s`` (J1939-21 wants 50..200 ms between packets); the last packet is padded with 0xFF.
    """
    b = payload_array(payload)
    size = int(b.size)
    if not 9 <= size <= TP_MAX_SIZE:
        raise ValueError(f"a TP BAM carries 9..{TP_MAX_SIZE} bytes, not {size}")
    pgn = int(pgn)
    if not 0 <= pgn < (1 << 18):
        raise ValueError("a PGN is an 18-bit number")
    packets = -(-size // 7)
    data = np.full((packets + 1, 8), 0xFF, np.uint8)
    data[0, :] = [CM_BAM, size & 0xFF, size >> 8, packets, 0xFF, pgn & 0xFF, (pgn >> 8) & 0xFF, pgn >> 16]
    body = np.full(packets * 7, 0xFF, np.uint8)
    body[:size] = b
    data[1:, 0] = np.arange(1, packets + 1, dtype=np.uint8)
    data[1:, 1:] = body.reshape(packets, 7)
    ids = np.empty(packets + 1, np.uint32)
    ids[0] = j1939.make_id(j1939.PGN_TP_CM, source, priority, j1939.ADDRESS_GLOBAL)
    ids[1:] = j1939.make_id(j1939.PGN_TP_DT, source, priority, j1939.ADDRESS_GLOBAL)
    ts = float(start_time_s) + float(dt_s) * np.arange(packets + 1, dtype=np.float64)
    return FrameArrays(ids, data, ts)
