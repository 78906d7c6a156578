"""WGS84 positions to a local East-North-Up frame.

Geodetic to ECEF is the closed form on the WGS84 ellipsoid (exact: it is what PROJ
computes for EPSG:4979 -> EPSG:4978, and the tests hold it to pyproj within a
micrometre); it is written out here because importing pyproj and building a
transformer costs ~60 ms, a sixth of the decode of a million frames.  The inverse
(ECEF to geodetic, iterative) is pyproj's.  ECEF to ENU is the rotation about the
reference point, exact at any distance (no flat-earth approximation).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from gtrac_id.errors import UsageError

__all__ = [
    "LocalFrame",
    "local_frame",
    "parse_origin",
    "geodetic_to_enu",
    "antenna_to_rear_axle",
    "degrees_per_metre",
    "WGS84_A_M",
    "WGS84_F",
    "WGS84_E2",
    "POSITION_PGNS",
    "POSITION_RESOLUTION_DEG",
    "preferred_fixes",
]

#: The messages that carry a position, best first: 129029 GNSS Position Data (1e-16 deg,
#: 1 Hz), 129025 Position Rapid Update (1e-7 deg, about 1.1 cm, 10 Hz), 65267 J1939
#: Vehicle Position (1e-7 deg, 1 Hz).
POSITION_PGNS: tuple[int, ...] = (129029, 129025, 65267)

#: Resolution of latitude and longitude per position message, degrees.
POSITION_RESOLUTION_DEG: dict[int, float] = {129029: 1e-16, 129025: 1e-7, 65267: 1e-7}


@lru_cache(maxsize=1)
def _from_ecef():
    from pyproj import Transformer  # deferred: pyproj costs ~60 ms, only the inverse needs it

    return Transformer.from_crs("EPSG:4978", "EPSG:4979")


#: WGS84 semi-major axis (m) and flattening.
WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
#: WGS84 first eccentricity squared, f (2 - f).
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def _ecef(lat_deg: np.ndarray, lon_deg: np.ndarray, height_m: np.ndarray) -> np.ndarray:
    """WGS84 geodetic to ECEF, metres, shape (n, 3)."""
    phi = np.radians(np.asarray(lat_deg, np.float64))
    lam = np.radians(np.asarray(lon_deg, np.float64))
    h = np.asarray(height_m, np.float64)
    sphi = np.sin(phi)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sphi * sphi)  # prime vertical radius of curvature
    r = (n + h) * np.cos(phi)
    return np.stack([r * np.cos(lam), r * np.sin(lam), (n * (1.0 - WGS84_E2) + h) * sphi], axis=-1)


@dataclass(frozen=True)
class LocalFrame:
    """A local East-North-Up frame about a reference point.

    Attributes
    ----------
    lat0_deg, lon0_deg : float
        Reference latitude and longitude, degrees (WGS84).
    height0_m : float
        Reference ellipsoidal height, metres.
    """

    lat0_deg: float
    lon0_deg: float
    height0_m: float = 0.0

    def to_enu(
        self, lat_deg: np.ndarray, lon_deg: np.ndarray, height_m: np.ndarray | float | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Convert positions to east, north and up, metres.

        Parameters
        ----------
        lat_deg, lon_deg : array_like, shape (n,)
            WGS84 latitude and longitude, degrees; NaN stays NaN.
        height_m : array_like, shape (n,) or float, optional
            Ellipsoidal height, metres; the reference height when not given.

        Returns
        -------
        east_m, north_m, up_m : ndarray, shape (n,)
        """
        lat = np.atleast_1d(np.asarray(lat_deg, np.float64))
        lon = np.atleast_1d(np.asarray(lon_deg, np.float64))
        h = np.broadcast_to(
            np.asarray(self.height0_m if height_m is None else height_m, np.float64), lat.shape
        )
        out = np.full((lat.shape[0], 3), np.nan)
        ok = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(h)
        if ok.any():
            d = _ecef(lat[ok], lon[ok], h[ok]) - _ecef(
                np.array([self.lat0_deg]), np.array([self.lon0_deg]), np.array([self.height0_m])
            )
            out[ok] = d @ self._rotation().T
        return out[:, 0], out[:, 1], out[:, 2]

    def _rotation(self) -> np.ndarray:
        """ECEF -> ENU rotation matrix about the reference point, shape (3, 3)."""
        phi, lam = np.radians(self.lat0_deg), np.radians(self.lon0_deg)
        sphi, cphi, slam, clam = np.sin(phi), np.cos(phi), np.sin(lam), np.cos(lam)
        return np.array(
            [
                [-slam, clam, 0.0],
                [-sphi * clam, -sphi * slam, cphi],
                [cphi * clam, cphi * slam, sphi],
            ]
        )

    def to_geodetic(
        self, east_m: np.ndarray, north_m: np.ndarray, up_m: np.ndarray | float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Convert local east, north, up (metres) back to latitude, longitude (degrees) and height (m)."""
        e = np.atleast_1d(np.asarray(east_m, np.float64))
        n = np.atleast_1d(np.asarray(north_m, np.float64))
        u = np.broadcast_to(np.asarray(up_m, np.float64), e.shape)
        origin = _ecef(np.array([self.lat0_deg]), np.array([self.lon0_deg]), np.array([self.height0_m]))
        ecef = np.stack([e, n, u], axis=-1) @ self._rotation() + origin
        lat, lon, h = _from_ecef().transform(ecef[:, 0], ecef[:, 1], ecef[:, 2])
        return np.asarray(lat), np.asarray(lon), np.asarray(h)


def local_frame(lat_deg: np.ndarray, lon_deg: np.ndarray, height_m: np.ndarray | None = None) -> LocalFrame | None:
    """The frame about the first valid fix of a track, or None when there is none."""
    lat = np.asarray(lat_deg, np.float64)
    lon = np.asarray(lon_deg, np.float64)
    ok = np.flatnonzero(np.isfinite(lat) & np.isfinite(lon))
    if ok.size == 0:
        return None
    i = int(ok[0])
    h0 = 0.0
    if height_m is not None and np.isfinite(height_m[i]):
        h0 = float(height_m[i])
    return LocalFrame(float(lat[i]), float(lon[i]), h0)


def geodetic_to_enu(
    lat_deg: np.ndarray,
    lon_deg: np.ndarray,
    frame: LocalFrame | None = None,
    height_m: np.ndarray | float | None = None,
) -> tuple[np.ndarray, np.ndarray, LocalFrame | None]:
    """East and north, metres, of a track about ``frame`` (default: its first valid fix).

    Parameters
    ----------
    lat_deg, lon_deg : array_like, shape (n,)
        WGS84 latitude and longitude, degrees; NaN where missing.
    frame : LocalFrame, optional
        The reference point (e.g. :func:`parse_origin`); default the first valid fix
        (at its height when ``height_m`` is given, else at height 0).
    height_m : array_like, shape (n,) or float, optional
        Ellipsoidal heights, m; default the frame's height.  Horizontal distances scale
        with ``(R + h) / R``: a height 500 m off makes them 8e-5 too short or long.

    Returns
    -------
    x_m, y_m : ndarray, shape (n,)
        East and north, metres; NaN where the position is missing.
    frame : LocalFrame or None
        The frame used (None if the track has no valid fix and none was given).
    """
    if frame is None:
        h = None if height_m is None else np.broadcast_to(np.asarray(height_m, np.float64), np.shape(lat_deg))
        frame = local_frame(lat_deg, lon_deg, h)
    if frame is None:
        n = np.asarray(lat_deg).shape[0]
        return np.full(n, np.nan), np.full(n, np.nan), None
    e, n_, _ = frame.to_enu(lat_deg, lon_deg, height_m)
    return e, n_, frame


def antenna_to_rear_axle(
    x_m: np.ndarray,
    y_m: np.ndarray,
    heading_deg: np.ndarray,
    antenna_x_m: float,
    antenna_y_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Remove the GNSS antenna's lever arm: the rear-axle centre's local position.

    Parameters
    ----------
    x_m, y_m : array_like, shape (n,)
        Antenna east and north in the local frame, metres.
    heading_deg : array_like, shape (n,)
        Vehicle heading, compass degrees (clockwise from north), as the dual-antenna
        receiver sends it (PGN 127250).
    antenna_x_m, antenna_y_m : float
        Antenna ahead of and left of the rear-axle centre, metres (vehicle frame).

    Returns
    -------
    x_m, y_m : ndarray, shape (n,)
        Rear-axle centre east and north, metres; NaN where any input is NaN.
    """
    psi = np.radians(np.asarray(heading_deg, np.float64))
    # Compass heading psi: forward unit vector is (sin psi, cos psi) in (east, north);
    # left is forward rotated +90 deg counter-clockwise: (-cos psi, sin psi).
    fwd_e, fwd_n = np.sin(psi), np.cos(psi)
    left_e, left_n = -fwd_n, fwd_e
    xr = np.asarray(x_m, np.float64) - antenna_x_m * fwd_e - antenna_y_m * left_e
    yr = np.asarray(y_m, np.float64) - antenna_x_m * fwd_n - antenna_y_m * left_n
    return xr, yr


def parse_origin(text: str) -> LocalFrame:
    """A reference point the user gives, ``"LAT,LON"`` or ``"LAT,LON,HEIGHT"``.

    Parameters
    ----------
    text : str
        Latitude and longitude in WGS84 degrees, optional ellipsoidal height in metres.

    Returns
    -------
    LocalFrame

    Raises
    ------
    UsageError
        When the text is not two or three numbers or the latitude/longitude are out of range.
    """
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (2, 3) or not all(np.isfinite(values)):
        raise UsageError(f"origin {text!r}: expected LAT,LON or LAT,LON,HEIGHT in degrees and metres")
    if not (-90.0 <= values[0] <= 90.0 and -180.0 <= values[1] <= 360.0):
        raise UsageError(f"origin {text!r}: latitude must be in [-90, 90] and longitude in [-180, 360] degrees")
    return LocalFrame(values[0], values[1], values[2] if len(values) == 3 else 0.0)


def degrees_per_metre(lat_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Degrees of latitude and of longitude per metre north and east at ``lat_deg``
    (the WGS84 meridian and prime-vertical radii of curvature, on the ellipsoid)."""
    s2 = np.sin(np.radians(lat_deg)) ** 2
    w = np.sqrt(1.0 - WGS84_E2 * s2)
    meridian = WGS84_A_M * (1.0 - WGS84_E2) / w**3
    normal = WGS84_A_M / w
    return np.degrees(1.0 / meridian), np.degrees(1.0 / (normal * np.cos(np.radians(lat_deg))))


def preferred_fixes(time_s: np.ndarray, pgn: np.ndarray, same_epoch_s: float = 0.05) -> np.ndarray:
    """Which position samples to use: the best message of each GNSS epoch.

    A receiver sends one fix several times: at full resolution in 129029 (1 Hz), rounded
    to 1e-7 deg (about 1 cm) in 129025 (10 Hz) and 65267 (1 Hz).  A sample is dropped
    when a sample of a better message (:data:`POSITION_PGNS`) lies within
    ``same_epoch_s`` of it, so each epoch counts once, at its best resolution.  Samples
    of other PGNs (or a table without PGNs) are all kept.

    Parameters
    ----------
    time_s : array_like, shape (n,)
        Sample times, s.
    pgn : array_like, shape (n,)
        The PGN of each sample.
    same_epoch_s : float
        Samples closer than this are one epoch, s (half the rapid-update period).

    Returns
    -------
    ndarray of bool, shape (n,)
    """
    t = np.asarray(time_s, np.float64)
    pgn = np.asarray(pgn)
    keep = np.ones(t.shape, bool)
    rank = {p: i for i, p in enumerate(POSITION_PGNS)}
    for i, p in enumerate(POSITION_PGNS[1:], start=1):
        mine = np.flatnonzero(pgn == p)
        better = np.sort(t[np.isin(pgn, [q for q, r in rank.items() if r < i])])
        if mine.size == 0 or better.size == 0:
            continue
        k = np.searchsorted(better, t[mine])
        lo = np.abs(t[mine] - better[np.clip(k - 1, 0, better.size - 1)])
        hi = np.abs(better[np.clip(k, 0, better.size - 1)] - t[mine])
        keep[mine[np.minimum(lo, hi) < same_epoch_s]] = False
    return keep
