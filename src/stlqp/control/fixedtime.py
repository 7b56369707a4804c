"""Fixed-time exponents, gains for a deadline, and settling-time bounds.

Problem solved
--------------
A prescribed-time CLF row asks ``dV/dt <= -a1 V^g1 - a2 V^g2`` with
``g1 = 1 + 1/mu > 1`` and ``g2 = 1 - 1/mu in (0, 1)``. Given a deadline ``T``
this module chooses ``(a1, a2)`` so that every solution of the comparison
system ``w' = -a1 w^g1 - a2 w^g2`` reaches 0 by ``T`` whatever ``w(0)``, and
computes the settling-time bounds that justify the choice:

* Polyakov (2012), Lemma 1 / paper Theorem 1:
  ``T <= 1/(a1 (g1 - 1)) + 1/(a2 (1 - g2))``.  The paper's rule (QP u P1,
  constraints (a1 T const)-(a2 T const)) asks ``a1 (g1-1) >= 2/T`` and
  ``a2 (1-g2) >= 2/T``, i.e. ``a1 = a2 = 2 mu / T``.
* Parsegov, Polyakov, Shcherbakov (2012) for ``g = 1 +- 1/mu``: with
  ``w = V^(1/mu)``, ``w' <= -(a1 w^2 + a2)/mu``, so
  ``T <= mu pi / (2 sqrt(a1 a2))``, the exact worst case. The ``tight`` rule
  ``a1 = a2 = mu pi / (2 T)`` makes this bound exactly ``T``.
* With a linear slack term, ``V' <= -a1 V^g1 - a2 V^g2 + delta V`` and
  ``0 <= delta < 2 sqrt(a1 a2)``: ``w' <= -(a1 w^2 - delta w + a2)/mu`` and
  ``T <= mu/(a1 k1) (pi/2 - atan(k2/k1))`` with
  ``k1 = sqrt(4 a1 a2 - delta^2)/(2 a1)``, ``k2 = -delta/(2 a1)``
  (Garg, Arabi, Panagou, Automatica 141 (2022) 110314, Lemma 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.kernel import ARRAY_OPS, FLOAT_OPS, CodeOps, Ops

__all__ = [
    "GainRule",
    "FixedTimeGains",
    "exponents",
    "gains_for_deadline",
    "settling_time_polyakov",
    "settling_time_parsegov",
    "settling_time_with_slack",
    "largest_admissible_slack",
]

GainRule = Literal["paper", "tight"]


def _check_mu(mu: float) -> float:
    mu = float(mu)
    if not math.isfinite(mu) or mu <= 1.0:
        raise ValueError(f"mu must be a finite number > 1 (so that 0 < 1 - 1/mu < 1), got {mu}")
    return mu


def exponents(mu: float) -> tuple[float, float]:
    """Return ``(gamma1, gamma2) = (1 + 1/mu, 1 - 1/mu)`` (paper, Theorem 2).

    Parameters
    ----------
    mu : float
        Exponent parameter, ``mu > 1``.
    """
    mu = _check_mu(mu)
    return 1.0 + 1.0 / mu, 1.0 - 1.0 / mu


@dataclass(frozen=True)
class FixedTimeGains:
    """Gains of one PT-CLF row and the guarantee they give.

    Attributes
    ----------
    a1, a2 : float
        Coefficients of ``V^gamma1`` and ``V^gamma2``.
    gamma1, gamma2 : float
        Exponents ``1 + 1/mu`` and ``1 - 1/mu``.
    mu : float
        Exponent parameter.
    deadline : float
        The time ``T`` the gains were chosen for.
    rule : str
        ``"paper"`` or ``"tight"``.
    """

    a1: float
    a2: float
    gamma1: float
    gamma2: float
    mu: float
    deadline: float
    rule: GainRule

    @property
    def settling_bound(self) -> float:
        """The tightest settling-time bound these gains have (Parsegov 2012)."""
        return settling_time_parsegov(self.a1, self.a2, self.mu)

    @overload
    def settling_bound_with_slack(self, delta: float | np.floating[Any]) -> float: ...

    @overload
    def settling_bound_with_slack(self, delta: ArrayLike) -> NDArray[np.float64]: ...

    def settling_bound_with_slack(self, delta: ArrayLike) -> float | NDArray[np.float64]:
        """Settling-time bound when the row is relaxed by ``delta V`` (Garg et al. 2022)."""
        return settling_time_with_slack(self.a1, self.a2, self.mu, delta)

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the compiled [`slack_bound`][stlqp.control.fixedtime.FixedTimeGains.slack_bound] (rebuilt on use)."""
        return {k: v for k, v in self.__dict__.items() if k != "_slack_bound"}

    def slack_bound(self, delta: float) -> float:
        """[`settling_bound_with_slack`][stlqp.control.fixedtime.FixedTimeGains.settling_bound_with_slack]
        for one float ``delta >= 0``, without the argument checks (the controller's hot path).

        The same formula as generated straight-line code with these gains inlined
        ([`stlqp.core.kernel.CodeOps`][stlqp.core.kernel.CodeOps]), compiled on first use.
        """
        fn = self.__dict__.get("_slack_bound")
        if fn is None:
            ops = CodeOps(("delta",))
            bound = _lemma1_bound(ops, self.a1, self.a2, self.mu, ops.symbol("delta"), None)
            ops.line(f"return {ops.text(bound)}")
            fn = ops.compile("slack_bound", "<stlqp.control.fixedtime: slack bound>")
            if fn is None:  # pragma: no cover - a few lines always compile
                return float(_lemma1_bound(FLOAT_OPS, self.a1, self.a2, self.mu, delta, None))
            object.__setattr__(self, "_slack_bound", fn)
        return float(fn(delta))


def gains_for_deadline(deadline: float, mu: float, rule: GainRule = "tight") -> FixedTimeGains:
    """Gains ``(a1, a2)`` that bring ``V`` to 0 within ``deadline`` from any start.

    Parameters
    ----------
    deadline : float
        Prescribed time ``T > 0``.
    mu : float
        Exponent parameter, ``gamma = 1 +- 1/mu``.
    rule : {"tight", "paper"}
        ``"paper"``: ``a1 (g1 - 1) = a2 (1 - g2) = 2/T`` (paper, QP u P1), for which
        Polyakov's bound equals ``T``. ``"tight"``: ``a1 = a2 = mu pi / (2 T)``,
        for which the exact worst-case settling time equals ``T``.

    Returns
    -------
    FixedTimeGains
    """
    deadline = float(deadline)
    if not math.isfinite(deadline) or deadline <= 0.0:
        raise ValueError(f"deadline must be a positive finite time, got {deadline}")
    gamma1, gamma2 = exponents(mu)
    if rule == "paper":
        a1 = 2.0 / (deadline * (gamma1 - 1.0))
        a2 = 2.0 / (deadline * (1.0 - gamma2))
    elif rule == "tight":
        a1 = a2 = mu * math.pi / (2.0 * deadline)
    else:
        raise ValueError(f"gain rule must be 'paper' or 'tight', got {rule!r}")
    return FixedTimeGains(a1, a2, gamma1, gamma2, float(mu), deadline, rule)


def settling_time_polyakov(a1: float, a2: float, gamma1: float, gamma2: float) -> float:
    """Polyakov's bound ``1/(a1 (gamma1-1)) + 1/(a2 (1-gamma2))`` (paper, Theorem 1)."""
    if a1 <= 0 or a2 <= 0 or gamma1 <= 1 or not 0 < gamma2 < 1:
        raise ValueError("need a1, a2 > 0, gamma1 > 1, 0 < gamma2 < 1")
    return 1.0 / (a1 * (gamma1 - 1.0)) + 1.0 / (a2 * (1.0 - gamma2))


def settling_time_parsegov(a1: float, a2: float, mu: float) -> float:
    """Exact worst-case settling time ``mu pi / (2 sqrt(a1 a2))`` for ``gamma = 1 +- 1/mu``.

    Parsegov, Polyakov, Shcherbakov (2012). It is the supremum
    over ``V(0)`` of the settling time of ``V' = -a1 V^g1 - a2 V^g2``.
    """
    if a1 <= 0 or a2 <= 0:
        raise ValueError("need a1, a2 > 0")
    return _check_mu(mu) * math.pi / (2.0 * math.sqrt(a1 * a2))


def largest_admissible_slack(a1: float, a2: float) -> float:
    """The supremum ``2 sqrt(a1 a2)`` of slack values that keep a finite bound."""
    return 2.0 * math.sqrt(a1 * a2)


@overload
def settling_time_with_slack(
    a1: float, a2: float, mu: float, delta: float | np.floating[Any], initial_value: float = ...
) -> float: ...


@overload
def settling_time_with_slack(
    a1: float, a2: float, mu: float, delta: ArrayLike, initial_value: float = ...
) -> NDArray[np.float64]: ...


def settling_time_with_slack(
    a1: float, a2: float, mu: float, delta: ArrayLike, initial_value: float = math.inf
) -> float | NDArray[np.float64]:
    """Settling-time bound of ``V' <= -a1 V^g1 - a2 V^g2 + delta V``; ``delta`` may be an array.

    Garg, Arabi, Panagou (2022), Lemma 1: with ``w = V^(1/mu)`` the time to
    reach 0 from ``w0 = V(0)^(1/mu)`` is

    ``mu/(a1 k1) (atan((w0 + k2)/k1) - atan(k2/k1))``,
    ``k1 = sqrt(4 a1 a2 - delta^2) / (2 a1)``, ``k2 = -delta / (2 a1)``,

    which tends to ``mu/(a1 k1) (pi/2 - atan(k2/k1))`` as ``w0 -> inf``.

    Parameters
    ----------
    a1, a2 : float
        Positive gains.
    mu : float
        Exponent parameter.
    delta : float or array_like
        Slack coefficient, ``delta >= 0``; the bound is infinite when
        ``delta >= 2 sqrt(a1 a2)``.
    initial_value : float, optional
        ``V(0)``; the default (infinity) gives the bound over all starts.

    Returns
    -------
    float for a number ``delta``, else an array of its shape
    """
    mu = _check_mu(mu)
    if a1 <= 0 or a2 <= 0:
        raise ValueError("need a1, a2 > 0")
    number = isinstance(delta, (int, float, np.floating))
    if initial_value <= 0.0:
        return 0.0 if number else np.zeros(np.shape(delta))
    start = None if math.isinf(initial_value) else initial_value ** (1.0 / mu)
    if isinstance(delta, (int, float, np.floating)):  # `number`, spelt out for the type checker
        delta = float(delta)
        if delta < 0:
            raise ValueError(f"slack delta must be >= 0, got {delta}")
        return float(_lemma1_bound(FLOAT_OPS, a1, a2, mu, delta, start))
    delta = np.asarray(delta, dtype=float)
    if np.any(delta < 0):
        raise ValueError(f"slack delta must be >= 0, got {delta.min()}")
    return np.asarray(_lemma1_bound(ARRAY_OPS, a1, a2, mu, delta, start), dtype=float)


def _lemma1_bound(ops: Ops, a1: float, a2: float, mu: float, delta: Any, start: float | None) -> Any:
    """The bound of [`settling_time_with_slack`][stlqp.control.fixedtime.settling_time_with_slack] with the kernel's
    ``ops`` (infinite without a real ``k1``)."""
    disc = 4.0 * a1 * a2 - delta * delta
    finite = disc > 0.0
    k1 = ops.sqrt(ops.where(finite, disc, 1.0)) / (2.0 * a1)
    k2 = -delta / (2.0 * a1)
    top = math.pi / 2.0 if start is None else ops.atan((start + k2) / k1)
    return ops.where(finite, mu / (a1 * k1) * (top - ops.atan(k2 / k1)), math.inf)
