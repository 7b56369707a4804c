"""stlqp.control.batch and stlqp.sim.batch against the one-at-a-time path: assembly, steps, closed loops.

The reference is always the code the batch path replaces: ``Controller.assemble``
and ``Controller.step`` state by state (daqp), ``simulate`` run once per
initial condition, and ``daqp.solve`` for the generic solver. Inputs must
agree to 1e-9 relative to ``max(1, |u|)``.
"""

import math

import daqp
import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from stlqp.control import batch, batchqp
from stlqp.control.batch import STATUS_NAMES, BatchSteps, assemble_batch, step_batch
from stlqp.control.controller import Controller
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import KeepTask, Phase, ReachTask, reach_and_stay
from stlqp.data.runs import StepInfo, step_stats
from stlqp.models.dynamics import ControlAffine, paper_scenario1, single_integrator
from stlqp.sets.base import Complement
from stlqp.sets.smooth import Ball, Ellipse, Halfspace
from stlqp.sim.batch import simulate_batch
from stlqp.sim.simulate import simulate

TOL = 1e-9


# ----------------------------------------------------------------- builders
def scenario2() -> Controller:
    """Scenario 2 as in benchmarks/bench_step.py."""
    S1, S2 = Ball([10, 5], 10), Ball([10, 0], 5)
    phases = [
        Phase(0.0, 5.0, (), (ReachTask(S1.tightened(0.05), 5.0, "S1"),)),
        Phase(5.0, 15.0, (KeepTask(S1.tightened(0.025), "S1"),), (ReachTask(S2.tightened(0.05), 15.0, "S2"),)),
    ]
    return Controller(single_integrator(2), phases, InputPolytope.box([-7, -7], [7, 7]))


def linear_model(rng) -> ControlAffine:
    """A random linear model with drift and a non-identity input matrix (n = 3, m = 2)."""
    A = rng.normal(size=(3, 3)) * 0.3
    B = rng.normal(size=(3, 2))

    def f(x):
        return x @ A.T

    def g(x):
        return np.broadcast_to(B, x.shape[:-1] + B.shape) if x.ndim > 1 else B

    return ControlAffine(f, g, 3, 2, name="random linear", vectorized=True, linear=(A, B))


def random_set(rng, n):
    kind = int(rng.integers(5))
    c = rng.uniform(-3, 3, n)
    if kind == 0:
        return Ball(c, rng.uniform(0.5, 3.0))
    if kind == 1:
        return Ellipse(c, rng.uniform(0.5, 3.0, n))
    if kind == 2:
        return Halfspace(rng.normal(size=n), rng.normal())
    if kind == 3:
        return Complement(Ball(c, rng.uniform(0.3, 1.5)))
    return Ball(c, rng.uniform(0.6, 3.0)).tightened(0.05)


def random_controller(rng, system_kind, limits_kind, formulation, strict) -> Controller:
    if system_kind == "si2":
        system = single_integrator(2)
    elif system_kind == "si3":
        system = single_integrator(3)
    elif system_kind == "scenario1":
        system = paper_scenario1()
    else:
        system = linear_model(rng)
    n, m = system.state_dim, system.input_dim
    phases = []
    start = 0.0
    for k in range(int(rng.integers(1, 3))):
        end = start + float(rng.uniform(2.0, 8.0))
        p, r = int(rng.integers(0, 3)), int(rng.integers(0, 3))
        if p + r == 0:
            r = 1
        keep = tuple(KeepTask(random_set(rng, n), f"keep{k}{i}") for i in range(p))
        reach = tuple(
            ReachTask(random_set(rng, n), start + float(rng.uniform(0.5, 10.0)), f"reach{k}{j}") for j in range(r)
        )
        phases.append(Phase(start, end, keep, reach))
        start = end
    if limits_kind == "none":
        limits = InputPolytope.unbounded(m)
    elif limits_kind == "box":
        limits = InputPolytope.box(-rng.uniform(0.5, 8.0, m), rng.uniform(0.5, 8.0, m))
    else:
        k = int(rng.integers(m + 1, m + 5))
        limits = InputPolytope(rng.normal(size=(k, m)), rng.uniform(0.5, 6.0, k))
    options = ControllerOptions(
        mu=float(rng.uniform(1.5, 8.0)),
        gains=str(rng.choice(["tight", "paper"])),
        formulation=formulation,
        cbf_gain=float(rng.uniform(0.2, 3.0)),
        slack_weight=float(10.0 ** rng.uniform(1.0, 4.0)),
        strict=strict,
    )
    return Controller(system, phases, limits, options)


def random_states(rng, controller, count):
    n = controller.system.state_dim
    X = rng.normal(scale=3.0, size=(count, n))
    # set centres too: a ball's gradient is 0 there (a zero row in the QP)
    centres = [
        s.center
        for p in controller.phases
        for s in ([t.region for t in p.keep] + [t.target for t in p.reach])
        if hasattr(s, "center")
    ]
    if centres:
        X[: len(centres)] = np.array(centres)[:count]
    return X


def random_time(rng, controller):
    phase = controller.phases[int(rng.integers(len(controller.phases)))]
    choice = rng.random()
    if choice < 0.15:
        return phase.start
    if choice < 0.25:
        return controller.phases[-1].end + 1.0  # after the last phase
    return float(rng.uniform(phase.start, phase.end))


def single_path_is_consistent(controller, t, x, u, one) -> bool:
    """The single path's answer is a well-defined reference at ``(t, x)`` (sound formulation).

    Not always so, because of daqp 0.11 (see the report of this change):

    * ``Model.update`` (the controller's warm-started workspace) can return "optimal" with
      the unconstrained minimiser (slack -1 < 0) for an infeasible QP whose rows have norms
      ~1e-7 (paper scenario 1 near the origin, where g(x) = x), which ``daqp.solve`` reports
      infeasible;
    * on extremely ill-conditioned QPs (nearly antiparallel keep rows, multipliers ~1e10)
      the workspace's verdict (optimal or infeasible, hence fallback) depends on its warm
      start, and a fresh ``daqp.solve`` may disagree.

    The answer must satisfy its own QP, and a fresh ``daqp.solve`` must agree on whether
    the QP was solved; otherwise the comparison is skipped.
    """
    if one.phase < 0 or controller.options.formulation != "sound":
        return True
    k, layout, A, bu = controller.assemble(t, x)
    nv = layout.n_var
    _, _, flag, _ = daqp.solve(layout.H, layout.cost, A.copy(), bu.copy(), layout.blower, layout.sense)
    if (flag == 1) != (one.status != "fallback"):
        return False
    if one.status == "fallback":
        return True
    z = np.concatenate([u, one.slack if layout.slack_columns.size else np.zeros(0)])
    rows_ok = np.all(A @ z <= bu[nv:] + 1e-7 * (1.0 + np.abs(bu[nv:])))
    bounds_ok = np.all(z >= layout.blower[:nv] - 1e-9)
    return bool(rows_ok and bounds_ok)


def assert_same_as_single(controller, t, X, U, info, check_multipliers=False):
    """``U``, ``info`` equal ``controller.step(t, x)`` for every row of ``X``."""
    assert U.shape == (X.shape[0], controller.system.input_dim)
    assert len(info) == X.shape[0]
    skipped = 0
    for i, x in enumerate(X):
        u, one = controller.step(t, x)
        if not single_path_is_consistent(controller, t, x, u, one):
            skipped += 1
            assert skipped <= max(2, X.shape[0] // 5), "the single path is rarely this ill-defined"
            continue
        scale = max(1.0, float(np.abs(u).max()))
        assert np.abs(U[i] - u).max() <= TOL * scale, (i, x, U[i], u, one.status)
        mine = info.step_info(i)
        assert mine.phase == one.phase == info.phase
        assert mine.status == one.status, (i, x, mine.status, one.status)
        assert mine.solver_status == one.solver_status
        assert mine.conflicting == one.conflicting
        assert mine.slack.shape == one.slack.shape
        np.testing.assert_allclose(mine.slack, one.slack, rtol=1e-9, atol=1e-9)
        # the bound is the exact function of the slack (near delta = 2 sqrt(a1 a2) it is very
        # sensitive to it, so it is compared with the single path's more loosely)
        if mine.status == "relaxed":
            plan = controller.plan(mine.phase)
            expected = [g.settling_bound_with_slack(float(d)) for g, d in zip(plan.gains, mine.slack)]
            np.testing.assert_allclose(mine.settling_bounds, expected, rtol=1e-12)
        assert np.array_equal(np.isinf(mine.settling_bounds), np.isinf(one.settling_bounds))
        fin = np.isfinite(one.settling_bounds)
        np.testing.assert_allclose(mine.settling_bounds[fin], one.settling_bounds[fin], rtol=1e-6)
        assert mine.multipliers.shape == one.multipliers.shape
        if check_multipliers:
            np.testing.assert_allclose(
                mine.multipliers, one.multipliers, rtol=1e-7, atol=1e-7 * max(1.0, np.abs(one.multipliers).max())
            )


# ----------------------------------------------------------------- assembly
@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    system_kind=st.sampled_from(["si2", "si3", "scenario1", "linear"]),
    formulation=st.sampled_from(["sound", "paper"]),
    strict=st.booleans(),
)
def test_assemble_batch_equals_assemble(seed, system_kind, formulation, strict):
    rng = np.random.default_rng(seed)
    c = random_controller(rng, system_kind, "box", formulation, strict)
    X = random_states(rng, c, 12)
    t = random_time(rng, c)
    qp = assemble_batch(c, t, X)
    for i, x in enumerate(X):
        k, layout, A, bupper = c.assemble(t, x)
        assert qp.phase == k
        if k < 0:
            assert qp.A is None and layout is None
            continue
        assert qp.layout is layout
        np.testing.assert_allclose(qp.A[i], A, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(qp.bupper[i], bupper, rtol=1e-12, atol=1e-12)
        h, lf, lg = c.rows(k, x)
        np.testing.assert_allclose(qp.h[i], h, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(qp.lf[i], lf, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(qp.lg[i], lg, rtol=1e-12, atol=1e-12)


def test_assemble_batch_rejects_non_finite_states_and_bad_shapes():
    c = scenario2()
    X = np.array([[1.0, 2.0], [np.nan, 0.0]])
    with pytest.raises(FloatingPointError, match="state 1"):
        assemble_batch(c, 6.0, X)
    with pytest.raises(FloatingPointError):
        step_batch(c, 6.0, X)
    with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
        step_batch(c, 6.0, np.zeros((3, 3)))


# ----------------------------------------------------------------- steps
@settings(max_examples=120, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    system_kind=st.sampled_from(["si2", "si3", "scenario1", "linear"]),
    limits_kind=st.sampled_from(["none", "box", "polytope"]),
    strict=st.booleans(),
)
def test_step_batch_equals_step_on_random_controllers(seed, system_kind, limits_kind, strict):
    rng = np.random.default_rng(seed)
    c = random_controller(rng, system_kind, limits_kind, "sound", strict)
    X = random_states(rng, c, 30)
    t = random_time(rng, c)
    U, info = step_batch(c, t, X)
    assert_same_as_single(c, t, X, U, info)
    assert info.n_single == int(info.single.sum())
    # a state is certified by the batch solver or re-solved singly, never a fallback in between
    assert not np.any((info.status_code == 2) & ~info.single)


@pytest.mark.parametrize("t", [1.0, 6.0, 14.9])
def test_step_batch_equals_step_on_scenario2(t):
    c = scenario2()
    rng = np.random.default_rng(7)
    X = np.array([10.0, 5.0]) + rng.uniform(-11.0, 11.0, size=(400, 2))
    U, info = step_batch(c, t, X)
    assert_same_as_single(c, t, X, U, info, check_multipliers=True)
    # the batch solver certified (nearly) all of them: the speed comes from there
    assert info.n_single <= 4
    assert set(info.status) <= set(STATUS_NAMES)


def test_large_batches_learn_active_sets_and_still_agree():
    # N >= LEARN_BATCH: a sample's active sets are tried densely for all states first
    c = scenario2()
    rng = np.random.default_rng(3)
    X = np.array([10.0, 5.0]) + rng.uniform(-10.0, 10.0, size=(batchqp.LEARN_BATCH + 300, 2))
    U, info = step_batch(c, 6.0, X)
    assert_same_as_single(c, 6.0, X, U, info)


def test_infeasible_states_get_the_single_paths_fallback():
    # x <= -1 and x >= 1 conflict: every state falls back (least-violation input), singly
    system = single_integrator(2)
    box = InputPolytope.box([-5, -5], [5, 5])
    phase = Phase(0.0, 10.0, (KeepTask(Halfspace([1, 0], -1), "left"), KeepTask(Halfspace([-1, 0], -1), "right")), ())
    c = Controller(system, [phase], box)
    X = np.random.default_rng(0).uniform(-0.5, 0.5, size=(25, 2))
    U, info = step_batch(c, 1.0, X)
    assert info.n_single == 25 and np.all(info.single)
    assert info.status == ("fallback",) * 25
    assert all(cf and set(cf) <= {"left", "right"} for cf in info.conflicting)
    assert_same_as_single(c, 1.0, X, U, info)


def test_mixed_feasible_and_infeasible_states():
    # strict mode: far from the target the PT-CLF row cannot be met (fallback, singly);
    # near it the batch solver certifies the optimum
    system = single_integrator(2)
    box = InputPolytope.box([-5, -5], [5, 5])
    c = Controller(system, reach_and_stay(Ball([6.7, 0.0], 1.0), 3.0), box, ControllerOptions(strict=True))
    X = np.array([[0.0, 0.0], [5.5, 0.2], [6.7, 0.5], [-3.0, 4.0], [6.0, -0.3], [20.0, 20.0]])
    U, info = step_batch(c, 0.0, X)
    assert info.status[0] == "fallback" and info.single[0]
    assert info.conflicting[0] == ("target",)
    assert not info.single.all() and info.single.any()
    assert_same_as_single(c, 0.0, X, U, info)


def test_paper_formulation_goes_through_the_single_path():
    system = single_integrator(2)
    c = Controller(
        system,
        reach_and_stay(Ball([3, 3], 1.0), 5.0, safe=Ball([0, 0], 8.0)),
        InputPolytope.box([-5, -5], [5, 5]),
        ControllerOptions(formulation="paper"),
    )
    X = np.random.default_rng(1).uniform(-4, 4, size=(20, 2))
    U, info = step_batch(c, 0.5, X)
    assert info.n_single == 20
    assert_same_as_single(c, 0.5, X, U, info)


def test_after_the_last_phase_and_empty_batches():
    c = scenario2()
    X = np.array([[0.0, 0.0], [3.0, 4.0]])
    U, info = step_batch(c, 20.0, X)
    assert info.phase == -1 and info.status == ("optimal", "optimal")
    assert_same_as_single(c, 20.0, X, U, info)
    U, info = step_batch(c, 6.0, np.zeros((0, 2)))
    assert U.shape == (0, 2) and len(info) == 0


def test_step_info_round_trip():
    c = scenario2()
    X = np.array([[0.0, -5.0], [10.0, 1.0], [12.0, 0.5]])
    U, info = step_batch(c, 6.0, X)
    assert [i.status for i in info.step_infos()] == list(info.status)
    assert info.step_infos()[1].phase == 1
    assert info.step_info(0).status == "relaxed"  # far from S2 under |u| <= 7: slack needed


# ----------------------------------------------------------------- the solver
def test_solver_rejects_every_wrong_active_set():
    # every subset of at most n_var rows offered as a candidate (the enumeration of the
    # docs/batch-solver.md, in a shuffled order): the certificate must keep only optima
    c = scenario2()
    rng = np.random.default_rng(5)
    X = np.array([10.0, 5.0]) + rng.uniform(-10.0, 10.0, size=(300, 2))
    k = c.phase_index(6.0)
    layout = c.plan(k).layout
    rows = batch._task_rows(c, k, 6.0, X)
    Ac, bc = batch._shared_rows(layout)
    q = layout.n_task_rows + Ac.shape[0]
    from itertools import combinations

    subsets = [s for size in range(layout.n_var + 1) for s in combinations(range(q), size)]
    order = rng.permutation(len(subsets))
    res = batchqp.solve_rows(layout.H, layout.cost, rows.A, rows.b, Ac, bc, candidates=tuple(subsets[i] for i in order))
    plain = batchqp.solve_rows(layout.H, layout.cost, rows.A, rows.b, Ac, bc)
    assert res.ok.all() and plain.ok.all()
    np.testing.assert_allclose(res.z, plain.z, rtol=1e-10, atol=1e-10)
    for i, x in enumerate(X):
        u = c.step(6.0, x)[0]
        assert np.abs(res.z[i, :2] - u).max() <= TOL * max(1.0, np.abs(u).max())


def test_solver_certificate_detects_a_perturbed_answer():
    # the checks are tight enough to fail: drop one active row from a certified set
    c = scenario2()
    X = np.array([[0.0, -5.0], [-2.0, 6.0], [19.0, 8.0]])  # far from S2: box rows active
    k = c.phase_index(6.0)
    layout = c.plan(k).layout
    rows = batch._task_rows(c, k, 6.0, X)
    Ac, bc = batch._shared_rows(layout)
    res = batchqp.solve_rows(layout.H, layout.cost, rows.A, rows.b, Ac, bc)
    assert res.ok.all()
    P = batchqp.scale_rows(batchqp.prepare_structure(layout.H, layout.cost, Ac, bc, layout.n_task_rows), rows.A, rows.b)
    for s in range(X.shape[0]):
        W = res.active[:, s : s + 1].copy()
        assert (W >= 0).sum() >= 2
        one = P.rows.take(np.array([s]))
        good, _, _ = batchqp._certify(P.shared, W, one)
        assert good.all()
        W[np.flatnonzero(W[:, 0] >= 0)[0], 0] = -1
        good, _, _ = batchqp._certify(P.shared, W, one)
        assert not good.any()


# ----------------------------------------------------------------- closed loops
def assert_same_trajectory(a, b, tol=1e-9):
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.control_times, b.control_times)
    scale = max(1.0, float(np.abs(b.x).max()))
    assert np.abs(a.x - b.x).max() <= tol * scale
    assert np.abs(a.u - b.u).max() <= tol * max(1.0, float(np.abs(b.u).max()))
    assert len(a.steps) == len(b.steps)
    assert [s.status for s in a.steps] == [s.status for s in b.steps]
    assert [s.phase for s in a.steps] == [s.phase for s in b.steps]
    assert a.dt == b.dt
    qa, qb = a.qp_stats(), b.qp_stats()
    assert (qa.solves, qa.failures, qa.relaxed, qa.conflicts) == (qb.solves, qb.failures, qb.relaxed, qb.conflicts)
    assert qa.max_slack == pytest.approx(qb.max_slack, rel=1e-9, abs=1e-9)


def test_simulate_batch_equals_simulate_on_scenario2_across_a_phase_change():
    c = scenario2()
    X0 = np.array([[-5.0, -5.0], [0.0, -8.0], [2.0, 2.0], [12.0, 4.0]])
    trajs = simulate_batch(c, c.system, X0, 6.0, dt=0.05, t0=3.0)
    assert len(trajs) == 4
    for x0, traj in zip(X0, trajs):
        assert_same_trajectory(traj, simulate(c, c.system, x0, 6.0, dt=0.05, t0=3.0))


def test_simulate_batch_equals_simulate_on_the_nonlinear_plant():
    # paper scenario 1: RK4 on the batch with vectorised f and g
    system = paper_scenario1()
    c = Controller(system, reach_and_stay(Ball([0, 0], 0.95), 10.0, safe=Ellipse([0, 0], [9, 0.9])))
    X0 = np.array([[-8.5, 0.1], [8.5, -0.1], [-4.0, 0.6], [3.0, -0.8]])
    trajs = simulate_batch(c, system, X0, 0.5, dt=1e-2, substeps=3)
    for x0, traj in zip(X0, trajs):
        assert_same_trajectory(traj, simulate(c, system, x0, 0.5, dt=1e-2, substeps=3))


@pytest.mark.parametrize("stem", ["speed_limit_di", "pendulum_arm", "unicycle_axle"])
def test_simulate_batch_equals_simulate_with_rows_of_relative_degree_two(stem):
    # high-order CBF rows, predicted-set reach rows, facets of a smoothed box, a look-ahead point: the batch
    # path (its exact batched solver) gives the single path's trajectories and diagnostics
    from pathlib import Path

    from stlqp.io.spec import load_spec
    from stlqp.pipeline import build

    problem = load_spec(Path(__file__).resolve().parents[1] / "examples" / f"{stem}.toml")
    controller, _ = build(problem)
    X0 = np.array(problem.x0[:3])
    trajs = simulate_batch(controller, problem.system, X0, 2.0, dt=0.02)
    for x0, traj in zip(X0, trajs):
        assert_same_trajectory(traj, simulate(controller, problem.system, x0, 2.0, dt=0.02))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # unstable random plants overflow in simulate
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), system_kind=st.sampled_from(["si2", "si3", "scenario1", "linear"]))
def test_simulate_batch_equals_simulate_on_random_controllers(seed, system_kind):
    # Random controllers can be very sensitive (fallback steps, multipliers of 1e3..1e7, an
    # unstable plant): the closed loop amplifies rounding-level differences (daqp's own answers
    # depend on its warm start at that level) until whole trajectories part. So every control
    # period is compared exactly instead: the input equals controller.step at the batch's
    # state, and the states of the period equal simulate's from that state with that input.
    rng = np.random.default_rng(seed)
    c = random_controller(rng, system_kind, str(rng.choice(["none", "box", "polytope"])), "sound", False)
    X0 = rng.normal(scale=2.0, size=(5, c.system.state_dim))
    t0 = float(c.phases[0].start)
    dt, sub = 0.02, 4
    try:
        refs = [simulate(c, c.system, x0, t0 + 0.3, dt=dt, t0=t0, substeps=sub) for x0 in X0]
    except FloatingPointError:  # an unstable random plant: nothing to compare
        return
    trajs = simulate_batch(c, c.system, X0, t0 + 0.3, dt=dt, t0=t0, substeps=sub)
    for traj, ref in zip(trajs, refs):
        np.testing.assert_array_equal(traj.t, ref.t)
        np.testing.assert_array_equal(traj.control_times, ref.control_times)
        assert traj.x.shape == ref.x.shape and traj.u.shape == ref.u.shape and len(traj.steps) == len(ref.steps)
        for k, tk in enumerate(traj.control_times):
            xk = traj.x[k * sub]
            u, one = c.step(tk, xk)
            if single_path_is_consistent(c, tk, xk, u, one):
                assert np.abs(traj.u[k * sub] - u).max() <= TOL * max(1.0, np.abs(u).max())
            one = simulate(lambda t, x, u=traj.u[k * sub]: u, c.system, xk, tk + dt, dt=dt, t0=tk, substeps=sub)
            block = traj.x[k * sub : (k + 1) * sub + 1]
            assert np.abs(block - one.x).max() <= 1e-12 * max(1.0, np.abs(one.x).max())


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), system_kind=st.sampled_from(["si2", "si3", "linear"]))
def test_compact_step_log_equals_its_step_infos(seed, system_kind):
    # simulate_batch keeps the diagnostics as per-instant arrays (BatchSteps): every
    # entry, slice and the array-computed qp_stats must equal what the StepInfo say,
    # including relaxed and fallback steps and instants after the last phase
    rng = np.random.default_rng(seed)
    c = random_controller(rng, system_kind, str(rng.choice(["none", "box", "polytope"])), "sound", False)
    X0 = rng.normal(scale=2.0, size=(4, c.system.state_dim))
    t0 = float(c.phases[0].start)
    t_end = float(c.phases[-1].end) if math.isfinite(c.phases[-1].end) else t0 + 1.0
    try:
        trajs = simulate_batch(c, c.system, X0, min(t_end + 0.2, t0 + 2.0), dt=0.05, t0=t0, substeps=2)
    except FloatingPointError:  # an unstable random plant
        return
    for _s, traj in enumerate(trajs):
        steps = traj.steps
        assert isinstance(steps, BatchSteps)
        infos = list(steps)
        assert len(infos) == len(traj.control_times)
        assert all(isinstance(i, StepInfo) for i in infos)
        assert all(map(same_info, steps[1:3], infos[1:3])) and len(steps[1:3]) == len(infos[1:3])
        assert same_info(steps[-1], infos[-1])
        assert same_info(steps[0], c.step(t0, traj.x[0])[1]) or steps[0].status == "fallback"
        a, b = traj.qp_stats(), step_stats(infos)
        assert (a.solves, a.failures, a.relaxed, a.conflicts) == (b.solves, b.failures, b.relaxed, b.conflicts)
        assert a.median_us == pytest.approx(b.median_us, rel=1e-12)
        assert a.max_us == pytest.approx(b.max_us, rel=1e-12)
        assert a.max_slack == b.max_slack
    relaxed = [t.qp_stats().relaxed for t in trajs]
    failures = [t.qp_stats().failures for t in trajs]
    event("relaxed steps" if any(relaxed) else "no relaxed steps")
    event("fallback steps" if any(failures) else "no fallback steps")


def same_info(a: StepInfo, b: StepInfo) -> bool:
    """Field-wise equality of two StepInfo (arrays compared by value; solve times may differ)."""
    return (
        (a.phase, a.status, a.conflicting) == (b.phase, b.status, b.conflicting)
        and all(
            np.allclose(x, y, rtol=1e-7, atol=1e-9)
            for x, y in ((a.slack, b.slack), (a.settling_bounds, b.settling_bounds))
        )
        and a.multipliers.shape == b.multipliers.shape
    )


def test_compact_step_log_memory_is_shared():
    c = scenario2()
    trajs = simulate_batch(c, c.system, np.array([[-5.0, -5.0], [0.0, -8.0]]), 6.0, dt=0.05)
    assert trajs[0].steps._infos is trajs[1].steps._infos  # one log for the batch
    assert trajs[0].steps[0].phase == 0 and trajs[0].steps[-1].phase == 1


def test_simulate_batch_checks_its_input():
    c = scenario2()
    with pytest.raises(ValueError, match="X0"):
        simulate_batch(c, c.system, np.zeros(2), 1.0)
    with pytest.raises(ValueError, match="dt"):
        simulate_batch(c, c.system, np.zeros((1, 2)), 1.0, dt=0.0)
    with pytest.raises(ValueError, match="t_final"):
        simulate_batch(c, c.system, np.zeros((1, 2)), 0.0)
    with pytest.raises(ValueError, match="finite"):
        simulate_batch(c, c.system, np.array([[np.inf, 0.0]]), 1.0)
