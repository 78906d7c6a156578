"""The simulator: API, input hold, RK4 convergence, speed."""

from __future__ import annotations


import numpy as np
import pytest

from gtrac_id.errors import UsageError
from gtrac_id.model import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    Params,
    initial_state,
    model_function,
    rk4_step,
    simulate,
    state_names,
)


def turn_profile(duration=10.0):
    t = np.arange(0.0, duration + 1e-9, 0.02)
    u = np.zeros((t.size, 3))
    u[:, 0] = np.where(t >= 1.0, 20.0, 0.0)
    u[:, 1] = np.where(t >= 1.0, -6.0, 0.0)
    u[:, 2] = 3.0
    return t, u


@pytest.mark.parametrize("level", [1, 2, 3, "kinematic", "dynamic-linear", "dynamic-lugre"])
def test_result_layout(level):
    t, u = turn_profile(2.0)
    r = simulate(level, None, t, u, dt=0.01)
    assert r["t"].shape == (201,)
    assert r["t"][-1] == pytest.approx(2.0)
    for name in OUTPUT_NAMES + INPUT_NAMES:
        assert r[name].shape == (201,), name
        assert np.all(np.isfinite(r[name])), name
    assert r["state"].shape == (201, len(state_names(level)))
    assert np.all((r["heading_deg"] >= 0) & (r["heading_deg"] < 360))
    assert np.all((r["course_deg"] >= 0) & (r["course_deg"] < 360))


def test_commands_are_held_between_samples():
    t = np.array([0.0, 0.5, 1.0])
    u = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    r = simulate(1, None, t, u, dt=0.1)
    assert list(r["front_axle_angle_cmd_deg"]) == [0, 0, 0, 0, 0, 5, 5, 5, 5, 5, 5]


def test_rk4_converges():
    t, u = turn_profile(8.0)
    x0 = initial_state(2, speed_mps=3.0)
    coarse = simulate(2, None, t, u, x0, dt=0.002)
    fine = simulate(2, None, t, u, x0, dt=0.001)
    err = np.hypot(coarse["x_m"][-1] - fine["x_m"][-1], coarse["y_m"][-1] - fine["y_m"][-1])
    assert err < 1e-4


def test_initial_state_rolling():
    p = Params()
    x0 = initial_state(1, p, speed_mps=4.0, front_deg=10.0, yaw_deg=90.0)
    f = model_function(1)
    _, y = f(x0, [10.0, 0.0, 4.0], p.to_vector())
    y = dict(zip(OUTPUT_NAMES, np.asarray(y).ravel()))
    assert y["wheel_speed_mps"] == pytest.approx(4.0)
    assert y["heading_deg"] == pytest.approx(0.0)
    assert y["front_axle_angle_deg"] == pytest.approx(10.0)


def test_bad_arguments():
    t, u = turn_profile(1.0)
    with pytest.raises(UsageError, match="shape"):
        simulate(1, None, t, u[:, :2])
    with pytest.raises(UsageError, match="increasing"):
        simulate(1, None, t[::-1], u)
    with pytest.raises(UsageError, match="unknown model level 4"):
        simulate(4, None, t, u)
    with pytest.raises(UsageError, match="unknown model"):
        simulate("quantum", None, t, u)


def test_functions_are_cached_and_shared():
    assert model_function(1) is model_function("kinematic")
    assert rk4_step(2, 0.001) is rk4_step(2, 0.001)


def test_vm_and_compiled_loops_agree():
    t, u = turn_profile(3.0)
    a = simulate(2, None, t, u, jit=False)
    b = simulate(2, None, t, u, jit=True)
    assert np.allclose(a["state"], b["state"], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("level", [1, 2, 3])
def test_sixty_seconds_at_one_millisecond(level):
    """A minute at 1 ms steps gives every step (how fast: benchmarks/simulate.py)."""
    t, u = turn_profile(60.0)
    r = simulate(level, None, t, u)
    assert r["t"].size == 60001 and all(np.all(np.isfinite(v)) for v in r.values())


@pytest.mark.parametrize("level", [1, 2])
def test_cvodes_agrees_with_rk4(level):
    t, u = turn_profile(6.0)
    x0 = initial_state(level, speed_mps=3.0)
    a = simulate(level, None, t, u, x0)
    b = simulate(level, None, t, u, x0, method="cvodes")
    for name in ("x_m", "y_m", "yaw_rate_dps", "engine_speed_rpm", "front_axle_angle_deg"):
        assert np.allclose(a[name], b[name], atol=1e-3, rtol=1e-5), name
    with pytest.raises(UsageError, match="unknown integration method"):
        simulate(level, None, t, u, method="euler")


def test_reverse_driving():
    t = np.arange(0.0, 20.0 + 1e-9, 0.02)
    for level in (1, 2):
        u = np.column_stack([np.zeros(t.size), np.zeros(t.size), np.full(t.size, -2.0)])
        r = simulate(level, None, t, u)
        assert np.mean(r["ground_speed_mps"][-100:]) == pytest.approx(-2.0, rel=0.01)
        assert np.mean(r["drive_speed_ratio"][-100:]) < 0
        # heading 90 (east) reversing: course 270
        assert np.mean(r["course_deg"][-100:]) == pytest.approx(270.0, abs=1e-3)
        u[:, 0] = 20.0
        r = simulate(level, None, t, u)
        # reversing with the front axle steered left turns the vehicle clockwise
        assert np.mean(r["yaw_rate_dps"][-100:]) < -10


def test_limit_acceleration():
    from gtrac_id.model.integrate import limit_acceleration

    t = np.arange(0.0, 5.0 + 1e-9, 0.02)
    v = limit_acceleration(t, np.full(t.size, 3.0), 1.0)
    assert v[0] == 0.0 and v[-1] == pytest.approx(3.0)
    assert np.max(np.diff(v) / np.diff(t)) == pytest.approx(1.0)
    assert np.allclose(limit_acceleration(t, np.full(t.size, 3.0), np.inf), 3.0)
    r = simulate(1, None, t, np.column_stack([np.zeros(t.size), np.zeros(t.size), v]))
    i = np.searchsorted(r["t"], 2.0)
    assert r["wheel_speed_mps"][i] == pytest.approx(2.0, abs=0.25)  # the CVT lags ~0.2 s
