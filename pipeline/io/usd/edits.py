"""USD edits: the new samples of each changed channel, in its attribute's native type,
precision and packing, at time codes in the layer that holds them."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pxr import Sdf

from ...asset import Asset
from ...errors import ChannelDataError
from ...model import RotationChannel
from .convert import euler_to_usd, numpy_to_samples
from .reader import SKEL_ROTATIONS, SampleSource, UsdKey
from .samples import author_time_samples, snap_time_codes, to_layer_time
from .splines import SplineSource, author_spline_edit


@dataclass
class Edit:
    """New samples for one attribute, in its native type."""
    src: SampleSource
    stage_times: np.ndarray       # time codes
    layer_times: np.ndarray       # time codes in the source layer
    values: object                # sequence ready for Sdf.Layer.SetTimeSample
    to_samples: bool = False      # a spline written as time samples (spline_to_samples)

    @property
    def type_name(self) -> str:
        return self.src.vtype.type_name


def _tcps(asset: Asset) -> float:
    return float(asset.native.GetTimeCodesPerSecond())


def _times_for(ch: RotationChannel, orig: RotationChannel, src: SampleSource, tcps: float):
    """(stage time codes, source-layer time codes, same_times) for a channel to write."""
    if ch.times.shape == orig.times.shape and np.array_equal(ch.times, orig.times):
        return src.stage_times, src.layer_times, True
    kept = _subset(ch.times, orig.times)
    if kept is not None:   # a reduced channel: the authored time codes, exactly
        return src.stage_times[kept], src.layer_times[kept], False
    if ch.times.size and not np.all(np.diff(ch.times) > 0):
        raise ChannelDataError("times must be strictly increasing to be written",
                               target=ch.target)
    stage_tc = snap_time_codes(ch.times * tcps)
    return stage_tc, to_layer_time(stage_tc, src.where.offset), False


def _subset(times: np.ndarray, ref: np.ndarray):
    """Indices of ``times`` in ``ref`` when every time is one of ``ref``'s, else None."""
    if ref.size == 0 or times.size == 0:
        return None
    idx = np.clip(np.searchsorted(ref, times), 0, ref.size - 1)
    return idx if np.array_equal(ref[idx], times) else None


def _native_values(ch: RotationChannel, orig: RotationChannel, src_raw: np.ndarray,
                   src: SampleSource, same_times: bool) -> np.ndarray:
    """Channel values -> the attribute's float64 layout; samples the channel did not change
    are taken verbatim from the file (so they round-trip bit-identical)."""
    if ch.representation != orig.representation or (ch.order or None) != (orig.order or None):
        raise ChannelDataError(f"channel must stay {orig.representation} "
                               f"{orig.order or ''} to be written back".replace("  ", " "),
                               target=ch.target)
    raw = euler_to_usd(ch.values, src.order) if src.order else np.array(ch.values)
    if same_times:
        same = np.all(ch.values == orig.values, axis=1)
        raw[same] = src_raw[same]
    elif (kept := _subset(ch.times, orig.times)) is not None:   # reduced: kept keys verbatim
        same = np.all(ch.values == orig.values[kept], axis=1)
        raw[same] = src_raw[kept][same]
    return raw


def edits_of(asset: Asset) -> list[Edit]:
    """One :class:`Edit` per attribute that has a changed channel."""
    changed = asset.changed_channels()
    if not changed:
        return []
    tcps = _tcps(asset)
    current = {c.key: c for c in asset.channels}
    by_attr: dict[str, list[RotationChannel]] = {}
    for ch in changed:
        if not isinstance(ch.key, UsdKey) or ch.key.source is None:
            raise ChannelDataError("channel was not read from a USD stage", target=ch.target)
        by_attr.setdefault(ch.key.attr_path, []).append(ch)
    edits = []
    for attr_path, chans in by_attr.items():
        src = chans[0].key.source
        orig0 = asset.original[chans[0].key]
        stage_tc, layer_tc, same = _times_for(chans[0], orig0, src, tcps)
        if src.op != SKEL_ROTATIONS:
            raw = _native_values(chans[0], orig0, src.raw, src, same)
        else:
            keys = [UsdKey(attr_path, j) for j in range(len(src.joints))]
            chs = [current.get(k) or asset.original[k] for k in keys]
            for j, ch in enumerate(chs[1:], 1):
                mismatch = _times_mismatch(ch.times, chs[0].times)
                if mismatch:
                    raise ChannelDataError(
                        f"joint channels of one SkelAnimation must share times (USD stores "
                        f"one rotations array per time sample): joint {src.joints[j]!r} "
                        f"{mismatch} of joint {src.joints[0]!r}", target=ch.target)
            joints = [_native_values(ch, asset.original[k], src.raw[:, j, :], src, same)
                      for j, (k, ch) in enumerate(zip(keys, chs))]
            raw = np.stack(joints, axis=1)
        edits.append(Edit(src, stage_tc, layer_tc, numpy_to_samples(raw, src.vtype),
                          bool(chans[0].meta.get("spline_to_samples"))))
    return edits


def _times_mismatch(times: np.ndarray, ref: np.ndarray) -> str:
    """"" when equal, else how ``times`` differ from ``ref`` (for an error message)."""
    if times.shape != ref.shape:
        return f"has {times.size} keys, against the {ref.size} keys"
    diff = np.flatnonzero(times != ref)
    if diff.size == 0:
        return ""
    i = int(diff[0])
    return f"has key {i} at {times[i]:.9g} s, against {ref[i]:.9g} s"


def author_at_source(layer: Sdf.Layer, e: Edit) -> None:
    if isinstance(e.src, SplineSource):
        author_spline_edit(layer, e.src.where.path, e, stage_path=False)
        return
    author_time_samples(layer, e.src.where.path, e.type_name, e.layer_times, e.values)


def author_at_stage_path(layer: Sdf.Layer, e: Edit) -> None:
    """Author in a root-namespace layer with identity offset (a root layer / override layer)."""
    if isinstance(e.src, SplineSource):
        author_spline_edit(layer, e.src.attr_path, e, stage_path=True)
        return
    author_time_samples(layer, e.src.attr_path, e.type_name, e.stage_times, e.values)
