"""Benchmark of ``gtrac-id fit``: multiple shooting (IPOPT) against a single-shooting baseline.

Everything runs in one process, on the same model (``model_function``), the same data and
the same residuals (interpolation, noise weights, pseudo-Huber loss):

- **baseline**: scipy ``least_squares`` (trust-region reflective, ``soft_l1`` loss, which is
  the same pseudo-Huber loss) over *single shooting*: each window of the log is
  integrated from its initial state (decision variables, like the parameters), with the
  exact Jacobian from CasADi;
- **multiple shooting**: this package's :func:`gtrac_id.ident.fit` (steering stage, then
  the joint one: :class:`gtrac_id.ident.shooting.ShootingProblem` solved by IPOPT with the
  structured Gauss-Newton Hessian, node states started from the measurements).

Measured:

1. speed on a small case with every identifiable parameter free (from the defaults);
2. robustness: ``--starts`` random starting points uniform within the parameter bounds
   (the same points for both), counted as converged when every parameter is within 1 %
   of the multiple-shooting optimum from the defaults;
3. set-up growth: seconds to build the NLP and evaluate its Hessian of the Lagrangian
   once, for a growing number of shooting intervals N, with the mapped interval function
   (this package) and with the same NLP expanded into one SX graph (every interval a
   copy with the global parameters in it); the growth exponent ``d log t / d log N``;
4. optionally (``--suite``) the sample suite's fit time (``gtrac-id fit logs/`` with the
   acceptance benchmark's four fixes).

Run: ``python benchmarks/fit.py`` (defaults small: ~30 s of log, 5 starts), e.g.
``python benchmarks/fit.py --starts 10 --suite``.  Figures depend on the machine's load.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.optimize import least_squares

from gtrac_id.ident.experiments import load_experiment
from gtrac_id.ident.shooting import ParamSpace, Segment, ShootingProblem, casadi_sparse
from gtrac_id.ident.stages import STAGE_CHANNELS
from gtrac_id.model.params import PARAM_INFO, PARAM_NAMES, Params
from gtrac_id.model.scenarios import Scenario, Setpoints, chirp, hold, ramp
from gtrac_id.sim.logs import write_scenario_log

F, R, S, A, C = ("front_axle_angle_cmd_deg", "rear_axle_angle_cmd_deg", "speed_cmd_mps", "max_accel_mps2",
                 "command_status")
TRUE = Params().replace(mass_kg=5450.0, yaw_inertia_kgm2=8100.0, cog_to_front_axle_m=1.38,
                        cornering_stiffness_front_n_per_rad=72000.0, cornering_stiffness_rear_n_per_rad=140000.0,
                        steer_time_constant_front_s=0.24, steer_rate_limit_front_deg_s=23.0,
                        rolling_resistance_coeff=0.05)
FULL = ("mass_kg", "yaw_inertia_kgm2", "cog_to_front_axle_m", "cornering_stiffness_front_n_per_rad",
        "cornering_stiffness_rear_n_per_rad", "steer_time_constant_front_s", "steer_time_constant_rear_s",
        "steer_rate_limit_front_deg_s", "steer_rate_limit_rear_deg_s", "steer_deadband_deg",
        "rolling_resistance_coeff", "cvt_ratio_rate_per_s", "engine_torque_scale", "engine_inertia_kgm2")
SMALL = ("mass_kg", "yaw_inertia_kgm2", "cornering_stiffness_front_n_per_rad", "cornering_stiffness_rear_n_per_rad",
         "steer_time_constant_front_s", "steer_rate_limit_front_deg_s", "rolling_resistance_coeff")


#: The simulated tractor acts on each command from the 1 ms step after its message
#: (gtrac_id.sim.logs.applied_commands): both methods are given that delay.
COMMAND_DELAY_S = 0.0009


def scenario(duration: float) -> Scenario:
    """Steering ramps and chirps at 2 m/s, a turn at 3 m/s, full throttle: ``duration`` s."""
    d = float(duration)
    segs = [hold(C, 0, d, 1), hold(S, 0, 1, 0.0), hold(A, 0, 1, 1.0), hold(S, 1, 0.6 * d, 2.0), hold(A, 1, 0.6 * d, 1.0),
            hold(S, 0.6 * d, d, 3.0), hold(A, 0.6 * d, d, None),
            ramp(F, 3, 3.3, 10.0), ramp(F, 5.7, 6, 0.0), chirp(F, 6.5, 0.35 * d, 5.0, 0.1, 1.5, centre=0.0),
            chirp(R, 0.36 * d, 0.55 * d, 4.0, 0.2, 1.2, centre=0.0), ramp(F, 0.62 * d, 0.64 * d, 15.0)]
    return Scenario("bench_fit", "fit benchmark", "identification", Setpoints(), d, tuple(segs))


def make_problem(exp, names, start: Params, n_int_max: int | None = None) -> ShootingProblem:
    M = 10
    k0 = int(np.ceil(1.5 / exp.step_s))
    n_int = (exp.t_grid.size - 1 - k0) // M
    if n_int_max is not None:
        n_int = min(n_int, n_int_max)
    names = tuple(n for n in PARAM_NAMES if n in names)
    return ShootingProblem([exp], [Segment(0, k0, n_int)], 2, ParamSpace(names, start.to_vector()),
                           STAGE_CHANNELS["joint"] + STAGE_CHANNELS["steering"], M=M, delay_s=COMMAND_DELAY_S)


class SingleShooting:
    """The same residuals as ``pb``, with each segment integrated from its initial state."""

    def __init__(self, pb: ShootingProblem) -> None:
        self.pb = pb
        n_th = len(pb.space.names)
        th = ca.MX.sym("th", n_th)
        x0 = ca.MX.sym("x0", pb.nx, len(pb.segments))
        b, T = pb.space.embed()
        p = ca.DM(b) + ca.mtimes(ca.DM(T), th)
        Ys = []
        for si, s in enumerate(pb.segments):
            a = pb.seg_first[si]
            acc = pb.F.mapaccum("acc", s.n_int)
            nh = pb.D.shape[1] // pb.n_int
            U = ca.DM(pb.U[:, a * pb.M:(a + s.n_int) * pb.M])
            D = ca.DM(pb.D[:, a * nh:(a + s.n_int) * nh])
            _, Y = acc(ca.diag(ca.DM(pb.x_scale)) @ x0[:, si], U, D, ca.repmat(p, 1, s.n_int))
            Ys.append(Y)
        Y = ca.horzcat(*Ys)
        rs = []
        for c in pb.chan:
            rs.append((ca.mtimes(casadi_sparse(c.A), Y[c.row, :].T) - ca.DM(c.y)) / ca.DM(c.sigma))
        z = ca.vertcat(th, ca.vec(x0))
        r = ca.vertcat(*rs)
        self.fun = ca.Function("r", [z], [r])
        self.jac = ca.Function("J", [z], [ca.jacobian(r, z)])
        self.n_th = n_th

    def start(self, w_ms: np.ndarray) -> np.ndarray:
        pb = self.pb
        S, _, _ = pb.split(w_ms)
        x0 = np.column_stack([S[:, pb.seg_first[i]] for i in range(len(pb.segments))]) / pb.x_scale[:, None]
        return np.concatenate([w_ms[pb.nx * pb.n_int:pb.nx * pb.n_int + self.n_th], x0.reshape(-1, order="F")])

    def solve(self, z0: np.ndarray, max_nfev: int = 200):
        lo, hi = self.pb.space.bounds_scaled()
        nx0 = z0.size - self.n_th
        lb = np.concatenate([lo, np.full(nx0, -np.inf)])
        ub = np.concatenate([hi, np.full(nx0, np.inf)])
        span = np.where(np.isfinite(ub - lb), ub - lb, 0.0)
        z0 = np.clip(z0, lb + 1e-9 * span, ub - 1e-9 * span)
        res = least_squares(lambda z: np.asarray(self.fun(z)).ravel(), z0,
                            jac=lambda z: np.asarray(ca.densify(self.jac(z))), bounds=(lb, ub), method="trf",
                            loss="soft_l1", f_scale=3.0, x_scale="jac", max_nfev=max_nfev, xtol=1e-10, ftol=1e-10)
        theta = res.x[:self.n_th] * self.pb.space.scale
        # the same objective as the multiple shooting one: sum of k^2 (sqrt(1 + (r/k)^2) - 1)
        r = res.fun
        obj = float(np.sum(9.0 * (np.sqrt(1 + (r / 3.0) ** 2) - 1)))
        return dict(zip(self.pb.space.names, theta)), obj, res


def ms_fit(exp, names, start: Params):
    """This package's fit (steering stage, then the joint one) from ``start``."""
    from gtrac_id.ident import FitOptions, fit

    r = fit([exp], FitOptions(free=tuple(names), initial=start, command_delay_s=COMMAND_DELAY_S, progress=False, tol=1e-8))
    return {n: getattr(r.params, n) for n in names}, r


def random_start(rng: np.random.Generator, names, base: Params) -> Params:
    vals = {}
    for n in names:
        info = PARAM_INFO[n]
        lo, hi = info.lower, info.upper
        if n == "cog_to_front_axle_m":  # inside the wheelbase
            lo, hi = 0.1, base.wheelbase_m - 0.1
        vals[n] = float(rng.uniform(lo, hi))
    return base.replace(**vals)


def same(a: dict, b: dict, rel: float = 0.01) -> bool:
    """The same optimum: every parameter within ``rel`` of the reference."""
    return all(abs(a[k] - b[k]) <= rel * max(abs(b[k]), 1e-9) for k in b)


def bench_speed_and_starts(exp, names, starts: int, seed: int) -> None:
    print(f"\n== {len(names)} parameters free: {', '.join(names)}")
    t = time.perf_counter()
    th_ms, r_ms = ms_fit(exp, names, Params())
    t_ms = time.perf_counter() - t
    pb = make_problem(exp, names, Params())
    ss = SingleShooting(pb)
    t = time.perf_counter()
    th_ss, o_ss, res = ss.solve(ss.start(pb.initial_w(Params())))
    t_ss = time.perf_counter() - t
    ok_ss = same(th_ss, th_ms)
    print(f"from the defaults: multiple shooting {t_ms:6.1f} s ({r_ms.solver['iterations']} IPOPT iterations); "
          f"single shooting {t_ss:6.1f} s ({res.nfev} evaluations, {'same optimum' if ok_ss else 'NOT at the optimum'})")
    if not ok_ss:
        worst = max(th_ms, key=lambda k: abs(th_ss[k] - th_ms[k]) / max(abs(th_ms[k]), 1e-9))
        print(f"  single shooting's worst parameter: {worst} {th_ss[worst]:.6g} vs {th_ms[worst]:.6g}")
    print(f"speed ratio (baseline / multiple shooting): {t_ss / t_ms:.1f}x"
          f"{'' if ok_ss else ' (at least: the baseline had not converged)'}")
    if starts <= 0:
        return
    rng = np.random.default_rng(seed)
    n_ms = n_ss = 0
    for i in range(starts):
        st = random_start(rng, names, Params())
        t = time.perf_counter()
        try:
            good_ms = same(ms_fit(exp, names, st)[0], th_ms)
        except Exception:  # noqa: BLE001 - a failed start counts as not converged
            good_ms = False
        t_a = time.perf_counter() - t
        t = time.perf_counter()
        try:
            pbi = make_problem(exp, names, st)
            ssi = SingleShooting(pbi)
            good_ss = same(ssi.solve(ssi.start(pbi.initial_w(st)))[0], th_ms)
        except Exception:  # noqa: BLE001
            good_ss = False
        t_b = time.perf_counter() - t
        n_ms += good_ms
        n_ss += good_ss
        print(f"  start {i + 1:2d}: multiple shooting {'ok ' if good_ms else 'off'} {t_a:6.1f} s, "
              f"single shooting {'ok ' if good_ss else 'off'} {t_b:6.1f} s", flush=True)
    print(f"random starts at the optimum: multiple shooting {n_ms}/{starts}, single shooting {n_ss}/{starts}")


def setup_seconds(exp, names, n_int: int, expand: bool) -> float:
    t = time.perf_counter()
    pb = make_problem(exp, names, Params(), n_int_max=n_int)
    nlp = {"x": pb.w_sym, "f": pb.f_sym, "g": pb.g_sym}
    solver = ca.nlpsol("s", "ipopt", nlp, {"expand": expand, "ipopt.print_level": 0, "print_time": False,
                                             "ipopt.sb": "yes"})
    hess = solver.get_function("nlp_hess_l")
    w0 = pb.initial_w()
    hess(w0, [], 1.0, np.zeros(pb.lbg.size))
    return time.perf_counter() - t


def bench_setup(exp, sizes) -> None:
    names = SMALL
    print("\n== set-up: build the NLP and evaluate CasADi's Hessian of the Lagrangian once")
    print(f"{'N intervals':>12} {'mapped (s)':>12} {'expanded SX (s)':>16}")
    tm, te = [], []
    for n in sizes:
        tm.append(setup_seconds(exp, names, n, expand=False))
        te.append(setup_seconds(exp, names, n, expand=True))
        print(f"{n:>12d} {tm[-1]:>12.2f} {te[-1]:>16.2f}", flush=True)
    lg = np.log(np.asarray(sizes, float))
    for label, t in (("mapped", tm), ("expanded SX", te)):
        slope = np.polyfit(lg[1:], np.log(t[1:]), 1)[0]
        print(f"growth exponent d log t / d log N, {label}: {slope:.2f}")


def bench_suite() -> None:
    from gtrac_id.cli import main

    repo = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        rc = main(["fit", str(repo / "logs"), "-o", str(Path(d) / "p.json"), "-q", "--jobs", "2", "--fix",
                   "wheelbase_m=2.5", "--fix", "driveline_efficiency=0.85", "--fix", "rolling_radius_m=0.74",
                   "--fix", "antenna_x_m=1.2"])
        print(f"\n== sample suite: gtrac-id fit logs/ (4 fixes): {time.perf_counter() - t:.1f} s, exit {rc}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds of simulated log (default 30)")
    ap.add_argument("--starts", type=int, default=5, help="random starts (default 5; the issue's goal is stated for 10)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--sizes", default="8,16,32,64", help="interval counts of the set-up benchmark")
    ap.add_argument("--suite", action="store_true", help="also time the fit of the sample suite in logs/")
    ap.add_argument("--skip-speed", action="store_true")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "bench.log.gz"
        write_scenario_log(log, scenario(args.duration), TRUE, noise=True, seed=args.seed)
        exp = load_experiment(log)
    print(f"log: {args.duration:g} s simulated with known parameters and sensor noise; machine load affects all times")
    if not args.skip_speed:
        bench_speed_and_starts(exp, FULL, 0, args.seed)
        bench_speed_and_starts(exp, SMALL, args.starts, args.seed)
    bench_setup(exp, [int(s) for s in args.sizes.split(",")])
    if args.suite:
        bench_suite()
    return 0


if __name__ == "__main__":
    sys.exit(main())
