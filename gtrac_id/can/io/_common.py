"""Shared helpers of the log readers: opening files (gzip-aware), hex tables and a
builder that turns per-record values into :class:`~gtrac_id.can.frames.FrameChunk`.
"""

from __future__ import annotations

import contextlib
import gzip
import io
import os
import warnings
import zlib
from pathlib import Path
from typing import BinaryIO, Iterator

import numpy as np

from gtrac_id.can.frames import FLAG_EXTENDED, FrameChunk
from gtrac_id.errors import UnreadableLogError

__all__ = [
    "GZIP_MAGIC",
    "HEX_LUT",
    "MAX_EXAMPLES",
    "TIME_MAX_S",
    "TIME_MIN_S",
    "ChannelTable",
    "ChunkBuilder",
    "check_path",
    "open_binary",
    "quiet",
    "time_problem",
    "times_valid",
]

GZIP_MAGIC = b"\x1f\x8b"

#: Keep this many (position, reason) pairs per chunk.
MAX_EXAMPLES = 5

#: The timestamps a record may carry, s: 0001-01-01T00:00:00Z and the end of year 9999
#: (10000-01-01T00:00:00Z, which is also the float of 9999-12-31 23:59:59.999999) as epoch
#: seconds, inclusive.  A clock from the start of a recording (ASC, TRC, TractorHacking CSV)
#: is held to the same numbers.  A record whose time is not finite (``inf``, ``nan``,
#: ``1e400``) or outside them is malformed: no frame with a NaN or overflowing time.
TIME_MIN_S = -62135596800.0
TIME_MAX_S = 253402300800.0

#: 256-entry table: ASCII byte -> hex digit value, 255 for a non-hex byte.
HEX_LUT = np.full(256, 255, np.uint8)
for _i, _c in enumerate(b"0123456789abcdef"):
    HEX_LUT[_c] = _i
for _i, _c in enumerate(b"ABCDEF"):
    HEX_LUT[_c] = 10 + _i


def time_problem(t: float) -> str | None:
    """Why a record's time ``t`` (s) is not a valid timestamp, or None when it is.

    Parameters
    ----------
    t : float
        The record's time, s (epoch seconds, or seconds from the start of the recording).

    Returns
    -------
    str or None
        ``'timestamp is not finite'``, ``'timestamp out of range (years 1 to 9999)'``, or
        None for a time in [:data:`TIME_MIN_S`, :data:`TIME_MAX_S`].
    """
    if TIME_MIN_S <= t <= TIME_MAX_S:  # False for NaN too
        return None
    if t != t or t in (float("inf"), float("-inf")):
        return "timestamp is not finite"
    return "timestamp out of range (years 1 to 9999)"


def times_valid(t: np.ndarray) -> np.ndarray:
    """Per record: is its time (s, float64) a valid timestamp (see :func:`time_problem`)?

    Parameters
    ----------
    t : ndarray of float64, shape (n,)
        Record times, s.

    Returns
    -------
    ndarray of bool, shape (n,)
        False where the time is not finite or outside [:data:`TIME_MIN_S`, :data:`TIME_MAX_S`].
    """
    t = np.asarray(t, np.float64)
    return (t >= TIME_MIN_S) & (t <= TIME_MAX_S)  # NaN compares False: no warning


def check_path(path: str | os.PathLike) -> Path:
    """Return ``path`` as a Path, or raise UnreadableLogError when it cannot be read."""
    p = Path(path)
    if not p.exists():
        raise UnreadableLogError("no such file", p)
    if p.is_dir():
        raise UnreadableLogError("is a directory, not a log file", p)
    if not os.access(p, os.R_OK):
        raise UnreadableLogError("permission denied", p)
    return p


def open_binary(path: str | os.PathLike) -> BinaryIO:
    """Open a log for binary reading; a gzip file is decompressed as a stream."""
    p = check_path(path)
    try:
        f = open(p, "rb")  # noqa: SIM115
    except OSError as exc:
        raise UnreadableLogError(f"cannot open: {exc.strerror or exc}", p) from None
    try:
        magic = f.read(2)
        f.seek(0)
    except OSError as exc:
        f.close()
        raise UnreadableLogError(f"cannot read: {exc.strerror or exc}", p) from None
    if magic == GZIP_MAGIC:
        return GzipStream(f)  # type: ignore[return-value]
    return f


class GzipStream(io.RawIOBase):
    """A gzip stream decompressed piece by piece with zlib.

    Unlike :class:`gzip.GzipFile` it hands out every byte it could decompress before
    a truncation or corruption, and only then raises EOFError (truncated) or
    OSError (corrupt).  Concatenated gzip members are read one after another.
    """

    _IN = 1 << 18

    def __init__(self, raw) -> None:
        super().__init__()
        self._raw = raw
        self._dec = zlib.decompressobj(wbits=31)
        self._out = b""
        self._pos = 0
        self._eof = False
        self._error: Exception | None = None

    def readable(self) -> bool:
        return True

    def _fill(self) -> None:
        while not self._out[self._pos:] and not self._eof and self._error is None:
            if self._dec.eof:
                rest = self._dec.unused_data
                self._dec = zlib.decompressobj(wbits=31)
                if not rest:
                    rest = self._raw.read(self._IN)
                    if not rest:
                        self._eof = True
                        return
                data = rest
            else:
                data = self._dec.unconsumed_tail or self._raw.read(self._IN)
                if not data:
                    self._error = EOFError("compressed file ended before the end-of-stream marker")
                    return
            try:
                self._out = self._dec.decompress(data, self._IN * 4)
            except zlib.error as exc:
                self._error = OSError(f"corrupt gzip data: {exc}")
                self._out = b""
            self._pos = 0

    def readinto(self, b) -> int:
        """Fill ``b`` as far as the stream goes (short only at the end or an error)."""
        got = 0
        size = len(b)
        while got < size:
            self._fill()
            avail = len(self._out) - self._pos
            if avail <= 0:
                if self._error is not None and got == 0:
                    err, self._error = self._error, None
                    self._eof = True
                    raise err
                break
            n = min(size - got, avail)
            b[got: got + n] = self._out[self._pos: self._pos + n]
            self._pos += n
            got += n
        return got

    def read(self, size: int = -1) -> bytes:
        if size is None or size < 0:
            return self.readall()
        buf = bytearray(size)
        n = self.readinto(buf)
        del buf[n:]
        return bytes(buf)

    def close(self) -> None:
        try:
            self._raw.close()
        finally:
            super().close()


def read_block(f: BinaryIO, size: int, path) -> bytes:
    """``f.read(size)`` with I/O and gzip errors turned into UnreadableLogError.

    A gzip stream that ends early raises EOFError; that is returned as the empty
    bytes object plus a flag through :class:`TruncatedStream`.
    """
    try:
        return f.read(size)
    except (EOFError, gzip.BadGzipFile, OSError) as exc:
        raise TruncatedStream(str(exc) or type(exc).__name__) from None


class TruncatedStream(Exception):
    """A (gzip) stream that ended early or is corrupt, raised by :func:`read_block`."""


@contextlib.contextmanager
def quiet(*loggers: str) -> Iterator[None]:
    """Silence warnings and the named loggers (python-can, asammdf) for a block."""
    import logging  # here, not at import: the candump decode path never needs it

    saved = []
    for name in loggers:
        lg = logging.getLogger(name)
        saved.append((lg, lg.level, lg.propagate, lg.disabled))
        lg.disabled = True
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, level, propagate, disabled in saved:
            lg.setLevel(level)
            lg.propagate = propagate
            lg.disabled = disabled


class ChannelTable:
    """Bus names of one log, in order of first appearance -> int16 indices."""

    def __init__(self) -> None:
        self.names: list[str] = []
        self.index: dict[str, int] = {}

    def get(self, name: str | None) -> int:
        if name is None or name == "":
            return -1
        i = self.index.get(name)
        if i is None:
            i = self.index[name] = len(self.names)
            self.names.append(name)
        return i

    def truncate(self, n: int) -> None:
        """Forget the names after the first ``n`` (those of lines parsed again)."""
        for name in self.names[n:]:
            del self.index[name]
        del self.names[n:]

    @property
    def tuple(self) -> tuple[str, ...]:
        return tuple(self.names)


class ChunkBuilder:
    """Collect frames one at a time (the slow paths) and emit FrameChunks.

    ``add(ts, can_id, flags, data, channel_index)`` appends one frame,
    ``bad(pos, reason)`` counts one malformed record.  Each call counts one record.
    """

    def __init__(self, channels: ChannelTable | None = None) -> None:
        self.channels = channels if channels is not None else ChannelTable()
        self._reset()

    def _reset(self) -> None:
        self.ts: list[float] = []
        self.ids: list[int] = []
        self.flags: list[int] = []
        self.datas: list[bytes] = []
        self.dlcs: list[int] = []
        self.chan: list[int] = []
        self.records = 0
        self.malformed = 0
        self.examples: list[tuple[int, str]] = []
        self.stopped: str | None = None

    def __len__(self) -> int:
        return len(self.ts)

    def add(self, ts: float, can_id: int, flags: int, data: bytes, channel: int = -1,
            dlc: int | None = None) -> None:
        """One frame; ``dlc`` defaults to ``len(data)`` (give it for remote frames)."""
        self.ts.append(ts)
        self.ids.append(can_id)
        self.flags.append(flags)
        self.datas.append(data)
        self.dlcs.append(len(data) if dlc is None else dlc)
        self.chan.append(channel)
        self.records += 1

    def bad(self, pos: int, reason: str) -> None:
        self.records += 1
        self.malformed += 1
        if len(self.examples) < MAX_EXAMPLES:
            self.examples.append((pos, reason))

    def flush(self) -> FrameChunk:
        """Return the collected frames as a chunk and start a new one."""
        chunk = build_chunk(self.ts, self.ids, self.flags, self.datas, self.chan,
                            self.channels.tuple, self.dlcs)
        chunk.records = self.records
        chunk.malformed = self.malformed
        chunk.malformed_examples = self.examples
        chunk.stopped = self.stopped
        self._reset()
        return chunk


def build_chunk(ts, ids, flags, datas, chan, channels: tuple[str, ...],
                dlcs=None) -> FrameChunk:
    """Columns from Python lists (``datas`` a list of bytes) -> FrameChunk."""
    n = len(ts)
    lens = np.fromiter((len(d) for d in datas), np.int64, n)
    dlc = lens.astype(np.uint8) if dlcs is None else np.asarray(dlcs, np.uint8).reshape(n)
    width = 8 if n == 0 or int(lens.max()) <= 8 else 64
    data = np.zeros((n, width), np.uint8)
    if n:
        if int(lens.min()) == width:
            data[:] = np.frombuffer(b"".join(datas), np.uint8).reshape(n, width)
        else:
            flat = np.frombuffer(b"".join(d.ljust(width, b"\0") for d in datas), np.uint8)
            data[:] = flat.reshape(n, width)
    return FrameChunk(
        timestamp_s=np.asarray(ts, np.float64).reshape(n),
        can_id=np.asarray(ids, np.uint32).reshape(n),
        flags=np.asarray(flags, np.uint8).reshape(n),
        dlc=dlc,
        data=data,
        channel=np.asarray(chan, np.int16).reshape(n),
        channels=channels,
    )


def ext_flag(is_extended: bool) -> int:
    return FLAG_EXTENDED if is_extended else 0


def open_output(path, text: bool = False):
    """Open an output file; a ``.gz`` name writes gzip.  Text mode uses LF newlines."""
    p = Path(path)
    if p.name.lower().endswith(".gz"):
        if text:
            return gzip.open(p, "wt", encoding="ascii", newline="\n")
        return gzip.open(p, "wb")
    if text:
        return open(p, "w", encoding="ascii", newline="\n")  # noqa: SIM115
    return open(p, "wb")  # noqa: SIM115


def open_text(path):
    """Open a log for reading as text (latin-1, universal newlines), gzip-aware."""
    import io

    f = open_binary(path)
    if isinstance(f, GzipStream):
        f = io.BufferedReader(f, buffer_size=1 << 16)
    return io.TextIOWrapper(f, encoding="latin-1", newline="\n")  # LF splits; CR is stripped


def channel_for_python_can(name: str | None, offset: int = 1):
    """Bus name of a chunk -> python-can ``Message.channel`` for its writers.

    python-can's ASC/BLF/TRC writers add 1 to an integer channel; our names for those
    formats are the 1-based numbers the files write, so "2" becomes 1.  Other names
    (``can0``) pass unchanged.
    """
    if name is None or name == "":
        return None
    if name.isdigit():
        return max(int(name) - offset, 0)
    return name


def chunk_messages(chunks, channel_offset: int = 1):
    """python-can Messages from FrameChunks (for python-can's writers)."""
    import can

    from gtrac_id.can.frames import FLAG_ERROR, FLAG_FD, FLAG_REMOTE

    for c in chunks:
        names = [channel_for_python_can(nm, channel_offset) for nm in c.channels] + [None]
        ts = c.timestamp_s.tolist()
        ids = c.can_id.tolist()
        fl = c.flags.tolist()
        dl = c.dlc.tolist()
        ch = c.channel.tolist()
        data = c.data
        for i in range(len(c)):
            f = fl[i]
            rtr = bool(f & FLAG_REMOTE)
            n = dl[i]
            yield can.Message(
                timestamp=ts[i],
                arbitration_id=ids[i],
                is_extended_id=bool(f & FLAG_EXTENDED),
                is_remote_frame=rtr,
                is_error_frame=bool(f & FLAG_ERROR),
                is_fd=bool(f & FLAG_FD),
                dlc=n,
                data=b"" if rtr else data[i, :n].tobytes(),
                channel=names[ch[i]],
                check=False,
            )


def write_with_python_can(writer_cls, path, chunks, channel_offset: int = 1,
                          **kwargs) -> int:
    """Write chunks with one of python-can's writers, its log output silenced."""
    total = 0
    with quiet("can"):
        p = Path(path)
        if p.name.lower().endswith(".gz"):
            import io

            raw = gzip.open(p, "wb")
            # The wrapper's name is the gzip file's, which python-can's writers may read.
            fh = io.TextIOWrapper(raw, encoding="ascii", newline="\n")
            w = writer_cls(fh, **kwargs)
        else:
            w = writer_cls(p, **kwargs)
        try:
            for msg in chunk_messages(chunks, channel_offset):
                w.on_message_received(msg)
                total += 1
        finally:
            w.stop()
    return total


def text_lines(f, builder: ChunkBuilder):
    """Lines of a text stream; a truncated or corrupt gzip stream sets ``stopped``."""
    try:
        yield from f
    except (EOFError, OSError, ValueError) as exc:
        builder.stopped = f"compressed stream ends early or is corrupt: {exc}"


def parse_uint(tok: str, base: int = 16) -> int:
    """A plain unsigned number (no sign, ``0x``, underscores or blanks), else ValueError."""
    if not (tok.isascii() and tok.isalnum()) or (base == 16 and tok[1:2] in ("x", "X")):
        raise ValueError(f"not a base-{base} number: {tok[:16]!r}")
    return int(tok, base)
