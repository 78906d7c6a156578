"""The vehicle models, written once with CasADi symbols: ``model_function(level)``.

Levels (docs/model.md):

1. ``kinematic``: single track with independently steered front and rear axles, no
   slip.  Reference point: the rear-axle centre, whose velocity points along the rear
   wheels (angle ``delta_r`` to the body axis) at the rear wheels' rolling speed.
2. ``dynamic-linear``: single track with body velocities ``vx, vy`` at the CoG, yaw
   rate, linear lateral tyres per axle (low-speed-safe slip, :mod:`gtrac_id.model.tyre`),
   a longitudinal slip coupling of the driven wheels through an ideal inter-axle
   differential (``front_drive_torque_share``) whose slip stiffness is the axles'
   cornering stiffnesses together (an isotropic tyre, as at level 3), rolling resistance
   and a friction circle per axle (static axle loads).
3. ``dynamic-lugre``: level 2 with a lumped LuGre tyre per axle (lateral and
   longitudinal bristle states), a quasi-static longitudinal load transfer, the same
   inter-axle split (each axle with its own slip, as an ideal differential shares them)
   and the same friction circle on the dynamic loads (:func:`dynamic_lugre`).

At levels 2 and 3 the drive force acts along the steered wheels, so a steered driven
axle's traction has a lateral component in the body frame; :func:`axle_forces_function`
gives the per-axle forces.  Level 2 reports the carrier's single slip on both axles'
wheel speeds; level 3 reports each axle's own.

Frames (ISO 8855): ``x`` east, ``y`` north, ``yaw`` counter-clockwise from east (rad);
compass heading = 90 - yaw (deg).  Positions are those of the rear-axle centre.

Every level has the steering actuators of :mod:`gtrac_id.model.steering` and the
powertrain of :mod:`gtrac_id.model.powertrain` (engine speed and DriveSpeedRatio states).

Vectors of ``f(x, u, p) -> (xdot, y)``:

- ``x``: :func:`state_names` (level 1: 7 states, level 2: 10, level 3: 14); angles in rad,
  engine speed in rad/s.
- ``u``: :data:`INPUT_NAMES`, shape (3,): front and rear axle angle commands (deg), signed
  speed command (m/s, negative in reverse).
- ``p``: :data:`~gtrac_id.model.params.PARAM_NAMES`, shape (29,).
- ``y``: :data:`OUTPUT_NAMES`, shape (20,), in the canonical channel units of docs/formats.md.
  ``drive_speed_ratio`` is the CVT's ratio state: rear wheel over engine angular speed
  at level 1; at level 2 the ratio of the inter-axle differential's carrier, which equals
  rear wheel over engine speed when driving straight (in a turn the rear wheels run
  slower than the carrier, the front ones faster).  With
  ``ModelOptions(transmission="stepped")`` it is the stepped box's ratio, and
  :func:`gtrac_id.model.powertrain.gear_of_ratio` gives the gear (DriveStatus CurrentGear).
  ``heading_deg`` and ``course_deg`` are unwrapped (continuous, not reduced mod 360) so
  that they stay differentiable; :func:`gtrac_id.model.integrate.simulate` wraps them.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import cache
from typing import Any

import casadi as ca

from gtrac_id.errors import UsageError
import gtrac_id.model.powertrain as pt
from gtrac_id.model.params import MODEL_NAMES, PARAM_NAMES, TRANSMISSIONS
from gtrac_id.model.smooth import softplus
from gtrac_id.model.steering import steer_rate
from gtrac_id.model.tyre import (
    friction_circle,
    lugre_rate,
    slip_angle,
    stribeck,
    to_body,
    wheel_frame,
)

__all__ = [
    "AXLE_FORCE_NAMES",
    "DEFAULT_OPTIONS",
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "TORQUE_INPUT_NAME",
    "STATE_NAMES",
    "G",
    "ModelOptions",
    "axle_forces_function",
    "level_of",
    "model_function",
    "state_names",
]

G = 9.81
DEG = math.pi / 180.0

INPUT_NAMES: tuple[str, ...] = ("front_axle_angle_cmd_deg", "rear_axle_angle_cmd_deg", "speed_cmd_mps")
#: The fourth input of ``ModelOptions(torque_input=True)``: the engine's indicated torque, Nm.
TORQUE_INPUT_NAME = "engine_torque_nm"

OUTPUT_NAMES: tuple[str, ...] = (
    "front_axle_angle_deg",
    "rear_axle_angle_deg",
    "yaw_rate_dps",
    "ground_speed_mps",  # signed longitudinal speed of the rear-axle centre (radar)
    "wheel_speed_mps",  # rear wheels' circumferential speed, signed
    "engine_speed_rpm",
    "engine_torque_pct",  # indicated torque, % of ENGINE_REFERENCE_TORQUE_NM
    "drive_speed_ratio",  # the CVT ratio state (level 2: at the inter-axle differential)
    "front_wheel_speed_radps",
    "rear_wheel_speed_radps",
    "x_m",  # rear-axle centre
    "y_m",
    "heading_deg",  # compass, unwrapped
    "course_deg",  # compass course of the GNSS antenna, unwrapped
    "sog_mps",  # speed over ground of the antenna
    "ax_mps2",  # body-frame acceleration (level 1: rear-axle centre; level 2: CoG)
    "ay_mps2",
    "curvature_per_m",  # yaw rate / ground speed, ISO sign (positive left)
    "antenna_x_m",
    "antenna_y_m",
)

STATE_NAMES: dict[int, tuple[str, ...]] = {
    1: ("x_m", "y_m", "yaw_rad", "front_axle_angle_rad", "rear_axle_angle_rad",
        "engine_speed_radps", "drive_speed_ratio"),
    2: ("x_m", "y_m", "yaw_rad", "vx_mps", "vy_mps", "yaw_rate_radps",
        "front_axle_angle_rad", "rear_axle_angle_rad", "engine_speed_radps", "drive_speed_ratio"),
    3: ("x_m", "y_m", "yaw_rad", "vx_mps", "vy_mps", "yaw_rate_radps",
        "front_axle_angle_rad", "rear_axle_angle_rad", "engine_speed_radps", "drive_speed_ratio",
        "lugre_zx_front_m", "lugre_zy_front_m", "lugre_zx_rear_m", "lugre_zy_rear_m"),
}


@dataclass(frozen=True)
class ModelOptions:
    """Numerical settings of the model that are not physical parameters.

    Attributes
    ----------
    low_speed_mps : float
        ``v_eps`` of the slip denominators (m/s): below it tyres act as dampers.
    sign_speed_mps : float
        Width of the smooth sign of rolling resistance, m/s.
    cog_height_m : float
        Level 3: CoG height for the longitudinal load transfer, m (not a canonical
        parameter; a 5 t tractor's CoG is about 0.9-1.1 m above ground).
    transmission : str
        ``"cvt"`` (default: the power-split CVT) or ``"stepped"`` (the powershift box of
        ``gear_ratios``, :func:`gtrac_id.model.powertrain.stepped_ratio_rate`).  The state
        and output vectors are the same; ``drive_speed_ratio`` is then the box's ratio,
        and :func:`gtrac_id.model.powertrain.gear_of_ratio` gives the gear number.
    gear_ratios : tuple of float
        Stepped box: overall rear wheel over engine speed ratios, increasing
        (default :data:`gtrac_id.model.powertrain.GEAR_RATIOS`, 16 speeds).
    upshift_rpm, downshift_rpm : float
        Stepped box: shift up above, down below these engine speeds; ``upshift_rpm /
        downshift_rpm`` must exceed the largest step between neighbouring gears.
    shift_time_constant_s : float
        Stepped box: time constant of the ratio's approach to the selected gear's.
    shift_rate_per_s : float
        Stepped box: relative ratio-rate limit, 1/s (at most this times the ratio per
        second: a 22 % step in about 0.1 s at 2/s, plus the first-order tail);
        ``cvt_ratio_rate_per_s`` is not used by the stepped box.
    engine : EngineMap
        The engine: full-load curve, governor, friction
        (:class:`gtrac_id.model.powertrain.EngineMap`; default the built-in engine).
    torque_input : bool
        The engine's indicated torque is a fourth input, Nm (:data:`TORQUE_INPUT_NAME`:
        EEC1's actual percent torque times EC1's reference torque, as the bus measures
        it) in place of the governor and the full-load curve: what the fit's vehicle
        stages use, so that an engine unlike the model's cannot pull the vehicle's
        parameters.  The engine speed still follows from the torque balance.
    """

    low_speed_mps: float = 0.3
    sign_speed_mps: float = 0.05
    cog_height_m: float = 1.0
    transmission: str = "cvt"
    gear_ratios: tuple[float, ...] = pt.GEAR_RATIOS
    upshift_rpm: float = 2100.0
    downshift_rpm: float = 1500.0
    shift_time_constant_s: float = 0.05
    shift_rate_per_s: float = 2.0
    engine: pt.EngineMap = pt.DEFAULT_ENGINE
    torque_input: bool = False

    def __post_init__(self) -> None:
        # a tuple, so that the options stay hashable (the built functions are cached)
        object.__setattr__(self, "gear_ratios", tuple(float(r) for r in self.gear_ratios))


#: The default numerical settings.
DEFAULT_OPTIONS = ModelOptions()


def level_of(level: int | str) -> int:
    """The level number of ``level`` (1, 2, 3 or a name of :data:`~gtrac_id.model.params.MODEL_NAMES`)."""
    if isinstance(level, str):
        for k, name in MODEL_NAMES.items():
            if level in (name, str(k)):
                return k
        raise UsageError(f"unknown model '{level}' (expected {', '.join(MODEL_NAMES.values())})")
    if level not in MODEL_NAMES:
        raise UsageError(f"unknown model level {level} (expected 1, 2 or 3)")
    return int(level)


def state_names(level: int | str) -> tuple[str, ...]:
    """The state vector's names of ``level``."""
    lv = level_of(level)
    if lv not in STATE_NAMES:
        raise UsageError(f"model level {lv} ({MODEL_NAMES[lv]}) is not implemented yet")
    return STATE_NAMES[lv]


def _params(p: Any) -> dict[str, Any]:
    return {name: p[i] for i, name in enumerate(PARAM_NAMES)}


def _steering(P: dict[str, Any], df: Any, dr: Any, u: Any) -> tuple[Any, Any]:
    ddf = steer_rate(df, u[0] * DEG, P["steer_time_constant_front_s"], P["steer_rate_limit_front_deg_s"] * DEG,
                     P["steer_deadband_deg"] * DEG, P["steer_limit_front_deg"] * DEG)
    ddr = steer_rate(dr, u[1] * DEG, P["steer_time_constant_rear_s"], P["steer_rate_limit_rear_deg_s"] * DEG,
                     P["steer_deadband_deg"] * DEG, P["steer_limit_rear_deg"] * DEG)
    return ddf, ddr


def _engine(P: dict[str, Any], we: Any, rho: Any, u: Any,
            options: ModelOptions = DEFAULT_OPTIONS, load_nm: Any = None) -> dict[str, Any]:
    """The engine and transmission terms; ``u`` the input vector; ``load_nm``: the
    driveline's torque at the crankshaft, Nm, for the stepped box's speed control (the
    CVT does not use it)."""
    vcmd, engine = u[2], options.engine
    if options.transmission == "stepped":
        ratios = tuple(float(r) for r in options.gear_ratios)
        w_set = pt.stepped_engine_speed_setpoint(vcmd, rho, P["rolling_radius_m"], ratios, engine)
        if load_nm is not None:
            w_set = pt.droop_compensated_setpoint(w_set, load_nm, P["engine_torque_scale"], engine)
    else:
        w_set = pt.engine_speed_setpoint(vcmd, engine)
    t_fr = pt.friction_torque_nm(we, engine)
    if options.torque_input:
        t_ind = u[3]
    else:
        thr = pt.governor_throttle(we, w_set, engine)
        t_ind = thr * (pt.full_load_torque_nm(we, engine) * P["engine_torque_scale"] + t_fr)
    if options.transmission == "stepped":
        drho = pt.stepped_ratio_rate(rho, we, vcmd, P["rolling_radius_m"], ratios, options.upshift_rpm,
                                     options.downshift_rpm, options.shift_time_constant_s,
                                     options.shift_rate_per_s)
    else:
        drho = pt.cvt_ratio_rate(rho, we, vcmd, w_set, P["rolling_radius_m"], P["cvt_ratio_rate_per_s"])
    return {"t_e": t_ind - t_fr, "t_ind": t_ind, "drho": drho}


def _outputs(P: dict[str, Any], *, x: Any, y: Any, yaw: Any, r: Any, u_r: Any, v_r: Any, df: Any,
             dr: Any, we: Any, rho: Any, t_ind: Any, ax: Any, ay: Any, front_w: Any, rear_w: Any) -> Any:
    """The output vector from the rear-axle-centre motion (``u_r, v_r``: body velocity).

    ``front_w`` and ``rear_w`` are the wheels' angular speeds, rad/s.
    """
    R = P["rolling_radius_m"]
    axm, aym = P["antenna_x_m"], P["antenna_y_m"]
    u_a, v_a = u_r - r * aym, v_r + r * axm
    cy, sy = ca.cos(yaw), ca.sin(yaw)
    heading = 90.0 - yaw / DEG
    out = {
        "front_axle_angle_deg": df / DEG,
        "rear_axle_angle_deg": dr / DEG,
        "yaw_rate_dps": r / DEG,
        "ground_speed_mps": u_r,
        "wheel_speed_mps": rear_w * R,
        "engine_speed_rpm": we * pt.RPM_PER_RAD_S,
        "engine_torque_pct": 100.0 * t_ind / pt.ENGINE_REFERENCE_TORQUE_NM,
        "drive_speed_ratio": rho,
        "front_wheel_speed_radps": front_w,
        "rear_wheel_speed_radps": rear_w,
        "x_m": x,
        "y_m": y,
        "heading_deg": heading,
        # (at standstill the course means nothing; the 1e-6 keeps its gradient finite)
        "course_deg": heading - ca.atan2(v_a, u_a + 1e-6) / DEG,
        "sog_mps": ca.sqrt(u_a * u_a + v_a * v_a + 1e-12),
        "ax_mps2": ax,
        "ay_mps2": ay,
        "curvature_per_m": r * u_r / (u_r * u_r + 1e-4),
        "antenna_x_m": x + cy * axm - sy * aym,
        "antenna_y_m": y + sy * axm + cy * aym,
    }
    return ca.vertcat(*[out[n] for n in OUTPUT_NAMES])


def kinematic(xs: Any, u: Any, p: Any, options: ModelOptions = DEFAULT_OPTIONS) -> tuple[Any, Any]:
    """Level 1 right-hand side: ``(xdot, y)`` of state ``xs`` (7,), input ``u`` (3,), parameters ``p`` (29,)."""
    P = _params(p)
    x, y, yaw, df, dr, we, rho = (xs[i] for i in range(7))
    m, L, R, eta = P["mass_kg"], P["wheelbase_m"], P["rolling_radius_m"], P["driveline_efficiency"]
    ddf, ddr = _steering(P, df, dr, u)
    v = rho * we * R  # rear-axle centre speed, along the rear wheels
    f_roll = P["rolling_resistance_coeff"] * m * G * ca.tanh(v / options.sign_speed_mps)
    # (the steady load, for the stepped box's speed control)
    e = _engine(P, we, rho, u, options, load_nm=rho * R * f_roll / eta)
    # Rigid CVT and no slip: J_e*dwe = T_e - rho/eta * (wheel torque), with the wheel
    # torque m R^2 d(rho*we)/dt + R F_roll; solved for dwe.
    dwe = (e["t_e"] - rho / eta * (m * R * R * e["drho"] * we + R * f_roll)) / (
        P["engine_inertia_kgm2"] + m * R * R * rho * rho / eta)
    r = v * ca.cos(dr) * (ca.tan(df) - ca.tan(dr)) / L
    xdot = ca.vertcat(v * ca.cos(yaw + dr), v * ca.sin(yaw + dr), r, ddf, ddr, dwe, e["drho"])
    dv = R * (e["drho"] * we + rho * dwe)
    u_r, v_r = v * ca.cos(dr), v * ca.sin(dr)
    ax = dv * ca.cos(dr) - v * ca.sin(dr) * (ddr + r)
    ay = dv * ca.sin(dr) + v * ca.cos(dr) * (ddr + r)
    yout = _outputs(P, x=x, y=y, yaw=yaw, r=r, u_r=u_r, v_r=v_r, df=df, dr=dr, we=we, rho=rho,
                    t_ind=e["t_ind"], ax=ax, ay=ay, front_w=wheel_frame(u_r, v_r + L * r, df)[0] / R,
                    rear_w=rho * we)
    return xdot, yout


#: The per-axle forces of :func:`axle_forces_function` (levels 2 and 3), in the axle's
#: wheel frame (x along the steered wheels, y to their left), N, and slip velocities, m/s.
AXLE_FORCE_NAMES: tuple[str, ...] = (
    "drive_front_n",  # traction of the front tyres (before rolling resistance)
    "drive_rear_n",
    "fx_front_n",  # longitudinal tyre force: traction less rolling resistance
    "fx_rear_n",
    "fy_front_n",  # lateral tyre force
    "fy_rear_n",
    "fz_front_n",  # normal load (level 3: with the load transfer)
    "fz_rear_n",
    "slip_front_mps",  # longitudinal slip velocity: circumferential minus wheel-plane speed
    "slip_rear_mps",
)


def _record(forces: dict[str, Any] | None, axle: str, drive: Any, fx: Any, fy: Any, fz: Any, slip: Any) -> None:
    if forces is not None:
        name = {"f": "front", "r": "rear"}[axle]
        forces.update({f"drive_{name}_n": drive, f"fx_{name}_n": fx, f"fy_{name}_n": fy, f"fz_{name}_n": fz,
                       f"slip_{name}_mps": slip})


def axle_forces_function(level: int | str = 2, options: ModelOptions = DEFAULT_OPTIONS) -> ca.Function:
    """The tyre forces of each axle as ``casadi.Function('axle_forces', [x, u, p], [f])``.

    For diagnostics and tests: the same expressions as :func:`model_function` (levels 2
    and 3 only), ``f`` of shape (10,) in :data:`AXLE_FORCE_NAMES` order.
    """
    return _build_forces(level_of(level), options)


@cache
def _build_forces(lv: int, options: ModelOptions) -> ca.Function:
    if lv not in (2, 3):
        raise UsageError(f"model level {lv} has no tyre forces (levels 2 and 3 have)")
    xs = ca.SX.sym("x", len(state_names(lv)))
    u = ca.SX.sym("u", len(INPUT_NAMES) + options.torque_input)
    p = ca.SX.sym("p", len(PARAM_NAMES))
    forces: dict[str, Any] = {}
    {2: dynamic_linear, 3: dynamic_lugre}[lv](xs, u, p, options, forces)
    return ca.Function("axle_forces", [xs, u, p], [ca.vertcat(*[forces[n] for n in AXLE_FORCE_NAMES])],
                       ["x", "u", "p"], ["f"])


def _single_track(
    P: dict[str, Any],
    xs: Any,
    fx_b: dict[str, Any],
    fy_b: dict[str, Any],
    f_drive: Any,
    ddf: Any,
    ddr: Any,
    e: dict[str, Any],
    wheel: dict[str, Any],
    slip_v: Any | dict[str, Any],
    extra_rates: tuple = (),
) -> tuple[Any, Any]:
    """The rigid body of levels 2 and 3, once: from the body-frame axle forces to ``(xdot, y)``.

    ``fx_b``/``fy_b``: forces of the front ("f") and rear ("r") axle in the body frame, N;
    ``f_drive``: the drive force the engine sees, N; ``ddf``/``ddr``: axle angle rates;
    ``e``: the engine terms; ``wheel``: wheel-plane velocities; ``slip_v``: the drive slip
    velocity, m/s, common to both axles or a dict per axle ("f", "r"); ``extra_rates``:
    the rates of the level's own states (LuGre bristles).
    """
    slip = slip_v if isinstance(slip_v, dict) else {"f": slip_v, "r": slip_v}
    x, y, yaw, vx, vy, r, df, dr, we, rho = (xs[i] for i in range(10))
    m, L, R, eta = P["mass_kg"], P["wheelbase_m"], P["rolling_radius_m"], P["driveline_efficiency"]
    lf = P["cog_to_front_axle_m"]
    lr = L - lf
    fx, fy = fx_b["f"] + fx_b["r"], fy_b["f"] + fy_b["r"]
    dvx = fx / m + vy * r
    dvy = fy / m - vx * r
    dr_ = (lf * fy_b["f"] - lr * fy_b["r"]) / P["yaw_inertia_kgm2"]
    dwe = (e["t_e"] - rho * R * f_drive / eta) / P["engine_inertia_kgm2"]
    cy, sy = ca.cos(yaw), ca.sin(yaw)
    v_r = vy - lr * r
    xdot = ca.vertcat(cy * vx - sy * v_r, sy * vx + cy * v_r, r, dvx, dvy, dr_, ddf, ddr, dwe, e["drho"], *extra_rates)
    yout = _outputs(P, x=x, y=y, yaw=yaw, r=r, u_r=vx, v_r=v_r, df=df, dr=dr, we=we, rho=rho,
                    t_ind=e["t_ind"], ax=fx / m, ay=fy / m, front_w=(wheel["f"][0] + slip["f"]) / R,
                    rear_w=(wheel["r"][0] + slip["r"]) / R)
    return xdot, yout


def dynamic_linear(xs: Any, u: Any, p: Any, options: ModelOptions = DEFAULT_OPTIONS,
                   forces: dict[str, Any] | None = None) -> tuple[Any, Any]:
    """Level 2 right-hand side: ``(xdot, y)`` of state ``xs`` (10,), input ``u`` (3,), parameters ``p`` (29,).

    ``forces``, if given a dict, receives the per-axle forces (see :data:`AXLE_FORCE_NAMES`).
    """
    P = _params(p)
    x, y, yaw, vx, vy, r, df, dr, we, rho = (xs[i] for i in range(10))
    m, L, R = P["mass_kg"], P["wheelbase_m"], P["rolling_radius_m"]
    lf = P["cog_to_front_axle_m"]
    lr = L - lf
    ddf, ddr = _steering(P, df, dr, u)
    veps = options.low_speed_mps
    # the tyres' longitudinal slip stiffness is their cornering stiffness (an isotropic
    # tyre, as level 3's LuGre bristles are: both levels agree at small slip)
    c_x = P["cornering_stiffness_front_n_per_rad"] + P["cornering_stiffness_rear_n_per_rad"]
    w_speed = rho * we * R  # circumferential speed of the driven wheels (lead ratio 1)
    share = P["front_drive_torque_share"]
    fz = {"f": m * G * lr / L, "r": m * G * lf / L}
    axles = {"f": (vx, vy + lf * r, df, P["cornering_stiffness_front_n_per_rad"], share),
             "r": (vx, vy - lr * r, dr, P["cornering_stiffness_rear_n_per_rad"], 1 - share)}
    wheel = {k: wheel_frame(ua, va, d) for k, (ua, va, d, _, _) in axles.items()}
    # An ideal inter-axle differential splits the drive force by front_drive_torque_share;
    # the slip is that of the share-weighted wheel-plane speed (no wind-up in turns).
    u_ref = share * wheel["f"][0] + (1 - share) * wheel["r"][0]
    slip_v = w_speed - u_ref  # the slip velocity, taken as the same at both axles
    f_total = c_x * (w_speed - u_ref) / ca.sqrt(u_ref * u_ref + veps * veps)
    fx_b, fy_b, f_drive = {}, {}, 0
    for k, (ua, va, d, c_alpha, s) in axles.items():
        u_w, v_w = wheel[k]
        fy_w = c_alpha * slip_angle(u_w, v_w, veps)
        drive = s * f_total
        roll = P["rolling_resistance_coeff"] * fz[k] * ca.tanh(u_w / options.sign_speed_mps)
        fx_w = drive - roll
        scale = friction_circle(fx_w, fy_w, P["tyre_friction_coeff"] * fz[k])
        f_drive = f_drive + scale * drive
        fx_b[k], fy_b[k] = to_body(scale * fx_w, scale * fy_w, d)
        _record(forces, k, scale * drive, scale * fx_w, scale * fy_w, fz[k], slip_v)
    # (the tyres do not depend on the engine terms: the drive's torque feeds them forward)
    e = _engine(P, we, rho, u, options, load_nm=rho * R * f_drive / P["driveline_efficiency"])
    return _single_track(P, xs, fx_b, fy_b, f_drive, ddf, ddr, e, wheel, slip_v)


def _secant_stiffness(z: tuple[Any, Any], g: Any, s0: Any, s2: Any, kappa_u: Any, circle: Any) -> Any:
    """Steady-state secant slip stiffness of a LuGre axle per unit load, s/m, from its
    bristle state alone (no slip velocity, so no algebraic loop).

    In steady state ``z = v / (s0 |v| / g + kappa_u)`` in both directions, so
    ``|z| / |v| = (1 - s0 |z| / g) / kappa_u`` and the force per load per slip velocity
    is ``s0 |z| / |v| + s2``, times the friction circle's factor ``circle``.  The factor
    ``1 - s0 |z| / g`` is floored smoothly at about 1.5 % (a transient may push ``|z|``
    past ``g / s0``), so the stiffness stays positive.
    """
    zmag = ca.sqrt(z[0] * z[0] + z[1] * z[1] + 1e-12)
    grip = softplus(1.0 - s0 * zmag / g, 0.02) + 1e-3
    return (s0 * grip / kappa_u + s2) * circle


def dynamic_lugre(xs: Any, u: Any, p: Any, options: ModelOptions = DEFAULT_OPTIONS,
                  forces: dict[str, Any] | None = None) -> tuple[Any, Any]:
    """Level 3 right-hand side: ``(xdot, y)`` of state ``xs`` (14,), input ``u`` (3,), parameters ``p`` (29,).

    Level 2 with a lumped LuGre tyre per axle (bristle deflections ``z_x, z_y``, m) in
    place of the linear lateral tyre and the longitudinal slip coupling, and a
    quasi-static longitudinal load transfer.  The contact-patch constant ``kappa`` of
    each axle is set so that the small-slip lateral stiffness equals that axle's
    ``cornering_stiffness_*`` (``kappa = sigma0 Fz_static / C``): at small slip level 3
    reproduces level 2's linear tyres; at large slip the force tends to
    ``Fz (g(v) + sigma2 v)``, the Stribeck friction.

    Drive (an ideal inter-axle differential that sends ``front_drive_torque_share`` of
    the drive torque to the front axle, wheel inertia neglected): the axles' slip
    velocities ``s_f, s_r`` obey the differential's kinematics ``share s_f + (1 - share)
    s_r = s`` (``s``: the drive's circumferential speed minus the share-weighted
    wheel-plane speed, as at level 2) and split the force as ``k_f s_f : k_r s_r = share
    : 1 - share``, with ``k`` each axle's steady-state secant slip stiffness at its
    current bristle deflection, load and friction circle (:func:`_secant_stiffness`).
    So in a steady state with the tyres gripping the front axle carries ``share`` of
    the traction (within 0.5 % under full throttle); while one axle spins, the spinning
    axle limits the other as in an open differential, and the split drifts by a few per
    cent (0.46-0.49 for a share of 0.5: the secant stiffness takes the Stribeck level at
    the common slip, not at the axle's own); during a bristle transient it is approximate.  Each axle's
    combined force (traction less rolling resistance, and lateral) is then limited by
    the friction circle ``tyre_friction_coeff * Fz`` (:func:`~gtrac_id.model.tyre.friction_circle`)
    as at level 2, on the dynamic load.  The wheel-frame traction of a steered axle turns
    with the axle, so it has a lateral component in the body frame.

    Load transfer: ``dFz = h m a_x / L`` (``h`` = ``options.cog_height_m``) with
    ``m a_x`` the body-x ground force estimated from the state: each axle's steady-state
    traction ``sigma0 z_x`` per load less its rolling resistance, in its friction circle,
    turned into the body frame, on the transferred loads (solved in closed form).

    ``forces``, if given a dict, receives the per-axle forces (see :data:`AXLE_FORCE_NAMES`).
    """
    P = _params(p)
    x, y, yaw, vx, vy, r, df, dr, we, rho = (xs[i] for i in range(10))
    z = {"f": (xs[10], xs[11]), "r": (xs[12], xs[13])}
    m, L, R = P["mass_kg"], P["wheelbase_m"], P["rolling_radius_m"]
    lf = P["cog_to_front_axle_m"]
    lr = L - lf
    ddf, ddr = _steering(P, df, dr, u)
    veps = options.low_speed_mps
    share = P["front_drive_torque_share"]
    mu, crr = P["tyre_friction_coeff"], P["rolling_resistance_coeff"]
    s0, s1, s2 = P["lugre_sigma0_per_m"], P["lugre_sigma1_per_m"], P["lugre_sigma2_s_per_m"]
    fz0 = {"f": m * G * lr / L, "r": m * G * lf / L}
    c_alpha = {"f": P["cornering_stiffness_front_n_per_rad"], "r": P["cornering_stiffness_rear_n_per_rad"]}
    axles = {"f": (vx, vy + lf * r, df), "r": (vx, vy - lr * r, dr)}
    wheel = {k: wheel_frame(ua, va, d) for k, (ua, va, d) in axles.items()}
    u_ref = share * wheel["f"][0] + (1 - share) * wheel["r"][0]
    slip_v = rho * we * R - u_ref
    roll_n = {k: crr * ca.tanh(wheel[k][0] / options.sign_speed_mps) for k in ("f", "r")}  # per load
    # Quasi-static longitudinal load transfer from the state: the body-x ground force per
    # load a_k of each axle (the bristles' steady traction less rolling resistance, in
    # the friction circle) on the loads it shifts, dFz = h/L sum(Fz_k a_k), solved in
    # closed form (the denominator floored smoothly: it nears 0 only at a wheelie).
    h_l = options.cog_height_m / L
    circle = {k: friction_circle(s0 * z[k][0] - roll_n[k], s0 * z[k][1], mu) for k in ("f", "r")}
    a_n = {k: circle[k] * to_body(s0 * z[k][0] - roll_n[k], s0 * z[k][1], axles[k][2])[0] for k in ("f", "r")}
    den_fz = 0.25 + softplus(1 + h_l * (a_n["f"] - a_n["r"]) - 0.25, 0.02)
    dfz = h_l * (fz0["f"] * a_n["f"] + fz0["r"] * a_n["r"]) / den_fz
    fz = {"f": fz0["f"] - dfz, "r": fz0["r"] + dfz}
    kappa_u, g, k_sec = {}, {}, {}
    for k in ("f", "r"):
        u_w, v_w = wheel[k]
        kappa_u[k] = s0 * fz0[k] / c_alpha[k] * ca.sqrt(u_w * u_w + veps * veps)
        # the Stribeck level at the common slip (the axles' own slips differ little in it)
        g_est = stribeck(ca.sqrt(slip_v * slip_v + v_w * v_w + 1e-6), P["lugre_mu_c"], P["lugre_mu_s"],
                         P["lugre_vs_mps"])
        k_sec[k] = fz[k] * _secant_stiffness(z[k], g_est, s0, s2, kappa_u[k], circle[k])
    # the ideal differential's slip velocities (see the docstring)
    den = share * share * k_sec["r"] + (1 - share) * (1 - share) * k_sec["f"]
    slip = {"f": slip_v * share * k_sec["r"] / den, "r": slip_v * (1 - share) * k_sec["f"] / den}
    fx_b, fy_b, f_drive, dz = {}, {}, 0, {}
    for k in ("f", "r"):
        u_w, v_w = wheel[k]
        vrx, vry = slip[k], -v_w
        v_rel = ca.sqrt(vrx * vrx + vry * vry + 1e-6)
        g[k] = stribeck(v_rel, P["lugre_mu_c"], P["lugre_mu_s"], P["lugre_vs_mps"])
        dzx = lugre_rate(z[k][0], vrx, v_rel, g[k], s0, kappa_u[k])
        dzy = lugre_rate(z[k][1], vry, v_rel, g[k], s0, kappa_u[k])
        dz[k] = (dzx, dzy)
        # friction force, wheel frame
        fx_t = fz[k] * (s0 * z[k][0] + s1 * dzx + s2 * vrx)
        fy_t = fz[k] * (s0 * z[k][1] + s1 * dzy + s2 * vry)
        roll = roll_n[k] * fz[k]
        scale = friction_circle(fx_t - roll, fy_t, mu * fz[k])
        f_drive = f_drive + scale * fx_t
        fx_b[k], fy_b[k] = to_body(scale * (fx_t - roll), scale * fy_t, axles[k][2])
        _record(forces, k, scale * fx_t, scale * (fx_t - roll), scale * fy_t, fz[k], slip[k])
    e = _engine(P, we, rho, u, options, load_nm=rho * R * f_drive / P["driveline_efficiency"])
    return _single_track(P, xs, fx_b, fy_b, f_drive, ddf, ddr, e, wheel, slip,
                         (dz["f"][0], dz["f"][1], dz["r"][0], dz["r"][1]))


def model_function(level: int | str = 1, options: ModelOptions = DEFAULT_OPTIONS) -> ca.Function:
    """The model as ``casadi.Function('f', [x, u, p], [xdot, y])`` (SX).

    Parameters
    ----------
    level : int or str
        1 / ``"kinematic"``, 2 / ``"dynamic-linear"`` or 3 / ``"dynamic-lugre"``.
    options : ModelOptions
        Numerical settings.

    Returns
    -------
    casadi.Function
        Inputs ``x`` (n_x,), ``u`` (3,), ``p`` (29,); outputs ``xdot`` (n_x,) and ``y``
        (20,); see the module docstring for the vectors.
    """
    return _build(level_of(level), options)


@cache
def _build(lv: int, options: ModelOptions) -> ca.Function:
    if options.transmission not in TRANSMISSIONS:
        raise UsageError(f"unknown transmission '{options.transmission}' (expected cvt or stepped)")
    if options.transmission == "stepped":
        ratios = [float(r) for r in options.gear_ratios]
        if not ratios or ratios[0] <= 0 or any(b <= a for a, b in itertools.pairwise(ratios)):
            raise UsageError("gear_ratios must be positive and increasing")
        step = max([b / a for a, b in itertools.pairwise(ratios)], default=1.0)
        if not options.upshift_rpm / options.downshift_rpm > step:
            raise UsageError(f"upshift_rpm / downshift_rpm must exceed the largest gear step {step:.3f}")
    try:
        options.engine.check()
    except ValueError as exc:
        raise UsageError(f"engine map: {exc}") from None
    names = state_names(lv)
    xs = ca.SX.sym("x", len(names))
    u = ca.SX.sym("u", len(INPUT_NAMES) + options.torque_input)
    p = ca.SX.sym("p", len(PARAM_NAMES))
    rhs = {1: kinematic, 2: dynamic_linear, 3: dynamic_lugre}[lv]
    xdot, yout = rhs(xs, u, p, options)
    return ca.Function("f", [xs, u, p], [xdot, yout], ["x", "u", "p"], ["xdot", "y"])
