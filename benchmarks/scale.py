"""Scale: decode and metrics over many logs and one long log, throughput and peak memory.

    python benchmarks/scale.py            # 1, 10, 100 logs of 3 min, a 5 M-frame log, Dask 1 and 2 workers
    python benchmarks/scale.py --quick    # 1 and 4 logs of 30 s, a 300 k-frame log: a minute or two

Steps, each a fresh ``gtrac-id`` process (as a user runs it), timed, with the peak RSS of
its whole process tree (the sum over the command and its workers, sampled every 20 ms
with psutil) and of its largest single process:

1. ``decode DIR -o OUT`` over N short logs, with ``--jobs 1`` and ``--jobs <cores>``;
2. ``metrics DIR --json OUT`` over the same logs, both ways;
3. ``decode --cache`` twice over the largest folder: a cold run that fills the cache and a
   warm one that reads it;
4. one long log (the issue's hour of bus: 5 M frames; this synthetic bus sends 380
   frames/s, so that is 3.7 h of it): decode and metrics, to show memory flat in length;
5. the per-log decode and metrics on Dask, a LocalCluster of 1 and 2 worker processes
   started before the clock runs (so the figure is the work and Dask's per-task
   overhead, not the cluster's start), beside the same work in this process and on a
   pool of 2 processes (its forkserver started before, its workers forked within the
   figure); peak RSS of this process and all its children; the metrics on Dask must
   equal the local ones;
6. the cost of the parquet ``time`` column: the long log decoded by the CLI as it is, and
   with ``gtrac_id.decoding.rows.parquet_table`` replaced by a pass-through (no ``time``, no
   metadata), best of three alternating runs.

Throughput is the logs' bytes (candump text) and frames per wall second.  On a 2-core
machine Dask with 2 workers shows its overhead more than any scaling: each task is one
whole log, so the overhead per log is a few milliseconds against a decode of tenths of
seconds.  Results go to ``<workdir>/scale_results.json``, with the machine's load
(``uptime``) at the start and the end: on a shared machine every figure is a lower bound.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))

CHILD_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
FRAMES_PER_S = 380.0  # the synthetic bus


def gtrac_cmd(*args: str) -> list[str]:
    exe = shutil.which("gtrac-id")
    return [exe, *args] if exe else [sys.executable, str(REPO / "cli.py"), *args]


def run_measured(cmd: list[str]) -> dict:
    """Run a command; wall seconds, and peak RSS (MB) of its process tree and largest process."""
    import psutil

    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=CHILD_ENV)
    peak = {"tree": 0, "single": 0}
    stop = threading.Event()

    def sample() -> None:
        try:
            root = psutil.Process(proc.pid)
        except psutil.NoSuchProcess:
            return
        while not stop.is_set():
            try:
                procs = [root, *root.children(recursive=True)]
                rss = []
                for p in procs:
                    try:
                        rss.append(p.memory_info().rss)
                    except psutil.Error:
                        pass
                peak["tree"] = max(peak["tree"], sum(rss))
                peak["single"] = max(peak["single"], max(rss, default=0))
            except psutil.Error:
                pass
            stop.wait(0.02)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    err = proc.stderr.read()
    proc.wait()
    wall = time.perf_counter() - t0
    stop.set()
    th.join()
    if proc.returncode != 0:
        raise SystemExit(f"command failed ({proc.returncode}): {' '.join(cmd)}\n{err.decode()[-2000:]}")
    return {"wall_s": wall, "peak_rss_tree_mb": peak["tree"] / 2**20, "peak_rss_single_mb": peak["single"] / 2**20}


def make_fleet(folder: Path, n_logs: int, duration_s: float) -> list[Path]:
    """``n_logs`` candump logs of one synthetic drive, each shifted in time (different bytes)."""
    from gtrac_id.can.dbc import load_database
    from gtrac_id.can.frames import FrameChunk
    from gtrac_id.can.io import write_log
    from gtrac_id.sim.synthetic import SyntheticDrive, synthetic_bus

    folder.mkdir(parents=True, exist_ok=True)
    logs = [folder / f"run_{i:03d}.log" for i in range(n_logs)]
    if all(p.exists() for p in logs):
        return logs
    chunk, _ = synthetic_bus(load_database(), SyntheticDrive(duration_s=duration_s))
    for i, p in enumerate(logs):
        shifted = FrameChunk(timestamp_s=chunk.timestamp_s + i * (duration_s + 60.0), can_id=chunk.can_id,
                             flags=chunk.flags, dlc=chunk.dlc, data=chunk.data, channel=chunk.channel,
                             channels=chunk.channels, records=len(chunk))
        write_log(p, [shifted])
    return logs


def make_long(folder: Path, frames: int) -> Path:
    from gtrac_id.can.dbc import load_database
    from gtrac_id.can.io import write_log
    from gtrac_id.sim.synthetic import SyntheticDrive, synthetic_bus

    folder.mkdir(parents=True, exist_ok=True)
    log = folder / f"long_{frames}.log"
    if not log.exists():
        chunk, _ = synthetic_bus(load_database(), SyntheticDrive(duration_s=frames / FRAMES_PER_S))
        write_log(log, [chunk])
    return log


def _frames(summary_json: Path) -> int:
    doc = json.loads(summary_json.read_text())
    return int(doc["frames"])


def _row(step: str, logs: int, nbytes: int, frames: int | None, m: dict) -> dict:
    r = {"step": step, "logs": logs, "mbytes": nbytes / 1e6, "frames": frames, **m,
         "mb_per_s": nbytes / 1e6 / m["wall_s"], "frames_per_s": None if frames is None else frames / m["wall_s"]}
    fps = "" if frames is None else f"{r['frames_per_s'] / 1e6:6.2f} Mframes/s"
    print(f"{step:<34} {logs:>4} logs {r['mbytes']:8.1f} MB {m['wall_s']:8.2f} s {r['mb_per_s']:7.1f} MB/s {fps:>17}  "
          f"peak RSS {m['peak_rss_tree_mb']:7.0f} MB tree, {m['peak_rss_single_mb']:5.0f} MB largest", flush=True)
    return r


def bench_fleets(work: Path, counts: list[int], duration_s: float, cores: int) -> list[dict]:
    rows = []
    for n in counts:
        logs = make_fleet(work / f"fleet_{n}", n, duration_s)
        folder = logs[0].parent
        nbytes = sum(p.stat().st_size for p in logs)
        for jobs in sorted({1, cores}):
            out = work / "out" / f"dec_{n}_{jobs}"
            shutil.rmtree(out, ignore_errors=True)
            sj = work / "out" / f"dec_{n}_{jobs}.json"
            m = run_measured(gtrac_cmd("decode", str(folder), "-o", str(out), "-q", "--jobs", str(jobs),
                                       "--summary-json", str(sj)))
            frames = _frames(sj)
            rows.append(_row(f"decode --jobs {jobs}", n, nbytes, frames, m))
            m = run_measured(gtrac_cmd("metrics", str(folder), "--json", str(work / "out" / f"met_{n}_{jobs}.json"),
                                       "--no-manifest", "--jobs", str(jobs)))
            rows.append(_row(f"metrics --jobs {jobs}", n, nbytes, frames, m))
    n = max(counts)
    folder = work / f"fleet_{n}"
    nbytes = sum(p.stat().st_size for p in folder.glob("*.log"))
    cache = work / "out" / "cache"
    shutil.rmtree(cache, ignore_errors=True)
    for label in ("cold", "warm"):
        out = work / "out" / f"cache_{label}"
        shutil.rmtree(out, ignore_errors=True)
        m = run_measured(gtrac_cmd("decode", str(folder), "-o", str(out), "-q", "--jobs", str(cores),
                                   "--cache", str(cache)))
        rows.append(_row(f"decode --cache ({label})", n, nbytes, None, m))
    for label in ("cold", "warm"):
        m = run_measured(gtrac_cmd("metrics", str(folder), "--json", str(work / "out" / f"cmet_{label}.json"),
                                   "--no-manifest", "--jobs", str(cores), "--cache", str(cache)))
        rows.append(_row(f"metrics --cache ({label})", n, nbytes, None, m))
    return rows


def bench_long(work: Path, frames: int) -> list[dict]:
    log = make_long(work / "long", frames)
    nbytes = log.stat().st_size
    sj = work / "out" / "long.json"
    m = run_measured(gtrac_cmd("decode", str(log), "-o", str(work / "out" / "long.parquet"), "-q",
                               "--summary-json", str(sj)))
    n = json.loads(sj.read_text())["frames"]
    rows = [_row(f"decode, one log of {n / 1e6:.1f} M frames", 1, nbytes, n, m)]
    m = run_measured(gtrac_cmd("metrics", str(log), "--json", str(work / "out" / "long_m.json"), "--no-manifest"))
    rows.append(_row("metrics, the same log", 1, nbytes, n, m))
    return rows


_NO_TIME = ("import sys, gtrac_id.decoding.rows as r; "
            "r.parquet_table = lambda table, epoch: table; "  # decode's parquet before the time column
            "from gtrac_id.cli import main; sys.exit(main(sys.argv[1:]))")


def bench_time_column(work: Path, frames: int, repeats: int = 3) -> list[dict]:
    """The whole decode process with and without the ``time`` column, alternating."""
    log = make_long(work / "long", frames)
    nbytes = log.stat().st_size
    with_t, without_t = [], []
    for _ in range(repeats):
        with_t.append(run_measured(gtrac_cmd("decode", str(log), "-o", str(work / "out" / "t1.parquet"), "-q")))
        without_t.append(run_measured([sys.executable, "-c", _NO_TIME, "decode", str(log), "-o",
                                       str(work / "out" / "t0.parquet"), "-q"]))
    best_with = min(with_t, key=lambda m: m["wall_s"])
    best_without = min(without_t, key=lambda m: m["wall_s"])
    rows = [_row("decode without the time column", 1, nbytes, frames, best_without),
            _row("decode with the time column", 1, nbytes, frames, best_with)]
    cost = best_with["wall_s"] / best_without["wall_s"] - 1.0
    size = (work / "out" / "t1.parquet").stat().st_size / (work / "out" / "t0.parquet").stat().st_size - 1.0
    print(f"time column: {100 * cost:+.1f} % decode time, {100 * size:+.1f} % output size (best of {repeats})")
    rows.append({"step": "time column cost", "relative_time": cost, "relative_size": size})
    return rows


class TreeSampler:
    """Peak RSS (MB) of this process and its children (pool workers, Dask's nannies and
    workers), sampled every 20 ms while the ``with`` block runs."""

    def __enter__(self) -> "TreeSampler":
        import psutil

        self.peak = {"tree": 0, "single": 0}
        self._stop = threading.Event()
        me = psutil.Process()

        def sample() -> None:
            while not self._stop.is_set():
                rss = []
                for p in [me, *me.children(recursive=True)]:
                    try:
                        rss.append(p.memory_info().rss)
                    except psutil.Error:
                        pass
                self.peak["tree"] = max(self.peak["tree"], sum(rss))
                self.peak["single"] = max(self.peak["single"], max(rss, default=0))
                self._stop.wait(0.02)

        self._thread = threading.Thread(target=sample, daemon=True)
        self._thread.start()
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        self.wall = time.perf_counter() - self.t0
        self._stop.set()
        self._thread.join()

    def figures(self) -> dict:
        return {"wall_s": self.wall, "peak_rss_tree_mb": self.peak["tree"] / 2**20,
                "peak_rss_single_mb": self.peak["single"] / 2**20}


def bench_dask(work: Path, folder: Path) -> list[dict]:
    """Per-log decode and metrics on a LocalCluster of 1 and 2 workers, beside the same
    work in this process (1) and on the local pool (2).  RSS: this process and all its
    children (for Dask: the scheduler thread here, the nannies and the workers)."""
    import logging
    from functools import partial

    import distributed

    from gtrac_id.fleet.tasks import decode_log, metrics_entry
    from gtrac_id.fleet.runner import map_logs

    logs = sorted(folder.glob("*.log"))
    nbytes = sum(p.stat().st_size for p in logs)
    frames = len(logs) * _frames_of(logs[0])
    metrics = partial(metrics_entry)
    rows = []
    warm = [(p, work / "out" / "warm" / f"{p.stem}.parquet") for p in logs[:2]]
    map_logs(partial(decode_log), warm, jobs=2)  # start the pool's forkserver once, as Dask's cluster is
    map_logs(metrics, [str(logs[0])], jobs=1)  # and this process's imports, as the workers' are
    for workers in (1, 2):
        out = work / "out" / f"dask_{workers}"
        items = [(p, out / f"{p.stem}.parquet") for p in logs]
        cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                           dashboard_address=":0", silence_logs=logging.ERROR)
        client = distributed.Client(cluster)
        try:
            map_logs(partial(decode_log), items[:workers], scheduler=client)  # warm the workers' imports
            map_logs(metrics, [str(p) for p in logs[:workers]], scheduler=client)
            with TreeSampler() as m:
                map_logs(partial(decode_log), items, scheduler=client)
            rows.append(_row(f"decode on Dask, {workers} worker(s)", len(logs), nbytes, frames, m.figures()))
            with TreeSampler() as m:
                dask_doc = map_logs(metrics, [str(p) for p in logs], scheduler=client)
            rows.append(_row(f"metrics on Dask, {workers} worker(s)", len(logs), nbytes, frames, m.figures()))
        finally:
            client.close()
            cluster.close()
        label = "in this process" if workers == 1 else f"on the pool, {workers} processes"
        with TreeSampler() as m:
            map_logs(partial(decode_log), items, jobs=workers)  # 1: in this process, no pool
        rows.append(_row(f"decode {label}", len(logs), nbytes, frames, m.figures()))
        with TreeSampler() as m:
            local_doc = map_logs(metrics, [str(p) for p in logs], jobs=workers)
        rows.append(_row(f"metrics {label}", len(logs), nbytes, frames, m.figures()))
        if json.dumps(local_doc) != json.dumps(dask_doc):
            raise SystemExit(f"metrics on Dask ({workers} workers) differ from the local run")
    return rows


def _frames_of(log: Path) -> int:
    """Frames of a candump log: its lines that are frames (one per line)."""
    with open(log, "rb") as f:
        return sum(1 for line in f if line.startswith(b"("))


def machine_load() -> dict:
    """The load of the machine when the benchmark ran (others' work skews every figure)."""
    try:
        text = subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        text = ""
    return {"uptime": text, "loadavg": list(os.getloadavg()), "cpus": os.cpu_count()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes: 1 and 4 logs of 30 s, a 300 k-frame log")
    ap.add_argument("--workdir", type=Path, default=HERE / "out" / "scale")
    ap.add_argument("--jobs", type=int, default=None, help="the parallel runs' --jobs (default: the cores)")
    args = ap.parse_args()
    from gtrac_id.fleet.runner import default_jobs

    cores = args.jobs or default_jobs()
    counts, duration, long_frames = ([1, 4], 30.0, 300_000) if args.quick else ([1, 10, 100], 180.0, 5_000_000)
    work = args.workdir / ("quick" if args.quick else "full")
    (work / "out").mkdir(parents=True, exist_ok=True)
    load = machine_load()
    print(f"{cores} jobs; short logs of {duration:.0f} s ({duration * FRAMES_PER_S:.0f} frames); "
          f"long log of {long_frames} frames", flush=True)
    print(f"machine: {load['cpus']} CPUs, {load['uptime']} (figures taken while others may work here)", flush=True)
    results: list[dict] = [{"step": "machine load at the start", **load}]
    results += bench_fleets(work, counts, duration, cores)
    results += bench_long(work, long_frames)
    results += bench_dask(work, work / f"fleet_{max(counts)}")
    results += bench_time_column(work, long_frames)
    results.append({"step": "machine load at the end", **machine_load()})
    print(f"machine at the end: {results[-1]['uptime']}", flush=True)
    (args.workdir / f"scale_results{'_quick' if args.quick else ''}.json").write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
