"""Synthetic G-trac bus traffic: every message of the bus (can/encode.BUS_SCHEDULE) at its period.

Much faster than the built-in model and enough for decoding: a tractor
driving at constant speed through a cycle of steering setpoints with a kinematic
four-wheel-steering single track and first-order axle lags, as a run of canonical
channels that the encoder (:func:`gtrac_id.bus.encode_channels.encode_run`) puts on the
bus.  It makes the large logs of the decode benchmarks (``logs/`` holds the model-made
suite of :mod:`gtrac_id.sim.samples`), and the encoded signal values are returned so that
tests can compare a decode with them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtrac_id.geo import LocalFrame
from gtrac_id.can.dbc import Database
from gtrac_id.bus.encode_channels import encode_run, run_signals
from gtrac_id.can.frames import FrameChunk

__all__ = ["SyntheticDrive", "synthetic_run", "synthetic_bus"]

EPOCH_START_S = 1_781_000_000.0  # 2026-06-09, a plausible epoch time for a recording


@dataclass(frozen=True)
class SyntheticDrive:
    """The drive that the synthetic traffic describes.

    Attributes
    ----------
    duration_s : float
    speed_mps : float
        Constant ground speed.
    wheelbase_m : float
    steer_time_constant_s : float
        First-order lag of both axles.
    setpoints_deg : tuple of (front, rear) pairs
        Cycled every ``setpoint_period_s``; ISO 8855 (positive left).
    setpoint_period_s : float
    start_s : float
        Timestamp of the first frame (epoch seconds).
    lat0_deg, lon0_deg, height_m : float
        Start position (the Lintrac's home, Kundl, Tyrol).
    engine_reference_torque_nm : float
    """

    duration_s: float = 60.0
    speed_mps: float = 2.0
    wheelbase_m: float = 2.5
    steer_time_constant_s: float = 0.25
    setpoints_deg: tuple[tuple[float, float], ...] = ((20.0, 0.0), (10.0, 10.0), (35.0, -12.0), (0.0, 0.0))
    setpoint_period_s: float = 15.0
    start_s: float = EPOCH_START_S
    lat0_deg: float = 47.4700
    lon0_deg: float = 11.9900
    height_m: float = 520.0
    engine_reference_torque_nm: float = 560.0


def _kinematics(drive: SyntheticDrive, dt: float = 0.01):
    """Integrate the drive on a fine grid; return a dict of state arrays and the grid."""
    t = np.arange(0.0, drive.duration_s + dt, dt)
    k = (t // drive.setpoint_period_s).astype(int) % len(drive.setpoints_deg)
    sp = np.asarray(drive.setpoints_deg)[k]
    cmd_f, cmd_r = sp[:, 0], sp[:, 1]
    a = dt / (drive.steer_time_constant_s + dt)
    df = np.empty_like(t)
    dr = np.empty_like(t)
    df[0], dr[0] = cmd_f[0], cmd_r[0]
    for i in range(1, t.size):  # a first-order lag: tiny loop over a fine grid, not over frames
        df[i] = df[i - 1] + a * (cmd_f[i] - df[i - 1])
        dr[i] = dr[i - 1] + a * (cmd_r[i] - dr[i - 1])
    tf, tr = np.tan(np.radians(df)), np.tan(np.radians(dr))
    v = drive.speed_mps
    yaw_rate = v * (tf - tr) / drive.wheelbase_m  # rad/s, positive left (rear-axle reference)
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (yaw_rate[1:] + yaw_rate[:-1]) * dt)])
    course = yaw + np.radians(dr)  # the rear axle moves along its wheels' direction
    east = np.concatenate([[0.0], np.cumsum(v * np.sin(np.pi / 2 - course[:-1]) * dt)])
    north = np.concatenate([[0.0], np.cumsum(v * np.cos(np.pi / 2 - course[:-1]) * dt)])
    return t, dict(cmd_f=cmd_f, cmd_r=cmd_r, df=df, dr=dr, yaw_rate=yaw_rate, yaw=yaw, course=course, east=east, north=north)


def synthetic_run(drive: SyntheticDrive = SyntheticDrive()) -> dict[str, np.ndarray]:
    """The drive as a run of canonical channels on a 10 ms grid.

    Returns
    -------
    dict of str to ndarray, each shape (n,)
        ``time_s`` (s from the start) and the canonical channels (ISO 8855 angles,
        compass heading and course, x_m/y_m about the start point), plus the status
        field ``max_accel_mps2``.
    """
    t, k = _kinematics(drive)
    v = drive.speed_mps
    n = t.size
    rpm = 1500.0 + 20.0 * np.sin(0.3 * t)
    rear_w = v / 0.80
    cmd_curv = (np.tan(np.radians(k["cmd_f"])) - np.tan(np.radians(k["cmd_r"]))) / drive.wheelbase_m
    return {
        "time_s": t,
        "front_axle_angle_deg": k["df"],
        "rear_axle_angle_deg": k["dr"],
        "front_axle_angle_cmd_deg": k["cmd_f"],
        "rear_axle_angle_cmd_deg": k["cmd_r"],
        "engine_speed_rpm": rpm,
        "engine_torque_pct": np.full(n, 38.0),
        "engine_reference_torque_nm": np.full(n, drive.engine_reference_torque_nm),
        "wheel_speed_mps": np.full(n, v * 1.03),
        "ground_speed_mps": np.full(n, v),
        "speed_cmd_mps": np.full(n, v),
        "max_accel_mps2": np.full(n, 0.5),
        "x_m": k["east"],
        "y_m": k["north"],
        "heading_deg": np.mod(90.0 - np.degrees(k["yaw"]), 360.0),
        "course_deg": np.mod(90.0 - np.degrees(k["course"]), 360.0),
        "sog_mps": np.full(n, v),
        "yaw_rate_dps": np.degrees(k["yaw_rate"]),
        "ay_mps2": v * k["yaw_rate"],
        "ax_mps2": np.zeros(n),
        "drive_speed_ratio": rear_w / (rpm * 2 * np.pi / 60.0),
        "front_wheel_speed_radps": np.full(n, v / 0.65),
        "rear_wheel_speed_radps": np.full(n, rear_w),
        "curvature_cmd_per_m": cmd_curv,
        "curvature_per_m": k["yaw_rate"] / v,
    }


def synthetic_bus(database: Database, drive: SyntheticDrive = SyntheticDrive()) -> tuple[FrameChunk, dict]:
    """Frames of the whole bus for ``drive``, in time order, and the values they encode.

    Returns
    -------
    frames : FrameChunk
    signals : dict of int to (time_s, dict of str to ndarray)
        Per PGN, the epoch times of its samples and the physical signal values that were
        encoded (what a decode must give back, within half a resolution step).
    """
    run = synthetic_run(drive)
    origin = LocalFrame(drive.lat0_deg, drive.lon0_deg, drive.height_m)
    frames = encode_run(database, run, start_s=drive.start_s, origin=origin)
    return frames, run_signals(run, start_s=drive.start_s, origin=origin)
