"""Bounded additive disturbances: the model, the robust tightening of a row, the disturbance signals.

The plant is ``x' = f(x) + g(x) u + w`` with ``w`` bounded either per
component (``norm = "box"``: ``|w_i| <= w_max``) or in Euclidean norm
(``norm = "euclidean"``: ``|w|_2 <= w_max``). Along the disturbed plant a
row's function changes at ``h' = L_f h + L_g h u + dh/dx w``, and over every
admissible ``w`` the worst case is ``dh/dx w <= |dh/dx|_* w_max`` with
``|.|_*`` the dual norm (Hoelder's inequality): ``|dh/dx|_1`` for the box,
``|dh/dx|_2`` for the ball ([`robust_term`][stlqp.models.disturbance.robust_term]). A row
written with ``L_f h + |dh/dx|_* w_max`` in place of ``L_f h`` therefore
holds for every disturbance (Jankovic, "Robust control barrier functions for
constrained stabilization of nonlinear systems", Automatica 96 (2018)
274-283, Sec. 3; ``docs/method.md``, "Bounded disturbances").

The signals ([`signal`][stlqp.models.disturbance.signal], [`adversarial`][stlqp.models.disturbance.adversarial])
are held over each control period, like the input: ``uniform`` draws ``w``
uniformly from the bound's box or ball, seeded per run by the spec's seed and
the run's initial state (the same start gives the same draws in ``stlqp run``
and in a sweep); ``constant`` is ``w_max`` times a fixed direction scaled to
the boundary; ``adversarial`` pushes out of the most active keep row,
``w = w_max sign(dh/dx)`` (box) or ``w_max dh/dx / |dh/dx|`` (ball), the
maximiser of ``dh/dx w`` (for a row of relative degree 2 the same with ``dpsi1/dx``,
[`stlqp.sim.disturbed`][stlqp.sim.disturbed]).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.kernel import Ops
from stlqp.models.dynamics import ControlAffine

__all__ = ["Disturbance", "KINDS", "NORMS", "robust_term", "signal", "adversarial", "with_disturbance_input"]

#: Disturbance signals: uniform random, constant at the bound, adversarial (out of the most active keep row).
KINDS = ("uniform", "constant", "adversarial")
#: The norms of the bound ``|w| <= w_max``: per component, or Euclidean.
NORMS = ("box", "euclidean")


@dataclass(frozen=True)
class Disturbance:
    """An additive disturbance ``|w| <= bound`` of the plant ``x' = f(x) + g(x) u + w`` (spec ``[disturbance]``).

    Attributes
    ----------
    bound : float
        ``w_max >= 0``.
    kind : {"uniform", "constant", "adversarial"}
        The signal the simulator applies (module docstring).
    norm : {"box", "euclidean"}
        ``|w_i| <= w_max`` per component, or ``|w|_2 <= w_max``.
    seed : int
        Seed of the ``uniform`` draws (with each run's initial state).
    direction : tuple of float or None
        The direction of a ``constant`` disturbance (scaled to the bound); ``None``: all ones.
    robust : bool
        The controller's rows are tightened by ``|dh/dx|_* bound`` (``controller.robust`` default).
    """

    bound: float
    kind: str = "uniform"
    norm: str = "box"
    seed: int = 0
    direction: tuple[float, ...] | None = None
    robust: bool = True

    def __post_init__(self) -> None:
        b = self.bound
        if isinstance(b, bool) or not isinstance(b, (int, float)) or not (math.isfinite(b) and b >= 0):
            raise ValueError(f"bound must be a finite number >= 0, got {b!r}")
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.norm not in NORMS:
            raise ValueError(f"norm must be one of {', '.join(NORMS)}, got {self.norm!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        if not isinstance(self.robust, bool):
            raise ValueError(f"robust must be true or false, got {self.robust!r}")
        if self.direction is not None:
            d = np.asarray(self.direction, dtype=float)
            if d.ndim != 1 or not np.all(np.isfinite(d)) or not np.any(d):
                raise ValueError(f"direction must be a nonzero list of finite numbers, got {list(self.direction)}")

    @property
    def robust_bound(self) -> float:
        """The ``w_max`` the controller's rows are tightened for: ``bound`` when ``robust``, else 0."""
        return float(self.bound) if self.robust else 0.0

    def to_boundary(self, direction: ArrayLike) -> NDArray[np.float64]:
        """``direction`` (nonzero) scaled onto the boundary of the bound: ``|w|_inf`` or ``|w|_2`` equal to ``bound``."""
        d = np.asarray(direction, dtype=float)
        size = np.max(np.abs(d), axis=-1) if self.norm == "box" else np.linalg.norm(d, axis=-1)
        return self.bound * d / np.maximum(size, 1e-300)[..., None]


def robust_term(ops: Ops, gradient: Sequence[Any], bound: float, norm: str) -> Any:
    """``|dh/dx|_* w_max``: the largest ``dh/dx w`` over ``|w| <= w_max`` (Hoelder; module docstring).

    ``norm = "box"``: ``w_max sum_i |dh/dx_i|``; ``"euclidean"``: ``w_max |dh/dx|_2``.
    """
    if norm == "box":
        return bound * ops.total([ops.abs(v) for v in gradient])
    return bound * ops.hypot(list(gradient))


def _rng(disturbance: Disturbance, x0: ArrayLike) -> np.random.Generator:
    """The run's generator: the seed and the bits of its initial state (the same start, the same draws)."""
    words = np.frombuffer(np.ascontiguousarray(np.asarray(x0, dtype=np.float64)).tobytes(), dtype=np.uint32)
    return np.random.default_rng([disturbance.seed, *words.tolist()])


def signal(disturbance: Disturbance, x0: ArrayLike, n_steps: int) -> NDArray[np.float64] | None:
    """``w`` per control period of one run, shape ``(n_steps, n)``; ``None`` for ``adversarial`` (state feedback).

    ``uniform``: box, each component uniform on ``[-w_max, w_max]``; ball, a direction uniform on the
    sphere (normalised Gaussian) at radius ``w_max U^(1/n)`` (uniform in the ball; Muller 1959).
    ``constant``: ``direction`` (or all ones) on the boundary, every period.
    """
    n = np.asarray(x0, dtype=float).reshape(-1).shape[0]
    if disturbance.kind == "adversarial":
        return None
    if disturbance.kind == "constant":
        direction = np.ones(n) if disturbance.direction is None else np.asarray(disturbance.direction, dtype=float)
        if direction.shape != (n,):
            raise ValueError(f"disturbance direction has {direction.shape[0]} entries, the state has {n}")
        return np.broadcast_to(disturbance.to_boundary(direction), (n_steps, n)).copy()
    rng = _rng(disturbance, x0)
    if disturbance.norm == "box":
        return rng.uniform(-disturbance.bound, disturbance.bound, size=(n_steps, n))
    normal = rng.standard_normal((n_steps, n))
    radius = disturbance.bound * rng.uniform(0.0, 1.0, size=(n_steps, 1)) ** (1.0 / n)
    return radius * normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)


def adversarial(disturbance: Disturbance, gradient: ArrayLike) -> NDArray[np.float64]:
    """The ``w`` of largest ``dh/dx w`` on the bound: ``w_max sign(dh/dx)`` (box), ``w_max dh/dx/|dh/dx|`` (ball).

    ``gradient`` has shape ``(n,)`` or ``(N, n)``; a zero gradient gives ``w = 0``.
    """
    grad = np.asarray(gradient, dtype=float)
    if disturbance.norm == "box":
        return disturbance.bound * np.sign(grad)
    size = np.linalg.norm(grad, axis=-1, keepdims=True)
    return disturbance.bound * np.where(size > 0, grad / np.maximum(size, 1e-300), 0.0)


def with_disturbance_input(system: ControlAffine) -> ControlAffine:
    """The plant with ``w`` as further inputs: ``x' = f(x) + [g(x), I] (u, w)``.

    Held over each control period like ``u``, ``w`` then enters every integrator of the simulator as an
    input (a linear model stays linear, ``(A, [B, I])``, and is integrated exactly).
    """
    n, m = system.state_dim, system.input_dim
    eye = np.eye(n)

    def g(x: NDArray[np.float64]) -> NDArray[np.float64]:
        x = np.asarray(x, dtype=float)
        gx = system.input_matrix(x)
        return np.concatenate([gx, np.broadcast_to(eye, x.shape[:-1] + (n, n))], axis=-1)

    fg_list = None
    if system.fg_list is not None:
        inner = system.fg_list

        def fg_list(x: list[float]) -> tuple[list[float], list[list[float]]]:
            f, gx = inner(x)
            return f, [list(row) + [1.0 if i == j else 0.0 for j in range(n)] for i, row in enumerate(gx)]

    linear = None if system.linear is None else (system.linear[0], np.hstack([system.linear[1], eye]))
    return ControlAffine(
        system.drift,
        g,
        n,
        m + n,
        name=f"{system.name} + w",
        vectorized=True,
        linear=linear,
        fg_list=fg_list,
    )
