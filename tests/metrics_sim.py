"""Simulated logs with known truth for the maneuver, metrics and compare tests.

Each log is written once per test session (cached here, so the three test modules share
them): the built-in model drives a scenario, the encoder writes the whole bus with sensor
noise (0.05 deg axle angles, 1 cm GNSS per axis, ...), and the true run (1 ms grid) is
kept beside the log for the tests to hold the metrics to.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gtrac_id.model.scenarios import FRONT, MAX_ACCEL, REAR, SPEED, STATUS, Scenario, Setpoints, get_scenario, hold, ramp

START_S = 1_781_000_000.0


@dataclass
class SimLog:
    """A simulated log and its truth."""

    path: Path
    run: dict  # canonical channels on the 1 ms grid, time_s from 0 (x_m/y_m: antenna)
    sim: dict  # the model's outputs (x_m/y_m: rear-axle centre)
    start_s: float  # log time of run time 0
    params: object

    def window_run(self, window: tuple[float, float]) -> np.ndarray:
        """Mask of the run's samples inside a window given in log time."""
        t = self.run["time_s"] + self.start_s
        return (t >= window[0]) & (t <= window[1])


def turn_scenario(name: str, front: float, rear: float, speed: float, hold_s: float) -> Scenario:
    """A turn test like the built-in ones (standstill, 0.5 m/s^2 to ``speed``, steering
    step at 6 s) with the steering held ``hold_s`` seconds, then a 3 s stop."""
    t_cruise = 1.0 + speed / 0.5
    t_stop = 6.0 + hold_s
    duration = t_stop + 5.0
    segs = (
        hold(MAX_ACCEL, 0.0, duration, 0.5),
        hold(SPEED, 0.0, 1.0, 0.0),
        ramp(SPEED, 1.0, t_cruise, speed, from_=0.0),
        hold(SPEED, t_cruise, t_stop, speed),
        ramp(SPEED, t_stop, t_stop + 3.0, 0.0, from_=speed),
        hold(SPEED, t_stop + 3.0, duration, 0.0),
        hold(FRONT, 0.0, 6.0, 0.0),
        hold(FRONT, 6.0, duration, front),
        hold(REAR, 0.0, 6.0, 0.0),
        hold(REAR, 6.0, duration, rear),
        hold(STATUS, 0.0, duration, 1),
    )
    kind = "min_turn_radius" if name.startswith("min") else "turn"
    return Scenario(name, "test turn", kind, Setpoints(front, rear, speed), duration, segs)


def real_params():
    """The synthetic 'real' tractor of the sample suite (slower actuators, wider deadband...)."""
    from gtrac_id.model import Params
    from gtrac_id.sim.samples import REAL_PARAMS

    return dataclasses.replace(Params(), **REAL_PARAMS)


def limited_step_scenario() -> Scenario:
    """A speed step from standstill to 5 m/s like the acceleration test, but with an
    acceleration limit of 1 m/s^2: not full throttle, so not an acceleration test."""
    segs = (
        hold(MAX_ACCEL, 0.0, 20.0, 1.0),
        hold(SPEED, 0.0, 2.0, 0.0),
        hold(SPEED, 2.0, 15.0, 5.0),
        hold(SPEED, 15.0, 20.0, 0.0),
        hold(STATUS, 0.0, 20.0, 1),
    )
    return Scenario("limited_step", "speed step with a limit", "other", Setpoints(0.0, 0.0, 5.0), 20.0, segs)


SCENARIOS = {
    "limited_step": limited_step_scenario,
    "turn_35_-12": lambda: get_scenario("turn_35_-12"),
    "turn_15_-5": lambda: turn_scenario("turn_15_-5", 15.0, -5.0, 2.0, 36.0),
    "crab_8_8": lambda: turn_scenario("crab_8_8", 8.0, 8.0, 1.5, 25.0),
    "min_turn": lambda: turn_scenario("min_turn", 45.0, -45.0, 1.5, 30.0),
    "acceleration": lambda: get_scenario("acceleration"),
    "identification": lambda: get_scenario("identification"),
}

_CACHE: dict[tuple, SimLog] = {}


def sim_log(folder: Path, scenario: str, *, params: str = "default", seed: int = 1, start_s: float = START_S,
            suffix: str = ".blf", commands: bool = True, noise: bool = True) -> SimLog:
    """Simulate ``scenario`` and write its log under ``folder`` (once per session)."""
    key = (scenario, params, seed, start_s, suffix, commands, noise)
    if key in _CACHE:
        return _CACHE[key]
    from gtrac_id.can.dbc import load_database
    from gtrac_id.can.encode import BUS_SCHEDULE
    from gtrac_id.bus.encode_channels import ChannelNoise, encode_run
    from gtrac_id.can.io import write_log
    from gtrac_id.model import ModelOptions, Params, simulate
    from gtrac_id.model.scenarios import commands as scenario_commands
    from gtrac_id.model.integrate import limit_acceleration
    from gtrac_id.sim.logs import DEFAULT_ORIGIN, scenario_run

    sc = SCENARIOS[scenario]()
    p = real_params() if params == "real" else Params()
    cmd = scenario_commands(sc)
    speed = limit_acceleration(cmd["time_s"], cmd["speed_cmd_mps"], cmd["max_accel_mps2"])
    u = np.column_stack([cmd["front_axle_angle_cmd_deg"], cmd["rear_axle_angle_cmd_deg"], speed])
    sim = simulate("dynamic-linear", p, cmd["time_s"], u, dt=0.001, options=ModelOptions())
    run = scenario_run(sim, cmd, p)
    messages = None if commands else [m for m in BUS_SCHEDULE if m not in (65297, 65298, 44288)]
    frames = encode_run(load_database(), run, start_s=start_s, noise=ChannelNoise() if noise else None, seed=seed,
                        origin=DEFAULT_ORIGIN, messages=messages)
    name = f"{scenario}_{params}_{seed}_{'cmd' if commands else 'nocmd'}{suffix}"
    path = Path(folder) / name
    write_log(path, [frames])
    log = SimLog(path=path, run=run, sim={k: np.asarray(v) for k, v in sim.items()}, start_s=start_s, params=p)
    _CACHE[key] = log
    return log


def true_mean(log: SimLog, channel: str, window: tuple[float, float]) -> float:
    """Mean of a true channel over a window (log time)."""
    return float(np.mean(log.run[channel][log.window_run(window)]))


def true_crossing(t: np.ndarray, v: np.ndarray, level: float, after: float) -> float:
    """First time at or after ``after`` that the true signal reaches ``level`` (interpolated)."""
    k0 = int(np.searchsorted(t, after))
    k = k0 + int(np.flatnonzero(v[k0:] >= level)[0])
    return float(t[k - 1] + (level - v[k - 1]) / (v[k] - v[k - 1]) * (t[k] - t[k - 1]))
