"""Bad and hostile glTF input (issue 6): every case through the CLI gets a one-line error
naming the file and the cause (and the channel or byte offset where it applies), exit 1, no
output, the input byte-identical; in a batch the other files are still written and the JSON
report carries the error."""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from helpers.faults import (assert_rejected, bytes_case, edit_json, error_lines, folder_digests, glb_join,
                            glb_split, run, smooth_track, temp_files, tiny_gltf)
from pipeline.errors import RotcleanError, UnsafePathError
from pipeline.io import gltf
from pipeline.io.gltf import binary as gltf_binary

TARGET = 'animations[0].channels[0] (node "arm")'


def _glb(edit_bytes=None, edit=None, times=None, values=None, interpolation="LINEAR"):
    """A tiny .glb, then ``edit_bytes(bytearray)`` on the file bytes."""
    def make(d: Path) -> Path:
        p = tiny_gltf(d / "x.glb", times, values, interpolation=interpolation, edit=edit)
        if edit_bytes:
            data = bytearray(p.read_bytes())
            edit_bytes(data)
            p.write_bytes(bytes(data))
        return p
    return make


def _gltf(edit=None, times=None, values=None, interpolation="LINEAR", after=None,
          name="x.gltf"):
    """A tiny .gltf + .bin (or data-URI ``*.embedded.gltf``), then ``after(path)``."""
    def make(d: Path) -> Path:
        p = tiny_gltf(d / name, times, values, interpolation=interpolation, edit=edit)
        if after:
            after(p)
        return p
    return make


def _cut(n):
    """Keep the first ``n`` bytes (negative: drop the last ``-n``)."""
    def f(data: bytearray):
        del data[n:]
    return f


def _cut_consistent(n):
    """Drop the last ``n`` bytes and make the header's total length agree (so the chunk
    table itself is what is truncated)."""
    def f(data: bytearray):
        del data[len(data) - n:]
        struct.pack_into("<I", data, 8, len(data))
    return f


def _keep_consistent(n):
    """Keep the first ``n`` bytes and make the header's total length agree."""
    def f(data: bytearray):
        del data[n:]
        struct.pack_into("<I", data, 8, len(data))
    return f


def _set(path_keys, value):
    """An edit setting doc[k0][k1]... = value."""
    def edit(doc):
        obj = doc
        for k in path_keys[:-1]:
            obj = obj[k]
        obj[path_keys[-1]] = value
    return edit


def _track(mod):
    t, q = smooth_track()
    t, q = t.copy(), q.copy()
    mod(t, q)
    return t, q


def _nan(t, q):
    q[3] = np.nan


def _zero(t, q):
    q[5] = 0.0


def _repeat_time(t, q):
    t[4] = t[5] = t[3]      # three keys at one time (an equal *pair* is only a warning)


def _backwards(t, q):
    t[6] = t[2]


def _negative(t, q):
    t -= 0.1


def _inf_time(t, q):
    t[7] = np.inf


def _missing_bin(p: Path):
    p.with_suffix(".bin").unlink()


def _short_bin(p: Path):
    b = p.with_suffix(".bin")
    b.write_bytes(b.read_bytes()[:-20])


def _escape(uri_for):
    def after(p: Path):
        secret = p.parent.parent / "secret.bin"
        secret.write_bytes(p.with_suffix(".bin").read_bytes())
        edit_json(p, _set(["buffers", 0, "uri"], uri_for(secret)))
    return after


def _no_view_huge(doc):
    acc = doc["accessors"][1]
    del acc["bufferView"]
    acc["count"] = 10 ** 12


N = 8  # keys of the tiny track
CASES = [
    # --- not a glTF file at all
    ("empty .glb", bytes_case("x.glb", b""), ["empty"]),
    ("empty .gltf", bytes_case("x.gltf", b""), ["empty"]),
    ("random bytes .glb", bytes_case("x.glb", lambda r: r.bytes(4096)), ["magic"]),
    ("random bytes .gltf", bytes_case("x.gltf", lambda r: r.bytes(4096)), ["JSON"]),
    ("random bytes after GLB magic", bytes_case("x.glb", lambda r: b"glTF" + r.bytes(4092)),
     ["version"]),
    # --- the GLB container
    ("truncated GLB header", _glb(_cut(7)), ["truncated", "header"]),
    ("GLB header only", _glb(_cut(12)), ["truncated"]),
    ("truncated JSON chunk", _glb(_cut(40)), ["truncated", "bytes"]),
    ("truncated JSON chunk, header agrees", _glb(_keep_consistent(40)),
     ["truncated", "chunk at byte 12"]),
    ("truncated BIN chunk", _glb(_cut(-10)), ["truncated"]),
    ("truncated BIN chunk, header agrees", _glb(_cut_consistent(10)),
     ["truncated", "chunk at byte"]),
    ("wrong magic", _glb(lambda d: d.__setitem__(slice(0, 4), b"glTX")), ["magic"]),
    ("wrong version", _glb(lambda d: struct.pack_into("<I", d, 4, 1)), ["version 1"]),
    ("invalid JSON in GLB", _glb(lambda d: d.__setitem__(slice(20, 22), b"{{")),
     ["invalid JSON", "line 1"]),
    ("JSON chunk not UTF-8", _glb(lambda d: d.__setitem__(slice(21, 23), b"\xff\xfe")),
     ["UTF-8", "byte"]),
    ("GLB without JSON chunk", _glb(lambda d: struct.pack_into("<I", d, 16, 0x12345678)),
     ["JSON chunk"]),
    # --- JSON
    ("invalid JSON", bytes_case("x.gltf", b'{"asset": {"version": "2.0"},'), ["invalid JSON"]),
    ("JSON array, not glTF", bytes_case("x.gltf", b"[1, 2, 3]"), ["not an object"]),
    ("JSON object, not glTF", bytes_case("x.gltf", b'{"hello": "world"}'), ["asset.version"]),
    ("glTF 1.0", _gltf(_set(["asset", "version"], "1.0")), ["version", "1.0"]),
    ("animations not an array", _gltf(_set(["animations"], {"a": 1})), ["animations"]),
    # --- buffers
    ("missing .bin", _gltf(after=_missing_bin), ["buffers[0]", "x.bin", "not found"]),
    ("buffer shorter than byteLength", _gltf(after=_short_bin), ["buffers[0]", "byteLength"]),
    ("BIN chunk shorter than byteLength",
     _glb(edit=_set(["buffers", 0, "byteLength"], 10 ** 6)), ["buffers[0]", "byteLength"]),
    ("buffer URI with ../", _gltf(after=_escape(lambda s: "../secret.bin")),
     ["buffers[0]", "escapes"]),
    ("buffer URI absolute", _gltf(after=_escape(lambda s: str(s))),
     ["buffers[0]", "absolute"]),
    ("buffer URI file://", _gltf(after=_escape(lambda s: s.as_uri())),
     ["buffers[0]", "absolute"]),
    ("buffer URI percent-encoded ../", _gltf(after=_escape(lambda s: "%2e%2e/secret.bin")),
     ["buffers[0]", "escapes"]),
    ("data URI not base64", _gltf(name="x.embedded.gltf", edit=_set(
        ["buffers", 0, "uri"], "data:application/octet-stream,AAAA")), ["not base64"]),
    ("data URI base64 of garbage", _gltf(name="x.embedded.gltf", edit=_set(
        ["buffers", 0, "uri"], "data:application/octet-stream;base64,@@@@")),
     ["buffers[0]", "byteLength"]),
    # --- views and accessors
    ("view beyond its buffer", _gltf(_set(["bufferViews", 1, "byteOffset"], 10 ** 6)),
     ["bufferViews[1]", "exceed"]),
    ("accessor beyond its view", _gltf(_set(["accessors", 1, "byteOffset"], 64)),
     [TARGET, "accessors[1]", "need"]),
    ("accessor index out of range", _gltf(_set(["animations", 0, "samplers", 0, "output"], 7)),
     [TARGET, "accessor index 7"]),
    ("accessor index not an integer",
     _gltf(_set(["animations", 0, "samplers", 0, "input"], [0])), [TARGET, "accessor index"]),
    ("absurd count in a view", _gltf(_set(["accessors", 1, "count"], 10 ** 12)),
     ["accessors[1]", "need"]),
    ("absurd count without a view", _gltf(_no_view_huge), ["accessors[1]", "count"]),
    ("absurd sparse count", _gltf(_set(["accessors", 1, "sparse"], {
        "count": 10 ** 12, "indices": {"bufferView": 0, "componentType": 5125},
        "values": {"bufferView": 1}})), ["sparse", "need"]),
    ("negative byteStride", _gltf(_set(["bufferViews", 1, "byteStride"], -16)),
     ["bufferViews[1]", "byteStride"]),
    ("byteStride below the element size", _gltf(_set(["bufferViews", 1, "byteStride"], 4)),
     ["bufferViews[1]", "byteStride"]),
    # --- samplers
    ("output/input count mismatch", _gltf(values=smooth_track()[1][:-1],
                                          times=smooth_track()[0]),
     [TARGET, f"{N} input times need {N} output values", "has 7"]),
    ("CUBICSPLINE output not 3x input", _gltf(interpolation="CUBICSPLINE"),
     [TARGET, f"need {3 * N} output values", "CUBICSPLINE"]),
    ("unknown interpolation", _gltf(_set(["animations", 0, "samplers", 0, "interpolation"],
                                         "SMOOTH")), [TARGET, "interpolation"]),
    ("input accessor not float", _gltf(_set(["accessors", 0, "componentType"], 5125)),
     [TARGET, "FLOAT SCALAR"]),
    # --- key data
    ("NaN quaternion", _gltf(times=_track(_nan)[0], values=_track(_nan)[1]),
     [TARGET, "key 3"]),
    ("zero quaternion", _gltf(times=_track(_zero)[0], values=_track(_zero)[1]),
     [TARGET, "key 5"]),
    ("three keys at one time", _gltf(times=_track(_repeat_time)[0], values=smooth_track()[1]),
     [TARGET, "key 4"]),
    ("decreasing key times", _gltf(times=_track(_backwards)[0], values=smooth_track()[1]),
     [TARGET, "key 6"]),
    ("negative key times", _gltf(times=_track(_negative)[0], values=smooth_track()[1]),
     [TARGET, "negative", "key 0"]),
    ("infinite key time", _gltf(times=_track(_inf_time)[0], values=smooth_track()[1]),
     [TARGET, "key 7"]),
    # --- channels
    ("target node does not exist", _gltf(_set(["animations", 0, "channels", 0, "target",
                                               "node"], 5)), ["target node 5"]),
    ("legacy `id` target", _gltf(_set(["animations", 0, "channels", 0, "target"],
                                      {"id": "arm", "path": "rotation"})),
     ["animations[0].channels[0]", '"id"']),
    ("sampler index out of range", _gltf(_set(["animations", 0, "channels", 0, "sampler"], 3)),
     [TARGET, "sampler 3"]),
]
IDS = [c[0] for c in CASES]


@pytest.mark.parametrize("label,make,words", CASES, ids=IDS)
def test_bad_gltf_is_rejected_cleanly(tmp_path, label, make, words):
    src = make(_case_dir(tmp_path))
    assert_rejected(src, *words)


def _case_dir(root: Path, i: int = 0) -> Path:
    d = root / f"in{i}"
    d.mkdir(parents=True, exist_ok=True)
    return d


@pytest.mark.parametrize("label,make,words", CASES, ids=IDS)
def test_bad_gltf_raises_only_rotclean_errors_from_the_api(tmp_path, label, make, words):
    """The library raises a one-line RotcleanError (never a bare ValueError/KeyError...)."""
    import pipeline
    src = make(_case_dir(tmp_path))
    with pytest.raises(RotcleanError) as e:
        pipeline.clean_file(src, tmp_path / ("out" + src.suffix))
    msg = str(e.value)
    assert "\n" not in msg and str(src) in msg
    assert not (tmp_path / ("out" + src.suffix)).exists()


def test_batch_keeps_going_and_reports_every_bad_file(tmp_path):
    """All the cases and two good files in one folder tree, -j 2, --json: the good files are
    written, each bad one has status error with its message, the inputs are unchanged."""
    root = tmp_path / "in"
    srcs = []
    for i, (_, make, _) in enumerate(CASES):
        srcs.append(make(_case_dir(root, i)))
    good = [tiny_gltf(root / "good_a" / "a.glb"), tiny_gltf(root / "good_b" / "b.gltf")]
    before = folder_digests(root)
    out = tmp_path / "out"
    r = run("clean", root, "-o", out, "--json", "-j", "2")
    assert r.exit_code == 1, r.stderr
    reps = {rep["input"]: rep for rep in map(json.loads, r.stdout.splitlines())}
    assert len(reps) == len(srcs) + len(good)
    for g in good:
        assert reps[str(g)]["status"] == "ok"
        assert (out / g.relative_to(root)).is_file()
    for (label, _, words), src in zip(CASES, srcs):
        rep = reps[str(src)]
        assert rep["status"] == "error", label
        assert str(src) in rep["error"] and all(w.lower() in rep["error"].lower()
                                                for w in words), (label, rep["error"])
        assert not (out / src.relative_to(root)).exists(), label
    assert len(error_lines(r.stderr)) == len(srcs)
    assert folder_digests(root) == before
    assert temp_files(out) == [] and temp_files(root) == []


@pytest.mark.parametrize("uri", ["../secret.bin", "%2E%2E/secret.bin", "ok/../../secret.bin",
                                 "/ABS/secret.bin", "file:///ABS/secret.bin"])
def test_escaping_uri_is_never_opened(tmp_path, monkeypatch, uri):
    """Refused *before* any read: no file outside the asset's folder is opened."""
    secret = tmp_path / "secret.bin"
    src = tiny_gltf(tmp_path / "asset" / "x.gltf")
    secret.write_bytes(src.with_suffix(".bin").read_bytes())
    edit_json(src, _set(["buffers", 0, "uri"], uri.replace("/ABS", str(tmp_path))))
    opened = []
    real = gltf_binary.read_file_bytes
    monkeypatch.setattr(gltf_binary, "read_file_bytes",
                        lambda full, *a: opened.append(Path(full)) or real(full, *a))
    with pytest.raises(UnsafePathError):
        gltf.read(src)
    assert all(secret.resolve() != p.resolve() for p in opened), opened
    assert opened == [src]


def test_symlinked_buffer_pointing_outside_is_refused(tmp_path):
    src = tiny_gltf(tmp_path / "asset" / "x.gltf")
    outside = tmp_path / "outside.bin"
    src.with_suffix(".bin").rename(outside)
    src.with_suffix(".bin").symlink_to(outside)
    line = assert_rejected(src, "buffers[0]", "outside")
    assert "x.bin" in line


def test_legacy_id_target_real_asset_is_rejected(tmp_path):
    """The real Khronos AnimatedTriangle sample (glTF 1.0-style `id` target)."""
    from helpers.gltf import copy_sample
    src = copy_sample("AnimatedTriangle", tmp_path / "in")
    assert_rejected(src, "animations[0].channels[0]", '"id"')


def test_glb_truncated_at_every_chunk_boundary(tmp_path):
    """Cut a real-sized GLB at each structural boundary (inside the header, the JSON chunk
    header, the JSON, the BIN chunk header, the BIN data): always a FormatError naming a
    byte count, never anything else."""
    src = tiny_gltf(tmp_path / "full.glb")
    data = src.read_bytes()
    doc, blob = glb_split(data)
    jlen = struct.unpack_from("<I", data, 12)[0]
    cuts = [0, 3, 4, 8, 11, 12, 15, 19, 20, 20 + jlen // 2, 20 + jlen, 20 + jlen + 4,
            20 + jlen + 8, len(data) - 1]
    for n in cuts:
        p = tmp_path / f"cut{n}.glb"
        p.write_bytes(data[:n])
        with pytest.raises(RotcleanError) as e:
            gltf.read(p)
        msg = str(e.value)
        assert str(p) in msg and "\n" not in msg, msg
        assert any(w in msg for w in ("truncated", "empty", "JSON", "BIN", "byteLength")), msg
    assert glb_join(doc, blob) == data
