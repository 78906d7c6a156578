"""Identification: fit the built-in model's parameters to logs (CasADi multiple shooting).

``fit(paths_or_experiments, options) -> FitResult``; :class:`FitOptions` holds the
settings (IPOPT options pass through), :func:`write_params` writes the
``gtrac-id/params/1`` file of a result.  Modules: ``experiments`` (log -> inputs,
measurements, noise), ``shooting`` (the NLP), ``gauss_newton`` (its structured
derivatives), ``stages`` (steering, longitudinal, lateral, joint), ``uncertainty``
(covariance, identifiability), ``fitting`` (the procedure, validation).
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "Experiment",
    "FitOptions",
    "FitResult",
    "fit",
    "load_experiment",
    "load_experiments",
    "validate",
    "write_params",
]

_LAZY = {
    "Experiment": "gtrac_id.ident.experiments",
    "load_experiment": "gtrac_id.ident.experiments",
    "FitOptions": "gtrac_id.ident.results",
    "FitResult": "gtrac_id.ident.results",
    "write_params": "gtrac_id.ident.results",
    "fit": "gtrac_id.ident.fitting",
    "load_experiments": "gtrac_id.ident.fitting",
    "validate": "gtrac_id.ident.fitting",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'gtrac_id.ident' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
