"""Value clips (``UsdClipsAPI``): rotations delivered by clip layers, read in stage time, and
the cleaned samples written back into (copies of) the clip layers.

Reading: for an attribute whose value resolves from clips, the clip set that delivers it is
found on its prim or an ancestor (clip sets apply to namespace descendants), the channel's
samples are the stage's own (``attr.GetTimeSamples()``, ``attr.Get(t)``), so ``active`` and
non-linear ``times`` (holds, loops, jumps) are whatever USD makes of them. Each stage sample
is mapped to ``(clip index, clip time)`` with the set's ``active`` and ``times`` (piecewise
linear, the later entry of a jump wins, held beyond the ends), and the mapping is checked
against the clip layer's own sample, so a write can only author where a stage sample came
from.

Writing (:func:`clip_writes`): the cleaned value of every stage sample goes to its clip
layer at its clip time. A clip sample reached from several stage times (a loop) must get
the same value from each, or the write is refused. Clip-delivered channels keep their keys
under ``--resample`` (their keys live in clip time; see ``clean``'s ``fixed_times``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Usd

from ...errors import ChannelDataError

__all__ = ["ClipSource", "clip_source", "clip_writes", "ClipWrite"]


@dataclass(frozen=True, eq=False)
class ClipSource:
    """Everything the writer needs about one clip-delivered attribute (duck-types
    :class:`~pipeline.io.usd.reader.SampleSource`; ``where`` is None)."""
    attr_path: Sdf.Path
    vtype: object
    op: str
    order: str | None
    layer_times: np.ndarray          # clip times of the stage samples
    stage_times: np.ndarray
    raw: np.ndarray
    joints: tuple[str, ...] = ()
    clip_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.intp))
    layers: tuple = ()               # Sdf.Layer per clip (assetPaths order)
    spec_path: Sdf.Path = Sdf.Path()  # the attribute's path inside the clip layers
    clip_set: str = "default"
    anchor: Sdf.Path = Sdf.Path()    # prim carrying the clip set (stage path)
    where: None = None


def _mapping(pairs, t) -> np.ndarray:
    """Clip time of stage times ``t`` under a ``times`` list [(stage, clip), ...]."""
    if len(pairs) == 0:
        return np.asarray(t, dtype=np.float64).copy()
    a = np.asarray([(float(s), float(c)) for s, c in pairs])
    st, ct = a[:, 0], a[:, 1]
    if st.size == 1:
        return np.full(np.shape(t), ct[0])
    j = np.clip(np.searchsorted(st, t, side="right") - 1, 0, st.size - 2)
    span = st[j + 1] - st[j]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(span > 0, (t - st[j]) / np.where(span > 0, span, 1.0), 1.0)
    out = ct[j] + np.clip(u, 0.0, 1.0) * (ct[j + 1] - ct[j])
    before = t < st[0]
    return np.where(before, ct[0], out)


def _active(pairs, t) -> np.ndarray:
    a = np.asarray([(float(s), int(i)) for s, i in pairs]) if len(pairs) else np.zeros((0, 2))
    if a.shape[0] == 0:
        return np.zeros(np.shape(t), dtype=np.intp)
    k = np.clip(np.searchsorted(a[:, 0], t, side="right") - 1, 0, a.shape[0] - 1)
    return a[k, 1].astype(np.intp)


def _clip_anchor(prim: Usd.Prim, attr: Usd.Attribute):
    """(anchor prim, clip set name, spec path) of the clip set delivering ``attr``."""
    p = prim
    while p and p.IsValid() and not p.IsPseudoRoot():
        api = Usd.ClipsAPI(p)
        clips = api.GetClips()
        for name in clips.keys():
            prim_path = api.GetClipPrimPath(name)
            if not prim_path:
                continue
            spec = attr.GetPath().ReplacePrefix(p.GetPath(), Sdf.Path(prim_path))
            yield p, name, spec
        p = p.GetParent()


def clip_source(attr: Usd.Attribute, op: str, vtype, order, joints, to_numpy):
    """A :class:`ClipSource` and the raw samples for a clip-delivered ``attr``, or
    ``(None, reason)`` when the clip set cannot be mapped (template clips, a clip layer that
    does not open, samples the mapping does not explain)."""
    prim = attr.GetPrim()
    stage_times = np.asarray(attr.GetTimeSamples(), dtype=np.float64)
    values = [attr.Get(t) for t in stage_times]
    raw = to_numpy(values)
    reason = "no clip set with explicit assetPaths delivers it"
    for anchor, name, spec_path in _clip_anchor(prim, attr):
        api = Usd.ClipsAPI(anchor)
        assets = list(api.GetClipAssetPaths(name) or [])
        if not assets:
            if api.GetClipTemplateAssetPath(name):
                reason = "template clips (templateAssetPath) are not mapped"
            continue
        layers = []
        for a in assets:
            layer = Sdf.Layer.FindOrOpen(a.resolvedPath) if a.resolvedPath else None
            layers.append(layer)
        # active/times are in the time of the layer authoring the clip set
        local = _clip_set_time(anchor, stage_times)
        idx = _active(list(api.GetClipActive(name) or []), local)
        ct = _mapping(list(api.GetClipTimes(name) or []), local)
        if idx.size and (idx.max() >= len(layers) or any(layers[i] is None for i in set(idx))):
            reason = "a clip layer it uses does not resolve"
            continue
        hits = [layers[i].GetAttributeAtPath(spec_path) is not None for i in sorted(set(idx))]
        if not all(hits):
            continue
        ct = _snap_to_samples(layers, spec_path, idx, ct)
        ok = _verify(layers, spec_path, idx, ct, raw, to_numpy)
        if not ok:
            reason = "its stage samples do not match the clip layers' samples"
            continue
        src = ClipSource(attr.GetPath(), vtype, op, order, ct, stage_times, raw, joints,
                         idx, tuple(layers), spec_path, name, anchor.GetPath())
        return src, raw
    return None, reason


def _clip_set_time(anchor: Usd.Prim, stage_times: np.ndarray) -> np.ndarray:
    """Stage times in the time of the strongest layer authoring ``clips`` on ``anchor``
    (through its sublayer/reference offset)."""
    for spec, offset in anchor.GetPrimStackWithLayerOffsets():
        if spec.HasInfo("clips"):
            return (stage_times - offset.offset) / offset.scale
    return stage_times


def _snap_to_samples(layers, spec_path, idx, ct) -> np.ndarray:
    """Clip times within rounding of a clip sample become that sample's time: USD adds a
    stage sample just before a jump in ``times`` (the left limit), whose clip time is the
    sample's time minus a few 1e-9."""
    ct = ct.copy()
    for i in sorted(set(idx.tolist())):
        have = np.asarray(sorted(layers[i].ListTimeSamplesForPath(spec_path)), np.float64)
        if have.size == 0:
            continue
        sel = np.flatnonzero(idx == i)
        j = np.clip(np.searchsorted(have, ct[sel]), 1, max(have.size - 1, 1))
        last = have.size - 1
        cand = np.stack([have[np.minimum(j - 1, last)], have[np.minimum(j, last)]])
        near = cand[np.argmin(np.abs(cand - ct[sel]), axis=0), np.arange(sel.size)]
        close = np.abs(near - ct[sel]) <= 1e-6 * np.maximum(1.0, np.abs(near))
        ct[sel] = np.where(close, near, ct[sel])
    return ct


def _verify(layers, spec_path, idx, ct, raw, to_numpy) -> bool:
    """Each stage sample that sits on a clip sample equals it (so writing back there is
    writing what the stage showed)."""
    for i in sorted(set(idx.tolist())):
        layer = layers[i]
        sel = np.flatnonzero(idx == i)
        on = [k for k in sel if layer.QueryTimeSample(spec_path, float(ct[k])) is not None]
        if not on:
            continue
        got = to_numpy([layer.QueryTimeSample(spec_path, float(ct[k])) for k in on])
        if got.shape != raw[on].shape or not np.array_equal(got, raw[on]):
            return False
    return True


@dataclass
class ClipWrite:
    """New samples for one clip layer: ``(spec path, type name, clip times, values)``."""
    layer: Sdf.Layer
    items: list = field(default_factory=list)


def clip_writes(edits) -> list[ClipWrite]:
    """Group clip edits by clip layer; refuse a clip sample that two stage samples (a loop)
    would give different values."""
    out: dict[str, ClipWrite] = {}
    for e in edits:
        src: ClipSource = e.src
        if e.stage_times.shape != src.stage_times.shape or not np.array_equal(
                e.stage_times, src.stage_times):
            raise ChannelDataError("value-clip samples keep their times (their keys live in "
                                   "clip time)", target=f"<{src.attr_path}>")
        vals = list(e.values)
        for i in sorted(set(src.clip_index.tolist())):
            sel = np.flatnonzero(src.clip_index == i)
            by_time: dict[float, object] = {}
            for k in sel:
                t = float(src.layer_times[k])
                if t in by_time and by_time[t] != vals[k]:
                    raise ChannelDataError(
                        f"clip time {t:g} of {src.layers[i].GetDisplayName()} is played at "
                        f"several stage times that need different values (a looping clip); "
                        f"not written", target=f"<{src.attr_path}>")
                by_time[t] = vals[k]
            layer = src.layers[i]
            # only what differs from the clip (a clip nothing changed in is not copied)
            times = np.array(sorted(t for t, v in by_time.items()
                                    if layer.QueryTimeSample(src.spec_path, t) != v))
            if times.size == 0:
                continue
            w = out.setdefault(layer.identifier, ClipWrite(layer))
            w.items.append((src.spec_path, e.type_name, times, [by_time[t] for t in times]))
    return list(out.values())


def author_clip_write(layer: Sdf.Layer, w: ClipWrite) -> None:
    """Set the new samples (only at the given clip times; other samples stay)."""
    with Sdf.ChangeBlock():
        for path, _type, times, values in w.items:
            for t, v in zip(times.tolist(), values):
                layer.SetTimeSample(path, t, v)


def copy_name(dst_stem: str, layer: Sdf.Layer) -> str:
    """File name of the cleaned copy of a clip layer written next to output ``dst``."""
    return f"{dst_stem}.{os.path.basename(layer.realPath or layer.identifier)}"
