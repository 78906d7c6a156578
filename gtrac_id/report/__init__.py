"""The validation report: real against twin logs, as one self-contained HTML file and a PDF.

:func:`build_report` is the entry point (``gtrac-id report``); the tolerances of its
pass/fail checks are in :mod:`gtrac_id.report.tolerances`.
"""

from gtrac_id.report.build import build_report
from gtrac_id.report.tolerances import DEFAULT_TOLERANCES, parse_tolerances

__all__ = ["build_report", "DEFAULT_TOLERANCES", "parse_tolerances"]
