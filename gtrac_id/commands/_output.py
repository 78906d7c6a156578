"""Output shared by the subcommands that write a JSON document."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from gtrac_id.outputs import replace_atomically

__all__ = ["write_json_document"]


def write_json_document(doc: dict, dest: str, summary: str) -> None:
    """Write ``doc`` as indented JSON (no NaN) to ``dest``, or to stdout for ``-``.

    For a file, ``summary`` (e.g. ``"8 logs"``) is printed after its name on stderr.
    """
    text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    if dest == "-":
        sys.stdout.write(text)
        return
    out = replace_atomically(Path(dest), text)  # whole or not at all (gtrac_id.outputs)
    print(f"{out}: {summary}", file=sys.stderr)
