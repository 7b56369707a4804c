"""Spec files -> Problem: every key and kind, the defaults, expression models and sets,
and the Python API giving the same numbers as ``stlqp run``."""

from __future__ import annotations

import json
import math
import pickle
import re
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from stlqp.cli import main
from stlqp.control.controller import Controller
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.core.errors import SpecError
from stlqp.io.spec import (
    DEFAULTS,
    SET_KINDS,
    default_t_final,
    load_spec,
    packaged_scenarios,
    parse_spec,
)
from stlqp.logic.sampled import sample_indices
from stlqp.logic.schedule import build_schedule
from stlqp.logic.stl import parse
from stlqp.logic.stl_formula import Always, Predicate, conjuncts
from stlqp.logic.verify import verify_run
from stlqp.models.dynamics import paper_scenario1, single_integrator
from stlqp.pipeline import build, run
from stlqp.sets.base import Complement
from stlqp.sets.expression import ExpressionSet
from stlqp.sets.nonsmooth import Box, Intersection, NormBall, Polytope
from stlqp.sets.smooth import Ball, Ellipse, Halfspace
from stlqp.sim.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

BASE = """
[system]
model = "single_integrator"
state = ["x", "y"]
[sets.A]
ball = {{ center = [1, 0], radius = 0.5 }}
[spec]
formula = "{formula}"
"""


def write(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def minimal(tmp_path: Path, formula: str = "F[0,2] A", extra: str = "", name: str = "spec.toml"):
    return load_spec(write(tmp_path, BASE.format(formula=formula) + textwrap.dedent(extra), name))


# --------------------------------------------------------------------------
# every kind of set
# --------------------------------------------------------------------------

ALL_KINDS = """
name = "all kinds"
description = "one set of every kind"
[system]
model = "single_integrator"
state = ["x", "y"]
input = ["vx", "vy"]
[input_limits]
box = [[-2, 3], [-1, 1]]
[sets.ball]
ball = { center = [1, 2], radius = 0.5 }
[sets.ell]
ellipse = { center = [0, 1], semi_axes = [2, 0.5] }
[sets.l1]
norm_ball = { center = [1, 1], radius = 0.5, p = 1 }
[sets.linf]
norm_ball = { center = [-1, 1], radius = 0.7, p = "inf" }
[sets.l2]
norm_ball = { center = [0, 0], radius = 2, p = 2 }
[sets.l2default]
norm_ball = { center = [0, 0], radius = 3 }
[sets.bx]
box = { lower = [-1, -2], upper = [1, 0] }
[sets.half]
halfspace = { a = [3, 4], b = 10 }
[sets.poly]
polytope = { A = [[1, 0], [0, 1], [-1, -1]], b = [1, 1, 0.5] }
[sets.ex]
expr = "x**2 + 2*y**2 - 1"
[sets.exabs]
expr = "abs(x) + y**2 - 1"
[sets.out]
outside = "ball"
[sets.both]
all_of = ["bx", "out", "half"]
[spec]
formula = "G[0,inf) both & F[0,3] l2"
[controller]
mu = 4
gains = "paper"
formulation = "paper"
cbf_gain = 2.5
margin = 0.1
strict = true
dt = 0.02
slack_weight = 50
[simulation]
t_final = 4.5
x0 = [[0, -1], [0.5, -0.5]]
substeps = 2
"""


@pytest.fixture(scope="module")
def all_kinds(tmp_path_factory):
    path = tmp_path_factory.mktemp("kinds") / "kinds.toml"
    path.write_text(ALL_KINDS)
    return load_spec(path)


def test_every_kind_of_set_is_the_right_object(all_kinds):
    s = all_kinds.sets
    assert list(s) == [
        "ball",
        "ell",
        "l1",
        "linf",
        "l2",
        "l2default",
        "bx",
        "half",
        "poly",
        "ex",
        "exabs",
        "out",
        "both",
    ]
    assert s["ball"] == Ball([1, 2], 0.5)
    assert s["ell"] == Ellipse([0, 1], [2, 0.5])
    assert isinstance(s["l1"], NormBall) and s["l1"].p == 1.0 and s["l1"].radius == 0.5
    assert isinstance(s["linf"], NormBall) and s["linf"].p == math.inf
    np.testing.assert_array_equal(s["linf"].center, [-1, 1])
    # p = 2 (given or default) is the Euclidean ball, built as a Ball
    assert s["l2"] == Ball([0, 0], 2.0) and s["l2default"] == Ball([0, 0], 3.0)
    assert s["bx"] == Box([-1, -2], [1, 0])
    assert isinstance(s["half"], Halfspace)
    assert s["half"].value(np.array([0.0, 0.0])) == pytest.approx(-2.0)  # (3*0 + 4*0 - 10)/5
    assert s["poly"] == Polytope([[1, 0], [0, 1], [-1, -1]], [1, 1, 0.5])
    assert isinstance(s["ex"], ExpressionSet) and s["ex"].smooth
    assert isinstance(s["exabs"], ExpressionSet) and not s["exabs"].smooth
    assert isinstance(s["out"], Complement) and s["out"].inner is s["ball"]
    assert isinstance(s["both"], Intersection)
    assert s["both"].parts == (s["bx"], s["out"], s["half"])
    assert all(v.dim == 2 for v in s.values())


def test_every_key_reaches_its_object(all_kinds):
    p = all_kinds
    assert p.name == "all kinds" and p.description == "one set of every kind"
    assert p.state_names == ("x", "y") and p.input_names == ("vx", "vy")
    expected = InputPolytope.box([-2, -1], [3, 1])
    np.testing.assert_array_equal(p.input_limits.A, expected.A)
    np.testing.assert_array_equal(p.input_limits.b, expected.b)
    np.testing.assert_array_equal(p.input_box[0], [-2, -1])
    assert p.options == ControllerOptions(
        mu=4.0, gains="paper", formulation="paper", cbf_gain=2.5, slack_weight=50.0, strict=True
    )
    assert (p.margin, p.dt, p.t_final, p.substeps) == (0.1, 0.02, 4.5, 2)
    assert p.x0 == ((0.0, -1.0), (0.5, -0.5))
    assert p.formula == parse("G[0,inf) both & F[0,3] l2")
    assert p.formula_text == "G[0,inf) both & F[0,3] l2"
    assert list(p.used_sets()) == ["both", "l2"]


def test_expression_set_values_gradients_and_fast_path():
    s = ExpressionSet("x**2 + 2*y**2 - 1 + sin(x*y)", ("x", "y"))
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(20, 2))
    x, y = pts[:, 0], pts[:, 1]
    np.testing.assert_allclose(s.value(pts), x**2 + 2 * y**2 - 1 + np.sin(x * y), rtol=1e-12)
    grad = np.stack([2 * x + y * np.cos(x * y), 4 * y + x * np.cos(x * y)], axis=-1)
    np.testing.assert_allclose(s.gradient(pts), grad, rtol=1e-12)
    for p in pts[:3]:
        h, g = s.value_and_gradient_list(p.tolist())
        assert isinstance(h, float) and isinstance(g, list)
        assert h == pytest.approx(float(s.value(p)))
        np.testing.assert_allclose(g, s.gradient(p))
    assert s == ExpressionSet("x**2 + 2*y**2 - 1 + sin(x*y)", ("x", "y"))
    again = pickle.loads(pickle.dumps(s))
    assert again == s and again.value(pts[0]) == s.value(pts[0])
    assert not ExpressionSet("max(x, y) - 1", ("x", "y")).smooth
    assert not ExpressionSet("min(x, y)", ("x", "y")).smooth


def test_input_limits_polytope_and_unbounded(tmp_path):
    p = minimal(
        tmp_path,
        extra="""
        [input_limits]
        A = [[1, 1], [-1, 0], [0, -1]]
        b = [2, 1, 1]
    """,
    )
    np.testing.assert_array_equal(p.input_limits.A, [[1, 1], [-1, 0], [0, -1]])
    np.testing.assert_array_equal(p.input_limits.b, [2, 1, 1])
    assert p.input_box is None
    assert minimal(tmp_path).input_limits.A.shape == (0, 2)
    assert minimal(tmp_path, extra="[input_limits]\n").input_limits.A.shape == (0, 2)


# --------------------------------------------------------------------------
# defaults
# --------------------------------------------------------------------------


def test_defaults_of_a_minimal_spec(tmp_path):
    p = minimal(tmp_path, name="my_mission.toml")
    assert p.name == "my_mission"  # the file stem
    assert p.description == ""
    assert p.input_names == ("u1", "u2")
    o = p.options
    assert o.mu == DEFAULTS["controller.mu"] == 5.0
    assert o.gains == DEFAULTS["controller.gains"] == "tight"
    assert o.formulation == DEFAULTS["controller.formulation"] == "sound"
    assert o.cbf_gain == DEFAULTS["controller.cbf_gain"] == 1.0
    assert o.objective == DEFAULTS["controller.objective"] == "margin"
    assert o.deep_gain == DEFAULTS["controller.deep_gain"] and o.deep_spread == DEFAULTS["controller.deep_spread"]
    assert o.nominal is None and o.sample_period is None and DEFAULTS["controller.intersample"] is False
    assert o.strict is DEFAULTS["controller.strict"] is False
    assert o.prune is DEFAULTS["controller.prune"] is True
    assert o.slack_weight == DEFAULTS["controller.slack_weight"] == 1000.0
    assert p.margin == DEFAULTS["controller.margin"] == 0.05
    assert p.dt == DEFAULTS["controller.dt"] == 1e-3
    assert p.substeps == DEFAULTS["simulation.substeps"] == 4
    assert p.x0 == ()
    assert p.t_final == 3.0  # F[0,2]: last breakpoint 2, plus 1


@pytest.mark.parametrize(
    "formula, t_final",
    [
        ("F[5,15] S2 & G[5,15] S1", 16.0),
        ("G[0,inf) S2 & G[10,inf) S1", 11.0),
        ("G[0,inf) S1", 1.0),
        ("G[0,8] Ss & F[0,2] C2 & F[2,4] C3 & F[4,6] C4 & F[6,8] C1", 9.0),
        ("G[3,inf) S1 & F[0,1.5] S2", 4.0),
    ],
)
def test_default_t_final_is_last_finite_breakpoint_plus_one(formula, t_final):
    assert default_t_final(parse(formula)) == t_final


def test_one_input_is_named_u(tmp_path):
    p = load_spec(
        write(
            tmp_path,
            """
        [system]
        model = "paper_scenario1"
        state = ["x1", "x2"]
        [sets.S1]
        ball = { center = [0, 0], radius = 1 }
        [spec]
        formula = "F[0,1] S1"
    """,
        )
    )
    assert p.input_names == ("u",) and p.input_dim == 1


def test_docs_list_every_default_and_kind():
    doc = (ROOT / "docs" / "spec-format.md").read_text()
    for key in DEFAULTS:
        assert f"`{key.split('.')[-1]}`" in doc or key in doc, key
    for key, value in DEFAULTS.items():
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            assert re.search(rf"{re.escape(key.split('.')[-1])}.*{re.escape(format(value, 'g'))}", doc), (key, value)
    for kind in SET_KINDS:
        assert f"`{kind}`" in doc, kind


# --------------------------------------------------------------------------
# models
# --------------------------------------------------------------------------


def test_models_are_the_library_models(tmp_path):
    p = minimal(tmp_path, extra="")
    x = np.array([0.3, -0.7])
    ref = single_integrator(2)
    np.testing.assert_array_equal(p.system.input_matrix(x), ref.input_matrix(x))
    assert p.system.linear is not None
    q = load_spec(
        write(
            tmp_path,
            """
        [system]
        model = "paper_scenario1"
        state = ["a", "b"]
        input = ["w"]
        [sets.S1]
        ball = { center = [0, 0], radius = 1 }
        [spec]
        formula = "F[0,1] S1"
    """,
            "p1.toml",
        )
    )
    ref = paper_scenario1()
    np.testing.assert_allclose(q.system.drift(x), ref.drift(x))
    np.testing.assert_allclose(q.system.input_matrix(x), ref.input_matrix(x))
    three = load_spec(
        write(
            tmp_path,
            """
        [system]
        model = "single_integrator"
        state = ["x", "y", "z"]
        [sets.S1]
        ball = { center = [0, 0, 1], radius = 1 }
        [spec]
        formula = "F[0,1] S1"
    """,
            "three.toml",
        )
    )
    assert three.state_dim == 3 and three.input_names == ("u1", "u2", "u3")


SCENARIO1_EXPR = """
[system]
state = ["x1", "x2"]
input = ["u"]
f = ["-x2 + x1**2", "x1 + x2*tanh(x2)"]
g = [["x1"], ["x2"]]
[sets.S1]
ball = { center = [0, 0], radius = 1 }
[sets.S2]
ellipse = { center = [0, 0], semi_axes = [9, 0.9] }
[spec]
formula = "G[0,inf) S2 & G[3,inf) S1"
[controller]
dt = 0.01
[simulation]
t_final = 3.5
x0 = [[-4.0, 0.6]]
"""


def test_expression_dynamics_equal_the_builtin_model(tmp_path):
    expr = load_spec(write(tmp_path, SCENARIO1_EXPR, "expr.toml"))
    model = load_spec(
        write(
            tmp_path,
            SCENARIO1_EXPR.replace(
                'f = ["-x2 + x1**2", "x1 + x2*tanh(x2)"]\ng = [["x1"], ["x2"]]', 'model = "paper_scenario1"'
            ),
            "model.toml",
        )
    )
    assert expr.system.linear is None and expr.system.vectorized
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(7, 2))
    np.testing.assert_allclose(expr.system.drift(pts), model.system.drift(pts), rtol=1e-13)
    np.testing.assert_allclose(expr.system.input_matrix(pts), model.system.input_matrix(pts), rtol=1e-13)
    # the plain-float model the controller's hot path calls (ControlAffine.fg_list)
    for p in pts:
        f_l, g_l = expr.system.fg_list(p.tolist())
        np.testing.assert_allclose(f_l, model.system.drift(p), rtol=1e-13)
        np.testing.assert_allclose(g_l, model.system.input_matrix(p), rtol=1e-13)
    assert (
        pickle.loads(pickle.dumps(expr.system.fg_list))(pts[0].tolist())[0] == expr.system.fg_list(pts[0].tolist())[0]
    )
    ((ta, ra),) = run(expr)
    ((tb, rb),) = run(model)
    np.testing.assert_allclose(ta.x, tb.x, rtol=1e-9, atol=1e-12)
    assert ra.robustness == pytest.approx(rb.robustness, rel=1e-9)
    assert ra.satisfied


def test_linear_expression_model_is_detected_and_equals_single_integrator(tmp_path):
    text = """
        [system]
        state = ["x", "y"]
        input = ["ux", "uy"]
        f = ["0", "0"]
        g = [["1", "0"], ["0", "1"]]
        [input_limits]
        box = [[-2, 2], [-2, 2]]
        [sets.A]
        ball = { center = [2, 1], radius = 0.5 }
        [spec]
        formula = "F[0,2] A"
        [controller]
        dt = 0.01
        [simulation]
        x0 = [[0, 0]]
    """
    expr = load_spec(write(tmp_path, text, "e.toml"))
    A, B = expr.system.linear
    np.testing.assert_array_equal(A, np.zeros((2, 2)))
    np.testing.assert_array_equal(B, np.eye(2))
    model = load_spec(
        write(
            tmp_path,
            text.replace('f = ["0", "0"]', 'model = "single_integrator"').replace('g = [["1", "0"], ["0", "1"]]', ""),
            "m.toml",
        )
    )
    ((ta, ra),) = run(expr)
    ((tb, rb),) = run(model)
    np.testing.assert_array_equal(ta.x, tb.x)
    assert ra.satisfied and ra.robustness == rb.robustness
    # an affine drift is not linear: simulated by RK4 instead
    affine = load_spec(write(tmp_path, text.replace('f = ["0", "0"]', 'f = ["0.1", "0"]'), "a.toml"))
    assert affine.system.linear is None
    np.testing.assert_allclose(affine.system.drift(np.zeros(2)), [0.1, 0.0])


# --------------------------------------------------------------------------
# references
# --------------------------------------------------------------------------


def test_references_resolve_in_any_order_and_cycles_are_refused(tmp_path):
    p = minimal(
        tmp_path,
        formula="G[0,1] C",
        extra="""
        [sets.C]
        all_of = ["B", "D"]
        [sets.D]
        outside = "A"
        [sets.B]
        ball = { center = [0, 0], radius = 3 }
    """,
    )
    assert isinstance(p.sets["C"], Intersection)
    assert p.sets["C"].parts[1].inner is p.sets["A"]
    with pytest.raises(SpecError, match=r"sets\.Q\.outside: reference cycle P -> Q -> P"):
        minimal(
            tmp_path,
            formula="F[0,1] A",
            extra="""
            [sets.P]
            all_of = ["A", "Q"]
            [sets.Q]
            outside = "P"
        """,
        )
    with pytest.raises(SpecError, match=r"sets\.P\.outside: reference cycle P -> P"):
        minimal(tmp_path, extra='[sets.P]\noutside = "P"\n')
    deep = "".join(f'[sets.R{i}]\noutside = "R{i + 1}"\n' for i in range(40)) + '[sets.R40]\noutside = "A"\n'
    with pytest.raises(SpecError, match="nested deeper"):
        minimal(tmp_path, extra=deep)


def test_spec_error_is_one_line_file_key_message(tmp_path):
    path = write(tmp_path, BASE.format(formula="F[0,1] A").replace("radius = 0.5", "radius = -1"), "bad.toml")
    with pytest.raises(SpecError) as info:
        load_spec(path)
    err = info.value
    assert str(err) == f"{path}: sets.A.ball.radius: must be a positive number, got -1"
    assert (err.key, err.file) == ("sets.A.ball.radius", str(path))
    assert isinstance(err, ValueError)
    multi = SpecError("f.toml", "k", "first\nsecond")
    assert str(multi) == "f.toml: k: first; second"
    with pytest.raises(SpecError, match=r"^<dict>: controller\.mu: must be a number > 1, got 1$"):
        parse_spec(
            {
                **{"system": {"model": "single_integrator", "state": ["x"]}},
                "sets": {"A": {"ball": {"center": [0], "radius": 1}}},
                "spec": {"formula": "F[0,1] A"},
                "controller": {"mu": 1},
            },
            "<dict>",
        )


# --------------------------------------------------------------------------
# examples and packaged scenarios
# --------------------------------------------------------------------------

EXAMPLE_FILES = sorted(EXAMPLES.glob("*.toml"))


def test_packaged_scenarios_are_the_examples():
    packaged = packaged_scenarios()
    assert set(packaged) == {"scenario1", "scenario2", "scenario3"}
    for stem, path in packaged.items():
        assert path.read_bytes() == (EXAMPLES / f"{stem}.toml").read_bytes()


@pytest.mark.parametrize("path", EXAMPLE_FILES, ids=lambda p: p.stem)
def test_used_sets_kept_from_reading_are_the_planned_ones(path):
    """Problem.used_sets keeps the names planned while reading (before the rewrites' sets were added):
    planning again on the problem's own formula and sets names the same sets in the same order."""
    from stlqp.logic.planner import planned_sets

    problem = load_spec(path)
    kept = problem.used_sets()
    _, used = planned_sets(problem.synthesis_formula, problem.sets)
    assert list(kept) == list(used) and all(kept[name] is problem.sets[name] for name in used)
    fresh = replace(problem, sets=dict(problem.sets))  # a copy without the cache plans its own
    assert "_used_names" not in fresh.__dict__ and list(fresh.used_sets()) == list(used)


def test_paper_scenarios_load_as_the_paper_states():
    s1 = load_spec(EXAMPLES / "scenario1.toml")
    assert s1.system.name == "paper_scenario1" and s1.input_limits.A.shape == (0, 1)
    assert s1.sets["S1"] == Ball([0, 0], 1) and s1.sets["S2"] == Ellipse([0, 0], [9, 0.9])
    assert s1.x0 == ((-8.5, 0.1), (8.5, -0.1), (-4.0, 0.6), (3.0, -0.8)) and s1.t_final == 12.0
    assert s1.options.mu == 5.0
    s2 = load_spec(EXAMPLES / "scenario2.toml")
    assert s2.sets["S1"] == Ball([10, 5], 10) and s2.sets["S2"] == Ball([10, 0], 5)
    assert len(s2.x0) >= 6 and all(s2.sets["S1"].value(np.array(x)) > 0 for x in s2.x0)
    assert s2.t_final == 16.0
    np.testing.assert_array_equal(s2.input_box[1], [7, 7])
    s3 = load_spec(EXAMPLES / "scenario3.toml")
    assert s3.formula_text == "G[0,8] Ss & F[0,2] C2 & F[2,4] C3 & F[4,6] C4 & F[6,8] C1"
    centres = {"C1": (-1.5, 1.5), "C2": (1.5, 1.5), "C3": (1.5, -1.5), "C4": (-1.5, -1.5)}
    for name, c in centres.items():
        assert s3.sets[name] == NormBall(c, 0.5, 1)
    assert len(s3.x0) == 3 and all(s3.sets["C1"].value(np.array(x)) < 0 for x in s3.x0)
    assert all(s3.sets["Ss"].value(np.array(x)) < 0 for x in s3.x0)


#: The team examples (one start each, minutes of runs for ten robots) are run by tests/test_team.py
#: with their own checks (the closest pair between samples); every other example here.
SINGLE_ROBOT_EXAMPLES = [p for p in EXAMPLE_FILES if not p.stem.startswith("team_")]

#: Known QP fallback steps at dt = 0.01, with why; a count above the bound is a regression. The
#: sliding mass (relative degree 2, input box 2): on its run from (6, 0) the hold of the goal from
#: t = 12 meets the input box at its entry (31 steps; docs/method.md, the table of the objectives).
#: Scenario 1 with its inter-sample margin (|u| <= 20): at the first samples, where |x1| is large, the margin
#: has no certified bound (L dt >= 1 or a box that does not close), 3-10 steps per run (docs/method.md,
#: "Certified safety between samples").
KNOWN_FALLBACKS = {"sliding_mass": 35, "scenario1_sampled": 12}


@pytest.mark.parametrize("path", SINGLE_ROBOT_EXAMPLES, ids=[p.stem for p in SINGLE_ROBOT_EXAMPLES])
def test_every_example_is_satisfied_at_a_coarse_period(path):
    problem = load_spec(path)
    _, schedule = build(problem)
    assert schedule.passed, schedule.failed_checks
    results = run(problem, dt=1e-2, schedule=schedule)
    assert len(results) == len(problem.x0) >= 3
    windows = [  # the top-level G[a,b] NAME conjuncts (not a G inside an F, an until or a patrol)
        (c.interval.start, c.interval.end, c.child.name)
        for c in conjuncts(problem.formula)
        if isinstance(c, Always) and isinstance(c.child, Predicate)
    ]
    for traj, rep in results:
        assert rep.satisfied and rep.robustness > 0, (path.stem, rep.x0, rep.conjuncts)
        assert rep.input_violation <= 1e-9
        assert rep.qp.failures <= KNOWN_FALLBACKS.get(path.stem, 0), (path.stem, rep.x0, rep.qp)
        assert not rep.late
        assert len(traj.t) > len(traj.control_times)  # substeps: states between the samples
        # every set to keep, on the dense trajectory (between samples); with sampled semantics at k T only
        at = np.zeros(len(traj.t), bool)
        if problem.sample_every is not None:
            at[sample_indices(traj.t, problem.sample_every)] = True
        for start, end, name in windows:
            during = (traj.t >= start) & (traj.t <= end) & (at if problem.sample_every is not None else True)
            assert problem.sets[name].value(traj.x[during]).max() <= 0.0, (path.stem, rep.x0, name)


# --------------------------------------------------------------------------
# the Python API and the CLI give the same numbers
# --------------------------------------------------------------------------

SMALL = """
name = "small"
[system]
model = "single_integrator"
state = ["x", "y"]
[input_limits]
box = [[-3, 3], [-3, 3]]
[sets.arena]
box = { lower = [-4, -4], upper = [4, 4] }
[sets.goal]
ball = { center = [2, 1], radius = 0.6 }
[sets.rock]
ball = { center = [1, 0.4], radius = 0.4 }
[sets.free]
outside = "rock"
[sets.safe]
all_of = ["arena", "free"]
[spec]
formula = "G[0,3] safe & F[0,2] goal"
[controller]
dt = 0.01
[simulation]
t_final = 2.5
x0 = [[-1, -0.5], [0, 1.5]]
"""


def test_cli_numbers_equal_python_api(tmp_path, capsys):
    # without bridge chains: the Python computation by hand below follows the schedule's own phases
    path = write(tmp_path, SMALL.replace("dt = 0.01\n", 'dt = 0.01\nbridging = "off"\n'), "small.toml")
    code = main(["run", str(path), "--out", str(tmp_path / "out"), "--json", "--no-plot"])
    out = capsys.readouterr().out
    assert code == 0
    report = json.loads(out)
    # the Python API, by hand: schedule, controller, simulation and verification
    problem = load_spec(path)
    schedule = build_schedule(
        problem.formula, problem.sets, problem.options, margin=problem.margin, initial_states=problem.x0
    )
    assert [p["start"] for p in report["schedule"]["phases"]] == [p.start for p in schedule.phases]
    npz = np.load(tmp_path / "out" / "trajectories.npz")
    for i, x0 in enumerate(problem.x0):
        controller = Controller(problem.system, schedule.phases, problem.input_limits, problem.options)
        traj = simulate(controller, problem.system, x0, problem.t_final, problem.dt, substeps=problem.substeps)
        rep = verify_run(problem.formula, problem.sets, traj, problem.input_limits, schedule)
        cli = report["runs"][i]
        assert cli["x0"] == list(x0)
        assert cli["satisfied"] is rep.satisfied is True
        assert cli["robustness"] == rep.robustness
        assert [c["robustness"] for c in cli["conjuncts"]] == [c.robustness for c in rep.conjuncts]
        assert cli["reach_times"] == rep.reach_times
        assert cli["max_input"] == rep.max_input
        assert cli["qp"]["solves"] == rep.qp.solves == 250
        assert cli["qp"]["max_slack"] == rep.qp.max_slack
        np.testing.assert_array_equal(npz[f"run{i}_x"], traj.x)
        np.testing.assert_array_equal(npz[f"run{i}_u"], traj.u)
        np.testing.assert_array_equal(npz[f"run{i}_t"], traj.t)
    # and spec.run is that same computation
    for (_traj, rep), cli in zip(run(problem), report["runs"]):
        assert rep.robustness == cli["robustness"]


def test_run_overrides_and_errors(tmp_path):
    problem = load_spec(write(tmp_path, SMALL, "small.toml"))
    ((traj, rep),) = run(problem, x0s=[(0.5, -1.0)], dt=0.02)
    assert rep.x0 == (0.5, -1.0) and traj.dt == 0.02 and rep.qp.solves == 125
    with pytest.raises(SpecError, match=r"x0\[0\]: has 3 entries, the state has 2"):
        run(problem, x0s=[(0.0, 0.0, 0.0)])
    empty = load_spec(write(tmp_path, SMALL.replace("x0 = [[-1, -0.5], [0, 1.5]]", ""), "empty.toml"))
    with pytest.raises(SpecError, match=r"simulation\.x0: no initial states"):
        run(empty)
    with pytest.raises(ValueError, match="dt must be"):
        run(problem, dt=-1.0)
