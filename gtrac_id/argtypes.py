"""argparse types of the numeric options of the subcommands (and of the runner's ``--jobs``):
a bad value is one line (``error: argument --max-iter: expected a whole number >= 1, not '-1'``) and
exit status 2 before any work, never an error of the library it would reach."""

from __future__ import annotations

import argparse
import math

from gtrac_id.errors import UsageError

__all__ = ["integer", "number", "checked_by"]


def integer(minimum: int | None = None, maximum: int | None = None):
    """An argparse type: a whole number within [minimum, maximum]."""

    def parse(text: str) -> int:
        try:
            value = int(text, 10)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"expected a whole number{_range(minimum, maximum)}, "
                                             f"not {text!r}") from None
        if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"expected a whole number{_range(minimum, maximum)}, not {text!r}")
        return value

    parse.__name__ = "integer"
    return parse


def number(minimum: float | None = None, maximum: float | None = None, *, above: float | None = None,
           below: float | None = None):
    """An argparse type: a finite number within [minimum, maximum] (``above``/``below``:
    strictly)."""

    def parse(text: str) -> float:
        want = _range(minimum, maximum, above, below)
        try:
            value = float(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"expected a number{want}, not {text!r}") from None
        if (not math.isfinite(value) or (minimum is not None and value < minimum)
                or (maximum is not None and value > maximum) or (above is not None and value <= above)
                or (below is not None and value >= below)):
            raise argparse.ArgumentTypeError(f"expected a finite number{want}, not {text!r}")
        return value

    parse.__name__ = "number"
    return parse


def _range(minimum=None, maximum=None, above=None, below=None) -> str:
    parts = [f"{op} {bound:g}" for op, bound in ((">=", minimum), (">", above), ("<=", maximum), ("<", below))
             if bound is not None]
    return (" " + " and ".join(parts)) if parts else ""


def checked_by(parse, option: str):
    """An argparse type that checks a value with ``parse`` (a function raising the
    toolkit's UsageError, such as :func:`gtrac_id.analysis.metrics.parse_track`) and keeps
    the text: its one line comes from argparse, before any work."""

    def check(text: str) -> str:
        try:
            parse(text)
        except UsageError as exc:
            raise argparse.ArgumentTypeError(exc.message.removeprefix(f"{option} ")) from None
        return text

    check.__name__ = option.lstrip("-")
    return check
