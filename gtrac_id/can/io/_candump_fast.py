"""Vectorised parsing of ``candump -l`` lines of the fixed layout (see candump.py).

Layout (k = interface length, 1..7; d = data bytes, 0..8)::

    (ssssssssss.uuuuuu) IFACE IIIIIIII#DD..DD
    0         1         2
    0123456789012345678901...

Two kernels, both on the raw bytes of a block (a uint8 array with at least 96 zero
bytes after its last line, so 8-byte windows never run off it):

- :func:`parse_run`: a run of consecutive lines of one width at a fixed stride (the
  common case: no newline search at all).  Every field is an unaligned little-endian
  64-bit word read through a strided view and checked and converted with SWAR bit
  tricks, in cache-sized pieces, into preallocated buffers.
- :func:`parse_lines`: lines of any length given by (start, length) arrays (a block
  with mixed lines): the same checks on gathered words.

Both only *accept* lines: a line they do not mark as parsed goes to the per-line
parser, which has the last word on it.  A line is accepted only when every one of its
bytes has been checked, so the fast paths never disagree with
:func:`gtrac_id.can.io.candump.parse_line`.  Their times are ten digits of seconds and
six of microseconds, always finite and before 2286, inside the readers' range of years
1..9999; every other time (none, ``inf``, ``nan``, ``1e400``, twelve digits, the ``-ta``
form) is the per-line parser's, here and in the compiled kernel
(``gtrac_id/_kernels.c``, ``candump_lines``) alike.
"""

from __future__ import annotations

import numpy as np

from gtrac_id.can.frames import FLAG_ERROR, FLAG_EXTENDED

__all__ = ["RunBuffers", "parse_run", "parse_lines", "name_channels", "iface_word", "SUB",
           "CLineScratch", "c_lines"]

_U = np.uint64
_CAN_ERR_FLAG = 0x20000000
_HI_MAX = _U((2**53) // 100_000_000)  # microseconds stay exact in float64 (before 2255)
SUB = 16384  # lines per pass: the working set stays in cache
_H = _U(0x8080808080808080)
_ZEROS = _U(0x3030303030303030)
_ONES = _U(0x0101010101010101)
_LOW_NIBBLES = _U(0x0F0F0F0F0F0F0F0F)
_HIGH_BITS = _H
_HI_NIBBLES = _U(0xF0F0F0F0F0F0F0F0)
_EVEN_BYTES = _U(0x00FF00FF00FF00FF)
_EVEN_SHORTS = _U(0x0000FFFF0000FFFF)
_LOW_WORD = _U(0xFFFFFFFF)
_BYTE_MASKS = [_U((1 << (8 * i)) - 1) for i in range(8)] + [_U(0xFFFFFFFFFFFFFFFF)]
_BYTE_MASKS_ARR = np.array([int(x) for x in _BYTE_MASKS], np.uint64)
_S4, _S6, _S8, _S16, _S32, _S48, _S56 = (_U(s) for s in (4, 6, 8, 16, 32, 48, 56))
_B0 = _U(0xFF)
_B1 = _U(0xFFFF)
_B6 = _U(0xFFFFFFFFFFFF)
# hex check (bit 7 of each byte set iff the byte is a hex digit, for bytes < 0x80)
_G30, _G3A = _U(0x5050505050505050), _U(0x4646464646464646)
_CASE = _U(0x2020202020202020)
_G61, _G67 = _U(0x1F1F1F1F1F1F1F1F), _U(0x1919191919191919)
_NINE = _U(9)
_M1001 = _U(0x1001)
_M_PAIRS = _U((1 << 24) + 1)
_M_QUADS = _U((1 << 48) + 1)


def _word(kind: bytes) -> tuple[np.uint64, np.uint64, np.uint64]:
    """Template, add and check words of 8 byte classes: 'd' digit, ' ' any, else literal."""
    t = a = c = 0
    for i, ch in enumerate(kind):
        if ch == ord("d"):
            t |= 0x30 << (8 * i)
            a |= 0x06 << (8 * i)
            c |= 0xF0 << (8 * i)
        elif ch == ord("?"):
            pass
        else:
            t |= ch << (8 * i)
            c |= 0xFF << (8 * i)
    return _U(t), _U(a), _U(c)


# (ssssssssss.uuuuuu) : words at 0, 8 and 12
_T0 = _word(b"(ddddddd")
_T8 = _word(b"ddd.dddd")
_T12 = _word(b"dddddd) ")


def iface_word(name: bytes) -> np.uint64:
    """The interface name as the low bytes of a little-endian word."""
    return _U(int.from_bytes(name, "little"))


class RunBuffers:
    """Scratch arrays of one worker (SUB lines)."""

    def __init__(self, n: int = SUB) -> None:
        self.n = n
        self.a = np.empty(n, np.uint64)
        self.b = np.empty(n, np.uint64)
        self.c = np.empty(n, np.uint64)
        self.e = np.empty(n, np.uint64)  # or-accumulated error bits
        self.v = np.empty(n, np.uint64)  # and-accumulated hex bits
        self.o = np.empty(n, np.uint64)  # or-accumulated raw hex bytes (high bit check)
        self.x = np.empty(n, np.uint64)
        self.t0 = np.empty(n, np.uint64)
        self.t1 = np.empty(n, np.uint64)
        self.ok = np.empty(n, bool)
        self.ok2 = np.empty(n, bool)
        self.ix = np.empty(n, np.int64)


def _tmpl_check(view, tmpl, out, e, tmp, first: bool) -> None:
    """out = view ^ T; e |= (out | (out + A)) & C."""
    t, a, c = tmpl
    np.bitwise_xor(view, t, out=out)
    np.add(out, a, out=tmp)
    np.bitwise_or(tmp, out, out=tmp)
    if first:
        np.bitwise_and(tmp, c, out=e)
    else:
        np.bitwise_and(tmp, c, out=tmp)
        np.bitwise_or(e, tmp, out=e)


def _dec8(x, tmp) -> None:
    """In place: 8 digit values (first digit in the low byte) -> integer."""
    np.multiply(x, _U(2561), out=x)
    np.right_shift(x, _S8, out=x)
    np.bitwise_and(x, _EVEN_BYTES, out=x)
    np.multiply(x, _U(6553601), out=x)
    np.right_shift(x, _S16, out=x)
    np.bitwise_and(x, _EVEN_SHORTS, out=x)
    np.multiply(x, _U(42949672960001), out=x)
    np.right_shift(x, _S32, out=x)


def _hex_word(view, x, n, tmp, w, v, o, first: bool) -> np.ndarray:
    """Load 8 hex digits: n = nibble values; v &= hex bits, o |= raw bytes.

    Returns the raw word (``o`` itself for the first word, else ``x``).
    """
    if first:
        x = o
    np.copyto(x, view)
    # bit 7 of (x + 0x50) ^ (x + 0x46): '0' <= x <= '9'; of the same on x | 0x20 with
    # 0x1F / 0x19: 'a' <= x | 0x20 <= 'f'.  (A byte >= 0x80 can carry into the next
    # byte, but it fails by its own high bit, which ``o`` collects.)
    np.add(x, _G30, out=tmp)
    np.add(x, _G3A, out=n)
    np.bitwise_xor(tmp, n, out=tmp)
    np.bitwise_or(x, _CASE, out=n)
    np.add(n, _G61, out=w)
    np.add(n, _G67, out=n)
    np.bitwise_xor(w, n, out=w)
    if first:
        np.bitwise_or(w, tmp, out=v)
    else:
        np.bitwise_or(w, tmp, out=w)
        np.bitwise_and(v, w, out=v)
        np.bitwise_or(o, x, out=o)
    # nibble values: (x & 0x0F) + 9 * bit 6
    np.right_shift(x, _S6, out=tmp)
    np.bitwise_and(tmp, _ONES, out=tmp)
    np.multiply(tmp, _NINE, out=tmp)
    np.bitwise_and(x, _LOW_NIBBLES, out=n)
    np.add(n, tmp, out=n)
    return x


def _pairs(n) -> None:
    """In place: nibble bytes (first digit low) -> byte values in the even bytes."""
    np.multiply(n, _M1001, out=n)
    np.right_shift(n, _S8, out=n)
    np.bitwise_and(n, _EVEN_BYTES, out=n)


def _pack4(n, tmp) -> None:
    """In place: 8 nibble bytes (first digit low) -> their 4 bytes, in memory order, in
    the low half (the high half is garbage)."""
    _pairs(n)
    np.right_shift(n, _S8, out=tmp)
    np.bitwise_or(n, tmp, out=n)
    np.bitwise_and(n, _EVEN_SHORTS, out=n)
    np.right_shift(n, _S16, out=tmp)
    np.bitwise_or(n, tmp, out=n)


# One function on purpose: the decode's per-record loop (split, it would pay a Python call per
# record or chunk, and its locals would become attribute lookups; benchmarks/decode.py times it).
def parse_run(arr: np.ndarray, s0: int, st: int, m: int, k: int, d: int, cr: bool,
              tmpl: np.uint64, bufs: RunBuffers, ts, ids, flags, dlc, data8,
              ok_out, starts: np.ndarray | None = None) -> tuple[int, bool, np.ndarray | None]:
    """Parse up to ``m`` lines of width ``30 + k + 2d`` at ``s0 + j * st``.

    The run ends early at the first line whose terminator (``\\n``, or ``\\r\\n`` when
    ``cr``) is not where the stride puts it.  Fills rows ``[0, m_run)`` of the output
    views; returns ``(m_run, all_ok, name_words)``: ``ok_out[:m_run]`` marks the lines
    that were parsed; ``name_words`` is None when every parsed line has the template
    interface, else the interface words of the rows (only rows where it differs need
    a channel lookup; the caller does it).

    With ``starts`` (``m`` line starts of several runs of that width, whose
    terminators the caller has checked), the words are gathered from there instead.
    """
    P = 30 + k
    W = P + 2 * d
    term = W + 1 if cr else W
    off_if, off_id, off_hash, off_d1, off_d2 = 20, 21 + k, 29 + k, 30 + k, 38 + k
    name_mask = _BYTE_MASKS[k]
    space_mask = _U(0xFF << (8 * k))
    tmpl_if = _U(int(tmpl) | (0x20 << (8 * k)))
    dm1 = _BYTE_MASKS[min(d, 4) * 2]
    dm2 = _BYTE_MASKS[max(d - 4, 0) * 2]
    d1z = _U(int(_ZEROS) & ~int(dm1))
    d2z = _U(int(_ZEROS) & ~int(dm2))
    names = None
    all_ok = True
    done = 0
    B = bufs
    data64 = data8.view("<u8").reshape(-1) if data8.shape[0] else data8
    if starts is not None:
        U = np.ndarray((arr.shape[0] - 7,), np.dtype("<u8"), buffer=arr, strides=(1,))
    while done < m:
        b = min(B.n, m - done)
        if starts is None:
            base = s0 + done * st

            def V(o, dt="<u8"):
                return np.ndarray((b,), np.dtype(dt), buffer=arr, offset=base + o,
                                  strides=(st,))

            # terminators: the run ends where the stride stops landing on them
            tv = V(term, "u1")
            okt = B.ok2[:b]
            np.equal(tv, 10, out=okt)
            if cr:
                np.logical_and(okt, V(W, "u1") == 13, out=okt)
            if not okt.all():
                b = int(np.argmin(okt))
                m = done + b
                if b == 0:
                    break
                continue  # redo this piece with the shorter length
        else:
            s_b = starts[done: done + b]
            ix = B.ix[:b]

            def V(o, dt="<u8"):
                np.add(s_b, o, out=ix)
                return (U if dt == "<u8" else arr)[ix]  # (take() would copy U first)
        e, v, o = B.e[:b], B.v[:b], B.o[:b]
        a, bb, c, x, t0, t1 = B.a[:b], B.b[:b], B.c[:b], B.x[:b], B.t0[:b], B.t1[:b]
        ok = B.ok[:b]
        # timestamp and punctuation: a = bytes 0-7, bb = 8-15, c = 12-19 (digit values)
        _tmpl_check(V(0), _T0, a, e, t0, True)
        _tmpl_check(V(8), _T8, bb, e, t0, False)
        _tmpl_check(V(12), _T12, c, e, t0, False)
        # interface and the blank after it
        np.bitwise_xor(V(off_if), tmpl_if, out=t0)
        np.bitwise_and(t0, space_mask, out=t1)
        np.bitwise_or(e, t1, out=e)
        np.bitwise_and(t0, name_mask, out=t1)
        same_all = not t1.any()
        if not same_all:
            if names is None:
                names = np.full(m, tmpl, np.uint64)
            np.bitwise_and(V(off_if), name_mask, out=names[done: done + b])
        # seconds digits 1-8 -> t0, digits 9-10 and microseconds -> t1
        np.right_shift(a, _S8, out=t0)
        np.left_shift(bb, _S56, out=t1)
        np.bitwise_or(t0, t1, out=t0)
        np.right_shift(bb, _S8, out=t1)
        np.bitwise_and(t1, _B1, out=t1)
        np.left_shift(c, _S16, out=c)
        np.bitwise_or(t1, c, out=t1)
        _dec8(t0, c)
        _dec8(t1, c)
        np.less(t0, _HI_MAX, out=ok)
        np.multiply(t0, _U(100_000_000), out=t0)
        np.add(t0, t1, out=t0)
        np.divide(t0, 1e6, out=ts[done: done + b])
        # identifier
        _hex_word(V(off_id), x, a, t0, t1, v, o, True)
        _pairs(a)
        np.multiply(a, _M_PAIRS, out=a)
        np.right_shift(a, _S16, out=a)
        np.bitwise_and(a, _EVEN_SHORTS, out=a)
        np.multiply(a, _M_QUADS, out=a)
        np.right_shift(a, _S32, out=a)  # a = identifier value
        np.less_equal(a, _U(0x3FFFFFFF), out=B.ok2[:b])
        np.logical_and(ok, B.ok2[:b], out=ok)
        np.bitwise_and(a, _U(0x1FFFFFFF), out=ids[done: done + b], casting="unsafe")
        np.bitwise_and(a, _U(_CAN_ERR_FLAG), out=a)
        if a.max():
            flags[done: done + b] = np.where(a != 0, FLAG_ERROR, FLAG_EXTENDED)
        else:
            flags[done: done + b] = FLAG_EXTENDED
        np.equal(V(off_hash, "u1"), 0x23, out=B.ok2[:b])
        np.logical_and(ok, B.ok2[:b], out=ok)
        # data: each word of 8 digits -> 4 bytes in its low half; both -> one word
        d64 = data64[done: done + b]
        if d:
            w1 = V(off_d1)
            if d < 4:
                np.bitwise_and(w1, dm1, out=bb)
                np.bitwise_or(bb, d1z, out=bb)
                w1 = bb
            _hex_word(w1, x, a, t0, t1, v, o, False)
            _pack4(a, t0)
            if d > 4:
                w2 = V(off_d2)
                if d < 8:
                    np.bitwise_and(w2, dm2, out=bb)
                    np.bitwise_or(bb, d2z, out=bb)
                    w2 = bb
                _hex_word(w2, x, c, t0, t1, v, o, False)
                _pack4(c, t0)
                np.bitwise_and(a, _LOW_WORD, out=a)
                np.left_shift(c, _S32, out=c)
                np.bitwise_or(a, c, out=d64)
            else:
                np.bitwise_and(a, _LOW_WORD, out=d64)
        else:
            d64[:] = 0
        # all checks: e == 0, every hex byte valid and < 0x80
        np.bitwise_xor(v, _H, out=v)
        np.bitwise_or(v, o, out=v)
        np.bitwise_and(v, _H, out=v)
        np.bitwise_or(e, v, out=e)
        np.equal(e, 0, out=B.ok2[:b])
        np.logical_and(ok, B.ok2[:b], out=ok_out[done: done + b])
        if all_ok and not ok_out[done: done + b].all():
            all_ok = False
        dlc[done: done + b] = d
        done += b
    return done, all_ok, (names[:done] if names is not None else None)


# -- lines of any length (gathered words) -------------------------------------

def _is_dec(x: np.ndarray) -> np.ndarray:
    """Per word: are all 8 bytes ASCII decimal digits?"""
    return ((x & _HI_NIBBLES) == _ZEROS) & (((x + _U(0x0606060606060606)) & _HI_NIBBLES) == _ZEROS)


def _hex_nibbles(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per word of 8 ASCII hex digits: (nibble values one per byte, all-valid mask)."""
    n = (x & _LOW_NIBBLES) + _U(9) * ((x >> _U(6)) & _ONES)
    over15 = (n + _U(0x7070707070707070)) & _HIGH_BITS
    gt9 = ((n + _U(0x7676767676767676)) & _HIGH_BITS) >> _U(7)
    enc = n + _ZEROS + _U(7) * gt9
    up = x & ~((x >> _U(1)) & _U(0x2020202020202020))
    return n, (enc == up) & (over15 == 0)


def _swar_dec8(x: np.ndarray) -> np.ndarray:
    """8 digit values (one per byte, most significant first) -> integer."""
    x = (x * np.uint64(10) + (x >> np.uint64(8))) & np.uint64(0x00FF00FF00FF00FF)
    x = (x * np.uint64(100) + (x >> np.uint64(16))) & np.uint64(0x0000FFFF0000FFFF)
    return (x * np.uint64(10000) + (x >> np.uint64(32))) & np.uint64(0xFFFFFFFF)


def _swar_hex8(x: np.ndarray) -> np.ndarray:
    """8 nibble values (one per byte, most significant first) -> integer."""
    x = ((x << np.uint64(4)) | (x >> np.uint64(8))) & np.uint64(0x00FF00FF00FF00FF)
    x = ((x << np.uint64(8)) | (x >> np.uint64(16))) & np.uint64(0x0000FFFF0000FFFF)
    return ((x << np.uint64(16)) | (x >> np.uint64(32))) & np.uint64(0xFFFFFFFF)


# One function on purpose: the decode's per-record loop (split, it would pay a Python call per
# record or chunk, and its locals would become attribute lookups; benchmarks/decode.py times it).
def parse_lines(arr, starts, L, template, channels, fast, ts, ids, flags, dlc, chan,
                data8) -> None:
    """Parse the lines (``starts``, lengths ``L``) of the template layout, 0-8 bytes.

    Sets ``fast[i]`` and the outputs of row ``i`` for each line it accepts.
    """
    k, tmpl = template
    P = 30 + k  # bytes up to and including '#'
    W = P + 16
    cand = (L >= P) & (L <= W) & (((L - P) & 1) == 0)
    idx = np.flatnonzero(cand)
    if idx.shape[0] == 0:
        return
    n_arr = arr.shape[0]
    U = np.ndarray((n_arr - 7,), np.dtype("<u8"), buffer=arr, offset=0, strides=(1,))
    kmask = _BYTE_MASKS[k]
    tmpl_word = np.uint64(int.from_bytes(tmpl + b" ", "little"))
    tmpl_mask = _BYTE_MASKS[k + 1]
    space_shift = np.uint64(8 * k)
    own = channels.get(tmpl.decode("ascii", "replace"))
    offs = (0, 1, 9, 12, 20, 21 + k, 30 + k, 38 + k, 22 + k)
    for b0 in range(0, idx.shape[0], SUB):
        sub = idx[b0: b0 + SUB]
        s = starts[sub]
        Ls = L[sub]
        full = bool((Ls == W).all())
        w0, w1, w9, w12, wif, wid, wd1, wd2, whash = [U[s + o] for o in offs]
        # punctuation: '(' at 0, '.' at 11, ')' ' ' at 18-19, '#' at 29+k
        ok = (w0 & _B0) == 0x28
        ok &= ((w9 >> _S16) & _B0) == 0x2E
        ok &= (w12 >> _S48) == 0x2029
        ok &= (whash >> _S56) == 0x23
        # interface + the space after it
        same = (wif & tmpl_mask) == tmpl_word
        if not same.all():
            ok &= ((wif >> space_shift) & _B0) == 0x20
        # timestamp digits: d1..d8 and d9 d10 u1..u6
        ta = w1
        tb = (w9 & _B1) | ((w12 & _B6) << _S16)
        ok &= _is_dec(ta) & _is_dec(tb)
        # identifier and data
        idn, idok = _hex_nibbles(wid)
        ok &= idok
        nd = (Ls - P).astype(np.int64)
        if not full:
            m1 = _BYTE_MASKS_ARR[np.minimum(nd, 8)]
            m2 = _BYTE_MASKS_ARR[np.maximum(nd - 8, 0)]
            wd1 = (wd1 & m1) | (_ZEROS & ~m1)
            wd2 = (wd2 & m2) | (_ZEROS & ~m2)
        d1n, d1ok = _hex_nibbles(wd1)
        d2n, d2ok = _hex_nibbles(wd2)
        ok &= d1ok & d2ok
        idv = _swar_hex8(idn)
        ok &= idv <= 0x3FFFFFFF
        hi = _swar_dec8(ta - _ZEROS)
        ok &= hi < _HI_MAX
        if ok.all():
            rows = sub
        else:
            sel = np.flatnonzero(ok)
            rows = sub[sel]
            if rows.shape[0] == 0:
                continue
            hi, tb, idv, nd, d1n, d2n, wif, same = (
                hi[sel], tb[sel], idv[sel], nd[sel], d1n[sel], d2n[sel], wif[sel],
                same[sel])
        fast[rows] = True
        lo = _swar_dec8(tb - _ZEROS).astype(np.int64)
        ts[rows] = (hi.astype(np.int64) * 100_000_000 + lo) / 1e6
        err = (idv & _CAN_ERR_FLAG) != 0
        ids[rows] = (idv & np.uint64(0x1FFFFFFF)).astype(np.uint32)
        if err.any():
            flags[rows] = np.where(err, FLAG_ERROR, FLAG_EXTENDED).astype(np.uint8)
        else:
            flags[rows] = FLAG_EXTENDED
        dlc[rows] = (nd // 2).astype(np.uint8)
        dw = np.empty((rows.shape[0], 2), np.uint64)
        dw[:, 0] = d1n
        dw[:, 1] = d2n
        y = ((dw << _S4) | (dw >> _S8)) & _EVEN_BYTES
        data8[rows] = y.view(np.uint8).reshape(-1, 16)[:, 0::2]
        if same.all():
            chan[rows] = own
            continue
        chan[rows[same]] = own
        other = np.flatnonzero(~same)
        ci = name_channels(wif[other] & kmask, k, channels)
        chan[rows[other]] = ci
        fast[rows[other[ci == -2]]] = False


def name_channels(words: np.ndarray, k: int, channels) -> np.ndarray:
    """Interface words (k bytes each) -> channel indices; -2 where not a name."""
    uniq, inv = np.unique(words, return_inverse=True)
    lut = np.empty(uniq.shape[0], np.int16)
    for j, uk in enumerate(uniq.tolist()):
        name = int(uk).to_bytes(8, "little")[:k]
        if any(c <= 32 or c in b"()#" or c >= 127 for c in name):
            lut[j] = -2  # not a name: send the line to the slow path
        else:
            lut[j] = channels.get(name.decode("ascii"))
    return lut[inv.ravel()]


# -- the compiled kernel (gtrac_id.kernels) ------------------------------------

class CLineScratch:
    """Per-call outputs of the compiled kernel: refused lines and rows of other buses."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.slow_row = np.empty(n, np.int64)
        self.slow_start = np.empty(n, np.int64)
        self.slow_len = np.empty(n, np.int64)
        self.other_row = np.empty(n, np.int64)
        self.other_word = np.empty(n, np.uint64)


def c_lines(ext, arr: np.ndarray, p: int, end: int, template: tuple[int, bytes], f0: int,
            cap: int, out, scratch: CLineScratch, own: int, channels
            ) -> tuple[int, int, dict[int, bytes]]:
    """Lines of bytes [p, end) of ``arr`` into rows [f0, cap) of the chunk buffers
    ``out`` (ts, ids, flags, dlc, chan, data8, fast), by ``ext.candump_lines``.

    Returns ``(p, f1, slow)``: the position after the last line parsed, the row after
    it, and the lines the kernel refused (row -> bytes without the terminator) for the
    per-line parser.  ``cap - f0`` must not exceed ``scratch.n``.
    """
    k, name = template
    ts, ids, flags, dlc, chan, data8, fast = out
    sc = scratch
    p, f1, n_slow, n_other = ext.candump_lines(
        arr, p, end, k, name, f0, cap, ts, ids, flags, dlc, data8, fast.view(np.uint8),
        sc.slow_row, sc.slow_start, sc.slow_len, sc.other_row, sc.other_word)
    chan[f0:f1] = own
    if n_other:
        # the kernel accepts only names of bytes 33..126 other than ()#: never -2 here
        chan[sc.other_row[:n_other]] = name_channels(sc.other_word[:n_other], k, channels)
    slow = {}
    if n_slow:
        for r, a, n in zip(sc.slow_row[:n_slow].tolist(), sc.slow_start[:n_slow].tolist(),
                           sc.slow_len[:n_slow].tolist()):
            slow[r] = arr[a: a + n].tobytes()
    return p, f1, slow
