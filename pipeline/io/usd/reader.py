"""USD reading: one channel per time-sampled rotation (orient, rotate ops, SkelAnimation
joints), times in seconds in stage time. See the package docstring."""
from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdSkel

from ...asset import Asset
from ...core.problems import UNRESOLVED_ASSET, UNSUPPORTED, Problem
from ...errors import ChannelDataError, FormatError, UnsupportedError
from ...model import EULER, LINEAR, MATRIX, QUAT, STEP, RotationChannel
from .. import by_name
from ..paths import check_input
from .convert import (
    ORIENT_OP,
    ROTATE_OPS,
    TRANSFORM_OP,
    ValueType,
    samples_to_numpy,
    usd_to_euler,
    value_type,
)
from .clips import clip_source
from .splines import all_held, spline_source as read_spline
from .diag import usd_call
from .samples import SampleSpec, find_sample_spec, read_time_samples, to_stage_time
from ..usd_version import spline_source

SUFFIXES = by_name("usd").suffixes
#: Usd.ResolveInfoSourceSpline, None on a USD without splines (25.02, Blender 4.5's)
_SPLINE_SOURCE = spline_source(Usd)
SKEL_ROTATIONS = "rotations"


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
    if Path(path).suffix.lower() not in SUFFIXES:
        raise UnsupportedError(f"not a USD file suffix {Path(path).suffix!r}; expected one of "
                               f"{', '.join(SUFFIXES)}", path=path)
    p = check_input(path)
    if p.stat().st_size == 0:
        raise FormatError("not a readable USD file: the file is empty", path=p)
    with usd_call(p, "not a readable USD file"):
        stage = Usd.Stage.Open(str(p), Usd.Stage.LoadAll)
        if stage is None:
            raise FormatError("not a readable USD file", path=p)
        _reload_stale_layers(stage)
        errors = stage.GetCompositionErrors() if hasattr(stage, "GetCompositionErrors") else []
    missing, others = unresolved_assets(errors)
    if others:
        raise FormatError(f"cannot compose the stage: {' '.join(str(others[0]).split())}", path=p)
    asset = from_stage(stage, path=p)
    asset.warnings[:0] = missing
    return asset


_MISSING = re.compile(r"Could not (?:open asset|load sublayer) @([^@]*)@ "
                      r"(?:for (\w+) introduced by @([^@]*)@(<[^>]*>)?|of layer @([^@]*)@)")


def unresolved_assets(errors) -> tuple[list[Problem], list]:
    """Split composition errors into ``unresolved_asset`` warnings (a reference, payload or
    sublayer whose file is missing: one warning per missing path, counting the arcs that
    name it; what composes is still read and cleaned) and the other errors (refused)."""
    found: dict[str, list[str]] = {}
    others = []
    for err in errors:
        text = " ".join(str(err).split())
        m = _MISSING.search(text)
        if m is None or os.path.exists(m.group(1)):     # a file there is broken, not missing
            others.append(err)
            continue
        path, arc, layer, site, parent = m.groups()
        where = (f"{arc} in {Path(layer).name}{site or ''}" if arc
                 else f"sublayer of {Path(parent).name}")
        found.setdefault(path, []).append(where)
    out = []
    for path, arcs in found.items():
        more = f" and {len(arcs) - 1} more" if len(arcs) > 1 else ""
        out.append(Problem(code=UNRESOLVED_ASSET, target=f"@{path}@", count=len(arcs),
                           message=f"arc(s) to a file that does not resolve ({arcs[0]}{more}); "
                                   f"the rest of the stage is inspected and cleaned"))
    return out, others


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
        elif is_anim and name == SKEL_ROTATIONS:
            yield attr, SKEL_ROTATIONS


def _is_animated(attr: Usd.Attribute) -> bool:
    return attr.GetResolveInfo().GetSource() in (
        Usd.ResolveInfoSourceTimeSamples, Usd.ResolveInfoSourceValueClips,
        _SPLINE_SOURCE) or (hasattr(attr, "HasSpline") and attr.HasSpline())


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
    return Problem(code=UNSUPPORTED, target=target, count=count, message=message)


def _spline_channels(attr, op, tcps, interpolation, warnings, target):
    """A single-axis rotate op authored as a spline: one Euler channel of its knots."""
    vtype = value_type(attr.GetTypeName())
    order = ROTATE_OPS.get(op)
    reason = "only single-axis rotate ops are read as splines"
    if order and len(order) == 1 and vtype is not None and vtype.kind == "scalar":
        src, evaluate = read_spline(attr, op, vtype, order)
        if src is not None:
            meta = {"precision": vtype.precision, "default_fps": tcps,
                    "time_codes_per_second": tcps, "usd_type": vtype.type_name, "op": op,
                    "spline": True, "fixed_times": True, "evaluate": evaluate}
            held = all_held(src)
            return [RotationChannel(target=target, values=usd_to_euler(src.raw, order),
                                    times=src.stage_times / tcps,
                                    interpolation=STEP if held else interpolation,
                                    representation=EULER, order=order,
                                    key=UsdKey(str(attr.GetPath()), None, src), meta=meta)]
        reason = evaluate
    warnings.append(_unsupported(target, 1, f"attribute carries a spline, and {reason}; "
                                            f"not handled"))
    return []


def _channels_of(attr: Usd.Attribute, op: str, tcps: float, interpolation: str,
                 warnings: list[Problem], path) -> list[RotationChannel]:
    target = f"<{attr.GetPath()}>"
    source = attr.GetResolveInfo().GetSource()
    if (_SPLINE_SOURCE is not None and source == _SPLINE_SOURCE) or (
            hasattr(attr, "HasSpline") and attr.HasSpline()):
        if _SPLINE_SOURCE is None:         # USD 25.02 parses splines but cannot evaluate them
            warnings.append(_unsupported(target, 1, "attribute carries a spline; not "
                                                    "handled (splines need USD 25.05)"))
            return []
        return _spline_channels(attr, op, tcps, interpolation, warnings, target)
    if source not in (Usd.ResolveInfoSourceTimeSamples, Usd.ResolveInfoSourceValueClips):
        return []                                   # not animated: left alone
    vtype = value_type(attr.GetTypeName())
    expected = {ORIENT_OP: "quat", SKEL_ROTATIONS: "quat_array", TRANSFORM_OP: "matrix"}.get(
        op, "scalar" if len(ROTATE_OPS.get(op, "")) == 1 else "vec3")
    if vtype is None or vtype.kind != expected:
        warnings.append(_unsupported(target, attr.GetNumTimeSamples(),
                                     f"unexpected value type {attr.GetTypeName()} for {op}"))
        return []
    joints = ()
    if op == SKEL_ROTATIONS:
        joints = tuple(str(j) for j in (UsdSkel.Animation(attr.GetPrim()).GetJointsAttr().Get()
                                        or ()))
    order = ROTATE_OPS.get(op)
    meta = {"precision": vtype.precision, "default_fps": tcps, "time_codes_per_second": tcps,
            "usd_type": vtype.type_name, "op": op}

    if source == Usd.ResolveInfoSourceValueClips:
        def to_numpy(vals):
            return samples_to_numpy(vals, vtype)
        try:
            src, raw = clip_source(attr, op, vtype, order, joints, to_numpy)
        except (TypeError, ValueError, RuntimeError) as exc:
            src, raw = None, f"its samples cannot be read ({' '.join(str(exc).split())})"
        if src is None:
            warnings.append(_unsupported(target, attr.GetNumTimeSamples(),
                                         f"samples come from value clips, and {raw}; "
                                         f"not handled"))
            return []
        meta["fixed_times"] = True            # keys live in clip time: never resampled
        meta["value_clips"] = True
        stage_times = src.stage_times
    else:
        where = find_sample_spec(attr)
        if where is None:                           # pragma: no cover - resolve info said so
            return []
        layer_times, values = read_time_samples(where.spec)
        try:
            raw = samples_to_numpy(values, vtype)
        except (TypeError, ValueError, RuntimeError) as exc:
            blocked = sum(1 for v in values if isinstance(v, Sdf.ValueBlock))
            if blocked:
                warnings.append(_unsupported(target, blocked, f"of {len(values)} time samples "
                                             f"are value blocks; not handled"))
                return []
            raise ChannelDataError(f"time samples of type {vtype.type_name} cannot be read: "
                                   f"{' '.join(str(exc).split())}", path=path, target=target)
        stage_times = to_stage_time(layer_times, where.offset)
        src = SampleSource(where, attr.GetPath(), vtype, op, order, layer_times, stage_times,
                           raw, joints)
    seconds = stage_times / tcps
    common = dict(times=seconds, interpolation=interpolation)

    if op == SKEL_ROTATIONS:
        n_joints = raw.shape[1] if raw.ndim == 3 else 0
        if raw.size and len(joints) != n_joints:
            raise ChannelDataError(f"{n_joints} rotations per sample but {len(joints)} joints",
                                   path=path, target=target)
        meta = {**meta, "shared_times": str(attr.GetPath())}   # one time axis for all joints
        return [RotationChannel(target=f'<{attr.GetPath()}[joint "{joint}"]>',
                                values=raw[:, j, :], representation=QUAT,
                                key=UsdKey(str(attr.GetPath()), j, src), meta=meta, **common)
                for j, joint in enumerate(joints) if raw.size]
    if op in (TRANSFORM_OP, ORIENT_OP):
        return [RotationChannel(target=target, values=raw,
                                representation=MATRIX if op == TRANSFORM_OP else QUAT,
                                key=UsdKey(str(attr.GetPath()), None, src), meta=meta, **common)]
    return [RotationChannel(target=target, values=usd_to_euler(raw, order),
                            representation=EULER, order=order,
                            key=UsdKey(str(attr.GetPath()), None, src), meta=meta, **common)]
