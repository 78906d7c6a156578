"""A decoded log as an identification experiment: inputs, measurements, noise, initial state.

An :class:`Experiment` holds what one log tells the fit:

- the **inputs**: the automation computer's commands (GTRAC_SteerCommand and
  GTRAC_SpeedCommand, :func:`gtrac_id.sim.logs.replay_commands`), each acting from its
  logged time, averaged over the cells of one fit grid (:data:`GRID_STEP_S`) whatever the
  log's command period or its logger's timing (:func:`grid_commands`), the speed command
  ramped by its MaxAcceleration (:func:`gtrac_id.model.integrate.limit_acceleration`),
  since the model's input is the speed controller's setpoint;
- the **measurements**: every canonical channel the fit compares, at the times the
  messages carried them (no resampling: the model is interpolated to the sample times
  instead), in the model's conventions (heading and course unwrapped, engine torque in
  percent of the model's reference torque through the EC1 engine reference torque,
  GNSS in the local East-North frame at the antenna);
- each channel's **noise**, estimated from the data (:func:`noise_std`);
- an **initial state** for any time (:meth:`Experiment.state_guess`), from the
  measurements, which the multiple-shooting nodes start from.

Times are seconds from the first command message (as ``simulate --replay`` counts them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import scipy.sparse as sp

from gtrac_id.decoding.pipeline import decode
from gtrac_id.errors import UsageError
from gtrac_id.model.integrate import limit_acceleration
from gtrac_id.model.powertrain import ENGINE_REFERENCE_TORQUE_NM
from gtrac_id.sim.logs import replay_commands

__all__ = [
    "CHANNEL_RESOLUTION",
    "FIT_CHANNELS",
    "Channel",
    "Experiment",
    "load_experiment",
    "experiment_from_run",
    "noise_std",
    "undithered",
    "GRID_STEP_S",
    "COMMAND_GAP_S",
    "GridCommands",
    "grid_commands",
    "median_period_s",
    "cell_means_of_samples",
    "cell_mean_weights",
]

#: Channels the fit can compare with model outputs (:data:`gtrac_id.model.OUTPUT_NAMES`).
#: ``ax_mps2`` is left out on purpose: VDC2 sends it in 0.1 m/s^2 steps, far coarser than
#: what the speed channels say about the same acceleration; ``curvature_per_m`` is the
#: tractor's own yaw rate over speed, no new information.
FIT_CHANNELS: tuple[str, ...] = (
    "front_axle_angle_deg",
    "rear_axle_angle_deg",
    "yaw_rate_dps",
    "ay_mps2",
    "ground_speed_mps",
    "wheel_speed_mps",
    "front_wheel_speed_radps",
    "rear_wheel_speed_radps",
    "engine_speed_rpm",
    "engine_torque_pct",
    "drive_speed_ratio",
    "x_m",
    "y_m",
    "heading_deg",
    "course_deg",
    "sog_mps",
)

#: Resolution (one bit) of each channel on the G-trac bus (dbc/gtrac_isobus.dbc), in
#: channel units: the floor of its noise is one bit / sqrt(12).  Positions: 1e-7 deg of
#: 129025/65267 is about 1.1 cm.
CHANNEL_RESOLUTION: dict[str, float] = {
    "front_axle_angle_deg": 0.01,
    "rear_axle_angle_deg": 0.01,
    "yaw_rate_dps": float(np.degrees(0.0001220703125)),
    "ay_mps2": 0.00048828125,
    "ax_mps2": 0.1,
    "ground_speed_mps": 0.001,
    "wheel_speed_mps": 0.001,
    "front_wheel_speed_radps": 0.00390625,
    "rear_wheel_speed_radps": 0.00390625,
    "engine_speed_rpm": 0.125,
    "engine_torque_pct": 1.0,
    "drive_speed_ratio": 1e-5,
    "x_m": 0.0111,
    "y_m": 0.0111,
    "heading_deg": float(np.degrees(1e-4)),
    "course_deg": float(np.degrees(1e-4)),
    "sog_mps": 0.01,
}

#: The fit's time grid, s: every log's inputs are averaged over cells of this length and
#: the model is integrated on it, whatever the log's own command period.  20 ms is the
#: G-trac's command period (GTRAC_SteerCommand and GTRAC_SpeedCommand every 20 ms,
#: docs/commands/twin.md).
GRID_STEP_S = 0.02

#: A stretch without a logged command longer than this, s (or than 2.5 of the log's own
#: command periods, whichever is longer), is not bridged: the tractor's watchdog stops it
#: after 0.2 s without a command (the watchdog of docs/twin.md), and after a logger overflow what it
#: was commanded is unknown, so no shooting chain spans it.  Shorter runs of missing
#: commands are the logger's losses (CAN retransmits what no node acknowledged, so the
#: tractor got them).
COMMAND_GAP_S = 0.25


#: Course over ground is compared only above this speed (m/s): below it the direction
#: of a slow antenna is mostly noise.
COURSE_MIN_SPEED_MPS = 0.5


@dataclass
class Channel:
    """One measured channel of an experiment.

    Attributes
    ----------
    name : str
        Canonical channel (and model output) name.
    t : ndarray, shape (n,)
        Sample times, s from the experiment's time origin, increasing.
    y : ndarray, shape (n,)
        Values in the model's convention (channel units).
    sigma : float
        Noise standard deviation, channel units (estimated, floored at the resolution).
    quantum : float
        One bit of the channel when its noise is too small to dither the quantiser
        (:func:`undithered`), else 0: its rounding error is then not white noise but an
        error of up to half a bit that holds while the signal stays within one bit,
        which the covariance accounts for as such
        (:func:`gtrac_id.ident.uncertainty.covariance`).
    """

    name: str
    t: np.ndarray
    y: np.ndarray
    sigma: float
    quantum: float = 0.0

    def at(self, t: np.ndarray) -> np.ndarray:
        """Linear interpolation at times ``t`` (s), shape like ``t``; held at the ends."""
        return np.interp(t, self.t, self.y)


@dataclass
class Experiment:
    """One log as the fit sees it.

    Attributes
    ----------
    name : str
        A label (the log's path as given).
    t_grid : ndarray, shape (n,)
        The fit grid, s from the first command, :data:`GRID_STEP_S` apart, starting at 0.
    u : ndarray, shape (n, 3)
        Inputs over each cell ``[t_grid[k], t_grid[k+1])``: front and rear axle angle
        commands (deg) and the ramped, signed speed command (m/s),
        :data:`gtrac_id.model.INPUT_NAMES`, each its mean over the cell
        (:func:`grid_commands`).
    channels : dict of str to Channel
        The measured channels (a subset of :data:`FIT_CHANNELS`).
    t0_epoch_s : float
        The log's timestamp of time 0 (the first command message).
    test : str or None
        Test name from a manifest, if known.
    warnings : list of str
        What was missing or left out, one line each.
    command_period_s : float
        The log's own command period, s (:func:`median_period_s`).
    gaps : tuple of (float, float)
        Stretches without commands that the fit does not bridge, s.
    full_demand : ndarray of bool, shape (n,) or None
        Grid cells where the commands asked for full throttle
        (:attr:`GridCommands.full_demand`).
    """

    name: str
    t_grid: np.ndarray
    u: np.ndarray
    channels: dict[str, Channel]
    t0_epoch_s: float = 0.0
    test: str | None = None
    warnings: list[str] = field(default_factory=list)
    command_period_s: float = GRID_STEP_S
    gaps: tuple[tuple[float, float], ...] = ()
    full_demand: np.ndarray | None = None

    @property
    def step_s(self) -> float:
        """The grid step, s."""
        return float(self.t_grid[1] - self.t_grid[0]) if self.t_grid.size > 1 else GRID_STEP_S

    @property
    def duration_s(self) -> float:
        """End of the last grid cell, s."""
        return float(self.t_grid[-1] + self.step_s)

    @property
    def has_torque(self) -> bool:
        """Whether the log gives the engine's torque in Nm (EEC1 with the EC1 reference)."""
        return "engine_torque_pct" in self.channels

    def torque_samples_nm(self) -> tuple[np.ndarray, np.ndarray]:
        """The engine's indicated torque as the bus measured it: EEC1 actual percent
        torque times the log's EC1 reference torque, Nm, at its sample times (s).

        (``engine_torque_pct`` is in percent of the model's reference torque:
        :func:`experiment_from_run` converts the log's percent through the log's own EC1.)
        """
        ch = self.channels["engine_torque_pct"]
        return ch.t, ch.y * (ENGINE_REFERENCE_TORQUE_NM / 100.0)

    def torque_cells_nm(self, starts: np.ndarray) -> np.ndarray:
        """The measured indicated torque (:meth:`torque_samples_nm`), Nm, as each cell
        ``[starts[k], starts[k] + step)``'s mean of the samples' interpolant: the input of
        the fit's torque-driven stages (``ModelOptions(torque_input=True)``), taken at
        the cells' times on the log's own clock (a command delay shifts the cells, not
        the torque)."""
        t, y = self.torque_samples_nm()
        return cell_means_of_samples(t, y, np.asarray(starts, float), self.step_s)

    def speed_at(self, t: np.ndarray) -> np.ndarray:
        """Measured longitudinal speed, m/s, at times ``t``: radar, else wheel speed, else SOG."""
        for name in ("ground_speed_mps", "wheel_speed_mps", "sog_mps"):
            if name in self.channels:
                return self.channels[name].at(t)
        raise UsageError("the log has no speed channel (ground, wheel or GNSS speed)", self.name)

    def windows(self) -> list[tuple[float, float]]:
        """The stretches of the grid between :attr:`gaps`, s: where the inputs are known."""
        edges = [0.0]
        for a, b in self.gaps:
            edges += [a, b]
        edges.append(self.duration_s)
        return [(float(a), float(b)) for a, b in zip(edges[::2], edges[1::2]) if b > a]

    def moving_windows(self, min_speed_mps: float, min_duration_s: float) -> list[tuple[float, float]]:
        """Time windows (s) where the measured speed stays above ``min_speed_mps``.

        The speed is smoothed over 0.5 s first so that noise does not cut windows; a
        window never spans a gap of the commands (:attr:`gaps`), and one shorter than
        ``min_duration_s`` is dropped.
        """
        t = self.t_grid
        h = self.step_s
        v = np.abs(self.speed_at(t))
        k = max(1, int(round(0.5 / h)))
        v = np.convolve(v, np.ones(k) / k, mode="same")
        moving = v >= min_speed_mps
        for a, b in self.gaps:  # no cell that ends after a gap's start and starts before its end
            moving &= ~((t + h > a) & (t < b))
        out = []
        edges = np.flatnonzero(np.diff(np.concatenate([[0], moving.astype(int), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            t_a, t_b = t[a], t[b - 1] + h
            if t_b - t_a >= min_duration_s:
                out.append((float(t_a), float(t_b)))
        return out

    def state_guess(self, state_names: tuple[str, ...], t: np.ndarray, params) -> np.ndarray:
        """The model state the measurements show at times ``t``, shape (n_x, len(t)).

        Positions are the rear-axle centre (the antenna's lever arm of ``params``
        removed), the yaw from the heading, velocities from the speed, course and yaw
        rate; states no channel shows (LuGre bristles) are 0.
        """
        t = np.asarray(t, float)
        ch = self.channels
        deg = np.pi / 180.0

        def get(name: str, default: float = 0.0) -> np.ndarray:
            return ch[name].at(t) if name in ch else np.full(t.shape, default)

        # the heading, else the course (no sideslip), else the GNSS track's direction
        if "heading_deg" in ch:
            heading = get("heading_deg")
        elif "course_deg" in ch:
            heading = get("course_deg")
        elif "x_m" in ch and "y_m" in ch and ch["x_m"].t.size > 2:
            cx, cy = ch["x_m"], ch["y_m"]
            track = np.degrees(np.unwrap(np.arctan2(np.gradient(cx.y), np.gradient(np.interp(cx.t, cy.t, cy.y)))))
            heading = np.interp(t, cx.t, track)
        else:
            heading = np.full(t.shape, 90.0)
        yaw = (90.0 - heading) * deg
        r = get("yaw_rate_dps") * deg
        vx = self.speed_at(t)
        ax, ay = params.antenna_x_m, params.antenna_y_m
        if "x_m" in ch and "y_m" in ch:
            c, s = np.cos(yaw), np.sin(yaw)
            x = get("x_m") - (c * ax - s * ay)
            y = get("y_m") - (s * ax + c * ay)
        else:
            x = y = np.zeros(t.shape)
        if "course_deg" in ch and "heading_deg" in ch:
            beta_a = np.clip((heading - get("course_deg")) * deg, -0.5, 0.5)
            v_a = vx * np.tan(beta_a)
        else:
            v_a = np.zeros(t.shape)
        lr = params.wheelbase_m - params.cog_to_front_axle_m
        vy = v_a - r * ax + lr * r
        we = get("engine_speed_rpm", 850.0) * (2 * np.pi / 60.0)
        if "drive_speed_ratio" in ch:
            rho = get("drive_speed_ratio")
        else:
            rho = vx / (params.rolling_radius_m * np.maximum(we, 1.0))
        values = {
            "x_m": x, "y_m": y, "yaw_rad": yaw, "vx_mps": vx, "vy_mps": vy, "yaw_rate_radps": r,
            "front_axle_angle_rad": get("front_axle_angle_deg") * deg,
            "rear_axle_angle_rad": get("rear_axle_angle_deg") * deg,
            "engine_speed_radps": we, "drive_speed_ratio": rho,
        }
        return np.vstack([values.get(n, np.zeros(t.shape)) for n in state_names])


def _white_sigma(t: np.ndarray, y: np.ndarray) -> float | None:
    """The white-noise std from second differences (None: too few evenly spaced samples)."""
    if y.size < 5:
        return None
    dt = np.diff(t)
    h = np.median(dt)
    even = (np.abs(dt[1:] - h) < 0.25 * h) & (np.abs(dt[:-1] - h) < 0.25 * h)
    d2 = (y[2:] - 2 * y[1:-1] + y[:-2])[even]
    if d2.size < 3:
        return None
    mad = np.median(np.abs(d2 - np.median(d2)))
    return float(1.4826 * mad / np.sqrt(6.0))


def undithered(t: np.ndarray, y: np.ndarray, resolution: float) -> bool:
    """Whether a quantised channel's noise is too small to dither its quantiser.

    Noise of at least half a bit (standard deviation) makes the rounding error of each
    sample practically independent of the signal (its mean over a steady stretch is
    then below a hundredth of a bit); below that, a steady signal keeps the same
    rounding error for as long as it stays within one bit: a bias of up to half a bit
    over that stretch, not noise.

    Parameters
    ----------
    t, y : ndarray, shape (n,)
        Times (s, increasing) and values.
    resolution : float
        One bit of the channel, channel units (0: not quantised).
    """
    if not resolution > 0:
        return False
    sigma = _white_sigma(t, y)
    return sigma is None or sigma < 0.5 * resolution


def noise_std(t: np.ndarray, y: np.ndarray, resolution: float = 0.0) -> float:
    """White-noise standard deviation of a sampled signal, from its second differences.

    ``y[i+1] - 2 y[i] + y[i-1]`` of white noise has variance ``6 sigma^2`` while a smooth
    signal contributes only ``h^2 y''``; the median absolute deviation keeps transients
    and outliers from inflating the estimate.  Only triples of evenly spaced samples (the
    message period, not a gap) count.  The result is floored at ``resolution /
    sqrt(12)``, the quantisation noise of one bit.

    Parameters
    ----------
    t, y : ndarray, shape (n,)
        Times (s, increasing) and values.
    resolution : float
        One bit of the channel, channel units.

    Returns
    -------
    float
        The noise standard deviation, channel units.
    """
    floor = resolution / np.sqrt(12.0)
    sigma = _white_sigma(t, y)
    if sigma is None:
        return float(max(floor, 1e-12))
    if resolution > 0 and sigma < 0.5 * resolution:
        # noise well under one bit does not dither the quantiser: the rounding error is
        # then a slowly varying, correlated error of up to half a bit, not white noise
        # of bit/sqrt(12); it is weighted as a whole bit (and its correlation is
        # accounted for in the covariance: Channel.quantum)
        return float(resolution)
    return float(max(sigma, floor, 1e-12))


def _channel(name: str, t: np.ndarray, y: np.ndarray) -> Channel:
    """A measured channel with its noise level and, if undithered, its quantum."""
    res = CHANNEL_RESOLUTION.get(name, 0.0)
    return Channel(name, t, y, noise_std(t, y, res), res if undithered(t, y, res) else 0.0)


def median_period_s(t: np.ndarray) -> float:
    """The log's own command period, s: the median of the positive spacings of ``t``.

    Equal stamps (a USB logger stamps a burst of frames with one time) are left out, so a
    burst does not make the period zero.
    """
    d = np.diff(np.asarray(t, float))
    d = d[d > 1e-9]
    return float(np.median(d)) if d.size else 0.0


@dataclass(frozen=True)
class GridCommands:
    """The model inputs of one log on the fit grid.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Cell starts, s from the first command, ``GRID_STEP_S`` apart.
    u : ndarray, shape (n, 3)
        Each input's mean over its cell ``[t[k], t[k] + step)``.
    period_s : float
        The log's own command period, s.
    gaps : tuple of (float, float)
        Stretches without a logged command that are not bridged, s (the last command
        before, the next one after).
    full_demand : ndarray of bool, shape (n,)
        Cells where the automation computer asked for full throttle: a speed command of
        at least 0.5 m/s with MaxAcceleration 'no limit' for the whole cell.
    """

    t: np.ndarray
    u: np.ndarray
    period_s: float
    gaps: tuple[tuple[float, float], ...]
    full_demand: np.ndarray


def _cell_means(t_change: np.ndarray, values: np.ndarray, before: float, grid: np.ndarray, step: float) -> np.ndarray:
    """Mean over each cell ``[grid[k], grid[k] + step)`` of the piecewise-constant signal
    that is ``values[j]`` from ``t_change[j]`` on (``before`` before the first): the
    zero-order hold on the logged time axis, integrated exactly.

    Each cell's mean is the value held at its start plus, for every change inside it,
    the step times the part of the cell after the change, so a held value comes back
    bit for bit (a running integral would lose digits over an hour's log).
    """
    j = np.searchsorted(t_change, grid, side="right") - 1
    mean = np.where(j >= 0, values[np.maximum(j, 0)], before)
    jumps = np.diff(np.concatenate([[before], values]))
    k = np.floor((t_change - grid[0]) / step).astype(np.int64)
    inside = (k >= 0) & (k < grid.size) & (t_change > grid[np.clip(k, 0, grid.size - 1)]) & (jumps != 0)
    k = k[inside]
    part = (grid[k] + step - t_change[inside]) / step
    return mean + np.bincount(k, jumps[inside] * part, minlength=grid.size)


def grid_commands(cmd: Mapping[str, np.ndarray], start_speed: float, path, speed_offset_s: float = 0.0,
                  step_s: float = GRID_STEP_S, speed_frames: Mapping[str, np.ndarray] | None = None,
                  speed_after_gap: Callable[[float], float] | None = None) -> GridCommands:
    """The logged commands as the model's inputs on the fit grid.

    Each command acts from its logged time (a zero-order hold on the log's time axis, as
    the tractor acts on each message when it arrives), whatever the log's command period
    and however unevenly the logger stamped it (jitter, bursts of equal stamps, drift,
    quantised stamps); the model's input over a grid cell is the hold's mean over the
    cell, so the integral of every command is exact.  The speed command is ramped by its
    MaxAcceleration first (:func:`gtrac_id.model.integrate.limit_acceleration`) and acts
    from its own frame's logged time (``speed_frames``), else ``speed_offset_s`` after
    its cycle's SteerCommand.

    Missing commands: a stretch of up to :data:`COMMAND_GAP_S` without a logged command
    is the logger's loss, not the tractor's (CAN retransmits what no node acknowledged):
    the axle angles of the commands due in it are interpolated between the messages
    either side, exact on a ramp where holding the last one lags by the gap; the speed
    command and MaxAcceleration, which step, are held.  A longer stretch is a gap
    (:attr:`GridCommands.gaps`) the fit does not bridge.

    Parameters
    ----------
    cmd : mapping of str to ndarray, each shape (m,)
        ``time_s`` (s from the first command) and the commands as
        :func:`gtrac_id.sim.logs.replay_commands` returns them.
    start_speed : float
        Speed setpoint before the first command, m/s.
    path : str or Path
        The log, for messages.
    speed_offset_s : float
        When each cycle's SpeedCommand comes after its SteerCommand, s.
    step_s : float
        The grid step, s.
    speed_frames : mapping of str to ndarray, optional
        The GTRAC_SpeedCommand frames: ``time_s`` (s from the first steer command),
        ``speed_cmd_mps`` (signed), ``max_accel_mps2`` (NaN: no limit).
    speed_after_gap : callable, optional
        The measured speed (m/s) at a time (s): the ramp of the speed command restarts
        from it after each gap, since what the tractor was commanded in a gap (a ramp
        begun there) is unknown; the gap lasts until the restarted ramp has reached its
        target, from when the command is known again.  Without it the ramp carries on
        from before the gap.
    """
    t = np.asarray(cmd["time_s"], float)
    order = np.argsort(t, kind="stable")  # a logger that reorders slightly: hold by time
    t = t[order]
    if t.size < 10:
        raise UsageError(f"only {t.size} steer commands in the log: too short to fit (at least 10 s of "
                         "commands are needed)", path)
    period = median_period_s(t)
    if not period > 0:
        raise UsageError("the steer commands have no period (all their timestamps are equal)", path)
    front = np.asarray(cmd["front_axle_angle_cmd_deg"], float)[order]
    rear = np.asarray(cmd["rear_axle_angle_cmd_deg"], float)[order]
    speed = np.asarray(cmd["speed_cmd_mps"], float)[order]
    accel = np.asarray(cmd["max_accel_mps2"], float)[order]
    # the commands the logger lost: n missing in a stretch of about (n + 1) periods
    limit = max(COMMAND_GAP_S, 2.5 * period)
    gap = np.diff(t)
    n_missing = np.round(gap / period).astype(int) - 1
    lost = np.flatnonzero((n_missing >= 1) & (gap <= limit))
    if lost.size:
        reps = n_missing[lost]
        a = np.repeat(lost, reps)
        frac = np.concatenate([np.arange(1, r + 1) / (r + 1) for r in reps])
        at = a + 1  # each goes between t[a] and t[a + 1]
        front = np.insert(front, at, front[a] + frac * (front[a + 1] - front[a]))
        rear = np.insert(rear, at, rear[a] + frac * (rear[a + 1] - rear[a]))
        speed = np.insert(speed, at, speed[a])
        accel = np.insert(accel, at, accel[a])
        t = np.insert(t, at, t[a] + frac * gap[a])
    big = np.flatnonzero(np.diff(t) > limit)
    gaps = tuple((float(t[i]), float(t[i + 1])) for i in big)
    n = int(np.floor(t[-1] / step_s + 1e-6)) + 1
    grid = step_s * np.arange(n)
    if speed_frames is not None:  # each speed command from its own frame
        t_speed = np.asarray(speed_frames["time_s"], float)
        keep = np.argsort(t_speed, kind="stable")
        t_speed = t_speed[keep]
        speed = np.asarray(speed_frames["speed_cmd_mps"], float)[keep]
        accel = np.asarray(speed_frames["max_accel_mps2"], float)[keep]
    else:
        t_speed = t + float(speed_offset_s)
    ramped = _ramped_setpoint(t_speed, speed, accel, start_speed, gaps, speed_after_gap)
    # after a gap the ramp of the speed command is known once it has reached its target
    # (a ramp begun in the gap is further along than one restarted at its end): until
    # then the gap goes on
    gaps = tuple((a, max(b, _ramp_settled_s(t_speed, speed, ramped, b))) for a, b in gaps)
    u = np.column_stack([
        _cell_means(t, front, front[0], grid, step_s),
        _cell_means(t, rear, rear[0], grid, step_s),
        _cell_means(t_speed, ramped, start_speed, grid, step_s),
    ])
    unlimited = (~np.isfinite(accel) & (np.abs(speed) >= 0.5)).astype(float)
    full = _cell_means(t_speed, unlimited, 0.0, grid, step_s) > 1.0 - 1e-9
    return GridCommands(grid, u, period, gaps, full)


def _ramped_setpoint(t_speed: np.ndarray, speed: np.ndarray, accel: np.ndarray, start_speed: float,
                     gaps: Sequence[tuple[float, float]], speed_after_gap: Callable[[float], float] | None) -> np.ndarray:
    """The speed command ramped by MaxAcceleration
    (:func:`gtrac_id.model.integrate.limit_acceleration`), restarted after each gap from
    the measured speed when ``speed_after_gap`` gives it."""
    limit = np.where(np.isfinite(accel), accel, np.inf)
    cuts = [0] + ([int(np.searchsorted(t_speed, b - 1e-9)) for _, b in gaps] if speed_after_gap is not None else [])
    out = np.empty_like(speed)
    for k, (i, j) in enumerate(zip(cuts, cuts[1:] + [t_speed.size])):
        if j > i:
            v0 = start_speed if k == 0 else float(speed_after_gap(float(t_speed[i])))
            out[i:j] = limit_acceleration(t_speed[i:j], speed[i:j], limit[i:j], v0=v0)
    return out


def _ramp_settled_s(t_speed: np.ndarray, target: np.ndarray, ramped: np.ndarray, after_s: float) -> float:
    """The first speed-command time at or after ``after_s`` where the ramp has reached its
    target, s (``after_s`` if none does)."""
    i = int(np.searchsorted(t_speed, after_s - 1e-9))
    done = np.flatnonzero(np.abs(ramped[i:] - target[i:]) < 1e-9)
    return float(t_speed[i + done[0]]) if done.size else float(after_s)


def _series(table, name: str, t0: float) -> tuple[np.ndarray, np.ndarray]:
    t = table["time_s"].to_numpy(np.float64)
    v = table[name].to_numpy(np.float64) if name in table.columns else np.full(t.shape, np.nan)
    ok = np.isfinite(v) & np.isfinite(t)
    t, v = t[ok] - t0, v[ok]
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def experiment_from_run(
    name: str,
    run: Mapping[str, tuple[np.ndarray, np.ndarray]],
    cmd: Mapping[str, np.ndarray],
    *,
    start_speed_mps: float = 0.0,
    reference_torque_nm: float | None = None,
    t0_epoch_s: float = 0.0,
    test: str | None = None,
    speed_cmd_offset_s: float = 0.0,
    speed_frames: Mapping[str, np.ndarray] | None = None,
) -> Experiment:
    """Build an experiment from channel samples and commands (no log file involved).

    Parameters
    ----------
    name : str
        Label of the experiment (used in messages).
    run : mapping of str to (t, values)
        Canonical channels, each as sample times (s, from the first command) and values
        (compass degrees for heading and course; ``engine_torque_pct`` in percent of
        ``reference_torque_nm``).
    cmd : mapping of str to ndarray
        ``time_s`` and the commands as :func:`gtrac_id.sim.logs.replay_commands`
        returns them.
    start_speed_mps : float
        Setpoint of the speed ramp before the first command, m/s.
    reference_torque_nm : float or None
        EC1 engine reference torque; None: ``engine_torque_pct`` is not used.
    t0_epoch_s : float
        The log's timestamp of time 0.
    test : str, optional
        Test name.
    speed_cmd_offset_s : float
        When each cycle's speed command arrives after its steer command, s
        (:func:`gtrac_id.sim.logs.replay_commands`' ``speed_cmd_offset_s``), where
        ``speed_frames`` are not given.
    speed_frames : mapping of str to ndarray, optional
        The GTRAC_SpeedCommand frames at their own times (:func:`grid_commands`).

    Returns
    -------
    Experiment
    """
    measured = next(((np.asarray(run[n][0], float), np.asarray(run[n][1], float))
                     for n in ("ground_speed_mps", "wheel_speed_mps", "sog_mps") if n in run and len(run[n][0])), None)

    def speed_after_gap(t: float) -> float:  # (signed: the radar and wheel speeds carry the direction)
        return float(np.interp(t, *measured))

    grid = grid_commands(cmd, start_speed_mps, name, speed_cmd_offset_s, speed_frames=speed_frames,
                         speed_after_gap=speed_after_gap if measured is not None else None)
    exp = Experiment(name=name, t_grid=grid.t, u=grid.u, channels={}, t0_epoch_s=t0_epoch_s, test=test,
                     command_period_s=grid.period_s, gaps=grid.gaps, full_demand=grid.full_demand)
    for a, b in grid.gaps:
        exp.warnings.append(f"no command logged from {a:.3f} s to {b:.3f} s (after the first command): "
                            "the fit does not bridge it")
    raw = {k: (np.asarray(t, float), np.asarray(v, float)) for k, (t, v) in run.items()}
    for ch in FIT_CHANNELS:
        if ch not in raw or raw[ch][0].size < 5:
            continue
        t, v = raw[ch]
        if ch == "engine_torque_pct":
            if reference_torque_nm is None or not np.isfinite(reference_torque_nm):
                exp.warnings.append(
                    "no EC1 engine reference torque: engine torque is not compared (mass and the "
                    "engine's torque scale lose their best information)")
                continue
            # percent of the log's engine -> percent of the model's reference torque (Nm ratio)
            v = v * reference_torque_nm / ENGINE_REFERENCE_TORQUE_NM
        exp.channels[ch] = _channel(ch, t, v)
    # compass angles -> continuous, in the model's unwrapped convention
    if "heading_deg" in exp.channels:
        h = exp.channels["heading_deg"]
        h.y = np.unwrap(h.y, period=360.0)
        exp.channels["heading_deg"] = h = _channel("heading_deg", h.t, h.y)
        if "course_deg" in exp.channels:
            c = exp.channels["course_deg"]
            speed = np.abs(exp.speed_at(c.t))
            keep = speed >= COURSE_MIN_SPEED_MPS
            href = h.at(c.t)
            y = href + (np.mod(c.y - href + 180.0, 360.0) - 180.0)
            if keep.sum() >= 5:
                exp.channels["course_deg"] = _channel("course_deg", c.t[keep], y[keep])
            else:
                del exp.channels["course_deg"]
    elif "course_deg" in exp.channels:
        c = exp.channels["course_deg"]
        keep = np.abs(exp.speed_at(c.t)) >= COURSE_MIN_SPEED_MPS
        if keep.sum() >= 5:
            y = np.unwrap(c.y[keep], period=360.0)
            exp.channels["course_deg"] = _channel("course_deg", c.t[keep], y)
        else:
            del exp.channels["course_deg"]
    if "x_m" not in exp.channels or "y_m" not in exp.channels:
        exp.channels.pop("x_m", None)
        exp.channels.pop("y_m", None)
    return exp


def cell_mean_weights(t: np.ndarray, grid: np.ndarray, step: float, points: int = 8):
    """The weights ``W`` (n_cells, n_samples, sparse) with ``W @ y`` each grid cell's mean
    of the linear interpolant of samples ``y`` at times ``t`` (held beyond the ends), from
    ``points`` evenly spaced values in the cell."""
    t = np.asarray(t, float)
    x = (grid[:, None] + ((np.arange(points) + 0.5) / points * step)[None, :]).ravel()
    j = np.clip(np.searchsorted(t, x, side="right") - 1, 0, t.size - 1)
    j1 = np.minimum(j + 1, t.size - 1)
    span = t[j1] - t[j]
    frac = np.where(span > 0, np.clip((x - t[j]) / np.where(span > 0, span, 1.0), 0.0, 1.0), 0.0)
    rows = np.repeat(np.arange(grid.size), points)
    W = sp.csr_matrix((np.concatenate([1.0 - frac, frac]) / points, (np.concatenate([rows, rows]),
                                                                     np.concatenate([j, j1]))),
                      shape=(grid.size, t.size))
    W.sum_duplicates()
    return W


def cell_means_of_samples(t: np.ndarray, y: np.ndarray, grid: np.ndarray, step: float) -> np.ndarray:
    """Each grid cell's mean of the samples' linear interpolant (:func:`cell_mean_weights`),
    shape ``grid.shape``."""
    return cell_mean_weights(t, grid, step) @ np.asarray(y, float)


def load_experiment(path: str | Path, *, test: str | None = None, cache: Any = None) -> Experiment:
    """Decode a log into an :class:`Experiment`.

    Parameters
    ----------
    path : str or Path
        A CAN log in any format the decoder reads.
    test : str, optional
        Test name (from a manifest).
    cache : gtrac_id.fleet.cache.DecodeCache, optional
        Read the log's decoded samples from this decode cache (``--cache``), and put them
        there on a miss; the experiment is the same.

    Returns
    -------
    Experiment

    Raises
    ------
    GtracError
        The log cannot be read, has no commands to replay, or is too short.
    """
    path = Path(path)
    cmd, start, frames = replay_commands(path, speed_frames=True, cache=cache)
    if cache is None:
        table, _ = decode(path)
    else:
        table = cache.channel_table(path, ("time_s", *FIT_CHANNELS, "engine_reference_torque_nm"))
    t0 = float(start["t0_s"])
    frames = {"time_s": frames["time_abs_s"] - t0, "speed_cmd_mps": frames["speed_cmd_mps"],
              "max_accel_mps2": frames["max_accel_mps2"]}
    run = {ch: _series(table, ch, t0) for ch in FIT_CHANNELS if ch in table.columns}
    ref = table["engine_reference_torque_nm"].to_numpy(np.float64) if "engine_reference_torque_nm" in table else []
    ref = np.asarray(ref)[np.isfinite(ref)] if len(ref) else np.empty(0)
    exp = experiment_from_run(
        str(path), run, cmd, start_speed_mps=float(start["speed_mps"]),
        reference_torque_nm=float(np.median(ref)) if ref.size else None, t0_epoch_s=t0, test=test,
        speed_frames=frames)
    if not exp.channels:
        raise UsageError("the log has none of the measured channels the fit compares", path)
    return exp
