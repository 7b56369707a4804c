"""The ``[disturbance]`` table of spec files: an additive bounded disturbance of the plant.

Problem solved
--------------
A spec states the disturbance its plant meets, ``x' = f + g u + w`` with
``|w| <= bound`` (per component, or Euclidean), the signal the simulator
applies (``uniform``, ``constant``, ``adversarial``) and whether the
controller's rows are made robust to it (``robust``, true by default: the
bound is the user's statement of what the plant may do, and only the robust
rows keep their guarantees under it). Format: ``docs/spec-format.md``,
"[disturbance]"; the mathematics: ``docs/method.md``, "Bounded disturbances".
"""

from __future__ import annotations

from collections.abc import Sequence

from stlqp.io.spec_format import DEFAULTS
from stlqp.io.spec_reader import Reader
from stlqp.models.disturbance import KINDS, NORMS, Disturbance

__all__ = ["DISTURBANCE_KEYS", "read_disturbance"]

#: The keys of ``[disturbance]``.
DISTURBANCE_KEYS = ("bound", "kind", "norm", "seed", "direction", "robust")


def read_disturbance(r: Reader, raw: object, state: Sequence[str]) -> Disturbance | None:
    """``[disturbance]`` of a spec, or ``None`` when it is absent (``FILE: disturbance.KEY: ...`` on bad input)."""
    if raw is None:
        return None
    table = r.table(raw, "disturbance")
    r.keys(table, "disturbance", DISTURBANCE_KEYS, ("bound",))
    bound = r.number(table["bound"], "disturbance.bound", nonnegative=True)
    d = DEFAULTS
    kind = r.choice(table.get("kind", d["disturbance.kind"]), "disturbance.kind", KINDS)
    norm = r.choice(table.get("norm", d["disturbance.norm"]), "disturbance.norm", NORMS)
    seed = r.integer(table.get("seed", d["disturbance.seed"]), "disturbance.seed", minimum=0)
    robust = r.boolean(table.get("robust", d["disturbance.robust"]), "disturbance.robust")
    direction = None
    if "direction" in table:
        values = r.vector(table["direction"], "disturbance.direction", len(state), "one per state")
        if not values.any():
            r.fail("disturbance.direction", "must not be all zero")
        direction = tuple(float(v) for v in values)
    return Disturbance(bound, kind, norm, seed, direction, robust)
