"""EXT_meshopt_compression (and its KHR twin) bufferViews: decoding with the ``meshoptimizer``
package (optional extra ``rotclean[meshopt]``), never a codec written here.

A compressed view (``bufferView.extensions.EXT_meshopt_compression``) describes its
*decompressed* bytes with the view's own ``byteLength``/``byteStride``; the compressed bytes
live at ``extension.buffer``/``byteOffset``/``byteLength``, and ``count`` elements of
``byteStride`` bytes are encoded in ``mode`` (ATTRIBUTES, TRIANGLES, INDICES) with an
optional ``filter`` (NONE, OCTAHEDRAL, QUATERNION, EXPONENTIAL). The view's ``buffer`` is a
*fallback* buffer: with ``extensionsRequired`` it has no data (``buffers[i].extensions
.EXT_meshopt_compression.fallback: true`` and no ``uri``); with ``extensionsUsed`` only it
holds the same data uncompressed for loaders without the extension.

Reading: the compressed bytes are decoded once per view (cached on the :class:`Buffers`
list); without ``meshoptimizer``, a view whose fallback holds data is read from the
fallback, otherwise a one-line :class:`MissingDependencyError` names the extension and the
extra. Writing (``plan.py``): views that did not change are copied byte for byte (their
compressed bytes and, when present, their fallback bytes). New data of an accessor that sat
in an unfiltered (filter NONE) ATTRIBUTES view whose fallback buffer has no data is
re-encoded (:func:`encode_attributes`, vertex codec version 0 as EXT_meshopt_compression
requires) into a new compressed view; any other new data is written uncompressed in a new
plain view: the Python ``meshoptimizer`` package has no filter encoders, and a QUATERNION
filter could not hold a fixed sign anyway (it always makes the largest component positive).
"""
from __future__ import annotations

import numpy as np

from ...errors import FormatError, MissingDependencyError, UnsupportedError

NAMES = ("EXT_meshopt_compression", "KHR_meshopt_compression")
MODES = ("ATTRIBUTES", "TRIANGLES", "INDICES")
FILTERS = ("NONE", "OCTAHEDRAL", "QUATERNION", "EXPONENTIAL")


class NoData:
    """Placeholder for a fallback buffer that has no bytes (``uri``-less, not the GLB BIN
    chunk, marked ``fallback: true``): it has a length, but any read of it is a bug."""
    __slots__ = ("nbytes",)

    def __init__(self, nbytes: int):
        self.nbytes = nbytes

    def __len__(self) -> int:
        return self.nbytes


class Buffers(list):
    """The loaded buffers of a document (bytes-like or :class:`NoData` per index), with the
    decoded bytes of compressed views by view index."""

    def __init__(self, items=()):
        super().__init__(items)
        self.decoded: dict[int, np.ndarray] = {}


def extension(obj) -> tuple[str, dict] | None:
    """``(name, extension object)`` of a meshopt-compressed view (or fallback buffer)."""
    exts = obj.get("extensions") if type(obj) is dict else None
    if type(exts) is not dict:
        return None
    for name in NAMES:
        ext = exts.get(name)
        if type(ext) is dict:
            return name, ext
    return None


def is_fallback_buffer(buf) -> bool:
    found = extension(buf)
    return found is not None and found[1].get("fallback") is True


def compressed_range(view: dict, ptr: str, nbuffers: int, path) -> tuple[int, int, int] | None:
    """``(buffer, byteOffset, byteLength)`` of a compressed view's encoded bytes (checked),
    ``None`` for a plain view."""
    from . import binary as gb
    found = extension(view)
    if found is None:
        return None
    name, ext = found
    eptr = f"{ptr}.extensions.{name}"
    b = gb.want_index(ext, "buffer", eptr, nbuffers, "buffer", path)
    off = gb.want_int(ext, "byteOffset", eptr, path, default=0)
    n = gb.want_int(ext, "byteLength", eptr, path, minimum=1)
    return b, off, n


def _module(name: str, ptr: str, path):
    try:
        import meshoptimizer
    except ImportError:
        raise MissingDependencyError(
            f"{ptr}: {name} data needs the meshoptimizer package: pip install "
            f"'rotclean[meshopt]'", path=path) from None
    return meshoptimizer


def available() -> bool:
    try:
        import meshoptimizer  # noqa: F401
    except ImportError:
        return False
    return True


def decoded_view(doc, buffers, index: int, path) -> tuple[np.ndarray, int] | None:
    """``(decoded bytes (uint8), byteStride)`` of ``bufferViews[index]`` when it is
    compressed and must (or can) be decoded; ``None`` to read it as a plain view (its
    fallback holds the data and ``meshoptimizer`` is not installed)."""
    from . import binary as gb
    views = doc["bufferViews"]
    view = views[index]
    found = extension(view)
    if found is None:
        return None
    name, ext = found
    ptr = f"bufferViews[{index}]"
    eptr = f"{ptr}.extensions.{name}"
    fb = view.get("buffer")
    has_fallback = (type(fb) is int and 0 <= fb < len(buffers)
                    and not isinstance(buffers[fb], NoData))
    if has_fallback and not available():
        return None
    stride = gb.want_int(ext, "byteStride", eptr, path, minimum=1)
    cached = getattr(buffers, "decoded", {}).get(index)
    if cached is not None:
        return cached, stride
    mo = _module(name, ptr, path)
    b, off, n = compressed_range(view, ptr, len(buffers), path)
    if isinstance(buffers[b], NoData) or off + n > len(buffers[b]):
        raise FormatError(f"{eptr}: bytes {off}..{off + n} are not in buffer {b} "
                          f"({len(buffers[b])} bytes)", path=path)
    count = gb.want_int(ext, "count", eptr, path, minimum=1)
    mode = ext.get("mode", gb.MISSING)
    filt = ext.get("filter", "NONE")
    if mode not in MODES:
        raise gb.bad(f"{eptr}.mode", f"expected one of {', '.join(MODES)}, got {gb.show(mode)}",
                     path)
    if filt not in FILTERS:
        raise gb.bad(f"{eptr}.filter", f"expected one of {', '.join(FILTERS)}, got "
                     f"{gb.show(filt)}", path)
    if mode != "ATTRIBUTES":
        raise UnsupportedError(f"{eptr}: mode {mode} holds indices, not animation data; "
                               f"rotclean decodes ATTRIBUTES views only", path=path)
    if stride % 4 or stride > 256:
        raise gb.bad(f"{eptr}.byteStride", f"ATTRIBUTES needs a multiple of 4 up to 256, "
                     f"got {stride}", path)
    src = np.frombuffer(memoryview(buffers[b]).cast("B")[off:off + n], dtype=np.uint8)
    try:
        raw = mo.decode_vertex_buffer(count, stride, src)
        data = np.ascontiguousarray(raw).view(np.uint8).reshape(-1)
        if filt == "QUATERNION":
            data = mo.decode_filter_quat(data, count, stride)
        elif filt == "OCTAHEDRAL":
            data = mo.decode_filter_oct(data, count, stride)
        elif filt == "EXPONENTIAL":
            data = mo.decode_filter_exp(data, count, stride)
    except (RuntimeError, ValueError) as exc:
        raise FormatError(f"{eptr}: cannot decode the compressed data ({exc})",
                          path=path) from None
    data = np.ascontiguousarray(data, dtype=np.uint8).reshape(-1)
    data.setflags(write=False)
    if hasattr(buffers, "decoded"):
        buffers.decoded[index] = data
    return data, stride


def reencodable(doc, buffers, view_index) -> tuple[int, int, str] | None:
    """``(fallback buffer, data buffer, extension name)`` when new data for an accessor of
    ``bufferViews[view_index]`` can be written compressed like it: an ATTRIBUTES view with
    filter NONE, a fallback buffer without data, and ``meshoptimizer`` installed."""
    views = doc.get("bufferViews") or []
    if type(view_index) is not int or not 0 <= view_index < len(views):
        return None
    view = views[view_index]
    found = extension(view)
    if found is None:
        return None
    name, ext = found
    fb, eb = view.get("buffer"), ext.get("buffer")
    if (ext.get("mode") != "ATTRIBUTES" or ext.get("filter", "NONE") != "NONE"
            or type(fb) is not int or type(eb) is not int
            or not 0 <= fb < len(buffers) or not 0 <= eb < len(buffers)
            or not isinstance(buffers[fb], NoData) or isinstance(buffers[eb], NoData)
            or not available()):
        return None
    return fb, eb, name


def encode_attributes(arr: np.ndarray) -> tuple[bytes, int]:
    """``(encoded bytes, byteStride)`` of ``arr`` (count, ncomp) with the vertex codec
    (version 0); the element size must be a multiple of 4."""
    import meshoptimizer as mo
    arr = np.ascontiguousarray(arr)
    stride = arr.dtype.itemsize * (arr.shape[1] if arr.ndim > 1 else 1)
    mo.encode_vertex_version(0)
    rows = arr.view(np.uint8).reshape(arr.shape[0], stride)
    return mo.encode_vertex_buffer(rows, arr.shape[0], stride), stride
