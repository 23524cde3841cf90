"""Fixtures shared by every test module (helpers to import are in ``tests/helpers/``)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

# CI machines are small and shared: no per-example deadline, no "too slow" health check
# (properties are about results, never timing; performance lives in bench/).
settings.register_profile("rotclean", deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("rotclean")

from helpers import ROOT, SAMPLES, SHARED_ASSETS, assert_same_rotation  # noqa: F401,E402


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


@pytest.fixture(scope="session")
def synth(tmp_path_factory):
    """The generated USD sample set (samples/synth_usd.py), made once per session. Tests
    copy what they modify (helpers.usd.copy_sample)."""
    from synth_usd import generate
    return generate(tmp_path_factory.mktemp("synth_usd"))
