"""Vectorised signal decoding over many payloads at once.

Pure numpy on the format-free layouts of :mod:`gtrac_id.can.dbc`; no Python loop
runs per frame.

- :func:`decode_message` turns an (n, w) uint8 payload array into one float64 array
  per signal, with NaN where the raw value is in the signal's missing range (its
  ``missing_rule``) or where the signal's bits lie beyond the row's payload length.
  The numbers equal cantools' ``decode_message(..., decode_choices=False,
  scaling=True)`` bit for bit wherever cantools can decode the frame.
- :func:`gtrac_id.can.decode_rows.decode_message_at` gives the same numbers for chosen
  rows of a chunk's payloads, through the compiled kernels when they are built.
- The inverse, physical values to payload bytes, is
  :func:`gtrac_id.can.encode.encode_message`.
- :func:`decode_reference_stations` parses the repeated part of NMEA 2000 PGN 129029
  (GNSS Position Data), which a DBC cannot express.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from gtrac_id.can import bits
from gtrac_id.can.dbc import MessageLayout, SignalLayout

__all__ = [
    "decode_message",
    "decode_signals",
    "decode_reference_stations",
    "raw_values",
]

_U64 = np.uint64


# --------------------------------------------------------------------------- helpers

def _prepare(data, length):
    data = np.asarray(data)
    if data.dtype != np.uint8:
        data = data.astype(np.uint8)
    if data.ndim == 1:
        data = data.reshape(1, -1)
    if data.ndim != 2:
        raise ValueError("data must be a 2-D (n, w) uint8 array")
    n, w = data.shape
    if length is None:
        length = np.full(n, w, np.int64)
    else:
        length = np.asarray(length)
        if length.ndim == 0:
            length = np.full(n, int(length), np.int64)
        if length.shape != (n,):
            raise ValueError(f"length must have shape ({n},), not {length.shape}")
    return data, length, n, w


_WIN_DTYPES = {1: "u1", 2: "u2", 4: "u4", 8: "u8"}
_INT_DTYPES = {1: np.int8, 2: np.int16, 4: np.int32, 8: np.int64}


class _Words:
    """The payloads, padded once so that every signal's window can be viewed in place."""

    def __init__(self, data: np.ndarray, layout_signals):
        n, w = data.shape
        need = w
        for sig in layout_signals:
            win = bits.window(sig, w)
            if win is not None:
                need = max(need, win[0] + win[1])
            else:
                need = max(need, sig.bit_span()[1] + 1)
        if need > w or not data.flags.c_contiguous:
            padded = np.zeros((n, need), np.uint8)
            padded[:, :w] = data
            data = padded
        self.data = data
        self.n, self.w = data.shape

    def view(self, b0: int, W: int, big: bool) -> np.ndarray:
        """Bytes b0..b0+W-1 of every row as one unsigned integer (a strided view)."""
        if W == 1:
            return self.data[:, b0]
        dt = np.dtype((">" if big else "<") + _WIN_DTYPES[W])
        if self.n == 0:
            return np.empty(0, dt)
        return np.ndarray(shape=(self.n,), dtype=dt, buffer=self.data, offset=b0, strides=(self.w,))

    def byte(self, j: int) -> np.ndarray:
        """Byte j of every row as uint64 (zeros beyond the array's width)."""
        if j >= self.w:
            return np.zeros(self.n, _U64)
        return self.data[:, j].astype(_U64)


def _extract(sig: SignalLayout, words: _Words) -> np.ndarray:
    """The raw (unsigned) bit pattern of a signal in every row.

    The dtype is the smallest native unsigned type of the signal's window (uint8 ..
    uint64); signals that no 8-byte window holds (a 64-bit field off a byte boundary)
    come back as uint64.
    """
    L = sig.length
    win = bits.window(sig, words.w)
    if win is not None:
        b0, W, sh = win
        v = words.view(b0, W, sig.byte_order != "little_endian")
        if W > 1 and not v.dtype.isnative:
            v = v.astype(v.dtype.newbyteorder("="))
        if sh:
            v = np.right_shift(v, v.dtype.type(sh))
        if L < 8 * W:
            v = np.bitwise_and(v, v.dtype.type(bits.mask(L)))
        return v  # may be a read-only-use view into the payloads
    mask = _U64(bits.mask(L))
    first, last = sig.bit_span()
    raw = None
    for j in range(first, last + 1):
        if sig.byte_order == "little_endian":
            k = 8 * j - sig.start_bit
        else:
            k = bits.be_stream_pos(sig) + L - 8 - 8 * j
        part = bits.shift(words.byte(j), k)
        raw = part if raw is None else np.bitwise_or(raw, part, out=raw)
    if L < 64:
        np.bitwise_and(raw, mask, out=raw)
    return raw


def _signed(raw: np.ndarray, L: int) -> np.ndarray:
    """Two's complement reading of an L-bit pattern, in the signed type of raw's size."""
    it = _INT_DTYPES[raw.dtype.itemsize]
    if L == 8 * raw.dtype.itemsize:
        return raw.view(it)
    half = 1 << (L - 1)
    return np.bitwise_xor(raw, raw.dtype.type(half)).view(it) - it(half)


def _physical(sig: SignalLayout, raw: np.ndarray) -> np.ndarray:
    """raw * scale + offset as float64, equal to what cantools computes."""
    L = sig.length
    scale, offset = sig.scale, sig.offset
    if sig.is_float:
        if L == 32:
            val = raw.astype(np.uint32).view(np.float32).astype(np.float64)
        elif L == 64:
            val = raw.view(np.float64).copy()
        else:
            raise ValueError(f"{sig.name}: a float signal must be 32 or 64 bits")
        if scale == 1 and offset == 0:
            return val
        val *= float(scale)
        val += float(offset)
        return val

    ints = _signed(raw, L) if sig.is_signed else raw
    max_abs = (1 << (L - 1)) if sig.is_signed else bits.mask(L)
    identity = scale == 1 and offset == 0
    integer_conv = bits.is_integral(scale) and bits.is_integral(offset)

    if identity:
        return ints.astype(np.float64)
    val = np.empty(ints.shape, np.float64)
    if integer_conv:
        # cantools: exact Python int raw*scale + offset, then (for us) float()
        s_i, o_i = int(scale), int(offset)
        bound = max_abs * abs(s_i) + abs(o_i)
        if bound < bits.TWO53:
            if s_i != 1:
                np.multiply(ints, float(s_i), out=val)
            else:
                val[...] = ints
            if o_i:
                val += float(o_i)
            return val
        if bound < 2**63 and (sig.is_signed or L < 64):
            exact = ints.astype(np.int64) * np.int64(s_i) + np.int64(o_i)
            return exact.astype(np.float64)
        return _physical_exact(sig, ints)
    # cantools LinearConversion: raw * scale + offset in Python arithmetic
    if isinstance(scale, int) and max_abs * abs(scale) >= bits.TWO53:
        return _physical_exact(sig, ints)
    if scale != 1:
        np.multiply(ints, float(scale), out=val)
    else:
        val[...] = ints
    if offset != 0:
        val += float(offset)
    return val


def _physical_exact(sig: SignalLayout, ints: np.ndarray) -> np.ndarray:
    """Python-int arithmetic for the rare >53-bit integer-scaled fields."""
    scale, offset = sig.scale, sig.offset
    if bits.is_integral(scale) and bits.is_integral(offset):
        scale, offset = int(scale), int(offset)
    return np.array([float(r * scale + offset) for r in ints.tolist()], dtype=np.float64)


def raw_values(layout: MessageLayout, data, length=None) -> dict[str, np.ndarray]:
    """The raw unsigned bit pattern of every signal, uint64, no scaling, no NaN."""
    data, length, n, w = _prepare(data, length)
    words = _Words(data, layout.signals)
    return {s.name: _extract(s, words).astype(_U64) for s in layout.signals}


# --------------------------------------------------------------------------- decode

def decode_message(layout: MessageLayout, data, length=None) -> dict[str, np.ndarray]:
    """Decode every signal of a message in every row.

    Parameters
    ----------
    layout : MessageLayout
    data : uint8 array, shape (n, w)
        Zero-padded payloads; ``w`` may be smaller or larger than
        ``layout.length_bytes``.
    length : int array, shape (n,), optional
        Payload length of each row (the DLC, or the reassembled length).  Default:
        every row is ``w`` bytes long.

    Returns
    -------
    dict of str to float64 arrays of shape (n,)
        Physical values; NaN where the raw value is in the signal's missing range
        or where the signal extends beyond the row's payload.
    """
    data, length, n, w = _prepare(data, length)
    return decode_signals(layout.signals, data, length)


def decode_signals(signals, data: np.ndarray, length: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`decode_message` of some signals (SignalLayouts of one message), on
    prepared payloads (uint8, (n, w)) and lengths (int, (n,)): what
    :func:`gtrac_id.can.decode_rows.decode_message_at` runs for the signals the
    compiled kernel does not take."""
    n = data.shape[0]
    words = _Words(data, signals)
    min_len = int(length.min()) if n else 0
    out: dict[str, np.ndarray] = {}
    for sig in signals:
        last = sig.bit_span()[1]
        win = bits.window(sig, words.w)
        if win is not None and win[1] == 1 and not sig.is_float:
            # a field inside one byte: one gather through a 256-entry table that holds
            # the physical value (or NaN) of every byte value
            val = _byte_table(sig, win[2])[words.data[:, win[0]]]
            if last >= min_len:
                np.copyto(val, np.nan, where=length <= last)
            out[sig.name] = val
            continue
        raw = _extract(sig, words)
        val = _physical(sig, raw)
        rng = sig.missing_range()
        if rng is not None:
            lo, hi = rng
            t = raw.dtype.type
            if hi == bits.mask(sig.length):
                bad = raw >= t(lo)
            else:
                bad = (raw >= t(lo)) & (raw <= t(hi))
            if bad.any():
                np.copyto(val, np.nan, where=bad)
        if last >= min_len:
            np.copyto(val, np.nan, where=length <= last)
        out[sig.name] = val
    return out


def _byte_table(sig: SignalLayout, shift: int) -> np.ndarray:
    """Physical value (NaN where missing) of a one-byte-window signal for each byte value."""
    byte = np.arange(256, dtype=np.uint8)
    raw = np.right_shift(byte, np.uint8(shift)) & np.uint8(bits.mask(sig.length))
    table = _physical(sig, raw)
    rng = sig.missing_range()
    if rng is not None:
        table[(raw >= rng[0]) & (raw <= rng[1])] = np.nan
    return table


# --------------------------------------------------------------------------- 129029

#: Fixed part of PGN 129029 (GNSS Position Data) before the reference stations.
GNSS_FIXED_BYTES = 43


def decode_reference_stations(payloads: Sequence[bytes | bytearray | memoryview | np.ndarray]) -> dict[str, np.ndarray]:
    """Parse the repeated reference-station part of reassembled PGN 129029 payloads.

    After the 43 fixed bytes (whose last byte, 42, is the number of reference
    stations) each station takes 4 bytes: type (4 bits), station ID (12 bits),
    age of DGNSS corrections (uint16, 0.01 s).  The count is taken from byte 42 but
    never beyond the payload's length; a count of 0xFF ('not available') means none.

    Returns
    -------
    dict with one row per station over all payloads:
        ``message`` (int64, index into ``payloads``), ``station`` (int64, 0-based),
        ``type`` (float64, the raw 4-bit value: canboat prints 15 as a number, and a
        real receiver sends it, see pysobus case.txt), ``station_id`` (float64; NaN
        for the NMEA 2000 sentinels 4094/4095), ``age_s`` (float64, 0.01 s/bit;
        NaN for 0xFFFE/0xFFFF).
    """
    bufs = [bytes(np.asarray(p, dtype=np.uint8).tobytes()) if isinstance(p, np.ndarray) else bytes(p) for p in payloads]
    lengths = np.fromiter((len(b) for b in bufs), dtype=np.int64, count=len(bufs))
    empty = {
        "message": np.empty(0, np.int64),
        "station": np.empty(0, np.int64),
        "type": np.empty(0, np.float64),
        "station_id": np.empty(0, np.float64),
        "age_s": np.empty(0, np.float64),
    }
    if not bufs:
        return empty
    flat = np.frombuffer(b"".join(bufs), dtype=np.uint8)
    starts = np.concatenate(([0], np.cumsum(lengths)[:-1]))
    has_count = lengths > 42
    count = np.zeros(len(bufs), np.int64)
    count[has_count] = flat[starts[has_count] + 42]
    count[count == 0xFF] = 0
    room = np.maximum(lengths - GNSS_FIXED_BYTES, 0) // 4
    count = np.minimum(count, room)
    total = int(count.sum())
    if total == 0:
        return empty
    message = np.repeat(np.arange(len(bufs), dtype=np.int64), count)
    first_of = np.repeat(np.cumsum(count) - count, count)
    station = np.arange(total, dtype=np.int64) - first_of
    base = starts[message] + GNSS_FIXED_BYTES + 4 * station
    b0 = flat[base].astype(np.int64)
    b1 = flat[base + 1].astype(np.int64)
    word = b0 | (b1 << 8)
    stype = (word & 0x0F).astype(np.float64)
    sid = (word >> 4).astype(np.float64)
    age_raw = flat[base + 2].astype(np.int64) | (flat[base + 3].astype(np.int64) << 8)
    age = age_raw.astype(np.float64) * 0.01
    sid[(word >> 4) >= 4094] = np.nan
    age[age_raw >= 0xFFFE] = np.nan
    return {"message": message, "station": station, "type": stype, "station_id": sid, "age_s": age}
