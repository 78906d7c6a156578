"""Write decoded chunks to parquet or CSV: the sink, its matrix buffers, a writer thread.

:class:`TableSink` opens the file and writes tables or chunk rows to it (the ``time``
column of parquet added on the way); :class:`TableWriter` runs a sink in a background
thread, so that writing a chunk overlaps with reading and decoding the next,; the
chunks are assembled in the matrices of a :class:`~gtrac_id.decoding.buffers.MatrixPool`.
:mod:`gtrac_id.decoding.writer_process` runs the same sink in a process of its own.
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path

from gtrac_id.decoding.buffers import MatrixPool
from gtrac_id.decoding.rows import (
    EPOCH_MIN_S,
    ChannelRows,
    RowParts,
    arrow_schema,
    parquet_schema,
    parquet_table,
    parquet_writer_options,
)

__all__ = ["MatrixPool", "TableSink", "TableWriter", "parquet_file_writer"]


def parquet_file_writer(path: Path, schema, **options):
    """A parquet writer of ``path``: pyarrow's Cython ``_parquet.ParquetWriter`` given
    exactly what ``pyarrow.parquet.ParquetWriter`` would give it for a local path, else
    (another pyarrow, whose private class takes other arguments) that public wrapper.

    Why: ``import pyarrow.parquet`` also imports pyarrow.fs and the dataset machinery,
    15-20 ms of the decode writer's start-up, which is on the decode's critical path.
    The files are byte for byte the same (tests/test_process_writer.py).
    """
    try:
        from pyarrow import _parquet

        return _parquet.ParquetWriter(str(path), schema, version="2.6", use_deprecated_int96_timestamps=False,
                                      writer_engine_version="V2",
                                      use_compliant_nested_type=True, store_schema=True, **options)
    except (ImportError, AttributeError, TypeError):
        import pyarrow.parquet as pq

        return pq.ParquetWriter(path, schema, **options)


class TableSink:
    """An open parquet or CSV output that tables and chunk rows are written to.

    Parameters
    ----------
    path : Path or str
        The file, written in place: callers give the temporary file of a
        :class:`gtrac_id.outputs.AtomicOutput` (its ``native_path``) and commit it.
    kind : {'.parquet', '.csv'}
    compression : str
        Parquet codec.
    epoch : bool, optional
        Whether ``time_s`` holds epoch seconds (parquet's ``time`` column is then that
        instant, else null); None: from the first row's time (:data:`EPOCH_MIN_S`).
    """

    def __init__(self, path: Path, kind: str, compression: str = "lz4", epoch: bool | None = None) -> None:
        self.path = path
        self.kind = kind
        self.compression = compression
        self.epoch = epoch
        self._writer = None
        self._schemas = None  # (a table's schema, its parquet_schema)

    def open(self, schema=None) -> None:
        """Open the file with ``schema`` (default: the native decoded table's), once."""
        if self._writer is not None:
            return
        if self.kind == ".parquet":
            schema = parquet_schema() if schema is None else schema
            # No dictionary pages for the float channels (they rarely repeat).  LZ4
            # (LZ4_RAW) by default: measured on a 1M-frame decode it is the fastest
            # codec (0.39 s against snappy 0.47, zstd 0.49, none 0.46 with 200 MB of
            # output) and pyarrow, pandas, polars, DuckDB and Spark 3.3+ read it.
            self._writer = parquet_file_writer(self.path, schema, compression=self.compression,
                                               **parquet_writer_options(schema))
        else:
            import pyarrow.csv as pacsv

            self._writer = pacsv.CSVWriter(self.path, arrow_schema() if schema is None else schema)

    def write(self, item) -> None:
        """Write a :class:`ChannelRows` or a pyarrow Table (in :func:`arrow_schema`, or
        already in :func:`parquet_schema`)."""
        table = item.to_arrow() if isinstance(item, ChannelRows) else item
        if self.kind == ".parquet":
            if self._schemas is None or not self._schemas[0].equals(table.schema, check_metadata=True):
                # made once: with its pandas metadata it is 0.3 ms a chunk
                self._schemas = (table.schema, parquet_schema(table.schema))
            table = parquet_table(table, self._is_epoch(table), self._schemas[1])
        self.open(table.schema)
        self._writer.write_table(table)

    def close(self) -> None:
        """Close the file (opened with the native schema if nothing was written)."""
        self.open()
        self._writer.close()

    def abandon(self) -> None:
        """Close the file if it is open, after an error (so that it can be removed, also
        on Windows); errors of the close itself are dropped."""
        if self._writer is not None:
            try:
                self._writer.close()
            except Exception:  # noqa: BLE001 - the first error is the one reported
                pass

    def _is_epoch(self, table) -> bool:
        if self.epoch is None and table.num_rows and "time" not in table.column_names:
            self.epoch = bool(table.column("time_s")[0].as_py() >= EPOCH_MIN_S)
        return bool(self.epoch)


class TableWriter:
    """Write Arrow tables to parquet or CSV in a background thread.

    ``put(rows)`` hands a chunk over (blocking while the previous one is still queued),
    so converting and writing a chunk overlaps with reading and decoding the next.
    Once written, a chunk's matrix buffer goes back to ``pool``.
    """

    def __init__(self, path: Path, kind: str, pool: MatrixPool | None = None, compression: str = "lz4",
                 epoch: bool | None = None, native: bool = False) -> None:
        self.sink = TableSink(path, kind, compression, epoch)
        self.pool = pool
        # ``native``: the tables will be in :func:`arrow_schema`, so the file can be opened
        # (schema, pandas metadata, writer) in the thread before the first chunk is decoded.
        self.native = native
        self._queue: queue.Queue = queue.Queue(maxsize=1)
        self._error: BaseException | None = None
        self._aborted = False
        self._thread = threading.Thread(target=self._run, name="gtrac-id-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:  # the writer's imports (and file) while the main thread reads the first chunk
            if self.sink.kind == ".parquet":
                import pyarrow  # noqa: F401

                if self.native:
                    self.sink.open()
        except BaseException as exc:  # handed to the caller in put() / close()
            self._error = exc
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self._error is not None or self._aborted:
                continue
            if isinstance(item, RowParts):
                try:
                    item = item.build()
                except BaseException as exc:
                    self._error = exc
                    continue
            try:
                self.sink.write(item)
            except BaseException as exc:  # handed to the caller in close()
                self._error = exc
            finally:
                if isinstance(item, ChannelRows) and self.pool is not None:
                    self.pool.release(item.buffer)

    def put(self, item) -> None:
        """Queue a RowParts, a ChannelRows or a pyarrow Table for writing."""
        if self._error is not None:
            raise self._error
        self._queue.put(item)

    def abort(self) -> None:
        """Stop after an error of the caller: write nothing more and close the file."""
        self._aborted = True
        self._queue.put(None)
        self._thread.join()
        self.sink.abandon()

    def close(self) -> None:
        """Write what is queued, close the file and re-raise a writer error."""
        self._queue.put(None)
        self._thread.join()
        if self._error is not None:
            self.sink.abandon()
            raise self._error
        self.sink.close()
