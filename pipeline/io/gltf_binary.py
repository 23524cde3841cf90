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
"""
from __future__ import annotations

import base64
import binascii
import mmap
import os
import struct
from pathlib import Path, PurePosixPath
from typing import Sequence
from urllib.parse import unquote

import numpy as np

from ..errors import FormatError, UnsafePathError, UnsupportedError, RotcleanIOError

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

Buffer = "bytes | bytearray | memoryview"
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
            mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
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
    if isinstance(obj, mmap.mmap) and hasattr(mmap, "MADV_DONTNEED"):
        try:
            obj.madvise(mmap.MADV_DONTNEED)
        except (OSError, ValueError):
            pass


# ----------------------------------------------------------------------------- accessors
def _get(lst, i, what, path):
    if isinstance(i, bool) or not isinstance(i, int) or not (0 <= i < len(lst)):
        raise FormatError(f"{what} index {i!r} out of range (have {len(lst)})", path=path)
    obj = lst[i]
    if not isinstance(obj, dict):
        raise FormatError(f"{what} {i} is not a JSON object", path=path)
    return obj


def _int(obj, key, what, path, default=None, minimum=0):
    v = obj.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise FormatError(f"{what}: `{key}` must be an integer >= {minimum}, got {v!r}", path=path)
    return v


def _view_array(doc, buffers, view_index, byte_offset, count, ncomp, dtype, path, what):
    """``count`` elements of ``ncomp`` components read from a bufferView (zero-copy view)."""
    views = doc.get("bufferViews") or []
    view = _get(views, view_index, f"{what}: bufferView", path)
    vwhat = f"bufferViews[{view_index}]"
    b = _int(view, "buffer", vwhat, path)
    if not (0 <= b < len(buffers)):
        raise FormatError(f"{vwhat}: buffer {b} out of range", path=path)
    data = buffers[b]
    voff = _int(view, "byteOffset", vwhat, path, default=0)
    vlen = _int(view, "byteLength", vwhat, path, minimum=1)
    if voff + vlen > len(data):
        raise FormatError(f"{vwhat}: bytes {voff}..{voff + vlen} exceed buffer {b} "
                          f"({len(data)} bytes)", path=path)
    elem = ncomp * dtype.itemsize
    stride = view.get("byteStride") or elem
    if isinstance(stride, bool) or not isinstance(stride, int) or not elem <= stride <= 252:
        raise FormatError(f"{vwhat}: byteStride {stride!r} must be an integer from the element "
                          f"size {elem} to 252", path=path)
    if byte_offset % dtype.itemsize or (voff + byte_offset) % dtype.itemsize:
        raise FormatError(f"{what}: byteOffset {voff}+{byte_offset} not a multiple of the "
                          f"component size {dtype.itemsize}", path=path)
    if count == 0:
        return np.zeros((0, ncomp), dtype)
    need = byte_offset + stride * (count - 1) + elem
    if need > vlen:
        raise FormatError(f"{what}: {count} elements need {need} bytes, {vwhat} has {vlen}",
                          path=path)
    mv = memoryview(data).cast("B")[voff + byte_offset: voff + byte_offset + need]
    if stride == elem:
        return np.frombuffer(mv, dtype=dtype, count=count * ncomp).reshape(count, ncomp)
    flat = np.frombuffer(mv, dtype=np.uint8)
    rows = np.lib.stride_tricks.as_strided(flat, shape=(count, elem), strides=(stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(count, ncomp)


def read_accessor(doc, buffers, index, path, what) -> tuple[np.ndarray, dict]:
    """Raw (undecoded) values of accessor ``index``: array (count, ncomp) of its componentType,
    and the accessor dict. Zero-copy for dense tightly packed data; sparse gets substituted."""
    acc = _get(doc.get("accessors") or [], index, f"{what}: accessor", path)
    awhat = f"accessors[{index}]"
    ctype = acc.get("componentType")
    if ctype not in DTYPES:
        raise FormatError(f"{awhat}: unknown componentType {ctype!r}", path=path)
    ncomp = NUM_COMPONENTS.get(acc.get("type"))
    if ncomp is None:
        raise FormatError(f"{awhat}: unknown type {acc.get('type')!r}", path=path)
    dtype = DTYPES[ctype]
    count = _int(acc, "count", awhat, path, minimum=1)
    if "bufferView" in acc:
        arr = _view_array(doc, buffers, acc["bufferView"], _int(acc, "byteOffset", awhat, path, 0),
                          count, ncomp, dtype, path, awhat)
    else:
        if count * ncomp * dtype.itemsize > MAX_ZERO_FILL:
            raise FormatError(f"{awhat}: count {count} without a bufferView declares "
                              f"{count * ncomp * dtype.itemsize} bytes of zeros; refused",
                              path=path)
        arr = np.zeros((count, ncomp), dtype)
    sparse = acc.get("sparse")
    if sparse is not None:
        if not isinstance(sparse, dict):
            raise FormatError(f"{awhat}: `sparse` is not an object", path=path)
        n = _int(sparse, "count", f"{awhat}.sparse", path, minimum=1)
        ind, val = sparse.get("indices") or {}, sparse.get("values") or {}
        ictype = ind.get("componentType")
        if ictype not in (UNSIGNED_BYTE, UNSIGNED_SHORT, UNSIGNED_INT):
            raise FormatError(f"{awhat}.sparse.indices: bad componentType {ictype!r}", path=path)
        idx = _view_array(doc, buffers, ind.get("bufferView"),
                          _int(ind, "byteOffset", f"{awhat}.sparse.indices", path, 0),
                          n, 1, DTYPES[ictype], path, f"{awhat}.sparse.indices")[:, 0]
        vals = _view_array(doc, buffers, val.get("bufferView"),
                           _int(val, "byteOffset", f"{awhat}.sparse.values", path, 0),
                           n, ncomp, dtype, path, f"{awhat}.sparse.values")
        if idx.size and int(idx.max()) >= count:
            raise FormatError(f"{awhat}.sparse.indices: index {int(idx.max())} >= count {count}",
                              path=path)
        if idx.size > 1 and np.any(np.diff(idx.astype(np.int64)) <= 0):
            raise FormatError(f"{awhat}.sparse.indices: not strictly increasing", path=path)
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
