"""The interface every QP formulation implements: its layout, its rows, its fallback right-hand side.

A formulation turns, at one state, the values ``h``, ``L_f h`` and ``L_g h``
of a phase's task rows (keep rows, then reach rows) into the constraint rows
of a quadratic program over a decision vector whose first ``m`` entries are
the input ``v``. It owns the QP's structure ([`Formulation.layout`][stlqp.control.formulations.base.Formulation.layout])
and writes its rows once, with the operations of [`stlqp.core.kernel`][stlqp.core.kernel]
([`Formulation.rows`][stlqp.control.formulations.base.Formulation.rows]), so that the same definition serves one state,
a batch of states and the controller's generated code. See
``docs/method.md`` (The two formulations) and ``docs/architecture.md`` (Adding a
formulation).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from stlqp.control.fixedtime import FixedTimeGains, GainRule
from stlqp.control.qp import InputPolytope, QPLayout
from stlqp.core.kernel import Ops

if TYPE_CHECKING:  # options import this registry to check their formulation name
    from stlqp.control.options import ControllerOptions

__all__ = ["Formulation", "RowEntries"]


@dataclass(frozen=True)
class RowEntries:
    """The state-dependent entries of a phase's task rows.

    Attributes
    ----------
    matrix : tuple of (row, column, value)
        Entries of ``A`` (row ``i`` is task row ``i``; the other entries of
        the task rows are those of the layout's template, zero).
    upper : tuple of (row, value)
        Upper bounds of the task rows (row ``i`` is at ``bupper[n_var + i]``).
    """

    matrix: tuple[tuple[int, int, Any], ...]
    upper: tuple[tuple[int, Any], ...]


class Formulation(ABC):
    """One way of writing the per-step QP of a phase (a registry entry of
    [`stlqp.control.formulations`][stlqp.control.formulations])."""

    #: Registry name (``controller.formulation`` in spec files).
    name: ClassVar[str]
    #: One line for ``stlqp check``, reports and docs.
    summary: ClassVar[str]
    #: The QP is strictly convex (positive definite Hessian), so the exact batched
    #: solver of [`stlqp.control.batchqp`][stlqp.control.batchqp] applies; otherwise batches go state by state.
    strictly_convex: ClassVar[bool]

    @abstractmethod
    def layout(
        self,
        input_limits: InputPolytope,
        n_keep: int,
        gains: Sequence[FixedTimeGains],
        options: ControllerOptions,
    ) -> QPLayout:
        """The fixed structure of a phase's QP (Hessian, cost, bounds, row templates).

        Parameters
        ----------
        input_limits : InputPolytope
        n_keep : int
            Number of keep (CBF) rows.
        gains : sequence of FixedTimeGains
            One per reach (PT-CLF) row, for the time from the phase start to its deadline.
        options : ControllerOptions
        """

    @abstractmethod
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
        """The task rows at one state (or a batch, or symbolically), with the kernel's ``ops``.

        Parameters
        ----------
        ops : FloatOps, ArrayOps or CodeOps
            [`stlqp.core.kernel`][stlqp.core.kernel].
        h, lf : sequence
            ``h`` and ``L_f h`` per task row (keep rows, then reach rows).
        lg : sequence of sequence
            ``L_g h`` per task row, one entry per input.
        layout : QPLayout
            From [`layout`][stlqp.control.formulations.base.Formulation.layout].
        gains : sequence of FixedTimeGains
        options : ControllerOptions
        """

    @abstractmethod
    def fallback_upper(
        self, A: NDArray[np.float64], bupper: NDArray[np.float64], layout: QPLayout
    ) -> NDArray[np.float64]:
        """Upper bounds on ``L_g h v`` of the task rows for the least-violation fallback.

        The fallback ([`stlqp.control.controller.Controller`][stlqp.control.controller.Controller]) keeps the
        ``v`` columns of the main QP's task rows and asks ``A[:, :m] v <= rhs``;
        this returns ``rhs`` from the main QP ``(A, bupper)`` at the state.
        Rows that cannot be what conflicted get ``+INF``.
        """

    def gains_text(self, gains: FixedTimeGains) -> str:
        """How a reach row's PT-CLF gains enter this QP, for ``stlqp check`` (``gains`` from the options' rule)."""
        return f"a1 = {gains.a1:.4g}, a2 = {gains.a2:.4g}"

    def gain_rule(self, options: ControllerOptions) -> GainRule:
        """The gain rule of [`stlqp.control.fixedtime.gains_for_deadline`][stlqp.control.fixedtime.gains_for_deadline]
        whose gains [`gains_text`][stlqp.control.formulations.base.Formulation.gains_text] shows."""
        return options.gain_rule

    def describe(self) -> str:
        """``name: summary``."""
        return f"{self.name}: {self.summary}"
