"""Small helpers shared by the URDF and SDF writers: numbers, comments, the header."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from gtrac_id import __version__
from gtrac_id.export.source import GEOMETRY_PARAMETERS, parameter_origin
from gtrac_id.model.params import PARAM_INFO, ParamsFile
from gtrac_id.outputs import replace_atomically

__all__ = ["comment", "header_lines", "num", "vec", "write_xml"]


def num(x: float) -> str:
    """A float as the shortest text that reads back as the same float (``repr``)."""
    x = float(x)
    return "0" if x == 0 else repr(x)


def vec(values) -> str:
    """Space-separated :func:`num` of each value."""
    return " ".join(num(v) for v in values)


def comment(text: str) -> ET.Element:
    """An XML comment (``--`` is not allowed inside one)."""
    return ET.Comment(" " + text.replace("--", "- -") + " ")


def header_lines(pf: ParamsFile, source: Path | None, what: str, notes: tuple[str, ...],
                 extra: tuple[str, ...] = ("tyre_friction_coeff",)) -> list[str]:
    """The lines of the comment at the top of a URDF or SDF file: source, fit, parameters, estimates."""
    lines = [f"{what} of the AMX G-trac (Lindner Lintrac 130 class), written by gtrac-id {__version__} export",
             f"from {source if source is not None else 'a parameters object'} "
             f"(model {pf.model or 'not given'}, transmission {pf.transmission})"]
    fit = pf.fit or {}
    if fit:
        logs = fit.get("logs")
        if isinstance(logs, list) and logs:
            lines.append(f"fitted to {len(logs)} log(s): {', '.join(str(x) for x in logs[:6])}"
                         + (" ..." if len(logs) > 6 else ""))
        rmse = fit.get("rmse")
        if isinstance(rmse, dict) and rmse:
            lines.append("fit rmse: " + ", ".join(f"{k} {v}" for k, v in rmse.items()))
    lines.append("parameters used (SI units; angles in the file in deg, written here in rad):")
    for name in GEOMETRY_PARAMETERS + tuple(extra):
        value = getattr(pf.params, name)
        unit = PARAM_INFO[name].unit
        lines.append(f"  {name} = {value:.10g} {unit}".rstrip() + f" ({parameter_origin(pf, name)})")
    lines.append("the steering actuators' lag and deadband, for the simulator's joint controller:")
    for name in ("steer_time_constant_front_s", "steer_time_constant_rear_s", "steer_deadband_deg"):
        value = getattr(pf.params, name)
        lines.append(f"  {name} = {value:.10g} {PARAM_INFO[name].unit} ({parameter_origin(pf, name)})")
    lines.append("how the model is built (ESTIMATED: not from the parameters file):")
    lines.extend(f"  {n}" for n in notes)
    return lines


def write_xml(root: ET.Element, out: Path, header: list[str]) -> Path:
    """Write ``root`` indented, after an XML declaration and a comment of ``header`` lines."""
    ET.indent(root, space="  ")
    body = ET.tostring(root, encoding="unicode")
    text = "\n".join("  " + line.replace("--", "- -") for line in header)

    return replace_atomically(out, f'<?xml version="1.0" encoding="utf-8"?>\n<!--\n{text}\n-->\n{body}\n')
