"""Straight-line float code for one phase's QP rows: the controller's hot path.

Problem solved
--------------
At every control instant the controller evaluates ``h`` and ``dh/dx`` of
every task's set, the Lie derivatives ``L_f h = dh/dx f(x)`` and
``L_g h = dh/dx g(x)`` (paper, Section II-A), and writes the CBF and PT-CLF
rows into the QP (``Controller.assemble_generic``). Written as loops over
sets, parts and coordinates in Python, that costs 3-10 us per step on the
problems here, one to two times the daqp solve itself (measured:
``benchmarks/bench_step.py``). This module writes, once per phase, one Python
function with the loops unrolled and the sets' constants inlined, and
compiles it; it computes the same formulas as the sets'
``value_and_gradient_list`` and as ``Controller.assemble_generic``, in
nearly the same order (``tests/test_rowcode.py`` compares them on random
sets, states and models).

What goes into the generated source
-----------------------------------
Only numbers written with ``repr`` of finite floats (which reads back to the
same float) and integer indices, and names fixed in this module. No text from
a spec file (labels, expressions) reaches the source: sets of kinds this
module does not know (expression sets, a user's own ``Set`` subclasses) and
models given as functions are called through their own
``value_and_gradient_list`` / ``fg_list`` / ``f`` and ``g``, held as objects
in the function's namespace.

The generated function
----------------------
``assemble(x, xa, A, b) -> bool`` with ``x`` the state as a list of floats,
``xa`` the same state as an array (for models given as NumPy functions),
``A`` the phase's row buffer (written as ``A[row, column]``, so a copy of the
controller writes its own buffer) and ``b`` its upper bounds. It writes the task rows and returns ``True``, or returns ``False``
without a guarantee about the buffers when a value, gradient or Lie
derivative is not finite, so the caller can rerun the generic path for its
precise error.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from stlqp.models.dynamics import ControlAffine
from stlqp.control.fixedtime import FixedTimeGains
from stlqp.control.qp import QPLayout
from stlqp.sets.smooth import Ball, Ellipse, Halfspace
from stlqp.sets.base import Complement, Tightened
from stlqp.sets.base import Set
from stlqp.sets.smoothing import SoftL1Ball, SoftMax, SoftMaxAffine

__all__ = ["compile_assemble"]

#: The generated function: ``(x list, x array, flat A, bupper) -> rows were finite``.
AssembleFn = Callable[[list, np.ndarray, np.ndarray, np.ndarray], bool]


def _num(value: float) -> str:
    """A finite float as source text that reads back exactly (parenthesised for signs)."""
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"cannot inline the non-finite constant {value}")
    return f"({value!r})"


class _Emitter:
    """Collects the lines of the generated function and the objects it calls."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.namespace: dict[str, object] = {
            "sqrt": math.sqrt,
            "hypot": math.hypot,
            "exp": math.exp,
            "log": math.log,
            "log1p": math.log1p,
            "tanh": math.tanh,
            "isfinite": math.isfinite,
        }
        self._count = 0

    def let(self, expr: str, prefix: str = "t") -> str:
        """Assign ``expr`` to a fresh local and return its name."""
        self._count += 1
        name = f"{prefix}{self._count}"
        self.lines.append(f"    {name} = {expr}")
        return name

    def line(self, text: str) -> None:
        self.lines.append(f"    {text}")

    def obj(self, value: object, prefix: str) -> str:
        """Make ``value`` callable from the generated code under a fresh name."""
        self._count += 1
        name = f"_{prefix}{self._count}"
        self.namespace[name] = value
        return name


#: Longest ``a + b + ...`` chain written as such; longer sums are ``sum((a, b, ...))``.
#: CPython compiles a chain as nested nodes and runs out of recursion depth at a
#: few thousand terms (a polytope of 3,000 facets, hundreds of keep sets).
_CHAIN_TERMS = 64


def _sum(terms: Sequence[str]) -> str:
    if not terms:
        return "0.0"
    if len(terms) <= _CHAIN_TERMS:
        return " + ".join(terms)
    return f"sum(({', '.join(terms)},))"


def _max(names: Sequence[str]) -> str:
    return names[0] if len(names) == 1 else f"max({', '.join(names)})"


def _emit_set(em: _Emitter, s: Set, x: Sequence[str]) -> tuple[str, list[str]]:
    """Code for ``h(x)`` and ``dh/dx(x)`` of ``s``: names (or literals) of the value and gradient.

    Each branch is the formula of the class's ``value_and_gradient_list``
    (see there for its derivation); exact class checks, so a subclass with
    its own formula goes through its own method.
    """
    kind = type(s)
    n = len(x)
    if kind is Ball:  # h = |x - c| - r (sets.Ball)
        d = [em.let(f"{x[i]} - {_num(c)}", "d") for i, c in enumerate(s.center.tolist())]
        norm = em.let(f"hypot({', '.join(d)})", "n")  # no underflow of tiny distances
        inv = em.let(f"1.0 / {norm} if {norm} > 0.0 else 0.0", "i")
        return em.let(f"{norm} - {_num(s.radius)}", "h"), [em.let(f"{di} * {inv}", "g") for di in d]
    if kind is Ellipse:  # h = a_min (|(x - c)/a| - 1) (sets.Ellipse)
        d = [em.let(f"{x[i]} - {_num(c)}", "d") for i, c in enumerate(s.center.tolist())]
        w = [em.let(f"{di} * {_num(v)}", "w") for di, v in zip(d, (1.0 / s.semi_axes**2).tolist())]
        q = em.let(f"sqrt({_sum([f'{di} * {wi}' for di, wi in zip(d, w)])})", "q")
        scale = float(s.semi_axes.min())
        c = em.let(f"{_num(scale)} / {q} if {q} > 0.0 else 0.0", "i")
        return em.let(f"{_num(scale)} * ({q} - 1.0)", "h"), [em.let(f"{wi} * {c}", "g") for wi in w]
    if kind is Halfspace:  # h = a.x - b with |a| = 1 (sets.Halfspace)
        a = s.normal.tolist()
        value = em.let(f"{_sum([f'{_num(ai)} * {x[i]}' for i, ai in enumerate(a)])} - {_num(s.offset)}", "h")
        return value, [_num(ai) for ai in a]
    if kind is Complement:  # h = -h_inner
        value, grad = _emit_set(em, s.inner, x)
        return em.let(f"-{value}", "h"), [em.let(f"-{g}", "g") for g in grad]
    if kind is Tightened:  # h = h_base + margin
        value, grad = _emit_set(em, s.base, x)
        return em.let(f"{value} + {_num(s.margin)}", "h"), grad
    if kind is SoftMaxAffine:  # LSE_k(a_j.x - b_j) - shift (smoothing.SoftMaxAffine)
        rows = s.normals.tolist()
        z = [
            em.let(f"{_sum([f'{_num(aj)} * {x[i]}' for i, aj in enumerate(a)])} - {_num(bj)}", "z")
            for a, bj in zip(rows, s.offsets.tolist())
        ]
        return _emit_lse(em, z, [[_num(aj) for aj in a] for a in rows], s.k, s.shift, n)
    if kind is SoftL1Ball:  # (1/k) sum log(2 cosh(k z_i)) - r/sqrt(n) - shift (smoothing.SoftL1Ball)
        root_n = math.sqrt(n)
        t = [em.let(f"{_num(s.k)} * ({x[i]} - {_num(c)}) / {_num(root_n)}", "z")
             for i, c in enumerate(s.center.tolist())]
        a = [em.let(f"abs({ti})", "a") for ti in t]
        total = _sum([f"{ai} + log1p(exp(-2.0 * {ai}))" for ai in a])
        value = em.let(f"({total}) / {_num(s.k)} - {_num(s.radius / root_n)} - {_num(s.shift)}", "h")
        return value, [em.let(f"tanh({ti}) / {_num(root_n)}", "g") for ti in t]
    if kind is SoftMax:  # LSE_k(h_j) - shift of smooth parts (smoothing.SoftMax)
        pairs = [_emit_set(em, part, x) for part in s.parts]
        return _emit_lse(em, [v for v, _ in pairs], [g for _, g in pairs], s.k, s.shift, n)
    # any other set: its own plain-float method
    fn = em.obj(s.value_and_gradient_list, "set")
    result = em.let(f"{fn}(x)", "r")
    grad = em.let(f"{result}[1]", "r")
    return em.let(f"{result}[0]", "h"), [em.let(f"{grad}[{i}]", "g") for i in range(n)]


def _emit_lse(
    em: _Emitter, values: list[str], grads: list[list[str]], k: float, shift: float, n: int
) -> tuple[str, list[str]]:
    """``(1/k) log sum_j exp(k v_j) - shift`` and ``sum_j w_j grad_j`` (maximum subtracted first)."""
    top = em.let(_max(values), "m")
    weights = [em.let(f"exp({_num(k)} * ({v} - {top}))", "e") for v in values]
    total = em.let(_sum(weights), "s")
    value = em.let(f"{top} + log({total}) / {_num(k)} - {_num(shift)}", "h")
    grad = [em.let(f"({_sum([f'{w} * {g[i]}' for w, g in zip(weights, grads)])}) / {total}", "g")
            for i in range(n)]
    return value, grad


def _emit_model(em: _Emitter, system: ControlAffine, identity_input: bool, drift_free: bool):
    """Code for ``f(x)`` and ``g(x)``: ``(f, g)`` as lists of names or literals.

    ``None`` for ``f`` when the model is drift-free (``L_f h = 0``), ``None``
    for ``g`` when it is the identity (``L_g h = dh/dx``).
    """
    n, m = system.state_dim, system.input_dim
    xs = [f"x{i}" for i in range(n)]
    if system.linear is not None:  # f = A x, g = B: inlined, exact zeros skipped
        A, B = (M.tolist() for M in system.linear)
        f = None
        if not drift_free:
            f = [em.let(_sum([f"{_num(a)} * {xs[j]}" for j, a in enumerate(row) if a != 0.0]), "f") for row in A]
        g = None if identity_input else [[_num(v) for v in row] for row in B]
        return f, g
    if system.fg_list is not None:
        fg = em.obj(system.fg_list, "fg")
        fg_value = em.let(f"{fg}(x)", "fg")
        f_list, g_list = em.let(f"{fg_value}[0]", "fl"), em.let(f"{fg_value}[1]", "gl")
    else:  # functions of the array state (ControlAffine.drift and input_matrix convert to float arrays)
        f_list = em.let(f"{em.obj(system.drift, 'f')}(xa).tolist()", "fl")
        g_list = em.let(f"{em.obj(system.input_matrix, 'g')}(xa).tolist()", "gl")
    f = [em.let(f"{f_list}[{i}]", "f") for i in range(n)]
    g = [[em.let(f"{g_list}[{i}][{c}]", "g") for c in range(m)] for i in range(n)]
    return f, g


def compile_assemble(
    sets: Sequence[Set],
    system: ControlAffine,
    layout: QPLayout,
    gains: Sequence[FixedTimeGains],
    cbf_gain: float,
    identity_input: bool,
    drift_free: bool,
) -> AssembleFn | None:
    """The phase's compiled ``assemble`` function (module docstring); its text is ``fn.source``.

    ``None`` when the source is too large for Python's compiler; the
    controller then uses its generic loops for that phase.

    Parameters
    ----------
    sets : sequence of Set
        The task sets, keep rows then reach rows (``_PhasePlan.sets``).
    system : ControlAffine
    layout : QPLayout
        The phase's QP layout (row and column positions).
    gains : sequence of FixedTimeGains
        One per reach row.
    cbf_gain : float
        ``lam`` of the sound formulation's CBF rows.
    identity_input, drift_free : bool
        The model is ``x' = B u`` with ``B = I`` / has ``f = 0``.
    """
    n = system.state_dim
    m = system.input_dim
    em = _Emitter()
    xs = [f"x{i}" for i in range(n)]
    em.line(f"{', '.join(xs)}, = x")
    values, grads = [], []
    for s in sets:
        value, grad = _emit_set(em, s, xs)
        values.append(value)
        grads.append(grad)
    f, g = _emit_model(em, system, identity_input, drift_free)
    # L_f h = dh/dx f and L_g h = dh/dx g (paper, Sec. II-A)
    lf = [None if f is None else em.let(_sum([f"{gr[i]} * {f[i]}" for i in range(n)]), "lf") for gr in grads]
    if g is None:
        lg = [list(gr) for gr in grads]
    else:
        lg = [[em.let(_sum([f"{gr[i]} * {g[i][c]}" for i in range(n) if g[i][c] != "(0.0)"]), "lg")
               for c in range(m)] for gr in grads]
    checked = values + [v for v in lf if v is not None] + [v for gr in grads for v in gr] + [v for row in lg for v in row]
    em.line(f"if not isfinite({_sum(checked)}):")
    em.line("    return False")
    nv = layout.n_var
    p = layout.n_keep

    def minus_lf(i: int) -> str:
        return "-0.0" if lf[i] is None else f"-{lf[i]}"

    for i in range(len(sets)):
        for c in range(m):
            em.line(f"A[{i}, {c}] = {lg[i][c]}")
    lam = _num(cbf_gain)
    if layout.formulation == "sound":
        for i in range(p):  # keep row (CBF, fixed gain): Lf h + Lg h v <= -lam h
            em.line(f"b[{nv + i}] = {minus_lf(i)} - {lam} * {values[i]}")
        slack = layout.slack_columns.tolist()
        for j, gj in enumerate(gains):
            i = p + j
            h = values[i]
            # PT-CLF (paper eq. (conv const)) with slack delta [h]+ (Garg et al. 2022);
            # inside the target the CBF condition keeps it invariant
            em.line(f"if {h} > 0.0:")
            em.line(f"    b[{nv + i}] = {minus_lf(i)} - {_num(gj.a1)} * {h} ** {_num(gj.gamma1)}"
                    f" - {_num(gj.a2)} * {h} ** {_num(gj.gamma2)}")
            if slack:
                em.line(f"    A[{i}, {slack[j]}] = -{h}")
            em.line("else:")
            em.line(f"    b[{nv + i}] = {minus_lf(i)} - {lam} * {h}")
            if slack:
                em.line(f"    A[{i}, {slack[j]}] = 0.0")
    else:  # paper QP u P2: Lg v + lam_k h_k <= -Lf ; Lg v + a1 [h]+^g1 + a2 [h]+^g2 <= -Lf
        for i in range(p):
            em.line(f"A[{i}, {int(layout.lam_columns[i])}] = {values[i]}")
            em.line(f"b[{nv + i}] = {minus_lf(i)}")
        for j, gj in enumerate(gains):
            i = p + j
            hp = em.let(f"{values[i]} if {values[i]} > 0.0 else 0.0", "hp")
            c1, c2 = (int(c) for c in layout.gain_columns[j])
            em.line(f"A[{i}, {c1}] = {hp} ** {_num(gj.gamma1)}")
            em.line(f"A[{i}, {c2}] = {hp} ** {_num(gj.gamma2)}")
            em.line(f"b[{nv + i}] = {minus_lf(i)}")
    em.line("return True")
    source = "def assemble(x, xa, A, b):\n" + "\n".join(em.lines) + "\n"
    namespace = em.namespace
    try:
        code = compile(source, "<stlqp.control.rowcode: phase rows>", "exec")
    except (RecursionError, MemoryError, SyntaxError):  # a phase too large to compile
        return None
    exec(code, namespace)  # noqa: S102 - source built from numbers and fixed names only (module docstring)
    fn = namespace["assemble"]
    fn.source = source  # type: ignore[attr-defined]  # for inspection and tests
    return fn  # type: ignore[return-value]
