"""One pass over a log: the decoded samples the analysis reads, raw signals and channels.

The analysis needs both the canonical channels (axle angles, positions, speeds) and raw
signals that are not canonical (MaxAcceleration, CommandStatus of the
automation computer's commands).  :func:`read_log_data` decodes the log once, at its
native rate, streaming, through ``gtrac-id decode``'s own pipeline
(:meth:`gtrac_id.decoding.pipeline.ChannelStream.iter_messages`: the same decoder,
channel conversions and local frame), and keeps each message's samples apart (so that,
e.g., 129025 and 129029 positions are not mixed).  ``x_m``/``y_m`` are east
and north in decode's local frame (the one rule of docs/analysis.md), converted over
each whole series so that the figures do not depend on the chunking.

Only the signals of :data:`ANALYSIS_SIGNALS` are kept, whole (the metrics' moving means,
unwrapped headings and integrated yaw rates run over the whole log, so their figures
depend on every sample and no stretch can be dropped), as float64 series: memory grows
with the log's length by those series alone (6.8 kB per second of log on the reference
bus, 24.5 MB per hour), instead of by every signal of every message (ten times more).

:func:`command_profile` then reads the automation computer's commands off it.
"""

from __future__ import annotations

import mmap
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from gtrac_id.decoding.pipeline import ChannelStream, DecodeOptions, shared_database
from gtrac_id.geo import POSITION_PGNS, LocalFrame

__all__ = [
    "ANALYSIS_SIGNALS",
    "LogData",
    "CommandProfile",
    "read_log_data",
    "command_profile",
]

_STEER_CMD_PGN = 65297
_SPEED_CMD_PGN = 65298

#: What the metrics, the maneuver detection, the comparison and the report read of a log:
#: PGN -> DBC signals and canonical channels (``x_m``/``y_m`` come with ``lat_deg``).
#: Reading anything else off a :class:`LogData` that holds this selection is a bug (it
#: raises), so an analysis that needs a new signal must add it here.
ANALYSIS_SIGNALS: dict[int, tuple[str, ...]] = {
    61444: ("engine_speed_rpm",),
    61449: ("yaw_rate_dps",),
    65096: ("wheel_speed_mps",),
    65097: ("ground_speed_mps",),
    65296: ("front_axle_angle_deg", "rear_axle_angle_deg"),
    65297: ("front_axle_angle_cmd_deg", "rear_axle_angle_cmd_deg", "CommandStatus"),
    65298: ("speed_cmd_mps", "MaxAcceleration"),
    127250: ("heading_deg",),
    129026: ("sog_mps", "course_deg"),
    129029: ("lat_deg", "lon_deg", "x_m", "y_m", "Altitude"),
    129025: ("lat_deg", "lon_deg", "x_m", "y_m"),
    65267: ("lat_deg", "lon_deg", "x_m", "y_m"),
}
_XY = ("x_m", "y_m")
_ANALYSIS = object()  # read_log_data's default: ANALYSIS_SIGNALS (None means everything)
_PAGE = mmap.PAGESIZE
_MAPPED_MIN_BYTES = 1 << 20  # smaller series are copied to the heap once read (see _Column)


@dataclass
class LogData:
    """The decoded samples of one log, per message.

    Attributes
    ----------
    path : Path
    messages : dict of int to dict of str to ndarray
        PGN -> ``time_s`` (log time, s, sorted) and the selected DBC signals (physical
        units, NaN where missing) and canonical channels the message carries (snake_case
        names; ``x_m``/``y_m`` beside positions); arrays of shape (n,), float64.  Without
        a selection: every signal and channel, and ``source_address`` (also where the
        selection names it).
    frame : LocalFrame or None
        The reference of ``x_m``/``y_m`` (decode's local frame), None without positions.
    time_span_s : tuple of float
        First and last frame time of the log, s.
    selection : dict of int to tuple of str, or None
        The signals kept per PGN (default :data:`ANALYSIS_SIGNALS`); None: all of them.
    """

    path: Path
    messages: dict[int, dict[str, np.ndarray]]
    frame: LocalFrame | None
    time_span_s: tuple[float, float]
    selection: dict[int, tuple[str, ...]] | None = field(default_factory=lambda: dict(ANALYSIS_SIGNALS))
    #: Whole-log series derived once and read by every test found (see
    #: :func:`gtrac_id.analysis.maneuvers.heading_unwrapped`), read-only.
    derived: dict = field(default_factory=dict, repr=False, compare=False)

    def has(self, pgn: int) -> bool:
        """Whether the log holds samples of message ``pgn``."""
        return pgn in self.messages and self.messages[pgn]["time_s"].size > 0

    def signal(self, pgn: int, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Times and values of one signal or channel of one message, finite values only.

        Returns
        -------
        time_s, value : ndarray, shape (k,)
            Empty arrays when the message or the signal is absent.  Read-only: the
            log's own arrays when every value is finite.

        Raises
        ------
        KeyError
            The signal is not in :attr:`selection`: it was never kept (a bug of the
            caller, which must add it to :data:`ANALYSIS_SIGNALS`).
        """
        if self.selection is not None and name != "time_s" and name not in self.selection.get(pgn, ()):
            raise KeyError(f"{pgn} {name} is not kept by read_log_data (add it to ANALYSIS_SIGNALS)")
        m = self.messages.get(pgn)
        if m is None or name not in m:
            return np.empty(0), np.empty(0)
        t, v = m["time_s"], m[name]
        key = ("all finite", pgn, name)
        if self.derived.get(key):  # read by every test found: checked once
            return t, v
        ok = np.isfinite(v)
        if ok.all():  # the arrays themselves (read-only): no copy of a whole-log series
            if not v.flags.writeable:
                self.derived[key] = True
            return t, v
        return t[ok], v[ok]

    def channel(self, name: str, pgns: tuple[int, ...] | None = None) -> tuple[np.ndarray, np.ndarray, int | None]:
        """A canonical channel from the message that carries most samples of it.

        Parameters
        ----------
        name : str
            A canonical channel (``yaw_rate_dps``, ``x_m``, ...).
        pgns : tuple of int, optional
            Only these messages, earlier ones first at equal counts.

        Returns
        -------
        time_s, value : ndarray, shape (k,)
            Finite samples, in time order.
        pgn : int or None
            The message they come from (None: no message carries the channel).
        """
        best: tuple[np.ndarray, np.ndarray, int | None] = (np.empty(0), np.empty(0), None)
        candidates = pgns if pgns is not None else tuple(self.messages)
        if self.selection is not None:
            kept = [p for p in candidates if name in self.selection.get(p, ())]
            if not kept:
                raise KeyError(f"{name} is not kept by read_log_data (add it to ANALYSIS_SIGNALS)")
            candidates = kept
        for pgn in candidates:
            t, v = self.signal(pgn, name)
            if t.size > best[0].size:
                best = (t, v, pgn)
        return best


@dataclass
class CommandProfile:
    """The automation computer's commands on one time line (zero-order hold).

    The time line has one entry per GTRAC_SteerCommand or GTRAC_SpeedCommand frame (the
    union of their times, log time, shape (n,)); each channel holds its message's last
    value there (NaN before its first frame).  The held channels are made from the
    frames when read: an attribute gives the whole array, shape (n,), and
    :meth:`held` some entries of it, so that a long log's profile costs its time line
    only (the test finder reads them block by block).

    Attributes
    ----------
    time_s : ndarray
    front_deg, rear_deg : ndarray
        Axle angle commands, deg, ISO 8855 (positive left).
    speed_mps : ndarray
        TargetSpeed signed by Direction (negative reverse), m/s.
    max_accel_mps2 : ndarray
        MaxAcceleration, m/s^2; NaN is 0xFF, no limit (full throttle).
    command_status : ndarray
        CommandStatus, 1 intended to steer, 0 not; NaN where not sent.
    sources : dict of str to (ndarray, ndarray)
        Channel -> the frames' times and values it holds.
    speed_frames : dict of str to ndarray
        The GTRAC_SpeedCommand frames themselves: ``time_s``, ``speed_mps``,
        ``max_accel_mps2`` (for the acceleration test, which starts at a frame).
    """

    time_s: np.ndarray
    sources: dict[str, tuple[np.ndarray, np.ndarray]]
    speed_frames: dict[str, np.ndarray] = field(default_factory=dict)

    #: The held channels.
    CHANNELS = ("front_deg", "rear_deg", "speed_mps", "max_accel_mps2", "command_status")
    #: Entries per block of :meth:`blocks`.
    BLOCK = 1 << 16

    def __len__(self) -> int:
        return int(self.time_s.size)

    def held(self, name: str, index: slice | np.ndarray | int | None = None) -> np.ndarray:
        """Channel ``name`` (one of :attr:`CHANNELS`) at the entries ``index`` of the
        time line (None: all of them); float for an int index, else an array."""
        t_src, v_src = self.sources[name]
        if isinstance(index, (int, np.integer)):
            return float(_hold(t_src, v_src, self.time_s[index: index + 1])[0])
        t = self.time_s if index is None else self.time_s[index]
        return _hold(t_src, v_src, t)

    def blocks(self):
        """Slices that cover the time line in order, :attr:`BLOCK` entries each."""
        n = self.time_s.size
        return [slice(i, min(i + self.BLOCK, n)) for i in range(0, n, self.BLOCK)]

    def _any_finite(self, *names: str) -> bool:
        return any(bool(np.isfinite(self.held(name, b)).any()) for b in self.blocks() for name in names)

    front_deg = property(lambda self: self.held("front_deg"))
    rear_deg = property(lambda self: self.held("rear_deg"))
    speed_mps = property(lambda self: self.held("speed_mps"))
    max_accel_mps2 = property(lambda self: self.held("max_accel_mps2"))
    command_status = property(lambda self: self.held("command_status"))

    @property
    def has_steer(self) -> bool:
        return self._any_finite("front_deg", "rear_deg")

    @property
    def has_speed(self) -> bool:
        return self._any_finite("speed_mps")


def read_log_data(path: str | Path, *, channel: str | None = None,
                  signals: Mapping[int, Sequence[str]] | None | object = _ANALYSIS,
                  chunk_frames: int | None = None) -> LogData:
    """Decode a log once, at its native rate, streaming, keeping each message's samples.

    The log is decoded chunk by chunk (:class:`~gtrac_id.decoding.pipeline.ChannelStream`,
    the decode's own), and of each chunk only the selected signals are kept, copied out of
    the decoder's buffers: memory grows with the log's length only by those series
    (float64 ``time_s`` and values; for :data:`ANALYSIS_SIGNALS` on the reference bus,
    about 6.8 kB per second of log, 24.5 MB per hour), not by every decoded sample.

    Parameters
    ----------
    path : str or Path
        A log in any format the readers know.
    channel : str, optional
        One bus of a multi-bus log.
    signals : mapping of int to sequence of str, or None
        PGN -> the DBC signals and canonical channels to keep (``time_s`` always;
        ``x_m``/``y_m`` beside ``lat_deg``/``lon_deg``); messages not named are dropped.
        Default :data:`ANALYSIS_SIGNALS`, all that the metrics and the report read;
        None keeps every signal and channel of every message.  ``source_address`` (each
        sample's sender) is kept where it is named, and always with None.
    chunk_frames : int, optional
        Frames per chunk read (default the readers'); the result does not depend on it.

    Returns
    -------
    LogData

    Raises
    ------
    UnreadableLogError, LogFormatError
        Missing file, unknown format, or no readable CAN frame (one line naming the file).
    """
    path = Path(path)
    selection = _selection(ANALYSIS_SIGNALS if signals is _ANALYSIS else signals)
    sizing = {} if chunk_frames is None else {"chunk_frames": chunk_frames}
    stream = ChannelStream(path, DecodeOptions(channel=channel, **sizing), shared_database())
    parts: dict[int, dict[str, _Column]] = {}
    for messages in stream.iter_messages():
        for ms, chans in messages:
            want = None if selection is None else selection.get(ms.pgn)
            if selection is not None and want is None:
                continue
            item = {"time_s": ms.time_s, "source_address": ms.source_address}
            item.update(ms.signals)
            item.update((k, v) for k, v in chans.items() if k not in _XY)  # x_m/y_m: below, whole
            keys = [k for k in item if want is None or k == "time_s" or k in want]
            _append(parts, ms.pgn, {k: item[k] for k in keys})
    messages = {pgn: _assemble(cols) for pgn, cols in parts.items()}
    parts.clear()
    if stream.frame is not None:  # decode's frame, over each whole series (the same figures however chunked)
        for pgn in POSITION_PGNS:
            m = messages.get(pgn)
            if m is not None and "lat_deg" in m and "lon_deg" in m:
                m["x_m"], m["y_m"], _ = stream.frame.to_enu(m["lat_deg"], m["lon_deg"])
                m["x_m"].flags.writeable = m["y_m"].flags.writeable = False
    span = (float(stream.decoder.first_s), float(stream.decoder.last_s))
    return LogData(path=path, messages=messages, frame=stream.frame, time_span_s=span, selection=selection)


def _selection(signals: Mapping[int, Sequence[str]] | None) -> dict[int, tuple[str, ...]] | None:
    if signals is None:
        return None
    out = {}
    for pgn, names in signals.items():
        names = tuple(names)
        if any(n in names for n in ("lat_deg", "lon_deg")):
            names += tuple(n for n in ("x_m", "y_m") if n not in names)
        out[int(pgn)] = names
    return out


def _new_map(nbytes: int) -> mmap.mmap:
    # Private: a shared anonymous map (Python's default) grows by mremap but its pages
    # past the first size are not backed (SIGBUS on Linux).
    if hasattr(mmap, "MAP_ANONYMOUS"):
        return mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    return mmap.mmap(-1, nbytes)  # pragma: no cover - Windows


class _Column:
    """A float64 series that grows chunk by chunk in an anonymous memory map.

    Outside the malloc heap: kept samples copied into the heap chunk by chunk end up
    between the decoder's per-chunk buffers (glibc raises its mmap threshold once those
    are freed, so they too come from the heap) and pin its holes: some 80 MB per 5 M
    frames.  On Linux a map grows in place (``mremap``) without a copy, and its array
    needs no concatenation at the end.
    """

    def __init__(self, first: np.ndarray) -> None:
        self.n = 0
        self.buf = _new_map(max(first.size * 8, _PAGE))
        self.append(first)

    def _resize(self, nbytes: int) -> None:
        try:
            self.buf.resize(nbytes)
        except (OSError, SystemError, ValueError):  # pragma: no cover - no mremap (macOS)
            new = _new_map(nbytes)
            new[: min(nbytes, self.n * 8)] = self.buf[: min(nbytes, self.n * 8)]
            self.buf.close()
            self.buf = new

    def append(self, v: np.ndarray) -> None:
        v = np.asarray(v, np.float64)
        need = (self.n + v.size) * 8
        if need > len(self.buf):
            self._resize(max(need, 2 * len(self.buf)))
        np.frombuffer(self.buf, np.float64, count=v.size, offset=self.n * 8)[:] = v
        self.n += v.size

    def array(self) -> np.ndarray:
        """The series, shape (n,): viewing the map (trimmed to it: the reserve goes back),
        or, below :data:`_MAPPED_MIN_BYTES`, copied to the heap and the map closed (a
        process has some 65,000 maps: a report of thousands of logs must not hold one
        per signal of each)."""
        if self.n * 8 < _MAPPED_MIN_BYTES:
            out = np.frombuffer(self.buf, np.float64, count=self.n).copy()
            self.buf.close()
            return out
        if self.n * 8 < len(self.buf):
            self._resize(self.n * 8)
        return np.frombuffer(self.buf, np.float64, count=self.n)


def _append(parts: dict[int, dict[str, _Column]], pgn: int, item: dict[str, np.ndarray]) -> None:
    """Add one chunk's samples of a message; a key missing from any chunk is dropped
    (as a message's keys are those every chunk of it has)."""
    cols = parts.get(pgn)
    if cols is None:
        parts[pgn] = {k: _Column(np.asarray(v, np.float64)) for k, v in item.items()}
        return
    for k in [k for k in cols if k not in item]:
        del cols[k]
    for k, col in cols.items():
        col.append(item[k])


def _assemble(cols: dict[str, _Column]) -> dict[str, np.ndarray]:
    """One message's columns, read-only, in time order (a stable sort where they are not:
    samples of several source addresses, or a log not in time order)."""
    t = cols["time_s"].array()
    order = None if t.size < 2 or bool(np.all(t[1:] >= t[:-1])) else np.argsort(t, kind="stable")
    out = {}
    for k, col in cols.items():
        v = t if k == "time_s" else col.array()
        out[k] = v if order is None else v[order]
        out[k].flags.writeable = False
    return out


def _hold(t_src: np.ndarray, v_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Zero-order hold of samples (t_src, v_src) onto times t; NaN before the first."""
    out = np.full(t.shape, np.nan)
    if t_src.size == 0:
        return out
    i = np.searchsorted(t_src, t, side="right") - 1
    ok = i >= 0
    out[ok] = v_src[i[ok]]
    return out


def _union(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.union1d(a, b)`` (sorted, unique) with one copy less: the time line of a
    long log's commands is its largest transient."""
    c = np.concatenate((a, b))
    c.sort()
    if c.size < 2:
        return c
    keep = np.empty(c.size, bool)
    keep[0] = True
    np.not_equal(c[1:], c[:-1], out=keep[1:])
    return c[keep]


def command_profile(data: LogData) -> CommandProfile:
    """The commands of GTRAC_SteerCommand (65297) and GTRAC_SpeedCommand (65298).

    Returns
    -------
    CommandProfile
        Empty arrays (length 0) when the log carries neither message.
    """
    steer = data.messages.get(_STEER_CMD_PGN, {})
    speed = data.messages.get(_SPEED_CMD_PGN, {})
    t_steer = steer.get("time_s", np.empty(0))
    t_speed = speed.get("time_s", np.empty(0))
    t = _union(t_steer, t_speed)

    def sig(m: dict, name: str, n: int) -> np.ndarray:
        return m.get(name, np.full(n, np.nan))

    spd = sig(speed, "speed_cmd_mps", t_speed.size)
    acc = sig(speed, "MaxAcceleration", t_speed.size)
    sources = {
        "front_deg": (t_steer, sig(steer, "front_axle_angle_cmd_deg", t_steer.size)),
        "rear_deg": (t_steer, sig(steer, "rear_axle_angle_cmd_deg", t_steer.size)),
        "speed_mps": (t_speed, spd),
        "max_accel_mps2": (t_speed, acc),
        "command_status": (t_steer, sig(steer, "CommandStatus", t_steer.size)),
    }
    return CommandProfile(time_s=t, sources=sources,
                          speed_frames={"time_s": t_speed, "speed_mps": spd, "max_accel_mps2": acc})
