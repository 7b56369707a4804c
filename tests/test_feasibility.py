"""Know before you run: certified reach-time bounds under the input limits, and holdability of keep sets.

Checks `stlqp.control.feasibility` against closed forms and against closed-loop runs (no controller
can beat a certified bound), `stlqp.control.feasibility.holdability` on a drift the inputs cannot hold, and what
`stlqp check`, `run` and `sweep` say about both (the missions that passed `check` before).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from stlqp.cli import EXIT_BAD_INPUT, EXIT_OK, EXIT_UNSATISFIED, main
from stlqp.control.controller import Controller
from stlqp.control.feasibility import holdability, polytope_vertices, reach_time_bound
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import reach_and_stay
from stlqp.models.dynamics import ControlAffine, paper_scenario1, single_integrator
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.smooth import Ball, Ellipse
from stlqp.sim.simulate import simulate

EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.toml"))


def double_integrator() -> ControlAffine:
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    B = np.zeros((4, 2))
    B[2, 0] = B[3, 1] = 1.0
    return ControlAffine(lambda x: A @ x, lambda x: B, 4, 2, name="double integrator", linear=(A, B))


def test_vertices_of_a_box_a_triangle_and_an_unbounded_polytope():
    box = polytope_vertices(InputPolytope.box([-1, -2], [1, 2]))
    assert box is not None and sorted(map(tuple, box.tolist())) == [(-1, -2), (-1, 2), (1, -2), (1, 2)]
    triangle = polytope_vertices(InputPolytope(np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]]), np.array([0, 0, 1.0])))
    assert triangle is not None and sorted(map(tuple, triangle.tolist())) == [(0, 0), (0, 1), (1, 0)]
    assert polytope_vertices(InputPolytope(np.array([[1.0, 0.0]]), np.array([1.0]))) is None
    assert polytope_vertices(InputPolytope.unbounded(2)) is None


def test_single_integrator_bound_is_distance_over_the_largest_speed():
    bound = reach_time_bound(Ball([10, 0], 0.4), single_integrator(2), InputPolytope.box([-1, -1], [1, 1]), [0, 0])
    assert bound is not None and bound.order == 1
    assert bound.distance == pytest.approx(9.6) and bound.rate == pytest.approx(math.sqrt(2))
    assert bound.time == pytest.approx(9.6 / math.sqrt(2))
    assert "x0 is 9.6 from 'goal'; at the largest admissible speed 1.41 that takes at least 6.79 s" in bound.describe(
        "goal"
    )


def test_double_integrator_bound_solves_the_travel_with_the_initial_speed():
    goal = OnCoordinates(Ball([8.0, 0.0], 1.0), (0, 1), 4)
    limits = InputPolytope.box([-2, -2], [2, 2])
    at_rest = reach_time_bound(goal, double_integrator(), limits, [0, 0, 0, 0])
    assert at_rest is not None and at_rest.order == 2 and at_rest.rate == pytest.approx(2 * math.sqrt(2))
    a = 2 * math.sqrt(2)
    assert at_rest.time == pytest.approx(math.sqrt(2 * 7.0 / a))  # 7 = a t^2 / 2
    moving = reach_time_bound(goal, double_integrator(), limits, [0, 0, 3.0, 4.0])
    assert moving is not None and moving.initial_speed == pytest.approx(5.0)
    assert 5.0 * moving.time + a * moving.time**2 / 2 == pytest.approx(7.0)
    assert "from speed 5" in moving.describe("goal")


def test_no_bound_is_claimed_where_none_is_certified():
    box = InputPolytope.box([-1, -1], [1, 1])
    assert reach_time_bound(Ball([10, 0], 0.4), single_integrator(2), InputPolytope.unbounded(2), [0, 0]) is None
    assert reach_time_bound(Ball([1, 0], 0.2), paper_scenario1(), InputPolytope.box([-1], [1]), [0, 0]) is None
    inside = reach_time_bound(Ball([0, 0], 1.0), single_integrator(2), box, [0.1, 0])
    assert inside is not None and inside.time == 0.0 and inside.describe("S") == "x0 is in 'S'"


@settings(max_examples=8, deadline=None)
@given(
    start=st.tuples(st.floats(-4, 4), st.floats(-4, 4)),
    goal=st.tuples(st.floats(2, 8), st.floats(-3, 3)),
    speed=st.floats(0.5, 3.0),
)
def test_no_closed_loop_beats_the_bound(start, goal, speed):
    # the controller's own reach time on a single integrator with a box: at least the certified bound
    system = single_integrator(2)
    limits = InputPolytope.box([-speed, -speed], [speed, speed])
    target = Ball(goal, 0.5)
    near = Ball(goal, 0.51)  # the PT-CLF row drives h to 0: first within 0.01 of the target
    bound = reach_time_bound(near, system, limits, start)
    assert bound is not None
    # the bound uses the box's corner speed; along an axis a run is up to sqrt(2) slower: keep the
    # instances a run can finish by the deadline 8
    assume(1.5 * math.sqrt(2) * bound.time < 8.0)
    tr = simulate(Controller(system, reach_and_stay(target, 8.0), limits), system, start, 9.0, 0.02)
    inside = np.flatnonzero(near.value(tr.x) <= 0.0)
    assert inside.size, "reached"
    assert tr.t[inside[0]] >= bound.time - 1e-9


FAR = """
name = "10 m in 2 s"
[system]
model = "single_integrator"
state = ["x", "y"]
[input_limits]
box = [[-1, 1], [-1, 1]]
[sets.goal]
ball = { center = [10, 0], radius = 0.4 }
[spec]
formula = "F[0,2] goal"
[simulation]
x0 = [[0, 0]]
"""

DRIFT = """
name = "a dock the current sweeps away"
[system]
state = ["x", "y"]
input = ["ux", "uy"]
f = ["2", "0"]
g = [["1", "0"], ["0", "1"]]
[input_limits]
box = [[-1, 1], [-1, 1]]
[sets.dock]
ball = { center = [0, 0], radius = 1 }
[spec]
formula = "G[0,3] dock"
[simulation]
x0 = [[0, 0]]
"""


def test_a_deadline_no_input_can_meet_fails_check_and_is_refused(tmp_path, capsys):
    # before: "all 2 checks pass", and the run just said NO
    path = tmp_path / "far.toml"
    path.write_text(FAR)
    assert main(["check", str(path)]) == EXIT_UNSATISFIED
    out = capsys.readouterr().out
    assert (
        "[FAIL] reach 'goal by 2' from x0 = (0, 0): x0 is 9.6 from 'goal'; at the largest admissible speed 1.41 "
        "that takes at least 6.79 s, but the window has 2 s"
    ) in out
    assert main(["run", str(path), "--no-plot", "--out", str(tmp_path / "o")]) == EXIT_BAD_INPUT
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"stlqp: {path}: simulation.x0: reach 'goal by 2'") and "--force" in line
    assert main(["run", str(path), "--no-plot", "--force", "--out", str(tmp_path / "o")]) == EXIT_UNSATISFIED
    assert "warning" in capsys.readouterr().err


def test_a_keep_set_the_drift_sweeps_away_fails_check_and_is_refused(tmp_path, capsys):
    # before: not detected; thousands of fallback steps per run
    system = ControlAffine(lambda x: np.array([2.0, 0.0]), lambda x: np.eye(2), 2, 2)
    from stlqp.data.phases import KeepTask, Phase

    controller = Controller(
        system, [Phase(0.0, 3.0, (KeepTask(Ball([0, 0], 1.0), "dock"),))], InputPolytope.box([-1, -1], [1, 1])
    )
    (sample,) = holdability(controller)
    assert sample.order == 1 and sample.inside > 0 and 0 < sample.unheld < sample.inside and not sample.passed
    assert sample.example is not None and sample.example[0] > 0  # where the current pushes out
    path = tmp_path / "drift.toml"
    path.write_text(DRIFT)
    assert main(["check", str(path)]) == EXIT_UNSATISFIED
    assert "[FAIL] 'dock': at " in capsys.readouterr().out
    assert main(["run", str(path), "--no-plot", "--out", str(tmp_path / "o")]) == EXIT_BAD_INPUT
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"stlqp: {path}: spec.formula: 'dock': at ") and "drift needs more input" in line
    # a weaker current is held everywhere
    calm = path.with_name("calm.toml")
    calm.write_text(DRIFT.replace('f = ["2", "0"]', 'f = ["0.3", "0"]'))
    assert main(["check", str(calm)]) == EXIT_OK
    assert "[ok] 'dock': an admissible input keeps it at each of" in capsys.readouterr().out


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_every_example_passes_check(path, capsys):
    assert main(["check", str(path)]) == EXIT_OK, capsys.readouterr().out


def test_the_reach_bound_of_one_robot_in_a_large_team_lists_only_its_own_corners():
    # 20 single integrators (40 inputs): a goal of robot 3 sees only its two inputs, 4 corners
    # (the 2^40 corners of the whole box were once listed; numpy's meshgrid refuses 40 axes)
    from stlqp.control.feasibility import polytope_vertices, reach_time_bound
    from stlqp.control.qp import InputPolytope
    from stlqp.models.dynamics import single_integrator
    from stlqp.sets.composed import OnCoordinates
    from stlqp.sets.smooth import Ball

    limits = InputPolytope.box(-np.ones(40), np.ones(40))
    assert polytope_vertices(limits, [4, 5]).shape == (4, 40)
    goal = OnCoordinates(Ball([3.0, 4.0], 1.0), (4, 5), 40)
    bound = reach_time_bound(goal, single_integrator(40), limits, np.zeros(40))
    assert bound is not None and bound.time == pytest.approx(4.0 / np.sqrt(2.0))


@pytest.mark.parametrize("seed", range(4))
def test_without_input_limits_the_closed_form_holdability_is_the_linear_programs(seed):
    # U = R^m: one row a.v <= b is feasible iff a != 0 or b >= 0 (the closed form, no SciPy); the LP of the
    # same rows must agree at every sample, here on a model whose input vanishes on a line (x = 0)
    from stlqp.control.feasibility import KeepRowsQP

    rng = np.random.default_rng(seed)
    drift = rng.normal(size=2)
    system = ControlAffine(lambda x: drift, lambda x: np.array([[x[0]], [0.0]]), 2, 1)
    from stlqp.data.phases import KeepTask, Phase

    controller = Controller(system, [Phase(0.0, 3.0, (KeepTask(Ball(rng.normal(size=2), 1.0), "dock"),))], None)
    qp = KeepRowsQP.of(controller)
    X = rng.uniform(-2, 2, (60, 2))
    X[:10, 0] = 0.0  # the input acts nowhere there: only a row already met by the drift holds
    region = controller.plan(0).sets[0]
    h = region.value(X)
    grad = np.array([region.gradient(x) for x in X])
    lf = grad @ drift
    lg = grad[:, 0] * X[:, 0]
    closed = qp.admissible_batch([(h, lf, [lg])], np.ones(60, dtype=bool))
    assert not closed.all() or np.all(lg != 0)
    for k in range(60):
        lowest = qp._minimum(np.array([lg[k]]))  # the scalar path takes the same closed form
        assert lowest is not None
        from scipy.optimize import linprog

        layout = qp.layout(1)
        row = -(lf[k] + controller.options.cbf_gain * h[k])  # L_g h v <= -L_f h - lam h
        lp = linprog([0.0], A_ub=[[lg[k]]], b_ub=[row], bounds=[(None, None)], method="highs")
        assert bool(closed[k]) == (lp.status == 0), (k, lg[k], row, layout.n_var)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    members=st.integers(1, 12),
    drift=st.floats(0.0, 1.5),
    limits=st.sampled_from(["box", "polytope", "none"]),
)
def test_keep_tasks_sampled_together_hold_as_each_alone(seed, members, drift, limits):
    """holdability samples the keep tasks on balls under complements and tightenings together; each
    task's sample (states inside, unheld, the example) is what it is on its own, also where a drift
    ``x' = a x + u`` the inputs cannot hold sweeps states out and for input limits of every kind."""
    from stlqp.control import feasibility
    from stlqp.data.phases import KeepTask, Phase, ReachTask

    rng = np.random.default_rng(seed)
    A = drift * np.eye(2)
    system = ControlAffine(lambda x: A @ x, lambda x: np.eye(2), 2, 2, name="drift", linear=(A, np.eye(2)))
    keep = []
    for k in range(members):
        region = Ball(rng.uniform(-3, 3, size=2), float(rng.uniform(0.3, 2.0)))
        region = region.complement() if k % 2 else region
        keep.append(KeepTask(region.tightened(0.05) if k % 3 else region, f"k{k}"))
    keep.append(KeepTask(Ellipse([0.0, 0.0], [4.0, 2.0]), "ellipse"))  # not a ball: on its own
    goal = Ball([0.5, 0.5], 0.5)
    phases = [Phase(0.0, 2.0, tuple(keep), (ReachTask(goal, 2.0, "goal", goal),)), Phase(2.0, 3.0, tuple(keep[::-1]))]
    polytopes = {
        "box": InputPolytope.box([-1, -1], [1, 1]),
        "polytope": InputPolytope(np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]), np.array([1.0, 1.0, 1.0])),
        "none": None,
    }
    controller = Controller(system, phases, polytopes[limits])
    together = holdability(controller, count=60)
    original = feasibility.ball_chains
    feasibility.ball_chains = lambda regions, dim: ([], list(range(len(regions))))  # every task on its own
    try:
        alone = holdability(controller, count=60)
    finally:
        feasibility.ball_chains = original
    assert together == alone
    assert [s.label for s in together] == [t.label for t in keep[: members + 1]]
