"""The FMI 2.0 co-simulation slave of the gtrac-id tractor model (a pythonfmu ``Fmi2Slave``).

This module is copied into the FMU (``resources/gtrac_twin_slave.py``) together with the
model's own source (``resources/gtrac_id/``) and the twin config of the export
(``resources/gtrac_twin_params.json``); the FMU's binary (pythonfmu's) runs it in a
Python 3 interpreter that has numpy and casadi.

Each ``doStep`` of length ``h`` runs the model's fixed-step RK4
(:func:`gtrac_id.model.integrate.rk4_step`, the same CasADi function ``gtrac-id simulate``
uses) ``floor(h / internal_step_s)`` times, and once more for a remainder, with the
inputs held.  So with communication points on the ``internal_step_s`` grid the FMU
reproduces :func:`gtrac_id.model.integrate` to rounding.

Inputs: ``front_axle_angle_cmd_deg``, ``rear_axle_angle_cmd_deg`` (ISO 8855, positive
left), ``speed_cmd_mps`` (signed) and ``speed_cmd_max_accel_mps2`` (GTRAC_SpeedCommand's
MaxAcceleration; 0: no limit), which ramps the speed setpoint at each communication point
as the tractor's speed controller does (:func:`gtrac_id.model.integrate.limit_acceleration`).
Outputs: every output of the model (:data:`gtrac_id.model.vehicle.OUTPUT_NAMES`: x, y of
the rear-axle centre, compass heading wrapped to [0, 360), yaw rate, speeds, axle angles,
engine speed, ...; the antenna's position as ``gnss_x_m``, ``gnss_y_m``), computed from
the current state and inputs.  Parameters: every
model parameter, the model level, the transmission, the internal step and the start state.
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.default_experiment import DefaultExperiment

from gtrac_id.model.integrate import initial_state, rk4_step
from gtrac_id.model.params import MODEL_NAMES, PARAM_INFO, PARAM_NAMES, Params, parse_params_document
from gtrac_id.model.powertrain import DEFAULT_ENGINE
from gtrac_id.model.vehicle import OUTPUT_NAMES, ModelOptions, model_function

__all__ = ["CONFIG_NAME", "GtracTwin", "INPUTS", "RENAMED_OUTPUTS", "output_names"]

#: The twin config inside the FMU's resources folder.
CONFIG_NAME = "gtrac_twin_params.json"

#: The FMU's inputs: the model's three, and the speed command's acceleration limit.
INPUTS = ("front_axle_angle_cmd_deg", "rear_axle_angle_cmd_deg", "speed_cmd_mps", "speed_cmd_max_accel_mps2")

#: The model's outputs that the FMU names otherwise (the parameters own these names).
RENAMED_OUTPUTS = {"antenna_x_m": "gnss_x_m", "antenna_y_m": "gnss_y_m"}


def output_names() -> tuple[str, ...]:
    """The FMU's outputs, in the order of :data:`gtrac_id.model.vehicle.OUTPUT_NAMES`.

    ``gnss_x_m`` and ``gnss_y_m`` are the model's ``antenna_x_m``/``antenna_y_m`` outputs
    (the GNSS antenna's east/north position), renamed since the antenna's lever-arm
    parameters have those names.
    """
    return tuple(RENAMED_OUTPUTS.get(n, n) for n in OUTPUT_NAMES)


#: The start state's parameters: name, default, unit, meaning (the defaults are those of
#: :func:`gtrac_id.model.integrate.initial_state`: at rest at the origin, facing east).
_START = (
    ("initial_x_m", 0.0, "m", "rear-axle centre east of the origin at the start"),
    ("initial_y_m", 0.0, "m", "rear-axle centre north of the origin at the start"),
    ("initial_heading_deg", 90.0, "deg", "compass heading at the start (0 north, 90 east)"),
    ("initial_speed_mps", 0.0, "m/s", "speed at the start, rolling straight (0: at rest, engine idling)"),
    ("initial_front_axle_angle_deg", 0.0, "deg", "front axle angle at the start"),
    ("initial_rear_axle_angle_deg", 0.0, "deg", "rear axle angle at the start"),
)


@lru_cache(maxsize=64)
def _stepper(level: int, dt: float, transmission: str, n: int, engine=None):
    """``n`` RK4 steps of ``dt`` with the input held: ``F(x, U, p) -> (X, Y)``."""
    step = rk4_step(level, dt, _options(transmission, engine))
    return step if n == 1 else step.mapaccum("run", n)


@lru_cache(maxsize=8)
def _rk4_any_step(level: int, transmission: str, engine=None):
    """One RK4 step of a length given as an input, ``F(x, u, p, h) -> x_next``, for the
    remainder of a communication step (the same formula as ``rk4_step``; a function per
    remainder length would be built and cached anew for every length a host uses)."""
    f = _model(level, transmission, engine)
    x, u = ca.SX.sym("x", f.size1_in(0)), ca.SX.sym("u", f.size1_in(1))
    p, h = ca.SX.sym("p", f.size1_in(2)), ca.SX.sym("h")
    k1, _ = f(x, u, p)
    k2, _ = f(x + h / 2 * k1, u, p)
    k3, _ = f(x + h / 2 * k2, u, p)
    k4, _ = f(x + h * k3, u, p)
    return ca.Function("rk4_h", [x, u, p, h], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])


@lru_cache(maxsize=8)
def _model(level: int, transmission: str, engine=None):
    return model_function(level, _options(transmission, engine))


def _options(transmission: str, engine):
    """The model's options of a transmission and an engine map (None: the built-in);
    only the FMU's bundled ``gtrac_id.model`` is at hand here."""
    return ModelOptions(transmission=transmission, engine=engine or DEFAULT_ENGINE)


class GtracTwin(Fmi2Slave):
    """The AMX G-trac digital twin (gtrac-id's built-in model) as an FMI 2.0 co-simulation slave."""

    author = "gtrac-id"
    description = ("AMX G-trac (Lindner Lintrac 130 class, four-wheel steering) digital twin: gtrac-id's "
                   "built-in model with fitted parameters, fixed-step RK4")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=60.0, step_size=0.01)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)

        config = json.loads((Path(self.resources) / CONFIG_NAME).read_text(encoding="utf-8"))
        pf = parse_params_document(config, CONFIG_NAME)
        self._names = PARAM_NAMES
        self._p = {n: float(getattr(pf.params, n)) for n in PARAM_NAMES}
        levels = {name: k for k, name in MODEL_NAMES.items()}
        self.model_level = int(levels[pf.model or "dynamic-linear"])
        self.stepped_transmission = pf.transmission == "stepped"
        self._engine = pf.engine  # an engine identified from logs, if the file has one (None: built-in)
        self.internal_step_s = 0.001
        for name in PARAM_NAMES:
            info = PARAM_INFO[name]
            self.register_variable(Real(
                name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                description=f"{info.unit or '-'}, bounds [{info.lower:g}, {info.upper:g}]",
                getter=lambda n=name: self._p[n], setter=lambda v, n=name: self._p.__setitem__(n, float(v))))
        self.register_variable(Integer("model_level", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed,
                                       description="1 kinematic, 2 dynamic-linear, 3 dynamic-lugre"))
        self.register_variable(Boolean("stepped_transmission", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed,
                                       description="true: the stepped powershift box; false: the power-split CVT"))
        self.register_variable(Real("internal_step_s", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed, description="s, the RK4 step"))
        self._start = {name: default for name, default, _, _ in _START}
        for name, _, unit, text in _START:
            self.register_variable(Real(
                name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                description=f"{unit}, {text}",
                getter=lambda n=name: self._start[n], setter=lambda v, n=name: self._start.__setitem__(n, float(v))))
        self._u = {name: 0.0 for name in INPUTS}
        for name in INPUTS:
            self.register_variable(Real(
                name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                getter=lambda n=name: self._u[n], setter=lambda v, n=name: self._u.__setitem__(n, float(v))))
        self._outputs = OUTPUT_NAMES
        for i, name in enumerate(output_names()):
            self.register_variable(Real(name, causality=Fmi2Causality.output,
                                        variability=Fmi2Variability.continuous, getter=lambda i=i: self._output(i)))
        self._x: np.ndarray | None = None
        self._time = 0.0
        self._setpoint = 0.0  # the speed controller's setpoint as of the communication point ...
        self._setpoint_time = 0.0  # ... at this time
        self._y_key: tuple | None = None
        self._y: np.ndarray | None = None

    # -- FMI life cycle ------------------------------------------------------------------
    def setup_experiment(self, start_time: float, stop_time: float | None, tolerance: float | None) -> None:
        self._time = self._setpoint_time = float(start_time)

    def exit_initialization_mode(self) -> None:
        self._build()

    def _build(self) -> None:
        params = Params(**self._p).check()
        level = int(self.model_level)
        if level not in (1, 2, 3):
            raise ValueError(f"model_level {level} must be 1, 2 or 3")
        if not (math.isfinite(self.internal_step_s) and self.internal_step_s > 0):
            raise ValueError(f"internal_step_s {self.internal_step_s} must be > 0")
        self._params = params
        self._pvec = params.to_vector()
        s = self._start
        self._x = initial_state(level, params, speed_mps=s["initial_speed_mps"],
                                front_deg=s["initial_front_axle_angle_deg"],
                                rear_deg=s["initial_rear_axle_angle_deg"], x_m=s["initial_x_m"],
                                y_m=s["initial_y_m"], yaw_deg=90.0 - s["initial_heading_deg"])
        self._setpoint = s["initial_speed_mps"]
        self._y_key = None

    @property
    def _transmission(self) -> str:
        return "stepped" if self.stepped_transmission else "cvt"

    def _speed_setpoint(self, t: float) -> float:
        """The ramped speed setpoint at ``t`` (``limit_acceleration``'s rule at this sample)."""
        target, accel = self._u["speed_cmd_mps"], self._u["speed_cmd_max_accel_mps2"]
        if not (math.isfinite(accel) and accel > 0):
            return target
        lim = accel * (t - self._setpoint_time)
        return self._setpoint + min(max(target - self._setpoint, -lim), lim)

    def _inputs(self) -> np.ndarray:
        return np.array([self._u["front_axle_angle_cmd_deg"], self._u["rear_axle_angle_cmd_deg"],
                         self._speed_setpoint(self._time)], dtype=float)

    def _output(self, i: int) -> float:
        if self._x is None:
            self._build()
        u = self._inputs()
        key = (self._x.tobytes(), u.tobytes())
        if key != self._y_key:
            _, y = _model(int(self.model_level), self._transmission, self._engine)(self._x, u, self._pvec)
            y = np.asarray(y, dtype=float).reshape(-1)
            # the compass channels (gtrac_id.bus.channels.ANGLE_CHANNELS: not in an FMU)
            for name in ("heading_deg", "course_deg"):
                k = self._outputs.index(name)
                y[k] = y[k] % 360.0
            self._y, self._y_key = y, key
        return float(self._y[i])

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._x is None:
            self._build()
        # the setpoint as of this communication point (ramped from the last one)
        self._setpoint = self._speed_setpoint(float(current_time))
        self._time = self._setpoint_time = float(current_time)
        u = self._inputs()
        dt = float(self.internal_step_s)
        n = int(math.floor(step_size / dt + 1e-9))
        rest = float(step_size) - n * dt
        level, trans = int(self.model_level), self._transmission
        x = self._x
        if n > 0:
            run = _stepper(level, dt, trans, n, self._engine)
            xs = run(x, np.tile(u.reshape(-1, 1), (1, n)), self._pvec)[0]
            x = np.asarray(xs, dtype=float)[:, -1]
        if rest > 1e-9 * dt:
            x = np.asarray(_rk4_any_step(level, trans, self._engine)(x, u, self._pvec, rest), dtype=float).reshape(-1)
        self._x = np.asarray(x, dtype=float).reshape(-1)
        self._time = float(current_time) + float(step_size)
        return bool(np.all(np.isfinite(self._x)))
