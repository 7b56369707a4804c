"""The scenario-2 CBF-CLF filter in stlqp and in cbfpy (JAX), timed side by side on the same states.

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

cbfpy needs JAX; this script sets cbfpy's recommended CPU settings unless they are set.
Details, the install commands and the measured figures: ``benchmarks/README.md``.
Run: ``python benchmarks/bench_peers.py [--states-per-start N]``.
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
    from cbfpy import CLFCBF, CLFCBFConfig  # noqa: E402
except ImportError as exc:  # pragma: no cover - depends on the environment
    print(
        f"bench_peers: cbfpy is not importable ({exc}); install it with `pip install cbfpy` "
        "(pulls JAX, ~600 MB), e.g. in a separate venv with `pip install -e .` for stlqp; "
        "see benchmarks/README.md. Skipping."
    )
    sys.exit(0)

import daqp  # noqa: E402

from bench_step import cvxpy_problem, time_call  # noqa: E402  (same folder: one copy of both)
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states-per-start", type=int, default=50, help="states per start, 8 starts (default 50)")
    parser.add_argument("--cvxpy-states", type=int, default=60, help="states also solved with CVXPY (slow)")
    args = parser.parse_args()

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


if __name__ == "__main__":
    main()
