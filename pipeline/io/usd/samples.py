"""Sdf-level time samples: find the spec that holds an attribute's samples, read and author them.

The fast path of the USD module: one ``spec.GetInfo('timeSamples')`` per attribute to read, and
``Sdf.Layer.SetTimeSample`` under one ``Sdf.ChangeBlock`` to write, instead of one
``Usd.Attribute.Get/Set`` per sample (see bench/usd.py).

Times: a sample stored at layer time ``t`` in a layer reached through layer offset ``o``
(sublayer offset/scale, reference offset, timeCodesPerSecond scaling) sits at stage time
``o.scale * t + o.offset``; stage time codes / ``timeCodesPerSecond`` are seconds.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pxr import Sdf, Usd

__all__ = ["SampleSpec", "find_sample_spec", "read_time_samples", "author_time_samples",
           "to_stage_time", "to_layer_time", "snap_time_codes"]


@dataclass(frozen=True, eq=False)
class SampleSpec:
    """Where an attribute's time samples live: a spec in a layer plus its layer -> stage offset."""
    layer: Sdf.Layer
    path: Sdf.Path
    offset: Sdf.LayerOffset

    @property
    def spec(self) -> Sdf.AttributeSpec:
        return self.layer.GetAttributeAtPath(self.path)


def find_sample_spec(attr: Usd.Attribute) -> SampleSpec | None:
    """The strongest spec of ``attr`` that has time samples (the one value resolution uses
    when the resolve info source is time samples), with its composed layer offset."""
    for spec, offset in attr.GetPropertyStackWithLayerOffsets(Usd.TimeCode.Default()):
        if spec.HasInfo("timeSamples"):
            return SampleSpec(spec.layer, spec.path, offset)
    return None


def read_time_samples(spec: Sdf.AttributeSpec) -> tuple[np.ndarray, list]:
    """(layer times float64 (N,), values list) of a spec's ``timeSamples`` (sorted by time)."""
    samples = spec.GetInfo("timeSamples")
    times = np.fromiter(samples.keys(), dtype=np.float64, count=len(samples))
    return times, list(samples.values())


def to_stage_time(layer_times: np.ndarray, offset: Sdf.LayerOffset) -> np.ndarray:
    return offset.scale * np.asarray(layer_times, dtype=np.float64) + offset.offset


def to_layer_time(stage_times: np.ndarray, offset: Sdf.LayerOffset) -> np.ndarray:
    return snap_time_codes((np.asarray(stage_times, dtype=np.float64) - offset.offset)
                           / offset.scale)


def snap_time_codes(tc: np.ndarray, rel: float = 1e-9) -> np.ndarray:
    """Snap time codes within ``rel`` of an integer (or of a 1/1000 frame) onto it, so that
    float round trips through seconds do not write 12.000000000000002."""
    tc = np.asarray(tc, dtype=np.float64)
    for step in (1.0, 1e-3):
        near = np.round(tc / step) * step
        close = np.abs(tc - near) <= rel * np.maximum(1.0, np.abs(tc))
        tc = np.where(close, near, tc)
    return tc


def ensure_attribute_spec(layer: Sdf.Layer, path: Sdf.Path, type_name: str) -> Sdf.AttributeSpec:
    """The attribute spec at ``path`` in ``layer``, created (as ``over`` prims and a
    non-custom varying attribute of ``type_name``) if missing."""
    spec = layer.GetAttributeAtPath(path)
    if spec is not None:
        return spec
    prim_spec = Sdf.CreatePrimInLayer(layer, path.GetPrimPath())
    return Sdf.AttributeSpec(prim_spec, path.name, Sdf.ValueTypeNames.Find(type_name),
                             Sdf.VariabilityVarying, False)


def author_time_samples(layer: Sdf.Layer, path: Sdf.Path, type_name: str,
                        layer_times: np.ndarray, values) -> None:
    """Replace the time samples of the attribute at ``path`` in ``layer`` (created if needed)."""
    ensure_attribute_spec(layer, path, type_name)
    times = np.asarray(layer_times, dtype=np.float64).tolist()
    with Sdf.ChangeBlock():
        spec = layer.GetAttributeAtPath(path)
        spec.ClearInfo("timeSamples")
        set_sample = layer.SetTimeSample
        for t, v in zip(times, values):
            set_sample(path, t, v)
