"""Bridge chains for a vehicle driven at a look-ahead point (``stlqp.plan.lookahead``)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.control.options import LookAheadPoint
from stlqp.control.qp import InputPolytope
from stlqp.io.spec import load_spec
from stlqp.models.dynamics import ControlAffine
from stlqp.pipeline import build, plan_runs, run
from stlqp.plan.bridging import BridgeNotApplicable
from stlqp.plan.lookahead import look_ahead_point, look_ahead_speed

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "unicycle_table.toml"
LOOK = LookAheadPoint(0.25, (0, 1), 2)


def _unicycle(scale_w: float = 1.0, warp: float = 0.0) -> ControlAffine:
    def g(x):
        th = x[2]
        return np.array([[math.cos(th), warp * x[0]], [math.sin(th), 0.0], [0.0, scale_w]])

    return ControlAffine(lambda x: np.zeros(3), g, 3, 2, name="unicycle")


@settings(max_examples=60, deadline=None)
@given(st.floats(0.1, 2.0), st.floats(0.1, 2.0), st.floats(0.5, 6.0), st.floats(0.05, 0.5))
def test_the_look_ahead_speed_is_the_closed_form_of_a_box(v_back, v_forward, w_max, d):
    """q' = R(th) diag(1, d) (v, w): the largest ball inside diag(1, d) of the box has radius
    min(v_back, v_forward, d w_max), at every heading (rotations keep balls)."""
    look = LookAheadPoint(d, (0, 1), 2)
    limits = InputPolytope.box([-v_back, -w_max], [v_forward, w_max])
    speed = look_ahead_speed(_unicycle(), limits, look, [np.array([1.0, 2.0, 0.0])])
    assert speed == pytest.approx(min(v_back, v_forward, d * w_max), rel=1e-12)


def test_the_look_ahead_speed_is_refused_when_it_would_only_be_sampled():
    limits = InputPolytope.box([-1.0, -4.0], [1.0, 4.0])
    with pytest.raises(BridgeNotApplicable, match="more than a rotation"):
        look_ahead_speed(_unicycle(warp=0.3), limits, LOOK, [np.array([1.0, 2.0, 0.0]), np.array([4.0, 2.0, 0.0])])
    with pytest.raises(BridgeNotApplicable, match="u = 0 is not inside"):
        look_ahead_speed(_unicycle(), InputPolytope.box([0.1, -4.0], [1.0, 4.0]), LOOK, [np.zeros(3)])


def test_the_look_ahead_point():
    assert look_ahead_point(LOOK, np.array([1.0, 2.0, math.pi / 2])) == pytest.approx([1.0, 2.25])


def test_a_unicycle_goes_around_the_table_on_chains_planned_for_its_look_ahead_point():
    problem = load_spec(EXAMPLE)
    _, schedule = build(problem)
    plans = plan_runs(problem, schedule, problem.x0)
    assert all(plan.bridges for plan in plans), [plan.note for plan in plans]
    for plan in plans:
        for _, bridge in plan.bridges:
            assert bridge.certified_time and bridge.speed == pytest.approx(1.0)  # min(1, 0.25 * 4)
            assert bridge.start.shape == (2,)  # planned in the plane of the look-ahead point
    results = run(problem, schedule=schedule, plans=plans)
    table = problem.sets["table"]
    for traj, report in results:
        assert report.satisfied and report.robustness > 0.0 and report.qp.failures == 0
        assert float(np.min(table.value(traj.x))) > 0.0  # the axle, between samples too
    # without the chains, the start on the line through the table's centre stalls against it
    direct = run(
        problem, x0s=[problem.x0[0]], schedule=schedule, plans=[type(plans[0])(schedule.phases, ())], rechoice=False
    )
    ((traj, report),) = direct
    assert not report.satisfied


def test_a_model_bridging_does_not_plan_for_is_told_what_it_plans_for():
    """No undocumented name (the API's ``speed_bound``) in the note a spec's user reads."""
    problem = load_spec(EXAMPLE.parent / "unicycle.toml")  # a unicycle without a look-ahead point
    _, schedule = build(problem)
    notes = {plan.note for plan in plan_runs(problem, schedule, problem.x0)}
    assert notes and all("speed_bound" not in n and "controller.look_ahead" in n for n in notes), notes


def test_a_chain_refused_for_its_window_says_which_input_limit_sets_its_speed():
    """examples/unicycle_axle.toml: the chains need 7.3 - 8.0 s in 5 s windows; the refusal names the input limit
    that makes the look-ahead point's speed in every direction 0.5 (the reverse speed), before any run."""
    problem = load_spec(EXAMPLE.with_name("unicycle_axle.toml"))
    _, schedule = build(problem)
    for plan in plan_runs(problem, schedule, problem.x0):
        assert not plan.bridges and "too short by" in plan.note
        assert "0.5 is the look-ahead point's speed in every direction" in plan.note
        assert "set by the input limit u1 >= -0.5" in plan.note
