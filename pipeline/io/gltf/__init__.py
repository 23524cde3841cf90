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
* channels whose key times changed (``reduce``, ``resample``) store each distinct accessor
  once: equal new accessors (same properties and bytes) are one accessor that every sampler
  needing it uses (one-key constants share one input; equal still poses across animations
  one output), and their data goes to one view per buffer;
* buffer views that only the old data used are dropped and their buffer compacted (kept
  views keep their offset modulo 16, so every alignment survives); accessor indices are
  stable, except that source accessors no sampler uses after sharing are dropped (accessors
  the writer added take their slots first; the rest close up, every reference renumbered;
  in a file with extensions rotclean does not know, which might hold accessor indices, a
  mesh or skin accessor is never renumbered: a freed slot before one keeps its own data);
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
from .reader import (
                   FORMAT,
                   ROTATION_OUTPUT_TYPES,
                   SUFFIXES,
                   GltfAsset,
                   channel_target,
                   from_gltf,
                   iter_channels,
                   read,
)
from .stream import stream_file
from .writer import apply, to_bytes, write

__all__ = ["FORMAT", "SUFFIXES", "ROTATION_OUTPUT_TYPES", "GltfAsset", "read", "from_gltf",
           "apply", "write", "to_bytes", "stream_file", "iter_channels", "channel_target"]
