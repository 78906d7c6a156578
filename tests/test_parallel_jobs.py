"""--jobs counts processes: a pool worker's decode starts its writer process only on a
spare core, a folder too small for a pool decodes in the command's process, and the
outputs are the same bytes whichever way (benchmarks/jobs.py measures the speed)."""

from __future__ import annotations

import multiprocessing as mp
import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import gtrac_id.decoding.pipeline as pipeline  # noqa: E402
import gtrac_id.decoding.writer_process as pw  # noqa: E402
from gtrac_id.cli import main  # noqa: E402
from gtrac_id.fleet.runner import LOG_START_BYTES, POOL_START_BYTES, map_logs, pool_pays  # noqa: E402

LOGS = Path(__file__).resolve().parent.parent / "logs"


@pytest.fixture()
def no_spare_limit():
    yield
    pw.set_spare_cores(None)


def test_a_spare_core_is_claimed_once_and_given_back(no_spare_limit):
    assert pw.claim_spare_core() is not None  # no pool: always
    pw.set_spare_cores(mp.get_context("spawn").Semaphore(1))
    give_back = pw.claim_spare_core()
    assert give_back is not None
    assert pw.claim_spare_core() is None  # the one core is taken
    give_back()
    assert pw.claim_spare_core() is not None


def test_no_spare_core_writes_from_a_thread_the_same_bytes(tmp_path, monkeypatch, no_spare_limit):
    log = LOGS / "real" / "turn_20_0.asc.gz"
    pipeline.decode_to_file(log, tmp_path / "ref.parquet", writer="thread")
    pw.set_spare_cores(mp.get_context("spawn").Semaphore(0))

    def no_process(*a, **k):
        raise AssertionError("a writer process started without a spare core")

    monkeypatch.setattr(pw, "process_writer_available", lambda: True)
    monkeypatch.setattr(pipeline, "process_writer_available", lambda: True)
    monkeypatch.setattr(pipeline, "ProcessTableWriter", no_process)
    pipeline.decode_to_file(log, tmp_path / "auto.parquet")
    assert (tmp_path / "auto.parquet").read_bytes() == (tmp_path / "ref.parquet").read_bytes()


def test_the_pool_pays_only_beside_the_largest_log():
    mb = 1 << 20
    assert not pool_pays([])
    assert not pool_pays([500 * mb])
    assert not pool_pays([500 * mb, 1 * mb])  # one huge log and a small one: in this process
    assert not pool_pays([1 * mb, 1 * mb, 1 * mb])  # three small ones: likewise
    assert pool_pays([1 * mb] * 8)
    assert pool_pays([100 * mb, 60 * mb])
    assert pool_pays([1 * mb, None])  # not files: the pool
    n = POOL_START_BYTES // LOG_START_BYTES + 1
    assert pool_pays([0] * (n + 1))


def _pid(_item):
    import os

    return os.getpid()


def test_cheap_work_on_a_small_folder_runs_here(tmp_path):
    import os

    logs = []
    for i in range(2):
        p = tmp_path / f"{i}.log"
        p.write_bytes(b"x" * 100)
        logs.append(p)
    assert map_logs(_pid, logs, jobs=2, cheap=True) == [os.getpid()] * 2
    assert os.getpid() not in map_logs(_pid, logs, jobs=2)  # other work: the pool


def _spare_core_taken(_item):
    give_back = pw.claim_spare_core()
    if give_back is None:
        return False
    give_back()
    return True


def test_pool_workers_have_spare_cores_only_beyond_the_logs(tmp_path):
    logs = [tmp_path / f"{i}.log" for i in range(3)]
    for p in logs:
        p.write_bytes(b"x")
    assert map_logs(_spare_core_taken, logs, jobs=3) == [False] * 3  # a log per core: threads
    assert any(map_logs(_spare_core_taken, logs[:2], jobs=4))  # 2 cores spare


def test_decode_folder_same_bytes_with_any_jobs(tmp_path, capsys):
    folder = tmp_path / "logs"
    folder.mkdir()
    for name in ("turn_20_0.asc.gz", "turn_10_10.log.gz", "turn_35_0.blf", "acceleration.log.gz",
                 "min_turn_radius.blf", "turn_20_-6.log.gz"):
        shutil.copy(LOGS / "real" / name, folder / name)
    outs = {}
    for jobs in ("1", "2", "3"):
        out = tmp_path / f"out{jobs}"
        assert main(["decode", str(folder), "-o", str(out), "-q", "--jobs", jobs]) == 0
        outs[jobs] = {p.name: p.read_bytes() for p in sorted(out.iterdir())}
    capsys.readouterr()
    assert len(outs["1"]) == 6
    assert outs["1"] == outs["2"] == outs["3"]
