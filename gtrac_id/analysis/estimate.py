"""Kalman filter and Rauch-Tung-Striebel smoother of a run's motion from GNSS and VDC2.

Two linear filters, each run forward and then smoothed backward with filterpy
(:func:`filterpy.kalman.predict`, :func:`~filterpy.kalman.update` and
:func:`~filterpy.kalman.rts_smoother`), on a fixed time grid (20 Hz by default):

1. **Heading** (dual-antenna heading, PGN 127250, and the VDC2 yaw rate, PGN 61449):
   state ``[yaw_deg, yaw_rate_dps, yaw_accel_dps2, gyro_bias_dps]`` with white yaw jerk;
   ``yaw_deg = 90 - heading`` (counter-clockwise from east, unwrapped) so that the yaw rate
   is its derivative with the ISO 8855 sign.  The VDC2 yaw rate measures ``rate + bias``;
   the heading makes the bias observable.
2. **Position** (GNSS antenna east/north, x_m/y_m, and COG/SOG, PGN 129026): state
   ``[east, north, v_east, v_north, a_east, a_north]`` (m, m/s, m/s^2) in which velocity and
   acceleration turn with the smoothed yaw rate of filter 1 (a constant-acceleration model
   in the frame rotating with the vehicle), so that a steady circle is the model's own
   motion and not a lag the noise must absorb; white jerk drives ``a``.

Heading and course are kept apart: the heading is the body's (filter 1), the course is
the direction of the antenna's velocity (filter 2), and their difference is the sideslip,
which crab steering makes large.  Both filters are linear given the yaw rate (filter 2
takes filter 1's smoothed yaw rate as a known input), so the linear Kalman filter is
exact here and an unscented filter would add cost and no accuracy.

Each sensor keeps its own rate: a step takes every measurement that arrived within half
a step of it, each through the model's transition from the step time to its own
timestamp (so a 10 Hz fix 20 ms off the grid is not 20 ms late at 11 m/s).  NaN is no
measurement.  The filter rate only sets the output grid and the cost: filterpy runs one
Python step per grid point, so 20 Hz (6000 steps for a 5-minute log, about a second for
both filters and smoothers on a busy 2-core machine) rather than the 50 Hz of the fastest
sensor.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gtrac_id.geo import POSITION_RESOLUTION_DEG, antenna_to_rear_axle, preferred_fixes
from gtrac_id.errors import UsageError
from gtrac_id.decoding.pipeline import decode

__all__ = ["EstimatorSettings", "OUTPUT_COLUMNS", "smooth_run", "smooth_log", "unwrap_heading"]

#: Columns of :func:`smooth_run` (each but ``time_s`` with a ``<name>_std`` beside it).
OUTPUT_COLUMNS: tuple[str, ...] = (
    "time_s",
    "x_m",
    "y_m",
    "speed_mps",
    "accel_mps2",
    "course_deg",
    "heading_deg",
    "yaw_rate_dps",
    "curvature_per_m",
    "sideslip_deg",
    "yaw_rate_bias_dps",
)

_M_PER_DEG_LAT = 111_132.954  # metres per degree of latitude (mean; for the quantisation only)


@dataclass(frozen=True)
class EstimatorSettings:
    """Noise levels and options of :func:`smooth_run`.

    Measurement noise is one standard deviation of white noise per sample; the defaults
    are typical of an RTK dual-antenna receiver and a vehicle yaw-rate sensor (and are the
    simulator's, :class:`gtrac_id.bus.encode_channels.ChannelNoise`).  Process noise is the
    square root of a white-noise power spectral density: it says how fast the motion may
    change, and sets how much the smoother averages.

    Attributes
    ----------
    rate_hz : float
        Filter and output rate, Hz.
    position_std_m : float
        GNSS horizontal position noise per axis (east, north), m; the quantisation of
        the 1e-7 deg rapid-update positions is added to it.
    sog_std_mps : float
        Speed-over-ground noise, m/s.
    course_std_deg : float
        Course-over-ground noise, deg (its velocity error is ``sog * course`` across the
        track, with ``sog_std_mps`` as a floor).
    heading_std_deg : float
        Dual-antenna heading noise, deg.
    yaw_rate_std_dps : float
        VDC2 yaw-rate noise, deg/s.
    jerk_psd_mps3 : float
        Jerk noise of the position filter, m/s^3/sqrt(Hz) per axis, in the rotating frame.
    yaw_jerk_psd_dps3 : float
        Yaw jerk noise, deg/s^3/sqrt(Hz).
    gyro_bias_std_dps : float
        Prior standard deviation of the yaw-rate sensor's offset, deg/s.
    gyro_bias_walk_dps : float
        Random walk of that offset, deg/s/sqrt(s).
    min_speed_mps : float
        Below this speed the course, sideslip and curvature are NaN (no direction of travel).
    same_epoch_s : float
        Position samples of different messages closer than this are one GNSS epoch: only
        the best (129029 full resolution, then 129025, then 65267) is used.
    antenna_x_m, antenna_y_m : float or None
        The antenna ahead of and left of the rear-axle centre, m; when both are given the
        output also has ``rear_axle_x_m``/``rear_axle_y_m`` (and their stds).
    """

    rate_hz: float = 20.0
    position_std_m: float = 0.01
    sog_std_mps: float = 0.01
    course_std_deg: float = 0.2
    heading_std_deg: float = 0.05
    yaw_rate_std_dps: float = 0.05
    jerk_psd_mps3: float = 0.3
    yaw_jerk_psd_dps3: float = 5.0
    gyro_bias_std_dps: float = 0.5
    gyro_bias_walk_dps: float = 0.002
    min_speed_mps: float = 0.2
    same_epoch_s: float = 0.05
    antenna_x_m: float | None = None
    antenna_y_m: float | None = None

    def check(self) -> None:
        """Raise :class:`~gtrac_id.errors.UsageError` for a setting out of range."""
        for name in ("rate_hz", "position_std_m", "sog_std_mps", "course_std_deg", "heading_std_deg",
                     "yaw_rate_std_dps", "jerk_psd_mps3", "yaw_jerk_psd_dps3"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise UsageError(f"estimator setting {name}={value}: must be a positive number")
        for name in ("gyro_bias_std_dps", "gyro_bias_walk_dps", "min_speed_mps", "same_epoch_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise UsageError(f"estimator setting {name}={value}: must be a number >= 0")


# --- small linear-system helpers ---------------------------------------------------------


def _expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential of a stack of small matrices, shape (n, d, d).

    Taylor series with scaling and squaring: the step matrices here have norms of ~0.05,
    where 12 terms are exact to rounding; scipy's batched expm costs 0.2 ms per matrix.
    """
    norm = float(np.abs(m).sum(axis=-1).max()) if m.size else 0.0
    s = max(0, int(np.ceil(np.log2(norm / 0.25)))) if norm > 0.25 else 0
    a = m / (2.0**s)
    out = np.broadcast_to(np.eye(m.shape[-1]), m.shape).copy()
    term = out.copy()
    for j in range(1, 13):
        term = term @ a / j
        out += term
    for _ in range(s):
        out = out @ out
    return out


def _yaw_transition(dt: float, q_jerk: float, q_bias: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition and process noise of the heading filter over ``dt``; both (4, 4)."""
    f = np.array([[1.0, dt, dt * dt / 2, 0.0], [0.0, 1.0, dt, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    q = np.zeros((4, 4))
    q[:3, :3] = q_jerk**2 * np.array(
        [[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2], [dt**3 / 6, dt**2 / 2, dt]]
    )
    q[3, 3] = q_bias**2 * dt
    return f, q


def _rotating_ca(omega_radps: np.ndarray) -> np.ndarray:
    """Continuous system matrices of the position filter, shape (n, 6, 6).

    ``p' = v``, ``v' = W v + a``, ``a' = W a + jerk`` with ``W`` the rotation rate
    ``omega`` (counter-clockwise, east-north plane).
    """
    n = omega_radps.shape[0]
    a = np.zeros((n, 6, 6))
    a[:, 0, 2] = a[:, 1, 3] = a[:, 2, 4] = a[:, 3, 5] = 1.0
    for i in (2, 4):
        a[:, i, i + 1] = -omega_radps
        a[:, i + 1, i] = omega_radps
    return a


def _discretise(a: np.ndarray, dt: float, q_psd: float) -> tuple[np.ndarray, np.ndarray]:
    """Van Loan: transition and process noise over ``dt`` of ``x' = A x + G w``.

    ``w`` is white jerk of PSD ``q_psd**2`` on the last two states.  Shapes (n, 6, 6).
    """
    n, d = a.shape[0], a.shape[1]
    gqg = np.zeros((d, d))
    gqg[4, 4] = gqg[5, 5] = q_psd**2
    m = np.zeros((n, 2 * d, 2 * d))
    m[:, :d, :d] = -a
    m[:, :d, d:] = gqg
    m[:, d:, d:] = np.transpose(a, (0, 2, 1))
    e = _expm(m * dt)
    phi = np.transpose(e[:, d:, d:], (0, 2, 1))
    q = phi @ e[:, :d, d:]
    return phi, 0.5 * (q + np.transpose(q, (0, 2, 1)))


# --- measurements ------------------------------------------------------------------------


@dataclass
class _Rows:
    """Scalar measurements with independent noise: ``z[i] = h[i] @ x(t[i]) + noise(r[i])``."""

    t: np.ndarray
    z: np.ndarray
    h: np.ndarray  # (m, dim_x), at the measurement's own time
    r: np.ndarray  # variances

    @staticmethod
    def concat(parts: list["_Rows"], dim: int) -> "_Rows":
        parts = [p for p in parts if p.t.size]
        if not parts:
            return _Rows(np.empty(0), np.empty(0), np.empty((0, dim)), np.empty(0))
        return _Rows(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("t", "z", "h", "r")))


def _column(table, name: str) -> np.ndarray:
    """A column of a DataFrame (or mapping of arrays) as float64; all NaN when absent."""
    if name not in table:
        return np.full(np.shape(table["time_s"])[0], np.nan)
    return np.asarray(table[name], np.float64)


def unwrap_heading(
    time_s: np.ndarray, heading_deg: np.ndarray, rate_time_s: np.ndarray | None = None, yaw_rate_dps: np.ndarray | None = None
) -> np.ndarray:
    """Unwrap compass headings, using the yaw rate to bridge gaps.

    Each step between consecutive headings is taken modulo 360 to the one nearest the
    change the yaw rate predicts (its integral over the step, compass sign), so that a gap
    of several seconds in a tight turn does not lose a revolution.

    Parameters
    ----------
    time_s : ndarray, shape (n,)
        Times of the headings, s, increasing.
    heading_deg : ndarray, shape (n,)
        Compass headings, deg, finite.
    rate_time_s, yaw_rate_dps : ndarray, shape (m,), optional
        Yaw-rate samples (ISO 8855, positive left), NaN allowed.

    Returns
    -------
    ndarray, shape (n,)
        Continuous headings, deg, equal to ``heading_deg`` modulo 360.
    """
    h = np.asarray(heading_deg, np.float64)
    if h.size < 2:
        return h.copy()
    expected = np.zeros(h.size - 1)
    if rate_time_s is not None and yaw_rate_dps is not None:
        ok = np.isfinite(yaw_rate_dps) & np.isfinite(rate_time_s)
        if ok.sum() >= 2:
            tr, r = np.asarray(rate_time_s)[ok], np.asarray(yaw_rate_dps)[ok]
            cum = np.concatenate([[0.0], np.cumsum(np.diff(tr) * 0.5 * (r[1:] + r[:-1]))])
            yaw = np.interp(time_s, tr, cum)
            expected = -np.diff(yaw)  # compass heading turns against the yaw rate
    d = np.diff(h)
    d = expected + (d - expected + 180.0) % 360.0 - 180.0
    return np.concatenate([[h[0]], h[0] + np.cumsum(d)])


def _yaw_rows(table, s: EstimatorSettings) -> tuple[_Rows, bool, bool]:
    t = _column(table, "time_s")
    hd = _column(table, "heading_deg")
    r = _column(table, "yaw_rate_dps")
    ih = np.flatnonzero(np.isfinite(hd) & np.isfinite(t))
    ir = np.flatnonzero(np.isfinite(r) & np.isfinite(t))
    ih = ih[np.argsort(t[ih], kind="stable")]
    ir = ir[np.argsort(t[ir], kind="stable")]
    yaw = 90.0 - unwrap_heading(t[ih], hd[ih], t[ir], r[ir])
    rows_h = _Rows(t[ih], yaw, np.tile([1.0, 0.0, 0.0, 0.0], (ih.size, 1)), np.full(ih.size, s.heading_std_deg**2))
    rows_r = _Rows(t[ir], r[ir], np.tile([0.0, 1.0, 0.0, 1.0], (ir.size, 1)), np.full(ir.size, s.yaw_rate_std_dps**2))
    return _Rows.concat([rows_h, rows_r], 4), ih.size > 0, ir.size > 0


def _position_rows(table, s: EstimatorSettings) -> _Rows:
    t = _column(table, "time_s")
    x, y = _column(table, "x_m"), _column(table, "y_m")
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(t)
    if "pgn" in table:
        pgn = np.asarray(table["pgn"])
        ip = np.flatnonzero(ok)
        keep = preferred_fixes(t[ip], pgn[ip], s.same_epoch_s)
        ip = ip[keep]
        res = np.array([POSITION_RESOLUTION_DEG.get(int(p), 0.0) for p in pgn[ip]])
    else:
        ip = np.flatnonzero(ok)
        res = np.zeros(ip.size)
    lat = _column(table, "lat_deg")[ip]
    coslat = np.cos(np.radians(np.where(np.isfinite(lat), lat, 0.0)))
    # Uniform quantisation: variance step^2 / 12, per axis.
    var_n = s.position_std_m**2 + (res * _M_PER_DEG_LAT) ** 2 / 12.0
    var_e = s.position_std_m**2 + (res * _M_PER_DEG_LAT * coslat) ** 2 / 12.0
    n = ip.size
    he = np.zeros((n, 6))
    he[:, 0] = 1.0
    hn = np.zeros((n, 6))
    hn[:, 1] = 1.0
    return _Rows(np.concatenate([t[ip], t[ip]]), np.concatenate([x[ip], y[ip]]), np.concatenate([he, hn]),
                 np.concatenate([var_e, var_n]))


def _velocity_rows(table, s: EstimatorSettings) -> _Rows:
    """COG/SOG as two independent scalar measurements: along and across the track."""
    t = _column(table, "time_s")
    sog, cog = _column(table, "sog_mps"), _column(table, "course_deg")
    ok = np.isfinite(sog) & np.isfinite(t)
    i = np.flatnonzero(ok & np.isfinite(cog))
    c = np.radians(cog[i])
    along = np.stack([np.sin(c), np.cos(c)], axis=-1)
    across = np.stack([np.cos(c), -np.sin(c)], axis=-1)
    n = i.size
    ha = np.zeros((n, 6))
    ha[:, 2:4] = along
    hc = np.zeros((n, 6))
    hc[:, 2:4] = across
    # Across the track the velocity error is sog * course error; standing still the course
    # means nothing and the speed noise takes over (the floor fades out by min_speed_mps).
    floor = np.exp(-((sog[i] / max(s.min_speed_mps, 1e-3)) ** 2))
    var_c = (np.abs(sog[i]) * np.radians(s.course_std_deg)) ** 2 + s.sog_std_mps**2 * floor
    rows = [_Rows(t[i], np.abs(sog[i]), ha, np.full(n, s.sog_std_mps**2)), _Rows(t[i], np.zeros(n), hc, var_c)]
    # A speed with no course (receivers omit it standing still): near zero it still says
    # the antenna stands, in both directions.
    j = np.flatnonzero(ok & ~np.isfinite(cog) & (np.abs(sog) <= 3 * s.sog_std_mps))
    for k in (2, 3):
        h = np.zeros((j.size, 6))
        h[:, k] = 1.0
        rows.append(_Rows(t[j], np.zeros(j.size), h, s.sog_std_mps**2 + sog[j] ** 2))
    return _Rows.concat(rows, 6)


# --- the filters -------------------------------------------------------------------------


def _run_filter(
    rows: _Rows,
    step: np.ndarray,
    phi_meas: np.ndarray | None,
    fs: np.ndarray,
    qs: np.ndarray,
    x0: np.ndarray,
    p0: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Forward Kalman filter and RTS smoother on the grid; (n, d) means, (n, d, d) covariances.

    ``step[i]`` is the grid index of row i; ``phi_meas[i]`` the transition from that grid
    time to the row's own time (None: the rows' ``h`` are already at the grid time).
    """
    from filterpy.kalman import predict, rts_smoother, update

    n, d = fs.shape[0], x0.size
    h = rows.h if phi_meas is None else np.einsum("md,mde->me", rows.h, phi_meas)
    order = np.argsort(step, kind="stable")
    bounds = np.searchsorted(step[order], np.arange(n + 1))
    xs = np.empty((n, d))
    ps = np.empty((n, d, d))
    x, p = x0.astype(np.float64), p0.astype(np.float64)
    for k in range(n):
        if k:
            x, p = predict(x, p, fs[k - 1], qs[k - 1])
        sel = order[bounds[k]:bounds[k + 1]]
        if sel.size:
            x, p = update(x, p, rows.z[sel], np.diag(rows.r[sel]), h[sel])
        xs[k], ps[k] = x, p
    xs, ps, _, _ = rts_smoother(xs, ps, fs, qs)
    return xs, ps


def _grid(times: list[np.ndarray], rate_hz: float) -> np.ndarray:
    finite = [t[np.isfinite(t)] for t in times]
    finite = [t for t in finite if t.size]
    if not finite:
        return np.empty(0)
    t0 = min(float(t.min()) for t in finite)
    t1 = max(float(t.max()) for t in finite)
    # On multiples of the step in the log's own time base, so that runs line up.
    k0, k1 = int(np.ceil(t0 * rate_hz - 1e-6)), int(np.floor(t1 * rate_hz + 1e-6))
    return np.arange(k0, max(k0, k1) + 1) / rate_hz


def _assign(t: np.ndarray, grid: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    k = np.clip(np.rint((t - grid[0]) * rate_hz).astype(np.int64), 0, grid.size - 1)
    return k, t - grid[k]


def _yaw_filter(rows: _Rows, grid: np.ndarray, s: EstimatorSettings) -> tuple[np.ndarray, np.ndarray]:
    dt = 1.0 / s.rate_hz
    step, tau = _assign(rows.t, grid, s.rate_hz)
    # x(t + tau) = Phi(tau) x(t): the rows' h at their own times.
    phi = np.zeros((tau.size, 4, 4))
    phi[:] = np.eye(4)
    phi[:, 0, 1] = phi[:, 1, 2] = tau
    phi[:, 0, 2] = tau * tau / 2
    f, q = _yaw_transition(dt, s.yaw_jerk_psd_dps3, s.gyro_bias_walk_dps)
    n = grid.size
    fs, qs = np.broadcast_to(f, (n, 4, 4)), np.broadcast_to(q, (n, 4, 4))
    x0 = np.zeros(4)
    heading = rows.h[:, 0] == 1.0
    rate = ~heading
    if heading.any():
        x0[0] = rows.z[heading][np.argmin(rows.t[heading])]
    if rate.any():
        x0[1] = rows.z[rate][np.argmin(rows.t[rate])]
    p0 = np.diag([180.0**2, 30.0**2, 30.0**2, max(s.gyro_bias_std_dps, 1e-9) ** 2])
    return _run_filter(rows, step, phi, fs, qs, x0, p0)


def _position_filter(
    rows: _Rows, grid: np.ndarray, omega_radps: np.ndarray, s: EstimatorSettings
) -> tuple[np.ndarray, np.ndarray]:
    dt = 1.0 / s.rate_hz
    w_mid = np.concatenate([0.5 * (omega_radps[1:] + omega_radps[:-1]), omega_radps[-1:]])
    fs, qs = _discretise(_rotating_ca(w_mid), dt, s.jerk_psd_mps3)
    step, tau = _assign(rows.t, grid, s.rate_hz)
    phi = _expm(_rotating_ca(omega_radps[step]) * tau[:, None, None])
    x0 = np.zeros(6)
    pos = rows.h[:, 0] == 1.0
    north = rows.h[:, 1] == 1.0
    if pos.any():
        x0[0] = rows.z[pos][np.argmin(rows.t[pos])]
    if north.any():
        x0[1] = rows.z[north][np.argmin(rows.t[north])]
    p0 = np.diag([100.0**2, 100.0**2, 10.0**2, 10.0**2, 5.0**2, 5.0**2])
    return _run_filter(rows, step, phi, fs, qs, x0, p0)


def _sd(p: np.ndarray, i: int) -> np.ndarray:
    """Standard deviations of state ``i`` from covariances ``p`` (n, d, d)."""
    return np.sqrt(np.maximum(p[:, i, i], 0.0))


def _motion_columns(xs: np.ndarray, xp: np.ndarray, min_speed_mps: float) -> dict[str, np.ndarray]:
    """Position, speed, course and along-track acceleration (with stds) of the position filter.

    ``xs`` (n, 6) and ``xp`` (n, 6, 6) are its smoothed means and covariances; the stds of
    the polar quantities are first-order propagations of the velocity covariance.
    """
    out = {"x_m": xs[:, 0], "x_m_std": _sd(xp, 0), "y_m": xs[:, 1], "y_m_std": _sd(xp, 1)}
    v = xs[:, 2:4]
    pvv = xp[:, 2:4, 2:4]
    speed = np.hypot(v[:, 0], v[:, 1])
    moving = speed >= max(min_speed_mps, 1e-9)
    safe = np.where(moving, speed, 1.0)[:, None]
    along = v / safe  # unit vector of travel (east, north)
    across = np.stack([along[:, 1], -along[:, 0]], 1)  # to its right: the course's sense
    var_speed = np.einsum("ni,nij,nj->n", along, pvv, along)
    # Standing still |v| has no direction to project on: the whole velocity variance.
    var_speed = np.where(moving, var_speed, np.trace(pvv, axis1=1, axis2=2))
    out["speed_mps"], out["speed_mps_std"] = speed, np.sqrt(np.maximum(var_speed, 0.0))
    var_course = np.einsum("ni,nij,nj->n", across, pvv, across) / safe[:, 0] ** 2
    course = np.mod(np.degrees(np.arctan2(v[:, 0], v[:, 1])), 360.0)
    out["course_deg"] = np.where(moving, course, np.nan)
    out["course_deg_std"] = np.where(moving, np.degrees(np.sqrt(np.maximum(var_course, 0.0))), np.nan)
    # d|v|/dt = v . (W v + a) / |v| = along . a (the rotation does not change the speed)
    paa = xp[:, 4:6, 4:6]
    out["accel_mps2"] = np.where(moving, np.einsum("ni,ni->n", along, xs[:, 4:6]), np.nan)
    out["accel_mps2_std"] = np.where(moving, np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", along, paa, along), 0.0)), np.nan)
    return out


# --- the public functions ----------------------------------------------------------------


def smooth_run(table, settings: EstimatorSettings | None = None, *, rate_hz: float | None = None,
               path: str | Path | None = None):
    """Smoothed position, speed, course, heading, yaw rate, curvature and sideslip of a run.

    Parameters
    ----------
    table : pandas.DataFrame
        The table of :func:`gtrac_id.decode` (best at the native rate, ``rate_hz=None``:
        each sensor at its own rate, and ``pgn`` tells the position messages apart); it
        needs ``time_s`` (s) and ``x_m``/``y_m`` (GNSS antenna, local frame, m), and uses
        ``sog_mps``, ``course_deg``, ``heading_deg`` and ``yaw_rate_dps`` where present.
    settings : EstimatorSettings, optional
        Noise levels and options (default :class:`EstimatorSettings`).
    rate_hz : float, optional
        Filter and output rate, Hz (default ``settings.rate_hz``).
    path : str or Path, optional
        The log the table came from, named in errors.

    Returns
    -------
    pandas.DataFrame
        One row per grid time (multiples of ``1/rate_hz`` in the table's time base,
        spanning its measurements), columns :data:`OUTPUT_COLUMNS`, each but ``time_s``
        with its 1-sigma ``<name>_std``:

        * ``x_m``, ``y_m``: GNSS antenna east and north, m;
        * ``speed_mps``: the antenna's speed over ground, m/s (a magnitude);
        * ``accel_mps2``: its rate of change, m/s^2 (along the track);
        * ``course_deg``: direction of the antenna's velocity, compass degrees [0, 360);
        * ``heading_deg``: the vehicle's heading, compass degrees [0, 360);
        * ``yaw_rate_dps``: deg/s, positive left (ISO 8855), the gyro's offset removed;
        * ``curvature_per_m``: yaw rate over speed, 1/m, positive left: the inverse
          radius of the antenna's path in a steady turn;
        * ``sideslip_deg``: heading minus course, in [-180, 180), positive when the antenna
          moves to the left of the heading (ISO 8855 sideslip angle; +10 in a crab to the
          left with both axles at +10 deg);
        * ``yaw_rate_bias_dps``: the estimated offset of the VDC2 yaw rate, deg/s;
        * with ``settings.antenna_x_m``/``antenna_y_m``: ``rear_axle_x_m``, ``rear_axle_y_m``.

        Course, acceleration, sideslip and curvature are NaN below
        ``settings.min_speed_mps``; heading
        and sideslip are NaN when the table has no heading, the yaw rate when it has
        neither heading nor yaw rate.

    Raises
    ------
    UsageError
        When the table has no GNSS position or a setting is out of range.
    """
    import pandas as pd

    s = settings or EstimatorSettings()
    if rate_hz is not None:
        from dataclasses import replace

        s = replace(s, rate_hz=float(rate_hz))
    s.check()
    if "time_s" not in table:
        raise UsageError("the table has no time_s column", path)
    yaw_rows, has_heading, has_rate = _yaw_rows(table, s)
    pos_rows = _Rows.concat([_position_rows(table, s), _velocity_rows(table, s)], 6)
    if not np.any(pos_rows.h[:, 0] == 1.0):
        raise UsageError("no GNSS position (x_m/y_m) to smooth", path)
    grid = _grid([yaw_rows.t, pos_rows.t], s.rate_hz)
    n = grid.size

    if has_heading or has_rate:
        ys, yp = _yaw_filter(yaw_rows, grid, s)
    else:
        ys, yp = np.zeros((n, 4)), np.zeros((n, 4, 4))
    omega = np.radians(ys[:, 1])
    xs, xp = _position_filter(pos_rows, grid, omega, s)

    out: dict[str, np.ndarray] = {"time_s": grid}
    out.update(_motion_columns(xs, xp, s.min_speed_mps))
    nan = np.full(n, np.nan)
    if has_heading:
        out["heading_deg"], out["heading_deg_std"] = np.mod(90.0 - ys[:, 0], 360.0), _sd(yp, 0)
    else:
        out["heading_deg"], out["heading_deg_std"] = nan, nan
    if has_heading or has_rate:
        out["yaw_rate_dps"], out["yaw_rate_dps_std"] = ys[:, 1], _sd(yp, 1)
    else:
        out["yaw_rate_dps"], out["yaw_rate_dps_std"] = nan, nan
    if has_rate and has_heading:
        out["yaw_rate_bias_dps"], out["yaw_rate_bias_dps_std"] = ys[:, 3], _sd(yp, 3)
    else:
        out["yaw_rate_bias_dps"], out["yaw_rate_bias_dps_std"] = nan, nan

    # Curvature: yaw rate over speed, the inverse radius of the antenna's path in a steady
    # turn.  (The course rate over speed would also follow sideslip changes, but through the
    # acceleration states, ten times noisier.)  The two filters' errors are independent.
    speed = np.where(np.isfinite(out["course_deg"]), out["speed_mps"], np.nan)
    kappa = np.radians(out["yaw_rate_dps"]) / speed
    out["curvature_per_m"] = kappa
    out["curvature_per_m_std"] = np.hypot(np.radians(out["yaw_rate_dps_std"]) / speed, kappa / speed * out["speed_mps_std"])
    out["sideslip_deg"] = (out["heading_deg"] - out["course_deg"] + 180.0) % 360.0 - 180.0
    out["sideslip_deg_std"] = np.hypot(out["heading_deg_std"], out["course_deg_std"])

    if s.antenna_x_m is not None and s.antenna_y_m is not None:
        xr, yr = antenna_to_rear_axle(out["x_m"], out["y_m"], out["heading_deg"], s.antenna_x_m, s.antenna_y_m)
        lever = np.hypot(s.antenna_x_m, s.antenna_y_m) * np.radians(out["heading_deg_std"])
        out["rear_axle_x_m"], out["rear_axle_x_m_std"] = xr, np.hypot(out["x_m_std"], lever)
        out["rear_axle_y_m"], out["rear_axle_y_m_std"] = yr, np.hypot(out["y_m_std"], lever)

    cols = ["time_s"] + [c for name in OUTPUT_COLUMNS[1:] for c in (name, f"{name}_std")]
    cols += [c for c in out if c not in cols]
    return pd.DataFrame({c: out[c] for c in cols})


def smooth_log(path: str | Path, settings: EstimatorSettings | None = None, *, rate_hz: float | None = None):
    """Decode a log at its native rate and smooth it (:func:`smooth_run`)."""
    table, _ = decode(path)
    return smooth_run(table, settings, rate_hz=rate_hz, path=path)
