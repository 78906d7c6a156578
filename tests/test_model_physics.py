"""The model's physics against closed forms (issue 4, section 5), not against itself."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from gtrac_id.model import powertrain as pt
from gtrac_id.model.params import PARAM_NAMES, Params
from gtrac_id.model.integrate import initial_state, simulate
from gtrac_id.model.vehicle import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    model_function,
    state_names,
)

DEG = math.pi / 180


def profile(duration: float, front: float, rear: float, speed: float, dt: float = 0.02):
    t = np.arange(0.0, duration + 1e-9, dt)
    u = np.column_stack([np.full(t.size, front), np.full(t.size, rear), np.full(t.size, speed)])
    return t, u


def fit_circle(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Least-squares (Kasa) circle: centre (a, b) and radius."""
    A = np.column_stack([2 * x, 2 * y, np.ones_like(x)])
    a, b, c = np.linalg.lstsq(A, x * x + y * y, rcond=None)[0]
    return a, b, math.sqrt(c + a * a + b * b)


def window(r: dict, t_from: float) -> np.ndarray:
    return r["t"] >= t_from


# --------------------------------------------------------------------------- kinematic


@pytest.mark.parametrize("front, rear", [(20.0, 0.0), (20.0, -6.0), (35.0, -12.0)])
def test_kinematic_turn_radius_closed_form(front, rear):
    p = Params()
    t, u = profile(40.0, front, rear, 2.0)
    r = simulate(1, p, t, u, initial_state(1, p, speed_mps=2.0))
    w = window(r, 10.0)
    df = np.mean(r["front_axle_angle_deg"][w]) * DEG
    dr = np.mean(r["rear_axle_angle_deg"][w]) * DEG
    L = p.wheelbase_m
    # the axles settle one deadband short of the command
    assert df / DEG == pytest.approx(front - p.steer_deadband_deg, abs=0.01)
    y_icr = L / (math.tan(df) - math.tan(dr))  # ICR offset from the body axis
    a, b, radius = fit_circle(r["x_m"][w], r["y_m"][w])
    # the rear-axle centre runs on a circle of radius L / (cos(dr) |tan df - tan dr|)
    assert radius == pytest.approx(abs(y_icr) / math.cos(dr), rel=1e-3)
    # and the ICR, in the body frame, is at (X, Y) = (-Y tan dr, L / (tan df - tan dr)):
    # L / |tan df - tan dr| is the radius of the point of zero sideslip
    i = np.flatnonzero(w)[-1]
    yaw = r["state"][i, state_names(1).index("yaw_rad")]
    ex, ey = a - r["x_m"][i], b - r["y_m"][i]
    bx = math.cos(yaw) * ex + math.sin(yaw) * ey
    by = -math.sin(yaw) * ex + math.cos(yaw) * ey
    assert by == pytest.approx(y_icr, rel=1e-3)
    assert bx == pytest.approx(-y_icr * math.tan(dr), abs=1e-3 * abs(y_icr) + 1e-6)
    # yaw rate = speed / radius
    v = np.mean(r["ground_speed_mps"][w]) / math.cos(dr)
    assert np.mean(r["yaw_rate_dps"][w]) * DEG == pytest.approx(v / radius, rel=1e-3)


def test_crab_steering_drives_straight_at_the_steering_angle():
    p = Params().replace(steer_deadband_deg=0.0)  # both axles reach exactly the command
    t, u = profile(20.0, 10.0, 10.0, 2.0)
    r = simulate(1, p, t, u, initial_state(1, p, speed_mps=2.0))
    w = window(r, 5.0)
    delta = np.mean(r["front_axle_angle_deg"][w])
    assert delta == pytest.approx(10.0 - p.steer_deadband_deg, abs=0.01)
    assert np.max(np.abs(r["yaw_rate_dps"][w])) < 1e-6
    # compass heading constant; course (compass) = heading - delta (to the left)
    heading = r["heading_deg"][w]
    assert np.ptp(heading) < 1e-6
    diff = (r["heading_deg"][w] - r["course_deg"][w] + 180) % 360 - 180
    assert np.allclose(diff, delta, atol=1e-6)
    # the x/y path is a straight line at yaw + delta (ISO)
    x, y = r["x_m"][w], r["y_m"][w]
    direction = math.degrees(math.atan2(y[-1] - y[0], x[-1] - x[0]))
    yaw_deg = 90.0 - heading[0]
    assert direction - yaw_deg == pytest.approx(delta, abs=1e-4)


# --------------------------------------------------------------------------- turning radius at the antenna

#: Setpoints (front, rear command, deg): front only, 4WS coordinated, tight 4WS, a right
#: turn, partial crab (both axles left, the ICR ahead of the rear axle), and both axles
#: commanded beyond their stops (40 and 20 deg), the minimum-turn-radius test.
RADIUS_SETPOINTS = [(20.0, 0.0), (20.0, -6.0), (35.0, -12.0), (-20.0, 6.0), (25.0, 8.0), (45.0, -45.0)]


def radius_params(front: float, rear: float, **changes: float) -> Params:
    """The defaults with a sideways lever arm of the antenna, a friction circle out of the
    way (mu 2: it takes off under 3e-6 of the force here) and, for commands inside the
    stops, no deadband (then the actuator settles exactly on the command)."""
    p = Params().replace(antenna_y_m=0.4, tyre_friction_coeff=2.0, **changes)
    if abs(front) < p.steer_limit_front_deg and abs(rear) < p.steer_limit_rear_deg:
        p = p.replace(steer_deadband_deg=0.0)
    return p


def settled_angles(p: Params, front: float, rear: float) -> tuple[float, float]:
    """The actuator's closed-form steady angles, rad: the command without a deadband, the
    stop for a command beyond it (tests/test_model_steering.py pins both)."""
    assert p.steer_deadband_deg == 0.0 or (abs(front) > p.steer_limit_front_deg + 1
                                           and abs(rear) > p.steer_limit_rear_deg + 1)
    df = math.copysign(min(abs(front), p.steer_limit_front_deg), front)
    dr = math.copysign(min(abs(rear), p.steer_limit_rear_deg), rear)
    return df * DEG, dr * DEG


def kinematic_antenna_radius(p: Params, df: float, dr: float) -> float:
    """Radius of the antenna's circle, no slip (level 1), axle angles ``df``, ``dr`` (rad).

    Body frame at the rear-axle centre, x forward, y left.  The rear-axle centre moves
    along the rear wheels, ``V (cos dr, sin dr)``; the front-axle centre at ``(L, 0)``
    moves with ``(V cos dr, V sin dr + r L)``, which must lie along the front wheels::

        tan df = (V sin dr + r L) / (V cos dr)   =>   r = V cos dr (tan df - tan dr) / L

    The instantaneous centre, where the body's velocity ``(u - r y, v + r x)`` vanishes,
    is ``(X, Y) = (-v / r, u / r) = (-Y tan dr, Y)`` with ``Y = L / (tan df - tan dr)``
    (left of the body axis for a left turn).  The antenna at ``(ax, ay)`` then runs on
    the circle of radius ``hypot(ax + Y tan dr, ay - Y)``; the rear-axle centre on
    ``|Y| / cos dr`` (``ax = ay = 0``).  Crab steering (``df = dr``) is a straight line.
    """
    y_icr = p.wheelbase_m / (math.tan(df) - math.tan(dr))
    return math.hypot(p.antenna_x_m + y_icr * math.tan(dr), p.antenna_y_m - y_icr)


def linear_single_track_steady_state(p: Params, df: float, dr: float, vx: float,
                                     v_eps: float = 0.3) -> tuple[float, float, float]:
    """Steady cornering of the single track with linear tyres (level 2): ``(vy, r, F)``.

    Body frame at the CoG; the front axle at ``x = lf``, the rear at ``-lr``; ``vx``, the
    forward speed of the CoG, is given (the test speed).  Each axle's velocity, ``(vx,
    vy + lf r)`` and ``(vx, vy - lr r)``, in the frame of its wheels steered by ``d``::

        u_w = u cos d + v sin d,   v_w = -u sin d + v cos d
        alpha = -atan(v_w / sqrt(u_w^2 + v_eps^2))          (gtrac_id.model.tyre; v_eps = 0
        Fy = C alpha                                          gives alpha = d - atan(v / u))

    Along the wheels: the inter-axle differential gives the front ``s F`` and the rear
    ``(1 - s) F`` of the traction ``F`` (``s`` = front_drive_torque_share), less the
    rolling resistance ``c_rr Fz`` on the static loads ``Fz_f = m g lr / L``, ``Fz_r = m g
    lf / L`` (the wheels roll forwards: its sign is +1).  In the body frame an axle's
    forces are ``X = Fx cos d - Fy sin d``, ``Y = Fx sin d + Fy cos d``: a driven or rolling
    steered axle pulls sideways too.  Steady state (the body frame turns at ``r``)::

        X_f + X_r = -m r vy,   Y_f + Y_r = m r vx,   lf Y_f - lr Y_r = 0

    Three equations for ``vy``, ``r`` and ``F``, solved by Newton (scipy's fsolve) from
    the kinematic yaw rate.  The longitudinal slip sets only how much faster the wheels
    turn than the ground moves, so it does not enter once ``vx`` is given.  For small
    angles, with ``s = c_rr = v_eps = 0``, the lateral and moment balances give ``Fy_f =
    m ay lr / L = C_f (df - (vy + lf r) / vx)`` and ``Fy_r = m ay lf / L = C_r (dr - (vy -
    lr r) / vx)``; their difference is the textbook ``r / vx = (df - dr) / (L + K vx^2)``,
    ``K = m (lr C_r - lf C_f) / (L C_f C_r)`` the understeer gradient
    (:func:`test_linear_steady_state_tends_to_the_textbook_at_small_angles`).
    """
    from scipy.optimize import fsolve

    m, L, lf = p.mass_kg, p.wheelbase_m, p.cog_to_front_axle_m
    lr = L - lf
    s, crr = p.front_drive_torque_share, p.rolling_resistance_coeff
    fz_f, fz_r = m * 9.81 * lr / L, m * 9.81 * lf / L

    def axle(u, v, d, c_alpha, fx):
        u_w, v_w = u * math.cos(d) + v * math.sin(d), -u * math.sin(d) + v * math.cos(d)
        fy = -c_alpha * math.atan(v_w / math.sqrt(u_w * u_w + v_eps * v_eps))
        return fx * math.cos(d) - fy * math.sin(d), fx * math.sin(d) + fy * math.cos(d)

    def balance(z):
        vy, r, f = z
        xf, yf = axle(vx, vy + lf * r, df, p.cornering_stiffness_front_n_per_rad, s * f - crr * fz_f)
        xr, yr = axle(vx, vy - lr * r, dr, p.cornering_stiffness_rear_n_per_rad, (1 - s) * f - crr * fz_r)
        weight = m * 9.81
        return [(xf + xr + m * r * vy) / weight, (yf + yr - m * r * vx) / weight, (lf * yf - lr * yr) / (weight * L)]

    r0 = vx * (math.tan(df) - math.tan(dr)) / L
    z, _, ier, msg = fsolve(balance, [0.0, r0, 0.0], xtol=1e-13, full_output=True)
    assert ier == 1, msg
    assert np.max(np.abs(balance(z))) < 1e-12
    return float(z[0]), float(z[1]), float(z[2])


def test_linear_steady_state_tends_to_the_textbook_at_small_angles():
    """The closed form below, checked on its own: no drive share, no rolling resistance,
    no low-speed floor and small angles give the textbook understeer result."""
    p = Params().replace(front_drive_torque_share=0.0, rolling_resistance_coeff=0.0)
    m, L, lf = p.mass_kg, p.wheelbase_m, p.cog_to_front_axle_m
    cf, cr = p.cornering_stiffness_front_n_per_rad, p.cornering_stiffness_rear_n_per_rad
    K = m * ((L - lf) * cr - lf * cf) / (L * cf * cr)
    for df, dr, vx in ((0.2, 0.0, 5.0), (0.2, -0.06, 3.0), (-0.1, 0.03, 8.0)):
        _, r, _ = linear_single_track_steady_state(p, df * DEG, dr * DEG, vx, v_eps=0.0)
        assert r / vx == pytest.approx((df - dr) * DEG / (L + K * vx * vx), rel=1e-4)


def measured_antenna_radius(r: dict, t_from: float) -> tuple[float, float]:
    """The antenna path's radius from a circle fit, and from its speed over the yaw rate;
    the window must hold at least one full circle."""
    w = window(r, t_from)
    heading = np.unwrap(np.radians(r["heading_deg"][w]))
    assert np.ptp(heading) > 2 * math.pi
    _, _, radius = fit_circle(r["antenna_x_m"][w], r["antenna_y_m"][w])
    by_speed = np.mean(r["sog_mps"][w] / np.abs(r["yaw_rate_dps"][w] * DEG))
    return radius, float(by_speed)


@pytest.mark.parametrize("front, rear", RADIUS_SETPOINTS)
def test_kinematic_antenna_radius_closed_form(front, rear):
    """Level 1: the antenna's steady circle against :func:`kinematic_antenna_radius`
    with the actuator's closed-form angles (on the stops for the minimum turn), 0.05 %
    (measured: 2e-12).  The old actuator, one deadband short of the stops, made the
    minimum turn 0.8 % wider."""
    p = radius_params(front, rear)
    t, u = profile(45.0, front, rear, 2.0)
    r = simulate(1, p, t, u, initial_state(1, p, speed_mps=2.0))
    df, dr = settled_angles(p, front, rear)
    expected = kinematic_antenna_radius(p, df, dr)
    for measured in measured_antenna_radius(r, 15.0):
        assert measured == pytest.approx(expected, rel=5e-4)


@pytest.mark.parametrize("share", [0.0, 0.4])
@pytest.mark.parametrize("front, rear", RADIUS_SETPOINTS)
def test_linear_single_track_antenna_radius_closed_form(front, rear, share):
    """Level 2 at 3 m/s: the antenna's circle against the linear single track's steady
    state (:func:`linear_single_track_steady_state`) at the simulated CoG speed, 0.05 %.

    The antenna, ``(ax - lr, ay)`` from the CoG, is ``hypot(ax - lr + vy / r, ay - vx / r)``
    from the instantaneous centre ``(-vy / r, vx / r)``.  With ``share`` 0 only the rear
    axle drives, and the front's rolling resistance pulls it sideways; with the default
    0.4 the front traction does (the rolling resistance then splits as the traction
    does: 0.4 is the static front load).  Slip makes these circles 3-7 % wider than the
    kinematic ones, and the textbook small-angle formula is 2-8 % off here, so the
    trigonometry, the traction's and rolling resistance's lateral components (0.1-1.5 %)
    and the tyre's low-speed floor (0.01 %) all count.  Measured: within 2e-7.
    """
    p = radius_params(front, rear, front_drive_torque_share=share)
    t, u = profile(45.0, front, rear, 3.0)
    r = simulate(2, p, t, u, initial_state(2, p, speed_mps=3.0))
    w = window(r, 15.0)
    vx = r["state"][w, state_names(2).index("vx_mps")]
    assert np.ptp(vx) < 1e-6 * np.mean(vx)  # steady
    df, dr = settled_angles(p, front, rear)
    vy, yaw_rate, _ = linear_single_track_steady_state(p, df, dr, float(np.mean(vx)))
    lr = p.wheelbase_m - p.cog_to_front_axle_m
    expected = math.hypot(p.antenna_x_m - lr + vy / yaw_rate, p.antenna_y_m - np.mean(vx) / yaw_rate)
    assert np.mean(r["yaw_rate_dps"][w]) * DEG == pytest.approx(yaw_rate, rel=5e-4)
    for measured in measured_antenna_radius(r, 15.0):
        assert measured == pytest.approx(expected, rel=5e-4)
    # and the slip: wider than the kinematic circle
    assert expected > 1.01 * kinematic_antenna_radius(p, df, dr)


# --------------------------------------------------------------------------- dynamic


@pytest.mark.parametrize("level", [2, 3])
@pytest.mark.parametrize("front, rear", [(20.0, 0.0), (20.0, -6.0)])
def test_dynamic_tends_to_kinematic_at_low_speed(front, rear, level):
    p = Params()
    errors = []
    for speed in (2.0, 1.0, 0.5):
        t, u = profile(30.0, front, rear, speed)
        k = simulate(1, p, t, u, initial_state(1, p, speed_mps=speed))
        d = simulate(level, p, t, u, initial_state(level, p, speed_mps=speed))
        w = window(k, 20.0)
        ck = np.mean(k["curvature_per_m"][w])
        cd = np.mean(d["curvature_per_m"][w])
        errors.append(abs(cd - ck) / abs(ck))
    assert errors[-1] < 0.01
    assert errors[0] > errors[1] > errors[2]


@pytest.mark.parametrize("speed", [4.0, 7.0, 10.0])
def test_linear_single_track_steady_state_yaw_rate_gain(speed):
    # the textbook assumptions: no drive or rolling-resistance force on the steered axle
    p = Params().replace(front_drive_torque_share=0.0, rolling_resistance_coeff=0.0)
    m, L, lf = p.mass_kg, p.wheelbase_m, p.cog_to_front_axle_m
    lr = L - lf
    cf, cr = p.cornering_stiffness_front_n_per_rad, p.cornering_stiffness_rear_n_per_rad
    K = m * (lr * cr - lf * cf) / (L * cf * cr)  # understeer gradient, rad s^2/m... (per m/s^2)
    assert K > 0
    t, u = profile(20.0, 2.0, 0.0, speed)
    r = simulate(2, p, t, u, initial_state(2, p, speed_mps=speed))
    w = window(r, 15.0)
    delta = np.mean(r["front_axle_angle_deg"][w]) * DEG
    vx = np.mean(r["state"][w, state_names(2).index("vx_mps")])
    gain = np.mean(r["yaw_rate_dps"][w]) * DEG / delta
    assert gain == pytest.approx(vx / (L + K * vx * vx), rel=5e-3)


# --------------------------------------------------------------------------- steering


def test_steer_lag_reaches_63_percent_at_one_time_constant():
    p = Params()
    t, u = profile(3.0, 2.0, 2.0, 0.0, dt=0.001)
    r = simulate(1, p, t, u)
    for axle, tau in (("front", p.steer_time_constant_front_s), ("rear", p.steer_time_constant_rear_s)):
        angle = r[f"{axle}_axle_angle_deg"]
        final = 2.0 - p.steer_deadband_deg  # the deadband is subtracted from the error
        assert angle[-1] == pytest.approx(final, abs=0.01)  # a few smoothing widths
        i = round(tau / 0.001)
        assert angle[i] / final == pytest.approx(1 - math.exp(-1), abs=0.005)


def test_large_steer_step_ramps_at_the_rate_limit_and_stops_at_the_stop():
    p = Params()
    t, u = profile(6.0, 60.0, -60.0, 0.0, dt=0.001)
    r = simulate(1, p, t, u)
    for axle, sign, rate, limit in (
        ("front", 1, p.steer_rate_limit_front_deg_s, p.steer_limit_front_deg),
        ("rear", -1, p.steer_rate_limit_rear_deg_s, p.steer_limit_rear_deg),
    ):
        angle = sign * r[f"{axle}_axle_angle_deg"]
        mid = (angle > 0.2 * limit) & (angle < 0.6 * limit)
        slope = np.polyfit(r["t"][mid], angle[mid], 1)[0]
        assert slope == pytest.approx(rate, rel=0.01)
        # a command beyond the stop by more than the deadband holds the axle on the stop
        # (not one deadband short of it: tests/test_model_steering.py has the closed forms)
        assert angle[-1] == pytest.approx(limit, abs=1e-9)
        assert np.max(angle) <= limit + 1e-12


def test_deadband_holds_a_command_smaller_than_it():
    p = Params()
    t, u = profile(5.0, 0.15, -0.15, 0.0)
    r = simulate(1, p, t, u)
    assert np.max(np.abs(r["front_axle_angle_deg"])) < 1e-3
    assert np.max(np.abs(r["rear_axle_angle_deg"])) < 1e-3


# --------------------------------------------------------------------------- powertrain


@pytest.mark.parametrize("level", [1, 2])
def test_speed_follows_the_command_and_the_ratio_is_consistent(level):
    p = Params()
    t, u = profile(30.0, 0.0, 0.0, 5.0)
    r = simulate(level, p, t, u)
    w = window(r, 25.0)
    assert np.mean(r["wheel_speed_mps"][w]) == pytest.approx(5.0, rel=1e-3)
    ratio = r["rear_wheel_speed_radps"][w] / (r["engine_speed_rpm"][w] / pt.RPM_PER_RAD_S)
    assert np.allclose(ratio, r["drive_speed_ratio"][w], rtol=1e-9)
    assert np.allclose(r["wheel_speed_mps"][w], r["rear_wheel_speed_radps"][w] * p.rolling_radius_m)
    # at speed the engine runs near rated speed, within the governor's droop
    rpm = np.mean(r["engine_speed_rpm"][w])
    assert pt.RATED_RPM <= rpm <= pt.RATED_RPM * (1 + pt.DROOP)


def test_full_throttle_acceleration_follows_the_full_load_curve():
    # a weak engine, so that the engine (not the CVT's ratio-rate limit) limits the pull
    p = Params().replace(engine_torque_scale=0.5)
    t, u = profile(40.0, 0.0, 0.0, 12.0)
    r = simulate(1, p, t, u)
    w_rad = r["engine_speed_rpm"] / pt.RPM_PER_RAD_S
    full = np.array([float(0.5 * pt.full_load_torque_nm(x) + pt.friction_torque_nm(x)) for x in w_rad])
    full_pct = 100 * full / pt.ENGINE_REFERENCE_TORQUE_NM
    speed = r["wheel_speed_mps"]
    lugging = (r["t"] > 1.0) & (r["engine_speed_rpm"] < pt.RATED_RPM - 20)
    assert lugging.sum() > 1000
    assert np.allclose(r["engine_torque_pct"][lugging], full_pct[lugging], rtol=1e-3)
    # power balance at full load (no slip, level 1): engine power minus the engine's own
    # acceleration, times the efficiency, accelerates the vehicle against rolling resistance
    i = np.flatnonzero(lugging)[len(np.flatnonzero(lugging)) // 2]
    dt = r["t"][1] - r["t"][0]
    acc = (speed[i + 1] - speed[i - 1]) / (2 * dt)
    dwe = (w_rad[i + 1] - w_rad[i - 1]) / (2 * dt)
    t_e = 0.5 * float(pt.full_load_torque_nm(w_rad[i]))
    wheel_power = p.driveline_efficiency * (t_e - p.engine_inertia_kgm2 * dwe) * w_rad[i]
    resist = p.rolling_resistance_coeff * p.mass_kg * 9.81
    assert p.mass_kg * acc * speed[i] + resist * speed[i] == pytest.approx(wheel_power, rel=1e-3)
    # the governor then holds the speed, within its droop
    assert speed[-1] == pytest.approx(min(12.0, pt.RATIO_MAX * pt.RATED_RPM / pt.RPM_PER_RAD_S
                                          * p.rolling_radius_m), rel=0.03)
    assert np.all(np.diff(speed[(r["t"] > 2) & (speed < 11.5)]) > 0)
    assert np.max(speed) < 12.0 * 1.01  # the ratio controller overshoots by < 1 %
    # the CVT ratio never changes faster than its limit
    rate = np.diff(r["drive_speed_ratio"]) / np.diff(r["t"])
    assert np.max(np.abs(rate)) <= p.cvt_ratio_rate_per_s * 1.001


# --------------------------------------------------------------------------- IPOPT-ready


@pytest.mark.parametrize("level", [1, 2, 3])
def test_jacobians_are_finite_at_rest_and_in_a_turn(level):
    f = model_function(level)
    x = ca.SX.sym("x", f.size1_in(0))
    u = ca.SX.sym("u", 3)
    p = ca.SX.sym("p", len(PARAM_NAMES))
    xdot, y = f(x, u, p)
    jac = ca.Function("j", [x, u, p], [ca.jacobian(ca.vertcat(xdot, y), ca.vertcat(x, u, p))])
    pv = Params().to_vector()
    for x0, u0 in ((initial_state(level), [0.0, 0.0, 0.0]),
                   (initial_state(level, speed_mps=3.0, front_deg=20.0, rear_deg=-6.0), [35.0, -12.0, 3.0])):
        j = np.asarray(jac(x0, u0, pv))
        assert np.all(np.isfinite(j))
    assert f.size1_out(1) == len(OUTPUT_NAMES) and f.size1_in(1) == len(INPUT_NAMES)


# --------------------------------------------------------------------------- energy


@pytest.mark.parametrize("level", [1, 2, 3])
def test_energy_balance_on_a_straight_coast_down(level):
    """d/dt (m v^2/2 + J w^2/2) = engine power - rolling resistance power - slip power."""
    p = Params().replace(driveline_efficiency=1.0)  # lossless CVT: the books must balance
    t, u = profile(12.0, 0.0, 0.0, 0.0)
    r = simulate(level, p, t, u, initial_state(level, p, speed_mps=8.0))
    m, J = p.mass_kg, p.engine_inertia_kgm2
    w = r["engine_speed_rpm"] / pt.RPM_PER_RAD_S
    v = r["ground_speed_mps"]
    energy = 0.5 * m * v**2 + 0.5 * J * w**2
    dt = r["t"][1] - r["t"][0]
    de = (energy[2:] - energy[:-2]) / (2 * dt)
    s = slice(1, -1)
    t_e = r["engine_torque_pct"][s] / 100 * pt.ENGINE_REFERENCE_TORQUE_NM - np.array(
        [float(pt.friction_torque_nm(x)) for x in w[s]])
    f_roll = p.rolling_resistance_coeff * m * 9.81 * np.tanh(v[s] / 0.05)
    power = t_e * w[s] - f_roll * v[s]
    if level >= 2:
        f_drive = m * r["ax_mps2"][s] + f_roll
        # the tyres' slip loss: the drive force at the drive's circumferential speed
        # (DriveSpeedRatio x engine speed x R, the inter-axle differential's carrier)
        # less the ground speed; at level 3 the axles slip differently, split by the
        # differential, but their slip power adds up to this
        w_carrier = r["drive_speed_ratio"][s] * w[s] * p.rolling_radius_m
        power -= f_drive * (w_carrier - v[s])
    assert v[-1] < 0.5 * v[0]  # it did coast down
    scale = np.max(np.abs(power))
    assert np.max(np.abs(de - power)) < 2e-3 * scale


# --------------------------------------------------------------------------- LuGre (level 3)


@pytest.mark.parametrize("speed", [3.0, 7.0])
def test_lugre_at_small_slip_matches_the_linear_single_track(speed):
    p = Params().replace(front_drive_torque_share=0.0, rolling_resistance_coeff=0.0)
    m, L, lf = p.mass_kg, p.wheelbase_m, p.cog_to_front_axle_m
    cf, cr = p.cornering_stiffness_front_n_per_rad, p.cornering_stiffness_rear_n_per_rad
    K = m * ((L - lf) * cr - lf * cf) / (L * cf * cr)
    t, u = profile(20.0, 2.0, 0.0, speed)
    r = simulate(3, p, t, u, initial_state(3, p, speed_mps=speed))
    w = window(r, 15.0)
    delta = np.mean(r["front_axle_angle_deg"][w]) * DEG
    vx = np.mean(r["state"][w, state_names(3).index("vx_mps")])
    gain = np.mean(r["yaw_rate_dps"][w]) * DEG / delta
    assert gain == pytest.approx(vx / (L + K * vx * vx), rel=0.01)


def test_lugre_lateral_force_is_bounded_by_friction():
    """Sliding in a tight turn on low-friction ground: the horizontal acceleration tends to
    mu g and never goes much above it (the two axles' forces are not parallel, so their
    sum is a little under mu m g)."""
    mu = 0.3
    p = Params().replace(lugre_mu_c=mu, lugre_mu_s=mu)
    t, u = profile(15.0, 35.0, -12.0, 6.0)
    r = simulate(3, p, t, u, initial_state(3, p, speed_mps=6.0))
    acc = np.hypot(r["ax_mps2"], r["ay_mps2"])
    # only the small viscous sigma2 and bristle-damping terms may exceed Coulomb friction
    assert np.max(acc) < mu * 9.81 * 1.05
    assert np.mean(acc[window(r, 10.0)]) > 0.85 * mu * 9.81
    # the wheels spin: the CVT holds the wheel speed, the ground speed collapses
    assert np.mean(r["ground_speed_mps"][window(r, 10.0)]) < 0.5 * np.mean(r["wheel_speed_mps"][window(r, 10.0)])
    # the linear model with the same turn asks for far more than the ground gives
    lin = simulate(2, p.replace(tyre_friction_coeff=2.0), t, u, initial_state(2, p, speed_mps=6.0))
    assert np.mean(np.abs(lin["ay_mps2"][window(lin, 10.0)])) > 2 * mu * 9.81


def test_lugre_holds_the_vehicle_at_rest():
    t, u = profile(5.0, 0.0, 0.0, 0.0)
    r = simulate(3, None, t, u, initial_state(3))
    assert np.max(np.abs(r["x_m"])) < 1e-6 and np.max(np.abs(r["y_m"])) < 1e-6
