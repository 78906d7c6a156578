"""Powertrain: engine full-load curve and droop governor, power-split CVT strategy.

The engine is described by an :class:`EngineMap`: its full-load (brake) torque curve as
a table of torque against engine speed, the governor's rated and idle set speeds and
droop, and the friction torque.  The default, :data:`DEFAULT_ENGINE`, is a 4.4 l
four-cylinder of 100 kW (136 hp) at 2200 rpm, the Lintrac 130's class:
:data:`FULL_LOAD_RPM` / :data:`FULL_LOAD_NM` (peak 540 Nm at 1400 rpm, 434 Nm = 100 kW
at rated speed, a 24 % torque rise typical of tractor engines).  An engine identified
from a tractor's logs (:func:`gtrac_id.ident.engine.identify_engine`) replaces it in the
twin.  The table is interpolated linearly with its corners rounded over
:data:`CURVE_CORNER_RPM` (smooth, so that it can be differentiated) and held flat beyond
its ends; ``engine_torque_scale`` multiplies it.

Governor (all-speed droop governor): the throttle (0..1) falls linearly from 1 at the
set speed to 0 at ``(1 + droop)`` times it.  Engine speed strategy: idle when the speed
command is zero, rated speed when driving.

CVT: the DriveSpeedRatio ``rho`` (rear wheel over engine angular speed) tracks the
ratio that gives the commanded speed at the current engine speed, with time constant
:data:`RATIO_TIME_CONSTANT_S`, at most ``cvt_ratio_rate_per_s`` per second, and backs
off when the engine is pulled below its set speed by more than :data:`LUG_MARGIN_RPM`
(the engine-speed strategy of a power-split CVT: the load is shed by the ratio, not by
stalling the engine).  ``rho`` passes through zero (geared neutral) into reverse.

Stepped transmission (the alternative, ``ModelOptions(transmission="stepped")``): a
powershift box of :data:`GEAR_RATIOS` (overall rear wheel over engine speed ratios) with
a launch clutch.  The same state ``rho`` then follows the ratio of the gear that an
engine-speed shift strategy selects (:func:`stepped_ratio_rate`): upshift when the
engine exceeds ``upshift_rpm``, downshift when it falls below ``downshift_rpm``.
Without a gear state, the strategy is written as a smooth staircase of the gearbox
output speed ``v_out = rho * omega * R`` with one smooth step per pair of neighbouring
gears; the step's threshold is the upshift speed ``rho_k * omega_up * R`` while ``rho``
is below the pair's geometric mid ratio and the downshift speed
``rho_{k+1} * omega_down * R`` once it is above (a smooth Schmitt trigger on the ratio
state itself: the hysteresis of the strategy).  Below first gear the launch clutch slips:
the target is the ratio that gives the commanded speed, clamped to the first gear's;
above the first gear's downshift speed the first gear is engaged whatever the command.
The engine speed that gives the commanded speed in the engaged gear (between idle and
rated) is the target of a speed control that trims the governor's set speed for the
load (:func:`droop_compensated_setpoint`), so the box holds a gear at part speed and the
wheel speed settles at the command, not up to ``DROOP`` above it.  ``rho`` approaches the
target with time constant ``shift_time_constant_s`` and at most ``shift_rate_per_s``
times the engaged ratio per second (a relative rate limit: a shift takes the same time
in every gear; ``cvt_ratio_rate_per_s``, an absolute limit fit for the CVT's slow sweep,
is not used by the stepped box).
Reverse mirrors the forward gears (shuttle); a command against the direction of travel
releases the gear, and the ratio passes through zero at the launch clutch's rate.  A caller gets the gear number from
``drive_speed_ratio`` with :func:`gear_of_ratio` (nearest gear ratio in log scale).

Engine percent torque is the *indicated* torque (brake torque plus friction) in percent
of :data:`ENGINE_REFERENCE_TORQUE_NM` (EC1, SPN 544), as J1939 defines SPN 513.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from gtrac_id.model.smooth import smooth_abs, smooth_clamp, smooth_sat, softplus

__all__ = [
    "CURVE_CORNER_RPM",
    "DEFAULT_ENGINE",
    "DROOP",
    "ENGINE_REFERENCE_TORQUE_NM",
    "FRICTION_NM",
    "FULL_LOAD_NM",
    "FULL_LOAD_RPM",
    "GEAR_RATIOS",
    "IDLE_RPM",
    "RATED_RPM",
    "RATIO_MAX",
    "RATIO_MIN",
    "RPM_PER_RAD_S",
    "EngineMap",
    "cvt_ratio_rate",
    "droop_compensated_setpoint",
    "engine_speed_setpoint",
    "friction_torque_nm",
    "full_load_torque_nm",
    "gear_of_ratio",
    "governor_throttle",
    "stepped_engine_speed_setpoint",
    "stepped_ratio_rate",
    "stepped_target_ratio",
]

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)

#: Nominal full-load brake torque curve of a 100 kW / 2200 rpm tractor engine.
FULL_LOAD_RPM = np.array([800.0, 1000.0, 1200.0, 1400.0, 1600.0, 1800.0, 2000.0, 2200.0, 2400.0])
FULL_LOAD_NM = np.array([330.0, 430.0, 505.0, 540.0, 532.0, 508.0, 472.0, 434.0, 380.0])
#: EC1 reference engine torque (SPN 544) of the built-in engine: its nominal peak.
ENGINE_REFERENCE_TORQUE_NM = 540.0
IDLE_RPM = 850.0
RATED_RPM = 2200.0
#: Governor droop: zero torque at (1 + DROOP) times the set speed.
DROOP = 0.08
#: Largest forward and reverse DriveSpeedRatio (about 43 km/h and 31 km/h at 2200 rpm
#: with a 0.74 m rolling radius).
RATIO_MAX = 0.07
RATIO_MIN = -0.05
RATIO_TIME_CONSTANT_S = 0.2
LUG_MARGIN_RPM = 100.0
#: Engine friction and accessory torque at the crankshaft: a + b * omega (Nm, rad/s).
FRICTION_NM = (25.0, 0.06)
#: The full-load table's corners are rounded over about this engine speed, rpm: the curve
#: is within 0.7 of it times the change of slope (Nm/rpm) of the table's polyline.
CURVE_CORNER_RPM = 10.0


@dataclass(frozen=True)
class EngineMap:
    """An engine as the model's powertrain sees it.

    Attributes
    ----------
    full_load_rpm : tuple of float
        Engine speeds of the full-load table, rpm, increasing (at least two).
    full_load_nm : tuple of float
        Full-load brake torque at those speeds, Nm (before ``engine_torque_scale``).
    rated_rpm : float
        The governor's set speed when driving, rpm.
    idle_rpm : float
        The governor's set speed at a zero speed command, rpm.
    droop : float
        Governor droop: the throttle falls from 1 at the set speed to 0 at ``(1 + droop)``
        times it.
    friction_nm : (float, float)
        Friction and accessory torque ``a + b * omega`` at the crankshaft (Nm, Nm s/rad):
        EEC1's actual percent torque is the indicated torque, this plus the brake torque.
    """

    full_load_rpm: tuple[float, ...] = tuple(float(v) for v in FULL_LOAD_RPM)
    full_load_nm: tuple[float, ...] = tuple(float(v) for v in FULL_LOAD_NM)
    rated_rpm: float = RATED_RPM
    idle_rpm: float = IDLE_RPM
    droop: float = DROOP
    friction_nm: tuple[float, float] = FRICTION_NM

    def __post_init__(self) -> None:
        # tuples of floats, so that a map is hashable (the built model functions are cached)
        for name in ("full_load_rpm", "full_load_nm", "friction_nm"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        for name in ("rated_rpm", "idle_rpm", "droop"):
            object.__setattr__(self, name, float(getattr(self, name)))

    def check(self) -> "EngineMap":
        """Raise ValueError unless the map is physical; return it."""
        x, y = np.asarray(self.full_load_rpm), np.asarray(self.full_load_nm)
        if x.size < 2 or x.size != y.size:
            raise ValueError("the full-load table needs at least two speeds, each with a torque")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y)) and np.all(np.diff(x) > 0) and x[0] > 0):
            raise ValueError("the full-load table's speeds must be positive and increasing, its torques finite")
        if not np.all(y > 0):
            raise ValueError("the full-load torques must be positive")
        if not (0 < self.idle_rpm < self.rated_rpm and 0 < self.droop < 1):
            raise ValueError("the governor needs 0 < idle < rated speed and 0 < droop < 1")
        if len(self.friction_nm) != 2 or not all(math.isfinite(v) and v >= 0 for v in self.friction_nm):
            raise ValueError("the friction torque needs two coefficients a, b >= 0")
        return self

    def to_dict(self) -> dict:
        """The map as the parameters file's ``engine`` block (plain JSON types)."""
        return {"full_load_curve": {"engine_speed_rpm": list(self.full_load_rpm), "torque_nm": list(self.full_load_nm)},
                "rated_speed_rpm": self.rated_rpm, "idle_speed_rpm": self.idle_rpm, "governor_droop": self.droop,
                "friction_torque_nm": list(self.friction_nm)}

    @classmethod
    def from_dict(cls, doc: dict) -> "EngineMap":
        """The inverse of :meth:`to_dict`; a key left out keeps the built-in engine's value."""
        curve = doc.get("full_load_curve") or {}
        base = cls()
        return cls(
            full_load_rpm=tuple(curve.get("engine_speed_rpm", base.full_load_rpm)),
            full_load_nm=tuple(curve.get("torque_nm", base.full_load_nm)),
            rated_rpm=doc.get("rated_speed_rpm", base.rated_rpm),
            idle_rpm=doc.get("idle_speed_rpm", base.idle_rpm),
            droop=doc.get("governor_droop", base.droop),
            friction_nm=tuple(doc.get("friction_torque_nm", base.friction_nm)),
        ).check()


#: The built-in engine.
DEFAULT_ENGINE = EngineMap()

#: Overall ratios (rear wheel over engine angular speed) of the stepped alternative: a
#: 16-speed powershift box (4 ranges x 4 powershift steps, the layout of 130-140 hp
#: tractor boxes of the class) spanning 2.0 to 40 km/h at rated speed (2200 rpm) with the
#: default 0.74 m rolling radius, in a geometric progression: rho_k = rho_1 * q**(k-1),
#: rho_1 = (2.0/3.6) / (230.4 rad/s * 0.74 m) = 0.003259, q = 20**(1/15) = 1.2211 (a
#: 22 % step, within the 15-25 % of such boxes).  Rounded to 4 significant digits.
GEAR_RATIOS: tuple[float, ...] = tuple(
    float(f"{(2.0 / 3.6) / (RATED_RPM / RPM_PER_RAD_S * 0.74) * 20.0 ** (k / 15.0):.4g}") for k in range(16))


def full_load_torque_nm(omega_rad_s: Any, engine: EngineMap = DEFAULT_ENGINE) -> Any:
    """Full-load brake torque, Nm, at engine speed ``omega_rad_s`` (rad/s).

    The table of ``engine`` interpolated linearly, its corners rounded over
    :data:`CURVE_CORNER_RPM` (a sum of softplus kinks), flat beyond its ends.
    """
    x, y = engine.full_load_rpm, engine.full_load_nm
    rpm = smooth_clamp(omega_rad_s * RPM_PER_RAD_S, x[0], x[-1], CURVE_CORNER_RPM)
    slopes = [(y[i + 1] - y[i]) / (x[i + 1] - x[i]) for i in range(len(x) - 1)]
    torque = y[0] + slopes[0] * (rpm - x[0])
    for i in range(1, len(slopes)):
        torque = torque + (slopes[i] - slopes[i - 1]) * softplus(rpm - x[i], CURVE_CORNER_RPM)
    return torque


def friction_torque_nm(omega_rad_s: Any, engine: EngineMap = DEFAULT_ENGINE) -> Any:
    """Engine friction and accessory torque, Nm (positive, a drag)."""
    return engine.friction_nm[0] + engine.friction_nm[1] * omega_rad_s


def engine_speed_setpoint(speed_cmd_mps: Any, engine: EngineMap = DEFAULT_ENGINE) -> Any:
    """Governor set speed, rad/s: idle at a zero speed command, rated speed above ~0.3 m/s."""
    k = smooth_sat(smooth_abs(speed_cmd_mps, 1e-3) / 0.3, 1.0)
    return (engine.idle_rpm + (engine.rated_rpm - engine.idle_rpm) * k) / RPM_PER_RAD_S


def governor_throttle(omega_rad_s: Any, omega_set_rad_s: Any, engine: EngineMap = DEFAULT_ENGINE) -> Any:
    """Droop-governor throttle, 0..1: 1 at or below the set speed, 0 at (1 + droop) times it."""
    z = (omega_set_rad_s * (1 + engine.droop) - omega_rad_s) / (omega_set_rad_s * engine.droop)
    return smooth_clamp(z, 0.0, 1.0, 0.01)


def cvt_ratio_rate(
    rho: Any,
    omega_rad_s: Any,
    speed_cmd_mps: Any,
    omega_set_rad_s: Any,
    rolling_radius_m: Any,
    rate_limit_per_s: Any,
) -> Any:
    """d(rho)/dt of the CVT strategy, 1/s (see the module docstring).

    Parameters
    ----------
    rho : DriveSpeedRatio (rear wheel over engine angular speed), signed.
    omega_rad_s : engine speed, rad/s.
    speed_cmd_mps : signed speed command, m/s.
    omega_set_rad_s : governor set speed, rad/s.
    rolling_radius_m : m.
    rate_limit_per_s : ``cvt_ratio_rate_per_s``, 1/s.
    """
    omega_floor = IDLE_RPM / RPM_PER_RAD_S / 2.0
    omega = omega_floor + softplus(omega_rad_s - omega_floor, 1.0)
    rho_des = smooth_clamp(speed_cmd_mps / (rolling_radius_m * omega), RATIO_MIN, RATIO_MAX, 1e-4)
    lug_rad_s = LUG_MARGIN_RPM / RPM_PER_RAD_S
    underspeed = softplus((omega_set_rad_s - lug_rad_s - omega_rad_s) / lug_rad_s, 0.1)
    direction = ca.tanh(rho / 1e-3)
    demand = (rho_des - rho) / RATIO_TIME_CONSTANT_S - rate_limit_per_s * 4.0 * underspeed * direction
    return smooth_sat(demand, rate_limit_per_s)


#: Relative width of the shift strategy's smooth steps (a shift starts within a few
#: tenths of a percent of its threshold speed).
SHIFT_WIDTH = 0.002


def _sigmoid(z: Any) -> Any:
    return 0.5 * (1.0 + ca.tanh(0.5 * z))


def _engaged_ratio(rho: Any, ratios: tuple[float, ...]) -> Any:
    """A smooth ``max(|rho|, first gear)``: the ratio of the engaged gear (the launch
    clutch slips below first gear)."""
    r1 = float(ratios[0])
    return r1 + softplus(smooth_abs(rho, 1e-6) - r1, 0.02 * r1)


def stepped_engine_speed_setpoint(speed_cmd_mps: Any, rho: Any, rolling_radius_m: Any,
                                  ratios: tuple[float, ...] = GEAR_RATIOS, engine: EngineMap = DEFAULT_ENGINE) -> Any:
    """Governor set speed with the stepped box, rad/s: idle at a zero speed command, else
    the speed that gives the command in the engaged gear, between idle and rated."""
    k = smooth_sat(smooth_abs(speed_cmd_mps, 1e-3) / 0.3, 1.0)
    idle, rated = engine.idle_rpm / RPM_PER_RAD_S, engine.rated_rpm / RPM_PER_RAD_S
    w_gear = smooth_abs(speed_cmd_mps, 1e-3) / (_engaged_ratio(rho, ratios) * rolling_radius_m)
    w_drive = smooth_clamp(w_gear, idle, rated, 1.0)
    return idle + (w_drive - idle) * k


def stepped_target_ratio(
    rho: Any,
    omega_rad_s: Any,
    speed_cmd_mps: Any,
    rolling_radius_m: Any,
    ratios: tuple[float, ...] = GEAR_RATIOS,
    upshift_rpm: float = 2100.0,
    downshift_rpm: float = 1500.0,
) -> Any:
    """The ratio of the gear the shift strategy selects (signed), see the module docstring."""
    ratios = tuple(float(r) for r in ratios)
    w_up, w_dn = upshift_rpm / RPM_PER_RAD_S, downshift_rpm / RPM_PER_RAD_S
    omega_floor = IDLE_RPM / RPM_PER_RAD_S / 2.0
    omega = omega_floor + softplus(omega_rad_s - omega_floor, 1.0)
    r1 = ratios[0]
    launch = smooth_clamp(speed_cmd_mps / (rolling_radius_m * omega), -r1, r1, 0.01 * r1)
    v_out = smooth_abs(rho * omega_rad_s * rolling_radius_m, 1e-3)
    a_rho = smooth_abs(rho, 1e-6)
    steps = 0
    for lo, hi in itertools.pairwise(ratios):
        mid = math.sqrt(lo * hi)
        engaged_hi = _sigmoid((a_rho - mid) / (0.05 * (hi - lo)))  # the latch
        v_up, v_dn = lo * w_up * rolling_radius_m, hi * w_dn * rolling_radius_m
        threshold = v_up + (v_dn - v_up) * engaged_hi
        steps = steps + (hi - lo) * _sigmoid((v_out - threshold) / (SHIFT_WIDTH * threshold))
    # first gear stays engaged above its downshift speed (coasting with a zero command
    # the box holds its gears, engine-braking, and opens the clutch only there)
    first = _sigmoid((v_out - r1 * w_dn * rolling_radius_m) / (SHIFT_WIDTH * r1 * w_dn * rolling_radius_m))
    direction = ca.tanh(rho / (0.1 * r1))
    # a command against the direction of travel (shuttle) releases the gear: the target
    # falls to the launch ratio, through zero into the other direction
    hold = 1 - _sigmoid((-speed_cmd_mps * direction - 0.15) / 0.015)
    return launch * (1 - first * hold) + direction * hold * (r1 * first + steps)


def stepped_ratio_rate(
    rho: Any,
    omega_rad_s: Any,
    speed_cmd_mps: Any,
    rolling_radius_m: Any,
    ratios: tuple[float, ...] = GEAR_RATIOS,
    upshift_rpm: float = 2100.0,
    downshift_rpm: float = 1500.0,
    shift_time_constant_s: float = 0.05,
    shift_rate_per_s: float = 2.0,
) -> Any:
    """d(rho)/dt of the stepped box, 1/s: a first-order, rate-limited approach to the
    ratio of the selected gear (:func:`stepped_target_ratio`).

    The rate limit is relative: ``shift_rate_per_s`` times the engaged ratio (at most
    ``shift_rate_per_s * rho`` per second, so a 22 % step takes about 0.1 s at 2/s, a
    powershift's torque handover; the launch clutch engages first gear in about
    ``1 / shift_rate_per_s`` s).
    """
    target = stepped_target_ratio(rho, omega_rad_s, speed_cmd_mps, rolling_radius_m, ratios,
                                  upshift_rpm, downshift_rpm)
    limit = shift_rate_per_s * _engaged_ratio(rho, tuple(float(r) for r in ratios))
    return smooth_sat((target - rho) / shift_time_constant_s, limit)


def droop_compensated_setpoint(omega_target_rad_s: Any, load_torque_nm: Any, torque_scale: Any,
                               engine: EngineMap = DEFAULT_ENGINE) -> Any:
    """The stepped box's speed control: the governor set speed, rad/s, whose droop line
    passes through ``omega_target_rad_s`` at the throttle the load needs.

    A droop governor settles ``droop * (1 - throttle)`` above its set speed, which in a
    fixed gear is the same error in ground speed (up to 8 % at light load).  A tractor's
    cruise control in a fixed gear trims the engine speed demand until the speed is
    right; its steady state is this set speed: with the throttle that holds the load
    ``thr* = (T_load + T_friction) / (T_full_load * scale + T_friction)`` (clamped
    smoothly to 0..1, at the target speed), ``omega_set = omega_target / (1 + droop (1 -
    thr*))`` puts the governor's steady state at ``omega_target`` whatever the load.  The
    load enters as a feed-forward, so there is no integrator state; at full load the set
    speed is ``omega_target`` as without it (full-throttle behaviour is unchanged).

    Parameters
    ----------
    omega_target_rad_s : the engine speed that gives the commanded speed in the gear, rad/s.
    load_torque_nm : the driveline's torque at the crankshaft, Nm (positive when driving).
    torque_scale : ``engine_torque_scale``.
    engine : the engine map.
    """
    t_fr = friction_torque_nm(omega_target_rad_s, engine)
    need = (load_torque_nm + t_fr) / (full_load_torque_nm(omega_target_rad_s, engine) * torque_scale + t_fr)
    return omega_target_rad_s / (1.0 + engine.droop * (1.0 - smooth_clamp(need, 0.0, 1.0, 0.01)))


def gear_of_ratio(rho: Any, ratios: tuple[float, ...] = GEAR_RATIOS) -> np.ndarray:
    """Gear number(s) of DriveSpeedRatio value(s) ``rho`` (numpy, for callers of the fixed
    outputs, e.g. DriveStatus CurrentGear): 1-based number of the nearest gear ratio in
    log scale, negative in reverse, 0 in neutral or while the launch clutch slips below
    90 % of first gear.  During a shift it is the nearer of the two gears."""
    rho = np.asarray(rho, dtype=float)
    lr = np.log(np.asarray(ratios, dtype=float))
    a = np.abs(rho)
    idx = np.argmin(np.abs(np.log(np.maximum(a, 1e-12))[..., None] - lr), axis=-1) + 1
    return np.where(a < 0.9 * ratios[0], 0, np.sign(rho) * idx).astype(int)
