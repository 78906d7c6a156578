"""The axle steering actuator: deadband, first-order lag, rate limit, mechanical stop.

One axle's angle ``delta`` (rad) follows its command ``cmd`` (rad); ``L`` is the stop,
``tau`` the time constant, ``T = STOP_TIME_CONSTANT_S`` and ``k = tau / T``::

    error     = deadband(cmd - delta, deadband_half)                  # valve overlap, resolution
    reach     = smooth_clamp(error, -k (L + delta), k (L - delta))    # the mechanical stop
    d(delta)  = smooth_sat(reach / tau, rate_limit)                   # lag, then rate limit

- **Deadband.** It acts on the error to the *command*: inside ``+-deadband_half`` the
  valve does not open, and an error larger than it keeps pushing with the excess.  A
  command inside the stops settles at ``cmd - deadband_half`` (from below; from above
  at ``cmd + deadband_half``).
- **Lag and rate limit.** Away from the stop the axle is a first-order lag of time
  constant ``tau`` on the deadbanded error (63 % of a small step after ``tau``); a
  large step ramps at ``rate_limit``.
- **Stop.** The stop bounds the angle itself, not the command: the valve's rate
  ``error / tau`` is cut to ``(L - delta) / T``, what carries the axle onto the stop
  in time ``T`` (to ``-(L + delta) / T`` at the other stop).  A command more than
  ``deadband_half`` beyond the stop therefore drives the axle onto the stop, at the
  rate limit until about ``rate_limit * T`` before it (0.75 deg at 25 deg/s), then as
  a lag of time constant ``T``, and holds it there: it rests
  ``(W / k) exp(-(cmd - deadband_half - L) / W)`` short of the stop
  (``W = STOP_WIDTH_RAD``; at tau = 0.2 s, 2e-5 deg with the command 0.3 deg past stop
  plus deadband, 2e-11 deg from 1 deg past).  A command within ``deadband_half`` of
  the stop, or inside it, rests at ``cmd - deadband_half``, inside.  The static map is
  ``min(cmd - deadband_half, L)``, rounded over about ``W`` of the command.

Why a fixed ``T`` and not the axle's own ``tau`` for the approach: the valve does not
know where the stop is.  With a command 10 deg beyond it the error stays large, the valve
stays open and the axle runs at its rate limit until metal meets metal.  A lag of time
constant ``tau`` onto the stop (clamping the valve's target at the stop) would brake
from ``rate_limit * tau`` (5 deg) before the stop and get within 0.01 deg of it about
0.9 s later than this model does; a fit of a minimum-turn-radius log would then trade
the time constant against the stop.  ``T`` is as fast as the fit's integrator allows and
no faster: the fit integrates the model with explicit RK4 at 10-20 ms steps, stable for
``h / T < 2.78``; at 20 ms (``h / T = 0.67``) an RK4 step is off the exact lag by
``|R(-h/T) - exp(-h/T)| = 1e-3`` of the remaining distance (3e-5 at 10 ms), under a
thousandth of a degree on the last 0.75 deg, for the few steps the approach lasts.  The
actuator's fastest rate is ``|d(rate)/d(delta)| <= max(1/tau, 1/T)`` (the deadband, the
clamp's weights and the saturation have slopes in [0, 1], the clamp's bounds slope
``k``): the stop adds no time constant shorter than ``T``.  (With ``tau < T`` the last
approach onto the stop is at ``T``, slower than the lag.)

Never past the stop: in continuous time the angle exceeds ``L`` by at most
``(W / k) exp(-2 k L / W)``, 1e-118 deg for a stop of 1 deg at tau = 0.2 s and 2e-19 deg
even at ``k = 1``; a stop of 0 holds the axle at 0 exactly (``smooth_clamp`` with equal
bounds returns them).  On the stop's linear piece an RK4 step multiplies the distance to
the stop by ``R(-h/T) = 1 - h/T + ... + (h/T)^4/24``, which is positive for every step
(an even Taylor polynomial of ``exp`` has no real root), so RK4 does not step past it
either (tests/test_model_steering.py checks it through the corner at steps up to 50 ms).
"""

from __future__ import annotations

from typing import Any

from gtrac_id.model.smooth import deadband, smooth_clamp, smooth_sat

__all__ = ["DEADBAND_WIDTH_RAD", "STOP_TIME_CONSTANT_S", "STOP_WIDTH_RAD", "steer_rate"]

#: Smoothing width of the mechanical stop (0.05 deg): the static map
#: ``min(cmd - deadband, stop)`` is rounded over about this much of the command (over
#: ``W tau / STOP_TIME_CONSTANT_S``-th of it, 0.0075 deg at tau = 0.2 s, in the angle on
#: the way onto the stop).
STOP_WIDTH_RAD = 0.05 * 3.141592653589793 / 180.0
#: Smoothing width of the deadband corners (0.002 deg).  Inside the deadband the angle
#: still creeps at ``w*exp(-(D-|e|)/w)/tau``: with a small ``w`` it stops within a few
#: ``w`` of the deadband edge (a 0.01 deg width crept 0.05 deg in 10 s).
DEADBAND_WIDTH_RAD = 0.002 * 3.141592653589793 / 180.0
#: Time constant of the last approach onto the mechanical stop, s (see the module
#: docstring: as fast as RK4 at the fit's 10-20 ms steps integrates accurately).
STOP_TIME_CONSTANT_S = 0.03


def steer_rate(
    delta: Any,
    cmd: Any,
    tau_s: Any,
    rate_limit_rad_s: Any,
    deadband_rad: Any,
    limit_rad: Any,
) -> Any:
    """Time derivative of one axle's angle.

    Parameters
    ----------
    delta : casadi SX/MX or float
        Axle angle, rad (ISO 8855: positive turns the vehicle left).
    cmd : casadi SX/MX or float
        Commanded axle angle, rad.
    tau_s : casadi SX/MX or float
        First-order time constant, s.
    rate_limit_rad_s : casadi SX/MX or float
        Largest angular rate, rad/s.
    deadband_rad : casadi SX/MX or float
        Half-width subtracted from the error to the command, rad.
    limit_rad : casadi SX/MX or float
        Mechanical stop, rad (symmetric): bounds ``delta`` itself.

    Returns
    -------
    casadi SX/MX or float
        d(delta)/dt, rad/s.
    """
    error = deadband(cmd - delta, deadband_rad, DEADBAND_WIDTH_RAD)
    k = tau_s / STOP_TIME_CONSTANT_S
    reach = smooth_clamp(error, -k * (limit_rad + delta), k * (limit_rad - delta), STOP_WIDTH_RAD)
    return smooth_sat(reach / tau_s, rate_limit_rad_s)
