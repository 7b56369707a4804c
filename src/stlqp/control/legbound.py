"""Certified leg-time bounds for a double integrator under the controller's rows of relative degree 2.

A bridge leg of a double integrator ``p' = v``, ``v' = u`` (inputs in a box ``|u_i| <= a_i``) keeps a
velocity set and the obstacles' outsides (high-order CBF rows) and reaches the next ball through the
predicted set ``e(x) = h(p + tau v) + m <= 0`` (a PT-CLF row with slack,
[`stlqp.control.highorder`][stlqp.control.highorder]). How long can the closed loop take? The argument
(docs/method.md, "Leg times of relative degree 2") compares the QP's answer with one admissible input,
``u_bar = lam1 (v_star - v)``:

* it keeps the velocity set (a convex ``h_V``, CBF gain ``lam >= lam1``) for every ``v_star`` inside it;
* it moves the predicted point ``q = p + tau v`` at exactly ``q' = v_star`` (``tau = 1 / lam1``);
* it satisfies the high-order CBF row of a set with a concave ``h`` (the outside of a convex obstacle, a
  half-space facet) whenever ``lam1 dh/dp . v_star <= -lam2 psi1`` (``psi1 = L_f h + lam1 h <= 0``);
* the QP's optimal slack is at most what ``u_bar`` needs plus ``|u_bar|^2 / (2 w)`` (its cost), so
  ``e' <= -min(R(e), rho) + kappa e`` where ``rho`` is the best ``-dh/dq . v_star`` over such ``v_star``.

[`leg_bound`][stlqp.control.legbound.leg_bound] evaluates ``rho`` on a grid of the states the leg can
visit (predicted point in ``{e <= e0}``, velocity in the kept set, position in the kept sets' high-order
safe sets) with the grid's largest neighbouring change as margin (a numerical certificate, as in
[`stlqp.control.reachbound`][stlqp.control.reachbound]), integrates the comparison equation, and, for
the last leg, adds the tail ``tau ln(1 + h / m)`` after which the position itself is inside.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stlqp.control.controller import Controller
from stlqp.control.fixedtime import FixedTimeGains
from stlqp.control.highorder import PredictedSet
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.core.bounds import axis_bounds
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Complement, Set, Tightened
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.dependencies import restricted, set_dependencies
from stlqp.sets.smooth import Halfspace

__all__ = [
    "NO_RATE",
    "LegBound",
    "canonical_double_integrator",
    "leg_bound",
    "excess_time",
    "precheck",
    "prediction_offset",
    "start_excess",
]

#: Why a leg is not certified when its rate vanishes somewhere in the states it can visit.
NO_RATE = "the obstacles' rows can stop the predicted point on the way (no certified rate)"


@dataclass(frozen=True)
class LegBound:
    """The certified time of one leg of relative degree 2, or why there is none.

    Attributes
    ----------
    time : float
        Upper bound on the time from the leg's start until its predicted set is reached (the last leg:
        until the position is in the target); ``inf`` when not certified.
    rate : float
        ``rho``: the speed at which the predicted point is certified to approach (0 when not certified).
    excess : float
        ``e0``: the predicted set's ``h`` at the worst start of the leg.
    tail : float
        The part of ``time`` after the predicted set is reached (last leg only).
    reason : str
        Empty when certified, else why not.
    """

    time: float
    rate: float
    excess: float
    tail: float = 0.0
    reason: str = ""

    @property
    def certified(self) -> bool:
        """A finite bound was found."""
        return math.isfinite(self.time)


def _refused(reason: str, excess: float = math.nan) -> LegBound:
    return LegBound(math.inf, 0.0, excess, 0.0, reason)


def canonical_double_integrator(system: ControlAffine) -> tuple[list[int], list[int]] | None:
    """``(P, Q)`` when the model is ``p' = v``, ``v' = u`` on coordinates ``P`` and ``Q``
    (``A[P, Q] = I``, ``B[Q] = I`` and no other entries), else ``None``."""
    if system.linear is None:
        return None
    A, B = system.linear
    m = system.input_dim
    Q = [int(np.flatnonzero(B[:, c])[0]) for c in range(m) if np.count_nonzero(B[:, c]) == 1]
    if len(Q) != m or not np.array_equal(B[Q], np.eye(m)) or np.count_nonzero(B) != m:
        return None
    P = []
    for j in Q:
        rows = np.flatnonzero(A[:, j])
        if rows.size != 1 or A[rows[0], j] != 1.0:
            return None
        P.append(int(rows[0]))
    if np.count_nonzero(A) != m or len(set(P) | set(Q)) != 2 * m:
        return None
    return P, Q


def _concave(region: Set) -> bool:
    """``h`` is concave: a half-space, or the outside of a set with a convex ``h`` (through tightenings and
    sets on some coordinates, which keep concavity)."""
    inner = region
    while isinstance(inner, (Tightened, OnCoordinates)):
        inner = inner.base if isinstance(inner, Tightened) else inner.inner
    if isinstance(inner, Halfspace):
        return True
    return isinstance(inner, Complement) and bool(inner.inner.convex)


def excess_time(excess: float, rate: float, gains: FixedTimeGains, kappa: float) -> float:
    """An upper bound on the time for ``e' <= -min(R(e), rate) + kappa e`` to bring ``e`` from ``excess`` to 0.

    ``R(e) = a1 e^g1 + a2 e^g2`` (the PT-CLF row's right side). On cells ``[e_l, e_u]`` the integrand
    ``1 / (min(R, rate) - kappa e)`` is at most its value with ``R(e_l)`` and ``kappa e_u`` (``R``
    increases); on the first cell ``[0, e_1]`` (where ``R < rate``) ``R >= a2 e^g2`` gives
    ``int de / (a2 e^g2 - kappa e) <= e_1^(1-g2) / ((1 - g2)(a2 - kappa e_1^(1-g2)))``. ``inf`` when the
    rate is not positive along the way.
    """
    if excess <= 0.0:
        return 0.0
    a1, a2, g1, g2 = gains.a1, gains.a2, gains.gamma1, gains.gamma2

    def R(e: NDArray[np.float64] | float) -> NDArray[np.float64] | float:
        return a1 * np.power(e, g1) + a2 * np.power(e, g2)

    e1 = min(excess, 1e-6 * max(excess, 1.0))
    if float(R(e1)) >= rate:
        return math.inf
    room = a2 - kappa * e1 ** (1.0 - g2)
    if room <= 0.0:
        return math.inf
    total = e1 ** (1.0 - g2) / ((1.0 - g2) * room)
    if excess <= e1:
        return float(total)
    edges = np.geomspace(e1, excess, 4001)
    lower, upper = edges[:-1], edges[1:]
    speed = np.minimum(np.asarray(R(lower), dtype=float), rate) - kappa * upper
    if np.any(speed <= 0.0):
        return math.inf
    return float(total + np.sum((upper - lower) / speed))


@dataclass(frozen=True)
class _Rows:
    """A leg's rows, read from the controller's plan of its phase."""

    target: PredictedSet
    spatial: tuple[Set, ...]  # keep rows of relative degree 2 (concave h)
    velocity: tuple[Set, ...]  # keep rows of relative degree 1 on the velocities (convex h)
    gains: FixedTimeGains


def _leg_rows(controller: Controller, k: int, P: Sequence[int], Q: Sequence[int]) -> _Rows | str:
    """The rows of phase ``k`` split by kind, or why the argument does not apply to them."""
    plan = controller.plan(k)
    n_reach = len(plan.phase.reach)
    if n_reach != 1:
        return f"{n_reach} reach rows in the phase (one is needed)"
    target = plan.sets[-1]
    if not isinstance(target, PredictedSet) or target.disturbance is not None:
        return "the reach row is not a predicted set of relative degree 2 (without a disturbance)"
    orders = plan.rows.orders
    spatial, velocity = [], []
    n = controller.system.state_dim
    for label, region, order in zip(plan.labels[:-1], plan.sets[:-1], orders[:-1]):
        deps = set(set_dependencies(region, n))
        if order == 2 and deps <= set(P) and _concave(region):
            spatial.append(region)
        elif order == 1 and deps <= set(Q) and region.convex:
            velocity.append(region)
        else:
            return f"keep row {label!r} is neither a concave position row nor a convex velocity row"
    if not velocity:
        return "no velocity set is kept (the speed is unbounded)"
    return _Rows(target, tuple(spatial), tuple(velocity), plan.gains[-1])


def _inscribed_radius(regions: Sequence[Set], Q: Sequence[int], n: int) -> float:
    """The largest ``r`` with every sampled velocity ``|v| = r`` inside every region (bisection, 2 % low)."""
    d = len(Q)
    angles = np.linspace(0.0, 2.0 * math.pi, 257)[:-1]
    if d == 2:
        dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    else:
        rng = np.random.default_rng(0)
        dirs = rng.normal(size=(512, d))
        dirs = np.concatenate([dirs, np.eye(d), -np.eye(d)])
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)

    def inside(r: float) -> bool:
        x = np.zeros((dirs.shape[0], n))
        x[:, Q] = r * dirs
        return all(float(np.max(reg.value(x))) <= 0.0 for reg in regions)

    lo, hi = 0.0, 1.0
    while inside(hi) and hi < 1e6:
        lo, hi = hi, 2.0 * hi
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if inside(mid) else (lo, mid)
    return 0.98 * lo


def _velocity_box(regions: Sequence[Set], Q: Sequence[int], n: int) -> NDArray[np.float64] | None:
    """``|v_i| <= V_i``: the smallest symmetric box around the kept velocity sets' bounding boxes."""
    best = None
    for reg in regions:
        box = restricted(reg, tuple(Q), np.zeros(n)).bounding_box()
        if box is None:
            continue
        lo, hi = (np.asarray(b, dtype=float).reshape(-1) for b in box)
        V = np.maximum(np.abs(lo), np.abs(hi))
        best = V if best is None else np.minimum(best, V)
    return None if best is None or not np.all(np.isfinite(best)) else best


def _grid_min(values: NDArray[np.float64]) -> float:
    """The least value on a grid (``nan`` outside the visited states), each value less its largest change to
    a neighbouring grid point (the margin of [`stlqp.control.reachbound`][stlqp.control.reachbound])."""
    if not np.any(np.isfinite(values)):
        return math.inf
    jump = np.zeros(values.shape)
    for axis in range(values.ndim):
        d = np.abs(np.diff(values, axis=axis))
        d = np.where(np.isfinite(d), d, 0.0)
        lead = [(0, 0)] * values.ndim
        lead[axis] = (1, 0)
        trail = [(0, 0)] * values.ndim
        trail[axis] = (0, 1)
        jump = np.maximum(jump, np.maximum(np.pad(d, lead), np.pad(d, trail)))
    local = values - jump
    return float(np.min(local[np.isfinite(local)]))


def _rates(
    states: NDArray[np.float64], rows: _Rows, P: list[int], Q: list[int], lam1: float, lam2: float, vq: NDArray
) -> NDArray[np.float64]:
    """``rho(x)``: the best ``-n . v_star`` over admissible ``v_star`` (module docstring) at each state."""
    tau = 1.0 / lam1
    _, grad = rows.target.value_and_gradient(states)
    normal = np.asarray(grad, dtype=float)[:, Q] / tau  # dh/dq at the predicted point
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    unit = normal / np.where(length > 0.0, length, 1.0)
    cands = [-unit * vq[:, None]]
    cons = []
    for region in rows.spatial:
        h, g = region.value_and_gradient(states)
        g = np.broadcast_to(np.asarray(g, dtype=float), states.shape)[:, P]
        h = np.broadcast_to(np.asarray(h, dtype=float), states.shape[:1])
        psi = np.einsum("ij,ij->i", g, states[:, Q]) + lam1 * h
        cons.append((g, -lam2 * psi / lam1))  # g . v_star <= bound
    for g, bound in cons:  # -unit vq moved onto the constraint's plane, then shrunk into the ball
        c = cands[0]
        over = np.einsum("ij,ij->i", g, c) - bound
        gg = np.einsum("ij,ij->i", g, g)
        moved = c - (np.maximum(over, 0.0) / np.where(gg > 0.0, gg, 1.0))[:, None] * g
        size = np.linalg.norm(moved, axis=1)
        cands.append(moved * np.minimum(1.0, vq / np.where(size > 0.0, size, 1.0))[:, None])
    best = np.zeros(states.shape[0])
    for c in cands:
        ok = np.ones(states.shape[0], dtype=bool)
        for g, bound in cons:
            ok &= np.einsum("ij,ij->i", g, c) <= bound + 1e-12
        best = np.where(ok, np.maximum(best, -np.einsum("ij,ij->i", unit, c)), best)
    return best


def _leg_states(
    rows: _Rows, P: list[int], Q: list[int], n: int, excess: float, vbox: NDArray, lam1: float, resolution: int
) -> tuple[NDArray[np.float64], tuple[int, ...], NDArray[np.bool_]] | str:
    """A grid of the states the leg can visit: ``q`` in ``{e <= excess}``, ``v`` in the velocity box;
    the mask keeps those inside every kept set and high-order safe set."""
    box = rows.target.base.sampling_box()
    if box is None:
        return "the target has no finite box"
    lo, hi = (np.asarray(b, dtype=float).reshape(-1)[P] for b in box)
    grow = excess + rows.target.margin
    lo, hi = lo - grow, hi + grow
    d = len(P)
    nq = resolution if d <= 2 else max(9, resolution // 3)
    nv = 9 if d <= 2 else 5
    axes_q = [np.linspace(a, b, nq) for a, b in zip(lo, hi)]
    axes_v = [np.linspace(-V, V, nv) for V in vbox]
    mesh = np.meshgrid(*axes_q, *axes_v, indexing="ij")
    shape = mesh[0].shape
    flat = np.stack([m.reshape(-1) for m in mesh], axis=1)
    q, v = flat[:, :d], flat[:, d:]
    states = np.zeros((flat.shape[0], n))
    states[:, P] = q - v / lam1
    states[:, Q] = v
    e = np.asarray(rows.target.value(states), dtype=float)
    mask = (e <= excess) & (e > 0.0)  # on the way: the leg ends where e <= 0
    for region in rows.velocity:
        mask &= np.asarray(region.value(states), dtype=float) <= 0.0
    for region in rows.spatial:
        h, g = region.value_and_gradient(states)
        h = np.broadcast_to(np.asarray(h, dtype=float), mask.shape)
        g = np.broadcast_to(np.asarray(g, dtype=float), states.shape)[:, P]
        mask &= (h <= 0.0) & (np.einsum("ij,ij->i", g, v) + lam1 * h <= 0.0)
    return states, shape, mask


def leg_bound(controller: Controller, k: int, excess: float, *, last: bool = False, resolution: int = 31) -> LegBound:
    """The certified time of the leg run by phase ``k`` of ``controller`` from any start with ``e <= excess``.

    Parameters
    ----------
    controller : Controller
        Its phase ``k`` keeps a velocity set and concave position sets and reaches one predicted set.
    k : int
        The phase.
    excess : float
        ``e0``: an upper bound on the predicted set's ``h`` at the leg's start
        ([`start_excess`][stlqp.control.legbound.start_excess]).
    last : bool
        Add the tail after which the position itself is in the target.
    resolution : int
        Grid points per position axis (the velocity axes get 9, 5 above two dimensions).

    Returns
    -------
    LegBound
        The bound, or why the argument (docs/method.md, "Leg times of relative degree 2") does not apply.
    """
    opt = controller.options
    if opt.formulation != "sound" or opt.strict or controller.nominal is not None:
        return _refused("the argument needs the sound formulation with slack and no nominal policy", excess)
    found = canonical_double_integrator(controller.system)
    if found is None:
        return _refused("the model is not p' = v, v' = u", excess)
    P, Q = found
    n = controller.system.state_dim
    limits = controller.input_limits
    bounds = axis_bounds(limits.A, limits.b) if limits.A.size else None
    if bounds is None:
        return _refused("the inputs are not bounded by a box", excess)
    accel = np.minimum(-bounds[0], bounds[1])
    rows = _leg_rows(controller, k, P, Q)
    if isinstance(rows, str):
        return _refused(rows, excess)
    lam1, lam2 = opt.first_gain, opt.cbf_gain
    if lam1 > lam2:
        return _refused(f"hocbf_gain {lam1:g} exceeds cbf_gain {lam2:g} (the velocity row must allow lam1 (v* - v))")
    vbox = _velocity_box(rows.velocity, Q, n)
    if vbox is None:
        return _refused("the kept velocity set has no finite box", excess)
    if np.any(accel / lam1 <= vbox):
        return _refused(
            f"the acceleration {accel.min():g} cannot turn the kept speed {vbox.max():g} at hocbf_gain {lam1:g} "
            "(needs a_i > lam1 |v_i| on the kept velocity box)",
            excess,
        )
    vk = _inscribed_radius(rows.velocity, Q, n)
    grid = _leg_states(rows, P, Q, n, excess, vbox, lam1, resolution)
    if isinstance(grid, str):
        return _refused(grid, excess)
    states, shape, mask = grid
    vq = np.minimum(vk, np.min(accel[None, :] / lam1 - np.abs(states[:, Q]), axis=1))
    rate = np.full(states.shape[0], np.nan)
    live = mask & (vq > 0.0)
    rate[live] = _rates(states[live], rows, P, Q, lam1, lam2, vq[live])
    rho = _grid_min(rate.reshape(shape))
    if not rho > 0.0:
        return _refused(NO_RATE, excess)
    ubar = float(np.linalg.norm(accel))  # |u_bar| <= |a| componentwise
    kappa = ubar * ubar / (2.0 * opt.slack_weight)
    time = excess_time(excess, rho, rows.gains, kappa)
    if not math.isfinite(time):
        return LegBound(math.inf, rho, excess, 0.0, "the slack's cost term outgrows the certified rate")
    tail = 0.0
    if last:
        tau, m = 1.0 / lam1, rows.target.margin
        speed = float(np.linalg.norm(vbox))
        tail = tau * math.log(tau * speed / m) if tau * speed > m else 0.0
    return LegBound(time + tail, rho, excess, tail)


def precheck(
    system: ControlAffine, limits: InputPolytope | None, keep: Sequence[Set], options: ControllerOptions
) -> str:
    """Why no leg kept so can have a bound, read off the model, the inputs, the kept sets and the options
    before any chain is planned (empty: [`leg_bound`][stlqp.control.legbound.leg_bound] may give one)."""
    if options.formulation != "sound" or options.strict or options.nominal is not None:
        return "the argument needs the sound formulation with slack and no nominal policy"
    found = canonical_double_integrator(system)
    if found is None:
        return "the model is not p' = v, v' = u"
    _, Q = found
    n = system.state_dim
    bounds = axis_bounds(limits.A, limits.b) if limits is not None and limits.A.size else None
    if bounds is None:
        return "the inputs are not bounded by a box"
    if options.first_gain > options.cbf_gain:
        return f"hocbf_gain {options.first_gain:g} exceeds cbf_gain {options.cbf_gain:g}"
    velocity = [s for s in keep if set(set_dependencies(s, n)) <= set(Q) and s.convex]
    vbox = _velocity_box(velocity, Q, n) if velocity else None
    if vbox is None:
        return "no velocity set is kept (the speed is unbounded)"
    accel = np.minimum(-bounds[0], bounds[1])
    if np.any(accel / options.first_gain <= vbox):
        return (
            f"the acceleration {accel.min():g} cannot turn the kept speed {vbox.max():g} at hocbf_gain "
            f"{options.first_gain:g} (needs a_i > lam1 |v_i| on the kept velocity box)"
        )
    return ""


def prediction_offset(system: ControlAffine, keep: Sequence[Set], options: ControllerOptions) -> float | None:
    """``max_i V_i / lam1``: how far, along an axis, the predicted point ``q = p + v / lam1`` of a row of relative
    degree 2 can lie from the position under the kept velocity box ``|v_i| <= V_i`` (``None``: no such box,
    or not ``p' = v, v' = u``). The radius of a double integrator's chain balls is capped at it, then at half
    of it, when the uncapped chain has no certified rate (docs/method.md, Leg times of relative degree 2)."""
    found = canonical_double_integrator(system)
    if found is None:
        return None
    _, Q = found
    n = system.state_dim
    velocity = [s for s in keep if set(set_dependencies(s, n)) <= set(Q) and s.convex]
    vbox = _velocity_box(velocity, Q, n) if velocity else None
    return None if vbox is None else float(np.max(vbox)) / options.first_gain


def start_excess(previous: PredictedSet, target: PredictedSet, P: Sequence[int], n: int) -> float:
    """The largest ``e`` of ``target`` where the predicted point may be when the previous leg ends: over
    ``{q | previous(q) <= 0}``, on a grid of spacing ``s`` plus ``s sqrt(d) / 2`` (``h`` distance-like)."""
    box = previous.base.sampling_box()
    if box is None:
        return math.inf
    lo, hi = (np.asarray(b, dtype=float).reshape(-1)[list(P)] for b in box)
    d = len(P)
    count = 81 if d <= 2 else 25
    axes = [np.linspace(a, b, count) for a, b in zip(lo, hi)]
    spacing = max(float(b - a) / (count - 1) for a, b in zip(lo, hi))
    pts = np.stack([m.reshape(-1) for m in np.meshgrid(*axes, indexing="ij")], axis=1)
    states = np.zeros((pts.shape[0], n))
    states[:, list(P)] = pts  # at rest: the predicted point is the position
    inside = np.asarray(previous.value(states), dtype=float) <= 0.5 * spacing * math.sqrt(d)
    if not np.any(inside):
        return math.inf
    values = np.asarray(target.value(states[inside]), dtype=float)
    return float(values.max()) + spacing * math.sqrt(d)
