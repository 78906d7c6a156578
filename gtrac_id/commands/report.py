"""``gtrac-id report``: the HTML (and PDF) validation report of real against twin logs.

The work is :func:`gtrac_id.report.build_report`.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from gtrac_id.fleet.runner import LOCAL_DASK, add_runner_arguments, runner_from_args

# The report's stages (gtrac_id.report: matplotlib, the model) are imported inside the
# functions that use them, on purpose: importing this module stays cheap (the CLI
# imports only the command that runs; `--help` still imports gtrac_id.report for the
# tolerances' help).

__all__ = ["build_parser", "run"]


def build_parser(prog: str) -> argparse.ArgumentParser:
    from gtrac_id.report.tolerances import DEFAULT_TOLERANCES, TOLERANCE_HELP, tolerance_option

    # argparse %-formats every help string: a '%' of the text must be '%%'
    tol = "; ".join(f"{k}={v:g} ({TOLERANCE_HELP[k]})" for k, v in DEFAULT_TOLERANCES.items()).replace("%", "%%")
    p = argparse.ArgumentParser(
        prog=prog,
        description="Write one self-contained HTML validation report of real against twin logs (figures embedded, "
        "no network needed to view it): a pass/fail summary, Table 1 of the turn tests, each test's axle angles, "
        "paths, fitted circles and heading error, the minimum turn radius, the acceleration test, the fitted "
        "parameters (with --params) and the frame accounting and node table of every log. Real and twin logs are "
        "paired by test and setpoints; logs the manifest does not label count as real, and with --params each "
        "real log without a twin gets one simulated by replaying its commands.",
    )
    p.add_argument("logs", nargs="+", metavar="PATH", help="log files, or folders searched recursively")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="OUT.html", help="the HTML report to write")
    p.add_argument("--pdf", action="store_true", help="also write the same content as OUT.pdf beside the HTML")
    p.add_argument("--params", type=Path, metavar="params.json",
                   help="a gtrac-id/params/1 file (e.g. from gtrac-id fit): parameter section, lever arm, and the "
                   "parameters of twins simulated for real logs without one")
    p.add_argument("--manifest", type=Path, metavar="M.yaml",
                   help="a gtrac-id/manifest/1 file (default: the one beside the logs, if any)")
    p.add_argument("--tolerance", action="append", default=[], metavar="NAME=VALUE", type=tolerance_option,
                   help=f"a pass/fail tolerance (repeatable). Defaults: {tol}")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars and no closing line")
    add_runner_arguments(p, cache=True)
    return p


def run(args: argparse.Namespace) -> int:
    from gtrac_id.report import build_report, parse_tolerances

    tolerances = parse_tolerances(args.tolerance)
    progress = False if args.quiet else None
    runner = runner_from_args(args, progress=progress)
    logs = args.logs
    if runner.scheduler is not None and runner.scheduler != LOCAL_DASK:
        # Workers of a cluster run elsewhere: give them the logs' absolute paths.
        logs = [os.path.abspath(p) for p in logs]
    out = build_report(logs, args.output, params=args.params, manifest=args.manifest, pdf=args.pdf,
                       tolerances=tolerances, progress=progress, runner=runner)
    if not args.quiet:
        extra = f" and {out.with_suffix('.pdf')}" if args.pdf else ""
        print(f"wrote {out}{extra}", file=sys.stderr)
    return 0
