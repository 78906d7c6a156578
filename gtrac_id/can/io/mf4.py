"""ASAM MDF 4 bus logging (.mf4), read with asammdf (imported here only: it is slow).

A gzip-compressed .mf4 is decompressed (as a stream) to a temporary file first,
because asammdf needs to seek.

Channel groups flagged as bus events with a CAN bus source are read, as python-can's
MF4Reader reads them: ``CAN_DataFrame`` (frames; EDL -> FLAG_FD), ``CAN_ErrorFrame``
(FLAG_ERROR) and ``CAN_RemoteFrame`` (FLAG_REMOTE, dlc = requested length).  Groups are
read ``chunk_frames`` records at a time and merged by timestamp (ties in group
order, as python-can's heapq merge), so memory stays flat.

Records are the bus-event records of those groups; one whose DataLength exceeds its
bytes or 8 for a classic frame, or whose time is not finite or past year 9999, is
malformed.  ``timestamp_s`` = record time + the
header start time (``header.start_time.timestamp()``, as python-can).  Channels are
named by BusChannel as stored (python-can's MF4Writer stores ``Message.channel``
unchanged).  A damaged file yields what asammdf can read and sets ``stopped``.
"""

from __future__ import annotations

import os
from typing import Iterable, Iterator
import gc
import shutil
import sys
import tempfile

import numpy as np

from gtrac_id.can.frames import (
    DEFAULT_CHUNK_FRAMES,
    FLAG_ERROR,
    FLAG_EXTENDED,
    FLAG_FD,
    FLAG_REMOTE,
    FrameChunk,
    concat_chunks,
    empty_chunk,
)
from gtrac_id.can.io._common import (
    GZIP_MAGIC,
    ChannelTable,
    check_path,
    open_binary,
    quiet,
    time_problem,
    times_valid,
    write_with_python_can,
)

__all__ = ["read_mf4", "write_mf4"]

_LOGGERS = ("asammdf", "can", "canmatrix")
_KINDS = {"CAN_DataFrame": 0, "CAN_ErrorFrame": FLAG_ERROR, "CAN_RemoteFrame": FLAG_REMOTE}


def _field(samples, names, name):
    return samples[name] if name in names else None


class _Group:
    def __init__(self, mdf, index: int, kind: str, start: float, channels: ChannelTable,
                 step: int) -> None:
        self.mdf, self.index, self.kind, self.start = mdf, index, kind, start
        self.channels = channels
        self.step = step
        self.total = int(mdf.groups[index].channel_group.cycles_nr)
        self.offset = 0

    # One function on purpose: the decode's per-record loop (split, it would pay a Python call per
    # record or chunk, and its locals would become attribute lookups; benchmarks/decode.py times it).
    def next_chunk(self) -> FrameChunk | None:
        if self.offset >= self.total:
            return None
        sig = self.mdf.get(self.kind, self.index, record_offset=self.offset,
                           record_count=self.step, raw=False)
        self.offset += self.step
        s = sig.samples
        n = len(s)
        if n == 0:
            self.offset = self.total
            return None
        names = s.dtype.names or ()
        k = self.kind
        ts = np.asarray(sig.timestamps, np.float64) + self.start
        cid = _field(s, names, f"{k}.ID")
        cid = np.zeros(n, np.uint32) if cid is None else (cid.astype(np.uint64) & 0x1FFFFFFF).astype(np.uint32)
        ide = _field(s, names, f"{k}.IDE")
        flags = np.full(n, _KINDS[k], np.uint8)
        if ide is not None:
            flags |= np.where(ide.astype(bool), FLAG_EXTENDED, 0).astype(np.uint8)
        edl = _field(s, names, f"{k}.EDL")
        if edl is not None:
            flags |= np.where(edl.astype(bool), FLAG_FD, 0).astype(np.uint8)
        bus = _field(s, names, f"{k}.BusChannel")
        if bus is None:
            chan = np.full(n, -1, np.int16)
        else:
            bus = bus.astype(np.int64)
            uniq, inv = np.unique(bus, return_inverse=True)
            lut = np.array([self.channels.get(str(int(u))) for u in uniq], np.int16)
            chan = lut[inv.ravel()]
        valid = np.ones(n, bool)
        if k == "CAN_RemoteFrame":
            dl = _field(s, names, f"{k}.DLC")
            dlc = np.zeros(n, np.uint8) if dl is None else np.minimum(dl, 8).astype(np.uint8)
            data = np.zeros((n, 8), np.uint8)
        else:
            length = _field(s, names, f"{k}.DataLength")
            raw = _field(s, names, f"{k}.DataBytes")
            if raw is None:
                raw = np.zeros((n, 0), np.uint8)
            if raw.dtype == object:
                rows = [bytes(x) for x in raw]
                width = max([8] + [len(x) for x in rows])
                arr = np.zeros((n, 64 if width > 8 else 8), np.uint8)
                for i, x in enumerate(rows):
                    arr[i, : min(len(x), 64)] = np.frombuffer(x[:64], np.uint8)
                avail = np.array([len(x) for x in rows], np.int64)
                raw = arr
            else:
                raw = np.asarray(raw, np.uint8).reshape(n, -1)
                avail = np.full(n, raw.shape[1], np.int64)
            length = avail if length is None else length.astype(np.int64)
            fd = (flags & FLAG_FD) != 0
            limit = np.where(fd, 64, 8)
            valid = (length <= avail) & (length <= limit) & (length >= 0)
            dlc = np.where(valid, length, 0).astype(np.uint8)
            width = 64 if bool(np.any(dlc > 8)) else 8
            data = np.zeros((n, width), np.uint8)
            w = min(width, raw.shape[1])
            data[:, :w] = raw[:, :w]
            data[np.arange(width) >= dlc[:, None]] = 0
        timed = times_valid(ts)  # a float64 time of the file may be NaN, inf or past 9999
        bad_time = valid & ~timed
        valid &= timed
        bad = int(n - valid.sum())
        chunk = FrameChunk(timestamp_s=ts, can_id=cid, flags=flags, dlc=dlc, data=data,
                           channel=chan, channels=self.channels.tuple, records=n,
                           malformed=bad)
        if bad:
            chunk.malformed_examples = [(int(self.offset - self.step + i),
                                         f"{k} record: " + (time_problem(float(ts[i])) if bad_time[i]
                                                            else "DataLength over its bytes"))
                                        for i in np.flatnonzero(~valid)[:5].tolist()]
            keep = chunk.select(valid)
            keep.records, keep.malformed = n, bad
            keep.malformed_examples = chunk.malformed_examples
            chunk = keep
        return chunk


def _groups(mdf, channels: ChannelTable, step: int) -> list[_Group]:
    from asammdf import Source  # deferred: asammdf (heavy) loads only for an MF4 file
    from asammdf.blocks.v4_constants import FLAG_CG_BUS_EVENT  # deferred: asammdf (heavy) loads only for an MF4 file

    start = mdf.header.start_time.timestamp()
    out = []
    for i, group in enumerate(mdf.groups):
        cg = group.channel_group
        if not cg.flags & FLAG_CG_BUS_EVENT or cg.cycles_nr == 0:
            continue
        src = cg.acq_source
        if src is None or not src.source_type & Source.SOURCE_BUS:
            continue
        if src.bus_type != Source.BUS_TYPE_CAN:
            continue
        names = [c.name for c in group.channels]
        for kind in _KINDS:
            if kind in names:
                out.append(_Group(mdf, i, kind, start, channels, step))
                break
    return out


def _cut(c: FrameChunk, k: int) -> tuple[FrameChunk, FrameChunk]:
    head = FrameChunk(timestamp_s=c.timestamp_s[:k], can_id=c.can_id[:k], flags=c.flags[:k],
                      dlc=c.dlc[:k], data=c.data[:k], channel=c.channel[:k],
                      channels=c.channels, records=k)
    tail = FrameChunk(timestamp_s=c.timestamp_s[k:], can_id=c.can_id[k:], flags=c.flags[k:],
                      dlc=c.dlc[k:], data=c.data[k:], channel=c.channel[k:],
                      channels=c.channels, records=len(c) - k)
    return head, tail


def _open(p):
    """MDF(p), or (None, reason); a half-built MDF object's noisy __del__ is muted."""
    with quiet(*_LOGGERS):
        from asammdf import MDF  # deferred: asammdf (heavy) loads only for an MF4 file

        hook = sys.unraisablehook
        sys.unraisablehook = lambda *_: None
        try:
            try:
                return MDF(str(p)), None
            except Exception as exc:  # noqa: BLE001 - asammdf raises many kinds
                problem = f"{type(exc).__name__}: {exc}"
                exc.__traceback__ = None
                del exc
            gc.collect()
            return None, problem
        finally:
            sys.unraisablehook = hook


def read_mf4(path, *, chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> Iterator[FrameChunk]:
    """Stream the CAN bus-logging groups of an MF4 file as FrameChunks."""
    p = check_path(path)
    step = max(1, int(chunk_frames))
    with open(p, "rb") as f:
        gz = f.read(2) == GZIP_MAGIC
    if gz:  # asammdf needs a seekable file: decompress as a stream to a temporary file

        tmp = tempfile.NamedTemporaryFile(suffix=".mf4", delete=False)  # noqa: SIM115
        try:
            src = open_binary(p)
            try:
                shutil.copyfileobj(src, tmp, 1 << 20)
            except (EOFError, OSError):
                pass  # a truncated stream: read what it gave
            finally:
                src.close()
            tmp.close()
            yield from read_mf4(tmp.name, chunk_frames=chunk_frames)
        finally:
            tmp.close()
            os.unlink(tmp.name)
        return
    mdf, problem = _open(p)
    if mdf is None:
        c = empty_chunk()
        c.stopped = f"stopped at byte 0: cannot parse MF4 ({problem})"
        yield c
        return
    try:
        yield from _merge(mdf, step)
    finally:
        with quiet(*_LOGGERS):
            try:
                mdf.close()
            except Exception:  # noqa: BLE001
                pass


def _merge(mdf, step: int) -> Iterator[FrameChunk]:
    channels = ChannelTable()
    stopped = None
    with quiet(*_LOGGERS):
        try:
            groups = _groups(mdf, channels, step)
        except Exception as exc:  # noqa: BLE001
            groups = []
            stopped = f"cannot read the MF4 channel groups ({type(exc).__name__}: {exc})"
    pending: list[FrameChunk | None] = [None] * len(groups)
    live = [True] * len(groups)
    bad_records = [0, 0, []]  # records, malformed, examples of the cycle
    while True:
        # refill
        for i, g in enumerate(groups):
            while live[i] and (pending[i] is None or len(pending[i]) == 0):
                with quiet(*_LOGGERS):
                    try:
                        c = g.next_chunk()
                    except Exception as exc:  # noqa: BLE001
                        c = None
                        stopped = (f"stopped in group {g.index} at record {g.offset}: "
                                   f"{type(exc).__name__}: {exc}")
                        for j in range(len(groups)):
                            live[j] = False
                if c is None:
                    live[i] = False
                    break
                bad_records[0] += c.records - len(c)
                bad_records[1] += c.malformed
                bad_records[2].extend(c.malformed_examples)
                pending[i] = c
        have = [i for i in range(len(groups)) if pending[i] is not None and len(pending[i])]
        if not have:
            break
        cut = min((float(pending[i].timestamp_s[-1]) for i in have if live[i]), default=np.inf)
        parts = []
        for i in have:
            c = pending[i]
            k = int(np.searchsorted(c.timestamp_s, cut, side="right")) if np.isfinite(cut) else len(c)
            if k == 0:
                continue
            head, tail = _cut(c, k)
            parts.append(head)
            pending[i] = tail
        if not parts:
            continue
        merged = concat_chunks(parts)
        order = np.argsort(merged.timestamp_s, kind="stable")
        out = merged.select(order)
        out.records = len(out) + bad_records[1]
        out.malformed = bad_records[1]
        out.malformed_examples = bad_records[2][:5]
        bad_records = [0, 0, []]
        yield out
    last = empty_chunk()
    last.channels = channels.tuple
    last.records = bad_records[1]
    last.malformed = bad_records[1]
    last.stopped = stopped
    if last.records or stopped:
        yield last


def write_mf4(path, chunks: Iterable[FrameChunk]) -> int:
    """Write chunks as MF4 bus logging with python-can's MF4Writer."""
    import can  # deferred: python-can (optional, heavy) only where its writers are used

    with quiet(*_LOGGERS):
        return write_with_python_can(can.MF4Writer, path, chunks, channel_offset=0)
