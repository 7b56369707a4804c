"""Rows for sets of relative degree 2: a high-order CBF to keep, a predicted set to reach.

When ``L_g h = 0`` and ``L_g L_f h != 0`` (relative degree 2: a position set
of a double integrator; [`stlqp.control.reldeg`][stlqp.control.reldeg]), a row on
``h`` never sees the input. With ``tau = 1 / lam1`` (``docs/method.md``,
Relative degree 2):

* **keep**: the row is the formulation's CBF row on
  ``psi1 = L_f h + lam1 h`` with its gain ``lam2`` (``cbf_gain``): the
  exponential CBF of Nguyen and Sreenath (ACC 2016, poles ``-lam1, -lam2``),
  a high-order CBF of Xiao and Belta (CDC 2019, Def. 3, linear class-K
  functions)::

      L_f^2 h + L_g L_f h v + (lam1 + lam2) L_f h + lam1 lam2 h <= 0,

  which keeps ``{h <= 0} & {psi1 <= 0}`` invariant (their Thm. 4); a start
  must lie in it ([`first_gain_for_starts`][stlqp.control.highorder.first_gain_for_starts]).
* **reach**: the target ``{h <= 0}`` (``h`` convex) is replaced by the
  predicted set ``{h(x + tau f(x)) + m <= 0}``
  ([`PredictedSet`][stlqp.control.highorder.PredictedSet]), of relative degree
  1, on which the formulation writes its usual PT-CLF row. By convexity
  ``h(x) + tau L_f h(x) <= h(x + tau f(x))``, so once the predicted set is
  reached (and kept, as a reach row keeps its set) ``psi1 <= -m / tau``:
  ``h + m`` decays at least as ``e^(-t/tau)`` and ``h <= 0`` within
  ``tau ln(1 + h(t1) / m)`` more ([`tail_time`][stlqp.control.highorder.tail_time]);
  the state is then in the high-order safe set of a keep row on the target.

**Robust keep rows** (a bounded disturbance ``x' = f + g u + w``, ``|w| <= w_max``,
``docs/method.md``, Bounded disturbances): ``h' = L_f h + dh/dx w <= L_f h + sigma1``
with ``sigma1 >= |dh/dx|_* w_max`` (Jankovic, Automatica 2018, Sec. 3), so the row is
written on ``psi1 = L_f h + sigma1 + lam1 h``, a function of ``x`` alone: ``psi1 <= 0``
gives ``h' <= -lam1 h`` for every disturbance, and ``psi1' <= L_f psi1 + L_g psi1 u +
|dpsi1/dx|_* w_max`` is tightened the same way (a robust high-order CBF in the sense of
Tan, Cortez and Dimarogonas, IEEE TAC 67 (2022), Sec. IV, with linear class-K
functions; [`robust_composite`][stlqp.control.highorder.robust_composite]). ``sigma1`` is
the smooth upper bound [`smooth_robust_term`][stlqp.control.highorder.smooth_robust_term]
of the dual norm, so that ``dpsi1/dx`` exists everywhere and the row is sound also where
a component of ``dh/dx`` changes sign.

**Robust reach rows**: the predicted set becomes ``{h(x + tau f(x)) + tau sigma1(x) + m <= 0}``
(a function of ``x``, of relative degree 1, whose PT-CLF row is tightened by
``|dh_pred/dx|_* w_max`` as every row of relative degree 1). Once it is reached (and kept),
convexity gives ``h + tau L_f h + tau sigma1 + m <= 0``, i.e. the robust ``psi1 <= -m / tau``,
so ``h' <= L_f h + sigma1 <= -(h + m) / tau`` for every disturbance: the same tail
``tau ln(1 + h / m)`` as without one, and the state is then in the robust high-order safe set
of a keep row on the target. The margin's default is half of the largest ``-h - tau sigma1``
found inside the target ([`robust_depth`][stlqp.control.highorder.robust_depth]); a target
no deeper than ``tau sigma1`` is refused.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stlqp.control import formulations
from stlqp.control.fixedtime import FixedTimeGains, gains_for_deadline
from stlqp.control.options import ControllerOptions
from stlqp.core.dual import DualOps, add, mul
from stlqp.core.kernel import Ops
from stlqp.models.disturbance import robust_term
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Complement, Set, Tightened, positive_number
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.dependencies import set_dependencies
from stlqp.sets.separation import Separation
from stlqp.sets.smooth import Halfspace
from stlqp.sets.smoothing import SoftMaxAffine

__all__ = [
    "HighOrderError",
    "HighOrderGains",
    "PredictedSet",
    "composite",
    "robust_composite",
    "smooth_robust_term",
    "dual_norm_bound",
    "first_robust_term",
    "SMOOTHING",
    "reach_gains",
    "tail_time",
    "prediction_margin",
    "robust_depth",
    "first_gain_for_starts",
    "depth_upper_bound",
]


class HighOrderError(ValueError):
    """A row of relative degree 2 that stlqp cannot write (a non-convex reach target, an empty predicted set).

    Attributes
    ----------
    label : str
        The task's label.
    """

    def __init__(self, label: str, message: str) -> None:
        super().__init__(f"task {label!r}: {message}")
        self.label = label


@dataclass(frozen=True)
class HighOrderGains:
    """Gains of a keep row of relative degree 2.

    Attributes
    ----------
    first_gain : float
        ``lam1`` in ``psi1 = L_f h + lam1 h``.
    """

    first_gain: float


def composite(
    h: Any, lf: Any, lg: Sequence[Any], lf2: Any, lglf: Sequence[Any], gains: HighOrderGains
) -> tuple[Any, Any, list[Any]]:
    """``(psi1, L_f psi1, L_g psi1)`` of a keep row of relative degree 2 (module docstring).

    ``lf2 = L_f^2 h`` and ``lglf = L_g L_f h``; the ``L_g h`` terms are kept
    (zero for a relative degree of exactly 2) so that ``L_g psi1`` is exact.
    """
    lam1 = gains.first_gain
    return lf + lam1 * h, lf2 + lam1 * lf, [a + lam1 * b for a, b in zip(lglf, lg)]


#: ``eps`` of [`smooth_robust_term`][stlqp.control.highorder.smooth_robust_term]: ``|a| <= sqrt(a^2 + eps^2)``;
#: it adds at most ``w_max n eps`` (box) or ``w_max eps`` (ball) to ``psi1`` (units of ``dh/dx``; a
#: distance-like set has ``|dh/dx|_2 = 1``).
SMOOTHING = 1e-3


def smooth_robust_term(ops: Any, gradient: Sequence[Any], bound: float, norm: str) -> Any:
    """``sigma1``: a smooth upper bound of ``|dh/dx|_* w_max`` (the worst ``dh/dx w``, Hoelder).

    ``norm = "box"``: ``w_max sum_i sqrt((dh/dx_i)^2 + eps^2) >= w_max |dh/dx|_1``; ``"euclidean"``:
    ``w_max sqrt(|dh/dx|_2^2 + eps^2) >= w_max |dh/dx|_2`` (``eps`` = ``SMOOTHING``).
    The dual norm itself is not differentiable where a component of ``dh/dx`` (box) or the whole
    gradient (ball) is 0: the row on ``psi1`` would then hold for one one-sided derivative only (its
    Clarke gradient is a segment; Glotfelter, Cortes and Egerstedt, IEEE L-CSS 1 (2017), nonsmooth
    barrier functions, need the row for every active piece). The bound is smooth, its derivative
    ``w_max a_i a_i' / sqrt(a_i^2 + eps^2)`` is as large as that of ``|a_i|`` at most, and it exceeds the
    dual norm by at most ``w_max n eps``. Entries that are exact zeros (a set on other coordinates) are
    left out: they are 0 everywhere. On [`stlqp.core.dual.DualOps`][stlqp.core.dual.DualOps] the tangent
    is ``dsigma1/dx = w_max H a / sqrt(a^2 + eps^2)`` (componentwise for the box), ``H`` the Hessian of ``h``.
    """
    live = [v for v in gradient if not (isinstance(v, (int, float)) and v == 0.0)]
    eps2 = SMOOTHING * SMOOTHING
    if norm == "box":
        return bound * ops.total([ops.sqrt(v * v + eps2) for v in live]) if live else bound * 0.0
    return bound * ops.sqrt(ops.total([v * v for v in live] + [eps2]))


def dual_norm_bound(region: Set, norm: str) -> float | None:
    """A constant ``c >= |dh/dx|_*`` at every state, for a set whose ``h`` is not affine; ``None`` otherwise.

    From the set's ``gradient_bound`` ``G >= |dh/dx|_2`` (balls, ellipses, separations: 1; a soft
    maximum of unit-normal facets: 1, its gradient being a convex combination of the normals),
    through tightenings, complements and sets on some coordinates; for the box norm
    ``|a|_1 <= sqrt(k) |a|_2`` with ``k`` the number of coordinates ``h`` depends on. ``None`` for a
    half-space (its gradient is constant: the state's own dual norm is exact) and for sets without a
    bound (expressions).
    """
    inner = region
    while isinstance(inner, (Tightened, Complement, OnCoordinates)):
        inner = inner.base if isinstance(inner, Tightened) else inner.inner
    if isinstance(inner, Halfspace):
        return None
    bound = 1.0 if isinstance(inner, SoftMaxAffine) else inner.gradient_bound
    if bound is None:
        return None
    # a separation depends on the two robots' positions only (the other entries are exact zeros)
    k = len(inner.first) + len(inner.second) if isinstance(inner, Separation) else inner.dim
    return float(bound) if norm == "euclidean" else math.sqrt(k) * float(bound)


def first_robust_term(ops: Any, region: Set, gradient: Sequence[Any], bound: float, norm: str) -> Any:
    """``sigma1 >= |dh/dx|_* w_max`` of a high-order row: ``w_max c`` when ``c`` of
    [`dual_norm_bound`][stlqp.control.highorder.dual_norm_bound] is known (a constant: no Hessian terms in the row),
    else [`smooth_robust_term`][stlqp.control.highorder.smooth_robust_term] of ``gradient``.

    A constant avoids the Hessian of ``h`` in ``dpsi1/dx``, which for a sharp smoothed set (a soft
    maximum of sharpness ``k``: ``|H| ~ k``) tightens the row far more than ``sigma1`` itself gains.
    """
    c = dual_norm_bound(region, norm)
    return bound * c if c is not None else smooth_robust_term(ops, gradient, bound, norm)


def robust_composite(
    ops: Ops,
    h: Any,
    lf: Any,
    gradient: Sequence[Any],
    lf_slope: Sequence[Any],
    sigma: Any,
    sigma_slope: Sequence[Any],
    f: Sequence[Any] | None,
    g: Sequence[Sequence[Any]] | None,
    m: int,
    gains: HighOrderGains,
    bound: float,
    norm: str,
) -> tuple[Any, Any, list[Any]]:
    """``(psi1, L_f psi1 + |dpsi1/dx|_* w_max, L_g psi1)`` of a robust keep row of relative degree 2.

    ``psi1 = L_f h + sigma1 + lam1 h`` (module docstring), ``dpsi1/dx = d(L_f h)/dx + dsigma1/dx +
    lam1 dh/dx`` (``lf_slope``, ``sigma_slope``, ``gradient``); the formulation's CBF row on it,
    ``L_f psi1 + |dpsi1/dx|_* w_max + L_g psi1 v <= -lam2 psi1``, gives ``psi1' <= -lam2 psi1`` along every
    disturbance, so ``{h <= 0} & {psi1 <= 0}`` is invariant (Xiao and Belta 2019, Thm. 4, with the
    bounds of Jankovic 2018, Sec. 3). Without the ``sigma1`` terms and with ``w_max = 0`` it is
    [`composite`][stlqp.control.highorder.composite].
    """
    lam1 = gains.first_gain
    slope = [add(add(a, b), mul(lam1, c)) for a, b, c in zip(lf_slope, sigma_slope, gradient)]
    psi = lf + sigma + lam1 * h
    lf_psi: Any = 0.0 if f is None else ops.dot(slope, f)
    if g is None:
        lg_psi = list(slope)
    else:
        lg_psi = [ops.dot(slope, [row[c] for row in g]) for c in range(m)]
    return psi, lf_psi + robust_term(ops, slope, bound, norm), lg_psi


@dataclass(frozen=True, eq=False)
class PredictedSet(Set):
    """``{x | h_base(x + tau f(x)) + margin <= 0}``: the target seen from the state predicted ``tau`` ahead.

    The gradient is ``(I + tau J_f)' dh/dx (x + tau f(x))``, with the model's
    Jacobian ``J_f`` from dual numbers ([`stlqp.core.dual`][stlqp.core.dual]).
    Reaching it implies reaching the base set when ``h_base`` is convex
    (module docstring).

    Parameters
    ----------
    base : Set
        The reach target (convex ``h``).
    system : ControlAffine
    horizon : float
        ``tau > 0``.
    margin : float
        ``m > 0``.
    disturbance : (float, str) or None
        ``(w_max, norm)`` of the robust rows: the set is then
        ``{h_base(x + tau f(x)) + tau sigma1(x) + m <= 0}``, ``sigma1`` of
        [`first_robust_term`][stlqp.control.highorder.first_robust_term] on ``dh_base/dx`` at ``x``, so that
        reaching it gives the robust ``psi1 = L_f h + sigma1 + lam1 h <= -m / tau`` (module docstring).
    """

    base: Set
    system: ControlAffine = field(repr=False)
    horizon: float
    margin: float
    disturbance: tuple[float, str] | None = None
    #: For ``f = A x``: the non-zero entries of ``A`` by row and by column, ``(j, A_ij)`` and ``(i, A_ij)``.
    _sparse: tuple[list, list] | None = field(init=False, repr=False, compare=False, default=None)

    def __post_init__(self) -> None:
        object.__setattr__(self, "horizon", positive_number(self.horizon, "prediction horizon"))
        object.__setattr__(self, "margin", positive_number(self.margin, "prediction margin"))
        if self.base.dim != self.system.state_dim:
            raise ValueError(f"the set has dimension {self.base.dim}, the state has {self.system.state_dim}")
        if self.system.linear is not None:  # read once, not at every evaluation
            A = self.system.linear[0]
            n = A.shape[0]
            rows = [[(j, float(A[i, j])) for j in np.flatnonzero(A[i]).tolist()] for i in range(n)]
            columns = [[(i, float(A[i, j])) for i in np.flatnonzero(A[:, j]).tolist()] for j in range(n)]
            object.__setattr__(self, "_sparse", (rows, columns))

    @property
    def smooth(self) -> bool:  # type: ignore[override]  # read-only, from the base set; a class attribute elsewhere
        return self.base.smooth

    @property
    def distance_like(self) -> bool:  # type: ignore[override]  # h is taken at another point
        return False

    @property
    def dim(self) -> int:
        return self.base.dim

    def formula(self, ops, x):
        n, tau = len(x), self.horizon
        dual = DualOps(ops, n)
        if self.system.linear is not None:  # f = A x, J_f = A: no dual numbers (same h and gradient)
            h, gradient = self._linear_formula(ops, x)
        else:
            fd, _ = self.system.vector_field(dual, dual.variables(x))
            if fd is None:  # no drift: the prediction is the state itself
                h, gradient = self.base.formula(ops, x)
            else:
                f = [dual.value(v) for v in fd]
                jacobian = [dual.tangent(v) for v in fd]  # J_f[i][j] = d f_i / d x_j
                h, gy = self.base.formula(ops, [xi + tau * fi for xi, fi in zip(x, f)])
                gradient = [gy[j] + tau * ops.dot([row[j] for row in jacobian], gy) for j in range(n)]
        if self.disturbance is not None:  # + tau sigma1(x), its gradient from the Hessian of h at x
            w, norm = self.disturbance
            c = dual_norm_bound(self.base, norm)
            if c is not None:  # first_robust_term's constant
                h = h + tau * w * c
            else:
                _, gx = self.base.formula(dual, dual.variables(x))
                term = smooth_robust_term(dual, gx, w, norm)
                h = h + tau * dual.value(term)
                gradient = [add(a, mul(tau, b)) for a, b in zip(gradient, dual.tangent(term))]
        return h + self.margin, gradient

    def _linear_formula(self, ops, x):
        """``h(x + tau A x)`` (without the margin) for [`formula`][stlqp.control.highorder.PredictedSet.formula]
        when ``f = A x``, and the gradient ``(I + tau A)' dh/dx``, with the zero entries of ``A`` left out
        (the generated row code of a team's block-diagonal ``A`` stays short)."""
        rows, columns = self._sparse  # set for a linear model (the caller checked)
        tau = self.horizon
        predicted = [x[i] + tau * _combination(ops, row, x) if row else x[i] for i, row in enumerate(rows)]
        h, gy = self.base.formula(ops, predicted)
        gradient = [gy[j] + tau * _combination(ops, col, gy) if col else gy[j] for j, col in enumerate(columns)]
        return h, gradient

    def dependencies(self) -> tuple[int, ...] | None:
        """The coordinates ``h`` depends on for a linear model: the base set's ``D`` and every ``j`` with
        ``A[D, j] != 0`` (``x + tau A x`` on ``D``); ``None`` for another model."""
        if self.system.linear is None:
            return None
        base = list(set_dependencies(self.base, self.system.state_dim))
        A = self.system.linear[0]
        return tuple(sorted(set(base) | set(np.flatnonzero(np.any(A[base] != 0.0, axis=0)).tolist())))

    def bounding_box(self):
        return None

    def sampling_box(self):
        return self.base.sampling_box()

    def describe(self) -> str:
        text = f"({self.base.describe()}) at the state predicted {self.horizon:g} s ahead, tightened by {self.margin:g}"
        if self.disturbance is not None:
            text += f" and by {self.horizon:g} sigma1 of the disturbance bound {self.disturbance[0]:g}"
        return text


def robust_depth(
    target: Set, states: NDArray[np.float64], horizon: float, disturbance: tuple[float, str]
) -> float | None:
    """The largest ``-h - tau sigma1`` of ``target`` at ``states`` inside it: the room left for the margin ``m``.

    A state with ``h + tau sigma1 + m <= 0`` at rest lies in the robust predicted set
    ([`PredictedSet`][stlqp.control.highorder.PredictedSet] with ``disturbance``), so ``m`` below this keeps
    that set non-empty. ``None`` when no sample is inside or none has room.
    """
    with np.errstate(all="ignore"):
        values, gradients = target.value_and_gradient(states)
    values = np.broadcast_to(np.asarray(values, dtype=float), states.shape[:1])
    gradients = np.broadcast_to(np.asarray(gradients, dtype=float), states.shape)
    w, norm = disturbance
    live = gradients[:, np.any(gradients != 0.0, axis=0)]  # entries that are 0 everywhere: left out, as in the rows
    eps2 = SMOOTHING * SMOOTHING
    c = dual_norm_bound(target, norm)
    if c is not None:  # first_robust_term's constant
        sigma = np.full(values.shape, w * c)
    elif norm == "box":
        sigma = w * np.sqrt(live**2 + eps2).sum(axis=1)
    else:
        sigma = w * np.sqrt((live**2).sum(axis=1) + eps2)
    room = -values - horizon * sigma
    room = room[np.isfinite(room) & (values < 0.0) & (room > 0.0)]
    return float(room.max()) if room.size else None


def _combination(ops, terms: list[tuple[int, float]], values):
    """``sum_k a_k values[j_k]`` over ``terms = [(j_k, a_k)]`` (non-empty), unit coefficients without a product."""
    total = None
    for j, a in terms:
        term = values[j] if a == 1.0 else a * values[j]
        total = term if total is None else total + term
    return total


def reach_gains(window: float, order: int, options: ControllerOptions) -> FixedTimeGains:
    """The PT-CLF gains of a reach row with ``window`` from the phase start to its deadline.

    Relative degree 1: gains for the whole window (paper, Theorem 5). Relative
    degree 2: for the share ``options.approach_share`` of it, the rest being
    for the tail ([`tail_time`][stlqp.control.highorder.tail_time]). The gain
    rule is the formulation's
    ([`Formulation.gain_rule`][stlqp.control.formulations.base.Formulation.gain_rule]).
    """
    rule = formulations.get(options.formulation).gain_rule(options)
    time = window if order == 1 else options.approach_share * window
    return gains_for_deadline(time, options.mu, rule)


def tail_time(h: float, target: PredictedSet) -> float:
    """Time for ``h`` to fall from ``h`` to 0 once the predicted set is kept: ``tau ln(1 + h / m)``.

    From ``psi1 = h' + h / tau <= -m / tau``: ``(h + m)(t) <= (h + m)(t1) e^(-(t - t1)/tau)``.
    """
    return target.horizon * math.log1p(h / target.margin) if h > 0.0 else 0.0


def prediction_margin(target: Set, states: NDArray[np.float64], share: float = 0.5) -> float | None:
    """``m`` for a predicted set: ``share`` of the largest depth ``-h`` of ``target`` at ``states``.

    For a distance-like ``h`` the largest ``-h`` over samples inside is a lower
    bound on the target's depth, so ``{h + m <= 0}`` is not empty. ``None``
    when no sample is inside.
    """
    with np.errstate(all="ignore"):
        values = np.asarray(target.value(states), dtype=float)
    inside = values[np.isfinite(values) & (values < 0.0)]
    return share * float(-inside.min()) if inside.size else None


def depth_upper_bound(target: Set) -> float | None:
    """An upper bound on the depth ``max -h`` of a distance-like set: half the smallest side of its box.

    Through a tightening (the depth falls by the margin) and a set on some
    coordinates (its inner set's box); ``None`` without a finite box.
    """
    if isinstance(target, Tightened):
        base = depth_upper_bound(target.base)
        return None if base is None else base - target.margin
    if isinstance(target, OnCoordinates):
        return depth_upper_bound(target.inner)
    box = target.bounding_box()
    if box is None:
        return None
    sides = np.asarray(box[1], dtype=float) - np.asarray(box[0], dtype=float)
    return float(0.5 * sides.min()) if np.all(np.isfinite(sides)) else None


def first_gain_for_starts(
    h: NDArray[np.float64], lf: NDArray[np.float64], default: float, factor: float = 1.25
) -> float | None:
    """The smallest ``lam1 >= default`` with every start in ``{psi1 = L_f h + lam1 h <= 0}``.

    ``h`` and ``L_f h`` of one keep set at the starts (all with ``h <= 0``). A
    start with ``L_f h > 0`` needs ``lam1 >= L_f h / (-h)``; the needed gain is
    raised by ``factor`` to keep the start strictly inside. ``None`` when a
    start on the boundary (``h = 0``) moves outward: no gain puts it inside.
    """
    need = default
    for value, rate in zip(np.asarray(h, dtype=float).tolist(), np.asarray(lf, dtype=float).tolist()):
        if rate <= 0.0:
            continue
        if value >= 0.0:
            return None
        need = max(need, factor * rate / -value)
    return need if math.isfinite(need) else None  # h so close to 0 that no finite gain is enough
