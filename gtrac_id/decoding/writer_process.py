"""The native-rate decode's writer in a process of its own, fed through shared memory.

A decode has two halves that each take about one core: reading and decoding the chunks,
and assembling and writing them.  As two threads of one process they share one GIL, so
each waits for the other's Python (and the writer's ``import pyarrow``, 50 ms, holds it
while the first chunks decode).  Here the writer is a child process forked once the log
is open: it imports pyarrow while the parent decodes, and then writes while the parent
decodes the next chunk, each on its own core.

What crosses is each chunk's decoded samples, compact (:class:`~gtrac_id.decoding.rows.RowParts`:
per message the times, sources, frame indices and channel values), packed by the parent
into one of :data:`SLOTS` buffers of an anonymous shared mapping made before the fork;
a short description of the packing goes down a pipe, and the child assembles the
chunk's (channels x rows) matrix in its own memory, writes it with the same
:class:`~gtrac_id.decoding.table_writer.TableSink` the writer thread uses, and sends the buffer's
number back (4 bytes) when it is free again.  The compact samples are about a sixth of
the NaN-filled matrix, and the matrix never leaves the core that writes it: assembling
it in shared memory for the child made the parent's part of the work twice as slow as
the same assembly alone (the cache lines crossed cores twice a chunk).  A chunk whose
samples do not fit in a buffer goes through a range of its frames at a time.  A failure
of the child comes back as the error it raised; a child that died is an error of its own.

Forking is safe only from a process that runs a single thread, so
:func:`process_writer_available` allows it only on Linux and only when this process has
one thread (the CLI's decode; a notebook or a threaded application gets the writer
thread).

The writer process is a second process per log: it pays when a core would otherwise be
idle (one log, or ``--jobs 1``), not when every core already decodes a log of its own.
A pool that runs a log per core says so with :func:`set_spare_cores` (the cores its
workers may still take, shared by them all); a decode then starts its writer process
only if it can take one of them (:func:`claim_spare_core`), and writes from a thread
otherwise.  The file is the same bytes either way.
"""

from __future__ import annotations

import mmap
import os
import pickle
import signal
import struct
import sys
from pathlib import Path

import numpy as np

from gtrac_id.bus.channels import CANONICAL_CHANNELS
from gtrac_id.errors import GtracError, RemoteFailure
from gtrac_id.decoding.rows import CHANNEL_INDEX, ChannelRows, RowParts
from gtrac_id.decoding.table_writer import MatrixPool, TableSink

__all__ = ["SLOTS", "WriterProcessError", "SharedChunkBuffers", "ProcessTableWriter", "process_writer_available",
           "set_spare_cores", "claim_spare_core"]

#: Buffers shared with the writer process: three let the parent run two chunks ahead,
#: which covers the child's start-up (measured with the matrices in shared memory: 2
#: buffers 0.39 s, 3: 0.34 s, 4: 0.33 s on a 1M-frame decode).
SLOTS = 3

_CLOSED = -1  # reply: the file is complete
_FAILED = -2  # reply: an error follows (4-byte length, pickled description)
_COMMAND = struct.Struct("<iiI")  # buffer number (-1: close), frames, bytes of the packing that follow
_REPLY = struct.Struct("<i")
#: Bytes per buffer beyond the samples' own: each message's sources are padded to 8 bytes.
_HEADROOM = 4096

#: Writer processes that had closed their file but not yet exited when the decode
#: returned: reaped without waiting by the next writer (their exit takes 4-5 ms, the
#: decode need not wait for it).
_UNREAPED: list[int] = []


class WriterProcessError(GtracError):
    """The writer process ended without finishing the output (killed, out of memory)."""


#: The spare cores of this process's pool (:func:`set_spare_cores`), or None: no pool, the
#: writer process may always start.
_SPARE_CORES = None


def set_spare_cores(spare) -> None:
    """Limit the writer processes of this process's decodes to the cores ``spare`` holds.

    Parameters
    ----------
    spare : multiprocessing semaphore or None
        The cores not yet taken, shared by a pool's workers (each worker already runs on
        one): a decode starts its writer process only when ``spare.acquire(False)``
        succeeds, and releases the core when it is done.  None lifts the limit.
    """
    global _SPARE_CORES
    _SPARE_CORES = spare


def claim_spare_core():
    """A core for a writer process: a function that gives it back (call it once the
    decode is done), or None when none is spare (write from a thread).  Without a pool's
    limit (:func:`set_spare_cores`) every decode may take one."""
    spare = _SPARE_CORES
    if spare is None:
        return _nothing
    if not spare.acquire(False):
        return None
    return spare.release


def _nothing() -> None:
    return None


def process_writer_available() -> bool:
    """Whether a decode may fork its writer process here: on Linux, from a process that
    runs a single thread (a fork copies only the calling thread, and locks other threads
    held stay locked in the child)."""
    if not sys.platform.startswith("linux") or not hasattr(os, "fork"):
        return False
    try:
        return len(os.listdir("/proc/self/task")) == 1
    except OSError:
        return False


def _padded(n: int) -> int:
    return -(-n // 8) * 8


def packed_size(parts: list) -> int:
    """Bytes the samples of ``parts`` (RowParts.parts) take in a buffer: per message its
    times and frame indices (8 bytes each), channel values (8 each) and sources (1 each,
    padded to 8)."""
    return sum(8 * len(p[0]) * (2 + len(p[4])) + _padded(len(p[0])) for p in parts)


class SharedChunkBuffers:
    """Buffers, in memory shared with a :class:`ProcessTableWriter`'s child, that chunks'
    decoded samples (:class:`~gtrac_id.decoding.rows.RowParts`) are packed into for the child.

    Parameters
    ----------
    frames : int
        Frames per chunk of the decode: a buffer holds the samples of that many frames
        (each frame carries at most one sample, of at most every canonical channel).
    slots : int
        Number of buffers.
    """

    def __init__(self, frames: int, slots: int = SLOTS) -> None:
        self.frames = max(1, int(frames))
        self.slot_bytes = _padded(self.frames * (17 + 8 * len(CANONICAL_CHANNELS)) + _HEADROOM)
        self._map = mmap.mmap(-1, self.slot_bytes * slots)  # anonymous and shared: seen by the child
        self._f64 = np.frombuffer(self._map, np.float64)
        self._i64 = np.frombuffer(self._map, np.int64)
        self._u8 = np.frombuffer(self._map, np.uint8)
        self._free = list(range(slots - 1, -1, -1))
        self.writer: ProcessTableWriter | None = None

    def take(self) -> int:
        """A free buffer's number, waiting for the writer to hand one back if none is."""
        while not self._free:
            self.writer.wait_reply()
        return self._free.pop()

    def release(self, k: int) -> None:
        """Buffer ``k`` is free again (the writer process has written its rows)."""
        self._free.append(k)

    def pack(self, k: int, parts: list) -> list[tuple]:
        """Copy the samples of ``parts`` into buffer ``k``; return where each message's
        arrays are: (pgn, n, channel indices, byte offsets of times, frame indices,
        values (channels x n) and sources).  ``packed_size(parts)`` must fit."""
        at = k * self.slot_bytes
        end = at + self.slot_bytes
        where = []
        for t, pgn, sa, fi, chans in parts:
            n = len(t)
            if at + 8 * n * (2 + len(chans)) + _padded(n) > end:
                raise ValueError(f"the samples of a chunk do not fit in a {self.slot_bytes}-byte buffer")
            w = at // 8
            self._f64[w: w + n] = t
            self._i64[w + n: w + 2 * n] = fi
            values_at = at + 16 * n
            w += 2 * n
            for v in chans.values():
                self._f64[w: w + n] = v
                w += n
            sa_at = w * 8
            self._u8[sa_at: sa_at + n] = sa
            cis = tuple(CHANNEL_INDEX[name] for name in chans)
            where.append((int(pgn), n, cis, at, at + 8 * n, values_at, sa_at))
            at = sa_at + _padded(n)
        return where

    def parts(self, where: list[tuple]) -> list:
        """RowParts.parts over a buffer's memory (no copy), from :meth:`pack`'s result."""
        parts = []
        for pgn, n, cis, t_at, fi_at, values_at, sa_at in where:
            values = np.frombuffer(self._map, np.float64, n * len(cis), values_at).reshape(len(cis), n)
            parts.append((np.frombuffer(self._map, np.float64, n, t_at), pgn,
                          np.frombuffer(self._map, np.uint8, n, sa_at),
                          np.frombuffer(self._map, np.int64, n, fi_at),
                          {CANONICAL_CHANNELS[ci]: values[j] for j, ci in enumerate(cis)}))
        return parts


def parts_between(parts: list, start: int, stop: int) -> list:
    """The samples of RowParts.parts whose frames are in [start, stop), frame indices
    counted from ``start`` (a chunk cut into ranges of frames gives the same rows)."""
    out = []
    for t, pgn, sa, fi, chans in parts:
        sel = (fi >= start) & (fi < stop)
        if sel.any():
            out.append((t[sel], pgn, sa[sel], fi[sel] - start, {k: v[sel] for k, v in chans.items()}))
    return out


def parts_of_rows(rows: ChannelRows) -> list:
    """ChannelRows as RowParts.parts (one per PGN, every channel; row i is frame i)."""
    out = []
    for pgn in np.unique(rows.pgn):
        sel = np.flatnonzero(rows.pgn == pgn)
        out.append((rows.time_s[sel], int(pgn), rows.source_address[sel], sel.astype(np.int64),
                    {name: rows.matrix[i, sel] for i, name in enumerate(CANONICAL_CHANNELS)}))
    return out


def _describe(exc: BaseException) -> bytes:
    """An exception of the child in a form that crosses processes (:class:`RemoteFailure`)."""
    return pickle.dumps(RemoteFailure.capture(exc))


def _internal(failure: RemoteFailure) -> BaseException:  # a bug of the writer process
    return RuntimeError(f"{failure.type_name} in the writer process: {failure.text}")


def _rebuild(payload: bytes) -> BaseException:
    return pickle.loads(payload).exception(_internal)  # the child's traceback its cause (--debug)


def _read_exactly(fd: int, n: int) -> bytes:
    data = b""
    while len(data) < n:
        part = os.read(fd, n - len(data))
        if not part:
            raise EOFError
        data += part
    return data


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _child(buffers: SharedChunkBuffers, sink: TableSink, commands: int, replies: int) -> None:
    """The writer process: assemble and write the chunks it is sent, then close the file.
    Never returns (``os._exit``: the parent's atexit handlers, buffers and files are its own)."""
    status = 1
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C: the parent ends this process
        if hasattr(signal, "SIGTERM"):
            signal.signal(signal.SIGTERM, signal.SIG_IGN)  # as Ctrl-C (a group's SIGTERM); EOF if the parent dies
        try:
            # pyarrow pickles with cloudpickle when it is installed (dask brings it),
            # 3 ms of this process's start for nothing: it pickles nothing here
            sys.modules.setdefault("cloudpickle", None)
            if sink.kind == ".parquet":
                sink.open()  # pyarrow's import and the file while the parent decodes
            matrices = MatrixPool(slots=1)  # one matrix buffer of this process's own, reused
            while True:
                k, frames, size = _COMMAND.unpack(_read_exactly(commands, _COMMAND.size))
                if k < 0:
                    break
                where = pickle.loads(_read_exactly(commands, size))
                rows = RowParts(buffers.parts(where), frames, matrices).build()
                sink.write(rows)
                matrices.release(rows.buffer)  # for the next chunk
                os.write(replies, _REPLY.pack(k))
            sink.close()
            os.write(replies, _REPLY.pack(_CLOSED))
            status = 0
        except EOFError:  # the parent is gone
            sink.abandon()
        except BaseException as exc:  # noqa: BLE001 - every failure goes to the parent
            sink.abandon()
            payload = _describe(exc)
            os.write(replies, _REPLY.pack(_FAILED) + struct.pack("<I", len(payload)) + payload)
    finally:
        os._exit(status)


class ProcessTableWriter:
    """Write a native-rate decode's chunks to parquet or CSV from a forked process.

    The same interface as :class:`~gtrac_id.decoding.table_writer.TableWriter`: :meth:`put` a
    chunk (:class:`~gtrac_id.decoding.rows.RowParts`, or ChannelRows), :meth:`close` at the end;
    :meth:`abort` after an error of the caller.  Check :func:`process_writer_available`
    first.

    Parameters
    ----------
    path : Path or str
        The file to write (the caller renames it when complete): a path the child can
        open, such as :attr:`gtrac_id.outputs.AtomicOutput.native_path`.
    kind : {'.parquet', '.csv'}
    buffers : SharedChunkBuffers
        The shared buffers the chunks are packed into (made before this writer).
    compression : str
        Parquet codec.
    epoch : bool, optional
        As for :class:`~gtrac_id.decoding.table_writer.TableSink`.
    name : Path, optional
        The output the errors name (default ``path``).
    """

    def __init__(self, path: Path | str, kind: str, buffers: SharedChunkBuffers, compression: str = "lz4",
                 epoch: bool | None = None, name: Path | str | None = None) -> None:
        _reap_exited()
        self.buffers = buffers
        buffers.writer = self
        self.path = Path(name if name is not None else path)
        sink = TableSink(path, kind, compression, epoch)
        commands_r, commands_w = os.pipe()
        replies_r, replies_w = os.pipe()
        pid = os.fork()
        if pid == 0:
            os.close(commands_w)
            os.close(replies_r)
            _child(buffers, sink, commands_r, replies_w)
        os.close(commands_r)
        os.close(replies_w)
        self._pid = pid
        self._commands = commands_w
        self._replies = replies_r
        self._error: BaseException | None = None
        self._done = False

    def put(self, item) -> None:
        """Hand over a chunk: RowParts (packed into a shared buffer) or ChannelRows."""
        if self._error is not None:
            raise self._error
        if isinstance(item, RowParts):
            self._send(item.parts, item.n_frames)
        else:
            self._send(parts_of_rows(item), len(item))

    def _send(self, parts: list, frames: int) -> None:
        if not parts:
            return
        if packed_size(parts) > self.buffers.slot_bytes:
            if frames < 2:
                raise ValueError(f"one frame's samples do not fit in a {self.buffers.slot_bytes}-byte buffer")
            half = frames // 2  # more frames than a buffer was made for: a range at a time
            self._send(parts_between(parts, 0, half), half)
            self._send(parts_between(parts, half, frames), frames - half)
            return
        k = self.buffers.take()
        where = pickle.dumps(self.buffers.pack(k, parts), pickle.HIGHEST_PROTOCOL)
        try:
            _write_all(self._commands, _COMMAND.pack(k, frames, len(where)) + where)
        except BrokenPipeError:  # the child is gone: its last reply says why
            while True:
                self.wait_reply()  # raises its error, or that it died

    def wait_reply(self) -> int:
        """Read one reply of the writer process: a buffer it has written (now free), or
        the end; raise the error it reports, or that it died."""
        try:
            (code,) = _REPLY.unpack(_read_exactly(self._replies, _REPLY.size))
            if code == _FAILED:
                (length,) = struct.unpack("<I", _read_exactly(self._replies, 4))
                self._error = _rebuild(_read_exactly(self._replies, length))
        except EOFError:
            self._error = self._died()
        if self._error is not None:
            self._reap()
            raise self._error
        if code >= 0:
            self.buffers.release(code)
        return code

    def close(self) -> None:
        """Wait until every chunk is written and the file closed; raise a writer error."""
        if self._error is not None:
            raise self._error
        if self._done:
            return
        os.write(self._commands, _COMMAND.pack(-1, 0, 0))
        while self.wait_reply() != _CLOSED:
            pass
        self._reap(wait=False)  # the file is closed: the child's exit is its own business

    def abort(self) -> None:
        """Stop the writer process (after an error here); the file is left incomplete."""
        if not self._done:
            try:
                os.kill(self._pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self._reap()

    def _died(self) -> WriterProcessError:
        status = self._reap()
        how = (f"was killed by signal {-status}" if status < 0 else f"exited with status {status}")
        return WriterProcessError(f"the writer process {how} before the output was complete (out of memory?)",
                                  self.path)

    def _reap(self, wait: bool = True) -> int:
        """Close the pipes and wait for the child (once); its exit status (-signal).
        ``wait=False``: a child still exiting is left to :func:`_reap_exited` (status 0)."""
        if self._done:
            return self._status
        self._done = True
        self.buffers.writer = None  # no reference cycle keeps the shared mapping alive
        for fd in (self._commands, self._replies):
            try:
                os.close(fd)
            except OSError:
                pass
        try:
            pid, status = os.waitpid(self._pid, 0 if wait else os.WNOHANG)
        except ChildProcessError:  # reaped already (SIGCHLD ignored by the program): no status
            pid, status = self._pid, 0
        if pid == 0:
            _UNREAPED.append(self._pid)
            self._status = 0
        else:
            self._status = os.waitstatus_to_exitcode(status)
        return self._status


def _reap_exited() -> None:
    """Reap the earlier writer processes that have exited since (never waits)."""
    for pid in list(_UNREAPED):
        try:
            done, _ = os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            done = pid
        if done:
            _UNREAPED.remove(pid)
