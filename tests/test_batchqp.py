"""stlqp.control.batchqp on its own: the batched QP solver against daqp, CVXPY and closed forms.

A certified answer (``ok``) must be the optimum: it is compared with
``daqp.solve`` and with CVXPY (Clarabel at tight tolerances) on random
strictly convex QPs, and with the closed-form optimum where there is one.
Infeasible, degenerate and ill-conditioned QPs must come back not
certified, and the certificate must refuse wrong active sets.
"""

from itertools import combinations

import cvxpy as cp
import daqp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.control import batchqp
from stlqp.control.batchqp import (
    CONDITION_LIMIT,
    LEARN_BATCH,
    BatchQPSolution,
    active_sets,
    prepare_structure,
    solve_qp_batch,
    solve_rows,
)
from stlqp.control.qp import INF


# ----------------------------------------------------------------- references
def daqp_reference(H, c, A, bu, bl):
    # daqp's default primal_tol (1e-6) accepts bound violations of ~1e-7 (measured): use 1e-10
    z, _, exitflag, info = daqp.solve(H, c, A, bu, bl, np.zeros(bu.shape[0], dtype=np.int32), primal_tol=1e-10)
    return z, exitflag, info["lam"]


#: Clarabel's tolerances for the CVXPY reference (1e-12 makes it fail now and then).
CLARABEL_TOL = (1e-11, 1e-10)


def cvxpy_reference(H, c, A, bu, bl):
    """``(status, z, general-row multipliers in daqp's sign, tolerance used)`` by CVXPY with Clarabel."""
    n = H.shape[0]
    G = np.vstack([np.eye(n), A])
    up, lo = bu < INF, bl > -INF
    z = cp.Variable(n)
    cons = []
    if up.any():
        cons.append(G[up] @ z <= bu[up])
    if lo.any():
        cons.append(G[lo] @ z >= bl[lo])
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(z, cp.psd_wrap(H)) + c @ z), cons)
    for tol in CLARABEL_TOL:
        try:
            prob.solve(solver=cp.CLARABEL, tol_gap_abs=tol, tol_gap_rel=tol, tol_feas=tol, max_iter=400)
            break
        except cp.error.SolverError:
            continue
    else:
        return "solver error", None, None, None
    if prob.status != "optimal":
        return prob.status, None, None, tol
    lam = np.zeros(G.shape[0])
    if up.any():
        lam[up] += cons[0].dual_value
    if lo.any():
        lam[lo] -= cons[-1].dual_value
    return "optimal", z.value, lam[n:], tol


def objective(H, c, z):
    return 0.5 * z @ H @ z + c @ z


def random_qps(rng, N, n_var, n_rows, *, diagonal=False):
    """A batch in daqp's form: shared ``H``, ``c``; general rows per state (half shared), some two-sided; simple bounds."""
    if diagonal:
        H = np.diag(rng.uniform(0.2, 5.0, size=n_var))
    else:
        L = rng.normal(size=(n_var, n_var))
        H = L @ L.T + 0.5 * np.eye(n_var)
    c = rng.normal(size=n_var) * 3
    A = rng.normal(size=(N, n_rows, n_var))
    A[:, : n_rows // 2] = A[0, : n_rows // 2]  # shared rows, as the input limits are
    bu = np.full((N, n_var + n_rows), INF)
    bl = np.full((N, n_var + n_rows), -INF)
    bu[:, n_var:] = rng.uniform(-1.0, 3.0, size=(N, n_rows))
    lower = rng.random(n_rows) < 0.3
    # two-sided rows with lower <= upper (daqp reports "optimal" for a row with lower > upper)
    bl[:, n_var:][:, lower] = bu[:, n_var:][:, lower] - rng.uniform(0.0, 4.0, size=(N, int(lower.sum())))
    bounded = rng.random(n_var) < 0.5
    bu[:, :n_var][:, bounded] = rng.uniform(0.0, 2.0)
    bl[:, :n_var][:, bounded] = -rng.uniform(0.0, 2.0)
    return H, c, A, bu, bl


def _degenerate(H, c, A, bu, bl, z) -> bool:
    """The optimum ``z`` is one the certificate may refuse: active rows dependent or ill-conditioned.

    The batch solver certifies only active sets whose rows each keep 1e-4 of their norm
    after projection on the others (``CONDITION_LIMIT``); in the scaled variables that
    means a condition number of about 1e4 and more.
    """
    n = H.shape[0]
    G = np.vstack([np.eye(n), A])
    act = (np.abs(G @ z - bu) < 1e-7 * (1 + np.abs(bu))) | (np.abs(G @ z - bl) < 1e-7 * (1 + np.abs(bl)))
    rows = G[act] @ np.linalg.inv(np.linalg.cholesky(H).T)  # scaled variables
    if rows.shape[0] == 0:
        return False
    if rows.shape[0] > n:
        return True
    rows = rows / np.linalg.norm(rows, axis=1, keepdims=True)
    sv = np.linalg.svd(rows, compute_uv=False)
    return sv.min() < 1e-3 * sv.max()


def one_sided(H, c, A, bu, bl):
    """The batch as :func:`solve_rows` takes it (state rows, then shared rows), via solve_qp_batch's own split."""
    Av, bv, Ac, bc, _ = batchqp._one_sided_rows(A, bu, bl)
    return H, c, Av, np.where(np.abs(bv) >= INF, np.inf, bv), Ac, bc


# ----------------------------------------------------------------- random QPs against daqp and CVXPY
@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_var=st.integers(1, 5), n_rows=st.integers(0, 8))
def test_solve_qp_batch_equals_daqp_on_random_qps(seed, n_var, n_rows):
    # non-diagonal H, general rows with upper and lower bounds, simple bounds; some infeasible
    rng = np.random.default_rng(seed)
    N = 40
    H, c, A, bu, bl = random_qps(rng, N, n_var, n_rows)
    sol = solve_qp_batch(H, c, A, bu, bl)
    assert isinstance(sol, BatchQPSolution)
    assert sol.z.shape == (N, n_var) and sol.multipliers.shape == (N, n_rows)
    for s in range(N):
        z, flag, lam = daqp_reference(H, c, A[s], bu[s], bl[s])
        if sol.ok[s]:
            # certified: it is the optimum, so daqp must have found it too
            assert flag == 1, (s, flag)
            assert np.abs(sol.z[s] - z).max() <= 1e-8 * max(1.0, np.abs(z).max())
            np.testing.assert_allclose(sol.multipliers[s], lam[n_var:], atol=1e-6 * max(1.0, np.abs(lam).max()))
        else:
            assert np.all(sol.z[s] == 0.0) and np.all(sol.multipliers[s] == 0.0)
            assert flag != 1 or _degenerate(H, c, A[s], bu[s], bl[s], z), (s, flag, z)


def assert_matches_cvxpy(H, c, A, bu, bl, sol, s):
    """State ``s`` of ``sol`` against CVXPY: the same optimum, or not certified where CVXPY finds none."""
    status, z, lam, tol = cvxpy_reference(H, c, A[s], bu[s], bl[s])
    if status in ("infeasible", "infeasible_inaccurate"):
        assert not sol.ok[s], s
        return
    if status != "optimal":
        return  # no reliable reference
    if not sol.ok[s]:
        assert _degenerate(H, c, A[s], bu[s], bl[s], z), (s, z)
        return
    # Clarabel (an interior point method) meets the objective to its tolerance (measured: within
    # 1 tol), z and the multipliers less closely (measured: up to ~1e4 tol); daqp agrees to 1e-13
    f, f_ref = objective(H, c, sol.z[s]), objective(H, c, z)
    assert abs(f - f_ref) <= 10 * tol * max(1.0, abs(f_ref)), (s, f, f_ref)
    assert np.abs(sol.z[s] - z).max() <= 1e5 * tol * max(1.0, np.abs(z).max()), (s, sol.z[s], z)
    lam_scale = max(1.0, float(np.abs(lam).max(initial=0.0)))
    if not np.allclose(sol.multipliers[s], lam, rtol=0.0, atol=1e5 * tol * lam_scale):
        # Clarabel's multipliers of weakly active rows (|lam| ~ 1e-5) can be further off than that (seed
        # 164 of the test below): then they must equal the exact active-set answer of daqp
        _, flag, exact = daqp_reference(H, c, A[s], bu[s], bl[s])
        assert flag == 1, (s, flag)
        np.testing.assert_allclose(sol.multipliers[s], exact[H.shape[0] :], atol=1e-6 * lam_scale)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_var=st.integers(1, 4), n_rows=st.integers(0, 6), diagonal=st.booleans())
def test_solve_qp_batch_equals_cvxpy_on_random_qps(seed, n_var, n_rows, diagonal):
    rng = np.random.default_rng(seed)
    H, c, A, bu, bl = random_qps(rng, 6, n_var, n_rows, diagonal=diagonal)
    sol = solve_qp_batch(H, c, A, bu, bl)
    for s in range(A.shape[0]):
        assert_matches_cvxpy(H, c, A, bu, bl, sol, s)


@pytest.mark.parametrize("seed", range(6))
def test_seeded_random_qps_against_daqp_and_cvxpy(seed):
    # feasible by construction (a strictly feasible point z_in), so every state must be certified
    rng = np.random.default_rng(1000 + seed)
    n_var, n_rows, N = 2 + seed % 3, 3 + seed, 30
    H, c, A, bu, bl = random_qps(rng, N, n_var, n_rows, diagonal=seed % 2 == 0)
    z_in = rng.uniform(-0.5, 0.5, size=(N, n_var))
    Az = np.einsum("sij,sj->si", A, z_in)
    bu[:, n_var:] = Az + rng.uniform(0.05, 2.0, size=(N, n_rows))
    lower = bl[:, n_var:] > -INF
    bl[:, n_var:] = np.where(lower, Az - rng.uniform(0.05, 2.0, size=(N, n_rows)), -INF)
    bounded = bu[0, :n_var] < INF
    bu[:, :n_var][:, bounded], bl[:, :n_var][:, bounded] = 1.0, -1.0
    sol = solve_qp_batch(H, c, A, bu, bl)
    assert sol.ok.all()
    for s in range(N):
        z, flag, lam = daqp_reference(H, c, A[s], bu[s], bl[s])
        assert flag == 1
        assert np.abs(sol.z[s] - z).max() <= 1e-9 * max(1.0, np.abs(z).max())
        np.testing.assert_allclose(sol.multipliers[s], lam[n_var:], atol=1e-8 * max(1.0, np.abs(lam).max()))
    for s in range(0, N, 5):
        assert_matches_cvxpy(H, c, A, bu, bl, sol, s)


def test_large_batches_learn_active_sets_and_still_agree():
    # N >= LEARN_BATCH: a sample's active sets are tried densely first, so few states need the search
    rng = np.random.default_rng(12)
    N = LEARN_BATCH + 300
    H, c, A, bu, bl = random_qps(rng, N, 3, 4, diagonal=True)
    # nearby states (as along closed loops): a few common active sets
    A[:] = A[0] + 0.05 * rng.normal(size=A.shape)
    bu[:, 3:] = bu[0, 3:] + 0.05 * rng.normal(size=(N, 4))
    bl[:, 3:] = np.where(bl[:, 3:] > -INF, np.minimum(bl[0, 3:], bu[:, 3:] - 0.1), -INF)
    args = one_sided(H, c, A, bu, bl)
    res = solve_rows(*args)
    assert res.ok.all()
    assert res.searched < N // 10  # the learned sets settled (nearly) every state
    sol = solve_qp_batch(H, c, A, bu, bl)
    np.testing.assert_array_equal(sol.z, res.z)
    # the same optima as the search alone (batches below LEARN_BATCH do not learn)
    for part in np.array_split(np.arange(N), 2):
        alone = solve_rows(args[0], args[1], args[2][..., part], args[3][:, part], args[4], args[5])
        assert alone.searched == part.size
        np.testing.assert_allclose(alone.z, res.z[part], rtol=1e-12, atol=1e-12)
    for s in range(0, N, 37):
        z, flag, _ = daqp_reference(H, c, A[s], bu[s], bl[s])
        assert flag == 1 and np.abs(res.z[s] - z).max() <= 1e-9 * max(1.0, np.abs(z).max())


# ----------------------------------------------------------------- closed forms
def spd(rng, n):
    L = rng.normal(size=(n, n))
    return L @ L.T + 0.5 * np.eye(n)


@pytest.mark.parametrize("n_var", [1, 3, 5])
def test_unconstrained_minimiser(n_var):
    rng = np.random.default_rng(n_var)
    H, c, N = spd(rng, n_var), rng.normal(size=n_var), 20
    z0 = np.linalg.solve(H, -c)
    # no rows at all
    sol = solve_qp_batch(H, c, np.zeros((N, 0, n_var)), np.full(n_var, INF), np.full(n_var, -INF))
    assert sol.ok.all() and sol.iterations == 0
    np.testing.assert_allclose(sol.z, np.broadcast_to(z0, (N, n_var)), rtol=1e-13, atol=1e-13)
    # rows that hold at z0, per state: inactive, multipliers 0, empty active sets
    A = rng.normal(size=(N, 4, n_var))
    b = np.einsum("sij,j->si", A, z0) + rng.uniform(0.1, 1.0, size=(N, 4))
    res = solve_rows(H, c, A.transpose(1, 2, 0), b.T, np.zeros((0, n_var)), np.zeros(0))
    assert res.ok.all() and res.searched == N
    np.testing.assert_allclose(res.z, np.broadcast_to(z0, (N, n_var)), rtol=1e-13, atol=1e-13)
    assert np.all(res.active == -1) and np.all(res.lam == 0.0)


@pytest.mark.parametrize("n_var", [1, 2, 4])
def test_one_active_row(n_var):
    # z = z0 - H^-1 g (g'z0 - b) / (g'H^-1 g), multiplier (g'z0 - b) / (g'H^-1 g)
    rng = np.random.default_rng(10 + n_var)
    H, c, N = spd(rng, n_var), rng.normal(size=n_var), 50
    z0 = np.linalg.solve(H, -c)
    g = rng.normal(size=(N, n_var))
    viol = rng.uniform(0.1, 3.0, size=N)
    b = g @ z0 - viol
    Hg = np.linalg.solve(H, g.T).T  # H^-1 g per state
    mult = viol / np.einsum("si,si->s", g, Hg)
    expect = z0 - Hg * mult[:, None]
    # a second row, far from binding, shared by all states
    A = np.concatenate([g[:, None, :], np.broadcast_to(np.ones(n_var), (N, 1, n_var))], axis=1)
    bu = np.concatenate([np.full((N, n_var), INF), b[:, None], np.full((N, 1), 1e3)], axis=1)
    sol = solve_qp_batch(H, c, A, bu, np.full(n_var + 2, -INF))
    assert sol.ok.all()
    assert np.abs(sol.z - expect).max() <= 1e-12 * max(1.0, np.abs(expect).max())
    np.testing.assert_allclose(sol.multipliers[:, 0], mult, rtol=1e-12)
    assert np.all(sol.multipliers[:, 1] == 0.0)
    # a lower bound row instead: the same optimum, the multiplier negative (daqp's sign)
    bl = np.concatenate([np.full((N, n_var), -INF), -b[:, None], np.full((N, 1), -INF)], axis=1)
    sol = solve_qp_batch(H, c, -A, np.full(n_var + 2, INF), bl)
    assert sol.ok.all()
    assert np.abs(sol.z - expect).max() <= 1e-12 * max(1.0, np.abs(expect).max())
    np.testing.assert_allclose(sol.multipliers[:, 0], -mult, rtol=1e-12)


def test_active_simple_bounds_hold_exactly():
    # diagonal H: the minimiser clipped to the box, the clipped coordinates exactly on their bounds
    rng = np.random.default_rng(4)
    N, n = 30, 3
    hd = rng.uniform(0.5, 2.0, size=n)
    c = rng.normal(size=n) * 4
    lo, hi = np.array([-1.0, -0.3, -2.0]), np.array([0.7, 0.3, 1.0])
    A = rng.normal(size=(N, 1, n))
    bu = np.concatenate([np.broadcast_to(hi, (N, n)), np.full((N, 1), 1e3)], axis=1)
    bl = np.concatenate([np.broadcast_to(lo, (N, n)), np.full((N, 1), -INF)], axis=1)
    sol = solve_qp_batch(np.diag(hd), c, A, bu, bl)
    assert sol.ok.all()
    expect = np.clip(-c / hd, lo, hi)
    on = (expect == lo) | (expect == hi)
    assert on.any()
    np.testing.assert_array_equal(sol.z[:, on], np.broadcast_to(expect[on], (N, int(on.sum()))))
    np.testing.assert_allclose(sol.z, np.broadcast_to(expect, (N, n)), rtol=1e-14, atol=1e-14)


def test_more_active_rows_than_variables():
    # three rows through the optimum in 2-D: a degenerate vertex, still certified (with two of them)
    H, c = np.eye(2), -np.array([2.0, 2.0])
    A = np.array([[[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]])
    bu = np.array([[INF, INF, 1.0, 1.0, 2.0]])
    sol = solve_qp_batch(H, c, A, bu, np.full(5, -INF))
    assert sol.ok.all()
    np.testing.assert_allclose(sol.z[0], [1.0, 1.0], rtol=1e-14)
    assert (np.count_nonzero(sol.multipliers[0]) <= 2) and np.all(sol.multipliers[0] >= 0.0)
    # any valid multipliers: H z + c + A' lam = 0
    np.testing.assert_allclose(H @ sol.z[0] + c + A[0].T @ sol.multipliers[0], 0.0, atol=1e-14)


# ----------------------------------------------------------------- not certified
def test_infeasible_qps_are_not_certified():
    H, c = np.eye(2), np.array([0.3, -0.2])
    # x1 <= -1 and x1 >= 1
    A = np.array([[[1.0, 0.0], [1.0, 0.0]]])
    sol = solve_qp_batch(H, c, A, np.array([INF, INF, -1.0, INF]), np.array([-INF, -INF, -INF, 1.0]))
    assert not sol.ok.any() and np.all(sol.z == 0.0) and np.all(sol.multipliers == 0.0)
    # a two-sided row with lower > upper (daqp calls this optimal)
    A = np.array([[[1.0, 1.0]]])
    sol = solve_qp_batch(H, c, A, np.array([INF, INF, 1.0]), np.array([-INF, -INF, 2.0]))
    assert not sol.ok.any()
    # an empty triangle: x1 >= 1, x2 >= 1, x1 + x2 <= 1 (simple bounds and a general row)
    A = np.array([[[1.0, 1.0]]])
    bu, bl = np.array([INF, INF, 1.0]), np.array([1.0, 1.0, -INF])
    sol = solve_qp_batch(H, c, A, bu, bl)
    assert not sol.ok.any()
    assert daqp_reference(H, c, A[0], bu, bl)[1] != 1


def test_infeasible_and_feasible_states_in_one_batch():
    # x1 + x2 <= b_s with x >= 0.5: infeasible for b_s < 1
    rng = np.random.default_rng(2)
    N = 60
    H, c = spd(rng, 2), rng.normal(size=2)
    b = rng.uniform(-1.0, 3.0, size=N)
    A = np.repeat(np.array([[[1.0, 1.0]]]), N, axis=0)
    bu = np.concatenate([np.full((N, 2), INF), b[:, None]], axis=1)
    bl = np.array([0.5, 0.5, -INF])
    sol = solve_qp_batch(H, c, A, bu, bl)
    np.testing.assert_array_equal(sol.ok, b >= 1.0 + 1e-12)
    for s in np.flatnonzero(sol.ok):
        z, flag, _ = daqp_reference(H, c, A[s], bu[s], bl)
        assert flag == 1 and np.abs(sol.z[s] - z).max() <= 1e-9 * max(1.0, np.abs(z).max())
    assert np.all(sol.z[~sol.ok] == 0.0)


@pytest.mark.parametrize(("eps", "certified"), [(1e-2, True), (1e-3, True), (3e-5, False), (1e-5, False)])
def test_nearly_parallel_active_rows(eps, certified):
    # min 1/2 |z - (0, R)|^2 s.t. (+-eps, 1) z <= 0: the apex 0, both rows active, multipliers R/2 each;
    # the second row keeps ~2 eps of its norm after projection on the first (CONDITION_LIMIT = 1e-4)
    R = 1e3
    H, c = np.eye(2), -np.array([0.0, R])
    A = np.array([[[eps, 1.0], [-eps, 1.0]]])
    sol = solve_qp_batch(H, c, A, np.array([INF, INF, 0.0, 0.0]), np.full(4, -INF))
    assert bool(sol.ok[0]) is certified
    if certified:
        np.testing.assert_allclose(sol.z[0], 0.0, atol=1e-12 * R)
        np.testing.assert_allclose(sol.multipliers[0], [R / 2, R / 2], rtol=1e-10)
    else:
        assert 2 * eps < CONDITION_LIMIT and np.all(sol.z[0] == 0.0)


@pytest.mark.parametrize(("h", "certified"), [(0.5, True), (1e-2, True), (1e-5, False)])
def test_slack_column_with_a_tiny_coefficient(h, certified):
    # the controller's case: row v - h delta <= -2 with |v| <= 1 needs the slack, delta = 1 / h;
    # the active rows (the row and v >= -1) are ill-conditioned when h is small
    w = 10.0
    H, c = np.diag([1.0, w]), np.array([0.0, w])
    A = np.array([[[1.0, -h]]])
    bu, bl = np.array([1.0, INF, -2.0]), np.array([-1.0, 0.0, -INF])
    sol = solve_qp_batch(H, c, A, bu, bl)
    assert bool(sol.ok[0]) is certified
    if certified:
        np.testing.assert_allclose(sol.z[0], [-1.0, 1.0 / h], rtol=1e-12)
        z, flag, lam = daqp_reference(H, c, A[0], bu, bl)
        assert flag == 1
        np.testing.assert_allclose(sol.z[0], z, rtol=1e-10)
        np.testing.assert_allclose(sol.multipliers[0], lam[2:], rtol=1e-8)


def test_duplicated_row_is_degenerate_but_certified():
    # the same row twice: the multipliers are not unique, the optimum is, and it is certified
    H, c = np.eye(2), -np.array([1.0, 2.0])
    A = np.array([[[0.0, 1.0], [0.0, 1.0]]])
    sol = solve_qp_batch(H, c, A, np.array([INF, INF, 1.0, 1.0]), np.full(4, -INF))
    assert sol.ok[0]
    np.testing.assert_allclose(sol.z[0], [1.0, 1.0], rtol=1e-14)
    assert sol.multipliers[0].sum() == pytest.approx(1.0, rel=1e-14)


def test_step_cap_leaves_states_uncertified():
    # two rows to add (not simple bounds, which the start already clips to): z* = (1/3, 1/3)
    H, c = np.eye(2), -np.array([2.0, 2.0])
    A = np.array([[[1.0, 2.0], [2.0, 1.0]]])
    bu, bl = np.array([INF, INF, 1.0, 1.0]), np.full(4, -INF)
    # (the step that finds every row holding is the next iteration's: 3 iterations for 2 steps)
    assert not solve_qp_batch(H, c, A, bu, bl, max_iter=2).ok.any()
    sol = solve_qp_batch(H, c, A, bu, bl, max_iter=3)
    assert sol.ok.all() and sol.iterations == 2
    np.testing.assert_allclose(sol.z[0], [1 / 3, 1 / 3], rtol=1e-14)
    np.testing.assert_allclose(sol.multipliers[0], [5 / 9, 5 / 9], rtol=1e-14)


# ----------------------------------------------------------------- the certificate
def certified_batch(seed, N=40, n_var=3, n_rows=5):
    rng = np.random.default_rng(seed)
    H, c, A, bu, bl = random_qps(rng, N, n_var, n_rows, diagonal=seed % 2 == 0)
    args = one_sided(H, c, A, bu, bl)
    res = solve_rows(*args)
    shared = prepare_structure(args[0], args[1], args[4], args[5], args[2].shape[0])
    return args, res, batchqp.scale_rows(shared, args[2], args[3])


@pytest.mark.parametrize("seed", range(4))
def test_certificate_rejects_a_wrong_active_set(seed):
    args, res, P = certified_batch(seed)
    tried = 0
    for s in np.flatnonzero(res.ok):
        one = P.rows.take(np.array([s]))
        W = res.active[:, s : s + 1].copy()
        good, z, _ = batchqp._certify(P.shared, W, one)
        assert good.all()
        np.testing.assert_allclose(z[:, 0], res.z[s], rtol=1e-14, atol=1e-14)  # 1 column: other BLAS rounding
        on = np.flatnonzero(W[:, 0] >= 0)
        if not on.size:
            continue
        # drop an active row (its multiplier is positive: a primal violation)
        for k in on:
            if res.lam[k, s] > 1e-6:
                Wd = W.copy()
                Wd[k, 0] = -1
                assert not batchqp._certify(P.shared, Wd, one)[0].any()
                tried += 1
        # add a row that does not hold with equality at the optimum
        free = np.flatnonzero(W[:, 0] < 0)
        for r in range(P.shared.q):
            if free.size == 0 or r in W[:, 0]:
                continue
            g, b = batchqp.rows_of(P.shared, np.array([r]), one.G, one.b)
            slack = b[0] - g[:, 0] @ (np.linalg.cholesky(args[0]).T @ res.z[s])
            if np.isfinite(slack) and slack > 1e-6 * (1 + abs(b[0])):
                Wa = W.copy()
                Wa[free[0], 0] = r
                assert not batchqp._certify(P.shared, Wa, one)[0].any()
                tried += 1
    assert tried > 0


@pytest.mark.parametrize("seed", range(3))
def test_only_optima_pass_among_all_active_sets(seed):
    # every subset of at most n_var rows offered as a candidate, in a shuffled order:
    # the certificate must keep only optima, whatever the order
    args, plain, P = certified_batch(seed, N=60, n_var=2, n_rows=3)
    q = P.shared.q
    subsets = [s for size in range(P.shared.nv + 1) for s in combinations(range(q), size)]
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(subsets))
    res = solve_rows(*args, candidates=tuple(subsets[i] for i in order))
    assert res.ok[plain.ok].all()
    np.testing.assert_allclose(res.z[plain.ok], plain.z[plain.ok], rtol=1e-10, atol=1e-10)
    H, c, A, bu, bl = random_qps(np.random.default_rng(seed), 60, 2, 3, diagonal=seed % 2 == 0)
    reference = [daqp_reference(H, c, A[s], bu[s], bl[s]) for s in range(60)]
    passed = 0
    for rows in subsets:
        good, z, _, _ = batchqp._certify_fixed(P.shared, rows, P.rows)
        for s in np.flatnonzero(good):  # certified: the optimum
            z_ref, flag, _ = reference[s]
            assert flag == 1 and np.abs(z[:, s] - z_ref).max() <= 1e-8 * max(1.0, np.abs(z_ref).max())
        passed += int(good.sum())
    assert passed >= int(plain.ok.sum())


def test_invalid_candidates_are_ignored():
    args, plain, P = certified_batch(7, N=20)
    q = P.shared.q
    res = solve_rows(*args, candidates=((0, 0), (q,), (-1,), tuple(range(P.shared.nv + 1))))
    np.testing.assert_array_equal(res.ok, plain.ok)
    np.testing.assert_array_equal(res.z, plain.z)
    assert res.searched == 20


def test_prepared_structure_gives_the_same_answers():
    args, plain, P = certified_batch(8)
    res = solve_rows(*args, shared=P.shared)
    for field in ("z", "active", "lam", "ok"):
        np.testing.assert_array_equal(getattr(res, field), getattr(plain, field))


def test_active_sets_counts_and_thresholds():
    # 100 states: {0, 2} 60 times, {1} 30, {} 9, {3} once (under 2 %: left out)
    W = np.full((2, 100), -1, dtype=np.intp)
    W[:, :60] = [[2], [0]]
    W[0, 60:90] = 1
    W[1, 99] = 3
    ok = np.ones(100, dtype=bool)
    assert active_sets(W, ok) == ((0, 2), (1,), ())
    assert active_sets(W, ok, limit=1) == ((0, 2),)
    ok[:60] = False
    assert active_sets(W, ok) == ((1,), (), (3,))
    assert active_sets(W, np.zeros(100, dtype=bool)) == ()


def test_solve_qp_batch_checks_its_input():
    A = np.zeros((2, 1, 2))
    with pytest.raises(ValueError, match="positive definite"):
        solve_qp_batch(np.diag([1.0, 0.0]), np.zeros(2), A, np.full(3, INF), np.full(3, -INF))
    with pytest.raises(ValueError, match="shape"):
        solve_qp_batch(np.eye(2), np.zeros(2), np.zeros((1, 2)), np.full(3, INF), np.full(3, -INF))
    with pytest.raises(ValueError, match="symmetric"):
        solve_qp_batch(np.array([[1.0, 0.5], [0.0, 1.0]]), np.zeros(2), A, np.full(3, INF), np.full(3, -INF))
    with pytest.raises(ValueError, match="cost"):
        solve_qp_batch(np.eye(2), np.zeros(3), A, np.full(3, INF), np.full(3, -INF))
    sol = solve_qp_batch(np.eye(2), np.zeros(2), np.zeros((0, 1, 2)), np.full(3, INF), np.full(3, -INF))
    assert sol.z.shape == (0, 2) and sol.ok.shape == (0,)
