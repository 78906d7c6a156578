"""CSV logs: python-can's CSV layout and the TractorHacking J1939 CSV layout.

python-can (``CSVWriter``)::

    timestamp,arbitration_id,extended,remote,error,dlc,data
    1483389946.197,0x00dadada,1,0,0,6,WzQyLCA5XQ==

``data`` is base64.  A payload of more than 8 bytes can only come from a CAN FD
frame (python-can's CSV has no FD column), so it is read as a CAN FD frame
(FLAG_FD) when its length is a CAN FD length, else the row is malformed.

TractorHacking (github.com/TractorHacking/CAN-data, PolyCAN)::

    ,time,pgn,priority,source,destination,data,description
    0,0.0,60928,6,71,255,4D 74 30 04 00 34 02 20 ,Unknown

``time`` is ms since the first frame (-> ``timestamp_s`` in seconds from the start);
the 29-bit identifier is rebuilt as ``priority << 26 | pgn << 8 | source``, with the
PS byte (bits 8-15) set to ``destination`` for PDU1 PGNs (PF < 240).  A row is
malformed when a PDU1 PGN has a non-zero PS byte, a PDU2 row's destination is not
255, it has more than 8 data bytes, or a field does not parse.

Accounting: the header row and blank lines are not records; every other line is.  A
row whose time is empty, not finite (``nan``, ``inf``, ``1e400``) or beyond years
1..9999 in seconds is malformed (:func:`gtrac_id.can.io._common.time_problem`), and so
is a line longer than :data:`gtrac_id.can.io._common.MAX_RECORD_BYTES`, whatever it holds.
The layout is chosen by the header row (the first non-blank line; a line that long is
no header).
"""

from __future__ import annotations

import binascii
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
    ChunkBuilder,
    open_text,
    parse_uint,
    text_lines,
    time_problem,
    write_with_python_can,
)
from gtrac_id.errors import LogFormatError

__all__ = ["read_csv", "write_csv", "PYTHON_CAN_HEADER", "TRACTORHACKING_HEADER"]

PYTHON_CAN_HEADER = "timestamp,arbitration_id,extended,remote,error,dlc,data"
TRACTORHACKING_HEADER = ",time,pgn,priority,source,destination,data,description"
_FD_LENGTHS = frozenset((12, 16, 20, 24, 32, 48, 64))


class _Bad(Exception):
    pass


def _flag(tok: str) -> bool:
    if tok == "1":
        return True
    if tok == "0":
        return False
    raise _Bad(f"bad flag {tok[:8]!r}")


def _python_can_row(line: str):
    parts = line.split(",")
    if len(parts) != 7:
        raise _Bad(f"{len(parts)} fields, expected 7")
    ts_t, id_t, ext_t, rtr_t, err_t, dlc_t, data_t = parts
    ts = float(ts_t)
    cid = parse_uint(id_t[2:] if id_t[:2] in ("0x", "0X") else id_t, 16)
    ext, rtr, err = _flag(ext_t), _flag(rtr_t), _flag(err_t)
    dlc = parse_uint(dlc_t, 10)
    try:
        data = binascii.a2b_base64(data_t.strip().encode("ascii"), strict_mode=True) \
            if data_t.strip() else b""
    except (binascii.Error, UnicodeEncodeError):
        raise _Bad("bad base64 data") from None
    if cid < 0 or cid > (0x1FFFFFFF if ext else 0x7FF):
        raise _Bad("identifier out of range")
    flags = (FLAG_EXTENDED if ext else 0) | (FLAG_ERROR if err else 0)
    if rtr:
        if not 0 <= dlc <= 8:
            raise _Bad("bad remote frame length")
        return ts, cid, flags | FLAG_REMOTE, b"", dlc
    if len(data) > 8:
        if len(data) not in _FD_LENGTHS:
            raise _Bad("more than 8 data bytes and not a CAN FD length")
        flags |= FLAG_FD
    return ts, cid, flags, data, len(data)


def _tractorhacking_row(line: str):
    parts = line.split(",", 7)
    if len(parts) < 7:
        raise _Bad(f"{len(parts)} fields, expected 8")
    t_ms = float(parts[1])
    pgn, prio, sa, da = (parse_uint(x, 10) for x in parts[2:6])
    if not (0 <= pgn <= 0x3FFFF and 0 <= prio <= 7 and 0 <= sa <= 255 and 0 <= da <= 255):
        raise _Bad("field out of range")
    toks = parts[6].split()
    if len(toks) > 8:
        raise _Bad("more than 8 data bytes for classic CAN")
    if any(len(t) != 2 for t in toks):
        raise _Bad("bad hex in data")
    data = bytes(parse_uint(t, 16) for t in toks)
    pf = (pgn >> 8) & 0xFF
    if pf < 240:
        if pgn & 0xFF:
            raise _Bad("PDU1 PGN with a non-zero PS byte")
        pgn |= da
    elif da != 255:
        raise _Bad("PDU2 PGN with a destination other than 255")
    cid = (prio << 26) | (pgn << 8) | sa
    return t_ms / 1000.0, cid, FLAG_EXTENDED, data, len(data)


def read_csv(path, *, chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> Iterator[FrameChunk]:
    """Stream a python-can or TractorHacking CSV log (plain or gzip) as FrameChunks."""
    f = open_text(path)
    b = ChunkBuilder()
    parse = None
    line_no = 0
    try:
        for raw in text_lines(f, b):
            line_no += 1
            if raw is LONG_LINE and parse is not None:
                b.bad(line_no, LONG_LINE_REASON)
                if b.records >= chunk_frames:
                    yield b.flush()
                continue
            line = raw.strip()
            if not line:
                continue
            if parse is None:
                head = line.replace(" ", "")
                if head.lower().startswith(PYTHON_CAN_HEADER):
                    parse = _python_can_row
                elif head.startswith(TRACTORHACKING_HEADER.replace(" ", "")[:40]):
                    parse = _tractorhacking_row
                else:
                    raise LogFormatError(
                        "CSV without a known header row (python-can: "
                        f"{PYTHON_CAN_HEADER!r}; TractorHacking: {TRACTORHACKING_HEADER!r})",
                        path)
                continue
            try:
                ts, cid, flags, data, dlc = parse(line)
            except (_Bad, ValueError, IndexError) as exc:
                b.bad(line_no, f"CSV row: {exc}")
            else:
                problem = time_problem(ts)
                if problem is not None:
                    b.bad(line_no, f"CSV row: {problem}")
                else:
                    b.add(ts, cid, flags, data, -1, dlc)
            if b.records >= chunk_frames:
                yield b.flush()
    finally:
        f.close()
    yield b.flush()


def write_csv(path, chunks: Iterable[FrameChunk]) -> int:
    """Write chunks in python-can's CSV layout (its CSVWriter); returns frames written."""
    import can  # deferred: python-can (optional, heavy) only where its writers are used

    return write_with_python_can(can.CSVWriter, path, chunks)
