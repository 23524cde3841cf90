"""USD reading: value conventions pinned against what USD computes, times, layers, warnings,
and bad inputs raising one-line RotcleanErrors."""
from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
from click.testing import CliRunner
from helpers import SAMPLES
from helpers.usd import REAL_ASSETS, USD_SAMPLES
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt
from scipy.spatial.transform import Rotation

import pipeline
from cli import main
from pipeline.errors import (
    ChannelDataError,
    FormatError,
    RotcleanError,
    RotcleanIOError,
    UnsupportedError,
)
from pipeline.io import usd
from pipeline.io.usd.convert import euler_to_usd, usd_to_euler

ORDERS = ("xyz", "xzy", "yxz", "yzx", "zxy", "zyx")
OPS = {o: getattr(UsdGeom.XformOp, f"TypeRotate{o.upper()}") for o in (*ORDERS, "x", "y", "z")}


def _stage_file(tmp_path, name="t.usda", tcps=24.0):
    stage = Usd.Stage.CreateNew(str(tmp_path / name))
    stage.SetTimeCodesPerSecond(tcps)
    return stage


def _usd_rotation(op: UsdGeom.XformOp, t) -> np.ndarray:
    """The 3x3 rotation USD computes for an op, as a column-vector matrix."""
    m = op.GetOpTransform(Usd.TimeCode(t))
    return np.array(m)[:3, :3].T          # Gf matrices use row vectors


@pytest.mark.parametrize("order", ORDERS)
def test_rotate_abc_is_extrinsic_abc_with_values_in_order_of_letters(tmp_path, rng, order):
    stage = _stage_file(tmp_path)
    x = UsdGeom.Xform.Define(stage, "/A")
    op = x.AddXformOp(OPS[order], UsdGeom.XformOp.PrecisionDouble)
    packed = rng.uniform(-180, 180, size=(6, 3))          # USD packing (X, Y, Z)
    for k, v in enumerate(packed):
        op.Set(Gf.Vec3d(*v), k)
    stage.GetRootLayer().Save()
    (ch,) = usd.read(tmp_path / "t.usda").channels
    assert ch.representation == "euler" and ch.order == order
    # values are radians in the order of the letters
    np.testing.assert_allclose(np.rad2deg(ch.values),
                               packed[:, ["xyz".index(c) for c in order]], atol=1e-12)
    for k in range(6):
        ours = Rotation.from_euler(order, ch.values[k]).as_matrix()
        np.testing.assert_allclose(ours, _usd_rotation(op, k), atol=1e-12)


@pytest.mark.parametrize("axis", "xyz")
def test_single_axis_ops_are_order_of_one_letter(tmp_path, rng, axis):
    stage = _stage_file(tmp_path)
    op = UsdGeom.Xform.Define(stage, "/A").AddXformOp(OPS[axis], UsdGeom.XformOp.PrecisionFloat)
    angles = rng.uniform(-720, 720, size=5).astype(np.float32)
    for k, a in enumerate(angles):
        op.Set(float(a), k)
    stage.GetRootLayer().Save()
    (ch,) = usd.read(tmp_path / "t.usda").channels
    assert ch.order == axis and ch.values.shape == (5, 1) and ch.meta["precision"] == "float"
    np.testing.assert_allclose(ch.values[:, 0], np.deg2rad(angles.astype(np.float64)))
    for k in range(5):
        np.testing.assert_allclose(Rotation.from_euler(axis, ch.values[k, 0]).as_matrix(),
                                   _usd_rotation(op, k), atol=1e-6)


@pytest.mark.parametrize("prec, cls", [("half", Gf.Quath), ("float", Gf.Quatf),
                                       ("double", Gf.Quatd)])
def test_orient_is_xyzw_of_gf_real_first(tmp_path, rng, prec, cls):
    stage = _stage_file(tmp_path)
    op = UsdGeom.Xform.Define(stage, "/A").AddOrientOp(
        getattr(UsdGeom.XformOp, f"Precision{prec.capitalize()}"))
    q = Rotation.random(4, random_state=1).as_quat()          # xyzw
    for k, (x, y, z, w) in enumerate(q):
        op.Set(cls(float(w), float(x), float(y), float(z)), k)
    stage.GetRootLayer().Save()
    (ch,) = usd.read(tmp_path / "t.usda").channels
    assert ch.representation == "quat" and ch.meta["precision"] == prec
    tol = {"half": 2e-3, "float": 1e-7, "double": 1e-15}[prec]
    np.testing.assert_allclose(ch.values, q, atol=tol)
    for k in range(4):
        np.testing.assert_allclose(Rotation.from_quat(ch.values[k]).as_matrix(),
                                   _usd_rotation(op, k), atol=3 * tol + 1e-6)


def test_time_codes_per_second_gives_seconds(tmp_path):
    stage = _stage_file(tmp_path, tcps=30.0)
    op = UsdGeom.Xform.Define(stage, "/A").AddRotateYOp()
    for t in (3.0, 15.0, 45.0):
        op.Set(t, t)
    stage.GetRootLayer().Save()
    (ch,) = usd.read(tmp_path / "t.usda").channels
    np.testing.assert_array_equal(ch.times, [0.1, 0.5, 1.5])
    assert ch.meta["default_fps"] == 30.0


def test_samples_in_sublayer_are_mapped_through_offset_scale_and_tcps(tmp_path):
    sub = Sdf.Layer.CreateNew(str(tmp_path / "sub.usda"))
    sub.timeCodesPerSecond = 48.0                    # TCPS scaling 24/48 composes in
    s = Usd.Stage.Open(sub)
    op = UsdGeom.Xform.Define(s, "/A").AddRotateZOp()
    for t in (0.0, 8.0, 16.0):
        op.Set(t, t)
    sub.Save()
    root = Sdf.Layer.CreateNew(str(tmp_path / "root.usda"))
    root.timeCodesPerSecond = 24.0
    root.subLayerPaths.append("./sub.usda")
    root.subLayerOffsets[0] = Sdf.LayerOffset(10.0, 4.0)
    root.Save()
    (ch,) = usd.read(tmp_path / "root.usda").channels
    # stage tc = 10 + 4 * (24/48) * t = 10 + 2t
    np.testing.assert_allclose(ch.times * 24.0, [10.0, 26.0, 42.0])
    assert ch.key.source.where.layer.identifier == sub.identifier


def test_suffix_invert_static_and_unsupported(tmp_path):
    from synth_usd import make_ops_misc
    make_ops_misc(tmp_path / "ops_misc.usda", np.random.default_rng(1))
    asset = usd.read(tmp_path / "ops_misc.usda")
    targets = sorted(c.target for c in asset.channels)
    # !invert! entries do not make second channels; static ops are no channels
    assert targets == ["</World/Clipped.xformOp:rotateY>", "</World/Matrix.xformOp:transform>",
                       "</World/Pivoted.xformOp:rotateXYZ:tilt>",
                       "</World/Pivoted.xformOp:rotateZ:spin>",
                       "</World/Splined.xformOp:rotateX>"]
    assert asset.warnings == []      # clips, matrix and spline are channels (issue 11)
    splined = next(c for c in asset.channels if c.target == "</World/Splined.xformOp:rotateX>")
    assert splined.meta["spline"] and splined.num_keys == 2
    clipped = next(c for c in asset.channels if c.target == "</World/Clipped.xformOp:rotateY>")
    assert clipped.meta["value_clips"] and clipped.num_keys == 10


def test_skel_animation_one_channel_per_joint_in_its_own_order(tmp_path):
    stage = _stage_file(tmp_path)
    anim = UsdSkel.Animation.Define(stage, "/Anim")
    joints = ["Hips", "Hips/Spine", "Hips/Spine/Head"]
    anim.CreateJointsAttr(joints)
    q = Rotation.random(3 * 4, random_state=3).as_quat().reshape(4, 3, 4).astype(np.float32)
    for k in range(4):
        anim.CreateRotationsAttr().Set(Vt.QuatfArray.FromNumpy(q[k]), k)
    anim.CreateTranslationsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(0)] * 3))
    stage.GetRootLayer().Save()
    chans = usd.read(tmp_path / "t.usda").channels
    assert [c.target for c in chans] == ['</Anim.rotations[joint "Hips"]>',
                                         '</Anim.rotations[joint "Hips/Spine"]>',
                                         '</Anim.rotations[joint "Hips/Spine/Head"]>']
    for j, c in enumerate(chans):
        np.testing.assert_array_equal(c.values, q[:, j].astype(np.float64))


def test_real_assets_have_their_documented_channels():
    counts = {p.parent.name: len(usd.read(p).channels) for p in REAL_ASSETS}
    assert counts == {
        "AnimatedCube": 1, "AnimatedTriangle": 1, "BoxAnimated": 1, "CesiumMan": 19,
        "HWFaceCulling": 2, "InterpolationTest": 3, "RiggedFigure": 19, "RiggedSimple": 2,
        "bakeSkinning_lbs": 3, "dancingCubes": 27, "glSkelSkinning_test_lbs": 3,
        "glSkeleton": 67, "skinnedArm": 1, "timeSampling": 1}
    sk = usd.read(USD_SAMPLES / "glSkeleton" / "skeleton.usda")
    assert sk.warnings == [] and sk.channels[0].target == "</SkelChar.xformOp:transform>"
    assert sk.channels[0].representation == "matrix"
    spin = usd.read(USD_SAMPLES / "timeSampling" / "timeSampling.usda").channels[0]
    assert spin.target == "</Sphere.xformOp:rotateZ:spin>"
    np.testing.assert_allclose(np.rad2deg(spin.values[:, 0]), [0.0, 200.0])


@settings(max_examples=60, deadline=None)
@given(order=st.sampled_from(ORDERS + ("x", "y", "z")),
       vals=st.lists(st.floats(-1e4, 1e4), min_size=3, max_size=3))
def test_boundary_conversion_round_trips(order, vals):
    raw = np.array([vals[:len(order)]])
    back = euler_to_usd(usd_to_euler(raw, order), order)
    np.testing.assert_allclose(back, raw, rtol=1e-14, atol=1e-11)


# ------------------------------------------------------------------------- bad inputs

def _assert_clean_error(exc: RotcleanError, path, capfd):
    text = str(exc)
    assert "\n" not in text and str(path) in text
    out, err = capfd.readouterr()
    assert err == ""                              # USD's own diagnostics silenced


@pytest.mark.parametrize("name, content, cls", [
    ("bad.usda", b"#usda 1.0\ndef Xform \"A\" {\n double x = \n}\n", FormatError),
    ("bad.usdc", b"PXR-USDC garbage that is not a crate file", FormatError),
    ("empty.usda", b"", FormatError),
    ("bad.usdz", b"PK\x03\x04 not really a zip", FormatError),
    ("text.usda", b"hello world", FormatError),
])
def test_bad_files_raise_one_line_format_errors(tmp_path, capfd, name, content, cls):
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(cls) as ei:
        usd.read(p)
    _assert_clean_error(ei.value, p, capfd)


def test_missing_dir_and_suffix(tmp_path, capfd):
    with pytest.raises(RotcleanIOError) as ei:
        usd.read(tmp_path / "nope.usda")
    _assert_clean_error(ei.value, tmp_path / "nope.usda", capfd)
    d = tmp_path / "dir.usda"
    d.mkdir()
    with pytest.raises(RotcleanIOError):
        usd.read(d)
    with pytest.raises(UnsupportedError):
        usd.read(tmp_path / "x.txt")


def test_broken_sublayer_raises(tmp_path, capfd):
    (tmp_path / "sub.usda").write_text("#usda 1.0\ndef Xform \"A\" {\n double x = \n}\n")
    root = tmp_path / "root.usda"
    root.write_text('#usda 1.0\n(\n    subLayers = [@./sub.usda@]\n)\n')
    with pytest.raises(FormatError) as ei:
        usd.read(root)
    assert "sub.usda" in str(ei.value)
    _assert_clean_error(ei.value, root, capfd)


def test_usdz_without_layer_is_refused(tmp_path, capfd):
    p = tmp_path / "x.usdz"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("readme.txt", "no layer here")
    with pytest.raises(FormatError) as ei:
        usd.read(p)
    _assert_clean_error(ei.value, p, capfd)


def test_skel_rotations_count_must_match_joints(tmp_path, capfd):
    p = tmp_path / "t.usda"
    p.write_text('#usda 1.0\ndef SkelAnimation "Anim"\n{\n    uniform token[] joints = ["a", "b"]\n'
                 '    quatf[] rotations.timeSamples = {\n        0: [(1, 0, 0, 0)],\n'
                 '        1: [(1, 0, 0, 0)],\n    }\n}\n')
    with pytest.raises(ChannelDataError) as ei:
        usd.read(p)
    assert "rotations" in str(ei.value) and "2 joints" in str(ei.value)
    _assert_clean_error(ei.value, p, capfd)


def test_skel_ragged_samples_raise(tmp_path, capfd):
    p = tmp_path / "t.usda"
    p.write_text('#usda 1.0\ndef SkelAnimation "Anim"\n{\n    uniform token[] joints = ["a"]\n'
                 '    quatf[] rotations.timeSamples = {\n        0: [(1, 0, 0, 0)],\n'
                 '        1: [(1, 0, 0, 0), (1, 0, 0, 0)],\n    }\n}\n')
    with pytest.raises(ChannelDataError) as ei:
        usd.read(p)
    assert "sample 1" in str(ei.value)
    _assert_clean_error(ei.value, p, capfd)


def test_blocked_samples_are_reported_not_read(tmp_path):
    p = tmp_path / "t.usda"
    p.write_text('#usda 1.0\ndef Xform "A"\n{\n    float3 xformOp:rotateXYZ.timeSamples = {\n'
                 '        0: (0, 0, 0),\n        1: None,\n    }\n'
                 '    uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]\n}\n')
    asset = usd.read(p)
    assert asset.channels == []
    (w,) = asset.warnings
    assert w.code == "unsupported" and "block" in w.message
    assert w.target == "</A.xformOp:rotateXYZ>"


# --------------------------------------------------------------------------- rotations seen but not handled: inspect rows of their own
OPS_MISC = SAMPLES / "usd" / "synth" / "ops_misc.usda"


def test_inspect_api_has_one_row_per_unsupported_rotation():
    rep = pipeline.inspect(OPS_MISC)
    rows = {c.target: c for c in rep.channels if c.counts()["unsupported"]}
    # spline, clips and matrix are channels since issue 11: nothing is left unsupported
    assert rows == {} and not rep.warnings
    assert rep.has_warnings() and rep.needs_fixing()   # the Euler jumps of the other ops


def test_inspect_json_and_table_show_the_rows_and_the_reasons():
    r = CliRunner().invoke(main, ["inspect", "--json", str(OPS_MISC)])
    assert r.exit_code == 0
    d = json.loads(r.stdout)
    clipped = next(c for c in d["channels"] if c["target"] == "</World/Clipped.xformOp:rotateY>")
    # delivered by value clips: a channel of its own (issue 11), nothing unsupported
    assert (clipped["unsupported"], clipped["keys"], clipped["sign_flips"]) == (0, 10, 0)
    r = CliRunner().invoke(main, ["inspect", str(OPS_MISC)])
    lines = r.stdout.splitlines()
    assert any(ln.split()[:5] == ["</World/Splined.xformOp:rotateX>", "euler", "x", "STEP", "2"]
               for ln in lines)                  # a held spline: its knots, held
    assert not any("warning:" in ln for ln in lines)


def test_check_prints_each_unsupported_rotation_once():
    r = CliRunner().invoke(main, ["check", "--strict", str(OPS_MISC)])
    assert r.exit_code == 1
    hits = [ln for ln in r.stdout.splitlines() if "unsupported" in ln]
    assert hits == []          # the matrix, the clips and the spline are channels (issue 11)
