"""The sound formulation (the default): fixed CBF gain, PT-CLF rows relaxed by a penalised slack.

Decision ``z = (v, delta_1..delta_r)``; for keep rows ``k`` and reach rows ``j``::

    min  1/2 |v|^2 + w sum_j (delta_j + delta_j^2 / 2)
    s.t. Lf h_k + Lg h_k v <= -lam h_k                                   (CBF, fixed lam > 0)
         Lf h_j + Lg h_j v <= delta_j [h_j]+ - a1 [h_j]+^g1 - a2 [h_j]+^g2   if h_j > 0 (PT-CLF)
         Lf h_j + Lg h_j v <= -lam h_j                                    if h_j <= 0 (stay inside)
         A_u v <= b_u,  delta_j >= 0

The PT-CLF row is the paper's eq. (conv const) (Garg and Panagou, CDC 2019)
with ``[h]+`` taken before the fractional powers (Corollary 2); the slack
``delta_j [h_j]+`` is that of Garg, Arabi and Panagou (Automatica 2022,
eq. (9)). A free CBF gain (the paper's ``lam_k`` as a decision variable) lets
the state leave the safe set between samples; the fixed gain does not. With
``strict`` there is no slack. See ``docs/method.md`` (The two formulations).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from stlqp.control.fixedtime import FixedTimeGains
from stlqp.control.formulations.base import Formulation, RowEntries
from stlqp.control.qp import INF, InputPolytope, QPLayout, qp_layout
from stlqp.core.kernel import Ops

if TYPE_CHECKING:  # options import this registry to check their formulation name
    from stlqp.control.options import ControllerOptions

__all__ = ["Sound"]

#: daqp settings: a primal tolerance of 1e-9 instead of daqp's 1e-6, which measured answers up
#: to 1e-7 off the optimum (a slack of -1e-7 accepted).
SETTINGS = (("primal_tol", 1e-9),)


class Sound(Formulation):
    """Fixed CBF gain, slack on the PT-CLF rows only (module docstring)."""

    name: ClassVar[str] = "sound"
    summary: ClassVar[str] = "fixed CBF gain lam, PT-CLF rows relaxed by a penalised slack (safe under sampling)"
    strictly_convex: ClassVar[bool] = True

    def layout(
        self, input_limits: InputPolytope, n_keep: int, gains: Sequence[FixedTimeGains], options: ControllerOptions
    ) -> QPLayout:
        m = input_limits.input_dim
        n_reach = len(gains)
        n_slack = 0 if options.strict else n_reach
        n_var = m + n_slack
        H = np.eye(n_var)
        cost = np.zeros(n_var)
        weight = options.slack_weight
        H[m:, m:] *= weight  # w delta^2 / 2
        cost[m:] = weight  # w delta
        lower = np.full(n_var, -INF)
        lower[m:] = 0.0  # delta >= 0
        return qp_layout(
            self.name,
            input_limits,
            n_keep,
            n_reach,
            H,
            cost,
            lower,
            np.full(n_var, INF),
            SETTINGS,
            slack_columns=np.arange(m, m + n_slack, dtype=np.intp),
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
        lam = options.cbf_gain
        matrix = [(i, c, value) for i, row in enumerate(lg) for c, value in enumerate(row)]
        upper = [(i, -lf[i] - lam * h[i]) for i in range(p)]  # CBF: Lf h + Lg h v <= -lam h
        slack = layout.slack_columns.tolist()
        for j, g in enumerate(gains):
            i = p + j
            outside = h[i] > 0.0
            positive = ops.where(outside, h[i], 0.0)  # [h]+ before the fractional powers
            pt_clf = -lf[i] - g.a1 * positive**g.gamma1 - g.a2 * positive**g.gamma2
            upper.append((i, ops.where(outside, pt_clf, -lf[i] - lam * h[i])))
            if slack:  # the slack term delta_j [h_j]+ moved to the left: -[h_j]+ delta_j
                matrix.append((i, slack[j], -positive))
        return RowEntries(tuple(matrix), tuple(upper))

    def fallback_upper(
        self, A: NDArray[np.float64], bupper: NDArray[np.float64], layout: QPLayout
    ) -> NDArray[np.float64]:
        # the slack columns are dropped: the rows' bounds are those of the unrelaxed conditions
        return bupper[layout.n_var : layout.n_var + layout.n_task_rows].copy()
