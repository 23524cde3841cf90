"""Helpers for the USD tests: stage snapshots to compare "everything else", rotation checks."""
from __future__ import annotations

import math
import posixpath
import shutil
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdValidation
from scipy.spatial.transform import Rotation

from . import ROOT, SAMPLES, SHARED_ASSETS as SHARED  # noqa: F401

USD_SAMPLES = SAMPLES / "usd"

#: every real USD asset (copied from ../shared/assets into samples/usd/<name>/)
REAL_ASSETS = sorted(p for p in USD_SAMPLES.glob("*/*.usd*") if p.parent.name != "synth")
#: tolerance (radians, chordal quaternion distance ~ angle/2) per precision
PRECISION_TOL = {"half": 4e-3, "float": 2e-6, "double": 1e-9}


def rotation_attr_names(attr: Usd.Attribute) -> bool:
    name = attr.GetName()
    if name.startswith("xformOp:"):
        op = name.split(":")[1]
        return op.startswith("rotate") or op in ("orient", "transform")
    return name == "rotations" and attr.GetPrim().GetTypeName() == "SkelAnimation"


def _value(v):
    """A comparable form of a USD value (arrays as bytes-exact numpy where possible; asset
    paths by file name and whether they resolve, since a copy elsewhere re-anchors them)."""
    if isinstance(v, Sdf.AssetPath):
        return ("asset", posixpath.basename(v.path.rstrip("]").replace("[", "/")),
                bool(v.resolvedPath))
    if isinstance(v, Sdf.AssetPathArray):
        return tuple(_value(x) for x in v)
    if hasattr(v, "prependedItems"):           # Sdf list ops
        return ("listop", v.isExplicit, tuple(map(str, v.explicitItems)),
                tuple(map(str, v.prependedItems)), tuple(map(str, v.appendedItems)),
                tuple(map(str, v.deletedItems)))
    if isinstance(v, dict):
        return ("dict", tuple(sorted((k, _value(x)) for k, x in v.items())))
    try:
        arr = np.array(v)
        if arr.dtype != object:
            return ("arr", arr.dtype.str, arr.shape, arr.tobytes())
    except Exception:  # noqa: BLE001 - fall back to repr for exotic values
        pass
    return ("repr", repr(v))


def snapshot(stage: Usd.Stage, *, skip_rotations: bool = True) -> dict:
    """Everything observable on a composed stage except rotation values: prims, types,
    metadata, every attribute's default and time samples, relationships, stage metadata.
    Rotation attributes contribute their type and time codes only."""
    snap: dict = {}
    root = stage.GetPseudoRoot()
    for key in ("timeCodesPerSecond", "framesPerSecond", "startTimeCode", "endTimeCode",
                "upAxis", "metersPerUnit", "defaultPrim"):
        snap[("stage", key)] = repr(stage.GetMetadata(key)) if stage.HasAuthoredMetadata(key) \
            else None
    for prim in Usd.PrimRange(root):
        p = str(prim.GetPath())
        snap[(p, "type")] = str(prim.GetTypeName())
        snap[(p, "meta")] = tuple(sorted((k, _value(v))
                                         for k, v in prim.GetAllAuthoredMetadata().items()))
        for attr in prim.GetAuthoredAttributes():
            a = f"{p}.{attr.GetName()}"
            snap[(a, "type")] = str(attr.GetTypeName())
            times = tuple(attr.GetTimeSamples())
            if skip_rotations and rotation_attr_names(attr):
                if not attr.GetName().startswith("xformOp:transform"):
                    snap[(a, "times")] = times    # matrix fixes insert keys (channel checks)
                continue
            snap[(a, "times")] = times
            snap[(a, "default")] = _value(attr.Get(Usd.TimeCode.Default()))
            snap[(a, "samples")] = tuple(_value(attr.Get(t)) for t in times)
        for rel in prim.GetAuthoredRelationships():
            snap[(f"{p}.{rel.GetName()}", "targets")] = tuple(str(t) for t in rel.GetTargets())
    return snap


def diff_snapshots(a: dict, b: dict) -> list[str]:
    keys = sorted(set(a) | set(b), key=str)
    return [f"{k}: {a.get(k)!r:.120} != {b.get(k)!r:.120}" for k in keys if a.get(k) != b.get(k)]


def quats_of(ch) -> np.ndarray:
    """xyzw quaternions of a channel (independent of pipeline.core: scipy)."""
    if ch.is_quat:
        return np.asarray(ch.values)
    if ch.representation == "matrix":           # polar rotation of each row-vector matrix
        u, _, vt = np.linalg.svd(np.asarray(ch.values).reshape(-1, 4, 4)[:, :3, :3])
        return Rotation.from_matrix(np.swapaxes(u @ vt, 1, 2)).as_quat()
    return Rotation.from_euler(ch.order, ch.values).as_quat()


def chordal(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.minimum(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))


def max_euler_step(ch) -> float:
    """Largest per-component step (radians) between consecutive samples."""
    if ch.num_keys < 2:
        return 0.0
    return float(np.max(np.abs(np.diff(ch.values, axis=0))))


def copy_sample(src: Path, dst_dir: Path) -> Path:
    """Copy a sample's folder (file plus siblings such as sublayers) into ``dst_dir``."""
    target = dst_dir / src.parent.name
    shutil.copytree(src.parent, target, dirs_exist_ok=True)
    for f in target.rglob("*"):
        if f.is_file():
            f.chmod(0o644)
    return target / src.name


#: The rules of the old ``UsdUtils.ComplianceChecker`` (usd-core <= 24; gone in 26, where
#: ``usdchecker`` runs the UsdValidation framework) -> the validators that check them now.
#: ``TextureChecker`` (texture formats/colour spaces) has no 26.11 counterpart; the other
#: base and ARKit package rules do. tests/test_usd_validation.py asserts every name here is
#: registered, so a usd-core that renames or drops one fails loudly instead of checking nothing.
COMPLIANCE_VALIDATORS = {
    "ByteAlignmentChecker": ("usdUtilsValidators:RootPackageValidator",
                             "usdUtilsValidators:UsdzPackageValidator"),
    "CompressionChecker": ("usdUtilsValidators:RootPackageValidator",
                           "usdUtilsValidators:UsdzPackageValidator"),
    "ARKitFileExtensionChecker": ("usdUtilsValidators:FileExtensionValidator",),
    "ARKitPackageEncapsulationChecker": ("usdUtilsValidators:PackageEncapsulationValidator",),
    "MissingReferenceChecker": ("usdUtilsValidators:MissingReferenceValidator",),
    "StageMetadataChecker": ("usdValidation:StageMetadataChecker",       # defaultPrim
                             "usdGeomValidators:StageMetadataChecker"),  # upAxis, metersPerUnit
    "CompositionErrorTest": ("usdValidation:CompositionErrorTest",),
    "PrimEncapsulationChecker": ("usdGeomValidators:EncapsulationChecker",
                                 "usdShadeValidators:EncapsulationRulesValidator"),
    "NormalMapTextureChecker": ("usdShadeValidators:NormalMapTextureValidator",),
    "MaterialBindingAPIAppliedChecker": ("usdShadeValidators:MaterialBindingApiAppliedValidator",),
    "SkelBindingAPIAppliedChecker": ("usdSkelValidators:SkelBindingApiAppliedValidator",),
    "ShaderPropertyTypeConformance": ("usdShadeValidators:ShaderSdrCompliance",),
}
#: the usdz package rules (alignment, no compression, file types, encapsulation)
USDZ_PACKAGE_VALIDATORS = ("usdUtilsValidators:RootPackageValidator",
                           "usdUtilsValidators:UsdzPackageValidator",
                           "usdUtilsValidators:FileExtensionValidator",
                           "usdUtilsValidators:PackageEncapsulationValidator")


def compliance_validator_names() -> list[str]:
    return sorted({n for names in COMPLIANCE_VALIDATORS.values() for n in names})


def load_validators(names) -> list:
    """The named validators; raises (instead of returning fewer) when one is not registered,
    so a check can never silently run nothing."""
    reg = UsdValidation.ValidationRegistry()
    missing = [n for n in names if not reg.HasValidator(n)]
    if missing:
        raise LookupError(f"UsdValidation has no validator(s) {missing}")
    validators = reg.GetOrLoadValidatorsByName(list(names))
    if len(validators) != len(names) or not all(validators):
        raise LookupError(f"UsdValidation loaded {len(validators)} of {len(names)} validators")
    return validators


def _validate(path, names, types) -> list[tuple[str, str, str]]:
    ctx = UsdValidation.ValidationContext(load_validators(names))
    stage = Usd.Stage.Open(str(path))
    return [(e.GetValidator().GetMetadata().name, e.GetName(), e.GetMessage())
            for e in ctx.Validate(stage) if e.GetType() in types]


_ERR = UsdValidation.ValidationErrorType.Error
_WARN = UsdValidation.ValidationErrorType.Warn


def validation_errors(path) -> list[tuple[str, str, str]]:
    """(validator, error name, message) of every error the old ComplianceChecker's rules
    (now UsdValidation validators, see COMPLIANCE_VALIDATORS) report on a file."""
    return _validate(path, compliance_validator_names(), (_ERR,))


def validation_failures(path) -> set[tuple[str, str]]:
    """(validator, error name) pairs failing on a file (messages name the file: dropped)."""
    return {(v, n) for v, n, _ in validation_errors(path)}


def usdz_package_errors(path) -> list[tuple[str, str, str]]:
    """Errors and warnings of the usdz package rules only (alignment, compression, file
    types, encapsulation)."""
    return _validate(path, USDZ_PACKAGE_VALIDATORS, (_ERR, _WARN))


def deg(x) -> float:
    return math.degrees(x)
