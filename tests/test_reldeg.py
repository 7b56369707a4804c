"""Relative degree of task sets (stlqp.control.reldeg): closed forms, symbolic against sampled, refusals.

The relative degree of ``h`` for ``x' = f + g u`` is the smallest ``r`` with
``L_g L_f^(r-1) h != 0``: 1 for any set of a single integrator, 2 for a
position set of a double integrator, 1 for a velocity set; a unicycle's
axle position sees its speed at order 1 but not its turn rate (mixed).
A row whose set does not have relative degree 1 must be refused with a clear
error, never dropped silently (before this check a double integrator got
``u = 0`` for the whole run and nothing said why).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import stlqp as sq
from stlqp.cli import EXIT_BAD_INPUT, main
from stlqp.control.highorder import HighOrderError
from stlqp.control.reldeg import RelativeDegreeError, check_rows, relative_degree, sample_states
from stlqp.control.reldeg import sampled_relative_degree as sampled_degree
from stlqp.models.dynamics import ControlAffine, paper_scenario1
from stlqp.models.expression import expression_model
from stlqp.sets.expression import ExpressionSet

STATE4 = ("px", "py", "vx", "vy")


def double_integrator():
    return expression_model(
        STATE4, ("ax", "ay"), ["vx", "vy", "0", "0"], [["0", "0"], ["0", "0"], ["1", "0"], ["0", "1"]]
    )


def unicycle_at_the_axle():
    return expression_model(
        ("px", "py", "th"), ("v", "w"), ["0", "0", "0"], [["cos(th)", "0"], ["sin(th)", "0"], ["0", "1"]]
    )


def both(region, system):
    """The symbolic answer and the sampled one (they must agree)."""
    exact = relative_degree(region, system, witness=False)
    sampled = sampled_degree(region, system, sample_states(region, system.state_dim))
    return exact, sampled


@pytest.mark.parametrize(
    ("region", "degree"),
    [
        (sq.Ball([1.0, 2.0], 0.5), 1),
        (sq.Complement(sq.Ball([1.0, 2.0], 0.5)).tightened(0.1), 1),
        (sq.Halfspace([1.0, -2.0], 0.3), 1),
        (sq.Ellipse([0.0, 0.0], [1.0, 3.0]), 1),
    ],
)
def test_every_set_of_a_single_integrator_has_relative_degree_one(region, degree):
    exact, sampled = both(region, sq.single_integrator(2))
    assert exact.method == "symbolic" and exact.degree == degree and exact.inputs == (0, 1)
    assert sampled.degree == degree
    # the witness (each input visibly in L_g h at a sampled state) proves the same answer without SymPy
    witnessed = relative_degree(region, sq.single_integrator(2))
    assert witnessed.method == "witnessed" and (witnessed.degree, witnessed.inputs, witnessed.mixed) == (1, (0, 1), ())


def test_position_set_of_a_double_integrator_has_relative_degree_two():
    goal = ExpressionSet("sqrt((px - 4)**2 + py**2) - 0.5", STATE4)
    exact, sampled = both(goal, double_integrator())
    assert (exact.degree, exact.method) == (2, "symbolic")
    assert (sampled.degree, sampled.method) == (2, "sampled")


def test_velocity_set_of_a_double_integrator_has_relative_degree_one():
    speed = ExpressionSet("sqrt(vx**2 + vy**2) - 2", STATE4)
    exact, sampled = both(speed, double_integrator())
    assert exact.degree == sampled.degree == 1 and exact.inputs == (0, 1)


def test_a_ball_in_the_whole_state_of_a_double_integrator_sees_the_inputs_through_the_velocities():
    exact, sampled = both(sq.Ball([0.0, 0.0, 0.0, 0.0], 1.0), double_integrator())
    assert exact.degree == sampled.degree == 1


def test_the_axle_of_a_unicycle_sees_only_its_speed_at_order_one():
    goal = ExpressionSet("sqrt((px - 3)**2 + (py - 1)**2) - 0.4", ("px", "py", "th"))
    exact, sampled = both(goal, unicycle_at_the_axle())
    assert exact.degree == sampled.degree == 1
    assert exact.inputs == sampled.inputs == (0,)  # v only: w appears at order 2 (mixed relative degree)
    assert "inputs v only" in exact.describe(("v", "w"))


def test_a_python_model_is_sampled():
    result = relative_degree(sq.Ball([0.0, 0.0], 0.5), paper_scenario1(), witness=False)
    assert (result.degree, result.method) == (1, "sampled")
    # no symbolic form is needed for the witness
    assert relative_degree(sq.Ball([0.0, 0.0], 0.5), paper_scenario1()).method == "witnessed"


def test_a_set_no_input_reaches():
    # h depends on a state that no input or drift moves: L_g h = 0 and L_f h = 0
    frozen = expression_model(("x", "y"), ("u",), ["0", "0"], [["1"], ["0"]])
    region = ExpressionSet("y - 1", ("x", "y"))
    exact, sampled = both(region, frozen)
    assert exact.degree is None and sampled.degree is None


def test_the_controller_writes_high_order_rows_for_relative_degree_two():
    # before issue 10 these rows were refused (and before that dropped: u = 0); now a keep row of
    # relative degree 2 gets a high-order CBF row and a reach row a predicted set of relative degree 1
    from stlqp.control.highorder import PredictedSet
    from stlqp.sets.composed import OnCoordinates

    goal = OnCoordinates(sq.Ball([4.0, 0.0], 0.5), (0, 1), 4)
    rock = OnCoordinates(sq.Ball([2.0, 0.2], 0.6), (0, 1), 4).complement()
    phases = [sq.Phase(0.0, 6.0, keep=(sq.KeepTask(rock, "free"),), reach=(sq.ReachTask(goal, 6.0, "goal"),))]
    controller = sq.Controller(double_integrator(), phases, sq.InputPolytope.box([-2, -2], [2, 2]))
    plan = controller.plan(0)
    assert plan.rows.orders == (2, 1)
    assert isinstance(plan.sets[1], PredictedSet) and plan.sets[0] is rock
    u, info = controller.step(0.0, np.array([0.0, 0.0, 0.0, 0.0]))
    assert np.linalg.norm(u) > 0.1 and info.status in ("optimal", "relaxed")


def test_a_non_convex_reach_target_of_relative_degree_two_is_refused():
    goal = ExpressionSet("sqrt((px - 4)**2 + py**2) - 0.5", STATE4)
    phases = sq.reach_and_stay(goal, deadline=5.0, label="F[0,5] goal")
    with pytest.raises(HighOrderError, match=r"task 'F\[0,5\] goal': a reach target of relative degree 2 must"):
        sq.Controller(double_integrator(), phases, sq.InputPolytope.box([-2, -2], [2, 2]))


DOUBLE_INTEGRATOR_SPEC = """
name = "double integrator reach-avoid"
[system]
state = ["px", "py", "vx", "vy"]
input = ["ax", "ay"]
f = ["vx", "vy", "0", "0"]
g = [["0", "0"], ["0", "0"], ["1", "0"], ["0", "1"]]
[input_limits]
box = [[-2, 2], [-2, 2]]
[sets.goal]
expr = "sqrt((px - 4)**2 + py**2) - 0.5"
[sets.rock]
expr = "sqrt((px - 2)**2 + (py - 0.2)**2) - 0.6"
[sets.free]
outside = "rock"
[spec]
formula = "G[0,inf) free & F[0,6] goal"
[simulation]
x0 = [[0, 0, 0, 0]]
"""


@pytest.mark.parametrize("command", ["check", "run"])
def test_the_command_line_refuses_a_non_convex_high_order_target_in_one_line(tmp_path, capsys, command):
    spec = tmp_path / "di.toml"
    spec.write_text(DOUBLE_INTEGRATOR_SPEC)
    args = [command, str(spec)] + (["--no-plot", "--out", str(tmp_path / "out")] if command == "run" else [])
    assert main(args) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"{spec}: spec.formula: task 'goal': a reach target of relative degree 2 must have a convex h" in err
    assert not (tmp_path / "out" / "report.json").exists()


def test_check_and_report_show_the_relative_degree_of_every_task(tmp_path, capsys):
    assert main(["check", "examples/unicycle.toml"]) == 0
    out = capsys.readouterr().out
    assert "relative degree of goal1: relative degree 1 (witnessed)" in out
    assert main(["run", "examples/scenario2.toml", "--no-plot", "--out", str(tmp_path), "--x0", "-5,-5"]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    degrees = {d["task"]: d for d in report["relative_degrees"]}
    # balls of a single integrator: each input visibly in L_g h at a sampled state, exact without SymPy
    assert degrees and all(d["degree"] == 1 and d["method"] == "witnessed" for d in degrees.values())
    assert all(d["inputs"] == report["spec"]["input"] for d in degrees.values())


def test_sample_states_cover_the_bounding_box():
    X = sample_states(sq.Ball([10.0, -3.0], 1.0), 2, count=200)
    assert np.all(np.abs(X - [10.0, -3.0]) <= 2.5 + 1e-12) and X.std(axis=0).min() > 0.5


def test_a_set_far_from_where_it_is_sampled_is_not_refused():
    # a reviewer's case: Gaussian bumps around x = -10..-12 (no bounding box, so the samples
    # lie near the origin, where h is flat to 1e-40): undecided, never a refusal, and no
    # symbolic zero test that does not finish
    text = (
        "exp(-((x + 10)**2 + y**2)) * (1 + sin(x)**2) + exp(-((x + 11)**2 + (y - 1)**2) / (8/7)) "
        "* (1 + sin(2*x)**2) - 0.5"
    )
    region = ExpressionSet(text, ("x", "y"))
    result = relative_degree(region, sq.single_integrator(2))
    assert result.degree == 1 or not result.conclusive
    sq.Controller(sq.single_integrator(2), sq.reach_and_stay(sq.Complement(region), 5.0), None)


def test_a_huge_ball_is_not_refused():
    # |h| ~ 1e300 at the samples: L_g h is compared with the size of its own terms, not with h
    ball = sq.Ball([1e300, 0.0], 1e300)
    result = sampled_degree(ball, sq.single_integrator(2), sample_states(ball, 2))
    assert result.degree == 1
    sq.Controller(sq.single_integrator(2), sq.reach_and_stay(ball, 5.0), None)


def test_a_model_without_inputs_on_the_set_is_refused():
    frozen = expression_model(("x",), ("u",), ["-x"], [["0*x"]])
    with pytest.raises(RelativeDegreeError, match="no input reaches its set"):
        sq.Controller(frozen, sq.reach_and_stay(sq.Ball([3.0], 0.5), 5.0), None)


def test_a_flat_position_set_of_a_double_integrator_is_still_refused():
    # a reviewer's case: the keep-out bump sits far from the samples (dh/dx ~ 0 there), but every
    # term dh/dx_i g_ic is exactly zero (g drives only the velocities): refused, not "undecided"
    away = ExpressionSet("exp(-(px - 30)**2) - 0.5", STATE4)
    with pytest.raises(RelativeDegreeError):
        sq.Controller(double_integrator(), sq.reach_and_stay(sq.Complement(away), 5.0), None)


def _team_of_double_integrators(robots: int):
    """``robots`` planar double integrators stacked ``(x, y, vx, vy)`` per robot, as an expression model."""
    state, inputs, f, g = [], [], [], []
    for r in range(1, robots + 1):
        state += [f"x{r}", f"y{r}", f"vx{r}", f"vy{r}"]
        inputs += [f"ax{r}", f"ay{r}"]
        f += [f"vx{r}", f"vy{r}", "0", "0"]
    for i in range(4 * robots):
        row = ["0"] * (2 * robots)
        robot, k = divmod(i, 4)
        if k >= 2:
            row[2 * robot + k - 2] = "1"
        g.append(row)
    return expression_model(tuple(state), tuple(inputs), f, g)


@pytest.mark.parametrize("robots", [1, 2, 3])
def test_a_linear_model_gets_relative_degree_two_by_structure_as_sympy_does(robots):
    from stlqp.sets.composed import OnCoordinates
    from stlqp.sets.separation import Separation

    system = _team_of_double_integrators(robots)
    n = system.state_dim
    assert system.linear is not None
    regions = [OnCoordinates(sq.Ball([1.0, -2.0], 0.5), (4 * (robots - 1), 4 * (robots - 1) + 1), n)]
    regions.append(OnCoordinates(sq.Box([-1.0, 0.0], [2.0, 1.0]), (0, 1), n).complement())
    if robots > 1:
        regions.append(Separation((0, 1), (4, 5), 0.5, n))
    for region in regions:
        witnessed = relative_degree(region, system)
        exact = relative_degree(region, system, witness=False)
        assert witnessed.method == "witnessed"  # the box has no symbolic form: there the answer is sampled
        assert exact.method == ("sampled" if isinstance(region, sq.Complement) else "symbolic")
        assert (witnessed.degree, witnessed.inputs, witnessed.mixed) == (exact.degree, exact.inputs, exact.mixed)
        assert witnessed.degree == 2
        assert check_rows(["task"], [region], system) == (2,)  # the controller's own check agrees


def test_the_structural_answer_declines_where_an_input_touches_the_set():
    # a ball over the whole state of a double integrator: B is not zero on its coordinates, so the
    # structure proves nothing at order 2 and the answer (order 1 through the velocities) is the witness's
    from stlqp.control.reldeg import witnessed_relative_degree

    system = double_integrator()
    region = sq.Ball([0.0, 0.0, 0.0, 0.0], 1.0)
    answer = witnessed_relative_degree(region, system, sample_states(region, 4))
    assert answer is not None and answer.degree == 1


def _one_input_model():
    """``x' = (u1, 0)``: the second input never acts (the witness cannot see every input)."""
    B = np.array([[1.0, 0.0], [0.0, 0.0]])
    return ControlAffine(lambda x: np.zeros_like(x), lambda x: B, 2, 2, name="one input", linear=(np.zeros((2, 2)), B))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), members=st.integers(1, 15), model=st.sampled_from(range(5)))
def test_the_witness_of_many_sets_at_once_is_each_sets_witness(seed, members, model):
    """witnessed_first_order (balls under complements and tightenings evaluated together) is True exactly
    where witnessed_relative_degree on the set's own sample states proves degree 1 with every input; and
    check_rows and relative_degrees give what they give one set at a time."""
    from stlqp.control import reldeg
    from stlqp.control.reldeg import relative_degrees, witnessed_first_order, witnessed_relative_degree
    from stlqp.data.phases import KeepTask, Phase

    system = [
        sq.single_integrator(2),
        double_integrator(),
        unicycle_at_the_axle(),
        paper_scenario1(),
        _one_input_model(),
    ][model]
    n = system.state_dim
    rng = np.random.default_rng(seed)
    sets = []
    for k in range(members):
        region = sq.Ball(rng.uniform(-5, 5, size=n), float(rng.uniform(0.1, 2.0)))
        if k % 2:
            region = sq.Complement(region)
        if k % 3:
            region = region.tightened(float(rng.uniform(0.0, 0.05)))
        sets.append(region)
        if k % 5 == 4:
            sets.append(sq.Ellipse(np.zeros(n), np.arange(1.0, n + 1.0)))  # not a ball: decided one by one
    every = reldeg.RelativeDegree(1, tuple(range(system.input_dim)), "witnessed")
    for count, seed_ in ((16, 0), (12, 1)):
        got = witnessed_first_order(sets, system, count, seed_)
        alone = [witnessed_relative_degree(s, system, sample_states(s, n, count=count, seed=seed_)) for s in sets]
        assert got == [not isinstance(s, sq.Ellipse) and a == every for s, a in zip(sets, alone)]
    labels = [f"s{k}" for k in range(len(sets))]
    phases = [Phase(0.0, 1.0, keep=tuple(KeepTask(s, label) for label, s in zip(labels, sets)))]
    try:
        fast = check_rows(labels, sets, system)
    except RelativeDegreeError as exc:
        fast = exc.label
    fast_degrees = relative_degrees(phases, system)
    original = reldeg.witnessed_first_order
    reldeg.witnessed_first_order = lambda regions, *_: [False] * len(regions)  # every set on its own
    try:
        try:
            slow = check_rows(labels, sets, system)
        except RelativeDegreeError as exc:
            slow = exc.label
        assert fast == slow
        assert fast_degrees == relative_degrees(phases, system)
    finally:
        reldeg.witnessed_first_order = original
