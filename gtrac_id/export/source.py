"""The parameters an export starts from: read, checked, and what each target needs.

A ``gtrac-id/params/1`` file may hold any subset of the parameters (the model's defaults
fill in the rest, :func:`gtrac_id.model.params.load_params`).  An export into a simulator
must not pass a default off as a fitted value, so every target names the parameters it
needs (:func:`required_parameters`) and :func:`check_required` refuses a file that lacks
any of them, unless the caller allows the defaults explicitly.
"""

from __future__ import annotations

import difflib
from functools import cache
from pathlib import Path
from typing import Any

import casadi as ca

from gtrac_id.errors import ParamsError
from gtrac_id.model.params import PARAM_NAMES, ParamsFile, parse_params_document, read_params_document
from gtrac_id.model.vehicle import ModelOptions, model_function

__all__ = [
    "GEOMETRY_PARAMETERS",
    "check_required",
    "load_source",
    "model_parameters",
    "parameter_origin",
    "required_parameters",
]

#: What the URDF and SDF models are made of: body mass and yaw inertia, the CoG, the
#: wheel positions and radius, the steering stops and rates, the GNSS antenna.
GEOMETRY_PARAMETERS: tuple[str, ...] = (
    "mass_kg",
    "yaw_inertia_kgm2",
    "wheelbase_m",
    "cog_to_front_axle_m",
    "rolling_radius_m",
    "steer_limit_front_deg",
    "steer_limit_rear_deg",
    "steer_rate_limit_front_deg_s",
    "steer_rate_limit_rear_deg_s",
    "antenna_x_m",
    "antenna_y_m",
)


def _check_unknown(doc: Any, path: Path) -> None:
    """Name every unknown parameter at once (the loader stops at the first)."""
    if not isinstance(doc, dict) or not isinstance(doc.get("parameters"), dict):
        return
    unknown = [str(n) for n in doc["parameters"] if n not in PARAM_NAMES]
    if not unknown:
        return
    parts = []
    for name in unknown:
        close = difflib.get_close_matches(name, PARAM_NAMES, n=1, cutoff=0.6)
        parts.append(f"'{name}'" + (f" (did you mean {close[0]}?)" if close else ""))
    word = "parameter" if len(unknown) == 1 else "parameters"
    raise ParamsError(f"unknown {word} {', '.join(parts)}", path)


def load_source(source: str | Path | ParamsFile) -> tuple[ParamsFile, Path | None]:
    """The parameters file to export, and its path (None for a :class:`ParamsFile`).

    Parameters
    ----------
    source : str, Path or ParamsFile
        A ``gtrac-id/params/1`` file (JSON, or YAML by a ``.yaml``/``.yml`` suffix), or
        one already loaded.

    Raises
    ------
    ParamsError
        One line naming the file and the problem; unknown parameter names are all named.
    """
    if isinstance(source, ParamsFile):
        return source, None
    path = Path(source)
    doc = read_params_document(path)
    _check_unknown(doc, path)
    return parse_params_document(doc, path), path


@cache
def model_parameters(model: str, transmission: str) -> tuple[str, ...]:
    """The parameters that the model's equations depend on, in canonical order.

    Found from the CasADi expressions themselves (``casadi.depends_on``), so it stays
    right when the model changes: the kinematic level does not use the tyre parameters,
    the stepped box does not use ``cvt_ratio_rate_per_s``, and so on.
    """
    f = model_function(model, ModelOptions(transmission=transmission))
    x = ca.SX.sym("x", f.size1_in(0))
    u = ca.SX.sym("u", f.size1_in(1))
    p = ca.SX.sym("p", f.size1_in(2))
    xdot, y = f(x, u, p)
    expr = ca.vertcat(xdot, y)
    return tuple(n for i, n in enumerate(PARAM_NAMES) if ca.depends_on(expr, p[i]))


def required_parameters(to: str, pf: ParamsFile) -> tuple[str, ...]:
    """The parameters that the export target ``to`` writes from the file.

    ``json`` and ``yaml`` convert the file as it is and need none; ``urdf`` and ``sdf``
    need :data:`GEOMETRY_PARAMETERS` (``sdf`` also ``tyre_friction_coeff``, the wheels'
    friction); ``twin`` and ``fmu`` need every parameter of the file's model level and
    transmission (:func:`model_parameters`; model ``dynamic-linear`` when the file has none).
    """
    if to in ("json", "yaml"):
        return ()
    if to == "urdf":
        return GEOMETRY_PARAMETERS
    if to == "sdf":
        return GEOMETRY_PARAMETERS + ("tyre_friction_coeff",)
    return model_parameters(pf.model or "dynamic-linear", pf.transmission)


def check_required(pf: ParamsFile, names: tuple[str, ...], to: str, path: Path | None,
                   allow_defaults: bool = False) -> tuple[str, ...]:
    """The names of ``names`` that the file does not hold (they take the defaults).

    Raises
    ------
    ParamsError
        Some are missing and ``allow_defaults`` is false; the message names them all.
    """
    missing = tuple(n for n in names if n not in pf.given)
    if missing and not allow_defaults:
        word = "parameter" if len(missing) == 1 else "parameters"
        raise ParamsError(
            f"missing {word} that --to {to} needs: {', '.join(missing)} "
            "(add them, or pass --allow-defaults to use the model's defaults)", path)
    return missing


def parameter_origin(pf: ParamsFile, name: str) -> str:
    """Where a parameter's value comes from, for comments: fitted, fixed, file or default."""
    if name not in pf.given:
        return "model default, not in the file"
    if pf.fixed.get(name):
        return "held fixed in the fit"
    std = pf.std.get(name)
    if std is not None:
        return f"fitted, std {std:.6g}"
    return "from the file"
