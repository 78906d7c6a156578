"""Canonical channels: from decoded message signals to the channels of docs/formats.md.

Every canonical channel comes from one or more messages; each message's converter below
turns the decoded signals of its samples (float64 arrays, NaN where missing) into the
channels it carries, with units in the channel names and the conventions of docs/formats.md
('Canonical channels'):

* axle angles, yaw rate and lateral acceleration positive to the left (ISO 8855);
* heading and course in compass degrees, clockwise from true north, 0..360;
* guidance curvature in 1/m, positive left: ISO 11783-7 sends it positive to the
  right in 1/km, so it is negated and scaled, never copied;
* speeds signed by their message's direction of travel (reverse is negative) where the
  message carries one, else the magnitude.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Iterator

import numpy as np

from gtrac_id.errors import UsageError

__all__ = [
    "CANONICAL_CHANNELS",
    "ANGLE_CHANNELS",
    "MESSAGE_CHANNELS",
    "MESSAGE_CHANNEL_INPUTS",
    "ChannelSpec",
    "channels_of_message",
    "resample",
    "resample_chunks",
]

#: The canonical channels, in the column order of decoded tables.
CANONICAL_CHANNELS: tuple[str, ...] = (
    "front_axle_angle_deg",
    "rear_axle_angle_deg",
    "front_axle_angle_cmd_deg",
    "rear_axle_angle_cmd_deg",
    "engine_speed_rpm",
    "engine_torque_pct",
    "engine_reference_torque_nm",
    "wheel_speed_mps",
    "ground_speed_mps",
    "speed_cmd_mps",
    "lat_deg",
    "lon_deg",
    "x_m",
    "y_m",
    "heading_deg",
    "course_deg",
    "sog_mps",
    "yaw_rate_dps",
    "ax_mps2",
    "ay_mps2",
    "drive_speed_ratio",
    "front_wheel_speed_radps",
    "rear_wheel_speed_radps",
    "curvature_cmd_per_m",
    "curvature_per_m",
)

#: The most points a uniform grid (``--rate HZ``) may have: 100 million rows, 2.8 hours at
#: :data:`MAX_GRID_RATE_HZ`.  The grid is made and written :data:`GRID_CHUNK_ROWS` rows at a
#: time, so this bounds the work and the output (26 float64 columns: 21 GB before
#: compression), not memory.  A longer grid is refused with one line (a log whose clock
#: jumps by years would otherwise ask for terabytes).
MAX_GRID_POINTS = 100_000_000

#: The finest grid ``--rate HZ`` may ask for, Hz: 10 kHz.  A CAN bus at 1 Mbit/s carries
#: at most about 8,000 frames/s of 8-byte extended frames (J1939's, some 125-130 bits each
#: with stuffing; 250 and 500 kbit/s buses a quarter and a half of that), so a finer grid
#: only interpolates between the samples it already has.
MAX_GRID_RATE_HZ = 10_000.0

#: Rows of a uniform grid made (and written) at a time: a native decode's chunk
#: (:data:`gtrac_id.can.frames.DEFAULT_CHUNK_FRAMES`), 13.6 MB of 26 float64 columns.
GRID_CHUNK_ROWS = 65_536

#: Channels that are compass angles (interpolated and compared modulo 360).
ANGLE_CHANNELS = frozenset({"heading_deg", "course_deg"})

Signals = dict[str, np.ndarray]


def _signed_by_direction(speed: np.ndarray, direction: np.ndarray | None) -> np.ndarray:
    """Negate a speed magnitude where the direction field says reverse (raw value 0)."""
    if direction is None:
        return speed
    return np.where(direction == 0, -speed, speed)


def _compass_deg(angle_rad: np.ndarray, reference: np.ndarray | None, variation_rad: np.ndarray | None) -> np.ndarray:
    """Compass degrees 0..360 from an NMEA 2000 angle; magnetic (reference 1) made true."""
    rad = angle_rad
    if reference is not None and variation_rad is not None:
        magnetic = (reference == 1) & np.isfinite(variation_rad)
        rad = np.where(magnetic, rad + np.nan_to_num(variation_rad), rad)
    return np.mod(np.degrees(rad), 360.0)


def _curvature_per_m(curvature_per_km_right: np.ndarray) -> np.ndarray:
    """ISO 11783-7 curvature (1/km, positive right) to ISO 8855 (1/m, positive left)."""
    return -curvature_per_km_right / 1000.0


# J1939-71 VDC2: the steering wheel angle (SPN 1807) is positive when steered to the left,
# and a positive yaw rate (SPN 1808) and lateral acceleration (SPN 1809) result when the
# vehicle turns counter-clockwise: already ISO 8855, so no sign change.


@dataclass(frozen=True)
class ChannelSpec:
    """One canonical channel of one message.

    Attributes
    ----------
    channel : str
    signal : str
        The project DBC's signal it needs; a message whose DBC (a user's ``--dbc``) has
        neither this SPN nor this name does not carry the channel.
    convert : callable (value, signals) -> ndarray
        From the signal's physical values (and the message's other signals, for
        direction or reference fields, which are optional) to the channel.
    spn : int or None
        The signal's J1939 SPN (:data:`SIGNAL_SPNS`), None for NMEA 2000 fields and the
        proprietary messages.
    """

    channel: str
    signal: str
    convert: Callable[[np.ndarray, Signals], np.ndarray] = staticmethod(lambda v, s: v)
    spn: int | None = None


#: PGN -> {the project DBC's signal name: its SPN} for every J1939 / ISO 11783 signal a
#: channel reads (direction fields included); the project DBC's ``SPN`` attributes say
#: the same (a test holds them equal).  A message of a user's DBC is searched by SPN first.
SIGNAL_SPNS: dict[int, dict[str, int]] = {
    61444: {"EngSpeed": 190, "ActualEngPercentTorque": 513},
    65251: {"EngReferenceTorque": 544},
    65096: {"WheelBasedMachineSpeed": 1862, "WheelBasedMachineDirection": 1864},
    65097: {"GroundBasedMachineSpeed": 1859, "GroundBasedMachineDirection": 1861},
    61449: {"YawRate": 1808, "LateralAcceleration": 1809, "LongitudinalAcceleration": 1810},
    44032: {"EstimatedCurvature": 5238},
    44288: {"CurvatureCmd": 5237},
    65267: {"Latitude": 584, "Longitude": 585},
}


def _spec(channel: str, signal: str, convert=None) -> ChannelSpec:
    return ChannelSpec(channel, signal) if convert is None else ChannelSpec(channel, signal, convert)


_POSITION = (_spec("lat_deg", "Latitude"), _spec("lon_deg", "Longitude"))

#: PGN -> the canonical channels its message carries.
MESSAGE_CHANNELS: dict[int, tuple[ChannelSpec, ...]] = {
    61444: (_spec("engine_speed_rpm", "EngSpeed"), _spec("engine_torque_pct", "ActualEngPercentTorque")),
    65251: (_spec("engine_reference_torque_nm", "EngReferenceTorque"),),
    65096: (_spec("wheel_speed_mps", "WheelBasedMachineSpeed", lambda v, s: _signed_by_direction(v, s.get("WheelBasedMachineDirection"))),),
    65097: (_spec("ground_speed_mps", "GroundBasedMachineSpeed", lambda v, s: _signed_by_direction(v, s.get("GroundBasedMachineDirection"))),),
    61449: (
        _spec("yaw_rate_dps", "YawRate", lambda v, s: np.degrees(v)),
        _spec("ay_mps2", "LateralAcceleration"),
        _spec("ax_mps2", "LongitudinalAcceleration"),
    ),
    44032: (_spec("curvature_per_m", "EstimatedCurvature", lambda v, s: _curvature_per_m(v)),),
    44288: (_spec("curvature_cmd_per_m", "CurvatureCmd", lambda v, s: _curvature_per_m(v)),),
    129025: _POSITION,
    129029: _POSITION,
    65267: _POSITION,
    129026: (
        _spec("course_deg", "COG", lambda v, s: _compass_deg(v, s.get("COGReference"), None)),
        _spec("sog_mps", "SOG"),
    ),
    127250: (_spec("heading_deg", "Heading", lambda v, s: _compass_deg(v, s.get("HeadingReference"), s.get("Variation"))),),
    65296: (_spec("front_axle_angle_deg", "FrontAxleAngle"), _spec("rear_axle_angle_deg", "RearAxleAngle")),
    65297: (_spec("front_axle_angle_cmd_deg", "FrontAxleAngleCmd"), _spec("rear_axle_angle_cmd_deg", "RearAxleAngleCmd")),
    65298: (_spec("speed_cmd_mps", "TargetSpeed", lambda v, s: _signed_by_direction(v, s.get("Direction"))),),
    65299: (
        _spec("drive_speed_ratio", "DriveSpeedRatio"),
        _spec("front_wheel_speed_radps", "FrontWheelSpeed"),
        _spec("rear_wheel_speed_radps", "RearWheelSpeed"),
    ),
}
MESSAGE_CHANNELS = {pgn: tuple(replace(spec, spn=SIGNAL_SPNS.get(pgn, {}).get(spec.signal)) for spec in specs)
                    for pgn, specs in MESSAGE_CHANNELS.items()}

#: PGN -> the canonical channels its message carries, by name: what the encoder needs
#: of a run to send the message (:mod:`gtrac_id.bus.encode_signals`; the position
#: messages also take ``x_m``/``y_m`` with an origin).
MESSAGE_CHANNEL_INPUTS: dict[int, tuple[str, ...]] = {
    pgn: tuple(spec.channel for spec in specs) for pgn, specs in MESSAGE_CHANNELS.items()
}


def channels_of_message(pgn: int, signals: Signals, layout=None) -> dict[str, np.ndarray]:
    """The canonical channels carried by one message's decoded samples.

    A channel takes its signal by SPN first, by name second: with the message's
    ``layout``, the signal that carries the SPN of the project DBC's signal
    (:data:`SIGNAL_SPNS`: engine speed is SPN 190 whatever a vendor's DBC calls it,
    ``EngineSpeed`` or ``EngSpeed``); where no signal of the layout carries that SPN,
    the signal of the project's name, unless that one says it carries another SPN.  The
    direction fields that sign the speeds are found the same way.

    Parameters
    ----------
    pgn : int
        The message's PGN.
    signals : dict of str to ndarray of float64, each shape (n,)
        The decoded signals of its n samples (NaN where missing), by the layout's names.
    layout : MessageLayout, optional
        The message's layout (the one ``signals`` were decoded with); without it the
        signals are found by the project DBC's names only.

    Returns
    -------
    dict of str to ndarray of float64, each shape (n,)
        Empty for messages that carry no canonical channel.  A channel whose signal the
        message's DBC (a user's ``--dbc``) lacks is left out.
    """
    specs = MESSAGE_CHANNELS.get(pgn, ())
    if not specs:
        return {}
    if layout is not None:
        signals = _by_spn(pgn, signals, layout)
    out = {}
    for spec in specs:
        value = signals.get(spec.signal)
        if value is not None:
            out[spec.channel] = np.asarray(spec.convert(value, signals), np.float64)
    return out


def _by_spn(pgn: int, signals: Signals, layout) -> Signals:
    """``signals`` under the project DBC's names of :data:`SIGNAL_SPNS`, found by SPN first."""
    view = None
    for name, spn in SIGNAL_SPNS.get(pgn, {}).items():
        found = layout.signal_by_spn(spn)
        if found is None:
            own = next((x for x in layout.signals if x.name == name), None)
            if own is None or own.spn is None or own.spn == spn:
                continue  # by name (or absent)
            found_values = None  # the project's name, but another SPN: not this signal
        elif found.name == name:
            continue
        else:
            found_values = signals.get(found.name)
        view = dict(signals) if view is None else view
        if found_values is None:
            view.pop(name, None)
        else:
            view[name] = found_values
    return signals if view is None else view


def _gap_free(t: np.ndarray, v: np.ndarray, angle: bool):
    """A channel's finite samples ready for :func:`_on_grid`: (times sorted, s; values,
    unwrapped when ``angle``; the longest interval bridged, s), or None without a sample."""
    ok = np.isfinite(v) & np.isfinite(t)
    t, v = t[ok], v[ok]
    if t.size == 0:
        return None
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    if t.size == 1:
        return t, v, 0.0
    dt = np.diff(t)
    pos = dt[dt > 0]
    max_gap = 1.5 * float(np.median(pos)) if pos.size else 0.0
    return t, (np.unwrap(v, period=360.0) if angle else v), max_gap


def _on_grid(prepared, grid: np.ndarray, angle: bool) -> np.ndarray:
    """A channel (:func:`_gap_free`) at the points of ``grid`` (s): NaN outside its span and
    inside its gaps.  Each point's value depends on that point only, so a grid gives the
    same values whole or in pieces."""
    out = np.full(grid.shape, np.nan)
    if prepared is None:
        return out
    t, vv, max_gap = prepared
    if t.size == 1:
        out[np.isclose(grid, t[0], rtol=0, atol=1e-9)] = vv[0]
        return out
    res = np.interp(grid, t, vv)
    # A grid point is valid only inside [t0, t_end] and between samples no further apart
    # than 1.5 median intervals: interpolation never bridges a gap.
    k = np.searchsorted(t, grid, side="right")
    inside = (k > 0) & (k < t.size) | np.isclose(grid, t[-1], rtol=0, atol=1e-9)
    k = np.clip(k, 1, t.size - 1)
    bridged = (t[k] - t[k - 1]) <= max_gap
    exact = np.isclose(grid, t[np.clip(k - 1, 0, t.size - 1)], rtol=0, atol=1e-9)
    good = inside & (bridged | exact)
    out[good] = res[good]
    if angle:
        out = np.mod(out, 360.0)
    return out


def resample(samples: dict[str, tuple[np.ndarray, np.ndarray]], rate_hz: float) -> dict[str, np.ndarray]:
    """Put channel samples on a uniform time grid, never interpolating across a gap.

    Parameters
    ----------
    samples : dict of str to (time_s, value) pairs of ndarray, each shape (n_c,)
        Every channel's samples (any order, NaN allowed).
    rate_hz : float
        Grid rate, Hz.

    Returns
    -------
    dict of str to ndarray, each shape (m,)
        ``time_s`` (the grid, from the first sample of any channel to the last) and one
        array per channel; NaN outside a channel's span and inside its gaps (intervals
        longer than 1.5 times its median interval).  Compass angles are interpolated
        modulo 360.

    Raises
    ------
    UsageError
        The grid would have more than :data:`MAX_GRID_POINTS` points.
    """
    t0, n, prepared = _grid_plan(samples, rate_hz)
    return _grid_rows(t0, rate_hz, 0, n, prepared)


def resample_chunks(samples: dict[str, tuple[np.ndarray, np.ndarray]], rate_hz: float,
                    chunk_rows: int = GRID_CHUNK_ROWS) -> Iterator[dict[str, np.ndarray]]:
    """:func:`resample`'s grid in pieces of at most ``chunk_rows`` rows, made one at a time.

    Parameters
    ----------
    samples : dict of str to (time_s, value) pairs of ndarray, each shape (n_c,)
        Every channel's samples (any order, NaN allowed).
    rate_hz : float
        Grid rate, Hz.
    chunk_rows : int
        Rows per piece.

    Yields
    ------
    dict of str to ndarray, each shape (m_i,)
        Consecutive rows of :func:`resample`'s result, equal to them value for value; one
        empty piece for a grid without a point.

    Raises
    ------
    UsageError
        The grid would have more than :data:`MAX_GRID_POINTS` points (at the first piece).
    """
    t0, n, prepared = _grid_plan(samples, rate_hz)
    for a in range(0, max(n, 1), chunk_rows):
        yield _grid_rows(t0, rate_hz, a, min(n, a + chunk_rows), prepared)


def _grid_plan(samples: dict[str, tuple[np.ndarray, np.ndarray]], rate_hz: float):
    """(first grid time, s; points; each channel's :func:`_gap_free` samples) of a grid."""
    if rate_hz <= 0:
        raise ValueError("rate must be positive")
    starts = [np.nanmin(t) for t, v in samples.values() if t.size and np.isfinite(v).any()]
    ends = [np.nanmax(t) for t, v in samples.values() if t.size and np.isfinite(v).any()]
    if not starts:
        return 0.0, 0, {c: None for c in samples}
    t0, t1 = min(starts), max(ends)
    points = np.floor((t1 - t0) * rate_hz + 1e-9) + 1
    if not points <= MAX_GRID_POINTS:
        raise UsageError(f"--rate {rate_hz:g} Hz: the samples span {t1 - t0:.6g} s, a grid of {points:.3g} points "
                         f"(at most {MAX_GRID_POINTS:.0e}); a lower rate, or the log's clock jumps")
    prepared = {name: _gap_free(np.asarray(t, np.float64), np.asarray(v, np.float64), name in ANGLE_CHANNELS)
                for name, (t, v) in samples.items()}
    return t0, int(points), prepared


def _grid_rows(t0: float, rate_hz: float, a: int, b: int, prepared: dict) -> dict[str, np.ndarray]:
    """Rows [a, b) of the grid from ``t0`` (s) at ``rate_hz`` (Hz): ``time_s`` and each channel."""
    grid = t0 + np.arange(a, b) / rate_hz
    out = {"time_s": grid}
    for name, prep in prepared.items():
        out[name] = _on_grid(prep, grid, name in ANGLE_CHANNELS)
    return out
