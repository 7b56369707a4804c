"""Sets ``{x | h(x) <= 0}`` whose ``h`` is an expression written by the user.

Problem solved
--------------
A spec file may describe a set by its function, ``expr = "x**2 + y**2 - 1"``
(the ``expr`` kind of the spec format, docs/spec-format.md).
[`ExpressionSet`][stlqp.sets.expression.ExpressionSet] compiles the text with [`stlqp.core.expr`][stlqp.core.expr] (a
whitelist parser, never ``eval``) into ``h`` and its exact symbolic gradient.

Key points
----------
* ``h`` is given by the set's own ``value_and_gradient`` (NumPy batches) and
  ``value_and_gradient_list`` (plain floats), not by a kernel ``formula``:
  the controller's generated code calls such a set as an opaque object.
* Unlike the other kinds, ``h`` is not distance-like in general, so margins
  over such a set are in units of ``h``.
* The set is smooth unless the expression uses ``abs``, ``min`` or ``max``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.sets.base import Set

if TYPE_CHECKING:
    import sympy

    from stlqp.core.expr import ScalarWithGradient

__all__ = ["ExpressionSet"]


@dataclass(frozen=True, eq=False)
class ExpressionSet(Set):
    """The set ``{x | h(x) <= 0}`` of a spec's ``expr = "..."``.

    ``h`` and its gradient are compiled by
    [`stlqp.core.expr.compile_scalar_with_gradient`][stlqp.core.expr.compile_scalar_with_gradient] (exact symbolic
    derivative). Unlike the other kinds, **this** ``h`` **is not
    distance-like** in general: ``h = x**2 + y**2 - 1`` is ``3`` at distance
    1 from the unit circle. Margins (``controller.margin``) and the verified
    robustness of a formula over such a set are therefore in units of ``h``,
    not of distance. Write a distance-like expression (``sqrt(x**2 + y**2) -
    1``) when margins should be distances.

    The set is flagged smooth unless the expression uses ``abs``, ``min`` or
    ``max``; a non-smooth expression set cannot be used by the controller.
    Where the derivative is ``0/0`` at a point where ``h`` is finite (the
    centre of ``sqrt(x**2 + y**2) - 1``, a single point where ``h`` is not
    differentiable), the gradient entry is taken as 0, as
    [`Ball`][stlqp.sets.smooth.Ball] does at its centre; an infinite derivative is
    kept (and refused by the controller).

    Parameters
    ----------
    text : str
        The expression.
    names : tuple of str
        The state names, in order.
    where : str, optional
        Prefix of error messages (the spec key).

    Raises
    ------
    stlqp.core.expr.ExpressionError
        For an expression that is refused.
    """

    #: ``h`` is the user's expression: not distance-like in general (class docstring).
    distance_like = False

    text: str
    names: tuple[str, ...]
    where: str = field(default="", compare=False)
    _compiled: ScalarWithGradient = field(init=False, repr=False, compare=False)
    _smooth: bool = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        import sympy  # here: SymPy costs most of a second to import, and only expression sets need it

        from stlqp.core.expr import compile_scalar_with_gradient

        names = tuple(self.names)
        compiled = compile_scalar_with_gradient(self.text, names, self.where)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "_compiled", compiled)
        object.__setattr__(self, "_smooth", not compiled.expr.has(sympy.Abs, sympy.Min, sympy.Max))

    @property
    def smooth(self) -> bool:  # type: ignore[override]  # read-only, from the expression; a class attribute elsewhere
        return self._smooth

    @property
    def dim(self) -> int:
        return len(self.names)

    @property
    def expression(self) -> sympy.Expr:
        """The SymPy expression of ``h``."""
        return self._compiled.expr

    def value(self, x: ArrayLike) -> NDArray[np.float64] | np.float64:
        return self._compiled.value(x)

    def gradient(self, x: ArrayLike) -> NDArray[np.float64]:
        return self.value_and_gradient(x)[1]

    def value_and_gradient(self, x: ArrayLike) -> tuple[NDArray[np.float64] | np.float64, NDArray[np.float64]]:
        with np.errstate(invalid="ignore", divide="ignore"):
            value, grad = self._compiled.value_and_gradient(x)
        undefined = np.isnan(grad) & np.isfinite(value)[..., None]
        if np.any(undefined):
            grad = np.where(undefined, 0.0, grad)
        return value, grad

    def value_and_gradient_list(self, x: list[float]) -> tuple[float, list[float]]:
        out = self._compiled.both.floats(x)  # plain math (expr.ExpressionFunction.floats)
        value, grad = out[0], out[1:]
        if math.isfinite(value) and not all(map(math.isfinite, grad)):
            grad = [0.0 if math.isnan(g) else g for g in grad]
        return value, grad

    def describe(self) -> str:
        return f"expression {self.text} <= 0"
