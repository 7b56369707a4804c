"""Tests of stlqp.plan.bridging: geometry of the chain, time split, closed loop, refusals.

Every geometric property is checked on the EXACT safe set and target
(``stlqp.sets.nonsmooth``), independently of how the planner computed it:
uniform samples inside each ball, dense samples along segments, a brute-force
maximisation for the overlap formula.

Measured while writing these tests (recorded here, not asserted): in the
geometry of test (c), box ``[-5, 5]^2`` minus the disk of radius 1.5, target
``Ball([4, 0], 0.5)``, box inputs ``|u_i| <= 5``, the *direct* controller
(keep the safe set, reach the target) from ``(-4, 0.2)`` does not stall: the
CBF lets it slide around the disk and it enters the target at t = 3.18 s.
It stalls only from starts on the symmetry axis (``y0 = 0``, the equilibrium
of the obstacle's CBF row and the target's PT-CLF row), which is shown
below; a flat wall between start and target traps it from an open set of
starts (``test_wall_traps_direct_controller_and_bridge_frees_it``).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from stlqp.control.controller import Controller
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.data.runs import Trajectory
from stlqp.io.figures.bridges import draw_bridge
from stlqp.models.dynamics import single_integrator
from stlqp.plan.bridging import (
    Bridge,
    BridgeError,
    ball_overlap_depth,
    guaranteed_speed,
    plan_bridge,
)
from stlqp.sets.base import Complement, Set
from stlqp.sets.nonsmooth import Box, Intersection, NormBall
from stlqp.sets.smooth import Ball
from stlqp.sets.smoothing import smooth_inner
from stlqp.sim.simulate import simulate

MARGIN = 0.05


# ------------------------------------------------------------------ geometry
def one_obstacle() -> Set:
    return Intersection([Box([-5, -5], [5, 5]), Complement(Ball([0, 0], 1.5))])


def two_obstacles() -> Set:
    return Intersection([Box([-5, -5], [5, 5]), Complement(Ball([-1.5, 0.5], 1.2)), Complement(Ball([1.8, -0.6], 1.3))])


def wall() -> Set:
    return Intersection([Box([-5, -5], [5, 5]), Complement(Box([-0.5, -3.0], [0.5, 3.0]))])


def box_3d_with_ball() -> Set:
    return Intersection([Box([-5, -5, -5], [5, 5, 5]), Complement(Ball([0, 0, 0], 1.5))])


def scenario3_safe() -> Set:
    """Paper, scenario 3: the square ``|x|_inf <= 2`` (infinity-norm reading, ``docs/method.md``) outside the unit disk."""
    return Intersection([NormBall([0, 0], 2, "inf"), Complement(Ball([0, 0], 1))])


C1 = NormBall([-1.5, 1.5], 0.5, 1)
C2 = NormBall([1.5, 1.5], 0.5, 1)


def box_inputs(bound: float, dim: int = 2) -> InputPolytope:
    return InputPolytope.box([-bound] * dim, [bound] * dim)


CASES = {
    # name: (safe, start, target, window, input bound, cbf_gain)
    "one": (one_obstacle, (-4.0, 0.2), Ball([4, 0], 0.5), (0.0, 8.0), 5.0, 1.0),
    "two": (two_obstacles, (-4.0, 0.2), Ball([4, 0], 0.5), (0.0, 11.0), 5.0, 1.0),
    "wall": (wall, (-4.0, 0.2), Ball([4, 0], 0.5), (0.0, 10.0), 5.0, 1.0),
    "3d": (box_3d_with_ball, (-4.0, 0.2, 0.1), Ball([4, 0, 0], 0.5), (0.0, 8.0), 5.0, 1.0),
    "scenario3": (scenario3_safe, (-1.5, 1.5), C2, (0.0, 2.0), 7.0, 5.0),
    "scenario3-set": (scenario3_safe, C1, C2, (0.0, 2.0), 7.0, 5.0),
}


def plan_case(name: str) -> tuple[Bridge, Set]:
    safe_fn, start, target, window, bound, gain = CASES[name]
    safe = safe_fn()
    start = start if isinstance(start, Set) else np.array(start, dtype=float)
    bridge = plan_bridge(
        start,
        target,
        safe,
        window=window,
        input_limits=box_inputs(bound, safe.dim),
        speed_bound=None,
        cbf_gain=gain,
        margin=MARGIN,
    )
    return bridge, safe


@pytest.fixture(scope="module")
def plans() -> dict[str, tuple[Bridge, Set]]:
    return {name: plan_case(name) for name in CASES}


def uniform_in_ball(rng: np.random.Generator, centre: np.ndarray, radius: float, count: int) -> np.ndarray:
    dim = centre.shape[0]
    d = rng.standard_normal((count, dim))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return centre + d * (radius * rng.uniform(0.0, 1.0, count) ** (1.0 / dim))[:, None]


def on_sphere(rng: np.random.Generator, centre: np.ndarray, radius: float, count: int) -> np.ndarray:
    d = rng.standard_normal((count, centre.shape[0]))
    return centre + radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def bridge_balls(bridge: Bridge) -> list[Ball]:
    """The bridge balls (not the start set, not the target)."""
    inner = bridge.sets[1:-1] if bridge.start_set is not None else bridge.sets[:-1]
    assert all(isinstance(s, Ball) for s in inner)
    return list(inner)


# ------------------------------------------------------------- (a) inside safe
@pytest.mark.parametrize("name", list(CASES))
def test_every_bridge_ball_lies_in_the_exact_safe_set_with_clearance(plans, name):
    bridge, safe = plans[name]
    rng = np.random.default_rng(1)
    balls = bridge_balls(bridge)
    assert balls
    for ball in balls:
        pts = np.concatenate(
            [uniform_in_ball(rng, ball.center, ball.radius, 4000), on_sphere(rng, ball.center, ball.radius, 2000)]
        )
        h = safe.value(pts)
        assert np.all(h <= 0.0), f"{ball.describe()} leaves the safe set (h = {h.max():.3g})"
        # these safe sets have h equal to the exact distance inside: the clearance holds exactly
        assert h.max() <= -bridge.clearance + 1e-9, f"{ball.describe()} is only {-h.max():.4f} from the boundary"
    assert bridge.min_clearance >= bridge.clearance - 1e-9


# ----------------------------------------------------------- (b) the overlaps
@pytest.mark.parametrize("name", list(CASES))
def test_consecutive_sets_overlap_with_the_stated_depth(plans, name):
    bridge, _ = plans[name]
    sets = bridge.sets
    assert len(bridge.overlaps) == len(sets) - 1 == bridge.witnesses.shape[0]
    assert bridge.min_overlap == pytest.approx(min(bridge.overlaps))
    assert bridge.min_overlap >= 2 * MARGIN - 1e-12  # the least overlap tried is twice the margin
    for k in range(1, len(sets)):
        a, b, w, depth = sets[k - 1], sets[k], bridge.witnesses[k - 1], bridge.overlaps[k - 1]
        # the witness certifies the stated depth in both sets
        assert float(a.value(w)) <= -depth + 1e-9 and float(b.value(w)) <= -depth + 1e-9
        if isinstance(a, Ball) and isinstance(b, Ball):
            # independent: the depth of the intersection of two balls is attained on the segment
            t = np.linspace(0.0, 1.0, 20001)[:, None]
            seg = a.center + t * (b.center - a.center)
            best = float(np.max(np.minimum(-a.value(seg), -b.value(seg))))
            assert best == pytest.approx(depth, abs=1e-3)


@pytest.mark.parametrize("name", list(CASES))
def test_first_set_holds_the_start_and_last_set_is_the_target(plans, name):
    bridge, _ = plans[name]
    _, start, target, _, _, _ = CASES[name]
    if isinstance(start, Set):
        assert bridge.start_set is start
        assert float(start.value(bridge.start)) < 0.0
        # the chain begins with the start set itself (smooth inner approximation, inside the exact set)
        rng = np.random.default_rng(2)
        lo, hi = start.bounding_box()
        pts = rng.uniform(lo, hi, size=(20000, 2))
        inside = bridge.sets[0].value(pts) <= 0.0
        assert inside.sum() > 1000 and np.all(start.value(pts[inside]) <= 0.0)
    else:
        assert float(bridge.sets[0].value(np.array(start))) <= -MARGIN + 1e-12
    if isinstance(target, Ball):
        assert bridge.sets[-1] is target
    else:  # smooth inner approximation: inside the exact target
        rng = np.random.default_rng(3)
        lo, hi = target.bounding_box()
        pts = rng.uniform(lo, hi, size=(20000, target.dim))
        inside = bridge.sets[-1].value(pts) <= 0.0
        assert inside.sum() > 1000 and np.all(target.value(pts[inside]) <= 0.0)
    # the last witness is inside the EXACT target with the stated depth
    assert float(target.value(bridge.witnesses[-1])) <= -bridge.overlaps[-1] + 1e-9


# ------------------------------------------------------------- time split
@pytest.mark.parametrize("name", list(CASES))
def test_window_is_split_by_leg_time_and_every_leg_gets_its_minimum(plans, name):
    bridge, _ = plans[name]
    t0, t1 = CASES[name][3]
    d = np.array(bridge.deadlines)
    assert d.shape[0] == len(bridge.sets)
    assert d[0] == t0 and d[-1] == t1
    assert np.all(np.diff(d) > 0.0)
    legs = np.array(bridge.leg_times)
    assert np.all(np.diff(d) >= legs - 1e-9)
    # slack distributed in proportion: every phase is the same multiple of its minimal time
    ratio = np.diff(d) / legs
    assert np.allclose(ratio, (t1 - t0) / legs.sum())
    # the CBF-aware leg time is never below the pure speed bound
    assert np.all(legs >= np.array(bridge.leg_lengths) / bridge.speed - 1e-9)
    assert bridge.minimal_time == pytest.approx(legs.sum()) and bridge.minimal_time <= t1 - t0


def test_window_too_short_is_refused_with_the_shortfall():
    safe = one_obstacle()
    target = Ball([4, 0], 0.5)
    U = box_inputs(5.0)
    start = np.array([-4.0, 0.2])
    needed = plan_bridge(start, target, safe, window=(0.0, 100.0), input_limits=U).minimal_time
    short = 0.8 * needed
    with pytest.raises(BridgeError, match="too short by") as info:
        plan_bridge(start, target, safe, window=(1.0, 1.0 + short), input_limits=U)
    stated = float(re.search(r"too short by ([0-9.eE+-]+) s", str(info.value)).group(1))
    assert stated == pytest.approx(needed - short, rel=1e-3)
    assert f"{needed:.4g}" in str(info.value)
    # just enough is accepted, and the deadlines are shifted with the window start
    ok = plan_bridge(start, target, safe, window=(1.0, 1.0 + 1.0001 * needed), input_limits=U)
    assert ok.deadlines[0] == 1.0 and ok.minimal_time == pytest.approx(needed)
    # the speed alone (no CBF term): minimal time is the sum of leg lengths over the speed
    plain = plan_bridge(start, target, safe, window=(0.0, 100.0), input_limits=U, cbf_gain=None)
    assert plain.minimal_time == pytest.approx(sum(plain.leg_lengths) / 5.0)
    assert plain.minimal_time < needed


def test_scenario3_leg_needs_a_larger_cbf_gain_than_one_in_two_seconds():
    """With the sound default CBF gain 1, crossing the corridor from C_1 to C_2 takes longer than 2 s."""
    with pytest.raises(BridgeError, match="too short"):
        plan_bridge(
            np.array([-1.5, 1.5]), C2, scenario3_safe(), window=(0.0, 2.0), input_limits=box_inputs(7.0), cbf_gain=1.0
        )


def test_guaranteed_speed():
    assert guaranteed_speed(box_inputs(5.0)) == pytest.approx(5.0)
    assert guaranteed_speed(InputPolytope.box([-2.0, -4.0], [3.0, 6.0])) == pytest.approx(2.0)
    diag = InputPolytope(np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]), np.array([1.0, 3.0, 3.0]))
    assert guaranteed_speed(diag) == pytest.approx(1.0 / math.sqrt(2.0))
    # independent check: the support function in many directions never drops below it
    from scipy.optimize import linprog

    angles = np.linspace(0.0, 2.0 * math.pi, 73)  # every 5 degrees, 45 included
    worst = min(
        -linprog(-np.array([math.cos(a), math.sin(a)]), A_ub=diag.A, b_ub=diag.b, bounds=[(None, None)] * 2).fun
        for a in angles
    )
    assert worst >= 1.0 / math.sqrt(2.0) - 1e-9 and worst == pytest.approx(1.0 / math.sqrt(2.0), rel=1e-2)
    assert guaranteed_speed(InputPolytope.unbounded(2)) == math.inf
    with pytest.raises(BridgeError, match="ball around u = 0"):
        guaranteed_speed(InputPolytope.box([0.0, -1.0], [1.0, 1.0]))


def test_ball_overlap_depth_against_brute_force():
    rng = np.random.default_rng(4)
    xs = np.linspace(-4, 4, 401)
    grid = np.stack(np.meshgrid(xs, xs, indexing="ij"), axis=-1).reshape(-1, 2)
    for _ in range(40):
        c1, c2 = rng.uniform(-1.5, 1.5, size=(2, 2))
        r1, r2 = rng.uniform(0.2, 2.0, size=2)
        depth, witness = ball_overlap_depth(c1, r1, c2, r2)
        brute = np.max(np.minimum(r1 - np.linalg.norm(grid - c1, axis=1), r2 - np.linalg.norm(grid - c2, axis=1)))
        assert depth == pytest.approx(brute, abs=0.03)
        assert min(r1 - np.linalg.norm(witness - c1), r2 - np.linalg.norm(witness - c2)) == pytest.approx(depth)


# ---------------------------------------------------------- closed loop (c)
def closed_loop(bridge: Bridge, safe: Set, bound: float, x0, cbf_gain: float = 1.0) -> Trajectory:
    dim = safe.dim
    keep = (KeepTask(smooth_inner(safe).smooth.tightened(MARGIN / 2), "safe"),)
    system = single_integrator(dim)
    controller = Controller(
        system, bridge.phases(keep=keep), box_inputs(bound, dim), ControllerOptions(cbf_gain=cbf_gain)
    )
    return simulate(controller, system, np.asarray(x0, dtype=float), bridge.deadlines[-1], 1e-3)


def direct_run(safe: Set, target: Ball, x0, t_final: float = 8.0) -> Trajectory:
    system = single_integrator(2)
    phases = [
        Phase(
            0.0,
            t_final,
            (KeepTask(smooth_inner(safe).smooth.tightened(MARGIN / 2), "safe"),),
            (ReachTask(target.tightened(MARGIN), t_final, "target", target),),
        )
    ]
    return simulate(Controller(system, phases, box_inputs(5.0)), system, np.asarray(x0, float), t_final, 1e-3)


def assert_bridged_run_meets_the_chain(bridge: Bridge, safe: Set, target: Set, traj: Trajectory) -> float:
    """Never leaves the exact safe set, reaches each set by its deadline and the exact target; returns reach time."""
    assert np.all(safe.value(traj.x) <= 0.0), f"left the safe set: h = {safe.value(traj.x).max():.3g}"
    for k in range(1, len(bridge.sets)):
        after = traj.t >= bridge.deadlines[k - 1] - 1e-12
        hit = np.nonzero(after & (bridge.sets[k].value(traj.x) <= -MARGIN + 1e-9))[0]
        assert hit.size and traj.t[hit[0]] <= bridge.deadlines[k] + 1e-12, f"set {k} not reached by its deadline"
    inside = np.nonzero(target.value(traj.x) <= 0.0)[0]
    assert inside.size, "the exact target is never reached"
    assert traj.t[inside[0]] < bridge.deadlines[-1]
    assert float(target.value(traj.x[-1])) < 0.0  # and it is still inside at the end
    return float(traj.t[inside[0]])


def test_ball_obstacle_closed_loop_direct_stalls_on_axis_bridge_reaches(plans):
    bridge, safe = plans["one"]
    target = CASES["one"][2]
    # without bridging, from the symmetry axis: stuck on the disk's boundary, target never reached
    direct = direct_run(safe, target, (-4.0, 0.0))
    assert target.value(direct.x).min() > 4.0
    assert np.linalg.norm(direct.x[-1]) == pytest.approx(1.5, abs=0.1) and direct.x[-1][0] < 0.0
    # with the bridge: from the brief's start and from the axis
    for x0 in ((-4.0, 0.2), (-4.0, 0.0)):
        b = (
            bridge
            if x0 == (-4.0, 0.2)
            else plan_bridge(np.array(x0), target, safe, window=(0.0, 8.0), input_limits=box_inputs(5.0))
        )
        reach = assert_bridged_run_meets_the_chain(b, safe, target, closed_loop(b, safe, 5.0, x0))
        assert reach < 8.0


def test_wall_traps_direct_controller_and_bridge_frees_it(plans):
    bridge, safe = plans["wall"]
    target = CASES["wall"][2]
    direct = direct_run(safe, target, (-4.0, 0.2), t_final=10.0)
    assert target.value(direct.x).min() > 4.0  # trapped in front of the wall
    assert direct.x[-1][0] == pytest.approx(-0.5, abs=0.1)
    assert_bridged_run_meets_the_chain(bridge, safe, target, closed_loop(bridge, safe, 5.0, (-4.0, 0.2)))


# ------------------------------------------------- (d) two obstacles and 3-D
def test_two_obstacles_closed_loop(plans):
    bridge, safe = plans["two"]
    assert_bridged_run_meets_the_chain(bridge, safe, CASES["two"][2], closed_loop(bridge, safe, 5.0, (-4.0, 0.2)))


def test_three_dimensional_closed_loop(plans):
    bridge, safe = plans["3d"]
    assert bridge.path.shape[1] == 3
    traj = closed_loop(bridge, safe, 5.0, (-4.0, 0.2, 0.1))
    assert_bridged_run_meets_the_chain(bridge, safe, CASES["3d"][2], traj)


@pytest.mark.parametrize("seed", range(8))
def test_random_obstacle_fields(seed):
    """Three disjoint disks in a box, start and target in free space: a bridge exists and is sound."""
    rng = np.random.default_rng(100 + seed)
    centres: list[np.ndarray] = []
    radii: list[float] = []
    while len(centres) < 3:
        c, r = rng.uniform(-3.0, 3.0, 2), float(rng.uniform(0.5, 1.2))
        if all(np.linalg.norm(c - c2) > r + r2 + 1.0 for c2, r2 in zip(centres, radii)):
            centres.append(c)
            radii.append(r)
    safe = Intersection([Box([-5, -5], [5, 5])] + [Complement(Ball(c, r)) for c, r in zip(centres, radii)])

    def free_point() -> np.ndarray:
        while True:
            p = rng.uniform(-4.2, 4.2, 2)
            if -float(safe.value(p)) >= 0.6:
                return p

    start, goal = free_point(), free_point()
    target = Ball(goal, 0.4)
    bridge = plan_bridge(start, target, safe, window=(0.0, 60.0), input_limits=box_inputs(5.0))
    for ball in bridge_balls(bridge):
        assert np.all(safe.value(uniform_in_ball(rng, ball.center, ball.radius, 2000)) <= -bridge.clearance + 1e-9)
    for k in range(1, len(bridge.sets)):
        w = bridge.witnesses[k - 1]
        assert max(float(bridge.sets[k - 1].value(w)), float(bridge.sets[k].value(w))) <= -2 * MARGIN + 1e-9
    assert float(bridge.sets[0].value(start)) <= -MARGIN
    assert bridge.sets[-1] is target


# ------------------------------------------------------- (f) scenario 3
def test_scenario3_leg_closed_loop_reaches_exact_c2(plans):
    bridge, safe = plans["scenario3"]
    traj = closed_loop(bridge, safe, 7.0, (-1.5, 1.5), cbf_gain=5.0)
    reach = assert_bridged_run_meets_the_chain(bridge, safe, C2, traj)
    assert reach < 2.0
    # the chain runs through the corridor between the disk and the square's top side
    for ball in bridge_balls(bridge):
        assert 1.0 < ball.center[1] < 2.0


# ------------------------------------------------------------ phases, API
def test_phases_follow_the_paper_chain(plans):
    bridge, safe = plans["one"]
    keep = (KeepTask(smooth_inner(safe).smooth.tightened(MARGIN / 2), "safe"),)
    phases = bridge.phases(keep=keep, label_prefix="b", hold_until=9.0)
    n = len(bridge.sets)
    assert len(phases) == n  # n - 1 chain phases and one hold phase
    for k, phase in enumerate(phases[:-1], start=1):
        assert (phase.start, phase.end) == (bridge.deadlines[k - 1], bridge.deadlines[k])
        assert phase.keep[0] is keep[0]
        held = phase.keep[1].region
        assert isinstance(held, Ball) and held.radius == pytest.approx(bridge.sets[k - 1].radius - MARGIN / 2)
        (reach,) = phase.reach
        assert reach.deadline == bridge.deadlines[k]
        assert reach.target.radius == pytest.approx(bridge.sets[k].radius - MARGIN)
        assert reach.goal is (bridge.target if k == n - 1 else bridge.sets[k])
    hold = phases[-1]
    assert (hold.start, hold.end) == (8.0, 9.0) and not hold.reach
    assert hold.keep[-1].region.radius == pytest.approx(0.5 - MARGIN / 2)
    with pytest.raises(BridgeError, match="smallest overlap"):
        bridge.phases(margin=bridge.min_overlap)
    with pytest.raises(BridgeError, match="keep set 'tiny'"):
        bridge.phases(keep=(KeepTask(Ball([-4.0, 0.2], 0.5), "tiny"),))


def test_deterministic():
    a, _ = plan_case("two")
    b, _ = plan_case("two")
    assert a.deadlines == b.deadlines
    assert np.array_equal(a.path, b.path)
    for s, t in zip(a.sets, b.sets):
        assert np.array_equal(s.center, t.center) and s.radius == t.radius


def test_describe_lists_the_chain(plans):
    bridge, _ = plans["one"]
    text = bridge.describe()
    for s, d in zip(bridge.sets[1:], bridge.deadlines[1:]):
        assert f"radius {s.radius:.4f}" in text and f"reach by {d:.4f}" in text
    assert len(text.splitlines()) == len(bridge.sets) + 1


def test_refusals():
    safe = one_obstacle()
    target = Ball([4, 0], 0.5)
    U = box_inputs(5.0)
    with pytest.raises(BridgeError, match=r"the start \[0.5, 0.0\] is 1 outside the safe set"):
        plan_bridge(np.array([0.5, 0.0]), target, safe, window=(0, 8), input_limits=U)  # start in the obstacle
    with pytest.raises(BridgeError, match="does not meet the safe region"):
        plan_bridge(np.array([-4.0, 0.0]), Ball([0.0, 0.0], 0.5), safe, window=(0, 8), input_limits=U)
    closed = Intersection([Box([-5, -5], [5, 5]), Complement(Box([-0.5, -6.0], [0.5, 6.0]))])
    with pytest.raises(BridgeError, match="no collision-free path"):
        plan_bridge(np.array([-4.0, 0.0]), target, closed, window=(0, 8), input_limits=U)
    with pytest.raises(BridgeError, match="must exceed margin"):
        plan_bridge(np.array([-4.0, 0.0]), target, safe, window=(0, 8), input_limits=U, overlap=0.05)
    with pytest.raises(BridgeError, match="window"):
        plan_bridge(np.array([-4.0, 0.0]), target, safe, window=(8, 0), input_limits=U)


def test_a_safe_set_whose_h_overstates_the_distance_is_caught():
    class Overstated(Set):
        """A disk obstacle whose h is five times the distance: not distance-like."""

        def __init__(self, centre, radius):
            self.ball = Ball(centre, radius)

        @property
        def dim(self) -> int:
            return 2

        def value(self, x):
            return 5.0 * self.ball.value(x)

        def gradient(self, x):
            return 5.0 * self.ball.gradient(x)

    safe = Intersection([Box([-5, -5], [5, 5]), Complement(Overstated([0, 0], 1.5))])
    with pytest.raises(BridgeError, match="not distance-like"):
        plan_bridge(np.array([-4.0, 0.2]), Ball([4, 0], 0.5), safe, window=(0, 100), input_limits=box_inputs(5.0))


def test_draw_bridge_uses_the_given_axes(plans):
    from matplotlib.figure import Figure

    bridge, _ = plans["one"]
    fig = Figure()
    ax = fig.add_subplot()
    artists = draw_bridge(ax, bridge)
    n_balls = sum(isinstance(s, Ball) for s in bridge.sets)
    assert len(ax.patches) == n_balls
    assert all(p.get_linestyle() == "--" for p in ax.patches)
    path_line = ax.lines[0]
    assert path_line.get_linestyle() == ":" and np.allclose(path_line.get_xydata(), bridge.path)
    assert len(artists) == n_balls + 2
    with pytest.raises(ValueError, match="2-D"):
        draw_bridge(ax, plans["3d"][0])


def test_segments_are_checked_in_one_batch_as_one_by_one():
    # SearchGrid.segments_ok samples every segment at half the grid spacing in one call of the safe
    # set; each segment's verdict is that of its own samples (np.linspace, the definition)
    from stlqp.core.grid import grid_points
    from stlqp.plan.gridsearch import SearchGrid, safe_depth
    from stlqp.sets.base import Complement
    from stlqp.sets.nonsmooth import Intersection

    safe = Intersection((Complement(Ball([0.0, 0.0], 1.0)), Complement(Ball([2.5, 1.0], 0.7))))
    nodes, spacing, shape = grid_points(np.array([-3.0, -3.0]), np.array([4.0, 4.0]), 25)
    ends = (np.array([-2.5, -2.5]), 0.3, np.array([3.5, 3.0]), 0.3)
    grid = SearchGrid.build(safe, nodes, safe_depth(safe, nodes), spacing, shape, ends, 0.2)
    rng = np.random.default_rng(5)
    a, b = rng.uniform(-3.0, 4.0, size=(200, 2)), rng.uniform(-3.0, 4.0, size=(200, 2))
    b[:5] = a[:5]  # zero-length segments: their two samples coincide
    for required in (0.0, 0.2, 0.5):
        batch = grid.segments_ok(a, b, required)
        for i in range(a.shape[0]):
            count = max(2, math.ceil(float(np.linalg.norm(b[i] - a[i])) / (0.5 * spacing)) + 1)
            pts = a[i] + np.linspace(0.0, 1.0, count)[:, None] * (b[i] - a[i])
            alone = bool(np.all(safe_depth(safe, pts) >= grid.threshold(pts, required) - 1e-12))
            assert batch[i] == alone == grid.segment_ok(a[i], b[i], required), (i, required)
        assert 0 < batch.sum() < batch.size  # both verdicts occur
    assert grid.segments_ok(a[:0], b[:0], 0.2).shape == (0,)


def test_leg_segment_times_in_one_batch_are_the_one_line_definition():
    # chain.segment_times: per line x -> p, the midpoint rule of ds / v over max(16, min(400, ceil(L / 0.01)))
    # cells, v = speed inwards and min(speed, lam depth / rate) outwards of the held set tightened by m_half
    from stlqp.plan.chain import segment_times

    kept = Ball([0.0, 0.0], 2.0)
    rng = np.random.default_rng(11)
    starts = rng.uniform(-1.5, 1.5, size=(40, 2))
    starts[0] = [1.0, 0.5]  # x = p: no time
    p = np.array([1.0, 0.5])
    for lam in (None, 1.0, 4.0):
        batch = segment_times(kept, 0.05, starts, p, 3.0, lam)
        for x, got in zip(starts, batch):
            length = float(np.linalg.norm(p - x))
            if length == 0.0:
                assert got == 0.0
                continue
            count = max(16, min(400, math.ceil(length / 0.01)))
            pts = x + ((np.arange(count) + 0.5) / count)[:, None] * (p - x)
            depth = np.maximum(-(np.linalg.norm(pts, axis=1) - 2.0 + 0.05), 0.0)
            rate = (pts / np.linalg.norm(pts, axis=1)[:, None]) @ ((p - x) / length)
            v = np.full(count, 3.0)
            if lam is not None:
                v = np.where(rate > 1e-12, np.minimum(v, lam * depth / np.maximum(rate, 1e-300)), v)
            want = math.inf if np.any(v <= 0.0) else float(np.sum((length / count) / v))
            assert got == pytest.approx(want, rel=1e-12), (x, lam)
    assert segment_times(kept, 0.05, starts[:1], p, 3.0, 1.0).tolist() == [0.0]


def test_a_window_short_of_the_cbf_bound_but_not_of_the_speed_alone_gets_an_uncertified_chain():
    # a wall in the way; the window holds the chain's leg times at the speed alone (each leg's length
    # over the speed), not its CBF-aware bound
    from stlqp.plan.bridging import BridgeError, plan_bridge
    from stlqp.sets.base import Complement
    from stlqp.sets.nonsmooth import Box, Intersection

    safe = Intersection((Box([-6.0, -6.0], [6.0, 6.0]), Complement(Box([-0.5, -3.0], [0.5, 3.0]))))
    target = Ball([4.0, 0.0], 0.8)
    limits = InputPolytope.box([-1.0, -1.0], [1.0, 1.0])
    free = plan_bridge([-4.0, 0.0], target, safe, window=(0.0, 100.0), input_limits=limits)
    travel = np.asarray(free.leg_lengths) / free.speed
    assert free.certified_time and free.minimal_time > travel.sum()
    window = (0.0, 0.5 * (free.minimal_time + float(travel.sum())))  # between the two
    with pytest.raises(BridgeError, match="too short"):
        plan_bridge([-4.0, 0.0], target, safe, window=window, input_limits=limits)
    used = plan_bridge([-4.0, 0.0], target, safe, window=window, input_limits=limits, speed_fallback=True)
    assert not used.certified_time and used.cbf_gain is None
    assert used.cbf_shortfall == pytest.approx(free.minimal_time - window[1], rel=1e-9)
    assert np.allclose(used.leg_times, travel, rtol=1e-9) and used.deadlines[-1] == window[1]
    assert len(used.sets) == len(free.sets) and "not certified in time" in used.describe()
    with pytest.raises(BridgeError, match="too short"):  # shorter than the speed alone: refused
        short = (0.0, 0.9 * float(travel.sum()))
        plan_bridge([-4.0, 0.0], target, safe, window=short, input_limits=limits, speed_fallback=True)


def test_uncertified_chains_only_when_the_spec_asks_for_them():
    # stlpy's MultiTarget with every leg at cbf_gain (leg_gains = false): two legs' chains fit only the
    # speed-alone times; "auto" (the default) refuses them (the direct schedule, noted), "uncertified" uses
    # them with their shortfall. With the default per-leg gains both are certified (docs/bridging.md, step 5)
    import dataclasses
    from pathlib import Path

    from stlqp.io.spec import load_spec
    from stlqp.pipeline import build, plan_runs

    default = load_spec(Path(__file__).resolve().parents[1] / "examples" / "stlpy_multitarget.toml")
    assert default.bridging == "uncertified" and default.leg_gains
    problem = dataclasses.replace(default, leg_gains=False)
    _, schedule = build(problem)
    (used,) = plan_runs(problem, schedule, problem.x0[:1])
    assert any(not bridge.certified_time for _, bridge in used.bridges)
    (refused,) = plan_runs(dataclasses.replace(problem, bridging="auto"), schedule, problem.x0[:1])
    assert all(bridge.certified_time for _, bridge in refused.bridges) and "too short" in refused.note
    (fast,) = plan_runs(default, schedule, problem.x0[:1])
    assert len(fast.bridges) == 2 and all(bridge.certified_time for _, bridge in fast.bridges)


def test_a_double_integrator_is_bridged_in_its_positions_when_uncertified_chains_are_asked_for():
    # stlpy's ReachAvoid for a double integrator from stlpy's start (1, 2): the straight way runs into
    # the obstacle; the chain is planned in the positions, its balls are sets of (x, y) (relative
    # degree 2), the velocity box is kept in every phase of it
    import dataclasses
    from pathlib import Path

    from stlqp.io.spec import load_spec
    from stlqp.pipeline import build, plan_runs, run
    from stlqp.sets.composed import OnCoordinates

    problem = load_spec(Path(__file__).resolve().parents[1] / "examples" / "stlpy_reach_avoid_di.toml")
    assert problem.bridging == "uncertified"
    _, schedule = build(problem)
    start = [(1.0, 2.0, 0.0, 0.0)]
    (plan,) = plan_runs(problem, schedule, start)
    assert plan.bridges and not plan.note
    chain = plan.phases[:-1]
    for phase in chain:
        assert {t.label for t in schedule.phases[0].keep} <= {t.label for t in phase.keep}  # obstacle, speed
        for task in phase.reach:
            assert isinstance(task.target, OnCoordinates) and task.target.coordinates == (0, 1)
    ((traj, rep),) = run(problem, start, 0.01, schedule=schedule, plans=[plan])
    assert rep.satisfied and rep.robustness > 0 and rep.qp.failures == 0
    # certified chains only ("auto"): this chain's legs have no certified bound (docs/method.md, Leg times
    # of relative degree 2), the phase stays direct with the reason, and the same start fails
    auto = dataclasses.replace(problem, bridging="auto")
    (direct,) = plan_runs(auto, schedule, start)
    assert not direct.bridges and direct.applicable and "not certified in time: leg" in direct.note
    ((_, rep_direct),) = run(auto, start, 0.01, schedule=schedule, plans=[direct])
    assert not rep_direct.satisfied


def test_second_order_positions_are_those_the_inputs_move_through_their_velocities():
    from stlqp.models.expression import expression_model
    from stlqp.plan.planning import second_order_positions
    from stlqp.sets.composed import OnCoordinates

    di = expression_model(
        ("x", "y", "vx", "vy"), ("ax", "ay"), ["vx", "vy", "0", "0"], [["0", "0"], ["0", "0"], ["1", "0"], ["0", "1"]]
    )
    goal = OnCoordinates(Ball([1.0, 1.0], 0.5), (0, 1), 4)
    phase = Phase(0.0, 5.0, (), (ReachTask(goal, 5.0, "goal"),))
    assert second_order_positions(di, phase) == (0, 1)
    # a set of a velocity is moved at first order, a set of x only with no way to move it: none
    assert (
        second_order_positions(
            di, Phase(0.0, 5.0, (), (ReachTask(OnCoordinates(Ball([0.0], 0.5), (2,), 4), 5.0, "v"),))
        )
        is None
    )
    # a single integrator (every coordinate moved at first order) and a nonlinear model: none
    si_phase = Phase(0.0, 5.0, (), (ReachTask(Ball([1.0, 1.0], 0.5), 5.0, "goal"),))
    assert second_order_positions(single_integrator(2), si_phase) is None
    assert second_order_positions(None, phase) is None
