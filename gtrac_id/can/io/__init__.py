"""Readers and writers for every CAN log format, streaming columnar FrameChunks.

    from gtrac_id.can.io import read_log, write_log, detect_format
    for chunk in read_log("run.blf"):          # Iterator[FrameChunk]
        ...
    write_log("copy.log", read_log("run.blf"))   # candump -l

One small module per format; this module holds the registry (format name -> reader,
writer, suffixes) and the content sniffing of :func:`detect_format`.

Formats: ``candump`` (.log), ``asc``, ``blf``, ``trc``, ``csv`` (python-can CSV and the
TractorHacking CSV layout), ``mf4``, ``mcap``; any of them gzip-compressed (``.gz``
suffix or gzip content), read as a stream.

Accounting: every chunk's ``records`` counts the records of the file it consumed, and
``records == len(chunk) + chunk.malformed + chunk.skipped_other_channel``.  With
``channel=NAME`` the frames of the other buses are not yielded; they are counted in
``skipped_other_channel`` (and in ``records``), never in ``malformed``.
"""

from __future__ import annotations

import gzip
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator
import importlib

import numpy as np

from gtrac_id.can.frames import DEFAULT_CHUNK_FRAMES, FrameChunk, empty_chunk
from gtrac_id.errors import LogFormatError, UnreadableLogError
from gtrac_id.can.io._common import GZIP_MAGIC, check_path

__all__ = [
    "FORMATS",
    "FormatSpec",
    "SUFFIXES",
    "detect_format",
    "read_log",
    "write_log",
]


@dataclass(frozen=True)
class FormatSpec:
    """One log format: how to read and write it."""

    name: str
    suffixes: tuple[str, ...]
    reader: Callable[..., Iterator[FrameChunk]]
    writer: Callable[..., int] | None
    description: str


def _lazy(module: str, func: str) -> Callable:
    def call(*args, **kwargs):
        mod = importlib.import_module(f"gtrac_id.can.io.{module}")
        return getattr(mod, func)(*args, **kwargs)

    call.__name__ = func
    call.__qualname__ = func
    return call


FORMATS: dict[str, FormatSpec] = {
    spec.name: spec
    for spec in (
        FormatSpec("candump", (".log",), _lazy("candump", "read_candump"),
                   _lazy("candump", "write_candump"), "SocketCAN candump -l/-L text log"),
        FormatSpec("asc", (".asc",), _lazy("asc", "read_asc"), _lazy("asc", "write_asc"),
                   "Vector ASCII log"),
        FormatSpec("blf", (".blf",), _lazy("blf", "read_blf"), _lazy("blf", "write_blf"),
                   "Vector binary logging format"),
        FormatSpec("trc", (".trc",), _lazy("trc", "read_trc"), _lazy("trc", "write_trc"),
                   "PEAK PCAN-View trace 1.0-2.1"),
        FormatSpec("csv", (".csv",), _lazy("csvlog", "read_csv"),
                   _lazy("csvlog", "write_csv"),
                   "python-can CSV, or the TractorHacking J1939 CSV layout"),
        FormatSpec("mf4", (".mf4",), _lazy("mf4", "read_mf4"), _lazy("mf4", "write_mf4"),
                   "ASAM MDF 4 bus logging (CAN_DataFrame)"),
        FormatSpec("mcap", (".mcap",), _lazy("mcaplog", "read_mcap"),
                   _lazy("mcaplog", "write_mcap"),
                   "MCAP: rosbag2 can_msgs/msg/Frame or gtrac-id raw frames"),
    )
}

#: Suffix (lower case, without .gz) -> format name.
SUFFIXES: dict[str, str] = {s: spec.name for spec in FORMATS.values() for s in spec.suffixes}

_SPECIFIC = {".asc", ".blf", ".trc", ".csv", ".mf4", ".mcap"}

_RE_CANDUMP = re.compile(
    rb"^\s*(\([^)]*\)\s*)?([^\s#()]+\s+)?[0-9A-Fa-f]{1,8}#(#[0-9A-Fa-f])?([0-9A-Fa-f]*|[Rr]\d?)(\s+[RT])?\s*$")
_RE_ASC_HEAD = re.compile(
    rb"^\s*(date\s+\w+|base\s+(hex|dec)|(no\s+)?internal\s+events\s+logged|begin\s+triggerblock)",
    re.I)
_RE_ASC_LINE = re.compile(rb"^\s*\d+\.\d+\s+(\d+\s+\S+\s+(Rx|Tx)\b|CANFD\s|\d+\s+ErrorFrame)", re.I)
_RE_TRC_LINE = re.compile(rb"^\s*\d+\)?\s+\d+(\.\d+)?\s+\S+")


def _suffix(name: str) -> tuple[str, bool]:
    name = name.lower()
    gz = name.endswith(".gz")
    if gz:
        name = name[:-3]
    return os.path.splitext(name)[1], gz


def _head(path: Path, size: int = 4096) -> bytes:
    try:
        with open(path, "rb") as f:
            head = f.read(size)
            if head[:2] == GZIP_MAGIC:
                f.seek(0)
                try:
                    with gzip.GzipFile(fileobj=f) as g:
                        return GZIP_MAGIC + g.read(size)
                except (OSError, EOFError):
                    return GZIP_MAGIC
            return head
    except OSError as exc:
        raise UnreadableLogError(f"cannot read: {exc.strerror or exc}", path) from None


def sniff(head: bytes) -> str | None:
    """Guess a format from the first bytes of a (decompressed) log, or None."""
    if head[:4] == b"LOGG":
        return "blf"
    if head[:8] == b"MDF     ":
        return "mf4"
    if head[:8] == b"\x89MCAP0\r\n":
        return "mcap"
    text = head[:1024]
    lines = [ln for ln in text.splitlines()[:40]]
    if len(text) == len(head) or b"\n" not in text:
        complete = lines
    else:
        complete = lines[:-1] or lines
    for ln in complete:
        s = ln.strip()
        if not s:
            continue
        if s.startswith(b";$FILEVERSION") or s.startswith(b";$STARTTIME"):
            return "trc"
        if s.lower().startswith(b"timestamp,arbitration_id,extended,remote,error,dlc,data"):
            return "csv"
        if s.startswith(b",time,pgn,priority,source,destination,data"):
            return "csv"
        if _RE_ASC_HEAD.match(s) or _RE_ASC_LINE.match(s):
            return "asc"
    body = [ln.strip() for ln in complete if ln.strip() and not ln.lstrip().startswith(b"#")]
    if body and sum(bool(_RE_CANDUMP.match(ln)) for ln in body) * 2 > len(body):
        return "candump"
    semi = [ln for ln in complete if ln.strip()]
    if semi and semi[0].lstrip().startswith(b";"):
        rest = [ln for ln in semi if not ln.lstrip().startswith(b";")]
        if not rest or _RE_TRC_LINE.match(rest[0]):
            return "trc"
    if body and _RE_TRC_LINE.match(body[0]) and b")" in body[0]:
        return "trc"
    return None


def detect_format(path: str | os.PathLike) -> str:
    """Return the format name of a log, from its content and suffix.

    Binary magics (BLF ``LOGG``, MF4 ``MDF``, MCAP) always win.  Then a specific
    suffix (``.asc``, ``.trc``, ``.csv``, ...; ``.gz`` stripped) decides; for ``.log``,
    ``.txt`` and unknown suffixes the first KB (decompressed if gzip) is sniffed;
    ``.log`` falls back to candump.  Raises UnreadableLogError for a missing or
    unreadable path, LogFormatError when nothing fits.
    """
    p = check_path(path)
    head = _head(p)
    if head[:2] == GZIP_MAGIC:
        head = head[2:]
    fmt = sniff(head[:8]) if len(head) >= 4 else None
    if fmt in ("blf", "mf4", "mcap"):
        return fmt
    names = [p.name]
    if p.is_symlink():
        names.append(p.resolve().name)
    for name in names:
        suffix, _ = _suffix(name)
        if suffix in _SPECIFIC:
            return SUFFIXES[suffix]
    fmt = sniff(head)
    if fmt is not None:
        return fmt
    for name in names:
        if _suffix(name)[0] == ".log":
            return "candump"
    if not head.strip():
        raise LogFormatError("empty file: cannot tell its log format", p)
    raise LogFormatError(
        "unknown log format (expected candump, ASC, BLF, TRC, CSV, MF4 or MCAP)", p)


def _filter_channel(chunk: FrameChunk, channel: str) -> FrameChunk:
    try:
        idx = chunk.channels.index(channel)
    except ValueError:
        idx = None
    n = len(chunk)
    if idx is None:
        keep = np.zeros(n, bool)
    else:
        keep = chunk.channel == idx
    kept = int(keep.sum())
    if kept == n:
        return chunk
    out = chunk.select(keep)
    out.records = chunk.records
    out.malformed = chunk.malformed
    out.malformed_examples = chunk.malformed_examples
    out.stopped = chunk.stopped
    out.skipped_other_channel = chunk.skipped_other_channel + (n - kept)
    return out


def read_log(path: str | os.PathLike, *, fmt: str | None = None,
             chunk_frames: int = DEFAULT_CHUNK_FRAMES,
             channel: str | None = None) -> Iterator[FrameChunk]:
    """Stream a CAN log as FrameChunks of at most ``chunk_frames`` frames.

    ``fmt`` forces a format (a key of :data:`FORMATS`), else :func:`detect_format`.
    ``channel`` keeps one bus, by its name as the log writes it (``can0``, ``1``).
    At least one chunk is yielded (an empty file gives one empty chunk); deciding
    that a log without frames is unreadable is the caller's job.
    Errors: UnreadableLogError (missing, directory, unreadable), LogFormatError.
    """
    p = check_path(path)
    if fmt is None:
        fmt = detect_format(p)
    spec = FORMATS.get(fmt)
    if spec is None:
        raise LogFormatError(f"unknown log format {fmt!r} (known: {', '.join(FORMATS)})", p)
    return _stream(spec, p, chunk_frames, channel)


def _stream(spec: FormatSpec, p: Path, chunk_frames: int,
            channel: str | None) -> Iterator[FrameChunk]:
    any_chunk = False
    for chunk in spec.reader(p, chunk_frames=chunk_frames):
        if channel is not None:
            chunk = _filter_channel(chunk, str(channel))
        any_chunk = True
        yield chunk
    if not any_chunk:  # an empty file still gives one (empty) chunk
        yield empty_chunk()


def write_log(path: str | os.PathLike, chunks: Iterable[FrameChunk] | FrameChunk,
              fmt: str | None = None, **options) -> int:
    """Write FrameChunks to a log; the format from ``fmt`` or the suffix.

    Returns the number of frames written.  ``.gz`` compresses the text formats
    (candump, ASC, TRC, CSV).  Options go to the format's writer (e.g. MCAP's
    ``style="ros2"`` and ``topic=``).
    """
    p = Path(path)
    if isinstance(chunks, FrameChunk):
        chunks = [chunks]
    if fmt is None:
        suffix, _ = _suffix(p.name)
        fmt = SUFFIXES.get(suffix)
        if fmt is None:
            raise LogFormatError(f"cannot tell the log format from the suffix {suffix!r}", p)
    spec = FORMATS.get(fmt)
    if spec is None or spec.writer is None:
        raise LogFormatError(f"cannot write log format {fmt!r}", p)
    return spec.writer(p, chunks, **options)
