"""Exact robustness of an STL formula on the samples of a trajectory.

Problem solved
--------------
The verifier checks the *original* formula on a simulated trajectory, with
exact quantitative semantics rather than the controller's phases.
[`robustness_signal`][stlqp.logic.stl_semantics.robustness_signal] and
[`robustness`][stlqp.logic.stl_semantics.robustness] compute the discrete-time semantics of
Donze and Maler (FORMATS 2010) on the sample times ``T``, vectorised with
NumPy: a predicate has the signal ``rho_P(t_k) = -h_P(x(t_k))`` and, for
instance, ``rho(G_I phi, t) = min_{t' in T, t' in t+I} rho(phi, t')``.
Windows are found with a time tolerance; minima and maxima over them use
running extrema (unbounded windows), a block-wise sliding extremum (translates
of one window) or sparse tables (any sampling).

The semantics in full, the conventions at the end of a trajectory (windows
past the last sample, empty windows, the time tolerance) and the
algorithms: ``docs/method.md``, "Verification".
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.logic.stl_formula import (
    Always,
    And,
    Eventually,
    Formula,
    Interval,
    Literal,
    Not,
    Or,
    Predicate,
    Until,
    check_formula,
)

__all__ = ["robustness", "robustness_signal", "robustness_signals", "start_window"]


#: Relative tolerance of time comparisons (capped at a quarter of the sample spacing).
_REL_TOL = 1e-9


def _floor_log2(lengths: NDArray[np.int64]) -> NDArray[np.int64]:
    """Exact ``floor(log2(m))`` for positive integers ``m``."""
    return (np.frexp(lengths.astype(np.float64))[1] - 1).astype(np.int64)


def _sparse_table(x: NDArray[np.float64], op: np.ufunc, fill: float, max_len: int) -> NDArray[np.float64]:
    """``tab[j, i] = op(x[i : i + 2**j])`` for ``2**j <= max_len`` (``fill`` where out of range)."""
    n = x.shape[0]
    levels = int(_floor_log2(np.array([max(max_len, 1)]))[0]) + 1
    tab = np.full((levels, n), fill)
    tab[0] = x
    for j in range(1, levels):
        half = 1 << (j - 1)
        m = n - (1 << j) + 1
        if m <= 0:
            return tab[:j]
        tab[j, :m] = op(tab[j - 1, :m], tab[j - 1, half : half + m])
    return tab


def _sliding(x: NDArray[np.float64], w: int, op: np.ufunc, fill: float) -> NDArray[np.float64]:
    """``m[i] = op(x[i : i + w])`` for every ``i`` (``x`` continued by ``fill``), in O(n).

    van Herk (1992), Gil and Werman (1993): cut the padded signal into blocks
    of ``w``; the window starting at ``i`` is the end of ``i``'s block (a
    running extremum from the right) joined with the start of the next one up
    to ``i + w - 1`` (a running extremum from the left). Extrema are exact, so
    the result is exactly that of the direct definition.
    """
    n = x.shape[0]
    blocks = -(-(n + w - 1) // w)
    padded = np.full(blocks * w, fill)
    padded[:n] = x
    rows = padded.reshape(blocks, w)
    from_left = op.accumulate(rows, axis=1).reshape(-1)
    from_right = op.accumulate(rows[:, ::-1], axis=1)[:, ::-1].reshape(-1)
    return op(from_right[:n], from_left[w - 1 : w - 1 + n])


def _table_query(
    tab: NDArray[np.float64], op: np.ufunc, fill: float, lo: NDArray[np.int64], hi: NDArray[np.int64]
) -> NDArray[np.float64]:
    """``op(x[lo_k : hi_k])`` for every k, ``fill`` for empty ranges."""
    out = np.full(lo.shape, fill)
    nonempty = hi > lo
    if np.any(nonempty):
        l, h = lo[nonempty], hi[nonempty]
        j = _floor_log2(h - l)
        out[nonempty] = op(tab[j, l], tab[j, h - (1 << j)])
    return out


def _windowed(
    x: NDArray[np.float64], lo: NDArray[np.int64], hi: NDArray[np.int64], use_min: bool
) -> NDArray[np.float64]:
    """``min`` (or ``max``) of ``x[lo_k : hi_k]`` for every k; ``+inf`` (``-inf``) if empty."""
    n = x.shape[0]
    fill = math.inf if use_min else -math.inf
    op = np.minimum if use_min else np.maximum
    k = np.arange(n)
    # Unbounded windows: a running min/max from the right, O(n).
    if np.all(hi == n):
        suffix = op.accumulate(x[::-1])[::-1]
        out = np.full(n, fill)
        ok = lo < n
        out[ok] = suffix[lo[ok]]
        return out
    # Translates of one window [k + s, k + e), cut at n: O(n) sliding filter.
    s, e = int(lo[0]), int(hi[0])
    if e > s and np.array_equal(lo, np.minimum(k + s, n)) and np.array_equal(hi, np.minimum(k + e, n)):
        m = _sliding(x, e - s, op, fill)
        out = np.full(n, fill)
        if s < n:
            out[: n - s] = m[s:]
        return out
    # General sampling: sparse table, O(n log n).
    max_len = int(np.max(hi - lo)) if n else 0
    if max_len <= 0:
        return np.full(n, fill)
    tab = _sparse_table(x, op, fill, max_len)
    return _table_query(tab, op, fill, lo, hi)


def _until(
    phi: NDArray[np.float64], psi: NDArray[np.float64], lo: NDArray[np.int64], hi: NDArray[np.int64]
) -> NDArray[np.float64]:
    """``max_{lo_k <= j < hi_k} min(psi_j, min phi[k..j])`` for every k (``-inf`` if empty)."""
    n = phi.shape[0]
    k = np.arange(n)
    out = np.full(n, -math.inf)
    nonempty = hi > lo
    if not np.any(nonempty):
        return out
    max_len = int(np.max(np.where(nonempty, hi - lo, 0)))
    ptab = _sparse_table(phi, np.minimum, math.inf, max(max_len, int(np.max(lo - k)), 1))
    levels = ptab.shape[0]
    # btab[j, i] = B(i, i + 2**j) = max_{i <= j' < i + 2**j} min(psi_j', min phi[i..j'])
    btab = np.full((levels, n), -math.inf)
    btab[0] = np.minimum(psi, phi)
    for j in range(1, levels):
        half = 1 << (j - 1)
        m = n - (1 << j) + 1
        btab[j, :m] = np.maximum(btab[j - 1, :m], np.minimum(ptab[j - 1, :m], btab[j - 1, half : half + m]))
    l, h, kk = lo[nonempty], hi[nonempty], k[nonempty]
    lev = _floor_log2(h - l)  # j of the comment below, one per window
    mid = h - (1 << lev)
    # B(l, h) from two overlapping halves [l, l + 2^j) and [mid, h).
    b = np.maximum(
        btab[lev, l],
        np.minimum(_table_query(ptab, np.minimum, math.inf, l, mid), btab[lev, mid]),
    )
    # phi must also hold on [k, lo_k) before the window opens.
    out[nonempty] = np.minimum(_table_query(ptab, np.minimum, math.inf, kk, l), b)
    return out


def _cap(times: NDArray[np.float64]) -> float:
    """A quarter of the smallest sample spacing (``inf`` for one sample)."""
    return 0.25 * float(np.min(np.diff(times))) if times.shape[0] > 1 else math.inf


def _windows(times: NDArray[np.float64], interval: Interval) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Index windows ``[lo_k, hi_k)`` of the samples ``t_j`` in ``t_k + interval``.

    An end ``c`` of the interval is compared with tolerance
    ``eps = min(_REL_TOL * max(1, |t_k|, |t_k + c|), spacing / 4)``.
    """
    n = times.shape[0]
    cap = _cap(times)
    scale = np.maximum(1.0, np.abs(times))

    def eps(threshold: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.minimum(_REL_TOL * np.maximum(scale, np.abs(threshold)), cap)

    a_thr = times + interval.start
    if interval.left_open:  # first j with t_j > t_k + a
        lo = np.searchsorted(times, a_thr + eps(a_thr), side="right")
    else:  # first j with t_j >= t_k + a
        lo = np.searchsorted(times, a_thr - eps(a_thr), side="left")
    if math.isinf(interval.end):
        hi = np.full(n, n)
    else:
        b_thr = times + interval.end
        if interval.right_open:  # number of j with t_j < t_k + b
            hi = np.searchsorted(times, b_thr - eps(b_thr), side="left")
        else:  # number of j with t_j <= t_k + b
            hi = np.searchsorted(times, b_thr + eps(b_thr), side="right")
    lo = np.maximum(lo.astype(np.int64), np.arange(n))  # a no-op, as eps < spacing
    hi = np.maximum(hi.astype(np.int64), lo)
    return lo, hi


def start_window(times: ArrayLike, interval: Interval) -> tuple[int, int]:
    """The samples ``[lo, hi)`` in the window ``t_0 + interval`` of the first sample time, those the
    robustness of ``G`` or ``F`` over ``interval`` takes at ``t_0`` (the same tolerance at the ends)."""
    t = np.asarray(times, dtype=float)
    lo, hi = _windows(t, interval)
    return int(lo[0]), int(hi[0])


def _check_inputs(
    formula: Formula, times: ArrayLike, signals: Mapping[str, ArrayLike]
) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]]]:
    check_formula(formula, "formula")
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.shape[0] == 0:
        raise ValueError(f"times must be a non-empty 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("times must be finite")
    if t.shape[0] > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("times must be strictly increasing")
    if not isinstance(signals, Mapping):
        raise TypeError(f"signals must be a mapping name -> array, got {type(signals).__name__}")
    needed = formula.predicates()
    missing = sorted(needed - set(signals))
    if missing:
        raise ValueError(f"no signal for predicate(s) {', '.join(missing)}")
    out: dict[str, NDArray[np.float64]] = {}
    for name in needed:
        s = np.asarray(signals[name], dtype=float)
        if s.shape != t.shape:
            raise ValueError(f"signal {name!r} has shape {s.shape}, expected {t.shape} (one value per sample time)")
        if np.any(np.isnan(s)):
            raise ValueError(f"signal {name!r} contains NaN")
        out[name] = s
    return t, out


def _evaluate(
    f: Formula,
    times: NDArray[np.float64],
    sig: dict[str, NDArray[np.float64]],
    memo: dict[Formula, NDArray[np.float64]],
    windows: dict[Interval, tuple[NDArray[np.int64], NDArray[np.int64]]] | None = None,
) -> NDArray[np.float64]:
    """The robustness signal of ``f``, its subformulas' in ``memo`` and the index windows per interval in
    ``windows`` (one search per interval: a formula over 1,000 obstacles has 1,000 ``G[0, T]``)."""
    if windows is None:
        windows = {}
    hit = memo.get(f)
    if hit is not None:
        return hit
    if isinstance(f, Predicate):
        r = sig[f.name]
    elif isinstance(f, Literal):
        r = np.full(times.shape, math.inf if f.value else -math.inf)
    elif isinstance(f, Not):
        r = -_evaluate(f.child, times, sig, memo, windows)
    elif isinstance(f, And):
        r = np.minimum.reduce([_evaluate(a, times, sig, memo, windows) for a in f.args])
    elif isinstance(f, Or):
        r = np.maximum.reduce([_evaluate(a, times, sig, memo, windows) for a in f.args])
    elif isinstance(f, (Always, Eventually)):
        lo, hi = _window_of(times, f.interval, windows)
        r = _windowed(_evaluate(f.child, times, sig, memo, windows), lo, hi, isinstance(f, Always))
    elif isinstance(f, Until):
        lo, hi = _window_of(times, f.interval, windows)
        r = _until(
            _evaluate(f.left, times, sig, memo, windows),
            _evaluate(f.right, times, sig, memo, windows),
            lo,
            hi,
        )
    else:  # pragma: no cover - all node types are handled above
        raise TypeError(f"unknown formula node {type(f).__name__}")
    memo[f] = r
    return r


def _window_of(
    times: NDArray[np.float64],
    interval: Interval,
    windows: dict[Interval, tuple[NDArray[np.int64], NDArray[np.int64]]],
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``_windows(times, interval)``, once per interval."""
    hit = windows.get(interval)
    if hit is None:
        hit = windows[interval] = _windows(times, interval)
    return hit


def robustness_signals(
    formula: Formula, times: ArrayLike, signals: Mapping[str, ArrayLike], parts: Sequence[Formula]
) -> tuple[NDArray[np.float64], list[NDArray[np.float64]]]:
    """[`robustness_signal`][stlqp.logic.stl_semantics.robustness_signal] of ``formula`` and of each of
    ``parts`` (its subformulas, e.g. its conjuncts), in one evaluation: a subformula's signal is computed
    once for all."""
    t, sig = _check_inputs(formula, times, signals)
    memo: dict[Formula, NDArray[np.float64]] = {}
    windows: dict[Interval, tuple[NDArray[np.int64], NDArray[np.int64]]] = {}
    whole = _evaluate(formula, t, sig, memo, windows)
    out = []
    for part in parts:
        missing = sorted(part.predicates() - set(sig))
        if missing:
            raise ValueError(f"no signal for predicate(s) {', '.join(missing)}")
        out.append(np.array(_evaluate(part, t, sig, memo, windows), dtype=float, copy=True))
    return np.array(whole, dtype=float, copy=True), out


def robustness_signal(formula: Formula, times: ArrayLike, signals: Mapping[str, ArrayLike]) -> NDArray[np.float64]:
    """Robustness ``rho(formula, t_k)`` at every sample time ``t_k``.

    Parameters
    ----------
    formula : Formula
        The formula (see [`parse`][stlqp.logic.stl_parse.parse]).
    times : array_like, shape (n,)
        Strictly increasing, finite sample times. Uniform spacing is not
        required (it only enables the O(n) sliding filters).
    signals : mapping str -> array_like of shape (n,)
        For every predicate ``P`` of the formula, ``rho_P(t_k) = -h_P(x(t_k))``
        (positive inside ``S_P``). Values may be ``+-inf``, not NaN.

    Returns
    -------
    ndarray, shape (n,)
        Donze-Maler robustness at each sample (``docs/method.md``, "Verification"): windows that
        reach past the last sample use the samples that exist; an empty
        window gives ``+inf`` for ``G`` and ``-inf`` for ``F`` and ``U``.

    Raises
    ------
    ValueError
        On malformed times or signals, or a predicate without a signal.
    """
    t, sig = _check_inputs(formula, times, signals)
    r = _evaluate(formula, t, sig, {})
    return np.array(r, dtype=float, copy=True)


def robustness(formula: Formula, times: ArrayLike, signals: Mapping[str, ArrayLike], t: float = 0.0) -> float:
    """Robustness ``rho(formula, t)`` at the sample time ``t``.

    Parameters
    ----------
    formula : Formula
    times : array_like, shape (n,)
        Strictly increasing sample times.
    signals : mapping str -> array_like of shape (n,)
        Predicate robustness signals, as for [`robustness_signal`][stlqp.logic.stl_semantics.robustness_signal].
    t : float, optional
        Evaluation time; must be one of ``times`` (within the time
        tolerance). Default ``0.0``.

    Returns
    -------
    float
        Positive: satisfied with that margin; negative: violated. May be
        ``+-inf`` when a window holds no sample.

    Raises
    ------
    ValueError
        If ``t`` is not a sample time, or as [`robustness_signal`][stlqp.logic.stl_semantics.robustness_signal].
    """
    r = robustness_signal(formula, times, signals)
    tt = np.asarray(times, dtype=float)
    tol = min(_REL_TOL * max(1.0, abs(float(t))), _cap(tt))
    k = int(np.searchsorted(tt, float(t) - tol, side="left"))
    if k >= tt.shape[0] or abs(tt[k] - float(t)) > tol:
        raise ValueError(
            f"t = {t} is not a sample time (samples span [{tt[0]}, {tt[-1]}]); "
            "the semantics is defined on the samples only"
        )
    return float(r[k])
