"""Metrics of the acceleration test: top speed, time to 90 %, engine speed, wheel slip.

Every time is counted from ``t_step``, the first GTRAC_SpeedCommand frame carrying the
full-throttle target (see :mod:`gtrac_id.analysis.maneuvers`); ``t_drop`` is the first
frame of a lower command.  The top-speed window is the last 5 s before the drop.

* ``top_speed_mps``: mean speed over ground (the radar's, 65097, else GNSS SOG; never the
  wheel speed) over the top-speed window.
* ``time_to_90pct_top_speed_s``: from ``t_step`` to the first time the speed over
  ground reaches 90 % of ``top_speed_mps``, interpolated linearly between the two samples
  either side.  Its ``_std`` propagates the speed noise through the slope there:
  ``sqrt(s_v^2 + (0.9 sem_top)^2) / slope``.
* ``wheel_top_speed_mps``, ``wheel_time_to_90pct_top_speed_s``: the same for the wheel
  speed (65096).
* engine speed (EEC1): ``engine_speed_start_rpm`` (mean over the 1 s before the step),
  ``engine_speed_final_rpm`` (mean over the top-speed window), ``engine_speed_min_rpm``
  (lowest 0.2 s moving mean under load: after the engine first reached 95 % of its final
  speed, up to the drop), ``engine_speed_min_time_s`` (its time from the step),
  ``engine_speed_drop_rpm`` (final minus minimum) and ``engine_speed_recovery_s`` (from
  the minimum until the moving mean is back at 99 % of the final speed).
* wheel slip (travel reduction): ``wheel_slip_pct = 100 (1 - v_ground / v_wheel)`` from
  the means over the top-speed window; ``wheel_slip_max_pct``, the largest slip of the
  0.5 s moving means while accelerating (step to the 90 % time, wheel speed above
  0.5 m/s), each moving mean taken at the mean time of its samples (where a logger lost
  a frame they do not centre on the window).
"""

from __future__ import annotations

import math

import numpy as np

from gtrac_id.analysis.logdata import LogData
from gtrac_id.analysis.maneuvers import TestSegment, ground_speed
from gtrac_id.analysis.stats import first_crossing, in_window, mean_stats

__all__ = ["TOP_SPEED_WINDOW_S", "ACCELERATION_KEYS", "acceleration_metrics", "time_to_fraction"]

#: The top speed is the mean over this many seconds before the speed command drops.
TOP_SPEED_WINDOW_S = 5.0

#: The figures :func:`acceleration_metrics` returns (each may be None).
ACCELERATION_KEYS = (
    "speed_source",
    "top_speed_mps", "top_speed_mps_std", "top_speed_mps_sem",
    "time_to_90pct_top_speed_s", "time_to_90pct_top_speed_s_std",
    "wheel_top_speed_mps", "wheel_top_speed_mps_std", "wheel_top_speed_mps_sem",
    "wheel_time_to_90pct_top_speed_s", "wheel_time_to_90pct_top_speed_s_std",
    "engine_speed_start_rpm", "engine_speed_final_rpm", "engine_speed_final_rpm_std",
    "engine_speed_min_rpm", "engine_speed_min_time_s", "engine_speed_drop_rpm", "engine_speed_recovery_s",
    "wheel_slip_pct", "wheel_slip_pct_std", "wheel_slip_max_pct",
)


def _moving_mean(t: np.ndarray, v: np.ndarray, width_s: float) -> np.ndarray:
    """Centred moving mean over ``width_s`` of samples (t sorted, s), shape (k,)."""
    return _moving_mean_at(t, v, width_s)[0]


def _moving_mean_at(t: np.ndarray, v: np.ndarray, width_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Centred moving mean over ``width_s`` and the mean time of the samples it averages.

    Where samples are missing (frames a logger lost) the window's samples do not centre
    on its time: the mean of a rising speed is then the speed at their mean time, which
    is where the moving mean belongs.

    Returns
    -------
    mean, at_s : ndarray, shape (k,)
        The moving mean (v's unit) and its time (s), non-decreasing.
    """
    c = np.concatenate([[0.0], np.cumsum(v)])
    ct = np.concatenate([[0.0], np.cumsum(t - t[0])]) if t.size else np.zeros(1)
    lo = np.searchsorted(t, t - 0.5 * width_s, side="left")
    hi = np.searchsorted(t, t + 0.5 * width_s, side="right")
    n = np.maximum(hi - lo, 1)
    at = (ct[hi] - ct[lo]) / n + (t[0] if t.size else 0.0)
    return (c[hi] - c[lo]) / n, at


def time_to_fraction(
    t: np.ndarray, v: np.ndarray, t_step: float, top: float, noise: float | None, top_sem: float | None,
    fraction: float = 0.9,
) -> tuple[float | None, float | None]:
    """Time from ``t_step`` until ``v`` first reaches ``fraction * top``, and its uncertainty.

    Parameters
    ----------
    t, v : ndarray, shape (n,)
        Samples, s and m/s, sorted by time; ``v`` in the direction of travel (positive).
    t_step : float
        The start, s.
    top : float
        The top speed, m/s (positive).
    noise, top_sem : float or None
        Standard deviation of one speed sample and standard error of ``top``, m/s.

    Returns
    -------
    time_s, time_std_s : float or None
    """
    level = fraction * top
    tc = first_crossing(t, v, level, t_step)
    if tc is None:
        return None, None
    # The slope at the crossing, from a straight line through the samples within 0.5 s.
    sel = np.abs(t - tc) <= 0.5
    std = None
    if sel.sum() >= 3 and noise is not None:
        slope = np.polyfit(t[sel] - tc, v[sel], 1)[0]
        if slope > 0:
            std = math.sqrt(noise**2 + (fraction * (top_sem or 0.0)) ** 2) / slope
    return tc - t_step, std


def acceleration_metrics(data: LogData, seg: TestSegment) -> dict:
    """The acceleration figures of the module doc over ``seg.window_s`` (step, drop).

    Returns
    -------
    dict
        Every key of :data:`ACCELERATION_KEYS` (None where the log lacks the signal).
    """
    out: dict = {k: None for k in ACCELERATION_KEYS}
    t_step, t_drop = seg.window_s
    sign = -1.0 if (seg.speed_cmd_mps or 0.0) < 0 else 1.0
    top_w = (max(t_step, t_drop - TOP_SPEED_WINDOW_S), t_drop)

    tg, vg, source = ground_speed(data)
    out["speed_source"] = source
    t90_ground = None
    if source is not None:
        vg = sign * vg
        top = mean_stats(in_window(tg, vg, top_w)[1])
        if top.mean is not None and top.mean > 0:
            out["top_speed_mps"] = sign * top.mean
            out["top_speed_mps_std"], out["top_speed_mps_sem"] = top.std, top.sem
            t90, t90_std = time_to_fraction(tg, vg, t_step, top.mean, top.std, top.sem)
            out["time_to_90pct_top_speed_s"], out["time_to_90pct_top_speed_s_std"] = t90, t90_std
            t90_ground = None if t90 is None else t_step + t90

    tw, vw = data.signal(65096, "wheel_speed_mps")
    vw = sign * vw
    wtop = mean_stats(in_window(tw, vw, top_w)[1])
    if wtop.mean is not None and wtop.mean > 0:
        out["wheel_top_speed_mps"] = sign * wtop.mean
        out["wheel_top_speed_mps_std"], out["wheel_top_speed_mps_sem"] = wtop.std, wtop.sem
        t90w, t90w_std = time_to_fraction(tw, vw, t_step, wtop.mean, wtop.std, wtop.sem)
        out["wheel_time_to_90pct_top_speed_s"], out["wheel_time_to_90pct_top_speed_s_std"] = t90w, t90w_std

    _engine(out, data, t_step, t_drop, top_w)

    # Slip from the radar (or GNSS) and the wheel speed.
    if out["top_speed_mps"] is not None and wtop.mean is not None and wtop.mean > 0:
        g = mean_stats(in_window(tg, vg, top_w)[1])
        out["wheel_slip_pct"] = 100.0 * (1.0 - g.mean / wtop.mean)
        if g.sem is not None and wtop.sem is not None:
            out["wheel_slip_pct_std"] = 100.0 * math.hypot(g.sem / wtop.mean, g.mean * wtop.sem / wtop.mean**2)
        end = t90_ground if t90_ground is not None else t_drop
        sw = (tw >= t_step) & (tw <= end)
        if sw.sum() >= 3 and tg.size >= 3:
            # each moving mean at the mean time of its samples (not biased by lost frames)
            w_ma, w_at = (a[sw] for a in _moving_mean_at(tw, vw, 0.5))
            g_ma, g_at = _moving_mean_at(tg, vg, 0.5)
            g_ma = np.interp(w_at, g_at, g_ma, left=np.nan, right=np.nan)
            ok = np.isfinite(g_ma) & (w_ma > 0.5)
            if ok.any():
                out["wheel_slip_max_pct"] = float(np.max(100.0 * (1.0 - g_ma[ok] / w_ma[ok])))
    return out


def _engine(out: dict, data: LogData, t_step: float, t_drop: float, top_w: tuple[float, float]) -> None:
    te, ve = data.signal(61444, "engine_speed_rpm")
    if te.size < 10:
        return
    start = mean_stats(in_window(te, ve, (t_step - 1.0, t_step))[1])
    final = mean_stats(in_window(te, ve, top_w)[1])
    out["engine_speed_start_rpm"] = start.mean
    out["engine_speed_final_rpm"], out["engine_speed_final_rpm_std"] = final.mean, final.std
    if final.mean is None:
        return
    sel = (te >= t_step) & (te <= t_drop)
    t, ma = te[sel], _moving_mean(te, ve, 0.2)[sel]
    if t.size < 3:
        return
    reached = np.flatnonzero(ma >= 0.95 * final.mean)
    if reached.size == 0:
        return
    k0 = int(reached[0])
    k = k0 + int(np.argmin(ma[k0:]))
    out["engine_speed_min_rpm"] = float(ma[k])
    out["engine_speed_min_time_s"] = float(t[k] - t_step)
    out["engine_speed_drop_rpm"] = float(final.mean - ma[k])
    back = np.flatnonzero(ma[k:] >= 0.99 * final.mean)
    if back.size:
        out["engine_speed_recovery_s"] = float(t[k + int(back[0])] - t[k])
