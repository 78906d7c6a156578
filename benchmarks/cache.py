"""The decode cache: a warm ``decode --cache`` run against the cold one on the same logs.

    python benchmarks/cache.py                 # 24 logs of 3 min (1.6 M frames), best of 3
    python benchmarks/cache.py --logs 4 --duration 30 --repeats 2   # a quick look

Each figure is a fresh ``gtrac-id`` process, as a user runs it, the best of ``--repeats``:

* **cold**: ``gtrac-id decode DIR -o OUT --cache CDIR -q`` into an empty cache folder
  (decodes every log and fills the cache);
* **warm**: the same command again, a new OUT each time, on the filled cache;
* **no cache**: the same command without ``--cache`` (the outputs' reference);
* **floor**: ``gtrac-id decode --help`` (Python's start-up and the command line's
  imports) and ``python -c pass``: what no cache can save;
* **the fit's reading** of ``logs/real`` (``load_experiments``, ``fit --cache``) without
  the cache, cold and warm, each in a fresh process, with a digest of the experiments.

Every output file of a cold, a warm and a no-cache run must be the same, byte for byte.

Then where the warm run's time goes: one warm run in this benchmark's child process with
``--jobs 1`` (so one process does all the work) under cProfile, the cumulative seconds of
the cache's steps (the key: the logs' content check and the code and DBC fingerprints;
the look-up of an entry; the copy of the cached table to the output), the imports and
the rest, beside the whole process's wall time.  Results go to
``<workdir>/cache_results.json`` with the machine's load at the start and end.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(HERE))

from scale import CHILD_ENV, gtrac_cmd, make_fleet  # benchmarks/ is not a package


def run_timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=CHILD_ENV, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"command failed ({proc.returncode}): {' '.join(cmd)}\n{proc.stderr.decode()[-2000:]}")
    return wall


def same_outputs(a: Path, b: Path) -> bool:
    """Whether two output folders hold the same files, byte for byte."""
    names_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    names_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    return bool(names_a) and names_a == names_b and all(
        filecmp.cmp(a / n, b / n, shallow=False) for n in names_a)


# -- the warm run's time split (in a child process: --profile-warm) --------------------

_STEPS = {
    "key: logs' content check": ("gtrac_id/fleet/cache_keys.py", ("content_hash", "remembered")),
    "key: code fingerprint": ("gtrac_id/fleet/cache_keys.py", ("code_fingerprint",)),
    "key: DBC fingerprint": ("gtrac_id/fleet/cache_keys.py", ("dbc_fingerprint",)),
    "look-up: entry check": ("gtrac_id/fleet/cache_keys.py", ("readable_parquet", "read_summary")),
    "output: cached table to OUT": ("gtrac_id/fleet/cache_keys.py", ("copy_table",)),
    "  of which fsync (outputs' durability)": ("~", ("<built-in method posix.fsync>",)),
    "runner + tasks (all the per-log work)": ("gtrac_id/fleet/runner.py", ("map",)),
}


def profile_warm(argv: list[str]) -> None:
    """Run ``gtrac-id decode ARGV`` in this process under cProfile; print the split as JSON."""
    import cProfile
    import pstats

    t0 = time.perf_counter()
    prof = cProfile.Profile()
    prof.enable()
    from gtrac_id.cli import (
        main as cli_main,  # the imports count: they are part of every run
    )

    t_imported = time.perf_counter()
    try:
        rc = cli_main(["decode", *argv])
    except SystemExit as exc:
        rc = exc.code
    prof.disable()
    total = time.perf_counter() - t0
    stats = pstats.Stats(prof).stats
    split = {"imports of gtrac_id.cli (before the command)": t_imported - t0}
    for label, (file, funcs) in _STEPS.items():
        cum = 0.0
        for (fname, _line, func), (_cc, _nc, _tt, ct, _callers) in stats.items():
            if (fname == file or fname.replace(os.sep, "/").endswith(file)) and func in funcs:
                cum = max(cum, ct) if label.startswith("runner") else cum + ct
        split[label] = cum
    heavy = sorted(m for m in ("numpy", "pyarrow") if m in sys.modules)  # what a warm run should not import
    print(json.dumps({"rc": rc, "in_process_s": total, "split_s": split, "imported": heavy}))


def time_split(logs_dir: Path, out: Path, cache_dir: Path) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--profile-warm", "--",
           str(logs_dir), "-o", str(out), "--cache", str(cache_dir), "--jobs", "1", "-q"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=CHILD_ENV, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"profiled run failed:\n{proc.stderr[-2000:]}")
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    res["process_wall_s"] = wall  # includes the interpreter's own start and cProfile's overhead
    return res


#: The fit's reading of the sample logs in a child process (``load_experiments``, --jobs 1,
#: with the cache folder of argv[2] if given); prints a digest of the experiments.
FIT_READ = """
import hashlib, sys
from pathlib import Path
from gtrac_id.fleet.runner import Runner
from gtrac_id.ident.fitting import load_experiments
logs = sorted(p for p in Path(sys.argv[1]).iterdir() if p.suffix != ".json")
cache = Path(sys.argv[2]) if len(sys.argv) > 2 else None
h = hashlib.sha256()
for e in load_experiments(logs, runner=Runner(jobs=1, progress=False, cache=cache)):
    h.update(e.t_grid.tobytes() + e.u.tobytes())
    for name, c in e.channels.items():
        h.update(name.encode() + c.t.tobytes() + c.y.tobytes())
print(h.hexdigest())
"""


def fit_reading(work: Path, repeats: int) -> dict:
    """The fit's reading of logs/real: without the cache, into an empty cache (cold) and
    from the filled one (warm), each the best of ``repeats`` fresh processes; whether the
    three give the same experiments."""
    logs = REPO / "logs" / "real"
    cache = work / "fit_cache"
    times: dict[str, list[float]] = {"no_cache": [], "cold": [], "warm": []}
    digests = set()

    def child(*extra: str) -> float:
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", FIT_READ, str(logs), *extra], capture_output=True, text=True,
                              env=CHILD_ENV, check=True)
        digests.add(proc.stdout.strip())
        return time.perf_counter() - t0

    for _ in range(repeats):
        times["no_cache"].append(child())
        shutil.rmtree(cache, ignore_errors=True)
        times["cold"].append(child(str(cache)))
        times["warm"].append(child(str(cache)))
    best = {k: min(v) for k, v in times.items()}
    return {**{f"{k}_s": v for k, v in best.items()}, "ratio_cold_over_warm": best["cold"] / best["warm"],
            "identical": len(digests) == 1}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--logs", type=int, default=24)
    ap.add_argument("--duration", type=float, default=180.0, help="seconds of bus per log")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workdir", type=Path, default=HERE / "out" / "cache")
    if sys.argv[1:2] == ["--profile-warm"]:  # the child of time_split
        profile_warm(sys.argv[3:])
        return
    args = ap.parse_args()
    work = args.workdir
    work.mkdir(parents=True, exist_ok=True)
    logs_dir = work / f"logs_{args.logs}x{args.duration:g}s"
    logs = make_fleet(logs_dir, args.logs, args.duration)
    size = sum(p.stat().st_size for p in logs)
    load0 = os.getloadavg()[0]
    print(f"{len(logs)} logs of {args.duration:g} s, {size / 1e6:.0f} MB of candump text, best of {args.repeats}")

    def decode(out: Path, cache: Path | None, *extra: str) -> list[str]:
        cmd = gtrac_cmd("decode", str(logs_dir), "-o", str(out), "-q", *extra)
        return cmd + (["--cache", str(cache)] if cache is not None else [])

    def fresh(path: Path) -> Path:
        shutil.rmtree(path, ignore_errors=True)
        return path

    run_timed(decode(fresh(work / "out_nocache"), None))  # warm-up: page cache, bytecode
    floors: dict[str, list[float]] = {"help": [], "python": [], "imports": []}
    floor_cmds = {"help": gtrac_cmd("decode", "--help"), "python": [sys.executable, "-c", "pass"],
                  "imports": [sys.executable, "-c", "import gtrac_id.cli, gtrac_id.fleet.tasks, gtrac_id.fleet.cache"]}

    def floor_round() -> None:  # interleaved with the runs: a busy machine slows them alike
        for name, cmd in floor_cmds.items():
            floors[name].append(run_timed(cmd))

    nocache, cold, warm, warm_j1 = [], [], [], []
    cache_dir = work / "cache"
    for i in range(args.repeats):
        nocache.append(run_timed(decode(fresh(work / "out_nocache"), None)))
        cold.append(run_timed(decode(fresh(work / "out_cold"), fresh(cache_dir))))
    for i in range(args.repeats):
        warm.append(run_timed(decode(fresh(work / "out_warm"), cache_dir)))
        warm_j1.append(run_timed(decode(fresh(work / "out_warm_j1"), cache_dir, "--jobs", "1")))
        floor_round()
    floor_help, floor_python, floor_imports = min(floors["help"]), min(floors["python"]), min(floors["imports"])
    identical = all(same_outputs(work / "out_nocache", work / d) for d in ("out_cold", "out_warm", "out_warm_j1"))
    split = time_split(logs_dir, fresh(work / "out_profiled"), cache_dir)
    identical = identical and same_outputs(work / "out_nocache", work / "out_profiled")
    res = {
        "logs": len(logs), "duration_s": args.duration, "bytes": size, "repeats": args.repeats,
        "no_cache_s": min(nocache), "cold_s": min(cold), "warm_s": min(warm), "warm_jobs1_s": min(warm_j1),
        "ratio_cold_over_warm": min(cold) / min(warm),
        "ratio_cold_over_warm_jobs1": min(cold) / min(warm_j1),
        "floor_decode_help_s": floor_help, "floor_python_s": floor_python, "floor_imports_s": floor_imports,
        "outputs_identical": identical, "warm_split": split,
        "load_average": [load0, os.getloadavg()[0]],
        "command": "python benchmarks/cache.py " + " ".join(sys.argv[1:]),
    }
    print(f"no cache {res['no_cache_s']:.2f} s, cold {res['cold_s']:.2f} s, warm {res['warm_s']:.3f} s "
          f"(--jobs 1: {res['warm_jobs1_s']:.3f} s): cold/warm {res['ratio_cold_over_warm']:.1f}x "
          f"(--jobs 1: {res['ratio_cold_over_warm_jobs1']:.1f}x)")
    print(f"floor: 'python -c pass' {floor_python:.3f} s, 'gtrac-id decode --help' {floor_help:.3f} s, "
          f"importing the decode path (numpy, pyarrow) {floor_imports:.3f} s, which the warm run "
          f"{'imports: ' + ', '.join(split['imported']) if split['imported'] else 'does not import'}")
    print(f"outputs identical (no cache, cold, warm, byte for byte): {identical}")
    print(f"warm run split (--jobs 1, in one process under cProfile, {split['in_process_s']:.3f} s in Python, "
          f"{split['process_wall_s']:.3f} s wall):")
    for label, s in split["split_s"].items():
        print(f"  {label:<44} {s:7.3f} s")
    fit = res["fit_reading"] = fit_reading(work, args.repeats)
    print(f"the fit's reading of logs/real (--jobs 1): no cache {fit['no_cache_s']:.2f} s, cold {fit['cold_s']:.2f} s, "
          f"warm {fit['warm_s']:.2f} s: cold/warm {fit['ratio_cold_over_warm']:.1f}x; the same experiments: "
          f"{fit['identical']}")
    identical = identical and fit["identical"]
    print(f"load average {load0:.2f} -> {os.getloadavg()[0]:.2f}")
    (work / "cache_results.json").write_text(json.dumps(res, indent=2))
    if not identical:
        raise SystemExit("outputs differ")


if __name__ == "__main__":
    main()
