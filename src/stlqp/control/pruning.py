"""Exact row pruning: the keep rows that every admissible input satisfies are left out of the step's QP.

A keep row of the sound formulation reads ``L_f h + L_g h v <= -lam h`` (CBF with a fixed ``lam > 0``,
[`stlqp.control.formulations.sound`][stlqp.control.formulations.sound]). When ``h`` depends only on the
state coordinates ``C`` (``dh/dx_j = 0`` for ``j`` not in ``C``: a set on some coordinates, the
separation of two robots; ``C`` is every coordinate otherwise, [`set_dependencies`][stlqp.sets.dependencies.set_dependencies]),
for every admissible input ``u`` in ``U`` (Cauchy-Schwarz on the coordinates ``C``)::

    L_f h + L_g h u = dh/dx_C (f(x) + g(x) u)_C <= |dh/dx| |(f(x) + g(x) u)_C| <= L S_C(x)

with ``L >= |dh/dx|`` the set's gradient bound (``Set.gradient_bound``; 1 for a signed distance) and
``S_C(x) >= max_{u in U} |(f(x) + g(x) u)_C|``, the speed of the coordinates the row sees (for a
decoupled team and a separation row: the two robots' speeds, not the whole team's). A row with
``L S_C(x) <= -lam h(x)`` holds for every input the QP may choose (the rows ``A_u v <= b_u`` are in it):
left out, the feasible set is the same, so the strictly convex QP has the same optimum and the row's
multiplier is 0. As ``h`` is ``L``-Lipschitz, ``h(x) <= h(x_r) + L |x - x_r|``, so with the margin
``mu = -h(x_r) / L`` measured once at a reference state ``x_r`` every row with::

    mu >= S_C(x) / lam + |x - x_r|                                                 (1)

is redundant at ``x``, and its gradient is never evaluated. For a linear model (``f = A x``, ``g = B``)
``S_C(x) = |A_C x_r| (1 + eps) + ||A||_2 |x - x_r| + max_{u in U} |B_C u| (1 + eps)`` (``A_C``, ``B_C``: the
rows of ``C``; the maximum over the corners of the box of the inputs that act on ``C``, else
``||B_C||_2`` times the largest ``|u|`` of those inputs; ``eps`` the rounding allowance), so with
``E = max_C S_C(x_r) / lam`` over the rows, every row with ``mu >= S_C(x_r) / lam + E`` satisfies (1)
while ``(1 + ||A||_2 / lam) |x - x_r| <= E``. [`RowPruner`][stlqp.control.pruning.RowPruner] keeps the
working set of the other rows and measures again (re-centres) when ``|x - x_r|`` passes that; a working
set compiled before that holds every row it needs is used instead of a new one (its other rows are
redundant too: the same QP answer, and no compilation as a team's pairs come and go). For other
models ``S_C = S``, the whole state's ``|f(x)| + ||g(x)||_F R_U`` (``R_U >= max_{u in U} |u|``), the
working set holds the rows with ``mu < T = 2 S(x_r) / lam`` and is re-centred when
``S(x) / lam + |x - x_r|`` exceeds ``T``. The controller solves the QP of the working set, whose rows
are generated code compiled once per working set.

A re-centring does not evaluate every row: the margin measured at an earlier state ``z`` bounds it,
``mu(x) >= mu(z) - |x - z|`` (the same Lipschitz bound), so only the rows whose bound is below their cut
are evaluated (one NumPy expression over all rows; a field of 1,000 obstacles evaluates the few near the
way), which gives the working set of evaluating them all.

With a bounded additive disturbance ``|w| <= w_max`` the robust row adds ``max_w dh/dx w = |dh/dx|_* w_max``
([`robust_term`][stlqp.models.disturbance.robust_term]), at most ``L R_W,C`` with ``R_W,C = w_max`` for the
Euclidean norm and ``sqrt(|C|) w_max`` for the box (``|v|_1 <= sqrt(|C|) |v|_2`` for a ``v`` on ``|C|``
coordinates), so ``S_C`` adds ``R_W,C``. See ``docs/method.md`` (Row pruning).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from stlqp.control.qp import InputPolytope
from stlqp.core.kernel import FLOAT_OPS
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Set
from stlqp.sets.dependencies import set_dependencies

__all__ = [
    "SpeedBound",
    "RowSpeeds",
    "RowPruner",
    "input_radius",
    "disturbance_radius",
    "MAX_CORNERS",
    "ROUNDING",
]

#: Inputs of a box up to which ``max |B u|`` is taken over its ``2^m`` corners (else ``||B||_2 R_U``).
MAX_CORNERS = 12
#: Relative and absolute allowance for rounding in (1): a row is left out only when (1) holds with it.
ROUNDING = 1e-9
#: Working sets kept compiled per phase (the least recently made is dropped beyond this).
CACHE_SIZE = 32

Plan = TypeVar("Plan")


def input_radius(limits: InputPolytope) -> float:
    """``R_U``, an upper bound of ``|u|`` over ``U``: exact for a box, per-coordinate LP bounds otherwise; ``inf`` when unbounded."""
    if limits.A.shape[0] == 0:
        return math.inf
    box = limits.box_bounds()
    if box is not None:
        return float(np.linalg.norm(np.maximum(np.abs(box[0]), np.abs(box[1]))))
    from scipy.optimize import linprog

    m = limits.input_dim
    largest = np.zeros(m)
    for i in range(m):
        for sign in (1.0, -1.0):
            c = np.zeros(m)
            c[i] = -sign
            res = linprog(c, A_ub=limits.A, b_ub=limits.b, bounds=(None, None), method="highs")
            if res.status != 0:
                return math.inf
            largest[i] = max(largest[i], abs(float(res.x[i])))
    return float(np.linalg.norm(largest)) * (1.0 + ROUNDING)


def disturbance_radius(bound: float, norm: str, n: int) -> float:
    """``R_W = max |w|_2`` over ``|w| <= w_max``: ``w_max`` for ``"euclidean"``, ``sqrt(n) w_max`` for ``"box"``."""
    return float(bound) * (1.0 if norm == "euclidean" else math.sqrt(n)) * (1.0 + ROUNDING)


class SpeedBound:
    """``S(x) >= max_{u in U} |f(x) + g(x) u|``, the bound of the module docstring.

    For a linear model, [`at`][stlqp.control.pruning.SpeedBound.at] is exact in ``|A x|`` and
    ``drift_gain = ||A||_2`` bounds how fast it grows with ``|x - x_r|``; otherwise ``drift_gain`` is
    ``None`` and ``S`` must be measured at every state. ``disturbance`` is ``R_W``
    ([`disturbance_radius`][stlqp.control.pruning.disturbance_radius]), added to every bound;
    ``disturbance_norm`` its norm (``"box"``: on ``|C|`` coordinates ``R_W,C = sqrt(|C| / n) R_W``).
    """

    def __init__(
        self,
        system: ControlAffine,
        limits: InputPolytope,
        disturbance: float = 0.0,
        disturbance_norm: str = "euclidean",
    ) -> None:
        self.system = system
        self.limits = limits
        self.radius = input_radius(limits)
        self.disturbance = float(disturbance)
        self.disturbance_norm = disturbance_norm
        self.drift_gain: float | None = None
        self._A: NDArray[np.float64] | None = None
        self._input_speed = math.inf
        if system.linear is not None and math.isfinite(self.radius):
            A, B = system.linear
            self._A = A
            self.drift_gain = float(np.linalg.norm(A, 2))
            box = limits.box_bounds()
            if box is not None and limits.input_dim <= MAX_CORNERS:
                corners = np.array(list(itertools.product(*zip(box[0], box[1]))), dtype=float)
                self._input_speed = float(np.linalg.norm(corners @ B.T, axis=1).max()) * (1.0 + ROUNDING)
            else:
                self._input_speed = float(np.linalg.norm(B, 2)) * self.radius * (1.0 + ROUNDING)

    @property
    def bounded(self) -> bool:
        """The inputs are bounded, so (1) can hold."""
        return math.isfinite(self.radius)

    def at(self, x: list[float]) -> float:
        """``S(x)``."""
        if self._A is not None:
            drift = float(np.linalg.norm(self._A @ np.asarray(x))) if self.drift_gain else 0.0
            return drift * (1.0 + ROUNDING) + self._input_speed + self.disturbance
        f, g = self.system.vector_field(FLOAT_OPS, x)
        drift = 0.0 if f is None else math.hypot(*f)
        if g is None:  # the identity
            return (drift + self.radius) * (1.0 + ROUNDING) + self.disturbance
        frobenius = math.sqrt(sum(v * v for row in g for v in row))
        return (drift + frobenius * self.radius) * (1.0 + ROUNDING) + self.disturbance


class RowSpeeds:
    """Per row, ``S_C(x) >= max_{u in U} |(f(x) + g(x) u)_C| + R_W,C`` on the coordinates ``C`` of its ``h``.

    For a linear model (``speed.drift_gain`` not ``None``): ``|A_C x| (1 + eps) + max_{u in U} |B_C u| (1 + eps)
    + R_W,C`` (module docstring), one NumPy expression for all rows; the maximum over ``U`` is taken over
    the corners of the box of the inputs with a non-zero column in ``B_C`` (at most ``MAX_CORNERS``), else
    ``||B_C||_2`` times ``max |u|`` over those inputs (``R_U`` for another polytope). For other models every
    row gets the whole state's [`SpeedBound.at`][stlqp.control.pruning.SpeedBound.at].

    Parameters
    ----------
    speed : SpeedBound
    coordinates : sequence of tuple of int
        Per row, the coordinates ``C`` ([`set_dependencies`][stlqp.sets.dependencies.set_dependencies]).
    """

    def __init__(self, speed: SpeedBound, coordinates: Sequence[tuple[int, ...]]) -> None:
        self.speed = speed
        self.count = len(coordinates)
        self._A = speed._A
        n = speed.system.state_dim
        self._mask: NDArray[np.float64] | None = None
        self._base = np.zeros(self.count)
        if self._A is None:
            return
        A, B = speed.system.linear  # type: ignore[misc]  # _A is set only for a linear model
        limits = speed.limits
        box = limits.box_bounds()
        known: dict[tuple[int, ...], float] = {}
        mask = np.zeros((self.count, n))
        for k, C in enumerate(coordinates):
            mask[k, list(C)] = 1.0
            if C not in known:
                BC = B[list(C)]
                acting = np.flatnonzero(np.any(BC != 0.0, axis=0))
                if acting.size == 0:
                    fastest = 0.0
                elif box is not None and acting.size <= MAX_CORNERS:
                    corners = np.array(list(itertools.product(*zip(box[0][acting], box[1][acting]))), dtype=float)
                    fastest = float(np.linalg.norm(corners @ BC[:, acting].T, axis=1).max())
                elif box is not None:
                    largest = np.maximum(np.abs(box[0][acting]), np.abs(box[1][acting]))
                    fastest = float(np.linalg.norm(BC[:, acting], 2) * np.linalg.norm(largest))
                else:
                    fastest = float(np.linalg.norm(BC, 2)) * speed.radius
                share = math.sqrt(len(C) / n) if speed.disturbance_norm == "box" else 1.0
                known[C] = fastest * (1.0 + ROUNDING) + speed.disturbance * share
            self._base[k] = known[C]
        self._mask = mask if np.any(self._A) else None

    def at(self, x: list[float]) -> NDArray[np.float64]:
        """``S_C(x)`` per row, shape ``(count,)``."""
        if self._A is None:
            return np.full(self.count, self.speed.at(x))
        if self._mask is None:  # no drift
            return self._base.copy()
        drift = self._A @ np.asarray(x, dtype=float)
        return np.sqrt(self._mask @ (drift * drift)) * (1.0 + ROUNDING) + self._base


class RowPruner(Generic[Plan]):
    """The working set of a phase's task rows at a state, by (1) of the module docstring.

    Parameters
    ----------
    sets : sequence of Set
        The phase's task sets, keep rows first.
    orders : sequence of int
        Relative degree per task row; only keep rows of relative degree 1 with a gradient bound are candidates.
    n_keep : int
    speed : SpeedBound
        Bounded inputs.
    cbf_gain : float
        ``lam > 0``.
    make_plan : callable
        The QP of a working set, given the indices of its task rows (sorted, keep rows first).
    per_row : bool, default True
        Each row's speed bound on the coordinates of its ``h`` ([`RowSpeeds`][stlqp.control.pruning.RowSpeeds]);
        False: the whole state's for every row (a looser certificate, for comparison).

    Notes
    -----
    Holds the reference state and the margins measured between steps (like the controller's scratch
    buffers, not thread-safe).
    """

    def __init__(
        self,
        sets: Sequence[Set],
        orders: Sequence[int],
        n_keep: int,
        speed: SpeedBound,
        cbf_gain: float,
        make_plan: Callable[[tuple[int, ...]], Plan],
        per_row: bool = True,
    ) -> None:
        self.candidates = [i for i in range(n_keep) if orders[i] == 1 and (sets[i].gradient_bound or 0.0) > 0.0]
        chosen = set(self.candidates)
        self.always = [i for i in range(len(sets)) if i not in chosen]
        self.n_rows = len(sets)
        self._sets = [sets[i] for i in self.candidates]
        self._bounds = [float(sets[i].gradient_bound or 0.0) for i in self.candidates]
        self._index = np.array(self.candidates, dtype=np.intp)
        n = speed.system.state_dim
        whole = tuple(range(n))
        coordinates = [set_dependencies(sets[i], n) if per_row else whole for i in self.candidates]
        self._row_speeds = RowSpeeds(speed, coordinates)
        self._speed = speed
        self._gain = float(cbf_gain)
        self._make = make_plan
        self._cache: dict[tuple[int, ...], tuple[Plan, NDArray[np.intp], int]] = {}
        self._ref: list[float] | None = None
        self._limit = -math.inf  # linear model: largest |x - x_r|; otherwise: largest S(x)/lam + |x - x_r|
        self._current: tuple[Plan, NDArray[np.intp], int] | None = None
        # per candidate row, a margin measured at the state in the same row of _at (-inf: none yet)
        self._margins = np.full(len(self.candidates), -math.inf)
        self._at = np.zeros((len(self.candidates), n))

    def working(self, x: list[float]) -> tuple[Plan, NDArray[np.intp], int]:
        """``(plan of the working set, its rows' indices among the phase's task rows, rows left out)`` at ``x``."""
        ref = self._ref
        if ref is not None and self._current is not None:
            d = math.dist(x, ref)
            gain = self._speed.drift_gain
            if gain is not None:
                if d <= self._limit:
                    return self._current
            elif self._speed.at(x) / self._gain + d <= self._limit:
                return self._current
        return self._recentre(x)

    def rows_at(self, x: list[float]) -> tuple[tuple[int, ...], float]:
        """The task rows (1) keeps at ``x`` as the reference state, and the excess ``E`` (module docstring).

        A row is left out when its margin is at least its cut ``S_C(x) / lam + E`` (with the rounding
        allowance): its margin measured at an earlier state ``z`` minus ``|x - z|`` is a lower bound, and
        only the rows whose bound is below their cut are evaluated.
        """
        speeds = self._row_speeds.at(x)
        if self._speed.drift_gain is not None:
            excess = float(speeds.max(initial=0.0)) / self._gain
        else:
            excess = self._speed.at(x) / self._gain  # speeds = S(x) for every row: T = 2 S / lam
        cut = (speeds / self._gain + excess) * (1.0 + ROUNDING) + ROUNDING
        here = np.asarray(x, dtype=float)
        with np.errstate(invalid="ignore"):
            lower = self._margins - np.sqrt(((here - self._at) ** 2).sum(axis=1))
            stale = np.flatnonzero(~(lower >= cut))  # also a value that is not finite
        for j in stale.tolist():
            margin = -self._sets[j].value_and_gradient_list(x)[0] / self._bounds[j]
            self._margins[j] = margin
            self._at[j] = here
            lower[j] = margin
        with np.errstate(invalid="ignore"):
            kept = self._index[~(lower >= cut)].tolist()  # a value that is not finite: kept, its row then names it
        if not kept and not self.always and self.candidates:  # every row redundant: still a QP to solve
            kept = [int(self._index[int(np.argmin(lower))])]
        return tuple(sorted(self.always + kept)), excess

    def _recentre(self, x: list[float]) -> tuple[Plan, NDArray[np.intp], int]:
        rows, excess = self.rows_at(x)
        gain = self._speed.drift_gain
        if gain is not None:  # (1 + ||A|| / lam) |x - x_r| <= E
            self._limit = excess / (1.0 + gain / self._gain)
        else:  # S(x) / lam + |x - x_r| <= T = 2 S(x_r) / lam
            self._limit = 2.0 * excess
        entry = self._cache.get(rows)
        if entry is None:  # a compiled working set holding every row needed: the others are certified redundant
            covering = [key for key in self._cache if len(key) > len(rows) and set(rows).issubset(key)]
            if covering:
                entry = self._cache[min(covering, key=len)]
        if entry is None:
            if len(self._cache) >= CACHE_SIZE:
                self._cache.pop(next(iter(self._cache)))
            entry = (self._make(rows), np.array(rows, dtype=np.intp), self.n_rows - len(rows))
            self._cache[rows] = entry
        self._ref = list(x)
        self._current = entry
        return entry
