"""Sampled-data simulation: hold semantics, integrator accuracy, exact linear steps."""

import math

import numpy as np
import pytest

from stlqp.control.controller import Controller
from stlqp.data.phases import reach_and_stay
from stlqp.models.dynamics import ControlAffine, paper_scenario1, single_integrator
from stlqp.sets.smooth import Ball, Ellipse
from stlqp.sim import integrate as sim
from stlqp.sim.simulate import simulate


def test_input_is_held_between_samples():
    system = single_integrator(1)
    calls = []

    def k(t, x):
        calls.append(t)
        return np.array([1.0 if t < 0.5 else -1.0])

    traj = simulate(k, system, [0.0], 1.0, dt=0.1, substeps=5)
    assert len(calls) == 10
    np.testing.assert_allclose(calls, np.arange(10) * 0.1, atol=1e-12)
    assert traj.t.shape == (51,) and traj.x.shape == (51, 1)
    # exact for a single integrator: up 0.5 then down 0.5
    assert traj.x[25, 0] == pytest.approx(0.5)
    assert traj.x[-1, 0] == pytest.approx(0.0, abs=1e-12)
    assert np.all(traj.u[:25] == 1.0) and np.all(traj.u[25:50] == -1.0)


def test_rk4_matches_adaptive_on_the_nonlinear_plant():
    system = paper_scenario1()
    c = Controller(system, reach_and_stay(Ball([0, 0], 0.95), 10.0, safe=Ellipse([0, 0], [9, 0.9])))
    a = simulate(c, system, [-4.0, 0.6], 1.0, dt=1e-2, substeps=4, integrator="rk4")
    b = simulate(c, system, [-4.0, 0.6], 1.0, dt=1e-2, substeps=4, integrator="adaptive")
    assert np.abs(a.x - b.x).max() < 1e-7


def test_linear_models_are_integrated_exactly():
    # a double integrator given as a linear model: x1' = x2, x2' = u
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    system = ControlAffine(lambda x: A @ x, lambda x: B, 2, 1, linear=(A, B))
    traj = simulate(lambda t, x: np.array([1.0]), system, [0.0, 0.0], 1.0, dt=0.25, substeps=1)
    t = traj.t
    np.testing.assert_allclose(traj.x[:, 0], 0.5 * t**2, atol=1e-12)
    np.testing.assert_allclose(traj.x[:, 1], t, atol=1e-12)


def test_linear_model_must_match_f_and_g():
    A = np.eye(2)
    with pytest.raises(ValueError, match="does not match"):
        ControlAffine(lambda x: 2 * x, lambda x: np.eye(2), 2, 2, linear=(A, np.eye(2)))


def test_bad_arguments():
    system = single_integrator(2)
    k = lambda t, x: np.zeros(2)  # noqa: E731
    with pytest.raises(ValueError, match="entries"):
        simulate(k, system, [0.0], 1.0)
    with pytest.raises(ValueError, match="finite"):
        simulate(k, system, [0.0, np.nan], 1.0)
    with pytest.raises(ValueError, match="dt"):
        simulate(k, system, [0.0, 0.0], 1.0, dt=0.0)
    with pytest.raises(ValueError, match="integrator"):
        simulate(k, system, [0.0, 0.0], 1.0, integrator="euler")
    with pytest.raises(ValueError, match="t_final must be finite, got inf"):
        simulate(k, system, [0.0, 0.0], math.inf)  # was an OverflowError from the number of steps
    with pytest.raises(ValueError, match="t_final must be finite, got nan"):
        simulate(k, system, [0.0, 0.0], math.nan)
    with pytest.raises(FloatingPointError, match="non-finite"):
        simulate(lambda t, x: np.array([np.nan, 0.0]), system, [0.0, 0.0], 1.0)


def test_dynamics_shape_errors():
    with pytest.raises(ValueError, match=r"f\(x\) must have shape"):
        ControlAffine(lambda x: np.zeros(3), lambda x: np.eye(2), 2, 2)
    with pytest.raises(ValueError, match=r"g\(x\) must have shape"):
        ControlAffine(lambda x: np.zeros(2), lambda x: np.eye(3), 2, 2)
    with pytest.raises(TypeError):
        ControlAffine("x", lambda x: np.eye(2), 2, 2)


def test_batched_rhs_matches_single():
    system = paper_scenario1()
    X = np.random.default_rng(0).normal(size=(7, 2))
    U = np.random.default_rng(1).normal(size=(7, 1))
    batch = system.rhs(X, U)
    for i in range(7):
        np.testing.assert_allclose(batch[i], system.f(X[i]) + system.g(X[i]) @ U[i])


def _unicycle_with_fg_list() -> ControlAffine:
    def f(x):
        return np.zeros(3)

    def g(x):
        th = np.asarray(x)[2]
        return np.array([[np.cos(th), -0.2 * np.sin(th)], [np.sin(th), 0.2 * np.cos(th)], [0.0, 1.0]])

    def fg_list(x):
        c, s = math.cos(x[2]), math.sin(x[2])
        return [0.0, 0.0, 0.0], [[c, -0.2 * s], [s, 0.2 * c], [0.0, 1.0]]

    return ControlAffine(f, g, 3, 2, fg_list=fg_list)


@pytest.mark.parametrize("system", [paper_scenario1(), _unicycle_with_fg_list()], ids=["scenario 1", "unicycle"])
def test_float_rk4_equals_numpy_rk4(system):
    # simulate integrates models with fg_list in plain floats: the same RK4 formulas
    rng = np.random.default_rng(5)
    for _ in range(50):
        x = rng.normal(size=system.state_dim)
        u = rng.normal(size=system.input_dim)
        h = float(rng.uniform(1e-4, 5e-2))
        a = sim.rk4_hold(system, x, u, h, 4)
        b = sim.rk4_hold_floats(system, x, u, h, 4)
        assert b.shape == a.shape == (4, system.state_dim)
        np.testing.assert_allclose(b, a, rtol=1e-14, atol=1e-15)


def test_simulate_uses_the_float_path_and_matches_the_adaptive_integrator():
    system = _unicycle_with_fg_list()
    u = np.array([1.0, 0.8])
    fast = simulate(lambda t, x: u, system, [0.0, 0.0, 0.3], 2.0, dt=0.01)
    ref = simulate(lambda t, x: u, system, [0.0, 0.0, 0.3], 2.0, dt=0.01, integrator="adaptive")
    np.testing.assert_allclose(fast.x, ref.x, atol=1e-9)
    # closed form for constant (v, w) of the look-ahead point: heading th(t) = th0 + w t
    np.testing.assert_allclose(fast.x[-1, 2], 0.3 + 0.8 * 2.0, rtol=1e-12)


def test_the_garbage_collector_is_restored_after_a_run():
    # simulate turns Python's cyclic collector off during the loop (no pauses inside
    # the timed solves) and must restore it, also when the run fails
    import gc

    system = single_integrator(2)
    assert gc.isenabled()
    simulate(lambda t, x: np.zeros(2), system, [0.0, 0.0], 0.1, dt=0.01)
    assert gc.isenabled()
    with pytest.raises(FloatingPointError):
        simulate(lambda t, x: np.full(2, np.nan), system, [0.0, 0.0], 0.1, dt=0.01)
    assert gc.isenabled()
    gc.disable()
    try:
        simulate(lambda t, x: np.zeros(2), system, [0.0, 0.0], 0.1, dt=0.01)
        assert not gc.isenabled()  # left as the caller had it
    finally:
        gc.enable()
