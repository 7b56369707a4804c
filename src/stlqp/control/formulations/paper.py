"""The paper's QP, verbatim: free CBF gains ``lam_k`` and free PT-CLF gains ``a1_j, a2_j``.

Decision ``z = (v, a1_j, a2_j, lam_k)`` (Garg and Panagou, CDC 2019, QP u P2)::

    min  1/2 |v|^2
    s.t. Lf h_k + Lg h_k v + lam_k h_k <= 0                        (safety set Sh), (Si)
         Lf h_j + Lg h_j v <= -a1_j [h_j]+^g1 - a2_j [h_j]+^g2        (conv const)
         A_u v <= b_u                                               (input bound const)
         2/T <= a1_j (g1 - 1),  2/T <= a2_j (1 - g2)                (a1, a2 T const)

The Hessian is singular in ``a`` and ``lam`` (they carry no cost); daqp
solves such QPs exactly with its proximal-point iterations, so no artificial
weight is added. With ``lam_k`` free, a keep row can always be met at a
sampling instant, which is why the state can leave the safe set between
samples: reproduced, not recommended. See ``docs/method.md`` (The two formulations).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from stlqp.control.fixedtime import FixedTimeGains, GainRule
from stlqp.control.formulations.base import Formulation, RowEntries
from stlqp.control.qp import INF, InputPolytope, QPLayout, qp_layout
from stlqp.core.kernel import Ops

if TYPE_CHECKING:  # options import this registry to check their formulation name
    from stlqp.control.options import ControllerOptions

__all__ = ["Paper"]

#: daqp settings for a singular Hessian: proximal-point iterations with automatic
#: regularisation (``eps_prox``), run to a 1e-12 fixed-point tolerance (``eta_prox``),
#: so that ``v`` is exact to about 1e-12.
SETTINGS = (("eps_prox", -1.0), ("eta_prox", 1e-12), ("primal_tol", 1e-10))


class Paper(Formulation):
    """QP u P2 of the paper (module docstring)."""

    name: ClassVar[str] = "paper"
    summary: ClassVar[str] = "the paper's QP u P2: free CBF and PT-CLF gains (unsafe between samples)"
    strictly_convex: ClassVar[bool] = False

    def layout(
        self, input_limits: InputPolytope, n_keep: int, gains: Sequence[FixedTimeGains], options: ControllerOptions
    ) -> QPLayout:
        m = input_limits.input_dim
        n_reach = len(gains)
        n_var = m + 2 * n_reach + n_keep
        gain_columns = (m + np.arange(2 * n_reach, dtype=np.intp)).reshape(n_reach, 2)
        H = np.zeros((n_var, n_var))
        H[:m, :m] = np.eye(m)
        lower = np.full(n_var, -INF)
        for j, g in enumerate(gains):  # (a1, a2 T const): 2/T <= a1 (g1 - 1), 2/T <= a2 (1 - g2)
            lower[gain_columns[j, 0]] = 2.0 / (g.deadline * (g.gamma1 - 1.0))
            lower[gain_columns[j, 1]] = 2.0 / (g.deadline * (1.0 - g.gamma2))
        return qp_layout(
            self.name,
            input_limits,
            n_keep,
            n_reach,
            H,
            np.zeros(n_var),
            lower,
            np.full(n_var, INF),
            SETTINGS,
            gain_columns=gain_columns,
            lam_columns=np.arange(m + 2 * n_reach, n_var, dtype=np.intp),
        )

    def rows(
        self,
        ops: Ops,
        h: Sequence[Any],
        lf: Sequence[Any],
        lg: Sequence[Sequence[Any]],
        layout: QPLayout,
        gains: Sequence[FixedTimeGains],
        options: ControllerOptions,
    ) -> RowEntries:
        p = layout.n_keep
        matrix = [(i, c, value) for i, row in enumerate(lg) for c, value in enumerate(row)]
        upper = [(i, -value) for i, value in enumerate(lf)]  # every row: ... <= -Lf h
        for i in range(p):  # (Si): Lg h v + lam_k h <= -Lf h
            matrix.append((i, int(layout.lam_columns[i]), h[i]))
        for j, g in enumerate(gains):  # (conv const): Lg h v + a1 [h]+^g1 + a2 [h]+^g2 <= -Lf h
            i = p + j
            positive = ops.where(h[i] > 0.0, h[i], 0.0)
            first, second = (int(c) for c in layout.gain_columns[j])
            matrix.append((i, first, positive**g.gamma1))
            matrix.append((i, second, positive**g.gamma2))
        return RowEntries(tuple(matrix), tuple(upper))

    def gains_text(self, gains: FixedTimeGains) -> str:
        return f"a1 >= {gains.a1:.4g}, a2 >= {gains.a2:.4g} (free in QP u P2)"

    def gain_rule(self, options: ControllerOptions) -> GainRule:
        return "paper"  # the lower bounds (a1, a2 T const) are the paper rule's gains

    def fallback_upper(
        self, A: NDArray[np.float64], bupper: NDArray[np.float64], layout: QPLayout
    ) -> NDArray[np.float64]:
        p, nv = layout.n_keep, layout.n_var
        rhs = bupper[nv : nv + layout.n_task_rows].copy()
        for j in range(layout.n_reach):  # the gains a1, a2 at their lower bounds, where the optimum has them
            for column in layout.gain_columns[j]:
                rhs[p + j] -= layout.blower[column] * A[p + j, column]
        rhs[:p] = INF  # with lam free, QP u P2 meets every keep row: they cannot be what conflicted
        return rhs
