"""Where the bus path moves the fit: the bus's effects built into the direct experiment one at a time.

The run of ``tests/test_fit.py`` (about 100 s of steer steps, chirps, turns and an
acceleration, simulated with known parameters) reaches the fit in two ways:

- **direct**: the model's outputs sampled at the times the log carries each channel,
  white sensor noise (:class:`gtrac_id.bus.encode_channels.ChannelNoise`), the commands
  exactly as the simulated tractor acted on them; no CAN in between;
- **log**: the same run written as a candump log by
  :func:`gtrac_id.sim.logs.write_scenario_log` (noise, quantisation, timing, message
  drops, GNSS through 129025/129029/65267 and the lever arm) and read back by
  :func:`gtrac_id.ident.load_experiment`.

Between the two, each bus effect is added to the direct experiment on its own:

1. *noise-free* table (one fit per row, deterministic): the data without noise, each
   channel weighted by the noise level the noisy log shows; the deviation of each
   estimate from the truth in units of the noisy log fit's reported std is the bias that
   effect causes (the noise would add about 1 std of scatter around it);
2. *seeds* table: noisy direct and log fits over several noise seeds, the mean and spread
   of ``z = (estimate - truth) / std`` per parameter (a consistent estimator with an honest
   std gives mean about 0, spread about 1).

What it found (seed 3 and seeds 0-4, before the fixes; a loaded 2-core machine):

- the noise-free DriveSpeedRatio rounded to 1e-5 moved mass and rolling resistance by
  about -1.7 std (paired: the log against the encoder's own noisy signals before
  quantisation, :func:`gtrac_id.bus.encode_channels.run_signals`); every other channel's
  quantisation is dithered by its noise (engine torque's whole percent moves mass by
  +5.5 std only without noise);
- the command delay, estimated in the steering stage and then held, moved the CVT's
  ratio rate by about 3.5 std per 0.2 ms (one std of the delay): z spread 2.3 over seeds,
  in the direct experiment too;
- the log's dropped commands (held, as the tractor would hold them, though it got them)
  moved the rear steer time constant by about -0.7 to -1.8 std.

Run: ``python benchmarks/fit_bias.py`` (about 5 minutes on one core: ``--seeds 4``), or
``python benchmarks/fit_bias.py --only noise-free``.  Fits run one at a time on one thread
(``FitOptions(threads=1)``); figures were taken on a machine shared with other work, so
the seconds are indicative only (the z values do not depend on it).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_fit import FIXES, TRUE, scenario  # noqa: E402  (the test's run, parameters and fixes)

from gtrac_id.bus.encode_channels import DEFAULT_START_S, ChannelNoise  # noqa: E402
from gtrac_id.ident import FitOptions, fit  # noqa: E402
from gtrac_id.ident.experiments import Channel, Experiment, experiment_from_run, load_experiment  # noqa: E402
from gtrac_id.model.scenarios import commands  # noqa: E402
from gtrac_id.sim.logs import DEFAULT_ORIGIN, bus_quantised_commands, simulate_scenario, write_scenario_log  # noqa: E402

#: Parameters shown in the tables (every fitted one counts in max |z|).
KEY = ("mass_kg", "rolling_resistance_coeff", "steer_time_constant_front_s", "steer_time_constant_rear_s",
       "cvt_ratio_rate_per_s", "engine_torque_scale", "engine_inertia_kgm2", "yaw_inertia_kgm2")
SHORT = {"mass_kg": "mass", "rolling_resistance_coeff": "c_rr", "steer_time_constant_front_s": "tau_f",
         "steer_time_constant_rear_s": "tau_r", "cvt_ratio_rate_per_s": "cvt", "engine_torque_scale": "T_sc",
         "engine_inertia_kgm2": "J_e", "yaw_inertia_kgm2": "I_z"}

_DEG = np.pi / 180.0


def quantise(name: str, v: np.ndarray) -> np.ndarray:
    """A canonical channel rounded to its DBC field (scale and offset of dbc/gtrac_isobus.dbc).

    Positions: latitude and longitude to 1e-7 deg (129025, 65267) about the simulator's origin.
    """
    v = np.asarray(v, float)

    def grid(x, step, offset=0.0):
        return np.round((x - offset) / step) * step + offset

    if name in ("front_axle_angle_deg", "rear_axle_angle_deg"):
        return grid(v, 0.01, -320.0)
    if name == "yaw_rate_dps":
        return grid(v * _DEG, 1 / 8192, -3.92) / _DEG
    if name == "ay_mps2":
        return grid(v, 1 / 2048, -15.687)
    if name in ("ground_speed_mps", "wheel_speed_mps"):
        return np.sign(v) * grid(np.abs(v), 0.001)
    if name in ("front_wheel_speed_radps", "rear_wheel_speed_radps"):
        return grid(v, 1 / 256, -125.0)
    if name == "engine_speed_rpm":
        return grid(v, 0.125)
    if name == "engine_torque_pct":
        return grid(v, 1.0, -125.0)
    if name == "drive_speed_ratio":
        return grid(v, 1e-5)
    if name in ("heading_deg", "course_deg"):
        return grid(np.mod(v, 360.0) * _DEG, 1e-4) / _DEG
    if name == "sog_mps":
        return grid(np.abs(v), 0.01)
    raise KeyError(name)


class Bench:
    """The simulated run and the log experiments the variants are built from."""

    def __init__(self, workdir: Path, drop_fraction: float = 0.002) -> None:
        self.workdir = workdir
        self.drop = drop_fraction
        self.sc = scenario()
        self.run = simulate_scenario(self.sc, TRUE)
        self.noise = ChannelNoise()
        self._logs: dict[tuple, Experiment] = {}

    def log(self, seed: int, noise: bool = True, drop: float | None = None) -> Experiment:
        """The run through the bus (``write_scenario_log``) and back (``load_experiment``)."""
        drop = self.drop if drop is None else drop
        key = (seed, noise, drop)
        if key not in self._logs:
            path = self.workdir / f"run_{seed}_{int(noise)}_{drop:g}.log.gz"
            write_scenario_log(path, self.sc, TRUE, noise=noise, seed=seed, drop_fraction=drop)
            self._logs[key] = load_experiment(path)
        return self._logs[key]

    def exact_inputs(self, like: Experiment) -> np.ndarray:
        """The commands as the simulated tractor acted on them, on ``like``'s command grid."""
        from gtrac_id.bus.encode_channels import sample_times

        cmd = commands(self.sc)
        q = bus_quantised_commands(cmd)
        t_end = float(self.run["time_s"][-1])
        t_steer = sample_times(65297, 0.0, t_end)
        off = like.t0_epoch_s - DEFAULT_START_S
        t_steer = t_steer[t_steer >= off - 1e-6]
        k = np.clip(np.searchsorted(cmd["time_s"], t_steer + 1e-9, side="right") - 1, 0, None)
        names = ("front_axle_angle_cmd_deg", "rear_axle_angle_cmd_deg", "speed_cmd_mps", "max_accel_mps2")
        cmds = {"time_s": t_steer - t_steer[0], **{n: q[n][k] for n in names}}
        return experiment_from_run("cmd", {}, cmds).u[: like.t_grid.size]

    def direct(self, like: Experiment, *, seed: int | None, quantised: tuple[str, ...] = (),
               sigma_from: Experiment | None = None) -> Experiment:
        """The model's outputs at ``like``'s sample times (white noise of ``seed``, None for
        none; the channels in ``quantised`` rounded to their DBC fields) with the exact
        commands; weights from ``sigma_from`` if given (noise-free data)."""
        from gtrac_id.ident.experiments import CHANNEL_RESOLUTION, noise_std

        rng = np.random.default_rng(seed)
        off = like.t0_epoch_s - DEFAULT_START_S
        t_run = self.run["time_s"]
        chans = {}
        for name, ch in like.channels.items():
            t = ch.t
            if name in ("x_m", "y_m"):
                continue
            v = self.run[name]
            if name in ("heading_deg", "course_deg"):
                v = np.unwrap(v, period=360.0)
            y = np.interp(t + off, t_run, v)
            if seed is not None:
                y = y + rng.normal(0.0, self.noise.std(name), t.size)
            if name in quantised:
                y = quantise(name, y)
            if name in ("heading_deg", "course_deg"):
                y = y - 360.0 * np.round((y - ch.y) / 360.0)  # the log's unwrapping
            chans[name] = Channel(name, t, y, 0.0)
        if "x_m" in like.channels:
            tx, ty = like.channels["x_m"].t, like.channels["y_m"].t
            t = np.union1d(tx, ty)
            e = np.interp(t + off, t_run, self.run["x_m"])
            n = np.interp(t + off, t_run, self.run["y_m"])
            if seed is not None:
                e = e + rng.normal(0.0, self.noise.position_m, t.size)
                n = n + rng.normal(0.0, self.noise.position_m, t.size)
            if "x_m" in quantised:
                lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(e, n, 0.0)
                lat, lon = np.round(lat * 1e7) / 1e7, np.round(lon * 1e7) / 1e7
                from gtrac_id.geo import geodetic_to_enu

                e, n, _ = geodetic_to_enu(lat, lon, DEFAULT_ORIGIN, 0.0)
            for name, tt, val in (("x_m", tx, e), ("y_m", ty, n)):
                val = np.interp(tt, t, val)
                chans[name] = Channel(name, tt, val, 0.0)
        exp = Experiment("direct", like.t_grid.copy(), self.exact_inputs(like), chans, like.t0_epoch_s)
        for name, ch in exp.channels.items():
            # the fit's own noise estimate, or (noise-free data) the noisy log's
            ch.sigma = (sigma_from.channels[name].sigma if sigma_from is not None
                        else noise_std(ch.t, ch.y, CHANNEL_RESOLUTION.get(name, 0.0)))
        return exp


def with_parts(base: Experiment, donor: Experiment, *, channels: tuple[str, ...] = (), inputs: bool = False,
               name: str = "hybrid") -> Experiment:
    """``base`` with some channels (and optionally the command inputs) taken from ``donor``
    (the same command grid: both from the same log)."""
    chans = dict(base.channels)
    for c in channels:
        if c in donor.channels:
            chans[c] = donor.channels[c]
        else:
            chans.pop(c, None)
    return replace(base, name=name, channels=chans, u=donor.u.copy() if inputs else base.u.copy())


def fit_z(exp: Experiment, std_from: dict | None = None) -> tuple[dict, dict, float]:
    """Fit as the CLI does (the acceptance fixes) and return ``(z, std, seconds)``:
    ``z = (estimate - truth) / std``, std the fit's own unless ``std_from``."""
    r = fit([exp], FitOptions(fixed=dict(FIXES), progress=False, threads=1))
    std = std_from or r.std
    z = {n: (getattr(r.params, n) - getattr(TRUE, n)) / std[n] for n in r.names if std.get(n)}
    return z, dict(r.std), float(r.solver["seconds"])


def _row(tag: str, z: dict, extra: str = "") -> str:
    cells = " ".join(f"{z.get(n, np.nan):+6.1f}" for n in KEY)
    worst = max(z, key=lambda n: abs(z[n])) if z else ""
    return f"{tag:38s} {cells}  {z.get(worst, np.nan):+6.1f} {SHORT.get(worst, worst)[:22]:22s} {extra}"


def _header(title: str) -> None:
    print(f"\n{title}")
    print(f"{'':38s} " + " ".join(f"{SHORT[n]:>6s}" for n in KEY) + "  max |z| (parameter)")


def noise_free_table(b: Bench, seed: int) -> None:
    """One deterministic fit per bus effect; z in units of the noisy log fit's std."""
    noisy = b.log(seed)
    z_log, std, sec = fit_z(noisy)
    _header(f"noise-free data, bias in std of the noisy log fit (seed {seed})")
    print(_row("noisy log (reference)", z_log, f"{sec:.0f} s"), flush=True)
    clean = b.log(seed, noise=False)
    base = b.direct(clean, seed=None, sigma_from=noisy)
    rows: list[tuple[str, Callable[[], Experiment]]] = [
        ("direct, exact commands", lambda: base),
        ("+ every channel quantised", lambda: b.direct(clean, seed=None, quantised=_ALL, sigma_from=noisy)),
    ]
    for c in _ALL:
        if c != "y_m":
            rows.append((f"  + {c} quantised" if c != "x_m" else "  + GNSS lat/lon quantised",
                         lambda c=c: b.direct(clean, seed=None, quantised=(c, "y_m") if c == "x_m" else (c,),
                                              sigma_from=noisy)))
    rows += [
        ("+ the log's commands (drops)", lambda: with_parts(base, clean, inputs=True)),
        ("+ the log's GNSS (x, y, heading, course)",
         lambda: with_parts(base, clean, channels=("x_m", "y_m", "heading_deg", "course_deg"))),
        ("log, noise-free (every effect)", lambda: _sigmas(clean, noisy)),
        ("log, noise-free, exact commands", lambda: with_parts(_sigmas(clean, noisy), base, inputs=True)),
    ]
    for tag, make in rows:
        z, _, sec = fit_z(make(), std_from=std)
        print(_row(tag, z, f"{sec:.0f} s"), flush=True)


def _sigmas(exp: Experiment, donor: Experiment) -> Experiment:
    chans = {n: Channel(n, c.t, c.y, donor.channels[n].sigma) for n, c in exp.channels.items() if n in donor.channels}
    return replace(exp, channels=chans)


_ALL = ("front_axle_angle_deg", "rear_axle_angle_deg", "yaw_rate_dps", "ay_mps2", "ground_speed_mps",
        "wheel_speed_mps", "front_wheel_speed_radps", "rear_wheel_speed_radps", "engine_speed_rpm",
        "engine_torque_pct", "drive_speed_ratio", "x_m", "y_m", "heading_deg", "course_deg", "sog_mps")


def seeds_table(b: Bench, seeds: list[int]) -> None:
    """Noisy direct and log fits over noise seeds: mean and spread of z per parameter."""
    variants: dict[str, Callable[[int], Experiment]] = {
        "direct (white noise, exact commands)": lambda s: b.direct(b.log(s), seed=1000 + s),
        "direct, every channel quantised": lambda s: b.direct(b.log(s), seed=1000 + s, quantised=_ALL),
        "log": lambda s: b.log(s),
        "log, exact commands": lambda s: with_parts(b.log(s), b.direct(b.log(s), seed=None), inputs=True),
    }
    for tag, make in variants.items():
        zs = []
        for s in seeds:
            z, _, _ = fit_z(make(s))
            zs.append(z)
            print(_row(f"  {tag[:24]} seed {s}", z), flush=True)
        names = sorted(set().union(*zs))
        mean = {n: float(np.mean([z.get(n, np.nan) for z in zs])) for n in names}
        spread = {n: float(np.std([z.get(n, np.nan) for z in zs], ddof=1)) if len(zs) > 1 else np.nan for n in names}
        worst = max(max(abs(v) for v in z.values()) for z in zs)
        print(_row(f"{tag} mean", mean))
        print(_row(f"{'':{len(tag)}s} spread", spread, f"worst |z| of any seed {worst:.1f}"), flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=4, help="noise seeds of the seeds table (default 4)")
    ap.add_argument("--seed", type=int, default=3, help="the log of the noise-free table (default 3, the test's)")
    ap.add_argument("--only", choices=("noise-free", "seeds"), help="one of the two tables")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        b = Bench(Path(d))
        if args.only != "seeds":
            noise_free_table(b, args.seed)
        if args.only != "noise-free":
            _header(f"noisy fits over {args.seeds} seeds: z = (estimate - truth) / reported std")
            seeds_table(b, list(range(args.seeds)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
