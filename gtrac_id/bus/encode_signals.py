"""Canonical channels -> one message's signals: the conversion half of the encoder.

:func:`message_signals` samples a run of canonical channels (a :class:`ChannelRun`) at a
message's sample times and converts the values to that message's DBC signals (physical
values, DBC units and signs, noise added, not yet quantised).  :func:`~gtrac_id.can.
encode_channels.encode_run` does this for every message of a whole run, and
:class:`~gtrac_id.bus.encode_channels.MessageEncoder` for one sample at a time (the twin).

The run's channels are linearly interpolated at the sample times (compass angles
unwrapped, then modulo 360); status columns (:data:`STATUS_FIELDS`) and the commands
(:data:`HELD_CHANNELS`) are held, so a command message carries the command that was in
force when it was sent, never a blend with the next one; the distance fields are the trapezoidal integral of the speeds from the run's start (or the
distances the run carries, :meth:`ChannelRun.from_columns`).

The inverse conventions (channel -> signal, the inverse of :mod:`gtrac_id.bus.channels`):

* speeds (wheel, ground, command) are signed by direction: the magnitude is sent and the
  message's direction field is 0 (reverse) where the channel is negative, 1 (forward)
  elsewhere;
* guidance curvature: ISO 8855 1/m positive left -> ISO 11783-7 1/km positive right
  (``-1000 *``);
* heading and course: compass degrees -> radians in [0, 2 pi), reference true (0);
* VDC2 yaw rate deg/s -> rad/s; lateral and longitudinal acceleration as they are (VDC2
  is already positive to the left);
* DriveStatus wheel speeds are signed rad/s as they are.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from gtrac_id.bus.channels import ANGLE_CHANNELS, MESSAGE_CHANNEL_INPUTS
from gtrac_id.geo import POSITION_PGNS, degrees_per_metre

__all__ = [
    "MESSAGE_CHANNEL_INPUTS",
    "STATUS_FIELDS",
    "DEFAULT_ENGINE_CONFIG",
    "ChannelNoise",
    "ChannelRun",
    "HELD_CHANNELS",
    "Sampler",
    "has_inputs",
    "sampled_signals",
    "message_signals",
]

#: Commanded channels: piecewise constant (a command holds until the next), so they are
#: sampled with a zero-order hold like the status fields, not interpolated.
HELD_CHANNELS = frozenset({"front_axle_angle_cmd_deg", "rear_axle_angle_cmd_deg", "speed_cmd_mps",
                           "curvature_cmd_per_m"})

#: Optional status columns of a run (sampled with a zero-order hold, not interpolated),
#: and what is sent when the run lacks them.
STATUS_FIELDS: dict[str, float] = {
    "steer_mode": 3.0,  # AxleSteerStatus.SteerMode; default: the command's mode, else 3 independent
    "steer_state": 1.0,  # AxleSteerStatus.SteerState: 1 automatic active
    "steer_mode_cmd": 3.0,  # SteerCommand.SteerModeCmd: 3 independent (axle angle commands)
    "command_status": 1.0,  # SteerCommand.CommandStatus and GuidanceSystemCommand.CurvatureCmdStatus: 1 intended to steer
    "max_accel_mps2": np.nan,  # SpeedCommand.MaxAcceleration; NaN sends 0xFF, no limit
    "current_gear": 126.0,  # DriveStatus.CurrentGear: the gear (0 neutral, negative reverse); 126 (raw 251) a CVT
    "altitude_m": np.nan,  # 129029 Altitude; default the origin's height with x/y, else not available
}

#: The columns of a run that the encoder reads; any other column is ignored.
_RUN_COLUMNS = frozenset(
    {c for chans in MESSAGE_CHANNEL_INPUTS.values() for c in chans} | {"x_m", "y_m", "z_m"} | set(STATUS_FIELDS)
)


@dataclass(frozen=True)
class ChannelNoise:
    """White measurement noise, one standard deviation per channel, in channel units.

    Applied to the run's values at each message sample, before the encoding quantises
    them; each sample gets an independent draw (so the three position messages do not
    share one).  Commands (``*_cmd_*``, ``speed_cmd_mps``) and configuration
    (``engine_reference_torque_nm``) are never noisy.  The defaults are typical of the
    G-trac's sensors (RTK GNSS, dual-antenna heading, axle angle potentiometers); set a
    field to 0 to keep a channel clean, e.g. ``ChannelNoise(engine_speed_rpm=0.0)``.

    ``position_m`` is the horizontal GNSS noise per axis (east and north), metres.
    """

    front_axle_angle_deg: float = 0.05
    rear_axle_angle_deg: float = 0.05
    engine_speed_rpm: float = 2.0
    engine_torque_pct: float = 0.5
    wheel_speed_mps: float = 0.005
    ground_speed_mps: float = 0.01
    position_m: float = 0.01
    heading_deg: float = 0.05
    course_deg: float = 0.2
    sog_mps: float = 0.01
    yaw_rate_dps: float = 0.05
    ax_mps2: float = 0.05
    ay_mps2: float = 0.05
    drive_speed_ratio: float = 0.0
    front_wheel_speed_radps: float = 0.01
    rear_wheel_speed_radps: float = 0.01
    curvature_per_m: float = 0.0005

    def std(self, channel: str) -> float:
        """The noise of a canonical channel (0 for those without a field)."""
        if channel in ("lat_deg", "lon_deg", "x_m", "y_m"):
            return float(self.position_m)
        return float(getattr(self, channel, 0.0))


class ChannelRun:
    """A run's channels as float arrays on its time base, as the encoder samples them.

    Parameters
    ----------
    run : pandas.DataFrame or mapping of str to array
        ``time_s`` (a column, a key, or the DataFrame's index; s, strictly increasing, at
        least 2 times) and canonical channels, each of ``time_s``'s shape (scalars are
        broadcast).  Columns the encoder does not read are dropped.

    Raises
    ------
    TypeError, ValueError
        For a run of another type, without ``time_s``, or with columns of the wrong shape.
    """

    _dist: Mapping[str, np.ndarray] | None = None

    def __init__(self, run):
        try:
            import pandas as pd  # deferred: pandas (heavy) only for a DataFrame run
        except ImportError:  # pragma: no cover - pandas is a dependency
            pd = None
        if pd is not None and isinstance(run, pd.DataFrame):
            cols = {str(c): run[c].to_numpy() for c in run.columns}
            if "time_s" not in cols:
                cols["time_s"] = np.asarray(run.index, np.float64)
        elif isinstance(run, Mapping):
            cols = dict(run)
        else:
            raise TypeError("run must be a dict of arrays or a pandas DataFrame")
        if "time_s" not in cols:
            raise ValueError("run has no time_s (a column, key or the DataFrame's index)")
        t = np.asarray(cols.pop("time_s"), np.float64)
        if t.ndim != 1 or t.size < 2 or not np.all(np.diff(t) > 0):
            raise ValueError("run time_s must be a strictly increasing 1-D array of at least 2 times")
        self.t = t
        self.cols: dict[str, np.ndarray] = {}
        for name, v in cols.items():
            if name not in _RUN_COLUMNS:
                continue  # metadata and derived columns (pgn, source_address, ...) are not sent
            a = np.asarray(v, np.float64)
            if a.ndim == 0:
                a = np.full(t.shape, float(a))
            if a.shape != t.shape:
                raise ValueError(f"run column {name!r} has shape {a.shape}, time_s has {t.shape}")
            self.cols[name] = a

    def has(self, name: str) -> bool:
        """Whether the run has a finite value of ``name``."""
        return name in self.cols and bool(np.isfinite(self.cols[name]).any())

    def at(self, name: str, t: np.ndarray) -> np.ndarray:
        """Linear interpolation (compass angles unwrapped first, then modulo 360)."""
        v = self.cols.get(name)
        if v is None:
            return np.full(t.shape, np.nan)
        if name in ANGLE_CHANNELS:
            ok = np.isfinite(v)
            u = v.copy()
            u[ok] = np.unwrap(v[ok], period=360.0)
            return np.mod(np.interp(t, self.t, u), 360.0)
        return np.interp(t, self.t, v)

    def hold(self, name: str, t: np.ndarray, default: float, *, skip_nan: bool = False) -> np.ndarray:
        """Zero-order hold of a column (its last value at or before t; the first before it).

        With ``skip_nan`` the NaN samples are left out (a command column of a decoded
        table is NaN between its messages); otherwise NaN is a value (MaxAcceleration's
        "no limit").
        """
        v = self.cols.get(name)
        if v is None:
            return np.full(t.shape, default)
        times = self.t
        if skip_nan:
            ok = np.isfinite(v)
            if not ok.any():
                return np.full(t.shape, np.nan)
            if not ok.all():
                times, v = times[ok], v[ok]
        k = np.clip(np.searchsorted(times, t + 1e-9, side="right") - 1, 0, times.size - 1)
        return v[k]

    @classmethod
    def from_columns(cls, time_s: np.ndarray, columns: Mapping[str, np.ndarray],
                     distances: Mapping[str, np.ndarray] | None = None) -> "ChannelRun":
        """A run from arrays the caller vouches for, without the checks (a real-time fast path).

        Parameters
        ----------
        time_s : ndarray of float64, shape (m,)
            Strictly increasing times, s, m >= 2.
        columns : mapping of str to ndarray of float64, each shape (m,)
            Canonical channels and status columns (only those the encoder reads).
        distances : mapping of str to ndarray of float64, each shape (m,), optional
            For ``wheel_speed_mps`` and ``ground_speed_mps``: the distance travelled at
            each time, m (e.g. integrated since a start long before this short run);
            default the integral from ``time_s[0]``.
        """
        self = cls.__new__(cls)
        self.t = time_s
        self.cols = dict(columns)
        self._dist = distances
        return self

    def distance(self, name: str, t: np.ndarray) -> np.ndarray:
        """Distance travelled (integral of |speed|) from the run's start to t, m."""
        if self._dist is not None and name in self._dist:
            return np.interp(t, self.t, self._dist[name])
        v = np.abs(np.nan_to_num(self.cols[name]))
        d = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(self.t))])
        return np.interp(t, self.t, d)


def _signed(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(magnitude, direction field: 0 reverse where v < 0, 1 forward, NaN where v is NaN)."""
    direction = np.where(v < 0, 0.0, 1.0)
    direction[np.isnan(v)] = np.nan
    return np.abs(v), direction


def _compass_rad(deg: np.ndarray, resolution: float = 1e-4) -> np.ndarray:
    """Compass degrees -> radians in [0, 2 pi) whose raw value stays below 2 pi's."""
    rad = np.mod(np.radians(deg), 2 * np.pi)
    with np.errstate(invalid="ignore"):
        top = np.round(rad / resolution) * resolution >= 2 * np.pi
    return np.where(top, 0.0, rad)


def _curvature_iso11783(curvature_per_m: np.ndarray) -> np.ndarray:
    """ISO 8855 curvature (1/m, positive left) to ISO 11783-7 (1/km, positive right)."""
    return -1000.0 * curvature_per_m


class Sampler:
    """The run's channels at one message's sample times, with that message's noise."""

    def __init__(self, run: ChannelRun, t: np.ndarray, noise: ChannelNoise | None, rng: np.random.Generator):
        self.run, self.t, self.noise, self.rng = run, t, noise, rng

    def _noise(self, channel: str) -> np.ndarray | float:
        sd = 0.0 if self.noise is None else self.noise.std(channel)
        return self.rng.normal(0.0, sd, self.t.shape) if sd > 0 else 0.0

    def __call__(self, channel: str) -> np.ndarray:
        v = self.clean(channel) + self._noise(channel)
        return np.mod(v, 360.0) if channel in ANGLE_CHANNELS else v

    def clean(self, channel: str) -> np.ndarray:
        if channel in HELD_CHANNELS:
            return self.run.hold(channel, self.t, np.nan, skip_nan=True)
        return self.run.at(channel, self.t)

    def status(self, name: str, default: float | None = None) -> np.ndarray:
        return self.run.hold(name, self.t, STATUS_FIELDS[name] if default is None else default)

    def position(self, origin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lat, lon, altitude) with the horizontal noise, from lat/lon or x/y + origin."""
        de = self._noise("x_m")
        dn = self._noise("y_m")
        alt = self.status("altitude_m")
        if self.run.has("lat_deg") and self.run.has("lon_deg"):
            lat, lon = self.clean("lat_deg"), self.clean("lon_deg")
            per_n, per_e = degrees_per_metre(lat)
            if origin is not None and not self.run.has("altitude_m"):
                alt = np.full(self.t.shape, origin.height0_m)
            return lat + dn * per_n, lon + de * per_e, alt
        if origin is None:
            raise ValueError("a run with x_m/y_m and no lat_deg/lon_deg needs origin= (a LocalFrame)")
        up = 0.0 if not self.run.has("z_m") else self.clean("z_m")
        lat, lon, h = origin.to_geodetic(self.clean("x_m") + de, self.clean("y_m") + dn, up)
        if not self.run.has("altitude_m"):
            alt = h
        return lat, lon, alt


def has_inputs(run: ChannelRun, pgn: int, origin) -> bool:
    """Whether ``run`` has a channel that message ``pgn`` carries (a position from
    lat/lon, or from x/y with an ``origin``)."""
    if pgn in POSITION_PGNS:
        return (run.has("lat_deg") and run.has("lon_deg")) or (origin is not None and run.has("x_m") and run.has("y_m"))
    return any(run.has(c) for c in MESSAGE_CHANNEL_INPUTS[pgn])


def _machine_speed(s: Sampler, channel: str, prefix: str) -> dict[str, np.ndarray]:
    """WBSD's or GBSD's speed, distance and direction (``prefix`` ``WheelBased`` or
    ``GroundBased``): the magnitude, the distance modulo the field's 4.2e6 m range, the
    direction field of the sign."""
    speed, direction = _signed(s(channel))
    return {
        f"{prefix}MachineSpeed": speed,
        f"{prefix}MachineDistance": np.mod(s.run.distance(channel, s.t), 4.2e6),
        f"{prefix}MachineDirection": direction,
    }


def _constant(s: Sampler, x: float) -> np.ndarray:
    """``x`` at every sample time."""
    return np.full(s.t.size, float(x))


def _sid(s: Sampler) -> np.ndarray:
    """NMEA 2000 SID: it ties the messages of one 100 ms GNSS epoch together."""
    return np.floor(s.t / 0.1 + 1e-6) % 250


def _engine_signals(pgn: int, s: Sampler, t_abs: np.ndarray, origin, engine_config: Mapping[str, float]) -> dict[str, np.ndarray]:
    """EEC1 (61444) and EC1 (65251)."""
    if pgn == 65251:
        sig = {k: _constant(s, v) for k, v in engine_config.items()}
        sig["EngReferenceTorque"] = s.clean("engine_reference_torque_nm")
        return sig
    torque = s("engine_torque_pct")
    return {
        "EngTorqueMode": _constant(s, 0),  # low idle governor / no request: the engine's own governor
        "DriversDemandEngPercentTorque": torque,
        "ActualEngPercentTorque": torque,
        "EngSpeed": s("engine_speed_rpm"),
        "SrcAddrssOfCtrllngDvcForEngCtrl": _constant(s, 0x03),  # the CVT controls the engine speed
        "EngStarterMode": _constant(s, 0),  # start not requested
        "EngDemandPercentTorque": torque,
    }


def _machine_speed_signals(pgn: int, s: Sampler, t_abs: np.ndarray, origin, engine_config) -> dict[str, np.ndarray]:
    """WBSD (65096) and GBSD (65097)."""
    if pgn == 65097:
        return _machine_speed(s, "ground_speed_mps", "GroundBased")
    return {
        **_machine_speed(s, "wheel_speed_mps", "WheelBased"),
        "KeySwitchState": _constant(s, 1),  # not off
        "OperatorDirectionReversed": _constant(s, 0),
    }


def _vdc2_signals(pgn: int, s: Sampler, t_abs: np.ndarray, origin, engine_config) -> dict[str, np.ndarray]:
    """VDC2 (61449): ISO 8855 already (channels.py), only the unit of the yaw rate changes."""
    return {
        "YawRate": np.radians(s("yaw_rate_dps")),
        "LateralAcceleration": s("ay_mps2"),
        "LongitudinalAcceleration": s("ax_mps2"),
    }


def _guidance_signals(pgn: int, s: Sampler, t_abs: np.ndarray, origin, engine_config) -> dict[str, np.ndarray]:
    """Guidance Machine Info (44032) and Guidance System Command (44288)."""
    if pgn == 44288:
        return {
            "CurvatureCmd": _curvature_iso11783(s("curvature_cmd_per_m")),
            "CurvatureCmdStatus": s.status("command_status"),
        }
    state = s.status("steer_state")
    ready = np.where(state == 2, 0.0, 1.0)  # a steering fault: not ready
    return {
        "EstimatedCurvature": _curvature_iso11783(s("curvature_per_m")),
        "MechanicalSystemLockout": _constant(s, 0),  # not active
        "GuidanceSteeringSystemReadiness": ready,
        "SteeringInputPositionStatus": _constant(s, 1),  # in position
        "RequestResetCommandStatus": _constant(s, 0),  # no reset required
        "GuidanceLimitStatus": _constant(s, 0),  # not limited
        "GuidanceSystemCmdExitReasonCode": _constant(s, 0),  # no reason
    }


def _position_signals(pgn: int, s: Sampler, t_abs: np.ndarray, origin, engine_config) -> dict[str, np.ndarray]:
    """The position messages (:data:`gtrac_id.geo.POSITION_PGNS`); 129029 with its fix."""
    lat, lon, alt = s.position(origin)
    sig = {"Latitude": lat, "Longitude": lon}
    if pgn == 129029:
        full = lambda x: _constant(s, x)  # noqa: E731
        sig.update(
            {
                "SID": _sid(s),
                "Date": np.floor(t_abs / 86400.0),
                "Time": np.round(np.mod(t_abs, 86400.0), 4),
                "Altitude": alt,
                "GNSSType": full(0),  # GPS
                "Method": full(4),  # RTK fixed integer
                "Integrity": full(0),  # no integrity checking
                "NumberOfSVs": full(14),
                "HDOP": full(0.8),
                "PDOP": full(1.4),
                "GeoidalSeparation": full(47.5),
                "NumberOfReferenceStations": full(0),
            }
        )
    return sig


def _compass_signals(pgn: int, s: Sampler, t_abs: np.ndarray, origin, engine_config) -> dict[str, np.ndarray]:
    """COG & SOG Rapid Update (129026) and Vessel Heading (127250), reference true."""
    if pgn == 127250:
        return {"SID": _sid(s), "Heading": _compass_rad(s("heading_deg")), "HeadingReference": _constant(s, 0)}
    return {
        "SID": _sid(s),
        "COGReference": _constant(s, 0),  # true
        "COG": _compass_rad(s("course_deg")),
        "SOG": np.abs(s("sog_mps")),
    }


def _steering_signals(pgn: int, s: Sampler, t_abs: np.ndarray, origin, engine_config) -> dict[str, np.ndarray]:
    """The proprietary AxleSteerStatus (65296) and SteerCommand (65297)."""
    if pgn == 65297:
        return {
            "FrontAxleAngleCmd": s("front_axle_angle_cmd_deg"),
            "RearAxleAngleCmd": s("rear_axle_angle_cmd_deg"),
            "SteerModeCmd": s.status("steer_mode_cmd"),
            "CommandStatus": s.status("command_status"),
        }
    mode_default = s.status("steer_mode_cmd")
    mode = s.status("steer_mode") if "steer_mode" in s.run.cols else mode_default
    return {
        "FrontAxleAngle": s("front_axle_angle_deg"),
        "RearAxleAngle": s("rear_axle_angle_deg"),
        "SteerMode": mode,
        "SteerState": s.status("steer_state"),
    }


def _drive_signals(pgn: int, s: Sampler, t_abs: np.ndarray, origin, engine_config) -> dict[str, np.ndarray]:
    """The proprietary SpeedCommand (65298) and DriveStatus (65299)."""
    if pgn == 65298:
        speed, direction = _signed(s("speed_cmd_mps"))
        return {"TargetSpeed": speed, "Direction": direction, "MaxAcceleration": s.status("max_accel_mps2")}
    return {
        "DriveSpeedRatio": s("drive_speed_ratio"),
        "FrontWheelSpeed": s("front_wheel_speed_radps"),
        "RearWheelSpeed": s("rear_wheel_speed_radps"),
        "CurrentGear": s.status("current_gear"),  # default 126 (raw 251): a CVT, no gear
    }


#: PGN -> the function that makes its message's signals.
_SIGNALS_OF = {
    61444: _engine_signals, 65251: _engine_signals,
    65096: _machine_speed_signals, 65097: _machine_speed_signals,
    61449: _vdc2_signals,
    44032: _guidance_signals, 44288: _guidance_signals,
    **{p: _position_signals for p in POSITION_PGNS},
    129026: _compass_signals, 127250: _compass_signals,
    65296: _steering_signals, 65297: _steering_signals,
    65298: _drive_signals, 65299: _drive_signals,
}


def sampled_signals(pgn: int, s: Sampler, t_abs: np.ndarray, origin, engine_config: Mapping[str, float]) -> dict[str, np.ndarray]:
    """The signals of one message (physical DBC values) at the sampler's times.

    ``t_abs`` (float64, shape (n,)): the sample times as epoch seconds (129029's date and
    time); ``origin``: the reference of ``x_m``/``y_m`` (a LocalFrame) or None;
    ``engine_config``: EC1's fields besides the reference torque.
    """
    make = _SIGNALS_OF.get(pgn)
    if make is None:
        raise KeyError(f"no channel encoder for PGN {pgn}")
    return make(pgn, s, t_abs, origin, engine_config)


#: EC1 fields besides the reference torque (a Lintrac 130 class engine: idle 800 rpm,
#: high idle 2350 rpm); the rest is sent as not available.
DEFAULT_ENGINE_CONFIG: dict[str, float] = {"EngSpeedAtIdlePoint1": 800.0, "EngSpeedAtHighIdlePoint6": 2350.0}


def message_signals(
    pgn: int,
    run: ChannelRun,
    time_s: np.ndarray,
    *,
    start_s: float,
    origin=None,
    noise: "ChannelNoise | None" = None,
    rng: np.random.Generator | None = None,
    engine_config: Mapping[str, float] | None = None,
) -> dict[str, np.ndarray]:
    """The signals of one message at its sample times, as the encoder sends them.

    Parameters
    ----------
    pgn : int
        A message of :data:`MESSAGE_CHANNEL_INPUTS`.
    run : ChannelRun
        The run, spanning ``time_s`` (its values are interpolated there).
    time_s : ndarray of float64, shape (n,)
        Sample times, s of run time (a multi-frame message's completion times).
    start_s : float
        Epoch time of run time 0 (129029's date and time).
    origin : LocalFrame, optional
        Reference of ``x_m``/``y_m`` for the position messages.
    noise : ChannelNoise, optional
        Noise added before quantisation (drawn from ``rng``).
    rng : numpy.random.Generator, optional
        Needed with ``noise``.
    engine_config : mapping of str to float, optional
        EC1's fields besides the reference torque (default :data:`DEFAULT_ENGINE_CONFIG`).

    Returns
    -------
    dict of str to ndarray of float64, each shape (n,)
        Physical values in the DBC's units and signs, NaN for 'not available'.
    """
    t = np.asarray(time_s, np.float64)
    if noise is not None and rng is None:
        raise ValueError("message_signals: noise needs an rng")
    sampler = Sampler(run, t, noise, rng)
    config = DEFAULT_ENGINE_CONFIG if engine_config is None else engine_config
    return sampled_signals(pgn, sampler, float(start_s) + t, origin, config)
