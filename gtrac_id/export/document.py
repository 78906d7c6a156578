"""Exports that are parameters files themselves: JSON, YAML and the twin's config.

- ``json`` / ``yaml``: the same file in the other format.  Exact: loading the export
  gives a :class:`~gtrac_id.model.params.ParamsFile` equal to the source's (the same
  entries in the same order, values, std, fixed, status, model, transmission, the
  identified engine, correlation and fit block; floats are written with ``repr`` so that
  no digit is lost).
- ``twin``: the config that ``gtrac-id simulate --params`` and ``gtrac-id twin --params``
  read, resolved: the model level and transmission they would pick (``dynamic-linear``
  and ``cvt`` when the file says nothing) and the identified engine written out, and
  every parameter written with its value, so that the twin does not change when the
  model's defaults do.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml

from gtrac_id.errors import ParamsError, UsageError
from gtrac_id.model.params import PARAM_INFO, SCHEMA, ParamsFile, params_document
from gtrac_id.outputs import replace_atomically

__all__ = ["YAML_SUFFIXES", "document_format", "params_file_document", "twin_document", "write_document"]

YAML_SUFFIXES = (".yaml", ".yml")


def _entry(pf: ParamsFile, name: str) -> dict[str, Any]:
    entry = {
        "value": float(getattr(pf.params, name)),
        "std": pf.std.get(name),
        "unit": PARAM_INFO[name].unit,
        "fixed": bool(pf.fixed.get(name, False)),
    }
    if name in pf.status:
        entry["status"] = pf.status[name]
    return entry


def _engine_block(pf: ParamsFile) -> dict[str, Any]:
    block = pf.engine.to_dict()
    if pf.engine_identification is not None:
        block["identification"] = pf.engine_identification
    return block


def params_file_document(pf: ParamsFile) -> dict[str, Any]:
    """The document of ``pf`` holding exactly the entries the file held, in its order."""
    doc: dict[str, Any] = {"schema": SCHEMA}
    if pf.model is not None:
        doc["model"] = pf.model
    doc["transmission"] = pf.transmission
    if pf.engine is not None:
        doc["engine"] = _engine_block(pf)
    doc["parameters"] = {name: _entry(pf, name) for name in pf.given}
    if pf.correlation is not None:
        doc["correlation"] = pf.correlation
    if pf.fit is not None:
        doc["fit"] = pf.fit
    return doc


def twin_document(pf: ParamsFile) -> dict[str, Any]:
    """The resolved twin config of ``pf``: model, transmission and every parameter."""
    return params_document(
        pf.params,
        std=pf.std,
        fixed=pf.fixed,
        model=pf.model or "dynamic-linear",
        transmission=pf.transmission,
        correlation=pf.correlation,
        fit=pf.fit,
        engine=pf.engine,
        engine_identification=pf.engine_identification,
        status=pf.status,
    )


def document_format(out: Path, to: str) -> str:
    """``"json"`` or ``"yaml"``: the format that ``load_params`` will read ``out`` as.

    Raises
    ------
    UsageError
        ``--to json`` or ``--to yaml`` with a suffix that says the other format (the
        readers choose the format by the suffix, so such a file could not be read back).
    """
    is_yaml = out.suffix.lower() in YAML_SUFFIXES
    if to == "yaml" and not is_yaml:
        raise UsageError("--to yaml writes YAML: name the output .yaml or .yml", out)
    if to == "json" and is_yaml:
        raise UsageError("--to json writes JSON: name the output .json", out)
    return "yaml" if is_yaml else "json"


def _check_plain(value: Any, where: str, out: Path) -> None:
    """Only what both JSON and YAML hold as the same value (no dates, bytes, ...)."""
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise ParamsError(f"{where}: key {key!r} is not a string", out)
            _check_plain(item, f"{where}.{key}", out)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _check_plain(item, f"{where}[{i}]", out)
    elif not (value is None or isinstance(value, (str, bool, int, float))):
        raise ParamsError(f"{where}: a {type(value).__name__} cannot be written to JSON and YAML alike", out)


def write_document(doc: dict[str, Any], out: Path, fmt: str) -> Path:
    """Write a params document as JSON or YAML (``fmt``); returns ``out``."""
    for section in ("correlation", "fit"):
        if section in doc:
            _check_plain(doc[section], section, out)
    if fmt == "yaml":
        # safe_dump writes floats with repr (every digit) and keeps the order; non-ASCII
        # is escaped, because PyYAML's allow_unicode writes NEL and U+2028 raw, which
        # YAML then reads back as line breaks (the round trip would not be exact).
        text = yaml.safe_dump(doc, sort_keys=False, allow_unicode=False)
    else:
        text = json.dumps(doc, indent=2, ensure_ascii=False) + "\n"

    return replace_atomically(out, text)  # whole or not at all; never over the source (gtrac_id.outputs)

