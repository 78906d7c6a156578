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

__all__ = ["build_parser", "run", "format_comparison", "format_alignment"]

#: A log time at or above this (s, 1973) is an epoch clock; below, a clock from the
#: logger's start (ASC, TRC, a logger without a real-time clock).
_EPOCH_MIN_S = 1e8
#: Offsets up to this (s, a day) between clocks of one kind are printed as they are.
_PLAIN_OFFSET_S = 86400.0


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
    p.add_argument("--track-m", metavar="T[,REAR]", help="track width for the ISO 789-3 turning diameter, m")
    return p


def _f(v, spec: str = "9.3f") -> str:
    return f"{'-':>{spec.split('.')[0]}}" if v is None else format(v, spec)


def _clock_kind(t: float) -> str:
    return "epoch" if abs(t) >= _EPOCH_MIN_S else "from zero"


def format_alignment(c: dict) -> str:
    """How the twin was put on the real log's time line, in words.

    ``time_offset_s`` (real time = twin time + offset) is the exact offset between the
    two clocks, which may be anything: epoch seconds against seconds from zero, or hours
    apart.  The text gives it as it is only when both logs have the same kind of clock
    and it is under a day; otherwise it names the clocks.  It always gives the lag that
    is left after the two test spans' starts (``span_s[0]``: the first frame of the held
    commands, the full-throttle step, the log's start) are lined up, which is small:
    how far ahead of or behind the real log the twin runs.

    Returns
    -------
    str
        E.g. ``aligned by yaw_rate: real clock epoch, twin clock from zero; from the test
        start the twin runs 0.012 s ahead of the real log``.
    """
    off = c["time_offset_s"]
    r0, t0 = float(c["real"]["span_s"][0]), float(c["twin"]["span_s"][0])
    kinds = _clock_kind(r0), _clock_kind(t0)
    if kinds[0] == kinds[1] and abs(off) < _PLAIN_OFFSET_S:
        clocks = f"real time = twin time {'-' if off < 0 else '+'} {abs(off):.3f} s"
    elif kinds[0] != kinds[1]:
        clocks = f"real clock {kinds[0]}, twin clock {kinds[1]}"
    else:
        clocks = f"the clocks are {abs(off) / 86400.0:.1f} days apart"
    # The real log's events come this much later after its test start than the twin's:
    # the twin runs ahead by it (behind when negative).
    lag = (off - r0) + t0
    if abs(lag) < 0.0005:
        rel = "from the test start the twin runs in step with the real log"
    else:
        rel = f"from the test start the twin runs {abs(lag):.3f} s {'ahead of' if lag > 0 else 'behind'} the real log"
    return f"aligned by {c['alignment']}: {clocks}; {rel}"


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
    manifest = args.manifest
    if manifest is None and not args.no_manifest:
        manifest = find_manifest(reals + twins)
    if folders[0]:
        doc = compare_sets(reals, twins, manifest=manifest, params=args.params, track_m=track)
    else:
        c = compare_logs(args.real, args.twin, manifest=manifest, params=args.params, track_m=track)
        doc = {"schema": COMPARE_SCHEMA, "comparisons": [c], "unmatched": {"real": [], "twin": []}}
    if args.json is not None:
        write_json_document(doc, args.json, f"{len(doc['comparisons'])} comparisons")
        return 0
    blocks = [format_comparison(c) for c in doc["comparisons"]]
    for side in ("real", "twin"):
        for log in doc["unmatched"][side]:
            blocks.append(f"{log}: no {'twin' if side == 'real' else 'real'} log of the same test")
    print("\n\n".join(blocks) if blocks else "no logs of the same test to compare")
    return 0
