"""Verification on exact sets: hand-built signals with known answers, and closed-loop runs."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.control.controller import Controller
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.runs import Trajectory
from stlqp.logic.schedule import build_schedule
from stlqp.logic.verify import first_entry_time, verify_run, verify_signal
from stlqp.models.dynamics import paper_scenario1, single_integrator
from stlqp.sets.smooth import Ball, Ellipse
from stlqp.sim.simulate import simulate

OPT = ControllerOptions()


def hand_trajectory(t, x, u=None):
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    u = np.zeros((t.shape[0], 2)) if u is None else np.asarray(u, dtype=float)
    return Trajectory(t, x, u, t[:-1].copy(), (), float(t[1] - t[0]), 0.0)


def line(offset, dt=1e-3, t_end=10.0):
    """x(t) = (-5 + t, offset): passes the origin's ball at height ``offset``."""
    t = np.arange(int(round(t_end / dt)) + 1) * dt
    return t, np.stack([-5.0 + t, np.full_like(t, offset)], axis=1)


# ----------------------------------------------------------------- known answers


def test_straight_line_through_a_ball_closed_forms():
    # h = sqrt((t - 5)^2 + 1) - 2: enters at t = 5 - sqrt(3), deepest -h = 1 at t = 5
    B = Ball([0.0, 0.0], 2.0)
    t, x = line(1.0)
    traj = hand_trajectory(t, x)
    sets = {"B": B}
    formula = "F[0,10] B & G[0,10] B & F[0,2] B"
    schedule = build_schedule("F[0,10] B & F[4,9] B", sets, OPT)
    r = verify_run(formula, sets, traj, schedule=schedule)
    by_text = {c.text: c.robustness for c in r.conjuncts}
    assert by_text["F[0,10] B"] == pytest.approx(1.0, abs=1e-12)
    # G: the worst point is an end of the line, distance sqrt(25 + 1)
    assert by_text["G[0,10] B"] == pytest.approx(2.0 - math.sqrt(26.0), abs=1e-12)
    # F[0,2]: closest at t = 2, distance sqrt(9 + 1)
    assert by_text["F[0,2] B"] == pytest.approx(2.0 - math.sqrt(10.0), abs=1e-12)
    assert r.robustness == pytest.approx(2.0 - math.sqrt(26.0), abs=1e-12)
    assert not r.satisfied
    assert [c.satisfied for c in r.conjuncts] == [True, False, False]
    # reach times from the schedule's windows: [0, 10) and [4, 9)
    assert r.reach_times["B by 10"] == pytest.approx(5.0 - math.sqrt(3.0), abs=1e-3)
    assert r.reach_times["B by 10"] >= 5.0 - math.sqrt(3.0) - 1e-12
    assert r.reach_times["B by 9"] == pytest.approx(4.0, abs=1e-9)  # already inside at 4
    assert r.deadlines == {"B by 10": 10.0, "B by 9": 9.0}
    assert r.late == ()
    assert first_entry_time(B, t, x) == r.reach_times["B by 10"]
    assert first_entry_time(B, t, x, after=8.0) == math.inf


def test_windowed_robustness_matches_direct_min_max():
    B = Ball([0.5, 0.0], 2.0)
    t, x = line(0.7, dt=0.01)
    rho = 2.0 - np.hypot(x[:, 0] - 0.5, x[:, 1])
    for a, b in [(0, 10), (1, 3), (2.5, 7.25), (6, 6), (0, 0.5)]:
        mask = (t >= a - 1e-9) & (t <= b + 1e-9)
        rF, _ = verify_signal(f"F[{a},{b}] B", {"B": B}, t, x)
        rG, _ = verify_signal(f"G[{a},{b}] B", {"B": B}, t, x)
        assert rF == pytest.approx(rho[mask].max(), abs=1e-12)
        assert rG == pytest.approx(rho[mask].min(), abs=1e-12)


def test_touching_the_boundary_is_not_satisfied():
    # x(t) = (-5 + t, 2) touches the ball of radius 2 at t = 5: robustness exactly 0
    t = np.linspace(0.0, 10.0, 101)
    x = np.stack([-5.0 + t, np.full_like(t, 2.0)], axis=1)
    r = verify_run("F[0,10] B", {"B": Ball([0.0, 0.0], 2.0)}, hand_trajectory(t, x))
    assert r.robustness == 0.0
    assert not r.satisfied and not r.conjuncts[0].satisfied


def test_integration_substeps_are_seen():
    # constant u = (1, 0) from (-5, 1): the run of simulate, 4 substeps per 0.1 s period
    system = single_integrator(2)
    traj = simulate(lambda t, x: np.array([1.0, 0.0]), system, [-5.0, 1.0], 10.0, dt=0.1)
    assert traj.t.shape[0] == 401
    rho, _ = verify_signal("F[0,10] B", {"B": Ball([0.0, 0.0], 2.0)}, traj.t, traj.x)
    assert rho == pytest.approx(1.0, abs=1e-9)
    r = verify_run(
        "F[0,10] B",
        {"B": Ball([0.0, 0.0], 2.0)},
        traj,
        schedule=build_schedule("F[0,10] B", {"B": Ball([0.0, 0.0], 2.0)}, OPT),
    )
    # entry at 5 - sqrt(3) = 3.268, first sample after it on the 0.025 grid: 3.275
    assert r.reach_times["B by 10"] == pytest.approx(3.275, abs=1e-9)
    assert r.qp.solves == 0  # a plain callable has no solver statistics


def test_inputs_and_limits():
    t = np.array([0.0, 1.0, 2.0])
    x = np.zeros((3, 2))
    u = np.array([[0.5, 0.5], [1.5, -0.2], [-0.3, -1.2]])
    traj = hand_trajectory(t, x, u)
    box = InputPolytope.box([-1, -1], [1, 1])
    r = verify_run("G[0,2] B", {"B": Ball([0, 0], 1.0)}, traj, box)
    assert r.max_input == pytest.approx(1.5)
    assert r.max_input_norm == pytest.approx(math.hypot(1.5, 0.2))
    assert r.input_violation == pytest.approx(0.5)
    assert verify_run("G[0,2] B", {"B": Ball([0, 0], 1.0)}, traj).input_violation == 0.0
    assert r.satisfied and r.robustness == pytest.approx(1.0)


def test_report_dict_is_json_safe_and_has_the_contract_keys():
    t, x = line(5.0, dt=0.1)  # never enters the ball: reach time inf, robustness negative
    sets = {"B": Ball([0.0, 0.0], 2.0), "Ss": Ball([0.0, 0.0], 100.0)}
    formula = "G[0,inf) Ss & F[0,10] B"
    r = verify_run(formula, sets, hand_trajectory(t, x), schedule=build_schedule(formula, sets, OPT))
    assert r.reach_times == {"B by 10": math.inf}
    assert r.late == ("B by 10",)
    assert r.horizon == pytest.approx(10.0) and not r.complete
    d = r.to_dict()
    text = json.dumps(d, allow_nan=False)
    for key in ("x0", "satisfied", "robustness", "conjuncts", "reach_times", "max_input", "input_violation", "qp"):
        assert key in d
    for key in ("solves", "failures", "median_us", "max_slack"):
        assert key in d["qp"]
    assert d["reach_times"] == {"B by 10": "inf"}
    assert d["conjuncts"][1]["robustness"] == pytest.approx(2.0 - 5.0)
    assert json.loads(text)["satisfied"] is False
    # a formula with finite horizon covered by the run is complete
    assert verify_run("F[0,10] B", sets, hand_trajectory(t, x)).complete


def test_unknown_set_in_the_formula():
    t, x = line(0.0, dt=0.5)
    with pytest.raises(ValueError, match="unknown set 'C' in the formula; known sets: B"):
        verify_run("F[0,1] C", {"B": Ball([0, 0], 1.0)}, hand_trajectory(t, x))


# ----------------------------------------------------------------- closed loop


def test_scenario2_end_to_end():
    # paper Sec. V, scenario 2: reach S1 by 5, hold it on [5, 15], reach S2 by 15, |u_i| <= 7
    sets = {"S1": Ball([10.0, 5.0], 10.0), "S2": Ball([10.0, 0.0], 5.0)}
    formula = "F[5,15] S2 & G[5,15] S1"
    box = InputPolytope.box([-7.0, -7.0], [7.0, 7.0])
    system = single_integrator(2)
    schedule = build_schedule(formula, sets, OPT)
    controller = Controller(system, schedule.phases, box, OPT)
    angles = np.radians(np.arange(0, 360, 45) + 10.0)
    starts = [np.array([10.0, 5.0]) + 18.0 * np.array([np.cos(a), np.sin(a)]) for a in angles]
    for x0 in starts:
        assert sets["S1"].value(x0) > 0  # outside S1
        traj = simulate(controller, system, x0, 15.0, dt=1e-2)
        r = verify_run(formula, sets, traj, box, schedule)
        assert r.satisfied, (x0, r.conjuncts)
        assert r.robustness > 0.02
        assert all(c.robustness > 0 for c in r.conjuncts)
        assert set(r.reach_times) == {"S1 by 5", "S2 by 15"}
        for key, when in r.reach_times.items():
            assert when <= r.deadlines[key], (x0, key, when)
        assert r.max_input <= 7.0 + 1e-9
        assert r.input_violation <= 1e-9
        assert r.qp.failures == 0 and r.qp.solves == 1500


SCENARIO1_STARTS = [(-8.5, 0.1), (8.5, -0.1), (3.0, -0.8)]


def scenario1_reports(formulation):
    sets = {"S1": Ball([0.0, 0.0], 1.0), "S2": Ellipse([0.0, 0.0], [9.0, 0.9])}
    formula = "G[0,inf) S2 & G[10,inf) S1"
    options = ControllerOptions(formulation=formulation)
    schedule = build_schedule(formula, sets, options, initial_states=SCENARIO1_STARTS)
    system = paper_scenario1()
    controller = Controller(system, schedule.phases, None, options)
    out = []
    for x0 in SCENARIO1_STARTS:
        traj = simulate(controller, system, x0, 12.0, dt=0.01)
        out.append(verify_run(formula, sets, traj, None, schedule))
    return out


def test_scenario1_sound_formulation_satisfies_the_formula():
    for r in scenario1_reports("sound"):
        assert r.satisfied, (r.x0, r.conjuncts)
        assert r.reach_times["S1 by 10"] <= 10.0
        assert r.horizon == pytest.approx(12.0) and not r.complete


def test_scenario1_paper_formulation_leaves_the_ellipse():
    # free CBF gains make the safety rows vacuous under sampling (docs/method.md, "The two formulations", 1)
    reports = scenario1_reports("paper")
    s2 = [next(c for c in r.conjuncts if c.text == "G[0,inf) S2") for r in reports]
    assert any(c.robustness < 0 for c in s2), [c.robustness for c in s2]
    assert not all(r.satisfied for r in reports)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    count=st.integers(2, 30),
    samples=st.integers(1, 300),
    window=st.sampled_from(["[0,5]", "[0,1.5]", "(0.5,2]", "[1,1]", "[9,10]"]),
)
def test_the_conjuncts_of_one_predicate_are_their_general_robustness(seed, count, samples, window):
    """verify_signal finds G[a,b] P and F[a,b] P at t_0 from the extremes over their window: the numbers
    (formula and every conjunct) are those of the robustness signals, with other conjuncts in between,
    empty windows, and a signal that touches zero (which takes the general path)."""
    import stlqp.logic.verify as V
    from stlqp.sets.base import Complement

    rng = np.random.default_rng(seed)
    sets = {}
    conjuncts = []
    for k in range(count):
        ball = Ball(rng.uniform(-4.0, 4.0, size=2), float(rng.uniform(0.2, 1.5)))
        sets[f"s{k}"] = Complement(ball) if k % 2 else ball.tightened(0.05) if k % 3 == 0 else ball
        operator = "G" if k % 4 else "F"
        conjuncts.append(f"{operator}{window} s{k}" if k % 5 != 4 else f"F[0,2] (s{k} | s0)")
    sets["e"] = Ellipse([0.0, 0.0], [2.0, 1.0])
    conjuncts.append(f"G{window} e")
    formula = " & ".join(conjuncts)
    t = np.sort(rng.uniform(0.0, 6.0, size=samples)) if samples > 1 else np.zeros(1)
    t = np.unique(t)
    x = np.cumsum(rng.normal(size=(t.size, 2)) * 0.3, axis=0)
    if rng.random() < 0.2:  # a sample on a boundary: a robustness of exactly 0
        b = sets["s0"]
        x[0] = b.center + np.array([b.radius, 0.0]) if isinstance(b, Ball) else x[0]
    fast = verify_signal(formula, sets, t, x)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(V, "_simple_conjuncts", lambda *args: None)
        general = verify_signal(formula, sets, t, x)
    assert fast == general
    assert [math.copysign(1.0, c.robustness) for c in fast[1]] == [math.copysign(1.0, c.robustness) for c in general[1]]
