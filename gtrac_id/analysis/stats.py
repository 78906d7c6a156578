"""Small statistics the metrics share: means with their spread and standard error, circular
means, the first crossing of a level, and samples inside a window."""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "MeanStats",
    "mean_stats",
    "circular_stats",
    "effective_n",
    "first_crossing",
    "in_window",
    "wrap_deg",
    "finite_or_none",
]


class MeanStats(tuple):
    """(mean, std, sem, n): the mean of samples, their standard deviation (ddof 1), the
    standard error of the mean (corrected for lag-1 autocorrelation), and the count.
    None for what cannot be computed (no samples; one sample has no spread)."""

    __slots__ = ()

    def __new__(cls, mean: float | None, std: float | None, sem: float | None, n: int):
        return super().__new__(cls, (mean, std, sem, n))

    mean = property(lambda self: self[0])
    std = property(lambda self: self[1])
    sem = property(lambda self: self[2])
    n = property(lambda self: self[3])


def effective_n(v: np.ndarray) -> float:
    """Effective number of independent samples of a series, shape (n,), from its lag-1
    autocorrelation rho (AR(1)): ``n (1 - rho) / (1 + rho)``, rho clipped to [0, 0.99]."""
    n = v.size
    if n < 3:
        return float(n)
    d = v - v.mean()
    den = float(d @ d)
    if den <= 0:
        return float(n)
    rho = float(d[1:] @ d[:-1]) / den
    rho = min(max(rho, 0.0), 0.99)
    return n * (1.0 - rho) / (1.0 + rho)


def mean_stats(v: np.ndarray) -> MeanStats:
    """:class:`MeanStats` of the finite values of ``v`` (shape (n,), in time order)."""
    v = np.asarray(v, np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return MeanStats(None, None, None, 0)
    if v.size == 1:
        return MeanStats(float(v[0]), None, None, 1)
    std = float(np.std(v, ddof=1))
    return MeanStats(float(v.mean()), std, std / math.sqrt(effective_n(v)), int(v.size))


def wrap_deg(a: np.ndarray | float) -> np.ndarray | float:
    """Angles wrapped to [-180, 180) deg."""
    return (np.asarray(a, np.float64) + 180.0) % 360.0 - 180.0


def circular_stats(a_deg: np.ndarray) -> MeanStats:
    """Circular mean (deg, in [-180, 180)), circular standard deviation
    ``sqrt(-2 ln R)`` (deg) and its standard error, of angles in degrees, shape (n,)."""
    a = np.asarray(a_deg, np.float64)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return MeanStats(None, None, None, 0)
    r = np.radians(a)
    s, c = np.sin(r).mean(), np.cos(r).mean()
    mean = float(wrap_deg(np.degrees(math.atan2(s, c))))
    if a.size == 1:
        return MeanStats(mean, None, None, 1)
    big_r = min(math.hypot(s, c), 1.0)
    std = float(np.degrees(math.sqrt(max(-2.0 * math.log(big_r), 0.0)))) if big_r > 0 else 180.0
    # Deviations about the mean for the autocorrelation of the series.
    dev = wrap_deg(a - mean)
    return MeanStats(mean, std, std / math.sqrt(effective_n(dev)), int(a.size))


def in_window(t: np.ndarray, v: np.ndarray, window: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The samples with ``window[0] <= t <= window[1]``."""
    sel = (t >= window[0]) & (t <= window[1])
    return t[sel], v[sel]


def first_crossing(t: np.ndarray, v: np.ndarray, level: float, after_s: float) -> float | None:
    """First time at or after ``after_s`` that ``v`` reaches ``level`` from below,
    interpolated linearly between the samples either side (t sorted, shape (n,)).

    Returns None if it never does.  If the first sample at or after ``after_s`` is
    already at the level, the crossing is interpolated from the sample before it.
    """
    k0 = int(np.searchsorted(t, after_s, side="left"))
    hit = np.flatnonzero(v[k0:] >= level)
    if hit.size == 0:
        return None
    k = k0 + int(hit[0])
    if k == 0 or v[k - 1] >= level:
        return float(t[k])
    frac = (level - v[k - 1]) / (v[k] - v[k - 1])
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


def finite_or_none(x) -> float | None:
    """A plain float, or None for None/NaN/inf (JSON has no NaN)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None
