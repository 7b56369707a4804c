"""Sampled-data simulation: hold semantics, integrator accuracy, exact linear steps."""

import numpy as np
import pytest

from stlqp.controller import Controller, reach_and_stay
from stlqp.dynamics import ControlAffine, paper_scenario1, single_integrator
from stlqp.sets import Ball, Ellipse
from stlqp.simulate import simulate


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
