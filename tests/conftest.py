"""Test-suite configuration: Hypothesis profiles.

``make test`` on a developer machine explores new random cases on every run
(Hypothesis' default profile, with its example database in ``.hypothesis/``), so
property tests keep finding new inputs over time. CI sets
``HYPOTHESIS_PROFILE=ci`` (see ``.ci/run``): the same properties over the same
number of random cases, but drawn from a fixed seed, so a clean-clone run is
reproducible and a failure there can be replayed exactly from its log.
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
