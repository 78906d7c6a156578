"""The built-in tractor model: parameters, CasADi equations and the simulator.

The equations are written once with CasADi symbols (:func:`model_function`); the
simulator (:func:`simulate`, fixed-step RK4) and the identification call the same
``casadi.Function``.  This package knows nothing of ``gtrac_id.can``.

- :mod:`~gtrac_id.model.params`: :class:`Params`, the ``gtrac-id/params/1`` file,
  ``--fix`` / ``--prior`` parsing.
- :mod:`~gtrac_id.model.steering`, :mod:`~gtrac_id.model.tyre`,
  :mod:`~gtrac_id.model.powertrain`: the sub-models.
- :mod:`~gtrac_id.model.vehicle`: the levels and :func:`model_function`.
- :mod:`~gtrac_id.model.integrate`: :func:`rk4_step`, :func:`simulate`.
"""

from __future__ import annotations

from gtrac_id.model.params import (
    MODEL_NAMES,
    PARAM_INFO,
    PARAM_NAMES,
    Params,
    ParamsFile,
    load_params,
    parse_fix,
    parse_prior,
    save_params,
)
from gtrac_id.model.integrate import initial_state, rk4_step, simulate
from gtrac_id.model.vehicle import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    ModelOptions,
    model_function,
    state_names,
)

__all__ = [
    "INPUT_NAMES",
    "MODEL_NAMES",
    "OUTPUT_NAMES",
    "PARAM_INFO",
    "PARAM_NAMES",
    "ModelOptions",
    "Params",
    "ParamsFile",
    "initial_state",
    "load_params",
    "model_function",
    "parse_fix",
    "parse_prior",
    "rk4_step",
    "save_params",
    "simulate",
    "state_names",
]
