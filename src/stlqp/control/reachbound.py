r"""Before any simulation: a certified *upper* bound on the time to reach each reach set under input limits.

Problem solved
--------------
The PT-CLF gains of a reach row guarantee its deadline only while the row
holds unrelaxed; far from the target the row asks for more ``dh/dt`` than the
input polytope has, the sound QP relaxes it by a slack, and Lemma 1 of Garg,
Arabi and Panagou (2022) with the slack actually used is all a run can claim
afterwards ([`stlqp.control.guarantees`][stlqp.control.guarantees]). This module
bounds the reach time in advance, slack included, by a comparison system
under saturation (docs/method.md, "Certified reach times under input limits").

For a reach row with ``h > 0`` the sound QP solves
``min 1/2 |v - v_ref|^2 + w (delta + delta^2/2)`` subject to
``c . v <= delta h - R(h)`` (``c = L_g h``, ``L_f h = 0``,
``R(h) = a1 h^g1 + a2 h^g2``), its keep rows and ``v`` in a box ``U``
(``v_ref``: 0, or the deep objective's reference, [`stlqp.control.objective`][stlqp.control.objective]).
Without keep rows its KKT conditions give ``v* = P_U(v_ref - mu c)`` with the
row's multiplier ``mu >= 0``; if that input satisfies every keep row it is the
solution with them too, which holds when every keep row holds all along the
path ``mu -> P_U(v_ref - mu c)`` (piecewise linear: checked at its kinks).
Unrelaxed, ``dh/dt <= -R(h)``; relaxed, ``w (1 + delta) = mu h`` so ``mu >= w / h``,
and since ``mu -> c . P_U(y - mu c)`` is nonincreasing (the projection is monotone),
``dh/dt <= -phi``, ``phi = -c . P_U(v_ref - (w/h) c)``. With ``q`` the least ``phi``
over the region the leg can visit, ``dh/dt <= -min(R(h), q)``; ``R`` increases,
so with ``R(h*) = q`` (``h* = h0`` when ``R(h0) <= q``) the set is reached within

    t <= (h0 - h*) / q + T(h*),      T(h*) = Lemma 1 from V(0) = h*, delta = 0

(exact for a single integrator under a box, where ``dh/dt = -min(R(h), q)``).

What the bound needs, each checked here (a leg that fails one gets the reason instead of a number):
a linear model whose input drives the set's coordinates directly (``S A = 0``),
an input box (or no limits), the sound formulation with slack, no nominal
policy, no row of relative degree 2, reach rows of one phase on disjoint inputs,
a known start (``x0`` for the first phase, else the target of the previous phase,
certified to be reached by its end), and no keep row that can be active on the
way. The region is ``{h <= h0}`` within the keep sets' boxes (``h`` does not
increase); the keep rows along the path and the least ``phi`` are taken at the
points of a grid over it, with the largest change between neighbouring points
as margin: a numerical certificate, not a symbolic proof. A keep row that
fails gives "not guaranteed: keep row X can block".
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control.controller import Controller, PhasePlan
from stlqp.control.feasibility import box_bounds, set_coordinates
from stlqp.control.fixedtime import FixedTimeGains, settling_time_with_slack
from stlqp.control.highorder import PredictedSet
from stlqp.control.objective import deep_reference
from stlqp.control.pruning import SpeedBound, disturbance_radius
from stlqp.control.rows import lie_values
from stlqp.core.kernel import ARRAY_OPS
from stlqp.core.text import format_time
from stlqp.data.phases import Phase
from stlqp.data.runs import Trajectory
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Set, Tightened
from stlqp.sets.batch import BallChains, ball_chains, point_values
from stlqp.sets.batch import values as batch_values
from stlqp.sets.composed import OnCoordinates

__all__ = ["LegBound", "leg_bounds", "phase_states", "comparison_time", "projected_inputs", "GRID_POINTS"]

#: Grid points per axis of the region of a leg, by the number of the set's coordinates.
GRID_POINTS = {1: 2001, 2: 161, 3: 49}


@dataclass(frozen=True)
class LegBound:
    """The certified bound on the reach time of one reach row of one phase (module docstring).

    Attributes
    ----------
    task : str
        ``"A by 8"``.
    phase : tuple of float
        ``(start, end)`` of the phase.
    deadline : float
    start_value : float
        ``h0``: the largest ``h`` at the phase start (``nan`` when not known).
    rate : float
        ``q``: the least decrease of ``h`` the input polytope guarantees where the row is relaxed (``nan``
        when not computed; ``inf`` without input limits).
    switch_value : float
        ``h*``: below it the PT-CLF row holds unrelaxed (``nan`` when not computed).
    reach_by : float
        The time by which the target is certainly reached (``inf`` when not certified).
    reason : str
        Empty when certified, else why not (``"keep row 'free' can block"``).
    earlier : bool
        The target was certified reached in an earlier phase (the row only holds it).
    """

    task: str
    phase: tuple[float, float]
    deadline: float
    start_value: float
    rate: float
    switch_value: float
    reach_by: float
    reason: str = ""
    earlier: bool = False

    @property
    def certified(self) -> bool:
        """A finite bound holds."""
        return not self.reason and math.isfinite(self.reach_by)

    @property
    def holds(self) -> bool:
        """Certified, and by the deadline."""
        return self.certified and self.reach_by <= self.deadline * (1.0 + 1e-12)

    def describe(self) -> str:
        """One line for ``stlqp check``."""
        if not self.certified:
            return f"'{self.task}' (phase from {format_time(self.phase[0])}): not guaranteed: {self.reason}"
        if self.earlier:
            how = "reached in an earlier phase"
        elif math.isinf(self.rate) or self.switch_value >= self.start_value:
            how = f"from h = {self.start_value:.3g} the PT-CLF row holds unrelaxed"
        else:
            how = (
                f"from h = {self.start_value:.3g} the inputs bring h down at {self.rate:.3g} or faster "
                f"to {self.switch_value:.3g}, then the PT-CLF row holds unrelaxed"
            )
        verdict = "by the deadline" if self.holds else "AFTER the deadline"
        return f"'{self.task}': certainly reached by t = {self.reach_by:.4g} ({how}), {verdict}"

    def to_dict(self) -> dict:
        """JSON-safe dictionary (``report.json`` ``runs[i].certified``)."""
        from stlqp.core.jsonsafe import jsonable

        return jsonable(
            {
                "task": self.task,
                "phase": list(self.phase),
                "deadline": self.deadline,
                "start_value": None if math.isnan(self.start_value) else self.start_value,
                "rate": None if math.isnan(self.rate) else self.rate,
                "switch_value": None if math.isnan(self.switch_value) else self.switch_value,
                "reach_by": self.reach_by,
                "certified": self.certified,
                "holds": self.holds,
                "reason": self.reason,
                "text": self.describe(),
            }
        )


def comparison_time(gains: FixedTimeGains, start_value: float, rate: float) -> tuple[float, float]:
    """``(t, h*)``: the time of ``h' = -min(R(h), rate)`` from ``start_value`` to 0 (module docstring).

    ``R(h) = a1 h^g1 + a2 h^g2``; ``rate = inf`` means no saturation. Exact for that comparison system.
    """
    h0 = float(start_value)
    if h0 <= 0.0:
        return 0.0, 0.0

    def pull(h: float) -> float:
        return gains.a1 * h**gains.gamma1 + gains.a2 * h**gains.gamma2

    if not math.isfinite(rate) or pull(h0) <= rate:
        return settling_time_with_slack(gains.a1, gains.a2, gains.mu, 0.0, initial_value=h0), h0
    low, high = 0.0, h0  # R(low) <= rate < R(high)
    for _ in range(200):
        mid = 0.5 * (low + high)
        if pull(mid) <= rate:
            low = mid
        else:
            high = mid
        if high - low <= 1e-14 * h0:
            break
    switch = low
    return (h0 - switch) / rate + settling_time_with_slack(
        gains.a1, gains.a2, gains.mu, 0.0, initial_value=switch
    ), switch


def _box_of(region: Set, coords: Sequence[int]) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """A bounding box of ``region`` on ``coords`` (``None`` when not known or not finite)."""
    inner, index = region, list(coords)
    while isinstance(inner, (Tightened, OnCoordinates)):
        if isinstance(inner, OnCoordinates):
            positions = {c: i for i, c in enumerate(inner.coordinates)}
            index = [positions[c] for c in index]
            inner = inner.inner
        else:
            inner = inner.base
    box = inner.bounding_box()
    if box is None:
        return None
    lower, upper = (np.asarray(v, dtype=float)[index] for v in box)
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        return None
    return lower, upper


@dataclass(frozen=True)
class _Start:
    """Where the state can be at a phase start: one state, or a box of a target's coordinates."""

    point: NDArray[np.float64] | None = None
    box: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    coords: tuple[int, ...] = ()


def _start_key(start: _Start) -> tuple:
    """What identifies ``start`` exactly (bytes of its arrays), for the memo of ``leg_bounds``."""
    point = None if start.point is None else start.point.tobytes()
    box = None if start.box is None else (start.box[0].tobytes(), start.box[1].tobytes())
    return point, box, start.coords


def leg_bounds(
    controller: Controller,
    x0: ArrayLike,
    states: Mapping[int, ArrayLike] | None = None,
    *,
    memo: dict[tuple, LegBound] | None = None,
) -> tuple[LegBound, ...]:
    """The [`LegBound`][stlqp.control.reachbound.LegBound] of every reach row of every phase, from ``x0``.

    Parameters
    ----------
    controller : Controller
        Its phases, model, input limits and options.
    x0 : array_like
        The initial state.
    states : mapping int -> array_like, optional
        Per phase index, the state at its start (a run's, for the run-time guarantee); phases not given
        start from the previous phase's certified target.
    memo : dict, optional
        Bounds already computed with this ``controller``, by phase, row and start; filled here. A bound
        depends on nothing else, so the calls of one controller can share one (a report bounds each run
        from ``x0`` and from its phase starts: the first phase's legs and the legs from a previous
        target are the same in both, and in every run).
    """
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    out: list[LegBound] = []
    previous: list[tuple[int, Set, _Start]] = []  # the previous phase's legs: index in out, target, start
    for k, phase in enumerate(controller.phases):
        plan = controller.plan(k)
        n_keep = plan.layout.n_keep
        given = None if states is None or k not in states else np.asarray(states[k], dtype=float).reshape(-1)
        current: list[tuple[int, Set, _Start]] = []
        for j, task in enumerate(phase.reach):
            label = f"{task.label} by {format_time(task.deadline)}"
            target = plan.sets[n_keep + j]
            earlier = next((p for p in previous if out[p[0]].task == label), None)
            before = None if earlier is None else out[earlier[0]]
            if given is not None:
                start = _Start(point=given)
            elif k == 0:
                start = _Start(point=x0)
            elif earlier is not None and before is not None and before.certified and before.reach_by <= before.phase[1]:
                reason = _blocked_by_setup(controller, plan, j)  # the row holds the target: a CBF row
                current.append((len(out), target, _Start()))
                out.append(
                    LegBound(
                        label,
                        (phase.start, phase.end),
                        task.deadline,
                        0.0,
                        math.nan,
                        math.nan,
                        math.inf if reason else before.reach_by,
                        reason,
                        earlier=True,
                    )
                )
                continue
            elif earlier is not None:
                start = earlier[2]  # still on the way: h is no larger than at the earlier phase's start
            else:
                start = _previous_target([(out[i], t, s) for i, t, s in previous], phase.start)
            current.append((len(out), target, start))
            key = (k, j, *_start_key(start))
            leg = memo.get(key) if memo is not None else None
            if leg is None:
                leg = _leg(controller, plan, j, label, target, start)
                if memo is not None:
                    memo[key] = leg
            out.append(leg)
        for i, _, _ in previous:  # a leg not done by its phase's end holds by the next phase's bound
            leg = out[i]
            if leg.certified and leg.reach_by > leg.phase[1]:
                after = next((out[c] for c, _, _ in current if out[c].task == leg.task), None)
                if after is None or not after.certified:
                    reason = after.reason if after is not None else "it is not done when its phase ends"
                    out[i] = replace(leg, reach_by=math.inf, reason=f"after {format_time(leg.phase[1])}: {reason}")
                else:
                    out[i] = replace(leg, reach_by=after.reach_by)
        previous = current
    for i, _, _ in previous:  # the last phase's legs have no next phase
        leg = out[i]
        if leg.certified and leg.reach_by > leg.phase[1]:
            out[i] = replace(
                leg,
                reach_by=math.inf,
                reason=f"the bound {leg.reach_by:.4g} is after its phase ends at {format_time(leg.phase[1])} "
                "(the row stops then)",
            )
    return tuple(out)


def phase_states(phases: Sequence[Phase], traj: Trajectory) -> dict[int, NDArray[np.float64]]:
    """Per phase the run entered, its state at the phase start (for [`leg_bounds`][stlqp.control.reachbound.leg_bounds]
    at run time)."""
    out = {}
    for k, phase in enumerate(phases):
        if phase.start > traj.t[-1]:
            break
        out[k] = traj.x[min(int(np.searchsorted(traj.t, phase.start)), len(traj.t) - 1)]
    return out


def _previous_target(previous: Sequence[tuple[LegBound, Set, _Start]], start: float) -> _Start:
    """The box of a target the previous phase certainly reached by its end (``start``), or no start."""
    for leg, target, _ in previous:
        if leg.certified and leg.reach_by <= leg.phase[1] and leg.phase[1] >= start:
            coords = set_coordinates(target, target.dim)
            box = _box_of(target, coords)
            if box is not None:
                return _Start(box=box, coords=coords)
    return _Start()


def _blocked_by_setup(controller: Controller, plan: PhasePlan, j: int) -> str:
    """Why nothing can be certified for reach row ``j`` of ``plan`` whatever the start ("" when it can)."""
    opt = controller.options
    system = controller.system
    n_keep = plan.layout.n_keep
    target = plan.sets[n_keep + j]
    if opt.formulation != "sound" or opt.strict:
        return f"the {opt.formulation}{' strict' if opt.strict else ''} formulation has no slack to analyse"
    if controller.nominal is not None:
        return "a nominal policy's reference input"
    if system.linear is None:
        return "the model is not linear"
    if isinstance(target, PredictedSet):
        return "a reach row of relative degree 2 (on its predicted set)"
    if any(plan.rows.order(i) == 2 for i in range(n_keep)):
        return "a keep row of relative degree 2"
    if opt.sample_period is not None and n_keep:
        return "inter-sample margins on the keep rows"
    A, B = system.linear
    coords = list(set_coordinates(target, system.state_dim))
    if np.any(A[coords]):
        return "the input drives the set's coordinates through the drift (relative degree 2)"
    limits = controller.input_limits
    if limits.A.shape[0] and box_bounds(limits) is None:
        return "the input polytope is not a box"
    box = box_bounds(limits) if limits.A.shape[0] else None
    acting = np.flatnonzero(np.any(B[coords] != 0.0, axis=0))
    if box is not None and np.any(np.minimum(box[1], -box[0])[acting] <= 0.0):
        return "an input acting on the set cannot push both ways (0 is not inside its limits)"
    for other in range(len(plan.phase.reach)):
        if other == j:
            continue
        theirs = list(set_coordinates(plan.sets[n_keep + other], system.state_dim))
        shared = np.any(B[coords] != 0.0, axis=0) & np.any(B[theirs] != 0.0, axis=0)
        if np.any(shared):
            return f"reach rows '{plan.phase.reach[j].label}' and '{plan.phase.reach[other].label}' share inputs"
    for i in range(n_keep):
        if not set(set_coordinates(plan.sets[i], system.state_dim)) <= set(coords):
            return f"keep row '{plan.labels[i]}' can block (it depends on coordinates the leg does not bound)"
    return ""


def _leg(controller: Controller, plan: PhasePlan, j: int, label: str, target: Set, start: _Start) -> LegBound:
    """The bound of reach row ``j`` of phase ``k`` from ``start`` (module docstring)."""
    phase = plan.phase
    task = phase.reach[j]
    span = (phase.start, phase.end)

    def refused(reason: str, h0: float = math.nan) -> LegBound:
        return LegBound(label, span, task.deadline, h0, math.nan, math.nan, math.inf, reason)

    reason = _blocked_by_setup(controller, plan, j)
    if reason:
        return refused(reason)
    system = controller.system
    n = system.state_dim
    coords = set_coordinates(target, n)
    box_p = _box_of(target, coords)
    if box_p is None:
        return refused("the target is not bounded")
    if start.point is not None:
        h0 = float(target.value(start.point))
        start_box = (start.point[list(coords)], start.point[list(coords)])
    elif start.box is not None and set(start.coords) == set(coords) and target.convex:
        order = [start.coords.index(c) for c in coords]
        start_box = (start.box[0][order], start.box[1][order])
        corners = np.array(np.meshgrid(*[(lo, hi) for lo, hi in zip(*start_box)], indexing="ij")).reshape(
            len(coords), -1
        )
        points = np.zeros((corners.shape[1], n))
        points[:, list(coords)] = corners.T
        h0 = float(np.max(target.value(points)))  # h convex: its largest value on a box is at a corner
    else:
        return refused(
            f"where the state is at t = {format_time(phase.start)} is not known in advance "
            "(no target of the previous phase is certainly reached by then)"
        )
    if not math.isfinite(h0):
        return refused("h of the target is not finite at the start")
    gains = plan.gains[j]
    if h0 <= 0.0:
        return LegBound(label, span, task.deadline, h0, math.nan, 0.0, phase.start)
    o = controller.options
    speed = (
        SpeedBound(
            plan.rows.system, controller.input_limits, disturbance_radius(o.disturbance_bound, o.disturbance_norm, n)
        )
        if controller.objective != "deep"
        else None
    )
    grid = _grid(target, coords, box_p, start_box, h0, plan, n, speed)
    if grid is None:
        return refused("the target's h has no known bound on its slope, so the region of the leg is not bounded", h0)
    rate, why = _rate(controller, plan, j, grid, h0)
    if why:
        return refused(why, h0)
    time, switch = comparison_time(gains, h0, rate)
    reach_by = phase.start + time  # after the phase end: resolved by the next phase (leg_bounds)
    return LegBound(label, span, task.deadline, h0, rate, switch, reach_by)


def _slope_floor(region: Set) -> float | None:
    """A lower bound on ``|grad h|`` outside ``region``: 1 for a ball or half-space, ``a_min / a_max`` for an
    ellipse (``docs/method.md``, Conventions), else ``None``."""
    from stlqp.sets.smooth import Ball, Ellipse, Halfspace

    while isinstance(region, (Tightened, OnCoordinates)):
        region = region.base if isinstance(region, Tightened) else region.inner
    if isinstance(region, (Ball, Halfspace)):
        return 1.0
    if isinstance(region, Ellipse):
        return float(np.min(region.semi_axes) / np.max(region.semi_axes))
    return None


def _grow_convex(
    target: Set,
    coords: tuple[int, ...],
    box_p: tuple[NDArray[np.float64], NDArray[np.float64]],
    start_box: tuple[NDArray[np.float64], NDArray[np.float64]],
    h0: float,
    n: int,
) -> float | None:
    """How far to grow the target's box so that ``h > h0`` on the boundary of the grown box (and the starts').

    For a convex ``h`` the convex set ``{h <= h0}`` meets the box's inside (the target) and not its boundary,
    so it lies inside. Checked at grid points of the boundary; ``None`` when ``h`` is not convex or no
    growth up to ``1000 h0`` does it.
    """
    if not target.convex:
        return None
    count = GRID_POINTS[len(coords)]
    grow = h0
    while grow <= 1000.0 * h0:
        lower = np.minimum(box_p[0] - grow, start_box[0])
        upper = np.maximum(box_p[1] + grow, start_box[1])
        axes = [np.linspace(lo, hi, count) for lo, hi in zip(lower, upper)]
        faces = []
        for axis in range(len(coords)):
            for side in (lower[axis], upper[axis]):
                mesh = np.meshgrid(*[[side] if a == axis else axes[a] for a in range(len(coords))], indexing="ij")
                faces.append(np.stack([v.reshape(-1) for v in mesh], axis=1))
        points = np.concatenate(faces)
        states = np.zeros((points.shape[0], n))
        states[:, list(coords)] = points
        with np.errstate(all="ignore"):
            values = np.asarray(target.value(states), dtype=float)
        if np.all(values > h0):
            return grow
        grow *= 2.0
    return None


@dataclass(frozen=True)
class _Part:
    """What a keep row sees on the sub-grid it is evaluated on (``_grid``): flat arrays over ``shape``."""

    index: tuple[slice, ...]  # the sub-grid in the grid's index space
    shape: tuple[int, ...]
    tested: NDArray[np.bool_]  # (size,) the points tested (the sub-grid without its one-point rim, unless a grid edge)
    h: NDArray[np.float64]
    lf: NDArray[np.float64]
    lg: NDArray[np.float64]  # (m, size)


@dataclass(frozen=True)
class _Grid:
    """States on a grid over the leg's region, with what the rows see there."""

    states: NDArray[np.float64]  # (N, n)
    shape: tuple[int, ...]
    h: NDArray[np.float64]  # the target's h
    lg: NDArray[np.float64]  # (m, N) the target's L_g h
    keep: list[_Part]  # per keep row that can be active somewhere on the grid
    inside: NDArray[np.bool_]  # in {h <= h0} and the keep sets
    relevant: NDArray[np.bool_]  # within one cell of those (for the margins)
    keep_rows: tuple[int, ...] = ()  # the phase's keep rows in ``keep`` (the others are inactive on the whole grid)


#: Grid cells per axis of a tile (``_grid``): a keep row is evaluated only on the tiles where it can be active.
TILE_CELLS = {1: 100, 2: 8, 3: 6}


def _grid(
    target: Set,
    coords: tuple[int, ...],
    box_p: tuple[NDArray[np.float64], NDArray[np.float64]],
    start_box: tuple[NDArray[np.float64], NDArray[np.float64]],
    h0: float,
    plan: PhasePlan,
    n: int,
    speed: SpeedBound | None = None,
) -> _Grid | None:
    """The grid over ``{h <= h0}`` (the target's box grown by ``h0 / |grad h|_min``, or until ``h > h0`` on
    its boundary for a convex ``h``) and the starts.

    With ``speed`` (the objective is not ``deep``, whose reference weighs every keep row) and a linear
    model, a keep row that no admissible input can make active on a box is left out of it: with ``c``
    the box's centre, ``R`` its half diagonal, ``L`` the set's gradient bound and ``S`` a bound of
    ``|f + g u|`` over the box and the inputs (``stlqp.control.pruning.SpeedBound``),
    ``L_f h + L_g h u + lam h <= L S + lam (h(c) + L R) < 0`` there, so the row holds along the QP's
    whole path at every state of the box and the keep set contains it. The test runs on the whole grid's
    box, then on tiles of ``TILE_CELLS`` cells per axis (neighbouring tiles share their boundary points,
    so every cell lies in one tile's box); a row is evaluated and tested only on the smallest sub-grid
    that holds its tiles where it can be active, plus one point around for the margins (a field of 1,000
    obstacles costs about what the obstacles near the leg cost).
    """
    if len(coords) not in GRID_POINTS:
        return None
    slope = _slope_floor(target)
    grow = h0 / slope if slope is not None else _grow_convex(target, coords, box_p, start_box, h0, n)
    if grow is None:
        return None
    lower = np.minimum(box_p[0] - grow, start_box[0])
    upper = np.maximum(box_p[1] + grow, start_box[1])
    for i in range(plan.layout.n_keep):  # the state stays in every keep set
        kept = _box_of(plan.sets[i], coords)
        if kept is not None:
            lower, upper = np.maximum(lower, kept[0]), np.minimum(upper, kept[1])
    count = GRID_POINTS[len(coords)]
    axes = [np.linspace(lo, hi, count) for lo, hi in zip(lower, upper)]
    mesh = np.meshgrid(*axes, indexing="ij")
    shape = mesh[0].shape
    states = np.zeros((mesh[0].size, n))
    for c, axis_values in zip(coords, mesh):
        states[:, c] = axis_values.reshape(-1)
    rows = list(range(plan.layout.n_keep))
    whole = tuple(slice(0, count) for _ in coords)
    boxes: list[tuple[slice, ...]] = [whole] * len(rows)
    gain = plan.rows.options.cbf_gain
    if speed is not None and speed.drift_gain is not None and rows:  # a linear model: S grows by ||A|| |x - c|
        centre = np.zeros(n)
        centre[list(coords)] = (lower + upper) / 2.0
        radius = float(np.linalg.norm(upper - lower)) / 2.0
        reach = speed.at(centre.tolist()) + speed.drift_gain * radius
        with np.errstate(all="ignore"):
            at_centre = point_values([plan.sets[i] for i in rows], centre.tolist())
        rows = [i for i, v in zip(rows, at_centre) if not _inactive(plan.sets[i], v, radius, reach, gain)]
        found = _active_boxes([plan.sets[i] for i in rows], axes, coords, n, speed, gain)
        rows, boxes = [i for i, b in zip(rows, found) if b is not None], [b for b in found if b is not None]
    with np.errstate(all="ignore"):
        values = lie_values(ARRAY_OPS, [target], plan.rows.system, [states[:, c] for c in range(n)], [1])
    N = states.shape[0]
    grid_states = states.reshape(*shape, n)

    def full(v, size: int) -> NDArray[np.float64]:
        return np.broadcast_to(np.asarray(v, dtype=float), (size,)).copy()

    m = len(values.lg[0])
    h = full(values.h[0], N)
    lg = np.array([full(values.lg[0][c], N) for c in range(m)])
    inside_grid = (h <= h0).reshape(shape)
    keep: list[_Part] = []
    indices = [tuple(slice(max(t.start - 1, 0), min(t.stop + 1, count)) for t in tested) for tested in boxes]
    subs = [grid_states[index].reshape(-1, n) for index in indices]  # each row's sub-grid, one point around
    seen = _sub_grid_values([plan.sets[i] for i in rows], subs, plan.rows.system)
    for tested, index, sub, (h_i, lf_i, lg_i) in zip(boxes, indices, subs, seen):
        size = sub.shape[0]
        sub_shape = tuple(s.stop - s.start for s in index)
        mask = np.zeros(sub_shape, dtype=bool)
        mask[tuple(slice(t.start - s.start, t.stop - s.start) for s, t in zip(index, tested))] = True
        part = _Part(
            index,
            sub_shape,
            mask.reshape(-1),
            full(h_i, size),
            full(lf_i, size),
            np.array([full(lg_i[c], size) for c in range(m)]).reshape(m, size),
        )
        inside_grid[index] &= (part.h <= 0.0).reshape(sub_shape)  # elsewhere h < 0: the row is inactive there
        keep.append(part)
    inside = inside_grid.reshape(-1)
    relevant = _dilate(inside.reshape(shape)).reshape(-1)
    return _Grid(states, shape, h, lg, keep, inside, relevant, tuple(rows))


def _active_boxes(
    sets: Sequence[Set],
    axes: Sequence[NDArray[np.float64]],
    coords: tuple[int, ...],
    n: int,
    speed: SpeedBound,
    gain: float,
) -> list[tuple[slice, ...] | None]:
    """Per set, the smallest sub-grid (index slices) holding every tile where its keep row can be active
    (``_inactive`` on the tile's box fails), or ``None`` when it is inactive on every tile (``_grid``)."""
    count = axes[0].size
    cells = TILE_CELLS[len(coords)]
    starts = np.arange(0, count - 1, cells)
    stops = np.minimum(starts + cells, count - 1)  # inclusive last index: neighbouring tiles share it
    spans = np.meshgrid(*[np.arange(starts.size)] * len(coords), indexing="ij")
    tiles = np.stack([s.reshape(-1) for s in spans], axis=1)  # (T, d) tile numbers per axis
    lo = np.stack([a[starts[tiles[:, k]]] for k, a in enumerate(axes)], axis=1)
    hi = np.stack([a[stops[tiles[:, k]]] for k, a in enumerate(axes)], axis=1)
    centres = np.zeros((tiles.shape[0], n))
    centres[:, list(coords)] = (lo + hi) / 2.0
    radii = np.linalg.norm(hi - lo, axis=1) / 2.0
    assert speed.drift_gain is not None
    reach = np.array([speed.at(c) for c in centres.tolist()]) + speed.drift_gain * radii
    with np.errstate(all="ignore"):
        values = batch_values(sets, centres)  # (K, T)
    bounds = np.array([math.nan if s.gradient_bound is None else float(s.gradient_bound) for s in sets])
    inactive = _inactive_tiles(values, bounds, radii, reach, gain)
    out: list[tuple[slice, ...] | None] = []
    for row in inactive:
        active = tiles[~row]
        if not active.shape[0]:
            out.append(None)
            continue
        first, last = active.min(axis=0), active.max(axis=0)
        out.append(tuple(slice(int(starts[a]), int(stops[b]) + 1) for a, b in zip(first, last)))
    return out


def _sub_grid_values(
    sets: Sequence[Set], subs: Sequence[NDArray[np.float64]], system: ControlAffine
) -> list[tuple[Any, Any, list[Any]]]:
    """``(h, L_f h, L_g h)`` of each set on its own states (``subs``), the kernel's values on arrays.

    The balls under one chain of complements and tightenings are evaluated together
    ([`BallChains`][stlqp.sets.batch.BallChains] with one count per set): elementwise the same operations
    as each set's own formula and Lie derivatives on its states, so each set's slice is its own values
    (tests/test_reachbound.py compares the bounds). The others one by one."""
    n = system.state_dim
    out: list[tuple[Any, Any, list[Any]] | None] = [None] * len(sets)
    groups, rest = ball_chains(sets, n)
    for group in groups:
        counts = [subs[k].shape[0] for k in group]
        states = np.concatenate([subs[k] for k in group]) if group else np.zeros((0, n))
        with np.errstate(all="ignore"):
            family: Any = BallChains([sets[k] for k in group], counts)  # evaluates as its members
            v = lie_values(ARRAY_OPS, [family], system, [states[:, c] for c in range(n)], [1])
        stops = np.cumsum(counts).tolist()
        for k, start, stop in zip(group, [0, *stops[:-1]], stops):
            out[k] = (
                _slice(v.h[0], start, stop),
                _slice(v.lf[0], start, stop),
                [_slice(g, start, stop) for g in v.lg[0]],
            )
    for k in rest:
        sub = subs[k]
        with np.errstate(all="ignore"):
            v = lie_values(ARRAY_OPS, [sets[k]], system, [sub[:, c] for c in range(n)], [1])
        out[k] = (v.h[0], v.lf[0], list(v.lg[0]))
    return [o for o in out if o is not None]


def _slice(value: Any, start: int, stop: int) -> Any:
    """``value[start:stop]`` of an array over the stacked states (a constant stays itself)."""
    return value if np.ndim(value) == 0 else np.asarray(value)[start:stop]


def _inactive(region: Set, value: float, radius: float, speed: float, gain: float) -> bool:
    """``L S + lam (h(c) + L R) < 0`` with ``value = h(c)``: the keep row of ``region`` is inactive on the
    whole box (``_grid``)."""
    bound = region.gradient_bound
    if bound is None or not math.isfinite(speed):
        return False
    return bool(math.isfinite(value) and bound * speed + gain * (value + bound * radius) < 0.0)


def _inactive_tiles(
    values: NDArray[np.float64],
    bounds: NDArray[np.float64],
    radii: NDArray[np.float64],
    speed: NDArray[np.float64],
    gain: float,
) -> NDArray[np.bool_]:
    """``_inactive`` of many sets on many boxes: ``h`` at the boxes' centres ``(K, T)``, the sets' gradient
    bounds ``(K,)`` (NaN: none), the boxes' half diagonals and speed bounds ``(T,)``; shape ``(K, T)``."""
    L = bounds[:, None]
    with np.errstate(all="ignore"):
        test = L * speed[None, :] + gain * (values + L * radii[None, :]) < 0.0
    return np.isfinite(values) & np.isfinite(L) & np.isfinite(speed)[None, :] & test


def _dilate(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``mask`` grown by one grid cell along every axis and diagonal (a dilation by the ``3^d`` cube).

    The cube is the Minkowski sum of the segments ``{-1, 0, 1}`` along each axis, so the dilation is
    one along each axis in turn (the separable form; SciPy's ``ndimage``, a second to import on
    the way of ``stlqp check``, is not needed for it).
    """
    out = mask.copy()
    for axis in range(mask.ndim):
        grown = out.copy()
        lead = [slice(None)] * mask.ndim
        rest = [slice(None)] * mask.ndim
        lead[axis], rest[axis] = slice(1, None), slice(None, -1)
        grown[tuple(lead)] |= out[tuple(rest)]  # the neighbour before along the axis
        grown[tuple(rest)] |= out[tuple(lead)]  # the neighbour after
        out = grown
    return out


def _variation(values: NDArray[np.float64], shape: tuple[int, ...], mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Per grid point, the largest change of ``values`` to a neighbour along an axis, both in ``mask``
    (the margin for the states between the points; 0 where no neighbour is)."""
    v = np.where(mask, values, np.nan).reshape(shape)
    out = np.zeros(shape)
    for axis in range(len(shape)):
        a = np.moveaxis(v, axis, 0)
        o = np.moveaxis(out, axis, 0)  # a view: writes go to out
        with np.errstate(invalid="ignore"):
            diff = np.abs(a[1:] - a[:-1])
        diff = np.where(np.isfinite(diff), diff, 0.0)
        o[1:] = np.maximum(o[1:], diff)
        o[:-1] = np.maximum(o[:-1], diff)
    return out.reshape(-1)


def projected_inputs(
    reference: NDArray[np.float64],
    c: NDArray[np.float64],
    multiplier: ArrayLike,
    box: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
) -> NDArray[np.float64]:
    """``P_U(v_ref - mu c)`` per column (``U`` a box, or all of ``R^m`` for ``None``); ``mu = inf`` gives the limit.

    The QP's input where no keep row is active, with ``mu`` the reach row's multiplier (module docstring).
    """
    mu = np.asarray(multiplier, dtype=float)
    with np.errstate(invalid="ignore"):
        y = np.where(np.isinf(mu) & (c == 0.0), reference, reference - mu * c)
    if box is None:
        return y
    lower, upper = (v.reshape(-1, *([1] * (y.ndim - 1))) for v in box)
    return np.clip(y, lower, upper)


def _path(reference: NDArray[np.float64], c: NDArray[np.float64], box: tuple[NDArray, NDArray]) -> NDArray:
    """``P_U(v_ref - mu c)`` at ``mu = 0``, at every ``mu > 0`` where an input meets a bound, and at
    ``mu = inf``: shape ``(2 m + 2, m, N)``. Between these the path is linear in ``mu``."""
    lower, upper = (v.reshape(-1, 1) for v in box)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # c = 0 or tiny: no kink (inf, dropped)
        kinks = np.concatenate([(reference - lower) / c, (reference - upper) / c])  # (2m, N)
    kinks = np.where(np.isfinite(kinks) & (kinks > 0.0), kinks, 0.0)
    mus = np.concatenate([np.zeros((1, c.shape[1])), kinks, np.full((1, c.shape[1]), np.inf)])
    return np.stack([projected_inputs(reference, c, mu, box) for mu in mus])


def _rate(controller: Controller, plan: PhasePlan, j: int, grid: _Grid, h0: float) -> tuple[float, str]:
    """``(q, "")``, or ``(nan, reason)`` when a keep row can block or the inputs cannot decrease ``h``.

    A keep row cannot block where it holds all along the QP's path ``P_U(v_ref - mu c)``, ``mu >= 0``: the
    solution without keep rows then satisfies them, so it is the solution with them (module docstring).
    """
    opt = controller.options
    limits = controller.input_limits
    box = box_bounds(limits) if limits.A.shape[0] else None
    relevant = grid.relevant
    n_keep = len(grid.keep)
    m, N = grid.lg.shape
    reference = np.zeros((m, N))
    if controller.objective == "deep" and n_keep:
        if len(plan.phase.reach) > 1:
            return math.nan, "the deep objective couples the reach rows of the phase through its keep rows"
        # every keep row on the whole grid (no speed bound, _grid): its flat arrays are the grid's
        with np.errstate(all="ignore"):
            rows = deep_reference(
                ARRAY_OPS,
                [part.h for part in grid.keep] + [grid.h],
                [list(part.lg) for part in grid.keep] + [list(grid.lg)],
                n_keep,
                opt.deep_gain,
                opt.deep_spread,
            )
        reference = np.array([np.broadcast_to(np.asarray(v, dtype=float), (N,)) for v in rows])
    if n_keep:
        if box is None:
            return math.nan, f"keep row '{plan.labels[0]}' can block (no input limits: some input is always too large)"
        path = _path(reference, grid.lg, box).reshape(-1, m, *grid.shape)  # (K, m, grid)
        inside = grid.inside.reshape(grid.shape)
        near = relevant.reshape(grid.shape)
        states = grid.states.reshape(*grid.shape, -1)
        for i, part in zip(grid.keep_rows, grid.keep):
            on = path[(slice(None), slice(None), *part.index)].reshape(path.shape[0], m, -1)
            row = np.max(part.lf + np.einsum("kmn,mn->kn", on, part.lg), axis=0) + opt.cbf_gain * part.h  # <= 0
            margin = _variation(row, part.shape, near[part.index].reshape(-1))
            bad = part.tested & inside[part.index].reshape(-1) & ~(row <= -margin)
            if np.any(bad):
                where = states[part.index].reshape(-1, states.shape[-1])[np.flatnonzero(bad)[np.argmax(row[bad])]]
                point = ", ".join(f"{v:.3g}" for v in where)
                return (
                    math.nan,
                    f"keep row '{plan.labels[i]}' can block (it can be active on the way, e.g. at x = ({point}))",
                )
    outside = grid.inside & (grid.h > 0.0)
    if not np.any(outside):
        return math.inf, ""
    near = relevant & (grid.h > 0.0)  # the points of the minimum and their neighbours
    with np.errstate(divide="ignore"):
        lam = opt.slack_weight / grid.h[near]
    c = grid.lg[:, near]
    full = np.full(grid.h.shape, np.nan)
    full[near] = -np.sum(c * projected_inputs(reference[:, near], c, lam, box), axis=0)
    rate = float(np.min((full - _variation(full, grid.shape, near))[outside]))
    if not rate > 0.0:
        return math.nan, "the inputs cannot decrease h somewhere on the way (the least guaranteed rate is not positive)"
    return rate, ""
