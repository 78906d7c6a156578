"""The layout of the states the output-error fit works on, shared by the
multiple-shooting NLP (:mod:`gtrac_id.ident.shooting`), its structured derivatives
(:mod:`gtrac_id.ident.gauss_newton`) and the start values of the hidden states
(:mod:`gtrac_id.ident.bristles`): the states' scales, which states no channel shows,
which are the steering's, and the scale of the command delay's variable.

:class:`ShootingGrid` names what the derivatives and the start values read of a
:class:`gtrac_id.ident.shooting.ShootingProblem`, so that they do not import it (the
problem imports them).
"""

from __future__ import annotations

from typing import Any, Protocol, Sequence

import numpy as np

__all__ = ["CHANNEL_OUTPUT", "DELAY_SCALE_S", "HIDDEN_STATES", "STATE_SCALE", "STEERING_STATES", "ShootingGrid"]

#: Typical magnitude of each state (the node variables are divided by it).
STATE_SCALE: dict[str, float] = {
    "x_m": 10.0, "y_m": 10.0, "yaw_rad": 1.0, "vx_mps": 1.0, "vy_mps": 0.1, "yaw_rate_radps": 0.1,
    "front_axle_angle_rad": 0.1, "rear_axle_angle_rad": 0.1, "engine_speed_radps": 100.0,
    "drive_speed_ratio": 0.01, "lugre_zx_front_m": 1e-3, "lugre_zy_front_m": 1e-3,
    "lugre_zx_rear_m": 1e-3, "lugre_zy_rear_m": 1e-3,
}

#: The model output each measured channel is compared with (GNSS positions are the
#: antenna's; every other channel has the output of its own name).
CHANNEL_OUTPUT: dict[str, str] = {"x_m": "antenna_x_m", "y_m": "antenna_y_m"}

#: States no channel measures, started at their quasi-steady values
#: (:func:`gtrac_id.ident.bristles.relax_hidden_states`).
HIDDEN_STATES = ("lugre_zx_front_m", "lugre_zy_front_m", "lugre_zx_rear_m", "lugre_zy_rear_m")

#: The steering sub-model: states and outputs of the two axle actuators.
STEERING_STATES = ("front_axle_angle_rad", "rear_axle_angle_rad")

#: Scale of the command delay's decision variable, s (the NLP's variable is the delay's
#: change from the value the interpolation matrices were built for, divided by this).
DELAY_SCALE_S = 0.01


class ShootingGrid(Protocol):
    """What :mod:`gtrac_id.ident.gauss_newton` and :mod:`gtrac_id.ident.bristles` read of
    a :class:`gtrac_id.ident.shooting.ShootingProblem` (see its attributes)."""

    state_names: Sequence[str]
    channel_names: Sequence[str]
    nx: int
    n_int: int
    n_w: int
    n_sub: int
    M: int
    h: float
    steps_per_int: int
    x_scale: np.ndarray
    U: np.ndarray
    D: np.ndarray
    f: Any
    F: Any
    cont: Any
    chan: Any
    split: Any
    space: Any
    priors: Any
    lbg: np.ndarray
    huber_k: float | None
    obj_scale: float
    free_delay: bool
    threads: int
