"""glTF writing: the plan laid out as GLB / .gltf + .bin / data URIs, written atomically;
and ``apply`` for an in-memory ``pygltflib.GLTF2``."""
from __future__ import annotations

import copy
import json
from pathlib import Path, PurePosixPath
from urllib.parse import quote, unquote

from ...errors import RotcleanIOError, UnsupportedError
from ...options import DEFAULTS, CleanOptions
from .. import by_name
from ..atomic import atomic_outputs, oserror
from ..paths import check_destination
from . import binary as gb
from . import jsonstyle, meshopt
from .plan import Plan, chunk, join_pieces, plan_asset, write_chunks
from .reader import GltfAsset


def apply(asset: GltfAsset, *, options: CleanOptions = DEFAULTS) -> None:
    """Put the changed channels back into ``asset.native`` (a ``pygltflib.GLTF2``) in memory:
    accessors, bufferViews, buffers and animations are replaced; for an asset from
    :func:`from_gltf` the GLB blob and data-URI buffers are updated too. Idempotent."""
    plan = plan_asset(asset, options)
    native = asset.native
    if native is None or not plan.changed_buffers and plan.doc is asset.doc:
        return
    import pygltflib
    new = pygltflib.GLTF2.from_json(json.dumps(plan.doc))
    for name in ("accessors", "bufferViews", "buffers", "animations"):
        setattr(native, name, getattr(new, name))
    for name in ("meshes", "skins", "nodes"):   # accessor indices renumbered (plan sharing)
        if plan.doc.get(name) != asset.doc.get(name):
            setattr(native, name, getattr(new, name))
    for b in plan.changed_buffers:
        data = join_pieces(plan.buffers[b])
        uri = plan.doc["buffers"][b].get("uri")
        if uri is None:
            native.set_binary_blob(data)
        elif gb.is_data_uri(uri):
            import base64
            native.buffers[b].uri = gb.data_uri_prefix(uri) + base64.b64encode(data).decode("ascii")


def _json_bytes(asset: GltfAsset, doc, *, glb: bool) -> bytes:
    """The JSON text of ``doc``: the bytes as read when the document did not change,
    otherwise in the source's layout (indentation, newlines, minified or not); an asset
    without source text gets minified JSON in a GLB, two-space indentation in a .gltf."""
    src = asset.source_json
    if src is not None and doc == asset.doc:
        if glb:
            return src.rstrip(b" ")     # glb_pieces pads the chunk again
        return src
    style = jsonstyle.detect(src) if src is not None else (
        jsonstyle.COMPACT if glb else jsonstyle.PRETTY)
    return jsonstyle.dumps(doc, style).encode("utf-8")


def _layout(asset: GltfAsset, plan: Plan, dst: Path):
    """Decide where each buffer goes: ``("glb",)``, ``("data", prefix)``, ``("file", uri)``
    or ``("none",)`` (a meshopt fallback buffer without data); returns (layout list, new doc
    with buffer URIs set).

    External buffers keep their ``uri`` as authored, unless that file would collide: with
    the input's own buffer file (output in the input's folder, not in place), with another
    buffer of the output or with the output file itself; such a buffer is named after the
    output (``OUT.bin``, or ``OUT_<i>.bin`` when several are renamed)."""
    doc = plan.doc if plan.doc is not asset.doc else copy.deepcopy(asset.doc)
    glb = dst.suffix.lower() == ".glb"
    in_place = asset.path is not None and Path(asset.path).resolve() == dst.resolve()

    def as_file(i, uri):
        if isinstance(asset.buffers[i], meshopt.NoData):
            return False
        return (uri is None and not (glb and i == 0)) or (uri is not None and not gb.is_data_uri(uri))
    buffers = doc.get("buffers") or []
    files = [i for i, b in enumerate(buffers) if as_file(i, b.get("uri"))]
    src_dir = Path(asset.path).resolve().parent if asset.path is not None else None
    same_dir = src_dir is not None and dst.resolve().parent == src_dir
    taken = {_norm_name(dst.name)}
    keep = {}
    for i in files:
        uri = buffers[i].get("uri")
        if uri is None:
            continue
        name = _norm_name(unquote(uri))
        if in_place or (not same_dir and name not in taken):
            keep[i] = uri
            taken.add(name)
    renamed = [i for i in files if i not in keep]
    layout = []
    for i, buf in enumerate(buffers):
        uri = buf.get("uri")
        if isinstance(asset.buffers[i], meshopt.NoData):
            layout.append(("none",))     # meshopt fallback buffer without data: JSON only
        elif uri is None and glb and i == 0:
            layout.append(("glb",))
        elif uri is not None and gb.is_data_uri(uri):
            layout.append(("data", gb.data_uri_prefix(uri)))
        else:
            if i in keep:
                name = keep[i]
            else:
                stem = dst.stem
                name = f"{stem}.bin" if len(renamed) == 1 else f"{stem}_{i}.bin"
                k = 1
                while _norm_name(name) in taken:    # an authored name already has it
                    name = f"{stem}_{i}_{k}.bin"
                    k += 1
                taken.add(_norm_name(name))
                name = quote(name)
            buf["uri"] = name
            layout.append(("file", name))
    return layout, doc


def _norm_name(name: str) -> str:
    """A relative file name as a comparable key (case-folded: a collision on a
    case-insensitive file system is a collision)."""
    return PurePosixPath(name.replace("\\", "/")).as_posix().casefold()


def to_bytes(asset: GltfAsset, dst_suffix: str = ".glb", *, options: CleanOptions = DEFAULTS):
    """The file bytes ``write`` would produce for a self-contained output (GLB or data-URI
    ``.gltf``); external buffers are not allowed here."""
    plan = plan_asset(asset, options)
    return join_pieces(_file_pieces(asset, plan, Path("x" + dst_suffix), embed=True)[0])


def _file_pieces(asset, plan, dst: Path, *, embed=False):
    layout, doc = _layout(asset, plan, dst)
    side = []  # (file name, pieces)
    bin_pieces, bin_len = None, 0
    for i, kind in enumerate(layout):
        if kind[0] == "none":
            continue
        if kind[0] == "glb":
            bin_pieces, bin_len = plan.buffers[i], plan.lengths[i]
        elif kind[0] == "data" and i not in plan.changed_buffers:
            continue                     # an unchanged data URI stays as it was
        elif kind[0] == "data" or embed:
            prefix = kind[1] if kind[0] == "data" else "data:application/octet-stream;base64,"
            data = join_pieces(plan.buffers[i])
            import base64   # here: most files have no data URIs
            doc["buffers"][i]["uri"] = prefix + base64.b64encode(data).decode("ascii")
        else:
            side.append((kind[1], plan.buffers[i]))
    if dst.suffix.lower() == ".glb":
        main = gb.glb_pieces(_json_bytes(asset, doc, glb=True), bin_pieces, bin_len)
    else:
        main = [_json_bytes(asset, doc, glb=False)]
    return main, side


def write(asset: GltfAsset, dst, *, overwrite: bool = False,
          options: CleanOptions = DEFAULTS) -> None:
    """Write ``asset`` to ``dst`` (``.gltf`` or ``.glb``), atomically with its ``.bin`` files."""
    dst = Path(dst)
    check_destination(by_name("gltf"), dst)
    if not isinstance(asset, GltfAsset):
        raise UnsupportedError("not a glTF asset (read it with pipeline.io.gltf)", path=dst)
    write_plan(asset, plan_asset(asset, options), dst, overwrite=overwrite)


def _external_images(asset: GltfAsset, dst: Path) -> list[tuple[str, Path]]:
    """Relative image files the output must carry along: ``(uri, source file)`` for every
    ``images[i].uri`` that is not a data URI, when ``dst`` is in another folder than the
    input (same folder: the references already resolve). URIs are checked like buffer URIs:
    nothing outside the asset's folder is ever read."""
    if asset.path is None:
        return []
    src_dir = Path(asset.path).resolve().parent
    if dst.resolve().parent == src_dir:
        return []
    out, seen = [], set()
    for i, img in enumerate(asset.doc.get("images") or []):   # an array (_check_doc)
        gb.want_object(img, f"images[{i}]", asset.path)
        uri = img.get("uri", gb.MISSING)
        if uri is gb.MISSING:
            continue     # in a bufferView
        if type(uri) is not str:
            raise gb.bad(f"images[{i}].uri", f"expected a string, got {gb.show(uri)}",
                         asset.path)
        if gb.is_data_uri(uri) or uri in seen:
            continue
        seen.add(uri)
        full = gb.resolve_uri(uri, src_dir, asset.path, f"images[{i}]")
        if not full.is_file():
            raise RotcleanIOError(f"images[{i}]: file {uri!r} not found next to the input; "
                                  f"cannot carry it to the output folder", path=asset.path)
        out.append((uri, full))
    return out


def _same_file(target: Path, pieces) -> bool:
    """``target`` exists and holds exactly the bytes of ``pieces``."""
    try:
        if not target.is_file() or target.stat().st_size != sum(
                len(memoryview(chunk(p)).cast("B")) for p in pieces):
            return False
        return target.read_bytes() == join_pieces(pieces)
    except OSError:
        return False


def write_plan(asset: GltfAsset, plan: Plan, dst: Path, *, overwrite: bool) -> None:
    main, side = _file_pieces(asset, plan, dst)
    # textures referenced by relative URI are copied next to an output in another folder, so
    # the written file's references resolve; an identical copy already there is kept
    for uri, full in _external_images(asset, dst):
        target = dst.parent / Path(*PurePosixPath(unquote(uri).replace("\\", "/")).parts)
        data = gb.read_file_bytes(full, asset.path, "image")
        if target.exists() and target.read_bytes() == data:
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        side.append((uri, [data]))
    # a buffer file another output of the batch already wrote with the same bytes is kept
    # (files sharing one .bin); different bytes are refused as an existing output below
    side = [(name, pieces) for name, pieces in side
            if not _same_file(dst.parent / Path(*PurePosixPath(unquote(name)).parts), pieces)]
    targets = [dst.parent / Path(*PurePosixPath(unquote(name)).parts) for name, _ in side] + [dst]
    if dst.parent.is_dir():   # a buffer authored in a subfolder ("bin/scene.bin") keeps it
        for t in targets[:-1]:
            t.parent.mkdir(parents=True, exist_ok=True)
    with atomic_outputs(targets, overwrite=overwrite) as tmps:
        for tmp, pieces in zip(tmps, [p for _, p in side] + [main]):
            try:
                with open(tmp, "wb") as f:
                    write_chunks(f, pieces)
            except OSError as exc:
                raise oserror(exc, dst) from exc
