"""Settings of the controller: the ``[controller]`` table of a spec file (docs/spec-format.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, cast, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control import formulations
from stlqp.control.fixedtime import GainRule
from stlqp.models.disturbance import Disturbance

__all__ = ["ControllerOptions", "LookAheadPoint", "OBJECTIVES", "NominalPolicy"]

#: The QP's objectives (``controller.objective``): ``margin`` (the default) the least-norm input (the paper's
#: cost), ``deep`` the least-norm deviation from a descent of the held sets' soft maximum, ``auto`` ``deep`` for
#: the sound formulation without a nominal policy, else ``margin`` (docs/method.md, "Robustness beyond the margin").
OBJECTIVES = ("margin", "deep", "auto")


@runtime_checkable
class NominalPolicy(Protocol):
    """A nominal input ``u_nom(t, x)`` the QP filters (``min |u - u_nom|^2`` under the same rows)."""

    def __call__(self, t: float, x: NDArray[np.float64]) -> ArrayLike: ...


@dataclass(frozen=True)
class LookAheadPoint:
    """Rows on the point ``distance`` ahead of a vehicle's axle ([`stlqp.sets.composed.LookAhead`][stlqp.sets.composed.LookAhead]).

    Attributes
    ----------
    distance : float
        ``d > 0``; every set is tightened by it.
    position : tuple of int
        The state coordinates of the axle position ``(px, py)``.
    heading : int
        The state coordinate of the heading angle.
    """

    distance: float
    position: tuple[int, int]
    heading: int

    def __post_init__(self) -> None:
        if isinstance(self.distance, bool) or not isinstance(self.distance, (int, float)):
            raise ValueError(f"look-ahead distance must be a number, got {self.distance!r}")
        if not (math.isfinite(self.distance) and self.distance > 0):
            raise ValueError(f"look-ahead distance must be a positive number, got {self.distance}")
        if len(self.position) != 2 or len({*self.position, self.heading}) != 3:
            raise ValueError(
                f"look-ahead position {list(self.position)} and heading {self.heading} must be three distinct coordinates"
            )


@dataclass(frozen=True)
class ControllerOptions:
    """Settings of the controller (spec ``[controller]``).

    Attributes
    ----------
    mu : float
        Exponents ``gamma = 1 +- 1/mu``.
    gains : {"tight", "paper"}
        Gain rule for a deadline (``fixedtime.gains_for_deadline``).
    formulation : str
        A name of [`stlqp.control.formulations`][stlqp.control.formulations] (``"sound"``, the default, or ``"paper"``).
    cbf_gain : float
        Fixed CBF gain ``lam > 0`` of the sound formulation.
    slack_weight : float
        ``w`` in the slack penalty.
    strict : bool
        Sound formulation without slack: refuse (fallback, reported) instead of relaxing.
    hocbf_gain : float or None
        ``lam1`` of the rows of relative degree 2 (``psi1 = L_f h + lam1 h``; the
        prediction horizon of their reach rows is ``1 / lam1``,
        [`stlqp.control.highorder`][stlqp.control.highorder]); ``None``: ``cbf_gain``. A start outside the
        high-order safe set is refused by [`stlqp.pipeline.build`][stlqp.pipeline.build] with the gain that fixes it.
    prediction_margin : float or None
        ``m`` of the predicted sets of reach rows of relative degree 2; ``None``: half the depth of the target.
    approach_share : float
        Share of a relative-degree-2 reach window given to the PT-CLF row on the predicted set (the
        rest is for the tail ``tau ln(1 + h / m)``).
    look_ahead : LookAheadPoint or None
        Write every row on the look-ahead point of a vehicle (a mixed relative degree: a unicycle's axle).
    objective : {"auto", "margin", "deep"}
        ``margin``: ``min 1/2 |v|^2`` (the state parks at the tightened boundaries); ``deep``:
        ``min 1/2 |v - v_deep|^2`` with ``v_deep`` a descent of the soft maximum of the held rows
        ([`stlqp.control.objective`][stlqp.control.objective]), the rows unchanged; ``auto``:
        ``deep`` for the sound formulation without a nominal policy, else ``margin``
        ([`objective_for`][stlqp.control.options.ControllerOptions.objective_for]).
    deep_gain : float
        ``c`` of ``v_deep = -c sum_j w_j L_g h_j`` (1/s for a single integrator).
    deep_spread : float
        ``s`` of the soft-maximum weights ``w_j ~ exp((h_j - max h) / s)`` (state units).
    nominal : NominalPolicy or None
        A nominal input ``u_nom(t, x)`` (spec ``controller.nominal``): the QP minimises
        ``1/2 |v - u_nom - v_deep|^2`` (``v_deep = 0`` for ``margin``).
    sample_period : float or None
        Tighten every keep row by the inter-sample margin for a control period of this length
        ([`stlqp.control.intersample`][stlqp.control.intersample]); ``None``: no margin.
    disturbance_bound : float
        ``w_max`` of an additive disturbance ``|w| <= w_max``: every row of relative degree 1 is written with
        ``L_f h + |dh/dx|_* w_max`` ([`stlqp.control.rows.robust_lie`][stlqp.control.rows.robust_lie]); 0: the nominal rows.
    disturbance_norm : {"box", "euclidean"}
        The norm of the bound (``|dh/dx|_1`` or ``|dh/dx|_2`` in the tightening).
    prune : bool
        Leave out of each step's QP the keep rows that every admissible input satisfies
        ([`stlqp.control.pruning`][stlqp.control.pruning]): the same answer, a smaller QP.
    """

    mu: float = 5.0
    gains: str = "tight"
    formulation: str = "sound"
    cbf_gain: float = 1.0
    slack_weight: float = 1e3
    strict: bool = False
    hocbf_gain: float | None = None
    prediction_margin: float | None = None
    approach_share: float = 0.5
    look_ahead: LookAheadPoint | None = None
    objective: str = "margin"
    deep_gain: float = 2.0
    deep_spread: float = 0.1
    nominal: NominalPolicy | None = None
    sample_period: float | None = None
    disturbance_bound: float = 0.0
    disturbance_norm: str = "box"
    prune: bool = True

    def __post_init__(self) -> None:
        formulations.get(self.formulation)  # an unknown name is an error, never a silent default
        self._check_objective()
        try:  # the bound's and the norm's checks, named as the options' fields
            Disturbance(self.disturbance_bound, norm=self.disturbance_norm)
        except ValueError as exc:
            raise ValueError(f"disturbance_{exc}") from None
        for flag in ("strict", "prune"):
            if not isinstance(getattr(self, flag), bool):
                raise ValueError(f"{flag} must be true or false, got {getattr(self, flag)!r}")
        for name in ("mu", "cbf_gain", "slack_weight", "approach_share", "hocbf_gain", "prediction_margin"):
            value = getattr(self, name)
            if value is None and name in ("hocbf_gain", "prediction_margin"):
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{name} must be a number, got {value!r}")
        for name in ("hocbf_gain", "prediction_margin"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value}")
        if not (math.isfinite(self.approach_share) and 0.01 <= self.approach_share <= 0.99):
            raise ValueError(f"approach_share must be a number between 0.01 and 0.99, got {self.approach_share}")
        if self.hocbf_gain is not None and not 1e-6 <= self.hocbf_gain <= 1e6:
            # lam1 sets the prediction horizon 1 / lam1 of reach rows: a horizon of 1e6 s or 1 us is a typo
            raise ValueError(f"hocbf_gain must be between 1e-6 and 1e6, got {self.hocbf_gain}")
        if self.prediction_margin is not None and not self.prediction_margin <= 1e100:
            raise ValueError(f"prediction_margin must be at most 1e100, got {self.prediction_margin}")
        if self.gains not in ("tight", "paper"):
            raise ValueError(f"gains must be 'tight' or 'paper', got {self.gains!r}")
        if not (math.isfinite(self.cbf_gain) and self.cbf_gain > 0):
            raise ValueError(f"cbf_gain must be a positive number, got {self.cbf_gain}")
        if not (math.isfinite(self.slack_weight) and self.slack_weight > 0):
            raise ValueError(f"slack_weight must be a positive number, got {self.slack_weight}")
        if not (math.isfinite(self.mu) and 1 < self.mu <= 1e6):
            # gamma = 1 +- 1/mu (paper Theorem 2) must differ from 1 by far more than rounding
            raise ValueError(f"mu must be a number > 1 and at most 1e6, got {self.mu}")

    def _check_objective(self) -> None:
        """The objective, its settings, the nominal policy and the sample period (ValueError)."""
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")
        for name in ("deep_gain", "deep_spread"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value > 0)
            ):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if self.nominal is not None and not callable(self.nominal):
            raise ValueError(f"nominal must be a callable u_nom(t, x), got {self.nominal!r}")
        period = self.sample_period
        if period is not None and (
            isinstance(period, bool)
            or not isinstance(period, (int, float))
            or not (math.isfinite(period) and period > 0)
        ):
            raise ValueError(f"sample_period must be a positive number, got {period!r}")
        if self.formulation == "paper" and (self.objective == "deep" or self.nominal is not None or period):
            raise ValueError(
                "the paper formulation is QP u P2 as written (cost 1/2 |v|^2, free CBF gains): objective = 'deep', "
                "a nominal policy and the inter-sample margin need formulation = 'sound'"
            )

    def objective_for(self, nominal: bool) -> str:
        """The objective in force (``margin`` or ``deep``): ``auto`` is ``deep`` for the sound formulation
        without a nominal policy (``nominal``: the controller has one), else ``margin`` (a safety filter stays
        minimally invasive; the paper's QP keeps the paper's cost)."""
        if self.objective != "auto":
            return self.objective
        return "margin" if nominal or self.formulation == "paper" else "deep"

    @property
    def gain_rule(self) -> GainRule:
        """``gains`` as the `GainRule` it is (checked in ``__post_init__``)."""
        return cast(GainRule, self.gains)

    @property
    def first_gain(self) -> float:
        """``lam1`` of the rows of relative degree 2: ``hocbf_gain``, else ``cbf_gain``."""
        return self.cbf_gain if self.hocbf_gain is None else self.hocbf_gain
