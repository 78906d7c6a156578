"""The native-rate decode's writer in a process of its own, fed through shared memory.

A decode has two halves that each take about one core: reading and decoding the chunks,
and assembling and writing them.  As two threads of one process they share one GIL, so
each waits for the other's Python (and the writer's ``import pyarrow``, 50 ms, holds it
while the first chunks decode).  Here the writer is a child process forked once the log
is open: it imports pyarrow while the parent decodes, and then writes while the parent
decodes the next chunk, each on its own core.  On a 1M-frame candump log the whole
decode took 0.33 s against 0.39 s with the writer thread (best of six, alternating, on a
quiet 2-core machine; README 'Speed and memory').

The chunks cross without a copy: the parent assembles each one's (channels x rows)
matrix, times, PGNs and sources directly in one of :data:`SLOTS` buffers of an anonymous
shared mapping made before the fork, and sends the child the buffer's number and row
count down a pipe (8 bytes); the child writes the rows with the same
:class:`~gtrac_id.table_writer.TableSink` the writer thread uses and sends the number
back (4 bytes) when the buffer is free again.  A chunk with more rows than a buffer holds
goes through the buffers a part at a time.  A failure of the child comes back as the
error it raised; a child that died is an error of its own.

Forking is safe only from a process that runs a single thread, so
:func:`process_writer_available` allows it only on Linux and only when this process has
one thread (the CLI's decode; a notebook or a threaded application gets the writer
thread).
"""

from __future__ import annotations

import mmap
import os
import pickle
import signal
import struct
import sys
import traceback
from pathlib import Path

import numpy as np

from gtrac_id import errors
from gtrac_id.channels import CANONICAL_CHANNELS
from gtrac_id.errors import GtracError
from gtrac_id.rows import ChannelRows, RowParts
from gtrac_id.table_writer import TableSink, _Slot

__all__ = ["SLOTS", "WriterProcessError", "SharedMatrixPool", "ProcessTableWriter", "process_writer_available"]

#: Buffers shared with the writer process: three let the parent run two chunks ahead,
#: which covers the child's start-up (2 buffers: 0.39 s, 3: 0.34 s, 4: 0.33 s on a 1M-frame
#: decode; each buffer is 13.6 MB at the default 65,536-frame chunks).
SLOTS = 3

_CLOSED = -1  # reply: the file is complete
_FAILED = -2  # reply: an error follows (4-byte length, pickled description)
_COMMAND = struct.Struct("<ii")  # buffer number (-1: close), rows
_REPLY = struct.Struct("<i")


class WriterProcessError(GtracError):
    """The writer process ended without finishing the output (killed, out of memory)."""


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


class SharedMatrixPool:
    """:class:`~gtrac_id.table_writer.MatrixPool`'s interface over buffers in memory
    shared with a :class:`ProcessTableWriter`, which hands them back once written.

    Parameters
    ----------
    rows : int
        Rows each buffer holds (the decode's frames per chunk: a chunk has at most one
        row per frame).
    slots : int
        Number of buffers.
    """

    def __init__(self, rows: int, slots: int = SLOTS) -> None:
        self.stride = max(1, int(rows))
        n = len(CANONICAL_CHANNELS)
        # per buffer: the matrix, time_s, pgn, source_address; 64-byte aligned
        self._layout = (8 * n * self.stride, 8 * self.stride, 4 * self.stride, self.stride)
        self._size = -(-sum(self._layout) // 64) * 64
        self._map = mmap.mmap(-1, self._size * slots)  # anonymous and shared: seen by the child
        self.buffers = [_Slot(self.stride, self.views(k)[0], index=k) for k in range(slots)]
        self._free = list(reversed(self.buffers))
        self.writer: ProcessTableWriter | None = None

    def views(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Buffer ``k``'s flat matrix (channels x stride, float64), time_s (stride,
        float64), pgn (stride, uint32) and source_address (stride, uint8)."""
        off = k * self._size
        out = []
        for size, dtype in zip(self._layout, (np.float64, np.float64, np.uint32, np.uint8)):
            out.append(np.frombuffer(self._map, dtype, size // np.dtype(dtype).itemsize, off))
            off += size
        return tuple(out)

    def rows(self, k: int, n: int) -> ChannelRows:
        """The first ``n`` rows of buffer ``k`` as ChannelRows (no copy)."""
        flat, time_s, pgn, sa = self.views(k)
        matrix = flat.reshape(len(CANONICAL_CHANNELS), self.stride)[:, :n]
        return ChannelRows(time_s[:n], pgn[:n], sa[:n], matrix, frozenset())

    def take(self, n: int) -> tuple[np.ndarray, _Slot | None]:
        """A NaN-filled (channels x n) matrix and its buffer, waiting for the writer to
        hand one back if none is free; a private matrix (buffer None) if ``n`` rows do
        not fit in a buffer."""
        if n > self.stride:
            return np.full((len(CANONICAL_CHANNELS), n), np.nan), None
        while not self._free:
            self.writer.wait_reply()
        slot = self._free.pop()
        return slot.matrix(n), slot

    def clear(self, k: int, n: int) -> None:
        """Set the first ``n`` rows of buffer ``k``'s matrix back to NaN (the writer
        process does it once they are written).  A dense fill, 1.8 ms a chunk: the
        parent's sparse reset takes 1.3 ms but the parent is the busier process, and a
        sparse reset here, from index lists the parent would share, measured no faster
        (the matrix's cache lines come from the parent's core either way)."""
        self.views(k)[0].reshape(len(CANONICAL_CHANNELS), self.stride)[:, :n] = np.nan

    def release(self, buffer: _Slot | None) -> None:
        """A buffer is free again (the writer process has set it back to NaN)."""
        if buffer is not None:
            buffer.dirty.clear()
            self._free.append(buffer)


def _describe(exc: BaseException) -> bytes:
    """An exception of the child in a form that crosses processes (our own errors pickle
    without their path, others may not pickle at all), as gtrac_id.parallel carries a
    worker's: the nearest class of gtrac_id.errors, message, path, traceback."""
    from gtrac_id.parallel import _errors_class_name

    gtrac = _errors_class_name(exc) if isinstance(exc, GtracError) else ""
    errno = exc.errno if isinstance(exc, OSError) else None
    strerror = exc.strerror if isinstance(exc, OSError) else None
    filename = exc.filename if isinstance(exc, OSError) else None
    message = exc.message if isinstance(exc, GtracError) else str(exc)
    path = exc.path if isinstance(exc, GtracError) else None
    return pickle.dumps((type(exc).__name__, gtrac, message, path, errno, strerror, filename,
                         traceback.format_exc()))


def _rebuild(payload: bytes) -> BaseException:
    from gtrac_id.parallel import _RemoteTraceback

    name, gtrac, message, path, errno, strerror, filename, tb = pickle.loads(payload)
    if gtrac:
        exc: BaseException = getattr(errors, gtrac)(message, path)
    elif errno is not None:
        exc = OSError(errno, strerror, filename)
    else:
        exc = RuntimeError(f"{name} in the writer process: {message}")
    exc.__cause__ = _RemoteTraceback(tb)  # the child's traceback, shown by --debug
    return exc


def _read_exactly(fd: int, n: int) -> bytes:
    data = b""
    while len(data) < n:
        part = os.read(fd, n - len(data))
        if not part:
            raise EOFError
        data += part
    return data


def _child(pool: SharedMatrixPool, sink: TableSink, commands: int, replies: int) -> None:
    """The writer process: write the buffers it is sent, then close the file.  Never
    returns (``os._exit``: the parent's atexit handlers, buffers and files are its own)."""
    status = 1
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C: the parent ends this process
        try:
            if sink.kind == ".parquet":
                sink.open()  # pyarrow's import and the file while the parent decodes
            while True:
                k, n = _COMMAND.unpack(_read_exactly(commands, _COMMAND.size))
                if k < 0:
                    break
                sink.write(pool.rows(k, n))
                pool.clear(k, n)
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

    The same interface as :class:`~gtrac_id.table_writer.TableWriter`: :meth:`put` a
    chunk (:class:`~gtrac_id.rows.RowParts` assembled into ``pool``'s shared buffers, or
    ChannelRows), :meth:`close` at the end; :meth:`abort` after an error of the caller.
    Check :func:`process_writer_available` first.

    Parameters
    ----------
    path : Path
        The file to write (the caller renames it when complete).
    kind : {'.parquet', '.csv'}
    pool : SharedMatrixPool
        The buffers the chunks are assembled in (the decode's ChannelStream pool).
    compression : str
        Parquet codec.
    epoch : bool, optional
        As for :class:`~gtrac_id.table_writer.TableSink`.
    """

    def __init__(self, path: Path, kind: str, pool: SharedMatrixPool, compression: str = "lz4",
                 epoch: bool | None = None) -> None:
        self.pool = pool
        pool.writer = self
        self.path = path
        sink = TableSink(path, kind, compression, epoch)
        commands_r, commands_w = os.pipe()
        replies_r, replies_w = os.pipe()
        pid = os.fork()
        if pid == 0:
            os.close(commands_w)
            os.close(replies_r)
            _child(pool, sink, commands_r, replies_w)
        os.close(commands_r)
        os.close(replies_w)
        self._pid = pid
        self._commands = commands_w
        self._replies = replies_r
        self._error: BaseException | None = None
        self._done = False

    def put(self, item) -> None:
        """Hand over a chunk: RowParts (assembled here, in a shared buffer) or ChannelRows."""
        if self._error is not None:
            raise self._error
        rows = item.build() if isinstance(item, RowParts) else item
        slot = rows.buffer
        if isinstance(slot, _Slot) and slot.index >= 0:
            self._send(slot, rows.time_s, rows.pgn, rows.source_address, len(rows))
            return
        # more rows than a buffer holds (or rows from elsewhere): a buffer's rows at a time
        for start in range(0, len(rows), self.pool.stride):
            stop = min(len(rows), start + self.pool.stride)
            matrix, slot = self.pool.take(stop - start)
            matrix[:] = rows.matrix[:, start:stop]
            self._send(slot, rows.time_s[start:stop], rows.pgn[start:stop], rows.source_address[start:stop],
                       stop - start)

    def _send(self, slot: _Slot, time_s: np.ndarray, pgn: np.ndarray, sa: np.ndarray, n: int) -> None:
        _, t, p, s = self.pool.views(slot.index)
        t[:n] = time_s
        p[:n] = pgn
        s[:n] = sa
        try:
            os.write(self._commands, _COMMAND.pack(slot.index, n))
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
            self.pool.release(self.pool.buffers[code])
        return code

    def close(self) -> None:
        """Wait until every chunk is written and the file closed; raise a writer error."""
        if self._error is not None:
            raise self._error
        if self._done:
            return
        os.write(self._commands, _COMMAND.pack(-1, 0))
        while self.wait_reply() != _CLOSED:
            pass
        self._reap()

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

    def _reap(self) -> int:
        """Wait for the child and close the pipes (once); its exit status (-signal)."""
        if self._done:
            return self._status
        self._done = True
        for fd in (self._commands, self._replies):
            try:
                os.close(fd)
            except OSError:
                pass
        _, status = os.waitpid(self._pid, 0)
        self._status = os.waitstatus_to_exitcode(status)
        return self._status
