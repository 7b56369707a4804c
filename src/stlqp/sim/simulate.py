"""Closed-loop simulation with a sampled-data (zero-order hold) controller.

The paper's guarantees are for continuous time; a real controller computes
``u_k = k(t_k, x(t_k))`` every ``dt`` and holds it until the next sample.
This module simulates exactly that: the input is held over ``[t_k, t_k + dt)``
and the plant ``x' = f(x) + g(x) u_k`` is integrated between samples
([`stlqp.sim.integrate`][stlqp.sim.integrate]: RK4 with ``substeps`` steps per period, exact
for linear models, or adaptive DOP853 for validation). The states at the
substeps are kept, so that the verifier sees excursions between samples.
See ``docs/method.md`` (Sampled data).
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control.controller import Controller
from stlqp.data.runs import StepInfo, Trajectory
from stlqp.models.dynamics import ControlAffine
from stlqp.sim.integrate import adaptive_hold, rk4_hold, rk4_hold_floats, zoh_matrices


def control_grid(dt: float, t0: float, t_final: float, substeps: int) -> tuple[int, float]:
    """Number of control periods over ``[t0, t_final]`` and the integration step ``dt / substeps``.

    Raises ``ValueError`` for a non-positive ``dt``, a ``t_final`` that is not finite, an empty
    horizon or ``substeps < 1``.
    """
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a positive number, got {dt}")
    if not math.isfinite(t_final):
        raise ValueError(f"t_final must be finite, got {t_final}")
    if not t_final > t0:
        raise ValueError(f"t_final ({t_final}) must be after t0 ({t0})")
    if substeps < 1:
        raise ValueError("substeps must be >= 1")
    return int(math.ceil((t_final - t0) / dt - 1e-9)), dt / substeps


def simulate(
    controller: Controller | Callable[[float, NDArray], NDArray],
    system: ControlAffine,
    x0: ArrayLike,
    t_final: float,
    dt: float = 1e-3,
    *,
    substeps: int = 4,
    integrator: str = "rk4",
    t0: float = 0.0,
) -> Trajectory:
    """Simulate the sampled-data closed loop from ``x0`` over ``[t0, t_final]``.

    Parameters
    ----------
    controller : Controller or callable
        The feedback law; a plain callable ``u = k(t, x)`` is also accepted
        (no diagnostics then).
    system : ControlAffine
        The plant.
    x0 : array_like, shape (n,)
        Initial state.
    t_final : float
        End time, finite and after ``t0``.
    dt : float
        Control period; the input is held constant over each period.
    substeps : int
        Integration steps per period.
    integrator : {"rk4", "adaptive"}
        Fixed-step RK4, or SciPy DOP853 with ``rtol = 1e-11`` (validation).
        Linear models (``system.linear``) are always integrated exactly.
    t0 : float
        Start time.

    Returns
    -------
    Trajectory
    """
    x = np.asarray(x0, dtype=float).reshape(-1)
    n, m = system.state_dim, system.input_dim
    if x.shape[0] != n:
        raise ValueError(f"x0 has {x.shape[0]} entries, the state has {n}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"x0 must be finite, got {x.tolist()}")
    n_steps, h = control_grid(dt, t0, t_final, substeps)
    hold = {"rk4": rk4_hold, "adaptive": adaptive_hold}.get(integrator)
    if hold is None:
        raise ValueError(f"integrator must be 'rk4' or 'adaptive', got {integrator!r}")
    if hold is rk4_hold and system.fg_list is not None:
        hold = rk4_hold_floats

    xs = np.empty((n_steps * substeps + 1, n))
    us = np.empty((n_steps * substeps + 1, m))
    xs[0] = x
    control_times = t0 + dt * np.arange(n_steps, dtype=float)
    steps: list[StepInfo] = []
    has_info = isinstance(controller, Controller)
    if system.linear is not None:
        phi, gamma = zoh_matrices(system, h)

        def hold(system, x, u, h, substeps):  # noqa: ARG001 - same signature as the others
            out = np.empty((substeps, n))
            drive = gamma @ u
            for i in range(substeps):
                x = phi @ x + drive
                out[i] = x
            return out

    start = time.perf_counter()
    with no_gc_pauses():
        _closed_loop(controller, system, x, hold, h, substeps, control_times, xs, us, steps, has_info)
    us[-1] = us[-2] if n_steps else 0.0
    wall = time.perf_counter() - start
    t = t0 + h * np.arange(n_steps * substeps + 1, dtype=float)
    return Trajectory(t, xs, us, control_times, tuple(steps), float(dt), wall)


@contextmanager
def no_gc_pauses():
    """Python's cyclic garbage collector off for the duration (restored after).

    A closed loop allocates one diagnostics tuple per step; every so many
    allocations the collector scans all live objects, and with tens of
    thousands of them alive its full passes are long and land inside random
    solver calls, which then look slow (``qp.max_us``). The loop creates no
    reference cycles, so reference counting frees everything; the collector
    resumes afterwards.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _closed_loop(controller, system, x, hold, h, substeps, control_times, xs, us, steps, has_info) -> None:
    """The sampled-data loop of [`simulate`][stlqp.sim.simulate.simulate]: fills ``xs``, ``us`` and ``steps`` in
    place."""
    m = system.input_dim
    dt = h * substeps
    for k in range(control_times.shape[0]):
        tk = control_times[k]
        if has_info:
            u, info = controller.step(tk, x)
            steps.append(info)
        else:
            u = np.asarray(controller(tk, x), dtype=float).reshape(m)
        if not np.all(np.isfinite(u)):
            raise FloatingPointError(f"controller returned a non-finite input at t = {tk}: {u}")
        block = hold(system, x, u, h, substeps)
        if not np.all(np.isfinite(block)):
            raise FloatingPointError(f"the state diverged between t = {tk} and t = {tk + dt}")
        xs[1 + k * substeps : 1 + (k + 1) * substeps] = block
        us[k * substeps : (k + 1) * substeps] = u
        x = block[-1]


def simulate_many(
    controller: Controller,
    system: ControlAffine,
    initial_states: Sequence[ArrayLike],
    t_final: float,
    dt: float = 1e-3,
    *,
    progress: Callable[[int, int], None] | None = None,
    **kwargs,
) -> list[Trajectory]:
    """[`simulate`][stlqp.sim.simulate.simulate] from each initial state in turn; ``progress(done, total)`` after
    each."""
    out = []
    total = len(initial_states)
    for i, x0 in enumerate(initial_states):
        out.append(simulate(controller, system, x0, t_final, dt, **kwargs))
        if progress is not None:
            progress(i + 1, total)
    return out
