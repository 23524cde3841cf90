"""glTF reading: parse the JSON (GLB split zero-copy), load buffers, validate the fields
rotclean uses and decode each rotation channel. See the package docstring."""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...asset import Asset
from ...core.problems import UNSUPPORTED, Problem
from ...errors import ChannelDataError, FormatError, UnsupportedError, context
from ...model import CUBICSPLINE, EULER, INTERPOLATIONS, LINEAR, RotationChannel
from ...model import QUAT as QUAT_REPR
from .. import by_name, mapped
from ..paths import check_input
from . import binary as gb
from . import meshopt

SUFFIXES = by_name("gltf").suffixes
FORMAT = "gltf"
ROTATION_OUTPUT_TYPES = (gb.FLOAT, gb.BYTE, gb.UNSIGNED_BYTE, gb.SHORT, gb.UNSIGNED_SHORT)



@dataclass(repr=False)
class GltfAsset(Asset):
    """An :class:`Asset` that also holds the original glTF JSON and buffer bytes."""
    doc: dict = field(default_factory=dict)          # the JSON document as read (never mutated)
    buffers: list = field(default_factory=list)      # bytes/memoryview per buffer index
    container: str = "gltf"                          # "glb" or "gltf" (the source's layout)
    native_json: str | None = field(default=None, repr=False)  # text ``native`` is built from
    #: the JSON (chunk) bytes as read: written back unchanged when the document is, and the
    #: source of the indentation style when it is not
    source_json: bytes | None = field(default=None, repr=False)

    # ``native`` (a field of Asset) is a property here: the ``pygltflib.GLTF2`` of the
    # document, parsed on first use (pygltflib is slow to import and to parse: the CLI never
    # needs it). The dataclass __init__ assigns it through the setter.
    @property
    def native(self):
        obj = self.__dict__.get("_native_obj")
        if obj is None and self.native_json is not None:
            obj = _native(self.native_json, self.path)
            self.__dict__["_native_obj"] = obj
        return obj

    @native.setter
    def native(self, value):
        self.__dict__["_native_obj"] = value

# ============================================================================= reading
def read(path) -> GltfAsset:
    """Read every rotation channel of a ``.gltf``/``.glb`` file."""
    path = Path(path)
    doc, buffers, container, json_chunk = open_gltf(path)
    asset = _build(doc, buffers, path, None, container=container)
    asset.source_json = bytes(json_chunk)
    asset.native_json = asset.source_json.decode("utf-8-sig")
    return asset


def open_gltf(path: Path, *, mapped: bool = False):
    """``(doc, buffers, container, json chunk)`` of a glTF file; with ``mapped`` the file and
    its external buffers are memory-mapped read-only instead of read into memory."""
    check_input(path)
    load = gb.map_file if mapped else gb.read_file_bytes
    data = load(path, path, "input")
    if not data:
        raise FormatError("the file is empty", path=path)
    glb = data[:4] == gb.GLB_MAGIC
    if glb:
        json_chunk, bin_chunk = gb.parse_glb(data, path)
    else:
        if path.suffix.lower() == ".glb":
            raise FormatError("not a GLB file (missing 'glTF' magic)", path=path)
        json_chunk, bin_chunk = memoryview(data), None
    doc = _parse_json(json_chunk, path)
    buffers = _load_buffers(doc, path.parent, bin_chunk, path, load=load)
    return doc, buffers, "glb" if glb else "gltf", json_chunk


def from_gltf(gltf, path=None) -> GltfAsset:
    """An asset over an in-memory ``pygltflib.GLTF2`` (e.g. inside an exporter).

    External buffers are resolved relative to ``path`` (the ``.gltf`` file); ``apply`` updates
    ``gltf`` in place (JSON, GLB blob, data-URI buffers)."""
    where = path if path is not None else "<GLTF2>"
    try:
        doc = json.loads(gltf.to_json())
    except Exception as exc:  # pygltflib raises anything
        raise FormatError(f"cannot serialise the GLTF2 object: {exc}", path=where) from None
    _check_doc(doc, where)
    blob = gltf.binary_blob() if hasattr(gltf, "binary_blob") else None
    base = Path(path).parent if path is not None else None
    buffers = _load_buffers(doc, base, memoryview(blob) if blob else None, where)
    return _build(doc, buffers, Path(path) if path is not None else None, gltf,
                  container="glb" if blob else "gltf")


def _parse_json(chunk, path) -> dict:
    try:
        text = bytes(chunk).decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FormatError(f"JSON is not UTF-8 (byte {exc.start})", path=path) from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FormatError(f"invalid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}",
                          path=path) from None
    except RecursionError:
        raise FormatError(f"JSON nests deeper than {MAX_JSON_DEPTH} levels; refused",
                          path=path) from None
    _check_doc(doc, path)
    return doc


#: deepest JSON nesting accepted (glTF needs about 8 levels; the writer copies and walks the
#: document recursively, so a hostile depth is refused here instead of overflowing the stack)
MAX_JSON_DEPTH = 100


def _check_depth(doc, path) -> None:
    """Refuse JSON nested deeper than :data:`MAX_JSON_DEPTH` (one pass over the containers)."""
    stack = [(doc, 1, None)]
    while stack:
        obj, depth, top = stack.pop()
        if depth > MAX_JSON_DEPTH:
            raise FormatError(f"{top}: JSON nests deeper than {MAX_JSON_DEPTH} levels; refused",
                              path=path)
        for k, v in (obj.items() if type(obj) is dict else enumerate(obj)):
            if type(v) is dict or type(v) is list:
                stack.append((v, depth + 1, k if top is None else top))


def _check_doc(doc, path) -> None:
    """The document root: an object with a string ``asset.version`` 2.x, top-level
    collections that are arrays, nested no deeper than :data:`MAX_JSON_DEPTH`."""
    if not isinstance(doc, dict):
        raise FormatError("glTF JSON root is not an object", path=path)
    asset = doc.get("asset")
    if not isinstance(asset, dict) or "version" not in asset:
        raise FormatError("missing required `asset.version`; not a glTF 2.0 file", path=path)
    version = asset["version"]
    if type(version) is not str:
        raise gb.bad("asset.version", f'expected a string such as "2.0", got {gb.show(version)}',
                     path)
    if not version.startswith("2."):
        raise UnsupportedError(f"glTF version {version!r} is not supported (only 2.x)",
                               path=path)
    for key in ("animations", "accessors", "bufferViews", "buffers", "nodes", "images"):
        if key in doc:
            gb.want_array(doc[key], key, path)
    _check_depth(doc, path)


def _native(text: str, path):
    """The pygltflib view of the document (JSON only; binary stays in the asset)."""
    import pygltflib
    try:
        return pygltflib.GLTF2.from_json(text)
    except Exception as exc:  # dataclasses_json raises KeyError/TypeError/... on odd input
        raise FormatError(f"pygltflib cannot read the document: {type(exc).__name__}: {exc}",
                          path=path) from None


def _load_buffers(doc, base_dir, bin_chunk, path, *, load=gb.read_file_bytes) -> list:
    out = meshopt.Buffers()
    for i, buf in enumerate(doc.get("buffers") or []):
        what = f"buffers[{i}]"
        gb.want_object(buf, what, path)
        length = gb.want_int(buf, "byteLength", what, path, minimum=1)
        uri = buf.get("uri", gb.MISSING)
        if uri is gb.MISSING and meshopt.is_fallback_buffer(buf) and (i != 0 or bin_chunk is None):
            out.append(meshopt.NoData(length))   # EXT_meshopt_compression fallback: no bytes
            continue
        if uri is gb.MISSING:
            if i != 0 or bin_chunk is None:
                raise FormatError(f"{what} has no uri and there is no GLB BIN chunk", path=path)
            data = bin_chunk
        elif type(uri) is not str:
            raise gb.bad(f"{what}.uri", f"expected a string, got {gb.show(uri)}", path)
        elif gb.is_data_uri(uri):
            data = gb.decode_data_uri(uri, path, what)
        else:
            if base_dir is None:
                raise FormatError(f"{what}: external uri {uri!r} but no file path given",
                                  path=path)
            full = gb.resolve_uri(uri, base_dir, path, what)
            data = load(full, path, what)
        if len(data) < length:
            raise FormatError(f"{what}: holds {len(data)} bytes, byteLength says {length}",
                              path=path)
        out.append(memoryview(data).cast("B")[:length])
    return out


def channel_target(doc, a: int, c: int, node) -> str:
    """``animations[0].channels[3] (node "arm")`` (node index when unnamed)."""
    nodes = doc.get("nodes") or []
    name = None
    if isinstance(node, int) and 0 <= node < len(nodes) and isinstance(nodes[node], dict):
        name = nodes[node].get("name")
    who = f'node "{name}"' if isinstance(name, str) and name else f"node {node}"
    return f"animations[{a}].channels[{c}] ({who})"


def _build(doc, buffers, path, native, *, container) -> GltfAsset:
    where = path if path is not None else "<GLTF2>"
    warnings: list[Problem] = []
    channels = list(iter_channels(doc, buffers, where, warnings))
    return GltfAsset(path=path, format=FORMAT, channels=channels, native=native,
                     warnings=warnings, doc=doc, buffers=buffers, container=container)


class _AccessorCache:
    """Raw accessor data (and float64 key times) by accessor index, for accessors that
    several samplers share. ``size`` bounds the entries (``None``: unbounded), so a
    streaming pass never keeps more than a few decoded accessors alive."""

    def __init__(self, doc, buffers, where, size: int | None = None):
        self.doc, self.buffers, self.where, self.size = doc, buffers, where, size
        self.entries: dict[int, list] = {}   # index -> [raw, accessor dict, times or None]

    def get(self, i: int, what: str, check) -> list:
        """The entry of accessor ``i`` (a valid index) referenced at ``what``, vetted by
        ``check(acc)`` (before its data is read when not cached)."""
        entry = self.entries.pop(i, None)
        if entry is None:
            entry = [*gb.read_accessor(self.doc, self.buffers, i, self.where, what,
                                       check=check), None]
        else:
            check(entry[1])
        self.entries[i] = entry  # most recent last
        if self.size is not None and len(self.entries) > self.size:
            del self.entries[next(iter(self.entries))]
        return entry

    def times(self, entry) -> np.ndarray:
        """float64 key times of an input accessor entry, decoded once and shared read-only."""
        if entry[2] is None:
            t = entry[0][:, 0].astype(np.float64)
            t.setflags(write=False)
            mapped.note_copy(t, entry[0][:, 0])   # (worker processes decode it themselves)
            entry[2] = t
        return entry[2]


def _check_times_accessor(acc: dict, i: int, where) -> None:
    """A sampler input (key times) is FLOAT SCALAR (glTF 2.0, 3.11 Animations)."""
    for key, want in (("componentType", gb.FLOAT), ("type", "SCALAR")):
        if acc[key] != want:
            shown = gb.component_name(acc[key]) if key == "componentType" else gb.show(acc[key])
            raise gb.bad(f"accessors[{i}].{key}", f"{shown} is not allowed for key "
                         f"times (sampler input must be FLOAT SCALAR)", where)


def _check_rotation_accessor(acc: dict, i: int, where) -> None:
    """A rotation output is VEC4 of FLOAT or normalized (U)BYTE/(U)SHORT (glTF 2.0, 3.11)."""
    ptr = f"accessors[{i}]"
    if acc["type"] != "VEC4":
        raise gb.bad(f"{ptr}.type", f"{gb.show(acc['type'])} is not allowed for rotation "
                     f"output (VEC4)", where)
    ctype = acc["componentType"]
    if ctype not in ROTATION_OUTPUT_TYPES:
        raise gb.bad(f"{ptr}.componentType", f"{gb.component_name(ctype)} is not allowed "
                     f"for rotation output (FLOAT, BYTE, UNSIGNED_BYTE, SHORT, UNSIGNED_SHORT "
                     f"normalized)", where)
    if ctype != gb.FLOAT and acc.get("normalized") is not True:
        raise gb.bad(f"{ptr}.normalized", f"must be true for a {gb.COMPONENT_NAMES[ctype]} "
                     f"rotation output, got {gb.show(acc.get('normalized', gb.MISSING))}", where)


def iter_channels(doc, buffers, where, warnings: list, *, cache_size: int | None = None,
                  stored_float: bool = False):
    """Yield a :class:`RotationChannel` per rotation channel of ``doc``, in document order,
    each decoded when reached (file-level problems are appended to ``warnings``).

    Key times of an input accessor shared by several channels are decoded once and shared.
    Every animation, channel and sampler must be an object (the writer walks them all);
    rotation channels' fields, samplers and accessors are checked as they are read.
    ``stored_float``: FLOAT outputs of LINEAR/STEP samplers are handed over as their stored
    float32 array (read-only, no float64 copy; the stream path's clean keeps them float32)."""
    cache = _AccessorCache(doc, buffers, where, cache_size)
    nodes = doc.get("nodes") or []
    for a, anim in enumerate(doc.get("animations") or []):
        aptr = f"animations[{a}]"
        gb.want_object(anim, aptr, where)
        samplers = gb.want_array(anim.get("samplers", []), f"{aptr}.samplers", where)
        for s, smp in enumerate(samplers):
            gb.want_object(smp, f"{aptr}.samplers[{s}]", where)
        for c, ch in enumerate(gb.want_array(anim.get("channels", []), f"{aptr}.channels",
                                             where)):
            cptr = f"{aptr}.channels[{c}]"
            gb.want_object(ch, cptr, where)
            tgt = gb.want_object(ch.get("target", gb.MISSING), f"{cptr}.target", where)
            if "node" not in tgt and "id" in tgt:
                raise FormatError(f"{cptr}: channel target uses the legacy glTF 1.0 key \"id\" "
                                  f"instead of \"node\"; not valid glTF 2.0", path=where)
            path = tgt.get("path", gb.MISSING)
            if type(path) is not str:
                raise gb.bad(f"{cptr}.target.path", f"expected a string, got {gb.show(path)}",
                             where)
            if path == POINTER:
                found = _pointer_target(doc, tgt, cptr, where)
                if found is None:
                    continue      # not a rotation: left alone, not reported
                kind, node, pointer = found
                target = (channel_target(doc, a, c, node) if kind == QUAT
                          else f'animations[{a}].channels[{c}] (pointer "{pointer}")')
                with context(target=target):
                    s = gb.want_index(ch, "sampler", cptr, len(samplers), "sampler", where,
                                      where=aptr)
                    channel = _read_channel(doc, samplers[s], a, c, s, node, target, cache,
                                            where, kind=kind, pointer=pointer,
                                            stored_float=stored_float)
                if channel is None:
                    warnings.append(Problem(UNSUPPORTED, target, 1, message=(
                        "CUBICSPLINE texture-transform rotation; left unchanged")))
                    continue
                yield channel
                continue
            if path != "rotation":
                continue
            if "node" not in tgt:
                warnings.append(Problem(UNSUPPORTED, f"{cptr} (no node)", 1, message=(
                    "rotation channel without a target node (extension target); left unchanged")))
                continue
            node = gb.want_index(tgt, "node", f"{cptr}.target", len(nodes), "node", where,
                                 label="target node")
            gb.want_object(nodes[node], f"nodes[{node}]", where)
            target = channel_target(doc, a, c, node)
            with context(target=target):
                s = gb.want_index(ch, "sampler", cptr, len(samplers), "sampler", where,
                                  where=aptr)
                channel = _read_channel(doc, samplers[s], a, c, s, node, target, cache, where,
                                        stored_float=stored_float)
            yield channel


#: ``target.path`` of KHR_animation_pointer channels; the kinds of pointer rotclean reads
POINTER = "pointer"
QUAT, ANGLE = "quat", "angle"
_NODE_ROTATION = re.compile(r"^/nodes/(0|[1-9][0-9]*)/rotation$")
_TEXTURE_ROTATION = "/extensions/KHR_texture_transform/rotation"


def _pointer_target(doc, tgt, cptr, where):
    """``(kind, node, pointer)`` of a KHR_animation_pointer channel that animates a rotation:
    ``/nodes/N/rotation`` (a quaternion, ``kind`` QUAT) or ``.../KHR_texture_transform/
    rotation`` (an angle in radians, ``kind`` ANGLE, ``node`` None); ``None`` for any other
    pointer (left alone)."""
    exts = tgt.get("extensions")
    ext = exts.get("KHR_animation_pointer") if type(exts) is dict else None
    pointer = ext.get("pointer") if type(ext) is dict else None
    if type(pointer) is not str:
        return None
    m = _NODE_ROTATION.match(pointer)
    if m:
        nodes = doc.get("nodes") or []
        node = int(m[1])
        if node >= len(nodes):
            raise gb.bad(f"{cptr}.target.extensions.KHR_animation_pointer.pointer",
                         f"{gb.show(pointer)}: node {node} out of range (the file has "
                         f"{len(nodes)} nodes)", where)
        gb.want_object(nodes[node], f"nodes[{node}]", where)
        return QUAT, node, pointer
    if pointer.endswith(_TEXTURE_ROTATION):
        return ANGLE, None, pointer
    return None


def _check_angle_accessor(acc: dict, i: int, where) -> None:
    """A texture-transform rotation output is FLOAT SCALAR (radians)."""
    for key, want in (("componentType", gb.FLOAT), ("type", "SCALAR")):
        if acc[key] != want:
            shown = gb.component_name(acc[key]) if key == "componentType" else gb.show(acc[key])
            raise gb.bad(f"accessors[{i}].{key}", f"{shown} is not allowed for a texture "
                         f"rotation output (FLOAT SCALAR, radians)", where)


def _read_channel(doc, sampler, a, c, s, node, target, cache, where, *, kind=QUAT,
                  pointer=None, stored_float=False) -> RotationChannel | None:
    sptr = f"animations[{a}].samplers[{s}]"
    interp = sampler.get("interpolation", LINEAR)
    if type(interp) is not str or interp not in INTERPOLATIONS:
        raise gb.bad(f"{sptr}.interpolation", f'expected "LINEAR", "STEP" or "CUBICSPLINE", '
                     f"got {gb.show(interp)}", where)
    if kind == ANGLE and interp == CUBICSPLINE:
        return None
    n_acc = len(doc.get("accessors") or [])
    ia = gb.want_index(sampler, "input", sptr, n_acc, "accessor", where, label="accessor index")
    oa = gb.want_index(sampler, "output", sptr, n_acc, "accessor", where,
                       label="accessor index")
    tentry = cache.get(ia, f"{sptr}.input", lambda acc: _check_times_accessor(acc, ia, where))
    traw = tentry[0]
    check = _check_rotation_accessor if kind == QUAT else _check_angle_accessor
    vraw, vacc = cache.get(oa, f"{sptr}.output", lambda acc: check(acc, oa, where))[:2]
    ctype, norm = vacc["componentType"], vacc.get("normalized", False)
    n = traw.shape[0]
    per_key = 3 if interp == CUBICSPLINE else 1
    if vraw.shape[0] != n * per_key:
        raise gb.bad(f"{sptr}.output", f"{n} input times need {n * per_key} output values "
                     f"for {interp}, accessors[{oa}] has {vraw.shape[0]}", where)
    times = cache.times(tentry)
    if n and times.min() < 0:  # glTF 2.0 3.11: time[0] >= 0 (NaN is refused by clean)
        i = int(np.argmax(times < 0))
        raise ChannelDataError(f"negative key time {times[i]:g} s at key {i}; glTF key times "
                               f"must be >= 0", path=where, target=target)
    if stored_float and kind == QUAT and ctype == gb.FLOAT and interp != CUBICSPLINE:
        vals = vraw.astype(np.float32, copy=vraw.flags.writeable)   # the stored float32
    else:
        vals = gb.decode(vraw, ctype, norm)
    tin = tout = None
    if interp == CUBICSPLINE:
        v3 = vals.reshape(n, 3, vals.shape[1])
        tin, vals, tout = (np.ascontiguousarray(v3[:, k]) for k in range(3))
    for arr in (vals, tin, tout):  # fresh arrays: the channel shares them instead of copying
        if arr is not None:
            arr.setflags(write=False)
    meta = {"component_type": ctype, "normalized": norm, "input_accessor": ia,
            "output_accessor": oa, "animation": a, "channel": c, "sampler": s, "node": node,
            "precision": gb.storage_precision(ctype, norm), "default_fps": 30.0}
    if pointer is not None:
        meta["pointer"] = pointer
    if kind == ANGLE:   # a single-axis Euler channel (the texture's rotation angle)
        return RotationChannel(target=target, times=times, values=vals, representation=EULER,
                               order="z", interpolation=interp, key=(a, c), meta=meta)
    return RotationChannel(target=target, times=times, values=vals, representation=QUAT_REPR,
                           interpolation=interp, in_tangents=tin, out_tangents=tout,
                           key=(a, c), meta=meta)
