"""Vectorised signal decoding and encoding over many payloads at once.

Pure numpy on the format-free layouts of :mod:`gtrac_id.can.dbc`; no Python loop
runs per frame.

- :func:`decode_message` turns an (n, w) uint8 payload array into one float64 array
  per signal, with NaN where the raw value is in the signal's missing range (its
  ``missing_rule``) or where the signal's bits lie beyond the row's payload length.
  The numbers equal cantools' ``decode_message(..., decode_choices=False,
  scaling=True)`` bit for bit wherever cantools can decode the frame.
- :func:`gtrac_id.can.decode_rows.decode_message_at` gives the same numbers for chosen
  rows of a chunk's payloads, through the compiled kernels when they are built.
- :func:`encode_message` is the inverse: physical values to payload bytes, NaN (or a
  signal not given) to the 'not available' raw value, unused bits set to 1;
  :func:`encode_message_row` gives the same bytes for one row, in Python integers (a
  real-time sender's fast path: no array set-up per message).
- :func:`decode_reference_stations` parses the repeated part of NMEA 2000 PGN 129029
  (GNSS Position Data), which a DBC cannot express.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from gtrac_id.can.dbc import MessageLayout, SignalLayout

__all__ = [
    "decode_message",
    "encode_message",
    "encode_message_row",
    "decode_reference_stations",
    "raw_values",
]

_U64 = np.uint64
_TWO53 = 2**53


# --------------------------------------------------------------------------- helpers

def _mask(length: int) -> int:
    return (1 << length) - 1


def _be_stream_pos(sig: SignalLayout) -> int:
    """Index of a big-endian signal's MSB in the big-endian bit stream (byte*8 + 7-bit)."""
    return (sig.start_bit // 8) * 8 + (7 - sig.start_bit % 8)


def _shift(a: np.ndarray, k: int) -> np.ndarray:
    """a << k for k >= 0, a >> -k for k < 0 (uint64)."""
    if k > 0:
        return np.left_shift(a, _U64(k))
    if k < 0:
        return np.right_shift(a, _U64(-k))
    return a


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


def _window(sig: SignalLayout, width: int | None = None) -> tuple[int, int, int] | None:
    """(first byte, window bytes W, right shift) reading the signal from one uint of
    W bytes (little- or big-endian as the signal), or None when no W <= 8 holds it.

    With ``width`` (the payload array's width) a window that would run past the end
    is moved back to end at ``width`` where the signal still fits, so that the
    payloads need no padding copy.
    """
    L = sig.length
    b0 = sig.start_bit // 8
    little = sig.byte_order == "little_endian"
    lead = sig.start_bit % 8 if little else 7 - sig.start_bit % 8
    for W in (1, 2, 4, 8):
        start, lead_w = b0, lead
        if width is not None and start + W > width and width >= W:
            start = width - W
            lead_w = lead + 8 * (b0 - start)
        if lead_w + L <= 8 * W:
            return (start, W, lead_w) if little else (start, W, 8 * W - lead_w - L)
        if lead + L <= 8 * W:  # fits only unmoved: padding will be needed
            return (b0, W, lead) if little else (b0, W, 8 * W - lead - L)
    return None


class _Words:
    """The payloads, padded once so that every signal's window can be viewed in place."""

    def __init__(self, data: np.ndarray, layout_signals):
        n, w = data.shape
        need = w
        for sig in layout_signals:
            win = _window(sig, w)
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
    win = _window(sig, words.w)
    if win is not None:
        b0, W, sh = win
        v = words.view(b0, W, sig.byte_order != "little_endian")
        if W > 1 and not v.dtype.isnative:
            v = v.astype(v.dtype.newbyteorder("="))
        if sh:
            v = np.right_shift(v, v.dtype.type(sh))
        if L < 8 * W:
            v = np.bitwise_and(v, v.dtype.type(_mask(L)))
        return v  # may be a read-only-use view into the payloads
    mask = _U64(_mask(L))
    first, last = sig.bit_span()
    raw = None
    for j in range(first, last + 1):
        if sig.byte_order == "little_endian":
            k = 8 * j - sig.start_bit
        else:
            k = _be_stream_pos(sig) + L - 8 - 8 * j
        part = _shift(words.byte(j), k)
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


def _is_integral(x) -> bool:
    return isinstance(x, int) or (isinstance(x, float) and x.is_integer())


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
    max_abs = (1 << (L - 1)) if sig.is_signed else _mask(L)
    identity = scale == 1 and offset == 0
    integer_conv = _is_integral(scale) and _is_integral(offset)

    if identity:
        return ints.astype(np.float64)
    val = np.empty(ints.shape, np.float64)
    if integer_conv:
        # cantools: exact Python int raw*scale + offset, then (for us) float()
        s_i, o_i = int(scale), int(offset)
        bound = max_abs * abs(s_i) + abs(o_i)
        if bound < _TWO53:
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
    if isinstance(scale, int) and max_abs * abs(scale) >= _TWO53:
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
    if _is_integral(scale) and _is_integral(offset):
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
    return _decode_signals(layout.signals, data, length)


def _decode_signals(signals, data: np.ndarray, length: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`decode_message` of some signals, on prepared payloads and lengths."""
    n = data.shape[0]
    words = _Words(data, signals)
    min_len = int(length.min()) if n else 0
    out: dict[str, np.ndarray] = {}
    for sig in signals:
        last = sig.bit_span()[1]
        win = _window(sig, words.w)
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
            if hi == _mask(sig.length):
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
    raw = np.right_shift(byte, np.uint8(shift)) & np.uint8(_mask(sig.length))
    table = _physical(sig, raw)
    rng = sig.missing_range()
    if rng is not None:
        table[(raw >= rng[0]) & (raw <= rng[1])] = np.nan
    return table


# --------------------------------------------------------------------------- encode

def _valid_raw_bounds(sig: SignalLayout) -> tuple[int, int]:
    """Smallest and largest raw integers (signed where the field is) that are numbers."""
    L = sig.length
    if sig.is_signed:
        lo, hi = -(1 << (L - 1)), (1 << (L - 1)) - 1
    else:
        lo, hi = 0, _mask(L)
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
    if max(abs(lo), abs(hi)) < _TWO53:
        # bounds exact in float64: clip there, convert once
        with np.errstate(invalid="ignore"):
            np.clip(r, float(lo), float(hi), out=r)
            ints = r.astype(np.int64)
        raw = ints.view(_U64) & _U64(_mask(L)) if sig.is_signed else ints.view(_U64)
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
            raw = raw & _U64(_mask(L))
    else:
        raw = np.zeros(r.shape, _U64)
        raw[mid] = r[mid].astype(_U64)
        raw[too_low] = _U64(lo)
        raw[too_high] = _U64(hi)
    raw[nan] = na
    return raw


def encode_message(layout: MessageLayout, values: Mapping[str, object], n: int | None = None) -> np.ndarray:
    """Encode physical values into payloads, the inverse of :func:`decode_message`.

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
            m = _mask(sig.length) << sig.start_bit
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
        m = _mask(L)
        first, last = sig.bit_span()
        if last >= Lb:
            raise ValueError(f"{layout.name}.{sig.name} extends beyond {Lb} bytes")
        for j in range(first, last + 1):
            if sig.byte_order == "little_endian":
                k = 8 * j - sig.start_bit  # raw bit k lands on bit 0 of byte j
            else:
                k = _be_stream_pos(sig) + L - 8 - 8 * j
            bm = ((m >> k) if k >= 0 else (m << -k)) & 0xFF
            if isinstance(raw, int):
                part = ((raw >> k) if k >= 0 else (raw << -k)) & 0xFF
                out[:, j] = (out[:, j] & np.uint8(~bm & 0xFF)) | np.uint8(part & bm)
            else:
                part = _shift(raw, -k) & _U64(bm)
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
    elif max(abs(lo), abs(hi)) < _TWO53:
        r = min(max(round(x), lo), hi)  # round(): half to even, as np.round
    else:
        # as the array path: compared in float64 at the bounds, converted between them
        rf = float(round(x))
        r = lo if rf <= float(lo) else hi if rf >= float(hi) else int(rf)
    return r & _mask(sig.length) if sig.is_signed else r


_ROW_PLANS: dict[int, tuple] = {}


def _row_plan(layout: MessageLayout):
    """Per layout: (layout, names, [(sig, bounds, mask << start)] or None when the
    layout needs the array path (a big-endian signal, or one beyond the payload))."""
    plan = _ROW_PLANS.get(id(layout))
    if plan is None or plan[0] is not layout:
        Lb = layout.length_bytes
        simple = all(s.byte_order == "little_endian" and s.bit_span()[1] < Lb for s in layout.signals)
        sigs = [(s, _valid_raw_bounds(s), _mask(s.length) << s.start_bit) for s in layout.signals] if simple else None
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
