"""Integration of ``x' = f(x) + g(x) u`` over one control period with ``u`` held.
"""

from __future__ import annotations

import operator
import numpy as np
from numpy.typing import NDArray
from stlqp.models.dynamics import ControlAffine


def rk4_hold(system: ControlAffine, x: NDArray, u: NDArray, h: float, substeps: int) -> NDArray:
    """States after each of ``substeps`` RK4 steps of length ``h`` with ``u`` held."""
    f, g = system.f, system.g
    out = np.empty((substeps, x.shape[0]))

    def rhs(y: NDArray) -> NDArray:
        return f(y) + g(y) @ u

    for i in range(substeps):
        k1 = rhs(x)
        k2 = rhs(x + 0.5 * h * k1)
        k3 = rhs(x + 0.5 * h * k2)
        k4 = rhs(x + h * k3)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        out[i] = x
    return out


def rk4_hold_floats(system: ControlAffine, x: NDArray, u: NDArray, h: float, substeps: int) -> NDArray:
    """:func:`rk4_hold` in plain floats through ``system.fg_list`` (same RK4 formulas).

    For the few-dimensional models that provide ``fg_list`` (the scenario-1
    system, expression models) one NumPy evaluation of ``f`` and ``g`` costs
    more than the whole right-hand side in floats.
    """
    fg = system.fg_list
    ul = u.tolist()

    def rhs(y: list[float]) -> list[float]:
        f, g = fg(y)  # type: ignore[misc]
        return [fi + sum(map(operator.mul, gi, ul)) for fi, gi in zip(f, g)]

    half, sixth = 0.5 * h, h / 6.0
    y = x.tolist()
    out = []
    for _ in range(substeps):
        k1 = rhs(y)
        k2 = rhs([yi + half * ki for yi, ki in zip(y, k1)])
        k3 = rhs([yi + half * ki for yi, ki in zip(y, k2)])
        k4 = rhs([yi + h * ki for yi, ki in zip(y, k3)])
        y = [yi + sixth * (a + 2.0 * b + 2.0 * c + d) for yi, a, b, c, d in zip(y, k1, k2, k3, k4)]
        out.append(y)
    return np.array(out, dtype=float)


def zoh_matrices(system: ControlAffine, h: float) -> tuple[NDArray, NDArray]:
    """Exact discretisation of ``x' = A x + B u`` over ``h`` with ``u`` held.

    ``expm([[A, B], [0, 0]] h) = [[Phi, Gamma], [0, I]]`` (Van Loan 1978).
    """
    from scipy.linalg import expm

    A, B = system.linear  # type: ignore[misc]
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * h)
    return E[:n, :n], E[:n, n:]


def adaptive_hold(system: ControlAffine, x: NDArray, u: NDArray, h: float, substeps: int) -> NDArray:
    from scipy.integrate import solve_ivp

    dt = h * substeps
    sol = solve_ivp(
        lambda t, y: system.f(y) + system.g(y) @ u, (0.0, dt), x, method="DOP853",
        t_eval=np.linspace(h, dt, substeps), rtol=1e-11, atol=1e-12,
    )
    return sol.y.T
