"""Closed loops of many initial states at once."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control.batch import BatchInfo, BatchSteps, Hint, batch_stats, step_with_hint
from stlqp.control.batchqp import SharedStructure
from stlqp.control.controller import Controller
from stlqp.data.runs import Trajectory
from stlqp.models.disturbance import Disturbance, with_disturbance_input
from stlqp.models.dynamics import ControlAffine
from stlqp.sim.disturbed import DisturbanceInputs
from stlqp.sim.integrate import combine_arrays, rk4, zoh_matrices
from stlqp.sim.simulate import control_grid, no_gc_pauses


def _batch_loop(
    controller: Controller,
    system: ControlAffine,
    X: NDArray[np.float64],
    n_steps: int,
    h: float,
    substeps: int,
    control_times: NDArray[np.float64],
    xs: NDArray[np.float64],
    us: NDArray[np.float64],
    infos: list[BatchInfo],
    progress: Callable[[int, int], None] | None = None,
    disturbance: DisturbanceInputs | None = None,
) -> NDArray[np.float64]:
    """The closed loop of [`simulate_batch`][stlqp.sim.batch.simulate_batch]: fills ``xs``, ``us``, ``infos``; returns
    the last states. With ``disturbance``, ``system`` is the plant with ``w`` as further inputs."""
    dt = h * substeps
    if system.linear is not None:
        phi, gamma = zoh_matrices(system, h)
        phiT, gammaT = phi.T, gamma.T

    def rhs(Y: NDArray[np.float64], U: NDArray[np.float64]) -> NDArray[np.float64]:
        return system.drift(Y) + np.einsum("sij,sj->si", system.input_matrix(Y), U)

    every = max(1, n_steps // 100)  # progress about every 1 % of the control instants
    hint: Hint | None = None
    prepared: dict[int, SharedStructure] = {}
    for k in range(n_steps):
        tk = control_times[k]
        U, info, hint = step_with_hint(controller, float(tk), X, hint, refresh=k % 16 == 0, prepared=prepared)
        infos.append(info)
        us[k * substeps : (k + 1) * substeps] = U
        if disturbance is not None:  # w held over the period as further inputs of the plant
            U = np.hstack([U, disturbance(k, float(tk), X)])
        base = 1 + k * substeps
        if system.linear is not None:
            drive = U @ gammaT
            for i in range(substeps):
                X = X @ phiT + drive
                xs[base + i] = X
        else:
            held = U  # the input held over the period

            def field(Y: NDArray[np.float64], held: NDArray[np.float64] = held) -> NDArray[np.float64]:
                return rhs(Y, held)

            for i, state in enumerate(rk4(field, X, h, substeps, combine_arrays)):
                xs[base + i] = state
            X = xs[base + substeps - 1]
        if not math.isfinite(xs[base : base + substeps].sum()):  # one reduction; a non-finite input spreads into it
            if not np.all(np.isfinite(U)):
                raise FloatingPointError(f"controller returned a non-finite input at t = {tk}")
            raise FloatingPointError(f"the state diverged between t = {tk} and t = {tk + dt}")
        if progress is not None and (k + 1) % every == 0:
            progress(k + 1, n_steps)
    if progress is not None:
        progress(n_steps, n_steps)
    return X


def simulate_batch(
    controller: Controller,
    system: ControlAffine,
    X0: ArrayLike,
    t_final: float,
    dt: float = 1e-3,
    *,
    substeps: int = 4,
    t0: float = 0.0,
    progress: Callable[[int, int], None] | None = None,
    disturbance: Disturbance | None = None,
) -> list[Trajectory]:
    """[`stlqp.sim.simulate.simulate`][stlqp.sim.simulate.simulate] from every row of ``X0``, all stepped together.

    One [`step_batch`][stlqp.control.batch.step_batch] per control instant, the input held over the
    period, the plant integrated by RK4 with ``substeps`` steps (vectorised
    ``f`` and ``g`` over the batch) or, for linear models, exactly with the
    zero-order-hold matrices ``simulate`` uses. Each control instant first
    tries the active sets most common at the previous one (states move
    little in a period), which only changes the speed: every answer is
    certified as in [`step_batch`][stlqp.control.batch.step_batch]. The trajectories equal those of
    ``simulate`` run one by one, to rounding (see the module docstring on
    sensitive controllers).

    Parameters
    ----------
    controller : Controller
    system : ControlAffine
        The plant.
    X0 : array_like, shape (N, n)
        Initial states.
    t_final : float
        End time.
    dt : float
        Control period.
    substeps : int
        Integration steps per period.
    t0 : float
        Start time.
    progress : callable, optional
        ``progress(k, n_steps)`` after about every hundredth of the ``n_steps``
        control instants, and at the end.
    disturbance : Disturbance, optional
        The plant is ``x' = f + g u + w`` ([`stlqp.sim.disturbed`][stlqp.sim.disturbed]).

    Returns
    -------
    list of Trajectory
        One per initial state, with ``steps`` a [`BatchSteps`][stlqp.control.batch.BatchSteps] (the
        ``StepInfo`` per control instant, read from the batch's arrays) and
        ``wall_time`` the batch's wall time divided by ``N``.

    Raises
    ------
    FloatingPointError
        If an input or a state becomes non-finite (as ``simulate``).
    """
    X = np.array(X0, dtype=float)
    n, m = system.state_dim, system.input_dim
    if X.ndim != 2 or X.shape[1] != n:
        raise ValueError(f"X0 must have shape (N, {n}), got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError("X0 must be finite")
    n_steps, h = control_grid(dt, t0, t_final, substeps)
    N = X.shape[0]
    xs = np.empty((n_steps * substeps + 1, N, n))
    us = np.empty((n_steps * substeps + 1, N, m))
    xs[0] = X
    control_times = t0 + dt * np.arange(n_steps, dtype=float)
    infos: list[BatchInfo] = []
    start = time.perf_counter()
    with no_gc_pauses():  # as in simulate: no collector passes inside the timed solves
        if disturbance is None:
            X = _batch_loop(controller, system, X, n_steps, h, substeps, control_times, xs, us, infos, progress)
        else:
            plant, inputs = with_disturbance_input(system), DisturbanceInputs.build(disturbance, controller, X, n_steps)
            X = _batch_loop(controller, plant, X, n_steps, h, substeps, control_times, xs, us, infos, progress, inputs)
    us[-1] = us[-2] if n_steps else 0.0
    wall = time.perf_counter() - start
    t = t0 + h * np.arange(n_steps * substeps + 1, dtype=float)
    log = tuple(infos)
    stats = batch_stats(log, N)
    return [
        Trajectory(
            t.copy(),
            np.ascontiguousarray(xs[:, s]),
            np.ascontiguousarray(us[:, s]),
            control_times.copy(),
            BatchSteps(log, s, stats[s]),
            float(dt),
            wall / max(N, 1),
        )
        for s in range(N)
    ]
