"""candump writer: FrameChunks -> ``candump -l`` lines, vectorised.

The common chunk (29-bit data frames of 0-8 bytes with a time, on one bus) is formatted
as one fixed-width byte matrix with two-digit lookup tables; any other chunk goes
through a masked concatenation of per-field columns.  Read back by
:func:`gtrac_id.can.io.candump.read_candump`, every frame is the same.  (A frame whose
time is not finite, which no reader makes, is written without its ``(timestamp)``: the
reader counts such a line as malformed.)
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from gtrac_id.can.frames import FLAG_ERROR, FLAG_EXTENDED, FLAG_FD, FLAG_REMOTE, FrameChunk
from gtrac_id.can.io._common import open_output

__all__ = ["format_chunk", "write_candump"]

_CAN_ERR_FLAG = 0x20000000
_HEXCHARS = np.frombuffer(b"0123456789ABCDEF", np.uint8)
_PAIRS = np.frombuffer("".join(f"{i:02d}" for i in range(100)).encode(), np.uint8).reshape(100, 2)
_PAIRS16 = _PAIRS.copy().view("<u2").ravel()  # 0..99 -> two ASCII digits
_HEX16 = np.frombuffer("".join(f"{i:02X}" for i in range(256)).encode(), "<u2").copy()


def _col16(out: np.ndarray, j: int) -> np.ndarray:
    """Bytes j, j+1 of every row of ``out`` as one (unaligned) uint16 column."""
    return np.ndarray((out.shape[0],), np.dtype("<u2"), buffer=out, offset=j,
                      strides=(out.shape[1],))


def _digits2(values: np.ndarray, width: int) -> np.ndarray:
    """Decimal digits (ASCII) of ints in 0..2**32-1, ``width`` (even) wide."""
    out = np.empty((values.shape[0], width), np.uint8)
    _put_digits(out, 0, values, width)
    return out


def _put_digits(out: np.ndarray, start: int, values: np.ndarray, width: int) -> None:
    v = values.astype(np.uint32)
    for j in range(start + width - 2, start - 1, -2):
        v, r = np.divmod(v, np.uint32(100))
        _col16(out, j)[:] = _PAIRS16.take(r)


def _format_uniform(chunk: FrameChunk, iface: bytes) -> bytes:
    """The common case: 29-bit data frames (0-8 bytes) with a time, on one bus."""
    n = len(chunk)
    dl = chunk.dlc.astype(np.int64)
    d = int(dl.max())
    k = len(iface)
    width = 20 + k + 1 + 9 + 2 * d + 1
    out = np.empty((n, width), np.uint8)
    us = np.round(chunk.timestamp_s * 1e6).astype(np.int64)
    out[:, 0] = ord("(")
    _put_digits(out, 1, us // 1_000_000, 10)
    out[:, 11] = ord(".")
    _put_digits(out, 12, us % 1_000_000, 6)
    out[:, 18] = ord(")")
    out[:, 19] = ord(" ")
    out[:, 20: 20 + k] = np.frombuffer(iface, np.uint8)
    p = 20 + k
    out[:, p] = ord(" ")
    cid = chunk.can_id.astype(">u4").view(np.uint8).reshape(n, 4)
    for j in range(4):
        _col16(out, p + 1 + 2 * j)[:] = _HEX16.take(cid[:, j])
    out[:, p + 9] = ord("#")
    q = p + 10
    for j in range(d):
        _col16(out, q + 2 * j)[:] = _HEX16.take(chunk.data[:, j])
    if (dl == d).all():
        out[:, -1] = 10
        return out.tobytes()
    end = q + 2 * dl
    out[np.arange(n), end] = 10
    return out[np.arange(width) <= end[:, None]].tobytes()


# One function on purpose: the decode's per-record loop (split, it would pay a Python call per
# record or chunk, and its locals would become attribute lookups; benchmarks/decode.py times it).
def format_chunk(chunk: FrameChunk, default_iface: str = "can0") -> bytes:
    """Format a chunk as ``candump -l`` lines (bytes, LF endings), vectorised."""
    n = len(chunk)
    if n == 0:
        return b""
    step = 65536  # rows per pass, to stay in cache
    if n > step:
        return b"".join(format_chunk(_rows(chunk, a, min(n, a + step)), default_iface)
                        for a in range(0, n, step))
    ch = chunk.channel
    if (chunk.flags == FLAG_EXTENDED).all() and (chunk.dlc <= 8).all() and (ch == ch[0]).all() \
            and np.isfinite(chunk.timestamp_s).all() and (chunk.timestamp_s >= 0).all() \
            and (chunk.timestamp_s < 4e9).all():
        name = chunk.channels[ch[0]] if 0 <= ch[0] < len(chunk.channels) else default_iface
        name_b = (name or default_iface).encode("ascii", "replace")
        if name_b and not any(c <= 32 for c in name_b):
            return _format_uniform(chunk, name_b)
    pieces: list[np.ndarray] = []
    masks: list[np.ndarray] = []
    ones = lambda w: np.ones((n, w), bool)  # noqa: E731
    # timestamp
    ts = chunk.timestamp_s
    has_ts = np.isfinite(ts)
    us = np.round(np.where(has_ts, ts, 0.0) * 1e6).astype(np.int64)
    us = np.clip(us, 0, 4_294_967_295_999_999)
    tsm = np.empty((n, 20), np.uint8)
    tsm[:, 0] = ord("(")
    tsm[:, 1:11] = _digits2(us // 1_000_000, 10)
    tsm[:, 11] = ord(".")
    tsm[:, 12:18] = _digits2(us % 1_000_000, 6)
    tsm[:, 18] = ord(")")
    tsm[:, 19] = ord(" ")
    pieces.append(tsm)
    masks.append(np.repeat(has_ts[:, None], 20, axis=1))
    # interface
    names = [nm.encode("ascii", "replace") or default_iface.encode() for nm in chunk.channels]
    names.append(default_iface.encode())
    wmax = max(len(x) for x in names) + 1
    table = np.zeros((len(names), wmax), np.uint8)
    tmask = np.zeros((len(names), wmax), bool)
    for j, nm in enumerate(names):
        table[j, : len(nm)] = np.frombuffer(nm, np.uint8)
        table[j, len(nm)] = ord(" ")
        tmask[j, : len(nm) + 1] = True
    ci = chunk.channel.astype(np.int64)
    ci = np.where(ci < 0, len(names) - 1, ci)
    pieces.append(table[ci])
    masks.append(tmask[ci])
    # identifier
    flags = chunk.flags
    err = (flags & FLAG_ERROR) != 0
    ext = ((flags & FLAG_EXTENDED) != 0) | err
    cid = chunk.can_id.astype(np.uint32) | np.where(err, _CAN_ERR_FLAG, 0).astype(np.uint32)
    idm = np.empty((n, 9), np.uint8)
    for j in range(8):
        idm[:, j] = _HEXCHARS[(cid >> np.uint32(4 * (7 - j))) & np.uint32(15)]
    idm[:, 8] = ord("#")
    idmask = ones(9)
    idmask[:, :5] &= ext[:, None]
    pieces.append(idm)
    masks.append(idmask)
    # CAN FD marker
    fd = (flags & FLAG_FD) != 0
    fdm = np.empty((n, 2), np.uint8)
    fdm[:, 0] = ord("#")
    fdm[:, 1] = ord("0")
    pieces.append(fdm)
    masks.append(np.repeat(fd[:, None], 2, axis=1))
    # remote
    rtr = (flags & FLAG_REMOTE) != 0
    rm = np.empty((n, 2), np.uint8)
    rm[:, 0] = ord("R")
    rm[:, 1] = (np.minimum(chunk.dlc, 9) + 48).astype(np.uint8)
    rmask = np.zeros((n, 2), bool)
    rmask[:, 0] = rtr
    rmask[:, 1] = rtr & (chunk.dlc > 0)
    pieces.append(rm)
    masks.append(rmask)
    # data
    w = chunk.data.shape[1]
    d = chunk.data
    hx = np.empty((n, 2 * w), np.uint8)
    hx[:, 0::2] = _HEXCHARS[d >> 4]
    hx[:, 1::2] = _HEXCHARS[d & 15]
    nbytes = np.where(rtr, 0, chunk.dlc).astype(np.int64)
    pieces.append(hx)
    masks.append(np.arange(2 * w) < 2 * nbytes[:, None])
    nlm = np.full((n, 1), 10, np.uint8)
    pieces.append(nlm)
    masks.append(ones(1))
    big = np.concatenate(pieces, axis=1)
    mask = np.concatenate(masks, axis=1)
    return big[mask].tobytes()


def _rows(c: FrameChunk, a: int, e: int) -> FrameChunk:
    return FrameChunk(timestamp_s=c.timestamp_s[a:e], can_id=c.can_id[a:e], flags=c.flags[a:e],
                      dlc=c.dlc[a:e], data=c.data[a:e], channel=c.channel[a:e],
                      channels=c.channels)


def write_candump(path, chunks: Iterable[FrameChunk]) -> int:
    """Write chunks as a ``candump -l`` log; return the number of frames written."""
    total = 0
    with open_output(path) as f:
        for c in chunks:
            f.write(format_chunk(c))
            total += len(c)
    return total
