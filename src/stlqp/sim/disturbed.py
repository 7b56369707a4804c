"""Closed loops on a disturbed plant ``x' = f(x) + g(x) u + w``, ``|w| <= w_max``.

The controller plans with its model; the plant adds a disturbance ``w`` held
over each control period like the input (zero-order hold), drawn by
[`stlqp.models.disturbance.signal`][stlqp.models.disturbance.signal] or, for the ``adversarial`` kind,
chosen at each sample from the state: ``w`` maximises the rate at which the most
active keep row of the phase in force (the largest ``h`` among its keep rows;
a phase without keep rows: among its reach rows, pushing away from the
target) is pushed toward its boundary: ``dh/dx w`` for a row of relative degree 1, and
``dpsi1/dx w`` for a high-order row on ``psi1 = L_f h + lam1 h`` (relative degree 2), whose
condition the disturbance attacks through every coordinate of ``dpsi1/dx``. For a position set
of a double integrator that is ``(H v + lam1 dh/dp, dh/dp)``: the velocity is pushed outward
too, which ``dh/dx`` (zero in the velocity) never does. The plant is the model with ``w`` as further inputs
([`with_disturbance_input`][stlqp.models.disturbance.with_disturbance_input]), so the simulators'
integrators are used as they are: exact for linear models, RK4 otherwise.
``docs/method.md``, "Bounded disturbances".
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control.controller import Controller
from stlqp.core.dual import DualOps, tangent_of, value_of
from stlqp.core.kernel import ARRAY_OPS
from stlqp.data.runs import StepInfo, Trajectory
from stlqp.models.disturbance import Disturbance, adversarial, signal, with_disturbance_input
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Set
from stlqp.sim.simulate import control_grid, simulate

__all__ = ["DisturbanceInputs", "simulate_disturbed", "high_order_gradient"]


@dataclass(frozen=True)
class DisturbanceInputs:
    """The disturbance of a batch of runs, period by period: ``inputs(k, t, X) -> W`` of shape ``(N, n)``.

    Attributes
    ----------
    disturbance : Disturbance
    controller : Controller
        Whose phase in force gives the keep rows of the ``adversarial`` kind.
    draws : ndarray or None
        ``(N, n_steps, n)``: each run's ``w`` per period ([`signal`][stlqp.models.disturbance.signal]);
        ``None`` for ``adversarial``.
    """

    disturbance: Disturbance
    controller: Controller
    draws: NDArray[np.float64] | None

    @classmethod
    def build(cls, disturbance: Disturbance, controller: Controller, X0: ArrayLike, n_steps: int) -> DisturbanceInputs:
        """The inputs of the runs starting at the rows of ``X0`` over ``n_steps`` control periods."""
        X0 = np.atleast_2d(np.asarray(X0, dtype=float))
        if disturbance.kind == "adversarial":
            return cls(disturbance, controller, None)
        draws = [signal(disturbance, x0, n_steps) for x0 in X0]
        return cls(disturbance, controller, np.stack([w for w in draws if w is not None]))

    def __call__(self, k: int, t: float, X: NDArray[np.float64]) -> NDArray[np.float64]:
        """``w`` of period ``k`` (starting at time ``t``) for the states ``X`` ``(N, n)``."""
        if self.draws is not None:
            return self.draws[:, k]
        phase = self.controller.phase_index(t)
        if phase < 0:
            return np.zeros_like(X)
        plan = self.controller.plan(phase)
        p = plan.layout.n_keep
        regions = plan.sets[:p] if p else plan.sets
        if not regions:
            return np.zeros_like(X)
        values = np.stack([np.broadcast_to(region.value(X), X.shape[:1]) for region in regions])  # (rows, N)
        active = np.argmax(values, axis=0)
        gains = plan.rows.high_order[:p] if p else ()
        gradients = np.empty(X.shape)
        for i in np.unique(active).tolist():  # the gradient of each state's most active row only
            states = np.flatnonzero(active == i)
            gain = gains[i] if i < len(gains) else None
            if gain is not None:  # a high-order row: push along dpsi1/dx
                gradients[states] = high_order_gradient(regions[i], self.controller.system, gain.first_gain, X[states])
            else:
                gradients[states] = np.broadcast_to(regions[i].value_and_gradient(X[states])[1], X[states].shape)
        return adversarial(self.disturbance, gradients)


def high_order_gradient(
    region: Set, system: ControlAffine, first_gain: float, X: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``dpsi1/dx = d(L_f h)/dx + lam1 dh/dx`` of ``psi1 = L_f h + lam1 h`` at the states ``X`` ``(N, n)``.

    The set's and the model's formulas on dual numbers over NumPy batches ([`stlqp.core.dual`][stlqp.core.dual]),
    as the high-order rows compute ``d(L_f h)/dx``.
    """
    n = X.shape[1]
    dual = DualOps(ARRAY_OPS, n)
    xd = dual.variables([X[:, j] for j in range(n)])
    fd, _ = system.vector_field(dual, xd)
    _, gradient = region.formula(dual, xd)
    rate = 0.0 if fd is None else dual.dot(gradient, fd)
    slope = tangent_of(rate, n)
    out = np.zeros(X.shape)
    for j in range(n):
        out[:, j] = np.broadcast_to(slope[j], X.shape[:1]) + first_gain * np.broadcast_to(
            value_of(gradient[j]), X.shape[:1]
        )
    return out


def simulate_disturbed(
    controller: Controller,
    system: ControlAffine,
    disturbance: Disturbance | None,
    x0: ArrayLike,
    t_final: float,
    dt: float = 1e-3,
    *,
    substeps: int = 4,
    t0: float = 0.0,
) -> Trajectory:
    """[`stlqp.sim.simulate.simulate`][stlqp.sim.simulate.simulate] on the plant ``x' = f + g u + w`` (module docstring).

    The trajectory's ``u`` is the controller's input (without ``w``) and ``steps`` its diagnostics. With
    ``disturbance = None`` the plant is the model (``simulate`` itself), as for
    [`simulate_batch`][stlqp.sim.batch.simulate_batch].
    """
    if disturbance is None:
        return simulate(controller, system, x0, t_final, dt, substeps=substeps, t0=t0)
    x = np.asarray(x0, dtype=float).reshape(-1)
    n_steps, _ = control_grid(dt, t0, t_final, substeps)
    inputs = DisturbanceInputs.build(disturbance, controller, x[None, :], n_steps)
    steps: list[StepInfo] = []
    period = iter(range(n_steps))

    def law(t: float, state: NDArray[np.float64]) -> NDArray[np.float64]:
        u, info = controller.step(t, state)
        steps.append(info)
        w = inputs(next(period), t, state[None, :])[0]
        return np.concatenate([u, w])

    traj = simulate(law, with_disturbance_input(system), x, t_final, dt, substeps=substeps, t0=t0)
    return replace(traj, u=np.ascontiguousarray(traj.u[:, : system.input_dim]), steps=tuple(steps))
