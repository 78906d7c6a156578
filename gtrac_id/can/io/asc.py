"""Vector ASC logs (CANalyzer/CANoe ASCII, python-can's ASCWriter).

Records.  A line is a record when it has the shape of a CAN frame line, the same
test python-can's ASCReader applies::

    <time> <channel> <id>[x] Rx|Tx d|r <dlc> <data ...> [more fields]   classic frame
    <time> <channel> ErrorFrame ...                                      error frame
    <time> CANFD <channel> Rx|Tx <id>[x] [name] <brs> <esi> <dlc> <len> <data ...>

so the frame count equals python-can's on files it reads.  Everything else is not a
record: the header (``date``, ``base``, ``internal events logged``, ``//`` comments),
``Begin Triggerblock`` / ``End TriggerBlock``, ``Start of measurement``, statistics,
status and J1939 lines.  A record that does not parse (bad hex, fewer data bytes than
its DLC, a byte over 0xFF, more than 64 bytes CAN FD) is malformed; python-can would
raise or make a shorter frame.  A line longer than
:data:`gtrac_id.can.io._common.MAX_RECORD_BYTES` is one malformed record, whatever it holds.  So is one whose time is not finite (309 digits are
``inf``) or not within years 1..9999 (:data:`gtrac_id.can.io._common.TIME_MAX_S`, also
for the sums of ``timestamps relative``).

A classic line with a DLC above 8 is a frame of its first 8 data bytes (dlc 8), as
python-can's ASCReader reads it (``min(8, dlc2len(dlc))`` bytes, any DLC number): ISO
11898-1 says a classic DLC of 9..15 means 8 bytes on the bus, and ASC writers put the
real byte count there (python-can's ASCWriter writes ``d c`` and 12 bytes for a 12-byte
message, ``d 12`` in a decimal file); the bytes after the eighth are not kept.  Fewer
than 8 data bytes after such a DLC is malformed (fewer data bytes than its DLC).

Fields.  ``base hex|dec`` selects the base of identifiers, DLC and data.  An ``x``
after the identifier means 29-bit.  CAN FD lines are FD frames (FLAG_FD, as
python-can sets ``is_fd``); a CAN FD line with data length 0 is a remote frame.
Channels are named as the file writes them (``"1"``, ``"2"``; python-can's
``Message.channel`` is that number minus one).

Time.  ``timestamp_s`` is the line's time as written: seconds from the start of the
measurement (python-can's default ``relative_timestamp=True``).  The header date is
local time of the recording PC without a zone, so it is not added.  With
``timestamps relative`` in the ``base`` line each time is a delta to the previous
record and the reader sums them.
"""

from __future__ import annotations

import re
from typing import Iterable, Iterator

from gtrac_id.can.frames import (
    DEFAULT_CHUNK_FRAMES,
    FLAG_ERROR,
    FLAG_EXTENDED,
    FLAG_FD,
    FLAG_REMOTE,
    FrameChunk,
)
from gtrac_id.can.io._common import (
    LONG_LINE,
    LONG_LINE_REASON,
    TIME_MAX_S,
    ChunkBuilder,
    open_text,
    parse_uint,
    text_lines,
    time_problem,
    write_with_python_can,
)

__all__ = ["read_asc", "write_asc"]

_MSG_RE = re.compile(r"\d+\.\d+\s+(\d+\s+(\w+\s+(Tx|Rx)|ErrorFrame)|CANFD)", re.A | re.I)
# the dominant line: a classic data frame in base hex (one regex, no splitting)
_FAST_RE = re.compile(
    r"\s*(\d+\.\d+)\s+(\d+)\s+([0-9A-Fa-f]{1,8})(x?)\s+(?:Rx|Tx)\s+d\s+([0-8])"
    r"((?:\s+[0-9A-Fa-f]{2}(?=\s|$))*)", re.A)
_BASE_RE = re.compile(r"base\s+(hex|dec)(?:\s+timestamps\s+(absolute|relative))?", re.I)
_DLC2LEN = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_ANY = float("inf")  # a classic DLC may be any number (python-can's int())


class _Bad(Exception):
    pass


def _int(tok: str, base: int, limit: int) -> int:
    try:
        v = parse_uint(tok, base)
    except ValueError:
        raise _Bad(f"bad number {tok[:20]!r}") from None
    if v < 0 or v > limit:
        raise _Bad(f"value {tok[:20]!r} out of range")
    return v


def _data(toks: list[str], n: int, base: int) -> bytes:
    if len(toks) < n:
        raise _Bad(f"{len(toks)} data bytes for a length of {n}")
    if base == 16:
        try:
            data = bytes.fromhex(" ".join(toks[:n]))
        except ValueError:
            data = b""
        if len(data) == n:
            return data
        # one-digit bytes ("A") are valid ASC too: the slow way
    return bytes(_int(t, base, 255) for t in toks[:n])


def _ident(tok: str, base: int) -> tuple[int, int]:
    if tok[-1:] in ("x", "X"):
        return _int(tok[:-1], base, 0x1FFFFFFF), FLAG_EXTENDED
    return _int(tok, base, 0x7FF), 0


def _classic(rest: str, base: int):
    """``<id> Rx d <dlc> <data>`` or ``ErrorFrame`` -> (id, flags, data, dlc)."""
    if rest[:10].lower() == "errorframe":
        return 0, FLAG_ERROR, b"", 0
    toks = rest.split()
    if len(toks) < 3:
        raise _Bad("too few fields")
    can_id, flags = _ident(toks[0], base)
    kind = toks[2].lower()
    if kind[:1] == "r":
        dlc = 0
        if len(toks) > 3 and toks[3].isdigit():
            dlc = _int(toks[3], base, _ANY)
        return can_id, flags | FLAG_REMOTE, b"", min(dlc, 8)
    if kind != "d" or len(toks) < 4:
        raise _Bad("not a data frame")
    # A DLC above 8 (any number: ASC writers put the byte count, python-can's writer
    # ``d c`` and 12 bytes for a 12-byte message): 8 bytes, as python-can reads it
    dlc = _int(toks[3], base, _ANY)
    data = _data(toks[4:], min(8, dlc), base)
    return can_id, flags, data, len(data)


def _fd(rest: str, base: int):
    """``<ch> Rx|Tx <id> [name] <brs> <esi> <dlc> <len> <data>`` -> (ch, id, flags, data, dlc)."""
    toks = rest.split()
    if len(toks) < 3:
        raise _Bad("too few fields")
    ch = toks[0]
    if not ch.isdigit():
        raise _Bad("bad channel")
    if toks[2][:10].lower() == "errorframe":
        return ch, 0, FLAG_ERROR | FLAG_FD, b"", 0
    can_id, flags = _ident(toks[2], base)
    flags |= FLAG_FD
    i = 3
    if i < len(toks) and not toks[i].isdigit():
        i += 1  # symbolic name
    if len(toks) < i + 4:
        raise _Bad("too few fields")
    dlc = _int(toks[i + 2], base, 15)
    length = _int(toks[i + 3], 10, 64)
    if length == 0:
        return ch, can_id, flags | FLAG_REMOTE, b"", _DLC2LEN[dlc]
    data = _data(toks[i + 4:], length, base)
    return ch, can_id, flags, data, len(data)


def _base_line(line: str) -> tuple[int, bool] | None:
    """(number base, relative timestamps) of a ``base hex|dec timestamps absolute|relative``
    line, or None for any other line that is not a frame."""
    m = _BASE_RE.match(line)
    if not m:
        return None
    return (10 if m.group(1).lower() == "dec" else 16), (m.group(2) or "").lower() == "relative"


def _frame_line(line: str, base: int) -> tuple[float, str, int, int, bytes, int]:
    """(timestamp, channel, CAN id, flags, data, dlc) of a frame line that the fast
    pattern did not take (CAN FD, decimal, relative, or irregular); raises _Bad,
    IndexError or ValueError for a malformed one."""
    ts_tok, ch, rest = (line.split(None, 2) + ["", ""])[:3]
    ts = float(ts_tok)
    if ch.upper() == "CANFD":
        ch, can_id, flags, data, dlc = _fd(rest, base)
    else:
        can_id, flags, data, dlc = _classic(rest, base)
    return ts, ch, can_id, flags, data, dlc


def read_asc(path, *, chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> Iterator[FrameChunk]:
    """Stream a Vector ASC log (plain or gzip) as FrameChunks."""
    f = open_text(path)
    b = ChunkBuilder()
    get = b.channels.get
    base = 16
    relative = False
    t_prev = 0.0
    match = _MSG_RE.match
    fast = _FAST_RE.match
    add = b.add
    line_no = 0
    try:
        for raw in text_lines(f, b):
            line_no += 1
            if raw is LONG_LINE:
                b.bad(line_no, LONG_LINE_REASON)
                if b.records >= chunk_frames:
                    yield b.flush()
                continue
            m = fast(raw) if base == 16 and not relative else None
            if m is not None:
                ts_t, ch, ident, x, dlc_t, data_t = m.groups()
                n = ord(dlc_t) - 48
                data = bytes.fromhex(data_t)
                cid = int(ident, 16)
                ts = float(ts_t)  # digits only: finite unless 309 of them (inf)
                if len(data) >= n and cid <= (0x1FFFFFFF if x else 0x7FF) and ts <= TIME_MAX_S:
                    add(ts, cid, FLAG_EXTENDED if x else 0, data[:n], get(ch), n)
                    if b.records >= chunk_frames:
                        yield b.flush()
                    continue
            line = raw.strip()
            if not line:
                continue
            if not match(line):
                mode = _base_line(line)
                if mode is not None:
                    base, relative = mode
                continue
            try:
                ts, ch, can_id, flags, data, dlc = _frame_line(line, base)
            except (_Bad, IndexError, ValueError) as exc:
                b.bad(line_no, f"ASC frame line: {exc}")
            else:
                if relative:
                    ts += t_prev
                problem = time_problem(ts)
                if problem is not None:
                    b.bad(line_no, f"ASC frame line: {problem}")
                else:
                    t_prev = ts
                    b.add(ts, can_id, flags, data, get(ch), dlc)
            if b.records >= chunk_frames:
                yield b.flush()
    finally:
        f.close()
    yield b.flush()


def write_asc(path, chunks: Iterable[FrameChunk]) -> int:
    """Write chunks as ASC with python-can's ASCWriter; returns frames written."""
    import can  # deferred: python-can (optional, heavy) only where its writers are used

    return write_with_python_can(can.ASCWriter, path, chunks)
