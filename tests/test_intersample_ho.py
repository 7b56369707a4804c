"""Certified safety between samples for keep rows of relative degree 2 (issue 13, item 3).

The box of [`reach_box`] contains the exact flow of the period; a sample in the high-order safe set
``{h <= 0} & {psi1 <= 0}`` with an admissible input that meets the tightened row keeps ``h <= 0`` and
``psi1 <= 0`` over the whole period, for every constant disturbance within the bound (hypothesis, a
planar double integrator, exact flow); with ``nu = 0`` the same kind of draws leave. At control periods
10 and 20 times the default, the double-integrator arena leaves its disc between samples without the
margin and never with it.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stlqp.control.controller import Controller
from stlqp.control.highorder import HighOrderGains
from stlqp.control.intersample import IntersampleError, IntersampleMargin
from stlqp.control.intersample_ho import reach_box
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.control.rows import high_order_row, lie_values
from stlqp.core.kernel import ARRAY_OPS
from stlqp.data.phases import KeepTask, Phase
from stlqp.io.spec import load_spec
from stlqp.models.dynamics import ControlAffine
from stlqp.pipeline import run
from stlqp.sets.base import Complement
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.expression import ExpressionSet
from stlqp.sets.smooth import Ball, Halfspace

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

A = np.zeros((4, 4))
A[0, 2] = A[1, 3] = 1.0
B = np.zeros((4, 2))
B[2, 0] = B[3, 1] = 1.0
DI = ControlAffine(lambda x: x @ A.T, lambda x: B, 4, 2, linear=(A, B), vectorized=False)


def _flow(X, U, W, t):
    """The exact flow of the planar double integrator ``p' = v + w_p``, ``v' = u + w_v`` (constant ``u``, ``w``)."""
    p, v = X[:, :2], X[:, 2:]
    a = U + W[:, 2:]
    return np.hstack([p + (v + W[:, :2]) * t + a * t * t / 2, v + a * t])


def _rows(region, X, lam1, robust):
    """``(h, psi1, L_f psi1, L_g psi1)`` of the high-order row at the states ``X`` (the controller's formulas)."""
    values = lie_values(ARRAY_OPS, [region], DI, [X[:, i] for i in range(4)], [2], robust)
    bound, norm = robust if robust is not None else (0.0, "box")
    psi, lf, lg = high_order_row(ARRAY_OPS, values, 0, HighOrderGains(lam1), bound, norm)
    N = X.shape[0]
    return (
        np.broadcast_to(values.h[0], N),
        np.broadcast_to(psi, N),
        np.broadcast_to(lf, N),
        np.stack([np.broadcast_to(v, N) for v in lg], axis=1),
    )


def _region(kind, rng):
    c = rng.uniform(-1, 1, 2)
    if kind == 0:
        return OnCoordinates(Ball(c, rng.uniform(0.5, 2.0)), (0, 1), 4)
    if kind == 1:
        return OnCoordinates(Complement(Ball(c, rng.uniform(0.3, 1.0))), (0, 1), 4)
    normal = rng.normal(size=2)
    return OnCoordinates(Halfspace(normal / np.linalg.norm(normal), rng.normal()), (0, 1), 4)


def _draws(seed, with_margin):
    """Samples in the high-order safe set near its boundary, admissible inputs that meet the (tightened) row, and
    the largest ``h`` and ``psi1`` of the exact flow over the period (200 points), for a constant disturbance."""
    rng = np.random.default_rng(seed)
    kind = int(rng.integers(3))
    region = _region(kind, rng)
    T, lam1, lam2 = rng.uniform(0.02, 0.2), rng.uniform(0.2, 2.0), rng.uniform(0.5, 5.0)
    w = float(rng.choice([0.0, rng.uniform(0.0, 0.3)]))
    robust = (w, "box") if w > 0.0 else None
    box = InputPolytope.box([-3, -3], [3, 3])
    margin = IntersampleMargin.build(T, ["keep"], [region], [2], DI, box, lam2, 0.0, lam1, robust)
    # states near the boundary: positions from the set's neighbourhood, velocities small
    X = np.hstack([rng.uniform(-3, 3, (4000, 2)), rng.uniform(-3, 3, (4000, 2))])
    h, psi, _, _ = _rows(region, X, lam1, robust)
    # on the boundary of {psi1 <= 0}: psi1 = dh/dp . v + sigma1 + lam1 h, so moving v along dh/dp moves psi1 alone
    gradient = np.asarray(region.value_and_gradient(X)[1], dtype=float)[:, :2]
    step = (psi + rng.uniform(0.0, 1e-3, len(X))) / np.maximum(np.sum(gradient * gradient, axis=1), 1e-12)
    X[:, 2:] -= step[:, None] * gradient
    h, psi, lf, lg = _rows(region, X, lam1, robust)
    keep = (h <= 0.0) & (psi <= 0.0) & (h > -1.0)
    X, psi, lf, lg = X[keep][:300], psi[keep][:300], lf[keep][:300], lg[keep][:300]
    nu = margin.margins(X, psi[:, None])[:, 0] if with_margin else np.zeros(len(X))
    # inputs on the row's boundary (the worst the sample allows): a random input moved along L_g psi1, clipped to U
    U = rng.uniform(-3, 3, (len(X), 2))
    slack = lf + np.sum(lg * U, axis=1) + lam2 * psi + nu
    U = np.clip(U - (slack / np.maximum(np.sum(lg * lg, axis=1), 1e-12))[:, None] * lg, -3, 3)
    meets = lf + np.sum(lg * U, axis=1) <= -lam2 * psi - nu + 1e-12
    X, U = X[meets], U[meets]
    W = rng.uniform(-w, w, X.shape)
    worst_h, worst_psi = -np.inf, -np.inf
    for t in np.linspace(0.0, T, 200):
        h_t, psi_t, _, _ = _rows(region, _flow(X, U, W, t), lam1, robust)
        if len(X):
            worst_h, worst_psi = max(worst_h, float(h_t.max())), max(worst_psi, float(psi_t.max()))
    return len(X), worst_h, worst_psi


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1))
def test_a_sample_that_meets_the_tightened_high_order_row_keeps_h_and_psi1_over_the_period(seed):
    """The certificate (docs/method.md): psi1(x_k) <= 0, h(x_k) <= 0 and the tightened row give psi1 <= 0, hence
    h <= 0, on [0, T], for balls, obstacles and half-spaces of the positions, with and without a disturbance."""
    _, worst_h, worst_psi = _draws(seed, True)
    assert worst_h <= 1e-9 and worst_psi <= 1e-9


def test_without_the_margin_the_same_draws_leave():
    """nu = 0 (the row at the sample only): some held inputs take psi1, and h, positive within the period."""
    left = sum(_draws(seed, False)[2] > 1e-9 for seed in range(12))
    assert left >= 3


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_the_reach_box_contains_the_exact_flow(seed):
    """Every admissible constant input and disturbance keeps the exact flow of the period inside the box."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2, 2, 4)
    T, w = rng.uniform(0.001, 0.3), rng.uniform(0.0, 0.5)
    lo, hi, closed = reach_box(DI, x, (np.array([-2.0, -1.0]), np.array([2.0, 1.0])), np.full(4, w), T)
    assert closed
    X = np.repeat(x[None], 50, axis=0)
    U = rng.uniform([-2.0, -1.0], [2.0, 1.0], (50, 2))
    W = rng.uniform(-w, w, (50, 4))
    for t in np.linspace(0.0, T, 20):
        y = _flow(X, U, W, t)
        assert np.all(y >= lo - 1e-12) and np.all(y <= hi + 1e-12)


def test_a_model_or_set_without_an_interval_enclosure_is_refused():
    box = InputPolytope.box([-1, -1], [1, 1])
    options = ControllerOptions(sample_period=0.05)
    free = Phase(0.0, 5.0, (KeepTask(Complement(OnCoordinates(Ball([3, 0], 1.0), (0, 1), 4)), "free"),), ())
    Controller(DI, [free], box, options)  # supported now
    blob = Phase(0.0, 5.0, (KeepTask(ExpressionSet("px**2 + py**2 - 1", ("px", "py", "vx", "vy")), "blob"),), ())
    try:
        Controller(DI, [blob], box, options)
    except IntersampleError as exc:
        assert "blob" in str(exc)
    opaque = ControlAffine(lambda x: x @ A.T, lambda x: B, 4, 2, vectorized=False)
    with pytest.raises(IntersampleError, match="only as Python functions"):
        Controller(opaque, [free], box, options)


@pytest.mark.parametrize(
    ("example", "period", "dt"),
    [
        ("sampled_arena_di.toml", 0.02, 0.02),
        ("sampled_arena_di.toml", 0.02, 0.01),
        ("sampled_arena_di_coarse.toml", 0.05, 0.05),
        ("sampled_arena_di_coarse.toml", 0.05, 0.02),
        ("sampled_arena_di_coarse.toml", 0.05, 0.01),
    ],
)
def test_the_double_integrator_arena_is_left_between_samples_without_the_margin_and_never_with_it(example, period, dt):
    """The arenas of relative degree 2 at 10-50 times the default period, 50 exact substeps per period.

    examples/sampled_arena_di.toml (|a_i| <= 40, a fast patrol) at 20x and 10x; examples/sampled_arena_di_coarse.toml
    (|a_i| <= 10, a slower patrol, lam1 = 2, lam2 = 4) at 50x, 20x and 10x. Without the margin every run leaves the
    disc (no QP fails: the row holds at every sample), with it no substep leaves and no step falls back."""
    problem = load_spec(EXAMPLES / example)
    assert problem.options.sample_period == problem.dt == period
    arena = problem.sets["arena"]
    without = replace(problem, options=replace(problem.options, sample_period=None))
    for traj, rep in run(without, dt=dt):
        assert rep.qp.failures == 0 and not rep.satisfied
        assert float(arena.value(traj.x).max()) > 0.0
    for traj, rep in run(replace(problem, options=replace(problem.options, sample_period=dt)), dt=dt):
        assert rep.satisfied and rep.qp.failures == 0
        assert float(arena.value(traj.x).max()) < 0.0
