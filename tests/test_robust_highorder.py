"""Robust keep rows of relative degree 2 (stlqp.control.highorder.robust_composite, rows.high_order_row).

On the disturbed plant ``x' = f + g u + w``, ``|w| <= w_max``, the keep row of a
position set of a double integrator is written on
``psi1 = L_f h + sigma1 + lam1 h`` with ``sigma1 = w_max sum_i sqrt(h_i^2 + eps^2)``
(box) or ``w_max sqrt(|dh/dx|^2 + eps^2)`` (ball), and tightened by
``|dpsi1/dx|_* w_max``::

    L_f psi1 + |dpsi1/dx|_* w_max + L_g psi1 v <= -lam2 psi1.

Checked here: ``sigma1`` against its closed form on a disc obstacle; the row of
the controller (generated code, generic loops, NumPy batch) against an
independent NumPy formula built from the set's own ``h`` and ``dh/dx`` with
``dpsi1/dx`` by central differences of ``psi1``, for a disc obstacle and a
smooth box set, in both norms; the start check uses the robust ``psi1``; and a
double integrator under an adversarial disturbance leaves its kept set with
the nominal rows and never with the robust ones (re-integrated with 40
substeps per control period).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from stlqp.control.feasibility import high_order_starts
from stlqp.control.highorder import SMOOTHING, dual_norm_bound, smooth_robust_term
from stlqp.control.rows import assemble_arrays
from stlqp.core.kernel import FLOAT_OPS
from stlqp.io.spec import parse_spec
from stlqp.pipeline import build
from stlqp.sim.batch import simulate_batch
from stlqp.sim.disturbed import simulate_disturbed

DI = {
    "state": ["px", "py", "vx", "vy"],
    "input": ["ax", "ay"],
    "f": ["vx", "vy", "0", "0"],
    "g": [["0", "0"], ["0", "0"], ["1", "0"], ["0", "1"]],
}


def _spec(sets: dict, formula: str, disturbance: dict | None, x0=(0.0, 0.0, 0.0, 0.0), t_final=4.0) -> dict:
    data = {
        "system": dict(DI),
        "input_limits": {"box": [[-4, 4], [-4, 4]]},
        "sets": sets,
        "spec": {"formula": formula},
        "controller": {"dt": 0.01},
        "simulation": {"t_final": t_final, "x0": [list(x0)]},
    }
    if disturbance is not None:
        data["disturbance"] = disturbance
    return data


DISC = {
    "obstacle": {"ball": {"center": [1.0, 0.5], "radius": 1.0}, "on": ["px", "py"]},
    "free": {"outside": "obstacle"},
}
BOX = {"room": {"box": {"lower": [-2.0, -1.5], "upper": [2.5, 2.0]}, "on": ["px", "py"]}}
ELLIPSE = {"E": {"ellipse": {"center": [0.0, 0.5], "semi_axes": [2.0, 1.2]}, "on": ["px", "py"]}}
EXPR = {"E": {"expr": "0.25*px**2 + 0.5*(py - 0.5)**2 - 1"}}  # no gradient bound: sigma1 of the state


def _live(region):
    """The entries of ``dh/dx`` the kernel does not know to be 0: all of an expression's (its derivatives
    are computed), else those not 0 at some of 20 random states (a set on the positions: not the velocities)."""
    if "expression" in region.describe():
        return np.arange(4)
    X = np.random.default_rng(1).uniform(-3, 3, size=(20, 4))
    _, grad = region.value_and_gradient(X)
    return np.flatnonzero(np.any(np.asarray(grad) != 0.0, axis=0))


def _psi1(region, x, lam1, w, norm):
    """``L_f h + sigma1 + lam1 h`` of the double integrator from the set's own ``h`` and ``dh/dx`` (NumPy)."""
    h, grad = region.value_and_gradient(np.asarray(x, dtype=float))
    grad = np.asarray(grad, dtype=float)
    f = np.array([x[2], x[3], 0.0, 0.0])
    live = grad[_live(region)]
    if region_bound(region, norm) is not None:  # a gradient bound c: sigma1 = w c, a constant
        sigma = w * region_bound(region, norm)
    elif norm == "box":
        sigma = w * np.sum(np.sqrt(live**2 + SMOOTHING**2))
    else:
        sigma = w * math.sqrt(live @ live + SMOOTHING**2)
    return float(grad @ f + sigma + lam1 * h)


def region_bound(region, norm):
    """``c >= |dh/dx|_*``: 1 (ball) or sqrt(2) (box norm) for a ball or ellipse on the positions, else None."""
    text = region.describe()
    if "ball" in text or "ellipse" in text:
        return 1.0 if norm == "euclidean" else math.sqrt(2.0)
    return None


def _independent_row(region, x, lam1, lam2, w, norm, step=1e-6):
    """``(A row, upper bound)`` of the robust row: ``dpsi1/dx`` by central differences of ``psi1``."""
    psi = _psi1(region, x, lam1, w, norm)
    slope = np.zeros(4)
    for i in range(4):
        e = np.zeros(4)
        e[i] = step
        slope[i] = (_psi1(region, x + e, lam1, w, norm) - _psi1(region, x - e, lam1, w, norm)) / (2 * step)
    f = np.array([x[2], x[3], 0.0, 0.0])
    g = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    dual = np.abs(slope).sum() if norm == "box" else np.linalg.norm(slope)
    return slope @ g, -(slope @ f) - w * dual - lam2 * psi


def test_sigma1_of_a_disc_has_its_closed_form():
    # h of the free space is r - |p - c| (the obstacle's distance, negated): dh/dp = -(p - c)/|p - c|
    w = 0.3
    problem = parse_spec(_spec(DISC, "G[0,4] free", {"bound": w}))
    controller, _ = build(problem)
    region = controller.plan(0).sets[0]
    x = np.array([2.2, 1.4, 0.3, -0.2])
    _, grad = region.value_and_gradient(x)
    d = x[:2] - np.array([1.0, 0.5])
    n = d / np.linalg.norm(d)
    assert np.allclose(np.asarray(grad)[:2], -n, atol=1e-12) and np.allclose(np.asarray(grad)[2:], 0.0)
    box = smooth_robust_term(FLOAT_OPS, list(grad), w, "box")
    ball = smooth_robust_term(FLOAT_OPS, list(grad), w, "euclidean")
    assert box == pytest.approx(w * np.sum(np.sqrt(n**2 + SMOOTHING**2)), abs=1e-14)
    assert ball == pytest.approx(w * math.sqrt(1.0 + SMOOTHING**2), abs=1e-14)
    # an upper bound of the dual norm, by at most w n eps
    assert w * np.abs(n).sum() <= box <= w * np.abs(n).sum() + 2 * w * SMOOTHING
    assert w <= ball <= w + w * SMOOTHING


@pytest.mark.parametrize("norm", ["box", "euclidean"])
@pytest.mark.parametrize(
    ("sets", "formula", "states"),
    [
        # the second state has dh/dpx = 0, where |dh/dx|_1 has no derivative (the smooth bound has)
        (DISC, "G[0,4] free", [[2.2, 1.4, 0.3, -0.2], [1.0, 2.0, -0.1, -0.5], [-0.3, 0.2, 0.4, 0.0]]),
        # a box keeps one row per facet (constant dh/dx: sigma1 constant)
        (BOX, "G[0,4] room", [[0.3, 0.2, 0.5, -0.4], [2.1, 1.7, 0.2, 0.1], [-1.6, 0.0, -0.3, 0.2]]),
        (ELLIPSE, "G[0,4] E", [[0.3, 0.2, 0.5, -0.4], [1.5, 1.1, 0.2, 0.1], [0.0, -0.4, -0.3, 0.2]]),
        # dh/dpx = 0 at the third state
        (EXPR, "G[0,4] E", [[0.3, 0.2, 0.5, -0.4], [1.5, 1.1, 0.2, 0.1], [0.0, -0.4, -0.3, 0.2]]),
    ],
)
def test_the_robust_row_equals_an_independent_formula_on_every_evaluator(norm, sets, formula, states):
    w = 0.25
    controller, _ = build(parse_spec(_spec(sets, formula, {"bound": w, "norm": norm})))
    nominal, _ = build(parse_spec(_spec(sets, formula, None)))
    o = controller.options
    plan = controller.plan(0)
    assert all(order == 2 for order in plan.rows.orders)
    X = np.array(states, dtype=float)
    _, A3, b3 = assemble_arrays(plan.rows, X)
    for s, x in enumerate(X):
        _, layout, A1, b1 = controller.assemble(0.0, x)
        A1, b1 = A1.copy(), b1.copy()
        _, _, A2, b2 = controller.assemble_generic(0.0, x)
        _, _, _, b0 = nominal.assemble(0.0, x)
        nv = layout.n_var
        for r in range(layout.n_keep):
            lg, upper = _independent_row(plan.sets[r], x, o.first_gain, o.cbf_gain, w, norm)
            assert A1[r, :2] == pytest.approx(lg, abs=1e-6)
            assert b1[nv + r] == pytest.approx(upper, abs=1e-6)
            assert A2[r, :2] == pytest.approx(A1[r, :2], abs=1e-12)
            assert b2[nv + r] == pytest.approx(b1[nv + r], abs=1e-12)
            assert A3[r, :2, s] == pytest.approx(A1[r, :2], abs=1e-12)
            assert b3[r, s] == pytest.approx(b1[nv + r], abs=1e-12)
            assert b1[nv + r] < b0[nv + r]  # tighter than the nominal row


def test_the_gradient_of_sigma1_is_a_hessian_vector_product():
    # d sigma1 / dp = w H a / sqrt(a^2 + eps^2) (box, componentwise), H = -(I - n n') / |d| the Hessian of
    # h = r - |d|, a = dh/dp = -n: smooth_robust_term on the dual gradient (the state-dependent sigma1)
    from stlqp.control.rows import lie_values
    from stlqp.core.dual import DualOps

    w = 0.4
    controller, _ = build(parse_spec(_spec(DISC, "G[0,4] free", {"bound": w})))
    region = controller.plan(0).sets[0]
    x = [2.2, 1.4, 0.3, -0.2]
    d = np.array(x[:2]) - np.array([1.0, 0.5])
    r = np.linalg.norm(d)
    n = d / r
    H = -(np.eye(2) - np.outer(n, n)) / r
    a = -n
    dual = DualOps(FLOAT_OPS, 4)
    _, gradient = region.formula(dual, dual.variables(x))
    for norm, expected in (
        ("box", w * H @ (a / np.sqrt(a**2 + SMOOTHING**2))),
        ("euclidean", w * H @ a / math.sqrt(1.0 + SMOOTHING**2)),
    ):
        term = smooth_robust_term(dual, gradient, w, norm)
        assert np.allclose(dual.tangent(term)[:2], expected, atol=1e-12)
        assert np.allclose(dual.tangent(term)[2:], 0.0)
    # the disc bounds its gradient (|dh/dx|_2 = 1): the rows take sigma1 = w sqrt(2) (box), a constant
    values = lie_values(FLOAT_OPS, [region], controller.system, x, [2], (w, "box"))
    assert dual_norm_bound(region, "box") == pytest.approx(math.sqrt(2.0))
    assert values.sigma[0] == pytest.approx(w * math.sqrt(2.0)) and not any(values.sigma_slope[0])
    assert values.lf_slope[0] == pytest.approx(list(H @ np.array(x[2:])) + list(a), abs=1e-12)


def test_the_start_check_uses_the_robust_psi1():
    # a start at rest at depth 0.1 inside the room (its facet x <= 1): psi1 = lam1 h < 0 nominally; robustly
    # sigma1 = w sqrt(1 + eps^2) (the facet's normal (1, 0)) pushes psi1 above 0 when w > lam1 * 0.1
    sets = {"room": {"box": {"lower": [-1.0, -1.0], "upper": [1.0, 1.0]}, "on": ["px", "py"]}}
    x0 = (0.9 - 0.025, 0.0, 0.0, 0.0)  # the keep set is tightened by the controller's margin 0.025
    nominal, _ = build(parse_spec(_spec(sets, "G[0,4] room", None, x0)))
    robust, _ = build(parse_spec(_spec(sets, "G[0,4] room", {"bound": 0.5}, x0)))
    (start_n,) = high_order_starts(nominal, x0)
    (start_r,) = high_order_starts(robust, x0)
    assert start_n.inside and start_n.psi == pytest.approx(-0.1 * nominal.options.first_gain, abs=1e-9)
    assert start_r.rate == pytest.approx(start_n.rate + 0.5 * math.sqrt(1 + SMOOTHING**2), abs=1e-9)
    assert not start_r.inside and start_r.needed is not None


@pytest.mark.parametrize("robust", [False, True])
def test_adversarial_disturbance_leaves_with_the_nominal_high_order_rows_only(robust):
    # a double integrator in a disc, started near its boundary and moving out; w = 0.3 sign(dh/dx) pushes the
    # position outward: the nominal row holds v.n <= -lam1 h only, so p' = v + w settles outside by about
    # |n|_1 w / lam1; the robust row keeps h <= 0 (checked on 40 substeps per period of 0.01 s)
    # (the adversary pushes along dpsi1/dx, the velocity outward too). hocbf_gain = 2.5 puts the start inside the
    # robust high-order safe set {L_f h + sigma1 + lam1 h <= 0}: with the default 1 it is outside (psi1 = +0.35),
    # the row only drives psi1 down at the rate lam2, and the state leaves by 0.017 before it is back
    sets = {"S": {"ball": {"center": [0.0, 0.0], "radius": 2.0}, "on": ["px", "py"]}}
    disturbance = {"bound": 0.3, "kind": "adversarial", "robust": robust}
    x0 = (1.2, 1.0, 0.3, 0.2)
    data = _spec(sets, "G[0,6] S", disturbance, x0, t_final=6.0)
    data["controller"]["hocbf_gain"] = 2.5
    problem = parse_spec(data)
    controller, _ = build(problem)
    assert all(start.holds for start in high_order_starts(controller, x0))
    traj = simulate_disturbed(controller, problem.system, problem.disturbance, x0, 6.0, 0.01, substeps=40)
    worst = float(np.max(np.linalg.norm(traj.x[:, :2], axis=1)) - 2.0)
    if robust:
        assert worst <= 0.0
    else:
        assert worst > 0.1


def test_the_batch_path_steps_the_robust_high_order_rows_as_the_single_path():
    sets = {"S": {"ball": {"center": [0.0, 0.0], "radius": 2.0}, "on": ["px", "py"]}}
    data = _spec(sets, "G[0,3] S", {"bound": 0.3, "kind": "adversarial"}, t_final=3.0)
    data["controller"]["hocbf_gain"] = 2.5  # every start in the robust high-order safe set
    problem = parse_spec(data)
    controller, _ = build(problem)
    X0 = np.array([[1.2, 1.0, 0.3, 0.2], [-0.5, 1.4, 0.0, 0.4], [0.0, 0.0, -0.5, 0.0]])
    assert all(start.holds for x0 in X0 for start in high_order_starts(controller, x0))
    batch = simulate_batch(controller, problem.system, X0, 3.0, 0.01, disturbance=problem.disturbance)
    for x0, traj in zip(X0, batch):
        single = simulate_disturbed(build(problem)[0], problem.system, problem.disturbance, x0, 3.0, 0.01)
        assert np.allclose(traj.x, single.x, atol=1e-7)
        assert np.max(np.linalg.norm(traj.x[:, :2], axis=1)) <= 2.0


@pytest.mark.parametrize(
    "sets",
    [
        {"goal": {"ball": {"center": [3.0, 1.0], "radius": 1.0}, "on": ["px", "py"]}},
        {"goal": {"box": {"lower": [2.0, 0.0], "upper": [4.0, 2.0]}, "on": ["px", "py"]}},
    ],
)
def test_the_robust_predicted_set_adds_tau_sigma1_and_implies_the_robust_psi1(sets):
    # {h(x + tau f) + tau sigma1(x) + m <= 0}: reached, it gives L_f h + sigma1 + lam1 h <= -m / tau (h convex)
    from stlqp.control.highorder import PredictedSet
    from stlqp.control.rows import lie_values

    w = 0.2
    controller, _ = build(parse_spec(_spec(sets, "F[0,4] goal", {"bound": w})))
    target = controller.plan(0).sets[0]
    assert isinstance(target, PredictedSet) and target.disturbance == (w, "box")
    nominal = PredictedSet(target.base, target.system, target.horizon, target.margin)
    tau, m = target.horizon, target.margin
    rng = np.random.default_rng(3)
    X = np.column_stack([rng.uniform(1.5, 4.5, 300), rng.uniform(-0.5, 2.5, 300), rng.normal(0, 0.6, (300, 2))])
    inside = 0
    for x in X:
        h_pred, grad = target.value_and_gradient(x)
        values = lie_values(FLOAT_OPS, [target.base], controller.system, list(x), [2], (w, "box"))
        sigma = values.sigma[0]
        assert h_pred == pytest.approx(float(nominal.value(x)) + tau * sigma, abs=1e-12)
        step = 1e-6
        fd = [(target.value(x + step * e) - target.value(x - step * e)) / (2 * step) for e in np.eye(4)]
        assert np.allclose(grad, fd, atol=1e-5)
        if h_pred <= 0.0:
            inside += 1
            psi = values.lf[0] + sigma + values.h[0] / tau
            assert psi <= -m / tau + 1e-12
    assert inside > 10


def test_a_target_no_deeper_than_tau_sigma1_is_refused():
    # a goal of radius 0.3 (depth 0.3 - 0.025 after the margin) against tau sigma1 = w sqrt(2) / lam1
    from stlqp.control.highorder import HighOrderError

    sets = {"goal": {"ball": {"center": [3.0, 1.0], "radius": 0.3}, "on": ["px", "py"]}}
    build(parse_spec(_spec(sets, "F[0,4] goal", {"bound": 0.1})))
    with pytest.raises((HighOrderError, ValueError), match="robust predicted set is empty"):
        build(parse_spec(_spec(sets, "F[0,4] goal", {"bound": 0.5})))


def test_the_robust_predicted_set_of_a_set_without_a_gradient_bound_has_its_gradient():
    # an expression has no gradient bound: tau sigma1(x) of the state, its gradient a Hessian-vector product
    from stlqp.control.highorder import PredictedSet

    problem = parse_spec(_spec(EXPR, "F[0,4] E", None))
    base = problem.sets["E"]
    assert dual_norm_bound(base, "box") is None
    for norm in ("box", "euclidean"):
        target = PredictedSet(base, problem.system, 0.5, 0.1, (0.3, norm))
        nominal = PredictedSet(base, problem.system, 0.5, 0.1)
        for x in np.random.default_rng(5).normal(0.0, 1.0, (20, 4)):
            grad = np.asarray(base.value_and_gradient(x)[1], dtype=float)
            sigma = 0.3 * (
                np.sqrt(grad**2 + SMOOTHING**2).sum() if norm == "box" else math.sqrt(grad @ grad + SMOOTHING**2)
            )
            value, gradient = target.value_and_gradient(x)
            assert value == pytest.approx(float(nominal.value(x)) + 0.5 * sigma, abs=1e-12)
            fd = [(target.value(x + 1e-6 * e) - target.value(x - 1e-6 * e)) / 2e-6 for e in np.eye(4)]
            assert np.allclose(gradient, fd, atol=1e-5)


def test_a_separation_bounds_its_dual_norm_on_its_two_positions():
    # h = (d - |p_i - p_j|) / sqrt(2): |dh/dx|_2 = 1 over the 4 position entries, so |dh/dx|_1 <= 2 (not sqrt(8))
    from stlqp.sets.separation import Separation

    region = Separation((0, 1), (4, 5), 0.5, 8)
    assert dual_norm_bound(region, "box") == pytest.approx(2.0)
    assert dual_norm_bound(region, "euclidean") == pytest.approx(1.0)
    for x in np.random.default_rng(2).normal(0.0, 2.0, (50, 8)):
        grad = np.asarray(region.value_and_gradient(x)[1], dtype=float)
        assert np.abs(grad).sum() <= 2.0 + 1e-12 and np.linalg.norm(grad) <= 1.0 + 1e-12


def test_the_start_check_names_the_robust_psi1():
    sets = {"room": {"box": {"lower": [-1.0, -1.0], "upper": [1.0, 1.0]}, "on": ["px", "py"]}}
    x0 = (0.875, 0.0, 0.0, 0.0)
    (start,) = high_order_starts(build(parse_spec(_spec(sets, "G[0,4] room", {"bound": 0.5}, x0)))[0], x0)
    assert start.robust and "L_f h + sigma1 + lam1 h" in start.describe()


def test_a_user_prediction_margin_is_checked_against_tau_sigma1():
    # goal of radius 0.5 on the positions, tightened by the spec's margin 0.05: depth at most 0.45; w_max = 0.1
    # (box): sigma1 = w sqrt(2), tau = 1/hocbf_gain = 0.5, tau sigma1 = 0.0707: a prediction margin of 0.42 fits
    # without the disturbance, not with it
    from stlqp.core.errors import SpecError

    sets = {"goal": {"ball": {"center": [3.0, 1.0], "radius": 0.5}, "on": ["px", "py"]}}

    def spec(margin, bound):
        data = _spec(sets, "F[0,4] goal", {"bound": bound} if bound else None)
        data["controller"] = {"dt": 0.01, "prediction_margin": margin, "hocbf_gain": 2.0}
        return parse_spec(data)

    build(spec(0.42, 0.0))
    build(spec(0.3, 0.1))
    with pytest.raises(SpecError, match=r"prediction_margin = 0.42 plus tau sigma1 .* robust predicted set would be"):
        build(spec(0.42, 0.1))
    # a half-space (no depth bound; sigma1 of the state) is checked on the sampled states
    half = {"H": {"halfspace": {"a": [-1.0, 0.0], "b": -3.0}, "on": ["px", "py"]}}
    data = _spec(half, "F[0,4] H", {"bound": 0.3})
    data["controller"] = {"dt": 0.01, "prediction_margin": 1000.0}
    build(parse_spec({**data, "controller": {"dt": 0.01, "prediction_margin": 0.5}}))
    with pytest.raises(SpecError, match="no sampled state of its target is deeper than the margin"):
        build(parse_spec(data))


def test_stlqp_check_names_a_prediction_margin_too_large_for_the_disturbance(tmp_path, capsys):
    from stlqp.cli import main

    text = (
        'name = "goal"\n[system]\nstate = ["px", "py", "vx", "vy"]\ninput = ["ax", "ay"]\n'
        'f = ["vx", "vy", "0", "0"]\ng = [["0", "0"], ["0", "0"], ["1", "0"], ["0", "1"]]\n'
        "[input_limits]\nbox = [[-4, 4], [-4, 4]]\n"
        '[sets.goal]\nball = { center = [3, 1], radius = 0.5 }\non = ["px", "py"]\n'
        '[spec]\nformula = "F[0,4] goal"\n[controller]\ndt = 0.01\nprediction_margin = 0.42\nhocbf_gain = 2\n'
        "[disturbance]\nbound = 0.1\n[simulation]\nx0 = [[0, 0, 0, 0]]\n"
    )
    spec = tmp_path / "goal.toml"
    spec.write_text(text)
    assert main(["check", str(spec)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "prediction_margin = 0.42 plus tau sigma1" in err[0] and "goal.toml" in err[0]


def test_the_adversary_of_a_high_order_row_pushes_along_dpsi1_dx():
    """For a disc kept by a double integrator, psi1 = v.n + lam1 h: dpsi1/dx = (H v + lam1 n, n), so the box
    adversary pushes the velocity outward too (w_v = w_max sign(n)); along dh/dx alone (n, 0) it never did."""
    from stlqp.sim.disturbed import DisturbanceInputs, high_order_gradient

    sets = {"S": {"ball": {"center": [0.0, 0.0], "radius": 2.0}, "on": ["px", "py"]}}
    problem = parse_spec(_spec(sets, "G[0,6] S", {"bound": 0.3, "kind": "adversarial", "robust": False}))
    controller, _ = build(problem)
    X = np.array([[1.2, 1.0, 0.3, -0.2], [-1.5, 0.4, 0.0, 0.0], [0.3, -1.1, -0.5, 0.5]])
    lam1 = controller.plan(0).rows.high_order[0].first_gain
    slope = high_order_gradient(controller.plan(0).sets[0], problem.system, lam1, X)
    for x, got in zip(X, slope):  # central differences of psi1 = grad h . v + lam1 h

        def psi(z):
            h, grad = problem.sets["S"].value_and_gradient(z)
            return float(np.asarray(grad) @ np.array([z[2], z[3], 0.0, 0.0]) + lam1 * h)

        fd = [(psi(x + 1e-6 * e) - psi(x - 1e-6 * e)) / 2e-6 for e in np.eye(4)]
        assert np.allclose(got, fd, atol=1e-6)
    w = DisturbanceInputs.build(problem.disturbance, controller, X, 10)(0, 0.0, X)
    n = X[:, :2] / np.linalg.norm(X[:, :2], axis=1, keepdims=True)
    assert np.array_equal(w[:, 2:], 0.3 * np.sign(n))  # the velocity pushed outward
    assert np.array_equal(w, 0.3 * np.sign(slope))


def test_the_fallback_keeps_the_set_the_state_is_in_before_a_set_it_has_not_reached():
    """examples/reach_avoid_di.toml under the psi1 adversary (|w_i| <= 0.1, robust rows, dt = 0.02) from a start
    whose way to the goal runs into the obstacle's corner: the state parks there (a CBF deadlock) until t = 15,
    when G[15,18] goal asks for the goal from outside it and the QP is infeasible. The fallback used to relax
    every keep row alike and drove into the obstacle (h of `free` +0.53); now the obstacle's row, whose set
    holds the state, stays hard while the goal's is relaxed: `free` is never left (the goal is still missed)."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    data = tomllib.loads((root / "examples" / "reach_avoid_di.toml").read_text())
    data["disturbance"] = {"bound": 0.1, "kind": "adversarial", "robust": True}
    x0 = (-0.416, 0.333, 0.029, -0.026)
    data["simulation"] = {"t_final": 17.0, "x0": [list(x0)]}
    problem = parse_spec(data)
    controller, _ = build(problem, initial_states=[x0])
    traj = simulate_disturbed(controller, problem.system, problem.disturbance, x0, 17.0, 0.02, substeps=8)
    fallback = [s for s in traj.steps if s.status == "fallback"]
    assert fallback and all("free" not in s.conflicting for s in fallback)
    assert float(np.max(problem.sets["free"].value(traj.x))) < 0.0
