"""Structured derivatives of the shooting NLP for IPOPT: one mapped Jacobian sweep per iterate.

For an output-error problem the Gauss-Newton (generalised, constrained) Hessian
``J_r^T diag(rho'') J_r`` is what MATLAB's nlgreyest and every least-squares estimator
uses; it needs only first derivatives.  :class:`StructuredDerivatives` evaluates, for all
shooting intervals at once (``casadi.Function.map`` of the SX Jacobian of the interval
function), the end states, the outputs and their Jacobians with respect to the
interval's start state and the free parameters, and from these

- the objective's gradient,
- the continuity constraints and their sparse Jacobian,
- the Gauss-Newton Hessian (block-tridiagonal in the node states, dense in the
  parameters, plus the command delay when it is free), assembled with batched
  matrix products, never a dense ``n_w x n_w`` matrix,

all cached for the iterate.  With ``second_order`` (the ``newton`` Hessian, which the
LuGre fit uses) a second mapped function adds each interval's exact curvature: that of
its end state weighted by the continuity multipliers and that of its outputs weighted
by the loss gradient of their residuals (:meth:`StructuredDerivatives.lagrangian_hessian_values`);
about twice the Jacobian sweep's cost, and it turns Gauss-Newton's cycling near a LuGre
optimum into quadratic convergence.  :func:`callbacks` wraps them as ``casadi.Callback`` functions
for ``nlpsol``'s ``grad_f``, ``jac_g`` and ``hess_lag`` options; IPOPT keeps its
globalisation, bounds and inequality handling.  CasADi's own automatic Hessian of the
same NLP (``hessian="exact"``) costs about 10 times the Jacobian sweep per iterate on
the vehicle model and minutes of set-up: measured in benchmarks/fit.py.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

from gtrac_id.ident.state_layout import DELAY_SCALE_S, ShootingGrid
from gtrac_id.model.params import PARAM_NAMES

__all__ = ["StructuredDerivatives", "callbacks", "interval_gram"]


class _Pattern:
    """A fixed sparse pattern filled from COO triplets in a fixed order (duplicates summed)."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> None:
        lin = cols.astype(np.int64) * shape[0] + rows.astype(np.int64)
        uniq, self.inverse = np.unique(lin, return_inverse=True)  # sorted: column-major (CSC)
        self.shape = shape
        r = (uniq % shape[0]).astype(np.int64)
        c = (uniq // shape[0]).astype(np.int64)
        colind = np.searchsorted(c, np.arange(shape[1] + 1))
        self.sparsity = ca.Sparsity(shape[0], shape[1], colind.tolist(), r.tolist())
        self.rows, self.cols = r, c
        self.nnz = uniq.size

    def values(self, v: np.ndarray) -> np.ndarray:
        return np.bincount(self.inverse, weights=v, minlength=self.nnz)

    def dm(self, v: np.ndarray) -> ca.DM:
        return ca.DM(self.sparsity, self.values(v))

    def scipy(self, v: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((self.values(v), (self.rows, self.cols)), shape=self.shape)


class StructuredDerivatives:
    """Gradient, constraint Jacobian and Gauss-Newton Hessian of a :class:`ShootingProblem`."""

    def __init__(self, pb: ShootingGrid, *, second_order: bool = False) -> None:
        self.pb = pb
        self.second_order = bool(second_order)
        nx, nth = pb.nx, len(pb.space.names)
        self.nz = nx + nth
        b, T = pb.space.embed()
        x = ca.SX.sym("x", nx)
        U = ca.SX.sym("U", pb.F.size1_in(1), pb.M)
        D = ca.SX.sym("D", pb.F.size1_in(2), pb.F.size2_in(2))
        th = ca.SX.sym("th", nth)
        p = ca.DM(b) + ca.mtimes(ca.DM(T), th) if nth else ca.DM(b)
        xe, Y = pb.F(x, U, D, p)
        z = ca.vertcat(x, th)
        # dense Jacobians: the numpy side wants them dense anyway, and dense outputs can
        # be written straight into numpy buffers (_buffers)
        jf = ca.Function("interval_jac", [x, U, D, th],
                         [ca.densify(xe), ca.densify(Y), ca.densify(ca.jacobian(xe, z)),
                          ca.densify(ca.jacobian(ca.vec(Y), z))])
        N = pb.n_int
        self.jchunks = _chunked(jf, N, pb.threads)
        self.hchunks = None
        if self.second_order:
            # the curvature Gauss-Newton leaves out, per interval: that of the end state
            # weighted by the continuity multipliers and of the outputs weighted by the
            # residuals' loss gradient, d2(lam^T x_end + sum(c .* Y))/dz2 (nz, nz)
            lam = ca.SX.sym("lam", nx)
            cY = ca.SX.sym("cY", Y.shape[0], Y.shape[1])
            H, _ = ca.hessian(ca.dot(lam, xe) + ca.dot(ca.vec(cY), ca.vec(Y)), z)
            hf = ca.Function("interval_hess", [x, U, D, th, lam, cY], [ca.densify(H)])
            self.hchunks = _chunked(hf, N, pb.threads)
        self._buffers()
        self.n_s = nx * N
        self.n_th = nth
        self.i_d = self.n_s + nth if pb.free_delay else None
        self._w: np.ndarray | None = None
        self._build_patterns()

    def _buffers(self) -> None:
        """Evaluate the mapped Jacobian in place: numpy arrays bound to CasADi buffers.

        ``Function.buffer`` reads its inputs from and writes its outputs to memory the
        caller owns (column-major), so an iterate costs no conversion to and from
        ``casadi.DM``: those conversions took a third of the fit's time.  A mapped
        function's inputs and outputs are its intervals' side by side, so each chunk of
        intervals (:func:`_chunked`) reads and writes one contiguous slice of the same
        arrays.  The fixed inputs (commands, driven states) are written once.
        """
        jf, N = self.jchunks[0][2], self.pb.n_int
        per_in = [jf.nnz_in(i) // (self.jchunks[0][1] - self.jchunks[0][0]) for i in range(jf.n_in())]
        per_out = [jf.nnz_out(j) // (self.jchunks[0][1] - self.jchunks[0][0]) for j in range(jf.n_out())]
        self._in = [np.zeros(k * N) for k in per_in]
        self._out = [np.zeros(k * N) for k in per_out]
        pb = self.pb
        self._in[1][:] = np.asarray(pb.U, float).ravel(order="F")
        self._in[2][:] = np.asarray(pb.D, float).ravel(order="F")
        self._evals = []
        for a, b, fm in self.jchunks:
            buf, ev = fm.buffer()
            for i, (arr, k) in enumerate(zip(self._in, per_in)):
                buf.set_arg(i, memoryview(arr[a * k:b * k]))
            for j, (arr, k) in enumerate(zip(self._out, per_out)):
                buf.set_res(j, memoryview(arr[a * k:b * k]))
            self._evals.append((buf, ev))  # the buffer must live as long as its evaluation

    def _evaluate(self, w: np.ndarray) -> list[np.ndarray]:
        """The mapped Jacobian's outputs at ``w``, each flat in column-major order:
        xend (nx, N), Y (n_out, N * Mn), JX (nx, N * nz), JY (n_out * Mn, N * nz)."""
        pb = self.pb
        N = pb.n_int
        th_s = w[self.n_s:self.n_s + self.n_th]
        # node states in physical units, column-major (nx, N): w's own order, unscaled
        self._in[0][:] = w[:self.n_s] * np.tile(pb.x_scale, N)
        if th_s.size:
            self._in[3][:] = np.tile(th_s, N)
        for _, ev in self._evals:
            ev()
        return self._out

    # -- patterns ----------------------------------------------------------------------------
    def _z_index(self) -> np.ndarray:
        """Global w index of each interval's z = (x_n, theta): shape (N, nz)."""
        pb, nx = self.pb, self.pb.nx
        xi = np.arange(pb.n_int)[:, None] * nx + np.arange(nx)[None, :]
        ti = np.broadcast_to(self.n_s + np.arange(self.n_th), (pb.n_int, self.n_th))
        return np.hstack([xi, ti])

    def _build_patterns(self) -> None:
        pb, nx, nz = self.pb, self.pb.nx, self.nz
        n_w = pb.n_w
        zi = self._z_index()
        self.zi = zi
        # Hessian: diagonal blocks (N, nz, nz), couplings to the next interval (N-1, nz, nz)
        r_d = np.repeat(zi[:, :, None], nz, axis=2)
        c_d = np.repeat(zi[:, None, :], nz, axis=1)
        r_c = np.repeat(zi[:-1, :, None], nz, axis=2)
        c_c = np.repeat(zi[1:, None, :], nz, axis=1)
        rows = [r_d.ravel(), r_c.ravel(), c_c.ravel()]
        cols = [c_d.ravel(), c_c.ravel(), r_c.ravel()]
        if self.i_d is not None:  # the delay's row and column
            rows += [zi.ravel(), np.full(zi.size, self.i_d), [self.i_d]]
            cols += [np.full(zi.size, self.i_d), zi.ravel(), [self.i_d]]
        rows_a, cols_a = np.concatenate(rows), np.concatenate(cols)
        self._h_upper = rows_a <= cols_a
        self.h_pattern = _Pattern(rows_a[self._h_upper], cols_a[self._h_upper], (n_w, n_w))
        # constraint Jacobian: continuity rows, then the extra (linear) rows
        cont = pb.cont
        nc = cont.size
        rj = np.arange(nc * nx).reshape(nc, nx)
        r1 = np.repeat(rj[:, :, None], nz, axis=2).ravel()
        c1 = np.repeat(zi[cont][:, None, :], nx, axis=1).ravel()
        r2 = rj.ravel()
        c2 = ((cont + 1)[:, None] * nx + np.arange(nx)[None, :]).ravel()
        n_extra = pb.lbg.size - nc * nx
        g_lin = self._extra_rows()
        r3 = nc * nx + np.repeat(np.arange(n_extra), self.n_th)
        c3 = np.tile(self.n_s + np.arange(self.n_th), n_extra)
        self._g_lin = g_lin
        self.j_pattern = _Pattern(np.concatenate([r1, r2, r3]), np.concatenate([c1, c2, c3]), (pb.lbg.size, n_w))

    def _extra_rows(self) -> np.ndarray:
        """Coefficients (n_extra, n_th) of the linear parameter constraints, and their constants."""
        pb = self.pb
        b, T = pb.space.embed()
        rows, const = [], []
        names = pb.space.names
        L, lf = PARAM_NAMES.index("wheelbase_m"), PARAM_NAMES.index("cog_to_front_axle_m")
        mus, muc = PARAM_NAMES.index("lugre_mu_s"), PARAM_NAMES.index("lugre_mu_c")
        if "cog_to_front_axle_m" in names or "wheelbase_m" in names:
            rows.append(T[L] - T[lf])
            const.append(b[L] - b[lf])
        if "lugre_mu_s" in names or "lugre_mu_c" in names:
            rows.append(T[mus] - T[muc])
            const.append(b[mus] - b[muc])
        self._g_const = np.array(const)
        return np.array(rows).reshape(len(rows), self.n_th)

    # -- evaluation --------------------------------------------------------------------------
    def _point(self, w: np.ndarray) -> None:
        w = np.asarray(w, float).reshape(-1)
        if self._w is not None and np.array_equal(w, self._w):
            return
        pb = self.pb
        S, theta, d = pb.split(w)
        xe, Y, JX, JY = self._evaluate(w)
        N, nx, nz = pb.n_int, pb.nx, self.nz
        n_out = len(pb.channel_names)
        Mn = pb.steps_per_int
        # views of the column-major buffers (no copies): element (row, n * nz + k) of JX
        # sits at row + nx (n nz + k), so the C-order (N, nz, nx) view is JX[n] transposed;
        # JY's rows are vec(Y) = o + n_out m of the interval's (n_out, Mn) outputs
        self.xend = xe.reshape(nx, N, order="F")
        self.Y = Y.reshape(n_out, N * Mn, order="F")
        self.JX = JX.reshape(N, nz, nx).transpose(0, 2, 1)
        JY = JY.reshape(N, nz, Mn, n_out).transpose(0, 2, 3, 1)
        # node variables are scaled: d/dS = d/dx * x_scale
        self.JX[:, :, :nx] *= pb.x_scale[None, None, :]
        JY[..., :nx] *= pb.x_scale[None, None, None, :]
        self.JY = JY
        self.S, self.theta, self.delay = S, theta, d
        self._w = w.copy()
        self._residual_terms(w)

    def _residual_terms(self, w: np.ndarray) -> None:
        pb = self.pb
        k = pb.huber_k
        dd = float(w[self.i_d]) if self.i_d is not None else 0.0
        self.terms = []
        obj = 0.0
        for c in pb.chan:
            y = self.Y[c.row]
            A = c.A - (dd * DELAY_SCALE_S / pb.h) * c.B if self.i_d is not None else c.A
            pred = A @ y
            r = (pred - c.y) / c.sigma
            if k is None:
                rho, d1, d2 = 0.5 * r * r, r, np.ones_like(r)
            else:
                s = np.sqrt(1 + (r / k) ** 2)
                # IRLS weight rho'(r)/r rather than rho''(r): the latter vanishes for large
                # residuals while the gradient stays at k, which makes steps explode far
                # from the optimum; both are 1 for small residuals
                rho, d1, d2 = k * k * (s - 1), r / s, 1.0 / s
            obj += float(np.sum(rho))
            gd = -(DELAY_SCALE_S / pb.h) * (c.B @ y) if self.i_d is not None else None
            self.terms.append((c, sp.csr_matrix(A), d1 / c.sigma, d2 / c.sigma ** 2, gd))
        th = self.theta
        for name, (mean, std) in pb.priors.items():
            j = pb.space.names.index(name)
            obj += 0.5 * ((th[j] - mean) / std) ** 2
        self.obj = obj

    def objective(self, w: np.ndarray) -> float:
        self._point(w)
        return self.obj * self.pb.obj_scale

    def gradient(self, w: np.ndarray) -> np.ndarray:
        self._point(w)
        pb = self.pb
        N, Mn = pb.n_int, pb.steps_per_int
        gz = np.zeros((N, self.nz))
        g = np.zeros(pb.n_w)
        for c, A, v, _, gd in self.terms:
            u = (A.T @ v).reshape(N, Mn)
            gz += np.einsum("nk,nkz->nz", u, self.JY[:, :, c.row, :])
            if gd is not None:
                g[self.i_d] += float(v @ gd)
        np.add.at(g, self.zi[:, :pb.nx].ravel(), gz[:, :pb.nx].ravel())
        g[self.n_s:self.n_s + self.n_th] += gz[:, pb.nx:].sum(axis=0)
        scale = pb.space.scale
        for name, (mean, std) in pb.priors.items():
            j = pb.space.names.index(name)
            g[self.n_s + j] += (self.theta[j] - mean) / std ** 2 * scale[j]
        return g * pb.obj_scale

    def constraints(self, w: np.ndarray) -> np.ndarray:
        self._point(w)
        pb = self.pb
        cont = pb.cont
        gc = ((self.xend[:, cont] - self.S[:, cont + 1]) / pb.x_scale[:, None]).T.ravel()
        th_s = np.asarray(w[self.n_s:self.n_s + self.n_th])
        extra = self._g_lin @ th_s + self._g_const if self._g_lin.size else np.empty(0)
        return np.concatenate([gc, extra])

    def jacobian_values(self, w: np.ndarray) -> np.ndarray:
        self._point(w)
        pb = self.pb
        cont = pb.cont
        J1 = self.JX[cont] / pb.x_scale[None, :, None]
        v2 = -np.ones(cont.size * pb.nx)
        return np.concatenate([J1.ravel(), v2, self._g_lin.ravel()])

    def _gn_blocks(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """The Gauss-Newton Hessian's blocks (objective unscaled): per interval (N, nz, nz),
        couplings (N-1, nz, nz), delay column (N, nz) and the delay's own entry."""
        self._point(w)
        pb = self.pb
        N, Mn, nz = pb.n_int, pb.steps_per_int, self.nz
        Hd = np.zeros((N, nz, nz))
        Hc = np.zeros((max(N - 1, 0), nz, nz))
        hzd = np.zeros((N, nz))
        hdd = 0.0
        for c, A, _, om, gd in self.terms:
            # one channel's sensitivities, contiguous: JY is a transposed view of CasADi's
            # buffer, and every product below runs 3x faster on a contiguous copy
            J = np.ascontiguousarray(self.JY[:, :, c.row, :])
            diag, coupling = interval_gram(A, om, J)
            Hd += diag
            if N > 1:
                Hc += coupling
            if gd is not None:
                u = (A.T @ (om * gd)).reshape(N, Mn)
                hzd += np.einsum("nk,nkz->nz", u, J)
                hdd += float(om @ (gd * gd))
        scale = pb.space.scale
        nx = pb.nx
        for name, (_, std) in pb.priors.items():  # the prior's curvature sits in the parameter block once
            j = pb.space.names.index(name)
            Hd[0, nx + j, nx + j] += (scale[j] / std) ** 2
        return Hd, Hc, hzd, hdd

    def _assemble(self, Hd: np.ndarray, Hc: np.ndarray, hzd: np.ndarray, hdd: float) -> np.ndarray:
        parts = [Hd.ravel(), Hc.ravel(), Hc.ravel()]  # the coupling block and its transpose
        if self.i_d is not None:
            parts += [hzd.ravel(), hzd.ravel(), [hdd]]
        return np.concatenate(parts)[self._h_upper]

    def hessian_values(self, w: np.ndarray) -> np.ndarray:
        """Gauss-Newton Hessian of the (scaled) objective, every entry of the full pattern."""
        return self._assemble(*self._gn_blocks(w)) * self.pb.obj_scale

    def lagrangian_hessian_values(self, w: np.ndarray, obj_factor: float, lam_g: np.ndarray) -> np.ndarray:
        """The Hessian of IPOPT's Lagrangian ``obj_factor f + lam_g^T g``, every entry of the pattern.

        Gauss-Newton alone (``obj_factor`` times :meth:`hessian_values`) unless the
        derivatives were built with ``second_order``: then the curvature of the interval
        end states (weighted by the continuity multipliers ``lam_g``) and of the outputs
        (weighted by the loss gradient of their residuals) is added per interval.  The
        residual weights of the first-order part stay the IRLS ones, so only the model's
        nonlinearity enters beyond Gauss-Newton.
        """
        Hd, Hc, hzd, hdd = self._gn_blocks(w)
        if self.hchunks is None:
            return self._assemble(Hd, Hc, hzd, hdd) * (obj_factor * self.pb.obj_scale)
        pb = self.pb
        N, Mn, nx, nz = pb.n_int, pb.steps_per_int, pb.nx, self.nz
        f = obj_factor * pb.obj_scale
        Hd *= f
        Hc *= f
        hzd *= f
        hdd *= f
        cY = np.zeros((len(pb.channel_names), N * Mn))
        for c, A, v, _, gd in self.terms:
            cY[c.row] = f * (A.T @ v)
            if gd is not None:  # the delay's interpolation moves with the outputs, too
                u = (-(DELAY_SCALE_S / pb.h) * f * (c.B.T @ v)).reshape(N, Mn)
                hzd += np.einsum("nk,nkz->nz", u, self.JY[:, :, c.row, :])
        lam = np.zeros((nx, N))
        n_c = pb.cont.size
        lam[:, pb.cont] = (np.asarray(lam_g, float).reshape(-1)[:n_c * nx].reshape(n_c, nx) / pb.x_scale).T
        X = self.S
        th_s = np.asarray(w[self.n_s:self.n_s + self.n_th], float)
        U, D = np.asarray(pb.U), np.asarray(pb.D)
        nu_cols, nd_cols = U.shape[1] // N, D.shape[1] // N
        H2 = np.hstack([np.asarray(fm(X[:, a:b], U[:, a * nu_cols:b * nu_cols], D[:, a * nd_cols:b * nd_cols], th_s,
                                      lam[:, a:b], cY[:, a * Mn:b * Mn]))
                        for a, b, fm in self.hchunks])
        H2 = H2.reshape(nz, N, nz).transpose(1, 0, 2)
        sc = np.concatenate([pb.x_scale, np.ones(self.n_th)])  # node variables are scaled
        Hd += H2 * sc[None, :, None] * sc[None, None, :]
        return self._assemble(Hd, Hc, hzd, hdd)

    def hessian(self, w: np.ndarray) -> sp.csc_matrix:
        """The upper triangle of the Gauss-Newton Hessian as a scipy sparse matrix."""
        return self.h_pattern.scipy(self.hessian_values(w))

    def jacobian(self, w: np.ndarray) -> sp.csc_matrix:
        """The constraint Jacobian as a scipy sparse matrix."""
        return self.j_pattern.scipy(self.jacobian_values(w))


#: Intervals per call of a mapped interval function.  CasADi keeps every output's
#: pattern explicitly, a row index per entry even when dense: mapped over all 3582
#: intervals of the vehicle stage on logs/, the outputs' Jacobian alone took 88 MB and
#: the map 0.45 s to build, for every problem of the fit; chunks of this many intervals
#: take 6 MB and a few milliseconds, at the same cost per iterate.
MAP_CHUNK_INTERVALS = 256


def _chunked(fn: ca.Function, n: int, threads: int) -> list[tuple[int, int, ca.Function]]:
    """``fn`` mapped over ``n`` intervals in chunks: ``(first, end, mapped function)``
    per chunk (the full chunks share one function, the last may be shorter)."""
    def mapped(k: int) -> ca.Function:
        return fn.map(k, "thread", threads) if threads > 1 else fn.map(k)

    k = min(MAP_CHUNK_INTERVALS, n)
    full = mapped(k)
    rest = mapped(n % k) if n % k else None
    return [(a, min(a + k, n), full if a + k <= n else rest) for a in range(0, n, k)]


def interval_gram(A: sp.spmatrix, om: np.ndarray, J: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """``J^T A^T diag(om) A J`` of one channel, by shooting interval, without forming it.

    ``A`` (n, N * Mn) interpolates the outputs at the integration steps linearly to the
    samples, so each row touches two neighbouring steps and ``A^T diag(om) A`` is
    tridiagonal.  ``J`` (N, Mn, q) holds the outputs' sensitivities at every step.

    Returns
    -------
    diag : ndarray, shape (N, q, q)
        Each interval's own block.
    coupling : ndarray, shape (N - 1, q, q), or None for one interval
        The block between interval n's last step and interval n + 1's first.
    """
    N, Mn = J.shape[:2]
    J = np.ascontiguousarray(J)  # a strided view (one channel of all outputs) costs 3x below
    W = (A.T @ sp.diags(om) @ A).tocsr()
    d0 = W.diagonal().reshape(N, Mn)
    d1 = np.concatenate([W.diagonal(1), [0.0]]).reshape(N, Mn)
    WJ = d0[..., None] * J
    WJ[:, :-1] += d1[:, :-1, None] * J[:, 1:]
    WJ[:, 1:] += d1[:, :-1, None] * J[:, :-1]
    diag = np.matmul(J.transpose(0, 2, 1), WJ)
    coupling = None
    if N > 1:
        last = J[:-1, -1, :] * d1[:-1, -1][:, None]
        coupling = last[:, :, None] * J[1:, 0, None, :]
    return diag, coupling


class _Fn(ca.Callback):
    """A casadi.Callback around a Python function of numpy arrays."""

    def __init__(self, name: str, n_in: list[tuple[str, ca.Sparsity]], n_out: list[tuple[str, ca.Sparsity]], fn) -> None:
        ca.Callback.__init__(self)
        self._in, self._out, self._fn = n_in, n_out, fn
        #: The first exception the function raised (CasADi catches it and IPOPT ends the
        #: solve with NonIpopt_Exception_Thrown): the solver raises it after the solve.
        self.failure: BaseException | None = None
        self.construct(name, {})

    def get_n_in(self) -> int:
        return len(self._in)

    def get_n_out(self) -> int:
        return len(self._out)

    def get_name_in(self, i: int) -> str:
        return self._in[i][0]

    def get_name_out(self, i: int) -> str:
        return self._out[i][0]

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return self._in[i][1]

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return self._out[i][1]

    def eval(self, arg: list[Any]) -> list[Any]:
        try:
            return [ca.DM(v) if not isinstance(v, ca.DM) else v for v in self._fn(np.asarray(arg[0]).reshape(-1), arg)]
        except BaseException as exc:
            if self.failure is None:
                self.failure = exc
            raise


def callbacks(sd: StructuredDerivatives) -> dict[str, ca.Callback]:
    """``grad_f``, ``jac_g`` and ``hess_lag`` for ``nlpsol`` (keep the returned objects alive)."""
    pb = sd.pb
    n_w, n_g = pb.n_w, pb.lbg.size
    dense = ca.Sparsity.dense
    xin = [("x", dense(n_w, 1)), ("p", ca.Sparsity(0, 0))]

    def grad_f(w, _):
        return [sd.objective(w), sd.gradient(w)]

    def jac_g(w, _):
        return [sd.constraints(w), sd.j_pattern.dm(sd.jacobian_values(w))]

    def hess(w, arg):
        return [sd.h_pattern.dm(sd.lagrangian_hessian_values(w, float(arg[2]), np.asarray(arg[3])))]

    return {
        "grad_f": _Fn("gn_grad_f", xin, [("f", dense(1, 1)), ("grad_f_x", dense(n_w, 1))], grad_f),
        "jac_g": _Fn("gn_jac_g", xin, [("g", dense(n_g, 1)), ("jac_g_x", sd.j_pattern.sparsity)], jac_g),
        "hess_lag": _Fn("gn_hess_lag", xin + [("lam_f", dense(1, 1)), ("lam_g", dense(n_g, 1))],
                        [("triu_hess_gamma_x_x", sd.h_pattern.sparsity)], hess),
    }
