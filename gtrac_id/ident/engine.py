"""The engine and the CVT's ratio rate identified from what the bus measures.

The fit's vehicle stages take the engine's indicated torque from the bus (EEC1 actual
percent torque times EC1 reference torque) as an input, so that an engine unlike the
model's cannot pull the vehicle's parameters; the twin, which has no bus to read the
torque from, needs the engine itself.  :func:`identify_engine` finds it in the logs, as
an :class:`~gtrac_id.model.powertrain.EngineMap` (the model's structure: a full-load
curve, a droop governor, friction) and the CVT's largest ratio rate:

- **full-load curve**: the indicated torque less the friction, binned by engine speed
  (:func:`_speed_bins`), a 10 % trimmed mean per bin (a mean, since the torque's 1 % steps
  dithered by its noise average out and a median would keep their bias), over the
  samples where the demand is at its
  maximum: the commands ask for full throttle (MaxAcceleration 'no limit', the tractor
  more than 0.3 m/s below its target) and the engine runs below the governor's set
  speed, so the governor does not cut the fuel.  Beyond the speeds the logs reach, the
  built-in curve's shape carries the measured end values on.
- **governor**: above its set speed the throttle falls linearly from 1 to 0 at
  ``(1 + droop)`` times it; the set speed and the droop whose torque
  ``thr (T_full + T_fr)`` matches the part-load samples while driving (the engine speed
  changing by less than 200 rpm/s) in least squares (:func:`_governor`).  Without part-load samples of
  different loads the built-in droop is kept and only the set speed is fitted.  The
  idle set speed comes the same way from the samples at a zero speed command.
- **friction**: at standstill with the CVT at geared neutral the engine carries no load,
  so its indicated torque is its friction: ``a`` is fitted, the built-in ``b`` kept.
- **CVT ratio rate**: the DriveSpeedRatio's largest rate over 0.1 s differences held
  for a second (the median of each log's ten largest; the model's ratio is
  rate-limited, and a full-throttle start reaches the limit for seconds).

The full-load curve and the governor are estimated together: the set speed decides
which full-demand samples are at full load, and the full-load curve gives the throttle
of the part-load samples; three rounds settle both.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import trim_mean

from gtrac_id.ident.experiments import Experiment
from gtrac_id.model.powertrain import DEFAULT_ENGINE, ENGINE_REFERENCE_TORQUE_NM, RPM_PER_RAD_S, EngineMap

__all__ = ["BIN_RPM", "EngineIdentification", "identify_engine"]

#: Width of the engine-speed bins of the full-load curve, rpm.
BIN_RPM = 100.0
#: Fewest samples a bin of the full-load curve needs.
MIN_BIN_SAMPLES = 3
#: Fewest samples for the governor's droop line, the idle speed and the friction.
MIN_STEADY_SAMPLES = 20


@dataclass
class EngineIdentification:
    """What :func:`identify_engine` found.

    Attributes
    ----------
    engine : EngineMap
        The engine: the identified parts, the given map's values for the rest.
    cvt_ratio_rate_per_s : float or None
        The DriveSpeedRatio's largest rate, 1/s (None: no ratio channel).
    report : dict
        How each part was found (samples, speed range, which parts kept the given
        values), for the parameters file's ``engine.identification`` block.
    warnings : list of str
        One line per part the logs could not give.
    """

    engine: EngineMap
    cvt_ratio_rate_per_s: float | None
    report: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


@dataclass
class _Samples:
    """EEC1 samples of every log, with what the commands and the tractor did then."""

    rpm: np.ndarray
    torque_nm: np.ndarray
    full_demand: np.ndarray  # the commands asked for full throttle, the tractor below its target
    driving: np.ndarray  # a speed command of at least 0.3 m/s, the engine speed changing slowly
    idling: np.ndarray  # a zero speed command at standstill, steady engine
    neutral: np.ndarray  # idling with the CVT at geared neutral (no load on the engine)
    torque_sigma_nm: np.ndarray  # each sample's torque noise, Nm (its channel's)


def _slope(t: np.ndarray, y: np.ndarray, half_s: float = 0.5) -> np.ndarray:
    """Rate of change of ``y`` over ``+-half_s`` (a centred difference of the interpolant)."""
    return (np.interp(t + half_s, t, y) - np.interp(t - half_s, t, y)) / (2.0 * half_s)


def _collect(experiments: Sequence[Experiment]) -> _Samples | None:
    parts = []
    for e in experiments:
        if not e.has_torque or "engine_speed_rpm" not in e.channels:
            continue
        t, torque = e.torque_samples_nm()
        rpm = e.channels["engine_speed_rpm"].at(t)
        k = np.clip(np.floor(t / e.step_s).astype(int), 0, e.t_grid.size - 1)
        target = np.abs(e.u[k, 2])
        speed = np.abs(e.speed_at(t))
        demand = e.full_demand[k] if e.full_demand is not None else np.zeros(t.size, bool)
        rpm_rate = np.abs(_slope(t, rpm))
        ratio = e.channels["drive_speed_ratio"].at(t) if "drive_speed_ratio" in e.channels else np.full(t.size, np.nan)
        idling = (target < 1e-3) & (speed < 0.05) & (rpm_rate < 20.0)
        # the governor is static (its throttle a function of the engine speed), so the
        # droop line holds while accelerating too; fast transients are left out, where a
        # real governor's own lag would show
        sig_t = np.full(t.size, e.channels["engine_torque_pct"].sigma * ENGINE_REFERENCE_TORQUE_NM / 100.0)
        parts.append((rpm, torque, demand & (speed < target - 0.3), (target >= 0.3) & (rpm_rate < 200.0),
                      idling, idling & (np.abs(ratio) < 1e-4), sig_t))
    if not parts:
        return None
    return _Samples(*(np.concatenate([p[i] for p in parts]) for i in range(7)))


def _speed_bins(rpm: np.ndarray) -> list[slice]:
    """Bins of sorted engine speeds: where the samples lie dense, at least six of them
    over at least a quarter of :data:`BIN_RPM`; where a full-throttle start sweeps the
    speeds fast, at least :data:`MIN_BIN_SAMPLES` over up to :data:`BIN_RPM` or more,
    so that the curve keeps a point wherever it has samples."""
    bins, start = [], 0
    for i in range(1, rpm.size + 1):
        n = i - start
        span = rpm[i - 1] - rpm[start]
        nxt = rpm[i] - rpm[start] if i < rpm.size else np.inf
        if (n >= 6 and span >= 0.25 * BIN_RPM) or (n >= MIN_BIN_SAMPLES and nxt > BIN_RPM) or i == rpm.size:
            if n >= MIN_BIN_SAMPLES:
                bins.append(slice(start, i))
            start = i
    return bins


def _full_load_table(rpm: np.ndarray, brake_nm: np.ndarray, base: EngineMap) -> tuple[tuple, tuple, tuple] | None:
    """``(speeds, torques, measured range)`` of the full-load curve from full-load samples
    (rpm, brake Nm), the built-in shape carrying the end values beyond the measured range."""
    if rpm.size < MIN_BIN_SAMPLES:
        return None
    order = np.argsort(rpm, kind="stable")
    rpm, brake_nm = rpm[order], brake_nm[order]
    xs, ys = [], []
    for sel in _speed_bins(rpm):
        xs.append(float(trim_mean(rpm[sel], 0.1)))
        ys.append(float(trim_mean(brake_nm[sel], 0.1)))
    if len(xs) < 2:
        return None
    shape_x, shape_y = np.asarray(base.full_load_rpm), np.asarray(base.full_load_nm)

    def shape(x: float) -> float:
        return float(np.interp(x, shape_x, shape_y))

    lo = [(float(x), ys[0] * shape(x) / shape(xs[0])) for x in shape_x if x < xs[0] - 0.5 * BIN_RPM]
    hi = [(float(x), ys[-1] * shape(x) / shape(xs[-1])) for x in shape_x if x > xs[-1] + 0.5 * BIN_RPM]
    pts = lo + list(zip(xs, ys)) + hi
    return tuple(p[0] for p in pts), tuple(p[1] for p in pts), (xs[0], xs[-1])


def _throttle(engine: EngineMap, rpm: np.ndarray, torque_nm_: np.ndarray) -> np.ndarray:
    """The governor's throttle of indicated torques at engine speeds (0..1 on the droop line)."""
    w = rpm / RPM_PER_RAD_S
    t_fr = engine.friction_nm[0] + engine.friction_nm[1] * w
    full = np.interp(rpm, engine.full_load_rpm, engine.full_load_nm)
    return torque_nm_ / (full + t_fr)


def _governor_start(rpm, torque_nm_, full, t_fr, sig, droop: float, fit_droop: bool, scale_curve: bool) -> dict:
    """The best of a grid of set speeds (over the samples' speeds) and droops, the
    full-load scale solved for each (linear least squares): a start whose knee lies
    among the samples, where the fit has a gradient (a set speed above every sample
    gives every one full load, and no gradient at all)."""
    best, out = np.inf, {"w_set": float(np.median(rpm)), "droop": droop, "scale": 1.0}
    for w_set in np.linspace(float(np.percentile(rpm, 2)), float(rpm.max()), 60):
        for d in ((0.02, 0.04, 0.06, 0.08, 0.12, 0.2) if fit_droop else (droop,)):
            thr = np.clip(((1.0 + d) * w_set - rpm) / (d * w_set), 0.0, 1.0)
            a, b = thr * full / sig, (torque_nm_ - thr * t_fr) / sig
            k = float(np.clip(a @ b / max(a @ a, 1e-300), 0.2, 5.0)) if scale_curve else 1.0
            cost = float(np.sum((k * a - b) ** 2))
            if cost < best:
                best, out = cost, {"w_set": float(w_set), "droop": d, "scale": k}
    return out


def _governor(engine: EngineMap, rpm: np.ndarray, torque_nm_: np.ndarray, sigma_nm: np.ndarray, *,
              scale_curve: bool = False) -> tuple[float, float, bool] | None:
    """``(set speed rpm, droop, droop fitted)``: the governor that, with ``engine``'s
    full-load curve and friction, gives the measured indicated torques at the measured
    engine speeds while driving, by least squares in the torque.

    Below the set speed the governor gives full load, above it the throttle falls
    linearly to 0 at ``(1 + droop)`` times it, so the samples show the set speed as the
    knee where the torque leaves the full-load curve.  Fitting the torque itself, rather
    than a line through throttles, keeps the twin's torque right where the logs show it
    even where its full-load curve is carried on beyond the full-load samples.  With
    ``scale_curve`` the full-load curve's scale is fitted along (a first round, on the
    given curve's shape).  With the throttle spread by less than 0.05 (one load only)
    the droop stays the given one.  Engine braking (under 3 % of full load) is left out.
    """
    w = rpm / RPM_PER_RAD_S
    full = np.interp(rpm, engine.full_load_rpm, engine.full_load_nm)
    t_fr = engine.friction_nm[0] + engine.friction_nm[1] * w
    ok = torque_nm_ > 0.03 * (full + t_fr)
    if np.count_nonzero(ok) < MIN_STEADY_SAMPLES:
        return None
    rpm, torque_nm_, full, t_fr = rpm[ok], torque_nm_[ok], full[ok], t_fr[ok]
    sig = np.maximum(sigma_nm[ok], 1e-3)
    part = torque_nm_ / (full + t_fr)
    fit_droop = float(np.std(part[part < 0.97])) > 0.05 if np.any(part < 0.97) else False
    names = ["w_set"] + (["droop"] if fit_droop else []) + (["scale"] if scale_curve else [])

    def residuals(x: np.ndarray) -> np.ndarray:
        v = dict(zip(names, x))
        droop, k = v.get("droop", engine.droop), v.get("scale", 1.0)
        thr = np.clip(((1.0 + droop) * v["w_set"] - rpm) / (droop * v["w_set"]), 0.0, 1.0)
        return (thr * (k * full + t_fr) - torque_nm_) / sig

    start = _governor_start(rpm, torque_nm_, full, t_fr, sig, engine.droop, fit_droop, scale_curve)
    lo = {"w_set": 0.5 * float(rpm.min()), "droop": 0.005, "scale": 0.2}
    hi = {"w_set": 2.0 * float(rpm.max()), "droop": 0.5, "scale": 5.0}
    sol = least_squares(residuals, [min(max(start[n], lo[n]), hi[n]) for n in names],
                        bounds=([lo[n] for n in names], [hi[n] for n in names]),
                        x_scale=[{"w_set": 100.0, "droop": 0.01, "scale": 0.1}[n] for n in names])
    if not sol.success:
        return None
    v = dict(zip(names, sol.x))
    return float(v["w_set"]), float(v.get("droop", engine.droop)), fit_droop


def identify_engine(experiments: Sequence[Experiment], base: EngineMap = DEFAULT_ENGINE) -> EngineIdentification:
    """Identify the engine map and the CVT's ratio rate from the logs (see the module docstring).

    Parameters
    ----------
    experiments : sequence of Experiment
        The fit's logs; those without EC1 (torque in Nm) or EEC1 engine speed add nothing.
    base : EngineMap
        The map whose values stand where the logs say nothing (default the built-in engine).

    Returns
    -------
    EngineIdentification
    """
    rate = _ratio_rate(experiments)
    s = _collect(experiments)
    if s is None:
        return EngineIdentification(base, rate, {"identified": []}, [
            "no log has the engine torque in Nm (EEC1 with EC1) and the engine speed: the twin keeps the built-in "
            "engine"])
    report: dict[str, Any] = {"identified": []}
    warnings: list[str] = []
    engine = _with_friction(s, base, report, warnings)
    engine, governor, measured_range, w_set_rpm = _full_load_and_governor(s, engine, base)
    _report_full_load_and_governor(s, governor, measured_range, w_set_rpm, report, warnings)
    idle = _idle_speed(s, engine)
    if idle is not None:
        engine = EngineMap(engine.full_load_rpm, engine.full_load_nm, engine.rated_rpm, idle, engine.droop,
                           engine.friction_nm)
        report["identified"].append("idle_speed")
    try:
        engine.check()
    except ValueError as exc:
        return EngineIdentification(base, rate, {"identified": []},
                                    [f"the engine found in the logs is not physical ({exc}): the twin keeps the "
                                     "built-in engine"])
    return EngineIdentification(engine, rate, report, warnings)


def _with_friction(s: _Samples, base: EngineMap, report: dict[str, Any], warnings: list[str]) -> EngineMap:
    """``base`` with the friction torque of the standstill samples at idle in geared
    neutral (first: it turns the indicated torque of the other samples into brake torque)."""
    if np.count_nonzero(s.neutral) < MIN_STEADY_SAMPLES:
        warnings.append("no standstill at idle in geared neutral in the logs: the engine's friction torque is the "
                        "built-in one")
        return base
    a = float(trim_mean(s.torque_nm[s.neutral] - base.friction_nm[1] * s.rpm[s.neutral] / RPM_PER_RAD_S, 0.1))
    if a < 0:
        return base
    report["identified"].append("friction")
    report["friction_samples"] = int(np.count_nonzero(s.neutral))
    return EngineMap(base.full_load_rpm, base.full_load_nm, base.rated_rpm, base.idle_rpm, base.droop,
                     (a, base.friction_nm[1]))


def _full_load_and_governor(s: _Samples, engine: EngineMap, base: EngineMap):
    """The full-load curve and the governor's line, alternately (three rounds at most).

    Returns the engine, the governor's ``(set speed, droop, droop fitted)`` (None: not
    found), the measured full-load range (rpm; None: no full-load stretch) and the set speed, rpm.
    """
    measured_range = None
    # the set speed first, on the given curve's shape scaled: it decides which of the
    # full-demand samples are at full load
    d = s.driving
    governor = _governor(engine, s.rpm[d], s.torque_nm[d], s.torque_sigma_nm[d], scale_curve=True)
    w_set_rpm = engine.rated_rpm if governor is None else governor[0]
    if governor is not None:
        engine = EngineMap(engine.full_load_rpm, engine.full_load_nm, w_set_rpm, min(engine.idle_rpm, w_set_rpm - 1.0),
                           governor[1], engine.friction_nm)
    for _ in range(3):
        w = s.rpm / RPM_PER_RAD_S
        brake = s.torque_nm - (engine.friction_nm[0] + engine.friction_nm[1] * w)
        full = s.full_demand & (s.rpm < w_set_rpm - 10.0)
        table = _full_load_table(s.rpm[full], brake[full], base)
        if table is not None:
            engine = EngineMap(table[0], table[1], engine.rated_rpm, engine.idle_rpm, engine.droop, engine.friction_nm)
            measured_range = table[2]
        line = _governor(engine, s.rpm[d], s.torque_nm[d], s.torque_sigma_nm[d])
        if line is None:
            break
        governor = line
        w_set_rpm, droop, _ = line
        engine = EngineMap(engine.full_load_rpm, engine.full_load_nm, w_set_rpm, min(engine.idle_rpm, w_set_rpm - 1.0),
                           droop, engine.friction_nm)
    return engine, governor, measured_range, w_set_rpm


def _report_full_load_and_governor(s: _Samples, governor, measured_range, w_set_rpm: float,
                                   report: dict[str, Any], warnings: list[str]) -> None:
    """What :func:`_full_load_and_governor` found, in the report and the warnings."""
    if measured_range is not None:
        report["identified"].append("full_load_curve")
        report["full_load_measured_rpm"] = [float(measured_range[0]), float(measured_range[1])]
        report["full_load_samples"] = int(np.count_nonzero(s.full_demand & (s.rpm < w_set_rpm - 10.0)))
    else:
        warnings.append("no full-throttle stretch with the engine below its set speed in the logs: the twin keeps "
                        "the built-in full-load curve")
    if governor is not None:
        report["identified"].append("rated_speed")
        report["droop_fitted"] = bool(governor[2])
        report["governor_samples"] = int(np.count_nonzero(s.driving))
        if governor[2]:
            report["identified"].append("governor_droop")
        else:
            warnings.append("the logs show the governor at one load only: its droop is the built-in one")
    else:
        warnings.append("no steady part-load driving in the logs: the governor's set speed and droop are the "
                        "built-in ones")


def _idle_speed(s: _Samples, engine: EngineMap) -> float | None:
    """The governor's idle set speed, rpm, from the samples at a zero speed command."""
    if np.count_nonzero(s.idling) < MIN_STEADY_SAMPLES:
        return None
    rpm = s.rpm[s.idling]
    thr = np.clip(_throttle(engine, rpm, s.torque_nm[s.idling]), 0.0, 1.0)
    idle = float(trim_mean(rpm / (1.0 + engine.droop * (1.0 - thr)), 0.1))
    return idle if 0.0 < idle < engine.rated_rpm else None


def _ratio_rate(experiments: Sequence[Experiment]) -> float | None:
    """The DriveSpeedRatio's largest rate, 1/s: per log the median of the ten largest rates
    over 0.1 s differences (a rate held for a second; one spike or a bit's step does not
    count), the largest of the logs."""
    best = None
    for e in experiments:
        ch = e.channels.get("drive_speed_ratio")
        if ch is None or ch.t.size < 10 or ch.t[-1] - ch.t[0] < 2.0:
            continue
        t = np.arange(ch.t[0], ch.t[-1], 0.1)
        r = np.sort(np.abs(np.diff(ch.at(t))) / 0.1)[-10:]
        rate = float(np.median(r))
        best = rate if best is None else max(best, rate)
    return best
