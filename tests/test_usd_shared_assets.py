"""Every USD file in ../shared/assets through inspect, check, clean -o, --override and
--resample bezier --fps 24 (issue 11, "done when"):

* no ``unsupported`` warning is left for value clips, animated matrices or splines;
* playback (``ComputeLocalToWorldTransform`` of the prims with rotation channels, the
  interpolated rotations of SkelAnimations, at 200 times) is unchanged by the fix-only
  cleans, except on the prims where a listed fix changes it on purpose (sign flips, Euler
  wraps, matrix shrink): the assertion message names each such prim and its fix;
* each output opens with the same set of resolved layers as its input (the root replaced).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from pxr import Tf, Usd, UsdGeom, UsdSkel

from helpers.usd import SHARED
from pipeline import api

FILES = sorted(p for p in SHARED.rglob("*.usd*")
               if p.is_file() and p.suffix.lower() in (".usd", ".usda", ".usdc", ".usdz"))
#: fixes that change playback on purpose (report field -> name)
PURPOSEFUL = {"sign_flips_fixed": "sign flips", "euler_jumps_fixed": "Euler wraps",
              "matrix_shrink_fixed": "matrix shrink"}
#: degrees of rotation two playbacks may differ by and count as the same
SAME_DEG = 1e-3


def _open(path) -> Usd.Stage:
    with Tf.DiagnosticTrap() as trap:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
        trap.Clear()
    return stage


def _prim_of(target: str) -> str:
    return target[1:-1].split("[")[0].rsplit(".", 1)[0]


def _layers(path) -> set[str]:
    stage = _open(path)
    root = os.path.realpath(stage.GetRootLayer().realPath)
    # real paths on disk: shared/ may be reached through a symbolic link
    return {os.path.realpath(layer.realPath) for layer in stage.GetUsedLayers()
            if not layer.anonymous and os.path.realpath(layer.realPath) != root}


def _playback(path, prims, times) -> dict[str, np.ndarray]:
    """prim -> (T, ...) rotations as played: world rotation matrices of Xformables, unit
    quaternions (xyzw) of SkelAnimation rotations."""
    stage = _open(path)
    out = {}
    for p in prims:
        prim = stage.GetPrimAtPath(p)
        if not prim:
            continue
        if prim.IsA(UsdSkel.Animation):
            attr = UsdSkel.Animation(prim).GetRotationsAttr()
            out[p] = np.array([np.array(attr.Get(t)) for t in times], dtype=np.float64)
        elif prim.IsA(UsdGeom.Xformable):
            xf = UsdGeom.Xformable(prim)
            out[p] = np.array([np.array(xf.ComputeLocalToWorldTransform(t))[:3, :3]
                               for t in times])
    return out


def _degrees_apart(a: np.ndarray, b: np.ndarray) -> float:
    """Largest rotation between two playbacks (quaternions up to sign; matrices by the
    polar rotation of their linear parts, plus any change of scale, as degrees)."""
    if a.shape != b.shape:
        return float("inf")
    if a.shape[-1] == 4:
        a = a / np.linalg.norm(a, axis=-1, keepdims=True)
        b = b / np.linalg.norm(b, axis=-1, keepdims=True)
        d = np.abs(np.einsum("...i,...i->...", a, b)).clip(0, 1)
        return float(np.degrees(2 * np.arccos(d)).max())
    ua, sa, va = np.linalg.svd(a)
    ub, sb, vb = np.linalg.svd(b)
    ra, rb = ua @ va, ub @ vb
    cos = (np.einsum("tij,tij->t", ra, rb) - 1) / 2
    scale = np.abs(sa - sb).max() * 57.3                 # a shrink counts as a change too
    return float(max(np.degrees(np.arccos(cos.clip(-1, 1))).max(), scale))


def _sample_times(asset) -> np.ndarray:
    tc = [t * c.meta.get("time_codes_per_second", 24.0) for c in asset.channels
          for t in (c.times[:1].tolist() + c.times[-1:].tolist())]
    lo, hi = (min(tc), max(tc)) if tc else (0.0, 1.0)
    return np.linspace(lo, hi if hi > lo else lo + 1, 200)


def _changes(src, dst, asset, report) -> tuple[dict, dict]:
    """(prims whose playback changed -> degrees, prims with a purposeful fix -> fixes)."""
    prims = sorted({_prim_of(c.target) for c in asset.channels})
    times = _sample_times(asset)
    before, after = _playback(src, prims, times), _playback(dst, prims, times)
    moved = {p: _degrees_apart(before[p], after.get(p, np.zeros(0)))
             for p in before}
    moved = {p: d for p, d in moved.items() if d > SAME_DEG}
    fixes: dict[str, set] = {}
    for c in report.channels:
        for field, name in PURPOSEFUL.items():
            if getattr(c, field):
                fixes.setdefault(_prim_of(c.target), set()).add(name)
    return moved, fixes


@pytest.mark.parametrize("src", FILES, ids=[str(p.relative_to(SHARED)) for p in FILES])
def test_every_shared_usd_file_runs_through_and_keeps_playback(tmp_path, src):
    rep = api.inspect(src)
    left = [p for c in rep.channels for p in c.problems if p.code == "unsupported"]
    left += [w for w in rep.warnings if w.code == "unsupported"]
    for w in left:
        m = w.message.lower()
        assert not any(k in m for k in ("clip", "spline", "matrix", "xformop:transform")), w
    assert api.check(src).needs_fixing() == rep.needs_fixing()
    asset = api.read(src)
    for how, kw in (("copy", {"dst": tmp_path / "o" / src.name}),
                    ("override", {"override": tmp_path / "v" / f"{src.stem}.fix.usda"})):
        out = kw.get("dst") or kw["override"]
        out.parent.mkdir()
        report = api.clean_file(src, **kw)
        assert report.ok and Path(report.output) == out, how
        if src.suffix != ".usdz":
            layers = _layers(out)
            if how == "override":
                layers.discard(os.path.realpath(src))
            assert layers == _layers(src), how
        moved, fixes = _changes(src, out, asset, report)
        unexplained = {p: round(d, 4) for p, d in moved.items() if p not in fixes}
        assert not unexplained, (how, unexplained, fixes)
    (tmp_path / "r").mkdir()
    r = api.clean_file(src, tmp_path / "r" / src.name, resample="bezier", fps=24)
    assert r.ok and len(r.channels) == len(asset.channels)
    assert _open(tmp_path / "r" / src.name) is not None
