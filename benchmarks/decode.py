"""Decode speed and memory against python-can + cantools, measured in the same run.

    python benchmarks/decode.py [--frames 1000000] [--repeats 3] [--memory] [--numpy] [--workdir DIR]

1. Makes a candump log of ``--frames`` frames of the G-trac bus (every message of
   the bus (can/encode.BUS_SCHEDULE) at its period, EC1 by BAM, 129029 as fast packets, address claims)
   with the project's own encoder, and the same frames as BLF (python-can's writer).
2. Baseline: ``benchmarks/baseline_decode.py`` (python-can ``LogReader`` plus cantools
   ``decode_message`` of every frame whose PGN is in the DBC) in a virtual environment
   with only python-can and cantools, made here on first use.
3. The project: ``gtrac-id decode BIG --rate native -o OUT.parquet``, the whole process,
   with the compiled kernels when they are built (``gtrac_id.kernels.HAVE_EXTENSION``);
   ``--numpy`` also times it with ``GTRAC_ID_NO_EXTENSION=1`` (the numpy kernels).

Each is run as a fresh process, alternating, best of ``--repeats``; the ratio is
printed.  ``--memory`` also decodes a log four times as long and compares peak RSS.
The figures depend on the machine's load: take them on a quiet machine (``uptime``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
DBC = REPO / "dbc" / "gtrac_isobus.dbc"


# Children run as a user's shell would run them: with bytecode caching (some sandboxes
# set PYTHONDONTWRITEBYTECODE, which makes every start compile the sources again).
CHILD_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def run_timed(cmd: list[str], env: dict | None = None) -> tuple[float, int, str]:
    """Run a command; return (wall seconds, peak RSS in kB, stdout)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env or CHILD_ENV)
    out = proc.stdout.read()
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"command failed ({proc.returncode}): {' '.join(cmd)}\n{err.decode()[-2000:]}")
    return wall, int(usage.ru_maxrss), out.decode()


_RSS_PROBE = """
import ctypes, os, resource, subprocess, sys
# A subreaper: processes the command leaves behind (the decode's writer process, which
# the decode does not wait for once the file is closed) come back to this launcher, which
# waits for every one of them, so that their peak RSS is counted too.
if sys.platform.startswith("linux"):
    ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)  # PR_SET_CHILD_SUBREAPER
r = subprocess.run(sys.argv[1:])
while True:
    try:
        os.wait()
    except ChildProcessError:
        break
print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
sys.exit(r.returncode)
"""


def peak_rss_mb(cmd: list[str]) -> float:
    """Peak RSS of a command and every process it starts, MB (the largest of them),
    measured by a small launcher process.

    A child forked from this (large) benchmark process would report this process's pages
    as its own until it execs; the launcher is small, so its child's figure is honest.
    """
    out = subprocess.run(
        [sys.executable, "-c", _RSS_PROBE, *cmd], capture_output=True, text=True, check=True, env=CHILD_ENV
    )
    return int(out.stdout.strip().splitlines()[-1]) / 1024.0


def make_logs(workdir: Path, frames: int) -> tuple[Path, Path]:
    """The benchmark's candump and BLF logs of about ``frames`` frames."""
    sys.path.insert(0, str(REPO))
    from gtrac_id.can.dbc import load_database
    from gtrac_id.can.frames import FrameChunk
    from gtrac_id.can.io import write_log
    from gtrac_id.sim.synthetic import SyntheticDrive, synthetic_bus

    log = workdir / f"bus_{frames}.log"
    blf = workdir / f"bus_{frames}.blf"
    if log.exists() and blf.exists():
        return log, blf
    db = load_database()
    # ~380 frames per second on this bus.
    chunk, _ = synthetic_bus(db, SyntheticDrive(duration_s=frames / 380.0 * 1.02))
    n = min(frames, len(chunk))
    cut = FrameChunk(
        timestamp_s=chunk.timestamp_s[:n], can_id=chunk.can_id[:n], flags=chunk.flags[:n],
        dlc=chunk.dlc[:n], data=chunk.data[:n], channel=chunk.channel[:n], channels=chunk.channels, records=n,
    )
    write_log(log, [cut])
    write_log(blf, [cut])
    return log, blf


def baseline_python(workdir: Path) -> Path:
    """A venv with only python-can and cantools (made once)."""
    venv = workdir / "baseline-venv"
    py = venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    if not py.exists():
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        subprocess.run([str(py), "-m", "pip", "install", "-q", "python-can", "cantools"], check=True)
    return py


def project_cmd(log: Path, out: Path) -> list[str]:
    exe = shutil.which("gtrac-id") or ""
    if exe:
        return [exe, "decode", str(log), "--rate", "native", "-o", str(out), "-q"]
    return [sys.executable, str(REPO / "cli.py"), "decode", str(log), "--rate", "native", "-o", str(out), "-q"]


NUMPY_ENV = dict(CHILD_ENV, GTRAC_ID_NO_EXTENSION="1")


def extension_built() -> bool:
    """Whether the project's compiled kernels are built (as the decode process sees it)."""
    out = subprocess.run([sys.executable, "-c", "import gtrac_id.kernels as k; print(k.HAVE_EXTENSION)"],
                         capture_output=True, text=True, env=CHILD_ENV, cwd=str(REPO))
    return out.stdout.strip() == "True"


def compare(label: str, log: Path, base_py: Path, workdir: Path, repeats: int, numpy_too: bool = False) -> dict:
    out = workdir / f"{log.stem}_{log.suffix[1:]}.parquet"
    base_cmd = [str(base_py), str(HERE / "baseline_decode.py"), str(log), str(DBC)]
    proj = project_cmd(log, out)
    base_t, proj_t, numpy_t = [], [], []
    base_info = None
    run_timed(proj)  # warm-up: page cache, bytecode cache, DBC cache
    run_timed(base_cmd)
    for _ in range(repeats):
        t, _, o = run_timed(base_cmd)
        base_t.append(t)
        base_info = json.loads(o)
        t, _, _ = run_timed(proj)
        proj_t.append(t)
        if numpy_too:
            t, _, _ = run_timed(proj, NUMPY_ENV)
            numpy_t.append(t)
    import pyarrow.parquet as pq

    rows = pq.ParquetFile(out).metadata.num_rows
    res = {
        "log": label,
        "frames": base_info["frames"],
        "baseline_s": min(base_t),
        "project_s": min(proj_t),
        "ratio": min(base_t) / min(proj_t),
        "output_rows": rows,
        "baseline_decoded": base_info["decoded"],
        "load_average": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }
    print(f"{label}: baseline {res['baseline_s']:.2f} s, gtrac-id {res['project_s']:.3f} s -> {res['ratio']:.1f}x "
          f"({res['frames']} frames, {rows} rows)")
    if numpy_t:
        res["project_numpy_kernels_s"] = min(numpy_t)
        print(f"{label}: gtrac-id with the numpy kernels {min(numpy_t):.3f} s -> {min(base_t) / min(numpy_t):.1f}x")
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--memory", action="store_true", help="also compare peak RSS of 1x and 4x the frames")
    ap.add_argument("--numpy", action="store_true", help="also time the project with GTRAC_ID_NO_EXTENSION=1")
    ap.add_argument("--workdir", type=Path, default=HERE / "out")
    args = ap.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    log, blf = make_logs(args.workdir, args.frames)
    base_py = baseline_python(args.workdir)
    built = extension_built()
    print(f"compiled kernels: {'built' if built else 'NOT built (numpy kernels)'}")
    results = [compare("candump", log, base_py, args.workdir, args.repeats, args.numpy),
               compare("blf", blf, base_py, args.workdir, args.repeats, args.numpy)]
    for r in results:
        r["extension"] = built
    if args.memory:
        log4, _ = make_logs(args.workdir, 4 * args.frames)
        rss = {}
        for name, path in (("1x", log), ("4x", log4)):
            rss[name] = peak_rss_mb(project_cmd(path, args.workdir / f"mem_{name}.parquet"))
        print(f"peak RSS: {rss['1x']:.0f} MB for {args.frames} frames, {rss['4x']:.0f} MB for {4 * args.frames} "
              f"(ratio {rss['4x'] / rss['1x']:.2f}; goal <= 1.5x + 50 MB)")
        results.append({"peak_rss_mb": rss})
    (args.workdir / "decode_results.json").write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
