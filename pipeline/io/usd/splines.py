"""Splines (``Ts.Spline``, usd-core 26): single-axis rotate ops authored as splines.

Reading: one Euler channel per spline, its keys the knots (time in stage time, value in
radians; tangents, dual values, extrapolation and loops ride along in the source). The
channel has ``fixed_times`` (knots are not resampled unless ``spline_to_samples``) and an
``evaluate`` function: USD's own evaluation of the spline at any seconds, which a
``--resample --spline-to-samples`` samples.

Writing: a channel with the knots' times becomes the same spline with each knot's value (and
pre-value of a dual-valued knot) moved by what cleaning changed (a whole number of turns when
unrolled): slopes, widths, interpolation modes, extrapolation, loops and custom data kept. A
channel with other times (``spline_to_samples``) becomes time samples and the spline is
removed from that layer.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Usd

try:                                       # USD 25.02 (Blender 4.5's) has no Ts splines
    from pxr import Ts
except ImportError:                        # pragma: no cover - depends on the USD build
    Ts = None

from .samples import SampleSpec, author_time_samples, ensure_attribute_spec

__all__ = ["SplineSource", "spline_source", "author_spline_edit", "all_held"]


@dataclass(frozen=True, eq=False)
class SplineSource:
    """Duck-types :class:`~pipeline.io.usd.reader.SampleSource` for a spline attribute."""
    where: SampleSpec
    attr_path: Sdf.Path
    vtype: object
    op: str
    order: str | None
    layer_times: np.ndarray
    stage_times: np.ndarray
    raw: np.ndarray                          # knot values, degrees (N, 1)
    joints: tuple[str, ...] = ()
    spline: object = None                    # Ts.Spline
    pre_values: np.ndarray = field(default_factory=lambda: np.zeros(0))


def all_held(src: SplineSource) -> bool:
    """Every knot holds its value to the next (a stepped curve)."""
    return all(k.GetNextInterpolation() == Ts.InterpHeld
               for k in src.spline.GetKnots().values())


def find_spline_spec(attr: Usd.Attribute) -> SampleSpec | None:
    for spec, offset in attr.GetPropertyStackWithLayerOffsets(Usd.TimeCode.Default()):
        if spec.HasInfo("spline"):
            return SampleSpec(spec.layer, spec.path, offset)
        if spec.HasInfo("timeSamples") or spec.HasInfo("default"):
            return None
    return None


def spline_source(attr: Usd.Attribute, op: str, vtype, order):
    """``(SplineSource, evaluate)`` for a spline-valued rotate op, or ``(None, reason)``."""
    where = find_spline_spec(attr)
    if where is None:
        return None, "its spline is not the strongest opinion"
    spline = where.spec.GetInfo("spline")
    knots = list(spline.GetKnots().values())
    if not knots:
        return None, "its spline has no knots"
    times = np.array([k.GetTime() for k in knots], dtype=np.float64)
    raw = np.array([[float(k.GetValue())] for k in knots], dtype=np.float64)
    pre = np.array([float(k.GetPreValue()) if k.IsDualValued() else np.nan for k in knots])
    off = where.offset
    stage_times = off.scale * times + off.offset
    src = SplineSource(where, attr.GetPath(), vtype, op, order, times, stage_times, raw,
                       (), Ts.Spline(spline), pre)
    return src, _evaluator(src, off)


def _evaluator(src: SplineSource, offset):
    def evaluate(seconds, tcps, knots=None):
        """USD's value of the spline (radians, (N, 1)) at ``seconds``; ``knots``: new knot
        values (radians, (N, 1)) to evaluate the spline with instead (a cleaned channel)."""
        spline = src.spline if knots is None else _moved_spline(
            src, np.degrees(np.asarray(knots, dtype=np.float64)[:, 0]), None)
        tc = (np.asarray(seconds, dtype=np.float64) * tcps - offset.offset) / offset.scale
        vals = [spline.Eval(float(t)) for t in tc]      # None in a blocked segment
        return np.radians(np.array([[np.nan if v is None else float(v)] for v in vals]))
    return evaluate


def _moved_spline(src: SplineSource, new_deg: np.ndarray, offset):
    """The source spline with knot values moved to ``new_deg``; knot times mapped through
    ``offset`` (layer -> target layer), tangent widths scaled and slopes divided with it."""
    out = Ts.Spline(src.spline)
    out.ClearKnots()
    scale = 1.0 if offset is None else offset.scale
    for k, t, old, new, pre in zip(src.spline.GetKnots().values(), src.layer_times,
                                   src.raw[:, 0], new_deg, src.pre_values):
        k2 = Ts.Knot(k)
        shift = float(new) - float(old)
        k2.SetValue(type(k.GetValue())(float(k.GetValue()) + shift)
                    if shift else k.GetValue())
        if k.IsDualValued():
            k2.SetPreValue(float(pre) + shift)
        if offset is not None and not offset.IsIdentity():
            k2.SetTime(scale * float(t) + offset.offset)
            k2.SetPreTanWidth(k.GetPreTanWidth() * scale)
            k2.SetPostTanWidth(k.GetPostTanWidth() * scale)
            k2.SetPreTanSlope(k.GetPreTanSlope() / scale)
            k2.SetPostTanSlope(k.GetPostTanSlope() / scale)
        out.SetKnot(k2)
    return out


def author_spline_edit(layer: Sdf.Layer, path: Sdf.Path, e, *, stage_path: bool) -> None:
    """Author edit ``e`` of a spline source at ``path`` in ``layer`` (``stage_path``: a
    root-namespace layer with identity offset, so knot times are mapped to stage time)."""
    src: SplineSource = e.src
    times = e.stage_times if stage_path else e.layer_times
    spec = ensure_attribute_spec(layer, path, e.type_name)
    if e.to_samples:                               # spline_to_samples
        author_time_samples(layer, path, e.type_name, times, e.values)
        if spec.HasInfo("spline"):
            spec.ClearInfo("spline")
        return
    new_deg = np.array([float(v) for v in e.values])
    spline = _moved_spline(src, new_deg, src.where.offset if stage_path else None)
    spec.SetInfo("spline", spline)
