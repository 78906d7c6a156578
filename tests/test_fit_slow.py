"""The slow fits of ``gtrac-id fit`` against ground truth the tests make themselves (the
runs of :mod:`test_fit`): several fits each on the model's own engine, whose vehicle
stages take Newton steps.  They run with ``GTRAC_ID_SLOW_TESTS=1`` (``.ci/run`` sets it
for a second pytest run after the README's test command, which stays within its time
budget without them).
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from test_fit import FIXES, GOALS, TRUE, direct_experiment

pytestmark = pytest.mark.skipif(os.environ.get("GTRAC_ID_SLOW_TESTS") != "1",
                                reason="several fits on the model's own engine: set GTRAC_ID_SLOW_TESTS=1")


def test_robust_covariance_widens_for_correlated_residuals():
    """An unmodelled slow error (a gyro wandering by 5 sigma at 0.2 Hz) leaves residuals
    correlated over seconds: the Gauss-Newton covariance, which takes them as white,
    reports the lateral parameters as known better than they are (the truth several std
    off); the sandwich covariance widens to cover the truth.  On white residuals the two
    agree."""
    from gtrac_id.ident import FitOptions, fit

    free = ("yaw_inertia_kgm2", "cornering_stiffness_front_n_per_rad", "cornering_stiffness_rear_n_per_rad",
            "cog_to_front_axle_m")
    # without the engine torque in Nm (the model's engine, the truth's here): the torque
    # read off the bus would add its own, larger, uncertainty to every parameter
    white = direct_experiment(TRUE, seed=31)
    coloured = direct_experiment(TRUE, seed=31)
    for e in (white, coloured):
        del e.channels["engine_torque_pct"]
    ch = coloured.channels["yaw_rate_dps"]
    ch.y = ch.y + 5.0 * ch.sigma * np.sin(2.0 * np.pi * 0.2 * ch.t)

    def run(exp, cov):
        # the steering stage is skipped: its delay (0.9 ms, the simulator's) is given
        r = fit([exp], FitOptions(free=free, initial=TRUE, stages=("joint",), covariance=cov, progress=False,
                                  command_delay_s=0.0009))
        return {n: (getattr(r.params, n) - getattr(TRUE, n), r.std[n]) for n in free}

    gn, rob = run(coloured, "gauss-newton"), run(coloured, "robust")
    # overconfident (3.2 std since the noise-free DriveSpeedRatio's residuals no longer
    # dilute the residual variance: it is that of the dithered channels)
    assert max(abs(d) / s for d, s in gn.values()) > 3.0, gn
    assert max(abs(d) / s for d, s in rob.values()) < 2.0, rob  # covers the truth
    assert rob["yaw_inertia_kgm2"][1] > 2.5 * gn["yaw_inertia_kgm2"][1]
    assert all(rob[n][1] >= gn[n][1] for n in free)
    wg, wr = run(white, "gauss-newton"), run(white, "robust")
    for n in free:
        assert max(abs(wg[n][0]) / wg[n][1], abs(wr[n][0]) / wr[n][1]) < 2.0, (n, wg[n], wr[n])
        assert wg[n][1] <= wr[n][1] < 1.3 * wg[n][1], (n, wg[n], wr[n])


def test_sub_stages_longitudinal_and_lateral_before_the_joint_fit_reach_the_same_optimum():
    """``--stages steering,longitudinal,lateral,joint`` on the model's own engine (a log
    without the engine torque in Nm): each sub-stage fits its own parameters on its own
    channels (the others held), and the joint refinement ends where the two-stage fit
    ends, within the accuracy goals.  On the bus's torque the vehicle stages fit every
    parameter at once instead, and say so."""
    from gtrac_id.ident import FitOptions, fit

    def run(stages, torque):
        exp = direct_experiment(TRUE, seed=11)
        if not torque:
            del exp.channels["engine_torque_pct"]
        fixed = dict(FIXES) if torque else dict(FIXES, mass_kg=TRUE.mass_kg)  # (no torque in Nm: no mass)
        return fit([exp], FitOptions(fixed=fixed, progress=False, stages=stages))

    staged = run(("steering", "longitudinal", "lateral", "joint"), torque=False)
    done = [s["stage"] for s in staged.solver["stages"]]
    assert done[:4] == ["steering", "longitudinal", "lateral", "joint"], done
    assert all(s["success"] for s in staged.solver["stages"]), staged.solver["stages"]
    goals = {n: g for n, g in GOALS.items() if n != "mass_kg"}
    for name, (rel, ab) in goals.items():
        v, t = getattr(staged.params, name), getattr(TRUE, name)
        assert abs(v - t) <= (rel * abs(t) if rel is not None else ab), (name, v, t)
    two = run(("steering", "joint"), torque=False)
    for n in goals:  # the same optimum as the two-stage fit: well within one std
        a, b, s = getattr(staged.params, n), getattr(two.params, n), two.std[n]
        assert abs(a - b) <= 0.2 * s, (n, a, b, s)
    on_torque = run(("steering", "longitudinal", "lateral", "joint"), torque=True)
    assert [s["stage"] for s in on_torque.solver["stages"]][:2] == ["steering", "torque-driven joint"]
    assert any("without the longitudinal and lateral sub-stages" in w for w in on_torque.warnings)


def test_logs_of_different_command_rates_fit_together(tmp_path):
    """One fit over the same run commanded every 10, 50 and 100 ms (three automation
    computers, three loggers' rates): each log's commands act from their own times on
    the one fit grid; the accuracy goals hold."""
    from test_fit import _check_goals, scenario

    from gtrac_id.cli import main
    from gtrac_id.sim.logs import write_scenario_log

    logs = tmp_path / "logs"
    for i, period in enumerate((0.01, 0.05, 0.1)):
        write_scenario_log(logs / f"run_{int(period * 1000)}ms.log", scenario(), TRUE, noise=True, seed=3 + i,
                           command_period_s=period)
    out = tmp_path / "params.json"
    argv = ["fit", str(logs), "-o", str(out), "-q"]
    for k, v in FIXES.items():
        argv += ["--fix", f"{k}={v!r}"]
    assert main(argv) == 0
    import json

    doc = json.loads(out.read_text())
    assert all(s["success"] for s in doc["fit"]["stages"]), doc["fit"]["stages"]
    _check_goals({n: e["value"] for n, e in doc["parameters"].items()}, "mixed rates")
