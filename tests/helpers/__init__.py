"""Helpers shared by the test modules (import them as ``from helpers import ...``,
``from helpers.cli import ...``); fixtures live in ``tests/conftest.py``."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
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

# the sample generators (samples/synth_gltf.py, samples/synth_usd.py) are scripts, not a package
if str(SAMPLES) not in sys.path:
    sys.path.insert(0, str(SAMPLES))
