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
from gtrac_id.can.frames import FLAG_ERROR, FLAG_FD, FLAG_REMOTE
from gtrac_id.outputs import AtomicOutput

__all__ = [
    "GZIP_MAGIC",
    "HEX_LUT",
    "INFLATE_RATIO_FLOOR_BYTES",
    "LONG_LINE",
    "LONG_LINE_REASON",
    "MAX_EXAMPLES",
    "MAX_INFLATE_RATIO",
    "MAX_RECORD_BYTES",
    "TIME_MAX_S",
    "TIME_MIN_S",
    "ChannelTable",
    "ChunkBuilder",
    "GzipStream",
    "InflateBudget",
    "InflateLimit",
    "TextLines",
    "check_path",
    "open_binary",
    "open_text",
    "quiet",
    "stream_problem",
    "text_lines",
    "time_problem",
    "times_valid",
]

GZIP_MAGIC = b"\x1f\x8b"

#: Keep this many (position, reason) pairs per chunk.
MAX_EXAMPLES = 5

#: The longest record of a text log (candump, ASC, TRC, CSV), bytes, its line end (LF, or
#: CR LF) not counted.  The longest line a logger writes is a CAN FD frame of 64 bytes:
#: about 170 bytes in candump (``(ssssssssss.uuuuuu) IFACE 1FFFFFFF##F`` and 128 hex
#: digits), 420 in ASC (each byte as ``xx`` and a blank, then the bit-timing fields), 260
#: in TRC 2.1, 140 in python-can's CSV (base64).  64 KiB leaves 150 times that for
#: comments, symbolic names and header lines, and is small beside the 1 MiB blocks the
#: readers read, so no buffer grows for a line.  A longer line is one malformed record
#: (:data:`LONG_LINE_REASON`) whatever it holds, blanks or a comment too (it is never
#: looked into), found in one pass over its bytes, of which a reader holds at most a
#: block plus this many.
MAX_RECORD_BYTES = 64 << 10

#: The reason given for a line longer than :data:`MAX_RECORD_BYTES`.
LONG_LINE_REASON = f"line longer than {MAX_RECORD_BYTES} bytes"

#: A compressed stream (a gzip file; a BLF file's containers together) may inflate to at
#: most this many times the compressed bytes read so far, once it has given
#: :data:`INFLATE_RATIO_FLOOR_BYTES`.  Logs inflate 5-25 times: the sample logs 8-9x
#: (candump, ASC) and 4.8x (BLF); a log of one frame at a fixed period, the most regular a
#: bus gives, 20x (candump) and 25x (ASC), since every line has a time of its own; the
#: most regular found, ASC lines of zero-padded 64-byte CAN FD frames at exactly 1 ms, 92x.
#: 250 is more than twice that and a quarter of deflate's limit (1032x, a file of zeros),
#: so a bomb costs at most 250 times its compressed size in work.  There is no cap on
#: the size itself: a log of hours of a busy bus is GBs (4,000 frames/s of 50-byte lines
#: are 0.7 GB an hour) and the readers stream, so size costs time, never memory.  Past
#: the ratio reading stops with one line (``stopped``; the frames before are kept); an
#: uncompressed copy (``gunzip``) is read at any size.
MAX_INFLATE_RATIO = 250

#: Output of a compressed stream below which no ratio is checked, bytes: 64 MiB, a
#: second or two of a reader's work (a small file of repeated lines may inflate more).
INFLATE_RATIO_FLOOR_BYTES = 64 << 20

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


class InflateLimit(OSError):
    """A compressed stream or container inflated past its cap (:data:`MAX_INFLATE_RATIO`,
    :data:`gtrac_id.can.io.blf.BLF_MAX_CONTAINER_BYTES`): a decompression bomb, not a log.

    Its text is the one line a reader puts in ``stopped`` (:func:`stream_problem`).
    """


def stream_problem(exc: BaseException) -> str:
    """The ``stopped`` line of a reader whose (gzip) stream raised ``exc``.

    Parameters
    ----------
    exc : BaseException
        What the stream raised: :class:`InflateLimit` (its own text), else EOFError or
        OSError of a truncated or corrupt stream.

    Returns
    -------
    str
        One line without a newline.
    """
    if isinstance(exc, InflateLimit):
        return str(exc)
    return f"compressed stream ends early or is corrupt: {exc}"


class InflateBudget:
    """The whole-file rule of :data:`MAX_INFLATE_RATIO`: inflated bytes against compressed.

    Parameters
    ----------
    what : str
        What inflates, for the message (``'the gzip stream'``).
    """

    def __init__(self, what: str) -> None:
        self.what = what
        self.compressed = 0  # bytes read from the file
        self.inflated = 0  # bytes they gave

    def problem(self) -> str | None:
        """Why to stop (one line), or None while the ratio is within its cap.

        Returns
        -------
        str or None
            Set once more than :data:`INFLATE_RATIO_FLOOR_BYTES` have come out and they are
            more than :data:`MAX_INFLATE_RATIO` times the compressed bytes read.
        """
        if self.inflated <= INFLATE_RATIO_FLOOR_BYTES or self.inflated <= MAX_INFLATE_RATIO * self.compressed:
            return None
        return (f"stopped after {self.inflated >> 20} MiB inflated from {max(1, self.compressed >> 10)} KiB: "
                f"{self.what} inflates to over {MAX_INFLATE_RATIO} times its compressed size, "
                "a decompression bomb rather than a log")


class GzipStream(io.RawIOBase):
    """A gzip stream decompressed piece by piece with zlib.

    Unlike :class:`gzip.GzipFile` it hands out every byte it could decompress before
    a truncation or corruption, and only then raises EOFError (truncated) or
    OSError (corrupt).  Concatenated gzip members are read one after another.  Memory is
    one piece (1 MiB out, 256 KiB in) whatever the ratio; past :data:`MAX_INFLATE_RATIO`
    (whole file, once :data:`INFLATE_RATIO_FLOOR_BYTES` are out) it raises
    :class:`InflateLimit` after the bytes inflated so far.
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
        self._budget = InflateBudget("the gzip stream")

    def readable(self) -> bool:
        return True

    def _read_raw(self) -> bytes:
        data = self._raw.read(self._IN)
        self._budget.compressed += len(data)
        return data

    def _fill(self) -> None:
        while self._pos >= len(self._out) and not self._eof and self._error is None:
            if self._dec.eof:
                rest = self._dec.unused_data
                self._dec = zlib.decompressobj(wbits=31)
                if not rest:
                    rest = self._read_raw()
                    if not rest:
                        self._eof = True
                        return
                data = rest
            else:
                data = self._dec.unconsumed_tail or self._read_raw()
                if not data:
                    self._error = EOFError("compressed file ended before the end-of-stream marker")
                    return
            try:
                self._out = self._dec.decompress(data, self._IN * 4)
            except zlib.error as exc:
                self._error = OSError(f"corrupt gzip data: {exc}")
                self._out = b""
            self._pos = 0
            self._budget.inflated += len(self._out)
            problem = self._budget.problem()
            if problem is not None:  # the bytes of this piece are still handed out
                self._error = InflateLimit(problem + " (gunzip it to read it anyway)")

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
            b[got: got + n] = memoryview(self._out)[self._pos: self._pos + n]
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


@contextlib.contextmanager
def open_output(path, text: bool = False, inputs=()) -> Iterator:
    """Write an output file whole or not at all: a file object on a temporary file beside
    ``path``, renamed onto it when the block ends normally and removed when it raises
    (:mod:`gtrac_id.outputs`).  A ``.gz`` name writes gzip.  Text mode uses LF newlines."""
    p = Path(path)
    with AtomicOutput(p, inputs=inputs) as target:
        f = _output_stream(target.open("wb"), p, text)
        with f:
            yield f


def _output_stream(raw, p: Path, text: bool, encoding: str = "ascii", newline: str | None = "\n"):
    """The stream a writer writes into ``raw`` (a binary file): gzip for a ``.gz`` name (its
    header naming ``p``, as ``gzip.open(p)`` writes it), text when ``text``."""
    f = raw
    if p.name.lower().endswith(".gz"):
        f = gzip.GzipFile(filename=str(p), mode="wb", fileobj=raw)
    if text:
        f = io.TextIOWrapper(f, encoding=encoding, newline=newline)
    return f


#: What :class:`TextLines` gives for a line longer than :data:`MAX_RECORD_BYTES` (whose
#: bytes are not kept): this very object, to be told apart with ``is``.
LONG_LINE: str = "".join(("<", LONG_LINE_REASON, ">"))


class TextLines:
    """The lines of a text log: str (latin-1), each with its LF (the last one may have none).

    Lines end at LF only; a CR before it stays, as :class:`io.TextIOWrapper` with
    ``newline='\\n'`` leaves it.  A line longer than :data:`MAX_RECORD_BYTES` (its LF and
    a CR before it not counted) comes once as :data:`LONG_LINE`: it is passed over in one
    pass, holding at most a block plus that many of its bytes.  The file is read in blocks
    of ``block_bytes``; errors of a gzip stream (EOFError, OSError, :class:`InflateLimit`)
    are raised after the lines before them.

    Parameters
    ----------
    f : binary file
        The open log (:func:`open_binary`: plain or a :class:`GzipStream`).
    block_bytes : int
        Bytes read at a time.
    """

    def __init__(self, f: BinaryIO, block_bytes: int = 1 << 20) -> None:
        self._f = f
        self._block = max(16, int(block_bytes))

    def __iter__(self) -> Iterator[str]:
        read = self._f.read
        cap = MAX_RECORD_BYTES
        carry = b""
        skipping = False  # inside a line already known to be too long
        while True:
            block = read(self._block)
            if not block:
                break
            if skipping:
                j = block.find(b"\n")
                if j < 0:
                    continue
                skipping = False
                yield LONG_LINE
                block = block[j + 1:]
            data = carry + block if carry else block
            cut = data.rfind(b"\n") + 1
            if cut == 0:
                carry = data
                if len(carry) > cap + 1:  # no LF yet, and longer than a record with a CR
                    carry, skipping = b"", True
                continue
            carry = data[cut:]
            lines = io.StringIO(data[:cut].decode("latin-1"), newline="\n").readlines()
            if max(map(len, lines)) <= cap + 1:  # a record and its LF: none is too long
                yield from lines
            else:
                for line in lines:
                    yield line if len(line) - 1 - line.endswith("\r\n") <= cap else LONG_LINE
        if skipping:
            yield LONG_LINE
        elif carry:
            yield carry.decode("latin-1") if len(carry) - carry.endswith(b"\r") <= cap else LONG_LINE

    def close(self) -> None:
        """Close the file."""
        self._f.close()


def open_text(path) -> TextLines:
    """Open a log for reading as text lines (:class:`TextLines`: latin-1, split at LF, a
    line longer than :data:`MAX_RECORD_BYTES` given as :data:`LONG_LINE`), gzip-aware."""
    return TextLines(open_binary(path))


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
    import can  # deferred: python-can (optional, heavy) only where its writers are used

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
    """Write chunks with one of python-can's writers, its log output silenced; the file
    whole or not at all (a temporary file renamed onto ``path``, :mod:`gtrac_id.outputs`)."""
    import locale  # deferred: only python-can's text writers need it

    from can.io.generic import TextIOMessageWriter  # deferred: python-can (optional, heavy) only where its writers are used

    total = 0
    p = Path(path)
    with quiet("can"), AtomicOutput(p) as target:
        raw = target.open("wb")
        if p.name.lower().endswith(".gz"):
            fh = _output_stream(raw, p, text=True)
        elif issubclass(writer_cls, TextIOMessageWriter):
            # what python-can opens a path with: its text mode, the locale's encoding
            fh = _output_stream(raw, p, text=True, encoding=locale.getpreferredencoding(False), newline=None)
        else:
            fh = raw
        w = writer_cls(fh, **kwargs)
        try:
            for msg in chunk_messages(chunks, channel_offset):
                w.on_message_received(msg)
                total += 1
        finally:
            w.stop()
    return total


def text_lines(f: TextLines, builder: ChunkBuilder) -> Iterator[str]:
    """The lines of :func:`open_text`; a gzip stream that is truncated, corrupt or inflates
    past :data:`MAX_INFLATE_RATIO` ends them and sets ``builder.stopped`` (one line)."""
    try:
        yield from f
    except (EOFError, OSError, ValueError) as exc:
        builder.stopped = stream_problem(exc)


def parse_uint(tok: str, base: int = 16) -> int:
    """A plain unsigned number (no sign, ``0x``, underscores or blanks), else ValueError."""
    if not (tok.isascii() and tok.isalnum()) or (base == 16 and tok[1:2] in ("x", "X")):
        raise ValueError(f"not a base-{base} number: {tok[:16]!r}")
    return int(tok, base)
