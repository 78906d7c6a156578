"""The stages of the fit, where the physics allows them.

1. **steering**: the axle actuators (time constants, rate limits, deadband, stops) and
   the command delay from the commanded vs measured axle angles, with the two-state
   steering sub-model over every log, standstill included.  The model's steering is a
   cascade (nothing of the vehicle feeds back into it), so this stage is exact, not an
   approximation: the vehicle channels add nothing the axle angle sensors do not say far
   better.
2. **longitudinal**: mass, rolling resistance, CVT ratio rate, engine torque scale and
   inertia (driveline efficiency, rolling radius, drive torque split) from the speeds,
   engine speed, engine torque in Nm (EEC1 percent x EC1 reference) and the drive ratio.
3. **lateral**: yaw inertia, cornering stiffnesses, centre of gravity, antenna (and
   wheelbase) from yaw rate, lateral acceleration and GNSS (position, heading, course).
4. **joint**: every free parameter together (the steering ones too, so that their
   estimation error is part of the vehicle parameters' covariance) on every channel.

Stages 2-4 integrate the vehicle model driven by the fitted steering trajectory
(:class:`SteeringTrajectory`: the steering model's output, not the noisy measured angles)
over the windows where the tractor moves (:func:`vehicle_segments`); each stage starts
from the previous one's node states and parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import casadi as ca
import numpy as np

from gtrac_id.ident.experiments import Experiment
from gtrac_id.ident.shooting import (
    ParamSpace,
    Segment,
    ShootingProblem,
    SolveResult,
    stop_if_interrupted,
    submodel_function,
)
from gtrac_id.ident.state_layout import STEERING_STATES
from gtrac_id.model.params import PARAM_NAMES, Params
from gtrac_id.model.powertrain import DEFAULT_ENGINE, EngineMap
from gtrac_id.model.vehicle import DEFAULT_OPTIONS, ModelOptions, level_of

__all__ = [
    "STAGE_PARAMS",
    "STAGE_CHANNELS",
    "SteeringTrajectory",
    "steering_stage",
    "VehicleModel",
    "measured_drive_model",
    "vehicle_segments",
    "vehicle_problem",
    "window_segments",
]

STEERING_PARAMS: tuple[str, ...] = (
    "steer_time_constant_front_s", "steer_time_constant_rear_s", "steer_rate_limit_front_deg_s",
    "steer_rate_limit_rear_deg_s", "steer_deadband_deg", "steer_limit_front_deg", "steer_limit_rear_deg",
)

#: The parameters each stage may free (intersected with the fit's free set).
STAGE_PARAMS: dict[str, tuple[str, ...]] = {
    "steering": STEERING_PARAMS,
    "longitudinal": ("mass_kg", "rolling_radius_m", "rolling_resistance_coeff", "driveline_efficiency",
                     "cvt_ratio_rate_per_s", "engine_torque_scale", "engine_inertia_kgm2",
                     "front_drive_torque_share"),
    "lateral": ("yaw_inertia_kgm2", "wheelbase_m", "cog_to_front_axle_m", "cornering_stiffness_front_n_per_rad",
                "cornering_stiffness_rear_n_per_rad", "antenna_x_m", "antenna_y_m"),
    "joint": PARAM_NAMES,
}

_LONGITUDINAL_CH = ("ground_speed_mps", "wheel_speed_mps", "front_wheel_speed_radps", "rear_wheel_speed_radps",
                    "engine_speed_rpm", "engine_torque_pct", "drive_speed_ratio", "sog_mps")
_LATERAL_CH = ("yaw_rate_dps", "ay_mps2", "x_m", "y_m", "heading_deg", "course_deg")

#: The channels each stage compares.
STAGE_CHANNELS: dict[str, tuple[str, ...]] = {
    "steering": ("front_axle_angle_deg", "rear_axle_angle_deg"),
    "longitudinal": _LONGITUDINAL_CH,
    "lateral": _LATERAL_CH,
    "joint": _LONGITUDINAL_CH + _LATERAL_CH,
}


@dataclass
class SteeringResult:
    """The steering stage's outcome: the solve, its problem, the delay, each log's start angles."""

    solve: SolveResult | None
    problem: ShootingProblem | None
    delay_s: float
    x0: dict[int, np.ndarray]  # per experiment: the steering state at t_grid[0] + delay (rad)
    rounds: int = 0


def steering_stage(
    experiments: Sequence[Experiment],
    params: Params,
    free: Sequence[str],
    *,
    level: int | str,
    delay_s: float | None,
    M: int,
    n_sub: int,
    huber_k: float | None,
    priors: Mapping[str, tuple[float, float]],
    solve_options: Mapping[str, Any],
    threads: int = 1,
    max_rounds: int = 4,
) -> SteeringResult:
    """Fit the steering parameters (and the command delay when ``delay_s`` is None).

    The delay enters the interpolation linearly within one step of the value the
    problem is built around, so the problem is rebuilt around the found delay until it
    moves less than half a step (at most ``max_rounds`` times).
    """
    names = tuple(n for n in PARAM_NAMES if n in STEERING_PARAMS and n in free)
    usable = [i for i, e in enumerate(experiments)
              if "front_axle_angle_deg" in e.channels or "rear_axle_angle_deg" in e.channels]
    x0 = {i: _first_angles(e) for i, e in enumerate(experiments)}
    if not usable or (not names and delay_s is not None):
        return SteeringResult(None, None, float(delay_s or 0.0), x0)
    segs = [seg for i in usable for seg in window_segments(experiments[i], i, experiments[i].windows(), M)]
    d0 = 0.0 if delay_s is None else float(delay_s)
    w = None
    base = _rate_limit_start(experiments, params, names).to_vector()
    result = problem = None
    rounds = 0
    for rounds in range(1, max_rounds + 1):
        stop_if_interrupted()  # a Ctrl-C between rounds ends the fit, never a result
        problem = ShootingProblem(
            experiments, segs, level, ParamSpace(names, base), STAGE_CHANNELS["steering"], M=M, n_sub=n_sub,
            delay_s=d0, free_delay=delay_s is None, huber_k=huber_k, priors=priors, states=STEERING_STATES,
            threads=threads)
        if w is not None:
            w = w.copy()
            w[-1] = 0.0  # the delay is now relative to the new d0
        result = problem.solve(w, **solve_options)
        w = result.w
        base = Params.from_vector(base).replace(**result.theta).to_vector()
        moved = result.delay_s - d0
        d0 = result.delay_s
        if delay_s is not None or abs(moved) < 0.5 * problem.h:
            break
    S, _, _ = problem.split(result.w)
    for si, s in reversed(list(enumerate(problem.segments))):  # each log's first chain's start
        x0[s.exp] = S[:, problem.seg_first[si]]
    return SteeringResult(result, problem, float(result.delay_s), x0, rounds)


def observed_rate_deg_s(experiments: Sequence[Experiment], channel: str) -> float | None:
    """The fastest an axle was seen to turn, deg/s (99.5th percentile over 0.1 s differences)."""
    rates = []
    for e in experiments:
        ch = e.channels.get(channel)
        if ch is None or ch.t.size < 10:
            continue
        t = np.arange(ch.t[0], ch.t[-1], 0.1)
        y = np.interp(t, ch.t, ch.y)
        rates.append(np.abs(np.diff(y)) / 0.1)
    if not rates:
        return None
    r = np.concatenate(rates)
    return float(np.percentile(r, 99.5)) if r.size else None


def _rate_limit_start(experiments: Sequence[Experiment], params: Params, names: Sequence[str]) -> Params:
    """A rate limit far above any rate the axles reached is never active, so the data say
    nothing about it there (no gradient): start such a free rate limit at the fastest rate
    the measured angles show instead."""
    changes = {}
    for name, ch in (("steer_rate_limit_front_deg_s", "front_axle_angle_deg"),
                     ("steer_rate_limit_rear_deg_s", "rear_axle_angle_deg")):
        if name not in names:
            continue
        seen = observed_rate_deg_s(experiments, ch)
        if seen is not None and seen > 1.0 and getattr(params, name) > 2.0 * seen:
            changes[name] = 1.2 * seen
    return params.replace(**changes) if changes else params


def _first_angles(e: Experiment) -> np.ndarray:
    deg = np.pi / 180.0
    out = []
    for name in ("front_axle_angle_deg", "rear_axle_angle_deg"):
        ch = e.channels.get(name)
        out.append(float(ch.y[0]) * deg if ch is not None else 0.0)
    return np.array(out)


class SteeringTrajectory:
    """The fitted steering actuators' angles over each experiment (the driven states).

    ``__call__(exp, t)`` returns the two axle angles (rad) at times ``t`` (s) by linear
    interpolation of a fine grid: the steering stage's own trajectory when there is one
    (:meth:`from_stage`: its grid holds every half step of the vehicle problems, so the
    values are exact there), else the steering sub-model integrated with RK4 from each
    log's first measured angles (:meth:`integrate`).
    """

    names = STEERING_STATES

    def __init__(self, t: Mapping[int, np.ndarray], x: Mapping[int, np.ndarray]) -> None:
        self.t, self.x = dict(t), dict(x)

    @classmethod
    def from_stage(cls, problem: ShootingProblem, w: np.ndarray, experiments: Sequence[Experiment], params: Params,
                   delay_s: float, *, level: int | str, step_s: float) -> "SteeringTrajectory":
        """From the steering stage's solution (logs it did not cover: :meth:`integrate`)."""
        deg = np.pi / 180.0
        t, x = {}, {}
        rows = [problem.channel_names.index(n) if n in problem.channel_names else None
                for n in ("front_axle_angle_deg", "rear_axle_angle_deg")]
        for s, (tt, Y, xend) in zip(problem.segments, problem.grid_outputs(w)):
            # a log's chains (several where the commands have a gap) one after another
            ang = np.vstack([Y[r] * deg if r is not None else np.zeros(tt.size) for r in rows])
            t.setdefault(s.exp, []).append(np.concatenate([tt, [tt[-1] + problem.h]]))
            x.setdefault(s.exp, []).append(np.hstack([ang, np.asarray(xend, float).reshape(2, 1)]))
        t = {i: np.concatenate(parts) for i, parts in t.items()}
        x = {i: np.hstack(parts) for i, parts in x.items()}
        missing = [i for i in range(len(experiments)) if i not in t]
        if missing:
            rest = cls.integrate(experiments, params, delay_s, {i: _first_angles(experiments[i]) for i in missing},
                                 level=level, step_s=step_s, only=missing)
            t.update(rest.t)
            x.update(rest.x)
        return cls(t, x)

    @classmethod
    def integrate(cls, experiments: Sequence[Experiment], params: Params, delay_s: float,
                  x0: Mapping[int, np.ndarray], *, level: int | str, step_s: float,
                  only: Sequence[int] | None = None) -> "SteeringTrajectory":
        """Integrate the steering sub-model over each log from start angles ``x0`` (rad)."""
        f, _ = submodel_function(level, states=STEERING_STATES)
        x = ca.SX.sym("x", 2)
        u = ca.SX.sym("u", 3)
        p = ca.SX.sym("p", len(PARAM_NAMES))
        xd = ca.SX(0, 1)
        h = float(step_s)
        k1, _ = f(x, u, xd, p)
        k2, _ = f(x + h / 2 * k1, u, xd, p)
        k3, _ = f(x + h / 2 * k2, u, xd, p)
        k4, _ = f(x + h * k3, u, xd, p)
        step = ca.Function("steer_step", [x, u, p], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
        t, xs = {}, {}
        pv = params.to_vector()
        for i, e in enumerate(experiments):
            if only is not None and i not in only:
                continue
            per = max(1, int(round(e.step_s / h)))
            n = e.t_grid.size * per
            U = np.repeat(e.u, per, axis=0).T  # (3, n): commands held over each period
            X = np.asarray(step.mapaccum("steer_run", n)(x0[i], U, pv))
            t[i] = e.t_grid[0] + delay_s + h * np.arange(n + 1)
            xs[i] = np.hstack([np.asarray(x0[i], float).reshape(2, 1), X])
        return cls(t, xs)

    def __call__(self, exp: int, t: np.ndarray) -> np.ndarray:
        tt, xx = self.t[exp], self.x[exp]
        return np.vstack([np.interp(t, tt, xx[j]) for j in range(2)])


def window_segments(e: Experiment, index: int, windows: Sequence[tuple[float, float]], M: int,
                    min_intervals: int = 1, max_chain_s: float | None = None) -> list[Segment]:
    """The shooting chains of experiment ``e`` (number ``index``) over time ``windows`` (s):
    each window's whole intervals of ``M`` grid cells, a chain of its own, cut into
    chains of at most ``max_chain_s`` (None: uncut)."""
    segs = []
    most = None if max_chain_s is None else max(1, int(round(max_chain_s / (M * e.step_s))))
    for a, b in windows:
        k0 = int(np.ceil(a / e.step_s - 1e-9))
        k1 = min(int(np.floor(b / e.step_s + 1e-9)), e.t_grid.size - 1)
        n_int = (k1 - k0) // M
        if n_int < min_intervals:
            continue
        # equal chains, none longer than max_chain_s
        parts = 1 if most is None else -(-n_int // most)
        edges = np.round(np.linspace(0, n_int, parts + 1)).astype(int)
        for j0, j1 in zip(edges[:-1], edges[1:]):
            if j1 - j0 >= min_intervals:
                segs.append(Segment(index, k0 + int(j0) * M, int(j1 - j0)))
    return segs


def vehicle_segments(experiments: Sequence[Experiment], M: int, min_speed_mps: float,
                     min_duration_s: float = 2.0, max_chain_s: float | None = None) -> list[Segment]:
    """The shooting segments of the vehicle stages: the windows where each log moves.

    Below ``min_speed_mps`` the tyres' low-speed damping makes the model stiff (and a
    standing tractor tells nothing about its dynamics), so those stretches are left out;
    each window is a chain with its own free initial state, none spans a gap of the
    commands (:attr:`Experiment.gaps`), and none is longer than ``max_chain_s``: a
    tractor that is not the model drifts away from it along a chain (the GNSS
    positions integrate every small mismatch), and a fresh initial state every so
    often keeps the fit's residuals, and so its Gauss-Newton steps, near the noise.
    """
    return [seg for i, e in enumerate(experiments)
            for seg in window_segments(e, i, e.moving_windows(min_speed_mps, min_duration_s), M, min_intervals=2,
                                       max_chain_s=max_chain_s)]


@dataclass(frozen=True)
class VehicleModel:
    """The model of the vehicle stages and what it takes from the bus.

    Attributes
    ----------
    level : int or str
        Model level.
    options : ModelOptions
        With ``torque_input`` the engine's indicated torque is the measured one
        (:meth:`Experiment.torque_cells_nm`), not the model engine's.
    ratio_driven : bool
        The DriveSpeedRatio is the measured one (a driven state), not the model CVT's.
    steering : SteeringTrajectory or None
        The axle angles are the steering stage's fitted trajectory (driven states), not
        decision variables.
    """

    level: int | str
    options: ModelOptions = DEFAULT_OPTIONS
    ratio_driven: bool = False
    steering: "SteeringTrajectory | None" = None

    @property
    def measured_channels(self) -> tuple[str, ...]:
        """The channels that are inputs here, so compare nothing."""
        return (("engine_torque_pct",) if self.options.torque_input else ()) + \
            (("drive_speed_ratio",) if self.ratio_driven else ()) + \
            (STAGE_CHANNELS["steering"] if self.steering is not None else ())

    def driven(self, experiments: Sequence[Experiment]) -> dict[str, Any] | None:
        """The ShootingProblem's ``driven`` states: the fitted axle angles and the measured
        ratio, those that are driven."""
        names = (STEERING_STATES if self.steering is not None else ()) + \
            (("drive_speed_ratio",) if self.ratio_driven else ())
        if not names:
            return None
        steering = self.steering

        def trajectory(i: int, t: np.ndarray) -> np.ndarray:
            rows = [steering(i, t)] if steering is not None else []
            if self.ratio_driven:
                rows.append(experiments[i].channels["drive_speed_ratio"].at(t)[None, :])
            return np.vstack(rows)

        return {"names": names, "trajectory": trajectory}


def measured_drive_model(experiments: Sequence[Experiment], level: int | str,
                         engine: EngineMap = DEFAULT_ENGINE) -> tuple[VehicleModel, list[str]]:
    """The vehicle stages' model: at the dynamic levels torque-driven where every log has
    the engine torque in Nm and the engine speed, the ratio driven as well where every
    log has the DriveSpeedRatio; else the model's own powertrain with ``engine``.  With
    the warnings that say what falls back to the model's own engine or CVT.

    The kinematic level's rigid drive ties the vehicle's speed to the engine's through
    the ratio's own rate, which a measured ratio does not give: it keeps the model's
    powertrain, with ``engine`` (the identified one).
    """
    warnings = []
    dynamic = level_of(level) >= 2
    torque = dynamic and all(e.has_torque and "engine_speed_rpm" in e.channels for e in experiments)
    if dynamic and not torque:
        names = ", ".join(e.name for e in experiments if not e.has_torque or "engine_speed_rpm" not in e.channels)
        warnings.append(f"{names}: no engine torque in Nm (EEC1 with EC1) or engine speed: the vehicle stages take "
                        "the engine's torque from the model's engine, so the mass and the driveline rest on its "
                        "full-load curve")
    ratio = torque and all("drive_speed_ratio" in e.channels for e in experiments)
    if torque and not ratio:
        warnings.append("a log has no DriveSpeedRatio: the vehicle stages take the CVT's ratio from the model's "
                        "strategy")
    return VehicleModel(level, ModelOptions(engine=engine, torque_input=torque), ratio), warnings


def vehicle_problem(
    experiments: Sequence[Experiment],
    segments: Sequence[Segment],
    params: Params,
    names: Sequence[str],
    channels: Sequence[str],
    model: VehicleModel,
    *,
    delay_s: float,
    M: int,
    n_sub: int,
    huber_k: float | None,
    priors: Mapping[str, tuple[float, float]],
    threads: int = 1,
    free_delay: bool = False,
) -> ShootingProblem:
    """The shooting problem of a vehicle stage: the whole model, steering states included.

    With ``free_delay`` the command delay (built around ``delay_s``) is estimated along:
    it moves the vehicle parameters (the CVT's ratio rate by several of its standard
    deviations per tenth of a millisecond), so its uncertainty must be part of theirs.

    The steering states stay decision variables (started on the steering stage's
    trajectory by the caller) rather than being driven by the fitted trajectory: inside
    the deadband an axle holds whatever angle it stopped at, and a thousandth of a
    degree there bends a long straight run by decimetres, which the GNSS sees far
    better than the axle angle sensor.  The channels that ``model`` takes as inputs are
    not compared.
    """
    names = tuple(n for n in PARAM_NAMES if n in names)
    channels = tuple(c for c in channels if c not in model.measured_channels)
    return ShootingProblem(
        experiments, segments, model.level, ParamSpace(names, params.to_vector()), channels, M=M, n_sub=n_sub,
        delay_s=delay_s, free_delay=free_delay, huber_k=huber_k, priors=priors, threads=threads,
        driven=model.driven(experiments), model_options=model.options)
