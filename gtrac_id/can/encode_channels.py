"""Canonical channels -> CAN frames: the inverse of :mod:`gtrac_id.channels`.

:func:`encode_run` takes a run (a time-indexed table of the canonical channels of
design.md, seconds from the test start) and writes the whole bus of
../shared/can-interface.md that carries it: every message of
:data:`~gtrac_id.can.encode.BUS_SCHEDULE` whose channels the run has, sampled at the
message's period (the run linearly interpolated there, compass angles modulo 360),
converted to the message's signals with the exact inverse of the conventions of
:mod:`gtrac_id.channels`, and encoded through :func:`~gtrac_id.can.encode.encode_samples`
(quantisation, 'not available' for missing values, counters and checksums); EC1 by TP
BAM every 5 s, 129029 as NMEA 2000 fast packets, Address Claimed of every node at the
start.  The simulator and the twin write their logs with it.

The inverse conventions (channel -> signal):

* speeds (wheel, ground, command) are signed by direction: the magnitude is sent and the
  message's direction field is 0 (reverse) where the channel is negative, 1 (forward)
  elsewhere;
* guidance curvature: ISO 8855 1/m positive left -> ISO 11783-7 1/km positive right
  (``-1000 *``);
* heading and course: compass degrees -> radians in [0, 2 pi), reference true (0);
* VDC2 yaw rate deg/s -> rad/s; lateral and longitudinal acceleration as they are (VDC2
  is already positive to the left);
* DriveStatus wheel speeds are signed rad/s as they are.

Every message takes its timestamp from the decoder's rule (design.md): a multi-frame
message is stamped with its last frame, so its frames are placed to *complete* at the
sample time, and the values it carries are the run's at that time.  Sample times are on a
1 microsecond grid, so a text log (candump writes microseconds) keeps them exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Iterable, Mapping

import numpy as np

from gtrac_id.can import j1939
from gtrac_id.can.dbc import Database
from gtrac_id.can.encode import BUS_SCHEDULE, NODE_ADDRESSES, encode_address_claims, encode_samples, merge_frames
from gtrac_id.can.frames import FrameChunk

__all__ = [
    "DEFAULT_START_S",
    "MESSAGE_OFFSETS_S",
    "MESSAGE_CHANNEL_INPUTS",
    "STATUS_FIELDS",
    "DEFAULT_ENGINE_CONFIG",
    "ChannelNoise",
    "default_node_names",
    "sample_times",
    "run_signals",
    "encode_run",
]

#: Epoch time of the run's time 0 unless told (2026-06-09, a plausible recording date).
DEFAULT_START_S = 1_781_000_000.0

#: Time of each message's first sample after the run's first time, s.  Staggered by a
#: millisecond so that the nodes do not all send at the same instant, and after the
#: address claims (which take the first 6 ms).  EC1 completes 0.5 s in (its BAM takes
#: 0.3 s), the 129029 fast packet 22 ms in.
MESSAGE_OFFSETS_S: dict[int, float] = {
    61444: 0.0071,
    65251: 0.5,
    65096: 0.0081,
    65097: 0.0091,
    61449: 0.0101,
    44032: 0.0111,
    44288: 0.0121,
    129025: 0.0131,
    129026: 0.0141,
    127250: 0.0151,
    129029: 0.0221,
    65267: 0.0171,
    65296: 0.0181,
    65297: 0.0191,
    65298: 0.0201,
    65299: 0.0211,
}

#: The canonical channels each message carries (the inverse of channels.MESSAGE_CHANNELS);
#: a message is sent by default when the run has at least one of them.  The position
#: messages also take ``x_m``/``y_m`` (with an ``origin``).
MESSAGE_CHANNEL_INPUTS: dict[int, tuple[str, ...]] = {
    61444: ("engine_speed_rpm", "engine_torque_pct"),
    65251: ("engine_reference_torque_nm",),
    65096: ("wheel_speed_mps",),
    65097: ("ground_speed_mps",),
    61449: ("yaw_rate_dps", "ay_mps2", "ax_mps2"),
    44032: ("curvature_per_m",),
    44288: ("curvature_cmd_per_m",),
    129025: ("lat_deg", "lon_deg"),
    129029: ("lat_deg", "lon_deg"),
    65267: ("lat_deg", "lon_deg"),
    129026: ("course_deg", "sog_mps"),
    127250: ("heading_deg",),
    65296: ("front_axle_angle_deg", "rear_axle_angle_deg"),
    65297: ("front_axle_angle_cmd_deg", "rear_axle_angle_cmd_deg"),
    65298: ("speed_cmd_mps",),
    65299: ("drive_speed_ratio", "front_wheel_speed_radps", "rear_wheel_speed_radps"),
}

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

_ANGLES = frozenset({"heading_deg", "course_deg"})
#: The columns of a run that the encoder reads; any other column is ignored.
_RUN_COLUMNS = frozenset(
    {c for chans in MESSAGE_CHANNEL_INPUTS.values() for c in chans} | {"x_m", "y_m", "z_m"} | set(STATUS_FIELDS)
)
_POSITION_PGNS = (129025, 129029, 65267)
_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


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

    @classmethod
    def none(cls) -> "ChannelNoise":
        """Every channel clean."""
        return cls(**{f.name: 0.0 for f in fields(cls)})


def default_node_names() -> dict[int, int]:
    """64-bit NAMEs of the bus's nodes (industry group 2, self-configurable, maker code 1:
    reserved, nobody's real code), by source address; the same as the synthetic bus's."""
    return {
        sa: int(
            j1939.encode_names(
                identity_number=0x1000 + sa,
                manufacturer_code=1,
                ecu_instance=0,
                function_instance=0,
                function=function,
                vehicle_system=1,
                vehicle_system_instance=0,
                industry_group=2,
                arbitrary_address_capable=1,
            )
        )
        for sa, function in NODE_ADDRESSES.items()
    }


def sample_times(pgn: int, t0: float, t1: float, *, anchor_s: float | None = None,
                 period_s: float | None = None) -> np.ndarray:
    """Times (s, run time) of a message's samples over a run spanning ``[t0, t1]``.

    ``t0 + MESSAGE_OFFSETS_S[pgn] + k * period`` for k = 0, 1, ... while within ``t1``,
    rounded to the microsecond.  A multi-frame message completes at these times.

    With ``anchor_s`` (run time of one sample, e.g. the first of that message in a real
    log) the samples are phase-locked to it instead: ``anchor_s + k * period`` for every
    integer k (negative too) that falls within ``[t0, t1]``.  ``period_s`` replaces the
    schedule's period (:data:`~gtrac_id.can.encode.BUS_SCHEDULE`).
    """
    period = BUS_SCHEDULE[pgn].period_s if period_s is None else float(period_s)
    if not period > 0:
        raise ValueError(f"PGN {pgn}: period {period} must be > 0")
    if anchor_s is None:
        first = t0 + MESSAGE_OFFSETS_S[pgn]
    else:
        first = anchor_s + period * np.ceil((t0 - anchor_s) / period - 1e-9)
    if first > t1 + 1e-9:
        return np.empty(0)
    n = int(np.floor((t1 - first) / period + 1e-9)) + 1
    return np.round(first + period * np.arange(n), 6)


class _Run:
    """The run's columns as float arrays on its time base."""

    def __init__(self, run):
        try:
            import pandas as pd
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
        return name in self.cols and bool(np.isfinite(self.cols[name]).any())

    def at(self, name: str, t: np.ndarray) -> np.ndarray:
        """Linear interpolation (compass angles unwrapped first, then modulo 360)."""
        v = self.cols.get(name)
        if v is None:
            return np.full(t.shape, np.nan)
        if name in _ANGLES:
            ok = np.isfinite(v)
            u = v.copy()
            u[ok] = np.unwrap(v[ok], period=360.0)
            return np.mod(np.interp(t, self.t, u), 360.0)
        return np.interp(t, self.t, v)

    def hold(self, name: str, t: np.ndarray, default: float) -> np.ndarray:
        """Zero-order hold of a status column (its last value at or before t)."""
        v = self.cols.get(name)
        if v is None:
            return np.full(t.shape, default)
        k = np.clip(np.searchsorted(self.t, t + 1e-9, side="right") - 1, 0, self.t.size - 1)
        return v[k]

    def distance(self, name: str, t: np.ndarray) -> np.ndarray:
        """Distance travelled (integral of |speed|) from the run's start to t, m."""
        v = np.abs(np.nan_to_num(self.cols[name]))
        d = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(self.t))])
        return np.interp(t, self.t, d)


def _rng(entropy, pgn: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(pgn, stream)))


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


def _metres_to_degrees(lat_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Degrees of latitude and of longitude per metre north and east (WGS84 radii)."""
    s2 = np.sin(np.radians(lat_deg)) ** 2
    w = np.sqrt(1.0 - _WGS84_E2 * s2)
    meridian = _WGS84_A * (1.0 - _WGS84_E2) / w**3
    normal = _WGS84_A / w
    return np.degrees(1.0 / meridian), np.degrees(1.0 / (normal * np.cos(np.radians(lat_deg))))


class _Sampler:
    """The run's channels at one message's sample times, with that message's noise."""

    def __init__(self, run: _Run, t: np.ndarray, noise: ChannelNoise | None, rng: np.random.Generator):
        self.run, self.t, self.noise, self.rng = run, t, noise, rng

    def _noise(self, channel: str) -> np.ndarray | float:
        sd = 0.0 if self.noise is None else self.noise.std(channel)
        return self.rng.normal(0.0, sd, self.t.shape) if sd > 0 else 0.0

    def __call__(self, channel: str) -> np.ndarray:
        v = self.run.at(channel, self.t) + self._noise(channel)
        return np.mod(v, 360.0) if channel in _ANGLES else v

    def clean(self, channel: str) -> np.ndarray:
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
            per_n, per_e = _metres_to_degrees(lat)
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


def _has_inputs(run: _Run, pgn: int, origin) -> bool:
    if pgn in _POSITION_PGNS:
        return (run.has("lat_deg") and run.has("lon_deg")) or (origin is not None and run.has("x_m") and run.has("y_m"))
    return any(run.has(c) for c in MESSAGE_CHANNEL_INPUTS[pgn])


def _message_signals(pgn: int, s: _Sampler, t_abs: np.ndarray, origin, engine_config: Mapping[str, float]) -> dict[str, np.ndarray]:
    """The signals of one message (physical DBC values) at the sampler's times."""
    n = s.t.size
    full = lambda x: np.full(n, float(x))  # noqa: E731
    # NMEA 2000 SID ties the messages of one 100 ms GNSS epoch together.
    sid = np.floor(s.t / 0.1 + 1e-6) % 250
    if pgn == 61444:
        torque = s("engine_torque_pct")
        return {
            "EngTorqueMode": full(0),  # low idle governor / no request: the engine's own governor
            "DriversDemandEngPercentTorque": torque,
            "ActualEngPercentTorque": torque,
            "EngSpeed": s("engine_speed_rpm"),
            "SrcAddrssOfCtrllngDvcForEngCtrl": full(0x03),  # the CVT controls the engine speed
            "EngStarterMode": full(0),  # start not requested
            "EngDemandPercentTorque": torque,
        }
    if pgn == 65251:
        sig = {k: full(v) for k, v in engine_config.items()}
        sig["EngReferenceTorque"] = s.clean("engine_reference_torque_nm")
        return sig
    if pgn == 65096:
        speed, direction = _signed(s("wheel_speed_mps"))
        return {
            "WheelBasedMachineSpeed": speed,
            "WheelBasedMachineDistance": np.mod(s.run.distance("wheel_speed_mps", s.t), 4.2e6),
            "WheelBasedMachineDirection": direction,
            "KeySwitchState": full(1),  # not off
            "OperatorDirectionReversed": full(0),
        }
    if pgn == 65097:
        speed, direction = _signed(s("ground_speed_mps"))
        return {
            "GroundBasedMachineSpeed": speed,
            "GroundBasedMachineDistance": np.mod(s.run.distance("ground_speed_mps", s.t), 4.2e6),
            "GroundBasedMachineDirection": direction,
        }
    if pgn == 61449:
        # VDC2 is ISO 8855 already (channels.py): only the unit of the yaw rate changes.
        return {
            "YawRate": np.radians(s("yaw_rate_dps")),
            "LateralAcceleration": s("ay_mps2"),
            "LongitudinalAcceleration": s("ax_mps2"),
        }
    if pgn == 44032:
        state = s.status("steer_state")
        ready = np.where(state == 2, 0.0, 1.0)  # a steering fault: not ready
        return {
            "EstimatedCurvature": _curvature_iso11783(s("curvature_per_m")),
            "MechanicalSystemLockout": full(0),  # not active
            "GuidanceSteeringSystemReadiness": ready,
            "SteeringInputPositionStatus": full(1),  # in position
            "RequestResetCommandStatus": full(0),  # no reset required
            "GuidanceLimitStatus": full(0),  # not limited
            "GuidanceSystemCmdExitReasonCode": full(0),  # no reason
        }
    if pgn == 44288:
        return {
            "CurvatureCmd": _curvature_iso11783(s("curvature_cmd_per_m")),
            "CurvatureCmdStatus": s.status("command_status"),
        }
    if pgn in _POSITION_PGNS:
        lat, lon, alt = s.position(origin)
        sig = {"Latitude": lat, "Longitude": lon}
        if pgn == 129029:
            sig.update(
                {
                    "SID": sid,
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
    if pgn == 129026:
        return {
            "SID": sid,
            "COGReference": full(0),  # true
            "COG": _compass_rad(s("course_deg")),
            "SOG": np.abs(s("sog_mps")),
        }
    if pgn == 127250:
        return {"SID": sid, "Heading": _compass_rad(s("heading_deg")), "HeadingReference": full(0)}
    if pgn == 65296:
        mode_default = s.status("steer_mode_cmd")
        mode = s.status("steer_mode") if "steer_mode" in s.run.cols else mode_default
        return {
            "FrontAxleAngle": s("front_axle_angle_deg"),
            "RearAxleAngle": s("rear_axle_angle_deg"),
            "SteerMode": mode,
            "SteerState": s.status("steer_state"),
        }
    if pgn == 65297:
        return {
            "FrontAxleAngleCmd": s("front_axle_angle_cmd_deg"),
            "RearAxleAngleCmd": s("rear_axle_angle_cmd_deg"),
            "SteerModeCmd": s.status("steer_mode_cmd"),
            "CommandStatus": s.status("command_status"),
        }
    if pgn == 65298:
        speed, direction = _signed(s("speed_cmd_mps"))
        return {"TargetSpeed": speed, "Direction": direction, "MaxAcceleration": s.status("max_accel_mps2")}
    if pgn == 65299:
        return {
            "DriveSpeedRatio": s("drive_speed_ratio"),
            "FrontWheelSpeed": s("front_wheel_speed_radps"),
            "RearWheelSpeed": s("rear_wheel_speed_radps"),
            "CurrentGear": s.status("current_gear"),  # default 126 (raw 251): a CVT, no gear
        }
    raise KeyError(f"no channel encoder for PGN {pgn}")


#: EC1 fields besides the reference torque (a Lintrac 130 class engine: idle 800 rpm,
#: high idle 2350 rpm); the rest is sent as not available.
DEFAULT_ENGINE_CONFIG: dict[str, float] = {"EngSpeedAtIdlePoint1": 800.0, "EngSpeedAtHighIdlePoint6": 2350.0}


def run_signals(
    run,
    *,
    start_s: float = DEFAULT_START_S,
    noise: ChannelNoise | None = None,
    seed: int | None = None,
    origin=None,
    messages: Iterable[int] | None = None,
    engine_config: Mapping[str, float] | None = None,
    phases: Mapping[int, tuple[float, float]] | None = None,
    _entropy=None,
) -> dict[int, tuple[np.ndarray, dict[str, np.ndarray]]]:
    """The signal values of every message that :func:`encode_run` sends, before encoding.

    The keyword arguments are those of :func:`encode_run`.

    Returns
    -------
    dict of int to (time_s, signals)
        Per PGN: the sample times (epoch s: ``start_s`` plus run time; for a multi-frame
        message the time its last frame completes it) and the physical signal values in
        the DBC's units and signs (noise included, not yet quantised).
    """
    r = run if isinstance(run, _Run) else _Run(run)
    entropy = _entropy if _entropy is not None else np.random.SeedSequence(seed).entropy
    if messages is None:
        pgns = [p for p in BUS_SCHEDULE if p in MESSAGE_CHANNEL_INPUTS and _has_inputs(r, p, origin)]
    else:
        pgns = list(messages)
        unknown = [p for p in pgns if p not in MESSAGE_CHANNEL_INPUTS]
        if unknown:
            raise KeyError(f"no channel encoder for PGN(s) {unknown}")
    config = DEFAULT_ENGINE_CONFIG if engine_config is None else dict(engine_config)
    out = {}
    for pgn in pgns:
        anchor, period = (phases or {}).get(pgn, (None, None))
        t = sample_times(pgn, float(r.t[0]), float(r.t[-1]), period_s=period,
                         anchor_s=None if anchor is None else float(anchor) - start_s)
        t_abs = start_s + t
        sampler = _Sampler(r, t, noise, _rng(entropy, pgn, 0))
        out[pgn] = (t_abs, _message_signals(pgn, sampler, t_abs, origin, config))
    return out


def _transport_span(database: Database, pgn: int) -> float:
    """Time from a multi-frame message's first frame to its last, s."""
    if BUS_SCHEDULE[pgn].transport == "single":
        return 0.0
    probe = encode_samples(database, pgn, np.zeros(1), {})
    return float(probe.timestamp_s.max() - probe.timestamp_s.min())


def encode_run(
    database: Database,
    run,
    *,
    start_s: float = DEFAULT_START_S,
    noise: ChannelNoise | None = None,
    seed: int | None = None,
    drop_fraction: float = 0.0,
    origin=None,
    messages: Iterable[int] | None = None,
    names: Mapping[int, int] | None = None,
    engine_config: Mapping[str, float] | None = None,
    phases: Mapping[int, tuple[float, float]] | None = None,
) -> FrameChunk:
    """Encode a run of canonical channels into the frames of the G-trac bus.

    Parameters
    ----------
    database : Database
        The project DBC (:func:`gtrac_id.can.dbc.load_database`).
    run : pandas.DataFrame or dict of str to ndarray
        ``time_s`` (a column, a key, or the DataFrame's index: seconds from the test
        start, strictly increasing, typically a uniform 1 ms grid) and canonical channels
        (scalars are broadcast), NaN where unknown.  Positions as ``lat_deg``/``lon_deg``
        (the antenna's: the lever arm is the simulator's business), or ``x_m``/``y_m``
        (east, north; optional ``z_m`` up) about ``origin`` (lat/lon win when a run has
        both).  Optional status columns, held from one value to the next: see
        :data:`STATUS_FIELDS`.  Other columns are ignored.
    start_s : float
        Epoch time of run time 0: the log's timestamps are ``start_s + time``.
    noise : ChannelNoise, optional
        Measurement noise added before quantisation; None for none.
    seed : int, optional
        Seed of the noise and of the drops; the same seed gives the same frames, and
        the noise does not depend on ``drop_fraction``.
    drop_fraction : float
        Fraction of the message samples lost on the bus, at random: a lost single-frame
        message is one frame; a lost BAM or fast packet loses its whole session (never
        part of one), so the dropped fraction of frames is about ``drop_fraction``.
        Counters and fast-packet sequence numbers are assigned before the loss, so a
        decoder sees the jumps.  Address claims are never dropped.
    origin : LocalFrame, optional
        Reference point of ``x_m``/``y_m`` (needed when the run has no lat/lon).
    messages : iterable of int, optional
        PGNs to send; default every message of which the run has a channel.
    names : dict of int to int, optional
        NAMEs to claim, by source address; default :func:`default_node_names`; ``{}``
        for no claims.
    engine_config : dict of str to float, optional
        EC1 signals other than the reference torque; default
        :data:`DEFAULT_ENGINE_CONFIG`.
    phases : dict of int to (float, float), optional
        Per PGN, ``(epoch time of one of its samples, period s)``: that message is sent
        at those times plus whole periods, within the run (:func:`sample_times` with an
        anchor), e.g. locked to the frames of a real log; a multi-frame message
        completes at them.  Messages not in it keep :data:`MESSAGE_OFFSETS_S` and their
        schedule's period.

    Returns
    -------
    FrameChunk
        Every frame in time order; ``records`` equals the number of frames.
    """
    if not 0.0 <= drop_fraction < 1.0:
        raise ValueError("drop_fraction must be in [0, 1)")
    entropy = np.random.SeedSequence(seed).entropy
    r = run if isinstance(run, _Run) else _Run(run)
    sig = run_signals(
        r, start_s=start_s, noise=noise, origin=origin, messages=messages, engine_config=engine_config,
        phases=phases, _entropy=entropy,
    )
    parts = []
    claims = default_node_names() if names is None else dict(names)
    if claims:  # at the run's start, 1 ms apart, before the first message
        parts.append(encode_address_claims(database, start_s + float(r.t[0]), claims))
    for pgn, (t, values) in sig.items():
        span = _transport_span(database, pgn)
        n = t.size
        # Counters (encode_samples counts 0, 1, ...) and fast-packet sequence numbers are
        # the sender's, so they are assigned to every sample before any loss.
        chunk = encode_samples(database, pgn, t - span, values)
        if drop_fraction > 0 and n:
            keep = _rng(entropy, pgn, 1).random(n) >= drop_fraction
            per = len(chunk) // n  # frames per sample: sessions never overlap (period >> span)
            chunk = chunk.select(np.repeat(keep, per))
        chunk.records = len(chunk)
        parts.append(chunk)
    out = merge_frames(parts)
    out.records = len(out)
    return out
