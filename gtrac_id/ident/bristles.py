"""Start values of the states no channel shows: the LuGre bristle deflections.

:func:`relax_hidden_states` sets them at each shooting node to the quasi-steady value
of the node's measured velocities (used by
:meth:`gtrac_id.ident.shooting.ShootingProblem.initial_w`).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from gtrac_id.ident.state_layout import HIDDEN_STATES, ShootingGrid
from gtrac_id.model.params import Params

__all__ = ["relax_hidden_states"]


def relax_hidden_states(pb: ShootingGrid, X: np.ndarray, params: Params, *, seconds: float = 0.3,
                        step_s: float = 1e-3) -> np.ndarray:
    """Node states ``X`` (n_x, n_int, physical) with the states no channel shows (the
    LuGre bristles, :data:`gtrac_id.ident.state_layout.HIDDEN_STATES`) relaxed to their quasi-steady values.

    Each node's hidden states are integrated (RK4, ``step_s``) for ``seconds`` with
    the other states frozen at their measured values and the interval's first
    command held: the bristles settle within tens of milliseconds, so this is their
    steady deflection for the node's velocities.  Started at 0 instead, every node
    begins without tyre forces and the first iterations spend themselves on the
    continuity gaps (IPOPT's starting infeasibility 4.3 instead of 1.6 on a 30 s log of
    benchmarks/fit_lugre.py).

    Parameters
    ----------
    pb : ShootingGrid
        The shooting problem (:class:`gtrac_id.ident.shooting.ShootingProblem`).
    X : ndarray, shape (n_x, n_int)
        Node states, physical units.
    params : Params
        The parameters the bristles settle with.
    seconds, step_s : float
        Settling time and RK4 step, s.

    Returns
    -------
    ndarray, shape (n_x, n_int)
        ``X`` with the hidden states replaced (``X`` itself if the model has none or
        the settling diverged).
    """
    hidden = [i for i, n in enumerate(pb.state_names) if n in HIDDEN_STATES]
    if not hidden:
        return X
    nx, N = pb.nx, X.shape[1]
    mask = np.zeros(nx)
    mask[hidden] = 1.0
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", pb.f.size1_in(1))
    p = ca.SX.sym("p", pb.f.size1_in(3))
    xd = ca.SX.sym("xd", pb.f.size1_in(2))  # the driven states, frozen at each node's start
    m, h = ca.DM(mask), float(step_s)

    def rate(xx: Any) -> Any:
        return m * pb.f(xx, u, xd, p)[0]

    k1 = rate(x)
    k2 = rate(x + h / 2 * k1)
    k3 = rate(x + h / 2 * k2)
    k4 = rate(x + h * k3)
    n_steps = max(1, int(round(seconds / h)))
    step = ca.Function("relax", [x, u, xd, p], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    fm = step.map(N)
    U0 = ca.DM(pb.U[:, ::pb.M][:, :N])
    D0 = ca.DM(pb.D[:, ::2 * pb.M * pb.n_sub + 1][:, :N])
    pv = ca.DM(params.to_vector())
    Xr = ca.DM(X)
    for _ in range(n_steps):
        Xr = fm(Xr, U0, D0, pv)
    Xr = np.asarray(Xr)
    return Xr if np.all(np.isfinite(Xr)) else X

