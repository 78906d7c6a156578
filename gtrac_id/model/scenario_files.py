"""Scenario files (YAML or JSON): the schema of :mod:`gtrac_id.model.scenarios`."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from gtrac_id.errors import UsageError
from gtrac_id.model.scenario_types import (
    SCHEMA,
    SEGMENT_FILE_TO_ATTR,
    SEGMENT_KEYS,
    SEGMENT_OPTIONAL,
    SEGMENT_REQUIRED,
    Scenario,
    Segment,
    commands,
    setpoints_from_dict,
)
from gtrac_id.outputs import replace_atomically


# --- files -------------------------------------------------------------------------------


def _segment_from_dict(data: Any, where: str) -> Segment:
    if not isinstance(data, Mapping):
        raise UsageError(f"{where}: {data!r} is not a mapping")
    for key in data:
        if key not in SEGMENT_KEYS:
            raise UsageError(f"{where}.{key}: unknown field; known: {', '.join(SEGMENT_KEYS)}")
    for key in ("channel", "type", "start_s", "end_s"):
        if key not in data:
            raise UsageError(f"{where}.{key}: is required")
    kind = data["type"]
    if kind in SEGMENT_REQUIRED:
        for key in SEGMENT_REQUIRED[kind]:
            if key not in data:
                raise UsageError(f"{where}.{key}: is required by a {kind} segment")
    for key in ("channel", "type"):
        if not isinstance(data[key], str):
            raise UsageError(f"{where}.{key}: {data[key]!r} is not a string")
    seg = object.__new__(Segment)
    for name in ("channel", "type", "start_s", "end_s"):
        object.__setattr__(seg, name, data[name])
    for key, attr in SEGMENT_FILE_TO_ATTR.items():
        object.__setattr__(seg, attr, data.get(key))
    seg._validate(where)
    return seg


def scenario_from_dict(data: Any) -> Scenario:
    """A Scenario from the file's mapping (see the module doc); UsageError naming the field."""
    if not isinstance(data, Mapping):
        raise UsageError("the file is not a mapping of name, kind, duration_s, segments")
    known = ("schema", "name", "description", "kind", "duration_s", "setpoints", "segments")
    for key in data:
        if key not in known:
            raise UsageError(f"{key}: unknown field; known: {', '.join(known)}")
    if "schema" in data and data["schema"] != SCHEMA:
        raise UsageError(f"schema: {data['schema']!r} is not {SCHEMA!r}")
    for key in ("name", "duration_s", "segments"):
        if key not in data:
            raise UsageError(f"{key}: is required")
    segments = data["segments"]
    if not isinstance(segments, list):
        raise UsageError(f"segments: {segments!r} is not a list")
    description = data.get("description", "")
    if description is None:
        description = ""
    setpoints = setpoints_from_dict(data.get("setpoints") or {})
    return Scenario(
        name=data["name"],
        description=description,
        kind=data.get("kind", "other"),
        setpoints=setpoints,
        duration_s=data["duration_s"],
        segments=tuple(_segment_from_dict(s, f"segments[{i}]") for i, s in enumerate(segments)),
    )


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The file's mapping of ``scenario`` (plain types; None for 'no limit')."""
    segments = []
    for seg in scenario.segments:
        d: dict[str, Any] = {"channel": seg.channel, "type": seg.type,
                             "start_s": seg.start_s, "end_s": seg.end_s}
        takes = SEGMENT_REQUIRED[seg.type] + SEGMENT_OPTIONAL[seg.type]
        for key, attr in SEGMENT_FILE_TO_ATTR.items():  # in the file's order: value, from, to, ...
            value = getattr(seg, attr)
            if key in takes and (value is not None or key in SEGMENT_REQUIRED[seg.type]):
                d[key] = value
        segments.append(d)
    return {
        "schema": SCHEMA,
        "name": scenario.name,
        "description": scenario.description,
        "kind": scenario.kind,
        "duration_s": scenario.duration_s,
        "setpoints": scenario.setpoints.as_dict(),
        "segments": segments,
    }


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def load_scenario(path: str | Path) -> Scenario:
    """A scenario from a YAML (.yaml/.yml, or any other suffix) or JSON (.json) file.

    Every problem is a one-line UsageError naming the field, with ``path`` as its path.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UsageError("no such scenario file", path) from None
    except IsADirectoryError:
        raise UsageError("is a directory, not a scenario file", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read the scenario file: {_one_line(exc)}", path) from None
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise UsageError(f"not valid JSON: {exc.msg} at line {exc.lineno} column "
                             f"{exc.colno}", path) from None
    else:
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            problem = getattr(exc, "problem", None) or type(exc).__name__
            where = "" if mark is None else f" at line {mark.line + 1} column {mark.column + 1}"
            raise UsageError(f"not valid YAML: {_one_line(problem)}{where}", path) from None
    try:
        scenario = scenario_from_dict(data)
        commands(scenario)  # the values must fit the command messages
    except UsageError as exc:
        raise UsageError(_one_line(exc.message), path) from None
    return scenario


def dump_scenario(scenario: Scenario, path: str | Path) -> None:
    """Write ``scenario`` as YAML (.yaml/.yml) or JSON (.json); ``load_scenario`` gives it back."""
    path = Path(path)
    data = scenario_to_dict(scenario)
    suffix = path.suffix.lower()
    if suffix == ".json":
        text = json.dumps(data, indent=2) + "\n"
    elif suffix in (".yaml", ".yml"):
        text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100)
    else:
        raise UsageError(f"a scenario file ends in .yaml, .yml or .json, not {suffix!r}", path)

    replace_atomically(path, text)
