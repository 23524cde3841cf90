"""Format registry: one module per format, chosen by file suffix, imported only when used."""
from __future__ import annotations

import importlib
from pathlib import Path

from ..errors import UnsupportedError, MissingDependencyError

# suffix -> (module, pip package that provides its dependency)
FORMATS = {
    ".gltf": ("pipeline.io.gltf", "pygltflib"),
    ".glb": ("pipeline.io.gltf", "pygltflib"),
    ".usd": ("pipeline.io.usd", "usd-core"),
    ".usda": ("pipeline.io.usd", "usd-core"),
    ".usdc": ("pipeline.io.usd", "usd-core"),
    ".usdz": ("pipeline.io.usd", "usd-core"),
}
SUFFIXES = tuple(FORMATS)


def module_for(path) -> object:
    """The format module for ``path``'s suffix; a clear error for unknown suffixes."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise UnsupportedError(
            f"unsupported file type {suffix or '(no suffix)'!r}; expected one of "
            f"{', '.join(SUFFIXES)}", path=path)
    name, package = FORMATS[suffix]
    try:
        return importlib.import_module(name)
    except ImportError as exc:  # only a missing third-party dependency lands here
        if getattr(exc, "name", "") and exc.name.startswith("pipeline"):
            raise
        raise MissingDependencyError(
            f"reading {suffix} files needs {package}: pip install {package} ({exc})",
            path=path) from exc
