"""Time and peak memory of ``gtrac-id decode`` on hostile logs, against normal decodes in
the same run (issue 18, section 4: work bounded by the input's information).

    python benchmarks/hostile.py [--repeats 3] [--workdir DIR]

Makes the files of tests/hostile_logs.py in ``--workdir`` (a temporary folder by
default): a plain candump with a 1 GiB line (sparse: no disk used), an endless line of
256 MiB, a gzipped candump of one 1 GiB line of '0', a gzip bomb of valid lines, a BLF
container inflating to 2 GiB, BLF containers past the whole file's ratio, and a grid of
4 million rows (``--rate 10000`` over 400 s).  Each decode runs as a fresh process
(``python cli.py decode``), best of ``--repeats`` for the time, their median for the peak
resident memory (the process's or its writer's, ``getrusage(RUSAGE_CHILDREN).ru_maxrss``).  The table gives
each case's file size (apparent and on disk), figures and their ratios to the normal
decode of its kind (a small candump, a small BLF, a 10,000-row grid), and the line the
decode printed.  Times depend on the machine's load.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

import hostile_logs as hl  # noqa: E402

GOOD = 1000


def _three_frames(path: Path, span_s: int) -> Path:
    path.write_bytes(hl.CANDUMP_LINE % (1700000000, 0) + hl.CANDUMP_LINE % (1700000000, 10000)
                     + hl.CANDUMP_LINE % (1700000000 + span_s, 0))
    return path


def cases(d: Path) -> list[tuple[str, str, Path, tuple[str, ...]]]:
    """(name, baseline name, log, extra decode options) of every case, the files made in ``d``."""
    good_log = hl.good_log(d / "good.log", GOOD)
    good_blf = hl.good_log(d / "good.blf", GOOD)
    rate = ("--rate", "10000")
    return [
        ("candump, 1000 frames", "", good_log, ()),
        ("BLF, 1000 frames", "", good_blf, ()),
        ("grid of 10,000 rows", "", _three_frames(d / "short.log", 1), rate),
        ("1 GiB line (plain)", "candump, 1000 frames",
         hl.sparse_text(d / "giant.log", hl.good_candump(GOOD), 1 << 30, b"\n" + hl.good_candump(GOOD, 1700001000)), ()),
        ("endless line, 256 MiB", "candump, 1000 frames",
         hl.sparse_text(d / "endless.log", hl.good_candump(GOOD), 256 << 20, b"x"), ()),
        ("gzip, 1 GiB line", "candump, 1000 frames", hl.gzip_long_line(d / "line.log.gz", 1 << 30, GOOD), ()),
        ("gzip bomb, valid lines", "candump, 1000 frames", hl.gzip_bomb(d / "bomb.log.gz", 1 << 30, GOOD), ()),
        ("BLF container of 2 GiB", "BLF, 1000 frames", hl.blf_container_bomb(d / "bomb.blf", good_blf, 2 << 30), ()),
        ("BLF ratio bomb", "BLF, 1000 frames", hl.blf_ratio_bomb(d / "ratio.blf", good_blf, 16, 15 << 20), ()),
        ("grid of 4M rows", "grid of 10,000 rows", _three_frames(d / "long.log", 400), rate),
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="runs per case (best time, median peak memory)")
    ap.add_argument("--workdir", type=Path, help="where to make the files (default: a temporary folder)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        d = args.workdir or Path(tmp)
        d.mkdir(parents=True, exist_ok=True)
        rows = {}
        print(f"{'case':<26}{'size MB':>9}{'disk MB':>9}{'time s':>9}{'peak MiB':>10}{'x time':>8}{'x peak':>8}  outcome")
        for name, base, log, extra in cases(d):
            runs = [hl.run_measured("decode", str(log), "-q", "-o", str(d / "out.parquet"), *extra, report=d / "report")
                    for _ in range(max(1, args.repeats))]
            seconds = min(r.seconds for r in runs)
            peak = sorted(r.peak_mib for r in runs)[len(runs) // 2]
            rows[name] = (seconds, peak)
            ratios = f"{seconds / rows[base][0]:>8.1f}{peak / rows[base][1]:>8.2f}" if base else f"{'':>8}{'':>8}"
            outcome = runs[0].stderr.strip().split(": ", 2)[-1][:60] or f"exit {runs[0].status}"
            st = log.stat()
            print(f"{name:<26}{st.st_size / 1e6:>9.2f}{st.st_blocks * 512 / 1e6:>9.2f}{seconds:>9.2f}{peak:>10.1f}{ratios}  {outcome}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
