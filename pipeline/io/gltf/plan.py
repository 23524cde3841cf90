"""glTF write planning: what the writer changes (samplers, accessors, views, buffers) for the
changed channels, and nothing else. See the package docstring."""
from __future__ import annotations

import copy
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...errors import ChannelDataError
from ...model import CUBICSPLINE, RotationChannel
from ...options import DEFAULTS, CleanOptions
from . import binary as gb
from . import meshopt
from .reader import GltfAsset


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


class Payload:
    """New accessor data in its stored component type: either encoded when written, from
    ``build()`` (float64 values; so a big asset's new outputs never all sit in memory at
    once), or already encoded (``encoded``, the streaming path).

    ``fill(out)``, when given, writes the same encoded data into ``out`` (``(count, ncomp)``
    of the stored dtype): the writer then builds each such payload in one reused buffer
    (:func:`write_chunks`) instead of a new array per payload."""
    __slots__ = ("build", "encoded", "ctype", "norm", "count", "ncomp", "nbytes", "fill")

    def __init__(self, build, ctype, norm, count, ncomp, *, encoded=None, fill=None):
        self.build, self.ctype, self.norm, self.count, self.ncomp = build, ctype, norm, count, ncomp
        self.encoded = encoded
        self.fill = fill
        self.nbytes = int(count * ncomp * gb.DTYPES[ctype].itemsize)

    def array(self) -> np.ndarray:
        if self.encoded is not None:
            return self.encoded
        return gb.encode(self.build(), self.ctype, self.norm).reshape(self.count, self.ncomp)

    def encode_now(self) -> "Payload":
        """The same payload holding its encoded array (the float64 source can be dropped)."""
        return Payload(None, self.ctype, self.norm, self.count, self.ncomp,
                        encoded=self.array())


def _same_payload(p: "Payload | None", q: "Payload | None") -> bool:
    if p is None or q is None:
        return p is q
    return p is q or (p.ctype == q.ctype and p.norm == q.norm and p.count == q.count
                      and np.array_equal(p.array(), q.array()))


class _Pack:
    """Several new payloads in one bufferView (4-byte aligned each): the data of re-timed
    channels, so the JSON does not get one view per accessor."""
    __slots__ = ("items", "nbytes")

    def __init__(self):
        self.items: list[tuple[int, Payload]] = []
        self.nbytes = 0

    def add(self, payload: Payload) -> int:
        offset = _align(self.nbytes, 4)
        self.items.append((offset, payload))
        self.nbytes = offset + payload.nbytes
        return offset


class _Share:
    """The accessors written for re-timed channels, by content: an accessor equal in every
    property but its place (componentType, type, count, normalized, min/max, name, extras...)
    and in its bytes is written once and used by every sampler that needs it."""

    def __init__(self):
        self._seen: dict[tuple, list[tuple[Payload, int]]] = {}

    #: elements of an accessor's data in its key (evenly spaced, both ends included)
    SAMPLES = 64

    @classmethod
    def key(cls, body: dict, payload: Payload) -> tuple:
        """The accessor's properties and a sample of its data: equal accessors have equal
        keys, and :meth:`find` compares the data of accessors with equal keys in full (a
        hash of the whole data cost 1 ms per 10^5-key output)."""
        flat = payload.array().reshape(-1)
        idx = np.linspace(0, flat.shape[0] - 1, min(cls.SAMPLES, flat.shape[0])).astype(np.intp)
        return (json.dumps(body, sort_keys=True), flat.shape[0], flat.dtype.str,
                flat[idx].tobytes())

    def find(self, key: tuple, payload: Payload) -> int | None:
        for other, index in self._seen.get(key, ()):
            if _same_payload(other, payload):
                return index
        return None

    def add(self, key: tuple, payload: Payload, index: int) -> None:
        self._seen.setdefault(key, []).append((payload, index))


@dataclass(eq=False)
class _Change:
    """What a changed channel writes: its interpolation and new accessor data (``input``
    is ``None`` when the key times did not change)."""
    interpolation: str
    output: Payload
    input: Payload | None


def _same_change(x: _Change | None, y: _Change | None) -> bool:
    if x is None or y is None:
        return x is y
    return x is y or (x.interpolation == y.interpolation and _same_payload(x.output, y.output)
                      and _same_payload(x.input, y.input))


def requantize(orig: RotationChannel, options: CleanOptions) -> bool:
    """Whether an unchanged channel is written anyway: ``output_float`` rewrites every
    quantized (normalized integer) rotation output as float."""
    return bool(options.output_float) and orig.meta.get("component_type") != gb.FLOAT


def change_for(ch: RotationChannel, orig: RotationChannel, options: CleanOptions,
            where) -> _Change:
    """The accessor data ``ch`` (a cleaned ``orig``) needs, encoded lazily."""
    ctype, norm = orig.meta["component_type"], orig.meta["normalized"]
    if options.output_float or ctype == gb.FLOAT:
        ctype, norm = gb.FLOAT, False
    ncomp = ch.values.shape[1]      # 4 (quaternion), 1 (texture-transform angle)
    if ch.interpolation == CUBICSPLINE:
        def build(ch=ch):
            return np.stack([ch.in_tangents, ch.values, ch.out_tangents],
                            axis=1).reshape(-1, ncomp)
        count = 3 * ch.num_keys
    else:
        def build(ch=ch):
            return ch.values
        count = ch.num_keys
    output = Payload(build, ctype, norm, count, ncomp)
    inp = None
    if not (ch.times is orig.times or (ch.times.shape == orig.times.shape
                                       and np.array_equal(ch.times, orig.times))):
        t32 = np.ascontiguousarray(ch.times, dtype="<f4")
        if t32.size > 1 and not np.all(np.diff(t32) > 0):
            i = int(np.argmax(np.diff(t32) <= 0)) + 1
            raise ChannelDataError(f"key times are not strictly increasing once stored as "
                                   f"float32 (key {i}, t={ch.times[i]!r})", path=where,
                                   target=ch.target)
        inp = Payload(None, gb.FLOAT, False, t32.size, 1, encoded=t32.reshape(-1, 1))
    return _Change(ch.interpolation, output, inp)


def chunk(piece):
    """A buffer piece as a bytes-like object (encoding a pending :class:`Payload`)."""
    return memoryview(piece.array()).cast("B") if isinstance(piece, Payload) else piece


#: bytes written between two requests to start writing the output back to disk
_WRITEBACK_EVERY = 32 << 20


def write_chunks(f, pieces) -> None:
    """Write the buffer ``pieces`` to the file ``f`` in order. A :class:`Payload` with a
    ``fill`` is built in a buffer reused from one such payload to the next (it is written
    before the next one is built, and never handed out): no new array, nor the page faults of
    a fresh one, per payload. The bytes are those of ``chunk(piece)``.

    For a real file, every :data:`_WRITEBACK_EVERY` bytes written start going to disk at once
    (``posix_fadvise(DONTNEED)`` starts the writeback of that range without waiting for it),
    so the atomic writer's fsync waits for the last part only, not for the whole file: 25 ms
    less wall time for a 160 MB glb."""
    scratch = None
    kick = _writeback_starter(f)
    for p in pieces:
        if isinstance(p, Payload) and p.fill is not None and p.encoded is None:
            dtype = gb.DTYPES[p.ctype]
            size = p.count * p.ncomp
            if scratch is None or scratch.dtype != dtype or scratch.size < size:
                scratch = np.empty(size, dtype)
            out = scratch[:size].reshape(p.count, p.ncomp)
            p.fill(out)
            data = memoryview(out).cast("B")
        else:
            data = chunk(p)
        f.write(data)
        if kick is not None:
            kick(memoryview(data).nbytes)


def _writeback_starter(f):
    """``kick(nbytes)`` to call after each write to ``f``; None when ``f`` is not an OS file
    or the platform has no ``posix_fadvise``."""
    import os
    if not hasattr(os, "posix_fadvise"):
        return None
    try:
        fd = f.fileno()
        start = f.tell()
    except (AttributeError, OSError, ValueError):
        return None
    state = [start, 0]          # start of the range not yet handed over, its length

    def kick(nbytes: int) -> None:
        state[1] += nbytes
        if state[1] >= _WRITEBACK_EVERY:
            f.flush()
            try:
                os.posix_fadvise(fd, state[0], state[1], os.POSIX_FADV_DONTNEED)
            except OSError:
                pass
            state[0] += state[1]
            state[1] = 0
    return kick


def join_pieces(pieces) -> bytes:
    return b"".join(bytes(chunk(p)) for p in pieces)


@dataclass
class Plan:
    doc: dict                      # the new JSON document
    buffers: list                  # per buffer: list of pieces (bytes/memoryview) in order
    lengths: list                  # per buffer: total byte length
    changed_buffers: set           # buffer indices whose bytes changed


def plan_asset(asset: GltfAsset, options: CleanOptions = DEFAULTS) -> Plan:
    """The plan for ``asset``'s changed channels (their new data encoded when written)."""
    where = asset.path if asset.path is not None else "<GLTF2>"
    changes = {c.key: change_for(c, asset.original[c.key], options, where)
               for c in asset.changed_channels() if c.key in asset.original}
    if options.output_float:   # every quantized rotation output, changed or not
        for c in asset.channels:
            if c.key not in changes and c.key in asset.original and requantize(c, options):
                changes[c.key] = change_for(c, asset.original[c.key], options, where)
    members = [(ch.key, ch.meta) for ch in asset.original.values()]
    return plan_changes(asset.doc, asset.buffers, members, changes, where)


def plan_changes(src_doc: dict, src_buffers: list, members: list, changes: dict, where) -> Plan:
    """The new document and buffer pieces (pure).

    ``members``: ``(key, meta)`` of every rotation channel as read; ``changes``: key ->
    :class:`_Change` of the channels that changed; ``where`` names the file in errors (a
    bufferView the reader did not use but the compaction must move is checked here).

    Accessors of re-timed channels (reduce, resample) that come out equal are written once
    (:class:`_Share`); source accessors no sampler uses then are dropped (see
    :func:`_drop_accessors`)."""
    return _plan(src_doc, src_buffers, members, changes, where, share=True)  # False: tests


def _kept(old: dict) -> dict:
    """The properties a rewritten accessor keeps from ``old`` (name, extras, type...)."""
    return {key: v for key, v in old.items() if key not in (
        "bufferView", "byteOffset", "sparse", "min", "max", "count", "componentType",
        "normalized")}


def _fields(payload: Payload, old: dict, is_input: bool) -> dict:
    """The properties a rewritten accessor gets from its data (min/max for inputs, and for
    outputs that had them)."""
    fields = dict(componentType=payload.ctype, count=payload.count)
    if payload.norm:
        fields["normalized"] = True
    if is_input or "min" in old or "max" in old:
        arr, conv = payload.array(), (float if payload.ctype == gb.FLOAT else int)
        fields["min"] = [conv(x) for x in arr.min(axis=0)]
        fields["max"] = [conv(x) for x in arr.max(axis=0)]
    return fields


def _plan(src_doc, src_buffers, members, changes, where, *, share: bool) -> Plan:
    doc = src_doc
    if not changes:
        return Plan(doc, [[b] for b in src_buffers], [len(b) for b in src_buffers], set())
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
    requests = []  # (accessor index, (a, s, role), payload, is_input, retimed)
    for a, s, change, meta in rewrites:
        anims[a]["samplers"][s]["interpolation"] = change.interpolation
        retimed = change.input is not None
        requests.append((meta["output_accessor"], (a, s, "output"), change.output, False,
                         retimed))
        if retimed:
            requests.append((meta["input_accessor"], (a, s, "input"), change.input, True, True))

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
    for acc_i, ref, payload, is_input, retimed in requests:
        by_acc.setdefault(acc_i, []).append((ref, (payload, is_input, retimed)))
    n_src = len(accessors)
    new_data: dict[int, Payload | _Pack] = {}   # new view index -> data
    packed: dict[int, bytes] = {}        # new compressed view index -> encoded bytes
    fallback_end: dict[int, int] = {}    # fallback buffer -> its byteLength so far
    # data of re-timed channels (reduce, resample) is written once: equal accessors are one
    # accessor (_Share; only where every accessor reference is known, since the accessors
    # no sampler uses any more are dropped), and it goes to one view per buffer (_Pack)
    share = _Share() if share else None
    packs: dict[int, int] = {}           # buffer -> its pack view
    freed: list[int] = []                # source accessors no sampler uses any more
    def place(payload, old, fields, retimed) -> dict:
        """A new view (or a place in the buffer's pack) for ``payload``; its accessor JSON."""
        vidx = len(views)
        reenc = meshopt.reencodable(src_doc, src_buffers, old.get("bufferView"))
        if reenc is not None and "sparse" not in old:
            # compressed like the view it came from: the fallback range (no data) at
            # the end of the fallback buffer, the encoded bytes in the data buffer
            fb, eb, name = reenc
            enc, stride = meshopt.encode_attributes(payload.array())
            end = fallback_end.get(fb, doc["buffers"][fb]["byteLength"])
            start = _align(end, 4)
            fallback_end[fb] = start + payload.nbytes
            doc["buffers"][fb]["byteLength"] = fallback_end[fb]
            views.append({"buffer": fb, "byteOffset": start, "byteLength": payload.nbytes,
                          "extensions": {name: {
                              "buffer": eb, "byteOffset": 0, "byteLength": len(enc),
                              "byteStride": stride, "mode": "ATTRIBUTES",
                              "count": payload.count}}})
            packed[vidx] = enc
            where_ = {"bufferView": vidx}
        elif retimed:
            b = _buffer_of(doc, old)
            if b not in packs:
                packs[b] = vidx
                views.append({"buffer": b, "byteLength": 0})
                new_data[vidx] = _Pack()
            offset = new_data[packs[b]].add(payload)
            views[packs[b]]["byteLength"] = new_data[packs[b]].nbytes
            where_ = {"bufferView": packs[b]}
            if offset:
                where_["byteOffset"] = offset
        else:
            views.append({"buffer": _buffer_of(doc, old), "byteLength": payload.nbytes})
            new_data[vidx] = payload
            where_ = {"bufferView": vidx}
        return {**_kept(old), **where_, **fields}

    shared_away: dict[int, tuple] = {}   # freed accessor -> what it would hold unshared
    for acc_i, reqs in by_acc.items():
        classes = _partition(reqs, lambda p, q: _same_payload(p[0], q[0]))
        in_place = len(reqs) == users.get(acc_i, 0)
        old = accessors[acc_i]
        placed = False
        for (payload, is_input, retimed), refs in classes:
            fields = _fields(payload, old, is_input)
            skey = share.key({**_kept(old), **fields}, payload) if share and retimed else None
            target_i = share.find(skey, payload) if skey is not None else None
            if target_i is None:
                new = place(payload, old, fields, retimed)
                if in_place and not placed:
                    accessors[acc_i] = new
                    target_i = acc_i
                    placed = True
                else:
                    target_i = len(accessors)
                    accessors.append(new)
                if skey is not None:
                    share.add(skey, payload, target_i)
            elif in_place and acc_i not in shared_away:
                shared_away[acc_i] = (payload, old, fields, refs)
            for a, s, role in refs:
                anims[a]["samplers"][s][role] = target_i
        if in_place and not placed:
            freed.append(acc_i)
    if freed:
        # accessors the plan appended move into the freed slots; the slots left over close
        # up, unless that renumbers a mesh or skin accessor in a file with extensions
        # rotclean does not know (they might hold accessor indices): then each keeps its own
        # copy of the data it had before sharing
        for acc_i, now in _drop_accessors(doc, freed, n_src, _can_renumber(doc)):
            payload, old, fields, refs = shared_away[acc_i]
            accessors[now] = place(payload, old, fields, True)
            for a, s, role in refs:
                anims[a]["samplers"][s][role] = now

    # 3b. views still live but partly dead (old keys of a reduced channel next to the data of
    # channels that did not change, in one shared view): only the live accessors' bytes stay
    _repack_partly_dead_views(doc, src_doc, src_buffers, views, new_data)

    # 4. drop views that only old animation data used, compact their buffers
    live_before = set(_view_refs(src_doc))
    live_after = set(_view_refs(doc))
    dead = {v for v in live_before - live_after if 0 <= v < len(src_views)}
    touched = set()
    for v in dead | set(new_data) | set(packed):
        touched.update(b for b, _ in _stored_ranges(views[v]))
    touched = {b for b in touched if not isinstance(src_buffers[b], meshopt.NoData)}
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
            cursor = start + (chunk.nbytes if isinstance(chunk, Payload) else len(chunk))

        # ranges kept in this buffer: plain views, and the encoded bytes of compressed
        # views (EXT_meshopt_compression) whose fallback view lives in another buffer
        holders = [holder for v in keep if v not in new_data and v not in packed
                   for rb, holder in _stored_ranges(views[v]) if rb == b]
        for lo, hi, members in _merge_ranges(list(enumerate(holders))):
            start = _align(cursor, 16) + lo % 16
            put(data[lo:hi], start)
            for k in members:
                holders[k]["byteOffset"] = holders[k].get("byteOffset", 0) - lo + start
        for v in keep:
            if v in new_data and views[v]["buffer"] == b:
                start = _align(cursor, 4)
                if isinstance(new_data[v], _Pack):
                    for offset, payload in new_data[v].items:
                        put(payload, start + offset)
                else:
                    put(new_data[v], start)
                views[v]["byteOffset"] = start
        for v in keep:
            if v in packed:
                ext = meshopt.extension(views[v])[1]
                if ext["buffer"] == b:
                    start = _align(cursor, 4)
                    put(packed[v], start)
                    ext["byteOffset"] = start
        for v in keep:
            if views[v].get("byteOffset") == 0:
                del views[v]["byteOffset"]
        pieces.append(out)
        lengths.append(cursor)
        doc["buffers"][b]["byteLength"] = cursor
    return Plan(doc, pieces, lengths, touched)


def _repack_partly_dead_views(doc, src_doc, src_buffers, views, new_data) -> None:
    """Replace each source view that lost accessors in this plan, is used by plain accessors
    only (no byteStride, no sparse, no matrices, nothing but accessors referencing it) and
    now has at least 64 unused bytes, by a new view holding just its accessors' bytes
    (alignment kept modulo 16); accessor byteOffsets are moved with them."""
    def accessor_refs(d):
        refs: dict[int, list[int]] = {}
        accs = d.get("accessors")
        for i, acc in enumerate(accs if type(accs) is list else []):
            v = acc.get("bufferView") if type(acc) is dict else None
            if type(v) is int:
                refs.setdefault(v, []).append(i)
        return refs

    def plain_int(x) -> bool:
        return type(x) is int and x >= 0
    before, after = accessor_refs(src_doc), accessor_refs(doc)
    all_refs: dict[int, int] = {}
    for v in _view_refs(doc):
        all_refs[v] = all_refs.get(v, 0) + 1
    accessors = doc["accessors"]
    for v, old_users in before.items():
        users = after.get(v, [])
        if (v in new_data or not users or len(users) >= len(old_users)
                or all_refs.get(v, 0) != len(users) or not 0 <= v < len(views)):
            continue
        view = views[v]
        # only well-formed plain views (a hostile document keeps its views as they are)
        if (type(view) is not dict or "byteStride" in view or "extensions" in view
                or not plain_int(view.get("byteLength")) or not plain_int(view.get("byteOffset", 0))
                or not plain_int(view.get("buffer")) or view["buffer"] >= len(src_buffers)
                or not isinstance(src_buffers[view["buffer"]], (bytes, bytearray, memoryview))):
            continue               # compressed views (EXT_meshopt_compression) keep their bytes
        ranges = []
        for i in users:
            acc = accessors[i]
            t, ct = acc.get("type"), acc.get("componentType")
            ncomp = gb.NUM_COMPONENTS.get(t) if type(t) is str else None
            dtype = gb.DTYPES.get(ct) if type(ct) is int else None
            off, count = acc.get("byteOffset", 0), acc.get("count")
            if (ncomp is None or dtype is None or "sparse" in acc or t[:3] == "MAT"
                    or not plain_int(off) or not plain_int(count) or count < 1):
                break
            ranges.append((off, off + count * ncomp * dtype.itemsize, i))
        else:
            ranges.sort()
            merged = []
            for lo, hi, i in ranges:
                if merged and lo <= merged[-1][1]:
                    merged[-1][1] = max(merged[-1][1], hi)
                    merged[-1][2].append(i)
                else:
                    merged.append([lo, hi, [i]])
            if merged[-1][1] > view["byteLength"]:
                continue                       # the reader would have refused: leave it
            if view["byteLength"] - sum(hi - lo for lo, hi, _ in merged) < 64:
                continue
            base = view.get("byteOffset", 0)
            data = src_buffers[view["buffer"]]
            out, cursor = bytearray(), 0
            for lo, hi, members in merged:
                start = _align(cursor, 16) + lo % 16
                out += bytes(start - cursor) + bytes(data[base + lo:base + hi])
                cursor = start + hi - lo
                for i in members:
                    new_off = accessors[i].get("byteOffset", 0) - lo + start
                    if new_off:
                        accessors[i]["byteOffset"] = new_off
                    else:
                        accessors[i].pop("byteOffset", None)
            keep = {k: x for k, x in view.items() if k not in ("byteOffset", "byteLength")}
            views[v] = {**keep, "byteLength": len(out)}
            new_data[v] = Payload(None, gb.UNSIGNED_BYTE, False, len(out), 1,
                                   encoded=np.frombuffer(bytes(out), np.uint8).reshape(-1, 1))


#: extensions that reference no accessor by index, or only where _accessor_slots looks
_RENUMBER_SAFE = {
    "KHR_texture_transform", "KHR_texture_basisu", "KHR_lights_punctual",
    "KHR_mesh_quantization", "KHR_draco_mesh_compression", "KHR_animation_pointer",
    "KHR_xmp_json_ld", "EXT_meshopt_compression", "EXT_mesh_gpu_instancing",
    "EXT_texture_webp", "EXT_texture_avif", "EXT_lights_image_based"}


def _can_renumber(doc) -> bool:
    """Whether every accessor reference of ``doc`` is one :func:`_accessor_slots` knows
    (core glTF and the extensions in ``_RENUMBER_SAFE``, all ``KHR_materials_*``)."""
    used = doc.get("extensionsUsed") or []
    return type(used) is list and all(
        type(e) is str and (e in _RENUMBER_SAFE or e.startswith("KHR_materials_")) for e in used)


def _accessor_slots(doc):
    """``(container, key)`` of every accessor reference: samplers, mesh attributes, morph
    targets and indices, skins, EXT_mesh_gpu_instancing attributes."""
    for anim in _objects(doc.get("animations")):
        for smp in _objects(anim.get("samplers")):
            for role in ("input", "output"):
                yield smp, role
    for mesh in _objects(doc.get("meshes")):
        for prim in _objects(mesh.get("primitives")):
            for part in [prim.get("attributes"), *_objects(prim.get("targets"))]:
                if type(part) is dict:
                    yield from ((part, k) for k in part)
            yield prim, "indices"
    for skin in _objects(doc.get("skins")):
        yield skin, "inverseBindMatrices"
    for node in _objects(doc.get("nodes")):
        ext = (node.get("extensions") or {}) if type(node.get("extensions")) is dict else {}
        inst = ext.get("EXT_mesh_gpu_instancing")
        if type(inst) is dict and type(inst.get("attributes")) is dict:
            yield from ((inst["attributes"], k) for k in inst["attributes"])


def _drop_accessors(doc, freed: list[int], n_src: int, renumber: bool) -> list[tuple]:
    """Remove the source accessors in ``freed`` (no sampler uses them any more): the
    accessors this plan appended (index >= ``n_src``) move into their slots first, so the
    source's other accessors keep their indices; slots left over are removed and the
    accessors after them renumbered everywhere (:func:`_accessor_slots`). With ``renumber``
    False (a file whose extensions might hold accessor indices) no mesh or skin accessor is
    renumbered: the slots that would need it are kept and returned as ``(source index, new
    index)`` (the caller fills them)."""
    accessors = doc["accessors"]
    freed = sorted(freed)
    appended = list(range(n_src, len(accessors)))
    filled = {}                           # freed slot -> the appended accessor put there
    while freed and appended:
        filled[freed.pop(0)] = appended.pop(0)
    if freed and not renumber:
        # keep the slots below the last mesh/skin accessor (closing them up would move it)
        fixed = [i for i in _non_animation_accessor_refs(doc) if i > freed[0]]
        keep = [i for i in freed if fixed and i < max(fixed)]
        freed = [i for i in freed if i not in keep]
    else:
        keep = []
    gone = set(freed) | set(filled.values())
    slot_of, final = {}, []     # source/appended index -> new index; the new list
    for i in range(len(accessors)):
        if i in filled:
            slot_of[filled[i]] = len(final)
            final.append(accessors[filled[i]])
        elif i not in gone:
            slot_of[i] = len(final)
            final.append(accessors[i])
    accessors[:] = final
    if any(i != j for i, j in slot_of.items()):
        for parent, key in _accessor_slots(doc):
            v = parent.get(key)
            if type(v) is int and v in slot_of:
                parent[key] = slot_of[v]
    return [(i, slot_of[i]) for i in keep]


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


def _stored_ranges(view: dict) -> list:
    """``(buffer, holder)`` for each byte range a view keeps in a buffer: the view itself,
    and for a meshopt-compressed view its extension object (``byteOffset``/``byteLength``
    of the encoded bytes)."""
    out = [(view.get("buffer", 0), view)]
    found = meshopt.extension(view)
    if found is not None and type(found[1].get("buffer")) is int:
        out.append((found[1]["buffer"], found[1]))
    return out


def _buffer_of(doc, acc) -> int:
    """The buffer new data for ``acc`` goes to: its view's, or for a compressed view the
    buffer of its encoded bytes (the fallback buffer may hold no data); new data is written
    uncompressed, in a plain view."""
    views = doc.get("bufferViews") or []
    for v in (acc.get("bufferView"), (acc.get("sparse") or {}).get("values", {}).get("bufferView")):
        if isinstance(v, int) and 0 <= v < len(views):
            found = meshopt.extension(views[v])
            if found is not None and type(found[1].get("buffer")) is int:
                return found[1]["buffer"]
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
    """Accessor indices used by meshes, skins and instancing (anything but samplers). Only
    counts users (so a shared accessor is split, not rewritten): a malformed mesh or skin part
    holds no reference and is skipped, the writer leaves it as it was."""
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
    for node in _objects(doc.get("nodes")):
        ext = node.get("extensions")
        inst = ext.get("EXT_mesh_gpu_instancing") if type(ext) is dict else None
        if type(inst) is dict and type(inst.get("attributes")) is dict:
            refs.extend(inst["attributes"].values())
    return [r for r in refs if type(r) is int]
