"""The optional compiled kernels of the decode path, and whether they are used.

``setup.py`` builds ``gtrac_id/_kernels.c`` into the extension ``gtrac_id._ckernels``
when a C compiler is there (``setuptools.Extension(..., optional=True)``: without one,
the install goes on and every kernel has a numpy twin that gives the same numbers)::

    python -c "import gtrac_id.kernels as k; print(k.HAVE_EXTENSION)"

tells whether it was built.  ``GTRAC_ID_NO_EXTENSION=1`` in the environment (read at
import) makes the decode path use the numpy kernels although the extension is there;
:func:`set_enabled` does the same from Python (the tests run both paths that way).

Kernels (see the C source for their contracts):

- ``candump_lines``: ``candump -l`` lines straight from the file's bytes into a chunk's
  arrays (:mod:`gtrac_id.can.io.candump`);
- ``decode_signals``: all plain signals of one message for all its frames in one pass
  (:func:`gtrac_id.can.decode_rows.decode_message_at`);
- ``assemble_rows``: a chunk's channel rows from its decoded samples
  (:meth:`gtrac_id.decoding.rows.RowParts.build`, in the writer process or thread);
- ``epoch_ns``: the parquet ``time`` column from ``time_s`` (:func:`gtrac_id.decoding.rows.epoch_ns`).

All release the GIL while they run, so the decode and the writer thread overlap.
"""

from __future__ import annotations

import os
from types import ModuleType

__all__ = ["HAVE_EXTENSION", "enabled", "set_enabled", "extension"]

try:
    from gtrac_id import _ckernels as _ext
except ImportError:  # not built (no compiler at install time): the numpy kernels
    _ext = None

#: Whether the compiled extension is installed and importable.
HAVE_EXTENSION: bool = _ext is not None

_enabled = HAVE_EXTENSION and os.environ.get("GTRAC_ID_NO_EXTENSION", "").strip() in ("", "0")


def enabled() -> bool:
    """Whether the decode path uses the compiled kernels now."""
    return _enabled


def set_enabled(on: bool) -> bool:
    """Use the compiled kernels (when built) or the numpy ones; return the previous state."""
    global _enabled
    previous = _enabled
    _enabled = bool(on) and HAVE_EXTENSION
    return previous


def extension() -> ModuleType | None:
    """The extension module when it is built and enabled, else None."""
    return _ext if _enabled else None
