"""Generated inputs for tests/test_world.py: a glTF joint chain (rigid or skinned mesh, or no
mesh), a UsdSkel chain with a chosen metersPerUnit, and the independent players (three.js for
glTF, UsdSkel.BakeSkinning for USD)."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np

from . import ROOT
from .faults import glb_join

THREE_SKIN = ROOT / "tests" / "three_skin.mjs"


def wiggle(rng, n: int, joints: int, amp: float = 0.35) -> np.ndarray:
    """(joints, n, 4) smooth rotations about z (and a little x): sums of a few sines."""
    t = np.linspace(0, 1, n)
    out = np.empty((joints, n, 4))
    for j in range(joints):
        f = rng.uniform(0.5, 2.0, 3)
        ph = rng.uniform(0, 2 * np.pi, 3)
        az = amp * (np.sin(2 * np.pi * f[0] * t + ph[0])
                    + 0.3 * np.sin(2 * np.pi * 3 * f[1] * t + ph[1]))
        ax = 0.3 * amp * np.sin(2 * np.pi * f[2] * t + ph[2])
        qz = np.stack([0 * az, 0 * az, np.sin(az / 2), np.cos(az / 2)], axis=1)
        qx = np.stack([np.sin(ax / 2), 0 * ax, 0 * ax, np.cos(ax / 2)], axis=1)
        # qz * qx
        x1, y1, z1, w1 = qz.T
        x2, y2, z2, w2 = qx.T
        out[j] = np.stack([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                           w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                           w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                           w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2], axis=1)
    return out


class _Blob:
    def __init__(self):
        self.data = bytearray()
        self.views, self.accessors = [], []

    def add(self, arr, ctype=5126, atype="SCALAR", minmax=False):
        arr = np.ascontiguousarray(arr, dtype={5126: "<f4", 5123: "<u2", 5125: "<u4"}[ctype])
        while len(self.data) % 4:
            self.data.append(0)
        self.views.append({"buffer": 0, "byteOffset": len(self.data), "byteLength": arr.nbytes})
        self.data += arr.tobytes()
        acc = {"bufferView": len(self.views) - 1, "componentType": ctype,
               "count": int(arr.shape[0]), "type": atype}
        if minmax:
            flat = arr.reshape(arr.shape[0], -1)
            acc["min"], acc["max"] = flat.min(axis=0).tolist(), flat.max(axis=0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


#: the 12 triangles of :func:`cube`'s corners (index = 4x + 2y + z, each 0/1)
CUBE_TRIS = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])


def cube(center, half) -> np.ndarray:
    c = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    return np.asarray(center) + half * c


def chain_glb(path, *, joints=8, length=0.15, keys=60, mesh="rigid", seed=0,
              amp=0.35) -> Path:
    """A chain of ``joints`` nodes, each ``length`` m along +x from its parent, each with a
    rotation channel of ``keys`` keys over 2 s. ``mesh``: "rigid" (a 2 cm cube on the last
    node), "skinned" (a bar along the chain, each vertex on its nearest joint and the next)
    or None (no geometry)."""
    rng = np.random.default_rng(seed)
    q = wiggle(rng, keys, joints, amp)
    t = np.linspace(0, 2, keys)
    b = _Blob()
    nodes = [{"name": f"j{j}", "translation": [length if j else 0.0, 0, 0],
              **({"children": [j + 1]} if j + 1 < joints else {})} for j in range(joints)]
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": nodes}
    if mesh == "rigid":
        pos = b.add(cube([0.05, 0, 0], 0.01), atype="VEC3", minmax=True)
        idx = b.add(CUBE_TRIS.ravel(), 5125)
        nodes.append({"name": "tipmesh", "mesh": 0, "translation": [0, 0, 0]})
        nodes[joints - 1]["children"] = [joints]
        doc["meshes"] = [{"primitives": [{"attributes": {"POSITION": pos}, "indices": idx}]}]
    elif mesh == "skinned":
        xs = np.linspace(0, length * joints, 4 * joints + 1)
        pts = np.concatenate([np.stack([xs, np.full_like(xs, dy), np.zeros_like(xs)], 1)
                              for dy in (-0.02, 0.02)])
        seg = np.clip(pts[:, 0] / length, 0, joints - 1)
        j0 = np.floor(seg).astype(int)
        j1 = np.minimum(j0 + 1, joints - 1)
        w1 = seg - j0
        jj = np.stack([j0, j1, 0 * j0, 0 * j0], 1)
        ww = np.stack([1 - w1, w1, 0 * w1, 0 * w1], 1)
        pos = b.add(pts, atype="VEC3", minmax=True)
        ja = b.add(jj, 5123, "VEC4")
        wa = b.add(ww, atype="VEC4")
        ibm = np.stack([np.eye(4) for _ in range(joints)])
        ibm[:, 0, 3] = -length * np.arange(joints)
        ia = b.add(ibm.transpose(0, 2, 1).reshape(joints, 16), atype="MAT4")
        nodes.append({"name": "bar", "mesh": 0, "skin": 0})
        doc["scenes"][0]["nodes"].append(joints)
        doc["skins"] = [{"joints": list(range(joints)), "inverseBindMatrices": ia}]
        n = xs.shape[0]
        tri = [(k, k + 1, n + k + 1, k, n + k + 1, n + k) for k in range(n - 1)]
        idx = b.add(np.array(tri).ravel(), 5125)
        doc["meshes"] = [{"primitives": [{"attributes": {"POSITION": pos, "JOINTS_0": ja,
                                                         "WEIGHTS_0": wa}, "indices": idx}]}]
    ti = b.add(t, minmax=True)
    chans, samps = [], []
    for j in range(joints):
        samps.append({"input": ti, "output": b.add(q[j], atype="VEC4"), "interpolation": "LINEAR"})
        chans.append({"sampler": j, "target": {"node": j, "path": "rotation"}})
    doc["animations"] = [{"name": "wiggle", "channels": chans, "samplers": samps}]
    doc["accessors"], doc["bufferViews"] = b.accessors, b.views
    doc["buffers"] = [{"byteLength": len(b.data)}]
    path = Path(path)
    path.write_bytes(glb_join(doc, bytes(b.data)))
    return path


def three_skin(a, b, probe: dict, sample: dict | None = None) -> dict:
    """Run tests/three_skin.mjs on ``a`` and ``b`` (see the script); keys are animation
    indices as strings."""
    tf = Path(a).with_suffix(".times.json")
    tf.write_text(json.dumps({"probe": {str(k): list(map(float, v)) for k, v in probe.items()},
                              "sample": {str(k): list(map(float, v))
                                         for k, v in (sample or {}).items()}}))
    r = subprocess.run(["node", str(THREE_SKIN), str(a), str(b), str(tf)], capture_output=True,
                       text=True, timeout=600, check=False)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def usd_chain(path, *, meters_per_unit: float, joints=5, length=15.0, keys=40, seed=0,
              amp=0.35) -> Path:
    """A UsdSkel chain (SkelRoot, Skeleton, SkelAnimation, a skinned bar mesh), joint spacing
    ``length`` scene units, ``keys`` rotation samples at 24 tcps."""
    from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt
    rng = np.random.default_rng(seed)
    q = wiggle(rng, keys, joints, amp)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    stage.SetTimeCodesPerSecond(24)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(keys - 1)
    UsdSkel.Root.Define(stage, "/Rig")
    skel = UsdSkel.Skeleton.Define(stage, "/Rig/Skel")
    names = ["/".join(f"j{i}" for i in range(j + 1)) for j in range(joints)]
    skel.CreateJointsAttr(names)
    rest = [Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(length if j else 0, 0, 0)) for j in range(joints)]
    bind = [Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(length * j, 0, 0)) for j in range(joints)]
    skel.CreateRestTransformsAttr(rest)
    skel.CreateBindTransformsAttr(bind)
    anim = UsdSkel.Animation.Define(stage, "/Rig/Skel/Anim")
    anim.CreateJointsAttr(names)
    anim.CreateTranslationsAttr(Vt.Vec3fArray([Gf.Vec3f(length if j else 0, 0, 0)
                                               for j in range(joints)]))
    anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * joints))
    rot = anim.CreateRotationsAttr()
    for k in range(keys):
        rot.Set(Vt.QuatfArray([Gf.Quatf(float(q[j, k, 3]), float(q[j, k, 0]), float(q[j, k, 1]),
                                        float(q[j, k, 2])) for j in range(joints)]), k)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    mesh = UsdGeom.Mesh.Define(stage, "/Rig/Bar")
    xs = np.linspace(0, length * joints, 4 * joints + 1)
    pts = [Gf.Vec3f(float(x), float(dy), 0) for dy in (-0.1 * length, 0.1 * length) for x in xs]
    mesh.CreatePointsAttr(pts)
    n = len(xs)
    mesh.CreateFaceVertexCountsAttr([4] * (n - 1))
    mesh.CreateFaceVertexIndicesAttr([i for k in range(n - 1)
                                      for i in (k, k + 1, n + k + 1, n + k)])
    b = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    b.CreateSkeletonRel().SetTargets([skel.GetPath()])
    seg = np.clip(np.array([p[0] for p in pts]) / length, 0, joints - 1)
    j0 = np.floor(seg).astype(int)
    j1 = np.minimum(j0 + 1, joints - 1)
    w1 = seg - j0
    b.CreateJointIndicesPrimvar(False, 2).Set(Vt.IntArray(np.stack([j0, j1], 1).ravel().tolist()))
    b.CreateJointWeightsPrimvar(False, 2).Set(
        Vt.FloatArray(np.stack([1 - w1, w1], 1).ravel().tolist()))
    b.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
    stage.GetRootLayer().Save()
    return Path(path)


def baked_points(path, times_codes) -> dict:
    """{mesh path: (T, V, 3) world points} from UsdSkel.BakeSkinning (in the session layer)
    at the given time codes (integers: BakeSkinning bakes whole frames)."""
    from pxr import Gf, Usd, UsdGeom, UsdSkel
    stage = Usd.Stage.Open(str(path))
    stage.SetEditTarget(stage.GetSessionLayer())
    for p in stage.Traverse():
        if p.IsA(UsdSkel.Root):
            assert UsdSkel.BakeSkinning(UsdSkel.Root(p), Gf.Interval(min(times_codes),
                                                                     max(times_codes)))
    out = {}
    for p in stage.Traverse():
        if p.IsA(UsdGeom.Mesh) and p.HasAPI(UsdSkel.BindingAPI):
            rows = []
            for tc in times_codes:
                pts = np.array(UsdGeom.Mesh(p).GetPointsAttr().Get(tc), dtype=np.float64)
                m = np.array(UsdGeom.Xformable(p).ComputeLocalToWorldTransform(tc)).T
                rows.append(pts @ m[:3, :3].T + m[:3, 3])
            out[str(p.GetPath())] = np.stack(rows)
    return out
