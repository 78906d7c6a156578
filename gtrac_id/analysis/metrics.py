"""The validation metrics of one log, and the ``gtrac-id/metrics/1`` document.

For each log, :func:`log_metrics` finds its test (:func:`gtrac_id.analysis.maneuvers.classify`)
and computes, over the test's window (log time):

Turn and minimum-turn-radius tests
    ``front_axle_angle_cmd_deg`` / ``rear_axle_angle_cmd_deg``: mean of the
    GTRAC_SteerCommand samples; ``front_axle_angle_mean_deg`` /
    ``rear_axle_angle_mean_deg``: mean of the measured GTRAC_AxleSteerStatus samples
    (Table 1 of the validation study); ``_std`` is the standard deviation of the samples
    over the window, ``_sem`` the standard error of the mean (lag-1 autocorrelation
    corrected).  ``speed_mean_mps`` (speed over ground), ``yaw_rate_mean_dps``,
    ``circles`` (turns of heading in the window).  ``turn_radius_m``: the radius of the
    GNSS antenna path (each epoch once, from its best-resolution message) by a
    least-squares circle fit (:func:`gtrac_id.analysis.circle.fit_circle`), ``_std`` its
    standard uncertainty (inflated for correlated residuals); with the lever arm
    (``params``), ``rear_axle_turn_radius_m`` from the rear-axle-centre path
    (:func:`gtrac_id.geo.antenna_to_rear_axle`) and, with a track width
    (``track_m``), ``turning_diameter_iso789_m``: ISO 789-3's turning diameter, twice
    the distance from the turn centre to the tyre contact centre of the outermost wheel
    (wheels at the rear axle and one wheelbase ahead, half a track either side), with the
    turn centre's position in the vehicle frame averaged over the window.  Crab steering
    drives straight: ``turn_radius_m`` is null and ``crab_angle_deg`` is the circular
    mean of the course angle minus the heading angle in the ISO 8855 sense (both
    counter-clockwise), i.e. compass heading (127250) minus compass course (129026):
    positive when crabbing to the left, like the axle angles that cause it.
Acceleration tests
    See :mod:`gtrac_id.analysis.acceleration`.

Every figure is a plain float or None (JSON null); none is NaN.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from gtrac_id.analysis.acceleration import ACCELERATION_KEYS, acceleration_metrics
from gtrac_id.analysis.circle import CircleFitError, fit_circle
from gtrac_id.geo import POSITION_PGNS, antenna_to_rear_axle, preferred_fixes
from gtrac_id.analysis.logdata import LogData, command_profile, read_log_data
from gtrac_id.analysis.maneuvers import TestSegment, classify, ground_speed, heading_unwrapped
from gtrac_id.analysis.stats import circular_stats, effective_n, finite_or_none, in_window, mean_stats, wrap_deg
from gtrac_id.errors import UsageError
from gtrac_id.can.discover import find_logs
from gtrac_id.manifest import Manifest, load_manifest

__all__ = [
    "METRICS_SCHEMA",
    "CONTRACT_KEYS",
    "TURN_KEYS",
    "ENTRY_KEYS",
    "turn_metrics",
    "segment_metrics",
    "log_metrics",
    "metrics_document",
    "resolve_manifest",
    "resolve_params",
    "expand_log_args",
    "parse_track",
]

METRICS_SCHEMA = "gtrac-id/metrics/1"

#: The keys the metrics contract (issue 5, section 5) requires in every entry.
CONTRACT_KEYS = (
    "log", "test", "window_s",
    "front_axle_angle_cmd_deg", "rear_axle_angle_cmd_deg",
    "front_axle_angle_mean_deg", "rear_axle_angle_mean_deg",
    "turn_radius_m", "time_to_90pct_top_speed_s", "top_speed_mps",
)

#: The figures of turn and minimum-turn-radius tests.
TURN_KEYS = (
    "front_axle_angle_cmd_deg", "front_axle_angle_cmd_deg_std",
    "rear_axle_angle_cmd_deg", "rear_axle_angle_cmd_deg_std",
    "front_axle_angle_mean_deg", "front_axle_angle_mean_deg_std", "front_axle_angle_mean_deg_sem",
    "rear_axle_angle_mean_deg", "rear_axle_angle_mean_deg_std", "rear_axle_angle_mean_deg_sem",
    "axle_angle_samples",
    "speed_cmd_mps", "speed_mean_mps", "speed_mean_mps_std", "speed_mean_mps_sem",
    "yaw_rate_mean_dps", "yaw_rate_mean_dps_std", "yaw_rate_mean_dps_sem",
    "circles",
    "turn_radius_m", "turn_radius_m_std", "turn_radius_rms_residual_m", "turn_radius_points", "position_pgn",
    "rear_axle_turn_radius_m", "rear_axle_turn_radius_m_std",
    "turning_diameter_iso789_m", "turning_diameter_iso789_m_std",
    "crab_angle_deg", "crab_angle_deg_std", "crab_angle_deg_sem",
)

#: Every key of an entry, in the order written.
ENTRY_KEYS = (
    "log", "test", "name", "kind", "window_s", "window_source", "span_s", "tests_found",
) + TURN_KEYS + ACCELERATION_KEYS

_COURSE_MIN_SPEED_MPS = 0.3  # below this GNSS course is noise


def _inflated_std(res: np.ndarray, std: float) -> float:
    """A fit's standard uncertainty scaled for residuals correlated in time (AR(1))."""
    n_eff = effective_n(res)
    return std * math.sqrt(res.size / max(n_eff, 1.0))


def _positions(data: LogData, window: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray, int | None]:
    """Antenna east/north in the window, each GNSS epoch once at its best resolution.

    Returns
    -------
    time_s, x_m, y_m : ndarray, shape (k,)
        In time order.
    pgn : int or None
        The message most of them come from.
    """
    parts = []
    for pgn in POSITION_PGNS:
        m = data.messages.get(pgn)
        if m is None or "x_m" not in m:
            continue
        t, x, y = m["time_s"], m["x_m"], m["y_m"]
        sel = (t >= window[0]) & (t <= window[1]) & np.isfinite(x) & np.isfinite(y)
        if sel.any():
            parts.append((t[sel], x[sel], y[sel], np.full(int(sel.sum()), pgn)))
    if not parts:
        return np.empty(0), np.empty(0), np.empty(0), None
    t, x, y, p = (np.concatenate(c) for c in zip(*parts))
    keep = preferred_fixes(t, p)
    order = np.argsort(t[keep], kind="stable")
    t, x, y, p = t[keep][order], x[keep][order], y[keep][order], p[keep][order]
    values, counts = np.unique(p, return_counts=True)
    return t, x, y, int(values[np.argmax(counts)])


def _heading_at(data: LogData, t: np.ndarray) -> np.ndarray:
    """Compass heading (127250) at times t, interpolated unwrapped; NaN outside its span."""
    th, h = data.signal(127250, "heading_deg")
    if th.size < 2:
        return np.full(t.shape, np.nan)
    return np.interp(t, th, np.unwrap(h, period=360.0), left=np.nan, right=np.nan)


def _wheels(track_m: float | Sequence[float], wheelbase_m: float) -> list[tuple[float, float]]:
    if isinstance(track_m, (int, float)):
        front = rear = float(track_m)
    else:
        front, rear = (float(v) for v in track_m)
    return [(0.0, rear / 2), (0.0, -rear / 2), (wheelbase_m, front / 2), (wheelbase_m, -front / 2)]


def turn_metrics(data: LogData, seg: TestSegment, params: Any = None, track_m: float | Sequence[float] | None = None) -> dict:
    """The turn figures of the module doc over ``seg.window_s``.

    Parameters
    ----------
    data : LogData
    seg : TestSegment
    params : gtrac_id.model.Params or None
        Gives ``antenna_x_m``, ``antenna_y_m`` (the lever arm) and ``wheelbase_m``.
    track_m : float or (front, rear), optional
        Track width, m (tyre contact centre lines), for the ISO 789-3 turning diameter.

    Returns
    -------
    dict
        Every key of :data:`TURN_KEYS` (None where not computable).
    """
    out: dict = {k: None for k in TURN_KEYS}
    w = seg.window_s
    for axle, cmd in (("front", seg.front_cmd_deg), ("rear", seg.rear_cmd_deg)):
        c = mean_stats(in_window(*data.signal(65297, f"{axle}_axle_angle_cmd_deg"), w)[1])
        if c.mean is not None:
            out[f"{axle}_axle_angle_cmd_deg"], out[f"{axle}_axle_angle_cmd_deg_std"] = c.mean, c.std or 0.0
        else:
            out[f"{axle}_axle_angle_cmd_deg"] = cmd
        m = mean_stats(in_window(*data.signal(65296, f"{axle}_axle_angle_deg"), w)[1])
        out[f"{axle}_axle_angle_mean_deg"] = m.mean
        out[f"{axle}_axle_angle_mean_deg_std"], out[f"{axle}_axle_angle_mean_deg_sem"] = m.std, m.sem
        if m.n:
            out["axle_angle_samples"] = m.n
    sc = mean_stats(in_window(*data.signal(65298, "speed_cmd_mps"), w)[1])
    out["speed_cmd_mps"] = sc.mean if sc.mean is not None else seg.speed_cmd_mps
    tg, vg, _ = ground_speed(data)
    s = mean_stats(in_window(tg, vg, w)[1])
    out["speed_mean_mps"], out["speed_mean_mps_std"], out["speed_mean_mps_sem"] = s.mean, s.std, s.sem
    r = mean_stats(in_window(*data.signal(61449, "yaw_rate_dps"), w)[1])
    out["yaw_rate_mean_dps"], out["yaw_rate_mean_dps_std"], out["yaw_rate_mean_dps_sem"] = r.mean, r.std, r.sem
    th, hh = heading_unwrapped(data)
    if th.size >= 2 and th[0] <= w[0] and th[-1] >= w[1]:
        out["circles"] = abs(float(np.interp(w[1], th, hh) - np.interp(w[0], th, hh))) / 360.0

    crab = seg.crab
    if seg.front_cmd_deg is None and out["front_axle_angle_mean_deg"] is not None:
        f, b = out["front_axle_angle_mean_deg"], out["rear_axle_angle_mean_deg"] or 0.0
        crab = abs(f - b) < 0.5 and f * b > 0
    if crab:
        _crab(out, data, w)
        return out
    tp, xp, yp, pgn = _positions(data, w)
    out["position_pgn"] = pgn
    try:
        fit = fit_circle(xp, yp)
    except CircleFitError:
        return out
    res = np.hypot(xp - fit.center_x_m, yp - fit.center_y_m) - fit.radius_m
    out["turn_radius_m"], out["turn_radius_m_std"] = fit.radius_m, _inflated_std(res, fit.radius_std_m)
    out["turn_radius_rms_residual_m"], out["turn_radius_points"] = fit.rms_residual_m, fit.n
    if params is None:
        return out
    psi = _heading_at(data, tp)
    ok = np.isfinite(psi)
    if ok.sum() < 4:
        return out
    xr, yr = antenna_to_rear_axle(xp[ok], yp[ok], psi[ok], params.antenna_x_m, params.antenna_y_m)
    try:
        rfit = fit_circle(xr, yr)
    except CircleFitError:
        return out
    rres = np.hypot(xr - rfit.center_x_m, yr - rfit.center_y_m) - rfit.radius_m
    out["rear_axle_turn_radius_m"] = rfit.radius_m
    out["rear_axle_turn_radius_m_std"] = _inflated_std(rres, rfit.radius_std_m)
    if track_m is not None:
        _iso_diameter(out, rfit, xr, yr, psi[ok], _wheels(track_m, params.wheelbase_m))
    return out


def _iso_diameter(out: dict, fit, xr: np.ndarray, yr: np.ndarray, psi_deg: np.ndarray,
                  wheels: list[tuple[float, float]]) -> None:
    """ISO 789-3 turning diameter from the turn centre in the vehicle frame."""
    psi = np.radians(psi_deg)
    de, dn = fit.center_x_m - xr, fit.center_y_m - yr
    # Vehicle frame (x forward, y left) of the compass heading psi.
    cx = de * np.sin(psi) + dn * np.cos(psi)
    cy = -de * np.cos(psi) + dn * np.sin(psi)
    c = np.array([cx.mean(), cy.mean()])
    cov = np.cov(np.vstack([cx, cy])) / max(effective_n(np.hypot(cx, cy)), 1.0)
    dists = [math.hypot(c[0] - wx, c[1] - wy) for wx, wy in wheels]
    k = int(np.argmax(dists))
    u = (c - np.array(wheels[k])) / dists[k]
    var = float(u @ cov @ u) + (out["rear_axle_turn_radius_m_std"] or 0.0) ** 2
    out["turning_diameter_iso789_m"] = 2.0 * dists[k]
    out["turning_diameter_iso789_m_std"] = 2.0 * math.sqrt(var)


def _crab(out: dict, data: LogData, w: tuple[float, float]) -> None:
    """Crab angle: ISO course minus heading (compass heading minus course), circular mean."""
    tc, course = data.signal(129026, "course_deg")
    _, sog = data.signal(129026, "sog_mps")
    if tc.size and sog.size == tc.size:
        keep = sog >= _COURSE_MIN_SPEED_MPS
        tc, course = tc[keep], course[keep]
    tc, course = in_window(tc, course, w)
    if tc.size < 3:  # no COG: the course of the antenna path
        tp, xp, yp, _ = _positions(data, w)
        if tp.size < 3:
            return
        course = np.degrees(np.arctan2(np.diff(xp), np.diff(yp)))
        tc = 0.5 * (tp[1:] + tp[:-1])
    psi = _heading_at(data, tc)
    ok = np.isfinite(psi)
    st = circular_stats(wrap_deg(psi[ok] - course[ok]))
    out["crab_angle_deg"], out["crab_angle_deg_std"], out["crab_angle_deg_sem"] = st.mean, st.std, st.sem


def segment_metrics(data: LogData, seg: TestSegment, *, params: Any = None,
                    track_m: float | Sequence[float] | None = None) -> dict:
    """The figures of one test segment: turn or acceleration figures, the rest None."""
    out: dict = {k: None for k in TURN_KEYS + ACCELERATION_KEYS}
    if seg.test in ("turn", "min_turn_radius"):
        out.update(turn_metrics(data, seg, params, track_m))
    elif seg.test == "acceleration":
        out.update(acceleration_metrics(data, seg))
        out["speed_cmd_mps"] = seg.speed_cmd_mps  # the full-throttle target
    return out


def resolve_manifest(manifest: Any):
    """A :class:`gtrac_id.manifest.Manifest` from a Manifest, a path, or None."""
    if manifest is None:
        return None
    return manifest if isinstance(manifest, Manifest) else load_manifest(manifest)


def resolve_params(params: Any):
    """A parameters object (``antenna_x_m``, ``antenna_y_m``, ``wheelbase_m``) from
    :class:`gtrac_id.model.Params`, a ``gtrac-id/params/1`` file path, or None."""
    from gtrac_id.model.params import load_params  # deferred: gtrac_id.model imports CasADi (the decode must not)

    if params is None or hasattr(params, "antenna_x_m"):
        return params
    return load_params(params).params


def expand_log_args(args: Iterable[str | Path]) -> list[str]:
    """Log paths from command-line arguments: a file as given (the string unchanged, so
    that entries name it exactly as the user wrote it), a folder as the logs under it
    (:func:`gtrac_id.can.discover.find_logs`, recursive, sorted).

    Raises
    ------
    UnreadableLogError
        A path that does not exist, or a folder without logs.
    """
    out: list[str] = []
    for a in args:
        if Path(a).is_dir():
            out.extend(str(p) for p in find_logs([a]))
        else:
            find_logs([a])  # raises for a missing path
            out.append(str(a))
    return out


def parse_track(text: str | None) -> float | tuple[float, float] | None:
    """``--track-m T`` or ``--track-m FRONT,REAR`` (metres) -> float or (front, rear)."""
    if text is None:
        return None
    try:
        values = [float(v) for v in str(text).split(",")]
    except ValueError:
        raise UsageError(f"--track-m {text!r}: expected a track width in metres, or FRONT,REAR") from None
    if len(values) not in (1, 2) or not all(math.isfinite(v) and 0.3 < v < 5.0 for v in values):
        raise UsageError(f"--track-m {text!r}: expected one or two track widths between 0.3 and 5 m")
    return values[0] if len(values) == 1 else (values[0], values[1])


def _manifest_track(value: Any, manifest_path: Any) -> float | tuple[float, float]:
    """A manifest entry's ``track_m``: a number, ``[front, rear]`` or ``"front,rear"``."""
    text = ",".join(str(v) for v in value) if isinstance(value, (list, tuple)) else str(value)
    try:
        return parse_track(text)
    except UsageError as exc:
        raise UsageError(f"track_m: {exc.message.split(': ', 1)[-1]}", manifest_path) from None


def _check_window(window: tuple[float, float], data: LogData, manifest_path: Any) -> None:
    lo, hi = data.time_span_s
    if window[1] < lo or window[0] > hi:
        raise UsageError(
            f"window_s [{window[0]:g}, {window[1]:g}] of log {data.path} is outside the log "
            f"(window_s is log time: this log runs from {lo:.3f} to {hi:.3f} s)",
            manifest_path,
        )


def log_metrics(path: str | Path, *, manifest: Any = None, params: Any = None,
                track_m: float | Sequence[float] | None = None, data: LogData | None = None) -> dict:
    """Find the test a log holds and compute its metrics: one ``gtrac-id/metrics/1`` entry.

    Parameters
    ----------
    path : str or Path
        The log; written to ``log`` exactly as given.
    manifest : Manifest or path, optional
        Its entry for the log overrides test kind, name and window and gives ``kind``
        (real/twin) and ``track_m``.
    params : Params or path, optional
        The lever arm (``antenna_x_m``, ``antenna_y_m``) and wheelbase for the rear-axle
        radius and the ISO 789-3 diameter.
    track_m : float or (front, rear), optional
        Track width for the ISO 789-3 diameter, m (a manifest entry's ``track_m`` wins).
    data : LogData, optional
        The log already read (:func:`gtrac_id.analysis.logdata.read_log_data`).

    Returns
    -------
    dict
        Every key of :data:`ENTRY_KEYS`, figures as float or None.
    """
    man = resolve_manifest(manifest)
    params = resolve_params(params)
    data = data if data is not None else read_log_data(path)
    entry = man.entry_for(path) if man is not None else None
    if entry is not None and entry.window_s is not None:
        _check_window(entry.window_s, data, man.path)
    if entry is not None and entry.extra.get("track_m") is not None:
        track_m = _manifest_track(entry.extra["track_m"], man.path)
    seg, found = classify(data, entry, command_profile(data))
    out: dict = {
        "log": str(path),
        "test": seg.test,
        "name": seg.name,
        "kind": entry.kind if entry is not None else None,
        "window_s": [float(seg.window_s[0]), float(seg.window_s[1])],
        "window_source": seg.window_source,
        "span_s": [float(seg.span_s[0]), float(seg.span_s[1])],
        "tests_found": int(found),
    }
    figures = segment_metrics(data, seg, params=params, track_m=track_m)
    for k in ENTRY_KEYS[len(out):]:
        v = figures.get(k)
        if isinstance(v, (str, int)) and not isinstance(v, bool):
            out[k] = v
        else:
            out[k] = finite_or_none(v)
    return out


def metrics_document(paths: Iterable[str | Path], *, manifest: Any = None, params: Any = None,
                     track_m: float | Sequence[float] | None = None, progress: bool | None = None) -> dict:
    """The ``gtrac-id/metrics/1`` document of several logs: one entry per log, in order.

    Parameters
    ----------
    paths : iterable of str or Path
        Log files (each decoded once).
    manifest, params, track_m
        As for :func:`log_metrics`.
    progress : bool, optional
        Show a tqdm bar (default: when stderr is a terminal).

    Returns
    -------
    dict
        ``{"schema": "gtrac-id/metrics/1", "tests": [entry, ...]}``.
    """
    from tqdm import tqdm

    man = resolve_manifest(manifest)
    params = resolve_params(params)
    paths = list(paths)
    show = sys.stderr.isatty() if progress is None else progress
    tests = [log_metrics(p, manifest=man, params=params, track_m=track_m)
             for p in tqdm(paths, unit="log", disable=not show, file=sys.stderr)]
    return {"schema": METRICS_SCHEMA, "tests": tests}
