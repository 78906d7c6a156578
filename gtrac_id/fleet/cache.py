"""The opt-in decode cache (``--cache DIR``): decoded logs kept as parquet, keyed by content.

A second run over the same logs reads what the first decoded instead of decoding again.
Each entry is keyed by a SHA-256 of

* the log's **content**: a SHA-256 of every byte (1 MiB at a time).  Not the file's
  name, size or mtime: a log copied, renamed, moved to another disk or restored with its
  old mtime (``cp -p``, ``rsync -a``, ``tar``) still hits, and the same cache serves every
  worker of a cluster whatever path it mounts the logs under.  That hash is computed once
  per file, not once per run: the cache remembers it under the file's **identity**
  (see *Which logs are re-read* below), so a warm run reads three 64 KiB blocks of each
  log, not the whole log;
* the **tool**: gtrac-id's version and a hash of the source of every module on the
  decode path (``gtrac_id/can/``, ``gtrac_id/decoding/``, ``bus/channels.py``,
  ``fleet/cache.py``, ``fleet/cache_keys.py``, ``geo.py``, ``kernels.py``,
  ``analysis/logdata.py``), so an edited checkout never reads entries of the old code,
  and the numpy and pyarrow versions, from their installed metadata (pyarrow names
  itself in every parquet file);
* the **DBC**: the bytes of the project DBC and of every ``--dbc`` file, in order;
* the **options that change the output**: ``--channel``, ``--source``, a user origin of
  x/y, the chunk size (chunks are parquet row groups).  ``--rate``, the output format and
  the codec are not in the key: they are made from the cached native-rate table, so one
  entry serves them all.

Which logs are re-read.  A warm run must not read every byte of every log (SHA-256 runs
at about 1.2 GB/s here, yet on 24 logs of 3 min that was a third of a warm run).  So the
cache keeps, per file, a small record ``files/ab/<identity>.json`` of the log's content
hash, under an identity made of

* the host's name, the file's absolute path, ``st_dev`` and ``st_ino``;
* its size, ``st_mtime_ns`` and ``st_ctime_ns``;

and with the record a digest of the size and of three sampled blocks (the first, the
middle and the last 64 KiB; the whole file when it is smaller than that).  A log whose
identity has a record, and whose sampled blocks still give the record's digest, takes
the recorded content hash; any other log is hashed whole (and its record written), so a
copied, moved or touched log costs one full read, then is a hit of the same entries.

Why that is safe enough: writing a file changes its mtime and its ctime, and the
ctime cannot be set back (``touch -d``, ``os.utime``, ``cp -p`` onto it all set the
ctime to *now*), so a log changed after its record was written has another identity,
unless its file system keeps no ctime or timestamps too coarse to tell the two writes
apart (FAT: 2 s; some network and FUSE file systems), the clock was set back between the
writes, or its blocks were written under the file system (a disk editor).  The sampled
blocks and the size catch most of those too; what is left is **a file rewritten in place
with the same size, mtime and ctime and the same first, middle and last 64 KiB**: its
old decode would be returned.  Delete the file's record (or the whole cache) after
such surgery.  Two hosts sharing one cache never share records (the host's name is part
of the identity).

Layout under DIR (nothing is ever written beside the logs)::

    CACHEDIR.TAG                      backup tools skip the folder (bford.org/cachedir)
    channels/ab/<key>.parquet         the native-rate channel table, as decode writes it
    channels/ab/<key>.json            its summary (written last: the entry's commit mark)
    logdata/ab/<key>.parquet          each message's samples of a selection of signals, for
                                      metrics/report (ANALYSIS_SIGNALS) and fit (REPLAY_SIGNALS)
    files/ab/<identity>.json          a log's content hash, under its identity (above)

Entries are written to a temporary name in their folder and renamed into place, so
concurrent runs (a pool, several machines on one shared folder) never see half an entry;
a damaged entry is a miss and is written again.  Nothing is evicted: delete the folder,
or its oldest files (``find DIR -type f -atime +30 -delete``), whenever you like.

The keys, the look-up and the copy of a hit are in :mod:`gtrac_id.fleet.cache_keys`,
which imports neither numpy nor pyarrow: ``decode --cache`` copies the logs the cache
holds without importing the decode path (:class:`DecodeCache` adds the decode on a
miss).  A hit writes the output from the cached table: at the native rate in the cache's codec
by a kernel copy (``copy_file_range``, a reflink where the file system offers one),
through :class:`gtrac_id.outputs.AtomicOutput` like every output, so it is a new file
with its own inode and mtime.  It is not a hard link to the entry: the output would
carry the entry's old mtime (``make`` would find it older than its log), and a tool that
then changed the output in place would change the cache entry with it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from gtrac_id.analysis.logdata import ANALYSIS_SIGNALS, LogData, read_log_data
from gtrac_id.decoding.pipeline import ChannelStream, decode_to_file, resampled_tables, table_output
from gtrac_id.decoding.rows import arrow_from_numpy, numpy_of, rows_from_arrow
from gtrac_id.decoding.table_writer import TableWriter
from gtrac_id.fleet.cache_keys import (
    CACHE_COMPRESSION,
    CACHE_SCHEMA,
    SAMPLE_BLOCK,
    CacheIndex,
    code_fingerprint,
    content_hash,
    copy_file,
    copy_table,
    dbc_fingerprint,
    file_identity,
    sampled_digest,
)
from gtrac_id.geo import LocalFrame
from gtrac_id.outputs import AtomicOutput, check_not_input

# pyarrow is imported where used: 50 ms of the start of a command that never opens the cache.

__all__ = [
    "CACHE_COMPRESSION",
    "CACHE_SCHEMA",
    "SAMPLE_BLOCK",
    "DecodeCache",
    "code_fingerprint",
    "content_hash",
    "copy_file",
    "dbc_fingerprint",
    "file_identity",
    "sampled_digest",
    "write_from_table",
]


class DecodeCache(CacheIndex):
    """The decode cache under one folder (see the module doc): the look-ups of
    :class:`~gtrac_id.fleet.cache_keys.CacheIndex` (its parameters and attributes), and
    the decode on a miss."""

    def logdata_key(self, path: str | Path, channel: str | None = None,
                    signals: Mapping[int, Sequence[str]] | None = None) -> str:
        """The key of a log's :class:`~gtrac_id.analysis.logdata.LogData` (project DBC)
        with the selection ``signals`` (default :data:`~gtrac_id.analysis.logdata.ANALYSIS_SIGNALS`)."""
        path = self.check_log(path)
        kept = {str(p): list(names) for p, names in sorted((signals or ANALYSIS_SIGNALS).items())}
        return self.key("logdata", path, {"dbc": dbc_fingerprint(), "channel": channel, "signals": kept})

    def channels(self, path: str | Path, options: Any = None, database: Any = None) -> tuple[Path, dict]:
        """A log's native-rate channel table in the cache, decoding it on a miss.

        Parameters
        ----------
        path : str or Path
            The log.
        options : DecodeOptions, optional
        database : Database, optional
            Already loaded for ``options.dbc`` (else loaded on a miss).

        Returns
        -------
        (table, summary)
            As :meth:`~gtrac_id.fleet.cache_keys.CacheIndex.cached_channels`.
        """
        found = self.cached_channels(path, options)
        if found is not None:
            self.hits += 1
            return found
        path, table, meta = self.channels_entry(path, options)
        self.misses += 1
        self.prepare(table.parent)
        # written whole under a temporary name, then renamed (gtrac_id.outputs)
        summary = decode_to_file(path, table, options=options, database=database, compression=CACHE_COMPRESSION)
        self.write_summary(meta, summary)
        return table, summary

    def summary(self, path: str | Path, options: Any = None, database: Any = None) -> dict:
        """A log's decode summary (what ``gtrac-id decode --summary-json`` writes), from the
        cache or by a decode that assembles no rows (and then cached)."""
        summary = self.cached_summary(path, options)
        if summary is not None:
            self.hits += 1
            return summary
        self.misses += 1
        path, _, meta = self.channels_entry(path, options)
        stream = ChannelStream(path, options, database)
        for _ in stream.iter_parts():
            pass
        self.write_summary(meta, stream.summary)
        return stream.summary

    def decode_to_file(self, path: str | Path, out: str | Path, *, rate_hz: float | None = None,
                       options: Any = None, database: Any = None, compression: str = "lz4",
                       kind: str | None = None) -> dict:
        """:func:`gtrac_id.decoding.pipeline.decode_to_file` through the cache: the same file, byte
        for byte, made from the cached table (a copy at the native rate and the cache's
        codec; otherwise rewritten row group by row group, or resampled).

        Returns
        -------
        dict
            The summary.
        """
        check_not_input(out, (path,))
        table, summary = self.channels(path, options, database)
        write_from_table(table, out, rate_hz=rate_hz, compression=compression, kind=kind, inputs=(path,))
        return summary

    def channel_table(self, path: str | Path, columns: Sequence[str] | None = None):
        """A log's native-rate channel table as :func:`gtrac_id.decoding.pipeline.decode`
        returns it (project DBC, default options), from the cache or decoded (then cached).

        Parameters
        ----------
        path : str or Path
            The log.
        columns : sequence of str, optional
            Only these columns (those the table has); default every column.

        Returns
        -------
        pandas.DataFrame
            ``time_s`` (s), the canonical channels (float64), ``pgn``, ``source_address``
            and the UTC ``time`` of an epoch clock, one row per decoded message sample.
        """
        import pyarrow.parquet as pq

        table, _ = self.channels(path)
        parquet = pq.ParquetFile(table)
        names = parquet.schema_arrow.names
        wanted = None if columns is None else [c for c in columns if c in names]
        return parquet.read(columns=wanted).to_pandas()

    # -- log data (metrics, report) -------------------------------------------------
    def log_data(self, path: str | Path, channel: str | None = None,
                 signals: Mapping[int, Sequence[str]] | None = None):
        """A log's :class:`~gtrac_id.analysis.logdata.LogData` with the selection
        ``signals`` (default :data:`~gtrac_id.analysis.logdata.ANALYSIS_SIGNALS`), from the
        cache or by :func:`~gtrac_id.analysis.logdata.read_log_data` (then cached)."""
        path = self.check_log(path)
        signals = signals or ANALYSIS_SIGNALS
        key = self.logdata_key(path, channel, signals)
        entry = self.entry("logdata", key, ".parquet")
        if entry.is_file():
            try:
                data = _read_log_data(entry, path)
            except Exception:  # noqa: BLE001 - a damaged entry is a miss
                data = None
            if data is not None:
                self.hits += 1
                return data
        self.misses += 1
        data = read_log_data(path, channel=channel, signals=signals)
        self.prepare(entry.parent)
        _write_log_data(data, entry)
        return data


def write_from_table(table: str | Path, out: str | Path, *, rate_hz: float | None = None,
                     compression: str = "lz4", kind: str | None = None, inputs: Any = ()) -> None:
    """Write a decode output (``.parquet`` or ``.csv``) from a decoded native-rate parquet
    file, as :func:`gtrac_id.decoding.pipeline.decode_to_file` would have written it from the log.

    ``kind`` is the format of an ``out`` without a suffix; ``out`` must be none of
    ``inputs`` (the log it was decoded from).

    Raises
    ------
    UsageError
        ``out`` is neither ``.parquet`` nor ``.csv``, or one of ``inputs``.
    """
    out, kind = table_output(out, kind)
    if kind == ".parquet" and rate_hz is None and compression == CACHE_COMPRESSION:
        copy_table(Path(table), out, inputs=inputs)
        return
    import pyarrow.parquet as pq

    with AtomicOutput(out, inputs=inputs) as target:  # whole or not at all (gtrac_id.outputs)
        src = pq.ParquetFile(table)
        epoch = _is_epoch_table(src)
        writer = TableWriter(target.native_path, kind, compression=compression, epoch=epoch)
        try:
            if rate_hz is not None:
                rows = (rows_from_arrow(src.read_row_group(i)) for i in range(src.num_row_groups))
                for piece in resampled_tables(rows, rate_hz):
                    writer.put(piece)
            else:
                for i in range(src.num_row_groups):
                    rg = src.read_row_group(i)
                    writer.put(rg.drop_columns(["time"]) if kind == ".csv" else rg)
        except BaseException:
            writer.abort()
            raise
        writer.close()


def _is_epoch_table(src) -> bool:
    """Whether a decoded parquet file's ``time`` column holds times (an epoch clock)."""
    if src.metadata.num_rows == 0 or "time" not in src.schema_arrow.names:
        return False
    first = src.read_row_group(0, columns=["time"]).column(0)
    return first.null_count < len(first)


# -- LogData as parquet: one row per message, every signal a list<float64> column -----

_LOGDATA_SCHEMA = b"gtrac-id/logdata/2"  # 2: the selection kept


def _list_column(values: list) -> Any:
    """A list<float64> column, one row per message, null where a message lacks the key.

    Built from buffers: ``pa.array`` would import pandas (0.2 s per worker process).
    """
    import pyarrow as pa


    lengths = np.array([0 if v is None else len(v) for v in values], np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
    flat = np.concatenate([np.asarray(v, np.float64) for v in values if v is not None] or [np.empty(0)])
    missing = np.array([v is None for v in values], bool)
    mask = pa.Array.from_buffers(pa.bool_(), len(values), [None, pa.py_buffer(np.packbits(missing, bitorder="little"))])
    return pa.ListArray.from_arrays(arrow_from_numpy(offsets, pa.int32()), arrow_from_numpy(flat, pa.float64()),
                                    mask=mask)


def _write_log_data(data: Any, path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq


    pgns = list(data.messages)
    names: list[str] = []
    for m in data.messages.values():
        names.extend(k for k in m if k not in names)
    cols = {"pgn": arrow_from_numpy(np.array(pgns, np.uint32), pa.uint32())}
    for name in names:
        cols[name] = _list_column([data.messages[p].get(name) for p in pgns])
    frame = data.frame
    meta = {
        "keys": {str(p): list(data.messages[p]) for p in pgns},  # each message's own order
        "frame": None if frame is None else [frame.lat0_deg, frame.lon0_deg, frame.height0_m],
        "time_span_s": list(data.time_span_s),
        "selection": None if data.selection is None else {str(p): list(v) for p, v in data.selection.items()},
    }
    table = pa.Table.from_arrays(list(cols.values()), names=list(cols))
    table = table.replace_schema_metadata({b"schema": _LOGDATA_SCHEMA, b"logdata": json.dumps(meta).encode()})

    with AtomicOutput(path) as target:
        pq.write_table(table, target.native_path, compression=CACHE_COMPRESSION)


def _read_log_data(entry: Path, log: Path):
    import pyarrow.parquet as pq


    table = pq.ParquetFile(entry).read()  # not pq.read_table: pyarrow.dataset imports pandas
    md = table.schema.metadata or {}
    if md.get(b"schema") != _LOGDATA_SCHEMA:
        return None
    meta = json.loads(md[b"logdata"])
    pgns = table.column("pgn").to_pylist()
    columns = {}
    for name in table.column_names:
        if name != "pgn":
            col = table.column(name).combine_chunks()
            columns[name] = (numpy_of(col.offsets, np.int32), numpy_of(col.values, np.float64))
    messages: dict[int, dict[str, np.ndarray]] = {}
    for row, pgn in enumerate(pgns):
        msg = {}
        for name in meta["keys"][str(pgn)]:
            offsets, values = columns[name]
            msg[name] = values[offsets[row]: offsets[row + 1]].copy()
        messages[int(pgn)] = msg
    f = meta["frame"]
    frame = None if f is None else LocalFrame(float(f[0]), float(f[1]), float(f[2]))
    span = meta["time_span_s"]
    kept = meta["selection"]
    selection = None if kept is None else {int(p): tuple(names) for p, names in kept.items()}
    return LogData(path=log, messages=messages, frame=frame, time_span_s=(float(span[0]), float(span[1])),
                   selection=selection)
