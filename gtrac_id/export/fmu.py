"""``--to fmu``: an FMI 2.0 co-simulation FMU of the fitted model, built with pythonfmu.

The FMU holds the slave (:mod:`gtrac_id.export.fmu_slave`), the model's own source
(``gtrac_id/__init__.py``, ``errors.py`` and ``model/``, so the FMU steps exactly the
equations it was exported with), the twin config of the parameters file as the
parameters' start values, and pythonfmu's binaries for linux64 and win64.

Running it needs a Python 3 with numpy and casadi: a Python host (fmpy, OMSimulator's
Python API, a Mevea-like tool scripted in Python) runs it in its own interpreter.  A
host that is not Python (Simulink, Dymola) needs that interpreter loadable by the
FMU's binary: on Linux pythonfmu's library does not link libpython, so the host must be
started with ``LD_PRELOAD=/path/to/libpython3.X.so``, ``PYTHONHOME`` set to that Python's
prefix (``sys.base_prefix``) and ``PYTHONPATH`` to a site-packages with numpy and casadi
(tested with a C master, tests/test_export_fmu.py).  Windows hosts were not tested here
(pythonfmu's documentation describes them).

The modelDescription.xml that pythonfmu writes is completed with the variables' units
(a ``UnitDefinitions`` section and ``unit`` attributes, in Modelica unit syntax).
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path
from typing import Any

from gtrac_id import __version__
from gtrac_id.errors import GtracError, UsageError
from gtrac_id.export.document import twin_document
from gtrac_id.model.params import PARAM_INFO, ParamsFile
from gtrac_id.outputs import AtomicOutput, check_not_input

__all__ = ["FMU_MODEL_IDENTIFIER", "variable_unit", "write_fmu"]

#: The FMU's model identifier (the slave class's name; names its binaries).
FMU_MODEL_IDENTIFIER = "GtracTwin"

_SLAVE_MODULE = "gtrac_twin_slave"

# PARAM_INFO's units in Modelica unit syntax (what Dymola and Simulink parse)
_MODELICA = {"kg m^2": "kg.m2", "deg/s": "deg/s", "1/s": "1/s", "s/m": "s/m", "1/m": "1/m"}

# the units of inputs, outputs and start values, by the end of their names
_SUFFIX_UNITS = (("_mps2", "m/s2"), ("_mps", "m/s"), ("_dps", "deg/s"), ("_radps", "rad/s"), ("_rpm", "rev/min"),
                 ("_pct", "%"), ("_per_m", "1/m"), ("_deg", "deg"), ("_m", "m"), ("_s", "s"))


def variable_unit(name: str) -> str | None:
    """The unit of an FMU variable (Modelica syntax), None for a dimensionless one."""
    if name in PARAM_INFO:
        unit = PARAM_INFO[name].unit
        return _MODELICA.get(unit, unit) or None
    for suffix, unit in _SUFFIX_UNITS:
        if name.endswith(suffix):
            return unit
    return None


def _model_sources(dest: Path) -> None:
    """Copy the model's source (``gtrac_id/__init__.py``, ``errors.py``, ``model/*.py``) under ``dest``."""
    package = Path(__file__).parent.parent  # gtrac_id/
    (dest / "gtrac_id" / "model").mkdir(parents=True)
    for name in ("__init__.py", "errors.py"):
        shutil.copy2(package / name, dest / "gtrac_id" / name)
    for src in sorted((package / "model").glob("*.py")):
        shutil.copy2(src, dest / "gtrac_id" / "model" / src.name)


def _complete_description(xml_bytes: bytes, note: str, starts: dict[str, float]) -> bytes:
    """pythonfmu's modelDescription.xml completed: ``unit`` attributes and their
    ``UnitDefinitions``, the outputs as ``InitialUnknowns`` (FMI 2.0 requires them),
    parameter start values with every digit (pythonfmu writes 16) and ``note``
    appended to the description."""
    root = ET.fromstring(xml_bytes)
    root.set("description", f"{root.get('description', '')} {note}".strip())
    units: list[str] = []
    for var in root.iter("ScalarVariable"):
        real = var.find("Real")
        name = var.get("name", "")
        unit = variable_unit(name)
        if real is not None and unit is not None:
            real.set("unit", unit)
            if unit not in units:
                units.append(unit)
        if real is not None and name in starts:
            real.set("start", repr(float(starts[name])))
    if units:
        defs = ET.Element("UnitDefinitions")
        for unit in units:
            ET.SubElement(defs, "Unit", name=unit)
        # the schema's order: ModelExchange/CoSimulation, then UnitDefinitions
        index = max(i for i, child in enumerate(root) if child.tag in ("ModelExchange", "CoSimulation")) + 1
        root.insert(index, defs)
    structure = root.find("ModelStructure")
    outputs = structure.find("Outputs") if structure is not None else None
    if outputs is not None and structure.find("InitialUnknowns") is None:
        initial = ET.SubElement(structure, "InitialUnknowns")
        for unknown in outputs.findall("Unknown"):
            ET.SubElement(initial, "Unknown", index=unknown.get("index", ""))
    ET.indent(root, space="  ")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8", xml_declaration=False)


def _rewrite_description(fmu: Path, out: Path, note: str, starts: dict[str, float], inputs: Any = ()) -> None:
    """Copy the built ``fmu`` to ``out`` with its modelDescription.xml completed, whole or
    not at all (:mod:`gtrac_id.outputs`)."""
    with AtomicOutput(out, inputs=inputs) as target:
        with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(target.open("wb"), "w", zipfile.ZIP_DEFLATED) as dst:
            for item in src.infolist():
                data = src.read(item.filename)
                if item.filename == "modelDescription.xml":
                    data = _complete_description(data, note, starts)
                dst.writestr(item.filename, data)


def write_fmu(pf: ParamsFile, out: Path, source: Path | None = None) -> Path:
    """Build the FMI 2.0 co-simulation FMU of ``pf`` at ``out`` (``.fmu``); returns ``out``.

    The FMU's parameters start at the file's values (every parameter of the model, the
    file's model level, ``dynamic-linear`` if it has none, and its transmission).

    Raises
    ------
    UsageError
        ``out`` does not end in ``.fmu``.
    GtracError
        pythonfmu is not installed or has no binary for this platform.
    """
    if out.suffix.lower() != ".fmu":
        raise UsageError("--to fmu writes an FMU: name the output .fmu", out)
    try:
        from pythonfmu.builder import FmuBuilder
    except ImportError:
        raise GtracError("--to fmu needs pythonfmu (pip install pythonfmu)") from None
    if not FmuBuilder.has_binary():
        raise GtracError("pythonfmu has no FMU binary for this platform (it ships linux64 and win64)")
    # deferred: the slave imports pythonfmu at its top; imported once pythonfmu is known there
    import gtrac_id.export.fmu_slave as fmu_slave

    check_not_input(out, (source,) if source is not None else ())
    saved_path = list(sys.path)
    with tempfile.TemporaryDirectory(prefix="gtrac_fmu_") as tmp_name:
        tmp = Path(tmp_name)
        script = tmp / "src" / f"{_SLAVE_MODULE}.py"
        script.parent.mkdir()
        shutil.copy2(fmu_slave.__file__, script)
        files = tmp / "files"
        files.mkdir()
        config = files / fmu_slave.CONFIG_NAME
        config.write_text(json.dumps(twin_document(pf), indent=2) + "\n", encoding="utf-8")
        _model_sources(files)
        try:
            # built in the scratch folder, then copied to ``out`` with its description completed
            built = FmuBuilder.build_FMU(script, dest=tmp / "build" / out.name,
                                         project_files=[config, files / "gtrac_id"])
        finally:
            # pythonfmu puts the script's folder on sys.path and imports the slave by name
            sys.path[:] = saved_path
            sys.modules.pop(_SLAVE_MODULE, None)
        what = f"{pf.model or 'dynamic-linear'}, {pf.transmission}"
        _rewrite_description(Path(built), out,
                             f"({what}; exported by gtrac-id {__version__} from {source or 'a parameters object'})",
                             pf.params.as_dict(), inputs=(source,) if source is not None else ())
    return out
