"""Shared test helpers. Area-specific fixtures live in their own test modules / helpers."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

# CI machines are small and shared: no per-example deadline, no "too slow" health check
# (properties are about results, never timing; performance lives in bench/).
settings.register_profile("rotclean", deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("rotclean")

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"
SHARED_ASSETS = ROOT.parent / "shared" / "assets"


def assert_same_rotation(a, b, atol=1e-9, err_msg=""):
    """Assert quaternion stacks ``a`` and ``b`` (xyzw) are the same rotations, q ~ -q."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    assert a.shape == b.shape, f"shape {a.shape} != {b.shape} {err_msg}"
    an = a / np.linalg.norm(a, axis=-1, keepdims=True)
    bn = b / np.linalg.norm(b, axis=-1, keepdims=True)
    d = np.abs(np.sum(an * bn, axis=-1))
    # 1 - |dot| ~ angle^2 / 8: compare the half-angle via the chordal distance instead
    dist = np.minimum(np.linalg.norm(an - bn, axis=-1), np.linalg.norm(an + bn, axis=-1))
    bad = dist > atol
    if np.any(bad):
        i = int(np.argmax(dist))
        raise AssertionError(
            f"{int(bad.sum())} of {bad.size} rotations differ (worst at {np.unravel_index(i, dist.shape)}: "
            f"{an.reshape(-1, 4)[i]} vs {bn.reshape(-1, 4)[i]}, dist {dist.reshape(-1)[i]:.3g}, "
            f"|dot| {d.reshape(-1)[i]:.17g}) {err_msg}")


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


def require_validator() -> bool:
    """True when CI demands the Khronos validator (tests must fail, not skip, without it)."""
    return os.environ.get("ROTCLEAN_REQUIRE_VALIDATOR", "") not in ("", "0")
