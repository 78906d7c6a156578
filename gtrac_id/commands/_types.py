"""The argparse types of the options, now :mod:`gtrac_id.argtypes` (below the runner,
which types ``--jobs`` with them); kept under this name for the twin's commands."""

from gtrac_id.argtypes import checked_by, integer, number

__all__ = ["integer", "number", "checked_by"]
