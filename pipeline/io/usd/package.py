""".usdz packages: safe extraction, USD's own zip writer, and sublayer offsets kept at any depth.

``UsdUtils.CreateNewUsdzPackage`` (usd-core 26.11) rewrites the asset paths of every layer it
packages through ``UsdUtils.ModifyAssetPaths``, and a layer whose ``subLayers`` paths change
loses their layer offsets (``@0/sub.usda@ (offset = 12; scale = 0.5)`` becomes
``@0/sub.usda@``), at every depth. :func:`restore_sublayer_offsets` walks the source's layer
graph and the package's in parallel (sublayer *i* <-> sublayer *i*, reference/payload *k* of
prim spec P <-> the same arc of P in the package) and puts the offsets back, re-zipping with
``Sdf.ZipFileWriter`` (aligned, uncompressed: the usdz rules) in the package's entry order.

A package that is *already* a .usdz is never run through the packager: its entries are
extracted, the edited layers saved, and :func:`rezip` writes them back in their order, so
paths, offsets and every other entry stay exactly as they were.
"""
from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from pathlib import Path

from pxr import Ar, Sdf, Tf

from ...errors import FormatError, RotcleanIOError, UnsafePathError
from ..usd_version import diagnostic_trap
from ..atomic import current_temp_tag

__all__ = ["safe_extract", "rezip", "layer_arcs", "sublayer_offset_fixes",
           "restore_sublayer_offsets", "underlying_format", "LAYER_SUFFIXES"]

LAYER_SUFFIXES = (".usd", ".usda", ".usdc")
_ARC_LISTS = ("referenceList", "payloadList")
_LIST_OP_PARTS = ("explicitItems", "prependedItems", "appendedItems")


_CRATE_MAGIC = b"PXR-USDC"


def underlying_format(path: str) -> str:
    """"usdc" or "usda": what a layer file really holds (a ``.usd`` may be either); for a
    ``.usdz``, what its root layer (first entry) holds."""
    try:
        if path.lower().endswith(".usdz"):
            with zipfile.ZipFile(path) as z:
                first = next(i for i in z.infolist() if not i.is_dir())
                suffix = os.path.splitext(first.filename)[1].lower()
                if suffix in (".usda", ".usdc"):
                    return suffix[1:]
                with z.open(first) as f:
                    return "usdc" if f.read(8) == _CRATE_MAGIC else "usda"
        with open(path, "rb") as f:
            return "usdc" if f.read(8) == _CRATE_MAGIC else "usda"
    except (OSError, zipfile.BadZipFile, StopIteration):
        return "usdc"


def export_args(dst: str, source: str | None = None) -> dict:
    """``Sdf.Layer.Export`` arguments for writing ``dst``: a ``.usd`` output keeps the
    underlying format of ``source`` (default: ``dst`` itself; a .usdz source: its root
    layer's); other suffixes name their format."""
    if not str(dst).lower().endswith(".usd"):
        return {}
    return {"format": underlying_format(str(source if source is not None else dst))}


def safe_extract(package: str, into: str) -> list[str]:
    """Extract a .usdz into ``into``; refuse entries escaping it. Returns the entry names
    (files only) in the package's order -- the first one is the root layer."""
    try:
        with zipfile.ZipFile(package) as z:
            names = [i.filename for i in z.infolist() if not i.is_dir()]
            for n in names:
                parts = n.replace("\\", "/").split("/")
                if n.startswith("/") or ".." in parts or (len(n) > 1 and n[1] == ":"):
                    raise UnsafePathError(f"package entry {n!r} escapes the package",
                                          path=package)
            z.extractall(into)
    except zipfile.BadZipFile as exc:
        raise FormatError(f"not a readable .usdz package: {exc}", path=package) from None
    return names


def rezip(folder: str, names: list[str], package: str, *, dst=None) -> None:
    """Write ``folder``'s files ``names`` (in that order) as the .usdz ``package`` with
    ``Sdf.ZipFileWriter``: stored, 64-byte aligned, as the usdz format requires."""
    writer = Sdf.ZipFileWriter.CreateNew(str(package))
    for n in names:
        if not writer.AddFile(os.path.join(folder, n), n):
            raise RotcleanIOError(f"cannot add {n!r} to the .usdz package", path=dst or package)
    if not writer.Save():
        raise RotcleanIOError("cannot write the .usdz package", path=dst or package)


def _open_relative(anchor: Sdf.Layer, asset_path: str) -> Sdf.Layer | None:
    """The layer ``asset_path`` names as seen from ``anchor`` (None when it does not open)."""
    if not asset_path:
        return None
    with diagnostic_trap(Tf) as trap:
        try:
            layer = Sdf.Layer.FindOrOpenRelativeToLayer(anchor, asset_path)
        except Tf.ErrorException:
            layer = None
        trap.Clear()
    return layer


def layer_arcs(layer: Sdf.Layer) -> dict[tuple, str]:
    """Reference and payload arcs authored in ``layer`` that name another layer:
    ``{(prim spec path, list, list-op part, index): asset path}``. The keys survive an
    asset-path rewrite (only the paths change), so two versions of a layer pair up by key."""
    arcs: dict[tuple, str] = {}

    def visit(path: Sdf.Path) -> None:
        if not (path.IsPrimPath() or path.IsPrimVariantSelectionPath()):
            return
        spec = layer.GetObjectAtPath(path)
        if not isinstance(spec, Sdf.PrimSpec):
            return
        for list_name in _ARC_LISTS:
            list_op = getattr(spec, list_name)
            for part in _LIST_OP_PARTS:
                for i, item in enumerate(getattr(list_op, part)):
                    if item.assetPath:
                        arcs[(str(path), list_name, part, i)] = item.assetPath

    layer.Traverse(layer.pseudoRoot.path, visit)
    return arcs


def _inner_name(layer: Sdf.Layer, package: str, root_name: str) -> str | None:
    """Entry name of a layer opened from the package file ``package`` (None if elsewhere)."""
    ident = layer.identifier
    if os.path.abspath(ident) == package:
        return root_name
    if not Ar.IsPackageRelativePath(ident):
        return None
    outer, inner = Ar.SplitPackageRelativePathOuter(ident)
    if os.path.abspath(outer) != package:
        return None
    # a package nested inside the package keeps its own offsets: only top-level entries
    return None if Ar.IsPackageRelativePath(inner) else inner


def sublayer_offset_fixes(source_root: Sdf.Layer, package: str,
                          root_name: str) -> dict[str, list[Sdf.LayerOffset]]:
    """``{entry name: sublayer offsets it should have}`` for every layer of ``package``
    whose sublayer offsets differ from its source layer's, found by walking both layer
    graphs in parallel from the roots through sublayers, references and payloads."""
    package = os.path.abspath(package)
    pkg_root = Sdf.Layer.FindOrOpen(package)
    fixes: dict[str, list[Sdf.LayerOffset]] = {}
    seen: set[str] = set()
    todo = [(source_root, pkg_root)]
    while todo:
        src, pkg = todo.pop()
        if src is None or pkg is None or pkg.identifier in seen:
            continue
        seen.add(pkg.identifier)
        name = _inner_name(pkg, package, root_name)
        if name is None:
            continue
        src_subs, pkg_subs = list(src.subLayerPaths), list(pkg.subLayerPaths)
        if len(src_subs) == len(pkg_subs):
            want = list(src.subLayerOffsets)
            if want != list(pkg.subLayerOffsets):
                fixes[name] = want
            todo.extend((_open_relative(src, a), _open_relative(pkg, b))
                        for a, b in zip(src_subs, pkg_subs))
        pkg_arcs = layer_arcs(pkg)
        for key, a in layer_arcs(src).items():
            if key in pkg_arcs:
                todo.append((_open_relative(src, a), _open_relative(pkg, pkg_arcs[key])))
    return fixes


def restore_sublayer_offsets(package: Path, source_root_file: str, dst) -> None:
    """Put back the sublayer offsets ``UsdUtils.CreateNewUsdzPackage`` dropped from the
    layers of ``package`` (packaged from ``source_root_file``), re-zipping it in place."""
    source_root = Sdf.Layer.FindOrOpen(source_root_file)
    with zipfile.ZipFile(package) as z:
        root_name = next(i.filename for i in z.infolist() if not i.is_dir())
    fixes = sublayer_offset_fixes(source_root, str(package), root_name)
    if not fixes:
        return
    work = tempfile.mkdtemp(prefix=f".rotclean-usdz-fix-{current_temp_tag()}",
                            dir=str(Path(package).parent))
    try:
        names = safe_extract(str(package), work)
        for name, offsets in fixes.items():
            layer = Sdf.Layer.OpenAsAnonymous(os.path.join(work, name))
            for i, off in enumerate(offsets[:len(layer.subLayerPaths)]):
                layer.subLayerOffsets[i] = off
            file = os.path.join(work, name)
            if not layer.Export(file, "", export_args(file)):
                raise RotcleanIOError(f"cannot restore sublayer offsets of {name!r} in the "
                                      f"package", path=dst)
        rezip(work, names, str(package), dst=dst)
    finally:
        shutil.rmtree(work, ignore_errors=True)
