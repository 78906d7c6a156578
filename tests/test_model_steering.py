"""The steering actuator (:mod:`gtrac_id.model.steering`) against its closed forms (issue 17).

The actuator, with the stop ``L``, deadband ``D``, time constant ``tau``, rate limit
``R``, the stop's time constant ``T`` (``STOP_TIME_CONSTANT_S``), ``k = tau / T`` and
the smoothing widths ``W`` (stop) and ``w`` (deadband)::

    d(delta)/dt = sat(clamp(deadband(cmd - delta, D), -k (L + delta), k (L - delta)) / tau, R)

Hard (unsmoothed) closed forms it must meet, and what the smoothing changes in them:

- a command beyond the stop by more than ``D`` holds the axle on the stop: it rests
  ``(W / k) exp(-(cmd - D - L) / W)`` short of it (10 deg beyond: exp(-194), nothing);
- a command inside the stop, or within ``D`` of it, rests at ``cmd - D`` from below;
  inside the deadband the angle still creeps, ``w ln(1 + t / tau)`` past it after ``t``;
- a large step ramps at ``R``, then, ``R T`` before the stop, lags onto it with ``T``.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from gtrac_id.model.params import Params
from gtrac_id.model.integrate import initial_state, simulate
from gtrac_id.model.steering import DEADBAND_WIDTH_RAD, STOP_TIME_CONSTANT_S, STOP_WIDTH_RAD, steer_rate

DEG = math.pi / 180
T = STOP_TIME_CONSTANT_S
W_DEG = STOP_WIDTH_RAD / DEG  # the stop's smoothing width, deg
WD_DEG = DEADBAND_WIDTH_RAD / DEG  # the deadband's, deg

#: The brief's case: a 35 deg front stop, a 0.3 deg deadband; the rear stop 20 deg.
PARAMS = Params().replace(steer_limit_front_deg=35.0, steer_limit_rear_deg=20.0, steer_deadband_deg=0.3)
AXLES = {  # axle: (sign of its command, stop, rate limit, time constant)
    axle: (sign, getattr(PARAMS, f"steer_limit_{axle}_deg"), getattr(PARAMS, f"steer_rate_limit_{axle}_deg_s"),
           getattr(PARAMS, f"steer_time_constant_{axle}_s"))
    for axle, sign in (("front", 1.0), ("rear", -1.0))
}


def step(front: float, rear: float, duration: float, dt: float = 0.001, params: Params = PARAMS,
         front0: float = 0.0, rear0: float = 0.0) -> dict:
    """Both axles stepped from ``front0``/``rear0`` to the commands (deg), the tractor at rest."""
    t = np.arange(0.0, duration + 1e-9, 0.02)
    u = np.column_stack([np.full(t.size, front), np.full(t.size, rear), np.zeros(t.size)])
    return simulate(1, params, t, u, initial_state(1, params, front_deg=front0, rear_deg=rear0), dt=dt)


def rate_function(tau: float = 0.2, rate_deg_s: float = 25.0, deadband_deg: float = 0.3,
                  limit_deg: float = 35.0) -> ca.Function:
    """``f(delta, cmd) -> d(delta)/dt``, all in rad (and rad/s), of one axle."""
    d, c = ca.SX.sym("d"), ca.SX.sym("c")
    rate = steer_rate(d, c, tau, rate_deg_s * DEG, deadband_deg * DEG, limit_deg * DEG)
    return ca.Function("f", [d, c], [rate])


# --------------------------------------------------------------------------- on the stop


def test_a_command_beyond_the_stop_holds_the_axle_on_the_stop():
    """45 deg against the 35 deg stop (and -45 against the rear's 20), deadband 0.3 deg:
    the axle rests on the stop, not one deadband short of it.  The closed-form rest,
    ``(W/k) exp(-(cmd - D - L)/W)`` short, is exp(-194) (front) and exp(-494) (rear) of
    a degree: zero.  The approach's tail ``R T exp(-t/T)`` is under 1e-12 deg 2 s after
    arrival (t = 1.4 s front, 1 s rear); 1e-9 deg leaves room for rounding only."""
    r = step(45.0, -45.0, 6.0)
    for axle, (sign, limit, _, _) in AXLES.items():
        angle = sign * r[f"{axle}_axle_angle_deg"]
        held = r["t"] >= 3.5
        assert np.max(np.abs(angle[held] - limit)) < 1e-9, axle
        assert np.max(angle) <= limit + 1e-12, axle


@pytest.mark.parametrize("past", [0.3, 0.4, 0.5])
def test_the_rest_near_the_stop_matches_its_closed_form(past):
    """A command ``past`` deg beyond stop plus deadband rests ``(W/k) exp(-past/W)``
    short of the stop (leading order; the terms left out, ``s (k - 1) / W`` and
    ``exp(-past/W) / 2``, are under 3e-3 of it here): the root of the rate, found
    directly."""
    tau, limit, deadband = 0.2, 35.0, 0.3
    f = rate_function(tau=tau, deadband_deg=deadband, limit_deg=limit)
    cmd = (limit + deadband + past) * DEG
    k = tau / T
    expected = W_DEG / k * math.exp(-past / W_DEG)
    s = brentq(lambda x: float(f(limit * DEG - x, cmd)), 0.0, 0.01 * DEG, xtol=1e-22, rtol=1e-15) / DEG
    assert s == pytest.approx(expected, rel=3e-3)


# --------------------------------------------------------------------------- inside the stop


@pytest.mark.parametrize("front, rear", [(30.0, -12.0), (35.2, -20.1), (-30.0, 12.0), (-35.2, 20.1)])
def test_a_command_inside_or_within_the_deadband_of_the_stop_rests_one_deadband_short(front, rear):
    """30 deg (inside the 35 deg stop) and 35.2 deg (beyond it, but by less than the
    0.3 deg deadband) rest at ``cmd - D`` from below (from above for a negative
    command), inside the stop.  The deadband's smoothing lets the angle creep past
    ``cmd - D``: ``w ln(1 + t/tau)`` after ``t`` s at the deadband's edge (``dx/dt =
    -w exp(x/w) / tau`` for the excess error ``x``), 0.008 deg after 10 s; the stop's
    own smoothing is ``exp(-k * 0.1 deg / W)`` here, nothing."""
    duration = 12.0
    r = step(front, rear, duration)
    for axle, cmd in (("front", front), ("rear", rear)):
        _, limit, _, tau = AXLES[axle]
        sign = math.copysign(1.0, cmd)
        angle = sign * r[f"{axle}_axle_angle_deg"][-1]
        rest = abs(cmd) - PARAMS.steer_deadband_deg
        creep = WD_DEG * math.log(1 + duration / tau)
        assert 0.0 <= angle - rest <= creep, (axle, angle - rest, creep)
        assert angle < limit - 0.09


# --------------------------------------------------------------------------- the approach


@pytest.mark.parametrize("dt", [0.001, 0.01])
def test_the_approach_ramps_at_the_rate_limit_then_lags_onto_the_stop(dt):
    """A step from 0 to 45 deg (front; rear to -45): the deadbanded error over ``tau``
    is at least 4.7 times the rate limit on the way (118 deg/s at 0.6 L), so the order-8
    saturation holds the rate to ``R (1 - 5e-7)``: the slope is the rate limit.  Hard
    closed form of the time to get within ``eps`` of the stop: the ramp up to ``R T``
    before it, then the lag of time constant ``T``::

        t_eps = (L - R T) / R + T ln(R T / eps)

    The saturation's rounding of the corner between the two adds ``T * 0.0284``
    (``T`` times the integral of ``1/sat(x) - 1/min(x, 1)``, ``sat(x) = x / (1 +
    x^8)^(1/8)``): 0.85 ms.  Measured (crossing interpolated on the step grid): 1.5004 s
    front, 1.0937 s rear, within 12 us of it at 1 ms steps and 0.4 ms at 10 ms (RK4 and
    the interpolation of the lag over ``h/T = 1/3``).
    """
    r = step(45.0, -45.0, 3.0, dt=dt)
    eps = 0.01
    for axle, (sign, limit, rate, _) in AXLES.items():
        angle = sign * r[f"{axle}_axle_angle_deg"]
        mid = (angle > 0.2 * limit) & (angle < 0.6 * limit)
        slope = np.polyfit(r["t"][mid], angle[mid], 1)[0]
        assert slope == pytest.approx(rate, rel=1e-5), axle
        t_eps = (limit - rate * T) / rate + T * math.log(rate * T / eps) + 0.0284 * T
        i = np.flatnonzero(angle >= limit - eps)[0]
        t_hit = np.interp(limit - eps, angle[i - 1:i + 1], r["t"][i - 1:i + 1])
        assert t_hit == pytest.approx(t_eps, abs=5e-5 + 0.1 * dt), axle


def test_an_angle_past_the_stop_returns_onto_it_in_the_stop_time_constant():
    """A state beyond the stop (a shooting node at a measured angle over a fitted stop)
    is pushed back as the lag ``(L - delta) / T``: 0.5 deg past is ``0.5 exp(-t/T)``
    after ``t``.  The saturation slows the start by ``(d / (T R))^8 / 8`` (0.5 % front,
    3 % rear at 0.5 deg), which leaves the distance up to 0.4 % longer (measured 0.06 %
    and 0.35 %)."""
    r = step(45.0, -45.0, 1.0, front0=35.5, rear0=-20.5)
    for axle, (sign, limit, _, _) in AXLES.items():
        angle = sign * r[f"{axle}_axle_angle_deg"]
        for t in (0.1, 0.2, 0.3):
            i = round(t / 0.001)
            assert angle[i] - limit == pytest.approx(0.5 * math.exp(-t / T), rel=5e-3), (axle, t)
        assert np.min(angle) >= limit - 1e-12


# --------------------------------------------------------------------------- never past it, not stiff


@pytest.mark.parametrize("dt", [0.001, 0.01, 0.02, 0.05])
def test_rk4_never_steps_past_the_stop(dt):
    """At the fit's steps (10-20 ms) and beyond, RK4 does not carry the axle past the
    stop: from rest, and from every start within 2 deg of it, for commands just past
    stop plus deadband to far beyond.  (On the stop's linear piece RK4 multiplies the
    distance by ``R(-h/T) > 0``; the corner is checked here.)"""
    r = step(45.0, -45.0, 3.0, dt=dt)
    for axle, (sign, limit, _, _) in AXLES.items():
        assert np.max(sign * r[f"{axle}_axle_angle_deg"]) <= limit + 1e-12, (axle, dt)
    f = rate_function().map(4000)
    limit = 35.0 * DEG
    for cmd in (35.35, 36.0, 45.0, 90.0):
        x = np.linspace(limit - 2.0 * DEG, limit, 4000)
        c = np.full(x.size, cmd * DEG)
        k1 = np.asarray(f(x, c)).ravel()
        k2 = np.asarray(f(x + dt / 2 * k1, c)).ravel()
        k3 = np.asarray(f(x + dt / 2 * k2, c)).ravel()
        k4 = np.asarray(f(x + dt * k3, c)).ravel()
        x1 = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        assert np.max(x1) <= limit + 1e-15, (cmd, dt, (np.max(x1) - limit) / DEG)


@pytest.mark.parametrize("tau", [0.2, 0.01])
def test_the_stop_adds_no_time_constant_faster_than_its_own(tau):
    """``0 <= -d(rate)/d(delta) <= max(1/tau, 1/T)`` everywhere (RK4 at 20 ms is stable
    to 139/s): the stop is not stiff, and the rate never grows with the angle.  The
    first and second derivatives are finite for IPOPT."""
    f = rate_function(tau=tau)
    d, c = ca.SX.sym("d"), ca.SX.sym("c")
    rate = f(d, c)
    jac = ca.Function("j", [d, c], [ca.jacobian(rate, d), ca.hessian(rate, ca.vertcat(d, c))[0]])
    deltas = np.linspace(-36.0, 36.0, 721) * DEG
    for cmd in (-60.0, -35.3, -10.0, 0.0, 0.2, 34.9, 35.3, 35.6, 60.0):
        j, h = jac.map(deltas.size)(deltas, np.full(deltas.size, cmd * DEG))
        j, h = np.asarray(j).ravel(), np.asarray(h)
        assert np.all(np.isfinite(j)) and np.all(np.isfinite(h))
        assert np.max(j) <= 1e-12 and np.min(j) >= -max(1 / tau, 1 / T) * (1 + 1e-9), (cmd, np.min(j))


def test_a_stop_of_zero_holds_the_axle_at_zero():
    """``smooth_clamp`` with equal bounds returns them: a locked axle stays at 0."""
    p = PARAMS.replace(steer_limit_rear_deg=0.0)
    r = step(10.0, -10.0, 2.0, params=p)
    assert np.max(np.abs(r["rear_axle_angle_deg"])) == 0.0
