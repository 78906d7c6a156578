"""Dask tasks of several small logs: the grouping, and each log still its own result or error."""

from __future__ import annotations

import logging

import pytest

from gtrac_id.fleet.cache import content_hash
from gtrac_id.errors import UnreadableLogError
from gtrac_id.fleet.runner import LogFailure, _batches, map_logs
from scale_helpers import write_synthetic

distributed = pytest.importorskip("distributed")


def test_batches_closed_form():
    sizes = [10, 40, 30, 20, 5, 5]
    order = sorted(range(len(sizes)), key=lambda i: -sizes[i])  # [1, 2, 3, 0, 4, 5]
    # One worker: at least 4 tasks where the logs allow, so target = 110 / 4 = 27.5 bytes.
    assert _batches(order, sizes, 1, 1 << 30) == [[1], [2], [3, 0], [4, 5]]
    # The byte cap wins over the four tasks per worker.
    assert _batches(order, sizes, 1, 25) == [[1], [2], [3, 0], [4, 5]]
    assert _batches(order, sizes, 1, 12) == [[1], [2], [3], [0, 4], [5]]
    # Many workers: one log per task.
    assert _batches(order, sizes, 50, 1 << 30) == [[i] for i in order]
    assert _batches([], [], 2, 100) == []
    # Every log in exactly one task, in the order given.
    flat = [i for b in _batches(order, sizes, 2, 1 << 30) for i in b]
    assert flat == order


def test_a_task_of_several_logs_keeps_each_result_and_error(tmp_path):
    logs = [write_synthetic(tmp_path / f"run_{i}.log", duration_s=2.0 + 0.5 * i) for i in range(8)]
    missing = tmp_path / "gone.log"
    paths = logs[:4] + [missing] + logs[4:]
    cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                       dashboard_address=":0", silence_logs=logging.ERROR)
    client = distributed.Client(cluster)
    try:
        with distributed.get_task_stream(client) as ts:
            out = map_logs(content_hash, paths, scheduler=client, keep_going=True)
        assert len(ts.data) == 4  # 9 logs (one missing, size 0) in 4 tasks: four per worker
        assert out[:4] + out[5:] == [content_hash(p) for p in logs]
        assert isinstance(out[4], LogFailure) and out[4].path == str(missing)
        with pytest.raises(UnreadableLogError) as exc:
            map_logs(content_hash, paths, scheduler=client)
        assert exc.value.path == str(missing)
    finally:
        client.close()
        cluster.close()
