"""glTF reading and writing without the cleaner: decoding, round trip, hand-made edits, errors."""
from __future__ import annotations

import base64
import json
import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st, HealthCheck

from helpers import assert_same_rotation
from helpers.gltf import (REAL, assert_valid, copy_sample, load_doc, make_synth, untouched,
                          accessor_values, non_animation_accessors, mesh_arrays, synth_gltf)
from pipeline.errors import (FormatError, RotcleanIOError, UnsafePathError, UnsupportedError,
                             OutputExistsError)
from pipeline.io import gltf
from pipeline.io.gltf import binary as gb
from pipeline.model import CUBICSPLINE, LINEAR, STEP

# folder -> [(interpolation, keys)] of its rotation channels (from the assets' README)
EXPECTED = {
    "BoxAnimated": [(LINEAR, 2)],
    "RiggedSimple": [(LINEAR, 3)] * 2,
    "SimpleSkin": [(LINEAR, 12)],
    "blender_03_animated_cube": [(LINEAR, 3)],
    "blender_03_skinned_cylinder": [(LINEAR, 49)] * 4,
    "blender_06_parent-inverse-anim": [(LINEAR, 10), (CUBICSPLINE, 2), (LINEAR, 10)],
    "opensim_double_pendulum": [(LINEAR, 104)] * 2,
}


def negative_dots(ch) -> int:
    return int(np.sum(np.sum(ch.values[1:] * ch.values[:-1], axis=1) < 0))


@pytest.mark.parametrize("name", sorted(REAL))
def test_read_real_assets(name, tmp_path):
    a = gltf.read(copy_sample(name, tmp_path))
    assert [(c.interpolation, c.num_keys) for c in a.channels] == EXPECTED[name]
    for c in a.channels:
        assert c.target.startswith("animations[") and "(node " in c.target
        assert np.all(np.diff(c.times) > 0)
        assert np.allclose(np.linalg.norm(c.values, axis=1), 1, atol=1e-3)
        if c.interpolation == CUBICSPLINE:
            assert c.in_tangents.shape == c.values.shape == c.out_tangents.shape


def test_known_flips_and_signs(tmp_path):
    box = gltf.read(copy_sample("BoxAnimated", tmp_path)).channels[0]
    assert abs(float(np.dot(box.values[0], box.values[1]))) < 1e-6  # the ~180 degree step
    cube = gltf.read(copy_sample("blender_03_animated_cube", tmp_path)).channels[0]
    assert negative_dots(cube) == 1
    rigged = gltf.read(copy_sample("RiggedSimple", tmp_path)).channels
    assert all(np.all(c.values[:, 3] < 0) for c in rigged)


def test_legacy_id_target_is_a_clear_error(tmp_path):
    src = copy_sample("AnimatedTriangle", tmp_path)
    with pytest.raises(FormatError) as e:
        gltf.read(src)
    msg = str(e.value)
    assert str(src) in msg and "animations[0].channels[0]" in msg and '"id"' in msg
    assert "\n" not in msg


@pytest.mark.parametrize("name", sorted(REAL))
def test_round_trip_unchanged(name, tmp_path):
    src = copy_sample(name, tmp_path)
    a = gltf.read(src)
    out = tmp_path / "out" / src.name
    out.parent.mkdir()
    gltf.write(a, out)
    b = gltf.read(out)
    assert len(a.channels) == len(b.channels)
    for x, y in zip(a.channels, b.channels):
        assert x.target == y.target and x.interpolation == y.interpolation
        np.testing.assert_array_equal(x.times, y.times)
        np.testing.assert_array_equal(x.values, y.values)
    da, db = load_doc(src), load_doc(out)
    for buf in da.get("buffers", []) + db.get("buffers", []):
        if not buf.get("uri", "data:").startswith("data:"):
            buf.pop("uri")  # external .bin is named after the output
    assert da == db
    for i, buf in enumerate(a.buffers):
        assert bytes(buf) == bytes(b.buffers[i])
    assert_valid(out)


@pytest.mark.parametrize("name", sorted(synth_gltf.SAMPLES))
def test_round_trip_synthetic(name, tmp_path):
    src = make_synth(name, tmp_path)
    assert_valid(src)
    a = gltf.read(src)
    out = tmp_path / ("out" + src.suffix)
    gltf.write(a, out)
    b = gltf.read(out)
    for x, y in zip(a.channels, b.channels, strict=True):
        np.testing.assert_array_equal(x.values, y.values)
        np.testing.assert_array_equal(x.times, y.times)
    assert untouched(load_doc(src)) == untouched(load_doc(out))
    assert_valid(out)


def _negate(ch, idx):
    v = np.array(ch.values)
    v[idx] *= -1
    kw = {"values": v}
    if ch.interpolation == CUBICSPLINE:
        i, o = np.array(ch.in_tangents), np.array(ch.out_tangents)
        i[idx] *= -1
        o[idx] *= -1
        kw.update(in_tangents=i, out_tangents=o)
    return ch.replace(**kw)


@pytest.mark.parametrize("name", ["mocap_chain", "quantized", "sparse", "cubic", "shared"])
def test_edited_channels_written_back(name, tmp_path, rng):
    """Negate some keys of every channel by hand: the written file holds exactly those values
    (negation is exact in every storage type), in the original component type, and nothing
    else changed."""
    src = make_synth(name, tmp_path)
    a = gltf.read(src)
    expect = []
    for i, ch in enumerate(a.channels):
        idx = rng.choice(ch.num_keys, size=max(1, ch.num_keys // 7), replace=False)
        if ch.meta["component_type"] in (gb.UNSIGNED_BYTE, gb.UNSIGNED_SHORT):
            idx = []  # cannot hold negative components: leave those channels as read
        else:
            a.channels[i] = _negate(ch, idx)
        expect.append(a.channels[i])
    out = tmp_path / ("out" + src.suffix)
    gltf.write(a, out)
    b = gltf.read(out)
    doc = load_doc(out)
    for e, got in zip(expect, b.channels, strict=True):
        np.testing.assert_array_equal(got.values, e.values)
        np.testing.assert_array_equal(got.times, e.times)
        assert got.meta["component_type"] == e.meta["component_type"]
        acc = doc["accessors"][got.meta["output_accessor"]]
        assert "sparse" not in acc or got is None
    assert untouched(load_doc(src)) == untouched(doc)
    assert non_animation_accessors(src).keys() == non_animation_accessors(out).keys()
    for k, v in non_animation_accessors(src).items():
        np.testing.assert_array_equal(v, non_animation_accessors(out)[k])
    for (n1, v1, f1), (n2, v2, f2) in zip(mesh_arrays(src), mesh_arrays(out), strict=True):
        assert n1 == n2
        np.testing.assert_array_equal(v1, v2)
        np.testing.assert_array_equal(f1, f2)
    for view in doc["bufferViews"]:
        assert view.get("byteOffset", 0) % 4 == 0
    for i in {ch.meta["output_accessor"] for ch in b.channels}:
        assert "byteStride" not in doc["bufferViews"][doc["accessors"][i]["bufferView"]]
    assert_valid(out)


def test_old_animation_data_is_dropped(tmp_path):
    """Rewriting every rotation output must not grow the buffer by the old outputs."""
    src = make_synth("mocap_chain", tmp_path)
    a = gltf.read(src)
    a.channels = [_negate(c, [0]) for c in a.channels]
    out = tmp_path / "out.glb"
    gltf.write(a, out)
    before = load_doc(src)["buffers"][0]["byteLength"]
    after = load_doc(out)["buffers"][0]["byteLength"]
    assert after <= before + 16 * len(a.channels)
    assert len(load_doc(out)["bufferViews"]) == len(load_doc(src)["bufferViews"])


def test_layouts_are_kept(tmp_path):
    glb = make_synth("cubic", tmp_path)              # .glb
    bin_ = make_synth("shared", tmp_path)            # .gltf + .bin
    uri = make_synth("sparse", tmp_path)             # data URI
    for src in (glb, bin_, uri):
        a = gltf.read(src)
        a.channels[0] = _negate(a.channels[0], [1])
        out = tmp_path / "o" / src.name
        out.parent.mkdir(exist_ok=True)
        gltf.write(a, out, overwrite=True)
        doc = load_doc(out)
        uri0 = doc["buffers"][0].get("uri")
        if src.suffix == ".glb":
            assert out.read_bytes()[:4] == b"glTF" and uri0 is None
        elif src is bin_:
            assert uri0 == out.stem + ".bin" and (out.parent / uri0).is_file()
        else:
            assert uri0.startswith("data:application/octet-stream;base64,")
        assert_valid(out)


def test_write_in_place_keeps_bin_name(tmp_path):
    src = copy_sample("blender_03_animated_cube", tmp_path)
    a = gltf.read(src)
    a.channels[0] = _negate(a.channels[0], [2])
    gltf.write(a, src, overwrite=True)
    assert load_doc(src)["buffers"][0]["uri"] == "03_animated_cube.bin"
    np.testing.assert_array_equal(gltf.read(src).channels[0].values, a.channels[0].values)
    assert not [p for p in src.parent.iterdir() if ".rotclean-tmp-" in p.name]
    assert_valid(src)


def test_output_exists(tmp_path):
    src = copy_sample("SimpleSkin", tmp_path)
    with pytest.raises(OutputExistsError):
        gltf.write(gltf.read(src), src)


def test_shared_output_split_when_users_differ(tmp_path):
    """shared.gltf: one output accessor used by three samplers; changing only one channel
    gives it its own accessor and leaves the others' data alone."""
    src = make_synth("shared", tmp_path)
    a = gltf.read(src)
    assert len({c.meta["output_accessor"] for c in a.channels}) == 1
    a.channels[2] = _negate(a.channels[2], [3])   # the sampler with the second input
    out = tmp_path / "out.gltf"
    gltf.write(a, out)
    b = gltf.read(out)
    assert b.channels[2].meta["output_accessor"] != b.channels[0].meta["output_accessor"]
    np.testing.assert_array_equal(b.channels[2].values, a.channels[2].values)
    for k in (0, 1, 3):
        np.testing.assert_array_equal(b.channels[k].values, a.original[(0, k)].values)
    assert_valid(out)


def test_shared_sampler_split_when_channels_differ(tmp_path):
    src = make_synth("shared", tmp_path)
    a = gltf.read(src)
    assert a.channels[1].meta["sampler"] == a.channels[3].meta["sampler"]
    a.channels[3] = _negate(a.channels[3], [5])
    out = tmp_path / "out.gltf"
    gltf.write(a, out)
    b = gltf.read(out)
    assert b.channels[1].meta["sampler"] != b.channels[3].meta["sampler"]
    np.testing.assert_array_equal(b.channels[1].values, a.channels[1].values)
    np.testing.assert_array_equal(b.channels[3].values, a.channels[3].values)
    assert_valid(out)


def test_shared_change_applied_once(tmp_path):
    """The same change for every user of a shared accessor rewrites it in place (one copy)."""
    src = make_synth("shared", tmp_path)
    a = gltf.read(src)
    a.channels = [_negate(c, [4, 5]) for c in a.channels]
    out = tmp_path / "out.gltf"
    gltf.write(a, out)
    b = gltf.read(out)
    assert len({c.meta["output_accessor"] for c in b.channels}) == 1
    assert len(load_doc(out)["accessors"]) == len(load_doc(src)["accessors"])
    assert_valid(out)


def test_new_times_get_own_input_with_min_max(tmp_path):
    """Resampling one channel (by hand here): its input accessor is new (the old one is shared
    with a translation), has min/max, and the sampler is LINEAR."""
    src = make_synth("mocap_chain", tmp_path)
    a = gltf.read(src)
    ch = a.channels[0]
    t = np.linspace(ch.times[0], ch.times[-1], 50)
    a.channels[0] = ch.replace(times=t, values=np.tile([0.0, 0.0, 0.0, 1.0], (50, 1)))
    out = tmp_path / "out.glb"
    gltf.write(a, out)
    doc = load_doc(out)
    b = gltf.read(out)
    ia = b.channels[0].meta["input_accessor"]
    assert ia != b.channels[1].meta["input_accessor"]
    acc = doc["accessors"][ia]
    assert acc["count"] == 50 and acc["min"] == [float(np.float32(t[0]))]
    assert acc["max"] == [float(np.float32(t[-1]))]
    np.testing.assert_allclose(b.channels[0].times, t, rtol=1e-7)
    translation = [c for c in doc["animations"][0]["channels"] if c["target"]["path"] == "translation"]
    assert doc["animations"][0]["samplers"][translation[0]["sampler"]]["input"] == \
        b.channels[1].meta["input_accessor"]
    assert_valid(out)


def test_cubic_written_as_linear_after_resample_by_hand(tmp_path):
    src = make_synth("cubic", tmp_path)
    a = gltf.read(src)
    ch = a.channels[0]
    a.channels[0] = ch.replace(interpolation=LINEAR, in_tangents=None, out_tangents=None)
    out = tmp_path / "out.glb"
    gltf.write(a, out)
    b = gltf.read(out)
    assert b.channels[0].interpolation == LINEAR and b.channels[0].num_keys == ch.num_keys
    np.testing.assert_array_equal(b.channels[0].values, ch.values)
    assert b.channels[1].interpolation == CUBICSPLINE and b.channels[2].interpolation == STEP
    assert_valid(out)


def test_output_float_option(tmp_path):
    from pipeline.options import CleanOptions
    src = make_synth("quantized", tmp_path)
    a = gltf.read(src)
    a.channels[0] = _negate(a.channels[0], [1])
    out = tmp_path / "out.gltf"
    gltf.write(a, out, options=CleanOptions(output_float=True))
    b = gltf.read(out)
    # every quantized rotation output becomes float, the unchanged channels too (issue 10)
    assert [c.meta["component_type"] for c in b.channels] == [gb.FLOAT] * len(b.channels)
    for x, y in zip(a.channels, b.channels):
        np.testing.assert_allclose(y.values, x.values, atol=1e-7)
    assert gltf.read(src).channels[1].meta[
        "component_type"] == gb.BYTE
    assert_valid(out)


def test_from_gltf_and_apply_update_pygltflib_in_memory(tmp_path):
    import pygltflib
    for src in (make_synth("cubic", tmp_path), make_synth("sparse", tmp_path)):
        g = pygltflib.GLTF2().load(str(src))
        a = gltf.from_gltf(g)
        a.channels[0] = _negate(a.channels[0], [1, 2])
        gltf.apply(a)
        out = tmp_path / ("mem" + src.suffix)
        g.save(str(out))
        b = gltf.read(out)
        np.testing.assert_array_equal(b.channels[0].values, a.channels[0].values)
        np.testing.assert_array_equal(b.channels[1].values, a.channels[1].values)
        assert_valid(out)


def test_pygltflib_reads_what_we_write(tmp_path):
    """A second reader (pygltflib + independent decoding) sees the written rotations."""
    src = make_synth("quantized", tmp_path)
    a = gltf.read(src)
    a.channels[1] = _negate(a.channels[1], [0, 3])
    out = tmp_path / "out.gltf"
    gltf.write(a, out)
    b = gltf.read(out)
    for ch in b.channels:
        np.testing.assert_array_equal(accessor_values(out, ch.meta["output_accessor"]), ch.values)


# ----------------------------------------------------------------------------- properties
quats = st.integers(2, 60).flatmap(lambda n: st.tuples(
    st.just(n), st.integers(0, 2**32 - 1), st.sampled_from([gb.FLOAT, gb.SHORT, gb.BYTE]),
    st.sampled_from([".glb", ".gltf"])))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(quats)
def test_property_round_trip_within_storage_precision(tmp_path, spec):
    n, seed, ctype, suffix = spec
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    b = synth_gltf.Builder("prop")
    node = b.node("n")
    t = np.cumsum(rng.uniform(0.01, 1, n)).astype("<f4")
    tin = b.accessor(t, minmax=True)
    out = b.accessor(synth_gltf.quantize(q, ctype), ctype, normalized=ctype != gb.FLOAT)
    b.animation("a", [{"input": tin, "output": out}],
                [{"sampler": 0, "target": {"node": node, "path": "rotation"}}])
    src = synth_gltf.save(*b.finish(), tmp_path / f"p{seed}{suffix}")
    a = gltf.read(src)
    ch = a.channels[0]
    prec = ch.meta["precision"]
    assert np.max(np.abs(ch.values - q)) <= prec + 1e-12
    flip = rng.random(n) < 0.3
    a.channels[0] = ch.replace(values=np.where(flip[:, None], -ch.values, ch.values))
    dst = tmp_path / f"w{seed}{suffix}"
    gltf.write(a, dst, overwrite=True)
    got = gltf.read(dst).channels[0]
    np.testing.assert_array_equal(got.values, a.channels[0].values)
    assert_same_rotation(got.values, q, atol=4 * prec)


# ----------------------------------------------------------------------------- bad input
def _gltf_with_buffer_uri(tmp_path, uri):
    doc = {"asset": {"version": "2.0"}, "buffers": [{"uri": uri, "byteLength": 4}]}
    p = tmp_path / "sub" / "x.gltf"
    p.parent.mkdir(exist_ok=True)
    p.write_text(json.dumps(doc))
    return p


@pytest.mark.parametrize("uri", ["../secret.bin", "sub/../../secret.bin", "/etc/passwd",
                                 "%2E%2E/secret.bin", "file:///etc/passwd", "C:/x.bin"])
def test_unsafe_buffer_uri_refused(tmp_path, uri):
    (tmp_path / "secret.bin").write_bytes(b"1234")
    p = _gltf_with_buffer_uri(tmp_path, uri)
    with pytest.raises(UnsafePathError) as e:
        gltf.read(p)
    assert str(p) in str(e.value) and "buffers[0]" in str(e.value)


def _mutate(tmp_path, fn, name="cubic"):
    src = make_synth(name, tmp_path)
    if src.suffix == ".glb":
        data = bytearray(src.read_bytes())
        fn(data)
        src.write_bytes(bytes(data))
    else:
        doc = json.loads(src.read_text())
        fn(doc)
        src.write_text(json.dumps(doc))
    return src


def _set_json(data: bytearray, edit):
    jlen = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(bytes(data[20:20 + jlen]))
    edit(doc)
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    rest = data[20 + jlen:]
    data[:] = struct.pack("<4sII", b"glTF", 2, 20 + len(js) + len(rest)) + \
        struct.pack("<II", len(js), 0x4E4F534A) + js + rest


BAD = [
    ("bad magic", lambda d: d.__setitem__(slice(0, 4), b"gLTF"), FormatError, "magic"),
    ("truncated", lambda d: d.__delitem__(slice(len(d) - 100, len(d))), FormatError, "truncated"),
    ("version 1", lambda d: d.__setitem__(slice(4, 8), struct.pack("<I", 1)), UnsupportedError,
     "version"),
    ("bad json", lambda d: d.__setitem__(slice(20, 21), b"#"), FormatError, "invalid JSON"),
    ("accessor out of range", lambda d: _set_json(d, lambda j: j["animations"][0]["samplers"][0]
                                                  .__setitem__("output", 999)),
     FormatError, "accessor index 999"),
    ("count mismatch", lambda d: _set_json(d, lambda j: j["accessors"][
        j["animations"][0]["samplers"][0]["output"]].__setitem__("count", 5)),
     FormatError, "need"),
    ("view beyond buffer", lambda d: _set_json(d, lambda j: j["bufferViews"][-1]
                                               .__setitem__("byteLength", 10**9)),
     FormatError, "exceed"),
    ("unknown interpolation", lambda d: _set_json(d, lambda j: j["animations"][0]["samplers"][0]
                                                  .__setitem__("interpolation", "SMOOTH")),
     FormatError, "interpolation"),
    ("buffer too short", lambda d: _set_json(d, lambda j: j["buffers"][0]
                                             .__setitem__("byteLength", 10**8)),
     FormatError, "byteLength"),
    ("gltf 1.0", lambda d: _set_json(d, lambda j: j["asset"].__setitem__("version", "1.0")),
     UnsupportedError, "version"),
]


@pytest.mark.parametrize("label,edit,exc,words", BAD, ids=[b[0] for b in BAD])
def test_bad_input_is_a_one_line_error(tmp_path, label, edit, exc, words):
    src = _mutate(tmp_path, edit)
    with pytest.raises(exc) as e:
        gltf.read(src)
    msg = str(e.value)
    assert type(e.value) is exc, f"{type(e.value).__name__} is a subclass of {exc.__name__}"
    assert str(src) in msg and words in msg and "\n" not in msg


def test_missing_bin_and_missing_file(tmp_path):
    src = make_synth("shared", tmp_path)
    src.with_suffix(".bin").unlink()
    with pytest.raises(RotcleanIOError, match="not found"):
        gltf.read(src)
    with pytest.raises(RotcleanIOError):
        gltf.read(tmp_path / "nope.glb")


def test_bad_data_uri_and_output_type(tmp_path):
    src = _mutate(tmp_path, lambda j: j["buffers"][0].__setitem__("uri", "data:foo,abc"),
                  name="sparse")
    with pytest.raises(FormatError, match="base64"):
        gltf.read(src)
    src = _mutate(tmp_path / "b", lambda j: j["accessors"][
        j["animations"][0]["samplers"][1]["output"]].pop("normalized"), name="quantized")
    with pytest.raises(FormatError, match="normalized"):
        gltf.read(src)


def test_empty_or_textless_data_uri_round_trip(tmp_path):
    src = make_synth("sparse", tmp_path)
    doc = json.loads(src.read_text())
    assert base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1])
    a = gltf.read(src)
    data = gltf.to_bytes(a, ".glb")
    assert data[:4] == b"glTF"
    out = tmp_path / "again.glb"
    out.write_bytes(data)
    b = gltf.read(out)
    assert [c.target for c in b.channels] == [c.target for c in a.channels]
    for x, y in zip(a.channels, b.channels, strict=True):
        np.testing.assert_array_equal(x.times, y.times)
        np.testing.assert_array_equal(x.values, y.values)
    assert untouched(load_doc(src)) == untouched(load_doc(out))


def test_native_is_a_pygltflib_view_built_on_demand(tmp_path):
    import pygltflib
    a = gltf.read(make_synth("cubic", tmp_path))
    assert isinstance(a.native, pygltflib.GLTF2) and a.native is a.native
    assert len(a.native.animations[0].channels) == 3
    a.channels[0] = _negate(a.channels[0], [0])
    gltf.apply(a)
    assert a.native.accessors[a.native.animations[0].samplers[0].output].count == 3 * 40
    assert len(a.native.binary_blob()) == a.native.buffers[0].byteLength
