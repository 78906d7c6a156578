"""The validation report: real against twin logs, as one self-contained HTML file and a PDF.

:func:`build_report` (:mod:`gtrac_id.report.build`) is the entry point (``gtrac-id
report``); the tolerances of its pass/fail checks are in :mod:`gtrac_id.report.tolerances`.
"""

from __future__ import annotations

from typing import Any

from gtrac_id.report.tolerances import DEFAULT_TOLERANCES, parse_tolerances

__all__ = ["build_report", "DEFAULT_TOLERANCES", "parse_tolerances"]


def __getattr__(name: str) -> Any:
    if name == "build_report":
        # `gtrac-id report --help` reads the tolerances alone: the build waits for a report
        # deferred: matplotlib, the model and the analysis (0.7 s)
        from gtrac_id.report.build import build_report

        return build_report
    raise AttributeError(f"module 'gtrac_id.report' has no attribute {name!r}")
