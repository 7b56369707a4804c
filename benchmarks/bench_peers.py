"""stlqp against cbfpy (JAX) on the same states: the scenario-2 CBF-CLF filter and a double integrator.

Problem: phase ``[5, 15)`` of scenario 2 (``build_schedule("F[5,15] S2 & G[5,15] S1", ...)``,
sound formulation, ``mu = 5``, tight gains): single integrator, box ``u in [-7, 7]^2``,
keep ``S1`` (tightened by 0.025) as a CBF with gain 1, reach ``S2`` (tightened by 0.05) by
``t = 15`` as a prescribed-time CLF with ``a1 = a2 = 0.785`` (``T = 10``). The cbfpy version
(``cbfpy.CLFCBFConfig``, ``h >= 0`` safe) uses the same functions and rates; the inputs still
differ where cbfpy's additive CLF slack, its elastic QP and its interior-point tolerance
differ from stlqp's exact penalty and exact active-set solve, and the script reports by how
much (cbfpy's defaults and two diagnostic settings; it does not tune cbfpy to agree).

Timed per state, in this one process, interleaved, best of 3 calls per state, median over
states (the sampling instants of stlqp closed loops from the paper's eight starts, inside
``[5, 15)``): ``Controller.step``; ``daqp.solve`` on the matrices ``step`` assembled; cbfpy's
jitted ``CLFCBF.controller`` called with a NumPy state (first call, trace and compilation,
reported apart); and, if CVXPY is installed, stlqp's QP as a parametrised CVXPY problem.

Relative degree 2 (``--problem di``): the double integrator of ``bench_step.py`` (box
``|a_i| <= 2``, keep the outside of ``OBSTACLE`` as a high-order CBF row, reach ``GOAL`` as a
PT-CLF row on its predicted set) against cbfpy's relative-degree-2 CBF (``h_2``, with
``alpha_2`` = stlqp's ``lam1`` and ``alpha`` = its ``lam2``; ``_DoubleIntegratorModel``): the
full problem as a ``CLFCBF`` (the CLF is stlqp's predicted set with stlqp's rates), and the
keep-only filter (stlqp with the keep row alone, cbfpy's ``CBF.safety_filter`` with nominal
input 0: the same QP), on 400 states of stlqp closed loops from ``DI_STARTS``.

cbfpy needs JAX; this script sets cbfpy's recommended CPU settings unless they are set.
Details, the install commands and the measured figures: ``benchmarks/README.md``.
Run: ``python benchmarks/bench_peers.py [--problem scenario2|di|both] [--states-per-start N]``.
Only ratios measured in one run are meaningful (shared, noisy machine).
"""

from __future__ import annotations

import os

# cbfpy's recommended CPU configuration (cbfpy/__init__.py, check_env_vars); must precede the imports
os.environ.setdefault("JAX_ENABLE_X64", "1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
if "--xla_cpu_multi_thread_eigen=false" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false").strip()

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

try:
    import jax  # noqa: E402
    import jax.numpy as jnp  # noqa: E402
    from cbfpy import CBF, CLFCBF, CBFConfig, CLFCBFConfig  # noqa: E402
except ImportError as exc:  # pragma: no cover - depends on the environment
    print(
        f"bench_peers: cbfpy is not importable ({exc}); install it with `pip install cbfpy` "
        "(pulls JAX, ~600 MB), e.g. in a separate venv with `pip install -e .` for stlqp; "
        "see benchmarks/README.md. Skipping."
    )
    sys.exit(0)

import daqp  # noqa: E402

from bench_step import (  # noqa: E402  (same folder: one copy of each)
    DI_DEADLINE,
    DI_U_MAX,
    GOAL,
    OBSTACLE,
    cvxpy_problem,
    di_controller,
    time_call,
)
from stlqp.control.controller import Controller, ControllerOptions  # noqa: E402
from stlqp.control.qp import InputPolytope  # noqa: E402
from stlqp.logic.schedule import build_schedule  # noqa: E402
from stlqp.models.dynamics import single_integrator  # noqa: E402
from stlqp.paper import SCENARIO2_STARTS  # noqa: E402
from stlqp.sets.smooth import Ball  # noqa: E402
from stlqp.sim.simulate import simulate  # noqa: E402

FORMULA = "F[5,15] S2 & G[5,15] S1"
U_MAX = 7.0
DT = 1e-3


def stlqp_controller() -> tuple[Controller, int]:
    """Scenario 2 as ``stlqp.paper.scenario2`` builds it (sound); the index of the phase [5, 15)."""
    sets = {"S1": Ball([10.0, 5.0], 10.0), "S2": Ball([10.0, 0.0], 5.0)}
    options = ControllerOptions(mu=5.0, gains="tight", formulation="sound")
    schedule = build_schedule(FORMULA, sets, options, margin=0.05, check=False, initial_states=SCENARIO2_STARTS)
    controller = Controller(
        single_integrator(2), schedule.phases, InputPolytope.box([-U_MAX, -U_MAX], [U_MAX, U_MAX]), options
    )
    k = next(i for i, p in enumerate(controller.phases) if p.start == 5.0 and p.end == 15.0)
    return controller, k


def cbfpy_controller(controller: Controller, k: int, **settings) -> CLFCBF:
    """The same phase written as a cbfpy CLF-CBF (module docstring)."""
    phase = controller.phases[k]
    keep, reach = phase.keep[0].region, phase.reach[0].target  # both Balls (tightened)
    gains = controller.plan(k).gains[0]
    lam = controller.options.cbf_gain

    class Scenario2Phase(CLFCBFConfig):
        def __init__(self):
            self.c1, self.r1 = jnp.asarray(keep.center), float(keep.radius)
            self.c2, self.r2 = jnp.asarray(reach.center), float(reach.radius)
            super().__init__(n=2, m=2, u_min=[-U_MAX, -U_MAX], u_max=[U_MAX, U_MAX], **settings)

        def f(self, z):
            return jnp.zeros(2)

        def g(self, z):
            return jnp.eye(2)

        def h_1(self, z):  # cbfpy: h >= 0 is safe
            return jnp.array([self.r1 - jnp.linalg.norm(z - self.c1)])

        def alpha(self, h):
            return lam * h

        def V_1(self, z, z_des):  # the distance-like h of the target, as stlqp uses it
            return jnp.array([jnp.linalg.norm(z - self.c2) - self.r2])

        def gamma(self, v):  # stlqp's PT-CLF rate outside, CBF rate lam * V inside
            vp = jnp.maximum(v, 0.0)
            return jnp.where(v > 0.0, gains.a1 * vp**gains.gamma1 + gains.a2 * vp**gains.gamma2, lam * v)

    return CLFCBF.from_config(Scenario2Phase())


def closed_loop_states(controller: Controller, per_start: int) -> np.ndarray:
    """States at the sampling instants in [5, 15) of stlqp runs from the eight starts, ``per_start`` each."""
    system = single_integrator(2)
    out = []
    for x0 in SCENARIO2_STARTS:
        traj = simulate(controller, system, x0, 15.0, DT)
        substeps = (traj.t.size - 1) // traj.control_times.size
        xk = traj.x[:-1:substeps]
        window = np.flatnonzero((traj.control_times >= 5.0) & (traj.control_times < 15.0))
        out.append(xk[window[np.linspace(0, window.size - 1, per_start).astype(int)]])
    return np.concatenate(out)


def scenario2(args: argparse.Namespace) -> None:
    """The scenario-2 comparison (module docstring)."""
    controller, k = stlqp_controller()
    t = controller.phases[k].start  # every state on the phase [5, 15) QP (its gains do not depend on t)
    states = closed_loop_states(controller, args.states_per_start)

    variants = {  # name -> (description, CLFCBFConfig settings)
        "cbfpy 1": ("cbfpy defaults: solver_tol 1e-3, penalties CLF 1e2 / CBF 1e4 / box 1e5", {}),
        "cbfpy 2": ("diagnostic: solver_tol 1e-8, default penalties", {"solver_tol": 1e-8}),
        "cbfpy 3": (
            "diagnostic: solver_tol 1e-8, penalties CLF 1e6 / CBF 1e8 / box 1e9",
            {
                "solver_tol": 1e-8,
                "clf_relaxation_penalty": 1e6,
                "cbf_relaxation_penalty": 1e8,
                "control_relaxation_penalty": 1e9,
            },
        ),
    }
    peers, setup_s, compile_s = {}, {}, {}
    z_des = np.zeros(2)
    for name, (_, settings) in variants.items():
        start = time.perf_counter()
        peers[name] = cbfpy_controller(controller, k, **settings)
        setup_s[name] = time.perf_counter() - start
        start = time.perf_counter()
        np.asarray(peers[name].controller(states[0], z_des))  # trace + compile + first run
        compile_s[name] = time.perf_counter() - start
        for x in states[:5]:  # warm-up
            np.asarray(peers[name].controller(x, z_des))

    try:
        import cvxpy

        prob, zc, A_par, b_par = cvxpy_problem(controller, k)
    except ImportError:
        cvxpy = None

    times = {"stlqp": [], "raw daqp": [], "cvxpy": [], **{name: [] for name in variants}}
    u_stlqp, status, reach_mult = [], [], []
    u_peer = {name: [] for name in variants}
    for j, x in enumerate(states):
        times["stlqp"].append(time_call(lambda: controller.step(t, x)))
        u, info = controller.step(t, x)
        u_stlqp.append(u.copy())
        status.append(info.status)
        reach_mult.append(float(info.multipliers[-1]))
        _, layout, A, bupper = controller.assemble(t, x)
        A, bupper = A.copy(), bupper.copy()
        H, cost, blower, sense = layout.H, layout.cost, layout.blower, layout.sense
        settings = dict(layout.settings)  # the same solver settings as the step uses
        times["raw daqp"].append(time_call(lambda: daqp.solve(H, cost, A, bupper, blower, sense, **settings)))
        for name, peer in peers.items():
            times[name].append(time_call(lambda: np.asarray(peer.controller(x, z_des))))
            u_peer[name].append(np.asarray(peer.controller(x, z_des)))
        if cvxpy is not None and j < args.cvxpy_states:
            A_par.value = A
            b_par.value = bupper[layout.n_var :]
            times["cvxpy"].append(time_call(lambda: prob.solve(), repeats=1))
            assert np.abs(zc.value[:2] - u).max() < 1e-4 * max(1.0, np.abs(u).max()), (zc.value[:2], u)
    med = {key: statistics.median(v) * 1e6 for key, v in times.items() if v}
    u_stlqp = np.array(u_stlqp)
    status = np.array(status)

    from importlib.metadata import version

    print(
        f"scenario 2, phase [5, 15): keep S1 (CBF), reach S2 (PT-CLF), box |u_i| <= {U_MAX:g}, "
        f"single integrator; {len(states)} states from stlqp closed loops (8 starts, dt = {DT:g})"
    )
    print(
        f"cbfpy {version('cbfpy')}, jax {jax.__version__} (x64 {jax.config.read('jax_enable_x64')}, "
        f"{jax.devices()[0].platform}), daqp {version('daqp')}, "
        f"cvxpy {cvxpy.__version__ if cvxpy else 'not installed'}"
    )
    for name, (desc, _) in variants.items():
        print(
            f"  {name}: {desc}; setup {setup_s[name]:.2f} s, first call (trace + XLA compile) "
            f"{compile_s[name]:.2f} s (excluded below)"
        )
    print()
    print(f"{'controller evaluation per state (median of best-of-3)':<58} {'median':>9} {'/ stlqp':>8}")
    print(f"{'stlqp Controller.step':<58} {med['stlqp']:>7.1f}us {1.0:>8.2f}")
    print(
        f"{'raw daqp.solve of the same QP (assembly excluded)':<58} {med['raw daqp']:>7.1f}us "
        f"{med['raw daqp'] / med['stlqp']:>8.2f}"
    )
    for name in variants:
        print(
            f"{name + ' jitted controller (NumPy in, NumPy out)':<58} {med[name]:>7.1f}us "
            f"{med[name] / med['stlqp']:>8.1f}"
        )
    if "cvxpy" in med:
        print(
            f"{'cvxpy (DPP, default solver), first ' + str(len(times['cvxpy'])) + ' states':<58} "
            f"{med['cvxpy']:>7.0f}us {med['cvxpy'] / med['stlqp']:>8.0f}"
        )
    print(
        f"ratios: cbfpy (defaults) / stlqp step = {med['cbfpy 1'] / med['stlqp']:.1f}, "
        f"stlqp step / raw daqp = {med['stlqp'] / med['raw daqp']:.2f}"
        + (f", cvxpy / stlqp step = {med['cvxpy'] / med['stlqp']:.0f}" if "cvxpy" in med else "")
    )

    print()
    moving = np.abs(u_stlqp).max(axis=1) > 1e-3
    groups = {
        "all states": np.ones(len(states), bool),
        "stlqp relaxed (slack > 0)": status == "relaxed",
        "stlqp unrelaxed, moving (|u|_inf > 1e-3)": (status != "relaxed") & moving,
        "stlqp at rest on the target boundary": (status != "relaxed") & ~moving,
    }
    print("agreement: max |u_stlqp - u_cbfpy|_inf over the group (median in brackets); |u_i| <= 7")
    print(f"{'group':<44} {'n':>4} " + " ".join(f"{name:>20}" for name in variants))
    for gname, mask in groups.items():
        cells = []
        for name in variants:
            d = np.abs(np.array(u_peer[name]) - u_stlqp).max(axis=1)[mask]
            cells.append(f"{d.max():.2e} ({np.median(d):.1e})" if d.size else "-")
        print(f"{gname:<44} {int(mask.sum()):>4} " + " ".join(f"{c:>20}" for c in cells))
    gains = controller.plan(k).gains[0]
    lam = controller.options.cbf_gain
    rows = [controller.rows(k, x) for x in states]

    def violations(u: np.ndarray) -> tuple[float, float]:
        """Largest violation of the keep row (all states) and of the unrelaxed reach row (states where it is feasible)."""
        keep, reach = [], [0.0]
        for (h, lf, lg), ui, st in zip(rows, u, status):
            keep.append(lf[0] + lg[0] @ ui + lam * h[0])
            hr = h[1]
            rate = gains.a1 * hr**gains.gamma1 + gains.a2 * hr**gains.gamma2 if hr > 0 else lam * hr
            if st != "relaxed":  # where the unrelaxed CLF row is feasible (stlqp needed no slack)
                reach.append(lf[1] + lg[1] @ ui + rate)
        return max(0.0, max(keep)), max(0.0, max(reach))

    for name, u in (("stlqp", u_stlqp), *((name, np.array(u_peer[name])) for name in variants)):
        over = float(np.abs(u).max()) - U_MAX
        keep_v, reach_v = violations(u)
        print(
            f"  {name:<7}: largest |u_i| {np.abs(u).max():.6f}"
            + (f" (box exceeded by {over:.1e})" if over > 1e-9 else "")
            + f"; largest violation of the CBF (keep) row {keep_v:.1e}, of the unrelaxed CLF row where it "
            f"is feasible {reach_v:.2e}"
        )
    d = np.abs(np.array(u_peer["cbfpy 1"]) - u_stlqp).max(axis=1)
    j = int(np.argmax(d))
    print(
        f"largest difference (cbfpy 1): x = {np.round(states[j], 3).tolist()}, u_stlqp = "
        f"{np.round(u_stlqp[j], 3).tolist()} (reach-row multiplier {reach_mult[j]:.1f}, no slack), "
        f"u_cbfpy = {np.round(u_peer['cbfpy 1'][j], 3).tolist()}"
    )
    print("why they differ (same h, V and rates):")
    print(
        "  (1) cbfpy's CLF slack is additive, LfV + LgV u <= -gamma(V) + delta, and costs p delta^2 / 2 "
        "(p = 100): wherever the CLF row is active, cbfpy trades some of it for a smaller |u|. stlqp's reach "
        "slack costs w (delta + delta^2 / 2), w = 1000, an exact penalty: delta = 0 while the row is feasible "
        "with multiplier < w. At the state above the box saturates u_y and meeting the CLF row costs stlqp "
        "a large u_x; cbfpy pays with slack instead (its CLF is not enforced there)."
    )
    print(
        "  (2) qpax is an interior-point method stopped at solver_tol (1e-3 by default): at rest on the "
        "target boundary stlqp's active-set input is exactly 0, cbfpy's is of order 1e-2."
    )
    print("  (3) cbfpy's CBF and box rows are l1-soft (elastic QP); their violations are listed above.")
    print(
        "  cbfpy 2 removes (2); cbfpy 3 also makes the slack nearly prohibitive, which leaves the "
        "interior-point residual. Neither is cbfpy's default and neither is tuned to match."
    )


# ------------------------------------------------------------------ relative degree 2: the double integrator
#: Starts of the double-integrator closed loops (px, py, vx, vy): at rest and moving, each in the high-order safe set.
DI_STARTS = (
    (0.0, 0.0, 0.0, 0.0),
    (1.0, 0.0, 0.0, 0.0),
    (0.0, 1.0, 0.0, 0.0),
    (0.0, 0.0, 0.5, 0.5),
    (0.5, 0.0, 0.0, 1.0),
    (0.0, 0.5, 1.0, 0.0),
    (3.0, 0.0, -0.5, 0.5),
    (0.0, 3.0, 0.5, -0.5),
)
DI_DT = 1e-2
DI_T_FINAL = 8.0


class _DoubleIntegratorModel:
    """cbfpy's side of the double integrator: dynamics, the obstacle's barrier and the class-K gains.

    cbfpy's barriers are safe where ``>= 0``; stlqp's ``h_s = r - |p - c|`` is safe where ``<= 0``, so
    ``h_2 = -h_s = |p - c| - r``. cbfpy turns a relative-degree-2 barrier into
    ``psi = dh_2/dt + alpha_2(h_2)`` (``CBF.h``) and writes ``dpsi/dt >= -alpha(psi)``: ``alpha_2`` is the
    inner gain (stlqp's ``lam1``), ``alpha`` the outer one (stlqp's ``lam2 = cbf_gain``). With linear
    gains ``psi = -psi1`` and the row is stlqp's ``L_f psi1 + L_g psi1 u + lam2 psi1 <= 0``.
    """

    lam1: float
    lam2: float

    def f(self, z):
        return jnp.array([z[2], z[3], 0.0, 0.0])

    def g(self, z):
        return jnp.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])

    def h_2(self, z):
        return jnp.array([jnp.linalg.norm(z[:2] - jnp.asarray(OBSTACLE.center)) - float(OBSTACLE.radius)])

    def alpha_2(self, h_2):
        return self.lam1 * h_2

    def alpha(self, h):
        return self.lam2 * h


def di_cbfpy(controller: Controller, keep_only: bool, **settings):
    """The double integrator in cbfpy: the keep-only filter (``CBF``, nominal input 0) or, with the reach row,
    a ``CLFCBF`` whose CLF is stlqp's predicted set ``V = |p + tau v - c| - r + m`` with stlqp's rates."""
    opt = controller.options
    bounds = {"u_min": [-DI_U_MAX, -DI_U_MAX], "u_max": [DI_U_MAX, DI_U_MAX]}
    if keep_only:

        class DoubleIntegratorKeep(_DoubleIntegratorModel, CBFConfig):
            def __init__(self):
                self.lam1, self.lam2 = opt.first_gain, opt.cbf_gain
                super().__init__(n=4, m=2, **bounds, **settings)

        return CBF.from_config(DoubleIntegratorKeep())
    plan = controller.plan(0)
    predicted, gains = plan.sets[-1], plan.gains[0]  # the PredictedSet of GOAL and its PT-CLF gains

    class DoubleIntegratorKeepReach(_DoubleIntegratorModel, CLFCBFConfig):
        def __init__(self):
            self.lam1, self.lam2 = opt.first_gain, opt.cbf_gain
            self.tau, self.margin = float(predicted.horizon), float(predicted.margin)  # not self.m (cbfpy: m inputs)
            super().__init__(n=4, m=2, **bounds, **settings)

        def V_1(self, z, z_des):
            y = z[:2] + self.tau * z[2:]  # the state predicted tau ahead
            return jnp.array([jnp.linalg.norm(y - jnp.asarray(GOAL.center)) - float(GOAL.radius) + self.margin])

        def gamma(self, v):  # stlqp's PT-CLF rate outside, CBF rate lam2 * V inside
            vp = jnp.maximum(v, 0.0)
            return jnp.where(v > 0.0, gains.a1 * vp**gains.gamma1 + gains.a2 * vp**gains.gamma2, self.lam2 * v)

    return CLFCBF.from_config(DoubleIntegratorKeepReach())


def di_rows(controller: Controller, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Independent NumPy rows at ``states``: the high-order CBF row ``(a, b)`` with ``a u <= b`` and the PT-CLF row
    on the predicted set ``(V, L_f V, L_g V)`` (unrelaxed).

    ``h = r - |d|``, ``d = p - c``: ``L_f h = -d.v/|d|``, ``L_f^2 h = -(|v|^2 - (d.v/|d|)^2)/|d|``,
    ``L_g L_f h = -d/|d|``; row ``L_f^2 h + L_g L_f h u + (lam1 + lam2) L_f h + lam1 lam2 h <= 0``.
    """
    lam1, lam2 = controller.options.first_gain, controller.options.cbf_gain
    p, v = states[:, :2], states[:, 2:]
    d = p - OBSTACLE.center
    nd = np.linalg.norm(d, axis=1)
    h = OBSTACLE.radius - nd
    lf = -(d * v).sum(1) / nd
    lf2 = -((v * v).sum(1) - (lf * lf)) / nd
    a = -d / nd[:, None]
    b = -(lf2 + (lam1 + lam2) * lf + lam1 * lam2 * h)
    predicted = controller.plan(0).sets[-1]
    y = p + predicted.horizon * v - GOAL.center
    ny = np.linalg.norm(y, axis=1)
    V = ny - GOAL.radius + predicted.margin
    lfv = (y * v).sum(1) / ny
    lgv = predicted.horizon * y / ny[:, None]
    return np.column_stack([a, b]), V, lfv, lgv


def di_states(controller: Controller, per_start: int) -> np.ndarray:
    """States at the sampling instants of stlqp closed loops from ``DI_STARTS``, ``per_start`` from each."""
    out = []
    for x0 in DI_STARTS:
        traj = simulate(controller, controller.system, x0, DI_T_FINAL, DI_DT)
        substeps = (traj.t.size - 1) // traj.control_times.size
        xk = traj.x[:-1:substeps]
        out.append(xk[np.linspace(0, xk.shape[0] - 1, per_start).astype(int)])
    return np.concatenate(out)


DI_VARIANTS = {  # name -> (keep only, description, cbfpy settings)
    "cbfpy keep": (True, "CBF filter, nominal 0, defaults: solver_tol 1e-3, penalties CBF 1e3 / box 1e5", {}),
    "cbfpy keep tol": (True, "CBF filter, nominal 0, diagnostic: solver_tol 1e-8", {"solver_tol": 1e-8}),
    "cbfpy full": (False, "CLF-CBF, defaults: solver_tol 1e-3, penalties CLF 1e2 / CBF 1e4 / box 1e5", {}),
    "cbfpy full stiff": (
        False,
        "CLF-CBF, diagnostic: solver_tol 1e-8, penalties CLF 1e6 / CBF 1e8 / box 1e9",
        {
            "solver_tol": 1e-8,
            "clf_relaxation_penalty": 1e6,
            "cbf_relaxation_penalty": 1e8,
            "control_relaxation_penalty": 1e9,
        },
    ),
}


def di_peers(full: Controller, states: np.ndarray) -> tuple[dict, dict, dict]:
    """The jitted cbfpy calls of ``DI_VARIANTS`` as ``name -> fn(x)``, compiled; setup and first-call seconds."""
    calls, setup_s, compile_s = {}, {}, {}
    for name, (keep_only, _, settings) in DI_VARIANTS.items():
        start = time.perf_counter()
        peer = di_cbfpy(full, keep_only, **settings)
        setup_s[name] = time.perf_counter() - start
        # safety_filter(x, u_des = 0); controller(x, z_des) (z_des unused: V_1 is the predicted set)
        second = np.zeros(2) if keep_only else np.zeros(4)
        fn = peer.safety_filter if keep_only else peer.controller
        calls[name] = lambda x, fn=fn, second=second: np.asarray(fn(x, second))
        start = time.perf_counter()
        calls[name](states[0])  # trace + compile + first run
        compile_s[name] = time.perf_counter() - start
        for x in states[:5]:  # warm-up
            calls[name](x)
    return calls, setup_s, compile_s


def di_timing(controllers: dict[str, Controller], calls: dict, states: np.ndarray) -> tuple[dict, dict]:
    """Interleaved, per state: each stlqp step, raw daqp on its QP, each cbfpy call (best of 3).

    Returns the medians (us) and, per controller, the inputs (and stlqp's statuses and multipliers).
    """
    times: dict[str, list[float]] = {}
    out: dict[str, list] = {}
    for x in states:
        for key, ctrl in controllers.items():
            times.setdefault(f"stlqp {key}", []).append(time_call(lambda: ctrl.step(0.0, x)))
            u, info = ctrl.step(0.0, x)
            out.setdefault(f"stlqp {key}", []).append(u.copy())
            out.setdefault(f"status {key}", []).append(info.status)
            out.setdefault(f"multipliers {key}", []).append(info.multipliers.copy())
            _, layout, A, bupper = ctrl.assemble(0.0, x)
            A, bupper = A.copy(), bupper.copy()
            H, cost, blower, sense = layout.H, layout.cost, layout.blower, layout.sense
            settings = dict(layout.settings)  # the same solver settings as the step uses
            raw = time_call(lambda: daqp.solve(H, cost, A, bupper, blower, sense, **settings))
            times.setdefault(f"raw daqp {key}", []).append(raw)
        for name, call in calls.items():
            times.setdefault(name, []).append(time_call(lambda: call(x)))
            out.setdefault(name, []).append(call(x))
    med = {key: statistics.median(v) * 1e6 for key, v in times.items()}
    return med, {key: np.array(v) for key, v in out.items()}


def agreement_table(groups: dict[str, np.ndarray], names: tuple[str, ...], ref: np.ndarray, res: dict) -> None:
    """``max |u_stlqp - u_cbfpy|_inf (median)`` per group of states, one column per cbfpy variant."""
    print(f"{'group':<44} {'n':>4} " + " ".join(f"{name:>20}" for name in names))
    for gname, mask in groups.items():
        cells = []
        for name in names:
            d = np.abs(res[name] - ref).max(axis=1)[mask]
            cells.append(f"{d.max():.2e} ({np.median(d):.1e})" if d.size else "-")
        print(f"{gname:<44} {int(mask.sum()):>4} " + " ".join(f"{c:>20}" for c in cells))


def double_integrator(args: argparse.Namespace) -> None:
    """stlqp's high-order rows against cbfpy's relative-degree-2 CBF on the double integrator (module docstring)."""
    full, keep = di_controller(), di_controller(keep_only=True)
    opt = full.options
    states = di_states(full, args.di_states_per_start)
    calls, setup_s, compile_s = di_peers(full, states)
    med, res = di_timing({"full": full, "keep": keep}, calls, states)

    predicted = full.plan(0).sets[-1]
    print()
    print(
        f"double integrator (px, py, vx, vy), box |a_i| <= {DI_U_MAX:g}: keep the outside of the disc "
        f"|p - {OBSTACLE.center.tolist()}| >= {OBSTACLE.radius:g} (high-order CBF, lam1 = {opt.first_gain:g}, "
        f"lam2 = {opt.cbf_gain:g}), reach |p - {GOAL.center.tolist()}| <= {GOAL.radius:g} by t = {DI_DEADLINE:g} "
        f"(PT-CLF on the set predicted {predicted.horizon:g} s ahead, margin {predicted.margin:.3g}); "
        f"{len(states)} states from stlqp closed loops ({len(DI_STARTS)} starts, dt = {DI_DT:g}, [0, {DI_T_FINAL:g}))"
    )
    print(
        "cbfpy: h_2 = |p - c| - r (= -h of stlqp), alpha_2(h) = lam1 h (inner: psi = dh_2/dt + alpha_2(h_2)), "
        "alpha(psi) = lam2 psi (outer); CLF V_1 = stlqp's predicted-set h with stlqp's rates"
    )
    for name, (_, desc, _) in DI_VARIANTS.items():
        print(
            f"  {name}: {desc}; setup {setup_s[name]:.2f} s, first call (trace + XLA compile) "
            f"{compile_s[name]:.2f} s (excluded below)"
        )
    print()
    print(f"{'controller evaluation per state (median of best-of-3)':<58} {'median':>9} {'/ stlqp':>8}")
    for label, key, ref in (
        ("stlqp Controller.step, keep + reach", "stlqp full", "stlqp full"),
        ("raw daqp.solve of the same QP", "raw daqp full", "stlqp full"),
        ("cbfpy CLFCBF.controller (jitted), defaults", "cbfpy full", "stlqp full"),
        ("cbfpy CLFCBF.controller, tol 1e-8, stiff penalties", "cbfpy full stiff", "stlqp full"),
        ("stlqp Controller.step, keep only", "stlqp keep", "stlqp keep"),
        ("raw daqp.solve of the same QP", "raw daqp keep", "stlqp keep"),
        ("cbfpy CBF.safety_filter (jitted), u_des = 0, defaults", "cbfpy keep", "stlqp keep"),
        ("cbfpy CBF.safety_filter, tol 1e-8", "cbfpy keep tol", "stlqp keep"),
    ):
        print(f"{label:<58} {med[key]:>7.1f}us {med[key] / med[ref]:>8.2f}")
    print(
        f"ratios: cbfpy CLF-CBF / stlqp step = {med['cbfpy full'] / med['stlqp full']:.1f}, "
        f"cbfpy CBF filter / stlqp keep-only step = {med['cbfpy keep'] / med['stlqp keep']:.1f}, "
        f"stlqp step / raw daqp = {med['stlqp full'] / med['raw daqp full']:.2f} (full), "
        f"{med['stlqp keep'] / med['raw daqp keep']:.2f} (keep only)"
    )
    print()
    di_agreement(full, keep, states, res)


def di_agreement(full: Controller, keep: Controller, states: np.ndarray, res: dict) -> None:
    """stlqp's rows against NumPy's, and the inputs of stlqp and cbfpy compared (``double_integrator``)."""
    opt = full.options
    hocbf, V, lfv, lgv = di_rows(full, states)
    row_err = 0.0
    for ctrl in (full, keep):
        for x, (a0, a1, b) in zip(states, hocbf):
            _, layout, A, bupper = ctrl.assemble(0.0, x)
            row_err = max(row_err, abs(A[0, 0] - a0), abs(A[0, 1] - a1), abs(bupper[layout.n_var] - b))
    print(f"stlqp's high-order CBF row against the NumPy formula (di_rows): largest difference {row_err:.1e}")
    g = full.plan(0).gains[0]
    vp = np.maximum(V, 0.0)
    rate = np.where(V > 0, g.a1 * vp**g.gamma1 + g.a2 * vp**g.gamma2, opt.cbf_gain * V)

    def keep_residual(u: np.ndarray) -> np.ndarray:
        """``a u - b`` of the high-order CBF row (> 0: violated)."""
        return hocbf[:, 0] * u[:, 0] + hocbf[:, 1] * u[:, 1] - hocbf[:, 2]

    def reach_residual(u: np.ndarray) -> np.ndarray:
        """``L_f V + L_g V u + rate(V)`` of the unrelaxed PT-CLF row on the predicted set (> 0: violated)."""
        return lfv + (lgv * u).sum(1) + rate

    u_keep = res["stlqp keep"]
    active = np.abs(u_keep).max(axis=1) > 1e-9  # the keep-only QP has its minimum 0 unless the row is active
    print(
        "agreement, keep only (the same QP on both sides: min |u|^2, the high-order CBF row, the box): "
        "max |u_stlqp - u_cbfpy|_inf (median)"
    )
    names = ("cbfpy keep", "cbfpy keep tol")
    groups = {
        "all states": np.ones(len(states), bool),
        "high-order CBF row active (stlqp u != 0)": active,
        "row inactive (stlqp u = 0)": ~active,
    }
    agreement_table(groups, names, u_keep, res)
    for name, u in (("stlqp", u_keep), *((name, res[name]) for name in names)):
        print(
            f"  {name:<15}: largest |u_i| {np.abs(u).max():.6f}; largest violation of the high-order CBF row "
            f"{max(0.0, keep_residual(u).max()):.1e}"
        )
    print(f"  stlqp keep-only statuses: {dict(zip(*np.unique(res['status keep'], return_counts=True)))}")

    print()
    print("agreement, keep + reach (stlqp's PT-CLF row with exact-penalty slack; cbfpy's CLF with additive slack)")
    u_full, status, mult = res["stlqp full"], res["status full"], res["multipliers full"]
    relaxed = status == "relaxed"
    keep_active = mult[:, 0] > 0.0
    names = ("cbfpy full", "cbfpy full stiff")
    groups = {
        "all states": np.ones(len(states), bool),
        "stlqp relaxed (slack > 0)": relaxed,
        "stlqp unrelaxed, keep row active": ~relaxed & keep_active,
        "stlqp unrelaxed, keep row inactive": ~relaxed & ~keep_active,
    }
    agreement_table(groups, names, u_full, res)
    for name, u in (("stlqp", u_full), *((name, res[name]) for name in names)):
        print(
            f"  {name:<17}: largest |u_i| {np.abs(u).max():.6f}; largest violation of the high-order CBF row "
            f"{max(0.0, keep_residual(u).max()):.1e}, of the unrelaxed PT-CLF row where stlqp needed no slack "
            f"{max(0.0, reach_residual(u)[~relaxed].max(initial=0.0)):.2e}"
        )
    print(f"  stlqp statuses: {dict(zip(*np.unique(status, return_counts=True)))}")
    if relaxed.any():
        for name in names:
            gap = np.abs(reach_residual(res[name]) - reach_residual(u_full))[relaxed]
            print(
                f"  where stlqp relaxed, the PT-CLF row is violated by up to {reach_residual(u_full)[relaxed].max():.2f} "
                f"(stlqp); {name}'s violation differs from stlqp's by at most {gap.max():.1e}"
            )
    for name in names:
        j = int(np.argmax(np.abs(res[name] - u_full).max(axis=1)))
        print(
            f"largest difference ({name}): x = {np.round(states[j], 3).tolist()} (stlqp {status[j]}, reach-row "
            f"multiplier {mult[j, -1]:.0f}), u_stlqp = {np.round(u_full[j], 3).tolist()}, "
            f"u_cbfpy = {np.round(res[name][j], 3).tolist()}; PT-CLF row violated by "
            f"{reach_residual(u_full)[j]:.4f} (stlqp), {reach_residual(res[name])[j]:.4f} (cbfpy)"
        )
    print("why they differ:")
    print(
        "  keep only: the two QPs are the same (with linear gains cbfpy's psi = -psi1, and lam1, lam2 enter the "
        "row only as lam1 + lam2 and lam1 lam2); what is left is qpax's interior-point tolerance (1e-3 by "
        "default; tol 1e-8 removes it) and cbfpy's l1-soft rows (never needed here)."
    )
    print(
        "  keep + reach: as in scenario 2, cbfpy's CLF slack is additive (LfV + LgV u <= -gamma(V) + delta, "
        "cost p delta^2 / 2, p = 100) and softens the CLF row wherever it is active; stlqp's slack multiplies "
        "[h]+ and costs w (delta + delta^2 / 2), w = 1000 (exact penalty: no slack while the row is feasible "
        "with multiplier < w): on the unrelaxed states cbfpy 'full stiff' agrees with stlqp."
    )
    print(
        "  where stlqp relaxes (the obstacle between the state and the goal: the high-order CBF row is active), "
        "the keep row and the reach row have nearly opposite normals, so the reach row's violation hardly changes with "
        "u along the keep row: both violate it by nearly the same amount, and the price of a unit of "
        "violation decides how much input to spend (stlqp: the reach row's multiplier w (1 + delta) / V, "
        "about 1000 there; cbfpy: p delta', 100 delta' by default, 1e6 delta' when stiff)."
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", choices=("scenario2", "di", "both"), default="both", help="default both")
    parser.add_argument("--states-per-start", type=int, default=50, help="scenario 2: per start, 8 starts (50)")
    parser.add_argument("--cvxpy-states", type=int, default=60, help="scenario 2: states also solved with CVXPY")
    parser.add_argument(
        "--di-states-per-start", type=int, default=50, help="double integrator: per start, 8 starts (50)"
    )
    args = parser.parse_args()
    if args.problem in ("scenario2", "both"):
        scenario2(args)
    if args.problem in ("di", "both"):
        double_integrator(args)


if __name__ == "__main__":
    main()
