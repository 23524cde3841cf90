"""Animated matrices (xformOp:transform, issue 11 part 3): polar decomposition, the
``matrix_shrink`` problem, refinement by inserted keys, resampling, shear reported."""
from __future__ import annotations

import json

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom
from scipy.spatial.transform import Rotation

from helpers.cli import run
from pipeline import api
from pipeline.core import matrix as cm
from pipeline.io import usd
from helpers.usd import SHARED


def _rigid(rng, n, *, scale=True):
    rot = Rotation.random(n, random_state=int(rng.integers(1 << 30)))
    r = np.swapaxes(rot.as_matrix(), 1, 2)                 # row-vector convention
    s = rng.uniform(0.3, 3.0, (n, 3)) if scale else np.ones((n, 3))
    m = np.zeros((n, 4, 4))
    m[:, :3, :3] = s[:, :, None] * r
    m[:, 3, :3] = rng.normal(size=(n, 3))
    m[:, 3, 3] = 1
    return m, r, s, rot


def _rz(deg, t=(0, 0, 0), s=1.0):
    m = np.eye(4)
    m[:3, :3] = s * np.swapaxes(Rotation.from_euler("z", deg, degrees=True).as_matrix(), 0, 1)
    m[3, :3] = t
    return m


def test_polar_decomposition_and_quaternions_match_scipy():
    rng = np.random.default_rng(11)
    m, r, s, rot = _rigid(rng, 200)
    p, rr, t = cm.polar_decompose(m)
    np.testing.assert_allclose(rr, r, atol=1e-12)
    np.testing.assert_allclose(p, s[:, :, None] * np.eye(3), atol=1e-12)
    np.testing.assert_array_equal(t, m[:, 3, :3])
    q = cm.quat_from_rotation(r)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", q, rot.as_quat())), 1, atol=1e-12)
    np.testing.assert_allclose(cm.rotation_from_quat(q), r, atol=1e-12)
    assert cm.scaled_rotation_keys(m).all()
    shear, mirror = np.eye(4), np.diag([1.0, 1.0, -1.0, 1.0])
    shear[1, 0] = 0.3
    assert not cm.scaled_rotation_keys(np.stack([shear, mirror])).any()


def test_shrink_is_one_minus_cos_half_angle_for_a_pure_rotation():
    angles = np.array([0.0, 10.0, 90.0, 170.0])
    m = np.stack([_rz(a) for a in np.cumsum(angles)])
    np.testing.assert_allclose(cm.segment_shrink(m), 1 - np.cos(np.radians(angles[1:]) / 2),
                               atol=1e-12)


def test_refine_keeps_keys_and_bounds_every_step():
    rng = np.random.default_rng(5)
    m, *_ = _rigid(rng, 12)
    times = np.cumsum(rng.uniform(0.1, 1.0, 12))
    assert cm.segment_shrink(m).max() > 0.05
    nt, nm, inserted = cm.refine(times, m)
    assert inserted > 0 and nt.size == times.size + inserted
    at = np.searchsorted(nt, times)
    np.testing.assert_array_equal(nt[at], times)
    np.testing.assert_array_equal(nm[at], m)
    assert cm.segment_shrink(nm).max() <= cm.SHRINK_TARGET
    assert np.all(np.diff(nt) > 0)


def _matrix_stage(path, *, shear=False):
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(24)
    x = UsdGeom.Xform.Define(stage, "/A")
    op = x.AddTransformOp(opSuffix="anim")
    for tc, m in ((0, _rz(0)), (24, _rz(170, (5, 0, 0), 2.0)), (48, _rz(175, (5, 0, 0), 2.0))):
        op.Set(Gf.Matrix4d(m.tolist()), tc)
    if shear:
        y = UsdGeom.Xform.Define(stage, "/B")
        sop = y.AddTransformOp()
        sh = np.eye(4)
        sh[1, 0] = 0.3
        sop.Set(Gf.Matrix4d(sh.tolist()), 0)
        sop.Set(Gf.Matrix4d(_rz(170).tolist()), 24)
    stage.GetRootLayer().Save()
    return path


def _played(path, prim, n=200):
    stage = Usd.Stage.Open(str(path))
    xf = UsdGeom.Xformable(stage.GetPrimAtPath(prim))
    return np.array([np.array(xf.ComputeLocalToWorldTransform(t))
                     for t in np.linspace(0, 48, n)])


def _min_size(ms):
    return np.linalg.svd(ms[:, :3, :3], compute_uv=False).min(axis=1)


def test_matrix_shrink_reported_and_fixed_by_inserted_keys(tmp_path):
    src = _matrix_stage(tmp_path / "m.usda", shear=True)
    r = run("check", "--json", src)
    assert r.exit_code == 1
    (rep,) = [json.loads(x) for x in r.stdout.splitlines()]
    rows = {c["target"]: c for c in rep["channels"]}
    a, b = rows["</A.xformOp:transform:anim>"], rows["</B.xformOp:transform>"]
    assert a["representation"] == "matrix" and a["matrix_shrink"] == 1
    (p,) = [p for p in a["problems"] if p["code"] == "matrix_shrink"]
    assert "worst 78.3% between 0s and 1s" in p["message"]      # scale 1 -> 2 as well
    assert b["matrix_not_rigid"] == 1 and b["matrix_shrink"] == 0
    assert _min_size(_played(src, "/A")).min() < 0.2           # USD plays it shrunk

    out = tmp_path / "out.usda"
    rep = api.clean_file(src, out)
    ch = {c.target: c for c in rep.channels}
    assert ch["</A.xformOp:transform:anim>"].matrix_shrink_fixed == 1
    assert rep.summary["matrix_shrink_fixed"] == 1
    assert not ch["</B.xformOp:transform>"].changed                   # shear: never fixed
    before, after = usd.read(src), usd.read(out)
    for x, y in zip(before.channels, after.channels):
        at = np.searchsorted(y.times, x.times)
        np.testing.assert_array_equal(y.values[at], x.values)          # keys kept
    np.testing.assert_array_equal(after.channels[1].times, before.channels[1].times)
    # USD's own playback: the scale goes 1 -> 2 linearly, never below 0.1% of that
    played = _played(out, "/A")
    expect = np.interp(np.linspace(0, 48, 200), [0, 24, 48], [1, 2, 2])
    assert (_min_size(played) / expect).min() >= 1 - 1.001e-3
    np.testing.assert_allclose(_played(out, "/B"), _played(src, "/B"), atol=1e-12)
    assert api.check(out).channels[0].counts()["matrix_shrink"] == 0

    kept = tmp_path / "kept.usda"
    rep = api.clean_file(src, kept, fix_matrices=False)
    assert rep.summary["channels_changed"] == 0
    r = run("clean", src, "-o", tmp_path / "kept2.usda", "--no-fix-matrices")
    assert r.exit_code == 0 and "0 changed" in r.stdout
    np.testing.assert_array_equal(_played(kept, "/A"), _played(src, "/A"))


def test_resampled_matrices_slerp_rotation_and_keep_sheared_playback(tmp_path):
    src = _matrix_stage(tmp_path / "m.usda", shear=True)
    out = tmp_path / "r.usda"
    api.clean_file(src, out, resample="bezier", fps=24)
    a = usd.read(out)
    (ma, mb) = a.channels
    assert ma.num_keys == 49 and mb.num_keys == 25
    np.testing.assert_allclose(ma.values.reshape(-1, 4, 4)[[0, 24, 48]],
                               np.stack([_rz(0), _rz(170, (5, 0, 0), 2.0),
                                         _rz(175, (5, 0, 0), 2.0)]), atol=1e-12)
    sizes = _min_size(ma.values.reshape(-1, 4, 4))
    np.testing.assert_allclose(sizes, np.interp(np.arange(49), [0, 24, 48], [1, 2, 2]),
                               atol=1e-9)                             # no shrink at samples
    t = np.linspace(0, 24, 200)
    np.testing.assert_allclose(_played(out, "/B")[t <= 24], _played(src, "/B")[t <= 24],
                               atol=1e-12)


def test_real_matrix_files_are_channels_and_play_the_same_after_clean(tmp_path):
    for src, prim in ((SHARED / "usd_usdwg_SpinningPyramids" / "Creases_SpinningPyramids.usda",
                       "/World/Pyramid_NoCreases"),
                      (SHARED / "usd_openusd_glSkeleton" / "skeleton.usda", "/SkelChar")):
        a = usd.read(src)
        assert not [w for w in a.warnings if w.code == "unsupported"], a.warnings
        mats = [c for c in a.channels if c.representation == "matrix"]
        assert mats and all(not api.inspect_channel(c).problems for c in mats)
        out = tmp_path / src.name
        rep = api.clean_file(src, out)
        assert not any(c.changed for c in rep.channels if c.representation == "matrix")
        stage_a, stage_b = Usd.Stage.Open(str(src)), Usd.Stage.Open(str(out))
        xa = UsdGeom.Xformable(stage_a.GetPrimAtPath(prim))
        xb = UsdGeom.Xformable(stage_b.GetPrimAtPath(prim))
        end = stage_a.GetEndTimeCode() or 200
        for tc in np.linspace(0, end, 200):
            assert Gf.IsClose(xa.ComputeLocalToWorldTransform(tc),
                              xb.ComputeLocalToWorldTransform(tc), 1e-12)
    assert Sdf.Layer.FindOrOpen(str(out)) is not None
