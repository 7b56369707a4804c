"""Settings of the controller: the ``[controller]`` table of a spec file (docs/spec-format.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

from stlqp.control import formulations
from stlqp.control.fixedtime import GainRule

__all__ = ["ControllerOptions"]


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
    """

    mu: float = 5.0
    gains: str = "tight"
    formulation: str = "sound"
    cbf_gain: float = 1.0
    slack_weight: float = 1e3
    strict: bool = False

    def __post_init__(self) -> None:
        formulations.get(self.formulation)  # an unknown name is an error, never a silent default
        if self.gains not in ("tight", "paper"):
            raise ValueError(f"gains must be 'tight' or 'paper', got {self.gains!r}")
        if not (math.isfinite(self.cbf_gain) and self.cbf_gain > 0):
            raise ValueError(f"cbf_gain must be a positive number, got {self.cbf_gain}")
        if not (math.isfinite(self.slack_weight) and self.slack_weight > 0):
            raise ValueError(f"slack_weight must be a positive number, got {self.slack_weight}")
        if not (math.isfinite(self.mu) and 1 < self.mu <= 1e6):
            # gamma = 1 +- 1/mu (paper Theorem 2) must differ from 1 by far more than rounding
            raise ValueError(f"mu must be a number > 1 and at most 1e6, got {self.mu}")

    @property
    def gain_rule(self) -> GainRule:
        """``gains`` as the `GainRule` it is (checked in ``__post_init__``)."""
        return cast(GainRule, self.gains)
