"""Parameter covariance, correlation and identifiability at a multiple-shooting optimum.

Covariance: the Gauss-Newton information of the weighted residuals, ``H = J^T W J``
(:class:`gtrac_id.ident.gauss_newton.StructuredDerivatives`), constrained by the
linearised continuity conditions ``A dw = 0``: the parameter block of the inverse of the
KKT matrix ``[[H, A^T], [A, 0]]`` is the covariance of the estimate with every node
state (each segment's free initial state among them) eliminated, exactly as a
single-shooting sensitivity analysis would give it, without its ill-conditioning.  It
is scaled by the residual variance ``s^2 = sum(r^2) / (n - p)`` of the standardised
residuals (``s`` is 1 when the noise levels were estimated right; a larger ``s`` means the
model or the noise model misses something, and the covariance grows with it).  A
model that misses something also leaves its residuals correlated in time, which that
scaling cannot see: by default (``robust``) the covariance reported is the larger of it
and a sandwich estimate with a Newey-West lag window (:func:`robust_information`).  Priors
enter ``H`` as information.  Parameters at an active bound are conditioned on (std 0
is not claimed: they are reported with the bound as their value and no std).

A channel whose noise is below half a bit (:func:`gtrac_id.ident.experiments.undithered`,
e.g. the noise-free DriveSpeedRatio in 1e-5 steps) does not carry white noise but its
rounding error, uniform within one bit and the same for as long as the signal stays
within that bit: such a channel's part of the covariance is that error propagated,
``dtheta = -F^-1 sum_i J~_i w_i e_i`` with one ``e`` per hold (:func:`_sample_parts`),
and ``s^2`` is the residual variance of the other channels.

Identifiability: the eigen-decomposition of the covariance of the *relative*
parameters (``dtheta / |theta|``), i.e. the singular value decomposition of the scaled
sensitivity matrix (``sigma_k = 1 / sqrt(lambda_k)``).  A direction whose relative
standard deviation exceeds the threshold is a combination of parameters the data
cannot separate; it is named by its largest components, and the parameter that
dominates it is held at its prior (greedily, one at a time, re-examining the rest
conditioned on it) until every remaining direction is determined.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Sequence

import casadi as ca
import numpy as np
import scipy.sparse as sp

from gtrac_id.ident.experiments import cell_mean_weights
from gtrac_id.ident.gauss_newton import interval_gram
from gtrac_id.model.powertrain import ENGINE_REFERENCE_TORQUE_NM

if TYPE_CHECKING:  # pragma: no cover
    from gtrac_id.ident.shooting import ShootingProblem

__all__ = ["Covariance", "Identifiability", "covariance", "correlation", "identifiability", "information",
           "robust_information", "torque_input_variance"]


@dataclass
class Covariance:
    """Covariance of the free parameters (physical units) at an optimum.

    Attributes
    ----------
    names : tuple of str
        Parameters, in the order of the matrix.
    matrix : ndarray, shape (n, n)
        Covariance, physical units, scaled by ``s2``.
    s2 : float
        Residual variance of the standardised residuals (1 when the noise is as estimated).
    dof : int
        Residuals (of the dithered channels) minus estimated quantities (parameters and
        free initial states).
    at_bound : tuple of str
        Parameters at an active bound (their rows and columns are zero).
    delay_std_s : float or None
        Standard deviation of the command delay, when it was estimated.
    """

    names: tuple[str, ...]
    matrix: np.ndarray
    s2: float
    dof: int
    at_bound: tuple[str, ...] = ()
    delay_std_s: float | None = None

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.matrix), 0.0))

    def widened(self, other: "Covariance") -> "Covariance":
        """This covariance, never smaller than ``other`` on the parameters both estimate:
        the larger of the two in the Loewner order on their common block (as the robust
        covariance takes the larger of the sandwich and Gauss-Newton)."""
        common = [n for n in self.names if n in other.names and n not in self.at_bound and n not in other.at_bound]
        if not common:
            return self
        i = [self.names.index(n) for n in common]
        j = [other.names.index(n) for n in common]
        diff = other.matrix[np.ix_(j, j)] - self.matrix[np.ix_(i, i)]
        mu, W = np.linalg.eigh(0.5 * (diff + diff.T))
        C = self.matrix.copy()
        C[np.ix_(i, i)] += (W * np.maximum(mu, 0.0)) @ W.T
        return Covariance(self.names, C, self.s2, self.dof, self.at_bound, self.delay_std_s)

    def restricted(self, names: Sequence[str]) -> "Covariance":
        """The marginal covariance of ``names`` (those of them estimated here), the
        others taken as nuisance parameters."""
        keep = [i for i, n in enumerate(self.names) if n in names]
        return Covariance(tuple(self.names[i] for i in keep), self.matrix[np.ix_(keep, keep)], self.s2, self.dof,
                          tuple(n for n in self.at_bound if n in names), self.delay_std_s)


def information(pb: "ShootingProblem", w: np.ndarray) -> np.ndarray:
    """Gauss-Newton information of the free parameters (and the delay), initial states eliminated.

    Forward sensitivities of every node state with respect to its segment's initial
    state and the parameters are propagated through the mapped interval Jacobians
    (``S_{n+1} = J_x S_n + J_theta``); the outputs' sensitivities, interpolated and
    weighted like the residuals, give each segment's information matrix, whose initial
    state block is eliminated (Schur complement), and the segments' parameter blocks add.

    Returns
    -------
    ndarray, shape (p, p)
        The information matrix in the scaled parameters (``theta / scale``, the delay in
        units of 10 ms), priors included.
    """
    return _information_parts(pb, w)[0].copy()


def _information_parts(pb: "ShootingProblem", w: np.ndarray):
    """:func:`information`, and what the robust covariance reuses at the same point:
    ``(F, derivatives, G (N, Mn, n_out, nx + n_th) output sensitivities, per-segment
    initial-state gains (n_seg, nx, n_th + nd), nd)``."""
    # the identifiability check and the covariance at the optimum ask for the same point
    # (3-4 s of a suite fit each): the last result is kept with the point it is for
    key = np.ascontiguousarray(w, float).tobytes()
    memo = getattr(pb, "_information_memo", None)
    if memo is not None and memo[0] == key:
        memo[1][1]._point(np.asarray(w, float))  # the derivatives back at this point (if moved since)
        return memo[1]
    sd = pb.structured_derivatives()
    sd._point(np.asarray(w, float))
    nx, N, Mn = pb.nx, pb.n_int, pb.steps_per_int
    n_th = len(pb.space.names)
    nz = nx + n_th
    nd = 1 if pb.free_delay else 0
    nq = nx + n_th + nd
    # node sensitivities, scaled node units: Sn (N, nx, nx + n_th)
    JX = sd.JX / pb.x_scale[None, :, None]
    Sn = np.zeros((N, nx, nx + n_th))
    for si, seg in enumerate(pb.segments):
        a = pb.seg_first[si]
        S = np.hstack([np.eye(nx), np.zeros((nx, n_th))])
        for n in range(a, a + seg.n_int):
            Sn[n] = S
            S = JX[n, :, :nx] @ S
            S[:, nx:] += JX[n, :, nx:]
    JY = sd.JY.reshape(N, Mn * sd.JY.shape[2], nz)
    G = np.matmul(JY[:, :, :nx], Sn)
    G[:, :, nx:] += JY[:, :, nx:]
    G = G.reshape(N, Mn, sd.JY.shape[2], nx + n_th)
    Fd = np.zeros((N, nq, nq))  # per interval (summed per segment below)
    Fc = np.zeros((max(N - 1, 0), nq, nq))
    for c, A, _, om, gd in sd.terms:
        J = G[:, :, c.row, :]
        # contiguous either way (interval_gram and the products below are 3x faster on it)
        J = np.concatenate([J, np.zeros(J.shape[:2] + (1,))], axis=2) if nd else np.ascontiguousarray(J)
        diag, coupling = interval_gram(A, om, J)
        Fd += diag
        if N > 1:
            Fc += coupling
        if nd:
            u = (A.T @ (om * gd)).reshape(N, Mn)
            cross = np.einsum("nk,nkz->nz", u, J[:, :, :nq - 1])
            Fd[:, :nq - 1, -1] += cross
            Fd[:, -1, :nq - 1] += cross
            Fd[0, -1, -1] += float(om @ (gd * gd))
    F = np.zeros((n_th + nd, n_th + nd))
    gains = np.zeros((len(pb.segments), nx, n_th + nd))
    for si, seg in enumerate(pb.segments):
        a, b = pb.seg_first[si], pb.seg_first[si] + seg.n_int
        Fs = Fd[a:b].sum(axis=0)
        if b - a > 1:
            C = Fc[a:b - 1].sum(axis=0)
            Fs += C + C.T
        Fsch, gains[si] = _schur(Fs[:nx, :nx], Fs[:nx, nx:], Fs[nx:, nx:])
        F += Fsch
    scale = pb.space.scale
    for name, (_, std) in pb.priors.items():
        j = pb.space.names.index(name)
        F[j, j] += (scale[j] / std) ** 2
    out = (0.5 * (F + F.T), sd, G, gains, nd)
    pb._information_memo = (key, out)
    return out


def _schur(Fxx: np.ndarray, Fxq: np.ndarray, Fqq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``Fqq - Fxq^T Fxx^+ Fxq``: the initial state eliminated; and the gain ``Fxx^+ Fxq``.

    Equilibrated first (positions carry far more information than a yaw rate), so that
    only a truly unobservable state direction is dropped, not a well-measured one.  The
    gain ``K`` is what the initial state's estimate moves by per unit of each parameter,
    so that ``J_theta - J_x K`` is a residual's sensitivity with the state re-estimated.
    """
    if not (np.all(np.isfinite(Fxx)) and np.all(np.isfinite(Fxq)) and np.all(np.isfinite(Fqq))):
        # a diverged trajectory (far from an optimum) carries no information
        return np.zeros_like(Fqq), np.zeros_like(Fxq)
    d = np.sqrt(np.maximum(np.diag(Fxx), 0.0))
    d = np.where(d > 0, 1.0 / np.where(d > 0, d, 1.0), 0.0)
    A = Fxx * np.outer(d, d)
    B = Fxq * d[:, None]
    lam, V = np.linalg.eigh(A)
    ok = lam > 1e-13 * max(float(lam.max()), 1e-300)
    VB = V[:, ok].T @ B
    gain = d[:, None] * (V[:, ok] @ (VB / lam[ok, None]))
    return Fqq - VB.T @ (VB / lam[ok, None]), gain


#: Length of the blocks the robust covariance sums the residuals' scores over, s.
ROBUST_BLOCK_S = 0.5
#: The robust covariance's shortest lag window (Bartlett), s.
ROBUST_MIN_WINDOW_S = 5.0


def robust_information(pb: "ShootingProblem", w: np.ndarray, *, block_s: float | None = None,
                       min_window_s: float | None = None) -> np.ndarray:
    """The variance of the objective's gradient, estimated from the residuals themselves.

    The "meat" of the sandwich covariance ``F^-1 M F^-1`` (Huber-White with a Newey-West
    lag window): each residual's score (its weighted residual times its sensitivity to
    the parameters, the initial state re-estimated) is summed over blocks of
    ``block_s`` seconds (default :data:`ROBUST_BLOCK_S`) of each segment, over every channel at once, and ``M`` is the sum
    of the blocks' outer products plus their cross products up to ``L`` blocks apart,
    weighted ``1 - l / (L + 1)`` (Bartlett; positive semi-definite).  ``L`` follows
    Newey and West's rule ``4 (n / 100)^(2/9)`` on the number of blocks, and spans at
    least ``min_window_s`` (default :data:`ROBUST_MIN_WINDOW_S`).  For white residuals at their estimated noise ``M`` is about
    ``F``; a model that misses something leaves residuals correlated in time and across
    channels, and ``M`` grows with the information they falsely seem to carry.

    Undithered channels (:attr:`gtrac_id.ident.experiments.Channel.quantum`) are not
    estimated from their residuals (a fit absorbs most of a rounding error that holds
    for seconds): their part is the quantisation variance ``Q`` of :func:`covariance`.

    Returns
    -------
    ndarray, shape (p, p)
        In the scaled parameters, like :func:`information` (priors included as information).
    """
    _, sd, G, gains, nd = _information_parts(pb, w)
    parts = _sample_parts(pb, sd, G, gains, nd, block_s)
    return _robust_meat(pb, parts, min_window_s) + parts.Q


@dataclass
class _SampleParts:
    """Per-sample sums of one pass over the residuals (scaled parameters, delay last).

    ``S`` (n_blocks, q) or None: the dithered residuals' scores summed per block; ``blk_seg``
    (n_blocks,): each block's segment; ``per_block``: integration steps per block;
    ``F_u`` (q, q): the undithered channels' share of the information; ``Q`` (q, q): the
    variance their rounding errors give the gradient; ``n_d``: the number of dithered
    residuals.
    """

    S: np.ndarray | None
    blk_seg: np.ndarray
    per_block: int
    F_u: np.ndarray
    Q: np.ndarray
    n_d: int


def _sample_parts(pb: "ShootingProblem", sd, G: np.ndarray, gains: np.ndarray, nd: int,
                  block_s: float | None, *, scores: bool = True) -> _SampleParts:
    """Each sample's sensitivity (initial state re-estimated), then the sums of :class:`_SampleParts`
    (without ``scores`` the block scores ``S``, which only the robust covariance needs, are None).

    An undithered sample's error is its rounding error, uniform within one bit ``q``
    and the same for every sample of a *hold* (consecutive samples of a segment with the
    same quantised value): a hold ``R`` adds ``(q^2 / 12) g_R g_R^T`` to ``Q``, with
    ``g_R`` the sum over it of ``J~_i w_i`` (the gradient's change per unit error).
    """
    block_s = ROBUST_BLOCK_S if block_s is None else float(block_s)
    nx, N, Mn = pb.nx, pb.n_int, pb.steps_per_int
    nq = gains.shape[2]
    n_out = G.shape[2]
    Jflat = G.reshape(N * Mn, n_out, -1)
    # every integration step -> its segment and its block (blocks numbered per segment)
    seg_of_int = np.zeros(N, dtype=int)
    for si, seg in enumerate(pb.segments):
        seg_of_int[pb.seg_first[si]:pb.seg_first[si] + seg.n_int] = si
    seg_of_step = np.repeat(seg_of_int, Mn)
    local = np.arange(N * Mn) - pb.seg_first[seg_of_step] * Mn
    per_block = max(1, int(round(block_s / pb.h)))
    blk_local = local // per_block
    n_blk_seg = np.array([int(np.ceil(s.n_int * Mn / per_block)) for s in pb.segments])
    blk_first = np.concatenate([[0], np.cumsum(n_blk_seg)[:-1]])
    blk_of_step = blk_first[seg_of_step] + blk_local
    n_blocks = int(n_blk_seg.sum())
    S = np.zeros((n_blocks, nq)) if scores else None
    F_u = np.zeros((nq, nq))
    Q = np.zeros((nq, nq))
    n_d = 0
    for c, A, g1, om, gd in sd.terms:
        J = A @ Jflat[:, c.row, :]  # (n, nx + n_th): each sample's output sensitivity
        if nd:
            J = np.hstack([J, gd[:, None]])
        step = A.indices[A.indptr[:-1]]  # each sample's step (its first interpolation column)
        seg = seg_of_step[step]
        Jt = J[:, nx:] - np.einsum("ni,nij->nj", J[:, :nx], gains[seg])
        q = c.quantum
        und = q > 0
        dith = ~und
        n_dith = int(dith.sum())
        n_d += n_dith
        if n_dith and S is not None:
            score = Jt[dith] * g1[dith, None]
            P = sp.csr_matrix((np.ones(n_dith), (blk_of_step[step[dith]], np.arange(n_dith))),
                              shape=(n_blocks, n_dith))
            S += P @ score
        if und.any():
            i = np.flatnonzero(und)
            a = Jt[i] * om[i, None]  # the gradient's change per unit of this sample's error
            F_u += Jt[i].T @ a
            raw = np.round(c.y[i] / q[i])
            new = np.concatenate([[True], (raw[1:] != raw[:-1]) | (seg[i][1:] != seg[i][:-1])
                                  | (np.diff(i) != 1)])
            run = np.cumsum(new) - 1
            g = np.zeros((int(run[-1]) + 1, nq))
            np.add.at(g, run, a)
            qr = q[i][new]
            Q += (g * (qr ** 2 / 12.0)[:, None]).T @ g
    blk_seg = np.repeat(np.arange(len(pb.segments)), n_blk_seg)
    return _SampleParts(S, blk_seg, per_block, 0.5 * (F_u + F_u.T), 0.5 * (Q + Q.T), n_d)


def _robust_meat(pb: "ShootingProblem", parts: _SampleParts, min_window_s: float | None) -> np.ndarray:
    """The Newey-West meat of the dithered residuals' block scores, priors included."""
    min_window_s = ROBUST_MIN_WINDOW_S if min_window_s is None else float(min_window_s)
    S, seg_of_blk, per_block = parts.S, parts.blk_seg, parts.per_block
    n_blocks = S.shape[0]
    M = S.T @ S
    L = max(int(np.ceil(4.0 * (n_blocks / 100.0) ** (2.0 / 9.0))), int(np.ceil(min_window_s / (per_block * pb.h))))
    for lag in range(1, min(L, n_blocks - 1) + 1):
        same = seg_of_blk[lag:] == seg_of_blk[:-lag]
        if not same.any():
            continue
        X = S[lag:][same].T @ S[:-lag][same]
        M += (1.0 - lag / (L + 1.0)) * (X + X.T)
    scale = pb.space.scale
    for name, (_, std) in pb.priors.items():
        j = pb.space.names.index(name)
        M[j, j] += (scale[j] / std) ** 2
    return 0.5 * (M + M.T)


def _torque_jacobians(pb: "ShootingProblem", sd) -> tuple[np.ndarray, np.ndarray]:
    """Each interval's sensitivities to its cells' measured torque (the fourth input):
    ``JXu`` (N, nx, M) of the end state (scaled node units) and ``JYu`` (N, Mn, n_out, M)
    of the compared outputs, at the derivatives' point."""
    nx, M, N = pb.nx, pb.M, pb.n_int
    x = ca.SX.sym("x", nx)
    U0 = ca.SX.sym("U0", pb.F.size1_in(1) - 1, M)
    ut = ca.SX.sym("ut", 1, M)
    D = ca.SX.sym("D", pb.F.size1_in(2), pb.F.size2_in(2))
    b, T = pb.space.embed()
    th = ca.SX.sym("th", len(pb.space.names))
    p = ca.DM(b) + ca.mtimes(ca.DM(T), th) if th.numel() else ca.DM(b)
    xe, Y = pb.F(x, ca.vertcat(U0, ut), D, p)
    jf = ca.Function("torque_jac", [x, U0, ut, D, th], [ca.densify(ca.jacobian(xe, ut)),
                                                          ca.densify(ca.jacobian(ca.vec(Y), ut))])
    fm = jf.map(N, "thread", pb.threads) if pb.threads > 1 else jf.map(N)
    S = sd.S  # node states, physical (nx, N)
    jx, jy = fm(S, ca.DM(pb.U[:-1]), ca.DM(pb.U[-1:]), ca.DM(pb.D), sd.theta / pb.space.scale if th.numel() else [])
    JXu = np.asarray(jx).reshape(nx, N, M, order="F").transpose(1, 0, 2) / pb.x_scale[None, :, None]
    n_out = len(pb.channel_names)
    JYu = np.asarray(jy).reshape(pb.steps_per_int, n_out, N, M, order="F").transpose(2, 0, 1, 3)
    return JXu, JYu


def torque_input_variance(pb: "ShootingProblem", w: np.ndarray) -> np.ndarray:
    """The variance the measured torque's errors give the objective's gradient (scaled
    parameters, delay last), for a problem whose fourth input is the bus's engine torque
    (``ModelOptions(torque_input=True)``); zeros otherwise.

    The torque read from EEC1 is no exact input: each sample carries its noise (the
    channel's, from its second differences, or a whole bit where that is smaller), and
    every grid cell's input is a mean of its samples' interpolant
    (:func:`gtrac_id.ident.experiments.cell_mean_weights`).  A sample's error moves each
    residual along the chain it feeds (the node states following the dynamics, each
    chain's initial state re-estimated), so it moves the gradient by
    ``b_j = sum_i a_i dr_i/dT_j``, found by one adjoint pass per chain; the variance is
    ``sum_j sigma_j^2 b_j b_j^T``, added beside the quantisation variance ``Q``.
    """
    F, sd, G, gains, nd = _information_parts(pb, w)
    nq = gains.shape[2]
    if pb.F.size1_in(1) <= pb.experiments[0].u.shape[1]:
        return np.zeros((nq, nq))
    nx, N, Mn, M = pb.nx, pb.n_int, pb.steps_per_int, pb.M
    n_out = G.shape[2]
    seg_of_int = np.zeros(N, dtype=int)
    for si, seg in enumerate(pb.segments):
        seg_of_int[pb.seg_first[si]:pb.seg_first[si] + seg.n_int] = si
    seg_of_step = np.repeat(seg_of_int, Mn)
    Jflat = G.reshape(N * Mn, n_out, -1)
    lam = np.zeros((N * Mn, n_out, nq))  # each step output's weight in the gradient's change
    for c, A, _, om, gd in sd.terms:
        J = A @ Jflat[:, c.row, :]
        if nd:
            J = np.hstack([J, gd[:, None]])
        step = A.indices[A.indptr[:-1]]
        Jt = J[:, nx:] - np.einsum("ni,nij->nj", J[:, :nx], gains[seg_of_step[step]])
        lam[:, c.row, :] += A.T @ (Jt * om[:, None])
    lam = lam.reshape(N, Mn, n_out, nq)
    JXu, JYu = _torque_jacobians(pb, sd)
    JXs = sd.JX[:, :, :nx] / pb.x_scale[None, :, None]
    JYx = sd.JY[..., :nx]
    Bc = np.zeros((N, M, nq))  # the gradient's change per unit of each cell's torque
    for si, seg in enumerate(pb.segments):
        mu = np.zeros((nx, nq))
        for n in range(pb.seg_first[si] + seg.n_int - 1, pb.seg_first[si] - 1, -1):
            Bc[n] = np.einsum("kom,koq->mq", JYu[n], lam[n]) + JXu[n].T @ mu
            mu = np.einsum("koi,koq->iq", JYx[n], lam[n]) + JXs[n].T @ mu
    Q = np.zeros((nq, nq))
    for si, seg in enumerate(pb.segments):
        e = pb.experiments[seg.exp]
        ch = e.channels.get("engine_torque_pct")
        if ch is None:
            continue
        cells = seg.k0 + np.arange(seg.n_int * M)
        W = cell_mean_weights(ch.t, e.t_grid[cells] + pb.delay_s, e.step_s)
        a = pb.seg_first[si]
        b = (W.T @ Bc[a:a + seg.n_int].reshape(-1, nq))  # (n_samples, nq)
        sigma_nm = ch.sigma * ENGINE_REFERENCE_TORQUE_NM / 100.0
        Q += sigma_nm ** 2 * (b.T @ b)
    return 0.5 * (Q + Q.T)


def covariance(pb: "ShootingProblem", w: np.ndarray, *, bound_tol: float = 1e-6, robust: bool = False) -> Covariance:
    """The parameter covariance of problem ``pb`` at ``w`` (see the module docstring).

    ``F^-1 (s^2 F_d + Q) F^-1``: the information ``F_d`` of the dithered channels scaled
    by their residual variance ``s^2``, and ``Q``, the variance the undithered channels'
    rounding errors give the gradient (uniform within one bit, the same over each hold
    of the quantised value: :func:`_sample_parts`); without undithered channels this is
    the Gauss-Newton ``s^2 F^-1``.  With ``robust`` the covariance is the larger (Loewner
    order) of it and the sandwich ``F^-1 (M + Q) F^-1`` with the Newey-West ``M`` of
    :func:`robust_information`: about the same for white residuals, larger where the
    residuals are correlated (a model that misses something), which the Gauss-Newton
    covariance would report as confident knowledge.
    """
    w = np.asarray(w, float)
    F, sd, G, gains, nd = _information_parts(pb, w)
    parts = _sample_parts(pb, sd, G, gains, nd, None, scores=robust)
    parts.Q = parts.Q + torque_input_variance(pb, w)
    names = pb.space.names
    n_s, n_th = pb.nx * pb.n_int, len(names)
    lo, hi = pb.space.bounds_scaled()
    th_s = w[n_s:n_s + n_th]
    at_bound = np.flatnonzero((th_s - lo <= bound_tol * np.maximum(1.0, np.abs(lo)))
                              | (hi - th_s <= bound_tol * np.maximum(1.0, np.abs(hi))))
    free = np.setdiff1d(np.arange(F.shape[0]), at_bound)  # a parameter at its bound is conditioned on
    if free.size:
        lam, V = np.linalg.eigh(np.nan_to_num(F[np.ix_(free, free)], nan=0.0, posinf=0.0, neginf=0.0))
        # an unidentifiable direction keeps an enormous (not an infinite) variance
        lam = np.maximum(lam, 1e-14 * max(float(lam.max()), 1e-300))
    # the residual variance of the dithered channels (an undithered channel's residual
    # is its rounding error, weighted as a whole bit: it says nothing about the noise)
    n_seg_states = pb.nx * len(pb.segments)
    res = pb.residuals(w)
    counted = [(res[c.name][0] / c.sigma)[c.quantum <= 0] if parts.n_d else res[c.name][0] / c.sigma for c in pb.chan]
    chi2 = sum(float(np.sum(r ** 2)) for r in counted)
    dof = max(1, (parts.n_d or pb.n_res) - F.shape[0] - n_seg_states)
    s2 = chi2 / dof
    scale = np.concatenate([pb.space.scale, [0.01] if pb.free_delay else []])
    C = np.zeros_like(F)
    if free.size:
        Qf = parts.Q[np.ix_(free, free)]
        # s^2 F_d + Q with F_d = F - F_u, F with its floored eigenvalues: an unidentifiable
        # direction keeps its enormous variance through the sandwich too
        if parts.Q.any():
            Fd = (V * lam) @ V.T - parts.F_u[np.ix_(free, free)]
            gn = _sandwich(V, lam, s2 * Fd + Qf)
        else:
            gn = s2 * _sandwich(V, lam, None)
        C[np.ix_(free, free)] = gn
        if robust:
            # the larger of the two (in the Loewner order): the sandwich where the residuals'
            # correlation says the data carry less than they seem to, never less than
            # Gauss-Newton (a lag-window estimate from one short log can come out below it:
            # the scores of an optimum sum to zero, and with few informative moments they
            # cancel within the window)
            M = _robust_meat(pb, parts, None)[np.ix_(free, free)] + Qf
            diff = _sandwich(V, lam, M) - gn
            mu, W = np.linalg.eigh(0.5 * (diff + diff.T))
            C[np.ix_(free, free)] = gn + (W * np.maximum(mu, 0.0)) @ W.T
    Cp = C * np.outer(scale, scale)
    delay_std = float(np.sqrt(max(Cp[-1, -1], 0.0))) if pb.free_delay else None
    Cp = Cp[:n_th, :n_th]
    return Covariance(tuple(names), Cp, float(s2), int(dof), tuple(names[j] for j in at_bound if j < n_th), delay_std)


def _sandwich(V: np.ndarray, lam: np.ndarray, A: np.ndarray | None) -> np.ndarray:
    """``F^-1 A F^-1`` for ``F = V diag(lam) V^T`` (``A`` None: ``F^-1``), positive semidefinite.

    Formed in ``F``'s eigenbasis, ``V (V^T A V / lam_i lam_j) V^T``: with a nearly
    singular ``F`` (an unidentifiable combination, variance 1e14 times the best) the
    products of the inverse in the parameters' own basis lose every digit to rounding
    and come out indefinite; in the eigenbasis each entry is divided exactly once.  The
    rounding left is clipped: a covariance has no negative eigenvalue.
    """
    inner = np.diag(1.0 / lam) if A is None else (V.T @ A @ V) / np.outer(lam, lam)
    mu, W = np.linalg.eigh(0.5 * (inner + inner.T))
    B = V @ W
    return (B * np.maximum(mu, 0.0)) @ B.T


def correlation(C: np.ndarray) -> np.ndarray:
    """Correlation matrix of a covariance matrix (0 rows and columns where the std is 0)."""
    s = np.sqrt(np.maximum(np.diag(C), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        R = C / np.outer(s, s)
    R[~np.isfinite(R)] = 0.0
    np.fill_diagonal(R, np.where(s > 0, 1.0, 0.0))
    return np.clip(R, -1.0, 1.0)


@dataclass
class Identifiability:
    """What the data determine.

    Attributes
    ----------
    names : tuple of str
        The parameters examined.
    singular_values : ndarray
        Singular values of the scaled sensitivity (relative parameters), largest first.
    directions : list of dict
        Poorly determined combinations: ``{"relative_std": float, "parameters": {name: component}}``.
    held : tuple of str
        Parameters to hold at their priors (the data cannot determine them).
    """

    names: tuple[str, ...]
    singular_values: np.ndarray
    directions: list[dict] = field(default_factory=list)
    held: tuple[str, ...] = ()

    def messages(self) -> list[str]:
        """One warning line per held parameter and unresolved combination."""
        out = []
        for d in self.directions:
            combo = " ".join(f"{v:+.2f} {k}" for k, v in d["parameters"].items())
            out.append(f"the logs cannot separate the combination [{combo}] (relative std {d['relative_std']:.3g})")
        for name in self.held:
            out.append(f"{name} is not identifiable from these logs: held at its prior")
        return out


#: When a direction involves several parameters about equally, the first of these found
#: in it is held (quantities a data sheet or an assumption usually gives), before the
#: parameters the tests are there to measure.
HOLD_PREFERENCE: tuple[str, ...] = (
    "tyre_friction_coeff", "driveline_efficiency", "front_drive_torque_share", "rolling_radius_m", "wheelbase_m",
    "antenna_x_m", "antenna_y_m", "engine_torque_scale", "engine_inertia_kgm2", "lugre_mu_s", "lugre_mu_c",
    "lugre_vs_mps", "lugre_sigma2_s_per_m", "lugre_sigma1_per_m", "lugre_sigma0_per_m",
)


def _relative(cov: Covariance, values: np.ndarray, scales: np.ndarray) -> np.ndarray:
    # relative to the value, but never to less than the parameter's typical magnitude: a
    # lever arm or a deadband near zero is not "unknown" because it is small
    ref = np.maximum(np.abs(values), scales)
    return cov.matrix / np.outer(ref, ref)


def identifiability(cov: Covariance, values: Sequence[float], scales: Sequence[float], *,
                    threshold: float = 0.2, component: float = 0.25) -> Identifiability:
    """Name the poorly determined combinations and choose the parameters to hold.

    Parameters
    ----------
    cov : Covariance
    values, scales : sequence of float
        Each parameter's value and typical magnitude; deviations are relative to the
        larger of the two.
    threshold : float
        Largest acceptable relative standard deviation of any parameter combination.
    component : float
        Components of a direction's unit vector above this are named.
    """
    names = list(cov.names)
    values = np.asarray(values, float)
    scales = np.asarray(scales, float)
    keep = [i for i, n in enumerate(names) if n not in cov.at_bound]
    Cr = _relative(cov, values, scales)[np.ix_(keep, keep)]
    if not np.all(np.isfinite(Cr)):
        # a trajectory that diverged (far from an optimum) says nothing either way: hold
        # nothing on its account; the check at the optimum decides
        return Identifiability(tuple(names[i] for i in keep), np.full(len(keep), np.nan))
    lam, V = np.linalg.eigh(Cr) if keep else (np.empty(0), np.empty((0, 0)))
    sv = np.sort(1.0 / np.sqrt(np.maximum(lam, 1e-300)))[::-1]
    directions = []
    for k in np.argsort(lam)[::-1]:
        if np.sqrt(max(lam[k], 0.0)) <= threshold:
            break
        v = V[:, k] * np.sign(V[np.argmax(np.abs(V[:, k])), k])
        comp = {names[keep[j]]: float(v[j]) for j in np.argsort(-np.abs(v)) if abs(v[j]) >= component}
        directions.append({"relative_std": float(np.sqrt(lam[k])), "parameters": comp})
    # Holding parameters conditions the rest on them: in the information (precision)
    # domain that is deleting their rows and columns, where the covariance's Schur
    # complement of a nearly singular problem overflows (entries of 1e150 and more, whose
    # products LAPACK cannot take).  The information is the inverse of the relative
    # covariance through its eigen-decomposition, each eigenvalue floored at 1e-16 of the
    # largest (an exactly determined direction has a finite, huge precision).
    info = (V / np.maximum(lam, max(float(lam.max(initial=0.0)) * 1e-16, 1e-300))) @ V.T
    info = 0.5 * (info + info.T)
    held: list[int] = []
    active = list(range(len(keep)))
    while active:
        sub = info[np.ix_(active, active)]
        mu_s, V_s = np.linalg.eigh(sub)
        k = int(np.argmin(mu_s))  # the least precise direction: the largest variance
        if mu_s[k] > 0 and 1.0 / np.sqrt(mu_s[k]) <= threshold:
            break
        comp = np.abs(V_s[:, k])
        # of the parameters that share the direction about equally, hold the one that is
        # usually taken from a data sheet or assumed (an efficiency rather than a mass)
        near = [active[i] for i in np.flatnonzero(comp >= 0.9 * comp.max())]
        pref = [j for j in near if names[keep[j]] in HOLD_PREFERENCE]
        j = min(pref, key=lambda j: HOLD_PREFERENCE.index(names[keep[j]])) if pref else active[int(np.argmax(comp))]
        held.append(j)
        active.remove(j)
    return Identifiability(tuple(names[i] for i in keep), sv, directions, tuple(names[keep[j]] for j in held))
