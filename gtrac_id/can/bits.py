"""Where a signal's bits lie in a payload: masks, shifts, the one-word window.

Shared by the decoder (:mod:`gtrac_id.can.decode`, :mod:`gtrac_id.can.decode_rows`)
and the encoder (:mod:`gtrac_id.can.encode`); pure functions of a
:class:`~gtrac_id.can.dbc.SignalLayout`.
"""

from __future__ import annotations

import numpy as np

from gtrac_id.can.dbc import SignalLayout

__all__ = ["TWO53", "mask", "be_stream_pos", "shift", "window", "is_integral"]

#: Integers up to here are exact in float64.
TWO53 = 2**53


def mask(length: int) -> int:
    """The ``length`` low bits set."""
    return (1 << length) - 1


def be_stream_pos(sig: SignalLayout) -> int:
    """Index of a big-endian signal's MSB in the big-endian bit stream (byte*8 + 7-bit)."""
    return (sig.start_bit // 8) * 8 + (7 - sig.start_bit % 8)


def shift(a: np.ndarray, k: int) -> np.ndarray:
    """a << k for k >= 0, a >> -k for k < 0 (uint64)."""
    if k > 0:
        return np.left_shift(a, np.uint64(k))
    if k < 0:
        return np.right_shift(a, np.uint64(-k))
    return a


def window(sig: SignalLayout, width: int | None = None) -> tuple[int, int, int] | None:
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


def is_integral(x) -> bool:
    """An int, or a float with an integer value (a scale or offset exact as an integer)."""
    return isinstance(x, int) or (isinstance(x, float) and x.is_integer())
