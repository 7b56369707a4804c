"""Certify a double integrator's bridge chain in time, with the leg-time bound of relative degree 2.

Problem solved
--------------
A chain of balls for a double integrator ([`stlqp.plan.planning`][stlqp.plan.planning], planned in its
positions) has its window split by estimates from rest to rest; nothing says its closed loop meets the
legs' deadlines. [`certify_chain`][stlqp.plan.rd2chain.certify_chain] builds the controller of the chain's
phases, bounds every leg with [`stlqp.control.legbound.leg_bound`][stlqp.control.legbound.leg_bound]
(from ``x0`` for the first leg, from anywhere in the previous leg's predicted set for the others), splits
the window in proportion to those bounds and checks that each leg's bound, with the gains of its new
window, fits it. The chain is then certified in time; otherwise the reason says which leg and why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stlqp.control.controller import Controller
from stlqp.control.highorder import PredictedSet
from stlqp.control.legbound import LegBound, canonical_double_integrator, leg_bound, precheck, start_excess
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import Phase
from stlqp.models.dynamics import ControlAffine

__all__ = ["ChainCertificate", "certify_chain", "retimed"]


@dataclass(frozen=True)
class ChainCertificate:
    """The legs' certified times and the window split by them, or why the chain is not certified.

    Attributes
    ----------
    deadlines : tuple of float
        ``d_0 .. d_K`` split in proportion to the legs' bounds (empty when not certified).
    times : tuple of float
        The legs' certified times with the gains of those windows (``inf`` where none).
    reason : str
        Empty when every leg's bound fits its window.
    """

    deadlines: tuple[float, ...]
    times: tuple[float, ...]
    reason: str = ""

    @property
    def certified(self) -> bool:
        """Every leg fits its window."""
        return not self.reason


def retimed(chain: list[Phase], deadlines: tuple[float, ...]) -> list[Phase]:
    """The chain's phases with the windows ``[d_{k-1}, d_k)`` and their reach deadlines ``d_k``."""
    out = []
    for k, phase in enumerate(chain):
        reach = tuple(type(t)(t.target, deadlines[k + 1], t.label, t.goal) for t in phase.reach)
        out.append(Phase(deadlines[k], deadlines[k + 1], phase.keep, reach))
    return out


def _bounds(controller: Controller, x0: NDArray[np.float64], P: list[int]) -> list[LegBound]:
    """Each leg's bound: the first from ``x0``, the next ones from the previous leg's predicted set."""
    n = controller.system.state_dim
    count = len(controller.phases)
    out = []
    for k in range(count):
        target = controller.plan(k).sets[-1]
        if not isinstance(target, PredictedSet):
            out.append(LegBound(math.inf, 0.0, math.nan, 0.0, "the reach row is not of relative degree 2"))
            continue
        if k == 0:
            excess = float(target.value(x0))
        else:
            previous = controller.plan(k - 1).sets[-1]
            excess = start_excess(previous, target, P, n) if isinstance(previous, PredictedSet) else math.inf
        out.append(leg_bound(controller, k, excess, last=k == count - 1))
    return out


def _split(t0: float, t1: float, weights: list[float]) -> tuple[float, ...]:
    """``t0 .. t1`` cut in proportion to ``weights``."""
    w = np.maximum(np.asarray(weights, dtype=float), 1e-9 * max(sum(weights), 1e-300))
    fractions = np.cumsum(w) / np.sum(w)
    return (t0,) + tuple(float(t0 + (t1 - t0) * f) for f in fractions[:-1]) + (t1,)


def certify_chain(
    chain: list[Phase],
    x0: NDArray[np.float64] | None,
    system: ControlAffine,
    input_limits: InputPolytope | None,
    options: ControllerOptions,
) -> ChainCertificate:
    """Certify the chain's phases (lifted to the whole state) from ``x0`` (``None``: a later phase).

    Parameters
    ----------
    chain : list of Phase
        The chain's phases, consecutive, the last reaching the replaced phase's target.
    x0 : ndarray or None
        The state at the chain's start; ``None`` when it is not known in advance (a later phase).
    system, input_limits, options
        The model, its inputs and the controller's options (the rows the run writes).

    Returns
    -------
    ChainCertificate
    """
    if x0 is None:
        return ChainCertificate((), (), "the state where the chain starts is not known in advance (a later phase)")
    reason = precheck(system, input_limits, [t.region for t in chain[0].keep], options)
    if reason:
        return ChainCertificate((), (), f"leg 1: {reason}")
    controller = Controller(system, chain, input_limits, options)
    found = canonical_double_integrator(system)
    if found is None:
        return ChainCertificate((), (), "the model is not p' = v, v' = u")
    P = found[0]
    t0, t1 = chain[0].start, chain[-1].end
    bounds = _bounds(controller, x0, P)
    for _ in range(3):  # the gains follow the windows: split, bound again, until the split holds
        bad = [(k, b) for k, b in enumerate(bounds) if not b.certified]
        if bad:
            k, b = bad[0]
            return ChainCertificate((), tuple(b.time for b in bounds), f"leg {k + 1}: {b.reason}")
        need = sum(b.time for b in bounds)
        if need > t1 - t0:
            return ChainCertificate(
                (),
                tuple(b.time for b in bounds),
                f"the window ({t1 - t0:.4g} s) is {need - (t1 - t0):.3g} s shorter than the legs' certified "
                f"times ({need:.4g} s)",
            )
        deadlines = _split(t0, t1, [b.time for b in bounds])
        controller = Controller(system, retimed(chain, deadlines), input_limits, options)
        bounds = _bounds(controller, x0, P)
        windows = np.diff(deadlines)
        if all(b.certified and b.time <= w for b, w in zip(bounds, windows)):
            return ChainCertificate(deadlines, tuple(b.time for b in bounds))
    return ChainCertificate((), tuple(b.time for b in bounds), "the legs' bounds do not settle into the window split")
