"""Value conventions at the USD boundary (pinned by tests against ``XformOp.GetOpTransform``).

* ``xformOp:rotateABC`` (A, B, C a permutation of X, Y, Z) stores degrees packed **(X, Y, Z)**
  whatever the order; A is applied first (Gf matrices use row vectors: M = R_A * R_B * R_C),
  so it is the extrinsic scipy order ``"abc"``. rotclean's channel values are radians in the
  order of the order string (``"zyx"`` -> columns Z, Y, X), so the boundary reorders columns.
* ``xformOp:rotateX`` etc.: order ``"x"``, values (N, 1) radians.
* ``xformOp:orient`` (``quath``/``quatf``/``quatd``) and ``SkelAnimation.rotations``
  (``quatf[]``): ``numpy.array(Vt.Quat*Array)`` is already x, y, z, w (Gf stores the
  imaginary part first); ``Gf.Quat*(w, x, y, z)`` is the constructor order.

Numeric types: ``half``/``float``/``double`` become float16/32/64 on write-back.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pxr import Vt

#: rotate op type name (as in ``xformOp:<name>``) -> scipy extrinsic order
ROTATE_OPS = {
    "rotateX": "x", "rotateY": "y", "rotateZ": "z",
    "rotateXYZ": "xyz", "rotateXZY": "xzy", "rotateYXZ": "yxz",
    "rotateYZX": "yzx", "rotateZXY": "zxy", "rotateZYX": "zyx",
}
ORIENT_OP = "orient"
TRANSFORM_OP = "transform"

_PRECISION = {"h": "half", "f": "float", "d": "double"}
_DTYPE = {"half": np.float16, "float": np.float32, "double": np.float64}


@dataclass(frozen=True)
class ValueType:
    """How one USD value type maps to numpy."""
    type_name: str        # "float3", "quath", "quatf[]", ...
    kind: str             # "scalar" | "vec3" | "quat" | "quat_array" | "matrix"
    precision: str        # "half" | "float" | "double"

    @property
    def dtype(self):
        return _DTYPE[self.precision]

    @property
    def vt_array(self):
        """The Vt array class holding one sample's elements (or the samples of a vec/quat op)."""
        letter = self.precision[0]
        if self.kind == "vec3":
            return getattr(Vt, f"Vec3{letter}Array")
        if self.kind in ("quat", "quat_array"):
            return getattr(Vt, f"Quat{letter}Array")
        if self.kind == "matrix":
            return Vt.Matrix4dArray
        return None


def value_type(type_name: str) -> ValueType | None:
    """The :class:`ValueType` of a USD rotation type name, None if not a rotation type."""
    t = str(type_name)
    if t in ("half", "float", "double"):
        return ValueType(t, "scalar", t)
    if t in ("half3", "float3", "double3"):
        return ValueType(t, "vec3", t[:-1])
    if t in ("quath", "quatf", "quatd"):
        return ValueType(t, "quat", _PRECISION[t[-1]])
    if t == "matrix4d":                  # xformOp:transform (USD has no float matrix op)
        return ValueType(t, "matrix", "double")
    if t in ("quath[]", "quatf[]", "quatd[]"):
        return ValueType(t, "quat_array", _PRECISION[t[-3]])
    return None


def euler_permutation(order: str) -> list[int]:
    """Columns of USD's (X, Y, Z)-packed triple in the order of ``order``'s letters."""
    return ["xyz".index(c) for c in order.lower()]


def usd_to_euler(raw_deg: np.ndarray, order: str) -> np.ndarray:
    """USD degrees, (N, 1) or (N, 3) packed (X, Y, Z) -> radians in the order of ``order``."""
    raw = np.asarray(raw_deg, dtype=np.float64)
    if raw.shape[1] == 3:
        raw = raw[:, euler_permutation(order)]
    return np.deg2rad(raw)


def euler_to_usd(values_rad: np.ndarray, order: str) -> np.ndarray:
    """Inverse of :func:`usd_to_euler` (float64 degrees, USD packing)."""
    vals = np.rad2deg(np.asarray(values_rad, dtype=np.float64))
    if vals.shape[1] == 3:
        out = np.empty_like(vals)
        out[:, euler_permutation(order)] = vals
        return out
    return vals


def samples_to_numpy(values: list, vtype: ValueType) -> np.ndarray:
    """A list of time-sample values (Gf vectors/quats, floats, Vt quat arrays) -> float64.

    Shapes: scalar (N, 1), vec3 (N, 3), quat (N, 4) xyzw, quat_array (N, J, 4) xyzw.
    Raises ``TypeError``/``ValueError`` for values of another type or ragged arrays.
    """
    if vtype.kind == "scalar":
        return np.array(values, dtype=np.float64).reshape(-1, 1)
    if vtype.kind in ("vec3", "quat"):
        arr = np.array(vtype.vt_array(values), dtype=np.float64)
        return arr.reshape(len(values), 3 if vtype.kind == "vec3" else 4)
    if vtype.kind == "matrix":          # (N, 16) row-major, Gf's row-vector layout
        return np.array(vtype.vt_array(values), dtype=np.float64).reshape(len(values), 16)
    cls = vtype.vt_array
    arrays = [np.array(v if isinstance(v, cls) else cls(v), dtype=np.float64) for v in values]
    if not arrays:
        return np.zeros((0, 0, 4))
    n = arrays[0].shape[0]
    for i, a in enumerate(arrays):
        if a.shape != (n, 4):
            raise ValueError(f"sample {i} holds {a.shape[0]} rotations, sample 0 holds {n}")
    return np.stack(arrays)


def numpy_to_samples(raw: np.ndarray, vtype: ValueType):
    """Inverse of :func:`samples_to_numpy`: a sequence of values ready for
    ``Sdf.Layer.SetTimeSample``, rounded to the attribute's precision (for vec3/quat ops a
    Vt array, whose elements are made one at a time while iterating: cheaper than a list)."""
    cast = np.ascontiguousarray(raw, dtype=vtype.dtype)
    if vtype.kind == "scalar":
        return cast[:, 0].astype(np.float64).tolist()
    if vtype.kind in ("vec3", "quat"):
        return vtype.vt_array.FromNumpy(cast)
    if vtype.kind == "matrix":
        return vtype.vt_array.FromNumpy(cast.reshape(-1, 4, 4))
    cls = vtype.vt_array
    return [cls.FromNumpy(cast[i]) for i in range(cast.shape[0])]
