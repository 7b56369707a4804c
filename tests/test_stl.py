"""Tests of stlqp.logic.stl: formula tree, parser, and robustness semantics.

Three independent checks of the semantics:

* hand-computed values for every operator, including open/closed interval
  ends, windows cut by the end of the signal, and empty windows;
* a direct, loop-by-loop implementation of the definitions (Donze and Maler
  2010) on random formulas and random, also non-uniform, sample times;
* rtamt's discrete-time offline monitor (an independent implementation) on
  random formulas and signals with unit sample period.
"""

from __future__ import annotations

import math
import types

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stlqp.logic.stl import (
    RESERVED_WORDS,
    Always,
    And,
    Eventually,
    Formula,
    Interval,
    Literal,
    Not,
    Or,
    Predicate,
    STLSyntaxError,
    Until,
    conjuncts,
    parse,
    robustness,
    robustness_signal,
    robustness_signals,
)
from stlqp.logic.stl_semantics import _sparse_table, _table_query, _windowed

A, B, C = Predicate("a"), Predicate("b"), Predicate("c")

# --------------------------------------------------------------------------
# (a) hand-computed examples
# --------------------------------------------------------------------------

T5 = np.arange(5.0)
S5 = {
    "a": np.array([1.0, -2.0, 3.0, 0.5, 4.0]),
    "b": np.array([-1.0, -1.0, 2.0, -3.0, 5.0]),
    "c": np.array([0.0, 7.0, -7.0, 1.0, 2.0]),
}
INF = math.inf

HAND = [
    ("a", [1, -2, 3, 0.5, 4]),
    ("!a", [-1, 2, -3, -0.5, -4]),
    ("a & b", [-1, -2, 2, -3, 4]),
    ("a | b", [1, -1, 3, 0.5, 5]),
    ("a & b & c", [-1, -2, -7, -3, 2]),
    ("a | b | c", [1, 7, 3, 1, 5]),
    ("true", [INF] * 5),
    ("false", [-INF] * 5),
    ("a & true", [1, -2, 3, 0.5, 4]),
    ("a | false", [1, -2, 3, 0.5, 4]),
    # G/F with closed ends: window [k+1, k+3], cut at the last sample (k=4: empty)
    ("G[1,3] a", [-2, 0.5, 0.5, 4, INF]),
    ("F[1,3] a", [3, 4, 4, 4, -INF]),
    ("F[0,2] a", [3, 3, 4, 4, 4]),
    ("G[0,0] a", [1, -2, 3, 0.5, 4]),
    # open ends: (1,3) contains only the sample k+2
    ("G(1,3) a", [3, 0.5, 4, INF, INF]),
    ("F(1,3] a", [3, 4, 4, -INF, -INF]),
    ("F[1,3) a", [3, 3, 4, 4, -INF]),
    ("G(0,1] a", [-2, 3, 0.5, 4, INF]),
    # unbounded
    ("G[0,inf) a", [-2, -2, 0.5, 0.5, 4]),
    ("F[0,inf) a", [4, 4, 4, 4, 4]),
    ("G[2,inf) a", [0.5, 0.5, 4, INF, INF]),
    ("F(2,inf) b", [5, 5, -INF, -INF, -INF]),
    # window entirely after the signal
    ("G[5,6] a", [INF] * 5),
    ("F[5,6] a", [-INF] * 5),
    # until, left operand required on the closed interval [t, t']:
    # k=0, t' in {1,2}: min(b1, a0, a1) = -2, min(b2, a0..a2) = -2
    # k=2, t' in {3,4}: min(b3, a2, a3) = -3, min(b4, a2..a4) = 0.5
    ("a U[1,2] b", [-2, -2, 0.5, 0.5, -INF]),
    # k=0: t'=0 gives min(b0, a0) = -1
    ("a U[0,inf) b", [-1, -2, 2, 0.5, 4]),
    ("a U[0,0] b", [-1, -2, 2, -3, 4]),
    # (0,2): only t' = t+1: min(b_{k+1}, a_k, a_{k+1})
    ("a U(0,2) b", [-2, -2, -3, 0.5, -INF]),
    ("c U[1,1] a", [-2, -7, -7, 1, -INF]),
    # nesting
    ("G[0,1] F[0,1] a", [1, 3, 3, 4, 4]),
    ("F[0,1] G[0,1] a", [-2, 0.5, 0.5, 4, 4]),
    ("!G[0,2] a", [2, 2, -0.5, -0.5, -4]),
    ("(a | c) U[0,2] (b & c)", [-1, -1, 1, 1, 2]),
]


@pytest.mark.parametrize(("text", "expected"), HAND)
def test_hand_computed(text: str, expected: list[float]) -> None:
    got = robustness_signal(parse(text), T5, S5)
    np.testing.assert_array_equal(got, np.array(expected, dtype=float))
    assert robustness(parse(text), T5, S5) == expected[0]
    assert robustness(parse(text), T5, S5, t=2.0) == expected[2]


def test_until_hand_example_with_strict_left_would_differ() -> None:
    # The same example under rtamt's convention (left on [t, t')) gives -1 at k=0;
    # ours gives -2 because a1 = -2 is required at the witness t' = 1.
    assert robustness(parse("a U[1,2] b"), T5, S5) == -2.0


def test_inexact_float_times_use_tolerance() -> None:
    # 0.1 * k is not exact in binary; the closed ends must still include 0.3 and 0.5.
    t = np.arange(8) * 0.1
    x = np.array([9.0, 8, 7, 1, 6, 2, 5, 4])
    f = parse("F[0.3,0.5] x")
    np.testing.assert_array_equal(robustness_signal(f, t, {"x": x}), [6, 6, 5, 5, 4, -INF, -INF, -INF])
    g = parse("G(0.3,0.5) x")  # only the sample t + 0.4
    np.testing.assert_array_equal(robustness_signal(g, t, {"x": x}), [6, 2, 5, 4, INF, INF, INF, INF])
    assert robustness(f, t, {"x": x}, t=0.30000000000000004) == 5.0
    assert robustness(f, t, {"x": x}, t=0.3) == 5.0


def test_nonuniform_times() -> None:
    t = np.array([0.0, 0.5, 2.0, 2.25, 4.0])
    x = np.array([1.0, -1.0, 3.0, 2.0, -5.0])
    np.testing.assert_array_equal(robustness_signal(parse("F[1,2] x"), t, {"x": x}), [3, 3, -5, -5, -INF])
    np.testing.assert_array_equal(robustness_signal(parse("G[0,2] x"), t, {"x": x}), [-1, -1, -5, -5, -5])


def test_robustness_rejects_non_sample_time() -> None:
    with pytest.raises(ValueError, match="not a sample time"):
        robustness(A, T5, S5, t=0.5)
    with pytest.raises(ValueError, match="not a sample time"):
        robustness(A, T5, S5, t=9.0)


@pytest.mark.parametrize(
    ("times", "signals", "match"),
    [
        ([], {"a": []}, "non-empty"),
        ([0, 1, 1], {"a": [1, 2, 3]}, "strictly increasing"),
        ([0, 1, np.nan], {"a": [1, 2, 3]}, "finite"),
        ([0, 1, 2], {"b": [1, 2, 3]}, "no signal for predicate"),
        ([0, 1, 2], {"a": [1, 2]}, "shape"),
        ([0, 1, 2], {"a": [1, np.nan, 2]}, "NaN"),
    ],
)
def test_bad_inputs(times: list, signals: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        robustness_signal(A, times, signals)


def test_robustness_signal_does_not_alias_input() -> None:
    x = np.array([1.0, 2.0])
    r = robustness_signal(A, [0, 1], {"a": x})
    r[0] = 99.0
    assert x[0] == 1.0


def test_horizon_predicates_conjuncts() -> None:
    f = parse("G[0,inf) safe & F[5,15] S2 & (G[5,15] S1 & a U[1,2] F[0,3] b)")
    assert f.horizon() == INF
    assert f.predicates() == {"safe", "S1", "S2", "a", "b"}
    cs = conjuncts(f)
    assert [str(c) for c in cs] == [
        "G[0,inf) safe",
        "F[5,15] S2",
        "G[5,15] S1",
        "a U[1,2] F[0,3] b",
    ]
    assert cs[3].horizon() == 5.0
    assert conjuncts(A) == [A]
    assert conjuncts(A | B) == [A | B]
    assert parse("!G[1,2] F(0,3) a").horizon() == 5.0
    # the robustness of a conjunction is the minimum over its conjuncts
    t = np.arange(30.0)
    rng = np.random.default_rng(1)
    sig = {k: rng.normal(size=30) for k in f.predicates()}
    assert robustness(f, t, sig) == min(robustness(c, t, sig) for c in cs)


def test_design_examples_parse() -> None:
    f = parse("F[5,15] S2 & G[5,15] S1")
    assert f == And(Eventually(Interval(5, 15), Predicate("S2")), Always(Interval(5, 15), Predicate("S1")))
    g = parse("G[0,inf) safe & F[5,15] S2")
    assert g == And(
        Always(Interval(0, INF, right_open=True), Predicate("safe")),
        Eventually(Interval(5, 15), Predicate("S2")),
    )
    assert str(g) == "G[0,inf) safe & F[5,15] S2"


def test_precedence_and_aliases() -> None:
    assert parse("!a & b | c") == Or(And(Not(A), B), C)
    assert parse("not a and b or c") == parse("~a && b || c") == parse("!a & b | c")
    assert parse("a | b & c") == Or(A, And(B, C))
    assert parse("a U[0,1] b & c") == And(Until(Interval(0, 1), A, B), C)
    assert parse("G[0,1] a U[0,2] b") == Until(Interval(0, 2), Always(Interval(0, 1), A), B)
    assert parse("a U[0,1] b U[0,2] c") == Until(Interval(0, 1), A, Until(Interval(0, 2), B, C))
    assert parse("(a & b) & c") == And(And(A, B), C)
    assert parse("a & b & c") == And(A, B, C)
    assert parse("G[0,inf] a") == parse("G[0,inf) a")
    assert parse("F(1.5,2e1] a").interval == Interval(1.5, 20.0, left_open=True)
    assert parse("  F [ 0 , .5 ]  ( a ) ") == Eventually(Interval(0, 0.5), A)
    assert A & B == And(A, B) and (A | B) == Or(A, B) and ~A == Not(A)


def test_constructor_validation() -> None:
    for bad in ["G", "inf", "1a", "a-b", ""]:
        with pytest.raises(ValueError):
            Predicate(bad)
    with pytest.raises(ValueError, match="greater than"):
        Interval(3, 2)
    with pytest.raises(ValueError, match=">= 0"):
        Interval(-1, 2)
    with pytest.raises(ValueError, match="finite"):
        Interval(INF, INF)
    with pytest.raises(ValueError, match="empty"):
        Interval(1, 1, left_open=True)
    with pytest.raises(ValueError, match="two operands"):
        And(A)
    with pytest.raises(TypeError):
        Not("a")  # type: ignore[arg-type]
    assert Interval(0, INF).right_open
    assert And([A, B]) == And(A, B)


# --------------------------------------------------------------------------
# (b) parser round trip
# --------------------------------------------------------------------------

names = st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,6}", fullmatch=True).filter(lambda s: s not in RESERVED_WORDS)
times_st = st.one_of(
    st.integers(0, 20).map(float),
    st.floats(0, 1e6, allow_nan=False, allow_infinity=False),
)


@st.composite
def intervals(draw: st.DrawFn, bounds: st.SearchStrategy[float] = times_st) -> Interval:
    a = draw(bounds)
    if draw(st.integers(0, 5)) == 0:
        b = INF
    else:
        b = a + draw(bounds)
    lo, ro = draw(st.booleans()), draw(st.booleans())
    if a == b:
        lo = ro = False
    return Interval(a, b, lo, ro)


def formulas(
    atoms: st.SearchStrategy[Formula], ivals: st.SearchStrategy[Interval], max_depth: int = 4
) -> st.SearchStrategy[Formula]:
    """Random formulas using every operator, nested up to ``max_depth`` levels."""

    @st.composite
    def node(draw: st.DrawFn, depth: int) -> Formula:
        if depth == 0 or draw(st.integers(0, 4)) == 0:
            return draw(atoms)
        kind = draw(st.sampled_from(["not", "and", "or", "G", "F", "U"]))
        sub = node(depth - 1)
        if kind == "not":
            return Not(draw(sub))
        if kind in ("and", "or"):
            args = draw(st.lists(sub, min_size=2, max_size=3))
            return And(*args) if kind == "and" else Or(*args)
        if kind == "U":
            return Until(draw(ivals), draw(sub), draw(sub))
        return (Always if kind == "G" else Eventually)(draw(ivals), draw(sub))

    return node(max_depth)


@settings(max_examples=300, deadline=None)
@given(formulas(st.one_of(names.map(Predicate), st.booleans().map(Literal)), intervals()))
def test_round_trip(f: Formula) -> None:
    text = str(f)
    g = parse(text)
    assert g == f
    assert str(g) == text
    assert hash(g) == hash(f)


# --------------------------------------------------------------------------
# (c) parser errors
# --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "position", "expected"),
    [
        ("", 1, "expected a formula, found end of input"),
        ("   ", 4, "expected a formula, found end of input"),
        ("(a & b", 7, "expected ')' to close '(' at position 1, found end of input"),
        ("a & b)", 6, "unbalanced parentheses: expected end of input, found ')'"),
        ("((a)", 5, "expected ')'"),
        ("G a", 3, "expected '[' or '(' to open the time interval after 'G', found 'a'"),
        ("a U b", 5, "expected '[' or '(' to open the time interval after 'U', found 'b'"),
        ("F[5,15 x", 8, "expected ']' or ')' after interval end, found 'x'"),
        ("F[5 15] x", 5, "expected ',' after interval start, found '15'"),
        ("F[,1] x", 3, "expected a number for the interval start, found ','"),
        ("G[5,3] a", 3, "expected interval start <= end, found start 5 > end 3"),
        ("G[-1,2] a", 3, "interval start must be >= 0"),
        ("G[0,-2] a", 5, "interval end must be >= 0"),
        ("G[inf,inf) a", 3, "interval start must be finite"),
        ("G(2,2] a", 2, "interval (2,2] is empty"),
        ("a $ b", 3, "unexpected character '$'"),
        ("S1 & S2 S3", 9, "expected '&', '|', 'U[' or end of input, found 'S3'"),
        ("a & ", 5, "expected a formula"),
        ("G[0,1]", 7, "expected a formula"),
        ("()", 2, "expected a formula inside parentheses, found ')'"),
        ("a & F", 6, "expected '[' or '(' to open the time interval after 'F', found end of input"),
        ("inf & a", 1, "'inf' is a reserved word"),
        ("a -> b", 3, "unexpected character '-'"),
    ],
)
def test_parse_errors(text: str, position: int, expected: str) -> None:
    with pytest.raises(STLSyntaxError) as info:
        parse(text)
    err = info.value
    assert isinstance(err, ValueError)
    assert err.position == position
    assert str(err).startswith(f"position {position}: ")
    assert expected in str(err)


# --------------------------------------------------------------------------
# Reference implementation: the definitions, one loop per quantifier
# --------------------------------------------------------------------------


def _in(interval: Interval, d: float, tol: float = 1e-9) -> bool:
    lower = d > interval.start + tol if interval.left_open else d >= interval.start - tol
    if math.isinf(interval.end):
        return lower
    upper = d < interval.end - tol if interval.right_open else d <= interval.end + tol
    return lower and upper


def reference(f: Formula, t: np.ndarray, sig: dict[str, np.ndarray]) -> list[float]:
    n = len(t)
    if isinstance(f, Predicate):
        return [float(v) for v in sig[f.name]]
    if isinstance(f, Literal):
        return [INF if f.value else -INF] * n
    if isinstance(f, Not):
        return [-v for v in reference(f.child, t, sig)]
    if isinstance(f, (And, Or)):
        subs = [reference(a, t, sig) for a in f.args]
        agg = min if isinstance(f, And) else max
        return [agg(s[k] for s in subs) for k in range(n)]
    if isinstance(f, (Always, Eventually)):
        child = reference(f.child, t, sig)
        out = []
        for k in range(n):
            vals = [child[j] for j in range(n) if _in(f.interval, t[j] - t[k])]
            if isinstance(f, Always):
                out.append(min(vals, default=INF))
            else:
                out.append(max(vals, default=-INF))
        return out
    assert isinstance(f, Until)
    left, right = reference(f.left, t, sig), reference(f.right, t, sig)
    out = []
    for k in range(n):
        best = -INF
        for j in range(n):
            if _in(f.interval, t[j] - t[k]):
                best = max(best, min([right[j]] + [left[i] for i in range(k, j + 1)]))
        out.append(best)
    return out


quarter = st.integers(0, 12).map(lambda q: q / 4)  # exact binary fractions
values = st.one_of(st.integers(-3, 3).map(float), st.floats(-10, 10, allow_nan=False, allow_infinity=False))


@st.composite
def sampled(draw: st.DrawFn, uniform: bool) -> tuple[Formula, np.ndarray, dict[str, np.ndarray]]:
    f = draw(formulas(st.sampled_from([A, B, C]), intervals(quarter), max_depth=3))
    n = draw(st.integers(1, 25))
    if uniform:
        t = np.arange(n) * draw(st.sampled_from([0.25, 0.5, 0.1, 1.0]))
    else:
        steps = draw(st.lists(st.integers(1, 6), min_size=n, max_size=n))
        t = np.cumsum(np.array(steps) / 4.0) - steps[0] / 4.0
    sig = {p: np.array(draw(st.lists(values, min_size=n, max_size=n))) for p in "abc"}
    return f, t, sig


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.booleans().flatmap(sampled))
def test_matches_reference_definition(case: tuple) -> None:
    f, t, sig = case
    got = robustness_signal(f, t, sig)
    np.testing.assert_array_equal(got, np.array(reference(f, t, sig)))


@settings(max_examples=100, deadline=None)
@given(st.booleans().flatmap(sampled), st.data())
def test_one_evaluation_of_a_formula_and_its_parts_is_each_on_its_own(case: tuple, data: st.DataObject) -> None:
    # robustness_signals shares subformulas' signals and the windows of an interval between the parts;
    # each part (a conjunct, a subformula, another formula on the same signals) is what it is alone
    f, t, sig = case
    other = data.draw(formulas(st.sampled_from([A, B, C]), intervals(quarter), max_depth=2))
    parts = [*conjuncts(And(f, other)), f, other, Always(Interval(0.25, 1.0), f)]
    whole, each = robustness_signals(And(f, other), t, sig, parts)
    np.testing.assert_array_equal(whole, robustness_signal(And(f, other), t, sig))
    for part, got in zip(parts, each):
        np.testing.assert_array_equal(got, robustness_signal(part, t, sig))
    with pytest.raises(ValueError, match="no signal"):
        robustness_signals(f, t, sig, [Predicate("zz")])


@settings(max_examples=100, deadline=None)
@given(st.booleans().flatmap(sampled))
def test_dualities(case: tuple) -> None:
    f, t, sig = case
    iv = Interval(0.25, 1.0)
    for lhs, rhs in [
        (Not(Always(iv, f)), Eventually(iv, Not(f))),
        (Not(And(f, A)), Or(Not(f), Not(A))),
        (Eventually(iv, f), Until(iv, Literal(True), f)),
    ]:
        np.testing.assert_array_equal(robustness_signal(lhs, t, sig), robustness_signal(rhs, t, sig))


@settings(max_examples=100, deadline=None)
@given(
    st.lists(values, min_size=1, max_size=40),
    st.integers(0, 45),
    st.integers(0, 45),
    st.booleans(),
)
def test_sliding_filter_matches_sparse_table(xs: list, s: int, w: int, use_min: bool) -> None:
    # uniform windows [k+s, k+s+w) go through scipy's sliding filter; compare with the
    # sparse table used for non-uniform sampling and with plain slicing
    x = np.array(xs)
    n = len(x)
    k = np.arange(n)
    lo, hi = np.minimum(k + s, n), np.minimum(k + s + w, n)
    op, fill = (np.minimum, INF) if use_min else (np.maximum, -INF)
    fast = _windowed(x, lo, hi, use_min)
    table = _table_query(_sparse_table(x, op, fill, max(w, 1)), op, fill, lo, hi)
    direct = [(min if use_min else max)(x[lo_k:hi_k], default=fill) for lo_k, hi_k in zip(lo, hi)]
    np.testing.assert_array_equal(fast, direct)
    np.testing.assert_array_equal(table, direct)


# --------------------------------------------------------------------------
# (d) comparison with rtamt's discrete-time offline monitor
# --------------------------------------------------------------------------
#
# rtamt conventions (read from rtamt 0.4.10,
# rtamt/semantics/stl/discrete_time/offline/ast_visitor.py) and how the
# comparison handles them:
#
# 1. until: rtamt's ``phi until[a:b] psi`` at t is
#        max_{t' in [t+a, t+b]} min(psi(t'), min_{t <= t'' < t'} phi(t''))
#    i.e. phi is required on [t, t') only, while ours (and the brief's
#    definition) requires it on [t, t'] (t' included). Hence
#        ours(phi U_I psi) = rtamt(phi until_I (phi and psi)),
#    which is what we compare. (Hand example: test_hand_computed "a U[1,2] b"
#    is -2 here and -1 in rtamt.) rtamt's untimed ``until`` has the same
#    convention.
# 2. rtamt has no ``inf`` bound ("Bound inf not declared"); its untimed
#    always / eventually / until are the [0, inf) ones. We translate
#        G[a,inf) phi = always[a:a](always phi),  F likewise,
#        phi U[a,inf) psi = always[0:a] phi and eventually[a:a](phi until (phi and psi))
#    (exact for min/max: phi on [t, t+a] factors out of the max over t' >= t+a).
# 3. rtamt bounds are closed and integer multiples of the sampling period
#    (1 s here): an open end becomes the next sample inside, (a, b] -> [a+1, b],
#    [a, b) -> [a, b-1]. Intervals with no integer in them are not generated.
# 4. End of trace: rtamt pads a window past the last sample with +inf (always,
#    left of until) or -inf (eventually, right of until), which is exactly our
#    "trajectory ends at its last sample" convention including the empty-window
#    values; test_rtamt_short_signals checks this, test_rtamt_covering_signals
#    restricts to signals that cover the formula's horizon (well-defined in
#    every convention).
# 5. rtamt's offline always/eventually extend the child's list in place when the
#    signal is shorter than the bound; we give rtamt fresh lists every time.
# 6. rtamt's offline evaluate raises UnboundLocalError ('duration') on a
#    one-sample signal, so the rtamt tests use at least two samples.
# Predicates are ``(p >= 0)``, whose rtamt robustness is the signal p itself.


def _rtamt() -> types.ModuleType:
    """rtamt is installed in CI (extra "test"); this is only a guard."""
    return pytest.importorskip("rtamt", reason="rtamt is the independent reference monitor")


def _discrete(iv: Interval) -> tuple[int, int | None]:
    lo = int(iv.start) + (1 if iv.left_open else 0)
    if math.isinf(iv.end):
        return lo, None
    return lo, int(iv.end) - (1 if iv.right_open else 0)


def to_rtamt(f: Formula) -> str:
    if isinstance(f, Predicate):
        return f"({f.name} >= 0)"
    if isinstance(f, Not):
        return f"(not {to_rtamt(f.child)})"
    if isinstance(f, (And, Or)):
        word = " and " if isinstance(f, And) else " or "
        text = to_rtamt(f.args[0])
        for a in f.args[1:]:
            text = f"({text}{word}{to_rtamt(a)})"
        return text
    if isinstance(f, (Always, Eventually)):
        op = "always" if isinstance(f, Always) else "eventually"
        lo, hi = _discrete(f.interval)
        child = to_rtamt(f.child)
        if hi is None:
            return f"({op}({child}))" if lo == 0 else f"({op}[{lo}:{lo}]({op}({child})))"
        return f"({op}[{lo}:{hi}]({child}))"
    assert isinstance(f, Until)
    lo, hi = _discrete(f.interval)
    left, right = to_rtamt(f.left), to_rtamt(f.right)
    both = f"({left} and {right})"
    if hi is not None:
        return f"({left} until[{lo}:{hi}] {both})"
    if lo == 0:
        return f"({left} until {both})"
    return f"((always[0:{lo}]({left})) and (eventually[{lo}:{lo}]({left} until {both})))"


def rtamt_signal(f: Formula, sig: dict[str, np.ndarray], n: int) -> np.ndarray:
    spec = _rtamt().StlDiscreteTimeSpecification()
    names = sorted(f.predicates())
    for p in names:
        spec.declare_var(p, "float")
    spec.spec = to_rtamt(f)
    spec.parse()
    data = {"time": list(range(n))}
    data.update({p: [float(v) for v in sig[p]] for p in names})
    out = spec.evaluate(data)
    assert [row[0] for row in out] == list(range(n))
    return np.array([row[1] for row in out], dtype=float)


@st.composite
def integer_intervals(draw: st.DrawFn) -> Interval:
    a = draw(st.integers(0, 4))
    b = INF if draw(st.integers(0, 5)) == 0 else a + draw(st.integers(0, 4))
    lo, ro = draw(st.booleans()), draw(st.booleans())
    if a == b:
        lo = ro = False
    iv = Interval(a, b, lo, ro)
    dlo, dhi = _discrete(iv)
    if dhi is not None and dlo > dhi:  # e.g. (1,2): no sample, not expressible in rtamt
        iv = Interval(a, b)
    return iv


rtamt_formulas = formulas(st.sampled_from([A, B, C]), integer_intervals(), max_depth=3)


def _check_against_rtamt(f: Formula, sig: dict[str, np.ndarray], n: int) -> None:
    ours = robustness_signal(f, np.arange(n, dtype=float), sig)
    theirs = rtamt_signal(f, sig, n)
    assert robustness(f, np.arange(n, dtype=float), sig) == ours[0]
    same_inf = np.isinf(ours) & (ours == theirs)
    close = np.isclose(ours, theirs, rtol=0, atol=1e-9)
    assert np.all(same_inf | close), (str(f), to_rtamt(f), ours, theirs)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rtamt_formulas.filter(lambda f: f.horizon() < INF), st.data())
def test_rtamt_covering_signals(f: Formula, data: st.DataObject) -> None:
    """Bounded formulas, signals at least one horizon longer than the first sample."""
    n = max(2, int(f.horizon()) + 1 + data.draw(st.integers(0, 5)))
    sig = {p: np.array(data.draw(st.lists(values, min_size=n, max_size=n))) for p in "abc"}
    _check_against_rtamt(f, sig, n)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rtamt_formulas, st.data())
def test_rtamt_short_signals(f: Formula, data: st.DataObject) -> None:
    """Any formula (also unbounded), signals possibly shorter than the horizon."""
    n = data.draw(st.integers(2, 12))  # see note 6: rtamt fails on one sample
    sig = {p: np.array(data.draw(st.lists(values, min_size=n, max_size=n))) for p in "abc"}
    _check_against_rtamt(f, sig, n)


def test_rtamt_until_convention_differs() -> None:
    """rtamt's plain ``until`` does not require the left operand at the witness time."""
    plain = _rtamt().StlDiscreteTimeSpecification()
    for p in "ab":
        plain.declare_var(p, "float")
    plain.spec = "(a >= 0) until[1:2] (b >= 0)"
    plain.parse()
    out = plain.evaluate({"time": list(range(5)), "a": list(S5["a"]), "b": list(S5["b"])})
    assert out[0][1] == -1.0  # min(b1, a0): a1 = -2 is not required
    assert robustness(parse("a U[1,2] b"), T5, S5) == -2.0
    assert rtamt_signal(parse("a U[1,2] b"), S5, 5)[0] == -2.0  # with the translation


# --------------------------------------------------------------------------
# the public face: stlqp.logic.stl offers what stl_formula, stl_parse and stl_semantics define
# --------------------------------------------------------------------------

#: Every public name stlqp.logic.stl defined before it was split into three modules.
STL_NAMES = (
    "Always And Eventually Formula Interval Literal Not Or Predicate RESERVED_WORDS STLSyntaxError Until "
    "as_formula conjuncts parse robustness robustness_signal robustness_signals"
).split()


def test_the_old_module_path_offers_every_name_of_the_split_modules():
    import stlqp.logic.stl as facade
    import stlqp.logic.stl_formula as formula_module
    import stlqp.logic.stl_parse as parse_module
    import stlqp.logic.stl_semantics as semantics_module

    assert sorted(facade.__all__) == sorted(STL_NAMES)
    homes = (formula_module, parse_module, semantics_module)
    for name in STL_NAMES:
        (home,) = [m for m in homes if name in m.__all__]
        assert getattr(facade, name) is getattr(home, name), name
