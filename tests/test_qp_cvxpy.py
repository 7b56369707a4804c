"""The assembled QP against an independent CVXPY formulation of the same mathematics.

For random systems, sets, states, deadlines and input polytopes, the CVXPY
problem is written directly from the formulas in the module docstring of
``stlqp.control.qp`` (using only the sets' values and gradients, which
``test_sets.py`` checks against finite differences); the controller's
input must agree to 1e-6.
"""

import numpy as np
import pytest

cp = pytest.importorskip("cvxpy", reason="cvxpy is the independent reference formulation")

from stlqp.control.controller import Controller
from stlqp.control.fixedtime import gains_for_deadline
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.smooth import Ball, Ellipse, Halfspace

N_INSTANCES = 1000


def random_set(rng, n):
    kind = rng.integers(3)
    c = rng.uniform(-2, 2, n)
    if kind == 0:
        return Ball(c, rng.uniform(0.3, 2.0))
    if kind == 1:
        return Ellipse(c, rng.uniform(0.3, 2.0, n))
    return Halfspace(rng.normal(size=n), rng.normal())


def random_instance(rng, formulation):
    n = int(rng.integers(2, 4))
    m = int(rng.integers(1, 4))
    F = rng.normal(size=(n, n)) * 0.5
    f0 = rng.normal(size=n)
    G0 = rng.normal(size=(n, m))
    G1 = rng.normal(size=(n, m)) * 0.3

    def f(x):
        return F @ x + f0

    def g(x):
        return G0 + G1 * np.tanh(x[0])

    system = ControlAffine(f, g, n, m)
    p = int(rng.integers(0, 3))
    r = int(rng.integers(1, 3))
    keep = tuple(KeepTask(random_set(rng, n), f"keep{i}") for i in range(p))
    start = rng.uniform(0, 5)
    reach = tuple(ReachTask(random_set(rng, n), start + rng.uniform(0.5, 10.0), f"reach{j}") for j in range(r))
    phase = Phase(start, start + 20.0, keep, reach)
    if rng.random() < 0.2:
        limits = InputPolytope.unbounded(m)
    elif rng.random() < 0.5:
        bound = rng.uniform(0.5, 10.0, m)
        limits = InputPolytope.box(-bound, bound)
    else:
        # random polytope containing the origin
        A = rng.normal(size=(m + 3, m))
        limits = InputPolytope(A, rng.uniform(0.5, 5.0, m + 3))
    options = ControllerOptions(
        mu=float(rng.uniform(2, 8)),
        gains=str(rng.choice(["tight", "paper"])),
        formulation=formulation,
        cbf_gain=float(rng.uniform(0.2, 5.0)),
    )
    x = rng.uniform(-3, 3, n)
    return system, phase, limits, options, x


def cvxpy_reference(system, phase, limits, options, x, reference=None):
    """(QP u P2) written out in CVXPY; returns v or None when infeasible.

    With ``reference``, the cost is ``1/2 |v - reference|^2`` (docs/method.md, Robustness beyond the margin).
    """
    m = system.input_dim
    fx, gx = system.f(x), system.g(x)
    v = cp.Variable(m)
    cons = []
    cost = 0.5 * cp.sum_squares(v if reference is None else v - reference)
    lam = options.cbf_gain
    for task in phase.keep:
        h, dh = task.region.value(x), task.region.gradient(x)
        if options.formulation == "sound":
            cons.append(dh @ fx + (dh @ gx) @ v <= -lam * h)
        else:
            lam_k = cp.Variable()
            cons.append(dh @ fx + (dh @ gx) @ v + lam_k * h <= 0)
    for task in phase.reach:
        h, dh = task.target.value(x), task.target.gradient(x)
        gains = gains_for_deadline(task.deadline - phase.start, options.mu, options.gains)
        hp = max(h, 0.0)
        if options.formulation == "sound":
            delta = cp.Variable(nonneg=True)
            cost = cost + options.slack_weight * (delta + 0.5 * cp.square(delta))
            decay = gains.a1 * hp**gains.gamma1 + gains.a2 * hp**gains.gamma2 + lam * min(h, 0.0)
            cons.append(dh @ fx + (dh @ gx) @ v <= delta * hp - decay)
        else:
            a1, a2 = cp.Variable(), cp.Variable()
            T = task.deadline - phase.start
            cons += [
                dh @ fx + (dh @ gx) @ v <= -a1 * hp**gains.gamma1 - a2 * hp**gains.gamma2,
                2 / T <= a1 * (gains.gamma1 - 1),
                2 / T <= a2 * (1 - gains.gamma2),
            ]
    if limits.A.shape[0]:
        cons.append(limits.A @ v <= limits.b)
    prob = cp.Problem(cp.Minimize(cost), cons)
    for tol in (1e-11, 1e-9):
        try:
            prob.solve(solver=cp.CLARABEL, tol_gap_abs=tol, tol_gap_rel=tol, tol_feas=tol, max_iter=500)
            break
        except cp.error.SolverError:
            continue
    else:
        return "failed"
    if prob.status in ("infeasible", "infeasible_inaccurate"):
        return None
    assert prob.status == "optimal", prob.status
    return v.value


@pytest.mark.parametrize("formulation", ["sound", "paper"])
def test_assembled_qp_matches_cvxpy(formulation):
    rng = np.random.default_rng(20191211 if formulation == "sound" else 7)
    worst = 0.0
    compared = infeasible = reference_failures = 0
    for _ in range(N_INSTANCES):
        system, phase, limits, options, x = random_instance(rng, formulation)
        controller = Controller(system, [phase], limits, options)
        u, info = controller.step(phase.start + 0.1, x)
        assert np.all(np.isfinite(u))
        ref = cvxpy_reference(system, phase, limits, options, x)
        if isinstance(ref, str):
            reference_failures += 1
            continue
        if ref is None:
            infeasible += 1
            assert info.status == "fallback", "daqp found a solution CVXPY calls infeasible"
            assert limits.contains(u), "fallback input leaves the input polytope"
            continue
        assert info.status != "fallback", f"daqp failed ({info.solver_status}) where CVXPY solved"
        scale = max(1.0, float(np.abs(ref).max()))
        worst = max(worst, float(np.abs(u - ref).max()) / scale)
        compared += 1
    assert compared >= N_INSTANCES * 0.5
    assert reference_failures <= N_INSTANCES * 0.01, f"CVXPY failed on {reference_failures} instances"
    assert worst <= 1e-6, f"largest relative difference in u: {worst:.2e}"


# --------------------------------------------------------------------------
# the reference input: objective "deep" and a nominal policy, from closed forms
# --------------------------------------------------------------------------

N_REFERENCE = 300


def deep_closed_form(system, phase, options, x):
    """``-c sum_j w_j L_g h_j`` over the keep rows and the reached targets, written from the definition."""
    gx = system.g(x)
    rows = [(t.region.value(x), t.region.gradient(x) @ gx) for t in phase.keep]
    rows += [(t.target.value(x), t.target.gradient(x) @ gx) for t in phase.reach if t.target.value(x) <= 1e-6]
    if not rows:
        return np.zeros(system.input_dim)
    h = np.array([r[0] for r in rows])
    w = np.exp((h - h.max()) / options.deep_spread)
    w /= w.sum()
    return -options.deep_gain * sum(wi * r[1] for wi, r in zip(w, rows))


@pytest.mark.parametrize("objective", ["margin", "deep"])
def test_the_reference_input_matches_cvxpy(objective):
    """min 1/2 |v - u_nom - v_deep|^2 under the same rows: the controller against CVXPY on random instances."""
    rng = np.random.default_rng(13 if objective == "deep" else 14)
    worst = 0.0
    compared = failures = 0
    for _ in range(N_REFERENCE):
        system, phase, limits, options, x = random_instance(rng, "sound")
        options = ControllerOptions(
            mu=options.mu,
            gains=options.gains,
            cbf_gain=options.cbf_gain,
            objective=objective,
            deep_gain=float(rng.uniform(0.1, 5.0)),
            deep_spread=float(rng.uniform(0.02, 1.0)),
        )
        K, k0 = rng.normal(size=(system.input_dim, system.state_dim)), rng.normal(size=system.input_dim)
        controller = Controller(system, [phase], limits, options, nominal=lambda t, y, K=K, k0=k0: K @ y + k0 * t)
        t = phase.start + 0.1
        u, info = controller.step(t, x)
        assert np.all(np.isfinite(u))
        reference = K @ x + k0 * t
        if objective == "deep":
            reference = reference + deep_closed_form(system, phase, options, x)
        try:
            ref = cvxpy_reference(system, phase, limits, options, x, reference)
        except AssertionError:  # CVXPY stopped at its iteration limit
            ref = "failed"
        if isinstance(ref, str):
            failures += 1
            continue
        if ref is None:
            continue
        assert info.status != "fallback", f"daqp failed ({info.solver_status}) where CVXPY solved"
        worst = max(worst, float(np.abs(u - ref).max()) / max(1.0, float(np.abs(ref).max())))
        compared += 1
    assert compared >= N_REFERENCE * 0.5
    assert failures <= N_REFERENCE * 0.01, f"CVXPY failed on {failures} instances"
    assert worst <= 1e-6, f"largest relative difference in u: {worst:.2e}"


# --------------------------------------------------------------------------
# relative degree 2: a high-order keep row and a predicted-set reach row, written from closed forms
# --------------------------------------------------------------------------

N_HIGH_ORDER = 150


def high_order_instance(rng):
    from stlqp.sets.composed import OnCoordinates

    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    B = np.zeros((4, 2))
    B[2, 0] = B[3, 1] = 1.0
    system = ControlAffine(lambda x: A @ x, lambda x: B, 4, 2, linear=(A, B))
    rock = (rng.uniform(-2, 2, 2), rng.uniform(0.3, 1.5))
    goal = (rng.uniform(-2, 2, 2), rng.uniform(0.3, 1.5))
    start = rng.uniform(0, 3)
    deadline = start + rng.uniform(1, 8)
    phase = Phase(
        start,
        start + 20.0,
        (KeepTask(OnCoordinates(Ball(*rock), (0, 1), 4).complement(), "free"),),
        (ReachTask(OnCoordinates(Ball(*goal), (0, 1), 4), deadline, "goal"),),
    )
    bound = rng.uniform(0.5, 10.0, 2)
    limits = InputPolytope.box(-bound, bound) if rng.random() < 0.8 else InputPolytope.unbounded(2)
    options = ControllerOptions(
        mu=float(rng.uniform(2, 8)),
        gains=str(rng.choice(["tight", "paper"])),
        cbf_gain=float(rng.uniform(0.2, 5.0)),
        hocbf_gain=float(rng.uniform(0.2, 5.0)),
        prediction_margin=float(rng.uniform(0.01, 0.3)),
        approach_share=float(rng.uniform(0.2, 0.8)),
    )
    x = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2)])
    return system, phase, limits, options, x, rock, goal


def cvxpy_high_order(phase, limits, options, x, rock, goal):
    """The QP from the closed forms of docs/method.md (Relative degree 2) for a double integrator."""
    p, vel = x[:2], x[2:]
    lam1, lam2, tau, m = options.first_gain, options.cbf_gain, 1.0 / options.first_gain, options.prediction_margin
    v = cp.Variable(2)
    # keep out of the disc: h = r - |p - c|, L_f h = -n.v, L_f^2 h = -(|v|^2 - (n.v)^2)/d, L_g L_f h = -n
    c, r = rock
    d = np.linalg.norm(p - c)
    n = (p - c) / d
    h, lf, lf2, lglf = r - d, -n @ vel, -(vel @ vel - (n @ vel) ** 2) / d, -n
    cons = [lf2 + lglf @ v + lam1 * lf <= -lam2 * (lf + lam1 * h)]
    # reach the disc's prediction: hp = |p + tau v - c_g| - r_g + m, L_f hp = n_y.v, L_g hp = tau n_y
    cg, rg = goal
    y = p + tau * vel
    ny = (y - cg) / np.linalg.norm(y - cg)
    hp, lfp, lgp = np.linalg.norm(y - cg) - rg + m, ny @ vel, tau * ny
    gains = gains_for_deadline(
        options.approach_share * (phase.reach[0].deadline - phase.start), options.mu, options.gains
    )
    delta = cp.Variable(nonneg=True)
    cost = 0.5 * cp.sum_squares(v) + options.slack_weight * (delta + 0.5 * cp.square(delta))
    hpos = max(hp, 0.0)
    decay = gains.a1 * hpos**gains.gamma1 + gains.a2 * hpos**gains.gamma2 + lam2 * min(hp, 0.0)
    cons.append(lfp + lgp @ v <= delta * hpos - decay)
    if limits.A.shape[0]:
        cons.append(limits.A @ v <= limits.b)
    prob = cp.Problem(cp.Minimize(cost), cons)
    try:
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11, max_iter=500)
    except cp.error.SolverError:
        return "failed"
    if prob.status in ("infeasible", "infeasible_inaccurate"):
        return None
    assert prob.status == "optimal", prob.status
    return v.value


def test_high_order_rows_match_cvxpy_on_their_closed_forms():
    rng = np.random.default_rng(10)
    worst = 0.0
    compared = infeasible = failures = 0
    for _ in range(N_HIGH_ORDER):
        system, phase, limits, options, x, rock, goal = high_order_instance(rng)
        if np.linalg.norm(x[:2] - rock[0]) < 1e-3:
            continue
        controller = Controller(system, [phase], limits, options)
        assert controller.plan(0).rows.orders == (2, 1)
        u, info = controller.step(phase.start + 0.1, x)
        ref = cvxpy_high_order(phase, limits, options, x, rock, goal)
        if isinstance(ref, str):
            failures += 1
            continue
        if ref is None:
            infeasible += 1
            assert info.status == "fallback", "daqp found a solution CVXPY calls infeasible"
            continue
        assert info.status != "fallback", f"daqp failed ({info.solver_status}) where CVXPY solved"
        worst = max(worst, float(np.abs(u - ref).max()) / max(1.0, float(np.abs(ref).max())))
        compared += 1
    assert compared >= N_HIGH_ORDER * 0.5, (compared, infeasible)
    assert failures <= N_HIGH_ORDER * 0.01
    assert worst <= 1e-6, f"largest relative difference in u: {worst:.2e}"
