"""glTF writing: the plan laid out as GLB / .gltf + .bin / data URIs, written atomically;
and ``apply`` for an in-memory ``pygltflib.GLTF2``."""
from __future__ import annotations

import base64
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
from . import meshopt
from .plan import Plan, chunk, join_pieces, plan_asset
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
    for b in plan.changed_buffers:
        data = join_pieces(plan.buffers[b])
        uri = plan.doc["buffers"][b].get("uri")
        if uri is None:
            native.set_binary_blob(data)
        elif gb.is_data_uri(uri):
            native.buffers[b].uri = gb.data_uri_prefix(uri) + base64.b64encode(data).decode("ascii")


def _json_bytes(doc, *, pretty: bool) -> bytes:
    if pretty:
        return (json.dumps(doc, indent=2, ensure_ascii=False) + "\n").encode("utf-8")
    return json.dumps(doc, separators=(",", ":"), ensure_ascii=False).encode("utf-8")


def _layout(asset: GltfAsset, plan: Plan, dst: Path):
    """Decide where each buffer goes: ``("glb",)``, ``("data", prefix)`` or ``("file", uri)``;
    returns (layout list, new doc with buffer URIs set)."""
    doc = plan.doc if plan.doc is not asset.doc else copy.deepcopy(asset.doc)
    glb = dst.suffix.lower() == ".glb"
    in_place = asset.path is not None and Path(asset.path).resolve() == dst.resolve()

    def as_file(i, uri):
        if isinstance(asset.buffers[i], meshopt.NoData):
            return False
        return (uri is None and not (glb and i == 0)) or (uri is not None and not gb.is_data_uri(uri))
    files = [i for i, b in enumerate(doc.get("buffers") or []) if as_file(i, b.get("uri"))]
    layout = []
    for i, buf in enumerate(doc.get("buffers") or []):
        uri = buf.get("uri")
        if isinstance(asset.buffers[i], meshopt.NoData):
            layout.append(("none",))     # meshopt fallback buffer without data: JSON only
        elif uri is None and glb and i == 0:
            layout.append(("glb",))
        elif uri is not None and gb.is_data_uri(uri):
            layout.append(("data", gb.data_uri_prefix(uri)))
        else:
            if in_place and uri is not None:
                name = uri
            else:
                name = quote(f"{dst.stem}.bin" if len(files) == 1 else f"{dst.stem}_{i}.bin")
            buf["uri"] = name
            layout.append(("file", name))
    return layout, doc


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
        elif kind[0] == "data" or embed:
            prefix = kind[1] if kind[0] == "data" else "data:application/octet-stream;base64,"
            data = join_pieces(plan.buffers[i])
            doc["buffers"][i]["uri"] = prefix + base64.b64encode(data).decode("ascii")
        else:
            side.append((kind[1], plan.buffers[i]))
    if dst.suffix.lower() == ".glb":
        main = gb.glb_pieces(_json_bytes(doc, pretty=False), bin_pieces, bin_len)
    else:
        main = [_json_bytes(doc, pretty=True)]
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
    targets = [dst.parent / Path(*PurePosixPath(unquote(name)).parts) for name, _ in side] + [dst]
    with atomic_outputs(targets, overwrite=overwrite) as tmps:
        for tmp, pieces in zip(tmps, [p for _, p in side] + [main]):
            try:
                with open(tmp, "wb") as f:
                    for p in pieces:
                        f.write(chunk(p))
            except OSError as exc:
                raise oserror(exc, dst) from exc
