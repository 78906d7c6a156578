"""The identification procedure: logs in, parameters with uncertainty out.

:func:`fit` runs the stages of :mod:`gtrac_id.ident.stages` (steering, then the vehicle
stages), checks identifiability before and after the vehicle fit (holding what the data
cannot determine at its prior, with a warning), computes the covariance and the
residual RMSE per channel and log, and optionally validates on held-out logs by
simulating them with the fitted parameters (:func:`validate`).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from gtrac_id.errors import UsageError
from gtrac_id.ident.experiments import Experiment, load_experiment
from gtrac_id.ident.results import STEPS_PER_PERIOD, FitOptions, FitResult, check_model, vehicle_hessian
from gtrac_id.ident.shooting import CHANNEL_OUTPUT, ShootingProblem
from gtrac_id.ident.stages import (
    STAGE_CHANNELS,
    STAGE_PARAMS,
    STEERING_PARAMS,
    SteeringTrajectory,
    steering_stage,
    vehicle_problem,
    vehicle_segments,
)
from gtrac_id.ident.uncertainty import correlation, covariance, identifiability
from gtrac_id.model.params import MODEL_NAMES, PARAM_INFO, PARAM_NAMES, Params

__all__ = ["fit", "load_experiments", "used_parameters", "validate"]

_STAGE_ORDER = ("steering", "longitudinal", "lateral", "joint")


def used_parameters(model: str) -> tuple[str, ...]:
    """The parameters the model level's equations depend on (structurally)."""
    import casadi as ca

    from gtrac_id.model.vehicle import model_function

    f = model_function(model)
    x, u, p = (ca.SX.sym(n, f.size1_in(i)) for i, n in enumerate(("x", "u", "p")))
    xdot, y = f(x, u, p)
    sp = ca.jacobian_sparsity(ca.vertcat(xdot, y), p)
    cols = set(sp.get_col())
    return tuple(n for i, n in enumerate(PARAM_NAMES) if i in cols)


def _load_one(args: tuple[str, str | None]) -> Experiment:
    return load_experiment(args[0], test=args[1])


def load_experiments(paths: Sequence[str | Path], *, tests: Sequence[str | None] | None = None, jobs: int | None = 1,
                     progress: bool = True, runner: Any = None) -> list[Experiment]:
    """Decode logs into experiments, one task per log on ``runner`` (a
    :class:`gtrac_id.parallel.Runner`: --jobs, --scheduler, --dask), else ``jobs`` local
    processes; progress over the logs' bytes on a terminal; results in the order of ``paths``."""
    from gtrac_id.parallel import Runner

    items = [(str(p), None if tests is None else tests[i]) for i, p in enumerate(paths)]
    runner = runner or Runner(jobs=jobs, progress=None if progress else False)
    return runner.map(_load_one, items, desc="reading logs")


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


def _solve_options(options: FitOptions, model: str | None = None) -> dict[str, Any]:
    """IPOPT settings of a solve; ``model``: the vehicle stages' level (None: the steering stage)."""
    return {"hessian": vehicle_hessian(options.hessian, model) if model else options.hessian,
            "max_iter": options.max_iter, "tol": options.tol, "ipopt": options.ipopt, "verbose": options.verbose}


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
        Unreadable logs, logs without commands, bad options.
    """
    from tqdm import tqdm

    options = options or FitOptions()
    check_model(options.model)
    if options.covariance not in ("robust", "gauss-newton"):
        raise UsageError(f"covariance: unknown method '{options.covariance}' (expected robust, gauss-newton)")
    t_start = time.perf_counter()
    items = list(paths_or_experiments)
    if not items:
        raise UsageError("no logs to fit")
    paths = [p for p in items if not isinstance(p, Experiment)]
    loaded = iter(load_experiments(paths, jobs=options.jobs, progress=options.progress, runner=options.runner)) if paths else iter(())
    exps = [p if isinstance(p, Experiment) else next(loaded) for p in items]
    level = options.model
    start = _start_params(options)
    used = used_parameters(level)
    unused = tuple(n for n in PARAM_NAMES if n not in used)
    free = [n for n in (options.free or used) if n in used and n not in options.fixed]
    for n in options.free or ():
        if n not in PARAM_INFO:
            raise UsageError(f"--free: unknown parameter '{n}'")
    warnings = [f"{e.name}: {w}" for e in exps for w in e.warnings]
    priors = {k: v for k, v in options.priors.items() if k in free}
    model_name = MODEL_NAMES.get(options.model, options.model)  # a level number or a name
    M, n_sub = options.interval_periods, options.steps_per_period or STEPS_PER_PERIOD.get(model_name, 1)
    stages = [s for s in _STAGE_ORDER if s in options.stages]
    show = options.progress and sys.stderr.isatty()
    bar = tqdm(total=len(stages) + 1, unit="stage", desc="fit", disable=not show, file=sys.stderr)
    stage_log: list[dict[str, Any]] = []
    params = start
    robust = options.covariance == "robust"
    # 1. steering -------------------------------------------------------------------------
    bar.set_postfix_str("steering")
    steer_free = [n for n in free if n in STEERING_PARAMS] if "steering" in stages else []
    st = steering_stage(exps, params, steer_free, level=level,
                        delay_s=options.command_delay_s if "steering" in stages else (options.command_delay_s or 0.0),
                        M=M, n_sub=2 * n_sub, huber_k=options.huber_k, priors=priors,
                        solve_options=_solve_options(options), threads=options.threads)
    delay = st.delay_s
    steer_cov = None
    steer_held: list[str] = []
    if st.solve is not None and st.solve.theta:
        steer_cov = covariance(st.problem, st.solve.w, robust=robust)
        sid = identifiability(steer_cov, [st.solve.theta[n] for n in steer_cov.names], st.problem.space.scale,
                              threshold=options.identifiability_threshold)
        if sid.held:  # e.g. the stops when no log reaches them: hold them and fit the rest again
            steer_held = list(sid.held)
            warnings += sid.messages()
            st = steering_stage(exps, params, [n for n in steer_free if n not in steer_held], level=level,
                                delay_s=st.delay_s, M=M, n_sub=2 * n_sub, huber_k=options.huber_k, priors=priors,
                                solve_options=_solve_options(options), threads=options.threads)
            steer_cov = covariance(st.problem, st.solve.w, robust=robust) if st.solve is not None and st.solve.theta else None
    steer_est = dict(st.solve.theta) if st.solve is not None else {}
    if st.solve is not None:
        params = params.replace(**st.solve.theta)
        stage_log.append({"stage": "steering", "rounds": st.rounds, **_stats(st.solve.stats)})
        traj = SteeringTrajectory.from_stage(st.problem, st.solve.w, exps, params, delay, level=level,
                                             step_s=0.5 * exps[0].step_s / n_sub)
    else:
        traj = SteeringTrajectory.integrate(exps, params, delay, st.x0, level=level,
                                            step_s=0.5 * exps[0].step_s / n_sub)
    bar.update(1)
    # 2. vehicle stages ----------------------------------------------------------------------
    # the vehicle stages start from the fitted steering; the joint estimate frees it again
    held: list[str] = list(steer_held)
    # the joint stage frees the steering again: its estimation error moves the vehicle
    # parameters (the yaw inertia most) by many of their standard deviations otherwise
    vehicle_only = [n for n in free if (n not in STEERING_PARAMS or "joint" in stages) and n not in held]
    segments = vehicle_segments(exps, M, options.min_speed_mps)
    if not segments:
        raise UsageError(f"no log moves faster than {options.min_speed_mps:g} m/s for long enough to fit the vehicle")
    channels = STAGE_CHANNELS["joint"] + STAGE_CHANNELS["steering"]
    ident = None

    # an estimated delay stays free in the vehicle stages: the CVT's ratio rate moves by
    # several of its std per tenth of a millisecond of delay, so the delay's uncertainty
    # must be part of the vehicle parameters' covariance (and every channel refines it)
    free_delay = options.command_delay_s is None and "steering" in stages

    def problem(names: Sequence[str], chans: Sequence[str]) -> ShootingProblem:
        return vehicle_problem(exps, segments, params, names, chans, traj, level=level, delay_s=delay, M=M,
                               n_sub=n_sub, huber_k=options.huber_k, priors=priors, threads=options.threads,
                               free_delay=free_delay)

    w_prev = None
    last: tuple[ShootingProblem, np.ndarray, tuple[str, ...]] | None = None
    pre = None
    if vehicle_only:
        # identifiability at the start: hold what the data cannot determine before fitting it
        pre = problem(vehicle_only, channels)
        w_prev = _init_steering_nodes(pre, pre.initial_w(params), traj)
        ident = _identify(pre, w_prev, params, options.identifiability_threshold, scale_by_residuals=False)
        held += list(ident.held)
    plan = [s for s in stages if s != "steering"]
    if pre is not None and "joint" in plan and ident is not None and ident.s2 > POOR_START_S2 \
            and any(n in STEERING_PARAMS for n in pre.space.names):
        # far from the data: fit the vehicle with the steering held at its stage estimate
        # first, or the joint solve's first steps push the steering into regions the data
        # say nothing about (a rate limit above every rate reached)
        plan.insert(plan.index("joint"), "vehicle")
    for stage in plan:
        bar.set_postfix_str(stage)
        names = tuple(n for n in vehicle_only if n in STAGE_PARAMS["joint" if stage == "vehicle" else stage]
                      and n not in held and (stage == "joint" or n not in STEERING_PARAMS))
        if not names:
            bar.update(1)
            continue
        if stage == "joint" and pre is not None and pre.space.names == names and last is None:
            pb = pre  # its derivatives at the start point are already computed
        else:
            # The lateral stage compares the speeds too: without them the engine speed and
            # the CVT ratio are unobservable, every chain's start values of them a flat
            # direction, and IPOPT runs out of iterations (100 on a 98 s run, against 14
            # for the joint fit).  Only the lateral parameters are free there.
            pb = problem(names, channels if stage in ("joint", "vehicle", "lateral")
                         else STAGE_CHANNELS[stage] + STAGE_CHANNELS["steering"])
        sol = pb.solve(_with_theta(pb, w_prev, params), **_solve_options(options, model_name))
        params = params.replace(**sol.theta)
        delay = sol.delay_s
        w_prev = sol.w
        last = (pb, sol.w, names)
        stage_log.append({"stage": stage, **_stats(sol.stats)})
        bar.update(1)
    # 3. the joint estimate, identifiability at the optimum, covariance ---------------------------
    bar.set_postfix_str("uncertainty")
    final_names = list(last[2]) if last is not None else [n for n in free if n not in held]
    cov = None
    pb = None
    if final_names:
        if last is not None and last[2] == tuple(final_names):
            pb, w = last[0], last[1]  # the last solve's own problem: its derivatives are at hand
        else:
            pb = problem(final_names, channels)
            w = _with_theta(pb, w_prev, params)
            if w_prev is None:  # no vehicle solve asked for: evaluate at the start values
                w = _init_steering_nodes(pb, w, traj)
        # At a point the solver did not converge to, the residuals measure the misfit, not
        # the noise: judge identifiability by the sensitivities and the noise model alone
        # (as at the start), or a far start's misfit makes well-determined parameters look
        # unidentifiable and holds them where they are.
        converged = last is not None and bool(stage_log[-1].get("success", True))
        ident2 = _identify(pb, w, params, options.identifiability_threshold, scale_by_residuals=converged)
        # a steering parameter the steering stage determined well but the joint solve lost
        # (a rate limit pushed above every rate the axles reach has no gradient left) is
        # restarted once from the stage's estimate before anything is held
        lost = set(ident2.held) | set(ident2.at_bound)
        retry = {n: steer_est[n] for n in lost if n in steer_est}
        if retry and not ident2.held:
            ident2.held = tuple(retry)  # at a bound the stage did not put them at: restart them
        for attempt in range(2):
            if not ident2.held:
                break
            hold_now = [n for n in ident2.held if not (attempt == 0 and n in retry)]
            held += hold_now
            params = params.replace(**{n: getattr(start, n) for n in hold_now})
            if attempt == 0 and retry:
                params = params.replace(**retry)
            final_names = [n for n in final_names if n not in held]
            pb = problem(final_names, channels)
            sol = pb.solve(_with_theta(pb, w, params), **_solve_options(options, model_name))
            params = params.replace(**sol.theta)
            delay = sol.delay_s
            w = sol.w
            stage_log.append({"stage": "joint (identifiable set)", **_stats(sol.stats)})
            if not retry or attempt == 1:
                break
            ident2 = _identify(pb, w, params, options.identifiability_threshold,
                               scale_by_residuals=bool(sol.stats.get("success", True)))
        ident = ident2 if ident is None or ident2.directions else ident
        try:
            cov = covariance(pb, w, robust=robust)
        except np.linalg.LinAlgError:
            cov = None
        if cov is None or not np.all(np.isfinite(cov.matrix)):
            raise UsageError(
                f"the {level} model's trajectories diverged (non-finite outputs at the solver's last point): "
                "more RK4 steps per command period (FitOptions.steps_per_period) or closer start values "
                "(--params) may help")
        rmse, per_log = _rmse(pb, w, exps)
    else:
        rmse, per_log = {}, {}
    if held:
        params = params.replace(**{n: getattr(start, n) for n in held})
    bar.update(1)
    bar.close()
    result = _result(exps, params, start, options, free, held, unused, steer_cov, cov, ident, rmse, per_log,
                     stage_log, delay, st, warnings, time.perf_counter() - t_start)
    if validate_on:
        vitems = list(validate_on)
        vpaths = [p for p in vitems if not isinstance(p, Experiment)]
        vloaded = iter(load_experiments(vpaths, jobs=options.jobs, progress=options.progress, runner=options.runner)) if vpaths else iter(())
        vexps = [p if isinstance(p, Experiment) else next(vloaded) for p in vitems]
        result.validation = validate(vexps, params, level=level, delay_s=delay)
    return result


def _stats(st: dict[str, Any]) -> dict[str, Any]:
    return {k: st[k] for k in ("iterations", "return_status", "success", "seconds", "objective") if k in st}


#: Residual variance at the start above which the start is taken as far from the data.
POOR_START_S2 = 25.0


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


def _result(exps, params, start, options, free, held, unused, steer_cov, cov, ident, rmse, per_log, stage_log,
            delay, st, warnings, seconds) -> FitResult:
    std: dict[str, float | None] = {n: None for n in PARAM_NAMES}
    names: list[str] = []
    blocks = []
    covs = [cov] if cov is not None else []
    if steer_cov is not None and (cov is None or not set(steer_cov.names) & set(cov.names)):
        covs.insert(0, steer_cov)
    for c in covs:
        names += list(c.names)
        blocks.append(c.matrix)
        for n, s in zip(c.names, c.std):
            std[n] = None if n in c.at_bound else float(s)
    n = len(names)
    C = np.zeros((n, n))
    k = 0
    for b in blocks:  # without a joint stage the steering estimate is taken as independent
        C[k:k + b.shape[0], k:k + b.shape[0]] = b
        k += b.shape[0]
    fixed = {p: (p not in free) or (p in held) for p in PARAM_NAMES}
    for p in held:
        std[p] = None
    ident_doc: dict[str, Any] = {"held": list(held), "unused": list(unused), "threshold": options.identifiability_threshold,
                                 "directions": [], "singular_values": []}
    if ident is not None:
        ident_doc["directions"] = ident.directions
        ident_doc["singular_values"] = [float(s) for s in ident.singular_values]
    warn = list(warnings)
    if ident is not None:
        warn += ident.messages()
    for p in held:
        line = f"{p} is not identifiable from these logs: held at its prior"
        if line not in warn:
            warn.append(line)
    if stage_log and not stage_log[-1].get("success", True):
        last = stage_log[-1]
        warn.append(f"the {last['stage']} solve stopped after {last.get('iterations', '?')} iterations without "
                    f"converging (IPOPT: {last.get('return_status', 'failed')}): the estimates and their std are not "
                    "at an optimum; more iterations (--max-iter) or closer start values (--params) may help")
    iters = sum(int(s.get("iterations", 0)) for s in stage_log)
    hessian = vehicle_hessian(options.hessian, MODEL_NAMES.get(options.model, options.model))
    solver = {"solver": "ipopt", "hessian": hessian, "covariance": options.covariance,
              "iterations": iters, "seconds": seconds,
              "stages": stage_log, "command_delay_s": float(delay),
              "command_delay_std_s": (cov.delay_std_s if cov is not None and cov.delay_std_s is not None
                                      else None if steer_cov is None else steer_cov.delay_std_s),
              "residual_variance": None if cov is None else float(cov.s2)}
    return FitResult(params=params, std=std, fixed=fixed, names=tuple(names), covariance=C, correlation=correlation(C),
                     identifiability=ident_doc, rmse=rmse, per_log=per_log, solver=solver, model=options.model,
                     logs=[e.name for e in exps], warnings=warn)


def validate(experiments: Sequence[Experiment], params: Params, *, level: str = "dynamic-linear",
             delay_s: float = 0.0, dt_s: float = 0.005) -> dict[str, Any]:
    """Simulate each log's commands with ``params`` from the state it starts in; RMSE per channel.

    Returns
    -------
    dict
        Per log (its name): ``{"rmse": {channel: value}}`` over the samples the simulation covers.
    """
    from gtrac_id.model.simulate import simulate
    from gtrac_id.model.vehicle import state_names

    out: dict[str, Any] = {}
    names = state_names(level)
    for e in experiments:
        t = e.t_grid + delay_s
        x0 = e.state_guess(names, np.array([t[0]]), params)[:, 0]
        sim = simulate(level, params, t, e.u, x0, dt=dt_s)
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
