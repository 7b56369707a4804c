"""Closed-loop simulation with a sampled-data (zero-order hold) controller.

Problem solved
--------------
The paper's guarantees are for continuous time; a real controller computes
``u_k = k(t_k, x(t_k))`` every ``dt`` and holds it until the next sample
(NOTES item 4). This module simulates exactly that: the input is held over
``[t_k, t_k + dt)`` and the plant ``x' = f(x) + g(x) u_k`` is integrated
between samples by classical fourth-order Runge-Kutta with ``substeps``
steps per period (in plain floats through ``ControlAffine.fg_list`` when the
model provides it), or, for validation, SciPy's adaptive DOP853 with tight
tolerances. The states at the substeps are kept, so that the verifier sees
excursions between samples.
"""

from __future__ import annotations

import gc
import math
import operator
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .controller import Controller, StepInfo
from .dynamics import ControlAffine

__all__ = ["Trajectory", "QPStats", "step_stats", "control_grid", "simulate", "simulate_many"]


@dataclass(frozen=True)
class QPStats:
    """Solver statistics of one run (``report.json``: ``qp``)."""

    solves: int
    failures: int
    relaxed: int
    median_us: float
    max_us: float
    max_slack: float
    conflicts: tuple[str, ...]


@dataclass(frozen=True)
class Trajectory:
    """One closed-loop run.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Times, every substep of every control period.
    x : ndarray, shape (N, n)
        States at ``t``.
    u : ndarray, shape (N, m)
        Input held at ``t`` (the last entry repeats the last input).
    control_times : ndarray, shape (K,)
        The sampling instants ``t_k``.
    steps : sequence of StepInfo
        Controller diagnostics per sampling instant: a tuple from
        :func:`simulate`, a compact array-backed sequence
        (:class:`stlqp.batch.BatchSteps`) from ``simulate_batch``.
    dt : float
        Control period.
    wall_time : float
        Seconds the simulation took.
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    u: NDArray[np.float64]
    control_times: NDArray[np.float64]
    steps: Sequence[StepInfo]
    dt: float
    wall_time: float

    @property
    def x0(self) -> NDArray[np.float64]:
        return self.x[0]

    def qp_stats(self) -> QPStats:
        """Solver counts, median and largest solve time, largest slack.

        From ``steps.qp_stats()`` when the steps provide it (the compact log of
        :func:`stlqp.batch.simulate_batch`, computed from its arrays), else
        from the steps one by one (:func:`step_stats`).
        """
        own = getattr(self.steps, "qp_stats", None)
        return own() if own is not None else step_stats(self.steps)


def step_stats(steps: Iterable[StepInfo]) -> QPStats:
    """:class:`QPStats` of a sequence of controller diagnostics."""
    steps = list(steps)
    # steps with a QP (not the idle ones after the last phase or in a phase without tasks)
    solved = [s for s in steps if s.phase >= 0 and s.solver_status != "no task rows"]
    times = np.array([s.solve_time for s in solved]) * 1e6
    slacks = [float(s.slack.max()) for s in steps if s.slack.size]
    conflicts: list[str] = []
    for s in steps:
        for c in s.conflicting:
            if c not in conflicts:
                conflicts.append(c)
    return QPStats(
        solves=int(times.size),
        failures=sum(1 for s in steps if s.status == "fallback"),
        relaxed=sum(1 for s in steps if s.status == "relaxed"),
        median_us=float(np.median(times)) if times.size else 0.0,
        max_us=float(times.max()) if times.size else 0.0,
        max_slack=max(slacks) if slacks else 0.0,
        conflicts=tuple(conflicts),
    )


def _rk4_hold(system: ControlAffine, x: NDArray, u: NDArray, h: float, substeps: int) -> NDArray:
    """States after each of ``substeps`` RK4 steps of length ``h`` with ``u`` held."""
    f, g = system.f, system.g
    out = np.empty((substeps, x.shape[0]))

    def rhs(y: NDArray) -> NDArray:
        return f(y) + g(y) @ u

    for i in range(substeps):
        k1 = rhs(x)
        k2 = rhs(x + 0.5 * h * k1)
        k3 = rhs(x + 0.5 * h * k2)
        k4 = rhs(x + h * k3)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        out[i] = x
    return out


def _rk4_hold_floats(system: ControlAffine, x: NDArray, u: NDArray, h: float, substeps: int) -> NDArray:
    """:func:`_rk4_hold` in plain floats through ``system.fg_list`` (same RK4 formulas).

    For the few-dimensional models that provide ``fg_list`` (the scenario-1
    system, expression models) one NumPy evaluation of ``f`` and ``g`` costs
    more than the whole right-hand side in floats.
    """
    fg = system.fg_list
    ul = u.tolist()

    def rhs(y: list[float]) -> list[float]:
        f, g = fg(y)  # type: ignore[misc]
        return [fi + sum(map(operator.mul, gi, ul)) for fi, gi in zip(f, g)]

    half, sixth = 0.5 * h, h / 6.0
    y = x.tolist()
    out = []
    for _ in range(substeps):
        k1 = rhs(y)
        k2 = rhs([yi + half * ki for yi, ki in zip(y, k1)])
        k3 = rhs([yi + half * ki for yi, ki in zip(y, k2)])
        k4 = rhs([yi + h * ki for yi, ki in zip(y, k3)])
        y = [yi + sixth * (a + 2.0 * b + 2.0 * c + d) for yi, a, b, c, d in zip(y, k1, k2, k3, k4)]
        out.append(y)
    return np.array(out, dtype=float)


def _zoh_matrices(system: ControlAffine, h: float) -> tuple[NDArray, NDArray]:
    """Exact discretisation of ``x' = A x + B u`` over ``h`` with ``u`` held.

    ``expm([[A, B], [0, 0]] h) = [[Phi, Gamma], [0, I]]`` (Van Loan 1978).
    """
    from scipy.linalg import expm

    A, B = system.linear  # type: ignore[misc]
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * h)
    return E[:n, :n], E[:n, n:]


def _adaptive_hold(system: ControlAffine, x: NDArray, u: NDArray, h: float, substeps: int) -> NDArray:
    from scipy.integrate import solve_ivp

    dt = h * substeps
    sol = solve_ivp(
        lambda t, y: system.f(y) + system.g(y) @ u, (0.0, dt), x, method="DOP853",
        t_eval=np.linspace(h, dt, substeps), rtol=1e-11, atol=1e-12,
    )
    return sol.y.T


def control_grid(dt: float, t0: float, t_final: float, substeps: int) -> tuple[int, float]:
    """Number of control periods over ``[t0, t_final]`` and the integration step ``dt / substeps``.

    Raises ``ValueError`` for a non-positive ``dt``, an empty horizon or ``substeps < 1``.
    """
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a positive number, got {dt}")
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
        End time.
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
    hold = {"rk4": _rk4_hold, "adaptive": _adaptive_hold}.get(integrator)
    if hold is None:
        raise ValueError(f"integrator must be 'rk4' or 'adaptive', got {integrator!r}")
    if hold is _rk4_hold and system.fg_list is not None:
        hold = _rk4_hold_floats

    xs = np.empty((n_steps * substeps + 1, n))
    us = np.empty((n_steps * substeps + 1, m))
    xs[0] = x
    control_times = t0 + dt * np.arange(n_steps)
    steps: list[StepInfo] = []
    has_info = isinstance(controller, Controller)
    if system.linear is not None:
        phi, gamma = _zoh_matrices(system, h)

        def hold(system, x, u, h, substeps):  # noqa: ARG001 - same signature as the others
            out = np.empty((substeps, n))
            drive = gamma @ u
            for i in range(substeps):
                x = phi @ x + drive
                out[i] = x
            return out

    start = time.perf_counter()
    with _no_gc_pauses():
        _closed_loop(controller, system, x, hold, h, substeps, control_times, xs, us, steps, has_info)
    us[-1] = us[-2] if n_steps else 0.0
    wall = time.perf_counter() - start
    t = t0 + h * np.arange(n_steps * substeps + 1)
    return Trajectory(t, xs, us, control_times, tuple(steps), float(dt), wall)


@contextmanager
def _no_gc_pauses():
    """Python's cyclic garbage collector off for the duration (restored after).

    A closed loop allocates one diagnostics tuple per step; every so many
    allocations the collector scans all live objects, and with tens of
    thousands of them alive its full passes took 0.1-0.3 s, landing inside
    random solver calls (``qp.max_us`` of scenario 2 read 98-270 ms instead of
    a few ms). The loop creates no reference cycles, so reference counting
    frees everything; the collector resumes afterwards.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _closed_loop(controller, system, x, hold, h, substeps, control_times, xs, us, steps, has_info) -> None:
    """The sampled-data loop of :func:`simulate`: fills ``xs``, ``us`` and ``steps`` in place."""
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
    """:func:`simulate` from each initial state in turn; ``progress(done, total)`` after each."""
    out = []
    total = len(initial_states)
    for i, x0 in enumerate(initial_states):
        out.append(simulate(controller, system, x0, t_final, dt, **kwargs))
        if progress is not None:
            progress(i + 1, total)
    return out
