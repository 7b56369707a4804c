"""Travel times of a double integrator (stlqp.control.traveltime) and where the planner uses them.

The least travel time is checked against its closed form, against simulated motions under the same
bounds (none covers the distance sooner: hypothesis), and against the profile that attains it; the
time from rest to rest against the trapezoidal profile. The planner's use: stlpy's DoorPuzzle for a
double integrator visits both keys before the goal (the acceleration-only bound put the goal first),
and a double integrator's chain reaches its balls without holding them (reach_avoid_di from (0, 0)
fell back about 100 steps at the switches when it held them).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from stlqp.control.qp import InputPolytope
from stlqp.control.traveltime import (
    double_integrator_positions,
    least_travel_time,
    rest_to_rest_time,
    second_order_rates,
)
from stlqp.models.dynamics import single_integrator
from stlqp.models.expression import expression_model
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.smooth import Ball

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _distance_of_profile(T: float, a: float, V: float, v0: float, steps: int = 20_000) -> float:
    """Distance covered in ``T`` by accelerating at ``a`` from ``v0`` up to ``V`` (numerical quadrature).

    The speed is piecewise linear with one kink, where it reaches ``V``: with the kink a node of the grid the
    trapezoidal rule is exact (without it, a long cruise after a short ramp, d = 30, a = 5, V = 0.203, left
    a relative error of 1.1e-6 from the cell around the kink).
    """
    kink = (V - v0) / a
    t = np.union1d(np.linspace(0.0, T, steps + 1), [kink] if 0.0 < kink < T else [])
    speed = np.minimum(v0 + a * t, V)
    return float(np.trapezoid(speed, t))


def test_least_travel_time_closed_forms():
    # below the speed limit: d = v0 t + a t^2 / 2
    assert least_travel_time(1.0, 2.0) == pytest.approx(1.0)
    assert least_travel_time(3.0, 2.0, initial_speed=1.0) == pytest.approx((math.sqrt(1 + 12) - 1) / 2)
    # with a cruise: 1 s to reach V = 2 (1 m), then 9 m at 2 m/s
    assert least_travel_time(10.0, 2.0, 2.0) == pytest.approx(1.0 + 4.5)
    # already at the limit: d / V
    assert least_travel_time(4.0, 1.0, 2.0, initial_speed=2.0) == pytest.approx(2.0)
    assert least_travel_time(0.0, 1.0, 1.0) == 0.0
    with pytest.raises(ValueError):
        least_travel_time(1.0, 0.0)


@settings(max_examples=60, deadline=None)
@given(
    d=st.floats(0.01, 30.0),
    a=st.floats(0.2, 5.0),
    V=st.floats(0.2, 5.0),
    v0_share=st.floats(0.0, 1.0),
)
@example(d=30.0, a=5.0, V=0.203125, v0_share=0.0)  # a long cruise after a 0.04 s ramp
def test_the_accelerate_then_cruise_profile_attains_the_least_time(d, a, V, v0_share):
    v0 = v0_share * V
    T = least_travel_time(d, a, V, v0)
    assert _distance_of_profile(T, a, V, v0) == pytest.approx(d, rel=1e-6, abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    a=st.floats(0.5, 3.0),
    V=st.floats(0.5, 3.0),
)
def test_no_admissible_planar_motion_travels_faster(seed, a, V):
    # random piecewise-constant accelerations in the disc |p''| <= a, the velocity clipped to |p'| <= V
    # (a projection: |p'| never exceeds V, the acceleration stays within a); the time by which the
    # position first lies at distance d from the start is never below the least travel time
    rng = np.random.default_rng(seed)
    dt = 1e-3
    p, v = np.zeros(2), rng.uniform(-1, 1, 2)
    v *= min(1.0, 0.9 * V / max(np.linalg.norm(v), 1e-12)) * rng.uniform(0, 1)
    v0 = float(np.linalg.norm(v))
    d = float(rng.uniform(0.5, 6.0))
    bias = rng.normal(size=2)
    for k in range(1, 40_000):
        if k % 200 == 1:
            u = bias + 0.5 * rng.normal(size=2)
            u *= a * rng.uniform(0.5, 1.0) / max(np.linalg.norm(u), 1e-12)
        v_new = v + dt * u
        speed = np.linalg.norm(v_new)
        if speed > V:
            v_new *= V / speed
        p = p + dt * 0.5 * (v + v_new)
        v = v_new
        if np.linalg.norm(p) >= d:
            assert k * dt >= least_travel_time(d, a, V, v0) - 1e-9
            return


def test_rest_to_rest_is_the_trapezoidal_profile():
    # short: triangle, 2 sqrt(d / a); long: d / V + V / a
    assert rest_to_rest_time(1.0, 1.0, 2.0) == pytest.approx(2.0)
    assert rest_to_rest_time(8.0, 2.0, 2.0) == pytest.approx(4.0 + 1.0)
    assert rest_to_rest_time(8.0, 2.0) == pytest.approx(4.0)
    for d, a, V in [(0.3, 1.0, 1.0), (2.118, 1.0, 1.0), (14.1, 2.0, 2.0)]:
        T = rest_to_rest_time(d, a, V)
        t = np.linspace(0.0, T, 40_001)
        speed = np.minimum(np.minimum(a * t, a * (T - t)), V)  # accelerate, cruise, brake
        assert float(np.trapezoid(speed, t)) == pytest.approx(d, rel=1e-6)
        assert T >= least_travel_time(d, a, V)  # stopping costs time


def _di():
    return expression_model(
        ("x", "y", "vx", "vy"), ("ax", "ay"), ["vx", "vy", "0", "0"], [["0", "0"], ["0", "0"], ["1", "0"], ["0", "1"]]
    )


def test_rates_of_a_double_integrator_with_a_kept_velocity_box():
    box = InputPolytope.box([-2.0, -2.0], [2.0, 2.0])
    speed = OnCoordinates(Ball([0.0, 0.0], 1.0), (2, 3), 4)  # a velocity ball: its bounding box [-1, 1]^2
    rates = second_order_rates(_di(), box, [speed])
    assert rates is not None
    assert rates.positions == (0, 1) and rates.velocities == (2, 3)
    assert rates.acceleration == pytest.approx(2.0 * math.sqrt(2.0))  # a corner of the input box
    assert rates.acceleration_all == pytest.approx(2.0)  # the largest disc in it
    assert rates.speed == pytest.approx(math.sqrt(2.0)) and rates.speed_all == pytest.approx(1.0)
    # without a velocity set the speed is unbounded; a set of the positions does not bound it
    free = second_order_rates(_di(), box, [OnCoordinates(Ball([0.0, 0.0], 1.0), (0, 1), 4)])
    assert free is not None and math.isinf(free.speed) and math.isinf(free.speed_all)
    assert rates.rest_to_rest(5.0) == pytest.approx(rest_to_rest_time(5.0, 2.0, 1.0))


def test_only_a_linear_double_integrator_has_rates():
    assert double_integrator_positions(_di()) == (0, 1)
    assert double_integrator_positions(single_integrator(2)) is None
    assert double_integrator_positions(None) is None
    box = InputPolytope.box([-1.0, -1.0], [1.0, 1.0])
    assert second_order_rates(single_integrator(2), box) is None
    assert second_order_rates(_di(), None) is None


def test_door_puzzle_for_a_double_integrator_visits_both_keys_before_the_goal():
    from stlqp.io.spec import load_spec
    from stlqp.pipeline import build

    problem = load_spec(EXAMPLES / "stlpy_door_puzzle_di.toml")
    _, schedule = build(problem)
    assert schedule.passed
    deadlines = {t.label: t.deadline for p in schedule.phases for t in p.reach}
    assert deadlines["goal"] > max(deadlines["K1"], deadlines["K2"])


def test_a_double_integrators_chain_reaches_its_balls_without_holding_them():
    import dataclasses

    from stlqp.io.spec import load_spec
    from stlqp.pipeline import build, plan_runs, run

    problem = dataclasses.replace(load_spec(EXAMPLES / "reach_avoid_di.toml"), bridging="uncertified")
    _, schedule = build(problem)
    start = [(0.0, 0.0, 0.0, 0.0)]
    (plan,) = plan_runs(problem, schedule, start)
    assert plan.bridges
    kept = {t.label for t in schedule.phases[0].keep}
    for phase in plan.phases[: len(plan.bridges[0][1].sets) - 1]:
        assert {t.label for t in phase.keep} == kept  # no ball held
    ((_, rep),) = run(problem, start, 0.01, schedule=schedule, plans=[plan])
    assert rep.satisfied and rep.robustness > 0
    assert rep.qp.failures == 0  # about 100 fallback steps at the switches with the balls held


def test_visits_in_one_window_are_split_by_the_legs_times_when_given():
    # from the origin: A is 1 away, B 9 beyond A's centre; by length the first visit gets 1/10 of the
    # window, by the time from rest to rest at a = 1 (2 sqrt(d): 2 s and 6 s) it gets 2/8
    from stlqp.logic.stl import as_formula
    from stlqp.logic.stl_formula import Eventually, Interval, conjuncts
    from stlqp.logic.visits import order_visits

    sets = {"A": Ball([2.0, 0.0], 1.0), "B": Ball([12.0, 0.0], 1.0)}
    formula = "F[0,10] A & F[0,10] B"

    def first_instant(**kw) -> float:
        (best, *_) = order_visits(as_formula(formula), sets, initial_states=[(0.0, 0.0)], **kw)
        windows = {c.child.name: c.interval for c in conjuncts(best.formula) if isinstance(c, Eventually)}
        assert windows["B"] == Interval(windows["A"].end, 10.0)
        return windows["A"].end

    assert first_instant() == pytest.approx(1.0)
    assert first_instant(leg_time=lambda d: rest_to_rest_time(d, 1.0)) == pytest.approx(2.5)
