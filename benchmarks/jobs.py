"""Many logs on every core: ``gtrac-id decode DIR -o OUT --jobs N`` for N = 1, 2 and the default.

    python benchmarks/jobs.py            # the four folders below, best of 3
    python benchmarks/jobs.py --quick    # smaller folders, best of 2

Folders (candump logs of the synthetic bus, 380 frames/s, each log shifted in time so
that no two have the same bytes), made once under ``--workdir``:

* ``many``: 24 logs of 3 min (1.6 M frames in all), the issue's folder;
* ``tiny``: 60 logs of 20 s (where a pool's start-up weighs most);
* ``huge``: one log of 1.5 M frames (one log: no pool, the writer process beside it);
* ``mixed``: one log of 1 M frames and 12 of 3 min (the big log must not hold the rest up).

Each command is a fresh process, as a user runs it, timed from start to exit, best of
``--repeats`` alternating runs (N=1, N=2, default, N=1, ...), so that a change of the
machine's load falls on every N alike.  The outputs of every N must be the same bytes as
those of ``--jobs 1`` (checked by SHA-256 of each file).  Results go to
``<workdir>/jobs_results.json`` with the machine's load at the start and the end.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))

from scale import FRAMES_PER_S, gtrac_cmd, make_fleet, make_long  # noqa: E402  (benchmarks/scale.py)

CHILD_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def make_folders(work: Path, quick: bool) -> dict[str, Path]:
    """The benchmark's folders (made once)."""
    scale = 0.25 if quick else 1.0
    folders = {}
    many = work / ("many_q" if quick else "many")
    make_fleet(many, 24 if not quick else 8, 180.0)
    folders["many"] = many
    tiny = work / ("tiny_q" if quick else "tiny")
    make_fleet(tiny, 60 if not quick else 20, 20.0)
    folders["tiny"] = tiny
    huge = work / ("huge_q" if quick else "huge")
    make_long(huge, int(1_500_000 * scale))
    folders["huge"] = huge
    mixed = work / ("mixed_q" if quick else "mixed")
    make_fleet(mixed, 12 if not quick else 4, 180.0)
    make_long(mixed, int(1_000_000 * scale))
    folders["mixed"] = mixed
    return folders


def digests(out: Path) -> dict[str, str]:
    return {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(out.rglob("*")) if p.is_file()}


def run_decode(folder: Path, out: Path, jobs: int | None) -> float:
    if out.exists():
        shutil.rmtree(out)
    cmd = gtrac_cmd("decode", str(folder), "-o", str(out), "-q")
    if jobs is not None:
        cmd += ["--jobs", str(jobs)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=CHILD_ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"command failed ({proc.returncode}): {' '.join(cmd)}\n{proc.stderr.decode()[-2000:]}")
    return wall


def load() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--workdir", type=Path, default=None, help="where the folders are made (default: a temp dir)")
    ap.add_argument("--folders", default="many,tiny,huge,mixed", help="comma-separated subset")
    args = ap.parse_args()
    repeats = args.repeats or (2 if args.quick else 3)
    work = args.workdir or Path(tempfile.gettempdir()) / "gtrac_bench_jobs"
    work.mkdir(parents=True, exist_ok=True)
    from gtrac_id.fleet.runner import default_jobs

    cores = default_jobs()
    settings: list[tuple[str, int | None]] = [("--jobs 1", 1), ("--jobs 2", 2), (f"default ({cores})", None)]
    folders = {k: v for k, v in make_folders(work, args.quick).items() if k in args.folders.split(",")}
    start_load = load()
    print(f"{cores} cores; load {start_load}; best of {repeats}; folders under {work}", flush=True)
    results = []
    for name, folder in folders.items():
        logs = sorted(p for p in folder.iterdir() if p.suffix == ".log")
        nbytes = sum(p.stat().st_size for p in logs)
        frames = sum(int(p.stat().st_size / 40) for p in logs)  # ~40 bytes a candump line; for the label only
        walls: dict[str, list[float]] = {label: [] for label, _ in settings}
        ref = None
        same = True
        for _ in range(repeats):
            for label, jobs in settings:
                out = work / f"out_{name}"
                walls[label].append(run_decode(folder, out, jobs))
                d = digests(out)
                if ref is None:
                    ref = d
                elif d != ref:
                    same = False
        best = {label: min(w) for label, w in walls.items()}
        base = best["--jobs 1"]
        row = {"folder": name, "logs": len(logs), "mbytes": nbytes / 1e6, "approx_frames": frames,
               "best_s": best, "runs_s": walls, "speedup_vs_jobs1": {k: base / v for k, v in best.items()},
               "outputs_identical": same}
        results.append(row)
        cells = "  ".join(f"{label} {best[label]:6.2f} s ({base / best[label]:4.2f}x)" for label, _ in settings)
        print(f"{name:<6} {len(logs):>3} logs {nbytes / 1e6:7.1f} MB  {cells}  identical={same}", flush=True)
    doc = {"cores": cores, "load_start": start_load, "load_end": load(), "repeats": repeats,
           "frames_per_s_of_bus": FRAMES_PER_S, "results": results}
    (work / "jobs_results.json").write_text(json.dumps(doc, indent=2) + "\n")
    print(f"load at the end {doc['load_end']}; results in {work / 'jobs_results.json'}")
    if not all(r["outputs_identical"] for r in results):
        raise SystemExit("outputs differ between --jobs settings")


if __name__ == "__main__":
    main()
