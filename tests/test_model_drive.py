"""Four-wheel drive and the friction circle at levels 2 and 3, against closed forms.

The inter-axle split (``front_drive_torque_share``), the load transfer, the drive
force's lateral component on a steered axle, and ``tyre_friction_coeff`` as the limit of
each axle's combined force.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from gtrac_id.errors import UsageError
from gtrac_id.model.params import Params
from gtrac_id.model.integrate import initial_state, simulate
from gtrac_id.model.vehicle import (
    AXLE_FORCE_NAMES,
    DEFAULT_OPTIONS,
    G,
    INPUT_NAMES,
    axle_forces_function,
    model_function,
)

DEG = math.pi / 180


def profile(duration: float, front: float, rear: float, speed: float, dt: float = 0.02):
    t = np.arange(0.0, duration + 1e-9, dt)
    u = np.column_stack([np.full(t.size, front), np.full(t.size, rear), np.full(t.size, speed)])
    return t, u


def axle_forces(level: int, p: Params, r: dict) -> dict[str, np.ndarray]:
    """The per-axle forces along a simulated run, each shape (m,)."""
    n = r["state"].shape[0]
    u = np.column_stack([r[name] for name in INPUT_NAMES])
    f = axle_forces_function(level).map(n)(r["state"].T, u.T, p.to_vector())
    return dict(zip(AXLE_FORCE_NAMES, np.asarray(f)))


@pytest.mark.parametrize("level", [2, 3])
@pytest.mark.parametrize("share", [0.0, 0.4, 0.75, 1.0])
def test_steady_drive_is_rolling_resistance_split_by_the_share(level, share):
    """Straight at constant speed the traction equals the rolling resistance
    ``c_rr m g`` (closed form), and the front axle carries ``share`` of it."""
    p = Params().replace(front_drive_torque_share=share)
    t, u = profile(12.0, 0.0, 0.0, 5.0)
    r = simulate(level, p, t, u, initial_state(level, p, speed_mps=5.0))
    f = axle_forces(level, p, r)
    w = r["t"] > 8.0
    total = f["drive_front_n"][w] + f["drive_rear_n"][w]
    np.testing.assert_allclose(total, p.rolling_resistance_coeff * p.mass_kg * G, rtol=1e-3)
    np.testing.assert_allclose(f["drive_front_n"][w], share * total, rtol=1e-3, atol=0.5)
    if level == 2:
        return  # level 2 has one slip, the carrier's, on both axles
    v = r["ground_speed_mps"][w]
    if share == 0.0:  # the front wheels roll free: no slip, wheel speed = ground speed / R
        np.testing.assert_allclose(r["front_wheel_speed_radps"][w] * p.rolling_radius_m, v, rtol=1e-9)
    if share == 1.0:
        np.testing.assert_allclose(r["rear_wheel_speed_radps"][w] * p.rolling_radius_m, v, rtol=1e-9)
    if 0.0 < share < 1.0:
        # the differential's kinematics: the share-weighted wheel speed is the carrier's
        # (DriveSpeedRatio x engine speed), while the two axles slip differently
        carrier = r["drive_speed_ratio"][w] * r["engine_speed_rpm"][w] * math.pi / 30
        weighted = share * r["front_wheel_speed_radps"][w] + (1 - share) * r["rear_wheel_speed_radps"][w]
        np.testing.assert_allclose(weighted, carrier, rtol=1e-9)


@pytest.mark.parametrize("share", [0.0, 0.5])
def test_lugre_split_and_load_transfer_under_full_throttle(share):
    """Full throttle from 1 m/s (about 1.7 m/s^2): the front axle carries ``share`` of a
    traction of about 10 kN within 1 %, and the front load falls by ``m a_x h / L``."""
    p = Params().replace(front_drive_torque_share=share)
    t, u = profile(6.0, 0.0, 0.0, 10.0)
    r = simulate(3, p, t, u, initial_state(3, p, speed_mps=1.0))
    f = axle_forces(3, p, r)
    w = (r["t"] > 1.0) & (r["t"] < 4.5)  # the quasi-steady part of the acceleration
    total = f["drive_front_n"][w] + f["drive_rear_n"][w]
    assert total.min() > 8000.0
    np.testing.assert_allclose(f["drive_front_n"][w] / total, share, atol=0.01 * max(share, 0.1))
    if share == 0.0:
        assert np.max(np.abs(f["slip_front_mps"][w])) < 1e-12
    else:
        assert np.all(f["slip_front_mps"][w] > 1.3 * f["slip_rear_mps"][w])  # the lighter axle slips more
    m, L, lf = p.mass_kg, p.wheelbase_m, p.cog_to_front_axle_m
    transfer = m * r["ax_mps2"][w] * DEFAULT_OPTIONS.cog_height_m / L
    np.testing.assert_allclose(f["fz_front_n"][w], m * G * (L - lf) / L - transfer, atol=0.02 * transfer.mean())
    np.testing.assert_allclose(f["fz_front_n"][w] + f["fz_rear_n"][w], m * G, rtol=1e-12)


@pytest.mark.parametrize("level", [2, 3])
def test_front_drive_force_turns_with_the_front_axle(level):
    """Front-wheel drive in a steady turn: the body's lateral force is
    ``sum(Fx_w sin(delta) + Fy_w cos(delta))`` over the axles, and the drive's share of
    it (``Fx_w sin(delta_f)`` on the front) is not negligible."""
    p = Params().replace(front_drive_torque_share=1.0)
    t, u = profile(15.0, 30.0, 0.0, 2.0)
    r = simulate(level, p, t, u, initial_state(level, p, speed_mps=2.0))
    f = axle_forces(level, p, r)
    w = r["t"] > 10.0
    df, dr = r["front_axle_angle_deg"][w] * DEG, r["rear_axle_angle_deg"][w] * DEG
    fy_body = (f["fx_front_n"][w] * np.sin(df) + f["fy_front_n"][w] * np.cos(df)
               + f["fx_rear_n"][w] * np.sin(dr) + f["fy_rear_n"][w] * np.cos(dr))
    np.testing.assert_allclose(p.mass_kg * r["ay_mps2"][w], fy_body, rtol=1e-9)
    assert np.all(f["drive_front_n"][w] * np.sin(df) > 0.03 * p.mass_kg * r["ay_mps2"][w])
    assert np.all(np.abs(f["drive_rear_n"][w]) < 1e-6 * f["drive_front_n"][w])


@pytest.mark.parametrize("level", [2, 3])
def test_lateral_acceleration_saturates_at_mu_g_on_low_friction(level):
    """A steady 20/0 turn asking for 1.2 and 1.8 mu g on mu = 0.3 ground: the lateral
    acceleration settles at about mu g whatever the speed, each axle's combined force
    stays inside its circle ``mu Fz``, and with mu = 0.8 the same turn gets what it asks."""
    mu = 0.3
    p = Params().replace(tyre_friction_coeff=mu)
    radius = p.wheelbase_m / math.tan(20 * DEG)
    ay = []
    for speed in (5.0, 6.0):
        assert speed**2 / radius > 1.2 * mu * G
        t, u = profile(25.0, 20.0, 0.0, speed)
        r = simulate(level, p, t, u, initial_state(level, p, speed_mps=speed))
        w = r["t"] > 18.0
        ay.append(np.mean(r["ay_mps2"][w]))
        assert np.max(np.hypot(r["ax_mps2"], r["ay_mps2"])) < mu * G
        f = axle_forces(level, p, r)
        for axle in ("front", "rear"):
            combined = np.hypot(f[f"fx_{axle}_n"], f[f"fy_{axle}_n"])
            assert np.all(combined <= mu * f[f"fz_{axle}_n"] * (1 + 1e-9))
    assert ay[0] == pytest.approx(mu * G, rel=0.06) and ay[1] == pytest.approx(mu * G, rel=0.06)
    assert abs(ay[1] - ay[0]) < 0.03 * mu * G
    t, u = profile(25.0, 20.0, 0.0, 6.0)
    grip = simulate(level, Params(), t, u, initial_state(level, speed_mps=6.0))
    assert np.mean(grip["ay_mps2"][grip["t"] > 18.0]) > 1.2 * mu * G


@pytest.mark.parametrize("share", [0.0, 1.0])
def test_level3_jacobian_is_finite_at_the_share_limits(share):
    f = model_function(3)
    x, u, p = ca.SX.sym("x", f.size1_in(0)), ca.SX.sym("u", 3), ca.SX.sym("p", f.size1_in(2))
    xdot, y = f(x, u, p)
    jac = ca.Function("j", [x, u, p], [ca.jacobian(ca.vertcat(xdot, y), ca.vertcat(x, p))])
    pv = Params().replace(front_drive_torque_share=share).to_vector()
    for x0, u0 in ((initial_state(3), [0.0, 0.0, 0.0]),
                   (initial_state(3, speed_mps=3.0, front_deg=20.0, rear_deg=-6.0), [35.0, -12.0, 3.0])):
        assert np.all(np.isfinite(np.asarray(jac(x0, u0, pv))))


def test_axle_forces_function_is_for_the_dynamic_levels():
    assert axle_forces_function(2).size1_out(0) == len(AXLE_FORCE_NAMES)
    with pytest.raises(UsageError, match="level 1"):
        axle_forces_function(1)
