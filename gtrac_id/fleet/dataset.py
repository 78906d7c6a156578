"""The decoded logs of a fleet as one partitioned parquet dataset.

``gtrac-id decode FOLDER -o OUT/ --dataset`` writes every log's native-rate channel
table into one Hive-partitioned dataset::

    OUT/vehicle=name-A0023A00002010F0/date=2026-06-09/test=turn_20_0/real__turn_20_0.asc.gz.parquet

that ``pandas.read_parquet("OUT/")``, ``dask.dataframe.read_parquet("OUT/")``,
``pyarrow.dataset.dataset("OUT/", partitioning="hive")``, DuckDB, Spark and polars read as
one table, with ``vehicle``, ``date`` and ``test`` as columns from the folder names.

Partition values:

* ``vehicle``: the manifest entry's ``vehicle``; else ``name-<NAME>``, the 64-bit J1939
  NAME (hex) that the tractor ECU (0xF0) claimed in the log, or the lowest address that
  claimed one; ``unknown`` when the log holds no Address Claimed.
* ``date``: the UTC date of the log's first frame, for logs with an epoch clock (see
  :data:`gtrac_id.decoding.rows.EPOCH_MIN_S`); ``unknown`` for ASC and TRC logs, whose clock counts
  from the start of the recording.
* ``test``: the manifest entry's ``test``; else the test the commands show
  (:func:`gtrac_id.analysis.maneuvers.classify`: ``turn_20_0``, ``min_turn_radius``,
  ``acceleration``), else ``other``.  Classifying reads the log a second time.

A missing value is the string ``unknown``, not Hive's ``__HIVE_DEFAULT_PARTITION__``
(null): pyarrow, and so pandas and dask, cannot yet read a dictionary-typed partition
column holding nulls ("Cannot yet unify dictionaries with nulls"), and dask fails on a
partition folder with no non-null value.  Values are URI-encoded in the folder names (``/`` would make a folder), as the readers
expect.  The files hold the columns of ``gtrac-id decode`` parquet output (``time_s``,
``time``, the channels, ``pgn``, ``source_address``) and ``log``: the log's path below
the inputs' common folder, a categorical that tells the logs of a partition apart.  Each
log is one file, written under a temporary name (readers skip names that start with a
dot) and renamed into place; a log that lands in another partition than in an earlier run
is removed from the old one, so the dataset holds each log once.  How it knows which file
is its own: the dataset's index, ``OUT/.gtrac-id-dataset.json``, lists each log's file
with its size and modification time as written (:func:`update_index`, once per run); only such a file,
still as it was written, is ever removed, never another file under ``OUT/``.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import stat
import uuid
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from gtrac_id.errors import UsageError
from gtrac_id.analysis.logdata import command_profile, read_log_data
from gtrac_id.analysis.maneuvers import classify
from gtrac_id.decoding.pipeline import RELATIVE_CLOCK_FORMATS
from gtrac_id.decoding.pipeline import decode_to_file
from gtrac_id.decoding.rows import EPOCH_MIN_S
from gtrac_id.decoding.rows import arrow_from_numpy, parquet_schema, parquet_writer_options
from gtrac_id.outputs import AtomicOutput
from gtrac_id.outputs import check_not_input
from gtrac_id.outputs import replace_atomically

__all__ = [
    "UNKNOWN",
    "PARTITION_KEYS",
    "vehicle_of",
    "date_of",
    "test_of",
    "partition_folder",
    "write_dataset_file",
    "dataset_file_name",
    "decode_to_dataset",
    "INDEX_NAME",
    "read_index",
    "update_index",
    "prune_moved",
]

#: The value of a partition key that a log cannot give (see the module doc).
UNKNOWN = "unknown"
PARTITION_KEYS = ("vehicle", "date", "test")
_TECU_ADDRESS = 0xF0


def vehicle_of(summary: dict, entry: Any = None) -> str | None:
    """The ``vehicle`` partition of a log: the manifest's, else from its address claims.

    Parameters
    ----------
    summary : dict
        The decode summary (its ``nodes``).
    entry : ManifestEntry, optional
    """
    if entry is not None and entry.extra.get("vehicle") is not None:
        return str(entry.extra["vehicle"])
    nodes = [n for n in summary.get("nodes") or [] if n.get("name") and not n.get("cannot_claim")]
    if not nodes:
        return None
    tecu = [n for n in nodes if n["address"] == _TECU_ADDRESS]
    node = tecu[0] if tecu else min(nodes, key=lambda n: n["address"])
    return f"name-{node['name']}"


def date_of(summary: dict) -> str | None:
    """The UTC date (``YYYY-MM-DD``) of a log's first frame, or None for a relative clock."""
    span = summary.get("time_span_s") or {}
    start = span.get("start")
    if start is None or summary.get("format") in RELATIVE_CLOCK_FORMATS or start < EPOCH_MIN_S:
        return None
    return _dt.datetime.fromtimestamp(float(start), _dt.timezone.utc).date().isoformat()


def test_of(path: str | Path, entry: Any = None, data: Any = None) -> str:
    """The ``test`` partition of a log: the manifest's name, else what the commands show.

    Parameters
    ----------
    path : str or Path
    entry : ManifestEntry, optional
    data : LogData, optional
        The log already read (else :func:`~gtrac_id.analysis.logdata.read_log_data`).
    """
    if entry is not None and entry.test:
        return str(entry.test)

    data = read_log_data(path) if data is None else data
    seg, _ = classify(data, entry, command_profile(data))
    return seg.name or seg.test


def partition_folder(root: str | Path, values: dict[str, str | None]) -> Path:
    """``root/vehicle=.../date=.../test=...`` for these values (None: ``unknown``)."""
    parts = [f"{k}={quote(str(values[k]) if values.get(k) is not None else UNKNOWN, safe='')}" for k in PARTITION_KEYS]
    return Path(root).joinpath(*parts)


def dataset_file_name(label: str) -> str:
    """The file name of a log in the dataset: its label with folders joined by ``__``."""
    return label.replace("\\", "/").strip("/").replace("/", "__") + ".parquet"


def write_dataset_file(table: str | Path, dest: str | Path, label: str, *, compression: str = "lz4") -> int:
    """Copy a decoded native-rate parquet file into the dataset, row group by row group,
    with the ``log`` column added.

    Parameters
    ----------
    table : str or Path
        A file as ``gtrac-id decode`` writes it (e.g. the cache's).
    dest : str or Path
        The dataset file to write (its folder is created).
    label : str
        The value of ``log``.
    compression : str
        Parquet codec.

    Returns
    -------
    int
        Rows written.
    """
    src = pq.ParquetFile(table)
    base = src.schema_arrow
    log_field = pa.field("log", pa.dictionary(pa.int32(), pa.string()), nullable=False,
                         metadata={"description": "the log, below the inputs' common folder"})
    schema = parquet_schema(pa.schema([*base, log_field]))
    dest = Path(dest)
    # One value, built from buffers (pa.array would import pandas in every worker).
    text = label.encode("utf-8")
    dictionary = pa.Array.from_buffers(pa.string(), 1, [None, pa.py_buffer(np.array([0, len(text)], np.int32)),
                                                        pa.py_buffer(text)])
    rows = 0
    # a dot-name readers skip, renamed onto ``dest`` once complete (gtrac_id.outputs)
    with AtomicOutput(dest, inputs=(table,)) as target:
        with pq.ParquetWriter(target.native_path, schema, compression=compression,
                              **parquet_writer_options(schema)) as writer:
            for i in range(src.num_row_groups):
                rg = src.read_row_group(i)
                n = rg.num_rows
                log = pa.DictionaryArray.from_arrays(arrow_from_numpy(np.zeros(n, np.int32), pa.int32()), dictionary)
                writer.write_table(pa.Table.from_arrays([*rg.columns, log], schema=schema))
                rows += n
    return rows


#: The dataset's index of its own files, in the dataset folder (a dot-name readers skip).
INDEX_NAME = ".gtrac-id-dataset.json"
INDEX_SCHEMA = "gtrac-id/dataset-index/1"


def _index_path(root: Path) -> Path:
    return Path(root) / INDEX_NAME


def read_index(root: str | Path) -> dict[str, dict]:
    """The files earlier runs wrote into the dataset: label -> ``{"file": path below the
    dataset folder, "size": bytes, "mtime_ns": its modification time}``; empty without an
    index (or with one that does not parse: nothing is then removed)."""
    try:
        doc = json.loads(_index_path(Path(root)).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if not isinstance(doc, dict) or doc.get("schema") != INDEX_SCHEMA or not isinstance(doc.get("files"), dict):
        return {}
    return {str(k): v for k, v in doc["files"].items() if isinstance(v, dict) and isinstance(v.get("file"), str)}


def _own_file(root: Path, entry: dict) -> Path | None:
    """The file of an index entry if it is still the one this tool wrote: a regular file
    (not a link) three partition folders below the dataset, with the recorded size and
    modification time (a copy of the dataset made with ``cp -p``, ``rsync -a`` or
    ``shutil.copytree`` keeps both); else None (a file of the user's, or one gone)."""
    rel = Path(entry["file"])
    if rel.is_absolute() or ".." in rel.parts or len(rel.parts) != len(PARTITION_KEYS) + 1:
        return None
    if not all(part.startswith(f"{key}=") for part, key in zip(rel.parts, PARTITION_KEYS)):
        return None
    path = root / rel
    try:
        st = os.lstat(path)
    except OSError:
        return None
    if not stat.S_ISREG(st.st_mode) or st.st_size != entry.get("size") or st.st_mtime_ns != entry.get("mtime_ns"):
        return None
    return path


def update_index(root: str | Path, written: dict[str, str | Path]) -> list[Path]:
    """Record this run's files in the dataset's index and remove the files earlier runs
    wrote for the same logs in other partitions (a log whose partition changed).

    Only files the index lists, that are still the files written then (size and
    modification time, regular files in partition folders), are ever removed: nothing
    else under the dataset folder is touched, and a dataset without an index loses nothing.

    Parameters
    ----------
    root : str or Path
        The dataset folder.
    written : dict of str to path
        Each log's label and the file this run wrote for it.

    Returns
    -------
    list of Path
        The files removed.
    """

    root = Path(root)
    with _index_lock(root):
        index = read_index(root)
        removed = []
        for label, file in written.items():
            path = Path(file)
            rel = Path(os.path.relpath(os.path.abspath(path), os.path.abspath(root)))
            old = index.get(label)
            if old is not None and Path(old["file"]) != rel:
                own = _own_file(root, old)
                if own is not None:
                    own.unlink(missing_ok=True)
                    removed.append(own)
            st = os.lstat(path)
            index[label] = {"file": rel.as_posix(), "size": st.st_size, "mtime_ns": st.st_mtime_ns}
        doc = {"schema": INDEX_SCHEMA, "files": dict(sorted(index.items()))}
        replace_atomically(_index_path(root), json.dumps(doc, indent=1) + "\n")
    return removed


def prune_moved(root: str | Path, written: dict[str, str | Path]) -> list[Path]:
    """Former name of :func:`update_index` (it no longer walks the dataset)."""
    return update_index(root, written)


class _index_lock:
    """An exclusive lock of the dataset's index (``flock`` of the dataset folder itself),
    so that runs sharing a dataset do not lose each other's entries; none on Windows."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.fd = -1

    def __enter__(self) -> None:
        try:
            import fcntl  # deferred: POSIX only (elsewhere the index is not locked)
        except ImportError:
            return
        self.root.mkdir(parents=True, exist_ok=True)
        self.fd = os.open(self.root, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX)
        except OSError:  # a file system without locks (some network ones): unlocked
            pass

    def __exit__(self, *exc) -> None:
        if self.fd >= 0:
            os.close(self.fd)  # releases the lock
            self.fd = -1


def decode_to_dataset(item: tuple[str | Path, str], *, root: str | Path, options: Any = None, manifest: Any = None,
                      cache: Any = None, compression: str = "lz4", base: str | None = None) -> dict:
    """Decode one log into the dataset under ``root``: the per-log work of ``--dataset``.

    Parameters
    ----------
    item : (log, label)
        The log and its ``log`` value (its path below the inputs' common folder).
    root : str or Path
        The dataset folder.
    options : DecodeOptions, optional
    manifest : Manifest, optional
        Gives ``vehicle`` and ``test`` where its entry for the log has them.
    cache : DecodeCache, optional
        Take the decoded table (and the log data to classify the test) from it.
    compression : str
    base : str, optional
        The folder relative paths are relative to (the command's; workers may run elsewhere).

    Returns
    -------
    dict
        The decode summary (``log`` as given), with ``dataset``: the file written, its
        partition values and rows.
    """
    given, label = Path(item[0]), str(item[1])
    log = given if base is None or given.is_absolute() else Path(base) / given
    root = Path(root) if base is None or Path(root).is_absolute() else Path(base) / root
    if root.exists() and not root.is_dir():
        raise UsageError("--dataset needs -o to name a folder", root)
    entry = manifest.entry_for(log) if manifest is not None else None
    tmp = None
    try:
        if cache is not None:
            table, summary = cache.channels(log, options)
        else:
            tmp = root / f".decode-{uuid.uuid4().hex}.parquet"
            root.mkdir(parents=True, exist_ok=True)
            summary = decode_to_file(log, tmp, options=options)
            table = tmp
        data = None
        if entry is None or not entry.test:
            data = cache.log_data(log) if cache is not None else None
        values = {"vehicle": vehicle_of(summary, entry), "date": date_of(summary), "test": test_of(log, entry, data)}
        dest = partition_folder(root, values) / dataset_file_name(label)

        check_not_input(dest, (log,))
        rows = write_dataset_file(table, dest, label, compression=compression)
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
    summary["log"] = str(given)
    summary["dataset"] = {"file": str(dest), **values, "rows": rows}
    return summary
