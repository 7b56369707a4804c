"""``robustness_hist.png`` of ``stlqp sweep``: the robustness of every sampled start.

One bar chart of the robustness of the formula (on the exact sets) over the
runs of a sweep, with the line at 0 (satisfied to its right) and the
satisfaction rate with its 95 % interval in the title. ``stlqp.sweep`` passes
the numbers in.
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
    robustness: ArrayLike, spec: str, satisfied: int, samples: int, rate: tuple[float, float, float]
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

    Returns
    -------
    Figure
    """
    rob = np.asarray(robustness, dtype=float)
    fig = Figure(figsize=(8, 4.5), layout="constrained")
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
