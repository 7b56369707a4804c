"""Sampled-data simulation: hold semantics, integrator accuracy, exact linear steps."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.control.controller import Controller
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import reach_and_stay
from stlqp.models.dynamics import ControlAffine, paper_scenario1, single_integrator
from stlqp.sets.smooth import Ball, Ellipse
from stlqp.sim import integrate as sim
from stlqp.sim.runs import batch_applies, simulate_runs
from stlqp.sim.simulate import hold_matrix, simulate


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


@given(
    n=st.integers(1, 4),
    m=st.integers(1, 3),
    substeps=st.integers(1, 6),
    h=st.floats(1e-4, 0.3),
    seed=st.integers(0, 2**32 - 1),
)
@settings(max_examples=40, deadline=None)
def test_one_product_per_period_equals_substep_by_substep(n, m, substeps, h, seed):
    # the linear hold is one product M [x; u]; block i must be Phi^i x + sum_{j<i} Phi^j Gamma u
    rng = np.random.default_rng(seed)
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    system = ControlAffine(lambda x: A @ x, lambda x: B, n, m, linear=(A, B))
    x, u = rng.normal(size=n), rng.normal(size=m)
    phi, gamma = sim.zoh_matrices(system, h)
    M = hold_matrix(system, h, substeps)
    blocks = (M @ np.concatenate([x, u])).reshape(substeps, n)
    state = x
    for i in range(substeps):
        state = phi @ state + gamma @ u
        np.testing.assert_allclose(blocks[i], state, rtol=1e-12, atol=1e-12)


def test_a_linear_run_is_the_closed_form_of_its_held_inputs():
    # double integrator, u = -1 held on [0, 0.5), +1 after: x(1) = -0.25, v(1) = 0 (closed form)
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    system = ControlAffine(lambda x: A @ x, lambda x: B, 2, 1, linear=(A, B))
    traj = simulate(lambda t, x: np.array([-1.0 if t < 0.5 - 1e-12 else 1.0]), system, [0.0, 0.0], 1.0, 0.05)
    assert traj.x[-1] == pytest.approx([-0.25, 0.0], abs=1e-12)
    assert traj.u.shape == (traj.t.shape[0], 1) and np.all(traj.u[: traj.t.shape[0] // 2] == -1.0)


@pytest.mark.parametrize("linear", [True, False], ids=["linear", "rk4"])
def test_divergence_is_named_for_the_period_it_happens_in(linear):
    A, B = np.eye(1) * 800.0, np.eye(1)  # e^(800 t) overflows within t = 1
    system = (
        ControlAffine(lambda x: A @ x, lambda x: B, 1, 1, linear=(A, B))
        if linear
        else ControlAffine(lambda x: 800.0 * x**2, lambda x: B, 1, 1)
    )
    with np.errstate(over="ignore", invalid="ignore"), pytest.raises(FloatingPointError, match="diverged between t = "):
        simulate(lambda t, x: np.zeros(1), system, [1.0], 2.0, dt=0.01)
    with pytest.raises(FloatingPointError, match="non-finite input at t = 0.3"):
        simulate(lambda t, x: np.array([np.inf if t > 0.29 else 0.0]), single_integrator(1), [0.0], 1.0, dt=0.1)


def _scenario2_like(options=None):
    system = single_integrator(2)
    limits = InputPolytope.box([-7, -7], [7, 7])
    phases = reach_and_stay(Ball([10, 5], 3.0), 4.0, label="S1")
    return system, limits, phases


@pytest.mark.parametrize("formulation", ["sound", "paper"])
def test_runs_on_the_batch_path_equal_the_runs_one_by_one(formulation):
    system, limits, phases = _scenario2_like()
    options = ControllerOptions(formulation=formulation, gains="tight" if formulation == "sound" else "paper")
    rng = np.random.default_rng(3)
    starts = [tuple(v) for v in rng.uniform(-8, 8, size=(6, 2))]
    progress = []
    batched = simulate_runs(
        system,
        [phases] * 6,
        starts,
        5.0,
        0.01,
        input_limits=limits,
        options=options,
        batch_min_states=2,
        progress=lambda done, total: progress.append((done, total)),
    )
    single = simulate_runs(system, [phases] * 6, starts, 5.0, 0.01, input_limits=limits, options=options)
    assert batch_applies(Controller(system, phases, limits, options)) == (formulation == "sound")
    for a, b in zip(batched, single):
        np.testing.assert_allclose(a.x, b.x, atol=1e-9)
        assert len(a.steps) == len(b.steps) == 500
        assert [s.status for s in a.steps] == [s.status for s in b.steps]
    done = [d for d, _ in progress]
    assert done == sorted(done) and done[-1] == 6 and {t for _, t in progress} == {6}


def test_runs_with_other_phases_get_their_own_controller():
    # the runs are grouped by their phases: a run toward another target is not stepped with the others
    system, limits, phases = _scenario2_like()
    other = reach_and_stay(Ball([-10, 0], 2.0), 4.0, label="S3")
    starts = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (0.0, 1.0)]
    plans = [phases, other, phases, phases]
    runs = simulate_runs(system, plans, starts, 5.0, 0.01, input_limits=limits, batch_min_states=3)
    assert np.linalg.norm(runs[1].x[-1] - [-10, 0]) < 2.0
    for i in (0, 2, 3):
        assert np.linalg.norm(runs[i].x[-1] - [10, 5]) < 3.0
    with pytest.raises(ValueError, match="3 phase sequences for 4 initial states"):
        simulate_runs(system, plans[:3], starts, 5.0, 0.01)
