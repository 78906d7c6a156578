"""One candump line -> a frame, a reason it is malformed, or None (no record).

The reference for every record shape of :mod:`gtrac_id.can.io.candump` (see its
docstring); the vectorised paths accept only lines on which they agree with it.
"""

from __future__ import annotations

import re
from datetime import datetime, timezone

from gtrac_id.can.frames import FLAG_ERROR, FLAG_EXTENDED, FLAG_FD, FLAG_REMOTE
from gtrac_id.can.io._common import HEX_LUT, time_problem

__all__ = ["parse_line"]

_FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))

_LINE_RE = re.compile(
    rb"""\s*
    (?:\((?P<ts>[^)]*)\)\s*)?
    (?:(?P<iface>[^\s#()]+)\s+)?
    (?P<id>[0-9A-Fa-f]+)\#(?P<rest>\S*)
    (?:\s+[RTrt])?
    \s*$""",
    re.X,
)


_LATE_DATE_RE = re.compile(rb"\s*\d{5,}-\d\d-\d\d[ T]\d\d:\d\d")


def _parse_ts(text: bytes) -> float | str:
    """The time inside ``( )``, s, or why it is not a valid timestamp.

    Epoch seconds (``1502984866.421964``) or candump -ta's ``YYYY-MM-DD hh:mm:ss.ffffff``
    (read as UTC when it has no zone).  Not finite (``inf``, ``nan``, ``1e400``) or outside
    years 1..9999 (:data:`gtrac_id.can.io._common.TIME_MIN_S` .. ``TIME_MAX_S``) is a reason.
    """
    try:
        t = float(text)
    except ValueError:
        try:  # candump -ta: (2026-12-14 01:25:31.123456), local time of the logger
            dt = datetime.fromisoformat(text.decode("ascii").strip())
        except (ValueError, UnicodeDecodeError):
            if _LATE_DATE_RE.match(text):  # datetime stops at 9999
                return "timestamp out of range (years 1 to 9999)"
            return "bad timestamp"
        if dt.tzinfo is None:
            dt = dt.replace(tzinfo=timezone.utc)
        try:  # a zone can move the instant out of datetime's years 1..9999
            t = dt.astimezone(timezone.utc).timestamp()
        except (OverflowError, ValueError):
            return "timestamp out of range (years 1 to 9999)"
    problem = time_problem(t)
    return t if problem is None else problem


def parse_line(line: bytes):
    """Parse one candump line (without its newline).

    Returns None for a non-record (blank, ``#`` comment), a str (the reason) for a
    malformed record (also one without a timestamp, or whose time is not finite or not
    in years 1..9999), or a tuple ``(ts, iface, can_id, flags, data, dlc)`` whose ``ts``
    (s) is finite.
    """
    s = line.strip()
    if not s or s[:1] == b"#":
        return None
    m = _LINE_RE.fullmatch(s)
    if m is None:
        return "not a candump record"
    ts_text = m.group("ts")
    if ts_text is None:
        return "no timestamp"
    ts = _parse_ts(ts_text)
    if isinstance(ts, str):
        return ts
    id_text = m.group("id")
    nid = len(id_text)
    if nid > 8:
        return "identifier longer than 8 hex digits"
    can_id = int(id_text, 16)
    if nid <= 3:
        if can_id > 0x7FF:
            return "11-bit identifier out of range"
        flags = 0
    else:
        if can_id > 0x1FFFFFFF:
            if can_id & ~0x3FFFFFFF:
                return "identifier out of range"
            flags = FLAG_ERROR
            can_id &= 0x1FFFFFFF
        else:
            flags = FLAG_EXTENDED
    rest = m.group("rest")
    dlc = None
    if rest[:1] == b"#":  # CAN FD
        if len(rest) < 2 or HEX_LUT[rest[1]] > 15:
            return "CAN FD record without flags digit"
        hexdata = rest[2:]
        flags |= FLAG_FD
        limit = 64
    elif rest[:1] in (b"R", b"r"):
        if len(rest) > 3 or (len(rest) > 1 and not rest[1:].isdigit()):
            return "bad remote frame length"
        dlc = int(rest[1:]) if len(rest) > 1 else 0
        if dlc > 8:
            return "remote frame length over 8"
        iface = m.group("iface")
        return ts, iface, can_id, flags | FLAG_REMOTE, b"", dlc
    else:
        hexdata = rest
        limit = 8
    if len(hexdata) & 1:
        return "odd number of data hex digits"
    try:
        data = bytes.fromhex(hexdata.decode("ascii"))
    except (ValueError, UnicodeDecodeError):
        return "bad hex in data"
    if len(data) > limit:
        return "more than 8 data bytes for classic CAN" if limit == 8 else "more than 64 data bytes"
    if limit == 64 and len(data) not in _FD_LENGTHS:
        return "not a CAN FD payload length"
    return ts, m.group("iface"), can_id, flags, data, dlc
