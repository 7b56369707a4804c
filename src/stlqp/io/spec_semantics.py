"""The ``semantics`` and ``sample_every`` keys of ``[spec]``: a formula checked at the instants ``k T`` only.

Problem solved
--------------
By default the formula holds in continuous time (every sample of the run, the sets kept between
them). A spec written for a discrete-time tool (stlpy's benchmarks: one step per time unit) means
the formula at its steps: ``semantics = "sampled"`` with ``sample_every = T`` says so. The reader
checks the keys, then plans the continuous-time strengthening for the spec's initial states
([`stlqp.logic.sampled.sampled_strengthening`][stlqp.logic.sampled.sampled_strengthening]) so that
a formula without one is refused before any run. Format: ``docs/spec-format.md``, ``[spec]``; the
rules: ``docs/method.md``, "Sampled semantics".
"""

from __future__ import annotations

from stlqp.io.spec_format import DEFAULTS
from stlqp.io.spec_reader import Reader

__all__ = ["SEMANTICS", "read_sample_every"]

#: The values of ``spec.semantics``.
SEMANTICS = ("continuous", "sampled")


def read_sample_every(r: Reader, table: dict, dt: float) -> float | None:
    """``spec.sample_every`` when ``spec.semantics = "sampled"``, else ``None`` (``FILE: spec.KEY: ...`` on bad input).

    Parameters
    ----------
    r : Reader
    table : dict
        The ``[spec]`` table.
    dt : float
        ``controller.dt``: the instants must be control instants (the verifier reads the run there).
    """
    semantics = r.choice(table.get("semantics", DEFAULTS["spec.semantics"]), "spec.semantics", SEMANTICS)
    if semantics == "continuous":
        if "sample_every" in table:
            r.fail("spec.sample_every", 'is for semantics = "sampled"; remove it or set spec.semantics = "sampled"')
        return None
    if "sample_every" not in table:
        r.fail("spec.semantics", '"sampled" needs spec.sample_every, the period T of the instants k T (seconds)')
    period = r.number(table["sample_every"], "spec.sample_every", positive=True)
    steps = period / dt
    if abs(steps - round(steps)) > 1e-6 * max(1.0, steps) or round(steps) < 1:
        r.fail(
            "spec.sample_every",
            f"must be a multiple of controller.dt = {dt:g} (the instants are read on the run's samples), got {period:g}",
        )
    return float(period)
