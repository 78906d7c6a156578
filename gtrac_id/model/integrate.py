"""Integrate the model over a command profile: fixed-step RK4 as a ``casadi.Function``.

CVODES (``simulate(..., method="cvodes")``) is the variable-step alternative, a check on
the fixed step.

:func:`rk4_step` builds one RK4 step from the same :func:`~gtrac_id.model.vehicle.model_function`
the fit uses; :func:`simulate` runs it over a whole profile with ``mapaccum`` (one call
into CasADi's virtual machine, no Python loop per step).
"""

from __future__ import annotations

import os
import tempfile

from functools import cache, lru_cache
from typing import Any
import shutil

import casadi as ca
import numpy as np

from gtrac_id.errors import UsageError
import gtrac_id.model.powertrain as pt
from gtrac_id.model.params import Params
from gtrac_id.model.vehicle import (
    DEFAULT_OPTIONS,
    DEG,
    INPUT_NAMES,
    OUTPUT_NAMES,
    ModelOptions,
    level_of,
    model_function,
    state_names,
)

__all__ = ["CHUNK_STEPS", "initial_state", "limit_acceleration", "rk4_step", "simulate"]

#: Steps per call of the compiled loop (the profile is run in chunks of this many).
CHUNK_STEPS = 2000


@cache
def _runner(level: int, dt: float, options: ModelOptions, chunk: int, jit: bool) -> ca.Function:
    """``run(x0, U, p) -> (X, Y)``: ``chunk`` RK4 steps; U (3, chunk), X (n_x, chunk), Y (20, chunk)."""
    step = rk4_step(level, dt, options)
    run = step.mapaccum("run", chunk)
    x0 = ca.MX.sym("x0", step.size1_in(0))
    u = ca.MX.sym("u", step.size1_in(1), chunk)
    p = ca.MX.sym("p", step.size1_in(2))
    outs = run(x0, u, p)
    if jit:
        # CasADi writes the generated C source and the shared object next to the current
        # folder unless told otherwise: keep both in the temporary folder, and clean up.
        tmp = tempfile.gettempdir() + os.sep
        opts = {
            "jit": True,
            "compiler": "shell",
            "jit_name": "gtrac_id_jit",
            "jit_temp_suffix": True,
            "jit_cleanup": True,
            "jit_options": {"flags": ["-O2"], "verbose": False, "directory": tmp},
        }
        try:
            return ca.Function("run_jit", [x0, u, p], outs, opts)
        except RuntimeError:  # no working C compiler: fall back to the virtual machine
            return ca.Function("run", [x0, u, p], outs)
    return ca.Function("run", [x0, u, p], outs)


@lru_cache(maxsize=8)
def _cvodes(level: int, dt: float, n_steps: int, options: ModelOptions, tol: float) -> ca.Function:
    """CVODES over ``n_steps`` intervals of ``dt``, inputs held on each interval."""
    f = model_function(level, options)
    x = ca.SX.sym("x", f.size1_in(0))
    u = ca.SX.sym("u", f.size1_in(1))
    p = ca.SX.sym("p", f.size1_in(2))
    xdot, _ = f(x, u, p)
    grid = [dt * (k + 1) for k in range(n_steps)]
    return ca.integrator("sim_cvodes", "cvodes", {"x": x, "u": u, "p": p, "ode": xdot}, 0.0, grid,
                         {"abstol": tol, "reltol": tol})


def _jit_default() -> bool:
    return shutil.which("gcc") is not None or shutil.which("cc") is not None


def rk4_step(level: int | str, dt: float, options: ModelOptions = DEFAULT_OPTIONS) -> ca.Function:
    """One classical RK4 step of length ``dt`` (s) with the input held.

    Returns
    -------
    casadi.Function
        ``F(x, u, p) -> (x_next, y)``: ``x`` (n_x,), ``u`` (3,), ``p`` (29,); ``y`` (20,)
        are the outputs at the start of the step.
    """
    return _rk4(level_of(level), float(dt), options)


@cache
def _rk4(level: int, dt: float, options: ModelOptions) -> ca.Function:
    f = model_function(level, options)
    x = ca.SX.sym("x", f.size1_in(0))
    u = ca.SX.sym("u", f.size1_in(1))
    p = ca.SX.sym("p", f.size1_in(2))
    k1, y = f(x, u, p)
    k2, _ = f(x + dt / 2 * k1, u, p)
    k3, _ = f(x + dt / 2 * k2, u, p)
    k4, _ = f(x + dt * k3, u, p)
    x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("rk4", [x, u, p], [x_next, y], ["x", "u", "p"], ["x_next", "y"])


def limit_acceleration(t: Any, speed_cmd: Any, max_accel: Any, v0: float = 0.0) -> np.ndarray:
    """The speed command as the tractor's speed controller ramps it: ``|dv/dt| <= max_accel``.

    GTRAC_SpeedCommand carries a MaxAcceleration (0xFF = no limit); the model's input
    is the speed setpoint, so an acceleration-limited command is ramped here first.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times, s, increasing.
    speed_cmd : array_like, shape (n,)
        Signed target speeds, m/s.
    max_accel : float or array_like, shape (n,)
        Largest acceleration, m/s^2, per sample (``inf`` or NaN: no limit).
    v0 : float
        Setpoint before the first sample, m/s.

    Returns
    -------
    numpy.ndarray, shape (n,)
        The ramped setpoint, m/s.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    v = np.asarray(speed_cmd, dtype=float).reshape(-1)
    a = np.broadcast_to(np.asarray(max_accel, dtype=float), v.shape)
    out = np.empty_like(v)
    prev, t_prev = float(v0), t[0] if t.size else 0.0
    for i in range(v.size):
        lim = a[i] * (t[i] - t_prev) if np.isfinite(a[i]) else np.inf
        prev = prev + float(np.clip(v[i] - prev, -lim, lim))
        out[i] = prev
        t_prev = t[i]
    return out


def initial_state(
    level: int | str,
    params: Params | None = None,
    *,
    speed_mps: float = 0.0,
    front_deg: float = 0.0,
    rear_deg: float = 0.0,
    x_m: float = 0.0,
    y_m: float = 0.0,
    yaw_deg: float = 0.0,
    engine_speed_rpm: float | None = None,
    engine: pt.EngineMap = pt.DEFAULT_ENGINE,
) -> np.ndarray:
    """A state vector, shape (n_x,): at rest with the engine at idle, or rolling straight.

    With ``speed_mps`` not zero the engine runs at ``engine``'s rated speed (or at ``engine_speed_rpm``
    when given and finite, e.g. the first EEC1 sample of a replayed log) and the CVT
    ratio gives that speed (levels 2, 3: ``vx = speed_mps``, ``vy = r = 0``; level 3:
    bristles undeflected); the axles stand at ``front_deg`` / ``rear_deg``.
    """
    params = params or Params()
    lv = level_of(level)
    names = state_names(lv)
    rpm = engine.idle_rpm if speed_mps == 0.0 else engine.rated_rpm
    if engine_speed_rpm is not None and np.isfinite(engine_speed_rpm) and engine_speed_rpm > 0.0:
        rpm = float(engine_speed_rpm)
    we = rpm / pt.RPM_PER_RAD_S
    values = {
        "x_m": x_m,
        "y_m": y_m,
        "yaw_rad": yaw_deg * DEG,
        "vx_mps": speed_mps,
        "vy_mps": 0.0,
        "yaw_rate_radps": 0.0,
        "front_axle_angle_rad": front_deg * DEG,
        "rear_axle_angle_rad": rear_deg * DEG,
        "engine_speed_radps": we,
        "drive_speed_ratio": speed_mps / (params.rolling_radius_m * we),
        "lugre_zx_front_m": 0.0,
        "lugre_zy_front_m": 0.0,
        "lugre_zx_rear_m": 0.0,
        "lugre_zy_rear_m": 0.0,
    }
    return np.array([values[n] for n in names], dtype=float)


def _rk4_steps(lv: int, dt: float, options: ModelOptions, jit: bool, x0: np.ndarray, u_grid: np.ndarray,
               p: np.ndarray, states: np.ndarray, outputs: np.ndarray) -> None:
    """Fixed-step RK4 over the grid, :data:`CHUNK_STEPS` steps per call of the compiled
    runner: fills ``states[1:]`` (m, n_x) and ``outputs[:-1]`` (m, n_y) in place."""
    n_steps, nx = states.shape[0] - 1, states.shape[1]
    ny = outputs.shape[1]
    chunk = min(CHUNK_STEPS, n_steps)
    run = _runner(lv, dt, options, chunk, jit)
    # Column-major (n, chunk) CasADi matrices are C-contiguous (chunk, n) arrays.
    buf, evaluate = run.buffer()
    x_in = np.array(x0, dtype=float)
    u_in = np.empty((chunk, len(INPUT_NAMES)))
    p_in = np.ascontiguousarray(p, dtype=float)
    x_out = np.empty((chunk, nx))
    y_out = np.empty((chunk, ny))
    buf.set_arg(0, memoryview(x_in))
    buf.set_arg(1, memoryview(u_in))
    buf.set_arg(2, memoryview(p_in))
    buf.set_res(0, memoryview(x_out))
    buf.set_res(1, memoryview(y_out))
    for start in range(0, n_steps, chunk):
        n = min(chunk, n_steps - start)
        u_in[:n] = u_grid[start:start + n]
        u_in[n:] = u_grid[start + n - 1]
        evaluate()
        states[start + 1:start + 1 + n] = x_out[:n]
        outputs[start:start + n] = y_out[:n]
        x_in[:] = x_out[n - 1]


def simulate(
    level: int | str,
    params: Params | None,
    t: Any,
    u: Any,
    x0: Any = None,
    dt: float = 0.001,
    options: ModelOptions = DEFAULT_OPTIONS,
    jit: bool | None = None,
    method: str = "rk4",
    tol: float = 1e-8,
) -> dict[str, np.ndarray]:
    """Simulate a command profile with fixed-step RK4.

    Parameters
    ----------
    level : int or str
        Model level (1 ``kinematic``, 2 ``dynamic-linear``, 3 ``dynamic-lugre``).
    params : Params or None
        Parameters (None: the defaults).
    t : array_like, shape (n,)
        Times of the command samples, s, increasing.
    u : array_like, shape (n, 3)
        Commands (:data:`~gtrac_id.model.vehicle.INPUT_NAMES`: front and rear axle angle
        commands in deg, speed command in m/s), each held until the next sample.
    x0 : array_like, shape (n_x,), optional
        Initial state (default :func:`initial_state` at rest).
    dt : float
        Integration step, s.
    options : ModelOptions
        Numerical settings of the model.
    jit : bool, optional
        Compile the stepping loop to C (default: when a C compiler is on the PATH;
        about 0.5 s once per process, level and ``dt``).
    method : {"rk4", "cvodes"}
        Fixed-step RK4 (default), or CasADi's CVODES (variable step, BDF) with the
        commands held over each ``dt`` interval; the outputs are on the same grid.
    tol : float
        CVODES relative and absolute tolerance.

    Returns
    -------
    dict of str to numpy.ndarray
        ``t`` (m,) on the step grid ``t[0] + k*dt`` up to ``t[-1]``; every output of
        :data:`~gtrac_id.model.vehicle.OUTPUT_NAMES`, shape (m,) (``heading_deg`` and
        ``course_deg`` wrapped to [0, 360)); the commands held at the grid (``INPUT_NAMES``);
        ``state``, shape (m, n_x).
    """
    params = params or Params()
    lv = level_of(level)
    t = np.asarray(t, dtype=float).reshape(-1)
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        u = u.reshape(1, -1)
    if u.shape != (t.size, len(INPUT_NAMES)):
        raise UsageError(f"commands have shape {u.shape}, expected ({t.size}, {len(INPUT_NAMES)})")
    if t.size == 0 or np.any(np.diff(t) < 0) or not np.all(np.isfinite(t)):
        raise UsageError("command times must be finite and increasing")
    if not dt > 0:
        raise UsageError(f"step {dt} must be > 0")
    x0 = initial_state(lv, params, engine=options.engine) if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
    n_steps = int(np.floor((t[-1] - t[0]) / dt + 1e-9))
    grid = t[0] + dt * np.arange(n_steps + 1)
    idx = np.clip(np.searchsorted(t, grid + 1e-9 * dt, side="right") - 1, 0, t.size - 1)
    u_grid = u[idx]  # (m, 3)
    p = params.to_vector()
    nx, ny = x0.size, len(OUTPUT_NAMES)
    states = np.empty((n_steps + 1, nx))
    states[0] = x0
    outputs = np.empty((n_steps + 1, ny))
    if method == "cvodes" and n_steps > 0:
        integ = _cvodes(lv, float(dt), n_steps, options, float(tol))
        res = integ(x0=x0, u=u_grid[:-1].T, p=p)
        states[1:] = np.asarray(res["xf"]).T
        f_map = model_function(lv, options).map(n_steps + 1)
        outputs[:] = np.asarray(f_map(states.T, u_grid.T, p)[1]).T
    elif method != "rk4":
        raise UsageError(f"unknown integration method '{method}' (expected rk4 or cvodes)")
    elif n_steps > 0:
        _rk4_steps(lv, float(dt), options, _jit_default() if jit is None else bool(jit), x0, u_grid, p, states, outputs)
    if method == "rk4":
        _, y_last = model_function(lv, options)(states[-1], u_grid[-1], p)
        outputs[-1] = np.asarray(y_last).reshape(-1)
    result: dict[str, np.ndarray] = {"t": grid}
    for i, name in enumerate(OUTPUT_NAMES):
        result[name] = outputs[:, i].copy()
    # The compass channels (gtrac_id.bus.channels.ANGLE_CHANNELS, not imported: an FMU
    # carries model/ and errors.py only).
    for name in ("heading_deg", "course_deg"):
        result[name] = np.mod(result[name], 360.0)
    for i, name in enumerate(INPUT_NAMES):
        result[name] = u_grid[:, i].copy()
    result["state"] = states
    return result
