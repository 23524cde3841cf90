"""glTF files as real exporters write them (issue 10): every shared real asset and
gltfpack-compressed (EXT_meshopt_compression) versions of the CC0 ones round-trip through
``rotclean clean`` with defaults: no new validator message, three.js playback unchanged, the
file kept as authored. Plus KHR_animation_pointer, duplicate key times, resampling cost."""
from __future__ import annotations

import base64
import json
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import assert_same_rotation
from helpers.cli import json_lines, run
from helpers.gltf import play_slerp
from helpers.gltf_real import (REFUSED, SHARED_GLTF, angle_deg, compressed_blobs, copy_asset,
                               glb_json, gltfpack, playback_change, three_tracks,
                               validator_codes)

import pipeline
from pipeline.core import fix_sign_flips
from pipeline.errors import MissingDependencyError
from pipeline.io import gltf as G

ROBOT = next(p for p in SHARED_GLTF if p.name == "RobotExpressive.glb")
GREENMAN = next(p for p in SHARED_GLTF if p.name == "greenman.glb")
POINTER = next(p for p in SHARED_GLTF if p.name == "24_animation_pointer.gltf")

#: gltfpack-made meshopt files, from CC0 shared assets: name -> (source, flags, output name)
PACKED = {
    "robot-c": (ROBOT, ("-c",), "robot_c.glb"),             # ATTRIBUTES, filter NONE
    "robot-cc": (ROBOT, ("-cc",), "robot_cc.glb"),          # QUATERNION filter
    "robot-cf": (ROBOT, ("-cf",), "robot_cf.glb"),          # extensionsUsed only + fallback
    "greenman-c": (GREENMAN, ("-c",), "greenman_c.glb"),
    "greenman-cc": (GREENMAN, ("-cc",), "greenman_cc.gltf"),  # .gltf + .bin
    "greenman-cf": (GREENMAN, ("-cf",), "greenman_cf.gltf"),  # .gltf + .bin + fallback .bin
}


#: EXT_meshopt_compression specifies filter output to one unit in the last place: two
#: conformant decoders (meshoptimizer's C library in the Python package, three.js' wasm build
#: of meshoptimizer 1.1) may reconstruct a QUATERNION-filtered 16-bit component 1/32767 apart,
#: up to 2/32767 rad of rotation. A channel rotclean rewrites is stored as it decoded it, so
#: three's playback of such a channel may move by that much (and no more).
QUAT_FILTER_ULP_DEG = float(np.degrees(2 / 32767))


def _tolerance(src: Path) -> float:
    doc = glb_json(src)
    quat_filter = any(((v.get("extensions") or {}).get("EXT_meshopt_compression") or {})
                      .get("filter") == "QUATERNION" for v in doc.get("bufferViews") or [])
    return QUAT_FILTER_ULP_DEG + 1e-4 if quat_filter else 1e-4


@pytest.fixture(scope="session")
def packed(tmp_path_factory):
    root = tmp_path_factory.mktemp("gltfpack")
    return {name: gltfpack(src, root / name / out, *flags)
            for name, (src, flags, out) in PACKED.items()}


def _source(case: str, packed) -> Path:
    if case.startswith("pack:"):
        return packed[case[5:]]
    return next(p for p in SHARED_GLTF if f"{p.parent.name}/{p.name}" == case)


def _side_files(path: Path) -> dict[str, bytes]:
    """The file and its external buffers, by uri."""
    out = {path.name: path.read_bytes()}
    doc = glb_json(path)
    for b in doc.get("buffers") or []:
        uri = b.get("uri")
        if uri and not uri.startswith("data:"):
            out[uri] = (path.parent / uri).read_bytes()
    return out


CASES = [f"{p.parent.name}/{p.name}" for p in SHARED_GLTF] + [f"pack:{n}" for n in PACKED]


def test_every_shared_gltf_is_a_case():
    assert len(SHARED_GLTF) >= 19 and "gltf_blender_animation_pointer/24_animation_pointer.gltf" in CASES


@pytest.mark.parametrize("case", CASES)
def test_real_file_cleans_with_defaults(case, packed, tmp_path):
    src = _source(case, packed)
    out = tmp_path / "out" / src.name
    r = run("clean", src, "-o", out, "--json")
    if src.name in REFUSED:
        assert r.exit_code == 1
        lines = r.stderr.strip().splitlines()
        assert lines[0].startswith("rotclean: error: ") and REFUSED[src.name] in lines[0]
        assert len([ln for ln in lines if "error" in ln]) == 1 and "Traceback" not in r.stderr
        return
    assert r.exit_code == 0, r.stderr
    (rep,) = json_lines(r.stdout)
    # no validator message the input did not have
    new = validator_codes(out) - validator_codes(src)
    assert not new, f"new validator messages: {dict(new)}"
    # three.js (its own meshopt decoder) plays the fix-only output as the input
    assert playback_change(three_tracks(src), three_tracks(out)) < _tolerance(src)
    # no flips left
    after = pipeline.inspect(out)
    assert sum(c.counts()["sign_flips"] for c in after.channels) == 0
    assert len(after.channels) == rep["summary"]["channels"]
    if rep["summary"]["channels_changed"] == 0:   # written exactly as read
        assert _side_files(out) == _side_files(src)


# ----------------------------------------------------------------------------- meshopt
def _three_at_keys(path):
    """three.js values and times of every quaternion track (clip order, track order)."""
    return [(t["times"], np.array(t["values"])) for c in three_tracks(path, 0.02)
            for t in c["tracks"]]


@pytest.mark.parametrize("name", ["robot-c", "robot-cc", "robot-cf", "greenman-cf"])
def test_meshopt_channels_decode_as_three_decodes_them(name, packed):
    """rotclean (meshoptimizer) and three.js (its own wasm decoder) read the same keys."""
    src = packed[name]
    asset = pipeline.read(src)
    assert asset.channels
    theirs = _three_at_keys(src)
    ours = {}
    for ch in asset.channels:   # three has one track per (clip, node)
        ours.setdefault(ch.meta["animation"], []).append(ch)
    flat = [ch for a in sorted(ours) for ch in ours[a]]
    assert len(flat) == len(theirs)
    for ch, (t, v) in zip(flat, theirs):
        mine = play_slerp(ch.times, ch.values, np.array(t))
        # at key times the two agree to float32 (~1e-5 deg); between keys three's slerpFlat
        # (no key normalization) and the spec player differ by up to ~0.003 deg on 16-bit keys
        at_keys = np.isin(np.float32(t), np.float32(ch.times))
        assert angle_deg(mine[at_keys], v[at_keys]).max(initial=0) < _tolerance(src), ch.target
        assert angle_deg(mine, v).max() < 1e-2, ch.target


def test_meshopt_without_the_package(packed, monkeypatch):
    """Without meshoptimizer: the fallback-buffer form reads its fallback data (same keys);
    the required form is a one-line error naming the extension and the extra."""
    with_pkg = pipeline.read(packed["robot-cf"])
    monkeypatch.setitem(sys.modules, "meshoptimizer", None)    # import fails
    without = pipeline.read(packed["robot-cf"])
    for a, b in zip(with_pkg.channels, without.channels):
        np.testing.assert_array_equal(a.times, b.times)
        np.testing.assert_array_equal(a.values, b.values)
    with pytest.raises(MissingDependencyError) as e:
        pipeline.read(packed["robot-c"])
    msg = str(e.value)
    assert "EXT_meshopt_compression" in msg and "rotclean[meshopt]" in msg and "\n" not in msg
    r = run("inspect", packed["robot-cc"])
    assert r.exit_code == 1 and "rotclean[meshopt]" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 2   # the error and the summary line


def test_meshopt_write_copies_unchanged_views(packed, tmp_path):
    """Cleaning a -cc file (QUATERNION filter: flips come from the codec's sign choice):
    changed channels land in plain views, every other compressed view keeps its bytes."""
    src = packed["robot-cc"]
    before = pipeline.inspect(src)
    assert sum(c.counts()["sign_flips"] for c in before.channels) > 0
    out = tmp_path / "robot.glb"
    assert run("clean", src, "-o", out).exit_code == 0
    old, new = compressed_blobs(src), compressed_blobs(out)
    assert set(new) <= set(old)
    doc = glb_json(src)
    anim_views = {doc["accessors"][s[r]]["bufferView"] for a in doc["animations"]
                  for s in a["samplers"] for r in ("input", "output")}
    for i, v in enumerate(doc["bufferViews"]):
        ext = (v.get("extensions") or {}).get("EXT_meshopt_compression")
        if ext and i not in anim_views:   # mesh data: copied byte for byte
            assert old[[j for j, w in enumerate(doc["bufferViews"])
                        if (w.get("extensions") or {}).get("EXT_meshopt_compression")
                        ].index(i)] in new
    out_doc = glb_json(out)
    assert out_doc["extensionsRequired"] == doc["extensionsRequired"]
    assert sum(c.counts()["sign_flips"] for c in pipeline.inspect(out).channels) == 0
    change = playback_change(three_tracks(src), three_tracks(out))
    assert 1e-4 < change < QUAT_FILTER_ULP_DEG + 1e-4     # the two decoders' ULP, no more


def test_meshopt_unfiltered_channels_are_reencoded(packed, tmp_path):
    """A -c file (filter NONE): changed channels are re-encoded into compressed views (the
    file stays all-compressed), three.js decodes them to what rotclean wrote."""
    src = packed["robot-c"]
    for args, name in (((), "fix.glb"), (("--resample", "slerp", "--fps", "60"), "rs.glb")):
        out = tmp_path / name
        r = run("clean", src, "-o", out, *args)
        assert r.exit_code == 0, r.stderr
        doc = glb_json(out)
        assert all("EXT_meshopt_compression" in (v.get("extensions") or {})
                   for v in doc["bufferViews"])
        assert new_messages(src, out) == {}
        ours = [c for c in pipeline.read(out).channels]
        theirs = _three_at_keys(out)
        assert len(ours) == len(theirs)
        for ch, (t, v) in zip(ours, theirs):
            at = np.isin(np.float32(t), np.float32(ch.times))
            assert angle_deg(play_slerp(ch.times, ch.values, np.array(t))[at], v[at]).max(
                initial=0) < 1e-4, ch.target
    assert playback_change(three_tracks(src), three_tracks(tmp_path / "fix.glb")) < 1e-4
    assert (tmp_path / "fix.glb").stat().st_size < 1.1 * src.stat().st_size


def test_output_float_rewrites_every_quantized_output(packed, tmp_path):
    """--output-float: every normalized-integer rotation output becomes FLOAT, changed or
    not (greenman has no flips: nothing changes but the storage)."""
    src = packed["greenman-c"]
    assert all(ch.meta["component_type"] != G.binary.FLOAT for ch in pipeline.read(src).channels)
    out = tmp_path / "o" / "greenman.glb"
    r = run("clean", src, "-o", out, "--output-float", "--json")
    assert r.exit_code == 0, r.stderr
    assert json_lines(r.stdout)[0]["summary"]["channels_changed"] == 0
    for ch in pipeline.read(out).channels:
        assert ch.meta["component_type"] == G.binary.FLOAT and not ch.meta["normalized"]
    assert playback_change(three_tracks(src), three_tracks(out)) < 1e-4
    plain = tmp_path / "p" / "greenman.glb"          # without the flag: as authored
    assert run("clean", src, "-o", plain).exit_code == 0
    assert all(ch.meta["component_type"] != G.binary.FLOAT for ch in pipeline.read(plain).channels)


# ----------------------------------------------------------------------------- pointer
def test_animation_pointer_rotations_are_channels():
    asset = pipeline.read(POINTER)
    assert len(asset.channels) == 15
    assert len(pipeline.inspect(POINTER).channels) == 15
    doc = glb_json(POINTER)
    for ch in asset.channels:      # all /nodes/N/rotation pointers
        a, c = ch.key
        tgt = doc["animations"][a]["channels"][c]["target"]
        assert tgt["path"] == "pointer"
        pointer = tgt["extensions"]["KHR_animation_pointer"]["pointer"]
        assert pointer == f"/nodes/{ch.meta['node']}/rotation" == ch.meta["pointer"]


def _negate_key(path: Path, channel_index: int, key: int) -> None:
    """Negate one key of a float rotation channel in the (external) buffer, in place."""
    doc = glb_json(path)
    smp = doc["animations"][0]["samplers"][doc["animations"][0]["channels"][channel_index]["sampler"]]
    acc = doc["accessors"][smp["output"]]
    view = doc["bufferViews"][acc["bufferView"]]
    binf = path.parent / doc["buffers"][view["buffer"]]["uri"]
    data = bytearray(binf.read_bytes())
    stride = view.get("byteStride", 16)
    off = view.get("byteOffset", 0) + acc.get("byteOffset", 0) + key * stride
    q = struct.unpack_from("<4f", data, off)
    struct.pack_into("<4f", data, off, *(-x for x in q))
    binf.write_bytes(bytes(data))


def test_animation_pointer_flip_is_fixed_and_stays_a_pointer(tmp_path):
    src = copy_asset(POINTER, tmp_path / "in")
    _negate_key(src, 2, 10)
    before = pipeline.inspect(src)
    assert sum(c.counts()["sign_flips"] for c in before.channels) == 2   # into and out of key 10
    out = tmp_path / "out" / src.name
    r = run("clean", src, "-o", out)
    assert r.exit_code == 0, r.stderr
    assert sum(c.counts()["sign_flips"] for c in pipeline.inspect(out).channels) == 0
    doc_in, doc_out = glb_json(src), glb_json(out)
    assert doc_out["animations"][0]["channels"] == doc_in["animations"][0]["channels"]
    # buffers keep their authored names; JSON keeps its tab indentation and key order
    assert [b["uri"] for b in doc_out["buffers"]] == [b["uri"] for b in doc_in["buffers"]]
    assert (out.parent / "meshes_weights_pointer.bin").read_bytes() == \
        (src.parent / "meshes_weights_pointer.bin").read_bytes()
    text = out.read_text()
    assert text.startswith('{\n\t"asset": {\n\t  "generator": "UnityGLTF"')
    assert list(doc_out) == list(doc_in)
    assert new_messages(src, out) == {}
    assert playback_change(three_tracks(src), three_tracks(out)) < 1e-4


def new_messages(src, out) -> dict:
    return dict(validator_codes(out) - validator_codes(src))


def _tiny_gltf(path: Path, channels, *, nodes=2) -> Path:
    """A minimal .gltf with a data-URI buffer: ``channels`` = [(target, times, values,
    interpolation)], float accessors; plus a material with a KHR_texture_transform."""
    blob, views, accs, samplers, chans = bytearray(), [], [], [], []
    for target, times, values, interp in channels:
        for arr, typ in ((np.asarray(times, "<f4"), "SCALAR"),
                         (np.asarray(values, "<f4"), {1: "SCALAR", 2: "VEC2", 3: "VEC3",
                                                      4: "VEC4"}[np.asarray(values).reshape(
                                                          len(times), -1).shape[1]])):
            while len(blob) % 4:
                blob.append(0)
            views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": arr.nbytes})
            acc = {"bufferView": len(views) - 1, "componentType": 5126, "count": len(times),
                   "type": typ}
            if len(accs) % 2 == 0:
                acc.update(min=[float(arr.min())], max=[float(arr.max())])
            accs.append(acc)
            blob += arr.tobytes()
        samplers.append({"input": len(accs) - 2, "output": len(accs) - 1,
                         "interpolation": interp})
        chans.append({"sampler": len(samplers) - 1, "target": target})
    doc = {
        "asset": {"version": "2.0"},
        "extensionsUsed": ["KHR_animation_pointer", "KHR_texture_transform"],
        "scene": 0, "scenes": [{"nodes": list(range(nodes))}],
        "nodes": [{"name": f"n{i}"} for i in range(nodes)],
        "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {
            "index": 0, "extensions": {"KHR_texture_transform": {"rotation": 0.0}}}}}],
        "textures": [{"source": 0}],
        "images": [{"uri": "data:image/png;base64,iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR4nGNgYGD4DwABBAEAwS2OUAAAAABJRU5ErkJggg=="}],
        "animations": [{"samplers": samplers, "channels": chans}],
        "accessors": accs, "bufferViews": views,
        "buffers": [{"byteLength": len(blob), "uri": "data:application/octet-stream;base64,"
                     + base64.b64encode(bytes(blob)).decode()}],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=4))
    return path


def _ptr(p):
    return {"path": "pointer", "extensions": {"KHR_animation_pointer": {"pointer": p}}}


TEX = "/materials/0/pbrMetallicRoughness/baseColorTexture/extensions/KHR_texture_transform/rotation"


def test_texture_transform_rotation_is_unrolled(tmp_path):
    t = np.arange(6) / 10.0
    ang = np.array([2.6, 2.9, 3.1, -3.1, -2.9, -2.6])  # wraps at +-pi between keys 2 and 3
    ident = np.tile([0.0, 0, 0, 1], (6, 1))
    src = _tiny_gltf(tmp_path / "tex.gltf", [
        (_ptr(TEX), t, ang, "LINEAR"),
        (_ptr("/materials/0/pbrMetallicRoughness/metallicFactor"), t, np.linspace(0, 1, 6),
         "LINEAR"),                                         # another pointer: not a rotation
        (_ptr("/nodes/1/rotation"), t, ident, "LINEAR")])
    rep = pipeline.inspect(src)
    assert [c.target for c in rep.channels] == [
        f'animations[0].channels[0] (pointer "{TEX}")', 'animations[0].channels[2] (node "n1")']
    tex = rep.channels[0]
    assert (tex.representation, tex.order) == ("euler", "z")
    assert tex.counts()["euler_jumps"] == 1
    out = tmp_path / "out" / "tex.gltf"
    r = run("clean", src, "-o", out)
    assert r.exit_code == 0, r.stderr
    (ch,) = [c for c in pipeline.read(out).channels if c.representation == "euler"]
    assert np.all(np.abs(np.diff(ch.values[:, 0])) < 0.5)           # continuous
    np.testing.assert_allclose(np.cos(ch.values[:, 0]), np.cos(ang), atol=1e-6)
    np.testing.assert_allclose(np.sin(ch.values[:, 0]), np.sin(ang), atol=1e-6)
    assert glb_json(out)["animations"] == glb_json(src)["animations"]   # still pointers
    assert new_messages(src, out) == {}
    # resampling a texture rotation goes through its quaternion and back
    rs = tmp_path / "rs" / "tex.gltf"
    assert run("clean", src, "-o", rs, "--resample", "slerp", "--fps", "50").exit_code == 0
    (ch,) = [c for c in pipeline.read(rs).channels if c.representation == "euler"]
    assert ch.num_keys == 26 and np.all(np.abs(np.diff(ch.values[:, 0])) < 0.2)


# ----------------------------------------------------------------------------- duplicate times
def _dup_file(tmp_path, times):
    rng = np.random.default_rng(3)
    q = rng.normal(size=(len(times), 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q = fix_sign_flips(q)
    q[4] = -q[4]            # a flip
    return _tiny_gltf(tmp_path / "dup.gltf", [({"node": 0, "path": "rotation"}, times, q,
                                               "LINEAR")]), q


def test_duplicate_times_are_a_warning(tmp_path):
    times = np.array([0.0, 0.5, 1.0, 1.0, 1.5, 2.0, 2.0, 2.5])
    src, q = _dup_file(tmp_path, times)
    r = run("inspect", src)
    assert r.exit_code == 0
    assert "duplicate_times 2 @ 1s, 2s" in r.stdout
    assert "sign_flips 2" in r.stdout
    assert "1 file, 1 channel, 4 problems" in r.stderr        # every problem listed counts
    assert run("check", src).exit_code == 1                    # the flips
    out = tmp_path / "out" / "dup.gltf"
    assert run("clean", src, "-o", out).exit_code == 0
    assert run("check", out).exit_code == 0
    s = run("check", "--strict", out)
    assert s.exit_code == 1 and "duplicate_times" in s.stdout
    # times written exactly as read
    a, b = pipeline.read(src).channels[0], pipeline.read(out).channels[0]
    np.testing.assert_array_equal(a.times, b.times)
    assert b.meta["input_accessor"] == a.meta["input_accessor"]
    # a resample keeps the jump: the grid sample at a pair's time takes the later value
    rs = tmp_path / "rs" / "dup.gltf"
    r = run("clean", src, "-o", rs, "--resample", "slerp", "--fps", "10", "--json")
    assert r.exit_code == 0, r.stderr
    ch = pipeline.read(rs).channels[0]
    for i in (3, 6):   # the later key of each pair
        k = int(np.flatnonzero(np.isclose(ch.times, times[i]))[0])
        assert_same_rotation(ch.values[k], q[i], atol=1e-6)
    # nothing refuses the file any more: dry runs, --no-fix-flips and plot work
    assert run("clean", src, "--dry-run", "--no-fix-flips").exit_code == 0
    png = tmp_path / "dup.png"
    assert run("plot", src, "-o", png, "--resample", "slerp", "--fps", "10").exit_code == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    # decreasing times stay an error
    bad = times.copy()
    bad[3] = 0.9
    src2, _ = _dup_file(tmp_path / "bad", bad)
    r = run("inspect", src2)
    assert "non_increasing_times" in r.stdout
    assert run("clean", src2, "-o", tmp_path / "bad" / "o.gltf").exit_code == 1


def test_three_equal_times_stay_an_error(tmp_path):
    src, _ = _dup_file(tmp_path, np.array([0.0, 0.5, 1.0, 1.0, 1.0, 1.5, 2.0, 2.5]))
    r = run("clean", src, "-o", tmp_path / "o.gltf")
    assert r.exit_code == 1 and "not strictly increasing" in r.stderr


# ----------------------------------------------------------------------------- resample cost
def test_resample_error_reported_and_checked_independently(tmp_path):
    out = tmp_path / "robot.glb"
    r = run("clean", ROBOT, "-o", out, "--resample", "slerp", "--fps", "30", "--json")
    assert r.exit_code == 0, r.stderr
    (rep,) = json_lines(r.stdout)
    errs = {c["target"]: c["resample_error_deg"] for c in rep["channels"]}
    assert all(e is not None and e >= 0 for e in errs.values())
    # independent: a spec slerp player at every input key time and output midpoint
    src, dst = pipeline.read(ROBOT), pipeline.read(out)
    for a, b in list(zip(src.channels, dst.channels))[::7]:
        t = np.sort(np.concatenate([a.times, 0.5 * (b.times[1:] + b.times[:-1])]))
        mine = angle_deg(play_slerp(a.times, a.values, t), play_slerp(b.times, b.values, t)).max()
        assert abs(mine - errs[a.target]) < 0.01 + 0.01 * mine, a.target
    worst = max(errs.values())
    assert worst > 1.0        # RobotExpressive's sparse keys: the grid misses them
    warned = {p["target"] for c in rep["channels"] for p in c["problems"]
              if p["code"] == "resample_error"}
    assert warned == {t for t, e in errs.items() if e > 1.0}
    # the per-file line names the worst channel
    r = run("clean", ROBOT, "-o", tmp_path / "r2.glb", "--resample", "slerp")
    assert f"playback moved by up to {worst:.3g} deg" in r.stdout
    # a looser limit: no warning
    r = run("clean", ROBOT, "-o", tmp_path / "r3.glb", "--resample", "slerp",
            "--max-resample-error", f"{worst + 1}deg", "--json")
    assert not [p for c in json_lines(r.stdout)[0]["channels"] for p in c["problems"]
                if p["code"] == "resample_error"]
    assert run("clean", ROBOT, "--dry-run", "--max-resample-error", "x").exit_code == 2


def test_undersampled_grid_is_named(tmp_path):
    t = np.array([0.0, 1.0])
    half = np.sqrt(0.5)
    q = np.array([[0, 0, 0, 1.0], [0, 0, half, half]])      # 90 deg in 1 s: fine at 30 fps
    ang = np.radians(170) / 2                               # 170 deg in 1 s
    fast = np.array([[0, 0, 0, 1.0], [0, 0, np.sin(ang), np.cos(ang)]])
    src = _tiny_gltf(tmp_path / "spin.gltf", [({"node": 0, "path": "rotation"}, t, q, "LINEAR"),
                                               ({"node": 1, "path": "rotation"}, t, fast,
                                                "LINEAR")])
    r = run("clean", src, "-o", tmp_path / "o.gltf", "--resample", "slerp", "--fps", "1.5",
            "--json")
    assert r.exit_code == 0, r.stderr
    chans = json_lines(r.stdout)[0]["channels"]
    under = [(c["target"], p["first_times"]) for c in chans for p in c["problems"]
             if p["code"] == "undersampled"]
    assert under == [('animations[0].channels[1] (node "n1")', [pytest.approx(2 / 3)])]


# ----------------------------------------------------------------------------- as authored
def test_buffer_uri_renamed_only_on_collision(tmp_path):
    """Output next to the input: the authored buffer names are the input's own files, so
    the output's buffers are named after it (the input is left as it was)."""
    src = copy_asset(POINTER, tmp_path)
    _negate_key(src, 2, 10)
    before = {p.name: p.read_bytes() for p in src.parent.iterdir()}
    out = src.parent / "cleaned.gltf"
    assert run("clean", src, "-o", out).exit_code == 0
    assert [b["uri"] for b in glb_json(out)["buffers"]] == ["cleaned_0.bin", "cleaned_1.bin"]
    assert {p.name: p.read_bytes() for p in src.parent.iterdir() if p.name in before} == before
    assert new_messages(src, out) == {}
    assert sum(c.counts()["sign_flips"] for c in pipeline.inspect(out).channels) == 0


def test_batch_outputs_share_an_unchanged_buffer_file(tmp_path):
    """Two .gltf files of one folder referencing one .bin: both outputs keep the name and
    share the file (same bytes); a second output whose buffer would differ fails."""
    cube = next(p for p in SHARED_GLTF if p.name == "03_all_animations.gltf")
    src = copy_asset(cube, tmp_path / "in")
    twin = src.with_name("twin.gltf")
    twin.write_bytes(src.read_bytes())
    r = run("clean", src.parent, "-o", tmp_path / "out", "--no-fix-flips", "-j", "1")
    assert r.exit_code == 0, r.stderr
    out_dir = tmp_path / "out"
    assert sorted(p.name for p in out_dir.iterdir()) == sorted(
        ["03_all_animations.gltf", "twin.gltf", "03_all_animations.bin"])
    assert (out_dir / "twin.gltf").read_bytes() == src.read_bytes()
    # with the defaults both outputs are cleaned alike, so they still share one buffer
    r = run("clean", src.parent, "-o", tmp_path / "out2", "-j", "1")
    assert r.exit_code == 0, r.stderr
    assert len(list((tmp_path / "out2").glob("*.bin"))) == 1


@pytest.mark.parametrize("case", ["robot-c", "robot-cc", "greenman-cf", "pointer"])
def test_streaming_clean_equals_read_clean_write(case, packed, tmp_path):
    """``rotclean clean`` (the streaming path) writes what read + clean + write writes, for
    meshopt files and pointer channels too."""
    if case == "pointer":
        src = copy_asset(POINTER, tmp_path / "in")
        _negate_key(src, 2, 10)
    else:
        src = packed[case]
    a_out = tmp_path / "stream" / src.name
    b_out = tmp_path / "api" / src.name
    b_out.parent.mkdir()
    for opts in ((), ("--resample", "bezier", "--fps", "24")):
        assert run("clean", src, "-o", a_out, "--overwrite", *opts).exit_code == 0
        asset = pipeline.read(src)
        kw = {"resample": "bezier", "fps": 24} if opts else {}
        pipeline.clean(asset, **kw)
        pipeline.write(asset, b_out, overwrite=True)
        assert _side_files(a_out) == _side_files(b_out)


def _broken_meshopt(src: Path, dst: Path, how: str) -> tuple[Path, int]:
    """A copy of a meshopt GLB whose first rotation output view is broken: ``garbage``
    (encoded bytes overwritten), ``short`` (encoded range beyond the buffer) or ``mode``."""
    from helpers.faults import glb_join, glb_split
    doc, blob = glb_split(src.read_bytes())
    anim = doc["animations"][0]
    rot = next(c for c in anim["channels"] if c["target"]["path"] == "rotation")
    v = doc["accessors"][anim["samplers"][rot["sampler"]]["output"]]["bufferView"]
    ext = doc["bufferViews"][v]["extensions"]["EXT_meshopt_compression"]
    blob = bytearray(blob)
    if how == "garbage":
        off = ext.get("byteOffset", 0)
        blob[off:off + ext["byteLength"]] = b"\xff" * ext["byteLength"]
    elif how == "short":
        ext["byteLength"] = len(blob) + 64
    else:
        ext["mode"] = "TRIANGLES"
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(glb_join(doc, bytes(blob)))
    return dst, v


@pytest.mark.parametrize("how, words", [
    ("garbage", ["cannot decode"]), ("short", ["exceed buffer"]),
    ("mode", ["TRIANGLES", "ATTRIBUTES views only"])])
def test_broken_meshopt_data_is_a_one_line_error(how, words, packed, tmp_path):
    src, v = _broken_meshopt(packed["robot-c"], tmp_path / f"{how}.glb", how)
    for cmd in (("inspect", src), ("clean", src, "-o", tmp_path / "o.glb")):
        r = run(*cmd)
        assert r.exit_code == 1
        (line,) = [ln for ln in r.stderr.splitlines() if ln.startswith("rotclean: error:")]
        assert f"bufferViews[{v}]" in line and all(w in line for w in words), line
        assert "Traceback" not in r.stderr
    assert not (tmp_path / "o.glb").exists()


@pytest.mark.parametrize("indent, seps, newline", [
    (None, (",", ":"), "\n"), (None, (",", ": "), "\n"), (2, (",", ": "), "\n"),
    (4, (",", " : "), "\n"), ("\t", (",", ": "), "\n"), (2, (",", ": "), "\r\n")])
def test_json_layout_is_detected_and_reproduced(indent, seps, newline):
    from pipeline.io.gltf import jsonstyle
    doc = json.loads(POINTER.read_text())
    text = json.dumps(doc, indent=indent, separators=seps, ensure_ascii=False)
    if indent is not None:
        text = text.replace("\n", newline) + newline
    assert jsonstyle.dumps(doc, jsonstyle.detect(text.encode())) == text


def test_changed_json_keeps_the_authors_layout(tmp_path):
    """The Blender exporter's 4-space `" : "` layout and the UnityGLTF tab layout survive a
    clean that changes the JSON (resampling rewrites accessors)."""
    for name in ("03_animated_cube.gltf", "24_animation_pointer.gltf"):
        src = next(p for p in SHARED_GLTF if p.name == name)
        out = tmp_path / name
        assert run("clean", src, "-o", out, "--resample", "slerp").exit_code == 0
        a, b = src.read_text().splitlines(), out.read_text().splitlines()
        assert a[:3] == b[:3]
        lead = lambda lines: {ln[:len(ln) - len(ln.lstrip())] for ln in lines}  # noqa: E731
        assert lead(b) <= lead(a)           # no indentation the author did not use
        assert list(glb_json(out)) == list(glb_json(src))


def test_buffer_in_a_subfolder_keeps_its_path(tmp_path):
    cube = next(p for p in SHARED_GLTF if p.name == "03_animated_cube.gltf")
    src = copy_asset(cube, tmp_path / "in")
    doc = json.loads(src.read_text())
    (src.parent / "data").mkdir()
    (src.parent / "03_animated_cube.bin").rename(src.parent / "data" / "cube data.bin")
    doc["buffers"][0]["uri"] = "data/cube%20data.bin"
    src.write_text(json.dumps(doc, indent=4))
    out = tmp_path / "out" / "cube.gltf"
    r = run("clean", src, "-o", out, "--resample", "slerp")
    assert r.exit_code == 0, r.stderr
    assert glb_json(out)["buffers"][0]["uri"] == "data/cube%20data.bin"
    assert (out.parent / "data" / "cube data.bin").is_file()
    assert new_messages(src, out) == {}
