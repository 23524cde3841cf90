"""The channel model shared by the core, the format modules and the API.

A :class:`RotationChannel` is immutable: arrays are read-only and operations return new
channels (``channel.replace(values=...)``).

Conventions
-----------
* ``times``: float64 seconds, shape (N,).
* ``values``: quaternions (N, 4) in **x, y, z, w** order (float64; a reader may hand over its
  stored float32 array instead, read-only, as the glTF stream path does: the core and the clean
  accept both and keep float32 where no precision is needed, a writable float32 array is
  converted to float64 as any other input), or Euler angles (N, k) in **radians**
  where k == len(order) (k == 1 for single-axis ops such as USD ``rotateZ``).
* Euler ``order``: scipy-style, lowercase = extrinsic (fixed axes), uppercase = intrinsic.
  Values are packed in the order of the letters (for USD ``rotateXYZ``: X, Y, Z with order ``"xyz"``).
* ``interpolation``: ``"STEP"``, ``"LINEAR"`` or ``"CUBICSPLINE"``; CUBICSPLINE carries
  ``in_tangents``/``out_tangents`` of the same shape as ``values`` (glTF semantics: tangents are
  per second, the Hermite formula scales them by the segment duration).
* ``target``: a human-readable name of where the channel lives, USD-style
  ``</Rig/Arm.xformOp:rotateXYZ>`` or glTF-style ``animations[0].channels[3] (node "arm")``.
* ``key``: an opaque, format-specific handle the writer uses to put the channel back.
* ``meta``: free-form, read-only facts the reader wants to pass on (e.g. ``"precision"``,
  ``"component_type"``, ``"default_fps"``).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from .core.sampling import immutable

QUAT = "quat"
EULER = "euler"
#: 4x4 transform matrices (USD ``xformOp:transform``), values (N, 16) row-major, row vectors
MATRIX = "matrix"
REPRESENTATIONS = (QUAT, EULER, MATRIX)

STEP = "STEP"
LINEAR = "LINEAR"
CUBICSPLINE = "CUBICSPLINE"
INTERPOLATIONS = (STEP, LINEAR, CUBICSPLINE)

__all__ = ["RotationChannel", "KeyPatch", "QUAT", "EULER", "MATRIX", "STEP", "LINEAR",
           "CUBICSPLINE", "REPRESENTATIONS", "INTERPOLATIONS"]


def _frozen(a, ndim, name, stored=False):
    if a is None:
        return None
    if (isinstance(a, np.ndarray) and (a.dtype == np.float64 or (stored and a.dtype == np.float32))
            and immutable(a)):
        # already an immutable float64 array: share it (no copy of big tracks); values may
        # also be an immutable float32 array, a reader's stored precision (see RotationChannel)
        arr = a
    else:
        arr = np.array(a, dtype=np.float64, copy=True)
    if arr.ndim != ndim:
        raise ValueError(f"Expected `{name}` to have {ndim} dimension(s), got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class RotationChannel:
    target: str
    times: np.ndarray
    values: np.ndarray
    representation: str = QUAT
    order: str | None = None
    interpolation: str = LINEAR
    in_tangents: np.ndarray | None = None
    out_tangents: np.ndarray | None = None
    key: Any = None
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "times", _frozen(self.times, 1, "times"))
        set_(self, "values", _frozen(self.values, 2, "values", stored=True))
        set_(self, "in_tangents", _frozen(self.in_tangents, 2, "in_tangents"))
        set_(self, "out_tangents", _frozen(self.out_tangents, 2, "out_tangents"))
        set_(self, "meta", MappingProxyType(dict(self.meta)))
        if self.representation not in REPRESENTATIONS:
            raise ValueError(f"Expected `representation` to be one of {REPRESENTATIONS}, "
                             f"got {self.representation!r}")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"Expected `interpolation` to be one of {INTERPOLATIONS}, "
                             f"got {self.interpolation!r}")
        n = self.times.shape[0]
        if self.values.shape[0] != n:
            raise ValueError(f"{self.target}: {n} times but {self.values.shape[0]} values")
        if self.representation == QUAT:
            if self.values.shape[1] != 4:
                raise ValueError(f"{self.target}: quaternion values must have shape (N, 4), "
                                 f"got {self.values.shape}")
        elif self.representation == MATRIX:
            if self.values.shape[1] != 16:
                raise ValueError(f"{self.target}: matrix values must have shape (N, 16), "
                                 f"got {self.values.shape}")
        else:
            if not self.order or self.values.shape[1] != len(self.order):
                raise ValueError(f"{self.target}: Euler values of order {self.order!r} must have "
                                 f"shape (N, {len(self.order or '')}), got {self.values.shape}")
        if self.interpolation == CUBICSPLINE:
            for nm in ("in_tangents", "out_tangents"):
                t = getattr(self, nm)
                if t is None or t.shape != self.values.shape:
                    raise ValueError(f"{self.target}: CUBICSPLINE needs `{nm}` of shape "
                                     f"{self.values.shape}")

    @property
    def num_keys(self) -> int:
        return int(self.times.shape[0])

    @property
    def is_quat(self) -> bool:
        return self.representation == QUAT

    def __reduce__(self):
        # (meta is a read-only proxy, which does not pickle: sent as a dict; worker processes
        # receive channels, see pipeline.offload)
        f = {k.name: getattr(self, k.name) for k in dataclasses.fields(self)}
        f["meta"] = dict(self.meta)
        return (_rebuild, (f,))

    def replace(self, **changes) -> "RotationChannel":
        """A new channel with the given fields replaced."""
        return dataclasses.replace(self, **changes)

    def __repr__(self) -> str:
        o = f" {self.order}" if self.order else ""
        return (f"RotationChannel({self.target}, {self.representation}{o}, "
                f"{self.interpolation}, {self.num_keys} keys)")


@dataclass(frozen=True, eq=False)
class KeyPatch:
    """A cleaned channel given as the keys that changed: ``source`` with ``values[rows] =
    keys`` (same times, interpolation and tangents). ``clean_channel(..., patch=True)``
    returns one for a quaternion fix (normalized keys, sign flips) so that a writer keeping
    the stored keys (the glTF stream path) needs no new copy of the whole track, nor a
    comparison of every key to find the changed ones.

    ``rows``: sorted key indices (int64); ``keys``: their new values, ``(len(rows), k)`` in
    ``source.values``'s dtype."""
    source: RotationChannel
    rows: np.ndarray
    keys: np.ndarray

    def new_values(self) -> np.ndarray:
        """The new values array (a new, writeable copy of the source's)."""
        out = np.array(self.source.values)
        out[self.rows] = self.keys
        return out

    def channel(self) -> RotationChannel:
        """The new channel (the one ``clean_channel`` without ``patch`` returns)."""
        v = self.new_values()
        v.setflags(write=False)
        return self.source.replace(values=v)


def _rebuild(fields: dict) -> RotationChannel:
    for v in fields.values():          # unpickled arrays are fresh: frozen, they are kept
        if isinstance(v, np.ndarray):  # as they are (a stored float32 stays float32)
            v.setflags(write=False)
    return RotationChannel(**fields)
