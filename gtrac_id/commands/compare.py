"""``gtrac-id compare``: a real and a twin log (or folders of them), test by test.

Prints the validation study's Table 1 (setpoint, real mean, twin mean, difference and
percentage difference per axle), the heading error after time alignment, and the radius
and acceleration differences; ``--json`` writes the ``gtrac-id/compare/1`` document.
The work is :mod:`gtrac_id.analysis.comparison`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gtrac_id.commands._output import write_json_document

# The comparison (gtrac_id.analysis) is imported inside the functions that use it, on
# purpose: `gtrac-id compare --help` and the CLI's start-up do not pay for it.

__all__ = ["build_parser", "run", "format_comparison", "format_alignment"]


def _track(text: str) -> str:
    from gtrac_id.analysis.metrics import parse_track
    from gtrac_id.argtypes import checked_by

    return checked_by(parse_track, "--track-m")(text)


def build_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Compare a real log with a twin log of the same test: Table 1 (mean axle angles), heading "
        "RMSE after aligning the yaw rates, turn radius and acceleration differences. With two folders, every "
        "real log is paired with the twin log of the same test and setpoints. Percentage differences are "
        "100 (twin - real) / |real|.",
    )
    p.add_argument("real", metavar="REAL", help="the real tractor's log (or a folder of them)")
    p.add_argument("twin", metavar="TWIN", help="the twin's log of the same test (or a folder of them)")
    p.add_argument("--json", nargs="?", const="-", metavar="OUT.json",
                   help="write the gtrac-id/compare/1 document (to stdout without a file name)")
    p.add_argument("--manifest", type=Path, metavar="M.yaml", help="a gtrac-id/manifest/1 file (default: beside the logs)")
    p.add_argument("--no-manifest", action="store_true", help="do not look for a manifest beside the logs")
    p.add_argument("--params", type=Path, metavar="P.json", help="lever arm and wheelbase (rear-axle radius, ISO 789-3)")
    p.add_argument("--track-m", metavar="T[,REAR]", type=_track, help="track width for the ISO 789-3 turning diameter, m")
    return p


def _f(v, spec: str = "9.3f") -> str:
    return f"{'-':>{spec.split('.')[0]}}" if v is None else format(v, spec)


def format_alignment(c: dict) -> str:
    """How the twin was put on the real log's time line, in words
    (:func:`gtrac_id.analysis.comparison.alignment_text`)."""
    from gtrac_id.analysis.comparison import alignment_text

    return alignment_text(c)


def format_comparison(c: dict) -> str:
    """One comparison as text: Table 1, heading, the other figures."""
    lines = [f"{c['name'] or c['test']}: {c['real']['log']} (real) vs {c['twin']['log']} (twin)"]
    if c["table1"]:
        lines.append(f"  {'axle':<6} {'setpoint':>9} {'real mean':>9} {'twin mean':>9} {'diff deg':>9} {'diff %':>9}")
        for r in c["table1"]:
            lines.append(f"  {r['axle']:<6} {_f(r['setpoint_deg'], '9.2f')} {_f(r['real_mean_deg'])} "
                         f"{_f(r['twin_mean_deg'])} {_f(r['difference_deg'], '+9.3f')} {_f(r['difference_pct'], '+9.2f')}")
    if c["heading_rmse_deg"] is not None:
        lines.append(f"  heading: RMSE {c['heading_rmse_deg']:.3f} deg, max {c['heading_max_error_deg']:.3f} deg, "
                     f"mean {c['heading_mean_error_deg']:+.3f} deg over {c['heading_samples']} samples")
    if c["time_offset_s"] is not None:
        lines.append(f"  {format_alignment(c)}")
    rows = [(k, r) for k, r in c["figures"].items() if r["real"] is not None or r["twin"] is not None]
    if rows:
        width = max(len(k) for k, _ in rows)
        lines.append(f"  {'figure':<{width}} {'real':>11} {'twin':>11} {'diff':>11} {'diff %':>9}")
        for k, r in rows:
            lines.append(f"  {k:<{width}} {_f(r['real'], '11.4f')} {_f(r['twin'], '11.4f')} "
                         f"{_f(r['difference'], '+11.4f')} {_f(r['difference_pct'], '+9.2f')}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from gtrac_id.analysis.comparison import COMPARE_SCHEMA, compare_logs, compare_sets
    from gtrac_id.analysis.metrics import expand_log_args, parse_track
    from gtrac_id.errors import UsageError
    from gtrac_id.manifest import find_manifest

    track = parse_track(args.track_m)
    if track is not None and args.params is None:
        raise UsageError("--track-m needs --params (the lever arm and wheelbase place the wheels)")
    folders = Path(args.real).is_dir(), Path(args.twin).is_dir()
    if folders[0] != folders[1]:
        raise UsageError("give two log files or two folders, not one of each")
    reals, twins = expand_log_args([args.real]), expand_log_args([args.twin])
    if args.json not in (None, "-"):
        from gtrac_id.outputs import check_not_input

        check_not_input(args.json, [*reals, *twins, args.params, args.manifest])  # before the work
    manifest = args.manifest
    if manifest is None and not args.no_manifest:
        manifest = find_manifest(reals + twins)
    if folders[0]:
        doc = compare_sets(reals, twins, manifest=manifest, params=args.params, track_m=track)
    else:
        c = compare_logs(args.real, args.twin, manifest=manifest, params=args.params, track_m=track)
        doc = {"schema": COMPARE_SCHEMA, "comparisons": [c], "unmatched": {"real": [], "twin": []}}
    if args.json is not None:
        from gtrac_id.outputs import protect_inputs

        with protect_inputs([*reals, *twins, args.params, manifest if isinstance(manifest, (str, Path)) else None]):
            write_json_document(doc, args.json, f"{len(doc['comparisons'])} comparisons")
        return 0
    blocks = [format_comparison(c) for c in doc["comparisons"]]
    for side in ("real", "twin"):
        for log in doc["unmatched"][side]:
            blocks.append(f"{log}: no {'twin' if side == 'real' else 'real'} log of the same test")
    print("\n\n".join(blocks) if blocks else "no logs of the same test to compare")
    return 0
