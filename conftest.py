"""Shared pytest configuration: the Hypothesis settings profiles.

``ci`` is derandomized (the same examples on every run, so CI is reproducible)
and is selected automatically when the environment variable ``CI`` is set, or
explicitly with ``HYPOTHESIS_PROFILE=ci``.  ``dev`` is the default for local
runs: randomized, so new counterexamples keep being searched for.
"""

import os

from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    derandomize=True,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "dev",
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
_default = "ci" if os.environ.get("CI") else "dev"
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", _default))
