"""USD end-to-end clean benchmark (one run, figures and ratios printed; never a timed test).

    .venv/bin/python bench/usd.py [--prims 100] [--samples 5000]

Two assets: PRIMS prims x SAMPLES samples of ``xformOp:rotateXYZ`` (wrapped, with jumps), and
the same as one SkelAnimation of PRIMS joints. For each, rotclean's end-to-end clean
(read -> clean -> write .usdc) is timed against a naive peer measured in the same run:
``Usd.Attribute.Get`` per sample, the same cleaning (``clean_channel``), ``Usd.Attribute.Set``
per sample, export. Only the I/O differs.

Then the floor (issue 15): rotclean's fix-only ``clean_file`` of the rotateXYZ asset against
an Sdf-level read of every sample plus the write-back of the same values (``spec.GetInfo
('timeSamples')`` per attribute, ``Sdf.Layer.SetTimeSample`` per sample under one
``Sdf.ChangeBlock``, ``Export``), the least any tool that rewrites the samples does; the two
run interleaved ``--repeat`` times, each one's fastest run is kept. Goal: <= 1.5x.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt  # noqa: E402

from pipeline import api  # noqa: E402
from pipeline.clean import clean_channel  # noqa: E402
from pipeline.model import RotationChannel  # noqa: E402


def make_xform_asset(path: Path, prims: int, n: int, rng) -> None:
    layer = Sdf.Layer.CreateNew(str(path))
    stage = Usd.Stage.Open(layer)
    times = np.arange(n, dtype=float).tolist()
    for i in range(prims):
        UsdGeom.Xform.Define(stage, f"/W/P{i}").AddRotateXYZOp()
    for i in range(prims):
        ang = np.cumsum(rng.uniform(-4, 12, size=(n, 3)), axis=0)
        ang = (ang + 180.0) % 360.0 - 180.0                       # wrapped
        vals = Vt.Vec3fArray.FromNumpy(ang.astype(np.float32))
        p = Sdf.Path(f"/W/P{i}.xformOp:rotateXYZ")
        with Sdf.ChangeBlock():
            for t, v in zip(times, vals):
                layer.SetTimeSample(p, t, v)
    layer.Save()


def make_skel_asset(path: Path, joints: int, n: int, rng) -> None:
    layer = Sdf.Layer.CreateNew(str(path))
    stage = Usd.Stage.Open(layer)
    anim = UsdSkel.Animation.Define(stage, "/Anim")
    anim.CreateJointsAttr([f"j{j}" for j in range(joints)])
    rot = anim.CreateRotationsAttr()
    q = rng.normal(size=(joints, 4)) * 0.05 + np.array([0, 0, 0, 1.0])
    p = rot.GetPath()
    with Sdf.ChangeBlock():
        for t in range(n):
            step = rng.normal(size=(joints, 4)) * 0.02
            q = q + step
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            flip = np.where(rng.random(joints) < 0.02, -1.0, 1.0)[:, None]
            layer.SetTimeSample(p, float(t), Vt.QuatfArray.FromNumpy((q * flip).astype(np.float32)))
    layer.Save()


def naive_xform(src: Path, dst: Path) -> None:
    """The peer: Usd.Attribute.Get/Set per sample, cleaning with the same core functions."""
    stage = Usd.Stage.Open(str(src))
    for prim in stage.Traverse():
        attr = prim.GetAttribute("xformOp:rotateXYZ")
        if not attr:
            continue
        times = attr.GetTimeSamples()
        vals = np.radians(np.array([list(attr.Get(t)) for t in times], dtype=np.float64))
        ch = RotationChannel(str(attr.GetPath()), np.array(times) / 24.0, vals,
                             representation="euler", order="xyz")
        fixed = np.degrees(clean_channel(ch)[0].values)
        for t, v in zip(times, fixed):
            attr.Set(Gf.Vec3f(*map(float, v)), t)
    stage.GetRootLayer().Export(str(dst))


def naive_skel(src: Path, dst: Path) -> None:
    stage = Usd.Stage.Open(str(src))
    attr = stage.GetAttributeAtPath("/Anim.rotations")
    times = attr.GetTimeSamples()
    q = np.stack([np.array(attr.Get(t), dtype=np.float64) for t in times])
    for j in range(q.shape[1]):
        ch = RotationChannel(f"j{j}", np.array(times) / 24.0, q[:, j])
        q[:, j] = clean_channel(ch)[0].values
    for t, v in zip(times, q):
        attr.Set(Vt.QuatfArray([Gf.Quatf(float(w), float(x), float(y), float(z))
                                for x, y, z, w in v]), t)
    stage.GetRootLayer().Export(str(dst))


def floor_xform(src: Path, dst: Path) -> None:
    """The floor: every sample read at the Sdf level and written back unchanged, exported."""
    layer = Sdf.Layer.FindOrOpen(str(src))
    layer.Reload()                       # read from the file each run, as clean_file does
    paths = []
    layer.Traverse(Sdf.Path.absoluteRootPath,
                   lambda p: paths.append(p) if p.IsPropertyPath() else None)
    out = Sdf.Layer.CreateAnonymous(".usdc")
    out.TransferContent(layer)
    with Sdf.ChangeBlock():
        for p in paths:
            spec = layer.GetAttributeAtPath(p)
            if spec is None or not spec.HasInfo("timeSamples"):
                continue
            samples = spec.GetInfo("timeSamples")
            set_sample = out.SetTimeSample
            for t, v in samples.items():
                set_sample(p, t, v)
    out.Export(str(dst))


def floor_ratio(src: Path, d: Path, repeat: int) -> tuple[float, float]:
    """Best wall of rotclean's fix-only clean_file and of the floor, run interleaved."""
    best = [float("inf"), float("inf")]
    for _ in range(repeat):
        best[0] = min(best[0], timed(api.clean_file, src, d / "fix.usdc", overwrite=True))
        best[1] = min(best[1], timed(floor_xform, src, d / "floor.usdc"))
    return best[0], best[1]


def timed(fn, *a, **kw) -> float:
    t0 = time.perf_counter()
    fn(*a, **kw)
    return time.perf_counter() - t0


def phases(src: Path, dst: Path) -> dict[str, float]:
    t0 = time.perf_counter()
    asset = api.read(src)
    t1 = time.perf_counter()
    api.clean(asset)
    t2 = time.perf_counter()
    api.write(asset, dst, overwrite=True)
    t3 = time.perf_counter()
    return {"read": t1 - t0, "clean": t2 - t1, "write": t3 - t2, "total": t3 - t0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prims", type=int, default=100)
    ap.add_argument("--samples", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=5,
                    help="interleaved rounds of rotclean and the floor (fastest kept)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(7)
    n_total = args.prims * args.samples
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        rows = []
        for label, make, naive in (("rotateXYZ", make_xform_asset, naive_xform),
                                   ("SkelAnimation", make_skel_asset, naive_skel)):
            src = d / f"{label}.usdc"
            make(src, args.prims, args.samples, rng)
            ph = phases(src, d / f"{label}.out.usdc")
            # end-to-end through the public entry point (what the CLI runs)
            ours = timed(api.clean_file, src, d / f"{label}.cf.usdc")
            peer = timed(naive, src, d / f"{label}.naive.usdc")
            check = api.read(d / f"{label}.cf.usdc")
            peer_check = api.read(d / f"{label}.naive.usdc")
            same = all(np.allclose(a.values, b.values, atol=1e-5)
                       for a, b in zip(check.channels, peer_check.channels))
            rows.append((label, ph, ours, peer, same))
            if label == "rotateXYZ":
                fix, floor = floor_ratio(src, d, args.repeat)
        print(f"USD clean, {args.prims} x {args.samples} samples = {n_total:,} rotation samples")
        for label, ph, ours, peer, same in rows:
            print(f"\n{label}:")
            print(f"  read  {ph['read']:.3f} s  ({ph['read'] / n_total * 1e6:.2f} us/sample)")
            print(f"  clean {ph['clean']:.3f} s")
            print(f"  write {ph['write']:.3f} s  ({ph['write'] / n_total * 1e6:.2f} us/sample)")
            print(f"  rotclean clean_file end to end: {ours:.3f} s "
                  f"(target <= 2 s: {'ok' if ours <= 2.0 else 'MISSED'})")
            print(f"  naive Usd.Attribute.Get/Set loop: {peer:.3f} s")
            print(f"  speed-up: {peer / ours:.1f}x (target >= 3x: "
                  f"{'ok' if peer / ours >= 3 else 'MISSED'}); same result: {same}")
        ok = "PASS" if fix <= 1.5 * floor else "FAIL"
        print(f"\nfloor (issue 15), best of {args.repeat} interleaved:")
        print(f"  USD fix-only clean_file {fix:.3f} s vs Sdf read + write-back of every "
              f"sample {floor:.3f} s: ratio {fix / floor:.2f} (goal <= 1.5)  {ok}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
