"""Integration of ``x' = f(x) + g(x) u`` over one control period with the input ``u`` held.

The sampled-data loop holds ``u_k`` over ``[t_k, t_k + dt)`` (zero-order
hold) and integrates the plant between samples: by the classical fourth-order
Runge-Kutta method ([`rk4`][stlqp.sim.integrate.rk4], written once and run on NumPy arrays, on
lists of floats and on batches of states), exactly for linear models
([`zoh_matrices`][stlqp.sim.integrate.zoh_matrices], Van Loan 1978), or for validation by SciPy's adaptive
DOP853 ([`adaptive_hold`][stlqp.sim.integrate.adaptive_hold]). See ``docs/method.md`` (Sampled data).
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Iterator, Sequence
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from stlqp.models.dynamics import ControlAffine, FieldLists

__all__ = ["rk4", "combine_arrays", "combine_lists", "rk4_hold", "rk4_hold_floats", "zoh_matrices", "adaptive_hold"]

#: ``combine(x, scale, ks, weights) = x + scale * sum_i weights_i ks_i`` for one representation of vectors.
Combine = Callable[[Any, float, Sequence[Any], Sequence[float]], Any]


def rk4(rhs: Callable[[Any], Any], x: Any, h: float, substeps: int, combine: Combine) -> Iterator[Any]:
    """The states after each of ``substeps`` classical RK4 steps of length ``h`` (Kutta 1901).

    ``k1 = F(x)``, ``k2 = F(x + h/2 k1)``, ``k3 = F(x + h/2 k2)``, ``k4 = F(x + h k3)``,
    ``x+ = x + h/6 (k1 + 2 k2 + 2 k3 + k4)``; ``combine`` does the vector
    arithmetic ([`combine_arrays`][stlqp.sim.integrate.combine_arrays] or
    [`combine_lists`][stlqp.sim.integrate.combine_lists]), so the same steps serve one state, a batch and plain floats.
    """
    half, sixth = 0.5 * h, h / 6.0
    for _ in range(substeps):
        k1 = rhs(x)
        k2 = rhs(combine(x, half, (k1,), (1.0,)))
        k3 = rhs(combine(x, half, (k2,), (1.0,)))
        k4 = rhs(combine(x, h, (k3,), (1.0,)))
        x = combine(x, sixth, (k1, k2, k3, k4), (1.0, 2.0, 2.0, 1.0))
        yield x


def combine_arrays(x: NDArray, scale: float, ks: Sequence[NDArray], weights: Sequence[float]) -> NDArray:
    """``x + scale * (w_1 k_1 + ...)`` on NumPy arrays (one state or a batch)."""
    total = ks[0] if weights[0] == 1.0 else weights[0] * ks[0]
    for w, k in zip(weights[1:], ks[1:]):
        total = total + (k if w == 1.0 else w * k)
    return x + scale * total


def combine_lists(x: list[float], scale: float, ks: Sequence[list[float]], weights: Sequence[float]) -> list[float]:
    """``x + scale * (w_1 k_1 + ...)`` on lists of floats (same order of operations as
    [`combine_arrays`][stlqp.sim.integrate.combine_arrays])."""
    # ``w * k`` with ``w = 1`` is exactly ``k``, so these equal the array version bit for bit;
    # the one- and four-term cases (every RK4 stage) are unrolled for speed
    if len(ks) == 1:
        (k,), (w,) = ks, weights
        return [xi + scale * (w * ki) for xi, ki in zip(x, k)]
    if len(ks) == 4:
        w1, w2, w3, w4 = weights
        return [xi + scale * (w1 * a + w2 * b + w3 * c + w4 * d) for xi, a, b, c, d in zip(x, *ks)]
    out = []
    for i, xi in enumerate(x):
        total = weights[0] * ks[0][i]
        for w, k in zip(weights[1:], ks[1:]):
            total = total + w * k[i]
        out.append(xi + scale * total)
    return out


def rk4_hold(system: ControlAffine, x: NDArray, u: NDArray, h: float, substeps: int) -> NDArray:
    """States after each of ``substeps`` RK4 steps of length ``h`` with ``u`` held (NumPy)."""
    f, g = system.f, system.g
    states = rk4(lambda y: f(y) + g(y) @ u, x, h, substeps, combine_arrays)
    return np.array(list(states), dtype=float).reshape(substeps, x.shape[0])


def rk4_hold_floats(system: ControlAffine, x: NDArray, u: NDArray, h: float, substeps: int) -> NDArray:
    """[`rk4_hold`][stlqp.sim.integrate.rk4_hold] in plain floats through ``system.fg_list`` (the same steps).

    For few-dimensional models that provide ``fg_list`` one NumPy evaluation
    of ``f`` and ``g`` costs more than the whole right-hand side in floats.
    """
    fg = cast(FieldLists, system.fg_list)  # not None: the caller checks (simulate); no test per period
    ul = u.tolist()

    def rhs(y: list[float]) -> list[float]:
        f, g = fg(y)
        return [fi + sum(map(operator.mul, gi, ul)) for fi, gi in zip(f, g)]

    return np.array(list(rk4(rhs, x.tolist(), h, substeps, combine_lists)), dtype=float)


def zoh_matrices(system: ControlAffine, h: float) -> tuple[NDArray, NDArray]:
    """Exact discretisation of ``x' = A x + B u`` over ``h`` with ``u`` held.

    ``expm([[A, B], [0, 0]] h) = [[Phi, Gamma], [0, I]]`` (Van Loan 1978). When
    that matrix ``N`` is nilpotent with powers that vanish exactly in floating
    point (chains of integrators: a strictly triangular ``A``), the exponential
    is the finite sum ``sum_{k < n + m} N^k / k!`` (the series terminates), and
    SciPy, which costs most of a second to import, is not needed.
    """
    if system.linear is None:
        raise ValueError(f"zoh_matrices needs a linear model, got {system.name!r}")
    A, B = system.linear
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = _nilpotent_exp(M * h)
    if E is None:
        from scipy.linalg import expm

        E = expm(M * h)
    return E[:n, :n], E[:n, n:]


def _nilpotent_exp(N: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """``exp(N) = sum_k N^k / k!`` when a power ``N^p`` (``p <= dim``) is exactly zero, else ``None``."""
    term = np.eye(N.shape[0])
    total = term.copy()
    for k in range(1, N.shape[0] + 1):
        term = term @ N / k
        if not term.any():
            return total
        total = total + term
    return None


def adaptive_hold(system: ControlAffine, x: NDArray, u: NDArray, h: float, substeps: int) -> NDArray:
    """[`rk4_hold`][stlqp.sim.integrate.rk4_hold] by SciPy's adaptive DOP853 at tight tolerances (for validation)."""
    from scipy.integrate import solve_ivp

    dt = h * substeps
    sol = solve_ivp(
        lambda t, y: system.f(y) + system.g(y) @ u,
        (0.0, dt),
        x,
        method="DOP853",
        t_eval=np.linspace(h, dt, substeps),
        rtol=1e-11,
        atol=1e-12,
    )
    return sol.y.T
