"""Decode a log into canonical channels: the functions behind ``gtrac-id decode``.

The path is columnar and streaming: a reader yields chunks of frames, the
:class:`~gtrac_id.can.stream.LogDecoder` decodes each chunk, the channel rows of each
chunk are written as one parquet row group (or CSV block), and only the open transport
sessions and per-message health state are carried from one chunk to the next, so memory
stays flat however long the log.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np

from gtrac_id.geo import LocalFrame, preferred_fixes
from gtrac_id.can.dbc import Database, load_database
from gtrac_id.can.frames import FrameChunk
from gtrac_id.can.io import detect_format, read_log
from gtrac_id.can.stream import LogDecoder, MessageSamples
from gtrac_id.bus.channels import CANONICAL_CHANNELS, channels_of_message, resample, resample_chunks
from gtrac_id.errors import GtracError, UnreadableLogError, UsageError
from gtrac_id.outputs import AtomicOutput
from gtrac_id.decoding.rows import (
    CHANNEL_INDEX,
    ChannelRows,
    RowParts,
    arrow_from_numpy,
    arrow_schema,
    empty_columns,
)
from gtrac_id.decoding.buffers import MatrixPool
from gtrac_id.decoding.options import DecodeOptions, parse_source_option
from gtrac_id.decoding.table_writer import TableWriter
from gtrac_id.decoding.writer_process import (ProcessTableWriter, SharedChunkBuffers, claim_spare_core,
                                              process_writer_available)

# pyarrow and pandas are imported where used (50 ms and 0.2 s; a summary-only decode needs neither).

#: NMEA 2000 GNSS Position Data: full resolution and the altitude.
GNSS_POSITION_PGN = 129029
#: The position channels, taken from each GNSS epoch's best message when resampling.
POSITION_CHANNELS = ("lat_deg", "lon_deg", "x_m", "y_m")

__all__ = [
    "DecodeOptions",
    "ChannelStream",
    "ChannelRows",
    "RELATIVE_CLOCK_FORMATS",
    "decode",
    "decode_to_file",
    "parse_source_option",
    "resampled_tables",
    "shared_database",
    "table_output",
]

#: Formats whose timestamps count from the start of the recording, never epoch seconds
#: (README, 'How each log's clock is read'); their parquet ``time`` column is null.
RELATIVE_CLOCK_FORMATS = frozenset({"asc", "trc"})


_DATABASES: dict[tuple, Database] = {}


def shared_database(dbc: Sequence[Path] = ()) -> Database:
    """The database of the project DBC and these DBC files, loaded once per process.

    One object for every log a process decodes: a fresh one per log costs its load, and
    caches keyed by its message layouts (the decoder's) would grow with every log.
    """
    key = tuple(str(p) for p in dbc)
    if key not in _DATABASES:
        _DATABASES[key] = load_database(dbc)
    return _DATABASES[key]


class ChannelStream:
    """Iterate over the canonical-channel rows of a log, chunk by chunk.

    Each item is a :class:`ChannelRows` of one chunk (rows in bus order: the order of
    the frames in the log, a multi-frame message at its last frame).  After the iteration, :attr:`summary` holds the summary of the log (see
    :func:`decode_to_file`).
    """

    def __init__(
        self,
        path: str | Path,
        options: DecodeOptions | None = None,
        database: Database | None = None,
        pool: MatrixPool | None = None,
    ):
        self.path = Path(path)
        self.options = options or DecodeOptions()
        self.database = database or load_database(self.options.dbc)
        self.format = detect_format(self.path)
        self.decoder = LogDecoder(self.database, self.options.sources)
        self.frame = self.options.frame
        self.samples = np.zeros(len(CANONICAL_CHANNELS), np.int64)
        self.summary: dict | None = None
        self.extra: dict[str, list] = {}
        self.pool = pool or MatrixPool()
        self._channels: dict[int, dict[str, np.ndarray]] = {}  # the last chunk's, by id of its message

    def __iter__(self) -> Iterator[ChannelRows]:
        for parts in self.iter_parts():
            yield parts.build()

    def iter_parts(self) -> Iterator[RowParts]:
        """Like iterating, but yield each chunk's rows unassembled (:class:`RowParts`),
        so that assembling them can happen in another thread (the writer's)."""
        for _, _, parts in self.iter_chunks():
            if parts is not None:
                yield parts

    def iter_chunks(self) -> Iterator[tuple[FrameChunk, list[MessageSamples], RowParts | None]]:
        """Every chunk of frames read, with its decoded samples per message and its rows
        (None when no message of the chunk carries a channel), for exports that need the
        raw frames and signals beside the channels (MCAP).  The summary is set at the end."""
        chunks = read_log(self.path, fmt=self.format, chunk_frames=self.options.chunk_frames, channel=self.options.channel)
        for chunk in chunks:
            messages = self.decoder.feed(chunk)
            yield chunk, messages, self._parts(messages, len(chunk))
        self.summary = self._summary()

    def iter_messages(self) -> Iterator[list[tuple[MessageSamples, dict[str, np.ndarray]]]]:
        """Every chunk's decoded samples per message, each with the canonical channels it
        carries (``x_m``/``y_m`` beside positions, in the stream's local frame: see
        :meth:`_add_xy`; none before the frame is set), for readers that keep raw signals
        beside the channels (:func:`gtrac_id.analysis.logdata.read_log_data`); for a
        stream without ``options.sources`` (whose PGNs' channels here would lack
        ``x_m``/``y_m``).  The summary is set at the end."""
        for _, messages, _ in self.iter_chunks():
            channels = self._channels
            yield [(ms, channels.get(id(ms), {})) for ms in messages]

    def _parts(self, messages: list[MessageSamples], n_frames: int) -> RowParts | None:
        parts = []
        heights: list[tuple[np.ndarray, np.ndarray]] = []  # 129029 altitudes, for the frame's height
        self._channels = {}
        for ms in messages:
            chans = channels_of_message(ms.pgn, ms.signals, ms.layout)
            if not chans:
                continue
            self._channels[id(ms)] = chans  # (x_m/y_m added below, in place, unless filtered)
            for key, value in ms.extra.items():
                self.extra.setdefault(key, []).append(value)
            t, sa, fi = ms.time_s, ms.source_address, ms.frame_index
            want = self.options.sources.get(ms.pgn)
            if want is not None:
                sel = sa == want
                t, sa, fi = t[sel], sa[sel], fi[sel]
                chans = {k: v[sel] for k, v in chans.items()}
            if t.size:
                parts.append((t, ms.pgn, sa, fi, chans))
                if ms.pgn == GNSS_POSITION_PGN and "Altitude" in ms.signals and self.frame is None:
                    alt = np.asarray(ms.signals["Altitude"], np.float64)
                    if want is not None:
                        alt = alt[sel]
                    heights.append((t, alt))
        if not parts:
            return None
        self._add_xy(parts, heights)
        for part in parts:
            for name, v in part[4].items():
                self.samples[CHANNEL_INDEX[name]] += int(np.count_nonzero(np.isfinite(v)))
        return RowParts(parts, n_frames, self.pool)

    def _add_xy(self, parts: list, heights: list | None = None) -> None:
        """Add x_m/y_m to the parts that carry positions (in place).

        The local-frame rule of gtrac-id, the one every reader of a log shares (decode,
        its cache, the analysis' :func:`~gtrac_id.analysis.logdata.read_log_data`; see
        docs/analysis.md): unless ``options.frame`` gives it, the frame is set by the
        first chunk that holds a valid fix (finite latitude and longitude, any position
        message), about that chunk's earliest such fix in time, at the height of that
        chunk's earliest finite 129029 altitude (0 where the chunk has none): east and
        north are computed at that height, since on the ellipsoid surface every distance
        of a tractor at 500 m would come out 8e-5 short.  Before the frame is set,
        positions have no x_m/y_m (NaN in the table).
        """
        with_pos = [p[4] for p in parts if "lat_deg" in p[4]]
        if not with_pos:
            return
        if self.frame is None:
            # The first valid fix of the log, in time order.
            best = None
            for p in parts:
                t, chans = p[0], p[4]
                if "lat_deg" not in chans:
                    continue
                ok = np.flatnonzero(np.isfinite(chans["lat_deg"]) & np.isfinite(chans["lon_deg"]))
                if ok.size:
                    i = ok[np.argmin(t[ok])]
                    if best is None or t[i] < best[0]:
                        best = (t[i], chans["lat_deg"][i], chans["lon_deg"][i])
            if best is None:
                return
            height0 = 0.0
            for t, alt in heights or ():
                ok = np.flatnonzero(np.isfinite(alt))
                if ok.size:
                    height0 = float(alt[ok[np.argmin(t[ok])]])
                    break
            self.frame = LocalFrame(float(best[1]), float(best[2]), height0)
        for chans in with_pos:
            e, n, _ = self.frame.to_enu(chans["lat_deg"], chans["lon_deg"])
            chans["x_m"], chans["y_m"] = e, n

    def _summary(self) -> dict:
        parts = self.decoder.finish()
        counts = parts.pop("counts")
        if counts["frames"] == 0:
            raise UnreadableLogError("no readable CAN frame in this file", self.path)
        summary: dict = {"log": str(self.path), "format": self.format}
        summary.update(counts)
        summary["samples"] = {name: int(self.samples[i]) for i, name in enumerate(CANONICAL_CHANNELS)}
        summary.update(parts)
        summary["local_frame"] = (
            None
            if self.frame is None
            else {"lat0_deg": self.frame.lat0_deg, "lon0_deg": self.frame.lon0_deg, "height0_m": self.frame.height0_m}
        )
        return summary


def _columns_to_arrow(cols: dict[str, np.ndarray], schema=None):
    import pyarrow as pa

    schema = schema or pa.schema([f for f in arrow_schema() if f.name in cols])
    return pa.Table.from_arrays([arrow_from_numpy(np.asarray(cols[f.name]), f.type) for f in schema], schema=schema)


def decode(path: str | Path, *, rate_hz: float | None = None, options: DecodeOptions | None = None):
    """Decode a log into a DataFrame of canonical channels.

    Parameters
    ----------
    path : str or Path
        A log in any format the readers know.
    rate_hz : float, optional
        None for one row per decoded message sample (native rate); else a uniform
        grid at this rate, Hz, interpolated without bridging gaps.
    options : DecodeOptions, optional

    Returns
    -------
    table : pandas.DataFrame
        ``time_s`` and the canonical channels (float64), plus ``pgn`` and
        ``source_address`` at the native rate.
    summary : dict
        The frame accounting and the rest of the summary (see :func:`decode_to_file`).
    """
    import pandas as pd

    stream = ChannelStream(path, options)
    if rate_hz is None:
        chunks = [c.to_numpy() for c in stream] or [empty_columns()]
        table = pd.DataFrame({k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]})
    else:
        with _naming(stream.path):
            table = pd.DataFrame(resample(_samples([_best_fix_samples(c) for c in stream]), rate_hz))
    return table, stream.summary


@contextmanager
def _naming(path: Path) -> Iterator[None]:
    """A GtracError without a file raised inside gets ``path`` (the CLI's one line names it)."""
    try:
        yield
    except GtracError as exc:
        if exc.path is None:
            exc.path = str(path)
        raise


def _best_fix_samples(rows: ChannelRows) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """A chunk's finite samples per channel, positions from each epoch's best message only.

    A receiver sends one fix in 129029 (full resolution), 129025 (1e-7 deg) and 65267;
    on a uniform grid they would be mixed, so a fix that a better message of the same
    epoch carries is dropped (:func:`gtrac_id.geo.preferred_fixes`).
    """
    samples = rows.samples()
    if "lat_deg" in samples:
        has = np.isfinite(rows.channel("lat_deg"))
        keep = preferred_fixes(rows.time_s[has], rows.pgn[has])
        for name in POSITION_CHANNELS:
            if name in samples:
                v = rows.channel(name)[has][keep]
                ok = np.isfinite(v)
                samples[name] = (rows.time_s[has][keep][ok], v[ok].copy())
    return samples


def resampled_tables(rows: Iterable[ChannelRows], rate_hz: float) -> Iterator:
    """The channel rows of a log (chunk by chunk) on a uniform grid, as pyarrow Tables of at
    most :data:`~gtrac_id.bus.channels.GRID_CHUNK_ROWS` rows each, made one at a time.

    Parameters
    ----------
    rows : iterable of ChannelRows
        A log's rows in bus order (a :class:`ChannelStream`, or row groups read back); all
        are read before the first table.
    rate_hz : float
        Grid rate, Hz.

    Yields
    ------
    pyarrow.Table
        ``time_s`` (the grid) and every canonical channel (float64), as ``--rate HZ`` writes
        them: consecutive rows of the grid (one empty table for a log without samples).

    Raises
    ------
    UsageError
        The grid would have more than :data:`~gtrac_id.bus.channels.MAX_GRID_POINTS` points.
    """
    samples = _samples([_best_fix_samples(c) for c in rows])
    for columns in resample_chunks(samples, rate_hz):
        yield _columns_to_arrow(columns)


def _samples(chunks: list[dict]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every canonical channel's samples (time_s, value), from the per-chunk samples of
    :meth:`ChannelRows.samples`."""
    samples = {}
    for name in CANONICAL_CHANNELS:
        parts = [c[name] for c in chunks if name in c]
        t = np.concatenate([p[0] for p in parts]) if parts else np.empty(0)
        v = np.concatenate([p[1] for p in parts]) if parts else np.empty(0)
        samples[name] = (t, v)
    return samples


def table_output(out: str | Path, kind: str | None = None) -> tuple[Path, str]:
    """A decode output's path and its kind (``.parquet`` or ``.csv``): by its suffix, or
    ``kind`` for a name without one (a device such as ``/dev/null``).  The file is written
    with :class:`gtrac_id.outputs.AtomicOutput` (a temporary file renamed onto it).

    Raises
    ------
    UsageError
        ``out`` is neither ``.parquet`` nor ``.csv``.
    """
    out = Path(out)
    suffix = out.suffix.lower() or (kind or "")
    if suffix not in (".parquet", ".csv"):
        raise UsageError(f"output must end in .parquet or .csv, not {out.suffix or 'nothing'}", out)
    return out, suffix


def decode_to_file(
    path: str | Path,
    out: str | Path,
    *,
    rate_hz: float | None = None,
    options: DecodeOptions | None = None,
    database: Database | None = None,
    compression: str = "lz4",
    writer: str = "auto",
    kind: str | None = None,
) -> dict:
    """Decode a log and write its canonical channels to parquet or CSV, streaming.

    Parameters
    ----------
    path : str or Path
        The log.
    out : str or Path
        ``.parquet`` or ``.csv``.
    rate_hz : float, optional
        None for the native rate (one row per message sample); else a uniform grid.
    options : DecodeOptions, optional
    database : Database, optional
        An already loaded database (default: the project DBC plus ``options.dbc``).
    compression : {'lz4', 'snappy', 'zstd', 'gzip', 'none'}
        Parquet codec (ignored for CSV).
    writer : {'auto', 'process', 'thread'}
        Where a native-rate decode writes its chunks while the next ones decode: in a
        forked process (:mod:`gtrac_id.decoding.writer_process`; 'auto' chooses it on Linux when
        this process runs a single thread, as the CLI's decode does, and a core is spare:
        a pool of ``--jobs`` workers, one log per core, writes from threads) or in a thread
        of this process (always for a resampled decode).  The file is the same.
    kind : {'.parquet', '.csv'}, optional
        The format of an ``out`` without a suffix (a device); default: by the suffix.

    The file is written whole or not at all (:mod:`gtrac_id.outputs`); ``out`` must not
    be the log itself (UsageError).

    Returns
    -------
    dict
        The summary: the integers ``records``, ``frames``, ``decoded_frames``,
        ``transport_frames``, ``unknown_frames``, ``malformed_records``; ``samples``
        per channel; ``nodes``; ``messages`` (bus health per PGN and source address);
        ``transport`` (sessions completed, aborted, incomplete); ``time_span_s``.
    """
    if writer not in ("auto", "process", "thread"):
        raise ValueError(f"writer must be 'auto', 'process' or 'thread', not {writer!r}")
    out, kind = table_output(out, kind)
    options = options or DecodeOptions()
    in_process = rate_hz is None and (writer == "process" or (writer == "auto" and process_writer_available()))
    core = None  # the spare core the writer process runs on (given back at the end)
    if in_process and writer == "auto":
        core = claim_spare_core()
        in_process = core is not None
    # Thread: two matrix buffers, one being filled while the other is queued or written
    # (the writer process assembles the matrices in its own memory).
    pool = MatrixPool(slots=2)
    stream = ChannelStream(path, options, database, pool=pool if rate_hz is None else None)
    epoch = False if stream.format in RELATIVE_CLOCK_FORMATS else None
    # a temporary file beside ``out``, made exclusively, renamed onto it once complete
    target = AtomicOutput(out, inputs=(path,))
    sink = None
    try:
        if in_process:  # forked once the log is open and the DBC loaded
            try:
                sink = ProcessTableWriter(target.native_path, kind, SharedChunkBuffers(options.chunk_frames),
                                          compression=compression, epoch=epoch, name=out)
            except OSError:  # no fork here and now (process limit, memory): the thread
                if writer == "process":
                    raise
        if sink is None:
            sink = TableWriter(target.native_path, kind, pool, compression=compression, epoch=epoch,
                               native=rate_hz is None)
        if rate_hz is None:
            for parts in stream.iter_parts():
                sink.put(parts)  # assembled and written by the writer process or thread
        else:
            with _naming(stream.path):
                for table in resampled_tables(stream, rate_hz):
                    sink.put(table)  # a piece of the grid: memory holds a few, never the whole
        sink.close()
    except BaseException as exc:
        if sink is not None:
            sink.abort()
        target.abort()
        raise target.named(exc)
    finally:
        if core is not None:
            core()
    target.commit()
    return stream.summary
