"""The scenario data model and its command arrays (see :mod:`gtrac_id.model.scenarios`).

:class:`Segment`, :class:`Setpoints` and :class:`Scenario`, the Python segment helpers
and :func:`commands`, which turns a scenario into the 20 ms command arrays of
GTRAC_SteerCommand and GTRAC_SpeedCommand.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any

import numpy as np

from gtrac_id.errors import UsageError

SCHEMA = "gtrac-id/scenario/1"

FRONT = "front_axle_angle_cmd_deg"
REAR = "rear_axle_angle_cmd_deg"
SPEED = "speed_cmd_mps"
MAX_ACCEL = "max_accel_mps2"
STATUS = "command_status"

#: The command channels a segment can drive, with their value before the first segment.
CHANNELS: dict[str, float] = {
    FRONT: 0.0,
    REAR: 0.0,
    SPEED: 0.0,
    MAX_ACCEL: math.nan,
    STATUS: 1.0,
}
_ALIASES = {"front": FRONT, "rear": REAR, "speed": SPEED, "max_accel": MAX_ACCEL,
            "status": STATUS}

SEGMENT_TYPES = ("hold", "ramp", "step", "chirp")
KINDS = ("turn", "min_turn_radius", "acceleration", "identification", "other")

#: What each segment type takes, as the scenario file's keys (required, optional); the
#: rest are errors.  SEGMENT_FILE_TO_ATTR: file key -> Segment attribute.
SEGMENT_REQUIRED = {"hold": ("value",), "ramp": ("to",), "step": ("value",),
             "chirp": ("amplitude", "f0_hz", "f1_hz")}
SEGMENT_OPTIONAL = {"hold": (), "ramp": ("from",), "step": (), "chirp": ("value",)}
SEGMENT_FILE_TO_ATTR = {"value": "value", "from": "from_value", "to": "to_value",
                 "amplitude": "amplitude", "f0_hz": "f0_hz", "f1_hz": "f1_hz"}
SEGMENT_KEYS = ("channel", "type", "start_s", "end_s", *SEGMENT_FILE_TO_ATTR)

# Encodable ranges of the command messages (dbc/gtrac_isobus.dbc): TargetSpeed 0.001 m/s per
# bit up to the last valid two-byte value 0xFAFF; MaxAcceleration 0.02 m/s^2 per bit up to
# the last valid one-byte value 250; axle angles well inside +-320 deg, but beyond 90 deg
# an axle angle means nothing (tan diverges), so that is the bound here.
_ANGLE_LIMIT_DEG = 90.0
_SPEED_LIMIT_MPS = 0xFAFF * 0.001
_ACCEL_LIMIT_MPS2 = 250 * 0.02

# Bus resolution of the angle commands: a command that encodes to 0.00 deg is zero for the
# steer mode.
_ANGLE_ZERO_DEG = 0.005


# --- the data ----------------------------------------------------------------------------


#: Wheelbase used to size the turn tests (a Lintrac 130 class tractor, about 2.5 m).  The
#: scenarios are command profiles and do not depend on a parameters file.
WHEELBASE_M = 2.5

def _number(value: Any, where: str, *, allow_none: bool = False,
            nan_is_none: bool = False) -> float | None:
    """``value`` as a finite float, or None if allowed; UsageError naming ``where``.

    ``nan_is_none``: NaN reads as None (the 'no limit' of max_accel_mps2).
    """
    if value is None:
        if allow_none:
            return None
        raise UsageError(f"{where}: is required (a number)")
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise UsageError(f"{where}: {value!r} is not a number")
    v = float(value)
    if math.isnan(v) and nan_is_none:
        return None
    if not math.isfinite(v):
        raise UsageError(f"{where}: {value!r} is not a finite number")
    return v


@dataclass(frozen=True)
class Segment:
    """One piece of one command channel over ``start_s <= t < end_s`` (see the module doc).

    ``from_value``/``to_value`` are the file's ``from``/``to``.  On ``max_accel_mps2`` a
    ``value`` of None (or NaN, stored as None) is 'no limit'.
    """

    channel: str
    type: str
    start_s: float
    end_s: float
    value: float | None = None
    from_value: float | None = None
    to_value: float | None = None
    amplitude: float | None = None
    f0_hz: float | None = None
    f1_hz: float | None = None

    def __post_init__(self) -> None:
        self._validate("segment")

    def _validate(self, where: str) -> None:
        def set_(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        channel = _ALIASES.get(self.channel, self.channel)
        if channel not in CHANNELS:
            raise UsageError(f"{where}.channel: unknown channel {self.channel!r}; known: "
                             f"{', '.join(CHANNELS)}")
        set_("channel", channel)
        if self.type not in SEGMENT_TYPES:
            raise UsageError(f"{where}.type: unknown segment type {self.type!r}; known: "
                             f"{', '.join(SEGMENT_TYPES)}")
        start = _number(self.start_s, f"{where}.start_s")
        end = _number(self.end_s, f"{where}.end_s")
        if start < 0:
            raise UsageError(f"{where}.start_s: {start!r} is negative")
        if not end > start:
            raise UsageError(f"{where}.end_s: {end!r} is not after start_s {start!r}")
        set_("start_s", start)
        set_("end_s", end)
        no_limit_ok = channel == MAX_ACCEL and self.type in ("hold", "step")
        given = {k for k, a in SEGMENT_FILE_TO_ATTR.items() if getattr(self, a) is not None}
        for key in given - set(SEGMENT_REQUIRED[self.type]) - set(SEGMENT_OPTIONAL[self.type]):
            raise UsageError(f"{where}.{key}: not used by a {self.type} segment (it takes "
                             f"{', '.join(SEGMENT_REQUIRED[self.type] + SEGMENT_OPTIONAL[self.type])})")
        for key in SEGMENT_REQUIRED[self.type]:
            attr = SEGMENT_FILE_TO_ATTR[key]
            none_ok = key == "value" and no_limit_ok
            set_(attr, _number(getattr(self, attr), f"{where}.{key}", allow_none=none_ok,
                               nan_is_none=none_ok))
        for key in SEGMENT_OPTIONAL[self.type]:
            attr = SEGMENT_FILE_TO_ATTR[key]
            set_(attr, _number(getattr(self, attr), f"{where}.{key}", allow_none=True))
        if self.type == "chirp":
            for key in ("f0_hz", "f1_hz"):
                if getattr(self, key) < 0:
                    raise UsageError(f"{where}.{key}: {getattr(self, key)!r} is negative")
        if channel == STATUS:
            if self.type not in ("hold", "step"):
                raise UsageError(f"{where}.type: command_status takes hold or step "
                                 f"segments, not {self.type}")
            if self.value not in (0.0, 1.0):
                raise UsageError(f"{where}.value: command_status is 0 (not intended to "
                                 f"steer) or 1 (intended to steer), not {self.value!r}")
        if channel == MAX_ACCEL:
            for key in ("value", "from", "to"):
                v = getattr(self, SEGMENT_FILE_TO_ATTR[key])
                if v is not None and not 0.0 <= v <= _ACCEL_LIMIT_MPS2:
                    raise UsageError(f"{where}.{key}: max_accel_mps2 {v!r} is outside 0.."
                                     f"{_ACCEL_LIMIT_MPS2:g} (null: no limit)")


@dataclass(frozen=True)
class Setpoints:
    """The nominal values a test holds (what the analysis compares against); None: none."""

    front_deg: float | None = None
    rear_deg: float | None = None
    speed_mps: float | None = None

    def __post_init__(self) -> None:
        for name in ("front_deg", "rear_deg", "speed_mps"):
            object.__setattr__(self, name, _number(getattr(self, name), f"setpoints.{name}",
                                                   allow_none=True))

    def as_dict(self) -> dict[str, float]:
        """The setpoints that are given, as a plain dict."""
        return {k: getattr(self, k) for k in ("front_deg", "rear_deg", "speed_mps")
                if getattr(self, k) is not None}


@dataclass(frozen=True)
class Scenario:
    """A command profile of the automation computer: see the module doc.

    Constructing one validates it (UsageError naming the field); ``segments`` is stored as
    a tuple.  ``setpoints`` are the test's nominal values, for the analysis and the manifest;
    the commands come from the segments alone.
    """

    name: str
    description: str
    kind: str
    setpoints: Setpoints
    duration_s: float
    segments: tuple[Segment, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise UsageError(f"name: {self.name!r} is not a non-empty string")
        if any(c.isspace() for c in self.name):
            raise UsageError(f"name: {self.name!r} contains white space")
        if not isinstance(self.description, str):
            raise UsageError(f"description: {self.description!r} is not a string")
        if self.kind not in KINDS:
            raise UsageError(f"kind: unknown kind {self.kind!r}; known: {', '.join(KINDS)}")
        sp = self.setpoints
        if sp is None:
            sp = Setpoints()
        elif isinstance(sp, Mapping):
            sp = setpoints_from_dict(sp)
        elif not isinstance(sp, Setpoints):
            raise UsageError(f"setpoints: {sp!r} is not a mapping of front_deg, rear_deg, "
                             f"speed_mps")
        object.__setattr__(self, "setpoints", sp)
        duration = _number(self.duration_s, "duration_s")
        if duration <= 0:
            raise UsageError(f"duration_s: {duration!r} is not positive")
        object.__setattr__(self, "duration_s", duration)
        segments = tuple(self.segments)
        for i, seg in enumerate(segments):
            if not isinstance(seg, Segment):
                raise UsageError(f"segments[{i}]: {seg!r} is not a Segment")
            if seg.end_s > duration + 1e-9:
                raise UsageError(f"segments[{i}].end_s: {seg.end_s!r} is after duration_s "
                                 f"{duration!r}")
        by_channel: dict[str, list[tuple[int, Segment]]] = {}
        for i, seg in enumerate(segments):
            by_channel.setdefault(seg.channel, []).append((i, seg))
        for items in by_channel.values():
            items.sort(key=lambda item: item[1].start_s)
            for (i, a), (j, b) in pairwise(items):
                if b.start_s < a.end_s - 1e-9:
                    raise UsageError(f"segments[{j}].start_s: {b.start_s!r} overlaps "
                                     f"segments[{i}] ({a.channel}, {a.start_s!r} to "
                                     f"{a.end_s!r})")
        object.__setattr__(self, "segments", segments)


# --- segment helpers for users who write scenarios in Python -----------------------------


def hold(channel: str, start_s: float, end_s: float, value: float | None) -> Segment:
    """``value`` from ``start_s`` to ``end_s``, kept afterwards (None on max_accel: no limit)."""
    return Segment(channel, "hold", start_s, end_s, value=value)


def ramp(channel: str, start_s: float, end_s: float, to: float,
         from_: float | None = None) -> Segment:
    """Linear from ``from_`` (default: the level at ``start_s``) to ``to`` at ``end_s``."""
    return Segment(channel, "ramp", start_s, end_s, from_value=from_, to_value=to)


def step(channel: str, start_s: float, end_s: float, value: float | None) -> Segment:
    """A rectangular pulse: ``value`` from ``start_s`` to ``end_s``, then back."""
    return Segment(channel, "step", start_s, end_s, value=value)


def chirp(channel: str, start_s: float, end_s: float, amplitude: float, f0_hz: float,
          f1_hz: float, centre: float | None = None) -> Segment:
    """A linear sweep from ``f0_hz`` to ``f1_hz`` around ``centre`` (default: the level)."""
    return Segment(channel, "chirp", start_s, end_s, value=centre, amplitude=amplitude,
                   f0_hz=f0_hz, f1_hz=f1_hz)


# --- the commands ------------------------------------------------------------------------


def steer_mode(front_deg: np.ndarray, rear_deg: np.ndarray) -> np.ndarray:
    """SteerModeCmd from the signs of the angle commands, shape (n,) uint8.

    0 front only (the rear command is zero), 1 coordinated 4WS (opposite signs), 2 crab
    (same signs), 3 independent (only the rear axle steered).  'Zero' is a command that
    encodes to 0.00 deg on the bus (|angle| < 0.005 deg).
    """
    f = np.asarray(front_deg, dtype=float)
    r = np.asarray(rear_deg, dtype=float)
    f_zero = np.abs(f) < _ANGLE_ZERO_DEG
    r_zero = np.abs(r) < _ANGLE_ZERO_DEG
    mode = np.where(np.sign(f) == np.sign(r), 2, 1).astype(np.uint8)
    mode[f_zero & ~r_zero] = 3
    mode[r_zero] = 0
    return mode


def _fill_channel(channel: str, segments: list[tuple[int, Segment]], t: np.ndarray,
                  dt_s: float) -> np.ndarray:
    level = CHANNELS[channel]
    out = np.full(t.shape, level, dtype=float)
    eps = 1e-9 * max(1.0, dt_s)
    for i, seg in sorted(segments, key=lambda item: item[1].start_s):
        i0 = int(np.searchsorted(t, seg.start_s - eps, side="left"))
        i1 = int(np.searchsorted(t, seg.end_s - eps, side="left"))
        tau = t[i0:i1] - seg.start_s
        length = seg.end_s - seg.start_s
        nan_value = math.nan if seg.value is None else seg.value
        if seg.type == "hold":
            out[i0:i1] = nan_value
            after = nan_value
        elif seg.type == "step":
            out[i0:i1] = nan_value
            after = level
        elif seg.type == "ramp":
            start = level if seg.from_value is None else seg.from_value
            if math.isnan(start):
                raise UsageError(f"segments[{i}].from: the ramp on {channel} starts from 'no "
                                 f"limit' at {seg.start_s:g} s: give from")
            out[i0:i1] = start + (seg.to_value - start) * (tau / length)
            after = seg.to_value
        else:  # chirp
            centre = level if seg.value is None else seg.value
            if math.isnan(centre):
                raise UsageError(f"segments[{i}].value: the chirp on {channel} has no centre "
                                 f"at {seg.start_s:g} s ('no limit'): give value")
            fmax = max(seg.f0_hz, seg.f1_hz)
            if fmax > 0.5 / dt_s:
                raise UsageError(f"segments[{i}].f1_hz: {fmax:g} Hz is above the Nyquist "
                                 f"frequency {0.5 / dt_s:g} Hz of the {dt_s:g} s command period")
            phase = 2.0 * math.pi * (seg.f0_hz * tau
                                     + (seg.f1_hz - seg.f0_hz) * tau**2 / (2.0 * length))
            out[i0:i1] = centre + seg.amplitude * np.sin(phase)
            after = centre
        out[i1:] = after
        level = after
    return out


def commands(scenario: Scenario, dt_s: float = 0.02) -> dict[str, np.ndarray]:
    """The commands of ``scenario`` every ``dt_s`` seconds, from 0 to ``duration_s``.

    Returns a dict of arrays, each of shape (n,) with ``n = floor(duration_s / dt_s) + 1``:
    ``time_s`` (``k * dt_s``), ``front_axle_angle_cmd_deg``, ``rear_axle_angle_cmd_deg``
    (ISO 8855, positive left), ``steer_mode_cmd`` (uint8, :func:`steer_mode`),
    ``command_status`` (uint8, 1 intended to steer), ``speed_cmd_mps`` (signed, negative
    reverse) and ``max_accel_mps2`` (NaN: no limit, MaxAcceleration 0xFF).  A value that the
    command messages cannot carry is a UsageError naming the channel and the time.
    """
    dt = _number(dt_s, "dt_s")
    if dt <= 0:
        raise UsageError(f"dt_s: {dt_s!r} is not positive")
    n = math.floor(scenario.duration_s / dt + 1e-9) + 1
    t = np.arange(n, dtype=float) * dt
    by_channel: dict[str, list[tuple[int, Segment]]] = {c: [] for c in CHANNELS}
    for i, seg in enumerate(scenario.segments):
        by_channel[seg.channel].append((i, seg))
    values = {c: _fill_channel(c, by_channel[c], t, dt) for c in CHANNELS}

    def check(channel: str, bad: np.ndarray, what: str) -> None:
        if bad.any():
            k = int(np.argmax(bad))
            raise UsageError(f"{channel}: {values[channel][k]:g} at {t[k]:g} s is {what}")

    for c in (FRONT, REAR):
        check(c, np.abs(values[c]) >= _ANGLE_LIMIT_DEG,
              f"not an axle angle (|angle| < {_ANGLE_LIMIT_DEG:g} deg)")
    check(SPEED, np.abs(values[SPEED]) > _SPEED_LIMIT_MPS,
          f"beyond TargetSpeed's range ({_SPEED_LIMIT_MPS:g} m/s)")
    a = values[MAX_ACCEL]
    check(MAX_ACCEL, ~np.isnan(a) & ((a < 0) | (a > _ACCEL_LIMIT_MPS2)),
          f"outside MaxAcceleration's range 0..{_ACCEL_LIMIT_MPS2:g} m/s^2")
    return {
        "time_s": t,
        FRONT: values[FRONT],
        REAR: values[REAR],
        "steer_mode_cmd": steer_mode(values[FRONT], values[REAR]),
        STATUS: values[STATUS].astype(np.uint8),
        SPEED: values[SPEED],
        MAX_ACCEL: values[MAX_ACCEL],
    }


def kinematic_radius_m(front_deg: float, rear_deg: float,
                       wheelbase_m: float | None = None) -> float:
    """R = L / |tan(front) - tan(rear)| at the rear axle (inf for crab or straight)."""
    L = WHEELBASE_M if wheelbase_m is None else wheelbase_m
    d = abs(math.tan(math.radians(front_deg)) - math.tan(math.radians(rear_deg)))
    return math.inf if d < 1e-12 else L / d


def setpoint_window(scenario: Scenario, dt_s: float = 0.02) -> tuple[float, float] | None:
    """The longest stretch (start_s, end_s) in which the commands equal every setpoint.

    None if the scenario has no setpoints or never meets them all at once.  The vehicle's
    transient is inside the window: it is where the commands are steady.
    """
    sp = scenario.setpoints
    pairs = [(FRONT, sp.front_deg), (REAR, sp.rear_deg), (SPEED, sp.speed_mps)]
    pairs = [(c, v) for c, v in pairs if v is not None]
    if not pairs:
        return None
    cmd = commands(scenario, dt_s)
    ok = np.ones(cmd["time_s"].shape, dtype=bool)
    for c, v in pairs:
        ok &= cmd[c] == v
    if not ok.any():
        return None
    edges = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    k = int(np.argmax(ends - starts))
    t = cmd["time_s"]
    return float(t[starts[k]]), float(t[ends[k]])


def setpoints_from_dict(data: Any) -> Setpoints:
    """The ``setpoints`` mapping of a scenario file (front_deg, rear_deg, speed_mps) as :class:`Setpoints`."""
    if not isinstance(data, Mapping):
        raise UsageError(f"setpoints: {data!r} is not a mapping of front_deg, rear_deg, "
                         f"speed_mps")
    known = ("front_deg", "rear_deg", "speed_mps")
    for key in data:
        if key not in known:
            raise UsageError(f"setpoints.{key}: unknown field; known: {', '.join(known)}")
    return Setpoints(**{k: data.get(k) for k in known})
