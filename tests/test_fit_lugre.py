"""The LuGre fit (``--model dynamic-lugre``): its Newton Hessian, bristle start states, recovery.

Fast tests check the pieces on a few shooting intervals of a simulated LuGre log: the
structured Newton Hessian against finite differences of the Lagrangian's gradient, and
the quasi-steady start of the bristle states.  The slow test (``GTRAC_ID_SLOW_TESTS=1``,
as in tests/test_fit_logs.py) fits a short simulated log and checks the estimates
against the parameters that made it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import fit as bench  # noqa: E402  (benchmarks/fit.py: scenario, truth, free set)

from gtrac_id.ident import FitOptions, fit, load_experiment  # noqa: E402
from gtrac_id.ident.gauss_newton import StructuredDerivatives  # noqa: E402
from gtrac_id.ident.results import vehicle_hessian  # noqa: E402
from gtrac_id.ident.shooting import ParamSpace, Segment, ShootingProblem  # noqa: E402
from gtrac_id.ident.state_layout import HIDDEN_STATES  # noqa: E402
from gtrac_id.ident.stages import STAGE_CHANNELS  # noqa: E402
from gtrac_id.model import Params  # noqa: E402
from gtrac_id.model.params import PARAM_NAMES  # noqa: E402
from gtrac_id.model.vehicle import model_function, state_names  # noqa: E402
from gtrac_id.sim.logs import write_scenario_log  # noqa: E402

NAMES = tuple(n for n in PARAM_NAMES if n in bench.SMALL)
CHANNELS = STAGE_CHANNELS["joint"] + STAGE_CHANNELS["steering"]


@pytest.fixture(scope="module")
def lugre_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("lugre") / "lugre.log.gz"
    write_scenario_log(path, bench.scenario(20.0), bench.TRUE, model="dynamic-lugre", noise=True, seed=1)
    return path


@pytest.fixture(scope="module")
def experiment(lugre_log):
    return load_experiment(lugre_log)


def _small_problem(exp, *, free_delay: bool, n_int: int = 3) -> ShootingProblem:
    k0 = int(np.ceil(8.0 / exp.step_s))  # in the steering chirp at 2 m/s
    return ShootingProblem([exp], [Segment(0, k0, n_int)], "dynamic-lugre", ParamSpace(NAMES, bench.TRUE.to_vector()),
                           CHANNELS, M=2, n_sub=4, delay_s=bench.COMMAND_DELAY_S, free_delay=free_delay, huber_k=None)


#: The derivative checks with the delay held (a subset of the free-delay problem's
#: structure, 4-6 s each): with the slow tests (``GTRAC_ID_SLOW_TESTS=1``), so that the
#: README's test command stays within its 3 minutes.
FIXED_DELAY_SLOW = pytest.param(False, id="False", marks=pytest.mark.skipif(
    os.environ.get("GTRAC_ID_SLOW_TESTS") != "1", reason="the fixed-delay check: set GTRAC_ID_SLOW_TESTS=1"))


@pytest.mark.parametrize("free_delay", [FIXED_DELAY_SLOW, True])
def test_newton_hessian_matches_finite_differences(experiment, free_delay):
    pb = _small_problem(experiment, free_delay=free_delay)
    sd = StructuredDerivatives(pb, second_order=True)
    rng = np.random.default_rng(3)
    w = pb.initial_w(bench.TRUE) + 0.01 * rng.standard_normal(pb.n_w)
    if free_delay:
        w[-1] = 0.03
    lam, sigma = rng.standard_normal(pb.lbg.size), 0.7

    def grad_lagrangian(v):
        return sigma * sd.gradient(v) + sd.jacobian(v).toarray().T @ lam

    H = sd.h_pattern.scipy(sd.lagrangian_hessian_values(w, sigma, lam)).toarray()
    H = H + np.triu(H, 1).T
    eps = 1e-6
    H_fd = np.column_stack([(grad_lagrangian(w + eps * e) - grad_lagrangian(w - eps * e)) / (2 * eps)
                            for e in np.eye(pb.n_w)])
    H_fd = 0.5 * (H_fd + H_fd.T)
    scale = np.abs(H_fd).max()
    assert np.abs(H - H_fd).max() < 1e-6 * scale
    # and the second-order terms matter: Gauss-Newton alone is off by far more
    H_gn = sd.h_pattern.scipy(sigma * sd.hessian_values(w)).toarray()
    H_gn = H_gn + np.triu(H_gn, 1).T
    assert np.abs(H_gn - H_fd).max() > 1e-4 * scale


@pytest.mark.parametrize("free_delay", [FIXED_DELAY_SLOW, True])
def test_chunked_interval_maps_give_the_whole_map_s_derivatives(experiment, free_delay, monkeypatch):
    """The interval functions are mapped in chunks of MAP_CHUNK_INTERVALS (memory):
    chunks of 2 over 7 intervals (three full, one shorter) give every derivative the
    single map over all 7 gives, to the last bit."""
    import gtrac_id.ident.gauss_newton as gn

    pb = _small_problem(experiment, free_delay=free_delay, n_int=7)
    rng = np.random.default_rng(5)
    w = pb.initial_w(bench.TRUE) + 0.01 * rng.standard_normal(pb.n_w)
    lam = rng.standard_normal(pb.lbg.size)

    def derivatives(chunk: int):
        monkeypatch.setattr(gn, "MAP_CHUNK_INTERVALS", chunk)
        sd = StructuredDerivatives(pb, second_order=True)
        assert len(sd.jchunks) == -(-pb.n_int // chunk)
        return (sd.objective(w), sd.gradient(w), sd.constraints(w), sd.jacobian_values(w), sd.hessian_values(w),
                sd.lagrangian_hessian_values(w, 0.7, lam))

    whole, chunked = derivatives(pb.n_int), derivatives(2)
    for a, b in zip(whole, chunked):
        np.testing.assert_array_equal(a, b)


def test_bristle_states_start_quasi_steady(experiment):
    pb = _small_problem(experiment, free_delay=False, n_int=6)
    w0 = pb.initial_w(bench.TRUE)
    X, _, _ = pb.split(w0)
    names = state_names("dynamic-lugre")
    hidden = [names.index(n) for n in HIDDEN_STATES]
    f = model_function("dynamic-lugre")
    p = bench.TRUE.to_vector()
    U0 = pb.U[:, ::pb.M]
    for n in range(X.shape[1]):
        xdot = np.asarray(f(X[:, n], U0[:, n], p)[0]).ravel()
        # settled: the bristle rates are a small part of the slip velocities that drive them
        assert np.all(np.abs(xdot[hidden]) < 1e-3)
    # the lateral deflection carries the tyre's side force: nonzero in the chirp
    assert np.abs(X[hidden[1]]).max() > 1e-4
    # the continuity gaps at the start are smaller than with the bristles at rest
    w_zero = w0.copy()
    S = w_zero[:pb.nx * pb.n_int].reshape(pb.nx, pb.n_int, order="F")
    S[hidden] = 0.0
    w_zero[:pb.nx * pb.n_int] = S.reshape(-1, order="F")
    assert pb.continuity_error(w0) < pb.continuity_error(w_zero)


def test_only_lugre_takes_newton():
    assert vehicle_hessian("gauss-newton", "dynamic-lugre") == "newton"
    assert vehicle_hessian("gauss-newton", "dynamic-linear") == "gauss-newton"
    assert vehicle_hessian("gauss-newton", "kinematic") == "gauss-newton"
    assert vehicle_hessian("limited-memory", "dynamic-lugre") == "limited-memory"


def test_lugre_fit_recovers_truth(experiment):
    if os.environ.get("GTRAC_ID_SLOW_TESTS") != "1":
        pytest.skip("a LuGre fit takes minutes: set GTRAC_ID_SLOW_TESTS=1")
    # the free parameters from the defaults; the others where the log was made (they are
    # held at their start values, and cog_to_front_axle_m's default is 0.12 m off)
    start = bench.TRUE.replace(**{n: getattr(Params(), n) for n in bench.SMALL})
    r = fit([experiment], FitOptions(model="dynamic-lugre", free=bench.SMALL, initial=start, progress=False,
                                     command_delay_s=bench.COMMAND_DELAY_S))
    last = r.solver["stages"][-1]
    assert last["success"], last
    for n in bench.SMALL:
        v, t, s = getattr(r.params, n), getattr(bench.TRUE, n), r.std[n]
        assert s is not None and s > 0, n
        assert abs(v - t) < 3.0 * s, (n, v, t, s)
