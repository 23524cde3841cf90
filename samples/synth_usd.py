"""Synthetic USD samples with known-bad rotation curves (deterministic; seeded).

    .venv/bin/python samples/synth_usd.py [OUT_DIR]     # default: samples/usd/synth

Every curve is baked from *continuous* motion, then damaged the way exporters damage it:

* ``euler_ops.usda``  -- one prim per rotate op (rotateX/Y/Z and the six rotateABC) and per
  precision (half, float, double): Euler angles wrapped to +-180 deg (scipy's canonical range)
  and, on random runs of samples, replaced by the alternate solution (a+180, 180-b, c+180)
  wrapped again. Each prim also has an animated translate and a static scale.
* ``orient_flips.usda`` -- ``xformOp:orient`` in half, float and double with runs of sign flips.
* ``skel_many_joints.usda`` -- a SkelAnimation of 48 joints x 96 samples, runs of flips per
  joint, plus animated translations (float3[]) and scales (half3[]).
* ``sublayer_root.usda`` sublayering ``sublayer_anim.usda`` with a layer offset (offset 12,
  scale 0.5): the rotateZYX samples live in the sublayer.
* ``nested/nested_root.usda`` -- offsets at two depths: the root sublayers
  ``layers/mid.usda`` (offset 12, scale 0.5), which sublayers ``../anim/leaf.usda`` (offset
  -3, scale 2; the leaf has timeCodesPerSecond 48 against the stage's 24): a rotateXYZ lives
  in the leaf. ``/World/Prop`` references ``refs/prop.usda`` (offset 5), which sublayers
  ``../anim/prop_anim.usda`` (offset 2, scale 1.5) holding an orient with flips.
* ``ops_misc.usda`` -- an op with a suffix, an ``!invert!`` entry, a static rotate op, and
  things rotclean must report instead of touching: a spline, value clips (``clip.usda``),
  an animated ``xformOp:transform``.

``generate(out_dir)`` returns ``{name: path}``. Tests compare each cleaned sample with the
sample as written (same rotation) and check continuity.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Ts, Usd, UsdGeom, UsdSkel, Vt
from scipy.spatial.transform import Rotation

SEED = 4242
TCPS = 24.0
EULER_ORDERS = ("xyz", "xzy", "yxz", "yzx", "zxy", "zyx")
PRECISIONS = {"half": UsdGeom.XformOp.PrecisionHalf, "float": UsdGeom.XformOp.PrecisionFloat,
              "double": UsdGeom.XformOp.PrecisionDouble}
_T = UsdGeom.XformOp
_EULER_OP = {"xyz": _T.TypeRotateXYZ, "xzy": _T.TypeRotateXZY,
             "yxz": _T.TypeRotateYXZ, "yzx": _T.TypeRotateYZX,
             "zxy": _T.TypeRotateZXY, "zyx": _T.TypeRotateZYX,
             "x": _T.TypeRotateX, "y": _T.TypeRotateY,
             "z": _T.TypeRotateZ}


def smooth_rotations(n: int, rng: np.random.Generator, max_step_deg: float = 12.0) -> Rotation:
    """A continuous rotation path: integrate a smooth angular velocity (sum of sines)."""
    t = np.linspace(0.0, 1.0, n)
    omega = np.zeros((n, 3))
    for _ in range(3):
        amp = rng.normal(size=3)
        freq = rng.uniform(0.5, 3.0, size=3)
        phase = rng.uniform(0, 2 * np.pi, size=3)
        omega += amp * np.sin(2 * np.pi * freq * t[:, None] + phase)
    omega *= np.deg2rad(max_step_deg) / np.max(np.linalg.norm(omega, axis=1))
    out = [Rotation.from_quat(rng.normal(size=4))]
    for k in range(1, n):
        out.append(Rotation.from_rotvec(omega[k]) * out[-1])
    return Rotation.concatenate(out)


def wrap_deg(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def random_runs(n: int, rng: np.random.Generator, runs: int, max_len: int) -> np.ndarray:
    """A boolean mask with ``runs`` runs of 1..max_len consecutive True (never key 0)."""
    mask = np.zeros(n, dtype=bool)
    for _ in range(runs):
        start = int(rng.integers(1, n - 1))
        mask[start:start + int(rng.integers(1, max_len + 1))] = True
    return mask


def damaged_euler(rot: Rotation, order: str, rng: np.random.Generator) -> np.ndarray:
    """Degrees in the order of ``order``: scipy's wrapped angles, alternate solution on runs."""
    e = rot.as_euler(order, degrees=True)
    alt = wrap_deg(e + np.array([180.0, 0.0, 180.0]))
    alt[:, 1] = wrap_deg(180.0 - e[:, 1])
    mask = random_runs(len(e), rng, runs=4, max_len=6)
    e[mask] = alt[mask]
    assert np.allclose(Rotation.from_euler(order, e, degrees=True).as_quat(canonical=True),
                       rot.as_quat(canonical=True), atol=1e-9)
    return e


def damaged_angle(n: int, rng: np.random.Generator) -> np.ndarray:
    """A single-axis angle sweeping past +-360 deg, wrapped to +-180 (jumps of 360)."""
    steps = rng.uniform(4.0, 14.0, size=n) * np.sign(np.sin(np.linspace(0, 3, n)) + 0.3)
    return wrap_deg(np.cumsum(steps))


def usd_packed(deg_in_order: np.ndarray, order: str) -> np.ndarray:
    """USD packs rotateABC values (X, Y, Z) whatever the order."""
    out = np.empty_like(deg_in_order)
    out[:, ["xyz".index(c) for c in order]] = deg_in_order
    return out


def _set_samples(attr: Usd.Attribute, times, values) -> None:
    for t, v in zip(times, values):
        attr.Set(v, Usd.TimeCode(float(t)))


def _vec3(precision: str):
    return {"half": Gf.Vec3h, "float": Gf.Vec3f, "double": Gf.Vec3d}[precision]


def _quat(precision: str):
    return {"half": Gf.Quath, "float": Gf.Quatf, "double": Gf.Quatd}[precision]


def _new_stage(path: Path) -> Usd.Stage:
    if path.exists():
        path.unlink()
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(TCPS)
    stage.SetFramesPerSecond(TCPS)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    return stage


def make_euler_ops(path: Path, rng, n: int = 80) -> None:
    stage = _new_stage(path)
    root = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(root.GetPrim())
    times = np.arange(n, dtype=float) + 1.0
    stage.SetStartTimeCode(times[0])
    stage.SetEndTimeCode(times[-1])
    for order in (*EULER_ORDERS, "x", "y", "z"):
        for prec, usd_prec in PRECISIONS.items():
            x = UsdGeom.Xform.Define(stage, f"/World/rotate{order.upper()}_{prec}")
            x.GetPrim().SetCustomDataByKey("note", f"rotate{order.upper()} {prec}")
            tr = x.AddTranslateOp()
            _set_samples(tr.GetAttr(), times[::10],
                         [Gf.Vec3d(*v) for v in rng.normal(size=(len(times[::10]), 3))])
            op = x.AddXformOp(_EULER_OP[order], usd_prec)
            if len(order) == 3:
                deg = usd_packed(damaged_euler(smooth_rotations(n, rng), order, rng), order)
                vals = [_vec3(prec)(*map(float, v)) for v in deg]
            else:
                vals = [float(v) for v in damaged_angle(n, rng)]
            _set_samples(op.GetAttr(), times, vals)
            x.AddScaleOp().Set(Gf.Vec3f(1.0, 2.0, 3.0))
    stage.GetRootLayer().Save()


def make_orient_flips(path: Path, rng, n: int = 90) -> None:
    stage = _new_stage(path)
    root = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(root.GetPrim())
    times = np.arange(n, dtype=float) * 0.5          # half-frame samples
    for prec, usd_prec in PRECISIONS.items():
        x = UsdGeom.Xform.Define(stage, f"/World/orient_{prec}")
        q = smooth_rotations(n, rng).as_quat()        # xyzw, continuous (no flips)
        q = _continuous(q)
        q[random_runs(n, rng, runs=5, max_len=8)] *= -1.0
        op = x.AddOrientOp(usd_prec)
        _set_samples(op.GetAttr(), times, [_quat(prec)(float(w), float(a), float(b), float(c))
                                           for a, b, c, w in q])
        x.AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
    stage.GetRootLayer().Save()


def _continuous(q: np.ndarray) -> np.ndarray:
    q = q.copy()
    for k in range(1, len(q)):
        if np.dot(q[k], q[k - 1]) < 0:
            q[k] = -q[k]
    return q


def make_skel(path: Path, rng, joints: int = 48, n: int = 96) -> None:
    stage = _new_stage(path)
    root = UsdSkel.Root.Define(stage, "/Rig")
    stage.SetDefaultPrim(root.GetPrim())
    names, parent = [], []
    for j in range(joints):
        p = int(rng.integers(0, j)) if j else -1
        names.append(f"{names[p]}/j{j}" if p >= 0 else "j0")
        parent.append(p)
    skel = UsdSkel.Skeleton.Define(stage, "/Rig/Skel")
    skel.CreateJointsAttr(names)
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)] * joints))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)] * joints))
    anim = UsdSkel.Animation.Define(stage, "/Rig/Skel/Anim")
    anim.CreateJointsAttr(names)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    q = np.stack([_continuous(smooth_rotations(n, rng).as_quat()) for _ in range(joints)], axis=1)
    for j in range(joints):
        q[random_runs(n, rng, runs=3, max_len=10), j] *= -1.0
    rot, tr, sc = anim.CreateRotationsAttr(), anim.CreateTranslationsAttr(), anim.CreateScalesAttr()
    for k in range(n):
        t = Usd.TimeCode(float(k))
        rot.Set(Vt.QuatfArray.FromNumpy(q[k].astype(np.float32)), t)
        tr.Set(Vt.Vec3fArray.FromNumpy(rng.normal(size=(joints, 3)).astype(np.float32)), t)
        sc.Set(Vt.Vec3hArray.FromNumpy(np.ones((joints, 3), np.float16)), t)
    stage.GetRootLayer().Save()


def make_sublayer(root_path: Path, rng, n: int = 60) -> None:
    sub_path = root_path.with_name("sublayer_anim.usda")
    sub = _new_stage(sub_path)
    x = UsdGeom.Xform.Define(sub, "/World/Spinner")
    x.AddTranslateOp().Set(Gf.Vec3d(0, 1, 0))
    op = x.AddRotateZYXOp(UsdGeom.XformOp.PrecisionDouble)
    deg = usd_packed(damaged_euler(smooth_rotations(n, rng), "zyx", rng), "zyx")
    _set_samples(op.GetAttr(), np.arange(n, dtype=float), [Gf.Vec3d(*map(float, v)) for v in deg])
    sub.GetRootLayer().Save()
    stage = _new_stage(root_path)
    layer = stage.GetRootLayer()
    layer.subLayerPaths.append("./sublayer_anim.usda")
    layer.subLayerOffsets[0] = Sdf.LayerOffset(12.0, 0.5)
    world = stage.OverridePrim("/World")
    stage.SetDefaultPrim(world)
    cube = UsdGeom.Cube.Define(stage, "/World/Spinner/Cube")
    cube.CreateDisplayColorAttr([Gf.Vec3f(0.8, 0.2, 0.1)])
    layer.Save()


NESTED_OFFSETS = {"root->mid": Sdf.LayerOffset(12.0, 0.5), "mid->leaf": Sdf.LayerOffset(-3.0, 2.0),
                  "ref->prop": Sdf.LayerOffset(5.0, 1.0),
                  "prop->anim": Sdf.LayerOffset(2.0, 1.5)}


def make_nested_sublayers(root_path: Path, rng, n: int = 50) -> None:
    """Rotations two layers down, with offsets and scales at each level (see module doc)."""
    folder = root_path.parent
    for sub in ("layers", "anim", "refs"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    leaf = _new_stage(folder / "anim" / "leaf.usda")
    leaf.SetTimeCodesPerSecond(48.0)
    x = UsdGeom.Xform.Define(leaf, "/World/Arm")
    tr = x.AddTranslateOp()             # animated: its times show the offsets too
    _set_samples(tr.GetAttr(), np.arange(0, n, 5, dtype=float) * 2.0,
                 [Gf.Vec3d(*v) for v in rng.normal(size=(len(range(0, n, 5)), 3))])
    op = x.AddRotateXYZOp(UsdGeom.XformOp.PrecisionDouble)
    deg = usd_packed(damaged_euler(smooth_rotations(n, rng), "xyz", rng), "xyz")
    _set_samples(op.GetAttr(), np.arange(n, dtype=float) * 2.0,
                 [Gf.Vec3d(*map(float, v)) for v in deg])
    leaf.GetRootLayer().Save()

    mid = Sdf.Layer.CreateNew(str(folder / "layers" / "mid.usda"))
    mid.subLayerPaths.append("../anim/leaf.usda")
    mid.subLayerOffsets[0] = NESTED_OFFSETS["mid->leaf"]
    mid.Save()

    anim = _new_stage(folder / "anim" / "prop_anim.usda")
    p = UsdGeom.Xform.Define(anim, "/Prop")
    q = _continuous(smooth_rotations(n, rng).as_quat())
    q[random_runs(n, rng, runs=4, max_len=6)] *= -1.0
    _set_samples(p.AddOrientOp().GetAttr(), np.arange(n, dtype=float),
                 [Gf.Quatf(float(w), float(a), float(b), float(c)) for a, b, c, w in q])
    anim.GetRootLayer().Save()
    prop = _new_stage(folder / "refs" / "prop.usda")
    prop_layer = prop.GetRootLayer()
    prop_layer.subLayerPaths.append("../anim/prop_anim.usda")
    prop_layer.subLayerOffsets[0] = NESTED_OFFSETS["prop->anim"]
    prop.SetDefaultPrim(prop.OverridePrim("/Prop"))
    UsdGeom.Cube.Define(prop, "/Prop/Geo")
    prop_layer.Save()

    stage = _new_stage(root_path)
    layer = stage.GetRootLayer()
    layer.subLayerPaths.append("./layers/mid.usda")
    layer.subLayerOffsets[0] = NESTED_OFFSETS["root->mid"]
    world = stage.OverridePrim("/World")
    stage.SetDefaultPrim(world)
    UsdGeom.Sphere.Define(stage, "/World/Arm/Hand")
    ref = stage.DefinePrim("/World/Prop", "Xform")
    ref.GetReferences().AddReference("./refs/prop.usda", NESTED_OFFSETS["ref->prop"])
    layer.Save()


def make_ops_misc(path: Path, rng, n: int = 40) -> None:
    clip_path = path.with_name("clip.usda")
    clip = _new_stage(clip_path)
    c = UsdGeom.Xform.Define(clip, "/Clip")
    cop = c.AddRotateYOp()
    _set_samples(cop.GetAttr(), range(10), [float(v) for v in damaged_angle(10, rng)])
    clip.GetRootLayer().Save()

    stage = _new_stage(path)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    times = np.arange(n, dtype=float)
    # an op with a suffix, used twice in xformOpOrder (once inverted): one attribute
    piv = UsdGeom.Xform.Define(stage, "/World/Pivoted")
    t = piv.AddTranslateOp(opSuffix="pivot")
    t.Set(Gf.Vec3d(0.5, 0, 0))
    spin = piv.AddRotateZOp(UsdGeom.XformOp.PrecisionFloat, opSuffix="spin")
    _set_samples(spin.GetAttr(), times, [float(v) for v in damaged_angle(n, rng)])
    piv.AddTranslateOp(opSuffix="pivot", isInverseOp=True)
    tilt = piv.AddRotateXYZOp(opSuffix="tilt")
    deg = usd_packed(damaged_euler(smooth_rotations(n, rng), "xyz", rng), "xyz")
    _set_samples(tilt.GetAttr(), times, [Gf.Vec3f(*map(float, v)) for v in deg])
    piv.AddRotateXYZOp(opSuffix="tilt", isInverseOp=True)
    # static ops: left alone
    static = UsdGeom.Xform.Define(stage, "/World/Static")
    static.AddRotateXOp().Set(270.0)
    static.AddOrientOp().Set(Gf.Quatf(-1, 0, 0, 0))
    # unsupported: spline, value clips, animated matrix
    spl = UsdGeom.Xform.Define(stage, "/World/Splined")
    sop = spl.AddRotateXOp(UsdGeom.XformOp.PrecisionDouble)
    spline = Ts.Spline()
    for tk, v in ((0.0, 0.0), (10.0, 270.0)):
        k = Ts.Knot()
        k.SetTime(tk)
        k.SetValue(v)
        spline.SetKnot(k)
    sop.GetAttr().SetSpline(spline)
    clipped = UsdGeom.Xform.Define(stage, "/World/Clipped")
    clipped.AddRotateYOp()
    clips = Usd.ClipsAPI(clipped.GetPrim())
    clips.SetClipAssetPaths([Sdf.AssetPath("./clip.usda")])
    clips.SetClipPrimPath("/Clip")
    clips.SetClipActive([(0.0, 0)])
    clips.SetClipTimes([(0.0, 0.0), (9.0, 9.0)])
    mat = UsdGeom.Xform.Define(stage, "/World/Matrix")
    mop = mat.AddTransformOp()
    for k in range(3):
        mop.Set(Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(0, 1, 0), 170.0 * k)), float(k))
    stage.GetRootLayer().Save()


def generate(out_dir) -> dict[str, Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(SEED)
    paths = {
        "euler_ops": out / "euler_ops.usda",
        "orient_flips": out / "orient_flips.usda",
        "skel_many_joints": out / "skel_many_joints.usda",
        "sublayer_root": out / "sublayer_root.usda",
        "ops_misc": out / "ops_misc.usda",
        "nested_root": out / "nested" / "nested_root.usda",
    }
    make_euler_ops(paths["euler_ops"], rng)
    make_orient_flips(paths["orient_flips"], rng)
    make_skel(paths["skel_many_joints"], rng)
    make_sublayer(paths["sublayer_root"], rng)
    make_ops_misc(paths["ops_misc"], rng)
    make_nested_sublayers(paths["nested_root"], rng)
    return paths


if __name__ == "__main__":
    target = sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parent / "usd" / "synth"
    for name, p in generate(target).items():
        print(f"{name}: {p}")
