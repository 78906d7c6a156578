"""Logs of a tractor that is not the fitted model (issue 17: no inverse crime).

The "foreign" tractor is simulated at another model level than the one fitted (LuGre
tyre friction with load transfer, or the kinematic level), with an engine unlike the
built-in one (another full-load curve, rated speed, droop, idle speed and friction), the
sensors one control cycle late (:data:`LATENCY_S`: each channel's value is the one of
20 ms before its frame), and its log re-timed as a real logger stamps it (:mod:`retiming`: jitter, drops,
a clock of its own).  The fit then has to find the body's parameters through all of it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from retiming import Retiming, retime

from gtrac_id.can.dbc import load_database
from gtrac_id.bus.encode_channels import ChannelNoise, encode_run
from gtrac_id.can.io import write_log
from gtrac_id.model import Params
from gtrac_id.model.powertrain import EngineMap
from gtrac_id.sim.logs import DEFAULT_ORIGIN, simulate_scenario

#: An engine unlike the built-in one: a 6-cylinder's flatter curve with its peak lower in
#: the speed range, rated at 2100 rpm, a tighter droop, a lower idle, more friction.
FOREIGN_ENGINE = EngineMap(
    full_load_rpm=(900.0, 1100.0, 1300.0, 1500.0, 1700.0, 1900.0, 2100.0, 2300.0),
    full_load_nm=(390.0, 480.0, 560.0, 590.0, 575.0, 530.0, 460.0, 330.0),
    rated_rpm=2100.0, idle_rpm=800.0, droop=0.06, friction_nm=(32.0, 0.05))

#: The foreign tractor's body: every fitted parameter off the model's defaults.
FOREIGN_PARAMS = Params().replace(
    mass_kg=5600.0, yaw_inertia_kgm2=9100.0, cog_to_front_axle_m=1.36, cornering_stiffness_front_n_per_rad=64000.0,
    cornering_stiffness_rear_n_per_rad=150000.0, steer_time_constant_front_s=0.27, steer_time_constant_rear_s=0.33,
    steer_rate_limit_front_deg_s=21.0, steer_rate_limit_rear_deg_s=15.5, steer_deadband_deg=0.28,
    rolling_resistance_coeff=0.055, cvt_ratio_rate_per_s=0.0085, engine_inertia_kgm2=2.4)

#: Channels the tractor's sensors measure (delayed by the latency); the commands and the
#: automation computer's status fields are what it sent, on time.
MEASURED = ("front_axle_angle_deg", "rear_axle_angle_deg", "yaw_rate_dps", "ground_speed_mps", "wheel_speed_mps",
            "engine_speed_rpm", "engine_torque_pct", "drive_speed_ratio", "front_wheel_speed_radps",
            "rear_wheel_speed_radps", "heading_deg", "course_deg", "sog_mps", "ax_mps2", "ay_mps2", "curvature_per_m",
            "x_m", "y_m")

#: The sensors' latency: one control cycle of the bus (can-interface.md: the commands'
#: and the fast messages' period), s.
LATENCY_S = 0.02

#: A real logger: 0.2 ms of jitter, 0.1 % of frames lost (runs of up to 3), its own clock from zero.
LOGGER = Retiming(jitter_s=0.0002, drop_fraction=0.001, drop_run=3, clock="zero", seed=7)


def delayed(run: dict, latency: bool = True) -> dict:
    """The run with every measured channel :data:`LATENCY_S` late (compass angles
    interpolated unwrapped)."""
    if not latency:
        return run
    out = dict(run)
    t = np.asarray(run["time_s"], float)
    for name in MEASURED:
        if name not in run:
            continue
        v = np.asarray(run[name], float)
        angle = name in ("heading_deg", "course_deg")
        if angle:
            v = np.unwrap(v, period=360.0)
        d = np.interp(t - LATENCY_S, t, v)
        out[name] = np.mod(d, 360.0) if angle else d
    return out


def write_foreign_log(path: Path, scenario, *, params: Params = FOREIGN_PARAMS, model: str = "dynamic-lugre",
                      engine: EngineMap = FOREIGN_ENGINE, latency: bool = True, logger: Retiming | None = LOGGER,
                      seed: int = 1) -> Path:
    """Simulate ``scenario`` on the foreign tractor and write it as its logger would."""
    run = delayed(simulate_scenario(scenario, params, model=model, engine=engine), latency)
    frames = encode_run(load_database(), run, noise=ChannelNoise(), seed=seed, origin=DEFAULT_ORIGIN)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if logger is None:
        write_log(path, [frames])
        return path
    clean = path.with_name(path.name + ".clean.log")
    write_log(clean, [frames])
    retime(clean, path, logger)
    clean.unlink()
    return path
