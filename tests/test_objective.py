"""The QP's reference input (issue 13, items 1 and 4): objective "deep" and nominal policies.

The rows never change with the objective (so the sound formulation's guarantees stay); the
reference has a closed form; the batch path equals the single path; scenario 2 and 3 reach
robustness far beyond their margin with every deadline met; a proportional policy that ignores
the obstacle and the deadlines fails alone and satisfies the mission once filtered.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.control.batch import step_batch
from stlqp.control.controller import Controller
from stlqp.control.objective import REACHED, ExpressionPolicy, deep_reference
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.core.errors import SpecError
from stlqp.core.kernel import ARRAY_OPS, FLOAT_OPS
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.io.spec import load_spec, parse_spec
from stlqp.models.dynamics import single_integrator
from stlqp.pipeline import run
from stlqp.sets.base import Complement
from stlqp.sets.smooth import Ball

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _phases():
    S1, S2 = Ball([10, 5], 10), Ball([10, 0], 5)
    rock = Complement(Ball([10, 8], 1.0))
    return [
        Phase(0.0, 5.0, (), (ReachTask(S1.tightened(0.05), 5.0, "S1"),)),
        Phase(5.0, 15.0, (KeepTask(S1.tightened(0.025), "S1"), KeepTask(rock, "rock")), (ReachTask(S2, 15.0, "S2"),)),
    ]


def _controller(objective="deep", nominal=None, **kw):
    options = ControllerOptions(objective=objective, **kw)
    return Controller(single_integrator(2), _phases(), InputPolytope.box([-7, -7], [7, 7]), options, nominal=nominal)


# ----------------------------------------------------------------------------- closed forms


def test_deep_reference_closed_forms():
    # one held row: the gradient descent -c L_g h
    assert deep_reference(FLOAT_OPS, [-0.3], [[0.6, -0.8]], 1, 2.0, 0.1) == pytest.approx([-1.2, 1.6])
    # nothing held (a reach row outside its target): no reference
    assert deep_reference(FLOAT_OPS, [0.5], [[1.0, 0.0]], 0, 2.0, 0.1) == [0.0, 0.0]
    # a reach row counts as held from h <= REACHED on
    assert deep_reference(FLOAT_OPS, [REACHED], [[1.0, 0.0]], 0, 1.0, 0.1) == pytest.approx([-1.0, 0.0])
    # two held rows at equal depth: the mean of the two descents
    assert deep_reference(FLOAT_OPS, [-1.0, -1.0], [[1.0, 0.0], [0.0, 1.0]], 2, 1.0, 0.1) == pytest.approx([-0.5, -0.5])
    # a row 1 deeper with spread 0.5: weights e^-2 : 1
    w = np.exp(-2.0) / (1 + np.exp(-2.0))
    assert deep_reference(FLOAT_OPS, [-2.0, -1.0], [[1.0, 0.0], [0.0, 1.0]], 2, 1.0, 0.5) == pytest.approx(
        [-w, -(1 - w)]
    )


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_the_reference_on_arrays_equals_the_one_on_floats(seed):
    rng = np.random.default_rng(seed)
    N, p, m = 7, int(rng.integers(1, 5)), int(rng.integers(1, 4))
    h = rng.normal(size=(N, p))
    lg = rng.normal(size=(N, p, m))
    n_keep = int(rng.integers(0, p + 1))
    gain, spread = float(rng.uniform(0.1, 5)), float(rng.uniform(0.01, 2))
    columns = deep_reference(
        ARRAY_OPS,
        [h[:, i] for i in range(p)],
        [[lg[:, i, c] for c in range(m)] for i in range(p)],
        n_keep,
        gain,
        spread,
    )
    batch = np.column_stack([np.broadcast_to(v, (N,)) for v in columns])
    for s in range(N):
        single = deep_reference(FLOAT_OPS, h[s].tolist(), lg[s].tolist(), n_keep, gain, spread)
        np.testing.assert_allclose(batch[s], single, rtol=1e-13, atol=1e-15)


def test_the_rows_do_not_depend_on_the_objective():
    """Same A and upper bounds with margin, deep and a nominal policy: only the cost changes."""
    rng = np.random.default_rng(3)
    plain = _controller("margin")
    others = [_controller("deep"), _controller("margin", nominal=lambda t, x: -x)]
    for x in rng.uniform(-5, 25, (50, 2)):
        for t in (1.0, 7.0):
            _, _, A, b = plain.assemble(t, x)
            A, b = A.copy(), b.copy()
            for other in others:
                _, _, A2, b2 = other.assemble(t, x)
                np.testing.assert_array_equal(A2, A)
                np.testing.assert_array_equal(b2, b)
            assert not np.any(plain.qp_cost(t, x)[:2])


def test_the_step_input_satisfies_the_rows_it_solved():
    c = _controller("deep", nominal=lambda t, x: np.array([7.0, -7.0]))
    rng = np.random.default_rng(4)
    for x in rng.uniform(-5, 25, (100, 2)):
        u, info = c.step(7.0, x)
        if info.status == "fallback":
            continue
        _, layout, A, b = c.assemble(7.0, x)
        n = layout.n_task_rows
        z = np.concatenate([u, info.slack])
        assert np.all(A[:n] @ z <= b[layout.n_var : layout.n_var + n] + 1e-7)


@pytest.mark.parametrize("objective", ["margin", "deep"])
@pytest.mark.parametrize("nominal", ["none", "callable", "expressions"])
def test_batch_path_equals_single_path(objective, nominal):
    policy = {
        "none": None,
        "callable": lambda t, x: np.array([np.sin(t) - 0.3 * x[0], 0.2 * x[1]]),
        "expressions": ExpressionPolicy(("sin(t) - 0.3*x", "0.2*y"), ("x", "y")),
    }[nominal]
    if objective == "margin" and policy is None:
        pytest.skip("the least-norm objective is tested in test_batch.py")
    c = _controller(objective, nominal=policy)
    X = np.random.default_rng(5).uniform(-5, 25, (200, 2))
    for t in (1.0, 6.0):
        U, info = step_batch(c, t, X)
        ref = np.array([c.step(t, x)[0] for x in X])
        np.testing.assert_allclose(U, ref, rtol=0, atol=1e-9)
        assert info.single.sum() < len(X) // 2  # most states on the batched solver


def test_a_bad_nominal_policy_is_one_clear_error():
    c = _controller("margin", nominal=lambda t, x: [np.nan, 0.0])
    with pytest.raises(FloatingPointError, match="nominal policy must return 2 finite numbers"):
        c.step(1.0, np.array([0.0, 0.0]))
    c = _controller("margin", nominal=lambda t, x: [1.0])
    with pytest.raises(FloatingPointError, match="nominal policy"):
        c.step(1.0, np.array([0.0, 0.0]))
    with pytest.raises(ValueError, match="nominal must be a callable"):
        _controller("margin", nominal=3.0)
    with pytest.raises(ValueError, match="paper formulation"):
        ControllerOptions(formulation="paper", objective="deep")
    with pytest.raises(ValueError, match="objective must be one of"):
        ControllerOptions(objective="deeper")


# ----------------------------------------------------------------------------- spec keys


def _spec(**controller):
    return {
        "system": {"model": "single_integrator", "state": ["x", "y"], "input": ["ux", "uy"]},
        "input_limits": {"box": [[-2, 2], [-2, 2]]},
        "sets": {"A": {"ball": {"center": [1, 0], "radius": 0.5}}},
        "spec": {"formula": "F[0,5] A"},
        "controller": controller,
        "simulation": {"x0": [[0, 0]]},
    }


def test_spec_keys_of_the_objective():
    p = parse_spec(_spec(objective="deep", deep_gain=3.0, deep_spread=0.2, nominal=["1 - x", "-y*t"]))
    o = p.options
    assert (o.objective, o.deep_gain, o.deep_spread) == ("deep", 3.0, 0.2)
    np.testing.assert_allclose(o.nominal(2.0, np.array([0.5, 1.5])), [0.5, -3.0])
    assert parse_spec(_spec()).options.objective == "margin"  # the default (docs/method.md says why)
    assert p.options.objective_for(True) == "deep"  # given explicitly: kept with a nominal policy
    auto = parse_spec(_spec(objective="auto")).options
    assert auto.objective_for(False) == "deep" and auto.objective_for(True) == "margin"
    assert ControllerOptions(formulation="paper", objective="auto").objective_for(False) == "margin"


@pytest.mark.parametrize(
    "controller, message",
    [
        ({"objective": "deepest"}, "controller.objective"),
        ({"deep_gain": -1}, "controller.deep_gain"),
        ({"nominal": ["1"]}, "controller.nominal: has 1 expressions for 2 inputs"),
        ({"nominal": "x"}, "controller.nominal: must be a list"),
        ({"nominal": ["x", "__import__('os')"]}, "controller.nominal"),
        ({"nominal": ["x", "z"]}, "controller.nominal"),
        ({"formulation": "paper", "objective": "deep"}, "controller: the paper formulation"),
        ({"intersample": "yes"}, "controller.intersample"),
    ],
)
def test_bad_objective_keys_are_one_line_naming_the_key(controller, message):
    with pytest.raises(SpecError, match=message.replace("(", r"\(").replace(")", r"\)")) as err:
        parse_spec(_spec(**controller), "s.toml")
    assert "\n" not in str(err.value) and "s.toml" in str(err.value)


# ----------------------------------------------------------------------------- the goals of item 1


def _runs(path, objective, dt):
    problem = load_spec(path)
    return run(replace(problem, options=replace(problem.options, objective=objective)), dt=dt)


@pytest.mark.parametrize(
    "name, goal",
    [("scenario2.toml", 2.0), ("scenario3.toml", 0.2)],
)
def test_deep_objective_goes_beyond_the_margin_and_meets_every_deadline(name, goal):
    margin_runs = _runs(EXAMPLES / name, "margin", 0.01)
    deep_runs = _runs(EXAMPLES / name, "deep", 0.01)
    margin = min(rep.robustness for _, rep in margin_runs)
    deep = min(rep.robustness for _, rep in deep_runs)
    assert margin < 0.1  # the least-norm objective parks at the tightened boundaries
    assert deep >= goal, f"{name}: least robustness {deep:.3f} with objective = 'deep'"
    for _, rep in deep_runs:
        assert rep.satisfied
        assert rep.reach_times  # every reach task in its exact goal by its deadline
        for key, time in rep.reach_times.items():
            assert time <= rep.deadlines[key] + 1e-9, (key, time)
        assert rep.qp.failures == 0


# ----------------------------------------------------------------------------- the example of item 4


def test_the_filtered_proportional_policy_satisfies_what_it_alone_does_not():
    problem = load_spec(EXAMPLES / "safety_filter.toml")
    results = run(problem, dt=0.01)
    assert all(rep.satisfied for _, rep in results)
    # the policy alone (no QP): straight into the rock, A never visited
    rock, A = problem.sets["rock"], problem.sets["A"]
    policy = problem.options.nominal
    for x0 in problem.x0:
        x, depth_in_rock, visited_A = np.array(x0, dtype=float), -np.inf, False
        for k in range(900):  # 9 s, Euler, the input box applied
            x = x + 0.01 * np.clip(policy(0.01 * k, x), -2, 2)
            depth_in_rock = max(depth_in_rock, -float(rock.value(x)))
            visited_A |= bool(A.value(x) <= 0)
        assert not visited_A
        assert depth_in_rock > 0.0, f"the policy alone from {x0} misses the rock"
