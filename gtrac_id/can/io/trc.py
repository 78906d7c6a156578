"""PEAK PCAN-View / PCAN-Basic trace files (.trc), versions 1.0, 1.1, 1.2, 1.3, 2.0, 2.1.

Line shapes (after the ``;`` header lines)::

    1.0   1)   1841 0001 8 00 00 00 00 00 00 00 00
    1.1   1)   48.6  Rx  09F11201  8  FF 50 7A FF 7F FF 7F FD
    1.2   1)   48.6  1  Rx  09F11201  8  FF ...
    1.3   1)   48.6  1  Rx  09F11201  -  8  FF ...
    2.x   columns from ``;$COLUMNS=`` (N,O,T,B,I,d,R,L/l,D); default N,O,T,I,d,l,D

The 1.x layout is recognised per line from where the type token (Rx/Tx/...) sits, so
a file without ``$FILEVERSION`` still reads.  ``RTR`` in the data position is a remote
frame.  An identifier of more than 4 hex digits is 29-bit (as python-can reads it).

Accounting.  ``;`` lines and blank lines are header, not records.  Event lines are
not records either: 1.x ``Warng`` lines, a 1.0 bus-information line (ID FFFFFFFF), 2.x
``ST`` (status), ``EC`` (error counter) and ``EV`` (event) lines.  Records are the
frame lines (1.x Rx/Tx, 2.x DT/FD/FB/FE/BI/RR) and error frames (1.x ``Error``, 2.x
``ER``, flagged FLAG_ERROR); a record that does not parse (bad hex, fewer bytes than
its length, more than 8 bytes for classic CAN) is malformed, and so is one whose time
offset is not finite (``nan``, ``inf``, ``1e400``) or beyond years 1..9999 in seconds
(:func:`gtrac_id.can.io._common.time_problem`).  A line longer than
:data:`gtrac_id.can.io._common.MAX_RECORD_BYTES` is one malformed record, whatever it holds
(a ``;`` line too).

How a .trc clock is read.  ``timestamp_s`` is the ``Time Offset`` column (ms) / 1000:
**seconds from the start of the trace, not epoch seconds**.  ``$STARTTIME`` is an OLE
date (days since 1899-12-30) in the *local* time of the recording PC with no zone
(the canboat sample's start is CEST), so adding it would shift the epoch by the
unknown UTC offset; :func:`trc_header` returns it, naive, for whoever knows the zone.
For 1.0 files (no start time) the offset is all there is anyway.
"""

from __future__ import annotations

from datetime import datetime, timedelta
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

__all__ = ["read_trc", "write_trc", "trc_header"]

_TYPES1 = {"Rx": 0, "Tx": 0, "Error": FLAG_ERROR}
_EVENTS1 = {"Warng", "Warn", "Warning"}
_TYPES2 = {"DT": 0, "FD": FLAG_FD, "FB": FLAG_FD, "FE": FLAG_FD, "BI": FLAG_FD,
           "RR": FLAG_REMOTE, "ER": FLAG_ERROR}
_EVENTS2 = {"ST", "EC", "EV"}
_DLC2LEN = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


class _Bad(Exception):
    pass


def trc_header(path) -> dict:
    """The ``;$`` keys of a .trc header: version, start time (naive local), columns."""
    out: dict = {"version": None, "start_local": None, "starttime_ole": None, "columns": None}
    f = open_text(path)
    try:
        for raw in f:
            line = raw.strip()
            if not line:
                continue
            if not line.startswith(";"):
                break
            key, _, value = line[1:].partition("=")
            key = key.strip().upper()
            if key == "$FILEVERSION":
                out["version"] = value.strip()
            elif key == "$STARTTIME":
                try:
                    days = float(value)
                    out["starttime_ole"] = days
                    out["start_local"] = datetime(1899, 12, 30) + timedelta(days=days)
                except ValueError:
                    pass
            elif key == "$COLUMNS":
                out["columns"] = [c.strip() for c in value.split(",")]
    finally:
        f.close()
    return out


def _hexid(tok: str) -> tuple[int, int]:
    try:
        v = parse_uint(tok, 16)
    except ValueError:
        raise _Bad(f"bad identifier {tok[:12]!r}") from None
    if len(tok) > 4:
        if v > 0x1FFFFFFF:
            raise _Bad("identifier out of range")
        return v, FLAG_EXTENDED
    if v > 0x7FF:
        raise _Bad("11-bit identifier out of range")
    return v, 0


def _bytes(toks: list[str], n: int) -> bytes:
    if len(toks) < n:
        raise _Bad(f"{len(toks)} data bytes for a length of {n}")
    try:
        out = bytes(parse_uint(t, 16) for t in toks[:n])
    except ValueError:
        raise _Bad("bad hex in data") from None
    if any(len(t) > 2 for t in toks[:n]):
        raise _Bad("bad hex in data")
    return out


def _parse_v1(toks: list[str]):
    """-> None (event) or (ts, bus, can_id, flags, data, dlc)."""
    if len(toks) < 3:
        raise _Bad("too few fields")
    ts = float(toks[1]) / 1000.0
    bus = None
    if toks[2] in _TYPES1 or toks[2] in _EVENTS1:
        t, i = toks[2], 3
    elif len(toks) > 3 and (toks[3] in _TYPES1 or toks[3] in _EVENTS1):
        bus, t, i = toks[2], toks[3], 4
    else:  # 1.0: no type column
        t, i = "Rx", 2
    if t in _EVENTS1:
        return None
    flags = _TYPES1[t]
    if len(toks) <= i + 1:
        if flags & FLAG_ERROR and len(toks) > i:
            return ts, bus, 0, FLAG_ERROR, b"", 0
        raise _Bad("too few fields")
    id_tok = toks[i]
    if i == 2 and id_tok.upper() == "FFFFFFFF":
        return None  # 1.0 bus information line
    if flags & FLAG_ERROR:
        try:
            cid = parse_uint(id_tok, 16) & 0x1FFFFFFF
        except ValueError:
            cid = 0
        return ts, bus, cid, FLAG_ERROR, b"", 0
    cid, ext = _hexid(id_tok)
    j = i + 1
    if toks[j] == "-":  # 1.3 reserved column
        j += 1
    try:
        dlc = parse_uint(toks[j], 10)
    except (ValueError, IndexError):
        raise _Bad("bad data length") from None
    if len(toks) > j + 1 and toks[j + 1] == "RTR":
        return ts, bus, cid, ext | FLAG_REMOTE, b"", min(dlc, 8)
    if dlc > 8 or dlc < 0:
        raise _Bad("more than 8 data bytes for classic CAN")
    return ts, bus, cid, ext, _bytes(toks[j + 1:], dlc), dlc


class _V2:
    def __init__(self, columns: list[str]) -> None:
        self.col = {c: i for i, c in enumerate(columns)}
        for need in ("O", "T", "I"):
            if need not in self.col:
                raise _Bad(f"$COLUMNS lacks {need}")
        self.d = self.col.get("D", len(columns))

    def parse(self, toks: list[str]):
        c = self.col
        t = toks[c["T"]]
        if t in _EVENTS2:
            return None
        if t not in _TYPES2:
            raise _Bad(f"unknown message type {t[:8]!r}")
        flags = _TYPES2[t]
        ts = float(toks[c["O"]]) / 1000.0
        bus = toks[c["B"]] if "B" in c else None
        if flags & FLAG_ERROR:
            try:
                cid = parse_uint(toks[c["I"]], 16) & 0x1FFFFFFF
            except (ValueError, IndexError):
                cid = 0
            return ts, bus, cid, FLAG_ERROR, b"", 0
        cid, ext = _hexid(toks[c["I"]])
        flags |= ext
        if "l" in c:
            length = parse_uint(toks[c["l"]], 10)
        elif "L" in c:
            code = parse_uint(toks[c["L"]], 10)
            if not 0 <= code <= 15:
                raise _Bad("bad DLC")
            length = _DLC2LEN[code] if flags & FLAG_FD else min(code, 8)
            if code > 8 and not flags & FLAG_FD:
                raise _Bad("more than 8 data bytes for classic CAN")
        else:
            raise _Bad("no length column")
        if flags & FLAG_REMOTE:
            return ts, bus, cid, flags, b"", min(length, 8)
        if length > (64 if flags & FLAG_FD else 8) or length < 0:
            raise _Bad("more than 8 data bytes for classic CAN"
                       if not flags & FLAG_FD else "more than 64 data bytes")
        return ts, bus, cid, flags, _bytes(toks[self.d:], length), length


def read_trc(path, *, chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> Iterator[FrameChunk]:
    """Stream a PEAK .trc log (plain or gzip) as FrameChunks."""
    f = open_text(path)
    b = ChunkBuilder()
    get = b.channels.get
    v2: _V2 | None = None
    version = None
    columns = None
    line_no = 0
    try:
        for raw in text_lines(f, b):
            line_no += 1
            if raw is LONG_LINE:
                b.bad(line_no, LONG_LINE_REASON)
                if b.records >= chunk_frames:
                    yield b.flush()
                continue
            line = raw.strip()
            if not line:
                continue
            if line[0] == ";":
                key, _, value = line[1:].partition("=")
                key = key.strip().upper()
                if key == "$FILEVERSION":
                    version = value.strip()
                elif key == "$COLUMNS":
                    columns = [x.strip() for x in value.split(",")]
                continue
            toks = line.split()
            try:
                if version and version.startswith("2"):
                    if v2 is None:
                        v2 = _V2(columns or ["N", "O", "T", "I", "d", "l", "D"])
                    r = v2.parse(toks)
                else:
                    if not toks[0].endswith(")"):
                        raise _Bad("no message number")
                    r = _parse_v1(toks)
            except (_Bad, ValueError, IndexError) as exc:
                b.bad(line_no, f"TRC line: {exc}")
            else:
                if r is not None:
                    ts, bus, cid, flags, data, dlc = r
                    problem = time_problem(ts)
                    if problem is not None:
                        b.bad(line_no, f"TRC line: {problem}")
                    else:
                        b.add(ts, cid, flags, data, get(bus) if bus else -1, dlc)
            if b.records >= chunk_frames:
                yield b.flush()
    finally:
        f.close()
    yield b.flush()


def write_trc(path, chunks: Iterable[FrameChunk]) -> int:
    """Write chunks as TRC 2.1 with python-can's TRCWriter; returns frames written.

    python-can's writer does not implement error, remote and CAN FD frames, so they
    are left out (and not counted).
    """
    import can  # deferred: python-can (optional, heavy) only where its writers are used

    skip = FLAG_ERROR | FLAG_REMOTE | FLAG_FD

    def classic():
        for c in chunks:
            keep = (c.flags & skip) == 0
            yield c if keep.all() else c.select(keep)

    return write_with_python_can(can.TRCWriter, path, classic())
