"""Vector BLF (binary logging format), parsed with numpy + zlib.

Layout (as python-can and Toby Lorenz' vector_blf read it): a file header
(``LOGG``, header size, ..., start time as a SYSTEMTIME), then top-level objects,
each ``LOBJ`` + header size, header version, object size, object type.  Top-level
LOG_CONTAINER objects (10) hold zlib-compressed (or stored) runs of inner objects;
inner objects may straddle containers.  Inner objects read here: CAN_MESSAGE (1),
CAN_MESSAGE2 (86), CAN_ERROR_EXT (73), CAN_FD_MESSAGE (100), CAN_FD_MESSAGE_64 (101).

Records: each of those inner CAN objects is one record (a frame; malformed when its
object is too short for its fields, or when its time, start plus a 64-bit offset, lies
past year 9999).  Other object types (markers, text, statistics,
LIN, ...) are not records and are skipped, as python-can skips them; so are
top-level objects that are not containers.

Time: ``timestamp_s`` = object timestamp x 1e-5 s when the object header's flags
are 1 (TIME_TEN_MICS), else x 1e-9 s, plus the file header's start time read as UTC
(exactly python-can's BLFReader arithmetic, so the values are equal).

Channels are named by the BLF channel number as stored (``"1"`` for the first bus;
python-can's ``Message.channel`` is that minus one).

Speed: the decompressed bytes of several containers are parsed at once: object
starts are all ``LOBJ`` signatures that chain by object size, and the fields of all
CAN_MESSAGE / CAN_ERROR_EXT objects are gathered with numpy; only CAN FD objects go
through a small struct loop.  A damaged file (bad signature, truncated object, zlib error) yields
the frames before the damage and sets ``stopped`` on the last chunk.

Bounded work: a container inflates in pieces of at most 1 MiB, each parsed as it
comes, so memory never holds a container whole.  Reading stops (``stopped``, one line;
the frames before are kept) at an object, top-level or inner, longer than
:data:`BLF_MAX_CONTAINER_BYTES`, at a container that inflates to more than that, and
once the containers together inflate to more than
:data:`gtrac_id.can.io._common.MAX_INFLATE_RATIO` times their compressed bytes (past
:data:`gtrac_id.can.io._common.INFLATE_RATIO_FLOOR_BYTES`): a decompression bomb.
"""

from __future__ import annotations

import struct
import zlib
from datetime import datetime, timezone
from typing import Iterable, Iterator

import numpy as np

from gtrac_id.can.frames import (
    DEFAULT_CHUNK_FRAMES,
    FLAG_ERROR,
    FLAG_EXTENDED,
    FLAG_FD,
    FLAG_REMOTE,
    FrameChunk,
    concat_chunks,
)
from gtrac_id.can.io._common import (
    MAX_EXAMPLES,
    TIME_MAX_S,
    ChannelTable,
    InflateBudget,
    open_binary,
    times_valid,
    write_with_python_can,
)

__all__ = ["BLF_MAX_CONTAINER_BYTES", "read_blf", "write_blf", "blf_start_time"]

_FILE_HEADER = struct.Struct("<4sLBBBBBBBBQQLL8H8H")
_OBJ_BASE = struct.Struct("<4sHHLL")
_CONTAINER = struct.Struct("<H6xL4x")
_CAN_FD = struct.Struct("<HBBLLBBB5x64s")
_CAN_FD64 = struct.Struct("<BBBBLLLLLLLHBBL")
_U32 = struct.Struct("<L")

LOG_CONTAINER = 10
CAN_MESSAGE = 1
CAN_ERROR_EXT = 73
CAN_MESSAGE2 = 86
CAN_FD_MESSAGE = 100
CAN_FD_MESSAGE_64 = 101
_CAN_TYPES = frozenset((CAN_MESSAGE, CAN_ERROR_EXT, CAN_MESSAGE2, CAN_FD_MESSAGE,
                        CAN_FD_MESSAGE_64))
_DLC2LEN = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_CAN_TYPE_ARR = np.array(sorted(_CAN_TYPES), np.uint32)
_LOBJ = int.from_bytes(b"LOBJ", "little")
_BATCH = 4 << 20  # decompressed bytes parsed per numpy pass

#: The most bytes a LOG_CONTAINER may inflate to, and the longest object (a top-level
#: object, its 16-byte base header counted, or an object inside the containers), bytes:
#: 16 MiB.  Writers fill containers of 128 KiB (python-can's ``max_container_size``,
#: Vector's 0x20000) and CAN objects are 48-100 bytes, so that is 128 times a real
#: container; it bounds what one container or one object costs in memory (the parser
#: holds at most one unfinished object plus a :data:`_BATCH` of inflated bytes).
BLF_MAX_CONTAINER_BYTES = 16 << 20

_INFLATE_PIECE = 1 << 20  # inflated bytes handed to the parser at a time
_FEED_BYTES = 1 << 16  # compressed bytes given to zlib at a time
_DLC_MASK = np.array([(1 << (8 * i)) - 1 for i in range(8)] + [2**64 - 1], np.uint64)


class _Damaged(Exception):
    pass


class _DamagedAfter(_Damaged):
    """Damage after some good objects: ``objs`` are their starts."""

    def __init__(self, objs, message: str) -> None:
        super().__init__(message)
        self.objs = objs


def blf_start_time(systemtime) -> float:
    """SYSTEMTIME (year, month, weekday, day, h, m, s, ms) -> epoch seconds (UTC)."""
    try:
        return datetime(systemtime[0], systemtime[1], systemtime[3], systemtime[4],
                        systemtime[5], systemtime[6], systemtime[7] * 1000,
                        tzinfo=timezone.utc).timestamp()
    except ValueError:
        return 0.0


def _view(buf: np.ndarray, dtype: str, offset: int, count: int, stride: int) -> np.ndarray:
    return np.ndarray((count,), np.dtype(dtype), buffer=buf, offset=offset, strides=(stride,))


class _Reader:
    def __init__(self, f, path, chunk_frames: int) -> None:
        self.f = f
        self.path = path
        self.chunk_frames = max(1, int(chunk_frames))
        self.channels = ChannelTable()
        self.segments: list[FrameChunk] = []
        self.n_pending = 0
        self.start = 0.0
        self.stopped: str | None = None
        self.file_pos = 0
        self.budget = InflateBudget("the BLF file's container data")

    # -- output -------------------------------------------------------------
    def _emit(self, final: bool = False) -> Iterator[FrameChunk]:
        if not self.segments and not final:
            return
        chunk = concat_chunks(self.segments) if len(self.segments) != 1 else self.segments[0]
        chunk.channels = self.channels.tuple if not chunk.channels else chunk.channels
        self.segments = []
        self.n_pending = 0
        step = self.chunk_frames
        n = len(chunk)
        extra_bad = chunk.malformed
        examples = chunk.malformed_examples  # (the loop clears the chunk's own when it is one piece)
        pieces = []
        for a in range(0, max(n, 1), step):
            piece = chunk if n <= step else _slice(chunk, a, min(n, a + step))
            piece.records = len(piece)
            piece.malformed = 0
            piece.malformed_examples = []
            pieces.append(piece)
        pieces[0].records += extra_bad
        pieces[0].malformed = extra_bad
        pieces[0].malformed_examples = examples
        if final:
            pieces[-1].stopped = self.stopped
        yield from pieces

    # -- file level ---------------------------------------------------------
    def chunks(self) -> Iterator[FrameChunk]:
        head = self.f.read(_FILE_HEADER.size)
        if len(head) < _FILE_HEADER.size or head[:4] != b"LOGG":
            self.stopped = "stopped at byte 0: no complete BLF file header"
            yield from self._emit(final=True)
            return
        h = _FILE_HEADER.unpack(head)
        self.start = blf_start_time(h[14:22])
        rest = h[1] - _FILE_HEADER.size
        if rest > 0:
            skipped = self.f.read(rest)
            if len(skipped) < rest:
                self.stopped = f"stopped at byte {len(head) + len(skipped)}: truncated file header"
                yield from self._emit(final=True)
                return
        self.file_pos = max(h[1], _FILE_HEADER.size)
        tail = b""
        pending: list[bytes] = []
        pending_len = 0
        self._dead = False
        for data in self._containers():
            if self._dead:
                break
            pending.append(data)
            pending_len += len(data)
            if pending_len >= _BATCH:
                tail = self._parse(tail, pending)
                pending, pending_len = [], 0
                if self.n_pending >= self.chunk_frames:
                    yield from self._emit()
        if pending and not self._dead:
            tail = self._parse(tail, pending)
        yield from self._emit(final=True)

    def _containers(self) -> Iterator[bytes]:
        f = self.f
        while True:
            pos = self.file_pos
            base = f.read(16)
            if not base:
                return
            if len(base) < 16:
                self.stopped = f"stopped at byte {pos}: truncated object header"
                return
            sig, _, _, size, otype = _OBJ_BASE.unpack(base)
            if sig != b"LOBJ":
                # tolerate a few padding bytes, as the inner parser does
                more = base + f.read(8)
                j = more.find(b"LOBJ", 1, 12)
                if j < 0 or len(more) < j + 16:
                    self.stopped = f"stopped at byte {pos}: no object signature"
                    return
                extra = f.read(j)
                base = (more + extra)[j: j + 16]
                pos += j
                self.file_pos = pos
                sig, _, _, size, otype = _OBJ_BASE.unpack(base)
                rest = (more + extra)[j + 16:]
            else:
                rest = b""
            if size < 16:
                self.stopped = f"stopped at byte {pos}: bad object size {size}"
                return
            if size > BLF_MAX_CONTAINER_BYTES:
                self.stopped = (f"stopped at byte {pos}: an object of {size} bytes, over the "
                                f"{BLF_MAX_CONTAINER_BYTES >> 20} MiB an object may hold")
                return
            body = rest + f.read(size - 16 - len(rest))
            truncated = len(body) < size - 16
            pad = size % 4  # python-can's reader skips obj_size % 4 bytes
            if pad and not truncated:
                f.read(pad)
            self.file_pos = pos + size + pad
            if otype == LOG_CONTAINER:
                if len(body) < _CONTAINER.size:
                    self.stopped = f"stopped at byte {pos}: truncated container"
                    return
                method, _ = _CONTAINER.unpack_from(body)
                payload = memoryview(body)[_CONTAINER.size:]
                if method == 0:
                    for a in range(0, len(payload), _INFLATE_PIECE):
                        yield bytes(payload[a: a + _INFLATE_PIECE])
                elif method == 2:
                    yield from self._inflate(payload, pos)
                    if self.stopped is not None:
                        return
                # unknown compression: skipped, as python-can does
            if truncated:
                self.stopped = f"stopped at byte {pos}: truncated object (file ends inside it)"
                return

    def _inflate(self, payload: memoryview, pos: int) -> Iterator[bytes]:
        """The inflated bytes of the compressed container at file byte ``pos``.

        Parameters
        ----------
        payload : memoryview
            The container's zlib stream, fed to zlib :data:`_FEED_BYTES` at a time (so no
            copy of it is made).
        pos : int
            The container's offset in the file, bytes (for the ``stopped`` line).

        Yields
        ------
        bytes
            Pieces of at most :data:`_INFLATE_PIECE` bytes, in order.  On a zlib error,
            past :data:`BLF_MAX_CONTAINER_BYTES` or past the whole file's ratio
            (:class:`~gtrac_id.can.io._common.InflateBudget`) ``stopped`` is set and the
            pieces end (the ratio's last piece is still given).
        """
        dec = zlib.decompressobj()
        fed = 0
        data = b""
        inflated = 0
        while True:
            if not data and fed < len(payload):
                data = payload[fed: fed + _FEED_BYTES]
                fed += len(data)
                self.budget.compressed += len(data)
            try:
                piece = dec.decompress(data, _INFLATE_PIECE)
            except zlib.error as exc:
                self.stopped = f"stopped at byte {pos}: zlib error in container ({exc})"
                return
            inflated += len(piece)
            if inflated > BLF_MAX_CONTAINER_BYTES:
                self.stopped = (f"stopped at byte {pos}: a container inflating to over "
                                f"{BLF_MAX_CONTAINER_BYTES >> 20} MiB (writers fill 128 KiB), "
                                "a decompression bomb rather than a log")
                return
            self.budget.inflated += len(piece)
            if piece:
                yield piece
            problem = self.budget.problem()
            if problem is not None:
                self.stopped = f"{problem} (the container at byte {pos})"
                return
            data = dec.unconsumed_tail
            if dec.eof or not (data or piece or fed < len(payload)):
                return  # the end, or a stream cut short: what it gave

    # -- inner objects ------------------------------------------------------
    def _parse(self, tail: bytes, pending: list[bytes]) -> bytes:
        data = b"".join([tail, *pending]) if tail else (
            pending[0] if len(pending) == 1 else b"".join(pending))
        try:
            pos = self._walk(data)
        except _Damaged as exc:
            objs = getattr(exc, "objs", None)
            if objs is not None and objs.shape[0]:
                buf = np.frombuffer(data, np.uint8)
                u32 = np.ndarray((len(data) - 3,), np.dtype("<u4"), buffer=buf, strides=(1,))
                self._decode(buf, u32, objs, data)
            self.stopped = f"stopped inside the container data: {exc}"
            self._dead = True
            return b""
        tail = data[pos:]
        sig = tail.find(b"LOBJ", 0, 8)  # the unfinished object (after up to 4 padding bytes)
        if sig >= 0 and len(tail) >= sig + 12:
            size = _U32.unpack_from(tail, sig + 8)[0]
            if size > BLF_MAX_CONTAINER_BYTES:
                self.stopped = (f"stopped inside the container data: an object of {size} bytes, "
                                f"over the {BLF_MAX_CONTAINER_BYTES >> 20} MiB an object may hold")
                self._dead = True
                return b""
        return tail

    def _walk(self, data: bytes) -> int:
        """Decode the complete objects of ``data``; return where the rest begins.

        Object starts are found at once: every ``LOBJ`` in the bytes is a candidate,
        and the candidates are accepted when they form the chain start + size (+ up to
        4 padding bytes) -> next start.  When a payload happens to hold ``LOBJ`` the
        chain is followed one object at a time instead.
        """
        n = len(data)
        if n < 16:
            return 0
        buf = np.frombuffer(data, np.uint8)
        u32 = np.ndarray((n - 3,), np.dtype("<u4"), buffer=buf, offset=0, strides=(1,))
        start = self._uniform(buf, u32, data)
        if start:
            if n - start < 16:
                return start
            if data.find(b"LOBJ", start, start + 8) < 0:
                if n - start < 8:
                    return start
                raise _Damaged(f"no object signature after the object at {start}")
        cand = np.flatnonzero(u32[start:] == _LOBJ)
        if start:
            cand += start
        cand = cand[cand + 16 <= n]
        if cand.shape[0] == 0 or cand[0] > start + 4:
            if n < 8:
                return 0
            raise _Damaged("no object signature where an object should start")
        sizes = u32[cand + 8].astype(np.int64)
        nxt = cand + sizes
        gap = cand[1:] - nxt[:-1]
        if (sizes >= 16).all() and ((gap >= 0) & (gap <= 4)).all():
            objs = cand
            complete = nxt <= n
            if not complete.all():
                k = int(np.argmin(complete))
                objs = objs[:k]
                rest = int(cand[k])
            else:
                rest = int(nxt[-1])
                if n - rest >= 8 and data.find(b"LOBJ", rest, rest + 8) < 0:
                    raise _Damaged(f"no object signature after the object at {int(cand[-1])}")
        else:
            objs, rest = self._chain(cand, sizes, n, start)
        if objs.shape[0]:
            self._decode(buf, u32, objs, data)
        return rest

    def _uniform(self, buf: np.ndarray, u32: np.ndarray, data: bytes) -> int:
        """Decode the leading run of equal-size objects (no padding) at a fixed stride.

        The usual BLF is one object type of one size after another: their starts are
        then 0, s, 2s, ... and the fields are strided views, no signature search and
        no gathers.  Returns where the run ends (0: no run).
        """
        n = len(data)
        if data[:4] != b"LOBJ":
            return 0
        s = int(u32[8])
        if s < 16 or s % 4 or n < 2 * s:
            return 0
        m = n // s
        sig = _view(buf, "<u4", 0, m, s)
        size = _view(buf, "<u4", 8, m, s)
        ok = (sig == _LOBJ) & (size == s)
        if not ok.all():
            m = int(np.argmin(ok))
            if m < 2:
                return 0
        self._decode(buf, u32, np.arange(m, dtype=np.int64) * s, data, stride=s)
        return m * s

    @staticmethod
    def _chain(cand: np.ndarray, sizes: np.ndarray, n: int,
               pos: int = 0) -> tuple[np.ndarray, int]:
        out = []
        cl = cand.tolist()
        sl = sizes.tolist()
        k = 0
        while True:
            if pos + 16 > n:
                return np.array(out, np.int64), pos
            while k < len(cl) and cl[k] < pos:
                k += 1
            if k == len(cl) or cl[k] > pos + 4:
                if pos + 8 > n:
                    return np.array(out, np.int64), pos
                if out:
                    # decode what came before the damage, then report it
                    raise _DamagedAfter(np.array(out, np.int64), "no object signature")
                raise _Damaged("no object signature")
            p, size = cl[k], sl[k]
            if size < 16:
                raise _DamagedAfter(np.array(out, np.int64), f"bad object size {size}")
            if p + size > n:
                return np.array(out, np.int64), p
            out.append(p)
            pos = p + size

    # One function on purpose: the decode's per-record loop (split, it would pay a Python call per
    # record or chunk, and its locals would become attribute lookups; benchmarks/decode.py times it).
    def _decode(self, buf: np.ndarray, u32: np.ndarray, objs: np.ndarray, data: bytes,
                stride: int = 0) -> None:
        n = buf.shape[0]
        if stride and self._decode_uniform(buf, objs.shape[0], stride):
            return
        hver = (u32[objs + 4] >> 16).astype(np.int64)
        otype = u32[objs + 12]
        keep = np.isin(otype, _CAN_TYPE_ARR) & ((hver == 1) | (hver == 2))
        if not keep.all():
            objs, hver, otype = objs[keep], hver[keep], otype[keep]
        m = objs.shape[0]
        if m == 0:
            return
        u64 = np.ndarray((n - 7,), np.dtype("<u8"), buffer=buf, offset=0, strides=(1,))
        u16 = np.ndarray((n - 1,), np.dtype("<u2"), buffer=buf, offset=0, strides=(1,))
        osize = u32[objs + 8].astype(np.int64)
        po = objs + np.where(hver == 1, 32, 40)
        room = objs + osize - po  # payload bytes inside the object
        hflags = u32[np.minimum(objs + 16, n - 4)]
        stamp = u64[np.minimum(objs + 24, n - 8)].astype(np.float64)
        ts = np.where(hflags == 1, stamp / 1e5, stamp / 1e9) + self.start
        valid = np.zeros(m, bool)
        ids = np.zeros(m, np.uint32)
        flags = np.zeros(m, np.uint8)
        dlc = np.zeros(m, np.uint8)
        ch = np.zeros(m, np.int64)
        data8 = np.zeros((m, 8), np.uint8)
        wide: dict[int, bytes] = {}
        # CAN_MESSAGE / CAN_MESSAGE2
        sel = np.flatnonzero(((otype == CAN_MESSAGE) | (otype == CAN_MESSAGE2)) & (room >= 16))
        if sel.shape[0]:
            q = po[sel]
            cid = u32[q + 4]
            rtr = (buf[q + 2] & 0x80) != 0
            ln = np.minimum(buf[q + 3], 8)
            ids[sel] = cid & 0x1FFFFFFF
            flags[sel] = (np.where(cid & 0x80000000, FLAG_EXTENDED, 0)
                          | np.where(rtr, FLAG_REMOTE, 0)).astype(np.uint8)
            dlc[sel] = ln
            ch[sel] = u16[q]
            data8[sel] = u64[q + 8].view(np.uint8).reshape(-1, 8)
            valid[sel] = True
        # CAN_ERROR_EXT
        sel = np.flatnonzero((otype == CAN_ERROR_EXT) & (room >= 32))
        if sel.shape[0]:
            q = po[sel]
            cid = u32[q + 16]
            ids[sel] = cid & 0x1FFFFFFF
            flags[sel] = (FLAG_ERROR | np.where(cid & 0x80000000, FLAG_EXTENDED, 0)).astype(np.uint8)
            dlc[sel] = np.minimum(buf[q + 10], 8)
            ch[sel] = u16[q]
            data8[sel] = u64[q + 24].view(np.uint8).reshape(-1, 8)
            valid[sel] = True
        # CAN FD objects: rare, one at a time
        for i in np.flatnonzero((otype == CAN_FD_MESSAGE) | (otype == CAN_FD_MESSAGE_64)).tolist():
            r = self._fd(data, int(objs[i]), int(po[i]), int(osize[i]), int(otype[i]))
            if r is None:
                continue
            ids[i], flags[i], body, dlc[i], ch[i] = r
            if len(body) > 8:
                wide[i] = body
            else:
                data8[i, : len(body)] = np.frombuffer(body, np.uint8)
            valid[i] = True
        data8[np.arange(8) >= np.minimum(dlc, 8)[:, None]] = 0
        if wide:
            data = np.zeros((m, 64), np.uint8)
            data[:, :8] = data8
            for i, body in wide.items():
                data[i, : len(body)] = np.frombuffer(body, np.uint8)
        else:
            data = data8
        # channels
        if m and (ch == ch[0]).all():
            chan = np.full(m, self.channels.get(str(int(ch[0]))), np.int16)
        else:
            uniq, inv = np.unique(ch, return_inverse=True)
            lut = np.array([self.channels.get(str(int(u))) for u in uniq], np.int16)
            chan = lut[inv.ravel()]
        late = valid & ~times_valid(ts)  # a 64-bit offset can reach past year 9999
        valid &= ~late
        bad = int(m - valid.sum())
        examples = []
        if bad:
            for i in np.flatnonzero(~valid)[:MAX_EXAMPLES].tolist():
                examples.append((int(objs[i]), "BLF object: timestamp out of range (years 1 to 9999)"
                                 if late[i] else f"BLF object type {int(otype[i])} too short"))
            ts, ids, flags, dlc, data, chan = (ts[valid], ids[valid], flags[valid],
                                               dlc[valid], data[valid], chan[valid])
        self.segments.append(FrameChunk(
            timestamp_s=ts, can_id=ids, flags=flags, dlc=dlc, data=data, channel=chan,
            channels=self.channels.tuple, records=m, malformed=bad,
            malformed_examples=examples))
        self.n_pending += m - bad

    def _decode_uniform(self, buf: np.ndarray, m: int, s: int) -> bool:
        """m CAN_MESSAGE(2) objects of size s at 0, s, 2s, ...: strided views only.

        Returns False (nothing done) unless every object has the same type, header
        version and time flags; the arithmetic is that of :meth:`_decode`.
        """
        hv = _view(buf, "<u2", 6, m, s)
        ot = _view(buf, "<u4", 12, m, s)
        hf = _view(buf, "<u4", 16, m, s)
        hver, otype, hflag = int(hv[0]), int(ot[0]), int(hf[0])
        if otype not in (CAN_MESSAGE, CAN_MESSAGE2) or hver not in (1, 2):
            return False
        po = 32 if hver == 1 else 40
        if s - po < 16 or not ((hv == hver).all() and (ot == otype).all()
                               and (hf == hflag).all()):
            return False
        stamp = _view(buf, "<u8", 24, m, s).astype(np.float64)
        ts = (stamp / 1e5 if hflag == 1 else stamp / 1e9) + self.start
        if not ts.max() <= TIME_MAX_S:
            return False  # _decode counts the objects past year 9999 as malformed
        cid = _view(buf, "<u4", po + 4, m, s)
        ids = cid & np.uint32(0x1FFFFFFF)
        ext = (cid >> np.uint32(31)).astype(np.uint8)  # FLAG_EXTENDED is 1
        rtr = _view(buf, "u1", po + 2, m, s) >> np.uint8(7)
        if rtr.any():
            flags = ext | (rtr * np.uint8(FLAG_REMOTE))
        else:
            flags = ext
        dlc = np.minimum(_view(buf, "u1", po + 3, m, s), 8)
        data = np.empty((m, 8), np.uint8)
        d64 = data.view("<u8").reshape(m)
        np.copyto(d64, _view(buf, "<u8", po + 8, m, s))
        if not (dlc == 8).all():
            d64 &= _DLC_MASK[dlc]
        ch = _view(buf, "<u2", po, m, s)
        c0 = int(ch[0])
        if (ch == c0).all():
            chan = np.full(m, self.channels.get(str(c0)), np.int16)
        else:
            uniq, inv = np.unique(ch, return_inverse=True)
            lut = np.array([self.channels.get(str(int(u))) for u in uniq], np.int16)
            chan = lut[inv.ravel()]
        self.segments.append(FrameChunk(
            timestamp_s=ts, can_id=ids, flags=flags, dlc=dlc, data=data, channel=chan,
            channels=self.channels.tuple, records=m, malformed=0))
        self.n_pending += m
        return True

    def _fd(self, data: bytes, pos: int, p: int, osize: int, otype: int):
        end = pos + osize
        hsize = struct.unpack_from("<H", data, pos + 4)[0]
        if otype == CAN_FD_MESSAGE:
            if p + _CAN_FD.size > end:
                return None
            ch, mfl, dlc, cid, _, _, fdf, valid, raw = _CAN_FD.unpack_from(data, p)
            flags = (FLAG_EXTENDED if cid & 0x80000000 else 0) | (FLAG_FD if fdf & 1 else 0)
            if mfl & 0x80:
                return cid & 0x1FFFFFFF, flags | FLAG_REMOTE, b"", min(_DLC2LEN[dlc & 15], 8), ch
            body = raw[: min(valid, 64)]
            if not fdf & 1:
                body = body[:8]
            return cid & 0x1FFFFFFF, flags, body, len(body), ch
        if p + _CAN_FD64.size > end:
            return None
        m = _CAN_FD64.unpack_from(data, p)
        ch, dlc, valid, cid, fdf, ext_off = m[0], m[1], m[2], m[4], m[6], m[13]
        flags = (FLAG_EXTENDED if cid & 0x80000000 else 0) | (FLAG_FD if fdf & 0x1000 else 0)
        if fdf & 0x10:
            return cid & 0x1FFFFFFF, flags | FLAG_REMOTE, b"", min(_DLC2LEN[dlc & 15], 8), ch
        valid = min(valid, 64)
        avail = (ext_off or osize) - hsize - _CAN_FD64.size
        q = p + _CAN_FD64.size
        body = data[q: q + max(0, min(valid, avail))].ljust(valid, b"\0")
        if not fdf & 0x1000:
            body = body[:8]
        return cid & 0x1FFFFFFF, flags, body, len(body), ch

def _slice(c: FrameChunk, a: int, e: int) -> FrameChunk:
    return FrameChunk(timestamp_s=c.timestamp_s[a:e], can_id=c.can_id[a:e],
                      flags=c.flags[a:e], dlc=c.dlc[a:e], data=c.data[a:e],
                      channel=c.channel[a:e], channels=c.channels)


def read_blf(path, *, chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> Iterator[FrameChunk]:
    """Stream a BLF log as FrameChunks of at most ``chunk_frames`` frames."""
    f = open_binary(path)
    try:
        yield from _Reader(f, path, chunk_frames).chunks()
    finally:
        f.close()


def write_blf(path, chunks: Iterable[FrameChunk]) -> int:
    """Write chunks as BLF with python-can's BLFWriter; returns frames written."""
    import can  # deferred: python-can (optional, heavy) only where its writers are used

    return write_with_python_can(can.BLFWriter, path, chunks)
