"""Field validation of the glTF reader/writer (issue 6): every JSON field rotclean uses that has
the wrong type, is missing or is out of range gives one exact FormatError line naming the file,
the channel when one is being read, and the field as a JSON-pointer style path
(``animations[0].samplers[0].output: expected an accessor index (integer), got "1"``), the
same through ``read`` and the streaming ``clean_file``; never the API's last-resort
``malformed file (TypeError: ...)``.

Each case mutates one field of the one-channel document of ``faults_helpers.tiny_gltf``:
nodes[0] "arm"; buffers[0] (160 bytes: 8 float times, then 8 float quaternions); bufferViews[0]
(times, 32 bytes) and [1] (values, offset 32, 128 bytes); accessors[0] (FLOAT SCALAR, count 8)
and [1] (FLOAT VEC4, count 8); animations[0] with samplers[0] {input 0, output 1} and
channels[0] {sampler 0, target {node 0, path "rotation"}}.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from helpers.faults import assert_rejected, smooth_track, tiny_gltf
import pipeline
from pipeline import api
from pipeline.errors import FormatError
from pipeline.io import gltf

TARGET = 'animations[0].channels[0] (node "arm")'
MISSING = "nothing (the field is missing)"
#: a valid sparse part: one substituted key (index read from the times view: 0.0 -> 0)
SPARSE = {"count": 1, "indices": {"bufferView": 0, "componentType": 5125},
          "values": {"bufferView": 1}}


def _set(*keys_and_value):
    """An edit setting ``doc[k0][k1]... = value``."""
    *keys, value = keys_and_value

    def edit(doc):
        obj = doc
        for k in keys[:-1]:
            obj = obj[k]
        obj[keys[-1]] = value
    return edit


def _del(*keys):
    def edit(doc):
        obj = doc
        for k in keys[:-1]:
            obj = obj[k]
        del obj[keys[-1]]
    return edit


def _sparse(*keys_and_value):
    """Give accessors[1] a valid sparse part, then set one of its fields."""
    def edit(doc):
        doc["accessors"][1]["sparse"] = json.loads(json.dumps(SPARSE))
        if keys_and_value:
            _set("accessors", 1, "sparse", *keys_and_value)(doc)
    return edit


def _nested(depth):
    def edit(doc):
        x = 0
        for _ in range(depth):
            x = [x]
        doc["extras"] = x
    return edit


ROT_TYPES = "(FLOAT, BYTE, UNSIGNED_BYTE, SHORT, UNSIGNED_SHORT normalized)"
KEY_TIMES = "is not allowed for key times (sampler input must be FLOAT SCALAR)"
CASES = [
    # --- document root
    ("asset.version a number", _set("asset", "version", 2.0),
     'asset.version: expected a string such as "2.0", got 2.0'),
    ("nodes not an array", _set("nodes", {}), "nodes: expected an array, got {}"),
    ("accessors not an array", _set("accessors", 3), "accessors: expected an array, got 3"),
    ("JSON nested too deep", _nested(150),
     "extras: JSON nests deeper than 100 levels; refused"),
    # --- animations, channels, targets
    ("animation not an object", _set("animations", 0, "spin"),
     'animations[0]: expected an object, got "spin"'),
    ("samplers not an array", _set("animations", 0, "samplers", {"0": 1}),
     'animations[0].samplers: expected an array, got {"0": 1}'),
    ("sampler not an object", _set("animations", 0, "samplers", 0, 3),
     "animations[0].samplers[0]: expected an object, got 3"),
    ("channels not an array", _set("animations", 0, "channels", 5),
     "animations[0].channels: expected an array, got 5"),
    ("channel not an object", _set("animations", 0, "channels", 0, []),
     "animations[0].channels[0]: expected an object, got []"),
    ("channel without target", _del("animations", 0, "channels", 0, "target"),
     f"animations[0].channels[0].target: expected an object, got {MISSING}"),
    ("target not an object", _set("animations", 0, "channels", 0, "target", "arm"),
     'animations[0].channels[0].target: expected an object, got "arm"'),
    ("target path not a string", _set("animations", 0, "channels", 0, "target", "path", 7),
     "animations[0].channels[0].target.path: expected a string, got 7"),
    ("target without path", _del("animations", 0, "channels", 0, "target", "path"),
     f"animations[0].channels[0].target.path: expected a string, got {MISSING}"),
    ("node index a string", _set("animations", 0, "channels", 0, "target", "node", "0"),
     'animations[0].channels[0].target.node: expected a node index (integer), got "0"'),
    ("node index a float", _set("animations", 0, "channels", 0, "target", "node", 0.0),
     "animations[0].channels[0].target.node: expected a node index (integer), got 0.0"),
    ("node index a boolean", _set("animations", 0, "channels", 0, "target", "node", True),
     "animations[0].channels[0].target.node: expected a node index (integer), got true"),
    ("node index null", _set("animations", 0, "channels", 0, "target", "node", None),
     "animations[0].channels[0].target.node: expected a node index (integer), got null"),
    ("node index out of range", _set("animations", 0, "channels", 0, "target", "node", 5),
     "animations[0].channels[0].target.node: target node 5 out of range (the file has 1 node)"),
    ("node not an object", _set("nodes", 0, "arm"), 'nodes[0]: expected an object, got "arm"'),
    ("sampler index a string", _set("animations", 0, "channels", 0, "sampler", "0"),
     f'{TARGET}: animations[0].channels[0].sampler: expected a sampler index (integer), '
     f'got "0"'),
    ("sampler index missing", _del("animations", 0, "channels", 0, "sampler"),
     f"{TARGET}: animations[0].channels[0].sampler: expected a sampler index (integer), "
     f"got {MISSING}"),
    ("sampler index out of range", _set("animations", 0, "channels", 0, "sampler", 3),
     f"{TARGET}: animations[0].channels[0].sampler: sampler 3 out of range (animations[0] "
     f"has 1 sampler)"),
    # --- samplers
    ("interpolation a number", _set("animations", 0, "samplers", 0, "interpolation", 3),
     f'{TARGET}: animations[0].samplers[0].interpolation: expected "LINEAR", "STEP" or '
     f'"CUBICSPLINE", got 3'),
    ("interpolation lowercase", _set("animations", 0, "samplers", 0, "interpolation", "linear"),
     f'{TARGET}: animations[0].samplers[0].interpolation: expected "LINEAR", "STEP" or '
     f'"CUBICSPLINE", got "linear"'),
    ("output index a string", _set("animations", 0, "samplers", 0, "output", "1"),
     f'{TARGET}: animations[0].samplers[0].output: expected an accessor index (integer), '
     f'got "1"'),
    ("input index missing", _del("animations", 0, "samplers", 0, "input"),
     f"{TARGET}: animations[0].samplers[0].input: expected an accessor index (integer), "
     f"got {MISSING}"),
    ("output index out of range", _set("animations", 0, "samplers", 0, "output", 7),
     f"{TARGET}: animations[0].samplers[0].output: accessor index 7 out of range (the file "
     f"has 2 accessors)"),
    ("output index negative", _set("animations", 0, "samplers", 0, "output", -1),
     f"{TARGET}: animations[0].samplers[0].output: accessor index -1 out of range (the file "
     f"has 2 accessors)"),
    # --- accessors
    ("accessor not an object", _set("accessors", 1, "x"),
     f'{TARGET}: accessors[1]: expected an object, got "x"'),
    ("componentType a string", _set("accessors", 1, "componentType", "5126"),
     f'{TARGET}: accessors[1].componentType: expected a componentType (integer), got "5126"'),
    ("componentType a float", _set("accessors", 1, "componentType", 5126.0),
     f"{TARGET}: accessors[1].componentType: expected a componentType (integer), got 5126.0"),
    ("componentType missing", _del("accessors", 1, "componentType"),
     f"{TARGET}: accessors[1].componentType: expected a componentType (integer), got "
     f"{MISSING}"),
    ("componentType unknown", _set("accessors", 1, "componentType", 5130),
     f"{TARGET}: accessors[1].componentType: 5130 is not allowed for rotation output "
     f"{ROT_TYPES}"),
    ("componentType UNSIGNED_INT output", _set("accessors", 1, "componentType", 5125),
     f"{TARGET}: accessors[1].componentType: 5125 (UNSIGNED_INT) is not allowed for rotation "
     f"output "
     f"{ROT_TYPES}"),
    ("SHORT output not normalized", _set("accessors", 1, "componentType", 5122),
     f"{TARGET}: accessors[1].normalized: must be true for a SHORT rotation output, got "
     f"{MISSING}"),
    ("normalized a string", _set("accessors", 1, "normalized", "true"),
     f'{TARGET}: accessors[1].normalized: expected true or false, got "true"'),
    ("type not a string", _set("accessors", 1, "type", ["VEC4"]),
     f'{TARGET}: accessors[1].type: expected an accessor type (string), got ["VEC4"]'),
    ("output type VEC3", _set("accessors", 1, "type", "VEC3"),
     f'{TARGET}: accessors[1].type: "VEC3" is not allowed for rotation output (VEC4)'),
    ("input type VEC4", _set("accessors", 0, "type", "VEC4"),
     f'{TARGET}: accessors[0].type: "VEC4" {KEY_TIMES}'),
    ("input componentType UNSIGNED_SHORT", _set("accessors", 0, "componentType", 5123),
     f"{TARGET}: accessors[0].componentType: 5123 (UNSIGNED_SHORT) {KEY_TIMES}"),
    ("input componentType unknown", _set("accessors", 0, "componentType", 9999),
     f"{TARGET}: accessors[0].componentType: 9999 {KEY_TIMES}"),
    ("count a string", _set("accessors", 1, "count", "8"),
     f'{TARGET}: accessors[1].count: expected an integer >= 1, got "8"'),
    ("count zero", _set("accessors", 1, "count", 0),
     f"{TARGET}: accessors[1].count: expected an integer >= 1, got 0"),
    ("count missing", _del("accessors", 1, "count"),
     f"{TARGET}: accessors[1].count: expected an integer >= 1, got {MISSING}"),
    ("count NaN", _set("accessors", 1, "count", float("nan")),
     f"{TARGET}: accessors[1].count: expected an integer >= 1, got NaN"),
    ("accessor byteOffset negative", _set("accessors", 1, "byteOffset", -4),
     f"{TARGET}: accessors[1].byteOffset: expected an integer >= 0, got -4"),
    ("accessor byteOffset misaligned", _set("accessors", 1, "byteOffset", 2),
     f"{TARGET}: accessors[1].byteOffset: bufferViews[1] offset 32 + 2 is not a multiple of "
     f"the component size 4"),
    ("accessor bufferView a string", _set("accessors", 1, "bufferView", "1"),
     f'{TARGET}: accessors[1].bufferView: expected a bufferView index (integer), got "1"'),
    ("accessor bufferView null", _set("accessors", 1, "bufferView", None),
     f"{TARGET}: accessors[1].bufferView: expected a bufferView index (integer), got null"),
    ("accessor bufferView out of range", _set("accessors", 1, "bufferView", 9),
     f"{TARGET}: accessors[1].bufferView: bufferView 9 out of range (the file has 2 "
     f"bufferViews)"),
    # --- sparse
    ("sparse not an object", _set("accessors", 1, "sparse", []),
     f"{TARGET}: accessors[1].sparse: expected an object, got []"),
    ("sparse count a string", _sparse("count", "1"),
     f'{TARGET}: accessors[1].sparse.count: expected an integer >= 1, got "1"'),
    ("sparse without indices", lambda d: (_sparse()(d), _del("accessors", 1, "sparse",
                                                             "indices")(d)),
     f"{TARGET}: accessors[1].sparse.indices: expected an object, got {MISSING}"),
    ("sparse values an array", _sparse("values", [1]),
     f"{TARGET}: accessors[1].sparse.values: expected an object, got [1]"),
    ("sparse indices componentType FLOAT", _sparse("indices", "componentType", 5126),
     f"{TARGET}: accessors[1].sparse.indices.componentType: expected 5121 (UNSIGNED_BYTE), "
     f"5123 (UNSIGNED_SHORT) or 5125 (UNSIGNED_INT), got 5126"),
    ("sparse indices bufferView a string", _sparse("indices", "bufferView", "0"),
     f'{TARGET}: accessors[1].sparse.indices.bufferView: expected a bufferView index '
     f'(integer), got "0"'),
    ("sparse values byteOffset negative", _sparse("values", "byteOffset", -16),
     f"{TARGET}: accessors[1].sparse.values.byteOffset: expected an integer >= 0, got -16"),
    # --- bufferViews
    ("bufferView not an object", _set("bufferViews", 1, 1),
     f"{TARGET}: bufferViews[1]: expected an object, got 1"),
    ("bufferView without buffer", _del("bufferViews", 1, "buffer"),
     f"{TARGET}: bufferViews[1].buffer: expected a buffer index (integer), got {MISSING}"),
    ("bufferView buffer out of range", _set("bufferViews", 1, "buffer", 1),
     f"{TARGET}: bufferViews[1].buffer: buffer 1 out of range (the file has 1 buffer)"),
    ("bufferView byteLength a string", _set("bufferViews", 1, "byteLength", "128"),
     f'{TARGET}: bufferViews[1].byteLength: expected an integer >= 1, got "128"'),
    ("bufferView byteOffset a float", _set("bufferViews", 1, "byteOffset", 32.0),
     f"{TARGET}: bufferViews[1].byteOffset: expected an integer >= 0, got 32.0"),
    ("byteStride not a multiple of 4", _set("bufferViews", 1, "byteStride", 18),
     f"{TARGET}: bufferViews[1].byteStride: expected a multiple of 4 from 4 to 252, got 18"),
    ("byteStride too large", _set("bufferViews", 1, "byteStride", 256),
     f"{TARGET}: bufferViews[1].byteStride: expected a multiple of 4 from 4 to 252, got 256"),
    ("byteStride below the element size", _set("bufferViews", 1, "byteStride", 8),
     f"{TARGET}: bufferViews[1].byteStride: 8 is less than the element size 16 of "
     f"accessors[1]"),
    # --- buffers
    ("buffer not an object", _set("buffers", 0, None), "buffers[0]: expected an object, got null"),
    ("buffer byteLength a string", _set("buffers", 0, "byteLength", "160"),
     'buffers[0].byteLength: expected an integer >= 1, got "160"'),
    ("buffer uri a number", _set("buffers", 0, "uri", 5),
     "buffers[0].uri: expected a string, got 5"),
]
IDS = [c[0] for c in CASES]


def _make(tmp_path: Path, edit, name="x.gltf", times=None, values=None) -> Path:
    return tiny_gltf(tmp_path / "in" / name, times, values, edit=edit)


@pytest.mark.parametrize("label,edit,message", CASES, ids=IDS)
def test_bad_field_gives_its_exact_message(tmp_path, label, edit, message):
    """``read`` and the streaming ``clean_file`` give the same exact line."""
    src = _make(tmp_path, edit)
    with pytest.raises(FormatError) as e:
        pipeline.read(src)
    assert str(e.value) == f"{src}: {message}"
    dst = tmp_path / "out.gltf"
    with pytest.raises(FormatError) as e:
        pipeline.clean_file(src, dst)
    assert str(e.value) == f"{src}: {message}"
    assert not dst.exists()


@pytest.mark.parametrize("label,edit,message", [c for c in CASES if c[0] in (
    "output index a string", "componentType unknown", "bufferView without buffer")],
    ids=["output index a string", "componentType unknown", "bufferView without buffer"])
def test_bad_field_through_the_cli_exits_1_with_the_message(tmp_path, label, edit, message):
    src = _make(tmp_path, edit, name="x.glb")
    line = assert_rejected(src)    # exit 1, one error line, no output, input unchanged
    assert line == f"rotclean: error: {src}: {message}"


def test_the_valid_sparse_base_of_the_sparse_cases_reads(tmp_path):
    """The sparse cases mutate a sparse part that is itself valid (so each message is the
    mutated field's): key 0 substituted by values[0], the rest from the view."""
    plain = gltf.read(_make(tmp_path / "a", None)).channels[0]
    sparse = gltf.read(_make(tmp_path / "b", _sparse())).channels[0]
    np.testing.assert_array_equal(sparse.values, plain.values)


# ----------------------------------------------------------------------------- writer
def _flipped():
    """The tiny track with its keys from 4 on negated: a sign flip the fix rewrites."""
    t, q = smooth_track()
    q = q.copy()
    q[4:] *= -1
    return t, q


def _extra_view(view):
    """A bufferView the rotation channel does not use (the writer compacts it)."""
    def edit(doc):
        doc["bufferViews"].append(view)
    return edit


@pytest.mark.parametrize("view,message", [
    ({"byteLength": 4}, f"bufferViews[2].buffer: expected a buffer index (integer), got {MISSING}"),
    ({"buffer": 0, "byteLength": "4"}, 'bufferViews[2].byteLength: expected an integer >= 1, '
                                        'got "4"'),
    ({"buffer": 0, "byteOffset": 156, "byteLength": 8},
     "bufferViews[2]: bytes 156..164 exceed buffer 0 (160 bytes)"),
    ("view", 'bufferViews[2]: expected an object, got "view"'),
])
def test_views_the_writer_moves_are_checked_before_writing(tmp_path, view, message):
    """An unused view does not stop reading (inspect works), but a write that compacts its
    buffer refuses it with the same kind of message, and writes nothing."""
    src = _make(tmp_path, _extra_view(view), "x.glb", *_flipped())
    rep = pipeline.inspect(src)
    assert rep.needs_fixing()
    dst = tmp_path / "out.glb"
    for run in (lambda: pipeline.clean_file(src, dst),
                lambda: pipeline.write(_cleaned(src), dst)):
        with pytest.raises(FormatError) as e:
            run()
        assert str(e.value) == f"{src}: {message}"
        assert not dst.exists()


def _cleaned(src):
    asset = pipeline.read(src)
    pipeline.clean(asset)
    assert asset.changed_channels()
    return asset


@pytest.mark.parametrize("images,message", [
    (["img.png"], 'images[0]: expected an object, got "img.png"'),
    ([{"uri": 5}], "images[0].uri: expected a string, got 5"),
    ({"uri": "img.png"}, 'images: expected an array, got {"uri": "img.png"}'),
])
def test_images_the_writer_carries_are_checked(tmp_path, images, message):
    src = _make(tmp_path, _set("images", images))
    dst = tmp_path / "elsewhere" / "out.gltf"
    dst.parent.mkdir()
    with pytest.raises(FormatError) as e:
        pipeline.clean_file(src, dst)
    assert str(e.value) == f"{src}: {message}"
    assert list(dst.parent.iterdir()) == []


def test_malformed_mesh_and_skin_parts_are_left_as_they_are(tmp_path):
    """Meshes and skins are only scanned for accessor users; parts that are not objects or
    arrays hold no reference: the file is cleaned and they are written unchanged."""
    odd_meshes = [3, {"primitives": {"a": 1}}, {"primitives": [7, {"attributes": [1],
                                                                  "targets": "t"}]}]
    odd_skins = ["x", {"inverseBindMatrices": True}]

    def edit(doc):
        doc["meshes"], doc["skins"] = odd_meshes, odd_skins
    src = _make(tmp_path, edit, "x.gltf", *_flipped())
    dst = tmp_path / "out.gltf"
    rep = pipeline.clean_file(src, dst)
    assert sum(p.count for c in rep.channels for p in c.problems if p.code == "sign_flips") == 1
    doc = json.loads(dst.read_text())
    assert doc["meshes"] == odd_meshes and doc["skins"] == odd_skins
    q = pipeline.read(dst).channels[0].values
    assert np.all(np.einsum("ij,ij->i", q[1:], q[:-1]) > 0)   # the flip is fixed


def test_sampler_of_another_path_is_only_required_to_be_an_object(tmp_path):
    """A translation channel's sampler fields are not rotclean's business: a bad ``input``
    there does not stop cleaning the rotation."""
    def edit(doc):
        anim = doc["animations"][0]
        anim["samplers"].append({"input": "zero", "output": [1]})
        anim["channels"].append({"sampler": 1, "target": {"node": 0, "path": "translation"}})
    src = _make(tmp_path, edit, "x.glb", *_flipped())
    pipeline.clean_file(src, tmp_path / "out.glb")
    assert pipeline.inspect(tmp_path / "out.glb").needs_fixing() is False


def test_a_rotation_channel_without_node_is_warned_not_read(tmp_path):
    src = _make(tmp_path, _del("animations", 0, "channels", 0, "target", "node"))
    asset = pipeline.read(src)
    assert asset.channels == []
    (w,) = asset.warnings
    assert w.target == "animations[0].channels[0] (no node)" and "extension" in w.message


# ----------------------------------------------------------------------------- safety net
def test_the_api_safety_net_still_catches_a_stray_builtin_error(tmp_path, monkeypatch):
    """Kept as a last resort (never reached by the glTF checks, see tests/test_fuzz.py): a
    built-in error out of a format module still becomes a one-line FormatError."""
    src = tiny_gltf(tmp_path / "x.gltf")

    def broken(path):
        raise TypeError("unhashable type: 'list'\nsecond line")
    monkeypatch.setattr(gltf, "read", broken)
    with pytest.raises(FormatError) as e:
        api.read(src)
    assert str(e.value) == (f"{src}: malformed file (TypeError: unhashable type: 'list' "
                            f"second line)")


def test_messages_are_one_line_with_json_escapes(tmp_path):
    """A value with a newline is shown JSON-escaped, so the error stays one line."""
    src = _make(tmp_path, _set("animations", 0, "samplers", 0, "interpolation", "a\nb"))
    with pytest.raises(FormatError) as e:
        pipeline.read(src)
    assert str(e.value).endswith('got "a\\nb"') and "\n" not in str(e.value)


def test_long_values_are_shortened(tmp_path):
    src = _make(tmp_path, _set("accessors", 1, "count", "x" * 500))
    with pytest.raises(FormatError) as e:
        pipeline.read(src)
    assert str(e.value).endswith('got "' + "x" * 44 + "...") and len(str(e.value)) < 300
