"""The multiple-shooting output-error NLP over the model's ``casadi.Function``.

Formulation (one NLP for many experiments; parameters shared, states per experiment):

- Each experiment contributes one or more **segments** (windows of its command grid),
  each a chain of shooting intervals of ``M`` grid cells.  The state at the start
  of every interval is a decision variable (scaled), initialised from the measurements
  (:meth:`gtrac_id.ident.experiments.Experiment.state_guess`); the first one of a
  segment is its free initial state.
- One **interval function** integrates :func:`gtrac_id.model.vehicle.model_function`
  (the same function the simulator uses) with classical RK4, ``n_sub`` steps per grid
  cell with the cell's input held, and returns the end state and the outputs at every step
  start.  It is an SX function of ``(x, U, p)``; ``casadi.Function.map`` applies it to all
  intervals at once, so the NLP's expression graph has a constant number of nodes and its
  set-up, derivatives and sparsity grow linearly with the number of samples.
- **Continuity**: the end state of an interval equals the start state of the next.
- **Residuals**: each measurement is compared with the model's output linearly
  interpolated to the sample's time (a sparse matrix per channel), divided by the
  channel's noise, through a pseudo-Huber loss ``k^2 (sqrt(1 + (r/k)^2) - 1)`` (quadratic
  below ``k`` standard deviations, linear above: outliers pull linearly, not
  quadratically).  Priors add ``((theta - mean)/std)^2 / 2``.
- An optional **command delay** ``d`` (one for all experiments): command ``k`` acts on
  ``[t_k + d, t_{k+1} + d)``.  With ``d`` free, the interpolation is linear in ``d``
  around the value the matrices were built for (valid within one integration step).
- **Parameters** are scaled by their default's magnitude and bounded by
  :data:`gtrac_id.model.params.PARAM_INFO`; IPOPT with the exact Hessian (or L-BFGS).
"""

from __future__ import annotations

import signal
import sys
import threading
import time
import weakref
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import casadi as ca
import numpy as np
import scipy.sparse as sp

from gtrac_id.errors import UsageError
from gtrac_id.ident.bristles import relax_hidden_states
from gtrac_id.ident.experiments import Experiment
from gtrac_id.ident.gauss_newton import StructuredDerivatives, callbacks
from gtrac_id.ident.state_layout import CHANNEL_OUTPUT, DELAY_SCALE_S, HIDDEN_STATES, STATE_SCALE, STEERING_STATES
from gtrac_id.model.params import PARAM_INFO, PARAM_NAMES, Params
from gtrac_id.model.vehicle import DEFAULT_OPTIONS, OUTPUT_NAMES, ModelOptions, model_function, state_names
from gtrac_id.outputs import interrupted

__all__ = [
    "CHANNEL_OUTPUT",
    "IterationHook",
    "casadi_sparse",
    "HIDDEN_STATES",
    "STATE_SCALE",
    "STEERING_STATES",
    "ParamSpace",
    "Segment",
    "ShootingProblem",
    "SolveResult",
    "interval_function",
    "submodel_function",
]


def param_scale(name: str) -> float:
    """Scale of a parameter: its default's magnitude (a tenth of its range if that is 0)."""
    v = abs(float(getattr(Params(), name)))
    info = PARAM_INFO[name]
    return v if v > 0 else (info.upper - info.lower) / 10.0


def stop_if_interrupted() -> None:
    """Raise KeyboardInterrupt if the command line noted a Ctrl-C or SIGTERM
    (:func:`gtrac_id.outputs.interrupted`): the fit's stages check it between solves, so
    that an interrupt a library swallowed (CasADi's callbacks, IPOPT's own handler, a
    ``except Exception`` around a numpy call) still stops the fit at once."""
    if interrupted():
        raise KeyboardInterrupt


class _WithoutInterruptWarning:
    """sys.stderr less CasADi's warning about the interrupt it caught
    (``CasADi - ... WARNING("KeyboardInterruptException") [...ipopt_nlp.cpp:95]``): the
    command line says ``error: interrupted``, one line.  Other text passes line by line."""

    MARK = "KeyboardInterruptException"

    def __init__(self, stream: Any) -> None:
        self._stream = stream
        self._pending = ""

    def write(self, text: str) -> int:
        self._pending += text
        *lines, self._pending = self._pending.split("\n")
        for line in lines:
            if self.MARK not in line:
                self._stream.write(line + "\n")
        return len(text)

    def flush(self) -> None:
        self._stream.flush()

    def close_out(self) -> None:
        if self._pending and self.MARK not in self._pending:
            self._stream.write(self._pending)
        self._pending = ""

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


class interrupts_seen:
    """Within the block, note whether SIGINT or SIGTERM arrived (truthy afterwards), the
    signal still handled as before (Ctrl-C raises KeyboardInterrupt).

    CasADi checks for Ctrl-C while IPOPT runs and ends the solve with an exception of
    its own (``KeyboardInterruptException``: IPOPT's ``NonIpopt_Exception_Thrown``), and
    an interrupt inside a Python callback is caught the same way: the solve returns as
    one that failed.  What was seen here tells the two apart.  Only the main thread can
    handle signals; elsewhere nothing is noted.
    """

    def __init__(self) -> None:
        self.hit = False
        self._old: dict[int, Any] = {}

    def __bool__(self) -> bool:
        return self.hit

    def __enter__(self) -> interrupts_seen:
        if threading.current_thread() is not threading.main_thread():
            return self
        self._stderr = sys.stderr
        sys.stderr = _WithoutInterruptWarning(sys.stderr)
        for name in ("SIGINT", "SIGTERM"):
            signum = getattr(signal, name, None)
            if signum is None:
                continue
            old = signal.getsignal(signum)
            if not callable(old):  # ignored, or the default action (SIGTERM kills): left so
                continue

            def handler(num, frame, _old=old):
                self.hit = True
                _old(num, frame)

            self._old[signum] = old
            signal.signal(signum, handler)
        return self

    def __exit__(self, *exc) -> None:
        for signum, old in self._old.items():
            signal.signal(signum, old)
        self._old.clear()
        stderr = getattr(self, "_stderr", None)
        if stderr is not None:
            if isinstance(sys.stderr, _WithoutInterruptWarning):
                sys.stderr.close_out()
            sys.stderr = stderr
            self._stderr = None

@dataclass(frozen=True)
class ParamSpace:
    """Which parameters are free, their start values, scales and bounds.

    Attributes
    ----------
    names : tuple of str
        Free parameters, in :data:`PARAM_NAMES` order.
    base : ndarray, shape (29,)
        Every parameter's value (the free ones at their start values).
    """

    names: tuple[str, ...]
    base: np.ndarray

    @property
    def index(self) -> np.ndarray:
        return np.array([PARAM_NAMES.index(n) for n in self.names], dtype=int)

    @property
    def scale(self) -> np.ndarray:
        return np.array([param_scale(n) for n in self.names])

    def embed(self) -> tuple[np.ndarray, np.ndarray]:
        """``(b, T)`` with ``p = b + T @ theta_scaled``: b (29,), T (29, n_free)."""
        b = self.base.copy()
        T = np.zeros((len(PARAM_NAMES), len(self.names)))
        for j, (i, s) in enumerate(zip(self.index, self.scale)):
            b[i] = 0.0
            T[i, j] = s
        return b, T

    def bounds_scaled(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.array([PARAM_INFO[n].lower for n in self.names]) / self.scale
        hi = np.array([PARAM_INFO[n].upper for n in self.names]) / self.scale
        return lo, hi

    def start_scaled(self) -> np.ndarray:
        return self.base[self.index] / self.scale


@dataclass(frozen=True)
class Segment:
    """A chain of shooting intervals: ``n_int * M`` grid cells of experiment ``exp`` from cell ``k0``."""

    exp: int
    k0: int
    n_int: int


def submodel_function(level: int | str, options: ModelOptions = DEFAULT_OPTIONS,
                      states: Sequence[str] | None = None,
                      driven: Sequence[str] = ()) -> tuple[ca.Function, tuple[str, ...]]:
    """The model restricted to some states: ``f(x_sub, u, x_driven, p) -> (xdot_sub, y)``.

    ``driven`` states are inputs (a trajectory computed beforehand, e.g. the fitted
    steering actuators); the remaining states are held at a neutral rolling state.
    When the chosen states' equations do not depend on those (the steering actuators do
    not depend on the vehicle), the SX function keeps only the expressions it needs.

    Returns
    -------
    (casadi.Function, tuple of str)
        The function and its state names.
    """
    f = model_function(level, options)
    names = state_names(level)
    states = tuple(n for n in names if n not in driven) if states is None else tuple(states)
    neutral = {"vx_mps": 1.0, "engine_speed_radps": 230.0, "drive_speed_ratio": 0.005}
    xs = ca.SX.sym("x", len(states))
    xd = ca.SX.sym("xd", len(driven))
    u = ca.SX.sym("u", f.size1_in(1))
    p = ca.SX.sym("p", f.size1_in(2))

    def value(n: str) -> Any:
        if n in states:
            return xs[states.index(n)]
        if n in driven:
            return xd[list(driven).index(n)]
        return ca.SX(neutral.get(n, 0.0))

    xdot, y = f(ca.vertcat(*[value(n) for n in names]), u, p)
    idx = [names.index(n) for n in states]
    fs = ca.Function("fsub", [xs, u, xd, p], [xdot[idx], y], ["x", "u", "xd", "p"], ["xdot", "y"])
    return fs, states


def interval_function(f: ca.Function, M: int, n_sub: int, h: float, out_idx: Sequence[int]) -> ca.Function:
    """One shooting interval: ``M`` grid cells, ``n_sub`` RK4 steps of ``h`` s each.

    Returns
    -------
    casadi.Function
        ``F(x, U, D, p) -> (x_end, Y)``: ``x`` (n_x,), ``U`` (3, M) the held commands,
        ``D`` (n_driven, 2*M*n_sub + 1) the driven states every half step, ``p`` (29,);
        ``Y`` (len(out_idx), M*n_sub) the selected outputs at each step's start.
    """
    nx = f.size1_in(0)
    nd = f.size1_in(2)
    x0 = ca.SX.sym("x", nx)
    U = ca.SX.sym("U", f.size1_in(1), M)
    D = ca.SX.sym("D", nd, 2 * M * n_sub + 1)
    p = ca.SX.sym("p", f.size1_in(3))
    x = x0
    ys = []
    j = 0
    for m in range(M):
        u = U[:, m]
        for _ in range(n_sub):
            d0, d1, d2 = D[:, j], D[:, j + 1], D[:, j + 2]
            k1, y = f(x, u, d0, p)
            ys.append(y[list(out_idx)])
            k2, _ = f(x + h / 2 * k1, u, d1, p)
            k3, _ = f(x + h / 2 * k2, u, d1, p)
            k4, _ = f(x + h * k3, u, d2, p)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            j += 2
    return ca.Function("interval", [x0, U, D, p], [x, ca.horzcat(*ys)], ["x", "U", "D", "p"], ["x_end", "Y"])


def casadi_sparse(m: sp.spmatrix) -> ca.DM:
    """A scipy sparse matrix as a CasADi sparse DM (its pattern kept, indices sorted)."""
    m = sp.csc_matrix(m)
    m.sort_indices()
    return ca.DM(ca.Sparsity(m.shape[0], m.shape[1], m.indptr.tolist(), m.indices.tolist()), m.data)


class IterationHook(ca.Callback):
    """IPOPT's iteration callback (CasADi's ``iteration_callback``): calls
    ``on_iteration(iteration, objective)`` after each iteration of one solve.

    Parameters
    ----------
    n_x, n_g : int
        The NLP's numbers of variables and constraints.
    on_iteration : callable
        Called with the iteration (0: the start point, as IPOPT counts) and the objective,
        scaled as IPOPT sees it.
    """

    def __init__(self, n_x: int, n_g: int, on_iteration: Callable[[int, float], None]) -> None:
        ca.Callback.__init__(self)
        self.n_x, self.n_g = n_x, n_g
        self.on_iteration = on_iteration
        self.iteration = -1
        self.construct("iteration_hook", {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        name = ca.nlpsol_out(i)
        size = {"f": 1, "x": self.n_x, "lam_x": self.n_x, "g": self.n_g, "lam_g": self.n_g}.get(name, 0)
        return ca.Sparsity.dense(size, 1) if size else ca.Sparsity(0, 0)

    def eval(self, arg):
        self.iteration += 1
        self.on_iteration(self.iteration, float(arg[ca.nlpsol_out().index("f")]))
        return [0]


@dataclass
class SolveResult:
    """What one NLP solve returns.

    Attributes
    ----------
    theta : dict of str to float
        The free parameters' values (physical units).
    delay_s : float
        The command delay used or found, s.
    w : ndarray
        The optimal decision vector (scaled).
    stats : dict
        ``iterations``, ``return_status``, ``success``, ``seconds``, ``objective``.
    """

    theta: dict[str, float]
    delay_s: float
    w: np.ndarray
    stats: dict[str, Any] = field(default_factory=dict)


@dataclass
class _ChannelData:
    name: str
    row: int  # row of Y
    A: sp.csr_matrix  # (n, K) interpolation
    B: sp.csr_matrix  # (n, K) step differences (for the delay)
    y: np.ndarray  # measured values (n,)
    sigma: np.ndarray  # (n,) noise per sample
    exp: np.ndarray  # (n,) experiment index per sample
    quantum: np.ndarray  # (n,) one bit where the channel is undithered (Channel.quantum), else 0


#: The one problem whose derivatives are kept (:meth:`ShootingProblem.structured_derivatives`).
_derivatives_holder: weakref.ref | None = None


class ShootingProblem:
    """The NLP for a set of experiments, segments, free parameters and channels.

    Parameters
    ----------
    experiments : sequence of Experiment
    segments : sequence of Segment
    level : int or str
        Model level.
    space : ParamSpace
        Free parameters and every parameter's value.
    channels : sequence of str
        Measured channels compared (those an experiment lacks are skipped for it).
    M : int
        Grid cells per shooting interval.
    n_sub : int
        RK4 steps per grid cell.
    delay_s : float
        Command delay, s (the value the interpolation is built around).
    free_delay : bool
        Whether the delay is a decision variable.
    huber_k : float or None
        Pseudo-Huber threshold in standard deviations; None for least squares.
    priors : mapping of str to (mean, std)
        Penalties on free parameters.
    states : sequence of str, optional
        A sub-model's states (:func:`submodel_function`); default the whole model (less
        the driven states).
    driven : mapping of int to callable, optional
        ``{"names": (state, ...), "trajectory": fn}``: states given as inputs, with
        ``fn(exp_index, times) -> ndarray (n_driven, len(times))`` their values.
    model_options : ModelOptions
    threads : int
        Threads of the mapped interval function (1: serial).
    """

    def __init__(
        self,
        experiments: Sequence[Experiment],
        segments: Sequence[Segment],
        level: int | str,
        space: ParamSpace,
        channels: Sequence[str],
        *,
        M: int = 10,
        n_sub: int = 1,
        delay_s: float = 0.0,
        free_delay: bool = False,
        huber_k: float | None = 3.0,
        priors: Mapping[str, tuple[float, float]] | None = None,
        states: Sequence[str] | None = None,
        driven: Mapping[int, Any] | None = None,
        model_options: ModelOptions = DEFAULT_OPTIONS,
        threads: int = 1,
    ) -> None:
        t_build = time.perf_counter()
        self.experiments = list(experiments)
        self.segments = [s for s in segments if s.n_int >= 1]
        if not self.segments:
            raise UsageError("no stretch of the logs is long enough to fit (too short, or never moving)")
        self.level, self.space = level, space
        self.M, self.n_sub = int(M), int(n_sub)
        steps = {round(self.experiments[s.exp].step_s, 9) for s in self.segments}
        if len(steps) != 1:
            raise UsageError(f"the experiments were built on different fit grids {sorted(steps)} s: build them "
                             "with one grid step (gtrac_id.ident.experiments.GRID_STEP_S)")
        self.step_s = steps.pop()
        self.h = self.step_s / self.n_sub
        self.delay_s, self.free_delay = float(delay_s), bool(free_delay)
        self.huber_k = huber_k
        self.priors = {k: v for k, v in (priors or {}).items() if k in space.names}
        self.driven = dict(driven or {})
        self.driven_names = tuple(self.driven.get("names", ()))
        self.model_options = model_options
        self.f, self.state_names = submodel_function(level, model_options, states, self.driven_names)
        self.nx = len(self.state_names)
        self.x_scale = np.array([STATE_SCALE.get(n, 1.0) for n in self.state_names])
        self.channel_names = [c for c in channels if any(c in e.channels for e in self.experiments)]
        out_idx = [OUTPUT_NAMES.index(CHANNEL_OUTPUT.get(c, c)) for c in self.channel_names]
        self.F = interval_function(self.f, self.M, self.n_sub, self.h, out_idx)
        self.n_int = sum(s.n_int for s in self.segments)
        self.steps_per_int = self.M * self.n_sub
        self._layout()
        self._channels()
        self.threads = max(1, int(threads))
        self._build_nlp()
        self.derivatives: StructuredDerivatives | None = None
        self.build_seconds = time.perf_counter() - t_build

    # -- data layout ---------------------------------------------------------------------
    def _layout(self) -> None:
        first, cont, U = [], [], []
        i = 0
        torque_input = self.f.size1_in(1) > self.experiments[0].u.shape[1]
        for s in self.segments:
            e = self.experiments[s.exp]
            first.append(i)
            k = s.k0 + np.arange(s.n_int * self.M)
            if torque_input:  # ModelOptions(torque_input=True): the measured torque, Nm
                if not e.has_torque:
                    raise UsageError("the log has no engine torque in Nm (EEC1 with EC1) for a torque-driven stage",
                                     e.name)
                U.append(np.vstack([e.u[k].T, e.torque_cells_nm(e.t_grid[k] + self.delay_s)]))
            else:
                U.append(e.u[k].T)
            cont.extend(range(i, i + s.n_int - 1))
            i += s.n_int
        self.seg_first = np.array(first, dtype=int)
        self.cont = np.array(cont, dtype=int)
        self.U = np.hstack(U)  # (n_u, n_int * M)
        # driven states every half step of every interval (the RK4 stages' times)
        nh = 2 * self.M * self.n_sub + 1
        D = []
        for s, t_nodes in zip(self.segments, self.node_times()):
            t = (t_nodes[:, None] + 0.5 * self.h * np.arange(nh)[None, :]).ravel()
            if self.driven_names:
                D.append(np.asarray(self.driven["trajectory"](s.exp, t), float).reshape(len(self.driven_names), -1))
            else:
                D.append(np.zeros((0, t.size)))
        self.D = np.hstack(D)  # (n_driven, n_int * nh)

    def segment_start_s(self, s: Segment, delay_s: float | None = None) -> float:
        """Time (s, experiment time) of a segment's first node."""
        d = self.delay_s if delay_s is None else delay_s
        return float(self.experiments[s.exp].t_grid[s.k0] + d)

    def node_times(self) -> list[np.ndarray]:
        """Per segment, the experiment times of its nodes, s."""
        return [self.segment_start_s(s) + self.M * self.step_s * np.arange(s.n_int) for s in self.segments]

    def _channels(self) -> None:
        K = self.n_int * self.steps_per_int
        self.chan: list[_ChannelData] = []
        for row, name in enumerate(self.channel_names):
            rows_c, cols_c, vals_a, vals_b, ys, sig, ex, qu = [], [], [], [], [], [], [], []
            n = 0
            for si, s in enumerate(self.segments):
                e = self.experiments[s.exp]
                if name not in e.channels:
                    continue
                ch = e.channels[name]
                n_steps = s.n_int * self.steps_per_int
                q = (ch.t - self.segment_start_s(s)) / self.h
                ok = (q >= 0) & (q <= n_steps - 1 - 1e-9)
                q = q[ok]
                i0 = np.floor(q).astype(int)
                w = q - i0
                col = self.seg_first[si] * self.steps_per_int + i0
                m = q.size
                idx = n + np.arange(m)
                rows_c.extend([idx, idx])
                cols_c.extend([col, col + 1])
                vals_a.extend([1 - w, w])
                vals_b.extend([-np.ones(m), np.ones(m)])
                ys.append(ch.y[ok])
                sig.append(np.full(m, ch.sigma))
                ex.append(np.full(m, s.exp))
                qu.append(np.full(m, float(ch.quantum)))
                n += m
            if n == 0:
                continue
            r, c = np.concatenate(rows_c), np.concatenate(cols_c)
            A = sp.csr_matrix((np.concatenate(vals_a), (r, c)), shape=(n, K))
            B = sp.csr_matrix((np.concatenate(vals_b), (r, c)), shape=(n, K))
            self.chan.append(_ChannelData(name, row, A, B, np.concatenate(ys), np.concatenate(sig), np.concatenate(ex),
                                          np.concatenate(qu)))
        self.n_res = sum(c.y.size for c in self.chan)

    # -- the NLP ---------------------------------------------------------------------------
    def _build_nlp(self) -> None:
        nx, N = self.nx, self.n_int
        n_th = len(self.space.names)
        S = ca.MX.sym("S", nx, N)
        th = ca.MX.sym("theta", n_th)
        parts = [ca.vec(S), th]
        dd = ca.MX.sym("delay", 1) if self.free_delay else None
        if dd is not None:
            parts.append(dd)
        self.w_sym = ca.vertcat(*parts)
        self.n_w = self.w_sym.numel()
        b, T = self.space.embed()
        p = ca.DM(b) + ca.mtimes(ca.DM(T), th) if n_th else ca.DM(b)
        X = ca.mtimes(ca.diag(ca.DM(self.x_scale)), S)
        Fm = self.F.map(N, "thread", self.threads) if self.threads > 1 else self.F.map(N)
        Xend, Y = Fm(X, ca.DM(self.U), ca.DM(self.D), p)
        g = []
        if self.cont.size:
            cont = self.cont.tolist()
            nxt = (self.cont + 1).tolist()
            g.append(ca.vec(ca.mtimes(ca.diag(ca.DM(1.0 / self.x_scale)), Xend[:, cont] - X[:, nxt])))
        n_cont = int(self.cont.size * nx)
        extra_lb, extra_ub = [], []
        names = self.space.names
        pv = {n: p[PARAM_NAMES.index(n)] for n in PARAM_NAMES}
        if "cog_to_front_axle_m" in names or "wheelbase_m" in names:
            g.append(pv["wheelbase_m"] - pv["cog_to_front_axle_m"])
            extra_lb.append(0.05)
            extra_ub.append(np.inf)
        if "lugre_mu_s" in names or "lugre_mu_c" in names:
            g.append(pv["lugre_mu_s"] - pv["lugre_mu_c"])
            extra_lb.append(0.0)
            extra_ub.append(np.inf)
        self.g_sym = ca.vertcat(*g) if g else ca.MX(0, 1)
        self.lbg = np.concatenate([np.zeros(n_cont), extra_lb])
        self.ubg = np.concatenate([np.zeros(n_cont), extra_ub])
        preds, obj = [], 0
        for c in self.chan:
            yrow = Y[c.row, :].T
            pred = ca.mtimes(casadi_sparse(c.A), yrow)
            if dd is not None:
                pred = pred - (dd * DELAY_SCALE_S / self.h) * ca.mtimes(casadi_sparse(c.B), yrow)
            preds.append(pred)
            r = (pred - ca.DM(c.y)) / ca.DM(c.sigma)
            if self.huber_k is None:
                obj = obj + 0.5 * ca.sumsqr(r)
            else:
                k = float(self.huber_k)
                obj = obj + k * k * ca.sum1(ca.sqrt(1 + (r / k) ** 2) - 1)
        for name, (mean, std) in self.priors.items():
            j = names.index(name)
            obj = obj + 0.5 * ((th[j] * param_scale(name) - mean) / std) ** 2
        # ~0.5 at a good optimum whatever the amount of data, which keeps IPOPT's scaling sane
        self.obj_scale = 1.0 / max(self.n_res, 1)
        self.f_sym = obj * self.obj_scale
        self.pred_fn = ca.Function("pred", [self.w_sym], preds)
        self.end_fn = ca.Function("ends", [self.w_sym], [Xend])
        self.grid_fn = ca.Function("grid", [self.w_sym], [Y, Xend])

    def initial_w(self, params: Params | None = None) -> np.ndarray:
        """Start vector: nodes from the measurements, parameters from :attr:`space`."""
        params = params or Params.from_vector(self.space.base)
        cols = []
        for s, t in zip(self.segments, self.node_times()):
            cols.append(self.experiments[s.exp].state_guess(self.state_names, t, params))
        X0 = self.relax_hidden(np.hstack(cols), params)
        S0 = X0 / self.x_scale[:, None]
        parts = [S0.reshape(-1, order="F"), self.space.start_scaled()]
        if self.free_delay:
            parts.append([0.0])
        return np.concatenate(parts)

    def relax_hidden(self, X: np.ndarray, params: Params, *, seconds: float = 0.3, step_s: float = 1e-3) -> np.ndarray:
        """Node states ``X`` (n_x, n_int, physical) with the hidden (LuGre bristle) states
        quasi-steady: :func:`gtrac_id.ident.bristles.relax_hidden_states`."""
        return relax_hidden_states(self, X, params, seconds=seconds, step_s=step_s)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        n_s = self.nx * self.n_int
        lo, hi = self.space.bounds_scaled()
        lbx = [np.full(n_s, -np.inf), lo]
        ubx = [np.full(n_s, np.inf), hi]
        if self.free_delay:
            # the interpolation is linear in the delay, exact within one step of the
            # value the problem was built for and a fair extrapolation to a command
            # grid cell away (the stage rebuilds the problem around the delay found)
            lbx.append([-self.step_s / DELAY_SCALE_S])
            ubx.append([self.step_s / DELAY_SCALE_S])
        return np.concatenate(lbx), np.concatenate(ubx)

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """``(X (n_x, n_int) physical node states, theta (n_free,) physical, delay_s)``."""
        n_s = self.nx * self.n_int
        S = np.asarray(w[:n_s]).reshape(self.nx, self.n_int, order="F") * self.x_scale[:, None]
        n_th = len(self.space.names)
        theta = np.asarray(w[n_s:n_s + n_th]) * self.space.scale
        d = self.delay_s + (float(w[n_s + n_th]) * DELAY_SCALE_S if self.free_delay else 0.0)
        return S, theta, d

    def structured_derivatives(self, second_order: bool | None = None) -> StructuredDerivatives:
        """The problem's :class:`~gtrac_id.ident.gauss_newton.StructuredDerivatives`,
        built once and shared by its solves, identifiability and covariance
        (``second_order``: built with or without it; None: either).

        Only one problem's derivatives are kept at a time: building them frees those of
        the problem that held them before (and what its covariance kept with them), which
        builds its own again when asked.  On the vehicle stages of logs/ each took about
        300 MB, and a fit builds seven problems.
        """
        global _derivatives_holder
        sd = self.derivatives
        if sd is not None and (second_order is None or sd.second_order == second_order):
            return sd
        held = _derivatives_holder() if _derivatives_holder is not None else None
        if held is not None:
            held.release_derivatives()
        self.release_derivatives()  # before the new ones are built, not after
        self.derivatives = StructuredDerivatives(self, second_order=bool(second_order))
        _derivatives_holder = weakref.ref(self)
        return self.derivatives

    def release_derivatives(self) -> None:
        """Free the derivatives and what the covariance kept with them (built again when needed)."""
        self.derivatives = None
        self.__dict__.pop("_information_memo", None)

    def solve(
        self,
        w0: np.ndarray | None = None,
        *,
        hessian: str = "gauss-newton",
        max_iter: int = 200,
        tol: float = 1e-8,
        ipopt: Mapping[str, Any] | None = None,
        verbose: bool = False,
        on_iteration: Callable[[int, float], None] | None = None,
    ) -> SolveResult:
        """Solve the NLP with IPOPT from ``w0`` (default :meth:`initial_w`);
        ``on_iteration(iteration, objective)`` after each of its iterations."""
        opts: dict[str, Any] = {
            "ipopt.max_iter": int(max_iter),
            "ipopt.tol": float(tol),
            "ipopt.acceptable_tol": max(1e-6, float(tol) * 100),
            # Gauss-Newton converges only linearly where the residuals stay large (a model
            # that is not quite the tractor): a solve whose error has stayed under the
            # acceptable level for five iterations, its continuity gaps closed, has
            # converged (IPOPT's default waits fifteen, and the step left then is a few
            # parts in 1e5 of the scaled parameters)
            "ipopt.acceptable_iter": 5,
            "ipopt.acceptable_constr_viol_tol": 1e-6,
            "ipopt.print_level": 5 if verbose else 0,
            "ipopt.sb": "yes",
            "print_time": bool(verbose),
            "ipopt.hessian_approximation": "limited-memory" if hessian in ("limited-memory", "lbfgs") else "exact",
            "ipopt.mu_strategy": "adaptive",
        }
        keep = None
        if hessian in ("gauss-newton", "newton", "limited-memory", "lbfgs"):
            keep = callbacks(self.structured_derivatives(second_order=hessian == "newton"))
            opts["grad_f"], opts["jac_g"] = keep["grad_f"], keep["jac_g"]
            if hessian in ("gauss-newton", "newton"):
                opts["hess_lag"] = keep["hess_lag"]
        elif hessian != "exact":
            raise UsageError(f"unknown hessian '{hessian}' (expected gauss-newton, newton, exact or limited-memory)")
        for k, v in dict(ipopt or {}).items():
            opts[k if k.startswith("ipopt.") else f"ipopt.{k}"] = v
        hook = None
        if on_iteration is not None:  # kept alive until the solve ends, as the derivatives' callbacks
            hook = IterationHook(self.n_w, int(self.g_sym.numel()), on_iteration)
            opts["iteration_callback"] = hook
        stop_if_interrupted()
        nlp = {"x": self.w_sym, "f": self.f_sym, "g": self.g_sym}
        t0 = time.perf_counter()
        solver = ca.nlpsol("fit", "ipopt", nlp, opts)
        lbx, ubx = self.bounds()
        w0 = self.initial_w() if w0 is None else np.asarray(w0, float)
        w0 = np.clip(w0, lbx, ubx)
        with interrupts_seen() as seen:
            sol = solver(x0=w0, lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg)
        st = solver.stats()
        failure = next((cb.failure for cb in (keep or {}).values() if cb.failure is not None), None)
        del keep, hook  # the callbacks must outlive the solve, no longer
        if seen or isinstance(failure, KeyboardInterrupt) or interrupted():
            # Ctrl-C (or SIGTERM) during the solve: CasADi turns it into an exception that
            # IPOPT reports as NonIpopt_Exception_Thrown, an ordinary failed solve; it is the
            # user's interrupt, and nothing of this fit may be written as a result
            raise KeyboardInterrupt
        if failure is not None:  # a bug in the derivatives' callbacks, not a failed solve
            raise failure
        seconds = time.perf_counter() - t0
        w = np.asarray(sol["x"]).reshape(-1)
        _, theta, d = self.split(w)
        stats = {
            "iterations": int(st.get("iter_count", 0)),
            "return_status": str(st.get("return_status", "")),
            "success": bool(st.get("success", False)),
            "seconds": seconds,
            "objective": float(sol["f"]) / self.obj_scale,
            "n_variables": int(self.n_w),
            "n_residuals": int(self.n_res),
        }
        return SolveResult(dict(zip(self.space.names, map(float, theta))), d, w, stats)

    # -- after the solve -------------------------------------------------------------------
    def residuals(self, w: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per channel: (model minus measurement, channel units; experiment index per sample)."""
        preds = self.pred_fn(w)
        preds = preds if isinstance(preds, (list, tuple)) else [preds]
        return {c.name: (np.asarray(pr).reshape(-1) - c.y, c.exp) for c, pr in zip(self.chan, preds)}

    def grid_outputs(self, w: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per segment: step times (s, experiment time), compared outputs at them
        (n_channels, n_steps) and the end state of the segment's last interval."""
        Y, Xend = (np.asarray(v) for v in self.grid_fn(w))
        out = []
        for si, s in enumerate(self.segments):
            a = self.seg_first[si] * self.steps_per_int
            n = s.n_int * self.steps_per_int
            t = self.segment_start_s(s) + self.h * np.arange(n)
            out.append((t, Y[:, a:a + n], Xend[:, self.seg_first[si] + s.n_int - 1]))
        return out

    def continuity_error(self, w: np.ndarray) -> float:
        """Largest mismatch between an interval's end and the next node, in state scales."""
        if not self.cont.size:
            return 0.0
        S, _, _ = self.split(w)
        ends = np.asarray(self.end_fn(w))
        gap = (ends[:, self.cont] - S[:, self.cont + 1]) / self.x_scale[:, None]
        return float(np.max(np.abs(gap)))
