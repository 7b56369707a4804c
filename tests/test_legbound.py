"""Leg-time bounds of relative degree 2 (stlqp.control.legbound, stlqp.plan.rd2chain).

A double integrator ``p' = v, v' = u`` with ``|u_i| <= a`` and a kept speed set, reaching a ball through
the predicted set's PT-CLF row: the certified bound of ``leg_bound`` must never be exceeded by the
simulated closed loop (hypothesis, from random starts, with and without an obstacle beside the way);
``excess_time`` must lie between the rate-limited time and that time plus the gains' settling bound;
and a chain of balls around an obstacle is certified in time with ``bridging = "auto"`` (before, a
double integrator's chains were refused there), its runs meet every deadline, and ``report.json``
and ``stlqp check`` say so.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from stlqp.cli import main
from stlqp.control.controller import Controller
from stlqp.control.fixedtime import gains_for_deadline
from stlqp.control.legbound import excess_time, leg_bound
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Complement
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.nonsmooth import Box
from stlqp.sets.smooth import Ball
from stlqp.sets.smoothing import smooth_inner
from stlqp.sim.simulate import simulate


def _di() -> ControlAffine:
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    B = np.zeros((4, 2))
    B[2, 0] = B[3, 1] = 1.0
    return ControlAffine(lambda x: A @ x, lambda x: B, 4, 2, linear=(A, B))


def _leg(accel: float, speed: float, goal: Ball, obstacle: Ball | None, window: float) -> Controller:
    kept = smooth_inner(OnCoordinates(Box([-speed, -speed], [speed, speed]), (2, 3), 4)).smooth
    keep = [KeepTask(kept.tightened(0.025), "speed")]
    if obstacle is not None:
        keep.append(KeepTask(OnCoordinates(Complement(obstacle), (0, 1), 4).tightened(0.025), "free"))
    target = OnCoordinates(goal, (0, 1), 4).tightened(0.05)
    phase = Phase(0.0, window, tuple(keep), (ReachTask(target, window, "goal"),))
    return Controller(_di(), [phase], InputPolytope.box([-accel, -accel], [accel, accel]), ControllerOptions())


def _first(times: np.ndarray, hit: np.ndarray) -> float:
    return float(times[np.argmax(hit)]) if np.any(hit) else math.inf


@settings(max_examples=12, deadline=None)
@given(
    distance=st.floats(1.0, 6.0),
    angle=st.floats(-math.pi, math.pi),
    heading=st.floats(-math.pi, math.pi),
    fraction=st.floats(0.0, 0.95),
    accel=st.sampled_from([1.5, 2.0, 3.0]),
    obstacle=st.booleans(),
)
def test_the_simulated_leg_never_takes_longer_than_its_certified_bound(
    distance, angle, heading, fraction, accel, obstacle
):
    speed = 1.0
    goal = Ball([0.0, 0.0], 0.6)
    p0 = (goal.radius + distance) * np.array([math.cos(angle), math.sin(angle)])
    v0 = fraction * speed * np.array([math.cos(heading), math.sin(heading)])
    v0 = np.clip(v0, -0.9 * speed, 0.9 * speed)
    rock = None
    if obstacle:  # a large disc beside the straight way (its far side out of the leg's reach)
        side = np.array([-math.sin(angle), math.cos(angle)])
        rock = Ball(0.5 * p0 + (8.0 + 1.5) * side, 8.0)
        assume(float(rock.value(p0)) > 0.5)
    window = 30.0
    controller = _leg(accel, speed, goal, rock, window)
    x0 = np.concatenate([p0, v0])
    predicted = controller.plan(0).sets[-1]
    excess = float(predicted.value(x0))
    assume(excess > 0.0)
    bound = leg_bound(controller, 0, excess, last=True)
    assert bound.certified or rock is not None, bound.reason
    assume(bound.certified)
    assert bound.rate > 0.0 and bound.time >= excess / (accel - speed)  # no faster than the comparison speed
    dt = 0.01
    tr = simulate(controller, _di(), x0, min(window, bound.time + 1.0), dt)
    reached = _first(tr.t, np.asarray(predicted.value(tr.x)) <= 0.0)
    inside = _first(tr.t, np.asarray(controller.plan(0).phase.reach[0].target.value(tr.x)) <= 0.0)
    assert reached <= bound.time - bound.tail + dt, (reached, bound)
    assert inside <= bound.time + dt, (inside, bound)
    assert not any(s.status == "fallback" for s in tr.steps)


@pytest.mark.parametrize("excess, rate", [(0.5, 0.3), (4.0, 0.95), (12.0, 2.0)])
def test_excess_time_lies_between_the_rate_limited_time_and_that_plus_the_settling_bound(excess, rate):
    gains = gains_for_deadline(5.0, 5.0, "tight")
    t = excess_time(excess, rate, gains, 0.0)
    assert excess / rate <= t <= excess / rate + gains.settling_bound
    assert excess_time(excess, rate, gains, 1e-3) >= t  # the slack's cost term only slows it
    assert excess_time(0.0, rate, gains, 0.0) == 0.0
    assert math.isinf(excess_time(excess, rate, gains, 2.0 * rate / excess))  # kappa e outgrows the rate


def test_a_faster_gain_than_the_speed_row_or_too_little_acceleration_is_refused():
    goal = Ball([0.0, 0.0], 0.6)
    slow = _leg(0.9, 1.0, goal, None, 10.0)  # a_i <= lam1 |v_i|: the comparison input cannot turn
    assert not leg_bound(slow, 0, 3.0).certified
    assert "cannot turn" in leg_bound(slow, 0, 3.0).reason


HILL = """
name = "a double integrator over a low hill"
[system]
state = ["px", "py", "vx", "vy"]
input = ["ax", "ay"]
f = ["vx", "vy", "0", "0"]
g = [["0", "0"], ["0", "0"], ["1", "0"], ["0", "1"]]
[input_limits]
box = [[-2, 2], [-2, 2]]
[sets.goal]
ball = { center = [6, 0.55], radius = 0.6 }
on = ["px", "py"]
[sets.hill]
ball = { center = [0, -19.5], radius = 20 }
on = ["px", "py"]
[sets.free]
outside = "hill"
[sets.slow]
ball = { center = [0, 0], radius = 1.0 }
on = ["vx", "vy"]
[spec]
formula = "G[0,inf) free & G[0,inf) slow & F[0,25] goal & G[25,27] goal"
[controller]
dt = 0.01
margin = 0.1
[simulation]
t_final = 27.0
x0 = [[-6, 0.55, 0, 0], [-5, 0.3, 0, 0]]
"""


def test_a_double_integrators_chain_is_certified_in_time_and_meets_its_deadlines(tmp_path, capsys):
    spec = tmp_path / "hill.toml"
    spec.write_text(HILL)
    assert main(["check", str(spec)]) == 0
    out = capsys.readouterr().out
    assert out.count("certified in time: each leg's bound of relative degree 2") == 2
    assert main(["run", str(spec), "--out", str(tmp_path / "out")]) == 0
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    for run in report["runs"]:
        assert run["satisfied"]
        (bridge,) = run["bridges"]
        assert bridge["certified"] and bridge["relative_degree"] == 2 and not bridge["times_estimated"]
        assert sum(bridge["leg_times"]) <= 25.0


def test_the_pond_example_gets_certified_chains_of_small_balls_that_its_runs_follow_in_time():
    """examples/pond_di.toml: with the balls as deep as the free space allows, leg 1 can visit the far side of
    the pond (its region is the ball of radius ``r_1 + e0`` around ``c_1``), where the pond's row stops the
    predicted point, so no chain was certified; capped at the prediction offset ``V / lam1 = 1`` every leg is.
    Each run's predicted point ``p + v / lam1`` enters every ball by its deadline, and the goal is met."""
    from pathlib import Path

    from stlqp.control.legbound import prediction_offset
    from stlqp.io.spec import load_spec
    from stlqp.pipeline import build, plan_runs, run

    problem = load_spec(Path(__file__).resolve().parents[1] / "examples" / "pond_di.toml")
    _, schedule = build(problem)
    keep = [t.region for t in schedule.phases[0].keep]
    cap = prediction_offset(problem.system, keep, problem.options)
    assert cap == pytest.approx(1.0)
    plans = plan_runs(problem, schedule, problem.x0)
    results = run(problem, schedule=schedule, plans=plans)
    lam1 = problem.options.first_gain
    for plan, (traj, report) in zip(plans, results):
        ((_, bridge),) = plan.bridges
        assert bridge.certified_time and bridge.relative_degree == 2 and not bridge.times_estimated
        assert all(b.radius <= cap + 1e-12 for b in bridge.sets[:-1]) and sum(bridge.leg_times) <= 20.0
        assert report.satisfied and report.qp.failures == 0
        predicted = traj.x[:, :2] + traj.x[:, 2:] / lam1
        for ball, deadline in zip(bridge.sets[1:-1], bridge.deadlines[1:-1]):
            inside = np.linalg.norm(predicted - ball.center, axis=1) <= ball.radius
            assert np.any(inside & (traj.t <= deadline)), (report.x0, ball.center, deadline)
