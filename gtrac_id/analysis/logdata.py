"""One pass over a log: every decoded message sample, raw signals and canonical channels.

The analysis needs both the canonical channels (axle angles, positions, speeds) and raw
signals that are not canonical (MaxAcceleration, SteerModeCmd, CommandStatus of the
automation computer's commands).  :func:`read_log_data` decodes the log once, at its
native rate, through the same :class:`~gtrac_id.can.stream.LogDecoder` and channel
conversions (:func:`gtrac_id.channels.channels_of_message`) as ``gtrac-id decode``, and
keeps each message's samples apart (so that, e.g., 129025 and 129029 positions are not
mixed).  ``x_m``/``y_m`` are east and north of the log's first valid fix, as in decode.

:func:`command_profile` then reads the automation computer's commands off it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gtrac_id.analysis.geo import POSITION_PGNS, LocalFrame, geodetic_to_enu
from gtrac_id.errors import UnreadableLogError

__all__ = [
    "LogData",
    "CommandProfile",
    "read_log_data",
    "command_profile",
]

_STEER_CMD_PGN = 65297
_SPEED_CMD_PGN = 65298


@dataclass
class LogData:
    """Every decoded sample of one log, per message.

    Attributes
    ----------
    path : Path
    messages : dict of int to dict of str to ndarray
        PGN -> ``time_s`` (log time, s, sorted), ``source_address``, every decoded DBC
        signal (physical units, NaN where missing) and the canonical channels the message
        carries (snake_case names; ``x_m``/``y_m`` beside positions); arrays of shape (n,).
    frame : LocalFrame or None
        The reference of ``x_m``/``y_m`` (the first valid fix), None without positions.
    time_span_s : tuple of float
        First and last frame time of the log, s.
    """

    path: Path
    messages: dict[int, dict[str, np.ndarray]]
    frame: LocalFrame | None
    time_span_s: tuple[float, float]

    def has(self, pgn: int) -> bool:
        """Whether the log holds samples of message ``pgn``."""
        return pgn in self.messages and self.messages[pgn]["time_s"].size > 0

    def signal(self, pgn: int, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Times and values of one signal or channel of one message, finite values only.

        Returns
        -------
        time_s, value : ndarray, shape (k,)
            Empty arrays when the message or the signal is absent.
        """
        m = self.messages.get(pgn)
        if m is None or name not in m:
            return np.empty(0), np.empty(0)
        t, v = m["time_s"], m[name]
        ok = np.isfinite(v)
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
        for pgn in candidates:
            t, v = self.signal(pgn, name)
            if t.size > best[0].size:
                best = (t, v, pgn)
        return best


@dataclass
class CommandProfile:
    """The automation computer's commands on one time line (zero-order hold).

    Every array has shape (n,), one entry per GTRAC_SteerCommand or GTRAC_SpeedCommand
    frame (the union of their times, log time): each channel holds its message's last
    value (NaN before its first frame).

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
    steer_mode : ndarray
        SteerModeCmd.
    speed_frames : dict of str to ndarray
        The GTRAC_SpeedCommand frames themselves: ``time_s``, ``speed_mps``,
        ``max_accel_mps2`` (for the acceleration test, which starts at a frame).
    """

    time_s: np.ndarray
    front_deg: np.ndarray
    rear_deg: np.ndarray
    speed_mps: np.ndarray
    max_accel_mps2: np.ndarray
    command_status: np.ndarray
    steer_mode: np.ndarray
    speed_frames: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.time_s.size)

    @property
    def has_steer(self) -> bool:
        return bool(np.isfinite(self.front_deg).any() or np.isfinite(self.rear_deg).any())

    @property
    def has_speed(self) -> bool:
        return bool(np.isfinite(self.speed_mps).any())


def read_log_data(path: str | Path, *, channel: str | None = None) -> LogData:
    """Decode a log once, at its native rate, keeping each message's samples.

    Parameters
    ----------
    path : str or Path
        A log in any format the readers know.
    channel : str, optional
        One bus of a multi-bus log.

    Returns
    -------
    LogData

    Raises
    ------
    UnreadableLogError, LogFormatError
        Missing file, unknown format, or no readable CAN frame (one line naming the file).
    """
    from gtrac_id.can.dbc import load_database
    from gtrac_id.can.io import read_log
    from gtrac_id.can.stream import LogDecoder
    from gtrac_id.channels import channels_of_message

    path = Path(path)
    decoder = LogDecoder(load_database())
    parts: dict[int, list[dict[str, np.ndarray]]] = {}
    for chunk in read_log(path, channel=channel):
        for ms in decoder.feed(chunk):
            item = {"time_s": ms.time_s, "source_address": ms.source_address.astype(np.float64), **ms.signals}
            item.update(channels_of_message(ms.pgn, ms.signals))
            parts.setdefault(ms.pgn, []).append(item)
    if decoder.counts.frames == 0:
        raise UnreadableLogError("no readable CAN frame in this file", path)
    messages: dict[int, dict[str, np.ndarray]] = {}
    for pgn, items in parts.items():
        keys = [k for k in items[0] if all(k in it for it in items)]
        cols = {k: np.concatenate([np.asarray(it[k], np.float64) for it in items]) for k in keys}
        order = np.argsort(cols["time_s"], kind="stable")
        messages[pgn] = {k: v[order] for k, v in cols.items()}
    frame = _first_fix_frame(messages)
    if frame is not None:
        for pgn in POSITION_PGNS:
            m = messages.get(pgn)
            if m is not None and "lat_deg" in m and "lon_deg" in m:
                m["x_m"], m["y_m"], _ = geodetic_to_enu(m["lat_deg"], m["lon_deg"], frame)
    span = (float(decoder.first_s), float(decoder.last_s))
    return LogData(path=path, messages=messages, frame=frame, time_span_s=span)


def _first_fix_frame(messages: dict[int, dict[str, np.ndarray]]) -> LocalFrame | None:
    """The local frame about the log's first valid fix in time, at the first 129029
    altitude (as decode's x_m/y_m: distances on the ellipsoid at the tractor's height)."""
    height = 0.0
    gnss = messages.get(129029)
    if gnss is not None and "Altitude" in gnss:
        ok = np.flatnonzero(np.isfinite(gnss["Altitude"]))
        if ok.size:
            height = float(gnss["Altitude"][ok[0]])
    best = None
    for pgn in POSITION_PGNS:
        m = messages.get(pgn)
        if m is None or "lat_deg" not in m or "lon_deg" not in m:
            continue
        ok = np.flatnonzero(np.isfinite(m["lat_deg"]) & np.isfinite(m["lon_deg"]))
        if ok.size and (best is None or m["time_s"][ok[0]] < best[0]):
            best = (m["time_s"][ok[0]], m["lat_deg"][ok[0]], m["lon_deg"][ok[0]])
    return None if best is None else LocalFrame(float(best[1]), float(best[2]), height)


def _hold(t_src: np.ndarray, v_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Zero-order hold of samples (t_src, v_src) onto times t; NaN before the first."""
    out = np.full(t.shape, np.nan)
    if t_src.size == 0:
        return out
    i = np.searchsorted(t_src, t, side="right") - 1
    ok = i >= 0
    out[ok] = v_src[i[ok]]
    return out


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
    t = np.union1d(t_steer, t_speed)

    def sig(m: dict, name: str, n: int) -> np.ndarray:
        return m.get(name, np.full(n, np.nan))

    spd = sig(speed, "speed_cmd_mps", t_speed.size)
    acc = sig(speed, "MaxAcceleration", t_speed.size)
    return CommandProfile(
        time_s=t,
        front_deg=_hold(t_steer, sig(steer, "front_axle_angle_cmd_deg", t_steer.size), t),
        rear_deg=_hold(t_steer, sig(steer, "rear_axle_angle_cmd_deg", t_steer.size), t),
        speed_mps=_hold(t_speed, spd, t),
        max_accel_mps2=_hold(t_speed, acc, t),
        command_status=_hold(t_steer, sig(steer, "CommandStatus", t_steer.size), t),
        steer_mode=_hold(t_steer, sig(steer, "SteerModeCmd", t_steer.size), t),
        speed_frames={"time_s": t_speed, "speed_mps": spd, "max_accel_mps2": acc},
    )
