"""Per-log work over many logs: in this process, on a process pool, or on Dask.

One function runs a command's per-log work over a list of logs, however many there are
and wherever it runs::

    from gtrac_id.fleet.runner import map_logs
    summaries = map_logs(decode_one, logs, jobs=4)                   # 4 local processes
    summaries = map_logs(decode_one, logs, scheduler="dask://sched:8786")   # a cluster

* A log is the unit of work (it streams in bounded memory, see README 'Speed and
  memory'): one task per log on the local pool, whose cost per task is a millisecond
  or so; on Dask, small logs share a task (below).  The largest logs are handed out
  first, so that the last worker to finish is not one that started a big log last.
* Results come back in the order of ``paths``, whatever order the workers finish in,
  so the outputs of a run do not depend on where or how parallel it ran.
* Locally (``jobs`` > 1) the work runs on a :class:`concurrent.futures.ProcessPoolExecutor`
  of ``jobs`` processes (started by ``forkserver`` where the platform has it, else
  ``spawn``: never ``fork`` from a process that may hold threads).  Peak memory is that
  of ``jobs`` workers each streaming one log.  With ``jobs=1``, or one log, it runs here
  in this process, with no pool at all; so does a folder too small for a pool to pay
  when the work is ``cheap`` (a decode: :func:`pool_pays`).
* ``jobs`` counts processes, not logs: the pool has ``min(jobs, logs)`` workers, and a
  decode's writer process (:mod:`gtrac_id.decoding.writer_process`) starts only on a core
  no worker runs on (:func:`gtrac_id.decoding.writer_process.set_spare_cores`); with a
  log per core each worker writes from a thread.  In this process (``jobs=1``, one log)
  the writer process stays: it overlaps the decode on the second core.  Dask workers run
  tasks in threads, so their decodes write from a thread too.
* On Dask (``scheduler``), the same function runs on a ``dask.distributed`` cluster
  (:class:`distributed.Client`).  A task is one log, or several small ones: logs are
  grouped, largest first, into tasks of about :data:`TASK_BYTES` (64 MiB of log) and at
  least four tasks per worker where the logs allow, since Dask's own cost per task
  (tens of milliseconds measured on a busy 2-core machine, more across a network) is
  most of the work of a few-minute log.  Each log still gets its own result or error.
  The workers must see the logs (and the output and cache folders) under the same
  paths, as for any Dask file input.
* A failure of one log is raised as the :class:`~gtrac_id.errors.GtracError` its work
  raised (same class, message and file), also from another process; any other exception
  becomes a :class:`LogTaskError` naming the log, with the worker's traceback kept as its
  cause (``--debug`` shows it).  With ``keep_going`` the other logs still run, and a
  failed log's result is a :class:`LogFailure`.
* Progress: one tqdm bar over the bytes of the logs, with the logs done beside it,
  shown only when stderr is a terminal.

``func`` must be picklable for a pool or a cluster: a module-level function, or a
:func:`functools.partial` of one with picklable arguments.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Callable, Sequence

from gtrac_id.argtypes import integer
from gtrac_id.errors import GtracError, RemoteFailure, UsageError
from gtrac_id.outputs import signals_held

__all__ = [
    "LOCAL_DASK",
    "TASK_BYTES",
    "Runner",
    "LogTaskError",
    "LogFailure",
    "default_jobs",
    "pool_pays",
    "map_logs",
    "dask_address",
    "add_runner_arguments",
    "runner_from_args",
]

#: The ``--dask`` / ``scheduler="dask"`` value: a LocalCluster started for the run.
LOCAL_DASK = "dask"
#: Bytes of log per Dask task (several small logs share one; see :func:`map_logs`):
#: a second or so of work, beside Dask's tens of milliseconds per task on a busy machine.
TASK_BYTES = 64 << 20
_ADDRESS_SCHEMES = ("tcp://", "tls://", "ucx://", "inproc://", "ws://", "wss://")


def default_jobs() -> int:
    """The cores this process may run on (the default of ``--jobs``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


class LogTaskError(GtracError):
    """The work on one log failed with an error that is not a GtracError (a bug), or its
    worker died; the log is the error's file."""


@dataclass(frozen=True)
class LogFailure:
    """A log whose work failed, as the result of ``map_logs(..., keep_going=True)``.

    Attributes
    ----------
    path : str
        The log, as given.
    error : GtracError or OSError
        Why (one line: ``str(error)``; for an OSError
        :func:`gtrac_id.outputs.os_error_line`).
    """

    path: str
    error: GtracError | OSError


def _call(func: Callable[[Any], Any], path: Any) -> Any:
    """Run one log's work in a worker; exceptions come back as a :class:`RemoteFailure`."""
    try:
        return func(path)
    except Exception as exc:  # noqa: BLE001 - any bug of one log is reported with its name
        return RemoteFailure.capture(exc)


def _rebuild(failure: RemoteFailure, item: Any) -> GtracError | OSError:
    """The error a worker's failure is raised as here, naming the item's log."""
    path = _log_of(item)

    def internal(f: RemoteFailure) -> GtracError:  # a bug of the worker
        return LogTaskError(f"internal error: {f.type_name}: {f.text} (run with --jobs 1 --debug for the traceback)",
                            path)

    return failure.exception(internal, path)


def _died(exc: BaseException, item: Any) -> GtracError:
    path = _log_of(item)
    err = LogTaskError(f"the worker died ({type(exc).__name__}: {exc}); out of memory?", path)
    err.__cause__ = exc
    return err


def _log_of(item: Any) -> Any:
    """The log of an item: the item, or the first element of a tuple (log, arguments...)."""
    return item[0] if isinstance(item, tuple) and item else item


def _file_sizes(paths: Sequence[Any]) -> list[int | None]:
    out: list[int | None] = []
    for p in paths:
        try:
            out.append(os.stat(_log_of(p)).st_size)
        except (OSError, TypeError, ValueError):
            out.append(None)
    return out


#: A pool's own cost (starting ``forkserver`` and its workers, each importing the decode
#: path once), in bytes of log the command's process decodes in that time; and the cost
#: of starting one more log in this process (its writer process, which imports pyarrow),
#: likewise.  Measured on the 2-core machine (benchmarks/jobs.py): about 0.1 s for the
#: pool, 20-40 ms per log and 0.1 s per 50 MB of candump log.
POOL_START_BYTES = 48 << 20
LOG_START_BYTES = 16 << 20


def pool_pays(sizes: Sequence[int | None]) -> bool:
    """Whether a local pool of processes beats running the logs one after the other here.

    The work that can run beside the largest log (the other logs, each with its start)
    must outweigh the pool's own start (:data:`POOL_START_BYTES`): two logs, one of them
    huge, or three small ones, decode faster in this process.  Items that are not files
    (``None`` sizes) always get the pool.
    """
    if len(sizes) < 2:
        return False
    if any(n is None for n in sizes):
        return True
    beside = sum(sizes) - max(sizes) + LOG_START_BYTES * (len(sizes) - 1)
    return beside >= POOL_START_BYTES


class _Progress:
    """One tqdm bar over the bytes of the logs, with ``done/total logs`` beside it."""

    def __init__(self, sizes: list[int], desc: str, show: bool) -> None:
        self.total = len(sizes)
        self.done = 0
        self.bar = None
        if show:  # tqdm is imported only for a bar that is shown (30-40 ms of a decode's start-up)
            from tqdm import tqdm

            # No monitor thread (it only retunes bars that stall): a process with a second
            # thread may not fork, and a decode then writes from a thread, not a process
            # (gtrac_id.decoding.writer_process), 10 % slower.
            tqdm.monitor_interval = 0
            self.bar = tqdm(total=sum(sizes), unit="B", unit_scale=True, unit_divisor=1024, desc=desc,
                            file=sys.stderr, dynamic_ncols=True)
            self.bar.set_postfix_str(f"0/{self.total} logs", refresh=False)

    def advance(self, size: int) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.set_postfix_str(f"{self.done}/{self.total} logs", refresh=False)
            self.bar.update(size)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def dask_address(scheduler: str) -> str | None:
    """The Dask scheduler address of a ``--scheduler`` value, or None for a LocalCluster.

    ``dask://HOST:PORT`` means the TCP address ``tcp://HOST:PORT``; ``tcp://``,
    ``tls://``, ``ucx://``, ``ws://`` and ``inproc://`` addresses are taken as they are;
    ``dask`` (``--dask``) starts a LocalCluster.

    Raises
    ------
    UsageError
        Anything else.
    """
    text = str(scheduler).strip()
    if text == LOCAL_DASK:
        return None
    if text.startswith("dask://"):
        rest = text[len("dask://"):].rstrip("/")
        if not rest:
            raise UsageError(f"--scheduler {scheduler!r}: expected dask://HOST:PORT")
        return "tcp://" + rest
    if text.startswith(_ADDRESS_SCHEMES):
        return text
    raise UsageError(f"--scheduler {scheduler!r}: expected dask://HOST:PORT (or a tcp://, tls:// Dask address)")


def _distributed():
    try:
        import distributed
    except ImportError:
        raise UsageError("running on Dask needs dask.distributed: pip install 'dask[distributed]'") from None
    return distributed


def _dask_client(scheduler: Any, jobs: int):
    """(client, things to close) for a scheduler value."""
    distributed = _distributed()
    if isinstance(scheduler, distributed.Client):
        return scheduler, []
    address = dask_address(scheduler)
    if address is None:
        import logging

        # One single-threaded worker process per job: the work holds the GIL in places,
        # and a worker per core is what the local pool does too.
        cluster = distributed.LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                                           dashboard_address=":0", silence_logs=logging.ERROR)
        client = distributed.Client(cluster)
        return client, [client, cluster]
    attempts_left = _DASK_CONNECT_ATTEMPTS
    while True:
        attempts_left -= 1
        try:
            client = distributed.Client(address, timeout=30)
        except (OSError, TimeoutError) as exc:
            raise UsageError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
        except AssertionError:
            # distributed's handshake expects the scheduler's first batch to hold only
            # 'stream-start'; on a busy scheduler another message to the new client can
            # share that batch (seen with a second client of one scheduler under load)
            if attempts_left == 0:
                raise UsageError(f"the Dask scheduler at {address} garbled its handshake "
                                 f"{_DASK_CONNECT_ATTEMPTS} times") from None
            continue
        return client, [client]


#: How often a client connects to a scheduler whose handshake came back garbled.
_DASK_CONNECT_ATTEMPTS = 3


def _pool_context():
    import multiprocessing as mp

    methods = mp.get_all_start_methods()
    if "forkserver" not in methods:
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    # The server imports these once; every worker forks from it with them loaded.
    # ``__main__`` stays first so that functions of a user's script unpickle.
    ctx.set_forkserver_preload(["__main__", "gtrac_id.decoding.pipeline", "gtrac_id.analysis.logdata"])
    return ctx


def _finish(results: list, failures: dict[int, GtracError], paths: Sequence[Any], keep_going: bool) -> list:
    if failures and not keep_going:
        raise failures[min(failures)]
    for i, err in failures.items():
        results[i] = LogFailure(str(_log_of(paths[i])), err)
    return results


def _local_pool(call: Callable, paths: Sequence[Any], order: list[int], jobs: int, sizes: list[int],
                progress: _Progress, keep_going: bool) -> list:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    results: list = [None] * len(paths)
    failures: dict[int, GtracError] = {}
    ctx = _pool_context()
    workers = min(jobs, len(paths))
    # --jobs counts processes: each worker is one, and a decode's writer process
    # (gtrac_id.decoding.writer_process) takes one of the cores no worker runs on, if any
    spare = ctx.Semaphore(jobs - workers)
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_start, initargs=(spare,))
    try:
        with signals_held():  # a worker half started when Ctrl-C ends the command would print a traceback
            pending = {ex.submit(_interruptible, call, paths[i]): i for i in order}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                i = pending.pop(fut)
                try:
                    value = fut.result()
                except BrokenProcessPool as exc:
                    failures[i] = _died(exc, paths[i])
                else:
                    if isinstance(value, RemoteFailure):
                        failures[i] = _rebuild(value, paths[i])
                    else:
                        results[i] = value
                progress.advance(sizes[i])
            if failures and not keep_going:
                break
    finally:
        ex.shutdown(wait=True, cancel_futures=True)
    return _finish(results, failures, paths, keep_going)


def _worker_start(spare: Any) -> None:
    """A pool worker's start: Ctrl-C ignored between tasks (:func:`_worker_ignores_interrupts`)
    and its decodes' writer processes limited to the ``spare`` cores, those no worker runs
    on (:func:`gtrac_id.decoding.writer_process.set_spare_cores`)."""
    _worker_ignores_interrupts()
    # deferred: numpy and the decode path, for work that is no decode (the forkserver has them loaded)
    from gtrac_id.decoding.writer_process import set_spare_cores

    set_spare_cores(spare)


def _worker_ignores_interrupts() -> None:
    """A pool worker between tasks ignores Ctrl-C (the terminal sends SIGINT to the whole
    process group): an idle worker has nothing to clean up, and would only print a
    traceback of its own.  A SIGTERM to the command alone lets the running tasks finish
    their logs (each output whole) before it exits."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _interruptible(call: Callable[[Any], Any], item: Any) -> Any:
    """``call(item)`` in a pool worker with Ctrl-C raising KeyboardInterrupt, so that an
    output it is writing removes its temporary file (:mod:`gtrac_id.outputs`)."""
    import signal

    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return call(item)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def _batches(order: list[int], sizes: list[int], workers: int, task_bytes: int) -> list[list[int]]:
    """The logs (indices, largest first) grouped into Dask tasks of about ``task_bytes``
    of log each, and at least four tasks per worker where the logs allow (so that the
    last tasks still spread): a task of one small log would be mostly Dask's overhead."""
    target = min(task_bytes, sum(sizes) / (4 * max(workers, 1)))
    out: list[list[int]] = []
    current: list[int] = []
    acc = 0
    for i in order:
        current.append(i)
        acc += sizes[i]
        if acc >= target:
            out.append(current)
            current, acc = [], 0
    if current:
        out.append(current)
    return out


def _call_batch(call: Callable[[Any], Any], items: list) -> list:
    """One Dask task: ``call`` (which catches each log's exception) on each item."""
    return [call(item) for item in items]


def _dask(call: Callable, paths: Sequence[Any], order: list[int], scheduler: Any, jobs: int, sizes: list[int],
          progress: _Progress, keep_going: bool) -> list:
    distributed = _distributed()
    client, owned = _dask_client(scheduler, jobs)
    results: list = [None] * len(paths)
    failures: dict[int, GtracError] = {}
    futures = []
    try:
        try:
            workers = max(1, sum(client.nthreads().values()))
        except Exception:  # noqa: BLE001 - an old or unusual scheduler: assume --jobs
            workers = jobs
        batches = _batches(order, sizes, workers, TASK_BYTES)
        futures = client.map(partial(_call_batch, call), [[paths[i] for i in b] for b in batches], pure=False)
        index = {f.key: b for f, b in zip(futures, batches)}
        for fut in distributed.as_completed(futures):
            batch = index[fut.key]
            try:
                values = fut.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker, lost connections
                for i in batch:
                    failures[i] = _died(exc, paths[i])
                    progress.advance(sizes[i])
            else:
                for i, value in zip(batch, values):
                    if isinstance(value, RemoteFailure):
                        failures[i] = _rebuild(value, paths[i])
                    else:
                        results[i] = value
                    progress.advance(sizes[i])
            fut.release()
            if failures and not keep_going:
                break
    finally:
        if futures:
            client.cancel([f for f in futures if not f.done()])
        for thing in owned:
            thing.close()
    return _finish(results, failures, paths, keep_going)


def map_logs(func: Callable[[Any], Any], paths: Sequence[str | Path], *, jobs: int | None = None,
             scheduler: Any = None, desc: str = "logs", progress: bool | None = None,
             keep_going: bool = False, cheap: bool = False) -> list:
    """Run ``func(path)`` for every log, in parallel, and return the results in order.

    Parameters
    ----------
    func : callable
        The work on one log; returns something picklable.  Must be picklable itself
        for a pool or a cluster (a module-level function or a partial of one).
    paths : sequence of str, Path or tuple
        The logs, or tuples whose first element is the log and the rest its own arguments
        (e.g. its output file), handed to ``func`` as they are.  The logs' sizes weigh the
        progress bar and the order work is handed out in; errors name the log.
    jobs : int, optional
        Processes at once (default: :func:`default_jobs`).  1 runs everything in this
        process; with ``scheduler="dask"`` it is the LocalCluster's number of workers.
    scheduler : str or distributed.Client, optional
        None for this machine; ``"dask"`` for a LocalCluster started for the call;
        ``"dask://HOST:PORT"`` (or a ``tcp://`` address) for a running Dask scheduler; or
        a connected :class:`distributed.Client`.
    desc : str
        The progress bar's label.
    progress : bool, optional
        Show the bar (default: when stderr is a terminal).
    keep_going : bool
        Run every log even when some fail; a failed log's result is a :class:`LogFailure`.
        Otherwise the first failure (in the order of ``paths`` among those seen) is raised
        once the logs already running are done (on Dask: the other logs of its task too),
        and the rest are not started.
    cheap : bool
        Each log's work costs about what decoding it does (a fraction of a second for a
        few-minute log): a folder too small for a pool to pay (:func:`pool_pays`) runs in
        this process, as with ``jobs=1``.  The default hands any two logs to a pool
        (work such as a twin's simulation takes seconds a log).

    Returns
    -------
    list
        ``func(path)`` of each path, in the order of ``paths``.

    Raises
    ------
    GtracError
        The error of a log (see the module doc); UsageError for a bad scheduler.
    """
    paths = list(paths)
    jobs = default_jobs() if jobs is None else int(jobs)
    if jobs < 1:
        raise UsageError(f"--jobs {jobs}: expected at least 1")
    show = sys.stderr.isatty() if progress is None else bool(progress)
    known = _file_sizes(paths)
    sizes = [0 if n is None else n for n in known]
    bar = _Progress(sizes, desc, show)
    try:
        if scheduler is None and (jobs == 1 or len(paths) <= 1 or (cheap and not pool_pays(known))):
            return _in_process(func, paths, sizes, bar, keep_going)
        order = sorted(range(len(paths)), key=lambda i: -sizes[i])  # largest first
        call = partial(_call, func)
        if scheduler is None:
            return _local_pool(call, paths, order, jobs, sizes, bar, keep_going)
        return _dask(call, paths, order, scheduler, jobs, sizes, bar, keep_going)
    finally:
        bar.close()


def _in_process(func: Callable, paths: list, sizes: list[int], bar: _Progress, keep_going: bool) -> list:
    results = []
    for p, size in zip(paths, sizes):
        try:
            results.append(func(p))
        except GtracError as exc:
            if not keep_going:
                raise
            if exc.path is None:
                exc.path = str(_log_of(p))
            results.append(LogFailure(str(_log_of(p)), exc))
        except OSError as exc:
            if not keep_going or isinstance(exc, BrokenPipeError):
                raise
            if exc.filename is None:
                exc.filename = str(_log_of(p))
            results.append(LogFailure(str(_log_of(p)), exc))
        bar.advance(size)
    return results


@dataclass(frozen=True)
class Runner:
    """How a command runs its per-log work: the ``--jobs``, ``--scheduler``/``--dask``
    and ``--cache`` options, for library functions that take one.

    Attributes
    ----------
    jobs : int or None
        See :func:`map_logs` (None: the core count).
    scheduler : str, distributed.Client or None
    cache : Path or None
        The decode cache folder (:class:`gtrac_id.fleet.cache.DecodeCache`), opt-in.
    progress : bool or None
    keep_going : bool
    """

    jobs: int | None = None
    scheduler: Any = None
    cache: Path | None = None
    progress: bool | None = None
    keep_going: bool = False

    def map(self, func: Callable[[Any], Any], paths: Sequence[str | Path], *, desc: str = "logs",
            cheap: bool = False) -> list:
        """:func:`map_logs` with this runner's settings."""
        return map_logs(func, paths, jobs=self.jobs, scheduler=self.scheduler, desc=desc,
                        progress=self.progress, keep_going=self.keep_going, cheap=cheap)

    def decode_cache(self):
        """The :class:`gtrac_id.fleet.cache.DecodeCache` of ``cache``, or None."""
        if self.cache is None:
            return None
        from gtrac_id.fleet.cache import DecodeCache  # deferred: numpy and the decode path, for --help otherwise

        return DecodeCache(self.cache)


def _positive_int(text: str) -> int:
    return integer(1, 4096)(text)


def add_runner_arguments(parser: argparse.ArgumentParser, *, cache: bool = True, keep_going: bool = False) -> None:
    """Add ``--jobs``, ``--scheduler``, ``--dask`` (and ``--cache``, ``--keep-going``) to a
    command's parser; :func:`runner_from_args` reads them."""
    g = parser.add_argument_group("many logs")
    g.add_argument("-j", "--jobs", type=_positive_int, metavar="N",
                   help=f"processes at once (default: the cores, here {default_jobs()}): up to N logs in parallel, each "
                   "decode's writer process counted among them; with --dask, the local Dask workers")
    g.add_argument("--scheduler", metavar="dask://HOST:PORT",
                   help="run the per-log work on this Dask scheduler (the workers must see the logs and outputs "
                   "under the same paths)")
    g.add_argument("--dask", action="store_true", help="run the per-log work on a local Dask cluster of --jobs workers")
    if cache:
        g.add_argument("--cache", type=Path, metavar="DIR",
                       help="decode cache: decoded logs kept as parquet under DIR, keyed by content hash, tool "
                       "version, DBC and options; a second run over the same logs reads them instead of decoding")
    if keep_going:
        g.add_argument("--keep-going", action="store_true",
                       help="go on with the other logs when one fails; each failure is one 'error:' line, exit 2")


def runner_from_args(args: argparse.Namespace, *, progress: bool | None = None) -> Runner:
    """The :class:`Runner` of the options :func:`add_runner_arguments` added.

    Raises
    ------
    UsageError
        ``--scheduler`` and ``--dask`` together, or a scheduler that is not a Dask address.
    """
    scheduler = getattr(args, "scheduler", None)
    if scheduler is not None and getattr(args, "dask", False):
        raise UsageError("--scheduler and --dask exclude each other (--dask starts a local cluster)")
    if scheduler is not None:
        dask_address(scheduler)  # a bad address is a usage error before any work
    elif getattr(args, "dask", False):
        scheduler = LOCAL_DASK
    cache = getattr(args, "cache", None)
    if cache is not None:
        cache = Path(os.path.abspath(cache))  # workers may run elsewhere
    return Runner(jobs=getattr(args, "jobs", None), scheduler=scheduler, cache=cache, progress=progress,
                  keep_going=bool(getattr(args, "keep_going", False)))
