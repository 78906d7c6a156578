"""Least-squares circle fit: an algebraic start (Taubin), then the geometric fit.

The geometric fit minimises the sum of squared orthogonal distances of the points to the
circle, ``sum((|p_i - c| - R)^2)``, with :func:`scipy.optimize.least_squares`
(Levenberg-Marquardt, analytic Jacobian).  Taubin's algebraic fit (G. Taubin, 1991; the
SVD form of N. Chernov's *Circular and linear regression*, 2010) is nearly unbiased
and gives a start inside the geometric fit's basin even on a short arc.  The radius'
standard uncertainty is the linearised one, ``s^2 (J^T J)^-1`` with
``s^2 = RSS / (n - 3)``, exact in the limit of small independent point noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtrac_id.errors import GtracError

__all__ = ["CircleFit", "CircleFitError", "taubin_circle", "fit_circle"]


class CircleFitError(GtracError):
    """The points do not determine a circle (too few, or on a straight line)."""


@dataclass(frozen=True)
class CircleFit:
    """A fitted circle.

    Attributes
    ----------
    center_x_m, center_y_m : float
        Centre, in the points' frame, m.
    radius_m : float
    radius_std_m : float
        Standard uncertainty of the radius, m.
    center_cov_m2 : ndarray, shape (2, 2)
        Covariance of the centre, m^2.
    rms_residual_m : float
        Root mean square of the orthogonal distances of the points to the circle, m.
    n : int
        Number of points.
    """

    center_x_m: float
    center_y_m: float
    radius_m: float
    radius_std_m: float
    center_cov_m2: np.ndarray
    rms_residual_m: float
    n: int


def _clean(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, np.float64).ravel()
    y = np.asarray(y, np.float64).ravel()
    if x.shape != y.shape:
        raise CircleFitError(f"x and y differ in length ({x.size} and {y.size})")
    ok = np.isfinite(x) & np.isfinite(y)
    return x[ok], y[ok]


def taubin_circle(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Taubin's algebraic circle fit.

    Parameters
    ----------
    x, y : array_like, shape (n,)
        Points, m (NaN ignored); n >= 3, not collinear.

    Returns
    -------
    center_x_m, center_y_m, radius_m : float
    """
    x, y = _clean(x, y)
    if x.size < 3:
        raise CircleFitError(f"a circle needs at least 3 points, got {x.size}")
    mx, my = x.mean(), y.mean()
    u, v = x - mx, y - my
    z = u * u + v * v
    zm = z.mean()
    if not zm > 0:
        raise CircleFitError("all points coincide")
    # Taubin's constraint normalises by the mean gradient of the algebraic distance; in
    # centred coordinates it reduces to scaling the z column by 2 sqrt(mean z).
    s = 2.0 * np.sqrt(zm)
    m = np.column_stack([(z - zm) / s, u, v])
    _, sv, vt = np.linalg.svd(m, full_matrices=False)
    a = vt[-1].copy()
    a0 = a[0] / s
    if abs(a0) < 1e-14 * max(1.0, np.hypot(a[1], a[2])):
        raise CircleFitError("the points lie on a straight line")
    a3 = -zm * a0
    cx = -a[1] / (2.0 * a0)
    cy = -a[2] / (2.0 * a0)
    r = np.sqrt(a[1] ** 2 + a[2] ** 2 - 4.0 * a0 * a3) / (2.0 * abs(a0))
    return float(cx + mx), float(cy + my), float(r)


def fit_circle(x: np.ndarray, y: np.ndarray) -> CircleFit:
    """Geometric least-squares circle through points, started from Taubin's fit.

    Parameters
    ----------
    x, y : array_like, shape (n,)
        Points (e.g. east and north of a GNSS antenna path), m; NaN ignored; n >= 4.

    Returns
    -------
    CircleFit

    Raises
    ------
    CircleFitError
        Fewer than 4 points, or points on a straight line.
    """
    from scipy.optimize import least_squares

    x, y = _clean(x, y)
    if x.size < 4:
        raise CircleFitError(f"a circle fit needs at least 4 points, got {x.size}")
    # Centre the data: the normal equations stay well conditioned far from the origin.
    mx, my = x.mean(), y.mean()
    u, v = x - mx, y - my
    cx0, cy0, r0 = taubin_circle(u, v)

    def residuals(p: np.ndarray) -> np.ndarray:
        return np.hypot(u - p[0], v - p[1]) - p[2]

    def jacobian(p: np.ndarray) -> np.ndarray:
        d = np.maximum(np.hypot(u - p[0], v - p[1]), 1e-300)
        return np.column_stack([-(u - p[0]) / d, -(v - p[1]) / d, -np.ones_like(u)])

    sol = least_squares(residuals, np.array([cx0, cy0, r0]), jac=jacobian, method="lm", xtol=1e-15, ftol=1e-15,
                        gtol=1e-15)
    p = sol.x
    res = residuals(p)
    j = jacobian(p)
    dof = max(x.size - 3, 1)
    s2 = float(res @ res) / dof
    try:
        cov = s2 * np.linalg.inv(j.T @ j)
    except np.linalg.LinAlgError:
        raise CircleFitError("the points do not determine a circle") from None
    r = abs(float(p[2]))
    return CircleFit(
        center_x_m=float(p[0] + mx),
        center_y_m=float(p[1] + my),
        radius_m=r,
        radius_std_m=float(np.sqrt(max(cov[2, 2], 0.0))),
        center_cov_m2=cov[:2, :2].copy(),
        rms_residual_m=float(np.sqrt(np.mean(res**2))),
        n=int(x.size),
    )
