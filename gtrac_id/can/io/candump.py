"""candump logs (SocketCAN can-utils): ``candump -l`` / ``-L`` and looser variants.

Accepted record shapes (one per line, LF or CRLF)::

    (1502984866.421964) can0 09F112CC#FF725AFF7FFF7FFD     candump -l / -L
    (1502984866.421964) can0 09F112CC#FF725AFF7FFF7FFD R   with a direction token (R/T)
    (1502984866.421964) 09F112CC#FF725AFF7FFF7FFD          no interface
    (2026-12-14 01:25:31.123456) can0 123#11               candump -ta style (read as UTC)
    123#R  123#R5                                          remote frames (dlc = requested)
    20000080#0000000000000000                              error frame (CAN_ERR_FLAG)
    123##1112233                                           CAN FD: flags nibble, then data

Accounting.  Blank lines and lines whose first non-blank byte is ``#`` are not records.
Every other line is a record: a frame, or malformed when it does not parse (garbage,
bad hex, an odd number of data digits, more than 8 bytes for classic CAN, a CAN FD
length that is not a CAN FD length, an identifier out of range) or has no valid time:
no ``(timestamp)`` at all (``can0 123#11``, ``123#11``), a time that is not finite
(``inf``, ``nan``, ``1e400``), or one outside years 1..9999 UTC, in seconds or in the
``-ta`` form (:data:`gtrac_id.can.io._common.TIME_MIN_S`, ``TIME_MAX_S``).  So every
frame has a finite time.  Identifiers of 1-3
hex digits are 11-bit (at most 0x7FF), of 4-8 digits 29-bit; an 8-digit identifier
with bit 29 (0x20000000, CAN_ERR_FLAG) is an error frame (its ``can_id`` holds the
error class bits, ``flags`` = FLAG_ERROR).  A last line without a newline is read
like any other unless its payload is shorter than that of the previous frame with the
same identifier in the same chunk: then it is a "truncated last line" (malformed),
not a shorter frame.  A line longer than
:data:`gtrac_id.can.io._common.MAX_RECORD_BYTES` (64 KiB; its line end not counted) is one
malformed record whatever it holds (blanks or a comment too): it is passed over in one
pass, never held whole, in the compiled and numpy paths alike.

Speed: the file is read in blocks of a few MB into one reused buffer.  The lines of
the ``candump -l`` layout ``(ssssssssss.uuuuuu) IFACE IIIIIIII#<0..16 hex digits>``
come in runs of one width (the usual 8-byte frames); such a run is parsed where it
lies, line i at ``start + i * stride``, without searching for newlines, by the SWAR
kernels of :mod:`gtrac_id.can.io._candump_fast`.  A line that breaks a run (another
width, a comment, garbage) is taken alone and the next run starts after it; only a
block with many such lines is split at every newline and parsed as mixed lines.  Any
line the vectorised paths do not accept goes through :func:`parse_line`.  With the
compiled kernels (:mod:`gtrac_id.kernels`) a block is one C pass, same rule and hand-over.
"""

from __future__ import annotations

import bisect
import io
from typing import BinaryIO, Iterator
import gc
import mmap
import os

import numpy as np

from gtrac_id import kernels
from gtrac_id.can.frames import DEFAULT_CHUNK_FRAMES, FLAG_FD, FLAG_REMOTE, FrameChunk
from gtrac_id.can.io._candump_fast import (
    CLineScratch,
    RunBuffers,
    c_lines,
    iface_word,
    name_channels,
    parse_lines,
    parse_run,
)
from gtrac_id.can.io._candump_line import parse_line
from gtrac_id.can.io._common import (
    LONG_LINE_REASON,
    MAX_EXAMPLES,
    MAX_RECORD_BYTES,
    ChannelTable,
    GzipStream,
    open_binary,
    stream_problem,
)
from gtrac_id.can.io.candump_write import format_chunk, write_candump

__all__ = ["read_candump", "write_candump", "format_chunk", "parse_line",
           "DEFAULT_BLOCK_BYTES"]

#: Bytes read per block (the last line of a block is carried over to the next).
DEFAULT_BLOCK_BYTES = 1 << 20

_PAD = 96  # zero bytes after a block so that fixed-width windows never run off it
_MIN_RUN = 256  # a run starts only where this many lines have one width
_MAX_ROWS = 1 << 20  # lines per chunk buffer, whatever chunk_frames asks
_GATHER_RUN = 4096  # runs shorter than this are parsed together from gathered words
_C_ROWS = 65536  # lines per call of the compiled kernel (its scratch arrays' size)


def _release_pages(mm, start: int, end: int) -> int:
    """madvise(DONTNEED) the whole pages of ``mm`` in [start, end); return the new start."""
    advise = getattr(mm, "madvise", None)
    dontneed = getattr(mmap, "MADV_DONTNEED", None)
    if advise is None or dontneed is None:
        return start
    stop = (end // mmap.PAGESIZE) * mmap.PAGESIZE
    if stop > start:
        advise(dontneed, start, stop - start)
        return stop
    return start


def _close_map(mm) -> None:
    """Close a mapping whose views may still be alive in a reference cycle the garbage
    collector has not reached yet (Dask workers tune the collector): collect them first;
    if one is still held, the mapping closes when its last view goes."""
    try:
        mm.close()
    except BufferError:
        gc.collect()
        try:
            mm.close()
        except BufferError:
            pass


class _Reader:
    """Blocks of the file -> rows (one per line) in the chunk buffers -> FrameChunks.

    Blocks are small (so a block is still in cache when it is parsed); rows of
    successive blocks fill the buffers of one chunk of ``chunk_frames`` lines, which
    is emitted when full.
    """

    def __init__(self, f: BinaryIO, path, chunk_frames: int, block_bytes: int) -> None:
        self.f = f
        self.path = path
        self.cap = max(1, min(int(chunk_frames), _MAX_ROWS))
        self.block_bytes = max(16, int(block_bytes))
        self.channels = ChannelTable()
        self.prev: FrameChunk | None = None
        self.template: tuple[int, bytes] | None = None  # (iface length, iface bytes)
        self.stopped: str | None = None
        self.bufs: RunBuffers | None = None
        self.scratch: CLineScratch | None = None
        self.line0 = 0  # lines before row 0 of the chunk buffers
        self._new_chunk()

    def _new_chunk(self) -> None:
        self.out = _alloc(self.cap)
        self.frame = np.empty(self.cap, bool)  # row is a frame
        self.fill = 0
        self.records = 0
        self.malformed = 0
        self.examples: list[tuple[int, str]] = []
        self.wide: dict[int, bytes] = {}

    def _flush(self) -> FrameChunk:
        n = self.fill
        ts, ids, flags, dlc, chan, data8, _ = (x[:n] for x in self.out)
        is_frame = self.frame[:n]
        if self.wide:
            data = np.zeros((n, 64), np.uint8)
            data[:, :8] = data8
            for i, d in self.wide.items():
                data[i, : len(d)] = np.frombuffer(d, np.uint8)
        else:
            data = data8
        if not is_frame.all():
            ts, ids, flags, dlc, chan, data = (
                ts[is_frame], ids[is_frame], flags[is_frame], dlc[is_frame],
                chan[is_frame], data[is_frame])
        chunk = FrameChunk(
            timestamp_s=ts, can_id=ids, flags=flags, dlc=dlc, data=data, channel=chan,
            channels=self.channels.tuple, records=self.records, malformed=self.malformed,
            malformed_examples=self.examples,
        )
        if len(chunk):
            self.prev = chunk
        self.line0 += n
        self._new_chunk()
        return chunk

    # -- blocks ------------------------------------------------------------
    def _readinto(self, view: memoryview) -> int:
        if self.stopped:
            return 0
        got = 0
        try:
            while got < len(view):  # a gzip stream hands out pieces
                k = self.f.readinto(view[got:])
                if not k:
                    break
                got += k
        except (EOFError, OSError, ValueError) as exc:  # gzip: truncated, corrupt or a bomb
            self.stopped = stream_problem(exc)
        return got

    def _map(self):
        """The whole file mapped read-only (no copy into a buffer), or None."""
        try:
            fd = self.f.fileno()
            size = os.fstat(fd).st_size
            if size < 4 * _PAD or self.f.tell() != 0:
                return None
            mm = mmap.mmap(fd, size, flags=mmap.MAP_PRIVATE, prot=mmap.PROT_READ)
            if hasattr(mm, "madvise") and hasattr(mmap, "MADV_SEQUENTIAL"):
                mm.madvise(mmap.MADV_SEQUENTIAL)
            return mm
        # AttributeError: no MAP_PRIVATE/PROT_READ (Windows): read into the buffer instead
        except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
            return None

    # One function on purpose: the decode's per-record loop (split, it would pay a Python call per
    # record or chunk, and its locals would become attribute lookups; benchmarks/decode.py times it).
    def chunks(self) -> Iterator[FrameChunk]:
        bs = self.block_bytes
        buf = bytearray(bs + _PAD)
        carry = 0
        mm = None if isinstance(self.f, GzipStream) else self._map()
        if mm is not None:
            # blocks of the mapping, up to _PAD bytes before its end (windows past a
            # line's end stay inside it); the rest is copied into the buffer
            size = len(mm)
            arr = np.frombuffer(mm, np.uint8)
            p = 0
            limit = size - _PAD
            released = 0
            while p < limit:
                end = mm.rfind(b"\n", p, min(p + bs, limit)) + 1
                if end <= p:  # a line longer than a block: is it longer than a record?
                    end = mm.find(b"\n", p, min(p + MAX_RECORD_BYTES + 2, limit)) + 1
                    if end <= p:
                        if p + MAX_RECORD_BYTES + 2 >= limit:
                            break  # what is left is short: the buffer below takes it
                        # too long for a record: to its end, block by block, pages released
                        q, nl = p + MAX_RECORD_BYTES + 2, -1
                        while q < size and nl < 0:
                            nl = mm.find(b"\n", q, min(size, q + max(bs, 1 << 20)))
                            q = min(size, q + max(bs, 1 << 20))
                            released = _release_pages(mm, released, q)
                        yield from self._long_line()
                        p = size if nl < 0 else nl + 1
                        continue
                yield from self._block(mm, arr, end, False, p)
                p = end
                # Hand the pages already parsed back to the kernel, so that the resident
                # memory stays one block however long the file (a private read-only
                # mapping re-reads them from the file if they are touched again).
                released = _release_pages(mm, released, p)
            del arr
            rest = mm[p:]
            _close_map(mm)
            self.f.seek(0, 2)
            carry = len(rest)
            if len(buf) < carry + bs + _PAD:
                buf = bytearray(carry + bs + _PAD)
            buf[:carry] = rest
            end = buf.rfind(b"\n", 0, carry) + 1
            if end:
                buf[carry: carry + _PAD] = bytes(_PAD)
                yield from self._block(buf, np.frombuffer(buf, np.uint8), end, False)
                buf[: carry - end] = buf[end:carry]
                carry -= end
        while True:
            if len(buf) < carry + bs + _PAD:  # a line longer than a block: grow the buffer
                # (doubling, to at most a record, a block and the pad: carry <= a record + 1)
                grown = bytearray(max(carry + bs + _PAD, min(2 * len(buf), MAX_RECORD_BYTES + 2 + bs + _PAD)))
                grown[:carry] = buf[:carry]
                buf = grown
            got = self._readinto(memoryview(buf)[carry: carry + bs])
            if got == 0:
                break
            total = carry + got
            end = buf.rfind(b"\n", carry, total) + 1  # (the carried bytes hold no LF)
            if end == 0:
                carry = total
                if carry > MAX_RECORD_BYTES + 1:  # too long for a record, even with a CR
                    carry = yield from self._skip_long(buf, bs)
                    if carry < 0:  # the file ends inside it
                        carry = 0
                        break
                continue
            buf[total: total + _PAD] = bytes(_PAD)  # the zero pad after the block
            arr = np.frombuffer(buf, np.uint8)
            yield from self._block(buf, arr, end, False)
            del arr
            buf[: total - end] = buf[end:total]
            carry = total - end
        if carry:  # the last line has no newline
            tail = bytearray(buf[:carry])
            tail += b"\n"
            tail += bytes(_PAD)
            yield from self._block(tail, np.frombuffer(tail, np.uint8), carry + 1, True)
        if self.fill:
            yield self._flush()
        if self.stopped:
            yield FrameChunk(
                timestamp_s=np.empty(0, np.float64), can_id=np.empty(0, np.uint32),
                flags=np.empty(0, np.uint8), dlc=np.empty(0, np.uint8),
                data=np.empty((0, 8), np.uint8), channel=np.empty(0, np.int16),
                channels=self.channels.tuple, stopped=self.stopped)

    def _skip_long(self, buf: bytearray, bs: int):
        """Pass over the rest of a line longer than MAX_RECORD_BYTES (a generator; its
        value is the number of bytes after the line's LF, now at the start of ``buf``,
        or -1 when the stream ends inside the line).  One malformed row is added."""
        view = memoryview(buf)
        while True:
            got = self._readinto(view[:bs])
            nl = buf.find(b"\n", 0, got) if got else -1
            if got == 0 or nl >= 0:
                break
        del view
        yield from self._long_line()
        if got == 0:
            return -1
        rest = got - nl - 1
        buf[:rest] = buf[nl + 1: got]
        return rest

    def _long_line(self) -> Iterator[FrameChunk]:
        """One malformed row: a line longer than MAX_RECORD_BYTES, passed over unread."""
        if self.fill >= self.cap:
            yield self._flush()
        i = self.fill
        self.frame[i] = False
        self.records += 1
        self.malformed += 1
        if len(self.examples) < MAX_EXAMPLES:
            self.examples.append((self.line0 + i + 1, LONG_LINE_REASON))
        self.fill = i + 1

    def _block(self, buf, arr: np.ndarray, end: int, unterminated: bool,
               p: int = 0) -> Iterator[FrameChunk]:
        """The lines of bytes [p, end) of ``arr`` (``buf``: the same bytes, for find)."""
        if self.template is None:
            self.template = self._find_template(arr, p, end)
        ext = kernels.extension()
        if self.template is not None and ext is not None:
            yield from self._compiled(ext, arr, p, end, unterminated)
            return
        if self.template is not None and not unterminated:
            while p < end:
                if self.fill >= self.cap:
                    yield self._flush()
                p, status = self._runs(buf, arr, p, end)
                if status != "full":
                    break
        if p < end:
            yield from self._mixed(arr, p, end, unterminated)

    def _compiled(self, ext, arr: np.ndarray, p: int, end: int,
                  unterminated: bool) -> Iterator[FrameChunk]:
        """Lines of bytes [p, end) by the compiled kernel; refused ones by parse_line."""
        if self.scratch is None:
            self.scratch = CLineScratch(_C_ROWS)
        own = self.channels.get(self.template[1].decode("ascii"))
        while p < end:
            if self.fill >= self.cap:
                yield self._flush()
            f0 = self.fill
            p, f1, slow = c_lines(ext, arr, p, end, self.template, f0, min(self.cap, f0 + _C_ROWS),
                                  self.out, self.scratch, own, self.channels)
            self._rows_done(f0, f1, slow)
        if unterminated:
            self._truncated(self.fill - 1)

    def _mixed(self, arr: np.ndarray, start: int, end: int,
               unterminated: bool) -> Iterator[FrameChunk]:
        """Lines of any shape in bytes [start, end): split at every newline."""
        nl = np.flatnonzero(arr[start:end] == 10) + start
        n = nl.shape[0]
        starts = np.empty(n, np.int64)
        starts[0] = start
        starts[1:] = nl[:-1] + 1
        ends = nl.copy()
        nonempty = ends > starts
        cr = nonempty & (arr[np.maximum(ends - 1, 0)] == 13)
        ends -= cr
        g0 = 0
        while g0 < n:
            if self.fill >= self.cap:
                yield self._flush()
            f0 = self.fill
            g1 = min(n, g0 + self.cap - f0)
            s, e = starts[g0:g1], ends[g0:g1]
            f1 = f0 + g1 - g0
            ts, ids, flags, dlc, chan, data8, fast = (x[f0:f1] for x in self.out)
            fast[:] = False
            chan[:] = -1
            if self.template is not None:
                L = e - s
                self._full_width(arr, s, L, f0)
                parse_lines(arr, s, L, self.template, self.channels, fast, ts, ids,
                            flags, dlc, chan, data8)
            slow = {f0 + i: arr[s[i]:e[i]].tobytes() for i in np.flatnonzero(~fast).tolist()}
            self._rows_done(f0, f1, slow)
            if unterminated and g1 == n:
                self._truncated(f1 - 1)
            g0 = g1

    # -- runs of one width ----------------------------------------------------
    # One function on purpose: the decode's per-record loop (split, it would pay a Python call per
    # record or chunk, and its locals would become attribute lookups; benchmarks/decode.py times it).
    def _runs(self, buf, arr: np.ndarray, p0: int, end: int) -> tuple[int, str]:
        """Parse bytes [p0, end) as runs of fixed-width lines and single other lines.

        Returns (position, status): "done" at the end of the block, "full" when the
        chunk buffers are full, "mixed" when too many lines are irregular (the rest
        is for :meth:`_mixed`), "fallback" when a refused run line holds a newline
        (nothing was added: the caller parses from ``p0`` as mixed).
        """
        k, name = self.template
        P = 30 + k
        cap = self.cap
        out = self.out
        ts, ids, flags, dlc, chan, data8, fast = out
        if self.bufs is None:
            self.bufs = RunBuffers()
        runs: list[tuple[int, int, int, int, int]] = []  # (row0, start, stride, m, width)
        irr: dict[int, tuple[int, int]] = {}  # row -> (start, width)
        f0 = row = self.fill
        p = p0
        find = buf.find
        status = "done"
        early = cap >= 4 * _MIN_RUN
        # 1. segment: runs of one width (terminators checked at the stride), single lines
        while p < end:
            if row >= cap:
                status = "full"
                break
            if (len(irr) > 64 and len(irr) * 8 > row - f0) or (
                    len(runs) >= 8 and (row - f0) < _GATHER_RUN * len(runs)):
                status = "mixed"  # short runs: splitting at every newline is cheaper
                break
            nl = find(b"\n", p, end)
            L = nl - p
            W = L - 1 if L and buf[nl - 1] == 13 else L
            dd = W - P
            if 0 <= dd <= 16 and not dd & 1 and buf[p] == 0x28:
                st = L + 1
                m_lines = (end - p) // st
                m_max = min(m_lines, cap - row)
                if m_max < _MIN_RUN and early and m_lines >= _MIN_RUN and row > f0:
                    status = "full"  # flush a little early rather than parse lines singly
                    break
                m = _run_length(arr, p, st, W, L, m_max) if m_max >= _MIN_RUN else 0
                if m:
                    runs.append((row, p, st, m, W))
                    row += m
                    p += m * st
                    continue
            irr[row] = (p, W)
            row += 1
            p = nl + 1
        # 2. parse the runs, one kernel pass per width
        # (long runs: strided views, one pass each; short runs of one width: gathered
        # words, one pass for all of them)
        groups: dict[tuple[int, int], list[tuple[int, int, int, int, int]]] = {}
        for r in runs:
            key = (r[4], r[2]) if r[3] < _GATHER_RUN else (-r[0], 0)
            groups.setdefault(key, []).append(r)
        tmpl = iface_word(name)
        own = self.channels.get(name.decode("ascii"))
        known = len(self.channels.names)  # a fallback forgets the names its rows gave
        for group in groups.values():
            W, st = group[0][4], group[0][2]
            d, cr = (W - P) // 2, st == W + 2
            if len(group) == 1:
                r0, s0, _, m, _ = group[0]
                r1 = r0 + m
                got, _, names = parse_run(arr, s0, st, m, k, d, cr, tmpl, self.bufs,
                                          ts[r0:r1], ids[r0:r1], flags[r0:r1], dlc[r0:r1],
                                          data8[r0:r1], fast[r0:r1])
                assert got == m
                rows = None
            else:
                starts = np.concatenate([s0 + np.arange(m, dtype=np.int64) * st
                                         for _, s0, _, m, _ in group])
                rows = np.concatenate([np.arange(r0, r0 + m, dtype=np.int64)
                                       for r0, _, _, m, _ in group])
                M = starts.shape[0]
                c = _alloc(M)
                got, _, names = parse_run(arr, 0, st, M, k, d, cr, tmpl, self.bufs,
                                          *c[:4], c[5], c[6], starts=starts)
                at = 0
                for r0, _, _, m, _ in group:
                    for dst, src in zip((ts, ids, flags, dlc, data8, fast),
                                        (c[0], c[1], c[2], c[3], c[5], c[6])):
                        dst[r0: r0 + m] = src[at: at + m]
                    at += m
            for r0, _, _, m, _ in group:
                chan[r0: r0 + m] = own
            if names is not None:
                # names of the lines parsed only: a refused one's "name" is other bytes
                # (the compiled kernel's rule, so that both give one channel table)
                accepted = fast[group[0][0]: group[0][0] + names.shape[0]] if rows is None else fast[rows]
                other = np.flatnonzero((names != tmpl) & accepted)
                ci = name_channels(names[other], k, self.channels)
                at_rows = other + group[0][0] if rows is None else rows[other]
                chan[at_rows] = ci
                fast[at_rows[ci == -2]] = False
        if irr:
            self._irregular(arr, irr)
        # the lines the fast paths refused, as bytes
        slow: dict[int, bytes] = {}
        row0s = [r[0] for r in runs]
        for i in (np.flatnonzero(~fast[f0:row]) + f0).tolist():
            sp = irr.get(i)
            if sp is not None:
                slow[i] = arr[sp[0]: sp[0] + sp[1]].tobytes()
                continue
            r0, s0, st, _, W = runs[bisect.bisect_right(row0s, i) - 1]
            a = s0 + (i - r0) * st
            line = arr[a: a + W].tobytes()
            if b"\n" in line:
                self.channels.truncate(known)
                return p0, "fallback"  # really two lines or more: rows would not be lines
            slow[i] = line
        self._rows_done(f0, row, slow)
        return p, status

    def _full_width(self, arr, s: np.ndarray, L: np.ndarray, f0: int) -> None:
        """Mixed lines: those of the template with 8 data bytes through the run kernel
        (gathered words); their L is set to -1 so that parse_lines skips them."""
        k, name = self.template
        idx = np.flatnonzero(L == 46 + k)
        if idx.shape[0] < 1024:
            return
        if self.bufs is None:
            self.bufs = RunBuffers()
        tmpl = iface_word(name)
        c = _alloc(idx.shape[0])
        _, _, names = parse_run(arr, 0, 0, idx.shape[0], k, 8, False, tmpl, self.bufs,
                                *c[:4], c[5], c[6], starts=s[idx])
        ok = c[6]
        chan = np.full(idx.shape[0], self.channels.get(name.decode("ascii")), np.int16)
        if names is not None:
            other = np.flatnonzero((names != tmpl) & ok)  # the lines parsed only (see _runs)
            ci = name_channels(names[other], k, self.channels)
            chan[other] = ci
            ok[other[ci == -2]] = False
        ts, ids, flags, dlc, ch, data8, fast = self.out
        if ok.all():
            rows = f0 + idx
            ts[rows], ids[rows], flags[rows], dlc[rows] = c[0], c[1], c[2], c[3]
            ch[rows], data8[rows], fast[rows] = chan, c[5], True
            L[idx] = -1
            return
        sel = np.flatnonzero(ok)
        rows = f0 + idx[sel]
        ts[rows], ids[rows], flags[rows], dlc[rows] = c[0][sel], c[1][sel], c[2][sel], c[3][sel]
        ch[rows], data8[rows], fast[rows] = chan[sel], c[5][sel], True
        L[idx[sel]] = -1

    def _irregular(self, arr, irr: dict[int, tuple[int, int]]) -> None:
        """The single lines between runs: vectorised when there are many of them."""
        ts, ids, flags, dlc, chan, data8, fast = self.out
        rows = np.fromiter(irr.keys(), np.int64, len(irr))
        fast[rows] = False
        chan[rows] = -1
        if rows.shape[0] < 64:
            return
        sw = np.array(list(irr.values()), np.int64).reshape(-1, 2)
        c = _alloc(rows.shape[0])
        cts, cids, cflags, cdlc, cchan, cdata, cfast = c
        cfast[:] = False
        cchan[:] = -1
        parse_lines(arr, sw[:, 0], sw[:, 1], self.template, self.channels, cfast, cts, cids,
                    cflags, cdlc, cchan, cdata)
        sel = np.flatnonzero(cfast)
        r = rows[sel]
        ts[r], ids[r], flags[r], dlc[r] = cts[sel], cids[sel], cflags[sel], cdlc[sel]
        chan[r], data8[r], fast[r] = cchan[sel], cdata[sel], True

    @staticmethod
    def _find_template(arr, p, end) -> tuple[int, bytes] | None:
        head = arr[p: min(end, p + 8192)].tobytes()
        for line in head.split(b"\n")[:64]:
            if len(line) > 21 and line[0:1] == b"(" and line[18:20] == b") ":
                sp = line.find(b" ", 20)
                k = sp - 20
                name = line[20:sp]
                if 1 <= k <= 7 and all(32 < c < 127 and c not in b"()#" for c in name):
                    return k, name
        return None

    # -- rows -------------------------------------------------------------------
    def _rows_done(self, f0: int, f1: int, slow: dict[int, bytes]) -> None:
        """Rows [f0, f1) are in the buffers; ``slow`` (row -> line) go through parse_line."""
        ts, ids, flags, dlc, chan, data8, fast = self.out
        frame = self.frame
        frame[f0:f1] = fast[f0:f1]
        self.records += int(np.count_nonzero(fast[f0:f1]))
        for i in sorted(slow):
            line = slow[i]
            r = parse_line(line) if len(line) <= MAX_RECORD_BYTES else LONG_LINE_REASON
            if r is None:
                continue
            self.records += 1
            if isinstance(r, str):
                self.malformed += 1
                if len(self.examples) < MAX_EXAMPLES:
                    self.examples.append((self.line0 + i + 1, r))
                continue
            t, iface, cid, fl, data, dl = r
            ts[i] = t
            ids[i] = cid
            flags[i] = fl
            dlc[i] = len(data) if dl is None else dl
            chan[i] = self.channels.get(iface.decode("ascii", "replace")) if iface else -1
            data8[i] = 0
            if len(data) > 8:
                self.wide[i] = data
            else:
                data8[i, : len(data)] = np.frombuffer(data, np.uint8)
            frame[i] = True
        self.fill = f1

    def _truncated(self, i: int) -> None:
        """Row i holds the last line of a file without a final newline."""
        ts, ids, flags, dlc, chan, data8, fast = self.out
        if i < 0 or not self.frame[i] or flags[i] & FLAG_REMOTE:
            return
        if self._looks_truncated(ids, flags, dlc, self.frame, i):
            self.frame[i] = False
            self.wide.pop(i, None)
            self.malformed += 1
            if len(self.examples) < MAX_EXAMPLES:
                self.examples.append((self.line0 + i + 1, "truncated last line"))

    def _looks_truncated(self, ids, flags, dlc, is_frame, i) -> bool:
        cid, fl, d = int(ids[i]), int(flags[i]), int(dlc[i])
        if d >= 64 or (d >= 8 and not fl & FLAG_FD):
            return False
        same = np.flatnonzero(is_frame[:i] & (ids[:i] == cid) & (flags[:i] == fl))
        if same.size:
            return d < int(dlc[same[-1]])
        prev = self.prev
        if prev is not None:
            same = np.flatnonzero((prev.can_id == cid) & (prev.flags == fl))
            if same.size:
                return d < int(prev.dlc[same[-1]])
        return False


def _run_length(arr: np.ndarray, p: int, st: int, W: int, L: int, m_max: int) -> int:
    """How many lines from byte p have their terminator at the stride (at most m_max)."""
    m = 0
    step = 2048
    while m < m_max:
        e = min(m_max, m + step)
        a = p + m * st
        t = arr[a + L: a + (e - m) * st: st] == 10
        if L != W:
            t &= arr[a + W: a + (e - m) * st: st] == 13
        if not t.all():
            return m + int(np.argmin(t))
        m = e
        step *= 4
    return m


def _alloc(n: int):
    """Parse buffers of n rows: ts, ids, flags, dlc, chan, data8, fast."""
    return (np.empty(n, np.float64), np.empty(n, np.uint32), np.empty(n, np.uint8),
            np.empty(n, np.uint8), np.empty(n, np.int16), np.empty((n, 8), np.uint8),
            np.empty(n, bool))


def read_candump(path, *, chunk_frames: int = DEFAULT_CHUNK_FRAMES,
                 block_bytes: int = DEFAULT_BLOCK_BYTES) -> Iterator[FrameChunk]:
    """Stream a candump log (plain or gzip) as FrameChunks of at most ``chunk_frames``."""
    f = open_binary(path)
    try:
        yield from _Reader(f, path, chunk_frames, block_bytes).chunks()
    finally:
        f.close()
