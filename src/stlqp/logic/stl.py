"""Signal temporal logic: formulas, a text parser and exact robustness on samples.

Problem solved
--------------
The mission is an STL formula over named sets, e.g. ``F[5,15] S2 & G[5,15] S1``
(``docs/spec-format.md``, ``[spec]``). Two stages need it in machine form: the
scheduler (which turns the formula into phases of CBF and PT-CLF rows) and
the verifier, which checks the *original* formula on a simulated trajectory
with exact quantitative semantics. This module offers the names of its parts:

* [`stlqp.logic.stl_formula`][stlqp.logic.stl_formula]: the formula tree
  ([`Predicate`][stlqp.logic.stl_formula.Predicate], [`Literal`][stlqp.logic.stl_formula.Literal],
  [`Not`][stlqp.logic.stl_formula.Not], [`And`][stlqp.logic.stl_formula.And], [`Or`][stlqp.logic.stl_formula.Or],
  [`Always`][stlqp.logic.stl_formula.Always], [`Eventually`][stlqp.logic.stl_formula.Eventually],
  [`Until`][stlqp.logic.stl_formula.Until], intervals [`Interval`][stlqp.logic.stl_formula.Interval]),
  immutable and hashable;
* [`stlqp.logic.stl_parse`][stlqp.logic.stl_parse]: [`parse`][stlqp.logic.stl_parse.parse], a
  hand-written tokenizer and recursive-descent parser for the text notation
  (no ``eval``), whose errors name the 1-based character position and what
  was expected;
* [`stlqp.logic.stl_semantics`][stlqp.logic.stl_semantics]:
  [`robustness_signal`][stlqp.logic.stl_semantics.robustness_signal] and
  [`robustness`][stlqp.logic.stl_semantics.robustness], the discrete-time quantitative semantics
  of Donze and Maler (FORMATS 2010) on the sample times ``T``: a predicate has
  the signal ``rho_P(t_k) = -h_P(x(t_k))`` and, for instance,
  ``rho(G_I phi, t) = min_{t' in T, t' in t+I} rho(phi, t')``.

The semantics in full and the algorithms: ``docs/method.md``, "Verification".
"""

from __future__ import annotations

from stlqp.logic.stl_formula import (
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
    Until,
    conjuncts,
)
from stlqp.logic.stl_parse import STLSyntaxError, as_formula, parse
from stlqp.logic.stl_semantics import robustness, robustness_signal, robustness_signals

__all__ = [
    "STLSyntaxError",
    "Interval",
    "Formula",
    "Predicate",
    "Literal",
    "Not",
    "And",
    "Or",
    "Always",
    "Eventually",
    "Until",
    "RESERVED_WORDS",
    "parse",
    "as_formula",
    "robustness",
    "robustness_signal",
    "robustness_signals",
    "conjuncts",
]
