"""The report's sections, from a :class:`gtrac_id.report.collect.Collection`.

Order: summary (pass/fail against the tolerances, worst differences), Table 1 of the
five turn tests, one section per turn test, the minimum turn radius, the acceleration
test, other tests, the fitted parameters (with a params file) and the data (frame
accounting and node table of every log).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from gtrac_id import __version__
from gtrac_id.analysis.comparison import alignment_text
from gtrac_id.report.collect import Collection, LogRecord, Pair
from gtrac_id.report.document import FigureBlock, Heading, Para, Section, Table
from gtrac_id.report.figures import (
    draw_acceleration,
    draw_axle_angles,
    draw_heading,
    draw_xy_paths,
    fmt_number,
)
from gtrac_id.report.tolerances import DEFAULT_TOLERANCES, TOLERANCE_HELP, Check

__all__ = [
    "display_path",
    "pct_text",
    "fmt_uncertainty",
    "figures_table",
    "report_checks",
    "input_rows",
    "summary_section",
    "table1_section",
    "turn_sections",
    "min_turn_radius_section",
    "acceleration_section",
    "other_section",
    "data_section",
    "FIGURE_ROWS",
]

#: Rows of a test's figure table: (metrics key, label, unit, decimals, uncertainty key).
FIGURE_ROWS = {
    "turn": (
        ("front_axle_angle_cmd_deg", "front axle command", "deg", 2, None),
        ("front_axle_angle_mean_deg", "front axle mean", "deg", 3, "front_axle_angle_mean_deg_sem"),
        ("rear_axle_angle_cmd_deg", "rear axle command", "deg", 2, None),
        ("rear_axle_angle_mean_deg", "rear axle mean", "deg", 3, "rear_axle_angle_mean_deg_sem"),
        ("turn_radius_m", "turn radius (antenna)", "m", 3, "turn_radius_m_std"),
        ("rear_axle_turn_radius_m", "turn radius (rear-axle centre)", "m", 3, "rear_axle_turn_radius_m_std"),
        ("turning_diameter_iso789_m", "turning diameter (ISO 789-3)", "m", 3, "turning_diameter_iso789_m_std"),
        ("crab_angle_deg", "crab angle", "deg", 3, "crab_angle_deg_sem"),
        ("speed_mean_mps", "mean speed over ground", "m/s", 3, "speed_mean_mps_sem"),
        ("yaw_rate_mean_dps", "mean yaw rate", "deg/s", 3, "yaw_rate_mean_dps_sem"),
        ("circles", "circles in the window", "", 2, None),
    ),
    "acceleration": (
        ("speed_cmd_mps", "speed command", "m/s", 3, None),
        ("top_speed_mps", "top speed (ground)", "m/s", 3, "top_speed_mps_sem"),
        ("time_to_90pct_top_speed_s", "time to 90 % of top speed (ground)", "s", 3, "time_to_90pct_top_speed_s_std"),
        ("wheel_top_speed_mps", "top speed (wheel)", "m/s", 3, "wheel_top_speed_mps_sem"),
        ("wheel_time_to_90pct_top_speed_s", "time to 90 % of top speed (wheel)", "s", 3,
         "wheel_time_to_90pct_top_speed_s_std"),
        ("engine_speed_start_rpm", "engine speed before the step", "rpm", 1, None),
        ("engine_speed_min_rpm", "lowest engine speed under load", "rpm", 1, None),
        ("engine_speed_min_time_s", "time of the lowest engine speed", "s", 3, None),
        ("engine_speed_final_rpm", "final engine speed", "rpm", 1, None),
        ("engine_speed_drop_rpm", "engine speed drop", "rpm", 1, None),
        ("engine_speed_recovery_s", "engine speed recovery", "s", 3, None),
        ("wheel_slip_pct", "wheel slip at top speed", "%", 3, "wheel_slip_pct_std"),
        ("wheel_slip_max_pct", "largest wheel slip while accelerating", "%", 3, None),
    ),
}
FIGURE_ROWS["min_turn_radius"] = FIGURE_ROWS["turn"]

_AXLE_DIGITS, _PCT_DIGITS = 3, 2


def display_path(path: str | Path, base: Path | None = None) -> str:
    """A log's path for display: relative to ``base`` (the current folder) when inside it."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to((base or Path.cwd()).resolve()))
    except ValueError:
        return str(p)


def pct_text(pct: float | None, real: float | None, real_digits: int) -> str:
    """A percentage difference as text; '-' when the real value shows as zero at its precision
    (a percentage of a value that rounds to nothing is noise)."""
    if real is None or fmt_number(abs(real), real_digits).strip("0.") == "":
        return "-"
    return fmt_number(pct, _PCT_DIGITS, sign=True)


def fmt_uncertainty(v: float | None, digits: int) -> str:
    """A standard uncertainty with two significant digits (at least ``digits`` decimals)."""
    if v is None or not math.isfinite(v):
        return "-"
    if v == 0:
        return fmt_number(0.0, digits)
    return fmt_number(v, min(8, max(digits, 1 - int(math.floor(math.log10(abs(v)))))))


def _result(c: Check) -> tuple[str, str]:
    if c.passed is None:
        return "n/a", "na"
    return ("PASS", "pass") if c.passed else ("FAIL", "fail")


def _digits(unit: str) -> int:
    return 1 if unit == "rpm" else 3


def _check_row(c: Check) -> list[str]:
    d = _digits(c.unit)
    ratio = "-" if c.ratio is None else fmt_number(c.ratio, 2)
    return [c.test, c.figure, c.unit, fmt_number(c.real, d), fmt_number(c.twin, d), fmt_number(c.difference, d, sign=True),
            pct_text(c.difference_pct, c.real, d), c.tolerance, ratio, _result(c)[0]]


_CHECK_COLUMNS = ["test", "figure", "unit", "real", "twin", "difference", "difference %", "tolerance",
                  "|diff| / allowed", "result"]


def _checks_table(checks: list[Check], table_id: str, caption: str) -> Table:
    rows = [_check_row(c) for c in checks]
    classes = [[None] * (len(_CHECK_COLUMNS) - 1) + [_result(c)[1]] for c in checks]
    numeric = [False, False, False, True, True, True, True, False, True, False]
    return Table(_CHECK_COLUMNS, rows, id=table_id, caption=caption, numeric=numeric, classes=classes)


def summary_section(coll: Collection, user_tolerances: dict[str, float]) -> Section:
    """Pass/fail of every check, the worst differences, the tolerances, what was not compared."""
    checks = [c for p in coll.pairs for c in p.checks]
    judged = [c for c in checks if c.passed is not None]
    failed = [c for c in judged if not c.passed]
    blocks: list = []
    n_pairs = sum(p.comparison is not None for p in coll.pairs)
    if not judged:
        blocks.append(Para(f"No check could be judged: {n_pairs} real/twin pairs compared.", "warning"))
    elif failed:
        blocks.append(Para(f"FAIL: {len(failed)} of {len(judged)} checks are outside their tolerance "
                           f"({n_pairs} real/twin pairs compared).", "fail"))
    else:
        blocks.append(Para(f"PASS: all {len(judged)} checks are within their tolerance "
                           f"({n_pairs} real/twin pairs compared).", "pass"))
    worst = sorted((c for c in judged if c.ratio is not None), key=lambda c: -c.ratio)[:5]
    if worst:
        blocks.append(Heading("Worst differences", "worst-heading"))
        blocks.append(_checks_table(worst, "worst", "The five checks furthest from their tolerance "
                                    "(|difference| over the allowed difference; above 1 fails)."))
    blocks.append(Heading("Every check", "checks-heading"))
    if checks:
        blocks.append(_checks_table(checks, "summary-checks", "difference = twin - real; difference % = "
                                    "100 (twin - real) / |real|. Heading RMSE is itself the difference."))
    rows = []
    for name, value in coll.tolerances.items():
        rows.append([name, f"{value:g}", f"{DEFAULT_TOLERANCES[name]:g}", "set" if name in user_tolerances else "default",
                     TOLERANCE_HELP[name]])
    blocks.append(Heading("Tolerances", "tolerances-heading"))
    blocks.append(Table(["tolerance", "value", "default", "source", "bounds"], rows, id="tolerances",
                        caption="Set with --tolerance NAME=VALUE.", numeric=[False, True, True, False, False]))
    missing = [p for p in coll.pairs if p.comparison is None]
    if missing or coll.unmatched_twins:
        blocks.append(Heading("Not compared", "not-compared-heading"))
        rows = [[display_path(p.real.path), p.name, p.note or ""] for p in missing]
        rows += [[display_path(t.path), t.name, "twin log without a real log of the same test"]
                 for t in coll.unmatched_twins]
        blocks.append(Table(["log", "test", "why"], rows, id="not-compared", numeric=[False, False, False]))
    return Section("summary", "Summary", blocks)


def table1_section(coll: Collection) -> Section:
    """Table 1 of the validation study: setpoints, real and twin means, differences per axle."""
    rows, classes = [], []
    for p in coll.pairs_of("turn"):
        c = p.comparison
        e = p.real.entry
        for axle in ("front", "rear"):
            r = next((x for x in (c or {}).get("table1", []) if x["axle"] == axle), None)
            real = e[f"{axle}_axle_angle_mean_deg"]
            twin = None if r is None else r["twin_mean_deg"]
            diff = None if r is None else r["difference_deg"]
            pct = None if r is None else r["difference_pct"]
            rows.append([p.name, axle, fmt_number(e[f"{axle}_axle_angle_cmd_deg"], 2), fmt_number(real, _AXLE_DIGITS),
                         fmt_number(twin, _AXLE_DIGITS), fmt_number(diff, _AXLE_DIGITS, sign=True),
                         pct_text(pct, real, _AXLE_DIGITS)])
            check = next((k for k in p.checks if k.figure == f"{axle} axle mean"), None)
            classes.append([None] * 5 + [None if check is None else _result(check)[1]] * 2)
    blocks: list = []
    if rows:
        blocks.append(Table(["test", "axle", "setpoint (deg)", "real mean (deg)", "twin mean (deg)",
                             "difference (deg)", "difference (%)"], rows, id="table1", classes=classes,
                            numeric=[False, False, True, True, True, True, True],
                            caption="Means over each test's analysis window (whole circles of heading after the "
                            "tractor settled). Difference = twin - real; % of |real|: a percentage of a near-zero "
                            "rear angle means little, read the absolute difference beside it."))
    else:
        blocks.append(Para("No turn test among the logs.", "note"))
    return Section("table-1", "Table 1: mean axle angles of the turn tests", blocks)


def _log_line(p: Pair) -> str:
    text = f"Real: {display_path(p.real.path)}."
    if p.twin is None:
        return text + f" Twin: none ({p.note})."
    if p.twin.simulated_from is not None:
        return text + " Twin: simulated for this report from the params file, replaying the real log's commands."
    c = p.comparison or {}
    text += f" Twin: {display_path(p.twin.path)}."
    if c.get("time_offset_s") is not None:
        # the clocks may be epoch seconds against seconds from zero: the words of compare
        words = alignment_text(c)
        text += f" {words[0].upper()}{words[1:]}."
    return text


def _window_text(r: LogRecord) -> str:
    w, t0 = r.entry["window_s"], r.data.time_span_s[0]
    return f"{fmt_number(w[0] - t0, 2)} to {fmt_number(w[1] - t0, 2)} s ({r.entry['window_source']})"


def figures_table(p: Pair, table_id: str) -> Table:
    """The test's figures: real (with its standard uncertainty), twin, differences."""
    rows = []
    re, te = p.real.entry, (p.twin.entry if p.twin is not None else {})
    for key, label, unit, d, unc in FIGURE_ROWS[p.test]:
        real, twin = re.get(key), te.get(key)
        if real is None and twin is None:
            continue
        diff = None if real is None or twin is None else twin - real
        pct = None if diff is None or not real else 100.0 * diff / abs(real)
        rows.append([label, unit, fmt_number(real, d), "-" if unc is None else fmt_uncertainty(re.get(unc), d),
                     fmt_number(twin, d), fmt_number(diff, d, sign=True), pct_text(pct, real, d)])
    c = p.comparison or {}
    if c.get("heading_rmse_deg") is not None:
        for key, label in (("heading_rmse_deg", "heading RMSE after alignment"),
                           ("heading_max_error_deg", "largest heading error"),
                           ("heading_mean_error_deg", "mean heading error")):
            rows.append([label, "deg", "-", "-", "-", fmt_number(c[key], 3, sign=key == "heading_mean_error_deg"), "-"])
    rows.append(["analysis window (real)", "s", _window_text(p.real), "-",
                 _window_text(p.twin) if p.twin is not None else "-", "-", "-"])
    return Table(["figure", "unit", "real", "real 1-sigma", "twin", "difference", "difference %"], rows, id=table_id,
                 numeric=[False, False, True, True, True, True, True],
                 caption="1-sigma: standard uncertainty of the real figure (standard error of a mean, corrected for "
                 "autocorrelation; of a fit, from its residuals). Windows in s from each log's first frame.")


def _slug(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "-" for ch in name)


def _turn_blocks(p: Pair, prefix: str) -> list:
    blocks: list = [Para(_log_line(p))]
    if p.note and p.twin is not None:
        blocks.append(Para(p.note, "warning"))
    checks = [c for c in p.checks if c.passed is not None]
    if checks:
        bad = [c.figure for c in checks if not c.passed]
        blocks.append(Para(f"{'FAIL' if bad else 'PASS'}: {len(checks) - len(bad)} of {len(checks)} checks pass"
                           + (f" (outside: {', '.join(bad)})." if bad else "."), "fail" if bad else "pass"))
    blocks.append(figures_table(p, f"{prefix}-figures"))
    blocks.append(FigureBlock(lambda f, w, h, p=p: draw_axle_angles(f, w, h, p), 3.6,
                              "Axle angles over time: the command, the real tractor and the twin.", f"{prefix}-axles"))
    blocks.append(FigureBlock(lambda f, w, h, p=p: draw_xy_paths(f, w, h, p), 4.6,
                              "GNSS antenna paths with the circles fitted over the analysis windows.", f"{prefix}-xy"))
    if p.twin is not None:
        blocks.append(FigureBlock(lambda f, w, h, p=p: draw_heading(f, w, h, p), 3.6,
                                  "Heading, and the twin's heading error after time alignment.", f"{prefix}-heading"))
    return blocks


def turn_sections(coll: Collection) -> Section:
    """One sub-section per turn test: figures table, axle angles, XY paths, heading."""
    blocks: list = []
    for p in coll.pairs_of("turn"):
        prefix = f"turn-{_slug(p.name)}"
        blocks.append(Heading(f"{p.name}", prefix))
        blocks.extend(_turn_blocks(p, prefix))
    if not blocks:
        blocks.append(Para("No turn test among the logs.", "note"))
    return Section("turn-tests", "Turn tests", blocks)


def min_turn_radius_section(coll: Collection) -> Section:
    """The minimum turn radius test: both axles at their stops."""
    blocks: list = []
    pairs = coll.pairs_of("min_turn_radius")
    for p in pairs:
        prefix = "min-turn-radius" if len(pairs) == 1 else f"min-turn-radius-{_slug(Path(p.real.path).name)}"
        if len(pairs) > 1:
            blocks.append(Heading(p.name, prefix))
        e, t = p.real.entry, (p.twin.entry if p.twin is not None else {})
        text = f"Minimum turn radius (GNSS antenna path): real {fmt_number(e.get('turn_radius_m'))} m"
        if t.get("turn_radius_m") is not None:
            text += f", twin {fmt_number(t['turn_radius_m'])} m"
        if e.get("rear_axle_turn_radius_m") is not None:
            text += f"; rear-axle centre: real {fmt_number(e['rear_axle_turn_radius_m'])} m"
        blocks.append(Para(text + "."))
        blocks.extend(_turn_blocks(p, prefix))
    if not blocks:
        blocks.append(Para("No minimum turn radius test among the logs.", "note"))
    return Section("min-turn-radius", "Minimum turn radius", blocks)


def acceleration_section(coll: Collection) -> Section:
    """The acceleration test: speeds and engine speed over time, time to 90 % of top speed."""
    blocks: list = []
    pairs = coll.pairs_of("acceleration")
    for i, p in enumerate(pairs):
        prefix = "acceleration" if len(pairs) == 1 else f"acceleration-{i + 1}"
        if len(pairs) > 1:
            blocks.append(Heading(p.name, prefix))
        blocks.append(Para(_log_line(p)))
        checks = [c for c in p.checks if c.passed is not None]
        if checks:
            bad = [c.figure for c in checks if not c.passed]
            blocks.append(Para(f"{'FAIL' if bad else 'PASS'}: {len(checks) - len(bad)} of {len(checks)} checks pass"
                               + (f" (outside: {', '.join(bad)})." if bad else "."), "fail" if bad else "pass"))
        blocks.append(figures_table(p, f"{prefix}-figures"))
        blocks.append(FigureBlock(lambda f, w, h, p=p: draw_acceleration(f, w, h, p), 5.2,
                                  "Ground speed, wheel speed and engine speed from the full-throttle step.",
                                  f"{prefix}-speeds"))
    if not blocks:
        blocks.append(Para("No acceleration test among the logs.", "note"))
    return Section("acceleration", "Acceleration", blocks)


def other_section(coll: Collection) -> Section | None:
    """Logs of other tests (the identification run): heading after time alignment."""
    pairs = coll.pairs_of("other")
    if not pairs:
        return None
    rows = []
    for p in pairs:
        c = p.comparison or {}
        rows.append([display_path(p.real.path), p.name, "-" if p.twin is None else display_path(p.twin.path),
                     fmt_number(c.get("time_offset_s"), 3), fmt_number(c.get("heading_rmse_deg"), 3),
                     fmt_number(c.get("heading_max_error_deg"), 3), p.note or ""])
    blocks: list = [Table(["real log", "test", "twin log", "time offset (s)", "heading RMSE (deg)",
                           "largest heading error (deg)", "note"], rows, id="other-tests-table",
                          numeric=[False, False, False, True, True, True, False],
                          caption="Not judged against tolerances: these runs are not validation tests.")]
    for p in pairs:
        if p.twin is not None:
            blocks.append(FigureBlock(lambda f, w, h, p=p: draw_heading(f, w, h, p), 3.6,
                                      f"{p.name}: heading and heading error after time alignment.",
                                      f"other-{_slug(p.name)}-heading"))
    return Section("other-tests", "Other logs", blocks)


def _health(summary: dict) -> tuple[int, int, int]:
    msgs = summary.get("messages") or []
    return (sum(int(m.get("dropped_frames") or 0) for m in msgs), sum(int(m.get("counter_jumps") or 0) for m in msgs),
            sum(int(m.get("checksum_failures") or 0) for m in msgs))


def data_section(coll: Collection) -> Section:
    """Frame accounting, bus health and the node table of every log."""
    rows, classes = [], []
    for r in coll.records:
        s = r.summary
        dropped, jumps, bad_sum = _health(s)
        failed = sum(int(v) for v in ((s.get("transport") or {}).get("failed") or {}).values())
        span = s.get("time_span_s") or {}
        kind = r.kind + (" (simulated)" if r.simulated_from else "")
        name = display_path(r.path) if r.simulated_from is None else f"twin of {display_path(r.simulated_from)}"
        rows.append([name, kind, str(s.get("format", "")), str(s.get("records", "")), str(s.get("frames", "")),
                     str(s.get("decoded_frames", "")), str(s.get("transport_frames", "")),
                     str(s.get("unknown_frames", "")), str(s.get("malformed_records", "")),
                     fmt_number(span.get("duration"), 1), str(dropped), str(jumps), str(bad_sum), str(failed)])
        flag = [None] * 8 + ["fail" if s.get("malformed_records") else None, None,
                             "fail" if dropped else None, "fail" if jumps else None, "fail" if bad_sum else None,
                             "fail" if failed else None]
        classes.append(flag)
    blocks: list = [
        Para("Frame accounting as gtrac-id decode counts it: records = frames + malformed records; frames = decoded + "
             "transport + unknown. Dropped frames, counter jumps and checksum failures are summed over the messages "
             "of the log (bus health); failed transport sessions are aborted, superseded, timed-out and incomplete "
             "ones."),
        Table(["log", "kind", "format", "records", "frames", "decoded", "transport", "unknown", "malformed",
               "duration (s)", "dropped frames", "counter jumps", "checksum failures", "failed sessions"], rows,
              id="frame-accounting", classes=classes,
              numeric=[False, False, False] + [True] * 11),
    ]
    blocks.append(Heading("Node table", "nodes-heading"))
    blocks.append(_node_table(coll))
    return Section("data", "Data: frame accounting and nodes of every log", blocks)


def _node_table(coll: Collection) -> Table:
    """One row per (address, NAME) claimed in any log, with the logs that lack it."""
    seen: dict[tuple[int, str], dict] = {}
    holders: dict[tuple[int, str], list[str]] = {}
    contests: dict[tuple[int, str], int] = {}
    names = [display_path(r.path) if r.simulated_from is None else f"twin of {display_path(r.simulated_from)}"
             for r in coll.records]
    for r, label in zip(coll.records, names):
        for n in r.summary.get("nodes") or []:
            key = (int(n["address"]), str(n.get("name")))
            seen.setdefault(key, n)
            holders.setdefault(key, []).append(label)
            contests[key] = contests.get(key, 0) + len(n.get("contests") or []) + int(bool(n.get("cannot_claim")))
    rows, classes = [], []
    for key in sorted(seen):
        n = seen[key]
        have = holders[key]
        lacking = [x for x in names if x not in have]
        rows.append([f"0x{key[0]:02X}", key[1], str(n.get("function", "")), str(n.get("industry_group", "")),
                     str(n.get("manufacturer_code", "")), str(n.get("identity_number", "")),
                     f"{len(have)} of {len(names)}", ", ".join(lacking) if lacking else "-", str(contests[key])])
        classes.append([None] * 7 + ["fail" if lacking else None, "fail" if contests[key] else None])
    return Table(["address", "NAME", "function", "industry group", "manufacturer", "identity number", "claimed in",
                  "logs without its claim", "contests"], rows, id="nodes", classes=classes,
                 numeric=[False, False, True, True, True, True, False, False, True],
                 caption="From Address Claimed (PGN 60928). A log that starts after the claims shows no node: "
                 "that is not an error of the bus.")


def report_checks(coll: Collection) -> list[Check]:
    """Every check of the report, in report order."""
    return [c for p in coll.pairs for c in p.checks]


def input_rows(coll: Collection, paths: list[str], params: Any) -> list[list[str]]:
    """The header table: inputs and what the report is made from."""
    man = coll.manifest
    n_real = sum(r.kind == "real" for r in coll.records)
    n_twin = sum(r.kind == "twin" and r.simulated_from is None for r in coll.records)
    n_sim = sum(r.simulated_from is not None for r in coll.records)
    return [
        ["inputs", ", ".join(paths)],
        ["logs", f"{n_real} real, {n_twin} twin, {n_sim} twins simulated for this report"],
        ["manifest", display_path(man.path) if man is not None else "none (every log counts as real)"],
        ["params file", display_path(params) if params is not None else "none"],
        ["gtrac-id", __version__],
    ]
