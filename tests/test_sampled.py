"""Sampled semantics (stlqp.logic.sampled): the instants, the strengthening, the stepping-stone path, the verdict.

The strengthening must imply the formula at the instants ``k T``: a trajectory through the planned
waypoints at the instants satisfies the original formula on its samples (checked with the
verifier's discrete-time semantics, itself checked against rtamt in tests/test_stl.py), while the
same trajectory leaves the stones between the samples (so the continuous reading fails): the two
semantics differ, and the plan serves the sampled one. The path search is checked against closed
forms: waypoint boxes inside their stones, legs within the planned share of the input box, and the
share the gaps need when there is no path.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.cli import EXIT_OK, main
from stlqp.data.runs import Trajectory
from stlqp.io.spec import load_spec
from stlqp.logic.fragment import FragmentError
from stlqp.logic.sampled import SPEED_USE, instants, sample_indices, sampled_strengthening
from stlqp.logic.stl import parse
from stlqp.logic.stl_formula import Always, Eventually, Interval, Or, Predicate
from stlqp.logic.verify import verify_run, verify_signal
from stlqp.sets.nonsmooth import Box

ROOT = Path(__file__).resolve().parent.parent
STONES = ROOT / "examples" / "stlpy_stepping_stones.toml"


def test_instants_respect_the_interval_ends():
    assert instants(Interval(0.5, 2.7), 1.0) == [1.0, 2.0]
    assert instants(Interval(0.0, 2.0), 1.0) == [0.0, 1.0, 2.0]
    assert instants(Interval(0.0, 2.0, left_open=True, right_open=True), 1.0) == [1.0]
    assert instants(Interval(0.2, 0.4), 0.5) == []
    assert instants(Interval(1.0, float("inf")), 0.5, horizon=2.0) == [1.0, 1.5, 2.0]
    with pytest.raises(ValueError, match="horizon"):
        instants(Interval(1.0, float("inf")), 0.5)


def test_sample_indices_pick_the_instants_and_refuse_a_grid_without_them():
    t = np.round(np.arange(0, 301) * 0.01, 12)
    idx = sample_indices(t, 0.5)
    np.testing.assert_allclose(t[idx], [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
    with pytest.raises(ValueError, match="not a sample"):
        sample_indices(np.arange(0, 31) * 0.1, 0.25)


def test_g_and_f_over_sets_are_moved_to_the_instants():
    sets = {"A": Box([0, 0], [1, 1]), "B": Box([2, 0], [3, 1])}
    plan = sampled_strengthening(
        "G[0.5,2.7] A & F[0,3] B",
        sets,
        1.0,
        initial_states=[[0.5, 0.5]],
        input_box=([-1, -1], [1, 1]),
        single_integrator=True,
        margin=0.05,
        horizon=3.0,
    )
    g, f = plan.formula.args
    assert g == Always(Interval(1.0, 2.0), Predicate("A"))
    assert isinstance(f, Or) and [a.interval.start for a in f.args] == [3.0, 2.0, 0.0]
    assert all(isinstance(a, Eventually) and a.interval.start == a.interval.end for a in f.args)
    with pytest.raises(FragmentError, match="no instant"):
        sampled_strengthening(
            "F[0.2,0.4] A",
            sets,
            0.5,
            initial_states=[[0, 0]],
            input_box=None,
            single_integrator=False,
            margin=0.05,
            horizon=1,
        )


def _chain(gaps: list[float], width: float = 1.0) -> dict[str, Box]:
    """Stones of ``width`` along x, consecutive ones ``gaps[k]`` apart."""
    out, x = {}, 0.0
    for k, gap in enumerate([0.0, *gaps]):
        x += gap
        out[f"S{k + 1}"] = Box([x, 0.0], [x + width, width])
        x += width
    return out


def _plan(stones: dict[str, Box], starts, horizon: int, speed: float, period: float = 1.0):
    union = " | ".join(stones)
    last = list(stones)[-1]
    return sampled_strengthening(
        f"G[0,{horizon}] ({union}) & F[0,{horizon}] {last}",
        stones,
        period,
        initial_states=starts,
        input_box=([-speed, -speed], [speed, speed]),
        single_integrator=True,
        margin=0.05,
        horizon=float(horizon),
    )


def _through_waypoints(plan, starts, horizon: int, dt: float = 0.01) -> list[Trajectory]:
    """Straight lines through the waypoint centres at their instants (a continuous trajectory that meets them)."""
    marks = []  # (time, centre) of every F[t,t] W / G[a,b] W of the plan
    for atom in plan.formula.args:
        name = getattr(atom.child, "name", None)
        if name in plan.sets:
            box = plan.sets[name]
            centre = 0.5 * (box.lower + box.upper)
            marks.extend((t, centre) for t in (atom.interval.start, atom.interval.end))
    t = np.round(np.arange(0, int(round(horizon / dt)) + 1) * dt, 12)
    out = []
    for x0 in starts:
        times = [0.0] + [m[0] for m in marks] + [float(horizon)]
        points = [np.asarray(x0, float)] + [m[1] for m in marks] + [marks[-1][1]]
        x = np.column_stack([np.interp(t, times, [p[i] for p in points]) for i in range(2)])
        out.append(Trajectory(t, x, np.zeros((len(t) - 1, 2)), t[:-1].copy(), (), dt, 0.0))
    return out


@settings(max_examples=60, deadline=None)
@given(
    gaps=st.lists(st.floats(0.0, 0.6), min_size=1, max_size=4),
    speed=st.floats(1.5, 3.0),
    start=st.tuples(st.floats(0.2, 0.8), st.floats(0.2, 0.8)),
)
def test_a_stepping_path_is_sound_and_implies_the_formula_at_the_instants(gaps, speed, start):
    stones = _chain(gaps)
    horizon = 3 * len(stones)
    plan = _plan(stones, [start], horizon, speed)
    ways = {n: b for n, b in plan.sets.items()}
    w = float((next(iter(ways.values())).upper - next(iter(ways.values())).lower)[0]) / 2
    assert w > 2 * 0.05
    centres = []
    for atom in plan.formula.args:
        name = getattr(atom.child, "name", None)
        if name not in ways:
            continue
        box = ways[name]
        # inside a stone: the box's corners in one stone
        assert any(np.all(box.lower >= s.lower - 1e-9) and np.all(box.upper <= s.upper + 1e-9) for s in stones.values())
        centres.append((atom.interval.start, atom.interval.end, 0.5 * (box.lower + box.upper)))
    # every leg within SPEED_USE of the input box over its time (to the rounding of the waypoints)
    previous_t, previous_q = 0.0, np.asarray(start, float)
    for a, b, q in centres:
        assert np.all(np.abs(q - previous_q) <= SPEED_USE * speed * (a - previous_t) + 2e-4), (a, q, previous_q)
        previous_t, previous_q = b, q
    # the last stone is visited: some waypoint box lies in it
    last = list(stones.values())[-1]
    assert any(np.all(ways[n].lower >= last.lower - 1e-9) and np.all(ways[n].upper <= last.upper + 1e-9) for n in ways)
    # a trajectory through the waypoints satisfies the ORIGINAL formula at the instants
    formula = parse(f"G[0,{horizon}] ({' | '.join(stones)}) & F[0,{horizon}] {list(stones)[-1]}")
    for traj in _through_waypoints(plan, [start], horizon):
        rep = verify_run(formula, stones, traj, sample_every=1.0)
        assert rep.satisfied and rep.robustness >= w - 1e-6 - 2e-4 or rep.robustness > 0, rep.robustness
        if max(gaps) > 0.05:  # stones apart: the straight way between them leaves the union
            assert rep.continuous_robustness is not None and rep.continuous_robustness < 0


def test_the_sampled_verdict_is_the_verdict_on_the_samples():
    stones = _chain([0.5])
    formula = parse("G[0,2] (S1 | S2) & F[0,2] S2")
    t = np.round(np.arange(0, 201) * 0.01, 12)
    x = np.column_stack([np.interp(t, [0, 1, 2], [0.5, 1.8, 1.8]), np.full_like(t, 0.5)])
    traj = Trajectory(t, x, np.zeros((200, 2)), t[:-1].copy(), (), 0.01, 0.0)
    rep = verify_run(formula, stones, traj, sample_every=1.0)
    at = sample_indices(t, 1.0)
    assert rep.robustness == pytest.approx(verify_signal(formula, stones, t[at], x[at])[0])
    assert rep.satisfied  # on S1 at 0, on S2 at 1 and 2
    assert rep.continuous_robustness == pytest.approx(verify_signal(formula, stones, t, x)[0])
    assert rep.continuous_robustness < 0  # in the gap (1, 1.5) at some t in (0, 1)
    assert rep.to_dict()["sample_every"] == 1.0 and "robustness_continuous" in rep.to_dict()
    assert "sample_every" not in verify_run(formula, stones, traj).to_dict()


@pytest.mark.parametrize("gap", [0.3, 0.45])
def test_no_path_says_the_share_of_the_input_box_the_gap_needs(gap):
    # from (0.5, 0.5) on S1 to S2 (gap away) by t = 1: a waypoint 2 margin deep in S2 is at
    # x >= 1 + gap + w, so the leg needs (0.5 + gap + w) of the unit input box over one second
    stones = _chain([gap])
    w = 2 * 0.05
    with pytest.raises(FragmentError) as err:
        _plan(stones, [[0.5, 0.5]], 1, 1.0)
    need = float(re.search(r"the gaps need ([0-9.]+) of it", str(err.value)).group(1))
    assert need == pytest.approx(0.5 + gap + w, rel=2e-3)


def test_several_starts_share_one_path_reached_from_each():
    stones = _chain([0.3, 0.3])
    starts = [[0.3, 0.3], [0.7, 0.7], [0.5, 0.2]]
    plan = _plan(stones, starts, 6, 2.0)
    first = next(a for a in plan.formula.args if getattr(a.child, "name", "") in plan.sets)
    box = plan.sets[first.child.name]
    q = 0.5 * (box.lower + box.upper)
    for x0 in starts:
        assert np.all(np.abs(q - np.asarray(x0)) <= SPEED_USE * 2.0 * first.interval.start + 2e-4)


def test_stepping_is_refused_for_other_models_with_a_reason():
    with pytest.raises(FragmentError, match="planned for x' = u, or for p' = v, v' = u"):
        sampled_strengthening(
            "G[0,2] (S1 | S2) & F[0,2] S2",
            _chain([0.3]),
            1.0,
            initial_states=[[0.5, 0.5]],
            input_box=([-1, -1], [1, 1]),
            single_integrator=False,
            margin=0.05,
            horizon=2.0,
        )


def test_stlpy_stepping_stones_is_planned_and_satisfied_at_its_steps(capsys):
    problem = load_spec(STONES)
    assert problem.sample_every == 1.0 and problem.sampled is not None
    assert main(["check", str(STONES)]) == EXIT_OK
    out = capsys.readouterr().out
    assert "semantics: sampled" in out and "stepping stones at the instants" in out and "(in S15)" in out
    from stlqp.pipeline import run

    for traj, rep in run(problem, x0s=problem.x0, dt=0.01):
        assert rep.satisfied and rep.robustness > 0.05 - 1e-9, rep
        assert rep.continuous_robustness is not None and rep.continuous_robustness < 0  # it crosses the gaps
        at = sample_indices(traj.t, 1.0)
        union = problem.sets["S1_or_14_more"]
        assert np.all(union.value(traj.x[at]) < 0)  # on a stone at every step
        assert rep.qp.failures == 0 and not rep.late


def test_continuous_semantics_still_refuses_stepping_stones(tmp_path, capsys):
    text = STONES.read_text().replace('semantics = "sampled"\n', "").replace("sample_every = 1.0\n", "")
    spec = tmp_path / "continuous.toml"
    spec.write_text(text)
    assert main(["check", str(spec)]) != EXIT_OK
    assert "FAIL" in capsys.readouterr().out


# --------------------------------------------------------------------------
# double integrators: legs from rest to rest
# --------------------------------------------------------------------------

DI_STONES = ROOT / "examples" / "stlpy_stepping_stones_di.toml"


def _rest_to_rest_profile(d: float, T: float, a: float) -> tuple[float, float]:
    """The trapezoid that moves ``d >= 0`` from rest to rest in ``T`` at acceleration ``a``: its cruise speed and
    the discriminant (``< 0``: no such profile, ``d`` is beyond reach at ``a``)."""
    disc = a * a * T * T - 4.0 * a * d
    return 0.5 * (a * T - np.sqrt(max(disc, 0.0))), disc


@settings(max_examples=80, deadline=None)
@given(
    tau=st.floats(0.1, 5.0),
    b=st.floats(0.2, 10.0),
    c=st.floats(0.2, 10.0),
    V=st.one_of(st.just(float("inf")), st.floats(0.1, 5.0)),
    cut=st.floats(0.0, 1.0),
)
def test_rest_to_rest_reach_is_the_largest_displacement_of_a_bang_bang_profile(tau, b, c, V, cut):
    from stlqp.logic.sampled import rest_to_rest_reach

    D = float(rest_to_rest_reach(tau, b, c, V))
    # independent: the profile accelerating at c to the speed v, cruising, braking at b, simulated
    peak = min(tau * b * c / (b + c), V)
    t_up, t_down = peak / c, peak / b
    t = np.linspace(0.0, tau, 20001)
    speed = np.minimum.reduce([c * t, np.full_like(t, peak), b * (tau - t)])
    assert speed[-1] == pytest.approx(0.0, abs=1e-9) and np.all(speed >= -1e-12) and t_up + t_down <= tau + 1e-9
    moved = float(np.sum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t)))
    assert D == pytest.approx(moved, rel=1e-6, abs=1e-9)
    # closed forms: A tau^2 / 4 for b = c = A without a speed bound, V tau - V^2 / A with one
    if not np.isfinite(V) and b == c:
        assert D == pytest.approx(b * tau * tau / 4)
    # no admissible rest-to-rest motion goes further: any speed profile under the bounds lies below
    # min(c t, V, b (tau - t)) (the speed rises at most at c, falls at most at b, and ends at 0)
    other = np.minimum.reduce([c * t, np.full_like(t, V * cut if np.isfinite(V) else peak * cut), b * (tau - t)])
    assert float(np.sum(0.5 * (other[1:] + other[:-1]) * np.diff(t))) <= D + 1e-9


def _di_chain(gaps: list[float]) -> dict[str, object]:
    """The stones of ``_chain`` on the positions of ``x = (px, py, vx, vy)``."""
    from stlqp.sets.composed import OnCoordinates

    return {n: OnCoordinates(b, (0, 1), 4, ("px", "py")) for n, b in _chain(gaps).items()}


def _di_plan(stones, starts, horizon: int, accel: float, speed: float | None, period: float = 1.0):
    from stlqp.sets.composed import OnCoordinates

    sets = dict(stones)
    formula = f"G[0,{horizon}] ({' | '.join(stones)}) & F[0,{horizon}] {list(stones)[-1]}"
    if speed is not None:
        sets["speed"] = OnCoordinates(Box([-speed, -speed], [speed, speed]), (2, 3), 4, ("vx", "vy"))
        formula += f" & G[0,{horizon}] speed"
    plan = sampled_strengthening(
        formula,
        sets,
        period,
        initial_states=starts,
        input_box=([-accel, -accel], [accel, accel]),
        single_integrator=False,
        margin=0.05,
        horizon=float(horizon),
        double_integrator=((0, 1), (2, 3)),
    )
    return plan, sets, formula


def _di_through_waypoints(plan, x0, horizon: int, accel: float, dt: float = 0.01) -> Trajectory:
    """A double integrator from rest at ``x0`` to rest at each waypoint centre at its instant, coordinate by
    coordinate on the trapezoid of ``_rest_to_rest_profile`` at SPEED_USE of ``accel``: a motion the bounds admit."""
    marks = []
    for atom in plan.formula.args:
        name = getattr(atom.child, "name", None)
        if name in plan.sets:
            box = plan.sets[name].inner
            marks.extend((t, 0.5 * (box.lower + box.upper)) for t in (atom.interval.start, atom.interval.end))
    t = np.round(np.arange(0, int(round(horizon / dt)) + 1) * dt, 12)
    x = np.zeros((len(t), 4))
    x[:, :2] = np.asarray(x0, float)[:2]
    a = SPEED_USE * accel * (1.0 + 1e-3)  # room for the waypoints' rounding to 1e-4
    previous_t, previous_q = 0.0, np.asarray(x0, float)[:2]
    for when, q in marks:
        T = when - previous_t
        for i in range(2):
            d = float(q[i] - previous_q[i])
            if T <= 0.0 or abs(d) < 1e-12:
                continue
            v, disc = _rest_to_rest_profile(abs(d), T, a)
            assert disc >= 0.0, (when, d, T)  # the leg is within SPEED_USE of the bounds (to the rounding)
            rise = v / a
            s = np.clip(t - previous_t, 0.0, T)
            # position along the trapezoid: up at a for rise, cruise at v, down at a for rise
            moved = np.where(
                s <= rise,
                0.5 * a * s * s,
                np.where(s <= T - rise, 0.5 * a * rise * rise + v * (s - rise), abs(d) - 0.5 * a * (T - s) ** 2),
            )
            rate = np.minimum.reduce([a * s, np.full_like(s, v), a * (T - s)])
            inside = (t >= previous_t) & (t <= when)
            x[inside, i] = previous_q[i] + np.sign(d) * moved[inside]
            x[inside, 2 + i] = np.sign(d) * rate[inside]
            x[t > when, i] = q[i]
        previous_t, previous_q = when, q
    return Trajectory(t, x, np.zeros((len(t) - 1, 2)), t[:-1].copy(), (), dt, 0.0)


@settings(max_examples=40, deadline=None)
@given(
    gaps=st.lists(st.floats(0.0, 0.6), min_size=1, max_size=3),
    accel=st.floats(8.0, 20.0),
    speed=st.one_of(st.none(), st.floats(2.5, 4.0)),
    start=st.tuples(st.floats(0.2, 0.8), st.floats(0.2, 0.8)),
)
def test_a_double_integrators_stepping_path_is_sound_and_implies_the_formula_at_the_instants(gaps, accel, speed, start):
    from stlqp.logic.sampled import rest_to_rest_reach

    stones = _di_chain(gaps)
    horizon = 3 * len(stones)
    x0 = [start[0], start[1], 0.0, 0.0]
    plan, sets, text = _di_plan(stones, [x0], horizon, accel, speed)
    centres = []
    for atom in plan.formula.args:
        name = getattr(atom.child, "name", None)
        if name not in plan.sets:
            continue
        way = plan.sets[name]
        assert way.coordinates == (0, 1) and way.state_dim == 4  # on the positions, as the stones
        box = way.inner
        assert any(
            np.all(box.lower >= s.inner.lower - 1e-9) and np.all(box.upper <= s.inner.upper + 1e-9)
            for s in stones.values()
        )
        centres.append((atom.interval.start, atom.interval.end, 0.5 * (box.lower + box.upper)))
    # every leg from rest to rest within SPEED_USE of the bounds (to the rounding of the waypoints)
    V = np.inf if speed is None else speed
    previous_t, previous_q = 0.0, np.asarray(start, float)
    for a, b, q in centres:
        reach = rest_to_rest_reach(a - previous_t, SPEED_USE * accel, SPEED_USE * accel, SPEED_USE * V)
        assert np.all(np.abs(q - previous_q) <= reach + 2e-4), (a, q, previous_q)
        previous_t, previous_q = b, q
    # a motion of the double integrator through the waypoints satisfies the ORIGINAL formula at the instants
    traj = _di_through_waypoints(plan, x0, horizon, accel)
    assert np.all(np.abs(np.diff(traj.x[:, 2:], axis=0)) <= accel * 0.01)  # |a_i| within the box
    assert speed is None or np.all(np.abs(traj.x[:, 2:]) <= speed)
    rep = verify_run(parse(text), sets, traj, sample_every=1.0)
    assert rep.satisfied and rep.robustness > 0, rep.robustness
    if max(gaps) > 0.05:  # stones apart: the way between them leaves the union
        assert rep.continuous_robustness is not None and rep.continuous_robustness < 0


def test_a_double_integrator_steps_from_rest_only_and_says_what_the_gaps_need():
    stones = _di_chain([0.3])
    with pytest.raises(FragmentError, match="planned from rest: give starts of velocity 0"):
        _di_plan(stones, [[0.5, 0.5, 0.2, 0.0]], 2, 10.0, None)
    # from (0.5, 0.5) at rest to a waypoint 2 margin deep in S2 by t = 1: 0.5 + gap + w = 0.9 needs
    # A / 4 >= 0.9 from rest to rest in 1 s, i.e. the share 3.6 / A of the box |a_i| <= A
    with pytest.raises(FragmentError) as err:
        _di_plan(stones, [[0.5, 0.5, 0.0, 0.0]], 1, 2.0, None)
    need = float(re.search(r"the gaps need ([0-9.]+) of it", str(err.value)).group(1))
    assert need == pytest.approx(4 * (0.5 + 0.3 + 2 * 0.05) / 2.0, rel=2e-3)


def test_stlpy_stepping_stones_for_a_double_integrator_is_satisfied_at_its_steps(capsys):
    problem = load_spec(DI_STONES)
    assert problem.sample_every == 1.0 and problem.sampled is not None
    assert main(["check", str(DI_STONES)]) == EXIT_OK
    out = capsys.readouterr().out
    assert "stepping stones at the instants" in out and "(in S15)" in out and "all " in out
    from stlqp.pipeline import run

    union, speed = problem.sets["S1_or_14_more"], problem.sets["speed"]
    for traj, rep in run(problem, x0s=problem.x0, dt=0.01):
        assert rep.satisfied and rep.robustness > 0.1, rep
        assert rep.continuous_robustness is not None and rep.continuous_robustness < 0  # it crosses the gaps
        at = sample_indices(traj.t, 1.0)
        assert np.all(union.value(traj.x[at]) < 0)  # on a stone at every step
        assert np.all(speed.value(traj.x[at]) < 0)  # the speed kept at every step
        assert rep.qp.failures == 0 and not rep.late
    # at the spec's own dt = 0.001 the speed is kept at every sample too (at dt = 0.01 a held input of
    # |a_i| = 16 carries it 0.16 per period, and the soft maximum of the box's facets, near its corner,
    # lets one coordinate grow: up to 0.53 past |v_i| <= 3 between the steps)
    traj, rep = run(problem, x0s=problem.x0[1:2])[0]
    assert rep.satisfied and rep.qp.failures == 0 and np.all(speed.value(traj.x) < 0)
