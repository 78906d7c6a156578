"""The identification procedure: logs in, parameters with uncertainty out.

:func:`fit` checks the logs (:func:`check_experiments`: too short, never moving, no
GNSS, no engine torque in Nm), runs the steering stage, identifies the engine from the
bus (:func:`gtrac_id.ident.engine.identify_engine`), runs the vehicle stages driven by
the measured engine torque and drive ratio where the logs carry them
(:func:`gtrac_id.ident.stages.measured_drive_model`), checks identifiability before and
after the vehicle fit (holding what the data cannot determine at its prior, with a
warning), computes the covariance and the residual RMSE per channel and log, and
optionally validates on held-out logs by simulating them with the fitted parameters
(:func:`validate`).

A stage whose solve does not converge never spoils what came before it: its values are
discarded, the parameters stay those of the last stage that converged, a warning names
the stage, and each parameter's ``status`` says what its value is.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import casadi as ca
import numpy as np
from tqdm import tqdm

from gtrac_id.errors import UsageError
from gtrac_id.fleet.runner import Runner
from gtrac_id.ident.engine import EngineIdentification, identify_engine
from gtrac_id.ident.experiments import Experiment, load_experiment
from gtrac_id.ident.results import STEPS_PER_PERIOD, FitOptions, FitResult, check_model, vehicle_hessian
from gtrac_id.ident.shooting import ShootingProblem, stop_if_interrupted, submodel_function
from gtrac_id.ident.stages import (
    STAGE_CHANNELS,
    STAGE_PARAMS,
    STEERING_PARAMS,
    SteeringResult,
    SteeringTrajectory,
    VehicleModel,
    measured_drive_model,
    steering_stage,
    vehicle_problem,
    vehicle_segments,
)
from gtrac_id.ident.state_layout import CHANNEL_OUTPUT, STEERING_STATES
from gtrac_id.ident.uncertainty import Covariance, Identifiability, correlation, covariance, identifiability
from gtrac_id.model.integrate import simulate
from gtrac_id.model.params import MODEL_NAMES, PARAM_INFO, PARAM_NAMES, Params
from gtrac_id.model.vehicle import DEFAULT_OPTIONS, ModelOptions, state_names

__all__ = ["MIN_COMMANDS_S", "check_experiments", "fit", "load_experiments", "used_parameters", "validate"]

_STAGE_ORDER = ("steering", "longitudinal", "lateral", "joint")

#: The shortest stretch of commands a log must hold to be fitted, s (a steering step
#: and its settling); the vehicle stages need windows of at least 2 s of driving.
MIN_COMMANDS_S = 2.0

#: The channels of the GNSS receiver whose values depend on where its antenna sits.
GNSS_CHANNELS = ("x_m", "y_m", "course_deg", "sog_mps")

#: Residual variance at the start above which the start is taken as far from the data.
POOR_START_S2 = 25.0


def used_parameters(model: str, options: ModelOptions = DEFAULT_OPTIONS, driven: Sequence[str] = ()) -> tuple[str, ...]:
    """The parameters the model level's equations depend on (structurally), with
    ``driven`` states given as inputs (:func:`gtrac_id.ident.shooting.submodel_function`)."""
    f, _ = submodel_function(model, options, driven=driven)
    x, u, xd, p = (ca.SX.sym(n, f.size1_in(i)) for i, n in enumerate(("x", "u", "xd", "p")))
    xdot, y = f(x, u, xd, p)
    sp = ca.jacobian_sparsity(ca.vertcat(xdot, y), p)
    cols = set(sp.get_col())
    return tuple(n for i, n in enumerate(PARAM_NAMES) if i in cols)


@dataclass(frozen=True)
class _Skipped:
    """A log the fit cannot use, and why (picklable: it crosses from a worker process)."""

    name: str
    reason: str


def _load_one(args: tuple[str, str | None, Any]) -> Experiment | _Skipped:
    try:
        return load_experiment(args[0], test=args[1], cache=args[2])
    except UsageError as exc:  # no commands, too short, nothing to compare: the others may still fit
        return _Skipped(args[0], exc.message)


def load_experiments(paths: Sequence[str | Path], *, tests: Sequence[str | None] | None = None, jobs: int | None = 1,
                     progress: bool = True, runner: Any = None) -> list[Experiment | _Skipped]:
    """Decode logs into experiments, one task per log on ``runner`` (a
    :class:`gtrac_id.fleet.runner.Runner`: --jobs, --scheduler, --dask), else ``jobs`` local
    processes; progress over the logs' bytes on a terminal; results in the order of
    ``paths``, a log the fit cannot use (no commands to replay, too short) as the reason.
    With the runner's decode cache (``--cache``) the decoded logs come from it (and go
    into it on a miss)."""
    runner = runner or Runner(jobs=jobs, progress=None if progress else False)
    cache = runner.decode_cache()
    items = [(str(p), None if tests is None else tests[i], cache) for i, p in enumerate(paths)]
    return runner.map(_load_one, items, desc="reading logs")


def check_experiments(exps: Sequence[Experiment | _Skipped], min_speed_mps: float) -> tuple[list[Experiment], list[str]]:
    """The logs that can be fitted, and one warning line per log that cannot or that
    lacks something (too short, never moving); an error when none is left."""
    usable, warnings, reasons = [], [], []
    for e in exps:
        if isinstance(e, _Skipped):
            warnings.append(f"{e.name}: {e.reason}: left out of the fit")
            reasons.append(f"{e.name}: {e.reason}")
            continue
        if e.duration_s < MIN_COMMANDS_S:
            line = (f"{e.name}: {e.duration_s:.2f} s of commands: too short to fit (at least {MIN_COMMANDS_S:g} s; "
                    "10 s or more of driving to fit the vehicle)")
            warnings.append(line + ": left out of the fit")
            reasons.append(line)
            continue
        if not e.moving_windows(min_speed_mps, 2.0):
            warnings.append(f"{e.name}: never moves faster than {min_speed_mps:g} m/s for 2 s: only the steering "
                            "stage uses it")
        usable.append(e)
    if not usable:
        raise UsageError("no log can be fitted: " + "; ".join(reasons) if reasons else "no logs to fit")
    return usable, warnings


def _start_params(options: FitOptions) -> Params:
    start = options.initial or Params()
    for name in options.fixed:
        if name not in PARAM_INFO:
            raise UsageError(f"--fix: unknown parameter '{name}'")
    start = start.replace(**options.fixed) if options.fixed else start
    for name, (mean, _) in options.priors.items():
        if name not in options.fixed and options.initial is None:
            start = start.replace(**{name: mean})
    return start.check()


def _progress_hook(bar: tqdm, user: Callable[[int, float], None] | None) -> Callable[[int, float], None]:
    """An ``on_iteration`` that shows the stage's IPOPT iteration and objective on the
    fit's progress line (and calls the user's own hook)."""
    stage = {"name": None}

    def hook(iteration: int, objective: float) -> None:
        if iteration == 0:  # a solve starts: the stage is the one fit() named
            stage["name"] = str(bar.postfix or "").split(":")[0]
        bar.set_postfix_str(f"{stage['name']}: IPOPT iteration {iteration}, objective {objective:.6g}")
        if user is not None:
            user(iteration, objective)

    return hook


def _solve_options(options: FitOptions, model: str | None = None, torque_input: bool = True) -> dict[str, Any]:
    """IPOPT settings of a solve; ``model``: the vehicle stages' level (None: the steering
    stage), ``torque_input``: whether they are driven by the bus's torque."""
    return {"hessian": vehicle_hessian(options.hessian, model, torque_input) if model else options.hessian,
            "max_iter": options.max_iter, "tol": options.tol, "ipopt": options.ipopt, "verbose": options.verbose,
            "on_iteration": options.on_iteration}


def _init_steering_nodes(pb: ShootingProblem, w: np.ndarray, traj: SteeringTrajectory) -> np.ndarray:
    """Start the node steering states on the fitted steering trajectory."""
    w = w.copy()
    S = w[:pb.nx * pb.n_int].reshape(pb.nx, pb.n_int, order="F")
    ang = np.hstack([traj(s.exp, t) for s, t in zip(pb.segments, pb.node_times())])
    for j, name in enumerate(("front_axle_angle_rad", "rear_axle_angle_rad")):
        if name in pb.state_names:
            i = pb.state_names.index(name)
            S[i] = ang[j] / pb.x_scale[i]
    w[:pb.nx * pb.n_int] = S.reshape(-1, order="F")
    return w


def _with_theta(pb: ShootingProblem, w_prev: np.ndarray | None, params: Params) -> np.ndarray:
    """A start vector of ``pb``: previous node states (same segments) and ``params``."""
    w0 = pb.initial_w(params)
    if w_prev is not None:
        n_s = pb.nx * pb.n_int
        w0[:n_s] = w_prev[:n_s]
    return w0


@dataclass
class _Plan:
    """What the fit is asked to do, settled before any solve."""

    options: FitOptions
    level: str
    model_name: str
    start: Params
    free: list[str]
    unused: tuple[str, ...]
    priors: dict[str, tuple[float, float]]
    stages: list[str]
    M: int
    n_sub: int
    held: list[str] = field(default_factory=list)  # held before fitting (no GNSS, no torque in Nm)
    warnings: list[str] = field(default_factory=list)
    refinement: dict[str, Any] | None = None  # how the closed-loop refinement fared

    @property
    def robust(self) -> bool:
        return self.options.covariance == "robust"


def _plan(exps: Sequence[Experiment], options: FitOptions, warnings: list[str]) -> _Plan:
    level = options.model
    start = _start_params(options)
    used = used_parameters(level)
    for n in options.free or ():
        if n not in PARAM_INFO:
            raise UsageError(f"--free: unknown parameter '{n}'")
    free = [n for n in (options.free or used) if n in used and n not in options.fixed]
    model_name = MODEL_NAMES.get(options.model, options.model)  # a level number or a name
    plan = _Plan(options=options, level=level, model_name=model_name, start=start, free=free,
                 unused=tuple(n for n in PARAM_NAMES if n not in used),
                 priors={k: v for k, v in options.priors.items() if k in free},
                 stages=[s for s in _STAGE_ORDER if s in options.stages], M=options.interval_periods,
                 n_sub=options.steps_per_period or STEPS_PER_PERIOD.get(model_name, 1),
                 warnings=list(warnings) + [f"{e.name}: {w}" for e in exps for w in e.warnings])
    if not any(c in e.channels for e in exps for c in GNSS_CHANNELS):
        _hold(plan, ("antenna_x_m", "antenna_y_m"), "no log has GNSS positions, course or speed over ground")
    if not any(e.has_torque for e in exps) and "mass_kg" not in plan.priors:
        _hold(plan, ("mass_kg",), "no log has the engine torque in Nm (EEC1 with the EC1 reference torque)")
    return plan


def _hold(plan: _Plan, names: Sequence[str], why: str) -> None:
    names = [n for n in names if n in plan.free]
    if names:
        plan.free = [n for n in plan.free if n not in names]
        plan.held += names
        plan.warnings.append(f"{why}: {', '.join(names)} cannot be identified, held at "
                             f"{', '.join(f'{getattr(plan.start, n):g}' for n in names)}")


@dataclass
class _Steering:
    """The steering stage's outcome."""

    result: SteeringResult
    params: Params
    cov: Covariance | None
    held: list[str]
    estimate: dict[str, float]
    trajectory: SteeringTrajectory
    log: list[dict[str, Any]]


def _fit_steering(exps: Sequence[Experiment], plan: _Plan) -> _Steering:
    options = plan.options
    delay = options.command_delay_s if "steering" in plan.stages else (options.command_delay_s or 0.0)
    names = [n for n in plan.free if n in STEERING_PARAMS] if "steering" in plan.stages else []

    def stage(free: Sequence[str], delay_s: float | None) -> SteeringResult:
        return steering_stage(exps, plan.start, free, level=plan.level, delay_s=delay_s, M=plan.M,
                              n_sub=2 * plan.n_sub, huber_k=options.huber_k, priors=plan.priors,
                              solve_options=_solve_options(options), threads=options.threads)

    st = stage(names, delay)
    cov, held, log = None, [], []
    if st.solve is not None and st.solve.theta and st.solve.stats.get("success", True):
        cov = covariance(st.problem, st.solve.w, robust=plan.robust)
        sid = identifiability(cov, [st.solve.theta[n] for n in cov.names], st.problem.space.scale,
                              threshold=options.identifiability_threshold)
        if sid.held:  # e.g. the stops when no log reaches them: hold them and fit the rest again
            held = list(sid.held)
            plan.warnings += sid.messages()
            st = stage([n for n in names if n not in held], st.delay_s)
            cov = covariance(st.problem, st.solve.w, robust=plan.robust) \
                if st.solve is not None and st.solve.theta else None
    params = plan.start
    estimate: dict[str, float] = {}
    if st.solve is not None:
        log.append({"stage": "steering", "rounds": st.rounds, **_stats(st.solve.stats)})
        if st.solve.stats.get("success", True):
            estimate = dict(st.solve.theta)
            params = params.replace(**estimate)
        else:
            cov = None
            plan.warnings.append(_failed("steering", st.solve.stats, "the steering parameters keep their start values"))
    step = 0.5 * exps[0].step_s / plan.n_sub
    if st.solve is not None and estimate:
        traj = SteeringTrajectory.from_stage(st.problem, st.solve.w, exps, params, st.delay_s, level=plan.level,
                                             step_s=step)
    else:
        traj = SteeringTrajectory.integrate(exps, params, st.delay_s, st.x0, level=plan.level, step_s=step)
    return _Steering(st, params, cov, held, estimate, traj, log)


def _failed(stage: str, stats: dict[str, Any], kept: str) -> str:
    return (f"the {stage} solve stopped after {stats.get('iterations', '?')} iterations without converging "
            f"(IPOPT: {stats.get('return_status', 'failed')}): its values are discarded and {kept}; more "
            "iterations (--max-iter) or closer start values (--params) may help")


def _engine_stage(exps: Sequence[Experiment], plan: _Plan, params: Params) -> tuple[EngineIdentification, Params]:
    """The engine map and the CVT's ratio rate from the bus; the parameters they set."""
    ident = identify_engine(exps)
    plan.warnings += ident.warnings
    changes = {}
    if "full_load_curve" in ident.report.get("identified", ()) and "engine_torque_scale" not in plan.options.fixed:
        changes["engine_torque_scale"] = 1.0  # the identified curve is the brake torque itself, Nm
    if ident.cvt_ratio_rate_per_s is not None and "cvt_ratio_rate_per_s" in plan.free:
        lo, hi = PARAM_INFO["cvt_ratio_rate_per_s"].lower, PARAM_INFO["cvt_ratio_rate_per_s"].upper
        changes["cvt_ratio_rate_per_s"] = float(np.clip(ident.cvt_ratio_rate_per_s, lo, hi))
    return ident, params.replace(**changes)


@dataclass
class _Vehicle:
    """The vehicle stages' outcome: the last converged point and what it holds."""

    params: Params
    delay_s: float
    problem: ShootingProblem | None = None
    w: np.ndarray | None = None
    names: tuple[str, ...] = ()
    cov: Covariance | None = None
    ident: Any = None
    held: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)  # stages that did not converge
    failed_names: set[str] = field(default_factory=set)  # parameters such a stage was to fit
    accepted: str | None = None  # the last stage that converged
    origin: str | None = None  # the stage the start values are from
    log: list[dict[str, Any]] = field(default_factory=list)
    problem_of: Any = None  # names, channels -> the stages' ShootingProblem
    covs: list[Covariance] = field(default_factory=list)  # of several fits (_combined)
    rmse: dict[str, float] | None = None  # at the last converged point (_final_covariance)
    per_log: dict[str, Any] | None = None
    keep: tuple[str, ...] | None = None  # the estimates these stages report (None: all)

    @property
    def reported(self) -> tuple[str, ...]:
        """The parameters these stages estimated and report."""
        return tuple(n for n in self.names if n not in self.held and (self.keep is None or n in self.keep))


@dataclass(frozen=True)
class _Context:
    """What every vehicle fit works on: the logs, the plan, the steering stage's outcome."""

    exps: Sequence[Experiment]
    plan: _Plan
    steering: _Steering


@dataclass(frozen=True)
class _VehicleRun:
    """Settings of one run of the vehicle stages (:func:`_fit_vehicle`).

    Attributes
    ----------
    model : VehicleModel
        The model the stages fit.
    params : Params
        Their start values.
    free : sequence of str
        The parameters these stages may fit.
    stages : sequence of str
        Of ``longitudinal``, ``lateral``, ``joint`` (each frees its :data:`STAGE_PARAMS` among ``free``).
    channels : sequence of str
        Those compared (the joint stage's; the sub-stages take their own).
    free_delay : bool
        Whether an estimated command delay stays free.
    label : str
        Goes before each stage's name in the stage log and the warnings.
    torque_hessian : bool or None
        Take the Hessian of a torque-driven stage (:func:`gtrac_id.ident.results.vehicle_hessian`)
        whatever ``model`` (None: by ``model``).
    after : str or None
        The stage whose values ``params`` are (for the warnings).
    max_iter : int or None
        At most these many iterations per solve (None: the options').
    """

    model: VehicleModel
    params: Params
    free: Sequence[str]
    stages: Sequence[str]
    channels: Sequence[str]
    free_delay: bool = True
    label: str = ""
    torque_hessian: bool | None = None
    after: str | None = None
    max_iter: int | None = None


def _fit_vehicle(ctx: _Context, run: _VehicleRun) -> _Vehicle:
    """Vehicle stages on ``run.model`` (sub-stages, joint, the identifiable set), each
    accepted only if it converges."""
    exps, plan, steering = ctx.exps, ctx.plan, ctx.steering
    model, channels = run.model, run.channels
    options = plan.options
    out = _Vehicle(run.params, steering.result.delay_s, held=list(steering.held), origin=run.after)
    segments = vehicle_segments(exps, plan.M, options.min_speed_mps, max_chain_s=options.max_chain_s)
    if not segments:
        raise UsageError(f"no log moves faster than {options.min_speed_mps:g} m/s for 2 s: the vehicle cannot be "
                         "fitted (the steering alone: --stages steering)")
    # an estimated delay stays free in the vehicle stages: the CVT's ratio rate moves by
    # several of its std per tenth of a millisecond of delay, so the delay's uncertainty
    # must be part of the vehicle parameters' covariance (and every channel refines it)
    free_delay = run.free_delay and options.command_delay_s is None and "steering" in plan.stages

    def problem(names: Sequence[str], chans: Sequence[str]) -> ShootingProblem:
        return vehicle_problem(exps, segments, out.params, names, chans, model, delay_s=out.delay_s, M=plan.M,
                               n_sub=plan.n_sub, huber_k=options.huber_k, priors=plan.priors,
                               threads=options.threads, free_delay=free_delay)

    free = [n for n in run.free if n not in out.held]
    out.problem_of = problem
    pre = None
    w_prev = None
    if free:
        # identifiability at the start: hold what the data cannot determine before fitting it
        pre = problem(free, channels)
        w_prev = pre.initial_w(out.params) if model.steering is not None else \
            _init_steering_nodes(pre, pre.initial_w(out.params), steering.trajectory)
        out.ident = _identify(pre, w_prev, out.params, options.identifiability_threshold, scale_by_residuals=False)
        out.held += list(out.ident.held)
    stages = list(run.stages)
    if pre is not None and "joint" in stages and out.ident.s2 > POOR_START_S2 \
            and any(n in STEERING_PARAMS for n in pre.space.names):
        # far from the data: fit the vehicle with the steering held at its stage estimate
        # first, or the joint solve's first steps push the steering into regions the data
        # say nothing about (a rate limit above every rate reached)
        stages.insert(stages.index("joint"), "vehicle")
    for stage in stages:
        stop_if_interrupted()  # between stages: an interrupted fit writes nothing
        names = tuple(n for n in free if n in STAGE_PARAMS["joint" if stage == "vehicle" else stage]
                      and n not in out.held and (stage == "joint" or n not in STEERING_PARAMS))
        if not names:
            continue
        if pre is not None and pre.space.names == names and out.problem is None and stage in ("joint", "vehicle"):
            pb = pre  # its derivatives at the start point are already computed
        else:
            # The lateral stage compares the speeds too: without them the engine speed and
            # the CVT ratio are unobservable, every chain's start values of them a flat
            # direction, and IPOPT runs out of iterations (100 on a 98 s run, against 14
            # for the joint fit).  Only the lateral parameters are free there.
            pb = problem(names, channels if stage in ("joint", "vehicle", "lateral")
                         else STAGE_CHANNELS[stage] + STAGE_CHANNELS["steering"])
        solve = _solve_options(options, plan.model_name,
                               model.options.torque_input if run.torque_hessian is None else run.torque_hessian)
        if run.max_iter is not None:
            solve["max_iter"] = min(solve["max_iter"], run.max_iter)
        sol = _solve(pb, _with_theta(pb, w_prev, out.params), solve)
        _accept(out, run.label + stage, pb, sol, names, plan)
        w_prev = out.w if out.w is not None else w_prev
    _identifiable_set(plan, steering, out, problem, channels)
    return out


#: Newton iterations that continue a Gauss-Newton solve that did not converge.
NEWTON_CONTINUATION_ITER = 15


def _solve(pb: ShootingProblem, w0: np.ndarray, solve: dict[str, Any]):
    """Solve ``pb`` from ``w0``; a Gauss-Newton solve that does not converge continues
    with Newton steps from where it stopped.

    Near the optimum, Gauss-Newton steps can cycle (a period of two or four iterations,
    measured on a log whose bursts of stamps the closed-loop model could only fit to
    twice the noise): the curvature they leave out matters there.  Newton steps
    (:meth:`gtrac_id.ident.gauss_newton.StructuredDerivatives.lagrangian_hessian_values`)
    end it in a few iterations; the iteration counts and seconds of both are reported.
    """
    sol = pb.solve(w0, **solve)
    if sol.stats.get("success") or solve["hessian"] != "gauss-newton":
        return sol
    stop_if_interrupted()

    more = pb.solve(sol.w, **{**solve, "hessian": "newton", "max_iter": NEWTON_CONTINUATION_ITER})
    for key in ("iterations", "seconds"):
        more.stats[key] = sol.stats.get(key, 0) + more.stats.get(key, 0)
    more.stats["return_status"] = f"{more.stats.get('return_status', '')} (Newton after {sol.stats.get('iterations')} " \
                                  "Gauss-Newton iterations)"
    return more


def _accept(out: _Vehicle, stage: str, pb: ShootingProblem, sol, names: Sequence[str], plan: _Plan) -> bool:
    """Take a solve's values if it converged; else keep the last converged point and say so."""
    out.log.append({"stage": stage, **_stats(sol.stats)})
    if not sol.stats.get("success", False):
        out.failed.append(stage)
        out.failed_names |= set(names)
        last = out.accepted or out.origin
        kept = f"the parameters stay those of the {last} stage" if last is not None \
            else "the vehicle parameters keep their start values"
        plan.warnings.append(_failed(stage, sol.stats, kept))
        return False
    out.params = out.params.replace(**sol.theta)
    out.delay_s = sol.delay_s
    out.problem, out.w, out.names, out.accepted = pb, sol.w, tuple(names), stage
    return True


def _identifiable_set(plan: _Plan, steering: _Steering, out: _Vehicle, problem, channels) -> None:
    """Identifiability at the optimum: hold what the data cannot determine and solve the rest again."""
    options = plan.options
    final = list(out.names) if out.problem is not None else []
    if not final:
        return
    pb, w = out.problem, out.w
    # At a point the solver did not converge to, the residuals measure the misfit, not
    # the noise: judge identifiability by the sensitivities and the noise model alone
    # (as at the start), or a far start's misfit makes well-determined parameters look
    # unidentifiable and holds them where they are.
    ident2 = _identify(pb, w, out.params, options.identifiability_threshold, scale_by_residuals=True)
    # a steering parameter the steering stage determined well but the joint solve lost
    # (a rate limit pushed above every rate the axles reach has no gradient left) is
    # restarted once from the stage's estimate before anything is held
    lost = set(ident2.held) | set(ident2.at_bound)
    retry = {n: steering.estimate[n] for n in lost if n in steering.estimate}
    if retry and not ident2.held:
        ident2.held = tuple(retry)  # at a bound the stage did not put them at: restart them
    for attempt in range(2):
        if not ident2.held:
            break
        hold_now = [n for n in ident2.held if not (attempt == 0 and n in retry)]
        out.held += hold_now
        start = out.params.replace(**{n: getattr(plan.start, n) for n in hold_now})
        if attempt == 0 and retry:
            start = start.replace(**retry)
        names = [n for n in final if n not in out.held]
        saved = out.params
        out.params = start
        pb2 = problem(names, channels)
        sol = _solve(pb2, _with_theta(pb2, w, start),
                     _solve_options(options, plan.model_name, pb2.model_options.torque_input))
        if not _accept(out, "joint (identifiable set)", pb2, sol, names, plan):
            out.params = saved.replace(**{n: getattr(plan.start, n) for n in hold_now})
            break
        final, w = names, out.w
        if not retry or attempt == 1:
            break
        ident2 = _identify(out.problem, w, out.params, options.identifiability_threshold, scale_by_residuals=True)
    out.ident = ident2 if out.ident is None or ident2.directions else out.ident


def _final_covariance(out: _Vehicle, plan: _Plan, exps: Sequence[Experiment]) -> tuple[dict, dict]:
    """The covariance at the last converged point of these stages (``out.cov``), and
    the residual RMSE there."""
    pb, w = out.problem, out.w
    names = [n for n in out.names if n not in out.held]
    if pb is None or not names:
        return {}, {}
    if tuple(names) != pb.space.names:
        pb = out.problem_of(names, pb.channel_names)
        w = _with_theta(pb, w, out.params)
    try:
        cov = covariance(pb, w, robust=plan.robust)
    except np.linalg.LinAlgError:
        cov = None
    if cov is None or not np.all(np.isfinite(cov.matrix)):
        raise UsageError(
            f"the {plan.level} model's trajectories diverged (non-finite outputs at the solver's last point): "
            "more RK4 steps per grid cell (FitOptions.steps_per_period) or closer start values (--params) may help")
    out.cov = cov if out.keep is None else cov.restricted(out.keep)
    out.rmse, out.per_log = _rmse(pb, w, exps)
    return out.rmse, out.per_log


def fit(paths_or_experiments: Iterable[str | Path | Experiment], options: FitOptions | None = None, *,
        validate_on: Sequence[str | Path | Experiment] = ()) -> FitResult:
    """Identify the model's parameters from logs.

    Parameters
    ----------
    paths_or_experiments : iterable of path or Experiment
        Log files (any format the decoder reads) or prepared experiments.
    options : FitOptions, optional
    validate_on : sequence of path or Experiment
        Held-out logs, simulated with the fitted parameters (RMSE per channel).

    Returns
    -------
    FitResult

    Raises
    ------
    GtracError
        Unreadable logs, no log that can be fitted, bad options.
    """
    options = options or FitOptions()
    check_model(options.model)
    if options.covariance not in ("robust", "gauss-newton"):
        raise UsageError(f"covariance: unknown method '{options.covariance}' (expected robust, gauss-newton)")
    t_start = time.perf_counter()
    exps, warnings = check_experiments(_experiments(list(paths_or_experiments), options), options.min_speed_mps)
    show = options.progress and sys.stderr.isatty()
    bar = tqdm(total=3, unit="stage", desc="fit", disable=not show, file=sys.stderr)
    if show:  # the line moves with every IPOPT iteration, not only between stages
        options = replace(options, on_iteration=_progress_hook(bar, options.on_iteration))
    plan = _plan(exps, options, warnings)
    bar.set_postfix_str("steering")
    stop_if_interrupted()  # each stage starts only if no Ctrl-C or SIGTERM came (gtrac_id.outputs)
    steering = _fit_steering(exps, plan)
    stop_if_interrupted()
    bar.update(1)
    bar.set_postfix_str("engine and vehicle")
    engine, params = _engine_stage(exps, plan, steering.params)
    stop_if_interrupted()
    ctx = _Context(exps, plan, steering)
    fits, used_here, model = _vehicle_fits(ctx, engine, params)
    stop_if_interrupted()
    bar.update(1)
    bar.set_postfix_str("uncertainty")
    rmse, per_log = {}, {}
    if steering.estimate:  # the axle angles' residuals, where the vehicle fits drive the axles
        rmse, per_log = _rmse(steering.result.problem, steering.result.solve.w, exps)
    for v in fits:  # the last fit's residuals cover every channel the fits compare
        r, pl = (v.rmse, v.per_log) if v.rmse is not None else _final_covariance(v, plan, exps)
        rmse.update(r)
        for k, d in pl.items():
            per_log.setdefault(k, {"rmse": {}})["rmse"].update(d["rmse"])
    bar.update(1)
    bar.close()
    stop_if_interrupted()
    out = _combined(fits, params, steering)
    result = _result(ctx, _Outcome(engine, out, model, rmse, per_log, used_here, time.perf_counter() - t_start))
    if validate_on:
        vexps = [e for e in _experiments(list(validate_on), options) if isinstance(e, Experiment)]
        result.validation = validate(vexps, result.params, level=plan.level, delay_s=out.delay_s,
                                     options=ModelOptions(engine=engine.engine))
    stop_if_interrupted()
    return result


def _vehicle_fits(ctx: _Context, engine: EngineIdentification,
                  params: Params) -> tuple[list[_Vehicle], set[str], VehicleModel]:
    """The vehicle stages: with the engine torque in Nm on the bus, a torque-driven
    longitudinal stage (mass, rolling resistance, engine inertia, drive split, from the
    speeds and the engine speed) and then the rest on the model with the identified
    engine, the longitudinal parameters held; without it, every stage on the built-in
    engine.  Returns the fits, the parameters their models use, the torque stage's model."""
    exps, plan, steering = ctx.exps, ctx.plan, ctx.steering
    model, notes = measured_drive_model(exps, plan.level, engine.engine)
    plan.warnings += notes
    stages = [s for s in plan.stages if s != "steering"]
    channels = STAGE_CHANNELS["joint"] + STAGE_CHANNELS["steering"]
    driven = ("drive_speed_ratio",) if model.ratio_driven else ()

    def allowed(n: str, used: set[str]) -> bool:
        return n in used and (n not in STEERING_PARAMS or "joint" in stages)

    if not stages:
        return [], set(used_parameters(plan.level, model.options, driven)), model
    if not model.options.torque_input:
        used = set(used_parameters(plan.level, model.options))
        free = [n for n in plan.free if allowed(n, used)]
        return ([_fit_vehicle(ctx, _VehicleRun(model, params, free, stages, channels))] if free else []), used, model
    # every vehicle parameter on the bus's torque: the built-in engine and CVT stay out of
    # the fit, so a powertrain unlike them cannot pull the body's parameters; the axles
    # on the steering stage's trajectory, the delay at its estimate (the measured torque
    # and ratio are no commands: a command delay must not shift them)
    used_t = set(used_parameters(plan.level, model.options, driven + STEERING_STATES))
    free = [n for n in plan.free if n in used_t and n not in STEERING_PARAMS]
    if not free:
        return [], used_t | set(STEERING_PARAMS) & set(used_parameters(plan.level)), model
    torque_model = VehicleModel(plan.level, model.options, model.ratio_driven, steering.trajectory)
    if any(s in stages for s in ("longitudinal", "lateral")):
        # the sub-stages hold the parameters they do not fit, and on the bus's torque the
        # speed runs open loop: held at wrong values, the other half drives it off (both
        # sub-stages ran out of iterations from the defaults, where the joint fit took 7)
        plan.warnings.append("the vehicle stages are driven by the bus's torque: they fit every vehicle "
                             "parameter at once, without the longitudinal and lateral sub-stages")
        stages = ["joint"]
    fit = _fit_vehicle(ctx, _VehicleRun(torque_model, params, free, stages, channels, free_delay=False,
                                        label="torque-driven "))
    # (the steering parameters are the steering stage's: the axles are driven here)
    used = used_t | set(STEERING_PARAMS) & set(used_parameters(plan.level))
    if fit.accepted is None:
        return [fit], used, model
    return _closed_loop_refinement(ctx, engine, fit, channels), used, model


#: At most these many Gauss-Newton iterations (then Newton ones, :func:`_solve`) refine the
#: torque-driven fit (it converged in 13 from
#: there on logs/; a powertrain unlike the model's keeps it from converging at all, and
#: the torque-driven estimates then stand).
REFINEMENT_MAX_ITER = 20

#: The refinement stands only where its residual variance is at most this many times the
#: torque-driven fit's: the model's own powertrain (the identified engine, the model's
#: CVT) is then as good an account of the logs as the bus's torque.
REFINED_S2_RATIO = 1.5


def _closed_loop_refinement(ctx: _Context, engine: EngineIdentification, fit: _Vehicle,
                            channels: Sequence[str]) -> list[_Vehicle]:
    """The torque-driven fit refined on the model's own powertrain, where the two agree.

    The bus's torque, read to 1 %, and its ratio, read to 1e-5, are coarse inputs for the
    tyres' traction, a small difference of large terms in a slow turn (in tests a 1 Nm
    torque bias moved a cornering stiffness by 20 %; the ratio's undithered rounding
    moved them by 10-17 % on logs/).  The model's own powertrain (the identified engine
    map, the model's CVT strategy, closed-loop through the governor) gives the traction
    its balance, and the refinement, started at the torque-driven estimates, fits every
    vehicle parameter again (the axles on the steering stage's trajectory).  But a powertrain unlike the
    model's would pull the body's parameters there: where the refinement does not
    converge, or fits the logs worse than the torque-driven fit (its residual variance
    over :data:`REFINED_S2_RATIO` times the other's: its engine torque, engine speed and
    ratio do not follow the tractor's), the torque-driven estimates stand, with a
    warning that says so.  Where it stands, its covariance is widened to the
    torque-driven one on their common parameters: it rests on the identified engine
    map, whose own uncertainty it does not carry.
    """
    exps, plan, steering = ctx.exps, ctx.plan, ctx.steering
    # the axles on the steering stage's trajectory (its estimates stand: the axle angle
    # sensors tell them far better than a powertrain that is not quite the tractor's)
    closed = VehicleModel(plan.level, ModelOptions(engine=engine.engine), steering=steering.trajectory)
    used_c = set(used_parameters(plan.level, closed.options, STEERING_STATES))
    # what the engine identification read off the bus stays: the full-load curve in Nm
    # (so its scale is 1) and the ratio's rate limit, seen directly in the ratio's ramps
    identified = ({"engine_torque_scale"} if "full_load_curve" in engine.report.get("identified", ()) else set()) \
        | ({"cvt_ratio_rate_per_s"} if engine.cvt_ratio_rate_per_s is not None else set())
    free = [n for n in plan.free if n in used_c and n not in identified]
    # the torque-driven fit's covariance now, while its derivatives are alive (the
    # refinement's problems free them: only one problem keeps its derivatives)
    _final_covariance(fit, plan, exps)
    # (Gauss-Newton: it converged from the torque-driven estimates in 13 iterations on
    # logs/, where Newton took 25 at three times the cost of each)
    refined = _fit_vehicle(ctx, _VehicleRun(closed, fit.params, free, ["joint"], channels, label="refined ",
                                            torque_hessian=True, after="torque-driven joint",
                                            max_iter=REFINEMENT_MAX_ITER, free_delay=False))
    if refined.accepted is None:
        fit.log += refined.log
        # (for the refinement's failure, not the generic advice of more iterations)
        plan.warnings[-1] = ("the model's own powertrain does not fit the logs (the refined joint solve did not "
                             f"converge in {refined.log[-1].get('iterations', '?')} iterations): the estimates are "
                             "the torque-driven fit's")
        return [fit]
    _final_covariance(refined, plan, exps)
    s2_t, s2_r = (v.cov.s2 if v.cov is not None else np.inf for v in (fit, refined))
    plan.refinement = {"residual_variance_torque_driven": float(s2_t), "residual_variance_refined": float(s2_r)}
    if not s2_r <= REFINED_S2_RATIO * s2_t:
        fit.log += refined.log
        plan.warnings.append(
            f"the model's own powertrain does not fit the logs (residual variance {s2_r:.3g} on it against "
            f"{s2_t:.3g} on the bus's torque): the estimates are the torque-driven fit's")
        plan.refinement["accepted"] = False
        return [fit]
    plan.refinement["accepted"] = True
    # superseded: the refinement's estimates stand, their covariance never smaller than the
    # torque-driven one (the identified engine it stands on is not exact)
    refined.cov = refined.cov.widened(fit.cov)
    fit.keep, fit.cov = (), None
    return [fit, refined]


def _merged_identifiability(idents: Sequence[Identifiability]) -> Identifiability | None:
    """One identifiability summary of several fits: every direction found, the last
    fit's singular values."""
    if not idents:
        return None
    last = idents[-1]
    directions = [d for i in idents for d in i.directions]
    return Identifiability(last.names, last.singular_values, directions,
                           tuple(dict.fromkeys(h for i in idents for h in i.held)))


def _combined(fits: Sequence[_Vehicle], params: Params, steering: _Steering) -> _Vehicle:
    """One summary of the vehicle fits: the last one's values (each started from the one
    before), every fit's estimated names, holds and failures."""
    if not fits:
        return _Vehicle(params, steering.result.delay_s, held=list(steering.held))
    last = fits[-1]
    out = _Vehicle(last.params, last.delay_s, last.problem, last.w, tuple(n for v in fits for n in v.reported),
                   cov=None, ident=_merged_identifiability([v.ident for v in fits if v.ident is not None]),
                   held=list(dict.fromkeys(h for v in fits for h in v.held)),
                   failed=[f for v in fits for f in v.failed], failed_names=set().union(*(v.failed_names for v in fits)),
                   accepted=last.accepted, log=[e for v in fits for e in v.log])
    out.covs = [v.cov for v in fits if v.cov is not None]
    out.cov = out.covs[-1] if out.covs else None
    return out


def _experiments(items: list, options: FitOptions) -> list[Experiment | _Skipped]:
    if not items:
        raise UsageError("no logs to fit")
    paths = [p for p in items if not isinstance(p, Experiment)]
    loaded = iter(load_experiments(paths, jobs=options.jobs, progress=options.progress, runner=options.runner)) \
        if paths else iter(())
    return [p if isinstance(p, Experiment) else next(loaded) for p in items]


def _stats(st: dict[str, Any]) -> dict[str, Any]:
    return {k: st[k] for k in ("iterations", "return_status", "success", "seconds", "objective") if k in st}


def _identify(pb: ShootingProblem, w: np.ndarray, params: Params, threshold: float, *, scale_by_residuals: bool):
    cov = covariance(pb, w)
    if not scale_by_residuals and cov.s2 > 0:  # at the start the residuals say little about the noise
        cov.matrix = cov.matrix / cov.s2
    values = [getattr(params, n) for n in cov.names]
    out = identifiability(cov, values, pb.space.scale, threshold=threshold)
    out.s2, out.at_bound = cov.s2, cov.at_bound
    return out


def _rmse(pb: ShootingProblem, w: np.ndarray, exps: Sequence[Experiment]) -> tuple[dict, dict]:
    res = pb.residuals(w)
    rmse = {k: float(np.sqrt(np.mean(e ** 2))) for k, (e, _) in res.items() if e.size}
    per_log: dict[str, dict[str, Any]] = {}
    for i, e in enumerate(exps):
        d = {k: float(np.sqrt(np.mean(r[ex == i] ** 2))) for k, (r, ex) in res.items() if np.any(ex == i)}
        per_log[e.name] = {"rmse": d}
    return rmse, per_log


def _covariance_blocks(steering: _Steering, out: _Vehicle) -> tuple[list[str], np.ndarray, dict[str, float | None]]:
    """The estimated parameters, their covariance and each one's std: one block per fit
    (the steering stage's where the joint stage did not cover the steering, the
    torque-driven longitudinal stage's beside the rest), taken as independent."""
    std: dict[str, float | None] = {n: None for n in PARAM_NAMES}
    covs = list(out.covs)
    if steering.cov is not None and not any(set(steering.cov.names) & set(c.names) for c in covs):
        covs.insert(0, steering.cov)
    names: list[str] = []
    for c in covs:
        names += list(c.names)
        for n, s in zip(c.names, c.std):
            std[n] = None if n in c.at_bound else float(s)
    C = np.zeros((len(names), len(names)))
    k = 0
    for c in covs:  # without a joint stage the steering estimate is taken as independent
        C[k:k + c.matrix.shape[0], k:k + c.matrix.shape[0]] = c.matrix
        k += c.matrix.shape[0]
    return names, C, std


def _status(plan: _Plan, steering: _Steering, engine: EngineIdentification, out: _Vehicle,
            names: Sequence[str], used_here: set[str]) -> dict[str, str]:
    """What each parameter's value is (see :attr:`FitResult.status`)."""
    status = {}
    held = set(out.held) | set(plan.held)
    identified = {n for n, found in (("cvt_ratio_rate_per_s", engine.cvt_ratio_rate_per_s is not None),
                                     ("engine_torque_scale", "full_load_curve" in engine.report["identified"]))
                  if found and n not in used_here}
    for n in PARAM_NAMES:
        if n in plan.unused:
            status[n] = "unused"
        elif n in held:
            status[n] = "held"
        elif n in plan.options.fixed or n not in plan.free:
            status[n] = "fixed"
        elif n in names or (n in STEERING_PARAMS and n in steering.estimate and n not in out.failed_names):
            status[n] = "fitted"
        elif n in identified:
            status[n] = "identified"
        elif n in out.failed_names or (n in STEERING_PARAMS and steering.log and not steering.estimate):
            status[n] = "not converged"
        else:
            status[n] = "not fitted"
    return status


@dataclass(frozen=True)
class _Outcome:
    """What the stages found, for :func:`_result`.

    Attributes
    ----------
    engine : EngineIdentification
    vehicle : _Vehicle
        The vehicle fits combined (:func:`_combined`).
    model : VehicleModel
        The torque stage's model (:func:`_vehicle_fits`).
    rmse, per_log : dict
        The residuals' RMSE per channel, and per log.
    used_here : set of str
        The parameters the vehicle stages' models use.
    seconds : float
        The fit's wall time.
    """

    engine: EngineIdentification
    vehicle: _Vehicle
    model: VehicleModel
    rmse: dict[str, float]
    per_log: dict[str, Any]
    used_here: set[str]
    seconds: float


def _hold_idle(plan: _Plan, oc: _Outcome) -> None:
    """A parameter the level uses that the torque-driven stages do not, and that the
    engine identification could not give, is held where it is."""
    engine, out = oc.engine, oc.vehicle
    idle = [n for n in plan.free if n not in oc.used_here and n not in out.held and n not in plan.held and not (
        n == "cvt_ratio_rate_per_s" and engine.cvt_ratio_rate_per_s is not None or
        n == "engine_torque_scale" and "full_load_curve" in engine.report["identified"])]
    if idle:
        _hold(plan, idle, "the vehicle stages take the engine torque from the bus and the logs do not show the "
              "engine at full load or the CVT's ratio")


def _identifiability_doc(plan: _Plan, ident: Identifiability | None, held: list[str]) -> dict[str, Any]:
    return {"held": held, "unused": list(plan.unused),
            "threshold": plan.options.identifiability_threshold,
            "directions": [] if ident is None else ident.directions,
            "singular_values": [] if ident is None else [float(s) for s in ident.singular_values]}


def _warnings(plan: _Plan, out: _Vehicle) -> list[str]:
    warn = list(plan.warnings)
    if out.ident is not None:
        warn += out.ident.messages()
    for p in out.held:
        line = f"{p} is not identifiable from these logs: held at its prior"
        if line not in warn:
            warn.append(line)
    return warn


def _solver_doc(plan: _Plan, steering: _Steering, oc: _Outcome) -> dict[str, Any]:
    out, model = oc.vehicle, oc.model
    stage_log = steering.log + out.log
    cov = out.cov
    return {"solver": "ipopt",
            "hessian": vehicle_hessian(plan.options.hessian, plan.model_name, model.options.torque_input),
            "covariance": plan.options.covariance,
            "iterations": sum(int(s.get("iterations", 0)) for s in stage_log), "seconds": oc.seconds,
            "stages": stage_log, "command_delay_s": float(out.delay_s),
            "command_delay_std_s": (cov.delay_std_s if cov is not None and cov.delay_std_s is not None
                                    else None if steering.cov is None else steering.cov.delay_std_s),
            "residual_variance": None if cov is None else float(cov.s2),
            "converged": not out.failed and all(s.get("success", True) for s in steering.log),
            "drive": {"torque_input": model.options.torque_input, "ratio_driven": model.ratio_driven,
                      "refinement": plan.refinement}}


def _result(ctx: _Context, oc: _Outcome) -> FitResult:
    plan, steering, engine, out = ctx.plan, ctx.steering, oc.engine, oc.vehicle
    _hold_idle(plan, oc)
    names, C, std = _covariance_blocks(steering, out)
    status = _status(plan, steering, engine, out, names, oc.used_here)
    held = list(dict.fromkeys(plan.held + out.held))
    params = out.params.replace(**{n: getattr(plan.start, n) for n in held})
    params = params.replace(**{n: getattr(plan.start, n) for n, s in status.items() if s == "not converged"})
    for n, s in status.items():
        if s != "fitted":
            std[n] = None
    fixed = {p: status[p] != "fitted" for p in PARAM_NAMES}
    ident_doc = _identifiability_doc(plan, out.ident, held)
    warn = _warnings(plan, out)
    solver = _solver_doc(plan, steering, oc)
    found = bool(engine.report.get("identified"))
    return FitResult(params=params, std=std, fixed=fixed, names=tuple(names), covariance=C, correlation=correlation(C),
                     identifiability=ident_doc, rmse=oc.rmse, per_log=oc.per_log, solver=solver,
                     model=plan.options.model, logs=[e.name for e in ctx.exps], warnings=warn, status=status,
                     engine=engine.engine if found else None, engine_identification=engine.report if found else None)


def validate(experiments: Sequence[Experiment], params: Params, *, level: str = "dynamic-linear",
             delay_s: float = 0.0, dt_s: float = 0.005, options: ModelOptions = DEFAULT_OPTIONS) -> dict[str, Any]:
    """Simulate each log's commands with ``params`` from the state it starts in; RMSE per channel.

    Returns
    -------
    dict
        Per log (its name): ``{"rmse": {channel: value}}`` over the samples the simulation covers.
    """
    out: dict[str, Any] = {}
    names = state_names(level)
    for e in experiments:
        t = e.t_grid + delay_s
        x0 = e.state_guess(names, np.array([t[0]]), params)[:, 0]
        sim = simulate(level, params, t, e.u, x0, dt=dt_s, options=options)
        rmse = {}
        for name, ch in e.channels.items():
            key = CHANNEL_OUTPUT.get(name, name)
            if key not in sim:
                continue
            ok = (ch.t >= sim["t"][0]) & (ch.t <= sim["t"][-1])
            if not ok.any():
                continue
            model = np.interp(ch.t[ok], sim["t"], sim[key])
            diff = model - ch.y[ok]
            if name in ("heading_deg", "course_deg"):
                diff = np.mod(diff + 180.0, 360.0) - 180.0
            rmse[name] = float(np.sqrt(np.mean(diff ** 2)))
        out[e.name] = {"rmse": rmse}
    return out
