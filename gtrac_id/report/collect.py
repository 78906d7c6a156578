"""Read the logs of a report, measure them, pair real with twin, and simulate missing twins.

Every log is decoded twice: once by :func:`gtrac_id.analysis.logdata.read_log_data`
(the samples the metrics and figures use) and once through the decode command's own
stream (:class:`gtrac_id.decoding.pipeline.ChannelStream`) for its summary (frame accounting,
node table, bus health), so that the report shows exactly what ``gtrac-id decode
--summary-json`` would.

Pairing: a log is ``twin`` when the manifest says so, else ``real`` (logs without a
label count as real).  Each real log takes the first unused twin of the same test and
setpoints (:func:`gtrac_id.analysis.comparison.same_test`; ``other`` logs pair only by
the same manifest name).  A real log left without a twin gets one simulated on the fly
when a params file is given: the model replays the log's commands from the state it
starts in, on its time base (:func:`gtrac_id.sim.logs.write_replay_log`, what
``gtrac-id simulate --replay`` does), and the twin inherits the real log's manifest
entry (test, kind, window) with the kind set to ``twin``.  Like the reading, the
replays run through the runner (``--jobs``, Dask), one task per real log, with the
same results in the same order as one after another.  On a cluster each worker writes
the twins it simulates under the report's work folder path on its own machine.
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Callable, Sequence

from tqdm import tqdm

from gtrac_id.analysis.comparison import compare_entries, same_test
from gtrac_id.analysis.logdata import LogData, read_log_data
from gtrac_id.analysis.metrics import expand_log_args, log_metrics
from gtrac_id.can.dbc import load_database
from gtrac_id.decoding.pipeline import ChannelStream, shared_database
from gtrac_id.errors import GtracError, UsageError
from gtrac_id.manifest import Manifest, ManifestEntry, find_manifest, load_manifest
from gtrac_id.fleet.runner import LogFailure
from gtrac_id.model.params import load_params
from gtrac_id.report.tolerances import Check, comparison_checks, resolve_tolerances
from gtrac_id.sim.logs import write_replay_log

__all__ = ["LogRecord", "Pair", "Collection", "TEST_ORDER", "decode_summary", "collect"]

#: The order of the study's tests in the report (others follow by name).
TEST_ORDER = ("turn_10_10", "turn_20_0", "turn_35_0", "turn_20_-6", "turn_35_-12", "min_turn_radius", "acceleration")
_KIND_ORDER = {"turn": 0, "min_turn_radius": 1, "acceleration": 2, "other": 3}


@dataclass
class LogRecord:
    """One log of the report.

    Attributes
    ----------
    path : str
        As given (or the simulated twin's file).
    kind : str
        ``real`` or ``twin``.
    data : LogData
    entry : dict
        Its ``gtrac-id/metrics/1`` entry (:func:`gtrac_id.analysis.metrics.log_metrics`).
    summary : dict
        Its decode summary (frame accounting, ``nodes``, ``messages``, ``transport``).
    simulated_from : str or None
        For a twin simulated on the fly: the real log whose commands it replays.
    manifest_entry : ManifestEntry or None
    """

    path: str
    kind: str
    data: LogData
    entry: dict
    summary: dict
    simulated_from: str | None = None
    manifest_entry: ManifestEntry | None = None

    @property
    def test(self) -> str:
        return self.entry["test"]

    @property
    def name(self) -> str:
        """The test's name, or the log's file name for unnamed ``other`` logs."""
        return self.entry["name"] or Path(self.path).name


@dataclass
class Pair:
    """A real log, its twin (None when there is none) and their comparison."""

    real: LogRecord
    twin: LogRecord | None = None
    comparison: dict | None = None
    checks: list[Check] = field(default_factory=list)
    note: str | None = None  # why there is no twin or no comparison

    @property
    def test(self) -> str:
        return self.real.test

    @property
    def name(self) -> str:
        return self.real.name


@dataclass
class Collection:
    """Everything the report is made of."""

    records: list[LogRecord]
    pairs: list[Pair]
    unmatched_twins: list[LogRecord]
    manifest: Manifest | None
    params_file: Any = None  # gtrac_id.model.params.ParamsFile
    params_path: Path | None = None
    tolerances: dict[str, float] = field(default_factory=dict)

    def pairs_of(self, *tests: str) -> list[Pair]:
        """The pairs whose real log holds one of these test kinds, in report order."""
        return [p for p in self.pairs if p.test in tests]


def decode_summary(path: str | Path, database: Any = None) -> dict:
    """The decode summary of a log, as ``gtrac-id decode --summary-json`` writes it."""
    stream = ChannelStream(path, database=database)
    for _ in stream.iter_parts():  # rows are not assembled: only the summary is kept
        pass
    return stream.summary or {}


def _order_key(p: Pair) -> tuple:
    name = p.name
    rank = TEST_ORDER.index(name) if name in TEST_ORDER else len(TEST_ORDER)
    return (_KIND_ORDER.get(p.test, 9), rank, name, p.real.path)


def _pairs_by_test(a: dict, b: dict) -> bool:
    if a["test"] == "other":
        return b["test"] == "other" and a["name"] is not None and a["name"] == b["name"]
    return same_test(a, b)


def _measure(path: str, kind: str | None, man: Manifest | None, params: Any, database: Any,
             simulated_from: str | None = None, cache: Any = None) -> LogRecord:
    # ``cache``: a gtrac_id.fleet.cache.DecodeCache that holds (or keeps) both decodes of the log.
    if database is None:
        database = shared_database()  # once per process (a pool's or Dask's worker)
    data = read_log_data(path) if cache is None else cache.log_data(path)
    entry = log_metrics(path, manifest=man, params=params, data=data)
    m_entry = man.entry_for(path) if man is not None else None
    summary = decode_summary(path, database) if cache is None else cache.summary(path, database=database)
    return LogRecord(path=path, kind=kind or entry["kind"] or "real", data=data, entry=entry,
                     summary=summary, simulated_from=simulated_from, manifest_entry=m_entry)


def _simulate_twin(item: tuple[str, int, ManifestEntry | None], *, pf: Any, workdir: Path,
                   man: Manifest | None) -> LogRecord | str:
    """The twin of a real log simulated from the params file by replaying its commands.

    ``item`` is (real log, index, its manifest entry); the work of one log, run by a
    :class:`~gtrac_id.fleet.runner.Runner` (another process, or a Dask worker: ``workdir``
    is created where it runs).  Returns the twin's record, or why there is none (a
    GtracError of the replay, one line).
    """
    real_path, index, base = item
    out = Path(workdir) / f"{index:03d}_{Path(real_path).name.split('.')[0]}.twin.blf"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_replay_log(out, real_path, pf.params, model=pf.model or "dynamic-linear", transmission=pf.transmission,
                         engine=pf.engine)
        twin_entry = (dataclasses.replace(base, log=out, kind="twin") if base is not None
                      else ManifestEntry(log=out, kind="twin"))
        if man is not None:
            man = dataclasses.replace(man, entries=man.entries + (twin_entry,))
        else:
            man = Manifest(path=Path(workdir) / "manifest.yaml", entries=(twin_entry,))
        return _measure(str(out), "twin", man, pf.params, None, simulated_from=real_path)
    except GtracError as exc:
        return f"no twin simulated: {exc}"


def collect(paths: Sequence[str | Path], *, params: str | Path | None = None, manifest: Any = None,
            tolerances: dict[str, float] | None = None, workdir: Path | None = None,
            progress: bool | None = None, runner: Any = None) -> Collection:
    """Read, measure and pair the logs of a report.

    Parameters
    ----------
    paths : sequence of str or Path
        Log files, or folders searched recursively.
    params : str or Path, optional
        A ``gtrac-id/params/1`` file: the lever arm and wheelbase of the metrics, and the
        parameters of twins simulated for real logs that have none.
    manifest : str, Path or Manifest, optional
        Default: the manifest beside the logs (:func:`gtrac_id.manifest.find_manifest`).
    tolerances : dict, optional
        Every tolerance (:func:`gtrac_id.report.tolerances.resolve_tolerances`).
    workdir : Path, optional
        Where simulated twins are written (required when they are needed).
    progress : bool, optional
        A tqdm bar (default: when stderr is a terminal).
    runner : gtrac_id.fleet.runner.Runner, optional
        Reads and measures the logs in parallel (``--jobs``, Dask) and through its decode
        cache; default: one after another in this process.

    Returns
    -------
    Collection
    """
    tol = resolve_tolerances(tolerances)
    logs = expand_log_args(paths)
    man = _resolve_manifest(manifest, logs)
    pf = load_params(params) if params is not None else None
    p_obj = pf.params if pf is not None else None
    database = load_database()
    work = _Work(runner=runner, show=sys.stderr.isatty() if progress is None else progress)
    if runner is None:
        records = work.map(partial(_measure, kind=None, man=man, params=p_obj, database=database), logs,
                           desc="reading logs")
    else:
        records = work.map(partial(_measure, kind=None, man=man, params=p_obj, database=None,
                                   cache=runner.decode_cache()), logs, desc="reading logs")
    reals = [r for r in records if r.kind == "real"]
    twins = [r for r in records if r.kind == "twin"]
    pairs, used = _pair(reals, twins)
    lonely = [p for p in pairs if p.twin is None]
    if lonely and pf is not None:
        if workdir is None:
            raise UsageError("simulated twins need a work folder")
        records.extend(_simulate_missing_twins(lonely, work, pf=pf, workdir=workdir, man=man))
    for p in pairs:
        _compare_pair(p, tol)
    pairs.sort(key=_order_key)
    return Collection(records=records, pairs=pairs, unmatched_twins=[t for i, t in enumerate(twins) if i not in used],
                      manifest=man, params_file=pf, params_path=None if params is None else Path(params),
                      tolerances=tol)


@dataclass(frozen=True)
class _Work:
    """How the logs' tasks run: through the runner (``--jobs``, Dask), or one after another
    in this process with a tqdm bar when ``show``."""

    runner: Any = None
    show: bool = False

    def map(self, task: Callable, items: Sequence, *, desc: str) -> list:
        if self.runner is None:
            return [task(it) for it in tqdm(items, unit="log", desc=desc, disable=not self.show, file=sys.stderr)]
        return self.runner.map(task, items, desc=desc)


def _resolve_manifest(manifest: Any, logs: list[str]) -> Manifest | None:
    """The report's manifest: the one given (object or path), else the one beside the logs."""
    if isinstance(manifest, Manifest):
        return manifest
    if manifest is not None:
        return load_manifest(manifest)
    found = find_manifest(logs)
    return load_manifest(found) if found is not None else None


def _pair(reals: list[LogRecord], twins: list[LogRecord]) -> tuple[list[Pair], set[int]]:
    """Each real log with the first unused twin of the same test; the indices of the twins used."""
    used: set[int] = set()
    pairs: list[Pair] = []
    for r in reals:
        k = next((i for i, t in enumerate(twins) if i not in used and _pairs_by_test(r.entry, t.entry)), None)
        if k is not None:
            used.add(k)
        pairs.append(Pair(real=r, twin=None if k is None else twins[k]))
    return pairs, used


def _simulate_missing_twins(lonely: list[Pair], work: _Work, *, pf: Any, workdir: Path,
                            man: Manifest | None) -> list[LogRecord]:
    """Simulate the twin of every real log in ``lonely`` (set as its ``twin``, or why there
    is none as its ``note``); the twins' records."""
    task = partial(_simulate_twin, pf=pf, workdir=workdir, man=man)
    items = [(p.real.path, i, p.real.manifest_entry) for i, p in enumerate(lonely)]
    # each twin is a replay of seconds: in parallel like the reading
    twins_made = work.map(task, items, desc="simulating twins")
    made_records = []
    for p, made in zip(lonely, twins_made):
        if isinstance(made, LogFailure):  # --keep-going: a bug of one replay
            made = f"no twin simulated: {made.error}"
        if isinstance(made, str):
            p.note = made
            continue
        p.twin = made
        made_records.append(p.twin)
    return made_records


def _compare_pair(p: Pair, tol: dict[str, float]) -> None:
    """The comparison and checks of a pair, or the note why there are none."""
    if p.twin is None:
        if p.note is None:
            p.note = "no twin log of this test and setpoints (--params simulates one)"
        return
    try:
        p.comparison = compare_entries(p.real.data, p.real.entry, p.twin.data, p.twin.entry)
    except UsageError as exc:
        p.note = f"not compared: {exc}"
        return
    p.checks = comparison_checks(p.comparison, tol)
