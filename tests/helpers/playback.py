"""Playback of USD stages as a viewer sees it: world transforms of every Xformable prim at
many times, and the largest rotation difference between two stages (input vs output)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from pxr import Usd, UsdGeom


def xformable_paths(stage: Usd.Stage) -> list[str]:
    return [str(p.GetPath()) for p in stage.Traverse() if p.IsA(UsdGeom.Xformable)]


def animated_range(stage: Usd.Stage) -> tuple[float, float]:
    """First and last time sample (stage time codes) of any xform op on the stage."""
    times = []
    for path in xformable_paths(stage):
        for op in UsdGeom.Xformable(stage.GetPrimAtPath(path)).GetOrderedXformOps():
            times.extend(op.GetAttr().GetTimeSamples())
    return (min(times), max(times)) if times else (0.0, 1.0)


def playback(path, times) -> dict[str, np.ndarray]:
    """``{prim path: (T, 4, 4)}`` of ``ComputeLocalToWorldTransform`` at each time code."""
    stage = Usd.Stage.Open(str(path))
    cache = UsdGeom.XformCache()
    out = {}
    for p in xformable_paths(stage):
        prim = stage.GetPrimAtPath(p)
        mats = []
        for t in times:
            cache.SetTime(Usd.TimeCode(float(t)))
            mats.append(np.array(cache.GetLocalToWorldTransform(prim)))
        out[p] = np.array(mats)
    return out


def rotation_angle_deg(ma: np.ndarray, mb: np.ndarray) -> np.ndarray:
    """Angle (degrees) of the relative rotation of the 3x3 parts (scale divided out)."""
    ra = ma[..., :3, :3] / np.linalg.norm(ma[..., :3, :3], axis=-1, keepdims=True)
    rb = mb[..., :3, :3] / np.linalg.norm(mb[..., :3, :3], axis=-1, keepdims=True)
    rel = np.einsum("...ij,...kj->...ik", ra, rb)
    # sin from the antisymmetric part and cos from the trace: accurate for small angles
    w = np.stack([rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0],
                  rel[..., 1, 0] - rel[..., 0, 1]], axis=-1)
    return np.degrees(np.arctan2(0.5 * np.linalg.norm(w, axis=-1),
                                 0.5 * (np.trace(rel, axis1=-2, axis2=-1) - 1.0)))


def max_playback_diff(a, b, times) -> float:
    """Largest rotation difference (degrees) between the world transforms of the same prims
    of stages ``a`` and ``b`` at ``times``; both must have the same Xformable prims."""
    pa, pb = playback(a, times), playback(b, times)
    assert set(pa) == set(pb), sorted(set(pa) ^ set(pb))
    assert pa, f"{a}: no Xformable prims"
    return max(float(rotation_angle_deg(pa[k], pb[k]).max()) for k in pa)


def sample_times(path: Path, n: int = 200) -> np.ndarray:
    t0, t1 = animated_range(Usd.Stage.Open(str(path)))
    return np.linspace(t0, t1, n)
