"""Frames: the columnar table of CAN frames that every reader yields.

A log is read as a stream of :class:`FrameChunk` objects.  Each chunk holds a few
hundred thousand frames as numpy arrays (never one Python object per frame), plus the
record accounting of the part of the file it came from, so that

    records = frames + malformed + skipped_other_channel

holds for every chunk and so for the whole log (``skipped_other_channel`` is 0
unless the reader was asked for one bus only: then it counts the valid frames of
the other buses, which are dropped).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from gtrac_id.can import DEFAULT_CHUNK_FRAMES

__all__ = [
    "FLAG_EXTENDED",
    "FLAG_REMOTE",
    "FLAG_ERROR",
    "FLAG_FD",
    "DEFAULT_CHUNK_FRAMES",
    "FrameChunk",
    "concat_chunks",
    "empty_chunk",
]

#: Bits of :attr:`FrameChunk.flags`.
FLAG_EXTENDED = 0x01  # 29-bit identifier
FLAG_REMOTE = 0x02  # remote transmission request
FLAG_ERROR = 0x04  # error frame
FLAG_FD = 0x08  # CAN FD frame (as the log format marks it)



@dataclass
class FrameChunk:
    """A chunk of CAN frames in columns.

    Attributes
    ----------
    timestamp_s : ndarray of float64, shape (n,)
        Timestamps in seconds, as the log writes them (epoch seconds where the log
        has them, else seconds from the log's own start).
    can_id : ndarray of uint32, shape (n,)
        Arbitration identifier, 29 or 11 bits, without flag bits.
    flags : ndarray of uint8, shape (n,)
        Bitwise OR of ``FLAG_EXTENDED``, ``FLAG_REMOTE``, ``FLAG_ERROR``, ``FLAG_FD``.
    dlc : ndarray of uint8, shape (n,)
        Number of data bytes (0..8 for classic CAN, up to 64 for CAN FD): the payload
        length, not the 4-bit DLC code.
    data : ndarray of uint8, shape (n, w), w >= 8
        Payloads, zero-padded to ``w`` bytes.  ``w`` is 8 unless the chunk holds CAN
        FD frames longer than 8 bytes (then 64).
    channel : ndarray of int16, shape (n,)
        Index into :attr:`channels`, or -1 where the log names no bus.
    channels : tuple of str
        Bus names as the log writes them (``can0``, ``1``, ...).
    records : int
        Records of the file consumed for this chunk (frames and malformed records).
    malformed : int
        Records that were not valid frames.
    malformed_examples : list of (int, str)
        A few (record number or byte offset, reason) pairs, for messages to users.
    stopped : str or None
        Set on the last chunk of a damaged binary log: where reading stopped and why.
    skipped_other_channel : int
        Valid frames of this part of the file that were dropped because they belong
        to another bus than the one asked for (``read_log(..., channel=...)``).
    """

    timestamp_s: np.ndarray
    can_id: np.ndarray
    flags: np.ndarray
    dlc: np.ndarray
    data: np.ndarray
    channel: np.ndarray
    channels: tuple[str, ...] = ()
    records: int = 0
    malformed: int = 0
    malformed_examples: list[tuple[int, str]] = field(default_factory=list)
    stopped: str | None = None
    skipped_other_channel: int = 0

    def __len__(self) -> int:
        return int(self.timestamp_s.shape[0])

    @property
    def is_extended(self) -> np.ndarray:
        """Boolean mask of 29-bit frames, shape (n,)."""
        return (self.flags & FLAG_EXTENDED) != 0

    def select(self, mask: np.ndarray) -> "FrameChunk":
        """Return the frames where ``mask`` is true, or at the indices ``mask`` lists, in
        that order (accounting counts are zeroed)."""
        return FrameChunk(
            timestamp_s=self.timestamp_s[mask],
            can_id=self.can_id[mask],
            flags=self.flags[mask],
            dlc=self.dlc[mask],
            data=self.data[mask],
            channel=self.channel[mask],
            channels=self.channels,
        )

    def channel_names(self) -> np.ndarray:
        """Bus name of every frame as an object array, '' where unknown, shape (n,)."""
        names = np.array(list(self.channels) + [""], dtype=object)
        return names[self.channel]


def empty_chunk(width: int = 8) -> FrameChunk:
    """Return a chunk with no frames."""
    return FrameChunk(
        timestamp_s=np.empty(0, np.float64),
        can_id=np.empty(0, np.uint32),
        flags=np.empty(0, np.uint8),
        dlc=np.empty(0, np.uint8),
        data=np.empty((0, width), np.uint8),
        channel=np.empty(0, np.int16),
    )


def _remap_channels(chunks: Sequence[FrameChunk]) -> tuple[tuple[str, ...], list[np.ndarray]]:
    names: list[str] = []
    index: dict[str, int] = {}
    remapped = []
    for c in chunks:
        lut = np.empty(len(c.channels) + 1, np.int16)
        lut[-1] = -1
        for i, name in enumerate(c.channels):
            if name not in index:
                index[name] = len(names)
                names.append(name)
            lut[i] = index[name]
        remapped.append(lut[c.channel])
    return tuple(names), remapped


def concat_chunks(chunks: Iterable[FrameChunk]) -> FrameChunk:
    """Concatenate chunks into one, summing their accounting.

    Only for small logs and tests: the decode path streams chunk by chunk.
    """
    chunks = list(chunks)
    if not chunks:
        return empty_chunk()
    width = max(c.data.shape[1] for c in chunks)
    datas = []
    for c in chunks:
        d = c.data
        if d.shape[1] < width:
            d = np.pad(d, ((0, 0), (0, width - d.shape[1])))
        datas.append(d)
    names, channels = _remap_channels(chunks)
    out = FrameChunk(
        timestamp_s=np.concatenate([c.timestamp_s for c in chunks]),
        can_id=np.concatenate([c.can_id for c in chunks]),
        flags=np.concatenate([c.flags for c in chunks]),
        dlc=np.concatenate([c.dlc for c in chunks]),
        data=np.concatenate(datas),
        channel=np.concatenate(channels) if channels else np.empty(0, np.int16),
        channels=names,
        records=sum(c.records for c in chunks),
        malformed=sum(c.malformed for c in chunks),
        stopped=next((c.stopped for c in chunks if c.stopped), None),
        skipped_other_channel=sum(c.skipped_other_channel for c in chunks),
    )
    for c in chunks:
        out.malformed_examples.extend(c.malformed_examples)
    del out.malformed_examples[20:]
    return out
