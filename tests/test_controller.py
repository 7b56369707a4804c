"""The controller: statuses, slack, fallback, no NaN, and closed-loop guarantees."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.control.controller import Controller
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import KeepTask, Phase, ReachTask, reach_and_stay
from stlqp.models.dynamics import paper_scenario1, single_integrator
from stlqp.sets.base import Complement
from stlqp.sets.smooth import Ball, Ellipse, Halfspace
from stlqp.sim.simulate import simulate

BOX5 = InputPolytope.box([-5, -5], [5, 5])


def test_unconstrained_pt_clf_row_closed_form():
    # single integrator, one reach row, no limits: the QP is a projection with the
    # closed form v = -(rate) * grad / |grad|^2 with rate = a1 h^g1 + a2 h^g2 (grad unit)
    system = single_integrator(2)
    target = Ball([0.0, 0.0], 1.0)
    c = Controller(system, reach_and_stay(target, 4.0))
    x = np.array([3.0, 4.0])
    u, info = c.step(0.0, x)
    g = c.plan(0).gains[0]
    h = 4.0
    rate = g.a1 * h**g.gamma1 + g.a2 * h**g.gamma2
    np.testing.assert_allclose(u, -rate * x / 5.0, rtol=1e-9)
    assert info.status == "optimal"
    assert info.active.tolist() == [True]


def test_slack_under_input_limits_is_reported_with_its_bound():
    # ISSUE 2: a ball 5.7 away with a 3 s deadline asks for a rate near 35 where ~7 is available
    system = single_integrator(2)
    target = Ball([6.7, 0.0], 1.0)
    c = Controller(system, reach_and_stay(target, 3.0), BOX5)
    u, info = c.step(0.0, np.zeros(2))
    assert info.status == "relaxed"
    assert info.slack[0] > 0
    assert info.settling_bounds[0] > 3.0
    # all effort goes toward the target: u saturates the box along +x
    np.testing.assert_allclose(u, [5.0, 0.0], atol=1e-6)
    # strict mode refuses and reports the row that conflicted
    strict = Controller(system, reach_and_stay(target, 3.0), BOX5, ControllerOptions(strict=True))
    u, info = strict.step(0.0, np.zeros(2))
    assert info.status == "fallback"
    assert info.conflicting == ("target",)
    assert BOX5.contains(u)
    np.testing.assert_allclose(u, [5.0, 0.0], atol=1e-5)


def test_conflicting_keep_rows_fall_back_and_name_the_conflict():
    system = single_integrator(2)
    # two half-spaces: x <= -1 and x >= 1, state at 0: both CBF rows can't hold
    phase = Phase(0.0, 10.0, (KeepTask(Halfspace([1, 0], -1), "left"), KeepTask(Halfspace([-1, 0], -1), "right")), ())
    c = Controller(system, [phase], BOX5)
    u, info = c.step(0.0, np.zeros(2))
    assert info.status == "fallback"
    assert set(info.conflicting) <= {"left", "right"} and info.conflicting
    assert np.all(np.isfinite(u)) and BOX5.contains(u)


@settings(max_examples=300, deadline=None)
@given(
    x=st.lists(st.floats(-1e3, 1e3), min_size=2, max_size=2),
    t=st.floats(-1.0, 30.0),
    formulation=st.sampled_from(["sound", "paper"]),
    strict=st.booleans(),
)
def test_never_nan(x, t, formulation, strict):
    system = single_integrator(2)
    phases = [
        Phase(
            0.0, 5.0, (KeepTask(Complement(Ball([0, 0], 1.0)), "obstacle"),), (ReachTask(Ball([3, 3], 1), 5.0, "A"),)
        ),
        Phase(5.0, 10.0, (KeepTask(Ball([3, 3], 1), "A"),), (ReachTask(Ball([0, 0], 0.5), 10.0, "centre"),)),
    ]
    c = Controller(system, phases, BOX5, ControllerOptions(formulation=formulation, strict=strict))
    for point in (np.array(x), np.array([0.0, 0.0]), np.array([3.0, 3.0])):
        u, info = c.step(t, point)
        assert np.all(np.isfinite(u))
        assert BOX5.contains(u, tol=1e-6)


def test_paper_formulation_cbf_row_is_vacuous_off_the_boundary():
    # with lam free, a keep row with h != 0 never binds (docs/method.md, "The two formulations", 1)
    system = single_integrator(2)
    keep = KeepTask(Halfspace([1.0, 0.0], 0.0), "x<=0")  # state x = -0.5: h = -0.5
    reach = ReachTask(Ball([5.0, 0.0], 1.0), 4.0, "far")
    paper = Controller(system, [Phase(0, 4, (keep,), (reach,))], options=ControllerOptions(formulation="paper"))
    no_keep = Controller(system, [Phase(0, 4, (), (reach,))], options=ControllerOptions(formulation="paper"))
    sound = Controller(system, [Phase(0, 4, (keep,), (reach,))])
    x = np.array([-0.5, 0.0])
    u_paper, _ = paper.step(0.0, x)
    u_free, _ = no_keep.step(0.0, x)
    u_sound, _ = sound.step(0.0, x)
    np.testing.assert_allclose(u_paper, u_free, atol=1e-9)
    assert u_paper[0] > 1.0  # races toward the far target, across the keep boundary
    assert u_sound[0] <= 0.5 + 1e-9  # sound CBF: dh/dt <= -lam h = 0.5


def test_phase_selection():
    system = single_integrator(2)
    phases = [
        Phase(0.0, 5.0, (), (ReachTask(Ball([3, 3], 1), 5.0, "A"),)),
        Phase(5.0, 15.0, (), (ReachTask(Ball([-3, 3], 1), 15.0, "B"),)),
    ]
    c = Controller(system, phases)
    assert [c.phase_index(t) for t in (-1.0, 0.0, 4.999, 5.0, 14.9, 15.0, 20.0, 2.0)] == [0, 0, 0, 1, 1, -1, -1, 0]
    u, info = c.step(20.0, np.zeros(2))
    assert info.phase == -1 and np.all(u == 0)


def test_bad_construction():
    system = single_integrator(2)
    with pytest.raises(ValueError, match="dimension"):
        Controller(system, reach_and_stay(Ball([0, 0, 0], 1), 2.0))
    with pytest.raises(ValueError, match="inputs"):
        Controller(system, reach_and_stay(Ball([0, 0], 1), 2.0), InputPolytope.box([-1], [1]))
    with pytest.raises(ValueError, match="empty"):
        InputPolytope(np.array([[1.0], [-1.0]]), np.array([-1.0, -1.0]))
    with pytest.raises(ValueError, match="deadline"):
        Phase(2.0, 5.0, (), (ReachTask(Ball([0, 0], 1), 1.0, "late"),))
    with pytest.raises(ValueError, match="overlap"):
        Controller(system, [Phase(0, 5), Phase(4, 6)])
    with pytest.raises(ValueError, match="formulation"):
        ControllerOptions(formulation="fast")
    with pytest.raises(ValueError, match="cbf_gain"):
        ControllerOptions(cbf_gain=0.0)


@settings(max_examples=25, deadline=None)
@given(
    start=st.tuples(st.floats(-8, 8), st.floats(-8, 8)),
    centre=st.tuples(st.floats(-4, 4), st.floats(-4, 4)),
    radius=st.floats(0.5, 2.0),
    deadline=st.floats(1.0, 6.0),
)
def test_single_integrator_reaches_by_deadline_and_stays(start, centre, radius, deadline):
    # without input limits the PT-CLF row is always feasible: the theorem applies
    system = single_integrator(2)
    target = Ball(centre, radius)
    c = Controller(system, reach_and_stay(target.tightened(0.05), deadline))
    traj = simulate(c, system, start, deadline + 1.0, dt=1e-3)
    h = target.value(traj.x)
    after = traj.t >= deadline
    assert np.all(h[after] <= 0.0)
    assert traj.qp_stats().failures == 0


def test_scenario1_sound_reaches_and_stays_safe():
    system = paper_scenario1()
    s1, s2 = Ball([0, 0], 1.0), Ellipse([0, 0], [9, 0.9])
    c = Controller(system, reach_and_stay(s1.tightened(0.05), 10.0, safe=s2))
    for x0 in [(-8.5, 0.1), (3.0, -0.8)]:
        traj = simulate(c, system, x0, 11.0, dt=1e-3)
        assert s2.value(traj.x).max() < 0.0
        assert np.all(s1.value(traj.x[traj.t >= 10.0]) < 0.0)


def test_float_model_path_equals_numpy_path():
    """A model's fg_list (plain floats, the hot path) gives the same rows as its NumPy f and g."""
    import dataclasses

    system = paper_scenario1()
    numpy_only = dataclasses.replace(system, fg_list=None)
    phases = reach_and_stay(Ball([0, 0], 0.95), 10.0, safe=Ellipse([0, 0], [9, 0.9]))
    fast, slow = Controller(system, phases), Controller(numpy_only, phases)
    rng = np.random.default_rng(4)
    for x in rng.uniform([-8.5, -0.85], [8.5, 0.85], (300, 2)):
        for a, b in zip(fast.rows(0, x), slow.rows(0, x)):
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(fast(0.0, x), slow(0.0, x), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="fg_list"):
        dataclasses.replace(system, fg_list=lambda x: ([0.0, 0.0], [[1.0], [1.0]]))


def test_fallback_never_trades_safety_for_progress():
    """Strict mode, far target: the least-violation input keeps the CBF row (review finding)."""
    system = single_integrator(2)
    box = InputPolytope.box([-1, -1], [1, 1])
    safe = Halfspace([0.2, 1.0], 0.0)
    phases = [Phase(0.0, 1.0, (KeepTask(safe, "safe"),), (ReachTask(Ball([-10.0, 1.0], 0.5), 1.0, "T"),))]
    c = Controller(system, phases, box, ControllerOptions(strict=True))
    u, info = c.step(0.0, np.zeros(2))
    assert info.status == "fallback" and info.conflicting == ("T",)
    assert safe.gradient(np.zeros(2)) @ u <= 1e-9  # dh/dt <= -lam h = 0 on the boundary
    assert info.active.tolist()[0] in (True, False) and info.multipliers.shape == (2,)
    traj = simulate(c, system, [0.0, 0.0], 0.5, dt=1e-2)
    assert safe.value(traj.x).max() <= 1e-9


def test_keep_rows_beyond_the_input_limits_are_not_traded_for_progress():
    """Stage 2 of the fallback: the keep row cannot be met in the box, a target pulls the other way.

    Keep ``x <= -1`` from ``x = 0`` asks ``u_x <= -cbf_gain * h = -1`` with ``|u_x| <= 0.5``; the
    target at ``x = 10`` asks ``u_x > 0``. The least violation of the keep row alone is at
    ``u_x = -0.5``; with the reach row in the same stage, their violations summed are flat in
    ``u_x`` and the input drifted toward the target (the keep violation traded for progress).
    """
    system = single_integrator(2)
    box = InputPolytope.box([-0.5, -0.5], [0.5, 0.5])
    keep = KeepTask(Halfspace([1.0, 0.0], -1.0), "left")
    phases = [Phase(0.0, 5.0, (keep,), (ReachTask(Ball([10.0, 0.0], 0.5), 5.0, "T"),))]
    for strict in (False, True):
        c = Controller(system, phases, box, ControllerOptions(strict=strict))
        u, info = c.step(0.0, np.zeros(2))
        assert info.status == "fallback" and "left" in info.conflicting
        np.testing.assert_allclose(u, [-0.5, 0.0], atol=1e-6)


def test_nan_inputs_raise():
    system = single_integrator(2)
    c = Controller(system, reach_and_stay(Ball([3.0, 0.0], 1.0), 2.0))
    with pytest.raises(FloatingPointError):
        c.step(float("nan"), np.zeros(2))
    with pytest.raises(FloatingPointError):
        c.step(0.0, np.array([np.nan, 0.0]))


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_a_fallback_input_just_outside_the_limits_is_moved_into_them(seed):
    # the solver's tolerance can leave the least-violation input ~1e-9 beyond a corner of U
    # (tests/test_qp_cvxpy.py, instance 688 of its seed); the controller returns an admissible input
    rng = np.random.default_rng(seed)
    phase = Phase(0.0, 5.0, keep=(KeepTask(Ball([0.0, 0.0], 3.0), "arena"),))
    box = InputPolytope.box(-rng.uniform(0.5, 2.0, size=2), rng.uniform(0.5, 2.0, size=2))
    triangle = InputPolytope(np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]]), np.array([1.0, 1.0, 1.0]))
    for limits in (box, triangle):
        controller = Controller(single_integrator(2), [phase], limits)
        inner = controller._min_norm_input
        if limits is box:  # a corner: per input its upper (rows 0, 1) or its lower bound (rows 2, 3)
            corner = np.where(rng.random(2) < 0.5, limits.b[:2], -limits.b[2:])
        else:  # the vertex of the rows u_x >= -1 and u_x + u_y <= 1
            corner = np.linalg.solve(limits.A[[0, 2]], limits.b[[0, 2]])
        outside = corner + rng.uniform(1e-10, 1e-8, size=2) * np.sign(corner - inner + 1e-300)
        u = controller._admissible(outside, inner)
        assert np.all(limits.A @ u <= limits.b), (limits, outside, u)
        assert np.abs(u - outside).max() <= 1e-7
        inside = inner + 0.5 * (corner - inner)
        assert np.array_equal(controller._admissible(inside, inner), inside)  # admissible inputs stay


def test_controllers_of_one_model_share_the_rows_relative_degrees(monkeypatch):
    # Controller(orders=other.row_orders): check_rows runs once per set for every controller of the model
    import stlqp.control.controller as module

    calls: list[int] = []
    real = module.check_rows

    def counting(labels, sets, system, *args):
        calls.append(len(sets))
        return real(labels, sets, system, *args)

    monkeypatch.setattr(module, "check_rows", counting)
    system = single_integrator(2)
    keep = tuple(KeepTask(Complement(Ball([3.0 * k, 5.0], 0.5)), f"free{k}") for k in range(4))
    phases = [Phase(0.0, 10.0, keep, (ReachTask(Ball([6.0, 0.0], 1.0), 8.0, "goal"),))]
    first = Controller(system, phases)
    assert sum(calls) == 5
    second = Controller(system, phases[:1], orders=first.row_orders)
    assert sum(calls) == 5 and second.row_orders is first.row_orders  # nothing sampled again
    later = [Phase(0.0, 10.0, keep, (ReachTask(Ball([-6.0, 0.0], 1.0), 8.0, "other"),))]
    Controller(system, later, orders=first.row_orders)
    assert sum(calls) == 6  # the new goal only
    np.testing.assert_array_equal(first.step(0.0, np.zeros(2))[0], second.step(0.0, np.zeros(2))[0])
    with pytest.raises(ValueError, match="another model"):
        Controller(single_integrator(2), phases, orders=first.row_orders)


def _drifting_plane():
    """x' = (2, 0) + u: a constant drift to +x that the input box |u_i| <= 1 cannot cancel."""
    from stlqp.models.dynamics import ControlAffine

    return ControlAffine(
        lambda x: np.broadcast_to(np.array([2.0, 0.0]), np.shape(x)).copy(),
        lambda x: np.broadcast_to(np.eye(2), np.shape(x)[:-1] + (2, 2)).copy(),
        2,
        2,
        vectorized=True,
    )


def test_the_fallback_does_not_trade_a_set_the_state_is_in_for_one_it_has_not_reached():
    """Kept: the half-plane x <= 0 (the state inside, at x = -0.01) and a disc around (5, 0) (the state outside,
    as a keep asked at a phase switch). The drift makes the half-plane's row infeasible (u_x <= -1.99), so the
    fallback runs. Relaxing both rows alike balanced their violations (the disc pulling to +x); the half-plane's
    row relaxed alone, the disc's left out, gives the input that leaves the half-plane slowest, u_x = -1."""
    phase = Phase(0.0, 5.0, (KeepTask(Halfspace([1.0, 0.0], 0.0), "half"), KeepTask(Ball([5.0, 0.0], 1.0), "disc")), ())
    controller = Controller(_drifting_plane(), [phase], InputPolytope.box([-1, -1], [1, 1]))
    u, info = controller.step(0.0, np.array([-0.01, 0.0]))
    assert info.status == "fallback" and info.conflicting == ("half",)
    assert u[0] == pytest.approx(-1.0, abs=1e-9)
    # the state in every kept set: the last stage relaxes them all, as before
    both = Phase(0.0, 5.0, (KeepTask(Halfspace([1.0, 0.0], 0.0), "half"), KeepTask(Ball([0.0, 0.0], 3.0), "big")), ())
    u, info = Controller(_drifting_plane(), [both], InputPolytope.box([-1, -1], [1, 1])).step(
        0.0, np.array([-0.01, 0.0])
    )
    assert info.status == "fallback" and u[0] == pytest.approx(-1.0, abs=1e-9)
