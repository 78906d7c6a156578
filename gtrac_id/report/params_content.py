"""The params section: fitted parameters with uncertainty, correlation, identifiability, residuals.

Reads the ``gtrac-id/params/1`` file (docs/formats.md, 'The parameters file'): ``parameters``
(value, std, unit, fixed), ``correlation`` (``names``, ``matrix``) and ``fit`` (``logs``,
``rmse``, ``solver``, ``iterations``, ``seconds``).  Optional blocks inside ``fit`` are
shown when present:

* ``warnings`` or ``identifiability`` (a list of strings or of objects with a
  ``message``; or an object holding such a ``warnings`` list): identifiability warnings;
* ``rmse`` per log: ``{log: {channel: rmse}}``, or ``per_log``: ``[{"log": ..., "rmse":
  {...}}]``;
* ``residuals``: ``{channel: {"time_s": [...], "values": [...]}}`` (or a plain list of
  values per channel), or a list of ``{"channel", "log", "time_s", "values"}``.

The report adds its own warnings: free parameters without a std (one line naming them),
a relative std above 50 %, a value within 1e-4 of the range of a physical bound
(:data:`PARAM_INFO`: the fit's box constraint is active) and a pair of parameters
correlated by 0.95 or more.  Where the report simulated twins from
the file, their residuals (twin minus real, on the real log's samples, after time
alignment) are plotted too, with their RMS as text.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gtrac_id.model.params import PARAM_INFO, PARAM_NAMES, Params
from gtrac_id.report.collect import Collection
from gtrac_id.report.content import display_path
from gtrac_id.report.document import FigureBlock, Heading, Para, Section, Table
from gtrac_id.report.figures import draw_correlation, draw_residuals, fmt_number, twin_offset_s

__all__ = ["REL_STD_WARN", "CORR_WARN", "BOUND_WARN", "identifiability_warnings", "replay_residuals",
           "params_section"]

REL_STD_WARN = 0.5
CORR_WARN = 0.95
BOUND_WARN = 1e-4

#: Channels of the replay residuals: (pgn, channel, label, unit).
RESIDUAL_CHANNELS = (
    (61449, "yaw_rate_dps", "yaw rate", "deg/s"),
    (65296, "front_axle_angle_deg", "front axle angle", "deg"),
    (65296, "rear_axle_angle_deg", "rear axle angle", "deg"),
    (65097, "ground_speed_mps", "ground speed", "m/s"),
    (61444, "engine_speed_rpm", "engine speed", "rpm"),
)


def _sig(v: float | None) -> str:
    """A value with 5 significant digits (parameters span 1e-3 to 1e5)."""
    if v is None or not math.isfinite(v):
        return "-"
    if v == 0:
        return "0"
    digits = max(0, 4 - int(math.floor(math.log10(abs(v)))))
    return fmt_number(v, min(digits, 8))


def _correlation(pf: Any) -> tuple[list[str], np.ndarray] | None:
    corr = pf.correlation or {}
    names, matrix = corr.get("names"), corr.get("matrix")
    if not names or matrix is None:
        return None
    m = np.asarray(matrix, dtype=float)
    if m.shape != (len(names), len(names)):
        return None
    return [str(n) for n in names], m


def _messages(block: Any) -> list[str]:
    if block is None:
        return []
    if isinstance(block, dict):
        return _messages(block.get("warnings"))
    if isinstance(block, str):
        return [block]
    out = []
    for item in block:
        out.append(str(item.get("message", item)) if isinstance(item, dict) else str(item))
    return out


def identifiability_warnings(pf: Any) -> list[str]:
    """The file's own warnings, then the report's (see the module doc), one line each."""
    fit = pf.fit or {}
    out = _messages(fit.get("warnings")) + _messages(fit.get("identifiability"))
    p = pf.params
    no_std = []
    for name in PARAM_NAMES:
        if name not in pf.given or pf.fixed.get(name):
            continue
        v, s = float(getattr(p, name)), pf.std.get(name)
        info = PARAM_INFO[name]
        if s is None:
            no_std.append(name)
        elif v != 0 and s / abs(v) > REL_STD_WARN:
            out.append(f"{name}: std {_sig(s)} is {fmt_number(100 * s / abs(v), 1)} % of the value: poorly identified")
        margin = BOUND_WARN * (info.upper - info.lower)
        if v - info.lower <= margin or info.upper - v <= margin:
            out.append(f"{name}: {_sig(v)} {info.unit} is at its bound [{info.lower:g}, {info.upper:g}]".rstrip())
    if no_std:
        out.append(f"{len(no_std)} free parameters have no std (not fitted, or the fit gave none): {', '.join(no_std)}")
    c = _correlation(pf)
    if c is not None:
        names, m = c
        for i in range(len(names)):
            for j in range(i + 1, len(names)):
                if abs(m[i, j]) >= CORR_WARN:
                    out.append(f"{names[i]} and {names[j]} are correlated by {fmt_number(m[i, j], 3)}: the data "
                               f"determine a combination of them, not each")
    return out


def _parameter_table(pf: Any, true: dict[str, float]) -> Table:
    default = Params()
    cols = ["parameter", "value", "std", "std (%)", "unit", "fixed", "default"]
    if true:
        cols += ["true (manifest)", "(value - true) / std"]
    rows = []
    for name in pf.given:
        v, s = float(getattr(pf.params, name)), pf.std.get(name)
        rel = None if s is None or v == 0 else 100.0 * s / abs(v)
        row = [name, _sig(v), _sig(s), fmt_number(rel, 2), PARAM_INFO[name].unit, "yes" if pf.fixed.get(name) else "no",
               _sig(float(getattr(default, name)))]
        if true:
            t = true.get(name)
            z = None if t is None or not s else (v - t) / s
            row += [_sig(t), fmt_number(z, 2, sign=True)]
        rows.append(row)
    numeric = [False, True, True, True, False, False, True] + ([True, True] if true else [])
    return Table(cols, rows, id="parameters", numeric=numeric,
                 caption="std: the file's standard deviation (1 sigma). Parameters the file does not list take the "
                 "defaults and are not shown.")


def _fit_rows(fit: dict) -> list[list[str]]:
    rows = []
    for k, v in fit.items():
        if isinstance(v, bool) or isinstance(v, (str, int, float)):
            text = _sig(float(v)) if isinstance(v, float) else str(v)
            rows.append([k, text])
    if isinstance(fit.get("logs"), list):
        rows.append(["logs", ", ".join(str(x) for x in fit["logs"])])
    return rows


def _rmse_tables(fit: dict) -> list[Table]:
    out = []
    rmse = fit.get("rmse")
    per_log: dict[str, dict] = {}
    if isinstance(rmse, dict):
        flat = {k: v for k, v in rmse.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
        if flat:
            out.append(Table(["channel", "RMSE"], [[k, _sig(float(v))] for k, v in flat.items()], id="fit-rmse",
                             caption="RMSE of the fit's residuals per channel (channel units)."))
        per_log.update({k: v for k, v in rmse.items() if isinstance(v, dict)})
    for item in fit.get("per_log") or []:
        if isinstance(item, dict) and isinstance(item.get("rmse"), dict):
            per_log[str(item.get("log"))] = item["rmse"]
    if per_log:
        chans = sorted({c for d in per_log.values() for c in d})
        rows = [[str(log)] + [_sig(d.get(c)) if isinstance(d.get(c), (int, float)) else "-" for c in chans]
                for log, d in per_log.items()]
        out.append(Table(["log"] + chans, rows, id="fit-rmse-per-log", caption="RMSE of the fit per log."))
    return out


def _file_residuals(fit: dict) -> list[tuple[str, np.ndarray, np.ndarray, str]]:
    res = fit.get("residuals")
    items: list[tuple[str, Any]] = []
    if isinstance(res, dict):
        items = list(res.items())
    elif isinstance(res, list):
        items = [(" ".join(str(x) for x in (r.get("log"), r.get("channel") or r.get("name")) if x), r)
                 for r in res if isinstance(r, dict)]
    out = []
    for label, v in items:
        if isinstance(v, dict):
            vals = v.get("values", v.get("residual", v.get("residuals")))
            x = v.get("time_s")
        else:
            vals, x = v, None
        try:
            r = np.asarray(vals, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            continue
        if r.size == 0:
            continue
        xs = np.arange(r.size, dtype=float) if x is None or len(x) != r.size else np.asarray(x, dtype=float)
        out.append((str(label), xs, r, "time (s)" if x is not None else "sample"))
    return out


def replay_residuals(pair: Any) -> list[tuple[str, np.ndarray, np.ndarray, str, str]]:
    """Twin minus real on the real log's samples, per channel, after time alignment.

    Returns
    -------
    list of (label, time_s, residual, x_label, unit)
        Time from the start of the real log, s; residual in the channel's unit.
    """
    real, twin = pair.real.data, pair.twin.data
    off = twin_offset_s(pair)
    t0 = real.time_span_s[0]
    out = []
    for pgn, name, label, unit in RESIDUAL_CHANNELS:
        tr, vr = real.signal(pgn, name)
        tt, vt = twin.signal(pgn, name)
        if tr.size < 2 or tt.size < 2:
            continue
        tt = tt + off
        sel = (tr >= tt[0]) & (tr <= tt[-1])
        if not sel.any():
            continue
        out.append((f"{label} ({unit})", tr[sel] - t0, np.interp(tr[sel], tt, vt) - vr[sel],
                    "time from the start of the real log (s)", unit))
    return out


def params_section(coll: Collection) -> Section | None:
    """The fitted parameters, their correlation, warnings and residuals (None without a file)."""
    pf = coll.params_file
    if pf is None:
        return None
    true = dict(coll.manifest.true_parameters) if coll.manifest is not None else {}
    blocks: list = [Para(f"From {display_path(coll.params_path)} (model {pf.model or 'not given'}, "
                         f"transmission {pf.transmission}).")]
    blocks.append(_parameter_table(pf, {k: v for k, v in true.items() if k in pf.given}))
    blocks.extend(_identifiability_blocks(pf))
    blocks.extend(_correlation_blocks(pf))
    blocks.extend(_fit_blocks(pf.fit or {}))
    blocks.extend(_replay_blocks(coll))
    return Section("parameters", "Fitted parameters", blocks)


def _identifiability_blocks(pf: Any) -> list:
    """The identifiability heading and its warnings (or a note that there is none)."""
    blocks: list = [Heading("Identifiability", "identifiability")]
    warnings = identifiability_warnings(pf)
    if warnings:
        blocks.extend(Para(w, "warning") for w in warnings)
    else:
        blocks.append(Para("No identifiability warning.", "note"))
    return blocks


def _correlation_blocks(pf: Any) -> list:
    """The strongest correlations as a table and the whole matrix as a figure."""
    c = _correlation(pf)
    if c is None:
        return [Para("The params file has no correlation matrix.", "note")]
    names, m = c
    blocks: list = []
    pairs = sorted(((abs(m[i, j]), names[i], names[j], m[i, j]) for i in range(len(names))
                    for j in range(i + 1, len(names)) if abs(m[i, j]) >= 0.5), reverse=True)[:10]
    if pairs:
        blocks.append(Table(["parameter", "parameter", "correlation"],
                            [[a, b, fmt_number(r, 3)] for _, a, b, r in pairs], id="correlations",
                            numeric=[False, False, True],
                            caption="The strongest correlations (|r| of 0.5 or more, at most ten)."))
    else:
        blocks.append(Para("No two parameters are correlated by 0.5 or more.", "note"))
    blocks.append(FigureBlock(lambda f, w, h, n=names, mm=m: draw_correlation(f, w, h, n, mm),
                              min(7.0, 2.9 + 0.16 * len(names)), "Correlation matrix of the fitted parameters.",
                              "correlation"))
    return blocks


def _fit_blocks(fit: dict) -> list:
    """The file's fit record: its items, RMSE tables and residuals (nothing without one)."""
    if not fit:
        return []
    blocks: list = [Heading("Fit", "fit")]
    rows = _fit_rows(fit)
    if rows:
        blocks.append(Table(["item", "value"], rows, id="fit-info", numeric=[False, False]))
    blocks.extend(_rmse_tables(fit))
    series = _file_residuals(fit)
    if series:
        blocks.append(FigureBlock(lambda f, w, h, s=series: draw_residuals(f, w, h, s), 1.2 + 1.5 * len(series),
                                  "Residuals of the fit (model minus measurement), from the params file.",
                                  "fit-residuals"))
    return blocks


def _replay_blocks(coll: Collection) -> list:
    """The residuals of the twins simulated from the file: a table of RMS and a figure per twin."""
    sim = [p for p in coll.pairs if p.twin is not None and p.twin.simulated_from is not None]
    blocks: list = [Heading("Residuals of the twins simulated from these parameters", "replay-residuals")]
    if not sim:
        blocks.append(Para("Every real log had a recorded twin: no twin was simulated from this file.", "note"))
    rows, figures = [], []
    for i, p in enumerate(sim):
        series = replay_residuals(p)
        for label, _, r, _, unit in series:
            rows.append([p.name, display_path(p.real.path), label, fmt_number(float(np.sqrt(np.mean(r**2))), 4),
                         fmt_number(float(np.max(np.abs(r))), 4)])
        if series:
            s4 = [x[:4] for x in series]
            figures.append(FigureBlock(lambda f, w, h, s=s4: draw_residuals(f, w, h, s), 1.0 + 1.4 * len(s4),
                                       f"{p.name}: twin minus real after time alignment.", f"replay-residuals-{i + 1}"))
    if rows:
        blocks.append(Table(["test", "real log", "channel", "RMS", "largest |residual|"], rows, id="replay-rmse",
                            numeric=[False, False, False, True, True],
                            caption="Twin (simulated from the params file) minus real, on the real log's samples."))
    blocks.extend(figures)
    return blocks
