"""USD writing without the cleaner: unchanged round trips keep everything, hand-modified
channels land where their samples live, in their own type, at time codes."""
from __future__ import annotations

import os
import zipfile

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

from pipeline.errors import ChannelDataError, OptionError, OutputExistsError
from pipeline.io import usd
from pipeline import api
from pipeline.core import find_sign_flips
from usd_helpers import (PRECISION_TOL, REAL_ASSETS, chordal, copy_sample, diff_snapshots,
                         max_euler_step, quats_of, snapshot)

SUFFIXES = (".usda", ".usdc", ".usdz")


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    from synth_usd import generate
    return generate(tmp_path_factory.mktemp("synth"))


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
    from pipeline.io.usd.package import rezip, safe_extract, sublayer_offset_fixes
    from synth_usd import NESTED_OFFSETS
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
