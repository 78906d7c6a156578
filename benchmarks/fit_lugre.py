"""The LuGre fit (``--model dynamic-lugre``) from three starts: where it converges.

A 30 s log of ``benchmarks/fit.py``'s scenario is simulated at level 3 with known
parameters and sensor noise; seven parameters are fitted from the defaults, from a
level-2 fit of the same log, and from the truth.  The table gives each start's result
(percent off the truth and in reported std) and whether IPOPT converged.  Measured
(2-core machine, about 10 minutes): from the defaults and from the level-2 fit the joint
solve runs out of its 100 iterations and ends 5-10 % off in mass and the cornering
stiffnesses; from the truth it stays within 1.5 std: a local minimum of the LuGre NLP,
not a model mismatch (2 ms RK4 steps match 0.5 ms ones).

Run: ``python benchmarks/fit_lugre.py [--max-iter 100]``.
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
from gtrac_id.simulation import write_scenario_log  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-iter", type=int, default=100)
    ap.add_argument("--duration", type=float, default=30.0)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "lugre.log.gz"
        write_scenario_log(log, bench.scenario(args.duration), bench.TRUE, model="dynamic-lugre", noise=True, seed=1)
        exp = load_experiment(log)
    names = bench.SMALL

    def run(model: str, start: Params):
        t = time.perf_counter()
        r = fit([exp], FitOptions(model=model, free=names, initial=start, progress=False, max_iter=args.max_iter,
                                  command_delay_s=bench.COMMAND_DELAY_S))
        return r, time.perf_counter() - t

    level2, _ = run("dynamic-linear", Params())
    starts = {"defaults": Params(), "level-2 fit": level2.params, "truth": bench.TRUE}
    print(f"{args.duration:g} s LuGre log, {len(names)} free parameters, max {args.max_iter} iterations")
    for label, start in starts.items():
        r, sec = run("dynamic-lugre", start)
        last = r.solver["stages"][-1]
        print(f"\n== from {label}: {sec:.0f} s, {last['iterations']} iterations, {last['return_status']}")
        for n in names:
            v, t, s = getattr(r.params, n), getattr(bench.TRUE, n), r.std[n]
            z = f"{(v - t) / s:+7.1f} std" if s else "   (held)"
            print(f"  {n:38s} {100 * (v / t - 1):+8.3f} %  {z}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
