"""Exact rewrites that bring more formulas into the synthesis fragment: G over a conjunction, G over a
disjunction of sets, F over a conjunction of predicates, negated predicates, ``true``.

The controller takes a conjunction of ``G[a,b] NAME`` and ``F[a,b] NAME``
([`stlqp.logic.fragment`][stlqp.logic.fragment]). [`rewrite`][stlqp.logic.rewrite.rewrite] turns

* ``G[a,b] (phi & psi)`` into ``G[a,b] phi & G[a,b] psi`` (``G`` distributes over ``&``);
* ``F[a,b] (P1 & P2 & ...)`` over predicates (or negated predicates) into ``F[a,b]`` of one new
  set, the intersection ``P1_and_P2``: at some time in ``[a, b]`` all hold iff the state is in
  the intersection then;
* ``G[a,b] (C1 | C2 | ...)`` with each ``Ci`` a conjunction of (negated) predicates into ``G[a,b]``
  of one new set, the union ``C1_or_C2`` ([`stlqp.sets.union.Union`][stlqp.sets.union.Union]): at
  every time in ``[a, b]`` the state is in one of the ``Ci`` (not necessarily the same one) iff it
  is in their union then;
* ``!P`` under ``G`` or ``F`` into the new set ``not_P``, the closure of the complement of ``P``;
* ``true`` (alone, or as a part of a conjunction) into nothing;
* ``C1 U[a,b] C2`` with ``C1``, ``C2`` conjunctions of (negated) predicates into an until of one
  set each, as for ``F`` (``true U[a,b] C2`` is ``F[a,b] C2``; ``C1 U[a,b] true`` is ``G[0,a] C1``).

Every rule keeps the robustness exactly (min over time of mins is the min of mins;
``min(rho_A, rho_B) = -max(h_A, h_B)``, the intersection's ``h``; ``max(rho_A, rho_B) = -min(h_A, h_B)``,
the union's; ``rho(!P) = h_P``, the
complement's ``-h``), so verifying the rewritten formula is verifying the original, and a
schedule for it satisfies the original (``docs/method.md``, Rewrites). ``false`` is left as it
is (refused by the fragment: nothing satisfies it).
"""

from __future__ import annotations

from collections.abc import Mapping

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
from stlqp.sets.base import Complement, Set
from stlqp.sets.nonsmooth import Intersection
from stlqp.sets.union import Union

__all__ = ["rewrite"]


def rewrite(formula: Formula, sets: Mapping[str, Set]) -> tuple[Formula, dict[str, Set]]:
    """The rewritten formula and the sets with the new ones (module docstring).

    Names of new sets: ``not_P`` for the outside of ``P``, ``A_and_B`` for an
    intersection, ``A_or_B`` for a union (``S1_or_14_more`` beyond three parts; with a suffix ``_2``, ``_3``, ... when the spec already has
    that name for another set). A formula the rules do not change is returned as it is.
    """
    out_sets = dict(sets)
    parts: list[Formula] = []
    for part in conjuncts(formula):
        parts.extend(_conjunct(part, out_sets))
    if not parts:
        return Literal(True), out_sets
    if len(parts) == len(conjuncts(formula)) and all(a is b for a, b in zip(parts, conjuncts(formula))):
        return formula, out_sets
    return (parts[0] if len(parts) == 1 else And(*parts)), out_sets


def _conjunct(part: Formula, sets: dict[str, Set]) -> list[Formula]:
    """One top-level conjunct as fragment conjuncts (itself when no rule applies)."""
    if isinstance(part, Literal) and part.value:
        return []
    if isinstance(part, Always):
        children = [c for c in conjuncts(part.child) if not (isinstance(c, Literal) and c.value)]
        if not children:
            return []
        if len(children) == 1 and children[0] is part.child:
            named = _named(part.child, sets)
            if isinstance(named, Or):
                union = _any_set(named, sets)
                if isinstance(union, Literal):  # a branch is true: so is the whole
                    return []
                named = named if union is None else union
            return [part if named is part.child else Always(part.interval, named)]
        out: list[Formula] = []
        for child in children:
            out.extend(_conjunct(Always(part.interval, child), sets))
        return out
    if isinstance(part, Eventually):
        children = [c for c in conjuncts(part.child) if not (isinstance(c, Literal) and c.value)]
        if not children:
            return []
        one = _one_set(children, sets)
        if one is None:
            return [part]  # not predicates, or an unknown name: the fragment says why
        return [part if one is part.child else Eventually(part.interval, one)]
    if isinstance(part, Until):
        # C1 U[a,b] C2 over conjunctions of (negated) names: each side one set, as for F
        left = [c for c in conjuncts(part.left) if not (isinstance(c, Literal) and c.value)]
        right = [c for c in conjuncts(part.right) if not (isinstance(c, Literal) and c.value)]
        named_left: Formula | None = _one_set(left, sets) if left else Literal(True)
        named_right: Formula | None = _one_set(right, sets) if right else Literal(True)
        if named_left is None or named_right is None:
            return [part]
        if isinstance(named_left, Literal):
            return [Eventually(part.interval, named_right)] if isinstance(named_right, Predicate) else []
        if isinstance(named_right, Literal):  # true on the right: met at s = a, C1 held on [0, a]
            return [Always(Interval(0.0, part.interval.start), named_left)]
        if named_left is part.left and named_right is part.right:
            return [part]
        return [Until(part.interval, named_left, named_right)]
    return [part]


def _one_set(children: list[Formula], sets: dict[str, Set]) -> Predicate | None:
    """One predicate for a conjunction of (negated) predicates: itself, or the intersection's new set."""
    names = [_named(c, sets) for c in children]
    preds = [n for n in names if isinstance(n, Predicate)]
    if len(preds) != len(names) or any(p.name not in sets for p in preds):
        return None
    if len(preds) == 1:
        return preds[0]
    name = _fresh("_and_".join(p.name for p in preds), Intersection(tuple(sets[p.name] for p in preds)), sets)
    return Predicate(name)


def _any_set(f: Or, sets: dict[str, Set]) -> Predicate | Literal | None:
    """One predicate for a disjunction of conjunctions of (negated) predicates: the union's new set.

    ``Literal(True)`` when a branch is ``true``; ``None`` when a branch is not a conjunction of known
    (negated) predicates (the planner then takes the branches one at a time).
    """
    parts: list[Predicate] = []
    for branch in _disjuncts(f):
        literals = [c for c in conjuncts(branch) if not (isinstance(c, Literal) and c.value)]
        if not literals:
            return Literal(True)
        one = _one_set(literals, sets)
        if one is None:
            return None
        parts.append(one)
    names = list(dict.fromkeys(p.name for p in parts))
    if len(names) == 1:
        return Predicate(names[0])
    # up to three parts named in full (A_or_B_or_C), more by the first and their count (S1_or_14_more)
    base = "_or_".join(names) if len(names) <= 3 else f"{names[0]}_or_{len(names) - 1}_more"
    return Predicate(_fresh(base, Union(tuple(sets[n] for n in names)), sets))


def _disjuncts(f: Formula) -> list[Formula]:
    """The branches of nested disjunctions, in order."""
    if isinstance(f, Or):
        return [b for arg in f.args for b in _disjuncts(arg)]
    return [f]


def _named(f: Formula, sets: dict[str, Set]) -> Formula:
    """A predicate, or a negated known predicate as the predicate of its outside; anything else as it is."""
    if isinstance(f, Not) and isinstance(f.child, Predicate) and f.child.name in sets:
        return Predicate(_fresh(f"not_{f.child.name}", Complement(sets[f.child.name]), sets))
    return f


def _fresh(base: str, region: Set, sets: dict[str, Set]) -> str:
    """A name for ``region``: ``base``, unless the spec uses it for another set (then ``base_2``, ...)."""
    name, k = base, 1
    while name in sets and sets[name] != region:
        k += 1
        name = f"{base}_{k}"
    sets[name] = region
    return name
