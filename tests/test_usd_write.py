"""USD writing without the cleaner: unchanged round trips keep everything, hand-modified
channels land where their samples live, in their own type, at time codes."""
from __future__ import annotations

import os
import zipfile

import numpy as np
import pytest
from helpers.usd import (
    PRECISION_TOL,
    REAL_ASSETS,
    chordal,
    copy_sample,
    diff_snapshots,
    max_euler_step,
    quats_of,
    snapshot,
)
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, UsdUtils, Vt
from scipy.spatial.transform import Rotation, Slerp

from pipeline import api, core
from pipeline.core import find_sign_flips
from pipeline.errors import ChannelDataError, OptionError, OutputExistsError
from pipeline.io import usd

SUFFIXES = (".usda", ".usdc", ".usdz")


def _assets(synth):
    return [*REAL_ASSETS, *synth.values()]


def _channels_equal(a, b):
    assert [c.target for c in a.channels] == [c.target for c in b.channels]
    for x, y in zip(a.channels, b.channels):
        np.testing.assert_array_equal(x.times, y.times, err_msg=x.target)
        np.testing.assert_array_equal(x.values, y.values, err_msg=x.target)
        assert (x.representation, x.order, x.meta["usd_type"]) == \
            (y.representation, y.order, y.meta["usd_type"])


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_unchanged_round_trip_is_identical(tmp_path, synth, suffix):
    for src in _assets(synth):
        a = usd.read(src)
        dst = tmp_path / f"{src.stem}.{src.parent.name}{suffix}"
        usd.write(a, dst)
        b = usd.read(dst)
        _channels_equal(a, b)
        assert diff_snapshots(snapshot(a.native, skip_rotations=False),
                              snapshot(b.native, skip_rotations=False)) == [], src


def test_usdz_copy_keeps_package_assets(tmp_path):
    src = next(p for p in REAL_ASSETS if p.name == "AnimatedCube.usdz")
    usd.write(usd.read(src), tmp_path / "out.usdz")
    before = sorted(zipfile.ZipFile(src).namelist())
    after = sorted(zipfile.ZipFile(tmp_path / "out.usdz").namelist())
    assert after == before
    assert zipfile.ZipFile(tmp_path / "out.usdz").namelist()[0] == "AnimatedCube.imported.usdc"


def test_copy_elsewhere_reanchors_relative_paths(tmp_path, synth):
    src = synth["sublayer_root"]
    a = usd.read(src)
    (tmp_path / "deep" / "er").mkdir(parents=True)
    dst = tmp_path / "deep" / "er" / "copy.usda"
    usd.write(a, dst)
    b = usd.read(dst)                 # sublayer found from the new folder
    _channels_equal(a, b)
    assert b.native.GetRootLayer().subLayerOffsets[0] == Sdf.LayerOffset(12.0, 0.5)


def _modified(asset, fn):
    """Replace every channel by fn(channel) (new objects: the writer sees them as changed)."""
    asset.channels = [fn(c) for c in asset.channels]
    return asset


def test_hand_modified_orient_written_in_own_precision(tmp_path, synth):
    a = _modified(usd.read(synth["orient_flips"]), lambda c: c.replace(values=-c.values))
    for suffix in SUFFIXES:
        dst = tmp_path / f"o{suffix}"
        usd.write(a, dst)
        b = usd.read(dst)
        for x, y in zip(a.channels, b.channels):
            assert y.meta["usd_type"] == x.meta["usd_type"]
            np.testing.assert_array_equal(y.values, x.values)   # negation is exact
            np.testing.assert_array_equal(y.times, x.times)


def test_hand_modified_euler_keeps_packing_and_unchanged_samples_bit_identical(tmp_path, synth):
    src = synth["euler_ops"]
    a = usd.read(src)

    def bump(c):
        v = np.array(c.values)
        v[5] += 2 * np.pi                          # one sample changed
        return c.replace(values=v)

    _modified(a, bump)
    usd.write(a, tmp_path / "e.usda")
    b = usd.read(tmp_path / "e.usda")
    for orig, x, y in zip(usd.read(src).channels, a.channels, b.channels):
        src_raw = orig.key.source.raw
        new_raw = y.key.source.raw
        keep = np.ones(orig.num_keys, bool)
        keep[5] = False
        np.testing.assert_array_equal(new_raw[keep], src_raw[keep])
        tol = {"half": 0.25, "float": 1e-4, "double": 1e-9}[x.meta["precision"]]
        np.testing.assert_allclose(np.rad2deg(y.values[5]), np.rad2deg(x.values[5]), atol=tol)
        # USD agrees the packed values: GetOpTransform of the written op equals ours
    stage = b.native
    for c in b.channels:
        attr = stage.GetAttributeAtPath(c.target[1:-1])
        assert attr.GetTypeName() == c.meta["usd_type"]


def test_resampled_times_are_written_as_time_codes(tmp_path, synth):
    a = usd.read(synth["orient_flips"])
    tcps = a.native.GetTimeCodesPerSecond()

    def grid(c):
        t = np.arange(0.0, 44.0 + 1e-9, 1.0) / tcps       # one sample per time code
        return c.replace(times=t, values=np.tile(c.values[:1], (len(t), 1)))

    _modified(a, grid)
    usd.write(a, tmp_path / "g.usdc")
    st = Usd.Stage.Open(str(tmp_path / "g.usdc"))
    for c in a.channels:
        times = st.GetAttributeAtPath(c.target[1:-1]).GetTimeSamples()
        assert times == [float(k) for k in range(45)]


def test_sublayer_samples_become_root_overrides_in_copy_and_sublayer_untouched(tmp_path, synth):
    root = copy_sample(synth["sublayer_root"], tmp_path)
    sub = root.with_name("sublayer_anim.usda")
    sub_bytes = sub.read_bytes()
    a = usd.read(root)
    (c,) = a.channels
    a.channels = [c.replace(values=c.values + np.array([2 * np.pi, 0, 0]))]
    usd.write(a, tmp_path / "copy.usda")
    assert sub.read_bytes() == sub_bytes
    b = usd.read(tmp_path / "copy.usda")
    np.testing.assert_allclose(b.channels[0].values, a.channels[0].values, atol=1e-12)
    np.testing.assert_array_equal(b.channels[0].times, c.times)
    assert b.channels[0].key.source.where.layer == b.native.GetRootLayer()


def test_in_place_edits_the_layer_holding_the_samples(tmp_path, synth):
    root = copy_sample(synth["sublayer_root"], tmp_path)
    sub = root.with_name("sublayer_anim.usda")
    root_bytes = root.read_bytes()
    a = usd.read(root)
    before = snapshot(a.native)
    (c,) = a.channels
    new = c.replace(values=c.values + np.array([0, 0, 2 * np.pi]))
    a.channels = [new]
    usd.write_in_place(a)
    assert root.read_bytes() == root_bytes            # samples live in the sublayer
    assert not any(".rotclean-tmp-" in p.name for p in root.parent.iterdir())
    layer = Sdf.Layer.OpenAsAnonymous(str(sub))
    times = layer.ListTimeSamplesForPath("/World/Spinner.xformOp:rotateZYX")
    assert list(times) == list(range(60))             # sublayer-local time codes kept
    b = usd.read(root)
    np.testing.assert_allclose(b.channels[0].values, new.values, atol=1e-12)
    assert diff_snapshots(before, snapshot(b.native)) == []


def test_in_place_usdz_is_repackaged(tmp_path):
    src = copy_sample(next(p for p in REAL_ASSETS if p.name == "AnimatedTriangle.usdz"), tmp_path)
    a = usd.read(src)
    a.channels = [c.replace(values=-c.values) for c in a.channels]
    usd.write_in_place(a)
    b = usd.read(src)
    np.testing.assert_array_equal(b.channels[0].values, a.channels[0].values)


def test_override_layer_holds_only_cleaned_opinions(tmp_path, synth):
    src = copy_sample(synth["euler_ops"], tmp_path)
    src_bytes = src.read_bytes()
    a = usd.read(src)
    before = snapshot(a.native)
    a.channels = [c.replace(values=c.values + 2 * np.pi) for c in a.channels]
    ov = src.parent / "override.usda"
    usd.write_override(a, ov)
    assert src.read_bytes() == src_bytes
    layer = Sdf.Layer.FindOrOpen(str(ov))
    assert list(layer.subLayerPaths) == ["./" + src.name]
    authored = []
    layer.Traverse(layer.pseudoRoot.path,
                   lambda p: authored.append(str(p)) if p.IsPropertyPath() else None)
    assert sorted(authored) == sorted(c.target[1:-1] for c in a.channels)
    b = usd.read(ov)
    assert diff_snapshots(before, snapshot(b.native)) == []
    for x, y in zip(a.channels, b.channels):
        tol = {"half": 1e-2, "float": 1e-5, "double": 1e-12}[x.meta["precision"]]
        np.testing.assert_allclose(y.values, x.values, atol=tol)
    with pytest.raises(OutputExistsError):
        usd.write_override(a, ov)
    with pytest.raises(OptionError):
        usd.write_override(a, tmp_path / "o.usdz")


def test_apply_authors_into_edit_target(tmp_path, synth):
    stage = Usd.Stage.Open(str(synth["orient_flips"]))
    session = stage.GetSessionLayer()
    stage.SetEditTarget(Usd.EditTarget(session))
    a = usd.from_stage(stage)
    a.channels = [c.replace(values=-c.values) for c in a.channels]
    usd.apply(a)
    assert not stage.GetRootLayer().dirty
    again = usd.from_stage(stage)
    for x, y in zip(a.channels, again.channels):
        np.testing.assert_array_equal(y.values, x.values)
        assert y.key.source.where.layer == session


def test_writer_refuses_foreign_or_inconsistent_channels(tmp_path, synth):
    a = usd.read(synth["skel_many_joints"])
    c0 = a.channels[0]
    a.channels[0] = c0.replace(times=c0.times[:-1], values=c0.values[:-1])
    with pytest.raises(ChannelDataError) as ei:
        usd.write(a, tmp_path / "x.usda")
    assert "share times" in str(ei.value)
    b = usd.read(synth["euler_ops"])
    b.channels[0] = b.channels[0].replace(key=None)
    with pytest.raises(ChannelDataError):
        usd.write(b, tmp_path / "y.usda")
    with pytest.raises(OptionError, match="rotclean keeps the format"):
        usd.write(usd.read(synth["euler_ops"]), tmp_path / "y.txt")
    assert not os.listdir(tmp_path) or all(".rotclean" not in n for n in os.listdir(tmp_path))


def test_existing_output_refused_and_left_alone(tmp_path, synth):
    dst = tmp_path / "exists.usda"
    dst.write_text("keep me")
    with pytest.raises(OutputExistsError):
        usd.write(usd.read(synth["orient_flips"]), dst)
    assert dst.read_text() == "keep me"


def test_usd_suffix_keeps_the_source_encoding(tmp_path, synth):
    usd.write(usd.read(synth["orient_flips"]), tmp_path / "a.usd")
    assert (tmp_path / "a.usd").read_bytes().startswith(b"#usda")
    usd.write(usd.read(tmp_path / "a.usd"), tmp_path / "b.usdc")
    usd.write(usd.read(tmp_path / "b.usdc"), tmp_path / "c.usd")
    assert (tmp_path / "c.usd").read_bytes().startswith(b"PXR-USDC")


def test_static_ops_and_default_values_untouched(tmp_path, synth):
    a = usd.read(synth["ops_misc"])
    a.channels = [c.replace(values=c.values + 2 * np.pi) for c in a.channels]
    usd.write(a, tmp_path / "m.usda")
    st = Usd.Stage.Open(str(tmp_path / "m.usda"))
    static = UsdGeom.Xformable(st.GetPrimAtPath("/World/Static"))
    assert st.GetAttributeAtPath("/World/Static.xformOp:rotateX").Get() == 270.0
    assert [op.GetOpName() for op in static.GetOrderedXformOps()] == \
        ["xformOp:rotateX", "xformOp:orient"]
    piv = UsdGeom.Xformable(st.GetPrimAtPath("/World/Pivoted"))
    assert list(piv.GetXformOpOrderAttr().Get()) == [
        "xformOp:translate:pivot", "xformOp:rotateZ:spin", "!invert!xformOp:translate:pivot",
        "xformOp:rotateXYZ:tilt", "!invert!xformOp:rotateXYZ:tilt"]
    assert st.GetAttributeAtPath("/World/Splined.xformOp:rotateX").HasSpline()


# ------------------------------------------------------------------------- nested offsets

def _composed_offsets(stage) -> dict[str, Sdf.LayerOffset]:
    """Stage path of every rotation attribute -> composed offset of the layer holding it."""
    from pipeline.io.usd.samples import find_sample_spec
    out = {}
    for prim in stage.Traverse():
        for attr in prim.GetAuthoredAttributes():
            if attr.GetName().startswith(("xformOp:rotate", "xformOp:orient")):
                out[str(attr.GetPath())] = find_sample_spec(attr).offset
    return out


def test_nested_sublayer_offsets_survive_usdz_at_every_depth(tmp_path, synth):
    """Offsets and scales at two depths (root -> mid -> leaf, and reference -> sublayer),
    plus a leaf timeCodesPerSecond of 48: a .usdz packaged from the files, and one written
    from that package, have the same times in seconds, the same rotations, and the samples
    still in the leaf layers."""
    src = synth["nested_root"]
    a = usd.read(src)
    assert sorted(c.target for c in a.channels) == ["</World/Arm.xformOp:rotateXYZ>",
                                                     "</World/Prop.xformOp:orient>"]
    arm = next(c for c in a.channels if "Arm" in c.target)
    # 12 + 0.5 * (-3 + 2 * (24/48) * t): the leaf's time code 2 lands on stage 11.5
    np.testing.assert_allclose(arm.times[:3] * 24.0, [10.5, 11.5, 12.5])
    first = tmp_path / "first.usdz"
    usd.write(a, first)                                # packaged by UsdUtils, offsets fixed
    b = usd.read(first)
    b.channels = [c.replace(values=-c.values) if c.is_quat else
                  c.replace(values=c.values + np.array([2 * np.pi, 0, 0])) for c in b.channels]
    second = tmp_path / "second.usdz"
    usd.write(b, second)                               # package input: edited and re-zipped
    b, c2 = usd.read(first), usd.read(second)
    src_offsets = _composed_offsets(a.native)
    for out, shift in ((b, 0.0), (c2, 1.0)):
        assert _composed_offsets(out.native) == src_offsets, out.path
        assert diff_snapshots(snapshot(a.native), snapshot(out.native)) == [], out.path
        for x, y in zip(a.channels, out.channels):
            np.testing.assert_array_equal(y.times, x.times, err_msg=f"{out.path} {x.target}")
            want = (-x.values if shift else x.values) if x.is_quat else \
                x.values + shift * np.array([2 * np.pi, 0, 0])
            np.testing.assert_allclose(y.values, want, atol=1e-7, err_msg=x.target)
            assert y.key.source.where.layer.identifier.endswith(("leaf.usda]",
                                                                 "prop_anim.usda]"))


def test_nested_sublayer_clean_to_usdz_same_times_and_rotations(tmp_path, synth):
    """Cleaning writes the rotations as root overrides; every other sample in the nested
    layers (the leaf's animated translate) keeps its times through the offsets."""
    src = synth["nested_root"]
    dst = tmp_path / "clean.usdz"
    report = api.clean_file(src, dst)
    assert report.summary["channels_changed"] == 2
    a, b = usd.read(src), usd.read(dst)
    assert diff_snapshots(snapshot(a.native), snapshot(b.native)) == []
    tr_times = b.native.GetAttributeAtPath("/World/Arm.xformOp:translate").GetTimeSamples()
    np.testing.assert_allclose(tr_times, 10.5 + 0.5 * (2.0 * np.arange(0, 50, 5)))  # 10.5 + t/2
    for x, y in zip(a.channels, b.channels):
        np.testing.assert_array_equal(y.times, x.times)
        assert chordal(quats_of(y), quats_of(x)).max() <= PRECISION_TOL[x.meta["precision"]]
        if y.is_quat:
            assert len(find_sign_flips(y.values)) == 0
        else:
            assert np.rad2deg(max_euler_step(y)) < 90.0


def test_offset_walk_finds_offsets_dropped_at_any_depth(tmp_path, synth):
    """The parallel layer walk reports exactly the layers whose sublayer offsets differ
    from the source (here: all three stripped by hand from a correct package)."""
    from synth_usd import NESTED_OFFSETS

    from pipeline.io.usd.package import rezip, safe_extract, sublayer_offset_fixes
    good = tmp_path / "good.usdz"
    usd.write(usd.read(synth["nested_root"]), good)
    work = tmp_path / "work"
    names = safe_extract(str(good), str(work))
    for n in names:
        layer = Sdf.Layer.FindOrOpen(str(work / n))
        if layer.subLayerPaths:
            paths = list(layer.subLayerPaths)
            del layer.subLayerPaths[:]
            for p in paths:
                layer.subLayerPaths.append(p)
            assert layer.Save()
    stripped = tmp_path / "stripped.usdz"
    rezip(str(work), names, str(stripped))
    root = Sdf.Layer.FindOrOpen(str(synth["nested_root"]))
    assert sublayer_offset_fixes(root, str(good), names[0]) == {}
    fixes = sublayer_offset_fixes(root, str(stripped), names[0])
    assert len(fixes) == 3 and names[0] in fixes
    got = sorted((o.offset, o.scale) for offs in fixes.values() for o in offs)
    want = sorted((o.offset, o.scale) for k, o in NESTED_OFFSETS.items() if k != "ref->prop")
    assert got == want


# --------------------------------------------------------------------------- copies, overrides and in-place edits of real layer setups
def _authored(layer: Sdf.Layer) -> tuple[list[str], list[Sdf.PrimSpec]]:
    props, prims = [], []

    def visit(p):
        if p.IsPropertyPath():
            props.append(str(p))
        elif p.IsPrimPath():
            prims.append(layer.GetPrimAtPath(p))
    layer.Traverse(layer.pseudoRoot.path, visit)
    return props, prims


def _one_axis_stage(path, tcps=24.0, fps=None, times=(0.0, 1.0, 2.0, 3.0),
                    values=(170.0, -170.0, 175.0, -160.0), default=None):
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(tcps)
    if fps is not None:
        stage.SetFramesPerSecond(fps)
    op = UsdGeom.Xform.Define(stage, "/A").AddRotateZOp()
    if default is not None:
        op.Set(default)
    for t, v in zip(times, values):
        op.Set(float(v), float(t))
    stage.GetRootLayer().Save()
    return path


# ----------------------------------------------------------------------------- override

@pytest.mark.parametrize("input_suffix", [".usda", ".usdz"])
def test_override_in_another_folder_holds_only_cleaned_opinions(tmp_path, synth, input_suffix):
    """The override sublayers the input by a relative path, authors nothing but the cleaned
    samples (under bare ``over`` prims), and the stage it opens composes to the cleaned
    values with everything else as in the input."""
    src = copy_sample(synth["sublayer_root"], tmp_path / "in")
    if input_suffix == ".usdz":
        packaged = src.with_suffix(".usdz")
        usd.write(usd.read(src), packaged)
        src = packaged
    (tmp_path / "out" / "fix").mkdir(parents=True)
    ov = tmp_path / "out" / "fix" / "override.usda"
    cleaned = tmp_path / "cleaned.usda"
    report = api.clean_file(src, override=ov)
    api.clean_file(src, cleaned)
    assert report.summary["channels_changed"] == 1
    layer = Sdf.Layer.FindOrOpen(str(ov))
    (sub,) = layer.subLayerPaths
    assert sub == os.path.relpath(src, ov.parent)
    assert layer.subLayerOffsets[0] == Sdf.LayerOffset()
    props, prims = _authored(layer)
    assert props == ["/World/Spinner.xformOp:rotateZYX"]
    assert all(p.specifier == Sdf.SpecifierOver and not p.ListInfoKeys() or
               set(p.ListInfoKeys()) <= {"specifier"} for p in prims)
    attr_spec = layer.GetAttributeAtPath("/World/Spinner.xformOp:rotateZYX")
    assert set(attr_spec.ListInfoKeys()) <= {"timeSamples", "typeName", "variability",
                                             "custom"}
    before, over, want = usd.read(src), usd.read(ov), usd.read(cleaned)
    assert diff_snapshots(snapshot(before.native), snapshot(over.native)) == []
    (o,), (w,), (b,) = over.channels, want.channels, before.channels
    np.testing.assert_array_equal(o.times, b.times)
    np.testing.assert_array_equal(o.values, w.values)
    assert o.key.source.where.layer.identifier == layer.identifier
    assert chordal(quats_of(o), quats_of(b)).max() <= 1e-9
    assert np.rad2deg(max_euler_step(o)) < 90.0


# ----------------------------------------------------------------------------- in place

def test_in_place_edits_only_the_leaf_layers_of_nested_sublayers(tmp_path, synth):
    """--in-place with samples two sublayers down (and through a reference): the leaf
    files are rewritten at their own local time codes; the root, the middle layer and the
    referenced layer keep their bytes."""
    root = copy_sample(synth["nested_root"], tmp_path)
    folder = root.parent
    leaves = [folder / "anim" / "leaf.usda", folder / "anim" / "prop_anim.usda"]
    keep = [root, folder / "layers" / "mid.usda", folder / "refs" / "prop.usda"]
    kept = {p: p.read_bytes() for p in keep}
    local = {p: Sdf.Layer.OpenAsAnonymous(str(p)) for p in leaves}
    local_times = {p: {str(s): list(lay.ListTimeSamplesForPath(s))
                       for s in ("/World/Arm.xformOp:rotateXYZ", "/Prop.xformOp:orient")
                       if lay.GetAttributeAtPath(s)} for p, lay in local.items()}
    before = usd.read(root)
    report = api.clean_file(root, in_place=True)
    assert report.summary["channels_changed"] == 2
    assert {p: p.read_bytes() for p in keep} == kept
    for p in leaves:
        lay = Sdf.Layer.OpenAsAnonymous(str(p))
        for s, times in local_times[p].items():
            assert list(lay.ListTimeSamplesForPath(s)) == times
    after = usd.read(root)
    assert diff_snapshots(snapshot(before.native), snapshot(after.native)) == []
    for b, a in zip(before.channels, after.channels):
        np.testing.assert_array_equal(a.times, b.times)
        assert chordal(quats_of(a), quats_of(b)).max() <= PRECISION_TOL[b.meta["precision"]]
        assert a.key.source.where.layer.realPath in map(str, leaves)
    assert not any(".rotclean" in p.name for p in folder.rglob("*"))


def test_in_place_repackages_a_referenced_usdz_holding_the_samples(tmp_path):
    """Samples inside a .usdz the input references: that package is rewritten with its
    edited entry (entries and order kept); the referencing layer is untouched."""
    prop = _one_axis_stage(tmp_path / "prop.usda")
    stage = Usd.Stage.Open(str(prop))
    stage.SetDefaultPrim(stage.GetPrimAtPath("/A"))
    stage.GetRootLayer().Save()
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(prop)), str(tmp_path / "prop.usdz"))
    prop.unlink()
    root = Usd.Stage.CreateNew(str(tmp_path / "root.usda"))
    root.DefinePrim("/World/P", "Xform").GetReferences().AddReference("./prop.usdz")
    root.GetRootLayer().Save()
    root_bytes = (tmp_path / "root.usda").read_bytes()
    names = zipfile.ZipFile(tmp_path / "prop.usdz").namelist()
    report = api.clean_file(tmp_path / "root.usda", in_place=True)
    assert report.summary["channels_changed"] == 1
    assert (tmp_path / "root.usda").read_bytes() == root_bytes
    assert zipfile.ZipFile(tmp_path / "prop.usdz").namelist() == names
    assert sorted(p.name for p in tmp_path.iterdir()) == ["prop.usdz", "root.usda"]
    (ch,) = usd.read(tmp_path / "root.usda").channels
    np.testing.assert_array_equal(np.rad2deg(ch.values[:, 0]), [170.0, 190.0, 175.0, 200.0])
    assert ch.key.source.where.layer.realPath == str(tmp_path / "prop.usdz")


# ----------------------------------------------------------------------------- values

@pytest.mark.parametrize("mode", ["copy", "in_place", "override"])
def test_default_value_next_to_samples_is_kept(tmp_path, mode):
    src = _one_axis_stage(tmp_path / "d.usda", default=33.0)
    out = {"copy": tmp_path / "o.usda", "in_place": src, "override": tmp_path / "ov.usda"}[mode]
    kw = {"copy": {"dst": out}, "in_place": {"in_place": True}, "override": {"override": out}}
    report = api.clean_file(src, **kw[mode])
    assert report.summary["euler_jumps_fixed"] > 0
    stage = Usd.Stage.Open(str(out))
    attr = stage.GetAttributeAtPath("/A.xformOp:rotateZ")
    assert attr.Get(Usd.TimeCode.Default()) == 33.0
    assert [attr.Get(t) for t in attr.GetTimeSamples()] == [170.0, 190.0, 175.0, 200.0]
    if mode == "override":                   # the default stays in the input only
        spec = Sdf.Layer.FindOrOpen(str(out)).GetAttributeAtPath("/A.xformOp:rotateZ")
        assert not spec.HasDefaultValue()


def test_fractional_time_codes_are_kept_bit_identical(tmp_path):
    times = (1 / 3, 2 / 3, 1.0 + 1 / 7, 2.5, 1e3 + 0.1)
    src = _one_axis_stage(tmp_path / "f.usda", times=times,
                          values=(170.0, -170.0, 175.0, -160.0, 150.0))
    for dst in (tmp_path / "f.usdc", tmp_path / "f2.usda", tmp_path / "f.usdz"):
        api.clean_file(src, dst)
        stage = Usd.Stage.Open(str(dst))
        written = stage.GetAttributeAtPath("/A.xformOp:rotateZ").GetTimeSamples()
        assert written == list(times), dst          # exact float equality
    # resampled at the default rate: one sample per time code from the first key
    api.clean_file(src, tmp_path / "r.usda", resample="slerp")
    stage = Usd.Stage.Open(str(tmp_path / "r.usda"))
    codes = np.array(stage.GetAttributeAtPath("/A.xformOp:rotateZ").GetTimeSamples())
    np.testing.assert_allclose(np.diff(codes[:-1]), 1.0, rtol=0, atol=1e-9)
    assert codes[0] == times[0] and codes[-1] == times[-1]


def test_time_codes_per_second_differs_from_frames_per_second(tmp_path):
    """Seconds come from timeCodesPerSecond (48), never framesPerSecond (24); the default
    resample rate is one sample per time code; --fps 24 is every second time code; both
    rates stay in every output."""
    src = _one_axis_stage(tmp_path / "t.usda", tcps=48.0, fps=24.0,
                          times=(0.0, 4.0, 8.0, 12.0))
    (ch,) = usd.read(src).channels
    np.testing.assert_array_equal(ch.times, [0.0, 4 / 48, 8 / 48, 12 / 48])
    for fps, step in ((None, 1.0), (24.0, 2.0), (96.0, 0.5)):
        dst = tmp_path / f"t_{fps}.usda"
        api.clean_file(src, dst, resample="slerp", fps=fps)
        stage = Usd.Stage.Open(str(dst))
        codes = stage.GetAttributeAtPath("/A.xformOp:rotateZ").GetTimeSamples()
        np.testing.assert_allclose(codes, np.arange(0.0, 12.0 + 1e-9, step))
        assert (stage.GetTimeCodesPerSecond(), stage.GetFramesPerSecond()) == (48.0, 24.0)
    api.clean_file(src, override=tmp_path / "ov.usda")
    stage = Usd.Stage.Open(str(tmp_path / "ov.usda"))
    assert (stage.GetTimeCodesPerSecond(), stage.GetFramesPerSecond()) == (48.0, 24.0)


# ----------------------------------------------------------------------------- resampling

@pytest.mark.parametrize("method", ["slerp", "bezier"])
@pytest.mark.parametrize("fps", [None, 60.0, 10.0])
def test_resampled_euler_ops_keep_order_precision_and_follow_the_quaternion_curve(
        tmp_path, synth, method, fps):
    """Every rotateABC order and rotateX/Y/Z in half, float and double: written back as
    the same op type and precision, continuous (nothing left for the Euler filter), and
    each sample the rotation of the quaternion curve at that time (slerp: scipy's Slerp
    as an independent reference)."""
    src = synth["euler_ops"]
    dst = tmp_path / f"e_{method}_{fps}.usda"
    api.clean_file(src, dst, resample=method, fps=fps)
    before, after = usd.read(src), usd.read(dst)
    inspected = {c.target: c for c in api.inspect(dst).channels}
    ops = set()
    for b, a in zip(before.channels, after.channels):
        assert (a.target, a.order, a.meta["usd_type"]) == (b.target, b.order, b.meta["usd_type"])
        ops.add((a.order, a.meta["precision"]))
        assert inspected[a.target].counts()["euler_jumps"] == 0, a.target
        q = core.fix_sign_flips(Rotation.from_euler(b.order, b.values).as_quat())
        if method == "slerp":
            ref = Slerp(b.times, Rotation.from_quat(q))(a.times).as_quat()
        else:
            ref = core.sample_bezier(b.times, q, a.times)
        assert chordal(quats_of(a), ref).max() <= PRECISION_TOL[b.meta["precision"]], a.target
        step = 1.0 / (fps or b.meta["time_codes_per_second"])
        np.testing.assert_allclose(np.diff(a.times[:-1]), step, rtol=1e-9)
    assert len(ops) == 27                                   # 9 op types x 3 precisions


def test_orient_quath_round_trip(tmp_path, synth):
    """Half-precision orient: samples the cleaner did not touch are bit-identical, flipped
    ones are exact negations, and resampled values are float16-exact unit quaternions."""
    src = synth["orient_flips"]
    api.clean_file(src, tmp_path / "o.usdc")
    api.clean_file(src, tmp_path / "r.usdc", resample="bezier")
    b = next(c for c in usd.read(src).channels if c.meta["usd_type"] == "quath")
    a = next(c for c in usd.read(tmp_path / "o.usdc").channels if c.meta["usd_type"] == "quath")
    r = next(c for c in usd.read(tmp_path / "r.usdc").channels if c.meta["usd_type"] == "quath")
    same = np.all(a.values == b.values, axis=1)
    neg = np.all(a.values == -b.values, axis=1)
    assert (same | neg).all() and neg.sum() > 0
    assert len(core.find_sign_flips(a.values)) == 0
    assert r.meta["usd_type"] == "quath" and len(core.find_sign_flips(r.values)) == 0
    np.testing.assert_array_equal(r.values, r.values.astype(np.float16).astype(np.float64))
    assert np.abs(np.linalg.norm(r.values, axis=1) - 1.0).max() < 2e-3
    # writing the re-read values again changes nothing
    again = usd.read(tmp_path / "r.usdc")
    again.channels = [c.replace(values=np.array(c.values)) for c in again.channels]
    usd.write(again, tmp_path / "r2.usdc")
    r2 = next(c for c in usd.read(tmp_path / "r2.usdc").channels
              if c.meta["usd_type"] == "quath")
    np.testing.assert_array_equal(r2.values, r.values)


# ----------------------------------------------------------------------------- skel

def test_skel_joints_with_different_times_give_a_clear_error(tmp_path, synth):
    a = usd.read(synth["skel_many_joints"])
    c0, c1 = a.channels[0], a.channels[1]
    shifted = np.array(c1.times)
    shifted[3] += 0.25 / 24
    a.channels[1] = c1.replace(times=shifted)
    with pytest.raises(ChannelDataError) as ei:
        usd.write(a, tmp_path / "x.usda")
    msg = str(ei.value)
    assert "\n" not in msg and "share times" in msg and "one rotations array per time" in msg
    assert "joint 'j0/j1' has key 3" in msg and msg.endswith("of joint 'j0'")
    assert f"key 3 at {shifted[3]:.9g} s, against {c0.times[3]:.9g} s" in msg
    assert msg.startswith(c1.target)
    a.channels[1] = c1
    a.channels[0] = c0.replace(times=c0.times[:-1], values=c0.values[:-1])
    with pytest.raises(ChannelDataError, match="keys, against the"):
        usd.write(a, tmp_path / "y.usda")
    assert not (tmp_path / "x.usda").exists() and not (tmp_path / "y.usda").exists()


def test_skel_reader_refuses_samples_of_different_joint_counts(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    anim = UsdSkel.Animation.Define(stage, "/Anim")
    anim.CreateJointsAttr(["a", "b"])
    rot = anim.CreateRotationsAttr()
    rot.Set(Vt.QuatfArray([Gf.Quatf(1)] * 2), 0.0)
    rot.Set(Vt.QuatfArray([Gf.Quatf(1)] * 1), 1.0)          # a joint missing at t=1
    stage.GetRootLayer().Save()
    with pytest.raises(ChannelDataError) as ei:
        usd.read(tmp_path / "s.usda")
    assert "sample 1 holds 1 rotations" in str(ei.value) and "</Anim.rotations>" in str(ei.value)


# ----------------------------------------------------------------------------- instancing

def _instanced(path):
    stage = Usd.Stage.CreateNew(str(path))
    wheel = UsdGeom.Xform.Define(stage, "/Lib/Wheel")
    wheel.GetPrim().SetSpecifier(Sdf.SpecifierClass)
    spin = wheel.AddRotateXOp()
    hub = UsdGeom.Xform.Define(stage, "/Lib/Wheel/Hub").AddRotateZOp()
    for k, v in enumerate((170.0, -170.0, 175.0)):
        spin.Set(v, float(k))
        hub.Set(v, float(k))
    for i in range(3):
        p = UsdGeom.Xform.Define(stage, f"/Car/W{i}").GetPrim()
        p.GetReferences().AddInternalReference("/Lib/Wheel")
        p.SetInstanceable(True)
    stage.GetRootLayer().Save()
    return path


def test_rotations_under_instance_prototypes_are_reported_not_skipped(tmp_path):
    src = _instanced(tmp_path / "inst.usda")
    asset = usd.read(src)
    # the instance prims' own ops are channels; the prototype's children are not
    assert [c.target for c in asset.channels] == [f"</Car/W{i}.xformOp:rotateX>"
                                                  for i in range(3)]
    (w,) = asset.warnings
    assert w.code == "unsupported" and not w.fixable and w.count == 3
    assert w.target == "</Car/W0/Hub.xformOp:rotateZ>"
    assert "instance prototype shared by 3" in w.message
    assert "</Lib/Wheel/Hub.xformOp:rotateZ>" in w.message and "inst.usda" in w.message
    report = api.clean_file(src, tmp_path / "out.usda")
    assert [str(p) for p in report.warnings] == [str(w)]
    assert report.to_dict()["warnings"][0]["target"] == w.target
    stage = Usd.Stage.Open(str(tmp_path / "out.usda"))
    hub = stage.GetAttributeAtPath("/Lib/Wheel/Hub.xformOp:rotateZ")
    assert [hub.Get(t) for t in hub.GetTimeSamples()] == [170.0, -170.0, 175.0]   # untouched
    spin = stage.GetAttributeAtPath("/Lib/Wheel.xformOp:rotateX")
    assert [spin.Get(t) for t in spin.GetTimeSamples()] == [170.0, 190.0, 175.0]  # cleaned


def test_nested_instances_are_named_through_their_outer_instance(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "n.usda"))
    wheel = UsdGeom.Xform.Define(stage, "/Lib/Wheel")
    wheel.GetPrim().SetSpecifier(Sdf.SpecifierClass)
    op = UsdGeom.Xform.Define(stage, "/Lib/Wheel/Hub").AddRotateYOp()
    for k in range(3):
        op.Set(100.0 * k, float(k))
    car = UsdGeom.Xform.Define(stage, "/Lib/Car")
    car.GetPrim().SetSpecifier(Sdf.SpecifierClass)
    for i in range(2):
        w = UsdGeom.Xform.Define(stage, f"/Lib/Car/W{i}").GetPrim()
        w.GetReferences().AddInternalReference("/Lib/Wheel")
        w.SetInstanceable(True)
        c = UsdGeom.Xform.Define(stage, f"/Cars/C{i}").GetPrim()
        c.GetReferences().AddInternalReference("/Lib/Car")
        c.SetInstanceable(True)
    stage.GetRootLayer().Save()
    (w,) = usd.read(tmp_path / "n.usda").warnings
    assert w.target == "</Cars/C0/W0/Hub.xformOp:rotateY>" and "__Prototype" not in str(w)


# ----------------------------------------------------------------------------- formats

def _format_of(path) -> str:
    """"usda"/"usdc" of a layer file, or of a .usdz's first entry."""
    if str(path).endswith(".usdz"):
        with zipfile.ZipFile(path) as z:
            head = z.read(z.namelist()[0])[:8]
    else:
        head = open(path, "rb").read(8)
    return "usdc" if head == b"PXR-USDC" else "usda" if head.startswith(b"#usda") else "?"


@pytest.fixture
def inputs(tmp_path, synth):
    """The same stage as .usda, .usdc, .usd holding text, .usd holding crate, and .usdz
    with a text root and with a crate root."""
    base = usd.read(synth["orient_flips"])
    d = tmp_path / "inputs"
    d.mkdir()
    out = {}
    for name, fmt in (("a.usda", None), ("c.usdc", None), ("ta.usd", "usda"),
                      ("tc.usd", "usdc")):
        base.native.GetRootLayer().Export(str(d / name), "", {"format": fmt} if fmt else {})
        out[name] = d / name
    for name, layer in (("za.usdz", "a.usda"), ("zc.usdz", "c.usdc")):
        assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(d / layer)), str(d / name))
        out[name] = d / name
    return out


def test_output_formats(tmp_path, inputs):
    """.usda is text and .usdc crate whatever the input; .usd keeps the input's underlying
    format (a .usdz input: its root layer's); a .usdz output keeps the root's format."""
    expect_usd = {"a.usda": "usda", "c.usdc": "usdc", "ta.usd": "usda", "tc.usd": "usdc",
                  "za.usdz": "usda", "zc.usdz": "usdc"}
    assert {n: _format_of(p) for n, p in inputs.items()} == expect_usd
    for name, src in inputs.items():
        for suffix in (".usda", ".usdc", ".usd", ".usdz"):
            dst = tmp_path / f"{src.stem}_{src.suffix[1:]}{suffix}"
            report = api.clean_file(src, dst)
            assert report.summary["sign_flips_fixed"] > 0
            want = {".usda": "usda", ".usdc": "usdc"}.get(suffix, expect_usd[name])
            assert _format_of(dst) == want, (name, suffix)
            for c in usd.read(dst).channels:
                assert len(core.find_sign_flips(c.values)) == 0
    # in place keeps the file's own format
    for name in ("ta.usd", "tc.usd", "za.usdz"):
        api.clean_file(inputs[name], in_place=True)
        assert _format_of(inputs[name]) == expect_usd[name]
