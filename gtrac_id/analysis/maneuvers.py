"""Finding the tests in a log, from the automation computer's commands.

A log (or a stretch of it) holds one of the validation campaign's tests
(docs/commands/metrics.md; the commands are those of the automation computer on the
G-trac bus, docs/formats.md):

``turn``
    Constant axle angle commands (at least one axle steered) and a constant non-zero
    speed command, held long enough for the tractor to settle and drive at least half a
    circle in steady state; crab steering (both axles commanded to the same angle)
    drives straight and needs 10 s of steady driving instead.
``min_turn_radius``
    A turn whose two axles are both commanded beyond the angles they reach: the measured
    mean angles of both axles stay below the commands by more than
    ``max(1 deg, 10 % of the command)`` (the axles saturate at their stops).
``acceleration``
    A speed step from standstill (a command of |v| < 0.05 m/s held for 0.5 s, the tractor
    at rest) to a target of at least 0.5 m/s within 0.1 s, with MaxAcceleration 0xFF (no
    limit, full throttle) on every frame of the target, held at least 5 s.
``other``
    Anything else (the identification run, a log without commands).

The steady window of a turn starts when the axle angles, the speed and the yaw rate have
settled (their 1 s centred moving means stay within a tolerance of their final values
until the commands change) and ends at the last frame of the constant commands; it is
then shortened at its start to a whole number of circles of heading, which makes the
means and the circle fit exact under noise.  The window of an acceleration test runs
from the first speed-command frame carrying the full-throttle target to the first frame
of a lower command (the drop).  A manifest entry (:class:`gtrac_id.manifest.ManifestEntry`)
overrides the test kind, the name and the window.

A gap of more than 0.25 s in the commands ends a stretch (the tractor's watchdog stops
it), unless the logger lost the whole bus then (:func:`logger_gaps`: no other message
in it either, and the speed does not drop across it): the tractor got the commands and
drove on, so the stretch goes on across the gap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from gtrac_id.analysis.logdata import CommandProfile, LogData, command_profile

__all__ = [
    "TEST_KINDS",
    "TestSegment",
    "command_stretches",
    "profile_stretches",
    "logger_gaps",
    "settle_time",
    "whole_circle_window",
    "find_tests",
    "classify",
    "ground_speed",
    "heading_unwrapped",
]

#: The kinds of test a log can hold, as the metrics report them.
TEST_KINDS = ("turn", "min_turn_radius", "acceleration", "other")

_ANGLE_TOL_DEG = 0.005  # half the 0.01 deg resolution of the commands: 'unchanged'
_SPEED_TOL_MPS = 0.0005  # half the 1 mm/s resolution of TargetSpeed
_MAX_COMMAND_GAP_S = 0.25  # the tractor's 200 ms watchdog, plus a frame
_LOGGER_EDGE_S = 0.05  # a logger gap's ends: other messages' last/first frames may lie this far inside
_STOP_DROP_MPS = 0.1  # a watchdog stop: the speed after a gap this much lower (or 10 %)
_STOP_SPEED_S = 0.5  # speed before and after a gap: the mean over this long
_HEADING_GAP_S = 0.5  # a heading gap longer than this is unwrapped along the yaw rate
_STEERED_DEG = 0.5  # an axle commanded to at least this is steered
_MIN_TURN_STRETCH_S = 8.0
_MIN_TURN_STEADY_DEG = 180.0  # steady heading change a non-crab turn needs
_MIN_CRAB_STEADY_S = 10.0
_CRAB_EQUAL_DEG = 0.05
_SETTLE_MA_S = 1.0
_STANDSTILL_CMD_MPS = 0.05
_STANDSTILL_MPS = 0.2
_STEP_RISE_S = 0.1
_MIN_STEP_TARGET_MPS = 0.5
_MIN_HOLD_S = 5.0


@dataclass(frozen=True)
class TestSegment:
    """One test found in a log.

    Attributes
    ----------
    test : str
        One of :data:`TEST_KINDS`.
    name : str or None
        ``turn_20_0`` (front and rear commands), ``min_turn_radius``, ``acceleration``,
        or the manifest's name; None for ``other`` without one.
    window_s : tuple of float
        The analysis window, log time, s (see the module doc).
    span_s : tuple of float
        The stretch of constant commands the window lies in (turns: from the first to
        the last frame of the held steering; acceleration: the window), log time, s.
    front_cmd_deg, rear_cmd_deg, speed_cmd_mps : float or None
        The commands held over the span (None where the log has none).
    crab : bool
        Both axles commanded to the same non-zero angle: the tractor drives straight.
    circles : float or None
        Turns of heading inside the window (whole numbers when there was room).
    settled_s : float or None
        When the tractor had settled (turns), log time, s.
    window_source : str
        ``auto`` (found here), ``manifest`` (its window_s) or ``log`` (the whole log).
    """

    test: str
    name: str | None
    window_s: tuple[float, float]
    span_s: tuple[float, float]
    front_cmd_deg: float | None = None
    rear_cmd_deg: float | None = None
    speed_cmd_mps: float | None = None
    crab: bool = False
    circles: float | None = None
    settled_s: float | None = None
    window_source: str = "auto"

    @property
    def duration_s(self) -> float:
        return self.window_s[1] - self.window_s[0]


def command_stretches(
    time_s: np.ndarray, values: list[np.ndarray], tolerances: list[float], max_gap_s: float = _MAX_COMMAND_GAP_S,
    bridges: tuple[tuple[float, float], ...] = (),
) -> list[tuple[int, int]]:
    """Runs of unchanged commands.

    Parameters
    ----------
    time_s : ndarray, shape (n,)
        Frame times, sorted, s.
    values : list of ndarray, each shape (n,)
        The command channels (NaN compares equal to NaN).
    tolerances : list of float
        A change larger than this (per channel) ends a run.
    max_gap_s : float
        A gap between frames longer than this ends a run too, s...
    bridges : tuple of (float, float)
        ...unless it lies in one of these logger gaps (:func:`logger_gaps`, log time, s):
        the gap from frame ``p`` to frame ``q`` is bridged when a logger gap ``(a, b)``
        has ``p <= a``, ``b <= q`` and neither ``a - p`` nor ``q - b`` exceeds
        ``max_gap_s``.

    Returns
    -------
    list of (first, last) index pairs, inclusive, in time order.
    """
    def fetch(part: slice) -> tuple[np.ndarray, list[np.ndarray]]:
        return time_s[part], [v[part] for v in values]

    return _runs(_block_changes(time_s.size, fetch, tolerances, max_gap_s, CommandProfile.BLOCK, bridges))


def _bridged(p: np.ndarray, q: np.ndarray, bridges: tuple[tuple[float, float], ...], max_gap_s: float) -> np.ndarray:
    """Which frame gaps ``(p[i], q[i])`` lie in a logger gap (see :func:`command_stretches`)."""
    out = np.zeros(p.shape, bool)
    for a, b in bridges:
        out |= (p <= a) & (b <= q) & (a - p <= max_gap_s) & (q - b <= max_gap_s)
    return out


def _changes(time_s: np.ndarray, values: list[np.ndarray], tolerances: list[float], max_gap_s: float,
             bridges: tuple[tuple[float, float], ...] = ()) -> np.ndarray:
    """Where a run starts (bool, shape (n,)): the first entry, a gap, or a change."""
    n = time_s.size
    change = np.zeros(n, bool)
    change[0] = True
    if n > 1:
        gap = np.diff(time_s) > max_gap_s
        if bridges and gap.any():
            at = np.flatnonzero(gap)
            gap[at[_bridged(time_s[at], time_s[at + 1], bridges, max_gap_s)]] = False
        change[1:] |= gap
        for v, tol in zip(values, tolerances):
            a, b = v[1:], v[:-1]
            nan_a, nan_b = np.isnan(a), np.isnan(b)
            with np.errstate(invalid="ignore"):
                diff = np.abs(a - b) > tol
            change[1:] |= (nan_a != nan_b) | (diff & ~nan_a & ~nan_b)
    return change


def _block_changes(n: int, fetch, tolerances: list[float], max_gap_s: float, block: int,
                   bridges: tuple[tuple[float, float], ...] = ()) -> np.ndarray:
    """:func:`_changes` of n entries, ``fetch(slice)`` giving their times and values,
    computed ``block`` entries at a time: each entry's change depends on it and the one
    before only, so the mask is the same, with transients of a block and not of a log."""
    parts = []
    for start in range(0, n, block):
        lo = max(start - 1, 0)  # one entry before the block: its first entry's change
        t, values = fetch(slice(lo, min(start + block, n)))
        ch = _changes(t, values, tolerances, max_gap_s, bridges)
        parts.append(ch if lo == start else ch[1:])
    return np.concatenate(parts) if parts else np.zeros(0, bool)


def _runs(change: np.ndarray) -> list[tuple[int, int]]:
    if change.size == 0:
        return []
    starts = np.flatnonzero(change)
    ends = np.append(starts[1:] - 1, change.size - 1)
    return list(zip(starts.tolist(), ends.tolist()))


def profile_stretches(prof: CommandProfile, channels: list[str], tolerances: list[float],
                      max_gap_s: float = _MAX_COMMAND_GAP_S,
                      bridges: tuple[tuple[float, float], ...] = ()) -> list[tuple[int, int]]:
    """:func:`command_stretches` of held channels of a profile, block by block.

    The same runs as ``command_stretches(prof.time_s, [getattr(prof, c) ...], ...)``
    (each entry's change depends on it and the one before only), without the whole
    held channels: a long log's profile costs its time line and a bool per entry.

    Returns
    -------
    list of (first, last) index pairs into ``prof.time_s``, inclusive, in time order.
    """
    def fetch(part: slice) -> tuple[np.ndarray, list[np.ndarray]]:
        return prof.time_s[part], [prof.held(c, part) for c in channels]

    return _runs(_block_changes(len(prof), fetch, tolerances, max_gap_s, prof.BLOCK, bridges))


def logger_gaps(data: LogData, profile: CommandProfile | None = None,
                max_gap_s: float = _MAX_COMMAND_GAP_S) -> tuple[tuple[float, float], ...]:
    """The gaps in the commands that the logger made, not the automation computer.

    A gap of more than ``max_gap_s`` between two command frames (the union of
    GTRAC_SteerCommand and GTRAC_SpeedCommand) normally ends a stretch of constant
    commands: the tractor's watchdog stops it after 200 ms without a command.  But when
    the logger lost the whole bus for a while (an overflow), the commands are missing
    from the log while the tractor got them and kept going.  A command gap ``(a, b)``
    (the frames either side) is the logger's when

    * the log carries messages of the tractor's own (anything but the commands) and none
      of them has a frame more than 0.05 s inside the gap: nothing at all was logged
      (a watchdog stop of the tractor leaves its status messages on the bus), and
    * the speed over ground does not show a watchdog stop: its mean over the 0.5 s after
      ``b`` is not lower than over the 0.5 s before ``a`` by more than
      max(0.1 m/s, 10 %) (the stop ramps the speed to standstill).

    Parameters
    ----------
    data : LogData
    profile : CommandProfile, optional
        :func:`gtrac_id.analysis.logdata.command_profile` of ``data``.
    max_gap_s : float
        Shorter gaps are not gaps, s.

    Returns
    -------
    tuple of (float, float)
        The logger gaps, log time of the command frames either side, s, in time order.
    """
    def make(data: LogData) -> tuple:
        prof = profile if profile is not None else command_profile(data)
        t = prof.time_s
        if t.size < 2:
            return ((),)
        at = np.flatnonzero(np.diff(t) > max_gap_s)
        others = [m["time_s"] for pgn, m in data.messages.items()
                  if pgn not in (65297, 65298) and m["time_s"].size > 0]
        if at.size == 0 or not others:
            return ((),)
        vt, vv, _ = ground_speed(data)
        out = []
        for i in at.tolist():
            a, b = float(t[i]), float(t[i + 1])
            inside = [_between(ts, a + _LOGGER_EDGE_S, b - _LOGGER_EDGE_S) for ts in others]
            if any(sel.stop > sel.start for sel in inside):
                continue  # the bus was logged: the automation computer was silent
            before = vv[_between(vt, a - _STOP_SPEED_S, a)]
            after = vv[_between(vt, b, b + _STOP_SPEED_S)]
            if before.size and after.size:
                v0, v1 = float(np.mean(np.abs(before))), float(np.mean(np.abs(after)))
                if v1 < v0 - max(_STOP_DROP_MPS, 0.1 * v0):
                    continue  # slowed down: a watchdog stop
            out.append((a, b))
        return (tuple(out),)

    return _derived(data, ("logger_gaps", max_gap_s), make)[0]


def ground_speed(data: LogData) -> tuple[np.ndarray, np.ndarray, str | None]:
    """Speed over ground: the radar's (65097) where the log has it, else GNSS SOG (129026).

    Returns
    -------
    time_s, speed_mps : ndarray, shape (k,)
    source : str or None
        ``ground_speed_mps`` or ``sog_mps`` (None: neither).
    """
    t, v = data.signal(65097, "ground_speed_mps")
    if t.size >= 2:
        return t, v, "ground_speed_mps"
    t, v = data.signal(129026, "sog_mps")
    if t.size >= 2:
        return t, v, "sog_mps"
    return np.empty(0), np.empty(0), None


def _derived(data: LogData, key: str, make) -> tuple:
    """``make(data)`` once per log: every test found reads the same whole-log series
    (a long log holds hundreds), so it is kept, read-only, in ``data.derived``."""
    hit = data.derived.get(key)
    if hit is None:
        hit = make(data)
        for a in hit:
            if isinstance(a, np.ndarray):
                a.flags.writeable = False
        data.derived[key] = hit
    return hit


def heading_unwrapped(data: LogData) -> tuple[np.ndarray, np.ndarray]:
    """Heading (127250) unwrapped, compass degrees (clockwise); else the yaw rate integrated.

    Across a stretch of more than 0.5 s without heading (a logger gap), the whole turns
    are those of the yaw rate (61449) integrated over it (interpolated where it is
    missing too): a tight turn goes through more than half a circle in a few seconds,
    which plain unwrapping cannot tell.

    Returns
    -------
    time_s, heading_deg : ndarray, shape (k,)
        Continuous (no 360 deg jumps); from the yaw rate, only its changes are meaningful.
        Read-only (computed once per log).
    """
    return _derived(data, "heading_unwrapped", _heading_unwrapped)


def _heading_unwrapped(data: LogData) -> tuple[np.ndarray, np.ndarray]:
    t, h = data.signal(127250, "heading_deg")
    if t.size >= 2:
        u = np.unwrap(h, period=360.0)
        gaps = np.flatnonzero(np.diff(t) > _HEADING_GAP_S)
        tr, r = data.signal(61449, "yaw_rate_dps") if gaps.size else (np.empty(0), np.empty(0))
        for i in gaps.tolist() if tr.size >= 2 else ():
            a, b = float(t[i]), float(t[i + 1])
            inside = tr[_between(tr, a, b)]
            ts = np.concatenate([[a], inside, [b]])
            rs = np.interp(ts, tr, r)
            # Yaw rate is counter-clockwise positive, compass heading clockwise.
            turned = -float(np.sum(0.5 * (rs[1:] + rs[:-1]) * np.diff(ts)))
            u[i + 1:] += 360.0 * round((turned - (u[i + 1] - u[i])) / 360.0)
        return t, u
    tr, r = data.signal(61449, "yaw_rate_dps")
    if tr.size >= 2:
        steps = -0.5 * (r[1:] + r[:-1]) * np.diff(tr)
        return tr, np.concatenate([[0.0], np.cumsum(steps)])
    return np.empty(0), np.empty(0)


def _between(t: np.ndarray, t0: float, t1: float) -> slice:
    """The samples with t0 <= t <= t1 of sorted times t (the slice the mask
    ``(t >= t0) & (t <= t1)`` selects, found in log time rather than linear)."""
    return slice(int(np.searchsorted(t, t0, side="left")), int(np.searchsorted(t, t1, side="right")))


def _moving_mean(t: np.ndarray, v: np.ndarray, width_s: float) -> np.ndarray:
    """Centred moving mean over ``width_s`` of samples (t sorted), shape (k,)."""
    c = np.concatenate([[0.0], np.cumsum(v)])
    lo = np.searchsorted(t, t - 0.5 * width_s, side="left")
    hi = np.searchsorted(t, t + 0.5 * width_s, side="right")
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)


def settle_time(data: LogData, t0: float, t1: float) -> float:
    """When the tractor has settled inside a stretch of constant commands [t0, t1].

    For each of the front and rear axle angles, the yaw rate and the speed over ground
    (those the log carries), the 1 s centred moving mean must stay within a tolerance of
    the signal's final value (the median of the last 40 % of the stretch) from the
    settle time to ``t1``.  Tolerances: 0.1 deg for the axles, max(0.1 deg/s, 2 %) for
    the yaw rate, max(0.03 m/s, 2 %) for the speed, each at least five times the moving
    mean's own spread over the last 40 % (so a tractor that wobbles in steady state does
    not keep the window shut).  Half the averaging width is added as a margin.

    Returns
    -------
    float
        Log time, s; at most ``t0 + 0.6 (t1 - t0)``.
    """
    vt, vv, _ = ground_speed(data)
    signals = [
        (*data.signal(65296, "front_axle_angle_deg"), 0.1, 0.0),
        (*data.signal(65296, "rear_axle_angle_deg"), 0.1, 0.0),
        (*data.signal(61449, "yaw_rate_dps"), 0.1, 0.02),
        (vt, vv, 0.03, 0.02),
    ]
    ref_from = t0 + 0.6 * (t1 - t0)
    settled = t0
    for t, v, abs_tol, rel_tol in signals:
        sel = _between(t, t0, t1)
        t, v = t[sel], v[sel]
        if t.size < 10:
            continue
        ma = _moving_mean(t, v, _SETTLE_MA_S)
        tail = t >= ref_from
        if tail.sum() < 3:
            continue
        ref = float(np.median(v[tail]))
        tol = max(abs_tol, rel_tol * abs(ref), 5.0 * float(np.std(ma[tail])))
        out = np.flatnonzero(np.abs(ma - ref) > tol)
        if out.size:
            settled = max(settled, float(t[out[-1]]) + 0.5 * _SETTLE_MA_S)
    return min(settled, ref_from)


def whole_circle_window(data: LogData, s0: float, t1: float) -> tuple[float, float, float | None]:
    """The longest window ending at ``t1``, starting at or after ``s0``, of whole circles.

    Returns
    -------
    start_s, end_s : float
        ``end_s`` is ``t1``; ``start_s`` is where the heading is a whole number of turns
        before its value at ``t1`` (interpolated), or ``s0`` when less than one turn fits.
    circles : float or None
        Turns of heading inside the window (None without heading or yaw rate).
    """
    t, h = heading_unwrapped(data)
    sel = (t >= s0) & (t <= t1)
    if sel.sum() < 3:
        return s0, t1, None
    t, h = t[sel], h[sel]
    h_end = float(np.interp(t1, t, h))
    h_start = float(np.interp(s0, t, h))
    d = np.abs(h_end - h)
    total = abs(h_end - h_start)
    n = math.floor(total / 360.0 + 1e-9)
    if n < 1:
        return s0, t1, total / 360.0
    target = n * 360.0
    k = np.flatnonzero(d >= target)
    if k.size == 0:  # pragma: no cover - total >= target implies a sample at or beyond it near s0
        return s0, t1, total / 360.0
    k = int(k[-1])
    if k + 1 < t.size and d[k + 1] != d[k]:
        start = float(t[k] + (d[k] - target) / (d[k] - d[k + 1]) * (t[k + 1] - t[k]))
    else:
        start = float(t[k])
    return max(start, s0), t1, float(n)


def _turn_name(front: float, rear: float) -> str:
    def fmt(v: float) -> str:
        return f"{round(v, 2):g}"

    return f"turn_{fmt(front)}_{fmt(rear)}"


def _mean_in(data: LogData, pgn: int, name: str, w: tuple[float, float]) -> float | None:
    t, v = data.signal(pgn, name)
    sel = _between(t, w[0], w[1])
    return float(v[sel].mean()) if sel.stop > sel.start else None


def _saturated(cmd: float, measured: float | None) -> bool:
    if measured is None or abs(cmd) < _STEERED_DEG:
        return False
    return abs(measured) < abs(cmd) - max(1.0, 0.1 * abs(cmd))


def _turn_tests(data: LogData, prof: CommandProfile) -> list[TestSegment]:
    out: list[TestSegment] = []
    if not prof.has_steer:
        return out
    vt, vv, _ = ground_speed(data)
    runs = profile_stretches(
        prof,
        ["front_deg", "rear_deg", "speed_mps", "command_status"],
        [_ANGLE_TOL_DEG, _ANGLE_TOL_DEG, _SPEED_TOL_MPS, 0.5],
        bridges=logger_gaps(data, prof),
    )
    for i0, i1 in runs:
        t0, t1 = float(prof.time_s[i0]), float(prof.time_s[i1])
        front, rear = prof.held("front_deg", i0), prof.held("rear_deg", i0)
        speed, status = prof.held("speed_mps", i0), prof.held("command_status", i0)
        if t1 - t0 < _MIN_TURN_STRETCH_S or not (np.isfinite(front) and np.isfinite(rear)):
            continue
        if max(abs(front), abs(rear)) < _STEERED_DEG or status == 0.0:
            continue
        if np.isfinite(speed):
            if abs(speed) < 0.1:
                continue
        else:  # no speed command: the tractor must be moving
            sel = (vt >= t0) & (vt <= t1)
            if not sel.any() or np.median(np.abs(vv[sel])) < _STANDSTILL_MPS:
                continue
        crab = abs(front - rear) <= _CRAB_EQUAL_DEG and front * rear > 0
        s0 = settle_time(data, t0, t1)
        if crab:
            if t1 - s0 < _MIN_CRAB_STEADY_S:
                continue
            start, end, circles = s0, t1, None
        else:
            start, end, circles = whole_circle_window(data, s0, t1)
            th, hh = heading_unwrapped(data)
            sel = (th >= s0) & (th <= t1)
            if sel.sum() < 3 or abs(hh[sel][-1] - hh[sel][0]) < _MIN_TURN_STEADY_DEG:
                continue
        w = (start, end)
        kind = "turn"
        if not crab and _saturated(front, _mean_in(data, 65296, "front_axle_angle_deg", w)) and _saturated(
            rear, _mean_in(data, 65296, "rear_axle_angle_deg", w)
        ):
            kind = "min_turn_radius"
        out.append(
            TestSegment(
                test=kind,
                name="min_turn_radius" if kind == "min_turn_radius" else _turn_name(front, rear),
                window_s=w,
                span_s=(t0, t1),
                front_cmd_deg=front,
                rear_cmd_deg=rear,
                speed_cmd_mps=speed if np.isfinite(speed) else None,
                crab=crab,
                circles=circles,
                settled_s=s0,
            )
        )
    return out


def _acceleration_tests(data: LogData, prof: CommandProfile) -> list[TestSegment]:
    out: list[TestSegment] = []
    sf = prof.speed_frames
    t, v, a = sf.get("time_s", np.empty(0)), sf.get("speed_mps", np.empty(0)), sf.get("max_accel_mps2", np.empty(0))
    if t.size < 2:
        return out
    runs = command_stretches(t, [v], [_SPEED_TOL_MPS], bridges=logger_gaps(data, prof))
    vt, vv, _ = ground_speed(data)
    steered = prof.has_steer
    for j, (i0, i1) in enumerate(runs):
        target = float(v[i0])
        if not np.isfinite(target) or abs(target) < _MIN_STEP_TARGET_MPS:
            continue
        if not np.all(np.isnan(a[i0 : i1 + 1])):  # an acceleration limit: not full throttle
            continue
        # The standstill hold before it: the last run with |v| < 0.05 m/s, ending at most
        # 0.1 s before the target (frames in between carry the step's edge).
        rest = None
        for k0, k1 in reversed(runs[:j]):
            if t[i0] - t[k1] > _STEP_RISE_S + 0.03:
                break
            if np.isfinite(v[k0]) and abs(v[k0]) < _STANDSTILL_CMD_MPS:
                rest = (k0, k1)
                break
        if rest is None or t[rest[1]] - t[rest[0]] < 0.5 - 1e-9:
            continue
        start = float(t[i0])
        sel = (vt >= start - 0.5) & (vt <= start)
        if sel.any() and np.max(np.abs(vv[sel])) > _STANDSTILL_MPS:
            continue
        drop = float(t[i1 + 1]) if i1 + 1 < t.size else float(t[i1])
        if drop - start < _MIN_HOLD_S:
            continue
        out.append(
            TestSegment(
                test="acceleration",
                name="acceleration",
                window_s=(start, drop),
                span_s=(start, drop),
                front_cmd_deg=prof.held("front_deg", int(np.searchsorted(prof.time_s, start))) if steered else None,
                rear_cmd_deg=prof.held("rear_deg", int(np.searchsorted(prof.time_s, start))) if steered else None,
                speed_cmd_mps=target,
            )
        )
    return out


def find_tests(data: LogData, profile: CommandProfile | None = None) -> list[TestSegment]:
    """Every test the commands of a log hold, in time order.

    Parameters
    ----------
    data : LogData
    profile : CommandProfile, optional
        :func:`gtrac_id.analysis.logdata.command_profile` of ``data`` (computed if not given).

    Returns
    -------
    list of TestSegment
        Turns, minimum-turn-radius tests and acceleration tests (see the module doc).
    """
    prof = profile if profile is not None else command_profile(data)
    tests = _turn_tests(data, prof) + _acceleration_tests(data, prof)
    return sorted(tests, key=lambda s: s.window_s[0])


def _kind_of_manifest(test_kind: str | None) -> str | None:
    if test_kind is None:
        return None
    return test_kind if test_kind in TEST_KINDS else "other"


def _overlap(a: tuple[float, float], b: tuple[float, float]) -> float:
    return max(0.0, min(a[1], b[1]) - max(a[0], b[0]))


def classify(data: LogData, entry=None, profile: CommandProfile | None = None) -> tuple[TestSegment, int]:
    """The test a log holds (one per log), with the manifest's overrides.

    Parameters
    ----------
    data : LogData
    entry : gtrac_id.manifest.ManifestEntry, optional
        Its ``test_kind`` (``identification`` counts as ``other``), ``test`` (name) and
        ``window_s`` (log time) override what the commands say.
    profile : CommandProfile, optional

    Returns
    -------
    segment : TestSegment
        The longest test found (by window), or ``other`` over the whole log.
    found : int
        How many tests the commands hold.
    """
    found = find_tests(data, profile)
    span = data.time_span_s
    kind = _kind_of_manifest(getattr(entry, "test_kind", None))
    window = getattr(entry, "window_s", None)
    name = getattr(entry, "test", None)
    turnlike = ("turn", "min_turn_radius")

    def compatible(s: TestSegment) -> bool:
        if kind is None:
            return True
        if kind in turnlike:
            return s.test in turnlike
        return s.test == kind

    if window is not None:
        window = (float(window[0]), float(window[1]))
        pool = [s for s in found if compatible(s) and _overlap(s.span_s, window) > 0]
        if pool:
            best = max(pool, key=lambda s: _overlap(s.span_s, window))
            seg = replace(best, window_s=window, window_source="manifest", circles=None)
        else:
            seg = TestSegment(test="other", name=None, window_s=window, span_s=window, window_source="manifest")
    else:
        pool = [s for s in found if compatible(s)] if kind != "other" else []
        if pool:
            seg = max(pool, key=lambda s: s.duration_s)
        else:
            seg = TestSegment(test="other", name=None, window_s=span, span_s=span, window_source="log")
    if kind is not None and kind != seg.test:
        seg = replace(seg, test=kind)
    if name is not None:
        seg = replace(seg, name=str(name))
    elif seg.test == "other":
        seg = replace(seg, name=None)
    return seg, len(found)
