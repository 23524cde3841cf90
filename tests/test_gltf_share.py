"""Reduced glTF output stores equal accessors once (issue 12's bytes): samplers of re-timed
channels share input/output accessors with equal contents, nothing orphaned is left, the
playback is the one of the unshared output, and a fix-only clean is not affected."""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

import pipeline
from helpers import SHARED_ASSETS
from helpers.gltf import (assert_valid, load_doc, make_synth, mesh_arrays, synth_gltf,
                          untouched)
from helpers.gltf_real import playback_change, three_tracks, validator_codes
from pipeline.io.gltf import binary as gb
from pipeline.io.gltf import plan as gplan
from pipeline.io.gltf.reader import open_gltf

RAYLIB = SHARED_ASSETS / "gltf_raylib_robot" / "robot.glb"


def _accessor_bytes(path) -> tuple[dict, list[bytes]]:
    """The document and each accessor's bytes (tightly packed, as stored)."""
    doc, buffers, _, _ = open_gltf(Path(path), mapped=False)
    out = []
    for i in range(len(doc["accessors"])):
        raw, _ = gb.read_accessor(doc, buffers, i, path, "test")
        out.append(np.ascontiguousarray(raw).tobytes())
    return doc, out


def _identity(doc, data, i) -> tuple:
    acc = {k: v for k, v in doc["accessors"][i].items() if k not in ("bufferView", "byteOffset")}
    return (repr(sorted(acc.items())), hashlib.sha256(data[i]).hexdigest())


def _rotation_accessors(doc) -> set[int]:
    out = set()
    for anim in doc["animations"]:
        for ch in anim["channels"]:
            if ch["target"]["path"] == "rotation":
                s = anim["samplers"][ch["sampler"]]
                out.update((s["input"], s["output"]))
    return out


def assert_nothing_orphaned(path) -> None:
    """Every accessor and view is used, and the binary holds no bytes no view covers beyond
    alignment padding (< 16 bytes per kept range)."""
    doc = load_doc(path)
    used = {s[r] for a in doc.get("animations", []) for s in a["samplers"]
            for r in ("input", "output")}
    for mesh in doc.get("meshes", []):
        for prim in mesh["primitives"]:
            used.update(prim["attributes"].values())
            used.update(x for t in prim.get("targets", []) for x in t.values())
            if "indices" in prim:
                used.add(prim["indices"])
    used.update(s["inverseBindMatrices"] for s in doc.get("skins", [])
                if "inverseBindMatrices" in s)
    assert used == set(range(len(doc["accessors"])))
    views = {a["bufferView"] for a in doc["accessors"] if "bufferView" in a}
    views |= {im["bufferView"] for im in doc.get("images", []) if "bufferView" in im}
    assert views == set(range(len(doc["bufferViews"])))
    covered = sum(v["byteLength"] for v in doc["bufferViews"])
    assert doc["buffers"][0]["byteLength"] - covered < 16 * len(doc["bufferViews"])


def _unshared(monkeypatch):
    """Plans made as before sharing (every re-timed accessor written on its own)."""
    real = gplan._plan
    monkeypatch.setattr(gplan, "_plan", lambda *a, share: real(*a, share=False))


def test_reduced_raylib_robot_shares_equal_accessors(tmp_path, monkeypatch):
    out = tmp_path / "shared.glb"
    rep = pipeline.clean_file(RAYLIB, out, reduce="0.03deg")
    doc, data = _accessor_bytes(out)
    # the rotation-only accessors (what the reduction wrote): one per distinct content
    others = {s[r] for anim in doc["animations"] for ch in anim["channels"]
              if ch["target"]["path"] != "rotation"
              for s in [anim["samplers"][ch["sampler"]]] for r in ("input", "output")}
    ids = [_identity(doc, data, i) for i in _rotation_accessors(doc) - others]
    assert len(ids) > 300 and len(set(ids)) == len(ids)
    retimed = [c for c in rep.channels if c.keys_out < c.keys_in]
    samplers = {(a, ch["sampler"]) for a, anim in enumerate(doc["animations"])
                for ch in anim["channels"] if ch["target"]["path"] == "rotation"}
    inputs = {doc["animations"][a]["samplers"][s]["input"] for a, s in samplers}
    assert len(retimed) > 300 and len(inputs) < len(retimed) / 4
    # constant channels (one key): all on one input accessor per key time
    ones = {doc["animations"][a]["samplers"][s]["input"] for a, s in samplers
            if doc["accessors"][doc["animations"][a]["samplers"][s]["input"]]["count"] == 1}
    one_times = {data[i] for i in ones}
    assert len(ones) == len(one_times) >= 1
    assert sum(c.keys_out == 1 for c in rep.channels) > 100
    assert_nothing_orphaned(out)
    assert dict(validator_codes(out) - validator_codes(RAYLIB)) == {}
    # against the unshared output: same channels, fewer accessors and bytes
    _unshared(monkeypatch)
    flat = tmp_path / "unshared.glb"
    pipeline.clean_file(RAYLIB, flat, reduce="0.03deg")
    assert len(load_doc(flat)["accessors"]) > len(doc["accessors"]) + 200
    assert out.stat().st_size < flat.stat().st_size - 30_000
    a, b = pipeline.read(out), pipeline.read(flat)
    assert [c.target for c in a.channels] == [c.target for c in b.channels]
    for x, y in zip(a.channels, b.channels):
        assert x.interpolation == y.interpolation
        np.testing.assert_array_equal(x.times, y.times)
        np.testing.assert_array_equal(x.values, y.values)


@pytest.mark.parametrize("cubic", [False, True])
def test_sharing_leaves_three_js_playback_unchanged(tmp_path, monkeypatch, cubic):
    out = tmp_path / "shared.glb"
    pipeline.clean_file(RAYLIB, out, reduce="0.05deg", cubic=cubic)
    _unshared(monkeypatch)
    flat = tmp_path / "unshared.glb"
    pipeline.clean_file(RAYLIB, flat, reduce="0.05deg", cubic=cubic)
    assert len(load_doc(out)["accessors"]) < len(load_doc(flat)["accessors"]) - 200
    assert out.stat().st_size < flat.stat().st_size
    a, b = three_tracks(out), three_tracks(flat)
    assert playback_change(a, b) < 1e-12          # same clips, tracks and sample times
    assert [[t["values"] for t in c["tracks"]] for c in a] == \
        [[t["values"] for t in c["tracks"]] for c in b]   # and the very same values
    assert_valid(out)
    assert_nothing_orphaned(out)


def _constant_joints(path, *, unknown_extension: bool, mesh_first: bool = False) -> Path:
    """Two animations over six joints, every channel on its own input and output accessors:
    four joints hold still (equal one-key reductions: shared across joints and animations),
    two move the same way (equal reductions); the mesh's accessors come after the animation
    data (unless ``mesh_first``), so dropping the freed animation accessors renumbers them."""
    rng = np.random.default_rng(7)
    b = synth_gltf.Builder(Path(path).stem)
    if not unknown_extension:
        b.doc.pop("extensionsUsed")
    nodes = [b.node(f"j{j}") for j in range(6)]
    b.doc["scenes"][0]["nodes"] = nodes
    if mesh_first:
        b.mesh(nodes[0])
    t = (np.arange(60) / 30).astype("<f4")
    moving = synth_gltf.smooth_quats(rng, 60)
    for name in ("idle", "wave"):
        samplers, channels = [], []
        for j in range(6):
            q = moving if j >= 4 else np.tile([0.0, 0.0, np.sin(0.1 * j), np.cos(0.1 * j)],
                                              (60, 1))
            samplers.append({"input": b.accessor(t, minmax=True),
                             "output": b.accessor(synth_gltf.quantize(q, synth_gltf.FLOAT)),
                             "interpolation": "LINEAR"})
            channels.append({"sampler": j, "target": {"node": nodes[j], "path": "rotation"}})
        samplers.append({"input": samplers[0]["input"],
                         "output": b.accessor(np.zeros((60, 3), "<f4")),
                         "interpolation": "LINEAR"})
        channels.append({"sampler": 6, "target": {"node": nodes[0], "path": "translation"}})
        b.animation(name, samplers, channels)
    if not mesh_first:
        b.mesh(nodes[0])
    if not unknown_extension:
        b.doc["meshes"][0]["primitives"][0].pop("extensions")
    return synth_gltf.save(*b.finish(), path)


@pytest.mark.parametrize("unknown_extension", [False, True])
def test_freed_accessors_are_dropped_and_meshes_renumbered(tmp_path, unknown_extension):
    src = _constant_joints(tmp_path / "joints.glb", unknown_extension=unknown_extension)
    out = tmp_path / "out.glb"
    rep = pipeline.clean_file(src, out, reduce="1deg")
    assert [c.keys_out for c in rep.channels][:6] == [1, 1, 1, 1, rep.channels[4].keys_out,
                                                      rep.channels[4].keys_out]
    assert 1 < rep.channels[4].keys_out < 60
    assert_valid(out)
    u_out, u_src = untouched(load_doc(out)), untouched(load_doc(src))
    prim_out, prim_src = (u.pop("meshes")[0]["primitives"][0] for u in (u_out, u_src))
    assert u_out == u_src        # all but the mesh's accessor indices
    assert prim_out.keys() == prim_src.keys() and prim_out["material"] == prim_src["material"]
    for (n1, v1, f1), (n2, v2, f2) in zip(mesh_arrays(src), mesh_arrays(out), strict=True):
        assert n1 == n2
        np.testing.assert_array_equal(v1, v2)
        np.testing.assert_array_equal(f1, f2)
    a, b = pipeline.read(src), pipeline.read(out)
    for x, y in zip(a.channels, b.channels, strict=True):
        assert np.allclose(np.abs(np.sum(x.values[:1] * y.values[:1], axis=1)), 1, atol=1e-6)
    doc, sd = load_doc(out), load_doc(src)
    mesh_acc = sd["meshes"][0]["primitives"][0]
    assert_nothing_orphaned(out)
    rot = _rotation_accessors(doc)
    if unknown_extension:
        # the unknown extension might hold accessor indices: the mesh's are not renumbered;
        # the new accessors fill freed slots, the other freed slots keep their own data
        assert doc["meshes"][0]["primitives"][0] == mesh_acc
        assert len(doc["accessors"]) == len(sd["accessors"])
        assert len(rot) == len(sd["accessors"]) - 2 - 4
    else:
        # inputs: one 1-key accessor and one for the moving pair; outputs: four still
        # values + one moving track, shared by both animations
        assert len(rot) == 2 + 4 + 1
        assert len(doc["accessors"]) == len(rot) + 4 + 2      # + translations, + mesh
        assert doc["meshes"][0]["primitives"][0] != mesh_acc  # renumbered


def test_unknown_extension_shares_when_no_mesh_accessor_moves(tmp_path):
    src = _constant_joints(tmp_path / "joints.glb", unknown_extension=True, mesh_first=True)
    out = tmp_path / "out.glb"
    pipeline.clean_file(src, out, reduce="1deg")
    assert_valid(out)
    assert_nothing_orphaned(out)
    doc, sd = load_doc(out), load_doc(src)
    assert doc["meshes"] == sd["meshes"]
    assert len(_rotation_accessors(doc)) == 2 + 4 + 1
    assert len(doc["accessors"]) == 2 + 7 + 4


def test_fix_only_clean_shares_nothing(tmp_path):
    """Without re-timing nothing is merged: every rewritten output keeps its accessor, a file
    with nothing to fix is written byte for byte."""
    src = make_synth("mocap_chain", tmp_path)
    out = tmp_path / "fixed.glb"
    rep = pipeline.clean_file(src, out)
    assert sum(c.counts()["sign_flips"] for c in rep.channels) > 0
    sd, od = load_doc(src), load_doc(out)
    assert len(od["accessors"]) == len(sd["accessors"])
    assert len(od["bufferViews"]) == len(sd["bufferViews"])
    assert [a["samplers"] for a in od["animations"]] == [a["samplers"] for a in sd["animations"]]
    again = tmp_path / "again.glb"
    pipeline.clean_file(out, again)
    assert again.read_bytes() == out.read_bytes()


def test_clean_gltf_hook_renumbers_meshes_in_memory(tmp_path):
    """The exporter hook (pygltflib in memory) gets the renumbered mesh references too."""
    import pygltflib
    src = _constant_joints(tmp_path / "joints.glb", unknown_extension=False)
    g = pygltflib.GLTF2().load(str(src))
    pipeline.clean_gltf(g, reduce="1deg")
    out = tmp_path / "hook.glb"
    g.save(str(out))
    ref = tmp_path / "file.glb"
    pipeline.clean_file(src, ref, reduce="1deg")
    def refs(path):
        prim = load_doc(path)["meshes"][0]["primitives"][0]
        return prim["attributes"], prim["indices"]
    assert refs(out) == refs(ref) != refs(src)
    assert_valid(out)
    for (n1, v1, f1), (n2, v2, f2) in zip(mesh_arrays(src), mesh_arrays(out), strict=True):
        np.testing.assert_array_equal(v1, v2)
        np.testing.assert_array_equal(f1, f2)


def test_accessors_equal_at_the_sampled_elements_are_not_shared():
    """The share key holds a sample of the data; accessors whose data differ only between the
    sampled elements get the same key, and are still told apart by the full comparison."""
    import numpy as np
    from pipeline.io.gltf import binary as gb
    from pipeline.io.gltf.plan import Payload, _Share
    a = np.zeros((1000, 4), np.float32)
    b = a.copy()
    b[1, 2] = 0.5                                  # element 6: between two sampled ones
    pa, pb, pc = (Payload(None, gb.FLOAT, False, 1000, 4, encoded=x) for x in (a, b, a.copy()))
    body = {"type": "VEC4", "count": 1000}
    share = _Share()
    ka, kb, kc = (share.key(body, p) for p in (pa, pb, pc))
    assert ka == kb == kc
    share.add(ka, pa, 7)
    assert share.find(kb, pb) is None              # same key, other data: its own accessor
    assert share.find(kc, pc) == 7                 # equal data: shared
    assert share.key({"type": "VEC4", "count": 1000, "name": "x"}, pa) != ka
