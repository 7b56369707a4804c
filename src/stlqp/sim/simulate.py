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
from typing import Any, NoReturn

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control.controller import Controller
from stlqp.data.runs import StepInfo, StepLog, Trajectory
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

    # zeros, not empty: after a loop stopped early the periods not reached read as finite (_first_divergence)
    xs = np.zeros((n_steps * substeps + 1, n))
    held = np.zeros((n_steps, m))  # u_k per period, spread over the substeps after the loop
    xs[0] = x
    control_times = t0 + dt * np.arange(n_steps, dtype=float)
    steps: list[StepInfo] = []
    law: Callable[[float, NDArray], tuple[NDArray, StepInfo | None]]
    log: Callable[[Any], None]
    # a Controller checks every state it is given (a non-finite one raises, Controller.step) and never
    # returns a non-finite input, so its loop checks the whole trajectory once at the end; a plain law
    # may return anything: its loop checks each period
    checked = False
    if isinstance(controller, Controller):
        checked, law, log = True, controller.step, steps.append
    else:
        law, log = _plain_law(controller, m), _ignore
    if system.linear is not None:
        loop = _linear_loop(hold_matrix(system, h, substeps), checked)
    else:
        loop = _integrated_loop(hold, system, h, substeps, checked)
    start = time.perf_counter()
    times = control_times.tolist()
    try:
        with no_gc_pauses():
            loop(law, log, xs, held, times, dt)
            # one tuple per field, made before the collector runs again: it never scans the step objects
            step_log = StepLog.from_steps(steps)
            steps.clear()
    except FloatingPointError:
        _first_divergence(xs, held, times, dt, substeps)  # the state diverged before the law saw it
        raise
    if checked:
        _first_divergence(xs, held, times, dt, substeps)
    us = np.empty((n_steps * substeps + 1, m))
    us[:-1] = np.repeat(held, substeps, axis=0)
    us[-1] = us[-2] if n_steps else 0.0
    wall = time.perf_counter() - start
    t = t0 + h * np.arange(n_steps * substeps + 1, dtype=float)
    return Trajectory(t, xs, us, control_times, step_log, float(dt), wall)


def hold_matrix(system: ControlAffine, h: float, substeps: int) -> NDArray[np.float64]:
    """``M`` with ``(x(t_k + i h))_{i=1..substeps} = M [x(t_k); u_k]`` for a linear model, exactly.

    With ``Phi, Gamma`` the zero-order-hold matrices over ``h`` (Van Loan 1978,
    [`zoh_matrices`][stlqp.sim.integrate.zoh_matrices]), ``x_i = Phi^i x_0 + (sum_{j<i} Phi^j) Gamma u``;
    block row ``i`` of ``M`` is ``[Phi^i, sum_{j<i} Phi^j Gamma]``, so a whole
    period is one matrix-vector product.
    """
    phi, gamma = zoh_matrices(system, h)
    n, m = gamma.shape
    M = np.empty((substeps * n, n + m))
    power, drive = np.eye(n), np.zeros((n, m))
    for i in range(substeps):
        drive = phi @ drive + gamma
        power = phi @ power
        M[i * n : (i + 1) * n, :n] = power
        M[i * n : (i + 1) * n, n:] = drive
    return M


def _ignore(_info: Any) -> None:
    """The diagnostics sink of a plain feedback law (it gives none)."""


def _plain_law(law: Callable[[float, NDArray], NDArray], m: int) -> Callable[[float, NDArray], tuple[NDArray, None]]:
    """A plain ``u = k(t, x)`` as the ``(u, info)`` of ``Controller.step``."""

    def step(t: float, x: NDArray) -> tuple[NDArray, None]:
        return np.asarray(law(t, x), dtype=float).reshape(m), None

    return step


#: ``loop(law, log, xs, held, times, dt)``: the closed loop, filling ``xs`` and ``held`` in place.
Loop = Callable[[Callable, Callable, NDArray, NDArray, list, float], None]


def _linear_loop(M: NDArray[np.float64], checked: bool) -> Loop:
    """The sampled-data loop for a linear model: each period one product ``M [x; u]`` written into ``xs``.

    ``checked``: the law checks the states it is given (no test per period here, module docstring of
    [`simulate`][stlqp.sim.simulate.simulate]).
    """

    def loop(law, log, xs, held, times, dt) -> None:
        n = xs.shape[1]
        block = M.shape[0]
        flat = xs[1:].reshape(len(times), block)  # a view: period k's substeps are row k
        xu = np.empty(M.shape[1])
        x = xs[0]
        for k, (tk, row) in enumerate(zip(times, flat)):
            u, info = law(tk, x)
            log(info)
            xu[:n] = x
            xu[n:] = u
            np.dot(M, xu, out=row)
            held[k] = u
            if not checked and not math.isfinite(row.sum()):  # a non-finite u or state propagates into it
                _diverged(tk, dt, u)
            x = row[block - n :]

    return loop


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


def _integrated_loop(hold, system: ControlAffine, h: float, substeps: int, checked: bool) -> Loop:
    """The sampled-data loop for any model: ``hold`` (RK4 or DOP853) integrates each period (``checked``:
    as for ``_linear_loop``)."""

    def loop(law, log, xs, held, times, dt) -> None:
        x = xs[0]
        for k, tk in enumerate(times):
            u, info = law(tk, x)
            log(info)
            block = hold(system, x, u, h, substeps)
            held[k] = u
            if not checked and not math.isfinite(block.sum()):
                _diverged(tk, dt, u)
            base = 1 + k * substeps
            xs[base : base + substeps] = block
            x = xs[base + substeps - 1]

    return loop


def _first_divergence(xs: NDArray, held: NDArray, times: list, dt: float, substeps: int) -> None:
    """``_diverged`` for the first period whose states or input are not all
    finite (nothing when all are; ``xs`` and ``held`` are filled up to where the loop stopped, zeros after)."""
    n_periods = len(times)
    bad_x = ~np.isfinite(xs[1:].reshape(n_periods, -1)).all(axis=1) if n_periods else np.zeros(0, bool)
    bad_u = ~np.isfinite(held).all(axis=1)
    if not (bad_x.any() or bad_u.any()):
        return
    k = int(np.argmax(bad_x | bad_u))
    _diverged(times[k], dt, held[k])


def _diverged(tk: float, dt: float, u: NDArray) -> NoReturn:
    """The ``FloatingPointError`` of a period whose states are not all finite: the input's fault, or the state's."""
    if not np.all(np.isfinite(u)):
        raise FloatingPointError(f"controller returned a non-finite input at t = {tk}: {u}")
    raise FloatingPointError(f"the state diverged between t = {tk} and t = {tk + dt}")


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
