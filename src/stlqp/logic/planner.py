r"""From a formula beyond the synthesis fragment to candidate formulas inside it that imply it.

Problem solved
--------------
The controller takes a conjunction of ``G[a,b] P`` and ``F[a,b] P`` over sets
([`stlqp.logic.fragment`][stlqp.logic.fragment]). Users write more: ``A | B``,
``P U[a,b] Q``, patrols ``G[a,b] F[0,c] P``, reach-and-stay ``F[a,b] G[0,c] P``,
negations of compound formulas. [`plan`][stlqp.logic.planner.plan] rewrites such a
formula into one or more [`Candidate`][stlqp.logic.planner.Candidate] formulas in the
fragment, each a *strengthening*: every trajectory that satisfies a candidate satisfies
the original formula (the rules and their one-line proofs are in ``docs/method.md``,
"The planner"). [`stlqp.logic.schedule.build_schedule`][stlqp.logic.schedule.build_schedule]
builds and checks the candidates and keeps the best one; the verifier always checks the
*original* formula, so a strengthening that is too strong costs feasibility, never
soundness.

Rules (``phi``, ``psi`` are formulas; ``A``, ``B`` state formulas, that is Boolean
combinations of set names; times are absolute, shifted by the enclosing operators):

* negation is pushed to the set names first (negation normal form): ``!(A & B)`` is
  ``!A | !B``, ``!G[a,b] phi`` is ``F[a,b] !phi``, ``!F[a,b] phi`` is ``G[a,b] !phi``
  (exact); ``!(phi U psi)`` is refused;
* ``phi & psi``: a candidate of each part, joined (exact);
* ``phi | psi``: the candidates of ``phi``, then those of ``psi`` (each implies the
  disjunction);
* a state formula ``A`` at time ``t``: ``G[t,t] A``; ``G[a,b] A`` and ``F[a,b] A`` with
  ``A`` in disjunctive normal form ``C1 | C2 | ...``: ``F[a,b] Ci`` for each clause (exact
  as a disjunction); for ``G``, first ``G[a,b] (C1 | C2 | ...)`` as it is (exact: the rewrite
  makes it one keep set, the union of the clauses, [`stlqp.sets.union.Union`][stlqp.sets.union.Union]),
  then ``G[a,b] Ci`` for each clause (``G[a,b] Ci`` implies ``G[a,b] (C1 | C2)``);
* ``G[a,b] G[c,d] phi = G[a+c, b+d] phi`` and ``F[a,b] F[c,d] phi = F[a+c, b+d] phi``
  (exact); ``G[a,b] (phi & psi) = G[a,b] phi & G[a,b] psi`` (exact);
  ``G[a,b] (phi | psi)`` by a branch kept for the whole window;
* ``G[a,b] F[c,d] A`` (recurrence, ``c < d``): visits ``F[s_k, s_k] A`` at the instants
  ``s_k = a + c + k (d - c)``, ``k = 1, ..., K``, with ``a + K (d - c) >= b``: any
  ``t`` in ``[a, b]`` has ``t + c <= s_k <= t + d`` for the ``k`` with
  ``a + (k-1)(d-c) <= t <= a + k (d-c)``; ``G[a,b] F[c,c] A = G[a+c, b+c] A``;
* ``F[a,b] phi`` with ``phi`` temporal (``F[a,b] G[c,d] A``, reach then stay, and any
  other): ``phi`` at one instant ``s`` of ``[a, b]``, for ``s`` in ``b``, the middle and
  ``a``: a witness of the ``F``;
* ``A U[a,b] B`` at ``t = 0`` with ``A`` and ``B`` conjunctions of (negated) set names: first
  the until itself, whose instant ``s`` is chosen later with the other visits
  ([`stlqp.logic.visits`][stlqp.logic.visits]: ``G[0,s] A & F[s', s] B`` with
  ``a <= s' <= s <= b``; ``B`` met at some ``tau`` in ``[s', s]`` with ``A`` held on
  ``[0, s]``, which contains ``[0, tau]``), ``G[0,b] A & F[a,b] B`` when no other visit
  competes; then, and for an until at ``t > 0``, for ``s`` in ``b``, the middle and ``a``:
  ``G[t,s] A & G[s,s] B`` (keep ``A`` while reaching ``B`` by ``s``; then ``A`` is
  released); the witness ``s`` of the until, with ``A`` held on ``[t, s]`` including ``s``
  as the semantics asks.

Two visits that the fragment would ask for at the same time in disjoint sets (``F[0,5] A
& F[0,5] B``) are ordered by [`stlqp.logic.visits`][stlqp.logic.visits].

What is refused, with one line naming the construct and a rewrite that is taken: an
unbounded ``F`` (no deadline to prescribe), a recurrence over an unbounded window, more
than ``MAX_VISITS`` unrolled visits, a negated or nested until, and temporal operators
under ``G`` other than the ones above.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass

from stlqp.core.jsonsafe import json_float
from stlqp.core.text import format_time
from stlqp.logic.fragment import FragmentError, UnknownSetError, fragment_tasks
from stlqp.logic.rewrite import rewrite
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
    conjuncts,
)
from stlqp.logic.stl_parse import as_formula
from stlqp.logic.visits import resolve_untils
from stlqp.sets.base import Set

__all__ = [
    "MAX_CANDIDATES",
    "MAX_VISITS",
    "Candidate",
    "PlanReport",
    "PlannedCandidate",
    "is_state_formula",
    "plan",
    "planned_sets",
    "to_nnf",
]

#: Most candidates a formula is planned into (the product of the choices of its parts is cut there,
#: first choices first).
MAX_CANDIDATES = 64

#: Most visits a recurrence ``G[a,b] F[c,d] A`` is unrolled into (one phase each).
MAX_VISITS = 200


@dataclass(frozen=True)
class Candidate:
    """A formula in the synthesis fragment that implies the planned formula.

    Attributes
    ----------
    formula : Formula
        A conjunction of ``G[a,b] C`` and ``F[a,b] C`` with ``C`` a conjunction of set names and
        negated set names (or ``true``), which [`stlqp.logic.rewrite.rewrite`][stlqp.logic.rewrite.rewrite]
        turns into the fragment, and of untils ``C1 U[a,b] C2`` whose instant the schedule
        chooses ([`stlqp.logic.visits.resolve_untils`][stlqp.logic.visits.resolve_untils]).
    steps : tuple of str
        The rules applied, one readable line each (empty when the formula was in the fragment).
    """

    formula: Formula
    steps: tuple[str, ...] = ()

    @property
    def text(self) -> str:
        """The candidate formula as text."""
        return str(self.formula)


@dataclass(frozen=True)
class _Alt:
    """One way to satisfy a subformula: atoms (temporal operators over state clauses) and the steps."""

    atoms: tuple[Formula, ...]
    steps: tuple[str, ...] = ()


def _limit(alts: Iterator[_Alt] | Sequence[_Alt]) -> list[_Alt]:
    return list(itertools.islice(alts, MAX_CANDIDATES))


def plan(formula: Formula | str, sets: Mapping[str, Set] | None = None) -> tuple[Candidate, ...]:
    """Candidate fragment formulas that imply ``formula``, the most natural first (module docstring).

    Parameters
    ----------
    formula : Formula or str
    sets : mapping str -> Set, optional
        When given, every predicate must name one of them.

    Returns
    -------
    tuple of Candidate
        At least one; at most ``MAX_CANDIDATES``. A formula already in the fragment gives itself
        with no steps.

    Raises
    ------
    FragmentError
        For a construct the planner cannot take (the message names it and suggests a rewrite).
    UnknownSetError
        For a predicate that names no set.
    """
    f = as_formula(formula)
    if sets is not None:
        for name in sorted(f.predicates()):
            if name not in sets:
                raise UnknownSetError(name, _conjunct_naming(f, name), list(sets))
    nnf = to_nnf(f)
    alts = _limit(_alternatives(nnf, 0.0, str(f)))
    if nnf != f:
        alts = [_Alt(a.atoms, (f"negations moved onto the sets: '{nnf}'",) + a.steps) for a in alts]
    if not alts:
        raise FragmentError(str(f), problem="no candidate schedule: the formula is false (no trajectory satisfies it)")
    out: list[Candidate] = []
    seen: set[str] = set()
    for alt in alts:
        atoms = _dedupe(alt.atoms)
        cand = Candidate(_join(atoms), alt.steps)
        if cand.text not in seen:
            seen.add(cand.text)
            out.append(cand)
    return tuple(out)


def _conjunct_naming(f: Formula, name: str) -> str:
    for c in conjuncts(f):
        if name in c.predicates():
            return str(c)
    return str(f)  # pragma: no cover - the name comes from f


def _dedupe(atoms: Sequence[Formula]) -> list[Formula]:
    out: list[Formula] = []
    texts: set[str] = set()
    for a in atoms:
        if str(a) not in texts:
            texts.add(str(a))
            out.append(a)
    return out


def _join(atoms: Sequence[Formula]) -> Formula:
    if not atoms:
        return Literal(True)
    return atoms[0] if len(atoms) == 1 else And(*atoms)


# ---------------------------------------------------------------------------- negation normal form


def to_nnf(f: Formula) -> Formula:
    """``f`` with every negation on a set name or a constant (exact: same robustness).

    Raises
    ------
    FragmentError
        For a negated until (its dual, the release, is not planned).
    """
    return _nnf(f, False)


def _nnf(f: Formula, negate: bool) -> Formula:
    if isinstance(f, Predicate):
        return Not(f) if negate else f
    if isinstance(f, Literal):
        return Literal(not f.value) if negate else f
    if isinstance(f, Not):
        return _nnf(f.child, not negate)
    if isinstance(f, And):
        parts = tuple(_nnf(a, negate) for a in f.args)
        return Or(*parts) if negate else And(*parts)
    if isinstance(f, Or):
        parts = tuple(_nnf(a, negate) for a in f.args)
        return And(*parts) if negate else Or(*parts)
    if isinstance(f, Always):
        child = _nnf(f.child, negate)
        return Eventually(f.interval, child) if negate else Always(f.interval, child)
    if isinstance(f, Eventually):
        child = _nnf(f.child, negate)
        return Always(f.interval, child) if negate else Eventually(f.interval, child)
    if isinstance(f, Until):
        if negate:
            raise FragmentError(
                str(Not(f)),
                problem="a negated until '!(P U Q)' (a release) is not planned; "
                "write what must hold instead, e.g. G[a,b] !Q or G[0,b] !P",
            )
        return Until(f.interval, _nnf(f.left, False), _nnf(f.right, False))
    raise TypeError(f"unknown formula node {type(f).__name__}")  # pragma: no cover


def is_state_formula(f: Formula) -> bool:
    """True for a Boolean combination of set names and constants (no temporal operator)."""
    if isinstance(f, (Predicate, Literal)):
        return True
    if isinstance(f, Not):
        return is_state_formula(f.child)
    if isinstance(f, (And, Or)):
        return all(is_state_formula(a) for a in f.args)
    return False


def _dnf(f: Formula) -> list[tuple[Formula, ...]]:
    """The clauses (conjunctions of literals) of a state formula in NNF; ``[]`` is false, ``[()]`` true."""
    if isinstance(f, Literal):
        return [()] if f.value else []
    if isinstance(f, (Predicate, Not)):
        return [(f,)]
    if isinstance(f, Or):
        out: list[tuple[Formula, ...]] = []
        for a in f.args:
            out.extend(_dnf(a))
        return _limit_clauses(out)
    if isinstance(f, And):
        clauses: list[tuple[Formula, ...]] = [()]
        for a in f.args:
            clauses = _limit_clauses([c + d for c in clauses for d in _dnf(a)])
        return clauses
    raise TypeError(f"not a state formula: {f}")  # pragma: no cover


def _limit_clauses(clauses: list[tuple[Formula, ...]]) -> list[tuple[Formula, ...]]:
    out: list[tuple[Formula, ...]] = []
    seen: set[str] = set()
    for c in clauses:
        unique = tuple(dict.fromkeys(c, None))  # drop repeated literals, keep order
        key = " & ".join(sorted(str(x) for x in unique))
        if key not in seen:
            seen.add(key)
            out.append(unique)
    return out[:MAX_CANDIDATES]


def _clause(c: tuple[Formula, ...]) -> Formula:
    return Literal(True) if not c else (c[0] if len(c) == 1 else And(*c))


# ---------------------------------------------------------------------------- alternatives


def _window(a: float, b: float) -> Interval:
    return Interval(a, b)


def _instants(a: float, b: float) -> list[float]:
    """Witness instants tried for an ``F`` or an until over ``[a, b]``: the end, the middle, the start."""
    if not math.isfinite(b):
        return [a]
    if b == a:
        return [a]
    return [b, 0.5 * (a + b), a]


def _product(parts: Sequence[list[_Alt]]) -> Iterator[_Alt]:
    for combo in itertools.product(*parts):
        atoms: list[Formula] = []
        steps: list[str] = []
        for alt in combo:
            atoms.extend(alt.atoms)
            steps.extend(alt.steps)
        yield _Alt(tuple(atoms), tuple(steps))


def _alternatives(f: Formula, t: float, top: str) -> Iterator[_Alt]:
    """The ways to satisfy ``f`` at absolute time ``t`` (``f`` in NNF)."""
    if is_state_formula(f):
        for clause in _dnf(f):
            if clause:
                atom = Always(_window(t, t), _clause(clause))
                yield _Alt((atom,), (f"'{f}' at t = {format_time(t)}: {atom}",))
            else:
                yield _Alt(())
        return
    if isinstance(f, And):
        parts = [_limit(_alternatives(a, t, top)) for a in f.args]
        yield from _product(parts)
        return
    if isinstance(f, Or):
        for k, a in enumerate(f.args, 1):
            for alt in _alternatives(a, t, top):
                step = f"'{f}': branch {k}, '{a}'"
                yield _Alt(alt.atoms, (step,) + alt.steps)
        return
    if isinstance(f, Always):
        yield from _always(f, t, top)
        return
    if isinstance(f, Eventually):
        yield from _eventually(f, t, top)
        return
    if isinstance(f, Until):
        yield from _until(f, t, top)
        return
    raise TypeError(f"unknown formula node {type(f).__name__}")  # pragma: no cover


def _always(f: Always, t: float, top: str) -> Iterator[_Alt]:
    a, b = t + f.interval.start, t + f.interval.end
    child = f.child
    if is_state_formula(child):
        clauses = _dnf(child)
        if len(clauses) > 1 and all(clauses):  # the union first: any clause at each instant, not one throughout
            union = Always(_window(a, b), Or(*[_clause(c) for c in clauses]))
            yield _Alt((union,), (f"'{f}': keep the union of its clauses (one of them at every instant)",))
        for clause in clauses:
            atom = () if not clause else (Always(_window(a, b), _clause(clause)),)
            steps = () if len(clauses) == 1 else (f"'{f}': keep '{_clause(clause)}' on the whole window",)
            yield _Alt(atom, steps)
        return
    if isinstance(child, And):
        parts = [_limit(_always(Always(f.interval, c), t, top)) for c in child.args]
        yield from _product(parts)
        return
    if isinstance(child, Or):
        for c in child.args:
            for alt in _always(Always(f.interval, c), t, top):
                yield _Alt(alt.atoms, (f"'{f}': keep the branch '{c}' on the whole window",) + alt.steps)
        return
    if isinstance(child, Always):
        merged = Always(
            _window(f.interval.start + child.interval.start, f.interval.end + child.interval.end), child.child
        )
        for alt in _always(merged, t, top):
            yield _Alt(alt.atoms, (f"'{f}' = '{merged}'",) + alt.steps)
        return
    if isinstance(child, Eventually) and is_state_formula(child.child):
        yield from _recurrence(f, child, t)
        return
    construct = "until" if isinstance(child, Until) else "a temporal formula"
    raise FragmentError(
        str(f),
        problem=f"G over {construct} ('{child}') is not planned; the planner takes G over sets, "
        "G[a,b] F[c,d] A (a patrol), G[a,b] G[c,d] A and G over '&' and '|' of these",
    )


def _recurrence(f: Always, child: Eventually, t: float) -> Iterator[_Alt]:
    a, b = t + f.interval.start, t + f.interval.end
    c, d = child.interval.start, child.interval.end
    if not math.isfinite(b):
        raise FragmentError(
            str(f),
            problem=f"a patrol over an unbounded window ('{f}') unrolls into infinitely many visits; "
            f"bound it, for example G[{format_time(f.interval.start)},100] F{child.interval} {child.child}",
        )
    if not math.isfinite(d):
        raise FragmentError(
            str(f),
            problem=f"'{child}' inside G has no deadline; give it one, for example F[{format_time(c)},10] {child.child}",
        )
    if d == c:  # G[a,b] F[c,c] A = G[a+c, b+c] A
        for alt in _always(Always(_window(a + c, b + c), child.child), 0.0, str(f)):
            yield _Alt(alt.atoms, (f"'{f}' = G[{format_time(a + c)},{format_time(b + c)}] {child.child}",) + alt.steps)
        return
    width = d - c
    count = max(1, math.ceil((b - a) / width - 1e-9))
    if count > MAX_VISITS:
        raise FragmentError(
            str(f),
            problem=f"the patrol '{f}' unrolls into {count} visits, more than the {MAX_VISITS} the planner "
            "takes; shorten the window or widen the revisit time",
        )
    instants = [a + c + k * width for k in range(1, count + 1)]
    for clause in _dnf(child.child):
        atoms = tuple(Eventually(_window(s, s), _clause(clause)) for s in instants) if clause else ()
        shown = ", ".join(format_time(s) for s in instants[:6]) + (", ..." if count > 6 else "")
        step = f"'{f}': patrol, in '{_clause(clause)}' at t = {shown} ({count} visits {format_time(width)} apart)"
        yield _Alt(atoms, (step,))


def _eventually(f: Eventually, t: float, top: str) -> Iterator[_Alt]:
    a, b = t + f.interval.start, t + f.interval.end
    child = f.child
    if not math.isfinite(b):
        raise FragmentError(
            str(f),
            problem=f"'{f}' has no deadline, which a prescribed-time controller needs; "
            f"give it one, for example F[{format_time(f.interval.start)},10] {child}",
        )
    if is_state_formula(child):
        clauses = _dnf(child)
        for clause in clauses:
            if not clause:
                yield _Alt(())
                continue
            steps = () if len(clauses) == 1 else (f"'{f}': reach '{_clause(clause)}'",)
            yield _Alt((Eventually(_window(a, b), _clause(clause)),), steps)
        return
    if isinstance(child, Eventually):
        merged = Eventually(
            _window(f.interval.start + child.interval.start, f.interval.end + child.interval.end), child.child
        )
        for alt in _eventually(merged, t, top):
            yield _Alt(alt.atoms, (f"'{f}' = '{merged}'",) + alt.steps)
        return
    if isinstance(child, Or):
        for c in child.args:
            for alt in _eventually(Eventually(f.interval, c), t, top):
                yield _Alt(alt.atoms, (f"'{f}': branch '{c}'",) + alt.steps)
        return
    for s in _instants(a, b):
        what = (
            "reach, then stay"
            if isinstance(child, Always) and is_state_formula(child.child)
            else "the inner formula from one instant"
        )
        for alt in _alternatives(child, s, top):
            yield _Alt(alt.atoms, (f"'{f}': {what}, from t = {format_time(s)}",) + alt.steps)


def _until(f: Until, t: float, top: str) -> Iterator[_Alt]:
    a, b = t + f.interval.start, t + f.interval.end
    if not is_state_formula(f.left):
        raise FragmentError(
            str(f),
            problem=f"until with a temporal left side ('{f.left}') is not planned; "
            "the planner takes A U[a,b] phi with A a formula over sets",
        )
    if not math.isfinite(b):
        raise FragmentError(
            str(f),
            problem=f"'{f}' has no deadline for its right side; give it one, for example {f.left} U[0,10] {f.right}",
        )
    if t == 0.0 and is_state_formula(f.right):
        # the instant left open: chosen with the other visits (stlqp.logic.visits), else b
        lefts = _dnf(f.left)
        if len(lefts) == 1:
            for clause in _dnf(f.right):
                if clause:
                    atom = Until(_window(a, b), _clause(lefts[0]), _clause(clause))
                    step = (
                        f"'{f}': keep '{atom.left}' until reaching '{atom.right}' in [{format_time(a)},"
                        f"{format_time(b)}], the instant chosen with the other visits"
                    )
                    yield _Alt((atom,), (step,))
    for s in _instants(a, b):
        keeps = _limit(_always(Always(_window(t, s), f.left), 0.0, top))
        reaches = _limit(_alternatives(f.right, s, top))
        for alt in _product([keeps, reaches]):
            step = f"'{f}': keep '{f.left}' on [{format_time(t)},{format_time(s)}] while reaching '{f.right}' by {format_time(s)}"
            yield _Alt(alt.atoms, (step,) + alt.steps)


# ---------------------------------------------------------------------------- what was chosen


@dataclass(frozen=True)
class PlannedCandidate:
    """One candidate the schedule builder evaluated.

    Attributes
    ----------
    formula : str
        The candidate formula in the fragment.
    steps : tuple of str
        The planner's rules that led to it.
    failed : int
        How many of its assumption checks failed.
    score : float or None
        The caller's preference score (``None`` when none was given).
    """

    formula: str
    steps: tuple[str, ...]
    failed: int
    score: float | None = None

    def to_dict(self) -> dict:
        """JSON-safe dictionary."""
        return {
            "formula": self.formula,
            "steps": list(self.steps),
            "failed_checks": self.failed,
            "score": None if self.score is None else json_float(self.score),
        }


@dataclass(frozen=True)
class PlanReport:
    """How a formula became the schedule: the candidates evaluated and the one kept.

    Attributes
    ----------
    original : str
        The formula as given (what the verifier checks).
    chosen : int
        Index of the kept candidate in ``candidates``.
    candidates : tuple of PlannedCandidate
        Every candidate evaluated, in the order tried.
    not_evaluated : int
        Candidates whose checks were not run (one passed before them, or ``MAX_EVALUATED`` were checked).
    ruled_out : int
        Candidates left out without their checks because two sets of one of their phases do not
        meet (the checks must fail; ``stlqp.logic.candidates.sure_to_fail``).
    """

    original: str
    chosen: int
    candidates: tuple[PlannedCandidate, ...]
    not_evaluated: int = 0
    ruled_out: int = 0

    @property
    def kept(self) -> PlannedCandidate:
        """The kept candidate."""
        return self.candidates[self.chosen]

    def describe(self) -> list[str]:
        """Readable lines for ``stlqp check``: the kept candidate, its rules, every candidate checked."""
        kept = self.kept
        lines = [f"planned: '{self.original}'", f"  as '{kept.formula}'"]
        lines.extend(f"    - {step}" for step in kept.steps)
        if len(self.candidates) > 1 or self.not_evaluated or self.ruled_out:
            lines.append("  candidates, in the order checked:")
            for k, c in enumerate(self.candidates):
                mark = "kept" if k == self.chosen else ("ok" if not c.failed else "FAIL")
                verdict = "all checks pass" if not c.failed else f"{c.failed} failed check(s)"
                if c.score is not None and math.isfinite(c.score):
                    verdict += f", least reach-time slack {c.score:.3g} s"
                lines.append(f"    [{mark}] '{c.formula}': {verdict}")
            if self.ruled_out:
                lines.append(f"    ({self.ruled_out} ruled out without checks: two sets of one phase do not meet)")
            if self.not_evaluated:
                lines.append(f"    ({self.not_evaluated} more not checked)")
        return lines

    def to_dict(self) -> dict:
        """JSON-safe dictionary for ``report.json`` (``schedule.plan``)."""
        return {
            "original": self.original,
            "chosen": self.chosen,
            "formula": self.kept.formula,
            "candidates": [c.to_dict() for c in self.candidates],
            "not_evaluated": self.not_evaluated,
            "ruled_out": self.ruled_out,
        }


def planned_sets(formula: Formula | str, sets: Mapping[str, Set]) -> tuple[dict[str, Set], tuple[str, ...]]:
    """The sets with every set the candidates' rewrites create, and the names the candidates use.

    The rewrites of [`stlqp.logic.rewrite`][stlqp.logic.rewrite] name new sets (``A_and_B``,
    ``not_P``) deterministically, so the names returned here are the ones every schedule of
    ``formula`` uses; the spec reader adds them to the problem's sets so that reports and
    figures can look them up.

    Returns
    -------
    sets : dict str -> Set
    used : tuple of str
        The set names the candidates' fragment tasks use, in order of first use.
    """
    out = dict(sets)
    used: list[str] = []
    for cand in plan(formula, sets):
        fragment, out = rewrite(cand.formula, out)
        for task in fragment_tasks(resolve_untils(fragment), out):
            if task.set_name not in used:
                used.append(task.set_name)
    return out, tuple(used)
