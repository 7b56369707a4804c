"""Exact row pruning (issue 16, item 1): the pruned QP has the unpruned QP's answer, and pruning happens.

``Controller(prune=True)`` leaves out keep rows that every admissible input
satisfies (``stlqp.control.pruning``); the reference is the same controller
with ``prune=False``. Over random missions (disc obstacles, a goal, a box or a
triangle of inputs, a single integrator, a linear model with drift, the
paper's nonlinear scenario-1 model, with and without a nominal policy) and
with and without a bounded disturbance (robust rows), and
random states visited in sequence (so that the working set is re-centred and
reused), inputs, statuses, slacks and multipliers agree, and every row left
out is checked independently of the certificate: its exact row at the state,
``L_f h + |dh/dx|_* w_max + L_g h u + lam h <= 0``, holds at every vertex of the input polytope
(a linear function's maximum over a polytope is at a vertex).

The comparison can fail: a set that claims a gradient bound it does not have
(``_Overclaimed``) makes the certificate wrong, and
``test_a_wrong_certificate_is_caught`` shows that both checks then fail; the
walk into an obstacle along its worst direction makes the certificate nearly
tight, so that a certificate without the disturbance's term, or with balls'
gradient bound 0.6 instead of 1, fails it (both tried by hand).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import stlqp as sq
from stlqp.control.controller import Controller
from stlqp.control.feasibility import polytope_vertices
from stlqp.control.pruning import RowSpeeds, SpeedBound, disturbance_radius, input_radius
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.data.runs import step_stats
from stlqp.models.dynamics import ControlAffine, paper_scenario1, single_integrator
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.dependencies import set_dependencies
from stlqp.sets.separation import Separation

TRIANGLE = InputPolytope(np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, -1.0]]), np.array([1.0, 1.0, 1.0]))


class _Overclaimed(sq.Ball):
    """A ball claiming ``|dh/dx| <= 0.01`` (its gradient is a unit vector): a wrong certificate."""

    gradient_bound = 0.01


def _linear_drift(rng: np.random.Generator) -> ControlAffine:
    A = rng.uniform(-0.3, 0.3, size=(2, 2))
    B = np.eye(2) + rng.uniform(-0.2, 0.2, size=(2, 2))
    return ControlAffine(
        lambda x: x @ A.T, lambda x: np.broadcast_to(B, x.shape[:-1] + (2, 2)), 2, 2, vectorized=True, linear=(A, B)
    )


def _mission(
    seed: int,
    count: int,
    model: str,
    objective: str = "margin",
    inputs: str = "box",
    nominal: bool = False,
    disturbance: tuple[float, str] = (0.0, "box"),
):
    rng = np.random.default_rng(seed)
    if model == "scenario1":
        system = paper_scenario1()
        limits = InputPolytope.box([-2.0], [2.0])
    else:
        system = single_integrator(2) if model == "single" else _linear_drift(rng)
        limits = InputPolytope.box([-1.0, -1.5], [1.5, 1.0]) if inputs == "box" else TRIANGLE
    keep = []
    for i in range(count):
        centre = rng.uniform(-30.0, 30.0, size=2)
        keep.append(KeepTask(sq.Complement(sq.Ball(centre, float(rng.uniform(0.3, 1.5)))), f"free{i}"))
    goal = sq.Ball(rng.uniform(-5.0, 5.0, size=2), 1.0)
    phases = [Phase(0.0, 20.0, tuple(keep), (ReachTask(goal, 15.0, "goal"),)), Phase(20.0, 30.0, tuple(keep))]
    options = sq.ControllerOptions(
        objective=objective, disturbance_bound=disturbance[0], disturbance_norm=disturbance[1]
    )
    policy = None
    if nominal:
        push = rng.uniform(-1.0, 1.0, size=system.input_dim)

        def policy(t, x):
            return push * np.cos(t)

    pruned = Controller(system, phases, limits, options, nominal=policy)
    whole = Controller(system, phases, limits, options, nominal=policy, prune=False)
    return pruned, whole, limits, rng


def _vertices(limits: InputPolytope) -> np.ndarray:
    vertices = polytope_vertices(limits)
    assert vertices is not None
    return vertices


def _worst_rows(controller: Controller, k: int, x: np.ndarray, limits: InputPolytope) -> np.ndarray:
    """Per task row, ``max_{u in U} L_f h + |dh/dx|_* w_max + L_g h u + lam h`` (over the vertices of ``U``,
    or coordinate by coordinate for a box)."""
    o = controller.options
    h, lf, lg = controller.rows(k, x)
    gradients = np.array([region.gradient(x) for region in controller.plan(k).sets])
    dual = np.abs(gradients).sum(axis=1) if o.disturbance_norm == "box" else np.linalg.norm(gradients, axis=1)
    box = limits.box_bounds()
    if box is not None:  # max over a box of a linear function, coordinate by coordinate (its corners: too many)
        most = np.maximum(lg * box[0], lg * box[1]).sum(axis=1)
    else:
        most = (lg @ _vertices(limits).T).max(axis=1)
    return most + lf + o.disturbance_bound * dual + o.cbf_gain * h


def _compare(pruned: Controller, whole: Controller, limits: InputPolytope, t: float, x: np.ndarray) -> int:
    u, info = pruned.step(t, x)
    u_ref, ref = whole.step(t, x)
    assert (info.status, info.solver_status, info.phase) == (ref.status, ref.solver_status, ref.phase)
    np.testing.assert_allclose(u, u_ref, rtol=0, atol=1e-8)
    np.testing.assert_allclose(info.slack, ref.slack, rtol=0, atol=1e-8)
    assert info.multipliers.shape == ref.multipliers.shape
    np.testing.assert_allclose(info.multipliers, ref.multipliers, rtol=1e-6, atol=1e-8)
    assert info.conflicting == ref.conflicting
    if info.pruned:
        # every row left out holds for every admissible input, checked on its exact row (the polytope's vertices)
        _, kept, dropped = pruned.plan(info.phase).pruner.working(x.tolist())  # the step's working set
        assert dropped == info.pruned
        left_out = np.setdiff1d(np.arange(len(ref.multipliers)), kept)
        worst = _worst_rows(whole, info.phase, x, limits)
        assert np.all(worst[left_out] <= 0.0)
        assert np.all(ref.multipliers[left_out] == 0.0)
    return info.pruned


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    count=st.integers(1, 60),
    model=st.sampled_from(["single", "linear", "scenario1"]),
    inputs=st.sampled_from(["box", "triangle"]),
    nominal=st.booleans(),
    disturbance=st.tuples(st.sampled_from([0.0, 0.0, 0.2, 1.0]), st.sampled_from(["box", "euclidean"])),
    steps=st.integers(1, 12),
)
def test_the_pruned_qp_has_the_answer_of_the_whole_qp(seed, count, model, inputs, nominal, disturbance, steps):
    pruned, whole, limits, rng = _mission(seed, count, model, inputs=inputs, nominal=nominal, disturbance=disturbance)
    x = rng.uniform(-8.0, 8.0, size=2)
    for _ in range(steps):
        t = float(rng.uniform(0.0, 30.0))
        _compare(pruned, whole, limits, t, x)
        x = x + rng.normal(scale=float(rng.choice([0.01, 0.5, 5.0])), size=2)  # near and far moves


@pytest.mark.parametrize("model", ["single", "linear"])
@pytest.mark.parametrize("inputs", ["box", "triangle"])
@pytest.mark.parametrize("disturbance", [(0.0, "box"), (0.5, "box")])
def test_a_far_field_is_pruned_and_the_count_is_reported(model, inputs, disturbance):
    """(Scenario 1's drift grows like ``x^2``: its ``S(x) / lam`` reaches 30 by ``x = 3`` and little is pruned.)"""
    pruned, whole, limits, rng = _mission(3, 200, model, inputs=inputs, disturbance=disturbance)
    x = np.array([0.0, 0.0])
    counts = []
    for k in range(300):  # a straight walk: the working set is re-centred along the way
        counts.append(_compare(pruned, whole, limits, 0.01 * k, x + [0.02 * k, 0.0]))
    assert min(counts) > 150  # most of the 200 obstacles are far from every state visited
    steps = [pruned.step(0.0, x)[1] for _ in range(3)]
    assert step_stats(steps).pruned_rows == 3 * steps[0].pruned > 0


def test_a_wrong_certificate_is_caught():
    """With an obstacle that overclaims its gradient bound on the way, pruning drops a row that binds."""
    system = single_integrator(2)
    limits = InputPolytope.box([-1.0, -1.0], [1.0, 1.0])
    phases = [
        Phase(
            0.0,
            20.0,
            (KeepTask(sq.Complement(_Overclaimed([2.0, 0.0], 1.0)), "wall"),),
            (ReachTask(sq.Ball([6.0, 0.0], 0.5), 10.0, "goal"),),
        )
    ]
    options = sq.ControllerOptions(objective="margin")
    pruned = Controller(system, phases, limits, options)
    whole = Controller(system, phases, limits, options, prune=False)
    x = np.array([0.6, 0.05])  # 0.4 from the obstacle, heading for it
    assert pruned.step(0.0, x)[1].pruned == 1  # the certificate (wrongly) says the row never binds
    with pytest.raises(AssertionError):
        _compare(pruned, whole, limits, 0.0, x)
    assert _worst_rows(whole, 0, x, limits)[0] > 0.0  # the independent check alone also rejects it


def test_without_bounded_inputs_nothing_is_pruned():
    system = single_integrator(2)
    phase = Phase(0.0, 10.0, (KeepTask(sq.Complement(sq.Ball([50.0, 0.0], 1.0)), "far"),))
    controller = Controller(system, [phase], None, sq.ControllerOptions(objective="margin"))
    assert controller.plan(0).pruner is None
    assert controller.step(0.0, np.zeros(2))[1].pruned == 0


def test_the_deep_objective_is_not_pruned():
    pruned, _, _, _ = _mission(1, 5, "single", objective="deep")
    assert pruned.plan(0).pruner is None  # its reference input weighs every keep row


def test_speed_bounds_are_upper_bounds_of_the_state_speed():
    rng = np.random.default_rng(0)
    limits = InputPolytope.box([-1.0, -1.5], [1.5, 1.0])
    assert input_radius(limits) == pytest.approx(np.hypot(1.5, 1.5))
    assert input_radius(TRIANGLE) >= np.hypot(2.0, 1.0) - 1e-9  # the vertex (-2, 1)
    assert input_radius(InputPolytope.unbounded(2)) == np.inf
    for system in (single_integrator(2), _linear_drift(rng), paper_scenario1()):
        boxes = (limits, TRIANGLE) if system.input_dim == 2 else (InputPolytope.box([-2.0], [2.0]),)
        for box in boxes:
            speed = SpeedBound(system, box)
            disturbed = SpeedBound(system, box, disturbance_radius(0.5, "box", 2))
            for _ in range(20):
                x = rng.uniform(-3.0, 3.0, size=2)
                f, g = system.f(x), system.g(x)
                fastest = max(np.linalg.norm(f + g @ u) for u in _vertices(box))
                assert speed.at(x.tolist()) >= fastest - 1e-12
                worst_w = max(
                    np.linalg.norm(f + g @ u + w)
                    for u in _vertices(box)
                    for w in [[0.5, 0.5], [-0.5, 0.5], [0.5, -0.5], [-0.5, -0.5]]
                )
                assert disturbed.at(x.tolist()) >= worst_w - 1e-12


@pytest.mark.parametrize("disturbance", [(0.0, "box"), (1.0, "box"), (1.0, "euclidean")])
def test_a_walk_into_an_obstacle_along_its_worst_direction(disturbance):
    """Straight at an obstacle along the diagonal, where ``max_U L_g h u`` and the box's ``|dh/dx|_1 w_max``
    are largest: the rows are left out until the certificate's bound is nearly tight, so a bound missing a
    term (the disturbance's, a gradient bound too small) leaves out a row the vertex check rejects."""
    system = single_integrator(2)
    limits = InputPolytope.box([-1.0, -1.0], [1.0, 1.0])
    obstacle = sq.Complement(sq.Ball([0.0, 0.0], 1.0))
    phases = [
        Phase(0.0, 100.0, (KeepTask(obstacle, "wall"),), (ReachTask(sq.Ball([-30.0, -30.0], 1.0), 90.0, "goal"),))
    ]
    options = sq.ControllerOptions(
        objective="margin", disturbance_bound=disturbance[0], disturbance_norm=disturbance[1]
    )
    pruned = Controller(system, phases, limits, options)
    whole = Controller(system, phases, limits, options, prune=False)
    direction = np.array([1.0, 1.0]) / np.sqrt(2.0)
    counts = [_compare(pruned, whole, limits, 0.0, (20.0 - 0.005 * k) * direction) for k in range(3800)]
    assert counts[0] == 1 and counts[-1] == 0  # left out far away, in the QP near the obstacle


# ----------------------------------------------------------------- teams: a speed bound per row


def _team_system(rng: np.random.Generator, robots: int, drift: bool) -> ControlAffine:
    """``robots`` planar robots, decoupled: single integrators, or each ``p' = A_i p + B_i u_i``."""
    n = 2 * robots
    if not drift:
        return single_integrator(n)
    A, B = np.zeros((n, n)), np.zeros((n, n))
    for r in range(robots):
        block = slice(2 * r, 2 * r + 2)
        A[block, block] = rng.uniform(-0.2, 0.2, size=(2, 2))
        B[block, block] = np.eye(2) + rng.uniform(-0.2, 0.2, size=(2, 2))
    return ControlAffine(
        lambda x: x @ A.T, lambda x: np.broadcast_to(B, x.shape[:-1] + (n, n)), n, n, vectorized=True, linear=(A, B)
    )


def _team(
    seed: int, robots: int, drift: bool = False, disturbance: tuple[float, str] = (0.0, "box"), per_row: bool = True
):
    """Robots around a circle of radius ``robots``, pairwise separations (with symmetry breaking) and a goal each."""
    rng = np.random.default_rng(seed)
    system = _team_system(rng, robots, drift)
    n = 2 * robots
    limits = InputPolytope.box(-np.ones(n), np.ones(n))
    keep = []
    for a in range(robots):
        for b in range(a + 1, robots):
            pair = Separation((2 * a, 2 * a + 1), (2 * b, 2 * b + 1), 0.5, n, breaking=float(rng.choice([0.0, 0.2])))
            keep.append(KeepTask(pair.tightened(0.01), f"sep{a}_{b}"))
    keep.append(KeepTask(OnCoordinates(sq.Complement(sq.Ball([0.0, 0.0], 0.5)), (0, 1), n), "pillar"))
    reach = tuple(
        ReachTask(OnCoordinates(sq.Ball(rng.uniform(-2.0, 2.0, size=2), 0.4), (2 * r, 2 * r + 1), n), 20.0, f"g{r}")
        for r in range(robots)
    )
    phases = [Phase(0.0, 20.0, tuple(keep), reach)]
    options = sq.ControllerOptions(
        objective="margin", disturbance_bound=disturbance[0], disturbance_norm=disturbance[1]
    )
    pruned = Controller(system, phases, limits, options, row_speeds=per_row)
    whole = Controller(system, phases, limits, options, prune=False)
    angles = 2.0 * np.pi * np.arange(robots) / robots
    x0 = robots * np.stack([np.cos(angles), np.sin(angles)], axis=1).reshape(-1)
    return pruned, whole, limits, rng, x0


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    robots=st.integers(2, 7),
    drift=st.booleans(),
    disturbance=st.tuples(st.sampled_from([0.0, 0.0, 0.2]), st.sampled_from(["box", "euclidean"])),
    steps=st.integers(1, 10),
)
def test_a_team_pruned_per_pair_has_the_answer_of_the_whole_qp(seed, robots, drift, disturbance, steps):
    pruned, whole, limits, rng, x = _team(seed, robots, drift, disturbance)
    for _ in range(steps):
        _compare(pruned, whole, limits, float(rng.uniform(0.0, 20.0)), x)
        x = x + rng.normal(scale=float(rng.choice([0.01, 0.3, 2.0])), size=x.size)  # near and far moves


def test_far_pairs_are_pruned_with_the_pair_speed_not_the_whole_teams():
    """10 robots on a circle of radius 10: a pair's speed is ``2`` (two robots at ``|u_i| <= 1`` per axis),
    the team's ``sqrt(20)``; every pair apart by more than about ``2 S_C / lam`` is left out."""
    pair, _, limits, _, x = _team(1, 10)
    team, whole, _, _, _ = _team(1, 10, per_row=False)
    by_pair = _compare(pair, whole, limits, 0.0, x)
    by_team = _compare(team, whole, limits, 0.0, x)
    assert by_team < by_pair
    assert by_pair >= 30  # of 45 pairs, those farther than about 4 (at most 3 neighbours either side are nearer)
    for k in range(50):  # a walk inward: re-centred on the way, always the whole QP's answer
        _compare(pair, whole, limits, 0.1 * k, x * (1.0 - 0.01 * k))


def test_the_row_speeds_bound_the_speed_of_the_rows_coordinates():
    rng = np.random.default_rng(5)
    for drift in (False, True):
        system = _team_system(rng, 4, drift)
        n = 8
        for limits in (InputPolytope.box(-np.ones(n), 2.0 * np.ones(n)), None):
            if limits is None:  # a polytope that is not a box: |u|_1 <= 3
                signs = np.array(list(itertools.product([-1.0, 1.0], repeat=n)))
                limits = InputPolytope(signs, np.full(len(signs), 3.0))
            box = limits.box_bounds()
            if box is not None:
                vertices = np.array(list(itertools.product(*zip(box[0], box[1]))))
            else:  # the l1 ball's: +-3 e_i
                vertices = 3.0 * np.vstack([np.eye(n), -np.eye(n)])
            for w_max, norm in ((0.0, "box"), (0.3, "box"), (0.3, "euclidean")):
                speed = SpeedBound(system, limits, disturbance_radius(w_max, norm, n), norm)
                sets = [
                    Separation((0, 1), (4, 5), 0.5, n),
                    OnCoordinates(sq.Ball([0.0, 0.0], 1.0), (3, 2), n),
                    sq.Complement(sq.Ball(np.zeros(n), 1.0)),
                ]
                coordinates = [set_dependencies(s, n) for s in sets]
                assert coordinates == [(0, 1, 4, 5), (2, 3), tuple(range(n))]
                rows = RowSpeeds(speed, coordinates)
                for _ in range(10):
                    x = rng.uniform(-3.0, 3.0, size=n)
                    got = rows.at(x.tolist())
                    for k, C in enumerate(coordinates):
                        C = list(C)
                        v = np.array([(system.f(x) + system.g(x) @ u)[C] for u in vertices])
                        if norm == "box":
                            corners = w_max * np.array(list(itertools.product([-1, 1], repeat=len(C))))
                            fastest = max(np.linalg.norm(a + w) for a in v for w in corners)
                        else:
                            fastest = np.linalg.norm(v, axis=1).max() + w_max
                        assert got[k] >= fastest - 1e-12
                    assert got[2] <= speed.at(x.tolist()) + 1e-9  # all coordinates: the whole state's bound


@pytest.mark.parametrize("disturbance", [(0.0, "box"), (0.5, "box"), (0.5, "euclidean")])
def test_two_robots_head_on_along_the_worst_direction(disturbance):
    """Two robots of a team of three approach along the diagonal, where ``max_U L_g h u = 2`` is the pair's
    speed bound and the box's ``|dh/dx|_1 w_max = 2 w_max`` its disturbance term: the row is left out until
    the certificate is nearly tight, so a pair bound that misses a robot's coordinates (``sqrt 2`` for 2)
    leaves out a row the vertex check rejects (tried by hand)."""
    n = 6
    system = single_integrator(n)
    limits = InputPolytope.box(-np.ones(n), np.ones(n))
    pair = Separation((0, 1), (2, 3), 0.5, n)
    keep = (KeepTask(pair, "apart"), KeepTask(Separation((0, 1), (4, 5), 0.5, n), "far"))
    phases = [Phase(0.0, 100.0, keep, (ReachTask(OnCoordinates(sq.Ball([50.0, 0.0], 1.0), (4, 5), n), 90.0, "g"),))]
    options = sq.ControllerOptions(
        objective="margin", disturbance_bound=disturbance[0], disturbance_norm=disturbance[1]
    )
    whole = Controller(system, phases, limits, options, prune=False)
    direction = np.array([1.0, 1.0]) / np.sqrt(2.0)
    for start in (10.0, 10.3, 10.6, 10.9, 11.2):
        pruned = Controller(system, phases, limits, options)
        counts = []
        for k in range(0, 2000):
            p = (start - 0.005 * k) * direction
            if np.linalg.norm(2.0 * p) < 0.6:
                break
            counts.append(_compare(pruned, whole, limits, 0.0, np.concatenate([p, -p, [60.0, 60.0]])))
        assert max(counts) == 2 and counts[-1] <= 1  # both left out far apart, 'apart' in the QP near


def test_a_compiled_working_set_that_holds_the_rows_needed_is_used_again():
    """Robots gathering and parting again: the working sets needed on the way out are subsets of ones
    compiled on the way in, which are used again (their other rows are certified redundant too)."""
    pruned, whole, limits, _, x0 = _team(2, 6)
    pruner = pruned.plan(0).pruner
    needed: set[tuple[int, ...]] = set()
    compiled: list[tuple[int, ...]] = []
    rows_at, make = pruner.rows_at, pruner._make

    def recording_rows_at(x):
        out = rows_at(x)
        needed.add(out[0])
        return out

    def recording_make(rows):
        compiled.append(rows)
        return make(rows)

    pruner.rows_at, pruner._make = recording_rows_at, recording_make
    for s in np.linspace(1.0, 0.3, 40):  # all gather
        _compare(pruned, whole, limits, 0.0, s * x0)
    half = np.repeat([1.0, 1.0, 1.0, 0.0, 0.0, 0.0], 2)
    for s in np.linspace(0.3, 1.2, 40):  # three go back out, further than they came from
        _compare(pruned, whole, limits, 0.0, (0.3 + (s - 0.3) * half) * x0)
    assert len(set(compiled)) == len(compiled) < len(needed)  # some needed sets ran on an earlier plan
