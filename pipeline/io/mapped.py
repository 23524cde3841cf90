"""Arrays over read-only memory-mapped input files, named so that another process can map
the same bytes itself (:mod:`pipeline.offload`: a worker reads a channel's keys from the
file instead of receiving a pickled copy of them).

:func:`map_file` maps a file read-only and remembers which file it is (path, device, inode,
size, modification time). :func:`describe` names an array whose memory lies in such a mapping
(file, byte offset, dtype, shape, strides), or an immutable array :func:`note_copy` recorded
as a dtype conversion of one (the float64 key times a reader decodes from the stored
float32 ones); ``None`` for any other array (it then travels as it is). :func:`load`, in
any process, maps the named file (once; it must still be the same file, else
:class:`StaleFile`) and gives the array: the same bytes, read-only, no copy for a view
(a copy is converted again, once per process)."""
from __future__ import annotations

import mmap
import os
import threading
import weakref

import numpy as np

__all__ = ["map_file", "describe", "note_copy", "load", "release", "drop_pages", "StaleFile"]


class StaleFile(OSError):
    """The file :func:`load` should map is not the one described any more (moved, replaced,
    changed since it was mapped)."""


_LOCK = threading.Lock()
#: id(mmap) -> (weak reference to it, file identity, address of its first byte, its size)
_MAPS: dict[int, tuple] = {}
#: id(array) -> (weak reference to it, description) of the arrays :func:`note_copy` named
_COPIES: dict[int, tuple] = {}


def _identity(path: str, st: os.stat_result) -> tuple:
    return (path, st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


def _address(mm) -> int:
    return np.frombuffer(mm, np.uint8, count=1).__array_interface__["data"][0]


def _forget(table: dict, key: int) -> None:
    with _LOCK:
        table.pop(key, None)


def map_file(f) -> mmap.mmap:
    """Map the open file ``f`` (not empty) read-only and remember it for :func:`describe`."""
    st = os.fstat(f.fileno())
    mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    entry = (weakref.ref(mm), _identity(os.path.abspath(f.name), st), _address(mm), len(mm))
    with _LOCK:
        _MAPS[id(mm)] = entry
    weakref.finalize(mm, _forget, _MAPS, id(mm))
    return mm


def _mapping_of(a: np.ndarray):
    b = a
    while isinstance(b, np.ndarray):
        b = b.base
    if isinstance(b, memoryview):
        b = b.obj
    entry = _MAPS.get(id(b)) if isinstance(b, mmap.mmap) else None
    if entry is None or entry[0]() is not b:
        return None
    return entry


def describe(a) -> tuple | None:
    """A picklable name of ``a`` for :func:`load` when ``a`` is read-only and lies in a
    mapping of :func:`map_file` (or was recorded by :func:`note_copy`), else ``None``."""
    if not isinstance(a, np.ndarray) or a.flags.writeable:
        return None
    noted = _COPIES.get(id(a))
    if noted is not None and noted[0]() is a:
        return noted[1]
    entry = _mapping_of(a)
    if entry is None or a.dtype.hasobject or any(s < 0 for s in a.strides):
        return None
    offset = a.__array_interface__["data"][0] - entry[2]
    extent = offset + (sum((n - 1) * s for n, s in zip(a.shape, a.strides)) + a.itemsize
                       if a.size else 0)
    if not 0 <= offset <= extent <= entry[3]:
        return None
    return ("view", entry[1], offset, a.dtype.str, a.shape, a.strides)


def note_copy(copy: np.ndarray, source: np.ndarray) -> None:
    """Record that ``copy`` (read-only: it cannot change) is ``source.astype(copy.dtype)``,
    so that :func:`describe` names it by ``source`` (when ``source`` is a mapped view)."""
    if copy.flags.writeable or copy.shape != source.shape:
        return
    d = describe(source)
    if d is None or d[0] != "view":
        return
    with _LOCK:
        _COPIES[id(copy)] = (weakref.ref(copy), ("copy", d, copy.dtype.str))
    weakref.finalize(copy, _forget, _COPIES, id(copy))


#: in the loading process: file identity -> mapping, and description -> converted copy
_OPENED: dict[tuple, mmap.mmap] = {}
_CONVERTED: dict[tuple, np.ndarray] = {}
_KEEP = 4      # files mapped and copies kept at most (the oldest are dropped)


def _opened(ident: tuple) -> mmap.mmap:
    mm = _OPENED.pop(ident, None)
    if mm is None:
        try:
            with open(ident[0], "rb") as f:
                if _identity(ident[0], os.fstat(f.fileno())) != ident:
                    raise StaleFile(f"{ident[0]} changed since it was read")
                mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        except StaleFile:
            raise
        except (OSError, ValueError) as exc:
            raise StaleFile(f"{ident[0]}: cannot map it again ({exc})") from None
    _OPENED[ident] = mm                       # most recent last
    while len(_OPENED) > _KEEP:
        del _OPENED[next(iter(_OPENED))]      # (its arrays keep the mapping alive)
    return mm


def load(desc: tuple) -> np.ndarray:
    """The array :func:`describe` named (read-only)."""
    if desc[0] == "copy":
        a = _CONVERTED.pop(desc, None)
        if a is None:
            a = load(desc[1]).astype(np.dtype(desc[2]))
            a.setflags(write=False)
        _CONVERTED[desc] = a
        while len(_CONVERTED) > _KEEP:
            del _CONVERTED[next(iter(_CONVERTED))]
        return a
    _, ident, offset, dtype, shape, strides = desc
    a = np.ndarray(shape, np.dtype(dtype), buffer=_opened(ident), offset=offset,
                   strides=strides)
    a.setflags(write=False)
    return a


def drop_pages(mm: mmap.mmap) -> None:
    """Drop the resident pages of the mapping ``mm`` (re-read from the page cache if touched
    again; a no-op where ``madvise`` is missing)."""
    if hasattr(mmap, "MADV_DONTNEED"):
        try:
            mm.madvise(mmap.MADV_DONTNEED)
        except (OSError, ValueError):
            pass


def release() -> None:
    """Drop the resident pages of the files :func:`load` mapped (they are read again from
    the page cache when touched)."""
    for mm in list(_OPENED.values()):
        drop_pages(mm)
