"""The per-log work of ``decode`` and ``metrics``, as functions :func:`gtrac_id.fleet.runner.map_logs`
can send to other processes or machines (module-level, picklable arguments).

Each takes one log (with its output, for decode) and returns what the command prints or
writes for it; the command puts the results together in the order of the logs.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

from gtrac_id.analysis.metrics import log_metrics
from gtrac_id.decoding.mcap import decode_to_mcap
from gtrac_id.decoding.pipeline import ChannelStream, DecodeOptions, decode_to_file, shared_database
from gtrac_id.errors import GtracError, UsageError

__all__ = ["decode_log", "metrics_entry", "log_labels", "shared_database"]



def _at(base: str | None, path: Any) -> Any:
    """``path`` for this process: relative paths are the client's (its ``base`` folder),
    not those of a Dask worker started in another folder or on another machine."""
    if path is None or base is None or os.path.isabs(path):
        return path
    return Path(base) / path


def as_given(exc: BaseException, base: str | None) -> BaseException:
    """``exc`` naming its file as the user gave it: a path below ``base`` (made absolute
    by :func:`_at`) relative again (``out/a.txt: Not a directory``, not ``/home/...``)."""
    if base is None:
        return exc
    prefix = os.path.join(os.path.abspath(base), "")
    for attr in ("filename", "filename2", "path"):
        name = getattr(exc, attr, None)
        if isinstance(name, (str, os.PathLike)) and not isinstance(name, bytes):
            text = os.fspath(name)
            if text.startswith(prefix):
                try:
                    setattr(exc, attr, text[len(prefix):])
                except (AttributeError, TypeError):
                    pass
    return exc


def decode_log(item: tuple[str | Path, Path | None], *, rate_hz: float | None = None, options: Any = None,
               compression: str = "lz4", cache: Any = None, base: str | None = None,
               kind: str | None = None) -> dict:
    """Decode one log as ``gtrac-id decode`` does: to parquet, CSV or MCAP, or the summary only.

    Parameters
    ----------
    item : (log, out)
        The log and its output file (``.parquet``, ``.csv``, ``.mcap``), or None for the
        summary alone.
    rate_hz : float, optional
        None for the native rate, else a grid (not for MCAP).
    options : DecodeOptions, optional
    compression : str
        Parquet codec.
    cache : DecodeCache, optional
        Take the decoded table and summary from it (MCAP needs the raw frames: decoded).
    base : str, optional
        The folder relative paths are relative to (the command's working folder).
    kind : {'.parquet', '.csv', '.mcap'}, optional
        The format of an output without a suffix (a device such as ``/dev/null``).

    Returns
    -------
    dict
        The decode summary; its ``log`` is the log as given.
    """
    try:
        summary = _decode_log(Path(_at(base, item[0])), _at(base, item[1]), rate_hz, options, compression, cache,
                              kind)
    except (OSError, GtracError) as exc:
        raise as_given(exc, base) from None
    summary["log"] = str(Path(item[0]))
    return summary


def _decode_log(log: Path, out: Any, rate_hz: float | None, options: Any, compression: str, cache: Any,
                kind: str | None = None) -> dict:

    options = options or DecodeOptions()
    database = shared_database(options.dbc)
    if out is None:
        if cache is not None:
            return cache.summary(log, options, database)
        stream = ChannelStream(log, options, database)
        for _ in stream.iter_parts():  # the summary only: no rows to assemble
            pass
        return stream.summary
    out = Path(out)
    if (out.suffix.lower() or kind) == ".mcap":

        if rate_hz is not None:
            raise UsageError("MCAP holds the native-rate samples: --rate HZ is for parquet and CSV", out)
        return decode_to_mcap(log, out, options=options, database=database)
    if cache is not None:
        return cache.decode_to_file(log, out, rate_hz=rate_hz, options=options, database=database,
                                    compression=compression, kind=kind)
    return decode_to_file(log, out, rate_hz=rate_hz, options=options, database=database, compression=compression,
                          kind=kind)


def metrics_entry(log: str, *, manifest: Any = None, params: Any = None, track_m: Any = None,
                  cache: Any = None, base: str | None = None) -> dict:
    """One log's ``gtrac-id/metrics/1`` entry (:func:`gtrac_id.analysis.metrics.log_metrics`),
    its samples from the decode cache when one is given; ``log`` as given (``base``: see
    :func:`decode_log`)."""
    here = _at(base, log)
    data = cache.log_data(here) if cache is not None else None
    entry = log_metrics(here, manifest=manifest, params=params, track_m=track_m, data=data)
    entry["log"] = str(log)
    return entry


def log_labels(logs: Sequence[str | Path]) -> list[str]:
    """Each log's path below the common folder of all of them (POSIX separators): the
    name that tells them apart in a dataset."""
    absolute = [Path(os.path.abspath(p)) for p in logs]
    if not absolute:
        return []
    root = Path(os.path.commonpath([str(p.parent) for p in absolute]))
    return [p.relative_to(root).as_posix() for p in absolute]
