"""Real against twin: the study's Table 1, heading after time alignment, radius and
acceleration differences.

Definitions (the README repeats them):

* difference: ``twin - real``, in the figure's unit;
* percentage difference: ``100 (twin - real) / |real|``, signed, relative to the real
  value; null when the real value is zero (a percentage of a near-zero rear angle means
  little: read the absolute difference beside it);
* time alignment: the twin's log time plus ``time_offset_s`` is the real log's time, the
  offset that maximises the cross-correlation of the two yaw rates (VDC2; mean removed,
  both on a 50 Hz grid, refined between grid points by a parabola through the peak); for
  acceleration tests, whose yaw rate is noise, the offset between their first
  full-throttle speed-command frames;
* heading error: twin heading (interpolated, unwrapped, at the aligned real heading
  times) minus real heading, wrapped to [-180, 180) deg, over the real log's test span
  (turns: from the first frame of the held steering commands to the last; acceleration:
  step to drop; other: the whole log) where the twin covers it; ``heading_rmse_deg`` is
  its root mean square, ``heading_max_error_deg`` the largest magnitude,
  ``heading_mean_error_deg`` its circular mean.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from gtrac_id.analysis.logdata import LogData, read_log_data
from gtrac_id.analysis.maneuvers import heading_unwrapped
from gtrac_id.analysis.metrics import log_metrics, resolve_manifest, resolve_params
from gtrac_id.analysis.stats import circular_stats, finite_or_none, wrap_deg
from gtrac_id.errors import UsageError

__all__ = [
    "COMPARE_SCHEMA",
    "TABLE1_FIGURES",
    "DIFFERENCE_FIGURES",
    "percent_difference",
    "difference_row",
    "align_by_cross_correlation",
    "alignment_text",
    "heading_comparison",
    "same_test",
    "compare_entries",
    "compare_logs",
    "compare_sets",
]

COMPARE_SCHEMA = "gtrac-id/compare/1"

#: Table 1 of the validation study: per axle, the setpoint and the mean angles.
TABLE1_FIGURES = (("front", "front_axle_angle_cmd_deg", "front_axle_angle_mean_deg"),
                  ("rear", "rear_axle_angle_cmd_deg", "rear_axle_angle_mean_deg"))

#: The figures compared beside Table 1, per test kind.
DIFFERENCE_FIGURES = {
    "turn": ("turn_radius_m", "rear_axle_turn_radius_m", "turning_diameter_iso789_m", "crab_angle_deg",
             "speed_mean_mps", "yaw_rate_mean_dps"),
    "acceleration": ("top_speed_mps", "time_to_90pct_top_speed_s", "wheel_top_speed_mps",
                     "wheel_time_to_90pct_top_speed_s", "engine_speed_min_rpm", "engine_speed_final_rpm",
                     "engine_speed_drop_rpm", "engine_speed_recovery_s", "wheel_slip_pct", "wheel_slip_max_pct"),
}
DIFFERENCE_FIGURES["min_turn_radius"] = DIFFERENCE_FIGURES["turn"]

_GRID_HZ = 50.0
#: A log time at or above this (s, 1973) is an epoch clock; below, a clock from the
#: logger's start (ASC, TRC, a logger without a real-time clock).
_EPOCH_MIN_S = 1e8
#: Offsets up to this (s, a day) between clocks of one kind are printed as they are.
_PLAIN_OFFSET_S = 86400.0
_SETPOINT_TOL_DEG = 0.05
_SETPOINT_TOL_MPS = 0.01


def percent_difference(real: float | None, twin: float | None) -> float | None:
    """``100 (twin - real) / |real|``; None when either is None or real is zero."""
    if real is None or twin is None or real == 0.0:
        return None
    return 100.0 * (twin - real) / abs(real)


def difference_row(real: float | None, twin: float | None) -> dict:
    """``real``, ``twin``, ``difference`` (twin - real) and ``difference_pct``."""
    return {
        "real": real,
        "twin": twin,
        "difference": None if real is None or twin is None else twin - real,
        "difference_pct": percent_difference(real, twin),
    }


def _grid(t: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
    """``v`` on a grid of step ``dt`` from ``t[0]``, mean removed; ``t`` relative to its
    first sample (s), so that epoch clocks keep their digits."""
    n = int(math.floor((t[-1] - t[0]) / dt)) + 1
    g = np.interp(dt * np.arange(n), t - t[0], v)
    return g - g.mean()


def align_by_cross_correlation(t_real: np.ndarray, v_real: np.ndarray, t_twin: np.ndarray, v_twin: np.ndarray,
                               rate_hz: float = _GRID_HZ) -> float | None:
    """The offset to add to the twin's times so that its signal lines up with the real one.

    Each signal is put on its own grid from its first sample, so the two clocks may differ
    by any amount (epoch seconds against seconds from zero, hours of shift): only the
    lag between the grids is searched, and the offset is the difference of the first
    samples' times plus that lag.

    Parameters
    ----------
    t_real, v_real, t_twin, v_twin : ndarray, shape (n,) and (m,)
        The two signals (e.g. yaw rate), sorted by time, s.
    rate_hz : float
        Rate of the common grid, Hz.

    Returns
    -------
    float or None
        ``time_offset_s``: real time = twin time + offset, s.  None when a signal is flat
        or has fewer than 4 samples.
    """
    from scipy.signal import correlate, correlation_lags

    if t_real.size < 4 or t_twin.size < 4:
        return None
    dt = 1.0 / rate_hz
    a = _grid(t_real, v_real, dt)
    b = _grid(t_twin, v_twin, dt)
    if not (np.any(a) and np.any(b)):
        return None
    c = correlate(a, b, mode="full", method="fft")
    lags = correlation_lags(a.size, b.size, mode="full")
    k = int(np.argmax(c))
    frac = 0.0
    if 0 < k < c.size - 1:
        den = c[k - 1] - 2.0 * c[k] + c[k + 1]
        if den < 0:
            frac = 0.5 * (c[k - 1] - c[k + 1]) / den
    # a[n] ~ b[n - lag]: real time t_real[0] + n dt matches twin time t_twin[0] + (n - lag) dt.
    return float(t_real[0]) - float(t_twin[0]) + (lags[k] + frac) * dt


def _clock_kind(t: float) -> str:
    return "epoch" if abs(t) >= _EPOCH_MIN_S else "from zero"


def alignment_text(c: dict) -> str:
    """How the twin was put on the real log's time line, in words.

    ``time_offset_s`` (real time = twin time + offset) is the exact offset between the
    two clocks, which may be anything: epoch seconds against seconds from zero, or hours
    apart.  The text gives it as it is only when both logs have the same kind of clock
    and it is under a day; otherwise it names the clocks.  It always gives the lag that
    is left after the two test spans' starts (``span_s[0]``: the first frame of the held
    commands, the full-throttle step, the log's start) are lined up, which is small:
    how far ahead of or behind the real log the twin runs.

    Parameters
    ----------
    c : dict
        A comparison (:func:`compare_logs`) with a ``time_offset_s``.

    Returns
    -------
    str
        E.g. ``aligned by yaw_rate: real clock epoch, twin clock from zero; from the test
        start the twin runs 0.012 s ahead of the real log``.
    """
    off = c["time_offset_s"]
    r0, t0 = float(c["real"]["span_s"][0]), float(c["twin"]["span_s"][0])
    kinds = _clock_kind(r0), _clock_kind(t0)
    if kinds[0] == kinds[1] and abs(off) < _PLAIN_OFFSET_S:
        clocks = f"real time = twin time {'-' if off < 0 else '+'} {abs(off):.3f} s"
    elif kinds[0] != kinds[1]:
        clocks = f"real clock {kinds[0]}, twin clock {kinds[1]}"
    else:
        clocks = f"the clocks are {abs(off) / 86400.0:.1f} days apart"
    # The real log's events come this much later after its test start than the twin's:
    # the twin runs ahead by it (behind when negative).
    lag = (off - r0) + t0
    if abs(lag) < 0.0005:
        rel = "from the test start the twin runs in step with the real log"
    else:
        rel = f"from the test start the twin runs {abs(lag):.3f} s {'ahead of' if lag > 0 else 'behind'} the real log"
    return f"aligned by {c['alignment']}: {clocks}; {rel}"


def heading_comparison(real: LogData, twin: LogData, span_s: tuple[float, float], offset_s: float) -> dict:
    """Heading error of the twin against the real log over the real log's ``span_s``.

    Returns
    -------
    dict
        ``heading_rmse_deg``, ``heading_max_error_deg``, ``heading_mean_error_deg``,
        ``heading_samples`` (None when either log lacks heading or they do not overlap).
    """
    out = {"heading_rmse_deg": None, "heading_max_error_deg": None, "heading_mean_error_deg": None,
           "heading_samples": 0}
    tr, hr = real.signal(127250, "heading_deg")
    tt, ht = heading_unwrapped(twin) if twin.has(127250) else (np.empty(0), np.empty(0))
    if tr.size < 2 or tt.size < 2:
        return out
    tt = tt + offset_s
    sel = (tr >= span_s[0]) & (tr <= span_s[1]) & (tr >= tt[0]) & (tr <= tt[-1])
    if not sel.any():
        return out
    err = wrap_deg(np.interp(tr[sel], tt, ht) - hr[sel])
    out["heading_rmse_deg"] = float(np.sqrt(np.mean(err**2)))
    out["heading_max_error_deg"] = float(np.max(np.abs(err)))
    out["heading_mean_error_deg"] = circular_stats(err).mean
    out["heading_samples"] = int(err.size)
    return out


def same_test(a: dict, b: dict) -> bool:
    """Whether two metrics entries hold the same test: kind and commanded setpoints."""
    if a["test"] != b["test"]:
        return False
    for key, tol in (("front_axle_angle_cmd_deg", _SETPOINT_TOL_DEG), ("rear_axle_angle_cmd_deg", _SETPOINT_TOL_DEG),
                     ("speed_cmd_mps", _SETPOINT_TOL_MPS)):
        x, y = a.get(key), b.get(key)
        if (x is None) != (y is None) or (x is not None and abs(x - y) > tol):
            return False
    return True


def _describe(e: dict) -> str:
    if e["test"] in ("turn", "min_turn_radius") and e.get("front_axle_angle_cmd_deg") is not None:
        return (f"{e['test']} {e['front_axle_angle_cmd_deg']:g}/{e['rear_axle_angle_cmd_deg']:g} deg"
                f" at {e.get('speed_cmd_mps') or 0:g} m/s")
    return e["test"] if e.get("name") is None else f"{e['test']} ({e['name']})"


def compare_entries(d_real: LogData, e_real: dict, d_twin: LogData, e_twin: dict) -> dict:
    """Compare two logs already read and measured (see :func:`compare_logs` for the result).

    Raises
    ------
    UsageError
        When the entries hold different tests or setpoints.
    """
    if not same_test(e_real, e_twin):
        raise UsageError(f"{e_real['log']} holds {_describe(e_real)} but {e_twin['log']} holds {_describe(e_twin)}: "
                         f"compare logs of the same test")
    out: dict = {"test": e_real["test"], "name": e_real["name"] or e_twin["name"], "real": e_real, "twin": e_twin}
    table = []
    if e_real["test"] in ("turn", "min_turn_radius"):
        for axle, cmd, mean in TABLE1_FIGURES:
            row = difference_row(e_real[mean], e_twin[mean])
            table.append({"axle": axle, "setpoint_deg": e_real[cmd], "real_mean_deg": row["real"],
                          "twin_mean_deg": row["twin"], "difference_deg": row["difference"],
                          "difference_pct": row["difference_pct"]})
    out["table1"] = table
    if e_real["test"] == "acceleration":
        # Driving straight, the yaw rate is noise: line up the full-throttle steps.
        offset, method = e_real["window_s"][0] - e_twin["window_s"][0], "speed_command_step"
    else:
        offset = align_by_cross_correlation(*d_real.signal(61449, "yaw_rate_dps"), *d_twin.signal(61449, "yaw_rate_dps"))
        method = None if offset is None else "yaw_rate"
    out["time_offset_s"], out["alignment"] = finite_or_none(offset), method
    if offset is not None:
        out.update(heading_comparison(d_real, d_twin, (e_real["span_s"][0], e_real["span_s"][1]), offset))
    else:
        out.update({"heading_rmse_deg": None, "heading_max_error_deg": None, "heading_mean_error_deg": None,
                    "heading_samples": 0})
    out["figures"] = {k: difference_row(e_real[k], e_twin[k]) for k in DIFFERENCE_FIGURES.get(e_real["test"], ())}
    return out


def compare_logs(real: str | Path, twin: str | Path, *, manifest: Any = None, params: Any = None,
                 track_m: float | Sequence[float] | None = None) -> dict:
    """Compare a real log and a twin log of the same test.

    Parameters
    ----------
    real, twin : str or Path
        The two logs.
    manifest, params, track_m
        As for :func:`gtrac_id.analysis.metrics.log_metrics`.

    Returns
    -------
    dict
        ``real`` and ``twin`` (their metrics entries), ``test``, ``name``, ``table1``
        (per axle: ``axle``, ``setpoint_deg``, ``real_mean_deg``, ``twin_mean_deg``,
        ``difference_deg``, ``difference_pct``; empty for other kinds),
        ``time_offset_s``, ``alignment`` (``yaw_rate``, ``speed_command_step`` or None),
        the heading figures of :func:`heading_comparison`, and ``figures``: name ->
        :func:`difference_row` (radius, crab angle, acceleration figures).

    Raises
    ------
    UsageError
        When the logs hold different tests or setpoints.
    """
    man = resolve_manifest(manifest)
    params = resolve_params(params)
    d_real, d_twin = read_log_data(real), read_log_data(twin)
    e_real = log_metrics(real, manifest=man, params=params, track_m=track_m, data=d_real)
    e_twin = log_metrics(twin, manifest=man, params=params, track_m=track_m, data=d_twin)
    return compare_entries(d_real, e_real, d_twin, e_twin)


def _pair_key_ok(a: dict, b: dict) -> bool:
    if a["test"] == "other":
        return b["test"] == "other" and a["name"] is not None and a["name"] == b["name"]
    return same_test(a, b)


def compare_sets(real: Sequence[str | Path], twin: Sequence[str | Path], *, manifest: Any = None,
                 params: Any = None, track_m: float | Sequence[float] | None = None) -> dict:
    """Compare every real log with the twin log of the same test (and setpoints).

    ``other`` logs pair only when they carry the same name (a manifest's test name).

    Returns
    -------
    dict
        ``{"schema": "gtrac-id/compare/1", "comparisons": [...], "unmatched": {"real":
        [...], "twin": [...]}}``, comparisons as :func:`compare_logs` returns them.
    """
    man = resolve_manifest(manifest)
    params = resolve_params(params)

    def measure(paths):
        items = []
        for p in paths:
            d = read_log_data(p)
            items.append((d, log_metrics(p, manifest=man, params=params, track_m=track_m, data=d)))
        return items

    reals, twins = measure(real), measure(twin)
    used: set[int] = set()
    comparisons, unmatched_real = [], []
    for d_r, e_r in reals:
        match = next((i for i, (_, e_t) in enumerate(twins) if i not in used and _pair_key_ok(e_r, e_t)), None)
        if match is None:
            unmatched_real.append(e_r["log"])
            continue
        used.add(match)
        comparisons.append(compare_entries(d_r, e_r, *twins[match]))
    unmatched_twin = [e["log"] for i, (_, e) in enumerate(twins) if i not in used]
    return {"schema": COMPARE_SCHEMA, "comparisons": comparisons,
            "unmatched": {"real": unmatched_real, "twin": unmatched_twin}}
