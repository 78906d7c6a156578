"""The canonical parameters of the built-in model, and the ``gtrac-id/params/1`` file.

:class:`Params` holds every canonical parameter of docs/formats.md ('The parameters file'), with
defaults for a Lindner Lintrac 130 class tractor (about 5 t, 2.5 m wheelbase, 136 hp).
:data:`PARAM_NAMES` fixes the order of the parameter vector that the CasADi model takes
(:meth:`Params.to_vector`, :meth:`Params.from_vector`); :data:`PARAM_INFO` gives each
parameter's unit and physical bounds.

The defaults are engineering estimates for the class of machine, not measurements of the
G-trac: they are what the fit starts from, and what the twin uses until a fit exists.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from gtrac_id.errors import ParamsError
from gtrac_id.model.powertrain import EngineMap

__all__ = [
    "MODEL_NAMES",
    "PARAM_INFO",
    "PARAM_NAMES",
    "SCHEMA",
    "TRANSMISSIONS",
    "ParamInfo",
    "Params",
    "ParamsFile",
    "load_params",
    "read_params_document",
    "parse_fix",
    "parse_prior",
    "save_params",
]

SCHEMA = "gtrac-id/params/1"

#: The ``model`` names of the file, one per vehicle level (1, 2, 3).
MODEL_NAMES = {1: "kinematic", 2: "dynamic-linear", 3: "dynamic-lugre"}

#: The file's ``transmission`` values: the power-split CVT (the default) or the stepped
#: powershift box (:class:`gtrac_id.model.vehicle.ModelOptions`).
TRANSMISSIONS: tuple[str, ...] = ("cvt", "stepped")


@dataclass(frozen=True)
class Params:
    """Every canonical parameter of the built-in model (SI units, in the names).

    Angles are in degrees where the name says ``_deg``; everything else is SI.
    Create a changed copy with ``dataclasses.replace(p, mass_kg=5300.0)`` or
    :meth:`replace`.
    """

    # Chassis ---------------------------------------------------------------------------
    # Lintrac 130 brochure class: ~4.6 t unladen; with front ballast and the G-trac
    # automation kit about 5 t (the "about 5 t").
    mass_kg: float = 5000.0
    # Iz ~= m * lf * lr (dynamic index 1, a common first estimate for tractors):
    # 5000 * 1.5 * 1.0 = 7500 kg m^2.
    yaw_inertia_kgm2: float = 7500.0
    # Lintrac 130 class wheelbase ~2.5 m (the figure).
    wheelbase_m: float = 2.5
    # 40 % of the weight on the front axle unballasted (typical 4WD tractor 40/60):
    # lr = 0.4 L = 1.0 m, so lf = 1.5 m.
    cog_to_front_axle_m: float = 1.5
    # Agricultural radial tyres on firm ground: cornering coefficient about 4-6 per rad
    # of vertical load (lower than road tyres, ~10-15/rad).  Front axle load ~19.6 kN
    # -> ~4/rad * 19.6 kN = 80 kN/rad; rear ~29.4 kN at ~5/rad = 150 kN/rad.  This gives
    # a mildly understeering vehicle (K > 0).
    cornering_stiffness_front_n_per_rad: float = 80000.0
    cornering_stiffness_rear_n_per_rad: float = 150000.0
    # Steering actuators ----------------------------------------------------------------
    # Electro-hydraulic axle steering: first-order lag ~0.2 s at the front, a little
    # slower at the rear (smaller cylinder, longer hoses); to be identified.
    steer_time_constant_front_s: float = 0.2
    steer_time_constant_rear_s: float = 0.25
    # Hydraulic steering rates of tractors are typically 15-30 deg/s at the wheels.
    steer_rate_limit_front_deg_s: float = 25.0
    steer_rate_limit_rear_deg_s: float = 20.0
    # Half-width subtracted from the steering error, both axles (valve overlap + sensor
    # resolution): a few tenths of a degree.
    steer_deadband_deg: float = 0.2
    # Mechanical stops: the 35 deg turn test needs > 35 deg at the front; the rear axle
    # of the Lintrac steers about 20 deg.  Assumed, identified by min_turn_radius.
    steer_limit_front_deg: float = 40.0
    steer_limit_rear_deg: float = 20.0
    # Driveline ------------------------------------------------------------------------
    # Rear tyre 540/65 R34 class: free diameter ~1.57 m; dynamic rolling radius ~0.95 *
    # free radius ~= 0.74 m.
    rolling_radius_m: float = 0.74
    # Tractor tyres on firm soil/grass: 0.02 (asphalt) .. 0.05 (tilled); firm field 0.03.
    rolling_resistance_coeff: float = 0.03
    # Power-split CVT plus axles: 0.80-0.88 in the middle of the range.
    driveline_efficiency: float = 0.85
    # Largest rate of DriveSpeedRatio (rear wheel / engine angular speed): top speed
    # (ratio ~0.065 at 40 km/h and 2200 rpm) reached in ~6-7 s of ratio sweep.
    cvt_ratio_rate_per_s: float = 0.01
    # Multiplies the nominal full-load curve of gtrac_id.model.powertrain (1 = nominal).
    engine_torque_scale: float = 1.0
    # 4.4 l four-cylinder crank + flywheel (~1.3 kg m^2) plus the CVT input side
    # (~0.7 kg m^2) at the crankshaft.
    engine_inertia_kgm2: float = 2.0
    # GNSS antenna ------------------------------------------------------------------------
    # Dual-antenna receiver on the cab roof, roughly above the CoG, on the centre line.
    antenna_x_m: float = 1.2
    antenna_y_m: float = 0.0
    # LuGre (normalised by the vertical load; Canudas de Wit et al. 2003 style), values
    # for a soft agricultural tyre on soil: stiffer bristles than road tyres are not
    # plausible, lower friction and a lower Stribeck velocity.
    lugre_sigma0_per_m: float = 40.0
    lugre_sigma1_per_m: float = 4.9
    lugre_sigma2_s_per_m: float = 0.0018
    lugre_mu_c: float = 0.6
    lugre_mu_s: float = 0.8
    lugre_vs_mps: float = 3.0
    # Four-wheel drive: the share of drive torque to the front axle follows the static
    # front load (40 %) for a tractor with a front-axle lead near 1.
    front_drive_torque_share: float = 0.4
    # Friction circle mu: firm dry soil / stubble 0.6-0.8; 0.8 on a dry track.
    tyre_friction_coeff: float = 0.8

    def check(self, path: str | Path | None = None) -> Params:
        """Check the relations between parameters; returns ``self``.

        Raises
        ------
        ParamsError
            ``cog_to_front_axle_m`` not inside the wheelbase, or ``lugre_mu_s`` below
            ``lugre_mu_c``.
        """
        if not 0 < self.cog_to_front_axle_m < self.wheelbase_m:
            raise ParamsError(
                f"parameter 'cog_to_front_axle_m' ({self.cog_to_front_axle_m:g} m) must lie inside "
                f"the wheelbase ({self.wheelbase_m:g} m)", path)
        if self.lugre_mu_s < self.lugre_mu_c:
            raise ParamsError(
                f"parameter 'lugre_mu_s' ({self.lugre_mu_s:g}) must not be below lugre_mu_c "
                f"({self.lugre_mu_c:g})", path)
        return self

    def to_vector(self) -> np.ndarray:
        """The parameters as a float vector, shape (n_params,), in :data:`PARAM_NAMES` order."""
        return np.array([float(getattr(self, n)) for n in PARAM_NAMES], dtype=float)

    @classmethod
    def from_vector(cls, vector: Any) -> Params:
        """The inverse of :meth:`to_vector`: ``vector`` is array-like, shape (n_params,)."""
        v = np.asarray(vector, dtype=float).reshape(-1)
        if v.size != len(PARAM_NAMES):
            raise ParamsError(f"parameter vector has {v.size} values, expected {len(PARAM_NAMES)}")
        return cls(**{n: float(x) for n, x in zip(PARAM_NAMES, v)})

    def replace(self, **changes: float) -> Params:
        """A copy with some values changed; an unknown name is a :class:`ParamsError`."""
        for name in changes:
            _check_name(name)
        return dataclasses.replace(self, **{k: float(v) for k, v in changes.items()})

    def as_dict(self) -> dict[str, float]:
        """``{name: value}`` in :data:`PARAM_NAMES` order."""
        return {n: float(getattr(self, n)) for n in PARAM_NAMES}


#: The fixed order of the parameter vector (the dataclass field order).
PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in fields(Params))


class ParamInfo(NamedTuple):
    """Unit and physical bounds of one parameter (inclusive)."""

    unit: str
    lower: float
    upper: float


#: name -> (unit, lower, upper).  The bounds are physical plausibility limits, used to
#: reject bad files and options and as box constraints of the fit.
PARAM_INFO: dict[str, ParamInfo] = {
    "mass_kg": ParamInfo("kg", 500.0, 30000.0),
    "yaw_inertia_kgm2": ParamInfo("kg m^2", 100.0, 200000.0),
    "wheelbase_m": ParamInfo("m", 1.0, 6.0),
    "cog_to_front_axle_m": ParamInfo("m", 0.05, 5.95),
    "cornering_stiffness_front_n_per_rad": ParamInfo("N/rad", 1000.0, 2.0e6),
    "cornering_stiffness_rear_n_per_rad": ParamInfo("N/rad", 1000.0, 2.0e6),
    "steer_time_constant_front_s": ParamInfo("s", 0.005, 5.0),
    "steer_time_constant_rear_s": ParamInfo("s", 0.005, 5.0),
    "steer_rate_limit_front_deg_s": ParamInfo("deg/s", 0.5, 500.0),
    "steer_rate_limit_rear_deg_s": ParamInfo("deg/s", 0.5, 500.0),
    "steer_deadband_deg": ParamInfo("deg", 0.0, 5.0),
    "steer_limit_front_deg": ParamInfo("deg", 1.0, 80.0),
    "steer_limit_rear_deg": ParamInfo("deg", 0.0, 80.0),
    "rolling_radius_m": ParamInfo("m", 0.2, 1.5),
    "rolling_resistance_coeff": ParamInfo("", 0.0, 0.5),
    "driveline_efficiency": ParamInfo("", 0.3, 1.0),
    "cvt_ratio_rate_per_s": ParamInfo("1/s", 1.0e-4, 1.0),
    "engine_torque_scale": ParamInfo("", 0.2, 2.0),
    "engine_inertia_kgm2": ParamInfo("kg m^2", 0.05, 50.0),
    "antenna_x_m": ParamInfo("m", -10.0, 10.0),
    "antenna_y_m": ParamInfo("m", -5.0, 5.0),
    "lugre_sigma0_per_m": ParamInfo("1/m", 1.0, 5000.0),
    "lugre_sigma1_per_m": ParamInfo("s/m", 0.0, 100.0),
    "lugre_sigma2_s_per_m": ParamInfo("s/m", 0.0, 1.0),
    "lugre_mu_c": ParamInfo("", 0.05, 2.0),
    "lugre_mu_s": ParamInfo("", 0.05, 2.5),
    "lugre_vs_mps": ParamInfo("m/s", 0.01, 50.0),
    "front_drive_torque_share": ParamInfo("", 0.0, 1.0),
    "tyre_friction_coeff": ParamInfo("", 0.05, 2.0),
}
assert tuple(PARAM_INFO) == PARAM_NAMES, "PARAM_INFO must list PARAM_NAMES in order"


def _check_name(name: str, path: str | Path | None = None) -> None:
    if name not in PARAM_INFO:
        raise ParamsError(f"unknown parameter '{name}'", path)


def _check_bounds(name: str, value: float, path: str | Path | None = None, what: str = "value") -> None:
    info = PARAM_INFO[name]
    if not (info.lower <= value <= info.upper):
        raise ParamsError(
            f"parameter '{name}': {what} {value:g} is outside [{info.lower:g}, {info.upper:g}] {info.unit}".rstrip(),
            path,
        )


def _number(x: Any) -> float | None:
    """``x`` as a finite float, or None if it is not a number (bools are not numbers)."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class ParamsFile:
    """The content of a ``gtrac-id/params/1`` file.

    Attributes
    ----------
    params : Params
        Every parameter: the file's values, the defaults for the rest.
    std : dict of str to float or None
        Standard deviation of each parameter, None where unknown (every name present).
    fixed : dict of str to bool
        Whether the fit holds each parameter fixed (every name present; default False).
    given : tuple of str
        The names the file actually held, in file order.
    model : str or None
        The file's ``model`` (one of :data:`MODEL_NAMES`' values), if given.
    correlation, fit : dict or None
        The file's ``correlation`` and ``fit`` sections, as read.
    transmission : str
        The file's ``transmission`` (one of :data:`TRANSMISSIONS`), ``"cvt"`` when the
        file does not say.
    engine : EngineMap or None
        The file's ``engine`` block (full-load curve, governor, friction: an engine
        identified from logs, :func:`gtrac_id.ident.engine.identify_engine`), None when
        the file has none (the built-in engine).
    engine_identification : dict or None
        What the engine block says of how it was identified, as read.
    status : dict of str to str
        Each entry's ``status`` where the file gives one (:data:`STATUSES`: what a fit
        says its value is).
    """

    params: Params
    std: dict[str, float | None]
    fixed: dict[str, bool]
    given: tuple[str, ...]
    model: str | None = None
    correlation: dict[str, Any] | None = None
    fit: dict[str, Any] | None = None
    transmission: str = "cvt"
    engine: EngineMap | None = None
    engine_identification: dict[str, Any] | None = None
    status: dict[str, str] = dataclasses.field(default_factory=dict)


_TOP_KEYS = {"schema", "model", "transmission", "engine", "parameters", "correlation", "fit"}
_ENGINE_KEYS = {"full_load_curve", "rated_speed_rpm", "idle_speed_rpm", "governor_droop", "friction_torque_nm",
                "identification"}


def _engine_block(block: Any, path: str | Path | None) -> tuple[EngineMap | None, dict[str, Any] | None]:
    """The ``engine`` block as an :class:`EngineMap` (one-line ParamsError when malformed)."""
    if block is None:
        return None, None
    if not isinstance(block, dict):
        raise ParamsError("'engine' must be an object", path)
    for key in block:
        if key not in _ENGINE_KEYS:
            raise ParamsError(f"engine: unknown key '{key}' (expected {', '.join(sorted(_ENGINE_KEYS))})", path)
    curve = block.get("full_load_curve")
    if curve is not None and not (isinstance(curve, dict) and set(curve) <= {"engine_speed_rpm", "torque_nm"}):
        raise ParamsError("engine: 'full_load_curve' must be an object of engine_speed_rpm and torque_nm lists", path)
    ident = block.get("identification")
    if ident is not None and not isinstance(ident, dict):
        raise ParamsError("engine: 'identification' must be an object", path)
    try:
        return EngineMap.from_dict(block), ident
    except (TypeError, ValueError) as exc:
        raise ParamsError(f"engine: {exc}", path) from None
_ENTRY_KEYS = {"value", "std", "unit", "fixed", "status"}
#: The values of a parameter entry's ``status`` (:attr:`gtrac_id.ident.FitResult.status`).
STATUSES = ("fitted", "fixed", "held", "unused", "identified", "not converged", "not fitted")


def read_params_document(path: Path) -> Any:
    """Parse a params file (JSON, or YAML by its suffix) into plain data; one-line
    :class:`ParamsError` naming the file when it cannot be read or parsed."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ParamsError(f"cannot read: {exc.strerror or exc}", path) from None
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml  # deferred: an FMU carries model/ and errors.py, and may have no PyYAML

        try:
            return yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f" at line {mark.line + 1}" if mark is not None else ""
            raise ParamsError(f"not valid YAML{where}", path) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ParamsError(f"not valid JSON at line {exc.lineno} column {exc.colno}", path) from None


def _document_header(doc: Any, path) -> tuple[str | None, str]:
    """Check a params document's top level; return its model (None: not given) and transmission."""
    if not isinstance(doc, dict):
        raise ParamsError("a parameters file must hold an object at the top", path)
    for key in doc:
        if key not in _TOP_KEYS:
            raise ParamsError(f"unknown key '{key}' (expected {', '.join(sorted(_TOP_KEYS))})", path)
    schema = doc.get("schema", SCHEMA)
    if schema != SCHEMA:
        raise ParamsError(f"schema '{schema}' is not '{SCHEMA}'", path)
    model = doc.get("model")
    if model is not None and model not in MODEL_NAMES.values():
        raise ParamsError(f"unknown model '{model}' (expected {', '.join(MODEL_NAMES.values())})", path)
    transmission = doc.get("transmission", "cvt")
    if transmission not in TRANSMISSIONS:
        raise ParamsError(f"unknown transmission {transmission!r} (expected {' or '.join(TRANSMISSIONS)})", path)
    return model, transmission


def _parameter_entry(name, entry: Any, path) -> tuple[float, float | None, bool | None, str | None]:
    """Check one entry of ``parameters``; return its value, std, fixed and status (None: not given)."""
    _check_name(str(name), path)
    if not isinstance(entry, dict) or "value" not in entry:
        raise ParamsError(f"parameter '{name}': entry must be an object with a 'value'", path)
    for key in entry:
        if key not in _ENTRY_KEYS:
            raise ParamsError(f"parameter '{name}': unknown key '{key}'", path)
    value = _number(entry["value"])
    if value is None:
        raise ParamsError(f"parameter '{name}': value {entry['value']!r} is not a finite number", path)
    _check_bounds(name, value, path)
    std = fixed = status = None
    if entry.get("std") is not None:
        std = _number(entry["std"])
        if std is None or std < 0:
            raise ParamsError(f"parameter '{name}': std {entry['std']!r} is not a number >= 0", path)
    if "unit" in entry and entry["unit"] is not None and entry["unit"] != PARAM_INFO[name].unit:
        raise ParamsError(
            f"parameter '{name}': unit '{entry['unit']}' is not '{PARAM_INFO[name].unit}'", path
        )
    if "fixed" in entry:
        if not isinstance(entry["fixed"], bool):
            raise ParamsError(f"parameter '{name}': fixed must be true or false", path)
        fixed = entry["fixed"]
    if entry.get("status") is not None:
        if entry["status"] not in STATUSES:
            raise ParamsError(f"parameter '{name}': status {entry['status']!r} is not one of {', '.join(STATUSES)}",
                              path)
        status = entry["status"]
    return value, std, fixed, status


def parse_params_document(doc: Any, path: str | Path | None = None) -> ParamsFile:
    """Check a parsed params document (a dict) and fill it in from the defaults.

    Raises
    ------
    ParamsError
        One line naming the first problem (unknown parameter, malformed entry, bad value).
    """
    model, transmission = _document_header(doc, path)
    entries = doc.get("parameters", {})
    if entries is None:
        entries = {}
    if not isinstance(entries, dict):
        raise ParamsError("'parameters' must be an object of name: {value: ...}", path)
    values: dict[str, float] = {}
    std: dict[str, float | None] = {n: None for n in PARAM_NAMES}
    fixed: dict[str, bool] = {n: False for n in PARAM_NAMES}
    status: dict[str, str] = {}
    for name, entry in entries.items():
        value, s, fix, st = _parameter_entry(name, entry, path)
        values[name] = value
        if s is not None:
            std[name] = s
        if fix is not None:
            fixed[name] = fix
        if st is not None:
            status[name] = st
    for section in ("correlation", "fit"):
        if doc.get(section) is not None and not isinstance(doc[section], dict):
            raise ParamsError(f"'{section}' must be an object", path)
    engine, engine_ident = _engine_block(doc.get("engine"), path)
    return ParamsFile(
        params=Params(**values).check(path),
        std=std,
        fixed=fixed,
        given=tuple(entries),
        model=model,
        correlation=doc.get("correlation"),
        fit=doc.get("fit"),
        transmission=transmission,
        engine=engine,
        engine_identification=engine_ident,
        status=status,
    )


def load_params(path: str | Path) -> ParamsFile:
    """Read a ``gtrac-id/params/1`` file (JSON, or YAML by a ``.yaml``/``.yml`` suffix).

    The file may hold any subset of the parameters, each entry needing only ``value``;
    every other parameter takes its default.

    Raises
    ------
    ParamsError
        One line with the path: unreadable file, bad syntax, unknown parameter,
        malformed entry, value out of bounds, wrong unit.
    """
    path = Path(path)
    return parse_params_document(read_params_document(path), path)


def params_document(
    params: Params,
    *,
    std: Mapping[str, float | None] | None = None,
    fixed: Mapping[str, bool] | Any = None,
    model: str | None = None,
    correlation: Mapping[str, Any] | None = None,
    fit: Mapping[str, Any] | None = None,
    transmission: str | None = None,
    engine: EngineMap | None = None,
    engine_identification: Mapping[str, Any] | None = None,
    status: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """The ``gtrac-id/params/1`` document of ``params`` as a plain dict (every parameter).

    ``model``, ``transmission`` (one of :data:`TRANSMISSIONS`), ``engine`` (an
    :class:`EngineMap`, with ``engine_identification`` beside it) and each entry's
    ``status`` are written when given.
    """
    std = dict(std or {})
    fixed_map = dict(fixed or {})
    for name in list(std) + list(fixed_map):
        _check_name(name)
    doc: dict[str, Any] = {"schema": SCHEMA}
    if model is not None:
        doc["model"] = model
    if transmission is not None:
        if transmission not in TRANSMISSIONS:
            raise ParamsError(f"unknown transmission {transmission!r} (expected {' or '.join(TRANSMISSIONS)})")
        doc["transmission"] = transmission
    if engine is not None:
        doc["engine"] = engine.check().to_dict()
        if engine_identification is not None:
            doc["engine"]["identification"] = dict(engine_identification)
    doc["parameters"] = {
        n: {
            "value": float(getattr(params, n)),
            "std": None if std.get(n) is None else float(std[n]),  # type: ignore[arg-type]
            "unit": PARAM_INFO[n].unit,
            "fixed": bool(fixed_map.get(n, False)),
            **({"status": status[n]} if status and n in status else {}),
        }
        for n in PARAM_NAMES
    }
    if correlation is not None:
        doc["correlation"] = dict(correlation)
    if fit is not None:
        doc["fit"] = dict(fit)
    return doc


def save_params(path: str | Path, params: Params, **kwargs: Any) -> Path:
    """Write every parameter (value, std or null, unit, fixed) to ``path``.

    JSON, or YAML by a ``.yaml``/``.yml`` suffix.  Keyword arguments are those of
    :func:`params_document` (std, fixed, model, correlation, fit, transmission, engine).
    Returns the path.
    """
    path = Path(path)
    doc = params_document(params, **kwargs)
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml  # deferred: an FMU carries model/ and errors.py, and may have no PyYAML

        text = yaml.safe_dump(doc, sort_keys=False)
    else:
        text = json.dumps(doc, indent=2) + "\n"
    from gtrac_id.outputs import replace_atomically  # deferred: not in an FMU (model/ and errors.py only)

    return replace_atomically(path, text)  # whole or not at all (gtrac_id.outputs)


def _split_option(text: str, option: str, form: str) -> tuple[str, str]:
    name, sep, rest = str(text).partition("=")
    name = name.strip()
    if not sep or not name or not rest.strip():
        raise ParamsError(f"{option} '{text}' is not {form}")
    _check_name(name)
    return name, rest.strip()


def _option_number(text: str, option: str, name: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise ParamsError(f"{option} {name}: '{text}' is not a number") from None
    if not math.isfinite(x):
        raise ParamsError(f"{option} {name}: '{text}' is not a finite number")
    return x


def parse_fix(text: str) -> tuple[str, float]:
    """Parse ``--fix NAME=VALUE`` into ``(name, value)``.

    Raises
    ------
    ParamsError
        Not of the form NAME=VALUE, unknown name, bad number, value outside bounds.
    """
    name, rest = _split_option(text, "--fix", "NAME=VALUE")
    value = _option_number(rest, "--fix", name)
    _check_bounds(name, value)
    return name, value


def parse_prior(text: str) -> tuple[str, float, float]:
    """Parse ``--prior NAME=MEAN:STD`` into ``(name, mean, std)``.

    Raises
    ------
    ParamsError
        Not of the form NAME=MEAN:STD, unknown name, bad number, std <= 0, mean outside
        bounds.
    """
    name, rest = _split_option(text, "--prior", "NAME=MEAN:STD")
    mean_text, sep, std_text = rest.partition(":")
    if not sep:
        raise ParamsError(f"--prior '{text}' is not NAME=MEAN:STD")
    mean = _option_number(mean_text.strip(), "--prior", name)
    std = _option_number(std_text.strip(), "--prior", name)
    if std <= 0:
        raise ParamsError(f"--prior {name}: std {std:g} must be > 0")
    _check_bounds(name, mean, what="mean")
    return name, mean, std
