"""USD writers: a copy (``write``), the layers in place (``write_in_place``), an override
layer (``write_override``) and a live stage (``apply``)."""
from __future__ import annotations

import os
import posixpath
import shutil
import tempfile
from pathlib import Path

from pxr import Ar, Sdf, Usd, UsdUtils

from ...asset import Asset
from ...errors import FormatError, OptionError, RotcleanError, RotcleanIOError, UnsupportedError
from ...options import DEFAULTS
from .. import by_name
from ..atomic import atomic_outputs, current_temp_tag, oserror
from ..paths import check_destination, check_writable
from .diag import usd_call
from .clips import ClipSource, author_clip_write, clip_writes, copy_name
from .edits import Edit, author_at_source, author_at_stage_path, edits_of
from .package import (
    LAYER_SUFFIXES,
    restore_sublayer_offsets,
    rezip,
    safe_extract,
    export_args,
    underlying_format,
)
from .samples import author_time_samples, to_layer_time


def _export(layer: Sdf.Layer, tmp: Path, dst: Path, source_real_path: str) -> None:
    with usd_call(dst, "cannot write output", RotcleanIOError):
        ok = layer.Export(str(tmp), "", export_args(str(dst), source_real_path))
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
                          dst_dir: str | None, siblings=None) -> None:
    """Re-anchor relative asset paths of a root layer copy moved from ``src_dir`` (or from
    inside ``package``) to ``dst_dir`` (None: make them absolute). A path to a file in
    ``siblings`` (absolute input path -> absolute output path: the other files of a batch)
    points at that file's output instead, so the outputs compose with each other."""
    src_dir = os.path.abspath(src_dir)
    siblings = siblings or {}
    if (package is None and dst_dir is not None and os.path.abspath(dst_dir) == src_dir
            and not siblings):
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
        target = siblings.get(target, target)
        new = target if dst_dir is None else _rel(target, dst_dir)
        return new + bracket + rest

    offsets = list(layer.subLayerOffsets)      # ModifyAssetPaths drops sublayer offsets
    UsdUtils.ModifyAssetPaths(layer, moved)
    for i, off in enumerate(offsets[:len(layer.subLayerPaths)]):
        layer.subLayerOffsets[i] = off


#: the last ``siblings`` map and its normalized copy: a batch passes the same map (every
#: file of the batch) with each of its files, so it is normalized once per process, not
#: once per file (10,000 entries cost about 25 ms each time)
_ABS_MAP_LAST: tuple = (None, {})


def _abs_map(siblings) -> dict[str, str]:
    global _ABS_MAP_LAST
    if not siblings:
        return {}
    last, mapped = _ABS_MAP_LAST
    if last is siblings and len(mapped) == len(siblings):
        return mapped
    mapped = {os.path.normpath(os.path.abspath(k)): os.path.normpath(os.path.abspath(v))
              for k, v in siblings.items()}
    _ABS_MAP_LAST = (siblings, mapped)
    return mapped


def _rel(target: str, dst_dir: str) -> str:
    rel = os.path.relpath(target, os.path.abspath(dst_dir)).replace(os.sep, "/")
    return rel if rel.startswith("../") else "./" + rel


def _root_copy(stage: Usd.Stage, suffix: str) -> Sdf.Layer:
    copy = Sdf.Layer.CreateAnonymous("rotclean" + suffix)
    copy.TransferContent(stage.GetRootLayer())
    return copy


# --------------------------------------------------------------------------- value clips

def _split_clip_edits(edits: list[Edit]) -> tuple[list[Edit], list[Edit]]:
    """(edits of samples in layers, edits of clip-delivered samples)."""
    clip = [e for e in edits if isinstance(e.src, ClipSource)]
    return [e for e in edits if not isinstance(e.src, ClipSource)], clip


def _no_clip_edits(clip_edits: list[Edit], what: str, path) -> None:
    if clip_edits:
        raise UnsupportedError(f"<{clip_edits[0].src.attr_path}> is delivered by value clips, "
                               f"which {what}; write a .usda/.usdc with `out`, override=LAYER "
                               f"or in_place=True", path=path)


def _clip_copies(clip_edits: list[Edit], out: Sdf.Layer, dst: Path):
    """Cleaned copies of the clip layers the edits touch, to be written next to ``dst``
    (``<dst stem>.<clip file name>``), and the clip sets in ``out`` (a root-namespace
    layer: the root copy or an override layer) re-pointed at them: ``clips`` dictionaries
    compose key by key, so an ``assetPaths`` opinion there replaces only the paths.
    Returns ``[(layer copy, path, source real path)]``."""
    writes = clip_writes(clip_edits)
    dst_dir = str(dst.parent) or "."
    copies: dict[str, tuple[Sdf.Layer, Path]] = {}
    for w in writes:
        name = copy_name(dst.stem, w.layer)
        path = Path(dst_dir) / name
        copy = Sdf.Layer.CreateAnonymous("rotclean-clip" + Path(name).suffix)
        copy.TransferContent(w.layer)
        author_clip_write(copy, w)
        _relocate_asset_paths(copy, os.path.dirname(w.layer.realPath) or ".", None, dst_dir)
        copies[w.layer.identifier] = (copy, path, w.layer.realPath)
    done = set()
    for e in clip_edits:
        src: ClipSource = e.src
        if (src.anchor, src.clip_set) in done:
            continue
        done.add((src.anchor, src.clip_set))
        paths = []
        for layer in src.layers:
            if layer.identifier in copies:
                paths.append("./" + copies[layer.identifier][1].name)
            else:
                paths.append(_rel(layer.realPath, dst_dir))
        spec = out.GetPrimAtPath(src.anchor) or Sdf.CreatePrimInLayer(out, src.anchor)
        clips = dict(spec.GetInfo("clips")) if spec.HasInfo("clips") else {}
        entry = dict(clips.get(src.clip_set, {}))
        entry["assetPaths"] = Sdf.AssetPathArray(paths)
        clips[src.clip_set] = entry
        spec.SetInfo("clips", clips)
    return list(copies.values())


# --------------------------------------------------------------------------- writing

def write(asset: Asset, dst, *, overwrite: bool = False, options=DEFAULTS,
          siblings=None) -> None:
    """Write a copy of ``asset``'s file with the changed channels' samples (atomic).
    ``siblings``: see :func:`_relocate_asset_paths` (a folder batch passes its file map)."""
    dst = Path(dst)
    check_destination(by_name("usd"), dst)
    check_writable(dst, overwrite=overwrite)
    edits, clip_edits = _split_clip_edits(edits_of(asset))
    stage: Usd.Stage = asset.native
    if dst.suffix.lower() == ".usdz":
        _no_clip_edits(clip_edits, "are not packaged into a .usdz", dst)
        _write_usdz(asset, edits, dst, overwrite=overwrite)
        return
    root = stage.GetRootLayer()
    package = _package_path(stage)
    src_real = root.realPath or ""
    if package:
        _no_clip_edits(clip_edits, "are not written out of a .usdz package", dst)
    with usd_call(dst, "cannot build output", RotcleanIOError):
        out = _root_copy(stage, dst.suffix.lower())
        for e in edits:
            if e.src.where.layer == root:
                author_at_source(out, e)
            else:
                author_at_stage_path(out, e)
        src_dir = os.path.dirname(package or src_real) or "."
        _relocate_asset_paths(out, src_dir, package, str(dst.parent) or ".",
                              _abs_map(siblings))
        copies = _clip_copies(clip_edits, out, dst)
    _export_all(out, dst, src_real, copies, overwrite=overwrite)


def _export_all(out, dst: Path, src_real, copies, *, overwrite: bool) -> None:
    """Export ``out`` to ``dst`` and each cleaned clip ``copies`` (layer, path, source) next to
    it, all through one :func:`atomic_outputs` (all renamed into place, or none)."""
    paths = [dst] + [p for _, p, _ in copies]
    with atomic_outputs(paths, overwrite=overwrite) as tmps:
        _export(out, tmps[0], dst, src_real)
        for (copy, path, real), tmp in zip(copies, tmps[1:]):
            _export(copy, tmp, path, real)


def _write_usdz(asset: Asset, edits: list[Edit], dst: Path, *, overwrite: bool) -> None:
    """A .usdz input: :func:`_repackage` it (its layers edited, nothing else changes). Any
    other input: stage the root layer copy and package it with UsdUtils, then put back the
    sublayer offsets the packager drops (see package.py)."""
    stage: Usd.Stage = asset.native
    root = stage.GetRootLayer()
    package = _package_path(stage)
    if package:
        _repackage(package, edits, dst, overwrite=overwrite, root_overrides=True)
        return
    try:
        staging = tempfile.mkdtemp(prefix=f".rotclean-usdz-{current_temp_tag()}",
                                   dir=str(dst.parent) or ".")
    except OSError as exc:
        raise oserror(exc, dst) from None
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
                    author_at_source(out, e)
                else:
                    author_at_stage_path(out, e)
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
        raise oserror(exc, dst) from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _repackage(package: str, edits: list[Edit], dst: Path, *, overwrite: bool,
               root_overrides: bool) -> None:
    """Extract ``package``, author each edit in the entry holding its samples, save, and
    re-zip every entry in its order as ``dst`` (atomic). Edits whose samples live outside
    the package become stage-path overrides in its root layer when ``root_overrides`` (the
    package is the stage's root), else they are refused."""
    try:
        staging = tempfile.mkdtemp(prefix=f".rotclean-usdz-{current_temp_tag()}",
                                   dir=str(dst.parent) or ".")
    except OSError as exc:
        raise oserror(exc, dst) from None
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
                    author_at_stage_path(staged_root, e)
                elif inner is None or "[" in inner:
                    raise UnsupportedError(f"samples of <{e.src.attr_path}> live in "
                                           f"{e.src.where.layer.identifier}, a package nested "
                                           f"in a package; not edited in place", path=package)
                elif inner == "":
                    author_at_source(staged_root, e)
                else:
                    layer = Sdf.Layer.FindOrOpen(os.path.join(staging, inner))
                    held.append(layer)
                    author_at_source(layer, e)
            for layer in held:
                if layer.dirty and not layer.Save():
                    raise RotcleanIOError("cannot save a staged layer", path=dst)
        with atomic_outputs([dst], overwrite=overwrite) as (tmp,):
            with usd_call(dst, "cannot write the .usdz package", RotcleanIOError):
                rezip(staging, names, str(tmp), dst=dst)
    except OSError as exc:       # staging files (extract, copies): disk full, permissions
        if isinstance(exc, RotcleanError):
            raise
        raise oserror(exc, dst) from None
    finally:
        held.clear()
        shutil.rmtree(staging, ignore_errors=True)


def _package_of(layer: Sdf.Layer) -> str | None:
    """The .usdz file holding ``layer`` (its root or an entry), or None."""
    real = layer.realPath or ""
    if Ar.IsPackageRelativePath(real):
        return Ar.SplitPackageRelativePathOuter(real)[0]
    return real if real.lower().endswith(".usdz") else None


def write_in_place(asset: Asset, *, options=DEFAULTS) -> list[Path]:
    """Edit the layer(s) holding the changed samples; each file replaced atomically (the
    original stays until the new file is complete). A .usdz holding samples (the input
    itself or one it references) is repackaged with its edited entries. Returns the files
    rewritten (none when nothing changed)."""
    edits = edits_of(asset)
    if not edits:
        return []
    edits, clip_edits = _split_clip_edits(edits)
    clip_layers = {}
    for w in clip_writes(clip_edits):
        if _package_of(w.layer) or not w.layer.realPath:
            raise UnsupportedError(f"clip layer {w.layer.identifier} is inside a package or "
                                   f"anonymous; not edited in place", path=asset.path)
        clip_layers[w.layer.identifier] = (w.layer, w)
    by_package: dict[str, list[Edit]] = {}
    in_files: list[Edit] = []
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
    for ident, (layer, _w) in clip_layers.items():
        layers[ident] = layer
    written = [Path(p) for p in by_package]
    if not layers:
        return written
    try:
        with usd_call(asset.path, "cannot edit the layer", RotcleanIOError):
            for e in in_files:
                author_at_source(e.src.where.layer, e)
            for layer, w in clip_layers.values():
                author_clip_write(layer, w)
        paths = [Path(layer.realPath) for layer in layers.values()]
        with atomic_outputs(paths, overwrite=True) as tmps:
            for layer, tmp, path in zip(layers.values(), tmps, paths):
                _export(layer, tmp, path, layer.realPath)
    except BaseException:
        for layer in layers.values():         # the files are untouched: so is the stage
            layer.Reload(True)
        raise
    return written + paths


#: root-layer metadata that only the stage's root layer contributes (timing, playback range,
#: units, default prim) or that tools read from it (custom data, comment, doc): copied to an
#: override layer, which becomes the root, where the input authors it. Nothing else is
#: authored: with the input's own timeCodesPerSecond/framesPerSecond (or neither) on the
#: override layer, the input, now a sublayer, composes with ratio 1 (its samples keep their
#: times).
_OVERRIDE_METADATA = ("timeCodesPerSecond", "framesPerSecond", "startTimeCode", "endTimeCode",
                      "upAxis", "metersPerUnit", "kilogramsPerUnit", "defaultPrim",
                      "customLayerData", "comment", "documentation")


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
    edits, clip_edits = _split_clip_edits(edits_of(asset))
    with usd_call(dst, "cannot build the override layer", RotcleanIOError):
        out = Sdf.Layer.CreateAnonymous("rotclean-override" + dst.suffix.lower())
        src_pseudo = root.pseudoRoot
        for key in _OVERRIDE_METADATA:
            if src_pseudo.HasInfo(key):
                out.pseudoRoot.SetInfo(key, src_pseudo.GetInfo(key))
        out.subLayerPaths.append(_rel(src_real, str(dst.parent) or "."))
        for e in edits:
            author_at_stage_path(out, e)
        # an override cannot change what a clip says, but it can point the clip set at
        # cleaned copies of the clips, written next to it
        copies = _clip_copies(clip_edits, out, dst)
    _export_all(out, dst, src_real, copies, overwrite=overwrite)


def apply(asset: Asset) -> None:
    """Author the changed channels into the stage's current edit target (not saved)."""
    stage: Usd.Stage = asset.native
    edits, clip_edits = _split_clip_edits(edits_of(asset))
    _no_clip_edits(clip_edits, "an edit target cannot override", asset.path)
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
