"""``gtrac-id metrics``: find the test in each log and compute its validation metrics.

Writes the ``gtrac-id/metrics/1`` document (``--json``), or prints a table.  The work is
:func:`gtrac_id.analysis.metrics.metrics_document`.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from gtrac_id.commands._output import write_json_document
from gtrac_id.fleet.runner import add_runner_arguments, runner_from_args

# The metrics (gtrac_id.analysis) are imported inside the functions that use them, on
# purpose: `gtrac-id metrics --help` and the CLI's start-up do not pay for them.

__all__ = ["build_parser", "run", "format_table"]


def _track(text: str) -> str:
    from gtrac_id.analysis.metrics import parse_track
    from gtrac_id.argtypes import checked_by

    return checked_by(parse_track, "--track-m")(text)


def build_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Find the test each log holds (turn, min_turn_radius, acceleration or other) from the "
        "automation computer's commands and compute its metrics: mean axle angles (Table 1), turn radius "
        "from GNSS, time to 90 % of top speed, top speed, engine speed and wheel slip.",
    )
    p.add_argument("logs", nargs="+", metavar="LOG", help="log files, or folders searched recursively")
    p.add_argument("--json", metavar="OUT.json", help="write the gtrac-id/metrics/1 document here ('-': stdout)")
    p.add_argument("--manifest", type=Path, metavar="M.yaml",
                   help="a gtrac-id/manifest/1 file (test names, kinds, window_s overrides); default: the one "
                   "beside the logs, if any")
    p.add_argument("--no-manifest", action="store_true", help="do not look for a manifest beside the logs")
    p.add_argument("--params", type=Path, metavar="P.json",
                   help="a gtrac-id/params/1 file: its antenna lever arm and wheelbase give the rear-axle radius "
                   "and, with --track-m, the ISO 789-3 turning diameter")
    p.add_argument("--track-m", metavar="T[,REAR]", type=_track,
                   help="track width, m (tyre contact centre lines; front,rear if they differ) for the ISO 789-3 "
                   "turning diameter (needs --params)")
    add_runner_arguments(p, cache=True)
    return p


def _fmt(v, spec: str = ".3f") -> str:
    return "-" if v is None else format(v, spec)


def format_table(doc: dict) -> str:
    """The document as a plain text table, one row per log."""
    head = ("log", "test", "name", "window_s", "front cmd", "front mean", "rear cmd", "rear mean",
            "radius m", "t90 s", "top m/s")
    rows = []
    for e in doc["tests"]:
        w = e["window_s"]
        rows.append((
            e["log"], e["test"], e["name"] or "-", f"{w[0]:.2f}..{w[1]:.2f}",
            _fmt(e["front_axle_angle_cmd_deg"], ".2f"), _fmt(e["front_axle_angle_mean_deg"]),
            _fmt(e["rear_axle_angle_cmd_deg"], ".2f"), _fmt(e["rear_axle_angle_mean_deg"]),
            _fmt(e["turn_radius_m"]), _fmt(e["time_to_90pct_top_speed_s"]), _fmt(e["top_speed_mps"]),
        ))
    widths = [max(len(str(r[i])) for r in [head, *rows]) for i in range(len(head))]
    lines = ["  ".join(str(c).ljust(wd) if i < 4 else str(c).rjust(wd) for i, (c, wd) in enumerate(zip(r, widths)))
             for r in [head, *rows]]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from gtrac_id.analysis.metrics import expand_log_args, metrics_document, parse_track
    from gtrac_id.errors import UsageError
    from gtrac_id.manifest import find_manifest

    track = parse_track(args.track_m)
    if track is not None and args.params is None:
        raise UsageError("--track-m needs --params (the lever arm and wheelbase place the wheels)")
    logs = expand_log_args(args.logs)
    if args.json not in (None, "-"):
        from gtrac_id.outputs import check_not_input

        check_not_input(args.json, [*logs, args.params, args.manifest])  # before the work
    manifest = args.manifest
    if manifest is None and not args.no_manifest:
        manifest = find_manifest(logs)
    runner = runner_from_args(args)
    if runner.scheduler is None and runner.cache is None and (runner.jobs == 1 or len(logs) <= 1):
        doc = metrics_document(logs, manifest=manifest, params=args.params, track_m=track)
    else:
        doc = _parallel_document(logs, runner, manifest, args.params, track)
    if args.json is None:
        print(format_table(doc))
        return 0
    from gtrac_id.outputs import protect_inputs

    with protect_inputs([*logs, args.params, manifest if isinstance(manifest, (str, Path)) else None]):
        write_json_document(doc, args.json, f"{len(doc['tests'])} logs")
    return 0


def _parallel_document(logs: list[str], runner, manifest, params, track) -> dict:
    """The document of :func:`metrics_document`, its per-log entries run by ``runner``
    (a pool, Dask, the decode cache): the same entries in the same order."""
    from functools import partial

    from gtrac_id.analysis.metrics import METRICS_SCHEMA, resolve_manifest, resolve_params
    from gtrac_id.fleet.tasks import metrics_entry

    task = partial(metrics_entry, manifest=resolve_manifest(manifest), params=resolve_params(params),
                   track_m=track, cache=runner.decode_cache(), base=os.getcwd())
    return {"schema": METRICS_SCHEMA, "tests": runner.map(task, logs, desc="metrics")}
