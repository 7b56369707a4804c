"""The QP's reference input: deeper than the margin, and a user's nominal policy.

The sound QP minimises ``1/2 |v|^2``: a PT-CLF drives ``h`` of its target to
the tightened boundary and the state parks there, so a satisfied run has
robustness equal to its margin. Its rows do not change when the cost becomes
``1/2 |v - v_ref|^2``; only which admissible input is chosen does. Two
references, added:

* ``deep`` (``controller.objective``): a descent of the soft maximum of the
  *held* rows (every keep row, and every reach row whose target is reached,
  ``h <= REACHED``), ``LSE_s(h) = s log sum_j exp(h_j / s)`` (Boyd and
  Vandenberghe, *Convex Optimization*, 2004, Sec. 3.1.5):
  ``v_deep = -c sum_j w_j L_g h_j``, ``w_j = exp((h_j - max h)/s) / sum``.
  Along ``x' = f + g v_deep`` the rate of ``LSE_s`` is
  ``sum_j w_j L_f h_j - c |sum_j w_j L_g h_j|^2``: the least depth over the
  held sets grows until it is largest (for a single integrator, the gradient
  flow of the soft maximum);
* a nominal policy ``u_nom(t, x)`` (``Controller(..., nominal=...)``, spec
  ``controller.nominal``): the QP becomes the safety filter
  ``min |v - u_nom|^2`` under the same rows.

Why the guarantees stay: ``docs/method.md``, "Robustness beyond the margin".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.kernel import Ops

if TYPE_CHECKING:
    from stlqp.core.expr import ExpressionFunction

__all__ = ["REACHED", "ExpressionPolicy", "deep_reference", "nominal_input", "nominal_batch"]

#: A reach row counts as held once ``h <= REACHED``. Not 0: the PT-CLF rate ``a2 h^(1 - 1/mu)`` falls
#: below daqp's primal tolerance (1e-9) near ``h = 0``, so the sampled state stalls at ``h ~ 1e-12``
#: outside the tightened target (measured, scenario 2 at dt = 1e-3) and would never count as reached.
REACHED = 1e-6


def deep_reference(
    ops: Ops, h: Sequence[Any], lg: Sequence[Sequence[Any]], n_keep: int, gain: float, spread: float
) -> list[Any]:
    """``v_deep = -c sum_j w_j L_g h_j`` over the held rows (module docstring), with the kernel's ``ops``.

    Written once for one state (``FLOAT_OPS``), batches (``ARRAY_OPS``) and the controller's generated
    code ([`stlqp.control.rows.compile_assemble`][stlqp.control.rows.compile_assemble]). The weights are taken
    relative to the largest held ``h`` (so the largest weight is 1 and nothing overflows); with no
    held row ``v_deep = 0``.

    Parameters
    ----------
    ops : FloatOps, ArrayOps or CodeOps
    h : sequence
        Per task row (keep rows, then reach rows) its ``h`` as the formulation sees it.
    lg : sequence of sequence
        Per task row ``L_g h`` (``m`` entries).
    n_keep : int
        The first ``n_keep`` rows are keep rows (always held); a reach row is held once ``h <= REACHED``.
    gain, spread : float
        ``c`` and ``s``.
    """
    m = len(lg[0]) if len(lg) else 0
    if not len(h):
        return [0.0] * m
    pending = [None] * n_keep + [value > REACHED for value in h[n_keep:]]  # reach rows not yet held
    top = ops.maximum([v if out is None else ops.where(out, -1e300, v) for v, out in zip(h, pending)])
    weights = []
    for v, out in zip(h, pending):
        if out is None:
            weights.append(ops.exp((v - top) / spread))
        else:  # exp(0) for a row not held, then weight 0: nothing overflows
            weights.append(ops.where(out, 0.0, ops.exp((ops.where(out, top, v) - top) / spread)))
    scale = -gain / ops.maximum([ops.total(weights), 1.0])  # the largest held weight is 1; none held: 0
    return [scale * ops.total([w * row[c] for w, row in zip(weights, lg)]) for c in range(m)]


@dataclass(frozen=True)
class ExpressionPolicy:
    """A nominal policy ``u_nom(t, x)`` given as expressions of ``t`` and the state (spec ``controller.nominal``).

    Parameters
    ----------
    expressions : tuple of str
        One per input, in the names of ``state_names`` and ``t`` (the grammar of ``docs/spec-format.md``).
    state_names : tuple of str
    where : str
        Prefix of error messages (the spec key).
    """

    expressions: tuple[str, ...]
    state_names: tuple[str, ...]
    where: str = "controller.nominal"
    function: ExpressionFunction = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        from stlqp.core.expr import compile_vector  # here: SymPy costs most of a second to import

        names = ("t", *self.state_names)
        object.__setattr__(self, "expressions", tuple(self.expressions))
        object.__setattr__(self, "state_names", tuple(self.state_names))
        object.__setattr__(self, "function", compile_vector(list(self.expressions), names, self.where).function)

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.expressions, self.state_names, self.where))

    def __call__(self, t: float, x: ArrayLike) -> NDArray[np.float64]:
        """``u_nom(t, x)`` at one state."""
        return np.array(self.floats(float(t), np.asarray(x, dtype=float).tolist()))

    def floats(self, t: float, x: list[float]) -> list[float]:
        """``u_nom(t, x)`` for one state given as floats, in plain Python (the controller's path)."""
        return self.function.floats([t, *x])

    def batch(self, t: float, X: NDArray[np.float64]) -> NDArray[np.float64]:
        """``u_nom(t, x)`` for every row of ``X`` ``(N, n)``: ``(N, m)``."""
        columns = np.column_stack([np.full(X.shape[0], float(t)), X])
        return np.asarray(self.function(columns), dtype=float).reshape(X.shape[0], len(self.expressions))


def nominal_input(policy: Any, t: float, x: NDArray[np.float64], m: int) -> list[float]:
    """``policy(t, x)`` as ``m`` finite floats.

    Raises
    ------
    FloatingPointError
        If the policy returns anything but ``m`` finite numbers (naming ``t``, ``x`` and what it returned).
    """
    if isinstance(policy, ExpressionPolicy):
        u = policy.floats(float(t), x.tolist())
        if math.isfinite(sum(u)):
            return u
    raw = policy(t, x)
    try:
        u = raw.tolist() if type(raw) is np.ndarray and raw.ndim == 1 else np.asarray(raw, dtype=float).ravel().tolist()
    except (TypeError, ValueError):
        raise FloatingPointError(f"the nominal policy returned {raw!r} at t = {t}, x = {x.tolist()}") from None
    if len(u) != m or not all(isinstance(v, float) for v in u) or not math.isfinite(sum(u)):
        u = np.asarray(u, dtype=float).tolist() if len(u) == m else u
        if len(u) != m or not all(math.isfinite(v) for v in u):
            raise FloatingPointError(
                f"the nominal policy must return {m} finite numbers, got {u} at t = {t}, x = {x.tolist()}"
            )
    return u


def nominal_batch(policy: Any, t: float, X: NDArray[np.float64], m: int) -> NDArray[np.float64]:
    """``policy(t, x)`` for every state of ``X`` (vectorised for an [`ExpressionPolicy`][stlqp.control.objective.ExpressionPolicy])."""
    if isinstance(policy, ExpressionPolicy):
        U = policy.batch(t, X)
        if U.shape == (X.shape[0], m) and np.all(np.isfinite(U)):
            return U
    return np.array([nominal_input(policy, t, x, m) for x in X], dtype=float).reshape(X.shape[0], m)
