"""Bounded disturbances (issue 13 item 2): the robust rows, the signals, the disturbed closed loops.

The tightening ``|dh/dx|_* w_max`` is checked against its closed form on a
ball (gradient ``(0.6, 0.8)``: ``1.4 w`` per component, ``w`` in Euclidean
norm) on the three evaluators of the row kernel; the adversarial signal makes
the nominal rows leave a kept set that the robust rows keep (on the single and
the batch path); the signals are seeded and inside their bound.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from stlqp.control.rows import assemble_arrays
from stlqp.core.kernel import FLOAT_OPS
from stlqp.io.spec import parse_spec
from stlqp.logic.verify import verify_run
from stlqp.models.disturbance import Disturbance, adversarial, robust_term, signal, with_disturbance_input
from stlqp.models.dynamics import paper_scenario1, single_integrator
from stlqp.pipeline import build, run
from stlqp.sim.batch import simulate_batch
from stlqp.sim.disturbed import simulate_disturbed
from stlqp.sweep_chunk import safety_exit


def _spec(disturbance: dict | None, formula: str = "G[0,4] S", x0=(1.5, 0.0)) -> dict:
    data = {
        "system": {"model": "single_integrator", "state": ["x", "y"]},
        "input_limits": {"box": [[-3, 3], [-3, 3]]},
        "sets": {"S": {"ball": {"center": [0, 0], "radius": 2}}, "A": {"ball": {"center": [0, 1], "radius": 0.5}}},
        "spec": {"formula": formula},
        "controller": {"dt": 0.01},
        "simulation": {"t_final": 4.0, "x0": [list(x0)]},
    }
    if disturbance is not None:
        data["disturbance"] = disturbance
    return data


@pytest.mark.parametrize(("norm", "factor"), [("box", 1.4), ("euclidean", 1.0)])
def test_tightening_has_its_closed_form_on_every_evaluator(norm, factor):
    # at x = (1.2, 1.6) the ball |x| - 2 has h = 0 and dh/dx = (0.6, 0.8): |.|_1 = 1.4, |.|_2 = 1
    w = 0.3
    x = [1.2, 1.6]
    nominal, _ = build(parse_spec(_spec(None)))
    robust, _ = build(parse_spec(_spec({"bound": w, "norm": norm})))
    assert robust.options.disturbance_bound == w and robust.options.disturbance_norm == norm
    _, layout, _, b0 = nominal.assemble(0.0, x)
    _, _, _, b1 = robust.assemble(0.0, x)
    _, _, _, b2 = robust.assemble_generic(0.0, x)
    row = layout.n_var  # the keep row's upper bound: -L_f h - lam h - |dh/dx|_* w
    assert b0[row] - b1[row] == pytest.approx(factor * w, abs=1e-12)
    assert b2[row] == pytest.approx(b1[row], abs=1e-12)
    _, _, b3 = assemble_arrays(robust.plan(0).rows, np.array([x, x]))
    assert b3[0] == pytest.approx([b1[row]] * 2, abs=1e-12)
    assert robust_term(FLOAT_OPS, [0.6, -0.8], w, norm) == pytest.approx(factor * w)


def test_the_robust_rows_tighten_reach_rows_too():
    # a PT-CLF row outside its target: the same |dh/dx|_* w_max
    x = [1.0, -1.0]  # outside A: the gradient of |x - c| - r is (x - c) / |x - c|
    nominal, _ = build(parse_spec(_spec(None, "F[0,4] A")))
    robust, _ = build(parse_spec(_spec({"bound": 0.2}, "F[0,4] A")))
    _, layout, _, b0 = nominal.assemble(0.0, x)
    _, _, _, b1 = robust.assemble(0.0, x)
    g = np.array(x) - np.array([0.0, 1.0])
    g /= np.linalg.norm(g)
    assert b0[layout.n_var] - b1[layout.n_var] == pytest.approx(0.2 * np.abs(g).sum(), abs=1e-12)


def test_robust_false_keeps_the_nominal_rows_and_still_disturbs():
    problem = parse_spec(_spec({"bound": 0.5, "kind": "constant", "robust": False}))
    assert problem.options.disturbance_bound == 0.0 and problem.disturbance is not None
    assert problem.disturbance.bound == 0.5


@pytest.mark.parametrize("robust", [False, True])
def test_adversarial_disturbance_leaves_with_the_nominal_rows_and_not_with_the_robust_ones(robust):
    # the state starts near the boundary of S; w = 0.5 sign(dh/dx) pushes it out: the nominal CBF row
    # settles at h = |dh/dx|_1 w / lam > 0 (outside), the robust one keeps h <= 0
    problem = parse_spec(_spec({"bound": 0.5, "kind": "adversarial", "robust": robust}, x0=(1.9, 0.3)))
    ((traj, report),) = run(problem)
    worst = float(np.max(np.linalg.norm(traj.x, axis=1)) - 2.0)  # max h of S over every substep
    assert safety_exit(problem.formula, report) is (not robust)
    if robust:
        assert worst <= 0.0 and report.satisfied
    else:
        assert worst > 0.3  # h -> 1.4 * 0.5 - margin / 2 along the diagonal, far outside


def test_the_batch_path_carries_the_disturbance_and_agrees_with_the_single_path():
    problem = parse_spec(_spec({"bound": 0.5, "kind": "adversarial", "robust": False}))
    controller, schedule = build(problem)
    X0 = np.array([[1.9, 0.3], [0.0, 1.8], [-1.0, -1.0]])
    batch = simulate_batch(controller, problem.system, X0, 4.0, 0.01, disturbance=problem.disturbance)
    for x0, traj in zip(X0, batch):
        single = simulate_disturbed(build(problem)[0], problem.system, problem.disturbance, x0, 4.0, 0.01)
        assert np.allclose(traj.x, single.x, atol=1e-7)
        assert traj.u.shape == single.u.shape == (traj.t.shape[0], 2)
    reports = [verify_run(problem.formula, problem.sets, t, problem.input_limits, schedule) for t in batch]
    assert all(safety_exit(problem.formula, r) for r in reports)


def test_uniform_runs_are_reproducible_and_seeded():
    spec = {"bound": 0.4, "kind": "uniform", "seed": 7}
    (a,) = run(parse_spec(_spec(spec)))
    (b,) = run(parse_spec(_spec(spec)))
    (c,) = run(parse_spec(_spec(spec | {"seed": 8})))
    assert np.array_equal(a[0].x, b[0].x)
    assert not np.allclose(a[0].x, c[0].x)


@settings(max_examples=30, deadline=None)
@given(
    bound=st.one_of(st.just(0.0), st.floats(1e-300, 10.0)),  # a draw below ~1e-308 is not representable
    norm=st.sampled_from(["box", "euclidean"]),
    seed=st.integers(0, 2**31),
    x0=st.lists(st.floats(-5, 5), min_size=1, max_size=4),
)
# a bound so small that |w|^2 is subnormal: the norm of w itself is computed inexactly (1.4744e-161 for
# a draw of 1.4740e-161), so sizes are compared in units of the bound (found by hypothesis)
@example(bound=1.4740100862270523e-161, norm="euclidean", seed=0, x0=[0.0])
def test_signals_stay_inside_their_bound(bound, norm, seed, x0):
    d = Disturbance(bound, "uniform", norm, seed)
    w = signal(d, x0, 50)
    assert w.shape == (50, len(x0))
    scaled = w / bound if bound > 0.0 else w
    size = np.abs(scaled).max(axis=1) if norm == "box" else np.linalg.norm(scaled, axis=1)
    assert np.all(size <= (1.0 if bound > 0.0 else 0.0) * (1 + 1e-12))
    assert np.array_equal(w, signal(d, x0, 50))  # the same start, the same draws
    constant = signal(Disturbance(bound, "constant", norm, direction=tuple(range(1, len(x0) + 1))), x0, 3)
    csize = np.abs(constant).max(axis=1) if norm == "box" else np.linalg.norm(constant, axis=1)
    assert csize == pytest.approx([bound] * 3)
    g = np.array(x0) + 0.5
    worst = adversarial(d, g)
    assert float(g @ worst) == pytest.approx(bound * (np.abs(g).sum() if norm == "box" else np.linalg.norm(g)))


def test_the_disturbed_plant_adds_w_as_inputs():
    for system in (single_integrator(2), paper_scenario1()):
        plant = with_disturbance_input(system)
        x, u, w = np.array([0.3, -0.7]), np.ones(system.input_dim), np.array([0.2, -0.1])
        assert plant.rhs(x, np.concatenate([u, w])) == pytest.approx(system.rhs(x, u) + w)
        X = np.stack([x, 2 * x])
        U = np.stack([np.concatenate([u, w])] * 2)
        assert plant.rhs(X, U) == pytest.approx(system.rhs(X, np.stack([u, u])) + w)
    assert with_disturbance_input(single_integrator(2)).linear is not None


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"bound": -1.0}, "bound"),
        ({"bound": math.inf}, "bound"),
        ({"bound": 1.0, "kind": "gust"}, "kind"),
        ({"bound": 1.0, "norm": "l1"}, "norm"),
        ({"bound": 1.0, "seed": -1}, "seed"),
        ({"bound": 1.0, "direction": (0.0, 0.0)}, "direction"),
    ],
)
def test_bad_disturbances_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Disturbance(**kwargs)


def test_rows_of_relative_degree_two_take_the_robust_rows():
    # no longer refused (tests/test_robust_highorder.py checks the rows): the keep row of p - 2 on a
    # double integrator is tighter with the robust rows than without
    data = {
        "system": {"state": ["p", "v"], "f": ["v", "0"], "g": [["0"], ["1"]]},
        "input_limits": {"box": [[-5, 5]]},
        "sets": {"S": {"expr": "p - 2"}},
        "spec": {"formula": "G[0,2] S"},
        "simulation": {"x0": [[0, 0]]},
        "disturbance": {"bound": 0.1},
    }
    robust, _ = build(parse_spec(data))
    data["disturbance"]["robust"] = False
    nominal, _ = build(parse_spec(data))  # the nominal rows on the disturbed plant
    x = [0.5, 0.3]
    _, layout, _, b1 = robust.assemble(0.0, x)
    _, _, _, b0 = nominal.assemble(0.0, x)
    # psi1 = v + sigma1 + lam1 h, sigma1 = 0.1 (sqrt(1 + eps^2) + eps) (the expression's dh/dv is a
    # computed 0, which the smooth bound counts as eps); |dpsi1/dx|_1 = lam1 + 1 (lam1 = lam2 = 1)
    lam1, lam2 = robust.options.first_gain, robust.options.cbf_gain
    sigma1 = 0.1 * (math.sqrt(1 + 1e-6) + 1e-3)
    assert b0[layout.n_var] - b1[layout.n_var] == pytest.approx(lam2 * sigma1 + 0.1 * (lam1 + 1), abs=1e-12)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), spread=st.floats(0.05, 2.0))
def test_the_adversary_pushes_along_the_most_active_row_of_every_state(seed, spread):
    """``DisturbanceInputs`` (values of every keep row, then the gradient of each state's most active row only)
    against the definition written out: every row's value and gradient (``dpsi1/dx`` for the high-order rows of a
    team of double integrators), the largest value's gradient per state, pushed along by ``adversarial``."""
    import tomllib
    from pathlib import Path

    from stlqp.control.controller import Controller
    from stlqp.sim.disturbed import DisturbanceInputs, high_order_gradient

    text = (Path(__file__).resolve().parents[1] / "examples" / "team_5_di.toml").read_text()
    problem = parse_spec(tomllib.loads(text + '\n[disturbance]\nbound = 0.1\nkind = "adversarial"\nrobust = true\n'))
    _, schedule = build(problem)
    controller = Controller(problem.system, schedule.phases, problem.input_limits, problem.options)
    rng = np.random.default_rng(seed)
    x0 = np.asarray(problem.x0[0], dtype=float)
    X = x0 + rng.normal(0.0, spread, (9, x0.size))
    X[:3, 0:2] = X[:3, 4:6] + rng.normal(0.0, 0.1, (3, 2))  # robots 1 and 2 close: their separation most active
    got = DisturbanceInputs.build(problem.disturbance, controller, X, 1)(0, 0.0, X)
    plan = controller.plan(0)
    regions = plan.sets[: plan.layout.n_keep]
    expected = np.empty_like(X)
    for s, x in enumerate(X):
        values = [float(np.asarray(r.value_and_gradient(x[None])[0]).reshape(-1)[0]) for r in regions]
        i = int(np.argmax(values))
        gain = plan.rows.high_order[i]
        gradient = (
            high_order_gradient(regions[i], problem.system, gain.first_gain, x[None])
            if gain is not None
            else np.broadcast_to(regions[i].value_and_gradient(x[None])[1], (1, x.size))
        )
        expected[s] = adversarial(problem.disturbance, gradient)[0]
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    assert np.all(np.abs(got) <= problem.disturbance.bound + 1e-12)
