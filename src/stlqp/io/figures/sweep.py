"""``robustness_hist.png`` of ``stlqp sweep``: the robustness of every sampled start, and where they are.

A bar chart of the robustness of the formula (on the exact sets) over the
runs of a sweep, with the line at 0 (satisfied to its right) and the
satisfaction rate with its 95 % interval in the title; beside it, when the
starts are given, a map of the sampled starts on two state coordinates
coloured by their robustness (a region-of-satisfaction map: where the
formula holds, where it fails). ``stlqp.sweep`` passes the numbers in.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from numpy.typing import ArrayLike, NDArray

__all__ = ["robustness_histogram"]


def _histogram_bins(values: NDArray[np.float64]) -> list[float] | int:
    """Bin edges that show every run, also when all robustness values (nearly) coincide.

    Matplotlib's automatic range for values that agree to 1e-11 (every run of
    scenario 2 ends at the reach margin 0.05) makes bins narrower than a pixel,
    so the bars vanish; only then is the range widened (by 1 % of the
    magnitude, at least 5e-4, on each side). The line at 0 keeps 0 in view.
    """
    if values.size == 0:
        return 10
    bins = min(60, max(10, int(np.sqrt(values.size))))
    lo, hi = float(values.min()), float(values.max())
    floor = max(1e-6 * max(abs(lo), abs(hi)), 1e-9)
    if hi - lo > floor:  # a real spread: Matplotlib's range is fine
        return bins
    half = max(0.01 * max(abs(lo), abs(hi)), 5e-4)  # all (nearly) equal: one visible bar
    return np.linspace(lo - half, hi + half, bins + 1).tolist()  # a Sequence[float], as Axes.hist is typed


def robustness_histogram(
    robustness: ArrayLike,
    spec: str,
    satisfied: int,
    samples: int,
    rate: tuple[float, float, float],
    starts: ArrayLike | None = None,
    plane: tuple[int, int] = (0, 1),
    names: tuple[str, ...] = (),
) -> Figure:
    """Histogram of the robustness of every run of a sweep.

    Parameters
    ----------
    robustness : array_like
        One value per run; non-finite values (diverged runs) are left out.
    spec : str
        Name of the spec (title; cut to 60 characters).
    satisfied, samples : int
        Runs that satisfy the formula, and all runs.
    rate : (float, float, float)
        The satisfaction rate and the low and high ends of its 95 % interval.
    starts : array_like, shape (samples, n), optional
        The sampled initial states: drawn on the coordinates ``plane`` (``x`` against the
        robustness for a 1-D state), coloured by robustness, satisfied ``o``, failed ``x``.
    plane : (int, int)
    names : tuple of str
        The state names (axis labels).

    Returns
    -------
    Figure
    """
    rob = np.asarray(robustness, dtype=float)
    X = None if starts is None else np.atleast_2d(np.asarray(starts, dtype=float))
    fig = Figure(figsize=(14, 5) if X is not None else (8, 4.5), layout="constrained")
    if X is not None:
        ax, ax_map = fig.subplots(1, 2, width_ratios=(1.0, 1.1))
        _start_map(ax_map, X, rob, plane, names)
    else:
        ax = fig.subplots()
    finite = rob[np.isfinite(rob)]
    ax.hist(finite, bins=_histogram_bins(finite), color="#4c72b0", alpha=0.85, edgecolor="white", linewidth=0.5)
    ax.axvline(0.0, color="#d62728", ls="--", label="robustness 0 (boundary)")
    ax.set_xlabel("robustness of the formula (exact sets)")
    ax.set_ylabel("runs")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    name = spec if len(spec) <= 60 else spec[:57] + "..."
    value, low, high = rate
    ax.set_title(
        f"{name}\n{satisfied}/{samples} satisfied ({100 * value:.1f} %, 95 % CI {100 * low:.1f}-{100 * high:.1f} %)",
        fontsize=10,
    )
    ax.legend()
    ax.grid(alpha=0.3)
    return fig


def _start_map(ax, X: NDArray[np.float64], rob: NDArray[np.float64], plane: tuple[int, int], names) -> None:
    """The sampled starts coloured by robustness (diverging around 0), satisfied ``o``, failed ``x``."""
    from matplotlib.colors import TwoSlopeNorm

    finite = np.isfinite(rob)
    shown = np.where(finite, rob, np.nan)
    low = float(np.nanmin(shown)) if np.any(finite) else -1.0
    high = float(np.nanmax(shown)) if np.any(finite) else 1.0
    # red below 0 and green above it, each side over its own range (a margin of 0.05 is as green as it gets)
    norm = TwoSlopeNorm(vcenter=0.0, vmin=min(low, -1e-9), vmax=max(high, 1e-9))
    a, b = plane if X.shape[1] >= 2 else (0, 0)
    xs = X[:, a]
    ys = X[:, b] if X.shape[1] >= 2 else shown
    ok = shown > 0.0
    points = None
    for mask, marker, label in ((ok, "o", "satisfied"), (~ok & finite, "x", "not satisfied")):
        if np.any(mask):
            points = ax.scatter(
                xs[mask], ys[mask], c=shown[mask], cmap="RdYlGn", norm=norm, marker=marker, s=22, label=label
            )
    if np.any(~finite):
        ax.scatter(xs[~finite], ys[~finite], color="k", marker="x", s=22, label="diverged")
    if points is not None:
        ax.figure.colorbar(points, ax=ax, label="robustness")
    ax.set_xlabel(_name(names, a))
    ax.set_ylabel(_name(names, b) if X.shape[1] >= 2 else "robustness")
    ax.set_title("sampled starts, coloured by robustness", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)


def _name(names, i: int) -> str:
    return names[i] if i < len(names) else f"x[{i}]"
