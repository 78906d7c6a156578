"""Pass/fail tolerances of the validation report, and the checks they judge.

A *check* compares one figure of a real log with the same figure of its twin
(:func:`gtrac_id.analysis.comparison.compare_entries`).  Defaults, each settable with
``--tolerance NAME=VALUE``:

==================  =======  ===============================================================
name                default  what passes
==================  =======  ===============================================================
axle_angle_pct      1.0      mean axle angle (per axle, turn tests): ``|twin - real|`` within
axle_angle_deg      0.1      either 1 % of ``|real|`` or 0.1 deg (the absolute bound keeps a
                             near-zero rear angle from failing on its percentage)
radius_pct          2.0      turn radius of the GNSS antenna path, % of the real radius
crab_angle_deg      0.5      crab angle of the crab test, deg
heading_rmse_deg    2.0      heading RMSE of the twin after time alignment (turn tests), deg
t90_s               0.5      time to 90 % of top speed, ground and wheel speed, s
top_speed_pct       2.0      top speed, ground and wheel speed, %
engine_speed_pct    2.0      lowest engine speed under load and final engine speed, %
==================  =======  ===============================================================

A check whose real or twin figure is missing is not judged (``n/a``), and neither is a
real log without a twin.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import Iterable, Mapping

from gtrac_id.errors import UsageError

__all__ = [
    "DEFAULT_TOLERANCES",
    "TOLERANCE_HELP",
    "Check",
    "parse_tolerances",
    "tolerance_option",
    "resolve_tolerances",
    "comparison_checks",
]

#: name -> default value (units in the name).
DEFAULT_TOLERANCES: dict[str, float] = {
    "axle_angle_pct": 1.0,
    "axle_angle_deg": 0.1,
    "radius_pct": 2.0,
    "crab_angle_deg": 0.5,
    "heading_rmse_deg": 2.0,
    "t90_s": 0.5,
    "top_speed_pct": 2.0,
    "engine_speed_pct": 2.0,
}

#: name -> one line saying what the tolerance bounds.
TOLERANCE_HELP: dict[str, str] = {
    "axle_angle_pct": "mean axle angle, % of the real mean (either this or axle_angle_deg passes)",
    "axle_angle_deg": "mean axle angle, absolute, deg (either this or axle_angle_pct passes)",
    "radius_pct": "turn radius (GNSS antenna path), % of the real radius",
    "crab_angle_deg": "crab angle (course minus heading), deg",
    "heading_rmse_deg": "heading RMSE after time alignment, turn tests, deg",
    "t90_s": "time to 90 % of top speed (ground and wheel speed), s",
    "top_speed_pct": "top speed (ground and wheel speed), % of the real one",
    "engine_speed_pct": "lowest engine speed under load and final engine speed, %",
}


@dataclass(frozen=True)
class Check:
    """One judged figure of one real/twin pair.

    Attributes
    ----------
    test : str
        The test's name (``turn_20_0``, ``acceleration``, ...).
    figure : str
        What is compared (``front axle mean``, ``turn radius``, ...).
    unit : str
    real, twin, difference, difference_pct : float or None
        ``difference = twin - real``; ``difference_pct = 100 (twin - real) / |real|``.
    tolerance : str
        The tolerance as text (``1 % or 0.1 deg``).
    ratio : float or None
        ``|difference|`` over the allowed difference (<= 1 passes); None when not judged.
    passed : bool or None
        None when a figure is missing.
    """

    test: str
    figure: str
    unit: str
    real: float | None
    twin: float | None
    difference: float | None
    difference_pct: float | None
    tolerance: str
    ratio: float | None
    passed: bool | None


def parse_tolerances(items: Iterable[str] | None) -> dict[str, float]:
    """``--tolerance NAME=VALUE`` options -> ``{name: value}``.

    Raises
    ------
    UsageError
        Not NAME=VALUE, an unknown name (the message lists the known ones), or a value
        that is not a finite number >= 0.
    """
    out: dict[str, float] = {}
    for text in items or ():
        name, sep, value = str(text).partition("=")
        name = name.strip()
        if not sep or not name or not value.strip():
            raise UsageError(f"--tolerance {text!r} is not NAME=VALUE")
        out.update(resolve_tolerances({name: value}, option=True))
    return out


def tolerance_option(text: str) -> str:
    """The argparse type of ``--tolerance NAME=VALUE``: checked as :func:`parse_tolerances`
    checks it (one line, before any work); the text unchanged."""
    try:
        parse_tolerances([text])
    except UsageError as exc:
        raise argparse.ArgumentTypeError(exc.message.removeprefix("--tolerance ")) from None
    return text


def resolve_tolerances(tolerances: Mapping[str, float | str] | None, *, option: bool = False) -> dict[str, float]:
    """Every tolerance: the defaults updated with ``tolerances`` (checked).

    With ``option`` only the given names are returned (for :func:`parse_tolerances`).
    """
    out = {} if option else dict(DEFAULT_TOLERANCES)
    for name, value in (tolerances or {}).items():
        if name not in DEFAULT_TOLERANCES:
            raise UsageError(f"--tolerance {name}: unknown tolerance (known: {', '.join(DEFAULT_TOLERANCES)})")
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise UsageError(f"--tolerance {name}={value}: not a number") from None
        if not math.isfinite(x) or x < 0:
            raise UsageError(f"--tolerance {name}={value}: must be a finite number >= 0")
        out[name] = x
    return out


def _judge(test: str, figure: str, unit: str, row: Mapping, allowed: float | None, text: str) -> Check:
    real, twin = row.get("real"), row.get("twin")
    diff = row.get("difference")
    if diff is None and real is not None and twin is not None:
        diff = twin - real
    pct = row.get("difference_pct")
    if allowed is None or diff is None:
        return Check(test, figure, unit, real, twin, diff, pct, text, None, None)
    ratio = abs(diff) / allowed if allowed > 0 else (0.0 if diff == 0 else math.inf)
    return Check(test, figure, unit, real, twin, diff, pct, text, ratio, ratio <= 1.0)


def _pct_allowed(real: float | None, pct: float) -> float | None:
    return None if real is None else abs(real) * pct / 100.0


def comparison_checks(c: Mapping, tol: Mapping[str, float]) -> list[Check]:
    """The checks of one comparison (:func:`gtrac_id.analysis.comparison.compare_entries`).

    Parameters
    ----------
    c : dict
        A comparison: ``test``, ``name``, ``table1``, ``figures``, ``heading_rmse_deg``.
    tol : dict
        Every tolerance (:func:`resolve_tolerances`).

    Returns
    -------
    list of Check
        Turn tests: both axles, turn radius (or crab angle) and heading RMSE; minimum
        turn radius: both axles and the radius; acceleration: top speed, time to 90 %
        (ground and wheel speed) and the engine speed figures; other tests: none.
    """
    name = c.get("name") or c["test"]
    out: list[Check] = []
    figs = c.get("figures", {})
    if c["test"] in ("turn", "min_turn_radius"):
        a_pct, a_deg = tol["axle_angle_pct"], tol["axle_angle_deg"]
        for r in c.get("table1", []):
            row = {"real": r["real_mean_deg"], "twin": r["twin_mean_deg"], "difference": r["difference_deg"],
                   "difference_pct": r["difference_pct"]}
            pct_bound = _pct_allowed(r["real_mean_deg"], a_pct)
            allowed = a_deg if pct_bound is None else max(a_deg, pct_bound)
            out.append(_judge(name, f"{r['axle']} axle mean", "deg", row, allowed, f"{a_pct:g} % or {a_deg:g} deg"))
        radius = figs.get("turn_radius_m", {})
        crab = figs.get("crab_angle_deg", {})
        if crab.get("real") is not None or crab.get("twin") is not None:
            out.append(_judge(name, "crab angle", "deg", crab, tol["crab_angle_deg"], f"{tol['crab_angle_deg']:g} deg"))
        else:
            out.append(_judge(name, "turn radius", "m", radius, _pct_allowed(radius.get("real"), tol["radius_pct"]),
                              f"{tol['radius_pct']:g} %"))
        if c["test"] == "turn":
            h = tol["heading_rmse_deg"]
            v = c.get("heading_rmse_deg")
            # The RMSE is itself the difference: judged against the bound directly.
            out.append(_judge(name, "heading RMSE", "deg", {"real": None, "twin": None, "difference": v}, h,
                              f"{h:g} deg"))
    elif c["test"] == "acceleration":
        for key, label in (("top_speed_mps", "top speed (ground)"), ("wheel_top_speed_mps", "top speed (wheel)")):
            row = figs.get(key, {})
            out.append(_judge(name, label, "m/s", row, _pct_allowed(row.get("real"), tol["top_speed_pct"]),
                              f"{tol['top_speed_pct']:g} %"))
        for key, label in (("time_to_90pct_top_speed_s", "time to 90 % top speed (ground)"),
                           ("wheel_time_to_90pct_top_speed_s", "time to 90 % top speed (wheel)")):
            out.append(_judge(name, label, "s", figs.get(key, {}), tol["t90_s"], f"{tol['t90_s']:g} s"))
        for key, label in (("engine_speed_min_rpm", "lowest engine speed"),
                           ("engine_speed_final_rpm", "final engine speed")):
            row = figs.get(key, {})
            out.append(_judge(name, label, "rpm", row, _pct_allowed(row.get("real"), tol["engine_speed_pct"]),
                              f"{tol['engine_speed_pct']:g} %"))
    return out
