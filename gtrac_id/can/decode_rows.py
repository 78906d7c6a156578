"""Decode one message in chosen rows of a payload array, all its plain signals at once.

:func:`decode_message_at` is ``decode_message(layout, data[index], length[index])``
(:mod:`gtrac_id.can.decode`) without the gathered copy: with the compiled kernels
(:mod:`gtrac_id.kernels`) the plain signals of a message (integer fields of at most 52
bits in one window of 1-8 bytes) are decoded for all its frames in one pass over the
rows; the others, and everything without the extension, go through numpy.  The numbers
are the same bit for bit either way.
"""

from __future__ import annotations

import numpy as np

from gtrac_id import kernels
from gtrac_id.can import bits
from gtrac_id.can.dbc import MessageLayout
from gtrac_id.can.decode import decode_message, decode_signals

__all__ = ["decode_message_at"]

_PLAN_FIELDS = 12  # per signal, as gtrac_id/_kernels.c reads them
_C_PLANS: dict[tuple[int, int], tuple] = {}
_C_PLANS_MAX = 4096  # plans kept at most (a DBC has tens of messages, a few widths each)


def _c_plan(layout: MessageLayout, width: int):
    """Per (layout, payload width): (layout, plan array, its signals, the other signals).

    The compiled kernel takes the signals whose physical value is ``raw * scale +
    offset`` rounded once per operation in float64 (what :mod:`gtrac_id.can.decode` computes on
    that path): not float, at most 52 bits, read from one window of 1-8 bytes inside
    the payload, integer scalings exact below 2**53.  The rest go through numpy.
    """
    key = (id(layout), width)
    plan = _C_PLANS.get(key)
    if plan is not None and plan[0] is layout:
        return plan
    rows, names, rest = [], [], []
    for sig in layout.signals:
        win = None if sig.is_float or sig.length > 52 else bits.window(sig, width)
        L = sig.length
        scale, offset = sig.scale, sig.offset
        max_abs = (1 << (L - 1)) if sig.is_signed else bits.mask(L)
        if bits.is_integral(scale) and bits.is_integral(offset):
            exact = max_abs * abs(int(scale)) + abs(int(offset)) < bits.TWO53
        else:
            exact = not (isinstance(scale, int) and max_abs * abs(scale) >= bits.TWO53)
        if win is None or win[0] + win[1] > width or not exact:
            rest.append(sig)
            continue
        b0, W, sh = win
        rng = sig.missing_range()
        rows.append((b0, W, float(sig.byte_order != "little_endian"), sh, L, float(sig.is_signed),
                     float(scale), float(offset), float(rng is not None),
                     float(rng[0]) if rng else 0.0, float(rng[1]) if rng else 0.0,
                     float(sig.bit_span()[1])))
        names.append(sig.name)
    arr = np.array(rows, np.float64).reshape(-1, _PLAN_FIELDS)
    plan = (layout, arr, names, rest)
    if len(_C_PLANS) >= _C_PLANS_MAX:
        # every load_database() makes new layouts: a process that decodes log after log
        # would otherwise keep every plan (and layout) it ever made
        _C_PLANS.clear()
    _C_PLANS[key] = plan  # keyed by id, checked by identity: layouts are immutable
    return plan


def decode_message_at(layout: MessageLayout, data: np.ndarray, index: np.ndarray,
                      length: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """``decode_message(layout, data[index], length[index])``, without the gathered copy.

    Parameters
    ----------
    layout : MessageLayout
    data : uint8 array, shape (m, w)
        Zero-padded payloads of all frames (a chunk's ``data``).
    index : int array, shape (n,)
        The rows of ``data`` that carry this message.
    length : int array, shape (m,), optional
        Payload length of every row of ``data``; default ``w``.

    Returns
    -------
    dict of str to float64 arrays of shape (n,)
        As :func:`decode_message`, in the order of ``layout.signals``; equal to it bit
        for bit whether the compiled kernels are used or not.
    """
    ext = kernels.extension()
    data = np.asarray(data)
    if (ext is None or data.ndim != 2 or data.dtype != np.uint8 or not data.flags.c_contiguous
            or not 1 <= data.shape[1] <= 64 or len(index) == 0):
        return decode_message(layout, data[index], None if length is None else np.asarray(length)[index])
    w = data.shape[1]
    idx = np.ascontiguousarray(index, np.int64)
    n = idx.shape[0]
    lens = np.full(n, w, np.int64) if length is None else np.asarray(length)[idx].astype(np.int64)
    _, plan, names, rest = _c_plan(layout, w)
    got: dict[str, np.ndarray] = {}
    if names:
        m = np.empty((len(names), n), np.float64)
        ext.decode_signals(data, w, idx, lens, plan, len(names), m)
        got = dict(zip(names, m))
    if rest:
        got.update(decode_signals(rest, data[idx], lens))
    return {s.name: got[s.name] for s in layout.signals}
