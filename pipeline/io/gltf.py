"""glTF 2.0 (``.gltf`` + ``.bin``, data-URI ``.gltf``, ``.glb``): rotation channels in and out.

Reading parses the JSON once (the GLB container is split here, zero-copy), loads every buffer
(refusing URIs that leave the asset's folder) and decodes each ``rotation`` channel's sampler
with ``np.frombuffer``: LINEAR, STEP and CUBICSPLINE (in-tangent, value, out-tangent triples),
float or normalized (u)byte/(u)short outputs, sparse accessors, strided views.

The returned :class:`GltfAsset` keeps the **original JSON document** (``asset.doc``) and the
buffers next to ``asset.native`` (a ``pygltflib.GLTF2`` view of the same document). Writing
starts from the original JSON, so properties pygltflib does not model (unknown extensions'
content, extra keys) survive byte for byte in meaning. Only channels in
``asset.changed_channels()`` are written back:

* a changed sampler gets new output (and, when its times changed, input) accessor data;
  a sampler shared by channels that now differ is split, an accessor shared by users that now
  need different data is split (the ones keeping the old data keep the old accessor);
* outputs keep their componentType (normalized integers are re-quantized) unless
  ``options.output_float``; inputs get ``min``/``max``; new views have no ``byteStride``;
* buffer views that only the old data used are dropped and their buffer compacted (kept
  views keep their offset modulo 16, so every alignment survives); accessor indices are stable;
* ``.glb`` stays GLB (BIN chunk written from memoryviews, never joined), external ``.bin``
  buffers are written next to the output (named after it unless writing in place), data-URI
  buffers stay embedded. The output and its ``.bin`` files are written atomically together.

The generator string in ``asset.generator`` is left as it was.

Validation: every JSON field the reader or writer uses (animations, their channels, targets
and samplers, the accessors of rotation samplers with their bufferViews, buffers and sparse
parts, and the views the writer moves) is checked once per object where it is read; a bad one
raises a :class:`FormatError` naming the file, the channel being read and the field as a
JSON-pointer style path: ``x.glb: animations[0].channels[1] (node "arm"):
accessors[4].componentType: 5125 (UNSIGNED_INT) is not allowed for rotation output (...)``.
Fields rotclean does not use (other channels' samplers, meshes, materials) are not judged.

Streaming (:func:`stream_file`, what ``pipeline.clean_file`` uses for glTF): the same output
without holding an :class:`Asset`: the input is memory-mapped, channels come one at a time
from :func:`iter_channels`, each cleaned channel is encoded into its stored component type at
once and its float64 arrays dropped; the plan and the writer are the ones ``write`` uses.
"""
from __future__ import annotations

import base64
import copy
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from pathlib import PurePosixPath
from urllib.parse import quote, unquote

import numpy as np

from ..asset import Asset
from ..core.problems import Problem, UNSUPPORTED, WARNING
from ..errors import (ChannelDataError, FormatError, RotcleanError, RotcleanIOError,
                      UnsupportedError)
from ..model import CUBICSPLINE, INTERPOLATIONS, LINEAR, QUAT, RotationChannel
from ..options import DEFAULTS, CleanOptions
from . import gltf_binary as gb
from .atomic import atomic_outputs, _oserror

SUFFIXES = (".gltf", ".glb")
FORMAT = "gltf"
ROTATION_OUTPUT_TYPES = (gb.FLOAT, gb.BYTE, gb.UNSIGNED_BYTE, gb.SHORT, gb.UNSIGNED_SHORT)

__all__ = ["SUFFIXES", "GltfAsset", "read", "from_gltf", "apply", "write", "to_bytes",
           "stream_file", "iter_channels", "channel_target"]


@dataclass(repr=False)
class GltfAsset(Asset):
    """An :class:`Asset` that also holds the original glTF JSON and buffer bytes."""
    doc: dict = field(default_factory=dict)          # the JSON document as read (never mutated)
    buffers: list = field(default_factory=list)      # bytes/memoryview per buffer index
    container: str = "gltf"                          # "glb" or "gltf" (the source's layout)
    native_json: str | None = field(default=None, repr=False)  # text ``native`` is built from


def _get_native(self):
    """``pygltflib.GLTF2`` of the document, parsed on first use (pygltflib is slow to import
    and to parse: the CLI never needs it)."""
    obj = self.__dict__.get("_native_obj")
    if obj is None and self.__dict__.get("native_json") is not None:
        obj = _native(self.native_json, self.path)
        self.__dict__["_native_obj"] = obj
    return obj


def _set_native(self, value):
    self.__dict__["_native_obj"] = value


GltfAsset.native = property(_get_native, _set_native)


# ============================================================================= reading
def read(path) -> GltfAsset:
    """Read every rotation channel of a ``.gltf``/``.glb`` file."""
    path = Path(path)
    doc, buffers, container, json_chunk = _open(path)
    asset = _build(doc, buffers, path, None, container=container)
    asset.native_json = bytes(json_chunk).decode("utf-8-sig")
    return asset


def _open(path: Path, *, mapped: bool = False):
    """``(doc, buffers, container, json chunk)`` of a glTF file; with ``mapped`` the file and
    its external buffers are memory-mapped read-only instead of read into memory."""
    if not path.is_file():
        raise RotcleanIOError("no such file" if not path.exists() else "not a file", path=path)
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
    out = []
    for i, buf in enumerate(doc.get("buffers") or []):
        what = f"buffers[{i}]"
        gb.want_object(buf, what, path)
        length = gb.want_int(buf, "byteLength", what, path, minimum=1)
        uri = buf.get("uri", gb.MISSING)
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


def iter_channels(doc, buffers, where, warnings: list, *, cache_size: int | None = None):
    """Yield a :class:`RotationChannel` per rotation channel of ``doc``, in document order,
    each decoded when reached (file-level problems are appended to ``warnings``).

    Key times of an input accessor shared by several channels are decoded once and shared.
    Every animation, channel and sampler must be an object (the writer walks them all);
    rotation channels' fields, samplers and accessors are checked as they are read."""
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
            if path != "rotation":
                continue
            if "node" not in tgt:
                warnings.append(Problem(UNSUPPORTED, f"{cptr} (no node)", 1, WARNING,
                                        "rotation channel without a target node (extension "
                                        "target); left unchanged", fixable=False))
                continue
            node = gb.want_index(tgt, "node", f"{cptr}.target", len(nodes), "node", where,
                                 label="target node")
            gb.want_object(nodes[node], f"nodes[{node}]", where)
            target = channel_target(doc, a, c, node)
            try:
                s = gb.want_index(ch, "sampler", cptr, len(samplers), "sampler", where,
                                  where=aptr)
                channel = _read_channel(doc, samplers[s], a, c, s, node, target, cache, where)
            except RotcleanError as exc:
                if exc.target is None:
                    exc.target = target
                    exc.args = (str(exc),)
                raise
            yield channel


def _read_channel(doc, sampler, a, c, s, node, target, cache, where) -> RotationChannel:
    sptr = f"animations[{a}].samplers[{s}]"
    interp = sampler.get("interpolation", LINEAR)
    if type(interp) is not str or interp not in INTERPOLATIONS:
        raise gb.bad(f"{sptr}.interpolation", f'expected "LINEAR", "STEP" or "CUBICSPLINE", '
                     f"got {gb.show(interp)}", where)
    n_acc = len(doc.get("accessors") or [])
    ia = gb.want_index(sampler, "input", sptr, n_acc, "accessor", where, label="accessor index")
    oa = gb.want_index(sampler, "output", sptr, n_acc, "accessor", where,
                       label="accessor index")
    tentry = cache.get(ia, f"{sptr}.input", lambda acc: _check_times_accessor(acc, ia, where))
    traw = tentry[0]
    vraw, vacc = cache.get(oa, f"{sptr}.output",
                           lambda acc: _check_rotation_accessor(acc, oa, where))[:2]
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
    vals = gb.decode(vraw, ctype, norm)
    tin = tout = None
    if interp == CUBICSPLINE:
        v3 = vals.reshape(n, 3, 4)
        tin, vals, tout = (np.ascontiguousarray(v3[:, k]) for k in range(3))
    for arr in (vals, tin, tout):  # fresh arrays: the channel shares them instead of copying
        if arr is not None:
            arr.setflags(write=False)
    meta = {"component_type": ctype, "normalized": norm, "input_accessor": ia,
            "output_accessor": oa, "animation": a, "channel": c, "sampler": s, "node": node,
            "precision": gb.storage_precision(ctype, norm), "default_fps": 30.0}
    return RotationChannel(target=target, times=times, values=vals, representation=QUAT,
                           interpolation=interp, in_tangents=tin, out_tangents=tout,
                           key=(a, c), meta=meta)


# ============================================================================= planning
def _partition(items, same):
    """Group ``(ref, value)`` pairs into classes of equal values, in first-seen order."""
    classes: list[tuple[Any, list]] = []
    for ref, val in items:
        for rep, refs in classes:
            if same(rep, val):
                refs.append(ref)
                break
        else:
            classes.append((val, [ref]))
    return classes


class _Payload:
    """New accessor data in its stored component type: either encoded when written, from
    ``build()`` (float64 values; so a big asset's new outputs never all sit in memory at
    once), or already encoded (``encoded``, the streaming path)."""
    __slots__ = ("build", "encoded", "ctype", "norm", "count", "ncomp", "nbytes")

    def __init__(self, build, ctype, norm, count, ncomp, *, encoded=None):
        self.build, self.ctype, self.norm, self.count, self.ncomp = build, ctype, norm, count, ncomp
        self.encoded = encoded
        self.nbytes = int(count * ncomp * gb.DTYPES[ctype].itemsize)

    def array(self) -> np.ndarray:
        if self.encoded is not None:
            return self.encoded
        return gb.encode(self.build(), self.ctype, self.norm).reshape(self.count, self.ncomp)

    def encode_now(self) -> "_Payload":
        """The same payload holding its encoded array (the float64 source can be dropped)."""
        return _Payload(None, self.ctype, self.norm, self.count, self.ncomp,
                        encoded=self.array())


def _same_payload(p: "_Payload | None", q: "_Payload | None") -> bool:
    if p is None or q is None:
        return p is q
    return p is q or (p.ctype == q.ctype and p.norm == q.norm and p.count == q.count
                      and np.array_equal(p.array(), q.array()))


@dataclass(eq=False)
class _Change:
    """What a changed channel writes: its interpolation and new accessor data (``input``
    is ``None`` when the key times did not change)."""
    interpolation: str
    output: _Payload
    input: _Payload | None


def _same_change(x: _Change | None, y: _Change | None) -> bool:
    if x is None or y is None:
        return x is y
    return x is y or (x.interpolation == y.interpolation and _same_payload(x.output, y.output)
                      and _same_payload(x.input, y.input))


def _change(ch: RotationChannel, orig: RotationChannel, options: CleanOptions,
            where) -> _Change:
    """The accessor data ``ch`` (a cleaned ``orig``) needs, encoded lazily."""
    ctype, norm = orig.meta["component_type"], orig.meta["normalized"]
    if options.output_float or ctype == gb.FLOAT:
        ctype, norm = gb.FLOAT, False
    if ch.interpolation == CUBICSPLINE:
        def build(ch=ch):
            return np.stack([ch.in_tangents, ch.values, ch.out_tangents], axis=1).reshape(-1, 4)
        count = 3 * ch.num_keys
    else:
        def build(ch=ch):
            return ch.values
        count = ch.num_keys
    output = _Payload(build, ctype, norm, count, 4)
    inp = None
    if not (ch.times is orig.times or (ch.times.shape == orig.times.shape
                                       and np.array_equal(ch.times, orig.times))):
        t32 = np.ascontiguousarray(ch.times, dtype="<f4")
        if t32.size > 1 and not np.all(np.diff(t32) > 0):
            i = int(np.argmax(np.diff(t32) <= 0)) + 1
            raise ChannelDataError(f"key times are not strictly increasing once stored as "
                                   f"float32 (key {i}, t={ch.times[i]!r})", path=where,
                                   target=ch.target)
        inp = _Payload(None, gb.FLOAT, False, t32.size, 1, encoded=t32.reshape(-1, 1))
    return _Change(ch.interpolation, output, inp)


def _chunk(piece):
    """A buffer piece as a bytes-like object (encoding a pending :class:`_Payload`)."""
    return memoryview(piece.array()).cast("B") if isinstance(piece, _Payload) else piece


def _join(pieces) -> bytes:
    return b"".join(bytes(_chunk(p)) for p in pieces)


@dataclass
class _Plan:
    doc: dict                      # the new JSON document
    buffers: list                  # per buffer: list of pieces (bytes/memoryview) in order
    lengths: list                  # per buffer: total byte length
    changed_buffers: set           # buffer indices whose bytes changed


def _plan_asset(asset: GltfAsset, options: CleanOptions = DEFAULTS) -> _Plan:
    """The plan for ``asset``'s changed channels (their new data encoded when written)."""
    where = asset.path if asset.path is not None else "<GLTF2>"
    changes = {c.key: _change(c, asset.original[c.key], options, where)
               for c in asset.changed_channels() if c.key in asset.original}
    members = [(ch.key, ch.meta) for ch in asset.original.values()]
    return _plan(asset.doc, asset.buffers, members, changes, where)


def _plan(src_doc: dict, src_buffers: list, members: list, changes: dict, where) -> _Plan:
    """The new document and buffer pieces (pure).

    ``members``: ``(key, meta)`` of every rotation channel as read; ``changes``: key ->
    :class:`_Change` of the channels that changed; ``where`` names the file in errors (a
    bufferView the reader did not use but the compaction must move is checked here)."""
    doc = src_doc
    if not changes:
        return _Plan(doc, [[b] for b in src_buffers], [len(b) for b in src_buffers], set())
    # the compaction below moves every view of a touched buffer: all must be sound
    src_views = src_doc.get("bufferViews") or []
    for v in range(len(src_views)):
        gb.view_range(src_views, src_buffers, v, where)
    doc = copy.deepcopy(doc)
    anims = doc["animations"]
    accessors = doc.setdefault("accessors", [])
    views = doc.setdefault("bufferViews", [])
    meta_of = dict(members)

    # 1. sampler groups: split samplers whose channels now differ
    groups: dict[tuple, list] = {}
    for key, meta in members:
        groups.setdefault((meta["animation"], meta["sampler"]), []).append(
            (key, changes.get(key)))
    rewrites = []  # (a, s, change, original channel's meta)
    for (a, s), group in groups.items():
        classes = _partition(group, _same_change)
        classes.sort(key=lambda cl: cl[0] is not None)  # the unchanged class keeps the sampler
        for k, (result, keys) in enumerate(classes):
            if result is None:
                continue
            sidx = s
            if k > 0:
                sidx = len(anims[a]["samplers"])
                anims[a]["samplers"].append(copy.deepcopy(anims[a]["samplers"][s]))
                for key in keys:
                    anims[key[0]]["channels"][key[1]]["sampler"] = sidx
            rewrites.append((a, sidx, result, meta_of[keys[0]]))

    # 2. payloads per (sampler, role)
    requests = []  # (accessor index, (a, s, role), encoded array, is_input)
    for a, s, change, meta in rewrites:
        anims[a]["samplers"][s]["interpolation"] = change.interpolation
        requests.append((meta["output_accessor"], (a, s, "output"), change.output, False))
        if change.input is not None:
            requests.append((meta["input_accessor"], (a, s, "input"), change.input, True))

    # 3. accessor users: every sampler reference + mesh/skin/other references
    users: dict[int, int] = {}
    for anim in anims:
        for smp in anim.get("samplers") or []:
            for role in ("input", "output"):
                if type(smp.get(role)) is int:
                    users[smp[role]] = users.get(smp[role], 0) + 1
    for i in _non_animation_accessor_refs(doc):
        users[i] = users.get(i, 0) + 1

    by_acc: dict[int, list] = {}
    for acc_i, ref, payload, is_input in requests:
        by_acc.setdefault(acc_i, []).append((ref, (payload, is_input)))
    new_data: dict[int, _Payload] = {}   # new view index -> data
    for acc_i, reqs in by_acc.items():
        classes = _partition(reqs, lambda p, q: _same_payload(p[0], q[0]))
        in_place = len(reqs) == users.get(acc_i, 0)
        old = accessors[acc_i]
        for k, ((payload, is_input), refs) in enumerate(classes):
            ctype, norm = payload.ctype, payload.norm
            buf = _buffer_of(doc, old)
            vidx = len(views)
            views.append({"buffer": buf, "byteLength": payload.nbytes})
            new_data[vidx] = payload
            new = {key: v for key, v in old.items() if key not in (
                "bufferView", "byteOffset", "sparse", "min", "max", "count", "componentType",
                "normalized")}
            new.update(bufferView=vidx, componentType=ctype, count=payload.count)
            if norm:
                new["normalized"] = True
            if is_input or "min" in old or "max" in old:
                arr, conv = payload.array(), (float if ctype == gb.FLOAT else int)
                new["min"] = [conv(x) for x in arr.min(axis=0)]
                new["max"] = [conv(x) for x in arr.max(axis=0)]
                del arr
            if k == 0 and in_place:
                accessors[acc_i] = new
                target_i = acc_i
            else:
                target_i = len(accessors)
                accessors.append(new)
            for a, s, role in refs:
                anims[a]["samplers"][s][role] = target_i

    # 4. drop views that only old animation data used, compact their buffers
    live_before = set(_view_refs(src_doc))
    live_after = set(_view_refs(doc))
    dead = {v for v in live_before - live_after if 0 <= v < len(src_views)}
    touched = {views[v]["buffer"] for v in dead} | {views[v]["buffer"] for v in new_data}
    keep = [v for v in range(len(views)) if v not in dead]
    remap = {old: new for new, old in enumerate(keep)}
    _remap_view_refs(doc, remap)
    doc["bufferViews"] = [views[v] for v in keep]

    pieces, lengths = [], []
    for b, data in enumerate(src_buffers):
        if b not in touched:
            pieces.append([data])
            lengths.append(len(data))
            continue
        out, cursor = [], 0

        def put(chunk, start):
            nonlocal cursor
            if start > cursor:
                out.append(bytes(start - cursor))
            out.append(chunk)
            cursor = start + (chunk.nbytes if isinstance(chunk, _Payload) else len(chunk))

        old_views = [(v, views[v]) for v in keep if views[v]["buffer"] == b and v not in new_data]
        for lo, hi, members in _merge_ranges(old_views):
            start = _align(cursor, 16) + lo % 16
            put(data[lo:hi], start)
            for v in members:
                views[v]["byteOffset"] = views[v].get("byteOffset", 0) - lo + start
        for v in keep:
            if v in new_data and views[v]["buffer"] == b:
                start = _align(cursor, 4)
                put(new_data[v], start)
                views[v]["byteOffset"] = start
        for v in keep:
            if views[v].get("byteOffset") == 0:
                del views[v]["byteOffset"]
        pieces.append(out)
        lengths.append(cursor)
        doc["buffers"][b]["byteLength"] = cursor
    return _Plan(doc, pieces, lengths, touched)


def _align(n: int, k: int) -> int:
    return n + (-n % k)


def _merge_ranges(views):
    """Merge the byte ranges of ``[(index, view)]`` into ``[(lo, hi, [indices])]``."""
    rng = sorted(((v.get("byteOffset", 0), v.get("byteOffset", 0) + v["byteLength"], i)
                  for i, v in views))
    out = []
    for lo, hi, i in rng:
        if out and lo <= out[-1][1]:
            out[-1][1] = max(out[-1][1], hi)
            out[-1][2].append(i)
        else:
            out.append([lo, hi, [i]])
    return out


def _buffer_of(doc, acc) -> int:
    views = doc.get("bufferViews") or []
    for v in (acc.get("bufferView"), (acc.get("sparse") or {}).get("values", {}).get("bufferView")):
        if isinstance(v, int) and 0 <= v < len(views):
            return views[v].get("buffer", 0)
    if not doc.get("buffers"):
        doc["buffers"] = [{"byteLength": 1}]
    return 0


def _walk(obj, fn, key=None):
    if isinstance(obj, dict):
        for k, v in obj.items():
            if fn(obj, k, v) is None:
                _walk(v, fn, k)
    elif isinstance(obj, list):
        for v in obj:
            _walk(v, fn, key)


def _view_refs(doc):
    """Every ``bufferView`` index referenced anywhere (accessors, sparse, images, extensions)."""
    refs = []

    def fn(parent, k, v):
        if k == "bufferView" and isinstance(v, int) and not isinstance(v, bool):
            refs.append(v)
    for key, val in doc.items():
        if key != "bufferViews":
            _walk(val, fn)
    return refs


def _remap_view_refs(doc, remap):
    def fn(parent, k, v):
        if k == "bufferView" and isinstance(v, int) and not isinstance(v, bool) and v in remap:
            parent[k] = remap[v]
    for key, val in doc.items():
        if key != "bufferViews":
            _walk(val, fn)


def _objects(value) -> list:
    """The objects of a JSON array (nothing when ``value`` is not an array)."""
    return [x for x in value if type(x) is dict] if type(value) is list else []


def _non_animation_accessor_refs(doc):
    """Accessor indices used by meshes and skins (anything but samplers). Only counts users
    (so a shared accessor is split, not rewritten): a malformed mesh or skin part holds no
    reference and is skipped, the writer leaves it as it was."""
    refs = []
    for mesh in _objects(doc.get("meshes")):
        for prim in _objects(mesh.get("primitives")):
            attrs = prim.get("attributes")
            if type(attrs) is dict:
                refs.extend(attrs.values())
            refs.extend(x for t in _objects(prim.get("targets")) for x in t.values())
            refs.append(prim.get("indices"))
    for skin in _objects(doc.get("skins")):
        refs.append(skin.get("inverseBindMatrices"))
    return [r for r in refs if type(r) is int]


# ============================================================================= writing
def apply(asset: GltfAsset, *, options: CleanOptions = DEFAULTS) -> None:
    """Put the changed channels back into ``asset.native`` (a ``pygltflib.GLTF2``) in memory:
    accessors, bufferViews, buffers and animations are replaced; for an asset from
    :func:`from_gltf` the GLB blob and data-URI buffers are updated too. Idempotent."""
    plan = _plan_asset(asset, options)
    native = asset.native
    if native is None or not plan.changed_buffers and plan.doc is asset.doc:
        return
    import pygltflib
    new = pygltflib.GLTF2.from_json(json.dumps(plan.doc))
    for name in ("accessors", "bufferViews", "buffers", "animations"):
        setattr(native, name, getattr(new, name))
    for b in plan.changed_buffers:
        data = _join(plan.buffers[b])
        uri = plan.doc["buffers"][b].get("uri")
        if uri is None:
            native.set_binary_blob(data)
        elif gb.is_data_uri(uri):
            native.buffers[b].uri = gb.data_uri_prefix(uri) + base64.b64encode(data).decode("ascii")


def _json_bytes(doc, *, pretty: bool) -> bytes:
    if pretty:
        return (json.dumps(doc, indent=2, ensure_ascii=False) + "\n").encode("utf-8")
    return json.dumps(doc, separators=(",", ":"), ensure_ascii=False).encode("utf-8")


def _layout(asset: GltfAsset, plan: _Plan, dst: Path):
    """Decide where each buffer goes: ``("glb",)``, ``("data", prefix)`` or ``("file", uri)``;
    returns (layout list, new doc with buffer URIs set)."""
    doc = plan.doc if plan.doc is not asset.doc else copy.deepcopy(asset.doc)
    glb = dst.suffix.lower() == ".glb"
    in_place = asset.path is not None and Path(asset.path).resolve() == dst.resolve()

    def as_file(i, uri):
        return (uri is None and not (glb and i == 0)) or (uri is not None and not gb.is_data_uri(uri))
    files = [i for i, b in enumerate(doc.get("buffers") or []) if as_file(i, b.get("uri"))]
    layout = []
    for i, buf in enumerate(doc.get("buffers") or []):
        uri = buf.get("uri")
        if uri is None and glb and i == 0:
            layout.append(("glb",))
        elif uri is not None and gb.is_data_uri(uri):
            layout.append(("data", gb.data_uri_prefix(uri)))
        else:
            if in_place and uri is not None:
                name = uri
            else:
                name = quote(f"{dst.stem}.bin" if len(files) == 1 else f"{dst.stem}_{i}.bin")
            buf["uri"] = name
            layout.append(("file", name))
    return layout, doc


def to_bytes(asset: GltfAsset, dst_suffix: str = ".glb", *, options: CleanOptions = DEFAULTS):
    """The file bytes ``write`` would produce for a self-contained output (GLB or data-URI
    ``.gltf``); external buffers are not allowed here."""
    plan = _plan_asset(asset, options)
    return _join(_file_pieces(asset, plan, Path("x" + dst_suffix), embed=True)[0])


def _file_pieces(asset, plan, dst: Path, *, embed=False):
    layout, doc = _layout(asset, plan, dst)
    side = []  # (file name, pieces)
    bin_pieces, bin_len = None, 0
    for i, kind in enumerate(layout):
        if kind[0] == "glb":
            bin_pieces, bin_len = plan.buffers[i], plan.lengths[i]
        elif kind[0] == "data" or embed:
            prefix = kind[1] if kind[0] == "data" else "data:application/octet-stream;base64,"
            data = _join(plan.buffers[i])
            doc["buffers"][i]["uri"] = prefix + base64.b64encode(data).decode("ascii")
        else:
            side.append((kind[1], plan.buffers[i]))
    if dst.suffix.lower() == ".glb":
        main = gb.glb_pieces(_json_bytes(doc, pretty=False), bin_pieces, bin_len)
    else:
        main = [_json_bytes(doc, pretty=True)]
    return main, side


def write(asset: GltfAsset, dst, *, overwrite: bool = False,
          options: CleanOptions = DEFAULTS) -> None:
    """Write ``asset`` to ``dst`` (``.gltf`` or ``.glb``), atomically with its ``.bin`` files."""
    dst = Path(dst)
    if dst.suffix.lower() not in SUFFIXES:
        raise UnsupportedError(f"cannot write glTF to a {dst.suffix or 'suffix-less'} file; "
                               f"use .gltf or .glb", path=dst)
    if not isinstance(asset, GltfAsset):
        raise UnsupportedError("not a glTF asset (read it with pipeline.io.gltf)", path=dst)
    _write(asset, _plan_asset(asset, options), dst, overwrite=overwrite)


def _external_images(asset: GltfAsset, dst: Path) -> list[tuple[str, Path]]:
    """Relative image files the output must carry along: ``(uri, source file)`` for every
    ``images[i].uri`` that is not a data URI, when ``dst`` is in another folder than the
    input (same folder: the references already resolve). URIs are checked like buffer URIs:
    nothing outside the asset's folder is ever read."""
    if asset.path is None:
        return []
    src_dir = Path(asset.path).resolve().parent
    if dst.resolve().parent == src_dir:
        return []
    out, seen = [], set()
    for i, img in enumerate(asset.doc.get("images") or []):   # an array (_check_doc)
        gb.want_object(img, f"images[{i}]", asset.path)
        uri = img.get("uri", gb.MISSING)
        if uri is gb.MISSING:
            continue     # in a bufferView
        if type(uri) is not str:
            raise gb.bad(f"images[{i}].uri", f"expected a string, got {gb.show(uri)}",
                         asset.path)
        if gb.is_data_uri(uri) or uri in seen:
            continue
        seen.add(uri)
        full = gb.resolve_uri(uri, src_dir, asset.path, f"images[{i}]")
        if not full.is_file():
            raise RotcleanIOError(f"images[{i}]: file {uri!r} not found next to the input; "
                                  f"cannot carry it to the output folder", path=asset.path)
        out.append((uri, full))
    return out


def _write(asset: GltfAsset, plan: _Plan, dst: Path, *, overwrite: bool) -> None:
    main, side = _file_pieces(asset, plan, dst)
    # textures referenced by relative URI are copied next to an output in another folder, so
    # the written file's references resolve; an identical copy already there is kept
    for uri, full in _external_images(asset, dst):
        target = dst.parent / Path(*PurePosixPath(unquote(uri).replace("\\", "/")).parts)
        data = gb.read_file_bytes(full, asset.path, "image")
        if target.exists() and target.read_bytes() == data:
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        side.append((uri, [data]))
    targets = [dst.parent / Path(*PurePosixPath(unquote(name)).parts) for name, _ in side] + [dst]
    with atomic_outputs(targets, overwrite=overwrite) as tmps:
        for tmp, pieces in zip(tmps, [p for _, p in side] + [main]):
            try:
                with open(tmp, "wb") as f:
                    for p in pieces:
                        f.write(_chunk(p))
            except OSError as exc:
                raise _oserror(exc, dst) from exc


# ============================================================================= streaming
#: drop the input's resident mapped pages after about this many bytes have been decoded
_RELEASE_EVERY = 32 << 20


def stream_file(src, dst, fn, *, overwrite: bool = False,
                options: CleanOptions = DEFAULTS) -> list[Problem]:
    """Read ``src``, pass each rotation channel through ``fn`` and write the result to ``dst``
    (``None``: everything but the write, a dry run); returns the file-level warnings.

    ``fn(channel) -> channel`` returns the same object when nothing changed (as
    ``clean_channel`` does). The output is the file ``write(asset, dst)`` gives after
    ``read`` + replacing each channel by ``fn(channel)``, but only one channel is decoded
    (float64) at a time: the input is memory-mapped, each changed channel is encoded into
    its stored component type as soon as ``fn`` returns, and its float64 arrays dropped.
    Peak memory is about the input's animation data once (plus the mapped pages in use),
    not three float64 copies of it."""
    src = Path(src)
    if dst is not None:
        dst = Path(dst)
        if dst.suffix.lower() not in SUFFIXES:
            raise UnsupportedError(f"cannot write glTF to a {dst.suffix or 'suffix-less'} "
                                   f"file; use .gltf or .glb", path=dst)
    doc, buffers, container, _ = _open(src, mapped=True)
    warnings: list[Problem] = []
    members, changes = [], {}
    mapped = 0  # bytes of mapped input decoded since its pages were last released
    for ch in iter_channels(doc, buffers, src, warnings, cache_size=4):
        new = fn(ch)
        members.append((ch.key, ch.meta))
        if new is not ch:
            change = _change(new, ch, options, src)
            change.output = change.output.encode_now()
            changes[ch.key] = change
        mapped += ch.values.nbytes * (3 if ch.in_tangents is not None else 1)
        ch = new = None
        if mapped >= _RELEASE_EVERY:  # decoded pages are not needed again (kept views are
            mapped = 0                # re-read from the page cache when written)
            for b in buffers:
                gb.release_pages(b)
    plan = _plan(doc, buffers, members, changes, src)
    if dst is not None:
        asset = GltfAsset(path=src, format=FORMAT, channels=[], doc=doc, buffers=buffers,
                          container=container)
        _write(asset, plan, dst, overwrite=overwrite)
    return warnings
