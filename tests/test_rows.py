"""The row kernel (stlqp.control.rows): generated code against plain floats, and closed forms.

``Controller.assemble`` writes the QP rows with the code generated per phase
from the row kernel (sets' formulas, Lie derivatives, the formulation's rows,
run on :class:`stlqp.core.kernel.CodeOps`); ``Controller.assemble_generic``
runs the same kernel on plain floats. Both must give the same ``A`` and
``bupper`` for every kind of smooth set, every kind of model and both
formulations, in and outside the targets; non-finite rows must still raise;
nothing but numbers reaches the generated source; and the rows equal their
closed forms.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.control.controller import Controller
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.models.dynamics import ControlAffine, paper_scenario1, single_integrator
from stlqp.sets.base import Complement, Set
from stlqp.sets.expression import ExpressionSet
from stlqp.sets.smooth import Ball, Ellipse, Halfspace
from stlqp.sets.smoothing import SoftL1Ball, SoftMax, SoftMaxAffine

DIM = 2


def _random_set(rng: np.random.Generator, depth: int = 0) -> Set:
    kind = rng.integers(0, 9 if depth < 2 else 6)
    c = rng.uniform(-2, 2, DIM)
    if kind == 0:
        return Ball(c, rng.uniform(0.3, 3))
    if kind == 1:
        return Ellipse(c, rng.uniform(0.3, 3, DIM))
    if kind == 2:
        return Halfspace(rng.normal(size=DIM) + 0.1, rng.uniform(-1, 1))
    if kind == 3:
        return _soft_polytope(rng)
    if kind == 4:
        return SoftL1Ball(c, rng.uniform(0.3, 2), rng.uniform(2, 60), rng.uniform(-0.1, 0.1))
    if kind == 5:
        return ExpressionSet(f"sqrt((x - {float(c[0])!r})**2 + (y - {float(c[1])!r})**2) - 1.5", ("x", "y"))
    if kind == 6:
        return Complement(_random_set(rng, depth + 1))
    if kind == 7:
        return _random_set(rng, depth + 1).tightened(float(rng.uniform(-0.2, 0.2)))
    parts = tuple(_random_set(rng, depth + 1) for _ in range(int(rng.integers(1, 4))))
    return SoftMax(parts, rng.uniform(2, 60), rng.uniform(-0.1, 0.1))


def _soft_polytope(rng: np.random.Generator) -> SoftMaxAffine:
    rows = int(rng.integers(1, 6))
    return SoftMaxAffine(
        rng.normal(size=(rows, DIM)) + 0.05, rng.uniform(0.2, 2, rows), rng.uniform(2, 60), rng.uniform(-0.1, 0.1)
    )


def _models():
    A = np.array([[0.0, 1.0], [-0.5, 0.2]])
    B = np.array([[0.0], [1.0]])
    B2 = np.array([[1.0, 0.5], [0.0, 2.0]])

    def f_np(x):
        x = np.asarray(x, dtype=float)
        return np.array([x[1], -np.sin(x[0])])

    def g_np(x):
        x = np.asarray(x, dtype=float)
        return np.array([[0.0], [1.0 + 0.5 * np.cos(x[0])]])

    return {
        "single integrator": single_integrator(DIM),
        "linear with drift": ControlAffine(lambda x: A @ x, lambda x: B, 2, 1, linear=(A, B)),
        "linear, B not I": ControlAffine(lambda x: 0.0 * x, lambda x: B2, 2, 2, linear=(np.zeros((2, 2)), B2)),
        "fg_list (scenario 1)": paper_scenario1(),
        "NumPy functions": ControlAffine(f_np, g_np, 2, 1),
    }


MODELS = _models()


def _controller(seed: int, model: str, formulation: str, strict: bool) -> Controller:
    rng = np.random.default_rng(seed)
    system = MODELS[model]
    m = system.input_dim
    keep = tuple(KeepTask(_random_set(rng), f"keep{i}") for i in range(int(rng.integers(0, 3))))
    reach = tuple(
        ReachTask(_random_set(rng), float(rng.uniform(1, 9)), f"reach{j}")
        for j in range(int(rng.integers(0 if keep else 1, 3)))
    )
    limits = InputPolytope.box([-5.0] * m, [5.0] * m) if rng.random() < 0.7 else None
    options = ControllerOptions(formulation=formulation, strict=strict, cbf_gain=float(rng.uniform(0.2, 3)))
    return Controller(system, [Phase(0.0, 10.0, keep, reach)], limits, options)


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    model=st.sampled_from(sorted(MODELS)),
    formulation=st.sampled_from(["sound", "paper"]),
    strict=st.booleans(),
)
def test_generated_rows_equal_generic_rows(seed, model, formulation, strict):
    c = _controller(seed, model, formulation, strict)
    rng = np.random.default_rng(seed + 1)
    sets = c.plan(0).sets
    # states far away, near and inside the sets (both branches of the reach rows)
    states = [rng.uniform(-6, 6, DIM) for _ in range(6)]
    states += [
        np.asarray(s.center, dtype=float) + rng.normal(scale=0.3, size=DIM) for s in sets if hasattr(s, "center")
    ]
    for x in states:
        k, layout, A_fast, b_fast = c.assemble(0.5, x)
        A_fast, b_fast = A_fast.copy(), b_fast.copy()
        A_ref, b_ref = (M.copy() for M in c.assemble_generic(0.5, x)[2:])
        rows = slice(layout.n_var, layout.n_var + layout.n_task_rows)  # the task rows' bounds
        np.testing.assert_array_equal(b_fast[: layout.n_var], b_ref[: layout.n_var])  # simple bounds (maybe inf)
        np.testing.assert_array_equal(b_fast[rows.stop :], b_ref[rows.stop :])  # input rows
        scale = 1.0 + np.abs(b_ref[rows]).max(initial=0.0) + np.abs(A_ref).max()
        np.testing.assert_allclose(A_fast, A_ref, rtol=1e-12, atol=1e-12 * scale)
        np.testing.assert_allclose(b_fast[rows], b_ref[rows], rtol=1e-12, atol=1e-12 * scale)
        u_fast = c.step(0.5, x)[0]
        assert np.all(np.isfinite(u_fast))


def test_rows_written_into_a_dirty_buffer_are_overwritten():
    # the slack entry of a reach row is -h outside the target and 0 inside: both
    # branches must write it, whatever the previous step left in the buffer
    system = single_integrator(2)
    phase = Phase(0.0, 10.0, (KeepTask(Ball([0, 0], 5.0), "safe"),), (ReachTask(Ball([2, 0], 0.5), 5.0, "goal"),))
    c = Controller(system, [phase], InputPolytope.box([-1, -1], [1, 1]))
    outside, inside = np.array([-2.0, 0.0]), np.array([2.0, 0.1])
    for x in (outside, inside, outside, inside):
        fast = [M.copy() for M in c.assemble(0.0, x)[2:]]
        ref = [M.copy() for M in c.assemble_generic(0.0, x)[2:]]
        for a, b in zip(fast, ref):
            np.testing.assert_array_equal(a, b)


def test_closed_form_rows_of_a_ball():
    # single integrator, keep the ball |x| <= 2: row Lg h = x/|x|, bound -lam h
    system = single_integrator(2)
    c = Controller(
        system, [Phase(0.0, 1.0, (KeepTask(Ball([0, 0], 2.0), "safe"),), ())], options=ControllerOptions(cbf_gain=3.0)
    )
    k, layout, A, b = c.assemble(0.0, np.array([3.0, 4.0]))
    np.testing.assert_allclose(A[0, :2], [0.6, 0.8], rtol=1e-15)
    assert b[layout.n_var] == pytest.approx(-3.0 * 3.0, rel=1e-15)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_state_still_raises(bad):
    c = _controller(3, "single integrator", "sound", False)
    with pytest.raises(FloatingPointError):
        c.step(0.0, np.array([bad, 0.0]))


def test_non_finite_model_output_raises():
    def g_bad(x):
        return np.array([[0.0], [math.inf if x[0] > 1 else 1.0]])

    system = ControlAffine(lambda x: np.zeros(2), g_bad, 2, 1)
    c = Controller(system, [Phase(0.0, 5.0, (), (ReachTask(Ball([0, 0], 1.0), 4.0, "goal"),))])
    c.step(0.0, np.array([0.5, 2.0]))
    with pytest.raises(FloatingPointError, match="non-finite g"):
        c.step(0.0, np.array([2.0, 2.0]))


def test_wrong_state_shape_is_a_clear_error():
    c = _controller(3, "single integrator", "sound", False)
    with pytest.raises(ValueError, match=r"state must have shape \(2,\)"):
        c.step(0.0, np.zeros(3))


def test_source_holds_numbers_only():
    # labels and expression text never reach the generated source; an expression
    # set is called through its own compiled function
    system = single_integrator(2)
    hostile = "__import__('os').system('echo pwned')"
    expr = ExpressionSet("sqrt(x**2 + y**2) - 1", ("x", "y"))
    phase = Phase(0.0, 5.0, (KeepTask(Ball([0, 0], 4.0), hostile),), (ReachTask(expr, 4.0, hostile + "'\""),))
    c = Controller(system, [phase])
    source = c.plan(0).fast_assemble.source
    assert "import" not in source and "os" not in source.replace("pos", "")
    assert "sqrt(x**2" not in source
    compile(source, "<test>", "exec")  # it is valid Python on its own


def test_a_phase_without_tasks_and_without_input_limits():
    # F[3,5] A: the phase [0, 3) has no rows at all; with unbounded inputs its row
    # buffer is empty (a review found an assertion failing on it)
    system = single_integrator(2)
    phases = [Phase(0.0, 3.0, (), ()), Phase(3.0, 5.0, (), (ReachTask(Ball([2.0, 0.0], 0.5), 5.0, "A"),))]
    c = Controller(system, phases)
    u, info = c.step(1.0, np.array([0.0, 0.0]))
    assert info.solver_status == "no task rows" and np.all(u == 0.0)
    u, info = c.step(3.5, np.array([0.0, 0.0]))
    assert info.status == "optimal" and u[0] > 0


@pytest.mark.parametrize("kind", ["3000 facets", "700 keep balls"])
def test_very_large_phases_compile_and_match(kind):
    # long sums are written flat (sum((...))), not as a chain the compiler nests
    rng = np.random.default_rng(1)
    system = single_integrator(2)
    if kind == "3000 facets":
        angles = np.linspace(0.0, 2.0 * np.pi, 3000, endpoint=False)
        keep = (
            KeepTask(
                SoftMaxAffine(np.column_stack([np.cos(angles), np.sin(angles)]), np.full(3000, 5.0), 20.0), "disk"
            ),
        )
    else:
        keep = tuple(KeepTask(Ball(rng.uniform(-0.5, 0.5, 2), 6.0), f"k{i}") for i in range(700))
    c = Controller(system, [Phase(0.0, 5.0, keep, (ReachTask(Ball([1.0, 0.0], 0.5), 4.0, "goal"),))])
    assert c.plan(0).fast_assemble is not None
    x = np.array([0.3, -0.2])
    plan = c.plan(0)
    assert plan.fast_assemble(x.tolist(), plan.A_work.copy(), plan.bupper_work.copy())  # the generated code ran
    fast = [M.copy() for M in c.assemble(0.0, x)[2:]]
    ref = [M.copy() for M in c.assemble_generic(0.0, x)[2:]]
    for a, b in zip(fast, ref):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_a_thousand_obstacles_run_on_generated_code_with_and_without_pruning():
    """Issue 16 item 3: a phase of 1,001 rows and its pruned working sets are written by generated code."""
    rng = np.random.default_rng(2)
    keep = tuple(KeepTask(Complement(Ball(rng.uniform(-100.0, 100.0, 2), 0.5)), f"o{i}") for i in range(1000))
    phases = [Phase(0.0, 5.0, keep, (ReachTask(Ball([1.0, 0.0], 0.5), 4.0, "goal"),))]
    limits = InputPolytope.box([-1.0, -1.0], [1.0, 1.0])
    x = np.array([0.3, -0.2])
    for prune in (False, True):
        c = Controller(single_integrator(2), phases, limits, ControllerOptions(objective="margin", prune=prune))
        plan = c.plan(0)
        assert plan.fast_assemble(x.tolist(), plan.A_work.copy(), plan.bupper_work.copy())
        fast = [M.copy() for M in c.assemble(0.0, x)[2:]]
        ref = [M.copy() for M in c.assemble_generic(0.0, x)[2:]]
        for a, b in zip(fast, ref):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
        info = c.step(0.0, x)[1]
        assert (info.pruned > 900) == prune
        if prune:
            working, _, _ = plan.pruner.working(x.tolist())
            assert working.fast_assemble(x.tolist(), working.A_work.copy(), working.bupper_work.copy())


def test_a_deep_copy_of_a_controller_gives_the_same_inputs():
    import copy

    system = single_integrator(2)
    phase = Phase(0.0, 10.0, (KeepTask(Ball([0, 0], 5.0), "safe"),), (ReachTask(Ball([3, 0], 0.5), 3.0, "goal"),))
    c = Controller(system, [phase], InputPolytope.box([-7, -7], [7, 7]))
    twin = copy.deepcopy(c)
    for x in (np.array([-2.0, 0.0]), np.array([0.0, 1.0])):
        np.testing.assert_array_equal(twin.step(0.0, x)[0], c.step(0.0, x)[0])


def test_infinite_gradients_of_an_expression_set_raise_floating_point_error():
    # sqrt(x) - sqrt(y) - 1 at the origin: gradient (inf, -inf), not a 0/0 point
    expr = ExpressionSet("sqrt(x) - sqrt(y) - 1", ("x", "y"))
    c = Controller(single_integrator(2), [Phase(0.0, 5.0, (KeepTask(expr, "E"),), ())])
    with pytest.raises(FloatingPointError):
        c.step(0.0, np.array([0.0, 0.0]))


# --------------------------------------------------------------------------
# rows of relative degree 2: high-order keep rows and predicted reach targets
# --------------------------------------------------------------------------


def _high_order_models():
    from stlqp.models.expression import expression_model

    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    B = np.zeros((4, 2))
    B[2, 0] = B[3, 1] = 1.0
    return {
        "double integrator (linear)": ControlAffine(lambda x: A @ x, lambda x: B, 4, 2, linear=(A, B)),
        "double integrator (expression)": expression_model(
            ("px", "py", "vx", "vy"),
            ("ax", "ay"),
            ["vx", "vy", "0", "0"],
            [["0", "0"], ["0", "0"], ["1", "0"], ["0", "1"]],
        ),
        "unicycle with speed": expression_model(
            ("px", "py", "th", "v"),
            ("a", "w"),
            ["v*cos(th)", "v*sin(th)", "0", "-0.1*v"],
            [["0", "0"], ["0", "0"], ["0", "1"], ["1", "0"]],
        ),
        "nonlinear, both positions of order 2": expression_model(
            ("px", "py", "vx", "q"),
            ("ux", "uq"),
            ["vx", "sin(q)", "-0.3*vx + 0.5*sin(q)", "0"],
            [["0", "0"], ["0", "0"], ["1 + 0.3*cos(q)", "0"], ["0", "1"]],
        ),
    }


HIGH_ORDER_MODELS = _high_order_models()


def _high_order_controller(seed: int, model: str) -> Controller:
    from stlqp.sets.composed import OnCoordinates
    from stlqp.sets.nonsmooth import Box
    from stlqp.sets.smoothing import smooth_inner

    rng = np.random.default_rng(seed)
    system = HIGH_ORDER_MODELS[model]

    def on(inner):
        return OnCoordinates(inner, (0, 1), 4)

    keep_kinds = [
        lambda: on(Ball(rng.uniform(-2, 2, 2), rng.uniform(0.3, 1))).complement(),
        lambda: on(Halfspace(rng.normal(size=2) + 0.1, rng.uniform(2, 4))),
        lambda: on(smooth_inner(Box([-4, -4], [4, 4]), 10.0, samples=0).smooth),  # kept facet by facet
        lambda: on(Ellipse(rng.uniform(-2, 2, 2), rng.uniform(0.3, 1, 2))).complement().tightened(0.05),
    ]
    reach_kinds = [
        lambda: on(Ball(rng.uniform(-2, 2, 2), rng.uniform(0.3, 1.5))),
        lambda: on(Ellipse(rng.uniform(-2, 2, 2), rng.uniform(0.3, 1.5, 2))),
        lambda: on(_soft_polytope_2d(rng)),
    ]
    keep = tuple(
        KeepTask(keep_kinds[int(rng.integers(len(keep_kinds)))](), f"keep{i}") for i in range(int(rng.integers(1, 3)))
    )
    reach = tuple(
        ReachTask(reach_kinds[int(rng.integers(len(reach_kinds)))](), float(rng.uniform(2, 9)), f"reach{j}")
        for j in range(int(rng.integers(0, 3)))
    )
    options = ControllerOptions(
        formulation=str(rng.choice(["sound", "paper"])),
        cbf_gain=float(rng.uniform(0.3, 3)),
        hocbf_gain=float(rng.uniform(0.3, 3)),
        prediction_margin=float(rng.uniform(0.01, 0.2)),
    )
    return Controller(system, [Phase(0.0, 10.0, keep, reach)], InputPolytope.box([-5, -5], [5, 5]), options)


def _soft_polytope_2d(rng: np.random.Generator) -> SoftMaxAffine:
    # a bounded polygon around the origin: unit normals spread around the circle
    angles = np.sort(rng.uniform(0, 2 * np.pi, 2)) + np.array([0, 2 * np.pi / 3])
    angles = np.concatenate([angles, [angles[0] + np.pi, angles[1] + np.pi]])
    normals = np.column_stack([np.cos(angles), np.sin(angles)])
    return SoftMaxAffine(normals, rng.uniform(0.5, 1.5, 4) + normals @ rng.uniform(-1, 1, 2), rng.uniform(2, 30))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), model=st.sampled_from(sorted(HIGH_ORDER_MODELS)))
def test_the_three_evaluators_agree_on_rows_of_relative_degree_two(seed, model):
    from stlqp.control.highorder import PredictedSet
    from stlqp.control.rows import assemble_arrays, assemble_floats, compile_assemble, task_values
    from stlqp.core.kernel import FLOAT_OPS

    controller = _high_order_controller(seed, model)
    plan = controller.plan(0)
    rows, layout = plan.rows, plan.layout
    n_keep, n_task = layout.n_keep, layout.n_task_rows
    assert all(order == 2 for order in rows.orders[:n_keep])  # position sets: high-order CBF rows
    assert all(isinstance(s, PredictedSet) for s in plan.sets[n_keep:])  # and predicted targets
    rng = np.random.default_rng(seed + 1)
    X = np.column_stack([rng.uniform(-4, 4, (12, 2)), rng.uniform(-2, 2, (12, 2))])
    values, A_batch, b_batch = assemble_arrays(rows, X)
    fast = compile_assemble(rows)
    assert fast is not None
    nv = layout.n_var
    for k, x in enumerate(X):
        A_ref, b_ref = layout.A.copy(), layout.bupper.copy()
        assemble_floats(rows, x.tolist(), A_ref, b_ref)
        A_code, b_code = np.full_like(layout.A, np.nan), layout.bupper.copy()
        A_code[n_task:] = layout.A[n_task:]
        assert fast(x.tolist(), A_code, b_code)
        scale = 1.0 + np.abs(A_ref[:n_task]).max() + np.abs(b_ref[nv : nv + n_task]).max()
        np.testing.assert_allclose(
            np.nan_to_num(A_code[:n_task], nan=0.0), A_ref[:n_task], rtol=1e-12, atol=1e-12 * scale
        )
        np.testing.assert_allclose(b_code[nv : nv + n_task], b_ref[nv : nv + n_task], rtol=1e-12, atol=1e-12 * scale)
        np.testing.assert_allclose(A_batch[:, :, k], A_ref[:n_task], rtol=1e-11, atol=1e-11 * scale)
        np.testing.assert_allclose(b_batch[:, k], b_ref[nv : nv + n_task], rtol=1e-11, atol=1e-11 * scale)
        ref = task_values(FLOAT_OPS, rows, x.tolist())  # second-order values of the batch, state by state
        for i in range(n_keep):
            assert np.asarray(values.lf2[i] * np.ones(len(X)))[k] == pytest.approx(ref.lf2[i], rel=1e-11, abs=1e-11)
            np.testing.assert_allclose(
                [np.asarray(v * np.ones(len(X)))[k] for v in values.lglf[i]], ref.lglf[i], rtol=1e-11, atol=1e-11
            )
