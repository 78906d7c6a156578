"""The report's figures (matplotlib, no pyplot: Agg canvases, no global figure state).

Each ``draw_*`` function draws into a :class:`matplotlib.figure.Figure` or a
:class:`~matplotlib.figure.SubFigure` of a given size in inches, so the HTML (a PNG per
figure, :func:`figure_png`) and the PDF (the same drawing placed on an A4 page, vector)
show the same picture.  Every number the report states is text beside the figure; the
figures only show it.  Drawing happens inside ``matplotlib.rc_context(RC)``: ASCII minus
signs on the axes (``axes.unicode_minus`` off) and TrueType fonts in the PDF (its text is
searchable).

Times are seconds from the first frame of the real log; a twin's samples are moved by
the comparison's ``time_offset_s`` (real time = twin time + offset), so real and twin
line up as in the heading comparison.
"""

from __future__ import annotations

import io
import math
from typing import Any, Callable, Sequence

import numpy as np

from gtrac_id.geo import POSITION_PGNS, geodetic_to_enu, preferred_fixes
from gtrac_id.analysis.circle import CircleFitError, fit_circle
from gtrac_id.analysis.logdata import LogData
from gtrac_id.analysis.maneuvers import ground_speed, heading_unwrapped
from gtrac_id.analysis.stats import wrap_deg

__all__ = [
    "RC",
    "REAL_COLOR",
    "TWIN_COLOR",
    "CMD_COLOR",
    "fmt_number",
    "positions",
    "twin_offset_s",
    "draw_axle_angles",
    "draw_xy_paths",
    "draw_heading",
    "draw_acceleration",
    "draw_correlation",
    "draw_residuals",
    "figure_png",
]

#: rcParams the figures are drawn and saved with.
RC: dict[str, Any] = {
    "axes.unicode_minus": False,
    "pdf.fonttype": 42,
    "ps.fonttype": 42,
    "svg.fonttype": "none",
    "font.family": "DejaVu Sans",
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "legend.fontsize": 7,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "lines.linewidth": 1.0,
}
REAL_COLOR = "#1f77b4"
TWIN_COLOR = "#d62728"
CMD_COLOR = "#555555"
_SAME_SITE_M = 200.0  # twin paths start further than this from the real one: plot about the centres


def fmt_number(v: float | None, digits: int = 3, *, sign: bool = False) -> str:
    """A number as text with an ASCII minus sign, no negative zero; '-' when None.

    Parameters
    ----------
    v : float or None
    digits : int
        Decimals.
    sign : bool
        Write '+' before positive numbers (differences).
    """
    if v is None or not math.isfinite(v):
        return "-" if v is None or math.isnan(v) else ("inf" if v > 0 else "-inf")
    text = f"{v:+.{digits}f}" if sign else f"{v:.{digits}f}"
    body = text.lstrip("+-")
    if body.strip("0.") == "":  # rounds to zero: no sign
        return body
    return text


def _axes(fig, w_in: float, h_in: float, nrows: int, ncols: int = 1, *, left: float = 0.75, right: float = 0.15,
          top: float = 0.3, bottom: float = 0.45, hspace: float = 0.45, wspace: float = 0.75, **kw) -> np.ndarray:
    """A grid of axes with margins in inches; returns an (nrows, ncols) array."""
    gs = dict(left=left / w_in, right=1 - right / w_in, top=1 - top / h_in, bottom=bottom / h_in,
              hspace=hspace * nrows / max(h_in - top - bottom, 0.1), wspace=wspace * ncols / max(w_in - left - right, 0.1))
    return np.asarray(fig.subplots(nrows, ncols, squeeze=False, gridspec_kw=gs, **kw))


def twin_offset_s(pair: Any) -> float:
    """Seconds to add to the twin's log time to put it on the real log's time line."""
    c = pair.comparison or {}
    if c.get("time_offset_s") is not None:
        return float(c["time_offset_s"])
    return pair.real.data.time_span_s[0] - pair.twin.data.time_span_s[0]


def positions(data: LogData, frame: Any = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The antenna path, each GNSS epoch once at its best resolution.

    Parameters
    ----------
    data : LogData
    frame : LocalFrame, optional
        East/north in this frame (default: the log's own, about its first fix).

    Returns
    -------
    time_s, x_m, y_m : ndarray, shape (k,)
        In time order.
    """
    parts = []
    for pgn in POSITION_PGNS:
        m = data.messages.get(pgn)
        if m is None or "lat_deg" not in m or "x_m" not in m:
            continue
        ok = np.isfinite(m["x_m"]) & np.isfinite(m["y_m"])
        if frame is None:
            x, y = m["x_m"][ok], m["y_m"][ok]
        else:
            x, y, _ = geodetic_to_enu(m["lat_deg"][ok], m["lon_deg"][ok], frame)
        parts.append((m["time_s"][ok], np.asarray(x), np.asarray(y), np.full(int(ok.sum()), pgn)))
    if not parts:
        return np.empty(0), np.empty(0), np.empty(0)
    t, x, y, p = (np.concatenate(c) for c in zip(*parts))
    keep = preferred_fixes(t, p)
    order = np.argsort(t[keep], kind="stable")
    return t[keep][order], x[keep][order], y[keep][order]


def _window_span(ax, t0: float, window: Sequence[float]) -> None:
    ax.axvspan(window[0] - t0, window[1] - t0, color="#2ca02c", alpha=0.08, lw=0)


def _legend(ax, **kw) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc=kw.pop("loc", "best"), frameon=True, framealpha=0.85, **kw)


def draw_axle_angles(fig, w_in: float, h_in: float, pair: Any) -> None:
    """Front and rear axle angle over time: command, real, twin (deg, ISO 8855)."""
    axes = _axes(fig, w_in, h_in, 2, sharex=True)[:, 0]
    real, twin = pair.real, pair.twin
    t0 = real.data.time_span_s[0]
    off = twin_offset_s(pair) if twin is not None else 0.0
    for ax, axle in zip(axes, ("front", "rear")):
        tc, vc = real.data.signal(65297, f"{axle}_axle_angle_cmd_deg")
        ax.step(tc - t0, vc, where="post", color=CMD_COLOR, ls="--", lw=0.9, label="command")
        tr, vr = real.data.signal(65296, f"{axle}_axle_angle_deg")
        ax.plot(tr - t0, vr, color=REAL_COLOR, label="real")
        if twin is not None:
            tt, vt = twin.data.signal(65296, f"{axle}_axle_angle_deg")
            ax.plot(tt + off - t0, vt, color=TWIN_COLOR, label="twin")
        _window_span(ax, t0, real.entry["window_s"])
        ax.set_ylabel(f"{axle} axle angle (deg)")
        _legend(ax, loc="lower right")
    axes[-1].set_xlabel("time from the start of the real log (s)")
    axes[0].set_title("axle angles (shaded: the analysis window of the real log)")


def _circle_of(entry: dict, t: np.ndarray, x: np.ndarray, y: np.ndarray):
    w = entry["window_s"]
    sel = (t >= w[0]) & (t <= w[1])
    if entry.get("turn_radius_m") is None or sel.sum() < 4:
        return None
    try:
        return fit_circle(x[sel], y[sel])
    except CircleFitError:
        return None


def draw_xy_paths(fig, w_in: float, h_in: float, pair: Any) -> None:
    """Antenna paths of real and twin (window bold) with their fitted circles."""
    ax = _axes(fig, w_in, h_in, 1, left=0.8, right=0.2)[0, 0]
    real, twin = pair.real, pair.twin
    tr, xr, yr = positions(real.data)
    items = [(real, tr, xr, yr, REAL_COLOR, "real")]
    centred = False
    if twin is not None:
        frame = real.data.frame
        tt, xt, yt = positions(twin.data, frame) if frame is not None else positions(twin.data)
        if xr.size and xt.size and math.hypot(xt[0] - xr[0], yt[0] - yr[0]) > _SAME_SITE_M:
            centred = True
        items.append((twin, tt, xt, yt, TWIN_COLOR, "twin"))
    for rec, t, x, y, color, label in items:
        if t.size == 0:
            continue
        fit = _circle_of(rec.entry, t, x, y)
        cx, cy = (fit.center_x_m, fit.center_y_m) if (centred and fit is not None) else (0.0, 0.0)
        w = rec.entry["window_s"]
        sel = (t >= w[0]) & (t <= w[1])
        ax.plot(x - cx, y - cy, color=color, lw=0.6, alpha=0.45)
        radius = rec.entry.get("turn_radius_m")
        text = f"{label}, window" + (f" (R = {fmt_number(radius)} m)" if radius is not None else "")
        ax.plot(x[sel] - cx, y[sel] - cy, color=color, lw=1.4, label=text)
        if fit is not None:
            a = np.linspace(0.0, 2.0 * np.pi, 361)
            ax.plot(fit.center_x_m - cx + fit.radius_m * np.cos(a), fit.center_y_m - cy + fit.radius_m * np.sin(a),
                    color=color, ls=":", lw=1.0, label=f"{label} fitted circle")
            ax.plot([fit.center_x_m - cx], [fit.center_y_m - cy], marker="+", color=color, ms=8)
    ax.set_aspect("equal", adjustable="datalim")
    where = "of each fitted circle's centre" if centred else "of the real log's first fix"
    ax.set_xlabel(f"east {where} (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("GNSS antenna paths (thin: whole log, bold: analysis window; dotted: fitted circle)")
    _legend(ax, loc="upper right")


def heading_error_series(pair: Any) -> tuple[np.ndarray, np.ndarray]:
    """The heading error the comparison summarises: twin minus real, wrapped, deg.

    Returns
    -------
    time_s, error_deg : ndarray, shape (k,)
        Real log time, over the real log's test span where the twin covers it.
    """
    real, twin = pair.real, pair.twin
    tr, hr = real.data.signal(127250, "heading_deg")
    tt, ht = heading_unwrapped(twin.data) if twin.data.has(127250) else (np.empty(0), np.empty(0))
    if tr.size < 2 or tt.size < 2:
        return np.empty(0), np.empty(0)
    tt = tt + twin_offset_s(pair)
    span = real.entry["span_s"]
    sel = (tr >= span[0]) & (tr <= span[1]) & (tr >= tt[0]) & (tr <= tt[-1])
    return tr[sel], np.asarray(wrap_deg(np.interp(tr[sel], tt, ht) - hr[sel]))


def draw_heading(fig, w_in: float, h_in: float, pair: Any) -> None:
    """Heading of real and twin (aligned in time), and the heading error."""
    axes = _axes(fig, w_in, h_in, 2, sharex=True)[:, 0]
    real, twin = pair.real, pair.twin
    t0 = real.data.time_span_s[0]
    tr, hr = heading_unwrapped(real.data)
    axes[0].plot(tr - t0, hr, color=REAL_COLOR, label="real")
    if twin is not None:
        tt, ht = heading_unwrapped(twin.data)
        tt = tt + twin_offset_s(pair)
        if tt.size and tr.size:
            # Unwrapped from different starts: shift by whole turns to meet the real one.
            k = np.searchsorted(tr, tt[0])
            ref = hr[min(k, hr.size - 1)]
            ht = ht + 360.0 * np.round((ref - ht[0]) / 360.0)
        axes[0].plot(tt - t0, ht, color=TWIN_COLOR, label="twin (time-aligned)")
        te, err = heading_error_series(pair)
        axes[1].plot(te - t0, err, color=TWIN_COLOR, label="twin - real")
        rmse = (pair.comparison or {}).get("heading_rmse_deg")
        if rmse is not None:
            axes[1].set_title(f"heading error after alignment: RMSE {fmt_number(rmse)} deg")
    _window_span(axes[0], t0, real.entry["window_s"])
    axes[0].set_ylabel("heading, unwrapped (deg)")
    axes[0].set_title("heading (compass, clockwise from north)")
    axes[1].axhline(0.0, color="k", lw=0.5)
    axes[1].set_ylabel("heading error (deg)")
    axes[1].set_xlabel("time from the start of the real log (s)")
    _legend(axes[0])
    _legend(axes[1])


def draw_acceleration(fig, w_in: float, h_in: float, pair: Any) -> None:
    """Ground speed, wheel speed and engine speed from the full-throttle step."""
    axes = _axes(fig, w_in, h_in, 3, sharex=True)[:, 0]
    real, twin = pair.real, pair.twin
    t_step, t_drop = real.entry["window_s"]
    recs = [(real, 0.0, REAL_COLOR, "real")]
    if twin is not None:
        recs.append((twin, twin_offset_s(pair), TWIN_COLOR, "twin"))
    for rec, off, color, label in recs:
        e = rec.entry
        tg, vg, source = ground_speed(rec.data)
        tw, vw = rec.data.signal(65096, "wheel_speed_mps")
        te, ve = rec.data.signal(61444, "engine_speed_rpm")
        step = rec.entry["window_s"][0]  # the log's own step, in its own time
        for ax, (t, v), top, t90 in ((axes[0], (tg, vg), e.get("top_speed_mps"), e.get("time_to_90pct_top_speed_s")),
                                     (axes[1], (tw, vw), e.get("wheel_top_speed_mps"),
                                      e.get("wheel_time_to_90pct_top_speed_s"))):
            ax.plot(t + off - t_step, v, color=color, label=label)
            if top is not None and t90 is not None:
                ax.axhline(0.9 * top, color=color, ls=":", lw=0.8)
                ax.axvline(step + off - t_step + t90, color=color, ls="--", lw=0.8,
                           label=f"{label} t90 = {fmt_number(t90)} s")
        axes[2].plot(te + off - t_step, ve, color=color, label=label)
        if source is not None and rec is real:
            axes[0].set_ylabel("ground speed (m/s)" if source == "ground_speed_mps" else "GNSS SOG (m/s)")
    axes[1].set_ylabel("wheel speed (m/s)")
    axes[2].set_ylabel("engine speed (rpm)")
    axes[2].set_xlabel("time from the full-throttle step of the real log (s)")
    axes[0].set_title("acceleration from standstill (dotted: 90 % of top speed; dashed: time to reach it)")
    axes[0].set_xlim(-2.0, t_drop - t_step + 2.0)
    for ax in axes:
        _legend(ax, loc="lower right")


def draw_correlation(fig, w_in: float, h_in: float, names: Sequence[str], matrix: np.ndarray) -> None:
    """The parameters' correlation matrix as a picture (values printed when few)."""
    n = len(names)
    ax = _axes(fig, w_in, h_in, 1, left=2.4, right=1.0, top=0.3, bottom=2.2)[0, 0]
    im = ax.imshow(np.asarray(matrix, float), vmin=-1.0, vmax=1.0, cmap="RdBu_r", interpolation="nearest")
    ax.set_xticks(range(n), names, rotation=90, fontsize=6)
    ax.set_yticks(range(n), names, fontsize=6)
    ax.grid(False)
    if n <= 14:
        for i in range(n):
            for j in range(n):
                v = float(matrix[i][j])
                ax.text(j, i, fmt_number(v, 2), ha="center", va="center", fontsize=5.5,
                        color="white" if abs(v) > 0.6 else "black")
    fig.colorbar(im, ax=ax, fraction=0.04, pad=0.02).set_label("correlation")
    ax.set_title("correlation of the fitted parameters")


def draw_residuals(fig, w_in: float, h_in: float, series: Sequence[tuple[str, np.ndarray, np.ndarray, str]]) -> None:
    """Residuals (model minus measurement) per channel.

    Parameters
    ----------
    series : sequence of (label, x, residual, x_label)
        One axes each; ``x`` and ``residual`` of shape (k,).
    """
    axes = _axes(fig, w_in, h_in, len(series), hspace=0.85)[:, 0]
    for ax, (label, x, r, xlabel) in zip(axes, series):
        r = np.asarray(r, float)
        ok = np.isfinite(r)
        ax.plot(np.asarray(x, float)[ok], r[ok], ".", ms=1.5, color=REAL_COLOR)
        ax.axhline(0.0, color="k", lw=0.5)
        rms = float(np.sqrt(np.mean(r[ok] ** 2))) if ok.any() else None
        ax.set_title(f"{label}: RMS {fmt_number(rms, 4)}", loc="left")
        ax.set_xlabel(xlabel)


def figure_png(draw: Callable[[Any, float, float], None], w_in: float, h_in: float, dpi: int = 96) -> bytes:
    """Draw into a new figure of ``w_in`` x ``h_in`` inches and return it as PNG bytes."""
    import matplotlib
    from matplotlib.figure import Figure

    with matplotlib.rc_context(RC):
        fig = Figure(figsize=(w_in, h_in))
        draw(fig, w_in, h_in)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    return buf.getvalue()
