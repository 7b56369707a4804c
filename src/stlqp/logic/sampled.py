r"""Sampled semantics: a formula that must hold at the instants ``t_k = k T`` only, planned for a continuous robot.

Problem solved
--------------
stlpy and other discrete-time tools check a formula at the steps of their model, one step per
time unit: ``G[0,15] (S1 | ... | S15)`` asks the robot to stand on one of the stones at
``t = 0, 1, ..., 15``, and it may cross the gaps between the stones between two steps. In
continuous time the same formula keeps the robot on the stones at every instant, and stones
that do not touch cannot be crossed ([`stlqp.logic.connected`][stlqp.logic.connected] refuses such
a mission). ``[spec] semantics = "sampled"`` with ``sample_every = T`` asks for the discrete
reading. [`sampled_strengthening`][stlqp.logic.sampled.sampled_strengthening] turns the formula
into a continuous-time formula that implies it at the instants (every continuous trajectory
that satisfies the result has samples ``x(kT)`` that satisfy the formula in discrete time); the
planner and the controller take the result as any other formula, and the verifier checks the
*original* formula on the samples ([`stlqp.logic.verify.verify_run`][stlqp.logic.verify.verify_run],
``sample_every``).

Rules, each a strengthening (``A`` a state formula, ``I`` an interval, ``K(I)`` its instants
``kT``):

* ``phi & psi``, ``phi | psi``: the parts, joined (each part implies its own);
* a state formula ``A`` (at ``t = 0``, an instant): unchanged;
* ``G[I] A``: ``G[a', b'] A`` with ``a'``, ``b'`` the first and last instant of ``K(I)``
  (continuous ``A`` on ``[a', b']`` holds at every instant; ``true`` when ``K(I)`` is empty);
* ``F[I] A``: ``F[s,s] A`` for ``s`` the last, the middle or the first instant of ``K(I)``
  (a witness instant; three candidates joined by ``|``, which the planner flattens);
* **stepping stones**: a conjunct ``G[I] (P1 | ... | Pm)`` over ``m >= 2`` boxes, with the
  conjuncts ``F[J] Q`` over a box ``Q``, for a single integrator ``x' = u`` under a box of
  inputs, or a double integrator ``p' = v``, ``v' = u`` with the boxes on its positions (below). A *path of waypoints* ``q_k`` (one per instant ``t_k`` of ``K(I)``) is searched
  (below), and the conjuncts become ``G[t_0, t_0] P_{i_0}`` (the start, a fact of ``x0``) and
  ``F[t_k, t_k] W_k`` with ``W_k`` the box of half-width ``w`` around ``q_k``, inside the stone
  ``P_{i_k}``: at every instant the robot is in a stone, and in ``Q`` at an instant of ``J``
  (``W_k`` lies in ``Q`` there). The waypoint boxes are new sets, named ``STONE_at_k``.

Anything else (a temporal operator under another, an until) is refused with a line that
names it: no discrete-time strengthening is written for it yet.

The path search is an exact reachability over boxes. A single integrator under the box
``lo <= u <= hi`` can move by any displacement of ``tau [lo, hi]`` in time ``tau`` (the
straight line at a constant input); a leg is planned with ``rho tau [lo, hi]``, ``rho =
SPEED_USE``, so that it asks for a fraction of the input box and the reach row meets its
deadline with room (from anywhere in ``W_k`` into ``W_{k+1}`` the displacement is at most
``|q_{k+1} - q_k|`` per coordinate, since both boxes have half-width ``w``). With ``Q_i`` the
stone ``P_i`` shrunk by ``w``, the points a waypoint can take at ``t_k`` in stone ``i`` are
a union of boxes, ``R_k(i) = (R_{k-1} + rho (t_k - t_{k-1}) [lo, hi]) n Q_i`` (the Minkowski
sum and the intersection of boxes are boxes), starting from the points every initial state
reaches: ``n_j (x0_j + rho t [lo, hi])``. The layers carry which ``F`` conjuncts are met; a
path is read back from the last layer, each waypoint the point of its box nearest the box's
centre that still reaches the next one. The search is breadth first over ``(instant, stone,
met conjuncts)``, with the boxes of one node that another contains dropped. The half-width
``w`` is the largest of ``WAYPOINT_WIDTHS`` (above twice the margin) that admits a path.

A double integrator (``x[P] = p``, ``x[Q] = v``, starts at rest) gets the same rule with the
waypoint boxes on ``P``: ``p(t_k)`` in ``W_k`` puts it in the stone whatever the velocity, so the
strengthening holds as above. Its reach rows of relative degree 2 arrive braked, so each leg is
planned from rest to rest: per coordinate, under ``-b <= u_i <= c`` and a kept velocity box
``|v_i| <= V`` (a ``G`` conjunct over the window; ``V = inf`` without), the displacements reachable
in time ``tau`` are ``[-D, D]`` with ``D`` of
[`rest_to_rest_reach`][stlqp.logic.sampled.rest_to_rest_reach] (the trapezoidal profile), and the
search runs with ``[-D, D]`` at ``rho`` of ``b``, ``c`` and ``V`` in place of ``rho tau [lo, hi]``
(from anywhere in ``W_k`` at rest the displacement into ``W_{k+1}`` is again at most ``|q_{k+1} -
q_k|``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.text import format_time
from stlqp.logic.fragment import FragmentError
from stlqp.logic.planner import is_state_formula, to_nnf
from stlqp.logic.stl_formula import (
    Always,
    And,
    Eventually,
    Formula,
    Interval,
    Literal,
    Or,
    Predicate,
)
from stlqp.logic.stl_parse import as_formula
from stlqp.sets.base import Set
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.nonsmooth import Box
from stlqp.sets.union import Union

__all__ = [
    "SPEED_USE",
    "WAYPOINT_WIDTHS",
    "SampledPlan",
    "instants",
    "rest_to_rest_reach",
    "sample_indices",
    "sampled_strengthening",
]

#: Fraction of the input box a planned leg asks for over its period (module docstring).
SPEED_USE = 0.6

#: Half-widths of the waypoint boxes tried, largest first (state units; those above twice the margin).
WAYPOINT_WIDTHS = (0.25, 0.2, 0.15, 0.1, 0.075, 0.05)

#: Most boxes kept per node of the path search (the largest first).
MAX_BOXES = 16

_TOL = 1e-9


@dataclass(frozen=True)
class SampledPlan:
    """A continuous-time formula that implies a formula at the instants ``k T`` (module docstring).

    Attributes
    ----------
    formula : Formula
        The strengthening, for the planner and the controller.
    sets : dict of str -> Set
        New sets it names (the waypoint boxes), to add to the spec's sets.
    steps : tuple of str
        What was done, one readable line each (for ``stlqp check`` and ``report.json``).
    period : float
        The sampling period ``T``.
    """

    formula: Formula
    sets: dict[str, Set]
    steps: tuple[str, ...]
    period: float


def instants(interval: Interval, period: float, horizon: float | None = None) -> list[float]:
    """The instants ``k T`` (``k >= 0``) in ``interval``, up to ``horizon`` for an unbounded one.

    Parameters
    ----------
    interval : Interval
    period : float
        ``T > 0``.
    horizon : float, optional
        Last instant considered when the interval is unbounded (required then).

    Returns
    -------
    list of float
    """
    end = interval.end
    if not math.isfinite(end):
        if horizon is None:
            raise ValueError("an unbounded interval needs a horizon")
        end = horizon
    first = math.ceil(interval.start / period - _TOL)
    last = math.floor(end / period + _TOL)
    out = []
    for k in range(max(first, 0), last + 1):
        t = k * period
        if interval.left_open and abs(t - interval.start) <= _TOL * max(1.0, period):
            continue
        if interval.right_open and math.isfinite(interval.end) and abs(t - interval.end) <= _TOL * max(1.0, period):
            continue
        out.append(t)
    return out


def sample_indices(t: ArrayLike, period: float) -> NDArray[np.intp]:
    """Indices of the samples of a time grid that fall on the instants ``k T`` (to ``1e-9`` of ``T``).

    Parameters
    ----------
    t : array_like, shape (N,)
        Increasing times of a trajectory.
    period : float

    Returns
    -------
    ndarray of int
        One index per instant ``k T <= t[-1]``.

    Raises
    ------
    ValueError
        When an instant is not on the grid (the control period does not divide ``T``).
    """
    times = np.asarray(t, dtype=float)
    k_max = math.floor(times[-1] / period + _TOL)
    wanted = np.arange(k_max + 1) * period
    idx = np.clip(np.searchsorted(times, wanted - _TOL * period), 0, len(times) - 1)
    off = np.abs(times[idx] - wanted)
    if np.any(off > _TOL * max(1.0, period)):
        k = int(np.argmax(off))
        raise ValueError(f"the instant t = {wanted[k]:g} of sample_every {period:g} is not a sample of the trajectory")
    return idx


def sampled_strengthening(
    formula: Formula | str,
    sets: Mapping[str, Set],
    period: float,
    *,
    initial_states: Sequence[ArrayLike],
    input_box: tuple[ArrayLike, ArrayLike] | None,
    single_integrator: bool,
    margin: float,
    horizon: float,
    double_integrator: tuple[Sequence[int], Sequence[int]] | None = None,
) -> SampledPlan:
    """A continuous-time formula whose every satisfying trajectory satisfies ``formula`` at ``k T``.

    Parameters
    ----------
    formula : Formula or str
    sets : mapping str -> Set
    period : float
        ``T > 0``.
    initial_states : sequence of array_like
        The starts (a stepping path must be reachable from every one).
    input_box : (lower, upper) or None
        The input box, when the limits are one.
    single_integrator : bool
        The model is ``x' = u`` (stepping paths are planned for it and for a double integrator).
    margin : float
        The reach tightening (waypoint boxes are wider than twice it).
    horizon : float
        End of the instants of unbounded intervals (``t_final``).
    double_integrator : (positions, velocities), optional
        The coordinates ``P`` and ``Q`` when the model is ``p' = v``, ``v' = u`` (``x[P] = p``,
        ``x[Q] = v``, input ``i`` the acceleration of ``p_i``): stepping paths are then planned for
        legs from rest to rest (module docstring).

    Returns
    -------
    SampledPlan

    Raises
    ------
    FragmentError
        For a construct without a discrete-time strengthening, or a stepping path that does not exist.
    """
    if not (math.isfinite(period) and period > 0.0):
        raise ValueError(f"sample_every must be a finite number > 0, got {period}")
    original = as_formula(formula)
    f = to_nnf(original)
    parts = list(f.args) if isinstance(f, And) else [f]
    stepping = [(c, found) for c in parts if (found := _stepping_union(c, sets)) is not None]
    steps: list[str] = []
    new_sets: dict[str, Set] = {}
    atoms: list[Formula] = []
    if len(stepping) > 1:
        raise FragmentError(str(stepping[1][0]), problem="sampled semantics plans one kept union of stones, not two")
    if stepping:
        union, (names, stones) = stepping[0]
        assert isinstance(union, Always)
        absorbed = [c for c in parts if _box_visit(c, sets)]
        rest = [c for c in parts if c is not union and c not in absorbed]
        robot = _Robot(
            period,
            np.atleast_2d(np.asarray(initial_states, float)),
            input_box,
            single_integrator,
            margin,
            horizon,
            None if double_integrator is None else (tuple(double_integrator[0]), tuple(double_integrator[1])),
            _speed_bound(parts, sets, double_integrator, union.interval),
        )
        path = _stepping_atoms(union, names, stones, absorbed, sets, robot)
        atoms.extend(path.atoms)
        new_sets.update(path.sets)
        steps.append(path.step)
        parts = rest
    for c in parts:
        atoms.append(_strengthen(c, period, horizon))
    result: Formula = atoms[0] if len(atoms) == 1 else And(*atoms)
    if parts:
        steps.append(
            f"G windows to their first and last instants k {format_time(period)} s, each F at its last, "
            "middle or first instant (the planner chooses)"
        )
    return SampledPlan(result, new_sets, tuple(steps), float(period))


def _strengthen(f: Formula, period: float, horizon: float) -> Formula:
    """The rules of the module docstring, stepping stones aside."""
    if is_state_formula(f):
        return f
    if isinstance(f, (And, Or)):
        parts = [_strengthen(a, period, horizon) for a in f.args]
        return And(*parts) if isinstance(f, And) else Or(*parts)
    if isinstance(f, (Always, Eventually)) and is_state_formula(f.child):
        ks = instants(f.interval, period, horizon)
        if isinstance(f, Always):
            return Literal(True) if not ks else Always(Interval(ks[0], ks[-1]), f.child)
        if not ks:
            raise FragmentError(str(f), problem=f"no instant k {format_time(period)} s in its window")
        picks = sorted({ks[-1], ks[len(ks) // 2], ks[0]}, reverse=True)
        visits = [Eventually(Interval(s, s), f.child) for s in picks]
        return visits[0] if len(visits) == 1 else Or(*visits)
    raise FragmentError(
        str(f),
        problem="under sampled semantics the planner takes G and F over Boolean combinations of sets, "
        "joined by & and |; write the nested or until part as G/F of sets at the instants",
    )


def _stepping_union(f: Formula, sets: Mapping[str, Set]) -> tuple[list[str], list[Box]] | None:
    """The stones of ``G[I] (P1 | ... | Pm)`` over ``m >= 2`` boxes (or of ``G[I] U`` with ``U`` a union of
    boxes, as the exact rewrites name it), with their names; ``None`` for another formula."""
    if not isinstance(f, Always):
        return None
    if isinstance(f.child, Or):
        names = [a.name for a in f.child.args if isinstance(a, Predicate)]
        if len(names) < len(f.child.args):
            return None
    elif isinstance(f.child, Predicate) and isinstance(sets.get(f.child.name), Union):
        union = sets[f.child.name]
        assert isinstance(union, Union)
        named = {id(v): k for k, v in sets.items()}
        names = [named.get(id(p), f"{f.child.name}_part_{k + 1}") for k, p in enumerate(union.parts)]
        sets = {**sets, **dict(zip(names, union.parts))}
    else:
        return None
    stones = [_as_box(sets.get(n)) for n in names]
    boxes = [b for b in stones if b is not None]
    if len(names) < 2 or len(boxes) < len(names) or len({b[1] for b in boxes}) > 1:
        return None
    return names, [b[0] for b in boxes]


def _as_box(s: Set | None) -> tuple[Box, tuple[int, ...] | None] | None:
    """A box, or a box on some coordinates (``on`` in a spec), with those coordinates (``None`` for all)."""
    if isinstance(s, Box):
        return s, None
    if isinstance(s, OnCoordinates) and isinstance(s.inner, Box):
        return s.inner, s.coordinates
    return None


def _box_visit(f: Formula, sets: Mapping[str, Set]) -> bool:
    """``F[J] Q`` over a box (or a box on some coordinates)."""
    return isinstance(f, Eventually) and isinstance(f.child, Predicate) and _as_box(sets.get(f.child.name)) is not None


def _speed_bound(
    parts: Sequence[Formula],
    sets: Mapping[str, Set],
    double_integrator: tuple[Sequence[int], Sequence[int]] | None,
    window: Interval,
) -> NDArray[np.float64] | None:
    """``V_i`` with ``|v_i| <= V_i`` kept over ``window`` by a conjunct ``G[I] speed`` over a box on the
    velocities (``None`` without one, or for another model)."""
    if double_integrator is None:
        return None
    velocities = list(double_integrator[1])
    best = np.full(len(velocities), math.inf)
    for c in parts:
        if not (isinstance(c, Always) and isinstance(c.child, Predicate)):
            continue
        if c.interval.start > window.start + _TOL or c.interval.end < window.end - _TOL:
            continue
        found = _as_box(sets.get(c.child.name))
        coords = None if found is None else found[1]
        if found is None or coords is None or sorted(coords) != sorted(velocities):
            continue
        box = found[0]
        where = [coords.index(q) for q in velocities]
        lower, upper = box.lower[where], box.upper[where]
        if np.all(lower < 0.0) and np.all(upper > 0.0):
            best = np.minimum(best, np.minimum(-lower, upper))
    return best if np.all(np.isfinite(best)) else None


@dataclass(frozen=True)
class _Robot:
    """What the stepping search needs of the mission besides the formula (``sampled_strengthening``'s arguments)."""

    period: float
    starts: NDArray[np.float64]
    input_box: tuple[ArrayLike, ArrayLike] | None
    single_integrator: bool
    margin: float
    horizon: float
    double_integrator: tuple[tuple[int, ...], tuple[int, ...]] | None = None
    speed: NDArray[np.float64] | None = None  # V_i of a kept velocity box (a double integrator's)


@dataclass(frozen=True)
class _Stepping:
    """One path search: the stones, the visits ``(box, instants, name)``, the instants, the starts (positions),
    the input box (on the stones' coordinates), and for a double integrator the kept speed (``inf`` without)."""

    stones: Sequence[Box]
    targets: Sequence[tuple[Box, list[float], str]]
    ks: Sequence[float]
    starts: NDArray[np.float64]
    lo: NDArray[np.float64]
    hi: NDArray[np.float64]
    speed: NDArray[np.float64] | None = None

    def leg(self, tau: float, share: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The box of displacements of one leg of ``tau`` with ``share`` of the input box (module docstring):
        ``share tau [lo, hi]`` for ``x' = u``; ``+-D(tau)`` from rest to rest for a double integrator."""
        if self.speed is None:
            return share * tau * self.lo, share * tau * self.hi
        reach = rest_to_rest_reach(tau, share * -self.lo, share * self.hi, share * self.speed)
        return -reach, reach


def rest_to_rest_reach(tau: float, brake: ArrayLike, accelerate: ArrayLike, speed: ArrayLike) -> NDArray[np.float64]:
    """The largest displacement ``D`` from rest to rest in time ``tau`` of ``p'' = a``, ``-b <= a <= c``, ``|p'| <= V``.

    Bang-bang with a cruise at ``V`` when it is reached (the time-optimal trapezoidal profile; L. Biagiotti
    and C. Melchiorri, *Trajectory Planning for Automatic Machines and Robots*, Springer 2008, Sec. 3.2.1):
    accelerating at ``c`` then braking at ``b`` peaks at ``v = tau b c / (b + c)``, so ``D = v tau / 2``
    when ``v <= V``, else ``D = V tau - V^2 (1/b + 1/c) / 2``; the same in both directions. Every
    displacement of ``[-D, D]`` is reached (scale the profile down). Per coordinate (the box decouples them).

    Parameters
    ----------
    tau : float
        ``> 0``.
    brake, accelerate : array_like
        ``b > 0`` and ``c > 0`` per coordinate (the input box ``[-b, c]``).
    speed : array_like
        ``V > 0`` per coordinate (``inf`` without a kept speed).

    Returns
    -------
    ndarray
    """
    b, c, V = (np.asarray(v, dtype=float) for v in (brake, accelerate, speed))
    peak = tau * b * c / (b + c)
    with np.errstate(invalid="ignore"):
        cruise = V * tau - 0.5 * V * V * (1.0 / b + 1.0 / c)
    return np.where(peak <= V, 0.5 * peak * tau, cruise)


@dataclass(frozen=True)
class _Path:
    atoms: tuple[Formula, ...]
    sets: dict[str, Set]
    step: str


@dataclass(frozen=True)
class _Node:
    """A box of waypoints at instant ``k`` in stone ``stone`` with the visits ``met``; ``parent`` its box before."""

    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    stone: int
    met: frozenset[int]
    parent: _Node | None
    moves: int = 0  # changes of stone so far: the search prefers paths that stay


def _stepping_atoms(
    union: Always,
    names: Sequence[str],
    stones: Sequence[Box],
    visits: Sequence[Formula],
    sets: Mapping[str, Set],
    robot: _Robot,
) -> _Path:
    """The stepping-stone rule of the module docstring."""
    period, input_box, margin, horizon = robot.period, robot.input_box, robot.margin, robot.horizon
    text = str(union)
    placed = _as_box(sets.get(names[0]))
    coords = None if placed is None else placed[1]
    di = robot.double_integrator
    if input_box is None or not (
        (robot.single_integrator and coords is None)
        or (di is not None and coords is not None and set(coords) == set(di[0]))
    ):
        raise FragmentError(
            text,
            problem="stepping between stones at the instants is planned for x' = u, or for p' = v, v' = u "
            "with the stones on the positions, under a box of inputs ([input_limits] box); for other models "
            "keep the stones connected",
        )
    ks = instants(union.interval, period, horizon)
    if not ks:
        raise FragmentError(text, problem=f"no instant k {format_time(period)} s in its window")
    lo, hi = (np.asarray(v, dtype=float) for v in input_box)
    starts, speed = robot.starts, None
    if di is not None and coords is not None:  # the input driving each coordinate of the stones
        order = [di[0].index(c) for c in coords]
        lo, hi = lo[order], hi[order]
        if np.any(starts[:, [di[1][i] for i in order]] != 0.0):
            raise FragmentError(
                text, problem="stepping paths of a double integrator are planned from rest: give starts of velocity 0"
            )
        if np.any(lo >= 0.0) or np.any(hi <= 0.0):
            raise FragmentError(text, problem="a double integrator's legs from rest to rest need inputs of both signs")
        starts = starts[:, list(coords)]
        speed = np.full(len(coords), math.inf) if robot.speed is None else robot.speed[order]
    targets: list[tuple[Box, list[float], str]] = []
    for v in visits:
        assert isinstance(v, Eventually) and isinstance(v.child, Predicate)
        visit = _as_box(sets[v.child.name])
        assert visit is not None
        box, on = visit
        if on != coords:
            raise FragmentError(str(v), problem=f"its box is not on the coordinates of the stones of '{text}'")
        window = [t for t in instants(v.interval, period, horizon) if ks[0] - _TOL <= t <= ks[-1] + _TOL]
        if not window:
            raise FragmentError(str(v), problem=f"no instant of its window lies in that of '{text}'")
        targets.append((box, window, v.child.name))
    search = _Stepping(stones, targets, ks, starts, lo, hi, speed)
    for w in WAYPOINT_WIDTHS:
        if w <= 2.0 * margin:
            break
        found = _search(search, w)
        if found is not None:
            return _path_atoms(found, search, names, [t[2] for t in targets], w, union, sets)
    raise FragmentError(text, problem=_no_path(search, margin, period))


def _no_path(search: _Stepping, margin: float, period: float) -> str:
    """Why no path: the fraction of the input box the gaps need with the narrowest waypoints (bisection)."""
    w = 2.0 * margin + 1e-6
    head = (
        f"no path over the stones at the instants k {format_time(period)} s with legs of {SPEED_USE:g} of the input box"
    )
    if _search(search, w, speed_use=4.0) is None:
        return head + " (nor at 4 times the input box: the stones do not lead to the visits in time)"
    low, high = SPEED_USE, 4.0
    for _ in range(30):
        mid = 0.5 * (low + high)
        low, high = (low, mid) if _search(search, w, speed_use=mid) is not None else (mid, high)
    return (
        head + f"; the gaps need {high:.3g} of it over each period even with waypoint boxes of half-width "
        f"{w:.3g} (a continuous robot must leave room for its reach rows: widen the input box by "
        f"{high / SPEED_USE:.3g}x or lengthen spec.sample_every)"
    )


def _expand(boxes: list[_Node], keep: int = MAX_BOXES) -> list[_Node]:
    """Drop the boxes another box of the list contains; keep the ``keep`` largest."""
    boxes = sorted(boxes, key=lambda b: (b.moves, -float(np.prod(b.upper - b.lower))))
    out: list[_Node] = []
    for b in boxes:
        if not any(np.all(o.lower <= b.lower + _TOL) and np.all(b.upper <= o.upper + _TOL) for o in out):
            out.append(b)
        if len(out) >= keep:
            break
    return out


def _search(search: _Stepping, w: float, speed_use: float = SPEED_USE) -> list[_Node] | None:
    """Breadth-first reachability over boxes (module docstring); the nodes of one path, or ``None``."""
    stones, targets, ks, starts = search.stones, search.targets, search.ks, search.starts
    shrunk = [(s.lower + w, s.upper - w) for s in stones]
    first = 1 if ks[0] == 0.0 else 0  # x(0) is the start itself: its stone is a fact of x0
    if first == len(ks):
        return []
    # the first waypoint: points every start reaches by ks[first]
    d_lo, d_hi = search.leg(ks[first], speed_use)
    reach_lo, reach_hi = np.max(starts, axis=0) + d_lo, np.min(starts, axis=0) + d_hi
    layer: dict[tuple[int, frozenset[int]], list[_Node]] = {}
    for i, (a, b) in enumerate(shrunk):
        box = _meet(reach_lo, reach_hi, a, b)
        if box is not None:
            for node in _visited(_Node(box[0], box[1], i, frozenset(), None), targets, ks[first], w):
                layer.setdefault((i, node.met), []).append(node)
    for k in range(first + 1, len(ks)):
        d_lo, d_hi = search.leg(ks[k] - ks[k - 1], speed_use)
        grown: dict[tuple[int, frozenset[int]], list[_Node]] = {}
        for boxes in layer.values():
            for node in boxes:
                g_lo, g_hi = node.lower + d_lo, node.upper + d_hi
                for i, (a, b) in enumerate(shrunk):
                    box = _meet(g_lo, g_hi, a, b)
                    if box is None:
                        continue
                    moved = node.moves + (i != node.stone)
                    for child in _visited(_Node(box[0], box[1], i, node.met, node, moved), targets, ks[k], w):
                        grown.setdefault((i, child.met), []).append(child)
        layer = {key: _expand(boxes) for key, boxes in grown.items()}
        if not layer:
            return None
    if not layer:
        return None
    done = frozenset(range(len(targets)))
    finals = [n for (_, met), boxes in layer.items() if met == done for n in boxes]
    if not finals:
        return None
    last: _Node | None = min(finals, key=lambda n: (n.moves, -float(np.min(n.upper - n.lower))))
    path: list[_Node] = []
    while last is not None:
        path.append(last)
        last = last.parent
    return path[::-1]


def _meet(
    a_lo: NDArray[np.float64], a_hi: NDArray[np.float64], b_lo: NDArray[np.float64], b_hi: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """The intersection of two boxes, or ``None`` when empty."""
    lower, upper = np.maximum(a_lo, b_lo), np.minimum(a_hi, b_hi)
    return (lower, upper) if np.all(lower <= upper + _TOL) else None


def _visited(node: _Node, targets: Sequence[tuple[Box, list[float], str]], t: float, w: float) -> list[_Node]:
    """The node, and the node restricted to each target box (shrunk by ``w``) visited at ``t``."""
    out = [node]
    for j, (box, window, _) in enumerate(targets):
        if j in node.met or not any(abs(t - s) <= _TOL * max(1.0, t) for s in window):
            continue
        met = _meet(node.lower, node.upper, box.lower + w, box.upper - w)
        if met is not None:
            out.append(_Node(met[0], met[1], node.stone, node.met | {j}, node.parent, node.moves))
    return out


def _path_atoms(
    path: Sequence[_Node],
    search: _Stepping,
    names: Sequence[str],
    targets: Sequence[str],
    w: float,
    union: Always,
    sets: Mapping[str, Set],
) -> _Path:
    """Waypoints read back from the last box (module docstring) and the formula's atoms."""
    stones, ks = search.stones, search.ks
    placed = sets.get(names[0])  # a stone on some coordinates: the waypoint boxes are placed the same way
    times = list(ks[len(ks) - len(path) :])  # the instants of the path's nodes (t = 0 is the start's)
    points: list[NDArray[np.float64]] = [0.5 * (path[-1].lower + path[-1].upper)] if path else []
    for k in range(len(path) - 2, -1, -1):
        node, after = path[k], points[-1]
        d_lo, d_hi = search.leg(times[k + 1] - times[k], SPEED_USE)
        # q_k must reach q_{k+1}: q_{k+1} - q_k in [d_lo, d_hi]; that box meets the node's (its child came from it)
        lower = np.maximum(node.lower, after - d_hi)
        upper = np.minimum(node.upper, after - d_lo)
        points.append(np.clip(0.5 * (node.lower + node.upper), lower, np.maximum(lower, upper)))
    points.reverse()
    # readable waypoints: rounded to 1e-4, kept in their boxes
    points = [np.clip(np.round(q, 4), n.lower, n.upper) for q, n in zip(points, path)]
    atoms: list[Formula] = []
    new_sets: dict[str, Set] = {}
    route: list[str] = []
    if len(path) < len(ks):  # the instant t = 0: x(0) on a stone, as the formula asks
        atoms.append(Always(Interval(0.0, 0.0), union.child))
        route.append("x0")
    k = 0
    while k < len(path):
        end = k  # a run of one waypoint held on several instants is one hold, G[t_k, t_end] W
        while (
            end + 1 < len(path) and path[end + 1].stone == path[k].stone and np.array_equal(points[end + 1], points[k])
        ):
            end += 1
        stone = names[path[k].stone]
        visited = [targets[j] for j in sorted(path[k].met - (path[k - 1].met if k else frozenset()))]
        route.append(
            f"{stone}@{format_time(times[k])}"
            + (f"..{format_time(times[end])}" if end > k else "")
            + "".join(f" (in {t})" for t in visited)
        )
        name = _fresh(f"{stone}_at_{format_time(times[k]).replace('.', '_')}", sets, new_sets)
        # corners rounded to 1e-6 for people, kept in the stone
        stone_box = stones[path[k].stone]
        lower = np.maximum(np.round(points[k] - w, 6), stone_box.lower)
        waypoint: Set = Box(lower, np.minimum(np.round(points[k] + w, 6), stone_box.upper))
        if isinstance(placed, OnCoordinates):
            waypoint = OnCoordinates(waypoint, placed.coordinates, placed.state_dim, placed.names)
        new_sets[name] = waypoint
        op = Always if end > k else Eventually
        atoms.append(op(Interval(times[k], times[end]), Predicate(name)))
        k = end + 1
    step_text = (
        f"stepping stones at the instants: '{union}' as {len(new_sets)} waypoint boxes of half-width {w:g}, "
        + " -> ".join(route)
    )
    return _Path(tuple(atoms), new_sets, step_text)


def _fresh(name: str, *taken: Mapping[str, Set]) -> str:
    """``name``, or ``name_2``, ``name_3``, ... when taken."""
    out, k = name, 1
    while any(out in t for t in taken):
        k += 1
        out = f"{name}_{k}"
    return out
