"""Benchmark of the Euler core and diagnostics against scipy / numpy, measured in one run.

Usage: .venv/bin/python bench/euler.py [N]      (default N = 1_000_000 keys)
Prints keys/s for each operation and the ratio against the peer doing the same work.
"""
from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.core.euler import quat_from_euler, euler_from_quat, unroll_euler  # noqa: E402
from pipeline.core.diagnostics import diagnose_quats, diagnose_euler  # noqa: E402
from pipeline.core.euler_auto import filter_euler  # noqa: E402


def best_of(fn, repeat=5):
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def row(name, n, ours, peer=None, peer_name=""):
    line = f"{name:<38} {n / ours / 1e6:8.1f} M keys/s"
    if peer is not None:
        line += f"   {peer_name}: {n / peer / 1e6:6.1f} M/s   ratio {peer / ours:5.2f}x"
    print(line)


def main(n: int = 1_000_000) -> None:
    from scipy.spatial.transform import Rotation
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 100.0, n)
    smooth = np.c_[3 * np.sin(0.7 * t), 1.2 * np.sin(1.3 * t), 0.4 * t]
    q = quat_from_euler(smooth, "xyz")
    wrapped = euler_from_quat(q, "xyz")              # primary solutions in [-pi, pi)
    swap = rng.random(n) < 0.1
    wrapped[swap] = np.c_[wrapped[swap, 0] + np.pi, np.pi - wrapped[swap, 1],
                          wrapped[swap, 2] + np.pi]
    print(f"numpy {np.__version__}, {n:,} keys, best of 5")
    row("quat_from_euler xyz", n, best_of(lambda: quat_from_euler(smooth, "xyz")),
        best_of(lambda: Rotation.from_euler("xyz", smooth).as_quat()), "scipy from_euler")
    row("euler_from_quat ZXZ", n, best_of(lambda: euler_from_quat(q, "ZXZ")),
        best_of(lambda: Rotation.from_quat(q).as_euler("ZXZ")), "scipy as_euler")
    ref = smooth + 0.1
    row("euler_from_quat xyz, reference", n,
        best_of(lambda: euler_from_quat(q, "xyz", reference=ref)))
    row("unroll_euler xyz (10% swaps)", n, best_of(lambda: unroll_euler(wrapped, "xyz")),
        best_of(lambda: np.unwrap(wrapped, axis=0)), "np.unwrap")
    locked = wrapped.copy()
    locked[::50, 1] = np.pi / 2                      # many short lock stretches
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        row("unroll_euler xyz, 2% lock keys", n, best_of(lambda: unroll_euler(locked, "xyz")))
    row("filter_euler auto xyz (10% swaps)", n,
        best_of(lambda: filter_euler(wrapped, "xyz", "auto", times=t)),
        best_of(lambda: unroll_euler(wrapped, "xyz")), "always (unroll_euler)")
    turns = smooth.copy()
    turns[::1000, 2] += 4 * np.pi                    # authored spikes: kept steps, evidence
    row("filter_euler auto xyz, 0.2% kept turns", n,
        best_of(lambda: filter_euler(turns, "xyz", "auto", times=t)),
        best_of(lambda: unroll_euler(turns, "xyz")), "always (unroll_euler)")
    flipped = q * np.where(rng.random(n) < 0.1, -1.0, 1.0)[:, None]
    row("diagnose_quats", n, best_of(lambda: diagnose_quats(t, flipped, "t")))
    row("diagnose_euler", n, best_of(lambda: diagnose_euler(t, wrapped, "xyz", "t")))
    tv_raw = np.abs(np.diff(np.unwrap(wrapped, axis=0), axis=0)).sum()
    tv_out = np.abs(np.diff(unroll_euler(wrapped, "xyz"), axis=0)).sum()
    tv_true = np.abs(np.diff(smooth, axis=0)).sum()
    print(f"total variation: np.unwrap {tv_raw:.1f}, unroll_euler {tv_out:.1f}, "
          f"source track {tv_true:.1f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1_000_000)
