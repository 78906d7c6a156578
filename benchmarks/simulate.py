"""Simulation speed: a 60 s test at 1 ms steps, model and encoder, against real time.

    python benchmarks/simulate.py [--repeats 5] [--duration 60]

Times, in this process after a warm-up (the CasADi JIT compiles once per level and
step), the model alone (RK4 at 1 ms, ``gtrac_id.model.integrate``), and the model plus
the encoder of the whole bus (``encode_run``: every message at its period), for each
model level; prints the best time and the real-time factor.  The baseline is real time
itself: the issue's goal is at least 100x, aiming at 1000x.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gtrac_id.can.dbc import load_database
from gtrac_id.bus.encode_channels import encode_run
from gtrac_id.model import Params, simulate
from gtrac_id.model.scenarios import Scenario, Setpoints, chirp, commands, hold
from gtrac_id.sim.logs import DEFAULT_ORIGIN, scenario_run


def profile(duration_s: float) -> Scenario:
    """A test with steering and speed excitation for ``duration_s`` seconds."""
    return Scenario(
        name="bench",
        description="benchmark profile",
        kind="other",
        setpoints=Setpoints(None, None, None),
        duration_s=duration_s,
        segments=(
            hold("speed_cmd_mps", 0.0, duration_s, 2.0),
            chirp("front_axle_angle_cmd_deg", 1.0, duration_s, 10.0, 0.1, 1.0),
            chirp("rear_axle_angle_cmd_deg", 1.0, duration_s, -5.0, 0.1, 1.0),
        ),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    db = load_database()
    params = Params()
    cmd = commands(profile(args.duration))
    u = np.column_stack([cmd["front_axle_angle_cmd_deg"], cmd["rear_axle_angle_cmd_deg"], cmd["speed_cmd_mps"]])
    for level in ("kinematic", "dynamic-linear", "dynamic-lugre"):
        simulate(level, params, cmd["time_s"], u, dt=0.001)  # warm-up: JIT compile
        model_t, total_t = [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            sim = simulate(level, params, cmd["time_s"], u, dt=0.001)
            t1 = time.perf_counter()
            frames = encode_run(db, scenario_run(sim, cmd, params), origin=DEFAULT_ORIGIN)
            t2 = time.perf_counter()
            model_t.append(t1 - t0)
            total_t.append(t2 - t0)
        m, tot = min(model_t), min(total_t)
        print(f"{level:<15} model {m:.3f} s ({args.duration / m:5.0f}x real time), "
              f"model + encoder {tot:.3f} s ({args.duration / tot:5.0f}x), {len(frames)} frames")


if __name__ == "__main__":
    main()
