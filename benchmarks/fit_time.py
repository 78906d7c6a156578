"""Where ``gtrac-id fit`` spends its time and memory, against a baseline, and how both grow.

Three measurements, each fit in a process of its own (its peak resident memory is that
process's ``ru_maxrss``):

1. **where the time goes**: ``gtrac_id.ident.fit`` on the sample suite (logs/real/, as
   ``gtrac-id fit logs/`` reads it), every second given to one part, exclusive of the
   parts it calls: reading the logs, the engine's identification, building the shooting
   NLPs (:class:`gtrac_id.ident.shooting.ShootingProblem`), building their structured
   derivatives, the interval sweeps (the mapped interval Jacobian), assembling gradient,
   Jacobian and Hessian from them, IPOPT itself (the rest of a solve: its linear algebra
   and line search), the covariance and identifiability checks, and the rest; with the
   stages' iterations and seconds;
2. **baseline**: ``gtrac-id fit logs/`` of this checkout and of ``--baseline REF`` (a git
   commit, checked out into a temporary worktree), alternating, best of ``--repeat``: the
   wall time and the peak memory of each, and their ratio;
3. **growth** (``--growth``): the same fit on the suite's logs copied 1, 2 and 4 times
   into one folder (so the samples double exactly), its wall time and peak memory, and
   the growth exponents ``d log t / d log n`` (1: linear).

Run: ``python benchmarks/fit_time.py`` (about 4 min), ``--growth`` adds about 6 min;
``--json FILE`` keeps the figures.  Seconds depend on the machine's load: the baseline
runs alternate with this checkout's in the same run for that reason.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SUITE = REPO / "logs"

#: What the profiled fit in the child process runs: the parts below are timed
#: exclusively (a part's own seconds, without the parts it calls).
PROFILE_CHILD = r"""
import json, resource, sys, time
import gtrac_id.ident.fitting as fitting
import gtrac_id.ident.gauss_newton as gauss_newton
import gtrac_id.ident.shooting as shooting
from gtrac_id.can.discover import find_logs

own = {}
stack = []

def timed(owner, name, part):
    fn = getattr(owner, name)

    def wrapper(*args, **kwargs):
        stack.append([time.perf_counter(), 0.0])
        try:
            return fn(*args, **kwargs)
        finally:
            t0, inner = stack.pop()
            spent = time.perf_counter() - t0
            own[part] = own.get(part, 0.0) + spent - inner
            if stack:
                stack[-1][1] += spent

    setattr(owner, name, wrapper)

timed(fitting, "load_experiments", "reading the logs")
timed(fitting, "_engine_stage", "engine identification")
timed(shooting.ShootingProblem, "__init__", "NLP set-up (ShootingProblem)")
timed(gauss_newton.StructuredDerivatives, "__init__", "derivatives set-up (StructuredDerivatives)")
timed(gauss_newton.StructuredDerivatives, "_evaluate", "interval sweeps (mapped Jacobian)")
for m in ("gradient", "constraints", "jacobian_values", "hessian_values", "lagrangian_hessian_values", "objective"):
    timed(gauss_newton.StructuredDerivatives, m, "gradient, Jacobian, Hessian assembly")
timed(shooting.ShootingProblem, "solve", "IPOPT (linear algebra, line search)")
timed(fitting, "covariance", "covariance and identifiability")
t0 = time.perf_counter()
logs = find_logs([sys.argv[1]])
manifest_real = [p for p in logs if "/real/" in p.as_posix()]
result = fitting.fit(manifest_real or logs, fitting.FitOptions(progress=False))
total = time.perf_counter() - t0
stages = [{"stage": s.get("stage"), "iterations": s.get("iterations"), "seconds": s.get("seconds")}
          for s in result.solver.get("stages", [])]
print(json.dumps({"total_s": total, "parts_s": own, "stages": stages,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def profile(logs: Path, env: dict | None = None) -> dict:
    """The profiled fit of ``logs`` in a child process: parts, stages, peak memory."""
    r = subprocess.run([sys.executable, "-c", PROFILE_CHILD, str(logs)], capture_output=True, text=True,
                       env=env, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def fit_run(checkout: Path, logs: Path) -> dict:
    """``gtrac-id fit LOGS`` of ``checkout`` in a child process: wall seconds, peak MB, iterations."""
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "params.json"
        code = ("import resource, sys, time; from gtrac_id.cli import main; t = time.perf_counter(); "
                "rc = main(['fit', sys.argv[1], '-o', sys.argv[2], '-q']); "
                "print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, rc)")
        r = subprocess.run([sys.executable, "-c", code, str(logs), str(out)], capture_output=True, text=True,
                           env=env, cwd=checkout, check=True)
        seconds, peak, rc = r.stdout.split()[-3:]
        params = json.loads(out.read_text()) if out.is_file() else {}
    return {"seconds": float(seconds), "peak_mb": float(peak), "exit": int(rc),
            "iterations": params.get("fit", {}).get("iterations")}


def baseline(ref: str, repeat: int) -> dict:
    """This checkout against ``ref``, alternating, best of ``repeat`` each."""
    with tempfile.TemporaryDirectory() as d:
        tree = Path(d) / "baseline"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-q", str(tree), ref], check=True)
        for so in (REPO / "gtrac_id").glob("_ckernels*"):  # the compiled decode kernels, as installed here
            shutil.copy(so, tree / "gtrac_id" / so.name)
        try:
            runs: dict[str, list[dict]] = {"now": [], "baseline": []}
            for _ in range(repeat):
                runs["baseline"].append(fit_run(tree, tree / "logs"))
                runs["now"].append(fit_run(REPO, SUITE))
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)], check=True)
    best = {k: min(v, key=lambda r: r["seconds"]) for k, v in runs.items()}
    peak = {k: max(r["peak_mb"] for r in v) for k, v in runs.items()}
    return {"ref": ref, "runs": runs, "best_s": {k: v["seconds"] for k, v in best.items()}, "peak_mb": peak,
            "speed_ratio": best["baseline"]["seconds"] / best["now"]["seconds"],
            "memory_ratio": peak["baseline"] / peak["now"]}


def growth() -> dict:
    """The suite's logs copied 1, 2 and 4 times: seconds and peak memory, and their growth exponents."""
    real = sorted(p for p in (SUITE / "real").iterdir() if p.is_file() and p.name != "params_used.json")
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for copies in (1, 2, 4):
            folder = Path(d) / f"x{copies}"
            for k in range(copies):
                sub = folder / f"copy{k}"
                sub.mkdir(parents=True)
                for p in real:
                    shutil.copy(p, sub / p.name)
            rows.append({"copies": copies, **fit_run(REPO, folder)})
    for key in ("seconds", "peak_mb"):
        a, b = rows[0][key], rows[-1][key]
        rows[-1][f"{key}_exponent"] = math.log(b / a) / math.log(4)
    return {"rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=None, metavar="REF", help="a git commit to compare against")
    ap.add_argument("--repeat", type=int, default=2, help="runs of each side (default 2, best taken)")
    ap.add_argument("--growth", action="store_true", help="also fit 1x, 2x and 4x the suite's samples")
    ap.add_argument("--json", type=Path, default=None, help="write the figures to this file")
    args = ap.parse_args(argv)
    res: dict = {"load_average": os.getloadavg()}
    t = time.perf_counter()
    res["profile"] = prof = profile(SUITE)
    print(f"== where the time goes: fit of logs/ in {prof['total_s']:.1f} s, peak {prof['peak_mb']:.0f} MB")
    parts = dict(prof["parts_s"])
    parts["the rest"] = prof["total_s"] - sum(parts.values())
    for name, s in sorted(parts.items(), key=lambda kv: -kv[1]):
        print(f"  {name:45s} {s:6.1f} s  {100 * s / prof['total_s']:5.1f} %")
    for s in prof["stages"]:
        print(f"  stage {str(s['stage']):40s} {s['iterations']!s:>4} iterations {s['seconds'] or 0:6.1f} s")
    if args.baseline:
        res["baseline"] = b = baseline(args.baseline, args.repeat)
        print(f"== against {b['ref']}: {b['best_s']['baseline']:.1f} s -> {b['best_s']['now']:.1f} s "
              f"({b['speed_ratio']:.2f}x), peak {b['peak_mb']['baseline']:.0f} MB -> {b['peak_mb']['now']:.0f} MB "
              f"({b['memory_ratio']:.2f}x less)")
    if args.growth:
        res["growth"] = g = growth()
        print("== growth with the samples (the suite's logs copied)")
        for r in g["rows"]:
            print(f"  {r['copies']}x: {r['seconds']:6.1f} s, peak {r['peak_mb']:6.0f} MB, {r['iterations']} iterations")
        last = g["rows"][-1]
        print(f"  exponents 1x -> 4x: time {last['seconds_exponent']:.2f}, memory {last['peak_mb_exponent']:.2f}")
    res["wall_s"] = time.perf_counter() - t
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
