"""USD (.usd/.usda/.usdc/.usdz) on usd-core: rotation channels in, cleaned samples back out.

Reading (:func:`read`, :func:`from_stage`) makes one channel per time-sampled rotation:

* ``xformOp:orient`` (quath/quatf/quatd) -> ``"quat"``, values xyzw;
* ``xformOp:rotateX/Y/Z[:suffix]`` -> ``"euler"`` order ``"x"``..., values (N, 1) radians;
* ``xformOp:rotateABC[:suffix]`` -> ``"euler"`` order ``"abc"`` (extrinsic; A applied first),
  values radians **in the order of the order string** (USD packs (X, Y, Z); see convert.py);
* ``SkelAnimation.rotations`` (quatf[] per sample) -> one ``"quat"`` channel per joint,
  target ``</Anim.rotations[joint "Hips/Spine"]>``;
* ``xformOp:transform[:suffix]`` (matrix4d) -> ``"matrix"``, values (N, 16) row-major;
* any of these delivered by value clips (clips.py), and ``rotateX/Y/Z`` authored as splines
  (splines.py: the knots; ``meta["spline"]``).

Times are seconds: stage time codes / timeCodesPerSecond, where a sample stored in another
layer is mapped through that layer's offset/scale. ``!invert!`` entries are not attributes of
their own, so each attribute is read once. Ops that are not time-sampled are not channels.
Animated rotations under instance prototypes (not traversed, not editable through
instances), value blocks, template clips and splines on a USD that cannot evaluate them are
reported in ``asset.warnings`` (code ``unsupported``) and left alone. A reference, payload
or sublayer whose file is missing is an ``unresolved_asset`` warning; the rest is read.

Writing puts back only ``asset.changed_channels()``, in their attribute's own type,
precision and packing, at time codes (unchanged times are written bit-identical):

* :func:`write` -- a copy of the input (format from ``dst``'s suffix; ``.usd`` keeps the
  input's underlying format; ``.usdz`` packaged with UsdUtils with every sublayer offset
  kept, or, for a ``.usdz`` input, its entries edited and re-zipped in order). Samples stored in the root layer are edited in the copy;
  samples stored in other layers (sublayers, references) become overrides in the copy's
  root layer, so no file other than ``dst`` is written (except cleaned copies of value-clip
  layers, next to ``dst``). Relative asset paths are re-anchored when ``dst`` is in another
  folder; paths to the other files of a batch (``siblings``) point at their outputs.
* :func:`write_in_place` -- edit the layer(s) that hold the samples, each replaced atomically
  (a ``.usdz`` holding samples, the input or one it references, is repackaged).
* :func:`write_override` -- a new layer that sublayers the input and holds only the cleaned
  opinions (non-destructive, USD-native).
* :func:`apply` -- author into a live stage's edit target (for ``clean_stage``).

The ``pxr`` used is imported and checked first by :func:`pipeline.io.usd_version.import_pxr`
(inside Blender: Blender's own build; too old a USD: a one-line error naming both versions).
"""
from ..usd_version import import_pxr

import_pxr()

from .reader import SUFFIXES, SampleSource, UsdKey, from_stage, read  # noqa: E402
from .writer import apply, write, write_in_place, write_override  # noqa: E402

__all__ = ["SUFFIXES", "read", "from_stage", "write", "write_in_place", "write_override",
           "apply", "UsdKey", "SampleSource"]
