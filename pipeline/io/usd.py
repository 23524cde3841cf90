"""USD (.usd/.usda/.usdc/.usdz) on usd-core: rotation channels in, cleaned samples back out.

Reading (:func:`read`, :func:`from_stage`) makes one channel per time-sampled rotation:

* ``xformOp:orient`` (quath/quatf/quatd) -> ``"quat"``, values xyzw;
* ``xformOp:rotateX/Y/Z[:suffix]`` -> ``"euler"`` order ``"x"``..., values (N, 1) radians;
* ``xformOp:rotateABC[:suffix]`` -> ``"euler"`` order ``"abc"`` (extrinsic; A applied first),
  values radians **in the order of the order string** (USD packs (X, Y, Z); see usd_convert);
* ``SkelAnimation.rotations`` (quatf[] per sample) -> one ``"quat"`` channel per joint,
  target ``</Anim.rotations[joint "Hips/Spine"]>``.

Times are seconds: stage time codes / timeCodesPerSecond, where a sample stored in another
layer is mapped through that layer's offset/scale. ``!invert!`` entries are not attributes of
their own, so each attribute is read once. Ops that are not time-sampled are not channels.
Splines, value clips, animated ``xformOp:transform`` and animated rotations under instance
prototypes (not traversed, not editable through instances) are reported in
``asset.warnings`` (code ``unsupported``) and left alone.

Writing puts back only ``asset.changed_channels()``, in their attribute's own type,
precision and packing, at time codes (unchanged times are written bit-identical):

* :func:`write` -- a copy of the input (format from ``dst``'s suffix; ``.usd`` keeps the
  input's underlying format; ``.usdz`` packaged with UsdUtils with every sublayer offset
  kept, or, for a ``.usdz`` input, its entries edited and re-zipped in order). Samples stored in the root layer are edited in the copy;
  samples stored in other layers (sublayers, references) become overrides in the copy's
  root layer, so no file other than ``dst`` is written. Relative asset paths are re-anchored
  when ``dst`` is in another folder.
* :func:`write_in_place` -- edit the layer(s) that hold the samples, each replaced atomically
  (a ``.usdz`` holding samples, the input or one it references, is repackaged).
* :func:`write_override` -- a new layer that sublayers the input and holds only the cleaned
  opinions (non-destructive, USD-native).
* :func:`apply` -- author into a live stage's edit target (for ``clean_stage``).
"""
from __future__ import annotations

import os
import posixpath
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Ar, Sdf, Usd, UsdGeom, UsdSkel, UsdUtils

from ..asset import Asset
from ..core.problems import Problem, UNSUPPORTED, WARNING
from ..errors import (ChannelDataError, FormatError, OptionError, RotcleanError,
                      RotcleanIOError, UnsupportedError)
from ..model import EULER, LINEAR, QUAT, STEP, RotationChannel
from ..options import DEFAULTS
from .atomic import _oserror, atomic_outputs, check_writable
from .usd_convert import (ORIENT_OP, ROTATE_OPS, TRANSFORM_OP, ValueType, euler_to_usd,
                          numpy_to_samples, samples_to_numpy, usd_to_euler, value_type)
from .usd_diag import usd_call
from .usd_package import (LAYER_SUFFIXES, restore_sublayer_offsets, rezip, safe_extract,
                          underlying_format)
from .usd_samples import (SampleSpec, author_time_samples, find_sample_spec,
                          read_time_samples, snap_time_codes, to_layer_time, to_stage_time)

__all__ = ["SUFFIXES", "read", "from_stage", "write", "write_in_place", "write_override",
           "apply", "UsdKey", "SampleSource"]

SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")
_SKEL_ROTATIONS = "rotations"


# --------------------------------------------------------------------------- channel keys

@dataclass(frozen=True, eq=False)
class SampleSource:
    """Everything the writer needs about one attribute's samples as read.

    ``raw`` is the native layout in float64: degrees packed (X, Y, Z) (N, 3) or (N, 1) for
    rotate ops, xyzw (N, 4) for orient, xyzw (N, J, 4) for SkelAnimation rotations.
    """
    where: SampleSpec
    attr_path: Sdf.Path
    vtype: ValueType
    op: str                        # "rotateXYZ", "rotateZ", "orient", "rotations"
    order: str | None
    layer_times: np.ndarray
    stage_times: np.ndarray        # time codes
    raw: np.ndarray
    joints: tuple[str, ...] = ()


@dataclass(frozen=True)
class UsdKey:
    """Channel key: the attribute's stage path (and joint index for SkelAnimation rotations).
    ``source`` rides along but takes no part in equality/hashing."""
    attr_path: str
    joint: int | None = None
    source: SampleSource | None = field(default=None, compare=False, hash=False, repr=False)


# --------------------------------------------------------------------------- reading

def read(path) -> Asset:
    """Open a USD file and return its rotation channels (raises RotcleanError subclasses)."""
    p = Path(path)
    if p.suffix.lower() not in SUFFIXES:
        raise UnsupportedError(f"not a USD file suffix {p.suffix!r}; expected one of "
                               f"{', '.join(SUFFIXES)}", path=p)
    if not p.exists():
        raise RotcleanIOError("no such file", path=p)
    if p.is_dir():
        raise RotcleanIOError("is a folder, not a file", path=p)
    if not os.access(p, os.R_OK):
        raise RotcleanIOError("permission denied", path=p)
    if p.stat().st_size == 0:
        raise FormatError("not a readable USD file: the file is empty", path=p)
    with usd_call(p, "not a readable USD file"):
        stage = Usd.Stage.Open(str(p), Usd.Stage.LoadAll)
        if stage is None:
            raise FormatError("not a readable USD file", path=p)
        _reload_stale_layers(stage)
        errors = stage.GetCompositionErrors() if hasattr(stage, "GetCompositionErrors") else []
    if errors:
        raise FormatError(f"cannot compose the stage: {' '.join(str(errors[0]).split())}", path=p)
    return from_stage(stage, path=p)


def _reload_stale_layers(stage: Usd.Stage) -> None:
    """Layers stay cached in the layer registry while referenced; re-read any whose file
    changed on disk since (a clean ``Reload`` is a cheap timestamp check)."""
    for layer in stage.GetUsedLayers():
        if not layer.anonymous and not layer.dirty:
            layer.Reload()


def from_stage(stage: Usd.Stage, path=None) -> Asset:
    """An :class:`Asset` over an open stage (``asset.native`` is the stage)."""
    if path is None:
        real = stage.GetRootLayer().realPath
        path = Path(real) if real else None
    tcps = float(stage.GetTimeCodesPerSecond())
    if not tcps > 0:
        raise FormatError(f"timeCodesPerSecond must be positive, got {tcps:g}", path=path)
    interpolation = STEP if stage.GetInterpolationType() == Usd.InterpolationTypeHeld else LINEAR
    channels: list[RotationChannel] = []
    warnings: list[Problem] = []
    with usd_call(path, "cannot read the stage", FormatError):
        for prim in stage.Traverse():
            for attr, op in _rotation_attrs(prim):
                channels.extend(_channels_of(attr, op, tcps, interpolation, warnings, path))
        warnings.extend(_instanced_rotations(stage))
    return Asset(path=Path(path) if path is not None else None, format="usd",
                 channels=channels, native=stage, warnings=warnings)


def _rotation_attrs(prim: Usd.Prim):
    """(attribute, op) for every authored rotation-like attribute of ``prim``: rotate and
    orient ops, ``xformOp:transform`` (reported), SkelAnimation ``rotations``."""
    is_anim = prim.IsA(UsdSkel.Animation)
    for attr in prim.GetAuthoredAttributes():
        name = attr.GetName()
        if name.startswith("xformOp:"):
            op = name.split(":")[1]
            if op in ROTATE_OPS or op in (ORIENT_OP, TRANSFORM_OP):
                yield attr, op
        elif is_anim and name == _SKEL_ROTATIONS:
            yield attr, _SKEL_ROTATIONS


def _is_animated(attr: Usd.Attribute) -> bool:
    return attr.GetResolveInfo().GetSource() in (
        Usd.ResolveInfoSourceTimeSamples, Usd.ResolveInfoSourceValueClips,
        Usd.ResolveInfoSourceSpline) or (hasattr(attr, "HasSpline") and attr.HasSpline())


def _instanced_rotations(stage: Usd.Stage) -> list[Problem]:
    """Animated rotations under instance prototypes, which ``Traverse`` does not visit and
    which cannot be edited through the instances: one ``unsupported`` warning each, named
    by the first instance's path (the message says where the samples are authored)."""
    out = []
    first_instance = {}
    for proto in stage.GetPrototypes():
        instances = proto.GetInstances()
        if instances:
            first_instance[proto.GetPath()] = instances[0].GetPath()

    def public(path: Sdf.Path) -> Sdf.Path:
        """Map a path inside prototypes to one under the first instance (nested too)."""
        for _ in range(len(first_instance) + 1):
            root = Sdf.Path("/" + path.pathString.split("/")[1].split(".")[0])
            if root not in first_instance:
                break
            path = path.ReplacePrefix(root, first_instance[root])
        return path

    for proto in stage.GetPrototypes():
        instances = proto.GetInstances()
        if not instances:
            continue
        for prim in Usd.PrimRange(proto):
            for attr, _op in _rotation_attrs(prim):
                if not _is_animated(attr):
                    continue
                where = find_sample_spec(attr)
                authored = (f"; samples authored at <{where.path}> in "
                            f"{where.layer.GetDisplayName() or where.layer.identifier}"
                            if where is not None else "")
                name = f"<{public(attr.GetPath())}>"
                out.append(_unsupported(
                    name, max(attr.GetNumTimeSamples(), 1),
                    f"under an instance prototype shared by {len(instances)} instanceable "
                    f"prim(s); instanced rotations are not cleaned (make the prims "
                    f"non-instanceable to clean them){authored}"))
    return out


def _unsupported(target: str, count: int, message: str) -> Problem:
    return Problem(code=UNSUPPORTED, target=target, count=count, severity=WARNING,
                   message=message, fixable=False)


def _channels_of(attr: Usd.Attribute, op: str, tcps: float, interpolation: str,
                 warnings: list[Problem], path) -> list[RotationChannel]:
    target = f"<{attr.GetPath()}>"
    if hasattr(attr, "HasSpline") and attr.HasSpline():
        warnings.append(_unsupported(target, 1, "attribute carries a spline; not handled"))
        return []
    source = attr.GetResolveInfo().GetSource()
    if source == Usd.ResolveInfoSourceValueClips:
        warnings.append(_unsupported(target, attr.GetNumTimeSamples(),
                                     "samples come from value clips; not handled"))
        return []
    if source == Usd.ResolveInfoSourceSpline:
        warnings.append(_unsupported(target, 1, "attribute carries a spline; not handled"))
        return []
    if source != Usd.ResolveInfoSourceTimeSamples:
        return []                                   # not animated: left alone
    if op == TRANSFORM_OP:
        warnings.append(_unsupported(target, attr.GetNumTimeSamples(),
                                     "animated xformOp:transform matrix; decomposition "
                                     "is not handled"))
        return []
    vtype = value_type(attr.GetTypeName())
    expected = {ORIENT_OP: "quat", _SKEL_ROTATIONS: "quat_array"}.get(
        op, "scalar" if len(ROTATE_OPS.get(op, "")) == 1 else "vec3")
    if vtype is None or vtype.kind != expected:
        warnings.append(_unsupported(target, attr.GetNumTimeSamples(),
                                     f"unexpected value type {attr.GetTypeName()} for {op}"))
        return []
    where = find_sample_spec(attr)
    if where is None:                               # pragma: no cover - resolve info said so
        return []
    layer_times, values = read_time_samples(where.spec)
    try:
        raw = samples_to_numpy(values, vtype)
    except (TypeError, ValueError, RuntimeError) as exc:
        if any(isinstance(v, Sdf.ValueBlock) for v in values):
            warnings.append(_unsupported(target, len(values), "time samples contain value "
                                         "blocks; not handled"))
            return []
        raise ChannelDataError(f"time samples of type {vtype.type_name} cannot be read: "
                               f"{' '.join(str(exc).split())}", path=path, target=target)
    stage_times = to_stage_time(layer_times, where.offset)
    seconds = stage_times / tcps
    meta = {"precision": vtype.precision, "default_fps": tcps, "time_codes_per_second": tcps,
            "usd_type": vtype.type_name, "op": op}
    common = dict(times=seconds, interpolation=interpolation)

    if op == _SKEL_ROTATIONS:
        joints = tuple(str(j) for j in (UsdSkel.Animation(attr.GetPrim()).GetJointsAttr().Get()
                                        or ()))
        n_joints = raw.shape[1] if raw.ndim == 3 else 0
        if raw.size and len(joints) != n_joints:
            raise ChannelDataError(f"{n_joints} rotations per sample but {len(joints)} joints",
                                   path=path, target=target)
        src = SampleSource(where, attr.GetPath(), vtype, op, None, layer_times, stage_times,
                           raw, joints)
        return [RotationChannel(target=f'<{attr.GetPath()}[joint "{joint}"]>',
                                values=raw[:, j, :], representation=QUAT,
                                key=UsdKey(str(attr.GetPath()), j, src), meta=meta, **common)
                for j, joint in enumerate(joints) if raw.size]
    if op == ORIENT_OP:
        src = SampleSource(where, attr.GetPath(), vtype, op, None, layer_times, stage_times, raw)
        return [RotationChannel(target=target, values=raw, representation=QUAT,
                                key=UsdKey(str(attr.GetPath()), None, src), meta=meta, **common)]
    order = ROTATE_OPS[op]
    src = SampleSource(where, attr.GetPath(), vtype, op, order, layer_times, stage_times, raw)
    return [RotationChannel(target=target, values=usd_to_euler(raw, order),
                            representation=EULER, order=order,
                            key=UsdKey(str(attr.GetPath()), None, src), meta=meta, **common)]


# --------------------------------------------------------------------------- edits

@dataclass
class _Edit:
    """New samples for one attribute, in its native type."""
    src: SampleSource
    stage_times: np.ndarray       # time codes
    layer_times: np.ndarray       # time codes in the source layer
    values: object                # sequence ready for Sdf.Layer.SetTimeSample

    @property
    def type_name(self) -> str:
        return self.src.vtype.type_name


def _tcps(asset: Asset) -> float:
    return float(asset.native.GetTimeCodesPerSecond())


def _times_for(ch: RotationChannel, orig: RotationChannel, src: SampleSource, tcps: float):
    """(stage time codes, source-layer time codes, same_times) for a channel to write."""
    if ch.times.shape == orig.times.shape and np.array_equal(ch.times, orig.times):
        return src.stage_times, src.layer_times, True
    if ch.times.size and not np.all(np.diff(ch.times) > 0):
        raise ChannelDataError("times must be strictly increasing to be written",
                               target=ch.target)
    stage_tc = snap_time_codes(ch.times * tcps)
    return stage_tc, to_layer_time(stage_tc, src.where.offset), False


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
    return raw


def _edits(asset: Asset) -> list[_Edit]:
    """One :class:`_Edit` per attribute that has a changed channel."""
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
        if src.op != _SKEL_ROTATIONS:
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
        edits.append(_Edit(src, stage_tc, layer_tc, numpy_to_samples(raw, src.vtype)))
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


def _author_at_source(layer: Sdf.Layer, e: _Edit) -> None:
    author_time_samples(layer, e.src.where.path, e.type_name, e.layer_times, e.values)


def _author_at_stage_path(layer: Sdf.Layer, e: _Edit) -> None:
    """Author in a root-namespace layer with identity offset (a root layer / override layer)."""
    author_time_samples(layer, e.src.attr_path, e.type_name, e.stage_times, e.values)


# --------------------------------------------------------------------------- helpers

def _check_dst(dst: Path) -> None:
    if dst.suffix.lower() not in SUFFIXES:
        raise UnsupportedError(f"cannot write USD to suffix {dst.suffix!r}; expected one of "
                               f"{', '.join(SUFFIXES)}", path=dst)


def _export_args(dst: Path, source_real_path: str) -> dict:
    """A ``.usd`` output keeps the source's underlying format (a .usdz source: its root
    layer's); other suffixes name their format."""
    if dst.suffix.lower() != ".usd":
        return {}
    return {"format": underlying_format(source_real_path)}


def _export(layer: Sdf.Layer, tmp: Path, dst: Path, source_real_path: str) -> None:
    with usd_call(dst, "cannot write output", RotcleanIOError):
        ok = layer.Export(str(tmp), "", _export_args(dst, source_real_path))
    if not ok:
        raise RotcleanIOError("cannot write output: USD could not export the layer", path=dst)


def _package_path(stage: Usd.Stage) -> str | None:
    """The .usdz file the root layer lives in, or None."""
    root = stage.GetRootLayer()
    real = root.realPath or ""
    return real if real.lower().endswith(".usdz") else None


def _inner_path(layer: Sdf.Layer, package: str | None) -> str | None:
    """Path of ``layer`` inside ``package`` ("" for the package's root layer), else None."""
    if not package:
        return None
    real = layer.realPath or ""
    if real == package:
        return ""
    prefix = package + "["
    if real.startswith(prefix) and real.endswith("]"):
        return real[len(prefix):-1]
    return None


def _is_url(p: str) -> bool:
    """URLs and resolver-specific identifiers are left as they are."""
    head = p.split("[", 1)[0]
    return "://" in head or head.startswith("anon:")


def _relocate_asset_paths(layer: Sdf.Layer, src_dir: str, package: str | None,
                          dst_dir: str | None) -> None:
    """Re-anchor relative asset paths of a root layer copy moved from ``src_dir`` (or from
    inside ``package``) to ``dst_dir`` (None: make them absolute)."""
    src_dir = os.path.abspath(src_dir)
    if package is None and dst_dir is not None and os.path.abspath(dst_dir) == src_dir:
        return

    def moved(p: str) -> str:
        if not p or os.path.isabs(p) or _is_url(p):
            return p
        outer, bracket, rest = p.partition("[")
        if package is not None and not outer.startswith("../"):
            target, inner = package, posixpath.normpath(p)
            if dst_dir is None:
                return f"{target}[{inner}]"
            return f"{_rel(target, dst_dir)}[{inner}]"
        target = os.path.normpath(os.path.join(src_dir, outer))
        new = target if dst_dir is None else _rel(target, dst_dir)
        return new + bracket + rest

    offsets = list(layer.subLayerOffsets)      # ModifyAssetPaths drops sublayer offsets
    UsdUtils.ModifyAssetPaths(layer, moved)
    for i, off in enumerate(offsets[:len(layer.subLayerPaths)]):
        layer.subLayerOffsets[i] = off


def _rel(target: str, dst_dir: str) -> str:
    rel = os.path.relpath(target, os.path.abspath(dst_dir)).replace(os.sep, "/")
    return rel if rel.startswith("../") else "./" + rel


def _root_copy(stage: Usd.Stage, suffix: str) -> Sdf.Layer:
    copy = Sdf.Layer.CreateAnonymous("rotclean" + suffix)
    copy.TransferContent(stage.GetRootLayer())
    return copy


# --------------------------------------------------------------------------- writing

def write(asset: Asset, dst, *, overwrite: bool = False, options=DEFAULTS) -> None:
    """Write a copy of ``asset``'s file with the changed channels' samples (atomic)."""
    dst = Path(dst)
    _check_dst(dst)
    check_writable(dst, overwrite=overwrite)
    edits = _edits(asset)
    stage: Usd.Stage = asset.native
    if dst.suffix.lower() == ".usdz":
        _write_usdz(asset, edits, dst, overwrite=overwrite)
        return
    root = stage.GetRootLayer()
    package = _package_path(stage)
    src_real = root.realPath or ""
    with usd_call(dst, "cannot build output", RotcleanIOError):
        out = _root_copy(stage, dst.suffix.lower())
        for e in edits:
            if e.src.where.layer == root:
                _author_at_source(out, e)
            else:
                _author_at_stage_path(out, e)
        src_dir = os.path.dirname(package or src_real) or "."
        _relocate_asset_paths(out, src_dir, package, str(dst.parent) or ".")
    with atomic_outputs([dst], overwrite=overwrite) as (tmp,):
        _export(out, tmp, dst, src_real)


def _write_usdz(asset: Asset, edits: list[_Edit], dst: Path, *, overwrite: bool) -> None:
    """A .usdz input: :func:`_repackage` it (its layers edited, nothing else changes). Any
    other input: stage the root layer copy and package it with UsdUtils, then put back the
    sublayer offsets the packager drops (see usd_package)."""
    stage: Usd.Stage = asset.native
    root = stage.GetRootLayer()
    package = _package_path(stage)
    if package:
        _repackage(package, edits, dst, overwrite=overwrite, root_overrides=True)
        return
    try:
        staging = tempfile.mkdtemp(prefix=".rotclean-usdz-", dir=str(dst.parent) or ".")
    except OSError as exc:
        raise _oserror(exc, dst) from None
    try:
        with usd_call(dst, "cannot build the .usdz package", RotcleanIOError):
            src_real = root.realPath or ""
            name = Path(src_real).name if src_real else "root.usdc"
            if name.lower().endswith(".usd"):
                name = name[:-4] + "." + underlying_format(src_real)
            root_file = os.path.join(staging, name)
            out = _root_copy(stage, Path(name).suffix)
            for e in edits:
                if e.src.where.layer == root:
                    _author_at_source(out, e)
                else:
                    _author_at_stage_path(out, e)
            _relocate_asset_paths(out, os.path.dirname(src_real) or ".", None, None)
            if not out.Export(root_file):
                raise RotcleanIOError("cannot stage the root layer", path=dst)
        with atomic_outputs([dst], overwrite=overwrite) as (tmp,):
            with usd_call(dst, "cannot write the .usdz package", RotcleanIOError):
                os.unlink(tmp)       # the packager writes the file itself
                ok = UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(root_file), str(tmp))
                if not ok or not tmp.exists():
                    raise RotcleanIOError("cannot write the .usdz package: UsdUtils failed",
                                          path=dst)
                restore_sublayer_offsets(tmp, root_file, dst)
    except OSError as exc:       # staging files (extract, copies): disk full, permissions
        if isinstance(exc, RotcleanError):
            raise
        raise _oserror(exc, dst) from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _repackage(package: str, edits: list[_Edit], dst: Path, *, overwrite: bool,
               root_overrides: bool) -> None:
    """Extract ``package``, author each edit in the entry holding its samples, save, and
    re-zip every entry in its order as ``dst`` (atomic). Edits whose samples live outside
    the package become stage-path overrides in its root layer when ``root_overrides`` (the
    package is the stage's root), else they are refused."""
    try:
        staging = tempfile.mkdtemp(prefix=".rotclean-usdz-", dir=str(dst.parent) or ".")
    except OSError as exc:
        raise _oserror(exc, dst) from None
    held: list[Sdf.Layer] = []
    try:
        with usd_call(dst, "cannot build the .usdz package", RotcleanIOError):
            names = safe_extract(package, staging)
            if not names or not names[0].lower().endswith(LAYER_SUFFIXES):
                raise FormatError("the first entry of the .usdz package is not a USD layer",
                                  path=package)
            staged_root = Sdf.Layer.FindOrOpen(os.path.join(staging, names[0]))
            held.append(staged_root)
            for e in edits:
                inner = _inner_path(e.src.where.layer, package)
                if inner is None and root_overrides:
                    _author_at_stage_path(staged_root, e)
                elif inner is None or "[" in inner:
                    raise UnsupportedError(f"samples of <{e.src.attr_path}> live in "
                                           f"{e.src.where.layer.identifier}, a package nested "
                                           f"in a package; not edited in place", path=package)
                elif inner == "":
                    _author_at_source(staged_root, e)
                else:
                    layer = Sdf.Layer.FindOrOpen(os.path.join(staging, inner))
                    held.append(layer)
                    _author_at_source(layer, e)
            for layer in held:
                if layer.dirty and not layer.Save():
                    raise RotcleanIOError("cannot save a staged layer", path=dst)
        with atomic_outputs([dst], overwrite=overwrite) as (tmp,):
            with usd_call(dst, "cannot write the .usdz package", RotcleanIOError):
                rezip(staging, names, str(tmp), dst=dst)
    except OSError as exc:       # staging files (extract, copies): disk full, permissions
        if isinstance(exc, RotcleanError):
            raise
        raise _oserror(exc, dst) from None
    finally:
        held.clear()
        shutil.rmtree(staging, ignore_errors=True)


def _package_of(layer: Sdf.Layer) -> str | None:
    """The .usdz file holding ``layer`` (its root or an entry), or None."""
    real = layer.realPath or ""
    if Ar.IsPackageRelativePath(real):
        return Ar.SplitPackageRelativePathOuter(real)[0]
    return real if real.lower().endswith(".usdz") else None


def write_in_place(asset: Asset, *, options=DEFAULTS) -> None:
    """Edit the layer(s) holding the changed samples; each file replaced atomically (the
    original stays until the new file is complete). A .usdz holding samples (the input
    itself or one it references) is repackaged with its edited entries."""
    edits = _edits(asset)
    if not edits:
        return
    by_package: dict[str, list[_Edit]] = {}
    in_files: list[_Edit] = []
    for e in edits:
        package = _package_of(e.src.where.layer)
        if package:
            by_package.setdefault(package, []).append(e)
        else:
            in_files.append(e)
    for package, package_edits in by_package.items():
        _repackage(package, package_edits, Path(package), overwrite=True,
                   root_overrides=False)
    layers: dict[str, Sdf.Layer] = {}
    for e in in_files:
        layer = e.src.where.layer
        if not layer.realPath:
            raise RotcleanIOError(f"samples of <{e.src.attr_path}> live in an anonymous "
                                  f"layer; nothing to write in place", path=asset.path)
        layers[layer.identifier] = layer
    if not layers:
        return
    try:
        with usd_call(asset.path, "cannot edit the layer", RotcleanIOError):
            for e in in_files:
                _author_at_source(e.src.where.layer, e)
        paths = [Path(layer.realPath) for layer in layers.values()]
        with atomic_outputs(paths, overwrite=True) as tmps:
            for layer, tmp, path in zip(layers.values(), tmps, paths):
                _export(layer, tmp, path, layer.realPath)
    except BaseException:
        for layer in layers.values():         # the files are untouched: so is the stage
            layer.Reload(True)
        raise


_OVERRIDE_METADATA = ("timeCodesPerSecond", "framesPerSecond", "startTimeCode", "endTimeCode",
                      "upAxis", "metersPerUnit", "kilogramsPerUnit", "defaultPrim")


def write_override(asset: Asset, layer_path, *, overwrite: bool = False) -> None:
    """Write a new layer that sublayers the input and holds only the cleaned opinions."""
    dst = Path(layer_path)
    if dst.suffix.lower() not in LAYER_SUFFIXES:
        raise OptionError(f"an override layer must be one of {', '.join(LAYER_SUFFIXES)}, "
                          f"got {dst.suffix!r}", path=dst)
    stage: Usd.Stage = asset.native
    root = stage.GetRootLayer()
    src_real = root.realPath
    if not src_real:
        raise RotcleanIOError("the stage has no file to sublayer", path=dst)
    if os.path.abspath(dst) == os.path.abspath(src_real):
        raise OptionError("the override layer cannot be the input itself", path=dst)
    check_writable(dst, overwrite=overwrite)
    edits = _edits(asset)
    with usd_call(dst, "cannot build the override layer", RotcleanIOError):
        out = Sdf.Layer.CreateAnonymous("rotclean-override" + dst.suffix.lower())
        src_pseudo = root.pseudoRoot
        for key in _OVERRIDE_METADATA:
            if src_pseudo.HasInfo(key):
                out.pseudoRoot.SetInfo(key, src_pseudo.GetInfo(key))
        if not root.HasTimeCodesPerSecond():
            out.timeCodesPerSecond = stage.GetTimeCodesPerSecond()
        out.subLayerPaths.append(_rel(src_real, str(dst.parent) or "."))
        for e in edits:
            _author_at_stage_path(out, e)
    with atomic_outputs([dst], overwrite=overwrite) as (tmp,):
        _export(out, tmp, dst, src_real)


def apply(asset: Asset) -> None:
    """Author the changed channels into the stage's current edit target (not saved)."""
    stage: Usd.Stage = asset.native
    edits = _edits(asset)
    target = stage.GetEditTarget()
    layer = target.GetLayer()
    offset = target.GetMapFunction().timeOffset          # edit-target layer -> stage
    with usd_call(asset.path, "cannot author into the edit target", RotcleanError):
        for e in edits:
            spec_path = target.MapToSpecPath(e.src.attr_path)
            if spec_path.isEmpty:
                raise UnsupportedError(f"<{e.src.attr_path}> cannot be authored in the edit "
                                       f"target {layer.identifier}", path=asset.path)
            author_time_samples(layer, spec_path, e.type_name,
                                to_layer_time(e.stage_times, offset), e.values)
