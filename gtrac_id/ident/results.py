"""Settings and results of a fit, and the ``gtrac-id/params/1`` document they make."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from gtrac_id.errors import UsageError
from gtrac_id.model.params import MODEL_NAMES, PARAM_INFO, PARAM_NAMES, Params, params_document, save_params
from gtrac_id.model.powertrain import EngineMap

__all__ = ["NEWTON_MODELS", "FitOptions", "FitResult", "vehicle_hessian", "write_params"]


@dataclass
class FitOptions:
    """Settings of :func:`gtrac_id.ident.fit` (defaults: what ``gtrac-id fit`` does).

    Attributes
    ----------
    model : str
        ``kinematic``, ``dynamic-linear`` or ``dynamic-lugre``.
    initial : Params or None
        Start values (and the priors' means where no prior is given); default the
        model's defaults.
    fixed : dict of str to float
        Parameters held at these values (they come back exactly so, marked fixed).
    free : tuple of str or None
        The parameters to fit; default every parameter the model uses, less ``fixed``.
    priors : dict of str to (mean, std)
        Gaussian priors, added to the objective as penalties.
    stages : tuple of str
        Of ``steering``, ``longitudinal``, ``lateral``, ``joint`` (in this order).
    hessian : str
        ``gauss-newton`` (structured, one Jacobian sweep per iterate; for
        ``dynamic-lugre`` the vehicle stages add the second-order terms, see
        :func:`vehicle_hessian`), ``newton`` (those terms for every model), ``exact``
        (CasADi's automatic Hessian: small problems only) or ``limited-memory`` (L-BFGS).
    max_iter, tol : int, float
        IPOPT's iteration limit (per solve) and tolerance.
    ipopt : dict
        Further IPOPT options, passed through (``{"linear_solver": "ma27"}``).
    huber_k : float or None
        Pseudo-Huber threshold in noise standard deviations; None for least squares.
    covariance : str
        ``robust`` (default): the sandwich covariance with a Newey-West lag window
        (:func:`gtrac_id.ident.uncertainty.robust_information`), which widens where the
        residuals are correlated, i.e. where the model misses something;
        ``gauss-newton``: ``s^2 (J^T W J)^-1``, exact only for white residuals.
    interval_periods : int
        Fit grid cells (:data:`gtrac_id.ident.experiments.GRID_STEP_S`, the G-trac's
        command period) per shooting interval.
    steps_per_period : int or None
        RK4 steps per grid cell (the steering stage takes twice as many).  None
        (default): 1 (20 ms steps), or 10 for ``dynamic-lugre``, whose bristle states
        relax within milliseconds and make longer RK4 steps diverge.
    min_speed_mps : float
        The vehicle stages leave out stretches slower than this (m/s).
    max_chain_s : float or None
        The vehicle stages' shooting chains are at most this long, s (each with its own
        free initial state; None: one chain per stretch of driving): a tractor unlike
        the model drifts from it along a chain, and the GNSS positions integrate every
        small mismatch (:func:`gtrac_id.ident.stages.vehicle_segments`).
    command_delay_s : float or None
        Command delay (s); None estimates it in the steering stage.
    identifiability_threshold : float
        Largest relative standard deviation a parameter combination may have before
        its dominant parameter is held at its prior.
    threads : int
        Threads for the mapped interval functions (default: the cores; the result is the same).
    jobs : int
        Processes for decoding and preparing the logs.
    verbose : bool
        Show IPOPT's output.
    progress : bool
        Show progress bars on a terminal (the fit's line names the stage and its IPOPT
        iteration as it goes).
    on_iteration : callable or None
        Called after every IPOPT iteration of every solve as ``on_iteration(iteration,
        objective)`` (the iteration within its solve, 0 for its start point; the
        objective as IPOPT sees it, scaled): for a progress display or a log of one's own.
    """

    model: str = "dynamic-linear"
    initial: Params | None = None
    fixed: dict[str, float] = field(default_factory=dict)
    free: tuple[str, ...] | None = None
    priors: dict[str, tuple[float, float]] = field(default_factory=dict)
    stages: tuple[str, ...] = ("steering", "joint")
    hessian: str = "gauss-newton"
    max_iter: int = 100
    tol: float = 1e-5
    ipopt: dict[str, Any] = field(default_factory=dict)
    huber_k: float | None = 3.0
    covariance: str = "robust"
    interval_periods: int = 10
    steps_per_period: int | None = None
    min_speed_mps: float = 0.8
    max_chain_s: float | None = 10.0
    command_delay_s: float | None = None
    identifiability_threshold: float = 0.2
    threads: int = field(default_factory=lambda: os.cpu_count() or 1)
    jobs: int | None = 1
    runner: Any = None
    verbose: bool = False
    progress: bool = True
    on_iteration: Callable[[int, float], None] | None = None


@dataclass
class FitResult:
    """What a fit found.

    Attributes
    ----------
    params : Params
        Every parameter: fitted, fixed, held or unused (at its start value).
    std : dict of str to float or None
        Standard deviation of each fitted parameter (None for the others).
    fixed : dict of str to bool
        True for parameters the fit did not estimate (fixed, held, or unused by the model).
    names : tuple of str
        The estimated parameters, in the order of ``covariance``.
    covariance, correlation : ndarray, shape (n, n)
        Of the estimated parameters (physical units).
    identifiability : dict
        ``held`` (parameters held at their priors), ``directions`` (the combinations the
        data cannot separate), ``singular_values`` of the scaled sensitivity, ``unused``
        (parameters the model level does not use).
    rmse : dict of str to float
        Residual RMSE per channel over all fitted logs (channel units).
    per_log : dict of str to dict
        Per log: ``rmse`` per channel.
    solver : dict
        ``solver``, ``hessian``, ``iterations``, ``seconds``, ``stages`` (per stage:
        iterations, status, seconds), ``command_delay_s``, ``residual_variance``.
    model : str
    logs : list of str
    warnings : list of str
    validation : dict or None
        Per held-out log: RMSE per channel of a simulation with the fitted parameters.
    status : dict of str to str
        What each parameter's value is: ``fitted`` (by a solve that converged; it has a
        std), ``fixed`` (given, or not among the parameters to fit), ``held`` (the logs
        cannot determine it: held at its prior), ``unused`` (the model level does not
        use it), ``identified`` (found by the engine identification, without a std:
        ``cvt_ratio_rate_per_s``, and ``engine_torque_scale`` = 1 with an identified
        full-load curve), ``not converged`` (its start value: the solve that was to fit
        it did not converge) or ``not fitted`` (no stage asked for fitted it).
    engine : EngineMap or None
        The engine identified from the logs (:func:`gtrac_id.ident.engine.identify_engine`),
        None where the logs could not give one.
    engine_identification : dict or None
        How it was found (the parameters file's ``engine.identification``).
    """

    params: Params
    std: dict[str, float | None]
    fixed: dict[str, bool]
    names: tuple[str, ...]
    covariance: np.ndarray
    correlation: np.ndarray
    identifiability: dict[str, Any]
    rmse: dict[str, float]
    per_log: dict[str, dict[str, Any]]
    solver: dict[str, Any]
    model: str
    logs: list[str]
    warnings: list[str] = field(default_factory=list)
    validation: dict[str, Any] | None = None
    status: dict[str, str] = field(default_factory=dict)
    engine: EngineMap | None = None
    engine_identification: dict[str, Any] | None = None

    @property
    def converged(self) -> bool:
        """Whether every value the result reports comes from a solve that converged: no
        parameter's status is ``not converged``.  A refinement that failed and was
        discarded (its stage's values kept from the converged stages before it) leaves a
        converged result; ``solver["converged"]`` says whether every solve converged.
        ``gtrac-id fit`` writes only a converged result under its ``-o`` name."""
        if self.status:
            return not self.unconverged
        return bool(self.solver.get("converged", True))

    @property
    def unconverged(self) -> list[str]:
        """The parameters whose status is ``not converged`` (their start values)."""
        return [n for n in PARAM_NAMES if self.status.get(n) == "not converged"]

    def document(self) -> dict[str, Any]:
        """The ``gtrac-id/params/1`` document of this result."""
        return params_document(self.params, **self._doc_kwargs())

    def _doc_kwargs(self) -> dict[str, Any]:
        fit: dict[str, Any] = {
            "logs": list(self.logs),
            "rmse": {k: float(v) for k, v in self.rmse.items()},
            "solver": self.solver.get("solver", "ipopt"),
            "iterations": int(self.solver.get("iterations", 0)),
            "seconds": float(self.solver.get("seconds", 0.0)),
            "hessian": self.solver.get("hessian"),
            "covariance": self.solver.get("covariance"),
            "stages": self.solver.get("stages", []),
            "command_delay_s": self.solver.get("command_delay_s"),
            "command_delay_std_s": self.solver.get("command_delay_std_s"),
            "residual_variance": self.solver.get("residual_variance"),
            "per_log": self.per_log,
            "identifiability": _jsonable(self.identifiability),
            "warnings": list(self.warnings),
        }
        if self.validation is not None:
            fit["validation"] = _jsonable(self.validation)
        corr = {"names": list(self.names), "matrix": [[float(x) for x in row] for row in self.correlation]}
        return {"std": self.std, "fixed": self.fixed, "status": self.status or None, "model": self.model,
                "correlation": corr, "fit": fit, "engine": self.engine,
                "engine_identification": _jsonable(self.engine_identification)}

    def save(self, path: str | Path) -> Path:
        """Write the ``gtrac-id/params/1`` file (JSON, or YAML by suffix)."""
        return save_params(path, self.params, **self._doc_kwargs())

    def table(self) -> str:
        """A plain-text table of the parameters: value, std, unit, status."""
        lines = [f"{'parameter':<38} {'value':>12} {'std':>10}  {'unit':<7} status"]
        for n in PARAM_NAMES:
            status = self.status.get(n, "fixed" if self.fixed.get(n) else "fitted")
            if status == "unused":
                continue
            v = getattr(self.params, n)
            s = self.std.get(n)
            label = "held (not identifiable)" if status == "held" else status
            lines.append(f"{n:<38} {v:>12.6g} {('' if s is None else f'{s:.3g}'):>10}  {PARAM_INFO[n].unit:<7} {label}")
        if self.engine is not None:
            e = self.engine
            curve = ", ".join(f"{r:.0f}:{t:.0f}" for r, t in zip(e.full_load_rpm, e.full_load_nm))
            lines.append(f"engine (identified): rated {e.rated_rpm:.0f} rpm, idle {e.idle_rpm:.0f} rpm, droop "
                         f"{e.droop:.3f}, friction {e.friction_nm[0]:.1f} Nm + {e.friction_nm[1]:.3g} Nm s/rad; "
                         f"full load rpm:Nm {curve}")
        return "\n".join(lines)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_jsonable(v) for v in x.tolist()]
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def write_params(path: str | Path, result: FitResult) -> Path:
    """Write a fit's ``gtrac-id/params/1`` file (:meth:`FitResult.save`); returns the path."""
    return result.save(path)


#: Models whose vehicle stages take the structured Newton Hessian where ``gauss-newton``
#: is asked for (:func:`vehicle_hessian`).
NEWTON_MODELS = ("dynamic-lugre",)


def vehicle_hessian(hessian: str, model: str, torque_input: bool = True) -> str:
    """The Hessian a vehicle stage of ``model`` uses when ``hessian`` is asked for.

    ``gauss-newton`` becomes ``newton`` (Gauss-Newton plus the model's second-order
    terms, :meth:`gtrac_id.ident.gauss_newton.StructuredDerivatives.lagrangian_hessian_values`)
    for the LuGre model: its bristle states make the continuity constraints curved
    enough that Gauss-Newton steps cycle near the optimum instead of converging
    (measured in benchmarks/fit_lugre.py); and for the dynamic levels on the model's own
    engine (``torque_input`` False: a log without the engine torque in Nm), where the
    governor and the CVT close the loop through the tyres' slip, whose stiffness is the
    cornering stiffnesses': Gauss-Newton cycled there too (a period of four iterations
    at an infeasibility of 2e-4, in tests/test_fit.py's robust-covariance run), Newton
    converged in 7.  The torque-driven dynamic-linear and the kinematic stages keep
    Gauss-Newton.
    """
    if hessian != "gauss-newton":
        return hessian
    closed_loop = not torque_input and model != "kinematic"
    return "newton" if model in NEWTON_MODELS or closed_loop else hessian


#: RK4 steps per grid cell by model, where ``steps_per_period`` is None.
STEPS_PER_PERIOD: dict[str, int] = {"kinematic": 1, "dynamic-linear": 1, "dynamic-lugre": 10}


def check_model(model: str) -> str:
    if model not in MODEL_NAMES.values():
        raise UsageError(f"unknown model '{model}' (expected {', '.join(MODEL_NAMES.values())})")
    return model
