"""Hypothesis profiles of the suite (loaded by test/conftest.py).

``ci`` (the default) replays a fixed, derandomized sequence: a CI failure names the same
example on every run. ``bench`` draws fresh random examples (the seed is printed with
any failure) and ten times as many of them::

    GMMKVS_HYPOTHESIS_PROFILE=bench .venv/bin/python -m pytest test/test_gate_boundaries.py

Property tests give their CI count through :func:`examples`, so the bench profile
scales it.
"""
from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

PROFILE = os.environ.get("GMMKVS_HYPOTHESIS_PROFILE", "ci")
_FACTOR = {"ci": 1, "bench": 10}
_COMMON = dict(deadline=None, database=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

settings.register_profile("ci", derandomize=True, **_COMMON)
settings.register_profile("bench", derandomize=False, print_blob=True, **_COMMON)
if PROFILE not in _FACTOR:
    raise ValueError(f"GMMKVS_HYPOTHESIS_PROFILE={PROFILE!r}: use one of {sorted(_FACTOR)}")
settings.load_profile(PROFILE)


def examples(n: int) -> int:
    """Number of examples for a property whose CI count is ``n``."""
    return int(n) * _FACTOR[PROFILE]
