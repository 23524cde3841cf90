"""glTF 2.0 binary plumbing: the GLB container, buffer URIs, accessor decode/encode.

Everything here works on plain JSON dicts and byte buffers (``bytes``/``memoryview``), never on
pygltflib objects, and decodes with ``np.frombuffer`` on memoryviews (no Python loop per key).

Spec facts used (glTF 2.0, sections 3.6 and 4.4):

* GLB: 12-byte header (magic ``glTF``, version 2, total length), then chunks of
  (uint32 length, uint32 type, data): the first is JSON (``0x4E4F534A``, padded with spaces),
  an optional second is BIN (``0x004E4942``, padded with zeros). Chunk lengths are multiples of 4.
* componentType sizes: BYTE/UNSIGNED_BYTE 1, SHORT/UNSIGNED_SHORT 2, UNSIGNED_INT/FLOAT 4.
  ``accessor.byteOffset`` and ``bufferView.byteOffset + accessor.byteOffset`` are multiples of
  the component size; elements of a strided view start ``byteStride`` bytes apart.
* Normalized integers decode as ``max(c / 127, -1)``, ``c / 255``, ``max(c / 32767, -1)``,
  ``c / 65535`` and encode as ``round(f * 127)`` etc.
* Sparse accessors: the base (the bufferView, or zeros without one) with ``count`` values at
  the given ``indices`` substituted.

The JSON checks (``want_object``, ``want_index``, ``want_int``...) raise a :class:`FormatError`
located by a JSON-pointer style path (``bufferViews[1].byteStride: ...``) with the offending
value shown as JSON; integers are JSON integers (``8.0``, ``true`` and ``"8"`` are refused).
"""
from __future__ import annotations

import json
import mmap
import os
import struct
from pathlib import Path, PurePosixPath
from typing import Sequence
from urllib.parse import unquote

import numpy as np

from ...errors import FormatError, RotcleanIOError, UnsafePathError, UnsupportedError
from .. import mapped

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942

BYTE, UNSIGNED_BYTE, SHORT, UNSIGNED_SHORT, UNSIGNED_INT, FLOAT = 5120, 5121, 5122, 5123, 5125, 5126
DTYPES = {
    BYTE: np.dtype("<i1"), UNSIGNED_BYTE: np.dtype("<u1"), SHORT: np.dtype("<i2"),
    UNSIGNED_SHORT: np.dtype("<u2"), UNSIGNED_INT: np.dtype("<u4"), FLOAT: np.dtype("<f4"),
}
#: divisor of normalized integer component types
NORM_SCALE = {BYTE: 127.0, UNSIGNED_BYTE: 255.0, SHORT: 32767.0, UNSIGNED_SHORT: 65535.0}
NUM_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
COMPONENT_NAMES = {BYTE: "BYTE", UNSIGNED_BYTE: "UNSIGNED_BYTE", SHORT: "SHORT",
                   UNSIGNED_SHORT: "UNSIGNED_SHORT", UNSIGNED_INT: "UNSIGNED_INT", FLOAT: "FLOAT"}

#: largest accessor without a bufferView (all zeros, maybe sparse) allocated: a declared
#: count is refused beyond this instead of allocating whatever a file claims
MAX_ZERO_FILL = 1 << 28


# ----------------------------------------------------------------------------- GLB container
def parse_glb(data, path) -> tuple[memoryview, memoryview | None]:
    """Split a GLB file into its JSON chunk and BIN chunk (``None`` when absent), zero-copy."""
    mv = memoryview(data).cast("B")
    if bytes(mv[:4]) != GLB_MAGIC:
        raise FormatError("not a GLB file (missing 'glTF' magic)", path=path)
    if len(mv) < 12:
        raise FormatError(f"truncated GLB header: {len(mv)} of 12 bytes", path=path)
    _, version, length = struct.unpack_from("<4sII", mv, 0)
    if version != 2:
        raise UnsupportedError(f"GLB container version {version} is not supported (only 2)", path=path)
    if length > len(mv):
        raise FormatError(f"truncated GLB: header says {length} bytes, file has {len(mv)}", path=path)
    off, chunks = 12, []
    while off + 8 <= length:
        clen, ctype = struct.unpack_from("<II", mv, off)
        start = off + 8
        if start + clen > length:
            raise FormatError(f"truncated GLB: chunk at byte {off} needs {clen} bytes, "
                              f"{length - start} left", path=path)
        chunks.append((ctype, mv[start:start + clen]))
        off = start + clen + (-clen % 4)
    if not chunks or chunks[0][0] != CHUNK_JSON:
        raise FormatError("GLB has no JSON chunk first", path=path)
    binchunk = chunks[1][1] if len(chunks) > 1 and chunks[1][0] == CHUNK_BIN else None
    return chunks[0][1], binchunk


def glb_pieces(json_bytes: bytes, bin_pieces: Sequence | None, bin_length: int) -> list:
    """The pieces (bytes/memoryviews) of a GLB file, to be written in order without joining."""
    jpad = b" " * (-len(json_bytes) % 4)
    jlen = len(json_bytes) + len(jpad)
    total = 12 + 8 + jlen
    out = [None, struct.pack("<II", jlen, CHUNK_JSON), json_bytes, jpad]
    if bin_pieces is not None:
        bpad = b"\0" * (-bin_length % 4)
        blen = bin_length + len(bpad)
        total += 8 + blen
        out += [struct.pack("<II", blen, CHUNK_BIN), *bin_pieces, bpad]
    out[0] = struct.pack("<4sII", GLB_MAGIC, 2, total)
    return out


# ----------------------------------------------------------------------------- URIs
def is_data_uri(uri: str) -> bool:
    return uri.startswith("data:")


def decode_data_uri(uri: str, path, what: str) -> bytes:
    head, sep, payload = uri.partition(",")
    if not sep or not head.endswith(";base64"):
        raise FormatError(f"{what}: data URI is not base64 encoded", path=path)
    import base64      # here: most files have no data URIs
    import binascii
    try:
        return base64.b64decode(payload, validate=False)
    except (binascii.Error, ValueError) as exc:
        raise FormatError(f"{what}: bad base64 in data URI ({exc})", path=path) from None


def data_uri_prefix(uri: str) -> str:
    """``data:<mime>;base64,`` of an existing data URI (kept when the buffer is re-encoded)."""
    return uri.partition(",")[0] + ","


def resolve_uri(uri: str, base_dir: Path, path, what: str) -> Path:
    """The file a relative URI names, refusing anything that leaves ``base_dir``."""
    rel = unquote(uri)
    if "://" in rel or rel.startswith(("/", "\\")) or (len(rel) > 1 and rel[1] == ":"):
        raise UnsafePathError(f"{what}: URI {uri!r} is absolute; only paths inside the asset's "
                              f"folder are read", path=path)
    parts = PurePosixPath(rel.replace("\\", "/")).parts
    if any(p == ".." for p in parts):
        raise UnsafePathError(f"{what}: URI {uri!r} escapes the asset's folder; refused", path=path)
    base = Path(base_dir).resolve()
    full = (base / Path(*parts)).resolve()
    if base != full and base not in full.parents:  # symlink escape
        raise UnsafePathError(f"{what}: URI {uri!r} resolves outside the asset's folder; refused",
                              path=path)
    return full


def read_file_bytes(full: Path, path, what: str) -> bytes:
    try:
        with open(full, "rb") as f:
            return f.read()
    except FileNotFoundError:
        raise RotcleanIOError(f"{what}: file {os.fspath(full)!r} not found", path=path) from None
    except OSError as exc:
        raise RotcleanIOError(f"{what}: cannot read {os.fspath(full)!r}: {exc.strerror or exc}",
                              path=path) from None


def map_file(full: Path, path, what: str):
    """The file's bytes memory-mapped read-only (a ``memoryview``; ``b""`` when empty), so
    a big input is paged in as decoded and its untouched or released pages never count as
    private memory. The mapping lives as long as a view of it does. (As with any mapping, a
    file truncated by another process while mapped faults on access; the CLI's streaming
    path uses it for a file it reads once.)"""
    try:
        with open(full, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size == 0:
                return b""
            mm = mapped.map_file(f)      # (named for worker processes: pipeline.offload)
    except FileNotFoundError:
        raise RotcleanIOError(f"{what}: file {os.fspath(full)!r} not found", path=path) from None
    except (OSError, ValueError) as exc:
        raise RotcleanIOError(f"{what}: cannot read {os.fspath(full)!r}: "
                              f"{getattr(exc, 'strerror', None) or exc}", path=path) from None
    return memoryview(mm)


def release_pages(view) -> None:
    """Drop the resident pages of a memory-mapped ``view`` (from :func:`map_file`): they are
    re-read from the page cache if touched again. A no-op for in-memory buffers."""
    obj = getattr(view, "obj", None)
    if isinstance(obj, mmap.mmap):
        mapped.drop_pages(obj)


# ----------------------------------------------------------------------------- JSON checks
# Every field the reader and writer use is checked where it is read, once per JSON object
# (never per key), and a bad one raises a FormatError located by a JSON-pointer style path:
# ``animations[0].samplers[2].output: expected an accessor index (integer), got "3"``.

#: a field that is absent (distinct from JSON ``null``)
MISSING = object()


def show(value) -> str:
    """``value`` as it is written in the JSON (shortened), for error messages."""
    if value is MISSING:
        return "nothing (the field is missing)"
    try:
        text = json.dumps(value, ensure_ascii=False, allow_nan=True)
    except (TypeError, ValueError):  # not from JSON (an in-memory document)
        text = repr(value)
    return text if len(text) <= 48 else text[:45] + "..."


def bad(ptr: str, cause: str, path) -> FormatError:
    """The error for the JSON value at ``ptr`` (``accessors[4].componentType``)."""
    return FormatError(f"{ptr}: {cause}", path=path)


def want_object(value, ptr: str, path) -> dict:
    if type(value) is not dict:
        raise bad(ptr, f"expected an object, got {show(value)}", path)
    return value


def want_array(value, ptr: str, path) -> list:
    if type(value) is not list:
        raise bad(ptr, f"expected an array, got {show(value)}", path)
    return value


def _plural(n: int, kind: str) -> str:
    return f"{n} {kind}" + ("" if n == 1 else "s")


def want_index(obj: dict, key: str, ptr: str, n: int, kind: str, path, *,
               label: str | None = None, where: str = "the file") -> int:
    """``obj[key]``, required, as an index into an array of ``n`` ``kind`` objects.

    ``label`` names the index in the out-of-range message (default ``kind``); ``where``
    names the array's owner (``"animations[0]"`` for samplers)."""
    v = obj.get(key, MISSING)
    if type(v) is not int:
        article = "an" if kind[0] in "aeiou" else "a"
        raise bad(f"{ptr}.{key}", f"expected {article} {kind} index (integer), got {show(v)}",
                  path)
    if not 0 <= v < n:
        raise bad(f"{ptr}.{key}", f"{label or kind} {v} out of range ({where} has "
                                  f"{_plural(n, kind)})", path)
    return v


def want_int(obj: dict, key: str, ptr: str, path, *, minimum: int = 0, default=MISSING) -> int:
    """``obj[key]`` as an integer >= ``minimum`` (``default`` when absent; required without)."""
    v = obj.get(key, default)
    if type(v) is not int or v < minimum:
        raise bad(f"{ptr}.{key}", f"expected an integer >= {minimum}, got {show(v)}", path)
    return v


def want_bool(obj: dict, key: str, ptr: str, path, *, default: bool = False) -> bool:
    v = obj.get(key, default)
    if type(v) is not bool:
        raise bad(f"{ptr}.{key}", f"expected true or false, got {show(v)}", path)
    return v


def component_name(ctype) -> str:
    """``5122 (SHORT)`` (just the value when it is not a componentType)."""
    name = COMPONENT_NAMES.get(ctype) if type(ctype) is int else None
    return f"{ctype} ({name})" if name else show(ctype)


# ----------------------------------------------------------------------------- accessors
def view_range(views: list, buffers: list, i: int, path) -> tuple[int, int, int]:
    """``(buffer, byteOffset, byteLength)`` of ``bufferViews[i]`` (``i`` a valid index),
    checked: an object whose fields are integers and whose bytes lie inside its buffer."""
    from . import meshopt
    vptr = f"bufferViews[{i}]"
    view = want_object(views[i], vptr, path)
    b = want_index(view, "buffer", vptr, len(buffers), "buffer", path)
    voff = want_int(view, "byteOffset", vptr, path, default=0)
    vlen = want_int(view, "byteLength", vptr, path, minimum=1)
    packed = meshopt.compressed_range(view, vptr, len(buffers), path)
    if packed is not None:    # EXT_meshopt_compression: the encoded bytes must be there
        pb, poff, plen = packed
        if poff + plen > len(buffers[pb]) or isinstance(buffers[pb], meshopt.NoData):
            raise FormatError(f"{vptr}: compressed bytes {poff}..{poff + plen} exceed buffer "
                              f"{pb} ({len(buffers[pb])} bytes)", path=path)
    if voff + vlen > len(buffers[b]):
        raise FormatError(f"{vptr}: bytes {voff}..{voff + vlen} exceed buffer {b} "
                          f"({len(buffers[b])} bytes)", path=path)
    return b, voff, vlen


def _view_array(doc, buffers, view_index, byte_offset, count, ncomp, dtype, path, what):
    """``count`` elements of ``ncomp`` components read from ``bufferViews[view_index]``
    (a valid index) at ``byte_offset``: a zero-copy view when tightly packed."""
    from . import meshopt
    views = doc["bufferViews"]
    b, voff, vlen = view_range(views, buffers, view_index, path)
    vptr = f"bufferViews[{view_index}]"
    source = buffers[b]
    decoded = meshopt.decoded_view(doc, buffers, view_index, path)
    if decoded is not None:   # compressed: read the decoded bytes as the view's bytes
        source, voff = decoded[0], 0
        vlen = min(vlen, source.nbytes)
    elif isinstance(source, meshopt.NoData):
        raise FormatError(f"{vptr}: buffer {b} holds no data (a meshopt fallback buffer) "
                          f"and the view is not compressed", path=path)
    elem = ncomp * dtype.itemsize
    stride = views[view_index].get("byteStride", MISSING)
    if stride is MISSING:
        stride = elem
    elif type(stride) is not int or not 4 <= stride <= 252 or stride % 4:
        raise bad(f"{vptr}.byteStride", f"expected a multiple of 4 from 4 to 252, got "
                                        f"{show(stride)}", path)
    elif stride < elem:
        raise bad(f"{vptr}.byteStride", f"{stride} is less than the element size {elem} of "
                                        f"{what}", path)
    if byte_offset % dtype.itemsize or (voff + byte_offset) % dtype.itemsize:
        raise bad(f"{what}.byteOffset", f"{vptr} offset {voff} + {byte_offset} is not a "
                                        f"multiple of the component size {dtype.itemsize}", path)
    if count == 0:
        return np.zeros((0, ncomp), dtype)
    need = byte_offset + stride * (count - 1) + elem
    if need > vlen:
        raise FormatError(f"{what}: {count} elements need {need} bytes, {vptr} has {vlen}",
                          path=path)
    mv = memoryview(source).cast("B")[voff + byte_offset: voff + byte_offset + need]
    if stride == elem:
        return np.frombuffer(mv, dtype=dtype, count=count * ncomp).reshape(count, ncomp)
    flat = np.frombuffer(mv, dtype=np.uint8)
    rows = np.lib.stride_tricks.as_strided(flat, shape=(count, elem), strides=(stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(count, ncomp)


_COMPONENT_LIST = ", ".join(component_name(c) for c in DTYPES)
_TYPE_LIST = ", ".join(NUM_COMPONENTS)
SPARSE_INDEX_TYPES = (UNSIGNED_BYTE, UNSIGNED_SHORT, UNSIGNED_INT)


def read_accessor(doc, buffers, index, path, what, *, check=None) -> tuple[np.ndarray, dict]:
    """Raw (undecoded) values of ``accessors[index]``: array (count, ncomp) of its
    componentType, and the accessor dict. Zero-copy for dense tightly packed data; sparse
    gets substituted. ``what`` is the pointer of the reference (``animations[0].samplers[1]
    .output``). ``check(acc)``, when given, vets the accessor for its use once its
    ``componentType`` is known to be an integer and its ``type`` a string, before any
    data is read."""
    accessors = doc.get("accessors") or []
    if type(index) is not int or not 0 <= index < len(accessors):
        raise bad(what, f"accessor index {show(index)} out of range (the file has "
                        f"{_plural(len(accessors), 'accessor')})", path)
    awhat = f"accessors[{index}]"
    acc = want_object(accessors[index], awhat, path)
    ctype = acc.get("componentType", MISSING)
    if type(ctype) is not int:
        raise bad(f"{awhat}.componentType", f"expected a componentType (integer), got "
                                            f"{show(ctype)}", path)
    atype = acc.get("type", MISSING)
    if type(atype) is not str:
        raise bad(f"{awhat}.type", f"expected an accessor type (string), got {show(atype)}",
                  path)
    if check is not None:
        check(acc)
    if ctype not in DTYPES:
        raise bad(f"{awhat}.componentType", f"{ctype} is not a glTF componentType "
                                            f"({_COMPONENT_LIST})", path)
    ncomp = NUM_COMPONENTS.get(atype)
    if ncomp is None:
        raise bad(f"{awhat}.type", f"{show(atype)} is not a glTF accessor type ({_TYPE_LIST})",
                  path)
    want_bool(acc, "normalized", awhat, path)
    dtype = DTYPES[ctype]
    count = want_int(acc, "count", awhat, path, minimum=1)
    nviews = len(doc.get("bufferViews") or [])
    if "bufferView" in acc:
        view = want_index(acc, "bufferView", awhat, nviews, "bufferView", path)
        arr = _view_array(doc, buffers, view, want_int(acc, "byteOffset", awhat, path, default=0),
                          count, ncomp, dtype, path, awhat)
    else:
        if count * ncomp * dtype.itemsize > MAX_ZERO_FILL:
            raise FormatError(f"{awhat}: count {count} without a bufferView declares "
                              f"{count * ncomp * dtype.itemsize} bytes of zeros; refused",
                              path=path)
        arr = np.zeros((count, ncomp), dtype)
    sparse = acc.get("sparse", MISSING)
    if sparse is not MISSING:
        sptr = f"{awhat}.sparse"
        want_object(sparse, sptr, path)
        n = want_int(sparse, "count", sptr, path, minimum=1)
        iptr, vptr = f"{sptr}.indices", f"{sptr}.values"
        ind = want_object(sparse.get("indices", MISSING), iptr, path)
        val = want_object(sparse.get("values", MISSING), vptr, path)
        ictype = ind.get("componentType", MISSING)
        if type(ictype) is not int or ictype not in SPARSE_INDEX_TYPES:
            raise bad(f"{iptr}.componentType", f"expected 5121 (UNSIGNED_BYTE), 5123 "
                                               f"(UNSIGNED_SHORT) or 5125 (UNSIGNED_INT), got "
                                               f"{show(ictype)}", path)
        idx = _view_array(doc, buffers, want_index(ind, "bufferView", iptr, nviews,
                                                   "bufferView", path),
                          want_int(ind, "byteOffset", iptr, path, default=0),
                          n, 1, DTYPES[ictype], path, iptr)[:, 0]
        vals = _view_array(doc, buffers, want_index(val, "bufferView", vptr, nviews,
                                                    "bufferView", path),
                           want_int(val, "byteOffset", vptr, path, default=0),
                           n, ncomp, dtype, path, vptr)
        if idx.size and int(idx.max()) >= count:
            raise FormatError(f"{iptr}: index {int(idx.max())} >= count {count}", path=path)
        if idx.size > 1 and np.any(np.diff(idx.astype(np.int64)) <= 0):
            raise FormatError(f"{iptr}: not strictly increasing", path=path)
        arr = np.array(arr, copy=True)
        arr[idx] = vals
    return arr, acc


def decode(raw: np.ndarray, component_type: int, normalized: bool) -> np.ndarray:
    """float64 values of raw accessor data (normalized integers mapped to [-1, 1] / [0, 1])."""
    out = raw.astype(np.float64)
    if normalized and component_type in NORM_SCALE:
        out /= NORM_SCALE[component_type]
        if component_type in (BYTE, SHORT):
            np.maximum(out, -1.0, out=out)
    return out


def encode(values: np.ndarray, component_type: int, normalized: bool) -> np.ndarray:
    """Values (float64) in ``component_type`` (rounded and clipped for normalized integers)."""
    dtype = DTYPES[component_type]
    if component_type == FLOAT:
        return np.ascontiguousarray(values, dtype=dtype)
    if not normalized:
        raise UnsupportedError(f"cannot encode rotations as non-normalized "
                               f"{COMPONENT_NAMES[component_type]}")
    scale = NORM_SCALE[component_type]
    lo = -scale if component_type in (BYTE, SHORT) else 0.0
    q = np.rint(np.asarray(values, dtype=np.float64) * scale)
    np.clip(q, lo, scale, out=q)
    return q.astype(dtype)


def storage_precision(component_type: int, normalized: bool) -> float:
    """Largest per-component rounding error of a value stored in this component type."""
    if component_type == FLOAT:
        return 2.0 ** -24 * 2
    return 0.5 / NORM_SCALE[component_type] if normalized else 0.5
