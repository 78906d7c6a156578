"""The stepped transmission (``ModelOptions(transmission="stepped")``) against closed forms."""

from __future__ import annotations

import itertools
import math

import casadi as ca
import numpy as np
import pytest

from gtrac_id.errors import UsageError
from gtrac_id.model import powertrain as pt
from gtrac_id.model.params import PARAM_NAMES, Params
from gtrac_id.model.integrate import simulate
from gtrac_id.model.vehicle import (
    DEFAULT_OPTIONS,
    INPUT_NAMES,
    OUTPUT_NAMES,
    ModelOptions,
    model_function,
    state_names,
)

STEPPED = ModelOptions(transmission="stepped")
GEARS = pt.GEAR_RATIOS


def straight(duration: float, speed: float, dt: float = 0.02):
    t = np.arange(0.0, duration + 1e-9, dt)
    u = np.column_stack([np.zeros(t.size), np.zeros(t.size), np.full(t.size, speed)])
    return t, u


def test_default_is_the_cvt_and_options_are_checked():
    assert DEFAULT_OPTIONS.transmission == "cvt"
    assert len(GEARS) == 16 and all(b > a for a, b in itertools.pairwise(GEARS))
    # 2 km/h to 40 km/h at rated speed with the default rolling radius
    w_rated = pt.RATED_RPM / pt.RPM_PER_RAD_S
    assert GEARS[0] * w_rated * 0.74 * 3.6 == pytest.approx(2.0, rel=1e-3)
    assert GEARS[-1] * w_rated * 0.74 * 3.6 == pytest.approx(40.0, rel=1e-3)
    with pytest.raises(UsageError, match="transmission"):
        model_function(1, ModelOptions(transmission="manual"))
    with pytest.raises(UsageError, match="upshift"):
        model_function(1, ModelOptions(transmission="stepped", upshift_rpm=1600.0, downshift_rpm=1500.0))
    # same vectors as the CVT
    for lv in (1, 2, 3):
        f = model_function(lv, STEPPED)
        assert f.size1_in(0) == len(state_names(lv)) and f.size1_out(1) == len(OUTPUT_NAMES)


def test_gear_of_ratio():
    assert list(pt.gear_of_ratio(np.array(GEARS))) == list(range(1, 17))
    assert list(pt.gear_of_ratio(-np.array(GEARS[:3]))) == [-1, -2, -3]
    assert pt.gear_of_ratio(0.0) == 0 and pt.gear_of_ratio(0.5 * GEARS[0]) == 0
    mid = math.sqrt(GEARS[4] * GEARS[5])
    assert pt.gear_of_ratio(mid * 0.999) == 5 and pt.gear_of_ratio(mid * 1.001) == 6


@pytest.mark.parametrize("level", [1, 2])
@pytest.mark.parametrize("gear", [3, 8, 14])
def test_steady_gear_wheel_speed_is_engine_speed_times_ratio_times_radius(level, gear):
    p = Params()
    rho_k = GEARS[gear - 1]
    # a command the box holds in `gear` only: 1780 rpm there, 2174 rpm (above the
    # upshift speed) in the gear below, 1458 rpm (below the downshift speed) in the gear
    # above
    v_cmd = rho_k * 1780.0 / pt.RPM_PER_RAD_S * p.rolling_radius_m
    t, u = straight(30.0, v_cmd)
    r = simulate(level, p, t, u, options=STEPPED)
    w = r["t"] > 25.0
    assert np.all(pt.gear_of_ratio(r["drive_speed_ratio"][w]) == gear)
    assert np.allclose(r["drive_speed_ratio"][w], rho_k, rtol=0.01)
    w_e = r["engine_speed_rpm"][w] / pt.RPM_PER_RAD_S
    assert np.allclose(r["wheel_speed_mps"][w], w_e * rho_k * p.rolling_radius_m, rtol=0.01)
    # the speed control trims the governor's droop away: the commanded speed in that gear
    np.testing.assert_allclose(r["wheel_speed_mps"][w], v_cmd, rtol=1e-3)


def _upshifts(r: dict, ratios: tuple[float, ...], tol: float = 0.005):
    """(rpm when the ratio leaves gear k, rpm when it reaches gear k+1) for each upshift."""
    rho, rpm = r["drive_speed_ratio"], r["engine_speed_rpm"]
    out = []
    for k in range(len(ratios) - 1):
        a = np.flatnonzero(np.abs(rho / ratios[k] - 1) < tol)
        b = np.flatnonzero(np.abs(rho / ratios[k + 1] - 1) < tol)
        assert a.size > 0 and b.size > 0, f"no plateau at gear {k + 1} or {k + 2}"
        assert a[-1] < b[0]
        out.append((rpm[a[-1]], rpm[b[0]], a.size * (r["t"][1] - r["t"][0])))
    return out


def test_full_throttle_acceleration_shifts_up_through_the_gears():
    # a tractor with a trailer (15 t) and a weak engine: the engine, not the shift rate,
    # limits the pull, so that every gear is held as a plateau; the road range (gears 9-16)
    ratios = GEARS[8:]
    opt = ModelOptions(transmission="stepped", gear_ratios=ratios)
    p = Params().replace(mass_kg=15000.0, engine_torque_scale=0.5)
    t, u = straight(60.0, 12.0)
    r = simulate(1, p, t, u, options=opt)
    gear = pt.gear_of_ratio(r["drive_speed_ratio"], ratios)
    # the gears come in order, one at a time, never down
    changes = gear[np.flatnonzero(np.diff(gear)) + 1]
    assert list(changes) == list(range(1, len(ratios) + 1))
    shifts = _upshifts(r, ratios)
    J = p.engine_inertia_kgm2
    a = p.mass_kg * p.rolling_radius_m ** 2 / p.driveline_efficiency
    for k, (before, after, plateau_s) in enumerate(shifts):
        assert plateau_s > 0.5
        # upshift above upshift_rpm (the smooth step starts a little before it)
        assert opt.upshift_rpm * 0.98 <= before <= opt.upshift_rpm * 1.01
        # A fast shift of the rigid driveline conserves w^2 (J + m R^2 rho^2 / eta)
        # (the engine's inertia feeds the vehicle): the engine speed drops by
        # sqrt((J + a rho_k^2) / (J + a rho_k+1^2)), which tends to rho_k / rho_k+1 as
        # the vehicle's reflected inertia a rho^2 outgrows the engine's.
        closed = math.sqrt((J + a * ratios[k] ** 2) / (J + a * ratios[k + 1] ** 2))
        assert after / before == pytest.approx(closed, rel=0.05)
        if a * ratios[k] ** 2 > 10 * J:
            assert after / before == pytest.approx(ratios[k] / ratios[k + 1], rel=0.05)
    # and it ends in top gear
    assert gear[-1] == len(ratios)


def test_upshift_drop_is_the_gear_ratio_with_a_light_engine():
    # with a negligible engine inertia the closed form is the kinematic one in every gear
    ratios = GEARS[8:]
    opt = ModelOptions(transmission="stepped", gear_ratios=ratios)
    p = Params().replace(mass_kg=15000.0, engine_torque_scale=0.5, engine_inertia_kgm2=0.05)
    t, u = straight(60.0, 12.0)
    r = simulate(1, p, t, u, options=opt)
    for k, (before, after, _) in enumerate(_upshifts(r, ratios)):
        # the vehicle gains speed during the ~0.2 s shift: a few per cent at 12 km/h,
        # under 4 % from 18 km/h (gear 11) up
        rel = 0.08 if k < 2 else 0.04
        assert after / before == pytest.approx(ratios[k] / ratios[k + 1], rel=rel)
        assert after / before > ratios[k] / ratios[k + 1]


def test_downshift_below_downshift_rpm_with_hysteresis():
    # slow down from gear 8 by lowering the command: the box holds each gear until the
    # engine falls below downshift_rpm, then shifts down (not at the upshift speed)
    p = Params()
    v1 = GEARS[7] * 1700.0 / pt.RPM_PER_RAD_S * p.rolling_radius_m
    t = np.arange(0.0, 60.0 + 1e-9, 0.02)
    u = np.column_stack([np.zeros(t.size), np.zeros(t.size), np.where(t < 25.0, v1, 0.4 * v1)])
    r = simulate(1, p, t, u, options=STEPPED)
    gear = pt.gear_of_ratio(r["drive_speed_ratio"])
    assert gear[np.searchsorted(r["t"], 24.0)] == 8
    down = np.flatnonzero((np.diff(gear) < 0) & (r["t"][1:] > 25.0))
    assert down.size >= 2
    for i in down:
        k = gear[i]  # the gear before the downshift
        rpm = r["engine_speed_rpm"][i - 50]  # just before the ratio starts to move
        assert rpm < STEPPED.downshift_rpm * 1.01
        assert gear[i + 1] == k - 1
    # it ends in a gear where the command is within the shift speeds
    w_end = r["engine_speed_rpm"][-1]
    assert STEPPED.downshift_rpm < w_end < STEPPED.upshift_rpm


@pytest.mark.parametrize("level", [1, 2, 3])
def test_finite_and_differentiable_at_a_shift_point(level):
    p = Params()
    f = model_function(level, STEPPED)
    x = ca.SX.sym("x", len(state_names(level)))
    u = ca.SX.sym("u", len(INPUT_NAMES))
    pp = ca.SX.sym("p", len(PARAM_NAMES))
    xdot, y = f(x, u, pp)
    jac = ca.Function("j", [x, u, pp], [ca.jacobian(ca.vertcat(xdot, y), ca.vertcat(x, u, pp))])
    names = state_names(level)
    k = 6  # gear 7 -> 8
    v_up = GEARS[k] * STEPPED.upshift_rpm / pt.RPM_PER_RAD_S * p.rolling_radius_m
    drho = []
    for scale in np.linspace(0.97, 1.03, 301):
        v = v_up * scale
        x0 = np.zeros(len(names))
        x0[names.index("drive_speed_ratio")] = GEARS[k]
        x0[names.index("engine_speed_radps")] = v / (GEARS[k] * p.rolling_radius_m)
        if "vx_mps" in names:
            x0[names.index("vx_mps")] = v
        u0 = np.array([0.0, 0.0, 12.0])
        xd, y0 = f(x0, u0, p.to_vector())
        xd, y0 = np.asarray(xd).ravel(), np.asarray(y0).ravel()
        assert np.all(np.isfinite(xd)) and np.all(np.isfinite(y0))
        J = np.asarray(jac(x0, u0, p.to_vector()))
        assert np.all(np.isfinite(J))
        drho.append(xd[names.index("drive_speed_ratio")])
    drho = np.array(drho)
    # the ratio rate goes from holding the gear to the shift continuously
    assert abs(drho[0]) < 1e-3 * GEARS[k] and drho[-1] > 0.5 * STEPPED.shift_rate_per_s * GEARS[k]
    assert drho[0] < drho[-1] * 1e-3
    assert np.max(np.abs(np.diff(drho))) < 0.2 * np.ptp(drho)


def test_coast_and_shuttle_reversal():
    # zero command: the box holds its gears (engine braking) and shifts down to a stop;
    # a reverse command then engages the mirrored gears, a forward one the forward gears
    p = Params()
    t = np.arange(0.0, 70.0 + 1e-9, 0.02)
    v = np.where(t < 20, 8.0, np.where(t < 35, 0.0, np.where(t < 50, -3.0, 5.0)))
    r = simulate(1, p, t, np.column_stack([np.zeros(t.size), np.zeros(t.size), v]), options=STEPPED)
    gear = pt.gear_of_ratio(r["drive_speed_ratio"])
    coast = (r["t"] > 20.5) & (r["t"] < 33.0)
    # while coasting every gear is held at its ratio (no slipping clutch), going down
    rel = np.abs(r["drive_speed_ratio"][coast][:, None] / np.array(GEARS) - 1).min(axis=1)
    assert np.mean(rel < 0.002) > 0.8
    assert np.all(np.diff(gear[coast]) <= 0)
    for s, v_cmd in ((49.0, -3.0), (69.0, 5.0)):
        i = int(np.searchsorted(r["t"], s))
        assert np.sign(gear[i]) == np.sign(v_cmd)
        assert abs(r["wheel_speed_mps"][i]) == pytest.approx(abs(v_cmd), rel=0.01)
        assert np.sign(r["wheel_speed_mps"][i]) == np.sign(v_cmd)


@pytest.mark.parametrize("level", [1, 2, 3])
def test_speed_tracks_the_command_in_a_fixed_gear_whatever_the_load(level):
    """The droop governor alone would settle ``DROOP * (1 - throttle)`` over the command
    (up to 8 % at light load, less under a heavy one); the stepped box's speed control
    holds the wheel speed at the command within 0.3 % from a light to a heavy load, and
    the engine at the speed the gear needs, ``v / (rho_k R)``."""
    gear = 13
    for crr, scale in ((0.01, 1.0), (0.12, 0.6)):
        p = Params().replace(rolling_resistance_coeff=crr, engine_torque_scale=scale)
        v_cmd = GEARS[gear - 1] * 1780.0 / pt.RPM_PER_RAD_S * p.rolling_radius_m
        t, u = straight(25.0, v_cmd)
        r = simulate(level, p, t, u, options=STEPPED)
        w = r["t"] > 21.0
        assert np.all(pt.gear_of_ratio(r["drive_speed_ratio"][w]) == gear)
        torque = np.mean(r["engine_torque_pct"][w])
        # a light load (throttle about 0.1) and a heavy one (about 0.6 of a weak engine)
        assert (torque < 12.0) if crr < 0.05 else (torque > 35.0)
        np.testing.assert_allclose(r["wheel_speed_mps"][w], v_cmd, rtol=3e-3)
        np.testing.assert_allclose(r["engine_speed_rpm"][w], 1780.0, rtol=3e-3)
