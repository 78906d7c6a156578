"""Build of the optional C extension; everything else is in pyproject.toml.

``gtrac_id._ckernels`` (from ``gtrac_id/_kernels.c``, CPython C API and buffer protocol
only) speeds up the decode path.  It is optional: where it cannot be compiled (no C
compiler, e.g. Windows without MSVC) the install still succeeds and the numpy kernels,
which give the same numbers, are used (``gtrac_id.kernels.HAVE_EXTENSION`` says which).
"""

import os

from setuptools import Extension, setup

# No fused multiply-add: raw * scale + offset must round as numpy and cantools do.
_ARGS = [] if os.name == "nt" else ["-ffp-contract=off"]

setup(
    ext_modules=[
        Extension("gtrac_id._ckernels", ["gtrac_id/_kernels.c"], extra_compile_args=_ARGS, optional=True),
    ]
)
