"""``gtrac-id decode``: logs -> canonical channels (parquet or CSV) and a summary."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import replace
from functools import partial
from pathlib import Path

from gtrac_id.errors import UsageError
from gtrac_id.fleet.cache_keys import CACHE_COMPRESSION, CacheIndex
from gtrac_id.fleet.runner import LogFailure, add_runner_arguments, runner_from_args

# The decode pipeline, the runner's tasks and the dataset are imported inside the
# functions that use them, on purpose: `gtrac-id decode --help` and the CLI's start-up
# do not pay for them.

#: The files are closed when run() returns: the CLI may end the process without the
#: interpreter's teardown (see gtrac_id.cli._exit_now).
EXIT_WITHOUT_TEARDOWN = True

COUNT_KEYS = ("records", "frames", "decoded_frames", "transport_frames", "unknown_frames", "malformed_records")


def build_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Decode CAN logs (candump, ASC, BLF, TRC, CSV, MF4, MCAP, any of them .gz) "
        "with the G-trac ISOBUS DBC into canonical channels.",
    )
    p.add_argument("logs", nargs="+", type=Path, metavar="LOG", help="log files, or folders searched recursively")
    p.add_argument("-o", "--output", type=Path,
                   help="OUT.parquet, OUT.csv or OUT.mcap (Foxglove); with several logs, or with --dataset, a folder")
    p.add_argument(
        "--rate",
        default=None,
        type=_rate,
        help="'native' (one row per decoded message sample, default) or a grid rate in Hz, at most 10000 "
        "(a 1 Mbit/s CAN bus carries at most about 8000 frames/s: a finer grid only interpolates)",
    )
    p.add_argument("--summary-json", type=Path, metavar="S.json", help="write the summary (frame accounting, nodes, bus health) here")
    p.add_argument("--dbc", type=Path, action="append", default=[], metavar="FILE", help="extra DBC adding or overriding messages (repeatable)")
    p.add_argument("--channel", metavar="NAME", help="keep only this bus of a multi-bus log (e.g. can0, 1)")
    p.add_argument("--source", action="append", default=[], metavar="PGN=SA", help="take PGN's channels only from source address SA (repeatable)")
    p.add_argument("--output-format", choices=("parquet", "csv", "mcap"), default="parquet",
                   help="file type when -o is a folder")
    p.add_argument("--dataset", action="store_true",
                   help="write one parquet dataset under the -o folder, partitioned vehicle=/date=/test= (Hive style; "
                   "pandas and dask.dataframe read the folder directly)")
    p.add_argument("--manifest", type=Path, metavar="M.yaml",
                   help="with --dataset: the manifest giving each log's vehicle and test (default: the one beside "
                   "the logs, if any)")
    p.add_argument(
        "--compression",
        choices=("lz4", "snappy", "zstd", "gzip", "none"),
        default="lz4",
        help="parquet codec (default lz4, the fastest measured)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="print no summary on stdout")
    add_runner_arguments(p, cache=True, keep_going=True)
    return p


def _rate(text: str) -> float | None:
    """The argparse type of --rate: None for 'native', else a rate in Hz in (0,
    :data:`~gtrac_id.bus.channels.MAX_GRID_RATE_HZ`] (10 kHz, above any CAN bus's frame rate)."""
    from gtrac_id.bus.channels import MAX_GRID_RATE_HZ

    if text.lower() == "native":
        return None
    try:
        rate = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'native' or a rate in Hz, not {text!r}") from None
    if not math.isfinite(rate) or rate <= 0:
        raise argparse.ArgumentTypeError(f"the rate must be a positive number of Hz, not {text!r}")
    if rate > MAX_GRID_RATE_HZ:
        raise argparse.ArgumentTypeError(f"at most {MAX_GRID_RATE_HZ:g} Hz (a CAN bus carries at most about "
                                         f"8000 frames/s), not {text!r}")
    return rate


def _output_paths(logs: list[Path], output: Path | None, fmt: str) -> list[Path | None]:
    if output is None:
        return [None] * len(logs)
    # a file that exists and is no folder (a device such as /dev/null, a name without a
    # suffix) is the output of a single log, in --output-format
    existing_file = output.exists() and not output.is_dir()
    folder = len(logs) > 1 or output.is_dir() or str(output).endswith(("/", "\\")) or (
        output.suffix == "" and not existing_file)
    if not folder:
        return [output]
    if existing_file:
        raise UsageError("with several logs, -o must name a folder", output)
    stems = [_stem(log) for log in logs]
    if len(set(stems)) == len(stems):
        return [output / f"{stem}.{fmt}" for stem in stems]
    # Names collide (real/turn_20_0.blf and twin/turn_20_0.blf): keep the folders below
    # the logs' common parent, so that every output says which log it came from.
    parents = [Path(os.path.abspath(log)).parent for log in logs]
    root = Path(os.path.commonpath([str(p) for p in parents]))
    paths = [output / parent.relative_to(root) / f"{stem}.{fmt}" for parent, stem in zip(parents, stems)]
    if len(set(paths)) < len(paths):  # x.log beside x.blf: keep the whole name
        paths = [output / parent.relative_to(root) / f"{log.name}.{fmt}" for parent, log in zip(parents, logs)]
    return paths


def _stem(log: Path) -> str:
    """A log's name without its format suffix (and ``.gz``): run_01.gen.asc.gz -> run_01.gen."""
    name = log.name[:-3] if log.name.lower().endswith(".gz") else log.name
    return Path(name).stem or name


def _print_summary(s: dict, out) -> None:
    span = s.get("time_span_s") or {}
    print(f"{s['log']} ({s['format']}): {span.get('duration', 0.0):.1f} s", file=out)
    print("  " + "  ".join(f"{k}={s[k]}" for k in COUNT_KEYS), file=out)
    nodes = ", ".join(f"0x{n['address']:02X}" for n in s.get("nodes", []))
    print(f"  nodes claimed: {nodes or 'none seen'}", file=out)
    for m in s.get("messages", []):
        flags = []
        for key in ("gaps", "dropped_frames", "counter_jumps", "checksum_failures"):
            if m.get(key):
                flags.append(f"{key}={m[key]}")
        period = m.get("period_s")
        ptxt = f"{period * 1000:.0f} ms" if period else "-"
        print(f"  {m['name']:<32} SA 0x{m['source_address']:02X} {m['samples']:>8} samples  period {ptxt:>7}  {' '.join(flags)}", file=out)


def run(args: argparse.Namespace) -> int:
    from gtrac_id.can.discover import find_logs
    from gtrac_id.decoding.options import DecodeOptions, parse_source_option
    from gtrac_id.outputs import check_not_input, protect_inputs, replace_atomically

    rate = args.rate
    logs = find_logs(args.logs)
    sources = dict(parse_source_option(s) for s in args.source)
    options = DecodeOptions(dbc=tuple(args.dbc), channel=args.channel, sources=sources)
    runner = runner_from_args(args)
    if args.dataset:
        from gtrac_id.fleet.dataset import decode_to_dataset
        from gtrac_id.fleet.tasks import log_labels

        root = _dataset_root(args, rate)
        manifest = _manifest(args)
        items = list(zip(logs, log_labels(logs)))
        outputs = []

        def task():
            return partial(decode_to_dataset, root=root, options=options, manifest=manifest,
                           cache=runner.decode_cache(), compression=args.compression, base=os.getcwd())
    else:
        outputs = _output_paths(logs, args.output, args.output_format)
        if any(o is not None and o.suffix.lower() == ".mcap" for o in outputs) and rate is not None:
            raise UsageError("MCAP holds the native-rate samples: --rate HZ is for parquet and CSV")
        items = list(zip(logs, outputs))

        def task():
            # deferred: the decode path (numpy, pyarrow: 0.2 s), for the logs the cache lacks
            from gtrac_id.fleet.tasks import decode_log

            return partial(decode_log, rate_hz=rate, options=options, compression=args.compression,
                           cache=runner.decode_cache(), base=os.getcwd(), kind=f".{args.output_format}")
    inputs = [*logs, *args.dbc, args.manifest]
    # no output may be an input (the same file, also through links): one line, before any work
    for out in [*outputs, args.summary_json]:
        if out is not None:
            check_not_input(out, inputs)
    # every output a native-rate parquet file in the cache's codec (or none: the summary)
    copies = (not args.dataset and rate is None and args.compression == CACHE_COMPRESSION
              and all(o is None or o.suffix.lower() == ".parquet" for o in outputs))
    results = _map_decodes(runner, task, items, options, copies=copies)
    summaries = [r for r in results if not isinstance(r, LogFailure)]
    if args.dataset:
        from gtrac_id.fleet.dataset import update_index

        update_index(root, {label: r["dataset"]["file"] for (_, label), r in zip(items, results)
                            if not isinstance(r, LogFailure)})
    failures = [r for r in results if isinstance(r, LogFailure)]
    for log, summary in zip(logs, results):
        if isinstance(summary, LogFailure):
            print(f"error: {_failure_text(summary.error)}", file=sys.stderr)
            continue
        if summary.get("stopped"):
            print(f"warning: {log}: {summary['stopped']}; decoded what it holds", file=sys.stderr)
        if not args.quiet:
            _print_summary(summary, sys.stdout)
    if args.summary_json is not None:
        doc = summaries[0] if len(results) == 1 and summaries else {
            **{k: sum(s[k] for s in summaries) for k in COUNT_KEYS},
            "logs": summaries,
        }
        if failures:
            doc["failed"] = [{"log": f.path, "error": _failure_text(f.error)} for f in failures]
        with protect_inputs(inputs):
            replace_atomically(args.summary_json, json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return 2 if failures else 0


def _failure_text(error: BaseException) -> str:
    from gtrac_id.outputs import os_error_line

    return os_error_line(error) if isinstance(error, OSError) else str(error)


def _map_decodes(runner, task, items: list, options, *, copies: bool) -> list:
    """Run ``task()`` (the per-log function, made on first need) on every (log, output)
    item, in the order of ``items``: logs the cache holds in this process (a copy of
    their outputs costs less than starting a pool), the rest on the runner; a folder too
    small for a pool decodes in this process too (cheap, fleet.runner.pool_pays).

    ``copies``: the outputs are native-rate parquet files (suffix ``.parquet``) in the
    cache's codec, or none, so that a hit is a copy of the cached table
    (:meth:`~gtrac_id.fleet.cache_keys.CacheIndex.copy_hit`), which needs neither numpy
    nor the decode path: a run whose logs are all in the cache never imports them."""
    if runner.cache is None or runner.scheduler is not None:
        return runner.map(task(), items, desc="decode", cheap=True)
    index = CacheIndex(runner.cache)
    here = replace(runner, jobs=1)
    if copies:
        done = here.map(partial(index.copy_hit, options=options), items, desc="decode (cached)")
        hit = [r is not None for r in done]
        done = iter([r for r in done if r is not None])
    else:
        hit = [index.has_channels(log, options) for log, _ in items]
        done = iter(here.map(task(), [it for it, h in zip(items, hit) if h], desc="decode (cached)")
                    if any(hit) else [])
    rest = [it for it, h in zip(items, hit) if not h]
    decoded = iter(runner.map(task(), rest, desc="decode", cheap=True) if rest else [])
    return [next(done) if h else next(decoded) for h in hit]


def _dataset_root(args: argparse.Namespace, rate: float | None) -> Path:
    if args.output is None:
        raise UsageError("--dataset needs -o OUT/, the dataset's folder")
    if rate is not None:
        raise UsageError("--dataset holds the native-rate samples: drop --rate")
    if args.output_format != "parquet":
        raise UsageError("--dataset is parquet: drop --output-format")
    if args.output.exists() and not args.output.is_dir():
        raise UsageError("--dataset needs -o to name a folder", args.output)
    return Path(args.output)


def _manifest(args: argparse.Namespace):
    from gtrac_id.manifest import find_manifest, load_manifest

    path = args.manifest if args.manifest is not None else find_manifest(args.logs)
    return None if path is None else load_manifest(path)
