"""gtrac-id: validate the AMX G-trac digital twin against CAN logs and identify its parameters.

The functions of the data flow are importable from here (``gtrac_id.decode(...)``);
they are loaded on first use so that ``import gtrac_id`` stays light.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

from gtrac_id.errors import (  # noqa: E402
    DbcError,
    GtracError,
    LogFormatError,
    ParamsError,
    UnreadableLogError,
    UsageError,
)

__all__ = [
    "__version__",
    "GtracError",
    "LogFormatError",
    "UnreadableLogError",
    "DbcError",
    "ParamsError",
    "UsageError",
    "decode",
    "decode_to_file",
    "DecodeOptions",
    "read_log",
    "load_database",
    "load_manifest",
    "smooth_run",
    "log_metrics",
    "metrics_document",
    "compare_logs",
    "simulate_scenario",
    "write_replay_log",
    "build_report",
    "export_params",
    "Twin",
    "fit",
    "FitOptions",
    "FitResult",
]

_LAZY = {
    "decode": "gtrac_id.decoding.pipeline",
    "decode_to_file": "gtrac_id.decoding.pipeline",
    "DecodeOptions": "gtrac_id.decoding.options",
    "read_log": "gtrac_id.can.io",
    "load_database": "gtrac_id.can.dbc",
    "load_manifest": "gtrac_id.manifest",
    "smooth_run": "gtrac_id.analysis.estimate",
    "log_metrics": "gtrac_id.analysis.metrics",
    "metrics_document": "gtrac_id.analysis.metrics",
    "compare_logs": "gtrac_id.analysis.comparison",
    "simulate_scenario": "gtrac_id.sim.logs",
    "write_replay_log": "gtrac_id.sim.logs",
    "build_report": "gtrac_id.report",
    "export_params": "gtrac_id.export",
    "Twin": "gtrac_id.twin",
    "fit": "gtrac_id.ident",
    "FitOptions": "gtrac_id.ident",
    "FitResult": "gtrac_id.ident",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'gtrac_id' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
