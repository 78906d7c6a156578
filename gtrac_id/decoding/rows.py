"""Channel rows of a decoded chunk and their Arrow and parquet form.

A chunk's rows are a dense (channels x rows) float64 matrix, NaN where a row's message
does not carry a channel: the layout of the decoded table itself, which parquet writes
fastest (no definition levels) and every reader sees as NaN.  In streaming decodes the
matrices come from a small ring of buffers that are reused from chunk to chunk, so the
memory is touched once (fresh pages cost more than the fill) and stays flat.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtrac_id import kernels
from gtrac_id.bus.channels import CANONICAL_CHANNELS

from gtrac_id.decoding.buffers import MatrixPool

__all__ = [
    "ChannelRows",
    "RowParts",
    "arrow_schema",
    "arrow_from_numpy",
    "empty_columns",
    "COLUMN_UNITS",
    "EPOCH_MIN_S",
    "epoch_ns",
    "parquet_schema",
    "parquet_table",
    "pandas_metadata",
    "rows_from_arrow",
    "numpy_of",
    "parquet_writer_options",
]

CHANNEL_INDEX = {name: i for i, name in enumerate(CANONICAL_CHANNELS)}

#: Unit of each numeric column of decoded tables (parquet field metadata ``unit``).
COLUMN_UNITS: dict[str, str] = {
    "time_s": "s",
    "front_axle_angle_deg": "deg",
    "rear_axle_angle_deg": "deg",
    "front_axle_angle_cmd_deg": "deg",
    "rear_axle_angle_cmd_deg": "deg",
    "engine_speed_rpm": "rpm",
    "engine_torque_pct": "%",
    "engine_reference_torque_nm": "N m",
    "wheel_speed_mps": "m/s",
    "ground_speed_mps": "m/s",
    "speed_cmd_mps": "m/s",
    "lat_deg": "deg",
    "lon_deg": "deg",
    "x_m": "m",
    "y_m": "m",
    "heading_deg": "deg",
    "course_deg": "deg",
    "sog_mps": "m/s",
    "yaw_rate_dps": "deg/s",
    "ax_mps2": "m/s^2",
    "ay_mps2": "m/s^2",
    "drive_speed_ratio": "1",
    "front_wheel_speed_radps": "rad/s",
    "rear_wheel_speed_radps": "rad/s",
    "curvature_cmd_per_m": "1/m",
    "curvature_per_m": "1/m",
}

#: A log whose first timestamp is at least this (1973-03-03) keeps epoch seconds; below
#: it the clock counts from the start of the recording (ASC, TRC, TractorHacking CSV,
#: or a logger without a real-time clock), so there is no UTC time to give.
EPOCH_MIN_S = 1e8


@dataclass
class ChannelRows:
    """The canonical-channel rows of one chunk of a log, in bus order.

    Attributes
    ----------
    time_s : ndarray of float64, shape (n,)
        The log's own timestamps, s.
    pgn : ndarray of uint32, shape (n,)
        The PGN of each row's message.
    source_address : ndarray of uint8, shape (n,)
    matrix : ndarray of float64, shape (len(CANONICAL_CHANNELS), n)
        One row per canonical channel (in CANONICAL_CHANNELS order); NaN where the row's
        message does not carry the channel, or sent 'not available' or 'error'.
    carried : frozenset of str
        The channels some message of the chunk carries.
    """

    time_s: np.ndarray
    pgn: np.ndarray
    source_address: np.ndarray
    matrix: np.ndarray
    carried: frozenset
    buffer: object | None = None  # the pool buffer behind ``matrix``, if any

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    def channel(self, name: str) -> np.ndarray:
        """One channel, float64, shape (n,) (a view: copy it to keep it)."""
        return self.matrix[CHANNEL_INDEX[name]]

    def to_numpy(self) -> dict[str, np.ndarray]:
        """All columns as fresh numpy arrays: time_s, every canonical channel, pgn, source_address."""
        cols = {"time_s": self.time_s.copy()}
        cols.update({name: self.matrix[i].copy() for i, name in enumerate(CANONICAL_CHANNELS)})
        cols["pgn"] = self.pgn.copy()
        cols["source_address"] = self.source_address.copy()
        return cols

    def samples(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """The finite samples of every carried channel: name -> (time_s, value)."""
        out = {}
        for name in self.carried:
            v = self.matrix[CHANNEL_INDEX[name]]
            ok = np.isfinite(v)
            out[name] = (self.time_s[ok], v[ok])
        return out

    def to_arrow(self):
        """A pyarrow Table over the same memory (no copy), in :func:`arrow_schema`."""
        import pyarrow as pa

        f64 = pa.float64()
        arrays = [arrow_from_numpy(self.time_s, f64)]
        arrays += [arrow_from_numpy(self.matrix[i], f64) for i in range(len(CANONICAL_CHANNELS))]
        arrays.append(arrow_from_numpy(self.pgn, pa.uint32()))
        arrays.append(arrow_from_numpy(self.source_address, pa.uint8()))
        return pa.Table.from_arrays(arrays, schema=arrow_schema())


class RowParts:
    """A chunk's decoded samples per message, not yet put into rows.

    ``parts`` is a list of ``(time_s, pgn, source_address, frame_index, channels)`` per
    message: sample times (n,), the PGN, sources (n,), the index in the chunk of the
    frame that carried or completed each sample (n,), and the channel arrays (n,).
    :meth:`build` assembles the :class:`ChannelRows`; it is deferred so the writer
    thread can do it while the next chunk decodes.
    """

    def __init__(self, parts: list, n_frames: int, pool: MatrixPool) -> None:
        self.parts = parts
        self.n_frames = n_frames
        self.pool = pool

    def build(self) -> ChannelRows:
        """Rows in bus order: each sample's row is the rank of its frame among the
        chunk's frames that carry channels (no sort needed)."""
        names = frozenset(name for p in self.parts for name in p[4])
        ext = kernels.extension()
        if ext is not None:
            # one pass per channel, GIL released; writes every cell, so the buffer
            # needs no NaN beforehand and no reset afterwards
            parts = tuple((np.ascontiguousarray(t, np.float64), int(p), np.ascontiguousarray(s, np.uint8),
                           np.ascontiguousarray(fi, np.int64),
                           np.fromiter((CHANNEL_INDEX[name] for name in chans), np.int64, len(chans)),
                           tuple(np.ascontiguousarray(v, np.float64) for v in chans.values()))
                          for t, p, s, fi, chans in self.parts)
            rows = sum(len(p[3]) for p in parts)  # at most: frames with two samples (none) share a row
            matrix, buffer = self.pool.take(rows, fill=False)
            time_s = np.empty(rows)
            pgn = np.empty(rows, np.uint32)
            sa = np.empty(rows, np.uint8)
            full = matrix if buffer is None else buffer.flat  # (channels x stride), C-contiguous
            stride = matrix.strides[0] // matrix.itemsize
            total = ext.assemble_rows(self.n_frames, parts, time_s, pgn, sa, full, stride)
            return ChannelRows(time_s[:total], pgn[:total], sa[:total], matrix[:, :total], names, buffer)
        carried = np.zeros(self.n_frames, bool)
        for p in self.parts:
            carried[p[3]] = True
        rank = np.cumsum(carried, dtype=np.int64) - 1
        total = int(rank[-1]) + 1 if self.n_frames else 0
        time_s = np.empty(total)
        pgn = np.empty(total, np.uint32)
        sa = np.empty(total, np.uint8)
        matrix, buffer = self.pool.take(total)
        for t, p, s, fi, chans in self.parts:
            rows = rank[fi]
            time_s[rows] = t
            pgn[rows] = p
            sa[rows] = s
            cis = [CHANNEL_INDEX[name] for name in chans]
            for ci, v in zip(cis, chans.values()):
                matrix[ci, rows] = v
            if buffer is not None:
                buffer.dirty.append((cis, rows))  # what to set back to NaN when the buffer is reused
        return ChannelRows(time_s, pgn, sa, matrix, names, buffer)


def arrow_from_numpy(values: np.ndarray, type_):
    """Wrap a contiguous numpy array as an Arrow array without copying it.

    ``pa.array`` would also work but asks whether pandas is installed, which imports it
    (0.2 s of start-up on the decode path).
    """
    import pyarrow as pa

    values = np.ascontiguousarray(values, dtype=type_.to_pandas_dtype())
    return pa.Array.from_buffers(type_, values.shape[0], [None, pa.py_buffer(values)], null_count=0)


def arrow_schema():
    """Schema of decoded tables: time_s, the canonical channels, pgn, source_address."""
    import pyarrow as pa

    fields = [pa.field("time_s", pa.float64(), nullable=False)]
    fields += [pa.field(name, pa.float64(), nullable=False) for name in CANONICAL_CHANNELS]
    fields += [pa.field("pgn", pa.uint32(), nullable=False), pa.field("source_address", pa.uint8(), nullable=False)]
    return pa.schema(fields)


def empty_columns() -> dict[str, np.ndarray]:
    """The columns of a decoded table with no rows."""
    cols = {"time_s": np.empty(0)}
    cols.update({name: np.empty(0) for name in CANONICAL_CHANNELS})
    cols["pgn"] = np.empty(0, np.uint32)
    cols["source_address"] = np.empty(0, np.uint8)
    return cols


def numpy_of(column, dtype) -> np.ndarray:
    """A column (pyarrow Array or ChunkedArray, no nulls) as numpy, without importing pandas.

    ``to_numpy()`` of pyarrow imports pandas (0.2 s of start-up on the decode path); a
    column of one chunk is viewed in place, others are concatenated.
    """
    chunks = column.chunks if hasattr(column, "chunks") else [column]
    dtype = np.dtype(dtype)
    parts = [np.frombuffer(c.buffers()[1], dtype, count=len(c), offset=c.offset * dtype.itemsize) for c in chunks]
    if not parts:
        return np.empty(0, dtype)
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def rows_from_arrow(table) -> ChannelRows:
    """The :class:`ChannelRows` of a table in :func:`arrow_schema` (a row group read back
    from a decoded parquet file): the inverse of :meth:`ChannelRows.to_arrow`.

    ``carried`` holds the channels with at least one finite value (a channel that the
    chunk's messages carry but sent as 'not available' throughout has no samples either way).
    """
    n = table.num_rows
    matrix = np.full((len(CANONICAL_CHANNELS), n), np.nan)
    carried = set()
    for i, name in enumerate(CANONICAL_CHANNELS):
        if name in table.column_names:
            matrix[i] = numpy_of(table.column(name), np.float64)
            if np.isfinite(matrix[i]).any():
                carried.add(name)
    return ChannelRows(
        time_s=numpy_of(table.column("time_s"), np.float64).copy(),
        pgn=numpy_of(table.column("pgn"), np.uint32).copy(),
        source_address=numpy_of(table.column("source_address"), np.uint8).copy(),
        matrix=matrix,
        carried=frozenset(carried),
    )


#: |time_s| below which a time fits parquet's timestamp[ns] (int64 nanoseconds: 1677 to 2262), s.
EPOCH_NS_LIMIT_S = 9.2e9


def epoch_ns(time_s: np.ndarray) -> np.ndarray:
    """Epoch seconds (float64) as integer nanoseconds (int64), to the microsecond.

    A float64 holds today's epoch seconds to 0.24 us (one unit in the last place), so
    the digits below the microsecond are the float's rounding, not the log's: the value
    is rounded to the microsecond, which gives back exactly what candump, ASC, TRC and
    python-can CSV logs write.  The whole seconds are split off first (``time_s * 1e9``
    itself would be rounded to 256 ns).

    Parameters
    ----------
    time_s : ndarray of float64, shape (n,)
        Seconds since 1970-01-01 UTC; finite, of magnitude below :data:`EPOCH_NS_LIMIT_S`.

    Returns
    -------
    ndarray of int64, shape (n,)
        Nanoseconds since 1970-01-01 UTC, multiples of 1000.
    """
    t = np.ascontiguousarray(time_s, np.float64)
    ext = kernels.extension()
    if ext is not None and t.ndim == 1:
        out = np.empty(t.shape[0], np.int64)
        try:
            ext.epoch_ns(t, out)  # one pass, GIL released (the writer thread's time column)
            return out
        except ValueError:
            pass  # a time that is not finite or beyond 2262: numpy's result, as without the extension
    whole = np.floor(t)
    return whole.astype(np.int64) * 1_000_000_000 + np.rint((t - whole) * 1e6).astype(np.int64) * 1000


def _pandas_column(field) -> dict:
    """One column's entry of the pandas metadata (pandas' 'Storing pandas DataFrame
    objects in Apache Parquet format' layout, as pyarrow writes it)."""
    import pyarrow as pa

    t = field.type
    meta = None
    if pa.types.is_timestamp(t):
        numpy_type = f"datetime64[{t.unit}]"
        if t.tz is not None:
            pandas_type, meta = "datetimetz", {"timezone": t.tz}
        else:
            pandas_type = "datetime"
    elif pa.types.is_dictionary(t):
        # Only the dataset's ``log`` column: one log, so one category, per file.
        pandas_type, numpy_type = "categorical", t.index_type.to_pandas_dtype().__name__
        meta = {"num_categories": 1, "ordered": bool(t.ordered)}
    elif pa.types.is_string(t) or pa.types.is_large_string(t):
        pandas_type, numpy_type = "unicode", "object"
    else:
        pandas_type = numpy_type = t.to_pandas_dtype().__name__
    return {"name": field.name, "field_name": field.name, "pandas_type": pandas_type,
            "numpy_type": numpy_type, "metadata": meta}


_PANDAS_VERSION: list[str] = []


def _installed_pandas_version() -> str:
    """The installed pandas's version, from its metadata (without importing pandas: 0.2 s);
    "2.0.0" (the layout of pandas 2) where pandas is absent or its metadata unreadable."""
    from importlib.metadata import version  # here: 19 ms of the decode's start-up otherwise

    try:
        return version("pandas")
    except Exception:  # noqa: BLE001 - not installed, or unreadable metadata
        return "2.0.0"


def pandas_metadata(schema) -> bytes:
    """The ``pandas`` schema metadata of a table of this schema, without importing pandas.

    It says which pandas dtype each column is (``time`` datetime64[ns, UTC], the channels
    float64, ``pgn`` uint32, ...) and that the table has no index, so ``pd.read_parquet``
    restores exactly the frame ``pa.Table.from_pandas(df, preserve_index=False)`` stored.
    """
    import json

    import pyarrow as pa

    if not _PANDAS_VERSION:  # the version the layout is written for: the installed pandas
        _PANDAS_VERSION.append(_installed_pandas_version())
    doc = {
        "index_columns": [],
        "column_indexes": [],
        "columns": [_pandas_column(f) for f in schema],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": _PANDAS_VERSION[0],
    }
    return json.dumps(doc).encode("utf-8")


def _time_field():
    import pyarrow as pa

    return pa.field("time", pa.timestamp("ns", tz="UTC"), nullable=True,
                    metadata={"description": "time_s as UTC time (to the microsecond); null where the log's clock "
                                       "is not epoch-based or the time is after 2262"})


def parquet_schema(schema=None):
    """The schema of decoded parquet files: ``schema`` (default :func:`arrow_schema`) with a
    ``time`` column (timestamp[ns, UTC]) after ``time_s``, each numeric column's unit as
    field metadata ``unit``, and the pandas metadata."""
    import pyarrow as pa

    schema = arrow_schema() if schema is None else schema
    fields = []
    for f in schema:
        if f.name == "time":
            continue
        unit = COLUMN_UNITS.get(f.name)
        fields.append(f.with_metadata({"unit": unit}) if unit is not None else f)
        if f.name == "time_s":
            fields.append(_time_field())
    out = pa.schema(fields)
    return out.with_metadata({b"pandas": pandas_metadata(out)})


def parquet_table(table, epoch: bool, schema=None):
    """A decoded table in :func:`parquet_schema` (adds ``time``; a table that has it already
    is only given the schema's metadata).

    Parameters
    ----------
    table : pyarrow.Table
        In :func:`arrow_schema` or a subset of it that has ``time_s`` (resampled tables).
    epoch : bool
        Whether ``time_s`` holds epoch seconds (then ``time`` is that instant in UTC,
        else null: a clock from the start of a recording is no UTC time).
    schema : pyarrow.Schema, optional
        ``parquet_schema(table.schema)``, when the caller has it already.
    """
    import pyarrow as pa

    schema = parquet_schema(table.schema) if schema is None else schema
    if "time" not in table.column_names:
        at = table.column_names.index("time_s") + 1
        if epoch and table.num_rows:
            t = numpy_of(table.column("time_s"), np.float64)
            # timestamp[ns] ends in 2262: a later (or earlier than 1677) time is null, not wrapped
            held = (t > -EPOCH_NS_LIMIT_S) & (t < EPOCH_NS_LIMIT_S)
            if held.all():
                col = pa.Array.from_buffers(schema.field("time").type, t.shape[0], [None, pa.py_buffer(epoch_ns(t))],
                                            null_count=0)
            else:
                ns = epoch_ns(np.where(held, t, 0.0))
                valid = pa.py_buffer(np.packbits(held, bitorder="little"))  # (pa.array imports pandas)
                col = pa.Array.from_buffers(schema.field("time").type, t.shape[0], [valid, pa.py_buffer(ns)],
                                            null_count=int(t.shape[0] - np.count_nonzero(held)))
        else:
            col = pa.nulls(table.num_rows, schema.field("time").type)
        table = table.add_column(at, schema.field("time"), col)
    # Same columns and types: only the field and schema metadata change (no copy).
    return pa.Table.from_arrays(table.columns, schema=schema)


def parquet_writer_options(schema) -> dict:
    """Encodings of decoded parquet files, for ``pyarrow.parquet.ParquetWriter``.

    Dictionary pages only for the dataset's ``log`` column (one string per file).  Not
    for the float channels (they rarely repeat: dictionary pages for all of them cost 3x
    the write and 25 % more bytes), nor for ``pgn`` and ``source_address``: their values
    repeat in the bus's cycle, which LZ4 finds in plain pages, 36-38 kB for a 1M-frame
    decode against 55-58 kB as dictionary pages, at 1.5 ms against 6.7 ms each.
    ``time`` is delta-encoded: its int64 nanoseconds grow by a few milliseconds a row,
    which LZ4 alone leaves at 8 bytes (+40 % file size, measured) and delta packing at
    about 1 (+1.5 %), at no measurable cost in time.
    """
    opts: dict = {"use_dictionary": [n for n in ("log",) if n in schema.names]}
    # Min/max statistics only for the time and message columns (what a reader filters
    # row groups on): for the 25 NaN-rich channel columns they cost a fifth of the write
    # (1M-frame decode: 0.165 s of CPU with all statistics, 0.134 s with these four).
    opts["write_statistics"] = [n for n in ("time_s", "time", "pgn", "source_address", "log") if n in schema.names]
    if "time" in schema.names:
        opts["column_encoding"] = {"time": "DELTA_BINARY_PACKED"}
    # Values handed to the encoders 64 Ki at a time instead of 1 Ki: 15 % less write time
    # (1M-frame decode); pages still close near the 1 MiB default.
    opts["write_batch_size"] = 65536
    # Data page format 1.0, said here rather than left to pyarrow's default (2.0 since
    # pyarrow 27): the files stay the same across pyarrow versions and readable by
    # every parquet reader, and the direct writer and pyarrow.parquet's agree.
    opts["data_page_version"] = "1.0"
    return opts
