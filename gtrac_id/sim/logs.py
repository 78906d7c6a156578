"""Scenario -> built-in model -> the whole CAN bus: the functions behind ``gtrac-id simulate``.

This is where the model (which knows nothing of CAN) and the encoder (which knows
nothing of the model) meet: a scenario's command profile drives
:func:`gtrac_id.model.integrate`, the model's outputs become a run of canonical channels
(GNSS at the antenna, the axle commands and the automation computer's status fields
beside them), and :func:`gtrac_id.bus.encode_channels.encode_run` puts that run on the
bus with every message at its period.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from gtrac_id.analysis.logdata import read_log_data
from gtrac_id.bus.encode_channels import DEFAULT_START_S, MESSAGE_OFFSETS_S, ChannelNoise, encode_run, sample_times
from gtrac_id.can.dbc import load_database
from gtrac_id.can.decode import decode_message
from gtrac_id.can.encode import BUS_SCHEDULE, encode_message
from gtrac_id.can.io import write_log
from gtrac_id.errors import UsageError
from gtrac_id.geo import LocalFrame
from gtrac_id.model.integrate import initial_state, limit_acceleration, simulate
from gtrac_id.model.params import Params
from gtrac_id.model.powertrain import DEFAULT_ENGINE, ENGINE_REFERENCE_TORQUE_NM, GEAR_RATIOS, gear_of_ratio
from gtrac_id.model.scenarios import commands
from gtrac_id.model.vehicle import ModelOptions
from gtrac_id.outputs import check_not_input

__all__ = [
    "DEFAULT_ORIGIN",
    "simulate_scenario",
    "scenario_run",
    "write_scenario_log",
    "message_phase",
    "command_period_s",
    "REPLAY_SIGNALS",
    "replay_commands",
    "replay_inputs",
    "write_replay_log",
    "with_fixes",
    "model_options",
    "bus_quantised_commands",
    "applied_commands",
]

#: Where simulated tractors drive: Lindner's works at Kundl, Tyrol (ellipsoidal height).
DEFAULT_ORIGIN = LocalFrame(47.4700, 11.9900, 520.0)


#: The replay's start speed and axle angles are the mean of the log's samples while the
#: commands are still those of the start, over at most this many seconds.
START_SETTLE_S = 2.0


def _hold(t_cmd: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Zero-order hold of command samples ``values`` (at ``t_cmd``) onto times ``t``."""
    i = np.clip(np.searchsorted(t_cmd, t + 1e-9, side="right") - 1, 0, t_cmd.size - 1)
    return values[i]


def simulate_scenario(
    scenario, params=None, *, model: str = "dynamic-linear", dt_s: float = 0.001, transmission: str = "cvt",
    engine=None, command_period_s: float | None = None,
) -> dict:
    """Simulate one scenario with the built-in model.

    Parameters
    ----------
    scenario : gtrac_id.model.scenarios.Scenario
    params : gtrac_id.model.Params, optional
        Default: the model's defaults.
    model : {'kinematic', 'dynamic-linear', 'dynamic-lugre'}
    dt_s : float
        Integration step, s.
    transmission : {'cvt', 'stepped'}
        The power-split CVT, or the stepped box (:class:`gtrac_id.model.ModelOptions`).
    engine : EngineMap, optional
        The engine (default the built-in one; a parameters file's identified engine:
        :attr:`gtrac_id.model.ParamsFile.engine`).
    command_period_s : float, optional
        The automation computer's command period, s (default the bus's 20 ms): the
        tractor acts on each command from its message at that period.

    Returns
    -------
    dict of str to ndarray, each shape (m,)
        The run of canonical channels on the step grid (see :func:`scenario_run`).
    """
    params = params or Params()
    cmd = bus_quantised_commands(commands(scenario))
    t_u, u = applied_commands(cmd, command_period_s)
    sim = simulate(model, params, t_u, u, dt=dt_s, options=model_options(transmission, engine))
    return scenario_run(sim, cmd, params, transmission=transmission)


def model_options(transmission: str = "cvt", engine=None):
    """The :class:`~gtrac_id.model.ModelOptions` of a transmission and an engine map
    (None: the built-in engine)."""
    return ModelOptions(transmission=transmission, engine=engine or DEFAULT_ENGINE)


def bus_quantised_commands(cmd: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The commands rounded to what GTRAC_SteerCommand and GTRAC_SpeedCommand can carry.

    The tractor acts on the bus's values, so a simulated tractor must too: a scenario's
    MaxAcceleration of 0.25 m/s^2 goes on the bus as the nearest raw step, and a fit of
    the log would otherwise see a command the model never had.

    Parameters
    ----------
    cmd : mapping
        :func:`gtrac_id.model.scenarios.commands` output: ``time_s``,
        ``front_axle_angle_cmd_deg``, ``rear_axle_angle_cmd_deg`` (deg),
        ``speed_cmd_mps`` (signed, m/s), ``max_accel_mps2`` (NaN: no limit), ...

    Returns
    -------
    dict of str to ndarray
        The same keys; the four commanded values as the DBC's encoding rounds them.
    """
    db = load_database()
    out = dict(cmd)
    n = np.asarray(cmd["time_s"]).size
    steer = decode_message(db[65297], encode_message(db[65297], {
        "FrontAxleAngleCmd": np.asarray(cmd["front_axle_angle_cmd_deg"], np.float64),
        "RearAxleAngleCmd": np.asarray(cmd["rear_axle_angle_cmd_deg"], np.float64)}, n))
    v = np.asarray(cmd["speed_cmd_mps"], np.float64)
    speed = decode_message(db[65298], encode_message(db[65298], {
        "TargetSpeed": np.abs(v), "MaxAcceleration": np.asarray(cmd["max_accel_mps2"], np.float64)}, n))
    out["front_axle_angle_cmd_deg"] = steer["FrontAxleAngleCmd"]
    out["rear_axle_angle_cmd_deg"] = steer["RearAxleAngleCmd"]
    out["speed_cmd_mps"] = np.copysign(speed["TargetSpeed"], v)
    out["max_accel_mps2"] = speed["MaxAcceleration"]
    return out


def applied_commands(cmd: Mapping[str, np.ndarray], period_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The model's input as the simulated tractor gets it: each command from its message.

    The automation computer computes command ``k`` at ``time_s[k]``; GTRAC_SteerCommand
    and GTRAC_SpeedCommand carry it at their next send (:func:`~gtrac_id.can.
    encode_channels.sample_times`, the times the log will show) and the tractor acts on
    it from then.  So a fit that holds each logged command from its timestamp finds a
    command delay of zero, up to the integrator's step (the model's input changes on
    its ``dt`` grid, so a command acts from the next step: under 1 ms at 1 ms steps).
    The speed command is ramped by MaxAcceleration at the SpeedCommand times, as the
    tractor's speed controller does.

    Parameters
    ----------
    cmd : mapping
        As for :func:`bus_quantised_commands`, ``time_s`` from 0 (s).
    period_s : float, optional
        The automation computer's command period, s (default the bus schedule's 20 ms).

    Returns
    -------
    t_s : ndarray, shape (m,)
        Input sample times, s: the start, the end and every command message's time.
    u : ndarray, shape (m, 3)
        Front and rear axle angle commands (deg) and the ramped speed setpoint (m/s),
        held from each time to the next.
    """
    t_cmd = np.asarray(cmd["time_s"], np.float64)
    t0, t1 = float(t_cmd[0]), float(t_cmd[-1])
    t_steer = sample_times(65297, t0, t1, period_s=period_s)
    t_speed = sample_times(65298, t0, t1, period_s=period_s)
    front = _hold(t_cmd, np.asarray(cmd["front_axle_angle_cmd_deg"], np.float64), t_steer)
    rear = _hold(t_cmd, np.asarray(cmd["rear_axle_angle_cmd_deg"], np.float64), t_steer)
    speed = limit_acceleration(t_speed, _hold(t_cmd, np.asarray(cmd["speed_cmd_mps"], np.float64), t_speed),
                               _hold(t_cmd, np.asarray(cmd["max_accel_mps2"], np.float64), t_speed))
    return _input_grid(t_steer, front, rear, t_speed, speed, span=(t0, t1),
                       front0=float(cmd["front_axle_angle_cmd_deg"][0]),
                       rear0=float(cmd["rear_axle_angle_cmd_deg"][0]), speed0=float(speed[0]))


def _input_grid(t_steer, front, rear, t_speed, speed, *, span=None, front0=None, rear0=None, speed0=None):
    """The three model inputs on the union of the steer and speed message times, each held
    from its own messages (before its first message: the given start value, else its first)."""
    times = [np.asarray(t_steer, np.float64), np.asarray(t_speed, np.float64)]
    if span is not None:
        times.append(np.asarray(span, np.float64))
    t_u = np.unique(np.concatenate(times))

    def held(t_msg, v, v0):
        v = np.asarray(v, np.float64)
        return np.where(t_u < t_msg[0] - 1e-9, v[0] if v0 is None else v0, _hold(t_msg, v, t_u))

    u = np.column_stack([held(times[0], front, front0), held(times[0], rear, rear0), held(times[1], speed, speed0)])
    return t_u, u


def scenario_run(sim: Mapping[str, np.ndarray], cmd: Mapping[str, np.ndarray], params, transmission: str = "cvt") -> dict:
    """The model's outputs and the commands as one run of canonical channels.

    Parameters
    ----------
    sim : mapping
        :func:`gtrac_id.model.integrate` output (``t`` and the outputs, shape (m,)).
    cmd : mapping
        :func:`gtrac_id.model.scenarios.commands` output (20 ms command samples).
    params : gtrac_id.model.Params
    transmission : {'cvt', 'stepped'}
        With the stepped box, DriveStatus carries the engaged gear (from the ratio).

    Returns
    -------
    dict of str to ndarray, each shape (m,)
        ``time_s`` from the start; the canonical channels (``x_m``/``y_m`` at the GNSS
        antenna, since that is what the receiver reports); the commanded channels as the
        automation computer sent them (before the speed controller's ramp); the status
        fields ``steer_mode_cmd``, ``command_status`` and ``max_accel_mps2``.
    """
    t = np.asarray(sim["t"], np.float64)
    t0 = t[0]
    t_cmd = np.asarray(cmd["time_s"], np.float64) + t0
    run = {"time_s": t - t0}
    for name in (
        "front_axle_angle_deg", "rear_axle_angle_deg", "yaw_rate_dps", "ground_speed_mps", "wheel_speed_mps",
        "engine_speed_rpm", "engine_torque_pct", "drive_speed_ratio", "front_wheel_speed_radps",
        "rear_wheel_speed_radps", "heading_deg", "course_deg", "sog_mps", "ax_mps2", "ay_mps2", "curvature_per_m",
    ):
        run[name] = np.asarray(sim[name], np.float64)
    run["x_m"] = np.asarray(sim["antenna_x_m"], np.float64)
    run["y_m"] = np.asarray(sim["antenna_y_m"], np.float64)
    run["engine_reference_torque_nm"] = np.full(t.size, ENGINE_REFERENCE_TORQUE_NM)
    front_cmd = _hold(t_cmd, np.asarray(cmd["front_axle_angle_cmd_deg"], np.float64), t)
    rear_cmd = _hold(t_cmd, np.asarray(cmd["rear_axle_angle_cmd_deg"], np.float64), t)
    run["front_axle_angle_cmd_deg"] = front_cmd
    run["rear_axle_angle_cmd_deg"] = rear_cmd
    run["speed_cmd_mps"] = _hold(t_cmd, np.asarray(cmd["speed_cmd_mps"], np.float64), t)
    run["curvature_cmd_per_m"] = (np.tan(np.radians(front_cmd)) - np.tan(np.radians(rear_cmd))) / params.wheelbase_m
    for name in ("steer_mode_cmd", "command_status", "max_accel_mps2"):
        run[name] = _hold(t_cmd, np.asarray(cmd[name], np.float64), t)
    if transmission == "stepped":
        run["current_gear"] = np.asarray(gear_of_ratio(run["drive_speed_ratio"], GEAR_RATIOS), np.float64)
    return run


def write_scenario_log(
    out: str | Path,
    scenario,
    params=None,
    *,
    model: str = "dynamic-linear",
    seed: int | None = None,
    noise: bool = False,
    drop_fraction: float = 0.0,
    origin: LocalFrame = DEFAULT_ORIGIN,
    start_s: float | None = None,
    transmission: str = "cvt",
    engine=None,
    command_period_s: float | None = None,
) -> dict:
    """Simulate a scenario and write the whole bus to a log (format from the suffix).

    ``engine``: an :class:`~gtrac_id.model.powertrain.EngineMap` (default the built-in
    engine); ``command_period_s``: GTRAC_SteerCommand's and GTRAC_SpeedCommand's period
    on the bus and as the tractor acts on them (default the bus schedule's 20 ms).

    Returns
    -------
    dict
        ``frames`` written, ``duration_s``, ``model``, ``scenario``.
    """
    run = simulate_scenario(scenario, params, model=model, transmission=transmission, engine=engine,
                            command_period_s=command_period_s)
    start_s = DEFAULT_START_S if start_s is None else start_s
    phases = None if command_period_s is None else {
        pgn: (start_s + MESSAGE_OFFSETS_S[pgn], float(command_period_s)) for pgn in (65297, 65298)}
    frames = encode_run(
        load_database(),
        run,
        start_s=start_s,
        noise=ChannelNoise() if noise else None,
        seed=seed,
        drop_fraction=drop_fraction,
        origin=origin,
        phases=phases,
    )
    out = Path(out)
    n = write_log(out, [frames])  # whole or not at all (gtrac_id.outputs)
    return {"log": str(out), "frames": int(n), "duration_s": float(run["time_s"][-1]), "model": model, "scenario": scenario.name}


def with_fixes(params, fixes: Mapping[str, float]):
    """``params`` with the ``--fix`` values replaced."""
    return dataclasses.replace(params, **dict(fixes)) if fixes else params


#: What a replay reads of a log (:func:`replay_commands`): PGN -> the raw DBC signals of
#: the automation computer's commands and of the state the log starts in.
REPLAY_SIGNALS: dict[int, tuple[str, ...]] = {
    65297: ("FrontAxleAngleCmd", "RearAxleAngleCmd", "SteerModeCmd", "CommandStatus"),
    65298: ("TargetSpeed", "Direction", "MaxAcceleration"),
    65296: ("FrontAxleAngle", "RearAxleAngle"),
    65097: ("GroundBasedMachineSpeed",),
    129026: ("SOG",),
    127250: ("Heading",),
    129025: ("Latitude", "Longitude"),
    129029: ("Latitude", "Longitude", "Altitude"),
    61444: ("EngSpeed",),
}


def _timed_selection() -> dict[int, tuple[str, ...]]:
    """:data:`REPLAY_SIGNALS` and the sender of every message of the bus schedule."""
    kept = dict(REPLAY_SIGNALS)
    for pgn in BUS_SCHEDULE:
        kept[pgn] = kept.get(pgn, ()) + ("source_address",)
    return kept


def _log_samples(path: Path, timing: dict[int, np.ndarray] | None = None,
                 cache: Any = None) -> dict[int, dict[str, np.ndarray]]:
    """The samples of :data:`REPLAY_SIGNALS` in a log: pgn -> {time_s, signals...}, in
    time order, read by :func:`gtrac_id.analysis.logdata.read_log_data` (the decode's own
    pipeline) or from ``cache`` (a :class:`gtrac_id.fleet.cache.DecodeCache`).

    ``timing``, if given, receives per PGN of the bus schedule the sample times (epoch s)
    sent from that message's scheduled source address.
    """
    kept = REPLAY_SIGNALS if timing is None else _timed_selection()
    data = read_log_data(path, signals=kept) if cache is None else cache.log_data(path, signals=kept)
    if timing is not None:
        for pgn, m in data.messages.items():
            if pgn in BUS_SCHEDULE and "source_address" in m:
                timing[pgn] = m["time_s"][m["source_address"] == BUS_SCHEDULE[pgn].source_address]
    return {pgn: m for pgn, m in data.messages.items() if pgn in REPLAY_SIGNALS}


#: message_phase: the first line is fitted over this many nominal periods (a clock 1000 ppm
#: off moves by a quarter period over it), then the span doubles until it covers the log.
_PHASE_FIRST_PERIODS = 256
#: message_phase: samples further off the line than this many periods are left out of it.
_PHASE_TRIM_PERIODS = 0.25


def _line(k: np.ndarray, r: np.ndarray) -> tuple[float, float] | None:
    """Least-squares ``r = a + b k`` (closed form); None when k does not vary."""
    km = float(k.mean())
    dk = k - km
    den = float(dk @ dk)
    if not den > 0:
        return None
    b = float(dk @ (r - r.mean())) / den
    return float(r.mean()) - b * km, b


def command_period_s(t: np.ndarray) -> float:
    """The period of a message from its sample times, s: the median positive spacing.

    Equal stamps (a USB logger stamps a burst of frames with one time) are left out, so a
    burst does not make the period zero; 0 with fewer than two distinct times.
    """
    d = np.diff(np.asarray(t, np.float64))
    d = d[d > 0]
    return float(np.median(d)) if d.size else 0.0


def message_phase(time_s: np.ndarray, period_s: float) -> tuple[float, float]:
    """The schedule of one periodic message from its sample times: ``(t_first, period)``.

    A straight line ``t = t_first + k * period`` is fitted by least squares to the samples
    numbered by whole periods ``k``, so that a logger's jitter averages out and a clock
    drift shows in the period.  The numbers come from the line itself, refined over a
    growing span (the first 256 periods, then twice as many each time): each sample gets
    the nearest whole period of the line fitted so far, so that dropped frames and gaps
    (a gap of n periods counts n), equal stamps (a USB logger stamps a burst of frames
    with one time) and late stamps do not shift the count, and no error adds up from one
    sample to the next.  Samples more than a quarter period off the line (a burst's late
    stamp) are left out of it.  The count starts from the nominal period, or, when both
    the median positive spacing and the mean spacing (the span over the samples) are more
    than 10 % off it (a message sent at another rate), from the median positive spacing.
    For a log without jitter ``t_first`` is the first sample's time.

    Parameters
    ----------
    time_s : ndarray of float64, shape (n,)
        The message's sample times, s (any clock), n >= 1.
    period_s : float
        The nominal period, s: returned when fewer than 3 samples (or samples that do not
        span a period) tell another.

    Returns
    -------
    (float, float)
        The fitted time of the first sample (s, on the log's clock) and the period (s).
    """
    t = np.sort(np.asarray(time_s, np.float64).reshape(-1))
    if t.size < 3:
        return float(t[0]), float(period_s)
    rel = t - t[0]  # relative to the first sample: epoch seconds lose digits
    d = np.diff(rel)
    pos = d[d > 0]
    if pos.size == 0:
        return float(t[0]), float(period_s)
    local = float(np.median(pos))
    mean = float(rel[-1]) / (rel.size - 1)  # counts every sample, those stamped alike too
    near = period_s > 0 and min(abs(local / period_s - 1.0), abs(mean / period_s - 1.0)) < 0.1
    b = float(period_s) if near else local
    # the first sample's phase: the circular mean over the first span (a late first stamp
    # must not set the count)
    m = int(np.searchsorted(rel, _PHASE_FIRST_PERIODS * b, side="right"))
    ang = 2.0 * np.pi * rel[:m] / b
    a = b / (2.0 * np.pi) * float(np.arctan2(np.sin(ang).mean(), np.cos(ang).mean()))
    span = _PHASE_FIRST_PERIODS * b
    while True:
        m = int(np.searchsorted(rel, span, side="right"))
        k = np.round((rel[:m] - a) / b)
        fit = _line(k, rel[:m])
        if fit is None:
            return float(t[0]), float(period_s)
        off = np.abs(rel[:m] - (fit[0] + fit[1] * k)) > _PHASE_TRIM_PERIODS * fit[1]
        if off.any() and (~off).sum() >= 3:
            fit = _line(k[~off], rel[:m][~off]) or fit
        a, b = fit
        if m == rel.size:
            break
        span *= 2.0
    return float(t[0] + (a + b * float(k[0]))), float(b)


def replay_inputs(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, float], dict[int, tuple[float, float]]]:
    """:func:`replay_commands` and the schedule of the log's messages, in one pass.

    Returns
    -------
    commands, start
        As :func:`replay_commands`.
    phases : dict of int to (float, float)
        Per PGN of the bus schedule (:data:`gtrac_id.can.encode.BUS_SCHEDULE`) that the log
        carries from its scheduled source address: ``(t_first, period)`` of
        :func:`message_phase` (epoch s, s), what
        :func:`gtrac_id.bus.encode_channels.encode_run` takes as ``phases``.
    """
    cmd, start, phases, _ = _replay_inputs(Path(path))
    return cmd, start, phases


def _replay_inputs(path: Path) -> tuple[dict[str, np.ndarray], dict[str, float], dict[int, tuple[float, float]],
                                        dict[str, np.ndarray]]:
    """:func:`replay_inputs` and the GTRAC_SpeedCommand frames themselves (``time_abs_s``,
    ``speed_cmd_mps`` signed, ``max_accel_mps2``), each at its own logged time."""
    timing: dict[int, np.ndarray] = {}
    speed_frames: dict[str, np.ndarray] = {}
    cmd, start = _replay_commands(path, timing, speed_frames)
    phases = {}
    for pgn, t in timing.items():
        if t.size:
            phases[pgn] = message_phase(t, BUS_SCHEDULE[pgn].period_s)
    return cmd, start, phases, speed_frames


def replay_commands(path: str | Path, *, speed_frames: bool = False, cache: Any = None):
    """The automation computer's commands in a log, and the state the log starts in.

    With ``speed_frames`` the GTRAC_SpeedCommand frames themselves come third, each at
    its own logged time (``time_abs_s``, ``speed_cmd_mps`` signed, ``max_accel_mps2``):
    a logger's bursts can stamp a cycle's two command frames a period apart.  With
    ``cache`` (a :class:`gtrac_id.fleet.cache.DecodeCache`) the log's samples come from
    the decode cache (and go into it on a miss).

    Returns
    -------
    commands : dict of str to ndarray, each shape (n,)
        At the GTRAC_SteerCommand timestamps (epoch s, ``time_abs_s``): the axle angle
        commands, the speed command of the same control cycle (the last GTRAC_SpeedCommand
        before the middle of the next steer period, signed by Direction),
        ``max_accel_mps2`` (NaN: no limit), ``steer_mode_cmd``, ``command_status``, plus
        ``time_s`` relative to the first command.
    start : dict of str to float
        ``t0_s`` (epoch of the first command), ``speed_mps``, ``front_deg``, ``rear_deg``,
        ``heading_deg``, ``lat_deg``, ``lon_deg``, ``height_m`` (129029's altitude),
        ``engine_speed_rpm`` (EEC1; NaN without it): the first values the log shows (the
        speed and axle angles: their mean while the commands are those of the start,
        over at most :data:`START_SETTLE_S`);
        ``speed_cmd_offset_s``: the median time from each SteerCommand to its cycle's
        SpeedCommand, s.
    """
    if not speed_frames:
        return _replay_commands(Path(path), cache=cache)
    frames: dict[str, np.ndarray] = {}
    cmd, start = _replay_commands(Path(path), None, frames, cache)
    return cmd, start, frames


def _first_change(values: list[np.ndarray], times: np.ndarray) -> float:
    """Time of the first command that differs from the first one (inf: none does)."""
    moved = np.zeros(times.shape, bool)
    for v in values:
        v = np.nan_to_num(np.asarray(v, np.float64))
        moved |= v != v[0]
    return float(times[np.argmax(moved)]) if moved.any() else np.inf

def _first_value(s: dict, pgn: int, name: str, default: float = 0.0, steady_until: float | None = None) -> float:
    """The first valid value of signal ``name`` of message ``pgn`` in the samples ``s``; with ``steady_until`` (a time the commands are steady
    until), the trimmed mean of the valid values before it, over at most
    :data:`START_SETTLE_S`: a measured start state without its sensor noise (an axle
    that starts inside its deadband stays where it starts, noise and all)."""
    v = s.get(pgn, {}).get(name)
    if v is None:
        return default
    ok = np.flatnonzero(np.isfinite(v))
    if not ok.size:
        return default
    if steady_until is not None:
        tt = s[pgn]["time_s"][ok]
        keep = (tt <= tt[0] + START_SETTLE_S) & (tt < steady_until)
        if not keep.any():
            return float(v[ok[0]])
        x = np.sort(v[ok][keep])
        cut = x.size // 10  # a 10 % trimmed mean: noise averaged, a stray sample ignored
        return float(np.mean(x[cut:x.size - cut]))
    return float(v[ok[0]])


def _replay_commands(path: Path, timing: dict[int, np.ndarray] | None = None,
                     speed_frames: dict[str, np.ndarray] | None = None, cache: Any = None,
                     ) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    s = _log_samples(path, timing, cache)
    if 65297 not in s or 65298 not in s:
        raise UsageError("the log has no GTRAC_SteerCommand and GTRAC_SpeedCommand to replay", path)
    steer, speed = s[65297], s[65298]
    t = steer["time_s"]
    sign = np.where(speed["Direction"] == 0, -1.0, 1.0)
    cmd = {
        "time_abs_s": t,
        "front_axle_angle_cmd_deg": np.nan_to_num(steer["FrontAxleAngleCmd"]),
        "rear_axle_angle_cmd_deg": np.nan_to_num(steer["RearAxleAngleCmd"]),
        "steer_mode_cmd": steer["SteerModeCmd"],
        "command_status": steer["CommandStatus"],
    }
    # the SpeedCommand of each control cycle: the last one before the middle of the next
    # steer period (the two messages of a cycle are sent close together, in either order)
    half = 0.5 * command_period_s(t)
    k = np.clip(np.searchsorted(speed["time_s"], t + half, side="right") - 1, 0, speed["time_s"].size - 1)
    signed = np.nan_to_num(speed["TargetSpeed"]) * sign
    cmd["speed_cmd_mps"] = signed[k]
    cmd["max_accel_mps2"] = speed["MaxAcceleration"][k]
    if speed_frames is not None:
        speed_frames.update(time_abs_s=speed["time_s"], speed_cmd_mps=signed, max_accel_mps2=speed["MaxAcceleration"])
    cmd["time_s"] = t - t[0]

    steer_steady = _first_change([steer["FrontAxleAngleCmd"], steer["RearAxleAngleCmd"]], t)
    speed_steady = _first_change([cmd["speed_cmd_mps"]], t)

    pos = 129029 if 129029 in s else 129025
    start = {
        "t0_s": float(t[0]),
        "speed_mps": _first_value(s, 65097, "GroundBasedMachineSpeed", _first_value(s, 129026, "SOG", steady_until=speed_steady),
                           steady_until=speed_steady),
        "front_deg": _first_value(s, 65296, "FrontAxleAngle", steady_until=steer_steady),
        "rear_deg": _first_value(s, 65296, "RearAxleAngle", steady_until=steer_steady),
        "heading_deg": float(np.degrees(_first_value(s, 127250, "Heading"))),
        "lat_deg": _first_value(s, pos, "Latitude", DEFAULT_ORIGIN.lat0_deg),
        "lon_deg": _first_value(s, pos, "Longitude", DEFAULT_ORIGIN.lon0_deg),
        "height_m": _first_value(s, 129029, "Altitude", DEFAULT_ORIGIN.height0_m),
        "engine_speed_rpm": _first_value(s, 61444, "EngSpeed", float("nan")),
        # when each cycle's SpeedCommand came relative to its SteerCommand (s, median)
        "speed_cmd_offset_s": float(np.median(speed["time_s"][k] - t)) if t.size else 0.0,
    }
    return cmd, start


def _shown_commands(cmd: Mapping[str, np.ndarray], t_speed: np.ndarray,
                    speed_frames: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """What the twin's command frames carry: each message's values from its own real frames.

    The twin's frames fall at the real ones' fitted instants (the phases), which a
    logger's jitter or bursts may put a little before the real frame's stamp, so each
    twin frame carries the values of the real frame of the same message nearest to it:
    held from half a period before each real frame.

    Parameters
    ----------
    cmd : mapping
        :func:`replay_commands` output (``time_s`` from the first steer command, s).
    t_speed : ndarray, shape (m,)
        The GTRAC_SpeedCommand frames' times on the same axis, s.
    speed_frames : mapping
        Their ``speed_cmd_mps`` (signed, m/s) and ``max_accel_mps2`` (NaN: no limit).

    Returns
    -------
    dict of str to ndarray
        ``time_s`` (the union of both messages' hold times) and the command channels that
        :func:`scenario_run` puts on the bus, each held from its own message.
    """
    t_steer = cmd["time_s"] - 0.5 * command_period_s(cmd["time_s"])
    t_sp = np.asarray(t_speed, np.float64) - 0.5 * command_period_s(t_speed)
    times = np.unique(np.concatenate([t_steer, t_sp]))
    out = {"time_s": times}
    for name in ("front_axle_angle_cmd_deg", "rear_axle_angle_cmd_deg", "steer_mode_cmd", "command_status"):
        out[name] = _hold(t_steer, np.asarray(cmd[name], np.float64), times)
    for name in ("speed_cmd_mps", "max_accel_mps2"):
        out[name] = _hold(t_sp, np.asarray(speed_frames[name], np.float64), times)
    return out


def write_replay_log(
    out: str | Path,
    log: str | Path,
    params=None,
    *,
    model: str = "dynamic-linear",
    seed: int | None = None,
    noise: bool = False,
    dt_s: float = 0.001,
    transmission: str = "cvt",
    engine=None,
) -> dict:
    """Drive the model with the commands recorded in ``log`` and write the twin's bus.

    The twin starts in the state the log shows (speed, axle angles, heading, position of
    the first fix) and keeps the log's time base: each of its messages is phase-locked
    to the same message of the log (its first sample there, then its period,
    :func:`message_phase`), so the twin's samples fall at the real ones' times.  A
    message the log lacks keeps the encoder's default schedule.  ``transmission`` is
    ``'cvt'`` or ``'stepped'`` (:class:`gtrac_id.model.ModelOptions`); ``engine`` an
    :class:`~gtrac_id.model.powertrain.EngineMap` (default the built-in engine).

    Each command acts from its logged time (a zero-order hold on the log's own time
    axis, whatever its clock: epoch or from zero), so a logger's jitter, ticks and drift
    reach the model as the log shows them.  Where the log has no command for a while (a
    logger overflow), the last logged one is held: the tractor got the commands the
    logger lost, and it is exact while they stay the same; a change inside the gap acts
    from the first command after it.  The twin's own bus has every message through the
    gap.  Each twin command frame carries the command of the real frame nearest to it.
    """
    check_not_input(out, (log,))  # never over the log replayed: one line, before the work
    params = params or Params()
    cmd, start, phases, speed_frames = _replay_inputs(Path(log))
    yaw_deg = 90.0 - start["heading_deg"]
    # The first fix is the antenna's: put the rear-axle centre behind it by the lever arm.
    c, s_ = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    ax, ay = params.antenna_x_m, params.antenna_y_m
    t = cmd["time_s"]
    # each command acts from its own message at its logged time: the speed command from
    # its SpeedCommand frame's (not from the steer cycle it belongs to: a logger's bursts
    # stamp the two a period apart), ramped by MaxAcceleration at the frames' times
    t_speed_frames = speed_frames["time_abs_s"] - start["t0_s"]
    t_speed = np.maximum(t_speed_frames, t[0])
    speed = limit_acceleration(t_speed, speed_frames["speed_cmd_mps"], speed_frames["max_accel_mps2"],
                               v0=start["speed_mps"])
    t_u, u = _input_grid(t, cmd["front_axle_angle_cmd_deg"], cmd["rear_axle_angle_cmd_deg"], t_speed, speed,
                         speed0=start["speed_mps"])
    options = model_options(transmission, engine)
    x0 = initial_state(
        model, params, speed_mps=start["speed_mps"], front_deg=start["front_deg"], rear_deg=start["rear_deg"],
        x_m=-(c * ax - s_ * ay), y_m=-(s_ * ax + c * ay), yaw_deg=yaw_deg,
        engine_speed_rpm=start.get("engine_speed_rpm"), engine=options.engine,
    )
    sim = simulate(model, params, t_u, u, x0, dt=dt_s, options=options)
    run = scenario_run(sim, _shown_commands(cmd, t_speed_frames, speed_frames), params, transmission=transmission)
    origin = LocalFrame(start["lat_deg"], start["lon_deg"], start.get("height_m", DEFAULT_ORIGIN.height0_m))
    frames = encode_run(
        load_database(), run, start_s=start["t0_s"], noise=ChannelNoise() if noise else None, seed=seed, origin=origin,
        phases=phases,
    )
    out = Path(out)
    n = write_log(out, [frames])  # whole or not at all (gtrac_id.outputs)
    return {"log": str(out), "frames": int(n), "duration_s": float(t[-1]), "model": model, "scenario": f"replay of {Path(log).name}"}
