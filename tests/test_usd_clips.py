"""Value clips (issue 11 part 2): rotations delivered by clip layers are channels in stage
time; clean writes cleaned clip copies (-o, --override) or edits the clips (--in-place);
non-linear clip times (holds, loops, jumps) are respected."""
from __future__ import annotations

import json

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom
from scipy.spatial.transform import Rotation

from helpers.cli import run
from helpers.usd import SHARED
from pipeline import api
from pipeline.core import find_sign_flips
from pipeline.io import usd

ELEPHANT = SHARED / "usd_DERIVED_elephant_monochord_clips" / "monochord_clips.usda"
LETTERS = SHARED / "usd_openusd_letters_clips" / "letters_clips.usda"


def _quats(n, rng, flips):
    """A smooth track of ``n`` unit quaternions (xyzw) with the keys in ``flips`` onward
    stored in the opposite hemisphere (each index toggles)."""
    rv = np.cumsum(rng.normal(scale=0.1, size=(n, 3)), axis=0)
    q = Rotation.from_rotvec(rv).as_quat()
    q *= np.sign(q[:, 3:4])
    sign = np.ones(n)
    for i in flips:
        sign[i:] *= -1
    return q * sign[:, None]


def _clip_layer(path, times, q):
    layer = Sdf.Layer.CreateNew(str(path))
    prim = Sdf.CreatePrimInLayer(layer, "/Clip")
    prim.specifier = Sdf.SpecifierDef
    attr = Sdf.AttributeSpec(prim, "xformOp:orient", Sdf.ValueTypeNames.Quatf)
    for t, v in zip(times, q):
        layer.SetTimeSample(attr.path, float(t), Gf_quat(v))
    layer.Save()


def Gf_quat(v):
    from pxr import Gf
    return Gf.Quatf(float(v[3]), float(v[0]), float(v[1]), float(v[2]))


@pytest.fixture
def clipped(tmp_path):
    """/A's orient comes from two clips: A (keys 0..5, a flip at 3) played twice (a loop:
    stage 0-5 and 5-10 both play clip times 0-5), then B (keys 0..10, a flip at 7) played
    at stage 10-20 held for its first 2 frames (stage 10-12 -> clip time 0)."""
    rng = np.random.default_rng(7)
    qa = _quats(6, rng, [3])
    qb = _quats(11, rng, [7])
    _clip_layer(tmp_path / "clipA.usda", range(6), qa)
    _clip_layer(tmp_path / "clipB.usda", range(11), qb)
    stage = Usd.Stage.CreateNew(str(tmp_path / "shot.usda"))
    stage.SetTimeCodesPerSecond(24)
    x = UsdGeom.Xform.Define(stage, "/A")
    x.AddOrientOp()
    clips = Usd.ClipsAPI(x.GetPrim())
    clips.SetClipAssetPaths([Sdf.AssetPath("./clipA.usda"), Sdf.AssetPath("./clipB.usda")])
    clips.SetClipPrimPath("/Clip")
    clips.SetClipActive([(0.0, 0), (10.0, 1)])
    clips.SetClipTimes([(0.0, 0.0), (5.0, 5.0), (5.0, 0.0), (10.0, 5.0),
                        (10.0, 0.0), (12.0, 0.0), (20.0, 8.0)])
    stage.GetRootLayer().Save()
    return tmp_path / "shot.usda"


def _played(path, n=200):
    stage = Usd.Stage.Open(str(path))
    attr = stage.GetPrimAtPath("/A").GetAttribute("xformOp:orient")
    ts = np.linspace(0, 20, n)
    return np.array([[*q.GetImaginary(), q.GetReal()] for q in (attr.Get(t) for t in ts)])


def _same_rotation(a, b, tol=1e-6):
    return np.minimum(np.linalg.norm(a - b, axis=1), np.linalg.norm(a + b, axis=1)).max() < tol


def test_clip_rotations_are_channels_in_stage_time(clipped):
    a = usd.read(clipped)
    assert not a.warnings
    (ch,) = a.channels
    stage = Usd.Stage.Open(str(clipped))
    attr = stage.GetPrimAtPath("/A").GetAttribute("xformOp:orient")
    np.testing.assert_array_equal(ch.times * 24, attr.GetTimeSamples())
    src = ch.key.source
    # stage 5 jumps back to clip time 0 (the loop), stage 10-12 holds clip B's time 0
    at = dict(zip(src.stage_times.tolist(), zip(src.clip_index.tolist(),
                                                src.layer_times.tolist())))
    assert at[5.0] == (0, 0.0) and at[9.0] == (0, 4.0) and at[12.0] == (1, 0.0)
    assert at[10.0] == (1, 0.0) and at[13.0] == (1, 1.0) and 11.0 not in at   # the hold
    rep = api.check(clipped)
    assert rep.needs_fixing()
    assert rep.channels[0].counts()["sign_flips"] == len(find_sign_flips(ch.values)) >= 3


def test_clean_o_writes_cleaned_clip_copies_and_keeps_playback(clipped, tmp_path):
    before = {p: p.read_bytes() for p in tmp_path.glob("*.usda")}
    out = tmp_path / "out" / "shot.usda"
    out.parent.mkdir()
    r = run("clean", clipped, "-o", out)
    assert r.exit_code == 0, r.stderr
    assert {p: p.read_bytes() for p in tmp_path.glob("*.usda")} == before   # inputs kept
    assert sorted(p.name for p in out.parent.iterdir()) == [
        "shot.clipA.usda", "shot.clipB.usda", "shot.usda"]
    (ch,) = usd.read(out).channels
    assert len(find_sign_flips(ch.values)) == 0
    assert _same_rotation(_played(out), _played(clipped))
    r = run("check", out)
    assert r.exit_code == 0, r.stdout


def test_in_place_edits_the_clip_layers(clipped, tmp_path):
    root = clipped.read_bytes()
    r = run("clean", "--in-place", clipped, "--json")
    assert r.exit_code == 0, r.stderr
    rep = json.loads(r.stdout)
    assert sorted(rep["output"].split(", ")) == [str(tmp_path / "clipA.usda"),
                                                 str(tmp_path / "clipB.usda")]
    assert clipped.read_bytes() == root
    (ch,) = usd.read(clipped).channels
    assert len(find_sign_flips(ch.values)) == 0


def test_override_points_the_clip_set_at_cleaned_copies(clipped, tmp_path):
    ref = _played(clipped)
    ov = tmp_path / "fix" / "shot.fix.usda"
    r = run("clean", clipped, "--override", ov)
    assert r.exit_code == 0, r.stderr
    assert (tmp_path / "fix" / "shot.fix.clipA.usda").is_file()
    layer = Sdf.Layer.FindOrOpen(str(ov))
    clips = layer.GetPrimAtPath("/A").GetInfo("clips")
    assert set(clips["default"]) == {"assetPaths"}       # times/active composed from the input
    (ch,) = usd.read(ov).channels
    assert len(find_sign_flips(ch.values)) == 0
    assert _same_rotation(_played(ov), ref)


def test_resample_keeps_clip_keys_and_says_so(clipped, tmp_path):
    rep = api.clean_file(clipped, tmp_path / "r.usda", resample="bezier", fps=24)
    (c,) = rep.channels
    assert c.keys_out == c.keys_in and c.sign_flips_fixed > 0
    assert [p.code for p in c.problems][-1] == "not_resampled"


def test_a_loop_needing_two_values_for_one_clip_sample_is_refused(tmp_path):
    """Clip keys 0, 120, 240, 300 deg about Z, played 0-3 twice: the cycle 0 -> 120 -> 240
    -> 0 has an odd number of negative dots, so the shortest-path fix needs clip key 0 with
    both signs; nothing is written, the reason is given."""
    deg = np.array([0.0, 120.0, 240.0, 300.0])
    half = np.radians(deg) / 2
    q = np.stack([0 * half, 0 * half, np.sin(half), np.cos(half)], axis=1)
    _clip_layer(tmp_path / "c.usda", range(4), q)
    stage = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    x = UsdGeom.Xform.Define(stage, "/A")
    x.AddOrientOp()
    clips = Usd.ClipsAPI(x.GetPrim())
    clips.SetClipAssetPaths([Sdf.AssetPath("./c.usda")])
    clips.SetClipPrimPath("/Clip")
    clips.SetClipActive([(0.0, 0)])
    clips.SetClipTimes([(0.0, 0.0), (3.0, 3.0), (3.0, 0.0), (6.0, 3.0)])
    stage.GetRootLayer().Save()
    (ch,) = usd.read(tmp_path / "s.usda").channels
    assert ch.key.source.layer_times.tolist() == [0, 1, 2, 3, 0, 1, 2, 3]   # 3-: left limit
    before = (tmp_path / "c.usda").read_bytes()
    r = run("clean", "--in-place", tmp_path / "s.usda")
    assert r.exit_code == 1 and "looping clip" in r.stderr, (r.stdout, r.stderr)
    assert (tmp_path / "c.usda").read_bytes() == before


def test_real_clip_files_are_read_without_unsupported_warnings(tmp_path):
    for src in (ELEPHANT, LETTERS):
        a = usd.read(src)
        assert not [w for w in a.warnings if w.code == "unsupported"], a.warnings
        assert any(c.meta.get("value_clips") for c in a.channels)
        out = tmp_path / src.parent.name / src.name
        out.parent.mkdir()
        assert run("clean", src, "-o", out).exit_code == 0
        assert len(usd.read(out).channels) == len(a.channels)
    # the derived elephant clips hold the Monochord animation: its joints have no flips
    rep = api.check(ELEPHANT)
    assert [c.counts()["sign_flips"] for c in rep.channels] == [0, 0]
    assert len(rep.channels[0].problems) == 0 and rep.channels[0].keys_in == 3023


def test_clip_delivered_matrix_shrink_is_reported_and_left(tmp_path):
    """Keys cannot be inserted into a clip (its keys live in clip time): the shrink stays
    reported, the clean still writes, nothing in the clip changes."""
    from pxr import Gf
    layer = Sdf.Layer.CreateNew(str(tmp_path / "c.usda"))
    prim = Sdf.CreatePrimInLayer(layer, "/Clip")
    prim.specifier = Sdf.SpecifierDef
    attr = Sdf.AttributeSpec(prim, "xformOp:transform", Sdf.ValueTypeNames.Matrix4d)
    layer.SetTimeSample(attr.path, 0.0, Gf.Matrix4d(1))
    layer.SetTimeSample(attr.path, 1.0, Gf.Matrix4d().SetRotate(
        Gf.Rotation(Gf.Vec3d(0, 0, 1), 170)))
    layer.Save()
    stage = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    x = UsdGeom.Xform.Define(stage, "/A")
    x.AddTransformOp()
    clips = Usd.ClipsAPI(x.GetPrim())
    clips.SetClipAssetPaths([Sdf.AssetPath("./c.usda")])
    clips.SetClipPrimPath("/Clip")
    clips.SetClipActive([(0.0, 0)])
    stage.GetRootLayer().Save()
    rep = api.check(tmp_path / "s.usda")
    assert rep.channels[0].representation == "matrix"
    assert rep.channels[0].counts()["matrix_shrink"] == 1
    out = tmp_path / "o" / "s.usda"
    out.parent.mkdir()
    r = api.clean_file(tmp_path / "s.usda", out)
    assert not r.channels[0].changed and sorted(p.name for p in out.parent.iterdir()) == ["s.usda"]


def test_skel_animation_clips_with_flips_are_found_and_fixed_in_the_crate_clip(tmp_path):
    """The derived elephant clips with sign flips put into its second crate clip (every
    other sample of joint 0 negated): check fails, clean -o writes a cleaned copy of that
    clip only, and USD plays the same rotations."""
    import shutil
    src_dir = tmp_path / "in"
    shutil.copytree(ELEPHANT.parent, src_dir)
    for f in src_dir.iterdir():
        f.chmod(0o644)
    clip = Sdf.Layer.FindOrOpen(str(src_dir / "monochord_anim.2.usdc"))
    path = Sdf.Path("/SoC_ElephantWithMonochord/Object/Elefant_Monochord_Play/_anim.rotations")
    times = sorted(clip.ListTimeSamplesForPath(path))
    from pxr import Vt
    for t in times[1::2]:
        q = np.array(clip.QueryTimeSample(path, t))
        q[0] *= -1
        clip.SetTimeSample(path, t, Vt.QuatfArray.FromNumpy(q.astype(np.float32)))
    clip.Save()
    src = src_dir / ELEPHANT.name
    rep = api.check(src)
    assert rep.channels[0].counts()["sign_flips"] >= len(times) - 1
    assert run("check", src).exit_code == 1
    out = tmp_path / "out" / src.name
    out.parent.mkdir()
    r = run("clean", src, "-o", out)
    assert r.exit_code == 0, r.stderr
    written = sorted(p.name for p in out.parent.iterdir())
    # clip 1 is untouched; clip 3 may follow clip 2's parity (shortest-path signs)
    assert written[0] == "monochord_clips.monochord_anim.2.usdc" and written[-1] == (
        "monochord_clips.usda") and "monochord_clips.monochord_anim.1.usdc" not in written
    assert run("check", out).exit_code == 0
    a, b = Usd.Stage.Open(str(src)), Usd.Stage.Open(str(out))
    pa = a.GetPrimAtPath(str(path.GetPrimPath())).GetAttribute("rotations")
    pb = b.GetPrimAtPath(str(path.GetPrimPath())).GetAttribute("rotations")
    for t in np.linspace(1, 3023, 200):
        x, y = np.array(pa.Get(t), np.float64), np.array(pb.Get(t), np.float64)
        assert _same_rotation(x, y), t


def test_clip_set_authored_under_a_reference_offset_maps_through_it(clipped, tmp_path):
    """shot.usda referenced with offset 100: the clip set's times are in shot.usda's time;
    the channel is read (not refused as unexplained) and clean keeps what USD plays."""
    outer = Usd.Stage.CreateNew(str(tmp_path / "outer.usda"))
    p = outer.DefinePrim("/A")
    p.GetReferences().AddReference("./shot.usda", "/A", Sdf.LayerOffset(100.0))
    outer.SetTimeCodesPerSecond(24)
    outer.GetRootLayer().Save()
    (ch,) = usd.read(tmp_path / "outer.usda").channels
    src = ch.key.source
    at = dict(zip(src.stage_times.tolist(), zip(src.clip_index.tolist(),
                                                src.layer_times.tolist())))
    assert at[105.0] == (0, 0.0) and at[112.0] == (1, 0.0)
    out = tmp_path / "o" / "outer.usda"
    out.parent.mkdir()
    r = run("clean", tmp_path / "outer.usda", "-o", out)
    assert r.exit_code == 0, r.stderr
    (after,) = usd.read(out).channels
    assert len(find_sign_flips(after.values)) == 0
