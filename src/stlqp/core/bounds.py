"""Linear inequalities ``A x <= b`` that are a box: their bounds per coordinate, without a linear program.

Problem solved
--------------
Whether a polytope ``{x | A x <= b}`` is empty, and its bounding box, take a
linear program in general (SciPy's optimiser, which costs about a second to
import). Input limits and the smoothed boxes of spec files are mostly boxes:
every row constrains one coordinate, ``a x_j <= b`` is ``x_j <= b / a`` for
``a > 0`` and ``x_j >= b / a`` for ``a < 0``, and the polytope is the product
of the intervals between the tightest of them. [`axis_bounds`][stlqp.core.bounds.axis_bounds]
gives those intervals (empty where ``lower > upper``, unbounded where
``inf``), or ``None`` for a polytope that is not of this form.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["axis_bounds"]


def axis_bounds(A: ArrayLike, b: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """``(lower, upper)`` per coordinate when every row of ``A`` has exactly one nonzero entry, else ``None``.

    Parameters
    ----------
    A : array_like, shape (N, n)
    b : array_like, shape (N,)

    Returns
    -------
    (lower, upper) or None
        ``-inf`` / ``inf`` where no row bounds a coordinate that way; the
        polytope is empty exactly when ``lower > upper`` somewhere.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    b = np.asarray(b, dtype=float).reshape(-1)
    n = A.shape[1]
    if np.count_nonzero(A, axis=1).tolist() != [1] * A.shape[0]:
        return None
    column = np.abs(A).argmax(axis=1)
    scale = A[np.arange(A.shape[0]), column]
    bound = b / scale
    upper = np.full(n, np.inf)
    lower = np.full(n, -np.inf)
    np.minimum.at(upper, column[scale > 0], bound[scale > 0])
    np.maximum.at(lower, column[scale < 0], bound[scale < 0])
    return lower, upper
