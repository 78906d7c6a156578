"""Many logs at once: map_logs on a process pool and on Dask, and decode/metrics --jobs,
--scheduler and --dask giving the very same outputs as one process."""

from __future__ import annotations

import filecmp
import json
import logging
import os
from functools import partial
from pathlib import Path

import pytest
from tqdm import tqdm

from gtrac_id.fleet.cache import content_hash
from gtrac_id.cli import main
from gtrac_id.errors import GtracError, UnreadableLogError, UsageError
from gtrac_id.fleet.runner import LogFailure, LogTaskError, dask_address, default_jobs, map_logs
from scale_helpers import write_synthetic

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """Four logs of different lengths and formats (so that sizes, and finishing order, differ)."""
    d = tmp_path_factory.mktemp("fleet")
    write_synthetic(d / "a" / "run_1.log", duration_s=30.0)
    write_synthetic(d / "a" / "run_2.blf", duration_s=12.0, speed_mps=1.5)
    write_synthetic(d / "b" / "run_1.log", duration_s=8.0, start_s=1_790_000_000.0)
    write_synthetic(d / "b" / "run_3.asc", duration_s=16.0)
    return d


@pytest.fixture(scope="module")
def logs(folder) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def dask_client():
    """One in-process Dask cluster (threads) on TCP, so the CLI can also connect to it."""
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp",
                                       dashboard_address=":0", silence_logs=logging.ERROR)
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_results_come_back_in_input_order_in_every_mode(logs, dask_client):
    expected = [content_hash(p) for p in logs]
    assert len(set(expected)) == len(logs)
    assert map_logs(content_hash, logs, jobs=1) == expected
    assert map_logs(content_hash, logs, jobs=2) == expected  # largest first: a different finishing order
    assert map_logs(content_hash, logs, scheduler=dask_client) == expected
    assert map_logs(content_hash, logs, scheduler=dask_client.scheduler.address) == expected
    assert default_jobs() >= 1


def test_a_garbled_scheduler_handshake_is_retried_then_one_line(logs, dask_client, monkeypatch):
    """distributed asserts that the scheduler's first reply is 'stream-start' alone, which
    a busy scheduler can break (CI saw it): the connection is tried again, and a scheduler
    that keeps garbling it is one UsageError, not an AssertionError from distributed."""
    real_client = distributed.Client
    garbled = {"left": 1}

    class GarbledClient(real_client):
        def __new__(cls, *args, **kwargs):  # fails before an object exists: nothing to clean up
            if garbled["left"] > 0:
                garbled["left"] -= 1
                raise AssertionError
            return super().__new__(cls)

    monkeypatch.setattr(distributed, "Client", GarbledClient)
    address = dask_client.scheduler.address
    assert map_logs(content_hash, logs[:2], scheduler=address) == [content_hash(p) for p in logs[:2]]
    assert garbled["left"] == 0
    garbled["left"] = 99
    with pytest.raises(UsageError, match=f"the Dask scheduler at {address} garbled its handshake 3 times"):
        map_logs(content_hash, logs[:2], scheduler=address)
    assert garbled["left"] == 96


@pytest.mark.parametrize("mode", ["serial", "pool", "dask"])
def test_a_failing_log_is_its_own_one_line_error(logs, dask_client, tmp_path, mode):
    missing = tmp_path / "gone.log"
    paths = [logs[0], missing, logs[1]]
    kw = {"serial": {"jobs": 1}, "pool": {"jobs": 2}, "dask": {"scheduler": dask_client}}[mode]
    with pytest.raises(UnreadableLogError) as exc:
        map_logs(content_hash, paths, **kw)
    assert exc.value.path == str(missing) and "\n" not in str(exc.value)
    assert str(exc.value).startswith(f"{missing}: cannot read")
    out = map_logs(content_hash, paths, keep_going=True, **kw)
    assert out[0] == content_hash(logs[0]) and out[2] == content_hash(logs[1])
    assert isinstance(out[1], LogFailure) and out[1].path == str(missing)
    assert isinstance(out[1].error, UnreadableLogError) and out[1].error.path == str(missing)


@pytest.mark.parametrize("mode", ["pool", "dask"])
def test_a_bug_in_a_worker_names_the_log_and_keeps_the_traceback(logs, dask_client, mode):
    kw = {"pool": {"jobs": 2}, "dask": {"scheduler": dask_client}}[mode]
    with pytest.raises(LogTaskError) as exc:
        map_logs(json.loads, logs[:2], **kw)  # json.loads(Path): a TypeError, not a GtracError
    err = exc.value
    assert isinstance(err, GtracError) and err.path in {str(p) for p in logs[:2]}
    assert "internal error: TypeError" in str(err) and "\n" not in str(err)
    assert "json" in str(err.__cause__) and "Traceback" in str(err.__cause__)


def test_progress_counts_bytes_and_logs_on_a_terminal_only(logs, capsys):
    map_logs(content_hash, logs, jobs=1, desc="hashing", progress=True)
    err = capsys.readouterr().err
    assert "hashing" in err and f"{len(logs)}/{len(logs)} logs" in err
    total = sum(os.path.getsize(p) for p in logs)
    size = tqdm.format_sizeof(total, "", 1024)
    assert f"{size}/{size}" in err and "B/s" in err  # the bar counts the logs' bytes
    map_logs(content_hash, logs, jobs=1)  # stderr is not a terminal here: quiet
    assert capsys.readouterr().err == ""


def test_scheduler_addresses():
    assert dask_address("dask://sched.example:8786") == "tcp://sched.example:8786"
    assert dask_address("tls://10.0.0.1:8786") == "tls://10.0.0.1:8786"
    assert dask_address("dask") is None
    with pytest.raises(UsageError):
        dask_address("http://sched:8786")
    with pytest.raises(UsageError):
        dask_address("dask://")


def test_decode_folder_gives_the_same_bytes_on_a_pool_and_on_dask(folder, dask_client, tmp_path, capsys):
    host, port = dask_client.scheduler.address.removeprefix("tcp://").rsplit(":", 1)
    runs = {"j1": ["--jobs", "1"], "j2": ["--jobs", "2"], "dask": ["--scheduler", f"dask://{host}:{port}"],
            "local": ["--dask", "--jobs", "1"]}
    outs = {}
    for name, opts in runs.items():
        assert main(["decode", str(folder), "-o", str(tmp_path / name), "--summary-json",
                     str(tmp_path / f"{name}.json"), *opts]) == 0
        outs[name] = (_tree(tmp_path / name), capsys.readouterr().out, (tmp_path / f"{name}.json").read_bytes())
    ref = outs["j1"]
    assert sorted(ref[0]) == ["a/run_1.parquet", "a/run_2.parquet", "b/run_1.parquet", "b/run_3.parquet"]
    for name, got in outs.items():
        assert got[0] == ref[0], name  # every output file, byte for byte
        assert got[1] == ref[1] and got[2] == ref[2], name  # the printed and the JSON summaries
    doc = json.loads(ref[2])
    assert [s["log"] for s in doc["logs"]] == [str(p) for p in sorted(folder.rglob("*.*"))]


def test_metrics_on_a_pool_and_on_dask_equal_one_process(folder, dask_client, tmp_path):
    docs = []
    for opts in (["--jobs", "1"], ["--jobs", "2"], ["--scheduler", dask_client.scheduler.address]):
        out = tmp_path / f"m{len(docs)}.json"
        assert main(["metrics", str(folder), "--json", str(out), "--no-manifest", *opts]) == 0
        docs.append(out.read_bytes())
    assert docs[0] == docs[1] == docs[2]
    assert len(json.loads(docs[0])["tests"]) == 4


def test_one_bad_log_stops_the_run_with_one_line_or_is_skipped_with_keep_going(folder, tmp_path, capsys):
    bad_folder = tmp_path / "in"
    for p in sorted(folder.rglob("*.*"))[:2]:
        (bad_folder / p.relative_to(folder)).parent.mkdir(parents=True, exist_ok=True)
        (bad_folder / p.relative_to(folder)).write_bytes(p.read_bytes())
    bad = bad_folder / "a" / "broken.log"
    bad.write_text("this is not a log\n")
    lines = []
    for jobs in ("1", "2"):
        assert main(["decode", str(bad_folder), "-o", str(tmp_path / f"o{jobs}"), "-q", "--jobs", jobs]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"error: {bad}: ")
        lines.append(err[0])
    assert lines[0] == lines[1]
    sj = tmp_path / "s.json"
    assert main(["decode", str(bad_folder), "-o", str(tmp_path / "kg"), "-q", "--jobs", "2", "--keep-going",
                 "--summary-json", str(sj)]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [lines[0]]
    assert sorted(_tree(tmp_path / "kg")) == ["run_1.parquet", "run_2.parquet"]
    doc = json.loads(sj.read_text())
    assert [f["log"] for f in doc["failed"]] == [str(bad)] and len(doc["logs"]) == 2
    assert doc["frames"] == sum(s["frames"] for s in doc["logs"])
    # The outputs of the good logs are those of a run without the bad one.
    assert main(["decode", *map(str, sorted(folder.rglob("*.*"))[:2]), "-o", str(tmp_path / "ref"), "-q"]) == 0
    assert _tree(tmp_path / "ref") == _tree(tmp_path / "kg")


def test_option_errors_are_one_line(folder, capsys):
    assert main(["decode", str(folder), "--dask", "--scheduler", "dask://h:1"]) == 2
    assert main(["metrics", str(folder), "--scheduler", "http://h:1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("error: --") for line in err)
    assert main(["decode", str(folder), "--jobs", "0"]) == 2  # argparse's usage error: a status, one line
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "--jobs" in err[0]


def test_map_logs_takes_partials_and_tuples(logs):
    # Items may carry per-log arguments after the log (decode's output path).
    got = map_logs(partial(_first_and_size, scale=2), [(p, i) for i, p in enumerate(logs)], jobs=2)
    assert got == [(str(p), 2 * i) for i, p in enumerate(logs)]


def _first_and_size(item, scale):
    return str(item[0]), scale * item[1]


def test_filecmp_helper_sanity(folder, tmp_path):
    # The byte comparisons above are only meaningful if two decodes of one log agree.
    a, b = tmp_path / "a.parquet", tmp_path / "b.parquet"
    log = sorted(folder.rglob("*.log"))[0]
    assert main(["decode", str(log), "-o", str(a), "-q"]) == 0
    assert main(["decode", str(log), "-o", str(b), "-q"]) == 0
    assert filecmp.cmp(a, b, shallow=False)


def test_workers_elsewhere_resolve_relative_paths_against_the_client(folder, tmp_path, monkeypatch):
    # A Dask worker started in another folder gets the client's folder as ``base``.
    from gtrac_id.fleet.tasks import decode_log, metrics_entry

    monkeypatch.chdir(folder)
    rel_log, rel_out = Path("a") / "run_2.blf", Path("decoded") / "run_2.parquet"
    ref = decode_log((rel_log, rel_out))
    ref_entry = metrics_entry(str(rel_log))
    monkeypatch.chdir(tmp_path)  # the worker's own folder
    got = decode_log((rel_log, rel_out.with_name("again.parquet")), base=str(folder))
    assert got == ref and got["log"] == str(rel_log)
    assert (folder / "decoded" / "again.parquet").read_bytes() == (folder / rel_out).read_bytes()
    assert not (tmp_path / "decoded").exists()
    assert metrics_entry(str(rel_log), base=str(folder)) == ref_entry
