"""The decode cache's keys and entries, and its look-up: everything a warm run needs.

What a key is made of, which logs are re-read and the layout of the folder are in
:mod:`gtrac_id.fleet.cache` (the module doc).  This module holds the part of the cache
that finds an entry and copies it out, and imports neither numpy nor pyarrow nor the
decode path: a ``decode --cache`` run whose logs are all in the cache never loads them
(their import alone was half of a warm run: 0.2 s of 0.39 s on 24 logs of 3 min).
:class:`~gtrac_id.fleet.cache.DecodeCache` adds the decode on a miss.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import platform
import struct
from functools import lru_cache
from importlib import import_module
from pathlib import Path
from typing import Any

import gtrac_id
from gtrac_id.can.dbc import project_dbc_path, read_dbc_bytes
from gtrac_id.decoding.options import DecodeOptions
from gtrac_id.errors import GtracError, UnreadableLogError
from gtrac_id.outputs import AtomicOutput, make_folder, replace_atomically

__all__ = [
    "CACHE_COMPRESSION",
    "CACHE_SCHEMA",
    "SAMPLE_BLOCK",
    "CacheIndex",
    "code_fingerprint",
    "content_hash",
    "copy_file",
    "copy_table",
    "dbc_fingerprint",
    "file_identity",
    "readable_parquet",
    "sampled_digest",
]

#: Version of the cache's layout (part of every key).
CACHE_SCHEMA = 1
#: Codec of the cached tables: decode's default, so that a hit is a file copy.
CACHE_COMPRESSION = "lz4"
_HASH_BLOCK = 1 << 20
#: Size of each of the three blocks (first, middle, last) a known log's check reads.
SAMPLE_BLOCK = 64 << 10
_TAG = "Signature: 8a477f597d28d172789f06886806bc55\n# gtrac-id decode cache (--cache); safe to delete.\n"

# The modules whose code decides what a decoded table holds (below gtrac_id/).
_CODE_DIRS = ("can", "decoding")
_CODE_FILES = ("bus/channels.py", "fleet/cache.py", "fleet/cache_keys.py", "geo.py", "kernels.py", "analysis/logdata.py")


def content_hash(path: str | Path) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB blocks (hex).

    Raises
    ------
    UnreadableLogError
        The file is missing or cannot be read.
    """
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            while block := f.read(_HASH_BLOCK):
                h.update(block)
    except OSError as exc:
        raise UnreadableLogError(f"cannot read: {exc.strerror or exc}", path) from None
    return h.hexdigest()


def sampled_digest(path: str | Path, size: int) -> str:
    """SHA-256 of a file's size and its first, middle and last :data:`SAMPLE_BLOCK` bytes
    (all of it when it is no larger than three blocks), hex.

    Raises
    ------
    UnreadableLogError
        The file cannot be read.
    """
    h = hashlib.sha256(b"%d\0" % size)
    try:
        with open(path, "rb") as f:
            if size <= 3 * SAMPLE_BLOCK:
                h.update(f.read())
            else:
                for offset in (0, (size - SAMPLE_BLOCK) // 2, size - SAMPLE_BLOCK):
                    f.seek(offset)
                    h.update(f.read(SAMPLE_BLOCK))
    except OSError as exc:
        raise UnreadableLogError(f"cannot read: {exc.strerror or exc}", path) from None
    return h.hexdigest()


def file_identity(path: str | Path, st: os.stat_result | None = None) -> str:
    """The key of a log's record in ``files/``: host, absolute path, device, inode, size,
    mtime and ctime (ns), hashed (hex)."""
    st = st if st is not None else os.stat(path)
    doc = [CACHE_SCHEMA, _HOST, os.path.abspath(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns,
           st.st_ctime_ns]
    return hashlib.sha256(json.dumps(doc).encode()).hexdigest()


_HOST = platform.node()


def read_record(path: Path, sample: str) -> str | None:
    """The content hash a record holds, if it is whole and its sample digest is ``sample``."""
    try:
        doc = json.loads(path.read_bytes())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("sample") != sample:
        return None
    content = doc.get("content")
    if not isinstance(content, str) or len(content) != 64:
        return None
    return content


def installed_version(name: str) -> str:
    """The version of an installed distribution, from its metadata (without importing
    it: numpy and pyarrow cost 0.2 s, their metadata a few ms); where it has no metadata
    (a vendored copy, a source tree on the path), its ``__version__``."""
    from importlib.metadata import PackageNotFoundError, version  # deferred: 20 ms, for a key only

    try:
        return version(name)
    except PackageNotFoundError:
        return str(import_module(name).__version__)


@lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """A hash of gtrac-id's version, the decode path's source files and numpy/pyarrow versions."""
    root = Path(__file__).resolve().parent.parent  # gtrac_id/
    files = sorted(f for d in _CODE_DIRS for f in (root / d).rglob("*.py"))
    files += [root / f for f in _CODE_FILES]
    numpy, pyarrow = installed_version("numpy"), installed_version("pyarrow")
    h = hashlib.sha256(f"gtrac-id {gtrac_id.__version__} numpy {numpy} pyarrow {pyarrow}\0".encode())
    for f in files:
        h.update(f.relative_to(root).as_posix().encode() + b"\0")
        try:
            h.update(f.read_bytes())
        except OSError:  # a zipped install: the version has to do
            pass
        h.update(b"\0")
    return h.hexdigest()


def dbc_fingerprint(extra_dbc: Any = ()) -> str:
    """A hash of the project DBC and the extra DBC files, in order.

    Raises
    ------
    DbcError
        A DBC file cannot be read (as loading it would).
    """
    h = hashlib.sha256()
    for p in (project_dbc_path(), *map(Path, extra_dbc)):
        h.update(hashlib.sha256(read_dbc_bytes(p)).digest())
    return h.hexdigest()


def options_doc(options: Any) -> dict:
    frame = options.frame
    return {
        "channel": options.channel,
        "sources": sorted([int(k), int(v)] for k, v in options.sources.items()),
        "frame": None if frame is None else [repr(frame.lat0_deg), repr(frame.lon0_deg), repr(frame.height0_m)],
        "chunk_frames": int(options.chunk_frames),
    }


def readable_parquet(path: Path) -> bool:
    """Whether a cached table is there and whole: a parquet file that starts and ends
    with its magic and whose footer length fits in it (an entry is renamed into place
    complete, so this catches what damages it after: truncation, a file of other bytes)."""
    try:
        with open(path, "rb") as f:
            head = f.read(4)
            size = f.seek(0, os.SEEK_END)
            if head != _PARQUET_MAGIC or size < 12:
                return False
            f.seek(size - 8)
            tail = f.read(8)
    except OSError:
        return False
    (footer,) = struct.unpack("<I", tail[:4])
    return tail[4:] == _PARQUET_MAGIC and footer + 12 <= size


_PARQUET_MAGIC = b"PAR1"


def copy_table(table: Path, out: str | Path, *, inputs: Any = ()) -> None:
    """Write ``out`` as a copy of the cached table (:func:`copy_file`), whole or not at
    all (:class:`gtrac_id.outputs.AtomicOutput`); ``out`` must be none of ``inputs``."""
    with AtomicOutput(out, inputs=inputs) as target:
        with open(table, "rb") as src_file:
            copy_file(src_file, target.fd)


def copy_file(src: Any, fd: int) -> None:
    """Copy an open file, from its start, to the file descriptor ``fd`` (at its position):
    in the kernel where the OS can (``copy_file_range``: a reflink on btrfs and XFS;
    ``sendfile``), else through a 1 MiB buffer."""
    size = os.fstat(src.fileno()).st_size
    done = 0
    for call in ("copy_file_range", "sendfile"):
        func = getattr(os, call, None)
        if func is None:
            continue
        try:
            while done < size:
                if call == "sendfile":
                    n = func(fd, src.fileno(), done, size - done)
                else:
                    n = func(src.fileno(), fd, size - done, done)
                if n == 0:
                    break
                done += n
            if done >= size:
                return
        except OSError as exc:
            if exc.errno not in (errno.EXDEV, errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP, errno.ENOTSUP,
                                 errno.EBADF):
                raise
    src.seek(done)
    while block := src.read(_HASH_BLOCK):
        view = memoryview(block)
        while view:
            view = view[os.write(fd, view):]


class CacheIndex:
    """The entries of the decode cache under one folder: keys, look-ups and records,
    without the decode (:class:`~gtrac_id.fleet.cache.DecodeCache` adds it).

    Parameters
    ----------
    root : str or Path
        The cache folder (created on first write).

    Attributes
    ----------
    hits, misses : int
        Look-ups of this object that found an entry, or decoded.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(os.path.abspath(root))
        self.hits = 0
        self.misses = 0
        self._content: dict[tuple, str] = {}

    def __getstate__(self) -> dict:  # workers start with their own counters
        return {"root": self.root}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["root"])

    # -- keys -------------------------------------------------------------------
    def content_of(self, path: Path) -> str:
        """The log's content hash: remembered under its identity (module doc), else hashed."""
        content, ident, record, sample = self.remembered(path)
        if content is None:
            content = content_hash(path)
            try:
                self.prepare(record.parent)
                replace_atomically(record, json.dumps({"content": content, "sample": sample}).encode())
            except OSError:  # a read-only cache still serves; the log is hashed again next time
                pass
        self._content[ident] = content
        return content

    def remembered(self, path: Path) -> tuple[str | None, str, Path, str]:
        """(the content hash remembered under the log's identity, or None; the identity;
        its record's path; the log's sampled digest): a stat and three blocks, no hash."""
        try:
            st = os.stat(path)
        except OSError as exc:
            raise UnreadableLogError(f"cannot read: {exc.strerror or exc}", path) from None
        ident = file_identity(path, st)
        record = self.entry("files", ident, ".json")
        if ident in self._content:  # one run asks once per log for several entries
            return self._content[ident], ident, record, ""
        sample = sampled_digest(path, st.st_size)
        content = read_record(record, sample)
        if content is not None:
            self._content[ident] = content
        return content, ident, record, sample

    def key(self, kind: str, path: Path, doc: dict) -> str:
        body = {"schema": CACHE_SCHEMA, "kind": kind, "code": code_fingerprint(),
                "content": self.content_of(path), **doc}
        return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()

    def channels_key(self, path: str | Path, options: Any = None) -> str:
        """The key of a log's channel table and summary under ``options`` (DecodeOptions)."""
        options = options or DecodeOptions()
        path = self.check_log(path)
        return self.key("channels", path, {"dbc": dbc_fingerprint(options.dbc), **options_doc(options)})

    def entry(self, kind: str, key: str, suffix: str) -> Path:
        return self.root / kind / key[:2] / f"{key}{suffix}"

    @staticmethod
    def check_log(path: str | Path) -> Path:
        path = Path(path)
        if path.is_dir():
            raise UnreadableLogError("is a folder, not a log", path)
        if not path.exists():
            raise UnreadableLogError("no such file or folder", path)
        return path

    def prepare(self, folder: Path) -> None:
        """Make an entry's folder, and the cache's CACHEDIR.TAG on first use."""
        make_folder(folder)  # a --cache that names a file: 'DIR: Not a directory
        tag = self.root / "CACHEDIR.TAG"
        if not tag.exists():
            try:
                replace_atomically(tag, _TAG.encode())
            except OSError:
                pass

    @staticmethod
    def read_summary(path: Path, log: Path) -> dict | None:
        try:
            summary = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if not isinstance(summary, dict):
            return None
        summary["log"] = str(log)  # the summary names the log it was asked for
        return summary

    def write_summary(self, path: Path, summary: dict) -> None:
        self.prepare(path.parent)
        replace_atomically(path, json.dumps(summary, allow_nan=False).encode("utf-8"))

    # -- look-ups -------------------------------------------------------------------
    def channels_entry(self, path: str | Path, options: Any = None) -> tuple[Path, Path, Path]:
        """(the log, checked; the entry of its channel table; the entry of its summary)
        under ``options``: where they are or would be written."""
        path = self.check_log(path)
        key = self.channels_key(path, options)
        return path, self.entry("channels", key, ".parquet"), self.entry("channels", key, ".json")

    def cached_channels(self, path: str | Path, options: Any = None) -> tuple[Path, dict] | None:
        """A log's native-rate channel table and summary if the cache holds them, else
        None (no decode, nothing counted).

        Returns
        -------
        table : Path
            The cached parquet file (what ``decode_to_file(path, OUT.parquet)`` writes);
            read it, never change it.
        summary : dict
            The decode summary, ``log`` set to ``path``.
        """
        path, table, meta = self.channels_entry(path, options)
        summary = self.read_summary(meta, path) if readable_parquet(table) else None
        return None if summary is None else (table, summary)

    def has_channels(self, path: str | Path, options: Any = None) -> bool:
        """Whether a log's channel table and summary are in the cache (a look-up, no decode):
        for a caller that would start worker processes only for logs still to decode.  A
        log this cache has not seen under its identity is not hashed here (False): the
        decode that follows hashes it, and still finds a copy of a cached log."""
        return self.remembered(Path(path))[0] is not None and self.cached_channels(path, options) is not None

    def cached_summary(self, path: str | Path, options: Any = None) -> dict | None:
        """A log's decode summary if the cache holds it (with or without its table: a
        summary-only decode keeps the summary alone), else None; ``log`` set to ``path``."""
        path, _, meta = self.channels_entry(path, options)
        return self.read_summary(meta, path)

    def copy_hit(self, item: tuple[str | Path, Path | None], options: Any = None) -> dict | None:
        """The output of one ``(log, out)`` of a native-rate parquet decode, copied from
        the cache, and its summary (``log`` as given); None when the cache does not hold
        the log (or cannot tell without hashing it whole), so that the caller decodes it.
        ``out`` None: the summary alone.  ``out`` must not be the log (UsageError)."""
        log, out = item
        try:
            if self.remembered(Path(log))[0] is None:
                return None
            if out is None:
                summary = self.cached_summary(log, options)
            else:
                found = self.cached_channels(log, options)
                summary = None if found is None else found[1]
        except GtracError:  # unreadable here: the decode says so, in its words
            return None
        if summary is None:
            return None
        if out is not None:
            copy_table(found[0], out, inputs=(log,))
        self.hits += 1
        summary["log"] = str(Path(log))
        return summary
