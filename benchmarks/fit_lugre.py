"""The LuGre fit (``--model dynamic-lugre``): where it converges, and why.

A log of ``benchmarks/fit.py``'s scenario (``--duration`` s, default 30) is simulated at
level 3 with known parameters (``bench.TRUE``) and sensor noise; seven parameters
(``bench.SMALL``) are fitted.  Printed:

1. the level-2 (``dynamic-linear``) fit of that log: how far the model mismatch alone
   biases it (a start for the LuGre fit, or not);
2. the LuGre fit (``gtrac_id.ident.fit``, what ``gtrac-id fit --model dynamic-lugre``
   runs) from the defaults, from the level-2 fit and from the truth: IPOPT's iterations
   and status, the final objective (sum of the pseudo-Huber terms), the CPU seconds, and
   each estimate in percent and in reported std off the truth;
3. (``--hessians``) the LuGre fit from the truth with the structured Gauss-Newton
   Hessian (the Newton terms switched off) and with the structured Newton one
   (Gauss-Newton plus the model's second-order terms): iterations, status, objective,
   the worst estimate in std.

Measured on a shared 2-core machine (CPU seconds of this process, one thread), 30 s log:

- from the defaults (the free parameters; the others where the log was made) the fit
  converges in 19 Newton iterations (279 s CPU, "Optimal Solution Found"), every
  estimate within 1.4 std of the truth; from the level-2 fit to the same optimum
  (objective 6152.48) in 81 iterations (1044 s: a far start), from the truth in 6 (113 s);
- the structured Gauss-Newton Hessian alone (what the LuGre fit used before) cycles
  near that optimum, from the defaults as from the truth, between two points (objective
  0.42251/0.42255 of its scaled form, continuity gap 9e-3/3e-7, steps of norm 5) and
  never converges (the single-segment problem of benchmarks/fit.py's ``make_problem``
  happens to converge with it, in 8 iterations against Newton's 6);
- ``--all-defaults`` (every parameter at ``Params()``, so ``cog_to_front_axle_m`` held at
  1.5 m where the log has 1.38 m) converges to another problem's optimum: mass +4.7 %,
  cornering stiffnesses -9.9 % and +8.8 %, objective 7043 (the misfit in the wheel
  speeds, mostly at the full-throttle step), which was once taken for a local minimum;
- the level-2 fit of the LuGre log is 50-135 % off (mass -54 %): no start for it.

Run: ``python benchmarks/fit_lugre.py [--duration 30] [--max-iter 100] [--hessians]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fit as bench  # noqa: E402  (benchmarks/fit.py: the scenario, the truth, the free set)

from gtrac_id.ident import FitOptions, fit, load_experiment  # noqa: E402
from gtrac_id.model import Params  # noqa: E402
from gtrac_id.sim.logs import write_scenario_log  # noqa: E402


def _report(label: str, r, cpu: float) -> None:
    last = r.solver["stages"][-1]
    print(f"\n== {label}: {cpu:.0f} s CPU, {last['iterations']} iterations, {last['return_status']}, "
          f"objective {last.get('objective', float('nan')):.6g}, hessian {r.solver['hessian']}")
    for n in bench.SMALL:
        v, t, s = getattr(r.params, n), getattr(bench.TRUE, n), r.std[n]
        z = f"{(v - t) / s:+7.1f} std" if s else "   (held)"
        print(f"  {n:38s} {100 * (v / t - 1):+8.3f} %  {z}")


def hessian_comparison(exp, max_iter: int) -> None:
    """The LuGre fit from the truth with the structured Gauss-Newton Hessian (the Newton
    terms switched off) against the default Newton one."""
    import gtrac_id.ident.fitting as fitting

    print("\n== the LuGre fit from the truth: Gauss-Newton against Newton")
    for hessian in ("gauss-newton", "newton"):
        saved = fitting.vehicle_hessian
        if hessian == "gauss-newton":
            fitting.vehicle_hessian = lambda h, model, torque_input=True: h  # pure Gauss-Newton in the vehicle stages
        try:
            c = time.process_time()
            r = fit([exp], FitOptions(model="dynamic-lugre", free=bench.SMALL, initial=bench.TRUE, progress=False,
                                      max_iter=max_iter, command_delay_s=bench.COMMAND_DELAY_S, threads=1))
        finally:
            fitting.vehicle_hessian = saved
        last = r.solver["stages"][-1]
        worst = max(abs(getattr(r.params, n) - getattr(bench.TRUE, n)) / r.std[n] for n in bench.SMALL if r.std[n])
        print(f"  {hessian:13s} {last['iterations']:4d} iterations  {last['return_status']:26s} objective "
              f"{last.get('objective', float('nan')):.6g}  worst {worst:.1f} std  {time.process_time() - c:.0f} s CPU")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-iter", type=int, default=100)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--hessians", action="store_true", help="also compare Gauss-Newton and Newton from the truth")
    ap.add_argument("--all-defaults", action="store_true",
                    help="also start from Params() with the unfitted parameters at their defaults")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "lugre.log.gz"
        write_scenario_log(log, bench.scenario(args.duration), bench.TRUE, model="dynamic-lugre", noise=True, seed=1)
        exp = load_experiment(log)
    names = bench.SMALL

    def run(model: str, start: Params):
        c = time.process_time()
        r = fit([exp], FitOptions(model=model, free=names, initial=start, progress=False, max_iter=args.max_iter,
                                  command_delay_s=bench.COMMAND_DELAY_S, threads=1))
        return r, time.process_time() - c

    print(f"{args.duration:g} s LuGre log, {len(names)} free parameters, max {args.max_iter} iterations")
    # The parameters not fitted are held at their start values: a start "from the
    # defaults" must keep them at the values that made the log (as a user's --fix
    # would), else the fit solves another problem (cog_to_front_axle_m is 1.5 m by
    # default and 1.38 m in bench.TRUE).
    defaults = bench.TRUE.replace(**{n: getattr(Params(), n) for n in names})
    level2, sec = run("dynamic-linear", defaults)
    _report("level-2 (dynamic-linear) fit of the LuGre log", level2, sec)
    starts = {"defaults": defaults, "level-2 fit": level2.params, "truth": bench.TRUE}
    if args.all_defaults:
        starts["all defaults (cog_to_front_axle_m held at 1.5 m, not 1.38 m)"] = Params()
    for label, start in starts.items():
        r, sec = run("dynamic-lugre", start)
        _report(f"LuGre fit from {label}", r, sec)
    if args.hessians:
        hessian_comparison(exp, args.max_iter)
    return 0


if __name__ == "__main__":
    sys.exit(main())
