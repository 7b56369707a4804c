"""Per-run prescribed-time guarantees (stlqp.control.guarantees) against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stlqp.control.controller import Controller
from stlqp.control.fixedtime import gains_for_deadline, settling_time_with_slack
from stlqp.control.guarantees import reach_guarantees
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import Phase, ReachTask, reach_and_stay
from stlqp.data.runs import StepInfo
from stlqp.models.dynamics import single_integrator
from stlqp.sets.smooth import Ball
from stlqp.sim.simulate import simulate

OPTIONS = ControllerOptions()


def _info(status: str, slack: float) -> StepInfo:
    arr = np.array([slack])
    return StepInfo(0, status, "optimal", arr, arr, np.zeros(1), (), 0.0)


def test_unrelaxed_rows_keep_the_gains_bound():
    # no input limits: the PT-CLF row is never relaxed, and the tight gains' bound is
    # exactly the time from the phase start to the deadline
    system = single_integrator(2)
    phases = reach_and_stay(Ball([3.0, 0.0], 0.5), 4.0)
    run = simulate(Controller(system, phases), system, [0.0, 0.0], 4.5, dt=1e-2)
    (g,) = reach_guarantees(phases, run.steps, OPTIONS, run.control_times, run.dt)
    assert (g.relaxed_steps, g.fallback_steps, g.max_slack) == (0, 0, 0.0)
    assert g.bound == pytest.approx(4.0, rel=1e-12) and g.holds and g.task == "target by 4"
    assert math.isnan(g.last_relaxed) and g.steps == len(run.steps)


def test_relaxed_rows_get_the_slack_bound_of_lemma_1():
    phases = [Phase(0.0, 5.0, (), (ReachTask(Ball([0, 0], 1.0), 5.0, "A"),))]
    steps = [_info("relaxed", 0.5), _info("relaxed", 0.2), _info("optimal", 0.0), _info("optimal", 0.0)]
    times, dt = np.array([0.0, 0.1, 0.2, 0.3]), 0.1
    (g,) = reach_guarantees(phases, steps, OPTIONS, times, dt)
    gains = gains_for_deadline(5.0, OPTIONS.mu, OPTIONS.gains)
    expected = settling_time_with_slack(gains.a1, gains.a2, OPTIONS.mu, 0.5)
    assert g.max_slack == 0.5 and g.relaxed_steps == 2 and g.bound == pytest.approx(expected, rel=1e-12)
    assert g.last_relaxed == pytest.approx(0.2)
    # the smaller of start + T(0.5) and t_last + T(0) = 0.2 + 5 is after the phase end 5, where the row
    # stops: nothing is guaranteed (it used to report 5.2)
    assert min(expected, 5.2) > phases[0].end
    assert g.guaranteed_by == math.inf and not g.holds
    short = [Phase(0.0, 6.0, (), (ReachTask(Ball([0, 0], 1.0), 5.0, "A"),))]  # the row runs until 6
    (g6,) = reach_guarantees(short, steps, OPTIONS, times, dt)
    gains6 = gains_for_deadline(5.0, OPTIONS.mu, OPTIONS.gains)
    assert g6.guaranteed_by == pytest.approx(min(settling_time_with_slack(gains6.a1, gains6.a2, OPTIONS.mu, 0.5), 5.2))


def test_a_fallback_step_voids_the_bound():
    phases = [Phase(0.0, 5.0, (), (ReachTask(Ball([0, 0], 1.0), 5.0, "A"),))]
    steps = [_info("optimal", 0.0), _info("fallback", 0.0)]
    (g,) = reach_guarantees(phases, steps, OPTIONS, np.array([0.0, 0.1]), 0.1)
    assert g.fallback_steps == 1 and g.bound == math.inf and not g.holds


def test_under_input_limits_the_report_says_the_deadline_was_not_guaranteed():
    # a ball 5.7 away, a 3 s deadline and |u_i| <= 5: slack is needed at first
    system = single_integrator(2)
    phases = reach_and_stay(Ball([6.7, 0.0], 1.0), 3.0)
    c = Controller(system, phases, InputPolytope.box([-5, -5], [5, 5]))
    run = simulate(c, system, [0.0, 0.0], 3.5, dt=1e-2)
    (g,) = reach_guarantees(phases, run.steps, OPTIONS, run.control_times, run.dt)
    assert g.relaxed_steps > 0 and g.max_slack > 0
    claimed = min(g.bound, g.last_relaxed + 3.0)
    assert g.guaranteed_by == (pytest.approx(claimed) if claimed <= phases[0].end else math.inf)
    assert g.to_dict()["holds"] == g.holds
