"""Certified upper bounds on reach times under input limits (stlqp.control.reachbound)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from stlqp.control.controller import Controller
from stlqp.control.fixedtime import gains_for_deadline, settling_time_with_slack
from stlqp.control.guarantees import reach_guarantees
from stlqp.control.objective import REACHED
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.control.reachbound import comparison_time, leg_bounds, phase_states, projected_inputs
from stlqp.data.phases import KeepTask, Phase, ReachTask, reach_and_stay
from stlqp.models.dynamics import ControlAffine, paper_scenario1, single_integrator
from stlqp.sets.base import Complement
from stlqp.sets.smooth import Ball
from stlqp.sim.simulate import simulate

OPTIONS = ControllerOptions()


def _first_inside(region: Ball, tr) -> float:
    """The first time ``h <= REACHED`` (the sampled PT-CLF row may park the state at ``h ~ 1e-12``)."""
    inside = np.flatnonzero(np.asarray(region.value(tr.x)) <= REACHED)
    return float(tr.t[inside[0]]) if inside.size else math.inf


def _pull(gains, h: float) -> float:
    return gains.a1 * h**gains.gamma1 + gains.a2 * h**gains.gamma2


@pytest.mark.parametrize("rate", [0.3, 1.0, 4.0, math.inf])
def test_comparison_time_is_the_integral_of_dh_over_the_least_rate(rate):
    # h' = -min(R(h), q): the time from h0 to 0 is the integral of dh / min(R(h), q), by quadrature
    gains = gains_for_deadline(3.0, OPTIONS.mu, "tight")
    h0 = 6.0
    time, switch = comparison_time(gains, h0, rate)
    expected = quad(lambda h: 1.0 / min(_pull(gains, h), rate), 0.0, h0, limit=400, points=[switch])[0]
    assert time == pytest.approx(expected, rel=1e-6)
    if math.isinf(rate) or _pull(gains, h0) <= rate:
        assert switch == h0 and time == pytest.approx(
            settling_time_with_slack(gains.a1, gains.a2, OPTIONS.mu, 0.0, initial_value=h0)
        )
    else:
        assert _pull(gains, switch) == pytest.approx(rate, rel=1e-9)


def test_the_decrease_along_the_qp_path_grows_with_the_multiplier():
    # mu -> -c . P_U(v_ref - mu c) is nondecreasing (the projection is monotone), so mu >= w / h bounds it;
    # at mu = inf it is the box's largest decrease
    rng = np.random.default_rng(3)
    box = (np.array([-1.0, -2.0, -0.5]), np.array([1.5, 2.0, 0.5]))
    for _ in range(100):
        c = rng.normal(size=(3, 1))
        v_ref = rng.uniform(-1.0, 1.0, size=(3, 1))
        mus = np.sort(rng.uniform(0.0, 30.0, size=40))
        decrease = [-float(c[:, 0] @ projected_inputs(v_ref, c, mu, box)[:, 0]) for mu in mus]
        assert np.all(np.diff(decrease) >= -1e-12)
        largest = -float(np.sum(np.minimum(c[:, 0] * box[0], c[:, 0] * box[1])))
        assert -float(c[:, 0] @ projected_inputs(v_ref, c, np.inf, box)[:, 0]) == pytest.approx(largest)
        assert decrease[-1] <= largest + 1e-12


def test_a_single_integrator_under_a_box_gets_the_exact_time():
    # x' = u, |u| <= 1, the goal 9.5 away with 2 s: in continuous time dh/dt = -min(R(h), 1) exactly (the row
    # saturates until R(h) = 1, then holds), so the reach time is the integral of dh / min(R(h), 1)
    system = single_integrator(1)
    limits = InputPolytope.box([-1.0], [1.0])
    goal = Ball([10.0], 0.5)
    controller = Controller(system, reach_and_stay(goal, 2.0, label="goal"), limits)
    (leg,) = leg_bounds(controller, [0.0])
    gains = gains_for_deadline(2.0, OPTIONS.mu, OPTIONS.gain_rule)
    exact = quad(lambda h: 1.0 / min(_pull(gains, h), 1.0), 0.0, 9.5, limit=400, points=[leg.switch_value])[0]
    assert leg.certified and not leg.holds and leg.start_value == pytest.approx(9.5)
    assert leg.reach_by == pytest.approx(exact, rel=1e-8)
    assert "AFTER the deadline" in leg.describe() and leg.rate == pytest.approx(1.0, rel=1e-12)
    # the sampled run: no later (its held input overshoots the slow fractional power near h = 0, so it
    # is there up to 0.1 s sooner), and no sooner than the travel at speed 1
    tr = simulate(controller, system, [0.0], 12.0, 0.01)
    assert 9.5 <= _first_inside(goal, tr) <= leg.reach_by + 0.01


@settings(max_examples=12, deadline=None)
@given(
    start=st.tuples(st.floats(-4, 4), st.floats(-4, 4)),
    goal=st.tuples(st.floats(2, 8), st.floats(-3, 3)),
    speed=st.floats(0.5, 3.0),
    window=st.floats(1.0, 8.0),
)
def test_no_closed_loop_exceeds_the_certified_bound(start, goal, speed, window):
    # a single integrator in a large arena (a keep row that cannot be active on the way): the run reaches
    # the target no later than the certified bound (to a control period: the bound is for continuous time)
    system = single_integrator(2)
    limits = InputPolytope.box([-speed, -speed], [speed, speed])
    target = Ball(goal, 0.5)
    arena = Ball([0.0, 0.0], 60.0)
    phases = [Phase(0.0, math.inf, (KeepTask(arena, "arena"),), (ReachTask(target, window, "goal"),))]
    controller = Controller(system, phases, limits)
    (leg,) = leg_bounds(controller, start)
    assert leg.certified, leg.reason
    assert leg.reach_by >= (math.dist(start, goal) - 0.5) / (speed * math.sqrt(2)) - 1e-9  # the box's top speed
    tr = simulate(controller, system, start, leg.reach_by + 1.0, 0.01)
    assert _first_inside(target, tr) <= leg.reach_by + 0.01


def test_a_keep_row_in_the_way_is_named_instead_of_a_number():
    system = single_integrator(2)
    limits = InputPolytope.box([-1, -1], [1, 1])
    obstacle = Complement(Ball([2.5, 0.0], 1.0))
    phases = [Phase(0.0, 10.0, (KeepTask(obstacle, "free"),), (ReachTask(Ball([5.0, 0.0], 0.5), 10.0, "goal"),))]
    (leg,) = leg_bounds(Controller(system, phases, limits), [0.0, 0.0])
    assert not leg.certified and math.isinf(leg.reach_by)
    assert leg.reason.startswith("keep row 'free' can block")
    assert "not guaranteed: keep row 'free' can block" in leg.describe()


def test_what_is_not_covered_says_why():
    nonlinear = Controller(paper_scenario1(), reach_and_stay(Ball([0.0, 0.0], 0.5), 5.0))
    (leg,) = leg_bounds(nonlinear, [2.0, 2.0])
    assert leg.reason == "the model is not linear"
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    double = ControlAffine(lambda x: A @ x, lambda x: B, 2, 1, linear=(A, B), name="double integrator")
    from stlqp.sets.composed import OnCoordinates

    on_position = OnCoordinates(Ball([3.0], 0.5), (0,), 2)
    controller = Controller(double, reach_and_stay(on_position, 6.0), InputPolytope.box([-1.0], [1.0]))
    (leg,) = leg_bounds(controller, [0.0, 0.0])
    assert not leg.certified and leg.reason


def test_a_second_leg_starts_anywhere_in_the_first_target():
    # A by 4, then B by 10: the second leg from the worst point of A (h convex: a corner of A's box)
    system = single_integrator(2)
    limits = InputPolytope.box([-1, -1], [1, 1])
    A, B = Ball([2.5, 0.0], 0.5), Ball([2.5, 3.0], 0.5)
    phases = [
        Phase(0.0, 4.0, (), (ReachTask(A, 4.0, "A"),)),
        Phase(4.0, 10.0, (), (ReachTask(B, 10.0, "B"),)),
    ]
    controller = Controller(system, phases, limits)
    first, second = leg_bounds(controller, [0.0, 0.0])
    assert first.holds and second.holds
    corner = np.array([3.0, -0.5])
    assert second.start_value == pytest.approx(float(B.value(corner)))
    tr = simulate(controller, system, [0.0, 0.0], 10.0, 0.01)
    assert _first_inside(A, tr) <= first.reach_by + 0.01
    inside = np.flatnonzero((np.asarray(B.value(tr.x)) <= REACHED) & (tr.t >= 4.0))
    assert inside.size and tr.t[inside[0]] <= second.reach_by + 0.01


def test_the_run_time_guarantee_uses_the_certified_bound_where_the_row_was_relaxed():
    # relaxed far from the target (the row asks for more than |u_i| <= 1): Lemma 1 with the slack used gives
    # nothing within the phase, the certified bound from the phase start does, and the run meets it
    system = single_integrator(2)
    limits = InputPolytope.box([-1, -1], [1, 1])
    goal = Ball([4.0, 0.0], 0.5)
    phases = [Phase(0.0, 12.0, (), (ReachTask(goal, 8.0, "goal"),))]
    controller = Controller(system, phases, limits)
    tr = simulate(controller, system, [0.0, 0.0], 12.0, 0.01)
    legs = leg_bounds(controller, tr.x[0], phase_states(controller.phases, tr))
    (g,) = reach_guarantees(controller.phases, tr.steps, OPTIONS, tr.control_times, tr.dt, certified=legs)
    assert g.relaxed_steps > 0 and math.isfinite(g.certified_by) and g.certified_reason == ""
    assert g.guaranteed_by <= g.certified_by and g.holds
    (alone,) = reach_guarantees(controller.phases, tr.steps, OPTIONS, tr.control_times, tr.dt)
    assert not alone.holds and alone.guaranteed_by > g.certified_by  # Lemma 1 with the slack used: too late
    assert _first_inside(goal, tr) <= g.guaranteed_by + 0.01
    assert g.to_dict()["certified_by"] == g.certified_by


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
t_final = 14
x0 = [[0, 0]]
"""


def test_check_and_the_report_say_when_the_set_is_certainly_reached(tmp_path, capsys):
    # the mission: the lower bound fails check; the upper bound says by when it is reached anyway
    import json

    from stlqp.cli import EXIT_UNSATISFIED, main

    path = tmp_path / "far.toml"
    path.write_text(FAR)
    assert main(["check", str(path)]) == EXIT_UNSATISFIED
    out = capsys.readouterr().out
    assert "certified reach times from x0 = (0, 0): 0 of 1 reach rows guaranteed" in out
    # the reach row stops at its deadline 2 (its phase ends): no bound holds after that
    line = next(row for row in out.splitlines() if "'goal by 2' (phase from 0)" in row)
    assert line.startswith("  [--] 'goal by 2' (phase from 0): not guaranteed: the bound ")
    assert line.endswith("is after its phase ends at 2 (the row stops then)")
    assert main(["run", str(path), "--no-plot", "--force", "--out", str(tmp_path / "o")]) == EXIT_UNSATISFIED
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    legs = {leg["task"]: leg for leg in report["runs"][0]["certified"]}
    leg = legs["goal by 2"]
    assert not leg["certified"] and leg["reach_by"] == "inf" and "when its phase ends" in leg["reason"]
    # after the missed deadline the row keeps running to t_final (its own leg, not certified either)
    assert set(legs) == {"goal by 2", "goal (late) by 14"} and not legs["goal (late) by 14"]["certified"]
    g = {g["task"]: g for g in report["runs"][0]["guarantees"]}["goal by 2"]
    assert g["certified_by"] == "inf" and g["guaranteed_by"] == "inf"


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_the_grid_dilation_is_scipys_by_the_cube(dim):
    from scipy.ndimage import binary_dilation

    from stlqp.control.reachbound import _dilate

    rng = np.random.default_rng(dim)
    for _ in range(30):
        mask = rng.random((6,) * dim) < 0.15
        assert np.array_equal(_dilate(mask), binary_dilation(mask, structure=np.ones((3,) * dim, dtype=bool)))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), count=st.integers(1, 30))
@example(seed=114448, count=17)  # the whole grid's spurious block at the goal's centre (below)
@example(seed=6368, count=30)  # both refuse, naming different rows (below)
def test_keep_rows_inactive_on_the_whole_grid_change_no_bound(seed, count):
    # a field of obstacles, most far from the leg: leaving out the rows that no input can make
    # active on the grid's box (reachbound._inactive), and each row's tiles where it cannot be
    # active (reachbound._inactive_tiles), gives the same bound, the same reason
    import stlqp.control.reachbound as rb

    rng = np.random.default_rng(seed)
    centres = rng.uniform(-30.0, 30.0, size=(count, 2))
    obstacles = [Complement(Ball(c, float(rng.uniform(0.3, 1.5)))) for c in centres]
    goal = Ball(rng.uniform(-3.0, 3.0, size=2), 0.8)
    x0 = rng.uniform(-4.0, 4.0, size=2)
    if any(float(o.value(x0)) > -0.1 for o in obstacles):
        return
    keep = tuple(KeepTask(o, f"free{k}") for k, o in enumerate(obstacles))
    phase = Phase(0.0, 10.0, keep=keep, reach=(ReachTask(goal, 10.0, "goal"),))
    controller = Controller(single_integrator(2), [phase], InputPolytope.box([-1.0, -1.0], [1.0, 1.0]))
    skipped = leg_bounds(controller, x0)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(rb, "_inactive", lambda *args: False)
        m.setattr(rb, "_inactive_tiles", lambda values, *args: np.zeros(values.shape, dtype=bool))
        every = leg_bounds(controller, x0)
    if [(b.reach_by, b.reason) for b in skipped] == [(b.reach_by, b.reason) for b in every]:
        return
    speed = math.sqrt(2.0)  # |dh/dt| <= |grad h| |u| <= sqrt(2) on the box; the CBF gain is 1

    def blocking(reason: str) -> tuple[int, np.ndarray]:
        k = int(reason.split("'free")[1].split("'")[0])
        return k, np.array([float(v) for v in reason.split("x = (")[1].split(")")[0].split(",")])

    (alone,), (whole,) = skipped, every
    if alone.reach_by == whole.reach_by == math.inf and alone.reason.startswith("keep row 'free"):
        # the same bound: both refuse the leg, each naming the first row its grid found that can block; the
        # rows are met in another order when some are left out (seed 6368, count 30: 'free26' and 'free19')
        assert whole.reason.startswith("keep row 'free")
        return
    # they may differ in one way only: the whole grid says a row can block where that row cannot be active
    # (its variation margin between grid neighbours is large where the QP's input turns fast, at the
    # goal's centre: seed 114448, count 17, 'free12' "at x = (-1.09, -2.53)", 2.08 from its obstacle),
    # and the skipped evaluation, which never looks at the row there, certifies the leg
    assert not alone.reason and whole.reason.startswith("keep row 'free")
    k, point = blocking(whole.reason)
    assert float(obstacles[k].value(point)) < -speed  # L_f h + L_g h u + h < 0 for every input: inactive


def test_far_obstacles_are_left_out_of_the_grid():
    import stlqp.control.reachbound as rb

    near, far = Complement(Ball([2.0, 2.5], 0.5)), Complement(Ball([40.0, 40.0], 0.5))
    origin = np.zeros(2)
    assert not rb._inactive(near, float(near.value(origin)), 3.0, 1.5, 1.0)  # the box reaches the obstacle
    assert rb._inactive(far, float(far.value(origin)), 3.0, 1.5, 1.0)  # 56 away: L S + lam (h + L R) = 1.5 - 56 + 3 < 0


def test_a_keep_row_is_evaluated_on_the_tiles_near_its_obstacle_only():
    # reachbound._grid: an obstacle near one corner of the leg's box is evaluated on a small sub-grid
    # around it, one far from every tile on none; the rows' values there are those of the whole grid
    import stlqp.control.reachbound as rb
    from stlqp.control.pruning import SpeedBound

    near, far = Complement(Ball([1.0, 1.0], 0.5)), Complement(Ball([11.0, 24.0], 0.5))
    goal = Ball([20.0, 0.0], 1.0)
    keep = (KeepTask(near, "near"), KeepTask(far, "far"))
    phase = Phase(0.0, 40.0, keep=keep, reach=(ReachTask(goal, 40.0, "goal"),))
    limits = InputPolytope.box([-1.0, -1.0], [1.0, 1.0])
    controller = Controller(single_integrator(2), [phase], limits)
    plan = controller.plan(0)
    x0 = np.zeros(2)
    h0 = float(goal.value(x0))
    speed = SpeedBound(controller.system, limits)
    grid = rb._grid(goal, (0, 1), (np.array([19.0, -1.0]), np.array([21.0, 1.0])), (x0, x0), h0, plan, 2, speed)
    at_centre = float(far.value(np.array([20.0, 0.0])))
    assert not rb._inactive(far, at_centre, 20.0 * 2**0.5, 2**0.5, 1.0)  # the whole box cannot tell
    assert grid is not None and grid.keep_rows == (0,)  # the far obstacle on no tile (4 beyond the box)
    (part,) = grid.keep
    assert part.h.size < grid.h.size / 10  # about the tiles within L S / lam + R of the obstacle
    states = grid.states.reshape(*grid.shape, 2)[part.index].reshape(-1, 2)
    assert np.array_equal(part.h, near.value(states))
    assert np.all(part.tested.reshape(part.shape)[1:-1, 1:-1])  # the rim is for the margins only


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), count=st.integers(1, 40), drift=st.floats(0.0, 0.3))
def test_keep_rows_evaluated_together_on_their_sub_grids_give_each_rows_values(seed, count, drift):
    """reachbound._grid evaluates the keep rows on balls under complements and tightenings together, each
    on its own sub-grid (sets.batch.BallChains with one count per row); the parts' values are those of each
    row alone, bit for bit, and the bounds the same, also with a drift (L_f h != 0) and sets of other kinds."""
    import stlqp.control.reachbound as rb
    from stlqp.control.pruning import SpeedBound
    from stlqp.sets.smooth import Ellipse

    rng = np.random.default_rng(seed)
    keep = []
    for k in range(count):
        region = Complement(Ball(rng.uniform(-12.0, 12.0, size=2), float(rng.uniform(0.2, 1.0))))
        keep.append(KeepTask(region.tightened(0.02) if k % 2 else region, f"free{k}"))
    keep.append(KeepTask(Complement(Ellipse(rng.uniform(-8.0, 8.0, size=2), [0.5, 0.3])), "ellipse"))
    x0 = np.zeros(2)
    if any(float(t.region.value(x0)) > -0.1 for t in keep):
        return
    goal = Ball(rng.uniform(4.0, 8.0, size=2), 0.8)
    phase = Phase(0.0, 30.0, keep=tuple(keep), reach=(ReachTask(goal, 30.0, "goal"),))
    A = drift * np.eye(2)
    system = ControlAffine(lambda x: A @ x, lambda x: np.eye(2), 2, 2, name="drift", linear=(A, np.eye(2)))
    limits = InputPolytope.box([-1.0, -1.0], [1.0, 1.0])
    controller = Controller(system, [phase], limits)
    plan = controller.plan(0)
    h0 = float(goal.value(x0))
    speed = SpeedBound(controller.system, limits)
    box = (goal.center - 0.8, goal.center + 0.8)

    def grid_and_bounds():
        return rb._grid(goal, (0, 1), box, (x0, x0), h0, plan, 2, speed), leg_bounds(controller, x0)

    together, bounds = grid_and_bounds()
    with pytest.MonkeyPatch.context() as m:
        m.setattr(rb, "ball_chains", lambda sets, n: ([], list(range(len(sets)))))  # every row on its own
        alone, alone_bounds = grid_and_bounds()
    assert bounds == alone_bounds
    assert together is not None and alone is not None and together.keep_rows == alone.keep_rows
    for a, b in zip(together.keep, alone.keep):
        assert a.index == b.index
        for x, y in ((a.h, b.h), (a.lf, b.lf), (a.lg, b.lg), (a.tested, b.tested)):
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("name", ["scenario2", "corridor", "reach_avoid_di"])
def test_the_report_may_take_the_built_controller(name):
    """report_dict may take build's controller (not stepped) instead of building its own: the same report."""
    from pathlib import Path

    from stlqp.io.report import report_dict
    from stlqp.io.spec import load_spec
    from stlqp.pipeline import build, run

    problem = load_spec(Path(__file__).resolve().parents[1] / "examples" / f"{name}.toml")
    controller, schedule = build(problem)
    results = run(problem, problem.x0[:2], schedule=schedule, orders=controller.row_orders)
    shared = report_dict(problem, schedule, results, orders=controller.row_orders, controller=controller)
    alone = report_dict(problem, schedule, results, orders=controller.row_orders)
    assert json.dumps(shared, sort_keys=True) == json.dumps(alone, sort_keys=True)
